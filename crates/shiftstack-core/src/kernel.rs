//! The cross-bilateral kernel of METHOD.md section 2 over a 3D window.
//!
//! For frame k and pixel p, the output is the weighted mean of `color` over the
//! (2r + 1)^2 pixels q around p in every frame j, with
//!
//! ```text
//! w = exp(-(|(p + o_k) - (q + o_j)|^2 / (2 sigma^2)
//!           + |albedo_p - albedo_q|^2 / (2 k_tex^2)
//!           + |guide_p - guide_q|^2 / (2 k_col^2)
//!           + penalty_q))
//!     * sqrt(1 - dz / z_max)  (0 unless dz < z_max)
//!     * sqrt(1 - dn / n_max)  (0 unless dn < n_max)
//! ```
//!
//! The exponentials are summed into one `exp`, which is the product of the paper's factors.
//! Weights below [`WEIGHT_MIN`] are exactly 0: tiny weights change no output value in f32,
//! and denormal arithmetic would be ten times slower. Neighbours outside the image are
//! skipped. Where every weight of a pixel is 0 (only possible with a penalty, mode
//! `NoShift`) the output is the pixel's own colour.

use crate::error::Result;
use crate::exec::Exec;
use crate::params::FilterParams;
use crate::prepare::{Prepared, Texel};

/// Weights below this are set to exactly 0 (part of the filter's specification).
pub const WEIGHT_MIN: f32 = 1e-30;
/// `-ln(WEIGHT_MIN)`: an exponent above it gives a weight below `WEIGHT_MIN`, whatever the
/// depth and normal factors (both at most 1), so the `exp` is skipped.
const EXPONENT_MAX: f32 = 69.077_55;

#[inline(always)]
fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    let d0 = a[0] - b[0];
    let d1 = a[1] - b[1];
    let d2 = a[2] - b[2];
    d0 * d0 + d1 * d1 + d2 * d2
}

/// A kernel bound to one stack's offsets and one parameter set.
pub struct Kernel {
    frames: usize,
    radius: usize,
    /// Spatial exponents `dd / (2 sigma^2)`, indexed `[k][dy][dx][j]` so that the innermost
    /// loop over frames reads them contiguously.
    spatial: Vec<f32>,
    inv_2ktex2: f32,
    inv_2kcol2: f32,
    z_max: f32,
    n_max: f32,
}

impl Kernel {
    /// `offsets` has one (x, y) per frame of `prepared` (1 for an averaged image).
    pub fn new(frames: usize, offsets: &[[f32; 2]], params: &FilterParams) -> Self {
        debug_assert_eq!(offsets.len(), frames);
        let r = params.radius as i64;
        let d = 2 * params.radius + 1;
        let sigma = f64::from(params.sigma());
        let inv_2s2 = 1.0 / (2.0 * sigma * sigma);
        let mut spatial = Vec::with_capacity(frames * d * d * frames);
        for ok in offsets {
            for dy in -r..=r {
                for dx in -r..=r {
                    for oj in offsets {
                        let ex = dx as f64 + f64::from(oj[0]) - f64::from(ok[0]);
                        let ey = dy as f64 + f64::from(oj[1]) - f64::from(ok[1]);
                        spatial.push(((ex * ex + ey * ey) * inv_2s2) as f32);
                    }
                }
            }
        }
        Self {
            frames,
            radius: params.radius,
            spatial,
            inv_2ktex2: 1.0 / (2.0 * params.k_tex * params.k_tex),
            inv_2kcol2: 1.0 / (2.0 * params.k_col * params.k_col),
            z_max: params.z_max,
            n_max: params.n_max,
        }
    }

    /// The filtered colour of frame `k` at pixel (x, y).
    fn pixel(&self, prep: &Prepared, k: usize, x: usize, y: usize) -> [f32; 3] {
        let kf = self.frames;
        let (w, h) = (prep.width, prep.height);
        let centre: &Texel = &prep.texels[(y * w + x) * kf + k];
        let d = 2 * self.radius + 1;
        let y0 = y.saturating_sub(self.radius);
        let y1 = (y + self.radius).min(h - 1);
        let x0 = x.saturating_sub(self.radius);
        let x1 = (x + self.radius).min(w - 1);
        let mut num = [0.0_f64; 3];
        let mut den = 0.0_f64;
        for qy in y0..=y1 {
            let iy = qy + self.radius - y;
            for qx in x0..=x1 {
                let ix = qx + self.radius - x;
                let spatial = &self.spatial[((k * d + iy) * d + ix) * kf..][..kf];
                let samples = &prep.texels[(qy * w + qx) * kf..][..kf];
                for (s, t) in spatial.iter().zip(samples) {
                    let e = s
                        + self.inv_2ktex2 * dist2(&centre.albedo, &t.albedo)
                        + self.inv_2kcol2 * dist2(&centre.guide, &t.guide)
                        + t.penalty;
                    if e > EXPONENT_MAX {
                        continue;
                    }
                    let dz = (centre.depth - t.depth).abs();
                    if !(dz < self.z_max) {
                        continue;
                    }
                    let dn = dist2(&centre.normal, &t.normal).sqrt();
                    if !(dn < self.n_max) {
                        continue;
                    }
                    let wt = (-e).exp() * (1.0 - dz / self.z_max).sqrt() * (1.0 - dn / self.n_max).sqrt();
                    if wt < WEIGHT_MIN {
                        continue;
                    }
                    let wd = f64::from(wt);
                    den += wd;
                    num[0] += wd * f64::from(t.color[0]);
                    num[1] += wd * f64::from(t.color[1]);
                    num[2] += wd * f64::from(t.color[2]);
                }
            }
        }
        if den > 0.0 {
            num.map(|v| (v / den) as f32)
        } else {
            centre.color
        }
    }

    /// Filters every frame: returns (K, H, W, 3) interleaved.
    pub fn run(&self, prep: &Prepared, exec: &Exec) -> Result<Vec<f32>> {
        let (k, h, w) = (prep.frames, prep.height, prep.width);
        let mut out = vec![0.0_f32; k * h * w * 3];
        exec.start(k * h);
        exec.for_each_row(&mut out, w * 3, |row, dst| {
            let (frame, y) = (row / h, row % h);
            for (x, px) in dst.chunks_exact_mut(3).enumerate() {
                px.copy_from_slice(&self.pixel(prep, frame, x, y));
            }
            exec.step();
        })?;
        Ok(out)
    }
}
