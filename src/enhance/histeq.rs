//! Histogram equalisation, 8-bit:
//!
//! - of a plane, as OpenCV's `equalizeHist`: with `i0` the lowest level present and `n` the
//!   pixel count, level `i > i0` maps to `round(255 * (cdf(i) - h(i0)) / (n - h(i0)))`, `i0`
//!   to 0 (an image of one level stays as it is);
//! - `hist-eq`: every RGB channel on its own (a gray image is its one plane);
//! - `hist-eq-hsv`: the value `V = max(R, G, B)` equalised, each pixel's R, G and B scaled by
//!   `V' / V` (rounded), which keeps hue and saturation exactly (OpenCV's 8-bit HSV round trip
//!   would quantise the hue to 2 degrees);
//! - `hist-eq-ycbcr`: the luma `Y = 0.299 R + 0.587 G + 0.114 B` (BT.601, OpenCV's YCrCb)
//!   equalised at its rounded level, and `Y' - Y` added to R, G and B, which keeps Cb and Cr
//!   (differences of B and R from Y) exactly.
//!
//! Gray images are equalised as a plane by all three.

use image::{DynamicImage, GrayImage, RgbImage};

use super::round_to_level;

/// Which histogram equalisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum HistEq {
    Rgb,
    Hsv,
    Ycbcr,
}

/// `equalizeHist`'s look-up table for the histogram of `values`.
pub fn equalize_lut(values: impl Iterator<Item = u8>) -> [u8; 256] {
    let mut hist = [0usize; 256];
    let mut n = 0usize;
    for v in values {
        hist[usize::from(v)] += 1;
        n += 1;
    }
    let mut lut = [0u8; 256];
    let Some(i0) = hist.iter().position(|&k| k > 0) else {
        return lut;
    };
    if hist[i0] == n {
        lut[i0] = i0 as u8;
        return lut;
    }
    let scale = 255.0_f32 / (n - hist[i0]) as f32;
    let mut sum = 0usize;
    for i in i0 + 1..256 {
        sum += hist[i];
        lut[i] = round_to_level(sum as f32 * scale);
    }
    lut
}

fn equalize_gray(g: &GrayImage) -> GrayImage {
    let lut = equalize_lut(g.iter().copied());
    let mut out = g.clone();
    for v in out.iter_mut() {
        *v = lut[usize::from(*v)];
    }
    out
}

/// `img` equalised; gray images as a plane.
pub fn hist_eq(img: &DynamicImage, kind: HistEq) -> DynamicImage {
    if !img.color().has_color() {
        return DynamicImage::ImageLuma8(equalize_gray(&img.to_luma8()));
    }
    let mut rgb: RgbImage = img.to_rgb8();
    match kind {
        HistEq::Rgb => {
            let luts: [[u8; 256]; 3] =
                std::array::from_fn(|c| equalize_lut(rgb.pixels().map(|p| p.0[c])));
            for p in rgb.pixels_mut() {
                for c in 0..3 {
                    p.0[c] = luts[c][usize::from(p.0[c])];
                }
            }
        }
        HistEq::Hsv => {
            let lut = equalize_lut(rgb.pixels().map(|p| p.0.into_iter().max().unwrap_or(0)));
            for p in rgb.pixels_mut() {
                let v = p.0.into_iter().max().unwrap_or(0);
                if v > 0 {
                    let k = f32::from(lut[usize::from(v)]) / f32::from(v);
                    for c in &mut p.0 {
                        *c = (f32::from(*c) * k).round().clamp(0.0, 255.0) as u8;
                    }
                }
            }
        }
        HistEq::Ycbcr => {
            let luma = |p: &image::Rgb<u8>| {
                0.299 * f32::from(p.0[0]) + 0.587 * f32::from(p.0[1]) + 0.114 * f32::from(p.0[2])
            };
            let level = |y: f32| y.round().clamp(0.0, 255.0) as u8;
            let lut = equalize_lut(rgb.pixels().map(|p| level(luma(p))));
            for p in rgb.pixels_mut() {
                let y = luma(p);
                let dy = f32::from(lut[usize::from(level(y))]) - y;
                for c in &mut p.0 {
                    *c = (f32::from(*c) + dy).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
    }
    DynamicImage::ImageRgb8(rgb)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::enhance::clahe::tests::test_image;

    /// OpenCV 5.1.0's `equalizeHist` of the CLAHE test image, committed:
    /// `cv2.imwrite("tests/data/equalize_opencv_67x45.png", cv2.equalizeHist(img(67, 45)))`
    /// with `img` of `clahe::tests::clahe_equals_opencv`.
    #[test]
    fn equalize_equals_opencv() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        let expected = image::open(dir.join("equalize_opencv_67x45.png"))
            .expect("committed OpenCV output")
            .to_luma8();
        let ours = hist_eq(&DynamicImage::ImageLuma8(test_image(67, 45)), HistEq::Rgb);
        assert_eq!(ours.to_luma8(), expected);
        // One level stays.
        assert_eq!(equalize_lut([9u8; 5].into_iter())[9], 9);
    }

    fn colour() -> RgbImage {
        RgbImage::from_fn(30, 20, |x, y| {
            image::Rgb([
                (10 + x * 2) as u8,
                (40 + y * 3) as u8,
                (60 + (x * y) % 50) as u8,
            ])
        })
    }

    #[test]
    fn rgb_equalises_each_channel() {
        let img = colour();
        let out = hist_eq(&DynamicImage::ImageRgb8(img.clone()), HistEq::Rgb).to_rgb8();
        for c in 0..3 {
            let plane = GrayImage::from_fn(30, 20, |x, y| image::Luma([img.get_pixel(x, y).0[c]]));
            let eq = equalize_gray(&plane);
            assert!(
                out.enumerate_pixels()
                    .all(|(x, y, p)| p.0[c] == eq.get_pixel(x, y).0[0])
            );
        }
    }

    #[test]
    fn hsv_keeps_hue_and_saturation_and_ycbcr_keeps_chroma() {
        let img = colour();
        let hsv = hist_eq(&DynamicImage::ImageRgb8(img.clone()), HistEq::Hsv).to_rgb8();
        let lut = equalize_lut(img.pixels().map(|p| *p.0.iter().max().unwrap()));
        for (p, q) in img.pixels().zip(hsv.pixels()) {
            let (v, v2) = (*p.0.iter().max().unwrap(), *q.0.iter().max().unwrap());
            assert_eq!(v2, lut[usize::from(v)]);
            // Each channel scaled by V'/V, to within the rounding.
            let k = f32::from(v2) / f32::from(v);
            for c in 0..3 {
                assert!((f32::from(q.0[c]) - f32::from(p.0[c]) * k).abs() <= 0.5 + 1e-4);
            }
        }
        let ycc = hist_eq(&DynamicImage::ImageRgb8(img.clone()), HistEq::Ycbcr).to_rgb8();
        for (p, q) in img.pixels().zip(ycc.pixels()) {
            // R - G and B - G (so Cb and Cr) change only by the rounding, unless clipped.
            if q.0.iter().all(|&c| c > 0 && c < 255) {
                for c in [0, 2] {
                    let before = i32::from(p.0[c]) - i32::from(p.0[1]);
                    let after = i32::from(q.0[c]) - i32::from(q.0[1]);
                    assert!((before - after).abs() <= 1, "{p:?} -> {q:?}");
                }
            }
        }
        // Gray images: the plane, whichever kind.
        let gray = DynamicImage::ImageLuma8(test_image(20, 10));
        assert_eq!(hist_eq(&gray, HistEq::Hsv), hist_eq(&gray, HistEq::Rgb));
    }
}
