//! Mode ensemble's arithmetic (docs/ensemble.md): per pixel, the weights of several
//! denoisers' results ("members") that minimise the dual-buffer error of Zheng, Zheng, Xu
//! and Yan, "Ensemble Denoising for Monte Carlo Renderings" (2021). Each member has run on
//! two halves of the frames, A and B, whose noise is independent; `w . D_A - Y_B` is then
//! the error of a blend of half A's results against half B's plain average, whose expected
//! square is the blend's squared error plus a constant (the average's variance). Unlike the
//! paper, which solves every pixel alone and smooths the noisy weights afterwards with a
//! cross-bilateral filter, the normal equations are summed over a Gaussian window before
//! one solve on the simplex per pixel: the window is where the estimate's noise averages
//! out, and a pixel's weights are the best blend for the region around it. (Weighting the
//! window by albedo and normal distances, as the paper's filter does, measured no better:
//! docs/ensemble.md.)
//!
//! A pixel's own residuals are left out of its window: weights fitted to its own noise
//! would pull its blend towards the other half's average and make the dual-buffer
//! estimate of its error (docs/ensemble.md) optimistic.
//!
//! Each pixel's residuals count relative to its radiance (`1 / (L^2 + REL_EPS)`, L the
//! mean over the channels of the members' median, smoothed over a few pixels), as relMSE
//! does, so that a bright pixel or a firefly does not decide the weights of its dim
//! neighbours.

mod simplex;

use crate::error::{param, Error, Result};
use crate::stack::MAX_SIDE;
use crate::util::exec::Exec;
pub use simplex::MAX_MEMBERS;

/// The relative error's epsilon, as the evaluation's relMSE.
pub const REL_EPS: f64 = 1e-2;
/// The standard deviation in pixels of the smoothing of the radiance that residuals are
/// relative to.
pub const RADIANCE_SIGMA: f32 = 2.0;
/// Member values count at most this (and at least 0): the window's sums of their squares
/// then stay finite in f32.
pub const MEMBER_MAX: f32 = 1e15;

fn member_value(v: f32) -> f32 {
    v.clamp(0.0, MEMBER_MAX)
}
/// Window radius at most.
pub const MAX_ENSEMBLE_RADIUS: usize = 40;
/// The window's standard deviation, pixels: at least (a window of its neighbours) and at
/// most (the radius's limit).
pub const MIN_SIGMA: f32 = 0.5;
pub const MAX_SIGMA: f32 = 16.0;

/// The weight solve's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnsembleParams {
    /// Standard deviation in pixels of the Gaussian window whose normal equations a
    /// pixel's solve sums (the pixel's own left out); it reaches [`window_radius`].
    pub sigma: f32,
    /// Ridge added to the window's Gram matrix, relative to its mean diagonal: keeps the
    /// solve defined where members agree exactly.
    pub ridge: f32,
}

impl Default for EnsembleParams {
    fn default() -> Self {
        Self { sigma: 12.0, ridge: 1e-3 }
    }
}

impl EnsembleParams {
    pub fn validate(&self) -> Result<()> {
        if !(self.sigma.is_finite() && self.sigma >= MIN_SIGMA && self.sigma <= MAX_SIGMA) {
            return Err(param(
                "ensemble_sigma",
                format!("must be {MIN_SIGMA} to {MAX_SIGMA} pixels, got {}", self.sigma),
            ));
        }
        if !(self.ridge.is_finite() && self.ridge >= 0.0) {
            return Err(param("ensemble_ridge", format!("must be a finite number >= 0, got {}", self.ridge)));
        }
        Ok(())
    }
}

/// The members' results and what the weights are solved against, row-major with channels
/// interleaved: `half_a`, `half_b`, `whole` are `members` images of height x width x 3 one
/// after the other (the same member order in each); `average_a`, `average_b` the halves'
/// plain averages (height x width x 3). All finite.
#[derive(Clone, Copy)]
pub struct EnsembleInput<'a> {
    pub width: usize,
    pub height: usize,
    pub members: usize,
    pub half_a: &'a [f32],
    pub half_b: &'a [f32],
    pub whole: &'a [f32],
    pub average_a: &'a [f32],
    pub average_b: &'a [f32],
}

impl EnsembleInput<'_> {
    fn validate(&self) -> Result<()> {
        let (w, h, n) = (self.width, self.height, self.members);
        if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
            return Err(Error::Dimension(format!("{w} x {h} (each side 1..={MAX_SIDE})")));
        }
        if n == 0 || n > MAX_MEMBERS {
            return Err(param("members", format!("{n}, expected 1..={MAX_MEMBERS}")));
        }
        let image = w * h * 3;
        let bufs = [
            ("half_a", self.half_a, n),
            ("half_b", self.half_b, n),
            ("whole", self.whole, n),
            ("average_a", self.average_a, 1),
            ("average_b", self.average_b, 1),
        ];
        for (name, buf, count) in bufs {
            let expected = image * count;
            if buf.len() != expected {
                let shape =
                    if count > 1 { format!("{count} x {h} x {w} x 3") } else { format!("{h} x {w} x 3") };
                return Err(Error::BufferSize { buffer: name, actual: buf.len(), expected, shape });
            }
            if let Some(i) = buf.iter().position(|v| !v.is_finite()) {
                return Err(param(name, format!("value {} at index {i} is not finite", buf[i])));
            }
        }
        Ok(())
    }
}

/// The blended image (height x width x 3) and the weights (height x width x members,
/// each pixel's on the simplex).
pub struct Ensemble {
    pub image: Vec<f32>,
    pub weights: Vec<f32>,
}

/// Solves every pixel's weights and blends the whole stack's results with them.
pub fn ensemble(input: &EnsembleInput, params: &EnsembleParams, exec: &Exec) -> Result<Ensemble> {
    input.validate()?;
    params.validate()?;
    let weights = solve_weights(input, params, exec)?;
    let image = blend(input.whole, &weights, input.width, input.height, input.members)?;
    Ok(Ensemble { image, weights })
}

/// `sum_m w_m D_m` per pixel and channel, members' values clamped to [0, MEMBER_MAX]
/// (radiance is not negative; a member that rings below zero must not pull its blend
/// there).
pub fn blend(members: &[f32], weights: &[f32], width: usize, height: usize, n: usize) -> Result<Vec<f32>> {
    let px = width * height;
    if n == 0 || n > MAX_MEMBERS {
        return Err(param("members", format!("{n}, expected 1..={MAX_MEMBERS}")));
    }
    if members.len() != n * px * 3 {
        let (actual, expected) = (members.len(), n * px * 3);
        return Err(Error::BufferSize {
            buffer: "members",
            actual,
            expected,
            shape: format!("{n} x {height} x {width} x 3"),
        });
    }
    if weights.len() != px * n {
        let (actual, expected) = (weights.len(), px * n);
        return Err(Error::BufferSize {
            buffer: "weights",
            actual,
            expected,
            shape: format!("{height} x {width} x {n}"),
        });
    }
    let mut out = vec![0.0f32; px * 3];
    for (p, o) in out.chunks_exact_mut(3).enumerate() {
        for c in 0..3 {
            let mut s = 0.0f64;
            for m in 0..n {
                s += weights[p * n + m] as f64 * member_value(members[(m * px + p) * 3 + c]) as f64;
            }
            o[c] = s as f32;
        }
    }
    Ok(out)
}

/// Upper-triangle entries of an n x n matrix.
const fn tri(n: usize) -> usize {
    n * (n + 1) / 2
}

/// Per pixel the radiance its residuals are relative to: the mean over the channels of the
/// members' median (whole stack), smoothed by a Gaussian of [`RADIANCE_SIGMA`] pixels
/// (normalised inside the image). A pixel's own noisy estimate would weight its residuals
/// by their own noise: a pixel that came out bright would count for little.
fn radiance(input: &EnsembleInput, exec: &Exec) -> Result<Vec<f32>> {
    let (w, h, n) = (input.width, input.height, input.members);
    let px = w * h;
    let mut lum = vec![0.0f32; px];
    exec.for_each_row(&mut lum, w, |y, row| {
        let mut sorted = [0.0f32; MAX_MEMBERS];
        for (x, l) in row.iter_mut().enumerate() {
            let p = y * w + x;
            let mut sum = 0.0f64;
            for c in 0..3 {
                for (m, v) in sorted[..n].iter_mut().enumerate() {
                    *v = member_value(input.whole[(m * px + p) * 3 + c]);
                }
                sum += median(&mut sorted[..n]) as f64;
            }
            *l = (sum / 3.0) as f32;
        }
    })?;
    smooth(&lum, w, h, RADIANCE_SIGMA, exec)
}

/// A plane smoothed by a normalised Gaussian (the weights inside the image sum to one).
fn smooth(plane: &[f32], w: usize, h: usize, sigma: f32, exec: &Exec) -> Result<Vec<f32>> {
    let g = gaussian(sigma);
    let r = (g.len() / 2) as isize;
    let pass = |src: &[f32], dst: &mut [f32], along_rows: bool| {
        let (len, step) = if along_rows { (w, 1) } else { (h, w) };
        exec.for_each_row(dst, w, |y, row| {
            for (x, o) in row.iter_mut().enumerate() {
                let i = if along_rows { x } else { y } as isize;
                let (lo, hi) = ((i - r).max(0), (i + r).min(len as isize - 1));
                let (mut s, mut k) = (0.0f64, 0.0f64);
                for j in lo..=hi {
                    let q = if along_rows { y * w + j as usize } else { j as usize * step + x };
                    let gk = g[(j - i + r) as usize];
                    s += gk * src[q] as f64;
                    k += gk;
                }
                *o = (s / k) as f32;
            }
        })
    };
    let mut across = vec![0.0f32; w * h];
    pass(plane, &mut across, true)?;
    let mut out = vec![0.0f32; w * h];
    pass(&across, &mut out, false)?;
    Ok(out)
}

/// Per pixel, relative to its radiance, the Gram matrix of the halves' results over the
/// channels (upper triangle) and their products with the other half's average:
/// `s sum_c (a_c a_c^T + b_c b_c^T)` and `s sum_c (a_c Y_B,c + b_c Y_A,c)`,
/// `s = 1 / (L^2 + REL_EPS)` with L the pixel's [`radiance`].
fn pieces(input: &EnsembleInput, exec: &Exec) -> Result<Vec<f32>> {
    let (w, h, n) = (input.width, input.height, input.members);
    let px = w * h;
    let stride = tri(n) + n;
    let lum = radiance(input, exec)?;
    let mut out = vec![0.0f32; px * stride];
    exec.for_each_row(&mut out, w * stride, |y, row| {
        let mut a = [0.0f64; MAX_MEMBERS];
        let mut b = [0.0f64; MAX_MEMBERS];
        for x in 0..w {
            let p = y * w + x;
            let l = lum[p] as f64;
            let s = 1.0 / (l * l + REL_EPS);
            let mut acc = [0.0f64; tri(MAX_MEMBERS) + MAX_MEMBERS];
            for c in 0..3 {
                for m in 0..n {
                    a[m] = member_value(input.half_a[(m * px + p) * 3 + c]) as f64;
                    b[m] = member_value(input.half_b[(m * px + p) * 3 + c]) as f64;
                }
                let (ya, yb) = (input.average_a[p * 3 + c] as f64, input.average_b[p * 3 + c] as f64);
                let mut t = 0;
                for i in 0..n {
                    for j in i..n {
                        acc[t] += a[i] * a[j] + b[i] * b[j];
                        t += 1;
                    }
                }
                for i in 0..n {
                    acc[t + i] += a[i] * yb + b[i] * ya;
                }
            }
            let dst = &mut row[x * stride..(x + 1) * stride];
            for (d, v) in dst.iter_mut().zip(&acc[..stride]) {
                *d = (s * v) as f32;
            }
        }
    })?;
    Ok(out)
}

/// The median of a few values (sorts them in place).
fn median(v: &mut [f32]) -> f32 {
    v.sort_unstable_by(f32::total_cmp);
    let k = v.len();
    if k % 2 == 1 {
        v[k / 2]
    } else {
        0.5 * (v[k / 2 - 1] + v[k / 2])
    }
}

/// The window's 1D Gaussian, `g[i]` for offsets `i - radius`.
fn gaussian(sigma: f32) -> Vec<f64> {
    let r = window_radius(sigma) as isize;
    let inv = 1.0 / (2.0 * sigma as f64 * sigma as f64);
    (-r..=r).map(|d| (-(d * d) as f64 * inv).exp()).collect()
}

/// Rows (and columns) either side of an output pixel whose members' values its weights
/// depend on: the window's radius, and the radiance's smoothing around each pixel in it.
pub fn halo(sigma: f32) -> usize {
    window_radius(sigma) + window_radius(RADIANCE_SIGMA)
}

/// The window's radius: 2.5 standard deviations, at most [`MAX_ENSEMBLE_RADIUS`].
pub fn window_radius(sigma: f32) -> usize {
    ((2.5 * sigma).ceil() as usize).clamp(1, MAX_ENSEMBLE_RADIUS)
}

/// Per pixel the weights (height x width x members): the Gaussian window's sums of
/// `pieces` (clipped at the image's edges, the pixel's own left out), solved on the simplex.
/// The window is separable: a pass along the rows, then one along the columns.
fn solve_weights(input: &EnsembleInput, params: &EnsembleParams, exec: &Exec) -> Result<Vec<f32>> {
    let (w, h, n) = (input.width, input.height, input.members);
    let pieces = pieces(input, exec)?;
    let stride = tri(n) + n;
    let g = gaussian(params.sigma);
    let r = (g.len() / 2) as isize;
    let mut across = vec![0.0f32; pieces.len()];
    exec.for_each_row(&mut across, w * stride, |y, row| {
        let src = &pieces[y * w * stride..(y + 1) * w * stride];
        let mut acc = [0.0f64; tri(MAX_MEMBERS) + MAX_MEMBERS];
        for x in 0..w {
            acc[..stride].iter_mut().for_each(|v| *v = 0.0);
            let (x0, x1) = ((x as isize - r).max(0), (x as isize + r).min(w as isize - 1));
            for qx in x0..=x1 {
                let k = g[(qx - x as isize + r) as usize];
                let q = qx as usize * stride;
                for (s, v) in acc[..stride].iter_mut().zip(&src[q..q + stride]) {
                    *s += k * *v as f64;
                }
            }
            for (d, v) in row[x * stride..(x + 1) * stride].iter_mut().zip(&acc[..stride]) {
                *d = *v as f32;
            }
        }
    })?;
    let centre = g[r as usize] * g[r as usize];
    let mut weights = vec![0.0f32; w * h * n];
    exec.start(h);
    exec.for_each_row(&mut weights, w * n, |y, row| {
        let mut acc = [0.0f64; tri(MAX_MEMBERS) + MAX_MEMBERS];
        let mut hm = [0.0f64; MAX_MEMBERS * MAX_MEMBERS];
        let (y0, y1) = ((y as isize - r).max(0), (y as isize + r).min(h as isize - 1));
        for x in 0..w {
            let p = (y * w + x) * stride;
            for (s, v) in acc[..stride].iter_mut().zip(&pieces[p..p + stride]) {
                *s = -centre * *v as f64;
            }
            for qy in y0..=y1 {
                let k = g[(qy - y as isize + r) as usize];
                let q = (qy as usize * w + x) * stride;
                for (s, v) in acc[..stride].iter_mut().zip(&across[q..q + stride]) {
                    *s += k * *v as f64;
                }
            }
            let mut t = 0;
            let mut diag = 0.0f64;
            for i in 0..n {
                diag += acc[t] / n as f64;
                for j in i..n {
                    hm[i * n + j] = acc[t];
                    hm[j * n + i] = acc[t];
                    t += 1;
                }
            }
            // A window without signal (all black, or no neighbour) has no preference; else
            // the system is scaled to a unit mean diagonal so that the solve's pivot
            // tolerance means the same at any radiance.
            let w_px = &mut row[x * n..(x + 1) * n];
            if diag.is_nan() || diag <= 0.0 || diag.is_infinite() {
                w_px.iter_mut().for_each(|v| *v = 1.0 / n as f32);
                continue;
            }
            for v in hm[..n * n].iter_mut() {
                *v /= diag;
            }
            for v in acc[t..t + n].iter_mut() {
                *v /= diag;
            }
            for i in 0..n {
                hm[i * n + i] += params.ridge as f64;
            }
            let sol = simplex::solve(&hm[..n * n], &acc[t..t + n], n);
            for (v, s) in w_px.iter_mut().zip(&sol[..n]) {
                *v = *s as f32;
            }
        }
        exec.step();
    })?;
    Ok(weights)
}

#[cfg(test)]
mod tests;
