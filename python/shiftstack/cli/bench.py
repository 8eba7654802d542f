"""`shiftstack bench`: time the filter next to Open Image Denoise."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..bench.filter import main_bench
from ..bench.out_of_core import OutOfCoreConfig, main_out_of_core
from .common import check_writable, nonneg_int, positive_int


def add_parser(sub: Any) -> None:
    b = sub.add_parser("bench", help="time the filter next to Open Image Denoise",
                       description="Time the filter on synthetic stacks (K in 1, 4, 16; r in "
                                   "2, 3, 5) and OIDN on the same image, in one run: each "
                                   "row's ratio is against OIDN timed alternately with it.")
    b.add_argument("--size", type=positive_int, default=None,
                   help="image side in pixels (default: 1024, i.e. 1 MP)")
    b.add_argument("--quick", action="store_true", help="small images, for a smoke test")
    b.add_argument("--full", action="store_true", help="also the 4096x4096 size-scaling point")
    b.add_argument("--json", default=None, help="also write the results to this JSON file")
    b.add_argument("--no-oidn", action="store_true", help="do not time OIDN")
    o = b.add_argument_group("out of core (--out-of-core: streamed denoise vs in memory)")
    o.add_argument("--out-of-core", action="store_true",
                   help="time `denoise` on a large stack on disk, streamed and in memory, "
                        "each in its own process, with their peak memory")
    o.add_argument("--width", type=positive_int, default=3840, help="(default: %(default)s)")
    o.add_argument("--height", type=positive_int, default=2160, help="(default: %(default)s)")
    o.add_argument("--frames", type=positive_int, default=16, help="(default: %(default)s)")
    o.add_argument("--radius", type=nonneg_int, default=3, help="(default: %(default)s)")
    o.add_argument("--tile-rows", type=positive_int, default=None,
                   help="strip rows of the streamed run (default: denoise's)")
    o.add_argument("--workdir", default="out/bench-ooc",
                   help="where the synthetic stack (kept for reruns) and outputs go "
                        "(default: %(default)s)")


def run(a: argparse.Namespace) -> int:
    if a.json:
        check_writable(a.json)
    if a.out_of_core:
        Path(a.workdir).mkdir(parents=True, exist_ok=True)
        cfg = OutOfCoreConfig(width=a.width, height=a.height, frames=a.frames, radius=a.radius,
                              tile_rows=a.tile_rows, workdir=a.workdir)
        return main_out_of_core(cfg, a.json)
    return main_bench(a.size, a.quick, a.full, a.json, a.no_oidn)
