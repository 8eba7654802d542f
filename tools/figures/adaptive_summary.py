"""The adaptive-mode numbers of docs/adaptive.md from an evaluation: FLIP of adaptive / OIDN at every
budget (Markdown, bold where adaptive is lower), and the comparisons with the plain average
by every metric (exit status 1 if adaptive is worse in any).

    .venv/bin/python tools/figures/adaptive_summary.py out/eval-full
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HIGHER_IS_BETTER = {"psnr", "ssim"}
METRICS = ("psnr", "ssim", "flip", "relmse", "relmse_trim", "smape")


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    path = Path(sys.argv[1]) / "results.json"
    if not path.is_file():
        print(f"error: {path} does not exist: run `shiftstack eval` first", file=sys.stderr)
        return 2
    data = json.loads(path.read_text(encoding="utf-8"))
    rows = {(r["scene"], r["frames"], r["spp"], r["method"]): r for r in data["rows"]
            if "flip" in r}
    scenes = data["scenes"]
    frames = sorted({k for _, k, _, _ in rows}, reverse=True)
    budgets = sorted({n for _, _, n, _ in rows})
    print("| K, N | " + " | ".join(scenes) + " |")
    print("|---|" + "---|" * len(scenes))
    for k in frames:
        for n in budgets:
            cells = []
            for sc in scenes:
                a, o = rows[(sc, k, n, "adaptive")]["flip"], rows[(sc, k, n, "oidn")]["flip"]
                cell = f"{a:.3f}"
                cells.append((f"**{cell}**" if a < o else cell) + f" / {o:.3f}")
            print(f"| {k}, {n} | " + " | ".join(cells) + " |")
    worse, total = [], 0
    for (sc, k, n, m), avg in rows.items():
        if m != "average" or (sc, k, n, "adaptive") not in rows:
            continue
        ada = rows[(sc, k, n, "adaptive")]
        for key in METRICS:
            total += 1
            ok = ada[key] >= avg[key] if key in HIGHER_IS_BETTER else ada[key] <= avg[key]
            if not ok:
                worse.append(f"{sc} K={k} N={n} {key}: {ada[key]:.5g} against {avg[key]:.5g}")
    print(f"\nadaptive against the plain average: {total - len(worse)} of {total} comparisons "
          "better or equal")
    for line in worse:
        print(f"  worse: {line}")
    return 1 if worse else 0


if __name__ == "__main__":
    sys.exit(main())
