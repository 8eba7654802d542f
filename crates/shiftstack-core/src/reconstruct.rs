//! Reconstruction (METHOD.md section 3): tone-map every filtered frame, then average
//! (LDR); or average in HDR.

use crate::error::Result;
use crate::exec::Exec;
use crate::tonemap::Tonemap;

/// Mean over the K frames of `frames` (K, H*W*3) after `map`, one output row at a time:
/// each frame's row is mapped into a buffer (a loop that vectorises), then added in f64,
/// frame by frame in order.
fn mean_of_frames(
    frames: &[f32],
    k: usize,
    row_len: usize,
    exec: &Exec,
    map: impl Fn(&[f32], &mut [f32]) + Sync + Send,
) -> Result<Vec<f32>> {
    let n = frames.len() / k;
    let mut out = vec![0.0_f32; n];
    exec.for_each_row(&mut out, row_len, |row, dst| {
        let start = row * row_len;
        if k == 1 {
            // The mean of one value is that value (f32 -> f64 -> f32 is exact).
            map(&frames[start..][..dst.len()], dst);
            return;
        }
        let mut mapped = vec![0.0_f32; dst.len()];
        let mut sum = vec![0.0_f64; dst.len()];
        for f in 0..k {
            map(&frames[f * n + start..][..dst.len()], &mut mapped);
            for (s, &v) in sum.iter_mut().zip(&mapped) {
                *s += f64::from(v);
            }
        }
        for (d, s) in dst.iter_mut().zip(&sum) {
            *d = (s / k as f64) as f32;
        }
    })?;
    Ok(out)
}

/// `(1/K) sum_k T(F_k)`: the paper's LDR output.
pub fn mean_tonemapped(
    frames: &[f32],
    k: usize,
    width: usize,
    tonemap: &Tonemap,
    exec: &Exec,
) -> Result<Vec<f32>> {
    mean_of_frames(frames, k, width * 3, exec, |src, dst| tonemap.map_slice(src, dst))
}

/// `(1/K) sum_k F_k`: the HDR output.
pub fn mean_hdr(frames: &[f32], k: usize, width: usize, exec: &Exec) -> Result<Vec<f32>> {
    mean_of_frames(frames, k, width * 3, exec, |src, dst| dst.copy_from_slice(src))
}
