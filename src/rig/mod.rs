//! The rig: calibrated cameras, their extrinsics, the IMU, and rig description files.
//!
//! - [`camera`]: pinhole + Brown-Conrady camera model.
//! - [`calib`]: the in-memory [`Calibration`] and reefmap's calibration file (`calib/*.yaml`).
//! - [`euroc_yaml`]: importer for EuRoC/ASL `sensor.yaml` files.
//! - [`rigfile`]: `rigs/*.toml` rig descriptions, and the rigs shipped inside the binary.
//!
//! The body frame is the IMU frame when the rig has an IMU (as EuRoC ground truth is), else
//! cam0. Every extrinsic is stored as `body_from_sensor` (EuRoC's `T_BS`).

pub mod calib;
pub mod camera;
pub mod euroc_yaml;
pub mod kalibr;
pub mod opencv_yaml;
pub mod rigfile;

pub use calib::{
    CalibError, CalibratedCamera, Calibration, ImuCalibration, ImuKind, ImuNoise, Medium,
};
pub use camera::{Camera, Distortion};
pub use rigfile::{RigError, RigFile};
