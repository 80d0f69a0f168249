"""Annotations: the native format, readers/writers per tool, validation, YOLO conversion."""

from .model import AnnotatedPart, AnnotationSet, ImageAnnotation

__all__ = ["AnnotatedPart", "AnnotationSet", "ImageAnnotation"]
