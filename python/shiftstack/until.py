"""`render --until`: render frames one by one until the stack's own estimate of the denoised
image's error (docs/error.md) reaches a target, or a time budget is spent.

After each frame (from `MIN_CHECK_FRAMES` on) the previews are rewritten with the error
estimate (`preview.update_preview(error=True)`), and rendering stops once the estimated
relMSE plus two of its standard errors (`core.error.upper_bound`) is at or below the
target. The render's frame budget (`--max-frames`) bounds it.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .io.stackdir import read_manifest
from .preview import update_preview

__all__ = ["Until", "parse_until", "until_after_frame", "MIN_CHECK_FRAMES"]

#: The estimate is first checked with this many frames (two halves of two frames: with one
#: frame a half has no spread to measure its noise by).
MIN_CHECK_FRAMES = 4


@dataclass(frozen=True)
class Until:
    """When to stop: an estimated relMSE at or below `relmse`, or `seconds` of rendering
    (the frames' own render times, summed over every run of a resumed render)."""

    relmse: float | None = None
    seconds: float | None = None

    def describe(self) -> str:
        parts = []
        if self.relmse is not None:
            parts.append(f"estimated relMSE <= {self.relmse:g}")
        if self.seconds is not None:
            parts.append(f"{self.seconds:g} s of rendering")
        return " or ".join(parts)


def _positive(key: str, text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"--until {key}={text}: not a number") from None
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"--until {key}={text}: must be a finite number > 0")
    return v


def parse_until(specs: list[str]) -> Until:
    """`relmse=X` and `time=S` (seconds), each at most once, given as several arguments or
    separated by commas."""
    found: dict[str, float] = {}
    for spec in specs:
        for item in filter(None, (x.strip() for x in spec.split(","))):
            key, sep, value = item.partition("=")
            if not sep or key not in ("relmse", "time"):
                raise ValueError(f"--until {item}: expected relmse=X or time=S")
            if key in found:
                raise ValueError(f"--until {key} is given twice")
            found[key] = _positive(key, value)
    if not found:
        raise ValueError("--until needs relmse=X or time=S")
    return Until(relmse=found.get("relmse"), seconds=found.get("time"))


def _render_seconds(out: Path) -> float:
    m = read_manifest(out)
    return float(sum(s for f in m.frames if isinstance(s := f.extra.get("seconds"), (int, float))))


def until_after_frame(until: Until, log: Any = None,
                      **params: Any) -> Callable[[Path], str | None]:
    """An `on_frame` callback for `render_stack`: rewrites the previews (with the error
    estimate where a relMSE target is set) and returns why to stop, or None to go on."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))

    def on_frame(out: Path) -> str | None:
        frames = len(read_manifest(out).frames)
        check = until.relmse is not None and frames >= MIN_CHECK_FRAMES
        rec = update_preview(out, error=check, **params)
        est, bound = rec.get("estimated_relmse"), rec.get("estimated_relmse_bound")
        if check and est is not None and bound is not None:
            log(f"{frames} frames: estimated relMSE {est:.5f}, upper bound {bound:.5f} "
                f"(target {until.relmse:g})")
            if bound <= until.relmse:
                return (f"estimated relMSE {est:.5f} (upper bound {bound:.5f}) <= "
                        f"{until.relmse:g} after {frames} frames")
        if until.seconds is not None:
            spent = _render_seconds(out)
            if spent >= until.seconds:
                return f"{spent:.1f} s of rendering >= {until.seconds:g} s after {frames} frames"
        return None

    return on_frame
