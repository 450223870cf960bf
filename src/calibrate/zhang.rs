//! Zhang's calibration of one camera from views of a planar board, and the board bundle
//! adjustment that [`super::rig`] reuses for several cameras.
//!
//! # Problem
//!
//! Each view is a list of board corners: the corner on the board (`p_in_board`, metres, on the
//! board's `z = 0` plane, e.g. `(col * square, row * square, 0)`) and its detected pixel. A
//! view may hold part of the board; it needs at least 4 corners, not collinear, all finite.
//! From 3 or more such views [`calibrate_camera`] estimates the camera of [`crate::rig::camera`]
//! (fx, fy, cx, cy and Brown-Conrady k1 k2 p1 p2, optionally k3; OpenCV's model and order,
//! pixel centres at integer coordinates) and every view's `cam_from_board`, as OpenCV's
//! `calibrateCamera` does.
//!
//! # Method (Z. Zhang, "A flexible new technique for camera calibration", IEEE PAMI 22(11),
//! 2000; the numbers are its equations)
//!
//! 1. [`homography_dlt`]: per view the homography `pixel ~ H (x, y, 1)` from the board plane
//!    (the normalised DLT of Hartley and Zisserman, alg. 4.2, shared with
//!    [`crate::geometry::two_view::homography_dlt`]). Distortion is ignored here.
//! 2. [`intrinsics_from_homographies`]: `H = λ K [r1 r2 t]` and `r1 ⟂ r2`, `|r1| = |r2|` give
//!    two linear equations per view in the image of the absolute conic `B = K⁻ᵀ K⁻¹` (eq. 3-4,
//!    8-9: `v12ᵀ b = 0`, `(v11 - v22)ᵀ b = 0`, `b = (B11, B12, B22, B13, B23, B33)`), solved as
//!    the null vector of the stacked `V` (with its columns equilibrated, since `B11 ~ 1/f²` and
//!    `B33 ~ 1`); K follows in closed form (Appendix B). Three views give the general `K`
//!    (with skew); two views assume zero skew (`B12 = 0`); one view cannot fix the principal
//!    point, so [`intrinsics_from_homographies_with_principal_point`] takes it as known (the
//!    image centre, `((width - 1) / 2, (height - 1) / 2)`) and solves for fx, fy alone.
//!    [`calibrate_camera`] uses the general form and falls back to the centred one when the
//!    general one is not positive definite or implausible (strong distortion, nearly parallel
//!    boards). The skew is dropped: the camera model has none.
//! 3. [`pose_from_homography`]: `[r1 r2 t] = K⁻¹ H / |K⁻¹ h1|` (§3.1), the sign chosen so that
//!    the board is in front (`t_z > 0`), `r3 = r1 × r2`, and `R` the nearest rotation by SVD.
//! 4. Levenberg-Marquardt over the intrinsics (starting with zero distortion) and every view's
//!    pose, minimising the reprojection error `Σ |project(cam_from_board p) - pixel|²` (eq. 10
//!    with distortion, §3.3).
//! 5. Views whose RMS is far above the others are dropped and the problem is re-solved (see
//!    [`CalibParams::outlier_ratio`]).
//!
//! # The bundle (shared with [`super::rig`])
//!
//! The unknowns are, per camera, its free intrinsics ([`CalibParams::k3`] and
//! [`CalibParams::fix_aspect`] choose 7 to 9 of `fx fy cx cy k1 k2 p1 p2 k3`), per camera `i >=
//! 1` its pose `cam_i_from_cam0`, and per capture the board pose `cam0_from_board` (one camera:
//! `cam0_from_board` is the view's `cam_from_board`). A corner `p` seen by camera `i` in capture
//! `c` is at `y = T_c p` in cam0 and `q = E_i y` in camera `i`, and its residual is `r =
//! project_i(q) - pixel`.
//!
//! - Intrinsics are updated additively; poses on the manifold, perturbed on the left through
//!   [`se3::exp`] (`T <- exp(ξ) T`, `ξ = (ρ, φ)`, translation first), as in
//!   [`crate::geometry::pnp`]. Since `exp(ξ) q ≈ q + ρ + φ × q`, `∂q/∂ξ = [I | -[q]×]`, so
//!   `∂r/∂ξ_E = J_p [I | -[q]×]` and `∂r/∂ξ_T = J_p R_E [I | -[y]×]` with `J_p = ∂ pixel / ∂q`
//!   ([`Camera::project_with_jacobian`]); `∂r/∂intrinsics` is
//!   [`Camera::intrinsics_jacobian`], with the fx and fy columns summed when `fix_aspect`
//!   makes them one parameter. All are checked against central differences in the tests.
//! - Sparsity: each board pose touches only its own 6 columns, so the normal equations are
//!   `[[U, W], [Wᵀ, V]]` with `V` block diagonal (6x6 per capture). Each step eliminates the
//!   board poses by the Schur complement `S = U - Σ W_c V_c⁻¹ W_cᵀ` (dense, over the intrinsics
//!   and relative poses: 8 or 9 unknowns for one camera, 39 for a triple with k3), solves `S` by
//!   Cholesky and back-substitutes each capture's 6-vector. Cost per iteration is linear in the
//!   number of captures.
//! - Damping: Marquardt's, `diag += λ max(diag, 1e-12)` on both `U` and every `V_c`; `λ` starts
//!   at 1e-3, is divided by 10 after an accepted step (floor 1e-12) and multiplied by 10 after
//!   a rejected one; the iteration gives up (`NoProgress`) when `λ` passes 1e16.
//! - Stopping: an accepted step that lowers the cost by less than
//!   [`CalibParams::relative_cost_tolerance`] (relative) ends the solve as `Converged`; a zero
//!   cost too; otherwise `NoProgress` (no step lowers the cost: the rounding floor of an exact
//!   problem) or `MaxIterations`. Non-convergence is an outcome
//!   ([`MonoCalibration::termination`]), not an error.
//!
//! # RMS
//!
//! As OpenCV's `calibrateCamera`: `rms_px = sqrt(Σ |r|² / N)` over the `N` corners used, `|r|`
//! the 2D pixel error; a view's RMS is the same over its corners. With Gaussian noise of `σ`
//! px per coordinate it is about `σ √2`.
//!
//! # Limits
//!
//! - No skew, no thin-prism or rational terms, no fisheye model; one board, planar.
//! - The closed form ignores distortion: with strong distortion and few, similar views the
//!   initial guess (and so the minimum LM finds) can be poor; vary the board's tilt.
//! - A board corner must be in front of the camera at the initial guess, else the solve fails
//!   ([`CalibrateError::LmFailed`]).
//!
//! # Example
//!
//! ```
//! use nalgebra::{Isometry3, Point3, Vector2, Vector3};
//! use reefmap::calibrate::zhang::{CalibParams, calibrate_camera};
//! use reefmap::rig::{Camera, Distortion};
//!
//! let truth = Camera {
//!     name: "left".into(), width: 640, height: 480,
//!     fx: 536.0, fy: 536.0, cx: 342.0, cy: 235.0,
//!     dist: Distortion::from([-0.26, -0.05, 0.0018, -0.0003, 0.0]),
//! };
//! let corners: Vec<Vector3<f64>> = (0..54)
//!     .map(|k| Vector3::new((k % 9) as f64 * 0.025, (k / 9) as f64 * 0.025, 0.0))
//!     .collect();
//! let views: Vec<_> = [(0.3, 0.0), (-0.3, 0.2), (0.1, -0.35), (0.0, 0.4)]
//!     .iter()
//!     .map(|&(ax, ay)| {
//!         let cam_from_board =
//!             Isometry3::new(Vector3::new(-0.1, -0.06, 0.5), Vector3::new(ax, ay, 0.1));
//!         corners
//!             .iter()
//!             .map(|p| (*p, truth.project(&(cam_from_board * Point3::from(*p)).coords).unwrap()))
//!             .collect::<Vec<(Vector3<f64>, Vector2<f64>)>>()
//!     })
//!     .collect();
//! let calib = calibrate_camera("left", 640, 480, &views, &CalibParams::default())?;
//! assert!((calib.camera.fx - 536.0).abs() < 1e-4 && calib.rms_px < 1e-6);
//! # Ok::<(), reefmap::calibrate::zhang::CalibrateError>(())
//! ```

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix2x6, Matrix3, Matrix3x6, Matrix6, Point3, Rotation3,
    SMatrix, Translation3, UnitQuaternion, Vector2, Vector3, Vector6,
};
use serde::{Deserialize, Serialize};

use crate::geometry::lm::Termination;
use crate::geometry::{se3, so3, two_view};
use crate::rig::{Camera, Distortion};

/// One board corner of a view: its position on the board (metres, `z = 0`) and its pixel.
pub type BoardCorner = (Vector3<f64>, Vector2<f64>);

/// Fewest usable views [`calibrate_camera`] (and every camera of [`super::rig`]) needs: the
/// closed form needs 3 for a general `K`, and 3 views are also the fewest that keep the
/// 8-9 intrinsics of the full model well determined.
pub const MIN_VIEWS: usize = 3;

/// Fewest corners of a view: a homography has 8 degrees of freedom.
pub const MIN_CORNERS: usize = 4;

/// A view is collinear (and skipped) when the smaller principal spread of its points, on the
/// board or in the image, is below this fraction of the larger.
const MIN_SPREAD_RATIO: f64 = 1e-3;

/// Board corners must lie on the board's `z = 0` plane to within this (metres).
const BOARD_PLANE_TOLERANCE_M: f64 = 1e-6;

const INITIAL_LAMBDA: f64 = 1e-3;
const MIN_LAMBDA: f64 = 1e-12;
const MAX_LAMBDA: f64 = 1e16;
/// Marquardt's damping scales each diagonal entry, floored at this (unobserved parameters).
const DAMPING_FLOOR: f64 = 1e-12;

/// Settings of [`calibrate_camera`] and [`super::rig::calibrate_rig`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CalibParams {
    /// Estimate k3 (the `r⁶` term). Off (the default, OpenCV's `CALIB_FIX_K3`): k3 stays 0.
    pub k3: bool,
    /// Square pixels: one focal length for fx and fy (OpenCV's `CALIB_FIX_ASPECT_RATIO` with
    /// an aspect ratio of 1). Default off.
    pub fix_aspect: bool,
    /// Levenberg-Marquardt iterations per solve (each re-solve after dropping views has as
    /// many again). Default 100; the solves in the tests converge in 7 to 20.
    pub max_iterations: usize,
    /// A solve has converged when an accepted step lowers the cost by less than this fraction
    /// of it. Default 1e-12.
    pub relative_cost_tolerance: f64,
    /// A view is dropped, and the problem re-solved, when its RMS exceeds both
    /// `outlier_ratio` times the median view RMS of its camera and [`Self::outlier_min_rms_px`].
    /// Default 4: a view's RMS over some 50 corners varies by a few percent under pixel noise
    /// alone, so four times the median means a view that differs in kind (a misdetection,
    /// blur, a board that moved). On OpenCV's sample images most views lie at 0.15-0.3 px
    /// about a 0.2 px median: left02 and right02 (1.2 px, 5-6 times the median) are dropped,
    /// right05 (0.63 px) is kept; a ratio of 3 would sit right on right05 (3.03 times its
    /// camera's median once right02 is gone). `f64::INFINITY` keeps every view. Views are never dropped below [`MIN_VIEWS`] per
    /// camera (the worst go first).
    pub outlier_ratio: f64,
    /// The RMS below which no view is dropped, whatever the median (pixels). Default 0.5: an
    /// exact or nearly exact fit has a tiny median, and its views must not be dropped for
    /// rounding.
    pub outlier_min_rms_px: f64,
    /// How many times views may be dropped and the problem re-solved. Default 3.
    pub max_outlier_rounds: usize,
}

impl Default for CalibParams {
    fn default() -> Self {
        Self {
            k3: false,
            fix_aspect: false,
            max_iterations: 100,
            relative_cost_tolerance: 1e-12,
            outlier_ratio: 4.0,
            outlier_min_rms_px: 0.5,
            max_outlier_rounds: 3,
        }
    }
}

/// What became of one input view.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewReport {
    /// The view's index in the input.
    pub index: usize,
    /// The view's RMS reprojection error under the final model (px); also for a dropped
    /// outlier. NaN for a view skipped before the solve (too few or degenerate corners).
    pub rms_px: f64,
    /// Whether the final solve used the view.
    pub used: bool,
    /// Why the view was skipped or dropped; `None` for a used view.
    pub note: Option<String>,
}

/// The result of [`calibrate_camera`].
#[derive(Debug, Clone, PartialEq)]
pub struct MonoCalibration {
    pub camera: Camera,
    /// Per input view, the board's pose in the camera (`p_in_cam = cam_from_board *
    /// p_in_board`); `None` for a view not used in the final solve.
    pub cam_from_board: Vec<Option<Isometry3<f64>>>,
    /// RMS reprojection error over the corners of the used views (px; see the module docs).
    pub rms_px: f64,
    /// Standard deviations of `fx fy cx cy k1 k2 p1 p2 k3` (in
    /// [`crate::rig::camera::INTRINSIC_PARAMETERS`] order) from the Gauss-Newton covariance
    /// `σ² (JᵀJ)⁻¹`, `σ²` estimated from the residuals (OpenCV's `stdDeviationsIntrinsics`);
    /// 0 for a parameter held fixed (k3 without [`CalibParams::k3`]); NaN when not determined.
    pub intrinsics_std: [f64; 9],
    /// One report per input view, in input order.
    pub views: Vec<ViewReport>,
    /// Levenberg-Marquardt iterations, over all solves.
    pub iterations: usize,
    /// How the last solve ended.
    pub termination: Termination,
}

/// Why a calibration could not be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrateError {
    /// Fewer usable views than [`MIN_VIEWS`] (views need 4 or more finite, non-collinear
    /// corners on the board plane and a pose).
    #[error(
        "camera {camera}: {usable} usable board views, need at least {required} to estimate \
         fx, fy, cx, cy and distortion"
    )]
    TooFewViews {
        camera: String,
        usable: usize,
        required: usize,
    },
    /// The closed form found no positive definite image of the absolute conic.
    #[error(
        "camera {camera}: the homographies of its {views} views give no valid intrinsics \
         (boards nearly parallel to each other, or corners not matching the board)"
    )]
    DegenerateHomographies { camera: String, views: usize },
    /// Levenberg-Marquardt could not start or ended on non-finite values.
    #[error("camera {camera}: Levenberg-Marquardt failed: {reason}")]
    LmFailed { camera: String, reason: String },
    /// A setting out of range.
    #[error("calibration setting {field} = {value} is out of range ({expected})")]
    InvalidParams {
        field: &'static str,
        value: f64,
        expected: &'static str,
    },
    /// An image size of zero.
    #[error("camera {camera}: image size {width}x{height} is empty")]
    EmptyImage {
        camera: String,
        width: u32,
        height: u32,
    },
    /// The rig's camera names and image sizes differ in number, or name no camera.
    #[error("rig: {names} camera names and {sizes} image sizes (need as many, at least one)")]
    RigShape { names: usize, sizes: usize },
    /// A capture lists detections for another number of cameras than the rig has.
    #[error("rig capture {capture}: {got} camera detections, the rig has {expected} cameras")]
    CaptureShape {
        capture: usize,
        got: usize,
        expected: usize,
    },
    /// A camera never shares a used capture with cam0, so its pose relative to cam0 is unknown.
    #[error(
        "rig: camera {camera} never sees the board in a capture that cam0 also uses, so its \
         pose relative to cam0 is unknown"
    )]
    NoCommonCaptures { camera: String },
}

/// Check the settings of a calibration.
pub(super) fn check_params(params: &CalibParams) -> Result<(), CalibrateError> {
    let invalid = |field, value: f64, expected| {
        Err(CalibrateError::InvalidParams {
            field,
            value,
            expected,
        })
    };
    if params.max_iterations == 0 {
        return invalid("max_iterations", 0.0, ">= 1");
    }
    let tol = params.relative_cost_tolerance;
    if !(tol.is_finite() && tol >= 0.0) {
        return invalid("relative_cost_tolerance", tol, "finite, >= 0");
    }
    // INFINITY (keep every view) is allowed; NaN is not.
    if params.outlier_ratio.is_nan() || params.outlier_ratio < 1.0 {
        return invalid("outlier_ratio", params.outlier_ratio, ">= 1 or inf");
    }
    if params.outlier_min_rms_px.is_nan() || params.outlier_min_rms_px < 0.0 {
        return invalid("outlier_min_rms_px", params.outlier_min_rms_px, ">= 0");
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Closed forms
// ---------------------------------------------------------------------------------------------

/// The smaller principal spread (standard deviation) of 2D points over the larger: 0 for
/// collinear points, about 1 for an even spread; 0 for non-finite input.
fn spread_ratio(points: impl Iterator<Item = Vector2<f64>> + Clone) -> f64 {
    let n = points.clone().count() as f64;
    let mean = points.clone().sum::<Vector2<f64>>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for p in points {
        let d = p - mean;
        (sxx, sxy, syy) = (sxx + d.x * d.x, sxy + d.x * d.y, syy + d.y * d.y);
    }
    // Eigenvalues of the 2x2 scatter matrix.
    let half_trace = 0.5 * (sxx + syy);
    let root = (0.25 * (sxx - syy) * (sxx - syy) + sxy * sxy).sqrt();
    let (large, small) = (half_trace + root, (half_trace - root).max(0.0));
    let ratio = (small / large).sqrt();
    if ratio.is_finite() { ratio } else { 0.0 }
}

/// The homography `pixel ~ H (x, y, 1)` from board-plane points `(x, y)` (metres) to pixels,
/// by the normalised DLT (Hartley and Zisserman, alg. 4.2, via
/// [`two_view::homography_dlt`]), scaled to unit Frobenius norm.
///
/// `None` with fewer than 4 pairs, non-finite input, (nearly) collinear points on either side,
/// or a singular result. Exact (to rounding) on noise-free points.
///
/// ```
/// use nalgebra::{Matrix3, Vector2, Vector3};
/// use reefmap::calibrate::zhang::homography_dlt;
/// let truth = Matrix3::new(500.0, 20.0, 300.0, -10.0, 480.0, 200.0, 0.1, -0.2, 1.0);
/// let pairs: Vec<_> = [(0.0, 0.0), (0.2, 0.0), (0.2, 0.1), (0.0, 0.1), (0.1, 0.05)]
///     .iter()
///     .map(|&(x, y)| {
///         let q = truth * Vector3::new(x, y, 1.0);
///         (Vector2::new(x, y), Vector2::new(q.x / q.z, q.y / q.z))
///     })
///     .collect();
/// let h = homography_dlt(&pairs).unwrap();
/// assert!((h / h[(2, 2)] - truth).norm() < 1e-9 * truth.norm());
/// ```
pub fn homography_dlt(points: &[(Vector2<f64>, Vector2<f64>)]) -> Option<Matrix3<f64>> {
    if points.len() < MIN_CORNERS {
        return None;
    }
    let collinear = |ratio: f64| ratio < MIN_SPREAD_RATIO;
    if collinear(spread_ratio(points.iter().map(|p| p.0)))
        || collinear(spread_ratio(points.iter().map(|p| p.1)))
    {
        return None;
    }
    let h = two_view::homography_dlt(points)?;
    let sv = h.singular_values();
    let (max, min) = (sv.max(), sv.min());
    (min > 1e-12 * max && h.iter().all(|v| v.is_finite())).then_some(h)
}

/// Zhang's `v_ij` (eq. 7): `h_iᵀ B h_j = v_ijᵀ b` for the columns `h_i`, `h_j` of `H`.
fn conic_row(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 6] {
    let (a, b) = (h.column(i), h.column(j));
    [
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[1] * b[1],
        a[2] * b[0] + a[0] * b[2],
        a[2] * b[1] + a[1] * b[2],
        a[2] * b[2],
    ]
}

/// The unit null vector of `a` (the right singular vector of the smallest singular value),
/// with the columns equilibrated first so that unknowns of very different sizes are solved
/// alike; rows are padded with zeros to at least the column count (a thin SVD).
fn null_vector(a: &DMatrix<f64>) -> Option<DVector<f64>> {
    let cols = a.ncols();
    if a.iter().any(|v| !v.is_finite()) || cols == 0 {
        return None;
    }
    let scale: Vec<f64> = a
        .column_iter()
        .map(|c| {
            let n = c.norm();
            if n > 0.0 { 1.0 / n } else { 1.0 }
        })
        .collect();
    let mut m = DMatrix::<f64>::zeros(a.nrows().max(cols), cols);
    for (j, s) in scale.iter().enumerate() {
        for i in 0..a.nrows() {
            m[(i, j)] = a[(i, j)] * s;
        }
    }
    let svd = m.svd(false, true);
    let v_t = svd.v_t?;
    let smallest = svd.singular_values.argmin().0;
    let x = DVector::from_fn(cols, |j, _| v_t[(smallest, j)] * scale[j]);
    let n = x.norm();
    (n.is_finite() && n > 0.0).then(|| x / n)
}

/// `K` from the image of the absolute conic `b = (B11, B12, B22, B13, B23, B33)` (any scale or
/// sign), Zhang's Appendix B; `None` unless `B` is positive definite.
fn intrinsics_from_conic(b: &[f64; 6]) -> Option<Matrix3<f64>> {
    let sign = if b[0] < 0.0 { -1.0 } else { 1.0 };
    let [b11, b12, b22, b13, b23, b33] = b.map(|v| v * sign);
    let d = b11 * b22 - b12 * b12;
    if !(b11 > 0.0 && d > 0.0) {
        return None;
    }
    let v0 = (b12 * b13 - b11 * b23) / d;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    if lambda.is_nan() || lambda <= 0.0 {
        return None;
    }
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / d).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    let k = Matrix3::new(alpha, gamma, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    k.iter().all(|v| v.is_finite()).then_some(k)
}

/// The intrinsic matrix `K = [[fx, s, cx], [0, fy, cy], [0, 0, 1]]` from the board
/// homographies of several views (any scale), by Zhang's closed form (module docs, step 2).
///
/// With 3 or more views `K` is general (the skew `s` estimated); with exactly 2 views the skew
/// is assumed zero. One view cannot fix the principal point: use
/// [`intrinsics_from_homographies_with_principal_point`] (with the image centre). Distortion is
/// ignored: on distorted pixels the result is a starting guess.
///
/// `None` for fewer than 2 homographies, non-finite input, or when the estimated conic is not
/// positive definite (nearly parallel boards, noise).
///
/// ```
/// use nalgebra::{Matrix3, Rotation3, Vector3};
/// use reefmap::calibrate::zhang::intrinsics_from_homographies;
/// let k = Matrix3::new(536.0, 0.0, 342.0, 0.0, 530.0, 235.0, 0.0, 0.0, 1.0);
/// let hs: Vec<Matrix3<f64>> = [(0.4, 0.1), (-0.3, 0.2), (0.1, -0.5)]
///     .iter()
///     .map(|&(ax, ay)| {
///         let r = Rotation3::from_scaled_axis(Vector3::new(ax, ay, 0.2));
///         let rt = Matrix3::from_columns(&[
///             r.matrix().column(0).clone_owned(),
///             r.matrix().column(1).clone_owned(),
///             Vector3::new(-0.1, -0.05, 0.6),
///         ]);
///         k * rt
///     })
///     .collect();
/// let estimate = intrinsics_from_homographies(&hs).unwrap();
/// assert!((estimate - k).norm() < 1e-6 * k.norm());
/// ```
pub fn intrinsics_from_homographies(hs: &[Matrix3<f64>]) -> Option<Matrix3<f64>> {
    if hs.len() < 2 || hs.iter().any(|h| h.iter().any(|v| !v.is_finite())) {
        return None;
    }
    // With two views B12 = 0 is imposed by leaving it out of the unknowns.
    let unknowns: &[usize] = if hs.len() == 2 {
        &[0, 2, 3, 4, 5]
    } else {
        &[0, 1, 2, 3, 4, 5]
    };
    let mut a = DMatrix::<f64>::zeros(2 * hs.len(), unknowns.len());
    for (k, h) in hs.iter().enumerate() {
        let h = h / h.norm();
        let (v12, v11, v22) = (
            conic_row(&h, 0, 1),
            conic_row(&h, 0, 0),
            conic_row(&h, 1, 1),
        );
        for (col, &j) in unknowns.iter().enumerate() {
            a[(2 * k, col)] = v12[j];
            a[(2 * k + 1, col)] = v11[j] - v22[j];
        }
    }
    let x = null_vector(&a)?;
    let mut b = [0.0; 6];
    for (col, &j) in unknowns.iter().enumerate() {
        b[j] = x[col];
    }
    intrinsics_from_conic(&b)
}

/// `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` from one or more board homographies when the
/// principal point `(cx, cy)` is known (or assumed: the image centre) and the skew is zero.
///
/// Moving the principal point to the origin leaves `B = diag(1/fx², 1/fy², 1)` up to scale, so
/// each view gives two linear equations in its three entries (Zhang's eq. 3-4); one view
/// suffices. `None` for no homography, non-finite input, or a non-positive solution.
pub fn intrinsics_from_homographies_with_principal_point(
    hs: &[Matrix3<f64>],
    principal_point: &Vector2<f64>,
) -> Option<Matrix3<f64>> {
    if hs.is_empty() || !(principal_point.x.is_finite() && principal_point.y.is_finite()) {
        return None;
    }
    let (cx, cy) = (principal_point.x, principal_point.y);
    let shift = Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let mut a = DMatrix::<f64>::zeros(2 * hs.len(), 3);
    for (k, h) in hs.iter().enumerate() {
        let h = shift * h;
        let h = h / h.norm();
        for i in 0..3 {
            a[(2 * k, i)] = h[(i, 0)] * h[(i, 1)];
            a[(2 * k + 1, i)] = h[(i, 0)] * h[(i, 0)] - h[(i, 1)] * h[(i, 1)];
        }
    }
    let x = null_vector(&a)?;
    let (inv_fx2, inv_fy2) = (x[0] / x[2], x[1] / x[2]);
    if !(inv_fx2 > 0.0 && inv_fy2 > 0.0) {
        return None;
    }
    let (fx, fy) = (1.0 / inv_fx2.sqrt(), 1.0 / inv_fy2.sqrt());
    let k = Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0);
    k.iter().all(|v| v.is_finite()).then_some(k)
}

/// The board's pose `cam_from_board` from `K` and the view's homography `H` (Zhang §3.1):
/// `[r1 r2 t] = ±K⁻¹ H / |K⁻¹ h1|` (the mean of `|K⁻¹ h1|` and `|K⁻¹ h2|`, in fact), the sign
/// that puts the board in front (`t_z > 0`), `r3 = r1 × r2`, and the rotation the nearest
/// orthonormal matrix to `[r1 r2 r3]` (by SVD, with a positive determinant).
///
/// `None` for a singular `K`, a degenerate `H`, or non-finite values.
///
/// ```
/// use nalgebra::{Isometry3, Matrix3, Vector3};
/// use reefmap::calibrate::zhang::pose_from_homography;
/// let k = Matrix3::new(536.0, 0.0, 342.0, 0.0, 536.0, 235.0, 0.0, 0.0, 1.0);
/// let cam_from_board = Isometry3::new(Vector3::new(-0.1, 0.05, 0.6), Vector3::new(0.3, -0.2, 0.1));
/// let m = cam_from_board.to_homogeneous();
/// let rt = Matrix3::from_columns(&[
///     m.fixed_view::<3, 1>(0, 0).clone_owned(),
///     m.fixed_view::<3, 1>(0, 1).clone_owned(),
///     m.fixed_view::<3, 1>(0, 3).clone_owned(),
/// ]);
/// let pose = pose_from_homography(&k, &(k * rt * -2.0)).unwrap();
/// assert!((pose.to_homogeneous() - m).norm() < 1e-12);
/// ```
pub fn pose_from_homography(k: &Matrix3<f64>, h: &Matrix3<f64>) -> Option<Isometry3<f64>> {
    let m = k.try_inverse()? * h;
    let (m1, m2, m3) = (m.column(0), m.column(1), m.column(2));
    let norm = 0.5 * (m1.norm() + m2.norm());
    if !(norm.is_finite() && norm > 0.0) {
        return None;
    }
    let scale = if m3[2] < 0.0 { -1.0 } else { 1.0 } / norm;
    let (r1, r2, t) = (m1 * scale, m2 * scale, m3 * scale);
    let r3 = r1.cross(&r2);
    let approx = Matrix3::from_columns(&[r1, r2, r3]);
    let svd = approx.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut u = u;
        u.column_mut(2).neg_mut();
        r = u * v_t;
    }
    let pose = Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
    );
    let finite = pose.to_homogeneous().iter().all(|v| v.is_finite());
    (finite && t.z > 0.0).then_some(pose)
}

/// The homography of one view, or why the view cannot be used.
fn view_homography(view: &[BoardCorner]) -> Result<Matrix3<f64>, String> {
    if view.len() < MIN_CORNERS {
        return Err(format!(
            "skipped: {} corners, need at least {MIN_CORNERS}",
            view.len()
        ));
    }
    let finite = view
        .iter()
        .all(|(p, q)| p.iter().chain(q.iter()).all(|v| v.is_finite()));
    if !finite {
        return Err("skipped: a corner is not finite".into());
    }
    if let Some((k, (p, _))) = view
        .iter()
        .enumerate()
        .find(|(_, (p, _))| p.z.abs() > BOARD_PLANE_TOLERANCE_M)
    {
        return Err(format!(
            "skipped: corner {k} is off the board plane (z = {} m)",
            p.z
        ));
    }
    if spread_ratio(view.iter().map(|(p, _)| p.xy())) < MIN_SPREAD_RATIO {
        return Err("skipped: the corners are collinear on the board".into());
    }
    if spread_ratio(view.iter().map(|(_, q)| *q)) < MIN_SPREAD_RATIO {
        return Err("skipped: the corners are collinear in the image".into());
    }
    let pairs: Vec<_> = view.iter().map(|(p, q)| (p.xy(), *q)).collect();
    homography_dlt(&pairs).ok_or_else(|| "skipped: degenerate homography".into())
}

/// Whether a closed-form `K` can start the solve: positive focal lengths within a factor 3 of
/// each other and below 100 image sizes, the principal point on the image.
fn plausible(k: &Matrix3<f64>, width: u32, height: u32) -> bool {
    let (fx, fy, cx, cy) = (k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)]);
    let size = f64::from(width.max(height));
    let aspect = fx / fy;
    fx > 0.0
        && fy > 0.0
        && fx.max(fy) < 100.0 * size
        && (1.0 / 3.0..=3.0).contains(&aspect)
        && (0.0..=f64::from(width)).contains(&cx)
        && (0.0..=f64::from(height)).contains(&cy)
}

/// The starting `K` (zero skew): Zhang's general closed form, else the one with the principal
/// point at the image centre.
fn initial_intrinsics(hs: &[Matrix3<f64>], width: u32, height: u32) -> Option<Matrix3<f64>> {
    let centre = Vector2::new(
        0.5 * (f64::from(width) - 1.0),
        0.5 * (f64::from(height) - 1.0),
    );
    let mut k = intrinsics_from_homographies(hs)
        .filter(|k| plausible(k, width, height))
        .or_else(|| {
            intrinsics_from_homographies_with_principal_point(hs, &centre)
                .filter(|k| plausible(k, width, height))
        })?;
    k[(0, 1)] = 0.0;
    Some(k)
}

// ---------------------------------------------------------------------------------------------
// The board bundle
// ---------------------------------------------------------------------------------------------

/// The nine intrinsics of [`Camera::intrinsics_jacobian`], in its column order.
fn intrinsic_values(cam: &Camera) -> [f64; 9] {
    let d = cam.dist;
    [cam.fx, cam.fy, cam.cx, cam.cy, d.k1, d.k2, d.p1, d.p2, d.k3]
}

fn with_intrinsic_values(cam: &Camera, v: &[f64; 9]) -> Camera {
    Camera {
        fx: v[0],
        fy: v[1],
        cx: v[2],
        cy: v[3],
        dist: Distortion::from([v[4], v[5], v[6], v[7], v[8]]),
        ..cam.clone()
    }
}

/// Each free parameter as the intrinsics (columns of [`Camera::intrinsics_jacobian`]) it moves.
const FREE_ALL: [&[usize]; 9] = [&[0], &[1], &[2], &[3], &[4], &[5], &[6], &[7], &[8]];
/// With `fix_aspect`: one focal length moving fx and fy together.
const FREE_SQUARE: [&[usize]; 8] = [&[0, 1], &[2], &[3], &[4], &[5], &[6], &[7], &[8]];

/// Which intrinsics a calibration estimates ([`CalibParams::k3`], [`CalibParams::fix_aspect`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct FreeIntrinsics {
    pub k3: bool,
    pub fix_aspect: bool,
}

impl FreeIntrinsics {
    pub(super) fn from_params(params: &CalibParams) -> Self {
        Self {
            k3: params.k3,
            fix_aspect: params.fix_aspect,
        }
    }

    /// The free parameters, each as the intrinsics it moves (k3 last, when free).
    fn groups(&self) -> &'static [&'static [usize]] {
        let all: &'static [&'static [usize]] = if self.fix_aspect {
            &FREE_SQUARE
        } else {
            &FREE_ALL
        };
        if self.k3 { all } else { &all[..all.len() - 1] }
    }

    /// The number of free parameters per camera (7 to 9).
    pub(super) fn len(&self) -> usize {
        self.groups().len()
    }

    /// `∂ pixel / ∂ free` from `∂ pixel / ∂ (fx … k3)`: the first [`Self::len`] columns.
    fn columns(&self, j9: &SMatrix<f64, 2, 9>) -> SMatrix<f64, 2, 9> {
        let mut out = SMatrix::<f64, 2, 9>::zeros();
        for (k, group) in self.groups().iter().enumerate() {
            for &i in group.iter() {
                let col = out.column(k) + j9.column(i);
                out.set_column(k, &col);
            }
        }
        out
    }

    /// The camera with `delta` (one entry per free parameter) added to its intrinsics.
    fn apply(&self, cam: &Camera, delta: &[f64]) -> Camera {
        let mut v = intrinsic_values(cam);
        for (group, d) in self.groups().iter().zip(delta) {
            for &i in group.iter() {
                v[i] += d;
            }
        }
        with_intrinsic_values(cam, &v)
    }
}

/// One camera's detection of the board in one capture, as the bundle sees it.
#[derive(Debug, Clone)]
pub(super) struct BundleObservation<'a> {
    pub camera: usize,
    /// Index of the capture's board pose in [`BundleState::cam0_from_board`].
    pub capture: usize,
    pub corners: &'a [BoardCorner],
    /// Whether the solve uses it (outliers are switched off).
    pub active: bool,
}

/// The unknowns of the bundle.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct BundleState {
    pub cameras: Vec<Camera>,
    /// Per camera, `cam_i_from_cam0`; `[0]` is the identity and is not estimated.
    pub cam_from_cam0: Vec<Isometry3<f64>>,
    /// Per capture, the board in cam0.
    pub cam0_from_board: Vec<Isometry3<f64>>,
}

/// A board bundle adjustment: the observations and which intrinsics are free.
#[derive(Debug, Clone)]
pub(super) struct BoardBundle<'a> {
    pub free: FreeIntrinsics,
    pub observations: Vec<BundleObservation<'a>>,
}

/// One corner's residual and its Jacobians (module docs, "The bundle").
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PointLinearisation {
    /// `project(q) - pixel` (px).
    pub residual: Vector2<f64>,
    /// `∂r / ∂ free intrinsics`: the first [`FreeIntrinsics::len`] columns.
    pub d_intrinsics: SMatrix<f64, 2, 9>,
    /// `∂r / ∂ξ` for `cam_i_from_cam0 <- exp(ξ) cam_i_from_cam0`.
    pub d_cam_from_cam0: Matrix2x6<f64>,
    /// `∂r / ∂ξ` for `cam0_from_board <- exp(ξ) cam0_from_board`.
    pub d_cam0_from_board: Matrix2x6<f64>,
}

/// `∂ (exp(ξ) q) / ∂ξ` at `ξ = 0`: `[I | -[q]×]`.
fn left_perturbation_jacobian(q: &Vector3<f64>) -> Matrix3x6<f64> {
    let mut j = Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-so3::hat(q)));
    j
}

/// Accumulated normal equations `[[U, W], [Wᵀ, V]] δ = -[g_u, g_v]` of the bundle: `U` and
/// `g_u` over the global unknowns (intrinsics, relative poses), `W`, `V` and `g_v` per capture.
struct NormalEquations {
    u: DMatrix<f64>,
    g_u: DVector<f64>,
    w: Vec<DMatrix<f64>>,
    v: Vec<Matrix6<f64>>,
    g_v: Vec<Vector6<f64>>,
    /// Captures with at least one active observation (the others get no step).
    observed: Vec<bool>,
}

/// A bundle step: the global unknowns' and each capture's 6-vector.
struct Step {
    global: DVector<f64>,
    captures: Vec<Vector6<f64>>,
}

/// Marquardt's damping of one diagonal entry.
fn damp(d: f64, lambda: f64) -> f64 {
    d + lambda * d.max(DAMPING_FLOOR)
}

impl NormalEquations {
    /// Solve the damped equations by the Schur complement on the global unknowns.
    fn solve(&self, lambda: f64) -> Option<Step> {
        let n = self.u.nrows();
        let mut s = self.u.clone();
        for i in 0..n {
            s[(i, i)] = damp(self.u[(i, i)], lambda);
        }
        let mut rhs = -&self.g_u;
        let mut v_inv = Vec::with_capacity(self.v.len());
        for (c, v) in self.v.iter().enumerate() {
            if !self.observed[c] {
                v_inv.push(Matrix6::zeros());
                continue;
            }
            let mut vd = *v;
            for i in 0..6 {
                vd[(i, i)] = damp(v[(i, i)], lambda);
            }
            let inv = vd.cholesky()?.inverse();
            let w_v_inv = &self.w[c] * inv;
            s -= &w_v_inv * self.w[c].transpose();
            rhs += &w_v_inv * self.g_v[c];
            v_inv.push(inv);
        }
        let s = (&s + s.transpose()) * 0.5;
        let global = s.cholesky()?.solve(&rhs);
        let captures = (0..self.v.len())
            .map(|c| {
                if !self.observed[c] {
                    return Vector6::zeros();
                }
                let wt_du = self.w[c].transpose() * &global;
                let wt_du = Vector6::from_iterator(wt_du.iter().copied());
                v_inv[c] * (-self.g_v[c] - wt_du)
            })
            .collect::<Vec<_>>();
        let finite = global
            .iter()
            .chain(captures.iter().flatten())
            .all(|v| v.is_finite());
        finite.then_some(Step { global, captures })
    }
}

impl BoardBundle<'_> {
    fn camera_count(state: &BundleState) -> usize {
        state.cameras.len()
    }

    /// Number of global unknowns: the free intrinsics of every camera, then 6 per camera
    /// `i >= 1` for `cam_i_from_cam0`.
    fn global_len(&self, state: &BundleState) -> usize {
        let n = Self::camera_count(state);
        n * self.free.len() + 6 * n.saturating_sub(1)
    }

    fn relative_offset(&self, state: &BundleState, camera: usize) -> usize {
        Self::camera_count(state) * self.free.len() + 6 * (camera - 1)
    }

    /// The residual of one corner seen by `camera` in `capture`; `None` behind the camera.
    pub(super) fn residual(
        state: &BundleState,
        camera: usize,
        capture: usize,
        corner: &BoardCorner,
    ) -> Option<Vector2<f64>> {
        let q =
            state.cam_from_cam0[camera] * (state.cam0_from_board[capture] * Point3::from(corner.0));
        Some(state.cameras[camera].project(&q.coords)? - corner.1)
    }

    /// The residual of one corner and its Jacobians; `None` behind the camera.
    pub(super) fn linearise_point(
        &self,
        state: &BundleState,
        camera: usize,
        capture: usize,
        corner: &BoardCorner,
    ) -> Option<PointLinearisation> {
        let cam = &state.cameras[camera];
        let cam_from_cam0 = &state.cam_from_cam0[camera];
        let y = (state.cam0_from_board[capture] * Point3::from(corner.0)).coords;
        let q = (cam_from_cam0 * Point3::from(y)).coords;
        let (pixel, j_p) = cam.project_with_jacobian(&q)?;
        let j9 = cam.intrinsics_jacobian(&q)?;
        let rotation = cam_from_cam0.rotation.to_rotation_matrix().into_inner();
        Some(PointLinearisation {
            residual: pixel - corner.1,
            d_intrinsics: self.free.columns(&j9),
            d_cam_from_cam0: j_p * left_perturbation_jacobian(&q),
            d_cam0_from_board: j_p * rotation * left_perturbation_jacobian(&y),
        })
    }

    /// `Σ |r|²` over the active observations; infinite when a corner cannot be projected.
    pub(super) fn cost(&self, state: &BundleState) -> f64 {
        let mut cost = 0.0;
        for obs in self.observations.iter().filter(|o| o.active) {
            for corner in obs.corners {
                match Self::residual(state, obs.camera, obs.capture, corner) {
                    Some(r) => cost += r.norm_squared(),
                    None => return f64::INFINITY,
                }
            }
        }
        cost
    }

    /// `(Σ |r|², corner count)` of one observation (active or not); infinite when a corner
    /// cannot be projected.
    pub(super) fn observation_cost(&self, state: &BundleState, index: usize) -> (f64, usize) {
        let obs = &self.observations[index];
        let sum = obs.corners.iter().try_fold(0.0, |acc, corner| {
            Self::residual(state, obs.camera, obs.capture, corner).map(|r| acc + r.norm_squared())
        });
        (sum.unwrap_or(f64::INFINITY), obs.corners.len())
    }

    fn normal_equations(&self, state: &BundleState) -> NormalEquations {
        let g = self.global_len(state);
        let captures = state.cam0_from_board.len();
        let mut ne = NormalEquations {
            u: DMatrix::zeros(g, g),
            g_u: DVector::zeros(g),
            w: vec![DMatrix::zeros(g, 6); captures],
            v: vec![Matrix6::zeros(); captures],
            g_v: vec![Vector6::zeros(); captures],
            observed: vec![false; captures],
        };
        let n_free = self.free.len();
        // The global columns of one residual: its camera's intrinsics, then its relative pose.
        let mut index = [0usize; 15];
        let mut columns = SMatrix::<f64, 2, 15>::zeros();
        for obs in self.observations.iter().filter(|o| o.active) {
            let c = obs.capture;
            ne.observed[c] = true;
            let relative = obs.camera > 0;
            let m = n_free + if relative { 6 } else { 0 };
            for (k, slot) in index.iter_mut().take(n_free).enumerate() {
                *slot = obs.camera * n_free + k;
            }
            if relative {
                let base = self.relative_offset(state, obs.camera);
                for k in 0..6 {
                    index[n_free + k] = base + k;
                }
            }
            for corner in obs.corners {
                let Some(lin) = self.linearise_point(state, obs.camera, c, corner) else {
                    continue;
                };
                columns
                    .fixed_view_mut::<2, 9>(0, 0)
                    .copy_from(&lin.d_intrinsics);
                if relative {
                    columns
                        .fixed_view_mut::<2, 6>(0, n_free)
                        .copy_from(&lin.d_cam_from_cam0);
                }
                let (r, jb) = (lin.residual, lin.d_cam0_from_board);
                for a in 0..m {
                    let ca = columns.column(a);
                    for b in 0..m {
                        ne.u[(index[a], index[b])] += ca.dot(&columns.column(b));
                    }
                    ne.g_u[index[a]] += ca.dot(&r);
                    let row = ca.transpose() * jb;
                    for k in 0..6 {
                        ne.w[c][(index[a], k)] += row[k];
                    }
                }
                ne.v[c] += jb.transpose() * jb;
                ne.g_v[c] += jb.transpose() * r;
            }
        }
        ne
    }

    fn apply(&self, state: &BundleState, step: &Step) -> BundleState {
        let n_free = self.free.len();
        let cameras = state
            .cameras
            .iter()
            .enumerate()
            .map(|(i, cam)| {
                let delta: Vec<f64> = (0..n_free).map(|k| step.global[i * n_free + k]).collect();
                self.free.apply(cam, &delta)
            })
            .collect();
        let cam_from_cam0 = state
            .cam_from_cam0
            .iter()
            .enumerate()
            .map(|(i, pose)| {
                if i == 0 {
                    return *pose;
                }
                let base = self.relative_offset(state, i);
                let xi = Vector6::from_fn(|k, _| step.global[base + k]);
                se3::exp(&xi) * pose
            })
            .collect();
        let cam0_from_board = state
            .cam0_from_board
            .iter()
            .zip(&step.captures)
            .map(|(pose, xi)| se3::exp(xi) * pose)
            .collect();
        BundleState {
            cameras,
            cam_from_cam0,
            cam0_from_board,
        }
    }

    /// Standard deviations of the global unknowns (every camera's free intrinsics, then the
    /// relative poses) from the Gauss-Newton covariance `σ² (JᵀJ)⁻¹`, whose global block is
    /// the inverse of the Schur complement; `σ² = cost / (residuals - unknowns)`. `None` when
    /// singular or without redundancy.
    fn global_std(&self, state: &BundleState) -> Option<DVector<f64>> {
        let ne = self.normal_equations(state);
        let residuals: usize = self
            .observations
            .iter()
            .filter(|o| o.active)
            .map(|o| 2 * o.corners.len())
            .sum();
        let unknowns = ne.u.nrows() + 6 * ne.observed.iter().filter(|o| **o).count();
        if residuals <= unknowns {
            return None;
        }
        let sigma2 = self.cost(state) / (residuals - unknowns) as f64;
        let mut s = ne.u.clone();
        for (c, v) in ne.v.iter().enumerate() {
            if ne.observed[c] {
                let inv = v.cholesky()?.inverse();
                s -= &ne.w[c] * inv * ne.w[c].transpose();
            }
        }
        let s = (&s + s.transpose()) * 0.5;
        let n = s.nrows();
        let covariance = s.cholesky()?.inverse();
        Some(DVector::from_fn(n, |i, _| {
            (covariance[(i, i)] * sigma2).max(0.0).sqrt()
        }))
    }

    /// [`Self::global_std`] of one camera's intrinsics, spread onto the nine of
    /// [`Camera::intrinsics_jacobian`] (0 for fixed ones, NaN when not determined).
    pub(super) fn intrinsics_std(&self, state: &BundleState, camera: usize) -> [f64; 9] {
        let mut out = [0.0; 9];
        let std = self.global_std(state);
        let n_free = self.free.len();
        for (k, group) in self.free.groups().iter().enumerate() {
            for &i in group.iter() {
                out[i] = std.as_ref().map_or(f64::NAN, |s| s[camera * n_free + k]);
            }
        }
        out
    }
}

/// The outcome of one Levenberg-Marquardt solve of the bundle.
#[derive(Debug, Clone)]
pub(super) struct LmOutcome {
    pub state: BundleState,
    pub iterations: usize,
    pub termination: Termination,
}

/// Levenberg-Marquardt on the bundle (module docs, "The bundle"). `label` names the camera or
/// rig in errors.
///
/// # Errors
/// [`CalibrateError::LmFailed`] when the initial guess cannot be projected.
pub(super) fn refine(
    bundle: &BoardBundle,
    state: BundleState,
    params: &CalibParams,
    label: &str,
) -> Result<LmOutcome, CalibrateError> {
    let mut cost = bundle.cost(&state);
    if !cost.is_finite() {
        return Err(CalibrateError::LmFailed {
            camera: label.into(),
            reason: "at the initial guess a board corner is behind its camera or projects to \
                     a non-finite pixel"
                .into(),
        });
    }
    let mut state = state;
    let mut lambda = INITIAL_LAMBDA;
    let outcome = |state, iterations, termination| LmOutcome {
        state,
        iterations,
        termination,
    };
    if cost == 0.0 {
        return Ok(outcome(state, 0, Termination::Converged));
    }
    for it in 0..params.max_iterations {
        let ne = bundle.normal_equations(&state);
        let mut accepted = false;
        while lambda <= MAX_LAMBDA {
            let Some(step) = ne.solve(lambda) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = bundle.apply(&state, &step);
            let candidate_cost = bundle.cost(&candidate);
            if candidate_cost < cost {
                let relative_decrease = (cost - candidate_cost) / cost;
                (state, cost) = (candidate, candidate_cost);
                lambda = (lambda / 10.0).max(MIN_LAMBDA);
                accepted = true;
                if relative_decrease < params.relative_cost_tolerance || cost == 0.0 {
                    return Ok(outcome(state, it + 1, Termination::Converged));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            return Ok(outcome(state, it + 1, Termination::NoProgress));
        }
    }
    Ok(outcome(
        state,
        params.max_iterations,
        Termination::MaxIterations,
    ))
}

/// An observation dropped as an outlier.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct DroppedObservation {
    pub observation: usize,
    /// Its RMS when it was dropped, and the threshold it exceeded (px).
    pub rms_px: f64,
    pub threshold_px: f64,
}

/// The bundle solved with outliers dropped.
#[derive(Debug, Clone)]
pub(super) struct BundleSolution {
    pub state: BundleState,
    /// Per observation (active or not), its RMS under the final state (px).
    pub observation_rms_px: Vec<f64>,
    pub dropped: Vec<DroppedObservation>,
    pub iterations: usize,
    pub termination: Termination,
}

impl BundleSolution {
    /// RMS over the corners of the active observations, optionally of one camera (px).
    pub(super) fn rms_px(&self, bundle: &BoardBundle, camera: Option<usize>) -> f64 {
        let (mut sum, mut n) = (0.0, 0usize);
        for (i, obs) in bundle.observations.iter().enumerate() {
            if obs.active && camera.is_none_or(|c| c == obs.camera) {
                let rms = self.observation_rms_px[i];
                sum += rms * rms * obs.corners.len() as f64;
                n += obs.corners.len();
            }
        }
        if n == 0 {
            f64::NAN
        } else {
            (sum / n as f64).sqrt()
        }
    }
}

fn observation_rms(bundle: &BoardBundle, state: &BundleState) -> Vec<f64> {
    (0..bundle.observations.len())
        .map(|i| {
            let (sum, n) = bundle.observation_cost(state, i);
            (sum / n.max(1) as f64).sqrt()
        })
        .collect()
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => f64::NAN,
        _ if n % 2 == 1 => values[n / 2],
        _ => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// The active observations to drop: per camera, those whose RMS exceeds
/// `max(outlier_ratio * median, outlier_min_rms_px)`, worst first, keeping [`MIN_VIEWS`].
fn outliers(
    bundle: &BoardBundle,
    rms: &[f64],
    cameras: usize,
    params: &CalibParams,
) -> Vec<DroppedObservation> {
    let mut dropped = Vec::new();
    if params.outlier_ratio == f64::INFINITY {
        return dropped;
    }
    for camera in 0..cameras {
        let active: Vec<usize> = (0..bundle.observations.len())
            .filter(|&i| bundle.observations[i].active && bundle.observations[i].camera == camera)
            .collect();
        let mut values: Vec<f64> = active.iter().map(|&i| rms[i]).collect();
        let threshold_px =
            (params.outlier_ratio * median(&mut values)).max(params.outlier_min_rms_px);
        let mut flagged: Vec<usize> = active
            .iter()
            .copied()
            .filter(|&i| rms[i].is_nan() || rms[i] > threshold_px)
            .collect();
        flagged.sort_by(|&a, &b| rms[b].total_cmp(&rms[a]));
        let allowed = active.len().saturating_sub(MIN_VIEWS);
        dropped.extend(
            flagged
                .into_iter()
                .take(allowed)
                .map(|i| DroppedObservation {
                    observation: i,
                    rms_px: rms[i],
                    threshold_px,
                }),
        );
    }
    dropped
}

/// Solve the bundle, drop outlying observations ([`CalibParams::outlier_ratio`]) and re-solve,
/// up to [`CalibParams::max_outlier_rounds`] times.
///
/// # Errors
/// As [`refine`].
pub(super) fn solve_dropping_outliers(
    bundle: &mut BoardBundle,
    state: BundleState,
    params: &CalibParams,
    label: &str,
) -> Result<BundleSolution, CalibrateError> {
    let cameras = state.cameras.len();
    let mut state = state;
    let mut dropped = Vec::new();
    let mut iterations = 0;
    let mut round = 0;
    loop {
        let outcome = refine(bundle, state, params, label)?;
        iterations += outcome.iterations;
        state = outcome.state;
        let rms = observation_rms(bundle, &state);
        let worst = if round < params.max_outlier_rounds {
            outliers(bundle, &rms, cameras, params)
        } else {
            Vec::new()
        };
        if worst.is_empty() {
            return Ok(BundleSolution {
                state,
                observation_rms_px: rms,
                dropped,
                iterations,
                termination: outcome.termination,
            });
        }
        for d in &worst {
            bundle.observations[d.observation].active = false;
        }
        dropped.extend(worst);
        round += 1;
    }
}

// ---------------------------------------------------------------------------------------------
// One camera
// ---------------------------------------------------------------------------------------------

/// Calibrate one camera from views of a planar board (module docs): the closed form of Zhang,
/// then Levenberg-Marquardt over the intrinsics and every view's pose, dropping views whose
/// RMS is far above the rest and re-solving.
///
/// Views with fewer than 4 corners, non-finite values, corners off the board plane or
/// collinear corners are skipped and reported in [`MonoCalibration::views`], as are dropped
/// outliers.
///
/// # Errors
/// - [`CalibrateError::InvalidParams`] or [`CalibrateError::EmptyImage`] for bad settings.
/// - [`CalibrateError::TooFewViews`] with fewer than [`MIN_VIEWS`] usable views.
/// - [`CalibrateError::DegenerateHomographies`] when the closed form finds no intrinsics.
/// - [`CalibrateError::LmFailed`] when the initial guess cannot be projected.
///
/// An example is in the module docs.
pub fn calibrate_camera(
    name: &str,
    width: u32,
    height: u32,
    views: &[Vec<BoardCorner>],
    params: &CalibParams,
) -> Result<MonoCalibration, CalibrateError> {
    check_params(params)?;
    if width == 0 || height == 0 {
        return Err(CalibrateError::EmptyImage {
            camera: name.into(),
            width,
            height,
        });
    }
    let mut reports: Vec<ViewReport> = (0..views.len())
        .map(|index| ViewReport {
            index,
            rms_px: f64::NAN,
            used: false,
            note: None,
        })
        .collect();
    let mut usable = Vec::new();
    for (i, view) in views.iter().enumerate() {
        match view_homography(view) {
            Ok(h) => usable.push((i, h)),
            Err(note) => reports[i].note = Some(note),
        }
    }
    let too_few = |usable| CalibrateError::TooFewViews {
        camera: name.into(),
        usable,
        required: MIN_VIEWS,
    };
    if usable.len() < MIN_VIEWS {
        return Err(too_few(usable.len()));
    }
    let hs: Vec<Matrix3<f64>> = usable.iter().map(|(_, h)| *h).collect();
    let k = initial_intrinsics(&hs, width, height).ok_or_else(|| {
        CalibrateError::DegenerateHomographies {
            camera: name.into(),
            views: hs.len(),
        }
    })?;
    let (mut fx, mut fy) = (k[(0, 0)], k[(1, 1)]);
    if params.fix_aspect {
        fx = 0.5 * (fx + fy);
        fy = fx;
    }
    let camera = Camera {
        name: name.into(),
        width,
        height,
        fx,
        fy,
        cx: k[(0, 2)],
        cy: k[(1, 2)],
        dist: Distortion::default(),
    };
    let k = camera.intrinsic_matrix();
    let mut observations = Vec::new();
    let mut poses = Vec::new();
    let mut view_of = Vec::new();
    for (i, h) in &usable {
        match pose_from_homography(&k, h) {
            Some(pose) => {
                observations.push(BundleObservation {
                    camera: 0,
                    capture: poses.len(),
                    corners: &views[*i],
                    active: true,
                });
                poses.push(pose);
                view_of.push(*i);
            }
            None => reports[*i].note = Some("skipped: no board pose from its homography".into()),
        }
    }
    if poses.len() < MIN_VIEWS {
        return Err(too_few(poses.len()));
    }
    let mut bundle = BoardBundle {
        free: FreeIntrinsics::from_params(params),
        observations,
    };
    let state = BundleState {
        cameras: vec![camera],
        cam_from_cam0: vec![Isometry3::identity()],
        cam0_from_board: poses,
    };
    let solution = solve_dropping_outliers(&mut bundle, state, params, name)?;
    let rms_px = solution.rms_px(&bundle, None);
    let mut cam_from_board = vec![None; views.len()];
    for (j, obs) in bundle.observations.iter().enumerate() {
        let report = &mut reports[view_of[j]];
        report.rms_px = solution.observation_rms_px[j];
        report.used = obs.active;
        if obs.active {
            cam_from_board[view_of[j]] = Some(solution.state.cam0_from_board[obs.capture]);
        }
    }
    for d in &solution.dropped {
        reports[view_of[d.observation]].note = Some(format!(
            "dropped: RMS {:.3} px above the outlier threshold {:.3} px",
            d.rms_px, d.threshold_px
        ));
    }
    let intrinsics_std = bundle.intrinsics_std(&solution.state, 0);
    let mut state = solution.state;
    Ok(MonoCalibration {
        camera: state.cameras.swap_remove(0),
        cam_from_board,
        rms_px,
        intrinsics_std,
        views: reports,
        iterations: solution.iterations,
        termination: solution.termination,
    })
}

/// Synthetic boards and cameras, and OpenCV's corners of its sample images, for the tests of
/// this module and of [`super::rig`].
#[cfg(test)]
pub(super) mod fixtures {
    use super::*;
    use rand::RngExt;
    use rand::rngs::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    /// A camera like OpenCV's sample left camera (640x480, k3 on).
    pub fn true_camera(name: &str) -> Camera {
        Camera {
            name: name.into(),
            width: 640,
            height: 480,
            fx: 536.0,
            fy: 536.0,
            cx: 342.0,
            cy: 235.0,
            dist: Distortion::from([-0.265, -0.046, 0.0018, -0.0003, 0.25]),
        }
    }

    /// The 9x6 inner corners of a board with 25 mm squares, row-major.
    pub fn board() -> Vec<Vector3<f64>> {
        (0..54)
            .map(|k| Vector3::new((k % 9) as f64 * 0.025, (k / 9) as f64 * 0.025, 0.0))
            .collect()
    }

    /// A random `cam_from_board`: the board's centre 0.3-0.8 m away, tilted 10-40 degrees
    /// about a random axis in its plane and spun up to 30 degrees, with every corner at least
    /// 5 px inside every camera of `cams` (given as `cam_i_from_cam0` and the camera; the pose
    /// returned is in cam0).
    pub fn random_pose(rng: &mut ChaCha8Rng, cams: &[(Isometry3<f64>, Camera)]) -> Isometry3<f64> {
        let corners = board();
        let centre = Vector3::new(0.1, 0.0625, 0.0);
        for _ in 0..10_000 {
            let z: f64 = rng.random_range(0.3..0.8);
            let tilt = rng.random_range(25f64..40.0).to_radians();
            let axis_angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let spin = rng.random_range(-30f64..30.0).to_radians();
            let axis = Vector3::new(axis_angle.cos(), axis_angle.sin(), 0.0);
            let rotation = UnitQuaternion::from_scaled_axis(axis * tilt)
                * UnitQuaternion::from_scaled_axis(Vector3::z() * spin);
            let at = Vector3::new(
                rng.random_range(-0.3..0.3) * z,
                rng.random_range(-0.25..0.25) * z,
                z,
            );
            let pose = Isometry3::from_parts(Translation3::from(at - rotation * centre), rotation);
            let inside = cams.iter().all(|(cam_from_cam0, cam)| {
                corners.iter().all(|p| {
                    let q = cam_from_cam0 * (pose * Point3::from(*p));
                    cam.project(&q.coords).is_some_and(|px| {
                        px.x > 5.0
                            && px.y > 5.0
                            && px.x < f64::from(cam.width) - 6.0
                            && px.y < f64::from(cam.height) - 6.0
                    })
                })
            });
            if inside {
                return pose;
            }
        }
        panic!("no pose keeps the board inside the image");
    }

    /// OpenCV's corners of its sample images (`tests/data/chessboard/opencv_corners_zhang.py`).
    pub fn opencv_views(side: &str) -> Vec<Vec<BoardCorner>> {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/chessboard/opencv_corners_zhang.json"
        );
        let text = std::fs::read_to_string(path).unwrap();
        let json: serde_json::Value = serde_json::from_str(&text).unwrap();
        let square = json["square_m"].as_f64().unwrap();
        let mut names: Vec<&String> = json["views"]
            .as_object()
            .unwrap()
            .keys()
            .filter(|k| k.starts_with(side))
            .collect();
        names.sort();
        names
            .iter()
            .map(|name| {
                json["views"][name.as_str()]
                    .as_array()
                    .unwrap()
                    .iter()
                    .enumerate()
                    .map(|(k, uv)| {
                        let p = Vector3::new((k % 9) as f64 * square, (k / 9) as f64 * square, 0.0);
                        let uv = Vector2::new(uv[0].as_f64().unwrap(), uv[1].as_f64().unwrap());
                        (p, uv)
                    })
                    .collect()
            })
            .collect()
    }

    /// The board seen by `cam` at `cam_from_board`, with Gaussian noise of `sigma_px` per
    /// coordinate.
    pub fn render(
        cam: &Camera,
        cam_from_board: &Isometry3<f64>,
        sigma_px: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<BoardCorner> {
        board()
            .into_iter()
            .map(|p| {
                let q = cam_from_board * Point3::from(p);
                let px = cam.project(&q.coords).expect("in front");
                let nx: f64 = StandardNormal.sample(rng);
                let ny: f64 = StandardNormal.sample(rng);
                (p, px + Vector2::new(nx, ny) * sigma_px)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::fixtures::*;
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    fn make_views(
        cam: &Camera,
        count: usize,
        sigma_px: f64,
        seed: u64,
    ) -> (Vec<Vec<BoardCorner>>, Vec<Isometry3<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let poses: Vec<_> = (0..count)
            .map(|_| random_pose(&mut rng, &[(Isometry3::identity(), cam.clone())]))
            .collect();
        let views = poses
            .iter()
            .map(|pose| render(cam, pose, sigma_px, &mut rng))
            .collect();
        (views, poses)
    }

    fn pinhole(cam: &Camera) -> Camera {
        Camera {
            dist: Distortion::default(),
            ..cam.clone()
        }
    }

    /// `K [r1 r2 t]`: the exact homography of a distortion-free view.
    fn true_homography(k: &Matrix3<f64>, cam_from_board: &Isometry3<f64>) -> Matrix3<f64> {
        let m = cam_from_board.to_homogeneous();
        let rt = Matrix3::from_fn(|i, j| m[(i, if j == 2 { 3 } else { j })]);
        k * rt
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    #[test]
    fn homography_dlt_is_exact_on_noise_free_points() {
        let cam = pinhole(&true_camera("c"));
        let (views, poses) = make_views(&cam, 12, 0.0, 1);
        for (view, pose) in views.iter().zip(&poses) {
            let pairs: Vec<_> = view.iter().map(|(p, q)| (p.xy(), *q)).collect();
            let h = homography_dlt(&pairs).unwrap();
            let truth = true_homography(&cam.intrinsic_matrix(), pose);
            let truth = truth / truth.norm() * h[(2, 2)].signum() * truth[(2, 2)].signum();
            let err = (h - truth).norm() / truth.norm();
            assert!(err < 1e-9, "relative error {err:e}");
        }
        // A partial view of 4 corners is exact too.
        let pairs: Vec<_> = [0, 8, 45, 53]
            .iter()
            .map(|&k| (views[0][k].0.xy(), views[0][k].1))
            .collect();
        let h = homography_dlt(&pairs).unwrap();
        let truth = true_homography(&cam.intrinsic_matrix(), &poses[0]);
        assert!(
            (h / h[(2, 2)] - truth / truth[(2, 2)]).norm() < 1e-9 * (truth / truth[(2, 2)]).norm()
        );
    }

    #[test]
    fn homography_dlt_refuses_degenerate_input() {
        let line: Vec<_> = (0..6)
            .map(|k| {
                (
                    Vector2::new(k as f64, 0.0),
                    Vector2::new(2.0 * k as f64, 1.0),
                )
            })
            .collect();
        assert!(homography_dlt(&line).is_none());
        assert!(homography_dlt(&line[..3]).is_none());
        let mut nan = vec![
            (Vector2::new(0.0, 0.0), Vector2::new(0.0, 0.0)),
            (Vector2::new(1.0, 0.0), Vector2::new(1.0, 0.0)),
            (Vector2::new(0.0, 1.0), Vector2::new(0.0, 1.0)),
            (Vector2::new(1.0, 1.0), Vector2::new(1.0, 1.0)),
        ];
        assert!(homography_dlt(&nan).is_some());
        nan[2].1.x = f64::NAN;
        assert!(homography_dlt(&nan).is_none());
    }

    #[test]
    fn intrinsics_from_homographies_are_exact_without_distortion() {
        let truth = Camera {
            fy: 531.0,
            ..pinhole(&true_camera("c"))
        };
        let k = truth.intrinsic_matrix();
        let (views, poses) = make_views(&truth, 12, 0.0, 2);
        let hs: Vec<_> = views
            .iter()
            .map(|v| {
                let pairs: Vec<_> = v.iter().map(|(p, q)| (p.xy(), *q)).collect();
                homography_dlt(&pairs).unwrap()
            })
            .collect();
        for n in [12, 3] {
            let estimate = intrinsics_from_homographies(&hs[..n]).unwrap();
            let err = (estimate - k).norm() / k.norm();
            assert!(err < 1e-6, "{n} views: relative error {err:e}");
        }
        // Two views: zero skew assumed, still exact.
        let estimate = intrinsics_from_homographies(&hs[..2]).unwrap();
        assert!((estimate - k).norm() < 1e-6 * k.norm(), "{estimate}");
        // One view with the principal point given.
        let pp = Vector2::new(truth.cx, truth.cy);
        let estimate = intrinsics_from_homographies_with_principal_point(&hs[..1], &pp).unwrap();
        assert!((estimate - k).norm() < 1e-6 * k.norm(), "{estimate}");
        assert!(intrinsics_from_homographies(&hs[..1]).is_none());
        // Exact homographies (no DLT): exact to rounding; and the poses from them.
        let exact: Vec<_> = poses.iter().map(|p| true_homography(&k, p)).collect();
        let estimate = intrinsics_from_homographies(&exact).unwrap();
        assert!((estimate - k).norm() < 1e-9 * k.norm());
        for (h, pose) in exact.iter().zip(&poses) {
            let p = pose_from_homography(&k, &(h * -3.0)).unwrap();
            assert!((p.to_homogeneous() - pose.to_homogeneous()).norm() < 1e-12);
        }
    }

    #[test]
    fn closed_forms_refuse_degenerate_input() {
        // The same homography twice: rank-deficient equations.
        let k = true_camera("c").intrinsic_matrix();
        let pose = Isometry3::new(Vector3::new(0.0, 0.0, 0.5), Vector3::zeros());
        let h = true_homography(&k, &pose);
        assert!(intrinsics_from_homographies(&[h, h, h]).is_none());
        assert!(intrinsics_from_homographies(&[h * f64::NAN, h, h]).is_none());
        assert!(
            intrinsics_from_homographies_with_principal_point(&[], &Vector2::zeros()).is_none()
        );
        assert!(pose_from_homography(&Matrix3::zeros(), &h).is_none());
        assert!(pose_from_homography(&k, &Matrix3::zeros()).is_none());
    }

    /// Central differences of one corner's residual against the analytic Jacobians, for the
    /// intrinsics as the bundle uses them (every `FreeIntrinsics`) and the board pose.
    #[test]
    fn bundle_jacobians_match_central_differences() {
        let cam = true_camera("c");
        let corner = (Vector3::new(0.175, 0.1, 0.0), Vector2::new(300.0, 200.0));
        let pose = Isometry3::new(
            Vector3::new(-0.12, -0.04, 0.45),
            Vector3::new(0.4, -0.3, 0.2),
        );
        let state = BundleState {
            cameras: vec![cam],
            cam_from_cam0: vec![Isometry3::identity()],
            cam0_from_board: vec![pose],
        };
        let h = 1e-6;
        for (k3, fix_aspect) in [(false, false), (true, false), (false, true), (true, true)] {
            let bundle = BoardBundle {
                free: FreeIntrinsics { k3, fix_aspect },
                observations: Vec::new(),
            };
            let lin = bundle.linearise_point(&state, 0, 0, &corner).unwrap();
            let r = |s: &BundleState| BoardBundle::residual(s, 0, 0, &corner).unwrap();
            assert!((lin.residual - r(&state)).norm() < 1e-12);
            let n = bundle.free.len();
            for k in 0..n {
                let mut delta = vec![0.0; n];
                // Relative steps: fx is 536, p2 is 3e-4.
                let step = h * intrinsic_values(&state.cameras[0])[bundle.free.groups()[k][0]]
                    .abs()
                    .max(1e-2);
                delta[k] = step;
                let plus = BundleState {
                    cameras: vec![bundle.free.apply(&state.cameras[0], &delta)],
                    ..state.clone()
                };
                delta[k] = -step;
                let minus = BundleState {
                    cameras: vec![bundle.free.apply(&state.cameras[0], &delta)],
                    ..state.clone()
                };
                let numeric = (r(&plus) - r(&minus)) / (2.0 * step);
                let analytic = lin.d_intrinsics.column(k);
                let err = (analytic - numeric).norm() / numeric.norm().max(1.0);
                assert!(
                    err < 1e-6,
                    "k3 {k3} fix_aspect {fix_aspect} column {k}: {err:e}"
                );
            }
            for k in 0..6 {
                let mut xi = Vector6::zeros();
                xi[k] = h;
                let at = |xi: &Vector6<f64>| BundleState {
                    cam0_from_board: vec![se3::exp(xi) * pose],
                    ..state.clone()
                };
                let numeric = (r(&at(&xi)) - r(&at(&-xi))) / (2.0 * h);
                let err = (lin.d_cam0_from_board.column(k) - numeric).norm();
                assert!(
                    err < 1e-5 * numeric.norm().max(1.0),
                    "pose column {k}: {err:e}"
                );
            }
        }
    }

    /// The Schur-complement step against the dense solve of the full damped normal equations,
    /// on a two-camera bundle with a capture that only camera 1 sees.
    #[test]
    fn schur_step_equals_the_dense_solve() {
        let other = Camera {
            fx: 540.0,
            cx: 330.0,
            ..true_camera("b")
        };
        let e1 = Isometry3::new(
            Vector3::new(-0.08, 0.0, 0.002),
            Vector3::new(0.01, 0.02, 0.0),
        );
        let boards: Vec<_> = [(0.3, 0.1), (-0.2, 0.3), (0.1, -0.4)]
            .iter()
            .map(|&(a, b)| Isometry3::new(Vector3::new(-0.05, -0.05, 0.5), Vector3::new(a, b, 0.1)))
            .collect();
        // Arbitrary pixels: large residuals.
        let corners: Vec<BoardCorner> = board()
            .into_iter()
            .step_by(5)
            .map(|p| (p, Vector2::new(320.0 + 900.0 * p.x, 240.0 + 700.0 * p.y)))
            .collect();
        let mut observations = Vec::new();
        for capture in 0..3 {
            for camera in 0..2 {
                if (capture, camera) != (2, 0) {
                    observations.push(BundleObservation {
                        camera,
                        capture,
                        corners: &corners,
                        active: true,
                    });
                }
            }
        }
        for free in [
            FreeIntrinsics {
                k3: true,
                fix_aspect: true,
            },
            FreeIntrinsics {
                k3: false,
                fix_aspect: false,
            },
        ] {
            let bundle = BoardBundle {
                free,
                observations: observations.clone(),
            };
            let state = BundleState {
                cameras: vec![true_camera("a"), other.clone()],
                cam_from_cam0: vec![Isometry3::identity(), e1],
                cam0_from_board: boards.clone(),
            };
            let lambda = 1e-2;
            let step = bundle.normal_equations(&state).solve(lambda).unwrap();
            // The dense Jacobian: global unknowns, then 6 per capture.
            let g = bundle.global_len(&state);
            let n_free = free.len();
            let rows = 2 * corners.len() * bundle.observations.len();
            let mut j = DMatrix::<f64>::zeros(rows, g + 18);
            let mut r = DVector::<f64>::zeros(rows);
            let mut row = 0;
            for obs in &bundle.observations {
                for corner in obs.corners {
                    let lin = bundle
                        .linearise_point(&state, obs.camera, obs.capture, corner)
                        .unwrap();
                    for a in 0..2 {
                        r[row + a] = lin.residual[a];
                        for k in 0..n_free {
                            j[(row + a, obs.camera * n_free + k)] = lin.d_intrinsics[(a, k)];
                        }
                        for k in 0..6 {
                            if obs.camera > 0 {
                                let base = bundle.relative_offset(&state, obs.camera);
                                j[(row + a, base + k)] = lin.d_cam_from_cam0[(a, k)];
                            }
                            j[(row + a, g + 6 * obs.capture + k)] = lin.d_cam0_from_board[(a, k)];
                        }
                    }
                    row += 2;
                }
            }
            let mut h = j.transpose() * &j;
            for i in 0..h.nrows() {
                h[(i, i)] = damp(h[(i, i)], lambda);
            }
            let dense = h.lu().solve(&(-(j.transpose() * &r))).unwrap();
            let mut schur = step.global.as_slice().to_vec();
            schur.extend(step.captures.iter().flat_map(|c| c.iter().copied()));
            let schur = DVector::from_vec(schur);
            let err = (&schur - &dense).amax() / dense.amax();
            assert!(err < 1e-8, "{free:?}: relative difference {err:e}");
        }
    }

    #[test]
    fn noise_free_views_recover_every_parameter() {
        let truth = true_camera("left");
        let (views, poses) = make_views(&truth, 13, 0.0, 3);
        let params = CalibParams {
            k3: true,
            ..CalibParams::default()
        };
        let calib = calibrate_camera("left", 640, 480, &views, &params).unwrap();
        let c = &calib.camera;
        assert!(calib.rms_px < 1e-6, "rms {}", calib.rms_px);
        assert!(
            rel(c.fx, truth.fx) < 1e-6 && rel(c.fy, truth.fy) < 1e-6,
            "{c:?}"
        );
        assert!(
            (c.cx - truth.cx).abs() < 1e-4 && (c.cy - truth.cy).abs() < 1e-4,
            "{c:?}"
        );
        let (d, t) = (intrinsic_values(c), intrinsic_values(&truth));
        for i in 4..9 {
            assert!(
                (d[i] - t[i]).abs() < 1e-6,
                "coefficient {i}: {} vs {}",
                d[i],
                t[i]
            );
        }
        for (pose, truth) in calib.cam_from_board.iter().zip(&poses) {
            let pose = pose.unwrap();
            assert!((pose.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-7);
        }
        assert!(calib.views.iter().all(|v| v.used && v.note.is_none()));
        assert_eq!(calib.camera.name, "left");
    }

    #[test]
    fn noisy_views_give_fx_within_0_2_percent() {
        let truth = true_camera("left");
        let (views, _) = make_views(&truth, 13, 0.1, 4);
        let params = CalibParams {
            k3: true,
            ..CalibParams::default()
        };
        let calib = calibrate_camera("left", 640, 480, &views, &params).unwrap();
        let c = &calib.camera;
        // σ √2 ≈ 0.141 px, less the fitted degrees of freedom.
        assert!((0.12..0.15).contains(&calib.rms_px), "rms {}", calib.rms_px);
        assert!(
            rel(c.fx, truth.fx) < 2e-3 && rel(c.fy, truth.fy) < 2e-3,
            "{c:?}"
        );
        assert!(
            (c.cx - truth.cx).abs() < 1.0 && (c.cy - truth.cy).abs() < 1.0,
            "{c:?}"
        );
        // Every error within 3 of its standard deviations, which have their expected size
        // (fx: about 0.65 px, 0.12 %, for such views; 20 seeds gave errors of 0 to 1.6 σ).
        let (est, t, std) = (
            intrinsic_values(c),
            intrinsic_values(&truth),
            calib.intrinsics_std,
        );
        for i in 0..9 {
            let err = (est[i] - t[i]).abs();
            assert!(
                err < 3.0 * std[i],
                "{i}: {} vs {} ± {}",
                est[i],
                t[i],
                std[i]
            );
        }
        assert!((0.3..1.0).contains(&std[0]), "{std:?}");
        assert_eq!(calib.termination, Termination::Converged);
        assert!(calib.views.iter().all(|v| v.used));
        eprintln!(
            "noisy mono: fx {:.3} fy {:.3} cx {:.3} cy {:.3} rms {:.4} px, std {:?}, {} \
             iterations",
            c.fx, c.fy, c.cx, c.cy, calib.rms_px, calib.intrinsics_std, calib.iterations
        );
    }

    #[test]
    fn fix_aspect_and_no_k3_fit_a_matching_camera() {
        let truth = Camera {
            dist: Distortion::from([-0.265, -0.046, 0.0018, -0.0003, 0.0]),
            ..true_camera("c")
        };
        let (views, _) = make_views(&truth, 10, 0.0, 5);
        let params = CalibParams {
            fix_aspect: true,
            ..CalibParams::default()
        };
        let calib = calibrate_camera("c", 640, 480, &views, &params).unwrap();
        assert_eq!(calib.camera.fx, calib.camera.fy);
        assert_eq!(calib.camera.dist.k3, 0.0);
        assert!(rel(calib.camera.fx, truth.fx) < 1e-6 && calib.rms_px < 1e-6);
    }

    #[test]
    fn a_view_with_5_px_errors_is_dropped_and_reported() {
        let truth = true_camera("c");
        let (mut views, _) = make_views(&truth, 12, 0.1, 6);
        let mut rng = ChaCha8Rng::seed_from_u64(60);
        let bad = 7;
        for (_, px) in views[bad].iter_mut() {
            let angle = rand::RngExt::random_range(&mut rng, 0.0..std::f64::consts::TAU);
            *px += Vector2::new(angle.cos(), angle.sin()) * 5.0;
        }
        let params = CalibParams {
            k3: true,
            ..CalibParams::default()
        };
        let calib = calibrate_camera("c", 640, 480, &views, &params).unwrap();
        let report = &calib.views[bad];
        assert!(
            !report.used && calib.cam_from_board[bad].is_none(),
            "{report:?}"
        );
        assert!(
            report.note.as_deref().unwrap().starts_with("dropped"),
            "{report:?}"
        );
        assert!(report.rms_px > 3.0, "{report:?}");
        assert_eq!(calib.views.iter().filter(|v| v.used).count(), 11);
        assert!(
            calib.rms_px < 0.15 && rel(calib.camera.fx, truth.fx) < 2e-3,
            "{calib:?}"
        );
        // With outliers kept, the same view spoils the fit.
        let keep = CalibParams {
            outlier_ratio: f64::INFINITY,
            ..params
        };
        let all = calibrate_camera("c", 640, 480, &views, &keep).unwrap();
        assert!(all.views.iter().all(|v| v.used) && all.rms_px > 1.0);
    }

    #[test]
    fn degenerate_views_are_skipped_and_reported_without_panics() {
        let truth = true_camera("c");
        let (mut views, _) = make_views(&truth, 6, 0.0, 7);
        views[1].truncate(3); // too few
        views[2].retain(|(p, _)| p.y == 0.0); // one row: collinear
        views[3][5].1.x = f64::NAN; // non-finite
        views[4][0].0.z = 0.01; // off the plane
        let params = CalibParams {
            k3: true,
            ..CalibParams::default()
        };
        let err = calibrate_camera("c", 640, 480, &views, &params).unwrap_err();
        assert_eq!(
            err,
            CalibrateError::TooFewViews {
                camera: "c".into(),
                usable: 2,
                required: 3,
            }
        );
        views.push(Vec::new());
        // A partial view: two rows of the board.
        views.push(
            views[0]
                .iter()
                .filter(|(p, _)| p.y < 0.03)
                .cloned()
                .collect(),
        );
        let (more, _) = make_views(&truth, 3, 0.0, 8);
        views.extend(more);
        let calib = calibrate_camera("c", 640, 480, &views, &params).unwrap();
        let notes: Vec<_> = calib.views.iter().map(|v| v.note.clone()).collect();
        for i in [1, 2, 3, 4, 6] {
            assert!(
                !calib.views[i].used && calib.views[i].rms_px.is_nan(),
                "{i}: {notes:?}"
            );
            assert!(
                notes[i].as_deref().unwrap().starts_with("skipped"),
                "{i}: {notes:?}"
            );
        }
        assert!(notes[2].as_deref().unwrap().contains("collinear"));
        assert!(calib.views[7].used && calib.rms_px < 1e-6, "{calib:?}");
        // Three copies of one view (parallel boards): no panic, whatever the outcome.
        let same = vec![views[0].clone(); 3];
        if let Ok(c) = calibrate_camera("c", 640, 480, &same, &params) {
            assert!(c.rms_px.is_finite() && c.camera.fx.is_finite());
        }
        // Nothing usable: an error, not a panic.
        let junk = vec![vec![(Vector3::zeros(), Vector2::new(f64::NAN, 0.0)); 10]; 5];
        assert!(matches!(
            calibrate_camera("c", 640, 480, &junk, &params),
            Err(CalibrateError::TooFewViews { usable: 0, .. })
        ));
        assert!(calibrate_camera("c", 0, 480, &views, &params).is_err());
        let bad = CalibParams {
            outlier_ratio: f64::NAN,
            ..params
        };
        assert!(matches!(
            calibrate_camera("c", 640, 480, &views, &bad),
            Err(CalibrateError::InvalidParams { .. })
        ));
    }

    #[test]
    fn errors_read_as_one_line() {
        let e = CalibrateError::TooFewViews {
            camera: "left".into(),
            usable: 2,
            required: 3,
        };
        assert_eq!(
            e.to_string(),
            "camera left: 2 usable board views, need at least 3 to estimate fx, fy, cx, cy and \
             distortion"
        );
        assert!(!e.to_string().contains('\n'));
    }

    #[test]
    fn opencv_sample_left_camera_matches_opencv() {
        let views = opencv_views("left");
        assert_eq!(views.len(), 13);
        // OpenCV 5.1 calibrateCamera, default flags (k3 free): left_mono_default.
        let (fx, fy, cx, cy, rms) = (536.0734, 536.0163, 342.3705, 235.5369, 0.408695);
        let params = CalibParams {
            k3: true,
            outlier_ratio: f64::INFINITY,
            ..CalibParams::default()
        };
        let start = std::time::Instant::now();
        let calib = calibrate_camera("left", 640, 480, &views, &params).unwrap();
        let ms = start.elapsed().as_secs_f64() * 1e3;
        let c = &calib.camera;
        eprintln!(
            "left, every view: fx {:.4} fy {:.4} cx {:.4} cy {:.4} dist {:?} rms {:.6} px, std \
             {:?}, {} iterations ({:?}), {ms:.1} ms",
            c.fx,
            c.fy,
            c.cx,
            c.cy,
            c.dist,
            calib.rms_px,
            calib.intrinsics_std,
            calib.iterations,
            calib.termination
        );
        assert!(rel(c.fx, fx) < 5e-3 && rel(c.fy, fy) < 5e-3, "{c:?}");
        assert!((c.cx - cx).abs() < 1.0 && (c.cy - cy).abs() < 1.0, "{c:?}");
        assert!(calib.rms_px <= 1.1 * rms, "rms {}", calib.rms_px);
        // The same minimum as OpenCV's to its printed digits, and the same standard deviations
        // (calibrateCameraExtended: fx 0.9280, fy 0.9720, cx 0.9715, cy 1.0706, k3 0.1975).
        assert!(
            (c.fx - fx).abs() < 1e-3 && (calib.rms_px - rms).abs() < 1e-5,
            "{c:?}"
        );
        let std = calib.intrinsics_std;
        for (est, cv) in std.iter().zip([0.9280, 0.9720, 0.9715, 1.0706]) {
            assert!(rel(*est, cv) < 1e-3, "{std:?}");
        }
        assert!(rel(std[8], 0.19752) < 1e-3, "{std:?}");
        // With the default outlier rule: left02 (OpenCV's per-view error 1.22 px against a
        // median of 0.19 px) is dropped.
        let params = CalibParams {
            k3: true,
            ..CalibParams::default()
        };
        let calib = calibrate_camera("left", 640, 480, &views, &params).unwrap();
        let c = &calib.camera;
        let dropped: Vec<_> = calib
            .views
            .iter()
            .filter(|v| !v.used)
            .map(|v| v.index)
            .collect();
        eprintln!(
            "left, outliers dropped {dropped:?}: fx {:.4} fy {:.4} cx {:.4} cy {:.4} rms {:.6} px",
            c.fx, c.fy, c.cx, c.cy, calib.rms_px
        );
        assert_eq!(dropped, vec![1]);
        assert!(rel(c.fx, fx) < 5e-3 && rel(c.fy, fy) < 5e-3, "{c:?}");
        assert!((c.cx - cx).abs() < 2.0 && (c.cy - cy).abs() < 2.0, "{c:?}");
        // OpenCV's calibrateCamera on the same 12 views: fx 534.1321, RMS 0.234101 px.
        assert!((c.fx - 534.1321).abs() < 1e-3 && (calib.rms_px - 0.234101).abs() < 1e-5);
    }
}
