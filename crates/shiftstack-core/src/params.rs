//! Filter parameters (docs/method.md section 2) with the paper's defaults, validated once.

use crate::error::{param, Result};
use crate::kernels::adaptive::AdaptiveParams;
use crate::tonemap::Tonemap;

/// Largest window radius accepted: the window then has 201 x 201 pixels per frame.
pub const MAX_RADIUS: usize = 100;

/// Which filter runs. The default is `Adaptive`: the mode the command line and the Python
/// API run when none is named.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// The 3D window over all shifted frames, then tone-map and average (sections 2, 3).
    Shift,
    /// The limiting case without shifts: a 2D filter of the frame average with the spread
    /// weight (section 4).
    NoShift,
    /// Beyond the paper: variance-aware non-local means on the albedo-demodulated HDR
    /// average, candidates chosen per pixel by their estimated error (see `adaptive`).
    #[default]
    Adaptive,
}

impl Mode {
    /// Every mode, by its name.
    pub const ALL: [Mode; 3] = [Mode::Adaptive, Mode::Shift, Mode::NoShift];

    pub fn name(self) -> &'static str {
        match self {
            Self::Shift => "shift",
            Self::NoShift => "noshift",
            Self::Adaptive => "adaptive",
        }
    }

    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "shift" => Ok(Self::Shift),
            "noshift" => Ok(Self::NoShift),
            "adaptive" => Ok(Self::Adaptive),
            other => Err(param(
                "mode",
                format!("unknown mode {other:?}; expected \"shift\", \"noshift\" or \"adaptive\""),
            )),
        }
    }
}

/// On which values the colour distance of `mu_col` (and the spread of `mu_s`) is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorSpace {
    /// Linear HDR radiance, as the paper filters.
    Hdr,
    /// Tone-mapped (sRGB-encoded) values through the result's tone-mapping operator.
    Tonemapped,
}

impl ColorSpace {
    pub const ALL: [ColorSpace; 2] = [ColorSpace::Hdr, ColorSpace::Tonemapped];

    pub fn name(self) -> &'static str {
        match self {
            Self::Hdr => "hdr",
            Self::Tonemapped => "tonemapped",
        }
    }

    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "hdr" => Ok(Self::Hdr),
            "tonemapped" => Ok(Self::Tonemapped),
            other => Err(param(
                "color_space",
                format!("unknown colour space {other:?}; expected \"hdr\" or \"tonemapped\""),
            )),
        }
    }
}

/// Every parameter of the filter. `Default` gives the paper's values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FilterParams {
    /// Window radius r: the window is (2r + 1) x (2r + 1) pixels in every frame.
    pub radius: usize,
    /// Spatial standard deviation in pixels; `None` means (2r + 1) / 4.
    pub sigma: Option<f32>,
    pub k_tex: f32,
    pub k_col: f32,
    pub z_max: f32,
    pub n_max: f32,
    /// Scale of the spread weight of mode `NoShift`.
    pub k_s: f32,
    pub color_space: ColorSpace,
    pub tonemap: Tonemap,
    /// Parameters of mode `Adaptive` (the others above, but z_max and the tone mapping,
    /// do not apply to it).
    pub adaptive: AdaptiveParams,
}

impl Default for FilterParams {
    fn default() -> Self {
        Self {
            radius: 3,
            sigma: None,
            k_tex: 0.002,
            k_col: 0.1,
            z_max: 0.1,
            n_max: 0.1,
            k_s: 0.1,
            color_space: ColorSpace::Hdr,
            tonemap: Tonemap::default(),
            adaptive: AdaptiveParams::default(),
        }
    }
}

fn positive(name: &'static str, v: f32) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(param(name, format!("must be a finite number > 0, got {v}")))
    }
}

impl FilterParams {
    /// Checks every parameter; the filter calls this before it allocates anything.
    pub fn validate(&self) -> Result<()> {
        if self.radius > MAX_RADIUS {
            return Err(param(
                "radius",
                format!("{} is larger than the supported {MAX_RADIUS}", self.radius),
            ));
        }
        if let Some(s) = self.sigma {
            positive("sigma", s)?;
        }
        positive("k_tex", self.k_tex)?;
        positive("k_col", self.k_col)?;
        positive("z_max", self.z_max)?;
        positive("n_max", self.n_max)?;
        positive("k_s", self.k_s)?;
        positive("exposure", self.tonemap.exposure)?;
        self.adaptive.validate()
    }

    /// Rows either side of an output row that mode `mode` reads.
    pub fn halo(&self, mode: Mode) -> usize {
        match mode {
            Mode::Adaptive => self.adaptive.halo(),
            _ => self.radius,
        }
    }

    /// The spatial standard deviation actually used.
    pub fn sigma(&self) -> f32 {
        self.sigma.unwrap_or((2 * self.radius + 1) as f32 / 4.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_back() {
        assert_eq!(Mode::default(), Mode::Adaptive);
        for m in Mode::ALL {
            assert_eq!(Mode::parse(m.name()).unwrap(), m);
        }
        for c in ColorSpace::ALL {
            assert_eq!(ColorSpace::parse(c.name()).unwrap(), c);
        }
    }

    #[test]
    fn defaults_are_the_papers() {
        let p = FilterParams::default();
        assert_eq!(p.radius, 3);
        assert_eq!(p.sigma(), 1.75);
        assert_eq!((p.k_tex, p.k_col, p.z_max, p.n_max, p.k_s), (0.002, 0.1, 0.1, 0.1, 0.1));
        assert!(p.validate().is_ok());
    }

    #[test]
    fn rejects_bad_values() {
        let bad = [
            FilterParams { radius: MAX_RADIUS + 1, ..Default::default() },
            FilterParams { sigma: Some(0.0), ..Default::default() },
            FilterParams { k_tex: -1.0, ..Default::default() },
            FilterParams { k_col: f32::NAN, ..Default::default() },
            FilterParams { z_max: f32::INFINITY, ..Default::default() },
            FilterParams { n_max: 0.0, ..Default::default() },
            FilterParams { k_s: 0.0, ..Default::default() },
        ];
        for p in bad {
            assert!(p.validate().is_err(), "{p:?}");
        }
        assert!(Mode::parse("shift").is_ok() && Mode::parse("x").is_err());
        assert!(ColorSpace::parse("tonemapped").is_ok() && ColorSpace::parse("ldr").is_err());
    }
}
