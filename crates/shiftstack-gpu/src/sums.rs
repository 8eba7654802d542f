//! Mode adaptive's window sums on the GPU, between the core's preparation and choice.

use shiftstack_core::adaptive::{self, AdaptiveOut, AdaptivePlanes, COLOUR_VAR_EPS, DIST_MAX, SUM_PLANES};
use shiftstack_core::{AdaptiveParams, Exec, FilterParams, StackView, WEIGHT_MIN};
use std::time::Instant;

use crate::{Gpu, Result, Steps, Timing};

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

const WORKGROUP: u32 = 64;

impl Gpu {
    /// The window sums of `planes`' region, as `shiftstack_core::adaptive::sums` computes
    /// them on the CPU.
    pub fn adaptive_sums(&self, planes: &AdaptivePlanes, p: &AdaptiveParams) -> Result<Vec<f32>> {
        self.adaptive_sums_timed(planes, p).map(|(sums, _)| sums)
    }

    /// [`Gpu::adaptive_sums`] and the seconds of its three parts, each waited for.
    pub fn adaptive_sums_timed(
        &self,
        planes: &AdaptivePlanes,
        p: &AdaptiveParams,
    ) -> Result<(Vec<f32>, Timing)> {
        self.guarded(|| self.sums_on_card(planes, p))
    }

    fn sums_on_card(&self, planes: &AdaptivePlanes, p: &AdaptiveParams) -> Result<(Vec<f32>, Timing)> {
        let region = planes.region();
        let w = planes.width();
        let n = region.len() * SUM_PLANES * w;
        if n == 0 {
            return Ok((Vec::new(), Timing::default()));
        }
        let prm = Params {
            width: w as u32,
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
        };
        self.run_kernel(
            &self.sums,
            &[("the prepared planes", bytemuck::cast_slice(planes.data()))],
            bytemuck::bytes_of(&prm),
            n,
            [(w as u32).div_ceil(WORKGROUP), region.len() as u32, 1],
        )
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
/// (`depth_scale`: the whole stack's), the window sums on `gpu`; and the seconds of each
/// step (the CPU's preparation and choice, and the card's parts).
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
    let t = Instant::now();
    let planes = adaptive::prepare(stack, p, params.z_max, depth_scale, out, exec)?;
    let prepare = t.elapsed().as_secs_f64();
    let (sums, card) = gpu.adaptive_sums_timed(&planes, p)?;
    let t = Instant::now();
    let result = adaptive::finish(&planes, p, &params.tonemap, &sums, exec)?;
    Ok((result, Steps { prepare, card, finish: t.elapsed().as_secs_f64() }))
}
