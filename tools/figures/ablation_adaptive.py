"""Ablation of mode "adaptive": each of its ideas turned off in turn, on the stacks that
`shiftstack eval --config full` rendered and cached (run that first).

    .venv/bin/python tools/figures/ablation_adaptive.py out/eval-full [--budget 64] [--frames 16 4]

Runs the numpy reference of the mode (tests/reference.py, tested equal to the Rust core),
so each variant differs from the shipped mode in exactly one switch. Prints a Markdown
table of mean FLIP and PSNR per variant over the cached scenes, and writes it with the
per-scene numbers to DIR/ablation.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "python"))

from shiftstack.core import metrics  # noqa: E402
from shiftstack.core.images import tonemap  # noqa: E402
from shiftstack.evaluation.config import EvalConfig  # noqa: E402
from shiftstack.evaluation.runner import cache_folder  # noqa: E402
from shiftstack.io.exr import read_channels  # noqa: E402
from shiftstack.io.stackdir import load_stack  # noqa: E402

import reference  # noqa: E402

VARIANTS = {
    "adaptive (shipped)": {},
    "no albedo demodulation": {"demodulate": False},
    "asymmetric variance cancellation (ve_p + min(ve_p, ve_q))": {"cancel": "min"},
    "noise-blind colour distance (image-mean variance)": {"noise": "global"},
    "features of one frame, not the frames' mean": {"features": "first"},
    "feature spread ignored": {"feature_variance": False},
    "no per-pixel choice (first candidate everywhere)": {"select": False},
    # Tried and not adopted. Outlier damping darkens scenes lit through rare paths:
    "+ outliers clipped at 4x the other frames' mean": {"pre": "clip"},
    "+ median of 4 group means": {"pre": "median_of_means"},
    # ... and these helped at 48-64 pixels wide (the quick study) but not at 256:
    "+ variance averaged over 3x3 pixels": {"noise": "smoothed", "variance_radius": 1},
    "+ Gaussian spatial falloff, sigma 3.5 px": {"spatial_sigma": 3.5},
    "+ 20% of the average added back": {"post_blend": 0.2},
}


def _luminance(c: np.ndarray) -> np.ndarray:
    return c.mean(axis=-1)


def clip_outliers(c: np.ndarray, t: float = 4.0) -> np.ndarray:
    """Each frame's sample scaled down to at most t times the mean luminance of the other
    frames at that pixel (+ 0.5)."""
    k = c.shape[0]
    lum = _luminance(c)
    others = (lum.sum(axis=0)[None] - lum) / (k - 1)
    cap = t * others + 0.5
    scale = np.where(lum > cap, cap / np.maximum(lum, 1e-12), 1.0)
    return c * scale[..., None]


def median_of_means(c: np.ndarray, groups: int = 4) -> np.ndarray:
    """Frames scaled so that their mean has the luminance of the median of `groups` group
    means where that is lower."""
    g = min(groups, c.shape[0])
    med = np.median(_luminance(np.stack([c[i::g].mean(axis=0) for i in range(g)])), axis=0)
    lum = _luminance(c.mean(axis=0))
    scale = np.where(lum > med, med / np.maximum(lum, 1e-12), 1.0)
    return c * scale[None, ..., None]


PRE = {"clip": clip_outliers, "median_of_means": median_of_means}


def _reference_image(path: Path) -> np.ndarray:
    ch = read_channels(path)
    return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_dir", type=Path)
    ap.add_argument("--budget", type=int, default=64)
    ap.add_argument("--frames", type=int, nargs="+", default=[16, 4])
    ap.add_argument("--width", type=int, default=256)
    ap.add_argument("--pixel-filter", choices=("box", "scene"), default="box",
                    help="the study's pixel filter (its cache folder; default: %(default)s)")
    ap.add_argument("--only", nargs="+", metavar="TEXT",
                    help="run only the variants whose name contains one of these; the rows "
                         "of the others are kept from an earlier DIR/ablation.json")
    args = ap.parse_args()
    variants = {n: kw for n, kw in VARIANTS.items()
                if not args.only or any(t in n for t in args.only)}
    out_json = args.eval_dir / "ablation.json"
    earlier = json.loads(out_json.read_text())["rows"] if args.only and out_json.is_file() else []
    cache = args.eval_dir / "cache"
    if not cache.is_dir():
        print(f"error: {cache} does not exist: run `shiftstack eval --out {args.eval_dir} "
              "--config full` first", file=sys.stderr)
        return 2
    rows = []
    for scene in sorted(p.name for p in cache.iterdir() if p.is_dir()):
        for k in args.frames:
            d = cache / scene / cache_folder(EvalConfig(width=args.width,
                                                        pixel_filter=args.pixel_filter))
            stack_dir = d / f"K{k}_N{args.budget}_hammersley"
            refs = sorted(d.glob(f"reference_K{k}_hammersley_*spp.exr"))
            if not (stack_dir / "stack.json").is_file() or not refs:
                print(f"[{scene}] K={k}: not cached, skipped", file=sys.stderr)
                continue
            st = load_stack(stack_dir)
            ref_hdr = _reference_image(refs[-1])
            ref_ldr = tonemap(ref_hdr)
            avg = st.average()
            todo = {"average": None, **variants} if not args.only else variants
            for name, kw in todo.items():
                if kw is None:
                    hdr = avg
                else:
                    kw = dict(kw)
                    pre = PRE[kw.pop("pre")] if "pre" in kw else None
                    blend = kw.pop("post_blend", 0.0)
                    color = st.color if pre is None else pre(
                        np.nan_to_num(st.color.astype(np.float64), posinf=0.0))
                    hdr = reference.reference_adaptive(color, st.albedo, st.normal, st.depth,
                                                       **kw)["hdr"]
                    hdr = (1 - blend) * hdr + blend * avg
                ldr = np.clip(tonemap(hdr.astype(np.float32)), 0, 1)
                # mean radiance against the reference's: what a filter loses or adds
                row = {"scene": scene, "frames": k, "variant": name,
                       "flip": metrics.flip(ldr, ref_ldr)[0], "psnr": metrics.psnr(ldr, ref_ldr),
                       "mean": float(np.mean(hdr)), "reference_mean": float(np.mean(ref_hdr))}
                rows.append(row)
                print(f"[{scene}] K={k} {name}: FLIP {row['flip']:.4f} PSNR {row['psnr']:.2f} "
                      f"mean {row['mean']:.4f} (reference {row['reference_mean']:.4f})",
                      file=sys.stderr, flush=True)
    fresh = {(r["scene"], r["frames"], r["variant"]) for r in rows}
    rows = [r for r in earlier if (r["scene"], r["frames"], r["variant"]) not in fresh] + rows
    lines = [f"| variant (N = {args.budget}) | " + " | ".join(
        f"K = {k}: mean FLIP / PSNR" for k in args.frames) + " |",
             "|---|" + "---|" * len(args.frames)]
    for name in ["average", *VARIANTS]:
        cells = []
        for k in args.frames:
            sel = [r for r in rows if r["variant"] == name and r["frames"] == k]
            cells.append(f"{np.mean([r['flip'] for r in sel]):.4f} / "
                         f"{np.mean([r['psnr'] for r in sel]):.2f}" if sel else "-")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    table = "\n".join(lines)
    print(table)
    out_json.write_text(json.dumps({"rows": rows, "table": table},
                                                            indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
