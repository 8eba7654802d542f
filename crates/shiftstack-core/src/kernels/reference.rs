//! The cross-bilateral kernel of docs/method.md section 2 over a 3D window.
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
//! Weights below [`WEIGHT_MIN`] are exactly 0: such weights change no output value in f32,
//! and denormal arithmetic would be ten times slower. Neighbours outside the image are
//! skipped. Where every weight of a pixel is 0 (only possible with a penalty, mode
//! `NoShift`) the output is the pixel's own colour.
//!
//! This is the plain implementation, [`Kernel::pixel_reference`]: a loop with `f64` sums
//! and the standard library's `exp`. The fast paths are [`crate::kernels::shift`] (mode `Shift`)
//! and [`crate::kernels::noshift`] (mode `NoShift`); tests hold them to 1e-5 of this one.

use crate::kernels::features::{Planes, AR, CR, GR, NX, PEN, Z};
use crate::kernels::WEIGHT_MIN;
use crate::offsets::Offsets;
use crate::params::FilterParams;

/// `-ln(WEIGHT_MIN)`: an exponent above it gives a weight below `WEIGHT_MIN`, whatever the
/// depth and normal factors (both at most 1).
pub(crate) const EXPONENT_MAX: f32 = 69.077_55;

#[inline(always)]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d0 = a[0] - b[0];
    let d1 = a[1] - b[1];
    let d2 = a[2] - b[2];
    d0 * d0 + d1 * d1 + d2 * d2
}

/// The spatial exponent `dd / (2 sigma^2)` of docs/method.md for window offset (dx, dy) between
/// a centre of frame offset `ok` and a neighbour of frame offset `oj` (in f64, then
/// rounded: every kernel uses these same values).
pub(crate) fn spatial_exponent(params: &FilterParams, dx: i64, dy: i64, oj: [f32; 2], ok: [f32; 2]) -> f32 {
    let sigma = f64::from(params.sigma());
    let ex = dx as f64 + f64::from(oj[0]) - f64::from(ok[0]);
    let ey = dy as f64 + f64::from(oj[1]) - f64::from(ok[1]);
    ((ex * ex + ey * ey) / (2.0 * sigma * sigma)) as f32
}

/// The spatial exponents of every (k, dy, dx, j) for frames with shared offsets, indexed
/// `[k][dy + r][dx + r][j]`: what [`Kernel`] weighs with (and a kernel on another device).
pub(crate) fn spatial_table(offsets: &[[f32; 2]], params: &FilterParams) -> Vec<f32> {
    let frames = offsets.len();
    let r = params.radius as i64;
    let d = 2 * params.radius + 1;
    let mut spatial = vec![0.0_f32; frames * d * d * frames];
    for (k, ok) in offsets.iter().enumerate() {
        for dy in -r..=r {
            for dx in -r..=r {
                for (j, oj) in offsets.iter().enumerate() {
                    let at = ((k * d + (dy + r) as usize) * d + (dx + r) as usize) * frames + j;
                    spatial[at] = spatial_exponent(params, dx, dy, *oj, *ok);
                }
            }
        }
    }
    spatial
}

/// A kernel bound to one stack's offsets and one parameter set.
pub struct Kernel<'a> {
    frames: usize,
    radius: usize,
    diameter: usize,
    /// Length of one row of `spatial`: `diameter * frames` values.
    row_stride: usize,
    /// Spatial exponents `dd / (2 sigma^2)`, indexed `[k][dy][dx][j]`, so that a window row
    /// is contiguous in the same order as the samples it weighs.
    spatial: Vec<f32>,
    /// Per-pixel offsets: the spatial exponent is computed for each pair instead.
    per_pixel: Option<Offsets<'a>>,
    params: FilterParams,
    inv_2ktex2: f32,
    inv_2kcol2: f32,
    z_max: f32,
    n_max: f32,
}

struct Window {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

impl<'a> Kernel<'a> {
    /// `offsets` describes every frame of the planes it will filter.
    pub fn new(frames: usize, offsets: Offsets<'a>, params: &FilterParams) -> Self {
        debug_assert_eq!(offsets.len(), frames);
        let (per_pixel, offsets) = match offsets {
            Offsets::Frames(o) => (None, o),
            sobol => (Some(sobol), &[][..]),
        };
        let d = 2 * params.radius + 1;
        let row_stride = d * frames;
        let spatial = if offsets.is_empty() { Vec::new() } else { spatial_table(offsets, params) };
        Self {
            frames,
            radius: params.radius,
            diameter: d,
            row_stride,
            spatial,
            per_pixel,
            params: *params,
            inv_2ktex2: 1.0 / (2.0 * params.k_tex * params.k_tex),
            inv_2kcol2: 1.0 / (2.0 * params.k_col * params.k_col),
            z_max: params.z_max,
            n_max: params.n_max,
        }
    }

    fn window(&self, x: usize, y: usize, width: usize, height: usize) -> Window {
        Window {
            x0: x.saturating_sub(self.radius),
            x1: (x + self.radius).min(width - 1),
            y0: y.saturating_sub(self.radius),
            y1: (y + self.radius).min(height - 1),
        }
    }

    /// The filtered colour of frame `k` at pixel (x, y): the plain implementation.
    pub fn pixel_reference(&self, pl: &Planes, k: usize, x: usize, y: usize, height: usize) -> [f32; 3] {
        let kf = self.frames;
        let get = |p: usize, i: usize| pl.plane(p)[i];
        let rgb = |p: usize, i: usize| [get(p, i), get(p + 1, i), get(p + 2, i)];
        let c = pl.index(x, y, k);
        let win = self.window(x, y, pl.width, height);
        // The centre's own offset, where offsets differ per pixel.
        let ok = self.per_pixel.as_ref().map(|o| o.at(k, x, y));
        let mut num = [0.0_f64; 3];
        let mut den = 0.0_f64;
        for qy in win.y0..=win.y1 {
            let iy = qy + self.radius - y;
            for qx in win.x0..=win.x1 {
                let ix = qx + self.radius - x;
                for j in 0..kf {
                    let q = pl.index(qx, qy, j);
                    let spatial = match (&self.per_pixel, ok) {
                        (Some(o), Some(ok)) => spatial_exponent(
                            &self.params,
                            qx as i64 - x as i64,
                            qy as i64 - y as i64,
                            o.at(j, qx, qy),
                            ok,
                        ),
                        _ => self.spatial[(k * self.diameter + iy) * self.row_stride + ix * kf + j],
                    };
                    let e = spatial
                        + self.inv_2ktex2 * dist2(rgb(AR, c), rgb(AR, q))
                        + self.inv_2kcol2 * dist2(rgb(GR, c), rgb(GR, q))
                        + if pl.has_penalty() { get(PEN, q) } else { 0.0 };
                    if e > EXPONENT_MAX {
                        continue;
                    }
                    let dz = (get(Z, c) - get(Z, q)).abs();
                    // Negated, so that a NaN distance cuts the weight off too.
                    #[allow(clippy::neg_cmp_op_on_partial_ord)]
                    if !(dz < self.z_max) {
                        continue;
                    }
                    let dn = dist2(rgb(NX, c), rgb(NX, q)).sqrt();
                    #[allow(clippy::neg_cmp_op_on_partial_ord)]
                    if !(dn < self.n_max) {
                        continue;
                    }
                    let w = (-e).exp() * (1.0 - dz / self.z_max).sqrt() * (1.0 - dn / self.n_max).sqrt();
                    if w < WEIGHT_MIN {
                        continue;
                    }
                    let w = f64::from(w);
                    den += w;
                    for (ch, n) in num.iter_mut().enumerate() {
                        *n += w * f64::from(get(CR + ch, q));
                    }
                }
            }
        }
        if den > 0.0 {
            num.map(|v| (v / den) as f32)
        } else {
            rgb(CR, c)
        }
    }

    /// The plain reference, both modes: filters rows `band` of every frame into
    /// `outputs[k]` (the band's rows of frame k), each pixel on its own.
    pub fn band_reference(
        &self,
        pl: &Planes,
        band: std::ops::Range<usize>,
        height: usize,
        outputs: &mut [&mut [f32]],
    ) {
        let row_len = pl.width * 3;
        for (k, out) in outputs.iter_mut().enumerate() {
            for (i, dst) in out.chunks_exact_mut(row_len).enumerate() {
                for (x, px) in dst.chunks_exact_mut(3).enumerate() {
                    px.copy_from_slice(&self.pixel_reference(pl, k, x, band.start + i, height));
                }
            }
        }
    }
}
