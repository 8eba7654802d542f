//! Tone mapping: HDR linear RGB to display-referred, sRGB-encoded values in [0, 1]
//! (docs/method.md section 3). Every operator scales by the exposure first, maps to [0, 1] in
//! linear light, then applies the sRGB transfer curve.

use crate::error::{param, Result};

/// The curve applied after the exposure scale, before sRGB encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// Clamp to [0, 1] (the paper's default).
    Srgb,
    /// Per-channel Reinhard, `c / (1 + c)`.
    Reinhard,
    /// Narkowicz's fit of the ACES filmic curve, then clamp to [0, 1].
    Aces,
}

impl Operator {
    pub const ALL: [Operator; 3] = [Operator::Srgb, Operator::Reinhard, Operator::Aces];

    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "srgb" => Ok(Self::Srgb),
            "reinhard" => Ok(Self::Reinhard),
            "aces" => Ok(Self::Aces),
            other => Err(param(
                "tonemap",
                format!("unknown operator {other:?}; expected one of \"srgb\", \"reinhard\", \"aces\""),
            )),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Srgb => "srgb",
            Self::Reinhard => "reinhard",
            Self::Aces => "aces",
        }
    }
}

/// A tone-mapping operator with its exposure (a linear multiplier, 1 = unchanged).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tonemap {
    pub operator: Operator,
    pub exposure: f32,
}

impl Default for Tonemap {
    fn default() -> Self {
        Self { operator: Operator::Srgb, exposure: 1.0 }
    }
}

/// The sRGB opto-electronic transfer function on a linear value in [0, 1].
///
/// Branch-free, so that loops over images vectorise: `x^(1/2.4)` is `exp(ln(x) / 2.4)`
/// with a series logarithm and the kernel's exponential; within 4e-7 of the exact curve
/// (tested), far below an 8-bit step (1/255) and the tests' tolerances.
#[inline(always)]
pub fn srgb_encode(x: f32) -> f32 {
    let linear = 12.92 * x;
    let curve = 1.055 * crate::util::simd::exp_neg(ln_01(x.clamp(0.003_130_8, 1.0)) * (1.0 / 2.4)) - 0.055;
    // Exactly white at and above 1: the formula gives 0.99999994 in f32.
    let v = if x <= 0.003_130_8 { linear } else { curve };
    if x >= 1.0 {
        1.0
    } else {
        v
    }
}

/// ln(x) for x in (0, 1]: exponent and mantissa from the bits, the mantissa folded into
/// [sqrt(1/2), sqrt(2)), then ln(m) = 2 atanh((m - 1) / (m + 1)) by its series to s^9
/// (|s| < 0.172: the next term is below 4e-10).
#[inline(always)]
fn ln_01(x: f32) -> f32 {
    const LN2: f32 = std::f32::consts::LN_2;
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    m = if big { m * 0.5 } else { m };
    e += i32::from(big);
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let series = 2.0 * s * (1.0 + s2 * (1.0 / 3.0 + s2 * (1.0 / 5.0 + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0)))));
    series + e as f32 * LN2
}

#[inline]
fn aces_curve(x: f32) -> f32 {
    // Above 1e4 the curve is past 1 (it tends to 2.51 / 2.43), and x * x could overflow.
    let x = x.min(1e4);
    (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14)
}

impl Tonemap {
    pub fn new(operator: Operator, exposure: f32) -> Result<Self> {
        if !(exposure.is_finite() && exposure > 0.0) {
            return Err(param("exposure", format!("must be a finite number > 0, got {exposure}")));
        }
        Ok(Self { operator, exposure })
    }

    /// Tone-maps one channel value. Negative and NaN inputs map to 0, +Inf to 1.
    #[inline]
    pub fn channel(&self, c: f32) -> f32 {
        let x = c * self.exposure;
        // `max` returns the non-NaN operand, so NaN becomes 0 here.
        let x = x.max(0.0);
        let linear = match self.operator {
            Operator::Srgb => x.min(1.0),
            Operator::Reinhard => {
                if x.is_infinite() {
                    1.0
                } else {
                    x / (1.0 + x)
                }
            }
            Operator::Aces => aces_curve(x).clamp(0.0, 1.0),
        };
        srgb_encode(linear)
    }

    #[inline]
    pub fn rgb(&self, c: [f32; 3]) -> [f32; 3] {
        [self.channel(c[0]), self.channel(c[1]), self.channel(c[2])]
    }

    /// Tone-maps an interleaved RGB buffer.
    pub fn image(&self, rgb: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; rgb.len()];
        self.map_slice(rgb, &mut out);
        out
    }

    /// `dst[i] = channel(src[i])`, with the operator chosen once outside the loop so that
    /// the loop vectorises, for the widest vector unit of this CPU (the same bits on every
    /// one: elementwise arithmetic, no fused multiply-add).
    pub fn map_slice(&self, src: &[f32], dst: &mut [f32]) {
        match crate::util::simd::Isa::best() {
            // SAFETY: `Isa::best` only returns instruction sets this CPU has.
            #[cfg(target_arch = "x86_64")]
            crate::util::simd::Isa::Avx2 => unsafe { self.map_slice_avx2(src, dst) },
            #[cfg(target_arch = "x86_64")]
            crate::util::simd::Isa::Avx512 => unsafe { self.map_slice_avx512(src, dst) },
            _ => self.map_slice_scalar(src, dst),
        }
    }

    /// [`Tonemap::map_slice`] in place.
    pub fn map_slice_in_place(&self, v: &mut [f32]) {
        let mut tmp = [0.0_f32; 256];
        for chunk in v.chunks_mut(tmp.len()) {
            let src = &mut tmp[..chunk.len()];
            src.copy_from_slice(chunk);
            self.map_slice(src, chunk);
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn map_slice_avx2(&self, src: &[f32], dst: &mut [f32]) {
        self.map_slice_scalar(src, dst)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn map_slice_avx512(&self, src: &[f32], dst: &mut [f32]) {
        self.map_slice_scalar(src, dst)
    }

    #[inline(always)]
    fn map_slice_scalar(&self, src: &[f32], dst: &mut [f32]) {
        let exposure = self.exposure;
        let prepare = move |c: f32| (c * exposure).max(0.0);
        let pairs = dst.iter_mut().zip(src);
        match self.operator {
            Operator::Srgb => pairs.for_each(|(d, &c)| *d = srgb_encode(prepare(c).min(1.0))),
            Operator::Reinhard => pairs.for_each(|(d, &c)| {
                let x = prepare(c);
                *d = srgb_encode(if x.is_infinite() { 1.0 } else { x / (1.0 + x) })
            }),
            Operator::Aces => {
                pairs.for_each(|(d, &c)| *d = srgb_encode(aces_curve(prepare(c)).clamp(0.0, 1.0)))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_curve_endpoints_and_continuity() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert_eq!(srgb_encode(1.0), 1.0);
        let a = srgb_encode(0.003_130_8);
        let b = 1.055 * 0.003_130_8_f32.powf(1.0 / 2.4) - 0.055;
        assert!((a - b).abs() < 1e-5);
        assert!((srgb_encode(0.18) - 0.461_356).abs() < 1e-4);
    }

    #[test]
    fn fast_srgb_curve_is_within_4e7_of_the_exact_one() {
        let exact = |x: f64| if x <= 0.003_130_8 { 12.92 * x } else { 1.055 * x.powf(1.0 / 2.4) - 0.055 };
        let mut worst = 0.0_f64;
        let mut x = 0.0_f32;
        while x < 1.0 {
            worst = worst.max((f64::from(srgb_encode(x)) - exact(f64::from(x))).abs());
            x += 1.0e-5;
        }
        assert!(worst < 4e-7, "{worst}");
        // Every representable value of the top half of the curve's input range too.
        let mut b = 0.5_f32.to_bits();
        while b < 1.0_f32.to_bits() {
            let x = f32::from_bits(b);
            assert!((f64::from(srgb_encode(x)) - exact(f64::from(x))).abs() < 4e-7, "{x}");
            b += 97;
        }
    }

    #[test]
    fn map_slice_is_channel_elementwise() {
        let src: Vec<f32> = (0..1000)
            .map(|i| (i as f32 - 100.0) * 0.013)
            .chain([f32::NAN, f32::INFINITY, -f32::INFINITY, 1e30])
            .collect();
        for op in [Operator::Srgb, Operator::Reinhard, Operator::Aces] {
            let t = Tonemap::new(op, 1.7).unwrap();
            let mut dst = vec![0.0; src.len()];
            t.map_slice(&src, &mut dst);
            for (s, d) in src.iter().zip(&dst) {
                assert_eq!(d.to_bits(), t.channel(*s).to_bits(), "{op:?} {s}");
            }
            // In place, over several of its 256-value chunks and a partial one.
            let mut inplace = src.clone();
            t.map_slice_in_place(&mut inplace);
            assert!(inplace.iter().zip(&dst).all(|(a, b)| a.to_bits() == b.to_bits()), "{op:?}");
        }
    }

    #[test]
    fn operators_map_into_unit_range() {
        for op in [Operator::Srgb, Operator::Reinhard, Operator::Aces] {
            let t = Tonemap::new(op, 1.0).unwrap();
            for c in [-1.0, 0.0, 0.01, 0.5, 1.0, 7.0, 1e30, f32::INFINITY, f32::NAN] {
                let v = t.channel(c);
                assert!((0.0..=1.0).contains(&v), "{op:?} {c} -> {v}");
            }
            assert!(t.channel(0.2) < t.channel(0.4));
        }
    }

    #[test]
    fn exposure_scales_before_the_curve() {
        let t = Tonemap::new(Operator::Srgb, 2.0).unwrap();
        assert_eq!(t.channel(0.25), srgb_encode(0.5));
        assert!(Tonemap::new(Operator::Srgb, 0.0).is_err());
        assert!(Tonemap::new(Operator::Srgb, f32::NAN).is_err());
    }

    #[test]
    fn parse_names() {
        assert_eq!(Operator::parse("aces").unwrap(), Operator::Aces);
        assert!(Operator::parse("filmic").is_err());
    }
}
