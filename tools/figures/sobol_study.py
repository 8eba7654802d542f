"""Hammersley against per-pixel Sobol offsets on thin structures (docs/offsets.md).

    .venv/bin/python tools/figures/sobol_study.py --out out/sobol-study \
        [--scenes grille scenes/classroom/scene.xml] [--width 256] [--frames 16] [--spp 4] \
        [--reference-spp 1024] [--seeds 4] [--cost]

Stacks of K frames of N/K spp, each scored against its own reference rendered over the same
offsets (so that the comparison measures the filter, not the offsets), `--seeds` stacks
per kind of offsets (the same seeds for both: paired differences), one reference each:

- `hammersley`: `shiftstack render --offsets hammersley` (one camera shift per frame, the
  scene's pixel filter);
- `sobol`: `shiftstack render --offsets sobol` (per-pixel Owen-scrambled Sobol offsets,
  which record each sample in its own pixel: a box pixel filter);
- `hammersley-box` (first seed only; `--no-control` skips it): the Hammersley offsets
  through the per-pixel sensor (every pixel of a frame at the frame's offset, box filter):
  the control that differs from `sobol` in the offsets alone (where the scene's own filter
  is a box, it is the camera shift's image).

Each is denoised by the plain average, mode shift (the paper's filter, whose weakness the
offsets address) and mode adaptive. FLIP, PSNR and relMSE are taken over the image and over
its "thin" pixels: those whose Hammersley frames see different surfaces (depth spread above
z_max), where a shared shift hides or reveals a thin object in every pixel at once. Writes
DIR/results.json, DIR/sobol_study.png (crops of the densest thin region) and prints a
Markdown table. `--cost` also times a frame with shared and with per-pixel offsets in each
Mitsuba variant present.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "python"))

import shiftstack  # noqa: E402
from shiftstack.core import metrics  # noqa: E402
from shiftstack.core.images import tonemap  # noqa: E402
from shiftstack.io.exr import read_channels, write_rgb  # noqa: E402
from shiftstack.render import render_stack  # noqa: E402
from shiftstack.render.base import reference_spp_split, render_seed  # noqa: E402
from shiftstack.render.mitsuba.driver import MitsubaRenderer  # noqa: E402

ARMS = ("hammersley", "sobol", "hammersley-box")
METHODS = ("average", "shift", "adaptive")
Z_MAX = 0.1


def _rgb(path: Path) -> np.ndarray:
    ch = read_channels(path)
    return np.stack([ch["R"], ch["G"], ch["B"]], -1)


def _box_control(scene: str, out: Path, a: argparse.Namespace) -> None:
    """The Hammersley offsets through the per-pixel sensor, frames and reference."""
    if (out / "stack.json").is_file() and (out / "reference.exr").is_file():
        return
    r = MitsubaRenderer(scene, width=a.width)
    offs = shiftstack.hammersley(a.frames)
    at = [np.broadcast_to(np.asarray(o, np.float32), (r.height, r.width, 2)).copy() for o in offs]
    frames, meta = [], []
    for k in range(a.frames):
        t = time.perf_counter()
        frames.append(r.render_frame(at[k], a.spp, r.seeds(a.seed, "frame", k, a.spp)))
        meta.append({"spp": a.spp, "seconds": round(time.perf_counter() - t, 3)})
        print(f"  {out.name}: frame {k + 1}/{a.frames}", file=sys.stderr)
    stack = shiftstack.Stack(*(np.stack([getattr(f, b) for f in frames])
                               for b in ("color", "albedo", "normal", "depth")), offs,
                             metadata={"frames": meta})
    acc = np.zeros((r.height, r.width, 3))
    for k, n in enumerate(reference_spp_split(a.reference_spp, a.frames)):
        if n:
            acc += n * r.render_color(at[k], n, r.seeds(a.seed, "reference", k, n))
    out.mkdir(parents=True, exist_ok=True)
    write_rgb(out / "reference.exr", (acc / a.reference_spp).astype(np.float32))
    shiftstack.save_stack(stack, out)


def _stacks(scene: str, sid: str, a: argparse.Namespace) -> dict[str, list[Path]]:
    """Each arm's stack folders, one per seed; the first holds the arm's reference."""
    dirs: dict[str, list[Path]] = {}
    for arm in ARMS if a.control else ARMS[:2]:
        dirs[arm] = []
        for i in range(1 if arm == "hammersley-box" else a.seeds):
            d = (a.out / "cache"
                 / f"{sid}_w{a.width}_K{a.frames}x{a.spp}_ref{a.reference_spp}_{arm}_s{a.seed + i}")
            print(f"[{sid}] {arm} seed {a.seed + i}", file=sys.stderr)
            if arm == "hammersley-box":
                _box_control(scene, d, a)
            else:
                render_stack(scene, d, frames=a.frames, spp=a.spp, offsets=arm, width=a.width,
                             seed=a.seed + i, reference_spp=a.reference_spp if i == 0 else None,
                             progress=False, log=lambda m: None)
            dirs[arm].append(d)
    return dirs


def _thin_mask(stack: shiftstack.Stack) -> np.ndarray:
    """Pixels whose frames see different surfaces: normalised depth spread above z_max."""
    d = stack.depth.astype(np.float64)
    hit = np.isfinite(d) & (d > 0)
    z = np.where(hit, d / d[hit].max(), 1.0 + Z_MAX)
    return (z.max(0) - z.min(0)) > Z_MAX


def _scores(hdr: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> dict[str, float]:
    ldr, rldr = tonemap(hdr), tonemap(ref)
    f, fmap = metrics.flip(ldr, rldr)
    rel = np.mean(((hdr - ref) ** 2) / (ref**2 + 1e-2), axis=-1)
    return {"flip": f, "psnr": metrics.psnr(ldr, rldr), "relmse": metrics.relmse(hdr, ref),
            "flip_thin": float(fmap[mask].mean()) if mask.any() else float("nan"),
            "relmse_thin": float(rel[mask].mean()) if mask.any() else float("nan")}


def _densest(mask: np.ndarray, side: int) -> tuple[int, int]:
    """Top-left corner of the side x side window holding the most thin pixels."""
    h, w = mask.shape
    side = min(side, h, w)
    c = np.pad(mask.astype(np.int64).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    s = c[side:, side:] - c[:-side, side:] - c[side:, :-side] + c[:-side, :-side]
    y, x = np.unravel_index(int(np.argmax(s)), s.shape)
    return int(y), int(x)


def _denoised(d: Path) -> tuple[dict[str, np.ndarray], list[float]]:
    s = shiftstack.load_stack(d)
    secs = [float(f["seconds"]) for f in s.metadata.get("frames", []) if f.get("seconds")]
    return ({"average": s.average(), "shift": shiftstack.denoise(s, mode="shift", radius=3).hdr,
             "adaptive": shiftstack.denoise(s).hdr}, secs)


def _study_scene(scene: str, a: argparse.Namespace) -> dict[str, Any]:
    sid = Path(scene).parent.name if scene.endswith(".xml") else scene
    dirs = _stacks(scene, sid, a)
    mask = _thin_mask(shiftstack.load_stack(dirs["hammersley"][0]))
    refs = {arm: _rgb(ds[0] / "reference.exr") for arm, ds in dirs.items()}
    out: dict[str, Any] = {"scene": sid, "thin_fraction": float(mask.mean()), "arms": {},
                           "reference_relmse_hammersley_vs_sobol":
                               metrics.relmse(refs["sobol"], refs["hammersley"])}
    images: dict[str, Any] = {}
    per_seed: dict[str, list[dict[str, dict[str, float]]]] = {}
    for arm, ds in dirs.items():
        per_seed[arm], secs = [], []
        for i, d in enumerate(ds):
            res, t = _denoised(d)
            secs += t
            per_seed[arm].append({m: _scores(img, refs[arm], mask) for m, img in res.items()})
            if i == 0:
                images[arm] = (refs[arm], res)
        out["arms"][arm] = {
            "seconds_per_frame": float(np.median(secs)) if secs else None,
            **{m: {k: float(np.mean([r[m][k] for r in per_seed[arm]])) for k in per_seed[arm][0][m]}
               for m in METHODS}}
    # Paired over seeds: sobol minus hammersley, mean and standard error.
    out["sobol_minus_hammersley"] = {
        m: {k: _mean_se([s[m][k] - h[m][k] for s, h in zip(per_seed["sobol"], per_seed["hammersley"])])
            for k in per_seed["sobol"][0][m]} for m in METHODS}
    at = dict(c.split("=") for c in a.crop_at)
    out["crop"] = (tuple(int(v) for v in at[sid].split(",")) if sid in at
                   else _densest(mask, a.crop))
    out["images"] = images
    return out


def _mean_se(v: list[float]) -> dict[str, float]:
    x = np.asarray(v, np.float64)
    return {"mean": float(x.mean()),
            "se": float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else float("nan")}


def _figure(results: list[dict[str, Any]], path: Path, side: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = [("hammersley", None), ("hammersley", "shift"), ("sobol", "shift"),
            ("hammersley", "adaptive"), ("sobol", "adaptive")]
    fig, axes = plt.subplots(len(results), len(cols), figsize=(3 * len(cols), 3.4 * len(results)),
                             squeeze=False, constrained_layout=True)
    for row, r in zip(axes, results):
        y, x = r["crop"]
        for ax, (arm, method) in zip(row, cols):
            ref, res = r["images"][arm]
            img = ref if method is None else res[method]
            crop = tonemap(img)[y:y + side, x:x + side]
            ax.imshow(np.clip(crop, 0, 1), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            if method is None:
                ax.set_title(f"{r['scene']}: reference", fontsize=9)
            else:
                sc = r["arms"][arm][method]
                ax.set_title(f"{arm} {method}\nimage FLIP {sc['flip']:.4f}, thin "
                             f"{sc['flip_thin']:.4f}", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _filter_cost() -> dict[str, float]:
    """Mode shift (K = 16, r = 3, 256 x 256, random colours) with the Hammersley offsets
    against per-pixel Sobol offsets, alternating, median of 7."""
    rng = np.random.default_rng(0)
    k, n = 16, 256
    color = rng.random((k, n, n, 3), np.float32)
    albedo = np.full_like(color, 0.5)
    normal = np.zeros_like(color)
    normal[..., 2] = 1.0
    depth = np.ones((k, n, n), np.float32)
    stacks = {name: shiftstack.Stack(color, albedo, normal, depth, offs) for name, offs in
              (("shared", shiftstack.hammersley(k)), ("per_pixel", shiftstack.make_offsets("sobol", k)))}
    times: dict[str, list[float]] = {name: [] for name in stacks}
    for _ in range(7):
        for name, st in stacks.items():
            t = time.perf_counter()
            shiftstack.denoise(st, mode="shift", radius=3, keep_frames=False)
            times[name].append(time.perf_counter() - t)
    best = {name: float(np.median(v)) for name, v in times.items()}
    return {**best, "ratio": best["per_pixel"] / best["shared"]}


def _cost(a: argparse.Namespace) -> dict[str, Any]:
    """Seconds per frame (cornell, 64x64, 16 spp, AOVs), shared against per-pixel offsets,
    in each variant; and the filter's cost (`_filter_cost`)."""
    from shiftstack.render.mitsuba.variant import find_llvm

    out: dict[str, Any] = {"filter_shift_K16_r3_256": _filter_cost()}
    for variant in ("scalar_rgb", "llvm_ad_rgb"):
        if variant == "llvm_ad_rgb" and find_llvm() is None:
            continue
        r = MitsubaRenderer("cornell", width=64, variant=variant)
        pix = np.full((r.height, r.width, 2), 0.25, np.float32)
        times: dict[str, list[float]] = {"shared": [], "per_pixel": []}
        for rep in range(4):
            for kind, off in (("shared", (0.25, 0.25)), ("per_pixel", pix)):
                t = time.perf_counter()
                r.render_frame(off, 16, [render_seed(0, "cost", rep)])
                if rep:  # the first is the variant's warm-up (JIT compilation)
                    times[kind].append(time.perf_counter() - t)
        best = {k: min(v) for k, v in times.items()}
        out[variant] = {**best, "ratio": best["per_pixel"] / best["shared"],
                        "us_per_sample_extra": 1e6 * (best["per_pixel"] - best["shared"])
                        / (64 * 64 * 16)}
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=ROOT / "out" / "sobol-study")
    p.add_argument("--scenes", nargs="+",
                   default=["grille", str(ROOT / "scenes" / "classroom" / "scene.xml")])
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--frames", type=int, default=16)
    p.add_argument("--spp", type=int, default=4)
    p.add_argument("--reference-spp", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--seeds", type=int, default=4, help="stacks per kind of offsets")
    p.add_argument("--crop", type=int, default=48, help="side of the figure's crops")
    p.add_argument("--crop-at", nargs="*", default=["classroom=96,112"],
                   help="SCENE=Y,X: a crop's top-left corner (default for others: the "
                        "window with the most thin pixels); classroom's chair legs by default")
    p.add_argument("--cost", action="store_true")
    p.add_argument("--no-control", dest="control", action="store_false",
                   help="skip the hammersley-box control")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    results = [_study_scene(s, a) for s in a.scenes]
    _figure(results, a.out / "sobol_study.png", a.crop)
    summary: dict[str, Any] = {
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in vars(a).items()},
        "scenes": [{k: v for k, v in r.items() if k != "images"} for r in results]}
    if a.cost:
        summary["cost"] = _cost(a)
    (a.out / "results.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("| scene | offsets | method | FLIP | FLIP thin | PSNR | relMSE | relMSE thin |")
    print("|---|---|---|---|---|---|---|---|")
    for r in summary["scenes"]:
        for arm in r["arms"]:
            for m in METHODS:
                sc = r["arms"][arm][m]
                print(f"| {r['scene']} | {arm} | {m} | {sc['flip']:.4f} | {sc['flip_thin']:.4f} "
                      f"| {sc['psnr']:.2f} | {sc['relmse']:.5f} | {sc['relmse_thin']:.5f} |")
        print(f"| {r['scene']} | thin pixels | {100 * r['thin_fraction']:.1f}% | | | | | |")
    print("\nSobol minus Hammersley, mean +- standard error over the seeds:\n")
    print("| scene | method | FLIP | FLIP thin | PSNR | relMSE thin |")
    print("|---|---|---|---|---|---|")
    for r in summary["scenes"]:
        for m in METHODS:
            d = r["sobol_minus_hammersley"][m]
            cell = [f"{d[k]['mean']:+.4f} +- {d[k]['se']:.4f}"
                    for k in ("flip", "flip_thin", "psnr", "relmse_thin")]
            print(f"| {r['scene']} | {m} | " + " | ".join(cell) + " |")
    if "cost" in summary:
        print(json.dumps(summary["cost"], indent=2))


if __name__ == "__main__":
    main()
