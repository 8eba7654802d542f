//! The paper's modes (shift and noshift) on the GPU: the card prepares mode shift's
//! features from the frames (the core mode noshift's average), filters every frame and
//! averages them (docs/method.md section 3).

use std::ops::Range;

use shiftstack_core::offsets::sobol_point_bits;
use shiftstack_core::paper::{self, Planes, EXPONENT_MAX, PLANES};
use shiftstack_core::{ColorSpace, Exec, FilterParams, Mode, Offsets, Operator, StackView, WEIGHT_MIN};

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
    stride: u32,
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
    // where the planes are stored (Planes::slot): guide, albedo, normal, depth, colour and
    // penalty (0 where there is none: never read)
    slot_guide: u32,
    slot_albedo: u32,
    slot_normal: u32,
    slot_depth: u32,
    slot_color: u32,
    slot_penalty: u32,
    depth_scale: f32,
    guide_own: u32,
    counts_at: u32,
    means_at: u32,
    pad0: u32,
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

/// The output's last words: the counts of replaced colour samples and of non-finite
/// albedo and normal values where the card prepared the features.
const COUNT_WORDS: usize = 2;

/// Floats a sample of the stack's colour, albedo, normal and depth.
const RAW_FLOATS: usize = 10;

/// Where a band's features come from.
enum Features<'a> {
    /// Prepared by the core (mode noshift: the frames' average and its penalty), in parts
    /// of consecutive rows.
    Cpu(Vec<Planes>),
    /// Prepared on the card from the strip's rows `input` of every frame (mode shift):
    /// only the stack's own values are uploaded, and the CPU does no work on them.
    Card { stack: &'a StackView<'a>, input: Range<usize> },
}

/// How a band's planes lie on the card: rows `first_row..first_row + rows` of `frames`
/// samples a pixel, plane p at slot[p] x stride.
struct Layout {
    first_row: usize,
    rows: usize,
    frames: usize,
    stride: usize,
    /// guide, albedo, normal, depth, colour, penalty
    slots: [u32; 6],
    penalty: bool,
    /// Planes stored (the card's preparation: 10, or 13 with a guide of its own).
    planes: usize,
    guide_own: bool,
}

impl Layout {
    /// The parts' planes one after the other, each without its padding: plane p of the
    /// whole is the parts' planes p back to back.
    fn of_planes(parts: &[Planes]) -> Self {
        let p = &parts[0];
        let slot = |i: usize| p.slot(i).unwrap_or(0) as u32;
        Self {
            first_row: p.first_row,
            rows: parts.iter().map(|q| q.rows).sum(),
            frames: p.frames,
            stride: parts.iter().map(samples).sum(),
            slots: [
                slot(paper::GR),
                slot(paper::AR),
                slot(paper::NX),
                slot(paper::Z),
                slot(paper::CR),
                slot(paper::PEN),
            ],
            penalty: p.has_penalty(),
            planes: p.storage().len() / p.stride(),
            guide_own: false,
        }
    }

    /// The card's preparation: albedo, normal, depth, colour, then the guide where it is
    /// not the colour.
    fn on_card(input: &Range<usize>, frames: usize, width: usize, guide_own: bool) -> Self {
        Self {
            first_row: input.start,
            rows: input.len(),
            frames,
            stride: input.len() * width * frames,
            slots: [if guide_own { 10 } else { 7 }, 0, 3, 6, 7, 0],
            penalty: false,
            planes: if guide_own { 13 } else { 10 },
            guide_own,
        }
    }
}

/// A part's values a plane (without the padding after them).
fn samples(q: &Planes) -> usize {
    q.rows * q.width * q.frames
}

/// Frame j's rows `input` of a strip's buffer of `ch` values a pixel, for every frame.
fn rows_of_frames<'a>(stack: &StackView, buf: &'a [f32], ch: usize, input: &Range<usize>) -> Vec<&'a [u8]> {
    (0..stack.frames)
        .map(|j| {
            let at = stack.pixel(j, 0, input.start) * ch;
            bytemuck::cast_slice(&buf[at..at + input.len() * stack.width * ch])
        })
        .collect()
}

impl Gpu {
    /// Submits the filtered frames F_k of a band's features (prepared on the card first
    /// where they come from the frames) and their means (rows of `out` x W x (HDR RGB,
    /// LDR RGB)), after the frames (frames x rows x W x 3) where `keep` asks for those
    /// too, else the frames stay on the card; then [`COUNT_WORDS`].
    #[allow(clippy::too_many_arguments)]
    fn submit_paper(
        &self,
        features: &Features,
        spatial: &Spatial,
        params: &FilterParams,
        depth_scale: f32,
        height: usize,
        out: &Range<usize>,
        keep: bool,
        timed: bool,
        exec: &Exec,
    ) -> Result<InFlight> {
        // Buffers by index: the features (or the frames' rows) 0, the spatial table 1, the
        // Sobol points 2, then the scratch buffers, the output and the uniform.
        let (layout, w, raw, what, depth_scale): (_, _, Vec<&[u8]>, _, _) = match features {
            Features::Cpu(parts) => {
                let layout = Layout::of_planes(parts);
                let raw = (0..layout.planes)
                    .flat_map(|slot| {
                        parts.iter().map(move |q| {
                            let at = slot * q.stride();
                            bytemuck::cast_slice(&q.storage()[at..at + samples(q)])
                        })
                    })
                    .collect();
                // the core normalised the depth already
                (layout, parts[0].width, raw, "the prepared features", 1.0)
            }
            Features::Card { stack, input } => {
                let guide_own = params.color_space != ColorSpace::Hdr;
                let raw = [(stack.color, 3), (stack.albedo, 3), (stack.normal, 3), (stack.depth, 1)]
                    .into_iter()
                    .flat_map(|(buf, ch)| rows_of_frames(stack, buf, ch, input))
                    .collect();
                let layout = Layout::on_card(input, stack.frames, stack.width, guide_own);
                (layout, stack.width, raw, "the strip's rows of the frames", depth_scale)
            }
        };
        let card = matches!(features, Features::Card { .. });
        let k = layout.frames;
        let (table, bits, seed): (&[f32], &[u32], _) = match spatial {
            Spatial::Table(t) => (t, &[0, 0], None),
            Spatial::Sobol { seed, bits } => (&[0.0], bits, Some(*seed)),
        };
        let frames_len = k * out.len() * w * 3;
        let means_at = if keep { frames_len } else { 0 };
        let out_len = means_at + out.len() * w * 6 + COUNT_WORDS;
        let sigma = params.sigma();
        let [slot_guide, slot_albedo, slot_normal, slot_depth, slot_color, slot_penalty] = layout.slots;
        let prm = Params {
            width: w as u32,
            image_height: height as u32,
            first_row: layout.first_row as u32,
            rows: layout.rows as u32,
            frames: k as u32,
            out_start: out.start as u32,
            out_rows: out.len() as u32,
            radius: params.radius as u32,
            stride: layout.stride as u32,
            penalty: u32::from(layout.penalty),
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
            slot_guide,
            slot_albedo,
            slot_normal,
            slot_depth,
            slot_color,
            slot_penalty,
            depth_scale,
            guide_own: u32::from(layout.guide_own),
            counts_at: (out_len - COUNT_WORDS) as u32,
            means_at: means_at as u32,
            pad0: 0,
        };
        let table_in = [bytemuck::cast_slice(table)];
        let bits_in = [bytemuck::cast_slice(bits)];
        let inputs =
            [(what, &raw[..]), ("the spatial table", &table_in[..]), ("the Sobol points", &bits_in[..])];
        let mut scratch = Vec::new();
        if card {
            scratch.push(("the features", (layout.stride * layout.planes * 4) as u64));
        }
        if !keep {
            scratch.push(("the filtered frames", (frames_len * 4) as u64));
        }
        let planes_at = if card { inputs.len() } else { 0 };
        let output = inputs.len() + scratch.len();
        let frames_at = if keep { output } else { output - 1 };
        let uniform = output + 1;
        let uniforms = [bytemuck::bytes_of(&prm)];
        let job = Job { inputs: &inputs, scratch: &scratch, uniforms: &uniforms, out_len, exec };
        let (filter, groups) = if params.radius <= TILED_RADIUS {
            (&self.paper_tiled, [(w as u32).div_ceil(8), (out.len() as u32).div_ceil(8), k as u32])
        } else {
            (&self.paper, [(w as u32).div_ceil(64), out.len() as u32, k as u32])
        };
        let prepare_bindings = [(6, 0), (7, planes_at), (8, output), (4, uniform)];
        let filter_bindings = [(0, planes_at), (1, 1), (2, 2), (3, frames_at), (4, uniform)];
        let mean_bindings = [(3, frames_at), (4, uniform), (5, output)];
        let mut passes = Vec::with_capacity(3);
        if card {
            passes.push(Pass {
                pipeline: &self.paper_prepare,
                bindings: &prepare_bindings,
                groups: [(w as u32).div_ceil(64), layout.rows as u32, k as u32],
            });
        }
        passes.push(Pass { pipeline: filter, bindings: &filter_bindings, groups });
        passes.push(Pass {
            pipeline: &self.paper_mean,
            bindings: &mean_bindings,
            groups: [(w as u32).div_ceil(64), out.len() as u32, 1],
        });
        self.submit_passes(&job, &passes, timed)
    }
}

/// Image rows `out` of a strip in mode shift or noshift, the filter on `gpu`: as
/// `shiftstack_core::denoise_rows` to float rounding, per-pixel (Sobol) offsets included;
/// in bands (mode shift: the card prepares each band's features from the frames' rows;
/// mode noshift: the CPU prepares the next band's average on `exec`'s threads while the
/// card filters one).
#[allow(clippy::too_many_arguments)]
pub fn denoise_paper_rows(
    gpu: &Gpu,
    stack: &StackView,
    mode: Mode,
    params: &FilterParams,
    depth_scale: f32,
    out: Range<usize>,
    keep_frames: bool,
    exec: &Exec,
) -> Result<PaperOut> {
    params.validate()?;
    let spatial = match (mode, stack.offsets) {
        (Mode::NoShift, _) => Spatial::Table(paper::spatial_table(&[[0.0, 0.0]], params)),
        (_, Offsets::Frames(o)) => Spatial::Table(paper::spatial_table(o, params)),
        (_, Offsets::Sobol { seed, points }) => {
            Spatial::Sobol { seed, bits: points.iter().flat_map(|&i| sobol_point_bits(i)).collect() }
        }
    };
    let on_card = mode == Mode::Shift;
    let k = if on_card { stack.frames } else { 1 };
    let keep = keep_frames && on_card;
    // a row's input and features of every frame, and its filtered frames
    let sample_floats = if on_card { RAW_FLOATS + 13 } else { PLANES } + 3;
    let row_bytes = 4 * k * stack.width * sample_floats;
    let bands = gpu.bands(&out, row_bytes);
    let (parts, steps) = gpu.guarded(|| {
        gpu.pipelined(
            &bands,
            |band| {
                let features = if on_card {
                    Features::Card { stack, input: paper::input(stack, params, depth_scale, &band)? }
                } else {
                    Features::Cpu(paper::planes(stack, mode, params, depth_scale, band.clone(), exec)?)
                };
                Ok((features, band))
            },
            |(features, band), timed| {
                gpu.submit_paper(
                    features,
                    &spatial,
                    params,
                    depth_scale,
                    stack.image_height,
                    band,
                    keep,
                    timed,
                    exec,
                )
                .map(Some)
            },
            |(features, band), out| {
                let mut out = out.ok_or_else(|| GpuError::Device("no filtered frames came back".into()))?;
                let words: Vec<u32> =
                    out.split_off(out.len() - COUNT_WORDS).iter().map(|v| v.to_bits()).collect();
                let counts = match &features {
                    Features::Cpu(parts) => {
                        parts.iter().fold((0, 0), |(a, b), q| (a + q.nonfinite, b + q.nonfinite_aux))
                    }
                    Features::Card { .. } => (words[0] as usize, words[1] as usize),
                };
                // with the frames, the means follow them
                let means = out.split_off(if keep { k * band.len() * stack.width * 3 } else { 0 });
                Ok(unpack(out, &means, counts))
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

/// A band's frames (empty where they stayed on the card) and means as the card made them
/// (6 floats per pixel: HDR, then LDR), with its sanitising counts.
fn unpack(frames: Vec<f32>, means: &[f32], (nonfinite, nonfinite_aux): (usize, usize)) -> Band {
    Band {
        frames,
        hdr: means.chunks_exact(6).flat_map(|m| [m[0], m[1], m[2]]).collect(),
        ldr: means.chunks_exact(6).flat_map(|m| [m[3], m[4], m[5]]).collect(),
        nonfinite,
        nonfinite_aux,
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
