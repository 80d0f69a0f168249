"""Camera file parsing and the intrinsics fallback chain (file → * → EXIF → default FOV)."""

from __future__ import annotations

import pandas as pd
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


def test_a_row_with_more_or_fewer_fields_than_the_header_fails_its_image_only(tmp_path):
    # pandas took the first column for an index when the first row had a field more, and
    # shifted every value one column left, so a bad fx further down went unnoticed
    text = ("image,fx,fy,cx,cy\na.jpg,900,900,640,360,handheld\nb.jpg,wide,900,640,360\n"
            "c.jpg,900,900\nd.jpg,901,901,640,360,,\n")
    t = read_camera_file(_write(tmp_path, text))
    with pytest.raises(ValueError, match=r"row 2 \(a.jpg\): the row has 6 fields and the header 5"):
        t.camera_for("a.jpg", 1280, 720)
    with pytest.raises(ValueError, match=r"row 3 \(b.jpg\): fx='wide' is not a number"):
        t.camera_for("b.jpg", 1280, 720)
    with pytest.raises(ValueError, match="row 4 .*the row has 3 fields"):
        t.camera_for("c.jpg", 1280, 720)
    assert t.camera_for("d.jpg", 1280, 720).fx == 901  # trailing empty cells, as spreadsheets write


def test_rows_are_named_by_their_line_in_the_file(tmp_path):
    text = 'image,fx,fy,cx,cy\n\na.jpg,900,900,640,360\n"b\nc.jpg",900,900,640,360\n\n\nd.jpg,0,900,640,360\n'
    t = read_camera_file(_write(tmp_path, text))
    with pytest.raises(ValueError, match=r"camera file row 8 \(d.jpg\)"):  # blank lines counted
        t.camera_for("d.jpg", 1280, 720)
    assert t.camera_for("b\nc.jpg", 1280, 720).fx == 900  # a quoted cell over two lines
    with pytest.raises(ValueError, match=r"rows 3 and 4 both give 'a.jpg'"):
        read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy\n\na.jpg,900,900,640,360\na.jpg,1,1,1,1\n")
                         ).camera_for("a.jpg", 1280, 720)


def test_headers_are_read_in_any_case_and_spacing_and_a_bom_is_ignored(tmp_path):
    p = tmp_path / "cam.csv"
    p.write_bytes("\ufeffImage, FX ,fy,CX,cy,Mount\na.jpg,900,900,640,360,Vehicle\n".encode())
    cam = read_camera_file(p).camera_for("a.jpg", 1280, 720)
    assert (cam.fx, cam.cx, cam.mount) == (900, 640, "vehicle")
    with pytest.raises(CameraFileError, match="column\\(s\\) fx given twice"):
        read_camera_file(_write(tmp_path, "image,fx,FX,fy,cx,cy\na.jpg,1,2,3,4,5\n"))


def test_an_empty_image_cell_names_no_image(tmp_path):
    t = read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy\na.jpg,900,900,640,360\n,800,800,1,1\n"))
    assert t.unmatched({"a.jpg"}) == ["(row 3: empty image cell)"]
    assert "nan" not in t.per_image and t.camera_for("nan", 1280, 720).source == "default"


def test_missing_value_words_leave_an_optional_column_not_given(tmp_path):
    t = read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy,mount,pitch_deg\na.jpg,900,900,640,360,NA,nan\n"
                                          "b.jpg,nan,900,640,360,,\n"))
    cam = t.camera_for("a.jpg", 1280, 720)
    assert (cam.mount, cam.pitch_deg) == ("unknown", None)
    with pytest.raises(ValueError, match="fx='nan' is not finite"):  # a required cell stays required
        t.camera_for("b.jpg", 1280, 720)


@pytest.mark.parametrize("row, which, larger_holds", [("a.jpg,900,900,-5,360", "its own row", False),
                                                      ("a.jpg,900,900,640,721", "its own row", True),
                                                      ("*,900,900,2000,360", "the \\* row", True)])
def test_a_principal_point_outside_the_image_fails_that_image(tmp_path, row, which, larger_holds):
    t = read_camera_file(_write(tmp_path, f"image,fx,fy,cx,cy\n{row}\n"))
    with pytest.raises(ValueError, match=f"camera file \\({which}\\) gives the principal point .* 1280x720"):
        t.camera_for("a.jpg", 1280, 720)
    if larger_holds:
        assert t.camera_for("a.jpg", 4000, 3000).width == 4000  # a larger image holds it
    else:
        with pytest.raises(ValueError, match="principal point cx=-5"):
            t.camera_for("a.jpg", 4000, 3000)


def test_compressed_empty_and_non_utf8_camera_files(tmp_path):
    import gzip

    p = tmp_path / "cam.csv.gz"
    p.write_bytes(gzip.compress(b"image,fx,fy,cx,cy\na.jpg,900,900,640,360\n"))
    assert read_camera_file(p).camera_for("a.jpg", 1280, 720).fx == 900
    with pytest.raises(CameraFileError, match="is empty: it has no header row"):
        read_camera_file(_write(tmp_path, "\n  \n"))
    bad = tmp_path / "latin1.csv"
    bad.write_bytes("image,fx,fy,cx,cy\nstra\xdfe.jpg,900,900,640,360\n".encode("latin-1"))
    with pytest.raises(CameraFileError, match="not UTF-8 text"):
        read_camera_file(bad)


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
    df.loc[2, "fx"] = -1.0
    df.to_parquet(p)
    with pytest.raises(ValueError, match=r"camera file record 3 \(x.jpg\): fx=-1 must be a positive"):
        read_camera_file(p).camera_for("x.jpg", 1280, 720)


def test_check_camera_file_reads_the_header_only(tmp_path):
    from signscale.build.cameras import check_camera_file

    p = tmp_path / "cam.csv"
    p.write_bytes(b"image,fx,fy,cx,cy\n" + b"a.jpg,900,900,640,360\n" * 2000 + b"stra\xdfe.jpg,900,900,640,360\n")
    check_camera_file(p)  # the header is fine; the bad bytes lie past the first 8 KiB read
    with pytest.raises(CameraFileError, match="not UTF-8 text"):
        read_camera_file(p)
    for text, match in [("image,fx,fy,cx\n", "missing column\\(s\\) cy"), ("", "is empty"),
                        ("image,fx,fy,cx,cy,FX\n", "fx given twice")]:
        p.write_text(text)
        with pytest.raises(CameraFileError, match=match):
            check_camera_file(p)
    with pytest.raises(CameraFileError, match="camera file not found"):
        check_camera_file(tmp_path / "none.parquet")
    q = tmp_path / "cam.parquet"
    pd.DataFrame({"image": ["a.jpg"], "fx": [1.0], "fy": [1.0], "cx": [1.0]}).to_parquet(q)
    with pytest.raises(CameraFileError, match="missing column\\(s\\) cy"):
        check_camera_file(q)
    check_camera_file(None)


def test_a_trailing_empty_header_cell_and_left_out_optional_cells_are_read(tmp_path):
    # a spreadsheet's trailing comma on the header failed every row for a while in session 28
    t = read_camera_file(_write(tmp_path, "image,fx,fy,cx,cy,mount,\na.jpg,900,900,640,360\nb.jpg,901,901,640,360,vehicle,\n"))
    assert t.camera_for("a.jpg", 1280, 720).fx == 900 and t.camera_for("b.jpg", 1280, 720).mount == "vehicle"


def test_pandas_missing_values_and_parquet_datasets_and_named_indexes(tmp_path):
    from signscale.build.cameras import check_camera_file

    df = pd.DataFrame({"image": pd.array(["a.jpg", None], dtype="string"), "fx": [900.0, 800.0],
                       "fy": [900.0, 800.0], "cx": [640.0, 1.0], "cy": [360.0, 1.0],
                       "pitch_deg": pd.array([None, None], dtype="Float64")})
    p = tmp_path / "cams.parquet"
    df.to_parquet(p)
    t = read_camera_file(p)
    assert t.unmatched({"a.jpg"}) == ["(record 2: empty image cell)"] and t.camera_for("a.jpg", 1280, 720).fx == 900
    folder = tmp_path / "spark.parquet"  # a folder of part files
    folder.mkdir()
    df.iloc[:1].to_parquet(folder / "part-0.parquet")
    check_camera_file(folder)
    assert read_camera_file(folder).camera_for("a.jpg", 1280, 720).fx == 900
    named = tmp_path / "named.parquet"
    df.iloc[:1].set_index("image").to_parquet(named)  # the image column stored as pandas' index
    check_camera_file(named)
    assert read_camera_file(named).camera_for("a.jpg", 1280, 720).fx == 900
