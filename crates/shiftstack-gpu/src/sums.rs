//! Mode adaptive's window sums on the GPU, between the core's preparation and choice.

use shiftstack_core::adaptive::{self, AdaptiveOut, AdaptivePlanes, COLOUR_VAR_EPS, DIST_MAX, SUM_PLANES};
use shiftstack_core::{AdaptiveParams, Exec, FilterParams, StackView, WEIGHT_MIN};
use std::time::Instant;
use wgpu::util::DeviceExt;

use crate::{Gpu, GpuError, Result};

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

/// Seconds of one run of the window sums on the card: the planes' upload, the kernel, the
/// sums' read-back (each waited for, so they add up to the whole).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timing {
    pub upload: f64,
    pub kernel: f64,
    pub readback: f64,
}

impl Gpu {
    fn check_size(&self, what: &'static str, bytes: u64) -> Result<()> {
        let limit = u64::from(self.limits.max_storage_buffer_binding_size).min(self.limits.max_buffer_size);
        if bytes > limit {
            return Err(GpuError::TooLarge { what, bytes, limit });
        }
        Ok(())
    }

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
        let mut timing = Timing::default();
        if n == 0 {
            return Ok((Vec::new(), timing));
        }
        let out_bytes = (n * 4) as u64;
        let in_bytes = (planes.data().len() * 4) as u64;
        self.check_size("the prepared planes", in_bytes)?;
        self.check_size("the window sums", out_bytes)?;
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
        let dev = &self.device;
        let t = Instant::now();
        let input = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("planes"),
            size: in_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.queue.write_buffer(&input, 0, bytemuck::cast_slice(planes.data()));
        self.queue.submit([]);
        self.wait()?;
        timing.upload = t.elapsed().as_secs_f64();
        let uniform = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("params"),
            contents: bytemuck::bytes_of(&prm),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let output = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("sums"),
            size: out_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("sums readback"),
            size: out_bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("adaptive_sums"),
            layout: &self.sums.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: input.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: output.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: uniform.as_entire_binding() },
            ],
        });
        let t = Instant::now();
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("adaptive") });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("adaptive_sums"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.sums);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups((w as u32).div_ceil(WORKGROUP), region.len() as u32, 1);
        }
        self.queue.submit([enc.finish()]);
        self.wait()?;
        timing.kernel = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let mut enc =
            dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("read back") });
        enc.copy_buffer_to_buffer(&output, 0, &readback, 0, out_bytes);
        self.queue.submit([enc.finish()]);
        let slice = readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        rx.recv()
            .map_err(|e| GpuError::Device(e.to_string()))?
            .map_err(|e| GpuError::Device(format!("reading the sums back: {e}")))?;
        let sums = bytemuck::cast_slice::<u8, f32>(&slice.get_mapped_range()).to_vec();
        readback.unmap();
        timing.readback = t.elapsed().as_secs_f64();
        Ok((sums, timing))
    }

    /// Waits for everything submitted; a lost device is an error.
    fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Device(e.to_string()))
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

/// Seconds of the steps of [`denoise_adaptive_rows`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Steps {
    /// The CPU's preparation of the planes.
    pub prepare: f64,
    pub card: Timing,
    /// The CPU's per-pixel choice and tone mapping.
    pub finish: f64,
}
