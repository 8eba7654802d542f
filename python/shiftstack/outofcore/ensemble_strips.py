"""Mode ensemble strip by strip (docs/ensemble.md, "Out of core"): each strip's members run
on its rows and the rows their weights' window reaches, each with its own halo, so that the
stack is never held whole. A first pass over the frames finds what no strip can know alone:
the depth normalisation, NFOR's depth of a miss and OIDN's exposure of each part's average.
"""

from __future__ import annotations

import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from .. import _core
from ..core.ensemble import solve_members
from ..core.error import halves, relative_error
from ..core.images import tonemap
from ..core.members import Exposure, Rows, Settings, member_halo, member_unavailable, run_member_rows
from ..core.stack import Stack
from .strips import StackFiles, aligned

__all__ = ["EnsembleRunner", "EnsembleStrips", "LocalEnsemble", "StripWork", "Whole",
           "ensemble_strip", "ensemble_strip_from_files", "weight_margin"]


def weight_margin(sigma: float) -> int:
    """Rows either side of a strip whose members its weights read, rounded up to whole
    bands so that the adaptive member's bands are the in-memory ones."""
    band = int(_core.BAND_ROWS)
    return -(-int(_core.ensemble_halo(sigma)) // band) * band


@dataclass(frozen=True)
class Whole:
    """What the first pass finds, per part (whole, half A, half B) as the members see
    each: the largest finite depth and OIDN's exposure of the part's average."""

    depth: tuple[float, ...]
    exposure: tuple[float, ...]


@dataclass(frozen=True)
class StripWork:
    """All that one strip's blend needs besides its rows of the frames: picklable, so that
    a cluster's worker can run `ensemble_strip` on it."""

    names: tuple[str, ...]
    settings: Settings
    solve: dict[str, Any]
    whole: Whole
    split: tuple[tuple[int, ...], tuple[int, ...]]
    offsets: Any
    height: int
    tonemap_operator: str
    tonemap_exposure: float
    #: Rows either side of a strip that its weights read, and that its members read
    #: around those.
    margin: int
    halo: int

    def rows(self, out: tuple[int, int]) -> tuple[tuple[int, int], tuple[int, int]]:
        """The rows the weights see (m0, m1) and the rows to read (r0, r1) for output rows
        out."""
        o0, o1 = out
        m0, m1 = max(0, o0 - self.margin), min(self.height, o1 + self.margin)
        return (m0, m1), (max(0, m0 - self.halo), min(self.height, m1 + self.halo))


def ensemble_strip(color: np.ndarray, albedo: np.ndarray, normal: np.ndarray, depth: np.ndarray,
                   work: StripWork, out: tuple[int, int]) -> dict[str, Any]:
    """The blend of output rows `out` from the frames' rows `work.rows(out)[1]`: the result
    `outofcore.stream` writes, with the members' seconds and where the adaptive member ran."""
    (m0, m1), (r0, _) = work.rows(out)
    o0, o1 = out
    settings = replace(work.settings, ran_on={})
    color, albedo, normal, depth = aligned(color, albedo, normal, depth)
    st = Stack(color, albedo, normal, depth, work.offsets)
    parts = (st, st.subset(list(work.split[0])), st.subset(list(work.split[1])))
    seconds: dict[str, float] = {}
    results = []
    for name in work.names:
        t = time.perf_counter()
        # the halves (parts 1 and 2), then the whole
        runs = {i: run_member_rows(name, Rows.of_whole(parts[i], r0, work.height, work.whole.depth[i],
                                                        work.whole.exposure[i]), (m0, m1), settings)
                for i in (1, 2, 0)}
        seconds[name] = time.perf_counter() - t
        results.append((runs[1], runs[2], runs[0]))
    a, b = (np.ascontiguousarray(np.nan_to_num(p.average()[m0 - r0:m1 - r0]), np.float32)
            for p in parts[1:])
    t = time.perf_counter()
    hdr, weights, blended = solve_members(results, (a, b), work.solve, settings.threads)
    seconds["weights"] = time.perf_counter() - t
    keep = slice(o0 - m0, o1 - m0)
    hdr, weights = hdr[keep], weights[keep]
    error = relative_error(hdr, (blended[0][keep], blended[1][keep]), (a[keep], b[keep]))
    rows = slice(o0 - r0, o1 - r0)
    return {"hdr": hdr, "ldr": tonemap(hdr, work.tonemap_operator, work.tonemap_exposure),
            "nonfinite": int(np.count_nonzero(~np.isfinite(color[:, rows]).all(-1))),
            "nonfinite_aux": 0, "kernel": "", "device": settings.ran_on.get("adaptive", "cpu"),
            "average": st.average()[rows], "error": error, "weights": weights,
            "member_seconds": seconds}


def ensemble_strip_from_files(stack: str, work: StripWork, out: tuple[int, int]) -> dict[str, Any]:
    """`ensemble_strip` on rows read from a stack directory (by a worker that sees it)."""
    return ensemble_strip(*StackFiles(stack).read(*work.rows(out)[1]), work, out)


class EnsembleRunner(Protocol):
    """Runs `ensemble_strip` on each strip of a plan and yields the results in order."""

    def ensemble(self, files: StackFiles, work: StripWork,
                 plan: list[tuple[int, int]]) -> Iterator[dict[str, Any]]: ...


class LocalEnsemble:
    """The strips in this process, one after another."""

    def ensemble(self, files: StackFiles, work: StripWork,
                 plan: list[tuple[int, int]]) -> Iterator[dict[str, Any]]:
        for out in plan:
            yield ensemble_strip(*files.read(*work.rows(out)[1]), work, out)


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

    def __call__(self, plan: list[tuple[int, int]], rows_per_read: int,
                 runner: EnsembleRunner | None = None) -> Iterator[dict[str, Any]]:
        files = self.files
        split = halves(files.offsets)
        work = StripWork(
            names=tuple(self.ran), settings=self.settings, solve=dict(self.solve),
            whole=self._first_pass(split, rows_per_read), split=split, offsets=files.offsets,
            height=files.height, tonemap_operator=self.tonemap_operator,
            tonemap_exposure=self.tonemap_exposure,
            margin=weight_margin(self.solve["ensemble_sigma"]),
            halo=max(member_halo(n, self.settings.params) for n in self.ran))
        for res in (runner or LocalEnsemble()).ensemble(files, work, plan):
            for name, sec in res.pop("member_seconds").items():
                self.member_seconds[name] = self.member_seconds.get(name, 0.0) + sec
            if res["device"] != "cpu":
                self.settings.ran_on["adaptive"] = res["device"]
            yield res

    def _first_pass(self, split: tuple[tuple[int, ...], tuple[int, ...]], rows: int) -> Whole:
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
        return Whole(depth=tuple(deepest), exposure=tuple(e.value() for e in exposures))
