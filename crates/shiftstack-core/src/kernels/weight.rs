//! The weight of a pair of 16-lane sample chunks, shared by modes shift's and noshift's fast
//! kernels: its factors' constants, a vectorisable `exp`, the two-stage software pipeline
//! over a list of pairs, and the accumulation of weighted colours.

use super::planes::Feat;
use super::WEIGHT_MIN;
use crate::params::FilterParams;
use crate::util::simd::LANES;

/// Exponents are clamped to this before `exp`: beyond it the weight is below
/// `WEIGHT_MIN` (exp(-80) = 1.8e-35) and set to 0, and the clamp keeps the result a normal
/// float.
pub(crate) const EXPONENT_CLAMP: f32 = 80.0;

/// Multiply-add as the instruction set does it best: fused where the hardware has it.
pub(crate) trait MulAdd {
    fn fma(a: f32, b: f32, c: f32) -> f32;
}

/// One rounding: `a * b + c` exactly, then rounded (AVX2, AVX-512, aarch64).
pub(crate) struct Fused;
/// Two roundings (baseline x86-64, which has no fused multiply-add instruction).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
pub(crate) struct Separate;

impl MulAdd for Fused {
    #[inline(always)]
    fn fma(a: f32, b: f32, c: f32) -> f32 {
        a.mul_add(b, c)
    }
}

impl MulAdd for Separate {
    #[inline(always)]
    fn fma(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
}

/// `exp(x)` of `N` values in [-80, 0], branch-free, step by step side by side (so that
/// the independent chains interleave): Cody-Waite reduction to r in [-ln2/2, ln2/2], then
/// 1 + r + r^2 (p2 + p3 r + p4 r^2 + p5 r^3), a degree-5 polynomial fitted for the least
/// maximum relative error on that range (1.05e-7; 2.4e-7 with float rounding, against
/// 6e-9 and ~1e-7 for the degree-7 Taylor polynomial of `simd::exp_neg`, for two fused
/// multiply-adds fewer), by Estrin's scheme (three levels of multiply-adds instead of
/// five in a row), and the power of two built in the exponent bits. The rounding constant
/// carries the exponent bias, so that shifting the bits of `t` alone makes 2^n.
#[inline(always)]
pub(crate) fn exp_fma<M: MulAdd, const N: usize>(x: [f32; N]) -> [f32; N] {
    use crate::util::simd::{LN2_HI, LN2_LO, LOG2E};
    let t = x.map(|x| M::fma(x, LOG2E, ROUND_BIASED));
    let mut out = [0.0_f32; N];
    // Loops, not std::array::from_fn, which LLVM does not always inline (it then turns
    // the fused multiply-adds into calls to libm's fmaf).
    for i in 0..N {
        let n = t[i] - ROUND_BIASED;
        let r = M::fma(n, -LN2_LO, M::fma(n, -LN2_HI, x[i]));
        let r2 = r * r;
        let lo = M::fma(M::fma(r, EXP_P3, EXP_P2), r2, r + 1.0);
        let hi = M::fma(r, EXP_P5, EXP_P4);
        let p = M::fma(hi, r2 * r2, lo);
        out[i] = p * f32::from_bits(t[i].to_bits() << 23);
    }
    out
}

/// 1.5 * 2^23 + 127: `fma(x, log2 e, ROUND_BIASED)` rounds x log2 e to the nearest integer
/// n and leaves n + 127 (in [11, 127] for x in [-80, 0]) in the low mantissa bits, which a
/// shift by 23 moves into the exponent field: the bits of 2^n.
const ROUND_BIASED: f32 = 12_583_039.0;
/// The fitted coefficients of `exp_fma`'s polynomial (see there; p0 = p1 = 1).
const EXP_P2: f32 = 0.499_992_3;
const EXP_P3: f32 = 0.166_671_14;
const EXP_P4: f32 = 0.041_890_148;
const EXP_P5: f32 = 0.008_312_522;

/// The constants of a weight's factors (docs/method.md section 2), negated where they scale an
/// exponent.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Factors {
    neg_inv_2ktex2: f32,
    neg_inv_2kcol2: f32,
    inv_zmax: f32,
    inv_nmax: f32,
}

impl Factors {
    pub(crate) fn new(params: &FilterParams) -> Self {
        Self {
            neg_inv_2ktex2: -(1.0 / (2.0 * params.k_tex * params.k_tex)),
            neg_inv_2kcol2: -(1.0 / (2.0 * params.k_col * params.k_col)),
            inv_zmax: 1.0 / params.z_max,
            inv_nmax: 1.0 / params.n_max,
        }
    }
}

/// The weights of `N` pairs of chunks `(c, q)` (one lane per pair of samples), whose
/// exponents start from `base` (the negated spatial term, and in mode noshift the partner's
/// penalty): 0 where a factor cuts the weight off or it is below `WEIGHT_MIN`. Each step is
/// taken for all `N` pairs at once, so that their chains (some 80 cycles of latency each)
/// interleave.
#[inline(always)]
pub(crate) fn weights<M: MulAdd, const N: usize>(
    f: &Factors,
    base: [[f32; LANES]; N],
    pairs: [(&Feat, &Feat); N],
) -> [[f32; LANES]; N] {
    weights_end::<M, N>(&weights_begin::<M, N>(f, base, pairs))
}

/// The first half of `weights` (the same steps, so the same bits): from the features, the
/// clamped exponents and the products of the depth and normal factors of `N` pairs. The
/// normal factor's root is taken here, not next to the product's: the two roots in a row
/// (some 25 cycles of latency) then fall in different stages of `pipelined`.
#[inline(always)]
pub(crate) fn weights_begin<M: MulAdd, const N: usize>(
    f: &Factors,
    base: [[f32; LANES]; N],
    pairs: [(&Feat, &Feat); N],
) -> [Stage; N] {
    let mut out = [[[0.0_f32; LANES]; 2]; N];
    for l in 0..LANES {
        let dist2 = |u: &[[f32; LANES]; 3], v: &[[f32; LANES]; 3]| {
            let (d0, d1, d2) = (u[0][l] - v[0][l], u[1][l] - v[1][l], u[2][l] - v[2][l]);
            M::fma(d2, d2, M::fma(d1, d1, d0 * d0))
        };
        for i in 0..N {
            let (c, q) = pairs[i];
            let x = M::fma(
                dist2(&c.g, &q.g),
                f.neg_inv_2kcol2,
                M::fma(dist2(&c.a, &q.a), f.neg_inv_2ktex2, base[i][l]),
            );
            out[i][0][l] = if x > -EXPONENT_CLAMP { x } else { -EXPONENT_CLAMP };
            let fz = M::fma(-(c.z[l] - q.z[l]).abs(), f.inv_zmax, 1.0);
            let fz = if fz > 0.0 { fz } else { 0.0 };
            // The normal factor is not clamped at 0: where it is negative, so is the
            // product (the depth factor is >= 0), its root in `weights_end` is NaN (or -0),
            // and the cut-off test there, false for NaN, sets the weight to 0 as the clamp
            // would.
            let fnrm = M::fma(-dist2(&c.n, &q.n).sqrt(), f.inv_nmax, 1.0);
            out[i][1][l] = fz * fnrm;
        }
    }
    out
}

/// The second half of `weights`: the weights from what `weights_begin` left.
#[inline(always)]
fn weights_end<M: MulAdd, const N: usize>(st: &[Stage; N]) -> [[f32; LANES]; N] {
    let mut w = [[0.0_f32; LANES]; N];
    for l in 0..LANES {
        let mut x = [0.0_f32; N];
        for i in 0..N {
            x[i] = st[i][0][l];
        }
        let e = exp_fma::<M, N>(x);
        for i in 0..N {
            // sqrt(fz) * sqrt(fn) as sqrt(fz * fn): one square root fewer per weight.
            let wl = e[i] * st[i][1][l].sqrt();
            w[i][l] = if wl >= WEIGHT_MIN { wl } else { 0.0 };
        }
    }
    w
}

/// A pair's exponent and product of its depth and normal factors (see `weights_begin`).
pub(crate) type Stage = [[f32; LANES]; 2];

/// A list of chunk pairs whose weights `pipelined` computes: pair `i`'s features.
pub(crate) trait PairList {
    /// `weights_begin` of pairs `i` and `i + 1`.
    fn begin<M: MulAdd>(&self, i: usize) -> [Stage; 2];
    /// The weights of pair `i` alone.
    fn single<M: MulAdd>(&self, i: usize) -> [f32; LANES];
}

/// The weights of pairs 0..`out.len()` of `pairs`, into `out`, two at a time and
/// software-pipelined: the first half of pairs i + 2 and i + 3 is issued next to the second
/// half of pairs i and i + 1 (source order is issue order here), so that the out-of-order
/// core always has short chains ready instead of two long ones. The weights are the same
/// bits as `weights` gives each pair.
#[inline(always)]
pub(crate) fn pipelined<M: MulAdd, P: PairList>(pairs: &P, out: &mut [[f32; LANES]]) {
    let n = out.len();
    if n >= 2 {
        let mut pending = pairs.begin::<M>(0);
        for i in (1..n / 2).map(|i| 2 * i) {
            let [w0, w1] = weights_end::<M, 2>(&pending);
            let next = pairs.begin::<M>(i);
            out[i - 2] = w0;
            out[i - 1] = w1;
            pending = next;
        }
        let i = n / 2 * 2;
        let [w0, w1] = weights_end::<M, 2>(&pending);
        out[i - 2] = w0;
        out[i - 1] = w1;
    }
    if n % 2 == 1 {
        out[n - 1] = pairs.single::<M>(n - 1);
    }
}

/// Sums of one sample chunk: weight, then weighted r, g, b.
pub(crate) type Sums = [[f32; LANES]; 4];

/// Adds weights `w` and the weighted colours `c` into the sums (weight, r, g, b).
#[inline(always)]
pub(crate) fn accumulate<M: MulAdd>(sums: &mut Sums, w: &[f32; LANES], c: &[[f32; LANES]; 3]) {
    for l in 0..LANES {
        sums[0][l] += w[l];
        for ch in 0..3 {
            sums[1 + ch][l] = M::fma(w[l], c[ch][l], sums[1 + ch][l]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The fitted polynomial's error with float rounding, on a dense sample of the range
    /// the kernels pass it (exponents clamped to [-80, 0]; finest near both ends), fused or
    /// not: what `exp_fma`'s comment states, and exp(0) exactly 1.
    #[test]
    fn exp_fma_is_within_its_stated_error() {
        fn worst<M: MulAdd>() -> f64 {
            let (steps, mut worst) = (1 << 20, 0.0_f64);
            for i in (0..=steps).step_by(4) {
                let x = [-80.0 * i as f32 / steps as f32, -(i as f32) * 1e-6, -80.0 + i as f32 * 1e-6, 0.0];
                let e = exp_fma::<M, 4>(x);
                for (x, e) in x.iter().zip(e) {
                    worst = worst.max((f64::from(e) / f64::from(*x).exp() - 1.0).abs());
                }
            }
            worst
        }
        let (fused, separate) = (worst::<Fused>(), worst::<Separate>());
        assert!(fused < 4e-7 && separate < 4e-7, "fused {fused:e}, separate {separate:e}");
        assert_eq!(exp_fma::<Fused, 1>([0.0]), [1.0]);
    }
}
