"""The in-memory stack: K frames of colour, albedo, normal and depth, with their offsets."""

from __future__ import annotations

from typing import Any

import numpy as np

from .. import _core

__all__ = ["Stack", "hammersley", "none_offsets", "make_offsets", "OFFSET_SEQUENCES"]

OFFSET_SEQUENCES = ("hammersley", "none")


def hammersley(k: int) -> np.ndarray:
    """The K-point centred Hammersley offsets, (K, 2) float64 in pixels, (x, y) in [-0.5, 0.5).

    `o_k = (k / K, radical_inverse_base2(k)) - 0.5`.
    """
    return _core.hammersley(_count(k))


def none_offsets(k: int) -> np.ndarray:
    """K zero offsets, (K, 2): the paper's limiting case without shifts."""
    return _core.none_offsets(_count(k))


def make_offsets(name: str, k: int) -> np.ndarray:
    """Offsets of a named sequence: "hammersley" or "none"."""
    if name == "hammersley":
        return hammersley(k)
    if name == "none":
        return none_offsets(k)
    raise ValueError(f"unknown offset sequence {name!r}; expected one of {OFFSET_SEQUENCES}")


def _count(k: Any) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"the frame count must be an integer, got {k!r}")
    if k < 1:
        raise ValueError(f"a stack needs at least one frame, got K = {k}")
    return int(k)


def _float32(name: str, a: Any, ndim: int, last: int | None) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype != np.float32:
        raise ValueError(
            f"{name} must be float32, got {arr.dtype} (convert with .astype(np.float32))"
        )
    want = "(K, H, W, 3)" if last else "(K, H, W)"
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    return np.ascontiguousarray(arr)


class Stack:
    """K frames of H x W pixels and their sub-pixel offsets.

    color, albedo, normal: float32 (K, H, W, 3); depth: float32 (K, H, W);
    offsets: (K, 2) float, in pixels, (x, y). Frame k's pixel (x, y) integrates the footprint
    centred at (x + 0.5 + ox, y + 0.5 + oy) of the unshifted image plane (x right, y down).
    `metadata` is free-form (it is written to the manifest by `save`).
    """

    __slots__ = ("color", "albedo", "normal", "depth", "offsets", "metadata")

    def __init__(
        self,
        color: Any,
        albedo: Any,
        normal: Any,
        depth: Any,
        offsets: Any,
        *,
        metadata: dict[str, Any] | None = None,
    ) -> None:
        self.color = _float32("color", color, 4, 3)
        self.albedo = _float32("albedo", albedo, 4, 3)
        self.normal = _float32("normal", normal, 4, 3)
        self.depth = _float32("depth", depth, 3, None)
        k, h, w, _ = self.color.shape
        if k == 0:
            raise ValueError("a stack needs at least one frame, got K = 0")
        if h == 0 or w == 0:
            raise ValueError(f"frames must not be empty, got {w}x{h} pixels")
        for name in ("albedo", "normal"):
            shape = getattr(self, name).shape
            if shape != self.color.shape:
                raise ValueError(
                    f"{name} has shape {shape}, but color has {self.color.shape}"
                )
        if self.depth.shape != (k, h, w):
            raise ValueError(f"depth has shape {self.depth.shape}, expected {(k, h, w)}")
        offs = np.asarray(offsets)
        if offs.dtype.kind not in "fiu":
            raise ValueError(f"offsets must be numbers, got dtype {offs.dtype}")
        if offs.shape != (k, 2):
            raise ValueError(f"offsets must have shape (K, 2) = ({k}, 2), got {offs.shape}")
        offs = np.ascontiguousarray(offs, dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(offs).all(axis=1))
        if bad.size:
            raise ValueError(f"offset of frame {bad[0]} is not finite: {offs[bad[0]].tolist()}")
        self.offsets = offs
        self.metadata = dict(metadata or {})

    @property
    def frames(self) -> int:
        """K, the number of frames."""
        return int(self.color.shape[0])

    @property
    def height(self) -> int:
        return int(self.color.shape[1])

    @property
    def width(self) -> int:
        return int(self.color.shape[2])

    def average(self) -> np.ndarray:
        """The plain HDR average of the frames, (H, W, 3); non-finite samples count as black."""
        img, _ = _core.average(self.color)
        return img

    def subset(self, frames: Any) -> Stack:
        """A stack of the given frame indices (for example the frames finished so far)."""
        idx = np.asarray(frames, dtype=np.intp)
        return Stack(
            self.color[idx], self.albedo[idx], self.normal[idx], self.depth[idx],
            self.offsets[idx], metadata=self.metadata,
        )

    def __repr__(self) -> str:
        return f"Stack(K={self.frames}, {self.width}x{self.height})"
