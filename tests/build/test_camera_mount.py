"""The camera file's optional columns saying what the camera is: mount, pitch_deg, pitch_sigma_deg."""

from __future__ import annotations

import pytest

from signscale.build.cameras import read_camera_file
from signscale.geometry.camera import Camera
from signscale.size.config import SizingConfig, pitch_prior


def _read(tmp_path, text):
    """The camera file ``text`` (CSV), parsed."""
    (tmp_path / "cameras.csv").write_text(text)
    return read_camera_file(tmp_path / "cameras.csv")


def test_without_the_columns_nothing_changes(tmp_path):
    t = _read(tmp_path, "image,fx,fy,cx,cy\na.jpg,1000,1000,640,360\n")
    cam = t.camera_for("a.jpg", 1280, 720)
    assert (cam.mount, cam.pitch_deg, cam.pitch_sigma_deg) == ("unknown", None, None)
    assert pitch_prior(cam, SizingConfig()) is None


def test_mount_and_pitch_are_parsed_per_row_and_for_the_default(tmp_path):
    t = _read(tmp_path, ("image,fx,fy,cx,cy,mount,pitch_deg,pitch_sigma_deg\n"
                         "a.jpg,1000,1000,640,360,vehicle,,\n"
                         "b.jpg,1000,1000,640,360,Handheld,,\n"
                         "c.jpg,1000,1000,640,360,,1.5,0.4\n"
                         "d.jpg,1000,1000,640,360,vehicle,-1.0,\n"
                         "*,800,800,320,240,vehicle,,\n"))
    a, b, c, d = (t.camera_for(f"{k}.jpg", 1280, 720) for k in "abcd")
    assert (a.mount, a.pitch_deg) == ("vehicle", None)
    assert b.mount == "handheld"
    assert (c.mount, c.pitch_deg, c.pitch_sigma_deg) == ("unknown", 1.5, 0.4)
    assert (d.mount, d.pitch_deg, d.pitch_sigma_deg) == ("vehicle", -1.0, None)
    assert t.camera_for("other.jpg", 640, 480).mount == "vehicle"  # the * row
    cfg = SizingConfig()
    pa, pb, pc, pd = (pitch_prior(x, cfg) for x in (a, b, c, d))
    assert (pa.source, pa.pitch_deg, pa.sigma_deg) == ("vehicle_prior", cfg.vehicle_pitch_deg, cfg.vehicle_pitch_sigma_deg)
    assert (pb.source, pb.sigma_deg) == ("handheld_prior", cfg.handheld_pitch_sigma_deg)
    assert (pc.source, pc.pitch_deg, pc.sigma_deg) == ("camera_pitch", 1.5, 0.4)
    # a measured pitch overrides the mount's prior; without its σ the documented default
    assert (pd.source, pd.pitch_deg, pd.sigma_deg) == ("camera_pitch", -1.0, cfg.measured_pitch_sigma_deg)
    assert pd.roll_sigma_deg == cfg.vehicle_roll_sigma_deg


@pytest.mark.parametrize("cells, reason", [
    pytest.param("car,,", "mount='car' is not one of vehicle, handheld, unknown", id="bad-mount"),
    pytest.param("vehicle,up,", "pitch_deg='up' is not a number", id="text-pitch"),
    pytest.param("vehicle,95,", "pitch_deg=95 must be a pitch within", id="pitch-out-of-range"),
    pytest.param("vehicle,inf,", "pitch_deg=inf must be a pitch within", id="inf-pitch"),
    pytest.param("vehicle,2,0", "pitch_sigma_deg=0 must be a 1-sigma within", id="zero-sigma"),
    pytest.param("vehicle,2,-1", "pitch_sigma_deg=-1 must be a 1-sigma within", id="negative-sigma"),
    pytest.param("vehicle,,1", "pitch_sigma_deg is given without pitch_deg", id="sigma-without-pitch"),
])
def test_bad_values_fail_their_row_with_a_clear_reason(tmp_path, cells, reason):
    t = _read(tmp_path, "image,fx,fy,cx,cy,mount,pitch_deg,pitch_sigma_deg\n"
                        f"a.jpg,1000,1000,640,360,{cells}\nb.jpg,900,900,1,1,vehicle,,\n")
    with pytest.raises(ValueError, match="camera file row 2 \\(a.jpg\\): " + reason.replace("(", "\\(")):
        t.camera_for("a.jpg", 100, 100)
    assert t.camera_for("b.jpg", 100, 100).mount == "vehicle"


def test_camera_checks_its_kind():
    with pytest.raises(ValueError, match="mount must be one of"):
        Camera(1000, 1000, 640, 360, 1280, 720, "file", mount="drone")
    with pytest.raises(ValueError, match="pitch_sigma_deg is given without pitch_deg"):
        Camera(1000, 1000, 640, 360, 1280, 720, "file", pitch_sigma_deg=1.0)
    with pytest.raises(ValueError, match="pitch_deg must be a finite angle"):
        Camera(1000, 1000, 640, 360, 1280, 720, "file", pitch_deg=float("nan"))
    cam = Camera(1000, 1000, 640, 360, 1280, 720, "file", mount="vehicle", pitch_deg=2.0, pitch_sigma_deg=0.5)
    s = cam.scaled(0.5)
    assert (s.mount, s.pitch_deg, s.pitch_sigma_deg) == ("vehicle", 2.0, 0.5)  # resizing keeps what it is
    assert cam.to_dict()["mount"] == "vehicle"


def test_parquet_camera_file_with_mount(tmp_path):
    import pandas as pd
    p = tmp_path / "cam.parquet"
    pd.DataFrame({"image": ["a.jpg"], "fx": [1000.0], "fy": [1000.0], "cx": [640.0], "cy": [360.0],
                  "mount": ["vehicle"], "pitch_deg": [None], "pitch_sigma_deg": [None]}).to_parquet(p)
    cam = read_camera_file(p).camera_for("a.jpg", 1280, 720)
    assert (cam.mount, cam.pitch_deg) == ("vehicle", None)


def test_synth_camera_file_says_vehicle_or_handheld(tmp_path):
    from signscale.synth.batch import write_camera_file
    truth = [{"image": "b.jpg", "fx": 900.5, "fy": 900.5, "cx": 640.0, "cy": 360.0, "camera_model": "phone"},
             {"image": "a.jpg", "fx": 721.5, "fy": 721.5, "cx": 609.6, "cy": 172.9, "camera_model": "kitti"},
             {"image": "a.jpg", "fx": 721.5, "fy": 721.5, "cx": 609.6, "cy": 172.9, "camera_model": "kitti"}]
    write_camera_file(truth, tmp_path / "cameras.csv")
    assert (tmp_path / "cameras.csv").read_text().splitlines()[:2] == ["image,fx,fy,cx,cy,mount",
                                                                       "a.jpg,721.5,721.5,609.6,172.9,vehicle"]
    t = read_camera_file(tmp_path / "cameras.csv")
    a, b = t.camera_for("a.jpg", 1242, 375), t.camera_for("b.jpg", 1280, 720)
    assert (a.mount, a.fx, b.mount, b.cy) == ("vehicle", 721.5, "handheld", 360.0)
    assert a.pitch_deg is None  # the synth gives no pitch: a user rarely knows it
