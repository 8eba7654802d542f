"""Ablations of mode ensemble (docs/ensemble.md, "Choices and their ablation") on the cells
of an evaluation's cache: each variant's FLIP, PSNR and relMSE against the study's reference.

    .venv/bin/python tools/figures/ablation_ensemble.py out/full-ens [--cells K16_N64] [--json FILE]

DIR is an evaluation's folder whose cache/ holds the stacks and references (`shiftstack
eval`).

The members (average, adaptive, NFOR, OIDN on the whole stack and on its halves) are run once
per cell and kept in DIR/ablation/ (an .npz per cell). Variants: the core as shipped; its
window's sigma; the pixel's own residuals kept in its window; every pixel's residuals
counted alike (not relative to its radiance); the window weighted by albedo and normal
distances as well (the paper's guide); the paper's scheme (each pixel solved alone, then
the weights smoothed by a cross-bilateral filter); and each member left out.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from shiftstack import _core, load_stack
from shiftstack.core import metrics
from shiftstack.core.error import halves
from shiftstack.core.images import tonemap
from shiftstack.core.members import DEFAULT_MEMBERS, Settings, run_member
from shiftstack.io.exr import read_rgb

SIGMA = 12.0


def members(stack_dir: Path, cache: Path) -> dict[str, np.ndarray]:
    if cache.is_file():
        return dict(np.load(cache))
    st = load_stack(stack_dir)
    a, b = halves(st.offsets)
    parts = {"": st, "A": st.subset(list(a)), "B": st.subset(list(b))}
    out = {f"{m}{p}": run_member(m, s, Settings()) for m in DEFAULT_MEMBERS for p, s in parts.items()}
    out["albedo"] = st.albedo.mean(0)
    out["normal"] = np.nan_to_num(st.normal.mean(0))
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **out)
    return out


def core(d: dict[str, np.ndarray], names: list[str], sigma: float = SIGMA) -> np.ndarray:
    st = lambda suf: np.ascontiguousarray(np.stack([d[m + suf] for m in names]), np.float32)  # noqa: E731
    img, _ = _core.ensemble(st("A"), st("B"), st(""), np.ascontiguousarray(d["averageA"]),
                            np.ascontiguousarray(d["averageB"]), sigma=sigma, ridge=1e-3)
    return img


def _simplex(hm: np.ndarray, f: np.ndarray, ridge: float = 1e-3) -> np.ndarray:
    """Every pixel's simplex solve, (P, n, n) and (P, n), by every support (as the core)."""
    p, n, _ = hm.shape
    hm = hm + (ridge * np.trace(hm, axis1=1, axis2=2) / n)[:, None, None] * np.eye(n) + 1e-300 * np.eye(n)
    best, w_best = np.full(p, np.inf), np.full((p, n), 1.0 / n)
    for r in range(1, n + 1):
        for s in itertools.combinations(range(n), r):
            s = list(s)
            kkt = np.zeros((p, r + 1, r + 1))
            kkt[:, :r, :r] = hm[:, s][:, :, s]
            kkt[:, :r, r] = kkt[:, r, :r] = 1
            rhs = np.concatenate([f[:, s], np.ones((p, 1))], 1)
            sol = np.linalg.solve(kkt, rhs[..., None])[..., 0]
            w = np.zeros((p, n))
            w[:, s] = sol[:, :r]
            obj = np.einsum("pi,pij,pj->p", w, hm, w) - 2 * np.einsum("pi,pi->p", f, w)
            take = (sol[:, :r] >= -1e-12).all(1) & (obj < best)
            best[take], w_best[take] = obj[take], w[take]
    w_best = np.maximum(w_best, 0)
    return w_best / w_best.sum(1, keepdims=True)


def residual_scale(whole: np.ndarray) -> np.ndarray:
    """As the core: a residual's weight 1 / (L^2 + 0.01), L the members' median luminance
    (whole: (H, W, 3, M)) smoothed by a normalised 2 px Gaussian."""
    lum = np.median(whole, -1).mean(-1)
    lum = (gaussian_filter(lum, 2.0, mode="constant", truncate=2.5)
           / gaussian_filter(np.ones_like(lum), 2.0, mode="constant", truncate=2.5))
    return 1.0 / (lum ** 2 + 1e-2)


def _pieces(d, names, relative=True):
    a = np.stack([d[m + "A"] for m in names], -1).astype(np.float64).clip(0)
    b = np.stack([d[m + "B"] for m in names], -1).astype(np.float64).clip(0)
    whole = np.stack([d[m] for m in names], -1).astype(np.float64).clip(0)
    ya, yb = d["averageA"].astype(np.float64), d["averageB"].astype(np.float64)
    s = residual_scale(whole) if relative else np.ones(ya.shape[:2])
    hm = (np.einsum("hwci,hwcj->hwij", a, a) + np.einsum("hwci,hwcj->hwij", b, b)) * s[..., None, None]
    f = (np.einsum("hwci,hwc->hwi", a, yb) + np.einsum("hwci,hwc->hwi", b, ya)) * s[..., None]
    return hm, f, whole


def _gauss(x: np.ndarray, sigma: float) -> np.ndarray:
    return gaussian_filter(x, sigma, mode="constant", truncate=2.5)


def numpy_variant(d, names, *, relative=True, keep_centre=False, guide=False):
    hm, f, whole = _pieces(d, names, relative)
    h, w, n = f.shape
    x = np.concatenate([hm.reshape(h, w, n * n), f], -1)
    if guide:
        xs = _bilateral(x, d["albedo"], d["normal"], radius=int(2.5 * SIGMA), sigma=SIGMA,
                        sa=0.1, sn=0.3, skip_centre=not keep_centre)
    else:
        xs = np.stack([_gauss(x[..., i], SIGMA) for i in range(x.shape[-1])], -1)
        if not keep_centre:
            g0 = _gauss(np.pad(np.ones((1, 1)), int(2.5 * SIGMA) + 1), SIGMA).max()
            xs = xs - g0 * x
    wts = _simplex(xs[..., :n * n].reshape(-1, n, n), xs[..., n * n:].reshape(-1, n)).reshape(h, w, n)
    return np.einsum("hwci,hwi->hwc", whole, wts)


def _bilateral(x, albedo, normal, radius, sigma, sa, sn, skip_centre):
    h, w = x.shape[:2]
    acc = np.zeros_like(x)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if skip_centre and dx == 0 and dy == 0:
                continue
            y0, y1, x0, x1 = max(0, -dy), min(h, h - dy), max(0, -dx), min(w, w - dx)
            p = (slice(y0, y1), slice(x0, x1))
            q = (slice(y0 + dy, y1 + dy), slice(x0 + dx, x1 + dx))
            e = (dx * dx + dy * dy) / (2 * sigma ** 2)
            e = e + ((albedo[p] - albedo[q]) ** 2).sum(-1) / (2 * sa ** 2)
            e = e + ((normal[p] - normal[q]) ** 2).sum(-1) / (2 * sn ** 2)
            acc[p] += np.exp(-e)[..., None] * x[q]
    return acc


def papers_scheme(d, names):
    """Each pixel and channel solved alone, the weight maps smoothed by the cross-bilateral
    filter of the paper's code (radius 7, spatial 3, normal 0.15 and albedo 0.25 as
    variances), then each pixel's weights renormalised."""
    a = np.stack([d[m + "A"] for m in names], -1).astype(np.float64).clip(0)
    b = np.stack([d[m + "B"] for m in names], -1).astype(np.float64).clip(0)
    whole = np.stack([d[m] for m in names], -1).astype(np.float64).clip(0)
    ya, yb = d["averageA"].astype(np.float64), d["averageB"].astype(np.float64)
    h, w, _, n = a.shape
    hm = np.einsum("hwci,hwcj->hwcij", a, a) + np.einsum("hwci,hwcj->hwcij", b, b)
    f = np.einsum("hwci,hwc->hwci", a, yb) + np.einsum("hwci,hwc->hwci", b, ya)
    wts = _simplex(hm.reshape(-1, n, n), f.reshape(-1, n)).reshape(h, w, 3, n)
    nrm = d["normal"]
    nrm = np.clip((nrm - nrm.mean((0, 1))) / np.maximum(nrm.std((0, 1)), 1e-3), -3, 3)
    sm = _bilateral(wts.reshape(h, w, 3 * n), d["albedo"], nrm, radius=7, sigma=3.0,
                    sa=np.sqrt(0.25), sn=np.sqrt(0.15), skip_centre=False).reshape(h, w, 3, n)
    sm = sm / np.maximum(sm.sum(-1, keepdims=True), 1e-12)
    return np.einsum("hwci,hwci->hwc", whole, sm)


def score(hdr: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    ldr, rl = tonemap(np.asarray(hdr, np.float32)), tonemap(ref)
    return {"flip": round(metrics.flip(ldr, rl)[0], 5), "psnr": round(metrics.psnr(ldr, rl), 3),
            "relmse": round(metrics.relmse(hdr, ref), 6)}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path)
    ap.add_argument("--cells", default="K16_N64", help="comma-separated K{k}_N{n} (default: %(default)s)")
    ap.add_argument("--width", type=int, default=256, help="the study's width (default: %(default)s)")
    ap.add_argument("--scenes", default=None, help="comma-separated (default: every cached one)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    width = a.width
    scenes = (a.scenes.split(",") if a.scenes else
              sorted(p.name for p in (a.study / "cache").iterdir() if p.is_dir()))
    rows = []
    for scene in scenes:
        for cell in a.cells.split(","):
            k = cell.split("_")[0][1:]
            folder = a.study / "cache" / scene / f"w{width}-box"
            refs = sorted(folder.glob(f"reference_K{k}_hammersley_*spp.exr"))
            if not refs or not (folder / f"{cell}_hammersley").is_dir():
                continue
            d = members(folder / f"{cell}_hammersley", a.study / "ablation" / f"{scene}_{cell}.npz")
            ref = read_rgb(refs[0])
            names = list(DEFAULT_MEMBERS)
            variants = {m: d[m] for m in names}
            variants["ensemble"] = core(d, names)
            for s in (4.0, 8.0, 16.0):
                variants[f"sigma {s:g}"] = core(d, names, s)
            variants["own residuals kept"] = numpy_variant(d, names, keep_centre=True)
            variants["not relative"] = numpy_variant(d, names, relative=False)
            variants["albedo/normal window"] = numpy_variant(d, names, guide=True)
            variants["paper's scheme"] = papers_scheme(d, names)
            for m in names:
                variants[f"without {m}"] = core(d, [x for x in names if x != m])
            for name, img in variants.items():
                row = {"scene": scene, "cell": cell, "variant": name, **score(img, ref)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    if a.json:
        a.json.write_text(json.dumps({"width": width, "cells": a.cells, "rows": rows},
                                     indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
