"""Finding the Japanese font used for sign text.

The generator draws kanji with IPAGothic (``ipag.ttf``, fixed pitch) and Latin (romaji,
numbers) with IPAPGothic (``ipagp.ttf``, proportional), both from the Debian package
``fonts-ipafont-gothic``. A copy in the project's ``data/fonts/`` folder wins over the system
one, so a project can ship its own freely licensed font.
"""

from __future__ import annotations

import functools
from pathlib import Path

from ..workspace import fonts_dir

#: System folders searched after ``data/fonts``.
SYSTEM_FONT_DIRS: tuple[str, ...] = (
    "/usr/share/fonts/opentype/ipafont-gothic",
    "/usr/share/fonts/truetype/ipafont-gothic",
    "/usr/share/fonts/opentype/ipafont",
    "/usr/share/fonts/truetype/fonts-japanese-gothic",
    "/usr/share/fonts/truetype",
    "/usr/local/share/fonts",
)


class FontNotFoundError(FileNotFoundError):
    """No usable Japanese font file was found; the message says what to install."""


def find_font(names: tuple[str, ...] = ("ipag.ttf", "fonts-japanese-gothic.ttf"),
              search: tuple[str | Path, ...] | None = None) -> Path:
    """Return the first existing font file among ``names``, searching data/fonts then system paths.

    Args:
        names: file names in order of preference.
        search: folders to search (default: ``data/fonts`` then :data:`SYSTEM_FONT_DIRS`).

    Raises:
        FontNotFoundError: naming the files and folders tried and the Debian package to install.
    """
    dirs = [Path(d) for d in (search if search is not None else (fonts_dir(), *SYSTEM_FONT_DIRS))]
    for name in names:
        for d in dirs:
            p = d / name
            if p.is_file():
                return p
    raise FontNotFoundError(
        f"no Japanese font found: tried {', '.join(names)} in {', '.join(str(d) for d in dirs)}; "
        "install the Debian package fonts-ipafont-gothic (apt-get install fonts-ipafont-gothic) "
        "or put ipag.ttf into data/fonts/")


@functools.lru_cache(maxsize=None)
def kanji_font_path() -> Path:
    """IPAGothic (fixed pitch), used for Japanese place names."""
    return find_font(("ipag.ttf", "fonts-japanese-gothic.ttf", "ipagp.ttf"))


@functools.lru_cache(maxsize=None)
def latin_font_path() -> Path:
    """IPAPGothic (proportional), used for romaji and numbers; falls back to IPAGothic."""
    return find_font(("ipagp.ttf", "ipag.ttf", "fonts-japanese-gothic.ttf"))


@functools.lru_cache(maxsize=256)
def pil_font(path: str, size_px: int):
    """A cached PIL FreeType font of ``size_px`` pixels (em size)."""
    from PIL import ImageFont

    return ImageFont.truetype(path, max(1, int(size_px)))
