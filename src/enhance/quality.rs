//! No-reference image quality: mean gradient, UCIQE and UIQM, the figures the underwater
//! enhancement papers report where no reference image exists.
//!
//! - **Mean gradient** (average gradient, as the near-bottom sediment paper defines it):
//!   `1 / ((M - 1)(N - 1)) * sum over x < N - 1, y < M - 1 of
//!   sqrt(((I(x + 1, y) - I(x, y))² + (I(x, y + 1) - I(x, y))²) / 2)`, on 8-bit levels; for
//!   colour the mean of the three channels' values.
//! - **UCIQE** (Yang & Sowmya, "An underwater color image quality evaluation metric", IEEE
//!   TIP 24(12), 2015): `0.4680 σc + 0.2745 conl + 0.2576 μs` in CIE L*a*b* (D65,
//!   [`super::lab`]) with lightness and chroma scaled to [0, 1] (`L* / 100`,
//!   `sqrt(a*² + b*²) / 100`): `σc` the standard deviation of the chroma (population),
//!   `conl` the contrast of lightness, the mean of the brightest 1 % of pixels less the mean of
//!   the darkest 1 % (at least one pixel each), and `μs` the mean saturation, chroma over
//!   lightness (0 where the lightness is 0). Implementations in circulation differ (OpenCV's
//!   8-bit Lab scaled by 1/255 with a and b left offset by 128, HSV saturation, the lightness
//!   range instead of its 1 % tails); this is the paper's definition, so values from other
//!   code are not comparable one to one.
//! - **UIQM** (Panetta, Gao & Agaian, "Human-visual-system-inspired underwater image quality
//!   measures", IEEE JOE 41(3), 2016): `0.0282 UICM + 0.2953 UISM + 3.5753 UIConM`, with
//!   - UICM (colourfulness) on `RG = R - G` and `YB = (R + G) / 2 - B`:
//!     `-0.0268 sqrt(μRG² + μYB²) + 0.1586 sqrt(σ²RG + σ²YB)`, the means asymmetrically
//!     alpha-trimmed (`αL = αR = 0.1`: the `ceil(0.1 K)` smallest and `floor(0.1 K)` largest of
//!     the K values left out) and the variances about them over all K values;
//!   - UISM (sharpness): per channel the Sobel gradient magnitude (scipy's `ndimage.sobel`
//!     along each axis, borders mirrored `d c b a | a b c d`) scaled to a maximum of 255,
//!     multiplied by the channel, its EME over 10x10 blocks (`2 / (k1 k2) * sum ln(max / min)`,
//!     blocks with a zero minimum adding 0; the image cropped to whole blocks), weighted
//!     0.299, 0.587, 0.114 (R, G, B);
//!   - UIConM (contrast): the AMEE of 10x10 blocks over all three channels,
//!     `-1 / (k1 k2) * sum r ln r` with `r = (max - min) / (max + min)` (blocks with `r = 0`
//!     adding 0), in ordinary arithmetic as the FUnIE-GAN / EUVP evaluation code computes it,
//!     not the paper's PLIP operators.
//!
//!   The 10x10 blocks and the ordinary-arithmetic AMEE follow the evaluation code most
//!   underwater papers report UIQM with (FUnIE-GAN's); its blue weight 0.144 is read as the
//!   paper's 0.114, and its trimmed mean's extra skipped value is not repeated.
//!
//! Gray images count as R = G = B: no chroma (UICM and the UCIQE's colour terms are 0).

use image::{DynamicImage, RgbImage};
use rayon::prelude::*;

use super::lab::LabTables;

/// UCIQE's weights (Yang & Sowmya 2015).
const UCIQE_C: [f64; 3] = [0.4680, 0.2745, 0.2576];
/// UIQM's weights (Panetta et al. 2016) and UICM's.
const UIQM_C: [f64; 3] = [0.0282, 0.2953, 3.5753];
const UICM_MEAN: f64 = -0.0268;
const UICM_SPREAD: f64 = 0.1586;
/// The trimmed fractions of UICM's means.
const UICM_ALPHA: f64 = 0.1;
/// The channel weights of UISM.
const UISM_LAMBDA: [f64; 3] = [0.299, 0.587, 0.114];
/// Side of UISM's and UIConM's blocks (px).
const BLOCK: usize = 10;

/// The image's three channel planes as levels (gray: the same plane three times).
fn planes(img: &DynamicImage) -> (usize, usize, [Vec<f64>; 3]) {
    let rgb: RgbImage = img.to_rgb8();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let plane = |c: usize| rgb.pixels().map(|p| f64::from(p.0[c])).collect::<Vec<_>>();
    (w, h, [plane(0), plane(1), plane(2)])
}

/// Mean gradient (8-bit levels); 0 for images narrower or shorter than 2 px.
pub fn mean_gradient(img: &DynamicImage) -> f64 {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w < 2 || h < 2 {
        return 0.0;
    }
    let one = |px: &[u8], stride: usize, c: usize| -> f64 {
        (0..h - 1)
            .into_par_iter()
            .map(|y| {
                let mut sum = 0.0;
                for x in 0..w - 1 {
                    let at = |x: usize, y: usize| f64::from(px[(y * w + x) * stride + c]);
                    let v = at(x, y);
                    let (dx, dy) = (at(x + 1, y) - v, at(x, y + 1) - v);
                    sum += ((dx * dx + dy * dy) / 2.0).sqrt();
                }
                sum
            })
            .sum::<f64>()
            / ((w - 1) * (h - 1)) as f64
    };
    if img.color().has_color() {
        let rgb = img.to_rgb8();
        (0..3).map(|c| one(rgb.as_raw(), 3, c)).sum::<f64>() / 3.0
    } else {
        one(img.to_luma8().as_raw(), 1, 0)
    }
}

/// UCIQE (Yang & Sowmya 2015, on CIE Lab scaled to [0, 1]); 0 for an empty image.
pub fn uciqe(img: &DynamicImage) -> f64 {
    let rgb = img.to_rgb8();
    let n = rgb.width() as usize * rgb.height() as usize;
    if n == 0 {
        return 0.0;
    }
    let tables = LabTables::new();
    let lab: Vec<(f64, f64)> = rgb
        .as_raw()
        .par_chunks_exact(3)
        .map(|p| {
            let [l, a, b] = tables.lab([p[0], p[1], p[2]]);
            let (l, a, b) = (
                f64::from(l) / 100.0,
                f64::from(a) / 100.0,
                f64::from(b) / 100.0,
            );
            (l.max(0.0), (a * a + b * b).sqrt())
        })
        .collect();
    let mean_c = lab.iter().map(|&(_, c)| c).sum::<f64>() / n as f64;
    let sigma_c = (lab.iter().map(|&(_, c)| (c - mean_c).powi(2)).sum::<f64>() / n as f64).sqrt();
    let mean_s = lab
        .iter()
        .map(|&(l, c)| if l > 0.0 { c / l } else { 0.0 })
        .sum::<f64>()
        / n as f64;
    let mut l: Vec<f64> = lab.iter().map(|&(l, _)| l).collect();
    l.sort_unstable_by(f64::total_cmp);
    let k = ((0.01 * n as f64).round() as usize).max(1);
    let con_l = (l[n - k..].iter().sum::<f64>() - l[..k].iter().sum::<f64>()) / k as f64;
    UCIQE_C[0] * sigma_c + UCIQE_C[1] * con_l + UCIQE_C[2] * mean_s
}

/// The asymmetric alpha-trimmed mean of `values` and the variance about it (over all values).
fn trimmed_mean_and_variance(values: &mut [f64], alpha: f64) -> (f64, f64) {
    let k = values.len();
    if k == 0 {
        return (0.0, 0.0);
    }
    values.sort_unstable_by(f64::total_cmp);
    let low = (alpha * k as f64).ceil() as usize;
    let high = (alpha * k as f64).floor() as usize;
    let kept = &values[low.min(k)..k.saturating_sub(high).max(low.min(k))];
    let mu = if kept.is_empty() {
        values.iter().sum::<f64>() / k as f64
    } else {
        kept.iter().sum::<f64>() / kept.len() as f64
    };
    let var = values.iter().map(|v| (v - mu).powi(2)).sum::<f64>() / k as f64;
    (mu, var)
}

/// UICM, the colourfulness term of UIQM.
fn uicm(planes: &[Vec<f64>; 3]) -> f64 {
    let [r, g, b] = planes;
    let mut rg: Vec<f64> = r.iter().zip(g).map(|(r, g)| r - g).collect();
    let mut yb: Vec<f64> = r
        .iter()
        .zip(g)
        .zip(b)
        .map(|((r, g), b)| (r + g) / 2.0 - b)
        .collect();
    let (mu_rg, var_rg) = trimmed_mean_and_variance(&mut rg, UICM_ALPHA);
    let (mu_yb, var_yb) = trimmed_mean_and_variance(&mut yb, UICM_ALPHA);
    UICM_MEAN * (mu_rg * mu_rg + mu_yb * mu_yb).sqrt() + UICM_SPREAD * (var_rg + var_yb).sqrt()
}

/// The Sobel gradient magnitude of a plane as scipy's `ndimage.sobel` along both axes
/// (borders mirrored with the edge repeated), scaled to a maximum of 255.
fn sobel_magnitude(px: &[f64], w: usize, h: usize) -> Vec<f64> {
    let at = |x: isize, y: isize| {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        px[y * w + x]
    };
    let mut mag: Vec<f64> = (0..w * h)
        .into_par_iter()
        .map(|k| {
            let (x, y) = ((k % w) as isize, (k / w) as isize);
            let gx = (at(x + 1, y - 1) + 2.0 * at(x + 1, y) + at(x + 1, y + 1))
                - (at(x - 1, y - 1) + 2.0 * at(x - 1, y) + at(x - 1, y + 1));
            let gy = (at(x - 1, y + 1) + 2.0 * at(x, y + 1) + at(x + 1, y + 1))
                - (at(x - 1, y - 1) + 2.0 * at(x, y - 1) + at(x + 1, y - 1));
            gx.hypot(gy)
        })
        .collect();
    let max = mag.iter().copied().fold(0.0, f64::max);
    if max > 0.0 {
        for m in &mut mag {
            *m *= 255.0 / max;
        }
    }
    mag
}

/// The minimum and maximum over each whole `BLOCK x BLOCK` block of the planes (together),
/// blocks in row order.
fn block_extrema(planes: &[&[f64]], w: usize, h: usize) -> Vec<(f64, f64)> {
    let (k1, k2) = (w / BLOCK, h / BLOCK);
    (0..k1 * k2)
        .map(|b| {
            let (bx, by) = (b % k1, b / k1);
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for p in planes {
                for y in by * BLOCK..(by + 1) * BLOCK {
                    for &v in &p[y * w + bx * BLOCK..y * w + (bx + 1) * BLOCK] {
                        lo = lo.min(v);
                        hi = hi.max(v);
                    }
                }
            }
            (lo, hi)
        })
        .collect()
}

/// UISM, the sharpness term of UIQM.
fn uism(planes: &[Vec<f64>; 3], w: usize, h: usize) -> f64 {
    let blocks = (w / BLOCK) * (h / BLOCK);
    if blocks == 0 {
        return 0.0;
    }
    planes
        .iter()
        .zip(UISM_LAMBDA)
        .map(|(p, lambda)| {
            let edges: Vec<f64> = sobel_magnitude(p, w, h)
                .iter()
                .zip(p)
                .map(|(m, v)| m * v)
                .collect();
            let eme = block_extrema(&[&edges], w, h)
                .iter()
                .map(|&(lo, hi)| if lo > 0.0 { (hi / lo).ln() } else { 0.0 })
                .sum::<f64>()
                * 2.0
                / blocks as f64;
            lambda * eme
        })
        .sum()
}

/// UIConM, the contrast term of UIQM.
fn uiconm(planes: &[Vec<f64>; 3], w: usize, h: usize) -> f64 {
    let blocks = (w / BLOCK) * (h / BLOCK);
    if blocks == 0 {
        return 0.0;
    }
    let all: Vec<&[f64]> = planes.iter().map(Vec::as_slice).collect();
    -block_extrema(&all, w, h)
        .iter()
        .map(|&(lo, hi)| {
            let (top, bottom) = (hi - lo, hi + lo);
            if top > 0.0 && bottom > 0.0 {
                let r = top / bottom;
                r * r.ln()
            } else {
                0.0
            }
        })
        .sum::<f64>()
        / blocks as f64
}

/// UIQM and its three terms.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Uiqm {
    pub uiqm: f64,
    pub uicm: f64,
    pub uism: f64,
    pub uiconm: f64,
}

/// UIQM (Panetta et al. 2016) with its terms.
pub fn uiqm(img: &DynamicImage) -> Uiqm {
    let (w, h, planes) = planes(img);
    let (uicm, uism, uiconm) = (uicm(&planes), uism(&planes, w, h), uiconm(&planes, w, h));
    Uiqm {
        uiqm: UIQM_C[0] * uicm + UIQM_C[1] * uism + UIQM_C[2] * uiconm,
        uicm,
        uism,
        uiconm,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, Rgb};

    /// A fixed colour image without RNG (integer hashes), 53x37 (blocks do not divide it).
    pub(crate) fn fixed_rgb() -> RgbImage {
        RgbImage::from_fn(53, 37, |x, y| {
            let h =
                |k: u64| ((u64::from(x) * 131 + u64::from(y) * 977 + k) * 2_654_435_761 % 97) as u8;
            Rgb([
                (20 + x) as u8 + h(1) / 4,
                (60 + 2 * y) as u8 + h(2) / 2,
                (90 + x + y) as u8 + h(3) / 3,
            ])
        })
    }

    #[test]
    fn mean_gradient_by_definition() {
        // A horizontal ramp of slope 4: every gradient is sqrt(16 / 2).
        let ramp = GrayImage::from_fn(20, 10, |x, _| image::Luma([(x * 4) as u8]));
        let g = mean_gradient(&DynamicImage::ImageLuma8(ramp));
        assert!((g - 8.0_f64.sqrt()).abs() < 1e-12, "{g}");
        let flat = GrayImage::from_pixel(9, 9, image::Luma([77]));
        assert_eq!(mean_gradient(&DynamicImage::ImageLuma8(flat)), 0.0);
        // Colour: the mean of the channels, each as gray.
        let rgb = fixed_rgb();
        let each: f64 = (0..3)
            .map(|c| {
                let plane =
                    GrayImage::from_fn(53, 37, |x, y| image::Luma([rgb.get_pixel(x, y).0[c]]));
                mean_gradient(&DynamicImage::ImageLuma8(plane))
            })
            .sum::<f64>()
            / 3.0;
        let g = mean_gradient(&DynamicImage::ImageRgb8(rgb));
        assert!((g - each).abs() < 1e-12);
    }

    #[test]
    fn trimmed_mean_leaves_out_the_tails() {
        // 10 values: ceil(1) = 1 left out below, floor(1) = 1 above.
        let mut v: Vec<f64> = vec![100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, -50.0];
        let (mu, var) = trimmed_mean_and_variance(&mut v, 0.1);
        assert!((mu - 4.5).abs() < 1e-12, "{mu}");
        let expected = v.iter().map(|x| (x - 4.5).powi(2)).sum::<f64>() / 10.0;
        assert!((var - expected).abs() < 1e-9);
        // 15 values: ceil(1.5) = 2 below, floor(1.5) = 1 above.
        let mut v: Vec<f64> = (0..15).map(f64::from).collect();
        let (mu, _) = trimmed_mean_and_variance(&mut v, 0.1);
        assert!((mu - (2..14).map(f64::from).sum::<f64>() / 12.0).abs() < 1e-12);
    }

    #[test]
    fn gray_images_have_no_colour_terms() {
        let g = GrayImage::from_fn(40, 30, |x, y| image::Luma([((x * 7 + y * 3) % 200) as u8]));
        let q = uiqm(&DynamicImage::ImageLuma8(g.clone()));
        assert_eq!(q.uicm, 0.0);
        assert!(q.uism > 0.0 && q.uiconm > 0.0);
        // Uniform gray: no sharpness, no contrast, and for UCIQE only the (zero) contrast.
        let flat = DynamicImage::ImageLuma8(GrayImage::from_pixel(30, 30, image::Luma([90])));
        let q = uiqm(&flat);
        assert_eq!((q.uicm, q.uism, q.uiconm), (0.0, 0.0, 0.0));
        assert!(uciqe(&flat).abs() < 1e-6);
    }

    #[test]
    fn sobel_is_scipy_sobel() {
        // scipy.ndimage.sobel(a, 0) and (a, 1) by their definition on a 3x3 neighbourhood
        // with `reflect` borders, at one inner and one corner pixel.
        let px: Vec<f64> = (0..20).map(|k| f64::from((k * k) % 13)).collect();
        let (w, h) = (5, 4);
        let raw = {
            let at = |x: isize, y: isize| {
                px[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize]
            };
            move |x: isize, y: isize| {
                let mut gx = 0.0;
                let mut gy = 0.0;
                for (d, s) in [(-1, 1.0), (0, 2.0), (1, 1.0)] {
                    gx += s * (at(x + 1, y + d) - at(x - 1, y + d));
                    gy += s * (at(x + d, y + 1) - at(x + d, y - 1));
                }
                f64::hypot(gx, gy)
            }
        };
        let all: Vec<f64> = (0..w * h)
            .map(|k| raw((k % w) as isize, (k / w) as isize))
            .collect();
        let max = all.iter().copied().fold(0.0, f64::max);
        let ours = sobel_magnitude(&px, w, h);
        for k in 0..w * h {
            assert!((ours[k] - all[k] * 255.0 / max).abs() < 1e-9);
        }
    }

    /// The expected values come from numpy / scikit-image 0.26.0 computing the definitions
    /// in the module's docs on the same image:
    ///
    /// ```python
    /// import numpy as np; from skimage.color import rgb2lab
    /// x, y = np.meshgrid(np.arange(53, dtype=np.uint64), np.arange(37, dtype=np.uint64))
    /// h = lambda k: ((x * 131 + y * 977 + k) * 2654435761 % 97)
    /// img = np.stack([(20 + x) + h(1) // 4, (60 + 2 * y) + h(2) // 2, (90 + x + y) + h(3) // 3], -1).astype(np.uint8)
    /// lab = rgb2lab(img); l = lab[..., 0] / 100; c = np.hypot(lab[..., 1], lab[..., 2]) / 100
    /// s = np.where(l > 0, c / np.where(l > 0, l, 1), 0); ls = np.sort(l.ravel()); k = max(1, round(0.01 * l.size))
    /// 0.4680 * c.std() + 0.2745 * (ls[-k:].mean() - ls[:k].mean()) + 0.2576 * s.mean()
    /// ```
    ///
    /// and UIQM's terms from the same definitions in numpy with `scipy.ndimage.sobel`
    /// (`/tmp/py/quality.py` of the commit that added them; 10x10 blocks, the trimmed mean
    /// `v[ceil(0.1 K):K - floor(0.1 K)]` of the sorted values).
    #[test]
    fn uciqe_and_uiqm_equal_numpy() {
        let img = DynamicImage::ImageRgb8(fixed_rgb());
        let u = uciqe(&img);
        assert!((u - 0.2918193487613148).abs() < 1e-4, "UCIQE {u}");
        let q = uiqm(&img);
        assert!(
            (q.uicm - 2.7799149542107284).abs() < 1e-9,
            "UICM {}",
            q.uicm
        );
        assert!(
            (q.uism - 3.3394904990086314).abs() < 1e-9,
            "UISM {}",
            q.uism
        );
        assert!(
            (q.uiconm - 0.29267774811634634).abs() < 1e-9,
            "UIConM {}",
            q.uiconm
        );
        assert!((q.uiqm - 2.110955898906364).abs() < 1e-9, "UIQM {}", q.uiqm);
        let g = mean_gradient(&img);
        assert!((g - 11.134960729930896).abs() < 1e-9, "mean gradient {g}");
    }
}
