"""Times a mode (shift by default) of the installed core next to another build of it, in one process, on
the same synthetic stacks, alternating the two (docs/performance.md: the side-by-side
numbers against the previous kernel). Build the other one from any commit with

    git worktree add /tmp/old COMMIT
    CARGO_TARGET_DIR=/tmp/old-target cargo build --release -p shiftstack-py \\
        --manifest-path /tmp/old/Cargo.toml
    .venv/bin/python tools/perf/compare_builds.py /tmp/old-target/release/lib_core.so \\
        [--mode shift] [--frames 16] [--size 1024] [--height H] [--threads 0] [--rounds 2] \\
        [--clock wall|process] [--drop-frames]

Besides the best of each build, it prints the ratio of their lower quartiles and medians,
and the median (with quartiles) of the rounds' own ratios: on a noisy machine they disagree
when the difference is within the noise, and the rounds' ratios, two runs milliseconds
apart, cancel most of the drift (many rounds of a small stack read steadiest). The order
of the two builds alternates from round to round.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

from shiftstack import _core
from shiftstack.bench.filter import synthetic_stack
from shiftstack.core.params import validate_params


def _load(path: str):
    if not Path(path).is_file():
        sys.exit(f"error: {path}: no such file (build the other core first, see --help)")
    # The extension's init function is PyInit__core, so the module must be named _core.
    spec = importlib.util.spec_from_file_location("_core", path)
    if spec is None or spec.loader is None:
        sys.exit(f"error: {path} is not a loadable extension module")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("other", help="the other build's compiled module (lib_core.so)")
    ap.add_argument("--mode", default="shift", choices=["shift", "noshift"])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--size", type=int, default=1024, help="width (and height unless --height)")
    ap.add_argument("--height", type=int, default=None)
    ap.add_argument("--radius", type=int, default=3)
    ap.add_argument("--threads", type=int, default=0, help="0: all cores")
    ap.add_argument("--rounds", type=int, default=2, help="alternations of the two builds")
    ap.add_argument("--clock", default="wall", choices=["wall", "process"],
                    help="wall time, or the process's CPU time (sums the threads' time)")
    ap.add_argument("--drop-frames", action="store_true",
                    help="the installed build runs with keep_frames=False (the other one keeps "
                         "its frames, as every build before the option did)")
    args = ap.parse_args()
    other = _load(args.other)
    h = args.height or args.size
    s = synthetic_stack(args.frames, h, args.size, seed=args.frames)

    clock = time.perf_counter if args.clock == "wall" else time.process_time

    def seconds(module) -> float:
        extra = {"keep_frames": False} if args.drop_frames and module is _core else {}
        t = clock()
        module.denoise(s.color, s.albedo, s.normal, s.depth, s.offsets, threads=args.threads,
                       **validate_params(mode=args.mode, radius=args.radius), **extra)
        return clock() - t

    times: dict[str, list[float]] = {"other": [], "installed": []}
    for i in range(args.rounds):
        pair = [("other", other), ("installed", _core)]
        for name, module in pair if i % 2 == 0 else pair[::-1]:
            times[name].append(seconds(module))

    def ratio(stat) -> float:
        return stat(times["other"]) / stat(times["installed"])

    def q25(v: list[float]) -> float:
        return statistics.quantiles(v, n=4)[0] if len(v) > 1 else v[0]

    # Each round's two runs are milliseconds apart, so the ratio within a round cancels the
    # machine's drift, which moves both; its median and quartiles over the rounds are the
    # steadiest of these measures for small stacks and many rounds.
    paired = [o / i for o, i in zip(times["other"], times["installed"])]
    pq = statistics.quantiles(paired, n=4) if len(paired) > 1 else [paired[0]] * 3
    best_other, best_this = min(times["other"]), min(times["installed"])
    print(f"mode {args.mode} K={args.frames} r={args.radius} {args.size}x{h} threads={args.threads}: "
          f"other {best_other:.3f} s, installed {best_this:.3f} s, "
          f"installed is {best_other / best_this:.2f}x as fast (best of {args.rounds} each; "
          f"{ratio(q25):.2f}x by lower quartiles, {ratio(statistics.median):.2f}x by medians, "
          f"{pq[1]:.3f}x by the median round (quartiles {pq[0]:.3f}-{pq[2]:.3f}), "
          f"{args.clock} clock{'; installed without frames' if args.drop_frames else ''})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
