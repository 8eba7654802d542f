//! Typed errors for everything a caller can get wrong. Programmer invariants use
//! `debug_assert!` instead and never reach users.

/// Why a call into the core was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A buffer has the wrong length for the stack dimensions it is described with.
    #[error("{buffer} has {actual} values, expected {expected} ({shape})")]
    BufferSize { buffer: &'static str, actual: usize, expected: usize, shape: String },
    /// A stack dimension (frames, width, height) is zero or too large.
    #[error("invalid stack size: {0}")]
    Dimension(String),
    /// A filter, tone-mapping or offset parameter is out of its range.
    #[error("invalid parameter `{name}`: {why}")]
    Parameter { name: &'static str, why: String },
    /// A frame offset is NaN or infinite.
    #[error("offset of frame {frame} is not finite: ({x}, {y})")]
    Offset { frame: usize, x: f32, y: f32 },
    /// A frame's crop window lies outside the image, is empty, or the crops leave pixels
    /// that no frame covers; or a mode that needs whole frames got cropped ones.
    #[error("frame crops: {0}")]
    Crop(String),
    /// The thread pool could not be built.
    #[error("cannot start {threads} worker threads: {why}")]
    Threads { threads: usize, why: String },
}

pub type Result<T> = std::result::Result<T, Error>;

pub(crate) fn param(name: &'static str, why: impl Into<String>) -> Error {
    Error::Parameter { name, why: why.into() }
}
