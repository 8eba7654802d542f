"""Image-quality metrics against a converged reference.

LDR metrics take sRGB-encoded images in [0, 1]; HDR metrics take linear radiance. PSNR,
relMSE and SMAPE are implemented here (tested against hand-computed values); SSIM comes
from scikit-image and FLIP from the `flip-evaluator` package.
"""

from __future__ import annotations

import numpy as np

from ..errors import missing_extra

__all__ = ["mse", "psnr", "relmse", "relmse_trimmed", "smape", "ssim", "flip", "require", "StripErrors"]


def _pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a64, b64 = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a64.shape != b64.shape:
        raise ValueError(f"image shapes differ: {a64.shape} and {b64.shape}")
    return a64, b64


def mse(a: np.ndarray, b: np.ndarray) -> float:
    a64, b64 = _pair(a, b)
    return float(np.mean((a64 - b64) ** 2))


def psnr(test: np.ndarray, reference: np.ndarray, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB of display-referred images in [0, peak]."""
    e = mse(test, reference)
    return float("inf") if e == 0 else float(10.0 * np.log10(peak * peak / e))


def _relative_errors(test: np.ndarray, reference: np.ndarray, eps: float) -> np.ndarray:
    t, r = _pair(test, reference)
    return (t - r) ** 2 / (r * r + eps)


def relmse(test: np.ndarray, reference: np.ndarray, eps: float = 1e-2) -> float:
    """Relative MSE of HDR images: mean over pixels and channels of (t - r)^2 / (r^2 + eps)."""
    return float(np.mean(_relative_errors(test, reference, eps)))


def relmse_trimmed(test: np.ndarray, reference: np.ndarray, eps: float = 1e-2,
                   discard: float = 0.001) -> float:
    """relMSE with the `discard` fraction of largest per-pixel errors left out (the per-pixel
    error is the mean over its channels), so that a few fireflies do not decide it."""
    e = _relative_errors(test, reference, eps)
    per_pixel = e.reshape(-1, e.shape[-1]).mean(axis=1) if e.ndim == 3 else e.ravel()
    keep = per_pixel.size - int(np.floor(discard * per_pixel.size))
    return float(np.mean(np.sort(per_pixel)[:max(keep, 1)]))


def smape(test: np.ndarray, reference: np.ndarray, eps: float = 1e-2) -> float:
    """Symmetric mean absolute percentage error: mean of |t - r| / (|t| + |r| + eps)."""
    t, r = _pair(test, reference)
    return float(np.mean(np.abs(t - r) / (np.abs(t) + np.abs(r) + eps)))


def require() -> None:
    """Raises DependencyError (naming the extra) unless SSIM and FLIP can be computed."""
    dummy = np.zeros((8, 8, 3), np.float32)
    ssim(dummy, dummy)
    flip(dummy, dummy)


def ssim(test: np.ndarray, reference: np.ndarray) -> float:
    """Structural similarity of LDR images in [0, 1] (scikit-image, channels averaged)."""
    try:
        from skimage.metrics import structural_similarity  # optional: the evaluation's extra
    except ImportError as e:
        raise missing_extra("eval", "SSIM (scikit-image)", e) from None

    t, r = _pair(test, reference)
    side = min(t.shape[0], t.shape[1])
    win = min(7, side if side % 2 else side - 1)
    return float(structural_similarity(r, t, channel_axis=2, data_range=1.0, win_size=win))


def flip(test: np.ndarray, reference: np.ndarray) -> tuple[float, np.ndarray]:
    """LDR FLIP (mean error, and the magma-coloured error map as (H, W, 3) in [0, 1])."""
    try:
        import flip_evaluator  # optional: the evaluation's extra
    except ImportError as e:
        raise missing_extra("eval", "FLIP (flip-evaluator)", e) from None

    t, r = (np.ascontiguousarray(np.clip(x, 0, 1), np.float32) for x in _pair(test, reference))
    error_map, mean, _ = flip_evaluator.evaluate(r, t, "LDR")
    return float(mean), np.asarray(error_map, np.float32)


class StripErrors:
    """PSNR (LDR) and relMSE (HDR) of an image that arrives in strips and is never held
    whole: the sums of `psnr` and `relmse`, accumulated in float64 (equal to them up to the
    order of summation)."""

    def __init__(self, eps: float = 1e-2) -> None:
        self.eps, self.squared, self.relative, self.values = eps, 0.0, 0.0, 0

    def add(self, ldr: np.ndarray, ref_ldr: np.ndarray, hdr: np.ndarray, ref_hdr: np.ndarray) -> None:
        t, r = _pair(ldr, ref_ldr)
        self.squared += float(np.sum((t - r) ** 2))
        self.relative += float(np.sum(_relative_errors(hdr, ref_hdr, self.eps)))
        self.values += t.size

    def psnr(self) -> float:
        e = self.squared / max(self.values, 1)
        return float("inf") if e == 0 else float(10.0 * np.log10(1.0 / e))

    def relmse(self) -> float:
        return self.relative / max(self.values, 1)
