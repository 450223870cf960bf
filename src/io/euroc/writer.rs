//! Writing EuRoC/ASL folders (what the simulator records): `mav0/<cam>/data.csv` +
//! `data/<t_ns>.png` + `sensor.yaml`, `mav0/imu0/data.csv` + `sensor.yaml`,
//! `mav0/state_groundtruth_estimate0/data.csv`, and reefmap's `mav0/orient0/data.csv` for a
//! 3-DOF orientation sensor (`#timestamp [ns],q_w,q_x,q_y,q_z`, world_from_sensor).
//!
//! Headers, column order and units are those of the EuRoC MAV dataset, so other tools read the
//! folders too. `sensor.yaml` files start with `%YAML:1.0` as EuRoC's do; the camera's
//! `distortion_coefficients` carry `k1 k2 p1 p2`, and `k3` as a fifth entry only when it is
//! non-zero. Every file is written atomically.

use std::io::{self, Write};
use std::path::Path;

use nalgebra::Isometry3;

use super::{GroundTruthState, ImuSample, OrientationSample};
use crate::io::atomic::write_atomic;
use crate::rig::calib::row_major_from_isometry;
use crate::rig::{CalibratedCamera, ImuCalibration, ImuKind};

fn t_bs(w: &mut impl Write, iso: &Isometry3<f64>) -> io::Result<()> {
    let m = row_major_from_isometry(iso);
    writeln!(
        w,
        "# Sensor extrinsics wrt. the body-frame.\nT_BS:\n  cols: 4\n  rows: 4"
    )?;
    let rows: Vec<String> = m
        .chunks(4)
        .map(|r| {
            r.iter()
                .map(|v| format!("{v:.15}"))
                .collect::<Vec<_>>()
                .join(", ")
        })
        .collect();
    writeln!(w, "  data: [{}]", rows.join(",\n         "))
}

/// `sensor.yaml` of a camera.
///
/// # Errors
/// I/O errors.
pub fn write_camera_sensor_yaml(
    path: &Path,
    cam: &CalibratedCamera,
    rate_hz: f64,
    comment: &str,
) -> io::Result<()> {
    write_atomic(path, |w| {
        writeln!(
            w,
            "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: {comment}\n"
        )?;
        t_bs(w, &cam.body_from_cam)?;
        let c = &cam.camera;
        let d = c.dist;
        let dist = if d.k3 != 0.0 {
            format!(
                "[{:e}, {:e}, {:e}, {:e}, {:e}]",
                d.k1, d.k2, d.p1, d.p2, d.k3
            )
        } else {
            format!("[{:e}, {:e}, {:e}, {:e}]", d.k1, d.k2, d.p1, d.p2)
        };
        writeln!(
            w,
            "\n# Camera specific definitions.\nrate_hz: {rate_hz}\nresolution: [{}, {}]\ncamera_model: pinhole\n\
             intrinsics: [{}, {}, {}, {}] #fu, fv, cu, cv\ndistortion_model: radial-tangential\n\
             distortion_coefficients: {dist}",
            c.width, c.height, c.fx, c.fy, c.cx, c.cy
        )
    })
}

/// `sensor.yaml` of a 6-DOF IMU (`sensor_type: imu`, EuRoC's keys) or of a 3-DOF orientation
/// sensor (`sensor_type: orientation`, reefmap's extension: `rate_hz`, `orientation_noise_rad`).
///
/// # Errors
/// I/O errors.
pub fn write_imu_sensor_yaml(path: &Path, imu: &ImuCalibration, comment: &str) -> io::Result<()> {
    write_atomic(path, |w| {
        let n = imu.noise;
        if imu.kind == ImuKind::Orientation {
            writeln!(
                w,
                "%YAML:1.0\nsensor_type: orientation\ncomment: {comment}\n"
            )?;
            t_bs(w, &imu.body_from_imu)?;
            return writeln!(
                w,
                "rate_hz: {}\norientation_noise_rad: {:e}  # [ rad ] white noise per axis",
                imu.rate_hz, n.orientation_noise_rad
            );
        }
        writeln!(w, "%YAML:1.0\nsensor_type: imu\ncomment: {comment}\n")?;
        t_bs(w, &imu.body_from_imu)?;
        writeln!(
            w,
            "rate_hz: {}\n\n# inertial sensor noise model parameters (static)\n\
             gyroscope_noise_density: {:e}     # [ rad / s / sqrt(Hz) ]   ( gyro \"white noise\" )\n\
             gyroscope_random_walk: {:e}       # [ rad / s^2 / sqrt(Hz) ] ( gyro bias diffusion )\n\
             accelerometer_noise_density: {:e}  # [ m / s^2 / sqrt(Hz) ]   ( accel \"white noise\" )\n\
             accelerometer_random_walk: {:e}  # [ m / s^3 / sqrt(Hz) ].  ( accel bias diffusion )",
            imu.rate_hz,
            n.gyro_noise_density_rad_s_sqrt_hz,
            n.gyro_random_walk_rad_s2_sqrt_hz,
            n.accel_noise_density_m_s2_sqrt_hz,
            n.accel_random_walk_m_s3_sqrt_hz
        )
    })
}

/// A camera's `data.csv`: one row per image, file `<t_ns>.png`.
///
/// # Errors
/// I/O errors.
pub fn write_image_list(path: &Path, stamps_ns: &[i64]) -> io::Result<()> {
    write_atomic(path, |w| {
        writeln!(w, "#timestamp [ns],filename")?;
        for t in stamps_ns {
            writeln!(w, "{t},{t}.png")?;
        }
        Ok(())
    })
}

/// `imu0/data.csv`: time, gyro (rad/s), accelerometer (m/s²).
///
/// # Errors
/// I/O errors.
pub fn write_imu_csv(path: &Path, rows: &[ImuSample]) -> io::Result<()> {
    write_atomic(path, |w| {
        writeln!(
            w,
            "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],\
             a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]"
        )?;
        for r in rows {
            let (t, g, a) = (r.t_ns, r.gyro_rad_s, r.accel_m_s2);
            writeln!(
                w,
                "{t},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e},{:.17e}",
                g.x, g.y, g.z, a.x, a.y, a.z
            )?;
        }
        Ok(())
    })
}

/// `orient0/data.csv`: time and the sensor's absolute orientation (w x y z).
///
/// # Errors
/// I/O errors.
pub fn write_orientation_csv(path: &Path, rows: &[OrientationSample]) -> io::Result<()> {
    write_atomic(path, |w| {
        writeln!(w, "#timestamp [ns],q_w,q_x,q_y,q_z")?;
        for r in rows {
            let (t, q) = (r.t_ns, r.world_from_sensor.quaternion());
            writeln!(w, "{t},{:.17e},{:.17e},{:.17e},{:.17e}", q.w, q.i, q.j, q.k)?;
        }
        Ok(())
    })
}

/// `state_groundtruth_estimate0/data.csv` (EuRoC column order: p, q as w x y z, v, b_w, b_a).
/// The optional columns are written as far as every row has them: 8, 11 or 17 columns.
///
/// # Errors
/// I/O errors.
pub fn write_groundtruth_csv(path: &Path, rows: &[GroundTruthState]) -> io::Result<()> {
    let with_v = rows.iter().all(|r| r.velocity_in_world_m_s.is_some());
    let with_b = with_v
        && rows
            .iter()
            .all(|r| r.gyro_bias_rad_s.is_some() && r.accel_bias_m_s2.is_some());
    write_atomic(path, |w| {
        write!(
            w,
            "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []"
        )?;
        if with_v {
            write!(
                w,
                ", v_RS_R_x [m s^-1], v_RS_R_y [m s^-1], v_RS_R_z [m s^-1]"
            )?;
        }
        if with_b {
            write!(
                w,
                ", b_w_RS_S_x [rad s^-1], b_w_RS_S_y [rad s^-1], b_w_RS_S_z [rad s^-1], \
                 b_a_RS_S_x [m s^-2], b_a_RS_S_y [m s^-2], b_a_RS_S_z [m s^-2]"
            )?;
        }
        writeln!(w)?;
        for r in rows {
            let p = r.world_from_body.translation.vector;
            let q = r.world_from_body.rotation.quaternion();
            write!(
                w,
                "{},{:.12},{:.12},{:.12},{:.15},{:.15},{:.15},{:.15}",
                r.t_ns, p.x, p.y, p.z, q.w, q.i, q.j, q.k
            )?;
            if let (true, Some(v)) = (with_v, r.velocity_in_world_m_s) {
                write!(w, ",{:.12},{:.12},{:.12}", v.x, v.y, v.z)?;
            }
            if let (true, Some(bg), Some(ba)) = (with_b, r.gyro_bias_rad_s, r.accel_bias_m_s2) {
                write!(
                    w,
                    ",{:.12e},{:.12e},{:.12e},{:.12e},{:.12e},{:.12e}",
                    bg.x, bg.y, bg.z, ba.x, ba.y, ba.z
                )?;
            }
            writeln!(w)?;
        }
        Ok(())
    })
}
