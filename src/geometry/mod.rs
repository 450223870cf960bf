//! Rigid-body geometry on nalgebra: SO(3) and SE(3) exponential and logarithm maps.
//!
//! Poses are `nalgebra::Isometry3<f64>` named by the frames they map: `world_from_cam`
//! maps a point in camera coordinates into world coordinates (`p_in_world = world_from_cam *
//! p_in_cam`).

pub mod so3;
