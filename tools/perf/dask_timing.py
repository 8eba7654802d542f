"""What a Dask cluster costs and gives on one machine (docs/dask.md): wall times of a render
and of an out-of-core denoise, locally and on `local:1` and `local:2` clusters.

    .venv/bin/python tools/perf/dask_timing.py OUT --json docs/results/dask.json

Renders `grille` (192 x 192, K = 16 x 64 spp, `--render-threads 1`) into OUT/render-*,
denoises a synthetic 1024 x 1024, K = 16 stack (`bench.out_of_core.write_synthetic_stack`)
with mode shift, r = 3, and a synthetic 160 x 768, K = 16 one with mode ensemble in strips of
256 rows, each a separate `shiftstack` process timed from start to exit.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

from shiftstack.bench.out_of_core import write_synthetic_stack
from shiftstack.core.ensemble import ENSEMBLE_DEFAULTS
from shiftstack.core.members import MEMBERS, member_halo
from shiftstack.outofcore.ensemble_strips import weight_margin
from shiftstack.outofcore.stream import ENSEMBLE_CLUSTER_ROWS

#: Mode ensemble's stack (width, height) and strip height: tall, so that a strip with its
#: members' halos is not the whole image.
ENSEMBLE = (160, 768, 256)
RENDER = ["render", "grille", "--frames", "16", "--spp", "64", "--width", "192",
          "--render-threads", "1", "--no-progress"]


def _timed(args: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run([sys.executable, "-m", "shiftstack", *args], check=True,
                   stdout=subprocess.DEVNULL)
    return round(time.perf_counter() - t, 2)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for cluster in (None, "local:1", "local:2"):
        d = a.out / f"render-{cluster or 'local'}".replace(":", "")
        shutil.rmtree(d, ignore_errors=True)
        extra = ["--cluster", cluster] if cluster else []
        rows.append({"work": "render", "cluster": cluster, "transfer": None,
                     "seconds": _timed([*RENDER, "--out", str(d), *extra])})
        print(json.dumps(rows[-1]), flush=True)
    stack = a.out / "stack-1024"
    if not (stack / "stack.json").is_file():
        write_synthetic_stack(stack, 1024, 1024, 16, log=lambda *_: None)
    denoise = ["denoise", str(stack), "--mode", "shift", "--radius", "3", "--out",
               str(a.out / "d.exr"), "--no-progress"]
    for cluster, transfer in ((None, None), ("local:1", "send"), ("local:2", "send"),
                              ("local:2", "shared")):
        extra = ["--cluster", cluster, "--transfer", transfer] if cluster else []
        rows.append({"work": "denoise", "cluster": cluster, "transfer": transfer,
                     "seconds": _timed([*denoise, *extra])})
        print(json.dumps(rows[-1]), flush=True)
    stack = a.out / "stack-ens"
    if not (stack / "stack.json").is_file():
        write_synthetic_stack(stack, ENSEMBLE[0], ENSEMBLE[1], 16, log=lambda *_: None)
    denoise = ["denoise", str(stack), "--mode", "ensemble", "--tile-rows", str(ENSEMBLE[2]),
               "--out", str(a.out / "e.exr"), "--no-progress"]
    for cluster, transfer in ((None, None), ("local:2", "send"), ("local:2", "shared")):
        extra = ["--cluster", cluster, "--transfer", transfer] if cluster else []
        rows.append({"work": "ensemble", "cluster": cluster, "transfer": transfer,
                     "seconds": _timed([*denoise, *extra])})
        print(json.dumps(rows[-1]), flush=True)
    if a.json:
        machine = platform.processor() or platform.machine()
        data = {"date": time.strftime("%Y-%m-%d"), "machine": machine, "rows": rows,
                "ensemble": {"width": ENSEMBLE[0], "height": ENSEMBLE[1], "tile_rows": ENSEMBLE[2],
                             "cluster_rows": ENSEMBLE_CLUSTER_ROWS,
                             "margin": weight_margin(ENSEMBLE_DEFAULTS["ensemble_sigma"]),
                             "halo": max(member_halo(m, {}) for m in MEMBERS)}}
        a.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
