//! Filtering a whole stack band by band: each band of rows prepares its own features
//! (with a halo of r rows) in scratch space of the order of the band, not of the image,
//! and filters every output frame's rows of the band.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::error::Result;
use crate::kernels::features::{fill_average_isa, fill_frames, Planes};
use crate::kernels::noshift::{NoShiftKernel, NoShiftScratch};
use crate::kernels::planes::ShiftPlanes;
use crate::kernels::reference::Kernel;
use crate::kernels::shift::{BandRows, ShiftKernel, ShiftScratch};
use crate::offsets::Offsets;
use crate::params::{FilterParams, Mode};
use crate::pipeline::reconstruct::{ImageRows, RowMean};
use crate::stack::{check_strip, input_rows, StackView};
use crate::util::exec::Exec;
use crate::util::simd::{Isa, KernelPath};

/// Rows per band: a task for the thread pool, and the unit of feature scratch space.
pub const BAND_ROWS: usize = 32;

/// The kernel a filter runs.
enum Filter<'a> {
    /// Mode shift's fast kernel on the given instruction set.
    Shift(ShiftKernel, Isa),
    /// Mode noshift's fast kernel on the given instruction set.
    NoShift(NoShiftKernel, Isa),
    /// The plain reference, either mode.
    Reference(Kernel<'a>),
}

/// The most bands per task in mode noshift: a task prepares its rows once, with one halo
/// (each preparation re-reads 2r halo rows of all K frames: 19% more reading for r = 3 with
/// one 32-row band, 5% with four). Mode shift prepares K frames per band, too much memory
/// to hold more than one band's worth.
const NOSHIFT_GROUP: usize = 4;

/// Filtered frames (K of them in mode `Shift`, 1 in mode `NoShift`): what the tests
/// compare the kernels and the reconstruction with.
#[cfg(test)]
#[derive(Debug, Clone)]
pub(crate) struct Filtered {
    pub frames: usize,
    /// (frames, H, W, 3) interleaved.
    pub data: Vec<f32>,
}

/// Runs the filter of `mode` over the whole stack.
#[cfg(test)]
pub(crate) fn filter(stack: &StackView, mode: Mode, params: &FilterParams, exec: &Exec) -> Result<Filtered> {
    let scale = crate::kernels::features::depth_scale_with(stack.depth, exec)?;
    filter_rows(stack, mode, params, scale, stack.rows(), exec)
}

/// Filters image rows `out` of a stack that may be a strip of a taller image
/// ([`StackView::strip_of`]); the strip must hold [`input_rows`] of `out`. `depth_scale` is
/// the stack-wide one ([`crate::kernels::features::depth_scale`] of every frame's depth), which a
/// strip cannot know.
///
/// Bands start at multiples of [`BAND_ROWS`] in image rows, so that filtering an image in
/// strips whose boundaries are such multiples gives bitwise the result of filtering it whole
/// (a pair of samples inside one band is weighed once for both, so a pixel's sum is
/// accumulated in an order that depends on its band).
#[cfg(test)]
pub(crate) fn filter_rows(
    stack: &StackView,
    mode: Mode,
    params: &FilterParams,
    depth_scale: f32,
    out: Range<usize>,
    exec: &Exec,
) -> Result<Filtered> {
    let run = run_bands(stack, mode, params, depth_scale, out, exec, true)?;
    // Mode noshift's one filtered frame is its HDR image.
    let frames = if mode == Mode::Shift { stack.frames } else { 1 };
    Ok(Filtered { frames, data: run.data.unwrap_or(run.hdr) })
}

/// A filter run's results (see [`run_bands`]).
pub(crate) struct Run {
    /// The filtered frames (frames, rows, W, 3), where kept.
    pub data: Option<Vec<f32>>,
    /// The mean images (rows, W, 3), docs/method.md section 3: HDR and LDR.
    pub hdr: Vec<f32>,
    pub ldr: Vec<f32>,
    pub nonfinite: usize,
    pub nonfinite_aux: usize,
}

/// Where one band's task writes: the band's rows of the HDR and LDR images, and of each
/// filtered frame where kept.
struct Dest<'a> {
    frames: Option<Vec<&'a mut [f32]>>,
    hdr: &'a mut [f32],
    ldr: &'a mut [f32],
}

/// `data` (frames of `rows` rows each, `row_len` values a row) cut into each band's rows of
/// each frame: `[band][frame]`.
fn band_slices<'a>(
    data: &'a mut [f32],
    frames: usize,
    bands: &[Range<usize>],
    row_len: usize,
) -> Vec<Vec<&'a mut [f32]>> {
    let rows: usize = bands.iter().map(|b| b.len()).sum();
    let mut per_frame: Vec<std::vec::IntoIter<&mut [f32]>> = data
        .chunks_mut(rows * row_len)
        .take(frames)
        .map(|mut f| {
            let cut: Vec<&mut [f32]> = bands
                .iter()
                .map(|b| {
                    let (head, tail) = std::mem::take(&mut f).split_at_mut(b.len() * row_len);
                    f = tail;
                    head
                })
                .collect();
            cut.into_iter()
        })
        .collect();
    (0..bands.len())
        .map(|_| per_frame.iter_mut().map(|f| f.next().expect("one slice per band")).collect())
        .collect()
}

impl<'a> Filter<'a> {
    /// The kernel of `mode` on the path `exec` asks for.
    fn new(stack: &StackView<'a>, mode: Mode, params: &FilterParams, path: KernelPath) -> Self {
        match (mode, path) {
            (Mode::Shift, KernelPath::Fast(isa)) => {
                Filter::Shift(ShiftKernel::new(stack.frames, stack.offsets, params), isa)
            }
            (_, KernelPath::Fast(isa)) => Filter::NoShift(NoShiftKernel::new(params), isa),
            (Mode::Shift, KernelPath::Reference) => {
                Filter::Reference(Kernel::new(stack.frames, stack.offsets, params))
            }
            (_, KernelPath::Reference) => {
                Filter::Reference(Kernel::new(1, Offsets::Frames(&[[0.0, 0.0]]), params))
            }
        }
    }
}

/// Image rows `out` cut into the tasks' bands: at multiples of [`BAND_ROWS`] (mode shift's
/// bands: its sums depend on them) or of up to [`NOSHIFT_GROUP`] times that (mode noshift:
/// any cut gives the same bits), clipped to `out`.
fn task_bands(mode: Mode, out: &Range<usize>, workers: usize) -> Vec<Range<usize>> {
    let task_rows = match mode {
        Mode::Shift => BAND_ROWS,
        // At least one task per worker: out-of-core strips are as short as one band per worker.
        _ => out
            .len()
            .div_ceil(workers)
            .next_multiple_of(BAND_ROWS)
            .clamp(BAND_ROWS, NOSHIFT_GROUP * BAND_ROWS),
    };
    let mut cuts = vec![out.start];
    cuts.extend((out.start / task_rows + 1..).map(|b| b * task_rows).take_while(|&c| c < out.end));
    cuts.push(out.end);
    cuts.windows(2).map(|c| c[0]..c[1]).collect()
}

/// Each band's destination: its rows of the kept frames `data` and of the images.
fn destinations<'a>(
    data: Option<&'a mut Vec<f32>>,
    hdr: &'a mut [f32],
    ldr: &'a mut [f32],
    frames: usize,
    bands: &[Range<usize>],
    row_len: usize,
) -> Vec<Dest<'a>> {
    let mut kept: Vec<Option<Vec<&mut [f32]>>> = match data {
        Some(d) => band_slices(d, frames, bands, row_len).into_iter().map(Some).collect(),
        None => bands.iter().map(|_| None).collect(),
    };
    let (hdr, ldr) = (band_slices(hdr, 1, bands, row_len), band_slices(ldr, 1, bands, row_len));
    hdr.into_iter()
        .flatten()
        .zip(ldr.into_iter().flatten())
        .zip(kept.iter_mut().map(Option::take))
        .map(|((hdr, ldr), frames)| Dest { frames, hdr, ldr })
        .collect()
}

/// What every band of one run shares.
struct BandJob<'a> {
    stack: &'a StackView<'a>,
    mode: Mode,
    params: &'a FilterParams,
    depth_scale: f32,
    kernel: Filter<'a>,
    /// Filtered frames: K in mode shift, 1 in mode noshift.
    frames: usize,
    row_len: usize,
}

/// A worker's buffers, reused from band to band.
#[derive(Default)]
struct Worker {
    planes: Planes,
    shift_planes: ShiftPlanes,
    shift_scratch: ShiftScratch,
    noshift_scratch: NoShiftScratch,
    own: BandScratch,
}

impl BandJob<'_> {
    /// Mode shift's fast kernel on `band`, into any `BandRows`; the band's sanitising counts.
    fn shift_band(
        &self,
        sk: &ShiftKernel,
        isa: Isa,
        band: &Range<usize>,
        wk: &mut Worker,
        outputs: &mut dyn BandRows,
    ) -> (usize, usize) {
        let input = input_rows(band, self.params.radius, self.stack.image_height);
        wk.shift_planes.fill(isa, self.stack, self.params, self.depth_scale, input, band.clone());
        sk.band(isa, &wk.shift_planes, band.clone(), self.stack.image_height, &mut wk.shift_scratch, outputs);
        (wk.shift_planes.nonfinite, wk.shift_planes.nonfinite_aux)
    }

    /// Filters `band` into `outputs` (each filtered frame's rows of the band).
    fn filter_band(
        &self,
        band: &Range<usize>,
        wk: &mut Worker,
        mut outputs: &mut [&mut [f32]],
    ) -> (usize, usize) {
        let (stack, params, scale, h) = (self.stack, self.params, self.depth_scale, self.stack.image_height);
        let input = input_rows(band, params.radius, h);
        match &self.kernel {
            Filter::Shift(sk, isa) => self.shift_band(sk, *isa, band, wk, &mut outputs),
            Filter::NoShift(nk, isa) => {
                wk.shift_planes.fill_average(*isa, stack, params, scale, input, band.clone());
                nk.rows(*isa, &wk.shift_planes, band.clone(), h, &mut wk.noshift_scratch, outputs[0]);
                (wk.shift_planes.nonfinite, wk.shift_planes.nonfinite_aux)
            }
            Filter::Reference(k) => {
                match self.mode {
                    Mode::Shift => fill_frames(&mut wk.planes, stack, params, scale, input, band.clone()),
                    _ => fill_average_isa(
                        Isa::Baseline,
                        &mut wk.planes,
                        stack,
                        params,
                        scale,
                        input,
                        band.clone(),
                    ),
                }
                k.band_reference(&wk.planes, band.clone(), h, outputs);
                (wk.planes.nonfinite, wk.planes.nonfinite_aux)
            }
        }
    }

    /// Filters `band` into `dest`, reconstructing its images where asked; the band's counts.
    fn run(&self, band: &Range<usize>, wk: &mut Worker, dest: Dest) -> (usize, usize) {
        let (frames, row_len, tonemap) = (self.frames, self.row_len, &self.params.tonemap);
        match dest {
            Dest { frames: Some(mut outputs), hdr, ldr } => {
                let counts = self.filter_band(band, wk, &mut outputs);
                wk.own.mean.images(&outputs, row_len, tonemap, ldr, hdr);
                counts
            }
            // One frame (mode noshift, or K = 1): it is the HDR image, the LDR its map.
            Dest { frames: None, hdr, ldr } if frames == 1 => {
                let counts = self.filter_band(band, wk, &mut [&mut *hdr]);
                // The mean of one frame: itself, and its map (elementwise, so the same
                // bits as `RowMean::mean` row by row).
                tonemap.map_slice(hdr, ldr);
                counts
            }
            Dest { frames: None, hdr, ldr } => match &self.kernel {
                // Mode shift's fast kernel hands each row over as it finishes it: only one
                // row of each frame is held.
                Filter::Shift(sk, isa) => {
                    let mut own = std::mem::take(&mut wk.own);
                    let mut rows =
                        ImageRows::new(&mut own.frames, frames, row_len, &mut own.mean, tonemap, ldr, hdr);
                    let counts = self.shift_band(sk, *isa, band, wk, &mut rows);
                    wk.own = own;
                    counts
                }
                _ => {
                    let len = band.len() * row_len;
                    let mut own = std::mem::take(&mut wk.own);
                    own.frames.resize(frames * len, 0.0);
                    let mut outputs: Vec<&mut [f32]> = own.frames.chunks_exact_mut(len).collect();
                    let counts = self.filter_band(band, wk, &mut outputs);
                    own.mean.images(&outputs, row_len, tonemap, ldr, hdr);
                    wk.own = own;
                    counts
                }
            },
        }
    }
}

/// Filters image rows `out` band by band into the mean images, and into the filtered frames
/// too where `keep_frames` (mode shift; mode noshift's one frame is its HDR image).
/// Reconstructing each band while its filtered rows are still in the cache, instead of
/// reading all K frames back from memory twice afterwards, is also what lets a denoise
/// drop the frames: its memory is then the images and per-worker scratch of a band.
pub(crate) fn run_bands(
    stack: &StackView,
    mode: Mode,
    params: &FilterParams,
    depth_scale: f32,
    out: Range<usize>,
    exec: &Exec,
    keep_frames: bool,
) -> Result<Run> {
    params.validate()?;
    if mode == Mode::Adaptive {
        return Err(crate::error::param(
            "mode",
            "the band filter runs the paper's modes; mode adaptive has no filtered frames (use denoise)",
        ));
    }
    check_strip(stack, &out, params.radius, depth_scale, "filtering")?;
    let frames = if mode == Mode::Shift { stack.frames } else { 1 };
    let (rows, row_len) = (out.len(), stack.width * 3);
    let bands = task_bands(mode, &out, exec.workers());
    let mut data = (keep_frames && mode == Mode::Shift).then(|| vec![0.0_f32; frames * rows * row_len]);
    let (mut hdr, mut ldr) = (vec![0.0_f32; rows * row_len], vec![0.0_f32; rows * row_len]);
    let tasks = destinations(data.as_mut(), &mut hdr, &mut ldr, frames, &bands, row_len);
    let job = BandJob {
        stack,
        mode,
        params,
        depth_scale,
        kernel: Filter::new(stack, mode, params, exec.kernel_path()),
        frames,
        row_len,
    };
    let nonfinite = AtomicUsize::new(0);
    let nonfinite_aux = AtomicUsize::new(0);
    exec.start(frames * rows);
    exec.for_each_task(tasks, Worker::default, |wk, i, dest| {
        let (bad, bad_aux) = job.run(&bands[i], wk, dest);
        nonfinite.fetch_add(bad, Ordering::Relaxed);
        nonfinite_aux.fetch_add(bad_aux, Ordering::Relaxed);
        (0..frames * bands[i].len()).for_each(|_| exec.step());
    })?;
    Ok(Run { data, hdr, ldr, nonfinite: nonfinite.into_inner(), nonfinite_aux: nonfinite_aux.into_inner() })
}

/// A worker's buffers for reconstructing bands: the filtered frames' rows where they are not
/// kept (one row each for mode shift's fast kernel, the band's rows for the reference), and
/// the row means' buffers.
#[derive(Debug, Default)]
struct BandScratch {
    frames: Vec<f32>,
    mean: RowMean,
}
