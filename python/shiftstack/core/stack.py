"""The in-memory stack: K frames of colour, albedo, normal and depth, with their offsets."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core

__all__ = ["Stack", "SobolOffsets", "Offsets", "hammersley", "none_offsets", "make_offsets",
           "frame_offset", "recorded_offset", "core_offsets", "progressive", "check_crops",
           "core_crops", "depth_max_in_crops",
           "OFFSET_SEQUENCES", "FRAME_SEQUENCES"]

OFFSET_SEQUENCES = ("hammersley", "progressive", "none", "sobol")
#: The sequences of one offset per frame (a camera shift), which any renderer can render.
FRAME_SEQUENCES = ("hammersley", "progressive", "none")
#: Largest Sobol seed and point index: both are 32-bit.
SOBOL_MAX = (1 << 32) - 1


@dataclass(frozen=True)
class SobolOffsets:
    """Per-pixel offsets: frame k's offset at pixel (x, y) is point `points[k]` of that
    pixel's own Owen-scrambled Sobol (0, 2)-sequence under `seed` (docs/method.md section 1).
    The seed and the points are all it takes to recompute them."""

    seed: int
    points: tuple[int, ...]

    def __post_init__(self) -> None:
        for name, v in (("seed", self.seed), *((f"point {i}", p) for i, p in enumerate(self.points))):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= SOBOL_MAX:
                raise ValueError(f"Sobol offsets: {name} must be an integer in 0..{SOBOL_MAX}, "
                                 f"got {v!r}")
        object.__setattr__(self, "seed", int(self.seed))
        object.__setattr__(self, "points", tuple(int(p) for p in self.points))
        if not self.points:
            raise ValueError("a stack needs at least one frame, got K = 0")

    def __len__(self) -> int:
        return len(self.points)

    def __getitem__(self, idx: Any) -> SobolOffsets:
        """The offsets of the frames `idx` (an index array or slice)."""
        picked = np.asarray(self.points, dtype=np.int64)[idx]
        return SobolOffsets(self.seed, tuple(int(p) for p in np.atleast_1d(picked)))

    def per_pixel(self, width: int, height: int, first_row: int = 0,
                  rows: int | None = None) -> np.ndarray:
        """float32 (K, rows, width, 2): every frame's offsets at image rows
        first_row..first_row + rows (all rows by default)."""
        return _core.sobol_offsets(self.seed, list(self.points), int(width), int(height),
                                   int(first_row), rows)

    def frame(self, k: int, width: int, height: int) -> np.ndarray:
        """float32 (height, width, 2): frame k's offset at every pixel."""
        return self[[k]].per_pixel(width, height)[0]


#: A stack's offsets: (K, 2) float64 shared by each frame's pixels, or per pixel.
Offsets = np.ndarray | SobolOffsets


def core_offsets(offsets: Offsets) -> tuple[np.ndarray, tuple[int, list[int]] | None]:
    """The offsets as the core takes them: the (K, 2) array and, for per-pixel offsets, its
    `sobol=(seed, points)` argument (the array is then zeros, unused)."""
    if isinstance(offsets, SobolOffsets):
        return np.zeros((len(offsets), 2)), (offsets.seed, list(offsets.points))
    return np.require(offsets, np.float64, ["C", "A"]), None


def recorded_offset(offsets: Offsets, k: int) -> tuple[float, float] | int:
    """What a stack's manifest records for frame k: its (x, y), or its Sobol point."""
    if isinstance(offsets, SobolOffsets):
        return offsets.points[k]
    return (float(offsets[k, 0]), float(offsets[k, 1]))


def frame_offset(offsets: Offsets, k: int, width: int,
                 height: int) -> tuple[float, float] | np.ndarray:
    """What a renderer needs for frame k: the frame's (x, y), or its (H, W, 2) per-pixel
    offsets."""
    if isinstance(offsets, SobolOffsets):
        return offsets.frame(k, width, height)
    return (float(offsets[k, 0]), float(offsets[k, 1]))


def hammersley(k: int) -> np.ndarray:
    """The K-point centred Hammersley offsets, (K, 2) float64 in pixels, (x, y) in [-0.5, 0.5).

    `o_k = (k / K, radical_inverse_base2(k)) - 0.5`.
    """
    return _core.hammersley(_count(k))


def _radical_inverse(i: int) -> float:
    return int(f"{i:032b}"[::-1], 2) / 2.0 ** 32


def _sobol_dim1(i: int) -> float:
    """Point i of the base-2 Sobol sequence's second dimension (the core's `sobol_dim1_bits`:
    direction numbers v_0 = 2^31, v_(b+1) = v_b ^ (v_b >> 1))."""
    v, out = 1 << 31, 0
    while i:
        if i & 1:
            out ^= v
        i >>= 1
        v ^= v >> 1
    return out / 2.0 ** 32


def progressive(k: int) -> np.ndarray:
    """The first K points of the Sobol (0, 2)-sequence, centred: (K, 2) float64,
    `o_k = (radical_inverse_base2(k), sobol_dim1(k)) - 0.5`. Unlike Hammersley's, whose
    first frames all lie to one side, every first 2^m of them are as evenly spread as a
    2^m-point Hammersley set (a (0, m, 2)-net): the offsets of a render that may stop at any
    frame (`render --until`)."""
    n = _count(k)
    return np.array([(_radical_inverse(i) - 0.5, _sobol_dim1(i) - 0.5) for i in range(n)],
                    dtype=np.float64).reshape(n, 2)


def none_offsets(k: int) -> np.ndarray:
    """K zero offsets, (K, 2): the paper's limiting case without shifts."""
    return _core.none_offsets(_count(k))


def make_offsets(name: str, k: int, seed: int = 0) -> Offsets:
    """Offsets of a named sequence: "hammersley", "progressive", "none", or "sobol" (per
    pixel, scrambled with `seed`)."""
    if name == "hammersley":
        return hammersley(k)
    if name == "progressive":
        return progressive(k)
    if name == "none":
        return none_offsets(k)
    if name == "sobol":
        return SobolOffsets(seed, tuple(range(_count(k))))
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
    return np.require(arr, requirements=["C", "A"])  # the core reads aligned, contiguous memory


def _reference(a: Any, height: int, width: int) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype != np.float32:
        raise ValueError(f"reference must be float32, got {arr.dtype} (convert with "
                         ".astype(np.float32))")
    if arr.shape != (height, width, 3):
        raise ValueError(f"reference must have shape (H, W, 3) = {(height, width, 3)}, got "
                         f"{arr.shape}")
    return np.ascontiguousarray(arr)


def check_crops(crops: Any, k: int, width: int, height: int) -> np.ndarray | None:
    """(K, 4) int64 windows [x0, y0, x1, y1] inside the image and not empty, whose union
    covers it; None stays None. ValueError naming the frame or the uncovered pixel."""
    if crops is None:
        return None
    c = np.asarray(crops)
    if c.dtype.kind not in "iu" or c.shape != (k, 4):
        raise ValueError(f"crops must be (K, 4) = ({k}, 4) integers [x0, y0, x1, y1], got "
                         f"{c.dtype} {c.shape}")
    c = c.astype(np.int64)
    for j, (x0, y0, x1, y1) in enumerate(c.tolist()):
        if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
            raise ValueError(f"frame {j}'s crop [{x0}, {y0}, {x1}, {y1}] is empty or outside "
                             f"the {width}x{height} image")
    covered = np.zeros((height, width), dtype=bool)
    for x0, y0, x1, y1 in c.tolist():
        covered[y0:y1, x0:x1] = True
    if not covered.all():
        y, x = np.argwhere(~covered)[0]
        raise ValueError(f"no frame covers pixel ({x}, {y}): the frames' crops must cover the "
                         "image")
    return c


def depth_max_in_crops(depth: np.ndarray, crops: np.ndarray, first_row: int = 0) -> float:
    """The largest finite, positive depth of (K, n, W) rows first_row.. inside each frame's
    crop (0 where there is none): what lies outside a frame's window is never read."""
    best = 0.0
    n = depth.shape[1]
    for j, (x0, y0, x1, y1) in enumerate(crops.tolist()):
        r0, r1 = max(y0 - first_row, 0), min(y1 - first_row, n)
        if r1 > r0:
            part = np.ascontiguousarray(depth[j, r0:r1, x0:x1])
            best = max(best, _core.depth_max(part))
    return best


def core_crops(crops: np.ndarray | None) -> list[tuple[int, int, int, int]] | None:
    """Crops as the core's `crops=` argument."""
    if crops is None:
        return None
    return [(int(a), int(b), int(c), int(d)) for a, b, c, d in crops.tolist()]


class Stack:
    """K frames of H x W pixels and their sub-pixel offsets.

    color, albedo, normal: float32 (K, H, W, 3); depth: float32 (K, H, W);
    offsets: (K, 2) float, in pixels, (x, y), or per pixel (`SobolOffsets`). Frame k's pixel
    (x, y) integrates the footprint centred at (x + 0.5 + ox, y + 0.5 + oy) of the unshifted
    image plane (x right, y down).
    `metadata` is free-form (it is written to the manifest by `save`).
    `crops`: per frame the window of the image it covers, (K, 4) integers [x0, y0, x1, y1]
    (half-open; `render --until` renders more frames where the image needs them), or None:
    every frame covers the whole image. Outside its window a frame's values are not read;
    every pixel must be covered by some frame. Modes adaptive and noshift filter cropped
    stacks; mode shift refuses them.
    `reference`: a converged image of the same view, float32 (H, W, 3) linear HDR, or None
    (`load_stack` reads a stack directory's, `save_stack` writes it).
    """

    __slots__ = ("color", "albedo", "normal", "depth", "offsets", "metadata", "crops",
                 "reference")

    def __init__(
        self,
        color: Any,
        albedo: Any,
        normal: Any,
        depth: Any,
        offsets: Any,
        *,
        metadata: dict[str, Any] | None = None,
        crops: Any = None,
        reference: Any = None,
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
        self.metadata = dict(metadata or {})
        self.crops = check_crops(crops, k, w, h)
        self.reference = None if reference is None else _reference(reference, h, w)
        if isinstance(offsets, SobolOffsets):
            if len(offsets) != k:
                raise ValueError(f"Sobol offsets name {len(offsets)} points for K = {k} frames")
            self.offsets: Offsets = offsets
            return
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
        img, _ = _core.average(self.color, crops=self.core_crops())
        return img

    def subset(self, frames: Any) -> Stack:
        """A stack of the given frame indices (for example the frames finished so far)."""
        idx = np.asarray(frames, dtype=np.intp)
        return Stack(
            self.color[idx], self.albedo[idx], self.normal[idx], self.depth[idx],
            self.offsets[idx], metadata=self.metadata,
            crops=None if self.crops is None else self.crops[idx], reference=self.reference,
        )

    def core_crops(self) -> list[tuple[int, int, int, int]] | None:
        """The crops as the core takes them (None where every frame is whole)."""
        return core_crops(self.crops)

    @property
    def offset_kind(self) -> str:
        """"sobol" for per-pixel offsets, else "frames" (one shared offset per frame)."""
        return "sobol" if isinstance(self.offsets, SobolOffsets) else "frames"

    def __repr__(self) -> str:
        return f"Stack(K={self.frames}, {self.width}x{self.height})"
