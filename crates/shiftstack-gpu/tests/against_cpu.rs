//! The GPU's kernels against the CPU core's, on synthetic stacks with edges, misses,
//! a firefly and non-finite samples, at K = 1, 4 and 16 and sizes that cut the window at
//! every border, with the shipped parameters and others. Tolerance: window sums within 1e-4 of their size (relative), the same
//! per-pixel candidate on at least 99% of pixels, and the result within 1e-4 (relative,
//! floor 1e-6) wherever the candidate is the same.
//!
//! The tests need an adapter: a graphics card, or Mesa's lavapipe (`make gpu-drivers`).
//! Where wgpu finds none they say so and pass, unless SHIFTSTACK_GPU_TESTS=require (as
//! `make test` sets it once it has installed lavapipe), where they fail.

use shiftstack_core::adaptive;
use shiftstack_core::{denoise, ColorSpace, Exec, FilterParams, Mode, Operator, StackView, Tonemap};
use shiftstack_gpu::{denoise_adaptive, Gpu};

struct Owned {
    k: usize,
    h: usize,
    w: usize,
    color: Vec<f32>,
    albedo: Vec<f32>,
    normal: Vec<f32>,
    depth: Vec<f32>,
    offsets: Vec<[f32; 2]>,
}

impl Owned {
    fn view(&self) -> StackView<'_> {
        StackView::new(
            self.k,
            self.h,
            self.w,
            &self.color,
            &self.albedo,
            &self.normal,
            &self.depth,
            &self.offsets,
        )
        .unwrap()
    }
}

fn rng(state: &mut u64) -> f32 {
    *state ^= *state << 13;
    *state ^= *state >> 7;
    *state ^= *state << 17;
    (*state >> 40) as f32 / (1u64 << 24) as f32
}

fn stack(k: usize, h: usize, w: usize, seed: u64) -> Owned {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let n = k * h * w;
    let (mut color, mut albedo, mut normal, mut depth) =
        (vec![0.0; n * 3], vec![0.0; n * 3], vec![0.0; n * 3], vec![0.0; n]);
    for f in 0..k {
        for y in 0..h {
            for x in 0..w {
                let i = (f * h + y) * w + x;
                let left = x < w / 2;
                let base = if left { 0.7 } else { 0.15 };
                for ch in 0..3 {
                    color[i * 3 + ch] = base * (0.6 + 0.8 * rng(&mut s)) * (1.0 - 0.2 * ch as f32);
                    albedo[i * 3 + ch] = if left { 0.7 } else { 0.2 } + 0.001 * rng(&mut s);
                }
                let crease = y > 2 * h / 3;
                normal[i * 3..i * 3 + 3].copy_from_slice(&if crease {
                    [0.0, 0.6, 0.8]
                } else {
                    [0.0, 0.0, 1.0]
                });
                depth[i] = if y < h / 2 { 3.0 } else { 3.2 } + 0.001 * rng(&mut s);
            }
        }
    }
    if h > 2 && w > 2 {
        color[((k / 2) * h + h / 2) * w * 3 + (w / 3) * 3] = 80.0; // firefly
        depth[w - 1] = f32::INFINITY; // a miss
        depth[w + w - 1] = 0.0;
        color[3 * (w + 1)] = f32::NAN; // a non-finite sample
        color[3 * (2 * w + 2) + 1] = 3e19; // finite, but past COLOR_MAX: not usable either
        albedo[3 * 2] = f32::INFINITY;
        normal[3 * (w + 2)] = f32::NEG_INFINITY;
        depth[2 * w] = f32::NAN; // a miss too
    }
    let offsets = (0..k).map(|i| [(i as f32 + 0.5) / k as f32 - 0.5, 0.25 - 0.5 * (i % 2) as f32]).collect();
    Owned { k, h, w, color, albedo, normal, depth, offsets }
}

fn gpu() -> Option<Gpu> {
    match Gpu::new(true) {
        Ok(g) => {
            eprintln!("GPU tests on {} ({}, {:?})", g.info().name, g.info().backend, g.info().kind);
            Some(g)
        }
        Err(e) => {
            if std::env::var("SHIFTSTACK_GPU_TESTS").as_deref() == Ok("require") {
                panic!("SHIFTSTACK_GPU_TESTS=require, but: {e}");
            }
            eprintln!("skipped: {e}");
            None
        }
    }
}

const SIZES: [(usize, usize, usize); 5] = [(1, 9, 11), (4, 13, 9), (4, 24, 40), (16, 17, 23), (2, 1, 30)];

#[test]
fn window_sums_equal_the_cpu() {
    let Some(g) = gpu() else { return };
    let params = FilterParams::default();
    let p = &params.adaptive;
    for (k, h, w) in SIZES {
        let st = stack(k, h, w, (k * 1000 + h) as u64);
        let view = st.view();
        let scale = shiftstack_core::depth_scale(&st.depth);
        let planes = adaptive::prepare(&view, p, params.z_max, scale, 0..h, &Exec::SERIAL).unwrap();
        let cpu = adaptive::sums(&planes, p, &Exec::SERIAL).unwrap();
        let gpu = g.adaptive_sums(&planes, p).unwrap();
        assert_eq!(cpu.len(), gpu.len(), "K = {k}, {w} x {h}");
        for (i, (a, b)) in cpu.iter().zip(&gpu).enumerate() {
            let tol = 1e-4 * a.abs().max(1e-6);
            assert!((a - b).abs() <= tol, "K = {k}, {w} x {h}, sum {i}: CPU {a}, GPU {b}");
        }
    }
}

/// The choice kernels alone: fed the CPU's window sums, over whole images and over output
/// rows inside the image (the region then starts and ends away from its borders).
#[test]
fn the_choice_from_the_cpus_sums_equals_the_cpu() {
    let Some(g) = gpu() else { return };
    let params = FilterParams::default();
    let p = &params.adaptive;
    for (k, h, w) in SIZES {
        let st = stack(k, h, w, (k * 31 + h) as u64);
        let view = st.view();
        let scale = shiftstack_core::depth_scale(&st.depth);
        for out in [0..h, h / 3..h - h / 3] {
            if out.is_empty() {
                continue;
            }
            let what = format!("K = {k}, {w} x {h}, rows {out:?}");
            let planes =
                adaptive::prepare(&view, p, params.z_max, scale, out.clone(), &Exec::SERIAL).unwrap();
            let sums = adaptive::sums(&planes, p, &Exec::SERIAL).unwrap();
            let cpu = adaptive::finish(&planes, p, &params.tonemap, &sums, &Exec::SERIAL).unwrap();
            let Some(got) = g.adaptive_choice(&planes, p, &sums).unwrap() else {
                assert!(k < 2, "{what}: no choice made on the card");
                continue;
            };
            assert_eq!(got.choice.len(), cpu.choice.len(), "{what}");
            let same = cpu.choice.iter().zip(&got.choice).filter(|(a, b)| a == b).count();
            assert!(same * 100 >= 99 * cpu.choice.len(), "{what}: {same} of {} the same", cpu.choice.len());
            for (px, (a, b)) in cpu.choice.iter().zip(&got.choice).enumerate() {
                for ch in 0..3 {
                    let (x, y) = (cpu.hdr[px * 3 + ch], got.hdr[px * 3 + ch]);
                    let ok = a != b || (x - y).abs() <= 1e-4 * x.abs().max(1e-2);
                    assert!(ok, "{what}, pixel {px}: CPU {x}, GPU {y}");
                }
            }
        }
    }
}

/// Mode adaptive's result on the card against the CPU's, to the tolerance above.
fn assert_adaptive_equal(view: &StackView, g: &Gpu, params: &FilterParams, what: &str) {
    let cpu = denoise(view, Mode::Adaptive, params, &Exec::SERIAL).unwrap();
    let out = denoise_adaptive(g, view, params, &Exec::SERIAL).unwrap();
    let choice = cpu.choice.unwrap();
    let same = choice.iter().zip(&out.choice).filter(|(a, b)| a == b).count();
    assert!(same * 100 >= 99 * choice.len(), "{what}: {same} of {} the same", choice.len());
    for (px, (a, b)) in choice.iter().zip(&out.choice).enumerate() {
        if a != b {
            continue;
        }
        for ch in 0..3 {
            let (x, y) = (cpu.hdr[px * 3 + ch], out.hdr[px * 3 + ch]);
            assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-2), "{what}, pixel {px}: {x} vs {y}");
        }
    }
    assert_eq!((cpu.nonfinite, cpu.nonfinite_aux), (out.nonfinite, out.nonfinite_aux), "{what}");
}

#[test]
fn the_result_equals_the_cpu() {
    let Some(g) = gpu() else { return };
    let params = FilterParams::default();
    for (k, h, w) in SIZES {
        let st = stack(k, h, w, (k * 7 + w) as u64);
        assert_adaptive_equal(&st.view(), &g, &params, &format!("K = {k}, {w} x {h}"));
    }
}

/// Windows, patches and selection windows off the shipped values (no patch, a window
/// larger than the image, a selection window of one pixel) and the other parameters moved.
#[test]
fn adaptive_parameters_off_the_defaults_equal_the_cpu() {
    let Some(g) = gpu() else { return };
    let shipped = shiftstack_core::AdaptiveParams::default();
    for (r, f, s, k_c, k_f, alpha, floor) in [
        (3, 0, 0, [0.3, 2.0], 0.6, 1.0, 0.02),
        (2, 2, 1, [0.45, 1.0], 1.5, 0.0, 0.1),
        (12, 3, 5, [1.0, 4.0], 0.3, 0.5, 0.005),
    ] {
        let adaptive = shiftstack_core::AdaptiveParams {
            search_radius: r,
            patch_radius: f,
            select_radius: s,
            k_c,
            k_f,
            alpha,
            albedo_floor: floor,
            ..shipped
        };
        let params = FilterParams { adaptive, ..FilterParams::default() };
        for (k, h, w) in [(4, 13, 9), (16, 17, 23)] {
            let st = stack(k, h, w, (k + r + f) as u64);
            assert_adaptive_equal(&st.view(), &g, &params, &format!("K = {k}, {w} x {h}, {adaptive:?}"));
        }
    }
}

#[test]
fn software_adapters_are_refused_unless_allowed() {
    let hardware = shiftstack_gpu::adapters().iter().any(|a| a.kind == shiftstack_gpu::AdapterKind::Hardware);
    match Gpu::new(false) {
        Ok(g) => assert_eq!(g.info().kind, shiftstack_gpu::AdapterKind::Hardware),
        Err(e) => {
            assert!(!hardware, "a hardware adapter is listed but refused: {e}");
            assert!(e.to_string().starts_with("no GPU adapter"), "{e}");
        }
    }
}

#[test]
fn a_strip_over_the_cards_limit_is_refused_with_its_size() {
    let Some(mut g) = gpu() else { return };
    let st = stack(4, 13, 9, 3);
    let params = FilterParams::default();
    g.cap_buffers(1 << 20);
    assert!(denoise_adaptive(&g, &st.view(), &params, &Exec::SERIAL).is_ok());
    g.cap_buffers(4096);
    let Err(e) = denoise_adaptive(&g, &st.view(), &params, &Exec::SERIAL) else {
        panic!("a 4 KB cap let the strip through");
    };
    let msg = e.to_string();
    assert!(matches!(e, shiftstack_gpu::GpuError::TooLarge { limit: 4096, .. }), "{msg}");
    assert!(msg.contains("the prepared planes") && msg.contains("--tile-rows"), "{msg}");
}

#[test]
fn the_papers_modes_equal_the_cpu() {
    let Some(g) = gpu() else { return };
    // (mode, K, r, per-pixel Sobol offsets, the colour distance's space); r <= 3 runs in 8 x 8
    // blocks; a tone-mapped guide has planes of its own, an HDR one shares the colour's
    for (mode, k, r, sobol, space) in [
        (Mode::Shift, 1, 2, false, ColorSpace::Hdr),
        (Mode::Shift, 4, 3, false, ColorSpace::Hdr),
        (Mode::Shift, 16, 1, false, ColorSpace::Hdr),
        (Mode::NoShift, 4, 3, false, ColorSpace::Hdr),
        (Mode::Shift, 1, 1, true, ColorSpace::Hdr),
        (Mode::Shift, 4, 3, true, ColorSpace::Hdr),
        (Mode::Shift, 16, 2, true, ColorSpace::Hdr),
        // radii past the 8 x 8 blocks' (3): one invocation per pixel
        (Mode::Shift, 4, 5, false, ColorSpace::Hdr),
        (Mode::Shift, 4, 4, true, ColorSpace::Hdr),
        (Mode::NoShift, 4, 6, false, ColorSpace::Hdr),
        (Mode::Shift, 4, 3, false, ColorSpace::Tonemapped),
        (Mode::Shift, 4, 2, true, ColorSpace::Tonemapped),
        (Mode::NoShift, 4, 3, false, ColorSpace::Tonemapped),
        (Mode::Shift, 4, 4, false, ColorSpace::Tonemapped),
    ] {
        for (h, w) in [(13, 9), (24, 17)] {
            let st = stack(k, h, w, (k + r + h) as u64);
            // Points that are not 0..K, so that a frame's point is really looked up.
            let points: Vec<u32> = (0..k as u32).map(|j| 3 * j + 5).collect();
            let view = if sobol { st.view().with_sobol(11, &points).unwrap() } else { st.view() };
            // Each operator once, with an exposure, for the means made on the card.
            let operator = Operator::ALL[(k + r + h) % 3];
            let tonemap = Tonemap::new(operator, [1.0, 2.5, 0.4][(k + h) % 3]).unwrap();
            let params = FilterParams { radius: r, tonemap, color_space: space, ..FilterParams::default() };
            let cpu = denoise(&view, mode, &params, &Exec::SERIAL).unwrap();
            let scale = shiftstack_core::depth_scale(&st.depth);
            // mode noshift's planes in one part, and in two on two threads
            let exec = Exec::with_threads(1 + h % 3);
            let out = shiftstack_gpu::denoise_paper_rows(&g, &view, mode, &params, scale, 0..h, true, &exec)
                .unwrap();
            // Without the frames, their means are made on the card.
            let means =
                shiftstack_gpu::denoise_paper_rows(&g, &view, mode, &params, scale, 0..h, false, &exec)
                    .unwrap();
            assert!(means.frames.is_none());
            let what = format!(
                "{mode:?} K = {k}, r = {r}, {w} x {h}, per-pixel offsets {sobol}, {tonemap:?}, {space:?}"
            );
            for (name, a, b) in [
                ("hdr", &cpu.hdr, &out.hdr),
                ("ldr", &cpu.ldr, &out.ldr),
                ("hdr, means on the card", &cpu.hdr, &means.hdr),
                ("ldr, means on the card", &cpu.ldr, &means.ldr),
            ] {
                assert_eq!(a.len(), b.len(), "{what}: {name}");
                for (i, (x, y)) in a.iter().zip(b.iter()).enumerate() {
                    assert!(
                        (x - y).abs() <= 1e-4 * x.abs().max(1e-2),
                        "{what}: {name}[{i}] CPU {x}, GPU {y}"
                    );
                }
            }
            assert_eq!((cpu.nonfinite, cpu.nonfinite_aux), (means.nonfinite, means.nonfinite_aux), "{what}");
            if mode == Mode::Shift {
                let (a, b) = (cpu.frames.unwrap(), out.frames.unwrap());
                assert_eq!(a.len(), b.len());
                for (x, y) in a.iter().zip(&b) {
                    assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-2), "{what}: frames {x} vs {y}");
                }
            }
            assert_eq!((cpu.nonfinite, cpu.nonfinite_aux), (out.nonfinite, out.nonfinite_aux), "{what}");
            // The same kernel makes the means whether or not the frames come back.
            assert_eq!((&out.hdr, &out.ldr), (&means.hdr, &means.ldr), "{what}: means with the frames");
        }
    }
}

/// The paper's weights' scales off their defaults (a given spatial sigma, the feature
/// and colour scales, the depth and normal bounds, the spread weight's scale).
#[test]
fn the_papers_parameters_off_the_defaults_equal_the_cpu() {
    let Some(g) = gpu() else { return };
    for (sigma, k_tex, k_col, z_max, n_max, k_s) in
        [(Some(0.7), 0.02, 0.5, 0.3, 0.02, 0.5), (Some(3.0), 0.0005, 0.03, 0.01, 0.5, 0.02)]
    {
        let params =
            FilterParams { radius: 2, sigma, k_tex, k_col, z_max, n_max, k_s, ..FilterParams::default() };
        // per-pixel offsets: the card makes their spatial weights from sigma
        for (mode, sobol) in [(Mode::Shift, false), (Mode::Shift, true), (Mode::NoShift, false)] {
            let (k, h, w) = (4, 13, 9);
            let mut st = stack(k, h, w, (k_col * 100.0) as u64);
            // normals that differ by less than the bounds too
            let mut state = 5;
            st.normal.iter_mut().filter(|n| n.is_finite()).for_each(|n| *n += 0.1 * (rng(&mut state) - 0.5));
            let points = [1, 4, 6, 9];
            let view = if sobol { st.view().with_sobol(3, &points).unwrap() } else { st.view() };
            let cpu = denoise(&view, mode, &params, &Exec::SERIAL).unwrap();
            let scale = shiftstack_core::depth_scale(&st.depth);
            let exec = Exec::SERIAL;
            let out = shiftstack_gpu::denoise_paper_rows(&g, &view, mode, &params, scale, 0..h, false, &exec)
                .unwrap();
            let what = format!("{mode:?}, per-pixel offsets {sobol}, {params:?}");
            for (name, a, b) in [("hdr", &cpu.hdr, &out.hdr), ("ldr", &cpu.ldr, &out.ldr)] {
                assert_eq!(a.len(), b.len(), "{what}: {name}");
                for (i, (x, y)) in a.iter().zip(b.iter()).enumerate() {
                    assert!(
                        (x - y).abs() <= 1e-4 * x.abs().max(1e-2),
                        "{what}: {name}[{i}] CPU {x}, GPU {y}"
                    );
                }
            }
        }
    }
}

/// Bands of any height give the one band's result bit for bit (each pixel's values come
/// from the same planes in the same order), with their halo rows and sanitising counts.
#[test]
fn bands_give_the_same_bits_as_one_band() {
    let Some(mut g) = gpu() else { return };
    let (k, h, w) = (4, 23, 13);
    let st = stack(k, h, w, 77);
    let points: Vec<u32> = (0..k as u32).collect();
    let params = FilterParams { radius: 2, ..FilterParams::default() };
    let scale = shiftstack_core::depth_scale(&st.depth);
    let adaptive = |g: &Gpu| {
        let (a, steps) =
            shiftstack_gpu::denoise_adaptive_rows(g, &st.view(), &params, scale, 1..h, &Exec::SERIAL)
                .unwrap();
        (a.hdr, a.ldr, a.choice, a.nonfinite, a.nonfinite_aux, steps.bands, steps.card_bytes)
    };
    let shift = |g: &Gpu, sobol: bool| {
        let view = if sobol { st.view().with_sobol(3, &points).unwrap() } else { st.view() };
        let r = shiftstack_gpu::denoise_paper_rows(
            g,
            &view,
            Mode::Shift,
            &params,
            scale,
            1..h,
            true,
            &Exec::SERIAL,
        )
        .unwrap();
        (r.frames.unwrap(), r.hdr, r.ldr, r.nonfinite, r.nonfinite_aux, r.steps.bands, r.steps.card_bytes)
    };
    g.set_band_rows(Some(h));
    let (one_a, one_s, one_sobol) = (adaptive(&g), shift(&g, false), shift(&g, true));
    assert_eq!((one_a.5, one_s.5), (1, 1));
    assert!(one_a.3 > 0, "the test stack has non-finite samples in the rows");
    for rows in [1, 4, 7] {
        g.set_band_rows(Some(rows));
        let bands = (h - 1).div_ceil(rows);
        let (a, s, sobol) = (adaptive(&g), shift(&g, false), shift(&g, true));
        assert_eq!(a.5, bands, "{rows} rows a band");
        assert!(a.0 == one_a.0 && a.1 == one_a.1 && a.2 == one_a.2, "adaptive, {rows} rows a band");
        assert_eq!((a.3, a.4), (one_a.3, one_a.4), "adaptive's counts, {rows} rows a band");
        for (got, one, what) in [(&s, &one_s, "shift"), (&sobol, &one_sobol, "shift with Sobol offsets")] {
            assert_eq!(got.5, bands, "{what}, {rows} rows a band");
            assert!(got.0 == one.0 && got.1 == one.1 && got.2 == one.2, "{what}, {rows} rows a band");
            assert_eq!((got.3, got.4), (one.3, one.4), "{what}'s counts, {rows} rows a band");
            // two bands of 1 + 2r rows in flight hold less than the 22 rows and their halo
            assert!(got.6 > 0 && (rows > 1 || got.6 < one.6), "{what}: {} bytes against {}", got.6, one.6);
        }
        assert!(a.6 > 0);
    }
}

/// Where the device has timestamps the card's clock times the kernels: more than nothing,
/// less than the whole call (and summed over bands); elsewhere there is no such figure.
#[test]
fn the_cards_clock_times_the_kernels_where_it_has_one() {
    let Some(mut g) = gpu() else { return };
    let st = stack(4, 21, 17, 5);
    let params = FilterParams::default();
    let scale = shiftstack_core::depth_scale(&st.depth);
    for rows in [None, Some(5)] {
        g.set_band_rows(rows);
        let t = std::time::Instant::now();
        let (_, steps) =
            shiftstack_gpu::denoise_adaptive_rows(&g, &st.view(), &params, scale, 0..21, &Exec::SERIAL)
                .unwrap();
        let wall = t.elapsed().as_secs_f64();
        eprintln!("{} bands: {:?}, {wall} s in all", steps.bands, steps.card);
        match steps.card.on_card {
            Some(s) => assert!(s > 0.0 && s <= wall, "{s} s on the card in a call of {wall} s"),
            None => assert!(!g.has_timestamps(), "the device has timestamps but no kernel was timed"),
        }
    }
}

/// A tall, narrow image takes more than one band however few bytes its rows need, so
/// that no dispatch passes the card's 65535 workgroups a dimension.
#[test]
fn tall_images_are_cut_under_the_dispatch_limit() {
    let Some(g) = gpu() else { return };
    let h = shiftstack_gpu::MAX_BAND_ROWS + 5;
    let st = stack(2, h, 1, 9);
    let params = FilterParams { radius: 1, ..FilterParams::default() };
    let scale = shiftstack_core::depth_scale(&st.depth);
    let cpu = denoise(&st.view(), Mode::NoShift, &params, &Exec::SERIAL).unwrap();
    let out = shiftstack_gpu::denoise_paper_rows(
        &g,
        &st.view(),
        Mode::NoShift,
        &params,
        scale,
        0..h,
        false,
        &Exec::SERIAL,
    )
    .unwrap();
    assert_eq!(out.steps.bands, 2);
    for (x, y) in cpu.hdr.iter().zip(&out.hdr) {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-2), "CPU {x}, GPU {y}");
    }
}
