"""Splits mode shift's time into a cost per computed pair and a cost per partner chunk
(docs/performance.md: why small K costs more per pair), by timing K = 2, 4, 8, 16 on one
thread, in turns, and fitting time = a * pair-vectors + b * partner visits by least squares:

    .venv/bin/python tools/perf/fit_per_partner.py [--size 256] [--rounds 5]

A pair-vector is 16 pairs of samples (one AVX-512 vector), K^2 (2r + 1)^2 / 2 per pixel over
16; a partner visit is one partner chunk met by a chunk of 16 centres, K ((2r + 1)^2 / 2 + 1)
per 16 pixels (25 K for r = 3: the forward half of the window and the centre's own pixel;
halo rows ignored). Times are process CPU time, in ticks of the 2.1 GHz counter of the development
machine (`--tsc-ghz`).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from shiftstack import _core
from shiftstack.bench.filter import synthetic_stack
from shiftstack.core.params import validate_params


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--tsc-ghz", type=float, default=2.1, help="ticks per ns to report in")
    args = ap.parse_args()
    n, r, ks = args.size, 3, (2, 4, 8, 16)
    stacks = {k: synthetic_stack(k, n, n, seed=k) for k in ks}
    best = dict.fromkeys(ks, float("inf"))
    for _ in range(args.rounds):
        for k, s in stacks.items():
            t0 = time.process_time()
            _core.denoise(s.color, s.albedo, s.normal, s.depth, s.offsets, threads=1,
                          **validate_params(mode="shift", radius=r))
            best[k] = min(best[k], time.process_time() - t0)
    d = 2 * r + 1
    rows, ticks = [], []
    for k in ks:
        pair_vectors = k * k * d * d / 2 * n * n / 16
        partners = k * (d * d // 2 + 1) * n * n / 16
        rows.append([pair_vectors, partners])
        ticks.append(best[k] * args.tsc_ghz * 1e9)
        per_vector = best[k] * args.tsc_ghz * 1e9 / pair_vectors
        print(f"K={k:2d}: {best[k]:.3f} s, {per_vector:.1f} ticks per pair-vector")
    (a, b), *_ = np.linalg.lstsq(np.array(rows), np.array(ticks), rcond=None)
    print(f"fit: {a:.1f} ticks per pair-vector + {b:.1f} ticks per partner visit "
          f"(a visit costs as much as {b / a:.2f} pair-vectors)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
