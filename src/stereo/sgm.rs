//! Census + semi-global matching (SGM): the quality disparity mode for a rectified pair, or a
//! reference image with several partners (the L-shaped trinocular rig: multi-baseline costs).
//!
//! # Algorithm
//!
//! 1. **Census transform** (Zabih & Woodfill, "Non-parametric local transforms for computing
//!    visual correspondence", ECCV 1994) over a `(2 census_half_width + 1) x
//!    (2 census_half_height + 1)` window (default 9x7, 62 bits in one `u64`; borders replicate the
//!    edge pixel). Bit set where a neighbour is darker than the centre. The transform depends only
//!    on the order of intensities, so a gain or offset between the two cameras (common under water)
//!    does not change it.
//! 2. **Matching cost** `C(p, d) = 4 * hamming(census_L(x, y), census_R(x - d, y)) + ad(|I_L - I_R|)`
//!    with `ad(t) = ad_weight * min(t, ad_truncation) / 16` (AD-Census style; `ad_weight = 0` is pure
//!    census). The Hamming distance is a `u64` popcount; costs are `u16`, disparity innermost
//!    (contiguous), so every per-pixel loop runs over a contiguous slice. A match that falls outside
//!    the second image costs the maximum. With several partners `C` is their mean (below).
//! 3. **Aggregation** (Hirschmüller, "Stereo processing by semiglobal matching and mutual
//!    information", IEEE TPAMI 30(2), 2008, eq. 13):
//!    `L_r(p, d) = C(p, d) + min(L_r(p-r, d), L_r(p-r, d±1) + P1, min_k L_r(p-r, k) + P2') - min_k L_r(p-r, k)`
//!    over 8 paths (horizontal, vertical and both diagonals, both ways; [`SgmPaths::Four`] keeps the
//!    horizontal and vertical ones). OpenCV's `StereoSGBM` in its default `MODE_SGBM` uses 5
//!    directions, `MODE_HH` all 8. `P2` adapts to the intensity step along the path:
//!    `P2' = max(P2 / (1 + |I(p) - I(p-r)| / k), P1 + 1)` with `k = p2_intensity_scale`
//!    (Hirschmüller's section 3.3). `S(p, d) = sum_r L_r(p, d)` in `u16`. The four paths that
//!    run top-to-bottom and the four that run bottom-to-top are two independent passes, run in
//!    parallel (rayon), each into its own volume.
//! 4. **Selection**: winner-take-all on `S`; a uniqueness test as OpenCV's `uniquenessRatio`
//!    (invalid where some `d` with `|d - d*| > 1` has `S(d) * (100 - ratio) < 100 * S(d*)`);
//!    sub-pixel refinement by a parabola or an equiangular (V) fit through `S(d*-1), S(d*), S(d*+1)`;
//!    left-right consistency: the second image's disparity comes from the same volume by the diagonal
//!    search `d_R(x_R) = argmin_d S(x_R + d, y, d)` and a reference pixel is kept where
//!    `|d_R(x - d*) - d*| <= lr_max_diff`; a speckle filter (4-connected regions whose neighbours
//!    differ by at most `speckle_range`, smaller than `speckle_window` pixels, are invalidated, as
//!    OpenCV's `filterSpeckles`).
//! 5. **Fill** (optional, `fill_invalid`): each invalid pixel takes the smaller (background) of the
//!    nearest valid disparities to its left and right on its row (occlusions lie next to the
//!    background), then a 3x3 median over the filled pixels; pixels of rows with nothing valid take
//!    the nearest valid value in their column.
//!
//! # Banded search and the pyramid
//!
//! [`census_sgm_banded`] evaluates, per pixel, only `[centre - radius, centre + radius]` (shifted
//! into the search range; an invalid centre searches the whole range). The cost and aggregated
//! volumes are stored per pixel with the pixel's own band (offsets in a prefix sum). Along a path
//! whose neighbour has another band, the neighbour's `L` is re-indexed into the pixel's band, a
//! disparity outside the neighbour's band counts as a large constant, and `min_k L(p-r, k)` is the
//! minimum over the neighbour's band. [`pyramid_census_sgm`] follows Mulligan, Isler & Daniilidis
//! ("Trinocular stereo: a real-time algorithm and its evaluation", IJCV 47, 2002) and PRODUCT.md
//! section 3: box 2x2 down-sampling, full-range SGM at half resolution with half the disparities
//! and a left-right check, disparity up-sampled x2 with holes filled from the nearest valid pixel
//! on the row, then banded SGM at full resolution (radius `pyramid_radius`, band rounded up to a
//! multiple of 8 disparities, 4 paths by default: the coarse level already carries the
//! long-range smoothing). [`sgm_disparity`] runs the pyramid by default.
//!
//! # Several partners
//!
//! [`census_sgm_multi`], [`pyramid_census_sgm_multi`] and [`sgm_disparity_multi`] take a reference
//! image and partners as the fast mode does ([`Partner`]: an image, its direction, and its ratio,
//! the pair's disparity per unit of the map's; the first partner's ratio is 1 and the map is in
//! its units). Following Okutomi & Kanade's multiple-baseline stereo (as
//! [`super::disparity::block_match_multi`] does), the pairs' costs are taken at equal depth:
//! `C(p, d) = round(sum_j C_j(p, ratio_j d) / n)` with `C_j` the cost above of the reference
//! against partner `j` read at `(x - ratio_j d, y)` or `(x, y - ratio_j d)`. The mean (the sum
//! divided by the number of pairs) keeps `C` on one pair's scale, so `P1`, `P2` and the limits
//! below mean for a partner set what they mean for a pair (summing would weigh the data term
//! `n` times against the penalties). At a fractional position the costs at the two nearest pixels
//! are interpolated linearly (census strings cannot be), at the position the fast mode computes
//! (`pos - d * ratio` in `f32`) and with its rule for a match outside (floor below 0 or floor + 1
//! past the end); ratio 1 reads the partner directly. A partner along y has its census and
//! pixels transposed first, so its lines are contiguous as a horizontal partner's rows are. A
//! match outside one partner costs that pair a quarter of its largest cost (half the census
//! distance of two unrelated windows), below what a wrong match costs: where only the other
//! pairs see the point they decide, and the disparities one pair cannot check are not
//! preferred. (The pair's maximum, as one pair uses it, made the strips one partner does not see
//! wrong: bad-1 on four frames of the default dive over the whole image, strips included,
//! 11.7 % against 1.9 % with a quarter; a half gave 2.7 %, an eighth 1.9 %.)
//! Aggregation, selection, the uniqueness test, the sub-pixel fit, the speckle filter and the
//! fill run on the fused volume unchanged. The left-right check is the diagonal search of the
//! fused `S` along the first partner's direction, that is against the first partner only (as the
//! fast mode checks the first pair only): the reverse search of another partner would invalidate
//! the points that pair cannot see although the first pair matches them, and with a fractional
//! ratio its diagonal falls between disparities. With several partners the pyramid's
//! half-resolution level fuses the same partners (down-sampled), so the band of each
//! full-resolution pixel comes from the fused map. A first partner along y (a vertical pair
//! alone, or listed first) transposes every image, swaps the census window's width and height
//! (the same window in the scene) and each partner's direction, and transposes the map back: in
//! that orientation the fill runs along columns first. One partner beside the reference gives the
//! pair matcher's output bit for bit (a test holds hashes of it from before partner sets).
//!
//! # Measured (this project's 2-core machine, shared with other jobs while measured)
//!
//! bad-2px (all pixels with ground truth; invalid = bad), default parameters, fill on / off:
//!
//! | pair | full | pyramid | OpenCV SGBM |
//! |---|---|---|---|
//! | tsukuba (16 disparities) | 4.24 / 13.41 % | 4.62 / 13.75 % | 5.8 % |
//! | venus (32) | 1.94 / 8.31 % | 1.77 / 8.71 % | 9.3 % |
//! | teddy (64) | 9.36 / 19.25 % | 9.40 / 17.46 % | 24.5 % |
//! | cones (64) | 9.85 / 16.39 % | 10.80 / 16.80 % | 21.7 % |
//!
//! Compute time at 640x480 with 64 disparities, pyramid (default parameters), 2 threads:
//! criterion `disparity/quality/640x480x64` 49.6 ms before this module's last revision (OpenCV
//! SGBM 45.5 ms on the same machine). After it, `reefmap stereo --mode quality --repeat 21`
//! (median), run alternately with the previous build: 43.5 against 49.9 ms at load 2.3,
//! 60-88 against 68-132 ms while another job compiled (load 3-5); no idle-machine criterion
//! figure yet. By instruction count (callgrind, one frame of `reefmap stereo`, PNG decoding
//! included) the revision takes 0.95 G instead of 1.18 G; what remains is mostly the
//! aggregation passes (41 %), the selection (16 %) and the windowed sub-pixel costs (14 %).
//! Since then (faster speckle filter, constant-length aggregation steps for 16 and 32
//! disparities, the volumes of both levels kept, bands in parallel): criterion 41.1 ms, and
//! side by side on one rendered 640x480 pair 40.3 ms against SGBM's 46.7 ms (medians, 16
//! alternating rounds); single rounds still vary by ±30 % on this machine.
//! The full search: 240-360 ms wall measured earlier under load (CPU time about 236 ms per
//! frame), bound by memory traffic (three 39 MB volumes, 8 paths over them).
//!
//! Trinocular (AQUASENSOR V1 rig, 10 cm baselines, ratio 1; default parameters, 64
//! disparities, fill on; bad-N against the true disparity of the rendered depth, invalid = bad).
//! Ten frames of the default dive, fish and snow included, over the pixels both partners see
//! (`tests/trinocular.rs`, `quality_trinocular_fusion_on_the_default_dive`):
//!
//! | matcher | bad-1 | bad-2 | bad-4 | MAE |
//! |---|---|---|---|---|
//! | quality, horizontal pair | 3.05 % | 0.94 % | 0.37 % | 0.285 px |
//! | quality, vertical pair | 2.79 % | 0.72 % | 0.25 % | 0.272 px |
//! | quality, trinocular | 1.62 % | 0.56 % | 0.30 % | 0.213 px |
//! | fast, trinocular | 12.06 % | 10.27 % | 9.20 % | 0.556 px |
//!
//! `reefmap stereo --calib` on five frames of `reefmap simulate` (1, 5, 10, 15, 19 s), bad-1
//! over the pixels both partners see / over the whole frame (4 px border): quality pair 4.26 /
//! 9.61 %, quality trinocular 1.91 / 2.12 %, fast trinocular 14.47 / 26.62 % (fast pair 16.61 /
//! 21.79 %); over the whole frame the fast trinocular went to 20.46 % once a match outside one
//! partner cost it a quarter of the truncation. Compute time at 640x480x64 (`--repeat 5`, median of 8 alternating runs, load 3-5):
//! quality pair 62.5 ms, trinocular 75.7 ms (+21 %; CPU time per run 62.5 against 80 ms).
//!
//! # Conventions
//!
//! Disparity as in [`super`]: reference (left) pixel `(x, y)` matches `(x - d, y)` in the second
//! image (`(x, y - d)` for a partner below); search range
//! `[min_disparity, min_disparity + num_disparities)` of the first partner's disparity; invalid
//! pixels hold `f32::INFINITY`. The output is deterministic: parallel work is split by rows or
//! passes and every value is computed by one fixed sequence of operations.
//!
//! # Limits
//!
//! Gray 8-bit images only; the census window is at most 64 bits; `num_disparities <= 1024`; a
//! partner set's costs must sum inside `u16` before their mean (at most 51 partners with the
//! largest census window and AD term, 264 with the defaults); memory is three `u16` volumes of
//! `width * height * (band width)` values at the peak (cost and two partial sums: 118 MB at
//! 640x480x64), plus one census image (`u64` per pixel) per partner. The three volumes of each
//! of the last two runs (the pyramid's two levels: 44 MB at 640x480x64) are kept per calling
//! thread and reused by the next runs of the same size (no page faults or zeroing per frame): a
//! thread that ran the matcher holds that memory until it exits. The fill makes every pixel valid where anything on its row or
//! column is valid, which helps a benchmark that counts holes as errors, but a filled disparity
//! is a guess: turn it off where holes matter more than coverage (e.g. triangulation for the
//! map). On x86-64 the census, cost, aggregation and selection kernels run with AVX2 (and
//! POPCNT for the cost) where the CPU has them (detected at run time), else in portable code
//! with the same results.

use std::borrow::Cow;
use std::cell::RefCell;

use image::GrayImage;
use rayon::prelude::*;
use serde::Deserialize;
use thiserror::Error;

use super::DisparityMap;
use super::disparity::{Along, Partner};

/// Largest `num_disparities` accepted.
pub const MAX_DISPARITIES: u32 = 1024;

/// Marker for "outside the neighbour's band" in re-indexed path costs; larger than any `L`
/// (bounded by `C_max + P2 <= 3300` given the parameter limits checked in [`validate`]).
const OUTSIDE: u16 = 0x3FFF;

/// Which aggregation paths SGM sums.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SgmPaths {
    /// Left-right, right-left, top-bottom, bottom-top.
    Four,
    /// The four above plus the four diagonals.
    Eight,
}

/// Sub-pixel refinement of the winner-take-all disparity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SubpixelFit {
    /// Integer disparities.
    None,
    /// Parabola through the three aggregated costs around the minimum.
    Parabola,
    /// Equiangular ("V") fit: two lines of opposite slope; suits L1-like costs such as census.
    Equiangular,
}

/// Which search [`sgm_disparity`] runs. The default is the pyramid: on Middlebury it is within
/// about one point of bad-2px of the full search and two to three times faster (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SgmSearch {
    /// Full range at full resolution ([`census_sgm`]).
    Full,
    /// Half-resolution full range, then a narrow band at full resolution ([`pyramid_census_sgm`]).
    Pyramid,
}

/// Parameters of census + SGM. Cost units: 4 per differing census bit.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SgmParams {
    /// Smallest disparity searched, pixels.
    pub min_disparity: i32,
    /// Number of disparities searched (`1..=1024`): `[min_disparity, min_disparity + num_disparities)`.
    pub num_disparities: u32,
    /// Census window half width (window `2 w + 1` wide).
    pub census_half_width: u32,
    /// Census window half height (window `2 h + 1` high); the window holds at most 65 pixels.
    pub census_half_height: u32,
    /// Weight of the truncated absolute intensity difference (`0..=64`; 0 = pure census).
    pub ad_weight: u16,
    /// Truncation of the absolute intensity difference, gray levels.
    pub ad_truncation: u8,
    /// SGM penalty for a disparity change of one pixel along a path (cost units).
    pub p1: u16,
    /// SGM penalty for a larger disparity change (cost units, `p1 < p2 <= 2000`).
    pub p2: u16,
    /// `k` in `P2' = P2 / (1 + |dI| / k)`, gray levels; 0 keeps `P2` constant.
    pub p2_intensity_scale: f32,
    /// Aggregation paths.
    pub paths: SgmPaths,
    /// Uniqueness margin in percent (`0..=99`; 0 disables), as OpenCV's `uniquenessRatio`.
    pub uniqueness_ratio: u32,
    /// Sub-pixel refinement.
    pub subpixel: SubpixelFit,
    /// Half size of the window of raw matching costs the sub-pixel fit uses (0: fit the aggregated
    /// cost `S` instead, as OpenCV does; the SGM penalties flatten `S` around its minimum, which
    /// pulls estimates toward integers).
    pub subpixel_window: u32,
    /// Left-right consistency check.
    pub lr_check: bool,
    /// Largest accepted left-right difference, pixels.
    pub lr_max_diff: f32,
    /// Regions smaller than this many pixels are invalidated (0 disables).
    pub speckle_window: u32,
    /// Largest disparity step inside one speckle region, pixels.
    pub speckle_range: f32,
    /// Fill invalid pixels from the background side (see the module docs).
    pub fill_invalid: bool,
    /// Full or pyramid search in [`sgm_disparity`].
    pub search: SgmSearch,
    /// Band half width at full resolution in the pyramid, pixels.
    pub pyramid_radius: u32,
    /// Aggregation paths at full resolution in the pyramid (the half-resolution level uses
    /// `paths`).
    pub pyramid_fine_paths: SgmPaths,
}

impl Default for SgmParams {
    fn default() -> Self {
        Self {
            min_disparity: 0,
            num_disparities: 64,
            census_half_width: 4,
            census_half_height: 3,
            ad_weight: 0,
            ad_truncation: 32,
            p1: 40,
            p2: 480,
            p2_intensity_scale: 16.0,
            paths: SgmPaths::Eight,
            uniqueness_ratio: 10,
            subpixel: SubpixelFit::Equiangular,
            subpixel_window: 1,
            lr_check: true,
            lr_max_diff: 1.0,
            speckle_window: 100,
            speckle_range: 2.0,
            fill_invalid: true,
            search: SgmSearch::Pyramid,
            pyramid_radius: 4,
            pyramid_fine_paths: SgmPaths::Four,
        }
    }
}

/// Errors of census + SGM.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SgmError {
    #[error(
        "image sizes differ: left {left_width}x{left_height}, right {right_width}x{right_height}"
    )]
    SizeMismatch {
        left_width: u32,
        left_height: u32,
        right_width: u32,
        right_height: u32,
    },
    #[error("num_disparities is 0: nothing to search")]
    ZeroDisparities,
    #[error("num_disparities {num_disparities} exceeds the limit {max}")]
    TooManyDisparities { num_disparities: u32, max: u32 },
    #[error("image {width}x{height} is smaller than the minimum {min_width}x{min_height}")]
    ImageTooSmall {
        width: u32,
        height: u32,
        min_width: u32,
        min_height: u32,
    },
    #[error(
        "centre disparity map {width}x{height} does not match the images ({image_width}x{image_height})"
    )]
    CentreSizeMismatch {
        width: usize,
        height: usize,
        image_width: u32,
        image_height: u32,
    },
    #[error("parameter {name} = {value} is invalid: {reason}")]
    InvalidParameter {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error("no partner image: at least one is needed")]
    NoPartners,
    #[error(
        "partner {index} has ratio {ratio}: the first partner's must be 1 and every ratio finite and positive"
    )]
    PartnerRatio { index: usize, ratio: f32 },
    #[error(
        "{partners} partners overflow the 16-bit cost sums with these census and AD parameters (at most {max})"
    )]
    TooManyPartners { partners: usize, max: usize },
}

/// Census + SGM over the full search range of a rectified horizontal pair.
///
/// # Errors
///
/// [`SgmError::SizeMismatch`] when the images differ in size, [`SgmError::ZeroDisparities`] /
/// [`SgmError::TooManyDisparities`] for an empty or too long range, [`SgmError::ImageTooSmall`]
/// when an image is smaller than the census window, [`SgmError::InvalidParameter`] for a parameter
/// out of its documented range.
///
/// # Example
///
/// ```
/// use reefmap::stereo::sgm::{census_sgm, SgmParams};
/// // A textured image and its copy shifted 5 px to the left: disparity 5 everywhere.
/// let left = image::GrayImage::from_fn(64, 48, |x, y| {
///     image::Luma([((x * 7919 + y * 104729) ^ (x * y * 31)) as u8])
/// });
/// let right = image::GrayImage::from_fn(64, 48, |x, y| *left.get_pixel((x + 5).min(63), y));
/// let params = SgmParams { num_disparities: 16, ..SgmParams::default() };
/// let disp = census_sgm(&left, &right, &params)?;
/// assert!((disp.get(32, 24).unwrap() - 5.0).abs() < 0.5);
/// # Ok::<(), reefmap::stereo::sgm::SgmError>(())
/// ```
pub fn census_sgm(
    left: &GrayImage,
    right: &GrayImage,
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    census_sgm_multi(left, &[horizontal(right)], params)
}

/// Multi-baseline census + SGM over the full search range: the matching costs of every pair
/// (reference against each partner, read at the partner's ratio times the disparity along its
/// direction) summed at equal depth, then aggregated and selected as for a pair (module docs,
/// "Several partners"). The map is in units of the first partner's disparity.
///
/// # Errors
///
/// As [`census_sgm`] (a size mismatch names the first partner that differs), plus
/// [`SgmError::NoPartners`], [`SgmError::PartnerRatio`] when the first partner's ratio is not 1
/// or another is not finite and positive, and [`SgmError::TooManyPartners`] when the summed costs
/// could overflow the 16-bit path sums.
///
/// # Example
///
/// ```
/// use reefmap::stereo::disparity::{Along, Partner};
/// use reefmap::stereo::sgm::{census_sgm_multi, SgmParams, SgmSearch};
/// let texture = |x: u32, y: u32| ((x * 7919 + y * 104729) ^ (x * y * 31)) as u8;
/// // Disparity 4 for the pair beside, 8 for the one below (twice the baseline).
/// let reference = image::GrayImage::from_fn(64, 64, |x, y| image::Luma([texture(x, y)]));
/// let right = image::GrayImage::from_fn(64, 64, |x, y| image::Luma([texture(x + 4, y)]));
/// let below = image::GrayImage::from_fn(64, 64, |x, y| image::Luma([texture(x, y + 8)]));
/// let partners = [
///     Partner { image: &right, along: Along::X, ratio: 1.0 },
///     Partner { image: &below, along: Along::Y, ratio: 2.0 },
/// ];
/// let params = SgmParams { num_disparities: 16, search: SgmSearch::Full, ..SgmParams::default() };
/// let disp = census_sgm_multi(&reference, &partners, &params)?;
/// assert!((disp.get(40, 40).unwrap() - 4.0).abs() < 0.5);
/// # Ok::<(), reefmap::stereo::sgm::SgmError>(())
/// ```
pub fn census_sgm_multi(
    reference: &GrayImage,
    partners: &[Partner<'_>],
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    let frame = Oriented::new(reference, partners, params, 1)?;
    let (w, h) = (frame.w, frame.h);
    let p = &frame.params;
    let bands = Bands::full(w, h, p.min_disparity, p.num_disparities);
    let planes = frame.planes();
    let map = run(&frame.reference, &planes, w, h, &bands, p, p.fill_invalid);
    Ok(frame.restore(map))
}

/// Census + SGM where each pixel searches only `[centre - radius, centre + radius]` (rounded
/// centre). The band's `2 radius + 1` disparities are rounded up to a multiple of 8 (SIMD lanes;
/// the extra ones go on the high side), the band is shifted into the search range of `params`,
/// and an invalid centre searches the whole range.
///
/// # Errors
///
/// As [`census_sgm`], plus [`SgmError::CentreSizeMismatch`] when `centre` is not the images' size.
///
/// # Example
///
/// ```
/// use reefmap::stereo::{DisparityMap, sgm::{census_sgm_banded, SgmParams}};
/// let left = image::GrayImage::from_fn(64, 48, |x, y| {
///     image::Luma([((x * 7919 + y * 104729) ^ (x * y * 31)) as u8])
/// });
/// let right = image::GrayImage::from_fn(64, 48, |x, y| *left.get_pixel((x + 5).min(63), y));
/// let centre = DisparityMap { width: 64, height: 48, data: vec![6.0; 64 * 48] };
/// let params = SgmParams { num_disparities: 16, ..SgmParams::default() };
/// let disp = census_sgm_banded(&left, &right, &centre, 3, &params)?;
/// assert!((disp.get(32, 24).unwrap() - 5.0).abs() < 0.5);
/// # Ok::<(), reefmap::stereo::sgm::SgmError>(())
/// ```
pub fn census_sgm_banded(
    left: &GrayImage,
    right: &GrayImage,
    centre: &DisparityMap,
    radius: u32,
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    let frame = Oriented::new(left, &[horizontal(right)], params, 1)?;
    let (w, h) = (frame.w, frame.h);
    if centre.width != w || centre.height != h || centre.data.len() != w * h {
        return Err(SgmError::CentreSizeMismatch {
            width: centre.width,
            height: centre.height,
            image_width: left.width(),
            image_height: left.height(),
        });
    }
    let bands = Bands::from_centre(
        &centre.data,
        w,
        h,
        radius,
        params.min_disparity,
        params.num_disparities,
    );
    let planes = frame.planes();
    Ok(run(
        &frame.reference,
        &planes,
        w,
        h,
        &bands,
        params,
        params.fill_invalid,
    ))
}

/// Coarse-to-fine census + SGM: full range at half resolution (box 2x2, half the disparities,
/// left-right check), up-sampled x2 with holes filled along the row, then banded SGM at full
/// resolution with radius `params.pyramid_radius`.
///
/// # Errors
///
/// As [`census_sgm`]; [`SgmError::ImageTooSmall`] applies to the half-resolution images.
///
/// # Example
///
/// ```
/// use reefmap::stereo::sgm::{pyramid_census_sgm, SgmParams};
/// let left = image::GrayImage::from_fn(96, 64, |x, y| {
///     image::Luma([((x / 2 * 7919 + y / 2 * 104729) ^ (x / 2 * y / 2 * 31)) as u8])
/// });
/// let right = image::GrayImage::from_fn(96, 64, |x, y| *left.get_pixel((x + 6).min(95), y));
/// let params = SgmParams { num_disparities: 16, ..SgmParams::default() };
/// let disp = pyramid_census_sgm(&left, &right, &params)?;
/// assert!((disp.get(48, 32).unwrap() - 6.0).abs() < 0.5);
/// # Ok::<(), reefmap::stereo::sgm::SgmError>(())
/// ```
pub fn pyramid_census_sgm(
    left: &GrayImage,
    right: &GrayImage,
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    pyramid_census_sgm_multi(left, &[horizontal(right)], params)
}

/// Multi-baseline [`pyramid_census_sgm`]: both levels match the fused costs of every partner
/// (as [`census_sgm_multi`]); the half-resolution map of the fused volume gives each
/// full-resolution pixel its band.
///
/// # Errors
///
/// As [`census_sgm_multi`]; [`SgmError::ImageTooSmall`] applies to the half-resolution images.
///
/// # Example
///
/// ```
/// use reefmap::stereo::disparity::{Along, Partner};
/// use reefmap::stereo::sgm::{pyramid_census_sgm_multi, SgmParams};
/// let texture = |x: u32, y: u32| ((x / 2 * 7919 + y / 2 * 104729) ^ (x / 2 * y / 2 * 31)) as u8;
/// let reference = image::GrayImage::from_fn(96, 96, |x, y| image::Luma([texture(x, y)]));
/// let right = image::GrayImage::from_fn(96, 96, |x, y| image::Luma([texture(x + 6, y)]));
/// let below = image::GrayImage::from_fn(96, 96, |x, y| image::Luma([texture(x, y + 6)]));
/// let partners = [
///     Partner { image: &right, along: Along::X, ratio: 1.0 },
///     Partner { image: &below, along: Along::Y, ratio: 1.0 },
/// ];
/// let params = SgmParams { num_disparities: 16, ..SgmParams::default() };
/// let disp = pyramid_census_sgm_multi(&reference, &partners, &params)?;
/// assert!((disp.get(60, 60).unwrap() - 6.0).abs() < 0.5);
/// # Ok::<(), reefmap::stereo::sgm::SgmError>(())
/// ```
pub fn pyramid_census_sgm_multi(
    reference: &GrayImage,
    partners: &[Partner<'_>],
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    let frame = Oriented::new(reference, partners, params, 2)?;
    let (w, h) = (frame.w, frame.h);
    let params = &frame.params;
    let (w2, h2) = (w / 2, h / 2);
    let reference2 = downsample2(&frame.reference, w, h);
    let partners2: Vec<Plane<'_>> = frame
        .partners
        .iter()
        .map(|q| Plane {
            px: Cow::Owned(downsample2(&q.px, w, h)),
            along: q.along,
            ratio: q.ratio,
        })
        .collect();
    let lo = params.min_disparity;
    let hi = lo + params.num_disparities as i32;
    let lo2 = lo.div_euclid(2);
    let hi2 = (hi + 1).div_euclid(2);
    let half_params = SgmParams {
        min_disparity: lo2,
        num_disparities: (hi2 - lo2).max(1) as u32,
        lr_check: true,
        fill_invalid: false,
        speckle_window: params.speckle_window / 4,
        ..params.clone()
    };
    let bands2 = Bands::full(w2, h2, lo2, half_params.num_disparities);
    let coarse = run(
        &reference2,
        &partners2,
        w2,
        h2,
        &bands2,
        &half_params,
        false,
    );
    drop(partners2);
    let centre = upsample2_fill(&coarse.data, w2, h2, w, h);
    let bands = Bands::from_centre(
        &centre,
        w,
        h,
        params.pyramid_radius,
        lo,
        params.num_disparities,
    );
    let fine_params = SgmParams {
        paths: params.pyramid_fine_paths,
        ..params.clone()
    };
    let planes = frame.planes();
    let map = run(
        &frame.reference,
        &planes,
        w,
        h,
        &bands,
        &fine_params,
        params.fill_invalid,
    );
    Ok(frame.restore(map))
}

/// The default census + SGM: [`census_sgm`] or [`pyramid_census_sgm`] as `params.search` says.
///
/// # Errors
///
/// As the function it calls.
///
/// # Example
///
/// ```
/// use reefmap::stereo::sgm::{sgm_disparity, SgmParams, SgmSearch};
/// let left = image::GrayImage::from_fn(96, 64, |x, y| {
///     image::Luma([((x / 2 * 7919 + y / 2 * 104729) ^ (x / 2 * y / 2 * 31)) as u8])
/// });
/// let right = image::GrayImage::from_fn(96, 64, |x, y| *left.get_pixel((x + 6).min(95), y));
/// let full = SgmParams { num_disparities: 16, search: SgmSearch::Full, ..SgmParams::default() };
/// let disp = sgm_disparity(&left, &right, &full)?;
/// assert!((disp.get(48, 32).unwrap() - 6.0).abs() < 0.5);
/// # Ok::<(), reefmap::stereo::sgm::SgmError>(())
/// ```
pub fn sgm_disparity(
    left: &GrayImage,
    right: &GrayImage,
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    sgm_disparity_multi(left, &[horizontal(right)], params)
}

/// The default multi-baseline census + SGM: [`census_sgm_multi`] or
/// [`pyramid_census_sgm_multi`] as `params.search` says.
///
/// # Errors
///
/// As the function it calls.
pub fn sgm_disparity_multi(
    reference: &GrayImage,
    partners: &[Partner<'_>],
    params: &SgmParams,
) -> Result<DisparityMap, SgmError> {
    match params.search {
        SgmSearch::Full => census_sgm_multi(reference, partners, params),
        SgmSearch::Pyramid => pyramid_census_sgm_multi(reference, partners, params),
    }
}

/// The pair functions' only partner: beside the reference, ratio 1.
fn horizontal(image: &GrayImage) -> Partner<'_> {
    Partner {
        image,
        along: Along::X,
        ratio: 1.0,
    }
}

/// A partner's pixels as the matcher reads them (row-major, the matcher's orientation).
struct Plane<'a> {
    px: Cow<'a, [u8]>,
    along: Along,
    ratio: f32,
}

/// The images turned so that the first partner lies along x: a first partner along y
/// transposes every image (and swaps the census window's sides and every partner's
/// direction, so the window covers the same pixels of the scene), and [`Oriented::restore`]
/// transposes the map back.
struct Oriented<'a> {
    transposed: bool,
    /// Size in the matcher's orientation.
    w: usize,
    h: usize,
    reference: Cow<'a, [u8]>,
    partners: Vec<Plane<'a>>,
    /// `params` in the matcher's orientation.
    params: SgmParams,
}

impl<'a> Oriented<'a> {
    /// Checks every precondition ([`validate`]), then turns the images.
    fn new(
        reference: &'a GrayImage,
        partners: &[Partner<'a>],
        params: &SgmParams,
        scale: u32,
    ) -> Result<Self, SgmError> {
        let (w, h) = validate(reference, partners, params, scale)?;
        let transposed = partners[0].along == Along::Y;
        if !transposed {
            return Ok(Self {
                transposed,
                w,
                h,
                reference: Cow::Borrowed(reference.as_raw()),
                partners: partners
                    .iter()
                    .map(|q| Plane {
                        px: Cow::Borrowed(q.image.as_raw()),
                        along: q.along,
                        ratio: q.ratio,
                    })
                    .collect(),
                params: params.clone(),
            });
        }
        let swap = |a: Along| match a {
            Along::X => Along::Y,
            Along::Y => Along::X,
        };
        Ok(Self {
            transposed,
            w: h,
            h: w,
            reference: Cow::Owned(transpose(reference.as_raw(), w, h)),
            partners: partners
                .iter()
                .map(|q| Plane {
                    px: Cow::Owned(transpose(q.image.as_raw(), w, h)),
                    along: swap(q.along),
                    ratio: q.ratio,
                })
                .collect(),
            params: SgmParams {
                census_half_width: params.census_half_height,
                census_half_height: params.census_half_width,
                ..params.clone()
            },
        })
    }

    /// The partners as [`run`] takes them.
    fn planes(&self) -> Vec<Plane<'_>> {
        self.partners
            .iter()
            .map(|q| Plane {
                px: Cow::Borrowed(&q.px),
                along: q.along,
                ratio: q.ratio,
            })
            .collect()
    }

    /// A map of the matcher's orientation in the images' orientation.
    fn restore(&self, map: DisparityMap) -> DisparityMap {
        if !self.transposed {
            return map;
        }
        DisparityMap {
            width: map.height,
            height: map.width,
            data: transpose(&map.data, map.width, map.height),
        }
    }
}

/// The transpose of a row-major `w x h` buffer: `out[x * h + y] = src[y * w + x]`.
fn transpose<T: Copy + Default + Send + Sync>(src: &[T], w: usize, h: usize) -> Vec<T> {
    let mut out = vec![T::default(); w * h];
    out.par_chunks_mut(h.max(1))
        .enumerate()
        .for_each(|(x, col)| {
            for (y, o) in col.iter_mut().enumerate() {
                *o = src[y * w + x];
            }
        });
    out
}

/// Checks every precondition; returns the image size. `scale` is 2 for the pyramid (the census
/// window must fit the half-resolution image).
fn validate(
    reference: &GrayImage,
    partners: &[Partner<'_>],
    p: &SgmParams,
    scale: u32,
) -> Result<(usize, usize), SgmError> {
    if partners.is_empty() {
        return Err(SgmError::NoPartners);
    }
    if let Some(q) = partners
        .iter()
        .find(|q| q.image.dimensions() != reference.dimensions())
    {
        return Err(SgmError::SizeMismatch {
            left_width: reference.width(),
            left_height: reference.height(),
            right_width: q.image.width(),
            right_height: q.image.height(),
        });
    }
    if let Some((index, q)) = partners.iter().enumerate().find(|(i, q)| {
        if *i == 0 {
            q.ratio != 1.0
        } else {
            !(q.ratio.is_finite() && q.ratio > 0.0)
        }
    }) {
        return Err(SgmError::PartnerRatio {
            index,
            ratio: q.ratio,
        });
    }
    let left = reference;
    if p.num_disparities == 0 {
        return Err(SgmError::ZeroDisparities);
    }
    if p.num_disparities > MAX_DISPARITIES {
        return Err(SgmError::TooManyDisparities {
            num_disparities: p.num_disparities,
            max: MAX_DISPARITIES,
        });
    }
    let invalid = |name, value: f64, reason| {
        Err(SgmError::InvalidParameter {
            name,
            value,
            reason,
        })
    };
    let win = (2 * p.census_half_width as u64 + 1) * (2 * p.census_half_height as u64 + 1);
    if win > 65 {
        return invalid(
            "census_half_width",
            p.census_half_width as f64,
            "the census window holds more than 65 pixels",
        );
    }
    if p.min_disparity
        .checked_add(p.num_disparities as i32)
        .is_none()
    {
        return invalid(
            "min_disparity",
            p.min_disparity as f64,
            "the range overflows",
        );
    }
    if p.ad_weight > 64 {
        return invalid("ad_weight", p.ad_weight as f64, "must be at most 64");
    }
    if p.p2 > 2000 || p.p2 <= p.p1 {
        return invalid("p2", p.p2 as f64, "must satisfy p1 < p2 <= 2000");
    }
    if !(p.p2_intensity_scale.is_finite() && p.p2_intensity_scale >= 0.0) {
        return invalid(
            "p2_intensity_scale",
            p.p2_intensity_scale as f64,
            "must be finite and >= 0",
        );
    }
    if p.uniqueness_ratio > 99 {
        return invalid(
            "uniqueness_ratio",
            p.uniqueness_ratio as f64,
            "must be at most 99",
        );
    }
    if !(p.lr_max_diff.is_finite() && p.lr_max_diff >= 0.0) {
        return invalid(
            "lr_max_diff",
            p.lr_max_diff as f64,
            "must be finite and >= 0",
        );
    }
    if !(p.speckle_range.is_finite() && p.speckle_range >= 0.0) {
        return invalid(
            "speckle_range",
            p.speckle_range as f64,
            "must be finite and >= 0",
        );
    }
    let min_width = scale * (2 * p.census_half_width + 1);
    let min_height = scale * (2 * p.census_half_height + 1);
    if left.width() < min_width || left.height() < min_height {
        return Err(SgmError::ImageTooSmall {
            width: left.width(),
            height: left.height(),
            min_width,
            min_height,
        });
    }
    if partners.len() > 1 {
        // The pairs' costs are summed in `u16` before their mean is taken.
        let max = usize::from(u16::MAX / pair_max_cost(p));
        if partners.len() > max {
            return Err(SgmError::TooManyPartners {
                partners: partners.len(),
                max,
            });
        }
    }
    Ok((left.width() as usize, left.height() as usize))
}

/// The largest matching cost of one pair: every census bit differs and the AD term is at its
/// truncation.
fn pair_max_cost(p: &SgmParams) -> u16 {
    let (hw, hh) = (p.census_half_width as usize, p.census_half_height as usize);
    let bits = ((2 * hw + 1) * (2 * hh + 1) - 1) as u16;
    4 * bits + ad_lut(p)[255]
}

/// The AD term by absolute intensity difference: `ad_weight * min(t, ad_truncation) / 16`.
fn ad_lut(p: &SgmParams) -> [u16; 256] {
    std::array::from_fn(|t| {
        (p.ad_weight as u32 * (t as u32).min(p.ad_truncation as u32) / 16) as u16
    })
}

/// Per-pixel disparity bands: pixel `i` searches `lo[i] .. lo[i] + width[i]`; its costs sit at
/// `offset[i] .. offset[i] + width[i]` of a volume (prefix sums of the widths).
struct Bands {
    w: usize,
    h: usize,
    lo: Vec<i32>,
    width: Vec<usize>,
    offset: Vec<usize>,
    /// `Some((lo, width))` when every pixel has this band.
    uniform: Option<(i32, usize)>,
}

impl Bands {
    fn full(w: usize, h: usize, min_d: i32, num_d: u32) -> Self {
        let n = w * h;
        let nd = num_d as usize;
        Self {
            w,
            h,
            lo: vec![min_d; n],
            width: vec![nd; n],
            offset: (0..=n).map(|i| i * nd).collect(),
            uniform: Some((min_d, nd)),
        }
    }

    fn from_centre(
        centre: &[f32],
        w: usize,
        h: usize,
        radius: u32,
        min_d: i32,
        num_d: u32,
    ) -> Self {
        let n = w * h;
        // 2 r + 1 rounded up to a multiple of 8 so the per-disparity loops fill SIMD lanes;
        // the extra disparities sit on the high side (band `c - r' .. c + r' + 1`).
        let band = (2 * radius as usize + 1)
            .next_multiple_of(8)
            .min(num_d as usize);
        let below = (band as i32 - 1) / 2;
        let max_lo = min_d + num_d as i32 - band as i32;
        let (mut lo, mut width) = (vec![0i32; n], vec![0usize; n]);
        let rule = CentreBands {
            band,
            below,
            min_d,
            max_lo,
            num_d: num_d as usize,
        };
        // Rows in parallel; the rounding is one instruction sequence in the AVX2 build rather
        // than a call per pixel.
        lo.par_chunks_mut(w.max(1))
            .zip(width.par_chunks_mut(w.max(1)))
            .zip(centre[..n].par_chunks(w.max(1)))
            .for_each(|((lo, width), centre)| rule.row_dispatch(centre, lo, width));
        let mut offset = Vec::with_capacity(n + 1);
        let mut acc = 0;
        offset.push(0);
        for &wd in &width {
            acc += wd;
            offset.push(acc);
        }
        Self {
            w,
            h,
            lo,
            width,
            offset,
            uniform: None,
        }
    }

    fn total(&self) -> usize {
        self.offset[self.w * self.h]
    }

    fn row_start(&self, y: usize) -> usize {
        self.offset[y * self.w]
    }

    fn max_width(&self) -> usize {
        self.width.iter().copied().max().unwrap_or(0)
    }

    /// Length of a row buffer holding every pixel's padded slot (`width + 2`).
    fn max_row_slots(&self) -> usize {
        (0..self.h)
            .map(|y| self.row_start(y + 1) - self.row_start(y) + 2 * self.w)
            .max()
            .unwrap_or(0)
    }

    /// Splits `vol` (of length `total()`) into one mutable slice per row.
    fn split_rows<'a, T>(&self, mut vol: &'a mut [T]) -> Vec<&'a mut [T]> {
        let mut rows = Vec::with_capacity(self.h);
        for y in 0..self.h {
            let len = self.row_start(y + 1) - self.row_start(y);
            let (row, rest) = vol.split_at_mut(len);
            rows.push(row);
            vol = rest;
        }
        rows
    }
}

/// The matching cost volume `C(p, d)` in the per-pixel bands: one pair's costs, or the mean of
/// several pairs' (module docs, "Several partners").
fn matching_costs(
    reference: &[u8],
    partners: &[Plane<'_>],
    w: usize,
    h: usize,
    bands: &Bands,
    p: &SgmParams,
) -> Vec<u16> {
    let hw = p.census_half_width as usize;
    let hh = p.census_half_height as usize;
    let images: Vec<&[u8]> = std::iter::once(reference)
        .chain(partners.iter().map(|q| &*q.px))
        .collect();
    let mut transforms: Vec<Vec<u64>> = images
        .par_iter()
        .map(|img| census(img, w, h, hw, hh))
        .collect();
    let ad_lut = ad_lut(p);
    let max_cost = pair_max_cost(p);
    let mut cost = take_volume(bands.total());
    if let [one] = partners {
        cost_volume(
            &transforms[0],
            &transforms[1],
            reference,
            &one.px,
            bands,
            &ad_lut,
            max_cost,
            &mut cost,
        );
    } else {
        let census_ref = transforms.remove(0);
        let lines: Vec<PartnerLines<'_>> = partners
            .iter()
            .zip(transforms)
            .map(|(q, c)| PartnerLines::new(q, c, w, h))
            .collect();
        let kernel = PairCost {
            ad_lut: &ad_lut,
            use_ad: ad_lut[255] > 0,
            outside: max_cost / 4,
        };
        cost_volume_multi(&census_ref, reference, &lines, bands, &kernel, &mut cost);
    }
    cost
}

/// The whole matcher on raw row-major gray buffers of one size; the first partner lies along
/// x with ratio 1 ([`Oriented`]).
fn run(
    reference: &[u8],
    partners: &[Plane<'_>],
    w: usize,
    h: usize,
    bands: &Bands,
    p: &SgmParams,
    fill: bool,
) -> DisparityMap {
    let cost = matching_costs(reference, partners, w, h, bands, p);
    let total = bands.total();
    let (mut s_fwd, mut s_bwd) = (take_volume(total), take_volume(total));
    aggregate(&cost, bands, reference, p, &mut s_fwd, &mut s_bwd);
    let mut disp = select(&s_fwd, &s_bwd, &cost, bands, p);
    keep_volumes([cost, s_fwd, s_bwd]);
    if p.speckle_window > 0 {
        filter_speckles(&mut disp, w, h, p.speckle_window as usize, p.speckle_range);
    }
    if fill {
        fill_invalid(&mut disp, w, h);
    }
    DisparityMap {
        width: w,
        height: h,
        data: disp,
    }
}

thread_local! {
    /// The volumes of the last matcher runs on this thread (at most [`KEPT_VOLUMES`]: the
    /// pyramid's two levels), reused by the next ones (no page faults or zeroing per frame);
    /// see the module docs on memory.
    static VOLUMES: RefCell<Vec<Vec<u16>>> = const { RefCell::new(Vec::new()) };
}

/// Volumes kept per thread: three for each of the pyramid's two levels.
const KEPT_VOLUMES: usize = 6;

/// A volume of `len` values with unspecified contents (every user writes each value before it
/// reads it), from [`VOLUMES`] where one is kept: one of exactly that length (as the same level
/// of the last frame left it: nothing to fill), else one that can hold it.
fn take_volume(len: usize) -> Vec<u16> {
    let kept = VOLUMES
        .with(|v| {
            let mut v = v.try_borrow_mut().ok()?;
            let i = v
                .iter()
                .position(|k| k.len() == len)
                .or_else(|| v.iter().position(|k| k.capacity() >= len))?;
            Some(v.swap_remove(i))
        })
        .unwrap_or_default();
    if kept.capacity() < len {
        // Growing would copy the old contents: allocate afresh instead.
        return vec![0u16; len];
    }
    let mut kept = kept;
    kept.resize(len, 0);
    kept
}

/// Keeps the volumes of this run for the next runs on this thread (the oldest beyond
/// [`KEPT_VOLUMES`] go).
fn keep_volumes(vols: [Vec<u16>; 3]) {
    VOLUMES.with(|v| {
        if let Ok(mut v) = v.try_borrow_mut() {
            v.extend(vols);
            let excess = v.len().saturating_sub(KEPT_VOLUMES);
            v.drain(..excess);
        }
    });
}

/// Census transform with replicated borders; bit set where the neighbour is darker.
fn census(img: &[u8], w: usize, h: usize, hw: usize, hh: usize) -> Vec<u64> {
    // Pad by replication so the inner loop has no bounds logic.
    let pw = w + 2 * hw;
    let ph = h + 2 * hh;
    let mut pad = vec![0u8; pw * ph];
    for py in 0..ph {
        let sy = py.saturating_sub(hh).min(h - 1);
        let src = &img[sy * w..(sy + 1) * w];
        let dst = &mut pad[py * pw..(py + 1) * pw];
        for (px, v) in dst.iter_mut().enumerate() {
            *v = src[px.saturating_sub(hw).min(w - 1)];
        }
    }
    let mut out = vec![0u64; w * h];
    out.par_chunks_mut(w).enumerate().for_each_init(
        || vec![0u8; w],
        |plane, (y, bits)| census_row_dispatch(&pad, pw, y, hw, hh, bits, plane),
    );
    out
}

fn census_row_dispatch(
    pad: &[u8],
    pw: usize,
    y: usize,
    hw: usize,
    hh: usize,
    bits: &mut [u64],
    plane: &mut [u8],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `census_row_avx2` needs only AVX2, detected just above.
            unsafe { census_row_avx2(pad, pw, y, hw, hh, bits, plane) };
            return;
        }
    }
    census_row(pad, pw, y, hw, hh, bits, plane);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn census_row_avx2(
    pad: &[u8],
    pw: usize,
    y: usize,
    hw: usize,
    hh: usize,
    bits: &mut [u64],
    plane: &mut [u8],
) {
    census_row(pad, pw, y, hw, hh, bits, plane);
}

/// One row of the census transform from the padded image: the window offsets in row-major
/// order (centre skipped), the first offset's bit highest. Groups of 8 comparisons are
/// collected in a byte per pixel (`plane`, vectorizes over x in byte lanes), then shifted into
/// the `u64`.
#[inline(always)]
fn census_row(
    pad: &[u8],
    pw: usize,
    y: usize,
    hw: usize,
    hh: usize,
    bits: &mut [u64],
    plane: &mut [u8],
) {
    let w = bits.len();
    let plane = &mut plane[..w];
    let centre = &pad[(y + hh) * pw + hw..][..w];
    bits.fill(0);
    let (ww, wh) = (2 * hw + 1, 2 * hh + 1);
    let offsets = (0..ww * wh).filter(|&i| i != hh * ww + hw);
    let mut in_plane = 0u32;
    plane.fill(0);
    for i in offsets {
        let (dy, dx) = (i / ww, i % ww);
        let nb = &pad[(y + dy) * pw + dx..][..w];
        for ((b, &v), &c) in plane.iter_mut().zip(nb).zip(centre) {
            *b = (*b << 1) | u8::from(v < c);
        }
        in_plane += 1;
        if in_plane == 8 {
            for (b, &q) in bits.iter_mut().zip(plane.iter()) {
                *b = (*b << 8) | u64::from(q);
            }
            plane.fill(0);
            in_plane = 0;
        }
    }
    if in_plane > 0 {
        for (b, &q) in bits.iter_mut().zip(plane.iter()) {
            *b = (*b << in_plane) | u64::from(q);
        }
    }
}

/// Cost volume `C(p, d)` in the per-pixel bands, rows in parallel; writes every value of
/// `cost` (length `bands.total()`).
#[allow(clippy::too_many_arguments)]
fn cost_volume(
    census_l: &[u64],
    census_r: &[u64],
    left: &[u8],
    right: &[u8],
    bands: &Bands,
    ad_lut: &[u16; 256],
    max_cost: u16,
    cost: &mut [u16],
) {
    let w = bands.w;
    bands
        .split_rows(cost)
        .into_par_iter()
        .enumerate()
        .for_each(|(y, row)| {
            let args = CostRow {
                census_l: &census_l[y * w..(y + 1) * w],
                census_r: &census_r[y * w..(y + 1) * w],
                left: &left[y * w..(y + 1) * w],
                right: &right[y * w..(y + 1) * w],
                lo: &bands.lo[y * w..(y + 1) * w],
                width: &bands.width[y * w..(y + 1) * w],
                ad_lut,
                max_cost,
                use_ad: ad_lut[255] > 0,
            };
            cost_row_dispatch(&args, row);
        });
}

struct CostRow<'a> {
    census_l: &'a [u64],
    census_r: &'a [u64],
    left: &'a [u8],
    right: &'a [u8],
    lo: &'a [i32],
    width: &'a [usize],
    ad_lut: &'a [u16; 256],
    max_cost: u16,
    use_ad: bool,
}

fn cost_row_dispatch(a: &CostRow, out: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            // SAFETY: `cost_row_avx2` needs only AVX2 and POPCNT, both detected just above.
            unsafe { cost_row_avx2(a, out) };
            return;
        }
    }
    cost_row(a, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn cost_row_avx2(a: &CostRow, out: &mut [u16]) {
    cost_row(a, out);
}

#[inline(always)]
fn cost_row(a: &CostRow, out: &mut [u16]) {
    let w = a.census_l.len() as i64;
    let mut off = 0;
    for x in 0..a.census_l.len() {
        let wp = a.width[x];
        let lo = a.lo[x] as i64;
        let c = &mut out[off..off + wp];
        off += wp;
        let cl = a.census_l[x];
        let il = a.left[x];
        // Valid k: 0 <= x - lo - k < w.
        let k_start = (x as i64 - lo - (w - 1)).clamp(0, wp as i64) as usize;
        let k_end = (x as i64 - lo + 1).clamp(0, wp as i64) as usize;
        c[..k_start].fill(a.max_cost);
        c[k_end.max(k_start)..].fill(a.max_cost);
        if k_end <= k_start {
            continue;
        }
        // x_r = x - lo - k runs down from x - lo - k_start.
        let xr_hi = (x as i64 - lo - k_start as i64) as usize;
        let xr_lo = xr_hi + 1 - (k_end - k_start);
        let cr = &a.census_r[xr_lo..=xr_hi];
        let ir = &a.right[xr_lo..=xr_hi];
        let dst = &mut c[k_start..k_end];
        if a.use_ad {
            for ((d, &r), &i) in dst.iter_mut().zip(cr.iter().rev()).zip(ir.iter().rev()) {
                *d = 4 * (cl ^ r).count_ones() as u16 + a.ad_lut[il.abs_diff(i) as usize];
            }
        } else {
            for (d, &r) in dst.iter_mut().zip(cr.iter().rev()) {
                *d = 4 * (cl ^ r).count_ones() as u16;
            }
        }
    }
}

/// One partner's census and pixels laid out so that its epipolar line through a reference
/// pixel is contiguous: row-major for a partner along x, transposed (`[x * h + y]`) along y
/// (measured: a little faster than reading the columns in place).
struct PartnerLines<'a> {
    census: Vec<u64>,
    px: Cow<'a, [u8]>,
    along: Along,
    ratio: f32,
}

impl<'a> PartnerLines<'a> {
    fn new(q: &'a Plane<'_>, census: Vec<u64>, w: usize, h: usize) -> Self {
        match q.along {
            Along::X => Self {
                census,
                px: Cow::Borrowed(&q.px),
                along: q.along,
                ratio: q.ratio,
            },
            Along::Y => Self {
                census: transpose(&census, w, h),
                px: Cow::Owned(transpose(&q.px, w, h)),
                along: q.along,
                ratio: q.ratio,
            },
        }
    }

    /// The partner's epipolar line through reference pixel `(x, y)`.
    #[inline(always)]
    fn line(&self, x: usize, y: usize, w: usize, h: usize) -> Line<'_> {
        let (start, len, pos) = match self.along {
            Along::X => (y * w, w, x),
            Along::Y => (x * h, h, y),
        };
        Line {
            census: &self.census[start..start + len],
            px: &self.px[start..start + len],
            pos,
            ratio: self.ratio,
        }
    }
}

/// The matching cost of one pair of pixels, and what a match outside the partner costs.
struct PairCost<'a> {
    ad_lut: &'a [u16; 256],
    use_ad: bool,
    outside: u16,
}

impl PairCost<'_> {
    #[inline(always)]
    fn at(&self, cl: u64, il: u8, cr: u64, ir: u8) -> u16 {
        let census = 4 * (cl ^ cr).count_ones() as u16;
        if self.use_ad {
            census + self.ad_lut[il.abs_diff(ir) as usize]
        } else {
            census
        }
    }
}

/// The fused cost volume of several partners in the per-pixel bands, rows in parallel; writes
/// every value of `cost` (length `bands.total()`).
fn cost_volume_multi(
    census_ref: &[u64],
    reference: &[u8],
    partners: &[PartnerLines<'_>],
    bands: &Bands,
    kernel: &PairCost<'_>,
    cost: &mut [u16],
) {
    let (w, h) = (bands.w, bands.h);
    bands
        .split_rows(cost)
        .into_par_iter()
        .enumerate()
        .for_each(|(y, row)| {
            let args = MultiRow {
                y,
                w,
                h,
                census_ref: &census_ref[y * w..(y + 1) * w],
                reference: &reference[y * w..(y + 1) * w],
                lo: &bands.lo[y * w..(y + 1) * w],
                width: &bands.width[y * w..(y + 1) * w],
                partners,
                kernel,
            };
            multi_row_dispatch(&args, row);
        });
}

struct MultiRow<'a> {
    y: usize,
    w: usize,
    h: usize,
    census_ref: &'a [u64],
    reference: &'a [u8],
    lo: &'a [i32],
    width: &'a [usize],
    partners: &'a [PartnerLines<'a>],
    kernel: &'a PairCost<'a>,
}

fn multi_row_dispatch(a: &MultiRow, out: &mut [u16]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            // SAFETY: `multi_row_avx2` needs only AVX2 and POPCNT, both detected just above.
            unsafe { multi_row_avx2(a, out) };
            return;
        }
    }
    multi_row(a, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,popcnt")]
fn multi_row_avx2(a: &MultiRow, out: &mut [u16]) {
    multi_row(a, out);
}

/// One row of the fused volume: per pixel, the first partner's costs assigned, the others'
/// added.
#[inline(always)]
fn multi_row(a: &MultiRow, out: &mut [u16]) {
    let mut off = 0;
    for x in 0..a.w {
        let wp = a.width[x];
        let c = &mut out[off..off + wp];
        off += wp;
        let (cl, il, lo) = (a.census_ref[x], a.reference[x], a.lo[x]);
        for (j, q) in a.partners.iter().enumerate() {
            let line = q.line(x, a.y, a.w, a.h);
            if j == 0 {
                pair_costs::<false>(cl, il, &line, lo, a.kernel, c);
            } else {
                pair_costs::<true>(cl, il, &line, lo, a.kernel, c);
            }
        }
        mean_of(c, a.partners.len());
    }
}

/// Sums of `n` pairs' costs to their rounded mean, in place (`n = 2` by a shift).
#[inline(always)]
fn mean_of(c: &mut [u16], n: usize) {
    if n == 2 {
        for v in c.iter_mut() {
            *v = (*v + 1) >> 1;
        }
    } else {
        let (n, half) = (n as u32, n as u32 / 2);
        for v in c.iter_mut() {
            *v = ((u32::from(*v) + half) / n) as u16;
        }
    }
}

/// A partner's epipolar line through a reference pixel at `pos` on it.
struct Line<'a> {
    census: &'a [u64],
    px: &'a [u8],
    pos: usize,
    ratio: f32,
}

/// One pair's costs of a reference pixel (census `cl`, intensity `il`) at the disparities
/// `lo .. lo + out.len()`: the partner is read at `pos - ratio * d` on its line, assigned to
/// `out` (`ADD = false`) or added. Ratio 1 reads a contiguous run of the line; other ratios
/// interpolate the costs at the two nearest pixels linearly, as the fast mode interpolates
/// intensities ([`super::disparity`]: the same position `pos - d * ratio` in `f32`, and the
/// same rule for a match outside, `floor < 0` or `floor + 1 >= len`).
#[inline(always)]
fn pair_costs<const ADD: bool>(
    cl: u64,
    il: u8,
    line: &Line<'_>,
    lo: i32,
    kernel: &PairCost<'_>,
    out: &mut [u16],
) {
    #[inline(always)]
    fn put<const ADD: bool>(o: &mut u16, v: u16) {
        *o = if ADD { *o + v } else { v };
    }
    let n = line.census.len();
    let wp = out.len();
    if line.ratio == 1.0 {
        // Valid k: 0 <= pos - lo - k < n.
        let rel = line.pos as i64 - lo as i64;
        let k_start = (rel - (n as i64 - 1)).clamp(0, wp as i64) as usize;
        let k_end = (rel + 1).clamp(0, wp as i64) as usize;
        let (before, rest) = out.split_at_mut(k_start);
        let (inside, after) = rest.split_at_mut(k_end.saturating_sub(k_start));
        for o in before.iter_mut().chain(after.iter_mut()) {
            put::<ADD>(o, kernel.outside);
        }
        if inside.is_empty() {
            return;
        }
        // The partner's position runs down from rel - k_start.
        let hi = (rel - k_start as i64) as usize;
        let first = hi + 1 - inside.len();
        let cr = &line.census[first..=hi];
        let ir = &line.px[first..=hi];
        for ((d, &r), &i) in inside.iter_mut().zip(cr.iter().rev()).zip(ir.iter().rev()) {
            put::<ADD>(d, kernel.at(cl, il, r, i));
        }
        return;
    }
    for (k, o) in out.iter_mut().enumerate() {
        let t = (lo + k as i32) as f32 * line.ratio;
        let at = line.pos as f32 - t;
        let i0 = at.floor();
        // Also false for NaN and positions far outside (no integer conversion before the test).
        let v = if i0 >= 0.0 && i0 < (n - 1) as f32 {
            let (i, f) = (i0 as usize, at - i0);
            let c0 = f32::from(kernel.at(cl, il, line.census[i], line.px[i]));
            let c1 = f32::from(kernel.at(cl, il, line.census[i + 1], line.px[i + 1]));
            (c0 + f * (c1 - c0)).round() as u16
        } else {
            kernel.outside
        };
        put::<ADD>(o, v);
    }
}

/// Penalties of one aggregation.
struct Penalties {
    p1: u16,
    /// `P2'` by absolute intensity step.
    p2: [u16; 256],
    diagonals: bool,
}

/// The band of each pixel around its centre disparity ([`Bands::from_centre`]).
struct CentreBands {
    band: usize,
    below: i32,
    min_d: i32,
    max_lo: i32,
    num_d: usize,
}

impl CentreBands {
    fn row_dispatch(&self, centre: &[f32], lo: &mut [i32], width: &mut [usize]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: `row_avx2` needs only AVX2, detected just above.
                unsafe { self.row_avx2(centre, lo, width) };
                return;
            }
        }
        self.row(centre, lo, width);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn row_avx2(&self, centre: &[f32], lo: &mut [i32], width: &mut [usize]) {
        self.row(centre, lo, width);
    }

    /// A valid centre `c` gets `band` disparities from `round(c) - below` (kept inside the
    /// range); an invalid one the whole range.
    #[inline(always)]
    fn row(&self, centre: &[f32], lo: &mut [i32], width: &mut [usize]) {
        for ((&c, l), wd) in centre.iter().zip(lo.iter_mut()).zip(width.iter_mut()) {
            (*l, *wd) = if c.is_finite() {
                let c = (c.round() as i64).clamp(i32::MIN as i64 / 2, i32::MAX as i64 / 2) as i32;
                (
                    c.saturating_sub(self.below).clamp(self.min_d, self.max_lo),
                    self.band,
                )
            } else {
                (self.min_d, self.num_d)
            };
        }
    }
}

/// Sum of the path costs over all paths, `S(p, d)`.
/// The sums of the four downward and of the four upward path costs (`S` is their sum).
/// Writes every value of both volumes (length `bands.total()`; the first path of each pass
/// assigns, the others add).
fn aggregate(
    cost: &[u16],
    bands: &Bands,
    img: &[u8],
    p: &SgmParams,
    s_fwd: &mut [u16],
    s_bwd: &mut [u16],
) {
    let pen = Penalties {
        p1: p.p1,
        p2: std::array::from_fn(|t| {
            let p2 = if p.p2_intensity_scale > 0.0 {
                (p.p2 as f32 / (1.0 + t as f32 / p.p2_intensity_scale)).round() as u16
            } else {
                p.p2
            };
            p2.max(p.p1 + 1)
        }),
        diagonals: p.paths == SgmPaths::Eight,
    };
    rayon::join(
        || pass_dispatch(cost, bands, img, &pen, true, s_fwd),
        || pass_dispatch(cost, bands, img, &pen, false, s_bwd),
    );
}

fn pass_dispatch(
    cost: &[u16],
    bands: &Bands,
    img: &[u8],
    pen: &Penalties,
    forward: bool,
    s: &mut [u16],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `pass_avx2` needs only AVX2, detected just above.
            unsafe { pass_avx2(cost, bands, img, pen, forward, s) };
            return;
        }
    }
    pass(cost, bands, img, pen, forward, s);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pass_avx2(
    cost: &[u16],
    bands: &Bands,
    img: &[u8],
    pen: &Penalties,
    forward: bool,
    s: &mut [u16],
) {
    pass(cost, bands, img, pen, forward, s);
}

/// One SGM step for one pixel and path: `out = L_r(p, .)`, `s += out` (`s = out` for the
/// first path of a pass, `ADD = false`: the volume is never read before it is written);
/// returns `min_d out`.
/// `prev` is the neighbour's `L` re-indexed into this pixel's band and padded by one entry on
/// each side (`prev[k + 1]` is disparity `lo + k`).
#[inline(always)]
fn step<const ADD: bool>(
    c: &[u16],
    prev: &[u16],
    min_q: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    s: &mut [u16],
) -> u16 {
    let n = c.len();
    // The usual band widths as fixed-size arrays: straight-line vector code.
    match n {
        16 => return step_n::<ADD, 16>(c, prev, min_q, p1, p2, out, s),
        32 => return step_n::<ADD, 32>(c, prev, min_q, p1, p2, out, s),
        _ => {}
    }
    let (out, s) = (&mut out[..n], &mut s[..n]);
    let (pm, pc, pp) = (&prev[..n], &prev[1..n + 1], &prev[2..n + 2]);
    let base = min_q + p2;
    let mut m = u16::MAX;
    for k in 0..n {
        let v = pc[k].min(pm[k].min(pp[k]) + p1).min(base);
        let l = c[k] + v - min_q;
        out[k] = l;
        s[k] = if ADD { s[k] + l } else { l };
        m = m.min(l);
    }
    m
}

/// [`step`] for a band of exactly `N` disparities.
#[inline(always)]
fn step_n<const ADD: bool, const N: usize>(
    c: &[u16],
    prev: &[u16],
    min_q: u16,
    p1: u16,
    p2: u16,
    out: &mut [u16],
    s: &mut [u16],
) -> u16 {
    // Slices of a constant length: the loop below has no bounds checks and no remainder.
    let (c, out, s) = (&c[..N], &mut out[..N], &mut s[..N]);
    let (pm, pc, pp) = (&prev[..N], &prev[1..N + 1], &prev[2..N + 2]);
    let base = min_q + p2;
    let mut m = u16::MAX;
    for k in 0..N {
        let v = pc[k].min(pm[k].min(pp[k]) + p1).min(base);
        let l = c[k] + v - min_q;
        out[k] = l;
        s[k] = if ADD { s[k] + l } else { l };
        m = m.min(l);
    }
    m
}

/// First pixel of a path: `L = C`.
#[inline(always)]
fn start<const ADD: bool>(c: &[u16], out: &mut [u16], s: &mut [u16]) -> u16 {
    let n = c.len();
    let (out, s) = (&mut out[..n], &mut s[..n]);
    let mut m = u16::MAX;
    for k in 0..n {
        out[k] = c[k];
        s[k] = if ADD { s[k] + c[k] } else { c[k] };
        m = m.min(c[k]);
    }
    m
}

/// Re-indexes the neighbour's `L` (band `lo_q`, interior `lq`) into band `lo_p .. lo_p + wp`,
/// padded: `tmp[k + 1]` is disparity `lo_p + k`.
#[inline(always)]
fn reindex(lq: &[u16], lo_q: i32, lo_p: i32, wp: usize, tmp: &mut [u16]) {
    let tmp = &mut tmp[..wp + 2];
    tmp.fill(OUTSIDE);
    // tmp[k] = lq[shift + k] where 0 <= shift + k < lq.len().
    let shift = lo_p as i64 - 1 - lo_q as i64;
    let k_start = (-shift).clamp(0, tmp.len() as i64) as usize;
    let k_end = (lq.len() as i64 - shift).clamp(0, tmp.len() as i64) as usize;
    if k_end > k_start {
        let from = (shift + k_start as i64) as usize;
        tmp[k_start..k_end].copy_from_slice(&lq[from..from + (k_end - k_start)]);
    }
}

/// Four paths that all run down (`forward`) or up the image: along the row (from the left when
/// forward), vertical, and (with `diagonals`) the two diagonals. Adds each `L_r` into `s`.
#[inline(always)]
fn pass(cost: &[u16], bands: &Bands, img: &[u8], pen: &Penalties, forward: bool, s: &mut [u16]) {
    let (w, h) = (bands.w, bands.h);
    let maxw = bands.max_width();
    let slots = bands.max_row_slots();
    // Row buffers of padded slots: path j uses prev_rows[j] (row y - dir) and cur_rows[j].
    let nv = if pen.diagonals { 3 } else { 1 };
    let dxs: [isize; 3] = [0, -1, 1];
    let mut prev_rows = vec![vec![OUTSIDE; slots]; nv];
    let mut cur_rows = vec![vec![OUTSIDE; slots]; nv];
    let mut prev_mins = vec![vec![0u16; w]; nv];
    let mut cur_mins = vec![vec![0u16; w]; nv];
    let mut h_prev = vec![OUTSIDE; maxw + 2];
    let mut h_cur = vec![OUTSIDE; maxw + 2];
    let mut h_min = 0u16;
    let mut tmp = vec![OUTSIDE; maxw + 2];
    for iy in 0..h {
        let y = if forward { iy } else { h - 1 - iy };
        let yq = if forward { y.wrapping_sub(1) } else { y + 1 };
        let have_prev = iy > 0;
        let rs = bands.row_start(y);
        let rs_q = if have_prev { bands.row_start(yq) } else { 0 };
        for ix in 0..w {
            let x = if forward { ix } else { w - 1 - ix };
            let pi = y * w + x;
            let off = bands.offset[pi];
            let wp = bands.width[pi];
            let lo = bands.lo[pi];
            let c = &cost[off..off + wp];
            let sp = &mut s[off..off + wp];
            let ip = img[pi];
            // Along the row.
            {
                let out = &mut h_cur[1..wp + 1];
                if ix == 0 {
                    h_min = start::<false>(c, out, sp);
                } else {
                    let q = if forward { pi - 1 } else { pi + 1 };
                    let p2 = pen.p2[ip.abs_diff(img[q]) as usize];
                    let (wq, lo_q) = (bands.width[q], bands.lo[q]);
                    h_min = if wq == wp && lo_q == lo {
                        step::<false>(c, &h_prev[..wp + 2], h_min, pen.p1, p2, out, sp)
                    } else {
                        reindex(&h_prev[1..wq + 1], lo_q, lo, wp, &mut tmp);
                        step::<false>(c, &tmp, h_min, pen.p1, p2, out, sp)
                    };
                }
                h_cur[0] = OUTSIDE;
                h_cur[wp + 1] = OUTSIDE;
                std::mem::swap(&mut h_prev, &mut h_cur);
            }
            // Vertical and diagonals from row yq.
            let po = off - rs + 2 * x;
            for j in 0..nv {
                let xq = x as isize + dxs[j];
                let cur = &mut cur_rows[j];
                let out = &mut cur[po + 1..po + 1 + wp];
                let m = if !have_prev || xq < 0 || xq >= w as isize {
                    start::<true>(c, out, sp)
                } else {
                    let xq = xq as usize;
                    let q = yq * w + xq;
                    let p2 = pen.p2[ip.abs_diff(img[q]) as usize];
                    let (wq, lo_q) = (bands.width[q], bands.lo[q]);
                    let pq = bands.offset[q] - rs_q + 2 * xq;
                    let min_q = prev_mins[j][xq];
                    if wq == wp && lo_q == lo {
                        step::<true>(
                            c,
                            &prev_rows[j][pq..pq + wp + 2],
                            min_q,
                            pen.p1,
                            p2,
                            out,
                            sp,
                        )
                    } else {
                        reindex(&prev_rows[j][pq + 1..pq + 1 + wq], lo_q, lo, wp, &mut tmp);
                        step::<true>(c, &tmp, min_q, pen.p1, p2, out, sp)
                    }
                };
                cur[po] = OUTSIDE;
                cur[po + wp + 1] = OUTSIDE;
                cur_mins[j][x] = m;
            }
        }
        std::mem::swap(&mut prev_rows, &mut cur_rows);
        std::mem::swap(&mut prev_mins, &mut cur_mins);
    }
}

/// Winner-take-all on `S = s_fwd + s_bwd`, uniqueness, left-right check and sub-pixel fit, rows
/// in parallel.
fn select(s_fwd: &[u16], s_bwd: &[u16], cost: &[u16], bands: &Bands, p: &SgmParams) -> Vec<f32> {
    let w = bands.w;
    let mut disp = vec![f32::INFINITY; w * bands.h];
    let maxw = bands.max_width();
    disp.par_chunks_mut(w).enumerate().for_each_init(
        || RowScratch {
            sum: vec![0; maxw],
            best_l: vec![i32::MIN; w],
            best_r: vec![u32::MAX; w],
        },
        |scratch, (y, row)| select_row_dispatch(s_fwd, s_bwd, cost, bands, p, y, row, scratch),
    );
    disp
}

struct RowScratch {
    sum: Vec<u16>,
    best_l: Vec<i32>,
    /// Second image, mirrored (`[w - 1 - x_r]`): `S << 16 | (d - min_disparity)` of the best
    /// match so far, `u32::MAX` for none.
    best_r: Vec<u32>,
}

#[allow(clippy::too_many_arguments)]
fn select_row_dispatch(
    s_fwd: &[u16],
    s_bwd: &[u16],
    cost: &[u16],
    bands: &Bands,
    p: &SgmParams,
    y: usize,
    row: &mut [f32],
    scratch: &mut RowScratch,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `select_row_avx2` needs only AVX2, detected just above.
            unsafe { select_row_avx2(s_fwd, s_bwd, cost, bands, p, y, row, scratch) };
            return;
        }
    }
    select_row(s_fwd, s_bwd, cost, bands, p, y, row, scratch);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
fn select_row_avx2(
    s_fwd: &[u16],
    s_bwd: &[u16],
    cost: &[u16],
    bands: &Bands,
    p: &SgmParams,
    y: usize,
    row: &mut [f32],
    scratch: &mut RowScratch,
) {
    select_row(s_fwd, s_bwd, cost, bands, p, y, row, scratch);
}

// Index loops over several arrays at once, as in the SGM kernels.
#[inline(always)]
#[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
fn select_row(
    s_fwd: &[u16],
    s_bwd: &[u16],
    cost: &[u16],
    bands: &Bands,
    p: &SgmParams,
    y: usize,
    row: &mut [f32],
    scratch: &mut RowScratch,
) {
    let w = bands.w;
    let ratio = p.uniqueness_ratio;
    let RowScratch {
        sum,
        best_l,
        best_r,
    } = scratch;
    best_l.fill(i32::MIN);
    best_r.fill(u32::MAX);
    // Integer winners of the reference image and of the second image (diagonal search). The
    // second image's winners are stored mirrored (`best_r[w - 1 - x_r]`) so that the diagonal
    // search walks both slices forwards.
    for x in 0..w {
        let pi = y * w + x;
        let off = bands.offset[pi];
        let wp = bands.width[pi];
        let lo = bands.lo[pi];
        let sp = &mut sum[..wp];
        // Sum and first minimum in one pass: the key `S << 16 | k` orders by cost, then by `k`.
        let mut key = u32::MAX;
        for (k, ((o, &a), &b)) in sp
            .iter_mut()
            .zip(&s_fwd[off..off + wp])
            .zip(&s_bwd[off..off + wp])
            .enumerate()
        {
            let v = a.wrapping_add(b);
            *o = v;
            key = key.min(((v as u32) << 16) | k as u32);
        }
        let sp = &sum[..wp];
        let mb = (key >> 16) as u16;
        let kb = (key & 0xFFFF) as usize;
        // Second image: x_r = x - d sees cost sp[k] at d = lo + k; valid k keep 0 <= x_r < w.
        let k0 = (x as i64 - lo as i64 - (w as i64 - 1)).clamp(0, wp as i64) as usize;
        let k1 = (x as i64 - lo as i64 + 1).clamp(0, wp as i64) as usize;
        if p.lr_check && k1 > k0 {
            let xr_hi = (x as i64 - lo as i64 - k0 as i64) as usize;
            let n = k1 - k0;
            // k = k0 + i  <->  x_r = xr_hi - i  <->  mirrored index w - 1 - xr_hi + i.
            let m0 = w - 1 - xr_hi;
            let (spk, br) = (&sp[k0..k1], &mut best_r[m0..m0 + n]);
            // For one x_r, later pixels x have larger d: the key minimum keeps the first
            // (smallest d) of equal costs.
            let d_first = (lo - p.min_disparity) as u32 + k0 as u32;
            for i in 0..n {
                br[i] = br[i].min(((spk[i] as u32) << 16) | (d_first + i as u32));
            }
        }
        if ratio > 0 {
            let before = sp[..kb.saturating_sub(1)].iter().copied().min();
            let after = sp[(kb + 2).min(wp)..].iter().copied().min();
            let second = before.unwrap_or(u16::MAX).min(after.unwrap_or(u16::MAX));
            if (second as u32) * (100 - ratio) < mb as u32 * 100 {
                continue;
            }
        }
        best_l[x] = lo + kb as i32;
    }
    // Left-right check, then the sub-pixel fit of the survivors.
    let fit_r = p.subpixel_window as usize;
    for x in 0..w {
        let d0 = best_l[x];
        if d0 == i32::MIN {
            continue;
        }
        if p.lr_check {
            let xr = x as i64 - d0 as i64;
            let ok = xr >= 0 && (xr as usize) < w && {
                let key = best_r[w - 1 - xr as usize];
                let dr = (key & 0xFFFF) as i32 + p.min_disparity;
                key != u32::MAX && ((dr - d0).abs() as f32) <= p.lr_max_diff
            };
            if !ok {
                continue;
            }
        }
        let mut d = d0 as f32;
        if p.subpixel != SubpixelFit::None {
            let abc = if fit_r == 0 {
                let pi = y * w + x;
                let (off, wp, lo) = (bands.offset[pi], bands.width[pi], bands.lo[pi]);
                let k = (d0 - lo) as usize;
                (k > 0 && k + 1 < wp).then(|| {
                    let at = |i: usize| s_fwd[off + i] as u32 + s_bwd[off + i] as u32;
                    (at(k - 1), at(k), at(k + 1))
                })
            } else {
                windowed_cost(cost, bands, x, y, d0, fit_r)
            };
            if let Some((a, b, c)) = abc {
                d += subpixel_offset(a as f32, b as f32, c as f32, p.subpixel);
            }
        }
        row[x] = d;
    }
}

/// Offset of the minimum of a parabola or a V through `(-1, a), (0, b), (1, c)`, within ±0.5.
fn subpixel_offset(a: f32, b: f32, c: f32, fit: SubpixelFit) -> f32 {
    let (num, den) = match fit {
        SubpixelFit::None => return 0.0,
        SubpixelFit::Parabola => (a - c, 2.0 * (a + c - 2.0 * b)),
        SubpixelFit::Equiangular => (a - c, 2.0 * (a.max(c) - b)),
    };
    if den > 0.0 {
        (num / den).clamp(-0.5, 0.5)
    } else {
        0.0
    }
}

/// Raw matching costs at `d0 - 1, d0, d0 + 1` summed over the `(2 r + 1)^2` window around
/// `(x, y)`, over the pixels whose band holds all three; `None` where none does.
fn windowed_cost(
    cost: &[u16],
    bands: &Bands,
    x: usize,
    y: usize,
    d0: i32,
    r: usize,
) -> Option<(u32, u32, u32)> {
    let (w, h) = (bands.w, bands.h);
    let (mut a, mut b, mut c, mut n) = (0u32, 0u32, 0u32, 0u32);
    let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
    for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
        let row = yy * w;
        if let Some((lo, nd)) = bands.uniform {
            // Same band everywhere: the three costs sit at a fixed place in each pixel's slice.
            let k = (d0 - lo) as usize;
            if k == 0 || k + 1 >= nd {
                return None;
            }
            let first = (row + x0) * nd + k - 1;
            for q in 0..x1 - x0 {
                let cq = &cost[first + q * nd..first + q * nd + 3];
                a += cq[0] as u32;
                b += cq[1] as u32;
                c += cq[2] as u32;
            }
            n += (x1 - x0) as u32;
            continue;
        }
        let (lo_r, wd_r, of_r) = (
            &bands.lo[row + x0..row + x1],
            &bands.width[row + x0..row + x1],
            &bands.offset[row + x0..row + x1],
        );
        for ((&lq, &wq), &oq) in lo_r.iter().zip(wd_r).zip(of_r) {
            let k = d0 as i64 - lq as i64;
            if k >= 1 && ((k + 1) as usize) < wq {
                let i = oq + k as usize - 1;
                if let Some(cq) = cost.get(i..i + 3) {
                    a += cq[0] as u32;
                    b += cq[1] as u32;
                    c += cq[2] as u32;
                    n += 1;
                }
            }
        }
    }
    (n > 0).then_some((a, b, c))
}

/// Invalidates 4-connected regions (neighbours within `range`) smaller than `window` pixels.
fn filter_speckles(disp: &mut [f32], w: usize, h: usize, window: usize, range: f32) {
    // A flood fill from each unvisited valid pixel; positions travel as (x, y) (no division
    // per pixel), and a region's members are kept only while it is still small enough to go.
    let mut visited: Vec<bool> = disp.iter().map(|d| !d.is_finite()).collect();
    let mut stack: Vec<(u32, u32)> = Vec::new();
    let mut members: Vec<usize> = Vec::with_capacity(window);
    for start in 0..w * h {
        if visited[start] {
            continue;
        }
        visited[start] = true;
        stack.push(((start % w) as u32, (start / w) as u32));
        members.clear();
        let mut size = 0usize;
        while let Some((x, y)) = stack.pop() {
            let (x, y) = (x as usize, y as usize);
            let i = y * w + x;
            size += 1;
            if size < window {
                members.push(i);
            }
            let di = disp[i];
            let mut visit = |j: usize, x: usize, y: usize| {
                // Invalid pixels were marked visited up front.
                if !visited[j] && (disp[j] - di).abs() <= range {
                    visited[j] = true;
                    stack.push((x as u32, y as u32));
                }
            };
            if x > 0 {
                visit(i - 1, x - 1, y);
            }
            if x + 1 < w {
                visit(i + 1, x + 1, y);
            }
            if y > 0 {
                visit(i - w, x, y - 1);
            }
            if y + 1 < h {
                visit(i + w, x, y + 1);
            }
        }
        if size < window {
            for &i in &members {
                disp[i] = f32::INFINITY;
            }
        }
    }
}

/// Fills invalid pixels from the background side along the row (smaller of the nearest valid
/// values left and right), then a 3x3 median over the filled pixels; rows with nothing valid
/// take the nearest valid value in their column.
fn fill_invalid(disp: &mut [f32], w: usize, h: usize) {
    let holes: Vec<bool> = disp.iter().map(|d| !d.is_finite()).collect();
    disp.par_chunks_mut(w).for_each(fill_row);
    // Columns for what the rows could not fill.
    if disp.iter().any(|d| !d.is_finite()) {
        let mut col = vec![0f32; h];
        for x in 0..w {
            for y in 0..h {
                col[y] = disp[y * w + x];
            }
            fill_row(&mut col);
            for y in 0..h {
                disp[y * w + x] = col[y];
            }
        }
    }
    let filled = disp.to_vec();
    disp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let mut win = [0f32; 9];
        for x in 0..w {
            if !holes[y * w + x] {
                continue;
            }
            let mut n = 0;
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let v = filled[yy * w + xx];
                    if v.is_finite() {
                        win[n] = v;
                        n += 1;
                    }
                }
            }
            if n > 0 {
                let win = &mut win[..n];
                win.sort_unstable_by(f32::total_cmp);
                row[x] = win[n / 2];
            }
        }
    });
}

/// Fills invalid entries with the smaller of the nearest valid values on either side.
fn fill_row(row: &mut [f32]) {
    let n = row.len();
    let mut left = vec![f32::INFINITY; n];
    let mut last = f32::INFINITY;
    for i in 0..n {
        if row[i].is_finite() {
            last = row[i];
        }
        left[i] = last;
    }
    let mut last = f32::INFINITY;
    for i in (0..n).rev() {
        if row[i].is_finite() {
            last = row[i];
        } else {
            row[i] = left[i].min(last);
        }
    }
}

/// Box 2x2 down-sampling (rounded mean), `w / 2 x h / 2`.
fn downsample2(img: &[u8], w: usize, h: usize) -> Vec<u8> {
    let (w2, h2) = (w / 2, h / 2);
    let mut out = vec![0u8; w2 * h2];
    out.par_chunks_mut(w2).enumerate().for_each(|(y, row)| {
        let r0 = &img[2 * y * w..];
        let r1 = &img[(2 * y + 1) * w..];
        for (x, o) in row.iter_mut().enumerate() {
            let sum =
                r0[2 * x] as u32 + r0[2 * x + 1] as u32 + r1[2 * x] as u32 + r1[2 * x + 1] as u32;
            *o = ((sum + 2) / 4) as u8;
        }
    });
    out
}

/// Nearest-neighbour up-sampling x2 of a half-resolution disparity (values x2), holes filled
/// along the row (see [`fill_row`]); pixels with nothing to fill from stay invalid.
fn upsample2_fill(coarse: &[f32], w2: usize, h2: usize, w: usize, h: usize) -> Vec<f32> {
    let mut c = coarse.to_vec();
    c.par_chunks_mut(w2).for_each(fill_row);
    let mut out = vec![f32::INFINITY; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let yc = (y / 2).min(h2 - 1);
        for (x, o) in row.iter_mut().enumerate() {
            *o = 2.0 * c[yc * w2 + (x / 2).min(w2 - 1)];
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    /// The first flood fill, kept as the reference of [`filter_speckles`].
    fn filter_speckles_reference(disp: &mut [f32], w: usize, h: usize, window: usize, range: f32) {
        let n = w * h;
        let mut label = vec![0u32; n];
        let mut next = 0u32;
        let mut stack = Vec::new();
        let mut members = Vec::new();
        for start in 0..n {
            if label[start] != 0 || !disp[start].is_finite() {
                continue;
            }
            next += 1;
            label[start] = next;
            stack.push(start);
            members.clear();
            while let Some(i) = stack.pop() {
                members.push(i);
                let (x, y) = (i % w, i / w);
                let di = disp[i];
                let mut visit = |j: usize| {
                    if label[j] == 0 && disp[j].is_finite() && (disp[j] - di).abs() <= range {
                        label[j] = next;
                        stack.push(j);
                    }
                };
                if x > 0 {
                    visit(i - 1);
                }
                if x + 1 < w {
                    visit(i + 1);
                }
                if y > 0 {
                    visit(i - w);
                }
                if y + 1 < h {
                    visit(i + w);
                }
            }
            if members.len() < window {
                for &i in &members {
                    disp[i] = f32::INFINITY;
                }
            }
        }
    }

    #[test]
    fn speckle_filter_equals_the_first_flood_fill() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let (w, h) = (61, 47);
        for round in 0..20 {
            // Piecewise disparities with noise, holes and isolated specks.
            let d: Vec<f32> = (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w, i / w);
                    match rng.random_range(0..20) {
                        0 => f32::INFINITY,
                        1 => rng.random_range(0.0..60.0),
                        _ => ((x / 9 + y / 7) % 5) as f32 * 3.0 + rng.random_range(0.0..1.5),
                    }
                })
                .collect();
            for (window, range) in [(1, 1.0), (4, 1.0), (25, 2.0), (100, 0.5), (10_000, 2.0)] {
                let (mut a, mut b) = (d.clone(), d.clone());
                filter_speckles(&mut a, w, h, window, range);
                filter_speckles_reference(&mut b, w, h, window, range);
                let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&a), bits(&b), "round {round}, window {window}");
            }
        }
    }

    /// Deterministic smooth random texture sampled at real coordinates (bilinear on a
    /// blurred noise grid).
    struct Texture {
        w: usize,
        h: usize,
        v: Vec<f32>,
    }

    impl Texture {
        fn new(w: usize, h: usize, seed: u64) -> Self {
            Self::with_blur(w, h, seed, 1)
        }

        fn with_blur(w: usize, h: usize, seed: u64, passes: usize) -> Self {
            let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
            let mut next = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 40) as f32 / (1u64 << 24) as f32
            };
            let mut raw: Vec<f32> = (0..w * h).map(|_| next()).collect();
            for _ in 1..passes {
                raw = Self::blur(&raw, w, h);
            }
            let v = Self::blur(&raw, w, h);
            // Stretch to the full range.
            let (lo, hi) = v
                .iter()
                .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
            let v = v.iter().map(|x| (x - lo) / (hi - lo)).collect();
            Self { w, h, v }
        }

        fn blur(raw: &[f32], w: usize, h: usize) -> Vec<f32> {
            // 3x3 binomial blur so that bilinear resampling is meaningful.
            let k = [1.0, 2.0, 1.0];
            let mut v = vec![0f32; w * h];
            for y in 0..h {
                for x in 0..w {
                    let mut acc = 0.0;
                    for (j, kj) in k.iter().enumerate() {
                        for (i, ki) in k.iter().enumerate() {
                            let xx = (x + i).saturating_sub(1).min(w - 1);
                            let yy = (y + j).saturating_sub(1).min(h - 1);
                            acc += kj * ki * raw[yy * w + xx];
                        }
                    }
                    v[y * w + x] = acc / 16.0;
                }
            }
            v
        }

        fn at(&self, u: f32, y: usize) -> u8 {
            let u = u.clamp(0.0, (self.w - 1) as f32);
            let x0 = (u.floor() as usize).min(self.w - 2);
            let t = u - x0 as f32;
            let y = y.min(self.h - 1);
            let a = self.v[y * self.w + x0];
            let b = self.v[y * self.w + x0 + 1];
            (((1.0 - t) * a + t * b) * 255.0).round().clamp(0.0, 255.0) as u8
        }
    }

    /// A pair with true disparity `d(x, y)` of the reference pixel (affine in x, so the right
    /// image is found in closed form): `L(x) = T(x)`, `R(x_r) = T(x)` with `x - d(x) = x_r`.
    fn planar_pair(w: u32, h: u32, a: f32, b: f32, c: f32) -> (GrayImage, GrayImage) {
        let tex = Texture::new(w as usize + 64, h as usize, 7);
        let left = GrayImage::from_fn(w, h, |x, y| image::Luma([tex.at(x as f32, y as usize)]));
        let right = GrayImage::from_fn(w, h, |xr, y| {
            // x - (a + b x + c y) = xr  =>  x = (xr + a + c y) / (1 - b)
            let x = (xr as f32 + a + c * y as f32) / (1.0 - b);
            image::Luma([tex.at(x, y as usize)])
        });
        (left, right)
    }

    /// Mean absolute error and valid fraction over pixels at least `border` from the edges and
    /// whose match lies inside the second image.
    fn score(
        disp: &DisparityMap,
        truth: impl Fn(usize, usize) -> f32,
        border: usize,
    ) -> (f64, f64) {
        let (mut err, mut valid, mut total) = (0.0f64, 0usize, 0usize);
        for y in border..disp.height - border {
            for x in border..disp.width - border {
                let t = truth(x, y);
                if (x as f32) - t < border as f32 {
                    continue;
                }
                total += 1;
                if let Some(d) = disp.get(x, y) {
                    valid += 1;
                    err += (d - t).abs() as f64;
                }
            }
        }
        (
            err / valid.max(1) as f64,
            valid as f64 / total.max(1) as f64,
        )
    }

    fn no_fill() -> SgmParams {
        SgmParams {
            num_disparities: 32,
            fill_invalid: false,
            ..SgmParams::default()
        }
    }

    #[test]
    fn constant_subpixel_shift_is_recovered() {
        for d in [7.0f32, 7.3, 12.5] {
            let (l, r) = planar_pair(160, 120, d, 0.0, 0.0);
            let disp = census_sgm(&l, &r, &no_fill()).unwrap();
            let (mae, valid) = score(&disp, |_, _| d, 8);
            assert!(mae < 0.1, "d = {d}: mean error {mae}");
            assert!(valid > 0.95, "d = {d}: valid {valid}");
        }
    }

    #[test]
    fn planar_disparity_is_recovered() {
        let (a, b, c) = (6.0, 0.04, 0.03);
        let (l, r) = planar_pair(200, 150, a, b, c);
        let truth = |x: usize, y: usize| a + b * x as f32 + c * y as f32;
        for fit in [SubpixelFit::Parabola, SubpixelFit::Equiangular] {
            let params = SgmParams {
                subpixel: fit,
                ..no_fill()
            };
            let disp = census_sgm(&l, &r, &params).unwrap();
            let (mae, valid) = score(&disp, truth, 8);
            eprintln!("{fit:?}: mean error {mae:.4} px, valid {valid:.4}");
            assert!(mae < 0.1, "{fit:?}: mean error {mae}");
            assert!(valid > 0.95, "{fit:?}: valid {valid}");
        }
    }

    #[test]
    fn pyramid_recovers_planar_disparity() {
        let (a, b, c) = (6.0, 0.04, 0.03);
        let (l, r) = planar_pair(200, 150, a, b, c);
        let truth = |x: usize, y: usize| a + b * x as f32 + c * y as f32;
        let disp = pyramid_census_sgm(&l, &r, &no_fill()).unwrap();
        let (mae, valid) = score(&disp, truth, 8);
        assert!(mae < 0.1, "mean error {mae}");
        assert!(valid > 0.95, "valid {valid}");
    }

    #[test]
    fn banded_with_true_centre_equals_full_range() {
        let (l, r) = planar_pair(160, 120, 9.4, 0.0, 0.0);
        let params = no_fill();
        let full = census_sgm(&l, &r, &params).unwrap();
        let centre = DisparityMap {
            width: 160,
            height: 120,
            data: vec![9.4; 160 * 120],
        };
        let banded = census_sgm_banded(&l, &r, &centre, 4, &params).unwrap();
        let (mut same, mut both) = (0, 0);
        for (a, b) in full.data.iter().zip(&banded.data) {
            if a.is_finite() && b.is_finite() {
                both += 1;
                if (a - b).abs() < 1e-3 {
                    same += 1;
                }
            }
        }
        let agree = same as f64 / both as f64;
        assert!(agree > 0.99, "agree {agree}");
        assert!((full.valid_fraction() - banded.valid_fraction()).abs() < 0.01);
    }

    #[test]
    fn banded_with_varying_bands_and_invalid_centres() {
        // Centres off by up to 2 px and some invalid: still the right answer.
        let (a, b, c) = (6.0, 0.04, 0.03);
        let (l, r) = planar_pair(200, 150, a, b, c);
        let truth = |x: usize, y: usize| a + b * x as f32 + c * y as f32;
        let data = (0..200 * 150)
            .map(|i| {
                let (x, y) = (i % 200, i / 200);
                if (x * 7 + y * 3) % 11 == 0 {
                    f32::INFINITY
                } else {
                    truth(x, y) + ((x / 5 + y / 3) % 5) as f32 - 2.0
                }
            })
            .collect();
        let centre = DisparityMap {
            width: 200,
            height: 150,
            data,
        };
        let disp = census_sgm_banded(&l, &r, &centre, 4, &no_fill()).unwrap();
        let (mae, valid) = score(&disp, truth, 8);
        assert!(mae < 0.1, "mean error {mae}");
        assert!(valid > 0.95, "valid {valid}");
    }

    /// Background at disparity 4, a foreground band x in [60, 110) at disparity 20: the background
    /// pixels x in [44, 60) are hidden from the second camera.
    fn occlusion_pair() -> (GrayImage, GrayImage) {
        let (w, h) = (160u32, 100u32);
        let bg = Texture::new(w as usize + 64, h as usize, 11);
        let fg = Texture::new(w as usize + 64, h as usize, 23);
        let left = GrayImage::from_fn(w, h, |x, y| {
            let t = if (60..110).contains(&x) { &fg } else { &bg };
            image::Luma([t.at(x as f32, y as usize)])
        });
        let right = GrayImage::from_fn(w, h, |xr, y| {
            if (40..90).contains(&xr) {
                image::Luma([fg.at(xr as f32 + 20.0, y as usize)])
            } else {
                image::Luma([bg.at(xr as f32 + 4.0, y as usize)])
            }
        });
        (left, right)
    }

    #[test]
    fn left_right_check_invalidates_occluded_strip() {
        let (l, r) = occlusion_pair();
        let disp = census_sgm(&l, &r, &no_fill()).unwrap();
        let frac = |x0: usize, x1: usize| {
            let (mut v, mut n) = (0, 0);
            for y in 10..90 {
                for x in x0..x1 {
                    n += 1;
                    v += usize::from(disp.get(x, y).is_some());
                }
            }
            v as f64 / n as f64
        };
        let occluded = frac(46, 58);
        assert!(occluded < 0.2, "occluded strip valid fraction {occluded}");
        assert!(frac(70, 100) > 0.95, "foreground");
        assert!(frac(120, 150) > 0.95, "background");
        for y in 10..90 {
            assert!((disp.get(85, y).unwrap_or(0.0) - 20.0).abs() < 0.5);
        }
        // Without the check the strip gets (wrong) values; with the fill, background values.
        let unchecked = census_sgm(
            &l,
            &r,
            &SgmParams {
                lr_check: false,
                ..no_fill()
            },
        )
        .unwrap();
        assert!(unchecked.valid_fraction() > disp.valid_fraction());
        let filled = census_sgm(
            &l,
            &r,
            &SgmParams {
                fill_invalid: true,
                ..no_fill()
            },
        )
        .unwrap();
        assert_eq!(filled.valid_fraction(), 1.0);
        let bg_like = (10..90)
            .filter(|&y| (filled.get(52, y).unwrap_or(0.0) - 4.0).abs() < 1.5)
            .count();
        assert!(
            bg_like > 70,
            "filled occlusion near the background: {bg_like} of 80"
        );
    }

    #[test]
    fn errors_are_reported() {
        let a = GrayImage::new(64, 48);
        let b = GrayImage::new(63, 48);
        let p = SgmParams::default();
        assert!(matches!(
            census_sgm(&a, &b, &p),
            Err(SgmError::SizeMismatch {
                right_width: 63,
                ..
            })
        ));
        let zero = SgmParams {
            num_disparities: 0,
            ..p.clone()
        };
        assert_eq!(census_sgm(&a, &a, &zero), Err(SgmError::ZeroDisparities));
        let many = SgmParams {
            num_disparities: 5000,
            ..p.clone()
        };
        assert!(matches!(
            census_sgm(&a, &a, &many),
            Err(SgmError::TooManyDisparities { .. })
        ));
        let tiny = GrayImage::new(8, 6);
        assert!(matches!(
            census_sgm(&tiny, &tiny, &p),
            Err(SgmError::ImageTooSmall {
                min_width: 9,
                min_height: 7,
                ..
            })
        ));
        let small = GrayImage::new(12, 12);
        assert!(matches!(
            pyramid_census_sgm(&small, &small, &p),
            Err(SgmError::ImageTooSmall {
                min_width: 18,
                min_height: 14,
                ..
            })
        ));
        let centre = DisparityMap::invalid(10, 10);
        assert!(matches!(
            census_sgm_banded(&a, &a, &centre, 3, &p),
            Err(SgmError::CentreSizeMismatch { .. })
        ));
        let bad = SgmParams {
            p1: 100,
            p2: 50,
            ..p.clone()
        };
        assert!(matches!(
            census_sgm(&a, &a, &bad),
            Err(SgmError::InvalidParameter { name: "p2", .. })
        ));
        let big_window = SgmParams {
            census_half_width: 5,
            census_half_height: 5,
            ..p
        };
        assert!(matches!(
            census_sgm(&a, &a, &big_window),
            Err(SgmError::InvalidParameter { .. })
        ));
    }

    #[test]
    fn params_deserialize_partially_and_reject_unknown_keys() {
        let p: SgmParams = serde_json::from_str(
            r#"{"num_disparities": 32, "paths": "four", "search": "pyramid"}"#,
        )
        .unwrap();
        assert_eq!(p.num_disparities, 32);
        assert_eq!(p.paths, SgmPaths::Four);
        assert_eq!(p.search, SgmSearch::Pyramid);
        assert_eq!(p.p2, SgmParams::default().p2);
        assert!(serde_json::from_str::<SgmParams>(r#"{"num_disparity": 32}"#).is_err());
    }

    #[test]
    fn four_paths_and_negative_min_disparity() {
        let (l, r) = planar_pair(160, 120, 3.0, 0.0, 0.0);
        let params = SgmParams {
            min_disparity: -8,
            num_disparities: 24,
            paths: SgmPaths::Four,
            ..no_fill()
        };
        let disp = census_sgm(&l, &r, &params).unwrap();
        let (mae, valid) = score(&disp, |_, _| 3.0, 8);
        assert!(mae < 0.1 && valid > 0.95, "{mae} {valid}");
    }

    /// FNV-1a over the bits of a map (its size included).
    fn map_hash(m: &DisparityMap) -> u64 {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        let mut eat = |b: u8| {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        };
        for v in [m.width as u32, m.height as u32] {
            v.to_le_bytes().into_iter().for_each(&mut eat);
        }
        for v in &m.data {
            v.to_bits().to_le_bytes().into_iter().for_each(&mut eat);
        }
        h
    }

    /// The parameter sets the golden hashes cover: defaults (pyramid, fill), the full search,
    /// and the less common branches (AD term, parabola on `S`, four paths, a negative range,
    /// no left-right check, no speckle filter).
    fn golden_cases() -> Vec<(&'static str, SgmParams)> {
        let base = SgmParams {
            num_disparities: 32,
            ..SgmParams::default()
        };
        vec![
            ("pyramid", base.clone()),
            (
                "full",
                SgmParams {
                    search: SgmSearch::Full,
                    ..base.clone()
                },
            ),
            (
                "full-ad-parabola",
                SgmParams {
                    search: SgmSearch::Full,
                    ad_weight: 12,
                    subpixel: SubpixelFit::Parabola,
                    subpixel_window: 0,
                    paths: SgmPaths::Four,
                    fill_invalid: false,
                    ..base.clone()
                },
            ),
            (
                "pyramid-negative-no-lr",
                SgmParams {
                    min_disparity: -6,
                    num_disparities: 40,
                    lr_check: false,
                    speckle_window: 0,
                    pyramid_fine_paths: SgmPaths::Eight,
                    fill_invalid: false,
                    ..base
                },
            ),
        ]
    }

    /// The pair matcher's output on seeded pairs, bit for bit, as hashed before the matcher
    /// learned to fuse several partners: the pair case is unchanged by that work.
    #[test]
    fn pair_output_matches_the_golden_hashes() {
        let (pl, pr) = planar_pair(200, 150, 6.0, 0.04, 0.03);
        let (ol, or) = occlusion_pair();
        let mut got = Vec::new();
        for (name, params) in golden_cases() {
            for (pair, (l, r)) in [("planar", (&pl, &pr)), ("occlusion", (&ol, &or))] {
                let map = sgm_disparity(l, r, &params).unwrap();
                got.push(format!("{name}/{pair}: {:#018x}", map_hash(&map)));
            }
        }
        let want = [
            "pyramid/planar: 0x362a7332f5f7395f",
            "pyramid/occlusion: 0x08ea23fe851f4c4b",
            "full/planar: 0xb37b5bd74736a84e",
            "full/occlusion: 0xf68425236dd985e8",
            "full-ad-parabola/planar: 0x8e399c6d306e3177",
            "full-ad-parabola/occlusion: 0x01109f026f818b4a",
            "pyramid-negative-no-lr/planar: 0xbaff027788b44269",
            "pyramid-negative-no-lr/occlusion: 0xa2a82ec6739f81c0",
        ];
        assert_eq!(got, want, "got:\n{}", got.join("\n"));
    }

    #[test]
    fn parallel_result_is_deterministic() {
        let (l, r) = occlusion_pair();
        let a = census_sgm(&l, &r, &SgmParams::default()).unwrap();
        let b = census_sgm(&l, &r, &SgmParams::default()).unwrap();
        assert_eq!(a, b);
    }

    /// Census of pixel `(x, y)` the slow way: window offsets in row-major order, centre
    /// skipped, the first offset's bit highest, borders replicated.
    fn census_at(img: &GrayImage, x: i64, y: i64, hw: i64, hh: i64) -> u64 {
        let (w, h) = (img.width() as i64, img.height() as i64);
        let at =
            |x: i64, y: i64| img.get_pixel(x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32)[0];
        let centre = at(x, y);
        let mut bits = 0u64;
        for dy in -hh..=hh {
            for dx in -hw..=hw {
                if (dx, dy) != (0, 0) {
                    bits = (bits << 1) | u64::from(at(x + dx, y + dy) < centre);
                }
            }
        }
        bits
    }

    /// The matching cost volume pixel by pixel from its definition (module docs): each
    /// partner's census and AD cost at `ratio * d` along its direction (costs at the two
    /// nearest pixels interpolated for a fractional position; a match outside the partner
    /// costs the pair's maximum with one partner, a quarter of it with several), the mean over
    /// the partners rounded to nearest.
    fn matching_costs_reference(
        reference: &GrayImage,
        partners: &[Partner<'_>],
        bands: &Bands,
        p: &SgmParams,
    ) -> Vec<u16> {
        let (w, h) = (reference.width() as i64, reference.height() as i64);
        let (hw, hh) = (p.census_half_width as i64, p.census_half_height as i64);
        let lut = ad_lut(p);
        let outside = if partners.len() == 1 {
            pair_max_cost(p)
        } else {
            pair_max_cost(p) / 4
        };
        let mut out = Vec::new();
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let cl = census_at(reference, x, y, hw, hh);
                let il = reference.get_pixel(x as u32, y as u32)[0];
                for k in 0..bands.width[i] {
                    let d = bands.lo[i] + k as i32;
                    let mut sum = 0u32;
                    for q in partners {
                        let cost_at = |pos: i64| {
                            let (xr, yr) = match q.along {
                                Along::X => (pos, y),
                                Along::Y => (x, pos),
                            };
                            let cr = census_at(q.image, xr, yr, hw, hh);
                            let ir = q.image.get_pixel(xr as u32, yr as u32)[0];
                            4 * (cl ^ cr).count_ones() as u16 + lut[il.abs_diff(ir) as usize]
                        };
                        let (pos, len) = match q.along {
                            Along::X => (x, w),
                            Along::Y => (y, h),
                        };
                        let c = if q.ratio == 1.0 {
                            let at = pos - i64::from(d);
                            if (0..len).contains(&at) {
                                cost_at(at)
                            } else {
                                outside
                            }
                        } else {
                            let at = pos as f32 - d as f32 * q.ratio;
                            let i0 = at.floor();
                            if i0 >= 0.0 && (i0 as i64) + 1 < len {
                                let (c0, c1) = (
                                    f32::from(cost_at(i0 as i64)),
                                    f32::from(cost_at(i0 as i64 + 1)),
                                );
                                (c0 + (at - i0) * (c1 - c0)).round() as u16
                            } else {
                                outside
                            }
                        };
                        sum += u32::from(c);
                    }
                    let n = partners.len() as u32;
                    out.push(((sum + n / 2) / n) as u16);
                }
            }
        }
        out
    }

    /// Seeded noise images of one size (blurred, so that interpolated costs vary smoothly).
    fn noise_images(w: u32, h: u32, n: usize, seed: u64) -> Vec<GrayImage> {
        (0..n)
            .map(|i| {
                let t = Texture::new(w as usize, h as usize, seed + i as u64);
                GrayImage::from_fn(w, h, |x, y| image::Luma([t.at(x as f32, y as usize)]))
            })
            .collect()
    }

    #[test]
    fn fused_cost_volume_equals_the_per_pixel_reference() {
        let (w, h) = (37u32, 29u32);
        let imgs = noise_images(w, h, 4, 31);
        let (wu, hu) = (w as usize, h as usize);
        let partner = |i: usize, along, ratio| Partner {
            image: &imgs[i],
            along,
            ratio,
        };
        let layouts: Vec<Vec<Partner<'_>>> = vec![
            vec![partner(1, Along::X, 1.0)],
            vec![partner(1, Along::X, 1.0), partner(2, Along::Y, 1.0)],
            vec![partner(1, Along::X, 1.0), partner(2, Along::Y, 1.5)],
            vec![partner(1, Along::X, 1.0), partner(2, Along::Y, 0.7)],
            vec![partner(1, Along::X, 1.0), partner(2, Along::X, 2.0)],
            vec![
                partner(1, Along::X, 1.0),
                partner(2, Along::Y, 1.25),
                partner(3, Along::X, 0.5),
            ],
        ];
        // Bands: the full range (negative too), and per-pixel bands around centres that vary,
        // leave the range or are invalid.
        let centre: Vec<f32> = (0..wu * hu)
            .map(|i| {
                let (x, y) = (i % wu, i / wu);
                if (x + 2 * y) % 13 == 0 {
                    f32::INFINITY
                } else {
                    ((x * 7 + y * 3) % 40) as f32 - 8.3
                }
            })
            .collect();
        let band_sets = [
            Bands::full(wu, hu, 0, 24),
            Bands::full(wu, hu, -9, 40),
            Bands::from_centre(&centre, wu, hu, 3, -4, 30),
        ];
        for ad_weight in [0, 20] {
            let p = SgmParams {
                ad_weight,
                census_half_width: 3,
                census_half_height: 2,
                ..SgmParams::default()
            };
            for partners in &layouts {
                let planes: Vec<Plane<'_>> = partners
                    .iter()
                    .map(|q| Plane {
                        px: Cow::Borrowed(q.image.as_raw()),
                        along: q.along,
                        ratio: q.ratio,
                    })
                    .collect();
                for bands in &band_sets {
                    let fast = matching_costs(imgs[0].as_raw(), &planes, wu, hu, bands, &p);
                    let slow = matching_costs_reference(&imgs[0], partners, bands, &p);
                    let layout: Vec<_> = partners.iter().map(|q| (q.along, q.ratio)).collect();
                    assert!(fast == slow, "ad {ad_weight}, partners {layout:?}");
                }
            }
        }
    }

    /// A scene that one pair alone cannot match: periodic along `periodic` (period 10 px, the
    /// other direction random), so the pair along that direction sees the same window every 10
    /// disparities (the true one in the middle of the range, so that neither border picks it).
    /// Disparity `d` for the pair beside the reference, `ratio * d` (an integer here) for the
    /// pair below.
    fn periodic_trinocular(d: u32, ratio: f32, periodic: Along) -> [GrayImage; 3] {
        let (w, h) = (160u32, 120u32);
        let t = Texture::new(256, 256, 5);
        let scene = |x: u32, y: u32| match periodic {
            Along::X => t.at((x % 10) as f32, y as usize),
            Along::Y => t.at(x as f32, (y % 10) as usize),
        };
        let dv = (ratio * d as f32).round() as u32;
        [
            GrayImage::from_fn(w, h, |x, y| image::Luma([scene(x, y)])),
            GrayImage::from_fn(w, h, |x, y| image::Luma([scene(x + d, y)])),
            GrayImage::from_fn(w, h, |x, y| image::Luma([scene(x, y + dv)])),
        ]
    }

    /// Pixels off by more than 1 px (invalid counts as bad) over the interior both pairs see.
    fn bad_1(disp: &DisparityMap, truth: f32) -> f64 {
        let (mut bad, mut n) = (0, 0);
        for y in 24..disp.height - 8 {
            for x in 24..disp.width - 8 {
                n += 1;
                if disp.get(x, y).is_none_or(|v| (v - truth).abs() > 1.0) {
                    bad += 1;
                }
            }
        }
        bad as f64 / n as f64
    }

    #[test]
    fn fusion_resolves_what_either_pair_alone_cannot() {
        let d = 14u32;
        for (ratio, search, periodic) in [
            (1.0, SgmSearch::Full, Along::X),
            (1.0, SgmSearch::Pyramid, Along::Y),
            (1.5, SgmSearch::Full, Along::Y),
            (1.5, SgmSearch::Pyramid, Along::X),
        ] {
            let [reference, right, below] = periodic_trinocular(d, ratio, periodic);
            let p = SgmParams {
                search,
                ..no_fill()
            };
            let beside = Partner {
                image: &right,
                along: Along::X,
                ratio: 1.0,
            };
            let under = Partner {
                image: &below,
                along: Along::Y,
                ratio,
            };
            let h_only = sgm_disparity_multi(&reference, &[beside], &p).unwrap();
            // The pair below alone, in its own disparity units (range scaled by the ratio).
            let v_own = sgm_disparity_multi(
                &reference,
                &[Partner {
                    ratio: 1.0,
                    ..under
                }],
                &SgmParams {
                    num_disparities: (32.0 * ratio) as u32,
                    ..p.clone()
                },
            )
            .unwrap();
            let fused = sgm_disparity_multi(&reference, &[beside, under], &p).unwrap();
            let d = d as f32;
            let (bh, bv, bf) = (
                bad_1(&h_only, d),
                bad_1(&v_own, ratio * d),
                bad_1(&fused, d),
            );
            let case = format!("ratio {ratio}, {search:?}, periodic along {periodic:?}");
            eprintln!("{case}: bad-1 beside {bh:.4}, below {bv:.4}, fused {bf:.4}");
            let ambiguous = if periodic == Along::X { bh } else { bv };
            assert!(
                ambiguous > 0.2,
                "{case}: the ambiguous pair alone {ambiguous}"
            );
            assert!(
                bf < 0.01 && bf <= bh.min(bv),
                "{case}: fused {bf} ({bh}, {bv})"
            );
        }
    }

    #[test]
    fn a_first_partner_below_matches_the_transposed_images() {
        // Along y the matcher works on the transposed images with the census window turned:
        // bit for bit the pair matcher on transposed images, transposed back.
        let (l, r) = planar_pair(120, 90, 5.0, 0.03, 0.02);
        let t = |img: &GrayImage| {
            GrayImage::from_fn(img.height(), img.width(), |x, y| *img.get_pixel(y, x))
        };
        let (lt, rt) = (t(&l), t(&r));
        for search in [SgmSearch::Full, SgmSearch::Pyramid] {
            let p = SgmParams {
                search,
                ..SgmParams::default()
            };
            let below = Partner {
                image: &rt,
                along: Along::Y,
                ratio: 1.0,
            };
            let vertical = sgm_disparity_multi(&lt, &[below], &p).unwrap();
            let turned = SgmParams {
                census_half_width: p.census_half_height,
                census_half_height: p.census_half_width,
                ..p.clone()
            };
            let pair = sgm_disparity(&l, &r, &turned).unwrap();
            assert_eq!((vertical.width, vertical.height), (90, 120));
            assert_eq!(vertical.data, transpose(&pair.data, 120, 90), "{search:?}");
        }
    }

    #[test]
    fn one_horizontal_partner_is_the_pair_matcher() {
        let (l, r) = occlusion_pair();
        let beside = Partner {
            image: &r,
            along: Along::X,
            ratio: 1.0,
        };
        for (name, params) in golden_cases() {
            let multi = sgm_disparity_multi(&l, &[beside], &params).unwrap();
            let pair = sgm_disparity(&l, &r, &params).unwrap();
            assert_eq!(map_hash(&multi), map_hash(&pair), "{name}");
        }
    }

    #[test]
    fn fused_parallel_equals_serial() {
        let [reference, right, below] = periodic_trinocular(14, 1.5, Along::X);
        let partners = [
            Partner {
                image: &right,
                along: Along::X,
                ratio: 1.0,
            },
            Partner {
                image: &below,
                along: Along::Y,
                ratio: 1.5,
            },
        ];
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        for search in [SgmSearch::Full, SgmSearch::Pyramid] {
            let p = SgmParams {
                search,
                ..SgmParams::default()
            };
            let a = sgm_disparity_multi(&reference, &partners, &p).unwrap();
            let b = pool.install(|| sgm_disparity_multi(&reference, &partners, &p).unwrap());
            assert_eq!(map_hash(&a), map_hash(&b), "{search:?}");
        }
    }

    #[test]
    fn partner_errors_are_reported() {
        let a = GrayImage::new(64, 48);
        let b = GrayImage::new(64, 47);
        let p = SgmParams::default();
        let q = |image, along, ratio| Partner {
            image,
            along,
            ratio,
        };
        assert_eq!(sgm_disparity_multi(&a, &[], &p), Err(SgmError::NoPartners));
        assert!(matches!(
            sgm_disparity_multi(&a, &[q(&a, Along::X, 1.0), q(&b, Along::Y, 1.0)], &p),
            Err(SgmError::SizeMismatch {
                right_height: 47,
                ..
            })
        ));
        assert_eq!(
            census_sgm_multi(&a, &[q(&a, Along::X, 2.0)], &p),
            Err(SgmError::PartnerRatio {
                index: 0,
                ratio: 2.0
            })
        );
        for bad in [0.0, -1.0, f32::NAN, f32::INFINITY] {
            assert!(matches!(
                pyramid_census_sgm_multi(&a, &[q(&a, Along::Y, 1.0), q(&a, Along::X, bad)], &p),
                Err(SgmError::PartnerRatio { index: 1, .. })
            ));
        }
        // Every partner's cost at its largest (all bits, AD at 255) must sum inside u16.
        let heavy = SgmParams {
            ad_weight: 64,
            ad_truncation: 255,
            ..p.clone()
        };
        let many = vec![q(&a, Along::X, 1.0); 52];
        assert_eq!(
            census_sgm_multi(&a, &many, &heavy),
            Err(SgmError::TooManyPartners {
                partners: 52,
                max: 51
            })
        );
        assert!(census_sgm_multi(&a, &many[..51], &heavy).is_ok());
        // The pair's checks hold for a partner set too.
        let tiny = GrayImage::new(12, 12);
        assert!(matches!(
            pyramid_census_sgm_multi(&tiny, &[q(&tiny, Along::Y, 1.0)], &p),
            Err(SgmError::ImageTooSmall { .. })
        ));
    }
}
