"""Untrusted files: model files never unpickle code, ONNX files cannot reach outside their folder,
paths from inputs stay inside their root, and the source holds no unsafe loader."""

from __future__ import annotations

import ast
import pickle
from pathlib import Path

import numpy as np
import pytest
from rel_helpers import REPO

from signscale.workspace import PathEscapeError, safe_join


class _Payload:
    """Unpickling this creates the marker file: proof that code ran."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def _torch_zip(path: Path, marker: Path) -> None:
    torch = pytest.importorskip("torch", reason="the train extra (torch) is not installed")

    torch.save({"format": "signscale-yolo-state-v1", "state_dict": _Payload(marker)}, path)


def _raw_pickle(path: Path, marker: Path) -> None:
    path.write_bytes(pickle.dumps({"format": "signscale-yolo-state-v1", "x": _Payload(marker)}, protocol=2))


@pytest.mark.parametrize("writer", [_torch_zip, _raw_pickle], ids=["torch-zip", "raw-pickle"])
def test_weights_file_with_code_is_refused_without_running_it(writer, tmp_path):
    pytest.importorskip("torch", reason="the train extra (torch) is not installed")
    from signscale.detect.onnx import ModelError
    from signscale.detect.torch_backend import TorchDetector, load_state

    marker = tmp_path / "pwned"
    pt = tmp_path / "weights.pt"
    writer(pt, marker)
    assert not marker.exists()
    with pytest.raises(ModelError, match="weights-only"):
        load_state(pt)
    with pytest.raises(ModelError):
        TorchDetector.load(pt)  # trusted=False is the default
    assert not marker.exists(), "loading a model file ran code from it"


def _onnx_with_external(tmp_path: Path, location: str) -> Path:
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper

    w = numpy_helper.from_array(np.zeros(4, np.float32), "W")
    w.data_location = TensorProto.EXTERNAL
    w.ClearField("raw_data")
    for k, v in (("location", location), ("offset", "0"), ("length", "16")):
        e = w.external_data.add()
        e.key, e.value = k, v
    g = helper.make_graph([helper.make_node("Add", ["X", "W"], ["Y"])], "g",
                          [helper.make_tensor_value_info("X", TensorProto.FLOAT, [4])],
                          [helper.make_tensor_value_info("Y", TensorProto.FLOAT, [4])], [w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    d = tmp_path / "models" / "sub"
    d.mkdir(parents=True)
    p = d / "scene.onnx"
    p.write_bytes(m.SerializeToString())
    del onnx
    return p


@pytest.mark.parametrize("case", ["external-escape", "external-absolute", "garbage", "empty"])
def test_bad_onnx_files_are_refused(case, tmp_path):
    from signscale.detect.onnx import Detector, ModelError

    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.arange(4, dtype=np.float32).tobytes())
    if case == "external-escape":
        p = _onnx_with_external(tmp_path, "../../secret.bin")
    elif case == "external-absolute":
        p = _onnx_with_external(tmp_path, str(secret))
    else:
        p = tmp_path / "scene.onnx"
        p.write_bytes(b"" if case == "empty" else b"\x08\x07garbage" * 100)
    with pytest.raises(ModelError):
        Detector.load(p)


@pytest.mark.parametrize("rel,ok", [
    ("a.jpg", True), ("sub/dir/a.jpg", True), ("sub/../a.jpg", True), ("sub\\a.jpg", True),
    ("../a.jpg", False), ("sub/../../a.jpg", False), ("/etc/passwd", False), ("\\\\server\\share\\a.jpg", False),
    ("C:/Windows/a.jpg", False), ("c:a.jpg", False), ("", False), ("a\x00.jpg", False), ("link/a.jpg", False),
], ids=["plain", "nested", "inner-dotdot", "backslash", "dotdot", "nested-escape", "absolute", "unc",
        "drive", "drive-relative", "empty", "nul", "symlink-outside"])
def test_safe_join(rel, ok, tmp_path):
    root = tmp_path / "root"
    (root / "sub" / "dir").mkdir(parents=True)
    outside = tmp_path / "outside"
    outside.mkdir()
    (root / "link").symlink_to(outside, target_is_directory=True)
    if ok:
        p = safe_join(root, rel)
        assert p == root.resolve() / rel.replace("\\", "/").replace("sub/../", "")
    else:
        with pytest.raises(PathEscapeError):
            safe_join(root, rel)


# ------------------------------------------------------------------ static checks of the source
def _calls(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", "")
            owner = f.value.id if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) else ""
            yield node, owner, name


def _kw(node: ast.Call, key: str):
    for k in node.keywords:
        if k.arg == key:
            return k.value.value if isinstance(k.value, ast.Constant) else "<expr>"
    return None


def test_source_has_no_unsafe_loader():
    """Every torch.load is weights-only; no pickle/marshal/eval/exec, unsafe YAML or NumPy pickles,
    and no archive extraction (an archive import would have to check each member with safe_join)."""
    bad = []
    files = sorted((REPO / "src" / "signscale").rglob("*.py")) + sorted((REPO / "flows").glob("*.py"))
    assert len(files) > 20
    for path in files:
        tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
        for node, owner, name in _calls(tree):
            where = f"{path.relative_to(REPO)}:{node.lineno}"
            if owner == "torch" and name == "load" and _kw(node, "weights_only") is not True:
                bad.append(f"{where}: torch.load without weights_only=True")
            if owner in ("pickle", "marshal", "dill", "cloudpickle") and name in ("load", "loads"):
                bad.append(f"{where}: {owner}.{name}")
            if isinstance(node.func, ast.Name) and name in ("eval", "exec"):
                bad.append(f"{where}: {name}()")
            if owner == "yaml" and name in ("load", "unsafe_load", "full_load") and \
                    "Safe" not in str(ast.unparse(node)):
                bad.append(f"{where}: yaml.{name} without SafeLoader")
            if owner in ("np", "numpy") and name == "load" and _kw(node, "allow_pickle") not in (None, False):
                bad.append(f"{where}: np.load(allow_pickle=...)")
            if name in ("extractall", "extract", "unpack_archive"):
                bad.append(f"{where}: archive extraction ({name})")
    assert not bad, bad
