"""The developers' speed gate: grades a `shiftstack bench --json FILE` record against the
project's speed targets (each ratio against OIDN timed next to its row, the cost per pixel
across sizes, the speed-up of 2 threads) and prints each as met, MISSED or not measured:

    .venv/bin/shiftstack bench --json out/bench.json
    .venv/bin/python tools/perf/speed_targets.py out/bench.json

Exit status 1 where a measured target was missed. The targets are the issue's, at
1024x1024 (the bench's default size); a run at another size is graded as it is.
"""

from __future__ import annotations

import json
import sys
from typing import Any

#: On the ratio to OIDN's time: (mode, K, r, at most).
RATIO_TARGETS = (("shift", 16, 3, 1.0), ("shift", 4, 3, 0.25), ("noshift", 16, 3, 0.1))
#: Cost per pixel within this fraction of the sizes' mean.
SIZE_TOLERANCE = 0.15
#: 2 threads at least this much faster than 1 (by the median round).
THREAD_SPEEDUP = 1.8


def targets(record: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target with what the bench record measured and whether it met it (`met` None
    where the run could not tell: no OIDN, a configuration not run, one core)."""
    out: list[dict[str, Any]] = []
    rows = {(r["mode"], r["frames"], r["radius"]): r for r in record.get("rows", [])}
    for mode, k, r, most in RATIO_TARGETS:
        row = rows.get((mode, k, r))
        ratio = row.get("oidn_ratio") if row else None
        out.append({"name": f"{mode} K={k} r={r} time / OIDN's", "target": f"<= {most:g}",
                    "measured": ratio, "met": None if ratio is None else ratio <= most})
    # Each size's cost relative to the others' within a round (the bench's `relative_cost`).
    ns = [s["relative_cost"] for s in record.get("size_scaling", [])]
    spread = max(abs(v / (sum(ns) / len(ns)) - 1) for v in ns) if len(ns) > 1 else None
    out.append({"name": "cost per pixel across sizes, K=4 r=3, largest deviation from the mean",
                "target": f"<= {SIZE_TOLERANCE:g}", "measured": spread,
                "met": None if spread is None else spread <= SIZE_TOLERANCE})
    # The median round's speed-up of 2 threads, where 2 were timed.
    speedup = {t["threads"]: t["speedup"] for t in record.get("thread_scaling", [])}.get(2)
    out.append({"name": "2 threads against 1, K=4 r=3, speed-up",
                "target": f">= {THREAD_SPEEDUP:g}", "measured": speedup,
                "met": None if speedup is None else speedup >= THREAD_SPEEDUP})
    return out


def describe(t: dict[str, Any]) -> str:
    verdict = {True: "met", False: "MISSED", None: "not measured"}[t["met"]]
    value = "-" if t["measured"] is None else f"{t['measured']:.3f}"
    return f"{t['name']}: {value} (target {t['target']}): {verdict}"


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    with open(argv[0], encoding="utf-8") as f:
        record = json.load(f)
    graded = targets(record)
    for t in graded:
        print(describe(t))
    return 1 if any(t["met"] is False for t in graded) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
