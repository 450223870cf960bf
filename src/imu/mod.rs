//! Inertial aiding: gyro (and accelerometer) preintegration between frames, the online gyro
//! bias, and relative rotations from a 3-DOF orientation sensor. The pipeline turns these into a
//! rotation prior (predicted tracks, RANSAC hypotheses, a term of the motion solve), and carries
//! the trajectory through frames without texture.
//!
//! Frames: samples are in the IMU (or orientation sensor) frame `S`; the calibration's
//! `body_from_imu` maps them into the body. Clocks: `t_imu = t_cam + time_offset_ns`.

/// Standard gravity (m/s²); the world frame has z up, so gravity is `(0, 0, -GRAVITY_M_S2)`.
pub const GRAVITY_M_S2: f64 = 9.81;

pub mod aid;
pub mod bias;
pub mod orientation;
pub mod preintegration;

pub use aid::{BodyRotation, InertialAid, InertialData};
pub use bias::{BiasParams, GyroBiasEstimator};
pub use orientation::relative_orientation;
pub use preintegration::{ImuBias, Preintegrated, preintegrate};

/// Errors of the inertial stage.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImuError {
    #[error("IMU samples span {first_ns}..{last_ns} ns, not the interval {t0_ns}..{t1_ns} ns")]
    NotCovered {
        t0_ns: i64,
        t1_ns: i64,
        first_ns: i64,
        last_ns: i64,
    },
    #[error("IMU gap of {gap_ns} ns after {at_ns} ns")]
    Gap { at_ns: i64, gap_ns: i64 },
    #[error("interval ends ({t1_ns} ns) before it starts ({t0_ns} ns)")]
    Backwards { t0_ns: i64, t1_ns: i64 },
}
