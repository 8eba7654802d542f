//! Mode `NoShift`'s fast kernel: the 2D window over the frames' average (METHOD.md
//! section 4), with each neighbour's penalty.
//!
//! Why it is laid out this way:
//! - Lanes are 16 neighbouring centre pixels, as in [`crate::shift`], whose weight function
//!   (`shift::weights`) it shares, on the same padded planes ([`ShiftPlanes`] with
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

use crate::kernel::{spatial_exponent, WEIGHT_MIN};
use crate::params::{ColorSpace, FilterParams};
#[cfg(target_arch = "x86_64")]
use crate::shift::Separate;
use crate::shift::{accumulate, load_plane, weights, Factors, Feat, Fused, MulAdd, ShiftPlanes};
use crate::simd::{Isa, LANES};

/// Mode noshift's kernel bound to one parameter set.
pub struct NoShiftKernel {
    radius: usize,
    /// The forward half of the window: (dy, dx, negated spatial exponent).
    forward: Vec<(usize, isize, f32)>,
    factors: Factors,
    guide: bool,
}

/// Scratch space of one call: the ring of forward pair weights.
#[derive(Debug, Clone, Default)]
pub struct NoShiftScratch {
    /// `[centre row mod (r + 1)][forward offset][padded x]`, rows as long as the planes'.
    ring: Vec<f32>,
}

/// 2^100 and 2^-100 (decimal literals: `f32::from_bits` is const only from Rust 1.83, past
/// the crate's minimum version; the tests check that they are exact).
const UP: f32 = 1.267_650_6e30;
const DOWN: f32 = 7.888_609e-31;

/// `w * p` per lane, 0 below `WEIGHT_MIN`. Both factors are 0 or at least ~1e-35, so the
/// product can fall far below the smallest normal float, and a denormal result costs a
/// microcode assist (it made the bench's K = 4 stack, whose spreads are large, 1.15x
/// slower to denoise): the product is taken of `w * 2^100`, which cannot underflow, and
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
                    forward.push((dy as usize, dx, -spatial_exponent(params, dx as i64, dy as i64, [0.0; 2], [0.0; 2])));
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
    pub fn rows(&self, isa: Isa, pl: &ShiftPlanes, rows: Range<usize>, height: usize, scratch: &mut NoShiftScratch, out: &mut [f32]) {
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
    unsafe fn rows_avx2(&self, pl: &ShiftPlanes, rows: Range<usize>, height: usize, scratch: &mut NoShiftScratch, out: &mut [f32]) {
        self.rows_generic::<Fused>(pl, rows, height, scratch, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx2,fma")]
    unsafe fn rows_avx512(&self, pl: &ShiftPlanes, rows: Range<usize>, height: usize, scratch: &mut NoShiftScratch, out: &mut [f32]) {
        self.rows_generic::<Fused>(pl, rows, height, scratch, out)
    }

    #[inline(always)]
    fn rows_generic<M: MulAdd>(&self, pl: &ShiftPlanes, rows: Range<usize>, height: usize, scratch: &mut NoShiftScratch, out: &mut [f32]) {
        if self.guide {
            self.rows_impl::<M, true>(pl, rows, height, scratch, out)
        } else {
            self.rows_impl::<M, false>(pl, rows, height, scratch, out)
        }
    }

    #[inline(always)]
    fn rows_impl<M: MulAdd, const GUIDE: bool>(&self, pl: &ShiftPlanes, rows: Range<usize>, height: usize, scratch: &mut NoShiftScratch, out: &mut [f32]) {
        let (w, r, s) = (pl.width, self.radius, pl.stride);
        let pen = pl.penalty_plane();
        assert!(pl.frames == 1 && pl.pad == r && pen == if GUIDE { 13 } else { 10 } && pl.planes == pen + 1);
        assert!(pl.first_row <= rows.start.saturating_sub(r) && pl.first_row + pl.rows >= (rows.end + r).min(height) && rows.end <= height);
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
        // Ring index of offset `f`'s pair weight of centre row `y` at x (x may be < 0).
        let slot = |y: usize, f: usize, x: isize| ((y % ring_rows) * nf + f) * s + (r as isize + x) as usize;
        let at = |y: usize, x: isize| (pl.base(y, 0) as isize + x) as usize;
        for y in rows.clone() {
            // The forward offsets whose rows are inside the image (they come in row order).
            let valid = self.forward.iter().take_while(|(dy, _, _)| y + dy < height).count();
            for xc in (0..w).step_by(LANES) {
                let ci = at(y, xc as isize);
                // SAFETY (every load from `data`): see the assertion on its length above;
                // the ring's loads and stores are inside rows of length `s` likewise.
                let c = unsafe { Feat::load::<GUIDE>(data, ci, s) };
                let mut acc = [[0.0_f32; LANES]; 4];
                // The forward half: computed (two offsets at a time) and, but for the
                // centre's own row, kept for the rows below.
                let mut f = 0;
                while f < valid {
                    let n = if f + 1 < valid { 2 } else { 1 };
                    let qi: [usize; 2] = std::array::from_fn(|i| {
                        let (dy, dx, _) = self.forward[(f + i).min(valid - 1)];
                        at(y + dy, xc as isize + dx)
                    });
                    let (q0, q1) = unsafe { (Feat::load::<GUIDE>(data, qi[0], s), Feat::load::<GUIDE>(data, qi[1], s)) };
                    let b = if n == 2 {
                        weights::<M, 2>(&self.factors, [[self.forward[f].2; LANES], [self.forward[f + 1].2; LANES]], [(&c, &q0), (&c, &q1)])
                    } else {
                        [weights::<M, 1>(&self.factors, [[self.forward[f].2; LANES]], [(&c, &q0)])[0], [0.0; LANES]]
                    };
                    for (i, q) in [q0, q1].iter().enumerate().take(n) {
                        if self.forward[f + i].0 > 0 {
                            let at_ring = slot(y, f + i, xc as isize);
                            ring[at_ring..at_ring + LANES].copy_from_slice(&b[i]);
                        }
                        let p = unsafe { load_plane(data, qi[i], s, pen) };
                        accumulate::<M>(&mut acc, &scaled(&b[i], &p), &q.c);
                    }
                    f += n;
                }
                // The backward half: what the neighbour kept, or computed here where the
                // neighbour's row was not a centre row of this call, and in the centre's own
                // row (reading back a pair stored just now, shifted by dx, would wait for
                // the store to retire).
                for (f, &(dy, dx, nsp)) in self.forward.iter().enumerate() {
                    if dy > y {
                        continue;
                    }
                    let (qy, qx) = (y - dy, xc as isize - dx);
                    let qi = at(qy, qx);
                    let b = if dy > 0 && qy >= rows.start {
                        let i = slot(qy, f, qx);
                        unsafe { load_plane(ring, i, s, 0) }
                    } else {
                        let q = unsafe { Feat::load::<GUIDE>(data, qi, s) };
                        weights::<M, 1>(&self.factors, [[nsp; LANES]], [(&c, &q)])[0]
                    };
                    let (qc, p) = unsafe { (Feat::load_color(data, qi, s), load_plane(data, qi, s, pen)) };
                    accumulate::<M>(&mut acc, &scaled(&b, &p), &qc);
                }
                // The centre's own weight is its penalty factor; where every weight is 0 the
                // output is its own colour (as in the reference).
                let own = unsafe { load_plane(data, ci, s, pen) };
                let dst = &mut out[((y - rows.start) * w + xc) * 3..((y - rows.start) * w + (xc + LANES).min(w)) * 3];
                for (l, px) in dst.chunks_exact_mut(3).enumerate() {
                    let own = if own[l] >= WEIGHT_MIN { own[l] } else { 0.0 };
                    let den = own + acc[0][l];
                    for ch in 0..3 {
                        let colour = c.c[ch][l];
                        px[ch] = if den > 0.0 { M::fma(own, colour, acc[1 + ch][l]) / den } else { colour };
                    }
                }
            }
        }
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
