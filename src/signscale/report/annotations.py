"""Annotation statistics: counts, box geometry, invalid items, co-occurrence, leakage.

Input is the ``annotations`` table (one row per annotated part; quads in the ``image`` frame in
pixels, or in the ``board`` frame as normalised u, v of the board quad named by ``board_id``).
:func:`image_boxes` puts every part into the image frame (board-frame parts are mapped through
their board's homography) and adds its bounding box; the other functions work on that frame.

Perceptual hash (:func:`phash`): the 64-bit DCT hash — grey image resized to 32×32, 2-D DCT,
the 8×8 lowest frequencies without the DC term compared with their median. Two images whose
hashes differ in at most ``max_distance`` bits (the dashboard uses 6 of 64) are near-duplicates;
:func:`near_duplicates` lists such pairs and flags those in different splits (leakage).
"""

from __future__ import annotations

import os
from typing import Iterable

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa

from .. import vocab
from .inputs import SPLITS

BOX_COLUMNS = ("x1", "y1", "x2", "y2")


def _as_frame(table: pa.Table | pd.DataFrame) -> pd.DataFrame:
    return table.to_pandas() if isinstance(table, pa.Table) else table


def _homographies(quads: np.ndarray) -> np.ndarray:
    """(N, 3, 3) homographies unit square → each (N, 8) quad (TL, TR, BR, BL)."""
    unit = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float32)
    out = np.full((len(quads), 3, 3), np.nan)
    for i, q in enumerate(quads):
        if np.all(np.isfinite(q)):
            try:
                out[i] = cv2.getPerspectiveTransform(unit, q.reshape(4, 2).astype(np.float32))
            except cv2.error:
                pass
    return out


def image_boxes(annotations: pa.Table | pd.DataFrame) -> tuple[pd.DataFrame, list[str]]:
    """Every annotated part in the image frame, with its bounding box.

    Returns:
        (DataFrame with the annotation columns plus ``qx`` (N, 8 image-px quad as a list),
        ``x1, y1, x2, y2`` (bounding box, px), ``bw, bh`` (box size, px), ``rel_size``
        (sqrt(box area / image area)), ``aspect`` (bw / bh); problems — one line per board-frame
        part whose board quad is missing or degenerate (those parts are left out)).
    """
    df = _as_frame(annotations).reset_index(drop=True)
    problems: list[str] = []
    if df.empty:
        cols = list(df.columns) + ["qx", *BOX_COLUMNS, "bw", "bh", "rel_size", "aspect"]
        return pd.DataFrame(columns=cols), problems
    quads = np.array([np.asarray(q, dtype=float) for q in df["quad"]]).reshape(-1, 8)
    img_q = quads.copy()
    board_rows = np.flatnonzero((df["frame"] == "board").to_numpy())
    keep = np.ones(len(df), dtype=bool)
    if len(board_rows):
        index = {k: i for i, k in enumerate(zip(df["image"].astype(str), df["part_id"].astype(str)))}
        bkeys = zip(df["image"].astype(str).to_numpy()[board_rows], df["board_id"].astype(str).to_numpy()[board_rows])
        parent = np.array([index.get(k, -1) for k in bkeys], dtype=int)
        ok = parent >= 0
        ok &= np.where(ok, (df["frame"].to_numpy()[np.maximum(parent, 0)] == "image"), False)
        hs = np.full((len(board_rows), 3, 3), np.nan)
        if ok.any():
            uniq, inv = np.unique(parent[ok], return_inverse=True)
            hs[ok] = _homographies(quads[uniq])[inv]
        uv = quads[board_rows].reshape(-1, 4, 2)
        pts = np.concatenate([uv, np.ones((len(uv), 4, 1))], axis=2) @ np.transpose(hs, (0, 2, 1))
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = pts[:, :, :2] / pts[:, :, 2:3]
        good = ok & np.all(np.isfinite(xy.reshape(len(uv), 8)), axis=1)
        img_q[board_rows] = xy.reshape(-1, 8)
        for r in board_rows[~good]:
            problems.append(f"image {df.at[r, 'image']!r} part {df.at[r, 'part_id']!r}: board-frame part whose "
                            f"board {df.at[r, 'board_id']!r} is missing or degenerate")
        keep[board_rows[~good]] = False
    xs, ys = img_q[:, 0::2], img_q[:, 1::2]
    out = df.copy()
    out["qx"] = list(img_q)
    out["x1"], out["y1"], out["x2"], out["y2"] = xs.min(1), ys.min(1), xs.max(1), ys.max(1)
    out["bw"] = out["x2"] - out["x1"]
    out["bh"] = out["y2"] - out["y1"]
    area = (out["width"].astype(float) * out["height"].astype(float)).where(lambda a: a > 0)
    out["rel_size"] = np.sqrt((out["bw"] * out["bh"]).clip(lower=0) / area)
    out["aspect"] = out["bw"] / out["bh"].where(out["bh"] > 0)
    return out[keep].reset_index(drop=True), problems


def counts(annotations: pa.Table | pd.DataFrame, splits: dict[str, str]) -> dict:
    """Images and parts per class, per split and per source tool.

    Returns:
        ``{"images": n, "parts": n, "per_class": {class: {"parts": n, "images": n}},
        "per_split": {split: {"images": n, "parts": {class: n}}}`` (split ``unknown`` for images
        without a readable file), ``"per_source": {source_format: {"images": n, "parts": n}}``,
        ``"occluded": n``.
    """
    df = _as_frame(annotations)
    classes = list(vocab.PART_CLASSES) + sorted(set(df["part"]) - set(vocab.PART_CLASSES)) if len(df) else list(vocab.PART_CLASSES)
    per_class = {c: {"parts": 0, "images": 0} for c in classes}
    split_names = list(SPLITS) + ["unknown"]
    per_split = {s: {"images": 0, "parts": {c: 0 for c in classes}} for s in split_names}
    if df.empty:
        return {"images": 0, "parts": 0, "per_class": per_class, "per_split": per_split, "per_source": {},
                "occluded": 0}
    split = df["image"].map(lambda im: splits.get(im, "unknown"))
    for c, n in df["part"].value_counts().items():
        per_class[c]["parts"] = int(n)
    for c, n in df.groupby("part")["image"].nunique().items():
        per_class[c]["images"] = int(n)
    for s, n in df.assign(split=split).groupby("split")["image"].nunique().items():
        per_split[s]["images"] = int(n)
    for (s, c), n in df.assign(split=split).groupby(["split", "part"]).size().items():
        per_split[s]["parts"][c] = int(n)
    if not per_split["unknown"]["images"]:
        del per_split["unknown"]
    per_source = {}
    for src, g in df.groupby("source_format"):
        per_source[str(src)] = {"images": int(g["image"].nunique()), "parts": int(len(g))}
    return {"images": int(df["image"].nunique()), "parts": int(len(df)), "per_class": per_class,
            "per_split": per_split, "per_source": per_source, "occluded": int(df["occluded"].sum())}


def cooccurrence(annotations: pa.Table | pd.DataFrame) -> tuple[list[str], np.ndarray]:
    """Class co-occurrence: ``m[i, j]`` = number of images holding both class i and class j
    (the diagonal: images holding class i). Classes in vocabulary order, absent ones dropped."""
    df = _as_frame(annotations)
    if df.empty:
        return [], np.zeros((0, 0), dtype=int)
    img_codes, _ = pd.factorize(df["image"])
    cls_codes, classes = pd.factorize(df["part"])
    present = np.zeros((img_codes.max() + 1, len(classes)), dtype=np.int64)
    present[img_codes, cls_codes] = 1
    names = [str(c) for c in classes]
    labels = [c for c in vocab.PART_CLASSES if c in names] + sorted(c for c in names if c not in vocab.PART_CLASSES)
    m = present[:, [names.index(c) for c in labels]]
    return labels, (m.T @ m).astype(int)


def invalid_summary(invalid: pa.Table | pd.DataFrame | None) -> dict:
    """``{"n": rows, "by_error": {error: n}, "by_file": {file: n}}`` of an ``invalid`` table."""
    if invalid is None:
        return {"n": 0, "by_error": {}, "by_file": {}}
    df = _as_frame(invalid)
    return {"n": int(len(df)), "by_error": {str(k): int(v) for k, v in df["error"].value_counts().items()},
            "by_file": {str(k): int(v) for k, v in df["file"].value_counts().items()}}


# ---------------------------------------------------------------- perceptual hash / leakage
_DCT_N = 32
_HASH_N = 8


def phash(image: np.ndarray) -> int:
    """64-bit DCT perceptual hash of a BGR or grey uint8 image (see module docstring)."""
    if image is None or image.size == 0:
        raise ValueError("empty image")
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
    small = cv2.resize(grey, (_DCT_N, _DCT_N), interpolation=cv2.INTER_AREA).astype(np.float32)
    low = cv2.dct(small)[:_HASH_N, :_HASH_N].reshape(-1)
    bits = low > np.median(low[1:])
    bits[0] = False  # the DC term carries brightness only
    return int(np.packbits(bits.astype(np.uint8)).view(">u8")[0])


def hash_images(names: Iterable[str], load, workers: int | None = None) -> tuple[dict[str, int], list[str]]:
    """Perceptual hashes of images; ``load(name)`` returns the image array or raises ``OSError``.

    Images are read and hashed on ``workers`` threads (default: up to 4, the CPU count); decoding
    and file reads release the GIL.

    Returns:
        (``{name: hash}``, problems — one line per unreadable image, in name order).
    """
    from concurrent.futures import ThreadPoolExecutor

    def one(n: str) -> tuple[str, int | None, str | None]:
        try:
            img = load(n)
            if img is None:
                raise OSError("not a decodable image")
            return n, phash(img), None
        except (OSError, ValueError) as exc:
            return n, None, f"image {n!r}: no perceptual hash: {exc}"

    names = list(names)
    n_workers = workers or min(4, os.cpu_count() or 1)
    if n_workers > 1 and len(names) > 64:
        with ThreadPoolExecutor(n_workers) as pool:
            results = list(pool.map(one, names, chunksize=64))
    else:
        results = [one(n) for n in names]
    out = {n: h for n, h, _ in results if h is not None}
    return out, [p for _, _, p in results if p is not None]


def _popcount64(x: np.ndarray) -> np.ndarray:
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(x)
    b = x.view(np.uint8).reshape(*x.shape, 8)
    return np.unpackbits(b, axis=-1).sum(axis=-1)


def near_duplicates(hashes: dict[str, int], splits: dict[str, str], max_distance: int = 6,
                    block: int = 1024) -> pd.DataFrame:
    """Pairs of images whose perceptual hashes differ in at most ``max_distance`` bits.

    Returns:
        DataFrame ``image_a, split_a, image_b, split_b, distance, cross_split`` (one row per
        unordered pair, ``image_a < image_b``), sorted cross-split first, then by distance.
    """
    names = sorted(hashes)
    cols = ["image_a", "split_a", "image_b", "split_b", "distance", "cross_split"]
    if len(names) < 2:
        return pd.DataFrame(columns=cols)
    h = np.array([hashes[n] for n in names], dtype=np.uint64)
    ia_all, ib_all, d_all = [], [], []
    for s in range(0, len(h), block):
        blk = h[s:s + block]
        d = _popcount64(blk[:, None] ^ h[None, s:])
        ii, jj = np.nonzero(d <= max_distance)
        sel = jj > ii  # j is offset by s inside h[s:], upper triangle only
        ia_all.append(ii[sel] + s)
        ib_all.append(jj[sel] + s)
        d_all.append(d[ii[sel], jj[sel]])
    ia, ib, dist = np.concatenate(ia_all), np.concatenate(ib_all), np.concatenate(d_all)
    arr = np.array(names, dtype=object)
    out = pd.DataFrame({"image_a": arr[ia], "image_b": arr[ib], "distance": dist.astype(int)})
    out["split_a"] = out["image_a"].map(lambda im: splits.get(im, "unknown"))
    out["split_b"] = out["image_b"].map(lambda im: splits.get(im, "unknown"))
    out["cross_split"] = out["split_a"] != out["split_b"]
    out = out.sort_values(["cross_split", "distance", "image_a", "image_b"], ascending=[False, True, True, True])
    return out[cols].reset_index(drop=True)
