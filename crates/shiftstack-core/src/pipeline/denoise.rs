//! The whole pipeline: prepare features, filter, reconstruct.

use crate::error::Result;
use crate::util::exec::Exec;
use std::ops::Range;

use crate::kernels::adaptive::adaptive_rows;
use crate::kernels::features::{depth_scale_with, usable};
use crate::params::{FilterParams, Mode};
use crate::pipeline::bands::run_bands;
use crate::stack::StackView;

/// What the filter produced. Images are interleaved RGB, row-major.
#[derive(Debug, Clone)]
pub struct Denoised {
    /// The filtered HDR frames F_k, (K, H, W, 3); `None` in mode `NoShift`.
    pub frames: Option<Vec<f32>>,
    /// Linear HDR result (H, W, 3).
    pub hdr: Vec<f32>,
    /// Tone-mapped, sRGB-encoded result in [0, 1] (H, W, 3).
    pub ldr: Vec<f32>,
    /// Colour samples (frame, pixel) with a NaN or infinite channel, replaced by black.
    pub nonfinite: usize,
    /// Non-finite albedo or normal values, replaced by 0.
    pub nonfinite_aux: usize,
    /// The largest finite depth of the stack, which depths were normalised by.
    pub depth_scale: f32,
    /// Mode `Adaptive`: per pixel, the candidate taken (0, 1: colour scales 0.45 and 1.0; 2:
    /// features only; 3: the plain average).
    pub choice: Option<Vec<u8>>,
}

/// Whether a denoise in mode shift also returns the K filtered frames F_k it averages:
/// K images of the output's size (1.6 GB for K = 16 at 3840x2160), which the images
/// themselves do not need.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frames {
    Keep,
    Drop,
}

/// Denoises a stack with the paper's filter in the given mode, keeping the filtered frames.
pub fn denoise(stack: &StackView, mode: Mode, params: &FilterParams, exec: &Exec) -> Result<Denoised> {
    denoise_with(stack, mode, params, exec, Frames::Keep)
}

/// [`denoise`], keeping the filtered frames or not: the images are the same bits either way.
pub fn denoise_with(
    stack: &StackView,
    mode: Mode,
    params: &FilterParams,
    exec: &Exec,
    frames: Frames,
) -> Result<Denoised> {
    let scale = depth_scale_with(stack.depth, exec)?;
    denoise_rows(stack, mode, params, scale, stack.rows(), exec, frames)
}

/// Denoises image rows `out` of a stack strip (bands start at multiples of
/// [`crate::BAND_ROWS`] image rows, so strips cut there give bitwise the whole image's result): the
/// building block of out-of-core filtering. Images in the result hold rows `out` only.
pub fn denoise_rows(
    stack: &StackView,
    mode: Mode,
    params: &FilterParams,
    depth_scale: f32,
    out: Range<usize>,
    exec: &Exec,
    frames: Frames,
) -> Result<Denoised> {
    if mode == Mode::Adaptive {
        params.validate()?;
        let a =
            adaptive_rows(stack, &params.adaptive, params.z_max, &params.tonemap, depth_scale, out, exec)?;
        return Ok(Denoised {
            frames: None,
            hdr: a.hdr,
            ldr: a.ldr,
            nonfinite: a.nonfinite,
            nonfinite_aux: a.nonfinite_aux,
            depth_scale,
            choice: Some(a.choice),
        });
    }
    refuse_crops(stack, mode)?;
    let run = run_bands(stack, mode, params, depth_scale, out, exec, frames == Frames::Keep)?;
    let (hdr, ldr) = (run.hdr, run.ldr);
    Ok(Denoised {
        frames: run.data,
        hdr,
        ldr,
        nonfinite: run.nonfinite,
        nonfinite_aux: run.nonfinite_aux,
        depth_scale,
        choice: None,
    })
}

/// The plain HDR average of the frames of `stack`, per pixel over the frames that cover it
/// (non-finite samples, see [`crate::kernels::features::COLOR_MAX`], as black), and how
/// many samples were non-finite: the brute-force image the filter is compared with.
pub fn average(stack: &StackView) -> (Vec<f32>, usize) {
    let (w, n) = (stack.width, stack.frame_pixels());
    let mut sum = vec![0.0_f64; n * 3];
    let mut count = vec![0_u32; n];
    let mut bad = 0;
    for (j, frame) in stack.color.chunks_exact(n * 3).enumerate() {
        for (i, c) in frame.chunks_exact(3).enumerate() {
            let (x, y) = (i % w, stack.first_row + i / w);
            if !stack.covers(j, x, y) {
                continue;
            }
            count[i] += 1;
            if c.iter().all(|v| usable(*v)) {
                for ch in 0..3 {
                    sum[i * 3 + ch] += f64::from(c[ch]);
                }
            } else {
                bad += 1;
            }
        }
    }
    let img = sum
        .chunks_exact(3)
        .zip(&count)
        .flat_map(|(s, &c)| {
            let inv = if c > 0 { 1.0 / f64::from(c) } else { 0.0 };
            [(s[0] * inv) as f32, (s[1] * inv) as f32, (s[2] * inv) as f32]
        })
        .collect();
    (img, bad)
}

/// Mode shift filters whole frames: a stack with cropped frames is refused there.
pub fn refuse_crops(stack: &StackView, mode: Mode) -> Result<()> {
    if mode == Mode::Shift && stack.cropped() {
        return Err(crate::error::Error::Crop(format!(
            "mode {} needs frames that cover the whole image; this stack has cropped frames \
             (render --until with tiles): use mode adaptive or noshift",
            mode.name()
        )));
    }
    Ok(())
}
