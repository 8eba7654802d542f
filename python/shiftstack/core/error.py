"""The stack's own estimate of the denoised image's error (docs/error.md).

The K frames are split into two halves A and B with the same mean offset; each half is
denoised on its own (D_A, D_B), independently of the other. With Y_A, Y_B the halves' plain
averages, per pixel and channel

    (D_A - Y_A) (D_B - Y_B)  estimates the squared bias of a half's result (the halves'
                             residuals are independent, so their product has the mean of
                             the squared expected residual),
    (D_A - D_B)^2 / 4        the variance of the mean of the two results,

and their sum the squared error of (D_A + D_B) / 2 against the image the frames average
to. Divided by (D^2 + 0.01), D the result of all K frames, it is a relative squared error
whose mean over pixels and channels estimates the result's relMSE. It is noisy per pixel
(and may be negative there) but unbiased for the halves' mean, so its means over tiles and
images are what to read. With few frames a half's result is worse than the whole stack's,
so the estimate is then on the high side (measured in docs/error.md).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from .stack import Offsets, SobolOffsets, core_crops, core_offsets

__all__ = ["ErrorEstimate", "MIN_FRAMES", "REL_EPS", "BOUND_TILE", "error_heat_map", "halves",
           "estimate_from_halves", "relative_error", "tile_means", "upper_bound"]

#: The relMSE normaliser's epsilon, as the evaluation's: error / (radiance^2 + REL_EPS).
REL_EPS = 1e-2
#: Frames an estimate needs: two halves of at least one frame each.
MIN_FRAMES = 2
#: Up to this many frames the halves are found by trying every split.
_EXHAUSTIVE = 16


@dataclass
class ErrorEstimate:
    """Per pixel and channel the estimated relative squared error (H, W, 3) float32, its mean
    over the image (the estimated relMSE), and the halves it came from."""

    relative: np.ndarray
    relmse: float
    halves: tuple[tuple[int, ...], tuple[int, ...]]


def halves(offsets: Offsets, crops: np.ndarray | None = None
           ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Two disjoint halves of the frames, floor(K / 2) each (with K odd the last frame is in
    neither), whose mean offsets are as close as can be: a half whose frames all lie to one
    side would see edges shifted, and the estimate would take that for noise.

    Offsets shared by a frame's pixels: up to 16 frames every split is tried (least
    difference of mean offsets, then of mean squared offsets, then the first found);
    beyond, frames are dealt out one by one, farthest from the mean first, to the half that
    keeps the sums closest. Per-pixel (Sobol) offsets differ from pixel to pixel: frames
    4j and 4j + 3 form one half, 4j + 1 and 4j + 2 the other (the Hammersley pattern).

    With `crops` ((K, 4) windows, `Stack.crops`), the frames of each window are split so,
    each half taking as many of them: every pixel then has as many frames in one half as in
    the other (`render --until` renders cropped frames in pairs for this). A window with a
    single frame is in neither half."""
    if crops is not None and len({tuple(c) for c in np.asarray(crops).tolist()}) > 1:
        return _halves_by_window(offsets, np.asarray(crops))
    k = len(offsets)
    if k < MIN_FRAMES:
        raise ValueError(f"an error estimate needs at least {MIN_FRAMES} frames (two halves), "
                         f"the stack has {k}")
    m = k // 2
    if isinstance(offsets, SobolOffsets):
        a = [j for j in range(2 * m) if j % 4 in (0, 3)]
        b = [j for j in range(2 * m) if j % 4 in (1, 2)]
        # with 2m not a multiple of 4 the last pair is unbalanced by one frame: move one over
        while len(a) > len(b):
            b.append(a.pop())
        while len(b) > len(a):
            a.append(b.pop())
        return tuple(sorted(a)), tuple(sorted(b))
    o = np.asarray(offsets, dtype=np.float64)[: 2 * m]
    if 2 * m <= _EXHAUSTIVE:
        return _best_split(o, m)
    return _dealt_split(o, m)


def _halves_by_window(offsets: Offsets, crops: np.ndarray
                      ) -> tuple[tuple[int, ...], tuple[int, ...]]:
    groups: dict[tuple[int, ...], list[int]] = {}
    for j, c in enumerate(crops.tolist()):
        groups.setdefault(tuple(c), []).append(j)
    a: list[int] = []
    b: list[int] = []
    for frames in groups.values():
        if len(frames) < MIN_FRAMES:
            continue
        ga, gb = halves(offsets[frames] if isinstance(offsets, SobolOffsets)
                        else np.asarray(offsets)[frames])
        a += [frames[i] for i in ga]
        b += [frames[i] for i in gb]
    if not a:
        raise ValueError("an error estimate needs two frames of one crop window at least; "
                         "every window of this stack has one frame")
    return tuple(sorted(a)), tuple(sorted(b))


def _best_split(o: np.ndarray, m: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    n = len(o)
    # frame 0 in A: each split is tried once, not twice with the halves swapped
    combos = np.array([(0, *c) for c in itertools.combinations(range(1, n), m - 1)],
                      dtype=np.intp).reshape(-1, m)
    mask = np.zeros((len(combos), n), dtype=bool)
    np.put_along_axis(mask, combos, True, axis=1)
    total, total2 = o.sum(0), (o * o).sum(0)
    sa = mask.astype(np.float64) @ o
    sa2 = mask.astype(np.float64) @ (o * o)
    first = np.abs(2 * sa - total).sum(1) / m
    second = np.abs(2 * sa2 - total2).sum(1) / m
    # rounding: splits equal in exact arithmetic must tie, so the order decides
    order = np.lexsort((np.arange(len(combos)), np.round(second, 9), np.round(first, 9)))
    a = tuple(int(j) for j in combos[order[0]])
    b = tuple(j for j in range(n) if j not in a)
    return a, b


def _dealt_split(o: np.ndarray, m: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    centre = o.mean(0)
    order = sorted(range(len(o)), key=lambda j: (-float(np.abs(o[j] - centre).sum()), j))
    a: list[int] = []
    b: list[int] = []
    sa = np.zeros(2)
    sb = np.zeros(2)
    for j in order:
        if len(a) == m or (len(b) < m and np.abs(sa - sb - o[j]).sum()
                           < np.abs(sa + o[j] - sb).sum()):
            b.append(j)
            sb += o[j]
        else:
            a.append(j)
            sa += o[j]
    return tuple(sorted(a)), tuple(sorted(b))


def relative_error(result: np.ndarray, half_results: tuple[np.ndarray, np.ndarray],
                   half_averages: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """The estimate per pixel and channel, (H, W, 3) float32: ((D_A - Y_A)(D_B - Y_B)
    + (D_A - D_B)^2 / 4) / (max(D, 0)^2 + REL_EPS), D = `result`."""
    d = np.asarray(result, dtype=np.float64)
    da, db = (np.asarray(x, dtype=np.float64) for x in half_results)
    ya, yb = (np.asarray(x, dtype=np.float64) for x in half_averages)
    if not (d.shape == da.shape == db.shape == ya.shape == yb.shape):
        raise ValueError(f"error estimate: shapes differ: result {d.shape}, halves "
                         f"{da.shape} {db.shape}, averages {ya.shape} {yb.shape}")
    squared = (da - ya) * (db - yb) + 0.25 * (da - db) ** 2
    return (squared / (np.maximum(d, 0.0) ** 2 + REL_EPS)).astype(np.float32)


def estimate_from_halves(result: np.ndarray, arrays: tuple[np.ndarray, ...], offsets: Offsets,
                         crops: np.ndarray | None, split: tuple[tuple[int, ...], ...],
                         strip: tuple[int, int, int, int, float],
                         core_kw: dict[str, Any]) -> np.ndarray:
    """`relative_error` of `result`, the core's output for rows strip[2]..strip[3] of arrays
    (color, albedo, normal, depth) holding image rows strip[0].. (the core's `strip=`
    argument, whose depth normalisation the halves share): each half of `split` denoised
    alone with the same geometry and `core_kw` (threads, kernel, gpu, filter parameters),
    and its plain average over the output rows. In memory and strip by strip alike, so the
    two give the same bits."""
    color, albedo, normal, depth = arrays
    first, image_height, o0, o1, _ = strip
    results, averages = [], []
    for frames in split:
        idx = list(frames)
        sub = offsets[idx] if isinstance(offsets, SobolOffsets) else np.asarray(offsets)[idx]
        windows = None if crops is None else core_crops(crops[idx])
        shared, sobol = core_offsets(sub)
        half = _core.denoise(color[idx], albedo[idx], normal[idx], depth[idx], shared,
                             strip=strip, keep_frames=False, sobol=sobol, crops=windows,
                             **core_kw)
        results.append(half["hdr"])
        averages.append(_core.average(np.ascontiguousarray(color[idx, o0 - first:o1 - first]),
                                      crops=windows, first_row=o0,
                                      image_height=image_height)[0])
    return relative_error(result, (results[0], results[1]), (averages[0], averages[1]))


def tile_means(relative: np.ndarray, tile: int) -> np.ndarray:
    """Means of the estimate over tiles of `tile` x `tile` pixels (the last row and column of
    tiles may be smaller): (ceil(H / tile), ceil(W / tile)) float64."""
    if tile < 1:
        raise ValueError(f"tile must be at least 1 pixel, got {tile}")
    h, w = relative.shape[:2]
    per_pixel = np.asarray(relative, dtype=np.float64).reshape(h, w, -1).mean(-1)
    ty, tx = -(-h // tile), -(-w // tile)
    sums = np.zeros((ty * tile, tx * tile))
    counts = np.zeros((ty * tile, tx * tile))
    sums[:h, :w] = per_pixel
    counts[:h, :w] = 1.0
    return (sums.reshape(ty, tile, tx, tile).sum(axis=(1, 3))
            / counts.reshape(ty, tile, tx, tile).sum(axis=(1, 3)))


#: The heat map's scale: decades of relative squared error from dark to bright.
HEAT_RANGE = (1e-5, 1e-1)


def error_heat_map(relative: np.ndarray, block: int = 8) -> np.ndarray:
    """An (H, W, 3) float32 picture in [0, 1] of the estimate: the mean of each `block` x
    `block` block (a pixel's own estimate is too noisy to look at), on a log scale from
    HEAT_RANGE[0] (black) through red and yellow to HEAT_RANGE[1] and above (white);
    blocks estimated at or below 0 are black."""
    h, w = relative.shape[:2]
    means = tile_means(relative, block)
    lo, hi = np.log10(HEAT_RANGE[0]), np.log10(HEAT_RANGE[1])
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (np.log10(np.where(means > 0, means, HEAT_RANGE[0])) - lo) / (hi - lo)
    t = np.clip(np.nan_to_num(t, nan=0.0), 0.0, 1.0)
    # black -> red -> yellow -> white, one third of the range each
    rgb = np.stack([np.clip(3 * t, 0, 1), np.clip(3 * t - 1, 0, 1), np.clip(3 * t - 2, 0, 1)], -1)
    full = np.repeat(np.repeat(rgb, block, axis=0), block, axis=1)[:h, :w]
    return np.ascontiguousarray(full, dtype=np.float32)


#: Tiles of the upper bound's standard error: wide enough that the filter's footprint
#: (a 15 px window) correlates neighbouring tiles only weakly.
BOUND_TILE = 16


def upper_bound(relative: np.ndarray, z: float = 2.0) -> float:
    """The estimated relMSE plus `z` standard errors of it, the standard error from the
    spread of the estimate's means over BOUND_TILE-pixel tiles: what a stopping rule should
    compare with its target, so that one lucky estimate does not stop it early."""
    tiles = tile_means(relative, BOUND_TILE).ravel()
    mean = float(np.mean(relative, dtype=np.float64))
    if len(tiles) < 2:
        return mean
    return mean + z * float(tiles.std(ddof=1)) / float(np.sqrt(len(tiles)))
