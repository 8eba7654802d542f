//! A borrowed, validated description of a stack of K frames.

use std::ops::Range;

use crate::error::{Error, Result};
use crate::offsets::{Offsets, MAX_FRAMES};

/// Largest width or height accepted; it keeps `K * H * W * 3` far from overflowing `usize`.
pub const MAX_SIDE: usize = 1 << 16;

/// K frames of H x W pixels, all buffers frame-major and row-major, channels interleaved:
/// `color`, `albedo`, `normal` are (K, H, W, 3), `depth` is (K, H, W), `offsets` one per frame
/// (or per pixel, see [`StackView::with_sobol`]).
///
/// The H rows may be a strip of a taller image (out-of-core filtering): rows
/// `first_row..first_row + height` of an image of `image_height` rows (see [`StackView::strip_of`]).
#[derive(Debug, Clone, Copy)]
pub struct StackView<'a> {
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    /// The image row of this view's first row (0 for a whole image).
    pub first_row: usize,
    /// Rows of the whole image (`height` for a whole image).
    pub image_height: usize,
    pub color: &'a [f32],
    pub albedo: &'a [f32],
    pub normal: &'a [f32],
    pub depth: &'a [f32],
    pub offsets: Offsets<'a>,
    /// Per frame the window of the image it covers, `[x0, y0, x1, y1]` (image pixels,
    /// half-open); None: every frame covers the whole image. Outside its window a frame's
    /// values are not read (see [`StackView::with_crops`]).
    pub crops: Option<&'a [[u32; 4]]>,
}

fn check_len(buffer: &'static str, actual: usize, expected: usize, shape: String) -> Result<()> {
    if actual == expected {
        Ok(())
    } else {
        Err(Error::BufferSize { buffer, actual, expected, shape })
    }
}

impl<'a> StackView<'a> {
    /// Describes and validates a stack: sizes agree, dimensions are in range, offsets finite.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        frames: usize,
        height: usize,
        width: usize,
        color: &'a [f32],
        albedo: &'a [f32],
        normal: &'a [f32],
        depth: &'a [f32],
        offsets: &'a [[f32; 2]],
    ) -> Result<Self> {
        if frames == 0 {
            return Err(Error::Dimension("a stack needs at least one frame (K = 0)".into()));
        }
        if frames > MAX_FRAMES {
            return Err(Error::Dimension(format!(
                "K = {frames} frames is more than the supported {MAX_FRAMES}"
            )));
        }
        if height == 0 || width == 0 {
            return Err(Error::Dimension(format!("frames of {width}x{height} pixels are empty")));
        }
        if height > MAX_SIDE || width > MAX_SIDE {
            return Err(Error::Dimension(format!(
                "frames of {width}x{height} pixels exceed the largest supported side of {MAX_SIDE}"
            )));
        }
        let pixels = frames * height * width;
        let rgb = format!("K={frames}, H={height}, W={width}, 3");
        check_len("color", color.len(), pixels * 3, rgb.clone())?;
        check_len("albedo", albedo.len(), pixels * 3, rgb.clone())?;
        check_len("normal", normal.len(), pixels * 3, rgb)?;
        check_len("depth", depth.len(), pixels, format!("K={frames}, H={height}, W={width}"))?;
        check_len("offsets", offsets.len(), frames, format!("K={frames}, 2"))?;
        for (frame, o) in offsets.iter().enumerate() {
            if !(o[0].is_finite() && o[1].is_finite()) {
                return Err(Error::Offset { frame, x: o[0], y: o[1] });
            }
        }
        Ok(Self {
            frames,
            height,
            width,
            first_row: 0,
            image_height: height,
            color,
            albedo,
            normal,
            depth,
            offsets: Offsets::Frames(offsets),
            crops: None,
        })
    }

    /// Gives each frame its crop window `[x0, y0, x1, y1]` (image coordinates, half-open):
    /// a frame rendered only where the image needed more samples. Checks every window lies
    /// inside the image and is not empty, and that every pixel of this view's rows is
    /// covered by at least one frame. Call after [`StackView::strip_of`].
    pub fn with_crops(mut self, crops: &'a [[u32; 4]]) -> Result<Self> {
        check_len("crops", crops.len(), self.frames, format!("K={} windows", self.frames))?;
        for (frame, c) in crops.iter().enumerate() {
            let [x0, y0, x1, y1] = c.map(|v| v as usize);
            if !(x0 < x1 && y0 < y1 && x1 <= self.width && y1 <= self.image_height) {
                return Err(Error::Crop(format!(
                    "frame {frame}'s window [{x0}, {y0}, {x1}, {y1}] is empty or outside the \
                     {}x{} image",
                    self.width, self.image_height
                )));
            }
        }
        let mut spans: Vec<(usize, usize)> = Vec::with_capacity(self.frames);
        for y in self.rows() {
            spans.clear();
            spans.extend(
                crops
                    .iter()
                    .filter(|c| (c[1] as usize..c[3] as usize).contains(&y))
                    .map(|c| (c[0] as usize, c[2] as usize)),
            );
            spans.sort_unstable();
            let mut reach = 0;
            for &(a, b) in &spans {
                if a > reach {
                    break;
                }
                reach = reach.max(b);
            }
            if reach < self.width {
                return Err(Error::Crop(format!(
                    "no frame covers pixel ({reach}, {y}): the frames' windows must cover the image"
                )));
            }
        }
        self.crops = Some(crops);
        Ok(self)
    }

    /// Whether frame `j` covers image pixel (x, y).
    #[inline(always)]
    pub fn covers(&self, j: usize, x: usize, y: usize) -> bool {
        match self.crops {
            None => true,
            Some(c) => {
                let [x0, y0, x1, y1] = c[j].map(|v| v as usize);
                (x0..x1).contains(&x) && (y0..y1).contains(&y)
            }
        }
    }

    /// Whether some frame covers less than the whole image.
    pub fn cropped(&self) -> bool {
        let full = [0, 0, self.width as u32, self.image_height as u32];
        self.crops.is_some_and(|c| c.iter().any(|w| *w != full))
    }

    /// Gives every pixel its own offsets: frame k's are point `points[k]` of the pixel's
    /// scrambled Sobol sequence of `seed` (docs/method.md section 1), in place of the
    /// frames' shared offsets.
    pub fn with_sobol(mut self, seed: u32, points: &'a [u32]) -> Result<Self> {
        check_len("offsets", points.len(), self.frames, format!("K={} Sobol point indices", self.frames))?;
        self.offsets = Offsets::Sobol { seed, points };
        Ok(self)
    }

    /// Pixels in one frame.
    pub fn frame_pixels(&self) -> usize {
        self.height * self.width
    }

    /// Declares this view to be rows `first_row..first_row + height` of an image of
    /// `image_height` rows, so that windows are clipped at the image's borders, not the strip's.
    pub fn strip_of(mut self, first_row: usize, image_height: usize) -> Result<Self> {
        if image_height > MAX_SIDE || first_row + self.height > image_height {
            return Err(Error::Dimension(format!(
                "a strip of rows {first_row}..{} does not fit an image of {image_height} rows",
                first_row + self.height
            )));
        }
        self.first_row = first_row;
        self.image_height = image_height;
        Ok(self)
    }

    /// The image rows this view holds.
    pub fn rows(&self) -> std::ops::Range<usize> {
        self.first_row..self.first_row + self.height
    }

    /// Index of frame `j`'s pixel (x, y), y in image rows, in the per-pixel buffers.
    #[inline(always)]
    pub fn pixel(&self, j: usize, x: usize, y: usize) -> usize {
        debug_assert!(self.rows().contains(&y));
        (j * self.height + (y - self.first_row)) * self.width + x
    }
}

/// The input rows that filtering image rows `out` needs: `out` and `radius` rows either side,
/// clipped to the image.
pub fn input_rows(out: &Range<usize>, radius: usize, image_height: usize) -> Range<usize> {
    out.start.saturating_sub(radius)..(out.end + radius).min(image_height)
}

/// Checks that a strip holds [`input_rows`] of `out` for a window reaching `halo` rows,
/// and that the stack-wide depth scale is usable; `what` names the work in the error.
pub(crate) fn check_strip(
    stack: &StackView,
    out: &Range<usize>,
    halo: usize,
    depth_scale: f32,
    what: &str,
) -> Result<()> {
    let h = stack.image_height;
    let need = input_rows(out, halo, h);
    if out.is_empty() || out.end > h || need.start < stack.first_row || need.end > stack.rows().end {
        return Err(Error::Dimension(format!(
            "{what} rows {}..{} of {h} needs input rows {}..{}; the strip holds rows {}..{}",
            out.start,
            out.end,
            need.start,
            need.end,
            stack.first_row,
            stack.rows().end
        )));
    }
    if !(depth_scale.is_finite() && depth_scale > 0.0) {
        return Err(crate::error::param("depth_scale", format!("must be finite and > 0, got {depth_scale}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_mismatched_buffers() {
        let c = vec![0.0; 2 * 3 * 4 * 3];
        let d = vec![0.0; 2 * 3 * 4];
        let o = [[0.0; 2]; 2];
        assert!(StackView::new(2, 3, 4, &c, &c, &c, &d, &o).is_ok());
        let err = StackView::new(2, 3, 4, &c[1..], &c, &c, &d, &o).unwrap_err();
        assert!(err.to_string().starts_with("color has 71 values, expected 72"), "{err}");
        assert!(StackView::new(2, 3, 4, &c, &c, &c, &d[1..], &o).is_err());
        assert!(StackView::new(2, 3, 4, &c, &c, &c, &d, &o[..1]).is_err());
        assert!(StackView::new(0, 3, 4, &[], &[], &[], &[], &[]).is_err());
        let bad = [[0.0, f32::NAN], [0.0, 0.0]];
        let err = StackView::new(2, 3, 4, &c, &c, &c, &d, &bad).unwrap_err();
        assert!(matches!(err, Error::Offset { frame: 0, .. }));
    }
}
