"""Part detectors: scene stage (board/column/arm with board corners) and board stage (parts).

Modules: :mod:`.onnx` (onnxruntime inference, no torch), :mod:`.train` (Ultralytics training +
ONNX export, imported lazily), :mod:`.evaluate` (metrics), :mod:`.registry` (model registry),
:mod:`.data` (YOLO sets, dataset hashes), :mod:`.toy` (tiny procedural datasets for tests).
Nothing heavy is imported by this package itself.
"""
