"""Mode shift's cost per pixel for several image shapes and thread counts, timed in rounds
(every configuration once per round, the order alternating), the denoise to its images as
`bench` times it (docs/performance.md: what two threads cost per thread, and whether
planes small enough for the L2 cache change it):

    .venv/bin/python tools/perf/shape_cost.py [--frames 4] [--radius 3] \\
        [--shapes 512x512,1024x1024,4096x128] [--threads 1,2] [--rounds 8]

Shapes are HEIGHTxWIDTH. For each configuration it prints the best time, nanoseconds per
pixel, the ticks of /proc/cpuinfo's clock (the time-stamp counter's on the development
machine) per 16 weights the kernel computes, summed over the threads (about 53% of the
K^2 (2r + 1)^2 weights per pixel of the definition with 32-row bands and r = 3: each pair
once for both samples, and the halo rows' pairs in full), and the median over the rounds
of its cost per pixel against the first configuration's in the same round.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--radius", type=int, default=3)
    ap.add_argument("--shapes", default="512x512,1024x1024,4096x128")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--rounds", type=int, default=8)
    args = ap.parse_args()
    shapes = [tuple(int(v) for v in s.split("x")) for s in args.shapes.split(",")]
    threads = [int(t) for t in args.threads.split(",")]
    stacks = {s: synthetic_stack(args.frames, s[0], s[1], seed=args.frames) for s in shapes}
    configs = [(s, t) for t in threads for s in shapes]
    per_pixel: dict = {c: [] for c in configs}
    for i in range(args.rounds):
        for (shape, th) in configs if i % 2 == 0 else configs[::-1]:
            st = stacks[shape]
            t = time.perf_counter()
            _core.denoise(st.color, st.albedo, st.normal, st.depth, st.offsets, threads=th,
                          keep_frames=False, **validate_params(mode="shift", radius=args.radius))
            per_pixel[(shape, th)].append((time.perf_counter() - t) / (shape[0] * shape[1]))
    d = 2 * args.radius + 1
    vectors_per_pixel = args.frames ** 2 * d * d * COMPUTED / 16
    hz = nominal_hz()
    first = per_pixel[configs[0]]
    print(f"mode shift K={args.frames} r={args.radius}, {args.rounds} rounds; ticks at {hz / 1e9:.2f} GHz")
    for (shape, th), v in per_pixel.items():
        rel = statistics.median(a / b for a, b in zip(v, first))
        best = min(v)
        print(f"  {shape[0]}x{shape[1]} threads={th}: best {best * shape[0] * shape[1]:.3f} s, "
              f"{best * 1e9:.1f} ns/pixel, {best * th * hz / vectors_per_pixel:.1f} ticks per 16 "
              f"computed weights (x threads), {rel:.3f}x the first's cost per pixel by the median round")
    return 0


if __name__ == "__main__":
    sys.exit(main())
