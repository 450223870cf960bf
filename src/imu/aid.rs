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

    /// A gravity-aligned `world_from_body` rotation at camera time `t_ns` (world z up): from the
    /// mean specific force over `window_ns` (roll and pitch; heading zero) for a gyro+accel, or
    /// from the absolute orientation of an orientation sensor. `None` without samples there or
    /// when the body accelerates too much for the mean to be gravity (|mean| off 9.81 by 3 %).
    pub fn gravity_aligned_start(&self, t_ns: i64, window_ns: i64) -> Option<UnitQuaternion<f64>> {
        let tau = t_ns + self.calib.time_offset_ns;
        match &self.data {
            InertialData::Gyro(samples) => {
                let within: Vec<&ImuSample> = samples
                    .iter()
                    .filter(|s| s.t_ns >= tau && s.t_ns <= tau + window_ns)
                    .collect();
                if within.is_empty() {
                    return None;
                }
                let mean = within
                    .iter()
                    .fold(Vector3::zeros(), |acc, s| acc + s.accel_m_s2)
                    / within.len() as f64;
                if (mean.norm() - super::GRAVITY_M_S2).abs() > 0.03 * super::GRAVITY_M_S2 {
                    return None;
                }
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
}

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
        // At rest with the body's z up, the start is level.
        let start = aid.gravity_aligned_start(0, 100_000_000).expect("level");
        assert!(start.angle() < 1e-9);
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
