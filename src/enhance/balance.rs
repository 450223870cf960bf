//! White balance by channel gains, 8-bit in and out (`round(v * gain)`, clamped to 255):
//!
//! - gray world (Buchsbaum 1980): the average scene is gray, so each channel is scaled to the
//!   mean of the three channel means, `gain_c = (m_r + m_g + m_b) / (3 m_c)`;
//! - white patch (max-RGB, Land's retinex): the brightest value of each channel is white,
//!   `gain_c = 255 / max_c`;
//! - percentile white patch: the same with each channel's 99th percentile (nearest rank: the
//!   smallest value with at least 99 % of the channel at or below it) instead of its maximum,
//!   robust to a few specular or saturated pixels;
//! - hue / channel-gain correction (the channel equalisation of Iqbal, Salam, Osman & Talib's
//!   unsupervised colour correction, 2007, the hue-correction study's "gain" step): the channel
//!   with the highest mean is the reference and the others are raised to it,
//!   `gain_c = max(m_r, m_g, m_b) / m_c`, so the cast goes without darkening the image as gray
//!   world does (under water red is weakest and gains most).
//!
//! A channel that is zero everywhere keeps a gain of 1. Gray images pass through unchanged
//! (one channel is its own balance).

use image::{DynamicImage, RgbImage};

/// Which statistic makes a channel white (or gray).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Balance {
    GrayWorld,
    WhitePatch,
    /// Percentile white patch, the percentile in (0, 100].
    WhitePatchPercentile(f64),
    /// Hue / channel-gain correction: every channel's mean raised to the highest one.
    ChannelGain,
}

/// The three channels' gains for `img` (RGB).
pub fn gains(img: &RgbImage, balance: Balance) -> [f64; 3] {
    let n = (img.width() as usize * img.height() as usize).max(1);
    let mut hist = [[0usize; 256]; 3];
    for p in img.pixels() {
        for c in 0..3 {
            hist[c][usize::from(p.0[c])] += 1;
        }
    }
    let mean = |c: usize| {
        hist[c]
            .iter()
            .enumerate()
            .map(|(v, &k)| v as f64 * k as f64)
            .sum::<f64>()
            / n as f64
    };
    let percentile = |c: usize, q: f64| {
        let need = ((q / 100.0) * n as f64).ceil().max(1.0) as usize;
        let mut seen = 0;
        for (v, &k) in hist[c].iter().enumerate() {
            seen += k;
            if seen >= need {
                return v as f64;
            }
        }
        255.0
    };
    let stat: [f64; 3] = std::array::from_fn(|c| match balance {
        Balance::GrayWorld | Balance::ChannelGain => mean(c),
        Balance::WhitePatch => percentile(c, 100.0),
        Balance::WhitePatchPercentile(q) => percentile(c, q.clamp(f64::MIN_POSITIVE, 100.0)),
    });
    let target = match balance {
        Balance::GrayWorld => stat.iter().sum::<f64>() / 3.0,
        Balance::ChannelGain => stat.iter().copied().fold(0.0, f64::max),
        Balance::WhitePatch | Balance::WhitePatchPercentile(_) => 255.0,
    };
    stat.map(|s| if s > 0.0 { target / s } else { 1.0 })
}

/// `img` white-balanced; gray images unchanged.
pub fn white_balance(img: &DynamicImage, balance: Balance) -> DynamicImage {
    if !img.color().has_color() {
        return img.clone();
    }
    let mut rgb = img.to_rgb8();
    let g = gains(&rgb, balance);
    // One table per channel: 256 products instead of one per pixel.
    let tables: [[u8; 256]; 3] = std::array::from_fn(|c| {
        std::array::from_fn(|v| (v as f64 * g[c]).round().min(255.0) as u8)
    });
    for p in rgb.pixels_mut() {
        for c in 0..3 {
            p.0[c] = tables[c][usize::from(p.0[c])];
        }
    }
    DynamicImage::ImageRgb8(rgb)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A blue-green cast: red weak, blue strong; with `specks`, 10 saturated white pixels.
    fn cast_image_with(specks: bool) -> RgbImage {
        RgbImage::from_fn(50, 40, |x, y| {
            let t = ((x * 7 + y * 13) % 100) as u8;
            if specks && (x + y * 50) % 211 == 0 {
                image::Rgb([255, 255, 255])
            } else {
                image::Rgb([20 + t / 4, 60 + t, 90 + t])
            }
        })
    }

    fn cast_image() -> RgbImage {
        cast_image_with(false)
    }

    #[test]
    fn gray_world_equalises_the_channel_means() {
        let img = DynamicImage::ImageRgb8(cast_image());
        let out = white_balance(&img, Balance::GrayWorld).to_rgb8();
        let means: Vec<f64> = (0..3)
            .map(|c| out.pixels().map(|p| f64::from(p.0[c])).sum::<f64>() / 2000.0)
            .collect();
        // Within the rounding.
        for m in &means {
            assert!((m - means[1]).abs() < 1.5, "{means:?}");
        }
        // The gains by their definition.
        let g = gains(&cast_image(), Balance::GrayWorld);
        let m: Vec<f64> = (0..3)
            .map(|c| {
                cast_image()
                    .pixels()
                    .map(|p| f64::from(p.0[c]))
                    .sum::<f64>()
                    / 2000.0
            })
            .collect();
        let all = (m[0] + m[1] + m[2]) / 3.0;
        for c in 0..3 {
            assert!((g[c] - all / m[c]).abs() < 1e-12);
        }
    }

    #[test]
    fn white_patch_makes_the_brightest_white_and_the_percentile_ignores_specks() {
        let img = cast_image_with(true);
        // With the white specks, max-RGB changes nothing...
        assert_eq!(gains(&img, Balance::WhitePatch), [1.0, 1.0, 1.0]);
        // ... the 99th percentile does not see them (10 of 2000 pixels): each channel's value
        // of rank ceil(0.99 n) by sorting.
        let g = gains(&img, Balance::WhitePatchPercentile(99.0));
        for c in 0..3 {
            let mut v: Vec<u8> = img.pixels().map(|p| p.0[c]).collect();
            v.sort_unstable();
            let p99 = f64::from(v[(0.99_f64 * 2000.0).ceil() as usize - 1]);
            assert!(p99 < 255.0);
            assert!((g[c] - 255.0 / p99).abs() < 1e-12, "{c}: {g:?}");
        }
        let out = white_balance(
            &DynamicImage::ImageRgb8(img),
            Balance::WhitePatchPercentile(99.0),
        )
        .to_rgb8();
        let max_red = out.pixels().map(|p| p.0[0]).max().unwrap();
        assert_eq!(max_red, 255);
        // Gray passes through.
        let gray = DynamicImage::ImageLuma8(image::GrayImage::from_pixel(4, 4, image::Luma([7])));
        assert_eq!(white_balance(&gray, Balance::GrayWorld), gray);
        // A black channel keeps its gain of 1.
        let black = RgbImage::from_pixel(3, 3, image::Rgb([0, 10, 20]));
        assert_eq!(gains(&black, Balance::WhitePatch)[0], 1.0);
    }

    #[test]
    fn channel_gain_raises_the_means_to_the_strongest() {
        let img = cast_image();
        let m: Vec<f64> = (0..3)
            .map(|c| img.pixels().map(|p| f64::from(p.0[c])).sum::<f64>() / 2000.0)
            .collect();
        let top = m.iter().copied().fold(0.0, f64::max);
        let g = gains(&img, Balance::ChannelGain);
        for c in 0..3 {
            assert!((g[c] - top / m[c]).abs() < 1e-12);
        }
        // Blue is the strongest channel of the cast: it keeps its values, red gains most.
        assert_eq!(g[2], 1.0);
        assert!(g[0] > g[1] && g[1] > 1.0);
        let out = white_balance(&DynamicImage::ImageRgb8(img.clone()), Balance::ChannelGain);
        let out = out.to_rgb8();
        let blue_same = img
            .pixels()
            .zip(out.pixels())
            .all(|(a, b)| a.0[2] == b.0[2]);
        assert!(blue_same);
        let red_mean = out.pixels().map(|p| f64::from(p.0[0])).sum::<f64>() / 2000.0;
        assert!((red_mean - top).abs() < 1.0, "{red_mean} against {top}");
    }
}
