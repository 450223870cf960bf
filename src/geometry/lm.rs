//! Levenberg-Marquardt refinement of a rigid transform `b_from_a` over 6 parameters (a
//! Rodrigues rotation increment and a translation) on measurements with 3-vector residuals
//! ([`Measurement`]), minimising `sum rho(r_iᵀ S_i⁻¹ r_i)` with `rho` the identity or, with
//! [`LmParams::huber`], the Huber loss of the Mahalanobis distance (iteratively reweighted). Two
//! kinds of measurement:
//!
//! - [`PointPair`]: the covariance-weighted 3D error `r = b - (R a + t)`,
//!   `S = Σ_b + R Σ_a Rᵀ` (the weighted least squares AQUASENSOR planned; Matthies and
//!   Shafer's error model).
//! - [`StereoObservation`]: the reprojection error in the current rectified images,
//!   `r = (x, y, d)_b - π(R a + t)` with `π` the stereo projection, and
//!   `S = Σ_obs + J_π R Σ_a Rᵀ J_πᵀ`. The current frame's error stays in the image, where it is
//!   small and nearly Gaussian, instead of the depth-elongated 3D error of a far point.
//!
//! Each iteration linearises at the current `(R, t)` with a left perturbation
//! `R <- Exp(w) R`, `t <- t + dt` (for the 3D error `dr/dw = [R a]x`, `dr/dt = -I`; for the
//! reprojection `dr/dw = J_π [R a]x`, `dr/dt = -J_π`; all checked against central differences in
//! the tests), solves `(JᵀWJ + lambda diag(JᵀWJ)) x = -JᵀWr`, and accepts the step if the cost
//! drops (then `lambda /= 10`), else `lambda *= 10`. The covariance weights are recomputed at
//! each accepted pose. Non-convergence is an outcome, not an error: the report says how it
//! ended.
//!
//! An optional rotation prior (the gyro's relative rotation `R_p` with the covariance `Σ_p` of a
//! right perturbation, `R = R_p Exp(e)`) adds `r_pᵀ Σ_p⁻¹ r_p` with `r_p = Log(R_pᵀ R)`; under the
//! left perturbation `R_pᵀ Exp(w) R = R_pᵀ R Exp(Rᵀ w)`, so `dr_p/dw = Jr⁻¹(r_p) Rᵀ` and
//! `dr_p/dt = 0` (also checked against central differences).
//!
//! [`disparity_offset_step`] extends the reprojection to a seventh unknown, an offset added to
//! every disparity, and returns its Gauss-Newton step with the motion marginalised
//! (see [`crate::stereo::offset`]).

use nalgebra::{
    Isometry3, Matrix3, Matrix6, SMatrix, Translation3, UnitQuaternion, Vector3, Vector6,
};

use super::so3::{hat, log, right_jacobian_inv};

/// A prior on the rotation of `b_from_a`: `R = rotation Exp(e)`, `e ~ N(0, cov_rad2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RotationPrior {
    pub rotation: UnitQuaternion<f64>,
    pub cov_rad2: Matrix3<f64>,
}

impl RotationPrior {
    /// The residual `Log(R_pᵀ R)` at `pose`.
    pub fn residual(&self, pose: &Isometry3<f64>) -> Vector3<f64> {
        log(&(self.rotation.inverse() * pose.rotation))
    }

    /// `d residual / d (w, dt)` under the left perturbation.
    pub fn jacobian(&self, pose: &Isometry3<f64>) -> SMatrix<f64, 3, 6> {
        let r = self.residual(pose);
        let rt = pose.rotation.inverse().to_rotation_matrix().into_inner();
        let mut j = SMatrix::<f64, 3, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(right_jacobian_inv(&r) * rt));
        j
    }

    pub(crate) fn information(&self) -> Matrix3<f64> {
        self.cov_rad2.try_inverse().unwrap_or_else(Matrix3::zeros)
    }

    fn cost(&self, pose: &Isometry3<f64>) -> f64 {
        let r = self.residual(pose);
        (r.transpose() * self.information() * r)[(0, 0)]
    }
}

/// A 3D-3D correspondence with the covariances of both points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointPair {
    pub p_in_a: Vector3<f64>,
    pub cov_a: Matrix3<f64>,
    pub p_in_b: Vector3<f64>,
    pub cov_b: Matrix3<f64>,
}

/// How a solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Termination {
    /// The step or the relative cost decrease fell below the tolerance.
    Converged,
    MaxIterations,
    /// No step lowered the cost even with the largest damping.
    NoProgress,
    /// Nothing to solve (no correspondence).
    Empty,
}

/// The outcome of a solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmReport {
    pub b_from_a: Isometry3<f64>,
    pub initial_cost: f64,
    pub final_cost: f64,
    pub iterations: usize,
    pub termination: Termination,
}

/// Solver settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LmParams {
    pub max_iterations: usize,
    pub initial_lambda: f64,
    /// Converged when the step is below this (radians and metres alike).
    pub step_tolerance: f64,
    pub relative_cost_tolerance: f64,
    /// Huber threshold on each measurement's Mahalanobis distance (`None`: plain least
    /// squares).
    pub huber: Option<f64>,
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            initial_lambda: 1e-3,
            step_tolerance: 1e-10,
            relative_cost_tolerance: 1e-12,
            huber: None,
        }
    }
}

/// One measurement of the solve: a 3-vector residual with its Jacobian under the left
/// perturbation and its covariance, all at a pose.
pub trait Measurement {
    /// The residual at `pose`; `None` where the model is undefined there (a point behind the
    /// camera), which makes the cost infinite so that no step goes there.
    fn residual_at(&self, pose: &Isometry3<f64>) -> Option<Vector3<f64>>;
    /// `d residual / d (w, dt)` at `pose`.
    fn jacobian_at(&self, pose: &Isometry3<f64>) -> SMatrix<f64, 3, 6>;
    /// The residual's covariance at `pose`.
    fn covariance_at(&self, pose: &Isometry3<f64>) -> Matrix3<f64>;
}

/// Residual `b - (R a + t)` of one pair.
#[inline]
pub fn residual(pose: &Isometry3<f64>, pair: &PointPair) -> Vector3<f64> {
    pair.p_in_b - (pose.rotation * pair.p_in_a + pose.translation.vector)
}

/// `d residual / d (w, dt)` at the current pose under the left perturbation.
#[inline]
pub fn jacobian(pose: &Isometry3<f64>, pair: &PointPair) -> SMatrix<f64, 3, 6> {
    let ra = pose.rotation * pair.p_in_a;
    let mut j = SMatrix::<f64, 3, 6>::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(&hat(&ra));
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-Matrix3::identity()));
    j
}

impl Measurement for PointPair {
    fn residual_at(&self, pose: &Isometry3<f64>) -> Option<Vector3<f64>> {
        Some(residual(pose, self))
    }

    fn jacobian_at(&self, pose: &Isometry3<f64>) -> SMatrix<f64, 3, 6> {
        jacobian(pose, self)
    }

    /// `S = Σ_b + R Σ_a Rᵀ`.
    fn covariance_at(&self, pose: &Isometry3<f64>) -> Matrix3<f64> {
        let r = pose.rotation.to_rotation_matrix();
        self.cov_b + r.matrix() * self.cov_a * r.matrix().transpose()
    }
}

/// The projection of a rectified stereo rig: a point `q` in the reference camera is seen at
/// `(f q_x / q_z + c_x, f q_y / q_z + c_y)` with the disparity `f b / q_z`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoProjection {
    pub focal_px: f64,
    pub cx: f64,
    pub cy: f64,
    pub baseline_m: f64,
}

/// Points nearer than this in front of the camera have no projection (m).
const MIN_DEPTH_M: f64 = 1e-6;

impl StereoProjection {
    /// `(x, y, d)` of `q`, `None` behind (or at) the camera.
    pub fn project(&self, q: &Vector3<f64>) -> Option<Vector3<f64>> {
        (q.z > MIN_DEPTH_M).then(|| {
            let f = self.focal_px;
            Vector3::new(
                f * q.x / q.z + self.cx,
                f * q.y / q.z + self.cy,
                f * self.baseline_m / q.z,
            )
        })
    }

    /// `d (x, y, d) / d q`.
    pub fn jacobian(&self, q: &Vector3<f64>) -> Matrix3<f64> {
        let f = self.focal_px;
        let iz = 1.0 / q.z;
        Matrix3::new(
            f * iz,
            0.0,
            -f * q.x * iz * iz,
            0.0,
            f * iz,
            -f * q.y * iz * iz,
            0.0,
            0.0,
            -f * self.baseline_m * iz * iz,
        )
    }
}

/// A keyframe point (with its covariance) and where the current frame sees it: the pixel and
/// the disparity, with their covariance. The residual is the reprojection error in the
/// rectified images, `observed - π(R a + t)`, whose covariance
/// `Σ_obs + J_π R Σ_a Rᵀ J_πᵀ` carries the keyframe point's own (depth-elongated) error into
/// the image, where the current measurement's error is small and nearly Gaussian (unlike the
/// 3D error of a far point, whose depth is `1/d` of a noisy disparity).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoObservation {
    pub p_in_a: Vector3<f64>,
    pub cov_a: Matrix3<f64>,
    /// `(x, y, d)` in the current rectified reference image.
    pub observed: Vector3<f64>,
    pub cov_observed: Matrix3<f64>,
    pub camera: StereoProjection,
}

impl Measurement for StereoObservation {
    fn residual_at(&self, pose: &Isometry3<f64>) -> Option<Vector3<f64>> {
        let q = pose.rotation * self.p_in_a + pose.translation.vector;
        Some(self.observed - self.camera.project(&q)?)
    }

    /// With `q = Exp(w) R a + t + dt`: `dq/dw = -[R a]x`, `dq/dt = I`, and the residual is
    /// `observed - π(q)`.
    fn jacobian_at(&self, pose: &Isometry3<f64>) -> SMatrix<f64, 3, 6> {
        let ra = pose.rotation * self.p_in_a;
        let jp = self.camera.jacobian(&(ra + pose.translation.vector));
        let mut j = SMatrix::<f64, 3, 6>::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(jp * hat(&ra)));
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-jp));
        j
    }

    fn covariance_at(&self, pose: &Isometry3<f64>) -> Matrix3<f64> {
        let r = pose.rotation.to_rotation_matrix();
        let q = r * self.p_in_a + pose.translation.vector;
        let jr = self.camera.jacobian(&q) * r.matrix();
        self.cov_observed + jr * self.cov_a * jr.transpose()
    }
}

impl StereoObservation {
    /// `d residual / d δ` for an offset `δ` added to every disparity, the keyframe's (its point
    /// is triangulated from `d_a + δ`) and the current one (`observed` holds `d_b + δ`): the
    /// observation gives `e_z`, and since `X_a = b (x - c_x, y - c_y, f) / d_a`,
    /// `d X_a / d δ = -X_a / d_a` with `d_a = f b / Z_a`, which the projection carries in with
    /// the opposite sign: `e_z + J_π R X_a Z_a / (f b)`. A principal-point error between the
    /// cameras is such an offset.
    pub fn offset_jacobian(&self, pose: &Isometry3<f64>) -> Vector3<f64> {
        let ra = pose.rotation * self.p_in_a;
        let jp = self.camera.jacobian(&(ra + pose.translation.vector));
        let fb = self.camera.focal_px * self.camera.baseline_m;
        Vector3::z() + jp * ra * (self.p_in_a.z / fb)
    }
}

/// What one solved frame says of the disparity offset: the Gauss-Newton step from the offset
/// the observations were built with, and its information (the Schur complement of the offset
/// in the joint normal equations of motion and offset, so the motion's freedom to absorb it is
/// accounted for: a scene at one depth, where an offset is a mere change of scale, gives little).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetMeasurement {
    pub step_px: f64,
    /// `1 / σ²` of the step (px⁻²).
    pub information: f64,
}

/// The disparity offset's measurement at `pose` (the motion refined on `observations`);
/// `None` when the normal equations are degenerate.
pub fn disparity_offset_step(
    pose: &Isometry3<f64>,
    observations: &[StereoObservation],
) -> Option<OffsetMeasurement> {
    let mut h = SMatrix::<f64, 7, 7>::zeros();
    let mut g = SMatrix::<f64, 7, 1>::zeros();
    for (o, w) in observations.iter().zip(weights(pose, observations)) {
        let Some(r) = o.residual_at(pose) else {
            continue;
        };
        let mut j = SMatrix::<f64, 3, 7>::zeros();
        j.fixed_view_mut::<3, 6>(0, 0)
            .copy_from(&o.jacobian_at(pose));
        j.set_column(6, &o.offset_jacobian(pose));
        h += j.transpose() * w * j;
        g += j.transpose() * w * r;
    }
    let hxx: Matrix6<f64> = h.fixed_view::<6, 6>(0, 0).into_owned();
    let hxd: Vector6<f64> = h.fixed_view::<6, 1>(0, 6).into_owned();
    let gx: Vector6<f64> = g.fixed_view::<6, 1>(0, 0).into_owned();
    let ch = hxx.cholesky()?;
    let (a, b) = (ch.solve(&hxd), ch.solve(&gx));
    let information = h[(6, 6)] - hxd.dot(&a);
    let reduced = g[6] - hxd.dot(&b);
    let step_px = -reduced / information;
    (information > 0.0 && step_px.is_finite()).then_some(OffsetMeasurement {
        step_px,
        information,
    })
}

fn weights<M: Measurement>(pose: &Isometry3<f64>, ms: &[M]) -> Vec<Matrix3<f64>> {
    ms.iter()
        .map(|m| {
            m.covariance_at(pose)
                .try_inverse()
                .unwrap_or_else(Matrix3::zeros)
        })
        .collect()
}

/// The Huber loss of a squared distance `s` (a Mahalanobis distance here, a reprojection error
/// in [`super::pnp`] and the bundle adjustment).
pub(crate) fn huber_loss(s: f64, k: Option<f64>) -> f64 {
    match k {
        Some(k) if s > k * k => 2.0 * k * s.sqrt() - k * k,
        _ => s,
    }
}

/// Its derivative: the weight of the measurement in the normal equations.
pub(crate) fn huber_weight(s: f64, k: Option<f64>) -> f64 {
    match k {
        Some(k) if s > k * k => k / s.sqrt(),
        _ => 1.0,
    }
}

fn cost<M: Measurement>(
    pose: &Isometry3<f64>,
    ms: &[M],
    w: &[Matrix3<f64>],
    huber: Option<f64>,
) -> f64 {
    ms.iter()
        .zip(w)
        .map(|(m, w)| {
            m.residual_at(pose).map_or(f64::INFINITY, |r| {
                huber_loss((r.transpose() * w * r)[(0, 0)], huber)
            })
        })
        .sum()
}

/// Refine `initial` on `pairs`.
pub fn refine(initial: &Isometry3<f64>, pairs: &[PointPair], params: &LmParams) -> LmReport {
    refine_with_prior(initial, pairs, None, params)
}

/// Refine `initial` on `measurements` (3D pairs or stereo reprojections) and, when given, a
/// prior on the rotation.
pub fn refine_with_prior<M: Measurement>(
    initial: &Isometry3<f64>,
    measurements: &[M],
    prior: Option<&RotationPrior>,
    params: &LmParams,
) -> LmReport {
    let cost = |pose: &Isometry3<f64>, measurements: &[M], w: &[Matrix3<f64>]| {
        cost(pose, measurements, w, params.huber) + prior.map_or(0.0, |p| p.cost(pose))
    };
    let mut w = weights(initial, measurements);
    let mut pose = *initial;
    let c0 = cost(&pose, measurements, &w);
    if measurements.is_empty() {
        return LmReport {
            b_from_a: pose,
            initial_cost: 0.0,
            final_cost: 0.0,
            iterations: 0,
            termination: Termination::Empty,
        };
    }
    let mut c = c0;
    let mut lambda = params.initial_lambda;
    for it in 0..params.max_iterations {
        let mut h = Matrix6::zeros();
        let mut g = Vector6::zeros();
        for (p, wi) in measurements.iter().zip(&w) {
            // A measurement undefined here (only possible at the start) adds nothing.
            let Some(r) = p.residual_at(&pose) else {
                continue;
            };
            let j = p.jacobian_at(&pose);
            let k = huber_weight((r.transpose() * wi * r)[(0, 0)], params.huber);
            h += j.transpose() * wi * j * k;
            g += j.transpose() * wi * r * k;
        }
        if let Some(p) = prior {
            let (j, r, wi) = (p.jacobian(&pose), p.residual(&pose), p.information());
            h += j.transpose() * wi * j;
            g += j.transpose() * wi * r;
        }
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
            let dw = Vector3::new(step[0], step[1], step[2]);
            let dt = Vector3::new(step[3], step[4], step[5]);
            let candidate = Isometry3::from_parts(
                Translation3::from(pose.translation.vector + dt),
                UnitQuaternion::from_scaled_axis(dw) * pose.rotation,
            );
            let cc = cost(&candidate, measurements, &w);
            if cc < c {
                let rel = (c - cc) / c.max(1e-300);
                pose = candidate;
                // The weights follow the rotation (S = Σ_b + R Σ_a Rᵀ).
                w = weights(&pose, measurements);
                c = cost(&pose, measurements, &w);
                lambda = (lambda / 10.0).max(1e-12);
                improved = true;
                if step.norm() < params.step_tolerance || rel < params.relative_cost_tolerance {
                    return LmReport {
                        b_from_a: pose,
                        initial_cost: c0,
                        final_cost: c,
                        iterations: it + 1,
                        termination: Termination::Converged,
                    };
                }
                break;
            }
            if step.norm() < params.step_tolerance {
                return LmReport {
                    b_from_a: pose,
                    initial_cost: c0,
                    final_cost: c,
                    iterations: it + 1,
                    termination: Termination::Converged,
                };
            }
            lambda *= 10.0;
        }
        if !improved {
            return LmReport {
                b_from_a: pose,
                initial_cost: c0,
                final_cost: c,
                iterations: it + 1,
                termination: Termination::NoProgress,
            };
        }
    }
    LmReport {
        b_from_a: pose,
        initial_cost: c0,
        final_cost: c,
        iterations: params.max_iterations,
        termination: Termination::MaxIterations,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    fn pair(
        p: Vector3<f64>,
        truth: &Isometry3<f64>,
        sigma: Vector3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> PointPair {
        let cov = Matrix3::from_diagonal(&sigma.component_mul(&sigma));
        let n = |rng: &mut ChaCha8Rng| {
            Vector3::new(
                StandardNormal.sample(rng),
                StandardNormal.sample(rng),
                StandardNormal.sample(rng),
            )
            .component_mul(&sigma)
        };
        PointPair {
            p_in_a: p + n(rng),
            cov_a: cov,
            p_in_b: (truth * nalgebra::Point3::from(p)).coords + n(rng),
            cov_b: cov,
        }
    }

    /// `pose` moved by `(w, dt)` under the solver's left perturbation.
    fn left_perturbed(pose: &Isometry3<f64>, d: &Vector6<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(pose.translation.vector + Vector3::new(d[3], d[4], d[5])),
            UnitQuaternion::from_scaled_axis(Vector3::new(d[0], d[1], d[2])) * pose.rotation,
        )
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let pose = Isometry3::new(Vector3::new(0.2, -0.1, 0.3), Vector3::new(0.4, -0.2, 0.9));
        let p = PointPair {
            p_in_a: Vector3::new(0.3, -0.5, 1.7),
            cov_a: Matrix3::identity(),
            p_in_b: Vector3::new(0.1, 0.2, 1.5),
            cov_b: Matrix3::identity(),
        };
        let j = jacobian(&pose, &p);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let moved = |s: f64| left_perturbed(&pose, &(d * s));
            let fd = (residual(&moved(1.0), &p) - residual(&moved(-1.0), &p)) / (2.0 * h);
            assert!(
                (fd - j.column(k)).norm() < 1e-8,
                "column {k}: {fd} vs {}",
                j.column(k)
            );
        }
    }

    #[test]
    fn refines_a_perturbed_pose_to_the_weighted_optimum() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let truth = Isometry3::new(
            Vector3::new(0.05, 0.02, -0.01),
            Vector3::new(0.01, -0.02, 0.03),
        );
        // Depth noise grows with range, as stereo's does: anisotropic covariances.
        let pairs: Vec<PointPair> = (0..200)
            .map(|_| {
                let p = Vector3::new(
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.6..0.6),
                    rng.random_range(1.1..1.8),
                );
                pair(
                    p,
                    &truth,
                    Vector3::new(0.0005, 0.0005, 0.004 * p.z * p.z),
                    &mut rng,
                )
            })
            .collect();
        let start = Isometry3::new(
            Vector3::new(0.08, -0.01, 0.02),
            Vector3::new(0.03, -0.05, 0.01),
        );
        let rep = refine(&start, &pairs, &LmParams::default());
        assert_eq!(rep.termination, Termination::Converged);
        assert!(rep.final_cost < rep.initial_cost);
        // Chi-square: about 3 per pair at the optimum.
        assert!(
            (rep.final_cost / 200.0 - 3.0).abs() < 0.6,
            "cost per pair {}",
            rep.final_cost / 200.0
        );
        // The optimum is at least as good as the truth, and the truth is within the noise.
        let w = weights(&rep.b_from_a, &pairs);
        assert!(rep.final_cost <= cost(&truth, &pairs, &w, None) + 1e-9);
        let (dt, dr) = (
            (rep.b_from_a.translation.vector - truth.translation.vector).norm(),
            rep.b_from_a.rotation.angle_to(&truth.rotation),
        );
        assert!(
            dt < 4e-3 && dr < 3e-3,
            "translation error {dt} m, rotation error {dr} rad"
        );
        // Starting at the optimum it stays there.
        let again = refine(&rep.b_from_a, &pairs, &LmParams::default());
        assert!(
            (again.b_from_a.translation.vector - rep.b_from_a.translation.vector).norm() < 1e-6
        );
        let empty = refine(&start, &[], &LmParams::default());
        assert_eq!(empty.termination, Termination::Empty);
    }

    #[test]
    fn prior_jacobian_matches_central_differences() {
        let pose = Isometry3::new(Vector3::new(0.2, -0.1, 0.3), Vector3::new(0.4, -0.2, 0.9));
        let prior = RotationPrior {
            rotation: UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -0.3, 0.8)),
            cov_rad2: Matrix3::identity(),
        };
        let j = prior.jacobian(&pose);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let moved = |s: f64| left_perturbed(&pose, &(d * s));
            let fd = (prior.residual(&moved(1.0)) - prior.residual(&moved(-1.0))) / (2.0 * h);
            assert!(
                (fd - j.column(k)).norm() < 1e-8,
                "column {k}: {fd} vs {}",
                j.column(k)
            );
        }
    }

    #[test]
    fn a_tight_prior_pulls_the_rotation_and_a_loose_one_does_not() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let truth = Isometry3::new(
            Vector3::new(0.05, 0.02, -0.01),
            Vector3::new(0.01, -0.02, 0.03),
        );
        let pairs: Vec<PointPair> = (0..50)
            .map(|_| {
                let p = Vector3::new(
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.6..0.6),
                    rng.random_range(1.1..1.8),
                );
                pair(p, &truth, Vector3::new(0.001, 0.001, 0.01), &mut rng)
            })
            .collect();
        let free = refine(&truth, &pairs, &LmParams::default());
        let target =
            truth.rotation * UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.01));
        let tight = RotationPrior {
            rotation: target,
            cov_rad2: Matrix3::identity() * 1e-12,
        };
        let loose = RotationPrior {
            rotation: target,
            cov_rad2: Matrix3::identity() * 1e2,
        };
        let with_tight = refine_with_prior(&truth, &pairs, Some(&tight), &LmParams::default());
        let with_loose = refine_with_prior(&truth, &pairs, Some(&loose), &LmParams::default());
        assert!(with_tight.b_from_a.rotation.angle_to(&target) < 1e-5);
        assert!(
            with_loose
                .b_from_a
                .rotation
                .angle_to(&free.b_from_a.rotation)
                < 1e-5
        );
    }

    const CAMERA: StereoProjection = StereoProjection {
        focal_px: 700.0,
        cx: 320.0,
        cy: 240.0,
        baseline_m: 0.12,
    };

    /// The observation of pixel `(xa, ya)` at disparity `da + offset` in the keyframe, seen at
    /// `(xb, yb, db + offset)` now.
    /// [`CAMERA`] as the stereo module's geometry, which triangulates.
    const GEOMETRY: crate::stereo::points::RectifiedGeometry =
        crate::stereo::points::RectifiedGeometry {
            focal_px: CAMERA.focal_px,
            cx: CAMERA.cx,
            cy: CAMERA.cy,
            baseline_m: CAMERA.baseline_m,
        };

    fn observation(a: Vector3<f64>, b: Vector3<f64>, offset: f64) -> StereoObservation {
        StereoObservation {
            p_in_a: GEOMETRY
                .point(a.x, a.y, a.z + offset)
                .expect("positive disparity"),
            cov_a: Matrix3::from_diagonal(&Vector3::new(1e-6, 2e-6, 1e-4)),
            observed: Vector3::new(b.x, b.y, b.z + offset),
            cov_observed: Matrix3::from_diagonal(&Vector3::new(0.09, 0.09, 0.0625)),
            camera: CAMERA,
        }
    }

    #[test]
    fn reprojection_and_offset_jacobians_match_central_differences() {
        let pose = Isometry3::new(
            Vector3::new(0.05, -0.02, 0.1),
            Vector3::new(0.04, -0.02, 0.09),
        );
        let (a, b) = (
            Vector3::new(410.3, 180.7, 35.2),
            Vector3::new(402.9, 188.1, 36.4),
        );
        let o = observation(a, b, 0.0);
        let j = o.jacobian_at(&pose);
        let h = 1e-6;
        for k in 0..6 {
            let mut d = Vector6::zeros();
            d[k] = h;
            let moved = |s: f64| left_perturbed(&pose, &(d * s));
            let fd = (o.residual_at(&moved(1.0)).unwrap() - o.residual_at(&moved(-1.0)).unwrap())
                / (2.0 * h);
            assert!(
                (fd - j.column(k)).norm() < 1e-5 * (1.0 + fd.norm()),
                "column {k}: {fd} vs {}",
                j.column(k)
            );
        }
        let fd = (observation(a, b, h).residual_at(&pose).unwrap()
            - observation(a, b, -h).residual_at(&pose).unwrap())
            / (2.0 * h);
        let jd = o.offset_jacobian(&pose);
        assert!((fd - jd).norm() < 1e-5 * (1.0 + fd.norm()), "{fd} vs {jd}");
        // Behind the camera there is no residual.
        let behind = Isometry3::translation(0.0, 0.0, -10.0);
        assert!(o.residual_at(&behind).is_none());
    }

    /// A scene seen from two poses through a rig whose disparities all read `offset` too low,
    /// with seeded pixel noise: depths from `depths`.
    fn stereo_scene(
        truth: &Isometry3<f64>,
        depths: std::ops::Range<f64>,
        offset: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<(Vector3<f64>, Vector3<f64>)> {
        let c = CAMERA;
        let mut out = Vec::new();
        while out.len() < 300 {
            let z = rng.random_range(depths.clone());
            let p = Vector3::new(
                rng.random_range(-0.4..0.4) * z,
                rng.random_range(-0.3..0.3) * z,
                z,
            );
            let q = truth * nalgebra::Point3::from(p);
            let (Some(a), Some(b)) = (c.project(&p), c.project(&q.coords)) else {
                continue;
            };
            let n = |rng: &mut ChaCha8Rng, s: f64| {
                let v: f64 = StandardNormal.sample(rng);
                v * s
            };
            let noisy = |v: Vector3<f64>, rng: &mut ChaCha8Rng| {
                Vector3::new(
                    v.x + n(rng, 0.2),
                    v.y + n(rng, 0.2),
                    v.z - offset + n(rng, 0.1),
                )
            };
            out.push((noisy(a, rng), noisy(b, rng)));
        }
        out
    }

    fn observations_at(
        scene: &[(Vector3<f64>, Vector3<f64>)],
        offset: f64,
    ) -> Vec<StereoObservation> {
        let model = crate::stereo::points::ErrorModel {
            sigma_px: 0.2,
            sigma_d_px: 0.1,
        };
        scene
            .iter()
            .filter(|(a, _)| a.z + offset > 0.5)
            .map(|&(a, b)| {
                // The keyframe point with its covariance from its pixel and disparity noise.
                let p = GEOMETRY
                    .stereo_point(a.x, a.y, a.z + offset, &model, None)
                    .expect("positive disparity");
                StereoObservation {
                    p_in_a: p.p_in_rect,
                    cov_a: p.cov_in_rect,
                    observed: Vector3::new(b.x, b.y, b.z + offset),
                    cov_observed: Matrix3::from_diagonal(&Vector3::new(0.04, 0.04, 0.01)),
                    camera: CAMERA,
                }
            })
            .collect()
    }

    #[test]
    fn reprojection_refinement_recovers_the_motion() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let truth = Isometry3::new(
            Vector3::new(0.03, -0.01, -0.3),
            Vector3::new(0.01, 0.02, -0.01),
        );
        let scene = stereo_scene(&truth, 1.5..12.0, 0.0, &mut rng);
        let obs = observations_at(&scene, 0.0);
        let start = Isometry3::new(Vector3::new(0.0, 0.0, -0.25), Vector3::zeros());
        let rep = refine_with_prior(&start, &obs, None, &LmParams::default());
        assert_eq!(rep.termination, Termination::Converged);
        let dt = (rep.b_from_a.translation.vector - truth.translation.vector).norm();
        let dr = rep.b_from_a.rotation.angle_to(&truth.rotation);
        assert!(
            dt < 5e-3 && dr < 1e-3,
            "translation error {dt} m, rotation error {dr} rad"
        );
        // Chi-square: about 3 per observation.
        let per = rep.final_cost / obs.len() as f64;
        assert!((per - 3.0).abs() < 0.8, "cost per observation {per}");
    }

    #[test]
    fn a_disparity_offset_is_recovered_where_depths_vary_and_unobservable_where_they_do_not() {
        let truth = Isometry3::new(
            Vector3::new(0.02, -0.01, -0.4),
            Vector3::new(0.01, 0.03, 0.0),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let scene = stereo_scene(&truth, 1.5..15.0, 0.8, &mut rng);
        // Gauss-Newton on the offset, each round at the motion refined with the current one.
        let (mut offset, mut information) = (0.0, 0.0);
        for _ in 0..4 {
            let obs = observations_at(&scene, offset);
            let rep = refine_with_prior(&truth, &obs, None, &LmParams::default());
            let m = disparity_offset_step(&rep.b_from_a, &obs).expect("observable");
            offset += m.step_px;
            information = m.information;
        }
        assert!((offset - 0.8).abs() < 0.05, "offset {offset}");
        assert!(
            information.powf(-0.5) < 0.05,
            "sigma {}",
            information.powf(-0.5)
        );
        // With the offset wrong, the motion is wrong too: the reason to estimate it.
        let biased = refine_with_prior(
            &truth,
            &observations_at(&scene, 0.0),
            None,
            &LmParams::default(),
        );
        let fixed = refine_with_prior(
            &truth,
            &observations_at(&scene, offset),
            None,
            &LmParams::default(),
        );
        let err = |r: &LmReport| (r.b_from_a.translation.vector - truth.translation.vector).norm();
        assert!(
            err(&fixed) < err(&biased) / 3.0,
            "{} vs {}",
            err(&fixed),
            err(&biased)
        );

        // All points at one depth and a sideways motion: the offset only rescales the scene
        // and the motion, and the measurement says so by its low information.
        let sideways = Isometry3::new(Vector3::new(0.3, 0.0, 0.0), Vector3::zeros());
        let flat = stereo_scene(&sideways, 3.0..3.001, 0.8, &mut rng);
        let obs = observations_at(&flat, 0.0);
        let rep = refine_with_prior(&sideways, &obs, None, &LmParams::default());
        let m = disparity_offset_step(&rep.b_from_a, &obs).expect("solvable");
        assert!(
            m.information < information / 100.0,
            "flat {} vs varied {information}",
            m.information
        );
    }

    #[test]
    fn the_huber_loss_bounds_the_pull_of_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let truth = Isometry3::new(
            Vector3::new(0.03, -0.01, -0.3),
            Vector3::new(0.01, 0.02, -0.01),
        );
        let scene = stereo_scene(&truth, 1.5..12.0, 0.0, &mut rng);
        let mut obs = observations_at(&scene, 0.0);
        // One in ten observations off by 5 px (a track that slipped), all the same way.
        for o in obs.iter_mut().step_by(10) {
            o.observed.x += 5.0;
        }
        let err = |huber| {
            let params = LmParams {
                huber,
                ..LmParams::default()
            };
            let rep = refine_with_prior(&truth, &obs, None, &params);
            assert_ne!(rep.termination, Termination::NoProgress);
            (rep.b_from_a.translation.vector - truth.translation.vector).norm()
        };
        let (plain, robust) = (err(None), err(Some(2.0)));
        assert!(
            robust < plain / 2.0,
            "Huber {robust} m, least squares {plain} m"
        );
        // Below the threshold the loss is the square: inliers alone give the same optimum.
        assert_eq!(huber_loss(3.0, Some(2.0)), 3.0);
        assert_eq!(huber_weight(3.0, Some(2.0)), 1.0);
        assert!((huber_loss(16.0, Some(2.0)) - 12.0).abs() < 1e-12);
        assert!((huber_weight(16.0, Some(2.0)) - 0.5).abs() < 1e-12);
    }
}
