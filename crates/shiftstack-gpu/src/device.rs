//! Finding an adapter and opening a device on it.

use std::sync::{Arc, Mutex};

use crate::{GpuError, Result};

/// What kind of adapter a device runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterKind {
    /// A graphics card (discrete, integrated or virtual).
    Hardware,
    /// A driver that runs on the CPU (Mesa's lavapipe, SwiftShader, WARP).
    Software,
}

/// The adapter a [`Gpu`] runs on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GpuInfo {
    pub name: String,
    pub backend: String,
    pub driver: String,
    pub kind: AdapterKind,
}

impl GpuInfo {
    fn of(info: &wgpu::AdapterInfo) -> Self {
        let kind = if info.device_type == wgpu::DeviceType::Cpu {
            AdapterKind::Software
        } else {
            AdapterKind::Hardware
        };
        Self {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend).to_lowercase(),
            driver: format!("{} {}", info.driver, info.driver_info).trim().to_string(),
            kind,
        }
    }
}

fn instance() -> wgpu::Instance {
    // WGPU_BACKEND (vulkan, metal, dx12, gl) narrows the backends, as wgpu documents.
    wgpu::Instance::new(&wgpu::InstanceDescriptor::from_env_or_default())
}

/// Every adapter wgpu sees, best first (hardware before software).
pub fn adapters() -> Vec<GpuInfo> {
    let mut found: Vec<(u8, GpuInfo)> =
        instance().enumerate_adapters(wgpu::Backends::all()).iter().map(|a| rank(&a.get_info())).collect();
    found.sort_by_key(|(r, _)| *r);
    found.into_iter().map(|(_, i)| i).collect()
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, GpuInfo) {
    let r = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    };
    (r, GpuInfo::of(info))
}

/// The core's plane layout of mode adaptive and of the paper's modes, as the shaders name it:
/// they read the planes the core prepares, so their indices come from the core.
const ADAPTIVE_LAYOUT: [(&str, usize); 8] = {
    use shiftstack_core::adaptive as a;
    [
        ("MAX_PATCH", a::MAX_SMALL_RADIUS),
        ("PLANES", a::PLANES),
        ("E", a::PLANE_E),
        ("VE", a::PLANE_VE),
        ("FEAT", a::PLANE_FEAT),
        ("FV", a::PLANE_FV),
        ("INV", a::PLANE_INV),
        ("SUMS", a::SUM_PLANES),
    ]
};
const CHOICE_LAYOUT: [(&str, usize); 6] = {
    use shiftstack_core::adaptive as a;
    [
        ("PLANES", a::PLANES),
        ("MU", a::PLANE_MU),
        ("V", a::PLANE_V),
        ("S", a::PLANE_S),
        ("SUMS", a::SUM_PLANES),
        ("CANDIDATES", a::CANDIDATES),
    ]
};
const PAPER_LAYOUT: [(&str, usize); 1] = [("TILED_RADIUS", crate::paper::TILED_RADIUS)];

/// `source` with a WGSL constant for each (name, value) before it.
fn with_layout(layout: &[(&str, usize)], source: &str) -> String {
    let consts: String = layout.iter().map(|(n, v)| format!("const {n}: u32 = {v}u;\n")).collect();
    consts + source
}

/// A device and queue on one adapter, with the kernels compiled.
pub struct Gpu {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) limits: wgpu::Limits,
    pub(crate) sums: wgpu::ComputePipeline,
    /// Mode adaptive's choice: each region pixel's candidate scores, then each output
    /// pixel's pick.
    pub(crate) scores: wgpu::ComputePipeline,
    pub(crate) pick: wgpu::ComputePipeline,
    pub(crate) paper: wgpu::ComputePipeline,
    /// The paper's filter in 8 x 8 blocks, for radii up to [`crate::paper::TILED_RADIUS`].
    pub(crate) paper_tiled: wgpu::ComputePipeline,
    /// The paper's modes' means over the filtered frames, on the card.
    pub(crate) paper_mean: wgpu::ComputePipeline,
    /// Mode shift's features from the strip's rows of every frame.
    pub(crate) paper_prepare: wgpu::ComputePipeline,
    info: GpuInfo,
    /// Rows per band where set (tests), else from the band's bytes.
    pub(crate) band_rows: Option<usize>,
    /// Whether the device writes timestamps around compute passes.
    pub(crate) timestamps: bool,
    /// Why the device was lost, or an error no scope caught (wgpu would panic otherwise).
    trouble: Arc<Mutex<Option<String>>>,
}

impl Gpu {
    /// Opens the best adapter: a graphics card, or with `allow_software` a driver that
    /// runs on the CPU where no card is found (what the tests use).
    pub fn new(allow_software: bool) -> Result<Self> {
        let inst = instance();
        let mut all: Vec<(u8, wgpu::Adapter)> = inst
            .enumerate_adapters(wgpu::Backends::all())
            .into_iter()
            .map(|a| (rank(&a.get_info()).0, a))
            .collect();
        all.sort_by_key(|(r, _)| *r);
        let seen: Vec<String> = all.iter().map(|(_, a)| a.get_info().name).collect();
        let adapter = all
            .into_iter()
            .map(|(_, a)| a)
            .find(|a| allow_software || a.get_info().device_type != wgpu::DeviceType::Cpu)
            .ok_or_else(|| {
                GpuError::NoAdapter(if seen.is_empty() {
                    "wgpu finds none (no Vulkan, Metal or DirectX 12 driver)".to_string()
                } else {
                    format!("only software adapters ({}), which were not allowed", seen.join(", "))
                })
            })?;
        let info = GpuInfo::of(&adapter.get_info());
        let limits = adapter.limits();
        // The card's own clock for the kernels where it has one (not a requirement).
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("shiftstack"),
            required_features: if timestamps {
                wgpu::Features::TIMESTAMP_QUERY
            } else {
                wgpu::Features::empty()
            },
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|e| GpuError::Device(format!("{}: {e}", info.name)))?;
        // Validation errors come back here, not through wgpu's default handler (a panic).
        device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = |name: &str, source: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            })
        };
        let pipeline = |module: &wgpu::ShaderModule, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        let sums_module = module(
            "adaptive_sums",
            &with_layout(&ADAPTIVE_LAYOUT, include_str!("shaders/adaptive_sums.wgsl")),
        );
        let choose_module = module(
            "adaptive_choose",
            &with_layout(&CHOICE_LAYOUT, include_str!("shaders/adaptive_choose.wgsl")),
        );
        // A float constant the layout's integers cannot carry (`{:e}` gives a literal that
        // round-trips).
        let color_max = format!("const COLOR_MAX: f32 = {:e};\n", shiftstack_core::COLOR_MAX);
        let paper_module =
            module("paper", &(color_max + &with_layout(&PAPER_LAYOUT, include_str!("shaders/paper.wgsl"))));
        let sums = pipeline(&sums_module, "main");
        let scores = pipeline(&choose_module, "scores_main");
        let pick = pipeline(&choose_module, "pick_main");
        let paper = pipeline(&paper_module, "main");
        let paper_tiled = pipeline(&paper_module, "tiled_main");
        let paper_mean = pipeline(&paper_module, "mean_main");
        let paper_prepare = pipeline(&paper_module, "prepare_main");
        if let Some(e) = pollster::block_on(device.pop_error_scope()) {
            return Err(GpuError::Device(format!("{}: the kernels do not compile: {e}", info.name)));
        }
        let trouble = Arc::new(Mutex::new(None));
        let (lost, uncaught) = (Arc::clone(&trouble), Arc::clone(&trouble));
        device.set_device_lost_callback(move |reason, msg| {
            *lost.lock().unwrap_or_else(|e| e.into_inner()) =
                Some(format!("device lost ({reason:?}): {msg}"));
        });
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            uncaught.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert_with(|| e.to_string());
        }));
        Ok(Self {
            device,
            queue,
            limits,
            sums,
            scores,
            pick,
            paper,
            paper_tiled,
            paper_mean,
            paper_prepare,
            info,
            band_rows: None,
            timestamps,
            trouble,
        })
    }

    pub fn info(&self) -> &GpuInfo {
        &self.info
    }

    /// Whether the kernels are timed by the card's own clock too ([`crate::Timing::on_card`]).
    pub fn has_timestamps(&self) -> bool {
        self.timestamps
    }

    /// Keeps every buffer at or below `bytes` (a share of a card other work uses too):
    /// a strip that needs more is refused with [`GpuError::TooLarge`]. A cap only lowers
    /// the limits the device was opened with.
    pub fn cap_buffers(&mut self, bytes: u64) {
        self.limits.max_buffer_size = self.limits.max_buffer_size.min(bytes);
        let binding = u64::from(self.limits.max_storage_buffer_binding_size).min(bytes);
        self.limits.max_storage_buffer_binding_size = binding as u32;
    }

    /// Cuts output rows into bands of `rows` rows (None: about
    /// [`crate::BAND_BYTES`] each); results are the same for any band height.
    pub fn set_band_rows(&mut self, rows: Option<usize>) {
        self.band_rows = rows;
    }

    /// Runs `work` with out-of-memory and validation errors caught, and fails where the
    /// device was lost meanwhile.
    pub(crate) fn guarded<T>(&self, work: impl FnOnce() -> Result<T>) -> Result<T> {
        self.check()?;
        self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let out = work();
        let oom = pollster::block_on(self.device.pop_error_scope());
        let invalid = pollster::block_on(self.device.pop_error_scope());
        if let Some(e) = oom {
            return Err(GpuError::OutOfMemory(format!("{}: {e}", self.info.name)));
        }
        if let Some(e) = invalid {
            return Err(GpuError::Device(format!("{}: {e}", self.info.name)));
        }
        self.check()?;
        out
    }

    fn check(&self) -> Result<()> {
        match self.trouble.lock().unwrap_or_else(|e| e.into_inner()).as_ref() {
            Some(why) => Err(GpuError::Device(format!("{}: {why}", self.info.name))),
            None => Ok(()),
        }
    }
}
