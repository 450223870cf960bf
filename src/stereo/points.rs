//! The error model: from a rectified pixel and its disparity to a 3D point with a covariance.
//!
//! In the rectified reference camera (pinhole `f`, principal point `(cx, cy)`, baseline `b`):
//! `Z = f b / d`, `X = (x - cx) Z / f`, `Y = (y - cy) Z / f`. First-order propagation of the
//! pixel noise `sigma_px` (on x and y) and the disparity noise `sigma_d` gives
//! `Sigma = J diag(sigma_px², sigma_px², sigma_d²) Jᵀ` with `J = d(X, Y, Z) / d(x, y, d)`:
//! `dZ/dd = -Z² / (f b)`, so `sigma_Z = Z² sigma_d / (f b)` (the depth error grows with the
//! square of the range: a 10 cm rig sees 1.6 m to about 0.9 mm per 0.02 px of disparity error),
//! `dX/dx = Z / f`, `dX/dd = (x - cx) / f dZ/dd`, and likewise for Y.
//!
//! The disparity noise is a fixed `sigma_d_px` (sub-pixel block matching reaches 0.1-0.3 px on
//! textured surfaces), or per pixel from a map of the matcher's own estimate.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::DisparityMap;

/// Noise of the measurements a point comes from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ErrorModel {
    /// Standard deviation of a disparity (px).
    pub sigma_d_px: f64,
    /// Standard deviation of the pixel position (px).
    pub sigma_px: f64,
}

impl ErrorModel {
    /// The covariance of one measured `(x, y, d)`: `diag(σ_px², σ_px², σ_d²)`.
    pub fn observation_covariance(&self) -> Matrix3<f64> {
        let (sp, sd) = (self.sigma_px, self.sigma_d_px);
        Matrix3::from_diagonal(&Vector3::new(sp * sp, sp * sp, sd * sd))
    }

    /// Its inverse, `diag(1 / σ_px², 1 / σ_px², 1 / σ_d²)`.
    pub fn observation_information(&self) -> Matrix3<f64> {
        let (sp, sd) = (self.sigma_px, self.sigma_d_px);
        Matrix3::from_diagonal(&Vector3::new(
            1.0 / (sp * sp),
            1.0 / (sp * sp),
            1.0 / (sd * sd),
        ))
    }
}

impl Default for ErrorModel {
    fn default() -> Self {
        Self {
            sigma_d_px: 0.25,
            sigma_px: 0.3,
        }
    }
}

/// The rectified geometry a disparity is measured in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RectifiedGeometry {
    pub focal_px: f64,
    pub cx: f64,
    pub cy: f64,
    pub baseline_m: f64,
}

impl RectifiedGeometry {
    /// The same geometry as the projection the motion solver reprojects with.
    pub fn projection(&self) -> crate::geometry::lm::StereoProjection {
        crate::geometry::lm::StereoProjection {
            focal_px: self.focal_px,
            cx: self.cx,
            cy: self.cy,
            baseline_m: self.baseline_m,
        }
    }

    /// The default largest disparity to search: that of a surface [`NEAREST_SURFACE_M`] from
    /// the reference camera, `f b / Z`, rounded up to one less than a multiple of 16 (the
    /// pyramid halves the range at each level), within 63..=255.
    pub fn default_max_disparity(&self) -> u32 {
        let d = (self.focal_px * self.baseline_m / NEAREST_SURFACE_M).ceil();
        if !d.is_finite() {
            return 63;
        }
        ((d.clamp(0.0, 255.0) as u32 + 1).next_multiple_of(16) - 1).clamp(63, 255)
    }
}

/// The nearest surface the default disparity range covers (m): a diver keeps the reef 1-3 m
/// away, a robot in a room or a car sees little nearer.
pub const NEAREST_SURFACE_M: f64 = 1.0;

/// A triangulated point in the rectified reference camera, with its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StereoPoint {
    pub pixel: Vector2<f64>,
    pub disparity_px: f64,
    pub p_in_rect: Vector3<f64>,
    pub cov_in_rect: Matrix3<f64>,
}

impl RectifiedGeometry {
    /// The point of pixel `(x, y)` at disparity `d`; `None` for non-positive or non-finite `d`.
    pub fn point(&self, x: f64, y: f64, d: f64) -> Option<Vector3<f64>> {
        if !(d.is_finite() && d > 0.0) {
            return None;
        }
        let z = self.focal_px * self.baseline_m / d;
        Some(Vector3::new(
            (x - self.cx) * z / self.focal_px,
            (y - self.cy) * z / self.focal_px,
            z,
        ))
    }

    /// `d(X, Y, Z) / d(x, y, d)` at pixel `(x, y)`, disparity `d`.
    pub fn jacobian(&self, x: f64, y: f64, d: f64) -> Matrix3<f64> {
        let f = self.focal_px;
        let z = f * self.baseline_m / d;
        let dz_dd = -z / d;
        Matrix3::new(
            z / f,
            0.0,
            (x - self.cx) / f * dz_dd,
            0.0,
            z / f,
            (y - self.cy) / f * dz_dd,
            0.0,
            0.0,
            dz_dd,
        )
    }

    /// Depth standard deviation `Z² sigma_d / (f b)`.
    pub fn sigma_z(&self, z: f64, sigma_d_px: f64) -> f64 {
        z * z * sigma_d_px / (self.focal_px * self.baseline_m)
    }

    /// The point with its covariance; `sigma_d_px` overrides the model's disparity noise.
    pub fn stereo_point(
        &self,
        x: f64,
        y: f64,
        d: f64,
        model: &ErrorModel,
        sigma_d_px: Option<f64>,
    ) -> Option<StereoPoint> {
        let p = self.point(x, y, d)?;
        let j = self.jacobian(x, y, d);
        let sd = sigma_d_px.unwrap_or(model.sigma_d_px);
        let noise = Matrix3::from_diagonal(&Vector3::new(
            model.sigma_px.powi(2),
            model.sigma_px.powi(2),
            sd * sd,
        ));
        Some(StereoPoint {
            pixel: Vector2::new(x, y),
            disparity_px: d,
            p_in_rect: p,
            cov_in_rect: j * noise * j.transpose(),
        })
    }

    /// Every valid pixel of a map (every `step`-th row and column) as a point, its disparity
    /// corrected by `offset_px` (see [`super::offset`]).
    pub fn points(
        &self,
        map: &DisparityMap,
        model: &ErrorModel,
        step: usize,
        offset_px: f64,
    ) -> Vec<StereoPoint> {
        let step = step.max(1);
        (0..map.height)
            .step_by(step)
            .flat_map(|y| (0..map.width).step_by(step).map(move |x| (x, y)))
            .filter_map(|(x, y)| {
                let d = map.get(x, y)?;
                self.stereo_point(x as f64, y as f64, f64::from(d) + offset_px, model, None)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    #[test]
    fn default_disparity_range_covers_a_surface_1_m_away() {
        let g = |focal_px, baseline_m| RectifiedGeometry {
            focal_px,
            cx: 0.0,
            cy: 0.0,
            baseline_m,
        };
        // AQUASENSOR V1 (58 px at 1 m) and EuRoC (50 px) keep the floor of 63.
        assert_eq!(g(580.0, 0.1).default_max_disparity(), 63);
        assert_eq!(g(458.0, 0.11).default_max_disparity(), 63);
        // AQUASENSOR V2: 1080 px x 12 cm = 130 px at 1 m.
        assert_eq!(g(1080.0, 0.12).default_max_disparity(), 143);
        assert_eq!(g(1000.0, 0.143).default_max_disparity(), 143);
        assert_eq!(g(1000.0, 0.1431).default_max_disparity(), 159);
        // A car's wide baseline is capped; degenerate geometry falls back to the floor.
        assert_eq!(g(718.0, 0.54).default_max_disparity(), 255);
        assert_eq!(g(f64::NAN, 0.1).default_max_disparity(), 63);
        assert_eq!(g(500.0, -0.1).default_max_disparity(), 63);
    }

    const G: RectifiedGeometry = RectifiedGeometry {
        focal_px: 580.0,
        cx: 319.5,
        cy: 239.5,
        baseline_m: 0.1,
    };

    #[test]
    fn depth_and_its_sigma() {
        let p = G.point(319.5, 239.5, 36.25).unwrap();
        assert!((p.z - 1.6).abs() < 1e-12);
        let sp = G
            .stereo_point(319.5, 239.5, 36.25, &ErrorModel::default(), Some(0.2))
            .unwrap();
        let expected = 1.6 * 1.6 * 0.2 / (580.0 * 0.1);
        assert!((sp.cov_in_rect[(2, 2)].sqrt() - expected).abs() < 1e-12);
        assert!((G.sigma_z(1.6, 0.2) - expected).abs() < 1e-15);
        assert!(G.point(1.0, 1.0, 0.0).is_none());
        assert!(G.point(1.0, 1.0, f64::INFINITY).is_none());
    }

    #[test]
    fn jacobian_matches_central_differences() {
        for &(x, y, d) in &[
            (10.0, 400.0, 20.0),
            (600.0, 30.0, 55.5),
            (319.5, 239.5, 36.0),
        ] {
            let j = G.jacobian(x, y, d);
            let h = 1e-5;
            for k in 0..3 {
                let mut a = [x, y, d];
                let mut b = [x, y, d];
                a[k] -= h;
                b[k] += h;
                let col = (G.point(b[0], b[1], b[2]).unwrap() - G.point(a[0], a[1], a[2]).unwrap())
                    / (2.0 * h);
                let err = (col - j.column(k)).norm() / j.column(k).norm().max(1e-12);
                assert!(err < 1e-7, "column {k} at ({x}, {y}, {d}): {err}");
            }
        }
    }

    #[test]
    fn covariance_matches_monte_carlo() {
        let model = ErrorModel {
            sigma_d_px: 0.3,
            sigma_px: 0.4,
        };
        let (x, y, d) = (500.0, 100.0, 40.0);
        let sp = G.stereo_point(x, y, d, &model, None).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (nx, nd) = (
            Normal::new(0.0, model.sigma_px).unwrap(),
            Normal::new(0.0, model.sigma_d_px).unwrap(),
        );
        let n = 200_000;
        let samples: Vec<Vector3<f64>> = (0..n)
            .map(|_| {
                G.point(
                    x + nx.sample(&mut rng),
                    y + nx.sample(&mut rng),
                    d + nd.sample(&mut rng),
                )
                .unwrap()
            })
            .collect();
        let mean = samples.iter().sum::<Vector3<f64>>() / n as f64;
        let cov = samples
            .iter()
            .map(|s| (s - mean) * (s - mean).transpose())
            .sum::<Matrix3<f64>>()
            / (n - 1) as f64;
        // First order is accurate to a few per cent at 0.3 px of 40 px.
        let rel = (cov - sp.cov_in_rect).norm() / sp.cov_in_rect.norm();
        assert!(rel < 0.03, "relative covariance error {rel}");
    }
}
