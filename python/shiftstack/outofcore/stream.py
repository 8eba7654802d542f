"""Out-of-core denoising of a stack directory (docs/method.md section 5).

The frames are read in strips of whole rows, each with `radius` rows of halo above and
below, and every output is written strip by strip: memory is bounded by the strip, not by
the image. A first pass over the depth channels finds the stack-wide depth normalisation.
While the core filters one strip, a reader thread decodes the next.

Strips are cut at multiples of the core's band (`_core.BAND_ROWS` rows), so the result is
bitwise the one of `shiftstack.denoise` on the whole stack in memory, for any tile size.
Who filters the strips is a `StripRunner`: this process (`LocalStrips`), or a cluster's
workers (`shiftstack.distributed.ClusterStrips`).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, cast

import numpy as np
from tqdm import tqdm

from .. import _core
from ..core.device import place
from ..core.ensemble import check_frames, check_members, ensemble, validate_ensemble_params
from ..core.error import halves
from ..core.images import tonemap
from ..core.members import Settings
from ..core.metrics import StripErrors
from ..core.params import check_kernel, nonneg_int, validate_params
from ..io.atomic import remove_stale_temporaries
from ..io.exr import RowReader, RowWriter
from ..io.png import PngRowWriter
from ..io.stackdir import frame_file_name, load_stack
from .ensemble_strips import EnsembleRunner, EnsembleStrips
from .strips import StackFiles, Strip, filter_strip

#: The channels of every image written.
RGB = ("R", "G", "B")

__all__ = ["StripResult", "StripRunner", "LocalStrips", "default_tile_rows", "denoise_stack_dir"]


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


#: Mode ensemble's strip height on a cluster unless given: its members run on a strip's
#: halos too (NFOR on about rows + 258), so strips are tall; smaller ones spread wider.
ENSEMBLE_CLUSTER_ROWS = 512


def default_tile_rows(threads: int = 0) -> int:
    """One band per worker thread: the smallest strip that keeps every thread busy."""
    return _core.BAND_ROWS * max(2, threads or _cores())


@dataclass
class StripResult:
    """What `denoise_stack_dir` did. `metrics` (with a reference): PSNR (LDR, dB) and relMSE
    (HDR) of the plain average and of the denoised image."""

    width: int
    height: int
    frames: int
    nonfinite: int
    nonfinite_aux: int
    depth_scale: float
    tile_rows: int
    strips: int
    seconds: float
    kernel: str
    params: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, dict[str, float]] | None = None
    #: Where the strips ran ("cpu", or "gpu: ADAPTER (BACKEND[, software])").
    device: str = "cpu"
    #: With `error_out`: the estimated relMSE of the result (docs/error.md).
    error_relmse: float | None = None
    #: Mode ensemble: the members that ran, each one's seconds, and those left out (why).
    members: tuple[str, ...] = ()
    member_seconds: dict[str, float] = field(default_factory=dict)
    skipped: tuple[str, ...] = ()


class _Outputs:
    """The row writers of one run: all committed at the end, or all removed on failure."""

    def __init__(self) -> None:
        self.writers: list[Any] = []

    def add(self, writer: Any) -> Any:
        self.writers.append(writer)
        return writer

    def commit(self) -> None:
        for w in self.writers:
            w.commit()

    def abort(self) -> None:
        for w in self.writers:
            try:
                w.abort()
            except Exception:  # removing a temporary file must not hide the real error
                pass


@contextmanager
def _outputs() -> Iterator[_Outputs]:
    outs = _Outputs()
    try:
        yield outs
    except BaseException:
        outs.abort()
        raise
    else:
        outs.commit()


def denoise_stack_dir(
    stack: str | os.PathLike[str],
    *,
    out: str | os.PathLike[str] | None = None,
    png: str | os.PathLike[str] | None = None,
    noisy_png: str | os.PathLike[str] | None = None,
    noisy_out: str | os.PathLike[str] | None = None,
    frames_out: str | os.PathLike[str] | None = None,
    error_out: str | os.PathLike[str] | None = None,
    reference: str | os.PathLike[str] | None = None,
    tile_rows: int | None = None,
    threads: int = 0,
    progress: bool = False,
    kernel: str = "auto",
    runner: StripRunner | None = None,
    device: str | None = None,
    weights_out: str | os.PathLike[str] | None = None,
    members: Sequence[str] | None = None,
    ensemble_params: dict[str, Any] | None = None,
    **params: Any,
) -> StripResult:
    """Denoises the stack directory `stack` strip by strip, never holding the whole stack.

    Writes, each optional: `out` (HDR EXR, R G B), `png` (tone-mapped result), `noisy_png`
    (the plain average, tone-mapped), `noisy_out` (the plain average, HDR EXR),
    `frames_out` (a folder of the filtered frames F_k, mode "shift"), `error_out` (the
    estimated relative squared error of the result per pixel and channel, an EXR of R G B
    whose mean is the estimated relMSE: docs/error.md; three times the work). With `reference` (an
    EXR of R G B), reports PSNR and relMSE of the average and of the result. `tile_rows`:
    rows per strip (default: one 32-row band per thread), rounded up to a multiple of 32.
    `params`: the filter's, as for `denoise`. Outputs appear only when everything
    succeeded; a failure leaves earlier files intact.

    `runner`: who filters the strips, `LocalStrips(threads, kernel, device)` by default (a
    cluster's `shiftstack.distributed.ClusterStrips` gives bitwise the same result, on the
    workers' CPUs). `device`: as for `denoise`; on a GPU each strip is uploaded, its window
    sums computed there and read back, so the card holds one strip at a time.

    Mode "ensemble" (docs/ensemble.md) writes the same outputs, `error_out` always from its
    own dual-buffer estimate, and `weights_out`: an EXR with one channel per member (its
    weight) and `chosen` (the index of the member of largest weight); `members` and
    `ensemble_params` as for `denoise`. Without `tile_rows` it holds the whole stack; with
    it, strips of that many rows, each read with its members' halos (bitwise the whole
    stack's result but for OIDN's members, whose network sees 128 rows either side). A
    `runner` with an `ensemble` method (`ClusterStrips`) runs those strips as its tasks,
    `ENSEMBLE_CLUSTER_ROWS` rows each unless `tile_rows` says, with the same bits.
    """
    p = validate_params(**params)
    threads = nonneg_int("threads", threads)
    kernel = check_kernel(kernel)
    given_rows = tile_rows
    if tile_rows is None:
        tile_rows = default_tile_rows(threads)
    if isinstance(tile_rows, bool) or not isinstance(tile_rows, (int, np.integer)) or tile_rows < 1:
        raise ValueError(f"tile_rows must be an integer >= 1, got {tile_rows!r}")
    if runner is not None and device not in (None, "auto", "cpu"):
        raise ValueError(f"device {device!r}: a cluster's strips run on its workers' CPUs")
    t0 = time.perf_counter()
    files = StackFiles(stack)
    if p["mode"] == "ensemble":
        if runner is not None and not hasattr(runner, "ensemble"):
            raise ValueError(f"mode ensemble: runner {type(runner).__name__} has no `ensemble` "
                             "method (ClusterStrips has one)")
        if frames_out is not None:
            raise ValueError("frames_out: mode ensemble has no filtered frames (mode shift has)")
        paths = {"out": out, "png": png, "noisy_png": noisy_png, "noisy_out": noisy_out,
                 "frames_out": None, "error_out": error_out, "weights_out": weights_out}
        if given_rows is None and runner is not None:
            given_rows = ENSEMBLE_CLUSTER_ROWS
        if given_rows is not None:
            return _ensemble_strips(files, int(given_rows), reference, p, progress, t0, paths,
                                    threads, "cpu" if runner is not None else device, members,
                                    ensemble_params, cast(EnsembleRunner | None, runner))
        return _ensemble(files, stack, reference, p, progress, t0, paths, threads, device,
                         members, ensemble_params)
    if weights_out is not None or members is not None or ensemble_params:
        raise ValueError(f"weights_out, members and ensemble_params are mode ensemble's; "
                         f"mode is {p['mode']!r}")
    plan = _core.strips(files.height, int(tile_rows),
                        _core.halo(p["mode"], p["radius"], p["search_radius"]))
    ref = (RowReader(reference, ["R", "G", "B"], files.width, files.height, what="reference")
           if reference is not None else None)
    paths = {"out": out, "png": png, "noisy_png": noisy_png, "noisy_out": noisy_out,
             "frames_out": frames_out, "error_out": error_out, "weights_out": None}
    if error_out is not None:
        halves(files.offsets, files.crops)  # refuses a stack too small to split, up front
    if runner is None:
        runner = LocalStrips(threads, kernel, place(device, p["mode"]).gpu)
    return _run(files, plan, ref, p, progress, t0, paths, runner)


def _ensemble_checks(files: StackFiles, reference: Any) -> RowReader | None:
    """What mode ensemble can refuse from the manifest and the reference's header, before
    any work; the reference's reader."""
    ref = (RowReader(reference, ["R", "G", "B"], files.width, files.height, what="reference")
           if reference is not None else None)
    check_frames(files.frames, files.crops is not None)
    return ref


def _ensemble_strips(files: StackFiles, tile_rows: int, reference: Any, p: dict[str, Any],
                     progress: bool, t0: float, paths: dict[str, Any], threads: int,
                     device: str | None, members: Sequence[str] | None,
                     ensemble_params: dict[str, Any] | None,
                     cluster: EnsembleRunner | None = None) -> StripResult:
    """Mode ensemble strip by strip (`outofcore.ensemble_strips`), here or by `cluster`."""
    h = files.height
    ref = _ensemble_checks(files, reference)
    filter_params = validate_params(**{**p, "mode": "adaptive"})
    settings = Settings(threads=threads, device=device,
                        params={k: v for k, v in filter_params.items() if k != "mode"})
    strips = EnsembleStrips(files, check_members(members), settings,
                            validate_ensemble_params(**(ensemble_params or {})),
                            tonemap_operator=p["tonemap"], tonemap_exposure=p["exposure"])
    band = int(_core.BAND_ROWS)
    rows = -(-tile_rows // band) * band
    plan = [(o0, min(h, o0 + rows)) for o0 in range(0, h, rows)]
    results = strips(plan, rows, cluster)

    def runner(*_: Any, **__: Any) -> Iterator[dict[str, Any]]:
        return results

    done = _run(files, [(o, o) for o in plan], ref, p, progress, t0, paths, runner,
                weight_channels=strips.ran)
    done.members, done.skipped = tuple(strips.ran), tuple(strips.skipped)
    done.member_seconds = dict(strips.member_seconds)
    done.tile_rows, done.strips = rows, len(plan)
    done.seconds = time.perf_counter() - t0
    return done


class StripRunner(Protocol):
    """Filters the strips of a stack directory and yields their results in order (the
    core's dict, with "average" where `average`); holds few strips at a time."""

    def __call__(self, files: StackFiles, strips: list[Strip], params: dict[str, Any],
                 average: bool, keep_frames: bool,
                 error: bool = False) -> Iterator[dict[str, Any]]: ...


class LocalStrips:
    """Strips filtered in this process on `threads` threads (0: all cores), while a reader
    thread decodes the next strip."""

    def __init__(self, threads: int = 0, kernel: str = "auto", gpu: bool | None = None) -> None:
        self.threads, self.kernel = nonneg_int("threads", threads), check_kernel(kernel)
        self.gpu = gpu

    def __call__(self, files: StackFiles, strips: list[Strip], params: dict[str, Any],
                 average: bool, keep_frames: bool,
                 error: bool = False) -> Iterator[dict[str, Any]]:
        with ThreadPoolExecutor(1, thread_name_prefix="shiftstack-read") as pool:
            pending: Future[Any] = pool.submit(files.read, *strips[0].rows)
            for i, strip in enumerate(strips):
                color, albedo, normal, depth = pending.result()
                if i + 1 < len(strips):
                    pending = pool.submit(files.read, *strips[i + 1].rows)
                yield filter_strip(color, albedo, normal, depth, files.offsets, strip, params,
                                   average, self.threads, self.kernel, keep_frames, self.gpu,
                                   error, files.crops)
                del color, albedo, normal, depth


def _ensemble(files: StackFiles, stack: str | os.PathLike[str], reference: Any,
              p: dict[str, Any], progress: bool, t0: float, paths: dict[str, Any], threads: int,
              device: str | None, members: Sequence[str] | None,
              ensemble_params: dict[str, Any] | None) -> StripResult:
    """Mode ensemble on the stack held in memory; its outputs written as one strip."""
    h = files.height
    ref = _ensemble_checks(files, reference)
    st = load_stack(stack)
    res = ensemble(st, members=members, threads=threads, progress=progress, device=device,
                   filter_params=validate_params(**{**p, "mode": "adaptive"}),
                   **(ensemble_params or {}))
    assert res.error is not None and res.weights is not None
    out = {"hdr": res.hdr, "ldr": res.ldr, "nonfinite": res.nonfinite, "nonfinite_aux": 0,
           "kernel": "", "device": res.device, "average": st.average(),
           "error": res.error.relative, "weights": res.weights}

    def runner(*_: Any, **__: Any) -> Iterator[dict[str, Any]]:
        yield out

    done = _run(files, [((0, h), (0, h))], ref, p, False, t0, paths, runner,
                weight_channels=res.members)
    done.members, done.member_seconds, done.skipped = res.members, res.member_seconds, res.skipped
    done.seconds = time.perf_counter() - t0
    return done


def _weight_channels(weights: np.ndarray, names: Sequence[str]) -> dict[str, np.ndarray]:
    """One channel per member, and `chosen`: the index of the member of largest weight."""
    ch = {name: weights[..., i] for i, name in enumerate(names)}
    ch["chosen"] = np.argmax(weights, axis=-1).astype(np.float32)
    return ch


def _run(files: StackFiles, plan: list[Any], ref: RowReader | None, p: dict[str, Any],
         progress: bool, t0: float, paths: dict[str, Any], runner: StripRunner,
         weight_channels: Sequence[str] = ()) -> StripResult:
    w, h, k = files.width, files.height, files.frames
    shift = p["mode"] == "shift"
    strip_rows = plan[0][0][1] - plan[0][0][0]
    scale = files.depth_scale(strip_rows)
    errors = {"average": StripErrors(), "denoised": StripErrors()} if ref is not None else None
    nonfinite = nonfinite_aux = 0
    used_kernel = ""
    used_device = "cpu"
    bar = _bar(progress, h)
    want_average = bool(paths["noisy_png"] or paths["noisy_out"] or errors is not None)
    keep_frames = bool(paths["frames_out"] and shift)

    strips = [Strip(i0, i1, o0, o1, h, float(scale)) for (o0, o1), (i0, i1) in plan]
    want_error = bool(paths["error_out"])
    error_sum = 0.0
    results = runner(files, strips, p, want_average, keep_frames, want_error)
    rgb = lambda a: {"R": a[..., 0], "G": a[..., 1], "B": a[..., 2]}  # noqa: E731
    targets = [Path(paths[k]) for k in ("out", "png", "noisy_png", "noisy_out", "error_out",
                                        "weights_out") if paths[k]]
    if keep_frames:
        targets += [Path(paths["frames_out"]) / frame_file_name(j) for j in range(k)]
    for t in targets:
        if t.parent.is_dir():
            remove_stale_temporaries(t)
    with _outputs() as outs:
        hdr_out = outs.add(RowWriter(paths["out"], RGB, w, h)) if paths["out"] else None
        png_out = outs.add(PngRowWriter(paths["png"], w, h)) if paths["png"] else None
        noisy_ldr = outs.add(PngRowWriter(paths["noisy_png"], w, h)) if paths["noisy_png"] else None
        noisy_hdr = outs.add(RowWriter(paths["noisy_out"], RGB, w, h)) if paths["noisy_out"] else None
        error_hdr = outs.add(RowWriter(paths["error_out"], RGB, w, h)) if want_error else None
        weights_exr = (outs.add(RowWriter(paths["weights_out"], (*weight_channels, "chosen"), w, h))
                       if paths["weights_out"] else None)
        frame_outs = []
        if keep_frames:
            folder = Path(paths["frames_out"])
            folder.mkdir(parents=True, exist_ok=True)
            frame_outs = [outs.add(RowWriter(folder / frame_file_name(j), RGB, w, h))
                          for j in range(k)]
        for strip, res in zip(strips, results):
            o0, o1 = strip.out_start, strip.out_end
            nonfinite += int(res["nonfinite"])
            nonfinite_aux += int(res["nonfinite_aux"])
            used_kernel = str(res["kernel"])
            used_device = str(res.get("device", "cpu"))
            hdr = res["hdr"]
            if hdr_out is not None:
                hdr_out.write(rgb(hdr))
            if png_out is not None:
                png_out.write(res["ldr"])
            for j, fw in enumerate(frame_outs):
                fw.write(rgb(res["frames"][j]))
            if weights_exr is not None:
                weights_exr.write(_weight_channels(res["weights"], weight_channels))
            if error_hdr is not None:
                error_hdr.write(rgb(res["error"]))
                error_sum += float(np.sum(res["error"], dtype=np.float64))
            if want_average:
                average = res["average"]
                noisy = tonemap(average, p["tonemap"], p["exposure"])
                if noisy_ldr is not None:
                    noisy_ldr.write(noisy)
                if noisy_hdr is not None:
                    noisy_hdr.write(rgb(average))
                if errors is not None and ref is not None:
                    rr = ref.read(o0, o1)
                    r = np.stack([rr["R"], rr["G"], rr["B"]], axis=-1)
                    r_ldr = tonemap(r, p["tonemap"], p["exposure"])
                    errors["average"].add(noisy, r_ldr, average, r)
                    errors["denoised"].add(res["ldr"], r_ldr, hdr, r)
            del res
            if bar is not None:
                bar.update(o1 - o0)
    if bar is not None:
        bar.close()
    metrics = None
    if errors is not None:
        metrics = {name: {"psnr": e.psnr(), "relmse": e.relmse()} for name, e in errors.items()}
    return StripResult(width=w, height=h, frames=k, nonfinite=nonfinite,
                       nonfinite_aux=nonfinite_aux, depth_scale=float(scale),
                       tile_rows=strip_rows, strips=len(plan), seconds=time.perf_counter() - t0,
                       kernel=used_kernel, params=p, metrics=metrics, device=used_device,
                       error_relmse=error_sum / (w * h * 3) if want_error else None)


def _bar(progress: bool, rows: int) -> Any:
    if not progress:
        return None
    return tqdm(total=rows, unit="row", desc="denoise", file=sys.stderr, dynamic_ncols=True)

