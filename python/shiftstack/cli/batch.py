"""`shiftstack batch`: render (and denoise) many stacks on a cluster."""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from ..distributed import connect, read_jobfile, run_batch
from ..io.atomic import write_text_atomic
from .common import EXIT_OK, EXIT_USAGE, add_cluster_args, check_writable, positive_int


def add_parser(sub: Any) -> None:
    bt = sub.add_parser("batch", help="render (and denoise) many stacks on a cluster",
                        description="Render every stack of a JSON job file together, so that "
                                    "the cluster stays busy, then denoise those that ask for "
                                    "it; print what was rendered, skipped and failed.")
    bt.add_argument("jobfile", help='JSON: {"jobs": [{"scene": ..., "out": ..., "frames": 16, '
                                    '"spp": 4, "width": ..., "seed": 0, "reference_spp": ..., '
                                    '"denoise": {"out": "denoised.exr", "png": ...}}, ...]}')
    add_cluster_args(bt, "frames, reference passes and strips", default="local")
    bt.add_argument("--render-threads", type=positive_int, default=None,
                    help="Mitsuba threads per worker (default: all cores); 1 makes frames "
                         "bitwise reproducible")
    bt.add_argument("--json", default=None, help="also write the summary to this JSON file")
    bt.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(a: argparse.Namespace) -> int:
    if a.json:
        check_writable(a.json)
    jobs = read_jobfile(a.jobfile)
    t0 = time.perf_counter()
    with connect(a.cluster) as client:
        summary = run_batch(client, jobs, transfer=a.transfer, progress=not a.no_progress,
                            threads=a.render_threads)
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    for row in summary["jobs"]:
        if row["status"] == "refused":
            print(f"  {row['name']:<20} refused: {row['error']}")
            continue
        line = (f"  {row['name']:<20} {row['status']:<7} {row['rendered']} rendered, "
                f"{row['skipped']} skipped, reference {row['reference']}")
        if "denoised" in row:
            line += f", denoised in {row['denoised']['seconds']:.1f} s"
        print(line)
        for f in row["failed"]:
            print(f"    failed: {f}")
    print(f"{len(jobs)} jobs, {summary['failed']} with failures, {summary['seconds']:.1f} s")
    if a.json:
        write_text_atomic(a.json, json.dumps(summary, indent=2) + "\n")
    return EXIT_USAGE if summary["failed"] else EXIT_OK
