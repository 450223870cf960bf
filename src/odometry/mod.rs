//! The odometry: the stereo / trinocular path frame by frame (orchestration of the rooms below
//! it, no image compute of its own):
//! rectify every camera, disparity of the rectified reference image (multi-baseline for the
//! trinocular rig), KLT tracks in the reference camera from the current keyframe, 3D-3D
//! correspondences from the disparities at the keyframe and the frame with the error model,
//! RANSAC over Horn's closed form (each new best model refit on its inliers, LO-RANSAC),
//! Levenberg-Marquardt on the inliers minimising their reprojection error in the current
//! rectified images (pixel and disparity; [`MotionCost`]), and the pose as the keyframe's pose
//! times the motion from it. Measuring against a keyframe rather than the
//! previous frame keeps the per-frame errors from adding up while the keyframe lasts. A new
//! keyframe (with fresh features) is taken when the inliers fall below `keyframe_inlier_ratio`
//! of the keyframe's features that have a disparity or below `min_keyframe_inliers`, and only
//! from a frame with texture (at least `min_keyframe_features` corners): through blank water
//! the old keyframe stays. The new keyframe keeps the old one's inlier features under their ids
//! (fresh corners fill the rest), and a bundle adjustment over the last keyframes and the
//! landmarks they share refines their poses (`window`); the frames measured from
//! a keyframe move with it.
//!
//! Every frame's pose is first predicted: the rotation from the inertial aid (gyro integrated
//! with the online bias, or the orientation sensor) or, without one, the previous frame's
//! rotation increment; the position from the world velocity of the last tracked frames. The
//! prediction places the KLT guesses (each feature moved from where it was last seen by the
//! predicted motion, at its depth; from the keyframe directly after a lost frame), gives RANSAC
//! its one-point hypotheses with the rotation known, and enters the LM solve as a rotation
//! prior weighted by its covariance (gyro noise plus bias uncertainty). Vision rotations
//! between each keyframe and its frames feed the gyro bias estimate.
//!
//! Every disparity is corrected by an online estimate of a constant offset
//! ([`crate::stereo::offset`]: a principal-point error between the cameras makes depths wrong
//! by `δ / d` and motions too long or short): each well-solved frame measures it with a few
//! Gauss-Newton rounds on the offset and the motion together, and the estimate moves when a
//! keyframe is replaced. Scenes at one depth cannot tell an offset from a change of scale, and
//! their weak measurements are dropped, so the offset stays at zero there.
//!
//! Frames where the motion cannot be estimated (too few tracks, no consensus) take the
//! predicted pose: orientation from the IMU, position from the constant velocity (without an
//! IMU, both from constant velocity), are marked lost, and the trajectory re-initialises from
//! a new keyframe at the next frame.
//!
//! # Files
//! - [`front_end`]: the per-frame work that depends on the images alone (rectification,
//!   disparity, the KLT pyramid), run ahead of the odometry on its own thread.
//! - [`params`]: [`VoParams`] and the cost the motion is refined with.
//! - `stereo`: [`StereoOdometry`], each frame's update as named steps (predict, track the
//!   keyframe's features, solve the motion, replace the keyframe, update the motion model).
//! - `keyframe`: the keyframe, its features' guesses in the next frame, taking a new one.
//! - `solver`: the stereo solver (3D-3D pairs, RANSAC + Horn, LM, the disparity offset).
//! - `inertial`: the inertial aid's glue (rotation prior, velocity, dead reckoning, gravity).
//! - `window`: the local window of keyframes and landmarks and its bundle adjustment.
//! - [`bundle`]: the bundle adjustment itself (monocular and stereo views, gyro priors), shared
//!   with the monocular path.

pub mod bundle;
pub mod front_end;
mod inertial;
mod keyframe;
pub mod mono;
pub mod params;
mod solver;
mod stereo;
mod window;

use serde::Serialize;

use crate::stereo::rectify::RectifyError;

pub use front_end::{FrontEnd, PreparedFrame, disparity_at};
pub use mono::{MonoOdometry, MonoParams};
pub use params::{MotionCost, VoParams};
pub use stereo::{RectPoint, StereoOdometry, rect_points_in_world};
pub use window::{WindowParams, WindowReport};

/// Time spent per stage, summed over the frames (milliseconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageMs {
    pub rectify: f64,
    pub disparity: f64,
    pub tracks: f64,
    pub motion: f64,
    /// The local window's bundle adjustments.
    pub bundle: f64,
}

/// Where a frame's pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// Measured from the tracks (or the first frame).
    Vision,
    /// Lost: orientation from the IMU, position from the constant velocity.
    Inertial,
    /// Lost, without an IMU: constant velocity.
    ConstantVelocity,
    /// No pose: the monocular path has no map yet.
    Uninitialised,
}

impl PoseSource {
    /// The name written in `frames.csv`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Vision => "vision",
            Self::Inertial => "inertial",
            Self::ConstantVelocity => "constant_velocity",
            Self::Uninitialised => "uninitialised",
        }
    }
}

/// What happened at one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameStatus {
    pub t_ns: i64,
    pub tracks: usize,
    pub correspondences: usize,
    pub inliers: usize,
    pub lost: bool,
    pub source: PoseSource,
    pub keyframe: bool,
}

/// Errors setting up the odometry.
#[derive(Debug, thiserror::Error)]
pub enum OdometryError {
    #[error("rectification: {0}")]
    Rectify(#[from] RectifyError),
    #[error("{0}")]
    Setup(String),
}
