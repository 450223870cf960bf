//! SE(3), rigid motions: the exponential and logarithm maps, the adjoint, and geodesic
//! interpolation, on `nalgebra::Isometry3<f64>`.
//!
//! # Conventions
//!
//! - A tangent vector is a [`Vector6`] `xi = (rho, phi)`: **translation part first**
//!   (`xi[0..3] = rho`, metres), rotation vector second (`xi[3..6] = phi`, radians). This is the
//!   order of Barfoot and of Sophus; GTSAM's `Pose3` puts rotation first.
//! - A pose is named by the frames it maps: `world_from_cam` takes camera coordinates to world
//!   coordinates, `p_in_world = world_from_cam * p_in_cam`, and composes as
//!   `world_from_imu = world_from_cam * cam_from_imu`.
//! - Rotations are Hamilton unit quaternions (see [`so3`]).
//!
//! # The maps (Barfoot, *State Estimation for Robotics*, 2nd ed., §7.1.9; Solà et al.,
//! arXiv:1812.01537, eqs. 172–174)
//!
//! - `Exp(rho, phi) = (R, t)` with `R = Exp_SO3(phi)` and `t = Jl(phi) rho`, where `Jl` is the
//!   SO(3) left Jacobian ([`so3::left_jacobian`]). This is the screw motion of constant body
//!   twist for unit time, not "rotate by `phi`, then translate by `rho`".
//! - `Log(R, t) = (Jl⁻¹(phi) t, phi)` with `phi = Log_SO3(R)`, `|phi| <= pi`.
//! - `Ad(T) = [[R, [t]x R], [0, R]]` (in the `(rho, phi)` order) moves a tangent vector from the
//!   right of `T` to its left: `T Exp(xi) = Exp(Ad(T) xi) T`.
//!
//! # Limits
//!
//! `log` inverts `exp` for `|phi| < pi`; at `|phi| = pi` the rotation's axis sign is ambiguous,
//! as in [`so3::log`]. Non-finite input never panics; it gives non-finite output.

use nalgebra::{Isometry3, Matrix6, Translation3, Vector3, Vector6};

use super::so3;

/// The `rho` (translation) part of a tangent vector `(rho, phi)`.
pub fn rho(xi: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(xi[0], xi[1], xi[2])
}

/// The `phi` (rotation) part of a tangent vector `(rho, phi)`.
pub fn phi(xi: &Vector6<f64>) -> Vector3<f64> {
    Vector3::new(xi[3], xi[4], xi[5])
}

/// The tangent vector `(rho, phi)`, translation part first.
pub fn tangent(rho: &Vector3<f64>, phi: &Vector3<f64>) -> Vector6<f64> {
    Vector6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

/// The exponential map of `xi = (rho, phi)`: rotation `Exp(phi)`, translation `Jl(phi) rho`.
///
/// ```
/// use nalgebra::{Vector3, Vector6};
/// use reefmap::geometry::se3;
///
/// // A pure translation.
/// let world_from_cam = se3::exp(&Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0));
/// let p_in_world = world_from_cam * nalgebra::Point3::origin();
/// assert_eq!(p_in_world.coords, Vector3::new(1.0, 2.0, 3.0));
/// ```
pub fn exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let phi = phi(xi);
    let t = so3::left_jacobian(&phi) * rho(xi);
    Isometry3::from_parts(Translation3::from(t), so3::exp(&phi))
}

/// The logarithm map: the `xi = (rho, phi)` with `|phi| <= pi` and `exp(xi) == pose`.
///
/// ```
/// use nalgebra::Vector6;
/// use reefmap::geometry::se3;
///
/// let xi = Vector6::new(0.5, -1.0, 2.0, 0.3, 0.2, -0.1);
/// assert!((se3::log(&se3::exp(&xi)) - xi).norm() < 1e-14);
/// ```
pub fn log(pose: &Isometry3<f64>) -> Vector6<f64> {
    let phi = so3::log(&pose.rotation);
    let rho = so3::left_jacobian_inv(&phi) * pose.translation.vector;
    tangent(&rho, &phi)
}

/// The adjoint `Ad(T)` (6x6, `(rho, phi)` order): `T * exp(xi) == exp(Ad(T) xi) * T`.
pub fn adjoint(pose: &Isometry3<f64>) -> Matrix6<f64> {
    let r = pose.rotation.to_rotation_matrix().into_inner();
    let tr = so3::hat(&pose.translation.vector) * r;
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3).copy_from(&tr);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad
}

/// The point at fraction `s` along the SE(3) geodesic from `a` to `b`:
/// `a * exp(s * log(a⁻¹ * b))`.
///
/// `s = 0` gives `a`, `s = 1` gives `b` (up to rounding); `s` outside `[0, 1]` extrapolates.
/// The motion is a screw at constant body-frame twist; for rotations below `pi` apart it is
/// the shortest rotation. Both poses must map the same frames (`world_from_cam` at two times,
/// say).
///
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use reefmap::geometry::se3;
///
/// let a = Isometry3::translation(0.0, 0.0, 0.0);
/// let b = Isometry3::translation(2.0, 0.0, 0.0);
/// let mid = se3::interpolate(&a, &b, 0.5);
/// assert!((mid.translation.vector - Vector3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
/// ```
pub fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    a * exp(&(log(&(a.inverse() * b)) * s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};
    use std::f64::consts::{FRAC_PI_2, PI};

    fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
        (a.translation.vector - b.translation.vector).norm()
            + so3::rotation_angle_between(&a.rotation, &b.rotation)
    }

    fn sample_tangents() -> Vec<Vector6<f64>> {
        vec![
            Vector6::zeros(),
            Vector6::new(1.0, -2.0, 0.5, 0.0, 0.0, 0.0),
            Vector6::new(0.1, 0.2, 0.3, 1e-9, -2e-9, 1e-9),
            Vector6::new(-0.4, 0.7, 1.3, 0.003, -0.002, 0.004),
            Vector6::new(0.5, -1.0, 2.0, 0.3, 0.2, -0.1),
            Vector6::new(3.0, 1.0, -2.0, -1.2, 0.4, 2.0),
            Vector6::new(0.2, 0.0, -0.1, 0.0, PI - 1e-6, 0.0),
        ]
    }

    #[test]
    fn tangent_parts_round_trip_translation_first() {
        let xi = Vector6::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0);
        assert_eq!(rho(&xi), Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(phi(&xi), Vector3::new(4.0, 5.0, 6.0));
        assert_eq!(tangent(&rho(&xi), &phi(&xi)), xi);
    }

    #[test]
    fn exp_of_quarter_screw_about_z_lands_on_the_circle() {
        // Unit body velocity along x while turning pi/2 about z: a quarter circle of radius
        // 2/pi centred at (0, 2/pi), ending at (2/pi, 2/pi) facing +y.
        let pose = exp(&Vector6::new(1.0, 0.0, 0.0, 0.0, 0.0, FRAC_PI_2));
        let r = 2.0 / PI;
        assert!((pose.translation.vector - Vector3::new(r, r, 0.0)).norm() < 1e-15);
        assert!((pose.rotation * Vector3::x() - Vector3::y()).norm() < 1e-15);
    }

    #[test]
    fn exp_maps_points_like_rotation_then_translation() {
        let pose = exp(&Vector6::new(0.5, -1.0, 2.0, 0.3, 0.2, -0.1));
        let p_in_cam = Point3::new(1.0, 2.0, 3.0);
        let p_in_world = pose * p_in_cam;
        let by_hand = pose.rotation * p_in_cam.coords + pose.translation.vector;
        assert!((p_in_world.coords - by_hand).norm() < 1e-15);
    }

    #[test]
    fn log_inverts_exp() {
        for xi in sample_tangents() {
            let back = log(&exp(&xi));
            assert!(
                (back - xi).norm() < 1e-9 * xi.norm().max(1.0),
                "xi {xi:?} back {back:?}"
            );
            assert!(pose_distance(&exp(&back), &exp(&xi)) < 1e-14);
        }
    }

    #[test]
    fn log_of_a_pure_translation_is_that_translation() {
        let pose = Isometry3::translation(1.0, -2.0, 3.0);
        assert_eq!(log(&pose), Vector6::new(1.0, -2.0, 3.0, 0.0, 0.0, 0.0));
    }

    #[test]
    fn adjoint_moves_a_perturbation_across_the_pose() {
        let pose = exp(&Vector6::new(3.0, 1.0, -2.0, -1.2, 0.4, 2.0));
        for xi in sample_tangents().into_iter().map(|x| x * 0.3) {
            let right = pose * exp(&xi);
            let left = exp(&(adjoint(&pose) * xi)) * pose;
            assert!(pose_distance(&right, &left) < 1e-13, "xi {xi:?}");
        }
    }

    #[test]
    fn adjoint_of_inverse_is_inverse_of_adjoint() {
        let pose = exp(&Vector6::new(0.5, -1.0, 2.0, 0.3, 0.2, -0.1));
        let product = adjoint(&pose) * adjoint(&pose.inverse());
        assert!((product - Matrix6::identity()).amax() < 1e-14);
    }

    #[test]
    fn interpolate_hits_the_endpoints_and_the_midpoint() {
        let a = exp(&Vector6::new(0.1, 0.2, 0.3, 0.4, -0.2, 0.1));
        let xi = Vector6::new(1.0, 0.0, -0.5, 0.0, 0.0, 1.2);
        let b = a * exp(&xi);
        assert!(pose_distance(&interpolate(&a, &b, 0.0), &a) < 1e-15);
        assert!(pose_distance(&interpolate(&a, &b, 1.0), &b) < 1e-14);
        let mid = interpolate(&a, &b, 0.5);
        assert!(pose_distance(&mid, &(a * exp(&(xi * 0.5)))) < 1e-14);
        // Halfway in rotation: the angle splits evenly.
        let to_mid = so3::rotation_angle_between(&a.rotation, &mid.rotation);
        let to_b = so3::rotation_angle_between(&mid.rotation, &b.rotation);
        assert!((to_mid - 0.6).abs() < 1e-14 && (to_b - 0.6).abs() < 1e-14);
    }

    #[test]
    fn interpolate_takes_the_short_rotation() {
        let a = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::identity());
        let b = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.5 * PI),
        );
        let mid = interpolate(&a, &b, 0.5);
        let expected = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -0.25 * PI);
        assert!(so3::rotation_angle_between(&mid.rotation, &expected) < 1e-14);
    }
}
