"""Compares every kernel path of mode shift with the plain reference kernel on real stack
directories (docs/performance.md: the fast paths' worst deviation on a real stack):

    .venv/bin/python tools/checks/compare_paths.py out/eval-full/cache/classroom/w256/K16_N64_hammersley ...

For each stack and path it prints the largest and the mean deviation of the K filtered
frames from the reference's, relative to max(|reference|, FLOOR), and how many values
exceed 1e-5 by that measure; and whether AVX2 and AVX-512 agree bitwise.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from shiftstack import _core
from shiftstack.core.params import validate_params
from shiftstack.io.stackdir import load_stack


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stacks", nargs="+", help="stack directories")
    ap.add_argument("--radius", type=int, default=3)
    ap.add_argument("--floor", type=float, default=1e-3, help="denominator floor (default: %(default)s)")
    args = ap.parse_args()
    names, _ = _core.kernels()
    for d in args.stacks:
        s = load_stack(d)
        frames = {k: np.asarray(_core.denoise(s.color, s.albedo, s.normal, s.depth, s.offsets,
                                              kernel=k,
                                              **validate_params(mode="shift", radius=args.radius)
                                              )["frames"],
                                np.float64)
                  for k in names}
        ref = frames["reference"]
        scale = np.maximum(np.abs(ref), args.floor)
        print(d)
        for k in names:
            if k == "reference":
                continue
            rel = np.abs(frames[k] - ref) / scale
            print(f"  {k:9s} max {rel.max():.2e}  mean {rel.mean():.1e}  "
                  f"above 1e-5: {int((rel > 1e-5).sum())} of {rel.size}")
        if "avx2" in frames and "avx512" in frames:
            print(f"  avx2 and avx512 bitwise equal: {np.array_equal(frames['avx2'], frames['avx512'])}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
