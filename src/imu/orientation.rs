//! Relative rotations from a 3-DOF absolute orientation sensor (InertiaCube-style, the V2 rig's
//! `orient0`): each sample maps the sensor frame into the sensor's gravity-aligned reference,
//! `world_from_sensor(t)`. Between two frames the sensor rotated by
//! `sensor0_from_sensor1 = world_from_sensor(t0)⁻¹ world_from_sensor(t1)`, with the samples
//! interpolated by slerp at the frame times (IMU clock: `t_cam + time_offset_ns`). The sensor's
//! per-sample noise `sigma` gives the relative rotation a covariance of `2 sigma²` per axis (the
//! slowly varying heading error cancels in the difference).

use nalgebra::UnitQuaternion;

use super::ImuError;
use crate::io::euroc::OrientationSample;

/// The orientation at IMU time `tau_ns`, slerped between the neighbouring samples.
///
/// # Errors
/// [`ImuError::NotCovered`] outside the samples, [`ImuError::Gap`] between samples further
/// apart than `max_gap_ns`.
pub fn orientation_at(
    samples: &[OrientationSample],
    tau_ns: i64,
    max_gap_ns: i64,
) -> Result<UnitQuaternion<f64>, ImuError> {
    let not_covered = || ImuError::NotCovered {
        t0_ns: tau_ns,
        t1_ns: tau_ns,
        first_ns: samples.first().map_or(0, |s| s.t_ns),
        last_ns: samples.last().map_or(0, |s| s.t_ns),
    };
    let k = samples.partition_point(|s| s.t_ns <= tau_ns);
    if k == 0 {
        return Err(not_covered());
    }
    let a = &samples[k - 1];
    if a.t_ns == tau_ns {
        return Ok(a.world_from_sensor);
    }
    let b = samples.get(k).ok_or_else(not_covered)?;
    if b.t_ns - a.t_ns > max_gap_ns {
        return Err(ImuError::Gap {
            at_ns: a.t_ns,
            gap_ns: b.t_ns - a.t_ns,
        });
    }
    let s = (tau_ns - a.t_ns) as f64 / (b.t_ns - a.t_ns) as f64;
    Ok(a.world_from_sensor.slerp(&b.world_from_sensor, s))
}

/// `sensor0_from_sensor1` between the camera times `t0_ns` and `t1_ns`.
///
/// # Errors
/// As [`orientation_at`].
pub fn relative_orientation(
    samples: &[OrientationSample],
    t0_ns: i64,
    t1_ns: i64,
    time_offset_ns: i64,
    max_gap_ns: i64,
) -> Result<UnitQuaternion<f64>, ImuError> {
    let q0 = orientation_at(samples, t0_ns + time_offset_ns, max_gap_ns)?;
    let q1 = orientation_at(samples, t1_ns + time_offset_ns, max_gap_ns)?;
    Ok(q0.inverse() * q1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn slerps_between_samples_and_refuses_outside() {
        let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
        let samples: Vec<OrientationSample> = (0..=100)
            .map(|k| OrientationSample {
                t_ns: k * 10_000_000,
                world_from_sensor: UnitQuaternion::from_scaled_axis(axis * (0.2 * k as f64 * 0.01)),
            })
            .collect();
        let rel = relative_orientation(&samples, 105_000_000, 655_000_000, 0, 20_000_000)
            .expect("covered");
        assert!((rel.angle() - 0.2 * 0.55).abs() < 1e-12);
        assert!(relative_orientation(&samples, 0, 2_000_000_000, 0, 20_000_000).is_err());
        assert!(orientation_at(&samples, -1, 20_000_000).is_err());
    }
}
