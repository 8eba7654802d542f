"""The adaptive-mode figure of docs/adaptive.md: the evaluation's enlarged crops (where the methods
differ most) of average, OIDN, shift, adaptive and the reference, one row per scene.

    .venv/bin/python tools/figures/figure_adaptive.py out/eval-full docs/adaptive.png \
        [--scenes grille staircase2 veach-bidir] [--frames 16] [--budget 64]

Run `shiftstack eval --out out/eval-full --config full` first.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from PIL import Image, ImageDraw

COLUMNS = ["average", "oidn", "shift", "adaptive", "reference"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_dir", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--scenes", nargs="+", default=["grille", "staircase2", "veach-bidir"])
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--budget", type=int, default=64)
    ap.add_argument("--tile", type=int, default=192)
    args = ap.parse_args()
    label_h, tile = 18, args.tile
    sheet = Image.new("RGB", (tile * len(COLUMNS), (tile + label_h) * len(args.scenes)), "white")
    draw = ImageDraw.Draw(sheet)
    for row, scene in enumerate(args.scenes):
        d = args.eval_dir / "images" / scene / f"K{args.frames}" / f"N{args.budget}"
        for col, name in enumerate(COLUMNS):
            path = d / f"crop.{name}.png"
            if not path.is_file():
                print(f"error: {path} is missing: run the full evaluation first", file=sys.stderr)
                return 2
            im = Image.open(path).convert("RGB").resize((tile, tile), Image.NEAREST)
            y = row * (tile + label_h)
            sheet.paste(im, (col * tile, y + label_h))
            draw.text((col * tile + 4, y + 3), f"{scene}: {name}", fill="black")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp.png")
    sheet.save(tmp)
    tmp.replace(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
