//! The filters' kernels: the plain reference (either paper mode), the fast kernels of modes
//! shift and noshift with the weight, planes and feature preparation they share, and mode
//! adaptive.

pub(crate) mod adaptive;
pub(crate) mod features;
pub(crate) mod noshift;
pub(crate) mod planes;
pub(crate) mod reference;
pub(crate) mod shift;
pub(crate) mod weight;

/// Weights below this are set to exactly 0 (part of the filter's specification).
pub const WEIGHT_MIN: f32 = 1e-30;
