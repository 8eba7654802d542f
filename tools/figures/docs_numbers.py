"""The measured numbers of README.md and docs/*.md, written from the results files in
docs/results/ so that the text cannot drift from the measurements.

    .venv/bin/python tools/figures/docs_numbers.py write   # rewrite every block (`make figures`)
    .venv/bin/python tools/figures/docs_numbers.py check   # exit 1 naming every stale block
    .venv/bin/python tools/figures/docs_numbers.py list    # each block, its page and its files

A block is the text of a page between `<!-- numbers: NAME -->` and `<!-- /numbers -->`; NAME
is a key of BLOCKS, a function of the results files it names. tests/test_docs.py checks
every block of every page against its function. Which command made which results file:
docs/results/README.md.
"""

from __future__ import annotations

import json
import math
import re
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ensemble_summary  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results"
BLOCK = re.compile(r"(<!-- numbers: ([a-z0-9-]+) -->\n)(.*?)(<!-- /numbers -->)", re.S)
MACHINE = "the 2-core development machine"

Rows = dict[tuple[str, int, int, str], dict[str, Any]]


def load(name: str) -> dict[str, Any]:
    path = RESULTS / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: docs/results/README.md says which command makes it")
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def _rows(*data: dict[str, Any]) -> Rows:
    return {(r["scene"], r["frames"], r["spp"], r["method"]): r for d in data for r in d["rows"]}


def _cells(data: dict[str, Any]) -> list[tuple[str, int, int]]:
    order = {s: i for i, s in enumerate(data["scenes"])}
    cells = {(r["scene"], r["frames"], r["spp"]) for r in data["rows"]}
    return sorted(cells, key=lambda c: (order[c[0]], -c[1], c[2]))


def _span(values: list[float], fmt: str = "{:.2f}") -> str:
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo}-{hi}"


# The five methods the study compares (mode shift is scored apart: it is not a contender).
FIVE = ("ensemble", "nfor", "adaptive", "oidn", "average")
NAMES = {"ensemble": "the ensemble", "nfor": "NFOR", "adaptive": "adaptive", "oidn": "OIDN",
         "average": "the plain average"}


def _lowest(rows: Rows, cells: list[tuple[str, int, int]], key: str) -> dict[str, int]:
    count = dict.fromkeys(FIVE, 0)
    for c in cells:
        count[min(FIVE, key=lambda m: rows[(*c, m)][key])] += 1
    return count


def _counted(count: dict[str, int]) -> str:
    parts = [f"{NAMES[m]}'s in {n}" for m, n in sorted(count.items(), key=lambda x: -x[1]) if n]
    return ", ".join(parts[:-1]) + f" and {parts[-1]}" if len(parts) > 1 else parts[0]


def readme_results() -> str:
    """README's results table (K = 16, N = 64) and the study's counts."""
    ens, base = load("ensemble-full.json"), load("baselines-full.json")
    rows, cells = _rows(ens, base), _cells(ens)
    cfg = ens["config"]
    scenes = ens["scenes"]
    labels = [("plain average", "average"), ("adaptive", "adaptive"),
              ("shift (the paper)", "shift"), ("OIDN 2.5 (high, HDR, albedo + normal)", "oidn"),
              ("NFOR (Bitterli et al. 2016)", "nfor"),
              ("ensemble (average, adaptive, NFOR, OIDN with and without albedo + normal)",
               "ensemble")]
    out = [f"FLIP (lower is better) at K = 16 frames of 4 spp (N = 64 in total), {cfg['width']} px "
           f"wide, against {cfg['reference_spp']}-spp references, every scene rendered with a "
           f"{cfg['pixel_filter']} pixel filter (uncorrelated pixel noise, what OIDN is made for); "
           f"`shiftstack eval --config full` with the methods below on {MACHINE} "
           f"(`llvm_ad_rgb`), {ens['date']}"
           + (f" (the baselines {base['date']})" if base["date"] != ens["date"] else "")
           + "; results files "
           "`docs/results/ensemble-full.json` and `baselines-full.json`; in bold the lowest:", "",
           "| method | " + " | ".join(scenes) + " |", "|---" * (len(scenes) + 1) + "|"]
    for label, m in labels:
        vals = []
        for s in scenes:
            v = rows[(s, 16, 64, m)]["flip"]
            best = min(rows[(s, 16, 64, x)]["flip"] for x in FIVE + ("shift",))
            text = f"{v:.4f}"
            vals.append(f"**{text}**" if v == best else text)
        out.append(f"| {label} | " + " | ".join(vals) + " |")
    flip, rel = _lowest(rows, cells, "flip"), _lowest(rows, cells, "relmse")
    ahead = within = 0
    trails: list[tuple[str, float]] = []
    for c in cells:
        peer = min(rows[(*c, p)]["flip"] for p in ("oidn", "nfor"))
        ratio = rows[(*c, "ensemble")]["flip"] / peer
        ahead += ratio < 1
        within += ratio <= 1.02
        if ratio > 1.02:
            trails.append((c[0], ratio))
    k16 = [c for c in cells if c[1] == 16]
    shift_wins = sum(rows[(*c, "shift")]["flip"] < rows[(*c, "average")]["flip"] for c in k16)
    secs = [rows[(*c, "ensemble")]["seconds_denoise"] for c in cells]
    oidn = [rows[(*c, "oidn")]["seconds_denoise"] for c in cells]
    high = sorted({c[0] for c in cells if rows[(*c, "adaptive")]["mean_ratio"] > 1.01})
    out += ["", f"Over all {len(cells)} scene, K and budget cells (N = "
            f"{', '.join(map(str, cfg['budgets']))}; K = {', '.join(map(str, cfg['frames']))}) "
            f"the lowest FLIP of the five contenders is {_counted(flip)}; the lowest relMSE "
            f"{_counted(rel)}. The ensemble is ahead of both OIDN and NFOR in FLIP in {ahead} "
            f"cells and within 2% of the better of them in {within}"
            + (f"; it trails by more in {len(trails)} ("
               f"{', '.join(sorted({s for s, _ in trails}))}: up to "
               f"{max(r for _, r in trails):.3f}x)" if trails else "")
            + f". It runs every member three times ({_span(secs, '{:.0f}')} s a cell here, NFOR "
            f"most of it; OIDN alone {_span(oidn)} s). Mode shift, with the paper's parameters, "
            f"is below the plain average's FLIP in {shift_wins} of {len(k16)} cells at K = 16."
            + (f" Adaptive's mean radiance is more than 1% above the reference's on "
               f"{', '.join(high)}." if high else "")]
    return "\n".join(out) + "\n"


def readme_why() -> str:
    """The numbers of README's why-and-when section."""
    ens = load("ensemble-full.json")
    rows, cells = _rows(ens), _cells(ens)
    flip = _lowest(rows, cells, "flip")
    ahead = sum(rows[(*c, "ensemble")]["flip"] < min(rows[(*c, p)]["flip"] for p in ("oidn", "nfor"))
                for c in cells)
    secs = [rows[(*c, "ensemble")]["seconds_denoise"] for c in cells]
    oidn = [rows[(*c, "oidn")]["seconds_denoise"] for c in cells]
    nfor_best = sorted({c[0] for c in cells if min(FIVE, key=lambda m: rows[(*c, m)]["flip"]) == "nfor"})
    width = ens["config"]["width"]
    return (f"In the study ([docs/ensemble.md](docs/ensemble.md), {ens['date']}) mode ensemble has "
            f"the lowest FLIP in {flip['ensemble']} of {len(cells)} scene, K and budget cells and is "
            f"ahead of both OIDN and NFOR in {ahead}; it costs {_span(secs, '{:.0f}')} s per "
            f"{width} px image on two cores, where OIDN takes {_span(oidn)} s ("
            f"{min(e / o for e, o in zip(secs, oidn)):.0f} to {max(e / o for e, o in zip(secs, oidn)):.0f} "
            f"times less), and NFOR alone is best in {flip['nfor']} cells ({', '.join(nfor_best)}). "
            + _heldout_line() + "\n")


def _heldout_line() -> str:
    held = load("heldout.json")
    rows, cells = _rows(held), _cells(held)
    ahead = sum(all(rows[(*c, "ensemble")][k] < rows[(*c, p)][k] for p in ("oidn", "nfor")
                    for k in ("flip", "relmse"))
                and all(rows[(*c, "ensemble")]["psnr"] > rows[(*c, p)]["psnr"] for p in ("oidn", "nfor"))
                for c in cells)
    return (f"On {len(cells)} scenes that no test or tuning uses (`tools/heldout`) it is ahead of "
            f"both in FLIP, PSNR and relMSE on {ahead}.")


def _bench_rows(bench: dict[str, Any]) -> list[dict[str, Any]]:
    return [r for r in bench["rows"] if r["mode"] in ("shift", "noshift", "adaptive")]


def _bench_intro(bench: dict[str, Any]) -> str:
    m = bench["machine"]
    clock = f"{m['measured_mhz'] / 1e3:.2f} GHz" if m.get("measured_mhz") else "clock unknown"
    size = bench["config"]["size"]
    return (f"`make bench` on {MACHINE} ({m.get('model', m['machine'])}, cores at {clock} by the "
            f"bench's timed chain), {size}x{size}, {bench['config'].get('threads', m['cores'])} "
            f"threads, kernel `{bench['kernel']}`, {bench['date']}; results file "
            "`docs/results/bench.json`")


def readme_performance() -> str:
    bench = load("bench.json")
    keep = [("shift", 4, 3), ("shift", 16, 3), ("noshift", 16, 3), ("adaptive", 4, 7),
            ("adaptive", 16, 7)]
    rows = {(r["mode"], r["frames"], r["radius"]): r for r in _bench_rows(bench)}
    out = [_bench_intro(bench) + ". Each row's time is next to OIDN 2.5's (high, HDR, albedo + "
           "normal) on the same image, timed alternately with it: the ratio is what to compare, "
           "the machine's speed drifts by 30-50%.", "",
           "| mode | K | r | time | time / OIDN's |", "|---|---|---|---|---|"]
    for key in keep:
        r = rows[key]
        out.append(f"| {key[0]} | {key[1]} | {key[2]} | {r['seconds']:.2f} s | {r['oidn_ratio']:.2f} |")
    return "\n".join(out) + "\n"


def performance() -> str:
    """docs/performance.md's table and the scaling lines."""
    bench = load("bench.json")
    out = [_bench_intro(bench) + ":", "",
           "| mode | K | r | seconds | OIDN next to it, s | Gweights/s effective | time / OIDN's |",
           "|---|---|---|---|---|---|---|"]
    for r in _bench_rows(bench):
        gw = "-" if r["mode"] == "adaptive" else f"{r['weights_per_s'] / 1e9:.2f}"
        out.append(f"| {r['mode']} | {r['frames']} | {r['radius']} | {r['seconds']:.3f} | "
                   f"{r['oidn_seconds']:.2f} | {gw} | {r['oidn_ratio']:.2f} |")
    sizes = bench["size_scaling"]
    ns = [s["ns_per_pixel"] for s in sizes]
    rel = [s["relative_cost"] for s in sizes]
    out += ["", f"- Cost per pixel, K = 4, r = 3, from {sizes[0]['size']}^2 to {sizes[-1]['size']}^2: "
            f"{_span(ns, '{:.0f}')} ns; against each round's mean, by the median round, "
            f"{_span(rel)}."]
    for t in bench["thread_scaling"][1:]:
        out.append(f"- {t['threads']} threads against 1 by the median round: {t['speedup']:.2f}x.")
    for p in bench["paths"]:
        if p["kernel"] == bench["kernel"] and p.get("peak_fraction"):
            out.append(f"- Mode shift K = 16, r = 3 on kernel `{p['kernel']}`: "
                       f"{100 * p['peak_fraction']:.0f}% of the vector peak.")
    return "\n".join(out) + "\n"


def _ooc(data: dict[str, Any]) -> tuple[dict[str, Any], str]:
    c = data["config"]
    return c, f"{c['width']}x{c['height']}, K = {c['frames']}"


def readme_out_of_core() -> str:
    data = load("out-of-core.json")
    c, what = _ooc(data)
    return (f"A {what} stack ({data['stack_gb_in_memory']:.1f} GB in memory) denoises in mode "
            f"`{c['mode']}` in {data['streamed']['peak_rss_mb']:,.0f} MB, against "
            f"{data['in_memory']['peak_rss_mb']:,.0f} MB in memory ({data['date']}, "
            "`make bench-ooc`, [docs/out-of-core.md](docs/out-of-core.md)).\n")


def out_of_core() -> str:
    """docs/out-of-core.md's table: the streamed denoise next to the in-memory one, per mode."""
    runs = [load("out-of-core.json"), load("out-of-core-shift.json")]
    c, what = _ooc(runs[0])
    dates = ", ".join(sorted({r["date"] for r in runs}))
    same = all(r["identical"] for r in runs)
    out = [f"Measured by `make bench-ooc` (`shiftstack bench --out-of-core [--mode MODE]`: a "
           f"synthetic, render-like {what} stack, {runs[0]['stack_gb_in_memory']:.2f} GB as "
           f"float32 in memory, {runs[0]['stack_gb_on_disk']:.2f} GB on disk; each path in its "
           "own process, peak resident memory from the kernel's accounting; "
           f"{MACHINE}, {dates}; results files `docs/results/out-of-core.json` and "
           "`out-of-core-shift.json`; both paths without the filtered frames, which neither "
           "writes). The outputs of the two paths were "
           + ("bitwise identical in every run." if same else "NOT identical in every run."), "",
           f"| {what} | wall time | peak resident memory |", "|---|---|---|"]
    for r in runs:
        m = r["config"]["mode"]
        extra = f", r = {r['config']['radius']}" if m in ("shift", "noshift") else ""
        mem, st = r["in_memory"], r["streamed"]
        out.append(f"| mode {m}{extra}, in memory (`load_stack` + `denoise(keep_frames=False)` + "
                   f"write EXR and PNG) | {mem['seconds']:.1f} s | {mem['peak_rss_mb']:,.0f} MB |")
        out.append(f"| mode {m}{extra}, streamed (`shiftstack denoise --mode {m}`, default strips) | "
                   f"{st['seconds']:.1f} s ({r['time_ratio']:.2f}x) | {st['peak_rss_mb']:,.0f} MB |")
    return "\n".join(out) + "\n"


def readme_demo() -> str:
    data = load("demo.json")
    m = data["metrics"]
    order = [(k, v) for k, v in (("average", "the plain average"), ("adaptive", "mode adaptive"),
                                 ("shift", "mode shift")) if k in m]
    psnr = ", ".join(f"{m[k]['psnr']:.2f} dB {v}" for k, v in order)
    rel = ", ".join(f"{m[k]['relmse']:.4f}" for k, _ in order)
    return (f"`make demo` on {MACHINE} ({data['date']}, `{data['variant']}`; results file "
            f"`docs/results/demo.json`): PSNR {psnr} (relMSE {rel}).\n")


def adaptive_results() -> str:
    """docs/adaptive.md's table on fair terms: adaptive, OIDN and NFOR per cell."""
    ens = load("ensemble-full.json")
    rows, cells = _rows(ens), _cells(ens)
    scenes, cfg = ens["scenes"], ens["config"]
    out = [f"FLIP of adaptive / OIDN (high, HDR, albedo + normal) / NFOR, `full` study "
           f"({cfg['width']} px, {cfg['reference_spp']}-spp references, {cfg['pixel_filter']} "
           f"pixel filters, {ens['date']}, results file `docs/results/ensemble-full.json`); "
           "bold where adaptive is the lowest of the three:", "",
           "| K, N | " + " | ".join(scenes) + " |", "|---" * (len(scenes) + 1) + "|"]
    lowest = 0
    for k in cfg["frames"]:
        for n in cfg["budgets"]:
            vals = []
            for s in scenes:
                a, o, f = (rows[(s, k, n, m)]["flip"] for m in ("adaptive", "oidn", "nfor"))
                best = a < min(o, f)
                lowest += best
                text = f"{a:.3f}"
                vals.append(f"{'**' + text + '**' if best else text} / {o:.3f} / {f:.3f}")
            out.append(f"| {k}, {n} | " + " | ".join(vals) + " |")
    better = [c for c in cells if all(
        rows[(*c, "adaptive")][key] < rows[(*c, "average")][key] for key in ("flip", "relmse"))
        and rows[(*c, "adaptive")]["psnr"] > rows[(*c, "average")]["psnr"]]
    out += ["", f"Adaptive is the lowest of the three in {lowest} of {len(cells)} cells, and better "
            f"than the plain average in FLIP, PSNR and relMSE in {len(better)} of {len(cells)}."]
    return "\n".join(out) + "\n"


def ensemble_small() -> str:
    """docs/ensemble.md's small-image check: the ensemble at 48 px against its members."""
    data = load("ensemble-48px.json")
    rows, cells = _rows(data), _cells(data)
    cfg = data["config"]
    out = [f"At {cfg['width']} px (`shiftstack eval {' '.join(data['scenes'])} --config FILE` with "
           f"width {cfg['width']}, K = {', '.join(map(str, cfg['frames']))}, N = "
           f"{', '.join(map(str, cfg['budgets']))}, {cfg['reference_spp']}-spp references, "
           f"{data['date']}; `docs/results/ensemble-48px.json`), FLIP / relMSE:", "",
           "| scene | K | N | ensemble | best member | plain average |", "|---|---|---|---|---|---|"]
    members = ("average", "adaptive", "oidn", "nfor")
    for c in cells:
        e, a = rows[(*c, "ensemble")], rows[(*c, "average")]
        best = min(members, key=lambda m: rows[(*c, m)]["relmse"])
        b = rows[(*c, best)]
        out.append(f"| {c[0]} | {c[1]} | {c[2]} | {e['flip']:.4f} / {e['relmse']:.4f} | {best}: "
                   f"{b['flip']:.4f} / {b['relmse']:.4f} | {a['flip']:.4f} / {a['relmse']:.4f} |")
    return "\n".join(out) + "\n"


def evaluation_full() -> str:
    """docs/evaluation.md's table of every method at N = 64 on fair terms."""
    ens, base = load("ensemble-full.json"), load("baselines-full.json")
    rows, cells = _rows(ens, base), _cells(ens)
    scenes, cfg = ens["scenes"], ens["config"]
    methods = ["average", "adaptive", "shift", "shift-hdr", "noshift", "bilateral-1", "nlmeans",
               "surface-blur", "oidn", "oidn-color", "nfor", "ensemble"]
    out = [f"`full` study ({cfg['width']} px, {cfg['reference_spp']}-spp references, "
           f"{cfg['pixel_filter']} pixel filters, {ens['date']}; results files "
           "`docs/results/ensemble-full.json` and `baselines-full.json`, made as "
           "[results/README.md](results/README.md) says). PSNR (dB, sRGB) / FLIP at N = 64 spp "
           "in total; bold: the lowest FLIP per scene."]
    for k in cfg["frames"]:
        out += ["", f"K = {k} frames of {64 // k} spp:", "",
                "| method | " + " | ".join(scenes) + " |", "|---" * (len(scenes) + 1) + "|"]
        present = [m for m in methods if all((s, k, 64, m) in rows for s in scenes)]
        for m in present:
            vals = []
            for s in scenes:
                r = rows[(s, k, 64, m)]
                best = min(rows[(s, k, 64, x)]["flip"] for x in present)
                text = f"{r['psnr']:.2f} / {r['flip']:.3f}"
                vals.append(f"**{text}**" if r["flip"] == best else text)
            out.append(f"| {m} | " + " | ".join(vals) + " |")
    three = ("adaptive", "oidn", "nfor")
    count = dict.fromkeys(three, 0)
    for c in cells:
        count[min(three, key=lambda m: rows[(*c, m)]["flip"])] += 1
    k16 = [c for c in cells if c[1] == 16]
    flip = lambda c, m: rows[(*c, m)]["flip"]  # noqa: E731
    shift_below = sum(flip(c, "shift") < flip(c, "average") for c in k16)
    hdr_gain = [rows[(*c, "shift-hdr")]["psnr"] - rows[(*c, "average")]["psnr"] for c in cells]
    bilateral = sum(flip(c, "bilateral-1") <= min(flip(c, "shift"), flip(c, "shift-hdr"))
                    for c in cells)
    single = ("bilateral-1", "nlmeans", "surface-blur", "oidn", "nfor")
    best_single = dict.fromkeys(single, 0)
    for c in cells:
        best_single[min(single, key=lambda m: flip(c, m))] += 1
    out += ["", f"Of adaptive, OIDN and NFOR alone, the lowest FLIP over all {len(cells)} cells "
            f"(N = {', '.join(map(str, cfg['budgets']))}): NFOR {count['nfor']}, OIDN "
            f"{count['oidn']}, adaptive {count['adaptive']}; with the ensemble: "
            f"[ensemble.md](ensemble.md). The paper's `shift` (filter, tone-map each frame, "
            f"average) is below the plain average's FLIP in {shift_below} of {len(k16)} cells at "
            f"K = 16; averaging its filtered frames in HDR (`shift-hdr`) changes PSNR by "
            f"{min(hdr_gain):+.1f} to {max(hdr_gain):+.1f} dB against the plain average; the same "
            f"cross-bilateral filter in 2D on the average (`bilateral-1`) has a FLIP as low as "
            f"both 3D-window variants' or lower in {bilateral} of {len(cells)} cells. Of the "
            "single-image filters (bilateral-1, NL-means, surface blur, OIDN, NFOR) the lowest "
            "FLIP is " + ", ".join(f"{m}'s in {n}" for m, n in best_single.items() if n) + "."]
    return "\n".join(out) + "\n"


def evaluation_quick() -> str:
    """docs/evaluation.md's `quick` table on fair terms."""
    data = load("quick.json")
    rows, cells = _rows(data), _cells(data)
    cfg = data["config"]
    methods = [m for m in ("adaptive", "oidn", "nfor", "ensemble")
               if all((*c, m) in rows for c in cells)]
    out = [f"`quick` study with the ensemble ({cfg['width']} px, K = "
           f"{', '.join(map(str, cfg['frames']))}, N = {', '.join(map(str, cfg['budgets']))}, "
           f"{cfg['reference_spp']}-spp references, {cfg['pixel_filter']} pixel filters, "
           f"{data['date']}; results file `docs/results/quick.json`). FLIP of "
           + " / ".join(methods) + ", and the lowest:", "",
           "| scene | K | N | FLIP | lowest | better than the average in FLIP, PSNR, relMSE |",
           "|---|---|---|---|---|---|"]
    for c in cells:
        vals = " / ".join(f"{rows[(*c, m)]['flip']:.4f}" for m in methods)
        best = min(methods, key=lambda m: rows[(*c, m)]["flip"])
        a = rows[(*c, "average")]
        better = [m for m in methods if rows[(*c, m)]["flip"] < a["flip"]
                  and rows[(*c, m)]["relmse"] < a["relmse"] and rows[(*c, m)]["psnr"] > a["psnr"]]
        out.append(f"| {c[0]} | {c[1]} | {c[2]} | {vals} | {best} | {', '.join(better)} |")
    return "\n".join(out) + "\n"


def ensemble_cost() -> str:
    """docs/ensemble.md's cost paragraph: what the ensemble and its members took per cell."""
    ens = load("ensemble-full.json")
    rows, cells = _rows(ens), _cells(ens)
    e = [rows[(*c, "ensemble")] for c in cells]
    secs = [r["seconds_denoise"] for r in e]
    nfor = [r["member_seconds"]["nfor"] / 3 for r in e if "nfor" in r.get("member_seconds", {})]
    oidn = [rows[(*c, "oidn")]["seconds_denoise"] for c in cells]
    solve = [r["member_seconds"]["weights"] for r in e if "weights" in r.get("member_seconds", {})]
    share = [r["member_seconds"]["nfor"] / r["seconds_denoise"] for r in e
             if "nfor" in r.get("member_seconds", {})]
    ratio = sorted(n / o for n, o in zip(nfor, oidn))
    w = ens["config"]["width"]
    return (f"Every member runs three times; the weight solve and the blends are small beside "
            f"them. In the study above ({w} x {w}, 2 cores, {ens['date']}; `seconds_denoise` and "
            f"`member_seconds` in the results file) the ensemble took {_span(secs, '{:.1f}')} s a "
            f"cell, one NFOR run {_span(nfor, '{:.1f}')} s, OIDN alone {_span(oidn)} s, and the "
            f"weight solve with five members {_span(solve)} s. NFOR's three runs are "
            f"{_span([100 * x for x in share], '{:.0f}')}% of the ensemble's time, and one NFOR "
            f"run takes {ratio[0]:.0f} to {ratio[-1]:.0f} times OIDN's: the speed target of at "
            f"most 5x OIDN's time needs NFOR {ratio[0] / 5:.0f} to {ratio[-1] / 5:.0f} times "
            "faster (its five regressions over 19 x 19 windows are about 450,000 floating-point "
            "operations per pixel). `--members average,adaptive,oidn,oidn-color` runs without "
            "it, at the price the ablation shows.\n")


def ensemble_cube() -> str:
    """docs/ensemble.md's easy image: Blender's factory cube, every member and the ensemble."""
    data = load("factory-cube.json")
    stacks = list(dict.fromkeys(r["stack"] for r in data["rows"]))
    methods = list(dict.fromkeys(r["method"] for r in data["rows"]))
    by = {(r["stack"], r["method"]): r for r in data["rows"]}
    head = " | ".join(f"{by[(s, methods[0])]['width']} x {by[(s, methods[0])]['height']}, "
                      f"K = {by[(s, methods[0])]['frames']}" for s in stacks)
    out = [f"Blender's factory cube (Cycles, box pixel filter, 4 spp a frame, 1024-spp "
           f"references; {data['date']}, results file `docs/results/factory-cube.json`, made by "
           "`tools/figures/members_numbers.py`), FLIP / PSNR / relMSE:", "",
           f"| method | {head} |", "|---" * (len(stacks) + 1) + "|"]
    for m in methods:
        cells = []
        for s in stacks:
            r = by[(s, m)]
            cells.append(f"{r['flip']:.4f} / {r['psnr']:.2f} / {r['relmse']:.6f}")
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    worse = [s for s in stacks if by[(s, "ensemble")]["flip"] > by[(s, "average")]["flip"]]
    if worse:
        ratios = ", ".join(f"{by[(s, 'ensemble')]['flip'] / by[(s, 'average')]['flip']:.2f}x"
                           for s in worse)
        out += ["", f"The ensemble's FLIP is above the plain average's on this nearly converged "
                f"image ({ratios}), while its PSNR and relMSE are better."]
    return "\n".join(out) + "\n"


def pixel_filter() -> str:
    """docs/evaluation.md's table of the scenes' own pixel filters against a box."""
    data = load("pixel-filter.json")
    c = data["config"]
    out = [f"`.venv/bin/python tools/checks/pixel_filter_oidn.py scenes/NAME/scene.xml --json "
           f"docs/results/pixel-filter.json` renders the scene as shipped and with a box filter "
           f"({c['width']} px, K = {c['frames']} x {c['spp']} spp, {c['reference_spp']}-spp "
           "references over the same offsets) and scores the average, OIDN (high, HDR, albedo + "
           f"normal) and mode adaptive ({MACHINE}, `llvm_ad_rgb`, {data['date']}); in bold the "
           "lowest FLIP:", "",
           "| scene | filter | noise lag-1 correlation | average FLIP | OIDN FLIP | adaptive FLIP "
           "| OIDN PSNR | adaptive PSNR |", "|---|---|---|---|---|---|---|---|"]
    names = {"scene": "as shipped", "box": "box"}
    for r in data["rows"]:
        flips = [r[f"{m}_flip"] for m in ("average", "oidn", "adaptive")]
        cells = [f"**{f:.4f}**" if f == min(flips) else f"{f:.4f}" for f in flips]
        lag = f"{r['lag1']:.2f}".replace("-0.00", "0.00")
        out.append(f"| {r['scene']} | {names.get(r['filter'], r['filter'])} | {lag} | "
                   + " | ".join(cells) + f" | {r['oidn_psnr']:.2f} | {r['adaptive_psnr']:.2f} |")
    return "\n".join(out) + "\n"


SOBOL_METHODS = {"average": "average", "shift": "shift (HDR mean)", "adaptive": "adaptive"}


def offsets_results() -> str:
    """docs/offsets.md's table of Hammersley against Sobol offsets, means over the seeds."""
    data = load("sobol-256.json")
    c = data["config"]
    out = [f"`tools/figures/sobol_study.py --out out/sobol-study --seeds {c['seeds']} --cost` "
           f"({c['width']} px, K = {c['frames']} x {c['spp']} spp, {c['reference_spp']}-spp "
           f"references over the same offsets, {data['date']}, {MACHINE}; results file "
           "`docs/results/sobol-256.json`). Mean over the stacks (lower is better but PSNR); "
           "thin pixels: "
           + ", ".join(f"{100 * r['thin_fraction']:.1f}% of {r['scene']}" for r in data["scenes"])
           + ":", "",
           "| scene | offsets | method | FLIP | FLIP thin | PSNR | relMSE thin |",
           "|---|---|---|---|---|---|---|"]
    for r in data["scenes"]:
        for m, label in SOBOL_METHODS.items():
            for arm in ("hammersley", "sobol"):
                v = r["arms"][arm][m]
                out.append(f"| {r['scene']} | {arm} | {label} | {v['flip']:.4f} | "
                           f"{v['flip_thin']:.4f} | {v['psnr']:.2f} | {v['relmse_thin']:.4g} |")
    return "\n".join(out) + "\n"


def offsets_differences() -> str:
    """docs/offsets.md's paired differences, and how many standard errors the largest is."""
    data = load("sobol-256.json")
    keys = ("flip", "flip_thin", "psnr", "relmse_thin")
    out = ["Sobol minus Hammersley, paired over the seeds (mean +- standard error):", "",
           "| scene | method | FLIP | FLIP thin | PSNR (dB) | relMSE thin |", "|---|---|---|---|---|---|"]
    worst = []
    for r in data["scenes"]:
        z = 0.0
        for m in ("shift", "adaptive"):
            d = r["sobol_minus_hammersley"][m]
            out.append(f"| {r['scene']} | {m} | " + " | ".join(
                f"{d[k]['mean']:+.4f} +- {d[k]['se']:.4f}" for k in keys) + " |")
            z = max(z, *(abs(d[k]["mean"]) / d[k]["se"] for k in keys if d[k]["se"] > 0))
        worst.append(f"{r['scene']} {z:.1f}")
    out += ["", "The largest difference, in standard errors from zero: " + ", ".join(worst) + "."]
    return "\n".join(out) + "\n"


def offsets_cost() -> str:
    data = load("sobol-256.json")["cost"]
    out = ["| what | shared offsets | per-pixel offsets | ratio |", "|---|---|---|---|"]
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        if variant in data:
            v = data[variant]
            out.append(f"| a frame, `{variant}` | {v['shared']:.3f} s | {v['per_pixel']:.3f} s | "
                       f"{v['ratio']:.2f}x |")
    f = data["filter_shift_K16_r3_256"]
    out.append(f"| mode shift, K = 16, r = 3, 256x256 | {f['shared']:.2f} s | {f['per_pixel']:.2f} s | "
               f"{f['ratio']:.2f}x |")
    if "scalar_rgb" in data:
        out += ["", f"In `scalar_rgb` per-pixel offsets cost "
                f"{data['scalar_rgb']['us_per_sample_extra']:.0f} us more per sample."]
    return "\n".join(out) + "\n"


def adaptive_ablation() -> str:
    """docs/adaptive.md's ablation: each idea of mode adaptive off (or an extra one on), mean
    FLIP and PSNR over the scenes, and per variant the scene it moves most at K = 16."""
    data = load("adaptive-ablation.json")
    rows = data["rows"]
    ks = sorted({r["frames"] for r in rows}, reverse=True)
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    scenes = sorted({r["scene"] for r in rows})
    by = {(r["scene"], r["frames"], r["variant"]): r for r in rows}
    out = [f"`tools/figures/ablation_adaptive.py out/full-ens2` on the `full` study's stacks (N = "
           f"{data['budget']}, box pixel filters, {len(scenes)} scenes, {data['date']}, {MACHINE}; "
           "results file `docs/results/adaptive-ablation.json`). Each row turns one idea off "
           "(or one extra idea on) in the numpy reference, all else as shipped:", "",
           f"| variant (N = {data['budget']}) | " + " | ".join(f"K = {k}: mean FLIP / PSNR" for k in ks)
           + f" | largest change at K = {ks[0]} (FLIP) |", "|---|" + "---|" * (len(ks) + 1)]
    shipped = "adaptive (shipped)"
    for v in variants:
        cells = []
        for k in ks:
            sel = [by[(s, k, v)] for s in scenes if (s, k, v) in by]
            cells.append(f"{sum(r['flip'] for r in sel) / len(sel):.4f} / "
                         f"{sum(r['psnr'] for r in sel) / len(sel):.2f}")
        moves = [(by[(s, ks[0], v)]["flip"] - by[(s, ks[0], shipped)]["flip"], s) for s in scenes
                 if (s, ks[0], v) in by and (s, ks[0], shipped) in by]
        d, sc = max(moves, key=lambda m: abs(m[0])) if moves and v != shipped else (0.0, "")
        change = (f"{sc} {by[(sc, ks[0], shipped)]['flip']:.4f} -> {by[(sc, ks[0], v)]['flip']:.4f}"
                  if sc else "-")
        out.append(f"| {v} | " + " | ".join(cells) + f" | {change} |")
    asym = next(v for v in variants if v.startswith("asymmetric"))
    if ("classroom", ks[0], asym) in by:
        c = {v: by[("classroom", ks[0], v)] for v in (shipped, asym)}
        out += ["", f"The energy the variance cancellation keeps: classroom's mean radiance at "
                f"K = {ks[0]} is {c[shipped]['reference_mean']:.3f} in the reference, "
                f"{c[asym]['mean']:.3f} with the asymmetric form and {c[shipped]['mean']:.3f} "
                "as shipped."]
    return "\n".join(out) + "\n"


def offsets_640() -> str:
    """docs/offsets.md's 640 px check: the same study, larger images, fewer seeds."""
    data = load("sobol-640.json")
    c = data["config"]
    out = [f"({c['seeds']} paired seeds, {c['width']} px wide, {data['date']}, {MACHINE}; results "
           "file `docs/results/sobol-640.json`; thin pixels: "
           + ", ".join(f"{100 * r['thin_fraction']:.1f}% of {r['scene']}" for r in data["scenes"])
           + ")", "",
           "| scene | offsets | shift FLIP | shift FLIP thin | adaptive FLIP | adaptive FLIP thin | "
           "adaptive PSNR |", "|---|---|---|---|---|---|---|"]
    far = []
    for r in data["scenes"]:
        for arm in ("hammersley", "sobol"):
            sh, ad = r["arms"][arm]["shift"], r["arms"][arm]["adaptive"]
            out.append(f"| {r['scene']} | {arm} | {sh['flip']:.4f} | {sh['flip_thin']:.4f} | "
                       f"{ad['flip']:.4f} | {ad['flip_thin']:.4f} | {ad['psnr']:.2f} |")
        for m in ("shift", "adaptive"):
            for k, label in (("flip", "FLIP"), ("flip_thin", "FLIP of the thin pixels"),
                             ("psnr", "PSNR")):
                d = r["sobol_minus_hammersley"][m][k]
                if d["se"] > 0 and abs(d["mean"]) > 2 * d["se"]:
                    far.append(f"{r['scene']} {m} {label} {d['mean']:+.4f} +- {d['se']:.4f}")
    out += ["", "Sobol minus Hammersley beyond two standard errors of zero: "
            + ("; ".join(far) if far else "none") + "."]
    return "\n".join(out) + "\n"


def ensemble_tables() -> str:
    return ensemble_summary.tables(load("ensemble-full.json"))


def ensemble_ablation() -> str:
    return ensemble_summary.ablation_tables(load("ensemble-ablation.json"))


def ensemble_gap() -> str:
    """docs/ensemble.md's bound: where the ensemble trails NFOR, blends whose weights are
    fitted with the reference over the same window (and a smaller one)."""
    data = load("ensemble-gap.json")
    by: dict[tuple[str, str], dict[str, dict[str, Any]]] = {}
    for r in data["rows"]:
        by.setdefault((r["scene"], r["cell"]), {})[r["variant"]] = r
    out = ["FLIP / relMSE (`tools/research/ensemble_gap.py`, the `full` study's cells, "
           f"{data['date']}; results file `docs/results/ensemble-gap.json`):", "",
           "| scene | cell | ensemble | weights from the reference, sigma 12 | the same, sigma 4 "
           "| per pixel | NFOR | OIDN |", "|---|---|---|---|---|---|---|---|"]
    cols = ("ensemble", "oracle sigma 12", "oracle sigma 4", "oracle sigma 0", "nfor", "oidn")
    behind = 0
    for (scene, cell), v in by.items():
        out.append(f"| {scene} | {cell.replace('_', ' ')} | "
                   + " | ".join(f"{v[c]['flip']:.4f} / {v[c]['relmse']:.5f}" for c in cols) + " |")
        behind += v["oracle sigma 4"]["flip"] > min(v["nfor"]["flip"], v["oidn"]["flip"])
    out += ["", f"In {behind} of these {len(by)} cells even weights fitted with the reference over "
            "a 4 px window are behind the better of NFOR and OIDN in FLIP."]
    return "\n".join(out) + "\n"


def _dask_times(data: dict[str, Any]) -> dict[tuple[str, Any, Any], float]:
    """dask.json's seconds by (work, cluster, transfer)."""
    return {(r["work"], r["cluster"], r["transfer"]): r["seconds"] for r in data["rows"]}


def dask_timings() -> str:
    """docs/dask.md's table: a render and a denoise locally and on one-machine clusters."""
    data = load("dask.json")
    t = _dask_times(data)
    render = [t[("render", c, None)] for c in (None, "local:1", "local:2")]
    out = [f"Measured by `tools/perf/dask_timing.py OUT --json docs/results/dask.json` on {MACHINE}, "
           f"{data['date']} (one machine, so the cluster cannot add cores; the numbers show the "
           "overhead and the parallelism of worker processes):", "",
           "| work | local | `local:1` | `local:2` |", "|---|---|---|---|",
           f"| render `grille` 192x192, K = 16 x 64 spp, `--render-threads 1` | {render[0]:.1f} s | "
           f"{render[1]:.1f} s | {render[2]:.1f} s ({render[1] / render[2]:.2f}x of `local:1`) |",
           "| denoise 1024x1024, K = 16, r = 3 (filter on all cores either way) | "
           f"{t[('denoise', None, None)]:.1f} s | {t[('denoise', 'local:1', 'send')]:.1f} s (send) | "
           f"{t[('denoise', 'local:2', 'send')]:.1f} s (send), "
           f"{t[('denoise', 'local:2', 'shared')]:.1f} s (shared) |"]
    if ("ensemble", None, None) in t:
        e = data["ensemble"]
        out.append(f"| mode ensemble {e['width']}x{e['height']}, K = 16, strips of {e['tile_rows']} "
                   f"rows | {t[('ensemble', None, None)]:.1f} s | - | "
                   f"{t[('ensemble', 'local:2', 'send')]:.1f} s (send), "
                   f"{t[('ensemble', 'local:2', 'shared')]:.1f} s (shared) |")
    return "\n".join(out) + "\n"


def render_determinism() -> str:
    """docs/determinism.md's counts: repeated renders of the same frames, per variant and
    Mitsuba thread count."""
    data = load("render-determinism.json")
    e = {(x["variant"], x["threads"]): x["runs"] for x in data["entries"]}

    def said(runs: list[dict[str, Any]]) -> str:
        if all(r["differ"] == 0 for r in runs):
            return "in no value"
        counts = " and ".join(f"{r['differ']:,}" for r in runs)
        return (f"in {counts} of {runs[0]['values']:,} colour values (by at most "
                f"{max(r['largest'] for r in runs):.2g})")

    return (f"On {MACHINE} ({data['date']}; results file `docs/results/render-determinism.json`) "
            f"`llvm_ad_rgb` differed {said(e[('llvm_ad_rgb', 0)])} and `scalar_rgb` "
            f"{said(e[('scalar_rgb', 0)])}; with the tool's `--threads 1` (one Mitsuba thread, what "
            f"`render --render-threads 1` sets) `llvm_ad_rgb` differed {said(e[('llvm_ad_rgb', 1)])} "
            f"and `scalar_rgb` {said(e[('scalar_rgb', 1)])}.\n")


def noise_calibration() -> str:
    """docs/adaptive.md's table: the frames' spread and an offset fit against the average's
    true squared error, per stack."""
    data = load("noise-calibration.json")
    names = [r["name"] for r in data["rows"]]
    out = [f"({MACHINE}, {data['date']}; results file `docs/results/noise-calibration.json`)", "",
           "| stack | K | frames' spread / true | offset fit / true |", "|---|---|---|---|"]
    for r in data["rows"]:
        label = r["name"] if names.count(r["name"]) == 1 else f"{r['name']}, {r['width']}x{r['height']}"
        fit = f"{r['offset_fit']:.2f}" if "offset_fit" in r else "-"
        out.append(f"| {label} | {r['frames']} | {r['spread']:.2f} | {fit} |")
    return "\n".join(out) + "\n"


def keep_frames_memory() -> str:
    """docs/python-api.md's sentence: mode shift's peak memory with and without the frames."""
    data = load("keep-frames-memory.json")
    above = {r["keep_frames"]: r["peak_mb"] - r["stack_mb"] for r in data["rows"]}
    mp = data["size"] * data["size"] / 1e6
    return (f"With a K = {data['frames']} stack at {mp:.0f} MP, mode {data['mode']}'s peak memory "
            f"above the stack's own was {above[True]:.0f} MB with them and {above[False]:.0f} MB "
            f"without (`tools/perf/peak_memory.py --json docs/results/keep-frames-memory.json`, "
            f"{MACHINE}, {data['date']}).\n")


def evaluation_halves() -> str:
    """docs/evaluation.md's production-size example of references in two halves."""
    data = load("halves-640.json")
    ref = data["references"][0]
    rows, cfg = _rows(data), data["config"]
    scene, k = ref["scene"], ref["frames"]
    n = max(cfg["budgets"])
    r = {m: rows[(scene, k, n, m)] for m in ("adaptive", "shift", "oidn", "nfor", "average")}
    best = min(x["flip"] for x in r.values())
    verdict = ("the reference is marked too noisy, and FLIP differences of a few thousandths "
               "there say nothing" if ref["too_noisy"] else "the reference is not marked too noisy")
    return (f"The two {cfg['reference_spp'] // 2}-spp halves of {scene} at {cfg['width']} px differ "
            f"by {ref['flip_halves']:.3f} in FLIP (relMSE {ref['relmse_halves']:.5f}), against the "
            f"best method's {best:.3f} at N = {n}: {verdict}. The unbiased relMSE at N = {n}: "
            f"adaptive {r['adaptive']['relmse']:.5f}, the paper's shift {r['shift']['relmse']:.5f}, "
            f"OIDN {r['oidn']['relmse']:.5f}, NFOR {r['nfor']['relmse']:.5f}, the average "
            f"{r['average']['relmse']:.5f} ({MACHINE}, {data['date']}; results file "
            "`docs/results/halves-640.json`).\n")


def _until(data: dict[str, Any]) -> dict[tuple[str, float, Any], dict[str, Any]]:
    return {(r["scene"], r["target"], r["tiles"]): r for r in data["rows"]}


def until_stops() -> str:
    """docs/error.md's table of where `render --until` stops, uniform frames."""
    data = load("until.json")
    half = data["reference_spp"] // 2
    out = [f"{data['spp_per_frame']} spp a frame, {data['width']} px wide, box pixel filter, then "
           f"references of two independent {half}-spp halves over the offsets of the frames "
           f"rendered; {MACHINE}, {data['date']}; results file `docs/results/until.json`:", "",
           "| scene, target | frames (spp) | estimated relMSE | true relMSE | true / target | "
           "the reference's own relMSE |", "|---|---|---|---|---|---|"]
    for r in data["rows"]:
        if r["tiles"]:
            continue
        note = "" if r["stopped"] else ", target not reached"
        out.append(f"| {r['scene']}, {r['target']:g} | {r['frames']} ({r['spp']:.4g}){note} | "
                   f"{r['estimated']:.5f} | {r['true']:.5f} | {r['true'] / r['target']:.2f} | "
                   f"{r['reference_relmse']:.5f} |")
    return "\n".join(out) + "\n"


def until_tiles() -> str:
    """docs/error.md's table of `--tiles` against uniform frames at the same target."""
    data = load("until.json")
    rows = _until(data)
    out = [f"({MACHINE}, {data['date']}; results file `docs/results/until.json`)", "",
           "| scene, target | uniform: spp, true relMSE | tiles: spp, true relMSE | bound, 32-px tiles |",
           "|---|---|---|---|"]
    for (scene, target, tiles), t in rows.items():
        u = rows.get((scene, target, None))
        if not tiles or u is None:
            continue
        note = "" if t["stopped"] else f" (not reached in {t['frames']} frames)"
        out.append(f"| {scene}, {target:g} | {u['spp']:.4g}, {u['true']:.5f} | {t['spp']:.4g}{note}, "
                   f"{t['true']:.5f} | {u['bound_32']:.2f} |")
    return "\n".join(out) + "\n"


def _marked(row: dict[str, Any], best: dict[str, str], method: str) -> str:
    """FLIP / PSNR / relMSE of one method, each in bold where it is the best."""
    parts = {"flip": f"{row['flip']:.4f}", "psnr": f"{row['psnr']:.2f}",
             "relmse": f"{row['relmse']:.5f}"}
    return " / ".join(f"**{v}**" if best[k] == method else v for k, v in parts.items())


def ensemble_heldout() -> str:
    """docs/ensemble.md's held-out scenes: the ensemble against OIDN and NFOR on scenes no
    test or tuning uses (tools/heldout)."""
    data = load("heldout.json")
    rows, cells, cfg = _rows(data), _cells(data), data["config"]
    half = cfg["reference_spp"] // 2
    methods = ("ensemble", "oidn", "nfor", "adaptive", "average")
    out = [f"{cfg['width']} px wide, K = {cfg['frames'][0]}, N = {cfg['budgets'][0]}, box pixel "
           f"filters, references of two independent {half}-spp halves (PSNR and relMSE "
           f"unbiased by them), {MACHINE}, {data['date']}; results file "
           "`docs/results/heldout.json`. FLIP / PSNR (dB) / relMSE, in bold the best of each:", "",
           "| scene | " + " | ".join(NAMES.get(m, m) for m in methods) + " |",
           "|---" * (len(methods) + 1) + "|"]
    ahead = 0
    for c in cells:
        r = {m: rows[(*c, m)] for m in methods}
        best = {k: (min if k != "psnr" else max)(methods, key=lambda m: r[m][k])
                for k in ("flip", "psnr", "relmse")}
        out.append(f"| {c[0]} | " + " | ".join(_marked(r[m], best, m) for m in methods) + " |")
        e, peers = r["ensemble"], (r["oidn"], r["nfor"])
        ahead += all(e["flip"] < p["flip"] and e["psnr"] > p["psnr"] for p in peers)
    out += ["", f"The ensemble is ahead of both OIDN and NFOR in FLIP and in PSNR on {ahead} of "
            f"{len(cells)} scenes. The FLIP between each reference's two halves ("
            + ", ".join(f"{r['scene']} {r['flip_halves']:.4f}" for r in data["references"])
            + ") bounds how well FLIP is known there; PSNR and relMSE are not biased by the "
            "reference's noise."]
    return "\n".join(out) + "\n"


def error_calibration() -> str:
    """docs/error.md's calibration: mode adaptive's estimate over its true relMSE per cell
    (references of two halves, so the truth is unbiased), and the per-tile correlation."""
    data = load("error-calibration.json")
    cfg, rows = data["config"], _rows(data)
    half = cfg["reference_spp"] // 2
    ks, ns = sorted(cfg["frames"], reverse=True), sorted(cfg["budgets"])
    tile = next(r["error_tile"] for r in data["rows"] if "error_tile" in r)
    ratio = lambda s, k, n: rows[(s, k, n, "adaptive")]["error_ratio"]  # noqa: E731
    head = ("| scene | " + " | ".join(f"K = {k}: N = {' / '.join(map(str, ns))}" for k in ks)
            + f" | tile correlation, K = {ks[0]} |")
    out = [f"{cfg['width']} px wide, box pixel filters, references of two independent "
           f"{half}-spp halves, {MACHINE}, {data['date']}; results file "
           "`docs/results/error-calibration.json`. Estimated over true relMSE of mode adaptive, "
           f"and the correlation of its {tile}-px tiles' estimates with their true errors:", "",
           head, "|---" * (len(ks) + 2) + "|"]
    for s in data["scenes"]:
        cells = [" / ".join(f"{ratio(s, k, n):.2f}" for n in ns) for k in ks]
        corr = " / ".join(f"{rows[(s, ks[0], n, 'adaptive')]['error_tile_corr']:.2f}" for n in ns)
        out.append(f"| {s} | " + " | ".join(cells) + f" | {corr} |")
    own = {(r["scene"], r["frames"]): r["relmse_halves"] / 4 for r in data.get("references", [])}
    if own:
        out += ["", "The references' own relMSE (a quarter of that between their halves), at K = "
                f"{ks[0]}: " + ", ".join(f"{s} {own[(s, ks[0])]:.5f}" for s in data["scenes"])
                + "; where it is not far below the error measured, the ratio is not conclusive."]
    for k in ks:
        vals = {s: [ratio(s, k, n) for n in ns] for s in data["scenes"]}
        inside = [s for s, v in vals.items() if all(1 / 1.5 <= x <= 1.5 for x in v)]
        flat = [x for v in vals.values() for x in v]
        out += ["", f"At K = {k} the ratio spans {min(flat):.2f} to {max(flat):.2f}; within 1.5x of "
                f"the truth in every budget on {len(inside)} of {len(vals)} scenes"
                + (f" ({', '.join(inside)})." if inside else ".")]
    return "\n".join(out) + "\n"


def exr_layout() -> str:
    """docs/out-of-core.md's layout table: a frame's size and read times per compression."""
    data = load("exr-layout.json")
    real, synth = data["frames"]["rendered"], data["frames"]["synthetic"]
    plain = {f: next(r["bytes"] for r in data["frames"][f]["rows"] if r["compression"] == "none")
             for f in ("rendered", "synthetic")}
    out = [f"`tools/perf/exr_layout.py --json docs/results/exr-layout.json` ({MACHINE}, "
           f"{data['date']}, OpenEXR {data['openexr']}, best of {data['rounds']}): a frame's ten "
           f"channels as float32: {real['what']}, {real['width']}x{real['height']}, for the size "
           f"on rendered content, and {synth['what']} for the times; strips of "
           f"{data['strip_rows']} rows through the scanline interface, whole files through the "
           "`File` API.", "",
           f"| compression | rendered frame, of uncompressed | {synth['width']}x{synth['height']} "
           "frame, MB | write, s | read whole, s | read in strips, s | lossless |",
           "|---|---|---|---|---|---|---|"]
    sizes = {r["compression"]: r for r in real["rows"]}
    for r in synth["rows"]:
        c = r["compression"]
        out.append(f"| {c.upper() if c != 'none' else 'none'} | "
                   f"{sizes[c]['bytes'] / plain['rendered']:.2f} | {r['bytes'] / 1e6:.0f} | "
                   f"{r['write_s']:.2f} | {r['read_whole_s']:.2f} | {r['read_strips_s']:.2f} | "
                   f"{'yes' if r['lossless'] and sizes[c]['lossless'] else 'no'} |")
    return "\n".join(out) + "\n"


def _kernel_intro(rec: dict[str, Any]) -> str:
    return (f"`tools/perf/kernel_record.py --json docs/results/kernel.json` on {MACHINE}, "
            f"{rec['date']}")


def shift_bounds() -> str:
    """docs/performance.md's bullets on what bounds mode shift, from the kernel record and the
    bench's OIDN time."""
    rec, bench = load("kernel.json"), load("bench.json")
    ports, loop = rec["port_timings"], rec["weight_loop"]
    if ports is None or loop is None:
        return f"{_kernel_intro(rec)} ran on a CPU without AVX-512: nothing to report.\n"
    per_tick = ports["core_ghz"] / ports["tsc_ghz"]
    c = {(r["frames"], r["variant"]): r["ticks_per_16"] * per_tick for r in loop["rows"]}
    t = ports["rows"]
    fit, shapes = rec["per_partner"], rec["shape_cost"]
    k = {r["frames"]: r["ticks_per_pair_vector"] for r in fit["per_k"]}
    sc = {(r["height"], r["width"], r["threads"]): r for r in shapes["rows"]}
    cyc = ports["core_ghz"] / shapes["tick_ghz"]
    row = next(r for r in bench["rows"] if (r["mode"], r["frames"], r["radius"]) == ("shift", 16, 3))
    hz, cores = bench["machine"]["measured_mhz"] * 1e6, bench["machine"]["cores"]
    weights = 16 * 16 * 49 * bench["config"]["size"] ** 2

    def per_weight(seconds: float) -> float:
        return seconds * hz * cores / weights

    lines = [
        f"Measured by {_kernel_intro(rec)}, in core cycles at the {ports['core_ghz']:.2f} GHz the "
        f"record's port timings measured (its time-stamp counter runs at {ports['tsc_ghz']:.2f} GHz); "
        "the bound, last, from the bench's own run and clock. This machine's clock drifts "
        "between the record's steps (each converts its own ticks at the one clock measured), "
        "so compare numbers within a bullet, not across bullets:",
        "",
        f"- **The weight alone** (`tools/perf/weight_loop.c`, the kernel's operations in C with "
        f"AVX-512 intrinsics, features in L1), cycles per 16 weights: two at a time and pipelined "
        f"as the kernel does {c[(16, 'pipelined 2 (the kernel' + chr(39) + 's)')]:.1f}, one at a "
        f"time {c[(16, 'one at a time')]:.1f}, four per pipeline stage {c[(16, 'pipelined 4')]:.1f}; "
        f"without the two roots {c[(16, 'without the roots (wrong)')]:.1f}, the roots from "
        f"`vrsqrt14ps` and a Newton step {c[(16, 'roots from rsqrt14 + Newton')]:.1f}. With the "
        f"kernel's two-pass sums {c[(16, 'visit: weights and sums')]:.1f} at K = 16 and "
        f"{c[(4, 'visit: weights and sums')]:.1f} at K = 4; over a real 32-row band 1024 wide, "
        f"K = 4, {c[(4, 'a 32-row band, 1024 wide')]:.1f}.",
        f"- **Instruction timings** (`cargo run --release -p shiftstack-core --example "
        f"port_timings`): a 16-lane fused multiply-add has "
        f"{t['zmm fma, latency (1 chain)']['cycles']:.1f} cycles of latency and issues every "
        f"{t['zmm fma, throughput (12 chains)']['cycles']:.2f}; a 16-lane square root "
        f"{t['zmm sqrt, latency (1 chain)']['cycles']:.1f} cycles of latency, one every "
        f"{t['zmm sqrt, throughput (8 chains)']['cycles']:.1f}.",
        f"- **Per-partner cost** (`tools/perf/fit_per_partner.py`, {fit['size']}^2, one thread): "
        f"the least-squares fit over K = 2, 4, 8, 16 gives "
        f"{fit['ticks_per_pair_vector'] * ports['core_ghz'] / fit['tsc_ghz']:.1f} cycles per "
        f"pair-vector and {fit['ticks_per_partner_visit'] * ports['core_ghz'] / fit['tsc_ghz']:.1f} "
        f"per partner chunk met (its load, its band sums, the prefetches: "
        f"{fit['ticks_per_partner_visit'] / fit['ticks_per_pair_vector']:.1f} pair-vectors' "
        f"worth), paid over K pairs: why a pair costs {k[4] / k[16]:.2f}x as much at K = 4 as "
        f"at K = 16.",
        f"- **Threads** (`tools/perf/shape_cost.py --shapes 512x512,1024x1024,4096x128 --threads "
        f"1,2`, K = {shapes['frames']}): cycles per 16 computed weights, summed over the threads, "
        + ", ".join(f"{h}x{w} {sc[(h, w, 1)]['ticks_per_16_weights'] * cyc:.1f} on 1 thread and "
                    f"{sc[(h, w, 2)]['ticks_per_16_weights'] * cyc:.1f} on 2"
                    for (h, w) in [(512, 512), (1024, 1024), (4096, 128)]) + ".",
        f"- **The bound**: at OIDN's time next to it in the bench ({row['oidn_seconds']:.2f} s, "
        f"1 MP, {cores} cores at {hz / 1e9:.2f} GHz) mode shift at K = 16, r = 3 would have "
        f"{per_weight(row['oidn_seconds']):.2f} cycles per weight of the definition "
        f"(12,544 per pixel); it takes {per_weight(row['seconds']):.2f}, "
        f"{row['seconds'] / row['oidn_seconds']:.2f}x.",
    ]
    return "\n".join(lines) + "\n"


def shift_exactness() -> str:
    """docs/performance.md's worst deviations of the fast kernels on a real stack."""
    rec = load("kernel.json")
    p = rec["paths"]
    fast = p["paths"]
    vec = [k for k in ("avx2", "avx512") if k in fast]
    worst = max(fast[k]["max"] for k in vec) if vec else None
    names = {"avx2": "AVX2", "avx512": "AVX-512"}
    out = (f"On a real stack the worst values are larger: {p['stack']}, relative to "
           f"max(|reference|, {p['floor']:g}), ")
    if vec:
        above = max(fast[k]["above_1e-5"] for k in vec)
        out += (f"{' and '.join(names[k] for k in vec)} at most {worst:.2e} ({above} values of "
                f"{fast[vec[0]]['values']:,} above 1e-5"
                + ("; the two bitwise equal" if p["avx2_equals_avx512"] else "") + ")")
    if "baseline" in fast:
        out += f", baseline {fast['baseline']['max']:.1e}"
    return out + (f" ({_kernel_intro(rec)}): dark pixels whose sums come from a neighbour near "
                  "a depth or normal cut-off, where sqrt(1 - d / d_max) magnifies a rounding "
                  "difference of d (`tools/checks/compare_paths.py STACK_DIR...` prints these "
                  "for any stack).\n")


def adaptive_prepare() -> str:
    """docs/performance.md's times of mode adaptive's preparation."""
    rec = load("kernel.json")
    a = rec["adaptive_prepare"]
    rows = {r["threads"]: r for r in a["rows"]}
    return (f"A {a['width']}x{a['height']}, {a['frames']}-frame stack: "
            f"{rows[1]['whole_s']:.2f} s on one thread and {rows[2]['whole_s']:.2f} s on two; "
            f"with crops (half the frames again in the image's central quarter) "
            f"{rows[1]['crops_s']:.2f} s and {rows[2]['crops_s']:.2f} s, best of three (`cargo "
            f"run --release -p shiftstack-core --example adaptive_prepare -- "
            f"{a['width']}x{a['height']}x{a['frames']} 1 2`, part of {_kernel_intro(rec)}).\n")


def gpu_lavapipe() -> str:
    """docs/gpu.md's line on Mesa's software Vulkan device: for correctness, not speed."""
    data = load("gpu-lavapipe.json")
    rows = data["rows"]
    largest = max(r["width"] * r["height"] for r in rows)
    big = {r["mode"]: r for r in rows if r["width"] * r["height"] == largest}
    w, h, k = big["adaptive"]["width"], big["adaptive"]["height"], big["adaptive"]["frames"]
    return (f"On Mesa's lavapipe (`shiftstack bench --device gpu --gpu-sizes 96x64,128x72 "
            f"--gpu-frames 4 --quick --with-cpu --json docs/results/gpu-lavapipe.json`, {MACHINE}, "
            f"{data['date']}; the device: {data['device'].removeprefix('gpu: ')}), at {w}x{h}, "
            f"K = {k}, the whole denoise against the CPU core's: "
            + ", ".join(f"mode {m} {r['seconds'] * 1e3:.1f} ms against {r['cpu_seconds'] * 1e3:.1f} ms"
                        for m, r in big.items())
            + ". Lavapipe is for correctness, not speed.\n")


PAPER = "paper's scheme"


def ensemble_choices() -> str:
    """docs/ensemble.md's reading of the ablation table, each number from its results file."""
    rows = load("ensemble-ablation.json")["rows"]
    by = {(r["scene"], r["variant"]): r for r in rows}
    scenes = list(dict.fromkeys(r["scene"] for r in rows))

    def per(v: str, key: str) -> dict[str, float]:
        return {s: by[(s, v)][key] / by[(s, "ensemble")][key] for s in scenes if (s, v) in by}

    def mean(v: str, key: str) -> float:
        xs = list(per(v, key).values())
        return math.exp(sum(math.log(x) for x in xs) / len(xs))

    def pct(x: float) -> str:
        return f"{abs(x - 1) * 100:.1f}%"

    def worst(v: str, key: str, among: list[str] | None = None) -> tuple[str, float]:
        got = {s: x for s, x in per(v, key).items() if among is None or s in among}
        s = max(got, key=got.get)
        return s, got[s]

    own = max(abs(x - 1) for k in ("flip", "relmse") for x in per("own residuals kept", k).values())
    boxes = [s for s in scenes if s.startswith("cornell")]
    rel_s, rel_x = worst("not relative", "relmse", boxes)
    an_s, an_x = worst("albedo/normal window", "relmse")
    oc_s, oc_x = worst("without oidn-color", "relmse")
    oc_f = per("without oidn-color", "flip")
    oc_best = min(oc_f, key=oc_f.get)
    ad_s, ad_x = worst("without adaptive", "flip")
    paper = mean(PAPER, "relmse")
    lines = [
        f"- **The window's size.** A pixel's own dual-buffer error is far too noisy to choose "
        f"weights by; the larger the window, the better, up to the whole image: sigma 4 is "
        f"{pct(mean('sigma 4', 'flip'))} worse in FLIP and {pct(mean('sigma 4', 'relmse'))} in "
        f"relMSE than the default 12, sigma 16 within "
        f"{max(abs(mean('sigma 16', k) - 1) for k in ('flip', 'relmse')) * 100:.1f}%. The weights "
        "are local only over tens of pixels.",
        f"- **Leaving a pixel's own residuals out** changes FLIP and relMSE by at most "
        f"{own * 100:.1f}% on any scene; it is there for the error estimate, which with them kept "
        "measures the weights' fit to the pixel's own noise instead of its error.",
        f"- **Relative residuals** (over the smoothed radiance): without them, "
        f"{pct(mean('not relative', 'relmse'))} worse in relMSE, {pct(rel_x)} on {rel_s}, "
        "whose bright light would decide its dim neighbours' weights.",
        f"- **Albedo and normal in the window** (the paper's guide, 0.1 and 0.3): "
        f"{pct(mean('albedo/normal window', 'relmse'))} worse in relMSE, {pct(an_x)} on {an_s}; "
        "the window is best over the whole neighbourhood.",
        f"- **The paper's scheme** (each pixel and channel solved alone, the weight maps smoothed "
        f"by its code's cross-bilateral filter, radius 7): {pct(mean(PAPER, 'flip'))} "
        f"worse in FLIP and {paper:.1f}x in relMSE than solving once per pixel over the window.",
        f"- **Members.** Without NFOR the blend is {pct(mean('without nfor', 'flip'))} worse in "
        f"FLIP and {pct(mean('without nfor', 'relmse'))} in relMSE, without OIDN "
        f"{pct(mean('without oidn', 'flip'))} and {pct(mean('without oidn', 'relmse'))}, without "
        f"OIDN on colour alone {pct(mean('without oidn-color', 'flip'))} and "
        f"{pct(mean('without oidn-color', 'relmse'))} (up to {pct(oc_x)} in relMSE on {oc_s}"
        + (f"; on {oc_best} {pct(oc_f[oc_best])} better in FLIP without it" if oc_f[oc_best] < 1 else "")
        + f"); adaptive matters on {ad_s} ({pct(ad_x)} in FLIP) and little elsewhere; without "
        f"the plain average the blend is {pct(mean('without average', 'relmse'))} "
        f"{'better' if mean('without average', 'relmse') < 1 else 'worse'} in relMSE at these "
        "cells. It stays a member for the easy images, where it can be the best of them.",
    ]
    return "\n".join(lines) + "\n"


def adaptive_small() -> str:
    """docs/adaptive.md's tiny-image weakness: adaptive against the average at 48 px."""
    data = load("ensemble-48px.json")
    rows, cfg = _rows(data), data["config"]
    n = max(cfg["budgets"])
    cells = [c for c in _cells(data) if c[0] == "grille" and c[2] == n]
    parts = []
    for scene, k, n in cells:
        a, m = rows[(scene, k, n, "average")], rows[(scene, k, n, "adaptive")]
        parts.append(f"{scene}, K = {k}, N = {n}: adaptive {m['flip']:.4f} FLIP / {m['psnr']:.2f} "
                     f"dB against the average's {a['flip']:.4f} / {a['psnr']:.2f} dB")
    return (f"At {cfg['width']} px ({cfg['reference_spp']}-spp references, pixel filter "
            f"{cfg['pixel_filter']}; the stacks of `docs/results/ensemble-48px.json`, "
            f"{MACHINE}, {data['date']}): " + "; ".join(parts) + ".\n")


def ensemble_weaknesses() -> str:
    """docs/ensemble.md's measured weaknesses: where the ensemble trails the better of OIDN and
    NFOR, how its error estimate is calibrated, where it loses energy."""
    data = load("ensemble-full.json")
    rows, cells = _rows(data), _cells(data)
    peers = ("oidn", "nfor")
    names = {"oidn": "OIDN", "nfor": "NFOR"}

    def behind(key: str) -> dict[str, list[tuple[float, str, float]]]:
        out: dict[str, list[tuple[float, str, float]]] = {}
        for c in cells:
            e = rows[(*c, "ensemble")]
            peer = min(peers, key=lambda m: rows[(*c, m)][key])
            r = e[key] / rows[(*c, peer)][key]
            if r > 1:
                w = e["mean_weights"]
                out.setdefault(c[0], []).append((r, peer, w.get("oidn", 0) + w.get("oidn-color", 0)))
        return out

    def listed(found: dict[str, list[tuple[float, str, float]]]) -> str:
        parts = []
        for scene, got in found.items():
            lo, hi = (min(g[0] for g in got) - 1) * 100, (max(g[0] for g in got) - 1) * 100
            span = ("under 0.1%" if hi < 0.05 else f"{hi:.1f}%" if len(got) == 1
                    else f"{lo:.1f}-{hi:.1f}%")
            who = " and ".join(names[p] for p in dict.fromkeys(g[1] for g in got))
            parts.append(f"{scene} in {len(got)} (by {span}; {who} ahead)")
        return ", ".join(parts) if parts else "none"

    flip, rel = behind("flip"), behind("relmse")
    total = len(cells)
    nfor_cells = [g for got in flip.values() for g in got if g[1] == "nfor"]
    lines = [f"- **Behind the better of OIDN and NFOR** in FLIP in {sum(map(len, flip.values()))} "
             f"of {total} cells: {listed(flip)}; in relMSE in {sum(map(len, rel.values()))}: "
             f"{listed(rel)}."
             + (f" In the cells where it trails NFOR in FLIP the blend still gives the two OIDN "
                f"members {_span([g[2] for g in nfor_cells])} of the weight." if nfor_cells else "")]
    ratios: dict[int, list[float]] = {}
    for c in cells:
        x = rows[(*c, "ensemble")].get("error_ratio")
        if x is not None:
            ratios.setdefault(c[1], []).append(x)
    if ratios:
        lines.append("- **The error estimate is poorly calibrated**: its ratio to the true relMSE "
                     "spans " + " and ".join(f"{min(v):.2f} to {max(v):.2f} at K = {k}"
                                            for k, v in ratios.items())
                     + " (the weights are fitted to the same halves that the estimate uses). Mode "
                     "adaptive's own estimate ([error.md](error.md)) is the one to stop a render by.")
    low = []
    for scene in data["scenes"]:
        lowest = {m: min(r["mean_ratio"] for k, r in rows.items() if k[0] == scene and k[3] == m)
                  for m in ("ensemble", "oidn", "oidn-color")}
        if lowest["ensemble"] < 0.99:
            low.append((scene, lowest))
    if low:
        lines.append("- **Energy follows the members.** A blend of members that clip fireflies "
                     "loses their energy: the lowest mean radiance over the reference's, "
                     + "; ".join(f"on {s} the ensemble {m['ensemble']:.3f}, OIDN {m['oidn']:.3f}, "
                                 f"OIDN on colour alone {m['oidn-color']:.3f}" for s, m in low)
                     + ". The plain average carries the energy but gets little weight where it "
                     "is noisy.")
    return "\n".join(lines) + "\n"


def dask_cost() -> str:
    """docs/dask.md's cost of a denoise strip on a cluster: its bytes against its filtering,
    from the bench's speed and the frames' measured compression."""
    bench, layout = load("bench.json"), load("exr-layout.json")
    k, r, rows, w = 16, 3, 64, 3840
    raw = k * (rows + 2 * r) * w * 40
    real = layout["frames"]["rendered"]["rows"]
    size = {x["compression"]: x["bytes"] for x in real}
    zipped = raw * size["zip"] / size["none"]
    link = 125e6  # a gigabit link's bytes per second
    mp = bench["config"]["size"] ** 2
    speed = {(x["mode"], x["frames"], x["radius"]): x["seconds"] / mp for x in _bench_rows(bench)}
    shift = speed[("shift", k, r)] * rows * w
    adaptive = speed[("adaptive", k, 7)] * rows * w
    verdict = ("longer than filtering it, so on such links a cluster denoise is bound by moving "
               "the data: a cluster pays for rendering (above), and for denoising only over "
               "faster links"
               if raw / link > shift else
               "less than filtering it takes, so denoising scales with machines until the "
               "client's link saturates")
    dask = load("dask.json")
    ensemble = ""
    t = _dask_times(dask)
    if ("ensemble", None, None) in t:
        e = dask["ensemble"]
        per_pixel = t[("ensemble", None, None)] / (e["width"] * e["height"])
        tall = e["cluster_rows"]
        read = k * (tall + 2 * (e["margin"] + e["halo"])) * w * 40
        ensemble = (f" Mode ensemble is the other way round: its local run in the table above "
                    f"took {per_pixel * 1e6:.0f} us per output pixel on 2 cores, start-up and "
                    f"the {e['tile_rows']}-row strips' halos included, so a {tall}-row 4K strip "
                    f"(its default on a cluster) is minutes of work (up to "
                    f"{per_pixel * tall * w:.0f} s at that rate) against {read / link:.0f} s to "
                    f"move its {read / 1e9:.1f} GB of frame rows (its weights' {e['margin']} rows "
                    f"and the members' {e['halo']} either side): there the work bounds a cluster "
                    "denoise, not the network, and machines help up to one per strip "
                    "(`--tile-rows` sets how many strips there are).")
    return (f"A 4K, {k}-frame, {rows}-row strip (r = {r}) is {raw / 1e6:.0f} MB sent (`send`), or "
            f"about {zipped / 1e6:.0f} MB of ZIP-compressed frame rows read from the shared folder "
            f"(`shared`; the rendered frame's ratio in out-of-core.md). At the bench's speed "
            f"({MACHINE}, {bench['date']}, `docs/results/bench.json`) 2 cores filter it in "
            f"{shift:.2f} s in mode shift and {adaptive:.2f} s in mode adaptive; a gigabit link "
            f"moves it in {raw / link:.2f} s ({zipped / link:.2f} s compressed): {verdict}."
            f"{ensemble}\n")


#: Every block: its function and the results files it reads.
BLOCKS: dict[str, tuple[Callable[[], str], tuple[str, ...]]] = {
    "readme-why": (readme_why, ("ensemble-full.json", "heldout.json")),
    "readme-results": (readme_results, ("ensemble-full.json", "baselines-full.json")),
    "readme-performance": (readme_performance, ("bench.json",)),
    "readme-demo": (readme_demo, ("demo.json",)),
    "readme-out-of-core": (readme_out_of_core, ("out-of-core.json",)),
    "performance": (performance, ("bench.json",)),
    "adaptive-results": (adaptive_results, ("ensemble-full.json",)),
    "adaptive-ablation": (adaptive_ablation, ("adaptive-ablation.json",)),
    "evaluation-full": (evaluation_full, ("ensemble-full.json", "baselines-full.json")),
    "evaluation-quick": (evaluation_quick, ("quick.json",)),
    "pixel-filter": (pixel_filter, ("pixel-filter.json",)),
    "offsets-results": (offsets_results, ("sobol-256.json",)),
    "offsets-differences": (offsets_differences, ("sobol-256.json",)),
    "offsets-cost": (offsets_cost, ("sobol-256.json",)),
    "offsets-640": (offsets_640, ("sobol-640.json",)),
    "out-of-core": (out_of_core, ("out-of-core.json", "out-of-core-shift.json")),
    "ensemble-tables": (ensemble_tables, ("ensemble-full.json",)),
    "ensemble-ablation": (ensemble_ablation, ("ensemble-ablation.json",)),
    "ensemble-small": (ensemble_small, ("ensemble-48px.json",)),
    "ensemble-cost": (ensemble_cost, ("ensemble-full.json",)),
    "ensemble-cube": (ensemble_cube, ("factory-cube.json",)),
    "error-calibration": (error_calibration, ("error-calibration.json",)),
    "ensemble-heldout": (ensemble_heldout, ("heldout.json",)),
    "ensemble-gap": (ensemble_gap, ("ensemble-gap.json",)),
    "dask-timings": (dask_timings, ("dask.json",)),
    "render-determinism": (render_determinism, ("render-determinism.json",)),
    "noise-calibration": (noise_calibration, ("noise-calibration.json",)),
    "keep-frames-memory": (keep_frames_memory, ("keep-frames-memory.json",)),
    "evaluation-halves": (evaluation_halves, ("halves-640.json",)),
    "until-stops": (until_stops, ("until.json",)),
    "until-tiles": (until_tiles, ("until.json",)),
    "exr-layout": (exr_layout, ("exr-layout.json",)),
    "shift-bounds": (shift_bounds, ("kernel.json", "bench.json")),
    "shift-exactness": (shift_exactness, ("kernel.json",)),
    "adaptive-prepare": (adaptive_prepare, ("kernel.json",)),
    "gpu-lavapipe": (gpu_lavapipe, ("gpu-lavapipe.json",)),
    "ensemble-choices": (ensemble_choices, ("ensemble-ablation.json",)),
    "adaptive-small": (adaptive_small, ("ensemble-48px.json",)),
    "ensemble-weaknesses": (ensemble_weaknesses, ("ensemble-full.json",)),
    "dask-cost": (dask_cost, ("bench.json", "exr-layout.json", "dask.json")),
}


def pages() -> list[Path]:
    return [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def blocks(text: str) -> list[tuple[str, str]]:
    """Each block of a page: its name and the text it holds."""
    return [(m.group(2), m.group(3)) for m in BLOCK.finditer(text)]


def wrap(text: str, width: int = 92) -> str:
    """Prose paragraphs and list items wrapped as the pages' own text is; tables as they are."""
    def fill(line: str, indent: str = "") -> str:
        return textwrap.fill(line, width, subsequent_indent=indent, break_on_hyphens=False,
                             break_long_words=False)
    out = []
    for para in text.rstrip("\n").split("\n\n"):
        if para.startswith("|"):
            out.append(para)
        elif para.startswith("- "):
            out.append("\n".join(fill(line, "  ") for line in para.split("\n")))
        else:
            out.append(fill(para))
    return "\n\n".join(out) + "\n"


def generate(name: str) -> str:
    """A block's text: its function's output, wrapped."""
    if name not in BLOCKS:
        raise KeyError(f"unknown numbers block {name!r}")
    return wrap(BLOCKS[name][0]())


def render(text: str) -> str:
    """The page with every block rewritten from its results files."""
    def one(m: re.Match[str]) -> str:
        return m.group(1) + generate(m.group(2)) + m.group(4)
    return BLOCK.sub(one, text)


def stale() -> list[str]:
    """The blocks whose text is not their function's output, as 'page: NAME'."""
    found = []
    for page in pages():
        text = page.read_text(encoding="utf-8")
        for name, held in blocks(text):
            if name not in BLOCKS or generate(name) != held:
                found.append(f"{page.relative_to(REPO)}: {name}")
    return found


def main(argv: list[str]) -> int:
    if argv == ["write"]:
        for page in pages():
            text = page.read_text(encoding="utf-8")
            new = render(text)
            if new != text:
                tmp = page.with_suffix(".md.tmp")
                tmp.write_text(new, encoding="utf-8")
                tmp.replace(page)
                print(f"wrote {page.relative_to(REPO)}")
        return 0
    if argv == ["check"]:
        bad = stale()
        for b in bad:
            print(f"stale: {b}", file=sys.stderr)
        return 1 if bad else 0
    if argv == ["list"]:
        for page in pages():
            for name, _ in blocks(page.read_text(encoding="utf-8")):
                files = ", ".join(BLOCKS[name][1]) if name in BLOCKS else "(unknown)"
                print(f"{page.relative_to(REPO)}: {name} <- {files}")
        return 0
    print(__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
