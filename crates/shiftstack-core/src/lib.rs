//! shiftstack-core: a Monte Carlo denoiser that filters a stack of K independently
//! rendered, sub-pixel-shifted frames with a cross-bilateral filter whose window spans all
//! frames (Nikerova, Frolov, Voloboy, "Filtering of the results of Monte Carlo ray tracing
//! using multiple images"), then tone-maps and averages them.
//!
//! The crate has no Python in it; `shiftstack-py` binds it. Entry point: [`denoise`].

mod ensemble;
mod error;
mod kernels;
mod nfor;
pub mod offsets;
mod params;
mod pipeline;
mod stack;
mod tonemap;
mod util;

pub use ensemble::{
    blend, ensemble, halo as ensemble_halo, window_radius, Ensemble, EnsembleInput, EnsembleParams,
    MAX_ENSEMBLE_RADIUS, MAX_MEMBERS,
};
pub use ensemble::{MAX_SIGMA as MAX_ENSEMBLE_SIGMA, MIN_SIGMA as MIN_ENSEMBLE_SIGMA};
pub use error::{Error, Result};
pub use kernels::adaptive::AdaptiveParams;
pub use kernels::features::{depth_max, depth_scale, COLOR_MAX};
pub use kernels::WEIGHT_MIN;
pub use nfor::{nfor, Nfor, NforInput, HALO as NFOR_HALO, MAX_FEATURES};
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
    use crate::kernels::features::{fill_average_isa, fill_frames};
    pub use crate::kernels::features::{Planes, AR, CR, GR, NX, PEN, PLANES, Z};
    use crate::params::{FilterParams, Mode};
    use crate::stack::{check_strip, input_rows, StackView};
    use crate::util::exec::Exec;

    /// Exponents above this give weights below [`crate::WEIGHT_MIN`].
    pub const EXPONENT_MAX: f32 = crate::kernels::reference::EXPONENT_MAX;

    /// The features of the strip's input rows for output rows `out`: K frames (mode shift)
    /// or their average with its penalty (mode noshift); non-finite values of `out` counted.
    /// In parts of consecutive rows, prepared side by side on `exec`'s threads (one part
    /// on one thread): each part's planes are its rows of the whole's, and its counts
    /// those of its rows.
    pub fn planes(
        stack: &StackView,
        mode: Mode,
        params: &FilterParams,
        depth_scale: f32,
        out: std::ops::Range<usize>,
        exec: &Exec,
    ) -> Result<Vec<Planes>> {
        let input = input(stack, params, depth_scale, &out)?;
        let parts = exec.workers().clamp(1, input.len().max(1));
        let per = input.len().div_ceil(parts).max(1);
        let ranges: Vec<_> = input.clone().step_by(per).map(|y| y..(y + per).min(input.end)).collect();
        let isa = exec.kernel_path().isa();
        let mut parts: Vec<Planes> = ranges.iter().map(|_| Planes::default()).collect();
        let tasks: Vec<_> = ranges.into_iter().zip(parts.iter_mut()).collect();
        exec.for_each_task(
            tasks,
            || (),
            |_, _, (rows, pl)| match mode {
                Mode::NoShift => fill_average_isa(isa, pl, stack, params, depth_scale, rows, out.clone()),
                _ => fill_frames(pl, stack, params, depth_scale, rows, out.clone()),
            },
        )?;
        Ok(parts)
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
