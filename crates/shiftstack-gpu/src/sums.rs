//! Mode adaptive on the GPU after the core's preparation: the window sums, then the
//! per-pixel choice, in one submission (the sums stay on the card); the CPU tone-maps.

use shiftstack_core::adaptive::{
    self, AdaptiveOut, AdaptivePlanes, CANDIDATES, CHOICE_REL_EPS, COLOUR_VAR_EPS, DIST_MAX, SUM_PLANES,
};
use shiftstack_core::{AdaptiveParams, Exec, FilterParams, StackView, WEIGHT_MIN};

use crate::run::{InFlight, Job, Pass};
use crate::{Gpu, Result, Steps};

/// The shader's `Params` (WGSL layout: sixteen 4-byte scalars).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    image_height: u32,
    first_row: u32,
    stride: u32,
    pad: u32,
    region_start: u32,
    region_rows: u32,
    radius: i32,
    patch_radius: i32,
    alpha: f32,
    inv_k2_0: f32,
    inv_k2_1: f32,
    patch_norm: f32,
    weight_min: f32,
    dist_max: f32,
    var_eps: f32,
}

/// The choice's `Params` (WGSL layout: twelve 4-byte scalars).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct ChoiceParams {
    width: u32,
    first_row: u32,
    stride: u32,
    pad: u32,
    region_start: u32,
    region_rows: u32,
    out_start: u32,
    out_rows: u32,
    select_radius: i32,
    rel_eps: f32,
    select_norm: f32,
    infinity: f32,
}

/// Invocations of a row of the choice's kernels' workgroups.
const WORKGROUP: u32 = 64;
/// Side of the window sums' square workgroups (the shader's TILE).
const SUMS_TILE: u32 = 8;

/// The window sums' workgroups over `rows` rows of `w` pixels.
fn sums_groups(w: usize, rows: usize) -> [u32; 3] {
    [(w as u32).div_ceil(SUMS_TILE), (rows as u32).div_ceil(SUMS_TILE), 1]
}

/// Each output pixel's chosen value (HDR, RGB) and candidate.
pub struct Chosen {
    pub hdr: Vec<f32>,
    pub choice: Vec<u8>,
}

impl Chosen {
    /// From the pick kernel's four floats per pixel (RGB, then the candidate).
    fn unpack(picked: &[f32]) -> Self {
        let hdr = picked.chunks_exact(4).flat_map(|px| [px[0], px[1], px[2]]).collect();
        let choice = picked.chunks_exact(4).map(|px| px[3] as u8).collect();
        Self { hdr, choice }
    }
}

fn sums_params(planes: &AdaptivePlanes, p: &AdaptiveParams) -> Params {
    let region = planes.region();
    Params {
        width: planes.width() as u32,
        image_height: planes.image_height() as u32,
        first_row: planes.first_row() as u32,
        stride: planes.stride() as u32,
        pad: planes.pad() as u32,
        region_start: region.start as u32,
        region_rows: region.len() as u32,
        radius: p.search_radius as i32,
        patch_radius: p.patch_radius as i32,
        alpha: p.alpha,
        inv_k2_0: 1.0 / (p.k_c[0] * p.k_c[0]),
        inv_k2_1: 1.0 / (p.k_c[1] * p.k_c[1]),
        patch_norm: 1.0 / ((2 * p.patch_radius + 1) * (2 * p.patch_radius + 1)) as f32,
        weight_min: WEIGHT_MIN,
        dist_max: DIST_MAX,
        var_eps: COLOUR_VAR_EPS,
    }
}

fn choice_params(planes: &AdaptivePlanes, p: &AdaptiveParams) -> ChoiceParams {
    let (region, out) = (planes.region(), planes.out());
    let d = (2 * p.select_radius + 1) as f32;
    ChoiceParams {
        width: planes.width() as u32,
        first_row: planes.first_row() as u32,
        stride: planes.stride() as u32,
        pad: planes.pad() as u32,
        region_start: region.start as u32,
        region_rows: region.len() as u32,
        out_start: out.start as u32,
        out_rows: out.len() as u32,
        select_radius: p.select_radius as i32,
        rel_eps: CHOICE_REL_EPS,
        select_norm: 1.0 / (d * d),
        infinity: f32::INFINITY,
    }
}

impl Gpu {
    /// The window sums of `planes`' region, as `shiftstack_core::adaptive::sums` computes
    /// them on the CPU.
    pub fn adaptive_sums(&self, planes: &AdaptivePlanes, p: &AdaptiveParams) -> Result<Vec<f32>> {
        let region = planes.region();
        let w = planes.width();
        let n = region.len() * SUM_PLANES * w;
        if n == 0 {
            return Ok(Vec::new());
        }
        self.guarded(|| {
            self.run_kernel(
                &self.sums,
                &[("the prepared planes", &[bytemuck::cast_slice(planes.data())])],
                bytemuck::bytes_of(&sums_params(planes, p)),
                n,
                sums_groups(w, region.len()),
            )
        })
        .map(|(sums, _)| sums)
    }

    /// The per-pixel choice from window sums made elsewhere (`sums`, as
    /// `shiftstack_core::adaptive::sums` gives them), as `shiftstack_core::adaptive::finish`
    /// makes it on the CPU; None where the planes have no region (fewer than two frames).
    pub fn adaptive_choice(
        &self,
        planes: &AdaptivePlanes,
        p: &AdaptiveParams,
        sums: &[f32],
    ) -> Result<Option<Chosen>> {
        self.guarded(|| match self.submit_choice(planes, p, Some(sums), true, &Exec::default())? {
            Some(run) => Ok(Some(Chosen::unpack(&self.collect(run)?.0))),
            None => Ok(None),
        })
    }

    /// Submits the window sums (unless `given_sums`) and the choice in one submission, the
    /// sums kept on the card; None where the planes have no region.
    fn submit_choice(
        &self,
        planes: &AdaptivePlanes,
        p: &AdaptiveParams,
        given_sums: Option<&[f32]>,
        timed: bool,
        exec: &Exec,
    ) -> Result<Option<InFlight>> {
        let (region, out, w) = (planes.region(), planes.out(), planes.width());
        if region.is_empty() || out.is_empty() || w == 0 {
            return Ok(None);
        }
        let sums_bytes = (region.len() * SUM_PLANES * w * 4) as u64;
        let scores_bytes = (region.len() * CANDIDATES * w * 4) as u64;
        let (sp, cp) = (sums_params(planes, p), choice_params(planes, p));
        let planes_in: &[&[u8]] = &[bytemuck::cast_slice(planes.data())];
        let groups = |rows: usize| [(w as u32).div_ceil(WORKGROUP), rows as u32, 1];
        let out_len = out.len() * w * 4;
        // Buffers by index: planes 0, sums 1 (uploaded where given), scores 2, the output 3,
        // the choice's uniform 4 and the sums' 5.
        let mut inputs = vec![("the prepared planes", planes_in)];
        let mut scratch = Vec::new();
        let given: [&[u8]; 1] = [given_sums.map_or(&[][..], bytemuck::cast_slice)];
        match given_sums {
            Some(_) => inputs.push(("the window sums", &given)),
            None => scratch.push(("the window sums", sums_bytes)),
        }
        scratch.push(("the candidates' scores", scores_bytes));
        let uniforms = [bytemuck::bytes_of(&cp), bytemuck::bytes_of(&sp)];
        let job = Job { inputs: &inputs, scratch: &scratch, uniforms: &uniforms, out_len, exec };
        let mut passes = Vec::with_capacity(3);
        if given_sums.is_none() {
            passes.push(Pass {
                pipeline: &self.sums,
                bindings: &[(0, 0), (1, 1), (2, 5)],
                groups: sums_groups(w, region.len()),
            });
        }
        passes.push(Pass {
            pipeline: &self.scores,
            bindings: &[(0, 0), (1, 1), (2, 2), (4, 4)],
            groups: groups(region.len()),
        });
        passes.push(Pass {
            pipeline: &self.pick,
            bindings: &[(0, 0), (1, 1), (2, 2), (3, 3), (4, 4)],
            groups: groups(out.len()),
        });
        self.submit_passes(&job, &passes, timed).map(Some)
    }
}

/// Mode adaptive of a whole stack with the window sums on `gpu`: the same result as
/// `shiftstack_core::denoise` in mode adaptive, to float rounding.
pub fn denoise_adaptive(
    gpu: &Gpu,
    stack: &StackView,
    params: &FilterParams,
    exec: &Exec,
) -> Result<AdaptiveOut> {
    let scale = shiftstack_core::depth_scale(stack.depth);
    denoise_adaptive_rows(gpu, stack, params, scale, stack.rows(), exec).map(|(out, _)| out)
}

/// Image rows `out` of a strip, as `shiftstack_core::denoise_rows` in mode adaptive
/// (`depth_scale`: the whole stack's), the window sums and the choice on `gpu`, in bands
/// (the CPU prepares the next band while the card works on one); and the seconds of each
/// step.
pub fn denoise_adaptive_rows(
    gpu: &Gpu,
    stack: &StackView,
    params: &FilterParams,
    depth_scale: f32,
    out: std::ops::Range<usize>,
    exec: &Exec,
) -> Result<(AdaptiveOut, Steps)> {
    params.validate()?;
    let p = &params.adaptive;
    // a row's padded planes, and its window sums, scores and result
    let row_bytes =
        4 * (adaptive::PLANES * (stack.width + 2 * p.halo()) + (SUM_PLANES + 2 * CANDIDATES) * stack.width);
    let bands = gpu.bands(&out, row_bytes);
    let (parts, steps) = gpu.guarded(|| {
        gpu.pipelined(
            &bands,
            |band| Ok(adaptive::prepare(stack, p, params.z_max, depth_scale, band, exec)?),
            |planes, timed| gpu.submit_choice(planes, p, None, timed, exec),
            |planes, picked| {
                Ok(match picked {
                    Some(v) => {
                        let c = Chosen::unpack(&v);
                        adaptive::finish_chosen(&planes, &params.tonemap, c.hdr, c.choice)?
                    }
                    // Fewer than two frames: no window sums, the average is the answer.
                    None => adaptive::finish(&planes, p, &params.tonemap, &[], exec)?,
                })
            },
        )
    })?;
    let mut all =
        AdaptiveOut { hdr: Vec::new(), ldr: Vec::new(), choice: Vec::new(), nonfinite: 0, nonfinite_aux: 0 };
    for part in parts {
        all.hdr.extend(part.hdr);
        all.ldr.extend(part.ldr);
        all.choice.extend(part.choice);
        all.nonfinite += part.nonfinite;
        all.nonfinite_aux += part.nonfinite_aux;
    }
    Ok((all, steps))
}
