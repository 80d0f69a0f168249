"""Assembly and GLB export: node tree, dimensions in metres, extras, materials, trimesh round trip."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

import assemble_fixtures as fx
from signscale.assemble import (asset_bounds, asset_glb, board_texture, build_asset, export_glb, part_layout,
                                read_asset, spec_from_design, spec_from_estimate, write_asset)
from signscale.assemble.gltf import part_extras, sign_extras, structure_extras
from signscale.assemble.primitives import box, cylinder, quad_xy
from signscale.assemble.texture import TextureError

TYPES = ["roadside", "roadside2", "cantilever_l", "cantilever_f", "gantry"]
MM = 1e-3


def glb_json(data: bytes) -> dict:
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and length == len(data)
    n, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    return json.loads(data[20:20 + n])


def texture_image(h: int = 96, w: int = 128) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[:, :, 2] = 160
    img[: h // 2, : w // 2] = 255  # white top-left quadrant
    return img


@pytest.fixture(params=TYPES)
def spec(request, design_by_type):
    rec = design_by_type[request.param]
    w, h = rec.board_width_mm / 1000 * 1.07, rec.board_height_mm / 1000 * 0.96
    return spec_from_estimate(fx.make_estimate(rec, sign_id=f"sign-{request.param}", w=w, h=h))


def expected_names(s) -> set[str]:
    names = {s.sign_id, "structure", "board", "board_front"}
    names |= {f"column_{i}" for i in range(s.column_count)} | {f"base_plate_{i}" for i in range(s.column_count)}
    names |= {f"arm_{k}" for k in range(s.arm_count)}
    if s.arm_count:
        names |= {f"joint_{j}" for j in range(s.arm_count * s.column_count)} | {"bracket_0", "bracket_1"}
    return names


@pytest.mark.parametrize("textured", [False, True], ids=["plain", "textured"])
def test_asset_carries_names_extras_and_bounds(spec, textured):
    back = read_asset(asset_glb(spec, texture=texture_image() if textured else None))
    assert set(back["nodes"]) == expected_names(spec)
    assert back["extras"][spec.sign_id] == sign_extras(spec, textured=textured)
    assert back["extras"]["structure"] == structure_extras(spec)
    for node in part_layout(spec):
        assert back["extras"][node.name] == part_extras(spec, node), node.name
        assert back["parents"][node.name] == node.parent, node.name
    assert back["parents"]["structure"] == spec.sign_id
    assert back["parents"][spec.sign_id] not in expected_names(spec)  # the root hangs off the scene
    np.testing.assert_allclose(back["bounds"], asset_bounds(spec), atol=1e-6)


@pytest.mark.parametrize("textured", [False, True], ids=["plain", "textured"])
def test_trimesh_scene_edit_and_export_keep_names_extras_and_geometry(spec, textured):
    tex = texture_image() if textured else None
    scene = build_asset(spec, texture=tex)
    direct = read_asset(asset_glb(spec, texture=tex))
    back = read_asset(export_glb(scene))
    assert set(back["nodes"]) == set(direct["nodes"])
    for name, want in direct["extras"].items():  # trimesh's loader adds its own bookkeeping keys
        assert {k: v for k, v in back["extras"][name].items() if k in want} == want, name
    for name, b in direct["node_bounds"].items():
        np.testing.assert_allclose(back["node_bounds"][name], b, atol=1e-6)
    if textured:
        mat = scene.geometry["board_front"].visual.material
        np.testing.assert_array_equal(np.asarray(mat.baseColorTexture.convert("RGB")), tex)
        uv = scene.geometry["board_front"].visual.uv  # OpenGL convention back after the loader's flip
        top = scene.geometry["board_front"].vertices[:, 1] > 0
        assert np.all(uv[top, 1] > 0.5) and np.all(uv[~top, 1] < 0.5)


def test_hierarchy_sign_structure_parts(spec):
    back = read_asset(asset_glb(spec))
    p = back["parents"]
    assert p["structure"] == spec.sign_id and p["board"] == spec.sign_id and p["board_front"] == "board"
    for n in back["nodes"]:
        if n.split("_")[0] in ("column", "arm", "joint", "bracket") or n.startswith("base_plate"):
            assert p[n] == "structure", n


def test_part_bounds_equal_the_input_dimensions(spec):
    nb = read_asset(asset_glb(spec))["node_bounds"]
    size = lambda b: b[1] - b[0]  # noqa: E731
    board = nb["board"]
    np.testing.assert_allclose(size(board), [spec.board_width, spec.board_height, spec.board_thickness], atol=MM)
    assert board[0][1] == pytest.approx(spec.clearance, abs=MM)
    # board edge to column 0 centre (roadside: the board's left edge lies left of the column)
    edge = -board[0][0] if spec.structure_type == "roadside" else board[0][0]
    assert edge == pytest.approx(spec.edge_to_column, abs=MM)
    front = nb["board_front"]
    assert front[0][2] == pytest.approx(board[1][2], abs=MM)  # front face on the +Z side
    for i in range(spec.column_count):
        c = nb[f"column_{i}"]
        np.testing.assert_allclose(size(c), [spec.column_diameter, spec.column_height, spec.column_diameter],
                                   atol=MM)
        assert c[0][1] == pytest.approx(0.0, abs=MM)
        assert nb[f"base_plate_{i}"][0][1] == pytest.approx(0.0, abs=MM)
    if spec.column_count == 2:
        dx = (nb["column_1"][0][0] + nb["column_1"][1][0] - nb["column_0"][0][0] - nb["column_0"][1][0]) / 2
        assert dx == pytest.approx(spec.column_spacing, abs=MM)
    np.testing.assert_allclose((nb["column_0"][0] + nb["column_0"][1])[[0, 2]] / 2, [0.0, 0.0], atol=MM)
    for k in range(spec.arm_count):
        a = nb[f"arm_{k}"]
        np.testing.assert_allclose(size(a), [spec.arm_length, spec.arm_diameter, spec.arm_diameter], atol=MM)
        assert a[0][0] == pytest.approx(0.0, abs=MM)
        assert a[1][1] <= spec.column_height + MM
    if spec.arm_count == 2:
        gap = (nb["arm_0"][0][1] - nb["arm_1"][0][1])
        assert gap == pytest.approx(spec.arm_spacing, abs=MM)


@pytest.mark.parametrize("road, channel", [("general", 2), ("expressway", 1)], ids=["blue", "green"])
def test_board_front_colour_by_road_class(design_by_type, road, channel):
    rec = next(r for r in [design_by_type[t] for t in TYPES] if r.road_class == "general")
    s = spec_from_design(rec)
    from dataclasses import replace
    s = replace(s, road_class=road)
    tree = glb_json(asset_glb(s))
    mats = {m["name"]: m for m in tree["materials"]}
    front = mats[f"signscale_board_front_{road}"]["pbrMetallicRoughness"]["baseColorFactor"]
    assert int(np.argmax(front[:3])) == channel
    steel = mats["signscale_galvanised_steel"]["pbrMetallicRoughness"]
    assert steel.get("metallicFactor", 1.0) == pytest.approx(1.0)
    assert "signscale_board_back_aluminium" in mats
    node_mesh = {n["name"]: tree["meshes"][n["mesh"]] for n in tree["nodes"] if "mesh" in n}
    mat_name = lambda node: tree["materials"][node_mesh[node]["primitives"][0]["material"]]["name"]  # noqa: E731
    assert mat_name("board_front").startswith("signscale_board_front")
    assert mat_name("board") == "signscale_board_back_aluminium"
    assert mat_name("column_0") == "signscale_galvanised_steel"


def test_texture_goes_on_the_front_face_only(spec):
    tree = glb_json(asset_glb(spec, texture=texture_image()))
    assert len(tree["images"]) == 1 and len(tree["textures"]) == 1
    for n in tree["nodes"]:
        if "mesh" not in n:
            continue
        prim = tree["meshes"][n["mesh"]]["primitives"][0]
        mat = tree["materials"][prim["material"]]
        has_tex = "baseColorTexture" in mat.get("pbrMetallicRoughness", {})
        assert has_tex == (n["name"] == "board_front"), n["name"]
        assert ("TEXCOORD_0" in prim["attributes"]) == (n["name"] == "board_front")
        assert "NORMAL" in prim["attributes"]


def test_extras_carry_dimensions_sources_intervals_and_basis(spec):
    ex = read_asset(asset_glb(spec))["extras"]
    root = ex[spec.sign_id]
    assert root["basis"] == spec.basis and root["units"] == "m" and root["structure_type"] == spec.structure_type
    assert root["dimensions_m"]["board_width"] == pytest.approx(spec.board_width)
    assert root["provenance"]["board_width"]["source"] == "detected"
    assert root["provenance"]["board_width"]["interval_m"] == pytest.approx(spec.info("board_width").interval())
    assert root["lat"] is None and root["lon"] is None
    board = ex["board"]
    assert board["source"] == "detected" and board["basis"] == spec.basis
    assert board["dimensions_m"] == pytest.approx({"width": spec.board_width, "height": spec.board_height,
                                                   "thickness": spec.board_thickness})
    assert board["interval_m"]["width"] == pytest.approx(spec.info("board_width").interval())
    col = ex["column_0"]
    assert col["part"] == "column" and col["source"] == "design"
    assert col["dimensions_m"]["height"] == pytest.approx(spec.column_height)
    assert col["role"] == ("leg" if spec.structure_type == "gantry" else "column")
    if spec.arm_count:
        assert ex["arm_0"]["dimensions_m"]["length"] == pytest.approx(spec.arm_length)
        assert ex["joint_0"]["part"] == "joint" and "rule" in ex["joint_0"]
    assert ex["structure"]["dimensions_m"]["clearance"] == pytest.approx(spec.clearance)


def test_asset_bounds_match_the_exported_scene(spec):
    np.testing.assert_allclose(asset_bounds(spec), read_asset(asset_glb(spec))["bounds"], atol=1e-6)


def test_export_is_deterministic(spec):
    assert asset_glb(spec) == asset_glb(spec)


def test_write_asset_is_atomic_and_complete(spec, tmp_path):
    path = tmp_path / "assets" / f"{spec.sign_id}.glb"
    n = write_asset(spec, path)
    assert path.stat().st_size == n and list(path.parent.iterdir()) == [path]
    assert read_asset(path)["nodes"]


def test_part_meshes_are_closed_and_wound_outwards(spec):
    import trimesh

    for node in part_layout(spec):
        m = node.mesh
        v, f, n = m.vertices, m.faces, m.normals
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
        face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert np.all(np.einsum("ij,ij->i", face_n, n[f[:, 0]]) > 0), node.name
        if node.part in ("column", "arm", "joint", "base_plate", "bracket"):
            t = trimesh.Trimesh(v, f, process=True)
            assert t.is_watertight and t.volume > 0, node.name


PRIM_ERRORS = [
    ("box-2d", lambda: box((1.0, 1.0)), "box size"),
    ("box-negative", lambda: box((1.0, -1.0, 1.0)), "box size"),
    ("box-face", lambda: box((1, 1, 1), faces=("+w",)), "unknown box face"),
    ("cyl-radius", lambda: cylinder(0.0, 1.0), "positive"),
    ("cyl-axis", lambda: cylinder(0.1, 1.0, axis="w"), "unknown axis"),
    ("cyl-segments", lambda: cylinder(0.1, 1.0, segments=10), "multiple of 4"),
    ("quad", lambda: quad_xy(0.0, 1.0), "positive"),
]


@pytest.mark.parametrize("name, make, message", PRIM_ERRORS, ids=[p[0] for p in PRIM_ERRORS])
def test_primitives_refuse_bad_sizes(name, make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("axis, along", [("x", 0), ("y", 1), ("z", 2)], ids=["x", "y", "z"])
def test_cylinder_extent_is_exact_on_every_axis(axis, along):
    c = cylinder(0.15, 2.0, axis=axis, start=(1.0, 2.0, 3.0))
    size = c.bounds[1] - c.bounds[0]
    want = np.full(3, 0.3)
    want[along] = 2.0
    np.testing.assert_allclose(size, want, atol=1e-12)
    assert c.bounds[0][along] == pytest.approx([1.0, 2.0, 3.0][along])


@pytest.mark.parametrize("faces", [("+x", "-x", "+y", "-y", "+z", "-z"), ("+x", "-x", "+y", "-y", "-z"), ("-y", "+z")],
                         ids=["all", "no-front", "two"])
def test_box_sides_are_flat_outward_quads_in_the_order_asked(faces):
    size, centre = np.array([0.4, 1.3, 0.07]), np.array([2.0, -1.0, 0.5])
    b = box(size, centre, faces=faces)
    assert b.vertices.shape == (4 * len(faces), 3) and b.faces.shape == (2 * len(faces), 3) and b.uv is None
    for k, name in enumerate(faces):
        axis, sign = "xyz".index(name[1]), 1.0 if name[0] == "+" else -1.0
        quad, nrm = b.vertices[4 * k:4 * k + 4], b.normals[4 * k:4 * k + 4]
        want_n = np.zeros(3)
        want_n[axis] = sign
        assert (nrm == want_n).all()
        assert np.allclose(quad[:, axis], centre[axis] + sign * size[axis] / 2, atol=0)  # the side's plane
        others = [i for i in range(3) if i != axis]  # its 4 corners span the whole side
        assert {tuple(np.round(p[others] - centre[others], 12)) for p in quad} == \
            {(sa * size[others[0]] / 2, sb * size[others[1]] / 2) for sa in (-1, 1) for sb in (-1, 1)}
        for tri in b.faces[2 * k:2 * k + 2]:  # counter-clockwise seen from outside
            p0, p1, p2 = b.vertices[tri]
            assert np.cross(p1 - p0, p2 - p0) @ want_n > 0
    # the cached frame is not shared with the caller: editing one box leaves the next intact
    b.faces[:] = 0
    b.normals[:] = 0
    again = box(size, centre, faces=faces)
    assert again.faces.max() == 4 * len(faces) - 1 and (np.abs(again.normals).sum(axis=1) == 1).all()


def test_board_texture_rectifies_and_orients(spec):
    import cv2

    # a photo with the board seen in perspective: top-left quadrant white, rest blue (BGR)
    board = np.zeros((200, 300, 3), np.uint8)
    board[:] = (160, 60, 20)
    board[:100, :150] = 255
    quad = np.array([[120, 80], [520, 110], [510, 380], [130, 400]], np.float32)
    m = cv2.getPerspectiveTransform(np.float32([[0, 0], [300, 0], [300, 200], [0, 200]]), quad)
    photo = cv2.warpPerspective(board, m, (640, 480), borderValue=(0, 0, 0))
    tex = board_texture(photo, quad, spec)
    th, tw = tex.shape[:2]
    assert tw & (tw - 1) == 0 and th & (th - 1) == 0 and tex.dtype == np.uint8
    assert tex[th // 4, tw // 4].min() > 200                      # white stays top-left
    assert tuple(tex[3 * th // 4, 3 * tw // 4]) == pytest.approx((20, 60, 160), abs=12)  # RGB now


TEX_ERRORS = [
    ("grey-float", lambda: board_texture(np.zeros((10, 10, 3), float), np.zeros((4, 2))), "uint8"),
    ("shape", lambda: board_texture(np.zeros((10,), np.uint8), np.zeros((4, 2))), "H x W"),
    ("quad-size", lambda: board_texture(np.zeros((10, 10, 3), np.uint8), [1, 2, 3]), "4 \\(x, y\\)"),
    ("bow-tie", lambda: board_texture(np.zeros((50, 50, 3), np.uint8), [[0, 0], [40, 40], [40, 0], [0, 40]]),
     "self-intersecting"),
    ("nan", lambda: board_texture(np.zeros((50, 50, 3), np.uint8), [[0, 0], [40, np.nan], [40, 40], [0, 40]]),
     "non-finite"),
    ("channels", lambda: board_texture(np.zeros((50, 50, 3), np.uint8), [[0, 0], [40, 0], [40, 40], [0, 40]],
                                       channels="hsv"), "channels"),
]


@pytest.mark.parametrize("name, call, message", TEX_ERRORS, ids=[t[0] for t in TEX_ERRORS])
def test_board_texture_errors(name, call, message):
    with pytest.raises(TextureError, match=message):
        call()


def test_bad_texture_array_is_refused(spec):
    with pytest.raises(ValueError, match="texture must be"):
        build_asset(spec, texture=np.zeros((4, 4), np.uint8))


def test_every_catalog_record_assembles_at_any_plausible_board_size(designs):
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from signscale.assemble import SpecError

    ids = sorted(designs)

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(st.sampled_from(ids), st.floats(0.6, 1.6), st.floats(0.6, 1.6))
    def check(did, kw, kh):
        rec = designs[did]
        est = fx.make_estimate(rec, w=rec.board_width_m * kw, h=rec.board_height_m * kh)
        try:
            spec = spec_from_estimate(est)
        except SpecError as exc:  # only a board that no longer fits its gantry may be refused
            assert rec.structure_type == "gantry" and "between the legs" in str(exc)
            return
        b = asset_bounds(spec)
        board = [n for n in part_layout(spec) if n.name == "board"][0]
        assert board.dimensions["width"] == pytest.approx(rec.board_width_m * kw)
        assert b[0][1] == pytest.approx(0.0) and b[1][1] >= spec.clearance + spec.board_height - 1e-9

    check()
