"""Simulator hand-off: OpenDRIVE ``<signal>`` records (schema ``signals``) and XML.

Mapping (ASAM OpenDRIVE 1.7 ``t_road_signals_signal``; anchors.md §C6):

=============  =========================================================================
attribute      value
=============  =========================================================================
id             the sign id
name           ``guide_sign_<road_class>_<structure_type>``
dynamic        ``no``
orientation    ``+`` (placeholder: valid for traffic in +s; set when placed on a road)
zOffset        board bottom edge above the road (the clearance), m
width, height  the board width and height, m (height measured up from the bottom edge)
hOffset        0.0 — the board is perpendicular to the road's reference direction
pitch, roll    0.0
country        ``JP``
countryRevision ``2017`` (the 道路標識、区画線及び道路標示に関する命令 numbering as revised
               in 2017)
type, subtype  the 標識令 別表第一 number of the sign when a ``sign_code`` is given (column
               of ``signs.parquet``, e.g. ``108の2-A`` → type ``108-2``, subtype ``A``);
               otherwise type ``108`` (案内標識 "方面及び方向" series: the diagram guide
               signs with arrows and route shields that this project sizes) and subtype
               ``-1`` (variant not determined from the photo — OpenDRIVE's "none" value)
s, t           **omitted** unless known: a photo does not give the road reference line; the
               integrator places the record (``lat``/``lon`` help) and adds s and t
=============  =========================================================================

The sign's geo-placement and basis travel as ``<userData code="signscale:..." value=".."/>``
children (OpenDRIVE's extension element).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from typing import Any, Iterable, Mapping

from .spec import StructureSpec, _num

COUNTRY = "JP"
COUNTRY_REVISION = "2017"
DEFAULT_TYPE = "108"
DEFAULT_SUBTYPE = "-1"

_CODE_RE = re.compile(r"^\s*(\d{3})(?:\s*の\s*(\d+)|-(\d+))?(?:\s*-\s*([A-Za-zＡ-Ｚ]))?\s*$")


class SignalError(ValueError):
    """A sign cannot be turned into an OpenDRIVE signal (names the sign and the field)."""


def sign_type(sign_code: str | None) -> tuple[str, str]:
    """``(type, subtype)`` from a 標識令 number such as ``108の2-A``, ``108-2-A``, ``105-B`` or ``None``.

    Raises:
        SignalError: for a code that is not of that form.
    """
    if sign_code is None or (isinstance(sign_code, float) and math.isnan(sign_code)) or str(sign_code).strip() == "":
        return DEFAULT_TYPE, DEFAULT_SUBTYPE
    m = _CODE_RE.match(str(sign_code))
    if not m:
        raise SignalError(f"sign_code {sign_code!r} is not a 標識令 number like '108の2-A' or '105-B'")
    base, no1, no2, letter = m.groups()
    sub = no1 or no2
    typ = f"{base}-{sub}" if sub else base
    if letter:
        letter = chr(ord(letter) - 0xFEE0) if "Ａ" <= letter <= "Ｚ" else letter
    return typ, (letter.upper() if letter else DEFAULT_SUBTYPE)


def _fmt(v: float) -> str:
    return f"{v:.4f}".rstrip("0").rstrip(".") if abs(v) < 1e6 else repr(v)


def signal_record(src: StructureSpec | Mapping[str, Any], *, geo: Mapping[str, Any] | None = None,
                  s: float | None = None, t: float | None = None, sign_code: str | None = None) -> dict[str, Any]:
    """One row of schema ``signals`` for a sign, including its ``<signal>`` XML.

    Args:
        src: a :class:`StructureSpec`, or a ``signs.parquet`` row (dict with ``sign_id,
            board_width_m, board_height_m, clearance_m, structure_type, road_class, basis``,
            optional ``lat, lon, heading_deg, sign_code``).
        geo: ``{"lat", "lon", "heading_deg"}`` overriding the source's geo-placement.
        s, t: road coordinates, when the caller knows them.
        sign_code: the sign's 標識令 number (overrides a row's ``sign_code``).

    Returns:
        A dict with the ``signals`` columns (``sign_id, id, name, country, countryRevision,
        type, subtype, width, height, zOffset, hOffset, s, t, orientation, lat, lon,
        heading_deg, xml``).

    Raises:
        SignalError: when the width or height is missing / not positive.
    """
    if isinstance(src, StructureSpec):
        sid, width, height, z = src.sign_id, src.board_width, src.board_height, src.clearance
        st, road, basis = src.structure_type, src.road_class, src.basis
        lat, lon, heading = src.lat, src.lon, src.heading_deg
        code = sign_code
    else:
        sid = src.get("sign_id")
        width, height, z = _num(src.get("board_width_m")), _num(src.get("board_height_m")), _num(src.get("clearance_m"))
        st, road, basis = src.get("structure_type"), src.get("road_class"), src.get("basis")
        lat, lon, heading = _num(src.get("lat")), _num(src.get("lon")), _num(src.get("heading_deg"))
        code = sign_code if sign_code is not None else src.get("sign_code")
    if not sid:
        raise SignalError("sign without a sign_id")
    for name, v in (("width", width), ("height", height)):
        if v is None or not v > 0:
            raise SignalError(f"sign {sid!r}: signal {name} must be a positive length in metres, got {v!r}")
    if geo:
        lat, lon, heading = _num(geo.get("lat")), _num(geo.get("lon")), _num(geo.get("heading_deg"))
    typ, sub = sign_type(code)
    rec = {
        "sign_id": str(sid), "id": str(sid),
        "name": f"guide_sign_{road or 'unknown'}_{st or 'unknown'}",
        "country": COUNTRY, "countryRevision": COUNTRY_REVISION, "type": typ, "subtype": sub,
        "width": float(width), "height": float(height), "zOffset": z, "hOffset": 0.0,
        "s": _num(s), "t": _num(t), "orientation": "+",
        "lat": lat, "lon": lon, "heading_deg": heading,
    }
    rec["xml"] = _signal_xml(rec, basis=basis, structure_type=st)
    return rec


def _signal_element(rec: Mapping[str, Any], basis: str | None = None,
                    structure_type: str | None = None) -> ET.Element:
    attrs: dict[str, str] = {}
    if rec.get("s") is not None:
        attrs["s"] = _fmt(rec["s"])
    if rec.get("t") is not None:
        attrs["t"] = _fmt(rec["t"])
    attrs.update({"id": str(rec["id"]), "name": str(rec["name"]), "dynamic": "no",
                  "orientation": str(rec["orientation"])})
    if rec.get("zOffset") is not None:
        attrs["zOffset"] = _fmt(rec["zOffset"])
    attrs.update({"country": str(rec["country"]), "countryRevision": str(rec.get("countryRevision") or COUNTRY_REVISION),
                  "type": str(rec["type"]), "subtype": str(rec["subtype"]),
                  "height": _fmt(rec["height"]), "width": _fmt(rec["width"]),
                  "hOffset": _fmt(rec["hOffset"]), "pitch": "0", "roll": "0"})
    el = ET.Element("signal", attrs)
    user = [("signscale:sign_id", rec.get("sign_id"))]
    if structure_type:
        user.append(("signscale:structure_type", structure_type))
    if basis:
        user.append(("signscale:basis", basis))
    for key in ("lat", "lon", "heading_deg"):
        if rec.get(key) is not None:
            user.append((f"signscale:{key}", f"{rec[key]:.8f}" if key != "heading_deg" else f"{rec[key]:.2f}"))
    for code, value in user:
        ET.SubElement(el, "userData", {"code": code, "value": str(value)})
    return el


def _signal_xml(rec: Mapping[str, Any], basis: str | None = None, structure_type: str | None = None) -> str:
    el = _signal_element(rec, basis, structure_type)
    ET.indent(el, space="  ")
    return ET.tostring(el, encoding="unicode")


def signals_xml(records: Iterable[Mapping[str, Any]]) -> str:
    """A ``<signals>`` element (the content of an OpenDRIVE ``<road>``) holding every record's signal.

    Each record's ``xml`` is used as it is (so edits of that column survive); records
    without one are rendered from their fields.
    """
    root = ET.Element("signals")
    for rec in records:
        text = rec.get("xml")
        if text:
            try:
                el = ET.fromstring(text)
            except ET.ParseError as exc:
                raise SignalError(f"signal {rec.get('id')!r}: its xml is not well-formed: {exc}") from None
        else:
            el = _signal_element(rec)
        root.append(el)
    ET.indent(root, space="  ")
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            "<!-- OpenDRIVE 1.7 <signal> records written by signscale; add s and t when placing them "
            "on a road -->\n" + ET.tostring(root, encoding="unicode") + "\n")
