"""Peak resident memory of one denoise above the stack's own, with and without the K
filtered frames (docs/python-api.md: `keep_frames`), each in its own process:

    .venv/bin/python tools/perf/peak_memory.py [--frames 16] [--size 1024] [--threads 2] [--mode shift]
        [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

_CHILD = """
import resource, sys
from shiftstack import _core
from shiftstack.bench.filter import synthetic_stack
from shiftstack.core.params import validate_params
k, n, th, mode, keep = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4], sys.argv[5] == "1"
st = synthetic_stack(k, n, n)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
_core.denoise(st.color, st.albedo, st.normal, st.depth, st.offsets, threads=th, keep_frames=keep,
              **validate_params(mode=mode))
print(before / 1024, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--mode", default="shift")
    ap.add_argument("--json", type=Path, default=None, help="also write the numbers to FILE")
    args = ap.parse_args()
    rows = []
    for keep in (True, False):
        cmd = [sys.executable, "-c", _CHILD, str(args.frames), str(args.size), str(args.threads),
               args.mode, "1" if keep else "0"]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        stack_mb, peak_mb = (float(v) for v in out.split())
        print(f"mode {args.mode} K={args.frames} {args.size}x{args.size} threads={args.threads} "
              f"keep_frames={keep}: stack {stack_mb:.0f} MB, peak {peak_mb:.0f} MB, "
              f"{peak_mb - stack_mb:.0f} MB above the stack")
        rows.append({"keep_frames": keep, "stack_mb": stack_mb, "peak_mb": peak_mb})
    if args.json is not None:
        data = {"date": time.strftime("%Y-%m-%d"), "mode": args.mode, "frames": args.frames,
                "size": args.size, "threads": args.threads, "rows": rows}
        args.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
