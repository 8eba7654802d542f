//! Turns a validated stack into the packed per-sample features the kernel reads:
//! non-finite values replaced, depth normalised, the colour guide chosen, and (mode
//! `NoShift`) frames averaged with their spread.

use crate::params::{ColorSpace, FilterParams};
use crate::stack::StackView;

/// One frame's sample of one pixel, packed so that a window pixel's K samples are adjacent
/// in memory and each sample fills one 64-byte cache line.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[repr(C, align(64))]
pub struct Texel {
    /// The colour the colour distance is measured on (HDR or tone-mapped).
    pub guide: [f32; 3],
    pub albedo: [f32; 3],
    pub normal: [f32; 3],
    /// Normalised depth in [0, 1]; misses at 1 + z_max.
    pub depth: f32,
    /// The HDR colour that is averaged.
    pub color: [f32; 3],
    /// Extra exponent of this sample's weight as a neighbour: s(q) / (2 k_s^2) in mode
    /// `NoShift`, 0 otherwise.
    pub penalty: f32,
}

/// Packed features of a stack, pixel-major: sample (frame j, pixel p) is `texels[p * frames + j]`.
#[derive(Debug, Clone)]
pub struct Prepared {
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    pub texels: Vec<Texel>,
    /// Colour samples (frame, pixel) with a non-finite channel, replaced by black.
    pub nonfinite: usize,
    /// Albedo or normal values that were non-finite, replaced by 0.
    pub nonfinite_aux: usize,
    /// The largest finite positive depth of the stack, which depths were divided by.
    pub depth_scale: f32,
}

/// The largest finite, positive depth of all frames; 1 where every pixel is a miss.
pub fn depth_scale(depth: &[f32]) -> f32 {
    let m = depth
        .iter()
        .copied()
        .filter(|d| d.is_finite() && *d > 0.0)
        .fold(0.0_f32, f32::max);
    if m > 0.0 {
        m
    } else {
        1.0
    }
}

/// Depth divided by the stack's scale; a miss (infinite, NaN, zero or negative) goes to
/// 1 + z_max so that misses match only each other.
#[inline]
pub fn normalise_depth(d: f32, scale: f32, z_max: f32) -> f32 {
    if d.is_finite() && d > 0.0 {
        d / scale
    } else {
        1.0 + z_max
    }
}

#[inline]
fn rgb_at(buf: &[f32], i: usize) -> [f32; 3] {
    [buf[3 * i], buf[3 * i + 1], buf[3 * i + 2]]
}

/// The colour of sample `i` with non-finite samples replaced by black.
#[inline]
fn finite_color(buf: &[f32], i: usize) -> ([f32; 3], bool) {
    let c = rgb_at(buf, i);
    if c.iter().all(|v| v.is_finite()) {
        (c, false)
    } else {
        ([0.0; 3], true)
    }
}

#[inline]
fn finite_vec(buf: &[f32], i: usize, bad: &mut usize) -> [f32; 3] {
    let mut v = rgb_at(buf, i);
    for x in &mut v {
        if !x.is_finite() {
            *x = 0.0;
            *bad += 1;
        }
    }
    v
}

fn guide_of(color: [f32; 3], params: &FilterParams) -> [f32; 3] {
    match params.color_space {
        ColorSpace::Hdr => color,
        ColorSpace::Tonemapped => params.tonemap.rgb(color),
    }
}

/// Features of every frame, for the 3D window of mode `Shift`.
pub fn prepare_frames(stack: &StackView, params: &FilterParams) -> Prepared {
    let k = stack.frames;
    let npix = stack.frame_pixels();
    let scale = depth_scale(stack.depth);
    let mut texels = vec![Texel::default(); k * npix];
    let (mut nonfinite, mut nonfinite_aux) = (0, 0);
    for j in 0..k {
        for p in 0..npix {
            let i = j * npix + p;
            let (color, bad) = finite_color(stack.color, i);
            nonfinite += usize::from(bad);
            texels[p * k + j] = Texel {
                guide: guide_of(color, params),
                albedo: finite_vec(stack.albedo, i, &mut nonfinite_aux),
                normal: finite_vec(stack.normal, i, &mut nonfinite_aux),
                depth: normalise_depth(stack.depth[i], scale, params.z_max),
                color,
                penalty: 0.0,
            };
        }
    }
    Prepared {
        frames: k,
        height: stack.height,
        width: stack.width,
        texels,
        nonfinite,
        nonfinite_aux,
        depth_scale: scale,
    }
}

/// s(q): the largest squared RGB distance between any two frames' samples of one pixel.
fn spread(samples: &[[f32; 3]]) -> f32 {
    let mut s = 0.0_f32;
    for (i, a) in samples.iter().enumerate() {
        for b in &samples[i + 1..] {
            let d = (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2);
            s = s.max(d);
        }
    }
    s
}

/// One averaged image with the spread penalty, for the 2D filter of mode `NoShift`.
pub fn prepare_average(stack: &StackView, params: &FilterParams) -> Prepared {
    let k = stack.frames;
    let npix = stack.frame_pixels();
    let scale = depth_scale(stack.depth);
    let inv_2ks2 = 1.0 / (2.0 * params.k_s * params.k_s);
    let mut texels = vec![Texel::default(); npix];
    let (mut nonfinite, mut nonfinite_aux) = (0, 0);
    let mut guides = vec![[0.0_f32; 3]; k];
    for (p, t) in texels.iter_mut().enumerate() {
        let mut sum = Texel::default();
        for (j, g) in guides.iter_mut().enumerate() {
            let i = j * npix + p;
            let (color, bad) = finite_color(stack.color, i);
            nonfinite += usize::from(bad);
            *g = guide_of(color, params);
            let albedo = finite_vec(stack.albedo, i, &mut nonfinite_aux);
            let normal = finite_vec(stack.normal, i, &mut nonfinite_aux);
            for c in 0..3 {
                sum.color[c] += color[c];
                sum.albedo[c] += albedo[c];
                sum.normal[c] += normal[c];
            }
            sum.depth += normalise_depth(stack.depth[i], scale, params.z_max);
        }
        let inv_k = 1.0 / k as f32;
        let color = sum.color.map(|v| v * inv_k);
        *t = Texel {
            guide: guide_of(color, params),
            albedo: sum.albedo.map(|v| v * inv_k),
            normal: sum.normal.map(|v| v * inv_k),
            depth: sum.depth * inv_k,
            color,
            penalty: spread(&guides) * inv_2ks2,
        };
    }
    Prepared {
        frames: 1,
        height: stack.height,
        width: stack.width,
        texels,
        nonfinite,
        nonfinite_aux,
        depth_scale: scale,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_normalisation_and_misses() {
        let d = [0.0, 2.0, f32::INFINITY, 4.0, f32::NAN, -1.0];
        assert_eq!(depth_scale(&d), 4.0);
        assert_eq!(normalise_depth(2.0, 4.0, 0.1), 0.5);
        for miss in [0.0, f32::INFINITY, f32::NAN, -1.0] {
            assert_eq!(normalise_depth(miss, 4.0, 0.1), 1.1);
        }
        assert_eq!(depth_scale(&[0.0, f32::INFINITY]), 1.0);
    }

    #[test]
    fn spread_is_max_pairwise() {
        let s = spread(&[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]]);
        assert_eq!(s, 5.0);
        assert_eq!(spread(&[[1.0, 2.0, 3.0]]), 0.0);
    }
}
