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
pub use pipeline::denoise::{average, denoise, denoise_rows, denoise_with, Denoised, Frames};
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
        adaptive_finish as finish, adaptive_prepare as prepare, adaptive_sums as sums, AdaptiveOut,
        AdaptivePlanes, CANDIDATES, COLOUR_VAR_EPS, DIST_MAX, PLANES, PLANE_E, PLANE_FEAT, PLANE_FV,
        PLANE_INV, PLANE_VE, SUM_PLANES,
    };
}

#[cfg(test)]
mod tests;
