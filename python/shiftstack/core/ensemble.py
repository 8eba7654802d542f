"""Mode ensemble (docs/ensemble.md): several denoisers ("members") run on the whole stack and
on its two halves; per pixel, the weights on the simplex that minimise the dual-buffer error
(each half's results against the other half's plain average, summed over a Gaussian
window) blend the whole stack's results. The arithmetic is the core's (`_core.ensemble`);
the members run here, each where it lives (OIDN through `pyoidn`).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
from tqdm import tqdm

from .. import _core
from .error import ErrorEstimate, halves, relative_error
from .filter import Result
from .images import tonemap
from .members import DEFAULT_MEMBERS, MEMBERS, MemberUnavailable, Settings, run_member
from .params import nonneg_int
from .stack import Stack

__all__ = ["ENSEMBLE_DEFAULTS", "ENSEMBLE_PARAMS", "MIN_ENSEMBLE_FRAMES", "ensemble", "solve_members",
           "validate_ensemble_params", "check_members", "check_stack", "check_frames"]

_CORE = dict(_core.ensemble_defaults())
MAX_MEMBERS = int(_CORE.pop("max_members"))
SIGMA_RANGE = (float(_CORE.pop("min_sigma")), float(_CORE.pop("max_sigma")))
#: The weight solve's parameters and defaults, as the core defines them.
ENSEMBLE_DEFAULTS: Mapping[str, Any] = MappingProxyType(_CORE)
ENSEMBLE_PARAMS: tuple[str, ...] = tuple(_CORE)
#: Frames the mode needs: two halves of two frames (NFOR splits each half again).
MIN_ENSEMBLE_FRAMES = 4


def validate_ensemble_params(**params: Any) -> dict[str, Any]:
    """The weight solve's parameters checked, defaults for those not given."""
    unknown = sorted(set(params) - set(ENSEMBLE_PARAMS))
    if unknown:
        raise ValueError(f"unknown ensemble parameter(s) {', '.join(unknown)}; expected "
                         f"{', '.join(ENSEMBLE_PARAMS)}")
    p = {**ENSEMBLE_DEFAULTS, **params}
    out: dict[str, Any] = {}
    for name in ENSEMBLE_PARAMS:
        try:
            v = float(p[name])
        except (TypeError, ValueError):
            raise ValueError(f"{name} must be a number, got {p[name]!r}") from None
        out[name] = v
    lo, hi = SIGMA_RANGE
    if not lo <= out["ensemble_sigma"] <= hi:
        raise ValueError(f"ensemble_sigma must be {lo:g} to {hi:g} pixels, got "
                         f"{p['ensemble_sigma']!r}")
    if not (np.isfinite(out["ensemble_ridge"]) and out["ensemble_ridge"] >= 0):
        raise ValueError(f"ensemble_ridge must be a finite number >= 0, got "
                         f"{p['ensemble_ridge']!r}")
    return out


def check_members(members: Sequence[str] | None) -> tuple[str, ...]:
    """The member names asked for (None: every member), checked."""
    if members is None:
        return DEFAULT_MEMBERS
    if isinstance(members, str):
        members = [m for m in members.split(",") if m]
    names = tuple(members)
    bad = [m for m in names if m not in MEMBERS]
    if bad:
        raise ValueError(f"unknown ensemble member(s) {', '.join(map(repr, bad))}; expected "
                         f"some of {', '.join(MEMBERS)}")
    if len(set(names)) != len(names):
        raise ValueError(f"ensemble members given twice: {', '.join(names)}")
    if not names:
        raise ValueError("the ensemble needs at least one member")
    if len(names) > MAX_MEMBERS:
        raise ValueError(f"at most {MAX_MEMBERS} ensemble members, got {len(names)}")
    return names


def check_stack(stack: Stack) -> None:
    """Mode ensemble's demands on the stack: whole frames, an even count of at least 4."""
    check_frames(stack.frames, stack.crops is not None)


def check_frames(k: int, cropped: bool) -> None:
    """`check_stack` from a stack's frame count and whether it has crop windows."""
    if cropped:
        raise ValueError("mode ensemble filters whole frames; this stack has frames over "
                         "windows (crops)")
    if k < MIN_ENSEMBLE_FRAMES or k % 2:
        raise ValueError(f"mode ensemble needs an even number of frames, at least "
                         f"{MIN_ENSEMBLE_FRAMES} (two halves of two), the stack has {k}")


def ensemble(stack: Stack, *, members: Sequence[str] | None = None, threads: int = 0,
             progress: bool = False, device: str | None = None,
             filter_params: Mapping[str, Any] | None = None,
             cache: dict[tuple[str, int], tuple[np.ndarray, float]] | None = None,
             **params: Any) -> Result:
    """Mode ensemble on `stack` (see the module's docstring): `members` (None: every one
    that can run here), `filter_params` the adaptive member's and the tone mapping's
    (`validate_params`' output), `params` the weight solve's (`ENSEMBLE_PARAMS`).

    A member that cannot run (OIDN not installed, NFOR on halves of an odd count) is left
    out and named in `Result.skipped`; with none left, ValueError. `Result.error` is always
    set: the dual-buffer estimate of the blend's error. `cache`: member results by (name,
    part: 0 the whole, 1 and 2 the halves) with the seconds each took, read where present
    and filled where not (for a caller that also runs the members alone, such as the
    evaluation: each member's seconds count in full either way)."""
    check_stack(stack)
    names = check_members(members)
    solve = validate_ensemble_params(**params)
    threads = nonneg_int("threads", threads)
    fp = dict(filter_params or {})
    settings = Settings(threads=threads, params={k: v for k, v in fp.items() if k != "mode"},
                        device=device)
    t0 = time.perf_counter()
    split = halves(stack.offsets)
    parts = (stack, stack.subset(list(split[0])), stack.subset(list(split[1])))
    ran: list[str] = []
    skipped: list[str] = []
    results: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
    seconds: dict[str, float] = {}
    bar = tqdm(total=3 * len(names) + 1, unit="run", desc="ensemble", file=sys.stderr,
               dynamic_ncols=True, disable=not progress)
    with bar:
        store = {} if cache is None else cache
        before = set(store)
        for name in names:
            start = bar.n
            try:
                # the halves first: a member that cannot run on them (NFOR on an odd count)
                # is found out before its run on the whole stack
                half_a, half_b, whole = (_member(name, i, parts[i], settings, store, bar)
                                         for i in (1, 2, 0))
            except MemberUnavailable as e:
                skipped.append(f"{name}: {e}")
                bar.update(3 - (bar.n - start))
                continue
            seconds[name] = sum(store[(name, i)][1] for i in range(3))
            ran.append(name)
            results.append((half_a, half_b, whole))
        if not ran:
            raise ValueError("mode ensemble: no member could run: " + "; ".join(skipped))
        average_a, average_b = (np.ascontiguousarray(np.nan_to_num(p.average()), np.float32)
                                for p in parts[1:])
        t = time.perf_counter()
        hdr, weights, blended_halves = solve_members(results, (average_a, average_b), solve,
                                                     threads)
        del results
        seconds["weights"] = time.perf_counter() - t
        bar.update(1)
    rel = relative_error(hdr, blended_halves, (average_a, average_b))
    estimate = ErrorEstimate(rel, float(np.mean(rel, dtype=np.float64)), split)
    ldr = tonemap(hdr, fp.get("tonemap", "srgb"), fp.get("exposure", 1.0))
    # the runs found in the cache count by their recorded seconds, as if they ran now
    reused = sum(v[1] for k, v in store.items() if k in before and k[0] in ran)
    nonfinite = int(np.count_nonzero(~np.isfinite(stack.color).all(-1)))
    return Result(ldr=ldr, hdr=hdr, frames=None, nonfinite=nonfinite,
                  params={**fp, "mode": "ensemble", **solve},
                  seconds=time.perf_counter() - t0 + reused,
                  kernel="", device=settings.ran_on.get("adaptive", "cpu"), error=estimate, weights=weights,
                  members=tuple(ran), member_seconds=seconds, skipped=tuple(skipped))


def solve_members(results: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                  averages: tuple[np.ndarray, np.ndarray], solve: Mapping[str, Any],
                  threads: int = 0) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """The core's weight solve and blend of the members' results (per member: half A, half
    B, whole) against the halves' plain averages: the blend, the weights and the weights'
    blends of the halves (for the error estimate)."""
    stacked = [np.ascontiguousarray(np.stack([r[i] for r in results]), np.float32)
               for i in range(3)]
    hdr, weights = _core.ensemble(
        stacked[0], stacked[1], stacked[2], averages[0], averages[1],
        sigma=solve["ensemble_sigma"], ridge=solve["ensemble_ridge"], threads=threads)
    return hdr, weights, (_core.ensemble_blend(stacked[0], weights),
                          _core.ensemble_blend(stacked[1], weights))


def _member(name: str, part: int, stack: Stack, settings: Settings,
            store: dict[tuple[str, int], tuple[np.ndarray, float]], bar: Any) -> np.ndarray:
    """Member `name` on part `part` of the stack, from `store` where it ran already."""
    if (name, part) not in store:
        t = time.perf_counter()
        image = run_member(name, stack, settings)
        store[(name, part)] = (image, time.perf_counter() - t)
    bar.update(1)
    return store[(name, part)][0]
