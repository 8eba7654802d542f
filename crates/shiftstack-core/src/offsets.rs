//! Sub-pixel offsets of the frames of a stack (docs/method.md section 1).
//!
//! An offset `(ox, oy)` is in pixels, each component in [-0.5, 0.5): frame k's pixel (x, y)
//! integrates the footprint centred at `(x + 0.5 + ox, y + 0.5 + oy)` of the common image plane.

use crate::error::{param, Result};

/// Largest number of frames a stack may have; far beyond any practical stack, it bounds the
/// K * K weight tables before anything is allocated.
pub const MAX_FRAMES: usize = 4096;

/// Van der Corput radical inverse in base 2 of `i`, in [0, 1).
pub fn radical_inverse_base2(i: u32) -> f64 {
    f64::from(i.reverse_bits()) / 4_294_967_296.0
}

fn check_count(k: usize) -> Result<()> {
    if k == 0 {
        return Err(param("frames", "a stack needs at least one frame (K = 0)"));
    }
    if k > MAX_FRAMES {
        return Err(param("frames", format!("K = {k} is more than the supported {MAX_FRAMES} frames")));
    }
    Ok(())
}

/// The K-point Hammersley set, centred: `o_k = (k / K, radical_inverse_base2(k)) - 0.5`.
pub fn hammersley(k: usize) -> Result<Vec<[f64; 2]>> {
    check_count(k)?;
    Ok((0..k).map(|i| [i as f64 / k as f64 - 0.5, radical_inverse_base2(i as u32) - 0.5]).collect())
}

/// K zero offsets: the paper's limiting case without shifts (section 6).
pub fn none(k: usize) -> Result<Vec<[f64; 2]>> {
    check_count(k)?;
    Ok(vec![[0.0, 0.0]; k])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radical_inverse_first_values() {
        let got: Vec<f64> = (0..8).map(radical_inverse_base2).collect();
        assert_eq!(got, vec![0.0, 0.5, 0.25, 0.75, 0.125, 0.625, 0.375, 0.875]);
    }

    #[test]
    fn hammersley_four() {
        let h = hammersley(4).unwrap();
        assert_eq!(h, vec![[-0.5, -0.5], [-0.25, 0.0], [0.0, -0.25], [0.25, 0.25]]);
    }

    #[test]
    fn hammersley_in_range_and_distinct() {
        let h = hammersley(64).unwrap();
        for o in &h {
            assert!(o[0] >= -0.5 && o[0] < 0.5 && o[1] >= -0.5 && o[1] < 0.5);
        }
        let mut ys: Vec<f64> = h.iter().map(|o| o[1]).collect();
        ys.sort_by(|a, b| a.partial_cmp(b).unwrap());
        ys.dedup();
        assert_eq!(ys.len(), 64);
    }

    #[test]
    fn zero_frames_is_an_error() {
        assert!(hammersley(0).is_err());
        assert!(none(0).is_err());
        assert!(none(MAX_FRAMES + 1).is_err());
        assert_eq!(none(3).unwrap(), vec![[0.0, 0.0]; 3]);
    }
}
