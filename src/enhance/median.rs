//! Median filters: the square median of OpenCV's `medianBlur` (3x3 or 5x5, borders
//! replicated) and the adaptive median filter of Gonzalez & Woods (Digital Image Processing,
//! 3rd ed., sec. 5.3.3): per pixel the window grows from 3x3 until its median is no impulse
//! (`min < median < max`) or the window reaches `max_window`; the pixel keeps its value when
//! it is no impulse itself (`min < z < max`), else takes the median (at the largest window,
//! the median either way). Colour images are filtered per channel.

use image::{DynamicImage, GrayImage, RgbImage};
use rayon::prelude::*;

/// The square median's window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MedianParams {
    /// Side of the window: 3 or 5 (the papers use 3; OpenCV's fast 8-bit sizes).
    pub ksize: u32,
}

impl Default for MedianParams {
    fn default() -> Self {
        Self { ksize: 3 }
    }
}

/// The adaptive median's largest window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptiveMedianParams {
    /// Largest side of the window (odd, at least 3): 7 as in Gonzalez & Woods' example.
    pub max_window: u32,
}

impl Default for AdaptiveMedianParams {
    fn default() -> Self {
        Self { max_window: 7 }
    }
}

/// Errors of the median filters.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MedianError {
    #[error("median window {ksize}: 3 or 5")]
    Window { ksize: u32 },
    #[error("adaptive median window {max_window}: odd and at least 3")]
    AdaptiveWindow { max_window: u32 },
}

/// The window of radius `r` around `(x, y)`, borders replicated, into `buf`.
fn window(px: &[u8], w: usize, h: usize, x: usize, y: usize, r: usize, buf: &mut Vec<u8>) {
    buf.clear();
    for dy in 0..=2 * r {
        let yy = (y + dy).saturating_sub(r).min(h - 1);
        let row = &px[yy * w..(yy + 1) * w];
        for dx in 0..=2 * r {
            buf.push(row[(x + dx).saturating_sub(r).min(w - 1)]);
        }
    }
}

/// The median of a window of odd length (at most 49 values).
fn median_of(buf: &mut [u8]) -> u8 {
    let k = buf.len() / 2;
    *buf.select_nth_unstable(k).1
}

/// The square median of a plane: every row at once, column by column, by an odd-even
/// transposition sort of the window's `(2r + 1)²` values (that many rounds sort any input), so
/// the compare-exchanges run over whole rows (vectorised byte min / max).
fn median_plane(px: &[u8], w: usize, h: usize, r: usize) -> Vec<u8> {
    let n = (2 * r + 1) * (2 * r + 1);
    // Each row extended by r replicated pixels on either side.
    let padded: Vec<Vec<u8>> = (0..h)
        .map(|y| {
            let row = &px[y * w..(y + 1) * w];
            (0..w + 2 * r)
                .map(|i| row[i.saturating_sub(r).min(w - 1)])
                .collect()
        })
        .collect();
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let mut lanes: Vec<Vec<u8>> = Vec::with_capacity(n);
            for dy in 0..=2 * r {
                let src = &padded[(y + dy).saturating_sub(r).min(h - 1)];
                for dx in 0..=2 * r {
                    lanes.push(src[dx..dx + w].to_vec());
                }
            }
            for round in 0..n {
                let mut k = round % 2;
                while k + 1 < n {
                    let (head, tail) = lanes.split_at_mut(k + 1);
                    let (a, b) = (&mut head[k], &mut tail[0]);
                    for (p, q) in a.iter_mut().zip(b.iter_mut()) {
                        let (lo, hi) = ((*p).min(*q), (*p).max(*q));
                        *p = lo;
                        *q = hi;
                    }
                    k += 2;
                }
            }
            row.copy_from_slice(&lanes[n / 2]);
        });
    out
}

fn adaptive_plane(px: &[u8], w: usize, h: usize, max_r: usize) -> Vec<u8> {
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let mut buf = Vec::with_capacity((2 * max_r + 1) * (2 * max_r + 1));
            for (x, o) in row.iter_mut().enumerate() {
                let z = px[y * w + x];
                let mut value = z;
                for r in 1..=max_r {
                    window(px, w, h, x, y, r, &mut buf);
                    let (lo, hi) = buf
                        .iter()
                        .fold((u8::MAX, u8::MIN), |(a, b), &v| (a.min(v), b.max(v)));
                    let med = median_of(&mut buf);
                    if lo < med && med < hi {
                        value = if lo < z && z < hi { z } else { med };
                        break;
                    }
                    value = med;
                }
                *o = value;
            }
        });
    out
}

/// Apply a plane filter to every channel of a gray or colour image (other layouts as RGB).
pub(crate) fn per_channel(
    img: &DynamicImage,
    f: impl Fn(&[u8], usize, usize) -> Vec<u8>,
) -> DynamicImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return img.clone();
    }
    if !img.color().has_color() {
        let g = img.to_luma8();
        let out = f(g.as_raw(), w, h);
        return GrayImage::from_raw(w as u32, h as u32, out)
            .map_or_else(|| img.clone(), Into::into);
    }
    let rgb = img.to_rgb8();
    let planes: Vec<Vec<u8>> = (0..3)
        .map(|c| {
            let plane: Vec<u8> = rgb.pixels().map(|p| p.0[c]).collect();
            f(&plane, w, h)
        })
        .collect();
    let out: Vec<u8> = (0..w * h)
        .flat_map(|i| [planes[0][i], planes[1][i], planes[2][i]])
        .collect();
    RgbImage::from_raw(w as u32, h as u32, out).map_or_else(|| img.clone(), Into::into)
}

/// The square median (`medianBlur`), per channel.
///
/// # Errors
/// A window other than 3 or 5.
pub fn median(img: &DynamicImage, params: &MedianParams) -> Result<DynamicImage, MedianError> {
    if !matches!(params.ksize, 3 | 5) {
        return Err(MedianError::Window {
            ksize: params.ksize,
        });
    }
    let r = params.ksize as usize / 2;
    Ok(per_channel(img, |px, w, h| median_plane(px, w, h, r)))
}

/// The adaptive median filter, per channel.
///
/// # Errors
/// A largest window that is even or below 3.
pub fn adaptive_median(
    img: &DynamicImage,
    params: &AdaptiveMedianParams,
) -> Result<DynamicImage, MedianError> {
    if params.max_window < 3 || params.max_window.is_multiple_of(2) {
        return Err(MedianError::AdaptiveWindow {
            max_window: params.max_window,
        });
    }
    let max_r = params.max_window as usize / 2;
    Ok(per_channel(img, |px, w, h| adaptive_plane(px, w, h, max_r)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn noise_image(w: u32, h: u32, seed: u64) -> GrayImage {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        GrayImage::from_fn(w, h, |_, _| image::Luma([rng.random_range(0..=255u8)]))
    }

    /// The median by its definition: the window's values with the borders replicated, sorted,
    /// the middle one.
    fn slow_median(img: &GrayImage, r: i64) -> GrayImage {
        let (w, h) = (i64::from(img.width()), i64::from(img.height()));
        GrayImage::from_fn(img.width(), img.height(), |x, y| {
            let mut v = Vec::new();
            for dy in -r..=r {
                for dx in -r..=r {
                    let xx = (i64::from(x) + dx).clamp(0, w - 1) as u32;
                    let yy = (i64::from(y) + dy).clamp(0, h - 1) as u32;
                    v.push(img.get_pixel(xx, yy).0[0]);
                }
            }
            v.sort_unstable();
            image::Luma([v[v.len() / 2]])
        })
    }

    #[test]
    fn median_equals_the_definition() {
        for (w, h) in [(1, 1), (2, 7), (31, 17)] {
            let img = noise_image(w, h, 3);
            for ksize in [3, 5] {
                let fast = median(
                    &DynamicImage::ImageLuma8(img.clone()),
                    &MedianParams { ksize },
                )
                .unwrap()
                .to_luma8();
                assert_eq!(
                    fast,
                    slow_median(&img, i64::from(ksize / 2)),
                    "{w}x{h} k{ksize}"
                );
            }
        }
        // Colour: each channel alone.
        let rgb = RgbImage::from_fn(19, 11, |x, y| {
            image::Rgb([(x * 13) as u8, (y * 29) as u8, ((x * y) % 256) as u8])
        });
        let out = median(
            &DynamicImage::ImageRgb8(rgb.clone()),
            &MedianParams::default(),
        )
        .unwrap()
        .to_rgb8();
        for c in 0..3 {
            let plane = GrayImage::from_fn(19, 11, |x, y| image::Luma([rgb.get_pixel(x, y).0[c]]));
            let expected = slow_median(&plane, 1);
            assert!(
                out.enumerate_pixels()
                    .all(|(x, y, p)| p.0[c] == expected.get_pixel(x, y).0[0])
            );
        }
        assert_eq!(
            median(
                &DynamicImage::ImageLuma8(noise_image(4, 4, 1)),
                &MedianParams { ksize: 4 }
            ),
            Err(MedianError::Window { ksize: 4 })
        );
    }

    /// Salt and pepper on a smooth ramp: the adaptive median restores the impulses and leaves
    /// the clean pixels exactly as they were (a plain median would also blur the ramp's detail).
    #[test]
    fn adaptive_median_removes_impulses_and_keeps_the_rest() {
        let clean = GrayImage::from_fn(40, 30, |x, y| image::Luma([(40 + 3 * x + 2 * y) as u8]));
        let mut noisy = clean.clone();
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(5);
        let mut hit = Vec::new();
        for _ in 0..120 {
            let (x, y) = (rng.random_range(0..40), rng.random_range(0..30));
            noisy.put_pixel(
                x,
                y,
                image::Luma([if rng.random_bool(0.5) { 0 } else { 255 }]),
            );
            hit.push((x, y));
        }
        let out = adaptive_median(
            &DynamicImage::ImageLuma8(noisy.clone()),
            &AdaptiveMedianParams::default(),
        )
        .unwrap()
        .to_luma8();
        let mut restored_error = 0u32;
        for (x, y, p) in out.enumerate_pixels() {
            let truth = clean.get_pixel(x, y).0[0];
            if hit.contains(&(x, y)) {
                restored_error = restored_error.max(u32::from(p.0[0].abs_diff(truth)));
            } else {
                // Unhit pixels of a strictly increasing ramp are never their window's extreme
                // unless on the image's border corner: they stay.
                let n = noisy.get_pixel(x, y).0[0];
                if n == truth && x > 0 && y > 0 && x < 39 && y < 29 {
                    assert_eq!(p.0[0], truth, "({x}, {y})");
                }
            }
        }
        // An impulse becomes a median of its neighbours on the ramp: within a few levels.
        assert!(
            restored_error <= 12,
            "worst restored impulse off by {restored_error}"
        );
        assert_eq!(
            adaptive_median(
                &DynamicImage::ImageLuma8(clean),
                &AdaptiveMedianParams { max_window: 4 }
            ),
            Err(MedianError::AdaptiveWindow { max_window: 4 })
        );
    }
}
