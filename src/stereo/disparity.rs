//! Dense disparity by coarse-to-fine block matching (the AQUASENSOR fast path, after Mulligan,
//! Isler and Daniilidis, "Trinocular stereo: a real-time algorithm and its evaluation", 2002).
//!
//! 1. An image pyramid of 2x2 box averages, `levels` deep.
//! 2. At the coarsest level every disparity of the (scaled) range is searched: the sum of
//!    absolute differences (SAD) over a `(2r+1)²` window, computed for each disparity with a
//!    running box filter (O(1) per pixel per disparity, not per window pixel). The same cost
//!    volume, read diagonally, gives the right-to-left disparities; pixels whose two disparities
//!    disagree by more than `lr_tolerance_px` form the occlusion map. Texture (windowed
//!    horizontal gradient) and uniqueness (best against the best non-adjacent cost) also
//!    invalidate.
//! 3. At each finer level the disparity is doubled and up-sampled to a per-pixel prediction
//!    `p(x, y)` (two of them: the smallest and the largest among the 3x3 parents, so that pixels
//!    at depth edges can take either side); the right image is read at `x - p(x, y) - delta` for the few offsets
//!    `delta` in `-refine_radius..=refine_radius` (a window around the predicted surface, which
//!    follows slanted surfaces), SAD over the window again by box filters, and the best offset
//!    refines the prediction. The occlusion map is carried up with it.
//! 4. Sub-pixel: the equiangular (symmetric V) fit through the costs at the best disparity and
//!    its two neighbours, which unlike a parabola is unbiased for SAD.
//!
//! Conventions as in [`super`]: reference (left) pixel `(x, y)` matches `(x - d, y)`.
//! Every step is integer arithmetic up to the final parabola, so the rayon-parallel rows give
//! the result of a serial run bit for bit.
//!
//! # Speed
//!
//! The finer levels never hold a cost volume: bands of rows stream their candidates' window
//! sums a row at a time (`band_rows`: `(2r+2)` rows of differences and column sums per
//! candidate, cache-resident), and each row's winner is taken as it comes out. A prediction
//! row is cut once into runs of equal disparity, which every offset reads as contiguous slices.
//! On x86-64 the refinement, the prefilter and the full search's winners run in AVX2 builds of
//! the same code where the CPU has AVX2 (detected at run time; a test holds them equal to the
//! portable builds). 640x480 with 64 disparities: see the benchmark `cargo bench --bench
//! stereo` and the figures in the issue notes.

use image::GrayImage;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::DisparityMap;

/// Which matcher computes the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DisparityMode {
    /// Pyramid SAD block matching (this module): fastest.
    #[default]
    Fast,
    /// Census + semi-global matching: most accurate.
    Quality,
}

/// Parameters of the block matcher.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisparityParams {
    pub mode: DisparityMode,
    /// Smallest disparity searched, in full-resolution pixels.
    pub min_disparity: i32,
    /// Number of disparities searched: `min_disparity .. min_disparity + num_disparities`.
    pub num_disparities: u32,
    /// Half width of the SAD window: `(2r+1)²` pixels.
    pub window_radius: u32,
    /// Pyramid levels above full resolution; `None`: until the coarsest range is at most 16.
    pub levels: Option<u32>,
    /// Offsets searched around the up-sampled prediction at each finer level.
    pub refine_radius: u32,
    /// Left-right check tolerance at the coarsest level (coarse pixels).
    pub lr_tolerance_px: f32,
    /// The best cost must be below `(1 - uniqueness)` times the best non-adjacent one (0: off;
    /// on Middlebury even 0.02 drops a tenth of the pixels, most of them right).
    pub uniqueness: f32,
    /// Mean absolute horizontal gradient in the window below which a pixel is untextured
    /// (0: off; the left-right check already rejects most ambiguous windows).
    pub min_texture: f32,
    pub subpixel: bool,
    /// Half width of the local-mean prefilter (`None`: compare raw intensities); at most
    /// [`MAX_WINDOW_RADIUS`].
    pub prefilter_radius: Option<u32>,
    /// The quality matcher's own parameters (its range is taken from `min_disparity` and
    /// `num_disparities` above).
    pub sgm: super::sgm::SgmParams,
}

impl Default for DisparityParams {
    fn default() -> Self {
        Self {
            mode: DisparityMode::Fast,
            min_disparity: 0,
            num_disparities: 64,
            window_radius: 3,
            levels: None,
            refine_radius: 2,
            lr_tolerance_px: 1.0,
            uniqueness: 0.0,
            min_texture: 0.0,
            subpixel: true,
            prefilter_radius: Some(7),
            sgm: super::sgm::SgmParams::default(),
        }
    }
}

/// Errors of disparity computation.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DisparityError {
    #[error("images differ in size: {left_w}x{left_h} and {right_w}x{right_h}")]
    SizeMismatch {
        left_w: u32,
        left_h: u32,
        right_w: u32,
        right_h: u32,
    },
    #[error(
        "image {width}x{height} is too small for a {window}x{window} window at {levels} pyramid levels"
    )]
    TooSmall {
        width: u32,
        height: u32,
        window: u32,
        levels: u32,
    },
    #[error("window_radius {window_radius} is above the largest supported, {max}")]
    WindowTooLarge { window_radius: u32, max: u32 },
    #[error("num_disparities must be at least 1, got {num_disparities}")]
    NoDisparities { num_disparities: u32 },
    #[error("refine_radius {refine_radius} is above the largest supported, {max}")]
    RefineTooLarge { refine_radius: u32, max: u32 },
    #[error("{0}")]
    Quality(String),
    #[error("{0}")]
    Partners(String),
}

/// A gray plane at one pyramid level.
#[derive(Debug, Clone)]
struct Plane {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Plane {
    fn from_image(img: &GrayImage) -> Self {
        Self {
            w: img.width() as usize,
            h: img.height() as usize,
            px: img.as_raw().clone(),
        }
    }

    /// The 2x2 box average (the next pyramid level).
    fn half(&self) -> Self {
        let (w, h) = (self.w / 2, self.h / 2);
        let mut px = vec![0u8; w * h];
        for (y, row) in px.chunks_exact_mut(w.max(1)).enumerate() {
            let (a, b) = (&self.px[2 * y * self.w..], &self.px[(2 * y + 1) * self.w..]);
            for (x, out) in row.iter_mut().enumerate() {
                let s = u16::from(a[2 * x])
                    + u16::from(a[2 * x + 1])
                    + u16::from(b[2 * x])
                    + u16::from(b[2 * x + 1]);
                *out = ((s + 2) / 4) as u8;
            }
        }
        Self { w, h, px }
    }
}

/// Every plane of every pyramid as the local-contrast image the costs compare:
/// `128 + I - mean_(2r+1)²(I)`, clamped. Subtracting the local mean removes the brightness and
/// gain differences between cameras (underwater housings, vignetting, auto-exposure) that plain
/// SAD would pay for, as OpenCV StereoBM's prefilter does. The bands of all the planes run in
/// one parallel call.
fn prefilter_all(pyramids: Vec<Vec<Plane>>, r: usize) -> Vec<Vec<Plane>> {
    let mut out: Vec<Vec<Plane>> = pyramids
        .iter()
        .map(|levels| {
            levels
                .iter()
                .map(|p| Plane {
                    w: p.w,
                    h: p.h,
                    px: vec![0; p.w * p.h],
                })
                .collect()
        })
        .collect();
    let mut tasks = Vec::new();
    for (src_levels, dst_levels) in pyramids.iter().zip(out.iter_mut()) {
        for (plane, dst) in src_levels.iter().zip(dst_levels.iter_mut()) {
            let chunks = dst.px.chunks_mut((BAND_ROWS * plane.w).max(1));
            for (dst, (y0, y1)) in chunks.zip(bands(plane.h)) {
                tasks.push((plane, dst, y0, y1));
            }
        }
    }
    tasks
        .into_par_iter()
        .for_each(|(plane, dst, y0, y1)| Prefilter { plane, r, dst, y0 }.run_dispatch(y1));
    out
}

/// Rounded division `(s + n / 2) / n` of window sums (`s + n / 2 < 2^16`, `n >= 2`) by a
/// multiply and a shift: `m = floor(2^32 / n) + 1` overshoots `1 / n` by at most `2^-32`, so
/// the product overshoots the quotient by less than `2^-16`, while the quotient's fraction is at
/// most `1 - 1 / n`: the floor is exact for `n <= 2^16`.
#[derive(Clone, Copy)]
struct RoundingDivisor {
    n: u32,
    m: u32,
}

impl RoundingDivisor {
    fn new(n: u32) -> Self {
        let n = n.max(2);
        Self {
            n,
            m: ((1u64 << 32) / u64::from(n) + 1) as u32,
        }
    }

    #[inline(always)]
    fn div(self, s: u16) -> u32 {
        ((u64::from(u32::from(s) + self.n / 2) * u64::from(self.m)) >> 32) as u32
    }
}

/// One band of [`prefilter_all`]: the window sums of the raw intensities stream in, the
/// local-contrast rows go out.
struct Prefilter<'a, 'b> {
    plane: &'a Plane,
    r: usize,
    dst: &'b mut [u8],
    y0: usize,
}

/// A plane's own intensities, for their window sums.
impl RowCosts for Plane {
    #[inline(always)]
    fn row(&self, y: usize, out: &mut [u16]) {
        for (o, &v) in out.iter_mut().zip(&self.px[y * self.w..(y + 1) * self.w]) {
            *o = u16::from(v);
        }
    }
}

impl RowSink for Prefilter<'_, '_> {
    #[inline(always)]
    fn take(&mut self, y: usize, sums: &[u16]) {
        let (w, h, r) = (self.plane.w, self.plane.h, self.r);
        let ny = (y + r).min(h - 1) + 1 - y.saturating_sub(r);
        let src = &self.plane.px[y * w..(y + 1) * w];
        let out = &mut self.dst[(y - self.y0) * w..(y - self.y0 + 1) * w];
        let contrast = |v: u8, mean: u32| (128 + i32::from(v) - mean as i32).clamp(0, 255) as u8;
        // The interior's windows all hold (2r+1) ny pixels: one reciprocal, vectorised.
        if r == 0 {
            for ((o, &v), &s) in out.iter_mut().zip(src).zip(sums) {
                *o = contrast(v, u32::from(s));
            }
            return;
        }
        let interior = r.min(w)..w.saturating_sub(r).max(r.min(w));
        let full = RoundingDivisor::new(((2 * r + 1) * ny) as u32);
        for ((o, &v), &s) in out[interior.clone()]
            .iter_mut()
            .zip(&src[interior.clone()])
            .zip(&sums[interior.clone()])
        {
            *o = contrast(v, full.div(s));
        }
        for x in (0..interior.start).chain(interior.end..w) {
            let nx = (x + r).min(w - 1) + 1 - x.saturating_sub(r);
            let n = (nx * ny) as u32;
            out[x] = contrast(src[x], (u32::from(sums[x]) + n / 2) / n);
        }
    }
}

/// Whether the kernels may run their AVX2 builds: the CPU has AVX2 (and, in tests, the portable
/// builds are not being compared against them).
#[cfg(target_arch = "x86_64")]
#[inline]
fn use_avx2() -> bool {
    #[cfg(test)]
    if tests::PORTABLE_ONLY.load(std::sync::atomic::Ordering::Relaxed) {
        return false;
    }
    std::arch::is_x86_feature_detected!("avx2")
}

impl Prefilter<'_, '_> {
    /// Rows `y0..y1`, compiled for AVX2 where the CPU has it.
    fn run_dispatch(&mut self, y1: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            if use_avx2() {
                // SAFETY: `run_avx2` needs only AVX2, detected just above.
                unsafe { self.run_avx2(y1) };
                return;
            }
        }
        self.run(y1);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&mut self, y1: usize) {
        self.run(y1);
    }

    #[inline(always)]
    fn run(&mut self, y1: usize) {
        let plane = self.plane;
        band_rows(plane.w, plane.h, self.r, self.y0, y1, 1, plane, self);
    }
}

/// Largest window half width: keeps window sums of 8-bit differences inside `u16`.
pub const MAX_WINDOW_RADIUS: u32 = 7;

/// Rows per parallel band.
const BAND_ROWS: usize = 32;

/// The largest refinement radius: candidate indices are kept as `u16`.
const MAX_REFINE_RADIUS: u32 = 1000;

/// Writes image row `y`'s per-pixel costs of every candidate, `[c][x]`.
trait RowCosts {
    fn row(&self, y: usize, out: &mut [u16]);
}

impl<F: Fn(usize, &mut [u16])> RowCosts for F {
    #[inline(always)]
    fn row(&self, y: usize, out: &mut [u16]) {
        self(y, out)
    }
}

/// Receives row `y`'s window sums of every candidate, `[c][x]`.
trait RowSink {
    fn take(&mut self, y: usize, sums: &[u16]);
}

impl<F: FnMut(usize, &[u16])> RowSink for F {
    #[inline(always)]
    fn take(&mut self, y: usize, sums: &[u16]) {
        self(y, sums)
    }
}

/// Window sums over `(2r+1)²` for rows `y0..y1` of a `w x h` image and `n` candidates, streamed
/// a row at a time (the window clipped at the image borders, the same for every candidate of a
/// pixel, so costs stay comparable). `diff(y, rows)` writes image row `y`'s per-pixel costs of
/// every candidate, `[c][x]`; `emit(y, sums)` receives row `y`'s window sums, `[c][x]`. Running
/// sums down the columns and along the rows make it O(1) per pixel and candidate, and only the
/// window's rows are kept (`(2r+2) n w` values, cache-resident). Sums fit `u16`: at most
/// `(2r+1)² * 255` with `r <= MAX_WINDOW_RADIUS`.
/// The per-row hooks are traits rather than closures so that a caller compiled for wider
/// vectors ([`RefineBand::run_dispatch`]) inlines them all: a closure keeps its own, baseline
/// code.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn band_rows(
    w: usize,
    h: usize,
    r: usize,
    y0: usize,
    y1: usize,
    n: usize,
    diff: &impl RowCosts,
    emit: &mut impl RowSink,
) {
    let win = 2 * r + 1;
    let nw = n * w;
    // The window's rows of differences, row `y` in slot `y % win`, and their column sums.
    let mut ring = vec![0u16; win * nw];
    let mut col = vec![0u16; nw];
    let mut sums = vec![0u16; nw];
    for y in y0.saturating_sub(r)..=(y0 + r).min(h - 1) {
        let slot = &mut ring[(y % win) * nw..(y % win + 1) * nw];
        diff.row(y, slot);
        for (a, &b) in col.iter_mut().zip(slot.iter()) {
            *a += b;
        }
    }
    for y in y0..y1 {
        for (dst, col) in sums.chunks_exact_mut(w).zip(col.chunks_exact(w)) {
            // Interior: the 2r+1 shifted column sums added in registers (vectorised);
            // borders: clipped windows.
            if w > 2 * r {
                row_window_sums(col, &mut dst[r..w - r], r);
            }
            for x in (0..r.min(w)).chain(w.saturating_sub(r).max(r.min(w))..w) {
                dst[x] = col[x.saturating_sub(r)..=(x + r).min(w - 1)].iter().sum();
            }
        }
        emit.take(y, &sums);
        // Slide down: row y - r leaves the window, row y + r + 1 enters (the same slot).
        let k = (y + r + 1) % win;
        let slot = &mut ring[k * nw..(k + 1) * nw];
        if y >= r {
            for (a, &b) in col.iter_mut().zip(slot.iter()) {
                *a -= b;
            }
        }
        if y + r + 1 < h {
            diff.row(y + r + 1, slot);
            for (a, &b) in col.iter_mut().zip(slot.iter()) {
                *a += b;
            }
        }
    }
}

/// `out[i] = col[i] + ... + col[i + 2r]` for the `col.len() - 2r` interior pixels, a loop for
/// each radius so that the window's additions unroll.
#[inline(always)]
fn row_window_sums(col: &[u16], out: &mut [u16], r: usize) {
    #[inline(always)]
    fn sums<const R: usize>(col: &[u16], out: &mut [u16]) {
        for (i, o) in out.iter_mut().enumerate() {
            let window = &col[i..i + 2 * R + 1];
            let mut s = window[0];
            for &v in &window[1..] {
                s += v;
            }
            *o = s;
        }
    }
    match r {
        0 => out.copy_from_slice(&col[..out.len()]),
        1 => sums::<1>(col, out),
        2 => sums::<2>(col, out),
        3 => sums::<3>(col, out),
        4 => sums::<4>(col, out),
        5 => sums::<5>(col, out),
        6 => sums::<6>(col, out),
        7 => sums::<7>(col, out),
        _ => {
            for (i, o) in out.iter_mut().enumerate() {
                *o = col[i..=i + 2 * r].iter().sum();
            }
        }
    }
}

/// [`band_rows`] collected: returns `[c][y - y0][x]`.
fn band_costs(
    w: usize,
    h: usize,
    r: usize,
    y0: usize,
    y1: usize,
    n: usize,
    diff: &impl RowCosts,
) -> Vec<u16> {
    let rows = y1 - y0;
    let mut out = vec![0u16; n * rows * w];
    let mut copy = |y: usize, sums: &[u16]| {
        for (c, s) in sums.chunks_exact(w).enumerate() {
            out[(c * rows + y - y0) * w..(c * rows + y - y0 + 1) * w].copy_from_slice(s);
        }
    };
    band_rows(w, h, r, y0, y1, n, diff, &mut copy);
    out
}

/// The bands `(y0, y1)` covering `h` rows.
fn bands(h: usize) -> Vec<(usize, usize)> {
    (0..h.div_ceil(BAND_ROWS))
        .map(|b| (b * BAND_ROWS, ((b + 1) * BAND_ROWS).min(h)))
        .collect()
}

/// Pixels `start..end` of a row, all read at disparity `shift`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Run {
    start: usize,
    end: usize,
    shift: i32,
}

/// A row of per-pixel disparities as runs of equal values.
fn runs_of(p: &[i32]) -> Vec<Run> {
    let mut runs = Vec::new();
    let mut start = 0;
    for x in 1..=p.len() {
        if x == p.len() || p[x] != p[start] {
            runs.push(Run {
                start,
                end: x,
                shift: p[start],
            });
            start = x;
        }
    }
    runs
}

/// The candidates of one row: every hypothesis (the row cut into runs of equal disparity)
/// read at each offset `first + k`, `k < count`; candidate `h * count + k`.
#[derive(Clone, Copy)]
struct Candidates<'a> {
    hypotheses: &'a [&'a [Run]],
    first: i32,
    count: usize,
}

impl Candidates<'_> {
    fn len(&self) -> usize {
        self.hypotheses.len() * self.count
    }
}

/// `out[i] += min(|a[i] - b[i]|, truncate)`: contiguous slices, vectorised.
#[inline(always)]
fn add_abs_diff(out: &mut [u16], a: &[u8], b: &[u8], truncate: u16) {
    for ((o, &p), &q) in out.iter_mut().zip(a).zip(b) {
        *o += u16::from(p.abs_diff(q)).min(truncate);
    }
}

/// Sum over the partners of the absolute differences of row `y` of the reference against each
/// partner read at each candidate's disparity times the partner's ratio, along its epipolar
/// direction (linear interpolation for fractional positions). `out` is `[candidate][x]`.
/// Integer ratios read each run as contiguous slices (the predictions of the finer levels come
/// in runs of at least 2 pixels).
#[inline(always)]
fn diff_row(
    reference: &Plane,
    partners: &[PartnerPlane],
    y: usize,
    out: &mut [u16],
    candidates: Candidates,
) {
    let (w, h) = (reference.w, reference.h);
    let l = &reference.px[y * w..(y + 1) * w];
    let (truncate, outside) = cost_limits(partners.len());
    debug_assert_eq!(out.len(), candidates.len() * w);
    let Candidates {
        hypotheses,
        first,
        count,
    } = candidates;
    out.fill(0);
    for p in partners {
        let px = &p.plane.px;
        for (hyp, runs) in hypotheses.iter().enumerate() {
            for &Run { start, end, shift } in runs.iter() {
                for k in 0..count {
                    let s = shift + first + k as i32;
                    let o = &mut out[(hyp * count + k) * w..(hyp * count + k + 1) * w];
                    match (p.along, p.ratio == 1.0) {
                        (Along::X, true) => {
                            // x - s inside the row: x in [s, w + s).
                            let lo = (start as i64).max(i64::from(s)).min(end as i64) as usize;
                            let hi =
                                (end as i64).min(w as i64 + i64::from(s)).max(lo as i64) as usize;
                            let (before, rest) = o[start..end].split_at_mut(lo - start);
                            for o in before.iter_mut().chain(rest[hi - lo..].iter_mut()) {
                                *o += outside;
                            }
                            if hi > lo {
                                let r0 = (lo as i64 - i64::from(s)) as usize;
                                let row = &px[y * w + r0..y * w + r0 + (hi - lo)];
                                add_abs_diff(&mut o[lo..hi], &l[lo..hi], row, truncate);
                            }
                        }
                        (Along::Y, true) => {
                            let yr = y as i64 - i64::from(s);
                            if yr >= 0 && (yr as usize) < h {
                                let row = &px[yr as usize * w..(yr as usize + 1) * w];
                                add_abs_diff(
                                    &mut o[start..end],
                                    &l[start..end],
                                    &row[start..end],
                                    truncate,
                                );
                            } else {
                                for o in &mut o[start..end] {
                                    *o += outside;
                                }
                            }
                        }
                        (_, false) => {
                            add_fractional(reference, p, y, o, start..end, s, truncate, outside)
                        }
                    }
                }
            }
        }
    }
}

/// The fractional-ratio part of [`diff_row`]: pixels `xs` of row `y` against partner `p` read
/// at disparity `shift` times its ratio, linearly interpolated along its direction.
#[allow(clippy::too_many_arguments)]
fn add_fractional(
    reference: &Plane,
    p: &PartnerPlane,
    y: usize,
    out: &mut [u16],
    xs: std::ops::Range<usize>,
    shift: i32,
    truncate: u16,
    outside: u16,
) {
    let (w, h) = (reference.w, reference.h);
    let l = &reference.px[y * w..(y + 1) * w];
    let px = &p.plane.px;
    let t = shift as f32 * p.ratio;
    for x in xs {
        let (pos, limit) = match p.along {
            Along::X => (x as f32 - t, w),
            Along::Y => (y as f32 - t, h),
        };
        let i0 = pos.floor();
        // In floats: a huge ratio puts `pos` beyond any usize (and `i0 + 1` must not overflow).
        if !(i0 >= 0.0 && i0 + 1.0 < limit as f32) {
            out[x] += outside;
            continue;
        }
        let (i0, f) = (i0 as usize, pos - i0);
        let (a, b) = match p.along {
            Along::X => (px[y * w + i0], px[y * w + i0 + 1]),
            Along::Y => (px[i0 * w + x], px[(i0 + 1) * w + x]),
        };
        let v = f32::from(a) + f * (f32::from(b) - f32::from(a));
        out[x] += ((f32::from(l[x]) - v).abs().round() as u16).min(truncate);
    }
}

/// With several partners, the largest absolute difference one pair's pixel contributes
/// (truncated AD): where one partner sees something else (marine snow, a fish, an occlusion)
/// that pair costs no more than this, so the other pairs' evidence still decides. A single
/// pair is not truncated: clipping flattens the cost around its minimum and biases the
/// sub-pixel fit (0.1 px on a strongly textured plane).
const TRUNCATE_MULTI: u16 = 24;

/// Cost of a pixel whose match falls outside the other image.
const OUT_OF_IMAGE: u16 = 64;

/// With several partners, the cost of a pixel whose match falls outside one partner's image:
/// a quarter of the truncation, about what a right match costs, so that a pair which cannot
/// see the point neither votes for nor against a disparity, and the pairs that see it decide
/// (as the quality mode does). The full truncation made the strips one partner does not see
/// prefer the disparities that keep the match inside, which are wrong there: bad-1 over whole
/// frames of the default dive 26.6 % fused against 21.8 % for the pair; with a quarter,
/// 20.5 %.
const OUTSIDE_MULTI: u16 = TRUNCATE_MULTI / 4;

/// The truncation of each pair's absolute difference and the cost of a match outside a
/// partner's image, for `partners` partners.
fn cost_limits(partners: usize) -> (u16, u16) {
    if partners > 1 {
        (TRUNCATE_MULTI, OUTSIDE_MULTI)
    } else {
        (u16::MAX, OUT_OF_IMAGE)
    }
}

/// The window costs of every disparity `d_min..d_min + n_d` over the whole image, `[k][y][x]`.
fn cost_volume(
    left: &Plane,
    partners: &[PartnerPlane],
    d_min: i32,
    n_d: usize,
    r: usize,
) -> Vec<u16> {
    let (w, h) = (left.w, left.h);
    let whole = [Run {
        start: 0,
        end: w,
        shift: d_min,
    }];
    let candidates = Candidates {
        hypotheses: &[&whole],
        first: 0,
        count: n_d,
    };
    let diff = |y: usize, out: &mut [u16]| diff_row(left, partners, y, out, candidates);
    let parts: Vec<Vec<u16>> = bands(h)
        .into_par_iter()
        .map(|(y0, y1)| band_costs(w, h, r, y0, y1, n_d, &diff))
        .collect();
    let mut volume = vec![0u16; n_d * w * h];
    for ((y0, y1), part) in bands(h).into_iter().zip(&parts) {
        let rows = y1 - y0;
        for k in 0..n_d {
            volume[(k * h + y0) * w..(k * h + y1) * w]
                .copy_from_slice(&part[k * rows * w..(k + 1) * rows * w]);
        }
    }
    volume
}

/// Coarsest level: full search, with left-right check, texture and uniqueness.
fn full_search(
    left: &Plane,
    partners: &[PartnerPlane],
    d_min: i32,
    n_d: usize,
    params: &DisparityParams,
) -> Vec<f32> {
    let (w, h) = (left.w, left.h);
    let r = params.window_radius as usize;
    // The whole (small) volume, [k][y][x]: the right-to-left search reads it diagonally.
    let volume = cost_volume(left, partners, d_min, n_d, r);
    // Off by default: no texture map, no second-best search.
    let texture = (params.min_texture > 0.0).then(|| texture_map(left, r));
    let window_px = ((2 * r + 1) * (2 * r + 1)) as f32;
    let cost = |k: usize, i: usize| volume[k * w * h + i];
    // Reverse winners, from the first partner alone: its pixel q matches reference pixel
    // q + d along the pair's direction. With one partner its volume is the one above.
    let first_volume;
    let first: &[u16] = if partners.len() == 1 {
        &volume
    } else {
        first_volume = cost_volume(left, &partners[..1], d_min, n_d, r);
        &first_volume
    };
    let along = partners[0].along;
    // Per pixel, the key `cost << 16 | k` of its first minimum over the disparities (lowest k
    // among equal costs), for the reference image from the volume and for the first partner's
    // image from its volume read diagonally (its pixel q matches reference pixel q + d along
    // the pair's direction), a row at a time.
    let mut forward = vec![u32::MAX; w * h];
    let mut reverse = vec![u32::MAX; w * h];
    let winners = Winners {
        volume: &volume,
        first,
        w,
        h,
        d_min,
        n_d,
        along,
    };
    forward
        .par_chunks_mut(w)
        .zip(reverse.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (f, r))| winners.row_dispatch(y, f, r));
    let step = |x: usize, y: usize, d: i32| -> Option<usize> {
        let (xx, yy) = match along {
            Along::X => (x as i32 + d, y as i32),
            Along::Y => (x as i32, y as i32 + d),
        };
        (xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h)
            .then(|| yy as usize * w + xx as usize)
    };
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let (c_best, k) = ((forward[i] >> 16) as u16, (forward[i] & 0xffff) as usize);
            if params.uniqueness > 0.0 {
                let second = (0..n_d)
                    .filter(|&j| j + 1 < k || j > k + 1)
                    .map(|j| cost(j, i))
                    .min()
                    .unwrap_or(u16::MAX);
                if (c_best as f32) > (1.0 - params.uniqueness) * second as f32 {
                    return f32::INFINITY;
                }
            }
            if texture
                .as_ref()
                .is_some_and(|t| t[i] < params.min_texture * window_px)
            {
                return f32::INFINITY;
            }
            let d = d_min + k as i32;
            let Some(q) = step(x, y, -d) else {
                return f32::INFINITY;
            };
            // No disparity of the partner's pixel stays inside the reference image: no match.
            let back = (reverse[q] != u32::MAX).then_some((reverse[q] & 0xffff) as i32);
            let Some(back) = back else {
                return f32::INFINITY;
            };
            if ((back - k as i32).abs() as f32) > params.lr_tolerance_px {
                return f32::INFINITY;
            }
            let sub = if params.subpixel && k > 0 && k + 1 < n_d {
                equiangular(cost(k - 1, i), c_best, cost(k + 1, i))
            } else {
                0.0
            };
            d as f32 + sub
        })
        .collect()
}

/// The winners of the full search (see [`full_search`]): volumes `[k][y][x]`.
struct Winners<'a> {
    volume: &'a [u16],
    first: &'a [u16],
    w: usize,
    h: usize,
    d_min: i32,
    n_d: usize,
    along: Along,
}

impl Winners<'_> {
    /// [`Self::row`], compiled for AVX2 where the CPU has it.
    fn row_dispatch(&self, y: usize, forward: &mut [u32], reverse: &mut [u32]) {
        #[cfg(target_arch = "x86_64")]
        {
            if use_avx2() {
                // SAFETY: `row_avx2` needs only AVX2, detected just above.
                unsafe { self.row_avx2(y, forward, reverse) };
                return;
            }
        }
        self.row(y, forward, reverse);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn row_avx2(&self, y: usize, forward: &mut [u32], reverse: &mut [u32]) {
        self.row(y, forward, reverse);
    }

    /// Row `y`'s minimum keys `cost << 16 | k` over the disparities (`u32::MAX`: none).
    #[inline(always)]
    fn row(&self, y: usize, forward: &mut [u32], reverse: &mut [u32]) {
        let (w, h) = (self.w, self.h);
        let key = |c: u16, k: usize| u32::from(c) << 16 | k as u32;
        for k in 0..self.n_d {
            let plane = k * w * h;
            let row = &self.volume[plane + y * w..plane + (y + 1) * w];
            for (b, &c) in forward.iter_mut().zip(row) {
                *b = (*b).min(key(c, k));
            }
            let d = self.d_min + k as i32;
            match self.along {
                Along::X => {
                    // Partner pixel x matches reference pixel x + d: inside for x in [-d, w - d).
                    let lo = (-i64::from(d)).clamp(0, w as i64) as usize;
                    let hi = (w as i64 - i64::from(d)).clamp(lo as i64, w as i64) as usize;
                    if hi > lo {
                        let src = (plane + y * w) as i64 + lo as i64 + i64::from(d);
                        let shifted = &self.first[src as usize..src as usize + (hi - lo)];
                        for (b, &c) in reverse[lo..hi].iter_mut().zip(shifted) {
                            *b = (*b).min(key(c, k));
                        }
                    }
                }
                Along::Y => {
                    let yy = y as i64 + i64::from(d);
                    if yy >= 0 && (yy as usize) < h {
                        let src = plane + yy as usize * w;
                        for (b, &c) in reverse.iter_mut().zip(&self.first[src..src + w]) {
                            *b = (*b).min(key(c, k));
                        }
                    }
                }
            }
        }
    }
}

/// Windowed sum of absolute horizontal gradients of the reference image.
fn texture_map(img: &Plane, r: usize) -> Vec<f32> {
    let (w, h) = (img.w, img.h);
    let grad = |y: usize, out: &mut [u16]| {
        let row = &img.px[y * w..(y + 1) * w];
        for (x, o) in out.iter_mut().enumerate() {
            *o = u16::from(row[x.saturating_sub(1)].abs_diff(row[(x + 1).min(w - 1)])) / 2;
        }
    };
    bands(h)
        .into_par_iter()
        .flat_map_iter(|(y0, y1)| {
            band_costs(w, h, r, y0, y1, 1, &grad)
                .into_iter()
                .map(|v| v as f32)
        })
        .collect()
}

/// The disparity of the level above, with its size.
struct Level<'a> {
    disparity: &'a [f32],
    width: usize,
    height: usize,
}

/// Finer level: refine a prediction from the level above.
fn refine(
    left: &Plane,
    partners: &[PartnerPlane],
    coarse: &Level<'_>,
    range: (i32, i32),
    params: &DisparityParams,
) -> Vec<f32> {
    let (coarse, cw, ch) = (coarse.disparity, coarse.width, coarse.height);
    let d_lo = range.0;
    let (w, h) = (left.w, left.h);
    // Prediction: twice the coarse disparity at the parent pixel; invalid parents take the
    // nearest valid disparity on their row for the search, and stay invalid.
    // Two hypotheses per pixel: the smallest and the largest doubled disparity among the 3x3
    // parents, so that a pixel next to a depth edge can take either side's surface (a single
    // parent would drag the background's disparity over the foreground's edge, or back).
    // Kept at the coarse level: child `(x, y)` reads parent `(x / 2, y / 2)` (clamped). The
    // 3x3 minimum and maximum are separable, and rounding the doubled disparity first commutes
    // with both. Two passes over the coarse rows: along the rows, then down the columns with
    // each row's runs at full resolution.
    let (mut lo_h, mut hi_h) = (vec![0i32; cw * ch], vec![0i32; cw * ch]);
    lo_h.par_chunks_mut(cw)
        .zip(hi_h.par_chunks_mut(cw))
        .zip(coarse.par_chunks(cw))
        .for_each(|((lo, hi), row)| {
            let mut filled = row.to_vec();
            fill_row(&mut filled);
            let doubled = |d: f32, invalid: i32| {
                if d.is_finite() {
                    (2.0 * d).round() as i32
                } else {
                    invalid
                }
            };
            let lo_d: Vec<i32> = filled.iter().map(|&d| doubled(d, i32::MAX)).collect();
            let hi_d: Vec<i32> = filled.iter().map(|&d| doubled(d, i32::MIN)).collect();
            along_row3(&lo_d, lo, i32::min);
            along_row3(&hi_d, hi, i32::max);
        });
    let (mut coarse_lo, mut coarse_hi) = (vec![0i32; cw * ch], vec![0i32; cw * ch]);
    let mut runs: [Vec<Vec<Run>>; 2] = [vec![Vec::new(); ch], vec![Vec::new(); ch]];
    let [runs_lo, runs_hi] = &mut runs;
    coarse_lo
        .par_chunks_mut(cw)
        .zip(coarse_hi.par_chunks_mut(cw))
        .zip(runs_lo.par_iter_mut().zip(runs_hi.par_iter_mut()))
        .enumerate()
        .for_each(|(py, ((lo, hi), (run_lo, run_hi)))| {
            down_column3(three_rows(&lo_h, cw, ch, py), lo, i32::min);
            down_column3(three_rows(&hi_h, cw, ch, py), hi, i32::max);
            // No valid parent in the 3x3: the bottom of the range, for both.
            for (l, h) in lo.iter_mut().zip(hi.iter_mut()) {
                if *l == i32::MAX {
                    (*l, *h) = (d_lo, d_lo);
                }
            }
            *run_lo = child_runs(lo, w);
            *run_hi = child_runs(hi, w);
        });
    let hypotheses = [coarse_lo, coarse_hi];
    let band = RefineBand {
        left,
        partners,
        coarse: Level {
            disparity: coarse,
            width: cw,
            height: ch,
        },
        hypotheses: &hypotheses,
        runs: &runs,
        range,
        params,
    };
    let mut out = vec![f32::INFINITY; w * h];
    out.par_chunks_mut(BAND_ROWS * w)
        .zip(bands(h))
        .for_each(|(dst, (y0, y1))| band.run_dispatch(dst, y0, y1));
    out
}

/// The runs of a full-resolution row `w` wide whose pixel `x` reads `parents[min(x / 2, len - 1)]`.
fn child_runs(parents: &[i32], w: usize) -> Vec<Run> {
    let mut runs = runs_of(parents);
    for run in &mut runs {
        run.start = (2 * run.start).min(w);
        run.end = (2 * run.end).min(w);
    }
    if let Some(last) = runs.last_mut() {
        last.end = w;
    }
    runs.retain(|run| run.start < run.end);
    runs
}

/// `out[x] = f(src[x - 1], src[x], src[x + 1])`, clipped at the ends.
fn along_row3(src: &[i32], out: &mut [i32], f: impl Fn(i32, i32) -> i32) {
    let n = src.len();
    for x in 0..n {
        let mut m = src[x];
        if x > 0 {
            m = f(m, src[x - 1]);
        }
        if x + 1 < n {
            m = f(m, src[x + 1]);
        }
        out[x] = m;
    }
}

/// Row `y` of a `w x h` image and the rows above and below it where they exist.
type ThreeRows<'a> = (Option<&'a [i32]>, &'a [i32], Option<&'a [i32]>);

fn three_rows(v: &[i32], w: usize, h: usize, y: usize) -> ThreeRows<'_> {
    let row = |y: usize| &v[y * w..(y + 1) * w];
    (
        y.checked_sub(1).map(row),
        row(y),
        (y + 1 < h).then(|| row(y + 1)),
    )
}

/// `out = f(above, row, below)` element-wise, for the rows that exist.
fn down_column3((above, row, below): ThreeRows<'_>, out: &mut [i32], f: impl Fn(i32, i32) -> i32) {
    out.copy_from_slice(row);
    for other in [above, below].into_iter().flatten() {
        for (o, &a) in out.iter_mut().zip(other) {
            *o = f(*o, a);
        }
    }
}

/// `f` over each pixel's 3x3 neighbourhood (clipped at the borders) of a `w x h` image, as
/// [`refine`] composes it: along the rows, then down the columns.
#[cfg(test)]
fn min_max3(v: &[i32], w: usize, h: usize, f: impl Fn(i32, i32) -> i32 + Copy) -> Vec<i32> {
    let mut rows = vec![0; v.len()];
    for (out, src) in rows.chunks_exact_mut(w).zip(v.chunks_exact(w)) {
        along_row3(src, out, f);
    }
    let mut out = vec![0; v.len()];
    for y in 0..h {
        down_column3(three_rows(&rows, w, h, y), &mut out[y * w..(y + 1) * w], f);
    }
    out
}

/// One band's refinement: everything [`refine`] prepared.
struct RefineBand<'a> {
    left: &'a Plane,
    partners: &'a [PartnerPlane],
    coarse: Level<'a>,
    /// The two hypotheses at the coarse level, and their runs at full resolution.
    hypotheses: &'a [Vec<i32>; 2],
    runs: &'a [Vec<Vec<Run>>; 2],
    range: (i32, i32),
    params: &'a DisparityParams,
}

impl RowCosts for RefineBand<'_> {
    #[inline(always)]
    fn row(&self, y: usize, out: &mut [u16]) {
        let rr = self.params.refine_radius as i32;
        let parent = (y / 2).min(self.coarse.height - 1);
        let hypotheses = [&self.runs[0][parent][..], &self.runs[1][parent][..]];
        let candidates = Candidates {
            hypotheses: &hypotheses,
            first: -rr,
            count: (2 * rr + 1) as usize,
        };
        diff_row(self.left, self.partners, y, out, candidates);
    }
}

impl RefineBand<'_> {
    /// [`Self::run`], compiled for AVX2 where the CPU has it (the same code: wider vectors).
    fn run_dispatch(&self, dst: &mut [f32], y0: usize, y1: usize) {
        #[cfg(target_arch = "x86_64")]
        {
            if use_avx2() {
                // SAFETY: `run_avx2` needs only AVX2, detected just above.
                unsafe { self.run_avx2(dst, y0, y1) };
                return;
            }
        }
        self.run(dst, y0, y1);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn run_avx2(&self, dst: &mut [f32], y0: usize, y1: usize) {
        self.run(dst, y0, y1);
    }

    /// Rows `y0..y1` into `dst`: the candidates' window costs a row at a time, the first
    /// minimum over them, its sub-pixel offset.
    #[inline(always)]
    fn run(&self, dst: &mut [f32], y0: usize, y1: usize) {
        let (w, h) = (self.left.w, self.left.h);
        let n_c = 2 * (2 * self.params.refine_radius as usize + 1);
        let mut sink = RefineSink {
            band: self,
            dst,
            y0,
            best: vec![u32::MAX; w],
        };
        let r = self.params.window_radius as usize;
        band_rows(w, h, r, y0, y1, n_c, self, &mut sink);
    }
}

/// The winners of a band's rows, written as they stream out of [`band_rows`].
struct RefineSink<'a, 'b> {
    band: &'a RefineBand<'a>,
    dst: &'b mut [f32],
    y0: usize,
    /// Per pixel of the current row: the best cost so far and its candidate.
    best: Vec<u32>,
}

impl RowSink for RefineSink<'_, '_> {
    #[inline(always)]
    fn take(&mut self, y: usize, costs: &[u16]) {
        let band = self.band;
        let params = band.params;
        let (coarse, cw, ch) = (band.coarse.disparity, band.coarse.width, band.coarse.height);
        let (d_lo, d_hi) = band.range;
        let along = band.partners[0].along;
        let w = band.left.w;
        let rr = params.refine_radius as i32;
        let n_o = (2 * rr + 1) as usize;
        // The first minimum over the candidates, a whole row at a time: the minimum of
        // `cost << 16 | candidate` (the lowest candidate among equal costs), vectorised.
        self.best.fill(u32::MAX);
        for (c, plane) in costs.chunks_exact(w).enumerate() {
            for (b, &v) in self.best.iter_mut().zip(plane) {
                *b = (*b).min(u32::from(v) << 16 | c as u32);
            }
        }
        let py = (y / 2).min(ch - 1);
        let crow = &coarse[py * cw..(py + 1) * cw];
        let hyps = [
            &band.hypotheses[0][py * cw..(py + 1) * cw],
            &band.hypotheses[1][py * cw..(py + 1) * cw],
        ];
        let dst = &mut self.dst[(y - self.y0) * w..(y - self.y0 + 1) * w];
        for x in 0..w {
            let px = (x / 2).min(cw - 1);
            if !crow[px].is_finite() {
                continue;
            }
            let (best, cb) = (
                (self.best[x] >> 16) as u16,
                (self.best[x] & 0xffff) as usize,
            );
            // Two hypotheses: no division.
            let hyp = usize::from(cb >= n_o);
            let kb = cb - hyp * n_o;
            let d = hyps[hyp][px] + kb as i32 - rr;
            let inside = match along {
                Along::X => x as i32 >= d,
                Along::Y => y as i32 >= d,
            };
            if d < d_lo || d > d_hi || !inside {
                continue;
            }
            let sub = if params.subpixel && kb > 0 && kb + 1 < n_o {
                equiangular(costs[(cb - 1) * w + x], best, costs[(cb + 1) * w + x])
            } else {
                0.0
            };
            dst[x] = d as f32 + sub;
        }
    }
}

/// Offset of the minimum of the symmetric V through `(−1, a)`, `(0, b)`, `(1, c)` (the
/// equiangular fit, unbiased for SAD costs, whose minimum is a V rather than a parabola).
#[inline]
fn equiangular(a: u16, b: u16, c: u16) -> f32 {
    let (a, b, c) = (f32::from(a), f32::from(b), f32::from(c));
    let den = 2.0 * (a.max(c) - b);
    if den <= 0.0 {
        return 0.0;
    }
    ((a - c) / den).clamp(-0.5, 0.5)
}

/// Replace invalid values by the nearest valid one on the row (left or right).
fn fill_row(row: &mut [f32]) {
    let n = row.len();
    let mut last = f32::INFINITY;
    let mut left_fill = vec![f32::INFINITY; n];
    for (i, v) in row.iter().enumerate() {
        if v.is_finite() {
            last = *v;
        }
        left_fill[i] = last;
    }
    let mut next = f32::INFINITY;
    for i in (0..n).rev() {
        if row[i].is_finite() {
            next = row[i];
        } else {
            // The background (smaller disparity) side: occlusions belong to it.
            row[i] = match (left_fill[i].is_finite(), next.is_finite()) {
                (true, true) => left_fill[i].min(next),
                (true, false) => left_fill[i],
                (false, true) => next,
                _ => f32::INFINITY,
            };
        }
    }
}

/// Pyramid levels for a parameter set: explicit, or until the range is at most 16.
pub fn pyramid_levels(params: &DisparityParams) -> u32 {
    params.levels.unwrap_or_else(|| {
        let mut levels = 0;
        while (params.num_disparities >> levels) > 16 {
            levels += 1;
        }
        levels
    })
}

/// The epipolar direction of a pair in the rectified reference image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Along {
    /// A partner at +x (to the right): `(x, y)` matches `(x - d, y)`.
    X,
    /// A partner at +y (below): `(x, y)` matches `(x, y - d)`.
    Y,
}

/// A second (or third) rectified image and how its disparity relates to the map's.
#[derive(Debug, Clone, Copy)]
pub struct Partner<'a> {
    pub image: &'a GrayImage,
    pub along: Along,
    /// This pair's disparity per unit of the map's disparity: its baseline over the first
    /// partner's (1 for the first partner). Equal ratios of disparity are equal depths.
    pub ratio: f32,
}

#[derive(Debug, Clone)]
struct PartnerPlane {
    plane: Plane,
    along: Along,
    ratio: f32,
}

/// Disparity of `left` against `right` (a rectified horizontal pair) by coarse-to-fine block
/// matching.
///
/// # Errors
/// [`DisparityError`] for images of different sizes, an empty range, or images too small for
/// the window at the coarsest level.
pub fn block_match(
    left: &GrayImage,
    right: &GrayImage,
    params: &DisparityParams,
) -> Result<DisparityMap, DisparityError> {
    block_match_multi(
        left,
        &[Partner {
            image: right,
            along: Along::X,
            ratio: 1.0,
        }],
        params,
    )
}

/// Multi-baseline block matching: the SAD costs of every pair are summed at equal depth (the
/// trinocular rig's horizontal and vertical pairs, Okutomi and Kanade's multiple-baseline
/// stereo), which removes the ambiguities of repetitive texture along either direction. The map
/// is in units of the first partner's disparity, and the left-right check uses that pair.
///
/// # Errors
/// As [`block_match`]; also no partner, or a first partner whose ratio is not 1.
pub fn block_match_multi(
    reference: &GrayImage,
    partners: &[Partner<'_>],
    params: &DisparityParams,
) -> Result<DisparityMap, DisparityError> {
    let Some(first) = partners.first() else {
        return Err(DisparityError::Partners(
            "at least one partner image is needed".into(),
        ));
    };
    if first.ratio != 1.0
        || partners
            .iter()
            .any(|p| !(p.ratio.is_finite() && p.ratio > 0.0))
    {
        return Err(DisparityError::Partners(format!(
            "the first partner's ratio must be 1 and all ratios positive, got {:?}",
            partners.iter().map(|p| p.ratio).collect::<Vec<_>>()
        )));
    }
    for p in partners {
        if reference.dimensions() != p.image.dimensions() {
            return Err(DisparityError::SizeMismatch {
                left_w: reference.width(),
                left_h: reference.height(),
                right_w: p.image.width(),
                right_h: p.image.height(),
            });
        }
    }
    if params.num_disparities == 0 {
        return Err(DisparityError::NoDisparities {
            num_disparities: params.num_disparities,
        });
    }
    if params.refine_radius > MAX_REFINE_RADIUS {
        return Err(DisparityError::RefineTooLarge {
            refine_radius: params.refine_radius,
            max: MAX_REFINE_RADIUS,
        });
    }
    let radius = params
        .window_radius
        .max(params.prefilter_radius.unwrap_or(0));
    if radius > MAX_WINDOW_RADIUS {
        return Err(DisparityError::WindowTooLarge {
            window_radius: radius,
            max: MAX_WINDOW_RADIUS,
        });
    }
    let levels = pyramid_levels(params);
    let window = 2 * params.window_radius + 1;
    if (reference.width() >> levels) < window * 2 || (reference.height() >> levels) < window * 2 {
        return Err(DisparityError::TooSmall {
            width: reference.width(),
            height: reference.height(),
            window,
            levels,
        });
    }
    // Every image's pyramid (one task per image), then every plane's prefilter (one task per
    // band of any plane): two parallel calls in all.
    let images: Vec<&GrayImage> = std::iter::once(reference)
        .chain(partners.iter().map(|p| p.image))
        .collect();
    let mut pyramids: Vec<Vec<Plane>> = images
        .par_iter()
        .map(|img| {
            let mut levels_of = vec![Plane::from_image(img)];
            for _ in 0..levels {
                let next = levels_of[levels_of.len() - 1].half();
                levels_of.push(next);
            }
            levels_of
        })
        .collect();
    if let Some(r) = params.prefilter_radius {
        pyramids = prefilter_all(pyramids, r as usize);
    }
    let mut pyramids = pyramids.into_iter();
    let lp = pyramids.next().unwrap_or_default();
    // pp[level][partner]
    let mut pp: Vec<Vec<PartnerPlane>> = (0..=levels).map(|_| Vec::new()).collect();
    for (p, planes) in partners.iter().zip(pyramids) {
        for (level, plane) in planes.into_iter().enumerate() {
            pp[level].push(PartnerPlane {
                plane,
                along: p.along,
                ratio: p.ratio,
            });
        }
    }
    let scale = 1i32 << levels;
    let d_min_c = params.min_disparity.div_euclid(scale);
    let d_max_full = params.min_disparity + params.num_disparities as i32 - 1;
    let n_c = (d_max_full.div_euclid(scale) - d_min_c + 1) as usize;
    let top = levels as usize;
    let mut disp = full_search(&lp[top], &pp[top], d_min_c, n_c, params);
    for level in (0..top).rev() {
        let s = 1i32 << level;
        let (d_lo, d_hi) = (
            params.min_disparity.div_euclid(s),
            d_max_full.div_euclid(s) + 1,
        );
        let coarse = Level {
            disparity: &disp,
            width: lp[level + 1].w,
            height: lp[level + 1].h,
        };
        disp = refine(&lp[level], &pp[level], &coarse, (d_lo, d_hi), params);
    }
    Ok(DisparityMap {
        width: reference.width() as usize,
        height: reference.height() as usize,
        data: disp,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    /// A smooth random texture (blurred noise) of `w x h`.
    pub(crate) fn texture(w: u32, h: u32, seed: u64) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise: Vec<f32> = (0..w * h).map(|_| rng.random_range(0.0..255.0)).collect();
        // Two passes of a 3x3 box blur keep detail at the 3-5 px scale.
        let mut img = noise;
        for _ in 0..2 {
            let mut out = img.clone();
            for y in 1..h as usize - 1 {
                for x in 1..w as usize - 1 {
                    let mut s = 0.0;
                    for dy in 0..3 {
                        for dx in 0..3 {
                            s += img[(y + dy - 1) * w as usize + x + dx - 1];
                        }
                    }
                    out[y * w as usize + x] = s / 9.0;
                }
            }
            img = out;
        }
        let (lo, hi) = img
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        img.iter().map(|v| (v - lo) / (hi - lo) * 255.0).collect()
    }

    /// Sample a float image at `(x, y)` bilinearly (clamped).
    fn sample(img: &[f32], w: u32, h: u32, x: f32, y: f32) -> f32 {
        let x = x.clamp(0.0, w as f32 - 1.001);
        let y = y.clamp(0.0, h as f32 - 1.001);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let p = |xx: usize, yy: usize| img[yy * w as usize + xx];
        let top = p(x0, y0) * (1.0 - fx) + p(x0 + 1, y0) * fx;
        let bot = p(x0, y0 + 1) * (1.0 - fx) + p(x0 + 1, y0 + 1) * fx;
        top * (1.0 - fy) + bot * fy
    }

    /// A pair with disparity `d(x, y)`: the right image is the left one read at `x + d`.
    pub(crate) fn pair(
        w: u32,
        h: u32,
        disparity: impl Fn(f32, f32) -> f32,
        seed: u64,
    ) -> (GrayImage, GrayImage) {
        // The scene texture lives in right-image coordinates; the left image sees it shifted.
        let tex = texture(w + 80, h, seed);
        let left = GrayImage::from_fn(w, h, |x, y| {
            let d = disparity(x as f32, y as f32);
            image::Luma([sample(&tex, w + 80, h, x as f32 - d + 40.0, y as f32).round() as u8])
        });
        let right = GrayImage::from_fn(w, h, |x, y| {
            image::Luma([sample(&tex, w + 80, h, x as f32 + 40.0, y as f32).round() as u8])
        });
        (left, right)
    }

    fn mean_error(
        map: &DisparityMap,
        truth: impl Fn(f32, f32) -> f32,
        margin: usize,
    ) -> (f64, f64) {
        let (mut sum, mut n, mut total) = (0.0, 0usize, 0usize);
        for y in margin..map.height - margin {
            for x in margin + 40..map.width - margin {
                total += 1;
                if let Some(d) = map.get(x, y) {
                    sum += f64::from((d - truth(x as f32, y as f32)).abs());
                    n += 1;
                }
            }
        }
        (sum / n.max(1) as f64, n as f64 / total as f64)
    }

    #[test]
    fn constant_shift_is_recovered() {
        let (l, r) = pair(320, 240, |_, _| 17.0, 1);
        let map = block_match(&l, &r, &DisparityParams::default()).unwrap();
        let (err, valid) = mean_error(&map, |_, _| 17.0, 8);
        assert!(err < 0.1, "mean error {err}");
        assert!(valid > 0.95, "valid {valid}");
    }

    #[test]
    fn planar_subpixel_disparity_is_recovered() {
        let plane = |x: f32, y: f32| 10.3 + 0.05 * x + 0.02 * y;
        let (l, r) = pair(320, 240, plane, 2);
        let map = block_match(&l, &r, &DisparityParams::default()).unwrap();
        let (err, valid) = mean_error(&map, plane, 8);
        assert!(err < 0.1, "mean error {err}");
        assert!(valid > 0.9, "valid {valid}");
    }

    #[test]
    fn occluded_strip_is_invalidated() {
        // A foreground square at disparity 30 over a background at 10: the background strip
        // left of the square, seen only by the left camera, must not get a confident value.
        let depth = |x: f32, y: f32| {
            if (120.0..200.0).contains(&x) && (80.0..160.0).contains(&y) {
                30.0
            } else {
                10.0
            }
        };
        let (l, r) = pair(320, 240, depth, 3);
        let map = block_match(&l, &r, &DisparityParams::default()).unwrap();
        let (mut wrong, mut valid, mut seen) = (0, 0, 0);
        for y in 90..150 {
            for x in 125..195 {
                seen += 1;
                if let Some(d) = map.get(x, y) {
                    valid += 1;
                    if (d - 30.0).abs() > 1.0 {
                        wrong += 1;
                    }
                }
            }
        }
        // The coarse level's occlusion map costs a band about one coarse window wide at the
        // left edge; what is kept is right.
        assert!(
            wrong * 100 < seen,
            "foreground: {wrong} of {seen} confidently wrong"
        );
        assert!(
            valid * 100 > seen * 75,
            "foreground: {valid} of {seen} valid"
        );
        // Left of the square the background is hidden from the right camera over 20 px.
        let (mut confident_wrong, mut strip) = (0, 0);
        for y in 90..150 {
            for x in 100..120 {
                strip += 1;
                if map.get(x, y).is_some_and(|d| (d - 10.0).abs() > 2.0) {
                    confident_wrong += 1;
                }
            }
        }
        assert!(
            confident_wrong * 20 < strip,
            "{confident_wrong} of {strip} occluded pixels with a wrong disparity"
        );
    }

    #[test]
    fn parallel_equals_serial() {
        let (l, r) = pair(200, 150, |x, _| 8.0 + 0.03 * x, 4);
        let a = block_match(&l, &r, &DisparityParams::default()).unwrap();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let b = pool.install(|| block_match(&l, &r, &DisparityParams::default()).unwrap());
        assert_eq!(
            a.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    /// The cost of reference pixel `(x, y)` at disparity `d`, summed over the partners, written
    /// out from the documented semantics ([`diff_row`], [`TRUNCATE_MULTI`], [`OUT_OF_IMAGE`],
    /// [`OUTSIDE_MULTI`]) without [`add_fractional`], [`cost_limits`] or any other helper of the
    /// cost path. Partner `p` is read at `x - d p.ratio` along X (`y - d p.ratio` along Y). A
    /// ratio of exactly 1 reads the pixel there, inside when it is in the image; any other ratio
    /// interpolates linearly between the two pixels around the position, inside when both are in
    /// the image (also where the position falls on a pixel, as for a ratio of 2). The position is
    /// computed in `f32`, the precision of `Partner::ratio`; everything after it exactly, in
    /// `f64`: `(1 - f) a + f b`, the absolute difference to the reference pixel rounded to the
    /// nearest integer (halves up), truncated at `TRUNCATE_MULTI` with several partners and not
    /// at all with one. A position outside costs `OUTSIDE_MULTI` with several partners and
    /// `OUT_OF_IMAGE` with one. The sum is a `u32` (the production's sums are `u16`).
    ///
    /// The production interpolates in `f32` (`a + f (b - a)`): exact, and so equal to this, where
    /// the ratio's fractions have few bits (0.5, 0.75, 1.25, 1.5); a ratio like 1.3 may round a
    /// difference within an `f32` ulp of a half the other way.
    fn cost_by_definition(
        reference: &Plane,
        partners: &[PartnerPlane],
        x: usize,
        y: usize,
        d: i32,
    ) -> u32 {
        let (w, h) = (reference.w, reference.h);
        let (cap, outside) = if partners.len() == 1 {
            (u32::MAX, u32::from(OUT_OF_IMAGE))
        } else {
            (u32::from(TRUNCATE_MULTI), u32::from(OUTSIDE_MULTI))
        };
        let own = f64::from(reference.px[y * w + x]);
        let mut total = 0;
        for p in partners {
            // The partner's pixel `i` along its direction through (x, y), and the line's length.
            let at = |i: usize| match p.along {
                Along::X => f64::from(p.plane.px[y * w + i]),
                Along::Y => f64::from(p.plane.px[i * w + x]),
            };
            let (mine, len) = match p.along {
                Along::X => (x, w),
                Along::Y => (y, h),
            };
            let difference = if p.ratio == 1.0 {
                let pos = mine as i64 - i64::from(d);
                (0..len as i64)
                    .contains(&pos)
                    .then(|| (own - at(pos as usize)).abs())
            } else {
                let pos = f64::from(mine as f32 - d as f32 * p.ratio);
                let below = pos.floor();
                (below >= 0.0 && below + 1.0 <= (len - 1) as f64).then(|| {
                    let (i, f) = (below as usize, pos - below);
                    (own - ((1.0 - f) * at(i) + f * at(i + 1))).abs()
                })
            };
            total += match difference {
                Some(ad) => (ad.round() as u32).min(cap),
                None => outside,
            };
        }
        total
    }

    /// Random planes and partner layouts for the cost tests: odd sizes; ratios of 1, of 2 (an
    /// integer read by the fractional path), fractional ones along either direction, one to three
    /// partners, led by either pair.
    fn cost_layouts(rng: &mut ChaCha8Rng, w: usize, h: usize) -> (Plane, Vec<Vec<PartnerPlane>>) {
        let mut plane = || Plane {
            w,
            h,
            px: (0..w * h).map(|_| rng.random_range(0..=255u8)).collect(),
        };
        let reference = plane();
        let (right, below, far) = (plane(), plane(), plane());
        let layouts = [
            vec![(Along::X, 1.0)],
            vec![(Along::Y, 1.0)],
            vec![(Along::X, 1.0), (Along::Y, 1.0)],
            vec![(Along::X, 1.0), (Along::Y, 1.5)],
            vec![(Along::X, 0.75)],
            vec![(Along::Y, 0.75)],
            vec![(Along::Y, 1.0), (Along::X, 2.0)],
            vec![(Along::X, 1.0), (Along::Y, 1.25), (Along::X, 0.5)],
        ]
        .iter()
        .map(|l| {
            l.iter()
                .enumerate()
                .map(|(i, &(along, ratio))| PartnerPlane {
                    plane: match (along, i) {
                        (Along::Y, _) => below.clone(),
                        (Along::X, 2) => far.clone(),
                        (Along::X, _) => right.clone(),
                    },
                    along,
                    ratio,
                })
                .collect()
        })
        .collect();
        (reference, layouts)
    }

    /// [`diff_row`] of row `y` for the full search's candidates, disparities -60 to 60 (one run
    /// over the row, consecutive disparities): 121 rows of `w` costs.
    fn full_search_costs(reference: &Plane, partners: &[PartnerPlane], y: usize) -> Vec<u16> {
        let whole = [Run {
            start: 0,
            end: reference.w,
            shift: -60,
        }];
        let all = Candidates {
            hypotheses: &[&whole],
            first: 0,
            count: 121,
        };
        let mut costs = vec![0u16; all.len() * reference.w];
        diff_row(reference, partners, y, &mut costs, all);
        costs
    }

    #[test]
    fn diff_row_equals_the_costs_by_definition() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let (w, h) = (53, 29);
        let (reference, layouts) = cost_layouts(&mut rng, w, h);
        // Per-pixel predictions in runs of 1 to 9 pixels, some far outside the image.
        let mut predictions = Vec::new();
        for _ in 0..40 {
            let mut p = Vec::with_capacity(w);
            while p.len() < w {
                let v = rng.random_range(-70..70);
                for _ in 0..rng.random_range(1..10) {
                    p.push(v);
                }
            }
            p.truncate(w);
            predictions.push(p);
        }
        let slow = |partners: &[PartnerPlane], y: usize, shift: &dyn Fn(usize) -> i32| {
            (0..w)
                .map(|x| cost_by_definition(&reference, partners, x, y, shift(x)))
                .collect::<Vec<u32>>()
        };
        let widen = |row: &[u16]| row.iter().map(|&c| u32::from(c)).collect::<Vec<u32>>();
        for partners in &layouts {
            let ratios: Vec<f32> = partners.iter().map(|p| p.ratio).collect();
            for y in [0, 1, 7, h / 2, h - 2, h - 1] {
                // The full search's candidates: one run over the row, consecutive disparities.
                let fast = full_search_costs(&reference, partners, y);
                for (k, row) in fast.chunks_exact(w).enumerate() {
                    let d = k as i32 - 60;
                    let expected = slow(partners, y, &|_| d);
                    assert_eq!(widen(row), expected, "{ratios:?}: row {y}, d {d}");
                }
                // The refinement's: two hypotheses, a few offsets around each.
                for pair in predictions.chunks_exact(2) {
                    let runs = [runs_of(&pair[0]), runs_of(&pair[1])];
                    let hypotheses = [&runs[0][..], &runs[1][..]];
                    let candidates = Candidates {
                        hypotheses: &hypotheses,
                        first: -2,
                        count: 5,
                    };
                    let mut fast = vec![0u16; candidates.len() * w];
                    diff_row(&reference, partners, y, &mut fast, candidates);
                    for (c, row) in fast.chunks_exact(w).enumerate() {
                        let (p, delta) = (&pair[c / 5], (c % 5) as i32 - 2);
                        let expected = slow(partners, y, &|x| p[x] + delta);
                        assert_eq!(widen(row), expected, "{ratios:?}: row {y}, candidate {c}");
                    }
                }
            }
        }
    }

    #[test]
    fn diff_row_with_a_ratio_of_1_3_is_within_a_rounding_of_the_definition() {
        // 1.3 has no short binary fraction: the production's f32 interpolation may round a
        // difference that lies within an ulp of a half the other way, by one grey level.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let (w, h) = (53, 29);
        let (reference, layouts) = cost_layouts(&mut rng, w, h);
        let mut partners = layouts[3].clone();
        partners[1].ratio = 1.3;
        let (mut off_by_one, mut n) = (0, 0);
        for y in 0..h {
            let fast = full_search_costs(&reference, &partners, y);
            for (k, row) in fast.chunks_exact(w).enumerate() {
                let d = k as i32 - 60;
                for (x, &c) in row.iter().enumerate() {
                    let expected = cost_by_definition(&reference, &partners, x, y, d);
                    let gap = u32::from(c).abs_diff(expected);
                    assert!(gap <= 1, "row {y}, x {x}, d {d}: {c} against {expected}");
                    off_by_one += usize::from(gap == 1);
                    n += 1;
                }
            }
        }
        // Measured: 9 of 185 977.
        assert!(
            off_by_one * 10_000 <= n,
            "{off_by_one} of {n} costs off by one"
        );
    }

    /// [`block_match_multi`] at a single pyramid level (`levels: Some(0)`: the full search alone)
    /// from the definitions in the docs, pixel by pixel, with no running sums, no shared volume
    /// and no helper of the production's cost path: the prefilter `128 + I - mean`, the mean
    /// over the `(2p+1)²` window clipped at the borders rounded as `(s + n / 2) / n`; window
    /// costs, [`cost_by_definition`] summed over the clipped `(2r+1)²` window; the first minimum
    /// over the disparities; uniqueness against the best non-adjacent cost; texture (the halved
    /// central differences summed over the clipped window) against `min_texture (2r+1)²`; the
    /// left-right check, for which the first partner's pixel `q = p - d` along its direction
    /// takes the first minimum of the first pair's costs alone over the disparities `d'` whose
    /// `q + d'` lies in the reference image; the equiangular sub-pixel offset.
    fn single_level_by_definition(
        reference: &GrayImage,
        partners: &[Partner<'_>],
        params: &DisparityParams,
    ) -> Vec<f32> {
        let (w, h) = (reference.width() as usize, reference.height() as usize);
        let clipped = |c: usize, r: usize, len: usize| c.saturating_sub(r)..=(c + r).min(len - 1);
        let filtered = |img: &GrayImage| -> Plane {
            let raw = img.as_raw();
            let px = match params.prefilter_radius {
                None => raw.clone(),
                Some(p) => (0..w * h)
                    .map(|i| {
                        let (x, y, p) = (i % w, i / w, p as usize);
                        let (mut s, mut n) = (0u32, 0u32);
                        for yy in clipped(y, p, h) {
                            for xx in clipped(x, p, w) {
                                s += u32::from(raw[yy * w + xx]);
                                n += 1;
                            }
                        }
                        let mean = ((s + n / 2) / n) as i32;
                        (128 + i32::from(raw[i]) - mean).clamp(0, 255) as u8
                    })
                    .collect(),
            };
            Plane { w, h, px }
        };
        let left = filtered(reference);
        let planes: Vec<PartnerPlane> = partners
            .iter()
            .map(|p| PartnerPlane {
                plane: filtered(p.image),
                along: p.along,
                ratio: p.ratio,
            })
            .collect();
        let (r, n_d, d_min) = (
            params.window_radius as usize,
            params.num_disparities as usize,
            params.min_disparity,
        );
        // Window costs [k][y][x] of all the partners and of the first alone.
        let volume = |set: &[PartnerPlane]| -> Vec<u32> {
            (0..n_d * w * h)
                .map(|i| {
                    let (k, y, x) = (i / (w * h), i / w % h, i % w);
                    let mut s = 0;
                    for yy in clipped(y, r, h) {
                        for xx in clipped(x, r, w) {
                            s += cost_by_definition(&left, set, xx, yy, d_min + k as i32);
                        }
                    }
                    s
                })
                .collect()
        };
        let (all, first) = (volume(&planes), volume(&planes[..1]));
        let cost = |v: &[u32], k: usize, x: usize, y: usize| v[(k * h + y) * w + x];
        // The lowest k among the least costs.
        let first_minimum = |costs: &mut dyn Iterator<Item = (usize, u32)>| {
            let mut best: Option<(usize, u32)> = None;
            for (k, c) in costs {
                if best.is_none_or(|(_, b)| c < b) {
                    best = Some((k, c));
                }
            }
            best
        };
        // (x, y) moved by d along the first partner's direction, where that is in the image.
        let step = |x: usize, y: usize, d: i32| {
            let (xx, yy) = match partners[0].along {
                Along::X => (x as i64 + i64::from(d), y as i64),
                Along::Y => (x as i64, y as i64 + i64::from(d)),
            };
            ((0..w as i64).contains(&xx) && (0..h as i64).contains(&yy))
                .then_some((xx as usize, yy as usize))
        };
        let window_px = ((2 * r + 1) * (2 * r + 1)) as f32;
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                let (k, best) = first_minimum(&mut (0..n_d).map(|k| (k, cost(&all, k, x, y))))
                    .expect("at least one disparity");
                if params.uniqueness > 0.0 {
                    let second = (0..n_d)
                        .filter(|&j| j.abs_diff(k) > 1)
                        .map(|j| cost(&all, j, x, y))
                        .min()
                        .unwrap_or(u32::from(u16::MAX));
                    if best as f32 > (1.0 - params.uniqueness) * second as f32 {
                        return f32::INFINITY;
                    }
                }
                if params.min_texture > 0.0 {
                    let mut t = 0;
                    for yy in clipped(y, r, h) {
                        let row = &left.px[yy * w..(yy + 1) * w];
                        for xx in clipped(x, r, w) {
                            let (a, b) = (row[xx.saturating_sub(1)], row[(xx + 1).min(w - 1)]);
                            t += u32::from(a.abs_diff(b)) / 2;
                        }
                    }
                    if (t as f32) < params.min_texture * window_px {
                        return f32::INFINITY;
                    }
                }
                let d = d_min + k as i32;
                let Some((qx, qy)) = step(x, y, -d) else {
                    return f32::INFINITY;
                };
                let back = first_minimum(&mut (0..n_d).filter_map(|j| {
                    let (px, py) = step(qx, qy, d_min + j as i32)?;
                    Some((j, cost(&first, j, px, py)))
                }));
                let Some((back, _)) = back else {
                    return f32::INFINITY;
                };
                if back.abs_diff(k) as f32 > params.lr_tolerance_px {
                    return f32::INFINITY;
                }
                let sub = if params.subpixel && k > 0 && k + 1 < n_d {
                    let (a, b, c) = (
                        cost(&all, k - 1, x, y) as f32,
                        best as f32,
                        cost(&all, k + 1, x, y) as f32,
                    );
                    let den = 2.0 * (a.max(c) - b);
                    if den > 0.0 {
                        ((a - c) / den).clamp(-0.5, 0.5)
                    } else {
                        0.0
                    }
                } else {
                    0.0
                };
                d as f32 + sub
            })
            .collect()
    }

    /// A reference image and its partners looking at a plane of disparity `c + a x + b y` (the
    /// map's units) covered by `tex` (reference coordinates, `pad` pixels of margin around the
    /// image, `tw` wide), with uniform noise of up to `noise` grey levels: partner
    /// `(along, ratio)` sees the reference's `(x, y)` at `(x - ratio d, y)` or
    /// `(x, y - ratio d)`. Each partner pixel is rendered by solving exactly for the reference
    /// point behind it (the plane's disparity is affine) and sampling the texture there
    /// bilinearly.
    #[allow(clippy::too_many_arguments)]
    fn plane_views(
        w: u32,
        h: u32,
        (c, a, b): (f32, f32, f32),
        partners: &[(Along, f32)],
        (tex, tw, pad): (&[f32], u32, u32),
        noise: f32,
        seed: u64,
    ) -> (GrayImage, Vec<GrayImage>) {
        let th = tex.len() as u32 / tw;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut view = |at: &dyn Fn(f32, f32) -> (f32, f32)| {
            GrayImage::from_fn(w, h, |x, y| {
                let (xr, yr) = at(x as f32, y as f32);
                let v = sample(tex, tw, th, xr + pad as f32, yr + pad as f32)
                    + rng.random_range(-noise..=noise);
                image::Luma([v.round().clamp(0.0, 255.0) as u8])
            })
        };
        let reference = view(&|x, y| (x, y));
        let partners = partners
            .iter()
            .map(|&(along, ratio)| match along {
                // x' = x - ratio (c + a x + b y)
                Along::X => view(&|x, y| ((x + ratio * (c + b * y)) / (1.0 - ratio * a), y)),
                Along::Y => view(&|x, y| (x, (y + ratio * (c + a * x)) / (1.0 - ratio * b))),
            })
            .collect();
        (reference, partners)
    }

    #[test]
    fn single_level_equals_the_definition() {
        let (w, h, pad) = (47u32, 33u32, 48u32);
        let tex = texture(w + 2 * pad, h + 2 * pad, 21);
        let plane = (3.0, 0.05, 0.03);
        let layouts = [
            vec![(Along::X, 1.0)],
            vec![(Along::Y, 1.0)],
            vec![(Along::X, 1.0), (Along::Y, 1.5)],
            vec![(Along::X, 1.0), (Along::Y, 0.75), (Along::X, 2.0)],
            vec![(Along::Y, 1.0), (Along::X, 1.25)],
        ];
        let params = [
            DisparityParams {
                min_disparity: -5,
                num_disparities: 19,
                window_radius: 2,
                levels: Some(0),
                prefilter_radius: None,
                ..DisparityParams::default()
            },
            DisparityParams {
                min_disparity: -3,
                num_disparities: 14,
                window_radius: 1,
                levels: Some(0),
                prefilter_radius: Some(3),
                uniqueness: 0.05,
                min_texture: 4.0,
                lr_tolerance_px: 0.0,
                ..DisparityParams::default()
            },
        ];
        for (i, layout) in layouts.iter().enumerate() {
            let (reference, images) =
                plane_views(w, h, plane, layout, (&tex, w + 2 * pad, pad), 2.0, i as u64);
            let partners: Vec<Partner> = layout
                .iter()
                .zip(&images)
                .map(|(&(along, ratio), image)| Partner {
                    image,
                    along,
                    ratio,
                })
                .collect();
            for p in &params {
                let fast = block_match_multi(&reference, &partners, p).expect("a map");
                let slow = single_level_by_definition(&reference, &partners, p);
                let valid = slow.iter().filter(|d| d.is_finite()).count();
                assert!(valid * 4 > slow.len(), "{layout:?}: {valid} valid");
                for (j, (a, b)) in fast.data.iter().zip(&slow).enumerate() {
                    assert_eq!(
                        a.to_bits(),
                        b.to_bits(),
                        "{layout:?}, ({}, {}): {a} against {b}",
                        j % w as usize,
                        j / w as usize
                    );
                }
            }
        }
    }

    /// Over the pixels that `keep(x, y, truth)` selects: bad-1 (invalid or more than 1 px off,
    /// percent), the mean absolute error of the valid ones (px) and the valid fraction
    /// (percent).
    fn plane_score(
        map: &DisparityMap,
        (c, a, b): (f32, f32, f32),
        keep: impl Fn(f32, f32, f32) -> bool,
    ) -> (f64, f64, f64) {
        let (mut bad, mut valid, mut sum, mut n) = (0usize, 0usize, 0.0, 0usize);
        for y in 0..map.height {
            for x in 0..map.width {
                let (xf, yf) = (x as f32, y as f32);
                let truth = c + a * xf + b * yf;
                if !keep(xf, yf, truth) {
                    continue;
                }
                n += 1;
                match map.get(x, y) {
                    Some(d) => {
                        valid += 1;
                        sum += f64::from((d - truth).abs());
                        bad += usize::from((d - truth).abs() > 1.0);
                    }
                    None => bad += 1,
                }
            }
        }
        let n = n.max(1) as f64;
        (
            100.0 * bad as f64 / n,
            sum / valid.max(1) as f64,
            100.0 * valid as f64 / n,
        )
    }

    #[test]
    fn a_vertical_partner_at_a_ratio_of_1_3_is_accurate() {
        // A trinocular layout whose vertical baseline is 1.3 times the horizontal one, looking at
        // a slanted plane (disparity 10.4 to 27.9 px, 13.5 to 36.3 px in the vertical pair),
        // with 3 grey levels of noise. Scored where both partners see the point, 4 px in from
        // the borders; the strips only one pair sees, along the left and top borders, too.
        // The matcher is deterministic: the bounds sit a tenth above the figures measured.
        let (w, h, pad) = (320u32, 240u32, 64u32);
        let (tw, th) = (w + 2 * pad, h + 2 * pad);
        let plane = (10.4, 0.04, 0.02);
        let ratio = 1.3;
        let seen_by_both = |x: f32, y: f32, d: f32| {
            x >= d + 4.0 && y >= ratio * d + 4.0 && x < (w - 4) as f32 && y < (h - 4) as f32
        };
        let whole = |x: f32, y: f32, _: f32| {
            (4.0..(w - 4) as f32).contains(&x) && (4.0..(h - 4) as f32).contains(&y)
        };
        let params = DisparityParams::default();
        let run = |tex: &[f32], told: f32, with_vertical: bool| {
            let layout = [(Along::X, 1.0), (Along::Y, ratio)];
            let (reference, images) = plane_views(w, h, plane, &layout, (tex, tw, pad), 3.0, 7);
            let partners = [
                Partner {
                    image: &images[0],
                    along: Along::X,
                    ratio: 1.0,
                },
                Partner {
                    image: &images[1],
                    along: Along::Y,
                    ratio: told,
                },
            ];
            let n = if with_vertical { 2 } else { 1 };
            block_match_multi(&reference, &partners[..n], &params).expect("a map")
        };

        // A random texture: the pair alone does well already; the third view must not spoil it.
        let random = texture(tw, th, 31);
        let fused = run(&random, ratio, true);
        let (bad, err, valid) = plane_score(&fused, plane, seen_by_both);
        let (bad_whole, _, _) = plane_score(&fused, plane, whole);
        let (bad_pair, err_pair, _) = plane_score(&run(&random, ratio, false), plane, seen_by_both);
        let (bad_told_1, _, _) = plane_score(&run(&random, 1.0, true), plane, seen_by_both);
        println!(
            "random: fused bad-1 {bad:.2} %, error {err:.3} px, valid {valid:.1} %, whole frame \
             {bad_whole:.2} %; pair {bad_pair:.2} %, {err_pair:.3} px; ratio told 1: {bad_told_1:.1} %"
        );
        // Measured: fused bad-1 3.37 %, 0.090 px, 7.59 % over the whole frame; the pair 2.12 %,
        // 0.109 px. On this texture the third view costs a little bad-1 (more as the vertical
        // disparities grow against a fronto-parallel window on the slanted plane: 2.53 % at a
        // ratio of 1, 4.17 % at 1.5, 8.8 % at 2) and gains sub-pixel accuracy.
        assert!(bad < 3.7, "bad-1 {bad:.2} %");
        assert!(
            err < 0.1 && err < err_pair,
            "mean error {err:.3} px, pair {err_pair:.3} px"
        );
        assert!(
            bad_whole < 8.3,
            "bad-1 over the whole frame {bad_whole:.2} %"
        );
        assert!(bad_pair < 2.4, "the pair's bad-1 {bad_pair:.2} %");
        // The ratio is used: told 1, the vertical pair votes for 1.3 times the disparity.
        // Measured 60.6 %.
        assert!(bad_told_1 > 50.0, "ratio told 1: bad-1 {bad_told_1:.1} %");

        // The texture repeated every 24 px along x: the horizontal pair alone cannot tell d from
        // about d + 25; the vertical pair, at 1.3 times the disparity, must decide.
        let base = texture(tw, th, 33);
        let period = 24;
        let stripes: Vec<f32> = (0..tw * th)
            .map(|i| base[(i / tw * tw + 8 + i % tw % period) as usize])
            .collect();
        let fused = run(&stripes, ratio, true);
        let (bad, err, valid) = plane_score(&fused, plane, seen_by_both);
        let (bad_pair, _, _) = plane_score(&run(&stripes, ratio, false), plane, seen_by_both);
        let (bad_told_1, _, _) = plane_score(&run(&stripes, 1.0, true), plane, seen_by_both);
        println!(
            "repeated: fused bad-1 {bad:.2} %, error {err:.3} px, valid {valid:.1} %; pair \
             {bad_pair:.1} %; ratio told 1: {bad_told_1:.1} %"
        );
        // Measured: fused bad-1 58.8 % (valid 43.1 %, 1.38 px), the pair 79.8 %, told 1 89.8 %.
        // Most of what remains is invalid: the left-right check runs against the first
        // (horizontal) pair alone, which cannot tell the periods apart.
        assert!(bad < 65.0, "bad-1 {bad:.2} %");
        assert!(valid > 39.0, "valid {valid:.1} %");
        assert!(err < 1.55, "mean error {err:.3} px");
        assert!(bad_pair > 75.0, "the pair alone: bad-1 {bad_pair:.1} %");
        assert!(bad_told_1 > 85.0, "ratio told 1: bad-1 {bad_told_1:.1} %");
    }

    #[test]
    fn runs_cover_their_rows() {
        let p = [3, 3, 3, -1, 7, 7, 2];
        let runs = runs_of(&p);
        assert_eq!(runs.len(), 4);
        for run in &runs {
            assert!(p[run.start..run.end].iter().all(|&v| v == run.shift));
        }
        assert_eq!(runs_of(&[]), vec![]);
        // Children of a coarse row read parent min(x / 2, len - 1), for even and odd widths.
        for w in [14, 15] {
            let child: Vec<i32> = (0..w).map(|x| p[(x / 2).min(p.len() - 1)]).collect();
            assert_eq!(child_runs(&p, w), runs_of(&child), "width {w}");
        }
    }

    #[test]
    fn min_max3_equals_the_naive_neighbourhood() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (w, h) = (9, 7);
        let v: Vec<i32> = (0..w * h).map(|_| rng.random_range(-50..50)).collect();
        let (lo, hi) = (min_max3(&v, w, h, i32::min), min_max3(&v, w, h, i32::max));
        for y in 0..h {
            for x in 0..w {
                let around = (y.saturating_sub(1)..=(y + 1).min(h - 1)).flat_map(|yy| {
                    (x.saturating_sub(1)..=(x + 1).min(w - 1)).map(move |xx| yy * w + xx)
                });
                let naive = around.map(|i| v[i]);
                assert_eq!(lo[y * w + x], naive.clone().min().unwrap());
                assert_eq!(hi[y * w + x], naive.max().unwrap());
            }
        }
    }

    #[test]
    fn rounding_divisor_is_exact() {
        for n in 2..=(15 * 15) {
            let d = RoundingDivisor::new(n);
            // Window sums of n pixels of at most 255.
            for s in 0..=(255 * n) as u16 {
                assert_eq!(d.div(s), (u32::from(s) + n / 2) / n, "{s} / {n}");
            }
        }
    }

    #[test]
    fn full_search_winners_equal_the_per_pixel_search() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (w, h, n_d) = (37, 23, 11);
        // Few distinct costs, so that ties (the first minimum wins) are common.
        let volume: Vec<u16> = (0..n_d * w * h).map(|_| rng.random_range(0..6)).collect();
        let first: Vec<u16> = (0..n_d * w * h).map(|_| rng.random_range(0..6)).collect();
        for along in [Along::X, Along::Y] {
            for d_min in [-30, -4, 0, 3, 30] {
                let winners = Winners {
                    volume: &volume,
                    first: &first,
                    w,
                    h,
                    d_min,
                    n_d,
                    along,
                };
                for y in 0..h {
                    let (mut f, mut r) = (vec![u32::MAX; w], vec![u32::MAX; w]);
                    winners.row(y, &mut f, &mut r);
                    for x in 0..w {
                        // The forward winner: the first minimum over k of the pixel's costs.
                        let costs = (0..n_d).map(|k| volume[(k * h + y) * w + x]);
                        let best = costs.clone().min().unwrap();
                        let k = costs.clone().position(|c| c == best).unwrap();
                        assert_eq!(f[x], u32::from(best) << 16 | k as u32);
                        // The reverse one: partner pixel (x, y) against reference pixel
                        // (x, y) + d along the pair, where that is inside the image.
                        let mut back = (u16::MAX, -1);
                        for k in 0..n_d {
                            let d = d_min + k as i32;
                            let (xx, yy) = match along {
                                Along::X => (x as i32 + d, y as i32),
                                Along::Y => (x as i32, y as i32 + d),
                            };
                            if xx < 0 || yy < 0 || xx >= w as i32 || yy >= h as i32 {
                                continue;
                            }
                            let c = first[(k * h + yy as usize) * w + xx as usize];
                            if c < back.0 {
                                back = (c, k as i32);
                            }
                        }
                        let got = (r[x] != u32::MAX).then_some((r[x] & 0xffff) as i32);
                        assert_eq!(got.unwrap_or(-1), back.1, "{along:?} {d_min} ({x}, {y})");
                    }
                }
            }
        }
    }

    /// Set while a test compares the portable kernels with their AVX2 builds.
    pub(super) static PORTABLE_ONLY: std::sync::atomic::AtomicBool =
        std::sync::atomic::AtomicBool::new(false);

    #[test]
    fn avx2_builds_equal_the_portable_ones() {
        use std::sync::atomic::Ordering;
        // Odd sizes, negative disparities, a partner set led by the pair below.
        let (l, r) = pair(201, 151, |x, y| 8.0 + 0.03 * x + 0.02 * y, 9);
        let below = pair(201, 151, |_, y| 4.0 + 0.01 * y, 10).1;
        let partner = |image, along, ratio| Partner {
            image,
            along,
            ratio,
        };
        let sets = [
            vec![partner(&r, Along::X, 1.0)],
            vec![partner(&r, Along::X, 1.0), partner(&below, Along::Y, 1.5)],
            vec![partner(&below, Along::Y, 1.0), partner(&r, Along::X, 2.0)],
        ];
        let params = [
            DisparityParams {
                num_disparities: 32,
                ..DisparityParams::default()
            },
            DisparityParams {
                min_disparity: -6,
                num_disparities: 40,
                levels: Some(1),
                window_radius: 2,
                prefilter_radius: Some(4),
                ..DisparityParams::default()
            },
        ];
        let run = || -> Vec<Vec<u32>> {
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect();
            sets.iter()
                .flat_map(|set| params.iter().map(move |p| (set, p)))
                .map(|(set, p)| bits(&block_match_multi(&l, set, p).unwrap().data))
                .collect()
        };
        let fast = run();
        PORTABLE_ONLY.store(true, Ordering::Relaxed);
        let portable = run();
        PORTABLE_ONLY.store(false, Ordering::Relaxed);
        assert_eq!(fast, portable);
    }

    #[test]
    fn band_costs_equal_naive_window_sums() {
        let (w, h) = (23, 77);
        let src: Vec<u16> = (0..w * h).map(|i| ((i * 37) % 101) as u16).collect();
        let row = |y: usize, out: &mut [u16]| out.copy_from_slice(&src[y * w..(y + 1) * w]);
        // Every radius the window sums unroll for, one beyond, and windows wider than the image.
        for r in 0..=12 {
            let fast: Vec<u16> = bands(h)
                .into_iter()
                .flat_map(|(y0, y1)| band_costs(w, h, r, y0, y1, 1, &row))
                .collect();
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0;
                    for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                        for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                            s += u32::from(src[yy * w + xx]);
                        }
                    }
                    assert_eq!(u32::from(fast[y * w + x]), s, "r {r}: ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn bad_input_is_an_error() {
        let a = GrayImage::new(64, 48);
        let b = GrayImage::new(63, 48);
        assert!(matches!(
            block_match(&a, &b, &DisparityParams::default()),
            Err(DisparityError::SizeMismatch { .. })
        ));
        let p = DisparityParams {
            num_disparities: 0,
            ..Default::default()
        };
        assert!(matches!(
            block_match(&a, &a, &p),
            Err(DisparityError::NoDisparities { .. })
        ));
        let tiny = GrayImage::new(20, 20);
        assert!(matches!(
            block_match(&tiny, &tiny, &DisparityParams::default()),
            Err(DisparityError::TooSmall { .. })
        ));
    }

    #[test]
    fn huge_partner_ratios_read_outside_rather_than_panic() {
        // A ratio of 1e30 with negative disparities put the fractional sample position beyond
        // usize, and the border check overflowed into an out-of-bounds index.
        let (l, r) = pair(96, 80, |_, _| 4.0, 3);
        let params = DisparityParams {
            min_disparity: -8,
            num_disparities: 32,
            ..DisparityParams::default()
        };
        for ratio in [1e30, 3e9, 2.5] {
            let partners = [
                Partner {
                    image: &r,
                    along: Along::X,
                    ratio: 1.0,
                },
                Partner {
                    image: &l,
                    along: Along::Y,
                    ratio,
                },
            ];
            let map = block_match_multi(&l, &partners, &params).expect("a map");
            assert_eq!((map.width, map.height), (96, 80));
        }
    }
}
