//! Output rows in bands, pipelined: the CPU prepares band b + 1 and copies it for upload
//! while the card filters band b, so that the card holds at most two bands (their halo
//! rows included), not the strip or the image.

use std::ops::Range;
use std::time::Instant;

use crate::run::InFlight;
use crate::{Gpu, Result, Steps};

/// Bytes of a band's uploaded planes and output that the automatic band height aims at.
pub const BAND_BYTES: usize = 256 << 20;
/// Rows of a band at least: fewer would spend a large share on the halo each repeats.
pub const MIN_BAND_ROWS: usize = 64;
/// Rows of a band at most: a kernel dispatches a workgroup row per image row, and a card
/// may take no more than 65535 in a dimension.
pub const MAX_BAND_ROWS: usize = 16384;

impl Gpu {
    /// Cuts `out` into bands of rows for a kernel that needs `row_bytes` on the card per
    /// row: [`BAND_BYTES`] each (from [`MIN_BAND_ROWS`] to [`MAX_BAND_ROWS`] rows), or the
    /// rows [`Gpu::set_band_rows`] set.
    pub(crate) fn bands(&self, out: &Range<usize>, row_bytes: usize) -> Vec<Range<usize>> {
        let auto = (BAND_BYTES / row_bytes.max(1)).clamp(MIN_BAND_ROWS, MAX_BAND_ROWS);
        let rows = self.band_rows.unwrap_or(auto).clamp(1, MAX_BAND_ROWS);
        out.clone().step_by(rows).map(|y| y..(y + rows).min(out.end)).collect()
    }

    /// Runs `bands` through `prepare` (CPU), `submit` (upload and kernels, not waited
    /// for; None where the band has nothing for the card) and `finish` (CPU, with the
    /// band's output), the card working on one band while the CPU prepares the next. A
    /// single band is timed apart (each part waited for).
    pub(crate) fn pipelined<P, R>(
        &self,
        bands: &[Range<usize>],
        mut prepare: impl FnMut(Range<usize>) -> Result<P>,
        mut submit: impl FnMut(&P, bool) -> Result<Option<InFlight>>,
        mut finish: impl FnMut(P, Option<Vec<f32>>) -> Result<R>,
    ) -> Result<(Vec<R>, Steps)> {
        let timed = bands.len() == 1;
        let mut steps = Steps { bands: bands.len(), ..Steps::default() };
        let mut done = Vec::with_capacity(bands.len());
        let mut pending: Option<(P, Option<InFlight>)> = None;
        let mut land = |pending: Option<(P, Option<InFlight>)>, steps: &mut Steps| -> Result<Option<R>> {
            let Some((p, run)) = pending else { return Ok(None) };
            let out = match run {
                Some(run) => {
                    let (out, timing) = self.collect(run)?;
                    steps.card.add(timing);
                    Some(out)
                }
                None => None,
            };
            let t = Instant::now();
            let r = finish(p, out)?;
            steps.finish += t.elapsed().as_secs_f64();
            Ok(Some(r))
        };
        for band in bands {
            let t = Instant::now();
            let p = prepare(band.clone())?;
            steps.prepare += t.elapsed().as_secs_f64();
            let run = submit(&p, timed)?;
            // this band's buffers and those of the one before it, until that one lands
            let bytes = |r: &Option<InFlight>| r.as_ref().map_or(0, |r| r.card_bytes);
            let before = pending.as_ref().map_or(0, |(_, r)| bytes(r));
            steps.card_bytes = steps.card_bytes.max(before + bytes(&run));
            done.extend(land(pending.take(), &mut steps)?);
            pending = Some((p, run));
        }
        done.extend(land(pending.take(), &mut steps)?);
        Ok((done, steps))
    }
}
