"""Mode ensemble strip by strip (docs/ensemble.md, "Out of core"): each strip's members run
on its rows and the rows their weights' window reaches, each with its own halo, so that the
stack is never held whole. A first pass over the frames finds what no strip can know alone:
the depth normalisation, NFOR's depth of a miss and OIDN's exposure of each part's average.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import _core
from ..core.ensemble import solve_members
from ..core.error import halves, relative_error
from ..core.images import tonemap
from ..core.members import Exposure, Rows, Settings, member_halo, member_unavailable, run_member_rows
from ..core.stack import Stack
from .strips import StackFiles

__all__ = ["EnsembleStrips", "weight_margin"]


def weight_margin(sigma: float) -> int:
    """Rows either side of a strip whose members its weights read, rounded up to whole
    bands so that the adaptive member's bands are the in-memory ones."""
    band = int(_core.BAND_ROWS)
    return -(-int(_core.ensemble_halo(sigma)) // band) * band


@dataclass
class _Whole:
    """What the first pass finds, per part (whole, half A, half B) as the members see
    each: the largest finite depth and OIDN's exposure of the part's average."""

    depth: tuple[float, ...]
    exposure: tuple[float, ...]


@dataclass
class EnsembleStrips:
    """The strips' results, in order, as `outofcore.stream` writes them; what ran and what
    it cost, summed over the strips."""

    files: StackFiles
    names: Sequence[str]
    settings: Settings
    solve: dict[str, Any]
    #: The result's tone mapping (operator and exposure), as the other modes'.
    tonemap_operator: str = "srgb"
    tonemap_exposure: float = 1.0
    ran: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    member_seconds: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # what cannot run is known before any strip, so that every strip blends the same
        # members and the weights' file has its channels from the start
        half = self.files.frames // 2
        for name in self.names:
            why = member_unavailable(name, half)
            if why:
                self.skipped.append(f"{name}: {why}")
            else:
                self.ran.append(name)
        if not self.ran:
            raise ValueError("mode ensemble: no member could run: " + "; ".join(self.skipped))

    def __call__(self, plan: list[tuple[int, int]], rows_per_read: int) -> Iterator[dict[str, Any]]:
        files = self.files
        split = halves(files.offsets)
        whole = self._first_pass(split, rows_per_read)
        names = self.ran
        wm = weight_margin(self.solve["ensemble_sigma"])
        halo = max(member_halo(n, self.settings.params) for n in names)
        for o0, o1 in plan:
            m0, m1 = max(0, o0 - wm), min(files.height, o1 + wm)
            r0, r1 = max(0, m0 - halo), min(files.height, m1 + halo)
            color, albedo, normal, depth = files.read(r0, r1)
            st = Stack(color, albedo, normal, depth, files.offsets)
            parts = (st, st.subset(list(split[0])), st.subset(list(split[1])))
            results = []
            for name in self.ran:
                t = time.perf_counter()
                # the halves (parts 1 and 2), then the whole
                runs = {i: run_member_rows(name, self._rows(parts[i], r0, whole, i), (m0, m1),
                                           self.settings) for i in (1, 2, 0)}
                self.member_seconds[name] = (self.member_seconds.get(name, 0.0)
                                             + time.perf_counter() - t)
                results.append((runs[1], runs[2], runs[0]))
            a, b = (np.ascontiguousarray(np.nan_to_num(p.average()[m0 - r0:m1 - r0]), np.float32)
                    for p in parts[1:])
            averages = (a, b)
            t = time.perf_counter()
            hdr, weights, blended = solve_members(results, averages, self.solve,
                                                  self.settings.threads)
            self.member_seconds["weights"] = (self.member_seconds.get("weights", 0.0)
                                              + time.perf_counter() - t)
            keep = slice(o0 - m0, o1 - m0)
            hdr, weights = hdr[keep], weights[keep]
            error = relative_error(hdr, (blended[0][keep], blended[1][keep]),
                                   (averages[0][keep], averages[1][keep]))
            rows = slice(o0 - r0, o1 - r0)
            yield {"hdr": hdr, "ldr": tonemap(hdr, self.tonemap_operator, self.tonemap_exposure),
                   "nonfinite": int(np.count_nonzero(~np.isfinite(color[:, rows]).all(-1))),
                   "nonfinite_aux": 0, "kernel": "",
                   "device": self.settings.ran_on.get("adaptive", "cpu"),
                   "average": st.average()[rows], "error": error, "weights": weights}
            del color, albedo, normal, depth, st, parts, results

    def _rows(self, part: Stack, first: int, whole: _Whole, i: int) -> Rows:
        return Rows.of_whole(part, first, self.files.height, whole.depth[i], whole.exposure[i])

    def _first_pass(self, split: tuple[tuple[int, ...], tuple[int, ...]], rows: int) -> _Whole:
        """The stack-wide numbers, from the frames read `rows` rows at a time."""
        files = self.files
        h, w = files.height, files.width
        exposures = [Exposure(h, w) for _ in range(3)]
        deepest = [0.0, 0.0, 0.0]
        oidn = any(n in ("oidn", "oidn-color") for n in self.ran)
        parts = (list(range(files.frames)), list(split[0]), list(split[1]))
        for y0 in range(0, h, rows):
            y1 = min(h, y0 + rows)
            color, depth = files.read_color_depth(y0, y1)
            for i, frames in enumerate(parts):
                deepest[i] = max(deepest[i], _core.depth_max(np.ascontiguousarray(depth[frames])))
                if oidn:
                    exposures[i].add(_core.average(np.ascontiguousarray(color[frames]))[0], y0)
        return _Whole(depth=tuple(deepest), exposure=tuple(e.value() for e in exposures))
