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

#[cfg(test)]
mod tests;
