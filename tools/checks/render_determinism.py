"""How reproducible a Mitsuba render is: renders the same frame in separate processes and
counts the colour values that differ (docs/determinism.md).

    .venv/bin/python tools/checks/render_determinism.py [--threads N] [--variant V] [--runs R]
        [--json FILE]

With --json, the run's counts are added to FILE (one entry per variant and thread count, a
rerun replacing its entry), with the day.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

# Three frames of a stack, in order, in one process: what `shiftstack render` does.
_ONE = """
import sys, numpy as np
from shiftstack.render.mitsuba.driver import MitsubaRenderer
from shiftstack.core.stack import make_offsets
threads = int(sys.argv[3]) if sys.argv[3] != "0" else None
r = MitsubaRenderer("cornell", width=64, height=64, variant=sys.argv[2], threads=threads)
offs = make_offsets("hammersley", 6)
np.save(sys.argv[1], np.stack([r.render_frame((offs[k, 0], offs[k, 1]), 4,
                                              r.seeds(0, "frame", k, 4)).color for k in range(3)]))
"""


def main() -> int:
    a = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    a.add_argument("--threads", type=int, default=0, help="Mitsuba threads, 0 = all cores")
    a.add_argument("--variant", default="auto")
    a.add_argument("--runs", type=int, default=3)
    a.add_argument("--json", type=Path, default=None)
    args = a.parse_args()
    with tempfile.TemporaryDirectory() as d:
        imgs = []
        for i in range(args.runs):
            out = Path(d) / f"{i}.npy"
            subprocess.run([sys.executable, "-c", _ONE, str(out), args.variant, str(args.threads)],
                           check=True, capture_output=True)
            imgs.append(np.load(out))
    runs = []
    for i, img in enumerate(imgs[1:], 1):
        diff = img != imgs[0]
        runs.append({"differ": int(diff.sum()), "values": int(img.size),
                     "largest": float(np.abs(img - imgs[0]).max())})
        print(f"run {i + 1} vs run 1: {runs[-1]['differ']} of {img.size} values differ, "
              f"largest difference {runs[-1]['largest']:.3g}")
    if args.json is not None:
        data = json.loads(args.json.read_text()) if args.json.is_file() else {"entries": []}
        entry = {"variant": args.variant, "threads": args.threads, "runs": runs}
        data["entries"] = [e for e in data["entries"]
                           if (e["variant"], e["threads"]) != (args.variant, args.threads)] + [entry]
        data["date"] = time.strftime("%Y-%m-%d")
        args.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
