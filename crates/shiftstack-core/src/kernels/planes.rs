//! The padded feature planes of a band's rows ([`ShiftPlanes`]), the layout both fast
//! kernels read: per (row, frame) block the colour, albedo, normal and depth planes (and the
//! tone-mapped colour guide, and mode noshift's penalty), each row padded with sentinel
//! samples so that no lane needs a mask, x = 0 of every row on a cache line.

use std::ops::Range;

use super::features::{fill_average_isa, normalise_row, split_rgb, AverageSink};
use super::weight::EXPONENT_CLAMP;
use crate::offsets::{pixel_seeds, scrambled_offset, sobol_point_bits, Offsets};
use crate::params::{ColorSpace, FilterParams};
use crate::stack::StackView;
use crate::util::pages::sized;
use crate::util::simd::{Isa, LANES};

/// Plane order inside one (row, frame) block of [`ShiftPlanes`].
pub(crate) const C: usize = 0;
const A: usize = 3;
const N: usize = 6;
const Z: usize = 9;
/// The colour guide (only where the colour distance is taken on tone-mapped values).
const G: usize = 10;

/// Depth of the padding samples (real depths are normalised into [0, 1 + z_max]).
pub(crate) const SENTINEL_DEPTH: f32 = 1e30;

/// The first index `o` below `LANES` at which `v[o + pad]` starts a 64-byte cache line.
pub(crate) fn aligned(v: &[f32], pad: usize) -> usize {
    let at = (v.as_ptr() as usize / 4 + pad) % LANES;
    (LANES - at) % LANES
}

/// The features of a band's rows of every frame, padded: plane `p` of frame `j`'s row `y`
/// at x is `data[origin + ((y - first_row) * frames + j) * planes * stride + p * stride + pad + x]`.
#[derive(Debug, Clone, Default)]
pub struct ShiftPlanes {
    pub frames: usize,
    pub width: usize,
    pub first_row: usize,
    pub rows: usize,
    pub(crate) planes: usize,
    /// Mode noshift: the plane of each sample's penalty factor exp(-s(q) / (2 k_s^2))
    /// (the last one); 0 (none) in mode shift.
    penalty: usize,
    /// Mode shift with per-pixel offsets: the first of the two planes of each sample's
    /// offset (x, then y; the last two), in units of sqrt(2) sigma (see `spatial_unit`),
    /// so that a pair's spatial exponent is minus its squared distance; 0 (none) where the
    /// frames' offsets are shared.
    pub(crate) offset: usize,
    pub(crate) pad: usize,
    pub(crate) stride: usize,
    /// Index of the first block in `data`: where x = 0 falls on a cache line.
    origin: usize,
    pub(crate) data: Vec<f32>,
    /// Colour samples (frame, pixel) of the counted rows with a non-finite channel.
    pub nonfinite: usize,
    /// Non-finite albedo or normal values of the counted rows.
    pub nonfinite_aux: usize,
    /// Per-pixel Sobol offsets: one row's pixel seeds, shared by its frames.
    row_seeds: Vec<[u32; 2]>,
}

impl ShiftPlanes {
    /// Sets the shape for rows `first_row..first_row + rows` of `frames` frames (with a
    /// penalty plane for mode noshift's one averaged frame, and two offset planes where
    /// offsets differ per pixel), its padding set (sentinel depths, zeros).
    #[allow(clippy::too_many_arguments)]
    fn layout(
        &mut self,
        params: &FilterParams,
        frames: usize,
        width: usize,
        first_row: usize,
        rows: usize,
        penalty: bool,
        offsets: bool,
    ) {
        self.frames = frames;
        self.width = width;
        self.first_row = first_row;
        self.rows = rows;
        let features = if params.color_space == ColorSpace::Hdr { 10 } else { 13 };
        self.planes = features + usize::from(penalty) + 2 * usize::from(offsets);
        self.penalty = if penalty { features } else { 0 };
        self.offset = if offsets { features } else { 0 };
        self.pad = params.radius;
        // Rows a whole number of chunks long, and x = 0 on a cache line (see `aligned`):
        // the centre chunks' loads, most of the kernel's, then never span two lines.
        self.stride = (width + 2 * self.pad + LANES).next_multiple_of(LANES);
        self.nonfinite = 0;
        self.nonfinite_aux = 0;
        // Not zeroed: the fill writes every value a kernel reads but the padding, set here
        // (a memset of the planes' size per band would cost a few percent of the denoise).
        sized(&mut self.data, self.rows * frames * self.planes * self.stride + LANES);
        self.origin = aligned(&self.data, self.pad);
        let (s, pad) = (self.stride, self.pad);
        for block in 0..self.rows * frames {
            for p in 0..self.planes {
                let row = self.origin + (block * self.planes + p) * s;
                let v = if p == Z { SENTINEL_DEPTH } else { 0.0 };
                self.data[row..row + pad].fill(v);
                self.data[row + pad + width..row + s].fill(v);
            }
        }
    }

    /// Mode noshift: rows `rows` of the average of every frame of `stack` with the spread
    /// penalty (`features`' average, the reference's own preparation), the penalty's
    /// exponent then turned into its factor exp(-pen) (clamped like every exponent, see
    /// `EXPONENT_CLAMP`). Compiled for the vector unit of `isa`.
    pub fn fill_average(
        &mut self,
        isa: Isa,
        stack: &StackView,
        params: &FilterParams,
        scale: f32,
        rows: Range<usize>,
        counted: Range<usize>,
    ) {
        fill_average_isa(isa, self, stack, params, scale, rows, counted);
        let (s, p) = (self.stride, self.penalty);
        for y in 0..self.rows {
            let b = self.base(self.first_row + y, 0) + p * s;
            for v in &mut self.data[b..b + self.width] {
                *v = crate::util::simd::exp_neg(-v.min(EXPONENT_CLAMP));
            }
        }
    }

    /// Index of the first row block in `data`.
    pub(crate) fn origin(&self) -> usize {
        self.origin
    }

    /// Mode noshift: the plane of the penalty factor (0 where there is none).
    pub(crate) fn penalty_plane(&self) -> usize {
        self.penalty
    }

    /// This layout's plane for `features`' plane `p`.
    #[inline(always)]
    fn own_plane(&self, p: usize) -> usize {
        use crate::kernels::features as f;
        match p {
            f::CR..=f::CB => C + (p - f::CR),
            f::AR..=f::AB => A + (p - f::AR),
            f::NX..=f::NZ => N + (p - f::NX),
            f::Z => Z,
            f::GR..=f::GB if self.penalty > G => G + (p - f::GR),
            f::PEN if self.penalty > 0 => self.penalty,
            _ => panic!("plane {p} is not stored in this layout"),
        }
    }

    /// Index of plane 0 of frame `j`'s row `y` (an image row) at x = 0.
    #[inline(always)]
    pub(crate) fn base(&self, y: usize, j: usize) -> usize {
        self.origin + ((y - self.first_row) * self.frames + j) * self.planes * self.stride + self.pad
    }

    /// Rows `rows` of every frame of `stack` for a window of `radius`; non-finite values
    /// are counted in rows `counted` only (bands overlap by their halos). Compiled for the
    /// vector unit of `isa`; every path gives the same bits (elementwise work).
    #[allow(clippy::too_many_arguments)]
    pub fn fill(
        &mut self,
        isa: Isa,
        stack: &StackView,
        params: &FilterParams,
        scale: f32,
        rows: Range<usize>,
        counted: Range<usize>,
    ) {
        match isa {
            // SAFETY: `Isa::available` only offers instruction sets this CPU has.
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2 => unsafe { self.fill_avx2(stack, params, scale, rows, counted) },
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => unsafe { self.fill_avx512(stack, params, scale, rows, counted) },
            _ => self.fill_rows(stack, params, scale, rows, counted),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn fill_avx2(
        &mut self,
        stack: &StackView,
        params: &FilterParams,
        scale: f32,
        rows: Range<usize>,
        counted: Range<usize>,
    ) {
        self.fill_rows(stack, params, scale, rows, counted)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    unsafe fn fill_avx512(
        &mut self,
        stack: &StackView,
        params: &FilterParams,
        scale: f32,
        rows: Range<usize>,
        counted: Range<usize>,
    ) {
        self.fill_rows(stack, params, scale, rows, counted)
    }

    /// [`ShiftPlanes::fill`]: row by row, frame by frame, each buffer de-interleaved into its
    /// planes by the row loops of `features` (the replacement rules of `features::sample`,
    /// against which the tests hold it).
    #[inline(always)]
    fn fill_rows(
        &mut self,
        stack: &StackView,
        params: &FilterParams,
        scale: f32,
        rows: Range<usize>,
        counted: Range<usize>,
    ) {
        let (k, w) = (stack.frames, stack.width);
        self.frames = k;
        self.width = w;
        self.first_row = rows.start;
        self.rows = rows.len();
        let per_pixel = stack.offsets.per_pixel();
        self.layout(params, k, w, rows.start, rows.len(), false, per_pixel);
        let (s, np, pad, op) = (self.stride, self.planes, self.pad, self.offset);
        let guide = params.color_space != ColorSpace::Hdr;
        for y in rows {
            let count = counted.contains(&y);
            if let Offsets::Sobol { seed, .. } = stack.offsets {
                self.row_seeds.clear();
                self.row_seeds.extend((0..w as u32).map(|x| pixel_seeds(seed, x, y as u32)));
            }
            for j in 0..k {
                let block = self.base(y, j) - pad;
                let block = &mut self.data[block..block + np * s];
                let i = stack.pixel(j, 0, y);
                let (c, rest) = block.split_at_mut(3 * s);
                let (a, rest) = rest.split_at_mut(3 * s);
                let (n, rest) = rest.split_at_mut(3 * s);
                let (z, g) = rest.split_at_mut(s);
                let bad = split_rgb::<true>(&stack.color[3 * i..3 * (i + w)], three_planes(c, s, pad, w));
                let bad_aux =
                    split_rgb::<false>(&stack.albedo[3 * i..3 * (i + w)], three_planes(a, s, pad, w))
                        + split_rgb::<false>(&stack.normal[3 * i..3 * (i + w)], three_planes(n, s, pad, w));
                normalise_row(&stack.depth[i..i + w], &mut z[pad..pad + w], scale, params.z_max);
                if let Offsets::Sobol { points, .. } = stack.offsets {
                    let (ox, oy) = g[(op - Z - 1) * s..].split_at_mut(s);
                    let (bits, unit) = (sobol_point_bits(points[j]), spatial_unit(params));
                    for (x, seeds) in self.row_seeds.iter().enumerate() {
                        let o = scrambled_offset(bits, *seeds);
                        ox[pad + x] = o[0] * unit;
                        oy[pad + x] = o[1] * unit;
                    }
                }
                if guide {
                    for (src, dst) in three_planes(c, s, pad, w).into_iter().zip(three_planes(g, s, pad, w)) {
                        params.tonemap.map_slice(src, dst);
                    }
                }
                if count {
                    self.nonfinite += bad;
                    self.nonfinite_aux += bad_aux;
                }
            }
        }
    }
}

impl AverageSink for ShiftPlanes {
    fn reset_average(&mut self, params: &FilterParams, width: usize, first_row: usize, rows: usize) {
        self.layout(params, 1, width, first_row, rows, true, false);
    }

    #[inline(always)]
    fn row_mut(&mut self, p: usize, y: usize) -> &mut [f32] {
        let at = self.base(y, 0) + self.own_plane(p) * self.stride;
        &mut self.data[at..at + self.width]
    }

    fn rows_mut(&mut self, src: usize, dst: usize, y: usize) -> (&[f32], &mut [f32]) {
        let (a, b) = (
            self.base(y, 0) + self.own_plane(src) * self.stride,
            self.base(y, 0) + self.own_plane(dst) * self.stride,
        );
        assert!(a + self.width <= b, "the guide's planes follow the colour's");
        let (lo, hi) = self.data.split_at_mut(b);
        (&lo[a..a + self.width], &mut hi[..self.width])
    }

    fn count(&mut self, bad: usize, bad_aux: usize) {
        self.nonfinite += bad;
        self.nonfinite_aux += bad_aux;
    }
}

/// The scale of distances in the offset planes: 1 / (sqrt(2) sigma), so that the spatial
/// exponent dd / (2 sigma^2) is a plain squared distance.
pub(crate) fn spatial_unit(params: &FilterParams) -> f32 {
    (0.5 / (params.sigma() * params.sigma())).sqrt()
}

/// The three planes (`s` apart) from the start of `b`, each cut to a row's `w` pixels
/// after `pad` padding samples.
#[inline(always)]
fn three_planes(b: &mut [f32], s: usize, pad: usize, w: usize) -> [&mut [f32]; 3] {
    let (p0, rest) = b.split_at_mut(s);
    let (p1, p2) = rest.split_at_mut(s);
    [&mut p0[pad..pad + w], &mut p1[pad..pad + w], &mut p2[pad..pad + w]]
}

/// The 16-lane features of one chunk of samples.
pub(crate) struct Feat {
    pub c: [[f32; LANES]; 3],
    pub a: [[f32; LANES]; 3],
    pub n: [[f32; LANES]; 3],
    pub z: [f32; LANES],
    /// The guide; the colour where `GUIDE` is false (then not loaded).
    pub g: [[f32; LANES]; 3],
}

impl Feat {
    /// The chunk at `i` (plane 0) of `data`, whose planes are `s` apart.
    ///
    /// # Safety
    /// `i + (planes - 1) * s + LANES <= data.len()`, with 13 planes if `GUIDE`, else 10.
    #[inline(always)]
    pub(crate) unsafe fn load<const GUIDE: bool>(data: &[f32], i: usize, s: usize) -> Feat {
        let v = |p: usize| load_plane(data, i, s, p);
        let c = [v(C), v(C + 1), v(C + 2)];
        Feat {
            c,
            a: [v(A), v(A + 1), v(A + 2)],
            n: [v(N), v(N + 1), v(N + 2)],
            z: v(Z),
            g: if GUIDE { [v(G), v(G + 1), v(G + 2)] } else { c },
        }
    }

    /// Only the colour of the chunk at `i` (see [`Feat::load`]).
    ///
    /// # Safety
    /// As for [`Feat::load`].
    #[inline(always)]
    pub(crate) unsafe fn load_color(data: &[f32], i: usize, s: usize) -> [[f32; LANES]; 3] {
        [load_plane(data, i, s, C), load_plane(data, i, s, C + 1), load_plane(data, i, s, C + 2)]
    }
}

/// Plane `p` of the chunk at `i` (plane 0) of `data`, whose planes are `s` apart.
///
/// # Safety
/// `i + p * s + LANES <= data.len()`.
#[inline(always)]
pub(crate) unsafe fn load_plane(data: &[f32], i: usize, s: usize, p: usize) -> [f32; LANES] {
    *(data.as_ptr().add(i + p * s) as *const [f32; LANES])
}
