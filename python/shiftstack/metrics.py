"""Image-quality metrics against a converged reference."""

from __future__ import annotations

import numpy as np

__all__ = ["psnr", "relmse", "mse"]


def mse(a: np.ndarray, b: np.ndarray) -> float:
    a64, b64 = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a64.shape != b64.shape:
        raise ValueError(f"image shapes differ: {a64.shape} and {b64.shape}")
    return float(np.mean((a64 - b64) ** 2))


def psnr(test: np.ndarray, reference: np.ndarray, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB of display-referred images in [0, peak]."""
    e = mse(test, reference)
    return float("inf") if e == 0 else float(10.0 * np.log10(peak * peak / e))


def relmse(test: np.ndarray, reference: np.ndarray, eps: float = 1e-2) -> float:
    """Relative MSE of HDR images: mean of (test - ref)^2 / (ref^2 + eps)."""
    t, r = np.asarray(test, np.float64), np.asarray(reference, np.float64)
    if t.shape != r.shape:
        raise ValueError(f"image shapes differ: {t.shape} and {r.shape}")
    return float(np.mean((t - r) ** 2 / (r * r + eps)))
