//! Precomputed bilinear remapping: an output image whose every pixel samples a fixed source
//! position, as OpenCV's `initUndistortRectifyMap` + `remap(INTER_LINEAR, BORDER_CONSTANT)`
//! with fixed-point maps (`CV_16SC2` + interpolation weights).
//!
//! # Table
//!
//! A [`RemapTable`] holds, per output pixel, the source position `(u, v)` split into the index
//! of its top-left neighbour `(x0, y0)` and fractional weights `fx = u - x0`, `fy = v - y0`
//! quantised to [`FRAC_BITS`] bits (1/1024 px). Pixel centres are at integer coordinates, so a
//! source position is *valid* when all four neighbours exist: `0 <= u <= width - 1` and
//! `0 <= v <= height - 1`. Invalid output pixels are 0 (`BORDER_CONSTANT`);
//! [`RemapTable::valid_mask`] says which they are. At the right or bottom edge (`u = width - 1`)
//! the neighbour index is moved one pixel left with `fx = 1`, so no read leaves the image.
//!
//! # Arithmetic
//!
//! With `S = 2^FRAC_BITS`, `top = p00 (S - fx) + p01 fx`, `bottom = p10 (S - fx) + p11 fx`,
//! `value = (top (S - fy) + bottom fy + S²/2) >> 2 FRAC_BITS`; everything fits `u32`
//! (`255 S² < 2^28`). The position is rounded to 1/2048 px at worst, so on an 8-bit image the
//! result differs from exact (f64) bilinear interpolation at the same position by less than
//! `0.5 + 255 / 2048 · 2 ≈ 0.75` gray levels ([`bilinear_reference`] is that reference).
//!
//! Rows are remapped in parallel with rayon; the result does not depend on the thread count.

use image::{GrayImage, RgbImage};
use nalgebra::Vector2;
use rayon::prelude::*;

/// Bits of the fractional weights: positions are quantised to `1 / 2^FRAC_BITS` px.
pub const FRAC_BITS: u32 = 10;
const ONE: u32 = 1 << FRAC_BITS;
/// Marks an output pixel with no valid source.
const INVALID: u32 = u32::MAX;

/// Why a table cannot be built or applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum RemapError {
    /// The source image does not have the size the table was built for.
    #[error("source image is {got_width}x{got_height}, the table was built for {width}x{height}")]
    SourceSize {
        width: u32,
        height: u32,
        got_width: u32,
        got_height: u32,
    },
    /// The source image is too large for 32-bit pixel offsets.
    #[error("source image {width}x{height} is too large for a remap table")]
    SourceTooLarge { width: u32, height: u32 },
}

/// One output pixel: the source offset of its top-left neighbour (`y0 * width + x0`) and the
/// quantised fractions, or `offset == INVALID`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Entry {
    offset: u32,
    fx: u16,
    fy: u16,
}

const INVALID_ENTRY: Entry = Entry {
    offset: INVALID,
    fx: 0,
    fy: 0,
};

/// A fixed-point bilinear remap from a `source_width x source_height` image to a
/// `width x height` one (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct RemapTable {
    width: u32,
    height: u32,
    source_width: u32,
    source_height: u32,
    /// Row-major, `width * height`.
    entries: Vec<Entry>,
}

impl RemapTable {
    /// Build the table of a `width x height` output whose pixel `(x, y)` samples the source at
    /// `map(x, y)`; `None`, non-finite or off-image positions make the pixel invalid. `map` is
    /// called once per pixel, rows in parallel.
    ///
    /// # Errors
    ///
    /// [`RemapError::SourceTooLarge`] when `3 * source_width * source_height` does not fit
    /// `u32`.
    ///
    /// # Example
    ///
    /// ```
    /// use image::GrayImage;
    /// use nalgebra::Vector2;
    /// use reefmap::stereo::remap::RemapTable;
    ///
    /// // Shift by a quarter pixel to the right.
    /// let table = RemapTable::from_fn(4, 1, 4, 2, |x, y| {
    ///     Some(Vector2::new(f64::from(x) - 0.25, f64::from(y)))
    /// })?;
    /// let src = GrayImage::from_raw(4, 2, vec![0, 100, 200, 40, 0, 0, 0, 0]).unwrap();
    /// let out = table.remap_gray(&src)?;
    /// assert_eq!(out.as_raw(), &vec![0, 75, 175, 80]); // the first pixel samples u = -0.25
    /// # Ok::<(), reefmap::stereo::remap::RemapError>(())
    /// ```
    pub fn from_fn(
        width: u32,
        height: u32,
        source_width: u32,
        source_height: u32,
        map: impl Fn(u32, u32) -> Option<Vector2<f64>> + Sync,
    ) -> Result<Self, RemapError> {
        // Three channels' byte offsets must fit u32 (and so usize).
        if 3 * u64::from(source_width) * u64::from(source_height) >= u64::from(INVALID) {
            return Err(RemapError::SourceTooLarge {
                width: source_width,
                height: source_height,
            });
        }
        let mut entries = vec![INVALID_ENTRY; width as usize * height as usize];
        if width > 0 {
            entries
                .par_chunks_mut(width as usize)
                .enumerate()
                .for_each(|(y, row)| {
                    // `y < height <= u32::MAX`.
                    let y = y as u32;
                    for (x, entry) in (0..width).zip(row.iter_mut()) {
                        *entry = map(x, y)
                            .and_then(|p| quantise(&p, source_width, source_height))
                            .unwrap_or(INVALID_ENTRY);
                    }
                });
        }
        Ok(Self {
            width,
            height,
            source_width,
            source_height,
            entries,
        })
    }

    /// The output size `(width, height)`.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The source size `(width, height)` the table expects.
    pub fn source_size(&self) -> (u32, u32) {
        (self.source_width, self.source_height)
    }

    /// Whether output pixel `(x, y)` has a valid source (`false` outside the output).
    pub fn is_valid(&self, x: u32, y: u32) -> bool {
        x < self.width
            && y < self.height
            && self.entries[y as usize * self.width as usize + x as usize].offset != INVALID
    }

    /// 255 where the output pixel has a valid source, 0 where [`RemapTable::remap_gray`]
    /// writes 0 for want of one.
    pub fn valid_mask(&self) -> GrayImage {
        let data = self
            .entries
            .iter()
            .map(|e| if e.offset == INVALID { 0 } else { 255 })
            .collect();
        GrayImage::from_raw(self.width, self.height, data)
            .unwrap_or_else(|| GrayImage::new(self.width, self.height))
    }

    /// The fraction of output pixels with a valid source.
    pub fn valid_fraction(&self) -> f64 {
        if self.entries.is_empty() {
            return 0.0;
        }
        let valid = self.entries.iter().filter(|e| e.offset != INVALID).count();
        valid as f64 / self.entries.len() as f64
    }

    /// Remap a gray image (fixed-point bilinear, 0 where invalid).
    ///
    /// # Errors
    ///
    /// [`RemapError::SourceSize`] when `src` is not the table's source size.
    pub fn remap_gray(&self, src: &GrayImage) -> Result<GrayImage, RemapError> {
        self.check_source(src.width(), src.height())?;
        let data = self.remap_channels::<1>(src.as_raw());
        Ok(GrayImage::from_raw(self.width, self.height, data)
            .unwrap_or_else(|| GrayImage::new(self.width, self.height)))
    }

    /// Remap an RGB image channel by channel, as [`RemapTable::remap_gray`].
    ///
    /// # Errors
    ///
    /// [`RemapError::SourceSize`] when `src` is not the table's source size.
    pub fn remap_rgb(&self, src: &RgbImage) -> Result<RgbImage, RemapError> {
        self.check_source(src.width(), src.height())?;
        let data = self.remap_channels::<3>(src.as_raw());
        Ok(RgbImage::from_raw(self.width, self.height, data)
            .unwrap_or_else(|| RgbImage::new(self.width, self.height)))
    }

    fn check_source(&self, width: u32, height: u32) -> Result<(), RemapError> {
        if (width, height) != (self.source_width, self.source_height) {
            return Err(RemapError::SourceSize {
                width: self.source_width,
                height: self.source_height,
                got_width: width,
                got_height: height,
            });
        }
        Ok(())
    }

    /// The interleaved `C`-channel output; `src` has the source size (checked by callers).
    fn remap_channels<const C: usize>(&self, src: &[u8]) -> Vec<u8> {
        let row_len = self.width as usize * C;
        let mut out = vec![0_u8; row_len * self.height as usize];
        if row_len == 0 {
            return out;
        }
        let stride = self.source_width as usize * C;
        out.par_chunks_mut(row_len)
            .zip(self.entries.par_chunks(self.width as usize))
            .for_each(|(out_row, entries)| remap_row::<C>(entries, src, stride, out_row));
        out
    }
}

/// The entry of source position `p`, `None` where it is not valid (module docs).
fn quantise(p: &Vector2<f64>, source_width: u32, source_height: u32) -> Option<Entry> {
    let (u_max, v_max) = (
        f64::from(source_width) - 1.0,
        f64::from(source_height) - 1.0,
    );
    // Written so that NaN is invalid; a 1-pixel-wide source has no 2x2 neighbourhood.
    let inside = p.x >= 0.0 && p.x <= u_max && p.y >= 0.0 && p.y <= v_max;
    if !inside || source_width < 2 || source_height < 2 {
        return None;
    }
    let split = |c: f64, max_index: u32| -> (u32, u16) {
        // 0 <= c <= size - 1, so the casts are exact and in range.
        let i = (c.floor() as u32).min(max_index);
        let frac = ((c - f64::from(i)) * f64::from(ONE)).round();
        (i, frac.clamp(0.0, f64::from(ONE)) as u16)
    };
    let (x0, fx) = split(p.x, source_width - 2);
    let (y0, fy) = split(p.y, source_height - 2);
    Some(Entry {
        offset: y0 * source_width + x0,
        fx,
        fy,
    })
}

/// One output row: `C` interleaved channels, `stride` bytes per source row.
///
/// Per pixel: two bounds-checked 2-pixel reads and the blend in `i32`,
/// `top = p00 S + (p01 - p00) fx`, `bottom` likewise,
/// `value = (top S + (bottom - top) fy + S²/2) >> 2 FRAC_BITS`, equal to the formula of the
/// module docs. The loop is bound by its four scattered loads; a variant that gathers blocks of
/// 64 pixels first and then blends them in a vectorised `i16` loop measured twice as slow.
#[inline]
fn remap_row<const C: usize>(entries: &[Entry], src: &[u8], stride: usize, out: &mut [u8]) {
    let one = ONE as i32;
    let half = 1_i32 << (2 * FRAC_BITS - 1);
    for (e, px) in entries.iter().zip(out.chunks_exact_mut(C)) {
        if e.offset == INVALID {
            px.fill(0);
            continue;
        }
        // No overflow: `from_fn` keeps 3 x the source's pixel count below u32::MAX.
        let o = e.offset as usize * C;
        let (Some(top), Some(bottom)) = (
            src.get(o..o + 2 * C),
            src.get(o + stride..o + stride + 2 * C),
        ) else {
            px.fill(0);
            continue;
        };
        let (fx, fy) = (i32::from(e.fx), i32::from(e.fy));
        for c in 0..C {
            let (a, b) = (i32::from(top[c]), i32::from(top[C + c]));
            let (d, g) = (i32::from(bottom[c]), i32::from(bottom[C + c]));
            let t = a * one + (b - a) * fx;
            let u = d * one + (g - d) * fx;
            px[c] = ((t * one + (u - t) * fy + half) >> (2 * FRAC_BITS)) as u8;
        }
    }
}

/// Exact (f64) bilinear interpolation of `src` at `p`, the slow reference of
/// [`RemapTable::remap_gray`]: `None` where `p` is not valid (module docs).
pub fn bilinear_reference(src: &GrayImage, p: &Vector2<f64>) -> Option<f64> {
    let (w, h) = (src.width(), src.height());
    let inside = p.x >= 0.0 && p.x <= f64::from(w) - 1.0 && p.y >= 0.0 && p.y <= f64::from(h) - 1.0;
    if !inside {
        return None;
    }
    let (x0, y0) = (p.x.floor() as u32, p.y.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (p.x - f64::from(x0), p.y - f64::from(y0));
    let at = |x: u32, y: u32| f64::from(src.get_pixel(x, y).0[0]);
    let top = at(x0, y0) * (1.0 - fx) + at(x1, y0) * fx;
    let bottom = at(x0, y1) * (1.0 - fx) + at(x1, y1) * fx;
    Some(top * (1.0 - fy) + bottom * fy)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    fn noise_image(width: u32, height: u32, seed: u64) -> GrayImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let data = (0..width * height)
            .map(|_| rng.random_range(0..=255))
            .collect();
        GrayImage::from_raw(width, height, data).unwrap()
    }

    #[test]
    fn fixed_point_matches_f64_bilinear_on_noise_within_one_level() {
        // Noise has the steepest gradients an 8-bit image can have.
        let src = noise_image(64, 48, 7);
        let map = |x: u32, y: u32| {
            let (x, y) = (f64::from(x), f64::from(y));
            Some(Vector2::new(
                0.93 * x + 0.07 * y - 1.3 + 0.01 * (0.37 * y).sin(),
                1.04 * y - 0.02 * x + 0.6,
            ))
        };
        let table = RemapTable::from_fn(70, 50, 64, 48, map).unwrap();
        let fast = table.remap_gray(&src).unwrap();
        let mut worst = 0.0_f64;
        for y in 0..50 {
            for x in 0..70 {
                let value = f64::from(fast.get_pixel(x, y).0[0]);
                match bilinear_reference(&src, &map(x, y).unwrap()) {
                    Some(reference) => {
                        assert!(table.is_valid(x, y));
                        worst = worst.max((value - reference).abs());
                    }
                    None => {
                        assert!(!table.is_valid(x, y));
                        assert_eq!(value, 0.0);
                    }
                }
            }
        }
        assert!(worst <= 0.76, "worst difference {worst} gray levels");
        assert!(table.valid_fraction() > 0.5 && table.valid_fraction() < 1.0);
    }

    #[test]
    fn identity_table_copies_the_image_and_edges_stay_inside() {
        let src = noise_image(9, 5, 1);
        let table =
            RemapTable::from_fn(9, 5, 9, 5, |x, y| Some(Vector2::new(x.into(), y.into()))).unwrap();
        assert_eq!(table.remap_gray(&src).unwrap(), src);
        assert_eq!(table.valid_fraction(), 1.0);
        assert!(table.valid_mask().pixels().all(|p| p.0[0] == 255));
    }

    #[test]
    fn rgb_channels_are_remapped_like_gray_ones() {
        let planes: Vec<GrayImage> = (0..3).map(|c| noise_image(20, 10, 10 + c)).collect();
        let rgb = RgbImage::from_fn(20, 10, |x, y| {
            image::Rgb(std::array::from_fn(|c| planes[c].get_pixel(x, y).0[0]))
        });
        let table = RemapTable::from_fn(18, 12, 20, 10, |x, y| {
            Some(Vector2::new(
                f64::from(x) * 1.1 - 0.4,
                f64::from(y) * 0.8 + 0.3,
            ))
        })
        .unwrap();
        let out = table.remap_rgb(&rgb).unwrap();
        for (c, plane) in planes.iter().enumerate() {
            let gray = table.remap_gray(plane).unwrap();
            for (p, q) in out.pixels().zip(gray.pixels()) {
                assert_eq!(p.0[c], q.0[0]);
            }
        }
    }

    #[test]
    fn invalid_positions_give_zero_and_wrong_sizes_are_errors() {
        let table = RemapTable::from_fn(3, 1, 4, 4, |x, _| match x {
            0 => None,
            1 => Some(Vector2::new(f64::NAN, 1.0)),
            _ => Some(Vector2::new(3.01, 1.0)),
        })
        .unwrap();
        let src = GrayImage::from_pixel(4, 4, image::Luma([200]));
        assert_eq!(table.remap_gray(&src).unwrap().as_raw(), &vec![0, 0, 0]);
        assert_eq!(table.valid_fraction(), 0.0);
        assert_eq!(
            table.remap_gray(&GrayImage::new(5, 4)),
            Err(RemapError::SourceSize {
                width: 4,
                height: 4,
                got_width: 5,
                got_height: 4
            })
        );
        let tiny = RemapTable::from_fn(2, 2, 1, 1, |_, _| Some(Vector2::zeros())).unwrap();
        assert_eq!(tiny.valid_fraction(), 0.0);
    }
}
