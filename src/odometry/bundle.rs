//! Windowed bundle adjustment, shared by the monocular and the stereo / trinocular paths:
//! camera poses and 3D points refined together on their reprojection errors (and the IMU's
//! relative rotations between poses and the accelerometer's gravity direction, where the rig
//! has them), Levenberg-Marquardt with the points eliminated by the Schur complement.
//!
//! Unknowns: for each pose not fixed, `cam_from_world = (R, t)` with the left perturbation of
//! [`crate::geometry::lm`] (`R <- Exp(w) R`, `t <- t + dt`, the 6 parameters `(w, dt)`), and for
//! each point its world position `p` (3 parameters). With `q = R_i p_j + t_i` the point in
//! camera `i`, an observation's residual `r` (a 3-vector) and its weight `W` are:
//!
//! - a monocular view ([`Measured::Normalized`], the undistorted normalised image point `m`,
//!   `z = 1`): `r = f (q_x / q_z - m_x, q_y / q_z - m_y, 0)`, `W = I`, with `f` a focal length
//!   that turns it into pixels so that one threshold reads in pixels;
//!   `dr/dq = f / q_z [[1, 0, -q_x / q_z], [0, 1, -q_y / q_z], [0, 0, 0]]`;
//! - a rectified stereo view ([`Measured::Stereo`], the reference image's `(x, y, d)`):
//!   `r = π(q) - (x, y, d)` with `π` the stereo projection of [`StereoProjection`],
//!   `W = Σ⁻¹` of the measurement (the error model's pixel and disparity deviations), and
//!   `dr/dq = J_π(q)`. One view holds the point's depth, so a point seen by one stereo keyframe
//!   and one other pins the motion between them (the monocular path needs parallax).
//!
//! In both, `dq/dw = -[R p]x`, `dq/dt = I`, `dq/dp = R` (checked against central differences
//! in the tests).
//!
//! A relative rotation prior ([`RelativeRotation`], the gyro's rotation between two poses,
//! `R_to R_fromᵀ = R_p Exp(e)`, `e ~ N(0, Σ_p)`) adds `r_pᵀ Σ_p⁻¹ r_p` with
//! `r_p = Log(R_pᵀ R_to R_fromᵀ)`; under the left perturbation
//! `dr_p/dw_to = Jr⁻¹(r_p) R_from R_toᵀ` and `dr_p/dw_from = -Jr⁻¹(r_p)` (also checked against
//! central differences).
//!
//! A gravity-direction prior ([`GravityDirection`], the accelerometer's "up" `a` in one camera,
//! `R u = a + e`, `e ~ N(0, σ² I)` with `u` the world's up) adds `|R u - a|² / σ²`; under the
//! left perturbation `d(R u - a)/dw = -[R u]x` (checked against central differences). Along `a`
//! the residual is of second order, so it constrains the two tilt angles and leaves the heading
//! free.
//!
//! The cost is `sum rho(rᵀ W r)` with `rho` the Huber loss of the Mahalanobis distance at
//! [`BundleParams::huber`] (iteratively reweighted), plus the priors. Each iteration builds the
//! normal equations `[[B, E], [Eᵀ, C]]` (`C` block-diagonal, 3x3 per point), damps the
//! diagonal (`lambda diag`), solves the reduced camera system
//! `(B - E C⁻¹ Eᵀ) x_c = -(g_c - E C⁻¹ g_p)` by Cholesky and back-substitutes
//! `x_p = C⁻¹ (-g_p - Eᵀ x_c)` per point; a step is kept when the cost drops and no observed
//! point falls behind its camera (then `lambda /= 10`), else `lambda *= 10`. Observations whose
//! point is behind (or on) the camera at the start take no part.
//!
//! Fixed poses fix the gauge: a monocular window needs two (position, orientation and scale),
//! a stereo one, one. The windows here hold their oldest keyframes fixed rather than
//! marginalising them: marginalisation would keep their information but linearised at a
//! point that later steps move away from (the inconsistency that makes sliding-window filters
//! overconfident), and the odometry's keyframes are already measured, each from the last; a
//! fixed keyframe costs only the information of the views older than the window.

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, SMatrix, Translation3, UnitQuaternion};
use nalgebra::{Vector2, Vector3};

use crate::geometry::lm::{RotationPrior, StereoProjection, huber_loss, huber_weight};
use crate::geometry::so3::{hat, log, right_jacobian_inv};

/// Depth below which a point counts as behind its camera.
const MIN_DEPTH: f64 = 1e-6;

/// What one view of a point measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measured {
    /// The undistorted normalised image point (`z = 1`) of a monocular view.
    Normalized(Vector2<f64>),
    /// The rectified reference image's `(x, y, d)` (px) of a stereo view, with the inverse of
    /// its covariance.
    Stereo {
        observed: Vector3<f64>,
        information: Matrix3<f64>,
    },
}

/// One point seen by one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleObservation {
    /// Index into [`BundleProblem::cam_from_world`].
    pub pose: usize,
    /// Index into [`BundleProblem::points_in_world`].
    pub point: usize,
    pub measured: Measured,
}

/// The gyro's rotation between two poses: `R_to R_fromᵀ = prior.rotation Exp(e)`,
/// `e ~ N(0, prior.cov_rad2)` (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativeRotation {
    /// Indices into [`BundleProblem::cam_from_world`].
    pub from: usize,
    pub to: usize,
    /// The rotation `cam_to_from_cam_from` and its covariance.
    pub prior: RotationPrior,
}

impl RelativeRotation {
    /// `Log(R_pᵀ R_to R_fromᵀ)`.
    pub fn residual(&self, from: &Isometry3<f64>, to: &Isometry3<f64>) -> Vector3<f64> {
        log(&(self.prior.rotation.inverse() * to.rotation * from.rotation.inverse()))
    }

    /// `d residual / d w_from` and `d residual / d w_to` (the translations do not enter).
    pub fn jacobians(
        &self,
        from: &Isometry3<f64>,
        to: &Isometry3<f64>,
    ) -> (Matrix3<f64>, Matrix3<f64>) {
        let jr_inv = right_jacobian_inv(&self.residual(from, to));
        let from_to = (from.rotation * to.rotation.inverse())
            .to_rotation_matrix()
            .into_inner();
        (-jr_inv, jr_inv * from_to)
    }

    fn cost(&self, from: &Isometry3<f64>, to: &Isometry3<f64>) -> f64 {
        let r = self.residual(from, to);
        (r.transpose() * self.prior.information() * r)[(0, 0)]
    }
}

/// The accelerometer's "up" seen from one pose: `R up_in_world = up_in_cam + e`,
/// `e ~ N(0, I / information)` (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GravityDirection {
    /// Index into [`BundleProblem::cam_from_world`].
    pub pose: usize,
    /// The world's up (unit).
    pub up_in_world: Vector3<f64>,
    /// Up as measured, in the camera (unit).
    pub up_in_cam: Vector3<f64>,
    /// `1 / σ²` (rad⁻²).
    pub information: f64,
}

impl GravityDirection {
    /// `R up_in_world - up_in_cam`.
    pub fn residual(&self, pose: &Isometry3<f64>) -> Vector3<f64> {
        pose.rotation * self.up_in_world - self.up_in_cam
    }

    /// `d residual / d w` (the translation does not enter).
    pub fn jacobian(&self, pose: &Isometry3<f64>) -> Matrix3<f64> {
        -hat(&(pose.rotation * self.up_in_world))
    }

    fn cost(&self, pose: &Isometry3<f64>) -> f64 {
        self.residual(pose).norm_squared() * self.information
    }
}

/// Poses, points and what sees what; refined in place by [`bundle_adjust`].
#[derive(Debug, Clone, PartialEq)]
pub struct BundleProblem {
    pub cam_from_world: Vec<Isometry3<f64>>,
    /// Poses that stay as they are (the gauge; same length as `cam_from_world`).
    pub fixed: Vec<bool>,
    pub points_in_world: Vec<Vector3<f64>>,
    pub observations: Vec<BundleObservation>,
    /// The rectified rig that [`Measured::Stereo`] views are seen with (without one they take
    /// no part).
    pub stereo: Option<StereoProjection>,
    pub rotation_priors: Vec<RelativeRotation>,
    pub gravity_priors: Vec<GravityDirection>,
}

impl BundleProblem {
    /// Poses and points without observations yet (no stereo rig, no priors).
    pub fn new(
        cam_from_world: Vec<Isometry3<f64>>,
        fixed: Vec<bool>,
        points_in_world: Vec<Vector3<f64>>,
    ) -> Self {
        Self {
            cam_from_world,
            fixed,
            points_in_world,
            observations: Vec::new(),
            stereo: None,
            rotation_priors: Vec::new(),
            gravity_priors: Vec::new(),
        }
    }
}

/// Settings of [`bundle_adjust`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleParams {
    /// Focal length (px) that turns normalised residuals into pixels.
    pub focal_px: f64,
    /// Huber threshold on an observation's Mahalanobis distance (for a monocular view, its
    /// residual's length in px); `None`: plain least squares.
    pub huber: Option<f64>,
    pub max_iterations: usize,
    pub initial_lambda: f64,
    /// Stop when the cost falls by less than this fraction in one accepted step.
    pub relative_cost_tolerance: f64,
}

impl Default for BundleParams {
    fn default() -> Self {
        Self {
            focal_px: 1.0,
            // sqrt(5.991): the 95 % quantile of a 2-d.o.f. chi-square at one pixel of noise.
            huber: Some(2.45),
            max_iterations: 10,
            initial_lambda: 1e-4,
            relative_cost_tolerance: 1e-6,
        }
    }
}

/// How a bundle adjustment went.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleReport {
    pub initial_cost: f64,
    pub final_cost: f64,
    /// Root mean square of the active observations' Mahalanobis distances (px for monocular
    /// views), before and after.
    pub initial_rms: f64,
    pub final_rms: f64,
    pub iterations: usize,
    /// Observations that took part (their point in front of the camera at the start).
    pub active: usize,
}

/// The residual of one monocular view (px); `None` when the point is behind the camera.
pub fn residual(
    cam_from_world: &Isometry3<f64>,
    p_in_world: &Vector3<f64>,
    normalized: &Vector2<f64>,
    focal_px: f64,
) -> Option<Vector2<f64>> {
    let q = cam_from_world.rotation * p_in_world + cam_from_world.translation.vector;
    (q.z > MIN_DEPTH).then(|| (Vector2::new(q.x / q.z, q.y / q.z) - normalized) * focal_px)
}

/// The residual of one stereo view, `π(q) - (x, y, d)` (px); `None` when the point is behind
/// the camera.
pub fn stereo_residual(
    cam_from_world: &Isometry3<f64>,
    p_in_world: &Vector3<f64>,
    observed: &Vector3<f64>,
    camera: &StereoProjection,
) -> Option<Vector3<f64>> {
    let q = cam_from_world.rotation * p_in_world + cam_from_world.translation.vector;
    Some(camera.project(&q)? - observed)
}

/// The residual and the weight of an observation in `problem`; `None` when its point is behind
/// the camera (or a stereo view has no rig).
fn weighted_residual(
    problem: &BundleProblem,
    o: &BundleObservation,
    focal_px: f64,
) -> Option<(Vector3<f64>, Matrix3<f64>)> {
    let pose = &problem.cam_from_world[o.pose];
    let p = &problem.points_in_world[o.point];
    match &o.measured {
        Measured::Normalized(m) => {
            let r = residual(pose, p, m, focal_px)?;
            Some((Vector3::new(r.x, r.y, 0.0), Matrix3::identity()))
        }
        Measured::Stereo {
            observed,
            information,
        } => Some((
            stereo_residual(pose, p, observed, problem.stereo.as_ref()?)?,
            *information,
        )),
    }
}

/// `dr / d(w, dt)` of the pose and `dr / dp` of the point at the current estimate, for a
/// monocular view (`stereo: None`, the residual's third row zero) or a stereo one (module
/// docs); `None` when the point is behind the camera.
pub fn jacobians(
    cam_from_world: &Isometry3<f64>,
    p_in_world: &Vector3<f64>,
    focal_px: f64,
    stereo: Option<&StereoProjection>,
) -> Option<(SMatrix<f64, 3, 6>, Matrix3<f64>)> {
    let rp = cam_from_world.rotation * p_in_world;
    let q = rp + cam_from_world.translation.vector;
    if q.z <= MIN_DEPTH {
        return None;
    }
    let dr_dq = match stereo {
        Some(camera) => camera.jacobian(&q),
        None => {
            let iz = 1.0 / q.z;
            Matrix3::new(
                iz,
                0.0,
                -q.x * iz * iz,
                0.0,
                iz,
                -q.y * iz * iz,
                0.0,
                0.0,
                0.0,
            ) * focal_px
        }
    };
    let mut dq_dpose = SMatrix::<f64, 3, 6>::zeros();
    dq_dpose
        .fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(-hat(&rp)));
    dq_dpose
        .fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&Matrix3::identity());
    let r = cam_from_world.rotation.to_rotation_matrix().into_inner();
    Some((dr_dq * dq_dpose, dr_dq * r))
}

/// The total cost and the sum of squared Mahalanobis distances over the active observations;
/// `None` when one of them is behind its camera.
fn cost(problem: &BundleProblem, active: &[bool], params: &BundleParams) -> Option<(f64, f64)> {
    let (mut c, mut sq) = (0.0, 0.0);
    for (o, _) in problem.observations.iter().zip(active).filter(|(_, a)| **a) {
        let (r, w) = weighted_residual(problem, o, params.focal_px)?;
        let s = (r.transpose() * w * r)[(0, 0)];
        c += huber_loss(s, params.huber);
        sq += s;
    }
    for p in &problem.rotation_priors {
        c += p.cost(
            &problem.cam_from_world[p.from],
            &problem.cam_from_world[p.to],
        );
    }
    for p in &problem.gravity_priors {
        c += p.cost(&problem.cam_from_world[p.pose]);
    }
    Some((c, sq))
}

/// The normal equations at the current estimate: the pose blocks `B` (over the free poses, in
/// the order of `slot`), the gradient of the poses `g_c`, per point `C_j` and `g_j`, and per
/// active observation its `E` block (free pose slot, point, `J_poseᵀ W J_point`).
struct Normal {
    b: DMatrix<f64>,
    g_c: DVector<f64>,
    c: Vec<Matrix3<f64>>,
    g_p: Vec<Vector3<f64>>,
    e: Vec<(usize, usize, SMatrix<f64, 6, 3>)>,
}

fn normal_equations(
    problem: &BundleProblem,
    active: &[bool],
    slot: &[Option<usize>],
    free: usize,
    params: &BundleParams,
) -> Normal {
    let n_points = problem.points_in_world.len();
    let mut n = Normal {
        b: DMatrix::zeros(6 * free, 6 * free),
        g_c: DVector::zeros(6 * free),
        c: vec![Matrix3::zeros(); n_points],
        g_p: vec![Vector3::zeros(); n_points],
        e: Vec::new(),
    };
    for (o, _) in problem.observations.iter().zip(active).filter(|(_, a)| **a) {
        let pose = &problem.cam_from_world[o.pose];
        let p = &problem.points_in_world[o.point];
        let stereo = match o.measured {
            Measured::Normalized(_) => None,
            Measured::Stereo { .. } => problem.stereo.as_ref(),
        };
        let (Some((r, w)), Some((jc, jp))) = (
            weighted_residual(problem, o, params.focal_px),
            jacobians(pose, p, params.focal_px, stereo),
        ) else {
            continue;
        };
        let w = w * huber_weight((r.transpose() * w * r)[(0, 0)], params.huber);
        let jpw = jp.transpose() * w;
        n.c[o.point] += jpw * jp;
        n.g_p[o.point] += jpw * r;
        if let Some(s) = slot[o.pose] {
            let jcw = jc.transpose() * w;
            let mut block = n.b.fixed_view_mut::<6, 6>(6 * s, 6 * s);
            block += jcw * jc;
            let mut g = n.g_c.fixed_rows_mut::<6>(6 * s);
            g += jcw * r;
            n.e.push((s, o.point, jcw * jp));
        }
    }
    for prior in &problem.rotation_priors {
        let (from, to) = (
            &problem.cam_from_world[prior.from],
            &problem.cam_from_world[prior.to],
        );
        let r = prior.residual(from, to);
        let info = prior.prior.information();
        let (j_from, j_to) = prior.jacobians(from, to);
        let ends = [(slot[prior.from], j_from), (slot[prior.to], j_to)];
        for (sa, ja) in ends.iter().filter_map(|(s, j)| s.map(|s| (s, j))) {
            let jaw = ja.transpose() * info;
            let mut g = n.g_c.fixed_rows_mut::<3>(6 * sa);
            g += jaw * r;
            for (sb, jb) in ends.iter().filter_map(|(s, j)| s.map(|s| (s, j))) {
                let mut block = n.b.fixed_view_mut::<3, 3>(6 * sa, 6 * sb);
                block += jaw * jb;
            }
        }
    }
    for prior in &problem.gravity_priors {
        let Some(s) = slot[prior.pose] else {
            continue;
        };
        let pose = &problem.cam_from_world[prior.pose];
        let (r, j) = (prior.residual(pose), prior.jacobian(pose));
        let jw = j.transpose() * prior.information;
        let mut g = n.g_c.fixed_rows_mut::<3>(6 * s);
        g += jw * r;
        let mut block = n.b.fixed_view_mut::<3, 3>(6 * s, 6 * s);
        block += jw * j;
    }
    n
}

/// One damped step `(pose steps by slot, point steps)`; `None` when the reduced system is not
/// positive definite.
fn solve_step(n: &Normal, lambda: f64) -> Option<(DVector<f64>, Vec<Vector3<f64>>)> {
    let damp3 = |m: &Matrix3<f64>| {
        let mut d = *m;
        for k in 0..3 {
            d[(k, k)] += lambda * m[(k, k)].max(1e-12);
        }
        d
    };
    // Per point: C_j⁻¹ (damped); points seen by nobody (or singular) do not move.
    let c_inv: Vec<Option<Matrix3<f64>>> = n.c.iter().map(|c| damp3(c).try_inverse()).collect();
    let mut s = n.b.clone();
    for k in 0..s.nrows() {
        s[(k, k)] += lambda * n.b[(k, k)].max(1e-12);
    }
    let mut rhs = -n.g_c.clone();
    // Observations grouped by point: S -= E_ij C_j⁻¹ E_kjᵀ, rhs += E_ij C_j⁻¹ g_j.
    let mut by_point: Vec<Vec<usize>> = vec![Vec::new(); n.c.len()];
    for (k, &(_, j, _)) in n.e.iter().enumerate() {
        by_point[j].push(k);
    }
    for (j, obs) in by_point.iter().enumerate() {
        let Some(ci) = c_inv[j] else {
            continue;
        };
        for &a in obs {
            let (sa, _, ea) = &n.e[a];
            let eci = ea * ci;
            let mut r = rhs.fixed_rows_mut::<6>(6 * sa);
            r += eci * n.g_p[j];
            for &b in obs {
                let (sb, _, eb) = &n.e[b];
                let mut block = s.fixed_view_mut::<6, 6>(6 * sa, 6 * sb);
                block -= eci * eb.transpose();
            }
        }
    }
    let x_c = if s.nrows() == 0 {
        DVector::zeros(0)
    } else {
        s.cholesky()?.solve(&rhs)
    };
    let mut x_p: Vec<Vector3<f64>> = n.g_p.iter().map(|g| -g).collect();
    for &(sa, j, ref ea) in &n.e {
        x_p[j] -= ea.transpose() * x_c.fixed_rows::<6>(6 * sa);
    }
    for (j, x) in x_p.iter_mut().enumerate() {
        *x = c_inv[j].map_or(Vector3::zeros(), |ci| ci * *x);
    }
    Some((x_c, x_p))
}

/// The problem moved by a step.
fn moved(
    problem: &BundleProblem,
    slot: &[Option<usize>],
    x_c: &DVector<f64>,
    x_p: &[Vector3<f64>],
) -> BundleProblem {
    let mut next = problem.clone();
    for (pose, s) in next.cam_from_world.iter_mut().zip(slot) {
        if let Some(s) = s {
            let x = x_c.fixed_rows::<6>(6 * s);
            let w = Vector3::new(x[0], x[1], x[2]);
            let dt = Vector3::new(x[3], x[4], x[5]);
            *pose = Isometry3::from_parts(
                Translation3::from(pose.translation.vector + dt),
                UnitQuaternion::from_scaled_axis(w) * pose.rotation,
            );
        }
    }
    for (p, x) in next.points_in_world.iter_mut().zip(x_p) {
        *p += x;
    }
    next
}

/// Refine the free poses and every point of `problem` in place (module docs). Priors naming a
/// pose that is not there are dropped from `problem`.
pub fn bundle_adjust(problem: &mut BundleProblem, params: &BundleParams) -> BundleReport {
    let poses = problem.cam_from_world.len();
    problem
        .rotation_priors
        .retain(|p| p.from < poses && p.to < poses && p.from != p.to);
    problem
        .gravity_priors
        .retain(|p| p.pose < poses && p.information.is_finite() && p.information > 0.0);
    let active: Vec<bool> = problem
        .observations
        .iter()
        .map(|o| {
            o.pose < problem.cam_from_world.len()
                && o.point < problem.points_in_world.len()
                && weighted_residual(problem, o, params.focal_px).is_some()
        })
        .collect();
    let n_active = active.iter().filter(|a| **a).count();
    let mut slot = vec![None; problem.cam_from_world.len()];
    let mut free = 0;
    for (i, s) in slot.iter_mut().enumerate() {
        if !problem.fixed.get(i).copied().unwrap_or(false) {
            *s = Some(free);
            free += 1;
        }
    }
    let rms = |sq: f64| (sq / n_active.max(1) as f64).sqrt();
    let (c0, sq0) = cost(problem, &active, params).unwrap_or((0.0, 0.0));
    let mut report = BundleReport {
        initial_cost: c0,
        final_cost: c0,
        initial_rms: rms(sq0),
        final_rms: rms(sq0),
        iterations: 0,
        active: n_active,
    };
    if n_active == 0 && problem.rotation_priors.is_empty() && problem.gravity_priors.is_empty() {
        return report;
    }
    let mut lambda = params.initial_lambda;
    let mut c = c0;
    for it in 0..params.max_iterations {
        report.iterations = it + 1;
        let n = normal_equations(problem, &active, &slot, free, params);
        let mut accepted = false;
        while lambda < 1e10 {
            let Some((x_c, x_p)) = solve_step(&n, lambda) else {
                lambda *= 10.0;
                continue;
            };
            let next = moved(problem, &slot, &x_c, &x_p);
            match cost(&next, &active, params) {
                Some((cc, sq)) if cc < c => {
                    let rel = (c - cc) / c.max(1e-300);
                    *problem = next;
                    c = cc;
                    report.final_cost = cc;
                    report.final_rms = rms(sq);
                    lambda = (lambda / 10.0).max(1e-12);
                    accepted = true;
                    if rel < params.relative_cost_tolerance {
                        return report;
                    }
                    break;
                }
                _ => lambda *= 10.0,
            }
        }
        if !accepted {
            break;
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    fn pose(rng: &mut ChaCha8Rng, spread: f64) -> Isometry3<f64> {
        let mut v = || rng.random_range(-spread..spread);
        Isometry3::from_parts(
            Translation3::new(v(), v(), v()),
            UnitQuaternion::from_scaled_axis(Vector3::new(v() * 0.1, v() * 0.1, v() * 0.1)),
        )
    }

    /// A pose moved by the step `d = (w, dt)` scaled by `s` (the left perturbation).
    fn stepped(c: &Isometry3<f64>, d: &[f64; 6], s: f64) -> Isometry3<f64> {
        let w = Vector3::new(d[0], d[1], d[2]) * s;
        let dt = Vector3::new(d[3], d[4], d[5]) * s;
        Isometry3::from_parts(
            Translation3::from(c.translation.vector + dt),
            UnitQuaternion::from_scaled_axis(w) * c.rotation,
        )
    }

    const CAMERA: StereoProjection = StereoProjection {
        focal_px: 450.0,
        cx: 320.0,
        cy: 240.0,
        baseline_m: 0.12,
    };

    /// The error model of the stereo scenes' views: 0.3 px in the image, 0.25 px in disparity.
    fn stereo_information() -> Matrix3<f64> {
        Matrix3::from_diagonal(&Vector3::new(
            1.0 / (0.3 * 0.3),
            1.0 / (0.3 * 0.3),
            1.0 / (0.25 * 0.25),
        ))
    }

    /// Cameras along x looking at points 4-6 m ahead, exact observations: monocular views
    /// (the first two poses fixed) or stereo ones (the first fixed).
    fn scene(seed: u64, cams: usize, points: usize, stereo: bool) -> BundleProblem {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cam_from_world: Vec<Isometry3<f64>> = (0..cams)
            .map(|i| {
                let world_from_cam = Isometry3::from_parts(
                    Translation3::new(0.3 * i as f64, 0.05 * i as f64, 0.0),
                    UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.02 * i as f64, 0.0)),
                );
                world_from_cam.inverse()
            })
            .collect();
        let points_in_world: Vec<Vector3<f64>> = (0..points)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-2.0..2.5),
                    rng.random_range(-1.5..1.5),
                    rng.random_range(4.0..6.0),
                )
            })
            .collect();
        let mut fixed = vec![false; cams];
        fixed[0] = true;
        fixed[1] = !stereo;
        let mut problem = BundleProblem::new(cam_from_world, fixed, points_in_world);
        problem.stereo = stereo.then_some(CAMERA);
        for (i, c) in problem.cam_from_world.iter().enumerate() {
            for (j, p) in problem.points_in_world.iter().enumerate() {
                let q = c * nalgebra::Point3::from(*p);
                let measured = if stereo {
                    Measured::Stereo {
                        observed: CAMERA.project(&q.coords).expect("in front"),
                        information: stereo_information(),
                    }
                } else {
                    Measured::Normalized(Vector2::new(q.x / q.z, q.y / q.z))
                };
                problem.observations.push(BundleObservation {
                    pose: i,
                    point: j,
                    measured,
                });
            }
        }
        problem
    }

    fn max_pose_error(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> (f64, f64) {
        a.iter().zip(b).fold((0.0, 0.0), |(t, r), (a, b)| {
            (
                f64::max(t, (a.translation.vector - b.translation.vector).norm()),
                f64::max(r, a.rotation.angle_to(&b.rotation)),
            )
        })
    }

    #[test]
    fn jacobians_equal_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for k in 0..40 {
            let stereo = (k % 2 == 1).then_some(&CAMERA);
            let c = pose(&mut rng, 0.5);
            let p = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(3.0..5.0),
            );
            let f = 500.0;
            let m = Vector2::new(0.1, -0.05);
            let o = Vector3::new(300.0, 200.0, 12.0);
            let res = |c: &Isometry3<f64>, p: &Vector3<f64>| -> Vector3<f64> {
                match stereo {
                    Some(cam) => stereo_residual(c, p, &o, cam).expect("in front"),
                    None => {
                        let r = residual(c, p, &m, f).expect("in front");
                        Vector3::new(r.x, r.y, 0.0)
                    }
                }
            };
            let (jc, jp) = jacobians(&c, &p, f, stereo).expect("in front");
            let h = 1e-6;
            for k in 0..6 {
                let mut d = [0.0; 6];
                d[k] = h;
                let num =
                    (res(&stepped(&c, &d, 1.0), &p) - res(&stepped(&c, &d, -1.0), &p)) / (2.0 * h);
                let col = jc.column(k);
                assert!(
                    (num - col).norm() <= 1e-5 * col.norm().max(1.0),
                    "pose column {k}: {num} vs {col}"
                );
            }
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = h;
                let num = (res(&c, &(p + d)) - res(&c, &(p - d))) / (2.0 * h);
                let col = jp.column(k);
                assert!(
                    (num - col).norm() <= 1e-5 * col.norm().max(1.0),
                    "point column {k}: {num} vs {col}"
                );
            }
        }
    }

    #[test]
    fn relative_rotation_jacobians_equal_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..20 {
            let (from, to) = (pose(&mut rng, 3.0), pose(&mut rng, 3.0));
            let prior = RelativeRotation {
                from: 0,
                to: 1,
                prior: RotationPrior {
                    rotation: pose(&mut rng, 2.0).rotation * to.rotation * from.rotation.inverse(),
                    cov_rad2: Matrix3::identity() * 1e-4,
                },
            };
            let (j_from, j_to) = prior.jacobians(&from, &to);
            let h = 1e-6;
            for k in 0..3 {
                let mut d = [0.0; 6];
                d[k] = h;
                let num_from = (prior.residual(&stepped(&from, &d, 1.0), &to)
                    - prior.residual(&stepped(&from, &d, -1.0), &to))
                    / (2.0 * h);
                let num_to = (prior.residual(&from, &stepped(&to, &d, 1.0))
                    - prior.residual(&from, &stepped(&to, &d, -1.0)))
                    / (2.0 * h);
                assert!((num_from - j_from.column(k)).norm() < 1e-6, "from {k}");
                assert!((num_to - j_to.column(k)).norm() < 1e-6, "to {k}");
            }
            // The translations do not enter.
            let d = [0.0, 0.0, 0.0, 0.3, -0.2, 0.1];
            assert_eq!(
                prior.residual(&stepped(&from, &d, 1.0), &stepped(&to, &d, 1.0)),
                prior.residual(&from, &to)
            );
        }
    }

    /// `truth` with its free poses and its points perturbed.
    fn perturbed(
        truth: &BundleProblem,
        seed: u64,
        pose_spread: f64,
        point_spread: f64,
    ) -> BundleProblem {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut problem = truth.clone();
        for (i, c) in problem.cam_from_world.iter_mut().enumerate() {
            if !truth.fixed[i] {
                *c = pose(&mut rng, pose_spread) * *c;
            }
        }
        for p in problem
            .points_in_world
            .iter_mut()
            .filter(|_| point_spread > 0.0)
        {
            *p += Vector3::new(
                rng.random_range(-point_spread..point_spread),
                rng.random_range(-point_spread..point_spread),
                rng.random_range(-point_spread..point_spread),
            );
        }
        problem
    }

    #[test]
    fn perturbed_problem_returns_to_the_truth() {
        for stereo in [false, true] {
            let truth = scene(7, 6, 80, stereo);
            let mut problem = perturbed(&truth, 11, 0.02, 0.05);
            let params = BundleParams {
                focal_px: 500.0,
                max_iterations: 30,
                ..BundleParams::default()
            };
            let report = bundle_adjust(&mut problem, &params);
            assert!(report.initial_rms > 1.0, "{report:?}");
            assert!(report.final_rms < 1e-6, "{report:?}");
            let (t, r) = max_pose_error(&problem.cam_from_world, &truth.cam_from_world);
            assert!(t < 1e-6 && r < 1e-8, "stereo {stereo}: {t} m, {r} rad");
            for (a, b) in problem.points_in_world.iter().zip(&truth.points_in_world) {
                assert!((a - b).norm() < 1e-5);
            }
            // The fixed poses did not move.
            for (i, fixed) in truth.fixed.iter().enumerate() {
                if *fixed {
                    assert_eq!(problem.cam_from_world[i], truth.cam_from_world[i]);
                }
            }
        }
    }

    #[test]
    fn a_noisy_stereo_window_converges_within_the_noise() {
        let truth = scene(31, 6, 150, true);
        let mut problem = perturbed(&truth, 12, 0.03, 0.1);
        // Observations with the noise of their error model (uniform of the same deviation).
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let u = 3f64.sqrt();
        for o in &mut problem.observations {
            if let Measured::Stereo { observed, .. } = &mut o.measured {
                *observed += Vector3::new(
                    0.3 * rng.random_range(-u..u),
                    0.3 * rng.random_range(-u..u),
                    0.25 * rng.random_range(-u..u),
                );
            }
        }
        let params = BundleParams {
            max_iterations: 30,
            ..BundleParams::default()
        };
        let report = bundle_adjust(&mut problem, &params);
        // 3 residuals a view, 3 unknowns a point, 6 a free pose: the noise's own level is about
        // sqrt((3 * 900 - 3 * 150 - 30) / 900) = 1.57 of the view's deviation.
        assert!(report.initial_rms > 10.0, "{report:?}");
        assert!(
            report.final_rms > 1.0 && report.final_rms < 1.7,
            "{report:?}"
        );
        let (t, r) = max_pose_error(&problem.cam_from_world, &truth.cam_from_world);
        // A disparity of 0.25 px at ~20 px (5 m) is 6 cm of one point's depth; 150 points and
        // six views bring a pose to millimetres.
        assert!(t < 0.01 && r < 2e-3, "{t} m, {r} rad");
    }

    #[test]
    fn one_fixed_stereo_pose_gives_one_answer() {
        // Two different starts of a noisy window end at the same poses: the fixed pose holds
        // the gauge (a stereo window has no free scale).
        let truth = scene(41, 5, 100, true);
        let mut noisy = truth.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        for o in &mut noisy.observations {
            if let Measured::Stereo { observed, .. } = &mut o.measured {
                *observed += Vector3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.4..0.4),
                );
            }
        }
        let params = BundleParams {
            max_iterations: 50,
            relative_cost_tolerance: 1e-14,
            ..BundleParams::default()
        };
        let mut a = perturbed(&noisy, 1, 0.03, 0.05);
        let mut b = perturbed(&noisy, 2, 0.03, 0.05);
        assert_ne!(a.cam_from_world, b.cam_from_world);
        bundle_adjust(&mut a, &params);
        bundle_adjust(&mut b, &params);
        let (t, r) = max_pose_error(&a.cam_from_world, &b.cam_from_world);
        assert!(t < 1e-7 && r < 1e-9, "{t} m, {r} rad");
        assert_eq!(a.cam_from_world[0], truth.cam_from_world[0]);
        // Without a fixed pose the same problem has no one answer: the reduced system is
        // singular and the damped steps stop wherever they wander.
        let mut c = perturbed(&noisy, 1, 0.03, 0.05);
        c.fixed = vec![false; 5];
        let mut d = perturbed(&noisy, 2, 0.03, 0.05);
        d.fixed = vec![false; 5];
        bundle_adjust(&mut c, &params);
        bundle_adjust(&mut d, &params);
        let (t, _) = max_pose_error(&c.cam_from_world, &d.cam_from_world);
        assert!(t > 1e-4, "{t} m");
    }

    /// Stereo views moved by up to half a pixel (0.4 px in disparity) and made a million times
    /// less certain than their error model: they no longer decide the orientations.
    fn weaken_views(problem: &mut BundleProblem, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for o in &mut problem.observations {
            if let Measured::Stereo {
                observed,
                information,
            } = &mut o.measured
            {
                *observed += Vector3::new(
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.5..0.5),
                    rng.random_range(-0.4..0.4),
                );
                *information *= 1e-6;
            }
        }
    }

    #[test]
    fn relative_rotation_priors_hold_the_rotations_the_views_leave_free() {
        // Views a thousand times less certain than their error model and a gyro ten thousand
        // times more: the relative rotations decide the orientations.
        let truth = scene(51, 3, 60, true);
        let mut problem = perturbed(&truth, 5, 0.02, 0.0);
        weaken_views(&mut problem, 6);
        problem.rotation_priors = (1..3)
            .map(|i| RelativeRotation {
                from: i - 1,
                to: i,
                prior: RotationPrior {
                    rotation: truth.cam_from_world[i].rotation
                        * truth.cam_from_world[i - 1].rotation.inverse(),
                    cov_rad2: Matrix3::identity() * 1e-8,
                },
            })
            .collect();
        let mut without = problem.clone();
        without.rotation_priors.clear();
        let params = BundleParams {
            max_iterations: 50,
            ..BundleParams::default()
        };
        bundle_adjust(&mut problem, &params);
        bundle_adjust(&mut without, &params);
        let (_, r_with) = max_pose_error(&problem.cam_from_world, &truth.cam_from_world);
        let (_, r_without) = max_pose_error(&without.cam_from_world, &truth.cam_from_world);
        assert!(r_with < 1e-5, "{r_with} rad");
        assert!(r_with < 0.1 * r_without, "{r_with} vs {r_without}");
    }

    #[test]
    fn gravity_direction_jacobian_equals_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for _ in 0..20 {
            let c = pose(&mut rng, 3.0);
            let prior = GravityDirection {
                pose: 0,
                up_in_world: Vector3::z(),
                up_in_cam: Vector3::new(0.1, -0.9, 0.2).normalize(),
                information: 1.0,
            };
            let j = prior.jacobian(&c);
            let h = 1e-6;
            for k in 0..3 {
                let mut d = [0.0; 6];
                d[k] = h;
                let num = (prior.residual(&stepped(&c, &d, 1.0))
                    - prior.residual(&stepped(&c, &d, -1.0)))
                    / (2.0 * h);
                assert!((num - j.column(k)).norm() <= 1e-8, "column {k}");
            }
            // The translation does not enter.
            let moved = stepped(&c, &[0.0, 0.0, 0.0, 0.3, -0.2, 0.1], 1.0);
            assert_eq!(prior.residual(&moved), prior.residual(&c));
        }
    }

    /// Each pose's tilt away from the truth (rad): the angle between its up and the truth's.
    fn max_tilt_error(a: &[Isometry3<f64>], b: &[Isometry3<f64>]) -> f64 {
        a.iter().zip(b).fold(0.0, |m, (a, b)| {
            f64::max(
                m,
                (a.rotation * Vector3::z()).angle(&(b.rotation * Vector3::z())),
            )
        })
    }

    #[test]
    fn gravity_priors_hold_the_tilt_the_views_leave_free_and_not_the_heading() {
        // Noisy views a million times less certain than their error model: the accelerometer's
        // up (exact, 1e-4 rad) decides the tilt of every free pose.
        let truth = scene(52, 3, 60, true);
        let mut problem = perturbed(&truth, 9, 0.02, 0.0);
        weaken_views(&mut problem, 10);
        problem.gravity_priors = truth
            .cam_from_world
            .iter()
            .enumerate()
            .map(|(i, c)| GravityDirection {
                pose: i,
                up_in_world: Vector3::z(),
                up_in_cam: c.rotation * Vector3::z(),
                information: 1e8,
            })
            .collect();
        let mut without = problem.clone();
        without.gravity_priors.clear();
        let params = BundleParams {
            max_iterations: 50,
            ..BundleParams::default()
        };
        let tilt0 = max_tilt_error(&problem.cam_from_world, &truth.cam_from_world);
        bundle_adjust(&mut problem, &params);
        bundle_adjust(&mut without, &params);
        let tilt_with = max_tilt_error(&problem.cam_from_world, &truth.cam_from_world);
        let tilt_without = max_tilt_error(&without.cam_from_world, &truth.cam_from_world);
        assert!(tilt0 > 1e-3, "{tilt0} rad");
        assert!(tilt_with < 1e-5, "{tilt_with} rad");
        assert!(
            tilt_with < 0.1 * tilt_without,
            "{tilt_with} vs {tilt_without}"
        );
        // A prior on a pose alone, no views: the tilt goes to the measured up, the heading stays.
        let start = Isometry3::from_parts(
            Translation3::new(0.1, 0.2, 0.3),
            UnitQuaternion::from_euler_angles(0.05, -0.03, 0.4),
        );
        let up = UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4) * Vector3::z();
        let mut alone = BundleProblem::new(vec![start], vec![false], Vec::new());
        alone.gravity_priors.push(GravityDirection {
            pose: 0,
            up_in_world: Vector3::z(),
            up_in_cam: up,
            information: 1.0,
        });
        bundle_adjust(&mut alone, &params);
        let end = alone.cam_from_world[0];
        assert!((end.rotation * Vector3::z() - up).norm() < 1e-6);
        let heading = |q: &UnitQuaternion<f64>| {
            let x = q.inverse() * Vector3::x();
            x.y.atan2(x.x)
        };
        assert!(
            (heading(&end.rotation) - heading(&start.rotation)).abs() < 0.03,
            "{} vs {}",
            heading(&end.rotation),
            heading(&start.rotation)
        );
        assert_eq!(end.translation, start.translation);
    }

    #[test]
    fn noise_and_an_outlier_lower_the_error_and_huber_bounds_the_outlier() {
        let truth = scene(21, 5, 60, false);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut problem = truth.clone();
        let f = 500.0;
        for o in &mut problem.observations {
            if let Measured::Normalized(m) = &mut o.measured {
                *m += Vector2::new(
                    rng.random_range(-1.0..1.0) / f,
                    rng.random_range(-1.0..1.0) / f,
                );
            }
        }
        // One gross mismatch.
        if let Measured::Normalized(m) = &mut problem.observations[7].measured {
            *m += Vector2::new(40.0 / f, -30.0 / f);
        }
        for (i, c) in problem.cam_from_world.iter_mut().enumerate() {
            if !truth.fixed[i] {
                *c = pose(&mut rng, 0.01) * *c;
            }
        }
        let params = BundleParams {
            focal_px: f,
            max_iterations: 30,
            ..BundleParams::default()
        };
        let report = bundle_adjust(&mut problem, &params);
        assert!(report.final_cost < report.initial_cost, "{report:?}");
        for (a, b) in problem.cam_from_world.iter().zip(&truth.cam_from_world) {
            assert!(
                (a.translation.vector - b.translation.vector).norm() < 0.01,
                "{a} vs {b}"
            );
        }
        // Plain least squares is pulled further by the outlier.
        let mut plain = problem.clone();
        plain.cam_from_world = truth.cam_from_world.clone();
        plain.points_in_world = truth.points_in_world.clone();
        let mut robust = plain.clone();
        bundle_adjust(
            &mut plain,
            &BundleParams {
                huber: None,
                ..params
            },
        );
        bundle_adjust(&mut robust, &params);
        let err = |p: &BundleProblem| -> f64 {
            p.cam_from_world
                .iter()
                .zip(&truth.cam_from_world)
                .map(|(a, b)| (a.translation.vector - b.translation.vector).norm())
                .sum()
        };
        assert!(
            err(&robust) < err(&plain),
            "{} vs {}",
            err(&robust),
            err(&plain)
        );
    }

    #[test]
    fn points_behind_a_camera_and_stereo_views_without_a_rig_take_no_part() {
        let mut problem = scene(2, 3, 10, false);
        problem.points_in_world[0].z = -5.0;
        let report = bundle_adjust(&mut problem, &BundleParams::default());
        assert_eq!(report.active, 3 * 10 - 3);
        let mut problem = scene(2, 3, 10, true);
        problem.stereo = None;
        let report = bundle_adjust(&mut problem, &BundleParams::default());
        assert_eq!(report.active, 0);
    }

    #[test]
    fn priors_naming_missing_poses_are_dropped() {
        let mut problem = scene(3, 3, 10, true);
        let prior = RotationPrior {
            rotation: UnitQuaternion::identity(),
            cov_rad2: Matrix3::identity(),
        };
        problem.rotation_priors = vec![
            RelativeRotation {
                from: 0,
                to: 7,
                prior,
            },
            RelativeRotation {
                from: 1,
                to: 1,
                prior,
            },
        ];
        problem.gravity_priors = vec![
            GravityDirection {
                pose: 9,
                up_in_world: Vector3::z(),
                up_in_cam: Vector3::z(),
                information: 1.0,
            },
            GravityDirection {
                pose: 1,
                up_in_world: Vector3::z(),
                up_in_cam: Vector3::z(),
                information: f64::NAN,
            },
        ];
        bundle_adjust(&mut problem, &BundleParams::default());
        assert!(problem.rotation_priors.is_empty());
        assert!(problem.gravity_priors.is_empty());
    }
}
