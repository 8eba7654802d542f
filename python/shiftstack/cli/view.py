"""`shiftstack view`: the browser viewer of a stack."""

from __future__ import annotations

import argparse
from typing import Any

from ..viewer import serve
from .common import (
    EXIT_OK,
    MODES,
    add_ensemble_args,
    add_filter_args,
    ensemble_args,
    filter_params,
    nonneg_int,
)


def add_parser(sub: Any) -> None:
    v = sub.add_parser("view", help="watch a stack in the browser as it renders",
                       description="Serve a local page (127.0.0.1 only, no external assets) "
                                   "that shows the average and filtered images as frames "
                                   "arrive, with a before/after split, exposure and zoom.")
    v.add_argument("stack", help="stack directory (rendering or finished)")
    v.add_argument("--port", type=nonneg_int, default=8000,
                   help="port on 127.0.0.1, 0 for any free one (default: %(default)s)")
    v.add_argument("--no-update", action="store_true",
                   help="only show the previews; do not make them when another process "
                        "(render --preview, watch) does not")
    add_filter_args(v, MODES)
    add_ensemble_args(v, weights_out=False)


def run(a: argparse.Namespace) -> int:
    params = {**filter_params(a), **ensemble_args(a)}
    try:
        serve(a.stack, port=a.port, update=not a.no_update, threads=a.threads, **params)
    except KeyboardInterrupt:
        pass
    return EXIT_OK
