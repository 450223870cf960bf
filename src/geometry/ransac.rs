//! Robust rigid motion from 3D-3D correspondences: RANSAC over minimal 3-point sets solved
//! with Horn's closed form, inliers by the Mahalanobis distance of the residual under both
//! points' covariances (`d² = rᵀ (Σ_b + R Σ_a Rᵀ)⁻¹ r` against a chi-square quantile with 3
//! degrees of freedom), an adaptive iteration count (`N = log(1 - p) / log(1 - w³)` for
//! inlier ratio `w`), and a weighted refit on the inliers. Moving things (fish, marine snow)
//! are the outliers. The random generator is passed in, so a seed fixes the result.

use nalgebra::{Isometry3, Matrix3};
use rand::{Rng, RngExt};

use super::horn::absolute_orientation;
use super::lm::{PointPair, residual};

/// RANSAC settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RansacParams {
    /// Probability of drawing at least one all-inlier sample.
    pub confidence: f64,
    pub max_iterations: usize,
    /// Inlier threshold on the squared Mahalanobis distance (11.34: 99 % for 3 d.o.f.).
    pub chi2_threshold: f64,
    pub min_inliers: usize,
}

impl Default for RansacParams {
    fn default() -> Self {
        Self {
            confidence: 0.999,
            max_iterations: 1000,
            chi2_threshold: 11.34,
            min_inliers: 6,
        }
    }
}

/// Why no motion was found.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RansacError {
    #[error("{pairs} correspondences: at least {needed} are needed")]
    TooFew { pairs: usize, needed: usize },
    #[error("no consensus: best model has {inliers} inliers of {pairs} (need {needed})")]
    NoConsensus {
        inliers: usize,
        pairs: usize,
        needed: usize,
    },
}

/// The robust fit.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacFit {
    pub b_from_a: Isometry3<f64>,
    /// One flag per correspondence.
    pub inliers: Vec<bool>,
    pub inlier_count: usize,
    pub iterations: usize,
}

/// Squared Mahalanobis distance of one pair's residual under `pose`.
pub fn mahalanobis2(pose: &Isometry3<f64>, pair: &PointPair) -> f64 {
    let r = residual(pose, pair);
    let rot = pose.rotation.to_rotation_matrix();
    let s: Matrix3<f64> = pair.cov_b + rot.matrix() * pair.cov_a * rot.matrix().transpose();
    s.try_inverse()
        .map_or(f64::INFINITY, |si| (r.transpose() * si * r)[(0, 0)])
}

fn classify(pose: &Isometry3<f64>, pairs: &[PointPair], threshold: f64) -> (Vec<bool>, usize, f64) {
    let mut cost = 0.0;
    let flags: Vec<bool> = pairs
        .iter()
        .map(|p| {
            let d2 = mahalanobis2(pose, p);
            let inlier = d2 < threshold;
            cost += d2.min(threshold);
            inlier
        })
        .collect();
    let n = flags.iter().filter(|&&f| f).count();
    (flags, n, cost)
}

fn weighted_fit(pairs: &[PointPair], flags: &[bool]) -> Option<Isometry3<f64>> {
    let (mut a, mut b, mut w) = (Vec::new(), Vec::new(), Vec::new());
    for (p, &f) in pairs.iter().zip(flags) {
        if f {
            a.push(p.p_in_a);
            b.push(p.p_in_b);
            w.push(1.0 / (p.cov_a.trace() + p.cov_b.trace()).max(1e-18));
        }
    }
    absolute_orientation(&a, &b, Some(&w)).ok()
}

/// Robustly fit `b_from_a`.
///
/// # Errors
/// Too few correspondences, or no model with `min_inliers` inliers.
pub fn ransac_rigid(
    pairs: &[PointPair],
    params: &RansacParams,
    rng: &mut impl Rng,
) -> Result<RansacFit, RansacError> {
    consensus(pairs, params, 3, rng, |pairs, rng| {
        let n = pairs.len();
        let i = rng.random_range(0..n);
        let mut j = rng.random_range(0..n - 1);
        if j >= i {
            j += 1;
        }
        let mut k = rng.random_range(0..n - 2);
        for m in [i.min(j), i.max(j)] {
            if k >= m {
                k += 1;
            }
        }
        let a = [pairs[i].p_in_a, pairs[j].p_in_a, pairs[k].p_in_a];
        let b = [pairs[i].p_in_b, pairs[j].p_in_b, pairs[k].p_in_b];
        absolute_orientation(&a, &b, None).ok()
    })
}

/// The hypothesise-and-verify loop shared by both samplers: draw a model from `sample_size`
/// pairs with `hypothesis`, count its inliers, keep the best (ties to the lower cost), and stop
/// once `confidence` says an all-inlier sample has been drawn (`w^sample_size` per draw); then
/// refit the winner on its inliers.
fn consensus<R: Rng>(
    pairs: &[PointPair],
    params: &RansacParams,
    sample_size: i32,
    rng: &mut R,
    mut hypothesis: impl FnMut(&[PointPair], &mut R) -> Option<Isometry3<f64>>,
) -> Result<RansacFit, RansacError> {
    let n = pairs.len();
    let needed = params.min_inliers.max(3);
    if n < needed {
        return Err(RansacError::TooFew { pairs: n, needed });
    }
    let mut best: Option<(Isometry3<f64>, usize, f64)> = None;
    let mut limit = params.max_iterations;
    let mut it = 0;
    while it < limit {
        it += 1;
        let Some(model) = hypothesis(pairs, rng) else {
            continue;
        };
        let (_, count, cost) = classify(&model, pairs, params.chi2_threshold);
        if best
            .as_ref()
            .is_none_or(|(_, c, s)| count > *c || (count == *c && cost < *s))
        {
            best = Some((model, count, cost));
            let w = count as f64 / n as f64;
            let denom = (1.0 - w.powi(sample_size)).ln();
            if denom < 0.0 {
                let needed_its = ((1.0 - params.confidence).ln() / denom).ceil();
                limit = limit.min(needed_its.max(1.0) as usize);
            }
        }
    }
    finish(best, pairs, params, needed, it)
}

/// The best model's refit on its inliers (twice), or the error when it has too few.
fn finish(
    best: Option<(Isometry3<f64>, usize, f64)>,
    pairs: &[PointPair],
    params: &RansacParams,
    needed: usize,
    iterations: usize,
) -> Result<RansacFit, RansacError> {
    let n = pairs.len();
    let Some((model, count, _)) = best else {
        return Err(RansacError::NoConsensus {
            inliers: 0,
            pairs: n,
            needed,
        });
    };
    if count < needed {
        return Err(RansacError::NoConsensus {
            inliers: count,
            pairs: n,
            needed,
        });
    }
    // Refit on the inliers, re-classify, refit once more.
    let (mut flags, _, _) = classify(&model, pairs, params.chi2_threshold);
    let mut pose = model;
    for _ in 0..2 {
        if let Some(refit) = weighted_fit(pairs, &flags) {
            let (f, c, _) = classify(&refit, pairs, params.chi2_threshold);
            if c >= needed {
                pose = refit;
                flags = f;
            }
        }
    }
    let inlier_count = flags.iter().filter(|&&f| f).count();
    Ok(RansacFit {
        b_from_a: pose,
        inliers: flags,
        inlier_count,
        iterations,
    })
}

/// RANSAC with the rotation known (from the gyro): each hypothesis is one pair,
/// `t = b - R a`, so a handful of draws find the consensus even among many outliers. The
/// winner is refit without the rotation constraint, as in [`ransac_rigid`], so a slightly wrong
/// prior rotation is corrected by the inliers.
///
/// # Errors
/// As [`ransac_rigid`].
pub fn ransac_with_rotation(
    pairs: &[PointPair],
    rotation: &nalgebra::UnitQuaternion<f64>,
    params: &RansacParams,
    rng: &mut impl Rng,
) -> Result<RansacFit, RansacError> {
    consensus(pairs, params, 1, rng, |pairs, rng| {
        let p = &pairs[rng.random_range(0..pairs.len())];
        Some(Isometry3::from_parts(
            nalgebra::Translation3::from(p.p_in_b - rotation * p.p_in_a),
            *rotation,
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    fn scene(
        outlier_fraction: f64,
        rng: &mut ChaCha8Rng,
    ) -> (Isometry3<f64>, Vec<PointPair>, Vec<bool>) {
        let truth = Isometry3::new(
            Vector3::new(0.04, -0.02, 0.01),
            Vector3::new(0.02, 0.01, -0.03),
        );
        let cov = Matrix3::identity() * 1e-8;
        let mut truth_flags = Vec::new();
        let pairs = (0..100)
            .map(|k| {
                let a = Vector3::new(
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.6..0.6),
                    rng.random_range(1.1..1.8),
                );
                let outlier = (k as f64) < outlier_fraction * 100.0;
                truth_flags.push(!outlier);
                let b = if outlier {
                    // A fish: moved by its own motion, tens of centimetres.
                    (truth * nalgebra::Point3::from(a)).coords
                        + Vector3::new(
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.3..0.3),
                            rng.random_range(-0.2..0.2),
                        )
                } else {
                    (truth * nalgebra::Point3::from(a)).coords
                };
                PointPair {
                    p_in_a: a,
                    cov_a: cov,
                    p_in_b: b,
                    cov_b: cov,
                }
            })
            .collect();
        (truth, pairs, truth_flags)
    }

    #[test]
    fn rejects_forty_percent_outliers_and_recovers_the_motion_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (truth, pairs, flags) = scene(0.4, &mut rng);
        let fit = ransac_rigid(
            &pairs,
            &RansacParams::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(fit.inliers, flags);
        assert!(fit.b_from_a.rotation.angle_to(&truth.rotation) < 1e-9);
        assert!((fit.b_from_a.translation.vector - truth.translation.vector).norm() < 1e-9);
        assert!(fit.iterations < 200, "{} iterations", fit.iterations);
        // The same seed gives the same fit.
        let again = ransac_rigid(
            &pairs,
            &RansacParams::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(fit, again);
    }

    #[test]
    fn known_rotation_needs_few_draws_and_tolerates_a_slightly_wrong_prior() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (truth, pairs, flags) = scene(0.7, &mut rng);
        let off = truth.rotation
            * nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 2e-4, 0.0));
        let fit = ransac_with_rotation(
            &pairs,
            &off,
            &RansacParams::default(),
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
        assert_eq!(fit.inliers, flags);
        // The refit drops the prior's error.
        assert!(fit.b_from_a.rotation.angle_to(&truth.rotation) < 1e-9);
        assert!(fit.iterations < 30, "{} iterations", fit.iterations);
    }

    #[test]
    fn too_few_and_no_consensus() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (_, pairs, _) = scene(0.0, &mut rng);
        assert!(matches!(
            ransac_rigid(&pairs[..4], &RansacParams::default(), &mut rng),
            Err(RansacError::TooFew { .. })
        ));
        let (_, junk, _) = scene(1.0, &mut rng);
        let params = RansacParams {
            min_inliers: 20,
            max_iterations: 300,
            ..RansacParams::default()
        };
        assert!(matches!(
            ransac_rigid(&junk, &params, &mut rng),
            Err(RansacError::NoConsensus { .. })
        ));
    }
}
