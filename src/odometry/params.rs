//! The odometry's parameters.

use super::window::WindowParams;
use crate::geometry::lm::LmParams;
use crate::geometry::ransac::RansacParams;
use crate::imu::BiasParams;
use crate::stereo::disparity::DisparityParams;
use crate::stereo::offset::OffsetParams;
use crate::stereo::points::ErrorModel;
use crate::track::features::FeatureParams;
use crate::track::klt::KltParams;

/// Parameters of the odometry.
#[derive(Debug, Clone, PartialEq)]
pub struct VoParams {
    pub disparity: DisparityParams,
    pub features: FeatureParams,
    pub klt: KltParams,
    pub ransac: RansacParams,
    pub lm: LmParams,
    /// What the LM refinement minimises.
    pub motion_cost: MotionCost,
    pub error_model: ErrorModel,
    pub bias: BiasParams,
    /// The online disparity offset (a principal-point error between the cameras).
    pub offset: OffsetParams,
    /// A keyframe is replaced when fewer inliers than this remain...
    pub min_keyframe_inliers: usize,
    /// ... or fewer than this fraction of its features with a disparity (in turbid water half
    /// the corners have none, and counting them replaced the keyframe at every frame).
    pub keyframe_inlier_ratio: f64,
    /// A frame with fewer corners with a valid disparity than this does not become a keyframe
    /// (blank water).
    pub min_keyframe_features: usize,
    /// Place the KLT guesses with the predicted motion (else: where each feature was last seen).
    pub predict_tracks: bool,
    /// Tracked frames the velocity is measured over.
    pub velocity_frames: usize,
    /// Only solves with this many inliers teach the gyro bias.
    pub bias_min_inliers: usize,
    /// Tracked frames (consecutive) the gravity direction is measured over.
    pub gravity_frames: usize,
    /// Fraction of the measured tilt error corrected at each tracked frame (0: no correction).
    pub tilt_gain: f64,
    /// Tilt errors below this are left alone (rad): the accelerometer bias, unknown, makes
    /// gravity look tilted by `b_a / g` (about 0.2-0.4 deg for MEMS IMUs), so the filter bounds
    /// the drift beyond that rather than chasing the bias.
    pub tilt_deadband_rad: f64,
    /// With an accelerometer, turn the whole run so far (rigidly, about the world origin) onto
    /// the first gravity measurement of the vision poses and the accelerometer (see
    /// `StereoOdometry::correct_tilt`).
    pub level_at_first_gravity: bool,
    /// That first measurement spans this long (s): 1 mm of position noise tilts it by about
    /// 0.2 deg over 0.5 s (it falls with the square of the span).
    pub level_span_s: f64,
    /// The local window's bundle adjustment at each keyframe.
    pub window: WindowParams,
    pub seed: u64,
}

impl Default for VoParams {
    fn default() -> Self {
        Self {
            disparity: DisparityParams::default(),
            features: FeatureParams::default(),
            klt: KltParams::default(),
            ransac: RansacParams::default(),
            // Huber at a Mahalanobis distance of 2: a few slipped tracks among the inliers
            // pulled plain least squares on the reprojection error by millimetres per frame.
            lm: LmParams {
                huber: Some(2.0),
                ..LmParams::default()
            },
            motion_cost: MotionCost::default(),
            error_model: ErrorModel::default(),
            bias: BiasParams::default(),
            offset: OffsetParams::default(),
            min_keyframe_inliers: 50,
            keyframe_inlier_ratio: 0.3,
            min_keyframe_features: 100,
            predict_tracks: true,
            velocity_frames: 5,
            bias_min_inliers: 60,
            gravity_frames: 30,
            tilt_gain: 0.05,
            tilt_deadband_rad: 0.5_f64.to_radians(),
            level_at_first_gravity: true,
            level_span_s: 0.5,
            window: WindowParams::default(),
            seed: 1,
        }
    }
}

/// The error the LM refinement of a frame's motion minimises (RANSAC always scores 3D
/// errors).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MotionCost {
    /// The reprojection error of the keyframe's points in the current rectified images
    /// (pixel and disparity), with the keyframe points' covariance carried into the image.
    #[default]
    Reprojection,
    /// The covariance-weighted 3D error between the two frames' triangulated points.
    Point3d,
}
