//! The NL-means filter: each channel the weighted mean of its (2r+1)^2 window, with the
//! per-channel weights of `Nlm`.

use super::nlmeans::{Nlm, Scratch};
use super::plane::Plane;
use super::STRIP_ROWS;
use crate::error::Result;
use crate::util::exec::Exec;

pub(crate) fn nl_means(image: &Plane, nlm: &Nlm, r: usize, exec: &Exec) -> Result<Plane> {
    let (w, h, c) = (image.w, image.h, image.c);
    debug_assert!(nlm.guide.c == c && nlm.guide.w == w && nlm.guide.h == h);
    let mut out = vec![0.0f32; w * h * c];
    let strips: Vec<&mut [f32]> = out.chunks_mut(STRIP_ROWS * w * c).collect();
    let ri = r as isize;
    exec.for_each_task(
        strips,
        || (Scratch::default(), Vec::new()),
        |(scratch, wts), i, dst| {
            let y0 = i * STRIP_ROWS;
            let y1 = y0 + dst.len() / (w * c);
            let mut sum = vec![0.0f64; dst.len()];
            let mut wsum = vec![0.0f64; dst.len()];
            for dy in -ri..=ri {
                for dx in -ri..=ri {
                    nlm.weights(y0, y1, dx, dy, wts, scratch);
                    for y in y0..y1 {
                        let qy = y as isize + dy;
                        if qy < 0 || qy >= h as isize {
                            continue;
                        }
                        for x in 0..w {
                            let qx = x as isize + dx;
                            if qx < 0 || qx >= w as isize {
                                continue;
                            }
                            let o = ((y - y0) * w + x) * c;
                            let q = (qy as usize * w + qx as usize) * c;
                            for ch in 0..c {
                                let wt = wts[o + ch];
                                sum[o + ch] += wt * f64::from(image.data[q + ch]);
                                wsum[o + ch] += wt;
                            }
                        }
                    }
                }
            }
            for ((v, s), n) in dst.iter_mut().zip(&sum).zip(&wsum) {
                *v = (s / n) as f32;
            }
        },
    )?;
    Ok(Plane::new(w, h, c, out))
}
