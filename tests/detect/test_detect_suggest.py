"""Model-assisted annotation: predictions → tool formats via the annotation writers."""

from __future__ import annotations

import numpy as np
import pytest

from signscale.detect.suggest import board_to_image, image_annotation
from signscale.size.model import Observation, SignObservation


def test_board_to_image_maps_corners():
    quad = np.array([[10, 20], [110, 30], [105, 80], [12, 70]], float)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert np.allclose(board_to_image(uv, quad), quad)


def test_image_annotation_frames_and_confidence():
    quad = np.array([[0, 0], [100, 0], [100, 50], [0, 50]], float)
    s = SignObservation("sign-0", Observation("board", quad, "image", 0.9), [
        Observation("arrow", [[0, 0], [0.5, 0], [0.5, 1], [0, 1]], "board", 0.7),
        Observation("column", [[110, 0], [120, 0], [120, 90], [110, 90]], "image", 0.8)], 200, 100)
    im = image_annotation("a.jpg", 200, 100, [s])
    assert [p.part for p in im.parts] == ["board", "arrow", "column"]
    assert all(p.frame == "image" and p.sign_id == "s0" for p in im.parts)
    assert np.allclose(im.parts[1].quad, [[0, 0], [50, 0], [50, 50], [0, 50]])
    assert im.parts[1].attributes == {"confidence": 0.7, "source": "model"}


@pytest.mark.parametrize("fmt", ["cvat", "labelstudio", "labelme"])
def test_suggest_flow(trained, toy_ds, tmp_path, prefect_harness, fmt):
    pytest.importorskip(f"signscale.annotate.{fmt}")
    from flows.suggest import suggest_flow

    out, _ = trained
    images = tmp_path / "imgs"
    images.mkdir()
    for p in sorted((toy_ds.yolo_scene_pose / "images" / "val").glob("*.png"))[:2]:
        (images / p.name).write_bytes(p.read_bytes())
    (images / "broken.png").write_bytes(b"not a png")
    report = suggest_flow(images=str(images), to=fmt, out=str(tmp_path / "out"), model=str(out), conf=0.0)
    assert report["images"] == 2
    assert [f["image"] for f in report["failed"]] == ["broken.png"]
    assert report["written"] and all((tmp_path / "out").exists() for _ in report["written"])


def test_suggest_flow_rejects_unknown_format(tmp_path, prefect_harness):
    from flows.suggest import suggest_flow

    with pytest.raises(ValueError, match="unknown format"):
        suggest_flow(images=str(tmp_path), to="paint", out=str(tmp_path / "o"))


def test_cli_suggest_names_the_images_it_could_not_read(trained, toy_ds, tmp_path, prefect_harness, capsys):
    from signscale.cli import main

    out, _ = trained
    images = tmp_path / "imgs"
    images.mkdir()
    p = sorted((toy_ds.yolo_scene_pose / "images" / "val").glob("*.png"))[0]
    (images / p.name).write_bytes(p.read_bytes())
    (images / "broken.png").write_bytes(b"not a png")
    import cv2

    jpeg = cv2.imencode(".jpg", cv2.imread(str(p)))[1].tobytes()
    (images / "trunc.jpg").write_bytes(jpeg[: len(jpeg) // 2])  # cv2 decodes it, grey below the cut
    assert main(["suggest", str(images), "--to", "cvat", "--out", str(tmp_path / "o"), "--model", str(out)]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    assert line.startswith("1 image(s): ") and "2 image(s) not read (broken.png: " in line
    assert "trunc.jpg: truncated" in line
    assert f"written: {tmp_path / 'o'}" in line
