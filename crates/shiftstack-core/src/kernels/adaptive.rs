//! Mode `adaptive` (docs/adaptive.md): beyond the paper.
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

use crate::error::{param, Result};
use crate::kernels::features::{normalise_depth, usable};
use crate::kernels::WEIGHT_MIN;
use crate::params::MAX_RADIUS;
use crate::stack::check_strip;
use crate::stack::StackView;
use crate::tonemap::Tonemap;
use crate::util::exec::Exec;
use crate::util::simd::{exp_neg, Isa};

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
/// Floor of a colour distance's variance sum, so that it is never 0.
const VAR_EPS: f32 = 1e-10;
/// Distances are clamped here before exp (exp_neg's range); the weight is then below
/// WEIGHT_MIN and becomes 0.
const MAX_DIST: f32 = 87.0;

impl AdaptiveParams {
    pub fn validate(&self) -> Result<()> {
        if self.search_radius > MAX_RADIUS {
            return Err(param(
                "search_radius",
                format!("{} is larger than the supported {MAX_RADIUS}", self.search_radius),
            ));
        }
        for (name, r) in [("patch_radius", self.patch_radius), ("select_radius", self.select_radius)] {
            if r > MAX_SMALL_RADIUS {
                return Err(param(name, format!("{r} is larger than the supported {MAX_SMALL_RADIUS}")));
            }
        }
        for (name, v) in [
            ("k_c", self.k_c[0]),
            ("k_c", self.k_c[1]),
            ("k_f", self.k_f),
            ("tau", self.tau),
            ("albedo_floor", self.albedo_floor),
        ] {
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

// Planes of the prepared image, each a row of W + 2 pad values (edge-replicated padding),
// stored row by row: all NPL planes of a row are contiguous.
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
    /// Row-major, then plane: row y's NPL planes are contiguous (one task per row fills them).
    data: Vec<f32>,
}

impl Prepared {
    fn stride(&self) -> usize {
        self.width + 2 * self.pad
    }

    /// Plane `p` of image row `y`, padding included.
    fn row(&self, p: usize, y: usize) -> &[f32] {
        let s = self.stride();
        let at = ((y - self.first_row) * NPL + p) * s;
        &self.data[at..at + s]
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

/// What every row task of a preparation reads besides its row: the stack, the
/// parameters, the depth's far plane and scale, and the planes' row stride and padding.
#[derive(Clone, Copy)]
struct RowSource<'s, 'a> {
    stack: &'s StackView<'a>,
    p: &'s AdaptiveParams,
    z_max: f32,
    depth_scale: f32,
    stride: usize,
    pad: usize,
}

/// Mean over the frames that cover each pixel of a row and the variance of that mean, as
/// the plain form (`tests::mean_var`) computes them one pixel at a time (the same operations in the same order,
/// so the same bits): `vals` holds the K frames' values of the row, frame after frame
/// (float32, exact in float64, and half the cache), of which frame j's columns `spans[j]`
/// are read; `mean` their sums in float64, added frame after frame from 0; `n` how many
/// frames cover each pixel.
#[inline(always)]
fn row_mean_var(vals: &[f32], spans: &[Range<usize>], n: &[f64], mean: &mut [f64], var: &mut [f64]) {
    mean.iter_mut().zip(n).for_each(|(m, n)| *m /= n);
    var.fill(0.0);
    for (frame, span) in vals.chunks_exact(mean.len()).zip(spans) {
        let (frame, m, s) = (&frame[span.clone()], &mean[span.clone()], &mut var[span.clone()]);
        for ((s, v), m) in s.iter_mut().zip(frame).zip(m) {
            let d = f64::from(*v) - m;
            *s += d * d;
        }
    }
    var.iter_mut().zip(n).for_each(|(s, n)| *s = if *n > 1.0 { *s / (n * (n - 1.0)) } else { 0.0 });
}

/// A row's values of three channels, each K frames x W (frame after frame), and their sums
/// over the frames, W each: what [`row_mean_var`] takes, filled one frame's row at a time.
struct Rows3 {
    vals: [Vec<f32>; 3],
    sums: [Vec<f64>; 3],
}

impl Rows3 {
    fn new(k: usize, w: usize) -> Self {
        Self { vals: std::array::from_fn(|_| vec![0.0; k * w]), sums: std::array::from_fn(|_| vec![0.0; w]) }
    }

    /// Reads columns `span` of frame j's row `src` (W pixels of 3 values) in one pass: each
    /// pixel's three values through `value`, stored and added to the sums.
    #[inline(always)]
    fn add_frame(
        &mut self,
        j: usize,
        src: &[f32],
        span: &Range<usize>,
        mut value: impl FnMut([f32; 3]) -> [f32; 3],
    ) {
        let w = self.sums[0].len();
        if j == 0 {
            self.sums.iter_mut().for_each(|s| s.fill(0.0));
        }
        let cols = j * w + span.start..j * w + span.end;
        let [v0, v1, v2] = &mut self.vals;
        let (v0, v1, v2) = (&mut v0[cols.clone()], &mut v1[cols.clone()], &mut v2[cols]);
        let [s0, s1, s2] = &mut self.sums;
        let (s0, s1, s2) = (&mut s0[span.clone()], &mut s1[span.clone()], &mut s2[span.clone()]);
        for (x, px) in src[3 * span.start..3 * span.end].chunks_exact(3).enumerate() {
            let v = value([px[0], px[1], px[2]]);
            (v0[x], v1[x], v2[x]) = (v[0], v[1], v[2]);
            s0[x] += f64::from(v[0]);
            s1[x] += f64::from(v[1]);
            s2[x] += f64::from(v[2]);
        }
    }
}

/// The columns of row y that each frame covers (the whole row without crops; empty where
/// a frame's crop misses the row), and how many frames cover each pixel.
fn row_cover(stack: &StackView, y: usize) -> (Vec<Range<usize>>, Vec<f64>) {
    let (w, k) = (stack.width, stack.frames);
    let Some(crops) = stack.crops else { return (vec![0..w; k], vec![k as f64; w]) };
    let spans: Vec<Range<usize>> = crops
        .iter()
        .map(|c| {
            let [x0, y0, x1, y1] = c.map(|v| v as usize);
            if (y0..y1).contains(&y) {
                x0..x1
            } else {
                0..0
            }
        })
        .collect();
    let mut n = vec![0.0_f64; w];
    for span in &spans {
        n[span.clone()].iter_mut().for_each(|c| *c += 1.0);
    }
    (spans, n)
}

/// Fills the planes of image row y (all but INV) from the frames; returns the replaced
/// colour samples and albedo/normal values. The frames are read a row at a time (streams
/// through memory instead of gathering a pixel's K samples from K frames), each frame's
/// row once per buffer, only the columns its crop covers: the values of the plain form,
/// which gathers them (`tests::prepare_row_per_pixel`).
#[inline(always)]
fn prepare_row_by_frames<'a>(src: &RowSource<'_, 'a>, y: usize, planes: &mut [f32]) -> (usize, usize) {
    let RowSource { stack, p, z_max, depth_scale, stride, pad } = *src;
    let (w, k) = (stack.width, stack.frames);
    // frame j's row y of a buffer of `ch` values a pixel
    let row = |buf: &'a [f32], j: usize, ch: usize| -> &'a [f32] {
        let at = stack.pixel(j, 0, y) * ch;
        &buf[at..at + ch * w]
    };
    let plane = |pl: usize| pl * stride + pad..pl * stride + pad + w;
    let (spans, n) = row_cover(stack, y);
    let (mut bad, mut bad_aux) = (0, 0);
    let mut three = Rows3::new(k, w);
    let mut var = vec![0.0_f64; w];
    let mut fv = vec![[0.0_f64; 3]; w];
    let finite = |a: f32, bad: &mut usize| {
        *bad += usize::from(!a.is_finite());
        if a.is_finite() {
            a
        } else {
            0.0
        }
    };
    for (f, buf) in [stack.albedo, stack.normal].into_iter().enumerate() {
        for (j, span) in spans.iter().enumerate() {
            three.add_frame(j, row(buf, j, 3), span, |c| c.map(|a| finite(a, &mut bad_aux)));
        }
        for ch in 0..3 {
            let mean = &mut three.sums[ch];
            row_mean_var(&three.vals[ch], &spans, &n, mean, &mut var);
            set(&mut planes[plane(FEAT + 3 * f + ch)], mean.iter().map(|m| *m as f32));
            fv.iter_mut().zip(&var).for_each(|(s, v)| s[f] += v / 3.0);
        }
    }
    // depth, in the first channel's buffers
    let (vals, mean) = (&mut three.vals[0], &mut three.sums[0]);
    mean.fill(0.0);
    for (j, (dst, span)) in vals.chunks_exact_mut(w).zip(&spans).enumerate() {
        let (dst, m, d) =
            (&mut dst[span.clone()], &mut mean[span.clone()], &row(stack.depth, j, 1)[span.clone()]);
        for ((v, m), d) in dst.iter_mut().zip(m).zip(d) {
            *v = normalise_depth(*d, depth_scale, z_max);
            *m += f64::from(*v);
        }
    }
    row_mean_var(vals, &spans, &n, mean, &mut var);
    set(&mut planes[plane(FEAT + 6)], mean.iter().map(|m| *m as f32));
    fv.iter_mut().zip(&var).for_each(|(s, v)| s[2] = *v);
    // a sample with an unusable channel counts as 0 in all three
    for (j, span) in spans.iter().enumerate() {
        three.add_frame(j, row(stack.color, j, 3), span, |c| {
            let ok = usable(c[0]) & usable(c[1]) & usable(c[2]);
            bad += usize::from(!ok);
            if ok {
                c
            } else {
                [0.0; 3]
            }
        });
    }
    for ch in 0..3 {
        let mean = &mut three.sums[ch];
        row_mean_var(&three.vals[ch], &spans, &n, mean, &mut var);
        let s: Vec<f64> = planes[plane(FEAT + ch)].iter().map(|a| a.max(p.albedo_floor) as f64).collect();
        set(&mut planes[plane(MU + ch)], mean.iter().map(|m| *m as f32));
        set(&mut planes[plane(V + ch)], var.iter().map(|v| *v as f32));
        set(&mut planes[plane(S + ch)], s.iter().map(|s| *s as f32));
        set(&mut planes[plane(E + ch)], mean.iter().zip(&s).map(|(m, s)| (m / s) as f32));
        set(&mut planes[plane(VE + ch)], var.iter().zip(&s).map(|(v, s)| (v / (s * s)) as f32));
    }
    for f in 0..3 {
        set(&mut planes[plane(FV + f)], fv.iter().map(|s| s[f] as f32));
    }
    (bad, bad_aux)
}

/// Writes `values` into a plane's row.
#[inline(always)]
fn set(row: &mut [f32], values: impl Iterator<Item = f32>) {
    row.iter_mut().zip(values).for_each(|(o, v)| *o = v);
}

/// [`prepare_row_by_frames`] compiled for an instruction set (no fused multiply-add, so
/// the same bits on every path).
fn prepare_row_by_frames_isa(isa: Isa, src: &RowSource, y: usize, planes: &mut [f32]) -> (usize, usize) {
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    #[target_feature(enable = "avx2")]
    unsafe fn avx2(src: &RowSource, y: usize, planes: &mut [f32]) -> (usize, usize) {
        prepare_row_by_frames(src, y, planes)
    }
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    #[target_feature(enable = "avx512f")]
    unsafe fn avx512(src: &RowSource, y: usize, planes: &mut [f32]) -> (usize, usize) {
        prepare_row_by_frames(src, y, planes)
    }
    match isa {
        // SAFETY: `Isa::Avx2` / `Isa::Avx512` come from `Exec::kernel_path`, which gives only
        // supported paths.
        #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
        Isa::Avx2 => unsafe { avx2(src, y, planes) },
        #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
        Isa::Avx512 => unsafe { avx512(src, y, planes) },
        _ => prepare_row_by_frames(src, y, planes),
    }
}

/// Copies a plane row's first and last values into its padding.
fn replicate_edges(row: &mut [f32], pad: usize, w: usize) {
    let (first, last) = (row[pad], row[pad + w - 1]);
    row[..pad].fill(first);
    row[pad + w..].fill(last);
}

/// How a row task fills a row's planes: [`prepare_row_by_frames_isa`], or the plain form
/// the tests hold it to.
type FillRow = fn(Isa, &RowSource, usize, &mut [f32]) -> (usize, usize);

/// Means, variances and demodulation of every row of the view, one task per row, each
/// filled by `fill`; counts replaced values of rows `counted`.
#[allow(clippy::too_many_arguments)]
fn prepare(
    stack: &StackView,
    p: &AdaptiveParams,
    z_max: f32,
    depth_scale: f32,
    counted: &Range<usize>,
    fill: FillRow,
    exec: &Exec,
) -> Result<(Prepared, usize, usize)> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let isa = exec.kernel_path().isa();
    let (w, rows) = (stack.width, stack.height);
    let pad = p.search_radius + p.patch_radius;
    let stride = w + 2 * pad;
    let mut pr = Prepared { first_row: stack.first_row, rows, width: w, pad, data: Vec::new() };
    crate::util::pages::sized(&mut pr.data, NPL * rows * stride);
    let (bad, bad_aux) = (AtomicUsize::new(0), AtomicUsize::new(0));
    let src = RowSource { stack, p, z_max, depth_scale, stride, pad };
    exec.for_each_row(&mut pr.data, NPL * stride, |i, planes| {
        let y = stack.first_row + i;
        let (b, a) = fill(isa, &src, y, planes);
        if counted.contains(&y) {
            bad.fetch_add(b, Ordering::Relaxed);
            bad_aux.fetch_add(a, Ordering::Relaxed);
        }
        // Planes read at neighbours q need their padding; INV (filled below) is read at p only.
        for pl in 0..INV {
            replicate_edges(&mut planes[pl * stride..(pl + 1) * stride], pad, w);
        }
    })?;
    // INV needs the neighbouring rows' means: computed from the finished planes, then stored.
    let mut inv = vec![0.0_f32; rows * 3 * w];
    let image_height = stack.image_height;
    {
        let pr = &pr;
        exec.for_each_row(&mut inv, 3 * w, |i, out| {
            feature_normalisers(pr, image_height, p, pr.first_row + i, out)
        })?;
    }
    for (i, src) in inv.chunks_exact(3 * w).enumerate() {
        for f in 0..3 {
            let at = (i * NPL + INV + f) * stride;
            let row = &mut pr.data[at..at + stride];
            row[pad..pad + w].copy_from_slice(&src[f * w..(f + 1) * w]);
        }
    }
    Ok((pr, bad.into_inner(), bad_aux.into_inner()))
}

/// Row y's INV values, 3 x W: 1 / (k_f^2 max(tau, variance, squared gradient)), gradients
/// by central differences (one-sided at the image's borders, as numpy.gradient; at a
/// strip's border that is not the image's, one-sided too: those rows are halo, never output).
/// A channel's row at a time, each pixel's sum over its channels in channel order (the
/// same bits as `tests::feature_normalisers_per_pixel`).
fn feature_normalisers(pr: &Prepared, image_height: usize, p: &AdaptiveParams, y: usize, out: &mut [f32]) {
    let (w, pad) = (pr.width, pr.pad);
    let rows = pr.first_row..pr.first_row + pr.rows;
    let k2 = p.k_f * p.k_f;
    let (up, down) = (y.saturating_sub(1).max(rows.start), (y + 1).min(rows.end - 1).min(image_height - 1));
    let dy_scale = if down - up == 2 { 0.5 } else { 1.0 };
    let mut g2 = vec![0.0_f32; w];
    let mut gx = vec![0.0_f32; w];
    for (f, (plane, n)) in FEATURES.into_iter().enumerate() {
        g2.fill(0.0);
        for ch in plane..plane + n {
            let mid = &pr.row(ch, y)[pad..pad + w];
            if w > 1 {
                gx[0] = mid[1] - mid[0];
                gx[w - 1] = mid[w - 1] - mid[w - 2];
                for ((g, l), r) in gx[1..w - 1].iter_mut().zip(mid).zip(&mid[2..]) {
                    *g = (r - l) * 0.5;
                }
            }
            if down > up {
                let (above, below) = (&pr.row(ch, up)[pad..pad + w], &pr.row(ch, down)[pad..pad + w]);
                for (((s, gx), a), b) in g2.iter_mut().zip(&gx).zip(above).zip(below) {
                    let gy = (b - a) * dy_scale;
                    *s += gx * gx + gy * gy;
                }
            } else {
                g2.iter_mut().zip(&gx).for_each(|(s, gx)| *s += gx * gx);
            }
        }
        let fv = &pr.row(FV + f, y)[pad..pad + w];
        for ((o, s), fv) in out[f * w..(f + 1) * w].iter_mut().zip(&g2).zip(fv) {
            let g = s / n as f32;
            *o = 1.0 / (k2 * p.tau.max(fv.max(g)));
        }
    }
}

/// Sums of one band: for candidates 0..3, numerator RGB and denominator; rows x 12 x W.
const SUMS: usize = 12;

/// The colour term of one row for offset (dy, dx), before its scale k_c^2, written into
/// `t` (W + 2f values: the row's W values with f replicated at either end, for the patch).
#[inline(always)]
fn colour_terms(pr: &Prepared, p: &AdaptiveParams, y: usize, yq: usize, dx: isize, t: &mut [f32]) {
    let (w, pad, f) = (pr.width, pr.pad, p.patch_radius);
    let qs = (pad as isize + dx) as usize;
    let alpha = p.alpha;
    let a0 = &mut t[f..f + w];
    a0.fill(0.0);
    for ch in 0..3 {
        let ep = &pr.row(E + ch, y)[pad..pad + w];
        let vp = &pr.row(VE + ch, y)[pad..pad + w];
        let eq = &pr.row(E + ch, yq)[qs..qs + w];
        let vq = &pr.row(VE + ch, yq)[qs..qs + w];
        for i in 0..w {
            // E[(e_p - e_q)^2] = (true difference)^2 + ve_p + ve_q for independent noise:
            // subtracting alpha (ve_p + ve_q) leaves an estimate of the squared difference.
            let d = ep[i] - eq[i];
            let b = vp[i] + vq[i];
            a0[i] += (d * d - alpha * b) / b.max(VAR_EPS);
        }
    }
    for v in a0.iter_mut() {
        *v /= 3.0;
    }
    replicate_edges(t, f, w);
}

struct BandScratch {
    /// Colour terms of one row, with f replicated values at either end.
    t: Vec<f32>,
    /// Their patch-row sums (horizontal box) for the band's rows +- f: rows x W.
    h: Vec<f32>,
    /// Patch means of the row being weighed.
    dist: Vec<f32>,
    phi: Vec<f32>,
    /// Weights of one candidate for the row being weighed.
    weights: Vec<f32>,
}

impl BandScratch {
    fn new() -> Self {
        Self { t: Vec::new(), h: Vec::new(), dist: Vec::new(), phi: Vec::new(), weights: Vec::new() }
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
    for (i, v) in phi.iter_mut().enumerate().skip(start) {
        *v = chunk_distance::<1>(&p_rows, &q_rows, i)[0];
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

/// Adds weight exp(-max(dist / k_c^2, phi)) (or exp(-phi) without `dist`) times e_q to one
/// candidate's sums (numerator RGB planes, then the denominator, each W long); weights of
/// columns outside `valid` are 0. The weights go through `wbuf` first: loops with one
/// store stream each vectorise. Weights below `WEIGHT_MIN` are 0, as in the paper's
/// kernel: tiny weights times small colours are denormal floats, whose arithmetic is many
/// times slower (a real 256 px stack took 3.4x as long as without the floor).
#[inline(always)]
fn accumulate(
    cand: &mut [f32],
    valid: &Range<usize>,
    dist: Option<(&[f32], f32)>,
    phi: &[f32],
    e: [&[f32]; 3],
    wbuf: &mut [f32],
) {
    let n = phi.len();
    let wb = &mut wbuf[..n];
    match dist {
        Some((dc, inv_k2)) => {
            let dc = &dc[..n];
            for i in 0..n {
                let wgt = exp_neg(-(dc[i] * inv_k2).max(phi[i]).min(MAX_DIST));
                wb[i] = if wgt >= WEIGHT_MIN { wgt } else { 0.0 };
            }
        }
        None => {
            for i in 0..n {
                let wgt = exp_neg(-phi[i].min(MAX_DIST));
                wb[i] = if wgt >= WEIGHT_MIN { wgt } else { 0.0 };
            }
        }
    }
    wb[..valid.start].fill(0.0);
    wb[valid.end..].fill(0.0);
    for (ch, acc) in cand.chunks_exact_mut(n).enumerate() {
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
fn band_sums(
    pr: &Prepared,
    p: &AdaptiveParams,
    h: usize,
    band: Range<usize>,
    sc: &mut BandScratch,
    sums: &mut [f32],
) {
    let (w, pad, f, r) = (pr.width, pr.pad, p.patch_radius, p.search_radius as isize);
    let tw = w + 2 * f;
    let t_first = band.start.saturating_sub(f);
    let t_last = (band.end + f).min(h); // exclusive
    sc.t.resize(tw, 0.0);
    sc.h.resize((t_last - t_first) * w, 0.0);
    sc.dist.resize(w, 0.0);
    sc.phi.resize(w, 0.0);
    sc.weights.resize(w, 0.0);
    let norm = 1.0 / ((2 * f + 1) * (2 * f + 1)) as f32;
    let inv_k2 = p.k_c.map(|k| 1.0 / (k * k));
    sums.fill(0.0);
    for dy in -r..=r {
        for dx in -r..=r {
            // patch-row sums of the colour terms of every row the band's patches touch
            for (i, y) in (t_first..t_last).enumerate() {
                let yq = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                colour_terms(pr, p, y, yq, dx, &mut sc.t);
                let hr = &mut sc.h[i * w..(i + 1) * w];
                hr.copy_from_slice(&sc.t[..w]);
                for m in 1..=2 * f {
                    for (acc, v) in hr.iter_mut().zip(&sc.t[m..m + w]) {
                        *acc += *v;
                    }
                }
            }
            // columns x whose neighbour x + dx is inside the image
            let (x0, x1) = ((-dx).max(0), w as isize - dx.max(0));
            if x1 <= x0 {
                continue;
            }
            // Whole rows, the weights of columns outside [x0, x1) set to 0: loops of one
            // length W (no remainders of varying length); the padding keeps reads in bounds.
            let valid = x0 as usize..x1 as usize;
            for (bi, y) in band.clone().enumerate() {
                let yq = y as isize + dy;
                if yq < 0 || yq >= h as isize {
                    continue;
                }
                let yq = yq as usize;
                // patch means: the patch-row sums of rows y-f..=y+f (clamped)
                for n_ in -(f as isize)..=f as isize {
                    let ty = (y as isize + n_).clamp(0, h as isize - 1) as usize - t_first;
                    let src = &sc.h[ty * w..(ty + 1) * w];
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
                let qs = (pad as isize + dx) as usize;
                feature_distance(pr, y, yq, pad, qs, w, &mut sc.phi);
                let phi = &sc.phi[..w];
                let e: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(E + ch, yq)[qs..qs + w]);
                let out = &mut sums[bi * SUMS * w..(bi + 1) * SUMS * w];
                let (c0, rest) = out.split_at_mut(4 * w);
                let (c1, c2) = rest.split_at_mut(4 * w);
                let dist = &sc.dist[..w];
                accumulate(c0, &valid, Some((dist, inv_k2[0])), phi, e, &mut sc.weights);
                accumulate(c1, &valid, Some((dist, inv_k2[1])), phi, e, &mut sc.weights);
                accumulate(c2, &valid, None, phi, e, &mut sc.weights);
            }
        }
    }
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma")]
unsafe fn band_sums_avx2(
    pr: &Prepared,
    p: &AdaptiveParams,
    h: usize,
    band: Range<usize>,
    sc: &mut BandScratch,
    sums: &mut [f32],
) {
    band_sums(pr, p, h, band, sc, sums)
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f")]
unsafe fn band_sums_avx512(
    pr: &Prepared,
    p: &AdaptiveParams,
    h: usize,
    band: Range<usize>,
    sc: &mut BandScratch,
    sums: &mut [f32],
) {
    band_sums(pr, p, h, band, sc, sums)
}

fn band_sums_isa(
    isa: Isa,
    pr: &Prepared,
    p: &AdaptiveParams,
    h: usize,
    band: Range<usize>,
    sc: &mut BandScratch,
    sums: &mut [f32],
) {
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
const ADAPTIVE_BAND: usize = 16;

/// The prepared planes of mode adaptive for a strip (per pixel means, variances,
/// demodulation and feature normalisers), and the rows whose window sums the choice needs:
/// what a kernel on another device reads. Layout: `data()[((y - first_row) * PLANES + plane)
/// * stride + pad + x]` for image row y and column x (padding replicates the row's edges).
pub struct AdaptivePlanes {
    pr: Prepared,
    out: Range<usize>,
    region: Range<usize>,
    image_height: usize,
    frames: usize,
    nonfinite: usize,
    nonfinite_aux: usize,
}

/// Planes per row of [`AdaptivePlanes`].
pub const PLANES: usize = NPL;
/// Window sums per pixel: for candidates 0..3, the weighted sum of e (RGB) and of the
/// weights; row-major by region row, then sum, then column.
pub const SUM_PLANES: usize = SUMS;
/// First plane of the demodulated colour (3), its variance (3), and of the features,
/// their variances and normalisers, for a kernel written elsewhere.
pub const PLANE_E: usize = E;
pub const PLANE_VE: usize = VE;
pub const PLANE_FEAT: usize = FEAT;
pub const PLANE_FV: usize = FV;
pub const PLANE_INV: usize = INV;
/// First plane of the mean colour (3), its variance (3) and the demodulation scale (3):
/// what the choice reads.
pub const PLANE_MU: usize = MU;
pub const PLANE_V: usize = V;
pub const PLANE_S: usize = S;
/// The choice's relative-error normaliser: (luminance^2 + this).
pub const CHOICE_REL_EPS: f32 = REL_EPS;
/// Colour distances below this variance sum use it instead; distances are clamped here
/// before exp.
pub const COLOUR_VAR_EPS: f32 = VAR_EPS;
pub const DIST_MAX: f32 = MAX_DIST;

impl AdaptivePlanes {
    pub fn data(&self) -> &[f32] {
        &self.pr.data
    }
    pub fn stride(&self) -> usize {
        self.pr.stride()
    }
    pub fn pad(&self) -> usize {
        self.pr.pad
    }
    pub fn first_row(&self) -> usize {
        self.pr.first_row
    }
    pub fn width(&self) -> usize {
        self.pr.width
    }
    pub fn image_height(&self) -> usize {
        self.image_height
    }
    /// Image rows of the result.
    pub fn out(&self) -> Range<usize> {
        self.out.clone()
    }
    /// Image rows whose window sums [`adaptive_finish`] needs (the output rows and the
    /// choice's window around them); empty with fewer than two frames.
    pub fn region(&self) -> Range<usize> {
        if self.frames < 2 {
            self.out.start..self.out.start
        } else {
            self.region.clone()
        }
    }
}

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
    let planes = adaptive_prepare(stack, p, z_max, depth_scale, out, exec)?;
    let sums = adaptive_sums(&planes, p, exec)?;
    adaptive_finish(&planes, p, tonemap, &sums, exec)
}

/// The planes of rows `out` of a strip (the first step of [`adaptive_rows`]).
pub fn adaptive_prepare(
    stack: &StackView,
    p: &AdaptiveParams,
    z_max: f32,
    depth_scale: f32,
    out: Range<usize>,
    exec: &Exec,
) -> Result<AdaptivePlanes> {
    p.validate()?;
    check_strip(stack, &out, p.halo(), depth_scale, "mode adaptive on")?;
    let h = stack.image_height;
    let (pr, nonfinite, nonfinite_aux) =
        prepare(stack, p, z_max, depth_scale, &out, prepare_row_by_frames_isa, exec)?;
    let region = out.start.saturating_sub(p.select_radius)..(out.end + p.select_radius).min(h);
    Ok(AdaptivePlanes { pr, out, region, image_height: h, frames: stack.frames, nonfinite, nonfinite_aux })
}

/// The window sums of the planes' region on the CPU (the second step; a GPU kernel
/// computes the same).
pub fn adaptive_sums(planes: &AdaptivePlanes, p: &AdaptiveParams, exec: &Exec) -> Result<Vec<f32>> {
    let region = planes.region();
    let (w, h) = (planes.width(), planes.image_height);
    let mut sums = vec![0.0_f32; region.len() * SUMS * w];
    if region.is_empty() {
        return Ok(sums);
    }
    // Mode adaptive has no reference-only path: every instruction set gives the same bits.
    let isa = exec.kernel_path().isa();
    let bands: Vec<Range<usize>> =
        region.clone().step_by(ADAPTIVE_BAND).map(|y| y..(y + ADAPTIVE_BAND).min(region.end)).collect();
    let tasks: Vec<&mut [f32]> = sums.chunks_mut(ADAPTIVE_BAND * SUMS * w).collect();
    exec.start(region.len());
    exec.for_each_task(tasks, BandScratch::new, |sc, b, chunk| {
        band_sums_isa(isa, &planes.pr, p, h, bands[b].clone(), sc, chunk);
        bands[b].clone().for_each(|_| exec.step());
    })?;
    Ok(sums)
}

/// The per-pixel choice and the result from the window sums (the last step): `sums` as
/// [`adaptive_sums`] makes them, for the planes' region.
pub fn adaptive_finish(
    planes: &AdaptivePlanes,
    p: &AdaptiveParams,
    tonemap: &Tonemap,
    sums: &[f32],
    exec: &Exec,
) -> Result<AdaptiveOut> {
    let (pr, out, w) = (&planes.pr, planes.out.clone(), planes.width());
    let region = planes.region();
    if sums.len() != region.len() * SUMS * w {
        return Err(crate::error::Error::BufferSize {
            buffer: "sums",
            actual: sums.len(),
            expected: region.len() * SUMS * w,
            shape: format!("{} x {SUMS} x {w}", region.len()),
        });
    }
    let pixels = out.len() * w;
    let mut hdr = vec![0.0_f32; pixels * 3];
    let mut choice = vec![CANDIDATES as u8 - 1; pixels];
    if planes.frames < 2 {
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
        select(pr, p, &region, &out, sums, &mut hdr, &mut choice, exec)?;
    }
    adaptive_finish_chosen(planes, tonemap, hdr, choice)
}

/// The result from each output pixel's chosen value (HDR, RGB) and candidate, made
/// elsewhere (a GPU kernel): the tone-mapped copy and the planes' sanitising counts added.
pub fn adaptive_finish_chosen(
    planes: &AdaptivePlanes,
    tonemap: &Tonemap,
    hdr: Vec<f32>,
    choice: Vec<u8>,
) -> Result<AdaptiveOut> {
    let pixels = planes.out.len() * planes.width();
    for (buffer, actual, expected) in [("hdr", hdr.len(), pixels * 3), ("choice", choice.len(), pixels)] {
        if actual != expected {
            return Err(crate::error::Error::BufferSize {
                buffer,
                actual,
                expected,
                shape: format!("{} x {}", planes.out.len(), planes.width()),
            });
        }
    }
    let mut ldr = vec![0.0_f32; hdr.len()];
    tonemap.map_slice(&hdr, &mut ldr);
    Ok(AdaptiveOut { hdr, ldr, choice, nonfinite: planes.nonfinite, nonfinite_aux: planes.nonfinite_aux })
}

/// Candidates and their smoothed relative SURE over `region`; the least of them per pixel
/// of `out` goes to `hdr`. Row by row in parallel (each value in a fixed order).
#[allow(clippy::too_many_arguments)]
fn select(
    pr: &Prepared,
    p: &AdaptiveParams,
    region: &Range<usize>,
    out: &Range<usize>,
    sums: &[f32],
    hdr: &mut [f32],
    choice: &mut [u8],
    exec: &Exec,
) -> Result<()> {
    let (w, pad) = (pr.width, pr.pad);
    // per region row: candidate values (4 x 3 planes of W), then their scores (4 of W)
    const ROW: usize = CANDIDATES * 3 + CANDIDATES;
    let mut rows_buf = vec![0.0_f32; region.len() * ROW * w];
    exec.for_each_row(&mut rows_buf, ROW * w, |ri, buf| {
        let y = region.start + ri;
        let srow = &sums[ri * SUMS * w..(ri + 1) * SUMS * w];
        let mu: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(MU + ch, y)[pad..pad + w]);
        let v: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(V + ch, y)[pad..pad + w]);
        let s: [&[f32]; 3] = std::array::from_fn(|ch| &pr.row(S + ch, y)[pad..pad + w]);
        let (crow, score) = buf.split_at_mut(CANDIDATES * 3 * w);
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
                score[c * w + x] = sure[c] / norm;
            }
        }
    })?;
    // per output row: the window means of the scores, the least, its value (RGB) and index
    let r = p.select_radius as isize;
    let norm = 1.0 / ((2 * r + 1) * (2 * r + 1)) as f32;
    let mut picked = vec![0.0_f32; out.len() * 4 * w];
    exec.for_each_row(&mut picked, 4 * w, |oi, dst| {
        let ri = out.start + oi - region.start;
        let mut col = vec![0.0_f32; w];
        let mut best_score = vec![f32::INFINITY; w];
        let mut best = vec![0_usize; w];
        for c in 0..CANDIDATES {
            col.fill(0.0);
            for n in -r..=r {
                let yy = (ri as isize + n).clamp(0, region.len() as isize - 1) as usize;
                let sc = &rows_buf[(yy * ROW + CANDIDATES * 3 + c) * w..][..w];
                for (acc, v) in col.iter_mut().zip(sc) {
                    *acc += *v;
                }
            }
            for x in 0..w {
                let mut s = 0.0;
                for n in -r..=r {
                    s += col[(x as isize + n).clamp(0, w as isize - 1) as usize];
                }
                // strictly less: ties keep the earlier candidate
                if s * norm < best_score[x] {
                    best_score[x] = s * norm;
                    best[x] = c;
                }
            }
        }
        let crow = &rows_buf[ri * ROW * w..];
        for x in 0..w {
            for ch in 0..3 {
                dst[x * 3 + ch] = crow[(best[x] * 3 + ch) * w + x];
            }
            dst[3 * w + x] = best[x] as f32;
        }
    })?;
    for (oi, src) in picked.chunks_exact(4 * w).enumerate() {
        hdr[oi * 3 * w..(oi + 1) * 3 * w].copy_from_slice(&src[..3 * w]);
        for x in 0..w {
            choice[oi * w + x] = src[3 * w + x] as u8;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::{synthetic, Rng};

    /// Mean over frames and the variance of that mean (sample variance / K), in f64.
    fn mean_var(values: &[f64]) -> (f64, f64) {
        let k = values.len() as f64;
        let m = values.iter().fold(0.0, |s, v| s + v) / k;
        let ss: f64 = values.iter().map(|v| (v - m) * (v - m)).sum();
        (m, if values.len() > 1 { ss / (k * (k - 1.0)) } else { 0.0 })
    }

    /// The plain form of [`prepare_row_by_frames`]: each pixel's samples gathered from the
    /// frames that cover it, their means and variances in float64 (`mean_var`).
    fn prepare_row_per_pixel(_: Isa, src: &RowSource, y: usize, planes: &mut [f32]) -> (usize, usize) {
        let RowSource { stack, p, z_max, depth_scale, stride, pad } = *src;
        let (w, k) = (stack.width, stack.frames);
        let (mut bad, mut bad_aux) = (0, 0);
        let mut vals = vec![0.0_f64; k];
        let mut col = vec![[0.0_f64; 3]; k];
        // the frames that cover the pixel (all of them unless the stack has crops)
        let mut seen: Vec<usize> = (0..k).collect();
        for x in 0..w {
            if stack.crops.is_some() {
                seen.clear();
                seen.extend((0..k).filter(|&j| stack.covers(j, x, y)));
            }
            let n = seen.len();
            let (vals, col) = (&mut vals[..n], &mut col[..n]);
            let mut out = [0.0_f32; NPL];
            for (&j, cj) in seen.iter().zip(col.iter_mut()) {
                let i = stack.pixel(j, x, y);
                let c = &stack.color[i * 3..i * 3 + 3];
                let ok = c.iter().all(|v| usable(*v));
                bad += usize::from(!ok);
                *cj = if ok { [c[0] as f64, c[1] as f64, c[2] as f64] } else { [0.0; 3] };
            }
            let mut fv = [0.0_f64; 3];
            for (f, buf) in [stack.albedo, stack.normal].into_iter().enumerate() {
                for ch in 0..3 {
                    for (&j, v) in seen.iter().zip(vals.iter_mut()) {
                        let a = buf[stack.pixel(j, x, y) * 3 + ch];
                        bad_aux += usize::from(!a.is_finite());
                        *v = if a.is_finite() { a as f64 } else { 0.0 };
                    }
                    let (m, var) = mean_var(vals);
                    out[FEAT + 3 * f + ch] = m as f32;
                    fv[f] += var / 3.0;
                }
            }
            for (&j, v) in seen.iter().zip(vals.iter_mut()) {
                *v = normalise_depth(stack.depth[stack.pixel(j, x, y)], depth_scale, z_max) as f64;
            }
            let (m, var) = mean_var(vals);
            out[FEAT + 6] = m as f32;
            fv[2] = var;
            for ch in 0..3 {
                for (v, c) in vals.iter_mut().zip(col.iter()) {
                    *v = c[ch];
                }
                let (m, var) = mean_var(vals);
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
                planes[pl * stride + pad + x] = *v;
            }
        }
        (bad, bad_aux)
    }

    /// The normalisers one pixel at a time, each gradient from its neighbours: the plain
    /// form of `feature_normalisers`.
    fn feature_normalisers_per_pixel(
        pr: &Prepared,
        image_height: usize,
        p: &AdaptiveParams,
        y: usize,
    ) -> Vec<f32> {
        let (w, pad) = (pr.width, pr.pad);
        let rows = pr.first_row..pr.first_row + pr.rows;
        let k2 = p.k_f * p.k_f;
        let (up, down) =
            (y.saturating_sub(1).max(rows.start), (y + 1).min(rows.end - 1).min(image_height - 1));
        let dy_scale = if down - up == 2 { 0.5 } else { 1.0 };
        let mut out = vec![0.0; 3 * w];
        for (f, (plane, n)) in FEATURES.into_iter().enumerate() {
            for x in 0..w {
                let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
                let dx_scale = if r - l == 2 { 0.5 } else { 1.0 };
                let mut g2 = 0.0_f32;
                for ch in plane..plane + n {
                    let row = |yy: usize, xx: usize| pr.row(ch, yy)[pad + xx];
                    let gx = if r > l { (row(y, r) - row(y, l)) * dx_scale } else { 0.0 };
                    let gy = if down > up { (row(down, x) - row(up, x)) * dy_scale } else { 0.0 };
                    g2 += gx * gx + gy * gy;
                }
                let fv = pr.row(FV + f, y)[pad + x];
                out[f * w + x] = 1.0 / (k2 * p.tau.max(fv.max(g2 / n as f32)));
            }
        }
        out
    }

    /// Rows of channels give each pixel's normalisers bit for bit, at every border of
    /// images and strips (one and two columns and rows included).
    #[test]
    fn feature_normalisers_equal_the_per_pixel_form() {
        for (k, h, w, seed) in [(3, 7, 9, 1), (2, 1, 5, 2), (2, 4, 1, 3), (4, 5, 2, 4), (1, 2, 3, 5)] {
            let s = synthetic(k, h, w, seed);
            let p = AdaptiveParams { search_radius: 2, select_radius: 1, ..Default::default() };
            let scale = crate::depth_scale(&s.depth);
            for rows in [0..h, h / 2..h, 0..h.div_ceil(2)] {
                let part = s.rows(rows.clone());
                let strip = part.view().strip_of(rows.start, h).unwrap();
                let (pr, _, _) =
                    prepare(&strip, &p, 0.1, scale, &rows, prepare_row_by_frames_isa, &Exec::SERIAL).unwrap();
                for y in rows.clone() {
                    let mut got = vec![0.0; 3 * w];
                    feature_normalisers(&pr, h, &p, y, &mut got);
                    let want = feature_normalisers_per_pixel(&pr, h, &p, y);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&got), bits(&want), "K={k} {w}x{h} rows {rows:?} y {y}");
                }
            }
        }
    }

    /// Reading rows of frames gives the planes and counts of gathering each pixel's samples,
    /// bit for bit: random values over a wide range, signed zeros, every kind of bad value,
    /// one frame and many, single columns, strips, random crops.
    #[test]
    fn rows_of_frames_give_the_per_pixel_planes() {
        for (k, h, w, seed) in [(1, 5, 7, 1), (2, 9, 1, 2), (3, 11, 13, 3), (16, 6, 9, 4), (5, 4, 33, 5)] {
            let mut s = synthetic(k, h, w, seed);
            let mut rng = Rng(seed + 100);
            for buf in [&mut s.color, &mut s.albedo, &mut s.normal, &mut s.depth] {
                for v in buf.iter_mut() {
                    *v = match (rng.next() * 40.0) as u32 {
                        0 => f32::NAN,
                        1 => f32::INFINITY,
                        2 => -f32::INFINITY,
                        3 => -0.0,
                        4 => 3.0e38,
                        5 => -1.0e5 * rng.next(),
                        _ => (rng.next() - 0.2) * 10f32.powi((rng.next() * 8.0) as i32 - 4),
                    };
                }
            }
            // frame 0 covers the image, the others random windows (some a single pixel)
            let mut crops = vec![[0, 0, w as u32, h as u32]];
            for _ in 1..k {
                let span = |n: usize, rng: &mut Rng| {
                    let a = (rng.next() * n as f32) as u32 % n as u32;
                    [a, a + 1 + (rng.next() * (n as u32 - a) as f32) as u32 % (n as u32 - a)]
                };
                let ([x0, x1], [y0, y1]) = (span(w, &mut rng), span(h, &mut rng));
                crops.push([x0, y0, x1, y1]);
            }
            let p = AdaptiveParams { search_radius: 2, select_radius: 1, ..Default::default() };
            let scale = crate::depth_scale(&s.depth);
            for rows in [0..h, 1..h.min(4)] {
                let part = s.rows(rows.clone());
                let whole = part.view().strip_of(rows.start, h).unwrap();
                for strip in [whole, whole.with_crops(&crops).unwrap()] {
                    for threads in [1, 2] {
                        let exec = Exec::with_threads(threads);
                        let (a, bad_a, aux_a) =
                            prepare(&strip, &p, 0.1, scale, &rows, prepare_row_per_pixel, &exec).unwrap();
                        let (b, bad_b, aux_b) =
                            prepare(&strip, &p, 0.1, scale, &rows, prepare_row_by_frames_isa, &exec).unwrap();
                        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        let crops = strip.crops.is_some();
                        assert_eq!(bits(&a.data), bits(&b.data), "K={k} {w}x{h} rows {rows:?} crops {crops}");
                        assert_eq!((bad_a, aux_a), (bad_b, aux_b));
                        assert!(bad_a > 0 && aux_a > 0);
                    }
                }
            }
        }
    }
}
