"""NFOR (Bitterli et al. 2016) on a stack: the classical comparison method of the evaluation.

NFOR denoises one image from two independent half buffers of its samples, with the
variance of the colour and of each feature. A stack gives both at no cost: half A is the
mean of the even frames, half B of the odd ones, and the variance of the mean is the
frames' sample variance over K. The Rust core runs the filter (docs/evaluation.md, "NFOR").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core
from .error import halves
from .stack import Stack

__all__ = ["NforHalves", "miss_depth_for", "nfor", "nfor_halves"]


@dataclass
class NforHalves:
    """NFOR's input: (H, W, 3) colour halves and variance, (H, W, 7) feature halves
    (normal, albedo, depth) and variance, float32."""

    color_a: np.ndarray
    color_b: np.ndarray
    color_var: np.ndarray
    feature_a: np.ndarray
    feature_b: np.ndarray
    feature_var: np.ndarray


def miss_depth_for(deepest: float) -> float:
    """The depth NFOR gives a miss (depth 0 or not finite) in an image whose farthest hit is
    `deepest` (0: nothing is hit): twice that, so that it differs from every surface; 1
    where nothing is hit."""
    return 2.0 * deepest if deepest > 0 else 1.0


def _features(stack: Stack, far: float | None = None) -> np.ndarray:
    """(K, H, W, 7): normal, albedo and depth, a miss at `far` (None: `miss_depth_for` the
    stack's farthest hit); non-finite values count as 0."""
    depth = np.asarray(stack.depth, np.float64)
    hit = np.isfinite(depth) & (depth > 0)
    if far is None:
        far = miss_depth_for(float(depth[hit].max()) if hit.any() else 0.0)
    depth = np.where(hit, depth, far)[..., None]
    feats = np.concatenate([stack.normal, stack.albedo, depth], axis=-1)
    return np.nan_to_num(feats, nan=0.0, posinf=0.0, neginf=0.0)


def _halves(values: np.ndarray, split: tuple[tuple[int, ...], tuple[int, ...]]
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray(values, np.float64)
    k = v.shape[0]
    var = v.var(axis=0, ddof=1) / k
    a, b = (v[list(h)].mean(axis=0).astype(np.float32) for h in split)
    return a, b, var.astype(np.float32)


def nfor_halves(stack: Stack, miss_depth: float | None = None) -> NforHalves:
    """The two halves of `stack` (an even number of frames, at least 2): the frames split
    with the same mean offset (`core.error.halves`; the even and odd frames of a Hammersley
    set lie 0.25 px apart, which NFOR would take for a difference of the halves' noise)."""
    if stack.frames < 2 or stack.frames % 2:
        raise ValueError(f"NFOR needs an even number of frames, at least 2, to make two "
                         f"halves; the stack has {stack.frames}")
    if stack.crops is not None:
        raise ValueError("NFOR filters whole frames; this stack has frames over windows")
    split = halves(stack.offsets)
    color = np.nan_to_num(stack.color, nan=0.0, posinf=0.0, neginf=0.0)
    ca, cb, cv = _halves(color, split)
    fa, fb, fv = _halves(_features(stack, miss_depth), split)
    return NforHalves(ca, cb, cv, fa, fb, fv)


def nfor(stack: Stack, *, threads: int = 0, miss_depth: float | None = None) -> np.ndarray:
    """The NFOR-denoised HDR image, (H, W, 3) float32. `miss_depth`: the depth of a miss
    (None: the stack's own, `miss_depth_for`; a part of an image needs the whole one's)."""
    h = nfor_halves(stack, miss_depth)
    color, _ = _core.nfor(h.color_a, h.color_b, h.color_var, h.feature_a, h.feature_b,
                          h.feature_var, threads=threads)
    return color
