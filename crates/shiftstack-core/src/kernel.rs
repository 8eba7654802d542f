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
//! Weights below [`WEIGHT_MIN`] are exactly 0: such weights change no output value in f32,
//! and denormal arithmetic would be ten times slower. Neighbours outside the image are
//! skipped. Where every weight of a pixel is 0 (only possible with a penalty, mode
//! `NoShift`) the output is the pixel's own colour.
//!
//! Two implementations: [`Kernel::pixel_reference`], a plain loop with `f64` sums and the
//! standard library's `exp`, and the fast path, which reads a window row (all its pixels,
//! all frames: contiguous in [`Planes`]) in chunks of [`LANES`] without branches, and is
//! compiled for several instruction sets ([`Isa`]). Tests hold them to 1e-5 of each other.

use crate::features::{Planes, AB, AG, AR, CB, CG, CR, GB, GG, GR, NX, NY, NZ, PEN, Z};
use crate::params::FilterParams;
use crate::simd::{exp_neg, Isa, LANES};

/// Weights below this are set to exactly 0 (part of the filter's specification).
pub const WEIGHT_MIN: f32 = 1e-30;
/// `-ln(WEIGHT_MIN)`: an exponent above it gives a weight below `WEIGHT_MIN`, whatever the
/// depth and normal factors (both at most 1).
const EXPONENT_MAX: f32 = 69.077_55;

/// Which implementation of the weight loop runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelPath {
    Reference,
    Fast(Isa),
}

impl KernelPath {
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Reference => "reference",
            KernelPath::Fast(isa) => isa.name(),
        }
    }

    /// "reference", "auto" (the best fast path), or an instruction set name.
    pub fn parse(name: &str) -> Option<KernelPath> {
        match name {
            "reference" => Some(KernelPath::Reference),
            "auto" => Some(KernelPath::Fast(Isa::best())),
            other => Isa::parse(other).map(KernelPath::Fast),
        }
    }
}

#[inline(always)]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d0 = a[0] - b[0];
    let d1 = a[1] - b[1];
    let d2 = a[2] - b[2];
    d0 * d0 + d1 * d1 + d2 * d2
}

/// A kernel bound to one stack's offsets and one parameter set.
pub struct Kernel {
    frames: usize,
    radius: usize,
    diameter: usize,
    /// Length of one row of `spatial`: `diameter * frames` values and `LANES` of padding.
    row_stride: usize,
    /// Spatial exponents `dd / (2 sigma^2)`, indexed `[k][dy][dx][j]`, so that a window row
    /// is contiguous in the same order as the samples it weighs.
    spatial: Vec<f32>,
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

impl Kernel {
    /// `offsets` has one (x, y) per frame of the planes it will filter.
    pub fn new(frames: usize, offsets: &[[f32; 2]], params: &FilterParams) -> Self {
        debug_assert_eq!(offsets.len(), frames);
        let r = params.radius as i64;
        let d = 2 * params.radius + 1;
        let row_stride = d * frames + LANES;
        let sigma = f64::from(params.sigma());
        let inv_2s2 = 1.0 / (2.0 * sigma * sigma);
        let mut spatial = vec![0.0_f32; frames * d * row_stride];
        for (k, ok) in offsets.iter().enumerate() {
            for dy in -r..=r {
                let row = &mut spatial[(k * d + (dy + r) as usize) * row_stride..][..d * frames];
                for dx in -r..=r {
                    for (j, oj) in offsets.iter().enumerate() {
                        let ex = dx as f64 + f64::from(oj[0]) - f64::from(ok[0]);
                        let ey = dy as f64 + f64::from(oj[1]) - f64::from(ok[1]);
                        row[(dx + r) as usize * frames + j] = ((ex * ex + ey * ey) * inv_2s2) as f32;
                    }
                }
            }
        }
        Self {
            frames,
            radius: params.radius,
            diameter: d,
            row_stride,
            spatial,
            inv_2ktex2: 1.0 / (2.0 * params.k_tex * params.k_tex),
            inv_2kcol2: 1.0 / (2.0 * params.k_col * params.k_col),
            z_max: params.z_max,
            n_max: params.n_max,
        }
    }

    /// Weights computed per output pixel (interior pixels).
    pub fn weights_per_pixel(&self) -> usize {
        self.frames * self.diameter * self.diameter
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
        let mut num = [0.0_f64; 3];
        let mut den = 0.0_f64;
        for qy in win.y0..=win.y1 {
            let iy = qy + self.radius - y;
            for qx in win.x0..=win.x1 {
                let ix = qx + self.radius - x;
                for j in 0..kf {
                    let q = pl.index(qx, qy, j);
                    let spatial = self.spatial[(k * self.diameter + iy) * self.row_stride + ix * kf + j];
                    let e = spatial
                        + self.inv_2ktex2 * dist2(rgb(AR, c), rgb(AR, q))
                        + self.inv_2kcol2 * dist2(rgb(GR, c), rgb(GR, q))
                        + get(PEN, q);
                    if e > EXPONENT_MAX {
                        continue;
                    }
                    let dz = (get(Z, c) - get(Z, q)).abs();
                    if !(dz < self.z_max) {
                        continue;
                    }
                    let dn = dist2(rgb(NX, c), rgb(NX, q)).sqrt();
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

    /// The fast implementation of [`Kernel::pixel_reference`]. `PENALTY`: whether the planes
    /// carry a penalty (mode `NoShift`); it is 0 otherwise and not read.
    #[inline(always)]
    fn pixel_fast<'p, const PENALTY: bool>(&'p self, pl: &'p Planes, k: usize, x: usize, y: usize, height: usize) -> [f32; 3] {
        let kf = self.frames;
        let p = |i: usize| -> &'p [f32] { pl.plane(i) };
        let (gr, gg, gb) = (p(GR), p(GG), p(GB));
        let (ar, ag, ab) = (p(AR), p(AG), p(AB));
        let (nx, ny, nz, z) = (p(NX), p(NY), p(NZ), p(Z));
        let (cr, cg, cb, pen) = (p(CR), p(CG), p(CB), p(PEN));
        let c = pl.index(x, y, k);
        let (c_g, c_a, c_n, c_z) = (
            [gr[c], gg[c], gb[c]],
            [ar[c], ag[c], ab[c]],
            [nx[c], ny[c], nz[c]],
            z[c],
        );
        let inv_zmax = 1.0 / self.z_max;
        let inv_nmax = 1.0 / self.n_max;
        let win = self.window(x, y, pl.width, height);
        let len = (win.x1 - win.x0 + 1) * kf;
        let ix0 = win.x0 + self.radius - x;
        let mut acc_w = [0.0_f32; LANES];
        let mut acc_r = [0.0_f32; LANES];
        let mut acc_g = [0.0_f32; LANES];
        let mut acc_b = [0.0_f32; LANES];
        for qy in win.y0..=win.y1 {
            let iy = qy + self.radius - y;
            let sp_row = (k * self.diameter + iy) * self.row_stride + ix0 * kf;
            let base = pl.index(win.x0, qy, 0);
            // Whole chunks: lanes past `len` read padding or neighbours and are masked off.
            let chunks = len.div_ceil(LANES);
            let padded = chunks * LANES;
            let row = |s: &'p [f32], at: usize| -> &'p [f32] { &s[at..at + padded] };
            let rsp = row(&self.spatial, sp_row);
            let (rgr, rgg, rgb) = (row(gr, base), row(gg, base), row(gb, base));
            let (rar, rag, rab) = (row(ar, base), row(ag, base), row(ab, base));
            let (rnx, rny, rnz, rz) = (row(nx, base), row(ny, base), row(nz, base), row(z, base));
            let (rcr, rcg, rcb) = (row(cr, base), row(cg, base), row(cb, base));
            let rpen = if PENALTY { row(pen, base) } else { rsp };
            for chunk in 0..chunks {
                let off = chunk * LANES;
                let lanes = |s: &[f32]| -> [f32; LANES] {
                    s[off..off + LANES].try_into().expect("a whole chunk")
                };
                let sp = lanes(rsp);
                let (qgr, qgg, qgb) = (lanes(rgr), lanes(rgg), lanes(rgb));
                let (qar, qag, qab) = (lanes(rar), lanes(rag), lanes(rab));
                let (qnx, qny, qnz, qz) = (lanes(rnx), lanes(rny), lanes(rnz), lanes(rz));
                let (qcr, qcg, qcb) = (lanes(rcr), lanes(rcg), lanes(rcb));
                let qpen = if PENALTY { lanes(rpen) } else { [0.0; LANES] };
                // 32-bit lane test: a 64-bit one costs two vector compares per chunk.
                let remaining = (len - off) as u32;
                for l in 0..LANES {
                    let dtex = dist2(c_a, [qar[l], qag[l], qab[l]]);
                    let dcol = dist2(c_g, [qgr[l], qgg[l], qgb[l]]);
                    let mut e = sp[l] + self.inv_2ktex2 * dtex + self.inv_2kcol2 * dcol;
                    if PENALTY {
                        e += qpen[l];
                    }
                    let fz = 1.0 - (c_z - qz[l]).abs() * inv_zmax;
                    let fnrm = 1.0 - dist2(c_n, [qnx[l], qny[l], qnz[l]]).sqrt() * inv_nmax;
                    // sqrt(a) * sqrt(b) as sqrt(a * b): one square root fewer per weight.
                    let w = exp_neg(-e.min(EXPONENT_MAX)) * (fz.max(0.0) * fnrm.max(0.0)).sqrt();
                    let keep = ((l as u32) < remaining) & (e <= EXPONENT_MAX) & (fz > 0.0) & (fnrm > 0.0) & (w >= WEIGHT_MIN);
                    let w = if keep { w } else { 0.0 };
                    acc_w[l] += w;
                    acc_r[l] += w * qcr[l];
                    acc_g[l] += w * qcg[l];
                    acc_b[l] += w * qcb[l];
                }
            }
        }
        let den = hsum(&acc_w);
        if den > 0.0 {
            [hsum(&acc_r) / den, hsum(&acc_g) / den, hsum(&acc_b) / den]
        } else {
            [cr[c], cg[c], cb[c]]
        }
    }

    #[inline(always)]
    fn row_fast<const PENALTY: bool>(&self, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        for (x, px) in dst.chunks_exact_mut(3).enumerate() {
            px.copy_from_slice(&self.pixel_fast::<PENALTY>(pl, k, x, y, height));
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn row_avx2<const PENALTY: bool>(&self, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        self.row_fast::<PENALTY>(pl, k, y, height, dst)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn row_avx512<const PENALTY: bool>(&self, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        self.row_fast::<PENALTY>(pl, k, y, height, dst)
    }

    fn row_dispatch<const PENALTY: bool>(&self, isa: Isa, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` is only constructed for use after `supported()` said yes
            // (checked again in debug builds).
            Isa::Avx2 => {
                debug_assert!(isa.supported());
                unsafe { self.row_avx2::<PENALTY>(pl, k, y, height, dst) }
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX-512F.
            Isa::Avx512 => {
                debug_assert!(isa.supported());
                unsafe { self.row_avx512::<PENALTY>(pl, k, y, height, dst) }
            }
            _ => self.row_fast::<PENALTY>(pl, k, y, height, dst),
        }
    }

    /// Filters row `y` of output frame `k` into `dst` (W * 3 values).
    pub fn row(&self, path: KernelPath, penalty: bool, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        match path {
            KernelPath::Reference => {
                for (x, px) in dst.chunks_exact_mut(3).enumerate() {
                    px.copy_from_slice(&self.pixel_reference(pl, k, x, y, height));
                }
            }
            KernelPath::Fast(isa) if penalty => self.row_dispatch::<true>(isa, pl, k, y, height, dst),
            KernelPath::Fast(isa) => self.row_dispatch::<false>(isa, pl, k, y, height, dst),
        }
    }
}

/// Sum of the lanes in a fixed pairwise order.
#[inline(always)]
fn hsum(a: &[f32; LANES]) -> f32 {
    let mut v = *a;
    let mut n = LANES;
    while n > 1 {
        n /= 2;
        for i in 0..n {
            v[i] += v[i + n];
        }
    }
    v[0]
}
