//! Absolute camera pose from 2D-3D matches (tracking against a map): P3P, RANSAC, and
//! Levenberg-Marquardt refinement on the reprojection error.
//!
//! # Conventions
//!
//! - Observations are in **normalised image coordinates** (`K⁻¹` applied, the ray `(x, y, 1)`);
//!   thresholds and the Huber scale are in normalised units: divide a pixel value by the focal
//!   length.
//! - Every pose returned here is **`cam_from_world`**: `p_in_cam = cam_from_world * p_in_world`
//!   (the inverse of the `world_from_cam` that [`super`] stores; invert it there). A point is
//!   seen at `π(q) = (q_x / q_z, q_y / q_z)`, `q = cam_from_world * p_in_world`, and must have
//!   `q_z > 0`.
//!
//! # Methods
//!
//! - [`p3p`]: Grunert's solution (1841) as reviewed by Haralick, Lee, Ottenberg and Nölle,
//!   "Review and analysis of solutions of the three point perspective pose estimation problem",
//!   IJCV 13(3), 1994, §2.1. With unit bearings `j_i`, distances `s_i` along them, the cosines
//!   `cos α = j2·j3`, `cos β = j1·j3`, `cos γ = j1·j2` and the side lengths `a = |P2 - P3|`,
//!   `b = |P1 - P3|`, `c = |P1 - P2|`, the law of cosines gives three quadrics; with
//!   `s2 = u s1`, `s3 = v s1` and `s1² = b² / (1 + v² - 2 v cos β)`, the difference of the other
//!   two is linear in `u`, `u = (b² (v² - 1) + (c² - a²) Q(v)) / (2 b² (v cos α - cos γ))` with
//!   `Q(v) = 1 + v² - 2 v cos β`, and substituting it into `b² (1 + u² - 2 u cos γ) = c² Q(v)`
//!   leaves a quartic in `v` (formed here by polynomial products, not pasted coefficients). Its
//!   real roots with `u, v > 0` give the points in the camera; each is polished by Gauss-Newton
//!   on the three quadrics, and the pose is Horn's closed form ([`super::horn`]) between the
//!   world and camera points. At most 4 poses.
//! - [`ransac_pnp`]: samples of 4, P3P on 3 of them, the fourth choosing among P3P's poses (and
//!   rejecting the sample if none reprojects it within the threshold), inliers by reprojection
//!   error, the adaptive loop of [`super::ransac`], and each new best refined by [`refine_pnp`]
//!   on its inliers.
//! - [`refine_pnp`]: LM on `sum rho(|r_i|²)`, `r_i = x_i - π(T p_i)`, `rho` the Huber loss of
//!   [`super::lm`] (iteratively reweighted). The pose is perturbed on the left through the SE(3)
//!   exponential of [`super::se3`], `T <- se3::exp(xi) T` with `xi = (rho, phi)`, translation
//!   first. Since `exp(xi) q ≈ q + rho + phi × q`, `dq/dxi = [I | -[q]x]`, and with
//!   `Jπ = [[1/z, 0, -x/z²], [0, 1/z, -y/z²]]` the residual's Jacobian is
//!   `dr/dxi = [-Jπ | Jπ [q]x]` (checked against central differences in the tests). Note that
//!   [`super::lm`] perturbs rotation and translation separately (`R <- Exp(w) R`,
//!   `t <- t + dt`, rotation first); this module uses the SE(3) perturbation.
//!
//! # Limits
//!
//! P3P degenerates when the three points are collinear or the camera centre lies on the
//! "danger cylinder" through them; near there the quartic's roots are ill-conditioned.

use nalgebra::{
    DMatrix, Isometry3, Matrix2x3, Matrix3, Matrix6, SMatrix, Vector2, Vector3, Vector6,
};
use rand::Rng;

use super::consensus::{LoopSettings, classify, consensus};
use super::horn::absolute_orientation;
use super::lm::{RotationPrior, Termination, huber_loss, huber_weight};
use super::ransac::RansacError;
use super::se3;
use super::so3::hat;
use super::two_view::real_eigenvalues;

/// A map point and where the current camera sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpCorrespondence {
    pub p_in_world: Vector3<f64>,
    /// Normalised image coordinates.
    pub observed: Vector2<f64>,
}

/// Points nearer than this in front of the camera have no projection.
const MIN_DEPTH: f64 = 1e-9;

// ---------------------------------------------------------------------------------------------
// P3P
// ---------------------------------------------------------------------------------------------

/// `a * b` for polynomials with coefficients in ascending powers.
fn upoly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// `a + s b`, ascending powers.
fn upoly_add(a: &[f64], b: &[f64], s: f64) -> Vec<f64> {
    let n = a.len().max(b.len());
    (0..n)
        .map(|i| a.get(i).copied().unwrap_or(0.0) + s * b.get(i).copied().unwrap_or(0.0))
        .collect()
}

fn upoly_eval(p: &[f64], x: f64) -> f64 {
    p.iter().rev().fold(0.0, |acc, c| acc * x + c)
}

/// The real roots of a polynomial (ascending coefficients), by the eigenvalues of its companion
/// matrix, each polished by Newton steps.
fn real_roots(p: &[f64]) -> Vec<f64> {
    let scale = p.iter().fold(0.0f64, |m, c| m.max(c.abs()));
    if !(scale.is_finite() && scale > 0.0) {
        return Vec::new();
    }
    // Drop vanishing leading coefficients (the degree drops).
    let mut deg = p.len() - 1;
    while deg > 0 && p[deg].abs() <= 1e-14 * scale {
        deg -= 1;
    }
    if deg == 0 {
        return Vec::new();
    }
    let lead = p[deg];
    let companion = DMatrix::from_fn(deg, deg, |i, j| {
        if i == 0 {
            -p[deg - 1 - j] / lead
        } else if i == j + 1 {
            1.0
        } else {
            0.0
        }
    });
    let dp: Vec<f64> = (1..=deg).map(|k| k as f64 * p[k]).collect();
    real_eigenvalues(companion, 1e-6)
        .into_iter()
        .map(|mut x| {
            for _ in 0..3 {
                let d = upoly_eval(&dp, x);
                if d == 0.0 {
                    break;
                }
                let step = upoly_eval(&p[..=deg], x) / d;
                if !step.is_finite() {
                    break;
                }
                x -= step;
            }
            x
        })
        .collect()
}

/// Gauss-Newton on the three law-of-cosines equations for the distances `s` along the rays.
fn polish_distances(s: Vector3<f64>, cos: &Vector3<f64>, sides2: &Vector3<f64>) -> Vector3<f64> {
    let (ca, cb, cg) = (cos.x, cos.y, cos.z);
    let f = |s: &Vector3<f64>| {
        Vector3::new(
            s.y * s.y + s.z * s.z - 2.0 * s.y * s.z * ca - sides2.x,
            s.x * s.x + s.z * s.z - 2.0 * s.x * s.z * cb - sides2.y,
            s.x * s.x + s.y * s.y - 2.0 * s.x * s.y * cg - sides2.z,
        )
    };
    let mut s = s;
    for _ in 0..3 {
        let r = f(&s);
        #[rustfmt::skip]
        let j = Matrix3::new(
            0.0, 2.0 * (s.y - s.z * ca), 2.0 * (s.z - s.y * ca),
            2.0 * (s.x - s.z * cb), 0.0, 2.0 * (s.z - s.x * cb),
            2.0 * (s.x - s.y * cg), 2.0 * (s.y - s.x * cg), 0.0,
        );
        let Some(step) = j.lu().solve(&r) else {
            break;
        };
        let next = s - step;
        if f(&next).norm() < r.norm() {
            s = next;
        } else {
            break;
        }
    }
    s
}

/// The poses `cam_from_world` (at most 4) that see the three world points along the three
/// bearings (any positive length; normalised `(x, y, 1)` rays will do), by Grunert's quartic.
///
/// Empty for degenerate input (coincident or collinear points, non-finite values).
///
/// ```
/// use nalgebra::{Isometry3, Point3, Vector3};
/// use reefmap::geometry::pnp::p3p;
/// let cam_from_world = Isometry3::new(Vector3::new(0.1, -0.2, 0.5), Vector3::new(0.1, 0.3, -0.2));
/// let world = [Vector3::new(0.0, 0.0, 4.0), Vector3::new(1.0, 0.5, 5.0), Vector3::new(-0.8, 0.9, 3.0)];
/// let bearings = world.map(|p| (cam_from_world * Point3::from(p)).coords);
/// let poses = p3p(&bearings, &world);
/// assert!(poses.iter().any(|p| (p.to_homogeneous() - cam_from_world.to_homogeneous()).norm() < 1e-9));
/// ```
pub fn p3p(
    bearings: &[Vector3<f64>; 3],
    points_in_world: &[Vector3<f64>; 3],
) -> Vec<Isometry3<f64>> {
    let finite = bearings
        .iter()
        .chain(points_in_world)
        .all(|v| v.iter().all(|c| c.is_finite()));
    if !finite || bearings.iter().any(|b| b.norm() == 0.0) {
        return Vec::new();
    }
    let j = bearings.map(|b| b.normalize());
    let p = points_in_world;
    let cos = Vector3::new(j[1].dot(&j[2]), j[0].dot(&j[2]), j[0].dot(&j[1]));
    let sides2 = Vector3::new(
        (p[1] - p[2]).norm_squared(),
        (p[0] - p[2]).norm_squared(),
        (p[0] - p[1]).norm_squared(),
    );
    let (ca, cb, cg) = (cos.x, cos.y, cos.z);
    let (a2, b2, c2) = (sides2.x, sides2.y, sides2.z);
    if !(b2 > 0.0 && c2 > 0.0 && a2 > 0.0) {
        return Vec::new();
    }
    let q = [1.0, -2.0 * cb, 1.0];
    let n = upoly_add(&[-b2, 0.0, b2], &q, c2 - a2);
    let d = [-2.0 * b2 * cg, 2.0 * b2 * ca];
    let quartic = upoly_add(
        &upoly_add(&upoly_mul(&n, &n), &upoly_mul(&n, &d), -2.0 * cg)
            .iter()
            .map(|c| c * b2)
            .collect::<Vec<f64>>(),
        &upoly_mul(&upoly_add(&[b2], &q, -c2), &upoly_mul(&d, &d)),
        1.0,
    );
    real_roots(&quartic)
        .into_iter()
        .filter(|&v| v > 0.0)
        .filter_map(|v| {
            let dv = upoly_eval(&d, v);
            if dv.abs() < 1e-12 * b2 {
                return None;
            }
            let u = upoly_eval(&n, v) / dv;
            let s1 = (b2 / upoly_eval(&q, v)).sqrt();
            if !(u > 0.0 && s1.is_finite()) {
                return None;
            }
            let s = polish_distances(Vector3::new(s1, u * s1, v * s1), &cos, &sides2);
            let in_cam = [j[0] * s.x, j[1] * s.y, j[2] * s.z];
            absolute_orientation(points_in_world, &in_cam, None).ok()
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Reprojection residual and its Jacobian
// ---------------------------------------------------------------------------------------------

/// `observed - π(cam_from_world * p_in_world)`; `None` when the point is not in front.
pub fn reprojection_residual(
    cam_from_world: &Isometry3<f64>,
    c: &PnpCorrespondence,
) -> Option<Vector2<f64>> {
    let q = cam_from_world * nalgebra::Point3::from(c.p_in_world);
    (q.z > MIN_DEPTH).then(|| c.observed - Vector2::new(q.x / q.z, q.y / q.z))
}

/// `d residual / d xi` for the left SE(3) perturbation `cam_from_world <- se3::exp(xi)
/// cam_from_world`, `xi = (rho, phi)`: `[-Jπ | Jπ [q]x]` at `q = cam_from_world * p_in_world`.
pub fn reprojection_jacobian(
    cam_from_world: &Isometry3<f64>,
    c: &PnpCorrespondence,
) -> SMatrix<f64, 2, 6> {
    let q = (cam_from_world * nalgebra::Point3::from(c.p_in_world)).coords;
    let iz = 1.0 / q.z;
    let jp = Matrix2x3::new(iz, 0.0, -q.x * iz * iz, 0.0, iz, -q.y * iz * iz);
    let mut j = SMatrix::<f64, 2, 6>::zeros();
    j.fixed_view_mut::<2, 3>(0, 0).copy_from(&(-jp));
    j.fixed_view_mut::<2, 3>(0, 3).copy_from(&(jp * hat(&q)));
    j
}

// ---------------------------------------------------------------------------------------------
// Levenberg-Marquardt
// ---------------------------------------------------------------------------------------------

/// Settings of [`refine_pnp`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PnpLmParams {
    pub max_iterations: usize,
    pub initial_lambda: f64,
    /// Converged when the step `|xi|` is below this.
    pub step_tolerance: f64,
    pub relative_cost_tolerance: f64,
    /// Huber threshold on the reprojection error `|r|` in normalised units (`None`: plain
    /// least squares). The default is ORB-SLAM's `√5.991` px at `f = 500` px.
    pub huber: Option<f64>,
}

impl Default for PnpLmParams {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            initial_lambda: 1e-3,
            step_tolerance: 1e-12,
            relative_cost_tolerance: 1e-12,
            huber: Some(5.991f64.sqrt() / 500.0),
        }
    }
}

/// The outcome of [`refine_pnp`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpReport {
    pub cam_from_world: Isometry3<f64>,
    /// `sum rho(|r|²)` in normalised units squared.
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    pub termination: Termination,
}

/// A prior on the rotation of `cam_from_world` (the gyro's, in the monocular path), weighed
/// against the reprojection errors as if each were `N(0, sigma_obs² I)`: the cost gains
/// `sigma_obs² eᵀ Σ⁻¹ e`, `e = Log(R_pᵀ R)` the prior's residual ([`RotationPrior`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpRotationPrior {
    pub prior: RotationPrior,
    /// The observations' standard deviation (normalised units).
    pub sigma_obs: f64,
}

impl PnpRotationPrior {
    fn information(&self) -> Matrix3<f64> {
        self.prior.information() * (self.sigma_obs * self.sigma_obs)
    }

    fn cost(&self, pose: &Isometry3<f64>) -> f64 {
        let e = self.prior.residual(pose);
        (e.transpose() * self.information() * e)[(0, 0)]
    }

    /// `de / dxi` in this module's tangent `xi = (rho, phi)` ([`RotationPrior::jacobian`] is
    /// in `(w, dt)`; both perturb the rotation on the left, `R <- Exp(phi) R`).
    fn jacobian(&self, pose: &Isometry3<f64>) -> SMatrix<f64, 3, 6> {
        let lm = self.prior.jacobian(pose);
        let mut j = SMatrix::<f64, 3, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&lm.fixed_view::<3, 3>(0, 0));
        j
    }
}

fn cost(
    pose: &Isometry3<f64>,
    cs: &[PnpCorrespondence],
    huber: Option<f64>,
    prior: Option<&PnpRotationPrior>,
) -> f64 {
    cs.iter()
        .map(|c| {
            reprojection_residual(pose, c)
                .map_or(f64::INFINITY, |r| huber_loss(r.norm_squared(), huber))
        })
        .sum::<f64>()
        + prior.map_or(0.0, |p| p.cost(pose))
}

/// The Gauss-Newton normal equations `(Jᵀ W J, Jᵀ W r)` at `pose`, Huber-weighted, with the
/// prior's terms.
fn normal_equations(
    pose: &Isometry3<f64>,
    cs: &[PnpCorrespondence],
    huber: Option<f64>,
    prior: Option<&PnpRotationPrior>,
) -> (Matrix6<f64>, Vector6<f64>) {
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    if let Some(p) = prior {
        let (j, e, info) = (p.jacobian(pose), p.prior.residual(pose), p.information());
        h += j.transpose() * info * j;
        g += j.transpose() * info * e;
    }
    for c in cs {
        let Some(r) = reprojection_residual(pose, c) else {
            continue;
        };
        let j = reprojection_jacobian(pose, c);
        let w = huber_weight(r.norm_squared(), huber);
        h += j.transpose() * j * w;
        g += j.transpose() * r * w;
    }
    (h, g)
}

/// Refine `cam_from_world` on the reprojection errors of `correspondences` by LM with the
/// optional Huber loss (see the module doc for the perturbation and Jacobian). Each iteration
/// solves `(H + lambda diag(H)) xi = -g`, accepts the step if the cost drops (`lambda /= 10`),
/// else raises `lambda` tenfold. Non-convergence is an outcome: the report says how it ended.
///
/// ```
/// use nalgebra::{Isometry3, Point3, Vector2, Vector3};
/// use reefmap::geometry::lm::Termination;
/// use reefmap::geometry::pnp::{PnpCorrespondence, PnpLmParams, refine_pnp};
/// let truth = Isometry3::new(Vector3::new(0.1, 0.0, 0.2), Vector3::new(0.0, 0.1, 0.0));
/// let cs: Vec<_> = (0..20)
///     .map(|i| {
///         let p = Vector3::new((i % 5) as f64 - 2.0, (i / 5) as f64 - 1.5, 5.0 + (i % 3) as f64);
///         let q = truth * Point3::from(p);
///         PnpCorrespondence { p_in_world: p, observed: Vector2::new(q.x / q.z, q.y / q.z) }
///     })
///     .collect();
/// let rep = refine_pnp(&Isometry3::identity(), &cs, &PnpLmParams::default());
/// assert_eq!(rep.termination, Termination::Converged);
/// assert!((rep.cam_from_world.translation.vector - truth.translation.vector).norm() < 1e-9);
/// ```
pub fn refine_pnp(
    initial: &Isometry3<f64>,
    correspondences: &[PnpCorrespondence],
    params: &PnpLmParams,
) -> PnpReport {
    refine_pnp_with_prior(initial, correspondences, params, None)
}

/// [`refine_pnp`] with an optional prior on the rotation ([`PnpRotationPrior`]) in the cost.
pub fn refine_pnp_with_prior(
    initial: &Isometry3<f64>,
    correspondences: &[PnpCorrespondence],
    params: &PnpLmParams,
    prior: Option<&PnpRotationPrior>,
) -> PnpReport {
    let report = |pose, c0, c, iterations, termination| PnpReport {
        cam_from_world: pose,
        initial_cost: c0,
        final_cost: c,
        iterations,
        termination,
    };
    let mut pose = *initial;
    if correspondences.is_empty() {
        return report(pose, 0.0, 0.0, 0, Termination::Empty);
    }
    let c0 = cost(&pose, correspondences, params.huber, prior);
    let mut c = c0;
    let mut lambda = params.initial_lambda;
    for it in 0..params.max_iterations {
        let (h, g) = normal_equations(&pose, correspondences, params.huber, prior);
        let mut improved = false;
        while lambda < 1e12 {
            let mut damped = h;
            for k in 0..6 {
                damped[(k, k)] += lambda * h[(k, k)].max(1e-12);
            }
            let Some(step) = damped.cholesky().map(|ch| ch.solve(&(-g))) else {
                lambda *= 10.0;
                continue;
            };
            let candidate = se3::exp(&step) * pose;
            let cc = cost(&candidate, correspondences, params.huber, prior);
            if cc < c {
                let rel = (c - cc) / c.max(1e-300);
                (pose, c) = (candidate, cc);
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if step.norm() < params.step_tolerance || rel < params.relative_cost_tolerance {
                    return report(pose, c0, c, it + 1, Termination::Converged);
                }
                break;
            }
            if step.norm() < params.step_tolerance {
                return report(pose, c0, c, it + 1, Termination::Converged);
            }
            lambda *= 10.0;
        }
        if !improved {
            // At the optimum no step lowers the cost: converged when the gradient vanishes.
            let termination = if c == 0.0 {
                Termination::Converged
            } else {
                Termination::NoProgress
            };
            return report(pose, c0, c, it + 1, termination);
        }
    }
    report(
        pose,
        c0,
        c,
        params.max_iterations,
        Termination::MaxIterations,
    )
}

// ---------------------------------------------------------------------------------------------
// RANSAC
// ---------------------------------------------------------------------------------------------

/// Settings of [`ransac_pnp`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PnpParams {
    pub confidence: f64,
    pub max_iterations: usize,
    /// Inlier threshold on the reprojection error in normalised units (`threshold_px / f`).
    pub threshold: f64,
    pub min_inliers: usize,
    /// The refinement of each new best model and of the result.
    pub lm: PnpLmParams,
}

impl Default for PnpParams {
    fn default() -> Self {
        Self {
            confidence: 0.999,
            max_iterations: 1000,
            // ORB-SLAM's √5.991 px at f = 500 px.
            threshold: 5.991f64.sqrt() / 500.0,
            min_inliers: 10,
            lm: PnpLmParams::default(),
        }
    }
}

/// A robust PnP fit.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpFit {
    pub cam_from_world: Isometry3<f64>,
    /// One flag per correspondence.
    pub inliers: Vec<bool>,
    pub inlier_count: usize,
    pub iterations: usize,
    /// The final refinement on the inliers.
    pub refinement: PnpReport,
}

fn error2(pose: &Isometry3<f64>, c: &PnpCorrespondence) -> f64 {
    reprojection_residual(pose, c).map_or(f64::INFINITY, |r| r.norm_squared())
}

/// P3P on the sample's first three, the fourth choosing the pose (or none if it reprojects
/// no pose within the threshold).
fn hypothesis(sample: &[PnpCorrespondence], threshold2: f64) -> Vec<Isometry3<f64>> {
    let bearings = [0, 1, 2].map(|i| Vector3::new(sample[i].observed.x, sample[i].observed.y, 1.0));
    let world = [0, 1, 2].map(|i| sample[i].p_in_world);
    p3p(&bearings, &world)
        .into_iter()
        .map(|p| (error2(&p, &sample[3]), p))
        .filter(|(e, _)| *e < threshold2)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, p)| p)
        .into_iter()
        .collect()
}

/// `cam_from_world` from 2D-3D correspondences by RANSAC over P3P with a fourth point, inliers
/// by reprojection error below `params.threshold`, the adaptive iteration count, and LM
/// refinement (with the Huber loss of `params.lm`) of each new best and of the result on its
/// inliers.
///
/// # Errors
/// [`RansacError::TooFew`] with fewer correspondences than `max(min_inliers, 4)`,
/// [`RansacError::NoConsensus`] when no pose has that many inliers.
pub fn ransac_pnp(
    correspondences: &[PnpCorrespondence],
    params: &PnpParams,
    rng: &mut impl Rng,
) -> Result<PnpFit, RansacError> {
    ransac_pnp_with_prior(correspondences, params, None, rng)
}

/// [`ransac_pnp`] whose final refinement (on the inliers) has the rotation prior `prior` in
/// its cost; the hypotheses and their refinements are the images' alone.
///
/// # Errors
/// As [`ransac_pnp`].
pub fn ransac_pnp_with_prior(
    correspondences: &[PnpCorrespondence],
    params: &PnpParams,
    prior: Option<&PnpRotationPrior>,
    rng: &mut impl Rng,
) -> Result<PnpFit, RansacError> {
    let threshold2 = params.threshold * params.threshold;
    let settings = LoopSettings {
        confidence: params.confidence,
        max_iterations: params.max_iterations,
        threshold2,
        min_inliers: params.min_inliers,
    };
    let fit = consensus(
        correspondences,
        4,
        &settings,
        rng,
        |s| hypothesis(s, threshold2),
        error2,
        |pose, inliers| {
            (inliers.len() >= 6).then(|| refine_pnp(pose, inliers, &params.lm).cam_from_world)
        },
    )?;
    let inliers: Vec<PnpCorrespondence> = correspondences
        .iter()
        .zip(&fit.inliers)
        .filter(|(_, f)| **f)
        .map(|(c, _)| *c)
        .collect();
    let refinement = refine_pnp_with_prior(&fit.model, &inliers, &params.lm, prior);
    let (flags, count, _) = classify(
        &refinement.cam_from_world,
        correspondences,
        threshold2,
        &error2,
    );
    Ok(PnpFit {
        cam_from_world: refinement.cam_from_world,
        inliers: flags,
        inlier_count: count,
        iterations: fit.iterations,
        refinement,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        let w = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let t = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        Isometry3::new(t, w)
    }

    /// A world point in front of the camera (depth 2-10, within ±0.7 normalised), with its
    /// exact observation.
    fn visible_point(cam_from_world: &Isometry3<f64>, rng: &mut ChaCha8Rng) -> PnpCorrespondence {
        let z: f64 = rng.random_range(2.0..10.0);
        let q = Vector3::new(
            rng.random_range(-0.7..0.7) * z,
            rng.random_range(-0.7..0.7) * z,
            z,
        );
        PnpCorrespondence {
            p_in_world: (cam_from_world.inverse() * Point3::from(q)).coords,
            observed: Vector2::new(q.x / q.z, q.y / q.z),
        }
    }

    fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        (
            a.rotation.angle_to(&b.rotation),
            (a.translation.vector - b.translation.vector).norm(),
        )
    }

    #[test]
    fn p3p_has_the_true_pose_among_its_solutions_for_many_seeds() {
        let mut worst: f64 = 0.0;
        for seed in 0..500 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let truth = random_pose(&mut rng);
            let cs: Vec<_> = (0..3).map(|_| visible_point(&truth, &mut rng)).collect();
            let bearings = [0, 1, 2].map(|i| Vector3::new(cs[i].observed.x, cs[i].observed.y, 1.0));
            let world = [0, 1, 2].map(|i| cs[i].p_in_world);
            let poses = p3p(&bearings, &world);
            assert!(
                !poses.is_empty() && poses.len() <= 4,
                "seed {seed}: {}",
                poses.len()
            );
            // Every solution sees the three points along their bearings, in front.
            for p in &poses {
                for c in &cs {
                    let r = reprojection_residual(p, c).expect("in front");
                    assert!(r.norm() < 1e-7, "seed {seed}: residual {}", r.norm());
                }
            }
            let best = poses
                .iter()
                .map(|p| {
                    let (dr, dt) = pose_error(p, &truth);
                    dr + dt
                })
                .fold(f64::INFINITY, f64::min);
            worst = worst.max(best);
            assert!(best < 1e-6, "seed {seed}: best {best}");
        }
        assert!(worst < 1e-6);
    }

    #[test]
    fn p3p_returns_cam_from_world() {
        // Convention check: a camera 5 m behind the world origin along world z, looking along
        // +z, sees the origin on its optical axis at depth 5.
        let cam_from_world = Isometry3::translation(0.0, 0.0, 5.0);
        let world = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 1.0),
            Vector3::new(0.0, 1.0, -1.0),
        ];
        let bearings = world.map(|p| (cam_from_world * Point3::from(p)).coords);
        let poses = p3p(&bearings, &world);
        let p = poses
            .iter()
            .find(|p| pose_error(p, &cam_from_world).1 < 1e-9)
            .expect("truth");
        let origin_in_cam = p * Point3::origin();
        assert!((origin_in_cam.coords - Vector3::new(0.0, 0.0, 5.0)).norm() < 1e-9);
        assert!(p3p(&bearings, &[world[0]; 3]).is_empty());
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..20 {
            let pose = random_pose(&mut rng);
            let mut c = visible_point(&pose, &mut rng);
            c.observed += Vector2::new(0.01, -0.02);
            let j = reprojection_jacobian(&pose, &c);
            let h = 1e-6;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let plus = reprojection_residual(&(se3::exp(&d) * pose), &c).expect("front");
                let minus = reprojection_residual(&(se3::exp(&-d) * pose), &c).expect("front");
                let numeric = (plus - minus) / (2.0 * h);
                let analytic: Vector2<f64> = j.column(k).into_owned();
                let rel = (numeric - analytic).norm() / analytic.norm().max(1e-3);
                assert!(
                    rel < 1e-6,
                    "column {k}: {numeric:?} vs {analytic:?} ({rel})"
                );
            }
        }
    }

    fn rotation_prior(rotation: nalgebra::UnitQuaternion<f64>, sigma: f64) -> PnpRotationPrior {
        PnpRotationPrior {
            prior: RotationPrior {
                rotation,
                cov_rad2: Matrix3::from_diagonal(&Vector3::new(1.0, 2.0, 0.5)) * (sigma * sigma),
            },
            sigma_obs: 1e-3,
        }
    }

    #[test]
    fn rotation_prior_gradient_matches_central_differences() {
        // Without the Huber loss the cost is sum |r|² + prior: its gradient is 2 Jᵀ W r.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for _ in 0..10 {
            let pose = random_pose(&mut rng);
            let mut cs: Vec<_> = (0..8).map(|_| visible_point(&pose, &mut rng)).collect();
            for c in &mut cs {
                c.observed += Vector2::new(0.004, -0.003);
            }
            let off = se3::exp(&Vector6::new(0.0, 0.0, 0.0, 0.02, -0.01, 0.03));
            let prior = rotation_prior((off * pose).rotation, 0.01);
            let (_, g) = normal_equations(&pose, &cs, None, Some(&prior));
            let h = 1e-6;
            for k in 0..6 {
                let mut d = Vector6::zeros();
                d[k] = h;
                let plus = cost(&(se3::exp(&d) * pose), &cs, None, Some(&prior));
                let minus = cost(&(se3::exp(&-d) * pose), &cs, None, Some(&prior));
                let numeric = (plus - minus) / (2.0 * h);
                let rel = (numeric - 2.0 * g[k]).abs() / (2.0 * g[k]).abs().max(1e-6);
                assert!(
                    rel < 1e-5,
                    "component {k}: {numeric} vs {} ({rel})",
                    2.0 * g[k]
                );
            }
        }
    }

    #[test]
    fn a_rotation_prior_pulls_a_weak_fit_towards_it() {
        // Four points close together: the rotation and the translation trade off in the image,
        // so noise moves the rotation; a tight prior at the true rotation holds it, a prior off
        // by 0.01 rad with a loose covariance barely moves it.
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let truth = random_pose(&mut rng);
        let mut cs: Vec<_> = (0..6).map(|_| visible_point(&truth, &mut rng)).collect();
        for c in &mut cs {
            c.observed +=
                Vector2::new(rng.random_range(-0.01..0.01), rng.random_range(-0.01..0.01));
        }
        let params = PnpLmParams::default();
        let free = refine_pnp(&truth, &cs, &params).cam_from_world;
        let tight = rotation_prior(truth.rotation, 1e-5);
        let held = refine_pnp_with_prior(&truth, &cs, &params, Some(&tight)).cam_from_world;
        let (free_dr, _) = pose_error(&free, &truth);
        let (held_dr, _) = pose_error(&held, &truth);
        assert!(free_dr > 1e-3, "{free_dr}");
        assert!(held_dr < 1e-4, "{held_dr} (free {free_dr})");
        let off = se3::exp(&Vector6::new(0.0, 0.0, 0.0, 0.01, 0.0, 0.0)) * truth;
        let loose = rotation_prior(off.rotation, 10.0);
        let barely = refine_pnp_with_prior(&truth, &cs, &params, Some(&loose)).cam_from_world;
        assert!(barely.rotation.angle_to(&free.rotation) < 1e-4);
        // `refine_pnp` is the prior-free refinement.
        assert_eq!(
            refine_pnp_with_prior(&truth, &cs, &params, None).cam_from_world,
            free
        );
    }

    #[test]
    fn lm_converges_to_the_truth_from_a_perturbed_start_on_exact_data() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let truth = random_pose(&mut rng);
        let cs: Vec<_> = (0..50).map(|_| visible_point(&truth, &mut rng)).collect();
        let start = se3::exp(&Vector6::new(0.05, -0.05, 0.1, 0.03, -0.02, 0.04)) * truth;
        let rep = refine_pnp(&start, &cs, &PnpLmParams::default());
        assert_eq!(rep.termination, Termination::Converged);
        let (dr, dt) = pose_error(&rep.cam_from_world, &truth);
        assert!(dr < 1e-10 && dt < 1e-10, "{dr} {dt}");
        assert!(rep.final_cost < 1e-20 && rep.initial_cost > 1e-4);
        let empty = refine_pnp(&start, &[], &PnpLmParams::default());
        assert_eq!(empty.termination, Termination::Empty);
    }

    fn noisy_scene(
        truth: &Isometry3<f64>,
        n: usize,
        sigma: f64,
        outlier_fraction: f64,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<PnpCorrespondence>, Vec<bool>) {
        let mut flags = Vec::new();
        let cs = (0..n)
            .map(|i| {
                let mut c = visible_point(truth, rng);
                let nx: f64 = StandardNormal.sample(rng);
                let ny: f64 = StandardNormal.sample(rng);
                c.observed += Vector2::new(nx, ny) * sigma;
                let outlier = (i as f64) < outlier_fraction * n as f64;
                if outlier {
                    // A wrong match: somewhere else in the image, at least 20 px off.
                    let off =
                        Vector2::new(rng.random_range(0.04..0.3), rng.random_range(-0.3..0.3));
                    c.observed += if rng.random_bool(0.5) { off } else { -off };
                }
                flags.push(!outlier);
                c
            })
            .collect();
        (cs, flags)
    }

    #[test]
    fn ransac_and_lm_recover_a_known_pose_through_noise_and_outliers() {
        let sigma = 1.0 / 500.0;
        for seed in 0..5 {
            let mut rng = ChaCha8Rng::seed_from_u64(10 + seed);
            let truth = random_pose(&mut rng);
            let (cs, flags) = noisy_scene(&truth, 200, sigma, 0.3, &mut rng);
            let params = PnpParams {
                threshold: 3.0 * sigma,
                lm: PnpLmParams {
                    huber: Some(2.0 * sigma),
                    ..PnpLmParams::default()
                },
                ..PnpParams::default()
            };
            let fit = ransac_pnp(&cs, &params, &mut ChaCha8Rng::seed_from_u64(seed)).expect("fit");
            let wrong = fit
                .inliers
                .iter()
                .zip(&flags)
                .filter(|(a, b)| a != b)
                .count();
            assert!(wrong <= 3, "seed {seed}: {wrong} misclassified");
            let (dr, dt) = pose_error(&fit.cam_from_world, &truth);
            assert!(
                dr < 3e-3 && dt < 2e-2,
                "seed {seed}: rotation {dr} rad, translation {dt} m"
            );
            assert!(fit.iterations < 200, "{} iterations", fit.iterations);
            // The same seed gives the same fit.
            let again =
                ransac_pnp(&cs, &params, &mut ChaCha8Rng::seed_from_u64(seed)).expect("fit");
            assert_eq!(fit, again);
        }
    }

    #[test]
    fn the_huber_loss_bounds_the_pull_of_outliers() {
        let sigma = 1.0 / 500.0;
        let mut rng = ChaCha8Rng::seed_from_u64(20);
        let truth = random_pose(&mut rng);
        let (mut cs, _) = noisy_scene(&truth, 200, sigma, 0.0, &mut rng);
        // One in ten observations off by 10 px, all the same way.
        for c in cs.iter_mut().step_by(10) {
            c.observed.x += 10.0 * sigma;
        }
        let err = |huber| {
            let params = PnpLmParams {
                huber,
                ..PnpLmParams::default()
            };
            let rep = refine_pnp(&truth, &cs, &params);
            assert_ne!(rep.termination, Termination::NoProgress);
            let (dr, dt) = pose_error(&rep.cam_from_world, &truth);
            dr + dt
        };
        let (plain, robust) = (err(None), err(Some(2.0 * sigma)));
        assert!(
            robust < plain / 2.0,
            "Huber {robust}, least squares {plain}"
        );
    }

    #[test]
    fn too_few_correspondences() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let truth = random_pose(&mut rng);
        let (cs, _) = noisy_scene(&truth, 3, 0.0, 0.0, &mut rng);
        assert!(matches!(
            ransac_pnp(&cs, &PnpParams::default(), &mut rng),
            Err(RansacError::TooFew { .. })
        ));
    }
}
