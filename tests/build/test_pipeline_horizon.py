"""The bulk build finds a photo's horizon once and sizes each of its signs with it."""

from __future__ import annotations

from dataclasses import replace

import signscale.size.estimate as est_mod
from signscale.build import pipeline
from signscale.build.cameras import read_camera_file
from signscale.build.inputs import InputItem
from signscale.build.pipeline import BuildContext, load_resources
from signscale.workspace import RunDir

SAMPLE = "synth-2024-000001.jpg"


def test_one_horizon_per_photo_for_all_its_signs(shipped_models, sample_images, tmp_path, monkeypatch):
    r = load_resources(shipped_models)

    class TwoSigns:
        """The shipped stages, their one sign reported twice (two boards of one photo)."""

        def detect(self, image, config=None):
            (obs,) = r["stages"].detect(image, config)
            return [obs, replace(obs, sign_id=obs.sign_id + "b")]

    from signscale.geometry.horizon import Horizon

    found = []
    hz = Horizon(1.5, 0.4, (640.0, 389.0), 12, 0.5, {"inliers": 12})  # the sample shows no road: one given
    monkeypatch.setattr(est_mod, "estimate_horizon", lambda img, cam: found.append(cam) or hz)
    ctx = BuildContext(run=RunDir(tmp_path / "o"), models_dir=shipped_models,
                       cameras=read_camera_file(sample_images.parent / "cameras.csv"))
    monkeypatch.setattr(ctx.__class__, "resources", lambda self, refresh=False: {**r, "stages": TwoSigns()})
    res = pipeline.process_image(InputItem(SAMPLE, str(sample_images / SAMPLE)), ctx)
    assert len(res.signs) == 2 and not res.failures
    assert len(found) == 1 and found[0].source == "file"  # found once, with the camera file's intrinsics
    import json

    details = [json.loads(s["basis_detail"]) for s in res.signs]
    assert [d["horizon"]["used"] for d in details] == [True, True]
    assert all(d["horizon"]["pitch_deg"] == 1.5 and d["pitch"]["source"].startswith("horizon") for d in details)
