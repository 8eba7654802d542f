"""Splits mode shift's time into a cost per computed pair and a cost per partner chunk
(docs/performance.md: why small K costs more per pair), by timing K = 2, 4, 8, 16 on one
thread, in turns, and fitting time = a * pair-vectors + b * partner visits by least squares:

    .venv/bin/python tools/perf/fit_per_partner.py [--size 256] [--rounds 5] [--json FILE]

A pair-vector is 16 pairs of samples (one AVX-512 vector), K^2 (2r + 1)^2 / 2 per pixel over
16; a partner visit is one partner chunk met by a chunk of 16 centres, K ((2r + 1)^2 / 2 + 1)
per 16 pixels (25 K for r = 3: the forward half of the window and the centre's own pixel;
halo rows ignored). Times are process CPU time, in ticks of the 2.1 GHz counter of the development
machine (`--tsc-ghz`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from shiftstack import _core
from shiftstack.bench.filter import synthetic_stack
from shiftstack.core.params import validate_params


def measure(size: int = 256, rounds: int = 5, tsc_ghz: float = 2.1) -> dict:
    """Best process time per K and the least-squares split into the two costs."""
    n, r, ks = size, 3, (2, 4, 8, 16)
    stacks = {k: synthetic_stack(k, n, n, seed=k) for k in ks}
    best = dict.fromkeys(ks, float("inf"))
    for _ in range(rounds):
        for k, s in stacks.items():
            t0 = time.process_time()
            _core.denoise(s.color, s.albedo, s.normal, s.depth, s.offsets, threads=1,
                          **validate_params(mode="shift", radius=r))
            best[k] = min(best[k], time.process_time() - t0)
    d = 2 * r + 1
    rows, ticks, per_k = [], [], []
    for k in ks:
        pair_vectors = k * k * d * d / 2 * n * n / 16
        partners = k * (d * d // 2 + 1) * n * n / 16
        rows.append([pair_vectors, partners])
        ticks.append(best[k] * tsc_ghz * 1e9)
        per_k.append({"frames": k, "seconds": best[k],
                      "ticks_per_pair_vector": best[k] * tsc_ghz * 1e9 / pair_vectors})
    (a, b), *_ = np.linalg.lstsq(np.array(rows), np.array(ticks), rcond=None)
    return {"size": size, "radius": r, "rounds": rounds, "tsc_ghz": tsc_ghz, "per_k": per_k,
            "ticks_per_pair_vector": float(a), "ticks_per_partner_visit": float(b)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--tsc-ghz", type=float, default=2.1, help="ticks per ns to report in")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to FILE")
    args = ap.parse_args()
    res = measure(args.size, args.rounds, args.tsc_ghz)
    for row in res["per_k"]:
        print(f"K={row['frames']:2d}: {row['seconds']:.3f} s, "
              f"{row['ticks_per_pair_vector']:.1f} ticks per pair-vector")
    a, b = res["ticks_per_pair_vector"], res["ticks_per_partner_visit"]
    print(f"fit: {a:.1f} ticks per pair-vector + {b:.1f} ticks per partner visit "
          f"(a visit costs as much as {b / a:.2f} pair-vectors)")
    if args.json is not None:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
