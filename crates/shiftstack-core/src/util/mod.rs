//! What the filters run on: thread pools and progress, instruction-set dispatch, buffers
//! on large pages, and the measured clock.

pub(crate) mod clock;
pub(crate) mod exec;
pub(crate) mod pages;
pub(crate) mod simd;
