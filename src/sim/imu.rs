//! Simulated inertial sensors, exact up to the noise and bias they are given.
//!
//! 6-DOF IMU (Kalibr's noise model): `gyro = w_imu + b_g + n_g`, `accel = R_imu_world (a -
//! g) + b_a + n_a` with `g = (0, 0, -9.81)` in the world frame (z up), white noise of standard
//! deviation `density / sqrt(dt)` per sample and biases doing a random walk of
//! `random_walk * sqrt(dt)` per sample. Angular rate and acceleration come from the analytic
//! trajectory derivatives; an IMU away from the body origin adds the lever-arm acceleration.
//!
//! 3-DOF orientation sensor (InertiaCube-style): the absolute orientation `world_from_imu`
//! rotated by a small constant heading error and white noise per axis.

use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, RngExt};
use rand_distr::{Distribution, StandardNormal};

use super::motion::DiverMotion;
use crate::io::euroc::OrientationSample;
use crate::rig::{ImuCalibration, ImuKind};

pub use crate::imu::GRAVITY_M_S2;

/// One 6-DOF sample with the true biases at its time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuTruthSample {
    pub t_ns: i64,
    pub gyro_rad_s: Vector3<f64>,
    pub accel_m_s2: Vector3<f64>,
    pub gyro_bias_rad_s: Vector3<f64>,
    pub accel_bias_m_s2: Vector3<f64>,
}

/// What the rig's inertial sensor recorded.
#[derive(Debug, Clone, PartialEq)]
pub enum InertialRecord {
    Imu(Vec<ImuTruthSample>),
    Orientation(Vec<OrientationSample>),
}

fn normal3(rng: &mut impl Rng) -> Vector3<f64> {
    Vector3::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    )
}

/// Sample the inertial sensor from `t_start_s` to `t_end_s` (dive time); sample `k` is stamped
/// `t0_ns + round(t_start_s * 1e9) + k * period_ns`. The initial biases are drawn per axis
/// from N(0, 0.004 rad/s) (gyro) and N(0, 0.03 m/s²) (accelerometer; about 0.2° of apparent
/// tilt), times `bias_scale`.
pub fn simulate_inertial(
    motion: &DiverMotion,
    imu: &ImuCalibration,
    t0_ns: i64,
    t_start_s: f64,
    t_end_s: f64,
    bias_scale: f64,
    rng: &mut impl Rng,
) -> InertialRecord {
    let period_ns = (1e9 / imu.rate_hz).round() as i64;
    let dt = period_ns as f64 * 1e-9;
    let start_ns = (t_start_s * 1e9).round() as i64;
    let n = ((t_end_s - t_start_s) / dt).floor() as usize + 1;
    let lever = imu.body_from_imu.translation.vector;
    let body_from_imu_rot = imu.body_from_imu.rotation;
    match imu.kind {
        ImuKind::GyroAccel => {
            let noise = imu.noise;
            let mut b_g = normal3(rng) * (0.004 * bias_scale);
            let mut b_a = normal3(rng) * (0.03 * bias_scale);
            let gyro_sigma = noise.gyro_noise_density_rad_s_sqrt_hz / dt.sqrt();
            let accel_sigma = noise.accel_noise_density_m_s2_sqrt_hz / dt.sqrt();
            let gyro_walk = noise.gyro_random_walk_rad_s2_sqrt_hz * dt.sqrt();
            let accel_walk = noise.accel_random_walk_m_s3_sqrt_hz * dt.sqrt();
            let samples = (0..n)
                .map(|k| {
                    let rel_ns = start_ns + k as i64 * period_ns;
                    let t = rel_ns as f64 * 1e-9;
                    let s = motion.state(t);
                    let w_imu = body_from_imu_rot.inverse() * s.angular_rate_in_body_rad_s;
                    let mut accel_world = s.accel_in_world_m_s2;
                    if lever.norm() > 0.0 {
                        // d^2/dt^2 of R(t) lever, by central differences on the analytic path.
                        let h = 1e-3;
                        let arm = |t: f64| motion.state(t).world_from_body.rotation * lever;
                        accel_world += (arm(t + h) - 2.0 * arm(t) + arm(t - h)) / (h * h);
                    }
                    let world_from_imu = s.world_from_body.rotation * body_from_imu_rot;
                    let specific = world_from_imu.inverse()
                        * (accel_world + Vector3::new(0.0, 0.0, GRAVITY_M_S2));
                    let sample = ImuTruthSample {
                        t_ns: t0_ns + rel_ns,
                        gyro_rad_s: w_imu + b_g + normal3(rng) * gyro_sigma,
                        accel_m_s2: specific + b_a + normal3(rng) * accel_sigma,
                        gyro_bias_rad_s: b_g,
                        accel_bias_m_s2: b_a,
                    };
                    b_g += normal3(rng) * gyro_walk;
                    b_a += normal3(rng) * accel_walk;
                    sample
                })
                .collect();
            InertialRecord::Imu(samples)
        }
        ImuKind::Orientation => {
            let heading_error =
                UnitQuaternion::from_euler_angles(0.0, 0.0, rng.random_range(-0.01..0.01));
            let sigma = imu.noise.orientation_noise_rad;
            let samples = (0..n)
                .map(|k| {
                    let rel_ns = start_ns + k as i64 * period_ns;
                    let s = motion.state(rel_ns as f64 * 1e-9);
                    let truth = s.world_from_body.rotation * body_from_imu_rot;
                    let jitter = UnitQuaternion::from_scaled_axis(normal3(rng) * sigma);
                    OrientationSample {
                        t_ns: t0_ns + rel_ns,
                        world_from_sensor: heading_error * truth * jitter,
                    }
                })
                .collect();
            InertialRecord::Orientation(samples)
        }
    }
}
