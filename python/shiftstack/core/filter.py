"""`filter_stack`: a stack through one of the Rust core's filters (modes adaptive, shift,
noshift), in memory. `shiftstack.denoise` runs it for those modes."""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from .. import _core
from ..errors import DeviceError
from .device import notice, place
from .error import ErrorEstimate, estimate_from_halves, halves
from .params import CORE_MODES, DEFAULTS, check_kernel, nonneg_int, validate_params
from .stack import Stack, core_offsets, depth_max_in_crops

__all__ = ["Result", "filter_stack"]

@dataclass
class Result:
    """What `denoise` returns.

    ldr: (H, W, 3) float32, sRGB-encoded, in [0, 1]; hdr: (H, W, 3) float32, linear;
    frames: (K, H, W, 3) float32 filtered HDR frames F_k (mode "shift"; None for "noshift",
    "adaptive" and with keep_frames=False);
    nonfinite: colour samples (frame, pixel) with a NaN/Inf channel, replaced by black;
    nonfinite_aux: non-finite albedo/normal values, replaced by 0.
    """

    ldr: np.ndarray
    hdr: np.ndarray
    frames: np.ndarray | None
    nonfinite: int
    nonfinite_aux: int = 0
    depth_scale: float = 1.0
    params: dict[str, Any] = field(default_factory=dict)
    seconds: float = 0.0
    #: The weight loop that ran ("reference", "baseline", "avx2", "avx512").
    kernel: str = ""
    #: Mode "adaptive": (H, W) uint8, per pixel the candidate taken (0, 1: colour scales
    #: 0.45 and 1.0; 2: features only; 3: the unfiltered average).
    choice: np.ndarray | None = None
    #: Where it ran: "cpu", or "gpu: ADAPTER (BACKEND[, software])".
    device: str = "cpu"
    #: With `error=True` (always in mode "ensemble"): the estimated error of the result
    #: (docs/error.md, docs/ensemble.md).
    error: ErrorEstimate | None = None
    #: Mode "ensemble": (H, W, M) float32, per pixel the weight of each member (on the
    #: simplex), in the order of `members`.
    weights: np.ndarray | None = None
    #: Mode "ensemble": the members that ran, and what each cost (seconds, its three runs).
    members: tuple[str, ...] = ()
    member_seconds: dict[str, float] = field(default_factory=dict)
    #: Mode "ensemble": one line per member that could not run, and why.
    skipped: tuple[str, ...] = ()


def run_placed(where: Any, run: Any) -> tuple[Any, bool | None]:
    """`run(gpu)` where `where` (`device.place`) says, and the gpu argument it ran with: a
    card that fails gives one line and the CPU's result where `where` allows a fallback,
    else a DeviceError."""
    try:
        return run(where.gpu), where.gpu
    except RuntimeError as e:
        if where.gpu is None:
            raise
        if not where.fallback:
            raise DeviceError(str(e)) from None
        notice(f"{e}; denoising on the CPU")
        return run(None), None


def filter_stack(
    stack: Stack,
    *,
    mode: str = DEFAULTS["mode"],
    threads: int = 0,
    progress: bool = False,
    kernel: str = "auto",
    keep_frames: bool = True,
    device: str | None = None,
    error: bool = False,
    **filter_params: Any,
) -> Result:
    """`shiftstack.denoise` for the core's modes (adaptive, shift, noshift); its docstring
    says what each keyword does. `filter_params`: the other filter parameters
    (`FILTER_PARAMS`), their defaults where not given."""
    if not isinstance(stack, Stack):
        raise ValueError(f"stack must be a shiftstack.Stack, got {type(stack).__name__}")
    if mode not in CORE_MODES:
        raise ValueError(f"mode must be one of {', '.join(map(repr, CORE_MODES))} here, got {mode!r}")
    params = validate_params(mode=mode, **filter_params)
    threads = nonneg_int("threads", threads)
    kernel = check_kernel(kernel)
    for name, flag in (("keep_frames", keep_frames), ("error", error)):
        if not isinstance(flag, bool):
            raise ValueError(f"{name} must be True or False, got {flag!r}")
    split = halves(stack.offsets, stack.crops) if error else None
    where = place(device, params["mode"])
    t0 = time.perf_counter()
    offsets, sobol = core_offsets(stack.offsets)
    args = (stack.color, stack.albedo, stack.normal, stack.depth, offsets)
    kw: dict[str, Any] = dict(threads=threads, kernel=kernel, keep_frames=keep_frames,
                              sobol=sobol, crops=stack.core_crops(), **params)
    if stack.crops is not None:
        # the depth normalisation from inside the frames' windows only
        scale = depth_max_in_crops(stack.depth, stack.crops) or 1.0
        kw["strip"] = (0, stack.height, 0, stack.height, float(scale))

    def run(gpu: bool | None) -> dict[str, Any]:
        if progress:
            return _with_progress_bar(args, gpu=gpu, **kw)
        return _core.denoise(*args, gpu=gpu, **kw)

    out, gpu = run_placed(where, run)
    estimate = None
    if split is not None:
        estimate = _estimate(stack, out, split, gpu, kw)
    return Result(
        ldr=out["ldr"],
        hdr=out["hdr"],
        frames=out["frames"],
        nonfinite=int(out["nonfinite"]),
        nonfinite_aux=int(out["nonfinite_aux"]),
        depth_scale=float(out["depth_scale"]),
        params=params,
        seconds=time.perf_counter() - t0,
        kernel=str(out["kernel"]),
        choice=out.get("choice"),
        device=str(out.get("device", "cpu")),
        error=estimate,
    )


def _estimate(stack: Stack, out: dict[str, Any], split: tuple[tuple[int, ...], tuple[int, ...]],
              gpu: bool | None, kw: dict[str, Any]) -> ErrorEstimate:
    """Each half denoised alone, with the whole stack's depth normalisation (so a half's
    features are those of the whole), and the estimate from them."""
    h = stack.height
    core_kw = {k: v for k, v in kw.items()
               if k not in ("keep_frames", "sobol", "crops", "strip")} | {"gpu": gpu}
    rel = estimate_from_halves(out["hdr"], (stack.color, stack.albedo, stack.normal, stack.depth),
                               stack.offsets, stack.crops, split,
                               (0, h, 0, h, float(out["depth_scale"])), core_kw)
    return ErrorEstimate(rel, float(np.mean(rel, dtype=np.float64)), split)


def _with_progress_bar(args: tuple[Any, ...], **kwargs: Any) -> dict[str, Any]:
    """Runs the core in a worker thread (it releases the GIL) and follows its row counter."""
    counter = _core.Progress()
    box: dict[str, Any] = {}

    def work() -> None:
        try:
            box["out"] = _core.denoise(*args, progress=counter, **kwargs)
        except BaseException as e:  # re-raised in the caller's thread
            box["error"] = e

    worker = threading.Thread(target=work, name="shiftstack-denoise", daemon=True)
    worker.start()
    with tqdm(total=None, unit="row", desc="denoise", file=sys.stderr,
              dynamic_ncols=True) as bar:
        while True:
            worker.join(0.2)
            if counter.total:
                bar.total = counter.total
                bar.n = counter.done
                bar.refresh()
            if not worker.is_alive():
                break
    if "error" in box:
        raise box["error"]
    return box["out"]
