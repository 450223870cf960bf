//! Windowed bundle adjustment: camera poses and 3D points refined together on the monocular
//! reprojection error, Levenberg-Marquardt with the points eliminated by the Schur complement.
//!
//! Unknowns: for each pose not fixed, `cam_from_world = (R, t)` with the left perturbation of
//! [`crate::geometry::lm`] (`R <- Exp(w) R`, `t <- t + dt`, the 6 parameters `(w, dt)`), and for
//! each point its world position `p` (3 parameters). An observation of point `j` in camera `i`
//! is the undistorted normalised image point `m_ij` (the ray `K⁻¹ x` with `z = 1`); with
//! `q = R_i p_j + t_i` its residual is `r = f (q_xy / q_z - m_ij)`, `f` a focal length that
//! turns it into pixels so that one threshold reads in pixels. The Jacobians (checked against
//! central differences in the tests):
//! `dr/dq = f / q_z [[1, 0, -q_x / q_z], [0, 1, -q_y / q_z]]`, `dq/dw = -[R p]x`,
//! `dq/dt = I`, `dq/dp = R`.
//!
//! The cost is `sum rho(|r|²)` with `rho` the Huber loss of the residual's length at
//! [`BundleParams::huber_px`] (iteratively reweighted). Each iteration builds the normal
//! equations `[[B, E], [Eᵀ, C]]` (`C` block-diagonal, 3x3 per point), damps the diagonal
//! (`lambda diag`), solves the reduced camera system `(B - E C⁻¹ Eᵀ) x_c = -(g_c - E C⁻¹ g_p)`
//! by Cholesky and back-substitutes `x_p = C⁻¹ (-g_p - Eᵀ x_c)` per point; a step is kept when
//! the cost drops and no observed point falls behind its camera (then `lambda /= 10`), else
//! `lambda *= 10`. Observations whose point is behind (or on) the camera at the start take no
//! part. Fixed poses fix the gauge: a monocular window needs two (position, orientation and
//! scale), a stereo one, one.

use nalgebra::{DMatrix, DVector, Isometry3, Matrix3, SMatrix, Translation3, UnitQuaternion};
use nalgebra::{Vector2, Vector3};

use crate::geometry::lm::{huber_loss, huber_weight};
use crate::geometry::so3::hat;

/// Depth below which a point counts as behind its camera.
const MIN_DEPTH: f64 = 1e-6;

/// One point seen by one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleObservation {
    /// Index into [`BundleProblem::cam_from_world`].
    pub pose: usize,
    /// Index into [`BundleProblem::points_in_world`].
    pub point: usize,
    /// The undistorted normalised image point (`z = 1`).
    pub normalized: Vector2<f64>,
}

/// Poses, points and what sees what; refined in place by [`bundle_adjust`].
#[derive(Debug, Clone, PartialEq)]
pub struct BundleProblem {
    pub cam_from_world: Vec<Isometry3<f64>>,
    /// Poses that stay as they are (the gauge; same length as `cam_from_world`).
    pub fixed: Vec<bool>,
    pub points_in_world: Vec<Vector3<f64>>,
    pub observations: Vec<BundleObservation>,
}

/// Settings of [`bundle_adjust`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleParams {
    /// Focal length (px) that turns normalised residuals into pixels.
    pub focal_px: f64,
    /// Huber threshold on a residual's length (px); `None`: plain least squares.
    pub huber_px: Option<f64>,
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
            huber_px: Some(2.45),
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
    /// Root mean square of the active observations' residuals (px), before and after.
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    pub iterations: usize,
    /// Observations that took part (their point in front of the camera at the start).
    pub active: usize,
}

/// The residual of one observation (px); `None` when the point is behind the camera.
pub fn residual(
    cam_from_world: &Isometry3<f64>,
    p_in_world: &Vector3<f64>,
    normalized: &Vector2<f64>,
    focal_px: f64,
) -> Option<Vector2<f64>> {
    let q = cam_from_world.rotation * p_in_world + cam_from_world.translation.vector;
    (q.z > MIN_DEPTH).then(|| (Vector2::new(q.x / q.z, q.y / q.z) - normalized) * focal_px)
}

/// `dr / d(w, dt)` of the pose and `dr / dp` of the point at the current estimate (module docs);
/// `None` when the point is behind the camera.
pub fn jacobians(
    cam_from_world: &Isometry3<f64>,
    p_in_world: &Vector3<f64>,
    focal_px: f64,
) -> Option<(SMatrix<f64, 2, 6>, SMatrix<f64, 2, 3>)> {
    let rp = cam_from_world.rotation * p_in_world;
    let q = rp + cam_from_world.translation.vector;
    if q.z <= MIN_DEPTH {
        return None;
    }
    let iz = 1.0 / q.z;
    let dr_dq =
        SMatrix::<f64, 2, 3>::new(iz, 0.0, -q.x * iz * iz, 0.0, iz, -q.y * iz * iz) * focal_px;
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

/// The total cost and the sum of squared residuals over the active observations; `None` when
/// one of them is behind its camera.
fn cost(problem: &BundleProblem, active: &[bool], params: &BundleParams) -> Option<(f64, f64)> {
    let (mut c, mut sq) = (0.0, 0.0);
    for (o, _) in problem.observations.iter().zip(active).filter(|(_, a)| **a) {
        let r = residual(
            &problem.cam_from_world[o.pose],
            &problem.points_in_world[o.point],
            &o.normalized,
            params.focal_px,
        )?;
        let r2 = r.norm_squared();
        c += huber_loss(r2, params.huber_px);
        sq += r2;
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
        let (Some(r), Some((jc, jp))) = (
            residual(pose, p, &o.normalized, params.focal_px),
            jacobians(pose, p, params.focal_px),
        ) else {
            continue;
        };
        let w = huber_weight(r.norm_squared(), params.huber_px);
        n.c[o.point] += jp.transpose() * jp * w;
        n.g_p[o.point] += jp.transpose() * r * w;
        if let Some(s) = slot[o.pose] {
            let mut block = n.b.fixed_view_mut::<6, 6>(6 * s, 6 * s);
            block += jc.transpose() * jc * w;
            let mut g = n.g_c.fixed_rows_mut::<6>(6 * s);
            g += jc.transpose() * r * w;
            n.e.push((s, o.point, jc.transpose() * jp * w));
        }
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

/// Refine the free poses and every point of `problem` in place (module docs).
pub fn bundle_adjust(problem: &mut BundleProblem, params: &BundleParams) -> BundleReport {
    let active: Vec<bool> = problem
        .observations
        .iter()
        .map(|o| {
            o.pose < problem.cam_from_world.len()
                && o.point < problem.points_in_world.len()
                && residual(
                    &problem.cam_from_world[o.pose],
                    &problem.points_in_world[o.point],
                    &o.normalized,
                    params.focal_px,
                )
                .is_some()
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
        initial_rms_px: rms(sq0),
        final_rms_px: rms(sq0),
        iterations: 0,
        active: n_active,
    };
    if n_active == 0 {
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
                    report.final_rms_px = rms(sq);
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

    /// Cameras along x looking at points 4-6 m ahead, exact observations.
    fn scene(seed: u64, cams: usize, points: usize) -> BundleProblem {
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
        let mut observations = Vec::new();
        for (i, c) in cam_from_world.iter().enumerate() {
            for (j, p) in points_in_world.iter().enumerate() {
                let q = c * nalgebra::Point3::from(*p);
                observations.push(BundleObservation {
                    pose: i,
                    point: j,
                    normalized: Vector2::new(q.x / q.z, q.y / q.z),
                });
            }
        }
        let mut fixed = vec![false; cams];
        fixed[0] = true;
        fixed[1] = true;
        BundleProblem {
            cam_from_world,
            fixed,
            points_in_world,
            observations,
        }
    }

    #[test]
    fn jacobians_equal_central_differences() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let c = pose(&mut rng, 0.5);
            let p = Vector3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(3.0..5.0),
            );
            let m = Vector2::new(0.1, -0.05);
            let f = 500.0;
            let (jc, jp) = jacobians(&c, &p, f).expect("in front");
            let h = 1e-6;
            for k in 0..6 {
                let mut d = [0.0; 6];
                d[k] = h;
                let step = |s: f64| {
                    let w = Vector3::new(d[0], d[1], d[2]) * s;
                    let dt = Vector3::new(d[3], d[4], d[5]) * s;
                    Isometry3::from_parts(
                        Translation3::from(c.translation.vector + dt),
                        UnitQuaternion::from_scaled_axis(w) * c.rotation,
                    )
                };
                let num = (residual(&step(1.0), &p, &m, f).expect("front")
                    - residual(&step(-1.0), &p, &m, f).expect("front"))
                    / (2.0 * h);
                let col = jc.column(k);
                assert!(
                    (num - col).norm() <= 1e-6 * col.norm().max(1.0),
                    "pose column {k}: {num} vs {col}"
                );
            }
            for k in 0..3 {
                let mut d = Vector3::zeros();
                d[k] = h;
                let num = (residual(&c, &(p + d), &m, f).expect("front")
                    - residual(&c, &(p - d), &m, f).expect("front"))
                    / (2.0 * h);
                let col = jp.column(k);
                assert!(
                    (num - col).norm() <= 1e-6 * col.norm().max(1.0),
                    "point column {k}: {num} vs {col}"
                );
            }
        }
    }

    #[test]
    fn perturbed_problem_returns_to_the_truth() {
        let truth = scene(7, 6, 80);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut problem = truth.clone();
        for (i, c) in problem.cam_from_world.iter_mut().enumerate() {
            if !truth.fixed[i] {
                *c = pose(&mut rng, 0.02) * *c;
            }
        }
        for p in &mut problem.points_in_world {
            *p += Vector3::new(
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
                rng.random_range(-0.05..0.05),
            );
        }
        let params = BundleParams {
            focal_px: 500.0,
            max_iterations: 30,
            ..BundleParams::default()
        };
        let report = bundle_adjust(&mut problem, &params);
        assert!(report.initial_rms_px > 1.0, "{report:?}");
        assert!(report.final_rms_px < 1e-6, "{report:?}");
        for (a, b) in problem.cam_from_world.iter().zip(&truth.cam_from_world) {
            assert!((a.translation.vector - b.translation.vector).norm() < 1e-6);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-8);
        }
        for (a, b) in problem.points_in_world.iter().zip(&truth.points_in_world) {
            assert!((a - b).norm() < 1e-5);
        }
        // The fixed poses did not move.
        assert_eq!(problem.cam_from_world[0], truth.cam_from_world[0]);
        assert_eq!(problem.cam_from_world[1], truth.cam_from_world[1]);
    }

    #[test]
    fn noise_and_an_outlier_lower_the_error_and_huber_bounds_the_outlier() {
        let truth = scene(21, 5, 60);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut problem = truth.clone();
        let f = 500.0;
        for o in &mut problem.observations {
            o.normalized += Vector2::new(
                rng.random_range(-1.0..1.0) / f,
                rng.random_range(-1.0..1.0) / f,
            );
        }
        // One gross mismatch.
        problem.observations[7].normalized += Vector2::new(40.0 / f, -30.0 / f);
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
                huber_px: None,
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
    fn points_behind_a_camera_take_no_part() {
        let mut problem = scene(2, 3, 10);
        problem.points_in_world[0].z = -5.0;
        let report = bundle_adjust(&mut problem, &BundleParams::default());
        assert_eq!(report.active, 3 * 10 - 3);
    }
}
