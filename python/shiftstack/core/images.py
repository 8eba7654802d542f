"""Display values: tone mapping of HDR arrays and their 8-bit quantisation."""

from __future__ import annotations

import numpy as np

from .. import _core

__all__ = ["tonemap", "to_uint8", "srgb_decode"]


def tonemap(hdr: np.ndarray, operator: str = "srgb", exposure: float = 1.0) -> np.ndarray:
    """(H, W, 3) linear HDR to sRGB-encoded float32 in [0, 1]."""
    img = np.ascontiguousarray(hdr, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    return _core.tonemap(img, operator, float(exposure))


def to_uint8(ldr: np.ndarray) -> np.ndarray:
    """[0, 1] floats to 8-bit, rounding to nearest."""
    return (np.clip(np.nan_to_num(ldr), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def srgb_decode(v: np.ndarray) -> np.ndarray:
    """sRGB-encoded values back to linear, float32."""
    v = np.asarray(v, np.float64)
    return np.where(v <= 0.04045, v / 12.92, ((v + 0.055) / 1.055) ** 2.4).astype(np.float32)
