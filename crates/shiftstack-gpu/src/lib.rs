//! shiftstack-gpu: the filters' heavy loops as wgpu compute shaders (WGSL), run on a
//! graphics card through Vulkan, Metal or DirectX 12, or on the CPU through a software
//! Vulkan driver (Mesa's lavapipe) for testing. The CPU core (`shiftstack-core`) stays the
//! reference: every kernel here is compared with it (docs/gpu.md).
//!
//! Mode adaptive: the core prepares the planes; the card computes the window sums, which
//! is where the time goes (225 offsets, three candidates, a 3x3 patch per offset), and the
//! per-pixel choice from them, so that only the result comes back.
//!
//! Modes shift and noshift: the card filters every frame and averages them; in mode shift
//! it also prepares the features from the frames' own rows, so that the host only copies
//! the stack (mode noshift's average and penalty are the core's).

mod bands;
mod device;
mod paper;
mod run;
mod sums;

pub use bands::{BAND_BYTES, MAX_BAND_ROWS, MIN_BAND_ROWS};
pub use device::{adapters, AdapterKind, Gpu, GpuInfo};
pub use paper::{denoise_paper_rows, PaperOut};
pub use run::{Steps, Timing};
pub use sums::{denoise_adaptive, denoise_adaptive_rows, Chosen};

/// Why the GPU path was refused or failed.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter of the kinds asked for (a real GPU, or a software one where allowed).
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// The adapter would not give a device, or the device was lost.
    #[error("GPU device error: {0}")]
    Device(String),
    /// A buffer is larger than the device allows (denoise in strips).
    #[error("{what} needs {bytes} bytes on the GPU, more than its limit of {limit} (fewer rows per strip: --tile-rows)")]
    TooLarge { what: &'static str, bytes: u64, limit: u64 },
    /// The card ran out of memory.
    #[error("out of memory on the GPU: {0} (fewer rows per strip: --tile-rows)")]
    OutOfMemory(String),
    /// What the CPU core refused (shapes, parameters).
    #[error(transparent)]
    Core(#[from] shiftstack_core::Error),
}

pub type Result<T> = std::result::Result<T, GpuError>;
