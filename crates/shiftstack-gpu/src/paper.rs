//! The paper's modes (shift and noshift) on the GPU: the core prepares the strip's
//! features, the card filters every frame, the CPU averages them (docs/method.md section 3).

use std::ops::Range;

use shiftstack_core::offsets::sobol_point_bits;
use shiftstack_core::paper::{self, Planes, EXPONENT_MAX, PLANES};
use shiftstack_core::{FilterParams, Mode, Offsets, Operator, StackView, WEIGHT_MIN};

use crate::run::{InFlight, Job, Pass};
use crate::{Gpu, GpuError, Result, Steps};

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    image_height: u32,
    first_row: u32,
    rows: u32,
    frames: u32,
    out_start: u32,
    out_rows: u32,
    radius: u32,
    plane_len: u32,
    penalty: u32,
    inv_2ktex2: f32,
    inv_2kcol2: f32,
    z_max: f32,
    n_max: f32,
    exponent_max: f32,
    weight_min: f32,
    per_pixel: u32,
    seed: u32,
    inv_2sigma2: f32,
    curve: u32,
    exposure: f32,
    pad0: u32,
    pad1: u32,
}

/// How the shader finds the frames' offsets: a table of spatial exponents for shared
/// offsets, or each pixel's Sobol points to scramble (docs/method.md section 1).
pub(crate) enum Spatial {
    Table(Vec<f32>),
    /// The stack's seed and each frame's point as its two unscrambled 32-bit fractions.
    Sobol {
        seed: u32,
        bits: Vec<u32>,
    },
}

/// What the paper's modes give on the GPU for rows `out`: the filtered frames where asked
/// for (mode shift), the HDR and LDR means, the sanitising counts and the steps' times.
pub struct PaperOut {
    pub frames: Option<Vec<f32>>,
    pub hdr: Vec<f32>,
    pub ldr: Vec<f32>,
    pub nonfinite: usize,
    pub nonfinite_aux: usize,
    pub steps: Steps,
}

/// Radii up to this run in 8 x 8 blocks with their neighbours in workgroup memory (the
/// shader's `tiled_main`: (8 + 2r)^2 samples of 16 floats, 12.5 KB at r = 3, within the
/// 16 KB every device offers); larger ones one invocation per pixel (`main`).
pub(crate) const TILED_RADIUS: usize = 3;

impl Gpu {
    /// Submits the filtered frames F_k of `planes`: with `keep`, the frames come back
    /// (frames x rows of `out` x W x 3); else they stay on the card and their means come
    /// back (rows x W x (HDR RGB, LDR RGB)).
    #[allow(clippy::too_many_arguments)]
    fn submit_paper(
        &self,
        planes: &Planes,
        spatial: &Spatial,
        params: &FilterParams,
        height: usize,
        out: &Range<usize>,
        keep: bool,
        timed: bool,
    ) -> Result<InFlight> {
        let (w, k) = (planes.width, planes.frames);
        let plane_len = planes.rows * w * k;
        let mut data = Vec::with_capacity(PLANES * plane_len);
        for p in 0..PLANES {
            if p == paper::PEN && !planes.has_penalty() {
                data.extend(std::iter::repeat_n(0.0, plane_len));
            } else {
                data.extend_from_slice(&planes.plane(p)[..plane_len]);
            }
        }
        let (table, bits, seed): (&[f32], &[u32], _) = match spatial {
            Spatial::Table(t) => (t, &[0, 0], None),
            Spatial::Sobol { seed, bits } => (&[0.0], bits, Some(*seed)),
        };
        let sigma = params.sigma();
        let prm = Params {
            width: w as u32,
            image_height: height as u32,
            first_row: planes.first_row as u32,
            rows: planes.rows as u32,
            frames: k as u32,
            out_start: out.start as u32,
            out_rows: out.len() as u32,
            radius: params.radius as u32,
            plane_len: plane_len as u32,
            penalty: u32::from(planes.has_penalty()),
            inv_2ktex2: 1.0 / (2.0 * params.k_tex * params.k_tex),
            inv_2kcol2: 1.0 / (2.0 * params.k_col * params.k_col),
            z_max: params.z_max,
            n_max: params.n_max,
            exponent_max: EXPONENT_MAX,
            weight_min: WEIGHT_MIN,
            per_pixel: u32::from(seed.is_some()),
            seed: seed.unwrap_or(0),
            inv_2sigma2: 1.0 / (2.0 * sigma * sigma),
            curve: match params.tonemap.operator {
                Operator::Srgb => 0,
                Operator::Reinhard => 1,
                Operator::Aces => 2,
            },
            exposure: params.tonemap.exposure,
            pad0: 0,
            pad1: 0,
        };
        let inputs = [
            ("the prepared features", bytemuck::cast_slice(&data)),
            ("the spatial table", bytemuck::cast_slice(table)),
            ("the Sobol points", bytemuck::cast_slice(bits)),
        ];
        let frames_len = k * out.len() * w * 3;
        let uniforms = [bytemuck::bytes_of(&prm)];
        let (filter, groups) = if params.radius <= TILED_RADIUS {
            (&self.paper_tiled, [(w as u32).div_ceil(8), (out.len() as u32).div_ceil(8), k as u32])
        } else {
            (&self.paper, [(w as u32).div_ceil(64), out.len() as u32, k as u32])
        };
        if keep {
            let job = Job { inputs: &inputs, scratch: &[], uniforms: &uniforms, out_len: frames_len };
            let pass = Pass { pipeline: filter, bindings: &[(0, 0), (1, 1), (2, 2), (3, 3), (4, 4)], groups };
            return self.submit_passes(&job, &[pass], timed);
        }
        // Buffers by index: the inputs 0..2, the frames 3, the means 4 (the output), the uniform 5.
        let scratch = [("the filtered frames", (frames_len * 4) as u64)];
        let job = Job { inputs: &inputs, scratch: &scratch, uniforms: &uniforms, out_len: out.len() * w * 6 };
        let filter = Pass { pipeline: filter, bindings: &[(0, 0), (1, 1), (2, 2), (3, 3), (4, 5)], groups };
        let mean = Pass {
            pipeline: &self.paper_mean,
            bindings: &[(3, 3), (4, 5), (5, 4)],
            groups: [(w as u32).div_ceil(64), out.len() as u32, 1],
        };
        self.submit_passes(&job, &[filter, mean], timed)
    }
}

/// Image rows `out` of a strip in mode shift or noshift, the filter on `gpu`: as
/// `shiftstack_core::denoise_rows` to float rounding, per-pixel (Sobol) offsets included;
/// in bands (the CPU prepares the next band while the card filters one).
pub fn denoise_paper_rows(
    gpu: &Gpu,
    stack: &StackView,
    mode: Mode,
    params: &FilterParams,
    depth_scale: f32,
    out: Range<usize>,
    keep_frames: bool,
) -> Result<PaperOut> {
    params.validate()?;
    let spatial = match (mode, stack.offsets) {
        (Mode::NoShift, _) => Spatial::Table(paper::spatial_table(&[[0.0, 0.0]], params)),
        (_, Offsets::Frames(o)) => Spatial::Table(paper::spatial_table(o, params)),
        (_, Offsets::Sobol { seed, points }) => {
            Spatial::Sobol { seed, bits: points.iter().flat_map(|&i| sobol_point_bits(i)).collect() }
        }
    };
    let k = if mode == Mode::NoShift { 1 } else { stack.frames };
    let keep = keep_frames && mode == Mode::Shift;
    // a row's features of every frame and its filtered frames
    let row_bytes = 4 * k * stack.width * (PLANES + 3);
    let bands = gpu.bands(&out, row_bytes);
    let (parts, steps) = gpu.guarded(|| {
        gpu.pipelined(
            &bands,
            |band| Ok((paper::planes(stack, mode, params, depth_scale, band.clone())?, band)),
            |(planes, band), timed| {
                gpu.submit_paper(planes, &spatial, params, stack.image_height, band, keep, timed).map(Some)
            },
            |(planes, band), out| {
                let out = out.ok_or_else(|| GpuError::Device("no filtered frames came back".into()))?;
                Ok(if keep {
                    average(&planes, band.len() * stack.width * 3, out, params)
                } else {
                    unpack(&planes, &out)
                })
            },
        )
    })?;
    let mut all =
        PaperOut { frames: None, hdr: Vec::new(), ldr: Vec::new(), nonfinite: 0, nonfinite_aux: 0, steps };
    let mut frames = Vec::new();
    if keep {
        // frame-major: each frame's rows, band after band
        for j in 0..k {
            for part in &parts {
                let n = part.frames.len() / k;
                frames.extend_from_slice(&part.frames[j * n..(j + 1) * n]);
            }
        }
        all.frames = Some(frames);
    }
    for part in parts {
        all.hdr.extend(part.hdr);
        all.ldr.extend(part.ldr);
        all.nonfinite += part.nonfinite;
        all.nonfinite_aux += part.nonfinite_aux;
    }
    Ok(all)
}

/// A band's means as the card made them (6 floats per pixel: HDR, then LDR).
fn unpack(planes: &Planes, means: &[f32]) -> Band {
    Band {
        frames: Vec::new(),
        hdr: means.chunks_exact(6).flat_map(|m| [m[0], m[1], m[2]]).collect(),
        ldr: means.chunks_exact(6).flat_map(|m| [m[3], m[4], m[5]]).collect(),
        nonfinite: planes.nonfinite,
        nonfinite_aux: planes.nonfinite_aux,
    }
}

/// A band's filtered frames (empty where they stayed on the card) and their HDR and LDR
/// means.
struct Band {
    frames: Vec<f32>,
    hdr: Vec<f32>,
    ldr: Vec<f32>,
    nonfinite: usize,
    nonfinite_aux: usize,
}

/// The means over the K filtered frames (`n` values each) of a band, in HDR and
/// tone-mapped, in float64.
fn average(planes: &Planes, n: usize, frames: Vec<f32>, params: &FilterParams) -> Band {
    let k = planes.frames;
    let mut hdr = vec![0.0_f64; n];
    let mut ldr = vec![0.0_f64; n];
    let mut mapped = vec![0.0_f32; n];
    for f in frames.chunks_exact(n) {
        params.tonemap.map_slice(f, &mut mapped);
        for i in 0..n {
            hdr[i] += f64::from(f[i]);
            ldr[i] += f64::from(mapped[i]);
        }
    }
    let inv = 1.0 / k as f64;
    Band {
        hdr: hdr.into_iter().map(|v| (v * inv) as f32).collect(),
        ldr: ldr.into_iter().map(|v| (v * inv) as f32).collect(),
        frames,
        nonfinite: planes.nonfinite,
        nonfinite_aux: planes.nonfinite_aux,
    }
}
