//! Orchestration of the stereo / trinocular path, frame by frame (no compute of its own):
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
//! the old keyframe stays.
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
//! them when texture returns, continuous with the poses before the gap.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use image::GrayImage;
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::eval::align::Similarity;
use crate::eval::formats::{PoseMatrix, Trajectory, TrajectoryFormat, TrajectoryPose};
use crate::eval::{Alignment, EvalParams, evaluate};
use crate::geometry::lm::{
    LmParams, LmReport, PointPair, RotationPrior, StereoObservation, disparity_offset_step,
    refine_with_prior,
};
use crate::geometry::ransac::{RansacParams, ransac_rigid, ransac_with_rotation};
use crate::imu::{BiasParams, BodyRotation, InertialAid};
use crate::io::tum::StampedPose;
use crate::map::MapPoint;
use crate::rig::Calibration;
use crate::rig::calib::PairOrientation;
use crate::stereo::disparity::{Along, DisparityParams, Partner};
use crate::stereo::offset::{DisparityOffsetEstimator, OffsetParams};
use crate::stereo::points::{ErrorModel, RectifiedGeometry};
use crate::stereo::rectify::{Rectification, RectifyError, RectifyParams};
use crate::stereo::{DisparityMap, compute_disparity_multi};
use crate::track::features::{FeatureParams, good_features};
use crate::track::klt::{KltParams, PointTemplates, Pyramid, templates, track_with};

/// Gravity in the world frame (z up; the world is gravity-aligned whenever an accelerometer
/// aids the odometry: it starts at the accelerometer's level and is levelled again by the first
/// gravity measurement of the vision poses, see `StereoOdometry::correct_tilt`).
fn gravity_in_world() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -crate::imu::GRAVITY_M_S2)
}

/// Weight of each new gravity measurement in the low-passed one.
const GRAVITY_SMOOTHING: f64 = 0.1;

/// Gauss-Newton rounds of one frame's disparity-offset measurement at most.
const OFFSET_ROUNDS: usize = 4;

/// Features tried with each set of KLT guesses before the frame's tracking.
const PROBE_FEATURES: usize = 48;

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

/// Time spent per stage, summed over the frames (milliseconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageMs {
    pub rectify: f64,
    pub disparity: f64,
    pub tracks: f64,
    pub motion: f64,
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
}

impl PoseSource {
    /// The name written in `frames.csv`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Vision => "vision",
            Self::Inertial => "inertial",
            Self::ConstantVelocity => "constant_velocity",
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
pub enum PipelineError {
    #[error("rectification: {0}")]
    Rectify(#[from] RectifyError),
    #[error("{0}")]
    Setup(String),
}

/// The frame that tracks and motions are measured from.
struct Keyframe {
    t_ns: i64,
    pyramid: Pyramid,
    /// Each feature's KLT templates in `pyramid`, computed once for every frame tracked from it.
    templates: Vec<PointTemplates>,
    disparity: DisparityMap,
    world_from_rect: Isometry3<f64>,
    /// Features in the keyframe, and where each was last seen.
    points: Vec<(u64, Vector2<f64>)>,
    /// Each feature's point in the keyframe's rectified camera, where its disparity is valid.
    points_in_rect: Vec<Option<Vector3<f64>>>,
    last_seen: Vec<Vector2<f64>>,
    /// The disparity offset its frames are measured with (px).
    offset_px: f64,
}

/// The per-frame work that depends on the images alone: rectification of every camera, the
/// (multi-baseline) disparity of the reference image, and its KLT pyramid. Cheap to clone (the
/// remap tables are shared), so frames can be prepared on another thread ahead of the
/// odometry: the results are the same as preparing them in line.
#[derive(Debug, Clone)]
pub struct FrontEnd {
    rect: Arc<Rectification>,
    /// (rectified camera index in the remap, direction, baseline ratio) of each partner.
    partners: Vec<(usize, Along, f32)>,
    disparity: DisparityParams,
    klt_levels: usize,
}

/// One frame's images after the [`FrontEnd`].
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub t_ns: i64,
    /// The rectified reference image.
    pub reference: GrayImage,
    pub disparity: DisparityMap,
    pub pyramid: Pyramid,
    /// Time spent: `rectify`, `disparity`, and the pyramid under `tracks`.
    pub ms: StageMs,
}

impl FrontEnd {
    /// Rectify, match and build the pyramid of one synchronised frame (images in the order of
    /// the odometry's cameras).
    ///
    /// # Errors
    /// Images that do not match the calibration.
    pub fn prepare(&self, t_ns: i64, images: &[GrayImage]) -> Result<PreparedFrame, PipelineError> {
        let start = Instant::now();
        let mut rectified = images
            .iter()
            .enumerate()
            .map(|(i, img)| self.rect.remap(self.rect.cameras()[i], img))
            .collect::<Result<Vec<_>, _>>()?;
        let t1 = Instant::now();
        let partners: Vec<Partner<'_>> = self
            .partners
            .iter()
            .map(|&(i, along, ratio)| Partner {
                image: &rectified[i],
                along,
                ratio,
            })
            .collect();
        let disparity = compute_disparity_multi(&rectified[0], &partners, &self.disparity)
            .map_err(|e| PipelineError::Setup(e.to_string()))?;
        let t2 = Instant::now();
        let pyramid = Pyramid::new(&rectified[0], self.klt_levels);
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        Ok(PreparedFrame {
            t_ns,
            reference: rectified.swap_remove(0),
            disparity,
            pyramid,
            ms: StageMs {
                rectify: ms(start, t1),
                disparity: ms(t1, t2),
                tracks: ms(t2, t3),
                motion: 0.0,
            },
        })
    }
}

/// The running odometry.
pub struct StereoOdometry {
    params: VoParams,
    front: FrontEnd,
    geometry: RectifiedGeometry,
    body_from_rect: Isometry3<f64>,
    world_from_rect: Isometry3<f64>,
    inertial: Option<InertialAid>,
    /// The previous frame's time and whether it was tracked from the keyframe.
    previous: Option<(i64, bool)>,
    /// `rect_prev_from_rect_cur` rotation of the last frame (constant rotation rate).
    last_rotation_step: UnitQuaternion<f64>,
    /// Poses (`world_from_rect`) of the last tracked frames, and the world velocity from them
    /// (of the IMU with an accelerometer, else of the reference camera).
    recent: VecDeque<(i64, Isometry3<f64>)>,
    velocity_in_world_m_s: Vector3<f64>,
    /// Gravity as the vision poses and the accelerometer see it (low-passed; it absorbs the
    /// remaining tilt and the accelerometer bias, so dead reckoning uses it rather than -z).
    gravity_seen: Option<Vector3<f64>>,
    /// Whether the first gravity measurement has come (and, with `level_at_first_gravity`,
    /// levelled the world), and the rotation it turned the world by.
    levelled: bool,
    levelling: Option<UnitQuaternion<f64>>,
    /// The last tracked frame: time, pose and IMU velocity (dead reckoning starts there).
    anchor: Option<(i64, Isometry3<f64>, Vector3<f64>)>,
    last_bias_commit_ns: Option<i64>,
    /// The disparity offset; its estimate changes only when a keyframe is taken.
    offset: DisparityOffsetEstimator,
    keyframe: Option<Keyframe>,
    /// The last frame's disparity and rectified reference image (for the map).
    last_frame: Option<(DisparityMap, GrayImage)>,
    next_id: u64,
    /// Keyframes taken so far.
    pub keyframes: usize,
    rng: ChaCha8Rng,
    pub stage_ms: StageMs,
    pub statuses: Vec<FrameStatus>,
    pub body_poses: Vec<StampedPose>,
}

impl StereoOdometry {
    /// Set up for the cameras `cameras` of `calib` (reference first), starting at
    /// `world_from_body` (identity, or the gravity-aligned start of [`InertialAid::level_start`]).
    ///
    /// # Errors
    /// A calibration that cannot be rectified, or fewer than two cameras.
    pub fn new(
        calib: &Calibration,
        cameras: &[usize],
        world_from_body: Isometry3<f64>,
        params: VoParams,
    ) -> Result<Self, PipelineError> {
        if cameras.len() < 2 {
            return Err(PipelineError::Setup(
                "stereo odometry needs at least two cameras".into(),
            ));
        }
        let rect = Rectification::new(calib, cameras, &RectifyParams::default())?;
        let mut pairs = rect.pairs().to_vec();
        pairs.sort_by_key(|p| p.orientation != PairOrientation::Horizontal);
        if pairs.iter().any(|p| p.baseline_m <= 0.0) {
            return Err(PipelineError::Setup(
                "partners must sit right of / below the reference camera".into(),
            ));
        }
        let b0 = pairs[0].baseline_m;
        let along0 = if pairs[0].orientation == PairOrientation::Horizontal {
            Along::X
        } else {
            Along::Y
        };
        let partners = pairs
            .iter()
            .map(|p| {
                let along = if p.orientation == PairOrientation::Horizontal {
                    Along::X
                } else {
                    Along::Y
                };
                let index = cameras.iter().position(|&c| c == p.other).unwrap_or(0);
                (index, along, (p.baseline_m / b0) as f32)
            })
            .collect();
        if along0 != Along::X {
            return Err(PipelineError::Setup(
                "the first pair must be horizontal".into(),
            ));
        }
        let cam = rect.camera();
        let geometry = RectifiedGeometry {
            focal_px: cam.fx,
            cx: cam.cx,
            cy: cam.cy,
            baseline_m: b0,
        };
        let body_from_rect = rect
            .body_from_rect(cameras[0])
            .ok_or_else(|| PipelineError::Setup("no rectified reference".into()))?;
        let (params_disparity, klt_levels) = (params.disparity.clone(), params.klt.levels);
        let offset = DisparityOffsetEstimator::new(params.offset);
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            params,
            geometry,
            body_from_rect,
            world_from_rect: world_from_body * body_from_rect,
            inertial: None,
            previous: None,
            last_rotation_step: UnitQuaternion::identity(),
            recent: VecDeque::new(),
            velocity_in_world_m_s: Vector3::zeros(),
            anchor: None,
            gravity_seen: None,
            levelled: false,
            levelling: None,
            last_bias_commit_ns: None,
            offset,
            keyframe: None,
            last_frame: None,
            next_id: 0,
            keyframes: 0,
            front: FrontEnd {
                rect: Arc::new(rect),
                partners,
                disparity: params_disparity,
                klt_levels,
            },
            stage_ms: StageMs::default(),
            statuses: Vec::new(),
            body_poses: Vec::new(),
        })
    }

    /// Aid the odometry with an IMU or orientation sensor.
    #[must_use]
    pub fn with_inertial(mut self, aid: InertialAid) -> Self {
        self.inertial = Some(aid);
        self
    }

    /// Whether the world frame is final: the first gravity measurement has levelled it (see
    /// `VoParams::level_at_first_gravity`), or nothing will (no accelerometer, levelling off,
    /// or [`Self::give_up_levelling`]). Until then the poses and [`Self::frame_points`] may
    /// still turn by [`Self::levelling`].
    pub fn world_settled(&self) -> bool {
        self.levelled
            || !self.params.level_at_first_gravity
            || !self.inertial.as_ref().is_some_and(|a| a.has_gyro())
    }

    /// The rotation (about the world origin) that levelling turned the run by, once it has:
    /// what the points taken before it need to join the map.
    pub fn levelling(&self) -> Option<UnitQuaternion<f64>> {
        self.levelling
    }

    /// Keep the world frame as it is (no levelling from now on): for a caller that cannot wait
    /// longer for the first gravity measurement.
    pub fn give_up_levelling(&mut self) {
        self.levelled = true;
    }

    /// Turn the whole run so far by `c` about the world origin: a rigid change of the world
    /// frame (every pose, the keyframe, the recent poses, the velocity and gravity turn).
    fn turn_world(&mut self, c: &UnitQuaternion<f64>) {
        let turn = Isometry3::from_parts(Translation3::identity(), *c);
        self.world_from_rect = turn * self.world_from_rect;
        if let Some(kf) = self.keyframe.as_mut() {
            kf.world_from_rect = turn * kf.world_from_rect;
        }
        for (_, pose) in self.recent.iter_mut() {
            *pose = turn * *pose;
        }
        if let Some((_, pose, v)) = self.anchor.as_mut() {
            *pose = turn * *pose;
            *v = c * *v;
        }
        for p in &mut self.body_poses {
            p.world_from_frame = turn * p.world_from_frame;
        }
        self.velocity_in_world_m_s = c * self.velocity_in_world_m_s;
        self.gravity_seen = self.gravity_seen.map(|g| c * g);
    }

    /// `body_from_rect` of the reference camera.
    pub fn body_from_rect(&self) -> Isometry3<f64> {
        self.body_from_rect
    }

    /// The gyro bias estimate (rad/s, IMU frame), when a gyro aids the odometry.
    pub fn gyro_bias_rad_s(&self) -> Option<Vector3<f64>> {
        self.inertial
            .as_ref()
            .and_then(InertialAid::gyro_bias_rad_s)
    }

    /// The inertial rotation `rect0_from_rect1` between two frame times, with the covariance of
    /// a right perturbation in the rectified frame.
    fn rect_rotation(&self, t0_ns: i64, t1_ns: i64) -> Option<BodyRotation> {
        let r = self.inertial.as_ref()?.body_rotation(t0_ns, t1_ns).ok()?;
        let q = self.body_from_rect.rotation;
        let a = q.inverse().to_rotation_matrix().into_inner();
        Some(BodyRotation {
            body0_from_body1: q.inverse() * r.body0_from_body1 * q,
            cov_rad2: a * r.cov_rad2 * a.transpose(),
        })
    }

    fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        (p.z > 1e-6).then(|| {
            let g = &self.geometry;
            Vector2::new(g.focal_px * p.x / p.z + g.cx, g.focal_px * p.y / p.z + g.cy)
        })
    }

    fn ray(&self, px: &Vector2<f64>) -> Vector3<f64> {
        let g = &self.geometry;
        Vector3::new((px.x - g.cx) / g.focal_px, (px.y - g.cy) / g.focal_px, 1.0)
    }

    /// Where each keyframe feature should appear in the current frame, as offsets from the
    /// feature (the KLT guess): moved by the predicted motion from where it was last seen (the
    /// previous frame was tracked) or from the keyframe (it was not).
    fn guesses(
        &self,
        kf: &Keyframe,
        world_from_prev: &Isometry3<f64>,
        world_from_pred: &Isometry3<f64>,
        prev_tracked: bool,
    ) -> Vec<Vector2<f64>> {
        let (from, from_pixels): (Isometry3<f64>, &[Vector2<f64>]) = if prev_tracked {
            (*world_from_prev, &kf.last_seen)
        } else {
            (kf.world_from_rect, &[])
        };
        let pred_from_from = world_from_pred.inverse() * from;
        let from_from_kf = from.inverse() * kf.world_from_rect;
        kf.points
            .iter()
            .enumerate()
            .map(|(i, (_, p))| {
                let seen = from_pixels.get(i).copied().unwrap_or(*p);
                let moved = match kf.points_in_rect[i] {
                    Some(x_kf) => {
                        let z = (from_from_kf * nalgebra::Point3::from(x_kf)).z;
                        let x_from = self.ray(&seen) * z;
                        self.project(&(pred_from_from * nalgebra::Point3::from(x_from)).coords)
                    }
                    None => self.project(&(pred_from_from.rotation * self.ray(&seen))),
                };
                moved.unwrap_or(seen) - p
            })
            .collect()
    }

    /// The world velocity at the last of the recent tracked frames. With an accelerometer, of
    /// the IMU and IMU-consistent (Forster et al. eq. 33 between the first and last recent
    /// frames: `p_k = p_j + v_j T + g T²/2 + R_j dp`, `v_k = v_j + g T + R_j dv`); else the mean
    /// velocity of the reference camera over the recent frames.
    fn measured_velocity(&self) -> Option<Vector3<f64>> {
        let n = self.recent.len();
        let first = n.saturating_sub(self.params.velocity_frames.max(1) + 1);
        let (&(tj, wj), &(tk, wk)) = (self.recent.get(first)?, self.recent.back()?);
        let span_s = (tk - tj) as f64 * 1e-9;
        if span_s <= 0.0 {
            return None;
        }
        let Some(aid) = self.inertial.as_ref().filter(|a| a.has_gyro()) else {
            return Some((wk.translation.vector - wj.translation.vector) / span_s);
        };
        let pre = aid.preintegrated(tj, tk)?;
        let rect_from_imu = self.body_from_rect.inverse() * aid.body_from_imu_pose();
        let (imu_j, imu_k) = (wj * rect_from_imu, wk * rect_from_imu);
        let g = self.gravity();
        let vj = (imu_k.translation.vector
            - imu_j.translation.vector
            - g * (0.5 * span_s * span_s)
            - imu_j.rotation * pre.delta_p_m)
            / span_s;
        Some(vj + g * span_s + imu_j.rotation * pre.delta_v_m_s)
    }

    /// Gravity in the world as the vision poses and the accelerometer see it over the recent
    /// tracked frames `j < m < k`: eliminating the unknown velocity from Forster's position
    /// equations `p_i = p_j + v_j T_i + g T_i²/2 + R_j dp_ji` (i = m, k) gives
    /// `g = 2 (A_k / T_k - A_m / T_m) / (T_k - T_m)` with `A_i = p_i - p_j - R_j dp_ji`. A tilt
    /// of the vision orientation turns this estimate away from the world's -z (and the
    /// accelerometer bias, unknown, adds its `b_a / g` radians). At least `min_frames` frames
    /// (5 or more) over at least `min_span_s`.
    fn measured_gravity(&self, min_frames: usize, min_span_s: f64) -> Option<Vector3<f64>> {
        let aid = self.inertial.as_ref().filter(|a| a.has_gyro())?;
        let n = self.recent.len();
        if n < min_frames.max(5) {
            return None;
        }
        let span_s = (self.recent[n - 1].0 - self.recent[0].0) as f64 * 1e-9;
        if span_s < min_span_s {
            return None;
        }
        let (tj, wj) = self.recent[0];
        let (tm, wm) = self.recent[n / 2];
        let (tk, wk) = self.recent[n - 1];
        let rect_from_imu = self.body_from_rect.inverse() * aid.body_from_imu_pose();
        let (imu_j, imu_m, imu_k) = (wj * rect_from_imu, wm * rect_from_imu, wk * rect_from_imu);
        let (pm, pk) = (aid.preintegrated(tj, tm)?, aid.preintegrated(tj, tk)?);
        let a = |imu_i: &Isometry3<f64>, dp: &Vector3<f64>| {
            imu_i.translation.vector - imu_j.translation.vector - imu_j.rotation * dp
        };
        let (t_m, t_k) = (pm.dt_s, pk.dt_s);
        if !(t_m > 0.0 && t_k > t_m) {
            return None;
        }
        let g =
            (a(&imu_k, &pk.delta_p_m) / t_k - a(&imu_m, &pm.delta_p_m) / t_m) * (2.0 / (t_k - t_m));
        Some(g)
    }

    /// Turn the trajectory (about the current camera) by `tilt_gain` of the rotation that
    /// takes the measured gravity onto the world's -z: a complementary filter that bounds the
    /// roll and pitch drift of the vision rotations with the accelerometer. The keyframe and the
    /// recent poses turn with it, so the motion stays continuous.
    ///
    /// The first measurement levels the world instead (`level_at_first_gravity`; over the
    /// first `level_span_s` of tracked frames, so that a blackout soon after the start is
    /// crossed in a level world): the whole run so far turns, rigidly about the origin, so that
    /// it reads -z. The start's level came from the accelerometer alone and carries the rig's
    /// acceleration over its window (a diver swaying at 0.2 m/s² tilts it by a degree; 1-2.2
    /// deg on the simulator's dives), which the filter, pulling towards -z ever after, would
    /// take out frame by frame: a non-rigid error no alignment removes. This measurement has
    /// the vision poses take the acceleration out. What remains is the
    /// accelerometer bias's apparent tilt `|b_a| / g` at the orientation of the first
    /// measurement (0.2-0.4 deg for MEMS IMUs; the bias separates from gravity only as the rig
    /// turns far, which a survey's few degrees of roll and pitch do not): the world is level to
    /// within it, and the deadband keeps the filter from chasing the change of that tilt as
    /// the rig turns.
    fn correct_tilt(&mut self) {
        let levelling = !self.levelled && self.params.level_at_first_gravity;
        let measured = if levelling {
            self.measured_gravity(0, self.params.level_span_s)
        } else {
            self.measured_gravity(self.params.gravity_frames + 1, 0.0)
        };
        let Some(mut g) = measured else {
            return;
        };
        let norm = crate::imu::GRAVITY_M_S2;
        if (g.norm() - norm).abs() > 0.05 * norm {
            return;
        }
        if !self.levelled {
            self.levelled = true;
            if self.params.level_at_first_gravity
                && let Some(c) = UnitQuaternion::rotation_between(&g, &gravity_in_world())
            {
                self.turn_world(&c);
                self.levelling = Some(c);
                g = c * g;
            }
        }
        if self.params.tilt_gain <= 0.0 {
            return;
        }
        self.gravity_seen = Some(match self.gravity_seen {
            Some(seen) => seen + (g - seen) * GRAVITY_SMOOTHING,
            None => g,
        });
        let Some(full) = UnitQuaternion::rotation_between(&g, &gravity_in_world()) else {
            return;
        };
        let (angle, axis) = (full.angle(), full.scaled_axis());
        if angle <= self.params.tilt_deadband_rad {
            return;
        }
        let excess = (angle - self.params.tilt_deadband_rad) / angle;
        let c = UnitQuaternion::from_scaled_axis(axis * (excess * self.params.tilt_gain));
        let centre = self.world_from_rect.translation.vector;
        let turn = |pose: &Isometry3<f64>| {
            Isometry3::from_parts(
                Translation3::from(centre + c * (pose.translation.vector - centre)),
                UnitQuaternion::new_normalize((c * pose.rotation).into_inner()),
            )
        };
        self.world_from_rect = turn(&self.world_from_rect);
        if let Some(kf) = self.keyframe.as_mut() {
            kf.world_from_rect = turn(&kf.world_from_rect);
        }
        for (_, pose) in self.recent.iter_mut() {
            *pose = turn(pose);
        }
        self.velocity_in_world_m_s = c * self.velocity_in_world_m_s;
        self.gravity_seen = self.gravity_seen.map(|g| c * g);
    }

    /// Gravity for dead reckoning: as seen, else the world's.
    fn gravity(&self) -> Vector3<f64> {
        self.gravity_seen.unwrap_or_else(gravity_in_world)
    }

    /// The position of the reference camera at `t_ns` dead-reckoned with the accelerometer from
    /// the last tracked frame, given the camera's predicted rotation; `None` without an
    /// accelerometer or samples.
    fn dead_reckoned(
        &self,
        t_ns: i64,
        world_from_rect_rotation: &UnitQuaternion<f64>,
    ) -> Option<Vector3<f64>> {
        let (ta, wa, va) = self.anchor?;
        let aid = self.inertial.as_ref()?;
        let pre = aid.preintegrated(ta, t_ns)?;
        let rect_from_imu = self.body_from_rect.inverse() * aid.body_from_imu_pose();
        let imu_a = wa * rect_from_imu;
        let span_s = pre.dt_s;
        let p_imu = imu_a.translation.vector
            + va * span_s
            + self.gravity() * (0.5 * span_s * span_s)
            + imu_a.rotation * pre.delta_p_m;
        // The camera sits at `-R_world_rect * rect_from_imu.t` from the IMU.
        Some(p_imu - world_from_rect_rotation * rect_from_imu.translation.vector)
    }

    /// The last frame's points in the world (every `step`-th pixel with a valid disparity and a
    /// depth standard deviation below `max_sigma_z_m`), with their covariances and intensities,
    /// for the map; empty before the first frame.
    pub fn frame_points(&self, step: usize, max_sigma_z_m: f64) -> Vec<MapPoint> {
        let Some((disparity, image)) = &self.last_frame else {
            return Vec::new();
        };
        let max_var = max_sigma_z_m * max_sigma_z_m;
        self.geometry
            .points(
                disparity,
                &self.params.error_model,
                step,
                self.offset.offset_px(),
            )
            .into_iter()
            .filter(|p| p.cov_in_rect[(2, 2)] <= max_var)
            .map(|p| {
                let v = image
                    .get_pixel_checked(p.pixel.x as u32, p.pixel.y as u32)
                    .map_or(0, |px| px.0[0]);
                MapPoint::from_rect(
                    &self.world_from_rect,
                    &p.p_in_rect,
                    &p.cov_in_rect,
                    [v, v, v],
                )
            })
            .collect()
    }

    /// The reference camera's position (the eye of the last frame's points).
    pub fn eye_in_world(&self) -> Vector3<f64> {
        self.world_from_rect.translation.vector
    }

    /// The predicted guesses, or the last-seen ones when a probe of a few features tracks
    /// better with those (a poor motion prediction, e.g. jerky hand-held motion without an
    /// IMU): both are tried on every `n / probe` -th feature and the one with more tracks wins
    /// (ties to an inertial prediction; a constant-velocity one must win outright).
    fn choose_guesses(
        &self,
        kf: &Keyframe,
        next: &Pyramid,
        world_from_prev: &Isometry3<f64>,
        world_from_pred: &Isometry3<f64>,
        prev_tracked: bool,
    ) -> Vec<Vector2<f64>> {
        let last: Vec<Vector2<f64>> = kf
            .points
            .iter()
            .zip(&kf.last_seen)
            .map(|(p, s)| s - p.1)
            .collect();
        if !self.params.predict_tracks {
            return last;
        }
        let predicted = self.guesses(kf, world_from_prev, world_from_pred, prev_tracked);
        if predicted == last {
            return last;
        }
        let step = (kf.points.len() / PROBE_FEATURES).max(1);
        let probe: Vec<usize> = (0..kf.points.len()).step_by(step).collect();
        let points: Vec<(u64, Vector2<f64>)> = probe.iter().map(|&i| kf.points[i]).collect();
        let score = |g: &[Vector2<f64>]| {
            let sub: Vec<Vector2<f64>> = probe.iter().map(|&i| g[i]).collect();
            let templates: Vec<&PointTemplates> = probe.iter().map(|&i| &kf.templates[i]).collect();
            track_with(
                &kf.pyramid,
                &templates,
                next,
                &points,
                Some(&sub),
                &self.params.klt,
            )
            .len()
        };
        let (from_last, from_predicted) = (score(&last), score(&predicted));
        // The inertial prediction is trusted on ties; the constant-velocity one (no IMU) only
        // when it tracks more (it misleads on jerky hand-held motion, and helps where the
        // image moves far between frames, as when driving).
        let wins = if self.inertial.is_some() {
            from_predicted >= from_last
        } else {
            from_predicted > from_last
        };
        if wins { predicted } else { last }
    }

    /// This frame's measurement of the disparity offset from its inlier tracks: Gauss-Newton
    /// rounds on the offset, each rebuilding the observations at the new offset and refining
    /// the motion with them (no inertial prior: the offset must come from the images), from
    /// `offset_px` and the solved `cur_from_kf`. The estimate and its information, or `None`
    /// when it is too weak to count ([`OffsetParams::min_information`]).
    fn measure_offset(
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

    /// The disparity offset the current keyframe's frames are measured with (px).
    pub fn disparity_offset_px(&self) -> f64 {
        self.offset.offset_px()
    }

    /// The rectified reference camera: focal length, principal point, first pair's baseline.
    pub fn geometry(&self) -> RectifiedGeometry {
        self.geometry
    }

    /// Search `n` disparities (at least 1) instead of the parameters' number.
    #[must_use]
    pub fn with_disparities(mut self, n: u32) -> Self {
        self.params.disparity.num_disparities = n.max(1);
        self.front.disparity.num_disparities = n.max(1);
        self
    }

    /// The per-frame work that depends on the images alone, to run ahead of [`Self::push_prepared`]
    /// on another thread.
    pub fn front_end(&self) -> FrontEnd {
        self.front.clone()
    }

    /// Process one synchronised frame (images in the order of `cameras` given to `new`).
    ///
    /// # Errors
    /// Images that do not match the calibration.
    pub fn push(&mut self, t_ns: i64, images: &[GrayImage]) -> Result<FrameStatus, PipelineError> {
        let frame = self.front.prepare(t_ns, images)?;
        Ok(self.push_prepared(frame))
    }

    /// Process one frame prepared by [`FrontEnd::prepare`] (of this odometry's
    /// [`Self::front_end`]); the same result as [`Self::push`] on its images.
    pub fn push_prepared(&mut self, frame: PreparedFrame) -> FrameStatus {
        let PreparedFrame {
            t_ns,
            reference,
            disparity,
            pyramid,
            ms,
        } = frame;
        let t2 = Instant::now();

        // The predicted pose: rotation from the IMU (or the last rotation step), position from
        // the world velocity.
        let world_from_prev = self.world_from_rect;
        let (prev_t_ns, prev_tracked) = self.previous.unwrap_or((t_ns, true));
        let inertial_step = self.rect_rotation(prev_t_ns, t_ns);
        let rotation_step = inertial_step.map_or(self.last_rotation_step, |r| r.body0_from_body1);
        let dt_s = (t_ns - prev_t_ns) as f64 * 1e-9;
        let mut world_from_pred = Isometry3::from_parts(
            Translation3::from(
                world_from_prev.translation.vector + self.velocity_in_world_m_s * dt_s,
            ),
            world_from_prev.rotation * rotation_step,
        );
        // With an accelerometer, the position is dead-reckoned from the last tracked frame.
        if let Some(p) = self.dead_reckoned(t_ns, &world_from_pred.rotation) {
            world_from_pred.translation = Translation3::from(p);
        }

        let mut status = FrameStatus {
            t_ns,
            tracks: 0,
            correspondences: 0,
            inliers: 0,
            lost: false,
            source: PoseSource::Vision,
            keyframe: false,
        };
        let mut t3 = Instant::now();
        let mut new_keyframe = self.keyframe.is_none();
        let mut seen = None;
        if let Some(kf) = &self.keyframe {
            let guesses = self.choose_guesses(
                kf,
                &pyramid,
                &world_from_prev,
                &world_from_pred,
                prev_tracked,
            );
            let templates: Vec<&PointTemplates> = kf.templates.iter().collect();
            let tracks = track_with(
                &kf.pyramid,
                &templates,
                &pyramid,
                &kf.points,
                Some(&guesses),
                &self.params.klt,
            );
            t3 = Instant::now();
            status.tracks = tracks.len();
            // Tracks with a disparity at both ends, and their 3D pairs at the keyframe's offset.
            let matched: Vec<(Match, (PointPair, Vector3<f64>))> = tracks
                .iter()
                .filter_map(|t| {
                    let m = Match {
                        from: t.from,
                        disparity_from: f64::from(disparity_at(&kf.disparity, &t.from)?),
                        to: t.to,
                        disparity_to: f64::from(disparity_at(&disparity, &t.to)?),
                    };
                    let at = m.at_offset(&self.geometry, &self.params.error_model, kf.offset_px)?;
                    Some((m, at))
                })
                .collect();
            let pairs: Vec<PointPair> = matched.iter().map(|(_, (p, _))| *p).collect();
            status.correspondences = pairs.len();
            // The inertial rotation keyframe -> frame as a prior on `cur_from_kf`: the inverse
            // of `kf_from_cur = R Exp(e)` is `Exp(-e) Rᵀ = Rᵀ Exp(-R e)`.
            let prior = self.rect_rotation(kf.t_ns, t_ns).map(|r| {
                let m = r.body0_from_body1.to_rotation_matrix().into_inner();
                RotationPrior {
                    rotation: r.body0_from_body1.inverse(),
                    cov_rad2: m * r.cov_rad2 * m.transpose(),
                }
            });
            let three_point = ransac_rigid(&pairs, &self.params.ransac, &mut self.rng);
            let fit = match &prior {
                Some(p) => {
                    let one_point = ransac_with_rotation(
                        &pairs,
                        &p.rotation,
                        &self.params.ransac,
                        &mut self.rng,
                    );
                    match (three_point, one_point) {
                        (Ok(a), Ok(b)) => Ok(if b.inlier_count > a.inlier_count {
                            b
                        } else {
                            a
                        }),
                        (Ok(a), Err(_)) => Ok(a),
                        (Err(_), b) => b,
                    }
                }
                None => three_point,
            };
            match fit {
                Ok(fit) => {
                    let (inlier_matches, inliers): (Vec<Match>, Vec<(PointPair, Vector3<f64>)>) =
                        matched
                            .iter()
                            .zip(&fit.inliers)
                            .filter(|(_, f)| **f)
                            .map(|(m, _)| *m)
                            .unzip();
                    let obs = observations(&self.params, &self.geometry, &inliers);
                    let params = &self.params;
                    let refine = |prior: Option<&RotationPrior>| {
                        refine_motion(params, &fit.b_from_a, &inliers, &obs, prior)
                    };
                    let report = refine(prior.as_ref());
                    status.inliers = inliers.len();
                    self.world_from_rect = kf.world_from_rect * report.b_from_a.inverse();
                    let solid = inliers.len() >= self.params.bias_min_inliers;
                    // The disparity offset from the images alone, where they pin it down.
                    if solid
                        && self.params.offset.enabled
                        && let Some((at, information)) =
                            self.measure_offset(&inlier_matches, kf.offset_px, &report.b_from_a)
                    {
                        self.offset.set_tentative(at, information);
                    }
                    // The bias learns from the vision-only rotation: one pulled by the prior
                    // would confirm the bias it was predicted with.
                    if let Some(aid) = self.inertial.as_mut().filter(|a| a.has_gyro() && solid) {
                        let free = refine(None);
                        let q = self.body_from_rect.rotation;
                        let kf_from_cur = q * free.b_from_a.rotation.inverse() * q.inverse();
                        aid.observe_vision(kf.t_ns, t_ns, &kf_from_cur);
                    }
                }
                Err(_) => {
                    status.lost = true;
                    status.source = if inertial_step.is_some() {
                        PoseSource::Inertial
                    } else {
                        PoseSource::ConstantVelocity
                    };
                    self.world_from_rect = world_from_pred;
                }
            }
            let with_depth = kf.points_in_rect.iter().filter(|p| p.is_some()).count();
            let enough = status.inliers as f64
                >= self.params.keyframe_inlier_ratio * with_depth as f64
                && status.inliers >= self.params.min_keyframe_inliers;
            new_keyframe = status.lost || !enough;
            if !status.lost {
                // Where each keyframe feature was seen now (the next frame's guess).
                let mut last = kf.last_seen.clone();
                for t in &tracks {
                    if let Some(k) = kf.points.iter().position(|p| p.0 == t.id) {
                        last[k] = t.to;
                    }
                }
                seen = Some(last);
            }
        }
        let t4 = Instant::now();
        let features = if new_keyframe {
            good_features(pyramid.base(), &self.params.features, &[])
        } else {
            Vec::new()
        };
        // A blank frame keeps the old keyframe (unless there is none yet): it needs enough
        // corners with a valid disparity (noise in open water makes corners, not matches).
        let textured = features
            .iter()
            .filter(|f| disparity_at(&disparity, &f.pixel).is_some())
            .count()
            >= self.params.min_keyframe_features;
        if new_keyframe && (textured || self.keyframe.is_none()) {
            let points: Vec<(u64, Vector2<f64>)> = features
                .iter()
                .map(|f| {
                    self.next_id += 1;
                    (self.next_id, f.pixel)
                })
                .collect();
            // The replaced keyframe's measurement of the offset is committed, and the new
            // keyframe's frames use the updated estimate.
            self.offset.commit();
            let offset_px = self.offset.offset_px();
            let points_in_rect = points
                .iter()
                .map(|(_, p)| {
                    let d = disparity_at(&disparity, p)?;
                    self.geometry.point(p.x, p.y, f64::from(d) + offset_px)
                })
                .collect();
            let last_seen = points.iter().map(|p| p.1).collect();
            if let Some(aid) = self.inertial.as_mut() {
                let elapsed = self
                    .last_bias_commit_ns
                    .map_or(0.0, |t| (t_ns - t) as f64 * 1e-9);
                aid.commit_bias(elapsed);
                self.last_bias_commit_ns = Some(t_ns);
            }
            let templates = points
                .par_iter()
                .map(|&(_, p)| templates(&pyramid, p, &self.params.klt))
                .collect();
            self.keyframe = Some(Keyframe {
                t_ns,
                pyramid,
                templates,
                // Keyframes are a few frames in ten: the copy is paid only for them.
                disparity: disparity.clone(),
                world_from_rect: self.world_from_rect,
                points,
                points_in_rect,
                last_seen,
                offset_px,
            });
            self.keyframes += 1;
            status.keyframe = true;
        } else if let (Some(kf), Some(last)) = (self.keyframe.as_mut(), seen) {
            kf.last_seen = last;
        }
        self.last_frame = Some((disparity, reference));
        // Keep the rotation unit through long chains of products.
        self.world_from_rect.rotation =
            UnitQuaternion::new_normalize(self.world_from_rect.rotation.into_inner());
        let tracked = !status.lost;
        // The motion model for the next prediction.
        if self.previous.is_some() {
            self.last_rotation_step = UnitQuaternion::new_normalize(
                (world_from_prev.rotation.inverse() * self.world_from_rect.rotation).into_inner(),
            );
        }
        if tracked {
            self.recent.push_back((t_ns, self.world_from_rect));
            while self.recent.len()
                > self.params.velocity_frames.max(self.params.gravity_frames) + 1
            {
                self.recent.pop_front();
            }
            self.correct_tilt();
            if let Some(v) = self.measured_velocity() {
                self.velocity_in_world_m_s = v;
            }
            self.anchor = self
                .inertial
                .as_ref()
                .filter(|a| a.has_gyro())
                .map(|_| (t_ns, self.world_from_rect, self.velocity_in_world_m_s));
        } else {
            self.recent.clear();
        }
        self.previous = Some((t_ns, tracked || status.keyframe));
        let t5 = Instant::now();
        self.stage_ms.rectify += ms.rectify;
        self.stage_ms.disparity += ms.disparity;
        self.stage_ms.tracks += ms.tracks + ((t3 - t2) + (t5 - t4)).as_secs_f64() * 1e3;
        self.stage_ms.motion += (t4 - t3).as_secs_f64() * 1e3;
        self.body_poses.push(StampedPose {
            t_ns,
            world_from_frame: self.world_from_rect * self.body_from_rect.inverse(),
        });
        self.statuses.push(status);
        status
    }
}

/// A track with the measured disparity at both ends (before the offset).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Match {
    from: Vector2<f64>,
    disparity_from: f64,
    to: Vector2<f64>,
    disparity_to: f64,
}

impl Match {
    /// The 3D pair and the current frame's `(x, y, d)`, both disparities corrected by
    /// `offset_px`; `None` where a corrected disparity is not positive.
    fn at_offset(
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
fn observations(
    params: &VoParams,
    geometry: &RectifiedGeometry,
    inliers: &[(PointPair, Vector3<f64>)],
) -> Vec<StereoObservation> {
    let camera = geometry.projection();
    let (sp, sd) = (params.error_model.sigma_px, params.error_model.sigma_d_px);
    let cov_observed = Matrix3::from_diagonal(&Vector3::new(sp * sp, sp * sp, sd * sd));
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
fn refine_motion(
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

/// The disparity at a sub-pixel position: bilinear between the four neighbours when all are
/// valid and agree within 1 px (no interpolation across depth edges).
pub fn disparity_at(map: &DisparityMap, p: &Vector2<f64>) -> Option<f32> {
    if !(p.x >= 0.0 && p.y >= 0.0) {
        return None;
    }
    let (x0, y0) = (p.x.floor() as usize, p.y.floor() as usize);
    let (fx, fy) = ((p.x - x0 as f64) as f32, (p.y - y0 as f64) as f32);
    let (a, b, c, d) = (
        map.get(x0, y0)?,
        map.get(x0 + 1, y0)?,
        map.get(x0, y0 + 1)?,
        map.get(x0 + 1, y0 + 1)?,
    );
    let (lo, hi) = (a.min(b).min(c).min(d), a.max(b).max(c).max(d));
    if hi - lo > 1.0 {
        return None;
    }
    let top = a + fx * (b - a);
    let bot = c + fx * (d - c);
    Some(top + fy * (bot - top))
}

/// Trajectory errors of a run against ground truth, as `reefmap eval` (and evo) compute them:
/// timestamps associated within 10 ms, SE(3) Umeyama alignment, ATE and RPE over 1 frame.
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
    /// The SE(3) alignment of the estimate's world frame onto the ground truth's, as the ATE
    /// applies it: map points carry over with it for errors against a true surface.
    #[serde(skip)]
    pub truth_from_estimate: Similarity,
}

fn as_trajectory(poses: &[StampedPose]) -> Trajectory {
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

/// Errors of `estimate` against `truth`; `None` when they cannot be associated or aligned.
pub fn ate_se3(truth: &[StampedPose], estimate: &[StampedPose]) -> Option<AteSummary> {
    let (gt, est) = (as_trajectory(truth), as_trajectory(estimate));
    let params = EvalParams {
        align: Alignment::Se3,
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
        truth_from_estimate: e.alignment,
    })
}
