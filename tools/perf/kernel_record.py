"""The measurements behind docs/performance.md's prose on the kernels, in one record:

    .venv/bin/python tools/perf/kernel_record.py [--out out/kernel-record] [--stack DIR]
        [--json FILE]

- the weight alone in C (`tools/perf/weight_loop.c`, built with gcc -O2 -mavx512f -mfma);
- FMA and square-root latency and throughput, and the time-stamp counter's rate against the
  core clock (`cargo run --release -p shiftstack-core --example port_timings`);
- mode shift's cost per pair and per partner visit (`tools/perf/fit_per_partner.py`);
- its cost per 16 computed weights by image shape and thread count (`tools/perf/shape_cost.py
  --shapes 512x512,1024x1024,4096x128 --threads 1,2`);
- every fast kernel against the plain reference on a real stack (`tools/checks/
  compare_paths.py`; without --stack, classroom at 256 px, K = 16 x 4 spp, box filter,
  rendered into OUT once);
- mode adaptive's preparation of a 1080p, 16-frame stack, whole and with crops, on 1 and 2
  threads (`cargo run --release -p shiftstack-core --example adaptive_prepare`).

The AVX-512 parts need a CPU that has it; elsewhere they are recorded as absent.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]


def _tool(rel: str) -> Any:
    spec = importlib.util.spec_from_file_location(Path(rel).stem, REPO / rel)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _run(cmd: list[str]) -> str:
    print("  $", " ".join(cmd), flush=True)
    return subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=REPO).stdout


def parse_weight_loop(out: str) -> dict[str, Any]:
    rows = [{"frames": int(m[1]), "variant": m[2], "ticks_per_16": float(m[3])}
            for m in re.finditer(r"^\s+K = (\d+)\s+(.+?)\s+([\d.]+)$", out, re.M)]
    if not rows:
        raise RuntimeError(f"weight_loop printed what this record cannot read:\n{out}")
    return {"rows": rows}


def parse_port_timings(out: str) -> dict[str, Any] | None:
    if "no AVX-512F" in out:
        return None
    clock = re.search(r"time-stamp counter ([\d.]+) GHz, core clock ([\d.]+) GHz", out)
    rows = {m[1]: {"ticks": float(m[2]), "cycles": float(m[3])}
            for m in re.finditer(r"^(zmm .+?): ([\d.]+) ticks per instruction, ([\d.]+) core cycles",
                                 out, re.M)}
    if clock is None or len(rows) != 4:
        raise RuntimeError(f"port_timings printed what this record cannot read:\n{out}")
    return {"tsc_ghz": float(clock[1]), "core_ghz": float(clock[2]), "rows": rows}


def parse_adaptive_prepare(out: str) -> dict[str, Any]:
    size = re.search(r"^(\d+)x(\d+), K = (\d+):", out, re.M)
    rows = [{"threads": int(m[1]), "whole_s": float(m[2]), "crops_s": float(m[3])}
            for m in re.finditer(r"threads\s+(\d+): no crops ([\d.]+), crops ([\d.]+)", out)]
    if size is None or not rows:
        raise RuntimeError(f"adaptive_prepare printed what this record cannot read:\n{out}")
    return {"width": int(size[1]), "height": int(size[2]), "frames": int(size[3]), "rows": rows}


def weight_loop(work: Path) -> dict[str, Any] | None:
    """Ticks per 16 weights of each variant of the C loop, or None without AVX-512."""
    if "avx512f" not in Path("/proc/cpuinfo").read_text():
        return None
    exe = work / "weight_loop"
    _run(["gcc", "-O2", "-mavx512f", "-mfma", str(REPO / "tools/perf/weight_loop.c"), "-o", str(exe)])
    return parse_weight_loop(_run([str(exe)]))


def _example(name: str, *args: str) -> str:
    return _run(["cargo", "run", "--quiet", "--release", "-p", "shiftstack-core", "--example",
                 name, *(["--", *args] if args else [])])


def classroom_stack(work: Path) -> Path:
    stack = work / "classroom-256-K16x4"
    if not (stack / "stack.json").is_file():
        subprocess.run([sys.executable, "-m", "shiftstack", "render", "scenes/classroom/scene.xml",
                        "--frames", "16", "--spp", "4", "--width", "256", "--pixel-filter", "box",
                        "--out", str(stack), "--no-progress"], check=True, cwd=REPO)
    return stack


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("out/kernel-record"))
    ap.add_argument("--stack", type=Path, default=None, help="the real stack of the paths' check")
    ap.add_argument("--json", type=Path, default=None, help="also write the record to FILE")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rec: dict[str, Any] = {"date": time.strftime("%Y-%m-%d")}
    print("weight loop (C)")
    rec["weight_loop"] = weight_loop(args.out)
    print("port timings")
    rec["port_timings"] = parse_port_timings(_example("port_timings"))
    print("per-partner fit")
    shape_cost = _tool("tools/perf/shape_cost.py")
    tsc_ghz = (rec["port_timings"] or {}).get("tsc_ghz") or shape_cost.nominal_hz() / 1e9
    rec["per_partner"] = _tool("tools/perf/fit_per_partner.py").measure(tsc_ghz=tsc_ghz)
    print("shape cost")
    rec["shape_cost"] = shape_cost.measure(tick_hz=tsc_ghz * 1e9)
    print("fast paths against the reference")
    stack = args.stack or classroom_stack(args.out)
    rec["paths"] = _tool("tools/checks/compare_paths.py").compare(str(stack))
    rec["paths"]["stack"] = "classroom, 256 px, K = 16 x 4 spp" if args.stack is None else str(stack)
    print("adaptive preparation")
    rec["adaptive_prepare"] = parse_adaptive_prepare(
        _example("adaptive_prepare", "1920x1080x16", "1", "2"))
    text = json.dumps(rec, indent=1) + "\n"
    print(text)
    if args.json is not None:
        args.json.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
