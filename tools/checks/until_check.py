"""Does `render --until relmse=X` stop where the true error is near X?

    python tools/checks/until_check.py OUT SCENE [SCENE...] [--target X] [--width W]
        [--spp N] [--max-frames M] [--reference-spp R] [--tiles PX] [--json FILE]

Per scene: renders with `--until relmse=X` (box pixel filter, progressive offsets; with
`--tiles PX` the later frames only where the estimate is above X) into OUT/NAME, then a
reference of two independent halves of R / 2 spp over the offsets it used, and prints the
frames, the samples per pixel, the estimated relMSE of the denoised result and its true
relMSE (the unbiased mean((D - R1)(D - R2) w) of the evaluation) against X. The stacks and
references stay in OUT, so a second run only measures. A uniform run also gives the bound
of any allocation of samples to 32-px tiles for its tiles' true errors e_t, (mean of
sqrt(e_t))^2 / mean of e_t. With --json the rows are added to FILE (a rerun of a scene,
target and tiles setting replaces its row), with the day.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import shiftstack
from shiftstack.evaluation.runner import scene_id, unbiased_mse
from shiftstack.io.exr import read_rgb
from shiftstack.render import render_reference
from shiftstack.until import samples_per_pixel


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out")
    ap.add_argument("scenes", nargs="+")
    ap.add_argument("--target", type=float, default=0.002)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--max-frames", type=int, default=64)
    ap.add_argument("--reference-spp", type=int, default=4096)
    ap.add_argument("--tiles", type=int, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    rows = []
    for scene in a.scenes:
        d = Path(a.out) / scene_id(scene)
        cmd = [sys.executable, "-m", "shiftstack", "render", scene, "--out", str(d),
               "--width", str(a.width), "--spp", str(a.spp), "--pixel-filter", "box",
               "--until", f"relmse={a.target}", "--max-frames", str(a.max_frames),
               "--no-progress"] + (["--tiles", str(a.tiles)] if a.tiles else [])
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        stack = shiftstack.load_stack(d)
        points = [f.get("point", f.get("index", 0)) for f in stack.metadata["frames"]]
        k = max(points) + 1  # the offsets the stack used: the first k of the sequence
        halves = []
        for h in (1, 2):
            path = d.parent / f"{d.name}_reference_K{k}_half{h}.exr"
            render_reference(scene, path, frames=k, spp=a.reference_spp // 2,
                             offsets="progressive", width=a.width, seed=1000 * h,
                             pixel_filter="box", progress=False)
            halves.append(read_rgb(path).astype(np.float64))
        r = shiftstack.denoise(stack, error=True)
        weight = 1.0 / (((halves[0] + halves[1]) / 2) ** 2 + 1e-2)
        true = unbiased_mse(r.hdr, halves[0], halves[1], weight)
        stopped = json.loads((d / "stack.json").read_text()).get("stopped")
        spp = samples_per_pixel(d)
        rows.append({"scene": scene_id(scene), "frames": stack.frames, "spp": spp,
                     "tiles": a.tiles,
                     "estimated": r.error.relmse, "true": true, "target": a.target,
                     "stopped": bool(stopped and stopped.get("reached", True)),
                     "reference_relmse": _own(halves, weight)})
        if not a.tiles:
            rows[-1]["bound_32"] = _bound(r.hdr, halves, weight, 32)
        print(f"{scene_id(scene):12s} {stack.frames:3d} frames ({spp:.1f} spp): estimated relMSE "
              f"{r.error.relmse:.5f}, true {true:.5f}, target {a.target:g}, true / target "
              f"{true / a.target:.2f}{'' if rows[-1]['stopped'] else ' (not reached)'}", flush=True)
    name = "until_check_tiles.json" if a.tiles else "until_check.json"
    (Path(a.out) / name).write_text(json.dumps(rows, indent=2) + "\n")
    if a.json is not None:
        data = json.loads(a.json.read_text()) if a.json.is_file() else {"rows": []}
        key = lambda r: (r["scene"], r["target"], r["tiles"])  # noqa: E731
        new = {key(r) for r in rows}
        data["rows"] = [r for r in data["rows"] if key(r) not in new] + rows
        data["date"], data["width"], data["spp_per_frame"] = time.strftime("%Y-%m-%d"), a.width, a.spp
        data["reference_spp"] = a.reference_spp
        a.json.write_text(json.dumps(data, indent=1) + "\n")
    return 0


def _own(halves: list[np.ndarray], weight: np.ndarray) -> float:
    """The reference's own relMSE: a quarter of that between its halves."""
    return float(np.mean((halves[0] - halves[1]) ** 2 * weight) / 4)


def _bound(hdr: np.ndarray, halves: list[np.ndarray], weight: np.ndarray, tile: int) -> float:
    """(mean of sqrt(e_t))^2 / mean of e_t over the tiles' true errors: the share of a
    uniform stack's samples the best allocation to the tiles would need."""
    e = ((hdr - halves[0]) * (hdr - halves[1]) * weight).mean(-1)
    h, w = e.shape
    tiles = [max(float(e[y:y + tile, x:x + tile].mean()), 0.0)
             for y in range(0, h, tile) for x in range(0, w, tile)]
    mean = float(np.mean(tiles))
    return float(np.mean(np.sqrt(tiles)) ** 2 / mean) if mean > 0 else 1.0


if __name__ == "__main__":
    raise SystemExit(main())
