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

/// Frame offsets of a stack: one per frame, or per pixel (docs/method.md section 1).
#[derive(Debug, Clone, Copy)]
pub enum Offsets<'a> {
    /// One offset per frame, shared by all its pixels (a camera shift): `[k]` of (x, y).
    Frames(&'a [[f32; 2]]),
    /// Per pixel: frame k's offset at pixel (x, y) is point `points[k]` of the scrambled
    /// Sobol sequence of that pixel ([`sobol_offset`] with `seed`).
    Sobol { seed: u32, points: &'a [u32] },
}

impl Offsets<'_> {
    /// Frame `k`'s offset at pixel (x, y), in image coordinates.
    #[inline]
    pub fn at(&self, k: usize, x: usize, y: usize) -> [f32; 2] {
        match self {
            Offsets::Frames(o) => o[k],
            Offsets::Sobol { seed, points } => sobol_offset(*seed, points[k], x as u32, y as u32),
        }
    }

    /// Whether offsets differ from pixel to pixel.
    pub fn per_pixel(&self) -> bool {
        matches!(self, Offsets::Sobol { .. })
    }

    /// Frames described.
    pub fn len(&self) -> usize {
        match self {
            Offsets::Frames(o) => o.len(),
            Offsets::Sobol { points, .. } => points.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// Point `i` of the base-2 Sobol sequence's second dimension, as 32 bits: the XOR of the
/// direction numbers of `i`'s set bits, v_0 = 2^31 and v_(b+1) = v_b ^ (v_b >> 1) (the
/// primitive polynomial x + 1). With the radical inverse as first dimension, the first 2^m
/// points of the pair form a (0, m, 2)-net: each of the 2^m elementary intervals of every
/// shape holds one point.
pub fn sobol_dim1_bits(mut i: u32) -> u32 {
    let (mut v, mut out) = (1_u32 << 31, 0_u32);
    while i != 0 {
        if i & 1 == 1 {
            out ^= v;
        }
        i >>= 1;
        v ^= v >> 1;
    }
    out
}

/// A 32-bit integer hash with full avalanche (the finaliser of MurmurHash3).
#[inline]
pub fn mix32(mut h: u32) -> u32 {
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^ (h >> 16)
}

/// Owen scrambling of the 32-bit fraction `x` with `seed`, the hash-based nested uniform
/// scramble of Laine and Karras (2011; the form of Burley 2020): in bit-reversed order, an
/// addition and products with even constants carry information only towards higher bits,
/// so each bit of the fraction is flipped by a function of the bits above it (and the
/// seed). A (0, m, 2)-net stays a (0, m, 2)-net, and each point becomes uniform on [0, 1).
#[inline]
pub fn owen_scramble(x: u32, seed: u32) -> u32 {
    let mut v = x.reverse_bits().wrapping_add(seed);
    v ^= v.wrapping_mul(0x6c50_b47c);
    v ^= v.wrapping_mul(0xb82f_1e52);
    v ^= v.wrapping_mul(0xc7af_e638);
    v ^= v.wrapping_mul(0x8d22_f6e6);
    v.reverse_bits()
}

/// The scrambling seeds of pixel (x, y)'s two dimensions under a stack's `seed` (the same
/// for every frame of the pixel).
#[inline]
pub fn pixel_seeds(seed: u32, x: u32, y: u32) -> [u32; 2] {
    let h = mix32(seed ^ mix32(x.wrapping_mul(0x8da6_b343) ^ mix32(y.wrapping_mul(0xd816_3841))));
    [mix32(h ^ 0x68e3_1da4), mix32(h ^ 0xb529_7a4d)]
}

/// 32 fraction bits as an offset in [-0.5, 0.5), exact in f32 (24 bits kept).
#[inline]
fn centred(bits: u32) -> f32 {
    (bits >> 8) as f32 * (1.0 / 16_777_216.0) - 0.5
}

/// Frame offset of point `i` of pixel (x, y)'s own Owen-scrambled Sobol (0, 2)-sequence, in
/// pixels: `(owen(radical_inverse(i)), owen(sobol_dim1(i))) - 0.5`, each dimension scrambled
/// with its own seed from the stack's `seed` and the pixel. The first K points of every
/// pixel are stratified (a (0, m, 2)-net for K = 2^m), and no two pixels share them.
pub fn sobol_offset(seed: u32, i: u32, x: u32, y: u32) -> [f32; 2] {
    scrambled_offset(sobol_point_bits(i), pixel_seeds(seed, x, y))
}

/// Point `i` of the unscrambled (0, 2)-sequence as two 32-bit fractions.
#[inline]
pub fn sobol_point_bits(i: u32) -> [u32; 2] {
    [i.reverse_bits(), sobol_dim1_bits(i)]
}

/// A point's fractions (`sobol_point_bits`) scrambled with a pixel's seeds
/// (`pixel_seeds`), as an offset: [`sobol_offset`] in two steps, for rows of many frames.
#[inline]
pub fn scrambled_offset(bits: [u32; 2], seeds: [u32; 2]) -> [f32; 2] {
    [centred(owen_scramble(bits[0], seeds[0])), centred(owen_scramble(bits[1], seeds[1]))]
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
    fn sobol_dim1_first_values() {
        // The second dimension in natural (not Gray-code) order: v_2 = 5/8 for i = 4.
        let got: Vec<f64> = (0..8).map(|i| f64::from(sobol_dim1_bits(i)) / 4_294_967_296.0).collect();
        assert_eq!(got, vec![0.0, 0.5, 0.75, 0.25, 0.625, 0.125, 0.375, 0.875]);
    }

    /// Every elementary interval of a (0, m, 2)-net holds exactly one of its 2^m points.
    fn is_net(points: &[[f32; 2]], m: u32) -> bool {
        (0..=m).all(|a| {
            let (nx, ny) = (1_usize << a, 1_usize << (m - a));
            let mut seen = vec![0; nx * ny];
            for p in points {
                let cx = (((p[0] + 0.5) * nx as f32) as usize).min(nx - 1);
                let cy = (((p[1] + 0.5) * ny as f32) as usize).min(ny - 1);
                seen[cy * nx + cx] += 1;
            }
            seen.iter().all(|&c| c == 1)
        })
    }

    #[test]
    fn sobol_offsets_are_scrambled_nets_per_pixel() {
        for (x, y) in [(0, 0), (1, 0), (0, 1), (517, 3001)] {
            for m in [2, 4, 6] {
                let pts: Vec<[f32; 2]> = (0..1 << m).map(|i| sobol_offset(7, i, x, y)).collect();
                assert!(is_net(&pts, m), "pixel ({x}, {y}), 2^{m} points");
                assert!(pts.iter().all(|p| (-0.5..0.5).contains(&p[0]) && (-0.5..0.5).contains(&p[1])));
            }
        }
        // Unscrambled, point 0 would be the corner (-0.5, -0.5) in every pixel.
        let firsts: Vec<[f32; 2]> = (0..64).map(|x| sobol_offset(7, 0, x, 0)).collect();
        let mean = firsts.iter().map(|p| f64::from(p[0])).sum::<f64>() / 64.0;
        assert!(mean.abs() < 0.15, "point 0 is not spread over pixels: mean x {mean}");
        assert_ne!(sobol_offset(7, 3, 10, 10), sobol_offset(8, 3, 10, 10));
        assert_ne!(sobol_offset(7, 3, 10, 10), sobol_offset(7, 3, 11, 10));
    }

    #[test]
    fn zero_frames_is_an_error() {
        assert!(hammersley(0).is_err());
        assert!(none(0).is_err());
        assert!(none(MAX_FRAMES + 1).is_err());
        assert_eq!(none(3).unwrap(), vec![[0.0, 0.0]; 3]);
    }
}
