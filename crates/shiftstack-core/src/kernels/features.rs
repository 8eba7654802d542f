//! Per-sample features of a band of rows, in the layout the kernel reads: non-finite values
//! replaced, depth normalised, the colour guide chosen, and (mode `NoShift`) the frames
//! averaged with their spread.
//!
//! Structure of arrays: one plane per feature, each indexed `(row * width + x) * frames + j`,
//! so that the samples of a window row (all its pixels, all frames) are contiguous, and
//! padded with `PAD` zeros so that the kernel can read whole vector chunks past the end.

use crate::params::{ColorSpace, FilterParams};
use crate::stack::StackView;

/// Values past the end of every plane: the kernel reads at most this far beyond a window row.
pub const PAD: usize = 16;

/// The largest colour magnitude taken as a sample. A channel beyond it (or NaN, or
/// infinite) makes the sample non-finite: black, and counted. Radiance that large is a
/// renderer's failure, and it keeps every sum of weighted colours (at most K (2r+1)^2 terms
/// of weight <= 1) and every squared difference far from f32 overflow, so that no
/// infinity or NaN can reach the output.
pub const COLOR_MAX: f32 = 1e18;

/// Whether a colour value is a usable sample (false for NaN, +-Inf and |c| > COLOR_MAX).
#[inline(always)]
pub fn usable(c: f32) -> bool {
    c.abs() <= COLOR_MAX
}

/// Plane indices. Every plane is named, also those that code reaches only as the middle
/// of a range (`GR..=GB`).
pub const GR: usize = 0;
#[allow(dead_code)]
pub const GG: usize = 1;
pub const GB: usize = 2;
pub const AR: usize = 3;
#[allow(dead_code)]
pub const AG: usize = 4;
pub const AB: usize = 5;
pub const NX: usize = 6;
#[allow(dead_code)]
pub const NY: usize = 7;
pub const NZ: usize = 8;
pub const Z: usize = 9;
pub const CR: usize = 10;
pub const CG: usize = 11;
pub const CB: usize = 12;
/// s(q) / (2 k_s^2) of mode `NoShift` (0 in mode `Shift`).
pub const PEN: usize = 13;
pub const PLANES: usize = 14;

/// The features of rows `first_row..first_row + rows` of every frame (or of the average).
///
/// Planes that would only repeat others are not stored: with the colour distance on HDR
/// values the guide is the colour itself (its planes are the colour's), and mode `Shift`
/// has no penalty plane. Planes are most of the filter's memory.
#[derive(Debug, Clone, Default)]
pub struct Planes {
    pub frames: usize,
    pub width: usize,
    pub first_row: usize,
    pub rows: usize,
    stride: usize,
    /// The storage slot of each logical plane.
    slot: [usize; PLANES],
    penalty: bool,
    data: Vec<f32>,
    /// Colour samples (frame, pixel) of the counted rows with a non-finite channel.
    pub nonfinite: usize,
    /// Non-finite albedo or normal values of the counted rows.
    pub nonfinite_aux: usize,
}

impl Planes {
    #[inline(always)]
    pub fn plane(&self, p: usize) -> &[f32] {
        let s = self.slot[p];
        &self.data[s * self.stride..(s + 1) * self.stride]
    }

    /// Every stored plane, one after the other, each [`Planes::stride`] values long: what a
    /// kernel on another device reads, plane p at [`Planes::slot`] x stride.
    pub fn storage(&self) -> &[f32] {
        &self.data
    }

    /// The distance between two stored planes (their samples, then some padding).
    pub fn stride(&self) -> usize {
        self.stride
    }

    /// Where logical plane `p` is stored (planes that would repeat others share a slot);
    /// None for the penalty plane where there is none.
    pub fn slot(&self, p: usize) -> Option<usize> {
        (p != PEN || self.penalty).then_some(self.slot[p])
    }

    #[inline(always)]
    fn plane_mut(&mut self, p: usize) -> &mut [f32] {
        let s = self.slot[p];
        &mut self.data[s * self.stride..(s + 1) * self.stride]
    }

    /// Planes `a` (read) and `b` (written), which must be stored apart.
    fn two_planes_mut(&mut self, a: usize, b: usize) -> (&[f32], &mut [f32]) {
        let (sa, sb, st) = (self.slot[a], self.slot[b], self.stride);
        assert_ne!(sa, sb, "planes {a} and {b} share their storage");
        if sa < sb {
            let (lo, hi) = self.data.split_at_mut(sb * st);
            (&lo[sa * st..(sa + 1) * st], &mut hi[..st])
        } else {
            let (lo, hi) = self.data.split_at_mut(sa * st);
            (&hi[..st], &mut lo[sb * st..(sb + 1) * st])
        }
    }

    /// Whether the penalty plane `PEN` exists (mode `NoShift`).
    #[inline(always)]
    pub fn has_penalty(&self) -> bool {
        self.penalty
    }

    /// Index of frame `j`'s sample of pixel (x, y) in every plane (y in image rows).
    #[inline(always)]
    pub fn index(&self, x: usize, y: usize, j: usize) -> usize {
        debug_assert!(y >= self.first_row && y < self.first_row + self.rows);
        ((y - self.first_row) * self.width + x) * self.frames + j
    }

    /// Reshapes (reusing the allocation) for `rows` rows of `frames` samples; zeroes it.
    /// `guide_is_color`: the guide planes share the colour's; `penalty`: store `PEN`.
    fn reset(
        &mut self,
        frames: usize,
        width: usize,
        first_row: usize,
        rows: usize,
        guide_is_color: bool,
        penalty: bool,
    ) {
        self.frames = frames;
        self.width = width;
        self.first_row = first_row;
        self.rows = rows;
        self.stride = rows * width * frames + PAD;
        self.penalty = penalty;
        let mut slots = 0;
        for p in 0..PLANES {
            let shared = (guide_is_color && (GR..=GB).contains(&p)) || (!penalty && p == PEN);
            if !shared {
                self.slot[p] = slots;
                slots += 1;
            }
        }
        for c in 0..3 {
            if guide_is_color {
                self.slot[GR + c] = self.slot[CR + c];
            }
        }
        if !penalty {
            self.slot[PEN] = usize::MAX; // never read: `has_penalty` is false
        }
        crate::util::pages::zeroed(&mut self.data, slots * self.stride);
        self.nonfinite = 0;
        self.nonfinite_aux = 0;
    }

    #[inline(always)]
    fn set(&mut self, i: usize, f: &Sample) {
        let s = self.stride;
        let at = self.slot;
        let d = &mut self.data;
        for c in 0..3 {
            // The guide first: where it shares the colour's planes it is the colour.
            d[at[GR + c] * s + i] = f.guide[c];
            d[at[AR + c] * s + i] = f.albedo[c];
            d[at[NX + c] * s + i] = f.normal[c];
            d[at[CR + c] * s + i] = f.color[c];
        }
        d[at[Z] * s + i] = f.depth;
        if self.penalty {
            d[at[PEN] * s + i] = f.penalty;
        }
    }
}

/// Where mode noshift's averaged rows go: the reference's [`Planes`] or the fast kernel's
/// [`crate::kernels::planes::ShiftPlanes`]. Planes are named by this module's indices (`CR`, `AR`,
/// ..., `PEN`); the guide planes `GR..=GB` are only written where the guide is tone-mapped
/// (otherwise the guide is the colour).
pub(crate) trait AverageSink {
    /// Makes room for rows `first_row..first_row + rows` of `width` pixels, zeroed.
    fn reset_average(&mut self, params: &FilterParams, width: usize, first_row: usize, rows: usize);
    /// The `width` values of plane `p` in image row `y`.
    fn row_mut(&mut self, p: usize, y: usize) -> &mut [f32];
    /// Row `y` of plane `src` (read) and of plane `dst` (written).
    fn rows_mut(&mut self, src: usize, dst: usize, y: usize) -> (&[f32], &mut [f32]);
    /// Adds to the counts of non-finite colour samples and albedo/normal values.
    fn count(&mut self, bad: usize, bad_aux: usize);
}

impl AverageSink for Planes {
    fn reset_average(&mut self, params: &FilterParams, width: usize, first_row: usize, rows: usize) {
        self.reset(1, width, first_row, rows, params.color_space == ColorSpace::Hdr, true);
    }

    #[inline(always)]
    fn row_mut(&mut self, p: usize, y: usize) -> &mut [f32] {
        let (at, w) = (self.index(0, y, 0), self.width);
        &mut self.plane_mut(p)[at..at + w]
    }

    fn rows_mut(&mut self, src: usize, dst: usize, y: usize) -> (&[f32], &mut [f32]) {
        let (at, w) = (self.index(0, y, 0), self.width);
        let (a, b) = self.two_planes_mut(src, dst);
        (&a[at..at + w], &mut b[at..at + w])
    }

    fn count(&mut self, bad: usize, bad_aux: usize) {
        self.nonfinite += bad;
        self.nonfinite_aux += bad_aux;
    }
}

/// The largest finite, positive depth of `depth`; 0 where every pixel is a miss. Maxima of
/// parts combine (out-of-core filtering scans the stack strip by strip).
pub fn depth_max(depth: &[f32]) -> f32 {
    match crate::util::simd::Isa::best() {
        // SAFETY: `Isa::best` only returns instruction sets this CPU has.
        #[cfg(target_arch = "x86_64")]
        crate::util::simd::Isa::Avx2 => unsafe { depth_max_avx2(depth) },
        #[cfg(target_arch = "x86_64")]
        crate::util::simd::Isa::Avx512 => unsafe { depth_max_avx512(depth) },
        _ => depth_max_scan(depth),
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn depth_max_avx2(depth: &[f32]) -> f32 {
    depth_max_scan(depth)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn depth_max_avx512(depth: &[f32]) -> f32 {
    depth_max_scan(depth)
}

/// [`depth_max`] for the instruction set it is compiled for (a maximum is exact: every
/// path gives the same value).
#[inline(always)]
fn depth_max_scan(depth: &[f32]) -> f32 {
    // Sixteen running maxima with plain comparisons (no NaN-aware `f32::max`), so that the
    // scan vectorises: it reads every depth of the stack, K times the image.
    const L: usize = 16;
    let mut m = [0.0_f32; L];
    let chunks = depth.chunks_exact(L);
    let tail = chunks.remainder();
    for c in chunks {
        for l in 0..L {
            let d = c[l];
            // m >= 0, so `d > m` implies d > 0 (and fails for NaN): two comparisons the
            // compiler keeps as vector compares (a positive-and-finite test it turns into
            // a scalar bit classification).
            m[l] = if (d > m[l]) & (d < f32::INFINITY) { d } else { m[l] };
        }
    }
    let mut best = tail.iter().copied().filter(|d| positive_finite(*d)).fold(0.0_f32, f32::max);
    for v in m {
        best = best.max(v);
    }
    best
}

/// [`depth_scale`] with the scan split over `exec`'s threads (it reads K depth images).
pub fn depth_scale_with(depth: &[f32], exec: &crate::util::exec::Exec) -> crate::error::Result<f32> {
    use std::sync::atomic::{AtomicU32, Ordering};
    // Maxima are >= 0, whose bits order like their values: an atomic maximum of the bits.
    let best = AtomicU32::new(0);
    let parts: Vec<&[f32]> = depth.chunks(1 << 20).collect();
    exec.for_each_task(
        parts,
        || (),
        |_, _, part| {
            best.fetch_max(depth_max(part).to_bits(), Ordering::Relaxed);
        },
    )?;
    Ok(scale_of_max(f32::from_bits(best.into_inner())))
}

/// `d.is_finite() && d > 0.0`, as two float comparisons (NaN fails both).
#[inline(always)]
fn positive_finite(d: f32) -> bool {
    (d > 0.0) & (d < f32::INFINITY)
}

/// The stack's depth normalisation: [`depth_max`], or 1 where every pixel is a miss.
pub fn depth_scale(depth: &[f32]) -> f32 {
    scale_of_max(depth_max(depth))
}

/// The depth normalisation for a stack whose [`depth_max`] is `m`.
fn scale_of_max(m: f32) -> f32 {
    if m > 0.0 {
        m
    } else {
        1.0
    }
}

/// Depth divided by the stack's scale; a miss (infinite, NaN, zero or negative) goes to
/// 1 + z_max so that misses match only each other.
#[inline(always)]
pub fn normalise_depth(d: f32, scale: f32, z_max: f32) -> f32 {
    if positive_finite(d) {
        d / scale
    } else {
        1.0 + z_max
    }
}

#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Sample {
    pub guide: [f32; 3],
    pub albedo: [f32; 3],
    pub normal: [f32; 3],
    pub depth: f32,
    pub color: [f32; 3],
    pub penalty: f32,
}

#[inline]
fn rgb_at(buf: &[f32], i: usize) -> [f32; 3] {
    [buf[3 * i], buf[3 * i + 1], buf[3 * i + 2]]
}

/// Sample `i` of the stack with non-finite values replaced; returns it and whether its
/// colour was non-finite, and adds non-finite albedo/normal values to `bad_aux`.
pub(crate) fn sample(
    stack: &StackView,
    i: usize,
    scale: f32,
    params: &FilterParams,
    bad_aux: &mut usize,
) -> (Sample, bool) {
    let mut color = rgb_at(stack.color, i);
    let bad = !color.iter().all(|v| usable(*v));
    if bad {
        color = [0.0; 3];
    }
    let mut clean = |mut v: [f32; 3]| {
        for x in &mut v {
            if !x.is_finite() {
                *x = 0.0;
                *bad_aux += 1;
            }
        }
        v
    };
    let albedo = clean(rgb_at(stack.albedo, i));
    let normal = clean(rgb_at(stack.normal, i));
    let s = Sample {
        guide: guide_of(color, params),
        albedo,
        normal,
        depth: normalise_depth(stack.depth[i], scale, params.z_max),
        color,
        penalty: 0.0,
    };
    (s, bad)
}

fn guide_of(color: [f32; 3], params: &FilterParams) -> [f32; 3] {
    match params.color_space {
        ColorSpace::Hdr => color,
        ColorSpace::Tonemapped => params.tonemap.rgb(color),
    }
}

/// `sum += v` where v is finite, elementwise; returns how many values were not.
#[inline(always)]
fn add_finite(sum: &mut [f32], values: &[f32]) -> usize {
    // A 32-bit counter: a 64-bit one splits every vector of the loop in two.
    let mut bad = 0u32;
    for (s, &v) in sum.iter_mut().zip(values) {
        let ok = v.is_finite();
        bad += u32::from(!ok);
        *s += if ok { v } else { 0.0 };
    }
    bad as usize
}

/// De-interleaves one row of RGB values (`src`, 3 per pixel) into the channel planes
/// `dst`, replacing what is not a sample: with `COLOR`, a pixel with a channel that is not
/// [`usable`] becomes black (counted once); otherwise each non-finite value becomes 0
/// (each counted). Returns the count.
#[inline(always)]
pub(crate) fn split_rgb<const COLOR: bool>(src: &[f32], dst: [&mut [f32]; 3]) -> usize {
    // Blocks of 16 pixels, de-interleaved into fixed arrays: the compiler turns the stride-3
    // reads into shuffles (a per-pixel loop stayed scalar), and a 32-bit counter keeps the
    // count in whole vectors.
    const B: usize = 16;
    let [d_r, d_g, d_b] = dst;
    let w = d_r.len();
    assert!(src.len() == 3 * w && d_g.len() == w && d_b.len() == w);
    let mut bad = 0u32;
    let mut clean = |c: [f32; 3]| -> [f32; 3] {
        if COLOR {
            let ok = usable(c[0]) & usable(c[1]) & usable(c[2]);
            bad += u32::from(!ok);
            if ok {
                c
            } else {
                [0.0; 3]
            }
        } else {
            c.map(|v| {
                let ok = v.is_finite();
                bad += u32::from(!ok);
                if ok {
                    v
                } else {
                    0.0
                }
            })
        }
    };
    let blocks = w / B;
    for blk in 0..blocks {
        let px: &[f32; 3 * B] = src[3 * B * blk..3 * B * (blk + 1)].try_into().expect("a block of 16 pixels");
        let at = B * blk..B * (blk + 1);
        let (dr, dg, db) = (&mut d_r[at.clone()], &mut d_g[at.clone()], &mut d_b[at]);
        for l in 0..B {
            let [r, g, b] = clean([px[3 * l], px[3 * l + 1], px[3 * l + 2]]);
            dr[l] = r;
            dg[l] = g;
            db[l] = b;
        }
    }
    for i in blocks * B..w {
        let [r, g, b] = clean([src[3 * i], src[3 * i + 1], src[3 * i + 2]]);
        d_r[i] = r;
        d_g[i] = g;
        d_b[i] = b;
    }
    bad as usize
}

/// One row of depths normalised ([`normalise_depth`]) into `dst`.
#[inline(always)]
pub(crate) fn normalise_row(src: &[f32], dst: &mut [f32], scale: f32, z_max: f32) {
    for (d, &z) in dst.iter_mut().zip(src) {
        *d = normalise_depth(z, scale, z_max);
    }
}

/// Rows `rows` of every frame, for the 3D window of mode `Shift`. Non-finite values are
/// counted in rows `counted` only (bands overlap by their halos).
pub fn fill_frames(
    planes: &mut Planes,
    stack: &StackView,
    params: &FilterParams,
    scale: f32,
    rows: std::ops::Range<usize>,
    counted: std::ops::Range<usize>,
) {
    let (k, w) = (stack.frames, stack.width);
    planes.reset(k, w, rows.start, rows.len(), params.color_space == ColorSpace::Hdr, false);
    // Frame by frame along each row: the input is read in order (one stream per buffer).
    for y in rows {
        let count = counted.contains(&y);
        for j in 0..k {
            for x in 0..w {
                let mut aux = 0;
                let (s, bad) = sample(stack, stack.pixel(j, x, y), scale, params, &mut aux);
                if count {
                    planes.nonfinite += usize::from(bad);
                    planes.nonfinite_aux += aux;
                }
                let i = planes.index(x, y, j);
                planes.set(i, &s);
            }
        }
    }
}

/// [`fill_average`] compiled for the vector unit of `isa` (run-time dispatch, as for the
/// kernel); every path gives the same bits (elementwise arithmetic, same order).
pub(crate) fn fill_average_isa<S: AverageSink>(
    isa: crate::util::simd::Isa,
    sink: &mut S,
    stack: &StackView,
    params: &FilterParams,
    scale: f32,
    rows: std::ops::Range<usize>,
    counted: std::ops::Range<usize>,
) {
    #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
    use crate::util::simd::Isa;
    if stack.cropped() {
        return fill_average_cropped(sink, stack, params, scale, rows, counted);
    }
    match isa {
        // SAFETY: `Isa::available` only offers instruction sets this CPU has.
        #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
        Isa::Avx2 => unsafe { fill_average_avx2(sink, stack, params, scale, rows, counted) },
        #[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
        Isa::Avx512 => unsafe { fill_average_avx512(sink, stack, params, scale, rows, counted) },
        _ => fill_average(sink, stack, params, scale, rows, counted),
    }
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
#[target_feature(enable = "avx2,fma")]
unsafe fn fill_average_avx2<S: AverageSink>(
    sink: &mut S,
    stack: &StackView,
    params: &FilterParams,
    scale: f32,
    rows: std::ops::Range<usize>,
    counted: std::ops::Range<usize>,
) {
    fill_average(sink, stack, params, scale, rows, counted)
}

#[cfg(any(target_arch = "x86", target_arch = "x86_64"))]
#[target_feature(enable = "avx512f")]
unsafe fn fill_average_avx512<S: AverageSink>(
    sink: &mut S,
    stack: &StackView,
    params: &FilterParams,
    scale: f32,
    rows: std::ops::Range<usize>,
    counted: std::ops::Range<usize>,
) {
    fill_average(sink, stack, params, scale, rows, counted)
}

/// Rows `rows` of the frame average, with the spread penalty, for mode `NoShift`.
///
/// Row by row, frame by frame, in branch-free loops over x: this mode filters one image,
/// so preparing K frames is most of its cost. The replacement rules are those of `sample`,
/// written out per row so that the loop vectorises (both are checked against the numpy
/// reference with non-finite input).
#[inline(always)]
fn fill_average<S: AverageSink>(
    sink: &mut S,
    stack: &StackView,
    params: &FilterParams,
    scale: f32,
    rows: std::ops::Range<usize>,
    counted: std::ops::Range<usize>,
) {
    let (k, w) = (stack.frames, stack.width);
    let inv_k = 1.0 / k as f32;
    let tonemapped = params.color_space == ColorSpace::Tonemapped;
    // One row's sums (colour planes, albedo and normal interleaved, depth), and each
    // frame's guide.
    let mut sums = vec![0.0_f32; 10 * w];
    let mut guides = vec![0.0_f32; 3 * k * w];
    let mut spread = vec![0.0_f32; w];
    sink.reset_average(params, w, rows.start, rows.len());
    for y in rows {
        let count = counted.contains(&y);
        sums.fill(0.0);
        for j in 0..k {
            let base = stack.pixel(j, 0, y);
            let col = &stack.color[3 * base..3 * (base + w)];
            let alb = &stack.albedo[3 * base..3 * (base + w)];
            let nrm = &stack.normal[3 * base..3 * (base + w)];
            let dep = &stack.depth[base..base + w];
            // Disjoint slices, so that the compiler knows the stores do not alias; colour
            // (whose replacement is per pixel) as planes, albedo and normal (per value)
            // interleaved like the input, in flat loops.
            let (s_c, rest) = sums.split_at_mut(3 * w);
            let (s_a, rest) = rest.split_at_mut(3 * w);
            let (s_n, s_z) = rest.split_at_mut(3 * w);
            let (c_r, rest) = s_c.split_at_mut(w);
            let (c_g, c_b) = rest.split_at_mut(w);
            let g_all = &mut guides[3 * j * w..3 * (j + 1) * w];
            let (g_r, rest) = g_all.split_at_mut(w);
            let (g_g, g_b) = rest.split_at_mut(w);
            let bad = split_rgb::<true>(col, [&mut *g_r, &mut *g_g, &mut *g_b]);
            for (sum, g) in [(c_r, &*g_r), (c_g, &*g_g), (c_b, &*g_b)] {
                for (s, v) in sum.iter_mut().zip(g) {
                    *s += v;
                }
            }
            let bad_aux = add_finite(s_a, alb) + add_finite(s_n, nrm);
            for (sum, &d) in s_z.iter_mut().zip(dep) {
                *sum += normalise_depth(d, scale, params.z_max);
            }
            // A separate pass, so that the loop above has no call in it and vectorises.
            if tonemapped {
                for g in [g_r, g_g, g_b] {
                    params.tonemap.map_slice_in_place(g);
                }
            }
            if count {
                sink.count(bad, bad_aux);
            }
        }
        // s(q) = max over frame pairs of the squared guide distance, for all x at once:
        // channel slices of exact length and a plain comparison (the guides hold no NaN)
        // let the loop vectorise without bounds checks or NaN-aware max sequences.
        spread_row(&guides, k, &mut spread);
        write_average_row(sink, params, y, &sums, &spread, inv_k);
    }
}

/// Row y of the average's planes from one row's sums (colour as planes, albedo and normal
/// interleaved, depth; see `fill_average`) times `inv_k`, and of the spread penalty; the
/// guide is the colour's plane unless tone-mapped.
#[inline(always)]
fn write_average_row<S: AverageSink>(
    sink: &mut S,
    params: &FilterParams,
    y: usize,
    sums: &[f32],
    spread: &[f32],
    inv_k: f32,
) {
    let w = spread.len();
    let inv_2ks2 = 1.0 / (2.0 * params.k_s * params.k_s);
    for (p, ch) in [(CR, 0), (CG, 1), (CB, 2)] {
        for (d, &v) in sink.row_mut(p, y).iter_mut().zip(&sums[ch * w..(ch + 1) * w]) {
            *d = v * inv_k;
        }
        if params.color_space == ColorSpace::Tonemapped {
            let (src, dst) = sink.rows_mut(p, GR + ch, y);
            params.tonemap.map_slice(src, dst);
        }
    }
    for (first, base) in [(AR, 3 * w), (NX, 6 * w)] {
        for ch in 0..3 {
            for (x, d) in sink.row_mut(first + ch, y).iter_mut().enumerate() {
                *d = sums[base + 3 * x + ch] * inv_k;
            }
        }
    }
    for (d, &v) in sink.row_mut(Z, y).iter_mut().zip(&sums[9 * w..10 * w]) {
        *d = v * inv_k;
    }
    for (d, &v) in sink.row_mut(PEN, y).iter_mut().zip(spread) {
        *d = v * inv_2ks2;
    }
}

/// [`fill_average`] for a stack whose frames cover windows of the image: each pixel's
/// averages over the frames that cover it and its spread over their pairs (0 with one),
/// with the replacement rules of [`sample`], one pixel at a time (a stack rendered where the image
/// needed more samples; the whole-frame path stays vectorised).
fn fill_average_cropped<S: AverageSink>(
    sink: &mut S,
    stack: &StackView,
    params: &FilterParams,
    scale: f32,
    rows: std::ops::Range<usize>,
    counted: std::ops::Range<usize>,
) {
    let w = stack.width;
    sink.reset_average(params, w, rows.start, rows.len());
    // one row's averages in `write_average_row`'s layout, and its spread
    let mut sums = vec![0.0_f32; 10 * w];
    let mut spread = vec![0.0_f32; w];
    let mut guides: Vec<[f32; 3]> = Vec::with_capacity(stack.frames);
    for y in rows {
        let (mut bad, mut bad_aux) = (0, 0);
        for x in 0..w {
            let mut px = [0.0_f32; 10]; // colour, albedo, normal, depth
            guides.clear();
            for j in (0..stack.frames).filter(|&j| stack.covers(j, x, y)) {
                let (smp, not_finite) = sample(stack, stack.pixel(j, x, y), scale, params, &mut bad_aux);
                bad += usize::from(not_finite);
                for ch in 0..3 {
                    px[ch] += smp.color[ch];
                    px[3 + ch] += smp.albedo[ch];
                    px[6 + ch] += smp.normal[ch];
                }
                px[9] += smp.depth;
                guides.push(smp.guide);
            }
            let inv_n = 1.0 / guides.len().max(1) as f32;
            for ch in 0..3 {
                sums[ch * w + x] = px[ch] * inv_n;
                sums[3 * w + 3 * x + ch] = px[3 + ch] * inv_n;
                sums[6 * w + 3 * x + ch] = px[6 + ch] * inv_n;
            }
            sums[9 * w + x] = px[9] * inv_n;
            spread[x] = 0.0;
            for (a, ga) in guides.iter().enumerate() {
                for gb in &guides[a + 1..] {
                    let d: f32 = (0..3).map(|ch| (ga[ch] - gb[ch]) * (ga[ch] - gb[ch])).sum();
                    spread[x] = spread[x].max(d);
                }
            }
        }
        if counted.contains(&y) {
            sink.count(bad, bad_aux);
        }
        write_average_row(sink, params, y, &sums, &spread, 1.0);
    }
}

/// s(q) of one row: the maximum over frame pairs of the squared distance between the
/// frames' guides (`guides`: K frames of three channel planes of the row), into `spread`.
///
/// Sixteen pixels at a time with the running maximum in registers (a maximum is exact, so
/// the order does not matter), and plain comparisons (the guides hold no NaN) that
/// vectorise without NaN-aware max sequences.
#[inline(always)]
fn spread_row(guides: &[f32], k: usize, spread: &mut [f32]) {
    const B: usize = 16;
    let w = spread.len();
    // One block's guides of every frame, gathered so that the pair loop reads them without
    // index checks.
    let mut blk: Vec<[[f32; B]; 3]> = vec![[[0.0; B]; 3]; k];
    let mut x0 = 0;
    while x0 + B <= w {
        for (f, g) in blk.iter_mut().enumerate() {
            for (c, plane) in g.iter_mut().enumerate() {
                plane.copy_from_slice(&guides[(3 * f + c) * w + x0..][..B]);
            }
        }
        let mut m = [0.0_f32; B];
        for (i, ci) in blk.iter().enumerate() {
            for cj in &blk[i + 1..] {
                for l in 0..B {
                    let (dr, dg, db) = (ci[0][l] - cj[0][l], ci[1][l] - cj[1][l], ci[2][l] - cj[2][l]);
                    let d = dr * dr + dg * dg + db * db;
                    m[l] = if d > m[l] { d } else { m[l] };
                }
            }
        }
        spread[x0..x0 + B].copy_from_slice(&m);
        x0 += B;
    }
    let channel = |f: usize, c: usize| &guides[(3 * f + c) * w..(3 * f + c + 1) * w];
    for (x, out) in spread.iter_mut().enumerate().skip(x0) {
        let mut m = 0.0_f32;
        for i in 0..k {
            for j in i + 1..k {
                let d = (0..3).map(|c| (channel(i, c)[x] - channel(j, c)[x]).powi(2)).fold(0.0, |a, b| a + b);
                m = if d > m { d } else { m };
            }
        }
        *out = m;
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
        assert_eq!(depth_max(&[0.0, f32::INFINITY]), 0.0);
        // Longer than the scan's 16-lane chunks, misses in the chunks and in the tail.
        let mut long: Vec<f32> = (0..41).map(|i| i as f32 * 0.1).collect();
        long[3] = f32::NAN;
        long[20] = f32::INFINITY;
        long[38] = -7.0;
        assert_eq!(depth_max(&long), 4.0);
        long[40] = f32::NAN;
        assert_eq!(depth_max(&long), 3.9);
        long[17] = 99.0;
        assert_eq!(depth_max(&long), 99.0);
    }

    #[test]
    fn depth_scale_over_threads_is_the_serial_one() {
        use crate::util::exec::Exec;
        // Several of the parallel scan's 2^20-value parts, the largest in the last one.
        let mut d: Vec<f32> = (0..3_000_017).map(|i| (i % 1000) as f32 * 0.5).collect();
        d[2_999_999] = 777.0;
        d[5] = f32::INFINITY;
        d[1_500_000] = f32::NAN;
        for threads in [1, 2, 3] {
            assert_eq!(depth_scale_with(&d, &Exec::with_threads(threads)).unwrap(), 777.0);
        }
        assert_eq!(depth_scale(&d), 777.0);
        let misses = vec![f32::INFINITY; 2_100_000];
        assert_eq!(depth_scale_with(&misses, &Exec::with_threads(2)).unwrap(), 1.0);
    }
}
