//! Properties of the whole pipeline on small synthetic stacks.

use crate::kernels::adaptive;
use crate::pipeline::{bands, reconstruct, tiles};
use crate::*;

/// A tiny deterministic generator, so tests need no extra crate.
pub(crate) struct Rng(pub(crate) u64);

impl Rng {
    pub(crate) fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
}

pub(crate) struct Owned {
    pub(crate) k: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) color: Vec<f32>,
    pub(crate) albedo: Vec<f32>,
    pub(crate) normal: Vec<f32>,
    pub(crate) depth: Vec<f32>,
    pub(crate) offsets: Vec<[f32; 2]>,
    /// Per-pixel Sobol offsets (seed, each frame's point) in place of `offsets`.
    pub(crate) sobol: Option<(u32, Vec<u32>)>,
}

impl Owned {
    pub(crate) fn view(&self) -> StackView<'_> {
        let v = StackView::new(
            self.k,
            self.h,
            self.w,
            &self.color,
            &self.albedo,
            &self.normal,
            &self.depth,
            &self.offsets,
        )
        .unwrap();
        match &self.sobol {
            Some((seed, points)) => v.with_sobol(*seed, points).unwrap(),
            None => v,
        }
    }

    /// The same stack with per-pixel Sobol offsets: frame j gets point j.
    fn with_sobol(mut self, seed: u32) -> Owned {
        self.sobol = Some((seed, (0..self.k as u32).collect()));
        self
    }
}

/// A noisy stack with an albedo edge, a depth step, a few misses and a firefly.
pub(crate) fn synthetic(k: usize, h: usize, w: usize, seed: u64) -> Owned {
    let mut rng = Rng(seed);
    let n = k * h * w;
    let mut s = Owned {
        k,
        h,
        w,
        color: vec![0.0; n * 3],
        albedo: vec![0.0; n * 3],
        normal: vec![0.0; n * 3],
        depth: vec![0.0; n],
        offsets: offsets::hammersley(k).unwrap().iter().map(|o| [o[0] as f32, o[1] as f32]).collect(),
        sobol: None,
    };
    for j in 0..k {
        for y in 0..h {
            for x in 0..w {
                let i = (j * h + y) * w + x;
                let left = x < w / 2;
                let a = if left { 0.8 } else { 0.2 };
                for c in 0..3 {
                    s.color[3 * i + c] = a * (0.5 + rng.next());
                    s.albedo[3 * i + c] = a + 0.0005 * rng.next();
                }
                s.normal[3 * i + 2] = 1.0;
                s.depth[i] = if y < h / 2 { 2.0 } else { 3.0 };
                if x == w - 1 && y == 0 {
                    s.depth[i] = f32::INFINITY;
                }
            }
        }
    }
    s.color[3 * ((h / 2) * w + 1)] = 500.0;
    s
}

fn params_wide() -> FilterParams {
    FilterParams { k_col: 5.0, k_tex: 0.05, ..Default::default() }
}

#[test]
fn constant_stack_stays_constant() {
    let mut s = synthetic(4, 6, 7, 1);
    s.color.iter_mut().for_each(|v| *v = 0.37);
    for mode in [Mode::Shift, Mode::NoShift] {
        let r = denoise(&s.view(), mode, &params_wide(), &Exec::SERIAL).unwrap();
        for v in &r.hdr {
            assert!((v - 0.37).abs() < 1e-6, "{mode:?}: {v}");
        }
        if let Some(f) = &r.frames {
            assert!(f.iter().all(|v| (v - 0.37).abs() < 1e-6));
        }
    }
}

#[test]
fn one_frame_with_wide_range_kernels_is_a_gaussian_blur() {
    let mut s = synthetic(1, 9, 11, 2);
    s.offsets = vec![[0.0, 0.0]];
    // A miss sits at depth 1 + z_max and would be cut off; this test is about hits only.
    s.depth.iter_mut().for_each(|d| *d = 2.0);
    let p = FilterParams { radius: 2, k_tex: 1e6, k_col: 1e6, z_max: 1e6, n_max: 1e6, ..Default::default() };
    let r = denoise(&s.view(), Mode::Shift, &p, &Exec::SERIAL).unwrap();
    let sigma = p.sigma() as f64;
    let (h, w) = (s.h as i64, s.w as i64);
    for y in 0..h {
        for x in 0..w {
            for c in 0..3 {
                let (mut num, mut den) = (0.0_f64, 0.0_f64);
                for qy in (y - 2).max(0)..=(y + 2).min(h - 1) {
                    for qx in (x - 2).max(0)..=(x + 2).min(w - 1) {
                        let d2 = ((qx - x).pow(2) + (qy - y).pow(2)) as f64;
                        let wt = (-d2 / (2.0 * sigma * sigma)).exp();
                        num += wt * s.color[((qy * w + qx) * 3 + c) as usize] as f64;
                        den += wt;
                    }
                }
                let got = r.hdr[((y * w + x) * 3 + c) as usize] as f64;
                let want = num / den;
                assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "{got} {want}");
            }
        }
    }
}

#[test]
fn permuting_frames_permutes_the_filtered_frames() {
    let s = synthetic(4, 5, 6, 3);
    let perm = [2, 0, 3, 1];
    let npix = s.h * s.w;
    let mut t = synthetic(4, 5, 6, 3);
    for (dst, &src) in perm.iter().enumerate() {
        let (a, b) = (dst * npix, src * npix);
        t.color[a * 3..(a + npix) * 3].copy_from_slice(&s.color[b * 3..(b + npix) * 3]);
        t.albedo[a * 3..(a + npix) * 3].copy_from_slice(&s.albedo[b * 3..(b + npix) * 3]);
        t.normal[a * 3..(a + npix) * 3].copy_from_slice(&s.normal[b * 3..(b + npix) * 3]);
        t.depth[a..a + npix].copy_from_slice(&s.depth[b..b + npix]);
        t.offsets[dst] = s.offsets[src];
    }
    let p = params_wide();
    let fs = denoise(&s.view(), Mode::Shift, &p, &Exec::SERIAL).unwrap().frames.unwrap();
    let ft = denoise(&t.view(), Mode::Shift, &p, &Exec::SERIAL).unwrap().frames.unwrap();
    for (dst, &src) in perm.iter().enumerate() {
        let a = &ft[dst * npix * 3..(dst + 1) * npix * 3];
        let b = &fs[src * npix * 3..(src + 1) * npix * 3];
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0));
        }
    }
}

#[test]
fn bitwise_identical_for_any_thread_count() {
    let s = synthetic(4, 13, 17, 4);
    for mode in [Mode::Shift, Mode::NoShift] {
        let base = denoise(&s.view(), mode, &params_wide(), &Exec::SERIAL).unwrap();
        for threads in [0, 2, 3] {
            let r = denoise(&s.view(), mode, &params_wide(), &Exec::with_threads(threads)).unwrap();
            assert_eq!(r.hdr, base.hdr);
            assert_eq!(r.ldr, base.ldr);
            assert_eq!(r.frames, base.frames);
        }
    }
}

#[test]
fn a_sample_unlike_all_neighbours_keeps_its_value() {
    let mut s = synthetic(2, 5, 5, 5);
    let centre = 2 * 5 + 2;
    s.normal[centre * 3..centre * 3 + 3].copy_from_slice(&[1.0, 0.0, 0.0]);
    s.color[centre * 3] = 42.0;
    let r = denoise(&s.view(), Mode::Shift, &FilterParams::default(), &Exec::SERIAL).unwrap();
    assert_eq!(r.frames.unwrap()[centre * 3], 42.0);
}

#[test]
fn noshift_pixel_with_all_weights_zero_is_the_plain_average() {
    let mut s = synthetic(3, 4, 4, 6);
    s.offsets = vec![[0.0; 2]; 3];
    let p = FilterParams { k_s: 1e-4, ..params_wide() };
    let r = denoise(&s.view(), Mode::NoShift, &p, &Exec::SERIAL).unwrap();
    let (avg, _) = average(&s.view());
    // Every pixel's frames disagree by far more than k_s, so every weight underflows.
    for (a, b) in r.hdr.iter().zip(&avg) {
        assert!((a - b).abs() <= 1e-6 * b.abs().max(1.0), "{a} {b}");
    }
}

#[test]
fn nonfinite_samples_are_replaced_and_counted() {
    let mut s = synthetic(2, 4, 4, 7);
    s.color[0] = f32::NAN;
    s.color[4] = f32::INFINITY;
    s.color[5] = f32::NEG_INFINITY;
    s.albedo[7] = f32::NAN;
    for mode in [Mode::Shift, Mode::NoShift] {
        let r = denoise(&s.view(), mode, &params_wide(), &Exec::SERIAL).unwrap();
        assert_eq!(r.nonfinite, 2, "{mode:?}");
        assert_eq!(r.nonfinite_aux, 1);
        assert!(r.hdr.iter().chain(&r.ldr).all(|v| v.is_finite()));
    }
    let (_, bad) = average(&s.view());
    assert_eq!(bad, 2);
}

#[test]
fn ldr_is_the_mean_of_tonemapped_frames() {
    let s = synthetic(4, 5, 5, 8);
    let r = denoise(&s.view(), Mode::Shift, &params_wide(), &Exec::SERIAL).unwrap();
    let f = r.frames.unwrap();
    let n = 25 * 3;
    let t = Tonemap::default();
    for i in 0..n {
        let want: f32 = (0..4).map(|k| t.channel(f[k * n + i])).sum::<f32>() / 4.0;
        assert!((r.ldr[i] - want).abs() < 1e-6);
        let hdr: f32 = (0..4).map(|k| f[k * n + i]).sum::<f32>() / 4.0;
        assert!((r.hdr[i] - hdr).abs() <= 1e-6 * hdr.abs().max(1.0));
        assert!((0.0..=1.0).contains(&r.ldr[i]));
    }
}

#[test]
fn progress_counts_every_row() {
    let s = synthetic(3, 7, 5, 10);
    let progress = std::sync::Arc::new(Progress::default());
    let exec = Exec { threads: 2, progress: Some(progress.clone()), ..Exec::default() };
    denoise(&s.view(), Mode::Shift, &params_wide(), &exec).unwrap();
    assert_eq!((progress.done(), progress.total()), (21, 21));
    denoise(&s.view(), Mode::NoShift, &params_wide(), &exec).unwrap();
    assert_eq!((progress.done(), progress.total()), (7, 7));
}

#[test]
fn bad_parameters_are_errors_not_panics() {
    let s = synthetic(2, 3, 3, 9);
    let p = FilterParams { k_col: 0.0, ..Default::default() };
    let e = denoise(&s.view(), Mode::Shift, &p, &Exec::SERIAL).unwrap_err();
    assert!(e.to_string().contains("k_col"), "{e}");
}

/// The images are reconstructed band by band inside the filter's tasks; kept or dropped
/// frames, any thread count and every kernel give the bits of reconstructing the whole
/// filtered frames afterwards (`reconstruct`'s functions, what the pipeline did before).
#[test]
fn images_are_the_same_bits_with_or_without_the_frames() {
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let p = FilterParams { radius: 2, ..params_wide() };
    for (k, h) in [(1, 9), (3, bands::BAND_ROWS + 5)] {
        let mut s = synthetic(k, h, 19, 5);
        s.color[7] = f32::NAN;
        for mode in [Mode::Shift, Mode::NoShift] {
            for path in [KernelPath::Reference, KernelPath::Fast(Isa::best())] {
                for threads in [1, 2] {
                    let exec = Exec { threads, kernel: Some(path), ..Exec::default() };
                    let kept = denoise_with(&s.view(), mode, &p, &exec, Frames::Keep).unwrap();
                    let dropped = denoise_with(&s.view(), mode, &p, &exec, Frames::Drop).unwrap();
                    let what = format!("K={k} {mode:?} {path:?} threads={threads}");
                    assert!(dropped.frames.is_none(), "{what}");
                    assert_eq!(kept.frames.is_some(), mode == Mode::Shift, "{what}");
                    assert_eq!(bits(&kept.ldr), bits(&dropped.ldr), "{what}");
                    assert_eq!(bits(&kept.hdr), bits(&dropped.hdr), "{what}");
                    assert_eq!((kept.nonfinite, dropped.nonfinite), (1, 1), "{what}");
                    let f = bands::filter(&s.view(), mode, &p, &exec).unwrap();
                    let t = &p.tonemap;
                    assert_eq!(
                        bits(&dropped.ldr),
                        bits(&reconstruct::mean_tonemapped(&f.data, f.frames, s.w, t, &exec).unwrap()),
                        "{what}"
                    );
                    assert_eq!(
                        bits(&dropped.hdr),
                        bits(&reconstruct::mean_hdr(&f.data, f.frames, s.w, &exec).unwrap()),
                        "{what}"
                    );
                    if let Some(frames) = &kept.frames {
                        assert_eq!(bits(frames), bits(&f.data), "{what}");
                    }
                }
            }
        }
    }
}

fn with_path(path: KernelPath) -> Exec {
    Exec { threads: 0, kernel: Some(path), ..Exec::default() }
}

fn close(a: &[f32], b: &[f32], rtol: f32) {
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!((x - y).abs() <= rtol * y.abs().max(1e-2), "at {i}: {x} vs {y}");
    }
}

#[test]
fn fast_paths_match_the_reference_kernel() {
    let params = [
        FilterParams::default(),
        params_wide(),
        FilterParams { radius: 1, ..params_wide() },
        FilterParams { radius: 5, k_col: 2.0, ..params_wide() },
        FilterParams { color_space: ColorSpace::Tonemapped, k_col: 0.3, ..Default::default() },
    ];
    for k in [1, 3, 4, 16] {
        let s = synthetic(k, 19, 23, 40 + k as u64);
        for p in &params {
            for mode in [Mode::Shift, Mode::NoShift] {
                let want = denoise(&s.view(), mode, p, &with_path(KernelPath::Reference)).unwrap();
                for isa in Isa::available() {
                    let got = denoise(&s.view(), mode, p, &with_path(KernelPath::Fast(isa))).unwrap();
                    close(&got.hdr, &want.hdr, 1e-5);
                    close(&got.ldr, &want.ldr, 1e-5);
                    if let (Some(a), Some(b)) = (&got.frames, &want.frames) {
                        close(a, b, 1e-5);
                    }
                    assert_eq!(got.nonfinite, want.nonfinite);
                }
            }
        }
    }
}

/// Paths with fused multiply-adds (AVX2, AVX-512, aarch64) give the same bits as each
/// other in every mode; baseline x86-64 rounds modes shift and noshift differently (no
/// fused multiply-add) and must agree to rounding.
fn same_bits_or_rounding(mode: Mode, isa: Isa, got: &Denoised, best: &Denoised) {
    if mode != Mode::Adaptive && isa.fuses() != Isa::best().fuses() {
        close(&got.hdr, &best.hdr, 1e-6);
        if let (Some(a), Some(b)) = (&got.frames, &best.frames) {
            close(a, b, 1e-6);
        }
    } else {
        assert!(got.hdr == best.hdr, "{mode:?} {isa:?}: not the same bits");
        assert!(got.frames == best.frames, "{mode:?} {isa:?}: not the same bits");
    }
}

#[test]
fn sixteen_frames_over_several_bands_match_the_reference() {
    // Mode shift's fast kernel: K = 16 (sums of thousands of weights per sample), rows in
    // three bands (halo pairs weighed from one side, in-band pairs from both), a width
    // that leaves a partial chunk of centres, varied normals, a miss, an outlier and NaN.
    let (k, h, w) = (16, 2 * bands::BAND_ROWS + 7, 37);
    let mut s = synthetic(k, h, w, 77);
    let mut rng = Rng(5);
    for n in s.normal.chunks_exact_mut(3) {
        let (a, b) = (0.06 * rng.next(), 0.06 * rng.next());
        let z = (1.0 - a * a - b * b).sqrt();
        n.copy_from_slice(&[a, b, z]);
    }
    s.color[3 * (5 * h * w + 40 * w + 3) + 1] = f32::NAN;
    for p in [FilterParams { radius: 2, ..params_wide() }, FilterParams::default()] {
        let want = denoise(&s.view(), Mode::Shift, &p, &with_path(KernelPath::Reference)).unwrap();
        for isa in Isa::available() {
            let got = denoise(&s.view(), Mode::Shift, &p, &with_path(KernelPath::Fast(isa))).unwrap();
            close(got.frames.as_ref().unwrap(), want.frames.as_ref().unwrap(), 1e-5);
            close(&got.hdr, &want.hdr, 1e-5);
            assert_eq!((got.nonfinite, got.nonfinite_aux), (want.nonfinite, want.nonfinite_aux));
        }
    }
}

#[test]
fn every_instruction_set_gives_the_same_bits() {
    let s = synthetic(5, 21, 18, 50);
    for mode in [Mode::Shift, Mode::NoShift] {
        let best =
            denoise(&s.view(), mode, &params_wide(), &with_path(KernelPath::Fast(Isa::best()))).unwrap();
        for isa in Isa::available() {
            let got = denoise(&s.view(), mode, &params_wide(), &with_path(KernelPath::Fast(isa))).unwrap();
            same_bits_or_rounding(mode, isa, &got, &best);
        }
    }
}

#[test]
fn bands_do_not_change_the_result() {
    // Taller than several bands, and a radius larger than a band's halo would need to wrap.
    let s = synthetic(2, 3 * bands::BAND_ROWS + 5, 9, 60);
    let p = FilterParams { radius: 7, ..params_wide() };
    let fast = denoise(&s.view(), Mode::Shift, &p, &Exec::SERIAL).unwrap();
    let reference = denoise(&s.view(), Mode::Shift, &p, &with_path(KernelPath::Reference)).unwrap();
    close(&fast.hdr, &reference.hdr, 1e-5);
    close(fast.frames.as_ref().unwrap(), reference.frames.as_ref().unwrap(), 1e-5);
    for threads in [2, 3, 0] {
        for mode in [Mode::Shift, Mode::NoShift] {
            let serial = denoise(&s.view(), mode, &p, &Exec::SERIAL).unwrap();
            let parallel = denoise(&s.view(), mode, &p, &Exec::with_threads(threads)).unwrap();
            assert_eq!(serial.hdr, parallel.hdr, "{mode:?} with {threads} threads");
            assert_eq!(serial.frames, parallel.frames);
        }
    }
}

impl Owned {
    /// Rows `rows` of every frame, as a separate stack (what an out-of-core reader holds).
    pub(crate) fn rows(&self, rows: std::ops::Range<usize>) -> Owned {
        let (k, h, w) = (self.k, self.h, self.w);
        let take = |buf: &[f32], ch: usize| -> Vec<f32> {
            (0..k)
                .flat_map(|j| buf[(j * h + rows.start) * w * ch..(j * h + rows.end) * w * ch].to_vec())
                .collect()
        };
        Owned {
            k,
            h: rows.len(),
            w,
            color: take(&self.color, 3),
            albedo: take(&self.albedo, 3),
            normal: take(&self.normal, 3),
            depth: take(&self.depth, 1),
            offsets: self.offsets.clone(),
            sobol: self.sobol.clone(),
        }
    }
}

/// The stack filtered strip by strip (each strip from its own copy of its input rows).
fn denoise_in_strips(
    s: &Owned,
    mode: Mode,
    p: &FilterParams,
    outputs: &[std::ops::Range<usize>],
) -> (Denoised, Vec<f32>) {
    let scale = depth_scale(&s.depth);
    let mut hdr = Vec::new();
    let mut frames = vec![Vec::new(); s.k];
    let mut last = None;
    for out in outputs {
        let input = input_rows(out, p.halo(mode), s.h);
        let strip = s.rows(input.clone());
        let view = strip.view().strip_of(input.start, s.h).unwrap();
        let r =
            denoise_rows(&view, mode, p, scale, out.clone(), &Exec::with_threads(2), Frames::Keep).unwrap();
        hdr.extend_from_slice(&r.hdr);
        if let Some(f) = &r.frames {
            for (j, fr) in f.chunks_exact(out.len() * s.w * 3).enumerate() {
                frames[j].extend_from_slice(fr);
            }
        }
        let (nf, na) = last.map_or((0, 0), |d: Denoised| (d.nonfinite, d.nonfinite_aux));
        last = Some(Denoised { nonfinite: nf + r.nonfinite, nonfinite_aux: na + r.nonfinite_aux, ..r });
    }
    let mut d = last.unwrap();
    d.hdr = hdr;
    (d, frames.concat())
}

#[test]
fn strips_at_band_boundaries_give_the_same_bits() {
    let mut s = synthetic(3, 3 * bands::BAND_ROWS + 7, 10, 70);
    s.color[3 * (5 * s.w + 2)] = f32::NAN;
    s.albedo[3 * (70 * s.w + 4)] = f32::INFINITY;
    for (radius, tile) in [(3, 1), (3, 64), (40, 32), (0, 32)] {
        let p = FilterParams { radius, ..params_wide() };
        let plan: Vec<_> = tiles::strips(s.h, tile, radius).unwrap().into_iter().map(|t| t.output).collect();
        for mode in [Mode::Shift, Mode::NoShift] {
            let whole = denoise(&s.view(), mode, &p, &Exec::SERIAL).unwrap();
            let (strips, frames) = denoise_in_strips(&s, mode, &p, &plan);
            assert_eq!(strips.hdr, whole.hdr, "{mode:?} r={radius} tile={tile}");
            if let Some(f) = &whole.frames {
                assert_eq!(&frames, f);
            }
            assert_eq!((strips.nonfinite, strips.nonfinite_aux), (whole.nonfinite, whole.nonfinite_aux));
            assert_eq!((strips.nonfinite, strips.nonfinite_aux), (1, 1));
        }
    }
}

#[test]
fn strips_anywhere_match_to_rounding_or_bitwise_in_noshift() {
    // Strips not cut at band boundaries change the order of the sums, not their terms.
    let s = synthetic(3, 50, 8, 80);
    let p = FilterParams { radius: 4, ..params_wide() };
    let whole = denoise(&s.view(), Mode::Shift, &p, &Exec::SERIAL).unwrap();
    let (strips, _) = denoise_in_strips(&s, Mode::Shift, &p, &[0..3, 3..4, 4..37, 37..50]);
    close(&strips.hdr, &whole.hdr, 1e-6);
    // Mode noshift's pair weights are bitwise symmetric, and whether one is reused or
    // computed again does not change its bits: any cut gives the same result.
    let whole = denoise(&s.view(), Mode::NoShift, &p, &Exec::SERIAL).unwrap();
    for cuts in [vec![0..3, 3..4, 4..37, 37..50], vec![0..1, 1..49, 49..50]] {
        let (strips, _) = denoise_in_strips(&s, Mode::NoShift, &p, &cuts);
        assert_eq!(strips.hdr, whole.hdr, "{cuts:?}");
    }
}

#[test]
fn a_strip_without_its_halo_is_refused() {
    let s = synthetic(2, 40, 8, 90);
    let strip = s.rows(10..30);
    let view = strip.view().strip_of(10, 40).unwrap();
    let p = FilterParams { radius: 3, ..params_wide() };
    let e = denoise_rows(&view, Mode::Shift, &p, 1.0, 12..20, &Exec::SERIAL, Frames::Keep).unwrap_err();
    assert!(e.to_string().contains("needs input rows 9..23"), "{e}");
    assert!(denoise_rows(&view, Mode::Shift, &p, 1.0, 13..27, &Exec::SERIAL, Frames::Drop).is_ok());
    assert!(denoise_rows(&view, Mode::Shift, &p, f32::NAN, 13..27, &Exec::SERIAL, Frames::Keep).is_err());
    assert!(strip.view().strip_of(25, 40).is_err());
}

#[test]
fn one_frame_rows_many_centres_at_once_match_the_reference() {
    // Wide enough for whole chunks of centres between the borders (w >= LANES + 2r), and
    // widths that leave a remainder; mode NoShift and a one-frame stack in mode Shift.
    for (k, w, radius) in [(4, 60, 3), (3, 41, 2), (1, 37, 5), (2, 23, 3)] {
        let mut s = synthetic(k, 13, w, 100 + w as u64);
        s.color[3 * (6 * w + 20)] = f32::NAN;
        let p = FilterParams { radius, ..params_wide() };
        for mode in [Mode::NoShift, Mode::Shift] {
            if mode == Mode::Shift && k != 1 {
                continue;
            }
            let want = denoise(&s.view(), mode, &p, &with_path(KernelPath::Reference)).unwrap();
            let best = denoise(&s.view(), mode, &p, &with_path(KernelPath::Fast(Isa::best()))).unwrap();
            close(&best.hdr, &want.hdr, 1e-5);
            for isa in Isa::available() {
                let got = denoise(&s.view(), mode, &p, &with_path(KernelPath::Fast(isa))).unwrap();
                same_bits_or_rounding(mode, isa, &got, &best);
            }
            let par = denoise(&s.view(), mode, &p, &Exec::with_threads(2)).unwrap();
            let ser = denoise(&s.view(), mode, &p, &Exec::SERIAL).unwrap();
            assert_eq!(par.hdr, ser.hdr);
        }
    }
}

fn adaptive_small() -> FilterParams {
    FilterParams {
        adaptive: AdaptiveParams { search_radius: 3, select_radius: 2, ..Default::default() },
        ..Default::default()
    }
}

#[test]
fn adaptive_is_bitwise_the_same_for_threads_instruction_sets_and_strips() {
    let mut s = synthetic(4, 45, 19, 100);
    s.color[3 * (7 * s.w + 3)] = f32::NAN;
    s.albedo[3 * (30 * s.w + 4)] = f32::INFINITY;
    let p = adaptive_small();
    let base = denoise(&s.view(), Mode::Adaptive, &p, &Exec::SERIAL).unwrap();
    assert_eq!((base.nonfinite, base.nonfinite_aux), (1, 1));
    assert!(base.hdr.iter().all(|v| v.is_finite()));
    for threads in [2, 3, 0] {
        let r = denoise(&s.view(), Mode::Adaptive, &p, &Exec::with_threads(threads)).unwrap();
        assert_eq!(r.hdr, base.hdr, "{threads} threads");
        assert_eq!(r.choice, base.choice);
    }
    for isa in Isa::available() {
        let r = denoise(&s.view(), Mode::Adaptive, &p, &with_path(KernelPath::Fast(isa))).unwrap();
        assert_eq!(r.hdr, base.hdr, "{isa:?}");
    }
    // No band alignment is needed: every pixel's sums run in one fixed order.
    #[allow(clippy::single_range_in_vec_init)]
    for cuts in [vec![0..45], vec![0..3, 3..17, 17..45], vec![0..1, 1..44, 44..45]] {
        let (strips, _) = denoise_in_strips(&s, Mode::Adaptive, &p, &cuts);
        assert_eq!(strips.hdr, base.hdr, "{cuts:?}");
        assert_eq!((strips.nonfinite, strips.nonfinite_aux), (1, 1));
    }
}

#[test]
fn adaptive_keeps_a_constant_stack_constant() {
    // Large values too: the variance of identical frames must come out exactly 0.
    for value in [0.37, 2.5e4] {
        let mut s = synthetic(3, 12, 14, 101);
        s.color.iter_mut().for_each(|c| *c = value);
        let r = denoise(&s.view(), Mode::Adaptive, &adaptive_small(), &Exec::SERIAL).unwrap();
        close(&r.hdr, &vec![value; r.hdr.len()], 1e-6);
    }
}

#[test]
fn adaptive_on_one_frame_is_the_average() {
    let s = synthetic(1, 9, 11, 102);
    let r = denoise(&s.view(), Mode::Adaptive, &adaptive_small(), &Exec::SERIAL).unwrap();
    assert_eq!(r.hdr, average(&s.view()).0);
    assert!(r.choice.unwrap().iter().all(|c| *c as usize == adaptive::CANDIDATES - 1));
}

#[test]
fn adaptive_refuses_a_strip_without_its_halo_and_bad_parameters() {
    let s = synthetic(2, 40, 8, 103);
    let p = adaptive_small(); // halo 3 + 1 + 2 = 6
    assert_eq!(p.halo(Mode::Adaptive), 6);
    let strip = s.rows(10..30);
    let view = strip.view().strip_of(10, 40).unwrap();
    let e = denoise_rows(&view, Mode::Adaptive, &p, 1.0, 12..20, &Exec::SERIAL, Frames::Drop).unwrap_err();
    assert!(e.to_string().contains("needs input rows 6..26"), "{e}");
    assert!(denoise_rows(&view, Mode::Adaptive, &p, 1.0, 16..24, &Exec::SERIAL, Frames::Drop).is_ok());
    let bad = [
        AdaptiveParams { search_radius: params::MAX_RADIUS + 1, ..Default::default() },
        AdaptiveParams { patch_radius: 21, ..Default::default() },
        AdaptiveParams { k_c: [0.45, 0.0], ..Default::default() },
        AdaptiveParams { k_f: f32::NAN, ..Default::default() },
        AdaptiveParams { alpha: -1.0, ..Default::default() },
        AdaptiveParams { albedo_floor: 0.0, ..Default::default() },
    ];
    for a in bad {
        let p = FilterParams { adaptive: a, ..Default::default() };
        assert!(denoise(&s.view(), Mode::Adaptive, &p, &Exec::SERIAL).is_err(), "{a:?}");
    }
    assert!(bands::filter(&s.view(), Mode::Adaptive, &p, &Exec::SERIAL).is_err());
}

#[test]
fn adaptive_handles_single_rows_and_columns() {
    for (h, w) in [(1, 15), (14, 1), (1, 1), (2, 2)] {
        let s = synthetic(3, h, w, 104);
        for p in [adaptive_small(), FilterParams::default()] {
            let r = denoise(&s.view(), Mode::Adaptive, &p, &Exec::with_threads(2)).unwrap();
            assert_eq!(r.hdr.len(), h * w * 3);
            assert!(r.hdr.iter().all(|v| v.is_finite()), "{h}x{w}");
        }
    }
}

#[test]
fn per_pixel_offsets_enter_the_spatial_weight_as_documented() {
    // Two frames, every range kernel wide open: the weights are mu_d alone, with each
    // pixel's own Sobol offsets, |(p + o_k(p)) - (q + o_j(q))|^2.
    let mut s = synthetic(2, 7, 9, 3).with_sobol(11);
    s.depth.iter_mut().for_each(|d| *d = 2.0);
    let p = FilterParams { radius: 2, k_tex: 1e6, k_col: 1e6, z_max: 1e6, n_max: 1e6, ..Default::default() };
    let sigma = f64::from(p.sigma());
    let (h, w) = (s.h as i64, s.w as i64);
    for path in [KernelPath::Reference, KernelPath::Fast(Isa::best())] {
        let r = denoise(&s.view(), Mode::Shift, &p, &with_path(path)).unwrap();
        let frames = r.frames.unwrap();
        for k in 0..2_i64 {
            for (y, x) in [(0, 0), (3, 4), (6, 8)] {
                let ok = offsets::sobol_offset(11, k as u32, x as u32, y as u32);
                let (mut num, mut den) = (0.0_f64, 0.0_f64);
                for j in 0..2_i64 {
                    for qy in (y - 2).max(0)..=(y + 2).min(h - 1) {
                        for qx in (x - 2).max(0)..=(x + 2).min(w - 1) {
                            let oj = offsets::sobol_offset(11, j as u32, qx as u32, qy as u32);
                            let ex = (qx - x) as f64 + f64::from(oj[0]) - f64::from(ok[0]);
                            let ey = (qy - y) as f64 + f64::from(oj[1]) - f64::from(ok[1]);
                            let wt = (-(ex * ex + ey * ey) / (2.0 * sigma * sigma)).exp();
                            num += wt * f64::from(s.color[(((j * h + qy) * w + qx) * 3) as usize]);
                            den += wt;
                        }
                    }
                }
                let got = f64::from(frames[(((k * h + y) * w + x) * 3) as usize]);
                assert!((got - num / den).abs() <= 1e-5 * (num / den).abs(), "{path:?} k={k} ({x}, {y})");
            }
        }
    }
}

#[test]
fn per_pixel_offsets_fast_paths_match_the_reference() {
    let params = [
        FilterParams::default(),
        params_wide(),
        FilterParams { radius: 1, ..params_wide() },
        FilterParams { color_space: ColorSpace::Tonemapped, k_col: 0.3, ..Default::default() },
    ];
    for k in [1, 4, 16] {
        let s = synthetic(k, 2 * bands::BAND_ROWS + 3, 23, 90 + k as u64).with_sobol(5 + k as u32);
        for p in &params {
            let want = denoise(&s.view(), Mode::Shift, p, &with_path(KernelPath::Reference)).unwrap();
            for isa in Isa::available() {
                let got = denoise(&s.view(), Mode::Shift, p, &with_path(KernelPath::Fast(isa))).unwrap();
                close(&got.hdr, &want.hdr, 1e-5);
                close(got.frames.as_ref().unwrap(), want.frames.as_ref().unwrap(), 1e-5);
                assert_eq!(got.nonfinite, want.nonfinite);
            }
        }
        // Other offsets: another result (the offsets are used at all).
        let hammersley = denoise(
            &synthetic(k, 2 * bands::BAND_ROWS + 3, 23, 90 + k as u64).view(),
            Mode::Shift,
            &params_wide(),
            &Exec::SERIAL,
        )
        .unwrap();
        let sobol = denoise(&s.view(), Mode::Shift, &params_wide(), &Exec::SERIAL).unwrap();
        assert!(k == 1 || hammersley.hdr != sobol.hdr);
    }
}

#[test]
fn per_pixel_offsets_in_strips_and_threads_give_the_same_bits() {
    let s = synthetic(4, 3 * bands::BAND_ROWS + 7, 10, 71).with_sobol(3);
    let p = params_wide();
    let plan: Vec<_> = tiles::strips(s.h, 32, p.radius).unwrap().into_iter().map(|t| t.output).collect();
    for mode in Mode::ALL {
        let whole = denoise(&s.view(), mode, &p, &Exec::SERIAL).unwrap();
        let (strips, frames) = denoise_in_strips(&s, mode, &p, &plan);
        assert_eq!(strips.hdr, whole.hdr, "{mode:?}");
        if let Some(f) = &whole.frames {
            assert_eq!(&frames, f);
        }
        let parallel = denoise(&s.view(), mode, &p, &Exec::with_threads(3)).unwrap();
        assert_eq!(parallel.hdr, whole.hdr, "{mode:?}");
    }
}

#[test]
fn sobol_points_must_match_the_frames() {
    let s = synthetic(3, 4, 4, 1);
    let v = s.view();
    let e = v.with_sobol(1, &[0, 1]).unwrap_err();
    assert!(e.to_string().contains("offsets"), "{e}");
}

#[test]
fn crops_are_checked_and_cover_the_image() {
    let s = synthetic(2, 6, 5, 3);
    let err = |crops: &[[u32; 4]]| s.view().with_crops(crops).err().map(|e| e.to_string());
    assert!(err(&[[0, 0, 5, 6], [0, 0, 6, 6]]).unwrap().contains("outside the 5x6 image"));
    assert!(err(&[[0, 0, 5, 6], [2, 2, 2, 4]]).unwrap().contains("empty"));
    assert!(err(&[[0, 0, 5, 3], [0, 4, 5, 6]]).unwrap().contains("no frame covers pixel (0, 3)"));
    assert!(err(&[[0, 0, 5, 6]]).unwrap().contains("crops has 1 values"));
    let v = s.view().with_crops(&[[0, 0, 5, 6], [1, 2, 4, 5]]).unwrap();
    assert!(v.cropped() && v.covers(1, 1, 2) && !v.covers(1, 4, 2) && !v.covers(1, 1, 5));
    assert!(!s.view().with_crops(&[[0, 0, 5, 6], [0, 0, 5, 6]]).unwrap().cropped());
}

#[test]
fn whole_windows_change_nothing_and_the_average_counts_per_pixel() {
    let s = synthetic(4, 9, 7, 5);
    let p = FilterParams::default();
    let full = [[0, 0, 7, 9]; 4];
    let a = denoise(&s.view(), Mode::Adaptive, &p, &Exec::SERIAL).unwrap();
    let b = denoise(&s.view().with_crops(&full).unwrap(), Mode::Adaptive, &p, &Exec::SERIAL).unwrap();
    assert_eq!(a.hdr, b.hdr);
    let crops = [[0, 0, 7, 9], [0, 0, 7, 9], [0, 0, 7, 9], [2, 3, 5, 6]];
    let v = s.view().with_crops(&crops).unwrap();
    let (avg, _) = average(&v);
    for (x, y) in [(0, 0), (3, 4)] {
        let frames = if (2..5).contains(&x) && (3..6).contains(&y) { 4 } else { 3 };
        let want: f64 =
            (0..frames).map(|j| s.color[((j * 9 + y) * 7 + x) * 3] as f64).sum::<f64>() / frames as f64;
        assert!((avg[(y * 7 + x) * 3] as f64 - want).abs() < 1e-6, "pixel ({x}, {y})");
    }
    let refused = denoise(&v, Mode::Shift, &p, &Exec::SERIAL).err().unwrap().to_string();
    assert!(refused.contains("mode shift needs frames that cover the whole image"), "{refused}");
}

/// The paper's planes in parts on several threads are the one part's rows, cut at the
/// parts' rows, with the same counts.
#[test]
fn planes_in_parts_are_the_whole_cut_in_rows() {
    let mut s = synthetic(3, 11, 6, 9);
    s.color[7] = f32::NAN;
    s.albedo[3 * 6 * 11 + 4] = f32::INFINITY;
    let scale = crate::depth_scale(&s.depth);
    for mode in [Mode::Shift, Mode::NoShift] {
        for color_space in [ColorSpace::Hdr, ColorSpace::Tonemapped] {
            let p = FilterParams { radius: 2, color_space, ..FilterParams::default() };
            for out in [0..11, 3..7] {
                let whole =
                    crate::paper::planes(&s.view(), mode, &p, scale, out.clone(), &Exec::SERIAL).unwrap();
                assert_eq!(whole.len(), 1);
                let whole = &whole[0];
                for threads in [2, 3, 4] {
                    let exec = Exec::with_threads(threads);
                    let parts = crate::paper::planes(&s.view(), mode, &p, scale, out.clone(), &exec).unwrap();
                    assert_eq!(parts.len(), threads, "{mode:?} {out:?}");
                    let mut row = whole.first_row;
                    for part in &parts {
                        assert_eq!(part.first_row, row);
                        row += part.rows;
                    }
                    assert_eq!(row, whole.first_row + whole.rows);
                    let counts =
                        parts.iter().fold((0, 0), |(a, b), q| (a + q.nonfinite, b + q.nonfinite_aux));
                    assert_eq!(counts, (whole.nonfinite, whole.nonfinite_aux), "{mode:?} {out:?}");
                    assert!(counts.0 > 0 || !out.contains(&0));
                    let n = |q: &crate::paper::Planes| q.rows * q.width * q.frames;
                    for plane in 0..crate::paper::PLANES {
                        if whole.slot(plane).is_none() {
                            continue;
                        }
                        let joined: Vec<f32> =
                            parts.iter().flat_map(|q| q.plane(plane)[..n(q)].to_vec()).collect();
                        let same = joined
                            .iter()
                            .zip(&whole.plane(plane)[..n(whole)])
                            .all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(
                            same && joined.len() == n(whole),
                            "{mode:?} {out:?} plane {plane}, {threads} threads"
                        );
                    }
                }
            }
        }
    }
}
