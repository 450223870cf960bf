//! SO(3): the rotation group (placeholder, filled in by the geometry work).

use nalgebra::{Matrix3, Vector3};

/// The skew-symmetric matrix `[v]x` with `[v]x w = v x w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
