"""Camera file parsing and the intrinsics fallback chain (file → * → EXIF → default FOV)."""

from __future__ import annotations

import pytest

from signscale.build.cameras import CameraFileError, read_camera_file


def _write(tmp_path, text, name="cam.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_per_image_default_and_fallbacks(tmp_path):
    t = read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy\na.jpg,1000,1001,640,360\n*,800,800,320,240\n"))
    assert t.camera_for("a.jpg", 1280, 720).fx == 1000
    assert t.camera_for("b.jpg", 640, 480).fx == 800
    assert t.camera_for("b.jpg", 640, 480).source == "file"
    none = read_camera_file(None)
    assert none.camera_for("x", 1280, 720, {"FocalLengthIn35mmFilm": 36.0}).source == "exif"
    cam = none.camera_for("x", 1280, 720, {})
    assert cam.source == "default" and abs(cam.hfov_deg - 60.0) < 1e-6


@pytest.mark.parametrize("row, reason", [
    pytest.param("a.jpg,0,800,1,1", "positive", id="zero-focal"),
    pytest.param("a.jpg,-5,800,1,1", "positive", id="negative-focal"),
    pytest.param("a.jpg,abc,800,1,1", "not a number", id="text-focal"),
    pytest.param("a.jpg,inf,800,1,1", "not finite", id="inf-focal"),
])
def test_bad_rows_fail_only_their_image(tmp_path, row, reason):
    t = read_camera_file(_write(tmp_path, f"image,fx,fy,cx,cy\n{row}\nb.jpg,900,900,1,1\n"))
    with pytest.raises(ValueError, match=reason):
        t.camera_for("a.jpg", 100, 100)
    assert t.camera_for("b.jpg", 100, 100).fx == 900


def test_missing_columns_refuse_the_file(tmp_path):
    with pytest.raises(CameraFileError, match="missing column"):
        read_camera_file(_write(tmp_path, "image,fx\na.jpg,1\n"))
    with pytest.raises(CameraFileError, match="not found"):
        read_camera_file(tmp_path / "nope.csv")


def test_a_batch_carries_only_its_camera_rows(tmp_path):
    import pickle
    import re
    from pathlib import Path

    from signscale.build.pipeline import BuildContext
    from signscale.build.run import PlannedItem
    from signscale.workspace import RunDir

    rows = "".join(f"img{i:05d}.jpg,{1000 + i},{1000 + i},640,360,vehicle\n" for i in range(20000))
    text = "image,fx,fy,cx,cy,mount\n" + rows + "bad.jpg,0,800,1,1,\n*,800,800,320,240,handheld\n"
    full = read_camera_file(_write(tmp_path, text))
    ctx = BuildContext(run=RunDir(tmp_path / "out"), models_dir=Path("m"), cameras=full)
    names = ["img00007.jpg", "img19999.jpg", "bad.jpg", "other.jpg"]
    sub = ctx.for_items([PlannedItem(n, n, "k", None) for n in names])
    assert len(pickle.dumps(sub)) < len(pickle.dumps(ctx)) / 100
    for n in names:
        try:
            want = full.camera_for(n, 1280, 720)
        except ValueError as exc:
            with pytest.raises(ValueError, match=re.escape(str(exc))):
                sub.cameras.camera_for(n, 1280, 720)
            continue
        assert sub.cameras.camera_for(n, 1280, 720) == want, n
    assert sub.cameras.camera_for("other.jpg", 1280, 720).fx == 800  # the * row, with its mount


def test_a_first_row_with_more_fields_than_the_header_refuses_the_file(tmp_path):
    # pandas would take the first column for an index and shift every value one column left,
    # so a bad fx further down went unnoticed and every image took the default camera
    text = "image,fx,fy,cx,cy\na.jpg,900,900,640,360,handheld\nb.jpg,wide,900,640,360\n"
    with pytest.raises(CameraFileError, match="first row has more fields than its header"):
        read_camera_file(_write(tmp_path, text))


@pytest.mark.parametrize("rows, ok", [
    pytest.param(["a.jpg,900,900,640,360", "a.jpg,900,900,640,360"], True, id="the-same-twice"),
    pytest.param(["a.jpg,900,900,640,360", "a.jpg,3000,3000,100,100"], False, id="different"),
    pytest.param(["a.jpg,900,900,640,360", "a.jpg,wide,900,640,360"], False, id="good-then-bad"),
    pytest.param(["a.jpg,wide,900,640,360", "a.jpg,900,900,640,360"], False, id="bad-then-good"),
])
def test_two_rows_for_one_image_must_say_the_same(tmp_path, rows, ok):
    t = read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy\n" + "\n".join(rows) + "\nb.jpg,800,800,1,1\n"))
    if ok:
        assert t.camera_for("a.jpg", 1280, 720).fx == 900
    else:
        with pytest.raises(ValueError, match="both give 'a.jpg'|not a number"):
            t.camera_for("a.jpg", 1280, 720)
    assert t.camera_for("b.jpg", 100, 100).fx == 800  # the other rows stand


@pytest.mark.parametrize("stars", [["*,wide,900,640,360", "*,900,900,640,360"],
                                   ["*,900,900,640,360", "*,800,800,640,360"]], ids=["bad-then-good", "different"])
def test_a_bad_or_ambiguous_star_row_refuses_the_file(tmp_path, stars):
    with pytest.raises(CameraFileError, match=r"\*"):
        read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy\n" + "\n".join(stars) + "\n"))


def test_a_row_written_with_a_leading_dot_slash_names_the_listed_image(tmp_path):
    t = read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy\n./sub/a.jpg,900,900,640,360\n"))
    assert t.camera_for("sub/a.jpg", 1280, 720).fx == 900 and t.unmatched({"sub/a.jpg"}) == []


def test_a_parquet_camera_file_with_a_stored_index_is_read(tmp_path):
    import pandas as pd

    df = pd.DataFrame({"image": ["a.jpg", "b.jpg", "x.jpg", "c.jpg"], "fx": [900.0, 901.0, 1.0, 902.0],
                       "fy": 900.0, "cx": 640.0, "cy": 360.0})
    p = tmp_path / "cam.parquet"
    df[df.fx > 1].to_parquet(p)  # a filtered frame: pandas stores its index (0, 1, 3: not a range)
    assert not isinstance(pd.read_parquet(p).index, pd.RangeIndex)
    assert read_camera_file(p).camera_for("c.jpg", 1280, 720).fx == 902
