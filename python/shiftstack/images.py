"""Display images: tone mapping of HDR arrays and atomic PNG output."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from . import _core
from .atomic import write_atomic

__all__ = ["tonemap", "write_png", "to_uint8"]


def tonemap(hdr: np.ndarray, operator: str = "srgb", exposure: float = 1.0) -> np.ndarray:
    """(H, W, 3) linear HDR to sRGB-encoded float32 in [0, 1]."""
    img = np.ascontiguousarray(hdr, dtype=np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    return _core.tonemap(img, operator, float(exposure))


def to_uint8(ldr: np.ndarray) -> np.ndarray:
    """[0, 1] floats to 8-bit, rounding to nearest."""
    return (np.clip(np.nan_to_num(ldr), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def write_png(path: str | os.PathLike[str], ldr: np.ndarray) -> None:
    """Writes an sRGB-encoded [0, 1] (H, W, 3) image as an 8-bit PNG, atomically."""
    from PIL import Image

    data = to_uint8(ldr)

    def _write(tmp: Path) -> None:
        Image.fromarray(data, mode="RGB").save(tmp, format="PNG")

    write_atomic(path, _write)
