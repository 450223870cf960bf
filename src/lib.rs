//! reefmap: camera trajectory and 3D reef model from a diver-held underwater camera rig.
//!
//! Modules follow the pipeline in data-flow order (see `PRODUCT.md`):
//! [`geometry`] (SO(3)/SE(3), frame-named poses), [`rig`] (camera model, calibration and rig
//! files), [`io`] (EuRoC, TUM, PLY readers and writers), [`sim`] (the seeded synthetic reef dive
//! with exact ground truth), [`enhance`] (underwater image enhancement and image metrics) and
//! [`cli`] (one file per subcommand).
//!
//! Conventions: camera frame x right, y down, z forward; world frame z up; metres, radians,
//! seconds; timestamps are integer nanoseconds (`i64`); quaternions are Hamilton; a pose is
//! named by the frames it maps (`world_from_cam` maps camera coordinates into the world);
//! pixel centres are at integer coordinates (OpenCV's convention).

pub mod calibrate;
pub mod cli;
pub mod compare;
pub mod enhance;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod imu;
pub mod io;
pub mod job;
pub mod map;
pub mod odometry;
pub mod report;
pub mod rig;
pub mod sim;
pub mod stereo;
pub mod track;
