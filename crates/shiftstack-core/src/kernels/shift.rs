//! Mode `Shift`'s fast kernel: the weights of [`crate::kernels::reference`] (docs/method.md section 2) for
//! sixteen neighbouring centre pixels of one frame at a time.
//!
//! Why it is laid out this way:
//! - Lanes are centre pixels: 16 consecutive pixels of frame k against the 16 pixels of
//!   frame j moved by one window offset d = (dx, dy). Every lane does useful work whatever
//!   K and r are (a window row, 2r + 1 pixels of K samples, left lanes idle for small K),
//!   the spatial term is one scalar per (d, j, k), and a lane's sums need no reduction
//!   across lanes.
//! - The weight is symmetric in its two samples. Within a band, the pair (k, p; j, p + d)
//!   is weighed once, by the centre from which d points forward (after (0, 0) in row order;
//!   for d = 0, by the lower frame, k < j), and added to both samples' sums: the centre's
//!   in registers, the partner's in band accumulators. So a forward offset weighs every
//!   partner frame against every centre frame (K by K, so that no weight is left alone for
//!   want of a second one to interleave with), and a backward offset nothing. Partners in halo rows are no band's centres here: their pairs are weighed
//!   from this side only, in full.
//! - For one chunk of centres the loops run over offsets, then partner frames j, then centre
//!   frames k: a partner's features are loaded once for all k, and the K centres' features
//!   and sums (a few KB) stay in the L1 cache.
//! - Rows are padded with `radius` sentinel samples on either side (a depth no real sample
//!   comes within z_max of, and zeros), and with a chunk more on the right, so that no
//!   lane needs a mask: a sentinel weighs 0 with every real sample, and what sentinels add
//!   to each other's sums is never read. Rows are whole chunks long, and x = 0 of every
//!   row starts a cache line, so that the centre chunks' loads never span two lines.
//!
//! Its padded planes ([`ShiftPlanes`], with one frame and a penalty plane) and its weight
//! function (`weights`) also serve mode noshift's kernel ([`crate::kernels::noshift`]).
//!
//! The order of every sum depends on the band and the 16-pixel chunk only, never on the
//! vector width, so the AVX2 and AVX-512 paths give the same bits (aarch64's should too; it
//! is not tested here). They use fused multiply-adds; baseline x86-64 has none, and rounds
//! differently (tests hold every path to the plain reference).

use std::ops::Range;

use super::planes::{aligned, load_plane, spatial_unit, Feat, ShiftPlanes, C};
use super::reference::spatial_exponent;
use super::weight::{
    accumulate, pipelined, weights, weights_begin, Factors, Fused, MulAdd, PairList, Separate, Stage, Sums,
};
use crate::offsets::Offsets;
use crate::params::{ColorSpace, FilterParams};
use crate::util::pages::zeroed;
use crate::util::simd::{Isa, LANES};

/// Asks for share `slot` of `slots` of the cache lines that the next chunk of centres will
/// read first in partner row `qy` of frame `j`: its planes and, in the band, its sums, one
/// chunk ahead. No hardware prefetcher follows the some 1,100 streams of a chunk (K = 16,
/// r = 3). Each visit of a partner asks for a few, so that the prefetches do not come in
/// one burst when a chunk starts; only the rows a chunk visits are asked for.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn prefetch_share(
    pl: &ShiftPlanes,
    sums: &[f32],
    band: &Range<usize>,
    qy: usize,
    j: usize,
    xc: usize,
    slot: usize,
    slots: usize,
) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let ahead = xc + 2 * LANES + pl.pad;
        if ahead >= pl.width + pl.pad {
            return;
        }
        let s = pl.stride;
        let b = pl.base(qy, j) + ahead;
        for p in (slot..pl.planes).step_by(slots) {
            // SAFETY: prefetching has no effect on memory; the address is inside `data`.
            unsafe { _mm_prefetch::<_MM_HINT_T0>(pl.data.as_ptr().add(b + p * s) as *const i8) };
        }
        if band.contains(&qy) {
            let m = ((qy - band.start) * pl.frames + j) * 4 * s + ahead;
            for p in (slot..4).step_by(slots) {
                // SAFETY: as above, inside `sums`.
                unsafe { _mm_prefetch::<_MM_HINT_T0>(sums.as_ptr().add(m + p * s) as *const i8) };
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = (pl, sums, band, qy, j, xc, slot, slots);
}

/// Adds one chunk's sums into the band accumulators at `m` (plane 0; planes `s` apart).
#[inline(always)]
fn add_into(sums: &mut [f32], m: usize, s: usize, chunk: &Sums) {
    for (p, plane) in chunk.iter().enumerate() {
        let dst = &mut sums[m + p * s..m + p * s + LANES];
        for l in 0..LANES {
            dst[l] += plane[l];
        }
    }
}

/// Scratch space of one band: the partners' sums and one chunk's centre sums.
#[derive(Debug, Clone, Default)]
pub struct ShiftScratch {
    /// Sums of every sample of the band's rows, laid out like [`ShiftPlanes`] with 4 planes.
    sums: Vec<f32>,
    centre: Vec<Sums>,
    weights: Vec<[f32; LANES]>,
}

/// Partner chunk `q` against the centre chunks of frames 0..`nsp.len()` at `centre`
/// (plane-0 index of frame 0; frames `frame_step` apart), `nsp[k]` being the negated spatial
/// exponent of the pair with frame k. `PIX`: offsets differ per pixel, and the spatial
/// exponent is computed for each pair of lanes from their offset planes instead.
struct Centres<'a, const GUIDE: bool, const PIX: bool> {
    factors: &'a Factors,
    data: &'a [f32],
    s: usize,
    q: &'a Feat,
    nsp: &'a [f32],
    centre: usize,
    frame_step: usize,
    pix: &'a PixelSpatial,
}

/// What a pair's spatial exponent needs where offsets differ per pixel: the partner chunk's
/// position relative to the centres' pixels, `d + o_q` (the window offset and the partner's
/// offsets), and the plane of the centres' offsets, all in units of sqrt(2) sigma.
struct PixelSpatial {
    q: [[f32; LANES]; 2],
    plane: usize,
}

impl<const GUIDE: bool, const PIX: bool> Centres<'_, GUIDE, PIX> {
    /// Centre chunk `k`.
    #[inline(always)]
    fn load(&self, k: usize) -> Feat {
        // SAFETY: `band_impl` checked that every centre chunk of the band lies in `data`.
        unsafe { Feat::load::<GUIDE>(self.data, self.centre + k * self.frame_step, self.s) }
    }

    /// The negated spatial exponents of centre chunk `k` with the partner.
    #[inline(always)]
    fn spatial<M: MulAdd>(&self, k: usize) -> [f32; LANES] {
        if !PIX {
            return [self.nsp[k]; LANES];
        }
        let p = self.pix;
        let i = self.centre + k * self.frame_step;
        // SAFETY: as for `load`; the offset planes are planes of the same block.
        let (cx, cy) = unsafe {
            (load_plane(self.data, i, self.s, p.plane), load_plane(self.data, i, self.s, p.plane + 1))
        };
        let mut out = [0.0_f32; LANES];
        for l in 0..LANES {
            let (ex, ey) = (p.q[0][l] - cx[l], p.q[1][l] - cy[l]);
            out[l] = -M::fma(ey, ey, ex * ex);
        }
        out
    }
}

impl<const GUIDE: bool, const PIX: bool> PairList for Centres<'_, GUIDE, PIX> {
    #[inline(always)]
    fn begin<M: MulAdd>(&self, k: usize) -> [Stage; 2] {
        let (c0, c1) = (self.load(k), self.load(k + 1));
        weights_begin::<M, 2>(
            self.factors,
            [self.spatial::<M>(k), self.spatial::<M>(k + 1)],
            [(&c0, self.q), (&c1, self.q)],
        )
    }

    #[inline(always)]
    fn single<M: MulAdd>(&self, k: usize) -> [f32; LANES] {
        weights::<M, 1>(self.factors, [self.spatial::<M>(k)], [(&self.load(k), self.q)])[0]
    }
}

/// Mode `Shift`'s kernel bound to one stack's offsets and one parameter set.
pub struct ShiftKernel {
    frames: usize,
    radius: usize,
    /// Negated spatial exponents `-dd / (2 sigma^2)`, indexed `[dy][dx][j][k]`: the k loop
    /// reads them in order.
    neg_spatial: Vec<f32>,
    factors: Factors,
    guide: bool,
    /// Offsets differ per pixel: each pair's spatial exponent comes from the planes' offsets
    /// (in units of `unit`); `neg_spatial` then holds the zero-offset table, of which only
    /// the slices' lengths (the centre frames a partner meets) are read.
    per_pixel: bool,
    unit: f32,
}

impl ShiftKernel {
    pub fn new(frames: usize, offsets: Offsets, params: &FilterParams) -> Self {
        debug_assert_eq!(offsets.len(), frames);
        let per_pixel = offsets.per_pixel();
        let shared = vec![[0.0_f32; 2]; frames];
        let offsets = match offsets {
            Offsets::Frames(o) => o,
            Offsets::Sobol { .. } => &shared[..],
        };
        let r = params.radius as i64;
        let mut neg_spatial = Vec::with_capacity((2 * params.radius + 1).pow(2) * frames * frames);
        for dy in -r..=r {
            for dx in -r..=r {
                for oj in offsets {
                    neg_spatial.extend(offsets.iter().map(|ok| -spatial_exponent(params, dx, dy, *oj, *ok)));
                }
            }
        }
        Self {
            frames,
            radius: params.radius,
            neg_spatial,
            factors: Factors::new(params),
            guide: params.color_space != ColorSpace::Hdr,
            per_pixel,
            unit: spatial_unit(params),
        }
    }

    /// Partner chunk `q` against centre frames 0..`nsp.len()` of the chunk at `centre`
    /// (plane-0 index of frame 0; frames `frame_step` apart), `nsp[k]` being the negated
    /// spatial exponent of the pair with frame k. `BOTH`: add each weight to the partner's
    /// sums too (returned).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn partner<M: MulAdd, const GUIDE: bool, const PIX: bool, const BOTH: bool>(
        &self,
        data: &[f32],
        s: usize,
        q: &Feat,
        pix: &PixelSpatial,
        nsp: &[f32],
        centre: usize,
        frame_step: usize,
        sums: &mut [Sums],
        wbuf: &mut [[f32; LANES]],
    ) -> Sums {
        // Two passes: first every centre's weights, two at a time, then the sums. Adding
        // each weight as soon as it was known left the scheduler full of additions waiting
        // for the end of a chain, and the core stalled (a microbenchmark of this function:
        // 68 cycles per 16 weights, against 47 in two passes).
        let wbuf = &mut wbuf[..nsp.len()];
        let centres =
            Centres::<GUIDE, PIX> { factors: &self.factors, data, s, q, nsp, centre, frame_step, pix };
        pipelined::<M, _>(&centres, wbuf);
        let mut qs: Sums = [[0.0; LANES]; 4];
        for (k, (w, cs)) in wbuf.iter().zip(sums.iter_mut()).enumerate() {
            accumulate::<M>(cs, w, &q.c);
            if BOTH {
                // SAFETY: `band_impl` checked that every centre chunk of the band lies in `data`.
                let c = unsafe { Feat::load_color(data, centre + k * frame_step, s) };
                accumulate::<M>(&mut qs, w, &c);
            }
        }
        qs
    }

    /// Filters rows `band` of every frame into `outputs`.
    #[inline(always)]
    fn band_impl<M: MulAdd, const GUIDE: bool, const PIX: bool, O: BandRows + ?Sized>(
        &self,
        pl: &ShiftPlanes,
        band: Range<usize>,
        height: usize,
        scratch: &mut ShiftScratch,
        outputs: &mut O,
    ) {
        let (kf, w, r) = (self.frames, pl.width, self.radius as isize);
        let (s, np, d) = (pl.stride, pl.planes, 2 * self.radius + 1);
        assert_eq!(np, if GUIDE { 13 } else { 10 } + if PIX { 2 } else { 0 });
        assert_eq!(pl.offset > 0, PIX);
        assert!(
            pl.frames == kf
                && pl.pad == self.radius
                && pl.first_row <= band.start.saturating_sub(self.radius)
        );
        assert!(pl.first_row + pl.rows >= (band.end + self.radius).min(height) && band.end <= height);
        let data = &pl.data[..];
        let frame_step = np * s;
        // Every chunk read starts at x in [-pad, w) and reads LANES values of each plane:
        // inside its row block (stride >= w + 2 pad + LANES), so inside `data`.
        assert!(data.len() >= pl.origin() + pl.rows * kf * frame_step);
        let sums_row = kf * 4 * s;
        zeroed(&mut scratch.sums, band.len() * sums_row + LANES);
        // The band sums, laid out like the planes (4 per frame), also from a cache line.
        let so = aligned(&scratch.sums, pl.pad);
        scratch.centre.clear();
        scratch.centre.resize(kf, [[0.0; LANES]; 4]);
        scratch.weights.resize(kf, [0.0; LANES]);
        let (sums, centre_sums, weights) = (&mut scratch.sums, &mut scratch.centre, &mut scratch.weights);
        for y in band.clone() {
            for xc in (0..w).step_by(LANES) {
                centre_sums.iter_mut().for_each(|c| *c = [[0.0; LANES]; 4]);
                let centre = pl.base(y, 0) + xc;
                for dy in -r..=r {
                    let qy = y as isize + dy;
                    if qy < 0 || qy >= height as isize {
                        continue;
                    }
                    let qy = qy as usize;
                    let in_band = band.contains(&qy);
                    for dx in -r..=r {
                        let forward = dy > 0 || (dy == 0 && dx > 0);
                        let own = dy == 0 && dx == 0;
                        if in_band && !forward && !own {
                            // Weighed by the partner, whose offset to this centre points forward.
                            continue;
                        }
                        let at = ((dy + r) as usize * d + (dx + r) as usize) * kf;
                        // The visits of this row share its prefetches: 2r + 1 of them, or
                        // r + 1 in the centre's own row (its own pixel, then forward).
                        let (slot, slots) = if in_band && dy == 0 {
                            (dx as usize, self.radius + 1)
                        } else {
                            ((dx + r) as usize, d)
                        };
                        for j in 0..kf {
                            prefetch_share(pl, &sums[so..], &band, qy, j, xc, slot, slots);
                            // Centres this partner is weighed against from here: all of them
                            // (halo partners, forward offsets), or at the centre's own pixel
                            // (always in the band) the frames below the partner's.
                            let k_end = if own { j } else { kf };
                            if k_end == 0 {
                                continue;
                            }
                            let qi = (pl.base(qy, j) + xc + (dx + r) as usize) - self.radius;
                            // SAFETY: see the assertion on `data.len()` above.
                            let q = unsafe { Feat::load::<GUIDE>(data, qi, s) };
                            let pix = PixelSpatial {
                                q: if PIX {
                                    // SAFETY: as above.
                                    let (ox, oy) = unsafe {
                                        (
                                            load_plane(data, qi, s, pl.offset),
                                            load_plane(data, qi, s, pl.offset + 1),
                                        )
                                    };
                                    let (ux, uy) = (dx as f32 * self.unit, dy as f32 * self.unit);
                                    [ox.map(|o| ux + o), oy.map(|o| uy + o)]
                                } else {
                                    [[0.0; LANES]; 2]
                                },
                                plane: pl.offset,
                            };
                            let nsp = &self.neg_spatial[(at + j) * kf..][..k_end];
                            if !in_band {
                                self.partner::<M, GUIDE, PIX, false>(
                                    data,
                                    s,
                                    &q,
                                    &pix,
                                    nsp,
                                    centre,
                                    frame_step,
                                    centre_sums,
                                    weights,
                                );
                                continue;
                            }
                            let qs = self.partner::<M, GUIDE, PIX, true>(
                                data,
                                s,
                                &q,
                                &pix,
                                nsp,
                                centre,
                                frame_step,
                                centre_sums,
                                weights,
                            );
                            let m = so
                                + (qy - band.start) * sums_row
                                + j * 4 * s
                                + pl.pad
                                + xc
                                + (dx + r) as usize
                                - self.radius;
                            add_into(sums, m, s, &qs);
                        }
                    }
                }
                for (k, cs) in centre_sums.iter().enumerate() {
                    add_into(sums, so + (y - band.start) * sums_row + k * 4 * s + pl.pad + xc, s, cs);
                }
            }
        }
        // Each sample's own weight (1) and colour, then the division, row by row.
        for yb in 0..band.len() {
            for k in 0..kf {
                let m = so + yb * sums_row + k * 4 * s + pl.pad;
                let c = pl.base(band.start + yb, k);
                for (x, px) in outputs.row(k, yb, 3 * w).chunks_exact_mut(3).enumerate() {
                    let den = 1.0 + sums[m + x];
                    for ch in 0..3 {
                        px[ch] = (data[c + (C + ch) * s + x] + sums[m + (1 + ch) * s + x]) / den;
                    }
                }
            }
            outputs.done(yb);
        }
    }

    #[inline(always)]
    fn band_generic<M: MulAdd, O: BandRows + ?Sized>(
        &self,
        pl: &ShiftPlanes,
        band: Range<usize>,
        height: usize,
        scratch: &mut ShiftScratch,
        outputs: &mut O,
    ) {
        match (self.guide, self.per_pixel) {
            (true, false) => self.band_impl::<M, true, false, O>(pl, band, height, scratch, outputs),
            (false, false) => self.band_impl::<M, false, false, O>(pl, band, height, scratch, outputs),
            (true, true) => self.band_impl::<M, true, true, O>(pl, band, height, scratch, outputs),
            (false, true) => self.band_impl::<M, false, true, O>(pl, band, height, scratch, outputs),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn band_avx2<O: BandRows + ?Sized>(
        &self,
        pl: &ShiftPlanes,
        band: Range<usize>,
        height: usize,
        scratch: &mut ShiftScratch,
        outputs: &mut O,
    ) {
        self.band_generic::<Fused, O>(pl, band, height, scratch, outputs)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn band_avx512<O: BandRows + ?Sized>(
        &self,
        pl: &ShiftPlanes,
        band: Range<usize>,
        height: usize,
        scratch: &mut ShiftScratch,
        outputs: &mut O,
    ) {
        self.band_generic::<Fused, O>(pl, band, height, scratch, outputs)
    }

    /// Filters rows `band` of every frame into `outputs` (for instance the band's rows of
    /// each frame, `[&mut [f32]]`), from planes that hold the band and its halo.
    pub fn band<O: BandRows + ?Sized>(
        &self,
        isa: Isa,
        pl: &ShiftPlanes,
        band: Range<usize>,
        height: usize,
        scratch: &mut ShiftScratch,
        outputs: &mut O,
    ) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` is only used after `supported()` said yes.
            Isa::Avx2 => {
                debug_assert!(isa.supported());
                unsafe { self.band_avx2(pl, band, height, scratch, outputs) }
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX-512F (which implies AVX2 and FMA).
            Isa::Avx512 => {
                debug_assert!(isa.supported());
                unsafe { self.band_avx512(pl, band, height, scratch, outputs) }
            }
            #[cfg(target_arch = "x86_64")]
            _ => self.band_generic::<Separate, O>(pl, band, height, scratch, outputs),
            // aarch64 (NEON) and others: fused multiply-add is part of the baseline.
            #[cfg(not(target_arch = "x86_64"))]
            _ => self.band_generic::<Fused, O>(pl, band, height, scratch, outputs),
        }
    }
}

/// Where [`ShiftKernel::band`] writes: each filtered row of the band, frame by frame, then
/// `done` once every frame's row `yb` is written.
pub trait BandRows {
    /// Row `yb` of the band of frame `k`, `row_len` values (interleaved RGB).
    fn row(&mut self, k: usize, yb: usize, row_len: usize) -> &mut [f32];
    /// Every frame's row `yb` is written.
    fn done(&mut self, _yb: usize) {}
}

/// Through a reference (so that a slice of frames can be passed as `&mut dyn BandRows`).
impl<T: BandRows + ?Sized> BandRows for &mut T {
    #[inline(always)]
    fn row(&mut self, k: usize, yb: usize, row_len: usize) -> &mut [f32] {
        (**self).row(k, yb, row_len)
    }

    #[inline(always)]
    fn done(&mut self, yb: usize) {
        (**self).done(yb)
    }
}

/// The band's rows of each frame: `self[k]` holds frame k's.
impl BandRows for [&mut [f32]] {
    #[inline(always)]
    fn row(&mut self, k: usize, yb: usize, row_len: usize) -> &mut [f32] {
        &mut self[k][yb * row_len..][..row_len]
    }
}
