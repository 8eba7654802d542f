//! Tone mapping: HDR linear RGB to display-referred, sRGB-encoded values in [0, 1]
//! (METHOD.md section 3). Every operator scales by the exposure first, maps to [0, 1] in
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
        Self {
            operator: Operator::Srgb,
            exposure: 1.0,
        }
    }
}

/// The sRGB opto-electronic transfer function on a linear value in [0, 1].
#[inline]
pub fn srgb_encode(x: f32) -> f32 {
    if x <= 0.003_130_8 {
        12.92 * x
    } else if x >= 1.0 {
        // Exactly white: the formula gives 0.99999994 in f32.
        1.0
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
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
            return Err(param(
                "exposure",
                format!("must be a finite number > 0, got {exposure}"),
            ));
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
        rgb.iter().map(|&c| self.channel(c)).collect()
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
