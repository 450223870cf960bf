//! The stereo solver of one frame's motion from the keyframe: 3D-3D pairs from the tracks'
//! disparities at both ends, RANSAC over Horn's closed form (and over one point with the
//! inertial rotation known), the LM refinement on the inliers' reprojection error, and the
//! disparity offset's measurement from the same inliers.

use nalgebra::{Isometry3, Vector2, Vector3};

use super::params::{MotionCost, VoParams};
use super::stereo::StereoOdometry;
use crate::geometry::lm::{
    LmReport, PointPair, RotationPrior, StereoObservation, disparity_offset_step, refine_with_prior,
};
use crate::stereo::points::{ErrorModel, RectifiedGeometry};

/// Gauss-Newton rounds of one frame's disparity-offset measurement at most.
const OFFSET_ROUNDS: usize = 4;

/// A track with the measured disparity at both ends (before the offset).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Match {
    /// The feature's id.
    pub(super) id: u64,
    pub(super) from: Vector2<f64>,
    pub(super) disparity_from: f64,
    pub(super) to: Vector2<f64>,
    pub(super) disparity_to: f64,
}

impl Match {
    /// The 3D pair and the current frame's `(x, y, d)`, both disparities corrected by
    /// `offset_px`; `None` where a corrected disparity is not positive.
    pub(super) fn at_offset(
        &self,
        geometry: &RectifiedGeometry,
        model: &ErrorModel,
        offset_px: f64,
    ) -> Option<(PointPair, Vector3<f64>)> {
        let db = self.disparity_to + offset_px;
        let a = geometry.stereo_point(
            self.from.x,
            self.from.y,
            self.disparity_from + offset_px,
            model,
            None,
        )?;
        let b = geometry.stereo_point(self.to.x, self.to.y, db, model, None)?;
        Some((
            PointPair {
                p_in_a: a.p_in_rect,
                cov_a: a.cov_in_rect,
                p_in_b: b.p_in_rect,
                cov_b: b.cov_in_rect,
            },
            Vector3::new(self.to.x, self.to.y, db),
        ))
    }
}

/// The RANSAC inliers (3D pairs with the current frame's `(x, y, d)`) as reprojections into
/// the current rectified images.
pub(super) fn observations(
    params: &VoParams,
    geometry: &RectifiedGeometry,
    inliers: &[(PointPair, Vector3<f64>)],
) -> Vec<StereoObservation> {
    let camera = geometry.projection();
    let cov_observed = params.error_model.observation_covariance();
    inliers
        .iter()
        .map(|(p, o)| StereoObservation {
            p_in_a: p.p_in_a,
            cov_a: p.cov_a,
            observed: *o,
            cov_observed,
            camera,
        })
        .collect()
}

/// The LM refinement of `cur_from_kf` on the RANSAC inliers (as 3D pairs and as
/// `observations`), with the cost [`VoParams::motion_cost`] names.
pub(super) fn refine_motion(
    params: &VoParams,
    initial: &Isometry3<f64>,
    inliers: &[(PointPair, Vector3<f64>)],
    observations: &[StereoObservation],
    prior: Option<&RotationPrior>,
) -> LmReport {
    match params.motion_cost {
        MotionCost::Point3d => {
            let pairs: Vec<PointPair> = inliers.iter().map(|(p, _)| *p).collect();
            refine_with_prior(initial, &pairs, prior, &params.lm)
        }
        MotionCost::Reprojection => refine_with_prior(initial, observations, prior, &params.lm),
    }
}

impl StereoOdometry {
    /// This frame's measurement of the disparity offset from its inlier tracks: Gauss-Newton
    /// rounds on the offset, each rebuilding the observations at the new offset and refining
    /// the motion with them (no inertial prior: the offset must come from the images), from
    /// `offset_px` and the solved `cur_from_kf`. The estimate and its information, or `None`
    /// when it is too weak to count ([`OffsetParams::min_information`]).
    pub(super) fn measure_offset(
        &self,
        matches: &[Match],
        offset_px: f64,
        cur_from_kf: &Isometry3<f64>,
    ) -> Option<(f64, f64)> {
        let (mut at, mut pose, mut information) = (offset_px, *cur_from_kf, 0.0);
        for _ in 0..OFFSET_ROUNDS {
            let inliers: Vec<(PointPair, Vector3<f64>)> = matches
                .iter()
                .filter_map(|m| m.at_offset(&self.geometry, &self.params.error_model, at))
                .collect();
            let obs = observations(&self.params, &self.geometry, &inliers);
            pose = refine_with_prior(&pose, &obs, None, &self.params.lm).b_from_a;
            let m = disparity_offset_step(&pose, &obs)?;
            if m.information < self.params.offset.min_information {
                return None;
            }
            information = m.information;
            // A step beyond the range the estimate may take is a failed linearisation.
            let next = at + m.step_px;
            if next.abs() > self.params.offset.max_abs_px {
                return None;
            }
            let done = m.step_px.abs() < 1e-3;
            at = next;
            if done {
                break;
            }
        }
        Some((at, information))
    }
}
