"""Compares every kernel path of mode shift with the plain reference kernel on real stack
directories (docs/performance.md: the fast paths' worst deviation on a real stack):

    .venv/bin/python tools/checks/compare_paths.py out/eval-full/cache/classroom/w256/K16_N64_hammersley ...

For each stack and path it prints the largest and the mean deviation of the K filtered
frames from the reference's, relative to max(|reference|, FLOOR), and how many values
exceed 1e-5 by that measure; and whether AVX2 and AVX-512 agree bitwise.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from shiftstack import _core
from shiftstack.core.params import validate_params
from shiftstack.io.stackdir import load_stack


def compare(stack_dir: str, radius: int = 3, floor: float = 1e-3) -> dict:
    """Each fast path's deviation from the reference kernel on one stack."""
    names, _ = _core.kernels()
    s = load_stack(stack_dir)
    frames = {k: np.asarray(_core.denoise(s.color, s.albedo, s.normal, s.depth, s.offsets,
                                          kernel=k, **validate_params(mode="shift", radius=radius)
                                          )["frames"], np.float64)
              for k in names}
    ref = frames["reference"]
    scale = np.maximum(np.abs(ref), floor)
    paths = {}
    for k in names:
        if k == "reference":
            continue
        rel = np.abs(frames[k] - ref) / scale
        paths[k] = {"max": float(rel.max()), "mean": float(rel.mean()),
                    "above_1e-5": int((rel > 1e-5).sum()), "values": int(rel.size)}
    same = (bool(np.array_equal(frames["avx2"], frames["avx512"]))
            if "avx2" in frames and "avx512" in frames else None)
    return {"stack": str(stack_dir), "frames": s.frames, "width": s.width, "height": s.height,
            "radius": radius, "floor": floor, "paths": paths, "avx2_equals_avx512": same}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stacks", nargs="+", help="stack directories")
    ap.add_argument("--radius", type=int, default=3)
    ap.add_argument("--floor", type=float, default=1e-3, help="denominator floor (default: %(default)s)")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to FILE")
    args = ap.parse_args()
    results = []
    for d in args.stacks:
        res = compare(d, args.radius, args.floor)
        print(d)
        for k, p in res["paths"].items():
            print(f"  {k:9s} max {p['max']:.2e}  mean {p['mean']:.1e}  "
                  f"above 1e-5: {p['above_1e-5']} of {p['values']}")
        if res["avx2_equals_avx512"] is not None:
            print(f"  avx2 and avx512 bitwise equal: {res['avx2_equals_avx512']}")
        results.append(res)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
