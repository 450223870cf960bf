//! Levenberg-Marquardt refinement of a rigid transform `b_from_a` over 6 parameters (a
//! Rodrigues rotation increment and a translation), minimising the covariance-weighted 3D error
//! `sum r_iᵀ S_i⁻¹ r_i` with `r_i = b_i - (R a_i + t)` and `S_i = Σ_b,i + R Σ_a,i Rᵀ` (the
//! weighted least squares AQUASENSOR planned; Matthies and Shafer's error model).
//!
//! Each iteration linearises at the current `(R, t)` with a left perturbation
//! `R <- Exp(w) R`, `t <- t + dt`: `dr/dw = [R a]x`, `dr/dt = -I` (checked against central
//! differences in the tests), solves `(JᵀWJ + lambda diag(JᵀWJ)) x = -JᵀWr`, and accepts the
//! step if the cost drops (then `lambda /= 10`), else `lambda *= 10`. The covariance weights
//! are recomputed at each accepted rotation. Non-convergence is an outcome, not an error: the report
//! says how it ended.
//!
//! An optional rotation prior (the gyro's relative rotation `R_p` with the covariance `Σ_p` of a
//! right perturbation, `R = R_p Exp(e)`) adds `r_pᵀ Σ_p⁻¹ r_p` with `r_p = Log(R_pᵀ R)`; under the
//! left perturbation `R_pᵀ Exp(w) R = R_pᵀ R Exp(Rᵀ w)`, so `dr_p/dw = Jr⁻¹(r_p) Rᵀ` and
//! `dr_p/dt = 0` (also checked against central differences).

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

    fn information(&self) -> Matrix3<f64> {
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
}

impl Default for LmParams {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            initial_lambda: 1e-3,
            step_tolerance: 1e-10,
            relative_cost_tolerance: 1e-12,
        }
    }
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

fn weights(pose: &Isometry3<f64>, pairs: &[PointPair]) -> Vec<Matrix3<f64>> {
    let r = pose.rotation.to_rotation_matrix();
    pairs
        .iter()
        .map(|p| {
            let s = p.cov_b + r.matrix() * p.cov_a * r.matrix().transpose();
            s.try_inverse().unwrap_or_else(Matrix3::zeros)
        })
        .collect()
}

fn cost(pose: &Isometry3<f64>, pairs: &[PointPair], w: &[Matrix3<f64>]) -> f64 {
    pairs
        .iter()
        .zip(w)
        .map(|(p, w)| {
            let r = residual(pose, p);
            (r.transpose() * w * r)[(0, 0)]
        })
        .sum()
}

/// Refine `initial` on `pairs`.
pub fn refine(initial: &Isometry3<f64>, pairs: &[PointPair], params: &LmParams) -> LmReport {
    refine_with_prior(initial, pairs, None, params)
}

/// Refine `initial` on `pairs` and, when given, a prior on the rotation.
pub fn refine_with_prior(
    initial: &Isometry3<f64>,
    pairs: &[PointPair],
    prior: Option<&RotationPrior>,
    params: &LmParams,
) -> LmReport {
    let cost = |pose: &Isometry3<f64>, pairs: &[PointPair], w: &[Matrix3<f64>]| {
        cost(pose, pairs, w) + prior.map_or(0.0, |p| p.cost(pose))
    };
    let mut w = weights(initial, pairs);
    let mut pose = *initial;
    let c0 = cost(&pose, pairs, &w);
    if pairs.is_empty() {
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
        for (p, wi) in pairs.iter().zip(&w) {
            let j = jacobian(&pose, p);
            let r = residual(&pose, p);
            h += j.transpose() * wi * j;
            g += j.transpose() * wi * r;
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
            let cc = cost(&candidate, pairs, &w);
            if cc < c {
                let rel = (c - cc) / c.max(1e-300);
                pose = candidate;
                // The weights follow the rotation (S = Σ_b + R Σ_a Rᵀ).
                w = weights(&pose, pairs);
                c = cost(&pose, pairs, &w);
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
        assert!(rep.final_cost <= cost(&truth, &pairs, &w) + 1e-9);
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
}
