//! Error statistics, absolute trajectory error (ATE) and relative pose error (RPE), as evo
//! computes them (`evo.core.metrics.APE` / `RPE`, `get_all_statistics`).
//!
//! - **ATE** (evo APE, `PoseRelation.translation_part`): for each associated pair,
//!   `e_i = |p_est,i - p_gt,i|` with the estimate already aligned.
//! - **RPE** (evo RPE, `delta` frames, `all_pairs = false`): index pairs `(i, j)` are
//!   consecutive entries of `0, δ, 2δ, ...`; with `Q` the ground truth and `P` the (aligned)
//!   estimate, `E = (Q_i⁻¹ Q_j)⁻¹ (P_i⁻¹ P_j)` (evo `rpe_base`, inverses with the transposed
//!   rotation block as `lie.se3_inverse`), the translation error is `|t(E)|` and the rotation
//!   error the angle of `R(E)` in degrees, `atan2(|vee(R - Rᵀ)| / 2, (tr R - 1) / 2)` (accurate
//!   for small angles, unlike `acos`). RPE does not change under a rigid alignment of the
//!   estimate but does under its scale.
//! - **Statistics**: `rmse = sqrt(sse / n)`, `mean`, `median` (mean of the two middle values
//!   for even n, numpy's `median`), `std` (population, numpy's default `ddof = 0`), `min`,
//!   `max`, `sse = sum e_i²`.

use serde::Serialize;

use super::formats::PoseMatrix;

/// Statistics of a list of errors (metres, or degrees for rotations).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub sse: f64,
}

/// Errors of the metrics.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("no errors to summarise")]
    Empty,
    #[error(
        "RPE with delta {delta_frames} frames needs more than {delta_frames} poses, got {poses}"
    )]
    TooFewPoses { delta_frames: usize, poses: usize },
    #[error("delta must be at least 1 frame")]
    ZeroDelta,
    #[error("{gt_poses} ground-truth poses for {est_poses} estimated ones")]
    LengthMismatch { gt_poses: usize, est_poses: usize },
}

/// Statistics of `errors`, which need not be sorted.
///
/// # Errors
/// [`MetricsError::Empty`] for no errors.
///
/// # Example
/// ```
/// use reefmap::eval::metrics::error_stats;
/// let s = error_stats(&[3.0, 4.0])?;
/// assert_eq!((s.mean, s.median, s.std, s.sse), (3.5, 3.5, 0.5, 25.0));
/// # Ok::<(), reefmap::eval::metrics::MetricsError>(())
/// ```
pub fn error_stats(errors: &[f64]) -> Result<ErrorStats, MetricsError> {
    if errors.is_empty() {
        return Err(MetricsError::Empty);
    }
    let n = errors.len() as f64;
    let sse: f64 = errors.iter().map(|e| e * e).sum();
    let mean = errors.iter().sum::<f64>() / n;
    let var = errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / n;
    let mut sorted = errors.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    let median = if sorted.len() % 2 == 1 {
        sorted[mid]
    } else {
        0.5 * (sorted[mid - 1] + sorted[mid])
    };
    Ok(ErrorStats {
        rmse: (sse / n).sqrt(),
        mean,
        median,
        std: var.sqrt(),
        min: sorted[0],
        max: sorted[sorted.len() - 1],
        sse,
    })
}

/// Per-pair ATE `|p_est - p_gt|` of associated, aligned poses (same index = same pair).
///
/// # Errors
/// [`MetricsError::LengthMismatch`].
pub fn ate_errors(gt: &[PoseMatrix], est: &[PoseMatrix]) -> Result<Vec<f64>, MetricsError> {
    if gt.len() != est.len() {
        return Err(MetricsError::LengthMismatch {
            gt_poses: gt.len(),
            est_poses: est.len(),
        });
    }
    Ok(gt
        .iter()
        .zip(est)
        .map(|(g, e)| (e.translation_m - g.translation_m).norm())
        .collect())
}

/// One relative pose error: translation (metres) and rotation (degrees) of `E`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativeError {
    pub from: usize,
    pub to: usize,
    pub translation_m: f64,
    pub rotation_deg: f64,
}

/// The angle of a rotation matrix in degrees, in `[0, 180]`.
pub fn rotation_angle_deg(r: &nalgebra::Matrix3<f64>) -> f64 {
    let sin2 = nalgebra::Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    )
    .norm();
    let cos2 = r.trace() - 1.0;
    sin2.atan2(cos2).to_degrees()
}

/// RPE over index pairs `(kδ, (k+1)δ)` of associated, aligned poses.
///
/// # Errors
/// [`MetricsError`] for a zero delta, unequal lengths, or at most `delta_frames` poses.
pub fn rpe_errors(
    gt: &[PoseMatrix],
    est: &[PoseMatrix],
    delta_frames: usize,
) -> Result<Vec<RelativeError>, MetricsError> {
    if delta_frames == 0 {
        return Err(MetricsError::ZeroDelta);
    }
    if gt.len() != est.len() {
        return Err(MetricsError::LengthMismatch {
            gt_poses: gt.len(),
            est_poses: est.len(),
        });
    }
    if gt.len() <= delta_frames {
        return Err(MetricsError::TooFewPoses {
            delta_frames,
            poses: gt.len(),
        });
    }
    let ids: Vec<usize> = (0..gt.len()).step_by(delta_frames).collect();
    Ok(ids
        .windows(2)
        .map(|w| {
            let (i, j) = (w[0], w[1]);
            let q_rel = gt[i].relative_to(&gt[j]);
            let p_rel = est[i].relative_to(&est[j]);
            let e = q_rel.relative_to(&p_rel);
            RelativeError {
                from: i,
                to: j,
                translation_m: e.translation_m.norm(),
                rotation_deg: rotation_angle_deg(&e.rotation),
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn stats_like_numpy() {
        let s = error_stats(&[1.0, 5.0, 2.0, 4.0, 3.0]).unwrap();
        assert_eq!(s.median, 3.0);
        assert_eq!(s.mean, 3.0);
        assert!((s.std - 2.0_f64.sqrt()).abs() < 1e-15);
        assert!((s.rmse - 11.0_f64.sqrt()).abs() < 1e-15);
        assert_eq!((s.min, s.max, s.sse), (1.0, 5.0, 55.0));
        assert!(error_stats(&[]).is_err());
    }

    #[test]
    fn rotation_angle() {
        for deg in [0.0, 1e-6, 1.0, 90.0, 179.0] {
            let r = Rotation3::from_axis_angle(&Vector3::y_axis(), f64::to_radians(deg));
            assert!((rotation_angle_deg(r.matrix()) - deg).abs() < 1e-9, "{deg}");
        }
    }

    #[test]
    fn rpe_of_a_constant_offset_is_zero_and_of_a_drift_is_the_step() {
        let gt: Vec<PoseMatrix> = (0..10)
            .map(|i| PoseMatrix {
                rotation: Rotation3::from_euler_angles(0.0, 0.0, 0.1 * f64::from(i)).into_inner(),
                translation_m: Vector3::new(f64::from(i), 0.0, 0.0),
            })
            .collect();
        let offset = PoseMatrix {
            rotation: Rotation3::from_euler_angles(0.3, 0.2, 0.1).into_inner(),
            translation_m: Vector3::new(1.0, 2.0, 3.0),
        };
        let moved: Vec<_> = gt.iter().map(|p| offset.compose(p)).collect();
        let e = rpe_errors(&gt, &moved, 1).unwrap();
        assert_eq!(e.len(), 9);
        assert!(
            e.iter()
                .all(|e| e.translation_m < 1e-12 && e.rotation_deg < 1e-9)
        );
        let e = rpe_errors(&gt, &moved, 4).unwrap();
        assert_eq!((e.len(), e[1].from, e[1].to), (2, 4, 8));
        // A drift of 1 cm per frame along the frame's x.
        let drifted: Vec<_> = gt
            .iter()
            .enumerate()
            .map(|(i, p)| PoseMatrix {
                rotation: p.rotation,
                translation_m: p.translation_m + Vector3::new(0.01 * i as f64, 0.0, 0.0),
            })
            .collect();
        let e = rpe_errors(&gt, &drifted, 1).unwrap();
        assert!(e.iter().all(|e| (e.translation_m - 0.01).abs() < 1e-12));
        assert!(rpe_errors(&gt[..1], &gt[..1], 1).is_err());
    }
}
