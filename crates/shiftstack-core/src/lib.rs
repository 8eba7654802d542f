//! shiftstack-core: a Monte Carlo denoiser that filters a stack of K independently
//! rendered, sub-pixel-shifted frames with a cross-bilateral filter whose window spans all
//! frames (Nikerova, Frolov, Voloboy, "Filtering of the results of Monte Carlo ray tracing
//! using multiple images"), then tone-maps and averages them.
//!
//! The crate has no Python in it; `shiftstack-py` binds it. Entry point: [`denoise`].

mod error;
mod kernels;
mod nfor;
pub mod offsets;
mod params;
mod pipeline;
mod stack;
mod tonemap;
mod util;

pub use error::{Error, Result};
pub use kernels::adaptive::AdaptiveParams;
pub use kernels::features::{depth_max, depth_scale, COLOR_MAX};
pub use kernels::WEIGHT_MIN;
pub use nfor::{nfor, Nfor, NforInput, MAX_FEATURES};
pub use offsets::Offsets;
pub use params::{ColorSpace, FilterParams, Mode, MAX_RADIUS};
pub use pipeline::bands::BAND_ROWS;
pub use pipeline::denoise::{average, denoise, denoise_rows, denoise_with, refuse_crops, Denoised, Frames};
pub use pipeline::tiles::strips;
pub use stack::{input_rows, StackView, MAX_SIDE};
pub use tonemap::{Operator, Tonemap};
pub use util::clock::measured_clock_hz;
pub use util::exec::{Exec, Progress};
pub use util::simd::{Isa, KernelPath};

/// Mode adaptive in its three steps (prepare the planes, the window sums, choose), and the
/// planes' layout: what a kernel on another device (`shiftstack-gpu`) needs to compute the
/// window sums itself. [`denoise`] runs all three on the CPU.
pub mod adaptive {
    pub use crate::kernels::adaptive::{
        adaptive_finish as finish, adaptive_finish_chosen as finish_chosen, adaptive_prepare as prepare,
        adaptive_sums as sums, AdaptiveOut, AdaptivePlanes, CANDIDATES, CHOICE_REL_EPS, COLOUR_VAR_EPS,
        DIST_MAX, MAX_SMALL_RADIUS, PLANES, PLANE_E, PLANE_FEAT, PLANE_FV, PLANE_INV, PLANE_MU, PLANE_S,
        PLANE_V, PLANE_VE, SUM_PLANES,
    };
}

/// The paper's modes' features for a strip and the spatial exponents of its window: what a
/// kernel on another device (`shiftstack-gpu`) needs to compute the filtered frames F_k of
/// docs/method.md section 2 itself (the formula of the plain reference kernel).
pub mod paper {
    use crate::error::Result;
    pub use crate::kernels::features::{Planes, AR, CR, GR, NX, PEN, PLANES, Z};
    use crate::params::{FilterParams, Mode};
    use crate::stack::{check_strip, input_rows, StackView};

    /// Exponents above this give weights below [`crate::WEIGHT_MIN`].
    pub const EXPONENT_MAX: f32 = crate::kernels::reference::EXPONENT_MAX;

    /// The features of the strip's input rows for output rows `out`: K frames (mode shift)
    /// or their average with its penalty (mode noshift); non-finite values of `out` counted.
    pub fn planes(
        stack: &StackView,
        mode: Mode,
        params: &FilterParams,
        depth_scale: f32,
        out: std::ops::Range<usize>,
    ) -> Result<Planes> {
        let input = input(stack, params, depth_scale, &out)?;
        let mut pl = Planes::default();
        match mode {
            Mode::NoShift => crate::kernels::features::fill_average_isa(
                crate::util::simd::Isa::Baseline,
                &mut pl,
                stack,
                params,
                depth_scale,
                input,
                out,
            ),
            _ => crate::kernels::features::fill_frames(&mut pl, stack, params, depth_scale, input, out),
        }
        Ok(pl)
    }

    /// The strip's rows that filtering rows `out` reads (`out` and the window's halo), once
    /// the parameters and the strip are checked: what a kernel on another device that
    /// prepares the features itself (from the frames as [`planes`] does) needs.
    pub fn input(
        stack: &StackView,
        params: &FilterParams,
        depth_scale: f32,
        out: &std::ops::Range<usize>,
    ) -> Result<std::ops::Range<usize>> {
        params.validate()?;
        check_strip(stack, out, params.radius, depth_scale, "the paper's filter on")?;
        Ok(input_rows(out, params.radius, stack.image_height))
    }

    /// The spatial exponents `[k][dy + r][dx + r][j]` of frames with shared offsets (mode
    /// noshift: one frame at offset 0).
    pub fn spatial_table(offsets: &[[f32; 2]], params: &FilterParams) -> Vec<f32> {
        crate::kernels::reference::spatial_table(offsets, params)
    }
}

#[cfg(test)]
mod tests;
