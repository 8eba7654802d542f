//! NFOR's collaborative first-order regression (Bitterli et al. 2016, section 4): at every
//! pixel p, a weighted least-squares fit of the colour over its (2r+1)^2 window on the
//! features [1, qx - px, qy - py, f_i(q) - f_i(p)], with NL-means weights (the minimum over
//! the guide's channels); the fitted values of every window are then averaged into each of
//! its pixels with the same weights.

use super::nlmeans::{Nlm, Scratch};
use super::plane::Plane;
use super::STRIP_ROWS;
use crate::error::Result;
use crate::util::exec::Exec;

/// A pivot smaller than this (of the column-normalised normal equations) drops its
/// column: less than 1% of the feature's variation in that window is independent of the
/// columns already taken. A smaller bound fits float rounding of nearly collinear
/// features (the three albedo channels of a grey surface) and makes the fit unstable.
pub(crate) const PIVOT_MIN: f64 = 1e-4;
/// The relative size below which a column counts as empty (see `solve`).
pub(crate) const EMPTY: f64 = 1e-24;
/// Feature columns at most (three fixed: constant, x, y).
pub(crate) const MAX_COLUMNS: usize = 3 + super::MAX_FEATURES;

/// Solves the normal equations `a x = b` (a: n x n symmetric positive semi-definite,
/// row-major; b: n x 3) by a Cholesky factorisation with symmetric pivoting on the columns
/// normalised to a unit diagonal; columns whose remaining pivot is below PIVOT_MIN are
/// left out (their coefficients are 0). The fitted values are those of least squares on
/// the columns kept.
pub(crate) fn solve(n: usize, a: &mut [f64], b: &mut [[f64; 3]]) {
    // A column whose weighted size is below EMPTY of the largest is empty (its values
    // vary only where the weights vanish): normalising it would overflow.
    let largest = (0..n).map(|i| a[i * n + i]).fold(0.0, f64::max);
    let mut scale = [0.0f64; MAX_COLUMNS];
    for i in 0..n {
        let d = a[i * n + i];
        scale[i] = if d > EMPTY * largest { 1.0 / d.sqrt() } else { 0.0 };
    }
    for i in 0..n {
        for j in 0..n {
            a[i * n + j] *= scale[i] * scale[j];
        }
        for v in &mut b[i] {
            *v *= scale[i];
        }
    }
    let mut perm: [usize; MAX_COLUMNS] = std::array::from_fn(|i| i);
    let mut rank = 0;
    while rank < n {
        let j = rank;
        // The largest remaining pivot, the first column of equal ones (the order decides
        // which of nearly collinear columns stays).
        let mut m = j;
        for t in j + 1..n {
            let (pt, pm) = (a[t * n + t], a[m * n + m]);
            if pt > pm || (pt == pm && perm[t] < perm[m]) {
                m = t;
            }
        }
        if a[m * n + m] < PIVOT_MIN {
            break;
        }
        if m != j {
            for t in 0..n {
                a.swap(j * n + t, m * n + t);
            }
            for t in 0..n {
                a.swap(t * n + j, t * n + m);
            }
            b.swap(j, m);
            perm.swap(j, m);
        }
        let l = a[j * n + j].sqrt();
        a[j * n + j] = l;
        for i in j + 1..n {
            a[i * n + j] /= l;
        }
        for i in j + 1..n {
            for t in j + 1..=i {
                let v = a[i * n + j] * a[t * n + j];
                a[i * n + t] -= v;
                a[t * n + i] = a[i * n + t];
            }
        }
        rank += 1;
    }
    // L y = b, then L^T x = y, on the columns kept.
    for i in 0..rank {
        for t in 0..i {
            let (l, bt) = (a[i * n + t], b[t]);
            for (v, u) in b[i].iter_mut().zip(bt) {
                *v -= l * u;
            }
        }
        for v in &mut b[i] {
            *v /= a[i * n + i];
        }
    }
    for i in (0..rank).rev() {
        for t in i + 1..rank {
            let (l, bt) = (a[t * n + i], b[t]);
            for (v, u) in b[i].iter_mut().zip(bt) {
                *v -= l * u;
            }
        }
        for v in &mut b[i] {
            *v /= a[i * n + i];
        }
    }
    let mut x = [[0.0f64; 3]; MAX_COLUMNS];
    for i in 0..rank {
        x[perm[i]] = b[i];
    }
    for i in 0..n {
        b[i] = x[i].map(|v| v * scale[i]);
    }
}

/// The collaborative regression of `image` (3 channels) on `features`, with the weights
/// of `nlm` over windows of radius `r`.
pub(crate) fn regress(image: &Plane, features: &Plane, nlm: &Nlm, r: usize, exec: &Exec) -> Result<Plane> {
    let (w, h) = (image.w, image.h);
    let nf = features.c;
    let n = 3 + nf;
    let side = 2 * r + 1;
    let strips = h.div_ceil(STRIP_ROWS);
    // Each strip's fitted values land in its rows and r rows either side: 3 colour sums
    // and the weight per pixel, summed over the strips in order afterwards.
    let mut acc: Vec<Vec<f64>> = vec![Vec::new(); strips];
    let items: Vec<&mut Vec<f64>> = acc.iter_mut().collect();
    let ri = r as isize;
    exec.for_each_task(
        items,
        || (Scratch::default(), Vec::new(), Vec::new()),
        |(scratch, wts, ch_wts), i, dst| {
            let y0 = i * STRIP_ROWS;
            let y1 = (y0 + STRIP_ROWS).min(h);
            let ya = y0.saturating_sub(r);
            let yb = (y1 + r).min(h);
            dst.clear();
            dst.resize((yb - ya) * w * 4, 0.0);
            let px = (y1 - y0) * w;
            let gc = nlm.guide.c;
            wts.clear();
            wts.resize(side * side * px, 0.0f64);
            for (o, (dy, dx)) in (-ri..=ri).flat_map(|dy| (-ri..=ri).map(move |dx| (dy, dx))).enumerate() {
                nlm.weights(y0, y1, dx, dy, ch_wts, scratch);
                for (p, wt) in wts[o * px..(o + 1) * px].iter_mut().enumerate() {
                    *wt = ch_wts[p * gc..(p + 1) * gc].iter().copied().fold(f64::INFINITY, f64::min);
                }
            }
            let mut a = vec![0.0f64; n * n];
            let mut b = vec![[0.0f64; 3]; n];
            let mut row = [0.0f64; MAX_COLUMNS];
            for y in y0..y1 {
                let (wy0, wy1) = (y.saturating_sub(r), (y + r + 1).min(h));
                for x in 0..w {
                    let (wx0, wx1) = (x.saturating_sub(r), (x + r + 1).min(w));
                    let p = (y - y0) * w + x;
                    let fp = &features.data[(y * w + x) * nf..(y * w + x + 1) * nf];
                    a.fill(0.0);
                    b.iter_mut().for_each(|v| *v = [0.0; 3]);
                    let fill_row = |row: &mut [f64; MAX_COLUMNS], qx: usize, qy: usize| {
                        row[0] = 1.0;
                        row[1] = qx as f64 - x as f64;
                        row[2] = qy as f64 - y as f64;
                        let fq = &features.data[(qy * w + qx) * nf..(qy * w + qx + 1) * nf];
                        for t in 0..nf {
                            row[3 + t] = f64::from(fq[t]) - f64::from(fp[t]);
                        }
                    };
                    // Calls `f(qx, qy, weight)` for the window's pixels of non-zero weight.
                    let window = |f: &mut dyn FnMut(usize, usize, f64)| {
                        for qy in wy0..wy1 {
                            for qx in wx0..wx1 {
                                let wt = wts[((qy + r - y) * side + (qx + r - x)) * px + p];
                                if wt != 0.0 {
                                    f(qx, qy, wt);
                                }
                            }
                        }
                    };
                    window(&mut |qx, qy, wt| {
                        fill_row(&mut row, qx, qy);
                        let col = &image.data[(qy * w + qx) * 3..(qy * w + qx + 1) * 3];
                        for s in 0..n {
                            let ws = wt * row[s];
                            for t in s..n {
                                a[s * n + t] += ws * row[t];
                            }
                            for ch in 0..3 {
                                b[s][ch] += ws * f64::from(col[ch]);
                            }
                        }
                    });
                    for s in 0..n {
                        for t in 0..s {
                            a[s * n + t] = a[t * n + s];
                        }
                    }
                    solve(n, &mut a, &mut b);
                    window(&mut |qx, qy, wt| {
                        fill_row(&mut row, qx, qy);
                        let d = ((qy - ya) * w + qx) * 4;
                        for ch in 0..3 {
                            let fit: f64 = (0..n).map(|s| row[s] * b[s][ch]).sum();
                            dst[d + ch] += wt * fit;
                        }
                        dst[d + 3] += wt;
                    });
                }
            }
        },
    )?;
    let mut sum = vec![0.0f64; w * h * 4];
    for (i, part) in acc.iter().enumerate() {
        let ya = (i * STRIP_ROWS).saturating_sub(r);
        for (s, v) in sum[ya * w * 4..ya * w * 4 + part.len()].iter_mut().zip(part) {
            *s += *v;
        }
    }
    let out =
        sum.chunks_exact(4).flat_map(|v| [v[0] / v[3], v[1] / v[3], v[2] / v[3]].map(|x| x as f32)).collect();
    Ok(Plane::new(w, h, 3, out))
}
