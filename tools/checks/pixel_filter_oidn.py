"""How a scene's pixel filter changes OIDN's result against mode adaptive
(docs/evaluation.md, "Fairness to OIDN").

    .venv/bin/python tools/checks/pixel_filter_oidn.py scenes/cornell-box/scene.xml|cornell \
        [--out out/pixel-filter] [--width 256] [--frames 4] [--spp 4] [--reference-spp 1024]

Renders the scene twice, as shipped and with its film's reconstruction filter replaced by a
box (`render --pixel-filter box`), each with its own reference over the same offsets, then
scores the plain average, OIDN (high, HDR, albedo + normal) and mode adaptive on both, and
prints the lag-1 correlation of the noise between neighbouring pixels (from two independent
renders' difference). Wide filters splat each sample into several pixels, which correlates
the noise; OIDN is trained on noise that is not.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python"))

import shiftstack  # noqa: E402
from shiftstack.core import metrics  # noqa: E402
from shiftstack.core.images import tonemap  # noqa: E402
from shiftstack.evaluation.methods import Inputs, Skipped, run_method  # noqa: E402
from shiftstack.io.exr import read_rgb  # noqa: E402
from shiftstack.render import render_stack  # noqa: E402


def _lag1(a: np.ndarray, b: np.ndarray) -> float:
    e = (a - b).mean(axis=-1).astype(np.float64)
    e -= e.mean()
    return float((e[:, 1:] * e[:, :-1]).mean() / (e * e).mean())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("scene", help="a Mitsuba XML file or a built-in scene")
    p.add_argument("--out", type=Path, default=ROOT / "out" / "pixel-filter")
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--spp", type=int, default=4)
    p.add_argument("--reference-spp", type=int, default=1024)
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    filters = {"as shipped": "scene", "box filter": "box"}
    print("| filter | noise lag-1 correlation | average FLIP | OIDN FLIP | adaptive FLIP "
          "| average PSNR | OIDN PSNR | adaptive PSNR |")
    print("|---|---|---|---|---|---|---|---|")
    for label, pixel_filter in filters.items():
        tag = label.replace(" ", "-")
        dirs = [a.out / f"{tag}-{seed}" for seed in (0, 1)]
        for seed, d in enumerate(dirs):
            render_stack(a.scene, d, frames=a.frames, spp=a.spp, width=a.width, seed=seed,
                         reference_spp=a.reference_spp if seed == 0 else None,
                         progress=False, log=lambda m: None, pixel_filter=pixel_filter)
        s = shiftstack.load_stack(dirs[0])
        ref = read_rgb(dirs[0] / "reference.exr")
        # The evaluation's own methods (its OIDN call: high, HDR, albedo + normal).
        inp = Inputs(s, s, 3)
        outs = [run_method(m, inp) for m in ("average", "oidn", "adaptive")]
        skipped = [o.reason for o in outs if isinstance(o, Skipped)]
        if skipped:
            raise SystemExit(f"cannot compare: {skipped[0]}")
        avg, oidn, ada = (o.hdr for o in outs)
        lag = _lag1(avg, shiftstack.load_stack(dirs[1]).average())
        r = tonemap(ref)
        flips = [metrics.flip(tonemap(x), r)[0] for x in (avg, oidn, ada)]
        psnrs = [metrics.psnr(tonemap(x), r) for x in (avg, oidn, ada)]
        print(f"| {label} | {lag:.2f} | " + " | ".join(f"{f:.4f}" for f in flips) + " | "
              + " | ".join(f"{v:.2f}" for v in psnrs) + " |")


if __name__ == "__main__":
    main()
