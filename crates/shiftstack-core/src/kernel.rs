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
//! standard library's `exp`, and the fast path of mode `NoShift` (one frame), which weighs
//! [`LANES`] neighbouring centres at once without branches, and is compiled for several
//! instruction sets ([`Isa`]). Mode `Shift`'s fast path is [`crate::shift`]. Tests hold
//! every fast path to 1e-5 of the reference.

use crate::features::{Planes, AB, AG, AR, CB, CG, CR, GB, GG, GR, NX, NY, NZ, PEN, Z};
use crate::params::FilterParams;
#[cfg(target_arch = "x86_64")]
use crate::shift::Separate;
use crate::shift::{weights, Factors, Feat, Fused, MulAdd};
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

/// The spatial exponent `dd / (2 sigma^2)` of METHOD.md for window offset (dx, dy) between
/// a centre of frame offset `ok` and a neighbour of frame offset `oj` (in f64, then
/// rounded: every kernel uses these same values).
pub(crate) fn spatial_exponent(params: &FilterParams, dx: i64, dy: i64, oj: [f32; 2], ok: [f32; 2]) -> f32 {
    let sigma = f64::from(params.sigma());
    let ex = dx as f64 + f64::from(oj[0]) - f64::from(ok[0]);
    let ey = dy as f64 + f64::from(oj[1]) - f64::from(ok[1]);
    ((ex * ex + ey * ey) / (2.0 * sigma * sigma)) as f32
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
    /// The weight's constants as the one-frame fast path takes them.
    factors: Factors,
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
        let mut spatial = vec![0.0_f32; frames * d * row_stride];
        for (k, ok) in offsets.iter().enumerate() {
            for dy in -r..=r {
                let row = &mut spatial[(k * d + (dy + r) as usize) * row_stride..][..d * frames];
                for dx in -r..=r {
                    for (j, oj) in offsets.iter().enumerate() {
                        row[(dx + r) as usize * frames + j] = spatial_exponent(params, dx, dy, *oj, *ok);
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
            factors: Factors::new(params),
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
                        + if pl.has_penalty() { get(PEN, q) } else { 0.0 };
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

    /// Slices of one window row (`padded` samples from `base`) of every plane, and the
    /// matching spatial exponents from `sp_at`.
    #[inline(always)]
    fn window_row<'p>(&'p self, pl: &'p Planes, base: usize, sp_at: usize, padded: usize) -> WindowRow<'p> {
        let row = |i: usize| -> &'p [f32] { &pl.plane(i)[base..base + padded] };
        debug_assert_eq!(padded % LANES, 0);
        WindowRow {
            padded,
            sp: &self.spatial[sp_at..sp_at + padded],
            g: [row(GR), row(GG), row(GB)],
            a: [row(AR), row(AG), row(AB)],
            n: [row(NX), row(NY), row(NZ)],
            z: row(Z),
            c: [row(CR), row(CG), row(CB)],
            // Only mode NoShift has (and reads) the penalty plane.
            pen: if pl.has_penalty() { row(PEN) } else { &[] },
        }
    }

    /// One weight (METHOD.md section 2) from the spatial exponent and the two samples'
    /// features; 0 where a factor cuts it off or it is below `WEIGHT_MIN`. `pen`: the
    /// neighbour's spread penalty (mode `NoShift`; 0 otherwise).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn weight(&self, sp: f32, ca: [f32; 3], cg: [f32; 3], cn: [f32; 3], cz: f32, qa: [f32; 3], qg: [f32; 3], qn: [f32; 3], qz: f32, pen: f32, inv_zmax: f32, inv_nmax: f32) -> f32 {
        let e = sp + self.inv_2ktex2 * dist2(ca, qa) + self.inv_2kcol2 * dist2(cg, qg) + pen;
        let fz = 1.0 - (cz - qz).abs() * inv_zmax;
        let fnrm = 1.0 - dist2(cn, qn).sqrt() * inv_nmax;
        // sqrt(a) * sqrt(b) as sqrt(a * b): one square root fewer per weight.
        let wl = exp_neg(-e.min(EXPONENT_MAX)) * (fz.max(0.0) * fnrm.max(0.0)).sqrt();
        let keep = (e <= EXPONENT_MAX) & (fz > 0.0) & (fnrm > 0.0) & (wl >= WEIGHT_MIN);
        if keep {
            wl
        } else {
            0.0
        }
    }

    /// The weights of the chunk at `off` of a window row against centre `c`; lanes from
    /// `last` on (offsets relative to the chunk) are 0.
    #[inline(always)]
    fn chunk_weights<const PENALTY: bool>(&self, c: &Centre, row: &WindowRow, off: usize, last: u32) -> [f32; LANES] {
        let lanes = |s: &[f32]| row.lanes(s, off);
        let sp = lanes(row.sp);
        let (qgr, qgg, qgb) = (lanes(row.g[0]), lanes(row.g[1]), lanes(row.g[2]));
        let (qar, qag, qab) = (lanes(row.a[0]), lanes(row.a[1]), lanes(row.a[2]));
        let (qnx, qny, qnz, qz) = (lanes(row.n[0]), lanes(row.n[1]), lanes(row.n[2]), lanes(row.z));
        let qpen = if PENALTY { lanes(row.pen) } else { [0.0; LANES] };
        let mut w = [0.0_f32; LANES];
        for l in 0..LANES {
            let wl = self.weight(sp[l], c.a, c.g, c.n, c.z, [qar[l], qag[l], qab[l]], [qgr[l], qgg[l], qgb[l]], [qnx[l], qny[l], qnz[l]], qz[l], qpen[l], c.inv_zmax, c.inv_nmax);
            // 32-bit lane tests: 64-bit ones cost two vector compares per chunk.
            let lane = l as u32;
            w[l] = if lane < last { wl } else { 0.0 };
        }
        w
    }

    /// One frame (mode `NoShift`, or a stack of one frame): `LANES` neighbouring centres of
    /// row `y` at once, from `x0`, one centre per lane, so that no lane idles on a window
    /// row shorter than a vector (7 samples for r = 3). The centres' windows must lie inside
    /// the image horizontally (`radius <= x0`, `x0 + LANES + radius <= width`).
    ///
    /// The weights are mode shift's ([`crate::shift::weights`]: multiply-adds fused where
    /// the hardware has them, `exp` by Estrin's scheme), two neighbours at a time, each pair
    /// added to the sums only once both are known, so that their chains interleave.
    #[inline(always)]
    fn centres_1frame<M: MulAdd, const PENALTY: bool>(&self, pl: &Planes, x0: usize, y: usize, height: usize, dst: &mut [f32]) {
        debug_assert!(self.frames == 1 && x0 >= self.radius && x0 + LANES + self.radius <= pl.width);
        let r = self.radius;
        let c = chunk_feat(pl, pl.index(x0, y, 0));
        // The exponent's start: the negated spatial term, less the neighbour's penalty.
        let base = |sp: f32, qi: usize| -> [f32; LANES] {
            if PENALTY {
                chunk(pl, PEN, qi).map(|p| -sp - p)
            } else {
                [-sp; LANES]
            }
        };
        let mut acc: [[f32; LANES]; 4] = [[0.0; LANES]; 4];
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(height - 1));
        for qy in y0..=y1 {
            let sp_row = &self.spatial[(qy + r - y) * self.row_stride..][..self.diameter];
            let qi = |ix: usize| pl.index(x0 + ix - r, qy, 0);
            let pairs = self.diameter / 2;
            for ix in (0..pairs).map(|i| 2 * i) {
                let (i0, i1) = (qi(ix), qi(ix + 1));
                let [w0, w1] = weights::<M, 2>(&self.factors, [base(sp_row[ix], i0), base(sp_row[ix + 1], i1)], [(&c, &chunk_feat(pl, i0)), (&c, &chunk_feat(pl, i1))]);
                add_weighted::<M>(&mut acc, &w0, &chunk_feat(pl, i0));
                add_weighted::<M>(&mut acc, &w1, &chunk_feat(pl, i1));
            }
            for (ix, &sp) in sp_row.iter().enumerate().skip(2 * pairs) {
                let q = chunk_feat(pl, qi(ix));
                let [w] = weights::<M, 1>(&self.factors, [base(sp, qi(ix))], [(&c, &q)]);
                add_weighted::<M>(&mut acc, &w, &q);
            }
        }
        for (l, px) in dst.chunks_exact_mut(3).take(LANES).enumerate() {
            let den = acc[0][l];
            let rgb = if den > 0.0 { [acc[1][l] / den, acc[2][l] / den, acc[3][l] / den] } else { [c.c[0][l], c.c[1][l], c.c[2][l]] };
            px.copy_from_slice(&rgb);
        }
    }

    #[inline(always)]
    fn centre(&self, pl: &Planes, c: usize) -> Centre {
        let v = |p: usize| pl.plane(p)[c];
        Centre {
            g: [v(GR), v(GG), v(GB)],
            a: [v(AR), v(AG), v(AB)],
            n: [v(NX), v(NY), v(NZ)],
            z: v(Z),
            color: [v(CR), v(CG), v(CB)],
            inv_zmax: 1.0 / self.z_max,
            inv_nmax: 1.0 / self.n_max,
        }
    }

    /// The fast implementation of [`Kernel::pixel_reference`]. `PENALTY`: whether the planes
    /// carry a penalty (mode `NoShift`); it is 0 otherwise and not read.
    #[inline(always)]
    fn pixel_fast<const PENALTY: bool>(&self, pl: &Planes, k: usize, x: usize, y: usize, height: usize) -> [f32; 3] {
        let kf = self.frames;
        let c = self.centre(pl, pl.index(x, y, k));
        let win = self.window(x, y, pl.width, height);
        let len = (win.x1 - win.x0 + 1) * kf;
        let ix0 = win.x0 + self.radius - x;
        let mut acc = Acc::default();
        for qy in win.y0..=win.y1 {
            let iy = qy + self.radius - y;
            // Whole chunks: lanes past `len` read padding or neighbours and are masked off.
            let chunks = len.div_ceil(LANES);
            let row = self.window_row(pl, pl.index(win.x0, qy, 0), (k * self.diameter + iy) * self.row_stride + ix0 * kf, chunks * LANES);
            for chunk in 0..chunks {
                let off = chunk * LANES;
                let w = self.chunk_weights::<PENALTY>(&c, &row, off, (len - off) as u32);
                acc.add(&w, &row, off);
            }
        }
        let (den, rgb) = acc.sums();
        if den > 0.0 {
            rgb.map(|v| v / den)
        } else {
            c.color
        }
    }

    #[inline(always)]
    fn row_fast<M: MulAdd, const PENALTY: bool>(&self, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        let (w, r) = (pl.width, self.radius);
        let mut x = 0;
        if self.frames == 1 {
            // Pixels near the left and right borders (clipped windows) one by one, the rest
            // `LANES` centres at a time.
            while x < w {
                if x >= r && x + LANES + r <= w {
                    self.centres_1frame::<M, PENALTY>(pl, x, y, height, &mut dst[3 * x..3 * (x + LANES)]);
                    x += LANES;
                } else {
                    dst[3 * x..3 * x + 3].copy_from_slice(&self.pixel_fast::<PENALTY>(pl, k, x, y, height));
                    x += 1;
                }
            }
            return;
        }
        for (x, px) in dst.chunks_exact_mut(3).enumerate() {
            px.copy_from_slice(&self.pixel_fast::<PENALTY>(pl, k, x, y, height));
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn row_avx2<const PENALTY: bool>(&self, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        self.row_fast::<Fused, PENALTY>(pl, k, y, height, dst)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn row_avx512<const PENALTY: bool>(&self, pl: &Planes, k: usize, y: usize, height: usize, dst: &mut [f32]) {
        self.row_fast::<Fused, PENALTY>(pl, k, y, height, dst)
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
            #[cfg(target_arch = "x86_64")]
            _ => self.row_fast::<Separate, PENALTY>(pl, k, y, height, dst),
            // aarch64 (NEON) and others: fused multiply-add is part of the baseline.
            #[cfg(not(target_arch = "x86_64"))]
            _ => self.row_fast::<Fused, PENALTY>(pl, k, y, height, dst),
        }
    }

    /// Mode `Shift` with the plain reference: filters rows `band` of every frame into
    /// `outputs[k]` (the band's rows of frame k), each pixel on its own. The fast paths of
    /// this mode are in [`crate::shift`].
    pub fn band_reference(&self, pl: &Planes, band: std::ops::Range<usize>, height: usize, outputs: &mut [&mut [f32]]) {
        let row_len = pl.width * 3;
        for (k, out) in outputs.iter_mut().enumerate() {
            for (i, dst) in out.chunks_exact_mut(row_len).enumerate() {
                self.row(KernelPath::Reference, false, pl, k, band.start + i, height, dst);
            }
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

/// `LANES` values of plane `p` from index `i`.
#[inline(always)]
fn chunk(pl: &Planes, p: usize, i: usize) -> [f32; LANES] {
    let s = pl.plane(p);
    assert!(i + LANES <= s.len());
    // SAFETY: `i + LANES <= s.len()` was just checked.
    unsafe { *(s.as_ptr().add(i) as *const [f32; LANES]) }
}

/// The features of `LANES` samples from index `i` (one frame).
#[inline(always)]
fn chunk_feat(pl: &Planes, i: usize) -> Feat {
    let v = |p: usize| chunk(pl, p, i);
    Feat {
        c: [v(CR), v(CG), v(CB)],
        a: [v(AR), v(AG), v(AB)],
        n: [v(NX), v(NY), v(NZ)],
        z: v(Z),
        g: [v(GR), v(GG), v(GB)],
    }
}

/// Adds weights `w` and the weighted colours of `q` into the sums `acc` (weight, r, g, b).
#[inline(always)]
fn add_weighted<M: MulAdd>(acc: &mut [[f32; LANES]; 4], w: &[f32; LANES], q: &Feat) {
    for l in 0..LANES {
        acc[0][l] += w[l];
        for ch in 0..3 {
            acc[1 + ch][l] = M::fma(w[l], q.c[ch][l], acc[1 + ch][l]);
        }
    }
}

/// The features of a centre sample, broadcast against the lanes.
struct Centre {
    g: [f32; 3],
    a: [f32; 3],
    n: [f32; 3],
    z: f32,
    color: [f32; 3],
    inv_zmax: f32,
    inv_nmax: f32,
}

/// One window row of every plane: every slice has exactly `padded` values, a multiple of
/// `LANES` (established by `Kernel::window_row`, which slices with bounds checks).
struct WindowRow<'p> {
    padded: usize,
    sp: &'p [f32],
    g: [&'p [f32]; 3],
    a: [&'p [f32]; 3],
    n: [&'p [f32]; 3],
    z: &'p [f32],
    c: [&'p [f32]; 3],
    pen: &'p [f32],
}

/// Per-lane sums of weights and weighted colours.
#[derive(Default)]
struct Acc {
    w: [f32; LANES],
    r: [f32; LANES],
    g: [f32; LANES],
    b: [f32; LANES],
}

impl WindowRow<'_> {
    /// The chunk at `off` of `s`, one of this row's slices.
    #[inline(always)]
    fn lanes(&self, s: &[f32], off: usize) -> [f32; LANES] {
        // The checked form costs a compare and branch per plane and chunk in the hottest
        // loop (LLVM cannot tell that the slices have one length), so the check is made once
        // here, for the row length every slice of the row has.
        assert!(off + LANES <= self.padded);
        debug_assert_eq!(s.len(), self.padded);
        // SAFETY: `s` is one of this row's slices, all of length `self.padded`, and
        // `off + LANES <= self.padded` was just checked.
        unsafe { *(s.as_ptr().add(off) as *const [f32; LANES]) }
    }
}

impl Acc {
    #[inline(always)]
    fn add(&mut self, w: &[f32; LANES], row: &WindowRow, off: usize) {
        let lanes = |s: &[f32]| row.lanes(s, off);
        let (cr, cg, cb) = (lanes(row.c[0]), lanes(row.c[1]), lanes(row.c[2]));
        for l in 0..LANES {
            self.w[l] += w[l];
            self.r[l] += w[l] * cr[l];
            self.g[l] += w[l] * cg[l];
            self.b[l] += w[l] * cb[l];
        }
    }

    #[inline(always)]
    fn sums(&self) -> (f32, [f32; 3]) {
        (hsum(&self.w), [hsum(&self.r), hsum(&self.g), hsum(&self.b)])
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
