//! The band pipeline around the kernels: a denoise's entry points, filtering band by band,
//! the reconstruction of the mean images, and the strips of out-of-core filtering.

pub(crate) mod bands;
pub(crate) mod denoise;
pub(crate) mod reconstruct;
pub(crate) mod tiles;
