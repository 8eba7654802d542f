"""A numpy probe of the statistical filter (Sakai et al., "A Statistical Approach to Monte
Carlo Denoising", 2024) on a stack's frames, to measure whether it can pay before it is
built in the core.

Per pixel and channel, the frames' values after Box-Cox (lambda 0.5): mean, variance and
third central moment, the mean shifted by Johnson's skewness correction; a neighbour q is
kept where (m_p - m_q)^2 <= t^2 (s_p^2 + s_q^2) / n in every channel, t the two-sided
Student-t quantile at `alpha` for 2n - 2 degrees of freedom; kept neighbours weighted by a
spatial Gaussian and albedo and normal Gaussians, the pixel itself by 1; the output the
weighted mean of the untransformed pixel means.

    .venv/bin/python tools/research/statistical_filter.py alone STACK REF [--alpha A] [--radius R] [--sigma S]
    .venv/bin/python tools/research/statistical_filter.py member STUDY CELLS SCENES
    .venv/bin/python tools/research/statistical_filter.py oracle STUDY SCENES

`alone`: the filter's FLIP, relMSE and PSNR against REF. `member`: on an evaluation's cached
cells, the ensemble with and without the filter as a sixth member (run on each half and on
the whole). `oracle`: the same filter form with the test replaced by the reference (a
neighbour kept where its true value is within a relative tolerance of the pixel's), what a
perfect test would reach.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from scipy.stats import t as student_t

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "figures"))
from ablation_ensemble import core, members  # noqa: E402

import shiftstack  # noqa: E402
from shiftstack.core import metrics  # noqa: E402
from shiftstack.core.error import halves  # noqa: E402
from shiftstack.core.images import tonemap  # noqa: E402
from shiftstack.core.members import DEFAULT_MEMBERS  # noqa: E402
from shiftstack.io.exr import read_rgb  # noqa: E402


def boxcox(x: np.ndarray, lam: float) -> np.ndarray:
    x = np.maximum(x, 0.0)
    return np.log(x + 1e-8) if lam == 0 else (x ** lam - 1.0) / lam


def moments(frames: np.ndarray, lam: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Per pixel and channel: the skewness-corrected mean and the variance of the
    transformed frame values, and their count."""
    t = boxcox(frames.astype(np.float64), lam)
    n = t.shape[0]
    mean = t.mean(0)
    d = t - mean
    s2 = (d * d).sum(0) / (n - 1)
    m3 = (d * d * d).sum(0)
    with np.errstate(divide="ignore", invalid="ignore"):
        corrected = np.where(s2 > 1e-12, mean + (m3 / n) / (6.0 * s2 * n), mean)
    return corrected, s2, n


def shifted(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """a[y + dy, x + dx], edges replicated."""
    h, w = a.shape[:2]
    return a[np.clip(np.arange(h) + dy, 0, h - 1)][:, np.clip(np.arange(w) + dx, 0, w - 1)]


def _window(film: np.ndarray, albedo: np.ndarray, normal: np.ndarray, keep_of, radius: int,
            sigma: float, sa: float = 0.02, sn: float = 0.1) -> np.ndarray:
    num, den = film.astype(np.float64).copy(), np.ones(film.shape[:2])
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            if (dy, dx) == (0, 0) or dy * dy + dx * dx > radius * radius:
                continue
            e = (-(dx * dx + dy * dy) / (2 * sigma ** 2)
                 - ((albedo - shifted(albedo, dy, dx)) ** 2).sum(-1) / (2 * sa ** 2)
                 - ((normal - shifted(normal, dy, dx)) ** 2).sum(-1) / (2 * sn ** 2))
            w = np.exp(e) * keep_of(dy, dx)
            num += w[..., None] * shifted(film, dy, dx)
            den += w
    return (num / den[..., None]).astype(np.float32)


def statistical(stack: shiftstack.Stack, alpha: float = 0.05, lam: float = 0.5,
                radius: int = 8, sigma: float = 4.0) -> np.ndarray:
    mc, s2, n = moments(stack.color, lam)
    tq = student_t.ppf(1.0 - alpha / 2.0, 2 * n - 2)
    crit = tq * tq * s2 / n
    keep = lambda dy, dx: ((mc - shifted(mc, dy, dx)) ** 2 <= crit + shifted(crit, dy, dx)).all(-1)  # noqa: E731
    return _window(stack.average(), stack.albedo.mean(0), np.nan_to_num(stack.normal.mean(0)),
                   keep, radius, sigma)


def oracle(stack: shiftstack.Stack, ref: np.ndarray, tol: float, radius: int,
           sigma: float) -> np.ndarray:
    r = ref.astype(np.float64)
    keep = lambda dy, dx: (np.abs(r - shifted(r, dy, dx)) <= tol * (np.abs(r) + 0.01)).all(-1)  # noqa: E731
    return _window(stack.average(), stack.albedo.mean(0), np.nan_to_num(stack.normal.mean(0)),
                   keep, radius, sigma)


def score(img: np.ndarray, ref: np.ndarray) -> dict[str, float]:
    f, _ = metrics.flip(tonemap(img), tonemap(ref))
    return {"flip": round(float(f), 5), "relmse": round(float(metrics.relmse(img, ref)), 6),
            "psnr": round(float(metrics.psnr(tonemap(img), tonemap(ref))), 3)}


def _cell(study: Path, scene: str, cell: str) -> tuple[Path, np.ndarray]:
    folder = study / "cache" / scene / "w256-box"
    k = cell.split("_")[0][1:]
    refs = sorted(folder.glob(f"reference_K{k}_hammersley_*spp.exr"))
    return folder / f"{cell}_hammersley", read_rgb(refs[0])


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="what", required=True)
    a1 = sub.add_parser("alone")
    a1.add_argument("stack")
    a1.add_argument("ref")
    a1.add_argument("--alpha", type=float, default=0.05)
    a1.add_argument("--radius", type=int, default=8)
    a1.add_argument("--sigma", type=float, default=4.0)
    a2 = sub.add_parser("member")
    a3 = sub.add_parser("oracle")
    for p in (a2, a3):
        p.add_argument("study", type=Path)
    a2.add_argument("cells")
    for p in (a2, a3):
        p.add_argument("scenes")
    a = ap.parse_args(argv)
    if a.what == "alone":
        st, ref = shiftstack.load_stack(a.stack), read_rgb(a.ref)
        print(json.dumps(score(statistical(st, a.alpha, radius=a.radius, sigma=a.sigma), ref)))
        return 0
    names = list(DEFAULT_MEMBERS)
    for scene in a.scenes.split(","):
        for cell in (a.cells.split(",") if a.what == "member" else ["K16_N64"]):
            path, ref = _cell(a.study, scene, cell)
            st = shiftstack.load_stack(path)
            if a.what == "oracle":
                for tol in (0.02, 0.05, 0.1):
                    for radius, sigma in ((8, 4.0), (16, 8.0)):
                        row = {"scene": scene, "cell": cell, "tol": tol, "radius": radius,
                               **score(oracle(st, ref, tol, radius, sigma), ref)}
                        print(json.dumps(row), flush=True)
                continue
            d = members(path, a.study / "ablation" / f"{scene}_{cell}.npz")
            split = halves(st.offsets)
            parts = {"": st, "A": st.subset(list(split[0])), "B": st.subset(list(split[1]))}
            for suffix, part in parts.items():
                d["statistical" + suffix] = np.nan_to_num(statistical(part))
            variants = {"ensemble": core(d, names),
                        "ensemble+statistical": core(d, [*names, "statistical"]),
                        "statistical": d["statistical"], "oidn": d["oidn"]}
            for name, img in variants.items():
                row = {"scene": scene, "cell": cell, "variant": name, **score(img, ref)}
                print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
