//! A run's trajectory errors against its ground truth in one call, as `process` and `compare`
//! report them: association, alignment, ATE, RPE over one frame, and the path length.

use serde::Serialize;

use super::align::Similarity;
use super::formats::{PoseMatrix, Trajectory, TrajectoryFormat, TrajectoryPose};
use super::{Alignment, EvalParams, evaluate};
use crate::io::tum::StampedPose;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AteSummary {
    pub matched: usize,
    pub ate_rmse_m: f64,
    pub ate_mean_m: f64,
    pub ate_max_m: f64,
    pub rpe_rmse_m: f64,
    /// RPE rotation over 1 frame, RMSE (degrees).
    pub rpe_rot_deg: f64,
    pub path_length_m: f64,
    pub ate_percent_of_path: f64,
    /// The alignment the errors were computed after, and its scale (1 for SE(3)).
    pub align: Alignment,
    pub scale: f64,
    /// The alignment of the estimate's world frame onto the ground truth's, as the ATE
    /// applies it: map points carry over with it for errors against a true surface.
    #[serde(skip)]
    pub truth_from_estimate: Similarity,
}

/// Stamped poses as an evaluation trajectory (seconds as `f64`, as `reefmap eval` reads TUM).
pub(crate) fn as_trajectory(poses: &[StampedPose]) -> Trajectory {
    Trajectory {
        format: TrajectoryFormat::Tum,
        poses: poses
            .iter()
            .map(|p| TrajectoryPose {
                t_s: Some(p.t_ns as f64 * 1e-9),
                world_from_frame: PoseMatrix {
                    rotation: *p.world_from_frame.rotation.to_rotation_matrix().matrix(),
                    translation_m: p.world_from_frame.translation.vector,
                },
            })
            .collect(),
    }
}

/// Errors of `estimate` against `truth` after an SE(3) alignment (a metric estimate); `None`
/// when they cannot be associated or aligned.
pub fn ate_se3(truth: &[StampedPose], estimate: &[StampedPose]) -> Option<AteSummary> {
    ate(truth, estimate, Alignment::Se3)
}

/// Errors of `estimate` against `truth` after the alignment `align` (Sim(3) for a monocular
/// estimate, whose scale is unknown); `None` when they cannot be associated or aligned.
pub fn ate(
    truth: &[StampedPose],
    estimate: &[StampedPose],
    align: Alignment,
) -> Option<AteSummary> {
    let (gt, est) = (as_trajectory(truth), as_trajectory(estimate));
    let params = EvalParams {
        align,
        max_diff_s: 0.01,
        delta_frames: 1,
    };
    let e = evaluate(&gt, &est, &params).ok()?;
    let path: f64 = e
        .pairs
        .windows(2)
        .map(|w| {
            (gt.poses[w[1].gt].world_from_frame.translation_m
                - gt.poses[w[0].gt].world_from_frame.translation_m)
                .norm()
        })
        .fold(0.0, |a, b| a + b);
    Some(AteSummary {
        matched: e.pairs.len(),
        ate_rmse_m: e.ate.rmse,
        ate_mean_m: e.ate.mean,
        ate_max_m: e.ate.max,
        rpe_rmse_m: e.rpe.translation.rmse,
        rpe_rot_deg: e.rpe.rotation_deg.rmse,
        path_length_m: path,
        ate_percent_of_path: if path > 0.0 {
            100.0 * e.ate.rmse / path
        } else {
            f64::NAN
        },
        align,
        scale: e.alignment.scale,
        truth_from_estimate: e.alignment,
    })
}
