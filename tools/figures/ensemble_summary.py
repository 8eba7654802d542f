"""Mode ensemble's study tables (docs/ensemble.md) from an evaluation, through a results file.

    .venv/bin/python tools/figures/ensemble_summary.py extract out/full-ens \
        docs/results/ensemble-full.json [METHOD...]
    .venv/bin/python tools/figures/ensemble_summary.py tables docs/results/ensemble-full.json
    .venv/bin/python tools/figures/ensemble_summary.py ablation docs/results/ensemble-ablation.json

`extract` keeps, of an evaluation's results.json, what the tables need (its config, and per
scene, K, N and method the metrics, times and the ensemble's mean weights); `tables` prints
docs/ensemble.md's study tables, `ablation` its ablation table (tools/figures/docs_numbers.py
writes both into the page).
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path
from typing import Any

METHODS = ("ensemble", "oidn", "nfor", "adaptive", "average")
#: Kept in the results file besides: OIDN without albedo and normal (an ensemble member).
EXTRA = ("oidn-color",)
PEERS = ("oidn", "nfor")
#: The members whose mean weights the table lists.
WEIGHTS = ("average", "adaptive", "nfor", "oidn", "oidn-color")
KEEP = ("scene", "frames", "spp", "method", "flip", "psnr", "relmse", "mean_ratio",
        "seconds_denoise", "mean_weights", "members", "member_seconds", "left_out",
        "reference_too_noisy")


def extract(results: dict[str, Any], methods: tuple[str, ...] = METHODS + EXTRA,
            date: str | None = None) -> dict[str, Any]:
    """What the tables need of an evaluation's results.json: its config, and per scene, K,
    N and method the metrics, times and weights; `date`: the day the study ran."""
    kept = [r for r in results["rows"] if r.get("method") in methods and "flip" in r]
    rows = [{k: r[k] for k in KEEP if k in r} for r in kept]
    for r, src in zip(rows, kept):
        if "error_estimate" in src:
            e = src["error_estimate"]
            r["error_ratio"] = round(float(e["ratio"]), 4)
            if src["method"] != "ensemble":  # the per-tile agreement of adaptive's estimate
                r["error_tile_corr"] = round(float(e["tile_corr"]), 4)
                r["error_tile"] = int(e["tile"])
    for r in rows:
        for k in ("flip", "psnr", "relmse", "mean_ratio", "seconds_denoise"):
            if k in r:
                r[k] = round(float(r[k]), 6 if k != "psnr" else 3)
    cfg = {k: results["config"][k] for k in ("width", "budgets", "frames", "reference_spp",
                                              "pixel_filter", "offsets", "reference_halves")
           if k in results["config"]}
    out: dict[str, Any] = {"config": cfg, "scenes": results["scenes"], "rows": rows}
    refs = [{k: r[k] for k in ("scene", "frames", "spp", "relmse_halves", "flip_halves",
                               "too_noisy") if k in r}
            for r in results.get("references", []) if r.get("halves", 1) == 2]
    if refs:  # a reference in two halves: how well the truth is known
        out["references"] = refs
    if date is not None:
        out["date"] = date
    return out


def _cells(data: dict[str, Any]) -> list[tuple[str, int, int, dict[str, dict[str, Any]]]]:
    by: dict[tuple[str, int, int], dict[str, dict[str, Any]]] = {}
    for r in data["rows"]:
        by.setdefault((r["scene"], r["frames"], r["spp"]), {})[r["method"]] = r
    order = {s: i for i, s in enumerate(data["scenes"])}
    return [(s, k, n, m) for (s, k, n), m in sorted(by.items(), key=lambda x: (
        order[x[0][0]], -x[0][1], x[0][2]))]


def tables(data: dict[str, Any]) -> str:
    cells = [c for c in _cells(data) if all(m in c[3] for m in METHODS)]
    cfg = data["config"]
    measured = f"Measured {data['date']}. " if "date" in data else ""
    out = [f"{measured}{cfg['width']} px wide, K = {cfg['frames']}, N = {cfg['budgets']}, "
           f"{cfg['reference_spp']}-spp references, pixel filter {cfg.get('pixel_filter', 'box')}. "
           "FLIP and relMSE of each method; in bold the lowest of the five; ratio: the "
           "ensemble's over the better of OIDN and NFOR (below 1: the ensemble is ahead).", "",
           "| scene | K | N | " + " | ".join(f"{m} FLIP" for m in METHODS) + " | FLIP ratio | "
           + " | ".join(f"{m} relMSE" for m in METHODS) + " | relMSE ratio |",
           "|" + "---|" * (5 + 2 * len(METHODS))]
    wins = {"flip": 0, "relmse": 0}
    within = {"flip": 0, "relmse": 0}
    worse_than_average = []
    for scene, k, n, m in cells:
        line = f"| {scene} | {k} | {n} |"
        for key in ("flip", "relmse"):
            best = min(m[x][key] for x in METHODS)
            fmt = "{:.4f}" if key == "flip" else "{:.5f}"
            for x in METHODS:
                v = fmt.format(m[x][key])
                line += f" **{v}** |" if m[x][key] == best else f" {v} |"
            ratio = m["ensemble"][key] / min(m[p][key] for p in PEERS)
            wins[key] += ratio < 1
            within[key] += ratio <= 1.02
            line += f" {ratio:.3f} |"
        if (m["ensemble"]["flip"] > m["average"]["flip"] or m["ensemble"]["relmse"] > m["average"]["relmse"]
                or m["ensemble"]["psnr"] < m["average"]["psnr"]):
            worse_than_average.append(f"{scene} K = {k} N = {n}")
        out.append(line)
    total = len(cells)
    out += ["", f"The ensemble is ahead of both OIDN and NFOR in FLIP in {wins['flip']} of "
            f"{total} cells and in relMSE in {wins['relmse']}; within 2% of the better of them "
            f"in FLIP in {within['flip']} and in relMSE in {within['relmse']}. "
            + (f"It is worse than the plain average by some metric in: "
               f"{', '.join(worse_than_average)}." if worse_than_average else
               "It is better than the plain average by FLIP, relMSE and PSNR in every cell."),
            ] + _error_line(cells) + [
            "", "Mean weights per scene (over pixels and the scene's cells) and the mean "
            "radiance over the reference's:", "",
            "| scene | " + " | ".join(f"w {m}" for m in WEIGHTS)
            + " | ensemble mean / reference | OIDN mean / reference |",
            "|" + "---|" * (len(WEIGHTS) + 3)]
    for scene in data["scenes"]:
        rows = [m for s, _, _, m in cells if s == scene]
        if not rows:
            continue
        ws = [r["ensemble"].get("mean_weights", {}) for r in rows]
        means = [sum(w.get(key, 0.0) for w in ws) / len(ws) for key in WEIGHTS]
        ratios = [r["ensemble"]["mean_ratio"] for r in rows]
        oidn = [r["oidn"]["mean_ratio"] for r in rows]
        out.append(f"| {scene} | " + " | ".join(f"{v:.2f}" for v in means)
                   + f" | {min(ratios):.3f} to {max(ratios):.3f} | {min(oidn):.3f} to {max(oidn):.3f} |")
    return "\n".join(out) + "\n"


def ablation_tables(data: dict[str, Any]) -> str:
    """The ablation tool's rows (tools/figures/ablation_ensemble.py --json) as one table:
    per variant FLIP and relMSE over the shipped ensemble's, per scene, and their means."""
    rows = data["rows"]
    cells = list(dict.fromkeys((r["scene"], r["cell"]) for r in rows))
    by = {(r["scene"], r["cell"], r["variant"]): r for r in rows}
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    head = " | ".join(f"{s} {c.replace('_', ' ')}" for s, c in cells)
    out = ["FLIP / relMSE of each variant over the shipped ensemble's (below 1: better than "
           "it), per scene, and the geometric means; the first rows are the members alone.",
           "", f"| variant | {head} | mean FLIP | mean relMSE |", "|" + "---|" * (len(cells) + 3)]
    for v in variants:
        fr, rr, cols = [], [], []
        for s, c in cells:
            e, x = by.get((s, c, "ensemble")), by.get((s, c, v))
            if e is None or x is None:
                cols.append("-")
                continue
            f, r = x["flip"] / e["flip"], x["relmse"] / e["relmse"]
            fr.append(f)
            rr.append(r)
            cols.append(f"{f:.3f} / {r:.3f}")
        gm = lambda xs: math.exp(sum(math.log(x) for x in xs) / len(xs)) if xs else math.nan  # noqa: E731
        out.append(f"| {v} | " + " | ".join(cols) + f" | {gm(fr):.3f} | {gm(rr):.3f} |")
    return "\n".join(out) + "\n"


def _error_line(cells: list[tuple[str, int, int, dict[str, dict[str, Any]]]]) -> list[str]:
    """The ensemble's error estimate over its true relMSE, its range per K."""
    parts = []
    for k in sorted({k for _, k, _, _ in cells}, reverse=True):
        ratios = [m["ensemble"]["error_ratio"] for _, kk, _, m in cells
                  if kk == k and "error_ratio" in m["ensemble"]]
        if ratios:
            parts.append(f"{min(ratios):.2f} to {max(ratios):.2f} at K = {k}")
    if not parts:
        return []
    return ["", "The ensemble's error estimate (`--error-out`) over its true relMSE (against "
            "the single 2048-spp reference, whose own noise adds to it): " + ", ".join(parts)
            + "."]


def main(argv: list[str]) -> int:
    if len(argv) >= 3 and argv[0] == "extract":
        src = Path(argv[1]) / "results.json"
        if not src.is_file():
            print(f"error: {src} does not exist: run `shiftstack eval` first", file=sys.stderr)
            return 2
        methods = tuple(argv[3:]) or METHODS + EXTRA
        date = time.strftime("%Y-%m-%d", time.localtime(src.stat().st_mtime))
        data = extract(json.loads(src.read_text()), methods, date)
        Path(argv[2]).write_text(json.dumps(data, indent=1) + "\n")
        return 0
    if len(argv) == 2 and argv[0] == "tables":
        print(tables(json.loads(Path(argv[1]).read_text())), end="")
        return 0
    if len(argv) == 2 and argv[0] == "ablation":
        print(ablation_tables(json.loads(Path(argv[1]).read_text())), end="")
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
