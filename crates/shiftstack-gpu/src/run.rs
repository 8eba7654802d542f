//! One kernel run: storage inputs uploaded, the pipeline dispatched, the output read back,
//! each part waited for and timed.

use std::time::Instant;

use wgpu::util::DeviceExt;

use crate::{Gpu, GpuError, Result};

/// Seconds of one kernel run on the card: the inputs' upload, the kernel, the output's
/// read-back (each waited for, so they add up to the whole).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timing {
    pub upload: f64,
    pub kernel: f64,
    pub readback: f64,
}

/// Seconds of the steps of a denoise with the card: the CPU's preparation, the card's
/// parts, and the CPU's finish (the choice of mode adaptive; the averaging of the paper's).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Steps {
    pub prepare: f64,
    pub card: Timing,
    pub finish: f64,
}

impl Gpu {
    pub(crate) fn check_size(&self, what: &'static str, bytes: u64) -> Result<()> {
        let limit = u64::from(self.limits.max_storage_buffer_binding_size).min(self.limits.max_buffer_size);
        if bytes > limit {
            return Err(GpuError::TooLarge { what, bytes, limit });
        }
        Ok(())
    }

    /// Runs `pipeline` with `inputs` (read-only storage as bytes, bindings 0..), then its
    /// output (`out_len` floats, the next binding) and `uniform` (the last), dispatched
    /// over `groups`; returns the output.
    pub(crate) fn run_kernel(
        &self,
        pipeline: &wgpu::ComputePipeline,
        inputs: &[(&'static str, &[u8])],
        uniform: &[u8],
        out_len: usize,
        groups: [u32; 3],
    ) -> Result<(Vec<f32>, Timing)> {
        let mut timing = Timing::default();
        let out_bytes = (out_len * 4) as u64;
        for (what, data) in inputs {
            self.check_size(what, data.len() as u64)?;
        }
        self.check_size("the output", out_bytes)?;
        let dev = &self.device;
        let t = Instant::now();
        let buffers: Vec<wgpu::Buffer> = inputs
            .iter()
            .map(|(what, data)| {
                let b = dev.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(what),
                    size: (data.len() as u64).max(4),
                    usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                });
                self.queue.write_buffer(&b, 0, data);
                b
            })
            .collect();
        let params = dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("params"),
            contents: uniform,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        self.queue.submit([]);
        self.wait()?;
        timing.upload = t.elapsed().as_secs_f64();
        let output = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("output"),
            size: out_bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("read back"),
            size: out_bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
            .collect();
        entries.push(wgpu::BindGroupEntry {
            binding: buffers.len() as u32,
            resource: output.as_entire_binding(),
        });
        entries.push(wgpu::BindGroupEntry {
            binding: buffers.len() as u32 + 1,
            resource: params.as_entire_binding(),
        });
        let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let t = Instant::now();
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kernel") });
        {
            let mut pass =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups[0], groups[1], groups[2]);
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
            .map_err(|e| GpuError::Device(format!("reading the output back: {e}")))?;
        let out = bytemuck::cast_slice::<u8, f32>(&slice.get_mapped_range()).to_vec();
        readback.unmap();
        timing.readback = t.elapsed().as_secs_f64();
        Ok((out, timing))
    }

    /// Waits for everything submitted; a lost device is an error.
    pub(crate) fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Device(e.to_string()))
    }
}
