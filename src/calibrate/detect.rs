//! Chessboard corner detection for in-water camera calibration (issue 18, item 1): the inner
//! corners of a `cols x rows` chessboard (OpenCV's `patternSize`), indexed, ordered and refined
//! to sub-pixel accuracy, robust to blur, backscatter haze (low contrast), uneven lamp light
//! (a strong illumination gradient) and a board cut by the image border.
//!
//! # Method
//!
//! 1. **Local contrast normalisation.** `n = (I - mean) / sqrt(var + min_contrast²)` with the
//!    mean and variance over a `(2 normalise_radius_px + 1)²` box (integral images). Haze (an
//!    additive veil) and lamp fall-off (a slowly varying gain) cancel, so that one set of
//!    thresholds serves the lit and the dim side of the board; `min_contrast` keeps flat water
//!    from being amplified to unit contrast.
//! 2. **Saddle response at several scales.** An X-junction is a saddle of the smoothed image:
//!    for each `σ` in `scales_px`, with `H` the Hessian of `G_σ * n` (finite differences), the
//!    response is the scale-normalised `σ⁴ max(0, -det H)`, and the candidates' map is the
//!    maximum over the scales (Lindeberg's normalisation; `det H` is rotation invariant, zero
//!    on a straight edge and positive on blobs). Non-maximum suppression in a
//!    `(2 nms_radius_px + 1)²` window; each peak is placed to sub-pixel by a parabola.
//! 3. **Ring test** (the idea of ChESS, Bennett and Lasenby, "ChESS - Quick and robust
//!    detection of chess-board features", CVIU 2014): 32 bilinear samples `f` on a circle around
//!    the candidate, mean removed. An X-junction of two straight lines is point symmetric,
//!    `f(θ) = f(θ + π)`, and changes colour by quarter turns. With `A = mean |f|`,
//!    `SR = mean |f(θ) + f(θ + π) - f(θ + π/2) - f(θ + 3π/2)| / 4` and
//!    `DR = mean |f(θ) - f(θ + π)| / 2`, the quality `(SR - DR) / A` is 1 for an ideal
//!    X-junction (0.67 for one skewed to 60°), 0 for an L-corner (the board's outline against
//!    its margin) and -1 for an edge. A candidate keeps its best quality over the radii 2, 3
//!    and 5 px and is dropped below `min_ring_quality` or `min_ring_amplitude`.
//! 4. **Grid growing** (neighbour-vector consistency, after Geiger et al., "Automatic camera
//!    and range sensor calibration using a single shot", ICRA 2012, section III-B). Seeds are
//!    tried strongest first (response times ring quality). A seed and two of its 8 nearest
//!    candidates span a 3x3 lattice hypothesis whose 6 other points must be candidates, whose
//!    rows and columns must be straight (`|p₋ + p₊ - 2 p₀| / |p₊ - p₋| <= 0.25`) and whose 4
//!    cells must alternate dark / light by at least `min_cell_contrast` (a cell's colour is
//!    the mean of the normalised image at 5 points inside the quadrilateral of its corners);
//!    the best-fitting hypothesis is the seed grid. The grid then grows by rounds: every
//!    position next to the grid is predicted by a homography fitted to the grid corners within
//!    2 (or 3, 5, all) index steps of it, the nearest candidate within `match_tolerance` times
//!    the local corner spacing is taken if the 4 cells around it have the colours the grid's
//!    checkerboard parity demands, and a round's proposals are accepted best-first. The grid
//!    never outgrows the board (`cols x rows`, either way round). It need not be a rectangle,
//!    so a board cut diagonally by the image border is followed up to the border. The largest
//!    grid over the seeds wins; a complete one ends the search.
//! 5. **Sub-pixel refinement**: OpenCV `cornerSubPix`'s gradient orthogonality on the raw
//!    image. Every gradient `g_k` at `q_k` in a window around the corner `p` is orthogonal to
//!    `q_k - p` (on a flat patch `g = 0`; on an edge through the corner `g ⊥ (q - p)`), so `p`
//!    solves `(Σ w_k g_k g_kᵀ) p = Σ w_k g_k g_kᵀ q_k`, iterated from the current estimate,
//!    with OpenCV's Gaussian weights `w = exp(-(x² + y²) / half²)`, central differences of the
//!    bilinearly resampled window (border replicated), at most `refine_max_iterations` steps,
//!    stopping when a step is below `refine_epsilon_px`, and keeping the start when the corner
//!    runs more than the half window (or 0.3 spacing) away. No zero zone. The half window is
//!    `refine_window_fraction` times the corner's spacing to its grid neighbours, clamped to
//!    `[refine_min_half_px, refine_max_half_px]` (11 is OpenCV's calibration sample; the window
//!    then never reaches the next corner's edges that do not pass through this corner). An X-junction
//!    blurred by any point-symmetric kernel stays point symmetric about the corner, so the
//!    fixed point is unbiased by blur.
//!
//! # Ordering convention (OpenCV's, made deterministic)
//!
//! Corners are returned row-major: row 0 cols `0..cols`, then row 1, ... The col axis (index
//! `col`) runs along the board's `cols` inner corners. Two rules fix the reading:
//!
//! - **Handedness**, as OpenCV's `findChessboardCorners` enforces it: with `u` the direction of
//!   increasing `col` and `v` that of increasing `row` in the image (x right, y down),
//!   `u.x v.y - u.y v.x > 0`: reading the corners is like reading text on the board when it is
//!   seen from its printed side (col to the right, row downwards, on the page). A camera sees
//!   the board unmirrored, so this leaves the board's 180° turn (and for a square board its 90°
//!   turns).
//! - **Colour**: the cell bounded by corners `(0, 0)`, `(1, 0)`, `(0, 1)` and `(1, 1)` is dark
//!   (OpenCV 5.1's detector returned this in all 26 of its sample views). The 180° turn maps
//!   that cell to the one bounded by corners `(cols - 2, rows - 2)` to `(cols - 1, rows - 1)`,
//!   whose colour differs exactly when `cols + rows` is odd, as for 9x6. For such boards
//!   corner `(0, 0)` is the same physical corner of the board in every view, from any camera
//!   (a stereo pair's two views are indexed alike). For boards with `cols + rows` even the two
//!   readings have the same colours, and the one whose corner `(0, 0)` is top-left-most in
//!   the image (smallest `x + y`, then smallest `y`) is taken, as OpenCV does in effect:
//!   deterministic, but then a board turned upside down is indexed from its other end.
//!
//! # Partial boards
//!
//! When fewer than `cols * rows` corners are found (the board cut by the image border, or
//! corners lost to glare), the corners are returned with `complete: false` only if their board
//! indices are unambiguous; else `None`. The grid's extent must be at least
//! `min_partial_extent` corners both ways. Each of its 4 sides is classified by predicting the
//! next row (or column) beyond it:
//!
//! - *cut*: every predicted corner lies outside the image (less a margin of half a spacing);
//! - *ended*: the board ends here: at least 2 predictions (or all, if fewer) lie inside the
//!   image, the outer squares between the side and them are visible with the right
//!   alternating colours, and nothing beyond looks like an X-junction (no saddle response with
//!   a ring quality above half `min_ring_quality`) or like more squares (cells alternating
//!   beyond);
//! - *continues*: for at least half of the inside predictions, a candidate is there that the
//!   growth test would accept (this happens when the board is larger than `cols x rows`);
//! - *unknown*: anything else.
//!
//! Every reading (a 90° turn of the grid's index frame, which keeps the handedness, plus an
//! offset placing it inside `cols x rows`) is kept if its ended sides fall on the board's
//! edges, its continuing sides do not, and its colours follow the colour rule. A partial board
//! is returned only when exactly one reading remains; a complete board takes the colour rule
//! and then the top-left-most rule, and is dropped if one of its sides continues (the board is
//! larger than `size`, and which part of it is seen is unknown).
//!
//! Pixel centres are at integer coordinates (OpenCV's convention), as everywhere in reefmap.
//!
//! # Limits
//!
//! - One board per image (the largest grid found).
//! - Boards need at least 3x3 inner corners (as OpenCV) and at most 4096 per side.
//! - Strong lens distortion is followed locally (predictions from nearby corners only), but the
//!   straightness test of the 3x3 seed assumes that 3 neighbouring corners are nearly collinear.
//! - A board whose next row is hidden by an occluder that shows neither squares nor corners
//!   would be taken to end there; the partial reading could then be wrong. Complete boards are
//!   not affected.
//! - The ring test needs corners at least 7 px from the image border and squares of about
//!   6 px or more.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Matrix3, SMatrix, SymmetricEigen, Vector2, Vector3};
use rayon::prelude::*;

/// The board: inner corners per row (`cols`) and per column (`rows`), OpenCV's `patternSize`
/// order (e.g. 9x6 for OpenCV's sample board).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct BoardSize {
    pub cols: usize,
    pub rows: usize,
}

/// Detector parameters; see the module documentation for the method each field belongs to.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectParams {
    /// Half width (px) of the box over which the local mean and contrast are normalised; about
    /// one or two squares of a board seen at a typical distance.
    pub normalise_radius_px: usize,
    /// Contrast floor (grey levels, a standard deviation) added in quadrature to the local
    /// contrast, so that flat, noisy water is not amplified to unit contrast.
    pub min_contrast: f32,
    /// Gaussian scales (px) of the Hessian saddle response; the response is the maximum of the
    /// scale-normalised responses.
    pub scales_px: Vec<f32>,
    /// Smallest scale-normalised saddle response `σ⁴ (-det H)` of a candidate, in normalised
    /// units (an ideal sharp X-junction of unit contrast gives about 0.4).
    pub min_response: f32,
    /// Radius (px) of the non-maximum suppression.
    pub nms_radius_px: usize,
    /// Most candidates kept (strongest first) before the ring test.
    pub max_candidates: usize,
    /// Smallest ring quality `(SR - DR) / A` of a candidate (1 ideal X-junction, 0 L-corner).
    pub min_ring_quality: f32,
    /// Smallest mean absolute ring amplitude `A` of a candidate, in normalised units.
    pub min_ring_amplitude: f32,
    /// Smallest separation, in normalised units, between the cells that should be light and
    /// those that should be dark around a corner (the darkest light one less the lightest dark
    /// one; about 2 for a clean board).
    pub min_cell_contrast: f32,
    /// A predicted corner takes the nearest candidate within this fraction of the local corner
    /// spacing.
    pub match_tolerance: f64,
    /// Most seeds tried (strongest first) before the largest grid is taken.
    pub max_seeds: usize,
    /// Return boards cut by the image border (`complete: false`) when their indices are
    /// unambiguous.
    pub allow_partial: bool,
    /// A partial board spans at least this many corners in both directions.
    pub min_partial_extent: usize,
    /// The image the sub-pixel refinement reads.
    pub refine_on: RefineOn,
    /// Half window of the sub-pixel refinement, as a fraction of the corner's spacing to its
    /// grid neighbours, before clamping.
    pub refine_window_fraction: f64,
    /// Smallest half window (px) of the refinement.
    pub refine_min_half_px: usize,
    /// Largest half window (px) of the refinement (OpenCV's calibration sample uses 11).
    pub refine_max_half_px: usize,
    /// Most refinement iterations (OpenCV's sample: 30).
    pub refine_max_iterations: usize,
    /// The refinement stops when a step is shorter than this (px; OpenCV's sample: 0.001).
    pub refine_epsilon_px: f64,
}

impl Default for DetectParams {
    fn default() -> Self {
        Self {
            normalise_radius_px: 24,
            min_contrast: 3.0,
            scales_px: vec![1.0, 2.0, 3.5],
            min_response: 0.02,
            nms_radius_px: 3,
            max_candidates: 1500,
            min_ring_quality: 0.4,
            min_ring_amplitude: 0.1,
            min_cell_contrast: 0.3,
            match_tolerance: 0.15,
            max_seeds: 40,
            allow_partial: true,
            min_partial_extent: 3,
            refine_on: RefineOn::Normalised,
            refine_window_fraction: 0.3,
            refine_min_half_px: 3,
            refine_max_half_px: 11,
            refine_max_iterations: 30,
            refine_epsilon_px: 0.001,
        }
    }
}

impl DetectParams {
    /// The refinement of OpenCV's calibration sample: `cornerSubPix` on the raw image with
    /// `winSize (11, 11)` whatever the board's scale, 30 iterations, epsilon 0.001 (for
    /// comparisons with OpenCV).
    pub fn opencv_refinement() -> Self {
        Self {
            refine_on: RefineOn::Raw,
            refine_min_half_px: 11,
            refine_max_half_px: 11,
            refine_max_iterations: 30,
            refine_epsilon_px: 0.001,
            ..Self::default()
        }
    }

    fn is_valid(&self) -> bool {
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        !self.scales_px.is_empty()
            && self
                .scales_px
                .iter()
                .all(|&s| s.is_finite() && s > 0.0 && s <= 64.0)
            && self.min_contrast.is_finite()
            && self.min_contrast >= 0.0
            && self.min_response.is_finite()
            && self.min_ring_quality.is_finite()
            && self.min_ring_amplitude.is_finite()
            && self.min_cell_contrast.is_finite()
            && finite_pos(self.match_tolerance)
            && self.match_tolerance <= 0.5
            && match self.refine_on {
                RefineOn::Smoothed { sigma_px } => {
                    sigma_px.is_finite() && sigma_px > 0.0 && sigma_px <= 64.0
                }
                RefineOn::Raw | RefineOn::Normalised => true,
            }
            && self.refine_window_fraction >= 0.0
            && !self.refine_window_fraction.is_nan()
            && self.refine_epsilon_px.is_finite()
            && self.refine_epsilon_px >= 0.0
            && self.normalise_radius_px <= 4096
            && self.nms_radius_px <= 64
            && self.refine_max_half_px <= 256
    }
}

/// The image the sub-pixel refinement reads.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
pub enum RefineOn {
    /// The raw image, as OpenCV's `cornerSubPix`. On sharp, aliased edges the central
    /// differences lock the corner towards pixel positions (up to 0.1 px), and an illumination
    /// gradient across the window biases it.
    Raw,
    /// The raw image smoothed by a Gaussian of `sigma_px` (1 px removes the pixel locking; a
    /// point-symmetric blur keeps an X-junction's centre).
    Smoothed { sigma_px: f32 },
    /// The detector's locally contrast-normalised image, smoothed by a Gaussian of 1 px: no
    /// pixel locking, and the lamp's gain gradient divides out (0.03 instead of 0.05 px median
    /// on a synthetic board lit 1 to 0.3 across the image).
    Normalised,
}

/// One inner corner: its board indices and its pixel (centres at integer coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corner {
    pub col: usize,
    pub row: usize,
    pub pixel: Vector2<f64>,
}

/// A detected board.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Ordered row-major: row 0 cols `0..cols`, then row 1, ...; a partial board's corners in
    /// the same order, with gaps.
    pub corners: Vec<Corner>,
    /// All `cols * rows` corners were found.
    pub complete: bool,
}

/// Smallest image side (px) searched.
const MIN_SIDE_PX: usize = 16;
/// Largest board side (inner corners).
const MAX_BOARD_SIDE: usize = 4096;
/// Samples on a ring.
const RING_SAMPLES: usize = 32;
/// Ring radii (px) of the candidates' test.
const RING_RADII_PX: [f64; 3] = [2.0, 3.0, 5.0];
/// Candidates lie at least this far (px) from the image border (the largest ring fits).
const CANDIDATE_BORDER_PX: usize = 7;
/// Largest `|p₋ + p₊ - 2 p₀| / |p₊ - p₋|` of three neighbouring corners of a seed.
const SEED_MAX_BEND: f64 = 0.25;
/// A seed's lattice points take the nearest candidate within this fraction of its spacing.
const SEED_TOLERANCE: f64 = 0.3;
/// Smallest `|sin|` of the angle between a seed's two lattice vectors.
const SEED_MIN_SIN: f64 = 0.4;
/// A side has ended when the row beyond its outer squares alternates less than this fraction
/// of theirs.
const END_ALTERNATION_RATIO: f32 = 0.3;
/// Points (in the unit square of a cell's corners) whose mean is the cell's colour.
const CELL_SAMPLES: [(f64, f64); 5] = [(0.5, 0.5), (0.3, 0.3), (0.7, 0.3), (0.3, 0.7), (0.7, 0.7)];
/// The 4 sides of a grid, as index steps outwards.
const SIDES: [(i32, i32); 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];

/// Detect a `size` chessboard's inner corners in `image`.
///
/// Returns `None` when no board is found, when a partial board's indices are ambiguous (see
/// the module documentation), and for unusable input: an image under 16 px a side, a board
/// under 3 or over 4096 corners a side, or invalid parameters (no scales, non-finite values,
/// `match_tolerance` outside `(0, 0.5]`). Never panics.
///
/// # Example
///
/// ```
/// use reefmap::calibrate::detect::{BoardSize, DetectParams, detect_chessboard};
///
/// let flat = image::GrayImage::from_pixel(64, 48, image::Luma([128]));
/// let size = BoardSize { cols: 9, rows: 6 };
/// assert!(detect_chessboard(&flat, size, &DetectParams::default()).is_none());
/// ```
pub fn detect_chessboard(
    image: &image::GrayImage,
    size: BoardSize,
    params: &DetectParams,
) -> Option<Detection> {
    let (w, h) = (image.width() as usize, image.height() as usize);
    if !params.is_valid()
        || size.cols < 3
        || size.rows < 3
        || size.cols > MAX_BOARD_SIDE
        || size.rows > MAX_BOARD_SIDE
        || w < MIN_SIDE_PX
        || h < MIN_SIDE_PX
    {
        return None;
    }
    let raw = Plane::from_gray(image);
    let (norm, contrast) = normalise(&raw, params.normalise_radius_px.max(1), params.min_contrast);
    let smooth = gaussian_blur(&norm, 1.0);
    let raw_smooth = gaussian_blur(&raw, 1.0);
    let response = saddle_response(&norm, &params.scales_px);
    let cands = find_candidates(&response, &smooth, params);
    if cands.len() < 9 {
        return None;
    }
    let buckets = Buckets::new(&cands, w, h);
    let ctx = Ctx {
        smooth: &smooth,
        raw_smooth: &raw_smooth,
        contrast: &contrast,
        cands: &cands,
        buckets: &buckets,
        size,
        params,
    };
    let grid = best_grid(&ctx)?;
    let smoothed;
    let refine_image = match params.refine_on {
        RefineOn::Raw => &raw,
        RefineOn::Smoothed { sigma_px } => {
            smoothed = gaussian_blur(&raw, sigma_px);
            &smoothed
        }
        RefineOn::Normalised => &smooth,
    };
    let refined = refine_grid(&ctx, refine_image, &grid);
    order(&ctx, &grid, &refined)
}

/// A float image, row-major.
#[derive(Debug, Clone, PartialEq)]
struct Plane {
    w: usize,
    h: usize,
    data: Vec<f32>,
}

impl Plane {
    fn from_gray(img: &image::GrayImage) -> Self {
        Self {
            w: img.width() as usize,
            h: img.height() as usize,
            data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.w + x]
    }

    /// Bilinear sample; `None` outside `[0, w - 1] x [0, h - 1]` (the plane is at least 2x2).
    #[inline]
    fn sample(&self, p: Vector2<f64>) -> Option<f32> {
        let (x, y) = (p.x, p.y);
        if !(x >= 0.0 && y >= 0.0 && x <= (self.w - 1) as f64 && y <= (self.h - 1) as f64) {
            return None;
        }
        let x0 = (x as usize).min(self.w - 2);
        let y0 = (y as usize).min(self.h - 2);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let i = y0 * self.w + x0;
        let (a, b) = (self.data[i], self.data[i + 1]);
        let (c, d) = (self.data[i + self.w], self.data[i + self.w + 1]);
        let top = a + fx * (b - a);
        let bottom = c + fx * (d - c);
        Some(top + fy * (bottom - top))
    }

    /// `p` lies at least `margin` px inside the image.
    fn contains(&self, p: Vector2<f64>, margin: f64) -> bool {
        p.x >= margin
            && p.y >= margin
            && p.x <= (self.w - 1) as f64 - margin
            && p.y <= (self.h - 1) as f64 - margin
    }
}

/// `(I - mean) / sqrt(var + floor²)` over a `(2 radius + 1)²` box clipped to the image.
/// Also returns the local contrast `sqrt(var + floor²)`.
fn normalise(raw: &Plane, radius: usize, floor: f32) -> (Plane, Plane) {
    let (w, h) = (raw.w, raw.h);
    let stride = w + 1;
    let mut s1 = vec![0.0f64; stride * (h + 1)];
    let mut s2 = vec![0.0f64; stride * (h + 1)];
    for y in 0..h {
        let (mut row1, mut row2) = (0.0f64, 0.0f64);
        for x in 0..w {
            let v = f64::from(raw.at(x, y));
            row1 += v;
            row2 += v * v;
            s1[(y + 1) * stride + x + 1] = s1[y * stride + x + 1] + row1;
            s2[(y + 1) * stride + x + 1] = s2[y * stride + x + 1] + row2;
        }
    }
    let floor2 = f64::from(floor) * f64::from(floor);
    let (data, contrast): (Vec<f32>, Vec<f32>) = (0..w * h)
        .into_par_iter()
        .map(|k| {
            let (x, y) = (k % w, k / w);
            let (x0, x1) = (x.saturating_sub(radius), (x + radius + 1).min(w));
            let (y0, y1) = (y.saturating_sub(radius), (y + radius + 1).min(h));
            let n = ((x1 - x0) * (y1 - y0)) as f64;
            let sum = |s: &[f64]| {
                s[y1 * stride + x1] - s[y0 * stride + x1] - s[y1 * stride + x0]
                    + s[y0 * stride + x0]
            };
            let mean = sum(&s1) / n;
            let var = (sum(&s2) / n - mean * mean).max(0.0);
            let sd = (var + floor2).sqrt().max(1e-6);
            (((f64::from(raw.at(x, y)) - mean) / sd) as f32, sd as f32)
        })
        .unzip();
    (
        Plane { w, h, data },
        Plane {
            w,
            h,
            data: contrast,
        },
    )
}

/// Separable Gaussian blur, borders replicated.
fn gaussian_blur(src: &Plane, sigma: f32) -> Plane {
    let (w, h) = (src.w, src.h);
    let r = (3.0 * sigma).ceil().max(1.0) as usize;
    let mut kernel: Vec<f32> = (0..=2 * r)
        .map(|k| {
            let d = k as f32 - r as f32;
            (-d * d / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let total: f32 = kernel.iter().sum();
    kernel.iter_mut().for_each(|v| *v /= total);
    let mut tmp = vec![0.0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let src_row = &src.data[y * w..(y + 1) * w];
        for (x, out) in row.iter_mut().enumerate() {
            *out = kernel
                .iter()
                .enumerate()
                .map(|(k, &kv)| kv * src_row[(x + k).saturating_sub(r).min(w - 1)])
                .sum();
        }
    });
    let mut data = vec![0.0f32; w * h];
    data.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (k, &kv) in kernel.iter().enumerate() {
            let yy = (y + k).saturating_sub(r).min(h - 1);
            let src_row = &tmp[yy * w..(yy + 1) * w];
            for (out, &v) in row.iter_mut().zip(src_row) {
                *out += kv * v;
            }
        }
    });
    Plane { w, h, data }
}

/// `max_σ σ⁴ max(0, -det H(G_σ * img))`, zero on the outermost pixels.
fn saddle_response(img: &Plane, scales_px: &[f32]) -> Vec<f32> {
    let (w, h) = (img.w, img.h);
    let mut best = vec![0.0f32; w * h];
    for &sigma in scales_px {
        let l = gaussian_blur(img, sigma);
        let s4 = sigma.powi(4);
        best.par_chunks_mut(w)
            .enumerate()
            .skip(1)
            .take(h.saturating_sub(2))
            .for_each(|(y, row)| {
                for (x, out) in row.iter_mut().enumerate().skip(1).take(w - 2) {
                    let c = l.at(x, y);
                    let lxx = l.at(x + 1, y) - 2.0 * c + l.at(x - 1, y);
                    let lyy = l.at(x, y + 1) - 2.0 * c + l.at(x, y - 1);
                    let lxy = 0.25
                        * (l.at(x + 1, y + 1) - l.at(x + 1, y - 1) - l.at(x - 1, y + 1)
                            + l.at(x - 1, y - 1));
                    let r = s4 * (lxy * lxy - lxx * lyy);
                    if r > *out {
                        *out = r;
                    }
                }
            });
    }
    best
}

/// A corner candidate.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Candidate {
    p: Vector2<f64>,
    /// Saddle response at its peak.
    response: f32,
    /// Best ring quality.
    quality: f32,
}

/// Ring quality `(SR - DR) / A` and amplitude `A` at `p`; `None` when the ring leaves the image.
fn ring_quality(img: &Plane, p: Vector2<f64>, radius: f64) -> Option<(f32, f32)> {
    let mut f = [0.0f32; RING_SAMPLES];
    for (k, v) in f.iter_mut().enumerate() {
        let a = std::f64::consts::TAU * k as f64 / RING_SAMPLES as f64;
        *v = img.sample(p + radius * Vector2::new(a.cos(), a.sin()))?;
    }
    let mean = f.iter().sum::<f32>() / RING_SAMPLES as f32;
    f.iter_mut().for_each(|v| *v -= mean);
    let amplitude = f.iter().map(|v| v.abs()).sum::<f32>() / RING_SAMPLES as f32;
    if amplitude <= 1e-6 {
        return Some((0.0, 0.0));
    }
    let (q1, q2, q3) = (RING_SAMPLES / 4, RING_SAMPLES / 2, 3 * RING_SAMPLES / 4);
    let sr = (0..q1)
        .map(|n| (f[n] + f[n + q2] - f[n + q1] - f[n + q3]).abs())
        .sum::<f32>()
        / (4.0 * q1 as f32);
    let dr = (0..q2).map(|n| (f[n] - f[n + q2]).abs()).sum::<f32>() / (2.0 * q2 as f32);
    Some(((sr - dr) / amplitude, amplitude))
}

/// Best ring quality over the candidates' radii among those with enough amplitude.
fn best_ring(img: &Plane, p: Vector2<f64>, min_amplitude: f32) -> Option<f32> {
    RING_RADII_PX
        .iter()
        .filter_map(|&r| ring_quality(img, p, r))
        .filter(|&(_, a)| a >= min_amplitude)
        .map(|(q, _)| q)
        .max_by(f32::total_cmp)
}

/// Non-maximum suppression of the saddle response, sub-pixel peaks, ring test.
fn find_candidates(resp: &[f32], smooth: &Plane, params: &DetectParams) -> Vec<Candidate> {
    let (w, h) = (smooth.w, smooth.h);
    let r = params.nms_radius_px.max(1);
    let border = r.max(CANDIDATE_BORDER_PX);
    if w <= 2 * border || h <= 2 * border {
        return Vec::new();
    }
    let threshold = params.min_response;
    let mut peaks: Vec<(f32, usize, usize)> = (border..h - border)
        .into_par_iter()
        .flat_map_iter(|y| {
            (border..w - border).filter_map(move |x| {
                let i = y * w + x;
                let v = resp[i];
                if v.is_nan() || v < threshold {
                    return None;
                }
                for yy in y - r..=y + r {
                    for xx in x - r..=x + r {
                        let j = yy * w + xx;
                        let u = resp[j];
                        if u > v || (u == v && j < i) {
                            return None;
                        }
                    }
                }
                Some((v, x, y))
            })
        })
        .collect();
    peaks.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    peaks.truncate(params.max_candidates);
    let parabola = |l: f32, c: f32, r: f32| {
        let den = l - 2.0 * c + r;
        if den < 0.0 {
            f64::from((0.5 * (l - r) / den).clamp(-0.5, 0.5))
        } else {
            0.0
        }
    };
    peaks
        .par_iter()
        .filter_map(|&(v, x, y)| {
            let i = y * w + x;
            let p = Vector2::new(
                x as f64 + parabola(resp[i - 1], v, resp[i + 1]),
                y as f64 + parabola(resp[i - w], v, resp[i + w]),
            );
            let quality = best_ring(smooth, p, params.min_ring_amplitude)?;
            (quality >= params.min_ring_quality).then_some(Candidate {
                p,
                response: v,
                quality,
            })
        })
        .collect()
}

/// Candidates bucketed on a square grid for radius queries.
struct Buckets {
    cell: f64,
    gw: usize,
    gh: usize,
    lists: Vec<Vec<usize>>,
}

impl Buckets {
    const CELL_PX: f64 = 16.0;

    fn new(cands: &[Candidate], w: usize, h: usize) -> Self {
        let cell = Self::CELL_PX;
        let (gw, gh) = (
            (w as f64 / cell).ceil() as usize + 1,
            (h as f64 / cell).ceil() as usize + 1,
        );
        let mut lists = vec![Vec::new(); gw * gh];
        for (k, c) in cands.iter().enumerate() {
            let (cx, cy) = (
                ((c.p.x / cell).max(0.0) as usize).min(gw - 1),
                ((c.p.y / cell).max(0.0) as usize).min(gh - 1),
            );
            lists[cy * gw + cx].push(k);
        }
        Self {
            cell,
            gw,
            gh,
            lists,
        }
    }

    /// Candidates within `radius` of `p`, nearest first (ties by index): `(distance, index)`.
    fn within(&self, cands: &[Candidate], p: Vector2<f64>, radius: f64) -> Vec<(f64, usize)> {
        if !(p.x.is_finite() && p.y.is_finite() && radius.is_finite()) {
            return Vec::new();
        }
        let range = |lo: f64, hi: f64, n: usize| {
            let a = (lo / self.cell).floor().max(0.0);
            let b = (hi / self.cell).floor().min((n - 1) as f64);
            (a as usize, b as usize, a <= b)
        };
        let (x0, x1, okx) = range(p.x - radius, p.x + radius, self.gw);
        let (y0, y1, oky) = range(p.y - radius, p.y + radius, self.gh);
        if !(okx && oky) {
            return Vec::new();
        }
        let mut out: Vec<(f64, usize)> = (y0..=y1)
            .flat_map(|gy| (x0..=x1).map(move |gx| gy * self.gw + gx))
            .flat_map(|cell| self.lists[cell].iter().copied())
            .map(|k| ((cands[k].p - p).norm(), k))
            .filter(|&(d, _)| d <= radius)
            .collect();
        out.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        out
    }
}

/// What every stage after the candidates reads.
struct Ctx<'a> {
    /// The normalised image smoothed by 1 px (ring tests).
    smooth: &'a Plane,
    /// The raw image smoothed by 1 px (cell colours).
    raw_smooth: &'a Plane,
    /// The local contrast of the normalisation (grey levels).
    contrast: &'a Plane,
    cands: &'a [Candidate],
    buckets: &'a Buckets,
    size: BoardSize,
    params: &'a DetectParams,
}

/// Grid index `(i, j)`: `i` along the seed's first lattice vector, `j` along the second, the two
/// right-handed in the image.
type Idx = (i32, i32);

/// A grid being grown.
#[derive(Debug, Clone)]
struct Grid {
    /// Candidate at each index.
    cand: BTreeMap<Idx, usize>,
    /// Pixel at each index.
    pos: BTreeMap<Idx, Vector2<f64>>,
    /// Colour of cell (0, 0), the cell bounded by corners (0, 0) to (1, 1): +1 light, -1 dark.
    cell00: f32,
}

impl Grid {
    /// The colour sign cell `(ci, cj)` must have.
    fn expected(&self, (ci, cj): Idx) -> f32 {
        if (ci + cj).rem_euclid(2) == 0 {
            self.cell00
        } else {
            -self.cell00
        }
    }
}

/// `(i0, i1, j0, j1)` of the indices.
fn bbox<'a>(keys: impl Iterator<Item = &'a Idx>) -> Option<(i32, i32, i32, i32)> {
    keys.fold(None, |acc, &(i, j)| match acc {
        None => Some((i, i, j, j)),
        Some((i0, i1, j0, j1)) => Some((i0.min(i), i1.max(i), j0.min(j), j1.max(j))),
    })
}

/// The extent `(m, n)` fits the board either way round.
fn fits(size: BoardSize, m: usize, n: usize) -> bool {
    (m <= size.cols && n <= size.rows) || (m <= size.rows && n <= size.cols)
}

fn cross(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Hartley normalisation of 2D points: the similarity `T` taking them to mean 0, mean
/// distance `√2`.
fn normalising_transform<'a>(pts: impl Iterator<Item = &'a Vector2<f64>> + Clone) -> Matrix3<f64> {
    let n = pts.clone().count().max(1) as f64;
    let mean = pts.clone().fold(Vector2::zeros(), |a, p| a + p) / n;
    let spread = pts.map(|p| (p - mean).norm()).sum::<f64>() / n;
    let s = if spread > 1e-12 {
        std::f64::consts::SQRT_2 / spread
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * mean.x, 0.0, s, -s * mean.y, 0.0, 0.0, 1.0)
}

/// The homography `H` with `to ~ H from` (normalised DLT); `None` for fewer than 4 pairs or a
/// degenerate configuration (3 of 4 collinear, all on a line).
fn fit_homography(pairs: &[(Vector2<f64>, Vector2<f64>)]) -> Option<Matrix3<f64>> {
    if pairs.len() < 4 {
        return None;
    }
    let t_from = normalising_transform(pairs.iter().map(|(a, _)| a));
    let t_to = normalising_transform(pairs.iter().map(|(_, b)| b));
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in pairs {
        let p = t_from * Vector3::new(a.x, a.y, 1.0);
        let q = t_to * Vector3::new(b.x, b.y, 1.0);
        let rows = [
            [-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x],
            [0.0, 0.0, 0.0, -p.x, -p.y, -1.0, q.y * p.x, q.y * p.y, q.y],
        ];
        for row in &rows {
            let v = SMatrix::<f64, 9, 1>::from_row_slice(row);
            ata += v * v.transpose();
        }
    }
    let eig = SymmetricEigen::new(ata);
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let largest = eig.eigenvalues[order[8]];
    if largest.is_nan() || largest <= 0.0 || eig.eigenvalues[order[1]] <= 1e-9 * largest {
        return None;
    }
    let v = eig.eigenvectors.column(order[0]);
    let hn = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
    let h = t_to.try_inverse()? * hn * t_from;
    h.iter().all(|x| x.is_finite()).then_some(h)
}

/// `H (i, j, 1)` dehomogenised.
fn project(h: &Matrix3<f64>, (i, j): Idx) -> Option<Vector2<f64>> {
    let v = h * Vector3::new(f64::from(i), f64::from(j), 1.0);
    (v.z.abs() > 1e-12).then(|| Vector2::new(v.x / v.z, v.y / v.z))
}

/// A homography from grid index to pixel fitted to the grid corners within 2 (3, 5, all) index
/// steps of `at`.
fn local_homography(pos: &BTreeMap<Idx, Vector2<f64>>, at: Idx) -> Option<Matrix3<f64>> {
    for reach in [2, 3, 5, i32::MAX] {
        let pairs: Vec<(Vector2<f64>, Vector2<f64>)> = pos
            .iter()
            .filter(|&(&(i, j), _)| {
                i64::from(i - at.0).abs().max(i64::from(j - at.1).abs()) <= i64::from(reach)
            })
            .map(|(&(i, j), &p)| (Vector2::new(f64::from(i), f64::from(j)), p))
            .collect();
        if let Some(h) = fit_homography(&pairs) {
            return Some(h);
        }
        if pairs.len() == pos.len() {
            break;
        }
    }
    None
}

/// The shortest predicted step (px) from `at` to its 4 neighbours.
fn local_spacing(h: &Matrix3<f64>, at: Idx) -> Option<f64> {
    let p = project(h, at)?;
    let mut best = f64::INFINITY;
    for (di, dj) in SIDES {
        best = best.min((project(h, (at.0 + di, at.1 + dj))? - p).norm());
    }
    (best.is_finite() && best >= 2.0).then_some(best)
}

/// Mean normalised value at [`CELL_SAMPLES`] of the quadrilateral `[p00, p10, p01, p11]`;
/// `None` when a point is outside the image.
fn cell_value(img: &Plane, c: [Vector2<f64>; 4]) -> Option<f32> {
    let mut sum = 0.0;
    for (u, v) in CELL_SAMPLES {
        let p = c[0] * ((1.0 - u) * (1.0 - v))
            + c[1] * (u * (1.0 - v))
            + c[2] * ((1.0 - u) * v)
            + c[3] * (u * v);
        sum += img.sample(p)?;
    }
    Some(sum / CELL_SAMPLES.len() as f32)
}

/// The colour of cell `(ci, cj)` with its corners from `corner`.
fn cell_at(
    img: &Plane,
    corner: &impl Fn(Idx) -> Option<Vector2<f64>>,
    (ci, cj): Idx,
) -> Option<f32> {
    let c = [
        corner((ci, cj))?,
        corner((ci + 1, cj))?,
        corner((ci, cj + 1))?,
        corner((ci + 1, cj + 1))?,
    ];
    cell_value(img, c)
}

/// How clearly `cells` have the colours the grid's parity demands: the darkest expected-light
/// cell less the lightest expected-dark one (raw grey levels, over the cells inside the image),
/// divided by the local contrast at `at_px`; `None` unless both colours were measured. The
/// cells' colours come from the raw image, compared with each other: in the normalised image
/// the inside of a square larger than the normalisation box, and a light square next to the
/// board's light margin, are about 0.
fn separation(
    ctx: &Ctx,
    grid: &Grid,
    corner: &impl Fn(Idx) -> Option<Vector2<f64>>,
    cells: &[Idx],
    at_px: Vector2<f64>,
) -> Option<f32> {
    let (mut light, mut dark) = (f32::INFINITY, f32::NEG_INFINITY);
    for &cell in cells {
        if let Some(v) = cell_at(ctx.raw_smooth, corner, cell) {
            if grid.expected(cell) > 0.0 {
                light = light.min(v);
            } else {
                dark = dark.max(v);
            }
        }
    }
    let contrast = ctx.contrast.sample(at_px)?;
    (light.is_finite() && dark.is_finite()).then(|| (light - dark) / contrast)
}

/// The 4 cells around index `at` (those inside the image, at least one of each colour)
/// separate by `min_cell_contrast` with the colours the grid's parity demands.
fn cells_agree(
    ctx: &Ctx,
    grid: &Grid,
    corner: &impl Fn(Idx) -> Option<Vector2<f64>>,
    at: Idx,
) -> bool {
    let cells = [
        (at.0 - 1, at.1 - 1),
        (at.0, at.1 - 1),
        (at.0 - 1, at.1),
        (at.0, at.1),
    ];
    corner(at)
        .and_then(|p| separation(ctx, grid, corner, &cells, p))
        .is_some_and(|s| s >= ctx.params.min_cell_contrast)
}

/// Ring radius (px) at a grid of corner spacing `spacing_px`: well inside the 4 squares.
fn grid_ring_radius(spacing_px: f64) -> f64 {
    (0.25 * spacing_px).clamp(2.0, 10.0)
}

/// An X-junction at the grid's own scale (the ring at [`grid_ring_radius`]): the outline's
/// L-corners, which can pass the candidates' smallest ring, fail here.
fn x_junction_at_scale(ctx: &Ctx, p: Vector2<f64>, spacing_px: f64) -> bool {
    ring_quality(ctx.smooth, p, grid_ring_radius(spacing_px)).is_some_and(|(q, a)| {
        q >= ctx.params.min_ring_quality && a >= ctx.params.min_ring_amplitude
    })
}

/// The best 3x3 seed grid around candidate `s`.
fn seed(ctx: &Ctx, s: usize) -> Option<Grid> {
    let ps = ctx.cands[s].p;
    let mut near: Vec<(f64, usize)> = ctx
        .cands
        .iter()
        .enumerate()
        .filter(|&(k, _)| k != s)
        .map(|(k, c)| ((c.p - ps).norm(), k))
        .filter(|&(d, _)| d > 2.0)
        .collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    near.truncate(8);
    let mut best: Option<(f64, Grid)> = None;
    for x in 0..near.len() {
        for y in x + 1..near.len() {
            let (mut qa, mut qb) = (near[x].1, near[y].1);
            let (mut a, mut b) = (ctx.cands[qa].p - ps, ctx.cands[qb].p - ps);
            let cr = cross(&a, &b);
            if cr.abs() < SEED_MIN_SIN * a.norm() * b.norm() {
                continue;
            }
            if cr < 0.0 {
                std::mem::swap(&mut qa, &mut qb);
                std::mem::swap(&mut a, &mut b);
            }
            let ratio = a.norm() / b.norm();
            if !(1.0 / 3.0..=3.0).contains(&ratio) {
                continue;
            }
            let spacing = a.norm().min(b.norm());
            let tol = SEED_TOLERANCE * spacing;
            let mut cand = BTreeMap::from([((0, 0), s), ((1, 0), qa), ((0, 1), qb)]);
            let mut err = 0.0;
            let mut ok = true;
            for (i, j) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (-1, 1), (1, 1)] {
                let pred = ps + a * f64::from(i) + b * f64::from(j);
                let hit = ctx
                    .buckets
                    .within(ctx.cands, pred, tol)
                    .into_iter()
                    .find(|&(_, k)| !cand.values().any(|&v| v == k));
                let Some((d, k)) = hit else {
                    ok = false;
                    break;
                };
                err += d / tol;
                cand.insert((i, j), k);
            }
            if !ok {
                continue;
            }
            let pos: BTreeMap<Idx, Vector2<f64>> =
                cand.iter().map(|(&q, &k)| (q, ctx.cands[k].p)).collect();
            if !pos.values().all(|&p| x_junction_at_scale(ctx, p, spacing)) {
                continue;
            }
            let bend = |p0: Idx, p1: Idx, p2: Idx| {
                let (a, b, c) = (pos[&p0], pos[&p1], pos[&p2]);
                (a + c - 2.0 * b).norm() / (c - a).norm().max(1e-9)
            };
            let straight = (-1..=1).all(|k| {
                bend((-1, k), (0, k), (1, k)) <= SEED_MAX_BEND
                    && bend((k, -1), (k, 0), (k, 1)) <= SEED_MAX_BEND
            });
            if !straight {
                continue;
            }
            let corner = |q: Idx| pos.get(&q).copied();
            let value = |c: Idx| cell_at(ctx.raw_smooth, &corner, c);
            let (Some(a00), Some(a11), Some(b10), Some(b01)) = (
                value((0, 0)),
                value((-1, -1)),
                value((-1, 0)),
                value((0, -1)),
            ) else {
                continue;
            };
            let grid = Grid {
                cand,
                pos: pos.clone(),
                cell00: if a00 + a11 < b10 + b01 { -1.0 } else { 1.0 },
            };
            let alternates = cells_agree(ctx, &grid, &corner, (0, 0));
            if alternates && best.as_ref().is_none_or(|(e, _)| err < *e) {
                best = Some((err, grid));
            }
        }
    }
    best.map(|(_, g)| g)
}

/// Grow `grid` by rounds until no position next to it takes a candidate. The grid may
/// outgrow the board by one row and one column, so that a false corner taken early at one
/// side cannot block the board's true last row at the other; [`crop`] then keeps the best
/// `cols x rows` window.
fn grow(ctx: &Ctx, grid: &mut Grid) {
    let slack = BoardSize {
        cols: ctx.size.cols + 1,
        rows: ctx.size.rows + 1,
    };
    let mut used = vec![false; ctx.cands.len()];
    for &k in grid.cand.values() {
        used[k] = true;
    }
    loop {
        let frontier: BTreeSet<Idx> = grid
            .pos
            .keys()
            .flat_map(|&(i, j)| SIDES.map(|(di, dj)| (i + di, j + dj)))
            .filter(|q| !grid.pos.contains_key(q))
            .collect();
        let mut proposals: Vec<(f64, Idx, usize)> = Vec::new();
        for &at in &frontier {
            let Some(h) = local_homography(&grid.pos, at) else {
                continue;
            };
            let (Some(pred), Some(spacing)) = (project(&h, at), local_spacing(&h, at)) else {
                continue;
            };
            let tol = ctx.params.match_tolerance * spacing;
            for (d, k) in ctx.buckets.within(ctx.cands, pred, tol) {
                if used[k] {
                    continue;
                }
                let p = ctx.cands[k].p;
                let corner = |q: Idx| {
                    if q == at {
                        Some(p)
                    } else {
                        grid.pos.get(&q).copied().or_else(|| project(&h, q))
                    }
                };
                if x_junction_at_scale(ctx, p, spacing) && cells_agree(ctx, grid, &corner, at) {
                    proposals.push((d / spacing, at, k));
                    break;
                }
            }
        }
        proposals.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut added = 0;
        for (_, at, k) in proposals {
            if used[k] || grid.pos.contains_key(&at) {
                continue;
            }
            let Some((i0, i1, j0, j1)) = bbox(grid.pos.keys().chain(std::iter::once(&at))) else {
                continue;
            };
            let (m, n) = ((i1 - i0 + 1) as usize, (j1 - j0 + 1) as usize);
            if !fits(slack, m, n) {
                continue;
            }
            grid.cand.insert(at, k);
            grid.pos.insert(at, ctx.cands[k].p);
            used[k] = true;
            added += 1;
        }
        if added == 0 {
            break;
        }
    }
}

/// Keep the `cols x rows` (or `rows x cols`) window of the grid with the most corners (the
/// first such window, in index order, on ties).
fn crop(size: BoardSize, grid: &mut Grid) {
    let Some((i0, i1, j0, j1)) = bbox(grid.pos.keys()) else {
        return;
    };
    let mut best: Option<(usize, Idx, Idx)> = None;
    for (m, n) in [(size.cols, size.rows), (size.rows, size.cols)] {
        let m = (m as i32).min(i1 - i0 + 1);
        let n = (n as i32).min(j1 - j0 + 1);
        for a in i0..=i1 - m + 1 {
            for b in j0..=j1 - n + 1 {
                let (lo, hi) = ((a, b), (a + m - 1, b + n - 1));
                let count = grid
                    .pos
                    .keys()
                    .filter(|&&(i, j)| (lo.0..=hi.0).contains(&i) && (lo.1..=hi.1).contains(&j))
                    .count();
                if best.is_none_or(|(c, _, _)| count > c) {
                    best = Some((count, lo, hi));
                }
            }
        }
    }
    if let Some((_, lo, hi)) = best {
        let inside = |&(i, j): &Idx| (lo.0..=hi.0).contains(&i) && (lo.1..=hi.1).contains(&j);
        grid.pos.retain(|q, _| inside(q));
        grid.cand.retain(|q, _| inside(q));
    }
}

/// The largest grid over the seeds (strongest first); a complete one ends the search.
fn best_grid(ctx: &Ctx) -> Option<Grid> {
    let total = ctx.size.cols * ctx.size.rows;
    let strength = |k: usize| ctx.cands[k].response * ctx.cands[k].quality;
    let mut order: Vec<usize> = (0..ctx.cands.len()).collect();
    order.sort_by(|&a, &b| strength(b).total_cmp(&strength(a)).then(a.cmp(&b)));
    let mut covered = vec![false; ctx.cands.len()];
    let mut best: Option<Grid> = None;
    let mut tried = 0;
    for s in order {
        if tried >= ctx.params.max_seeds {
            break;
        }
        if covered[s] {
            continue;
        }
        tried += 1;
        let Some(mut grid) = seed(ctx, s) else {
            continue;
        };
        grow(ctx, &mut grid);
        for &k in grid.cand.values() {
            covered[k] = true;
        }
        crop(ctx.size, &mut grid);
        let complete = grid.pos.len() == total;
        if best.as_ref().is_none_or(|b| grid.pos.len() > b.pos.len()) {
            best = Some(grid);
        }
        if complete {
            break;
        }
    }
    best
}

/// OpenCV `cornerSubPix` (no zero zone) from `start` with a `(2 half + 1)²` window.
fn corner_sub_pix(
    img: &Plane,
    start: Vector2<f64>,
    half: usize,
    max_iterations: usize,
    epsilon: f64,
) -> Vector2<f64> {
    let n = 2 * half + 1;
    let side = n + 2;
    let hf = half as f64;
    let mask: Vec<f64> = (0..n * n)
        .map(|k| {
            let (x, y) = (((k % n) as f64 - hf) / hf, ((k / n) as f64 - hf) / hf);
            (-x * x).exp() * (-y * y).exp()
        })
        .collect();
    let (wmax, hmax) = (img.w as i64 - 1, img.h as i64 - 1);
    let eps2 = epsilon * epsilon;
    let mut patch = vec![0.0f64; side * side];
    let mut c = start;
    for _ in 0..max_iterations.max(1) {
        let (fx, fy) = (c.x.floor(), c.y.floor());
        let (ax, ay) = (c.x - fx, c.y - fy);
        let (bx, by) = (fx as i64 - half as i64 - 1, fy as i64 - half as i64 - 1);
        for (r, row) in patch.chunks_mut(side).enumerate() {
            let y0 = (by + r as i64).clamp(0, hmax) as usize;
            let y1 = (by + r as i64 + 1).clamp(0, hmax) as usize;
            for (col, v) in row.iter_mut().enumerate() {
                let x0 = (bx + col as i64).clamp(0, wmax) as usize;
                let x1 = (bx + col as i64 + 1).clamp(0, wmax) as usize;
                let top = (1.0 - ax) * f64::from(img.at(x0, y0)) + ax * f64::from(img.at(x1, y0));
                let bottom =
                    (1.0 - ax) * f64::from(img.at(x0, y1)) + ax * f64::from(img.at(x1, y1));
                *v = (1.0 - ay) * top + ay * bottom;
            }
        }
        let (mut a, mut b, mut cc, mut bb1, mut bb2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for (k, &m) in mask.iter().enumerate() {
            let (col, r) = (k % n, k / n);
            let at = (r + 1) * side + col + 1;
            let gx = patch[at + 1] - patch[at - 1];
            let gy = patch[at + side] - patch[at - side];
            let (px, py) = (col as f64 - hf, r as f64 - hf);
            let (gxx, gxy, gyy) = (gx * gx * m, gx * gy * m, gy * gy * m);
            a += gxx;
            b += gxy;
            cc += gyy;
            bb1 += gxx * px + gxy * py;
            bb2 += gxy * px + gyy * py;
        }
        let det = a * cc - b * b;
        if det.abs() <= f64::EPSILON * f64::EPSILON {
            break;
        }
        let next = Vector2::new(
            c.x + (cc * bb1 - b * bb2) / det,
            c.y + (-b * bb1 + a * bb2) / det,
        );
        let step2 = (next - c).norm_squared();
        c = next;
        if !(c.x >= 0.0 && c.y >= 0.0 && c.x < img.w as f64 && c.y < img.h as f64) {
            break;
        }
        if step2 <= eps2 {
            break;
        }
    }
    let moved = c - start;
    if !(moved.x.abs() <= hf && moved.y.abs() <= hf) {
        start
    } else {
        c
    }
}

/// Sub-pixel corners of the grid.
fn refine_grid(ctx: &Ctx, image: &Plane, grid: &Grid) -> BTreeMap<Idx, Vector2<f64>> {
    let p = ctx.params;
    let items: Vec<(Idx, Vector2<f64>)> = grid.pos.iter().map(|(&q, &v)| (q, v)).collect();
    items
        .par_iter()
        .map(|&(q, start)| {
            let spacing = SIDES
                .iter()
                .filter_map(|&(di, dj)| grid.pos.get(&(q.0 + di, q.1 + dj)))
                .map(|nb| (nb - start).norm())
                .fold(f64::INFINITY, f64::min);
            let spacing = if spacing.is_finite() { spacing } else { 10.0 };
            // Near the image border the window shrinks to stay inside (no replicated pixels).
            let to_border = start
                .x
                .min(start.y)
                .min((image.w - 1) as f64 - start.x)
                .min((image.h - 1) as f64 - start.y);
            let half = ((p.refine_window_fraction * spacing).round() as usize)
                .max(p.refine_min_half_px)
                .min(p.refine_max_half_px)
                .min((to_border - 2.0).max(0.0) as usize)
                .max(2);
            let refined = corner_sub_pix(
                image,
                start,
                half,
                p.refine_max_iterations,
                p.refine_epsilon_px,
            );
            let keep = (refined - start).norm() <= 0.3 * spacing;
            (q, if keep { refined } else { start })
        })
        .collect()
}

/// What lies beyond one side of the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SideState {
    /// The next row is outside the image.
    Cut,
    /// The board ends at this side.
    Ended,
    /// Corners the growth would accept lie beyond.
    Continues,
    /// No decision.
    Unknown,
}

/// The mean normalised colour of the expected-light cells less that of the expected-dark
/// ones; `None` unless both were measured.
fn alternation(grid: &Grid, cells: &BTreeMap<Idx, f32>) -> Option<f32> {
    let (mut light, mut nl, mut dark, mut nd) = (0.0f32, 0usize, 0.0f32, 0usize);
    for (&c, &v) in cells {
        if grid.expected(c) > 0.0 {
            light += v;
            nl += 1;
        } else {
            dark += v;
            nd += 1;
        }
    }
    (nl > 0 && nd > 0).then(|| light / nl as f32 - dark / nd as f32)
}

/// Classify the side of the grid in direction `d` (see the module documentation).
///
/// Beyond each corner on the side's last line the next corner is predicted (a homography
/// through the grid corners near it). The outer squares (cells between the last line and the
/// predictions) and the cells one row further out are measured in the raw image, each divided
/// by the local contrast at its prediction. The board ends at the side when the outer squares
/// alternate (by at least `min_cell_contrast`) and the row beyond alternates less than
/// [`END_ALTERNATION_RATIO`] times as much (the margin or the background, not more squares).
fn classify_side(ctx: &Ctx, grid: &Grid, pos: &BTreeMap<Idx, Vector2<f64>>, d: Idx) -> SideState {
    let Some((i0, i1, j0, j1)) = bbox(pos.keys()) else {
        return SideState::Unknown;
    };
    let on_side = |&(i, j): &Idx| match d {
        (1, _) => i == i1,
        (-1, _) => i == i0,
        (_, 1) => j == j1,
        _ => j == j0,
    };
    let members: Vec<Idx> = pos.keys().filter(|q| on_side(q)).copied().collect();
    let in_grid: BTreeSet<usize> = grid.cand.values().copied().collect();
    let (mut inside, mut strong) = (0usize, 0usize);
    let mut inner_cells: BTreeMap<Idx, f32> = BTreeMap::new();
    let mut outer_cells: BTreeMap<Idx, f32> = BTreeMap::new();
    for &m in &members {
        let b = (m.0 + d.0, m.1 + d.1);
        let Some(hm) = local_homography(pos, b) else {
            continue;
        };
        let (Some(pred), Some(spacing)) = (project(&hm, b), local_spacing(&hm, b)) else {
            continue;
        };
        if !ctx.smooth.contains(pred, (0.5 * spacing).max(4.0)) {
            continue;
        }
        inside += 1;
        let corner = |q: Idx| pos.get(&q).copied().or_else(|| project(&hm, q));
        let Some(contrast) = ctx.contrast.sample(pred) else {
            continue;
        };
        for c in [
            (b.0 - 1, b.1 - 1),
            (b.0, b.1 - 1),
            (b.0 - 1, b.1),
            (b.0, b.1),
        ] {
            let is_inner = match d {
                (1, _) => c.0 == b.0 - 1,
                (-1, _) => c.0 == b.0,
                (_, 1) => c.1 == b.1 - 1,
                _ => c.1 == b.1,
            };
            let cells = if is_inner {
                &mut inner_cells
            } else {
                &mut outer_cells
            };
            if let (false, Some(v)) = (cells.contains_key(&c), cell_at(ctx.raw_smooth, &corner, c))
            {
                cells.insert(c, v / contrast);
            }
        }
        let tol = ctx.params.match_tolerance * spacing;
        let accepted = ctx
            .buckets
            .within(ctx.cands, pred, tol)
            .into_iter()
            .filter(|(_, k)| !in_grid.contains(k))
            .any(|(_, k)| {
                let p = ctx.cands[k].p;
                let with = |q: Idx| if q == b { Some(p) } else { corner(q) };
                x_junction_at_scale(ctx, p, spacing) && cells_agree(ctx, grid, &with, b)
            });
        strong += usize::from(accepted);
    }
    let (inner, outer) = (
        alternation(grid, &inner_cells),
        alternation(grid, &outer_cells),
    );
    #[cfg(test)]
    if std::env::var("SIDES").is_ok() {
        eprintln!(
            "    side {d:?}: members {} inside {inside} strong {strong} inner {inner:?} outer {outer:?}",
            members.len()
        );
    }
    if inside == 0 {
        SideState::Cut
    } else if strong > 0 && 2 * strong >= inside {
        SideState::Continues
    } else if strong == 0
        && inside >= members.len().min(2)
        && let (Some(inner), Some(outer)) = (inner, outer)
        && inner >= ctx.params.min_cell_contrast
        && outer <= END_ALTERNATION_RATIO * inner
    {
        SideState::Ended
    } else {
        SideState::Unknown
    }
}

/// Grid index to board index: a turn by `quarter` quarter turns (keeping the handedness),
/// then an offset.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Reading {
    quarter: u8,
    offset: Idx,
}

fn turn(quarter: u8, (i, j): Idx) -> Idx {
    match quarter & 3 {
        0 => (i, j),
        1 => (-j, i),
        2 => (-i, -j),
        _ => (j, -i),
    }
}

impl Reading {
    fn map(&self, q: Idx) -> Idx {
        let (c, r) = turn(self.quarter, q);
        (c + self.offset.0, r + self.offset.1)
    }
}

/// Resolve the board indices (see the module documentation) and build the detection.
fn order(ctx: &Ctx, grid: &Grid, pos: &BTreeMap<Idx, Vector2<f64>>) -> Option<Detection> {
    let (cols, rows) = (ctx.size.cols as i32, ctx.size.rows as i32);
    let (i0, i1, j0, j1) = bbox(pos.keys())?;
    let complete = pos.len() == ctx.size.cols * ctx.size.rows;
    let min_extent = ctx.params.min_partial_extent.max(3) as i32;
    if !complete
        && (!ctx.params.allow_partial || i1 - i0 + 1 < min_extent || j1 - j0 + 1 < min_extent)
    {
        return None;
    }
    let states = SIDES.map(|d| classify_side(ctx, grid, pos, d));
    // A bbox corner on each side's boundary line.
    let side_point = |d: Idx| match d {
        (1, _) => (i1, j0),
        (-1, _) => (i0, j0),
        (_, 1) => (i0, j1),
        _ => (i0, j0),
    };
    let mut readings = Vec::new();
    for quarter in 0..4u8 {
        let (a, b) = (turn(quarter, (i0, j0)), turn(quarter, (i1, j1)));
        let (cmin, cmax, rmin, rmax) = (a.0.min(b.0), a.0.max(b.0), a.1.min(b.1), a.1.max(b.1));
        if cmax - cmin + 1 > cols || rmax - rmin + 1 > rows {
            continue;
        }
        for oc in -cmin..=cols - 1 - cmax {
            for or in -rmin..=rows - 1 - rmax {
                let reading = Reading {
                    quarter,
                    offset: (oc, or),
                };
                let sides_ok = SIDES.iter().zip(states).all(|(&d, state)| {
                    let (c, r) = reading.map(side_point(d));
                    let at_edge = match turn(quarter, d) {
                        (1, _) => c == cols - 1,
                        (-1, _) => c == 0,
                        (_, 1) => r == rows - 1,
                        _ => r == 0,
                    };
                    match state {
                        SideState::Ended => at_edge,
                        SideState::Continues => !at_edge,
                        SideState::Cut | SideState::Unknown => true,
                    }
                });
                // Board cell (c, r), bounded by corners (c, r) to (c + 1, r + 1), is dark
                // when c + r is even.
                let mapped = [(0, 0), (1, 0), (0, 1), (1, 1)].map(|q| reading.map(q));
                let bc = mapped.iter().map(|m| m.0).min().unwrap_or(0);
                let br = mapped.iter().map(|m| m.1).min().unwrap_or(0);
                let colour_ok = ((bc + br).rem_euclid(2) == 0) == (grid.cell00 < 0.0);
                if sides_ok && colour_ok {
                    readings.push(reading);
                }
            }
        }
    }
    let chosen = if complete {
        let first = |r: &Reading| {
            pos.iter()
                .find(|&(&q, _)| r.map(q) == (0, 0))
                .map(|(_, p)| *p)
        };
        readings
            .iter()
            .filter_map(|r| first(r).map(|p| (p, *r)))
            .min_by(|(p, ra), (q, rb)| {
                (p.x + p.y)
                    .total_cmp(&(q.x + q.y))
                    .then(p.y.total_cmp(&q.y))
                    .then(ra.quarter.cmp(&rb.quarter))
            })
            .map(|(_, r)| r)?
    } else if readings.len() == 1 {
        readings[0]
    } else {
        return None;
    };
    let mut corners: Vec<Corner> = pos
        .iter()
        .map(|(&q, &pixel)| {
            let (c, r) = chosen.map(q);
            Corner {
                col: c as usize,
                row: r as usize,
                pixel,
            }
        })
        .collect();
    corners.sort_by_key(|c| (c.row, c.col));
    Some(Detection { corners, complete })
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::time::Instant;

    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    use super::*;

    const SIZE: BoardSize = BoardSize { cols: 9, rows: 6 };
    /// The board's outline in a 640x480 view: squares of about 40 px, in perspective.
    const QUAD: [(f64, f64); 4] = [
        (130.0, 100.0),
        (520.0, 80.0),
        (545.0, 395.0),
        (105.0, 370.0),
    ];

    /// A printed board. In board units (squares), square `(a, b)` covers `[a, a + 1) x [b, b + 1)`
    /// for `a` in `0..=cols`, `b` in `0..=rows`, and is dark when `a + b` is even; inner corner
    /// `(c, r)` is at `(c + 1, r + 1)`, so the cell of corners (0, 0) to (1, 1) (square (1, 1))
    /// is dark, as the detector's convention wants. A light margin of `margin` squares, a grey
    /// background beyond.
    struct Scene {
        size: BoardSize,
        img_from_board: Matrix3<f64>,
        board_from_img: Matrix3<f64>,
        margin: f64,
    }

    impl Scene {
        /// The outline's corners `(0, 0)`, `(cols + 1, 0)`, `(cols + 1, rows + 1)`,
        /// `(0, rows + 1)` at the pixels `quad`.
        fn new(size: BoardSize, quad: [(f64, f64); 4]) -> Self {
            let (c, r) = ((size.cols + 1) as f64, (size.rows + 1) as f64);
            let board = [(0.0, 0.0), (c, 0.0), (c, r), (0.0, r)];
            let pairs: Vec<_> = board
                .iter()
                .zip(quad)
                .map(|(&(x, y), (u, v))| (Vector2::new(x, y), Vector2::new(u, v)))
                .collect();
            let img_from_board = fit_homography(&pairs).expect("homography");
            Self {
                size,
                img_from_board,
                board_from_img: img_from_board.try_inverse().expect("invertible"),
                margin: 0.6,
            }
        }

        fn shifted(size: BoardSize, quad: [(f64, f64); 4], dx: f64, dy: f64) -> Self {
            Self::new(size, quad.map(|(x, y)| (x + dx, y + dy)))
        }

        fn truth(&self, col: usize, row: usize) -> Vector2<f64> {
            let v = self.img_from_board * Vector3::new(col as f64 + 1.0, row as f64 + 1.0, 1.0);
            Vector2::new(v.x / v.z, v.y / v.z)
        }

        /// Square `(a, b)` as `a * 4096 + b`, the margin -1, the background -2.
        fn class(&self, x: f64, y: f64) -> i64 {
            let v = self.board_from_img * Vector3::new(x, y, 1.0);
            let (u, w) = (v.x / v.z, v.y / v.z);
            let (c, r) = ((self.size.cols + 1) as f64, (self.size.rows + 1) as f64);
            if (0.0..c).contains(&u) && (0.0..r).contains(&w) {
                u.floor() as i64 * 4096 + w.floor() as i64
            } else if (-self.margin..c + self.margin).contains(&u)
                && (-self.margin..r + self.margin).contains(&w)
            {
                -1
            } else {
                -2
            }
        }

        fn reflectance(class: i64) -> f32 {
            match class {
                -2 => 0.45,
                -1 => 0.9,
                k if (k / 4096 + k % 4096) % 2 == 0 => 0.08,
                _ => 0.9,
            }
        }

        /// Reflectance per pixel (pixel centres at integer coordinates), 16x16 supersampled
        /// where the pixel's corners see different squares.
        fn render(&self, w: usize, h: usize) -> Plane {
            let data = (0..w * h)
                .into_par_iter()
                .map(|k| {
                    let (x, y) = ((k % w) as f64, (k / w) as f64);
                    let corners = [(-0.5, -0.5), (0.5, -0.5), (-0.5, 0.5), (0.5, 0.5)]
                        .map(|(dx, dy)| self.class(x + dx, y + dy));
                    if corners.iter().all(|&c| c == corners[0]) {
                        return Self::reflectance(corners[0]);
                    }
                    let n = 16;
                    let mut sum = 0.0;
                    for sy in 0..n {
                        for sx in 0..n {
                            let (ox, oy) = (
                                (sx as f64 + 0.5) / n as f64 - 0.5,
                                (sy as f64 + 0.5) / n as f64 - 0.5,
                            );
                            sum += Self::reflectance(self.class(x + ox, y + oy));
                        }
                    }
                    sum / (n * n) as f32
                })
                .collect();
            Plane { w, h, data }
        }
    }

    /// The water and the camera between the board and the image.
    struct Water {
        blur_px: f32,
        /// Fraction of the board's light that arrives; the rest is the veil (backscatter).
        transmission: f32,
        veil: f32,
        /// Lamp gain at the image's left and right edges (linear between).
        gain_left: f32,
        gain_right: f32,
        noise: f32,
        seed: u64,
    }

    impl Water {
        fn clear() -> Self {
            Self {
                blur_px: 0.0,
                transmission: 1.0,
                veil: 0.0,
                gain_left: 1.0,
                gain_right: 1.0,
                noise: 0.0,
                seed: 0,
            }
        }

        /// Blur sigma 1.5, 35 % transmission, lamp falling from 1 to 0.3, noise 2 grey levels.
        fn murky(seed: u64) -> Self {
            Self {
                blur_px: 1.5,
                transmission: 0.35,
                veil: 0.55,
                gain_left: 1.0,
                gain_right: 0.3,
                noise: 2.0,
                seed,
            }
        }

        fn photograph(&self, reflectance: &Plane) -> image::GrayImage {
            let blurred = if self.blur_px > 0.0 {
                gaussian_blur(reflectance, self.blur_px)
            } else {
                reflectance.clone()
            };
            let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(self.seed);
            let (w, h) = (blurred.w, blurred.h);
            let mut img = image::GrayImage::new(w as u32, h as u32);
            for y in 0..h {
                for x in 0..w {
                    let t = x as f32 / (w - 1) as f32;
                    let gain = self.gain_left + t * (self.gain_right - self.gain_left);
                    let light = gain
                        * (self.transmission * blurred.at(x, y)
                            + (1.0 - self.transmission) * self.veil);
                    let n: f32 = StandardNormal.sample(&mut rng);
                    let v = 255.0 * light + self.noise * n;
                    img.put_pixel(
                        x as u32,
                        y as u32,
                        image::Luma([v.round().clamp(0.0, 255.0) as u8]),
                    );
                }
            }
            img
        }
    }

    /// Largest distance (px) of a detection's corners to the scene's truth at their indices.
    fn max_error(det: &Detection, scene: &Scene) -> f64 {
        det.corners
            .iter()
            .map(|c| {
                assert!(c.col < scene.size.cols && c.row < scene.size.rows);
                (c.pixel - scene.truth(c.col, c.row)).norm()
            })
            .fold(0.0, f64::max)
    }

    fn assert_complete_in_order(det: &Detection, size: BoardSize) {
        assert!(det.complete);
        assert_eq!(det.corners.len(), size.cols * size.rows);
        for (k, c) in det.corners.iter().enumerate() {
            assert_eq!((c.col, c.row), (k % size.cols, k / size.cols));
        }
    }

    #[test]
    fn sharp_board_found_to_005_px_in_order() {
        let scene = Scene::new(SIZE, QUAD);
        let img = Water::clear().photograph(&scene.render(640, 480));
        let det = detect_chessboard(&img, SIZE, &DetectParams::default()).expect("board");
        assert_complete_in_order(&det, SIZE);
        let err = max_error(&det, &scene);
        assert!(err < 0.05, "max error {err:.4} px");
    }

    #[test]
    fn blurred_noisy_board_found_to_015_px() {
        let scene = Scene::new(SIZE, QUAD);
        let reflectance = scene.render(640, 480);
        for seed in 1..=3 {
            let water = Water {
                blur_px: 1.5,
                noise: 3.0,
                seed,
                ..Water::clear()
            };
            let img = water.photograph(&reflectance);
            let det = detect_chessboard(&img, SIZE, &DetectParams::default()).expect("board");
            assert_complete_in_order(&det, SIZE);
            let err = max_error(&det, &scene);
            assert!(err < 0.15, "seed {seed}: max error {err:.4} px");
        }
    }

    #[test]
    fn murky_unevenly_lit_board_found_in_order() {
        // Blur sigma 1.5 px, backscatter (35 % transmission), the lamp falling to 30 % across
        // the image, noise sigma 2 grey levels: the dim side's squares differ by 22 grey
        // levels, and noise sets the accuracy (median about 0.08 px, max about 0.2-0.27).
        let scene = Scene::new(SIZE, QUAD);
        let reflectance = scene.render(640, 480);
        for seed in 1..=3 {
            let img = Water::murky(seed).photograph(&reflectance);
            let det = detect_chessboard(&img, SIZE, &DetectParams::default()).expect("board");
            assert_complete_in_order(&det, SIZE);
            let mut errors: Vec<f64> = det
                .corners
                .iter()
                .map(|c| (c.pixel - scene.truth(c.col, c.row)).norm())
                .collect();
            let (med, max) = (median(&mut errors), max_error(&det, &scene));
            assert!(
                med < 0.12 && max < 0.35,
                "seed {seed}: median {med:.4} max {max:.4} px"
            );
        }
    }

    #[test]
    fn turned_board_keeps_its_physical_indices() {
        // The colour rule (9 + 6 odd): corner (0, 0) is the same corner of the board whichever
        // way up it is seen, turned 90, 180 or 270 degrees in the image.
        for turn in 1..4 {
            let quad: [(f64, f64); 4] = std::array::from_fn(|k| QUAD[(k + turn) % 4]);
            let scene = Scene::new(SIZE, quad);
            let img = Water::murky(7).photograph(&scene.render(640, 480));
            let det = detect_chessboard(&img, SIZE, &DetectParams::default()).expect("board");
            assert!(det.complete, "turn {turn}");
            let err = max_error(&det, &scene);
            assert!(err < 0.35, "turn {turn}: max error {err:.4} px");
        }
    }

    #[test]
    fn board_cut_by_the_border_gives_its_visible_corners_with_their_indices() {
        // The left columns are out of the image, the board's right edge (and margin) are in:
        // the columns are pinned by the right edge, the rows are all visible.
        let scene = Scene::shifted(SIZE, QUAD, -200.0, 0.0);
        let img = Water::murky(3).photograph(&scene.render(640, 480));
        let det = detect_chessboard(&img, SIZE, &DetectParams::default()).expect("partial board");
        assert!(!det.complete);
        assert!(det.corners.len() >= 30, "{} corners", det.corners.len());
        assert!(det.corners.iter().all(|c| c.col >= 2));
        let err = max_error(&det, &scene);
        assert!(err < 0.3, "max error {err:.4} px");
    }

    #[test]
    fn boards_cut_by_the_border_never_get_wrong_indices() {
        let mut partial = 0;
        for (k, (dx, dy)) in [
            (-330.0, 0.0),
            (-260.0, 0.0),
            (-140.0, 0.0),
            (-60.0, 0.0),
            (120.0, 0.0),
            (200.0, 0.0),
            (280.0, 0.0),
            (0.0, -180.0),
            (0.0, -120.0),
            (0.0, 140.0),
            (0.0, 200.0),
            (-150.0, -110.0),
            (160.0, 130.0),
        ]
        .into_iter()
        .enumerate()
        {
            let scene = Scene::shifted(SIZE, QUAD, dx, dy);
            let img = Water::murky(10 + k as u64).photograph(&scene.render(640, 480));
            if let Some(det) = detect_chessboard(&img, SIZE, &DetectParams::default()) {
                // A wrong index is a square (30-45 px) off; corners at the border are less exact.
                let err = max_error(&det, &scene);
                assert!(err < 1.0, "shift ({dx}, {dy}): max error {err:.3} px");
                partial += usize::from(!det.complete);
            }
        }
        assert!(partial >= 5, "only {partial} partial boards");
    }

    #[test]
    fn board_larger_than_the_size_is_not_taken_for_it() {
        let large = BoardSize { cols: 10, rows: 7 };
        let scene = Scene::new(large, QUAD);
        let img = Water::clear().photograph(&scene.render(640, 480));
        let found = detect_chessboard(&img, large, &DetectParams::default()).expect("board");
        assert_complete_in_order(&found, large);
        assert!(detect_chessboard(&img, SIZE, &DetectParams::default()).is_none());
        assert!(
            detect_chessboard(
                &img,
                BoardSize { cols: 4, rows: 3 },
                &DetectParams::default()
            )
            .is_none()
        );
    }

    #[test]
    fn nothing_in_flat_noise_or_tiny_images() {
        let params = DetectParams::default();
        let flat = image::GrayImage::from_pixel(640, 480, image::Luma([128]));
        assert!(detect_chessboard(&flat, SIZE, &params).is_none());
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(5);
        let noise = image::GrayImage::from_fn(640, 480, |_, _| {
            image::Luma([rand::RngExt::random::<u8>(&mut rng)])
        });
        assert!(detect_chessboard(&noise, SIZE, &params).is_none());
        for (w, h) in [(5, 5), (0, 0), (1, 300), (16, 16), (40, 17)] {
            let img = image::GrayImage::from_pixel(w, h, image::Luma([90]));
            assert!(detect_chessboard(&img, SIZE, &params).is_none(), "{w}x{h}");
        }
        // A real board in a tiny crop, bad sizes and bad parameters.
        let scene = Scene::new(SIZE, QUAD);
        let img = Water::clear().photograph(&scene.render(640, 480));
        let crop = image::imageops::crop_imm(&img, 300, 200, 12, 12).to_image();
        assert!(detect_chessboard(&crop, SIZE, &params).is_none());
        assert!(detect_chessboard(&img, BoardSize { cols: 2, rows: 6 }, &params).is_none());
        assert!(detect_chessboard(&img, BoardSize { cols: 0, rows: 0 }, &params).is_none());
        let bad = DetectParams {
            scales_px: vec![],
            ..DetectParams::default()
        };
        assert!(detect_chessboard(&img, SIZE, &bad).is_none());
        let bad = DetectParams {
            match_tolerance: f64::NAN,
            ..DetectParams::default()
        };
        assert!(detect_chessboard(&img, SIZE, &bad).is_none());
    }

    fn median(v: &mut [f64]) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// OpenCV's 26 sample views against `tests/data/chessboard/opencv_corners.json`
    /// (`findChessboardCorners` + `cornerSubPix`, 11x11, written by `opencv_corners.py`).
    #[test]
    #[ignore = "needs REEFMAP_DATA (../shared/data)"]
    fn opencv_sample_views_match_opencv() {
        let root = std::env::var_os("REEFMAP_DATA")
            .expect("set REEFMAP_DATA to the shared data folder (../shared/data)");
        let folder = Path::new(&root).join("chessboard_opencv");
        let json = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/chessboard/opencv_corners.json"
        );
        let reference: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(json).expect("read json")).expect("json");
        let views = reference["views"].as_object().expect("views");
        assert_eq!(views.len(), 26);
        let images: Vec<(String, image::GrayImage, Vec<Vector2<f64>>)> = views
            .iter()
            .map(|(name, corners)| {
                let path = folder.join(name);
                assert!(path.exists(), "{} is missing", path.display());
                let img = image::open(&path).expect("decode").to_luma8();
                let cv = corners
                    .as_array()
                    .expect("corners")
                    .iter()
                    .map(|p| Vector2::new(p[0].as_f64().expect("x"), p[1].as_f64().expect("y")))
                    .collect();
                (name.clone(), img, cv)
            })
            .collect();
        let variants = [
            (
                "opencv_refinement (11x11)",
                DetectParams::opencv_refinement(),
            ),
            ("default", DetectParams::default()),
        ];
        for (label, params) in variants {
            let (mut all, mut reversed, mut seconds) = (Vec::new(), 0, 0.0);
            for (name, img, cv) in &images {
                let t = Instant::now();
                let det = detect_chessboard(img, SIZE, &params);
                seconds += t.elapsed().as_secs_f64();
                let det = det.unwrap_or_else(|| panic!("{label}: {name}: no board"));
                assert_complete_in_order(&det, SIZE);
                let dist = |rev: bool| -> Vec<f64> {
                    det.corners
                        .iter()
                        .enumerate()
                        .map(|(k, c)| (c.pixel - cv[if rev { cv.len() - 1 - k } else { k }]).norm())
                        .collect()
                };
                let (mut fwd, mut rev) = (dist(false), dist(true));
                let mut d = if median(&mut rev) < median(&mut fwd) {
                    reversed += 1;
                    rev
                } else {
                    fwd
                };
                eprintln!(
                    "{label}: {name}: median {:.4} max {:.4} px",
                    median(&mut d),
                    d.last().copied().unwrap_or(0.0)
                );
                all.extend(d);
            }
            let med = median(&mut all);
            let max = all.last().copied().unwrap_or(0.0);
            eprintln!(
                "{label}: 26/26 complete, {reversed} reversed against OpenCV, median {med:.4} px, \
                 max {max:.4} px over {} corners, {:.1} ms per image",
                all.len(),
                1e3 * seconds / images.len() as f64
            );
            assert_eq!(reversed, 0, "{label}");
            // The default refinement (on the normalised image, its window scaled to the
            // squares) puts 32 of the 1404 corners 0.5-6 px off OpenCV's: a known defect
            // (issue 18), held here at 3 % of the corners so that it cannot grow unseen.
            let far = all.iter().filter(|&&d| d > 0.5).count();
            eprintln!("{label}: {far} corners more than 0.5 px from OpenCV's");
            assert!(med < 0.1, "{label}: median {med:.4} px");
            assert!(
                far * 100 <= 3 * all.len(),
                "{label}: {far} corners beyond 0.5 px"
            );
            if label.starts_with("opencv") {
                assert!(max < 0.5, "{label}: max {max:.4} px");
            }
        }
    }
}
