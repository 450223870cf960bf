//! The stereo / trinocular odometry: [`StereoOdometry`] and each frame's update, in named
//! steps (see the module docs of [`super`]).

use std::collections::VecDeque;
use std::time::Instant;

use image::GrayImage;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;

use super::front_end::{FrontEnd, PreparedFrame, disparity_at};
use super::keyframe::Keyframe;
use super::params::VoParams;
use super::solver::{Match, observations, refine_motion};
use super::window::{LocalWindow, WindowReport};
use super::{FrameStatus, OdometryError, PoseSource, StageMs};
use crate::geometry::lm::{PointPair, RotationPrior};
use crate::geometry::ransac::{RansacError, RansacFit, ransac_rigid, ransac_with_rotation};
use crate::imu::{BodyRotation, InertialAid};
use crate::io::tum::StampedPose;
use crate::map::MapPoint;
use crate::rig::Calibration;
use crate::stereo::DisparityMap;
use crate::stereo::offset::DisparityOffsetEstimator;
use crate::stereo::points::RectifiedGeometry;
use crate::track::klt::{Pyramid, Track};

/// The running odometry.
pub struct StereoOdometry {
    pub(super) params: VoParams,
    pub(super) front: FrontEnd,
    pub(super) geometry: RectifiedGeometry,
    pub(super) body_from_rect: Isometry3<f64>,
    pub(super) world_from_rect: Isometry3<f64>,
    pub(super) inertial: Option<InertialAid>,
    /// The previous frame's time and whether it was tracked from the keyframe.
    pub(super) previous: Option<(i64, bool)>,
    /// `rect_prev_from_rect_cur` rotation of the last frame (constant rotation rate).
    pub(super) last_rotation_step: UnitQuaternion<f64>,
    /// Poses (`world_from_rect`) of the last tracked frames, and the world velocity from them
    /// (of the IMU with an accelerometer, else of the reference camera).
    pub(super) recent: VecDeque<(i64, Isometry3<f64>)>,
    pub(super) velocity_in_world_m_s: Vector3<f64>,
    /// Gravity as the vision poses and the accelerometer see it (low-passed; it absorbs the
    /// remaining tilt and the accelerometer bias, so dead reckoning uses it rather than -z).
    pub(super) gravity_seen: Option<Vector3<f64>>,
    /// Whether the first gravity measurement has come (and, with `level_at_first_gravity`,
    /// levelled the world), and the rotation it turned the world by.
    pub(super) levelled: bool,
    pub(super) levelling: Option<UnitQuaternion<f64>>,
    /// The last tracked frame: time, pose and IMU velocity (dead reckoning starts there).
    pub(super) anchor: Option<(i64, Isometry3<f64>, Vector3<f64>)>,
    pub(super) last_bias_commit_ns: Option<i64>,
    /// The disparity offset; its estimate changes only when a keyframe is taken.
    pub(super) offset: DisparityOffsetEstimator,
    pub(super) keyframe: Option<Keyframe>,
    /// The local window of keyframes and landmarks (bundle adjustment).
    pub(super) window: LocalWindow,
    /// Each frame's `rect_kf_from_rect`: its motion from the keyframe it was measured from
    /// (the keyframes' adjustments move the frames with them).
    pub(super) keyframe_from_frame: Vec<Isometry3<f64>>,
    /// The last frame's disparity and rectified reference image (for the map).
    pub(super) last_frame: Option<(DisparityMap, GrayImage)>,
    pub(super) next_id: u64,
    /// Keyframes taken so far.
    pub keyframes: usize,
    /// Each adjustment of the local window.
    pub window_reports: Vec<WindowReport>,
    pub(super) rng: ChaCha8Rng,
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
    ) -> Result<Self, OdometryError> {
        let front = FrontEnd::new(calib, cameras, params.disparity.clone(), params.klt.levels)?;
        let (geometry, body_from_rect) = (front.geometry(), front.body_from_rect());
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
            window: LocalWindow::default(),
            keyframe_from_frame: Vec::new(),
            window_reports: Vec::new(),
            last_frame: None,
            next_id: 0,
            keyframes: 0,
            front,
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

    /// `body_from_rect` of the reference camera.
    pub fn body_from_rect(&self) -> Isometry3<f64> {
        self.body_from_rect
    }

    pub(super) fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        (p.z > 1e-6).then(|| {
            let g = &self.geometry;
            Vector2::new(g.focal_px * p.x / p.z + g.cx, g.focal_px * p.y / p.z + g.cy)
        })
    }

    pub(super) fn ray(&self, px: &Vector2<f64>) -> Vector3<f64> {
        let g = &self.geometry;
        Vector3::new((px.x - g.cx) / g.focal_px, (px.y - g.cy) / g.focal_px, 1.0)
    }

    /// The last frame's points for the map in its rectified reference camera (every `step`-th
    /// pixel with a valid disparity and a depth standard deviation below `max_sigma_z_m`), with
    /// their covariances and intensities, in single precision: what waits for the local window
    /// to adjust the frame's pose ([`rect_points_in_world`] moves them into the world); empty
    /// before the first frame.
    pub fn frame_points_in_rect(&self, step: usize, max_sigma_z_m: f64) -> Vec<RectPoint> {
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
                let c = p.cov_in_rect.cast::<f32>();
                RectPoint {
                    p_in_rect: p.p_in_rect.cast::<f32>().into(),
                    cov_upper: [c.m11, c.m12, c.m13, c.m22, c.m23, c.m33],
                    gray: image
                        .get_pixel_checked(p.pixel.x as u32, p.pixel.y as u32)
                        .map_or(0, |px| px.0[0]),
                }
            })
            .collect()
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
    pub fn push(&mut self, t_ns: i64, images: &[GrayImage]) -> Result<FrameStatus, OdometryError> {
        let frame = self.front.prepare(t_ns, images)?;
        Ok(self.push_prepared(frame))
    }

    /// Process one frame prepared by [`FrontEnd::prepare`] (of this odometry's
    /// [`Self::front_end`]); the same result as [`Self::push`] on its images. The steps: predict
    /// the pose, track the keyframe's features, solve the motion from the keyframe (or take the
    /// prediction: lost), replace the keyframe when it no longer holds, update the motion model.
    pub fn push_prepared(&mut self, frame: PreparedFrame) -> FrameStatus {
        let PreparedFrame {
            t_ns,
            reference,
            partners,
            disparity,
            pyramid,
            ms,
        } = frame;
        let t2 = Instant::now();
        let prediction = self.predict(t_ns);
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
        // The inlier features, which a new keyframe keeps (with a window to adjust).
        let mut carried = Vec::new();
        // The keyframe is out of `self` while its frame is measured from it.
        if let Some(kf) = self.keyframe.take() {
            let tracks = self.track_keyframe(&kf, &pyramid, &prediction);
            t3 = Instant::now();
            status.tracks = tracks.len();
            let matched = self.matches(&kf, &tracks, &disparity);
            status.correspondences = matched.len();
            match self.solve_motion(&kf, &matched, t_ns) {
                Some(inliers) => {
                    status.inliers = inliers.len();
                    if self.params.window.keyframes >= 2 {
                        carried = inliers;
                    }
                }
                None => {
                    status.lost = true;
                    status.source = if prediction.inertial_step.is_some() {
                        PoseSource::Inertial
                    } else {
                        PoseSource::ConstantVelocity
                    };
                    self.world_from_rect = prediction.world_from_pred;
                }
            }
            new_keyframe = status.lost || !self.keyframe_holds(&kf, status.inliers);
            if !status.lost {
                seen = Some(kf.seen_in(&tracks));
            }
            self.keyframe = Some(kf);
        }
        let t4 = Instant::now();
        let mut bundle_ms = 0.0;
        if new_keyframe
            && self.take_keyframe(t_ns, pyramid, &disparity, (&reference, &partners), &carried)
        {
            status.keyframe = true;
            let t = Instant::now();
            if let Some(report) = self.adjust_window(self.body_poses.len()) {
                self.window_reports.push(report);
            }
            bundle_ms = t.elapsed().as_secs_f64() * 1e3;
        } else if let (Some(kf), Some(last)) = (self.keyframe.as_mut(), seen) {
            kf.last_seen = last;
        }
        self.last_frame = Some((disparity, reference));
        // Keep the rotation unit through long chains of products.
        self.world_from_rect.rotation =
            UnitQuaternion::new_normalize(self.world_from_rect.rotation.into_inner());
        self.update_motion_model(t_ns, &prediction.world_from_prev, &status);
        let t5 = Instant::now();
        self.stage_ms.rectify += ms.rectify;
        self.stage_ms.disparity += ms.disparity;
        self.stage_ms.tracks += ms.tracks + ((t3 - t2) + (t5 - t4)).as_secs_f64() * 1e3 - bundle_ms;
        self.stage_ms.motion += (t4 - t3).as_secs_f64() * 1e3;
        self.stage_ms.bundle += bundle_ms;
        self.keyframe_from_frame.push(
            self.keyframe
                .as_ref()
                .map_or_else(Isometry3::identity, |kf| {
                    kf.world_from_rect.inverse() * self.world_from_rect
                }),
        );
        self.body_poses.push(StampedPose {
            t_ns,
            world_from_frame: self.world_from_rect * self.body_from_rect.inverse(),
        });
        self.statuses.push(status);
        status
    }

    /// The predicted pose of the frame at `t_ns`: rotation from the IMU (or the last rotation
    /// step), position from the world velocity, or dead-reckoned with an accelerometer from the
    /// last tracked frame.
    fn predict(&self, t_ns: i64) -> Prediction {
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
        if let Some(p) = self.dead_reckoned(t_ns, &world_from_pred.rotation) {
            world_from_pred.translation = Translation3::from(p);
        }
        Prediction {
            world_from_prev,
            prev_tracked,
            inertial_step,
            world_from_pred,
        }
    }

    /// The keyframe's features tracked into this frame's pyramid from the predicted guesses.
    fn track_keyframe(
        &self,
        kf: &Keyframe,
        pyramid: &Pyramid,
        prediction: &Prediction,
    ) -> Vec<Track> {
        let guesses = self.choose_guesses(
            kf,
            pyramid,
            &prediction.world_from_prev,
            &prediction.world_from_pred,
            prediction.prev_tracked,
        );
        let templates: Vec<&_> = kf.templates.iter().collect();
        crate::track::klt::track_with(
            &kf.pyramid,
            &templates,
            pyramid,
            &kf.points,
            Some(&guesses),
            &self.params.klt,
        )
    }

    /// Tracks with a disparity at both ends, and their 3D pairs at the keyframe's offset.
    fn matches(
        &self,
        kf: &Keyframe,
        tracks: &[Track],
        disparity: &DisparityMap,
    ) -> Vec<(Match, (PointPair, Vector3<f64>))> {
        tracks
            .iter()
            .filter_map(|t| {
                let m = Match {
                    id: t.id,
                    from: t.from,
                    disparity_from: f64::from(disparity_at(&kf.disparity, &t.from)?),
                    to: t.to,
                    disparity_to: f64::from(disparity_at(disparity, &t.to)?),
                };
                let at = m.at_offset(&self.geometry, &self.params.error_model, kf.offset_px)?;
                Some((m, at))
            })
            .collect()
    }

    /// The motion from the keyframe: RANSAC (with the inertial rotation as a prior where there
    /// is one), the LM refinement, then this frame's measurement of the disparity offset and
    /// the gyro bias's vision rotation. Sets the pose; the inliers (feature id and where this
    /// frame sees it), or `None` when no motion was found (lost).
    fn solve_motion(
        &mut self,
        kf: &Keyframe,
        matched: &[(Match, (PointPair, Vector3<f64>))],
        t_ns: i64,
    ) -> Option<Vec<(u64, Vector2<f64>)>> {
        let pairs: Vec<PointPair> = matched.iter().map(|(_, (p, _))| *p).collect();
        // The inertial rotation keyframe -> frame as a prior on `cur_from_kf`.
        let prior = self.rotation_prior(kf.t_ns, t_ns);
        let fit = self.consensus(&pairs, prior.as_ref()).ok()?;
        let (inlier_matches, inliers): (Vec<Match>, Vec<(PointPair, Vector3<f64>)>) = matched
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
        // The bias learns from the vision-only rotation: one pulled by the prior would confirm
        // the bias it was predicted with.
        if let Some(aid) = self.inertial.as_mut().filter(|a| a.has_gyro() && solid) {
            let free = refine(None);
            let q = self.body_from_rect.rotation;
            let kf_from_cur = q * free.b_from_a.rotation.inverse() * q.inverse();
            aid.observe_vision(kf.t_ns, t_ns, &kf_from_cur);
        }
        Some(inlier_matches.iter().map(|m| (m.id, m.to)).collect())
    }

    /// RANSAC over three points (Horn), and with a rotation prior also over one point with the
    /// rotation known: the fit with more inliers (the three-point one on ties).
    fn consensus(
        &mut self,
        pairs: &[PointPair],
        prior: Option<&RotationPrior>,
    ) -> Result<RansacFit, RansacError> {
        let three_point = ransac_rigid(pairs, &self.params.ransac, &mut self.rng);
        let Some(p) = prior else {
            return three_point;
        };
        let one_point =
            ransac_with_rotation(pairs, &p.rotation, &self.params.ransac, &mut self.rng);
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

    /// Whether the keyframe still holds after a frame with `inliers`: enough of its features
    /// with a depth are inliers, and at least the minimum count.
    fn keyframe_holds(&self, kf: &Keyframe, inliers: usize) -> bool {
        let with_depth = kf.points_in_rect.iter().filter(|p| p.is_some()).count();
        inliers as f64 >= self.params.keyframe_inlier_ratio * with_depth as f64
            && inliers >= self.params.min_keyframe_inliers
    }

    /// The motion model for the next prediction after this frame: the rotation step, and on a
    /// tracked frame the recent poses, the tilt correction, the velocity and the dead
    /// reckoning's anchor (a lost frame clears the recent poses).
    fn update_motion_model(
        &mut self,
        t_ns: i64,
        world_from_prev: &Isometry3<f64>,
        status: &FrameStatus,
    ) {
        let tracked = !status.lost;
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
    }
}

/// A map point of a frame in its rectified reference camera, in single precision (40 bytes
/// instead of a [`MapPoint`]'s 104).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RectPoint {
    pub p_in_rect: [f32; 3],
    /// The covariance's upper triangle, row by row (m²).
    pub cov_upper: [f32; 6],
    pub gray: u8,
}

/// Rectified-camera points moved into the world by `world_from_rect`.
pub fn rect_points_in_world(
    points: &[RectPoint],
    world_from_rect: &Isometry3<f64>,
) -> Vec<MapPoint> {
    points
        .iter()
        .map(|p| {
            let [a, b, c, d, e, f] = p.cov_upper.map(f64::from);
            MapPoint::from_rect(
                world_from_rect,
                &Vector3::from(p.p_in_rect.map(f64::from)),
                &nalgebra::Matrix3::new(a, b, c, b, d, e, c, e, f),
                [p.gray; 3],
            )
        })
        .collect()
}

/// A frame's predicted pose and what it came from.
struct Prediction {
    world_from_prev: Isometry3<f64>,
    /// Whether the previous frame was tracked from the keyframe (or was one).
    prev_tracked: bool,
    /// The inertial rotation from the previous frame, where an aid gives one.
    inertial_step: Option<BodyRotation>,
    world_from_pred: Isometry3<f64>,
}
