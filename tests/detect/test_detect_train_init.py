"""`signscale train --init`: resolving the starting checkpoint (no training here)."""

from __future__ import annotations

import pytest

from flows.train_detector import _init_weights


def test_init_from_registry_model_id(tmp_path):
    (tmp_path / "scene-1").mkdir()
    (tmp_path / "scene-1" / "best.pt").write_bytes(b"x")
    parent, ckpt = _init_weights("scene-1", str(tmp_path))
    assert parent == "scene-1" and ckpt == tmp_path / "scene-1" / "best.pt"
    parent, ckpt = _init_weights("scene-1", str(tmp_path / "registry.parquet"))
    assert ckpt == tmp_path / "scene-1" / "best.pt"


def test_init_from_checkpoint_path(tmp_path):
    p = tmp_path / "m7" / "best.pt"
    p.parent.mkdir()
    p.write_bytes(b"x")
    assert _init_weights(str(p), str(tmp_path)) == ("m7", p)


@pytest.mark.parametrize("init", [pytest.param("nope", id="unknown-id"), pytest.param("missing/best.pt", id="missing-pt")])
def test_init_unknown_is_refused(tmp_path, init):
    with pytest.raises(FileNotFoundError, match="--init"):
        _init_weights(init, str(tmp_path))
