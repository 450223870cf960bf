//! The estimate against the ground truth, as `reefmap eval` compares them: poses associated by
//! the nearest timestamp within [`MAX_DIFF_S`] ([`crate::eval::associate`]), the estimate's
//! positions aligned onto the truth's by Umeyama over the associated pairs
//! ([`crate::eval::umeyama`]; with scale for [`Alignment::Sim3`], the identity for
//! [`Alignment::None`]), and each pair's error `|s R p_i + t - q_i|` (evo's APE, translation
//! part). Pairs with a non-finite position are left out of the alignment and the errors.

use nalgebra::Vector3;

use crate::eval::ate::as_trajectory;
use crate::eval::{AlignError, Alignment, AssociateError, Similarity, associate, umeyama};
use crate::io::tum::StampedPose;

use super::summary::format_number;

/// Largest time difference of an associated pair, seconds (`reefmap eval`'s default).
pub(crate) const MAX_DIFF_S: f64 = 0.01;

/// The estimate and the truth in the truth's frame, and the errors of the associated poses.
#[derive(Debug, Clone)]
pub(crate) struct TruthComparison {
    /// Every truth position, in order.
    pub truth_xyz: Vec<Vector3<f64>>,
    /// Every estimated position, aligned into the truth's frame, in order.
    pub estimate_xyz: Vec<Vector3<f64>>,
    /// Per associated pair, in the estimate's order: the estimate's stamp and the error, m.
    pub errors: Vec<(i64, f64)>,
    /// The alignment applied to the estimate.
    pub alignment: Similarity,
    pub rmse_m: f64,
    pub mean_m: f64,
    pub max_m: f64,
}

/// Why the estimate cannot be compared with the truth (shown on the page as a note).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub(crate) enum CompareError {
    #[error("the estimate has no poses")]
    NoEstimate,
    #[error("the ground truth has no poses")]
    NoTruth,
    #[error("{0}")]
    Associate(#[from] AssociateError),
    #[error("alignment: {0}")]
    Align(#[from] AlignError),
}

/// Associate, align and measure `estimate` against `truth` (see the module docs).
///
/// # Errors
/// [`CompareError`] for an empty trajectory, no pair within [`MAX_DIFF_S`], or a degenerate
/// alignment (fewer than 3 finite pairs, positions on a line).
pub(crate) fn compare(
    estimate: &[StampedPose],
    truth: &[StampedPose],
    align: Alignment,
) -> Result<TruthComparison, CompareError> {
    if estimate.is_empty() {
        return Err(CompareError::NoEstimate);
    }
    if truth.is_empty() {
        return Err(CompareError::NoTruth);
    }
    let mut pairs = associate(&as_trajectory(truth), &as_trajectory(estimate), MAX_DIFF_S)?;
    pairs.retain(|p| position(&estimate[p.est]).iter().all(|v| v.is_finite()));
    pairs.retain(|p| position(&truth[p.gt]).iter().all(|v| v.is_finite()));
    pairs.sort_by_key(|p| p.est);
    let est_xyz: Vec<Vector3<f64>> = pairs.iter().map(|p| position(&estimate[p.est])).collect();
    let truth_pairs: Vec<Vector3<f64>> = pairs.iter().map(|p| position(&truth[p.gt])).collect();
    let alignment = match align {
        Alignment::None => Similarity::identity(),
        Alignment::Se3 => umeyama(&est_xyz, &truth_pairs, false)?,
        Alignment::Sim3 => umeyama(&est_xyz, &truth_pairs, true)?,
    };
    let errors: Vec<(i64, f64)> = pairs
        .iter()
        .zip(est_xyz.iter().zip(&truth_pairs))
        .map(|(p, (e, q))| (estimate[p.est].t_ns, (alignment.apply(e) - q).norm()))
        .collect();
    let (rmse_m, mean_m, max_m) = statistics(errors.iter().map(|e| e.1));
    Ok(TruthComparison {
        truth_xyz: truth.iter().map(position).collect(),
        estimate_xyz: estimate
            .iter()
            .map(|p| alignment.apply(&position(p)))
            .collect(),
        errors,
        alignment,
        rmse_m,
        mean_m,
        max_m,
    })
}

/// RMSE, mean and max of `errors` (NaN for none).
fn statistics(errors: impl Iterator<Item = f64>) -> (f64, f64, f64) {
    let (mut n, mut sum, mut sum_sq, mut max) = (0usize, 0.0, 0.0, f64::NAN);
    for e in errors {
        n += 1;
        sum += e;
        sum_sq += e * e;
        max = if max.is_nan() { e } else { max.max(e) };
    }
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let nf = n as f64;
    ((sum_sq / nf).sqrt(), sum / nf, max)
}

/// The position of a pose.
pub(crate) fn position(pose: &StampedPose) -> Vector3<f64> {
    pose.world_from_frame.translation.vector
}

/// How the estimate was aligned, for captions: "an SE(3) alignment", "a Sim(3) alignment
/// (scale 1.234)", "no alignment".
pub(crate) fn alignment_phrase(align: Alignment, alignment: &Similarity) -> String {
    match align {
        Alignment::Se3 => "an SE(3) alignment of the estimate onto the truth".into(),
        Alignment::Sim3 => format!(
            "a Sim(3) alignment of the estimate onto the truth (scale {})",
            format_number(alignment.scale)
        ),
        Alignment::None => "no alignment (the estimate as it is)".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};

    fn helix(n: usize, scale: f64, t_offset_ns: i64) -> Vec<StampedPose> {
        (0..n)
            .map(|i| {
                let a = i as f64 * 0.05;
                let p = Vector3::new(a.cos(), a.sin(), 0.1 * a) * scale;
                StampedPose {
                    t_ns: i as i64 * 33_333_333 + t_offset_ns,
                    world_from_frame: Isometry3::from_parts(
                        Translation3::from(p),
                        UnitQuaternion::identity(),
                    ),
                }
            })
            .collect()
    }

    fn moved(poses: &[StampedPose], scale: f64) -> Vec<StampedPose> {
        let motion = Isometry3::new(Vector3::new(1.0, -2.0, 0.5), Vector3::new(0.1, 0.2, 1.3));
        poses
            .iter()
            .map(|p| {
                let q = motion * nalgebra::Point3::from(position(p) * scale);
                StampedPose {
                    t_ns: p.t_ns,
                    world_from_frame: Isometry3::from_parts(
                        Translation3::from(q.coords),
                        UnitQuaternion::identity(),
                    ),
                }
            })
            .collect()
    }

    #[test]
    fn rigid_and_similar_copies_align_exactly() {
        let est = helix(100, 1.0, 0);
        let c = compare(&est, &moved(&est, 1.0), Alignment::Se3).unwrap();
        assert_eq!(c.errors.len(), 100);
        assert!(c.rmse_m < 1e-9, "rmse {}", c.rmse_m);
        let c = compare(&est, &moved(&est, 2.5), Alignment::Sim3).unwrap();
        assert!((c.alignment.scale - 2.5).abs() < 1e-9);
        assert!(c.max_m < 1e-9);
        let c = compare(&est, &moved(&est, 2.5), Alignment::Se3).unwrap();
        assert!(c.rmse_m > 0.1);
    }

    #[test]
    fn stamps_off_by_more_than_10_ms_are_not_paired() {
        let est = helix(50, 1.0, 0);
        let late = helix(50, 1.0, 20_000_000);
        assert!(matches!(
            compare(&est, &late, Alignment::Se3),
            Err(CompareError::Associate(_))
        ));
        let close = helix(50, 1.0, 5_000_000);
        assert_eq!(
            compare(&est, &close, Alignment::Se3).unwrap().errors.len(),
            50
        );
    }

    #[test]
    fn degenerate_inputs_are_errors_not_panics() {
        let est = helix(2, 1.0, 0);
        assert!(matches!(
            compare(&est, &est, Alignment::Se3),
            Err(CompareError::Align(_))
        ));
        assert_eq!(
            compare(&[], &est, Alignment::Se3).unwrap_err(),
            CompareError::NoEstimate
        );
        let mut nan = helix(20, 1.0, 0);
        nan[3].world_from_frame.translation.x = f64::NAN;
        let c = compare(&nan, &helix(20, 1.0, 0), Alignment::None).unwrap();
        assert_eq!(c.errors.len(), 19);
        assert!(c.rmse_m < 1e-12);
    }
}
