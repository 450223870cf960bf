//! sRGB to CIE L*a*b* and back (D65 white), in floats and in OpenCV's 8-bit encoding.
//!
//! The conversion is the one OpenCV's `cvtColor(..., COLOR_RGB2Lab)` and scikit-image's
//! `rgb2lab` document: the sRGB transfer function undone (`c / 12.92` up to 0.04045, else
//! `((c + 0.055) / 1.055)^2.4`), the sRGB-to-XYZ matrix of D65 (OpenCV's `sRGB2XYZ_D65`),
//! X and Z divided by the white point (0.950456, 1.088754), then
//! `f(t) = t^(1/3)` above `(6/29)^3`, else `t / (3 (6/29)^2) + 4/29`, and
//! `L* = 116 f(Y) - 16`, `a* = 500 (f(X) - f(Y))`, `b* = 200 (f(Y) - f(Z))`.
//!
//! The 8-bit encoding is OpenCV's: `L = L* 255 / 100`, `a = a* + 128`, `b = b* + 128`,
//! rounded and clamped. OpenCV computes its 8-bit conversion in fixed point with its own
//! tables (a trilinear interpolation of a 33^3 grid); [`to_lab8`] computes it in `f32`, the
//! cube root by an exponent trick and two Newton steps in a loop the compiler vectorises
//! ([`LabTables::lab`], for single pixels, by a cube-root table of 4096 intervals, linearly
//! interpolated, below 1e-4 of the value; the loop's within 2e-6), and the two differ by a level or two in
//! about 10 % of the samples (`lab8_is_opencvs_within_two_levels`).
//!
//! The way back inverts each step. [`from_lab8`] applies the sRGB transfer function as
//! `c^(1/2.4) = c^(1/4) c^(1/6)` (two square roots and the fast cube root, vectorised, within
//! 1e-3 of a level), and so does [`LabTables::rgb`] for single pixels; both round to a level.

use image::RgbImage;
use rayon::prelude::*;

use super::round_to_level;

/// sRGB to XYZ (D65), OpenCV's `sRGB2XYZ_D65`, and its inverse `XYZ2sRGB_D65`.
const RGB_TO_XYZ: [[f32; 3]; 3] = [
    [0.412_453, 0.357_580, 0.180_423],
    [0.212_671, 0.715_160, 0.072_169],
    [0.019_334, 0.119_193, 0.950_227],
];
const XYZ_TO_RGB: [[f32; 3]; 3] = [
    [3.240_479, -1.537_15, -0.498_535],
    [-0.969_256, 1.875_991, 0.041_556],
    [0.055_648, -0.204_043, 1.057_311],
];
/// D65 white (X and Z; Y is 1).
const WHITE_X: f32 = 0.950_456;
const WHITE_Z: f32 = 1.088_754;
/// `(6/29)^3`, below which `f` is linear.
const EPSILON: f32 = 0.008_856_452;
/// Intervals of the cube-root table over [0, 1.2] (X/Xn and Z/Zn reach about 1.09 for
/// saturated colours).
const CBRT_STEPS: usize = 4096;
const CBRT_MAX: f32 = 1.2;

/// The sRGB transfer function undone, per 8-bit level.
fn linear_table() -> [f32; 256] {
    std::array::from_fn(|v| {
        let c = v as f32 / 255.0;
        if c <= 0.040_45 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    })
}

/// `f(t)` of CIE Lab, exactly.
fn lab_f(t: f32) -> f32 {
    if t > EPSILON {
        t.cbrt()
    } else {
        t / (3.0 * (6.0_f32 / 29.0).powi(2)) + 4.0 / 29.0
    }
}

/// The inverse of [`lab_f`].
#[inline]
fn lab_f_inv(f: f32) -> f32 {
    if f > 6.0 / 29.0 {
        f * f * f
    } else {
        3.0 * (6.0_f32 / 29.0).powi(2) * (f - 4.0 / 29.0)
    }
}

/// Tables for converting single pixels: the linear level of each 8-bit value and `f` sampled
/// over `[0, CBRT_MAX]`.
pub struct LabTables {
    linear: [f32; 256],
    f: Vec<f32>,
}

impl Default for LabTables {
    fn default() -> Self {
        Self::new()
    }
}

impl LabTables {
    pub fn new() -> Self {
        let f = (0..=CBRT_STEPS + 1)
            .map(|i| lab_f(i as f32 * CBRT_MAX / CBRT_STEPS as f32))
            .collect();
        Self {
            linear: linear_table(),
            f,
        }
    }

    /// `f(t)` from the table (linear interpolation; exact formula beyond its range).
    #[inline]
    fn f(&self, t: f32) -> f32 {
        let x = t.max(0.0) * (CBRT_STEPS as f32 / CBRT_MAX);
        if x >= CBRT_STEPS as f32 {
            return lab_f(t);
        }
        let i = x as usize;
        let a = x - i as f32;
        self.f[i] + (self.f[i + 1] - self.f[i]) * a
    }

    /// CIE L*a*b* (floats) of an 8-bit sRGB pixel, through the tables.
    #[inline]
    pub fn lab(&self, rgb: [u8; 3]) -> [f32; 3] {
        let r = self.linear[usize::from(rgb[0])];
        let g = self.linear[usize::from(rgb[1])];
        let b = self.linear[usize::from(rgb[2])];
        // X and Z over the white point, folded into the matrix's rows.
        let (kx, kz) = (1.0 / WHITE_X, 1.0 / WHITE_Z);
        let m = &RGB_TO_XYZ;
        let x = (m[0][0] * kx) * r + (m[0][1] * kx) * g + (m[0][2] * kx) * b;
        let y = m[1][0] * r + m[1][1] * g + m[1][2] * b;
        let z = (m[2][0] * kz) * r + (m[2][1] * kz) * g + (m[2][2] * kz) * b;
        let (fx, fy, fz) = (self.f(x), self.f(y), self.f(z));
        [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
    }

    /// 8-bit sRGB of CIE L*a*b* (floats), rounded and clamped to the gamut.
    #[inline]
    pub fn rgb(&self, lab: [f32; 3]) -> [u8; 3] {
        let fy = (lab[0] + 16.0) * (1.0 / 116.0);
        let fx = fy + lab[1] * (1.0 / 500.0);
        let fz = fy - lab[2] * (1.0 / 200.0);
        let x = lab_f_inv(fx) * WHITE_X;
        let y = lab_f_inv(fy);
        let z = lab_f_inv(fz) * WHITE_Z;
        let m = &XYZ_TO_RGB;
        let r = m[0][0] * x + m[0][1] * y + m[0][2] * z;
        let g = m[1][0] * x + m[1][1] * y + m[1][2] * z;
        let b = m[2][0] * x + m[2][1] * y + m[2][2] * z;
        [r, g, b].map(|c| round_to_level(encode_fast(c)))
    }
}

/// CIE L*a*b* of an 8-bit sRGB pixel by the formulas alone (the slow reference).
pub fn lab_exact(rgb: [u8; 3]) -> [f32; 3] {
    let lin = rgb.map(|v| {
        let c = f32::from(v) / 255.0;
        if c <= 0.040_45 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    });
    let dot = |m: &[f32; 3]| m[0] * lin[0] + m[1] * lin[1] + m[2] * lin[2];
    let fx = lab_f(dot(&RGB_TO_XYZ[0]) / WHITE_X);
    let fy = lab_f(dot(&RGB_TO_XYZ[1]));
    let fz = lab_f(dot(&RGB_TO_XYZ[2]) / WHITE_Z);
    [116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)]
}

/// The cube root of `t` in `(0, 2]` without tables or branches that stop vectorisation: the
/// exponent trick (`bits / 3` plus a third of the bias) refined by two Newton steps (relative
/// error below 1e-5 over `[1e-3, 2]`; at 0 it stays finite).
#[inline(always)]
fn cbrt_fast(t: f32) -> f32 {
    let y = f32::from_bits(t.to_bits() / 3 + 709_921_077);
    let y = (2.0 * y + t / (y * y)) * (1.0 / 3.0);
    (2.0 * y + t / (y * y)) * (1.0 / 3.0)
}

/// `f(t)` of CIE Lab in a loop the compiler vectorises: [`cbrt_fast`] above `(6/29)^3`, the
/// linear part below.
#[inline(always)]
fn lab_f_fast(t: f32) -> f32 {
    let t = t.max(0.0);
    let y = cbrt_fast(t);
    let linear = t * (1.0 / (3.0 * (6.0 / 29.0) * (6.0 / 29.0))) + 4.0 / 29.0;
    if t > EPSILON { y } else { linear }
}

/// The sRGB transfer function of a linear value, in levels (`[0, 255]`, not rounded), in a
/// loop the compiler vectorises: `c^(1/2.4) = c^(1/4) c^(1/6)` from two square roots and
/// [`cbrt_fast`] of the first (within 1e-3 of a level of the formula).
#[inline(always)]
fn encode_fast(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    let s = c.sqrt();
    let curve = (1.055 * 255.0) * (s.sqrt() * cbrt_fast(s)) - 0.055 * 255.0;
    let linear = (12.92 * 255.0) * c;
    if c <= 0.003_130_8 { linear } else { curve }
}

/// An image's three 8-bit Lab planes (OpenCV's encoding), rows in parallel: per row the
/// linear levels by table, then XYZ, `f` and the encoding in one loop the compiler vectorises
/// (for AVX2 where the CPU has it: the same arithmetic, no fused multiply-adds, so the same
/// result on every machine).
pub fn to_lab8(img: &RgbImage) -> [Vec<u8>; 3] {
    let linear = linear_table();
    let n = img.width() as usize * img.height() as usize;
    let mut planes = [vec![0u8; n], vec![0u8; n], vec![0u8; n]];
    let [l, a, b] = &mut planes;
    let w = (img.width() as usize).max(1);
    l.par_chunks_mut(w)
        .zip(a.par_chunks_mut(w))
        .zip(b.par_chunks_mut(w))
        .zip(img.as_raw().par_chunks(3 * w))
        .for_each_init(
            || [vec![0.0_f32; w], vec![0.0_f32; w], vec![0.0_f32; w]],
            |[r, g, bl], (((l, a), b), src)| {
                for (i, px) in src.chunks_exact(3).enumerate() {
                    r[i] = linear[usize::from(px[0])];
                    g[i] = linear[usize::from(px[1])];
                    bl[i] = linear[usize::from(px[2])];
                }
                let n = src.len() / 3;
                let linear = [&r[..n], &g[..n], &bl[..n]];
                #[cfg(target_arch = "x86_64")]
                {
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: `lab_row_avx2` needs only AVX2, detected just above.
                        unsafe { lab_row_avx2(linear, [l, a, b]) };
                        return;
                    }
                }
                lab_row(linear, [l, a, b]);
            },
        );
    planes
}

/// One row of linear R, G, B to 8-bit L, a, b.
#[inline(always)]
fn lab_row(linear: [&[f32]; 3], lab: [&mut [u8]; 3]) {
    let (kx, kz) = (1.0 / WHITE_X, 1.0 / WHITE_Z);
    let m = RGB_TO_XYZ;
    let [l, a, b] = lab;
    let n = l.len().min(linear[0].len());
    let (r, g, bl) = (&linear[0][..n], &linear[1][..n], &linear[2][..n]);
    let (a, b) = (&mut a[..n], &mut b[..n]);
    for i in 0..n {
        let (r, g, bb) = (r[i], g[i], bl[i]);
        let x = (m[0][0] * kx) * r + (m[0][1] * kx) * g + (m[0][2] * kx) * bb;
        let y = m[1][0] * r + m[1][1] * g + m[1][2] * bb;
        let z = (m[2][0] * kz) * r + (m[2][1] * kz) * g + (m[2][2] * kz) * bb;
        let (fx, fy, fz) = (lab_f_fast(x), lab_f_fast(y), lab_f_fast(z));
        l[i] = round_to_level((116.0 * fy - 16.0) * (255.0 / 100.0));
        a[i] = round_to_level(500.0 * (fx - fy) + 128.0);
        b[i] = round_to_level(200.0 * (fy - fz) + 128.0);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lab_row_avx2(linear: [&[f32]; 3], lab: [&mut [u8]; 3]) {
    lab_row(linear, lab);
}

/// The RGB image of three 8-bit Lab planes (OpenCV's encoding), rows in parallel: per row the
/// levels in one vectorised loop (`encode_fast`; AVX2 as in [`to_lab8`]), then interleaved.
pub fn from_lab8(w: u32, h: u32, planes: &[Vec<u8>; 3]) -> RgbImage {
    let (wu, n) = ((w as usize).max(1), w as usize * h as usize);
    let mut out = vec![0u8; 3 * n];
    out.par_chunks_mut(3 * wu).enumerate().for_each_init(
        || [vec![0u8; wu], vec![0u8; wu], vec![0u8; wu]],
        |[r, g, b], (y, row)| {
            let k0 = y * wu;
            let cols = row.len() / 3;
            let lab = [
                &planes[0][k0..k0 + cols],
                &planes[1][k0..k0 + cols],
                &planes[2][k0..k0 + cols],
            ];
            rgb_row_dispatch(lab, [&mut r[..cols], &mut g[..cols], &mut b[..cols]]);
            for (i, px) in row.chunks_exact_mut(3).enumerate() {
                px[0] = r[i];
                px[1] = g[i];
                px[2] = b[i];
            }
        },
    );
    RgbImage::from_raw(w, h, out).unwrap_or_else(|| RgbImage::new(w, h))
}

fn rgb_row_dispatch(lab: [&[u8]; 3], rgb: [&mut [u8]; 3]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `rgb_row_avx2` needs only AVX2, detected just above.
            unsafe { rgb_row_avx2(lab, rgb) };
            return;
        }
    }
    rgb_row(lab, rgb);
}

/// One row of 8-bit L, a, b to 8-bit R, G, B.
#[inline(always)]
fn rgb_row(lab: [&[u8]; 3], rgb: [&mut [u8]; 3]) {
    let m = XYZ_TO_RGB;
    let [r, g, b] = rgb;
    let n = r.len().min(lab[0].len());
    let (pl, pa, pb) = (&lab[0][..n], &lab[1][..n], &lab[2][..n]);
    let (g, b) = (&mut g[..n], &mut b[..n]);
    for i in 0..n {
        let fy = (f32::from(pl[i]) * (100.0 / 255.0) + 16.0) * (1.0 / 116.0);
        let fx = fy + (f32::from(pa[i]) - 128.0) * (1.0 / 500.0);
        let fz = fy - (f32::from(pb[i]) - 128.0) * (1.0 / 200.0);
        let x = lab_f_inv(fx) * WHITE_X;
        let yy = lab_f_inv(fy);
        let z = lab_f_inv(fz) * WHITE_Z;
        r[i] = round_to_level(encode_fast(m[0][0] * x + m[0][1] * yy + m[0][2] * z));
        g[i] = round_to_level(encode_fast(m[1][0] * x + m[1][1] * yy + m[1][2] * z));
        b[i] = round_to_level(encode_fast(m[2][0] * x + m[2][1] * yy + m[2][2] * z));
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn rgb_row_avx2(lab: [&[u8]; 3], rgb: [&mut [u8]; 3]) {
    rgb_row(lab, rgb);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tables_equal_the_formulas() {
        let t = LabTables::new();
        let mut worst = 0.0_f32;
        for r in (0..=255).step_by(5) {
            for g in (0..=255).step_by(5) {
                for b in (0..=255).step_by(5) {
                    let (x, y) = (t.lab([r, g, b]), lab_exact([r, g, b]));
                    for c in 0..3 {
                        worst = worst.max((x[c] - y[c]).abs());
                    }
                }
            }
        }
        assert!(worst < 0.01, "table Lab off by {worst}");
    }

    #[test]
    fn fast_f_equals_the_cube_root() {
        let mut worst = 0.0_f32;
        for k in 0..=20_000 {
            let t = k as f32 * (1.2 / 20_000.0);
            worst = worst.max((lab_f_fast(t) - lab_f(t)).abs());
        }
        assert!(worst < 2e-6, "off by {worst}");
    }

    #[test]
    fn fast_encoding_equals_the_transfer_function() {
        let exact = |c: f32| {
            255.0
                * if c <= 0.003_130_8 {
                    12.92 * c
                } else {
                    1.055 * c.powf(1.0 / 2.4) - 0.055
                }
        };
        let mut worst = 0.0_f32;
        for k in 0..=100_000 {
            let c = k as f32 * 1e-5;
            worst = worst.max((encode_fast(c) - exact(c)).abs());
        }
        assert!(worst < 1e-3, "off by {worst} levels");
        assert_eq!(encode_fast(-0.5), 0.0);
        assert!((encode_fast(1.5) - 255.0).abs() < 1e-3);
    }

    /// 8-bit sRGB of CIE L*a*b* by the formulas alone (the slow reference of the way back).
    fn rgb_exact(lab: [f32; 3]) -> [u8; 3] {
        let fy = (f64::from(lab[0]) + 16.0) / 116.0;
        let (fx, fz) = (
            fy + f64::from(lab[1]) / 500.0,
            fy - f64::from(lab[2]) / 200.0,
        );
        let inv = |f: f64| {
            if f > 6.0 / 29.0 {
                f * f * f
            } else {
                3.0 * (6.0_f64 / 29.0).powi(2) * (f - 4.0 / 29.0)
            }
        };
        let xyz = [
            inv(fx) * f64::from(WHITE_X),
            inv(fy),
            inv(fz) * f64::from(WHITE_Z),
        ];
        XYZ_TO_RGB.map(|row| {
            let c = (0..3)
                .map(|k| f64::from(row[k]) * xyz[k])
                .sum::<f64>()
                .clamp(0.0, 1.0);
            let s = if c <= 0.003_130_8 {
                12.92 * c
            } else {
                1.055 * c.powf(1.0 / 2.4) - 0.055
            };
            (s * 255.0).round_ties_even() as u8
        })
    }

    /// The image path back against the formulas, on every 8-bit Lab triple in steps of 3:
    /// the same level but where the two sit either side of a rounding tie.
    #[test]
    fn image_path_back_equals_the_formulas() {
        let (w, h) = (86 * 86, 86);
        let plane = |f: fn(usize) -> usize| (0..w * h).map(|k| (3 * f(k)) as u8).collect();
        let planes: [Vec<u8>; 3] = [
            plane(|k| k / (86 * 86)),
            plane(|k| (k / 86) % 86),
            plane(|k| k % 86),
        ];
        let img = from_lab8(w as u32, h as u32, &planes);
        let (mut worst, mut differ) = (0, 0);
        for (k, p) in img.pixels().enumerate() {
            let lab = [
                f32::from(planes[0][k]) * (100.0 / 255.0),
                f32::from(planes[1][k]) - 128.0,
                f32::from(planes[2][k]) - 128.0,
            ];
            for (x, y) in p.0.iter().zip(rgb_exact(lab)) {
                worst = worst.max(x.abs_diff(y));
                differ += usize::from(*x != y);
            }
        }
        assert!(worst <= 1, "off by {worst}");
        assert!(differ * 1000 < 3 * w * h, "{differ} samples differ");
    }

    /// The AVX2 builds of the row loops give the baseline's bytes (no fused multiply-adds).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_rows_equal_the_baseline_rows() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: only the baseline rows run here");
            return;
        }
        let n = 4099;
        let lin = linear_table();
        let channel = |k: usize| -> Vec<f32> {
            (0..n)
                .map(|i| lin[(i * (7 + 2 * k) + k * 31) % 256])
                .collect()
        };
        let (r, g, b) = (channel(0), channel(1), channel(2));
        let mut base = [vec![0u8; n], vec![0u8; n], vec![0u8; n]];
        let mut wide = base.clone();
        {
            let [l, a, bb] = &mut base;
            lab_row([&r, &g, &b], [l, a, bb]);
            let [l, a, bb] = &mut wide;
            // SAFETY: AVX2 detected above.
            unsafe { lab_row_avx2([&r, &g, &b], [l, a, bb]) };
        }
        assert_eq!(base, wide);
        let mut back = [vec![0u8; n], vec![0u8; n], vec![0u8; n]];
        let mut back_wide = back.clone();
        {
            let [x, y, z] = &mut back;
            rgb_row([&base[0], &base[1], &base[2]], [x, y, z]);
            let [x, y, z] = &mut back_wide;
            // SAFETY: AVX2 detected above.
            unsafe { rgb_row_avx2([&base[0], &base[1], &base[2]], [x, y, z]) };
        }
        assert_eq!(back, back_wide);
    }

    #[test]
    fn known_colours() {
        // White, black and sRGB red in CIE Lab (D65): (100, 0, 0), (0, 0, 0),
        // (53.24, 80.09, 67.20).
        let close =
            |a: [f32; 3], b: [f32; 3], tol: f32| a.iter().zip(&b).all(|(x, y)| (x - y).abs() < tol);
        assert!(close(lab_exact([255, 255, 255]), [100.0, 0.0, 0.0], 0.01));
        assert!(close(lab_exact([0, 0, 0]), [0.0, 0.0, 0.0], 1e-4));
        assert!(close(lab_exact([255, 0, 0]), [53.24, 80.09, 67.20], 0.05));
    }

    #[test]
    fn round_trip_within_a_level() {
        let t = LabTables::new();
        let mut worst = 0;
        for r in (0..=255).step_by(3) {
            for g in (0..=255).step_by(3) {
                for b in (0..=255).step_by(3) {
                    let back = t.rgb(t.lab([r, g, b]));
                    for (x, y) in back.iter().zip([r, g, b]) {
                        worst = worst.max(x.abs_diff(y));
                    }
                }
            }
        }
        assert!(worst <= 1, "float round trip off by {worst}");
    }

    /// OpenCV 5.1.0's 8-bit `cvtColor(COLOR_RGB2Lab)` of a fixed image, committed as a PNG
    /// whose R, G, B hold L, a, b:
    ///
    /// ```python
    /// x, y = np.meshgrid(np.arange(64), np.arange(48))
    /// img = np.stack([(x * 4) % 256, (y * 5) % 256, (x * y) % 256], -1).astype(np.uint8)
    /// cv2.imwrite("tests/data/lab_opencv_64x48.png", cv2.cvtColor(img, cv2.COLOR_RGB2Lab)[..., ::-1])
    /// ```
    #[test]
    fn lab8_is_opencvs_within_two_levels() {
        let img = RgbImage::from_fn(64, 48, |x, y| {
            image::Rgb([
                (x * 4 % 256) as u8,
                (y * 5 % 256) as u8,
                (x * y % 256) as u8,
            ])
        });
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/lab_opencv_64x48.png");
        let expected = image::open(path)
            .expect("committed OpenCV output")
            .to_rgb8();
        let ours = to_lab8(&img);
        let mut worst = 0;
        let mut differ = 0;
        for (k, p) in expected.pixels().enumerate() {
            for (plane, &v) in ours.iter().zip(&p.0) {
                let d = plane[k].abs_diff(v);
                worst = worst.max(d);
                differ += usize::from(d > 0);
            }
        }
        // OpenCV's 8-bit path interpolates a 33^3 table in fixed point; measured: 962 of the
        // 9216 samples differ, by at most 2.
        assert!(worst <= 2, "off by {worst}");
        assert!(differ * 9 <= 3 * 64 * 48, "{differ} samples differ");
    }
}
