//! Preintegration of IMU samples between two camera frames (Forster et al., "On-Manifold
//! Preintegration for Real-Time Visual-Inertial Odometry", T-RO 2017, eqs. 26-38).
//!
//! The camera clock maps to the IMU clock by `t_imu = t_cam + time_offset_ns` (Kalibr's
//! `timeshift_cam_imu`). Between the IMU times `tau_0` and `tau_1` of two frames the samples are
//! cut into segments at every sample time; the rate at the segment ends is interpolated linearly
//! (so frames between samples are handled exactly for piecewise-linear rates), and each segment
//! is integrated at its midpoint:
//!
//! - `dR_{k+1} = dR_k Exp((w_mid - b_g) dt)`
//! - `dv_{k+1} = dv_k + dR_half (a_mid - b_a) dt`, `dp_{k+1} = dp_k + dv_k dt + dR_half (a_mid - b_a) dt²/2`,
//!   with `dR_half = dR_k Exp((w_mid - b_g) dt / 2)`.
//!
//! `dR` maps the IMU frame at `tau_1` into the IMU frame at `tau_0` (`imu0_from_imu1`); `dv`, `dp`
//! are in the IMU frame at `tau_0` and exclude gravity. Alongside, the rotation's covariance from
//! the gyro white noise `sigma_g` (continuous density) propagates as
//! `S_{k+1} = E_kᵀ S_k E_k + Jr_k Jr_kᵀ sigma_g² dt` (`E_k = Exp(w dt)`, `Jr_k = Jr(w dt)`), and
//! the Jacobian of `dR` with respect to the gyro bias as `J_{k+1} = E_kᵀ J_k - Jr_k dt`, so that a
//! small bias change `db` corrects the rotation without re-integrating:
//! `dR(b + db) ~ dR(b) Exp(J db)`.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::ImuError;
use crate::geometry::so3::{exp, right_jacobian};
use crate::io::euroc::ImuSample;

/// Gyro and accelerometer biases (IMU frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImuBias {
    pub gyro_rad_s: Vector3<f64>,
    pub accel_m_s2: Vector3<f64>,
}

/// The motion of the IMU between two instants, from its own samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Preintegrated {
    /// IMU frame at the end into the IMU frame at the start.
    pub imu0_from_imu1: UnitQuaternion<f64>,
    /// Velocity change without gravity, in the IMU frame at the start (m/s).
    pub delta_v_m_s: Vector3<f64>,
    /// Position change without gravity and initial velocity, in the start IMU frame (m).
    pub delta_p_m: Vector3<f64>,
    /// Length of the interval (s).
    pub dt_s: f64,
    /// `d Log(dR) / d b_g` (right-perturbation form: `dR(b + db) ~ dR Exp(J db)`).
    pub rotation_by_gyro_bias: Matrix3<f64>,
    /// Covariance of the rotation's right perturbation from the gyro white noise (rad²).
    pub rotation_cov_rad2: Matrix3<f64>,
    /// The bias the samples were corrected with.
    pub bias: ImuBias,
}

impl Preintegrated {
    /// The rotation for another gyro bias, to first order.
    pub fn rotation_with_gyro_bias(&self, gyro_bias_rad_s: &Vector3<f64>) -> UnitQuaternion<f64> {
        let db = gyro_bias_rad_s - self.bias.gyro_rad_s;
        self.imu0_from_imu1 * exp(&(self.rotation_by_gyro_bias * db))
    }
}

/// Rate and specific force at IMU time `tau_ns`, linear between the neighbouring samples;
/// `index` is the sample at or before `tau_ns`.
fn sample_at(samples: &[ImuSample], index: usize, tau_ns: i64) -> (Vector3<f64>, Vector3<f64>) {
    let a = &samples[index];
    let Some(b) = samples.get(index + 1) else {
        return (a.gyro_rad_s, a.accel_m_s2);
    };
    let span = (b.t_ns - a.t_ns) as f64;
    let s = if span > 0.0 {
        ((tau_ns - a.t_ns) as f64 / span).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (
        a.gyro_rad_s + (b.gyro_rad_s - a.gyro_rad_s) * s,
        a.accel_m_s2 + (b.accel_m_s2 - a.accel_m_s2) * s,
    )
}

/// Preintegrate `samples` (sorted by time, IMU clock) between the camera times `t0_ns` and
/// `t1_ns`.
///
/// # Errors
/// [`ImuError::NotCovered`] when the samples do not span the interval, [`ImuError::Gap`] when
/// two consecutive samples inside it are further apart than `max_gap_ns`,
/// [`ImuError::Backwards`] when `t1_ns < t0_ns`.
///
/// # Example
/// ```
/// use nalgebra::Vector3;
/// use reefmap::imu::{ImuBias, preintegrate};
/// use reefmap::io::euroc::ImuSample;
/// // Turning at 0.5 rad/s about z for one second.
/// let samples: Vec<ImuSample> = (0..=200)
///     .map(|k| ImuSample {
///         t_ns: k * 5_000_000,
///         gyro_rad_s: Vector3::new(0.0, 0.0, 0.5),
///         accel_m_s2: Vector3::new(0.0, 0.0, 9.81),
///     })
///     .collect();
/// let p = preintegrate(&samples, 0, 1_000_000_000, 0, &ImuBias::default(), 1e-4, 50_000_000)
///     .unwrap();
/// assert!((p.imu0_from_imu1.angle() - 0.5).abs() < 1e-12);
/// ```
pub fn preintegrate(
    samples: &[ImuSample],
    t0_ns: i64,
    t1_ns: i64,
    time_offset_ns: i64,
    bias: &ImuBias,
    gyro_noise_density_rad_s_sqrt_hz: f64,
    max_gap_ns: i64,
) -> Result<Preintegrated, ImuError> {
    if t1_ns < t0_ns {
        return Err(ImuError::Backwards { t0_ns, t1_ns });
    }
    let (tau0, tau1) = (t0_ns + time_offset_ns, t1_ns + time_offset_ns);
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return Err(ImuError::NotCovered {
            t0_ns: tau0,
            t1_ns: tau1,
            first_ns: 0,
            last_ns: 0,
        });
    };
    if first.t_ns > tau0 || last.t_ns < tau1 {
        return Err(ImuError::NotCovered {
            t0_ns: tau0,
            t1_ns: tau1,
            first_ns: first.t_ns,
            last_ns: last.t_ns,
        });
    }
    // The last sample at or before tau0.
    let mut k = samples
        .partition_point(|s| s.t_ns <= tau0)
        .saturating_sub(1);
    let sigma2 = gyro_noise_density_rad_s_sqrt_hz * gyro_noise_density_rad_s_sqrt_hz;
    let mut rot = UnitQuaternion::identity();
    let mut dv = Vector3::zeros();
    let mut dp = Vector3::zeros();
    let mut jac = Matrix3::zeros();
    let mut cov = Matrix3::zeros();
    let mut t = tau0;
    let (mut w_a, mut a_a) = sample_at(samples, k, t);
    while t < tau1 {
        let next_sample = samples.get(k + 1).map_or(tau1, |s| s.t_ns);
        if next_sample - samples[k].t_ns > max_gap_ns {
            return Err(ImuError::Gap {
                at_ns: samples[k].t_ns,
                gap_ns: next_sample - samples[k].t_ns,
            });
        }
        let t_b = next_sample.min(tau1);
        let (w_b, a_b) = if t_b == next_sample && k + 1 < samples.len() {
            (samples[k + 1].gyro_rad_s, samples[k + 1].accel_m_s2)
        } else {
            sample_at(samples, k, t_b)
        };
        let dt = (t_b - t) as f64 * 1e-9;
        if dt > 0.0 {
            let w = (w_a + w_b) * 0.5 - bias.gyro_rad_s;
            let a = (a_a + a_b) * 0.5 - bias.accel_m_s2;
            let step = exp(&(w * dt));
            let half = rot * exp(&(w * (0.5 * dt)));
            let acc = half * a;
            dp += dv * dt + acc * (0.5 * dt * dt);
            dv += acc * dt;
            let e_t = step.inverse().to_rotation_matrix().into_inner();
            let jr = right_jacobian(&(w * dt));
            jac = e_t * jac - jr * dt;
            cov = e_t * cov * e_t.transpose() + jr * jr.transpose() * (sigma2 * dt);
            rot *= step;
        }
        t = t_b;
        (w_a, a_a) = (w_b, a_b);
        if t_b == next_sample {
            k += 1;
        }
    }
    Ok(Preintegrated {
        imu0_from_imu1: rot,
        delta_v_m_s: dv,
        delta_p_m: dp,
        dt_s: (tau1 - tau0) as f64 * 1e-9,
        rotation_by_gyro_bias: jac,
        rotation_cov_rad2: cov,
        bias: *bias,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::so3::log;

    /// Samples of a body turning with `w(t) = w0 + w1 t` about a fixed axis (exactly
    /// piecewise linear, so the midpoint rule is exact) at 200 Hz.
    fn ramp(axis: Vector3<f64>, w0: f64, w1: f64, seconds: f64) -> Vec<ImuSample> {
        let n = (seconds * 200.0).round() as i64;
        (0..=n)
            .map(|k| {
                let t = k as f64 * 0.005;
                ImuSample {
                    t_ns: k * 5_000_000,
                    gyro_rad_s: axis * (w0 + w1 * t),
                    accel_m_s2: Vector3::new(0.0, 0.0, 9.81),
                }
            })
            .collect()
    }

    #[test]
    fn fixed_axis_ramp_integrates_exactly_between_samples() {
        let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
        let samples = ramp(axis, 0.3, 0.8, 2.0);
        // Camera times between samples, with an offset.
        let (t0, t1, off) = (123_456_789, 1_654_321_000, 2_500_000);
        let p = preintegrate(&samples, t0, t1, off, &ImuBias::default(), 1e-4, 20_000_000)
            .expect("covered");
        let (a, b) = ((t0 + off) as f64 * 1e-9, (t1 + off) as f64 * 1e-9);
        let angle = 0.3 * (b - a) + 0.4 * (b * b - a * a);
        let expected = UnitQuaternion::from_scaled_axis(axis * angle);
        assert!(p.imu0_from_imu1.angle_to(&expected) < 1e-12);
        assert!((p.dt_s - (b - a)).abs() < 1e-12);
    }

    #[test]
    fn constant_rotation_and_acceleration() {
        // At rest with gravity only: dv = a dt, dp = a dt²/2.
        let samples = ramp(Vector3::x(), 0.0, 0.0, 1.0);
        let p = preintegrate(
            &samples,
            0,
            500_000_000,
            0,
            &ImuBias::default(),
            1e-4,
            10_000_000,
        )
        .expect("covered");
        assert!((p.delta_v_m_s - Vector3::new(0.0, 0.0, 9.81 * 0.5)).norm() < 1e-12);
        assert!((p.delta_p_m - Vector3::new(0.0, 0.0, 9.81 * 0.125)).norm() < 1e-12);
        // The rotation covariance grows with the interval: sigma² T on each axis.
        assert!((p.rotation_cov_rad2[(0, 0)] - 1e-8 * 0.5).abs() < 1e-14);
    }

    #[test]
    fn bias_jacobian_matches_reintegration() {
        let axis = Vector3::new(0.2, 0.9, -0.3).normalize();
        let mut samples = ramp(axis, 0.5, -0.4, 1.0);
        for (k, s) in samples.iter_mut().enumerate() {
            s.gyro_rad_s += Vector3::new(0.3, -0.2, 0.1) * (k as f64 * 0.01).sin();
        }
        let b0 = ImuBias::default();
        let p = preintegrate(&samples, 0, 900_000_000, 0, &b0, 1e-4, 10_000_000).expect("ok");
        for axis in 0..3 {
            let h = 1e-6;
            let mut bp = b0;
            bp.gyro_rad_s[axis] += h;
            let mut bm = b0;
            bm.gyro_rad_s[axis] -= h;
            let rp = preintegrate(&samples, 0, 900_000_000, 0, &bp, 1e-4, 10_000_000)
                .expect("ok")
                .imu0_from_imu1;
            let rm = preintegrate(&samples, 0, 900_000_000, 0, &bm, 1e-4, 10_000_000)
                .expect("ok")
                .imu0_from_imu1;
            let numeric = (log(&(p.imu0_from_imu1.inverse() * rp))
                - log(&(p.imu0_from_imu1.inverse() * rm)))
                / (2.0 * h);
            let analytic = p.rotation_by_gyro_bias.column(axis);
            assert!(
                (numeric - analytic).norm() < 1e-6 * analytic.norm().max(1.0),
                "axis {axis}: {numeric} vs {analytic}"
            );
        }
        // And the first-order correction is close to re-integration for a real bias step.
        let db = Vector3::new(0.004, -0.003, 0.002);
        let b1 = ImuBias {
            gyro_rad_s: db,
            ..b0
        };
        let exact = preintegrate(&samples, 0, 900_000_000, 0, &b1, 1e-4, 10_000_000)
            .expect("ok")
            .imu0_from_imu1;
        assert!(p.rotation_with_gyro_bias(&db).angle_to(&exact) < 1e-5);
    }

    #[test]
    fn errors_name_the_problem() {
        let samples = ramp(Vector3::z(), 0.1, 0.0, 1.0);
        assert!(matches!(
            preintegrate(
                &samples,
                0,
                2_000_000_000,
                0,
                &ImuBias::default(),
                1e-4,
                1 << 40
            ),
            Err(ImuError::NotCovered { .. })
        ));
        assert!(matches!(
            preintegrate(&samples, 10, 5, 0, &ImuBias::default(), 1e-4, 1 << 40),
            Err(ImuError::Backwards { .. })
        ));
        let mut gappy = samples.clone();
        gappy.drain(50..80);
        assert!(matches!(
            preintegrate(
                &gappy,
                0,
                900_000_000,
                0,
                &ImuBias::default(),
                1e-4,
                20_000_000
            ),
            Err(ImuError::Gap { .. })
        ));
    }
}
