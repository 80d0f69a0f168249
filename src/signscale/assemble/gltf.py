"""glTF 2.0 export of an assembled sign: one named node per part, PBR materials, node extras.

The GLB (binary glTF) written by :func:`export_glb` has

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


def _material(key: str, road_class: str, texture_image=None):
    from trimesh.visual.material import PBRMaterial

    name, metallic, rough = MATERIALS[key]
    if key == "board_front":
        if texture_image is not None:
            return PBRMaterial(name=f"{name}_photo", baseColorTexture=texture_image,
                               baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=metallic,
                               roughnessFactor=rough)
        rgb = BOARD_SRGB[road_class]
        name = f"{name}_{road_class}"
    elif key == "board_back":
        rgb = BACK_SRGB
    else:
        rgb = STEEL_SRGB
    return PBRMaterial(name=name, baseColorFactor=list(srgb_to_linear(rgb)) + [1.0],
                       metallicFactor=metallic, roughnessFactor=rough)


def _texture_image(texture: np.ndarray):
    from PIL import Image

    arr = np.asarray(texture)
    if arr.ndim != 3 or arr.shape[2] not in (3, 4) or arr.shape[0] < 2 or arr.shape[1] < 2:
        raise ValueError(f"texture must be an H x W x 3 (RGB) or x 4 (RGBA) image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        if np.issubdtype(arr.dtype, np.floating) and np.nanmax(arr) <= 1.0:
            arr = np.clip(arr * 255.0 + 0.5, 0, 255)
        arr = np.clip(arr, 0, 255).astype(np.uint8)
    return Image.fromarray(np.ascontiguousarray(arr[:, :, :3]), mode="RGB")


def _clean(v: Any) -> Any:
    """JSON-safe value: numpy scalars → Python, NaN → None."""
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


def build_asset(spec: StructureSpec, *, texture: np.ndarray | None = None):
    """Assemble ``spec`` into a ``trimesh.Scene`` (see the module docstring for the layout).

    Args:
        spec: the sign's structure spec.
        texture: optional RGB(A) uint8 image (H × W × 3/4) of the board front, e.g. from
            :func:`signscale.assemble.texture.board_texture`; it covers the whole front face
            (left edge = u 0, top edge = image row 0).

    Returns:
        A ``trimesh.Scene`` whose graph holds the named nodes with their extras.
    """
    import trimesh
    from trimesh.visual.texture import TextureVisuals

    tex_img = None if texture is None else _texture_image(texture)
    mats = {k: _material(k, spec.road_class, tex_img if k == "board_front" else None) for k in MATERIALS}
    scene = trimesh.Scene()
    graph = scene.graph
    eye = np.eye(4)
    graph.update(frame_to=spec.sign_id, frame_from=scene.graph.base_frame, matrix=eye,
                 metadata=sign_extras(spec, textured=tex_img is not None))
    graph.update(frame_to="structure", frame_from=spec.sign_id, matrix=eye, metadata=structure_extras(spec))
    for node in layout(spec):
        m = node.mesh
        uv = m.uv if (node.material == "board_front" and tex_img is not None) else None
        mesh = trimesh.Trimesh(vertices=m.vertices, faces=m.faces, vertex_normals=m.normals, process=False,
                               visual=TextureVisuals(uv=uv, material=mats[node.material]))
        tf = eye.copy()
        tf[:3, 3] = node.translation
        scene.add_geometry(mesh, node_name=node.name, geom_name=node.name, parent_node_name=node.parent,
                           transform=tf, metadata=part_extras(spec, node))
    return scene


def export_glb(scene) -> bytes:
    """The scene as GLB bytes (normals included; root ``asset.extras`` names the format)."""
    from trimesh.exchange.gltf import export_glb as _export

    def _post(tree: dict) -> None:
        tree.setdefault("asset", {})["generator"] = "signscale (trimesh)"
        tree["asset"]["extras"] = {"format": ASSET_FORMAT, "units": "m", "up": "+Y", "front": "+Z"}
        _set_buffer_view_targets(tree)

    return _export(scene, include_normals=True, tree_postprocessor=_post)


_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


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
    """Build, export and write ``spec``'s GLB to ``path`` atomically; returns the byte count."""
    data = export_glb(build_asset(spec, texture=texture))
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
