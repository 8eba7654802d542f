"""`shiftstack watch`: update the previews of a stack while it renders."""

from __future__ import annotations

import argparse
from typing import Any

from ..preview import watch
from .common import (
    EXIT_OK,
    MODES,
    add_ensemble_args,
    add_filter_args,
    ensemble_args,
    filter_params,
    positive_float,
)


def add_parser(sub: Any) -> None:
    w = sub.add_parser("watch", help="update the previews of a stack while it renders",
                       description="Next to a render (by shiftstack or by any tool that writes "
                                   "a stack directory), rewrite DIR/preview/ each time a frame "
                                   "arrives: average and filtered images over the frames so "
                                   "far, and progress.json. Ends when the render is complete.")
    w.add_argument("stack", help="stack directory (it may not exist yet)")
    w.add_argument("--interval", type=positive_float, default=1.0,
                   help="seconds between looks at the stack (default: %(default)s)")
    w.add_argument("--once", action="store_true", help="update once and exit")
    w.add_argument("--timeout", type=positive_float, default=None,
                   help="give up after this many seconds (default: wait for the render)")
    add_filter_args(w, MODES)
    add_ensemble_args(w, weights_out=False)


def run(a: argparse.Namespace) -> int:
    params = {**filter_params(a), **ensemble_args(a)}
    n = watch(a.stack, interval=a.interval, once=a.once, timeout=a.timeout, threads=a.threads,
              **params)
    print(f"{a.stack}: {n} preview update{'s' if n != 1 else ''}")
    return EXIT_OK
