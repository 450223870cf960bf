//! OpenCV `FileStorage` calibration files (YAML, `%YAML:1.0`, `!!opencv-matrix` entries of
//! `{rows, cols, dt, data}`): import.
//!
//! - One camera, as OpenCV's calibration sample writes it: `camera_matrix` (3x3),
//!   `distortion_coefficients` (4 or 5 numbers, `k1 k2 p1 p2 [k3]`; longer rational or
//!   thin-prism vectors are accepted when their extra terms are zero), `image_width`,
//!   `image_height`.
//! - A stereo pair, as `cv::stereoCalibrate`'s results are stored: the first camera's matrix and
//!   distortion as `M1` / `K1` (or `camera_matrix`) and `D1` (or `distortion_coefficients`), the
//!   second's as `M2` / `K2` and `D2`, and `R`, `T` with `x2 = R x1 + T` (the first camera's
//!   coordinates into the second's); `image_width` and `image_height` (both cameras).
//!
//! - One camera as ROS's `camera_calibration_parsers` write a `sensor_msgs/CameraInfo` YAML
//!   (what `camera_calibration` saves): the same `image_width`, `image_height`,
//!   `camera_matrix` and `distortion_coefficients` as plain `{rows, cols, data}` mappings, with
//!   `distortion_model` `plumb_bob` (or `rational_polynomial` with its extra terms zero); other
//!   models (`equidistant`, ...) are refused with the model named. `rectification_matrix` and
//!   `projection_matrix` describe the rectified output ROS's stereo pipeline would make and are
//!   not read (reefmap rectifies itself); a ROS stereo calibration is two such files, whose
//!   relative pose is not imported.
//!
//! The body frame is the first camera's; there is no IMU entry; the medium is not in the file
//! and is taken as air, as for EuRoC's files.

use nalgebra::{Isometry3, Matrix3, Vector3};
use serde_json::{Map, Value};

use super::calib::{CalibratedCamera, Calibration, Medium, isometry_from_row_major};
use super::camera::{Camera, Distortion};
use super::euroc_yaml::{EurocYamlError, describe, parse_yaml_value};

/// Whether `text` looks like an OpenCV calibration: a mapping with `camera_matrix`, `M1` or
/// `K1`.
pub fn is_opencv_calibration(text: &str) -> bool {
    parse_yaml_value(text).is_ok_and(|v| {
        ["camera_matrix", "M1", "K1"]
            .iter()
            .any(|k| v.get(k).is_some_and(Value::is_object))
    })
}

/// The first of `keys` present in `map`.
fn first<'a>(
    map: &'a Map<String, Value>,
    keys: &[&'static str],
) -> Option<(&'static str, &'a Value)> {
    keys.iter()
        .find_map(|k| map.get(*k).filter(|v| !v.is_null()).map(|v| (*k, v)))
}

/// An `!!opencv-matrix` (`{rows, cols, data}`) or a plain list, as `rows x cols` numbers.
fn matrix(
    map: &Map<String, Value>,
    keys: &[&'static str],
    shape: Option<(usize, usize)>,
) -> Result<(&'static str, Vec<f64>), EurocYamlError> {
    let (key, v) = first(map, keys).ok_or(EurocYamlError::MissingKey {
        key: keys[0],
        sensor_type: "an OpenCV calibration".into(),
    })?;
    let wrong = |found: String| EurocYamlError::WrongType {
        key,
        expected: "an opencv-matrix of finite numbers",
        found,
    };
    let (data, dims) = match v {
        Value::Object(m) => {
            let dim = |d: &str| m.get(d).and_then(Value::as_u64).map(|x| x as usize);
            (
                m.get("data").ok_or_else(|| wrong(describe(v)))?,
                dim("rows").zip(dim("cols")),
            )
        }
        Value::Array(_) => (v, None),
        _ => return Err(wrong(describe(v))),
    };
    let numbers: Vec<f64> = data
        .as_array()
        .ok_or_else(|| wrong(describe(data)))?
        .iter()
        .map(|x| x.as_f64().filter(|x| x.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| wrong(describe(data)))?;
    if let Some((r, c)) = dims
        && r * c != numbers.len()
    {
        return Err(EurocYamlError::Invalid {
            key,
            problem: format!("{r}x{c} with {} numbers", numbers.len()),
        });
    }
    if let Some((r, c)) = shape
        && numbers.len() != r * c
    {
        return Err(EurocYamlError::Invalid {
            key,
            problem: format!("expected {r}x{c}, got {} numbers", numbers.len()),
        });
    }
    Ok((key, numbers))
}

fn size(map: &Map<String, Value>, key: &'static str) -> Result<u32, EurocYamlError> {
    let v = map.get(key).ok_or(EurocYamlError::MissingKey {
        key,
        sensor_type: "an OpenCV calibration".into(),
    })?;
    v.as_u64()
        .filter(|&x| x >= 1 && x <= u64::from(u32::MAX))
        .map(|x| x as u32)
        .ok_or_else(|| EurocYamlError::WrongType {
            key,
            expected: "a positive whole number",
            found: describe(v),
        })
}

/// One camera from its matrix and distortion keys.
fn camera(
    map: &Map<String, Value>,
    name: &str,
    matrix_keys: &[&'static str],
    distortion_keys: &[&'static str],
) -> Result<Camera, EurocYamlError> {
    let (k_key, k) = matrix(map, matrix_keys, Some((3, 3)))?;
    let (d_key, d) = matrix(map, distortion_keys, None)?;
    // Rational and thin-prism terms (OpenCV's 8, 12 or 14 coefficients) must be zero.
    let extra_zero = d.get(5..).is_none_or(|e| e.iter().all(|&x| x == 0.0));
    let dist = Distortion::from_coefficients(&d[..d.len().min(5)])
        .filter(|_| extra_zero)
        .ok_or_else(|| EurocYamlError::Unsupported {
            key: d_key,
            value: format!("{d:?}"),
            supported: "k1 k2 p1 p2 [k3] (Brown-Conrady; rational and thin-prism terms zero)",
        })?;
    if k[1] != 0.0 || k[3] != 0.0 || k[6] != 0.0 || k[7] != 0.0 || k[8] != 1.0 {
        return Err(EurocYamlError::Invalid {
            key: k_key,
            problem: format!("{k:?} is not [fx 0 cx; 0 fy cy; 0 0 1] (skew is not supported)"),
        });
    }
    Ok(Camera {
        name: name.to_string(),
        width: size(map, "image_width")?,
        height: size(map, "image_height")?,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        dist,
    })
}

/// Parse an OpenCV calibration (module docs).
///
/// # Errors
/// Invalid YAML, a missing or ill-shaped key (named), a camera matrix with skew, distortion
/// models reefmap does not have, an `R` that is not a rotation.
pub fn parse_opencv_calibration(text: &str) -> Result<Calibration, EurocYamlError> {
    let value = parse_yaml_value(text)?;
    let Value::Object(map) = value else {
        return Err(EurocYamlError::NotAMapping {
            found: describe(&value),
        });
    };
    // ROS CameraInfo: the model the coefficients belong to.
    if let Some(model) = map.get("distortion_model")
        && !matches!(model.as_str(), Some("plumb_bob" | "rational_polynomial"))
    {
        return Err(EurocYamlError::Unsupported {
            key: "distortion_model",
            value: describe(model),
            supported: "plumb_bob, rational_polynomial (extra terms zero)",
        });
    }
    let first_camera = camera(
        &map,
        "cam0",
        &["M1", "K1", "camera_matrix"],
        &["D1", "distortion_coefficients"],
    )?;
    let mut cameras = vec![CalibratedCamera {
        camera: first_camera,
        body_from_cam: Isometry3::identity(),
        rate_hz: None,
    }];
    if first(&map, &["M2", "K2"]).is_some() {
        let second = camera(&map, "cam1", &["M2", "K2"], &["D2"])?;
        let (_, r) = matrix(&map, &["R"], Some((3, 3)))?;
        let (_, t) = matrix(&map, &["T"], Some((3, 1)))?;
        let m = Matrix3::from_row_slice(&r);
        let t = Vector3::new(t[0], t[1], t[2]);
        let row_major = [
            m[(0, 0)],
            m[(0, 1)],
            m[(0, 2)],
            t.x,
            m[(1, 0)],
            m[(1, 1)],
            m[(1, 2)],
            t.y,
            m[(2, 0)],
            m[(2, 1)],
            m[(2, 2)],
            t.z,
            0.0,
            0.0,
            0.0,
            1.0,
        ];
        let cam1_from_cam0 = isometry_from_row_major(&row_major, "R, T")
            .map_err(|source| EurocYamlError::Transform { key: "R", source })?;
        cameras.push(CalibratedCamera {
            camera: second,
            body_from_cam: cam1_from_cam0.inverse(),
            rate_hz: None,
        });
    }
    Ok(Calibration {
        medium: Medium::Air,
        cameras,
        imu: None,
    })
}
