//! The inertial aid of the odometry: relative body rotations between frames from the gyro (with
//! the online bias) or from a 3-DOF orientation sensor, each with its covariance, the bias
//! estimator fed by the vision rotations, and the gravity direction at the start.
//!
//! Rotations are expressed in the body frame: `body0_from_body1 = A imu0_from_imu1 Aᵀ` with
//! `A = body_from_imu` (rotation part), and covariances (of a right perturbation) rotate with
//! `A`: `Σ_body = A Σ_imu Aᵀ`. The gyro rotation's covariance adds the white noise of the
//! interval and the bias uncertainty mapped through the preintegration's bias Jacobian
//! (`J Σ_b Jᵀ`), so a prior is trusted only as far as the bias is known.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::{
    BiasParams, GyroBiasEstimator, ImuBias, ImuError, orientation::orientation_at, preintegrate,
    relative_orientation,
};
use crate::io::euroc::{ImuSample, OrientationSample};
use crate::rig::ImuCalibration;

/// The samples of the inertial sensor.
#[derive(Debug, Clone, PartialEq)]
pub enum InertialData {
    /// 6-DOF gyro + accelerometer.
    Gyro(Vec<ImuSample>),
    /// 3-DOF absolute orientation.
    Orientation(Vec<OrientationSample>),
}

/// A relative body rotation with its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyRotation {
    pub body0_from_body1: UnitQuaternion<f64>,
    /// Covariance of a right perturbation (rad²).
    pub cov_rad2: Matrix3<f64>,
}

/// The inertial aid.
#[derive(Debug, Clone)]
pub struct InertialAid {
    data: InertialData,
    calib: ImuCalibration,
    bias: GyroBiasEstimator,
    /// Largest spacing of samples accepted inside an interval.
    max_gap_ns: i64,
}

impl InertialAid {
    /// An aid over `data` with the sensor's calibration.
    pub fn new(data: InertialData, calib: ImuCalibration, bias: BiasParams) -> Self {
        let period_ns = if calib.rate_hz > 0.0 {
            (1e9 / calib.rate_hz) as i64
        } else {
            10_000_000
        };
        Self {
            data,
            calib,
            bias: GyroBiasEstimator::new(bias),
            max_gap_ns: 10 * period_ns.max(1),
        }
    }

    fn body_from_imu(&self) -> UnitQuaternion<f64> {
        self.calib.body_from_imu.rotation
    }

    /// The IMU's pose in the body frame.
    pub fn body_from_imu_pose(&self) -> nalgebra::Isometry3<f64> {
        self.calib.body_from_imu
    }

    /// The gyro + accelerometer preintegration between two camera times with the current gyro
    /// bias (accelerometer bias zero); `None` for an orientation sensor or uncovered times.
    pub fn preintegrated(&self, t0_ns: i64, t1_ns: i64) -> Option<super::Preintegrated> {
        let InertialData::Gyro(samples) = &self.data else {
            return None;
        };
        self.preintegrate_gyro(samples, t0_ns, t1_ns).ok()
    }

    /// The samples preintegrated between two camera times with the current bias estimate.
    fn preintegrate_gyro(
        &self,
        samples: &[ImuSample],
        t0_ns: i64,
        t1_ns: i64,
    ) -> Result<super::Preintegrated, ImuError> {
        let bias = ImuBias {
            gyro_rad_s: self.bias.bias_rad_s(),
            ..ImuBias::default()
        };
        preintegrate(
            samples,
            t0_ns,
            t1_ns,
            self.calib.time_offset_ns,
            &bias,
            self.calib.noise.gyro_noise_density_rad_s_sqrt_hz,
            self.max_gap_ns,
        )
    }

    /// Whether the aid has a gyro (and so a bias to estimate).
    pub fn has_gyro(&self) -> bool {
        matches!(self.data, InertialData::Gyro(_))
    }

    /// The rotation of the body between the camera times `t0_ns` and `t1_ns`.
    ///
    /// # Errors
    /// Samples that do not cover the interval, or a gap in them.
    pub fn body_rotation(&self, t0_ns: i64, t1_ns: i64) -> Result<BodyRotation, ImuError> {
        let a = self.body_from_imu().to_rotation_matrix().into_inner();
        let (rot, cov) = match &self.data {
            InertialData::Gyro(samples) => {
                let p = self.preintegrate_gyro(samples, t0_ns, t1_ns)?;
                let j = p.rotation_by_gyro_bias;
                (
                    p.imu0_from_imu1,
                    p.rotation_cov_rad2 + j * self.bias.prior_covariance() * j.transpose(),
                )
            }
            InertialData::Orientation(samples) => {
                let rel = relative_orientation(
                    samples,
                    t0_ns,
                    t1_ns,
                    self.calib.time_offset_ns,
                    self.max_gap_ns,
                )?;
                let s = self.calib.noise.orientation_noise_rad;
                (rel, Matrix3::identity() * (2.0 * s * s))
            }
        };
        let q = self.body_from_imu();
        Ok(BodyRotation {
            body0_from_body1: q * rot * q.inverse(),
            cov_rad2: a * cov * a.transpose(),
        })
    }

    /// Feed the vision-only rotation `body0_from_body1` between `t0_ns` and `t1_ns` as the open
    /// (tentative) bias measurement; see [`GyroBiasEstimator`].
    pub fn observe_vision(
        &mut self,
        t0_ns: i64,
        t1_ns: i64,
        body0_from_body1: &UnitQuaternion<f64>,
    ) {
        let InertialData::Gyro(samples) = &self.data else {
            return;
        };
        let bias = ImuBias {
            gyro_rad_s: self.bias.bias_rad_s(),
            ..ImuBias::default()
        };
        let Ok(p) = preintegrate(
            samples,
            t0_ns,
            t1_ns,
            self.calib.time_offset_ns,
            &bias,
            self.calib.noise.gyro_noise_density_rad_s_sqrt_hz,
            self.max_gap_ns,
        ) else {
            return;
        };
        let q = self.body_from_imu();
        let vision_imu = q.inverse() * body0_from_body1 * q;
        self.bias.set_tentative(&p, &vision_imu);
    }

    /// Commit the open bias measurement (its keyframe is being replaced) after `elapsed_s`.
    pub fn commit_bias(&mut self, elapsed_s: f64) {
        self.bias.commit(elapsed_s);
    }

    /// The gyro bias estimate (rad/s, IMU frame), for a gyro.
    pub fn gyro_bias_rad_s(&self) -> Option<Vector3<f64>> {
        self.has_gyro().then(|| self.bias.bias_rad_s())
    }

    /// The gravity-aligned start at camera time `t_ns` (world z up, heading zero).
    ///
    /// For a gyro + accelerometer: the mean specific force over the first window of
    /// `window_ns` (from `t_ns`, sliding by a tenth of the window up to `search_ns` later) in
    /// which the rig is still enough, every sample turned into the IMU frame at `t_ns` by the
    /// integrated gyro (so the rig may turn inside the window). Still enough: the samples'
    /// RMS spread about their mean is at most [`STILL_RMS_M_S2`] and the mean's norm within
    /// 3 % of g; among the windows none of which is, the stillest one that passes the norm.
    /// Neither the rig's remaining acceleration nor the accelerometer bias (it tilts the start
    /// by about `|b_a| / g`) is known here: the odometry levels the world again at its first
    /// gravity measurement, which takes the acceleration out with the vision poses.
    ///
    /// For an orientation sensor: its absolute orientation at `t_ns`.
    ///
    /// `None` without samples there or when the rig accelerates in every window.
    pub fn level_start(
        &self,
        t_ns: i64,
        window_ns: i64,
        search_ns: i64,
    ) -> Option<UnitQuaternion<f64>> {
        let tau = t_ns + self.calib.time_offset_ns;
        match &self.data {
            InertialData::Gyro(samples) => {
                let first = samples.partition_point(|s| s.t_ns < tau);
                let span: Vec<&ImuSample> = samples[first..]
                    .iter()
                    .take_while(|s| s.t_ns <= tau + search_ns + window_ns)
                    .collect();
                // Each sample's specific force in the IMU frame at tau: h_k = R(tau <- t_k) f_k,
                // the rotation integrated from the raw gyro (sample and hold).
                let mut rot = UnitQuaternion::identity();
                let mut h = Vec::with_capacity(span.len());
                for (k, s) in span.iter().enumerate() {
                    if k > 0 {
                        let dt = (s.t_ns - span[k - 1].t_ns) as f64 * 1e-9;
                        if dt > self.max_gap_ns as f64 * 1e-9 {
                            break;
                        }
                        rot *= UnitQuaternion::from_scaled_axis(span[k - 1].gyro_rad_s * dt);
                    }
                    h.push((s.t_ns, rot * s.accel_m_s2));
                }
                let g = super::GRAVITY_M_S2;
                let step_ns = (window_ns / 10).max(1);
                let mut best: Option<(f64, Vector3<f64>)> = None;
                let mut w0 = tau;
                while w0 <= tau + search_ns {
                    // `h` is in time order: the window is a slice of it.
                    let from = h.partition_point(|(t, _)| *t < w0);
                    let to = h.partition_point(|(t, _)| *t <= w0 + window_ns);
                    let within = &h[from..to];
                    if within.len() < 2 {
                        break;
                    }
                    let n = within.len() as f64;
                    let mean = within.iter().map(|(_, v)| v).sum::<Vector3<f64>>() / n;
                    let rms = (within
                        .iter()
                        .map(|(_, v)| (v - mean).norm_squared())
                        .sum::<f64>()
                        / n)
                        .sqrt();
                    let level = (mean.norm() - g).abs() <= 0.03 * g;
                    if level && rms <= STILL_RMS_M_S2 {
                        best = Some((rms, mean));
                        break;
                    }
                    if level && best.is_none_or(|(r, _)| rms < r) {
                        best = Some((rms, mean));
                    }
                    w0 += step_ns;
                }
                let (_, mean) = best?;
                // The specific force points up: rotate the body's "up" onto world z.
                let up_in_body = self.body_from_imu() * mean.normalize();
                UnitQuaternion::rotation_between(&up_in_body, &Vector3::z())
            }
            InertialData::Orientation(samples) => {
                let world_from_sensor = orientation_at(samples, tau, self.max_gap_ns).ok()?;
                Some(world_from_sensor * self.body_from_imu().inverse())
            }
        }
    }

    /// Up (unit) in the body frame at the camera time `t_ns`, as the sensor sees it.
    ///
    /// For a gyro + accelerometer: the mean specific force over the `span_ns` before `t_ns`,
    /// every sample turned into the IMU frame at `t_ns` by the gyro (the preintegrated velocity
    /// change over its time, turned by the preintegrated rotation), when its norm is within 3 %
    /// of g. The rig's mean acceleration over the span and the accelerometer bias tilt it, by
    /// about `|a| / g` each. For an orientation sensor: the up of its absolute orientation at
    /// `t_ns`.
    ///
    /// `None` without samples there, or when the rig accelerates too much.
    pub fn up_in_body(&self, t_ns: i64, span_ns: i64) -> Option<Vector3<f64>> {
        let up_in_imu = match &self.data {
            InertialData::Gyro(_) => {
                let pre = self.preintegrated(t_ns - span_ns.max(1), t_ns)?;
                if pre.dt_s <= 0.0 {
                    return None;
                }
                let f = pre.imu0_from_imu1.inverse() * pre.delta_v_m_s / pre.dt_s;
                let g = super::GRAVITY_M_S2;
                if (f.norm() - g).abs() > 0.03 * g {
                    return None;
                }
                f.normalize()
            }
            InertialData::Orientation(samples) => {
                let tau = t_ns + self.calib.time_offset_ns;
                let world_from_sensor = orientation_at(samples, tau, self.max_gap_ns).ok()?;
                world_from_sensor.inverse() * Vector3::z()
            }
        };
        Some(self.body_from_imu() * up_in_imu)
    }
}

/// A start window is still enough when its samples spread about their mean by at most this
/// (RMS, m/s²): the sensor noise of a MEMS accelerometer at 200 Hz is about 0.03 m/s², a
/// diver's sway several tenths.
pub const STILL_RMS_M_S2: f64 = 0.1;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::ImuKind;
    use nalgebra::{Isometry3, Translation3};

    fn calib(kind: ImuKind, body_from_imu: UnitQuaternion<f64>) -> ImuCalibration {
        ImuCalibration {
            kind,
            body_from_imu: Isometry3::from_parts(Translation3::new(0.05, 0.0, 0.0), body_from_imu),
            rate_hz: 200.0,
            noise: crate::rig::ImuNoise::default(),
            time_offset_ns: 0,
        }
    }

    #[test]
    fn gyro_rotation_is_expressed_in_the_body_frame() {
        let body_from_imu = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0);
        let w_body = Vector3::new(0.2, -0.1, 0.4);
        let w_imu = body_from_imu.inverse() * w_body;
        let samples = (0..=400)
            .map(|k| ImuSample {
                t_ns: k * 5_000_000,
                gyro_rad_s: w_imu,
                accel_m_s2: body_from_imu.inverse() * Vector3::new(0.0, 0.0, 9.81),
            })
            .collect();
        let aid = InertialAid::new(
            InertialData::Gyro(samples),
            calib(ImuKind::GyroAccel, body_from_imu),
            BiasParams::default(),
        );
        let r = aid
            .body_rotation(100_000_000, 600_000_000)
            .expect("covered");
        let expected = UnitQuaternion::from_scaled_axis(w_body * 0.5);
        assert!(r.body0_from_body1.angle_to(&expected) < 1e-12);
        // The bias prior dominates the uncertainty: about (0.5 s x 0.05 rad/s)² per axis.
        assert!((r.cov_rad2.trace() / 3.0 - 0.025f64.powi(2)).abs() < 1e-5);
    }

    /// IMU samples of a rig at `world_from_imu(t)` (rate from central differences) with the
    /// world acceleration `accel_in_world(t)`, at 200 Hz for 3 s.
    fn samples_of(
        world_from_imu: impl Fn(f64) -> UnitQuaternion<f64>,
        accel_in_world: impl Fn(f64) -> Vector3<f64>,
        bias: Vector3<f64>,
    ) -> Vec<ImuSample> {
        (0..=600)
            .map(|k| {
                let t = k as f64 * 0.005;
                let h = 1e-6;
                let d = world_from_imu(t).inverse() * world_from_imu(t + h);
                let r = world_from_imu(t);
                ImuSample {
                    t_ns: k * 5_000_000,
                    gyro_rad_s: d.scaled_axis() / h,
                    accel_m_s2: r.inverse() * (accel_in_world(t) + Vector3::new(0.0, 0.0, 9.81))
                        + bias,
                }
            })
            .collect()
    }

    #[test]
    fn level_start_follows_a_turning_rig_and_waits_for_it_to_be_still() {
        let body_from_imu = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0);
        let world_from_body =
            |t: f64| UnitQuaternion::from_euler_angles(0.1 + 0.4 * t, -0.2 + 0.3 * t, 0.5 * t);
        let world_from_imu = |t: f64| world_from_body(t) * body_from_imu;
        let aid_of = |samples: Vec<ImuSample>| {
            InertialAid::new(
                InertialData::Gyro(samples),
                calib(ImuKind::GyroAccel, body_from_imu),
                BiasParams::default(),
            )
        };
        let tilt_error = |start: &UnitQuaternion<f64>| {
            // Heading is free: compare the body's up vector.
            let up = |q: &UnitQuaternion<f64>| q.inverse() * Vector3::z();
            up(start).angle(&up(&world_from_body(0.0)))
        };
        // Turning at 0.7 rad/s inside the 0.5 s window: the gyro keeps the mean in the frame
        // of the start (without it the start would tilt by about 10 degrees).
        let aid = aid_of(samples_of(
            world_from_imu,
            |_| Vector3::zeros(),
            Vector3::zeros(),
        ));
        let start = aid
            .level_start(0, 500_000_000, 1_000_000_000)
            .expect("level");
        assert!(tilt_error(&start) < 1e-3, "{}", tilt_error(&start));
        // A push for the first 0.7 s (a half sine of 0.8 m/s² peak): the first still window
        // starts after it, and the rotation back to the start comes from the gyro.
        let sway = |t: f64| {
            if t < 0.7 {
                Vector3::new(0.8 * (std::f64::consts::PI * t / 0.7).sin(), 0.0, 0.0)
            } else {
                Vector3::zeros()
            }
        };
        let aid = aid_of(samples_of(world_from_imu, sway, Vector3::zeros()));
        let swayed = aid
            .level_start(0, 500_000_000, 1_000_000_000)
            .expect("level");
        // The first window under the spread threshold still holds the push's tail (0.2 degrees).
        assert!(tilt_error(&swayed) < 5e-3, "{}", tilt_error(&swayed));
        // Without the search it averages the push: 0.58 m/s² over the first 0.5 s, 3.4 degrees.
        let early = aid.level_start(0, 500_000_000, 0).expect("level");
        assert!(tilt_error(&early) > 0.04, "{}", tilt_error(&early));
        // A bias tilts the start by about |b| / g (0.9 degrees here): the odometry's levelling
        // cannot take it out either (see `StereoOdometry::correct_tilt`).
        let bias = Vector3::new(0.12, -0.09, 0.05);
        let aid = aid_of(samples_of(world_from_imu, |_| Vector3::zeros(), bias));
        let biased = aid
            .level_start(0, 500_000_000, 1_000_000_000)
            .expect("level");
        assert!(tilt_error(&biased) > 0.005 && tilt_error(&biased) < 0.02);
    }

    #[test]
    fn up_in_body_follows_a_turning_rig_and_rejects_a_hard_push() {
        let body_from_imu = UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0);
        let world_from_body =
            |t: f64| UnitQuaternion::from_euler_angles(0.1 + 0.4 * t, -0.2 + 0.3 * t, 0.5 * t);
        let world_from_imu = |t: f64| world_from_body(t) * body_from_imu;
        let up = |t: f64| world_from_body(t).inverse() * Vector3::z();
        let aid_of = |accel: &dyn Fn(f64) -> Vector3<f64>| {
            InertialAid::new(
                InertialData::Gyro(samples_of(world_from_imu, accel, Vector3::zeros())),
                calib(ImuKind::GyroAccel, body_from_imu),
                BiasParams::default(),
            )
        };
        // Turning at about 0.7 rad/s over the 1 s span: the gyro turns every sample into the
        // frame at its end.
        let aid = aid_of(&|_| Vector3::zeros());
        for t_s in [1.0, 1.5, 2.9] {
            let t_ns = (t_s * 1e9) as i64;
            let measured = aid.up_in_body(t_ns, 1_000_000_000).expect("covered");
            assert!(
                measured.angle(&up(t_s)) < 2e-3,
                "{}",
                measured.angle(&up(t_s))
            );
        }
        // A mean sideways acceleration of 0.1 m/s² tilts it by about 0.1 / 9.81 rad.
        let aid = aid_of(&|_| Vector3::new(0.1, 0.0, 0.0));
        let measured = aid
            .up_in_body(2_000_000_000, 1_000_000_000)
            .expect("covered");
        let tilt = measured.angle(&up(2.0));
        assert!((tilt - 0.1 / 9.81).abs() < 2e-3, "{tilt}");
        // A push of 1 m/s² upwards (10 % of g) is no measurement of up; nor is a time without
        // samples.
        let aid = aid_of(&|_| Vector3::new(0.0, 0.0, 1.0));
        assert!(aid.up_in_body(2_000_000_000, 1_000_000_000).is_none());
        assert!(aid.up_in_body(9_000_000_000, 1_000_000_000).is_none());
        // An orientation sensor: the up of its orientation at that time.
        let samples = (0..=300)
            .map(|k| OrientationSample {
                t_ns: k * 10_000_000,
                world_from_sensor: world_from_imu(k as f64 * 0.01),
            })
            .collect();
        let aid = InertialAid::new(
            InertialData::Orientation(samples),
            calib(ImuKind::Orientation, body_from_imu),
            BiasParams::default(),
        );
        let measured = aid
            .up_in_body(1_500_000_000, 1_000_000_000)
            .expect("covered");
        assert!(measured.angle(&up(1.5)) < 1e-9);
    }

    #[test]
    fn orientation_sensor_gives_the_relative_body_rotation() {
        let body_from_imu = UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0);
        let axis = Vector3::new(0.0, 0.6, 0.8);
        let samples = (0..=100)
            .map(|k| OrientationSample {
                t_ns: k * 10_000_000,
                world_from_sensor: UnitQuaternion::from_scaled_axis(axis * (0.01 * k as f64)),
            })
            .collect();
        let aid = InertialAid::new(
            InertialData::Orientation(samples),
            calib(ImuKind::Orientation, body_from_imu),
            BiasParams::default(),
        );
        let r = aid.body_rotation(0, 500_000_000).expect("covered");
        let expected =
            body_from_imu * UnitQuaternion::from_scaled_axis(axis * 0.5) * body_from_imu.inverse();
        assert!(r.body0_from_body1.angle_to(&expected) < 1e-12);
        assert!(aid.gyro_bias_rad_s().is_none());
    }
}
