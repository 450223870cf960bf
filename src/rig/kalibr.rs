//! Kalibr camchain files (`camchain.yaml`, `camchain-imucam.yaml`): import and export.
//!
//! A camchain maps `cam0`, `cam1`, ... to a camera each: `camera_model: pinhole`,
//! `intrinsics: [fu, fv, pu, pv]`, `distortion_model: radtan` (also `radial-tangential`,
//! `plumb_bob`), `distortion_coeffs: [k1, k2, r1, r2]`, `resolution: [width, height]`, and the
//! extrinsics as 4x4 nested lists: `T_cn_cnm1` (camera n-1's coordinates into camera n's) from
//! `cam1` on, and in a camchain-imucam `T_cam_imu` (the IMU's coordinates into the camera's)
//! with `timeshift_cam_imu` (`t_imu = t_cam + timeshift`, reefmap's convention too). Other keys
//! (`rostopic`, `cam_overlaps`) are read past.
//!
//! The body frame: the IMU's where cam0 has `T_cam_imu` (as EuRoC's body is its IMU), else
//! cam0's. A camera's `T_cam_imu` gives its pose directly; without one it is chained from the
//! previous camera by `T_cn_cnm1`. The IMU's rate and noise live in Kalibr's separate
//! `imu.yaml` (`imu0: {update_rate, gyroscope_noise_density, gyroscope_random_walk,
//! accelerometer_noise_density, accelerometer_random_walk, T_i_b}`), which Kalibr writes beside
//! the camchain-imucam (`PREFIX-imu.yaml` beside `PREFIX-camchain-imucam.yaml`): with it the
//! calibration gets its IMU entry (the body itself, the time shift, the rate and noise);
//! without it, a camchain-imucam whose time shift is not zero is refused (the shift belongs to
//! the IMU entry, which needs the rate), and one whose shift is zero gives no IMU entry (the
//! recording's `imu0/sensor.yaml` gives it, in the same body frame). The rig's medium is not in
//! the files and is taken as air, as for EuRoC's.
//!
//! Export writes every camera with `T_cn_cnm1` (from `cam1` on) and, when the calibration has an
//! IMU, `T_cam_imu` and `timeshift_cam_imu`; numbers as Rust prints them (the shortest text
//! that reads back as the same `f64`).

use std::fmt::Write as _;

use nalgebra::{Isometry3, Matrix4};
use serde_json::Value;

use super::calib::{CalibratedCamera, Calibration, ImuCalibration, ImuKind, ImuNoise, Medium};
use super::euroc_yaml::{EurocYamlError, Keys, describe, parse_yaml_value, pinhole};

/// Whether `text` looks like a Kalibr camchain: a mapping whose keys include `cam0`, itself a
/// mapping with `intrinsics`.
pub fn is_camchain(text: &str) -> bool {
    parse_yaml_value(text).is_ok_and(|v| {
        v.get("cam0")
            .and_then(Value::as_object)
            .is_some_and(|c| c.contains_key("intrinsics"))
    })
}

/// Parse a Kalibr camchain, with the text of its `imu.yaml` where there is one (module docs).
///
/// # Errors
/// Invalid YAML, no `cam0`, a camera whose keys are missing or wrong (as for EuRoC's
/// `sensor.yaml`, the key named), `T_cn_cnm1` missing where it is needed, non-rigid transforms,
/// a time shift without an `imu.yaml`, an `imu.yaml` whose `T_i_b` is not the identity.
pub fn parse_camchain(text: &str, imu_yaml: Option<&str>) -> Result<Calibration, EurocYamlError> {
    let value = parse_yaml_value(text)?;
    let Value::Object(top) = value else {
        return Err(EurocYamlError::NotAMapping {
            found: describe(&value),
        });
    };
    let mut cameras: Vec<CalibratedCamera> = Vec::new();
    // Whether cam0 has a `T_cam_imu`: the body is then the IMU.
    let mut body_is_imu = false;
    let mut time_offset_s = 0.0;
    for n in 0.. {
        let name = format!("cam{n}");
        let Some(entry) = top.get(&name) else {
            break;
        };
        let Value::Object(map) = entry else {
            return Err(EurocYamlError::NotAMapping {
                found: format!("{name}: {}", describe(entry)),
            });
        };
        let label = format!("{name} of a Kalibr camchain");
        let keys = Keys {
            map,
            label: Some(&label),
        };
        let camera = pinhole(&keys, &name, "distortion_coeffs")?;
        let has = |key: &str| map.get(key).is_some_and(|v| !v.is_null());
        let body_from_cam = if has("T_cam_imu") {
            let cam_from_imu = keys.transform("T_cam_imu")?;
            if n == 0 {
                body_is_imu = true;
                time_offset_s = keys.optional_number("timeshift_cam_imu")?.unwrap_or(0.0);
            }
            if body_is_imu {
                cam_from_imu.inverse()
            } else {
                // cam0 had none: the body is cam0, and this camera's IMU pose is not used.
                chained(&keys, &cameras)?
            }
        } else if n == 0 {
            Isometry3::identity()
        } else {
            chained(&keys, &cameras)?
        };
        cameras.push(CalibratedCamera {
            camera,
            body_from_cam,
            rate_hz: None,
        });
    }
    if cameras.is_empty() {
        return Err(EurocYamlError::MissingKey {
            key: "cam0",
            sensor_type: "a Kalibr camchain".into(),
        });
    }
    let time_offset_ns = (time_offset_s * 1e9).round() as i64;
    let imu = match (body_is_imu, imu_yaml) {
        (true, Some(text)) => Some(parse_imu_yaml(text, time_offset_ns)?),
        (true, None) if time_offset_ns != 0 => {
            return Err(EurocYamlError::Invalid {
                key: "timeshift_cam_imu",
                problem: format!(
                    "{time_offset_s} s needs the IMU's rate and noise from Kalibr's imu.yaml \
                     beside the camchain (PREFIX-imu.yaml)"
                ),
            });
        }
        _ => None,
    };
    Ok(Calibration {
        medium: Medium::Air,
        cameras,
        imu,
    })
}

/// The IMU entry from Kalibr's `imu.yaml`: the body is the IMU (`T_i_b` must be the identity).
fn parse_imu_yaml(text: &str, time_offset_ns: i64) -> Result<ImuCalibration, EurocYamlError> {
    let value = parse_yaml_value(text)?;
    let Some(Value::Object(map)) = value.get("imu0") else {
        return Err(EurocYamlError::MissingKey {
            key: "imu0",
            sensor_type: "a Kalibr imu.yaml".into(),
        });
    };
    let keys = Keys {
        map,
        label: Some("imu0 of a Kalibr imu.yaml"),
    };
    if map.get("T_i_b").is_some_and(|v| !v.is_null()) {
        let b = keys.transform("T_i_b")?;
        if (b.to_homogeneous() - Matrix4::identity()).abs().max() > 1e-12 {
            return Err(EurocYamlError::Invalid {
                key: "T_i_b",
                problem: "only an IMU that is the body (the identity) is supported".into(),
            });
        }
    }
    let rate_hz = keys.number("update_rate")?;
    if !rate_hz.is_finite() || rate_hz <= 0.0 {
        return Err(EurocYamlError::Invalid {
            key: "update_rate",
            problem: format!("{rate_hz} Hz must be positive"),
        });
    }
    Ok(ImuCalibration {
        kind: ImuKind::GyroAccel,
        body_from_imu: Isometry3::identity(),
        rate_hz,
        noise: ImuNoise {
            gyro_noise_density_rad_s_sqrt_hz: keys.number("gyroscope_noise_density")?,
            gyro_random_walk_rad_s2_sqrt_hz: keys.number("gyroscope_random_walk")?,
            accel_noise_density_m_s2_sqrt_hz: keys.number("accelerometer_noise_density")?,
            accel_random_walk_m_s3_sqrt_hz: keys.number("accelerometer_random_walk")?,
            ..ImuNoise::default()
        },
        time_offset_ns,
    })
}

/// Kalibr's `imu.yaml` for `imu`, to go beside [`to_camchain_string`]'s camchain-imucam. An
/// import of the two has the IMU as its body: a calibration whose `body_from_imu` is not the
/// identity comes back as the same rig in that frame.
pub fn to_imu_yaml_string(imu: &ImuCalibration) -> String {
    let n = &imu.noise;
    format!(
        "# Kalibr imu.yaml written by reefmap\nimu0:\n  update_rate: {}\n  \
         gyroscope_noise_density: {}\n  gyroscope_random_walk: {}\n  \
         accelerometer_noise_density: {}\n  accelerometer_random_walk: {}\n",
        imu.rate_hz,
        n.gyro_noise_density_rad_s_sqrt_hz,
        n.gyro_random_walk_rad_s2_sqrt_hz,
        n.accel_noise_density_m_s2_sqrt_hz,
        n.accel_random_walk_m_s3_sqrt_hz
    )
}

/// A camera's pose from the previous one's and its `T_cn_cnm1`.
fn chained(
    keys: &Keys<'_>,
    cameras: &[CalibratedCamera],
) -> Result<Isometry3<f64>, EurocYamlError> {
    let cn_from_cnm1 = keys.transform("T_cn_cnm1")?;
    let previous = cameras
        .last()
        .map_or_else(Isometry3::identity, |c| c.body_from_cam);
    Ok(previous * cn_from_cnm1.inverse())
}

fn matrix_lines(out: &mut String, key: &str, m: &Isometry3<f64>) {
    let h: Matrix4<f64> = m.to_homogeneous();
    let _ = writeln!(out, "  {key}:");
    for r in 0..4 {
        let _ = writeln!(
            out,
            "  - [{}, {}, {}, {}]",
            h[(r, 0)],
            h[(r, 1)],
            h[(r, 2)],
            h[(r, 3)]
        );
    }
}

/// Write `calib` as a Kalibr camchain (module docs).
///
/// # Errors
/// [`EurocYamlError::Invalid`] for a camera with a `k3` (Kalibr's radtan has four
/// coefficients).
pub fn to_camchain_string(calib: &Calibration) -> Result<String, EurocYamlError> {
    let mut out = String::from("# Kalibr camchain written by reefmap\n");
    let imu = calib.imu.as_ref();
    for (n, c) in calib.cameras.iter().enumerate() {
        let cam = &c.camera;
        if cam.dist.k3 != 0.0 {
            return Err(EurocYamlError::Invalid {
                key: "distortion_coeffs",
                problem: format!(
                    "camera {} has k3 = {}: radtan has four",
                    cam.name, cam.dist.k3
                ),
            });
        }
        let d = &cam.dist;
        let _ = writeln!(out, "cam{n}:");
        let _ = writeln!(out, "  camera_model: pinhole");
        let _ = writeln!(
            out,
            "  intrinsics: [{}, {}, {}, {}]",
            cam.fx, cam.fy, cam.cx, cam.cy
        );
        let _ = writeln!(out, "  distortion_model: radtan");
        let _ = writeln!(
            out,
            "  distortion_coeffs: [{}, {}, {}, {}]",
            d.k1, d.k2, d.p1, d.p2
        );
        let _ = writeln!(out, "  resolution: [{}, {}]", cam.width, cam.height);
        if n > 0 {
            let previous = &calib.cameras[n - 1].body_from_cam;
            matrix_lines(
                &mut out,
                "T_cn_cnm1",
                &(c.body_from_cam.inverse() * previous),
            );
        }
        if let Some(imu) = imu {
            matrix_lines(
                &mut out,
                "T_cam_imu",
                &(c.body_from_cam.inverse() * imu.body_from_imu),
            );
            let _ = writeln!(
                out,
                "  timeshift_cam_imu: {}",
                imu.time_offset_ns as f64 * 1e-9
            );
        }
    }
    Ok(out)
}
