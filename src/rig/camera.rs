//! Pinhole camera with Brown-Conrady distortion (OpenCV's `k1 k2 p1 p2 k3` model).
//!
//! A point `p_in_cam = (X, Y, Z)` (x right, y down, z forward) projects to normalised
//! coordinates `(x, y) = (X/Z, Y/Z)`, is distorted with
//! `r² = x² + y²`, `radial = 1 + k1 r² + k2 r⁴ + k3 r⁶`,
//! `x_d = x radial + 2 p1 x y + p2 (r² + 2x²)`, `y_d = y radial + p1 (r² + 2y²) + 2 p2 x y`,
//! and lands on the pixel `(fx x_d + cx, fy y_d + cy)`; pixel centres are at integer
//! coordinates (OpenCV's `projectPoints`).

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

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

    /// Project a point in the camera frame to a (distorted) pixel; `None` behind the camera.
    pub fn project(&self, p_in_cam: &Vector3<f64>) -> Option<Vector2<f64>> {
        if p_in_cam.z <= f64::EPSILON {
            return None;
        }
        let xd = self.distort(&Vector2::new(
            p_in_cam.x / p_in_cam.z,
            p_in_cam.y / p_in_cam.z,
        ));
        Some(Vector2::new(
            self.fx * xd.x + self.cx,
            self.fy * xd.y + self.cy,
        ))
    }
}
