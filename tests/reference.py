"""A plain numpy implementation of METHOD.md sections 2 to 4, written from the text line by
line (float64 throughout, loops over frames and window offsets, vectorised over pixels).

It shares no code with the Rust core; tests compare the fast path against it. The one rule
not in METHOD.md is the core's documented weight floor: weights below WEIGHT_MIN = 1e-30
are exactly 0 (they cannot change any output at float32 precision).
"""

from __future__ import annotations

import numpy as np

WEIGHT_MIN = 1e-30


def srgb_encode(x):
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0), 1 / 2.4) - 0.055)


def tonemap(c, op="srgb", exposure=1.0):
    x = np.maximum(np.nan_to_num(np.asarray(c, np.float64) * exposure, nan=0.0, posinf=1e30), 0.0)
    if op == "srgb":
        lin = np.minimum(x, 1.0)
    elif op == "reinhard":
        lin = x / (1.0 + x)
    elif op == "aces":
        x = np.minimum(x, 1e4)
        lin = np.clip((x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0)
    else:
        raise ValueError(op)
    return srgb_encode(lin)


def _shifted(a, dy, dx):
    """b[y, x] = a[y + dy, x + dx] where inside, and a validity mask."""
    h, w = a.shape[:2]
    b = np.zeros_like(a)
    valid = np.zeros((h, w), bool)
    ys, yd = slice(max(dy, 0), h + min(dy, 0)), slice(max(-dy, 0), h + min(-dy, 0))
    xs, xd = slice(max(dx, 0), w + min(dx, 0)), slice(max(-dx, 0), w + min(-dx, 0))
    b[yd, xd] = a[ys, xs]
    valid[yd, xd] = True
    return b, valid


COLOR_MAX = float(np.float32(1e18))  # the core compares in f32


def _prepare(color, albedo, normal, depth, z_max):
    c = np.array(color, np.float64)
    # A sample is usable where every channel is finite and |c| <= COLOR_MAX (1e18).
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(c) <= COLOR_MAX).all(axis=-1)
    c[bad] = 0.0
    alb = np.array(albedo, np.float64)
    nrm = np.array(normal, np.float64)
    aux_bad = int((~np.isfinite(alb)).sum() + (~np.isfinite(nrm)).sum())
    alb[~np.isfinite(alb)] = 0.0
    nrm[~np.isfinite(nrm)] = 0.0
    d = np.array(depth, np.float64)
    hit = np.isfinite(d) & (d > 0)
    scale = d[hit].max() if hit.any() else 1.0
    z = np.where(hit, d / np.where(hit, scale, 1.0), 1.0 + z_max)
    return c, alb, nrm, z, int(bad.sum()), aux_bad


def _weight(dd, sigma, alb_p, alb_q, g_p, g_q, z_p, z_q, n_p, n_q, k_tex, k_col, z_max, n_max):
    mu_d = np.exp(-dd / (2 * sigma**2))
    mu_tex = np.exp(-((alb_p - alb_q) ** 2).sum(-1) / (2 * k_tex**2))
    mu_col = np.exp(-((g_p - g_q) ** 2).sum(-1) / (2 * k_col**2))
    dz = np.abs(z_p - z_q)
    mu_z = np.where(dz < z_max, np.sqrt(np.maximum(1 - dz / z_max, 0)), 0.0)
    dn = np.sqrt(((n_p - n_q) ** 2).sum(-1))
    mu_n = np.where(dn < n_max, np.sqrt(np.maximum(1 - dn / n_max, 0)), 0.0)
    return mu_d * mu_tex * mu_col * mu_z * mu_n


def reference_denoise(color, albedo, normal, depth, offsets, *, mode="shift", radius=3,
                      sigma=None, k_tex=0.002, k_col=0.1, z_max=0.1, n_max=0.1, k_s=0.1,
                      tonemap_op="srgb", exposure=1.0, color_space="hdr"):
    K, H, W, _ = np.shape(color)
    r = radius
    sigma = (2 * r + 1) / 4 if sigma is None else sigma
    c, alb, nrm, z, nonfinite, aux_bad = _prepare(color, albedo, normal, depth, z_max)
    guide = c if color_space == "hdr" else tonemap(c, tonemap_op, exposure)
    o = np.asarray(offsets, np.float64)
    if mode == "shift":
        F = np.zeros((K, H, W, 3))
        for k in range(K):
            num = np.zeros((H, W, 3))
            den = np.zeros((H, W))
            for j in range(K):
                for dy in range(-r, r + 1):
                    for dx in range(-r, r + 1):
                        cq, valid = _shifted(c[j], dy, dx)
                        aq, _ = _shifted(alb[j], dy, dx)
                        gq, _ = _shifted(guide[j], dy, dx)
                        zq, _ = _shifted(z[j], dy, dx)
                        nq, _ = _shifted(nrm[j], dy, dx)
                        # squared distance of the virtual sub-pixel centres p + o_k, q + o_j
                        dd = (dx + o[j, 0] - o[k, 0]) ** 2 + (dy + o[j, 1] - o[k, 1]) ** 2
                        w = _weight(dd, sigma, alb[k], aq, guide[k], gq, z[k], zq, nrm[k], nq,
                                    k_tex, k_col, z_max, n_max)
                        w = np.where(valid & (w >= WEIGHT_MIN), w, 0.0)
                        num += w[..., None] * cq
                        den += w
            F[k] = num / den[..., None]
        ldr = tonemap(F, tonemap_op, exposure).mean(axis=0)
        return {"frames": F, "hdr": F.mean(axis=0), "ldr": ldr, "nonfinite": nonfinite,
                "nonfinite_aux": aux_bad}
    # mode "noshift": 2D filter of the frame average with the spread weight
    ca, aa, na, za = c.mean(0), alb.mean(0), nrm.mean(0), z.mean(0)
    ga = ca if color_space == "hdr" else tonemap(ca, tonemap_op, exposure)
    s = np.zeros((H, W))
    for i in range(K):
        for j in range(i + 1, K):
            s = np.maximum(s, ((guide[i] - guide[j]) ** 2).sum(-1))
    mu_s = np.exp(-s / (2 * k_s**2))
    num = np.zeros((H, W, 3))
    den = np.zeros((H, W))
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            cq, valid = _shifted(ca, dy, dx)
            aq, _ = _shifted(aa, dy, dx)
            gq, _ = _shifted(ga, dy, dx)
            zq, _ = _shifted(za, dy, dx)
            nq, _ = _shifted(na, dy, dx)
            msq, _ = _shifted(mu_s, dy, dx)
            w = _weight(dx * dx + dy * dy, sigma, aa, aq, ga, gq, za, zq, na, nq,
                        k_tex, k_col, z_max, n_max) * msq
            w = np.where(valid & (w >= WEIGHT_MIN), w, 0.0)
            num += w[..., None] * cq
            den += w
    with np.errstate(invalid="ignore", divide="ignore"):
        hdr = np.where(den[..., None] > 0, num / den[..., None], ca)
    return {"frames": None, "hdr": hdr, "ldr": tonemap(hdr, tonemap_op, exposure),
            "nonfinite": nonfinite, "nonfinite_aux": aux_bad}
