//! The inertial aid's glue in the stereo odometry: the rotation prior between frames from the
//! gyro (or the orientation sensor), the IMU-consistent world velocity, dead reckoning through
//! lost frames, and the gravity direction measured from the vision poses and the accelerometer
//! that levels the world once and bounds the tilt drift after (see [`StereoOdometry::correct_tilt`]).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::stereo::StereoOdometry;
use crate::geometry::lm::RotationPrior;
use crate::imu::{BodyRotation, InertialAid};

/// Gravity in the world frame (z up; the world is gravity-aligned whenever an accelerometer
/// aids the odometry: it starts at the accelerometer's level and is levelled again by the first
/// gravity measurement of the vision poses, see `StereoOdometry::correct_tilt`).
fn gravity_in_world() -> Vector3<f64> {
    Vector3::new(0.0, 0.0, -crate::imu::GRAVITY_M_S2)
}

/// The velocities of [`StereoOdometry::vision_acceleration`] are measured over this long.
const VELOCITY_SPAN_NS: i64 = 200_000_000;

/// Weight of each new gravity measurement in the low-passed one.
const GRAVITY_SMOOTHING: f64 = 0.1;

impl StereoOdometry {
    /// Whether the world frame is final: the first gravity measurement has levelled it (see
    /// `VoParams::level_at_first_gravity`), or nothing will (no accelerometer, levelling off,
    /// or [`Self::give_up_levelling`]). Until then the poses and [`Self::frame_points_in_rect`] may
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
        self.window.turn(|pose| turn * pose);
        self.velocity_in_world_m_s = c * self.velocity_in_world_m_s;
        self.gravity_seen = self.gravity_seen.map(|g| c * g);
    }

    /// The gyro bias estimate (rad/s, IMU frame), when a gyro aids the odometry.
    pub fn gyro_bias_rad_s(&self) -> Option<Vector3<f64>> {
        self.inertial
            .as_ref()
            .and_then(InertialAid::gyro_bias_rad_s)
    }

    /// The inertial rotation `rect0_from_rect1` between two frame times, with the covariance of
    /// a right perturbation in the rectified frame.
    pub(super) fn rect_rotation(&self, t0_ns: i64, t1_ns: i64) -> Option<BodyRotation> {
        let r = self.inertial.as_ref()?.body_rotation(t0_ns, t1_ns).ok()?;
        let q = self.body_from_rect.rotation;
        let a = q.inverse().to_rotation_matrix().into_inner();
        Some(BodyRotation {
            body0_from_body1: q.inverse() * r.body0_from_body1 * q,
            cov_rad2: a * r.cov_rad2 * a.transpose(),
        })
    }

    /// The inertial rotation between two frame times as a prior on `rect1_from_rect0` (the
    /// motion a solve from the frame at `t0_ns` estimates): the inverse of
    /// `rect0_from_rect1 = R Exp(e)` is `Exp(-e) Rᵀ = Rᵀ Exp(-R e)`.
    pub(super) fn rotation_prior(&self, t0_ns: i64, t1_ns: i64) -> Option<RotationPrior> {
        self.rect_rotation(t0_ns, t1_ns).map(|r| {
            let m = r.body0_from_body1.to_rotation_matrix().into_inner();
            RotationPrior {
                rotation: r.body0_from_body1.inverse(),
                cov_rad2: m * r.cov_rad2 * m.transpose(),
            }
        })
    }

    /// The accelerometer's up (unit) in the rectified reference camera at the frame time
    /// `t_ns` ([`InertialAid::up_in_body`] over [`super::window::GRAVITY_SPAN_NS`]).
    pub(super) fn up_in_rect(&self, t_ns: i64) -> Option<Vector3<f64>> {
        let up_in_body = self
            .inertial
            .as_ref()?
            .up_in_body(t_ns, super::window::GRAVITY_SPAN_NS)?;
        Some(self.body_from_rect.rotation.inverse() * up_in_body)
    }

    /// The rig's mean acceleration in the world over the `span_ns` before `t_ns`, from the
    /// frames' poses as they stand: the change of the velocity (each over the
    /// [`VELOCITY_SPAN_NS`] before its end) over the span, of the body's origin (the lever arm
    /// to the IMU neglected). `None` where the frames do not cover it.
    pub(super) fn vision_acceleration(&self, t_ns: i64, span_ns: i64) -> Option<Vector3<f64>> {
        // The last frame at or before `t`.
        let at = |t: i64| {
            let i = self
                .body_poses
                .partition_point(|p| p.t_ns <= t)
                .checked_sub(1)?;
            let p = &self.body_poses[i];
            Some((p.t_ns as f64 * 1e-9, p.world_from_frame.translation.vector))
        };
        let velocity = |t: i64| {
            let ((t1, p1), (t0, p0)) = (at(t)?, at(t - VELOCITY_SPAN_NS)?);
            (t1 > t0).then(|| (0.5 * (t0 + t1), (p1 - p0) / (t1 - t0)))
        };
        let ((t1, v1), (t0, v0)) = (velocity(t_ns)?, velocity(t_ns - span_ns)?);
        (t1 > t0).then(|| (v1 - v0) / (t1 - t0))
    }

    /// The world velocity at the last of the recent tracked frames. With an accelerometer, of
    /// the IMU and IMU-consistent (Forster et al. eq. 33 between the first and last recent
    /// frames: `p_k = p_j + v_j T + g T²/2 + R_j dp`, `v_k = v_j + g T + R_j dv`); else the mean
    /// velocity of the reference camera over the recent frames.
    pub(super) fn measured_velocity(&self) -> Option<Vector3<f64>> {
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
    pub(super) fn correct_tilt(&mut self) {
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
        self.window.turn(turn);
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
    pub(super) fn dead_reckoned(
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
}
