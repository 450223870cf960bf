//! Raster images of the report: the Turbo colormap, PNG encoding, and the keyframe section's
//! two images (the rectified keyframe and its disparity, coloured).
//!
//! Turbo is the polynomial approximation of Google's colormap (Mikhailov, "Turbo, an improved
//! rainbow colormap for visualization", Google AI blog, 2019; the degree-5 fit of its
//! published GLSL version): perceptually smooth, dark blue at 0 through green to dark red at 1.
//!
//! A disparity is coloured over its 1st to 99th percentile (outliers saturate rather than
//! flatten the rest); invalid pixels (non-finite or `<= 0`) are black. Images larger than
//! [`MAX_PREVIEW_SIDE`] on a side are scaled down (the disparity by nearest neighbour, so
//! that invalid pixels stay black).

use std::io::Cursor;

use image::imageops::FilterType;
use image::{DynamicImage, ImageFormat, RgbImage};

use super::ReportError;
use super::html;
use super::summary::format_number;

/// The longest side of an image shown on the page, pixels.
pub(crate) const MAX_PREVIEW_SIDE: u32 = 1024;
/// The colour of invalid disparities.
const INVALID: [u8; 3] = [0, 0, 0];

/// Turbo at `x` in `[0, 1]` (clamped; NaN gives 0).
pub(crate) fn turbo(x: f64) -> [u8; 3] {
    let x = if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    let poly = |c: [f64; 6]| c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * (c[4] + x * c[5]))));
    let r = poly([
        0.135_721_38,
        4.615_392_6,
        -42.660_322_58,
        132.131_082_34,
        -152.942_393_96,
        59.286_379_43,
    ]);
    let g = poly([
        0.091_402_61,
        2.194_188_39,
        4.842_966_58,
        -14.185_033_33,
        4.277_298_57,
        2.829_566_04,
    ]);
    let b = poly([
        0.106_673_3,
        12.641_946_08,
        -60.582_048_36,
        110.362_767_71,
        -89.903_109_12,
        27.348_249_73,
    ]);
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

/// Turbo at `n` evenly spaced points, for a CSS gradient key.
pub(crate) fn turbo_stops(n: usize) -> Vec<[u8; 3]> {
    let last = n.saturating_sub(1).max(1) as f64;
    (0..n).map(|i| turbo(i as f64 / last)).collect()
}

/// `value` placed in `lo..hi` as a fraction (0.5 when the range is empty).
pub(crate) fn unit(value: f64, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        (value - lo) / (hi - lo)
    } else {
        0.5
    }
}

/// The `q`-quantile (`0..=1`) of sorted values, nearest rank; NaN for none.
pub(crate) fn quantile(sorted: &[f32], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = (q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64).round() as usize;
    f64::from(sorted[k])
}

/// `image` as PNG bytes; `what` names it in the error.
///
/// # Errors
/// [`ReportError::Encode`] when the encoder fails.
pub(crate) fn encode_png(image: &DynamicImage, what: &'static str) -> Result<Vec<u8>, ReportError> {
    let mut bytes = Vec::new();
    image
        .write_to(&mut Cursor::new(&mut bytes), ImageFormat::Png)
        .map_err(|e| ReportError::Encode {
            image: what,
            message: e.to_string(),
        })?;
    Ok(bytes)
}

/// The size of a preview of a `width x height` image: at most [`MAX_PREVIEW_SIDE`] on a side,
/// the aspect kept, at least 1 pixel.
pub(crate) fn preview_size(width: u32, height: u32) -> (u32, u32) {
    let longest = width.max(height);
    if longest <= MAX_PREVIEW_SIDE {
        return (width, height);
    }
    let scale = f64::from(MAX_PREVIEW_SIDE) / f64::from(longest);
    let fit = |v: u32| ((f64::from(v) * scale).round() as u32).max(1);
    (fit(width), fit(height))
}

/// The keyframe image as 8-bit gray or RGB (alpha dropped), scaled to [`preview_size`].
fn keyframe_preview(image: &DynamicImage) -> DynamicImage {
    let eight_bit = if image.color().has_color() {
        DynamicImage::ImageRgb8(image.to_rgb8())
    } else {
        DynamicImage::ImageLuma8(image.to_luma8())
    };
    let (w, h) = preview_size(eight_bit.width(), eight_bit.height());
    if (w, h) == (eight_bit.width(), eight_bit.height()) {
        eight_bit
    } else {
        eight_bit.resize_exact(w, h, FilterType::Triangle)
    }
}

/// The keyframe image's figure.
///
/// # Errors
/// [`ReportError::Encode`].
pub(crate) fn keyframe_figure(image: &DynamicImage) -> Result<String, ReportError> {
    if image.width() == 0 || image.height() == 0 {
        return Ok(html::note("The keyframe image is empty."));
    }
    let preview = keyframe_preview(image);
    let png = encode_png(&preview, "keyframe")?;
    let img = html::png_img(
        &png,
        preview.width(),
        preview.height(),
        "rectified keyframe",
        "",
    );
    let caption = format!(
        "Rectified cam0 image of a keyframe, {} x {} pixels{}.",
        image.width(),
        image.height(),
        scaled_note(image.width(), image.height(), preview.width())
    );
    Ok(html::figure_of_width(
        preview.width(),
        &img,
        &html::escape(&caption),
    ))
}

/// ", shown at W x H" when a preview is scaled down.
fn scaled_note(width: u32, height: u32, preview_width: u32) -> String {
    if preview_width == width {
        String::new()
    } else {
        let (w, h) = preview_size(width, height);
        format!(", shown at {w} x {h}")
    }
}

/// What the disparity preview shows.
#[derive(Debug, Clone)]
pub(crate) struct DisparityPreview {
    pub image: RgbImage,
    /// Smallest and largest valid disparity, pixels (NaN when none is valid).
    pub min_px: f64,
    pub max_px: f64,
    /// The range the colours span (1st to 99th percentile), pixels.
    pub colour_lo_px: f64,
    pub colour_hi_px: f64,
    pub valid_fraction: f64,
}

/// A disparity is valid when finite and positive.
fn valid(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

/// Colour `values` (`width x height`, row-major) with Turbo, invalid pixels black, scaled to
/// [`preview_size`] by nearest neighbour.
///
/// # Errors
/// A message when `values` does not hold `width x height` values or the map is empty.
pub(crate) fn disparity_preview(
    values: &[f32],
    width: u32,
    height: u32,
) -> Result<DisparityPreview, String> {
    let expected = width as usize * height as usize;
    if values.len() != expected || expected == 0 {
        return Err(format!(
            "the disparity map has {} values for {width} x {height} pixels",
            values.len()
        ));
    }
    let mut sorted: Vec<f32> = values.iter().copied().filter(|&d| valid(d)).collect();
    sorted.sort_by(f32::total_cmp);
    let (lo, hi) = (quantile(&sorted, 0.01), quantile(&sorted, 0.99));
    let full = RgbImage::from_fn(width, height, |x, y| {
        let d = values[y as usize * width as usize + x as usize];
        let rgb = if valid(d) {
            turbo(unit(f64::from(d), lo, hi))
        } else {
            INVALID
        };
        image::Rgb(rgb)
    });
    let (w, h) = preview_size(width, height);
    let image = if (w, h) == (width, height) {
        full
    } else {
        image::imageops::resize(&full, w, h, FilterType::Nearest)
    };
    Ok(DisparityPreview {
        image,
        min_px: sorted.first().map_or(f64::NAN, |&d| f64::from(d)),
        max_px: sorted.last().map_or(f64::NAN, |&d| f64::from(d)),
        colour_lo_px: lo,
        colour_hi_px: hi,
        valid_fraction: sorted.len() as f64 / expected as f64,
    })
}

/// The disparity's figure (or a note when the map is malformed).
///
/// # Errors
/// [`ReportError::Encode`].
pub(crate) fn disparity_figure(
    values: &[f32],
    width: u32,
    height: u32,
) -> Result<String, ReportError> {
    let preview = match disparity_preview(values, width, height) {
        Ok(p) => p,
        Err(message) => return Ok(html::note(&format!("No disparity preview: {message}."))),
    };
    let (w, h) = preview.image.dimensions();
    let png = encode_png(&DynamicImage::ImageRgb8(preview.image), "disparity")?;
    let img = html::png_img(&png, w, h, "disparity", "pixels");
    let key = html::gradient_key(
        &turbo_stops(16),
        &format!("{} px", format_number(preview.colour_lo_px)),
        &format!("{} px", format_number(preview.colour_hi_px)),
    );
    let caption = format!(
        "Disparity of the keyframe, {width} x {height} pixels{}: min {} px, max {} px, {} % \
         valid (invalid black); colours span the 1st to 99th percentile.",
        scaled_note(width, height, w),
        format_number(preview.min_px),
        format_number(preview.max_px),
        format_number(100.0 * preview.valid_fraction),
    );
    let caption = format!("{key}{}", html::escape(&caption));
    Ok(html::figure_of_width(w, &img, &caption))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_runs_from_dark_blue_to_dark_red() {
        assert!(turbo(0.0).iter().all(|&c| c < 60), "{:?}", turbo(0.0));
        let [r0, g0, b0] = turbo(0.1);
        assert!(b0 > r0 && b0 > g0, "{:?}", turbo(0.1));
        let [r1, g1, b1] = turbo(1.0);
        assert!(r1 > g1 && r1 > b1 && b1 < 30, "{:?}", turbo(1.0));
        let [_, gm, _] = turbo(0.5);
        assert!(gm > 200, "{:?}", turbo(0.5));
        assert_eq!(turbo(f64::NAN), turbo(0.0));
        assert_eq!(turbo(2.0), turbo(1.0));
    }

    #[test]
    fn disparity_preview_marks_invalid_pixels_black() {
        let (w, h) = (40u32, 20u32);
        let mut d: Vec<f32> = (0..w * h).map(|i| 1.0 + (i % w) as f32).collect();
        d[5] = f32::NAN;
        d[6] = 0.0;
        d[7] = -3.0;
        d[8] = f32::INFINITY;
        let p = disparity_preview(&d, w, h).unwrap();
        assert_eq!(p.image.dimensions(), (w, h));
        for x in 5..9 {
            assert_eq!(p.image.get_pixel(x, 0).0, INVALID);
        }
        assert_ne!(p.image.get_pixel(4, 0).0, INVALID);
        assert_eq!(p.min_px, 1.0);
        assert_eq!(p.max_px, 40.0);
        assert!((p.valid_fraction - 796.0 / 800.0).abs() < 1e-12);
        assert!(disparity_preview(&d[1..], w, h).is_err());
        assert!(disparity_preview(&[], 0, 0).is_err());
    }

    #[test]
    fn all_invalid_disparity_is_black_not_a_panic() {
        let p = disparity_preview(&[f32::NAN; 6], 3, 2).unwrap();
        assert!(p.min_px.is_nan() && p.valid_fraction == 0.0);
        assert!(
            disparity_figure(&[f32::NAN; 6], 3, 2)
                .unwrap()
                .contains("data:image/png")
        );
    }

    #[test]
    fn large_images_are_scaled_down() {
        assert_eq!(preview_size(640, 480), (640, 480));
        assert_eq!(preview_size(1920, 1080), (1024, 576));
        assert_eq!(preview_size(4000, 1), (1024, 1));
        let img = DynamicImage::new_rgba8(2048, 100);
        let p = keyframe_preview(&img);
        assert_eq!((p.width(), p.height()), (1024, 50));
        assert!(p.as_rgb8().is_some());
    }
}
