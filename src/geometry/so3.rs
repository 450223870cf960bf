//! SO(3), the rotation group: hat/vee, the exponential and logarithm maps, and their Jacobians.
//!
//! # Conventions
//!
//! - A rotation vector `phi = theta * axis` (radians) is the tangent-space coordinate of a
//!   rotation; `Exp(phi)` rotates by `theta = |phi|` about `axis`, right-handed.
//! - Rotations are Hamilton unit quaternions (`nalgebra::UnitQuaternion`, `q = w + xi + yj + zk`,
//!   `ij = k`), acting as `R(q) p = q p q*`. A [`Rotation3`](nalgebra::Rotation3) converts with
//!   `UnitQuaternion::from_rotation_matrix` (Shepperd's method, robust near pi).
//! - Perturbations are named by the side they act on: `Exp(phi + dphi) ≈ Exp(phi) Exp(Jr(phi)
//!   dphi)` (right, body frame) and `Exp(phi + dphi) ≈ Exp(Jl(phi) dphi) Exp(phi)` (left, world
//!   frame).
//!
//! # The maps (Barfoot, *State Estimation for Robotics*, 2nd ed., §7.1; Solà, Deray and
//! Atchuthan, *A micro Lie theory for state estimation in robotics*, arXiv:1812.01537, eqs.
//! 143–146)
//!
//! With `theta = |phi|` and `[phi]x = hat(phi)`:
//!
//! - `Exp(phi)` is the quaternion `(cos(theta/2), sin(theta/2)/theta * phi)`.
//! - `Log(q)`, with `q = (w, v)` flipped to `w >= 0`, is `2 atan2(|v|, w) / |v| * v`, so
//!   `theta` lies in `[0, pi]`. The half-angle `atan2` form is well conditioned everywhere,
//!   including near `theta = pi`, where the matrix form `acos((tr R - 1) / 2)` loses half its
//!   digits. At exactly `pi` the sign of the axis follows the quaternion's vector part.
//! - `Jl(phi) = I + a [phi]x + b [phi]x²`, `Jr(phi) = Jl(-phi) = I - a [phi]x + b [phi]x²`, with
//!   `a = (1 - cos theta) / theta² = ½ (sin(theta/2) / (theta/2))²` and
//!   `b = (theta - sin theta) / theta³`.
//! - `Jl⁻¹(phi) = I - ½ [phi]x + c [phi]x²`, `Jr⁻¹(phi) = Jl⁻¹(-phi) = I + ½ [phi]x + c
//!   [phi]x²`, with `c = (1 - (theta/2) cot(theta/2)) / theta²`.
//!
//! Below `theta = 1e-2` the coefficients use their Taylor series (written out next to each), so
//! `theta = 0` is exact and nothing divides by zero; the truncation error there is below 1e-16.
//!
//! # Limits
//!
//! The inverse Jacobians are singular at `theta = 2 pi k` (k ≥ 1) and are meant for rotation
//! vectors that come out of [`log`] (`theta <= pi`). Non-finite input never panics; it gives
//! non-finite output.

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};

/// Below this angle (radians) the series expansions replace the closed forms.
const SMALL_ANGLE: f64 = 1e-2;

/// The skew-symmetric matrix `[v]x` with `[v]x w = v x w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// The inverse of [`hat`]: the vector of the skew-symmetric part of `m`.
///
/// For a skew-symmetric `m` this is exact (`vee(hat(v)) == v`); for any other matrix it is
/// `vee((m - mᵀ) / 2)`.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(
        0.5 * (m[(2, 1)] - m[(1, 2)]),
        0.5 * (m[(0, 2)] - m[(2, 0)]),
        0.5 * (m[(1, 0)] - m[(0, 1)]),
    )
}

/// The exponential map: the rotation by `|phi|` radians about `phi / |phi|`.
///
/// Any angle is accepted (`Exp` is 2π-periodic along an axis).
///
/// ```
/// use nalgebra::Vector3;
/// use reefmap::geometry::so3;
///
/// let world_from_cam = so3::exp(&Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
/// let p_in_world = world_from_cam * Vector3::x();
/// assert!((p_in_world - Vector3::y()).norm() < 1e-15);
/// ```
pub fn exp(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let (w, s) = if theta < SMALL_ANGLE {
        // cos(θ/2) = 1 - θ²/8 + θ⁴/384; sin(θ/2)/θ = 1/2 - θ²/48 + θ⁴/3840.
        (
            1.0 - theta2 / 8.0 + theta2 * theta2 / 384.0,
            0.5 - theta2 / 48.0 + theta2 * theta2 / 3840.0,
        )
    } else {
        let half = 0.5 * theta;
        (half.cos(), half.sin() / theta)
    };
    UnitQuaternion::new_unchecked(Quaternion::new(w, s * phi.x, s * phi.y, s * phi.z))
}

/// The logarithm map: the rotation vector `phi` with `|phi|` in `[0, pi]` and `exp(phi) == q`.
///
/// The quaternion need not be exactly unit (the result only depends on its direction); `q` and
/// `-q` give the same answer.
///
/// ```
/// use nalgebra::{UnitQuaternion, Vector3};
/// use reefmap::geometry::so3;
///
/// let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 3.0);
/// assert!((so3::log(&q) - Vector3::new(3.0, 0.0, 0.0)).norm() < 1e-14);
/// ```
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = q.quaternion();
    // q and -q are the same rotation; take the one with w >= 0 so that θ = 2 atan2(|v|, w) ≤ π.
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n2 = v.norm_squared();
    let n = n2.sqrt();
    let scale = if n < SMALL_ANGLE * w {
        // θ/n = 2 atan(r)/n with r = n/w < 1e-2:
        // (2/w)(1 - r²/3 + r⁴/5 - r⁶/7 + r⁸/9); the next term, r¹⁰/11, is below 1e-20.
        let r2 = n2 / (w * w);
        2.0 / w * (1.0 + r2 * (-1.0 / 3.0 + r2 * (1.0 / 5.0 + r2 * (-1.0 / 7.0 + r2 / 9.0))))
    } else {
        2.0 * n.atan2(w) / n
    };
    v * scale
}

/// `a = (1 - cos θ)/θ²` and `b = (θ - sin θ)/θ³`, the coefficients of [`left_jacobian`].
fn jacobian_coefficients(theta2: f64) -> (f64, f64) {
    let theta = theta2.sqrt();
    if theta < SMALL_ANGLE {
        // a = 1/2 - θ²/24 + θ⁴/720; b = 1/6 - θ²/120 + θ⁴/5040.
        (
            0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
            1.0 / 6.0 - theta2 / 120.0 + theta2 * theta2 / 5040.0,
        )
    } else {
        let half = 0.5 * theta;
        let sinc_half = half.sin() / half;
        (
            0.5 * sinc_half * sinc_half,
            (theta - theta.sin()) / (theta2 * theta),
        )
    }
}

/// `c = (1 - (θ/2) cot(θ/2))/θ²`, the coefficient of [`left_jacobian_inv`].
fn inverse_jacobian_coefficient(theta2: f64) -> f64 {
    let theta = theta2.sqrt();
    if theta < SMALL_ANGLE {
        // c = 1/12 + θ²/720 + θ⁴/30240.
        1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
    } else {
        let half = 0.5 * theta;
        (1.0 - half * half.cos() / half.sin()) / theta2
    }
}

/// The left Jacobian `Jl(phi)`: `Exp(phi + dphi) ≈ Exp(Jl(phi) dphi) Exp(phi)`.
///
/// It also maps an SE(3) tangent's `rho` to the translation: `t = Jl(phi) rho`.
pub fn left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let (a, b) = jacobian_coefficients(phi.norm_squared());
    let k = hat(phi);
    Matrix3::identity() + k * a + k * k * b
}

/// The right Jacobian `Jr(phi) = Jl(-phi)`: `Exp(phi + dphi) ≈ Exp(phi) Exp(Jr(phi) dphi)`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian(&-phi)
}

/// The inverse of [`left_jacobian`]; valid for `|phi| < 2 pi` (singular at `2 pi`).
pub fn left_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    let c = inverse_jacobian_coefficient(phi.norm_squared());
    let k = hat(phi);
    Matrix3::identity() - k * 0.5 + k * k * c
}

/// The inverse of [`right_jacobian`]: `Log(Exp(phi) Exp(dphi)) ≈ phi + Jr⁻¹(phi) dphi`.
///
/// Valid for `|phi| < 2 pi` (singular at `2 pi`), which every output of [`log`] satisfies.
pub fn right_jacobian_inv(phi: &Vector3<f64>) -> Matrix3<f64> {
    left_jacobian_inv(&-phi)
}

/// The angle in `[0, pi]` radians of the rotation that takes `a` to `b` (of `a⁻¹ b`).
///
/// Uses the half-angle `atan2`, so it is accurate for tiny and for near-`pi` angles alike
/// (`acos` of the trace is not).
///
/// ```
/// use nalgebra::{UnitQuaternion, Vector3};
/// use reefmap::geometry::so3::rotation_angle_between;
///
/// let a = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.25);
/// let b = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.0);
/// assert!((rotation_angle_between(&a, &b) - 0.75).abs() < 1e-15);
/// ```
pub fn rotation_angle_between(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    let d = a.quaternion().conjugate() * b.quaternion();
    2.0 * d.imag().norm().atan2(d.w.abs())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{FRAC_PI_2, PI};

    /// Rotation vectors spanning tiny, small-angle-branch boundary, moderate and near-pi angles.
    fn sample_vectors() -> Vec<Vector3<f64>> {
        let dirs = [
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 0.0, 1.0),
            Vector3::new(0.3, -0.5, 0.8).normalize(),
            Vector3::new(-0.7, 0.2, 0.1).normalize(),
        ];
        let angles = [
            0.0,
            1e-9,
            1e-5,
            0.9 * SMALL_ANGLE,
            1.1 * SMALL_ANGLE,
            0.3,
            1.0,
            2.5,
            PI - 1e-3,
            PI - 1e-7,
        ];
        dirs.iter()
            .flat_map(|d| angles.iter().map(move |&a| d * a))
            .collect()
    }

    fn max_abs(m: &Matrix3<f64>) -> f64 {
        m.iter().fold(0.0_f64, |acc, x| acc.max(x.abs()))
    }

    #[test]
    fn hat_is_cross_product_and_vee_inverts_it() {
        let v = Vector3::new(0.3, -1.2, 2.5);
        let w = Vector3::new(-0.7, 0.4, 1.1);
        assert!((hat(&v) * w - v.cross(&w)).norm() < 1e-15);
        assert_eq!(vee(&hat(&v)), v);
        assert_eq!(hat(&v).transpose(), -hat(&v));
    }

    #[test]
    fn exp_of_quarter_turn_about_z_maps_x_to_y() {
        let q = exp(&Vector3::new(0.0, 0.0, FRAC_PI_2));
        assert!((q * Vector3::x() - Vector3::y()).norm() < 1e-15);
        assert!((q * Vector3::y() + Vector3::x()).norm() < 1e-15);
        assert!((q * Vector3::z() - Vector3::z()).norm() < 1e-15);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let expected = Quaternion::new(h, 0.0, 0.0, h);
        assert!((q.quaternion() - expected).norm() < 1e-15);
    }

    #[test]
    fn exp_of_half_turn_about_x_flips_y_and_z() {
        let q = exp(&Vector3::new(PI, 0.0, 0.0));
        assert!((q * Vector3::y() + Vector3::y()).norm() < 1e-15);
        assert!((q * Vector3::z() + Vector3::z()).norm() < 1e-15);
    }

    #[test]
    fn exp_matches_rodrigues_matrix() {
        for phi in sample_vectors() {
            let theta = phi.norm();
            let k = hat(&phi);
            let rodrigues = if theta == 0.0 {
                Matrix3::identity()
            } else {
                Matrix3::identity()
                    + k * (theta.sin() / theta)
                    + k * k * ((1.0 - theta.cos()) / (theta * theta))
            };
            let r = exp(&phi).to_rotation_matrix().into_inner();
            assert!(max_abs(&(r - rodrigues)) < 1e-15, "phi {phi:?}");
        }
    }

    #[test]
    fn exp_matches_nalgebra_scaled_axis() {
        for phi in sample_vectors() {
            let ours = exp(&phi);
            let theirs = UnitQuaternion::from_scaled_axis(phi);
            assert!(
                rotation_angle_between(&ours, &theirs) < 1e-15,
                "phi {phi:?}"
            );
        }
    }

    #[test]
    fn log_inverts_exp_including_near_pi() {
        for phi in sample_vectors() {
            let back = log(&exp(&phi));
            assert!(
                (back - phi).norm() <= 1e-15 * phi.norm().max(1.0) * 4.0,
                "phi {phi:?} back {back:?}"
            );
        }
    }

    #[test]
    fn log_of_rotation_matrix_near_pi_is_accurate() {
        let axis = Vector3::new(0.2, 0.9, -0.4).normalize();
        for eps in [1e-4, 1e-8, 1e-12] {
            let phi = axis * (PI - eps);
            let r = exp(&phi).to_rotation_matrix();
            let back = log(&UnitQuaternion::from_rotation_matrix(&r));
            assert!(
                (back - phi).norm() < 1e-14,
                "eps {eps}: {back:?} vs {phi:?}"
            );
        }
    }

    #[test]
    fn log_of_exact_half_turn_has_angle_pi() {
        let q = UnitQuaternion::new_unchecked(Quaternion::new(0.0, 0.0, 1.0, 0.0));
        let phi = log(&q);
        assert!((phi.norm() - PI).abs() < 1e-15);
        assert!((phi.normalize() - Vector3::y()).norm() < 1e-15);
        // -q is the same rotation and must give a half turn about the same (or opposite) axis.
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        assert!((log(&neg).norm() - PI).abs() < 1e-15);
    }

    #[test]
    fn log_picks_the_short_way_round() {
        let q = exp(&Vector3::new(0.0, 0.0, 1.5 * PI));
        let phi = log(&q);
        assert!((phi - Vector3::new(0.0, 0.0, -0.5 * PI)).norm() < 1e-14);
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        assert!((log(&neg) - phi).norm() < 1e-15);
    }

    #[test]
    fn log_ignores_quaternion_scale() {
        let q = exp(&Vector3::new(0.3, -0.2, 0.9));
        let scaled = UnitQuaternion::new_unchecked(q.into_inner() * (1.0 + 1e-9));
        assert!((log(&scaled) - log(&q)).norm() < 1e-15);
    }

    #[test]
    fn non_finite_input_gives_non_finite_output() {
        let nan = Vector3::new(f64::NAN, 0.0, 0.0);
        assert!(exp(&nan).quaternion().w.is_nan());
        assert!(log(&exp(&nan)).iter().any(|x| x.is_nan()));
        assert!(left_jacobian(&nan).iter().any(|x| x.is_nan()));
        assert!(right_jacobian_inv(&nan).iter().any(|x| x.is_nan()));
    }

    /// Central-difference derivative of `f` at zero, column by column.
    fn numeric_jacobian(f: impl Fn(&Vector3<f64>) -> Vector3<f64>, h: f64) -> Matrix3<f64> {
        let mut j = Matrix3::zeros();
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            j.set_column(i, &((f(&d) - f(&-d)) / (2.0 * h)));
        }
        j
    }

    const FD_STEP: f64 = 1e-6;
    const FD_TOL: f64 = 1e-8;

    #[test]
    fn right_jacobian_matches_finite_differences() {
        for phi in sample_vectors().into_iter().filter(|p| p.norm() < 3.0) {
            let r_inv = exp(&phi).inverse();
            // Jr dphi ≈ Log(Exp(phi)⁻¹ Exp(phi + dphi)).
            let numeric = numeric_jacobian(|d| log(&(r_inv * exp(&(phi + d)))), FD_STEP);
            let err = max_abs(&(right_jacobian(&phi) - numeric));
            assert!(err < FD_TOL, "phi {phi:?}: max error {err:e}");
        }
    }

    #[test]
    fn left_jacobian_matches_finite_differences() {
        for phi in sample_vectors().into_iter().filter(|p| p.norm() < 3.0) {
            let r_inv = exp(&phi).inverse();
            // Jl dphi ≈ Log(Exp(phi + dphi) Exp(phi)⁻¹).
            let numeric = numeric_jacobian(|d| log(&(exp(&(phi + d)) * r_inv)), FD_STEP);
            let err = max_abs(&(left_jacobian(&phi) - numeric));
            assert!(err < FD_TOL, "phi {phi:?}: max error {err:e}");
        }
    }

    #[test]
    fn right_jacobian_inv_matches_finite_differences_of_log() {
        for phi in sample_vectors().into_iter().filter(|p| p.norm() < 3.0) {
            let r = exp(&phi);
            // Jr⁻¹ dphi ≈ Log(Exp(phi) Exp(dphi)) - phi.
            let numeric = numeric_jacobian(|d| log(&(r * exp(d))), FD_STEP);
            let err = max_abs(&(right_jacobian_inv(&phi) - numeric));
            assert!(err < FD_TOL, "phi {phi:?}: max error {err:e}");
        }
    }

    #[test]
    fn inverse_jacobians_invert() {
        let mut phis = sample_vectors();
        phis.push(Vector3::new(0.0, 4.0, 2.0)); // beyond pi, still below 2 pi
        for phi in phis {
            let e_r =
                max_abs(&(right_jacobian(&phi) * right_jacobian_inv(&phi) - Matrix3::identity()));
            let e_l =
                max_abs(&(left_jacobian(&phi) * left_jacobian_inv(&phi) - Matrix3::identity()));
            assert!(e_r < 1e-13 && e_l < 1e-13, "phi {phi:?}: {e_r:e} {e_l:e}");
        }
    }

    #[test]
    fn jacobian_coefficients_are_continuous_at_the_series_switch() {
        let below = SMALL_ANGLE * (1.0 - 1e-12);
        let above = SMALL_ANGLE * (1.0 + 1e-12);
        let (a0, b0) = jacobian_coefficients(below * below);
        let (a1, b1) = jacobian_coefficients(above * above);
        assert!((a0 - a1).abs() < 1e-14 && (b0 - b1).abs() < 1e-12);
        let c0 = inverse_jacobian_coefficient(below * below);
        let c1 = inverse_jacobian_coefficient(above * above);
        assert!((c0 - c1).abs() < 1e-11);
    }

    #[test]
    fn left_jacobian_relates_adjoint_and_right_jacobian() {
        // Jl(phi) = R Jr(phi).
        for phi in sample_vectors() {
            let r = exp(&phi).to_rotation_matrix().into_inner();
            let err = max_abs(&(left_jacobian(&phi) - r * right_jacobian(&phi)));
            assert!(err < 1e-14, "phi {phi:?}: {err:e}");
        }
    }

    #[test]
    fn rotation_angle_between_is_symmetric_and_bounded() {
        let a = exp(&Vector3::new(0.1, 0.2, 0.3));
        let b = exp(&Vector3::new(-2.0, 1.0, 0.5));
        let ab = rotation_angle_between(&a, &b);
        assert!((ab - rotation_angle_between(&b, &a)).abs() < 1e-15);
        assert!((ab - log(&(a.inverse() * b)).norm()).abs() < 1e-14);
        assert!(rotation_angle_between(&a, &a) < 1e-15);
        let half = exp(&Vector3::new(0.0, PI, 0.0));
        assert!((rotation_angle_between(&UnitQuaternion::identity(), &half) - PI).abs() < 1e-15);
    }
}
