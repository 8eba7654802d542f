"""`shiftstack denoise`: denoise a stack directory, out of core."""

from __future__ import annotations

import argparse
import contextlib
from pathlib import Path
from typing import Any

from ..distributed import ClusterStrips, connect
from ..io.stackdir import stack_dir
from ..outofcore import denoise_stack_dir
from ..render import REFERENCE_FILE
from .common import (
    EXIT_OK,
    UsageError,
    add_cluster_args,
    add_ensemble_args,
    add_filter_args,
    check_writable,
    ensemble_args,
    filter_params,
    positive_int,
)


def add_parser(sub: Any) -> None:
    d = sub.add_parser("denoise", help="denoise a stack directory",
                       description="Filter a stack (mode adaptive unless --mode says "
                                   "otherwise) and write the HDR result as EXR (and "
                                   "optionally PNG). The frames are "
                                   "read and the outputs written in strips of rows, so "
                                   "memory is bounded by the strip, not the image.")
    d.add_argument("stack", help="stack directory (or its stack.json)")
    d.add_argument("--out", "-o", required=True, help="output EXR (linear HDR, R G B)")
    d.add_argument("--png", default=None, help="also write the tone-mapped result as PNG")
    d.add_argument("--noisy-png", default=None,
                   help="also write the plain average of the frames (tone-mapped) as PNG")
    d.add_argument("--frames-out", default=None,
                   help="also write the filtered frames F_k as EXRs into this folder")
    d.add_argument("--error-out", default=None,
                   help="also write the estimated error of the result as an EXR: per pixel "
                        "and channel the squared error over (radiance^2 + 0.01), whose mean is "
                        "the estimated relMSE, from two halves of the frames denoised alone "
                        "(three times the work; docs/error.md)")
    add_ensemble_args(d)
    add_cluster_args(d, "strips")
    d.add_argument("--tile-rows", type=positive_int, default=None,
                   help="rows per strip read and filtered at a time (rounded up to a multiple "
                        "of 32); memory grows with it (default: 32 per worker thread; mode "
                        "ensemble: the whole image, or 512 rows with --cluster)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--ref", default="auto",
                   help="reference EXR to report PSNR and relMSE against; 'auto' uses "
                        "reference.exr of the stack where present, 'none' skips "
                        "(default: %(default)s)")
    add_filter_args(d)


def run(a: argparse.Namespace) -> int:
    for p in (a.out, a.png, a.noisy_png, a.error_out, a.weights_out):
        check_writable(p)
    extra = ensemble_args(a)
    if a.frames_out and a.mode != "shift":
        raise UsageError(f"--frames-out writes the filtered frames F_k of mode shift; mode "
                         f"{a.mode} has none (add --mode shift)")
    if a.frames_out and Path(a.frames_out).exists() and not Path(a.frames_out).is_dir():
        raise UsageError(f"{a.frames_out}: exists and is not a folder")
    reference = None
    if a.ref != "none":
        reference = stack_dir(a.stack) / REFERENCE_FILE if a.ref == "auto" else Path(a.ref)
        if a.ref == "auto" and not reference.is_file():
            reference = None
    params = filter_params(a)
    if a.cluster and a.device == "gpu":
        raise UsageError("--device gpu: with --cluster the strips run on the workers' CPUs")
    with contextlib.ExitStack() as stack:
        runner = None
        if a.cluster:
            runner = ClusterStrips(stack.enter_context(connect(a.cluster)), a.transfer)
        res = denoise_stack_dir(a.stack, out=a.out, png=a.png, noisy_png=a.noisy_png,
                                frames_out=a.frames_out, error_out=a.error_out,
                                reference=reference,
                                tile_rows=a.tile_rows, threads=a.threads,
                                progress=not a.no_progress, runner=runner, **extra, **params)
    if a.mode == "ensemble":
        cost = ", ".join(f"{m} {res.member_seconds[m]:.1f} s" for m in res.members)
        window = f"members {cost}, weights {res.member_seconds.get('weights', 0.0):.1f} s"
    else:
        window = (f"search radius {a.search_radius}" if a.mode == "adaptive" else f"r={a.radius}")
    msg = (f"{a.out}: {res.width}x{res.height}, K={res.frames}, mode {a.mode}, {window}: "
           + (f"{res.seconds:.2f} s in memory on {res.device}"
              if a.mode == "ensemble" and a.tile_rows is None and not a.cluster else
              f"{res.seconds:.2f} s in {res.strips} strip{'s' if res.strips > 1 else ''} of "
              f"{res.tile_rows} rows on {res.device}"))
    if res.nonfinite or res.nonfinite_aux:
        msg += (f"; replaced {res.nonfinite} non-finite colour samples and "
                f"{res.nonfinite_aux} non-finite albedo/normal values")
    print(msg)
    for line in res.skipped:
        print(f"  left out {line}")
    if res.error_relmse is not None:
        print(f"{a.error_out}: estimated relMSE {res.error_relmse:.5f}")
    if res.metrics is not None:
        print("                 PSNR (dB, LDR)   relMSE (HDR)")
        for name, m in res.metrics.items():
            print(f"  {name:<11}{m['psnr']:16.2f}   {m['relmse']:12.5f}")
    return EXIT_OK
