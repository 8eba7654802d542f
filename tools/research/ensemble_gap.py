"""Where mode ensemble's distance to its best member goes: on an evaluation's cached cells,
the ensemble as shipped next to blends whose weights are fitted with the reference itself
over the same Gaussian window (an oracle: the best any weights of that window can do with
these members), over a smaller window, and per pixel.

    .venv/bin/python tools/research/ensemble_gap.py STUDY CELLS SCENES [--json FILE]

for example `out/full-ens2 K16_N64,K16_N256 cornell,cornell-box`.

Prints one JSON line per scene, cell and variant (FLIP, PSNR, relMSE against the study's
reference); with --json also writes them, with the day, to FILE. The members are run once
per cell and kept in STUDY/ablation/ (as tools/figures/ablation_ensemble.py does). Where
the window's oracle is behind a member, no weights of that window can beat the member: only
better members can.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "figures"))
from ablation_ensemble import _gauss, _simplex, core, members, residual_scale, score  # noqa: E402

from shiftstack.core.members import DEFAULT_MEMBERS  # noqa: E402
from shiftstack.io.exr import read_rgb  # noqa: E402


def oracle_blend(whole: np.ndarray, ref: np.ndarray, sigma: float) -> np.ndarray:
    """Weights on the simplex minimising the members' relative squared error against the
    reference over a Gaussian window of `sigma` (0: each pixel alone); whole (H, W, 3, M)."""
    s = residual_scale(whole)
    h, w, _, n = whole.shape
    hm = np.einsum("hwci,hwcj->hwij", whole, whole) * s[..., None, None]
    f = np.einsum("hwci,hwc->hwi", whole, ref) * s[..., None]
    x = np.concatenate([hm.reshape(h, w, n * n), f], -1)
    if sigma > 0:
        x = np.stack([_gauss(x[..., i], sigma) for i in range(x.shape[-1])], -1)
    wts = _simplex(x[..., :n * n].reshape(-1, n, n), x[..., n * n:].reshape(-1, n))
    return np.einsum("hwci,hwi->hwc", whole, wts.reshape(h, w, n))


def main(argv: list[str]) -> int:
    target = None
    if len(argv) == 5 and argv[3] == "--json":
        target, argv = Path(argv[4]), argv[:3]
    if len(argv) != 3:
        print(__doc__, file=sys.stderr)
        return 2
    study, cells, scenes = Path(argv[0]), argv[1].split(","), argv[2].split(",")
    rows = []
    names = list(DEFAULT_MEMBERS)
    for scene in scenes:
        for cell in cells:
            k = cell.split("_")[0][1:]
            folder = study / "cache" / scene / "w256-box"
            ref = read_rgb(sorted(folder.glob(f"reference_K{k}_hammersley_*spp.exr"))[0])
            d = members(folder / f"{cell}_hammersley", study / "ablation" / f"{scene}_{cell}.npz")
            whole = np.stack([d[m] for m in names], -1).astype(np.float64).clip(0)
            variants = {m: d[m] for m in names}
            variants["ensemble"] = core(d, names)
            for sigma in (12.0, 4.0, 1.0, 0.0):
                variants[f"oracle sigma {sigma:g}"] = oracle_blend(whole, ref.astype(np.float64), sigma)
            for name, img in variants.items():
                rows.append({"scene": scene, "cell": cell, "variant": name, **score(img, ref)})
                print(json.dumps(rows[-1]), flush=True)
    if target is not None:
        day = time.strftime("%Y-%m-%d")
        data = {"date": day, "study": str(study), "rows": rows}
        target.write_text(json.dumps(data, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
