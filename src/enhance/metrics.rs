//! Full-reference image metrics: PSNR and SSIM, as scikit-image 0.26 computes them.
//!
//! - PSNR: `10 log10(R² / MSE)` with the data range `R` = 255 and the mean squared error over
//!   every sample (all channels), in `f64` (`skimage.metrics.peak_signal_noise_ratio(reference,
//!   image, data_range=255)`). Identical images give `+inf`.
//! - SSIM (Wang, Bovik, Sheikh & Simoncelli 2004, eq. 13):
//!   `S = (2 μx μy + C1)(2 σxy + C2) / ((μx² + μy² + C1)(σx² + σy² + C2))`, `C1 = (0.01 R)²`,
//!   `C2 = (0.03 R)²`, with the local means and (biased, population) variances and covariance
//!   taken under a Gaussian window of σ = 1.5 px truncated at 3.5 σ (radius 5: an 11-tap
//!   kernel normalised to 1), images mirrored at the border as scipy's `mode='reflect'` does
//!   (`d c b a | a b c d | d c b a`). The mean of `S` over the image less 5 px at every border
//!   is the SSIM; for colour, the mean of the channels' SSIMs. This is
//!   `structural_similarity(reference, image, gaussian_weights=True, sigma=1.5,
//!   use_sample_covariance=False, data_range=255, channel_axis=-1)`.
//!
//! The expected values in the tests were computed with scikit-image 0.26.0 (see there).

use image::{DynamicImage, GenericImageView};

/// Gaussian window of the SSIM: σ (px) and the truncation (in σ), as scikit-image.
const SSIM_SIGMA: f64 = 1.5;
const SSIM_TRUNCATE: f64 = 3.5;
const K1: f64 = 0.01;
const K2: f64 = 0.03;
const DATA_RANGE: f64 = 255.0;

/// Errors of the metrics.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum MetricsError {
    #[error("the images differ in size: {reference_w}x{reference_h} against {w}x{h}")]
    SizeMismatch {
        reference_w: u32,
        reference_h: u32,
        w: u32,
        h: u32,
    },
    #[error("the images differ in channels: {reference} against {image}")]
    ChannelMismatch { reference: u8, image: u8 },
    #[error("SSIM needs at least 11x11 pixels, got {w}x{h}")]
    TooSmall { w: u32, h: u32 },
}

/// Two images' samples as `f64` planes, one per channel (1 for gray, 3 for colour; alpha
/// dropped).
struct Planes {
    w: usize,
    h: usize,
    reference: Vec<Vec<f64>>,
    image: Vec<Vec<f64>>,
}

/// The images' planes, after checking they match.
fn planes(reference: &DynamicImage, image: &DynamicImage) -> Result<Planes, MetricsError> {
    let (rw, rh) = reference.dimensions();
    let (w, h) = image.dimensions();
    if (rw, rh) != (w, h) {
        return Err(MetricsError::SizeMismatch {
            reference_w: rw,
            reference_h: rh,
            w,
            h,
        });
    }
    let channels = |img: &DynamicImage| if img.color().has_color() { 3u8 } else { 1 };
    let (cr, ci) = (channels(reference), channels(image));
    if cr != ci {
        return Err(MetricsError::ChannelMismatch {
            reference: cr,
            image: ci,
        });
    }
    let split = |img: &DynamicImage| -> Vec<Vec<f64>> {
        if cr == 1 {
            vec![img.to_luma8().iter().map(|&v| f64::from(v)).collect()]
        } else {
            let rgb = img.to_rgb8();
            (0..3)
                .map(|c| rgb.pixels().map(|p| f64::from(p.0[c])).collect())
                .collect()
        }
    };
    Ok(Planes {
        w: w as usize,
        h: h as usize,
        reference: split(reference),
        image: split(image),
    })
}

/// Peak signal-to-noise ratio of `image` against `reference` (dB; 8-bit data range).
///
/// # Errors
/// Images of different sizes or channel counts.
pub fn psnr(reference: &DynamicImage, image: &DynamicImage) -> Result<f64, MetricsError> {
    let Planes {
        reference: a,
        image: b,
        ..
    } = planes(reference, image)?;
    let (mut sum, mut n) = (0.0, 0usize);
    for (pa, pb) in a.iter().zip(&b) {
        for (x, y) in pa.iter().zip(pb) {
            sum += (x - y) * (x - y);
        }
        n += pa.len();
    }
    let mse = sum / n.max(1) as f64;
    Ok(10.0 * (DATA_RANGE * DATA_RANGE / mse).log10())
}

/// The normalised Gaussian kernel of scipy's `gaussian_filter(sigma, truncate)`.
fn gaussian_kernel() -> Vec<f64> {
    let radius = (SSIM_TRUNCATE * SSIM_SIGMA + 0.5) as i64;
    let k: Vec<f64> = (-radius..=radius)
        .map(|x| (-0.5 * (x * x) as f64 / (SSIM_SIGMA * SSIM_SIGMA)).exp())
        .collect();
    let s: f64 = k.iter().sum();
    k.into_iter().map(|v| v / s).collect()
}

/// scipy's `reflect` index: `d c b a | a b c d | d c b a`.
fn reflect(i: i64, n: usize) -> usize {
    let n = n as i64;
    let period = 2 * n;
    let m = i.rem_euclid(period);
    (if m < n { m } else { period - 1 - m }) as usize
}

/// The separable Gaussian filter of a `w x h` plane (rows, then columns).
fn gaussian_filter(plane: &[f64], w: usize, h: usize, kernel: &[f64]) -> Vec<f64> {
    let r = (kernel.len() / 2) as i64;
    let mut rows = vec![0.0; w * h];
    for y in 0..h {
        let line = &plane[y * w..(y + 1) * w];
        for x in 0..w {
            rows[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, c)| c * line[reflect(x as i64 + k as i64 - r, w)])
                .sum();
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            out[y * w + x] = kernel
                .iter()
                .enumerate()
                .map(|(k, c)| c * rows[reflect(y as i64 + k as i64 - r, h) * w + x])
                .sum();
        }
    }
    out
}

/// The SSIM map of one channel.
fn ssim_map(a: &[f64], b: &[f64], w: usize, h: usize) -> Vec<f64> {
    let kernel = gaussian_kernel();
    let f = |p: &[f64]| gaussian_filter(p, w, h, &kernel);
    let product = |p: &[f64], q: &[f64]| p.iter().zip(q).map(|(x, y)| x * y).collect::<Vec<_>>();
    let (ux, uy) = (f(a), f(b));
    let (uxx, uyy, uxy) = (f(&product(a, a)), f(&product(b, b)), f(&product(a, b)));
    let (c1, c2) = ((K1 * DATA_RANGE).powi(2), (K2 * DATA_RANGE).powi(2));
    (0..w * h)
        .map(|i| {
            let (mx, my) = (ux[i], uy[i]);
            let (vx, vy, vxy) = (uxx[i] - mx * mx, uyy[i] - my * my, uxy[i] - mx * my);
            ((2.0 * mx * my + c1) * (2.0 * vxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
        })
        .collect()
}

/// Mean structural similarity of `image` against `reference` (1 for identical images).
///
/// # Errors
/// Images of different sizes or channel counts, or smaller than the 11x11 window.
pub fn ssim(reference: &DynamicImage, image: &DynamicImage) -> Result<f64, MetricsError> {
    let Planes {
        w,
        h,
        reference: a,
        image: b,
    } = planes(reference, image)?;
    let r = (SSIM_TRUNCATE * SSIM_SIGMA + 0.5) as usize;
    if w < 2 * r + 1 || h < 2 * r + 1 {
        return Err(MetricsError::TooSmall {
            w: w as u32,
            h: h as u32,
        });
    }
    let mut total = 0.0;
    for (pa, pb) in a.iter().zip(&b) {
        let s = ssim_map(pa, pb, w, h);
        let (mut sum, mut n) = (0.0, 0usize);
        for y in r..h - r {
            for x in r..w - r {
                sum += s[y * w + x];
                n += 1;
            }
        }
        total += sum / n as f64;
    }
    Ok(total / a.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, RgbImage};

    /// A fixed 40x30 gray image and a distorted copy (no RNG: integer hashes), and a colour
    /// pair of the same kind; the expected values below come from scikit-image 0.26.0:
    ///
    /// ```python
    /// import numpy as np; from skimage.metrics import peak_signal_noise_ratio as p, structural_similarity as s
    /// a = ((np.arange(30)[:, None] * 37 + np.arange(40)[None, :] * 11) ** 2 % 251).astype(np.uint8)
    /// b = np.clip(a.astype(int) + (np.arange(1200).reshape(30, 40) * 7919 % 41) - 20, 0, 255).astype(np.uint8)
    /// p(a, b, data_range=255); s(a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=255)
    /// ca = np.stack([a, a[::-1], (a.astype(int) * 3 % 256).astype(np.uint8)], -1)
    /// cb = np.stack([b, b[::-1], np.clip(ca[..., 2].astype(int) + 9, 0, 255).astype(np.uint8)], -1)
    /// p(ca, cb, data_range=255); s(ca, cb, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=255, channel_axis=-1)
    /// ```
    fn fixed_pair() -> (GrayImage, GrayImage) {
        let a = GrayImage::from_fn(40, 30, |x, y| {
            let v = (u64::from(y) * 37 + u64::from(x) * 11).pow(2) % 251;
            image::Luma([v as u8])
        });
        let b = GrayImage::from_fn(40, 30, |x, y| {
            let i = i64::from(y) * 40 + i64::from(x);
            let v = i64::from(a.get_pixel(x, y).0[0]) + (i * 7919 % 41) - 20;
            image::Luma([v.clamp(0, 255) as u8])
        });
        (a, b)
    }

    fn colour_pair() -> (RgbImage, RgbImage) {
        let (a, b) = fixed_pair();
        let flip = |g: &GrayImage, x: u32, y: u32| g.get_pixel(x, 29 - y).0[0];
        let ca = RgbImage::from_fn(40, 30, |x, y| {
            let v = a.get_pixel(x, y).0[0];
            image::Rgb([v, flip(&a, x, y), (u16::from(v) * 3 % 256) as u8])
        });
        let cb = RgbImage::from_fn(40, 30, |x, y| {
            let third = (u16::from(ca.get_pixel(x, y).0[2]) + 9).min(255) as u8;
            image::Rgb([b.get_pixel(x, y).0[0], flip(&b, x, y), third])
        });
        (ca, cb)
    }

    #[test]
    fn psnr_and_ssim_equal_scikit_image() {
        let (a, b) = fixed_pair();
        let (a, b) = (DynamicImage::ImageLuma8(a), DynamicImage::ImageLuma8(b));
        let p = psnr(&a, &b).unwrap();
        let s = ssim(&a, &b).unwrap();
        assert!((p - 26.823392972392163).abs() < 1e-4, "PSNR {p}");
        assert!((s - 0.9859142555410786).abs() < 1e-4, "SSIM {s}");
        let (ca, cb) = colour_pair();
        let (ca, cb) = (DynamicImage::ImageRgb8(ca), DynamicImage::ImageRgb8(cb));
        let p = psnr(&ca, &cb).unwrap();
        let s = ssim(&ca, &cb).unwrap();
        assert!((p - 27.471273805540406).abs() < 1e-4, "PSNR {p}");
        assert!((s - 0.9896083930900282).abs() < 1e-4, "SSIM {s}");
        // Identical images.
        assert_eq!(ssim(&a, &a).unwrap(), 1.0);
        assert_eq!(psnr(&a, &a).unwrap(), f64::INFINITY);
    }

    /// The separable filter against the 2D window summed directly.
    #[test]
    fn separable_gaussian_equals_the_direct_window() {
        let (a, _) = fixed_pair();
        let (w, h) = (40, 30);
        let plane: Vec<f64> = a.iter().map(|&v| f64::from(v)).collect();
        let k = gaussian_kernel();
        assert_eq!(k.len(), 11);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-15);
        let fast = gaussian_filter(&plane, w, h, &k);
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                for (j, kj) in k.iter().enumerate() {
                    for (i, ki) in k.iter().enumerate() {
                        let yy = reflect(y as i64 + j as i64 - 5, h);
                        let xx = reflect(x as i64 + i as i64 - 5, w);
                        s += kj * ki * plane[yy * w + xx];
                    }
                }
                assert!((fast[y * w + x] - s).abs() < 1e-9, "({x}, {y})");
            }
        }
        // scipy's reflect: -1 -> 0, -2 -> 1, n -> n - 1.
        assert_eq!((reflect(-1, 5), reflect(-2, 5), reflect(5, 5)), (0, 1, 4));
    }

    #[test]
    fn mismatched_images_are_errors() {
        let a = DynamicImage::ImageLuma8(GrayImage::new(20, 20));
        let b = DynamicImage::ImageLuma8(GrayImage::new(20, 21));
        assert!(matches!(
            psnr(&a, &b),
            Err(MetricsError::SizeMismatch { .. })
        ));
        let c = DynamicImage::ImageRgb8(RgbImage::new(20, 20));
        assert!(matches!(
            ssim(&a, &c),
            Err(MetricsError::ChannelMismatch { .. })
        ));
        let small = DynamicImage::ImageLuma8(GrayImage::new(10, 20));
        assert!(matches!(
            ssim(&small, &small),
            Err(MetricsError::TooSmall { .. })
        ));
    }
}
