//! NFOR, "Nonlinearly Weighted First-order Regression for Denoising Monte Carlo
//! Renderings" (Bitterli, Rousselle, Moon, Iglesias-Guitián, Adler, Mitchell, Jarosz,
//! Novák, 2016): the classical comparison method of the evaluation, written from the
//! paper's steps (docs/evaluation.md, "NFOR"). Its input is two independent half buffers
//! of the colour and of each feature with their variances; shiftstack makes them of the
//! stack's even and odd frames.
//!
//! 1. Features cross-prefiltered: each half by NL-means with the other half as guide
//!    (patch 7x7, window 11x11, k = 0.5, variance x 2).
//! 2. For k = 0.5 and 1: each colour half regressed (`regression`) with the other half's
//!    colour as guide and its prefiltered features (window 19x19, patch 7x7, variance x 2).
//! 3. Each bandwidth's error estimated from the halves (sections 5.3 of the paper) and
//!    smoothed by NL-means on the colour (patch 3x3, window 19x19); the per-pixel and
//!    channel choice of the smaller, smoothed the same way, blends the two.
//! 4. A second pass: the features' halves averaged, NL-means filtered on themselves (patch
//!    7x7, window 5x5, k = 0.5), and the blended halves' mean regressed on them with their
//!    difference as its variance (window 19x19, k = 1).

mod filter;
mod nlmeans;
mod plane;
mod regression;

use crate::error::{param, Error, Result};
use crate::stack::MAX_SIDE;
use crate::util::exec::Exec;
use filter::{nl_means, nl_means_many};
use nlmeans::Nlm;
use plane::Plane;
use regression::regress;

/// Feature channels at most (normal, albedo, depth and a few more).
pub const MAX_FEATURES: usize = 12;

// The windows (radius, patch radius) of the steps, as `nfor` runs them.
const PREFILTER: (usize, usize) = (5, 3);
const REGRESSION: (usize, usize) = (9, 3);
const SMOOTHING: (usize, usize) = (9, 1);
const FINAL_FEATURES: (usize, usize) = (2, 3);

/// Rows (and columns) either side of an output pixel that its value depends on: NL-means
/// of radius r and patch f reads its image within r and its guide within r + f; a
/// collaborative regression reads its colour and features within 2r (every window that
/// holds the pixel) and its guide within 2r + f. A crop of the input with this margin
/// gives the same bits as the whole image inside the margin.
pub const HALO: usize = halo();

const fn max(a: usize, b: usize) -> usize {
    if a > b {
        a
    } else {
        b
    }
}

const fn nlm((r, f): (usize, usize)) -> usize {
    r + f
}

const fn halo() -> usize {
    let features = nlm(PREFILTER);
    let (r, f) = REGRESSION;
    // the bandwidths' halves: colour and features within 2r, the guide within 2r + f
    let halves = max(features + 2 * r, 2 * r + f);
    // their error estimates smoothed, then the choice between them smoothed again
    let (s, g) = SMOOTHING;
    let blended = max(halves + 2 * s, 2 * s + g);
    let final_features = features + nlm(FINAL_FEATURES);
    max(blended + 2 * r + f, final_features + 2 * r)
}
/// Rows of the image one task filters.
const STRIP_ROWS: usize = 8;

/// Two independent halves of a render: colour (3 channels) and `features` feature channels,
/// each with the variance of the full buffer's mean (the halves' is twice that), all
/// row-major with channels interleaved, finite, variances non-negative.
pub struct NforInput<'a> {
    pub width: usize,
    pub height: usize,
    pub color_a: &'a [f32],
    pub color_b: &'a [f32],
    pub color_var: &'a [f32],
    pub features: usize,
    pub feature_a: &'a [f32],
    pub feature_b: &'a [f32],
    pub feature_var: &'a [f32],
}

impl NforInput<'_> {
    fn validate(&self) -> Result<()> {
        let (w, h) = (self.width, self.height);
        if w == 0 || h == 0 || w > MAX_SIDE || h > MAX_SIDE {
            return Err(Error::Dimension(format!("{w} x {h} (each side 1..={MAX_SIDE})")));
        }
        if self.features == 0 || self.features > MAX_FEATURES {
            return Err(param(
                "features",
                format!("{} channels, expected 1..={MAX_FEATURES}", self.features),
            ));
        }
        let colour = [("color_a", self.color_a), ("color_b", self.color_b), ("color_var", self.color_var)];
        let feats =
            [("feature_a", self.feature_a), ("feature_b", self.feature_b), ("feature_var", self.feature_var)];
        for (c, group) in [(3, &colour), (self.features, &feats)] {
            for &(name, buf) in group {
                let expected = w * h * c;
                if buf.len() != expected {
                    return Err(Error::BufferSize {
                        buffer: name,
                        actual: buf.len(),
                        expected,
                        shape: format!("{h} x {w} x {c}"),
                    });
                }
                if let Some(i) = buf.iter().position(|v| !v.is_finite()) {
                    return Err(param(name, format!("value {} at index {i} is not finite", buf[i])));
                }
                if name.ends_with("var") {
                    if let Some(i) = buf.iter().position(|v| *v < 0.0) {
                        return Err(param(name, format!("variance {} at index {i} is negative", buf[i])));
                    }
                }
            }
        }
        Ok(())
    }
}

/// What `nfor` returns: the denoised colour (not negative) and, per pixel and channel, the bandwidth the
/// error estimates chose before it was smoothed (0: k = 0.5, 1: k = 1), both
/// height x width x 3.
pub struct Nfor {
    pub color: Vec<f32>,
    pub selection: Vec<f32>,
}

/// The denoised colour (height x width x 3) and the raw bandwidth selection.
pub fn nfor(input: &NforInput, exec: &Exec) -> Result<Nfor> {
    input.validate()?;
    let (w, h, nf) = (input.width, input.height, input.features);
    let colour = |d: &[f32]| Plane::new(w, h, 3, d.to_vec());
    let (ca, cb, cvar) = (colour(input.color_a), colour(input.color_b), colour(input.color_var));
    let full = ca.zip(&cb, |a, b| 0.5 * (a + b));

    let mut fa = Vec::with_capacity(nf);
    let mut fb = Vec::with_capacity(nf);
    for i in 0..nf {
        let a = Plane::channel(w, h, nf, input.feature_a, i);
        let b = Plane::channel(w, h, nf, input.feature_b, i);
        let v = Plane::channel(w, h, nf, input.feature_var, i);
        fa.push(nl_means(
            &a,
            &Nlm { guide: &b, var: &v, var_scale: 2.0, k: 0.5, f: PREFILTER.1 },
            PREFILTER.0,
            exec,
        )?);
        fb.push(nl_means(
            &b,
            &Nlm { guide: &a, var: &v, var_scale: 2.0, k: 0.5, f: PREFILTER.1 },
            PREFILTER.0,
            exec,
        )?);
    }
    let (feat_a, feat_b) = (Plane::interleave(&fa), Plane::interleave(&fb));

    let smooth = Nlm { guide: &full, var: &cvar, var_scale: 1.0, k: 1.0, f: SMOOTHING.1 };
    let mut halves = Vec::new();
    let mut mses = Vec::new();
    for k in [0.5f32, 1.0] {
        let ra = regress(
            &ca,
            &feat_b,
            &Nlm { guide: &cb, var: &cvar, var_scale: 2.0, k, f: REGRESSION.1 },
            REGRESSION.0,
            exec,
        )?;
        let rb = regress(
            &cb,
            &feat_a,
            &Nlm { guide: &ca, var: &cvar, var_scale: 2.0, k, f: REGRESSION.1 },
            REGRESSION.0,
            exec,
        )?;
        let mut mse = Plane::new(w, h, 3, vec![0.0; w * h * 3]);
        for i in 0..w * h * 3 {
            let err_a = (cb.data[i] - ra.data[i]).powi(2) - 2.0 * cvar.data[i];
            let err_b = (ca.data[i] - rb.data[i]).powi(2) - 2.0 * cvar.data[i];
            let spread = 0.25 * (rb.data[i] - ra.data[i]).powi(2);
            mse.data[i] = 0.5 * (err_a + err_b) - spread;
        }
        mses.push(mse);
        halves.push((ra, rb));
    }
    let errors = nl_means_many(&[&mses[0], &mses[1]], &smooth, SMOOTHING.0, exec)?;
    drop(mses);
    let selection = errors[0].zip(&errors[1], |e0, e1| if e0 < e1 { 0.0 } else { 1.0 });
    let pick = nl_means(&selection, &smooth, SMOOTHING.0, exec)?;
    let blend = |x: &Plane, y: &Plane| {
        let data = (0..w * h * 3).map(|i| x.data[i] + (y.data[i] - x.data[i]) * pick.data[i]).collect();
        Plane::new(w, h, 3, data)
    };
    let res_a = blend(&halves[0].0, &halves[1].0);
    let res_b = blend(&halves[0].1, &halves[1].1);
    drop(halves);

    let mut final_features = Vec::with_capacity(nf);
    for i in 0..nf {
        let a = &fa[i];
        let b = &fb[i];
        let mean = a.zip(b, |x, y| 0.5 * (x + y));
        let var = a.zip(b, |x, y| 0.25 * (y - x) * (y - x));
        final_features.push(nl_means(
            &mean,
            &Nlm { guide: &mean, var: &var, var_scale: 1.0, k: 0.5, f: FINAL_FEATURES.1 },
            FINAL_FEATURES.0,
            exec,
        )?);
    }
    let final_features = Plane::interleave(&final_features);
    let mean = res_a.zip(&res_b, |x, y| 0.5 * (x + y));
    let var = res_a.zip(&res_b, |x, y| 0.25 * (y - x) * (y - x));
    let out = regress(
        &mean,
        &final_features,
        &Nlm { guide: &mean, var: &var, var_scale: 2.0, k: 1.0, f: REGRESSION.1 },
        REGRESSION.0,
        exec,
    )?;
    // Radiance is not negative: a negative fit is a window's plane tilted by a value far
    // from its neighbours' (a light smaller than a pixel, seen by some frames only), and 0
    // is nearer the truth (lower relMSE on every study scene).
    let color = out.data.into_iter().map(|v| v.max(0.0)).collect();
    Ok(Nfor { color, selection: selection.data })
}

#[cfg(test)]
mod tests;
