//! Online gyro bias from the vision-only rotations.
//!
//! Between two frames the vision solve measures the body rotation `R_v`; the gyro, integrated
//! with the bias guess `b0`, predicts `dR(b0)`, and to first order `dR(b) = dR(b0) Exp(J (b - b0))`
//! (see [`super::preintegration`]). So each interval gives a linear measurement
//! `J b = Log(dR(b0)ᵀ R_v) + J b0` with the noise of the vision rotation (`sigma_vision_rad`)
//! and the gyro white noise. The estimator keeps the information form `H b = g` of these
//! measurements and a prior (`b = 0` with `prior_sigma_rad_s`); older information fades with
//! the bias random walk (`forget_per_s`).
//!
//! Only non-overlapping intervals should be committed (the pipeline commits the longest interval
//! measured from each keyframe when the keyframe is replaced, and uses the open keyframe's latest
//! interval as a tentative measurement), so that the shared error of one keyframe is not counted
//! many times. The long intervals are what make the bias observable: over `T` seconds the vision
//! error `sigma_v` bounds the bias to about `sigma_v / T` per axis.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::Preintegrated;
use crate::geometry::so3::log;

/// Settings of the bias estimator.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BiasParams {
    /// Standard deviation of a vision-only rotation between two frames (rad).
    pub sigma_vision_rad: f64,
    /// Prior standard deviation of each bias component around zero (rad/s).
    pub prior_sigma_rad_s: f64,
    /// Fraction of the information that fades per second (the bias wanders).
    pub forget_per_s: f64,
    /// Floor of the bias standard deviation a rotation prior is weighted with (rad/s): the
    /// vision rotations the bias is learnt from carry small systematic errors, and a prior
    /// trusted beyond them would pull the trajectory with them.
    pub prior_floor_rad_s: f64,
}

impl Default for BiasParams {
    fn default() -> Self {
        Self {
            sigma_vision_rad: 1.5e-3,
            prior_sigma_rad_s: 0.05,
            forget_per_s: 0.01,
            prior_floor_rad_s: 3e-3,
        }
    }
}

/// One interval's measurement in information form.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Information {
    h: Matrix3<f64>,
    g: Vector3<f64>,
}

impl Information {
    fn zero() -> Self {
        Self {
            h: Matrix3::zeros(),
            g: Vector3::zeros(),
        }
    }
}

/// Gyro bias estimator.
#[derive(Debug, Clone, PartialEq)]
pub struct GyroBiasEstimator {
    params: BiasParams,
    committed: Information,
    tentative: Option<Information>,
}

impl GyroBiasEstimator {
    /// An estimator at the prior.
    pub fn new(params: BiasParams) -> Self {
        Self {
            params,
            committed: Information::zero(),
            tentative: None,
        }
    }

    fn measurement(
        &self,
        gyro: &Preintegrated,
        vision_imu0_from_imu1: &UnitQuaternion<f64>,
    ) -> Information {
        let j = gyro.rotation_by_gyro_bias;
        let r = log(&(gyro.imu0_from_imu1.inverse() * vision_imu0_from_imu1));
        let s = gyro.rotation_cov_rad2 + Matrix3::identity() * self.params.sigma_vision_rad.powi(2);
        let w = s.try_inverse().unwrap_or_else(Matrix3::zeros);
        Information {
            h: j.transpose() * w * j,
            g: j.transpose() * w * (r + j * gyro.bias.gyro_rad_s),
        }
    }

    /// Replace the tentative measurement (the open keyframe's interval).
    pub fn set_tentative(
        &mut self,
        gyro: &Preintegrated,
        vision_imu0_from_imu1: &UnitQuaternion<f64>,
    ) {
        self.tentative = Some(self.measurement(gyro, vision_imu0_from_imu1));
    }

    /// Drop the tentative measurement (its interval failed).
    pub fn clear_tentative(&mut self) {
        self.tentative = None;
    }

    /// Commit the tentative measurement, after fading the older ones over `elapsed_s`.
    pub fn commit(&mut self, elapsed_s: f64) {
        let keep = (1.0 - self.params.forget_per_s).powf(elapsed_s.max(0.0));
        self.committed.h *= keep;
        self.committed.g *= keep;
        if let Some(t) = self.tentative.take() {
            self.committed.h += t.h;
            self.committed.g += t.g;
        }
    }

    fn total(&self) -> (Matrix3<f64>, Vector3<f64>) {
        let prior = Matrix3::identity() / self.params.prior_sigma_rad_s.powi(2);
        let t = self.tentative.unwrap_or_else(Information::zero);
        (prior + self.committed.h + t.h, self.committed.g + t.g)
    }

    /// The current estimate (rad/s).
    pub fn bias_rad_s(&self) -> Vector3<f64> {
        let (h, g) = self.total();
        h.cholesky().map_or_else(Vector3::zeros, |c| c.solve(&g))
    }

    /// The covariance a rotation prior is weighted with: the estimate's, at least the floor.
    pub fn prior_covariance(&self) -> Matrix3<f64> {
        let c = self.covariance();
        let floor = self.params.prior_floor_rad_s.powi(2);
        let eig = c.symmetric_eigen();
        let d = eig.eigenvalues.map(|v| v.max(floor));
        eig.eigenvectors * Matrix3::from_diagonal(&d) * eig.eigenvectors.transpose()
    }

    /// Covariance of the estimate (rad²/s²).
    pub fn covariance(&self) -> Matrix3<f64> {
        let (h, _) = self.total();
        h.try_inverse()
            .unwrap_or_else(|| Matrix3::identity() * self.params.prior_sigma_rad_s.powi(2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imu::{ImuBias, preintegrate};
    use crate::io::euroc::ImuSample;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn recovers_a_constant_bias_from_noisy_vision_rotations() {
        let bias = Vector3::new(0.012, -0.021, 0.007);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let noise = Normal::new(0.0, 1.0).expect("sigma");
        // A body turning smoothly; the gyro reads the rate plus the bias.
        let rate = |t: f64| Vector3::new(0.3 * (0.7 * t).sin(), 0.2 * (1.3 * t).cos(), 0.1);
        let samples: Vec<ImuSample> = (0..=4000)
            .map(|k| {
                let t = k as f64 * 0.005;
                ImuSample {
                    t_ns: k * 5_000_000,
                    gyro_rad_s: rate(t) + bias,
                    accel_m_s2: Vector3::new(0.0, 0.0, 9.81),
                }
            })
            .collect();
        let truth: Vec<ImuSample> = samples
            .iter()
            .map(|s| ImuSample {
                gyro_rad_s: s.gyro_rad_s - bias,
                ..*s
            })
            .collect();
        let mut est = GyroBiasEstimator::new(BiasParams::default());
        // Keyframe intervals of 0.3 s; vision rotations with 1 mrad noise.
        for k in 0..60 {
            let (t0, t1) = (k * 300_000_000, (k + 1) * 300_000_000);
            let current = ImuBias {
                gyro_rad_s: est.bias_rad_s(),
                ..ImuBias::default()
            };
            let gyro = preintegrate(&samples, t0, t1, 0, &current, 1.7e-4, 10_000_000).expect("ok");
            let true_rot = preintegrate(&truth, t0, t1, 0, &ImuBias::default(), 1.7e-4, 10_000_000)
                .expect("ok")
                .imu0_from_imu1;
            let n = Vector3::new(
                noise.sample(&mut rng),
                noise.sample(&mut rng),
                noise.sample(&mut rng),
            ) * 1e-3;
            let vision = true_rot * crate::geometry::so3::exp(&n);
            est.set_tentative(&gyro, &vision);
            est.commit(0.3);
        }
        let err = (est.bias_rad_s() - bias).norm();
        assert!(err < 1e-3, "bias error {err}");
        let sigma = est.covariance().diagonal().map(f64::sqrt);
        assert!(sigma.max() < 2e-3, "bias sigma {sigma}");
    }
}
