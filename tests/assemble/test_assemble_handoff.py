"""Simulator hand-off (OpenDRIVE signals) and geo-placement from EXIF GPS."""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from dataclasses import replace

import pytest

import assemble_fixtures as fx
from signscale import schema
from signscale.assemble import (SignalError, geo_place, offset_latlon, read_exif_gps, sign_type, signal_record,
                                signals_xml, spec_from_estimate)


# ---------------------------------------------------------------- OpenDRIVE
@pytest.mark.parametrize("code, want", [
    (None, ("108", "-1")),
    ("", ("108", "-1")),
    ("108", ("108", "-1")),
    ("108の2-A", ("108-2", "A")),
    ("108-2-A", ("108-2", "A")),
    ("105-b", ("105", "B")),
    ("114-Ｂ", ("114", "B")),
], ids=["none", "empty", "plain", "no-kana", "no-dash", "lower", "fullwidth"])
def test_sign_type_from_code(code, want):
    assert sign_type(code) == want


@pytest.mark.parametrize("code", ["guide", "10", "108の", "A-108"], ids=["word", "short", "dangling", "reversed"])
def test_sign_type_refuses_other_codes(code):
    with pytest.raises(SignalError, match="標識令 number"):
        sign_type(code)


@pytest.mark.parametrize("key", ["roadside", "cantilever_l", "cantilever_f", "gantry"])
def test_signal_record_maps_the_board(design_by_type, key):
    spec = spec_from_estimate(fx.make_estimate(design_by_type[key], sign_id=f"sg-{key}", w=2.9, h=2.1))
    rec = signal_record(spec)
    assert (rec["width"], rec["height"], rec["zOffset"]) == (2.9, 2.1, spec.clearance)
    assert rec["country"] == "JP" and rec["countryRevision"] == "2017" and rec["hOffset"] == 0.0
    assert (rec["type"], rec["subtype"]) == ("108", "-1") and rec["id"] == "sg-" + key
    assert rec["s"] is None and rec["lat"] is None
    table = schema.to_table([rec], "signals")  # a valid row of the signals schema
    assert table.num_rows == 1
    el = ET.fromstring(rec["xml"])
    assert el.tag == "signal" and "s" not in el.attrib and "t" not in el.attrib
    assert float(el.get("zOffset")) == pytest.approx(spec.clearance, abs=1e-4)
    assert float(el.get("width")) == pytest.approx(2.9) and el.get("country") == "JP"
    user = {u.get("code"): u.get("value") for u in el.findall("userData")}
    assert user["signscale:sign_id"] == "sg-" + key and user["signscale:basis"] == spec.basis


def test_signal_record_from_a_signs_row_with_geo_and_code():
    row = {"sign_id": "r1", "board_width_m": 3.0, "board_height_m": 2.2, "clearance_m": 5.0,
           "structure_type": "gantry", "road_class": "expressway", "basis": "design:x", "sign_code": "108の2-A"}
    rec = signal_record(row, geo={"lat": 35.1, "lon": 139.2, "heading_deg": 270.0}, s=12.5, t=-4.0)
    assert (rec["type"], rec["subtype"]) == ("108-2", "A")
    assert (rec["lat"], rec["lon"], rec["heading_deg"]) == (35.1, 139.2, 270.0)
    el = ET.fromstring(rec["xml"])
    assert (el.get("s"), el.get("t")) == ("12.5", "-4")
    user = {u.get("code"): u.get("value") for u in el.findall("userData")}
    assert float(user["signscale:lat"]) == pytest.approx(35.1)


@pytest.mark.parametrize("row, message", [
    ({"board_width_m": 3.0, "board_height_m": 2.0}, "without a sign_id"),
    ({"sign_id": "a", "board_width_m": None, "board_height_m": 2.0}, "width must be a positive"),
    ({"sign_id": "a", "board_width_m": 3.0, "board_height_m": -1.0}, "height must be a positive"),
], ids=["no-id", "no-width", "negative-height"])
def test_signal_record_errors(row, message):
    with pytest.raises(SignalError, match=message):
        signal_record(row)


def test_signals_xml_wraps_every_record(design_by_type):
    recs = [signal_record(spec_from_estimate(fx.make_estimate(design_by_type[k], sign_id=f"x{i}")))
            for i, k in enumerate(["gantry", "cantilever_l"])]
    text = signals_xml(recs)
    root = ET.fromstring(text.split("\n", 2)[2])
    assert root.tag == "signals" and [s.get("id") for s in root.findall("signal")] == ["x0", "x1"]
    assert signals_xml([]).strip().endswith("<signals />")
    with pytest.raises(SignalError, match="not well-formed"):
        signals_xml([{"id": "b", "xml": "<signal"}])


# ---------------------------------------------------------------- geo
# tabulated WGS 84 lengths of one degree at 35°N (metres, ±1 m)
M_PER_DEG_LAT_35 = 110_941.0
M_PER_DEG_LON_35 = 91_288.0


@pytest.mark.parametrize("heading, tvec, d_north, d_east", [
    (0.0, (0.0, -3.0, 100.0), 100.0, 0.0),
    (90.0, (0.0, -3.0, 100.0), 0.0, 100.0),
    (180.0, (10.0, 0.0, 50.0), -50.0, -10.0),
    (270.0, (0.0, 0.0, 40.0), 0.0, -40.0),
    (0.0, (20.0, 0.0, 0.0), 0.0, 20.0),
    (45.0, (0.0, 0.0, math.sqrt(2) * 30), 30.0, 30.0),
], ids=["north", "east", "south-right", "west", "right-only", "north-east"])
def test_geo_place_moves_by_the_pnp_offset(heading, tvec, d_north, d_east):
    lat0, lon0 = 35.0, 139.0
    lat, lon, faces = geo_place(lat0, lon0, heading, tvec)
    north = (lat - lat0) * M_PER_DEG_LAT_35
    east = (lon - lon0) * M_PER_DEG_LON_35
    assert north == pytest.approx(d_north, abs=0.05) and east == pytest.approx(d_east, abs=0.05)
    assert faces == pytest.approx((heading + 180.0) % 360.0)


@pytest.mark.parametrize("args", [
    (None, 139.0, 0.0, (0, 0, 10)), (35.0, None, 0.0, (0, 0, 10)), (35.0, 139.0, None, (0, 0, 10)),
    (35.0, 139.0, 0.0, None), (35.0, 139.0, float("nan"), (0, 0, 10)),
], ids=["no-lat", "no-lon", "no-heading", "no-tvec", "nan-heading"])
def test_geo_place_never_guesses(args):
    assert geo_place(*args) == (None, None, None)


def test_geo_place_errors():
    with pytest.raises(ValueError, match="3 numbers"):
        geo_place(35.0, 139.0, 0.0, (1.0, 2.0))
    with pytest.raises(ValueError, match="out of range"):
        geo_place(95.0, 139.0, 0.0, (0.0, 0.0, 1.0))


def test_offset_latlon_wraps_the_antimeridian():
    lat, lon = offset_latlon(0.0, 179.9999, 50.0, 0.0)
    assert lon < -179.999 and lat == 0.0


def _jpeg_with_gps(gps: dict | None) -> bytes:
    from PIL import Image

    img = Image.new("RGB", (32, 24), (90, 90, 200))
    exif = Image.Exif()
    if gps is not None:
        exif[0x8825] = gps
    buf = io.BytesIO()
    img.save(buf, format="JPEG", exif=exif.tobytes())
    return buf.getvalue()


GPS_OK = {1: "N", 2: (35.0, 39.0, 29.16), 3: "E", 4: (139.0, 44.0, 28.8), 5: b"\x00", 6: 40.5,
          16: "T", 17: 123.25}


@pytest.mark.parametrize("gps, want", [
    (GPS_OK, {"lat": 35.6581, "lon": 139.7413, "alt_m": 40.5, "heading_deg": 123.25, "heading_ref": "T"}),
    ({**GPS_OK, 1: "S", 3: "W"}, {"lat": -35.6581, "lon": -139.7413}),
    ({k: v for k, v in GPS_OK.items() if k not in (16, 17)}, {"heading_deg": None, "heading_ref": None}),
    ({**GPS_OK, 16: "M"}, {"heading_ref": "M"}),
], ids=["tokyo", "south-west", "no-direction", "magnetic"])
def test_read_exif_gps(tmp_path, gps, want):
    data = _jpeg_with_gps(gps)
    path = tmp_path / "a.jpg"
    path.write_bytes(data)
    for source in (data, path, str(path)):
        got = read_exif_gps(source)
        for k, v in want.items():
            assert got[k] == (pytest.approx(v, abs=1e-4) if isinstance(v, float) else v), (source, k)


@pytest.mark.parametrize("gps", [
    None, {}, {1: "N", 2: (35.0, 0.0, 0.0)}, {1: "N", 2: (0.0, 0.0, 0.0), 3: "E", 4: (0.0, 0.0, 0.0)},
    {1: "N", 2: (95.0, 0.0, 0.0), 3: "E", 4: (139.0, 0.0, 0.0)},
], ids=["no-exif", "empty-gps", "no-longitude", "zero-fix", "out-of-range"])
def test_read_exif_gps_absent_or_unusable_is_none(gps):
    assert read_exif_gps(_jpeg_with_gps(gps)) is None


def test_read_exif_gps_from_dicts_and_bad_files():
    ifd = {2: (35.0, 30.0, 0.0), 1: "N", 4: (139.0, 30.0, 0.0), 3: "E"}
    assert read_exif_gps(ifd)["lat"] == pytest.approx(35.5)
    assert read_exif_gps({"GPS": ifd})["lon"] == pytest.approx(139.5)       # build.load's exif dict
    assert read_exif_gps({0x8825: ifd})["lat"] == pytest.approx(35.5)
    assert read_exif_gps({2: ((35, 0), (0, 1), (0, 1)), 4: (139.0, 0, 0)}) is None  # zero denominator
    assert read_exif_gps(b"not an image") is None


def test_geo_goes_into_spec_extras_and_signal(design_by_type):
    from signscale.assemble import asset_glb, read_asset

    spec = spec_from_estimate(fx.make_estimate(design_by_type["gantry"], sign_id="geo"))
    lat, lon, heading = geo_place(35.0, 139.0, 90.0, (0.0, -5.0, 30.0))
    spec = replace(spec, lat=lat, lon=lon, heading_deg=heading)
    root = read_asset(asset_glb(spec))["extras"]["geo"]
    assert (root["lat"], root["lon"], root["heading_deg"]) == (pytest.approx(lat), pytest.approx(lon), 270.0)
    assert signal_record(spec)["lon"] == pytest.approx(lon)
