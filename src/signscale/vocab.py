"""The controlled vocabulary shared by every stage: part classes, road classes, structures.

These names appear in annotations, detector class lists, tables and GLB node names, so they
are defined once here and nowhere else.
"""

from __future__ import annotations

#: Parts found on the whole photo by the scene-stage detector.
SCENE_PARTS: tuple[str, ...] = ("board", "column", "arm")
#: Parts found on the rectified board crop by the board-stage detector.
BOARD_PARTS: tuple[str, ...] = ("arrow", "route_shield", "text_line", "sub_panel")
#: Supports found in the structure window around each board by the structure-stage detector
#: (see :mod:`signscale.geometry.window`); the scene stage's own column/arm classes are kept as
#: a fallback for models folders without a structure stage.
STRUCTURE_PARTS: tuple[str, ...] = ("column", "arm")
#: Every part class, in detector class-index order (scene stage first, then board stage).
PART_CLASSES: tuple[str, ...] = SCENE_PARTS + BOARD_PARTS
#: Parts whose size is fixed by design rules (the parts catalog's ``part`` values).
REFERENCE_PARTS: tuple[str, ...] = ("arrow", "route_shield", "text_line", "border")

ROAD_CLASSES: tuple[str, ...] = ("general", "expressway")
STRUCTURE_TYPES: tuple[str, ...] = ("roadside", "cantilever_l", "cantilever_f", "gantry")
#: Structures whose board hangs over the carriageway (clearance rule 4.5 m minimum).
OVERHEAD_STRUCTURES: tuple[str, ...] = ("cantilever_l", "cantilever_f", "gantry")

#: Coordinate frames of an annotated quad.
FRAMES: tuple[str, ...] = ("image", "board")

#: Row status values of ``signs.parquet``.
SIGN_STATUSES: tuple[str, ...] = ("ok", "fallback", "failed")
#: Where a part's dimensions came from.
PART_SOURCES: tuple[str, ...] = ("detected", "design", "annotated")
