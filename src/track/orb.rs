//! ORB features (Rublee, Rabaud, Konolige & Bradski, "ORB: an efficient alternative to SIFT or
//! SURF", ICCV 2011) as ORB-SLAM extracts them (Mur-Artal, Montiel & Tardós, TRO 2015), with
//! brute-force Hamming matching and Lowe's ratio test, for the feature-matching study of the
//! monocular path (issue 14) and, later, relocalisation and loop closure.
//!
//! # Steps, per pyramid level
//!
//! 1. **Pyramid**: `levels` images (default 8), each `scale_factor` (1.2) smaller than the one
//!    before (`w_l = round(w_0 / 1.2^l)`), resampled bilinearly from the level before (11-bit
//!    integer weights, as OpenCV's `INTER_LINEAR`). A pixel `(x_l, y_l)` of level `l` is the
//!    point `((x_l + 0.5) w_0 / w_l - 0.5, (y_l + 0.5) h_0 / h_l - 0.5)` of level 0 (pixel
//!    centres at integer coordinates); features are reported in level-0 pixels.
//! 2. **FAST-9** (Rosten & Drummond, ECCV 2006): a pixel `p` is a corner at threshold `t` when 9
//!    contiguous pixels of the 16-pixel Bresenham circle of radius 3 are all brighter than
//!    `p + t` or all darker than `p - t`. Its score is the largest `t' ` for which it is not yet
//!    a corner: the maximum over the 16 arcs of 9 of the arc's smallest difference (so it is a
//!    corner at `t` iff `score > t`). As ORB-SLAM does, the level is cut into `cell_px` cells
//!    (30 px): a cell uses `fast_threshold` (20) if it has any corner at it, else the lower
//!    `min_fast_threshold` (7), so that faint sand still yields corners. Non-maximum suppression
//!    keeps a corner whose score is strictly above its 8 neighbours' (OpenCV `FAST`).
//! 3. **Harris ranking**: each surviving corner's Harris response `det M - 0.04 tr² M` over a 7x7
//!    block of 3x3 Sobel gradients, scaled by `(4 * 7 * 255)^-4` (OpenCV ORB's
//!    `HarrisResponses`).
//! 4. **Distribution**: the level takes its share `n_l` of `max_features`, proportional to
//!    `1.2^-l` (OpenCV / ORB-SLAM's `nfeatures (1 - f) / (1 - f^levels) f^l`, the last level the
//!    remainder). The level is cut into about `n_l` square cells; corners are ranked within
//!    their cell by Harris response, and taken by rank first and response second: first the best
//!    corner of every cell, then the second best, and so on. This does what ORB-SLAM's quadtree
//!    does (one strong corner per region before a second one anywhere), so that a bright corner
//!    of the frame cannot take every feature. A level with fewer corners than its share gives
//!    fewer features (no carry-over to the next level, as ORB-SLAM).
//! 5. **Orientation** by the intensity centroid (Rosin 1999; the ORB paper, eq. 2-3):
//!    `angle = atan2(m01, m10)` with `m_pq = sum x^p y^q I(x, y)` over the disc of radius 15
//!    around the corner (`x² + y² <= 225`), on the unsmoothed level. Image axes: x right,
//!    y down, so the angle is clockwise on screen.
//! 6. **Steered BRIEF** (Calonder et al., ECCV 2010; the ORB paper sec. 4): 256 binary tests
//!    `I(p1) < I(p2)` on the level smoothed by a 7x7 Gaussian (sigma 2, borders reflected as
//!    OpenCV's `BORDER_REFLECT_101`), the test points rotated by the feature's angle and rounded
//!    (half away from zero) as OpenCV's `computeOrbDescriptor` does: offset
//!    `(round(u cos a - v sin a), round(u sin a + v cos a))`. Bit `i` is bit `i % 64` of word
//!    `i / 64`.
//!
//! # The test pattern
//!
//! Not OpenCV's learnt `bit_pattern_31` table: 256 pairs drawn from the BRIEF paper's G II
//! distribution (both points i.i.d. isotropic Gaussian around the centre, `sigma² = S² / 25`
//! with `S = 31`, so sigma = 6.2 px), rounded to integers, kept inside the disc of radius 15
//! (so that any rotation stays inside it and a 16 px border suffices), with no pair of equal
//! points and no pair repeated (either order). The draws come from SplitMix64 seeded with
//! [`PATTERN_SEED`] and Box-Muller, both written here, so the pattern is the same on every
//! machine and in every version of reefmap's dependencies: descriptors stored for loop closure
//! stay comparable. It has not been learnt for low correlation as the ORB paper's (rBRIEF) was,
//! so its bits may be more correlated than OpenCV's (not measured).
//!
//! # Matching
//!
//! [`match_descriptors`]: brute force over all pairs (Hamming distance by `u64` popcount),
//! keeping a query's nearest neighbour when its distance is below `ratio` times the second
//! nearest's (Lowe, IJCV 2004, sec. 7.1; 0.8 is Lowe's value: it drops 90 % of the false matches
//! and 5 % of the true ones on SIFT), optionally only mutual nearest neighbours, optionally only
//! below an absolute distance. Ties go to the lower index, so the result is deterministic.
//!
//! # Why written here
//!
//! Crates checked (CRATES.md, December 2026): imageproc 0.27 has FAST and BRIEF but its BRIEF is
//! not rotation-aware and it has no pyramid, Harris or orientation; kornia-imgproc 0.2 has an ORB
//! but works in `f32`, changes its API often and is a heavy dependency for one detector; the
//! rust-cv crates are stale (image 0.23). A feature detector is the product's core, so it is
//! written here (about the size of the Shi-Tomasi detector beside it).
//!
//! # Parallelism and limits
//!
//! Pyramid levels are processed in parallel with rayon; the result is identical to a serial run
//! (tested). Corners lie at least [`BORDER_PX`] level pixels from the level's edges (the rotated
//! pattern and the centroid disc must fit), so an image smaller than `2 * BORDER_PX + 1` gives
//! no features and coarse levels of small images are skipped. Keypoints are at integer level
//! pixels (no sub-pixel refinement): a feature of level `l` is located to `1.2^l / 2` px.

use image::GrayImage;
use rayon::prelude::*;

/// A 256-bit binary descriptor: bit `i` is bit `i % 64` of word `i / 64`.
pub type Descriptor = [u64; 4];

/// Least distance of a feature to its level's edges, in level pixels: the rotated test pattern
/// (radius 15) and the centroid disc (radius 15) must fit.
pub const BORDER_PX: usize = 16;

/// Radius of the intensity-centroid disc and of the test pattern (the ORB paper's 31x31 patch).
pub const PATCH_RADIUS: i32 = 15;

/// Seed of the SplitMix64 stream the BRIEF test pattern is drawn from ("ORB-reef" in ASCII).
pub const PATTERN_SEED: u64 = 0x4F52_422D_7265_6566;

/// Number of binary tests.
pub const DESCRIPTOR_BITS: usize = 256;

/// ORB extraction parameters (defaults: OpenCV's / ORB-SLAM's).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OrbParams {
    /// Features wanted over all levels (ORB-SLAM's 1000 at 640x480).
    pub max_features: usize,
    /// Pyramid levels (1: no pyramid).
    pub levels: usize,
    /// Size ratio of successive levels (> 1).
    pub scale_factor: f32,
    /// FAST threshold (grey levels).
    pub fast_threshold: u8,
    /// FAST threshold in cells with no corner at `fast_threshold` (at most `fast_threshold`).
    pub min_fast_threshold: u8,
    /// Side of the cells that choose between the two thresholds (level pixels).
    pub cell_px: usize,
}

impl Default for OrbParams {
    fn default() -> Self {
        Self {
            max_features: 1000,
            levels: 8,
            scale_factor: 1.2,
            fast_threshold: 20,
            min_fast_threshold: 7,
            cell_px: 30,
        }
    }
}

/// One ORB feature.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrbFeature {
    /// Position in level-0 pixels (pixel centres at integer coordinates).
    pub x: f32,
    pub y: f32,
    /// Pyramid level it was detected on (0: full resolution); its scale is
    /// `scale_factor^level`.
    pub level: u8,
    /// Orientation by the intensity centroid, radians in `(-pi, pi]` (x right, y down).
    pub angle_rad: f32,
    /// Harris response (OpenCV ORB's scale).
    pub response: f32,
    pub descriptor: Descriptor,
}

/// Errors of [`orb_features`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OrbError {
    #[error("ORB parameter {what} = {value} is out of range ({expected})")]
    BadParameter {
        what: &'static str,
        value: f64,
        expected: &'static str,
    },
}

impl OrbParams {
    /// Check the parameters.
    ///
    /// # Errors
    /// [`OrbError::BadParameter`] for no levels (or more than 32), a scale factor not in
    /// `(1, 4]`, a zero cell size, or a lower threshold above the threshold.
    pub fn validate(&self) -> Result<(), OrbError> {
        let bad = |what, value: f64, expected| {
            Err(OrbError::BadParameter {
                what,
                value,
                expected,
            })
        };
        if !(1..=32).contains(&self.levels) {
            return bad("levels", self.levels as f64, "1 to 32");
        }
        if !(self.scale_factor > 1.0 && self.scale_factor <= 4.0) {
            return bad(
                "scale_factor",
                f64::from(self.scale_factor),
                "1 < scale_factor <= 4",
            );
        }
        if self.cell_px == 0 {
            return bad("cell_px", 0.0, "at least 1");
        }
        if self.min_fast_threshold > self.fast_threshold {
            return bad(
                "min_fast_threshold",
                f64::from(self.min_fast_threshold),
                "at most fast_threshold",
            );
        }
        Ok(())
    }

    /// The share of `max_features` of each level (OpenCV's / ORB-SLAM's split; the last level
    /// takes the remainder).
    pub fn features_per_level(&self) -> Vec<usize> {
        let f = 1.0 / f64::from(self.scale_factor);
        let n = self.levels;
        let mut per_level = Vec::with_capacity(n);
        let mut desired = self.max_features as f64 * (1.0 - f) / (1.0 - f.powi(n as i32));
        let mut sum = 0usize;
        for _ in 0..n.saturating_sub(1) {
            let k = (desired.round() as usize).min(self.max_features - sum);
            per_level.push(k);
            sum += k;
            desired *= f;
        }
        per_level.push(self.max_features - sum);
        per_level
    }
}

/// Matching parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatchParams {
    /// Lowe's ratio: keep the nearest neighbour when `d1 < ratio * d2` (0.8, Lowe's value).
    pub ratio: f32,
    /// Keep only matches that are each other's nearest neighbour.
    pub mutual: bool,
    /// Keep only matches with a Hamming distance at most this (`None`: no limit; ORB-SLAM uses
    /// 50 for its strict and 100 for its loose matcher).
    pub max_distance: Option<u32>,
}

impl Default for MatchParams {
    fn default() -> Self {
        Self {
            ratio: 0.8,
            mutual: false,
            max_distance: None,
        }
    }
}

/// A match: feature `a` of the first set with feature `b` of the second.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct OrbMatch {
    pub a: usize,
    pub b: usize,
    /// Hamming distance of their descriptors.
    pub distance: u32,
}

/// The 16 offsets of the Bresenham circle of radius 3, clockwise from the top (x right, y down).
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// An 8-bit gray plane, row-major.
#[derive(Debug, Clone, PartialEq)]
struct Plane {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Plane {
    #[inline]
    fn at(&self, x: usize, y: usize) -> u8 {
        self.px[y * self.w + x]
    }
}

/// The 16 circle offsets as index steps in a row-major plane of width `w`.
fn circle_steps(w: usize) -> [isize; 16] {
    CIRCLE.map(|(dx, dy)| dy as isize * w as isize + dx as isize)
}

/// FAST-9 score of the pixel at index `i` (at least 3 px from every edge): the maximum over
/// the 16 arcs of 9 contiguous circle pixels of the arc's smallest difference to the centre,
/// brighter or darker, whichever is larger (a corner at `t` iff the score is above `t`).
/// `None` when the pixel is no corner at `min_t` (first a quick test on the 4 compass pixels:
/// an arc of 9 holds one of every two opposite pixels; then the arcs of the brighter and
/// darker masks).
#[inline]
fn fast_score(px: &[u8], i: usize, steps: &[isize; 16], min_t: i16) -> Option<i16> {
    let p = i16::from(px[i]);
    let v = |k: usize| i16::from(px[(i as isize + steps[k]) as usize]) - p;
    // An arc of 9 of the 16 holds one of every two opposite pixels (k and k + 8).
    let (c0, c4, c8, c12) = (v(0), v(4), v(8), v(12));
    let bright = (c0 > min_t || c8 > min_t) && (c4 > min_t || c12 > min_t);
    let dark = (c0 < -min_t || c8 < -min_t) && (c4 < -min_t || c12 < -min_t);
    if !bright && !dark {
        return None;
    }
    let d: [i16; 16] = std::array::from_fn(v);
    // Is it a corner at min_t at all? 9 contiguous bits of the brighter or darker mask (the
    // masks doubled to 32 bits so that arcs may wrap); most pixels that pass the compass test
    // are not, and skip the score.
    let (mut bright_mask, mut dark_mask) = (0u32, 0u32);
    for (k, &dk) in d.iter().enumerate() {
        bright_mask |= u32::from(dk > min_t) << k;
        dark_mask |= u32::from(dk < -min_t) << k;
    }
    let has_arc = |mask: u32| {
        let m = mask | (mask << 16);
        (1..9).fold(m, |r, k| r & (m >> k)) != 0
    };
    if !has_arc(bright_mask) && !has_arc(dark_mask) {
        return None;
    }
    // Each arc's minimum and maximum by doubling: over 2, 4 and 8 contiguous pixels, then the
    // ninth (64 comparisons each instead of 144, over 16 lanes).
    let span = |a: [i16; 16], b: [i16; 16], f: fn(i16, i16) -> i16| -> [i16; 16] {
        std::array::from_fn(|k| f(a[k], b[k]))
    };
    let shift =
        |a: [i16; 16], by: usize| -> [i16; 16] { std::array::from_fn(|k| a[(k + by) & 15]) };
    let lo2 = span(d, shift(d, 1), i16::min);
    let lo4 = span(lo2, shift(lo2, 2), i16::min);
    let lo9 = span(span(lo4, shift(lo4, 4), i16::min), shift(d, 8), i16::min);
    let hi2 = span(d, shift(d, 1), i16::max);
    let hi4 = span(hi2, shift(hi2, 2), i16::max);
    let hi9 = span(span(hi4, shift(hi4, 4), i16::max), shift(d, 8), i16::max);
    let best_bright = lo9.iter().copied().fold(i16::MIN, i16::max);
    let best_dark = hi9.iter().map(|&v| -v).fold(i16::MIN, i16::max);
    Some(best_bright.max(best_dark))
}

/// The FAST-9 corners of `img` at `threshold` (9 contiguous circle pixels all brighter than
/// `p + threshold` or all darker than `p - threshold`), every pixel at least 3 px from the
/// edges, without non-maximum suppression, in row-major order.
///
/// # Example
/// ```
/// use image::{GrayImage, Luma};
/// use reefmap::track::orb::fast_corners;
/// // A bright square on black: its four corners are FAST corners.
/// let img = GrayImage::from_fn(20, 20, |x, y| Luma([if (6..14).contains(&x) && (6..14).contains(&y) { 200 } else { 0 }]));
/// let corners = fast_corners(&img, 20);
/// assert!(corners.contains(&(6, 6)) && corners.contains(&(13, 13)));
/// ```
pub fn fast_corners(img: &GrayImage, threshold: u8) -> Vec<(u32, u32)> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let px = img.as_raw();
    let steps = circle_steps(w);
    let t = i16::from(threshold);
    let mut out = Vec::new();
    let mut candidate = vec![false; w.saturating_sub(6)];
    for y in 3..h.saturating_sub(3) {
        compass_candidates(px, y * w + 3, &steps, threshold, &mut candidate);
        for (x, _) in (3..w - 3).zip(&candidate).filter(|(_, c)| **c) {
            if fast_score(px, y * w + x, &steps, t).is_some_and(|s| s > t) {
                out.push((x as u32, y as u32));
            }
        }
    }
    out
}

/// Bilinear resampling to `dw x dh` with 11-bit integer weights; the pixel centre `x` of the
/// result samples the source at `(x + 0.5) sw / dw - 0.5`, clamped to the image.
fn resize_bilinear(src: &Plane, dw: usize, dh: usize) -> Plane {
    const BITS: u32 = 11;
    const ONE: i64 = 1 << BITS;
    let taps = |dn: usize, sn: usize| -> Vec<(usize, usize, i64)> {
        let ratio = sn as f64 / dn as f64;
        (0..dn)
            .map(|x| {
                let s = ((x as f64 + 0.5) * ratio - 0.5).clamp(0.0, (sn - 1) as f64);
                let i0 = (s.floor() as usize).min(sn - 1);
                let i1 = (i0 + 1).min(sn - 1);
                let wt = ((s - i0 as f64) * ONE as f64).round() as i64;
                (i0, i1, wt)
            })
            .collect()
    };
    let xs = taps(dw, src.w);
    let ys = taps(dh, src.h);
    let mut px = vec![0u8; dw * dh];
    let half = 1i64 << (2 * BITS - 1);
    for (y, &(y0, y1, wy)) in ys.iter().enumerate() {
        let r0 = &src.px[y0 * src.w..(y0 + 1) * src.w];
        let r1 = &src.px[y1 * src.w..(y1 + 1) * src.w];
        let row = &mut px[y * dw..(y + 1) * dw];
        for (o, &(x0, x1, wx)) in row.iter_mut().zip(&xs) {
            let a = i64::from(r0[x0]) * (ONE - wx) + i64::from(r0[x1]) * wx;
            let b = i64::from(r1[x0]) * (ONE - wx) + i64::from(r1[x1]) * wx;
            let v = (a * (ONE - wy) + b * wy + half) >> (2 * BITS);
            *o = v.clamp(0, 255) as u8;
        }
    }
    Plane { w: dw, h: dh, px }
}

/// The 7x7 Gaussian of sigma 2 (normalised), as OpenCV's `getGaussianKernel(7, 2)`.
fn gaussian_kernel() -> [f32; 7] {
    let mut k = [0.0f64; 7];
    for (i, v) in k.iter_mut().enumerate() {
        let d = i as f64 - 3.0;
        *v = (-d * d / (2.0 * 4.0)).exp();
    }
    let sum: f64 = k.iter().sum();
    k.map(|v| (v / sum) as f32)
}

/// Reflect-101 index (`-1 -> 1`, `n -> n - 2`) for offsets of at most `n - 1`.
#[inline]
fn reflect101(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let r = if i < 0 {
        -i
    } else if i >= n {
        2 * n - 2 - i
    } else {
        i
    };
    r.clamp(0, n - 1) as usize
}

/// The plane smoothed by the 7x7 Gaussian (sigma 2), separable, borders reflect-101, rounded
/// to 8 bits.
fn gaussian_blur(src: &Plane) -> Plane {
    let k = gaussian_kernel();
    let (w, h) = (src.w, src.h);
    let mut tmp = vec![0.0f32; w * h];
    let mut padded = vec![0.0f32; w + 6];
    for y in 0..h {
        let row = &src.px[y * w..(y + 1) * w];
        for (i, p) in padded.iter_mut().enumerate() {
            *p = f32::from(row[reflect101(i as isize - 3, w)]);
        }
        for (x, out) in tmp[y * w..(y + 1) * w].iter_mut().enumerate() {
            let win = &padded[x..x + 7];
            *out = k.iter().zip(win).map(|(a, b)| a * b).sum();
        }
    }
    let mut px = vec![0u8; w * h];
    for y in 0..h {
        let rows: [&[f32]; 7] = std::array::from_fn(|j| {
            let r = reflect101(y as isize + j as isize - 3, h);
            &tmp[r * w..(r + 1) * w]
        });
        for (x, out) in px[y * w..(y + 1) * w].iter_mut().enumerate() {
            let s: f32 = k.iter().zip(&rows).map(|(a, row)| a * row[x]).sum();
            *out = (s + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    Plane { w, h, px }
}

/// Harris response at `(x, y)` over a 7x7 block of 3x3 Sobel gradients (OpenCV ORB's
/// `HarrisResponses`, k = 0.04); `(x, y)` at least 4 px from the edges.
fn harris_response(img: &Plane, x: usize, y: usize) -> f32 {
    const K: f64 = 0.04;
    const BLOCK: usize = 7;
    let w = img.w;
    let p = &img.px;
    let (mut a, mut b, mut c) = (0i64, 0i64, 0i64);
    for yy in y - 3..=y + 3 {
        for xx in x - 3..=x + 3 {
            let i = yy * w + xx;
            let at = |j: usize| i32::from(p[j]);
            let dx = (at(i - w + 1) + 2 * at(i + 1) + at(i + w + 1))
                - (at(i - w - 1) + 2 * at(i - 1) + at(i + w - 1));
            let dy = (at(i + w - 1) + 2 * at(i + w) + at(i + w + 1))
                - (at(i - w - 1) + 2 * at(i - w) + at(i - w + 1));
            a += i64::from(dx * dx);
            b += i64::from(dy * dy);
            c += i64::from(dx * dy);
        }
    }
    let (a, b, c) = (a as f64, b as f64, c as f64);
    let scale = 1.0 / (4.0 * BLOCK as f64 * 255.0);
    ((a * b - c * c - K * (a + b) * (a + b)) * scale.powi(4)) as f32
}

/// Half widths of the rows of the disc `u² + v² <= r²`, for `v` in `0..=r`.
fn disc_half_widths(r: i32) -> Vec<i32> {
    (0..=r)
        .map(|v| {
            let mut u = 0;
            while (u + 1) * (u + 1) + v * v <= r * r {
                u += 1;
            }
            u
        })
        .collect()
}

/// Orientation by the intensity centroid over the disc of radius [`PATCH_RADIUS`].
fn ic_angle(img: &Plane, x: usize, y: usize, half_widths: &[i32]) -> f32 {
    let (mut m10, mut m01) = (0i64, 0i64);
    for (v, &hw) in half_widths.iter().enumerate() {
        let v = v as i32;
        for u in -hw..=hw {
            let xx = (x as i32 + u) as usize;
            let below = i64::from(img.at(xx, (y as i32 + v) as usize));
            if v == 0 {
                m10 += i64::from(u) * below;
                continue;
            }
            let above = i64::from(img.at(xx, (y as i32 - v) as usize));
            m10 += i64::from(u) * (below + above);
            m01 += i64::from(v) * (below - above);
        }
    }
    (m01 as f32).atan2(m10 as f32)
}

/// SplitMix64 (Steele, Lea & Flood, OOPSLA 2014): the pattern's fixed random stream.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The steered-BRIEF test pattern: 256 pairs `[u1, v1, u2, v2]` (see the module docs).
///
/// # Example
/// ```
/// use reefmap::track::orb::{brief_pattern, DESCRIPTOR_BITS};
/// let p = brief_pattern();
/// assert_eq!(p.len(), DESCRIPTOR_BITS);
/// assert!(p.iter().all(|t| t.iter().all(|&c| (-15..=15).contains(&c))));
/// assert_eq!(p, brief_pattern());
/// ```
pub fn brief_pattern() -> Vec<[i8; 4]> {
    let mut state = PATTERN_SEED;
    let sigma = 31.0 / 5.0;
    let r2 = f64::from(PATCH_RADIUS * PATCH_RADIUS);
    let mut point = move || loop {
        // Box-Muller: two uniform draws in (0, 1] and [0, 1) give two independent normals.
        let u1 = 1.0 - (splitmix64(&mut state) >> 11) as f64 / (1u64 << 53) as f64;
        let u2 = (splitmix64(&mut state) >> 11) as f64 / (1u64 << 53) as f64;
        let radius = (-2.0 * u1.ln()).sqrt() * sigma;
        let theta = std::f64::consts::TAU * u2;
        let (u, v) = (
            (radius * theta.cos()).round(),
            (radius * theta.sin()).round(),
        );
        if u * u + v * v <= r2 {
            return [u as i8, v as i8];
        }
    };
    let mut pairs: Vec<[i8; 4]> = Vec::with_capacity(DESCRIPTOR_BITS);
    while pairs.len() < DESCRIPTOR_BITS {
        let (p, q) = (point(), point());
        let pair = [p[0], p[1], q[0], q[1]];
        let reversed = [q[0], q[1], p[0], p[1]];
        if p != q && !pairs.iter().any(|t| *t == pair || *t == reversed) {
            pairs.push(pair);
        }
    }
    pairs
}

/// The steered-BRIEF descriptor of the point `(x, y)` of the smoothed level.
/// `x.round() as isize` (halves away from zero) for `|x| < 2^23`, inline: `f32::round` is a
/// library call on baseline x86-64. The fraction `x - trunc(x)` is exact in `f32`.
#[inline(always)]
fn round_half_away(x: f32) -> isize {
    let t = x as i32;
    let f = x - t as f32;
    (t + i32::from(f >= 0.5) - i32::from(f <= -0.5)) as isize
}

fn descriptor(blurred: &Plane, x: usize, y: usize, angle: f32, pattern: &[[i8; 4]]) -> Descriptor {
    let (s, c) = angle.sin_cos();
    let w = blurred.w as isize;
    let centre = (y * blurred.w + x) as isize;
    let at = |u: i8, v: i8| {
        let (u, v) = (f32::from(u), f32::from(v));
        let dx = round_half_away(u * c - v * s);
        let dy = round_half_away(u * s + v * c);
        blurred.px[(centre + dy * w + dx) as usize]
    };
    let mut d = [0u64; 4];
    for (i, t) in pattern.iter().enumerate() {
        if at(t[0], t[1]) < at(t[2], t[3]) {
            d[i / 64] |= 1 << (i % 64);
        }
    }
    d
}

/// A pyramid level and the factors that map its pixels to level 0.
struct Level {
    plane: Plane,
    scale_x: f32,
    scale_y: f32,
}

fn pyramid(img: &GrayImage, params: &OrbParams) -> Vec<Level> {
    let (w0, h0) = (img.width() as usize, img.height() as usize);
    let mut levels = vec![Level {
        plane: Plane {
            w: w0,
            h: h0,
            px: img.as_raw().clone(),
        },
        scale_x: 1.0,
        scale_y: 1.0,
    }];
    let mut scale = 1.0f64;
    for _ in 1..params.levels {
        scale *= f64::from(params.scale_factor);
        let (w, h) = (
            (w0 as f64 / scale).round() as usize,
            (h0 as f64 / scale).round() as usize,
        );
        if w < 2 * BORDER_PX + 1 || h < 2 * BORDER_PX + 1 {
            break;
        }
        let Some(prev) = levels.last() else { break };
        let plane = resize_bilinear(&prev.plane, w, h);
        levels.push(Level {
            plane,
            scale_x: (w0 as f64 / w as f64) as f32,
            scale_y: (h0 as f64 / h as f64) as f32,
        });
    }
    levels
}

/// A corner kept by the detector: position in the level and its Harris response.
#[derive(Debug, Clone, Copy)]
struct Corner {
    x: usize,
    y: usize,
    response: f32,
}

/// Which of the `out.len()` pixels from index `start` on may be FAST corners at `t`: an arc
/// of 9 of the 16 circle pixels holds 4 or 5 consecutive ones of the 8 at even positions, so
/// 4 consecutive even pixels must all be brighter than `p + t`, or all darker than `p - t`.
/// A necessary condition, over whole rows in loops the compiler vectorises (bytes,
/// saturating: `p + t` above 255 admits nothing).
fn compass_candidates(px: &[u8], start: usize, steps: &[isize; 16], t: u8, out: &mut [bool]) {
    let n = out.len();
    let even: [&[u8]; 8] =
        std::array::from_fn(|k| &px[start.wrapping_add_signed(steps[2 * k])..][..n]);
    let centre = &px[start..start + n];
    for j in 0..n {
        let p = centre[j];
        let (hi, lo) = (p.saturating_add(t), p.saturating_sub(t));
        let b: [bool; 8] = std::array::from_fn(|k| even[k][j] > hi);
        let d: [bool; 8] = std::array::from_fn(|k| even[k][j] < lo);
        let run = |m: [bool; 8]| {
            let pairs: [bool; 8] = std::array::from_fn(|k| m[k] & m[(k + 1) % 8]);
            (0..8).fold(false, |any, k| any | (pairs[k] & pairs[(k + 2) % 8]))
        };
        out[j] = run(b) | run(d);
    }
}

/// FAST with the per-cell threshold choice and non-maximum suppression, then Harris.
fn detect(plane: &Plane, params: &OrbParams) -> Vec<Corner> {
    let (w, h) = (plane.w, plane.h);
    if w < 2 * BORDER_PX + 1 || h < 2 * BORDER_PX + 1 {
        return Vec::new();
    }
    let steps = circle_steps(w);
    let min_t = i16::from(params.min_fast_threshold);
    let t = i16::from(params.fast_threshold);
    // Scores over the detection region and one pixel around it (for the suppression).
    let (x0, x1, y0, y1) = (
        BORDER_PX - 1,
        w - BORDER_PX + 1,
        BORDER_PX - 1,
        h - BORDER_PX + 1,
    );
    let mut score = vec![0i16; w * h];
    let mut candidate = vec![false; x1 - x0];
    for y in y0..y1 {
        compass_candidates(
            &plane.px,
            y * w + x0,
            &steps,
            params.min_fast_threshold,
            &mut candidate,
        );
        for (x, _) in (x0..x1).zip(&candidate).filter(|(_, c)| **c) {
            let i = y * w + x;
            if let Some(s) = fast_score(&plane.px, i, &steps, min_t)
                && s > min_t
            {
                score[i] = s;
            }
        }
    }
    // The threshold of each cell of the detection region.
    let cell = params.cell_px;
    let (rx, ry) = (w - 2 * BORDER_PX, h - 2 * BORDER_PX);
    let (cw, ch) = (rx.div_ceil(cell), ry.div_ceil(cell));
    let mut strong = vec![false; cw * ch];
    for y in BORDER_PX..h - BORDER_PX {
        for x in BORDER_PX..w - BORDER_PX {
            if score[y * w + x] > t {
                strong[(y - BORDER_PX) / cell * cw + (x - BORDER_PX) / cell] = true;
            }
        }
    }
    let mut corners = Vec::new();
    let column_cell: Vec<usize> = (BORDER_PX..w - BORDER_PX)
        .map(|x| (x - BORDER_PX) / cell)
        .collect();
    for y in BORDER_PX..h - BORDER_PX {
        let cell_row = &strong[(y - BORDER_PX) / cell * cw..][..cw];
        for (x, &c) in (BORDER_PX..w - BORDER_PX).zip(&column_cell) {
            let i = y * w + x;
            let s = score[i];
            // Every threshold is at least `min_t`: most pixels stop here.
            if s <= min_t || (s <= t && cell_row[c]) {
                continue;
            }
            let neighbours = [
                i - w - 1,
                i - w,
                i - w + 1,
                i - 1,
                i + 1,
                i + w - 1,
                i + w,
                i + w + 1,
            ];
            if neighbours.iter().all(|&j| score[j] < s) {
                corners.push(Corner {
                    x,
                    y,
                    response: harris_response(plane, x, y),
                });
            }
        }
    }
    corners
}

/// Keep `n` of the corners spread over the level: ranked within cells of about `area / n`, the
/// best of every cell first (see the module docs).
fn distribute(mut corners: Vec<Corner>, w: usize, h: usize, n: usize) -> Vec<Corner> {
    if corners.len() <= n || n == 0 {
        corners.truncate(n);
        return corners;
    }
    let (rx, ry) = ((w - 2 * BORDER_PX) as f64, (h - 2 * BORDER_PX) as f64);
    let side = (rx * ry / n as f64).sqrt().max(1.0);
    let (cw, ch) = ((rx / side).ceil() as usize, (ry / side).ceil() as usize);
    let cell_of = |c: &Corner| {
        let cx = (((c.x - BORDER_PX) as f64 / side) as usize).min(cw - 1);
        let cy = (((c.y - BORDER_PX) as f64 / side) as usize).min(ch - 1);
        cy * cw + cx
    };
    // Strongest first, ties by position, so the ranks are deterministic.
    corners.sort_by(|a, b| {
        b.response
            .total_cmp(&a.response)
            .then(a.y.cmp(&b.y))
            .then(a.x.cmp(&b.x))
    });
    let mut taken_in_cell = vec![0usize; cw * ch];
    let mut ranked: Vec<(usize, usize)> = corners
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let cell = cell_of(c);
            let rank = taken_in_cell[cell];
            taken_in_cell[cell] += 1;
            (rank, k)
        })
        .collect();
    // By rank in the cell, then by the global strength order (k).
    ranked.sort_unstable();
    ranked.truncate(n);
    ranked.into_iter().map(|(_, k)| corners[k]).collect()
}

/// The ORB features of one level, in level-0 pixels.
fn level_features(
    level: &Level,
    index: usize,
    n: usize,
    params: &OrbParams,
    pattern: &[[i8; 4]],
    half_widths: &[i32],
) -> Vec<OrbFeature> {
    let plane = &level.plane;
    let corners = distribute(detect(plane, params), plane.w, plane.h, n);
    if corners.is_empty() {
        return Vec::new();
    }
    let blurred = gaussian_blur(plane);
    corners
        .iter()
        .map(|c| {
            let angle = ic_angle(plane, c.x, c.y, half_widths);
            OrbFeature {
                x: (c.x as f32 + 0.5) * level.scale_x - 0.5,
                y: (c.y as f32 + 0.5) * level.scale_y - 0.5,
                level: index as u8,
                angle_rad: angle,
                response: c.response,
                descriptor: descriptor(&blurred, c.x, c.y, angle, pattern),
            }
        })
        .collect()
}

/// Detect and describe up to `params.max_features` ORB features of `img`, level by level
/// (level 0 first), strongest-per-region first within a level.
///
/// # Errors
/// [`OrbError::BadParameter`] when [`OrbParams::validate`] fails. An image too small for the
/// border ([`BORDER_PX`]) is no error: it has no features.
///
/// # Example
/// ```
/// use reefmap::track::orb::{orb_features, OrbParams};
/// let pair = reefmap::sim::pair::ideal_pair(320, 240, 290.0, 0.1, 1.6, 3);
/// let features = orb_features(&pair.left, &OrbParams { max_features: 300, ..OrbParams::default() })?;
/// assert!(features.len() > 200 && features.len() <= 300);
/// # Ok::<(), reefmap::track::orb::OrbError>(())
/// ```
pub fn orb_features(img: &GrayImage, params: &OrbParams) -> Result<Vec<OrbFeature>, OrbError> {
    params.validate()?;
    if params.max_features == 0 {
        return Ok(Vec::new());
    }
    let levels = pyramid(img, params);
    let shares = params.features_per_level();
    let pattern = brief_pattern();
    let half_widths = disc_half_widths(PATCH_RADIUS);
    let per_level: Vec<Vec<OrbFeature>> = levels
        .par_iter()
        .enumerate()
        .map(|(l, level)| level_features(level, l, shares[l], params, &pattern, &half_widths))
        .collect();
    Ok(per_level.into_iter().flatten().collect())
}

/// Hamming distance of two descriptors (popcount of the XOR).
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    (a[0] ^ b[0]).count_ones()
        + (a[1] ^ b[1]).count_ones()
        + (a[2] ^ b[2]).count_ones()
        + (a[3] ^ b[3]).count_ones()
}

/// The nearest and second-nearest distances of `d` in `set`, and the nearest's index (the
/// lowest on ties); `None` for an empty set. The second is `u32::MAX` for a set of one.
fn nearest_two(d: &Descriptor, set: &[Descriptor]) -> Option<(usize, u32, u32)> {
    let mut best = (usize::MAX, u32::MAX, u32::MAX);
    for (j, e) in set.iter().enumerate() {
        let dist = hamming(d, e);
        if dist < best.1 {
            best = (j, dist, best.1);
        } else if dist < best.2 {
            best.2 = dist;
        }
    }
    (best.0 != usize::MAX).then_some(best)
}

/// Brute-force matches of the descriptors `a` against `b` with Lowe's ratio test (see the
/// module docs), sorted by `a`. A query whose set `b` has a single descriptor passes the ratio
/// test (there is nothing to confuse it with).
///
/// # Example
/// ```
/// use reefmap::track::orb::{match_descriptors, MatchParams};
/// let a = [[0u64, 0, 0, 0], [u64::MAX, 0, 0, 0]];
/// let b = [[u64::MAX, 1, 0, 0], [1u64, 0, 0, 0]];
/// let m = match_descriptors(&a, &b, &MatchParams::default());
/// assert_eq!(m.len(), 2);
/// assert_eq!((m[0].a, m[0].b, m[0].distance), (0, 1, 1));
/// assert_eq!((m[1].a, m[1].b, m[1].distance), (1, 0, 1));
/// ```
pub fn match_descriptors(
    a: &[Descriptor],
    b: &[Descriptor],
    params: &MatchParams,
) -> Vec<OrbMatch> {
    let forward: Vec<Option<(usize, u32, u32)>> = a.par_iter().map(|d| nearest_two(d, b)).collect();
    let backward: Option<Vec<usize>> = params.mutual.then(|| {
        b.par_iter()
            .map(|d| nearest_two(d, a).map_or(usize::MAX, |n| n.0))
            .collect()
    });
    forward
        .into_iter()
        .enumerate()
        .filter_map(|(i, nn)| {
            let (j, d1, d2) = nn?;
            let distinct = d2 == u32::MAX || (d1 as f32) < params.ratio * d2 as f32;
            let close = params.max_distance.is_none_or(|m| d1 <= m);
            let mutual = backward.as_ref().is_none_or(|back| back[j] == i);
            (distinct && close && mutual).then_some(OrbMatch {
                a: i,
                b: j,
                distance: d1,
            })
        })
        .collect()
}

/// [`match_descriptors`] of two feature sets.
pub fn match_features(a: &[OrbFeature], b: &[OrbFeature], params: &MatchParams) -> Vec<OrbMatch> {
    let da: Vec<Descriptor> = a.iter().map(|f| f.descriptor).collect();
    let db: Vec<Descriptor> = b.iter().map(|f| f.descriptor).collect();
    match_descriptors(&da, &db, params)
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::Luma;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    fn random_image(w: u32, h: u32, seed: u64) -> GrayImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        GrayImage::from_fn(w, h, |_, _| Luma([rng.random_range(0..=255u8)]))
    }

    /// A rendered reef view (the simulator's ideal pair, left image).
    fn reef(w: u32, h: u32, seed: u64) -> GrayImage {
        crate::sim::pair::ideal_pair(w, h, 0.9 * f64::from(w), 0.1, 1.6, seed).left
    }

    /// The obvious FAST-9: for each of the 16 starting pixels, are the next 9 all brighter than
    /// `p + t` or all darker than `p - t`?
    fn fast_reference(img: &GrayImage, t: u8) -> Vec<(u32, u32)> {
        let mut out = Vec::new();
        for y in 3..img.height() - 3 {
            for x in 3..img.width() - 3 {
                let p = i32::from(img.get_pixel(x, y).0[0]);
                let ring: Vec<i32> = CIRCLE
                    .iter()
                    .map(|&(dx, dy)| {
                        i32::from(
                            img.get_pixel((x as i32 + dx) as u32, (y as i32 + dy) as u32)
                                .0[0],
                        )
                    })
                    .collect();
                let t = i32::from(t);
                let corner = (0..16).any(|s| {
                    (0..9).all(|k| ring[(s + k) % 16] > p + t)
                        || (0..9).all(|k| ring[(s + k) % 16] < p - t)
                });
                if corner {
                    out.push((x, y));
                }
            }
        }
        out
    }

    #[test]
    fn fast_equals_the_obvious_definition() {
        // Noise blurred a little, so that arcs of 9 happen often enough to test.
        for seed in 0..4 {
            let noise = random_image(48, 40, seed);
            let img = image::imageops::blur(&noise, 0.8);
            for t in [1u8, 7, 20, 40] {
                let fast = fast_corners(&img, t);
                assert_eq!(fast, fast_reference(&img, t), "seed {seed} t {t}");
                if t == 7 {
                    assert!(fast.len() > 20, "{} corners: a weak test", fast.len());
                }
            }
        }
    }

    /// The score by its definition: over the 16 arcs of 9, the arc's smallest difference to
    /// the centre, brighter or darker, the largest.
    #[test]
    fn fast_score_equals_its_definition() {
        let mut scored = 0;
        for seed in 0..3 {
            let img = image::imageops::blur(&random_image(40, 32, seed), 0.8);
            let (w, px) = (img.width() as usize, img.as_raw());
            let steps = circle_steps(w);
            for y in 3..img.height() as usize - 3 {
                for x in 3..w - 3 {
                    let i = y * w + x;
                    let Some(s) = fast_score(px, i, &steps, 1) else {
                        continue;
                    };
                    let d: Vec<i16> = steps
                        .iter()
                        .map(|&st| i16::from(px[(i as isize + st) as usize]) - i16::from(px[i]))
                        .collect();
                    let slow = (0..16)
                        .map(|a| {
                            let arc: Vec<i16> = (0..9).map(|k| d[(a + k) % 16]).collect();
                            let lo = *arc.iter().min().unwrap();
                            let hi = *arc.iter().max().unwrap();
                            lo.max(-hi)
                        })
                        .max()
                        .unwrap();
                    assert_eq!(s, slow, "({x}, {y})");
                    scored += 1;
                }
            }
        }
        assert!(scored > 100, "{scored} pixels scored: a weak test");
    }

    #[test]
    fn inline_rounding_equals_f32_round() {
        for k in -40_000..=40_000 {
            let x = k as f32 * 0.0125;
            assert_eq!(round_half_away(x), x.round() as isize, "{x}");
            let y = x + 1e-4;
            assert_eq!(round_half_away(y), y.round() as isize, "{y}");
        }
        for x in [
            0.5_f32, -0.5, 1.5, -1.5, 2.4999998, -2.4999998, 0.49999997, 19.5, -19.5,
        ] {
            assert_eq!(round_half_away(x), x.round() as isize, "{x}");
        }
    }

    #[test]
    fn the_circle_is_bresenhams_of_radius_3() {
        for &(dx, dy) in &CIRCLE {
            let r2 = dx * dx + dy * dy;
            assert!((8..=10).contains(&r2), "({dx}, {dy})");
        }
        let mut sorted = CIRCLE.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 16);
    }

    #[test]
    fn hamming_equals_a_bit_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let a: Descriptor = std::array::from_fn(|_| rng.random());
            let b: Descriptor = std::array::from_fn(|_| rng.random());
            let naive = (0..256)
                .filter(|&i| (a[i / 64] >> (i % 64)) & 1 != (b[i / 64] >> (i % 64)) & 1)
                .count() as u32;
            assert_eq!(hamming(&a, &b), naive);
        }
        assert_eq!(hamming(&[u64::MAX; 4], &[0; 4]), 256);
    }

    /// A descriptor with the lowest `k` bits set.
    fn bits(k: u32) -> Descriptor {
        let mut d = [0u64; 4];
        for i in 0..k as usize {
            d[i / 64] |= 1 << (i % 64);
        }
        d
    }

    #[test]
    fn ratio_test_keeps_distinct_and_drops_ambiguous_matches() {
        let query = [bits(0)];
        // Nearest at 10, second at 20: 10 < 0.8 * 20, kept.
        let m = match_descriptors(&query, &[bits(20), bits(10)], &MatchParams::default());
        assert_eq!(
            m,
            vec![OrbMatch {
                a: 0,
                b: 1,
                distance: 10
            }]
        );
        // Nearest at 10, second at 12: 10 >= 0.8 * 12, dropped; kept with a ratio of 0.9.
        let set = [bits(12), bits(10)];
        assert!(match_descriptors(&query, &set, &MatchParams::default()).is_empty());
        let loose = MatchParams {
            ratio: 0.9,
            ..MatchParams::default()
        };
        assert_eq!(match_descriptors(&query, &set, &loose).len(), 1);
        // The boundary is strict: 16 vs 20 is exactly 0.8.
        assert!(
            match_descriptors(&query, &[bits(16), bits(20)], &MatchParams::default()).is_empty()
        );
        // Two equal nearest neighbours: ambiguous, dropped (even at distance 0).
        assert!(match_descriptors(&query, &[bits(0), bits(0)], &MatchParams::default()).is_empty());
        // A set of one passes; an empty set gives nothing.
        assert_eq!(
            match_descriptors(&query, &[bits(100)], &MatchParams::default()).len(),
            1
        );
        assert!(match_descriptors(&query, &[], &MatchParams::default()).is_empty());
        let far = MatchParams {
            max_distance: Some(50),
            ..MatchParams::default()
        };
        assert!(match_descriptors(&query, &[bits(100)], &far).is_empty());
    }

    #[test]
    fn mutual_check_drops_one_sided_matches() {
        // Both queries are nearest to b0; b0 is nearest to a1 only.
        let a = [bits(30), bits(5)];
        let b = [bits(0), bits(100)];
        let one_sided = match_descriptors(&a, &b, &MatchParams::default());
        assert_eq!(one_sided.len(), 2);
        let mutual = MatchParams {
            mutual: true,
            ..MatchParams::default()
        };
        assert_eq!(
            match_descriptors(&a, &b, &mutual),
            vec![OrbMatch {
                a: 1,
                b: 0,
                distance: 5
            }]
        );
    }

    #[test]
    fn the_pattern_is_fixed_and_inside_the_patch() {
        let p = brief_pattern();
        assert_eq!(p.len(), DESCRIPTOR_BITS);
        // Pinned: a change of the pattern makes stored descriptors incomparable.
        assert_eq!(p, brief_pattern());
        let r2 = PATCH_RADIUS * PATCH_RADIUS;
        for t in &p {
            let (u1, v1, u2, v2) = (
                i32::from(t[0]),
                i32::from(t[1]),
                i32::from(t[2]),
                i32::from(t[3]),
            );
            assert!(u1 * u1 + v1 * v1 <= r2 && u2 * u2 + v2 * v2 <= r2);
            assert!((u1, v1) != (u2, v2));
        }
        // G II: the points' spread is about sigma = 6.2 px.
        let var = p
            .iter()
            .map(|t| t.iter().map(|&c| f64::from(c).powi(2)).sum::<f64>())
            .sum::<f64>()
            / (4.0 * p.len() as f64);
        assert!((var.sqrt() - 6.2).abs() < 0.8, "sigma {}", var.sqrt());
    }

    #[test]
    fn level_shares_add_up_and_shrink() {
        let p = OrbParams::default();
        let shares = p.features_per_level();
        assert_eq!(shares.len(), 8);
        assert_eq!(shares.iter().sum::<usize>(), 1000);
        assert!(shares.windows(2).all(|w| w[0] >= w[1]));
        assert_eq!(shares[0], 217);
        let bad = OrbParams {
            scale_factor: 1.0,
            ..OrbParams::default()
        };
        assert!(bad.validate().is_err());
        let bad = OrbParams {
            min_fast_threshold: 30,
            ..OrbParams::default()
        };
        assert!(matches!(
            orb_features(&reef(64, 48, 1), &bad),
            Err(OrbError::BadParameter { .. })
        ));
    }

    #[test]
    fn default_extraction_fills_its_quota_and_spreads_over_the_image() {
        let img = reef(640, 480, 11);
        let f = orb_features(&img, &OrbParams::default()).unwrap();
        assert!(f.len() > 900 && f.len() <= 1000, "{} features", f.len());
        // Every 4x4 block of the image holds some.
        let mut seen = [0usize; 16];
        for a in &f {
            seen[((a.y / 120.0) as usize).min(3) * 4 + ((a.x / 160.0) as usize).min(3)] += 1;
        }
        assert!(seen.iter().all(|&n| n >= 20), "{seen:?}");
        assert!(f.iter().any(|a| a.level == 7));
    }

    #[test]
    fn a_bright_corner_does_not_take_every_feature() {
        // Blurred noise, the left quarter at full contrast, the rest at 30 % (Harris responses
        // a hundred times weaker): ranked by response alone, the left would take everything.
        let texture = crate::stereo::disparity::tests::texture(640, 480, 12);
        let mut img = GrayImage::from_fn(640, 480, |x, y| {
            Luma([texture[(y * 640 + x) as usize].clamp(0.0, 255.0) as u8])
        });
        for p in img.enumerate_pixels_mut() {
            if p.0 >= 160 {
                let v = f32::from(p.2.0[0]);
                p.2.0[0] = (128.0 + (v - 128.0) * 0.3) as u8;
            }
        }
        let f = orb_features(&img, &OrbParams::default()).unwrap();
        let right = f.iter().filter(|a| a.x >= 200.0).count();
        eprintln!("{right} of {} on the faint three quarters", f.len());
        assert!(
            right * 2 > f.len(),
            "{right} of {} on the faint three quarters",
            f.len()
        );
    }

    #[test]
    fn parallel_levels_equal_a_serial_run() {
        let img = reef(400, 300, 13);
        let p = OrbParams::default();
        let serial = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| orb_features(&img, &p).unwrap());
        let parallel = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap()
            .install(|| orb_features(&img, &p).unwrap());
        assert!(!serial.is_empty());
        assert_eq!(serial, parallel);
    }

    /// `rotated(x', y') = img(y', h - 1 - x')`: a feature at `(x, y)` appears at
    /// `(h - 1 - y, x)`, turned by +90° (x right, y down).
    fn rotate90(img: &GrayImage) -> GrayImage {
        let h = img.height();
        GrayImage::from_fn(img.height(), img.width(), |x, y| {
            *img.get_pixel(y, h - 1 - x)
        })
    }

    #[test]
    fn a_90_degree_rotation_turns_angles_and_keeps_descriptors() {
        let img = reef(480, 480, 14);
        let rot = rotate90(&img);
        let p = OrbParams::default();
        let (fa, fb) = (
            orb_features(&img, &p).unwrap(),
            orb_features(&rot, &p).unwrap(),
        );
        let h = img.height() as f32;
        let mut found = 0usize;
        let mut distances = Vec::new();
        let mut angle_errors = Vec::new();
        for a in &fa {
            let (x, y) = (h - 1.0 - a.y, a.x);
            let Some(b) = fb
                .iter()
                .find(|b| b.level == a.level && (b.x - x).abs() < 0.01 && (b.y - y).abs() < 0.01)
            else {
                continue;
            };
            found += 1;
            distances.push(hamming(&a.descriptor, &b.descriptor));
            let turn = (b.angle_rad - a.angle_rad - std::f32::consts::FRAC_PI_2)
                .sin()
                .atan2((b.angle_rad - a.angle_rad - std::f32::consts::FRAC_PI_2).cos());
            angle_errors.push(turn.abs().to_degrees());
            assert!((a.response - b.response).abs() <= 1e-3 * a.response.abs().max(1e-9));
        }
        // The same corners are found (the threshold and distribution cells do not turn with
        // the image, so the choice differs near their edges: 76 % found again here).
        assert!(
            found * 10 > fa.len() * 7,
            "{found} of {} found again",
            fa.len()
        );
        distances.sort_unstable();
        let median = distances[distances.len() / 2];
        let p90 = distances[distances.len() * 9 / 10];
        assert!(
            median <= 2 && p90 <= 12,
            "median {median}, 90th percentile {p90}"
        );
        assert!(
            angle_errors.iter().all(|&e| e < 0.5),
            "largest angle error {:?}",
            angle_errors.iter().cloned().fold(0.0f32, f32::max)
        );
    }

    #[test]
    fn a_shifted_copy_is_matched_to_the_shift() {
        let big = reef(700, 540, 15);
        let (dx, dy) = (23u32, 17u32);
        let a = image::imageops::crop_imm(&big, 0, 0, 640, 480).to_image();
        let b = image::imageops::crop_imm(&big, dx, dy, 640, 480).to_image();
        let p = OrbParams::default();
        let (fa, fb) = (orb_features(&a, &p).unwrap(), orb_features(&b, &p).unwrap());
        let m = match_features(&fa, &fb, &MatchParams::default());
        assert!(m.len() > 400, "{} matches", m.len());
        let err = |k: &OrbMatch| {
            let (p, q) = (&fa[k.a], &fb[k.b]);
            ((q.x + dx as f32 - p.x).powi(2) + (q.y + dy as f32 - p.y).powi(2)).sqrt()
        };
        // A keypoint of level l sits on that level's integer grid, up to half a level pixel
        // (1.2^l / 2 level-0 px) per axis from the corner in each image: a correct match is
        // within sqrt(2) level pixels. Level 0 has no such rounding.
        let correct = m
            .iter()
            .filter(|k| err(k) <= 2f32.sqrt() * p.scale_factor.powi(i32::from(fa[k.a].level)))
            .count();
        let level0: Vec<&OrbMatch> = m.iter().filter(|k| fa[k.a].level == 0).collect();
        let level0_within_1px = level0.iter().filter(|k| err(k) <= 1.0).count();
        let within_1px = m.iter().filter(|k| err(k) <= 1.0).count();
        eprintln!(
            "{} matches: {correct} within the rounding, {within_1px} within 1 px; level 0: \
             {level0_within_1px} of {} within 1 px",
            m.len(),
            level0.len()
        );
        assert!(
            correct * 10 > m.len() * 9,
            "{correct} of {} correct",
            m.len()
        );
        assert!(
            level0_within_1px * 10 > level0.len() * 9,
            "level 0: {level0_within_1px} of {} within 1 px",
            level0.len()
        );
    }
}
