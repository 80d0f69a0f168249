"""A detected board quad the sizing engine refuses as off the board's edges is refined again with
wider bands (build.pipeline.estimate_detected_sign)."""

from __future__ import annotations

import numpy as np
import pytest

from signscale.build.pipeline import QUAD_RESCUE_SEARCH_PX, estimate_detected_sign, load_resources, requad
from signscale.geometry.homography import apply_homography, board_homography
from signscale.size import estimate_sign
from signscale.size.model import Observation, SignObservation

#: A bundled sample; its detected quad, with the right edge moved 9 px inside the board (as the
#: detector's quad was before its refinement's ground-colour test), stops short of the edge.
SHORT_QUAD = "synth-2024-000007.jpg"
SHORT_BY_PX = 9.0


def test_requad_keeps_the_board_frame_parts_where_they_were_in_the_photo():
    old = np.array([[100.0, 80.0], [420.0, 95.0], [410.0, 260.0], [95.0, 250.0]])
    new = old + np.array([[-3.0, -2.0], [9.0, -1.0], [8.0, 4.0], [-2.0, 3.0]])
    arrow = Observation("arrow", [[0.1, 0.2], [0.3, 0.2], [0.3, 0.6], [0.1, 0.6]], "board", part_id="a")
    column = Observation("column", [[40, 100], [50, 100], [50, 500], [40, 500]], "image", part_id="c")
    obs = SignObservation("s", Observation("board", old, "image", 0.9, part_id="b"), [arrow, column], 1280, 720)
    moved = requad(obs, new)
    np.testing.assert_array_equal(moved.board.quad, new)
    assert moved.board.part_id == "b" and moved.board.confidence == 0.9 and moved.board.source == "detected"
    a, c = moved.parts
    assert a.frame == "image" and a.part_id == "a"
    np.testing.assert_allclose(a.quad, apply_homography(board_homography(old), arrow.quad))
    assert c is column  # image-frame parts stay as they are
    np.testing.assert_array_equal(obs.board.quad, old)  # the original is not changed
    assert moved.board.attributes == {"quad_source": "rescued"} and obs.board.attributes == {}


@pytest.fixture(scope="module")
def short_quad_sign(shipped_models, sample_images):
    from signscale.build.cameras import read_camera_file
    from signscale.build.load import decode_image

    r = load_resources(shipped_models)
    img = decode_image((sample_images / SHORT_QUAD).read_bytes(), SHORT_QUAD)
    cam = read_camera_file(sample_images.parent / "cameras.csv").camera_for(SHORT_QUAD, img.width, img.height)
    obs = r["stages"].detect(img.bgr)
    assert len(obs) == 1
    short = np.asarray(obs[0].board.quad, float).copy()
    short[[1, 2], 0] -= SHORT_BY_PX  # TR and BR: the right edge inside the board
    return requad(obs[0], short), cam, r, img.bgr


def test_a_quad_short_of_the_board_edge_is_refined_again_and_sized(short_quad_sign):
    obs, cam, r, img = short_quad_sign
    args = (cam, r["parts_catalog"], r["design_catalog"], img)
    plain = estimate_sign(obs, *args, config=r["sizing_config"])
    assert plain.basis == "failed:board_quad_off_edges"
    est = estimate_detected_sign(obs, *args, config=r["sizing_config"])
    assert est.status != "failed"
    rescue = est.basis_detail["quad_rescue"]
    assert rescue["search_px"] in QUAD_RESCUE_SEARCH_PX and "right" in rescue["refused_because"]
    np.testing.assert_allclose(rescue["refused_quad"], obs.board.quad, atol=0.01)
    board = next(p for p in est.parts if p.part == "board")
    assert np.abs(board.quad - obs.board.quad).max() > 3  # the sized quad is the new one
    assert est.basis_detail["board_quad_check"]["verdict"] != "off_edges"


def test_a_quad_that_stays_off_keeps_its_refusal_with_the_bands_tried(short_quad_sign, monkeypatch):
    import signscale.build.pipeline as pipeline

    obs, cam, r, img = short_quad_sign
    monkeypatch.setattr(pipeline, "QUAD_RESCUE_SEARCH_PX", (1.0,))  # too narrow to reach the edge
    est = estimate_detected_sign(obs, cam, r["parts_catalog"], r["design_catalog"], img, config=r["sizing_config"])
    assert est.basis == "failed:board_quad_off_edges"
    assert [t["search_px"] for t in est.basis_detail["quad_rescue"]["tried"]] == [1.0]


def test_an_accepted_quad_is_not_refined_again(short_quad_sign, monkeypatch):
    import signscale.detect.corners as corners

    obs, cam, r, img = short_quad_sign
    est = estimate_detected_sign(obs, cam, r["parts_catalog"], r["design_catalog"], img, config=r["sizing_config"])
    board = next(p for p in est.parts if p.part == "board")
    good = requad(obs, board.quad)
    monkeypatch.setattr(corners, "refine_board_quad", lambda *a, **k: pytest.fail("refined again"))
    again = estimate_detected_sign(good, cam, r["parts_catalog"], r["design_catalog"], img, config=r["sizing_config"])
    assert again.status != "failed" and "quad_rescue" not in again.basis_detail


def _fake_engine(monkeypatch, second_check):
    """estimate_sign refusing the detected quad, then answering ``second_check`` for the
    refined-again one; refine_board_quad always refining (by 5 px)."""
    import signscale.detect.corners as corners
    import signscale.size as size
    from signscale.size.model import SignEstimate

    calls = []

    def estimate(obs, *a, **k):
        calls.append(obs)
        if len(calls) == 1:
            return SignEstimate(obs.sign_id, "failed", "failed:board_quad_off_edges",
                                basis_detail={"error": "board quad not on the board's edges (right: …)"})
        return SignEstimate(obs.sign_id, "ok", "parts:text_line", basis_detail={"board_quad_check": second_check})

    class Refined:
        status, reason, shift_px = "refined", "", np.full(4, 5.0)

        def __init__(self, quad):
            self.quad = np.asarray(quad, float) + 5.0

    monkeypatch.setattr(size, "estimate_sign", estimate)
    monkeypatch.setattr(corners, "refine_board_quad", lambda img, quad, search_px: Refined(quad))
    return calls


def _edges(inside):
    return {name: {"inside": v, "outside": 0.0, "off": False} for name, v in zip(("top", "right", "bottom", "left"),
                                                                                inside)}


@pytest.mark.parametrize("check,taken", [
    pytest.param({"verdict": "consistent", "edges": _edges([0.9, 0.8, 0.95, 0.7])}, True, id="clear"),
    pytest.param({"verdict": "consistent", "edges": _edges([0.9, 0.55, 0.95, 0.7])}, False, id="one-edge-weak"),
    pytest.param({"verdict": "consistent", "edges": _edges([0.9, None, 0.95, 0.7])}, True, id="edge-outside-photo"),
    pytest.param({"verdict": "consistent", "edges": _edges([None] * 4)}, False, id="nothing-checked"),
    pytest.param({"verdict": "unchecked", "edges": {}}, False, id="unchecked"),
])
def test_a_refined_again_quad_needs_a_clear_check(monkeypatch, check, taken):
    calls = _fake_engine(monkeypatch, check)
    obs = SignObservation("s", Observation("board", [[100, 80], [420, 95], [410, 260], [95, 250]], "image"), [],
                          1280, 720)
    est = estimate_detected_sign(obs, None, [], [], np.zeros((720, 1280, 3), np.uint8))
    assert len(calls) == 1 + len(QUAD_RESCUE_SEARCH_PX) if not taken else len(calls) == 2
    if taken:
        assert est.status == "ok" and est.basis_detail["quad_rescue"]["search_px"] == QUAD_RESCUE_SEARCH_PX[0]
    else:
        assert est.basis == "failed:board_quad_off_edges"
        assert all("quad check" in t["outcome"] for t in est.basis_detail["quad_rescue"]["tried"])


def test_the_texture_is_cut_from_the_quad_the_sign_was_sized_on(short_quad_sign, shipped_models, tmp_path,
                                                                 monkeypatch):
    import signscale.assemble as assemble
    from signscale.build.cameras import CameraTable
    from signscale.build.pipeline import BuildContext, _assemble
    from signscale.build.load import LoadedImage
    from signscale.workspace import RunDir

    obs, cam, r, img = short_quad_sign
    est = estimate_detected_sign(obs, cam, r["parts_catalog"], r["design_catalog"], img, config=r["sizing_config"])
    seen = []
    real = assemble.board_texture
    monkeypatch.setattr(assemble, "board_texture", lambda bgr, quad, spec: seen.append(quad) or real(bgr, quad, spec))
    ctx = BuildContext(run=RunDir(tmp_path / "out"), models_dir=shipped_models, cameras=CameraTable(), texture=True)
    _assemble(est, LoadedImage(bgr=img, exif={}), obs, ctx)
    board = next(p for p in est.parts if p.part == "board")
    np.testing.assert_array_equal(seen[0], board.quad)
