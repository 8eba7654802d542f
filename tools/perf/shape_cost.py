"""Mode shift's cost per pixel for several image shapes and thread counts, timed in rounds
(every configuration once per round, the order alternating), the denoise to its images as
`bench` times it (docs/performance.md: what two threads cost per thread, and whether
planes small enough for the L2 cache change it):

    .venv/bin/python tools/perf/shape_cost.py [--frames 4] [--radius 3] \\
        [--shapes 512x512,1024x1024,4096x128] [--threads 1,2] [--rounds 8] [--json FILE]

Shapes are HEIGHTxWIDTH. For each configuration it prints the best time, nanoseconds per
pixel, the ticks of /proc/cpuinfo's clock (the time-stamp counter's on the development
machine) per 16 weights the kernel computes, summed over the threads (about 53% of the
K^2 (2r + 1)^2 weights per pixel of the definition with 32-row bands and r = 3: each pair
once for both samples, and the halo rows' pairs in full), and the median over the rounds
of its cost per pixel against the first configuration's in the same round.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from shiftstack import _core
from shiftstack.bench.filter import synthetic_stack
from shiftstack.core.params import validate_params

# The share of the definition's weights mode shift computes for r = 3 and 32-row bands
# (docs/performance.md, "How mode shift is fast").
COMPUTED = 0.53


def nominal_hz() -> float:
    with open("/proc/cpuinfo", encoding="utf-8") as f:
        for line in f:
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1]) * 1e6
    return float("nan")


def measure(frames: int = 4, radius: int = 3, shapes: list[tuple[int, int]] | None = None,
            threads: list[int] | None = None, rounds: int = 8, tick_hz: float | None = None) -> dict:
    """Per configuration: best seconds, ns per pixel, ticks per 16 computed weights (summed
    over the threads), and the median round's cost per pixel against the first's. `tick_hz`:
    the clock the ticks count (default: /proc/cpuinfo's "cpu MHz", the time-stamp counter's
    on the development machine, the current core clock on many others)."""
    shapes = shapes or [(512, 512), (1024, 1024), (4096, 128)]
    threads = threads or [1, 2]
    stacks = {s: synthetic_stack(frames, s[0], s[1], seed=frames) for s in shapes}
    configs = [(s, t) for t in threads for s in shapes]
    per_pixel: dict = {c: [] for c in configs}
    for i in range(rounds):
        for (shape, th) in configs if i % 2 == 0 else configs[::-1]:
            st = stacks[shape]
            t = time.perf_counter()
            _core.denoise(st.color, st.albedo, st.normal, st.depth, st.offsets, threads=th,
                          keep_frames=False, **validate_params(mode="shift", radius=radius))
            per_pixel[(shape, th)].append((time.perf_counter() - t) / (shape[0] * shape[1]))
    d = 2 * radius + 1
    vectors_per_pixel = frames ** 2 * d * d * COMPUTED / 16
    hz = tick_hz or nominal_hz()
    first = per_pixel[configs[0]]
    rows = []
    for (shape, th), v in per_pixel.items():
        best = min(v)
        rows.append({"height": shape[0], "width": shape[1], "threads": th,
                     "seconds": best * shape[0] * shape[1], "ns_per_pixel": best * 1e9,
                     "ticks_per_16_weights": best * th * hz / vectors_per_pixel,
                     "relative_cost": statistics.median(a / b for a, b in zip(v, first))})
    return {"frames": frames, "radius": radius, "rounds": rounds, "tick_ghz": hz / 1e9,
            "rows": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--radius", type=int, default=3)
    ap.add_argument("--shapes", default="512x512,1024x1024,4096x128")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to FILE")
    args = ap.parse_args()
    res = measure(args.frames, args.radius,
                  [tuple(int(v) for v in s.split("x")) for s in args.shapes.split(",")],
                  [int(t) for t in args.threads.split(",")], args.rounds)
    print(f"mode shift K={res['frames']} r={res['radius']}, {res['rounds']} rounds; "
          f"ticks at {res['tick_ghz']:.2f} GHz")
    for r in res["rows"]:
        print(f"  {r['height']}x{r['width']} threads={r['threads']}: best {r['seconds']:.3f} s, "
              f"{r['ns_per_pixel']:.1f} ns/pixel, {r['ticks_per_16_weights']:.1f} ticks per 16 "
              f"computed weights (x threads), {r['relative_cost']:.3f}x the first's cost per "
              "pixel by the median round")
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
