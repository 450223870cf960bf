//! Pinhole camera with Brown-Conrady distortion (OpenCV's `k1 k2 p1 p2 k3` model).
//!
//! # Model (OpenCV `projectPoints`, "Camera Calibration and 3D Reconstruction", `calib3d`)
//!
//! A point `p_in_cam = (X, Y, Z)` (x right, y down, z forward, metres) projects to normalised
//! coordinates `(x, y) = (X/Z, Y/Z)`, is distorted with
//!
//! ```text
//! r² = x² + y²,   radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
//! x_d = x radial + 2 p1 x y + p2 (r² + 2x²)
//! y_d = y radial + p1 (r² + 2y²) + 2 p2 x y
//! ```
//!
//! and lands on the pixel `(u, v) = (fx x_d + cx, fy y_d + cy)`; pixel centres are at integer
//! coordinates, so the image covers `[-0.5, width - 0.5) x [-0.5, height - 0.5)`
//! ([`Camera::contains`]).
//!
//! # Derivatives
//!
//! With `dr = k1 + 2 k2 r² + 3 k3 r⁴` (so that `∂radial/∂x = 2x dr`), the distortion Jacobian
//! ([`Camera::distort_jacobian`]) is
//!
//! ```text
//! ∂x_d/∂x = radial + 2x² dr + 2 p1 y + 6 p2 x
//! ∂x_d/∂y = ∂y_d/∂x = 2xy dr + 2 p1 x + 2 p2 y
//! ∂y_d/∂y = radial + 2y² dr + 6 p1 y + 2 p2 x
//! ```
//!
//! The point Jacobian ([`Camera::project_with_jacobian`]) chains it:
//! `∂(u,v)/∂p = diag(fx, fy) · J_d · [[1/Z, 0, -X/Z²], [0, 1/Z, -Y/Z²]]`. The intrinsics Jacobian
//! ([`Camera::intrinsics_jacobian`], columns in [`INTRINSIC_PARAMETERS`] order) is
//! `∂u/∂(fx, cx) = (x_d, 1)`, `∂v/∂(fy, cy) = (y_d, 1)`, and for the distortion coefficients
//! `∂u/∂(k1, k2, k3) = fx x (r², r⁴, r⁶)`, `∂u/∂(p1, p2) = fx (2xy, r² + 2x²)`,
//! `∂v/∂(k1, k2, k3) = fy y (r², r⁴, r⁶)`, `∂v/∂(p1, p2) = fy (r² + 2y², 2xy)`.
//!
//! # Undistortion
//!
//! [`Camera::undistort`] solves `distort(x) = x_d` by Newton's method with the analytic Jacobian,
//! starting from `x = x_d`, halving the step until the residual decreases, and falling back to
//! OpenCV's fixed-point update `x = (x_d - tangential(x)) / radial(x)` where the Jacobian is
//! singular. It stops at the rounding floor and accepts a solution when
//! `|distort(x) - x_d| <= UNDISTORT_TOLERANCE · (1 + |x_d|)` in normalised units (1e-13: a
//! few 1e-10 px at most on the image of a 1000 px focal length; measured round trips stay
//! near 1e-13 px). OpenCV's `undistortPoints` solves the same equation with a fixed number of
//! fixed-point iterations (5 by default), which converges only linearly and can stop well
//! short of that at strongly distorted image corners.
//!
//! # Limits
//!
//! - Barrel distortion (`k1 < 0`) folds back beyond the radius where `∂r_d/∂r = 0`; past it
//!   two rays share a pixel, and further out `radial < 0` flips rays through the centre: the
//!   model does not describe the lens there. [`Camera::undistort`] refuses such inputs
//!   ([`CameraError::BeyondDistortionFold`]); [`Camera::project`], like OpenCV, does not
//!   check, so a point far outside the field of view can land in the image.
//! - Perspective only: no fisheye or omnidirectional model, nothing at or behind `Z = 0`
//!   ([`Camera::project`] returns `None` for `Z <= f64::EPSILON` and for non-finite input).
//!
//! # Example
//!
//! ```
//! use nalgebra::Vector3;
//! use reefmap::rig::{Camera, Distortion};
//!
//! let cam0 = Camera {
//!     name: "cam0".into(),
//!     width: 752,
//!     height: 480,
//!     fx: 458.654,
//!     fy: 457.296,
//!     cx: 367.215,
//!     cy: 248.375,
//!     dist: Distortion::from([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]),
//! };
//! let p_in_cam = Vector3::new(0.3, -0.2, 2.0);
//! let pixel = cam0.project(&p_in_cam).expect("in front of the camera");
//! assert!(cam0.contains(&pixel));
//! let ray = cam0.unproject(&pixel)?;
//! assert!((ray * p_in_cam.z - p_in_cam).norm() < 1e-12);
//! # Ok::<(), reefmap::rig::camera::CameraError>(())
//! ```

use nalgebra::{Matrix2, Matrix2x3, Matrix3, SMatrix, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// Accepted undistortion residual `|distort(x) - x_d|`, normalised units, per unit of
/// `1 + |x_d|` (1e-10 px at a 1000 px focal length).
pub const UNDISTORT_TOLERANCE: f64 = 1e-13;

/// Iteration cap for [`Camera::undistort`]; Newton needs 3 to 6 inside a realistic image.
pub const UNDISTORT_MAX_ITERATIONS: usize = 50;

/// Step halvings tried per undistortion iteration before giving up.
const MAX_STEP_HALVINGS: usize = 30;

/// The order of the columns of [`Camera::intrinsics_jacobian`].
pub const INTRINSIC_PARAMETERS: [&str; 9] = ["fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"];

/// Why a pixel or normalised coordinate could not be mapped back to a ray.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The input (pixel or normalised coordinate) has a NaN or infinite component.
    #[error("coordinates ({x}, {y}) are not finite")]
    NonFinite { x: f64, y: f64 },
    /// Newton's method stopped with a residual above [`UNDISTORT_TOLERANCE`].
    #[error(
        "undistorting normalised ({x_d}, {y_d}) did not converge: residual {residual:.3e} \
         (normalised) after {iterations} iterations"
    )]
    UndistortNotConverged {
        x_d: f64,
        y_d: f64,
        residual: f64,
        iterations: usize,
    },
    /// The only preimage found lies past the radius where the distortion folds back (the
    /// Jacobian determinant or the radial factor is not positive there), so no ray of the lens
    /// maps to this coordinate.
    #[error(
        "normalised ({x_d}, {y_d}) lies beyond the fold of the distortion model \
         (Jacobian determinant {jacobian_det:.3e}, radial factor {radial:.3e})"
    )]
    BeyondDistortionFold {
        x_d: f64,
        y_d: f64,
        jacobian_det: f64,
        radial: f64,
    },
}

/// Brown-Conrady distortion coefficients, in OpenCV's order; written as `[k1, k2, p1, p2, k3]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "[f64; 5]", into = "[f64; 5]")]
pub struct Distortion {
    pub k1: f64,
    pub k2: f64,
    pub p1: f64,
    pub p2: f64,
    pub k3: f64,
}

impl Distortion {
    /// From coefficients in OpenCV's order, `k1 k2 p1 p2` or `k1 k2 p1 p2 k3`; `None` for any
    /// other count.
    pub fn from_coefficients(c: &[f64]) -> Option<Self> {
        match *c {
            [k1, k2, p1, p2] => Some(Self {
                k1,
                k2,
                p1,
                p2,
                k3: 0.0,
            }),
            [k1, k2, p1, p2, k3] => Some(Self { k1, k2, p1, p2, k3 }),
            _ => None,
        }
    }
}

impl From<[f64; 5]> for Distortion {
    fn from([k1, k2, p1, p2, k3]: [f64; 5]) -> Self {
        Self { k1, k2, p1, p2, k3 }
    }
}

impl From<Distortion> for [f64; 5] {
    fn from(d: Distortion) -> Self {
        [d.k1, d.k2, d.p1, d.p2, d.k3]
    }
}

/// One calibrated camera: image size, intrinsics in pixels and distortion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    #[serde(default)]
    pub dist: Distortion,
}

fn is_finite2(v: &Vector2<f64>) -> bool {
    v.x.is_finite() && v.y.is_finite()
}

impl Camera {
    /// Distort normalised image coordinates.
    pub fn distort(&self, xn: &Vector2<f64>) -> Vector2<f64> {
        let Distortion { k1, k2, p1, p2, k3 } = self.dist;
        let (x, y) = (xn.x, xn.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        Vector2::new(
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        )
    }

    /// The Jacobian `∂ distort(xn) / ∂ xn` (2x2, symmetric; formula in the module docs).
    pub fn distort_jacobian(&self, xn: &Vector2<f64>) -> Matrix2<f64> {
        let Distortion { k1, k2, p1, p2, k3 } = self.dist;
        let (x, y) = (xn.x, xn.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        let dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2);
        let off = 2.0 * x * y * dr + 2.0 * p1 * x + 2.0 * p2 * y;
        Matrix2::new(
            radial + 2.0 * x * x * dr + 2.0 * p1 * y + 6.0 * p2 * x,
            off,
            off,
            radial + 2.0 * y * y * dr + 6.0 * p1 * y + 2.0 * p2 * x,
        )
    }

    /// Invert [`Camera::distort`]: the normalised undistorted coordinates `x` with
    /// `distort(x) = xd`, on the lens's side of the distortion fold.
    ///
    /// Newton's method with step halving (see the module docs); the result re-distorts to
    /// within `UNDISTORT_TOLERANCE · (1 + |xd|)`.
    ///
    /// # Errors
    ///
    /// - [`CameraError::NonFinite`] for a NaN or infinite `xd`.
    /// - [`CameraError::UndistortNotConverged`] when the residual stays above the tolerance
    ///   (coordinates the lens cannot produce, such as far outside the image under strong
    ///   barrel distortion, or non-finite distortion coefficients).
    /// - [`CameraError::BeyondDistortionFold`] when the only solution found lies past the fold.
    pub fn undistort(&self, xd: &Vector2<f64>) -> Result<Vector2<f64>, CameraError> {
        if !is_finite2(xd) {
            return Err(CameraError::NonFinite { x: xd.x, y: xd.y });
        }
        let tolerance = UNDISTORT_TOLERANCE * (1.0 + xd.norm());
        let mut x = *xd;
        let mut residual = self.distort(&x) - xd;
        let mut residual_norm = residual.norm();
        let mut iterations = 0;
        while residual_norm > 0.0 && iterations < UNDISTORT_MAX_ITERATIONS {
            iterations += 1;
            let step = self.undistort_step(&x, &residual);
            // At the rounding floor a full step no longer helps: stop without backtracking.
            let halvings = if residual_norm <= tolerance {
                1
            } else {
                MAX_STEP_HALVINGS
            };
            let mut alpha = 1.0;
            let mut improved = false;
            for _ in 0..halvings {
                let candidate = x + step * alpha;
                let candidate_residual = self.distort(&candidate) - xd;
                let candidate_norm = candidate_residual.norm();
                if candidate_norm < residual_norm {
                    x = candidate;
                    residual = candidate_residual;
                    residual_norm = candidate_norm;
                    improved = true;
                    break;
                }
                alpha *= 0.5;
            }
            if !improved {
                break;
            }
        }
        // Written this way round so that a NaN residual counts as not converged.
        let converged = residual_norm <= tolerance;
        if !converged {
            return Err(CameraError::UndistortNotConverged {
                x_d: xd.x,
                y_d: xd.y,
                residual: residual_norm,
                iterations,
            });
        }
        // On the lens's side of the fold the map is locally orientation-preserving and does
        // not turn the ray through the centre (radial > 0); past it, either can fail.
        let jacobian_det = self.distort_jacobian(&x).determinant();
        let radial = self.radial(&x);
        if !(jacobian_det > 0.0 && radial > 0.0) {
            return Err(CameraError::BeyondDistortionFold {
                x_d: xd.x,
                y_d: xd.y,
                jacobian_det,
                radial,
            });
        }
        Ok(x)
    }

    /// The radial factor `1 + k1 r² + k2 r⁴ + k3 r⁶` at normalised coordinates `xn`.
    fn radial(&self, xn: &Vector2<f64>) -> f64 {
        let Distortion { k1, k2, k3, .. } = self.dist;
        let r2 = xn.norm_squared();
        1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    }

    /// One undistortion step from `x` with `residual = distort(x) - xd`: Newton where the
    /// Jacobian is invertible, else OpenCV's fixed-point update.
    fn undistort_step(&self, x: &Vector2<f64>, residual: &Vector2<f64>) -> Vector2<f64> {
        let newton = self
            .distort_jacobian(x)
            .try_inverse()
            .map(|j_inv| -(j_inv * residual))
            .filter(is_finite2);
        newton.unwrap_or_else(|| {
            // distort(x) = radial x + tangential, so xd = distort(x) - residual and the
            // fixed-point update (xd - tangential) / radial is x - residual / radial.
            -residual / self.radial(x)
        })
    }

    /// Pixel to normalised (still distorted) coordinates: `((u - cx)/fx, (v - cy)/fy)`.
    pub fn pixel_to_normalized(&self, pixel: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new((pixel.x - self.cx) / self.fx, (pixel.y - self.cy) / self.fy)
    }

    /// Normalised (distorted) coordinates to a pixel: `(fx x_d + cx, fy y_d + cy)`.
    pub fn normalized_to_pixel(&self, xd: &Vector2<f64>) -> Vector2<f64> {
        Vector2::new(self.fx * xd.x + self.cx, self.fy * xd.y + self.cy)
    }

    /// The ray through a pixel, scaled to `z = 1`: `(x, y, 1)` with `(x, y)` the undistorted
    /// normalised coordinates, so that `project(ray * depth) == pixel` for any `depth > 0`.
    ///
    /// # Errors
    ///
    /// [`CameraError::NonFinite`] for a non-finite pixel (or intrinsics that make it so), and
    /// the errors of [`Camera::undistort`].
    pub fn unproject(&self, pixel: &Vector2<f64>) -> Result<Vector3<f64>, CameraError> {
        if !is_finite2(pixel) {
            return Err(CameraError::NonFinite {
                x: pixel.x,
                y: pixel.y,
            });
        }
        let xn = self.undistort(&self.pixel_to_normalized(pixel))?;
        Ok(Vector3::new(xn.x, xn.y, 1.0))
    }

    /// Project a point in the camera frame to a (distorted) pixel; `None` behind the camera
    /// (`z <= f64::EPSILON`) or when the point or the resulting pixel is not finite.
    pub fn project(&self, p_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        let xn = Self::normalize_point(p_in_cam)?;
        Some(self.normalized_to_pixel(&self.distort(&xn))).filter(is_finite2)
    }

    /// `(X/Z, Y/Z)`, or `None` behind the camera or for non-finite input.
    fn normalize_point(p_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        let finite = p_in_cam.iter().all(|c| c.is_finite());
        if !finite || p_in_cam.z <= f64::EPSILON {
            return None;
        }
        Some(Vector2::new(
            p_in_cam.x / p_in_cam.z,
            p_in_cam.y / p_in_cam.z,
        ))
    }

    /// [`Camera::project`] together with `∂ pixel / ∂ p_in_cam` (2x3); `None` where `project`
    /// is.
    pub fn project_with_jacobian(
        &self,
        p_in_cam: &Vector3<f64>,
    ) -> Option<(Vector2<f64>, Matrix2x3<f64>)> {
        let xn = Self::normalize_point(p_in_cam)?;
        let pixel = self.normalized_to_pixel(&self.distort(&xn));
        let inv_z = 1.0 / p_in_cam.z;
        let d_xn_d_p = Matrix2x3::new(inv_z, 0.0, -xn.x * inv_z, 0.0, inv_z, -xn.y * inv_z);
        let d_pixel_d_xn = Matrix2::new(self.fx, 0.0, 0.0, self.fy) * self.distort_jacobian(&xn);
        let jacobian = d_pixel_d_xn * d_xn_d_p;
        (is_finite2(&pixel) && jacobian.iter().all(|v| v.is_finite())).then_some((pixel, jacobian))
    }

    /// `∂ pixel / ∂ (fx, fy, cx, cy, k1, k2, p1, p2, k3)` at `p_in_cam` (columns in
    /// [`INTRINSIC_PARAMETERS`] order), for calibration; `None` where [`Camera::project`] is.
    pub fn intrinsics_jacobian(&self, p_in_cam: &Vector3<f64>) -> Option<SMatrix<f64, 2, 9>> {
        let xn = Self::normalize_point(p_in_cam)?;
        let xd = self.distort(&xn);
        let (x, y) = (xn.x, xn.y);
        let r2 = x * x + y * y;
        let (r4, r6) = (r2 * r2, r2 * r2 * r2);
        let (fx, fy) = (self.fx, self.fy);
        #[rustfmt::skip]
        let jacobian = SMatrix::<f64, 2, 9>::from_row_slice(&[
            // fx   fy    cx   cy   k1           k2           p1                       p2                       k3
            xd.x, 0.0,  1.0, 0.0, fx * x * r2, fx * x * r4, fx * 2.0 * x * y,        fx * (r2 + 2.0 * x * x), fx * x * r6,
            0.0,  xd.y, 0.0, 1.0, fy * y * r2, fy * y * r4, fy * (r2 + 2.0 * y * y), fy * 2.0 * x * y,        fy * y * r6,
        ]);
        jacobian.iter().all(|v| v.is_finite()).then_some(jacobian)
    }

    /// The intrinsic matrix `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]` (no distortion).
    pub fn intrinsic_matrix(&self) -> Matrix3<f64> {
        Matrix3::new(self.fx, 0.0, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0)
    }

    /// Whether a pixel lies on the image: `-0.5 <= u < width - 0.5` and likewise for `v`
    /// (pixel centres at integer coordinates). `false` for non-finite pixels.
    pub fn contains(&self, pixel: &Vector2<f64>) -> bool {
        let inside = |c: f64, size: u32| c >= -0.5 && c < f64::from(size) - 0.5;
        inside(pixel.x, self.width) && inside(pixel.y, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn camera(name: &str, dist: [f64; 5]) -> Camera {
        Camera {
            name: name.into(),
            width: 752,
            height: 480,
            fx: 458.654,
            fy: 457.296,
            cx: 367.215,
            cy: 248.375,
            dist: Distortion::from(dist),
        }
    }

    /// EuRoC MAV cam0 (`cam0/sensor.yaml`).
    fn euroc_cam0() -> Camera {
        camera(
            "euroc_cam0",
            [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0],
        )
    }

    /// Realistic distortion sets: none, EuRoC, strong barrel, strong pincushion, wide
    /// tangential, and a 1280x1024 camera with a large focal length.
    fn test_cameras() -> Vec<Camera> {
        let mut wide = camera("hd_k3", [-0.12, 0.03, -8e-4, 1.2e-3, -0.004]);
        wide.width = 1280;
        wide.height = 1024;
        wide.fx = 1050.0;
        wide.fy = 1049.0;
        wide.cx = 641.3;
        wide.cy = 509.8;
        vec![
            camera("none", [0.0; 5]),
            euroc_cam0(),
            camera("barrel", [-0.3, 0.1, 1e-3, -1e-3, 0.01]),
            camera("pincushion", [0.3, 0.1, -1e-3, 1e-3, 0.005]),
            camera("tangential", [0.05, -0.02, 2e-3, -2e-3, 0.0]),
            wide,
        ]
    }

    /// Pixels every `step` px plus the four image edges (`-0.5` and `size - 0.5`).
    fn image_grid(cam: &Camera, step: usize) -> Vec<Vector2<f64>> {
        let axis = |size: u32| {
            let mut v: Vec<f64> = (0..size).step_by(step).map(f64::from).collect();
            v.extend([-0.5, f64::from(size) - 1.0, f64::from(size) - 0.5]);
            v
        };
        let (us, vs) = (axis(cam.width), axis(cam.height));
        us.iter()
            .flat_map(|&u| vs.iter().map(move |&v| Vector2::new(u, v)))
            .collect()
    }

    /// `max |a - n| / max |n|`: the error of an analytic Jacobian relative to its size.
    fn max_relative_error<const R: usize, const C: usize>(
        analytic: &SMatrix<f64, R, C>,
        numeric: &SMatrix<f64, R, C>,
    ) -> f64 {
        (analytic - numeric).amax() / numeric.amax().max(1e-300)
    }

    const JACOBIAN_TOL: f64 = 1e-7;

    #[test]
    fn project_matches_opencv_project_points_for_euroc_cam0() {
        // By hand (module-doc formula, 40-digit arithmetic), p = (0.3, -0.2, 2):
        // x = 0.15, y = -0.1, r² = 0.0325, radial = 1 - 0.28340811 r² + 0.07395907 r⁴
        // = 0.9908673556926875, x_d = 0.148625661104036625, y_d = -0.09907710065561075,
        // u = 458.654 x_d + 367.215 = 435.382753968010814, v = 457.296 y_d + 248.375
        // = 203.067438178591826.
        let pixel = euroc_cam0().project(&Vector3::new(0.3, -0.2, 2.0)).unwrap();
        assert!(
            (pixel - Vector2::new(435.382_753_968_010_8, 203.067_438_178_591_83)).norm() < 1e-10
        );
    }

    #[test]
    fn project_matches_hand_computation_with_every_coefficient() {
        // x = -0.4, y = 0.3, r² = 0.25, radial = 1 + 0.1 r² - 0.05 r⁴ + 0.01 r⁶ = 1.02203125,
        // x_d = x radial + 2 p1 x y + p2 (r² + 2x²) = -0.4098625,
        // y_d = y radial + p1 (r² + 2y²) + 2 p2 x y = 0.307709375.
        let cam = Camera {
            fx: 500.0,
            fy: 510.0,
            cx: 320.0,
            cy: 240.0,
            ..camera("all", [0.1, -0.05, 0.002, -0.001, 0.01])
        };
        let xd = cam.distort(&Vector2::new(-0.4, 0.3));
        assert!((xd - Vector2::new(-0.4098625, 0.307709375)).norm() < 1e-15);
        let pixel = cam.project(&Vector3::new(-0.4, 0.3, 1.0)).unwrap();
        assert!((pixel - Vector2::new(115.06875, 396.93178125)).norm() < 1e-12);
    }

    #[test]
    fn zero_distortion_is_the_pinhole() {
        let cam = camera("none", [0.0; 5]);
        let p = Vector3::new(0.4, -0.3, 2.0);
        let k_p = cam.intrinsic_matrix() * p;
        let pixel = cam.project(&p).unwrap();
        assert!((pixel - Vector2::new(k_p.x / k_p.z, k_p.y / k_p.z)).norm() < 1e-12);
        assert_eq!(
            cam.distort_jacobian(&Vector2::new(0.3, 0.2)),
            Matrix2::identity()
        );
    }

    #[test]
    fn intrinsic_matrix_holds_focal_lengths_and_principal_point() {
        let k = euroc_cam0().intrinsic_matrix();
        assert_eq!(
            k,
            Matrix3::new(458.654, 0.0, 367.215, 0.0, 457.296, 248.375, 0.0, 0.0, 1.0)
        );
    }

    #[test]
    fn project_rejects_points_behind_the_camera_and_non_finite_points() {
        let cam = euroc_cam0();
        for p in [
            Vector3::new(0.1, 0.2, 0.0),
            Vector3::new(0.1, 0.2, -1.0),
            Vector3::new(f64::NAN, 0.2, 1.0),
            Vector3::new(0.1, 0.2, f64::NAN),
            Vector3::new(0.1, f64::INFINITY, 1.0),
            Vector3::new(0.1, 0.2, f64::INFINITY),
        ] {
            assert_eq!(cam.project(&p), None, "{p:?}");
            assert!(cam.project_with_jacobian(&p).is_none(), "{p:?}");
            assert!(cam.intrinsics_jacobian(&p).is_none(), "{p:?}");
        }
        let mut bad = euroc_cam0();
        bad.fx = f64::NAN;
        assert_eq!(bad.project(&Vector3::new(0.1, 0.2, 1.0)), None);
    }

    #[test]
    fn unproject_then_project_round_trips_over_the_whole_image() {
        for cam in test_cameras() {
            let mut worst_px = 0.0_f64;
            for pixel in image_grid(&cam, 4) {
                let ray = cam
                    .unproject(&pixel)
                    .unwrap_or_else(|e| panic!("{}: {pixel:?}: {e}", cam.name));
                assert_eq!(ray.z, 1.0);
                for depth in [0.5, 3.0] {
                    let back = cam.project(&(ray * depth)).unwrap();
                    worst_px = worst_px.max((back - pixel).norm());
                }
            }
            assert!(
                worst_px < 1e-9,
                "{}: worst round trip {worst_px:e} px",
                cam.name
            );
        }
    }

    #[test]
    fn project_then_unproject_recovers_the_ray() {
        for cam in test_cameras() {
            for pixel in image_grid(&cam, 37) {
                // A point whose pixel is on the image, found through the inverse model.
                let p_in_cam = cam.unproject(&pixel).unwrap() * 2.5;
                let ray = cam.unproject(&cam.project(&p_in_cam).unwrap()).unwrap();
                let err = (ray * p_in_cam.z - p_in_cam).norm();
                assert!(err < 1e-12, "{}: {pixel:?}: {err:e}", cam.name);
            }
        }
    }

    #[test]
    fn undistort_inverts_distort_on_a_normalised_grid() {
        for cam in test_cameras() {
            for i in -10..=10 {
                for j in -10..=10 {
                    let xn = Vector2::new(f64::from(i) * 0.08, f64::from(j) * 0.06);
                    let back = cam.undistort(&cam.distort(&xn)).unwrap();
                    assert!(
                        (back - xn).norm() < 1e-12,
                        "{}: {xn:?} -> {back:?}",
                        cam.name
                    );
                }
            }
        }
    }

    #[test]
    fn undistort_refuses_coordinates_past_the_barrel_fold() {
        // r_d = r (1 - 0.3 r²) peaks at r = 1/√0.9 ≈ 1.054 with r_d ≈ 0.703.
        let cam = camera("fold", [-0.3, 0.0, 0.0, 0.0, 0.0]);
        let err = cam.undistort(&Vector2::new(0.9, 0.0)).unwrap_err();
        assert!(
            matches!(
                err,
                CameraError::UndistortNotConverged { .. }
                    | CameraError::BeyondDistortionFold { .. }
            ),
            "{err}"
        );
        // A coordinate reached both inside and past the fold resolves to the inside ray.
        let outside = Vector2::new(1.5, 0.0);
        let xd = cam.distort(&outside);
        let x = cam.undistort(&xd).unwrap();
        assert!(x.norm() < 1.054, "{x:?}");
        assert!((cam.distort(&x) - xd).norm() < 1e-13);
    }

    #[test]
    fn non_finite_coordinates_are_errors_not_panics() {
        let cam = euroc_cam0();
        for bad in [
            Vector2::new(f64::NAN, 1.0),
            Vector2::new(1.0, f64::INFINITY),
            Vector2::new(f64::NEG_INFINITY, f64::NAN),
        ] {
            assert!(matches!(
                cam.undistort(&bad),
                Err(CameraError::NonFinite { .. })
            ));
            assert!(matches!(
                cam.unproject(&bad),
                Err(CameraError::NonFinite { .. })
            ));
            assert!(!cam.contains(&bad));
        }
        let mut broken = euroc_cam0();
        broken.dist.k1 = f64::NAN;
        assert!(broken.unproject(&Vector2::new(10.0, 10.0)).is_err());
        broken = euroc_cam0();
        broken.fx = 0.0;
        assert!(broken.unproject(&Vector2::new(10.0, 10.0)).is_err());
    }

    #[test]
    fn undistort_error_names_the_coordinate() {
        let cam = camera("fold", [-0.3, 0.0, 0.0, 0.0, 0.0]);
        let message = cam
            .undistort(&Vector2::new(2.0, 0.5))
            .unwrap_err()
            .to_string();
        assert!(message.contains("(2, 0.5)"), "{message}");
    }

    #[test]
    fn distort_jacobian_matches_central_differences() {
        let h = 1e-6;
        for cam in test_cameras() {
            for xn in [
                Vector2::new(0.0, 0.0),
                Vector2::new(0.3, -0.2),
                Vector2::new(-0.7, 0.5),
                Vector2::new(0.05, 0.6),
            ] {
                let mut numeric = Matrix2::zeros();
                for i in 0..2 {
                    let mut d = Vector2::zeros();
                    d[i] = h;
                    numeric.set_column(
                        i,
                        &((cam.distort(&(xn + d)) - cam.distort(&(xn - d))) / (2.0 * h)),
                    );
                }
                let err = max_relative_error(&cam.distort_jacobian(&xn), &numeric);
                assert!(err < JACOBIAN_TOL, "{} at {xn:?}: {err:e}", cam.name);
            }
        }
    }

    #[test]
    fn project_jacobian_matches_central_differences() {
        for cam in test_cameras() {
            for p in [
                Vector3::new(0.0, 0.0, 1.0),
                Vector3::new(0.6, -0.4, 2.0),
                Vector3::new(-1.4, 0.9, 2.2),
                Vector3::new(0.1, 0.3, 0.4),
            ] {
                let (pixel, analytic) = cam.project_with_jacobian(&p).unwrap();
                assert_eq!(Some(pixel), cam.project(&p));
                let h = 1e-6 * p.norm();
                let mut numeric = Matrix2x3::zeros();
                for i in 0..3 {
                    let mut d = Vector3::zeros();
                    d[i] = h;
                    let diff = cam.project(&(p + d)).unwrap() - cam.project(&(p - d)).unwrap();
                    numeric.set_column(i, &(diff / (2.0 * h)));
                }
                let err = max_relative_error(&analytic, &numeric);
                assert!(err < JACOBIAN_TOL, "{} at {p:?}: {err:e}", cam.name);
            }
        }
    }

    /// The camera with intrinsic parameter `i` (in [`INTRINSIC_PARAMETERS`] order) moved by `d`.
    fn nudged(cam: &Camera, i: usize, d: f64) -> Camera {
        let mut c = cam.clone();
        let slot = match i {
            0 => &mut c.fx,
            1 => &mut c.fy,
            2 => &mut c.cx,
            3 => &mut c.cy,
            4 => &mut c.dist.k1,
            5 => &mut c.dist.k2,
            6 => &mut c.dist.p1,
            7 => &mut c.dist.p2,
            _ => &mut c.dist.k3,
        };
        *slot += d;
        c
    }

    #[test]
    fn intrinsics_jacobian_matches_central_differences() {
        for cam in test_cameras() {
            for p in [Vector3::new(0.6, -0.4, 2.0), Vector3::new(-1.4, 0.9, 2.2)] {
                let analytic = cam.intrinsics_jacobian(&p).unwrap();
                let mut numeric = SMatrix::<f64, 2, 9>::zeros();
                // The pixel is linear in each parameter on its own, so a large step only
                // shrinks the rounding error.
                let h = 1e-3;
                for i in 0..9 {
                    let plus = nudged(&cam, i, h).project(&p).unwrap();
                    let minus = nudged(&cam, i, -h).project(&p).unwrap();
                    numeric.set_column(i, &((plus - minus) / (2.0 * h)));
                }
                // Column by column: the focal-length columns are small next to k1's.
                for (i, name) in INTRINSIC_PARAMETERS.iter().enumerate() {
                    let a = analytic.column(i).into_owned();
                    let n = numeric.column(i).into_owned();
                    let err = (a - n).amax() / n.amax().max(1.0);
                    assert!(
                        err < JACOBIAN_TOL,
                        "{} at {p:?}, d/d{name}: {err:e}",
                        cam.name
                    );
                }
            }
        }
    }

    #[test]
    fn pixel_and_normalized_helpers_are_inverse() {
        let cam = euroc_cam0();
        let pixel = Vector2::new(12.25, 470.5);
        let back = cam.normalized_to_pixel(&cam.pixel_to_normalized(&pixel));
        assert!((back - pixel).norm() < 1e-12);
        assert_eq!(
            cam.pixel_to_normalized(&Vector2::new(cam.cx, cam.cy)),
            Vector2::zeros()
        );
    }

    #[test]
    fn contains_follows_the_pixel_centre_convention() {
        let cam = euroc_cam0();
        assert!(cam.contains(&Vector2::new(-0.5, -0.5)));
        assert!(cam.contains(&Vector2::new(751.49, 479.49)));
        assert!(!cam.contains(&Vector2::new(751.5, 10.0)));
        assert!(!cam.contains(&Vector2::new(10.0, 479.5)));
        assert!(!cam.contains(&Vector2::new(-0.51, 10.0)));
    }
}
