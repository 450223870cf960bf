//! Property tests for `reefmap::geometry`: exp/log inverse laws on SO(3) and SE(3), pose
//! inverse and associativity laws, the adjoint, and interpolation end points.
//!
//! Every run draws the same cases: the runner uses ChaCha with a fixed seed ([`config`]) and
//! never reads or writes failure-persistence files, so a failure reproduces as it is.

use std::f64::consts::PI;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};
use proptest::prelude::*;
use proptest::test_runner::{RngAlgorithm, RngSeed};
use reefmap::geometry::{rotation_angle_between, se3, so3};

/// The seed every property test in this file starts from.
const SEED: u64 = 0x5eef_2026;

/// 256 cases per property, ChaCha seeded with [`SEED`], no persistence files.
fn config() -> ProptestConfig {
    ProptestConfig {
        cases: 256,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(SEED),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Shared strategies: unit axes, rotation vectors, poses and SE(3) tangent vectors.
mod strategies {
    use super::*;

    /// A unit vector (uniform on the sphere up to the rejection of tiny cube samples).
    pub fn unit_axis() -> impl Strategy<Value = Vector3<f64>> {
        (-1.0..1.0_f64, -1.0..1.0_f64, -1.0..1.0_f64)
            .prop_map(|(x, y, z)| Vector3::new(x, y, z))
            .prop_filter("axis away from zero", |v| {
                let n = v.norm();
                n > 1e-3 && n <= 1.0
            })
            .prop_map(|v| v.normalize())
    }

    /// A rotation angle below `pi - 1e-6`, weighted towards the hard cases: tiny angles (the
    /// series branches) and angles close to `pi` (where `log` must stay accurate).
    pub fn angle_below_pi() -> impl Strategy<Value = f64> {
        prop_oneof![
            1 => Just(0.0),
            2 => 0.0..1e-6_f64,
            2 => 1e-6..2e-2_f64,
            4 => 2e-2..(PI - 1e-2),
            2 => (PI - 1e-2)..(PI - 1e-6),
        ]
    }

    /// A rotation vector with `|phi| < pi`, so that `so3::log(so3::exp(phi)) == phi`.
    pub fn rotation_vector() -> impl Strategy<Value = Vector3<f64>> {
        (unit_axis(), angle_below_pi()).prop_map(|(axis, angle)| axis * angle)
    }

    /// A rotation vector of any angle up to `3 pi` (several turns' worth of wrap-around).
    pub fn any_rotation_vector() -> impl Strategy<Value = Vector3<f64>> {
        (unit_axis(), 0.0..(3.0 * PI)).prop_map(|(axis, angle)| axis * angle)
    }

    /// A translation within a 20 m cube, the scale of a dive site.
    pub fn translation_m() -> impl Strategy<Value = Vector3<f64>> {
        (-10.0..10.0_f64, -10.0..10.0_f64, -10.0..10.0_f64)
            .prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    /// A pose (`world_from_cam`, say): any rotation, translation within 10 m per axis.
    pub fn pose() -> impl Strategy<Value = Isometry3<f64>> {
        (translation_m(), any_rotation_vector()).prop_map(|(t, phi)| {
            Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(phi))
        })
    }

    /// An SE(3) tangent vector `(rho, phi)` with `|phi| < pi`.
    pub fn tangent() -> impl Strategy<Value = Vector6<f64>> {
        (translation_m(), rotation_vector()).prop_map(|(rho, phi)| se3::tangent(&rho, &phi))
    }
}

use strategies::*;

/// Translation distance (m) plus rotation angle (rad) between two poses.
fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    (a.translation.vector - b.translation.vector).norm()
        + rotation_angle_between(&a.rotation, &b.rotation)
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn so3_log_inverts_exp_below_pi(phi in rotation_vector()) {
        let back = so3::log(&so3::exp(&phi));
        prop_assert!((back - phi).norm() < 1e-13, "phi {phi:?} back {back:?}");
    }

    #[test]
    fn so3_exp_inverts_log(phi in any_rotation_vector()) {
        let q = so3::exp(&phi);
        let log_q = so3::log(&q);
        prop_assert!(log_q.norm() <= PI + 1e-15);
        prop_assert!(rotation_angle_between(&so3::exp(&log_q), &q) < 1e-14);
    }

    #[test]
    fn so3_exp_agrees_with_nalgebra(phi in any_rotation_vector()) {
        let ours = so3::exp(&phi);
        let theirs = UnitQuaternion::from_scaled_axis(phi);
        prop_assert!(rotation_angle_between(&ours, &theirs) < 1e-14);
        prop_assert!((ours.quaternion().norm() - 1.0).abs() < 1e-15);
    }

    #[test]
    fn so3_exp_of_negated_vector_is_the_inverse(phi in any_rotation_vector()) {
        let product = so3::exp(&phi) * so3::exp(&-phi);
        prop_assert!(rotation_angle_between(&product, &UnitQuaternion::identity()) < 1e-14);
    }

    #[test]
    fn so3_vee_inverts_hat(phi in any_rotation_vector()) {
        prop_assert_eq!(so3::vee(&so3::hat(&phi)), phi);
    }

    #[test]
    fn so3_right_jacobian_inverse_inverts_it(phi in rotation_vector()) {
        let product = so3::right_jacobian(&phi) * so3::right_jacobian_inv(&phi);
        prop_assert!((product - nalgebra::Matrix3::identity()).amax() < 1e-12);
    }

    #[test]
    fn so3_left_jacobian_is_rotated_right_jacobian(phi in any_rotation_vector()) {
        let r = so3::exp(&phi).to_rotation_matrix().into_inner();
        let diff = so3::left_jacobian(&phi) - r * so3::right_jacobian(&phi);
        prop_assert!(diff.amax() < 1e-14);
    }

    #[test]
    fn rotation_angle_between_obeys_the_triangle_inequality(
        a in any_rotation_vector(),
        b in any_rotation_vector(),
        c in any_rotation_vector(),
    ) {
        let (a, b, c) = (so3::exp(&a), so3::exp(&b), so3::exp(&c));
        let ab = rotation_angle_between(&a, &b);
        prop_assert!((0.0..=PI).contains(&ab));
        prop_assert!((ab - rotation_angle_between(&b, &a)).abs() < 1e-14);
        prop_assert!(
            ab <= rotation_angle_between(&a, &c) + rotation_angle_between(&c, &b) + 1e-14
        );
    }

    #[test]
    fn pose_times_its_inverse_is_identity(world_from_cam in pose()) {
        let identity = Isometry3::identity();
        prop_assert!(pose_distance(&(world_from_cam * world_from_cam.inverse()), &identity) < 1e-13);
        prop_assert!(pose_distance(&(world_from_cam.inverse() * world_from_cam), &identity) < 1e-13);
        prop_assert!(pose_distance(&world_from_cam.inverse().inverse(), &world_from_cam) < 1e-13);
    }

    #[test]
    fn pose_inverse_maps_points_back(world_from_cam in pose(), p in translation_m()) {
        let p_in_cam = nalgebra::Point3::from(p);
        let p_in_world = world_from_cam * p_in_cam;
        let back = world_from_cam.inverse() * p_in_world;
        prop_assert!((back - p_in_cam).norm() < 1e-12);
    }

    #[test]
    fn pose_composition_is_associative(a in pose(), b in pose(), c in pose()) {
        prop_assert!(pose_distance(&((a * b) * c), &(a * (b * c))) < 1e-12);
    }

    #[test]
    fn se3_log_inverts_exp_below_pi(xi in tangent()) {
        let back = se3::log(&se3::exp(&xi));
        prop_assert!((se3::phi(&back) - se3::phi(&xi)).norm() < 1e-13, "xi {xi:?} back {back:?}");
        // rho = Jl⁻¹ t is ill-conditioned only as |phi| -> 2 pi; below pi it stays tight.
        prop_assert!((se3::rho(&back) - se3::rho(&xi)).norm() < 1e-11, "xi {xi:?} back {back:?}");
    }

    #[test]
    fn se3_exp_inverts_log(world_from_cam in pose()) {
        let xi = se3::log(&world_from_cam);
        prop_assert!(se3::phi(&xi).norm() <= PI + 1e-15);
        prop_assert!(pose_distance(&se3::exp(&xi), &world_from_cam) < 1e-12);
    }

    #[test]
    fn se3_exp_of_negated_tangent_is_the_inverse(xi in tangent()) {
        let product = se3::exp(&xi) * se3::exp(&-xi);
        prop_assert!(pose_distance(&product, &Isometry3::identity()) < 1e-12);
    }

    #[test]
    fn se3_adjoint_moves_perturbations_across(world_from_cam in pose(), xi in tangent()) {
        let xi = xi * 0.1;
        let right = world_from_cam * se3::exp(&xi);
        let left = se3::exp(&(se3::adjoint(&world_from_cam) * xi)) * world_from_cam;
        prop_assert!(pose_distance(&right, &left) < 1e-11);
    }

    #[test]
    fn se3_interpolate_hits_both_ends(a in pose(), b in pose()) {
        prop_assert!(pose_distance(&se3::interpolate(&a, &b, 0.0), &a) < 1e-12);
        prop_assert!(pose_distance(&se3::interpolate(&a, &b, 1.0), &b) < 1e-11);
    }
}
