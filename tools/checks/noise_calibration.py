"""How well the frames' spread measures the noise of their mean (docs/adaptive.md, known
weaknesses).

    .venv/bin/python tools/checks/noise_calibration.py STACK_DIR[=REFERENCE.exr]... [--json FILE]

For each stack (its own reference.exr unless one is named): the true squared error of the
plain average against the reference, summed over the image, and two estimates of it, as
ratios (1 is calibrated): the frames' spread, `sum_k (c_k - mean)^2 / (K (K - 1))`, which
mode adaptive uses; and the residual spread of a per-pixel linear fit of the frames'
colours on their offsets (intercept, ox, oy: K - 3 degrees of freedom), which removes what
the sub-pixel offsets themselves make the frames differ by. Also PSNR (sRGB) and FLIP of
the average and of mode adaptive. A cached evaluation's stacks are in
DIR/cache/SCENE/wWIDTH/KK_NN_hammersley, their references beside them. With --json, the
rows also go to FILE, with the day.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python"))

import shiftstack  # noqa: E402
from shiftstack.core import metrics  # noqa: E402
from shiftstack.core.images import tonemap  # noqa: E402
from shiftstack.io.exr import read_rgb  # noqa: E402


def _reference(stack_dir: Path, named: str | None) -> Path:
    if named:
        return Path(named)
    own = stack_dir / "reference.exr"
    if own.is_file():
        return own
    found = sorted(stack_dir.parent.glob("reference_K*.exr"))
    if not found:
        raise SystemExit(f"{stack_dir}: no reference.exr and none beside it; name one (DIR=REF)")
    return found[0]


def calibration(stack: shiftstack.Stack, ref: np.ndarray) -> dict[str, float]:
    c = stack.color.astype(np.float64)
    k = len(c)
    mean = c.mean(axis=0)
    true = float(((mean - ref) ** 2).sum())
    spread = float(((c - mean) ** 2).sum() / (k * (k - 1)))
    out = {"true": true, "spread": spread / true}
    if k > 3 and isinstance(stack.offsets, np.ndarray):
        x = np.column_stack([np.ones(k), stack.offsets])
        residual = np.tensordot(np.eye(k) - x @ np.linalg.pinv(x), c, axes=(1, 0))
        out["offset_fit"] = float((residual ** 2).sum() / (k - 3) / k) / true
    return out


def _name(d: Path) -> str:
    """The scene a stack is of: the folder after an evaluation's cache/, else its parent's."""
    parts = d.resolve().parts
    return parts[parts.index("cache") + 1] if "cache" in parts else d.resolve().parent.name


def main() -> None:
    args = sys.argv[1:]
    target = None
    if "--json" in args:
        i = args.index("--json")
        target, args = Path(args[i + 1]), args[:i] + args[i + 2:]
    if not args:
        raise SystemExit(__doc__)
    print("| stack | K | spread / true | offset fit / true | PSNR average | PSNR adaptive "
          "| FLIP average | FLIP adaptive |")
    print("|---|---|---|---|---|---|---|---|")
    rows = []
    for arg in args:
        d, _, named = arg.partition("=")
        stack = shiftstack.load_stack(d)
        ref = read_rgb(_reference(Path(d), named)).astype(np.float64)
        cal = calibration(stack, ref)
        r = tonemap(ref.astype(np.float32))
        avg, ada = tonemap(stack.average()), shiftstack.denoise(stack).ldr
        fit = f"{cal['offset_fit']:.2f}" if "offset_fit" in cal else "-"
        rows.append({"stack": d, "name": _name(Path(d)), "width": stack.width,
                     "height": stack.height, "frames": stack.frames, **cal})
        print(f"| {d} | {stack.frames} | {cal['spread']:.2f} | {fit} | "
              f"{metrics.psnr(avg, r):.2f} | {metrics.psnr(ada, r):.2f} | "
              f"{metrics.flip(avg, r)[0]:.4f} | {metrics.flip(ada, r)[0]:.4f} |")
    if target is not None:
        target.write_text(json.dumps({"date": time.strftime("%Y-%m-%d"), "rows": rows},
                                     indent=1) + "\n")


if __name__ == "__main__":
    main()
