//! Rigid-body geometry on nalgebra: SO(3) and SE(3) exponential and logarithm maps.
//!
//! - [`so3`]: `hat`/`vee`, `exp`/`log` on `UnitQuaternion<f64>`, the left and right Jacobians
//!   and their inverses, and [`rotation_angle_between`].
//! - [`se3`]: `exp`/`log` on `Isometry3<f64>` for tangent vectors `(rho, phi)` (translation
//!   first), the adjoint, and geodesic [`se3::interpolate`].
//! - [`two_view`]: two-view geometry on normalised image coordinates for monocular
//!   initialisation: the 8-point and 5-point essential matrix, homography DLT and
//!   decomposition, cheirality pose recovery, triangulation, RANSAC drivers, and ORB-SLAM's
//!   homography-or-essential model selection ([`two_view::initialize`]).
//! - [`pnp`]: absolute pose from 2D-3D matches: P3P (Grunert's quartic), RANSAC with a fourth
//!   point to disambiguate, and Levenberg-Marquardt refinement of `cam_from_world` on the
//!   reprojection error with a Huber loss.
//! - `consensus` (private): the adaptive hypothesise-and-verify loop with local refits that
//!   [`two_view`]'s and [`pnp`]'s RANSAC drivers share.
//!
//! # Conventions
//!
//! Poses are `nalgebra::Isometry3<f64>` named by the frames they map: `world_from_cam`
//! maps a point in camera coordinates into world coordinates (`p_in_world = world_from_cam *
//! p_in_cam`), the `T_world_cam` of `PRODUCT.md`, and composes right to left
//! (`world_from_imu = world_from_cam * cam_from_imu`). Quaternions are Hamilton (`ij = k`,
//! active rotation `q p q*`); metres and radians throughout.

mod consensus;
pub mod horn;
pub mod lm;
pub mod pnp;
pub mod ransac;
pub mod se3;
pub mod so3;
pub mod two_view;

pub use so3::rotation_angle_between;
