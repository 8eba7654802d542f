"""Progressive previews (docs/method.md section 5): after each finished frame, the plain average
and the filtered image over the frames so far, and how they compare with a reference.

Everything goes to `DIR/preview/`, each file replaced atomically (a reader sees the old
file or the new one, never half of one):

- `average.png`, `average.exr`: the plain mean of frames 1..k (tone-mapped / HDR);
- `filtered.png`, `filtered.exr`: the filter over frames 1..k;
- `progress.json`: frames done and planned, times, PSNR / relMSE / FLIP against
  `reference.exr` where it exists, and the history of earlier updates;
- with `error=True`, `error.exr` and `error.png`: the filtered image's estimated error
  (docs/error.md), and its mean, the estimated relMSE, in `progress.json`.

The filter runs out of core (`outofcore.denoise_stack_dir`), so previews of big frames stay in
bounded memory. FLIP needs whole images and is computed up to `FLIP_MAX_PIXELS`.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from .core.ensemble import check_frames
from .core.error import MIN_FRAMES, error_heat_map, upper_bound
from .core.images import srgb_decode
from .core.images import tonemap as tm
from .core.metrics import flip
from .errors import DependencyError, ShiftstackError, StackFormatError
from .io.atomic import remove_stale_temporaries, write_text_atomic
from .io.exr import RowReader, read_channels, read_rgb, write_rgb
from .io.png import write_png
from .io.stackdir import MANIFEST, read_manifest, stack_dir
from .outofcore import denoise_stack_dir
from .render import REFERENCE_FILE

__all__ = ["PREVIEW_DIR", "PROGRESS_FILE", "FLIP_MAX_PIXELS", "update_preview", "watch",
           "read_progress", "stack_state", "preview_after_frame"]

PREVIEW_DIR = "preview"
PROGRESS_FILE = "progress.json"
FORMAT = "shiftstack-preview"
#: The error estimate's previews.
ERROR_FILES = ("error.exr", "error.png", "error_map.exr")
#: FLIP of larger previews is skipped (it needs whole images and takes seconds per MP).
FLIP_MAX_PIXELS = 4 << 20
#: Keywords only mode ensemble takes, dropped where its preview falls back to mode adaptive.
ENSEMBLE_ONLY = ("members", "ensemble_params", "weights_out")


def read_progress(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """`DIR/preview/progress.json`, or None where there is none (or it is unreadable)."""
    p = stack_dir(path) / PREVIEW_DIR / PROGRESS_FILE
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and data.get("format") == FORMAT else None


def stack_state(path: str | os.PathLike[str]) -> tuple[Any, ...] | None:
    """What a preview depends on: the frame files listed, their sizes and times, and the
    reference's; None while the stack has no manifest yet."""
    d = stack_dir(path)
    try:
        m = read_manifest(d)
    except StackFormatError:
        return None
    files: list[tuple[str, int | None, int | None]] = []
    for f in [*(e.file for e in m.frames), REFERENCE_FILE]:
        try:
            st = (d / f).stat()
            files.append((f, st.st_size, st.st_mtime_ns))
        except OSError:
            files.append((f, None, None))
    return tuple(files)


def _flip_pair(ref_path: Path, images: dict[str, Path], tonemap: str, exposure: float
               ) -> dict[str, float]:
    def ldr(p: Path) -> np.ndarray:
        ch = read_channels(p)
        return tm(np.stack([ch["R"], ch["G"], ch["B"]], axis=-1), tonemap, exposure)

    ref = ldr(ref_path)
    return {name: flip(ldr(p), ref)[0] for name, p in images.items()}


def update_preview(path: str | os.PathLike[str], *, threads: int = 0,
                   tile_rows: int | None = None, error: bool = False,
                   **params: Any) -> dict[str, Any]:
    """Filters the frames a stack has so far and rewrites its previews; returns the new
    progress record (also written to `preview/progress.json`). `error`: also estimate the
    filtered image's error (three times the work), once there are two frames or more."""
    d = stack_dir(path)
    state = stack_state(d)
    m = read_manifest(d)
    pv = d / PREVIEW_DIR
    pv.mkdir(exist_ok=True)
    remove_stale_temporaries(pv / PROGRESS_FILE)
    ref = d / REFERENCE_FILE
    ref_ok = ref.is_file()
    files = {"average": pv / "average.exr", "filtered": pv / "filtered.exr"}
    estimate = error and len(m.frames) >= MIN_FRAMES
    t0 = time.perf_counter()
    notes: list[str] = []
    if ref_ok:
        # A reference that does not fit the stack must not stop the previews: its header is
        # checked here (no pixels read), and it is left out with a note.
        try:
            RowReader(ref, ["R", "G", "B"], m.width, m.height, what="reference")
        except StackFormatError as e:
            notes.append(f"reference not used: {e}")
            ref_ok = False
    if params.get("mode") == "ensemble":
        try:
            check_frames(len(m.frames), m.crops(str(d / MANIFEST)) is not None)
        except ValueError as e:
            # the first frames of a render cannot be split into halves: show mode adaptive's
            # image until they can
            notes.append(f"{e}: this preview is mode adaptive's")
            params = {k: v for k, v in params.items() if k not in ENSEMBLE_ONLY}
            params["mode"] = "adaptive"
    res = denoise_stack_dir(d, out=files["filtered"], png=pv / "filtered.png",
                            noisy_png=pv / "average.png", noisy_out=files["average"],
                            error_out=pv / "error.exr" if estimate else None,
                            reference=ref if ref_ok else None, threads=threads,
                            tile_rows=tile_rows, **params)
    bound = None
    if estimate:
        rel = read_rgb(pv / "error.exr")
        heat = error_heat_map(rel)
        write_png(pv / "error.png", heat)
        # the viewer shows linear EXRs through its own sRGB encoding
        write_rgb(pv / "error_map.exr", srgb_decode(heat))
        bound = upper_bound(rel)
    else:  # an estimate of fewer frames would be mistaken for this one's
        for name in ERROR_FILES:
            (pv / name).unlink(missing_ok=True)
    metrics = None
    if res.metrics is not None:
        metrics = {"average": dict(res.metrics["average"]),
                   "filtered": dict(res.metrics["denoised"])}
        if res.width * res.height <= FLIP_MAX_PIXELS:
            try:
                flips = _flip_pair(ref, files, res.params["tonemap"], res.params["exposure"])
            except DependencyError as e:  # FLIP is optional; PSNR and relMSE are kept
                notes.append(f"FLIP skipped: {e}")
                flips = {}
            for name, value in flips.items():
                metrics[name]["flip"] = value
        else:
            notes.append(f"FLIP skipped above {FLIP_MAX_PIXELS} pixels")
    planned = m.extra.get("frames_planned", len(m.frames))
    spp = [f.extra.get("spp") for f in m.frames]
    render_seconds = [f.extra.get("seconds") for f in m.frames]
    previous = read_progress(d) or {}
    history = [h for h in previous.get("history", []) if isinstance(h, dict)
               and h.get("frames") != len(m.frames)]
    entry = {"frames": len(m.frames), "time": time.time(), "metrics": metrics,
             "estimated_relmse": res.error_relmse}
    history = sorted([*history, entry], key=lambda h: (h.get("frames", 0), h.get("time", 0)))
    files_written = {"average": "average.png", "filtered": "filtered.png",
                     "average_exr": "average.exr", "filtered_exr": "filtered.exr"}
    record = {
        "format": FORMAT,
        "version": 1,
        "width": m.width,
        "height": m.height,
        "frames_done": len(m.frames),
        "frames_planned": planned if isinstance(planned, int) else len(m.frames),
        "spp_done": sum(s for s in spp if isinstance(s, int)),
        "render_seconds": round(sum(s for s in render_seconds if isinstance(s, (int, float))), 3),
        "preview_seconds": round(time.perf_counter() - t0, 3),
        "updated": time.time(),
        "reference": REFERENCE_FILE if ref_ok else None,
        "metrics": metrics,
        "estimated_relmse": res.error_relmse,
        "estimated_relmse_bound": bound,
        "params": res.params,
        "nonfinite": res.nonfinite,
        "files": files_written,
        "history": history,
        # What the previews were made from, so that other processes can tell they are current.
        "state": repr(state),
    }
    if estimate:
        record["files"] = {**files_written, "error": "error.png", "error_exr": "error.exr",
                           "error_map_exr": "error_map.exr"}
    if notes:
        record["note"] = "; ".join(notes)
    write_text_atomic(pv / PROGRESS_FILE, json.dumps(record, indent=2) + "\n")
    return record


def _complete(d: Path) -> bool:
    """All planned frames are done, and the reference too where the render asked for one."""
    try:
        m = read_manifest(d)
    except StackFormatError:
        return False
    planned = m.extra.get("frames_planned", len(m.frames))
    if isinstance(m.extra.get("stopped"), dict):  # `render --until` is over
        return True
    prior = m.extra.get("render")
    render: dict[str, Any] = prior if isinstance(prior, dict) else {}
    wants_ref = bool(render.get("reference_spp"))
    return len(m.frames) >= planned and (not wants_ref or (d / REFERENCE_FILE).is_file())


def watch(path: str | os.PathLike[str], *, interval: float = 1.0, once: bool = False,
          timeout: float | None = None, log: Any = None, **kwargs: Any) -> int:
    """Updates the previews whenever the stack gains a frame (or its reference), until the
    render is complete (or `timeout` seconds pass); returns the number of updates."""
    log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    d = stack_dir(path)
    if once:
        _log_record(log, update_preview(d, **kwargs))
        return 1
    start = time.monotonic()
    seen: tuple[Any, ...] | None = None
    updates = 0
    while True:
        state = stack_state(d)
        if state is not None and state != seen:
            try:
                rec = update_preview(d, **kwargs)
            except StackFormatError as e:
                # A frame written by another tool may still be incomplete: try again later.
                log(f"preview not updated yet: {e}")
            else:
                seen = state
                updates += 1
                _log_record(log, rec)
        if state is not None and state == seen and _complete(d):
            return updates
        if timeout is not None and time.monotonic() - start > timeout:
            if updates == 0:
                raise ShiftstackError(f"{d}: no {MANIFEST} with frames after {timeout:.0f} s")
            return updates
        time.sleep(interval)


def _log_record(log: Any, rec: dict[str, Any]) -> None:
    m = rec["metrics"]
    score = (f", PSNR average {m['average']['psnr']:.2f} dB, filtered "
             f"{m['filtered']['psnr']:.2f} dB" if m else "")
    est = rec.get("estimated_relmse")
    score += f", estimated relMSE {est:.5f}" if est is not None else ""
    log(f"preview: {rec['frames_done']}/{rec['frames_planned']} frames{score}")


def preview_after_frame(log: Any = None, **params: Any) -> Any:
    """An `on_frame` callback for `render_stack` that rewrites the previews (with the filter
    `params`). Previews are a view of the frames, which are already safe on disk: a failure
    to make one is reported through `log`, and the render goes on."""
    log = log or (lambda msg: print(msg, file=sys.stderr))

    def on_frame(out: Path) -> None:
        try:
            update_preview(out, **params)
        except (ShiftstackError, ValueError, OSError) as e:
            log(f"preview not updated: {e}")

    return on_frame
