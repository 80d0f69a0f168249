"""Annotations: the native format, readers/writers per tool, validation, YOLO conversion.

Modules: :mod:`.model` (data model), :mod:`.native` (native JSON + table form), one reader/
writer module per tool (:mod:`.cvat`, :mod:`.labelstudio`, :mod:`.labelme`, :mod:`.coco`),
:mod:`.labels` (tool label → class map), :mod:`.validate`, :mod:`.grouping` (sign/board
assignment), :mod:`.frames` (board homography, rectification), :mod:`.yolo` (Ultralytics
datasets) and :mod:`.convert` (the ``signscale convert`` pipeline).
"""

from .common import AnnotationFileError, Issue, ReadResult
from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

__all__ = ["AnnotatedPart", "AnnotationSet", "ImageAnnotation", "AnnotationFileError", "Issue", "ReadResult"]
