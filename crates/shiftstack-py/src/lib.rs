//! Python bindings of shiftstack-core, imported as `shiftstack._core`.
//!
//! Each function converts its arguments, runs the core with the GIL released, and converts
//! the result; validation messages come from the core's typed errors as `ValueError`.
//! The public, documented API is the pure-Python package `shiftstack`.

use numpy::{
    IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray2, PyReadonlyArray3, PyReadonlyArray4,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use shiftstack_core as core;
use shiftstack_gpu as gpu;
use std::sync::{Arc, Mutex, OnceLock};

/// Progress() -> a counter of filtered rows that another thread can read while
/// `denoise(..., progress=p)` runs with the GIL released.
#[pyclass(frozen)]
struct Progress(Arc<core::Progress>);

#[pymethods]
impl Progress {
    #[new]
    fn new() -> Self {
        Self(Arc::new(core::Progress::default()))
    }

    /// Rows filtered so far.
    #[getter]
    fn done(&self) -> usize {
        self.0.done()
    }

    /// Rows of the running job (0 before it starts).
    #[getter]
    fn total(&self) -> usize {
        self.0.total()
    }
}

fn value_error(e: core::Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

fn slice<'a, T: numpy::Element, D: numpy::ndarray::Dimension>(
    name: &str,
    a: &'a numpy::PyReadonlyArray<'_, T, D>,
) -> PyResult<&'a [T]> {
    a.as_slice().map_err(|_| PyValueError::new_err(format!("{name} must be a C-contiguous array")))
}

fn offsets_2d<'py>(py: Python<'py>, offsets: Vec<[f64; 2]>) -> PyResult<Bound<'py, numpy::PyArray2<f64>>> {
    let k = offsets.len();
    let flat: Vec<f64> = offsets.into_iter().flatten().collect();
    PyArray1::from_vec(py, flat).reshape([k, 2])
}

/// hammersley(k) -> float64 array (k, 2): centred Hammersley offsets in pixels, (x, y).
#[pyfunction]
fn hammersley(py: Python<'_>, k: usize) -> PyResult<Bound<'_, numpy::PyArray2<f64>>> {
    offsets_2d(py, core::offsets::hammersley(k).map_err(value_error)?)
}

/// sobol_offsets(seed, points, width, height, first_row=0, rows=None) -> float32 array
/// (K, rows, width, 2): per-pixel offsets, frame k's being point `points[k]` of each pixel's
/// Owen-scrambled Sobol sequence of `seed`, for image rows first_row..first_row + rows.
#[pyfunction]
#[pyo3(signature = (seed, points, width, height, first_row = 0, rows = None))]
fn sobol_offsets(
    py: Python<'_>,
    seed: u32,
    points: Vec<u32>,
    width: usize,
    height: usize,
    first_row: usize,
    rows: Option<usize>,
) -> PyResult<Bound<'_, numpy::PyArray4<f32>>> {
    let rows = rows.unwrap_or(height.saturating_sub(first_row));
    if width == 0 || width > core::MAX_SIDE || height > core::MAX_SIDE || first_row + rows > height {
        return Err(PyValueError::new_err(format!(
            "rows {first_row}..{} of a {width}x{height} image are not an image's rows",
            first_row + rows
        )));
    }
    let k = points.len();
    let flat = py.detach(|| {
        let mut flat = Vec::with_capacity(k * rows * width * 2);
        for &i in &points {
            for y in first_row..first_row + rows {
                for x in 0..width {
                    flat.extend(core::offsets::sobol_offset(seed, i, x as u32, y as u32));
                }
            }
        }
        flat
    });
    PyArray1::from_vec(py, flat).reshape([k, rows, width, 2])
}

/// none_offsets(k) -> float64 array (k, 2) of zeros.
#[pyfunction]
fn none_offsets(py: Python<'_>, k: usize) -> PyResult<Bound<'_, numpy::PyArray2<f64>>> {
    offsets_2d(py, core::offsets::none(k).map_err(value_error)?)
}

fn tonemap_of(name: &str, exposure: f32) -> PyResult<core::Tonemap> {
    let op = core::Operator::parse(name).map_err(value_error)?;
    core::Tonemap::new(op, exposure).map_err(value_error)
}

/// tonemap(image (H, W, 3) float32, operator, exposure) -> float32 (H, W, 3) in [0, 1].
#[pyfunction]
#[pyo3(signature = (image, operator = "srgb", exposure = 1.0))]
fn tonemap<'py>(
    py: Python<'py>,
    image: PyReadonlyArray3<'py, f32>,
    operator: &str,
    exposure: f32,
) -> PyResult<Bound<'py, numpy::PyArray3<f32>>> {
    let t = tonemap_of(operator, exposure)?;
    let shape = image.shape().to_vec();
    let data = slice("image", &image)?;
    let out = py.detach(|| t.image(data));
    PyArray1::from_vec(py, out).reshape([shape[0], shape[1], shape[2]])
}

struct Dims {
    k: usize,
    h: usize,
    w: usize,
}

fn dims_of(color: &PyReadonlyArray4<'_, f32>) -> PyResult<Dims> {
    let s = color.shape();
    if s[3] != 3 {
        return Err(PyValueError::new_err(format!("color must have shape (K, H, W, 3), got {s:?}")));
    }
    Ok(Dims { k: s[0], h: s[1], w: s[2] })
}

fn offsets_f32(offsets: &PyReadonlyArray2<'_, f64>, k: usize) -> PyResult<Vec<[f32; 2]>> {
    let s = offsets.shape();
    if s != [k, 2] {
        return Err(PyValueError::new_err(format!("offsets must have shape (K, 2) = ({k}, 2), got {s:?}")));
    }
    let a = offsets.as_array();
    Ok((0..k).map(|i| [a[[i, 0]] as f32, a[[i, 1]] as f32]).collect())
}

/// average(color (K, H, W, 3) float32, crops=None, first_row=0, image_height=None) ->
/// (float32 (H, W, 3), nonfinite count). `crops`: per frame its window [x0, y0, x1, y1] of
/// the image; the arrays hold image rows first_row.. of an image of image_height rows.
#[pyfunction]
#[pyo3(signature = (color, *, crops = None, first_row = 0, image_height = None))]
fn average<'py>(
    py: Python<'py>,
    color: PyReadonlyArray4<'py, f32>,
    crops: Option<Vec<[u32; 4]>>,
    first_row: usize,
    image_height: Option<usize>,
) -> PyResult<(Bound<'py, numpy::PyArray3<f32>>, usize)> {
    let d = dims_of(&color)?;
    let c = slice("color", &color)?;
    let depth = vec![0.0_f32; d.k * d.h * d.w];
    let offsets = vec![[0.0_f32; 2]; d.k];
    let (img, bad) = py
        .detach(|| {
            let stack = core::StackView::new(d.k, d.h, d.w, c, c, c, &depth, &offsets)?
                .strip_of(first_row, image_height.unwrap_or(first_row + d.h))?;
            let stack = match &crops {
                Some(cr) => stack.with_crops(cr)?,
                None => stack,
            };
            Ok::<_, core::Error>(core::average(&stack))
        })
        .map_err(value_error)?;
    Ok((PyArray1::from_vec(py, img).reshape([d.h, d.w, 3])?, bad))
}

/// denoise(color, albedo, normal, depth, offsets, **params) -> dict.
///
/// Arrays must be C-contiguous float32, (K, H, W, 3) and (K, H, W), offsets float64 (K, 2).
/// `sobol = (seed, points)`: per-pixel offsets (see `sobol_offsets`) in place of `offsets`.
/// The dict has `frames` (or None), `hdr`, `ldr`, `nonfinite`, `nonfinite_aux`, `depth_scale`.
/// `keep_frames=False`: `frames` is None in mode shift too, and the K filtered frames are
/// never held (the images are the same bits). `crops`: per frame its window [x0, y0, x1, y1]
/// of the image (modes adaptive and noshift; every pixel must be covered).
///
/// Out of core: with `strip = (first_row, image_height, out_start, out_end, depth_scale)` the
/// arrays hold rows first_row.. of an image of image_height rows, and only image rows
/// out_start..out_end are filtered (the arrays must hold them and `radius` rows around them);
/// depth_scale is the whole stack's (see `depth_max`).
#[pyfunction]
#[pyo3(signature = (color, albedo, normal, depth, offsets, *, mode, radius, sigma, k_tex, k_col,
    z_max, n_max, k_s, tonemap, exposure, color_space, search_radius, threads = 0,
    progress = None, kernel = "auto", strip = None, keep_frames = true, sobol = None, gpu = None,
    crops = None))]
#[allow(clippy::too_many_arguments)]
fn denoise<'py>(
    py: Python<'py>,
    color: PyReadonlyArray4<'py, f32>,
    albedo: PyReadonlyArray4<'py, f32>,
    normal: PyReadonlyArray4<'py, f32>,
    depth: PyReadonlyArray3<'py, f32>,
    offsets: PyReadonlyArray2<'py, f64>,
    mode: &str,
    radius: usize,
    sigma: Option<f32>,
    k_tex: f32,
    k_col: f32,
    z_max: f32,
    n_max: f32,
    k_s: f32,
    tonemap: &str,
    exposure: f32,
    color_space: &str,
    search_radius: usize,
    threads: usize,
    progress: Option<PyRef<'py, Progress>>,
    kernel: &str,
    strip: Option<(usize, usize, usize, usize, f32)>,
    keep_frames: bool,
    sobol: Option<(u32, Vec<u32>)>,
    gpu: Option<bool>,
    crops: Option<Vec<[u32; 4]>>,
) -> PyResult<Bound<'py, PyDict>> {
    let card = match gpu {
        Some(allow_software) => Some(open_gpu(py, allow_software)?),
        None => None,
    };
    let path = core::KernelPath::parse(kernel).ok_or_else(|| {
        PyValueError::new_err(format!(
            "unknown kernel {kernel:?}; expected \"auto\", \"reference\", \"baseline\", \"avx2\" or \"avx512\""
        ))
    })?;
    let mode = core::Mode::parse(mode).map_err(value_error)?;
    let params = core::FilterParams {
        radius,
        sigma,
        k_tex,
        k_col,
        z_max,
        n_max,
        k_s,
        color_space: core::ColorSpace::parse(color_space).map_err(value_error)?,
        tonemap: tonemap_of(tonemap, exposure)?,
        adaptive: core::AdaptiveParams { search_radius, ..Default::default() },
    };
    let d = dims_of(&color)?;
    let offs = offsets_f32(&offsets, d.k)?;
    let (c, a, n, z) = (
        slice("color", &color)?,
        slice("albedo", &albedo)?,
        slice("normal", &normal)?,
        slice("depth", &depth)?,
    );
    let exec = core::Exec { threads, progress: progress.map(|p| p.0.clone()), kernel: Some(path) };
    let frames = if keep_frames { core::Frames::Keep } else { core::Frames::Drop };
    let (result, gpu_steps) = py
        .detach(|| {
            let stack = core::StackView::new(d.k, d.h, d.w, c, a, n, z, &offs)?;
            let stack = match &sobol {
                Some((seed, points)) => stack.with_sobol(*seed, points)?,
                None => stack,
            };
            let (stack, scale, rows) = match strip {
                None => {
                    let rows = stack.rows();
                    (stack, None, rows)
                }
                Some((first, image_h, y0, y1, scale)) => {
                    if y0 >= y1 {
                        return Err(core::Error::Dimension(format!("empty output rows {y0}..{y1}")).into());
                    }
                    (stack.strip_of(first, image_h)?, Some(scale), y0..y1)
                }
            };
            let stack = match &crops {
                Some(c) => stack.with_crops(c)?,
                None => stack,
            };
            core::refuse_crops(&stack, mode)?;
            match (&card, scale) {
                (None, None) => Ok((core::denoise_with(&stack, mode, &params, &exec, frames)?, None)),
                (None, Some(scale)) => {
                    Ok((core::denoise_rows(&stack, mode, &params, scale, rows, &exec, frames)?, None))
                }
                (Some(g), scale) if mode != core::Mode::Adaptive => {
                    let scale = scale.unwrap_or_else(|| core::depth_scale(stack.depth));
                    let keep = frames == core::Frames::Keep;
                    let r = gpu::denoise_paper_rows(g, &stack, mode, &params, scale, rows, keep, &exec)?;
                    let out = core::Denoised {
                        frames: r.frames,
                        hdr: r.hdr,
                        ldr: r.ldr,
                        nonfinite: r.nonfinite,
                        nonfinite_aux: r.nonfinite_aux,
                        depth_scale: scale,
                        choice: None,
                    };
                    Ok((out, Some(r.steps)))
                }
                (Some(g), scale) => {
                    let scale = scale.unwrap_or_else(|| core::depth_scale(stack.depth));
                    let (a, steps) = gpu::denoise_adaptive_rows(g, &stack, &params, scale, rows, &exec)?;
                    let out = core::Denoised {
                        frames: None,
                        hdr: a.hdr,
                        ldr: a.ldr,
                        nonfinite: a.nonfinite,
                        nonfinite_aux: a.nonfinite_aux,
                        depth_scale: scale,
                        choice: Some(a.choice),
                    };
                    Ok((out, Some(steps)))
                }
            }
        })
        .map_err(|e: gpu::GpuError| match e {
            gpu::GpuError::Core(e) => value_error(e),
            other => gpu_error(other),
        })?;
    let rows = strip.map_or(d.h, |s| s.3 - s.2);
    let out = PyDict::new(py);
    let frames = match result.frames {
        Some(f) => Some(PyArray1::from_vec(py, f).reshape([d.k, rows, d.w, 3])?),
        None => None,
    };
    out.set_item("frames", frames)?;
    out.set_item("hdr", result.hdr.into_pyarray(py).reshape([rows, d.w, 3])?)?;
    out.set_item("ldr", result.ldr.into_pyarray(py).reshape([rows, d.w, 3])?)?;
    out.set_item("nonfinite", result.nonfinite)?;
    out.set_item("nonfinite_aux", result.nonfinite_aux)?;
    out.set_item("depth_scale", result.depth_scale)?;
    let choice = match result.choice {
        Some(c) => Some(PyArray1::from_vec(py, c).reshape([rows, d.w])?),
        None => None,
    };
    out.set_item("choice", choice)?;
    out.set_item("kernel", exec.kernel_path().name())?;
    out.set_item("device", card.as_ref().map_or_else(|| "cpu".to_string(), |g| describe(g.info())))?;
    if let Some(st) = gpu_steps {
        let t = PyDict::new(py);
        t.set_item("prepare", st.prepare)?;
        t.set_item("upload", st.card.upload)?;
        t.set_item("kernel", st.card.kernel)?;
        t.set_item("readback", st.card.readback)?;
        t.set_item("finish", st.finish)?;
        out.set_item("gpu_seconds", t)?;
        out.set_item("gpu_bands", st.bands)?;
        out.set_item("gpu_on_card", st.card.on_card)?;
        out.set_item("gpu_card_bytes", st.card_bytes)?;
    }
    Ok(out)
}

/// halo(mode, radius, search_radius) -> rows either side of an output row that the mode
/// reads (what an out-of-core strip must hold around its rows).
#[pyfunction]
fn halo(mode: &str, radius: usize, search_radius: usize) -> PyResult<usize> {
    let mode = core::Mode::parse(mode).map_err(value_error)?;
    let params = core::FilterParams {
        radius,
        adaptive: core::AdaptiveParams { search_radius, ..Default::default() },
        ..Default::default()
    };
    Ok(params.halo(mode))
}

/// The shortest decimal that rounds to `v`, as f64: Python then shows 0.002, not
/// 0.0020000000949949026, and passing it back rounds to the same f32.
fn decimal(v: f32) -> f64 {
    v.to_string().parse().unwrap_or(f64::from(v))
}

/// defaults() -> dict: the default of every filter parameter, as the core defines them
/// (`sigma` None: (2 * radius + 1) / 4), and the choices of every named one.
#[pyfunction]
fn defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let p = core::FilterParams::default();
    let d = PyDict::new(py);
    d.set_item("mode", core::Mode::default().name())?;
    d.set_item("radius", p.radius)?;
    d.set_item("sigma", p.sigma.map(decimal))?;
    d.set_item("k_tex", decimal(p.k_tex))?;
    d.set_item("k_col", decimal(p.k_col))?;
    d.set_item("z_max", decimal(p.z_max))?;
    d.set_item("n_max", decimal(p.n_max))?;
    d.set_item("k_s", decimal(p.k_s))?;
    d.set_item("tonemap", p.tonemap.operator.name())?;
    d.set_item("exposure", decimal(p.tonemap.exposure))?;
    d.set_item("color_space", p.color_space.name())?;
    d.set_item("search_radius", p.adaptive.search_radius)?;
    Ok(d)
}

/// choices() -> dict: the accepted names of `mode`, `tonemap` and `color_space`.
#[pyfunction]
fn choices(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("mode", core::Mode::ALL.map(core::Mode::name).to_vec())?;
    d.set_item("tonemap", core::Operator::ALL.map(core::Operator::name).to_vec())?;
    d.set_item("color_space", core::ColorSpace::ALL.map(core::ColorSpace::name).to_vec())?;
    Ok(d)
}

/// depth_max(depth float32 array) -> the largest finite, positive value, 0.0 where none:
/// the stack-wide depth normalisation is max(depth_max of every frame), or 1 where all are 0.
#[pyfunction]
fn depth_max(py: Python<'_>, depth: numpy::PyReadonlyArrayDyn<'_, f32>) -> PyResult<f32> {
    let z = slice("depth", &depth)?;
    Ok(py.detach(|| core::depth_max(z)))
}

/// strips(height, tile_rows, radius) -> [((out_start, out_end), (in_start, in_end)), ...]:
/// the row strips of out-of-core filtering; tile_rows is rounded up to whole bands.
type RowPair = ((usize, usize), (usize, usize));

#[pyfunction]
fn strips(height: usize, tile_rows: usize, radius: usize) -> PyResult<Vec<RowPair>> {
    let s = core::strips(height, tile_rows, radius).map_err(value_error)?;
    Ok(s.into_iter().map(|t| ((t.output.start, t.output.end), (t.input.start, t.input.end))).collect())
}

/// clock_hz(iterations=200_000, rounds=5) -> the clock rate this core runs at, in Hz, from a
/// timed chain of 64 x `iterations` dependent integer instructions (multiplies on x86-64,
/// additions on aarch64; best of `rounds`), or None where it cannot be measured (other
/// architectures).
#[pyfunction]
#[pyo3(signature = (iterations = 200_000, rounds = 5))]
fn clock_hz(py: Python<'_>, iterations: u64, rounds: usize) -> Option<f64> {
    py.detach(|| core::measured_clock_hz(iterations, rounds))
}

/// kernels() -> list of the weight-loop implementations this CPU runs, slowest first, and
/// the one "auto" picks: (["reference", "baseline", ...], "avx512").
#[pyfunction]
fn kernels() -> (Vec<&'static str>, &'static str) {
    let mut names = vec!["reference"];
    names.extend(core::Isa::available().into_iter().map(|i| i.name()));
    (names, core::Isa::best().name())
}

/// A GPU failure (no adapter, a lost device, a buffer over the card's limit):
/// `shiftstack.errors.DeviceError` on the Python side, which the CLI reports with exit 2.
fn gpu_error(e: gpu::GpuError) -> PyErr {
    pyo3::exceptions::PyRuntimeError::new_err(format!("GPU: {e}"))
}

fn describe(i: &gpu::GpuInfo) -> String {
    let kind = match i.kind {
        gpu::AdapterKind::Hardware => "",
        gpu::AdapterKind::Software => ", software",
    };
    format!("gpu: {} ({}{kind})", i.name, i.backend)
}

/// The process's device on the best adapter (hardware only, or software allowed), opened
/// once: compiling the kernels takes a while.
fn open_gpu(py: Python<'_>, allow_software: bool) -> PyResult<Arc<gpu::Gpu>> {
    type Slot = Option<Result<Arc<gpu::Gpu>, String>>;
    static GPUS: OnceLock<Mutex<[Slot; 2]>> = OnceLock::new();
    let slots = GPUS.get_or_init(|| Mutex::new([None, None]));
    let mut slots = slots.lock().unwrap_or_else(|e| e.into_inner());
    let slot = &mut slots[usize::from(allow_software)];
    if slot.is_none() {
        *slot = Some(py.detach(|| gpu::Gpu::new(allow_software)).map(Arc::new).map_err(|e| e.to_string()));
    }
    match slot.as_ref() {
        Some(Ok(g)) => Ok(Arc::clone(g)),
        Some(Err(e)) => Err(pyo3::exceptions::PyRuntimeError::new_err(format!("GPU: {e}"))),
        None => unreachable!("the slot was just filled"),
    }
}

/// gpu_device(allow_software) -> str: opens (once per process) the device `denoise(...,
/// gpu=allow_software)` runs on and describes it; RuntimeError where there is none.
#[pyfunction]
fn gpu_device(py: Python<'_>, allow_software: bool) -> PyResult<String> {
    Ok(describe(open_gpu(py, allow_software)?.info()))
}

/// gpu_adapters() -> list of (name, backend, kind): every adapter wgpu sees, best first.
#[pyfunction]
fn gpu_adapters(py: Python<'_>) -> Vec<(String, String, String)> {
    py.detach(gpu::adapters)
        .into_iter()
        .map(|a| (a.name, a.backend, format!("{:?}", a.kind).to_lowercase()))
        .collect()
}

type Image3<'py> = Bound<'py, numpy::PyArray3<f32>>;

/// nfor(color_a, color_b, color_var, feature_a, feature_b, feature_var, *, threads=0)
/// -> (float32 (H, W, 3) colour, float32 (H, W, 3) selection): NFOR (Bitterli et al.
/// 2016) of two half buffers, and per pixel and channel the bandwidth its error estimates
/// chose (0: k = 0.5, 1: k = 1) before smoothing. Colour arrays are C-contiguous float32
/// (H, W, 3), feature arrays (H, W, F); the variances are of the full buffer's mean.
#[pyfunction]
#[pyo3(signature = (color_a, color_b, color_var, feature_a, feature_b, feature_var, *, threads = 0))]
#[allow(clippy::too_many_arguments)]
fn nfor<'py>(
    py: Python<'py>,
    color_a: PyReadonlyArray3<'py, f32>,
    color_b: PyReadonlyArray3<'py, f32>,
    color_var: PyReadonlyArray3<'py, f32>,
    feature_a: PyReadonlyArray3<'py, f32>,
    feature_b: PyReadonlyArray3<'py, f32>,
    feature_var: PyReadonlyArray3<'py, f32>,
    threads: usize,
) -> PyResult<(Image3<'py>, Image3<'py>)> {
    let shape = color_a.shape();
    let (h, w) = (shape[0], shape[1]);
    let features = feature_a.shape()[2];
    for (name, a) in [("color_b", &color_b), ("color_var", &color_var)] {
        if a.shape() != shape {
            return Err(PyValueError::new_err(format!(
                "{name} has shape {:?}, color_a {:?}",
                a.shape(),
                shape
            )));
        }
    }
    for (name, a) in [("feature_a", &feature_a), ("feature_b", &feature_b), ("feature_var", &feature_var)] {
        if a.shape()[..2] != shape[..2] || a.shape()[2] != features {
            return Err(PyValueError::new_err(format!(
                "{name} has shape {:?}, expected ({h}, {w}, {features})",
                a.shape()
            )));
        }
    }
    let input = core::NforInput {
        width: w,
        height: h,
        color_a: slice("color_a", &color_a)?,
        color_b: slice("color_b", &color_b)?,
        color_var: slice("color_var", &color_var)?,
        features,
        feature_a: slice("feature_a", &feature_a)?,
        feature_b: slice("feature_b", &feature_b)?,
        feature_var: slice("feature_var", &feature_var)?,
    };
    let out = py.detach(|| core::nfor(&input, &core::Exec::with_threads(threads))).map_err(value_error)?;
    Ok((
        PyArray1::from_vec(py, out.color).reshape([h, w, 3])?,
        PyArray1::from_vec(py, out.selection).reshape([h, w, 3])?,
    ))
}

/// ensemble_halo(sigma) -> rows either side of an output row whose members' values mode
/// ensemble's weights read (what an out-of-core strip's members must cover).
#[pyfunction]
fn ensemble_halo(sigma: f32) -> PyResult<usize> {
    let params = core::EnsembleParams { sigma, ..Default::default() };
    params.validate().map_err(value_error)?;
    Ok(core::ensemble_halo(sigma))
}

/// ensemble_defaults() -> dict: mode ensemble's weight-solve parameters and their defaults.
#[pyfunction]
fn ensemble_defaults(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let p = core::EnsembleParams::default();
    let d = PyDict::new(py);
    d.set_item("ensemble_sigma", decimal(p.sigma))?;
    d.set_item("ensemble_ridge", decimal(p.ridge))?;
    d.set_item("max_members", core::MAX_MEMBERS)?;
    d.set_item("min_sigma", decimal(core::MIN_ENSEMBLE_SIGMA))?;
    d.set_item("max_sigma", decimal(core::MAX_ENSEMBLE_SIGMA))?;
    Ok(d)
}

fn image_shape(name: &str, a: &PyReadonlyArray3<'_, f32>, h: usize, w: usize) -> PyResult<()> {
    if a.shape() != [h, w, 3] {
        return Err(PyValueError::new_err(format!(
            "{name} has shape {:?}, expected ({h}, {w}, 3)",
            a.shape()
        )));
    }
    Ok(())
}

/// ensemble(half_a, half_b, whole, average_a, average_b, *, sigma, ridge, threads=0,
/// progress=None) -> (image (H, W, 3),
/// weights (H, W, M)): mode ensemble's weights solved from the members' results on the two
/// halves (M, H, W, 3) against the halves' averages (H, W, 3), and the whole stack's
/// results (M, H, W, 3) blended with them; float32.
#[pyfunction]
#[pyo3(signature = (half_a, half_b, whole, average_a, average_b, *, sigma, ridge, threads = 0,
    progress = None))]
#[allow(clippy::too_many_arguments)]
fn ensemble<'py>(
    py: Python<'py>,
    half_a: PyReadonlyArray4<'py, f32>,
    half_b: PyReadonlyArray4<'py, f32>,
    whole: PyReadonlyArray4<'py, f32>,
    average_a: PyReadonlyArray3<'py, f32>,
    average_b: PyReadonlyArray3<'py, f32>,
    sigma: f32,
    ridge: f32,
    threads: usize,
    progress: Option<PyRef<'py, Progress>>,
) -> PyResult<(Image3<'py>, Image3<'py>)> {
    let shape = whole.shape().to_vec();
    let (n, h, w) = (shape[0], shape[1], shape[2]);
    if shape[3] != 3 {
        return Err(PyValueError::new_err(format!("whole has shape {shape:?}, expected (M, H, W, 3)")));
    }
    for (name, a) in [("half_a", &half_a), ("half_b", &half_b)] {
        if a.shape() != shape.as_slice() {
            return Err(PyValueError::new_err(format!("{name} has shape {:?}, whole {shape:?}", a.shape())));
        }
    }
    for (name, a) in [("average_a", &average_a), ("average_b", &average_b)] {
        image_shape(name, a, h, w)?;
    }
    let input = core::EnsembleInput {
        width: w,
        height: h,
        members: n,
        half_a: slice("half_a", &half_a)?,
        half_b: slice("half_b", &half_b)?,
        whole: slice("whole", &whole)?,
        average_a: slice("average_a", &average_a)?,
        average_b: slice("average_b", &average_b)?,
    };
    let params = core::EnsembleParams { sigma, ridge };
    let exec = core::Exec { threads, progress: progress.map(|p| p.0.clone()), kernel: None };
    let out = py.detach(|| core::ensemble(&input, &params, &exec)).map_err(value_error)?;
    Ok((
        PyArray1::from_vec(py, out.image).reshape([h, w, 3])?,
        PyArray1::from_vec(py, out.weights).reshape([h, w, n])?,
    ))
}

/// ensemble_blend(members (M, H, W, 3), weights (H, W, M)) -> (H, W, 3) float32: each
/// pixel's members (negative values as 0) blended with its weights.
#[pyfunction]
fn ensemble_blend<'py>(
    py: Python<'py>,
    members: PyReadonlyArray4<'py, f32>,
    weights: PyReadonlyArray3<'py, f32>,
) -> PyResult<Image3<'py>> {
    let s = members.shape().to_vec();
    let (n, h, w) = (s[0], s[1], s[2]);
    if s[3] != 3 || weights.shape() != [h, w, n] {
        return Err(PyValueError::new_err(format!(
            "members {s:?} and weights {:?}: expected (M, H, W, 3) and (H, W, M)",
            weights.shape()
        )));
    }
    let (m, wt) = (slice("members", &members)?, slice("weights", &weights)?);
    let out = py.detach(|| core::blend(m, wt, w, h, n)).map_err(value_error)?;
    PyArray1::from_vec(py, out).reshape([h, w, 3])
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Progress>()?;
    m.add_function(wrap_pyfunction!(hammersley, m)?)?;
    m.add_function(wrap_pyfunction!(none_offsets, m)?)?;
    m.add_function(wrap_pyfunction!(sobol_offsets, m)?)?;
    m.add_function(wrap_pyfunction!(tonemap, m)?)?;
    m.add_function(wrap_pyfunction!(average, m)?)?;
    m.add_function(wrap_pyfunction!(denoise, m)?)?;
    m.add_function(wrap_pyfunction!(nfor, m)?)?;
    m.add_function(wrap_pyfunction!(ensemble, m)?)?;
    m.add_function(wrap_pyfunction!(ensemble_blend, m)?)?;
    m.add_function(wrap_pyfunction!(ensemble_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(ensemble_halo, m)?)?;
    m.add_function(wrap_pyfunction!(gpu_device, m)?)?;
    m.add_function(wrap_pyfunction!(gpu_adapters, m)?)?;
    m.add_function(wrap_pyfunction!(kernels, m)?)?;
    m.add_function(wrap_pyfunction!(clock_hz, m)?)?;
    m.add_function(wrap_pyfunction!(depth_max, m)?)?;
    m.add_function(wrap_pyfunction!(strips, m)?)?;
    m.add_function(wrap_pyfunction!(halo, m)?)?;
    m.add_function(wrap_pyfunction!(defaults, m)?)?;
    m.add_function(wrap_pyfunction!(choices, m)?)?;
    m.add("BAND_ROWS", core::BAND_ROWS)?;
    m.add("COLOR_MAX", core::COLOR_MAX)?;
    m.add("WEIGHT_MIN", core::WEIGHT_MIN)?;
    m.add("MAX_RADIUS", core::MAX_RADIUS)?;
    m.add("NFOR_MAX_FEATURES", core::MAX_FEATURES)?;
    m.add("NFOR_HALO", core::NFOR_HALO)?;
    Ok(())
}
