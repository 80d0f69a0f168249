"""Part-level metric 3D assets of a sign (paper §3.3) and the simulator hand-off.

Pipeline: a :class:`StructureSpec` (from a sizing estimate, a design record or the run's
tables) → :func:`part_layout` (parametric primitives placed by the design rules) →
:func:`asset_glb` / :func:`write_asset` (glTF 2.0 binary, one named node per part, PBR
materials, extras; :func:`build_asset` loads it as a ``trimesh.Scene`` for editing, and
:func:`export_glb` writes an edited scene back). Alongside:
:func:`signal_record` / :func:`signals_xml` (OpenDRIVE ``<signal>``), :func:`geo_place` /
:func:`read_exif_gps` (position from EXIF GPS + PnP) and :func:`board_texture` (the
rectified board photo for the board's front face).

Asset frame: metres, +Y up, board front facing +Z, origin at the foot of column 0 on the
road surface (see :mod:`signscale.assemble.layout`).
"""

from .geo import geo_place, offset_latlon, read_exif_gps
from .gltf import ASSET_FORMAT, MATERIALS, asset_glb, build_asset, export_glb, read_asset, write_asset
from .layout import PartNode, asset_bounds
from .layout import layout as part_layout  # keeps signscale.assemble.layout the module
from .signals import SignalError, sign_type, signal_record, signals_xml
from .spec import (DIMENSIONS, ROW_OVERRIDES, DimInfo, SpecError, StructureSpec, spec_from_design,
                   spec_from_estimate, spec_from_rows, spec_to_dict)
from .texture import TextureError, board_texture

__all__ = [
    "ASSET_FORMAT", "DIMENSIONS", "MATERIALS", "ROW_OVERRIDES", "DimInfo", "PartNode", "SignalError", "SpecError",
    "StructureSpec", "TextureError", "asset_bounds", "asset_glb", "board_texture", "build_asset", "export_glb", "geo_place",
    "offset_latlon", "part_layout", "read_asset", "read_exif_gps", "sign_type", "signal_record", "signals_xml",
    "spec_from_design", "spec_from_estimate", "spec_from_rows", "spec_to_dict", "write_asset",
]
