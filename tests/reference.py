"""A plain numpy implementation of docs/method.md sections 2 to 4, written from the text line by
line (float64 throughout, loops over frames and window offsets, vectorised over pixels).

It shares no code with the Rust core; tests compare the fast path against it. It applies
the specification's weight floor too: weights below WEIGHT_MIN = 1e-30 are exactly 0 (they
cannot change any output at float32 precision).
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


def _prepare(color, albedo, normal, depth, z_max, mask=None):
    """`mask` (K, H, W): where each frame covers the image (its crop); values outside are
    neither counted nor used."""
    c = np.array(color, np.float64)
    if mask is None:
        mask = np.ones(c.shape[:3], bool)
    # A sample is usable where every channel is finite and |c| <= COLOR_MAX (1e18).
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(c) <= COLOR_MAX).all(axis=-1) & mask
    c[bad | ~mask] = 0.0
    alb = np.array(albedo, np.float64)
    nrm = np.array(normal, np.float64)
    aux_bad = int(((~np.isfinite(alb)) & mask[..., None]).sum()
                  + ((~np.isfinite(nrm)) & mask[..., None]).sum())
    alb[~np.isfinite(alb) | ~mask[..., None]] = 0.0
    nrm[~np.isfinite(nrm) | ~mask[..., None]] = 0.0
    d = np.array(depth, np.float64)
    hit = np.isfinite(d) & (d > 0) & mask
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


def _u32(x):
    return np.asarray(x, np.uint64) & 0xFFFFFFFF


def _mix32(h):
    h = _u32(h)
    h ^= h >> 16
    h = _u32(h * 0x85EBCA6B)
    h ^= h >> 13
    h = _u32(h * 0xC2B2AE35)
    return h ^ (h >> 16)


def _reverse32(x):
    x = _u32(x)
    out = np.zeros_like(x)
    for b in range(32):
        out |= ((x >> b) & 1) << (31 - b)
    return out


def _sobol_dim1(i):
    """The second dimension of the base-2 Sobol sequence: XOR of direction numbers
    v_0 = 2^31, v_(b+1) = v_b ^ (v_b >> 1) over the set bits of i."""
    i, out, v = int(i), 0, 1 << 31
    while i:
        if i & 1:
            out ^= v
        i >>= 1
        v ^= v >> 1
    return out


def _owen(x, seed):
    """Laine-Karras nested uniform scramble, in bit-reversed order."""
    v = _u32(_reverse32(x) + seed)
    for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6):
        v ^= _u32(v * c)
    return _reverse32(v)


def sobol_offsets(seed, points, width, height):
    """(K, H, W, 2) float64: frame k's offset at each pixel, point points[k] of the pixel's
    Owen-scrambled Sobol sequence (docs/method.md section 1), written apart from the core."""
    y, x = np.mgrid[0:height, 0:width].astype(np.uint64)
    h = _mix32(seed ^ _mix32(_u32(x * 0x8DA6B343) ^ _mix32(_u32(y * 0xD8163841))))
    s0, s1 = _mix32(h ^ 0x68E31DA4), _mix32(h ^ 0xB5297A4D)
    out = np.zeros((len(points), height, width, 2))
    for k, i in enumerate(points):
        for d, (bits, sd) in enumerate(((_reverse32(i), s0), (_sobol_dim1(i), s1))):
            out[k, ..., d] = (_owen(np.full_like(sd, bits), sd) >> 8).astype(np.float64) / 2**24 - 0.5
    return out


def reference_denoise(color, albedo, normal, depth, offsets, *, mode="shift", radius=3,
                      sigma=None, k_tex=0.002, k_col=0.1, z_max=0.1, n_max=0.1, k_s=0.1,
                      tonemap_op="srgb", exposure=1.0, color_space="hdr", crops=None):
    """`crops` (mode noshift): each frame's window; a pixel averages the frames that cover
    it, and its spread is over their pairs."""
    K, H, W, _ = np.shape(color)
    r = radius
    sigma = (2 * r + 1) / 4 if sigma is None else sigma
    mask = None if crops is None else crop_mask(crops, K, H, W)
    c, alb, nrm, z, nonfinite, aux_bad = _prepare(color, albedo, normal, depth, z_max, mask)
    guide = c if color_space == "hdr" else tonemap(c, tonemap_op, exposure)
    o = np.asarray(offsets, np.float64)
    # Per-pixel offsets (K, H, W, 2): o_k(p) and o_j(q) are the pixels' own.
    per_pixel = o.ndim == 4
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
                        if per_pixel:
                            oq, _ = _shifted(o[j], dy, dx)
                            dd = ((dx + oq[..., 0] - o[k, ..., 0]) ** 2
                                  + (dy + oq[..., 1] - o[k, ..., 1]) ** 2)
                        else:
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
    if mask is None:
        ca, aa, na, za = c.mean(0), alb.mean(0), nrm.mean(0), z.mean(0)
    else:
        ca, aa, na = (_mean_and_variance(x, mask)[0] for x in (c, alb, nrm))
        za = _mean_and_variance(z[..., None], mask)[0][..., 0]
    ga = ca if color_space == "hdr" else tonemap(ca, tonemap_op, exposure)
    s = np.zeros((H, W))
    for i in range(K):
        for j in range(i + 1, K):
            both = True if mask is None else mask[i] & mask[j]
            s = np.maximum(s, np.where(both, ((guide[i] - guide[j]) ** 2).sum(-1), 0.0))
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


# ---------------------------------------------------------------------------------------
# mode "adaptive" (docs/adaptive.md): written from that text, float64, loops over
# window offsets, vectorised over pixels.

ADAPTIVE = {"search_radius": 7, "patch_radius": 1, "k_c": (0.45, 1.0), "k_f": 0.6,
            "alpha": 1.0, "tau": 1e-3, "albedo_floor": 0.02, "select_radius": 3}


def _clamped(a, dy, dx):
    """b[y, x] = a[clamp(y + dy), clamp(x + dx)]."""
    h, w = a.shape[:2]
    ys = np.clip(np.arange(h) + dy, 0, h - 1)
    xs = np.clip(np.arange(w) + dx, 0, w - 1)
    return a[ys][:, xs]


def _box(a, radius):
    """Mean over the (2 radius + 1)^2 window, positions clamped to the image."""
    out = np.zeros_like(a)
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            out += _clamped(a, dy, dx)
    return out / (2 * radius + 1) ** 2


def _mean_and_variance(x, mask=None):
    """Per pixel mean over frames and the variance of that mean (sample variance / K); with
    `mask` (K, H, W), over the frames that cover each pixel (variance 0 where one does)."""
    if mask is None:
        k = x.shape[0]
        m = x.mean(axis=0)
        v = ((x - m) ** 2).sum(axis=0) / (k * (k - 1))
        return m, v
    w = mask.reshape(mask.shape + (1,) * (x.ndim - 3)).astype(np.float64)
    n = w.sum(axis=0)
    m = (w * x).sum(axis=0) / n
    ss = (w * (x - m) ** 2).sum(axis=0)
    v = np.where(n > 1, ss / np.maximum(n * (n - 1), 1), 0.0)
    return m, v


def crop_mask(crops, k, h, w):
    """(K, H, W) bool: where each frame's window [x0, y0, x1, y1] lies."""
    mask = np.zeros((k, h, w), bool)
    for j, (x0, y0, x1, y1) in enumerate(crops):
        mask[j, y0:y1, x0:x1] = True
    return mask


def reference_adaptive(color, albedo, normal, depth, *, z_max=0.1, tonemap_op="srgb",
                       exposure=1.0, demodulate=True, feature_variance=True, select=True,
                       noise="pixel", features="mean", crops=None, **overrides):
    """The shipped mode with every switch on its default; the switches turn one idea off
    each, for the ablation study (tools/figures/ablation_adaptive.py): `demodulate=False` filters
    colour, not colour / albedo; `feature_variance=False` ignores the features' spread;
    `select=False` keeps the first candidate everywhere; `noise="global"` normalises colour
    distances by the image's mean variance instead of each pixel's; `features="first"` takes
    the features of frame 0 instead of the frames' mean; `noise="smoothed"` averages the
    variance over a (2 variance_radius + 1)^2 box; `spatial_sigma` multiplies the weights by
    a Gaussian of the offset (the shipped window is flat); `cancel="min"` subtracts
    ve_p + min(ve_p, ve_q) from squared colour differences (Rousselle et al. 2012) instead of
    the unbiased ve_p + ve_q."""
    p = {**ADAPTIVE, **overrides}
    if features == "first":
        albedo = np.repeat(np.asarray(albedo)[:1], len(albedo), axis=0)
        normal = np.repeat(np.asarray(normal)[:1], len(normal), axis=0)
        depth = np.repeat(np.asarray(depth)[:1], len(depth), axis=0)
    K, H, W = np.shape(depth)
    mask = None if crops is None else crop_mask(crops, K, H, W)
    c, alb, nrm, z, nonfinite, aux_bad = _prepare(color, albedo, normal, depth, z_max, mask)
    if K < 2:  # no spread to measure the noise by: the average is the answer
        mu = c[0]
        return {"hdr": mu, "ldr": tonemap(mu, tonemap_op, exposure), "nonfinite": nonfinite,
                "nonfinite_aux": aux_bad, "choice": None}
    mu, v = _mean_and_variance(c, mask)
    feats = []
    for f in (alb, nrm, z[..., None]):
        m, fv = _mean_and_variance(f, mask)
        fv = fv.mean(axis=-1) if feature_variance else np.zeros((H, W))
        gy = np.gradient(m, axis=0) if H > 1 else 0 * m
        gx = np.gradient(m, axis=1) if W > 1 else 0 * m
        g2 = (gx ** 2 + gy ** 2).mean(axis=-1)
        inv = 1.0 / (p["k_f"] ** 2 * np.maximum(p["tau"], np.maximum(fv, g2)))
        feats.append((m, fv, inv))
    s = np.maximum(feats[0][0], p["albedo_floor"]) if demodulate else np.ones_like(mu)
    e, ve = mu / s, v / s ** 2
    if noise == "global":
        ve = np.broadcast_to(ve.mean(axis=(0, 1)), ve.shape)
    elif noise == "smoothed":
        ve = _box(ve, p.get("variance_radius", 1))
    scales = list(p["k_c"]) + [None]  # None: the features-only candidate
    num = np.zeros((len(scales), H, W, 3))
    den = np.zeros((len(scales), H, W))
    R, f, alpha = p["search_radius"], p["patch_radius"], p["alpha"]
    for dy in range(-R, R + 1):
        for dx in range(-R, R + 1):
            eq, vq = _clamped(e, dy, dx), _clamped(ve, dy, dx)
            inside = _shifted(np.ones((H, W)), dy, dx)[1]
            phi = np.zeros((H, W))
            for m, fv, inv in feats:
                mq, fvq = _clamped(m, dy, dx), _clamped(fv, dy, dx)
                d = ((m - mq) ** 2).mean(axis=-1) - (fv + np.minimum(fv, fvq))
                phi = np.maximum(phi, d * inv)
            wf = np.exp(-phi)
            for i, kc in enumerate(scales):
                if kc is None:
                    w = wf
                else:
                    # E[(e_p - e_q)^2] = (true difference)^2 + ve_p + ve_q: subtracting
                    # alpha (ve_p + ve_q) leaves an estimate of the squared true difference.
                    cancel = ve + np.minimum(ve, vq) if p.get("cancel") == "min" else ve + vq
                    t = ((e - eq) ** 2 - alpha * cancel) / (
                        kc * kc * np.maximum(ve + vq, 1e-10))
                    dc = _box(t.mean(axis=-1), f)
                    w = np.minimum(np.exp(-np.maximum(dc, 0.0)), wf)
                if p.get("spatial_sigma"):
                    w = w * np.exp(-(dx * dx + dy * dy) / (2 * p["spatial_sigma"] ** 2))
                w = np.where(inside & (w >= WEIGHT_MIN), w, 0.0)
                num[i] += w[..., None] * eq
                den[i] += w
    cands = [s * num[i] / den[i][..., None] for i in range(len(scales))]
    if not select:
        hdr = cands[0]
        return {"hdr": hdr, "ldr": tonemap(hdr, tonemap_op, exposure), "nonfinite": nonfinite,
                "nonfinite_aux": aux_bad, "choice": None}
    # SURE of each candidate (the centre weight is 1, so dF/dmu = 1 / sum of weights),
    # and of the unfiltered average; relative to the first candidate's luminance.
    sure = [((x - mu) ** 2 - v + 2 * v / den[i][..., None]).sum(axis=-1) for i, x in enumerate(cands)]
    sure.append(v.sum(axis=-1))
    cands.append(mu)
    norm = cands[0].mean(axis=-1) ** 2 + 1e-2
    score = np.stack([_box(x / norm, p["select_radius"]) for x in sure])
    choice = np.argmin(score, axis=0)
    hdr = np.take_along_axis(np.stack(cands), choice[None, ..., None], 0)[0]
    return {"hdr": hdr, "ldr": tonemap(hdr, tonemap_op, exposure), "nonfinite": nonfinite,
            "nonfinite_aux": aux_bad, "choice": choice, "score": score}
