//! Mode `NoShift`'s fast kernel: the 2D window over the frames' average (docs/method.md
//! section 4), with each neighbour's penalty.
//!
//! Why it is laid out this way:
//! - Lanes are 16 neighbouring centre pixels, as in [`crate::kernels::shift`], whose weight function
//!   (`weight::weights`) it shares, on the same padded planes ([`ShiftPlanes`] with
//!   one frame and a penalty plane).
//! - A weight without the penalty, B(p, q), is bitwise symmetric in its two samples (every
//!   difference is squared or taken absolutely, and the spatial term depends on |q - p|):
//!   B is computed for the forward half of the window (dy > 0, or dy = 0 and dx > 0) and
//!   kept, by centre row, in a ring of r + 1 rows; the backward half of a later centre is
//!   then one unaligned load of what its neighbour computed. The weights are
//!   `B(p, q) * exp(-pen_q)`, which differs from the definition's single `exp` by rounding.
//! - Where the neighbour's row was not a centre row of this call (the first r rows), and
//!   in the centre's own row (dy = 0), B is computed directly: the same bits, so the result
//!   does not depend on how the image is cut into calls (strips, threads).

use std::ops::Range;

use crate::kernels::planes::{load_plane, Feat, ShiftPlanes};
use crate::kernels::reference::spatial_exponent;
#[cfg(target_arch = "x86_64")]
use crate::kernels::weight::Separate;
use crate::kernels::weight::{
    accumulate, pipelined, weights, weights_begin, Factors, Fused, MulAdd, PairList, Stage,
};
use crate::kernels::WEIGHT_MIN;
use crate::params::{ColorSpace, FilterParams};
use crate::util::simd::{Isa, LANES};

/// Centre chunk `c` (at x = `xc`) against the partners `pairs` of its row (index at x = 0,
/// negated spatial term).
struct Partners<'a, const GUIDE: bool> {
    factors: &'a Factors,
    data: &'a [f32],
    s: usize,
    c: &'a Feat,
    pairs: &'a [(usize, f32)],
    xc: usize,
}

impl<const GUIDE: bool> Partners<'_, GUIDE> {
    /// Partner `i`'s chunk and negated spatial term.
    #[inline(always)]
    fn load(&self, i: usize) -> (Feat, f32) {
        let (qi, nsp) = self.pairs[i];
        // SAFETY: `rows_impl` checked that every chunk it reads lies in `data`.
        (unsafe { Feat::load::<GUIDE>(self.data, qi + self.xc, self.s) }, nsp)
    }
}

impl<const GUIDE: bool> PairList for Partners<'_, GUIDE> {
    #[inline(always)]
    fn begin<M: MulAdd>(&self, i: usize) -> [Stage; 2] {
        let ((q0, n0), (q1, n1)) = (self.load(i), self.load(i + 1));
        weights_begin::<M, 2>(self.factors, [[n0; LANES], [n1; LANES]], [(self.c, &q0), (self.c, &q1)])
    }

    #[inline(always)]
    fn single<M: MulAdd>(&self, i: usize) -> [f32; LANES] {
        let (q, nsp) = self.load(i);
        weights::<M, 1>(self.factors, [[nsp; LANES]], [(self.c, &q)])[0]
    }
}

/// Mode noshift's kernel bound to one parameter set.
pub struct NoShiftKernel {
    radius: usize,
    /// The forward half of the window: (dy, dx, negated spatial exponent).
    forward: Vec<(usize, isize, f32)>,
    factors: Factors,
    guide: bool,
}

/// Scratch space of one call: the ring of forward pair weights, and one chunk's pairs.
#[derive(Debug, Clone, Default)]
pub struct NoShiftScratch {
    /// `[centre row mod (r + 1)][forward offset][padded x]`, rows as long as the planes'.
    ring: Vec<f32>,
    /// One row's computed pairs at x = 0: the partner's index (plane 0) and negated spatial
    /// term (see `rows_impl`).
    pairs: Vec<(usize, f32)>,
    /// One chunk's weights of `pairs`, in the same order.
    weights: Vec<[f32; LANES]>,
    /// Where each forward pair of the row goes in the ring at x = 0, or `NOT_IN_RING`.
    keep: Vec<usize>,
    /// Each backward offset's partner index and ring index at x = 0, or `NOT_IN_RING`.
    back: Vec<(usize, usize)>,
}

/// The ring index of a pair whose weight is not in the ring: not kept (the centre's own
/// row), or computed in the chunk that uses it.
const NOT_IN_RING: usize = usize::MAX;

/// 2^100 and 2^-100 (decimal literals: `f32::from_bits` is const only from Rust 1.83, past
/// the crate's minimum version; the tests check that they are exact).
const UP: f32 = 1.267_650_6e30;
const DOWN: f32 = 7.888_609e-31;

/// `w * p` per lane, 0 below `WEIGHT_MIN`. Both factors are 0 or at least ~1e-35, so the
/// product can fall far below the smallest normal float, and a denormal result costs a
/// microcode assist (stacks with large spreads meet many): the product is taken of `w * 2^100`, which cannot underflow, and
/// scaled back. Scaling by a power of two is exact, so the bits are those of `w * p`.
#[inline(always)]
fn scaled(w: &[f32; LANES], p: &[f32; LANES]) -> [f32; LANES] {
    let mut out = [0.0_f32; LANES];
    for l in 0..LANES {
        let v = (w[l] * UP) * p[l];
        out[l] = if v >= WEIGHT_MIN * UP { v * DOWN } else { 0.0 };
    }
    out
}

impl NoShiftKernel {
    pub fn new(params: &FilterParams) -> Self {
        let r = params.radius as isize;
        let mut forward = Vec::new();
        for dy in 0..=r {
            for dx in -r..=r {
                if dy > 0 || dx > 0 {
                    forward.push((
                        dy as usize,
                        dx,
                        -spatial_exponent(params, dx as i64, dy as i64, [0.0; 2], [0.0; 2]),
                    ));
                }
            }
        }
        Self {
            radius: params.radius,
            forward,
            factors: Factors::new(params),
            guide: params.color_space != ColorSpace::Hdr,
        }
    }

    /// Filters image rows `rows` into `out` (their W * 3 values each), from planes that
    /// hold them and their halo.
    pub fn rows(
        &self,
        isa: Isa,
        pl: &ShiftPlanes,
        rows: Range<usize>,
        height: usize,
        scratch: &mut NoShiftScratch,
        out: &mut [f32],
    ) {
        match isa {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` is only used after `supported()` said yes.
            Isa::Avx2 => {
                debug_assert!(isa.supported());
                unsafe { self.rows_avx2(pl, rows, height, scratch, out) }
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: as above, for AVX-512F (which implies AVX2 and FMA).
            Isa::Avx512 => {
                debug_assert!(isa.supported());
                unsafe { self.rows_avx512(pl, rows, height, scratch, out) }
            }
            #[cfg(target_arch = "x86_64")]
            _ => self.rows_generic::<Separate>(pl, rows, height, scratch, out),
            // aarch64 (NEON) and others: fused multiply-add is part of the baseline.
            #[cfg(not(target_arch = "x86_64"))]
            _ => self.rows_generic::<Fused>(pl, rows, height, scratch, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_avx2(
        &self,
        pl: &ShiftPlanes,
        rows: Range<usize>,
        height: usize,
        scratch: &mut NoShiftScratch,
        out: &mut [f32],
    ) {
        self.rows_generic::<Fused>(pl, rows, height, scratch, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn rows_avx512(
        &self,
        pl: &ShiftPlanes,
        rows: Range<usize>,
        height: usize,
        scratch: &mut NoShiftScratch,
        out: &mut [f32],
    ) {
        self.rows_generic::<Fused>(pl, rows, height, scratch, out)
    }

    #[inline(always)]
    fn rows_generic<M: MulAdd>(
        &self,
        pl: &ShiftPlanes,
        rows: Range<usize>,
        height: usize,
        scratch: &mut NoShiftScratch,
        out: &mut [f32],
    ) {
        if self.guide {
            self.rows_impl::<M, true>(pl, rows, height, scratch, out)
        } else {
            self.rows_impl::<M, false>(pl, rows, height, scratch, out)
        }
    }

    #[inline(always)]
    fn rows_impl<M: MulAdd, const GUIDE: bool>(
        &self,
        pl: &ShiftPlanes,
        rows: Range<usize>,
        height: usize,
        scratch: &mut NoShiftScratch,
        out: &mut [f32],
    ) {
        let (w, r, s) = (pl.width, self.radius, pl.stride);
        let pen = pl.penalty_plane();
        assert!(pl.frames == 1 && pl.pad == r && pen == if GUIDE { 13 } else { 10 } && pl.planes == pen + 1);
        assert!(
            pl.first_row <= rows.start.saturating_sub(r)
                && pl.first_row + pl.rows >= (rows.end + r).min(height)
                && rows.end <= height
        );
        assert_eq!(out.len(), rows.len() * w * 3);
        let data = &pl.data[..];
        // Every chunk read starts at x in [-pad, w) and reads LANES values of each plane:
        // inside its row block (stride >= w + 2 pad + LANES), so inside `data`.
        assert!(data.len() >= pl.origin() + pl.rows * pl.planes * s);
        let nf = self.forward.len();
        let ring_rows = r + 1;
        scratch.ring.clear();
        scratch.ring.resize(ring_rows * nf * s, 0.0);
        let ring = &mut scratch.ring[..];
        // Ring index of offset `f`'s pair weight of centre row `y` at x = 0 (chunks add their
        // x). The row's index is taken once per row, not per pair: an integer division.
        let slot = |y: usize, f: usize| ((y % ring_rows) * nf + f) * s + r;
        let at = |y: usize, dx: isize| (pl.base(y, 0) as isize + dx) as usize;
        let (mut pairs, mut keep, mut back) = (
            std::mem::take(&mut scratch.pairs),
            std::mem::take(&mut scratch.keep),
            std::mem::take(&mut scratch.back),
        );
        for y in rows.clone() {
            // Per row, at x = 0: the pairs computed here (partner index, negated spatial
            // term): the forward offsets whose rows are inside the image (they come in row
            // order), then the backward offsets whose pair no neighbour kept: in the
            // centre's own row (reading back a pair stored just now, shifted by dx, would
            // wait for the store to retire), and where the neighbour's row was not a centre
            // row of this call. `keep`: where a forward pair goes in the ring (not in the
            // centre's own row). `back`: each backward offset's partner and where its
            // weight is (the ring, or `NOT_IN_RING`: computed here, in the order of `pairs`).
            let valid = self.forward.iter().take_while(|(dy, _, _)| y + dy < height).count();
            pairs.clear();
            keep.clear();
            back.clear();
            for (f, &(dy, dx, nsp)) in self.forward[..valid].iter().enumerate() {
                pairs.push((at(y + dy, dx), nsp));
                keep.push(if dy > 0 { slot(y, f) } else { NOT_IN_RING });
            }
            for (f, &(dy, dx, nsp)) in self.forward.iter().enumerate() {
                if dy > y {
                    continue;
                }
                let qy = y - dy;
                if dy > 0 && qy >= rows.start {
                    back.push((at(qy, -dx), (slot(qy, f) as isize - dx) as usize));
                } else {
                    pairs.push((at(qy, -dx), nsp));
                    back.push((at(qy, -dx), NOT_IN_RING));
                }
            }
            // Every weight is written for each chunk: a resize only where the row has more.
            scratch.weights.resize(pairs.len(), [0.0; LANES]);
            for xc in (0..w).step_by(LANES) {
                let ci = at(y, xc as isize);
                // SAFETY (every load from `data`): see the assertion on its length above;
                // the ring's loads and stores are inside rows of length `s` likewise.
                let c = unsafe { Feat::load::<GUIDE>(data, ci, s) };
                let partners =
                    Partners::<GUIDE> { factors: &self.factors, data, s, c: &c, pairs: &pairs, xc };
                pipelined::<M, _>(&partners, &mut scratch.weights);
                let b = &scratch.weights[..];
                let mut acc = [[0.0_f32; LANES]; 4];
                // The forward half, kept (but for the centre's own row) for the rows below.
                for (f, (&(qi, _), &ki)) in pairs[..valid].iter().zip(&keep).enumerate() {
                    let qi = qi + xc;
                    if ki != NOT_IN_RING {
                        ring[ki + xc..ki + xc + LANES].copy_from_slice(&b[f]);
                    }
                    let (qc, p) = unsafe { (Feat::load_color(data, qi, s), load_plane(data, qi, s, pen)) };
                    accumulate::<M>(&mut acc, &scaled(&b[f], &p), &qc);
                }
                // The backward half: what the neighbour kept, or what was computed above.
                let mut next_direct = valid;
                for &(qi, ki) in &back {
                    let qi = qi + xc;
                    let w = if ki != NOT_IN_RING {
                        unsafe { load_plane(ring, ki + xc, s, 0) }
                    } else {
                        next_direct += 1;
                        b[next_direct - 1]
                    };
                    let (qc, p) = unsafe { (Feat::load_color(data, qi, s), load_plane(data, qi, s, pen)) };
                    accumulate::<M>(&mut acc, &scaled(&w, &p), &qc);
                }
                // The centre's own weight is its penalty factor; where every weight is 0 the
                // output is its own colour (as in the reference). Divided as vectors, then
                // interleaved.
                let own = unsafe { load_plane(data, ci, s, pen) };
                let mut rgb = [[0.0_f32; LANES]; 3];
                for l in 0..LANES {
                    let own = if own[l] >= WEIGHT_MIN { own[l] } else { 0.0 };
                    let den = own + acc[0][l];
                    for ch in 0..3 {
                        let colour = c.c[ch][l];
                        let v = M::fma(own, colour, acc[1 + ch][l]) / den;
                        rgb[ch][l] = if den > 0.0 { v } else { colour };
                    }
                }
                let dst = &mut out
                    [((y - rows.start) * w + xc) * 3..((y - rows.start) * w + (xc + LANES).min(w)) * 3];
                for (l, px) in dst.chunks_exact_mut(3).enumerate() {
                    px.copy_from_slice(&[rgb[0][l], rgb[1][l], rgb[2][l]]);
                }
            }
        }
        (scratch.pairs, scratch.keep, scratch.back) = (pairs, keep, back);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scaling_constants_are_exact_powers_of_two() {
        assert_eq!(UP, 2.0_f32.powi(100));
        assert_eq!(DOWN, 2.0_f32.powi(-100));
        assert_eq!(UP * DOWN, 1.0);
        // A product far below the smallest normal float is 0, one above the cut-off exact.
        assert_eq!(scaled(&[1e-20; LANES], &[1e-25; LANES]), [0.0; LANES]);
        assert_eq!(scaled(&[0.5; LANES], &[0.25; LANES]), [0.125; LANES]);
        assert_eq!(scaled(&[3e-16; LANES], &[7e-15; LANES])[0], 3e-16_f32 * 7e-15_f32);
    }
}
