//! Mode `adaptive` (README, "The adaptive mode"): beyond the paper.
//!
//! The K frames are K independent estimates of every pixel, so their spread is a free,
//! per-pixel estimate of the noise. The mode
//! 1. averages the frames in HDR (no tone-mapping of noisy frames) and measures the
//!    variance of that average per pixel and channel, and of the averaged features;
//! 2. divides the colour by the averaged albedo (texture is then not blurred: it is
//!    multiplied back afterwards);
//! 3. filters with non-local-means weights whose colour distance is normalised by the
//!    measured variance, cut by feature weights whose distance is normalised by the
//!    feature's own variance and gradient (Rousselle et al. 2013), for three candidate
//!    filters (two colour scales, features only);
//! 4. picks per pixel the candidate, or the unfiltered average, of least estimated error
//!    (Stein's unbiased risk estimate with the measured variance, relative to the
//!    brightness and smoothed over a window), so that a region the filters would spoil
//!    keeps the average.
//!
//! Every value of a pixel is computed in the same order whatever the strip, band or thread,
//! so results are bitwise identical for any thread count and any strip cut.

use std::ops::Range;

use crate::error::{param, Error, Result};
use crate::exec::Exec;
use crate::features::{normalise_depth, usable};
use crate::params::MAX_RADIUS;
use crate::simd::{exp_neg, Isa};
use crate::stack::StackView;
use crate::tonemap::Tonemap;

/// Parameters of mode `adaptive`; `Default` gives the shipped values (one set for every
/// scene: they were chosen on the evaluation, not per scene).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveParams {
    /// Neighbours within this many pixels (the window is (2R + 1)^2).
    pub search_radius: usize,
    /// Colour distances are averaged over a (2f + 1)^2 patch.
    pub patch_radius: usize,
    /// Colour scales of the two colour candidates.
    pub k_c: [f32; 2],
    /// Scale of the feature distances.
    pub k_f: f32,
    /// How much of the measured variance is subtracted from a squared colour difference.
    pub alpha: f32,
    /// Floor of a feature distance's normaliser.
    pub tau: f32,
    /// Albedo below this is raised to it before dividing by it.
    pub albedo_floor: f32,
    /// Error estimates are averaged over a (2s + 1)^2 window before choosing.
    pub select_radius: usize,
}

impl Default for AdaptiveParams {
    fn default() -> Self {
        Self {
            search_radius: 7,
            patch_radius: 1,
            k_c: [0.45, 1.0],
            k_f: 0.6,
            alpha: 1.0,
            tau: 1e-3,
            albedo_floor: 0.02,
            select_radius: 3,
        }
    }
}

/// Largest patch and selection radii accepted.
pub const MAX_SMALL_RADIUS: usize = 20;

/// The filtered candidates (two colour scales and features only) plus the average.
pub const CANDIDATES: usize = 4;

/// Relative-error normaliser: (luminance^2 + this).
const REL_EPS: f32 = 1e-2;
/// Keeps a colour distance's denominator above 0 where the variance is 0.
const VAR_EPS: f32 = 1e-10;
/// exp(-87) is the smallest weight kept normal; larger distances weigh exp(-87) ~ 2e-38.
const MAX_DIST: f32 = 87.0;

impl AdaptiveParams {
    pub fn validate(&self) -> Result<()> {
        if self.search_radius > MAX_RADIUS {
            return Err(param("search_radius", format!("{} is larger than the supported {MAX_RADIUS}", self.search_radius)));
        }
        for (name, r) in [("patch_radius", self.patch_radius), ("select_radius", self.select_radius)] {
            if r > MAX_SMALL_RADIUS {
                return Err(param(name, format!("{r} is larger than the supported {MAX_SMALL_RADIUS}")));
            }
        }
        for (name, v) in [("k_c", self.k_c[0]), ("k_c", self.k_c[1]), ("k_f", self.k_f), ("tau", self.tau), ("albedo_floor", self.albedo_floor)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(param(name, format!("must be a finite number > 0, got {v}")));
            }
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return Err(param("alpha", format!("must be a finite number >= 0, got {}", self.alpha)));
        }
        Ok(())
    }

    /// Rows either side of an output row that its value depends on.
    pub fn halo(&self) -> usize {
        self.search_radius + self.patch_radius.max(1) + self.select_radius
    }
}

// Plane layout of the prepared image: each plane is rows x (W + 2 pad), edge-replicated.
const E: usize = 0; // demodulated mean colour, 3 planes
const VE: usize = 3; // its variance, 3
const MU: usize = 6; // mean colour, 3
const V: usize = 9; // its variance, 3
const S: usize = 12; // demodulation scale, 3
const FEAT: usize = 15; // albedo 3, normal 3, depth 1
const FV: usize = 22; // feature variances (albedo, normal, depth)
const INV: usize = 25; // 1 / (k_f^2 max(tau, variance, gradient^2)) per feature
const NPL: usize = 28;
/// (first plane, channels) of the three features.
const FEATURES: [(usize, usize); 3] = [(FEAT, 3), (FEAT + 3, 3), (FEAT + 6, 1)];

struct Prepared {
    first_row: usize,
    rows: usize,
    width: usize,
    pad: usize,
    data: Vec<f32>,
}

impl Prepared {
    fn stride(&self) -> usize {
        self.width + 2 * self.pad
    }

    /// Plane `p` of image row `y`, padding included.
    fn row(&self, p: usize, y: usize) -> &[f32] {
        let s = self.stride();
        let at = (p * self.rows + (y - self.first_row)) * s;
        &self.data[at..at + s]
    }

    fn row_mut(&mut self, p: usize, y: usize) -> &mut [f32] {
        let s = self.stride();
        let at = (p * self.rows + (y - self.first_row)) * s;
        &mut self.data[at..at + s]
    }
}

/// What the mode produced for rows `out`.
pub struct AdaptiveOut {
    pub hdr: Vec<f32>,
    pub ldr: Vec<f32>,
    /// Per pixel, which candidate was taken (0, 1: colour scales; 2: features only;
    /// 3: the unfiltered average).
    pub choice: Vec<u8>,
    pub nonfinite: usize,
    pub nonfinite_aux: usize,
}

/// Mean over frames and the variance of that mean (sample variance / K), in f64.
fn mean_var(values: &[f64]) -> (f64, f64) {
    let k = values.len() as f64;
    let m = values.iter().sum::<f64>() / k;
    let ss: f64 = values.iter().map(|v| (v - m) * (v - m)).sum();
    (m, if values.len() > 1 { ss / (k * (k - 1.0)) } else { 0.0 })
}

/// Means, variances and demodulation of every row of the view; counts replaced values of
/// rows `counted`.
fn prepare(stack: &StackView, p: &AdaptiveParams, z_max: f32, depth_scale: f32, counted: &Range<usize>) -> (Prepared, usize, usize) {
    let (w, rows) = (stack.width, stack.height);
    let pad = p.search_radius + p.patch_radius;
    let mut pr = Prepared { first_row: stack.first_row, rows, width: w, pad, data: vec![0.0; NPL * rows * (w + 2 * pad)] };
    let k = stack.frames;
    let (mut bad, mut bad_aux) = (0, 0);
    let mut vals = vec![0.0_f64; k];
    let mut col = vec![[0.0_f64; 3]; k];
    for y in stack.rows() {
        let count = counted.contains(&y);
        for x in 0..w {
            let mut out = [0.0_f32; NPL];
            for j in 0..k {
                let i = stack.pixel(j, x, y);
                let c = &stack.color[i * 3..i * 3 + 3];
                let ok = c.iter().all(|v| usable(*v));
                if !ok && count {
                    bad += 1;
                }
                col[j] = if ok { [c[0] as f64, c[1] as f64, c[2] as f64] } else { [0.0; 3] };
            }
            let mut fv = [0.0_f64; 3];
            for (f, buf) in [stack.albedo, stack.normal].into_iter().enumerate() {
                for ch in 0..3 {
                    for (j, v) in vals.iter_mut().enumerate() {
                        let a = buf[stack.pixel(j, x, y) * 3 + ch];
                        if !a.is_finite() && count {
                            bad_aux += 1;
                        }
                        *v = if a.is_finite() { a as f64 } else { 0.0 };
                    }
                    let (m, var) = mean_var(&vals);
                    out[FEAT + 3 * f + ch] = m as f32;
                    fv[f] += var / 3.0;
                }
            }
            for (j, v) in vals.iter_mut().enumerate() {
                *v = normalise_depth(stack.depth[stack.pixel(j, x, y)], depth_scale, z_max) as f64;
            }
            let (m, var) = mean_var(&vals);
            out[FEAT + 6] = m as f32;
            fv[2] = var;
            for ch in 0..3 {
                for (v, c) in vals.iter_mut().zip(&col) {
                    *v = c[ch];
                }
                let (m, var) = mean_var(&vals);
                let s = out[FEAT + ch].max(p.albedo_floor) as f64;
                out[MU + ch] = m as f32;
                out[V + ch] = var as f32;
                out[S + ch] = s as f32;
                out[E + ch] = (m / s) as f32;
                out[VE + ch] = (var / (s * s)) as f32;
            }
            for f in 0..3 {
                out[FV + f] = fv[f] as f32;
            }
            for (pl, v) in out.iter().enumerate() {
                pr.row_mut(pl, y)[pad + x] = *v;
            }
        }
    }
    feature_normalisers(&mut pr, stack.image_height, p);
    for y in stack.rows() {
        for pl in 0..NPL {
            let row = pr.row_mut(pl, y);
            let (first, last) = (row[pad], row[pad + w - 1]);
            row[..pad].fill(first);
            row[pad + w..].fill(last);
        }
    }
    (pr, bad, bad_aux)
}

/// INV planes: 1 / (k_f^2 max(tau, variance, squared gradient)), gradients by central
/// differences (one-sided at the image's borders, as numpy.gradient; at a strip's border
/// that is not the image's, one-sided too: those rows are halo, never output).
fn feature_normalisers(pr: &mut Prepared, image_height: usize, p: &AdaptiveParams) {
    let (w, pad) = (pr.width, pr.pad);
    let rows = pr.first_row..pr.first_row + pr.rows;
    let k2 = p.k_f * p.k_f;
    for y in rows.clone() {
        let (up, down) = (y.saturating_sub(1).max(rows.start), (y + 1).min(rows.end - 1).min(image_height - 1));
        let dy_scale = if down - up == 2 { 0.5 } else { 1.0 };
        for (f, (plane, n)) in FEATURES.into_iter().enumerate() {
            let mut inv = vec![0.0_f32; w];
            for (x, slot) in inv.iter_mut().enumerate() {
                let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let dx_scale = if r - l == 2 { 0.5 } else { 1.0 };
                let mut g2 = 0.0_f32;
                for ch in plane..plane + n {
                    let gx = if r > l { (pr.row(ch, y)[pad + r] - pr.row(ch, y)[pad + l]) * dx_scale } else { 0.0 };
                    let gy = if down > up { (pr.row(ch, down)[pad + x] - pr.row(ch, up)[pad + x]) * dy_scale } else { 0.0 };
                    g2 += gx * gx + gy * gy;
                }
                let g2 = g2 / n as f32;
                let fv = pr.row(FV + f, y)[pad + x];
                *slot = 1.0 / (k2 * p.tau.max(fv.max(g2)));
            }
            pr.row_mut(INV + f, y)[pad..pad + w].copy_from_slice(&inv);
        }
    }
}

/// Sums of one band: for candidates 0..3, numerator RGB and denominator; rows x 12 x W.
const SUMS: usize = 12;

/// The colour term of one row for offset (dy, dx), both scales, written into `t0`, `t1`
/// (W + 2f values: the row's W values with f replicated at either end, for the patch).
#[inline(always)]
fn colour_terms(pr: &Prepared, p: &AdaptiveParams, y: usize, yq: usize, dx: isize, t0: &mut [f32], t1: &mut [f32]) {
    let (w, pad, f) = (pr.width, pr.pad, p.patch_radius);
    let qs = (pad as isize + dx) as usize;
    let (s0, s1) = (p.k_c[0] * p.k_c[0], p.k_c[1] * p.k_c[1]);
    let alpha = p.alpha;
    let (a0, a1) = (&mut t0[f..f + w], &mut t1[f..f + w]);
    a0.fill(0.0);
    a1.fill(0.0);
    for ch in 0..3 {
        let ep = &pr.row(E + ch, y)[pad..pad + w];
        let vp = &pr.row(VE + ch, y)[pad..pad + w];
        let eq = &pr.row(E + ch, yq)[qs..qs + w];
        let vq = &pr.row(VE + ch, yq)[qs..qs + w];
        for i in 0..w {
            let d = ep[i] - eq[i];
            let a = d * d - alpha * (vp[i] + vp[i].min(vq[i]));
            let b = vp[i] + vq[i];
            a0[i] += a / (VAR_EPS + s0 * b);
            a1[i] += a / (VAR_EPS + s1 * b);
        }
    }
    for i in 0..w {
        a0[i] /= 3.0;
        a1[i] /= 3.0;
    }
    let (first0, last0, first1, last1) = (t0[f], t0[f + w - 1], t1[f], t1[f + w - 1]);
    t0[..f].fill(first0);
    t0[f + w..].fill(last0);
    t1[..f].fill(first1);
    t1[f + w..].fill(last1);
}

struct BandScratch {
    /// Colour terms of one row, two scales, with f replicated values at either end.
    t: Vec<f32>,
    /// Their patch-row sums (horizontal box) for the band's rows +- f: rows x 2 x W.
    h: Vec<f32>,
    /// Patch means of the row being weighed, two scales.
    dist: Vec<f32>,
    phi: Vec<f32>,
    fdist: Vec<f32>,
}

impl BandScratch {
    fn new() -> Self {
        Self { t: Vec::new(), h: Vec::new(), dist: Vec::new(), phi: Vec::new(), fdist: Vec::new() }
    }
}

/// Feature distance max(0, max_f (mean_ch (f_p - f_q)^2 - (var_p + min(var_p, var_q))) / norm_p)
/// of row y's pixels ps.. against row yq's pixels qs.., n of them, into `phi`.
#[inline(always)]
fn feature_distance(pr: &Prepared, y: usize, yq: usize, ps: usize, qs: usize, n: usize, phi: &mut [f32]) {
    let p_rows: [&[f32]; NPL] = std::array::from_fn(|pl| &pr.row(pl, y)[ps..ps + n]);
    let q_rows: [&[f32]; NPL] = std::array::from_fn(|pl| &pr.row(pl, yq)[qs..qs + n]);
    let phi = &mut phi[..n];
    let mut start = 0;
    // Whole chunks of fixed width: the compiler keeps them in vector registers.
    while start + CHUNK <= n {
        let ph = chunk_distance::<CHUNK>(&p_rows, &q_rows, start);
        phi[start..start + CHUNK].copy_from_slice(&ph);
        start += CHUNK;
    }
    for i in start..n {
        phi[i] = chunk_distance::<1>(&p_rows, &q_rows, i)[0];
    }
}

const CHUNK: usize = 16;

#[inline(always)]
fn chunk_distance<const L: usize>(p_rows: &[&[f32]; NPL], q_rows: &[&[f32]; NPL], at: usize) -> [f32; L] {
    let mut ph = [0.0_f32; L];
    for (fi, (plane, nch)) in FEATURES.into_iter().enumerate() {
        let mut dd = [0.0_f32; L];
        for ch in plane..plane + nch {
            let a: &[f32; L] = p_rows[ch][at..at + L].try_into().unwrap();
            let b: &[f32; L] = q_rows[ch][at..at + L].try_into().unwrap();
            for l in 0..L {
                let d = a[l] - b[l];
                dd[l] += d * d;
            }
        }
        let inv: &[f32; L] = p_rows[INV + fi][at..at + L].try_into().unwrap();
        let fvp: &[f32; L] = p_rows[FV + fi][at..at + L].try_into().unwrap();
        let fvq: &[f32; L] = q_rows[FV + fi][at..at + L].try_into().unwrap();
        let inv_n = 1.0 / nch as f32;
        for l in 0..L {
            let d = dd[l] * inv_n - (fvp[l] + fvp[l].min(fvq[l]));
            ph[l] = ph[l].max(d * inv[l]);
        }
    }
    ph
}

/// Adds weight exp(-max(dist, phi)) (or exp(-phi) without `dist`) times e_q to one
/// candidate's sums (numerator RGB planes, then the denominator, each W long, from `o`).
/// The weights go through `wbuf` first: loops with one store stream each vectorise.
#[inline(always)]
fn accumulate(cand: &mut [f32], w: usize, o: usize, dist: Option<&[f32]>, phi: &[f32], e: [&[f32]; 3], wbuf: &mut [f32]) {
    let n = phi.len();
    let wb = &mut wbuf[..n];
    match dist {
        Some(dc) => {
            let dc = &dc[..n];
            for i in 0..n {
                wb[i] = exp_neg(-dc[i].max(phi[i]).min(MAX_DIST));
            }
        }
        None => {
            for i in 0..n {
                wb[i] = exp_neg(-phi[i].min(MAX_DIST));
            }
        }
    }
    for (ch, plane) in cand.chunks_exact_mut(w).enumerate() {
        let acc = &mut plane[o..o + n];
        if ch == 3 {
            for i in 0..n {
                acc[i] += wb[i];
            }
        } else {
            let ev = &e[ch][..n];
            for i in 0..n {
                acc[i] += wb[i] * ev[i];
            }
        }
    }
}

/// Accumulates every offset of the window into `sums` for image rows `band`.
#[inline(always)]
fn band_sums(pr: &Prepared, p: &AdaptiveParams, h: usize, band: Range<usize>, sc: &mut BandScratch, sums: &mut [f32]) {
    let (w, pad, f, r) = (pr.width, pr.pad, p.patch_radius, p.search_radius as isize);
    let tw = w + 2 * f;
    let t_first = band.start.saturating_sub(f);
    let t_last = (band.end + f).min(h); // exclusive
    sc.t.resize(2 * tw, 0.0);
    sc.h.resize((t_last - t_first) * 2 * w, 0.0);
    sc.dist.resize(2 * w, 0.0);
    sc.phi.resize(w, 0.0);
    sc.fdist.resize(w, 0.0);
    let norm = 1.0 / ((2 * f + 1) * (2 * f + 1)) as f32;
    sums.fill(0.0);
    for dy in -r..=r {
        for dx in -r..=r {
            // patch-row sums of the colour terms of every row the band's patches touch
            for (i, y) in (t_first..t_last).enumerate() {
                let yq = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                let (t0, t1) = sc.t.split_at_mut(tw);
                colour_terms(pr, p, y, yq, dx, t0, t1);
                let hrow = &mut sc.h[i * 2 * w..(i + 1) * 2 * w];
                for (c, t) in [&*t0, &*t1].into_iter().enumerate() {
                    let hr = &mut hrow[c * w..(c + 1) * w];
                    hr.copy_from_slice(&t[..w]);
                    for m in 1..=2 * f {
                        for (acc, v) in hr.iter_mut().zip(&t[m..m + w]) {
                            *acc += *v;
                        }
                    }
                }
            }
            // columns x whose neighbour x + dx is inside the image
            let (x0, x1) = ((-dx).max(0), w as isize - dx.max(0));
            if x1 <= x0 {
                continue;
            }
            let (x0, n) = (x0 as usize, (x1 - x0) as usize);
            for (bi, y) in band.clone().enumerate() {
                let yq = y as isize + dy;
                if yq < 0 || yq >= h as isize {
                    continue;
                }
                let yq = yq as usize;
                // patch means: the patch-row sums of rows y-f..=y+f (clamped)
                for n_ in -(f as isize)..=f as isize {
                    let ty = (y as isize + n_).clamp(0, h as isize - 1) as usize - t_first;
                    let src = &sc.h[ty * 2 * w..(ty + 1) * 2 * w];
                    if n_ == -(f as isize) {
                        sc.dist.copy_from_slice(src);
                    } else {
                        for (acc, v) in sc.dist.iter_mut().zip(src) {
                            *acc += *v;
                        }
                    }
                }
                for v in sc.dist.iter_mut() {
                    *v *= norm;
                }
                let qs = (pad as isize + dx) as usize + x0;
                let ps = pad + x0;
                feature_distance(pr, y, yq, ps, qs, n, &mut sc.phi);
                let phi = &sc.phi[..n];
                let e: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(E + ch, yq)[qs..qs + n]);
                let out = &mut sums[bi * SUMS * w..(bi + 1) * SUMS * w];
                let (c0, rest) = out.split_at_mut(4 * w);
                let (c1, c2) = rest.split_at_mut(4 * w);
                accumulate(c0, w, x0, Some(&sc.dist[x0..x0 + n]), phi, e, &mut sc.fdist);
                accumulate(c1, w, x0, Some(&sc.dist[w + x0..w + x0 + n]), phi, e, &mut sc.fdist);
                accumulate(c2, w, x0, None, phi, e, &mut sc.fdist);
            }
        }
    }
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma")]
unsafe fn band_sums_avx2(pr: &Prepared, p: &AdaptiveParams, h: usize, band: Range<usize>, sc: &mut BandScratch, sums: &mut [f32]) {
    band_sums(pr, p, h, band, sc, sums)
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f")]
unsafe fn band_sums_avx512(pr: &Prepared, p: &AdaptiveParams, h: usize, band: Range<usize>, sc: &mut BandScratch, sums: &mut [f32]) {
    band_sums(pr, p, h, band, sc, sums)
}

fn band_sums_isa(isa: Isa, pr: &Prepared, p: &AdaptiveParams, h: usize, band: Range<usize>, sc: &mut BandScratch, sums: &mut [f32]) {
    match isa {
        // SAFETY: `Isa::Avx2` / `Isa::Avx512` are only used after `supported()` said yes
        // (`Exec::kernel_path` falls back to the baseline otherwise).
        #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
        Isa::Avx2 => unsafe { band_sums_avx2(pr, p, h, band, sc, sums) },
        #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
        Isa::Avx512 => unsafe { band_sums_avx512(pr, p, h, band, sc, sums) },
        _ => band_sums(pr, p, h, band, sc, sums),
    }
}

/// Rows of a band: a thread-pool task.
const ADAPTIVE_BAND: usize = 8;

/// Mode `adaptive` on image rows `out` of a stack (strip); the strip must hold `out` and
/// [`AdaptiveParams::halo`] rows either side (clipped to the image).
pub fn adaptive_rows(
    stack: &StackView,
    p: &AdaptiveParams,
    z_max: f32,
    tonemap: &Tonemap,
    depth_scale: f32,
    out: Range<usize>,
    exec: &Exec,
) -> Result<AdaptiveOut> {
    p.validate()?;
    let (h, w) = (stack.image_height, stack.width);
    let halo = p.halo();
    let need = out.start.saturating_sub(halo)..(out.end + halo).min(h);
    if out.is_empty() || out.end > h || need.start < stack.first_row || need.end > stack.rows().end {
        return Err(Error::Dimension(format!(
            "mode adaptive on rows {}..{} of {h} needs input rows {}..{}; the strip holds rows {}..{}",
            out.start, out.end, need.start, need.end, stack.first_row, stack.rows().end
        )));
    }
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(param("depth_scale", format!("must be finite and > 0, got {depth_scale}")));
    }
    let (pr, nonfinite, nonfinite_aux) = prepare(stack, p, z_max, depth_scale, &out);
    let pixels = out.len() * w;
    let mut hdr = vec![0.0_f32; pixels * 3];
    let mut choice = vec![CANDIDATES as u8 - 1; pixels];
    if stack.frames < 2 {
        // No spread to measure the noise by: the average is the answer.
        for (i, y) in out.clone().enumerate() {
            for ch in 0..3 {
                let mu = &pr.row(MU + ch, y)[pr.pad..pr.pad + w];
                for x in 0..w {
                    hdr[(i * w + x) * 3 + ch] = mu[x];
                }
            }
        }
    } else {
        let region = out.start.saturating_sub(p.select_radius)..(out.end + p.select_radius).min(h);
        let mut sums = vec![0.0_f32; region.len() * SUMS * w];
        let isa = match exec.kernel_path() {
            crate::kernel::KernelPath::Fast(isa) => isa,
            crate::kernel::KernelPath::Reference => Isa::Baseline,
        };
        let bands: Vec<Range<usize>> = region.clone().step_by(ADAPTIVE_BAND).map(|y| y..(y + ADAPTIVE_BAND).min(region.end)).collect();
        let tasks: Vec<&mut [f32]> = sums.chunks_mut(ADAPTIVE_BAND * SUMS * w).collect();
        exec.start(region.len());
        exec.for_each_task(
            tasks,
            BandScratch::new,
            |sc, b, chunk| {
                band_sums_isa(isa, &pr, p, h, bands[b].clone(), sc, chunk);
                bands[b].clone().for_each(|_| exec.step());
            },
        )?;
        select(&pr, p, &region, &out, &sums, &mut hdr, &mut choice);
    }
    let mut ldr = vec![0.0_f32; hdr.len()];
    tonemap.map_slice(&hdr, &mut ldr);
    Ok(AdaptiveOut { hdr, ldr, choice, nonfinite, nonfinite_aux })
}

/// Candidates and their smoothed relative SURE over `region`; the least of them per pixel
/// of `out` goes to `hdr`.
fn select(pr: &Prepared, p: &AdaptiveParams, region: &Range<usize>, out: &Range<usize>, sums: &[f32], hdr: &mut [f32], choice: &mut [u8]) {
    let (w, pad) = (pr.width, pr.pad);
    let rows = region.len();
    // candidate values (4 x 3 planes) and scores (4 planes) for the region
    let mut cand = vec![0.0_f32; rows * CANDIDATES * 3 * w];
    let mut score = vec![0.0_f32; CANDIDATES * rows * w];
    for (ri, y) in region.clone().enumerate() {
        let srow = &sums[ri * SUMS * w..(ri + 1) * SUMS * w];
        let mu: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(MU + ch, y)[pad..pad + w]);
        let v: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(V + ch, y)[pad..pad + w]);
        let s: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(S + ch, y)[pad..pad + w]);
        let crow = &mut cand[ri * CANDIDATES * 3 * w..(ri + 1) * CANDIDATES * 3 * w];
        for x in 0..w {
            let mut lum0 = 0.0_f32;
            let mut sure = [0.0_f32; CANDIDATES];
            for c in 0..CANDIDATES {
                for ch in 0..3 {
                    let value = if c + 1 == CANDIDATES {
                        mu[ch][x]
                    } else {
                        let den = srow[(4 * c + 3) * w + x];
                        s[ch][x] * (srow[(4 * c + ch) * w + x] / den)
                    };
                    crow[(c * 3 + ch) * w + x] = value;
                    sure[c] += if c + 1 == CANDIDATES {
                        v[ch][x]
                    } else {
                        let den = srow[(4 * c + 3) * w + x];
                        let d = value - mu[ch][x];
                        d * d - v[ch][x] + 2.0 * v[ch][x] / den
                    };
                    if c == 0 {
                        lum0 += value;
                    }
                }
            }
            let lum0 = lum0 / 3.0;
            let norm = lum0 * lum0 + REL_EPS;
            for c in 0..CANDIDATES {
                score[(c * rows + ri) * w + x] = sure[c] / norm;
            }
        }
    }
    let smooth = box_mean(&score, CANDIDATES, rows, w, p.select_radius, region.start, out);
    for (oi, y) in out.clone().enumerate() {
        let ri = y - region.start;
        for x in 0..w {
            let mut best = 0;
            for c in 1..CANDIDATES {
                if smooth[(c * out.len() + oi) * w + x] < smooth[(best * out.len() + oi) * w + x] {
                    best = c;
                }
            }
            choice[oi * w + x] = best as u8;
            for ch in 0..3 {
                hdr[(oi * w + x) * 3 + ch] = cand[(ri * CANDIDATES * 3 + best * 3 + ch) * w + x];
            }
        }
    }
}

/// Mean over the (2r + 1)^2 window (positions clamped to `region`, which holds every row
/// within r of `out` that the image has) of `planes` planes of rows x w, for rows `out`.
fn box_mean(src: &[f32], planes: usize, rows: usize, w: usize, r: usize, first: usize, out: &Range<usize>) -> Vec<f32> {
    let norm = 1.0 / ((2 * r + 1) * (2 * r + 1)) as f32;
    let mut dst = vec![0.0_f32; planes * out.len() * w];
    let mut col = vec![0.0_f32; w];
    for pl in 0..planes {
        let plane = &src[pl * rows * w..(pl + 1) * rows * w];
        for (oi, y) in out.clone().enumerate() {
            col.fill(0.0);
            for n in -(r as isize)..=r as isize {
                let yy = (y as isize - first as isize + n).clamp(0, rows as isize - 1) as usize;
                for (acc, v) in col.iter_mut().zip(&plane[yy * w..(yy + 1) * w]) {
                    *acc += *v;
                }
            }
            let d = &mut dst[(pl * out.len() + oi) * w..(pl * out.len() + oi + 1) * w];
            for x in 0..w {
                let mut s = 0.0;
                for n in -(r as isize)..=r as isize {
                    s += col[(x as isize + n).clamp(0, w as isize - 1) as usize];
                }
                d[x] = s * norm;
            }
        }
    }
    dst
}
