//! Out-of-core filtering: the image cut into strips of whole rows, each filtered from its
//! rows plus a halo of `radius` rows on either side (docs/method.md section 5).
//!
//! Strips span the whole width: frame files store whole scanlines, so a narrower tile would
//! decode the same rows anyway, and strips cut at multiples of [`BAND_ROWS`] give bitwise the
//! in-memory result (see [`crate::pipeline::bands::run_bands`]).

use std::ops::Range;

use crate::error::{Error, Result};
use crate::pipeline::bands::BAND_ROWS;
use crate::stack::input_rows;
use crate::stack::MAX_SIDE;

/// One strip: the image rows it outputs and the rows it reads.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Strip {
    pub output: Range<usize>,
    pub input: Range<usize>,
}

/// `tile_rows` rounded up to a whole number of bands (at least one).
pub fn strip_rows(tile_rows: usize) -> usize {
    tile_rows.max(1).div_ceil(BAND_ROWS) * BAND_ROWS
}

/// The strips that cover an image of `height` rows, in order, for a filter of `radius`.
pub fn strips(height: usize, tile_rows: usize, radius: usize) -> Result<Vec<Strip>> {
    if height == 0 || height > MAX_SIDE {
        return Err(Error::Dimension(format!(
            "an image of {height} rows cannot be cut into strips (1 to {MAX_SIDE} rows)"
        )));
    }
    let step = strip_rows(tile_rows.min(MAX_SIDE));
    Ok((0..height)
        .step_by(step)
        .map(|y0| {
            let output = y0..(y0 + step).min(height);
            let input = input_rows(&output, radius, height);
            Strip { output, input }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_cover_the_image_once_with_halos() {
        for (h, t, r) in [(1, 1, 0), (100, 1, 3), (100, 64, 3), (65, 32, 40), (256, 1000, 7)] {
            let s = strips(h, t, r).unwrap();
            assert_eq!(s[0].output.start, 0);
            assert_eq!(s.last().unwrap().output.end, h);
            for pair in s.windows(2) {
                assert_eq!(pair[0].output.end, pair[1].output.start);
            }
            for st in &s {
                assert_eq!(st.output.start % BAND_ROWS, 0);
                assert_eq!(st.input.start, st.output.start.saturating_sub(r));
                assert_eq!(st.input.end, (st.output.end + r).min(h));
            }
        }
        assert_eq!(strip_rows(1), BAND_ROWS);
        assert_eq!(strip_rows(BAND_ROWS + 1), 2 * BAND_ROWS);
        assert!(strips(0, 64, 3).is_err());
    }
}
