//! Reconstruction (docs/method.md section 3): tone-map every filtered frame, then average
//! (LDR); or average in HDR.

#[cfg(test)]
use crate::error::Result;
use crate::kernels::shift::BandRows;
use crate::tonemap::Tonemap;
#[cfg(test)]
use crate::util::exec::Exec;

/// Buffers for [`RowMean::mean`], kept between rows.
#[derive(Debug, Clone, Default)]
pub(crate) struct RowMean {
    mapped: Vec<f32>,
    sum: Vec<f64>,
}

impl RowMean {
    /// `dst` = the mean over `rows` (one per frame, each `dst.len()` long) of `map(row)`:
    /// each frame's row mapped into a buffer (a loop that vectorises), then added in f64,
    /// frame by frame in order. Every reconstruction goes through here, so that the images
    /// of a denoise are the same bits whether or not it keeps its filtered frames.
    pub(crate) fn mean<'a>(
        &mut self,
        mut rows: impl ExactSizeIterator<Item = &'a [f32]>,
        dst: &mut [f32],
        map: impl Fn(&[f32], &mut [f32]),
    ) {
        let k = rows.len();
        if k == 1 {
            // The mean of one value is that value (f32 -> f64 -> f32 is exact).
            map(rows.next().expect("one row"), dst);
            return;
        }
        self.mapped.resize(dst.len(), 0.0);
        self.sum.clear();
        self.sum.resize(dst.len(), 0.0);
        for row in rows {
            map(row, &mut self.mapped);
            for (s, &v) in self.sum.iter_mut().zip(&self.mapped) {
                *s += f64::from(v);
            }
        }
        for (d, s) in dst.iter_mut().zip(&self.sum) {
            *d = (s / k as f64) as f32;
        }
    }

    /// The LDR and HDR rows of the mean images from the same rows of the K filtered frames
    /// (`frames[k]`, each `rows x row_len` values): LDR = mean_k T(F_k), HDR = mean_k F_k.
    pub(crate) fn images(
        &mut self,
        frames: &[&mut [f32]],
        row_len: usize,
        tonemap: &Tonemap,
        ldr: &mut [f32],
        hdr: &mut [f32],
    ) {
        for (y, (l, h)) in ldr.chunks_exact_mut(row_len).zip(hdr.chunks_exact_mut(row_len)).enumerate() {
            self.image_row(|| frames.iter().map(move |f| &f[y * row_len..][..row_len]), tonemap, l, h);
        }
    }

    /// One row of each image from `rows()`, the K frames' rows.
    fn image_row<'a, I: ExactSizeIterator<Item = &'a [f32]>>(
        &mut self,
        rows: impl Fn() -> I,
        tonemap: &Tonemap,
        ldr: &mut [f32],
        hdr: &mut [f32],
    ) {
        self.mean(rows(), ldr, |src, dst| tonemap.map_slice(src, dst));
        self.mean(rows(), hdr, |src, dst| dst.copy_from_slice(src));
    }
}

/// A band's filtered rows turned into the images' rows as the kernel finishes each one
/// ([`BandRows`]): only one row of each frame is ever held (K rows, against the band's
/// K x 32 rows: 24 MB for K = 16 at 3840 wide).
pub(crate) struct ImageRows<'a> {
    rows: &'a mut Vec<f32>,
    row_len: usize,
    mean: &'a mut RowMean,
    tonemap: &'a Tonemap,
    ldr: &'a mut [f32],
    hdr: &'a mut [f32],
}

impl<'a> ImageRows<'a> {
    /// The band's rows of the LDR and HDR images (`ldr`, `hdr`) from K frames' rows of
    /// `row_len` values, written into `rows` (resized here) and reduced with `mean`.
    pub(crate) fn new(
        rows: &'a mut Vec<f32>,
        frames: usize,
        row_len: usize,
        mean: &'a mut RowMean,
        tonemap: &'a Tonemap,
        ldr: &'a mut [f32],
        hdr: &'a mut [f32],
    ) -> Self {
        rows.resize(frames * row_len, 0.0);
        Self { rows, row_len, mean, tonemap, ldr, hdr }
    }
}

impl BandRows for ImageRows<'_> {
    #[inline(always)]
    fn row(&mut self, k: usize, _yb: usize, row_len: usize) -> &mut [f32] {
        debug_assert_eq!(row_len, self.row_len);
        &mut self.rows[k * row_len..][..row_len]
    }

    fn done(&mut self, yb: usize) {
        let n = self.row_len;
        let rows = &self.rows[..];
        let (l, h) = (&mut self.ldr[yb * n..][..n], &mut self.hdr[yb * n..][..n]);
        self.mean.image_row(|| rows.chunks_exact(n), self.tonemap, l, h);
    }
}

/// Mean over the K frames of `frames` (K, H*W*3) after `map`, one output row at a time
/// (see [`RowMean::mean`]).
#[cfg(test)]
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
        let rows = (0..k).map(|f| &frames[f * n + start..][..row_len]);
        RowMean::default().mean(rows, dst, &map);
    })?;
    Ok(out)
}

/// `(1/K) sum_k T(F_k)`: the paper's LDR output.
#[cfg(test)]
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
#[cfg(test)]
pub fn mean_hdr(frames: &[f32], k: usize, width: usize, exec: &Exec) -> Result<Vec<f32>> {
    mean_of_frames(frames, k, width * 3, exec, |src, dst| dst.copy_from_slice(src))
}
