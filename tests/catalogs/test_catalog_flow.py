"""flows/catalogs.py: build plan, the Prefect build flow, and the CLI build command."""

from __future__ import annotations

import shutil

import pyarrow.parquet as pq
import pytest

from catalog_edits import edit_cell
from signscale import schema, workspace
from signscale.catalogs import CatalogError
from flows.catalogs import catalog_build_flow, plan_build


@pytest.fixture()
def src_dir(tmp_path):
    d = tmp_path / "src"
    d.mkdir()
    for name in ("parts_catalog.csv", "design_catalog.csv"):
        shutil.copy(workspace.catalogs_dir() / name, d / name)
    return d


@pytest.mark.parametrize("files,single,out,expected", [
    (["parts_catalog.csv", "design_catalog.csv"], None, None,
     [("parts", "src/parts_catalog.parquet"), ("design", "src/design_catalog.parquet")]),
    (["design_catalog.csv"], None, "outdir", [("design", "outdir/design_catalog.parquet")]),
    (["design_catalog.csv"], "design_catalog.csv", "x.parquet", [("design", "x.parquet")]),
    (["parts_catalog.csv"], "parts_catalog.csv", None, [("parts", "src/parts_catalog.parquet")]),
], ids=["folder-both", "folder-design-out", "single-to-file", "single-default"])
def test_plan_build(tmp_path, files, single, out, expected):
    d = tmp_path / "src"
    d.mkdir()
    for f in files:
        shutil.copy(workspace.catalogs_dir() / f, d / f)
    src = d / single if single else d
    jobs = plan_build(str(src), str(tmp_path / out) if out else None)
    assert [(k, str(p.relative_to(tmp_path))) for k, _, p in jobs] == expected


@pytest.mark.parametrize("setup,reason", [
    ("empty-folder", "no parts_catalog.csv or design_catalog.csv"),
    ("missing", "catalog source not found"),
    ("unknown-columns", "cannot tell the catalog kind"),
], ids=lambda v: v)
def test_plan_build_refuses(tmp_path, setup, reason):
    if setup == "empty-folder":
        src = tmp_path
    elif setup == "missing":
        src = tmp_path / "nope.csv"
    else:
        src = tmp_path / "x.csv"
        src.write_text("a,b\n1,2\n")
    with pytest.raises(CatalogError, match=reason):
        plan_build(str(src), None)


def test_build_flow_compiles_both(prefect_harness, src_dir, tmp_path):
    out = tmp_path / "out"
    report = catalog_build_flow(src=str(src_dir), out=str(out))
    assert [c["kind"] for c in report["catalogs"]] == ["parts", "design"]
    for name in ("parts_catalog", "design_catalog"):
        t = schema.read_table(out / f"{name}.parquet", name)
        assert schema.table_name(out / f"{name}.parquet") == name
        assert t.to_pylist() == schema.read_table(src_dir / f"{name}.csv", name).to_pylist()


def test_build_flow_refuses_broken_source_and_writes_nothing(prefect_harness, src_dir, tmp_path):
    lines = (src_dir / "design_catalog.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[1].split(",")
    cells[header.index("board_width_mm")] = "wide"
    lines[1] = ",".join(cells)
    cells = lines[40].split(",")
    cells[header.index("clearance_mm")] = "4200"
    lines[40] = ",".join(cells)
    (src_dir / "design_catalog.csv").write_text("\n".join(lines) + "\n")
    out = tmp_path / "out"
    with pytest.raises(CatalogError) as ei:
        catalog_build_flow(src=str(src_dir), out=str(out))
    msg = str(ei.value)
    assert "2 problem(s)" in msg and "line 2 " in msg and "line 41 " in msg and "'wide' is not a number" in msg
    assert not out.exists() or not any(out.iterdir())


def test_cli_build(prefect_harness, src_dir, tmp_path, capsys):
    from signscale.cli import main

    out = tmp_path / "cli-out"
    assert main(["catalog", "build", "--src", str(src_dir / "parts_catalog.csv"), "--out", str(out)]) == 0
    n = pq.read_table(out / "parts_catalog.parquet").num_rows
    assert n > 0 and capsys.readouterr().out.strip() == (f"{src_dir / 'parts_catalog.csv'} -> "
                                                         f"{out / 'parts_catalog.parquet'} ({n} rows)")
    (src_dir / "bad.csv").write_text("id,road_class,part\nx,urban,sign\n")
    assert main(["catalog", "build", "--src", str(src_dir / "bad.csv"), "--out", str(out)]) != 0
    err = capsys.readouterr().err
    assert "unknown road class 'urban'" in err and "unknown part 'sign'" in err


def test_the_compiled_catalog_holds_what_validation_read(prefect_harness, src_dir, tmp_path):
    # before, the compiler read the CSV with pyarrow: a padded ' general ' was stored padded (and
    # its row matched no lookup), 'yes' and '1.0' passed validation and then failed the build
    edit_cell(src_dir / "parts_catalog.csv", 2, "road_class", " general ")
    edit_cell(src_dir / "parts_catalog.csv", 3, "confirmed", "yes")
    edit_cell(src_dir / "design_catalog.csv", 2, "column_count", "1.0")
    out = tmp_path / "out"
    catalog_build_flow(src=str(src_dir), out=str(out))
    parts = schema.read_table(out / "parts_catalog.parquet", "parts_catalog").to_pylist()
    assert parts[0]["road_class"] == "general" and parts[1]["confirmed"] is True
    assert schema.read_table(out / "design_catalog.parquet", "design_catalog").to_pylist()[0]["column_count"] == 1


def test_a_failing_catalog_build_writes_neither_catalog(prefect_harness, src_dir, tmp_path, monkeypatch):
    import flows.catalogs as fc

    out = tmp_path / "out"
    real = fc.compile_catalog

    def design_fails(src, dst, name):
        if name == "design_catalog":
            raise OSError("disk gone")
        return real(src, dst, name)

    monkeypatch.setattr(fc, "compile_catalog", design_fails)
    with pytest.raises(OSError, match="disk gone"):
        catalog_build_flow(src=str(src_dir), out=str(out))
    assert not out.exists() or not any(out.iterdir())  # the parts catalog was not written first


def test_loading_a_csv_catalog_reads_it_as_validation_does(src_dir):
    # before, loading a CSV went through pyarrow's reader: ' general ' stayed padded (no lookup
    # matched its row) while validation passed it
    from signscale.catalogs import load_parts_catalog

    edit_cell(src_dir / "parts_catalog.csv", 2, "road_class", " general ")
    assert load_parts_catalog(src_dir / "parts_catalog.csv").column("road_class")[0].as_py() == "general"
    edit_cell(src_dir / "parts_catalog.csv", 2, "value_mm", "wide")
    with pytest.raises(CatalogError, match="'wide' is not a number"):
        load_parts_catalog(src_dir / "parts_catalog.csv", validate=False)
