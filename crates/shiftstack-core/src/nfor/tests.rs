use super::nlmeans::{Nlm, Scratch};
use super::plane::Plane;
use super::regression::solve;
use super::*;
use crate::tests::Rng;

fn normal_equations(rows: &[Vec<f64>], y: &[[f64; 3]]) -> (Vec<f64>, Vec<[f64; 3]>) {
    let n = rows[0].len();
    let mut a = vec![0.0; n * n];
    let mut b = vec![[0.0; 3]; n];
    for (r, yv) in rows.iter().zip(y) {
        for s in 0..n {
            for t in 0..n {
                a[s * n + t] += r[s] * r[t];
            }
            for ch in 0..3 {
                b[s][ch] += r[s] * yv[ch];
            }
        }
    }
    (a, b)
}

fn fitted(rows: &[Vec<f64>], x: &[[f64; 3]]) -> Vec<[f64; 3]> {
    rows.iter().map(|r| std::array::from_fn(|ch| r.iter().zip(x).map(|(v, c)| v * c[ch]).sum())).collect()
}

#[test]
fn solve_recovers_exact_coefficients() {
    let mut g = Rng(7);
    let rows: Vec<Vec<f64>> = (0..40).map(|_| (0..5).map(|_| f64::from(g.next()) - 0.5).collect()).collect();
    let truth: Vec<[f64; 3]> = (0..5).map(|i| [i as f64, 1.0 - i as f64, 0.5 * i as f64]).collect();
    let y = fitted(&rows, &truth);
    let (mut a, mut b) = normal_equations(&rows, &y);
    solve(5, &mut a, &mut b);
    for (got, want) in b.iter().zip(&truth) {
        for ch in 0..3 {
            assert!((got[ch] - want[ch]).abs() < 1e-9, "{got:?} vs {want:?}");
        }
    }
}

#[test]
fn solve_leaves_out_dependent_and_empty_columns_with_the_same_fit() {
    let mut g = Rng(11);
    let base: Vec<Vec<f64>> = (0..30).map(|_| (0..3).map(|_| f64::from(g.next())).collect()).collect();
    let y: Vec<[f64; 3]> =
        (0..30).map(|_| [f64::from(g.next()), f64::from(g.next()), f64::from(g.next())]).collect();
    // Columns: the three, twice the first, all zeros.
    let wide: Vec<Vec<f64>> = base.iter().map(|r| vec![r[0], r[1], r[2], 2.0 * r[0], 0.0]).collect();
    let (mut a3, mut b3) = normal_equations(&base, &y);
    solve(3, &mut a3, &mut b3);
    let (mut a5, mut b5) = normal_equations(&wide, &y);
    solve(5, &mut a5, &mut b5);
    assert_eq!(b5[4], [0.0; 3]);
    for (p, q) in fitted(&base, &b3).iter().zip(&fitted(&wide, &b5)) {
        for ch in 0..3 {
            assert!((p[ch] - q[ch]).abs() < 1e-9);
        }
    }
}

#[test]
fn weights_are_one_on_a_flat_guide_and_zero_outside() {
    let g = Plane::new(5, 4, 3, vec![0.3; 60]);
    let v = Plane::new(5, 4, 3, vec![0.0; 60]);
    let nlm = Nlm { guide: &g, var: &v, var_scale: 2.0, k: 0.5, f: 1 };
    let (mut out, mut s) = (Vec::new(), Scratch::default());
    nlm.prepare().weights(0, 4, 2, -1, &mut out, &mut s);
    for y in 0..4 {
        for x in 0..5 {
            let inside = x + 2 < 5 && y >= 1;
            for ch in 0..3 {
                assert_eq!(out[(y * 5 + x) * 3 + ch], if inside { 1.0 } else { 0.0 }, "({x}, {y})");
            }
        }
    }
}

#[test]
fn a_larger_difference_weighs_less_and_variance_forgives_it() {
    let mut d = vec![0.0; 9];
    d[4] = 1.0;
    let g = Plane::new(3, 3, 1, d);
    let quiet = Plane::new(3, 3, 1, vec![0.0; 9]);
    let noisy = Plane::new(3, 3, 1, vec![0.5; 9]);
    let (mut out, mut s) = (Vec::new(), Scratch::default());
    Nlm { guide: &g, var: &quiet, var_scale: 1.0, k: 1.0, f: 0 }
        .prepare()
        .weights(1, 2, 1, 0, &mut out, &mut s);
    let strict = out[1];
    Nlm { guide: &g, var: &noisy, var_scale: 1.0, k: 1.0, f: 0 }
        .prepare()
        .weights(1, 2, 1, 0, &mut out, &mut s);
    let lenient = out[1];
    assert!(strict < 1e-3 && lenient > 0.5, "{strict} {lenient}");
}

fn input_of(
    w: usize,
    h: usize,
    seed: u64,
    noise: f32,
    signal: impl Fn(f32, f32, f32) -> [f32; 3],
) -> Vec<Vec<f32>> {
    let mut g = Rng(seed);
    let mut bufs = vec![Vec::new(); 6];
    for y in 0..h {
        for x in 0..w {
            let feat = [(x as f32 * 0.37).sin(), if x + y > (w + h) / 2 { 1.0 } else { 0.0 }];
            let c = signal(x as f32, y as f32, feat[0] + 2.0 * feat[1]);
            for half in 0..2 {
                for ch in c {
                    bufs[half].push(ch + noise * (g.next() - 0.5));
                }
                for f in feat {
                    bufs[3 + half].push(f);
                }
            }
            bufs[2].extend([noise * noise / 24.0; 3]);
            bufs[5].extend([0.0; 2]);
        }
    }
    bufs
}

fn run(w: usize, h: usize, b: &[Vec<f32>], threads: usize) -> Result<Vec<f32>> {
    let input = NforInput {
        width: w,
        height: h,
        color_a: &b[0],
        color_b: &b[1],
        color_var: &b[2],
        features: 2,
        feature_a: &b[3],
        feature_b: &b[4],
        feature_var: &b[5],
    };
    nfor(&input, &Exec::with_threads(threads)).map(|r| r.color)
}

#[test]
fn a_colour_linear_in_position_and_features_comes_back_exactly() {
    let (w, h) = (23, 17);
    let signal = |x: f32, y: f32, f: f32| [0.2 + 0.01 * x, 0.5 - 0.02 * y + 0.1 * f, 0.3 * f + 0.4];
    let b = input_of(w, h, 3, 0.0, signal);
    let out = run(w, h, &b, 1).unwrap();
    for (got, want) in out.iter().zip(&b[0]) {
        assert!((got - want).abs() < 2e-4, "{got} vs {want}");
    }
}

#[test]
fn noise_is_reduced_and_threads_give_the_same_bits() {
    let (w, h) = (29, 21);
    let signal = |x: f32, _y: f32, f: f32| [0.5 + 0.2 * f, 0.4 + 0.003 * x, 0.6];
    let b = input_of(w, h, 5, 0.4, signal);
    let clean = input_of(w, h, 5, 0.0, signal);
    let out = run(w, h, &b, 1).unwrap();
    let err = |img: &[f32]| img.iter().zip(&clean[0]).map(|(a, c)| (a - c).powi(2)).sum::<f32>();
    let mean: Vec<f32> = b[0].iter().zip(&b[1]).map(|(a, c)| 0.5 * (a + c)).collect();
    assert!(err(&out) < 0.2 * err(&mean), "{} vs {}", err(&out), err(&mean));
    assert_eq!(run(w, h, &b, 2).unwrap(), out);
    assert_eq!(run(w, h, &b, 3).unwrap(), out);
}

#[test]
fn bad_input_is_a_typed_error() {
    let (w, h) = (6, 5);
    let mut b = input_of(w, h, 1, 0.1, |_, _, _| [0.5; 3]);
    assert!(run(w, h, &b, 1).is_ok());
    b[1].pop();
    assert!(matches!(run(w, h, &b, 1), Err(Error::BufferSize { buffer: "color_b", .. })));
    b[1].push(f32::NAN);
    assert!(matches!(run(w, h, &b, 1), Err(Error::Parameter { name: "color_b", .. })));
    b[1].pop();
    b[1].push(0.5);
    b[5][3] = -1.0;
    let e = run(w, h, &b, 1).unwrap_err();
    assert!(e.to_string().contains("negative"), "{e}");
    assert!(matches!(run(0, h, &b, 1), Err(Error::Dimension(_))));
}

#[test]
fn a_column_that_varies_only_where_weights_vanish_is_empty() {
    // Ten rows of weight 1 where the feature is 0, one of weight 1e-310 where it is 1:
    // normalising that column would overflow to infinity and NaN.
    let w_tiny = 1e-310;
    let mut a = vec![10.0 + w_tiny, w_tiny, w_tiny, w_tiny];
    let mut b = vec![[5.0, 5.0, 5.0], [0.0; 3]];
    solve(2, &mut a, &mut b);
    assert_eq!(b[1], [0.0; 3]);
    assert!(b[0].iter().all(|v| (v - 0.5).abs() < 1e-12), "{b:?}");
}

#[test]
fn a_light_smaller_than_a_pixel_leaves_no_negative_value() {
    // A dim, noisy scene with one pixel a thousand times brighter, seen by one half only
    // and at its edge by its neighbours: the windows' planes around it tilt below zero.
    let (w, h) = (25, 19);
    let mut b = input_of(w, h, 9, 0.2, |_, _, f| [0.3 + 0.05 * f, 0.3, 0.3]);
    let spike = (9 * w + 12) * 3;
    for ch in 0..3 {
        b[0][spike + ch] = 1600.0;
        b[1][spike + ch] = 0.0;
        b[0][spike + 3 + ch] = 90.0;
        b[2][spike + ch] = 1600.0 * 1600.0 / 8.0;
        b[2][spike + 3 + ch] = 90.0 * 90.0 / 8.0;
    }
    let out = run(w, h, &b, 1).unwrap();
    assert!(out.iter().all(|v| *v >= 0.0), "min {}", out.iter().copied().fold(f32::INFINITY, f32::min));
}

#[test]
fn a_crop_with_the_halo_gives_the_whole_images_bits_inside_it() {
    assert_eq!(HALO, 65);
    let (w, h) = (12, 2 * HALO + 24);
    let signal = |x: f32, y: f32, f: f32| [0.5 + 0.2 * f, 0.4 + 0.003 * x + 0.01 * (y * 0.3).sin(), 0.6];
    let b = input_of(w, h, 9, 0.4, signal);
    let whole = run(w, h, &b, 2).unwrap();
    // a crop that drops the last row, and one that drops the first: inside the halo from
    // the cut, the same bits
    let channels = [3, 3, 3, 2, 2, 2];
    for (y0, y1) in [(0, h - 1), (1, h)] {
        let crop: Vec<Vec<f32>> =
            b.iter().zip(channels).map(|(buf, c)| buf[y0 * w * c..y1 * w * c].to_vec()).collect();
        let part = run(w, y1 - y0, &crop, 2).unwrap();
        let (lo, hi) = (if y0 > 0 { y0 + HALO } else { 0 }, if y1 < h { y1 - HALO } else { h });
        assert_eq!(&part[(lo - y0) * w * 3..(hi - y0) * w * 3], &whole[lo * w * 3..hi * w * 3]);
        // and the crop's edge does reach into the halo: without it the rows differ
        let edge = if y0 > 0 { y0 } else { y1 - 1 };
        assert_ne!(
            &part[(edge - y0) * w * 3..(edge - y0 + 1) * w * 3],
            &whole[edge * w * 3..(edge + 1) * w * 3]
        );
    }
}
