//! Filtering a whole stack band by band: each band of rows prepares its own features
//! (with a halo of r rows) in scratch space of the order of the band, not of the image,
//! and filters every output frame's rows of the band.

use std::sync::atomic::{AtomicUsize, Ordering};

use crate::error::Result;
use crate::exec::Exec;
use crate::features::{depth_scale, fill_average, fill_frames, Planes};
use crate::kernel::Kernel;
use crate::params::{FilterParams, Mode};
use crate::stack::StackView;

/// Rows per band: a task for the thread pool, and the unit of feature scratch space.
pub const BAND_ROWS: usize = 32;

/// Filtered frames (K of them in mode `Shift`, 1 in mode `NoShift`) and what was replaced.
#[derive(Debug, Clone)]
pub struct Filtered {
    pub frames: usize,
    /// (frames, H, W, 3) interleaved.
    pub data: Vec<f32>,
    pub nonfinite: usize,
    pub nonfinite_aux: usize,
    pub depth_scale: f32,
}

/// Runs the filter of `mode` over the whole stack.
pub fn filter(stack: &StackView, mode: Mode, params: &FilterParams, exec: &Exec) -> Result<Filtered> {
    params.validate()?;
    let (h, w) = (stack.height, stack.width);
    let path = exec.kernel_path();
    let scale = depth_scale(stack.depth);
    let (frames, kernel) = match mode {
        Mode::Shift => (stack.frames, Kernel::new(stack.frames, stack.offsets, params)),
        Mode::NoShift => (1, Kernel::new(1, &[[0.0, 0.0]], params)),
    };
    let mut data = vec![0.0_f32; frames * h * w * 3];
    // One task per band, holding that band's rows of every output frame.
    let mut per_frame: Vec<_> = data
        .chunks_mut(h * w * 3)
        .map(|f| f.chunks_mut(BAND_ROWS * w * 3))
        .collect();
    let bands: Vec<Vec<&mut [f32]>> = (0..h.div_ceil(BAND_ROWS))
        .map(|_| per_frame.iter_mut().filter_map(|f| f.next()).collect())
        .collect();
    let nonfinite = AtomicUsize::new(0);
    let nonfinite_aux = AtomicUsize::new(0);
    exec.start(frames * h);
    exec.for_each_task(bands, <(Planes, Vec<f32>)>::default, |(planes, scratch), band, mut outputs| {
        let y0 = band * BAND_ROWS;
        let y1 = (y0 + BAND_ROWS).min(h);
        let rows = y0.saturating_sub(params.radius)..(y1 + params.radius).min(h);
        match mode {
            Mode::Shift => fill_frames(planes, stack, params, scale, rows, y0..y1),
            Mode::NoShift => fill_average(planes, stack, params, scale, rows, y0..y1),
        }
        nonfinite.fetch_add(planes.nonfinite, Ordering::Relaxed);
        nonfinite_aux.fetch_add(planes.nonfinite_aux, Ordering::Relaxed);
        match mode {
            Mode::Shift => {
                kernel.band(path, planes, y0..y1, h, scratch, &mut outputs);
                (0..frames * (y1 - y0)).for_each(|_| exec.step());
            }
            Mode::NoShift => {
                for (i, row) in outputs[0].chunks_exact_mut(w * 3).enumerate() {
                    kernel.row(path, true, planes, 0, y0 + i, h, row);
                    exec.step();
                }
            }
        }
    })?;
    Ok(Filtered {
        frames,
        data,
        nonfinite: nonfinite.into_inner(),
        nonfinite_aux: nonfinite_aux.into_inner(),
        depth_scale: scale,
    })
}
