"""Rendering a stack directory: K shifted frames (and optionally a converged reference),
each written atomically as soon as it is done, resumable after a kill.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ShiftstackError, StackFormatError
from .exr import write_rgb
from .stack import OFFSET_SEQUENCES, make_offsets
from .stackdir import (
    MANIFEST,
    FrameEntry,
    Manifest,
    frame_file_name,
    load_frame,
    read_manifest,
    write_frame,
    write_manifest,
)

__all__ = ["RenderPlan", "RenderSummary", "render_stack", "render_reference", "REFERENCE_FILE"]

REFERENCE_FILE = "reference.exr"
# Test hook: the render SIGKILLs itself after writing this many frames, like a crash.
_KILL_AFTER = "SHIFTSTACK_TEST_KILL_AFTER_FRAMES"


@dataclass(frozen=True)
class RenderPlan:
    """What was asked for; a resumed render must ask for the same."""

    scene: str
    frames: int
    spp: int
    offsets: str
    width: int
    height: int
    seed: int
    reference_spp: int | None = None

    def same_frames(self, other: dict[str, Any]) -> list[str]:
        """Names of the settings that differ from a manifest's plan (reference aside)."""
        mine = asdict(self)
        return [k for k in ("scene", "frames", "spp", "offsets", "width", "height", "seed")
                if other.get(k) != mine[k]]


@dataclass
class RenderSummary:
    out: Path
    variant: str
    variant_reason: str
    rendered: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    reference: str = "none"  # "rendered", "skipped" or "none"
    seconds: float = 0.0


def _check_int(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {v!r}")
    return int(v)


def reference_spp_split(total: int, frames: int) -> list[int]:
    """`total` samples spread over the K offsets as evenly as possible."""
    base, rest = divmod(total, frames)
    return [base + (1 if k < rest else 0) for k in range(frames)]


def _existing(out: Path, plan: RenderPlan) -> Manifest | None:
    if not (out / MANIFEST).exists():
        return None
    m = read_manifest(out)
    prior = m.extra.get("render")
    if not isinstance(prior, dict):
        raise ShiftstackError(
            f"{out} already holds a stack that shiftstack render did not write; "
            "choose another --out"
        )
    diff = plan.same_frames(prior)
    if diff:
        detail = ", ".join(f"{k} {prior.get(k)!r} -> {getattr(plan, k)!r}" for k in diff)
        raise ShiftstackError(
            f"{out} holds a render with other settings ({detail}); choose another --out "
            "or delete it to start over"
        )
    return m


def render_stack(
    scene: Any,
    out: str | os.PathLike[str],
    *,
    frames: int,
    spp: int,
    offsets: str = "hammersley",
    width: int | None = None,
    height: int | None = None,
    seed: int = 0,
    variant: str = "auto",
    reference_spp: int | None = None,
    progress: bool = True,
    log: Any = None,
    preview: bool | dict[str, Any] = False,
) -> RenderSummary:
    """Renders K frames of `spp` samples with the named offsets into the directory `out`.

    Frames already in `out` (from an interrupted run of the same command) are skipped.
    `preview`: after each frame (and the reference), rewrite `out/preview/` (see
    `shiftstack.preview`); a dict gives the filter's parameters for it.
    """
    from .mitsuba.driver import MitsubaRenderer

    log = log or (lambda msg: print(msg, file=sys.stderr))
    frames = _check_int("frames", frames, 1, 4096)
    spp = _check_int("spp", spp, 1, 1 << 20)
    seed = _check_int("seed", seed, 0, (1 << 31) - 1)
    if reference_spp is not None:
        reference_spp = _check_int("reference_spp", reference_spp, 1, 1 << 24)
    if offsets not in OFFSET_SEQUENCES:
        raise ValueError(f"offsets must be one of {', '.join(OFFSET_SEQUENCES)}, got {offsets!r}")
    out = Path(out)
    t0 = time.perf_counter()
    renderer = MitsubaRenderer(scene, width=width, height=height, variant=variant)
    log(f"mitsuba variant {renderer.choice.variant} ({renderer.choice.reason})")
    scene_name = renderer.scene_info["name"]
    if renderer.scene_info["kind"] == "file":
        scene_name = renderer.scene_info["path"]
    plan = RenderPlan(scene_name, frames, spp, offsets, renderer.width, renderer.height, seed,
                      reference_spp)
    out.mkdir(parents=True, exist_ok=True)
    prior = _existing(out, plan)
    offs = make_offsets(offsets, frames)
    done: dict[int, FrameEntry] = {}
    if prior is not None:
        by_file = {f.file: f for f in prior.frames}
        for k in range(frames):
            entry = by_file.get(frame_file_name(k))
            if entry is not None and (out / entry.file).is_file():
                done[k] = entry
    summary = RenderSummary(out, renderer.choice.variant, renderer.choice.reason)
    extra: dict[str, Any] = {
        "renderer": renderer.info,
        "scene": renderer.scene_info,
        "render": asdict(plan),
        "frames_planned": frames,
    }
    if prior is not None and isinstance(prior.extra.get("reference"), dict):
        extra["reference"] = prior.extra["reference"]

    def save_manifest() -> None:
        entries = [done[k] for k in sorted(done)]
        if entries:
            write_manifest(out, Manifest(plan.width, plan.height, entries, extra=extra))

    # A frame file renamed into place just before a kill, but not yet in the manifest, is
    # complete (writes are atomic): adopt it rather than render it again.
    for k in range(frames):
        f = out / frame_file_name(k)
        if k not in done and f.is_file():
            try:
                load_frame(f, plan.width, plan.height)
            except StackFormatError:
                continue
            done[k] = _entry(k, offs[k], spp, renderer.seeds(seed, "frame", k, spp),
                             renderer.choice.variant, None)
    kill_after = int(os.environ.get(_KILL_AFTER, "0") or 0)
    ref_needed = reference_spp is not None and not _reference_done(out, extra, reference_spp)
    todo = [k for k in range(frames) if k not in done]
    summary.skipped = sorted(done)
    if summary.skipped:
        log(f"resuming: {len(summary.skipped)} of {frames} frames already rendered, skipped")
    save_manifest()
    bar = _progress(len(todo) + (frames if ref_needed else 0), progress)

    def reference() -> None:
        if reference_spp is None:
            return
        if not ref_needed:
            summary.reference = "skipped"
            return
        bar.set_description("reference")
        _render_reference(renderer, out, offs, reference_spp, seed, bar)
        extra["reference"] = {"file": REFERENCE_FILE, "spp": reference_spp, "offsets": offsets}
        save_manifest()
        summary.reference = "rendered"
        bar.set_description("render")

    # With previews, the reference comes first, so that every preview is measured against it.
    if preview:
        reference()
    for k in todo:
        seeds = renderer.seeds(seed, "frame", k, spp)
        t = time.perf_counter()
        fr = renderer.render_frame((offs[k, 0], offs[k, 1]), spp, seeds)
        write_frame(out / frame_file_name(k), fr.color, fr.albedo, fr.normal, fr.depth)
        done[k] = _entry(k, offs[k], spp, seeds, renderer.choice.variant,
                         time.perf_counter() - t)
        save_manifest()
        summary.rendered.append(k)
        bar.update(1)
        if preview:
            _preview(out, preview, log)
        if kill_after and len(summary.rendered) >= kill_after:
            os.kill(os.getpid(), signal.SIGKILL)
    if not preview:
        reference()
    elif not todo and ref_needed:
        _preview(out, preview, log)
    bar.close()
    summary.seconds = time.perf_counter() - t0
    return summary


def _preview(out: Path, preview: bool | dict[str, Any], log: Any) -> None:
    """Previews are a view of the frames, which are already safe on disk: a failure to make
    one is reported, and the render goes on."""
    from .preview import update_preview

    try:
        update_preview(out, **(preview if isinstance(preview, dict) else {}))
    except (ShiftstackError, ValueError, OSError) as e:
        log(f"preview not updated: {e}")


def _entry(k: int, off: np.ndarray, spp: int, seeds: list[int], variant: str,
           seconds: float | None) -> FrameEntry:
    extra: dict[str, Any] = {"index": k, "spp": spp, "seed": seeds[0], "variant": variant}
    if len(seeds) > 1:
        extra["seeds"] = seeds
    if seconds is not None:
        extra["seconds"] = round(seconds, 3)
    return FrameEntry(frame_file_name(k), (float(off[0]), float(off[1])), extra)


def _reference_done(out: Path, extra: dict[str, Any], spp: int) -> bool:
    ref = extra.get("reference")
    return (isinstance(ref, dict) and ref.get("spp") == spp
            and (out / REFERENCE_FILE).is_file())


def _render_reference(renderer: Any, out: Path, offs: np.ndarray, total: int,
                      seed: int, bar: Any) -> None:
    write_rgb(out / REFERENCE_FILE, _reference_image(renderer, offs, total, seed, bar))


def _reference_image(renderer: Any, offs: np.ndarray, total: int, seed: int,
                     bar: Any) -> np.ndarray:
    """The HDR average over the offsets, `total` samples in all."""
    acc = np.zeros((renderer.height, renderer.width, 3), np.float64)
    for k, n in enumerate(reference_spp_split(total, len(offs))):
        if n > 0:
            img = renderer.render_color((offs[k, 0], offs[k, 1]), n,
                                        renderer.seeds(seed, "reference", k, n))
            acc += img.astype(np.float64) * n
        bar.update(1)
    return (acc / total).astype(np.float32)


def _progress(total: int, enabled: bool) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, unit="frame", desc="render", disable=not enabled or total == 0,
                file=sys.stderr, dynamic_ncols=True)


def render_reference(
    scene: Any,
    path: str | os.PathLike[str],
    *,
    frames: int,
    spp: int,
    offsets: str = "hammersley",
    width: int | None = None,
    height: int | None = None,
    seed: int = 0,
    variant: str = "auto",
    progress: bool = True,
) -> Path:
    """Renders only a converged reference: `spp` samples in all over the K offsets of the
    named sequence, averaged in HDR, written atomically to `path` (an EXR). An existing
    file is kept: the caller names the file by what it holds (scene, size, spp, offsets)."""
    from .mitsuba.driver import MitsubaRenderer

    path = Path(path)
    if path.is_file():
        return path
    frames = _check_int("frames", frames, 1, 4096)
    spp = _check_int("spp", spp, 1, 1 << 24)
    renderer = MitsubaRenderer(scene, width=width, height=height, variant=variant)
    path.parent.mkdir(parents=True, exist_ok=True)
    bar = _progress(frames, progress)
    bar.set_description("reference")
    img = _reference_image(renderer, make_offsets(offsets, frames), spp, seed, bar)
    bar.close()
    write_rgb(path, img)
    return path
