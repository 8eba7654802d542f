//! One run on the card: storage inputs uploaded, the passes dispatched, the output read
//! back. Timed apart, each part is waited for; submitted for a pipeline, nothing is waited
//! for until the output is collected.

use std::sync::mpsc::Receiver;
use std::time::Instant;

use wgpu::util::DeviceExt;

use shiftstack_core::Exec;

use crate::{Gpu, GpuError, Result};

/// Seconds of a run on the card: the inputs' upload, the kernels, the output's read-back.
/// Timed apart they are each waited for and add up to the whole; in a pipeline of bands
/// (several at once on the card) `upload` is the host's copying of the inputs, `kernel`
/// the time the host waited for the card, `readback` the copying of the output.
/// `on_card`: the kernels' seconds by the card's own clock (timestamps around each
/// pass), overlapped or not; None where the device has no timestamps.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timing {
    pub upload: f64,
    pub kernel: f64,
    pub readback: f64,
    pub on_card: Option<f64>,
}

impl Timing {
    pub(crate) fn add(&mut self, other: Timing) {
        self.upload += other.upload;
        self.kernel += other.kernel;
        self.readback += other.readback;
        self.on_card = match (self.on_card, other.on_card) {
            (Some(a), Some(b)) => Some(a + b),
            (a, b) => a.or(b),
        };
    }
}

/// A host-readable copy of a buffer: made before the submission that fills it, its
/// mapping asked for after it.
struct ReadBack {
    buffer: wgpu::Buffer,
    bytes: u64,
    mapped: Option<Receiver<std::result::Result<(), wgpu::BufferAsyncError>>>,
}

impl ReadBack {
    fn new(dev: &wgpu::Device, label: &str, bytes: u64) -> Self {
        let buffer = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self { buffer, bytes, mapped: None }
    }

    /// Asks for the mapping, once the copy into it is submitted.
    fn map(&mut self) {
        let (tx, rx) = std::sync::mpsc::channel();
        self.buffer.slice(..self.bytes).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.mapped = Some(rx);
    }

    /// The values, once the device has been polled past the submission; `what` names them
    /// in an error.
    fn take<T: bytemuck::Pod>(self, what: &str) -> Result<Vec<T>> {
        self.mapped
            .ok_or_else(|| GpuError::Device(format!("reading {what} back: never mapped")))?
            .recv()
            .map_err(|e| GpuError::Device(e.to_string()))?
            .map_err(|e| GpuError::Device(format!("reading {what} back: {e}")))?;
        let out = bytemuck::cast_slice::<u8, T>(&self.buffer.slice(..self.bytes).get_mapped_range()).to_vec();
        self.buffer.unmap();
        Ok(out)
    }
}

/// Copies `parts` back to back into `dst` (their total length), in pieces of at least
/// 8 MiB over `exec`'s threads: a single thread's copying is most of the host's part of
/// an upload.
fn copy_parts(dst: &mut [u8], parts: &[&[u8]], exec: &Exec) -> Result<()> {
    const PIECE: usize = 8 << 20;
    let total: usize = parts.iter().map(|p| p.len()).sum();
    debug_assert_eq!(dst.len(), total);
    let piece = total.div_ceil(exec.workers().max(1)).max(PIECE);
    let mut pieces: Vec<(&mut [u8], &[u8])> = Vec::new();
    let mut rest = dst;
    for part in parts {
        for src in part.chunks(piece) {
            let (d, r) = std::mem::take(&mut rest).split_at_mut(src.len());
            pieces.push((d, src));
            rest = r;
        }
    }
    Ok(exec.for_each_task(pieces, || (), |_, _, (d, s)| d.copy_from_slice(s))?)
}

/// The timestamps of a run's passes on their way back.
struct Stamps {
    readback: ReadBack,
    passes: u32,
}

/// Seconds of the steps of a denoise with the card: the CPU's preparation, the card's
/// parts, and the CPU's finish (tone-mapping in mode adaptive; unpacking the card's means
/// in the paper's modes); `bands`: how many bands the rows were cut into.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Steps {
    pub prepare: f64,
    pub card: Timing,
    pub finish: f64,
    pub bands: usize,
    /// The most bytes of storage the card held at once for the run: the buffers of the
    /// bands in flight together (two at most), their inputs, scratch and output.
    pub card_bytes: u64,
}

/// The buffers of a run: read-only `inputs` (uploaded, each from its parts back to back),
/// `scratch` buffers of the given sizes in bytes (written and read on the card only), the
/// output of `out_len` floats, then `uniforms`; a [`Pass`] names them by index in that
/// order.
pub(crate) struct Job<'a> {
    pub inputs: &'a [(&'static str, &'a [&'a [u8]])],
    pub scratch: &'a [(&'static str, u64)],
    pub uniforms: &'a [&'a [u8]],
    pub out_len: usize,
    /// The threads that copy the inputs into the card's staging memory.
    pub exec: &'a Exec,
}

/// One dispatch: (binding, index of the job's buffer) for each binding its entry point
/// uses.
pub(crate) struct Pass<'a> {
    pub pipeline: &'a wgpu::ComputePipeline,
    pub bindings: &'a [(u32, usize)],
    pub groups: [u32; 3],
}

/// A submitted run whose output is on its way back.
pub(crate) struct InFlight {
    readback: ReadBack,
    index: wgpu::SubmissionIndex,
    timing: Timing,
    /// Whether the wait is the read-back alone (timed apart) or the card's whole work.
    timed: bool,
    stamps: Option<Stamps>,
    /// The run's storage buffers on the card, in bytes.
    pub card_bytes: u64,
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
    /// over `groups`; returns the output, its parts timed apart.
    pub(crate) fn run_kernel(
        &self,
        pipeline: &wgpu::ComputePipeline,
        inputs: &[(&'static str, &[&[u8]])],
        uniform: &[u8],
        out_len: usize,
        groups: [u32; 3],
    ) -> Result<(Vec<f32>, Timing)> {
        let n = inputs.len();
        let bindings: Vec<(u32, usize)> = (0..n + 2).map(|i| (i as u32, i)).collect();
        let job = Job { inputs, scratch: &[], uniforms: &[uniform], out_len, exec: &Exec::default() };
        self.run_passes(&job, &[Pass { pipeline, bindings: &bindings, groups }])
    }

    /// Runs `passes` in order over `job`'s buffers (the card keeps the scratch buffers
    /// between passes) and returns the output, its parts timed apart.
    pub(crate) fn run_passes(&self, job: &Job, passes: &[Pass]) -> Result<(Vec<f32>, Timing)> {
        let run = self.submit_passes(job, passes, true)?;
        self.collect(run)
    }

    /// Uploads `job`'s inputs and submits `passes` and the output's copy for reading back;
    /// `timed`: waits for the upload and for the kernels, timing each.
    pub(crate) fn submit_passes(&self, job: &Job, passes: &[Pass], timed: bool) -> Result<InFlight> {
        let mut timing = Timing::default();
        let out_bytes = (job.out_len * 4) as u64;
        let input_bytes = |parts: &[&[u8]]| parts.iter().map(|p| p.len() as u64).sum::<u64>();
        for (what, parts) in job.inputs {
            self.check_size(what, input_bytes(parts))?;
        }
        for (what, bytes) in job.scratch {
            self.check_size(what, *bytes)?;
        }
        self.check_size("the output", out_bytes)?;
        let dev = &self.device;
        let storage = |what: &str, bytes: u64, usage: wgpu::BufferUsages| {
            dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some(what),
                size: bytes.max(4),
                usage: wgpu::BufferUsages::STORAGE | usage,
                mapped_at_creation: false,
            })
        };
        let t = Instant::now();
        let mut buffers = Vec::with_capacity(job.inputs.len() + job.scratch.len() + 1 + job.uniforms.len());
        for (what, parts) in job.inputs {
            let bytes = input_bytes(parts);
            let b = storage(what, bytes, wgpu::BufferUsages::COPY_DST);
            if let Some(size) = wgpu::BufferSize::new(bytes) {
                let mut staging = self.queue.write_buffer_with(&b, 0, size).ok_or_else(|| {
                    GpuError::Device(format!("no staging memory for {what} ({bytes} bytes)"))
                })?;
                copy_parts(&mut staging, parts, job.exec)?;
            }
            buffers.push(b);
        }
        if timed {
            self.queue.submit([]);
            self.wait()?;
        }
        timing.upload = t.elapsed().as_secs_f64();
        buffers.extend(
            job.scratch.iter().map(|(what, bytes)| storage(what, *bytes, wgpu::BufferUsages::empty())),
        );
        buffers.push(storage("output", out_bytes, wgpu::BufferUsages::COPY_SRC));
        buffers.extend(job.uniforms.iter().map(|u| {
            dev.create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: u,
                usage: wgpu::BufferUsages::UNIFORM,
            })
        }));
        let output = &buffers[job.inputs.len() + job.scratch.len()];
        let mut readback = ReadBack::new(dev, "read back", out_bytes);
        let binds: Vec<wgpu::BindGroup> = passes
            .iter()
            .map(|pass| {
                let entries: Vec<wgpu::BindGroupEntry> = pass
                    .bindings
                    .iter()
                    .map(|&(binding, b)| wgpu::BindGroupEntry {
                        binding,
                        resource: buffers[b].as_entire_binding(),
                    })
                    .collect();
                dev.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: None,
                    layout: &pass.pipeline.get_bind_group_layout(0),
                    entries: &entries,
                })
            })
            .collect();
        let queries = self.timestamps.then(|| {
            dev.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("pass timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: 2 * passes.len() as u32,
            })
        });
        let t = Instant::now();
        let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("kernel") });
        for (i, (pass, bind)) in passes.iter().zip(&binds).enumerate() {
            let timestamp_writes = queries.as_ref().map(|q| wgpu::ComputePassTimestampWrites {
                query_set: q,
                beginning_of_pass_write_index: Some(2 * i as u32),
                end_of_pass_write_index: Some(2 * i as u32 + 1),
            });
            // One compute pass each: wgpu orders a pass's writes before the next pass's reads.
            let mut cp =
                enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes });
            cp.set_pipeline(pass.pipeline);
            cp.set_bind_group(0, bind, &[]);
            cp.dispatch_workgroups(pass.groups[0], pass.groups[1], pass.groups[2]);
        }
        if timed {
            self.queue.submit([enc.finish()]);
            self.wait()?;
            timing.kernel = t.elapsed().as_secs_f64();
            enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("read back") });
        }
        enc.copy_buffer_to_buffer(output, 0, &readback.buffer, 0, out_bytes);
        let mut stamps = queries.map(|q| {
            let bytes = 16 * passes.len() as u64;
            let resolved = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps"),
                size: bytes,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            });
            let readback = ReadBack::new(dev, "timestamps read back", bytes);
            enc.resolve_query_set(&q, 0..2 * passes.len() as u32, &resolved, 0);
            enc.copy_buffer_to_buffer(&resolved, 0, &readback.buffer, 0, bytes);
            Stamps { readback, passes: passes.len() as u32 }
        });
        let index = self.queue.submit([enc.finish()]);
        readback.map();
        if let Some(s) = stamps.as_mut() {
            s.readback.map();
        }
        let card_bytes = job.inputs.iter().map(|(_, parts)| input_bytes(parts)).sum::<u64>()
            + job.scratch.iter().map(|(_, bytes)| bytes).sum::<u64>()
            + out_bytes;
        Ok(InFlight { readback, index, timing, timed, stamps, card_bytes })
    }

    /// Waits for a submitted run and reads its output back.
    pub(crate) fn collect(&self, run: InFlight) -> Result<(Vec<f32>, Timing)> {
        let mut timing = run.timing;
        let t = Instant::now();
        self.device
            .poll(wgpu::PollType::Wait { submission_index: Some(run.index), timeout: None })
            .map_err(|e| GpuError::Device(e.to_string()))?;
        let waited = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let out = run.readback.take::<f32>("the output")?;
        if run.timed {
            timing.readback = waited + t.elapsed().as_secs_f64();
        } else {
            timing.kernel = waited;
            timing.readback = t.elapsed().as_secs_f64();
        }
        timing.on_card = run.stamps.map(|s| self.pass_seconds(s)).transpose()?;
        Ok((out, timing))
    }

    /// The seconds between each pass's two timestamps, summed.
    fn pass_seconds(&self, stamps: Stamps) -> Result<f64> {
        let ticks = stamps.readback.take::<u64>("the timestamps")?;
        let ns_per_tick = f64::from(self.queue.get_timestamp_period());
        let ticks: u64 =
            (0..stamps.passes as usize).map(|i| ticks[2 * i + 1].saturating_sub(ticks[2 * i])).sum();
        Ok(ticks as f64 * ns_per_tick * 1e-9)
    }

    /// Waits for everything submitted; a lost device is an error.
    pub(crate) fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Device(e.to_string()))
    }
}
