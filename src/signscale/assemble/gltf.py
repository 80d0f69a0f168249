"""glTF 2.0 export of an assembled sign: one named node per part, PBR materials, node extras.

The GLB (binary glTF) written by :func:`asset_glb` (numpy and JSON, no trimesh) has

* the node tree of :mod:`signscale.assemble.layout`: ``<sign_id>`` → ``board`` (→
  ``board_front``), ``structure`` → ``column_i``, ``base_plate_i``, ``arm_k``, ``joint_j``,
  ``bracket_b``; every node carries a translation only (no rotation or scale);
* metres, +Y up, board front facing +Z, origin at the foot of column 0 on the road;
* metallic-roughness PBR materials (:data:`MATERIALS`): the board front in the road class's
  colour (guide blue / guide green, or the rectified photo of the board as its base-colour
  texture), the board back and edges in aluminium grey, the structure in galvanised steel;
* node ``extras`` (JSON) as described by :func:`part_extras` and :func:`sign_extras`.

trimesh keeps node extras as graph-edge ``metadata`` when a GLB is loaded back
(:func:`read_asset` reads them).
"""

from __future__ import annotations

import io
import math
import os
from typing import Any

import numpy as np

from ..schema import atomic_write_bytes
from .layout import PartNode, layout
from .spec import DIMENSIONS, StructureSpec, spec_to_dict

#: Version tag written into every asset's root extras.
ASSET_FORMAT = "signscale-asset-1"

#: sRGB colours (display values; converted to linear for glTF's baseColorFactor).
#: Guide blue / green: values implementers use for rendering (standards.md §2.3, not official).
BOARD_SRGB = {"general": (0x1D, 0x4F, 0x9C), "expressway": (0x0A, 0x7D, 0x4F)}
BACK_SRGB = (0xA8, 0xAB, 0xAE)     # bare aluminium plate
STEEL_SRGB = (0xB4, 0xB8, 0xBB)    # hot-dip galvanised steel

#: material key → (name, metallic, roughness)
MATERIALS = {
    "board_front": ("signscale_board_front", 0.0, 0.55),
    "board_back": ("signscale_board_back_aluminium", 0.8, 0.5),
    "steel": ("signscale_galvanised_steel", 1.0, 0.45),
}


def srgb_to_linear(rgb) -> np.ndarray:
    """sRGB 0–255 triplet → linear 0–1 (the colour space of glTF's ``baseColorFactor``)."""
    c = np.asarray(rgb, dtype=float) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _texture_image(texture: np.ndarray) -> np.ndarray:
    """``texture`` as a contiguous H × W × 3 uint8 RGB array (alpha dropped, 0–1 floats scaled)."""
    arr = np.asarray(texture)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.shape[0] < 2 or arr.shape[1] < 2:
        raise ValueError(f"texture must be an H x W x 3 (RGB) or x 4 (RGBA) image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating) and np.nanmax(arr) <= 1.0:
            arr = np.clip(arr * 255.0 + 0.5, 0, 255)
        arr = np.clip(arr, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(arr[:, :, :3])


def _clean(v: Any) -> Any:
    """JSON-safe value: numpy scalars → Python, NaN → None."""
    t = type(v)  # exact built-in types first (the bulk of an asset's extras), then subclasses / numpy
    if t is str or t is int or t is bool or v is None:
        return v
    if t is float:
        return v if math.isfinite(v) else None
    if t is dict:
        return {str(k): _clean(x) for k, x in v.items()}
    if t is list or t is tuple:
        return [_clean(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (np.floating, float)):
        f = float(v)
        return f if np.isfinite(f) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, (str, int, bool)) or v is None:
        return v
    return str(v)


def part_extras(spec: StructureSpec, node: PartNode) -> dict[str, Any]:
    """Extras of a part node.

    Keys: ``sign_id``, ``part`` (class), ``role``, ``index``, ``dimensions_m`` (the part's
    own sizes), ``source`` (``detected`` / ``design`` / ``annotated`` for the part),
    ``sources`` (per dimension key), ``interval_m`` (dimension key → [lo, hi], only where
    known), ``basis`` (the sign's basis string) and, for derived parts, ``rule``.
    """
    sources, intervals = {}, {}
    for key, dim in node.dims_from.items():
        info = spec.info(dim)
        sources[key] = info.source
        iv = info.interval()
        if iv is not None:
            intervals[key] = iv
    cls = "board" if node.part == "board_front" else node.part
    src = spec.part_source(cls) if cls in ("board", "column", "arm") else "design"
    out = {"sign_id": spec.sign_id, "part": node.part, "role": node.role, "index": node.index,
           "dimensions_m": node.dimensions, "source": src, "sources": sources, "interval_m": intervals,
           "basis": spec.basis}
    out.update(node.extra)
    return _clean(out)


def sign_extras(spec: StructureSpec, *, textured: bool = False) -> dict[str, Any]:
    """Extras of the root (sign) node: the whole spec, its provenance and the frame conventions."""
    d = spec_to_dict(spec)
    prov = {}
    for dim in DIMENSIONS:
        if getattr(spec, dim) is None:
            continue
        info = spec.info(dim)
        prov[dim] = {"source": info.source, "interval_m": info.interval(), "note": info.note}
    out = {
        "format": ASSET_FORMAT,
        "sign_id": spec.sign_id, "structure_type": spec.structure_type, "road_class": spec.road_class,
        "design_id": spec.design_id, "status": spec.status,
        "basis": spec.basis, "basis_detail": d["basis_detail"],
        "dimensions_m": spec.dims(), "column_count": spec.column_count, "arm_count": spec.arm_count,
        "provenance": prov,
        "lat": spec.lat, "lon": spec.lon, "heading_deg": spec.heading_deg,
        "units": "m", "up": "+Y", "front": "+Z",
        "origin": "foot of column_0 (axis) on the road surface; +X to the right seen from the front",
        "textured": bool(textured),
    }
    return _clean(out)


def structure_extras(spec: StructureSpec) -> dict[str, Any]:
    """Extras of the ``structure`` node: type, counts and the placement dimensions."""
    dims = {k: getattr(spec, k) for k in ("column_spacing", "arm_spacing", "edge_to_column", "clearance")}
    sources = {k: spec.info(k).source for k, v in dims.items() if v is not None}
    intervals = {k: spec.info(k).interval() for k, v in dims.items()
                 if v is not None and spec.info(k).interval() is not None}
    return _clean({"sign_id": spec.sign_id, "part": "structure", "structure_type": spec.structure_type,
                   "column_count": spec.column_count, "arm_count": spec.arm_count, "design_id": spec.design_id,
                   "dimensions_m": dims, "sources": sources, "interval_m": intervals, "basis": spec.basis})


#: glTF constants: component types, buffer-view targets, primitive mode.
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TRIANGLES = 4


def _material_json(key: str, road_class: str, textured: bool) -> dict[str, Any]:
    """The glTF material of ``key`` (the board front refers to texture 0 when ``textured``)."""
    name, metallic, rough = MATERIALS[key]
    pbr: dict[str, Any] = {"metallicFactor": metallic, "roughnessFactor": rough}
    if key == "board_front" and textured:
        name = f"{name}_photo"
        pbr.update(baseColorFactor=[1.0, 1.0, 1.0, 1.0], baseColorTexture={"index": 0})
    else:
        if key == "board_front":
            rgb, name = BOARD_SRGB[road_class], f"{name}_{road_class}"
        else:
            rgb = BACK_SRGB if key == "board_back" else STEEL_SRGB
        pbr["baseColorFactor"] = [float(c) for c in srgb_to_linear(rgb)] + [1.0]
    return {"name": name, "pbrMetallicRoughness": pbr, "doubleSided": False}


class _BinChunk:
    """The GLB's binary chunk: buffer views appended at 4-byte boundaries."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []
        self.size = 0
        self.views: list[dict[str, Any]] = []

    def view(self, data: bytes, target: int | None = None) -> int:
        pad = (-self.size) % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        v: dict[str, Any] = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            v["target"] = target
        self.parts.append(data)
        self.size += len(data)
        self.views.append(v)
        return len(self.views) - 1


def _accessor(acc: list, binc: _BinChunk, arr: np.ndarray, kind: str, target: int, bounds: bool = False) -> int:
    comp = _UINT if arr.dtype == np.uint32 else _FLOAT
    a: dict[str, Any] = {"bufferView": binc.view(arr.tobytes(), target), "componentType": comp,
                         "count": int(arr.shape[0]) if kind != "SCALAR" else int(arr.size), "type": kind}
    if bounds:  # glTF requires min / max on POSITION
        a["min"], a["max"] = arr.min(axis=0).tolist(), arr.max(axis=0).tolist()
    acc.append(a)
    return len(acc) - 1


def asset_glb(spec: StructureSpec, *, texture: np.ndarray | None = None) -> bytes:
    """``spec``'s asset as GLB bytes (see the module docstring for the layout), written directly.

    The glTF JSON and binary chunk are built from :func:`~signscale.assemble.layout.layout`'s
    primitives with numpy: per part one node (translation only, extras), one mesh with
    ``POSITION``, ``NORMAL`` (and ``TEXCOORD_0`` on a textured board front; glTF's v runs
    down, so ``v = 1 − v`` of the primitives' OpenGL UVs) and ``uint32`` indices, each in its
    own buffer view with its GL target; the texture is embedded as PNG. No trimesh: this is
    the build's hot path (about 3× faster than assembling a ``trimesh.Scene`` and exporting it).

    Args:
        spec: the sign's structure spec.
        texture: optional RGB(A) uint8 image of the board front (see :func:`build_asset`).
    """
    import json

    import cv2

    tex = None if texture is None else _texture_image(texture)
    nodes_out: list[dict[str, Any]] = [
        {"name": spec.sign_id, "extras": sign_extras(spec, textured=tex is not None)},
        {"name": "structure", "extras": structure_extras(spec)},
    ]
    index = {spec.sign_id: 0, "structure": 1}
    children: dict[int, list[int]] = {0: [1]}
    meshes: list[dict[str, Any]] = []
    accessors: list[dict[str, Any]] = []
    binc = _BinChunk()
    mat_index: dict[str, int] = {}
    materials: list[dict[str, Any]] = []
    for node in layout(spec):
        m = node.mesh
        textured = node.material == "board_front" and tex is not None and m.uv is not None
        if node.material not in mat_index:
            mat_index[node.material] = len(materials)
            materials.append(_material_json(node.material, spec.road_class, tex is not None))
        attrs = {"POSITION": _accessor(accessors, binc, np.asarray(m.vertices, np.float32), "VEC3", _ARRAY_BUFFER,
                                       bounds=True),
                 "NORMAL": _accessor(accessors, binc, np.asarray(m.normals, np.float32), "VEC3", _ARRAY_BUFFER)}
        if textured:
            uv = np.asarray(m.uv, np.float32).copy()
            uv[:, 1] = 1.0 - uv[:, 1]
            attrs["TEXCOORD_0"] = _accessor(accessors, binc, uv, "VEC2", _ARRAY_BUFFER)
        ind = _accessor(accessors, binc, np.ascontiguousarray(m.faces, np.uint32).reshape(-1), "SCALAR",
                        _ELEMENT_ARRAY_BUFFER)
        meshes.append({"name": node.name, "primitives": [{"attributes": attrs, "indices": ind, "mode": _TRIANGLES,
                                                         "material": mat_index[node.material]}]})
        index[node.name] = len(nodes_out)
        children.setdefault(index[node.parent], []).append(index[node.name])
        nodes_out.append({"name": node.name, "mesh": len(meshes) - 1,
                          "translation": [float(v) for v in node.translation], "extras": part_extras(spec, node)})
    for i, kids in children.items():
        nodes_out[i]["children"] = kids
    tree: dict[str, Any] = {
        "asset": {"version": "2.0", "generator": "signscale",
                  "extras": {"format": ASSET_FORMAT, "units": "m", "up": "+Y", "front": "+Z"}},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": nodes_out, "meshes": meshes, "materials": materials,
        "accessors": accessors,
    }
    if tex is not None:
        ok, png = cv2.imencode(".png", cv2.cvtColor(tex, cv2.COLOR_RGB2BGR))
        if not ok:  # pragma: no cover - PNG encoding of a uint8 RGB image does not fail
            raise ValueError("could not encode the board texture as PNG")
        tree.update(images=[{"bufferView": binc.view(png.tobytes()), "mimeType": "image/png"}],
                    samplers=[{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
                    textures=[{"source": 0, "sampler": 0}])
    tree["bufferViews"] = binc.views
    bin_data = b"".join(binc.parts)
    bin_data += b"\0" * ((-len(bin_data)) % 4)
    tree["buffers"] = [{"byteLength": len(bin_data)}]
    js = json.dumps(tree, separators=(",", ":"), allow_nan=False).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    total = 12 + 8 + len(js) + 8 + len(bin_data)
    return b"".join([b"glTF", (2).to_bytes(4, "little"), total.to_bytes(4, "little"),
                     len(js).to_bytes(4, "little"), b"JSON", js,
                     len(bin_data).to_bytes(4, "little"), b"BIN\0", bin_data])


def build_asset(spec: StructureSpec, *, texture: np.ndarray | None = None):
    """``spec``'s asset as a ``trimesh.Scene`` (for inspecting or editing it in Python).

    Args:
        spec: the sign's structure spec.
        texture: optional RGB(A) uint8 image (H × W × 3/4) of the board front, e.g. from
            :func:`signscale.assemble.texture.board_texture`; it covers the whole front face
            (left edge = u 0, top edge = image row 0).

    Returns:
        The scene of :func:`asset_glb`'s GLB, loaded by trimesh: its graph holds the named
        nodes, their extras as edge ``metadata``.
    """
    import trimesh

    return trimesh.load(io.BytesIO(asset_glb(spec, texture=texture)), file_type="glb", force="scene")


def export_glb(scene) -> bytes:
    """A (possibly edited) ``trimesh.Scene`` of an asset as GLB bytes, by trimesh's exporter
    (normals included; root ``asset.extras`` names the format). Assets are written by
    :func:`asset_glb`; this is for scenes changed in Python."""
    from trimesh.exchange.gltf import export_glb as _export

    def _post(tree: dict) -> None:
        tree.setdefault("asset", {})["generator"] = "signscale (trimesh)"
        tree["asset"]["extras"] = {"format": ASSET_FORMAT, "units": "m", "up": "+Y", "front": "+Z"}
        _set_buffer_view_targets(tree)

    return _export(scene, include_normals=True, tree_postprocessor=_post)


def _set_buffer_view_targets(tree: dict) -> None:
    """Mark vertex / index buffer views with their GL target (the validator's hint otherwise)."""
    accessors = tree.get("accessors", [])
    views = tree.get("bufferViews", [])

    def mark(acc_index: int, target: int) -> None:
        view = accessors[acc_index].get("bufferView")
        if view is not None and "byteStride" not in views[view]:
            views[view]["target"] = target

    for mesh in tree.get("meshes", []):
        for prim in mesh.get("primitives", []):
            for acc in prim.get("attributes", {}).values():
                mark(acc, _ARRAY_BUFFER)
            if "indices" in prim:
                mark(prim["indices"], _ELEMENT_ARRAY_BUFFER)


def write_asset(spec: StructureSpec, path: str | os.PathLike, texture: np.ndarray | None = None) -> int:
    """Write ``spec``'s GLB (:func:`asset_glb`) to ``path`` atomically; returns the byte count."""
    data = asset_glb(spec, texture=texture)
    atomic_write_bytes(path, data)
    return len(data)


def read_asset(source: str | os.PathLike | bytes) -> dict[str, Any]:
    """Load a GLB with trimesh and return what the asset promises.

    Returns:
        ``{"nodes": [names in graph order], "parents": {node: parent}, "extras": {node:
        extras dict}, "bounds": (2, 3) world bounds, "node_bounds": {geometry node: (2, 3)
        world bounds}}``.
    """
    import trimesh

    if isinstance(source, (bytes, bytearray)):
        scene = trimesh.load(io.BytesIO(bytes(source)), file_type="glb", force="scene")
    else:
        scene = trimesh.load(str(source), file_type="glb", force="scene")
    g = scene.graph
    base = g.base_frame
    nodes = [n for n in g.nodes if n != base]
    parents = {}
    extras = {}
    for n in nodes:
        parent = g.transforms.parents.get(n)
        parents[n] = parent
        meta = g.transforms.edge_data.get((parent, n), {}).get("metadata")
        if meta:
            extras[n] = dict(meta)
    node_bounds = {}
    for n in g.nodes_geometry:
        tf, geom = g[n]
        mesh = scene.geometry[geom]
        v = trimesh.transform_points(mesh.vertices, tf)
        node_bounds[n] = np.array([v.min(axis=0), v.max(axis=0)])
    return {"nodes": nodes, "parents": parents, "extras": extras, "bounds": np.asarray(scene.bounds),
            "node_bounds": node_bounds}
