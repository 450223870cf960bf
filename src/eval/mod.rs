//! Trajectory evaluation: absolute trajectory error (ATE) and relative pose error (RPE) of an
//! estimated trajectory against ground truth, computed as evo 1.38 (Grupp, "evo: Python
//! package for the evaluation of odometry and SLAM", 2017) computes `evo_ape` and `evo_rpe`,
//! so that reefmap's numbers can be put beside published ones.
//!
//! The steps, each in its own module:
//! 1. [`formats`]: read TUM, EuRoC csv or KITTI files (detected from their content).
//! 2. [`associate`](mod@associate): pair poses by nearest timestamp within `max_diff` (evo
//!    `sync.associate_trajectories`), or by index when a trajectory has no timestamps (KITTI).
//! 3. [`align`]: Umeyama (1991) alignment of the estimated positions onto the ground-truth
//!    ones over all pairs: SE(3) (`evo_ape --align`), Sim(3) (`--align --correct_scale`,
//!    needed for monocular estimates) or none. The aligned estimate is
//!    `P'_i = [R | t] [R_i | s p_i]`.
//! 4. [`metrics`]: ATE `|p'_i - q_i|` (evo APE, translation part) and RPE with a delta in
//!    frames, `E = (Q_i⁻¹ Q_j)⁻¹ (P'_i⁻¹ P'_j)` (evo RPE, `all_pairs = false`), both on the
//!    associated, aligned poses, with evo's statistics (rmse, mean, median, population std,
//!    min, max, sse). RPE is unchanged by a rigid alignment and scaled by Sim(3)'s scale.
//!
//! Conventions: poses map frame coordinates into the world (`world_from_frame`); metres,
//! seconds, degrees for rotation errors. Timestamps here are `f64` seconds as evo reads them
//! (see [`formats`]), not integer nanoseconds, so that association agrees with evo at the
//! `max_diff` boundary.
//!
//! [`matching`] is the feature-matching study of the monocular path (ORB matches between frames
//! `k` and `k + 20`, `k + 30` after an enhancement, with the matching error rate against a
//! simulated dive's true geometry).
//!
//! Limits: no interpolation between poses (evo has none either), no time offset, RPE by
//! frame count only (not by travelled distance).

pub mod align;
pub mod associate;
pub mod ate;
pub mod formats;
pub mod matching;
pub mod metrics;

use serde::Serialize;

pub use align::{AlignError, Similarity, umeyama};
pub use associate::{AssociateError, Pair, associate};
pub use ate::{AteSummary, ate, ate_se3};
pub use formats::{
    FormatError, PoseMatrix, Trajectory, TrajectoryFormat, TrajectoryPose, parse_trajectory,
    read_trajectory,
};
pub use metrics::{ErrorStats, MetricsError, RelativeError, error_stats};

/// How the estimate is aligned to the ground truth before the errors are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// Rotation and translation (Umeyama without scale).
    #[default]
    Se3,
    /// Rotation, translation and scale (Umeyama with scale): monocular estimates.
    Sim3,
    /// The estimate as it is.
    None,
}

impl Alignment {
    /// The lower-case name (`se3`, `sim3`, `none`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Se3 => "se3",
            Self::Sim3 => "sim3",
            Self::None => "none",
        }
    }
}

/// Parameters of [`evaluate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalParams {
    /// Alignment of the estimate.
    pub align: Alignment,
    /// Largest time difference of an associated pair, seconds (evo's `--t_max_diff`).
    pub max_diff_s: f64,
    /// RPE delta in frames (evo's `--delta` with `--delta_unit f`).
    pub delta_frames: usize,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            align: Alignment::Se3,
            max_diff_s: 0.01,
            delta_frames: 1,
        }
    }
}

/// RPE statistics: translation (metres) and rotation (degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpeStats {
    pub translation: ErrorStats,
    pub rotation_deg: ErrorStats,
    /// Number of relative poses compared.
    pub pairs: usize,
}

/// The outcome of [`evaluate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// The associated pairs (indices into the ground truth and the estimate).
    pub pairs: Vec<Pair>,
    /// The alignment applied to the estimate (identity for [`Alignment::None`]).
    pub alignment: Similarity,
    pub align: Alignment,
    /// ATE per pair, metres, in pair order.
    pub ate_errors_m: Vec<f64>,
    pub ate: ErrorStats,
    pub rpe: RpeStats,
}

/// Errors of [`evaluate`].
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Associate(#[from] AssociateError),
    #[error("alignment: {0}")]
    Align(#[from] AlignError),
    #[error(transparent)]
    Metrics(#[from] MetricsError),
}

/// Associate, align and compute ATE and RPE of `est` against `gt`.
///
/// # Errors
/// [`EvalError`] when no pose pairs are found, the alignment is degenerate, or there are too
/// few pairs for RPE.
///
/// # Example
/// ```
/// use reefmap::eval::{evaluate, parse_trajectory, Alignment, EvalParams};
/// let gt = parse_trajectory(
///     "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 1 1 0 0 0 0 1\n3 1 1 1 0 0 0 1\n", None)?;
/// let est = parse_trajectory(
///     "0 0 0 0 0 0 0 1\n1 2 0 0 0 0 0 1\n2 2 2 0 0 0 0 1\n3 2 2 2 0 0 0 1\n", None)?;
/// let params = EvalParams { align: Alignment::Sim3, ..EvalParams::default() };
/// let eval = evaluate(&gt, &est, &params)?;
/// assert_eq!(eval.pairs.len(), 4);
/// assert!((eval.alignment.scale - 0.5).abs() < 1e-12);
/// assert!(eval.ate.rmse < 1e-12);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn evaluate(
    gt: &Trajectory,
    est: &Trajectory,
    params: &EvalParams,
) -> Result<Evaluation, EvalError> {
    if params.delta_frames == 0 {
        return Err(MetricsError::ZeroDelta.into());
    }
    let pairs = associate(gt, est, params.max_diff_s)?;
    let gt_poses: Vec<PoseMatrix> = pairs
        .iter()
        .map(|p| gt.poses[p.gt].world_from_frame)
        .collect();
    let est_poses: Vec<PoseMatrix> = pairs
        .iter()
        .map(|p| est.poses[p.est].world_from_frame)
        .collect();
    let alignment = match params.align {
        Alignment::None => Similarity::identity(),
        Alignment::Se3 | Alignment::Sim3 => {
            let x: Vec<_> = est_poses.iter().map(|p| p.translation_m).collect();
            let y: Vec<_> = gt_poses.iter().map(|p| p.translation_m).collect();
            umeyama(&x, &y, params.align == Alignment::Sim3)?
        }
    };
    let aligned: Vec<PoseMatrix> = match params.align {
        Alignment::None => est_poses,
        _ => est_poses
            .iter()
            .map(|p| alignment.apply_to_pose(p))
            .collect(),
    };
    let ate_errors_m = metrics::ate_errors(&gt_poses, &aligned)?;
    let ate = error_stats(&ate_errors_m)?;
    let rel = metrics::rpe_errors(&gt_poses, &aligned, params.delta_frames)?;
    let trans: Vec<f64> = rel.iter().map(|e| e.translation_m).collect();
    let rot: Vec<f64> = rel.iter().map(|e| e.rotation_deg).collect();
    let rpe = RpeStats {
        translation: error_stats(&trans)?,
        rotation_deg: error_stats(&rot)?,
        pairs: rel.len(),
    };
    Ok(Evaluation {
        pairs,
        alignment,
        align: params.align,
        ate_errors_m,
        ate,
        rpe,
    })
}
