//! Non-local means weights with the two-buffer variance correction of Rousselle et al.
//! (2012), as NFOR uses them: the distance of pixel p to its neighbour q = p + (dx, dy) is,
//! per channel, ((g_p - g_q)^2 - (v_p + min(v_p, v_q))) / (eps + k^2 (v_p + v_q)) with
//! v = variance * var_scale, clamped to DIST_MAX, averaged over the (2f+1)^2 patch positions
//! t for which both p + t and q + t lie inside the image; the weight is exp(-max(mean, 0)).

use super::plane::Plane;

const EPS: f64 = 1e-7;
const DIST_MAX: f64 = 1e4;
/// The weight of a pixel to itself, at least (it is 1 unless the distance clamps).
const CENTER_MIN: f64 = 1e-4;

/// A guide image, its per-pixel variance and the NL-means parameters.
pub(crate) struct Nlm<'a> {
    pub guide: &'a Plane,
    pub var: &'a Plane,
    pub var_scale: f32,
    pub k: f32,
    pub f: usize,
}

/// Reused buffers of `Nlm::weights`. The weights are computed and kept in float64: the
/// regression's normal equations of nearly collinear features amplify their rounding.
#[derive(Default)]
pub(crate) struct Scratch {
    dist: Vec<f64>,
    valid: Vec<f64>,
    hsum: Vec<f64>,
    hcount: Vec<f64>,
}

impl Nlm<'_> {
    /// Per-channel weights of the pixels of rows y0..y1 (row-major, channels interleaved)
    /// against their neighbour at (dx, dy); 0 where the neighbour is outside the image.
    pub fn weights(&self, y0: usize, y1: usize, dx: isize, dy: isize, out: &mut Vec<f64>, s: &mut Scratch) {
        let (w, h, c, f) = (self.guide.w, self.guide.h, self.guide.c, self.f);
        let ra = y0.saturating_sub(f);
        let rb = (y1 + f).min(h);
        let rows = rb - ra;
        s.dist.clear();
        s.dist.resize(rows * w * c, 0.0);
        s.valid.clear();
        s.valid.resize(rows * w, 0.0);
        let k2 = f64::from(self.k) * f64::from(self.k);
        let scale = f64::from(self.var_scale);
        for r in ra..rb {
            let qy = r as isize + dy;
            if qy < 0 || qy >= h as isize {
                continue;
            }
            for x in 0..w {
                let qx = x as isize + dx;
                if qx < 0 || qx >= w as isize {
                    continue;
                }
                let p = (r * w + x) * c;
                let q = (qy as usize * w + qx as usize) * c;
                let o = ((r - ra) * w + x) * c;
                for ch in 0..c {
                    let vp = f64::from(self.var.data[p + ch]) * scale;
                    let vq = f64::from(self.var.data[q + ch]) * scale;
                    let diff = f64::from(self.guide.data[p + ch]) - f64::from(self.guide.data[q + ch]);
                    let d = (diff * diff - (vp + vp.min(vq))) / (EPS + k2 * (vp + vq));
                    s.dist[o + ch] = d.min(DIST_MAX);
                }
                s.valid[(r - ra) * w + x] = 1.0;
            }
        }
        // Horizontal box sums of the distances and of the valid positions.
        s.hsum.clear();
        s.hsum.resize(rows * w * c, 0.0);
        s.hcount.clear();
        s.hcount.resize(rows * w, 0.0);
        for r in 0..rows {
            for x in 0..w {
                let (xa, xb) = (x.saturating_sub(f), (x + f + 1).min(w));
                let mut n = 0.0;
                for t in xa..xb {
                    n += s.valid[r * w + t];
                }
                s.hcount[r * w + x] = n;
                for ch in 0..c {
                    let mut sum = 0.0;
                    for t in xa..xb {
                        sum += s.dist[(r * w + t) * c + ch];
                    }
                    s.hsum[(r * w + x) * c + ch] = sum;
                }
            }
        }
        out.clear();
        out.resize((y1 - y0) * w * c, 0.0);
        let centre = dx == 0 && dy == 0;
        for y in y0..y1 {
            let (ya, yb) = (y.saturating_sub(f).max(ra), (y + f + 1).min(rb));
            for x in 0..w {
                if s.valid[(y - ra) * w + x] == 0.0 {
                    continue;
                }
                let mut n = 0.0;
                for t in ya..yb {
                    n += s.hcount[(t - ra) * w + x];
                }
                for ch in 0..c {
                    let mut sum = 0.0;
                    for t in ya..yb {
                        sum += s.hsum[((t - ra) * w + x) * c + ch];
                    }
                    let mut wt = (-(sum / n).max(0.0)).exp();
                    if centre {
                        wt = wt.max(CENTER_MIN);
                    }
                    out[((y - y0) * w + x) * c + ch] = wt;
                }
            }
        }
    }
}
