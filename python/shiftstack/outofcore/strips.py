"""The unit of out-of-core work: a strip of rows with its halo, read from a stack directory
and filtered by the core. Here or in a cluster's worker, a strip is filtered the same way.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import _core
from ..core.error import estimate_from_halves, halves
from ..core.stack import Offsets, core_crops, core_offsets, depth_max_in_crops
from ..io.exr import RowReader
from ..io.stackdir import FRAME_CHANNELS, Manifest, frame_path, read_manifest, stack_dir

__all__ = ["Strip", "StackFiles", "aligned", "filter_strip", "filter_strip_from_files"]

_CHANNELS = tuple(c for names in FRAME_CHANNELS.values() for c in names)


@dataclass(frozen=True)
class Strip:
    """Image rows `out_start..out_end` of an image of `image_height` rows, filtered from
    input rows `in_start..in_end` (the output rows and the mode's halo), with the stack-wide
    depth normalisation `depth_scale` (which a strip alone cannot know)."""

    in_start: int
    in_end: int
    out_start: int
    out_end: int
    image_height: int
    depth_scale: float

    @property
    def rows(self) -> tuple[int, int]:
        """The input rows to read."""
        return self.in_start, self.in_end

    def core_args(self) -> tuple[int, int, int, int, float]:
        """The core's `strip=` argument."""
        return (self.in_start, self.image_height, self.out_start, self.out_end,
                float(self.depth_scale))


class StackFiles:
    """The frames of a stack directory, opened for reading by rows. Opening validates every
    frame's size and channels without decoding pixels."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.dir = stack_dir(path)
        self.manifest: Manifest = read_manifest(self.dir)
        m = self.manifest
        self.width, self.height, self.frames = m.width, m.height, len(m.frames)
        self.offsets: Offsets = m.offsets()
        self.crops = m.crops(str(self.dir / "stack.json"))
        self._readers = [RowReader(frame_path(self.dir, f.file), _CHANNELS, m.width, m.height,
                                   "frame", "the manifest says") for f in m.frames]

    def read(self, y0: int, y1: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows y0..y1 of every frame: color, albedo, normal (K, n, W, 3), depth (K, n, W)."""
        b = self._buffers(y0, y1, ("color", "albedo", "normal", "depth"))
        return b["color"], b["albedo"], b["normal"], b["depth"]

    def read_color_depth(self, y0: int, y1: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows y0..y1 of every frame's colour (K, n, W, 3) and depth (K, n, W) only."""
        b = self._buffers(y0, y1, ("color", "depth"))
        return b["color"], b["depth"]

    def _buffers(self, y0: int, y1: int, buffers: tuple[str, ...]) -> dict[str, np.ndarray]:
        """The named buffers (`FRAME_CHANNELS`' keys) of rows y0..y1 of every frame, each
        decoding only its channels."""
        k, n, w = self.frames, y1 - y0, self.width
        out = {b: np.empty((k, n, w, len(FRAME_CHANNELS[b])), np.float32) for b in buffers}
        names = [c for b in buffers for c in FRAME_CHANNELS[b]]
        for j, reader in enumerate(self._readers):
            ch = reader.read(y0, y1, names)
            for b in buffers:
                for c, name in enumerate(FRAME_CHANNELS[b]):
                    out[b][j, :, :, c] = ch[name]
        if "depth" in out:
            out["depth"] = out["depth"][..., 0]
        return out

    def depth_scale(self, rows: int) -> float:
        """The stack-wide depth normalisation (the largest finite, positive depth; 1 where
        every pixel is a miss), from the depth channels read `rows` rows at a time."""
        z = FRAME_CHANNELS["depth"][0]
        best = 0.0
        for j, reader in enumerate(self._readers):
            for y0 in range(0, self.height, rows):
                part = reader.read(y0, min(self.height, y0 + rows), [z])[z]
                if self.crops is None:
                    best = max(best, _core.depth_max(np.ascontiguousarray(part)))
                else:  # only inside the frame's window
                    best = max(best, depth_max_in_crops(part[None], self.crops[j:j + 1], y0))
        return best if best > 0 else 1.0


def aligned(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    """The arrays as float32 in aligned, contiguous memory. Arrays that crossed the network
    to a cluster's worker may arrive unaligned in their message buffer, which the core
    refuses: those (and only those) are copied."""
    return tuple(np.require(a, np.float32, ["C", "A"]) for a in arrays)


def filter_strip(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray, depth: np.ndarray,
                 offsets: Offsets, strip: Strip,
                 params: dict[str, Any], average: bool, threads: int = 0,
                 kernel: str = "auto", keep_frames: bool = True,
                 gpu: bool | None = None, error: bool = False,
                 crops: np.ndarray | None = None) -> dict[str, Any]:
    """The filter of one strip (and the plain average of its output rows): the unit of work
    of out-of-core denoising, here or on a cluster's worker. `keep_frames`: return the
    strip's filtered frames (mode shift); without them the strip never holds them. `gpu`:
    the core's device argument (`core.device.Placement.gpu`; None: the CPU). `error`: also
    the estimated relative error of its output rows (`"error"`, docs/error.md), from its
    halves filtered with the same strip geometry: bitwise the in-memory estimate. `crops`:
    the frames' windows in image coordinates (`Stack.crops`)."""
    color, albedo, normal, depth = aligned(color, albedo, normal, depth)
    shared, sobol = core_offsets(offsets)
    res = _core.denoise(color, albedo, normal, depth, shared, threads=threads, kernel=kernel,
                        strip=strip.core_args(), keep_frames=keep_frames, sobol=sobol,
                        gpu=gpu, crops=core_crops(crops), **params)
    if average:
        i0, o0, o1 = strip.in_start, strip.out_start, strip.out_end
        res["average"] = _core.average(np.ascontiguousarray(color[:, o0 - i0:o1 - i0]),
                                       crops=core_crops(crops), first_row=o0,
                                       image_height=strip.image_height)[0]
    if error:
        core_kw = dict(threads=threads, kernel=kernel, gpu=gpu, **params)
        res["error"] = estimate_from_halves(res["hdr"], (color, albedo, normal, depth), offsets,
                                            crops, halves(offsets, crops), strip.core_args(),
                                            core_kw)
    return res


def filter_strip_from_files(stack: str, strip: Strip, params: dict[str, Any], average: bool,
                            keep_frames: bool, error: bool = False) -> dict[str, Any]:
    """`filter_strip` on rows read from a stack directory (by a worker that sees it)."""
    files = StackFiles(stack)
    return filter_strip(*files.read(*strip.rows), files.offsets, strip, params, average,
                        keep_frames=keep_frames, error=error, crops=files.crops)
