"""Mapping of annotation-tool label names to signscale part classes.

Tools let annotators name labels freely ("Sign board", "support_column", "Route Number"...).
A :class:`LabelMap` turns such a name into a class of :data:`signscale.vocab.PART_CLASSES`.

Matching is case-insensitive and treats ``_``, ``-``, ``.`` and runs of spaces alike, so
``"Sign_Board"``, ``"sign-board"`` and ``"SIGN BOARD"`` are the same key.

Label-map file (``--label-map FILE``): a JSON object ``{tool label: signscale class}``; its
entries override the defaults. A value of ``null`` means "ignore this label" (e.g. for an
unrelated ``"car"`` label): such shapes are skipped and counted, not reported as invalid. ::

    {"guide sign": "board", "post": "column", "car": null}

A label neither in the map nor a class name is kept as-is, and validation reports it as
``unknown_class``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Mapping

from .. import vocab

#: Default tool-label → class entries (keys are normalised, see :func:`normalise`).
DEFAULT_LABELS: dict[str, str] = {
    # board
    "board": "board", "sign": "board", "sign board": "board", "signboard": "board",
    "guide sign": "board", "guide board": "board", "traffic sign": "board", "panel": "board",
    "sign panel": "board", "board face": "board", "案内標識": "board", "標識板": "board", "標識": "board",
    # column
    "column": "column", "support column": "column", "support": "column", "pole": "column",
    "post": "column", "pillar": "column", "leg": "column", "mast": "column", "支柱": "column",
    # arm
    "arm": "arm", "support arm": "arm", "beam": "arm", "cross arm": "arm", "crossarm": "arm",
    "overhang": "arm", "bracket": "arm", "腕木": "arm", "横梁": "arm",
    # board-stage parts
    "arrow": "arrow", "arrows": "arrow", "direction arrow": "arrow", "矢印": "arrow",
    "route shield": "route_shield", "route number": "route_shield", "route": "route_shield",
    "shield": "route_shield", "route sign": "route_shield", "route marker": "route_shield",
    "route number shield": "route_shield", "路線番号": "route_shield",
    "text": "text_line", "text line": "text_line", "textline": "text_line", "place name": "text_line",
    "destination": "text_line", "line of text": "text_line", "地名": "text_line", "文字": "text_line",
    "sub panel": "sub_panel", "subpanel": "sub_panel", "auxiliary panel": "sub_panel",
    "supplementary panel": "sub_panel", "補助板": "sub_panel",
}

_SEP = re.compile(r"[\s_\-.]+")


class LabelMapError(ValueError):
    """A label-map file is unreadable or maps a label to something that is not a class."""


def normalise(label: str) -> str:
    """The matching key of a tool label: lower case, separators collapsed to one space."""
    return _SEP.sub(" ", str(label).strip().lower()).strip()


class LabelMap:
    """Tool label → signscale class (or None = ignore), case-insensitive.

    Args:
        overrides: extra entries that take precedence over :data:`DEFAULT_LABELS`.
        use_defaults: start from :data:`DEFAULT_LABELS` (True) or from class names only.

    Raises:
        LabelMapError: an override maps to a name that is not in ``vocab.PART_CLASSES``.
    """

    def __init__(self, overrides: Mapping[str, str | None] | None = None, use_defaults: bool = True) -> None:
        self._map: dict[str, str | None] = {normalise(c): c for c in vocab.PART_CLASSES}
        if use_defaults:
            self._map.update(DEFAULT_LABELS)
        for key, value in (overrides or {}).items():
            if value is not None and value not in vocab.PART_CLASSES:
                raise LabelMapError(f"label map: {key!r} maps to {value!r}, which is not a part class "
                                    f"(one of {', '.join(vocab.PART_CLASSES)}, or null to ignore)")
            self._map[normalise(key)] = value

    @classmethod
    def from_file(cls, path: str | Path | None) -> "LabelMap":
        """Defaults plus the JSON overrides in ``path`` (defaults only when ``path`` is None)."""
        if path is None:
            return cls()
        path = Path(path)
        try:
            raw = json.loads(path.read_text(encoding="utf-8-sig"))
        except OSError as exc:
            raise LabelMapError(f"label map {path}: cannot read: {exc.strerror or exc}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise LabelMapError(f"label map {path}: malformed JSON: {exc}") from None
        except RecursionError:
            raise LabelMapError(f"label map {path}: nested too deep to be a label map") from None
        if not isinstance(raw, dict) or not all(isinstance(k, str) for k in raw):
            raise LabelMapError(f"label map {path}: must be a JSON object {{\"tool label\": \"class\"}}")
        bad = [k for k, v in raw.items() if v is not None and not isinstance(v, str)]
        if bad:
            raise LabelMapError(f"label map {path}: value of {bad[0]!r} must be a class name or null")
        return cls(raw)

    def known(self, label: str) -> bool:
        """True when ``label`` has an entry (a class or an explicit ignore)."""
        return normalise(label) in self._map

    def ignored(self, label: str) -> bool:
        key = normalise(label)
        return key in self._map and self._map[key] is None

    def resolve(self, label: str) -> str | None:
        """The class of ``label``; the label itself (stripped) when unmapped; None when ignored."""
        key = normalise(label)
        if key in self._map:
            return self._map[key]
        return str(label).strip()


def as_label_map(value: "LabelMap | Mapping[str, str | None] | str | Path | None") -> LabelMap:
    """Accept a LabelMap, a dict of overrides, a JSON file path or None (defaults)."""
    if isinstance(value, LabelMap):
        return value
    if value is None or isinstance(value, (str, Path)):
        return LabelMap.from_file(value)
    return LabelMap(value)
