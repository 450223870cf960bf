//! Importer for EuRoC/ASL `sensor.yaml` files (one per sensor folder of a `mav0/` recording).
//!
//! The format is the one of the ETH ASL EuRoC MAV dataset (Burri et al. 2016), written by many
//! tools (OpenCV's `FileStorage`, Kalibr exporters, simulators). A file may start with OpenCV's
//! `%YAML:1.0` directive, which strict YAML 1.2 parsers reject; that line is blanked before
//! parsing (so error line numbers still match the file).
//!
//! Keys read, by `sensor_type`:
//!
//! - `camera`: `T_BS` (`{cols: 4, rows: 4, data: [16 numbers, row-major]}`; a bare list of 16
//!   numbers or a 4x4 nested list is accepted too), `rate_hz`, `resolution: [width, height]`,
//!   `camera_model: pinhole`, `intrinsics: [fu, fv, cu, cv]` (pixels),
//!   `distortion_model: radial-tangential` (also spelt `radtan` or `plumb_bob`), and
//!   `distortion_coefficients: [k1, k2, p1, p2]` or `[k1, k2, p1, p2, k3]` (OpenCV order).
//! - `imu`: `T_BS`, `rate_hz`, `gyroscope_noise_density` (rad/s/√Hz), `gyroscope_random_walk`
//!   (rad/s²/√Hz), `accelerometer_noise_density` (m/s²/√Hz), `accelerometer_random_walk`
//!   (m/s³/√Hz); Kalibr's continuous-time densities.
//! - `orientation` (reefmap's extension for a 3-DOF absolute orientation sensor,
//!   InertiaCube-style, stored in `orient0/`): `T_BS`, `rate_hz`, and optionally
//!   `orientation_noise_rad` (white noise per axis, default [`ImuNoise::default`]'s).
//! - anything else (`visual-inertial` ground truth, `vicon`, `leica`, or a file without
//!   `sensor_type` such as `gt0/sensor.yaml`): [`SensorYaml::Other`], nothing else is checked.
//!
//! Conventions: `T_BS` maps sensor coordinates into the body frame (EuRoC's body is the IMU
//! frame), so it becomes [`CalibratedCamera::body_from_cam`] / [`ImuCalibration::body_from_imu`]
//! unchanged. Keys not listed above (`comment`, `camera_model` extras, a tool's own keys) are
//! ignored: EuRoC files come from many writers. The listed keys are strict: a missing or
//! ill-typed required key is an error naming the key.
//!
//! Limits: only the pinhole camera with radial-tangential (Brown-Conrady) distortion is
//! supported; `equidistant` (fisheye) and other models are rejected with a clear error.

use std::path::Path;

use nalgebra::Isometry3;
use serde_json::Value;

use super::calib::{
    CalibError, CalibratedCamera, Calibration, ImuCalibration, ImuKind, ImuNoise, Medium,
    isometry_from_row_major,
};
use super::camera::{Camera, Distortion};

/// What one `sensor.yaml` describes.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorYaml {
    /// `sensor_type: camera`: intrinsics, distortion, `T_BS` and rate.
    Camera(CalibratedCamera),
    /// `sensor_type: imu` (kind [`ImuKind::GyroAccel`]) or `sensor_type: orientation`
    /// (kind [`ImuKind::Orientation`]). The time offset is 0: EuRoC files carry none.
    Imu(ImuCalibration),
    /// Any other sensor (ground truth, motion capture); `None` when the key is absent.
    Other { sensor_type: Option<String> },
}

/// Errors reading a `sensor.yaml`. The file's path is added by the caller.
#[derive(Debug, thiserror::Error)]
pub enum EurocYamlError {
    #[error("cannot read: {source}")]
    Io {
        #[source]
        source: std::io::Error,
    },
    #[error("invalid YAML: {message}")]
    Syntax { message: String },
    #[error("expected a mapping of keys at the top level, found {found}")]
    NotAMapping { found: String },
    #[error("missing key `{key}` (needed for sensor_type {sensor_type})")]
    MissingKey {
        key: &'static str,
        sensor_type: String,
    },
    #[error("key `{key}`: expected {expected}, found {found}")]
    WrongType {
        key: &'static str,
        expected: &'static str,
        found: String,
    },
    #[error("key `{key}`: {value:?} is not supported (supported: {supported})")]
    Unsupported {
        key: &'static str,
        value: String,
        supported: &'static str,
    },
    #[error("key `{key}`: {problem}")]
    Invalid { key: &'static str, problem: String },
    #[error("key `{key}`: {source}")]
    Transform {
        key: &'static str,
        #[source]
        source: CalibError,
    },
}

/// Read and parse a `sensor.yaml`; `name` becomes the camera's name (e.g. `cam0`).
///
/// # Errors
/// [`EurocYamlError::Io`] when the file cannot be read, else as [`parse_sensor_yaml`].
///
/// # Example
/// ```no_run
/// use reefmap::rig::euroc_yaml::{read_sensor_yaml, SensorYaml};
/// let yaml = read_sensor_yaml("mav0/cam0/sensor.yaml".as_ref(), "cam0")?;
/// if let SensorYaml::Camera(cam) = yaml {
///     println!("fx = {}", cam.camera.fx);
/// }
/// # Ok::<(), reefmap::rig::euroc_yaml::EurocYamlError>(())
/// ```
pub fn read_sensor_yaml(path: &Path, name: &str) -> Result<SensorYaml, EurocYamlError> {
    let text = std::fs::read_to_string(path).map_err(|source| EurocYamlError::Io { source })?;
    parse_sensor_yaml(&text, name)
}

/// Parse the text of a `sensor.yaml`; `name` becomes the camera's name (e.g. `cam0`).
///
/// # Errors
/// [`EurocYamlError::Syntax`] for invalid YAML, [`EurocYamlError::MissingKey`] /
/// [`EurocYamlError::WrongType`] for a required key that is absent or of the wrong type,
/// [`EurocYamlError::Unsupported`] for a camera or distortion model other than pinhole /
/// radial-tangential, [`EurocYamlError::Transform`] for a `T_BS` that is not rigid,
/// [`EurocYamlError::Invalid`] for values out of range (non-positive focal length or rate,
/// negative noise density, zero image size).
///
/// # Example
/// ```
/// use reefmap::rig::euroc_yaml::{parse_sensor_yaml, SensorYaml};
/// let text = "%YAML:1.0\nsensor_type: imu\nT_BS: {cols: 4, rows: 4, data: \
///   [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\nrate_hz: 200\n\
///   gyroscope_noise_density: 1.6968e-04\ngyroscope_random_walk: 1.9393e-05\n\
///   accelerometer_noise_density: 2.0e-3\naccelerometer_random_walk: 3.0e-3\n";
/// let SensorYaml::Imu(imu) = parse_sensor_yaml(text, "imu0")? else { panic!() };
/// assert_eq!(imu.rate_hz, 200.0);
/// # Ok::<(), reefmap::rig::euroc_yaml::EurocYamlError>(())
/// ```
pub fn parse_sensor_yaml(text: &str, name: &str) -> Result<SensorYaml, EurocYamlError> {
    let value = parse_yaml_value(text)?;
    let map = match value {
        Value::Object(map) => map,
        // An empty file says nothing: treat it as an unknown sensor.
        Value::Null => return Ok(SensorYaml::Other { sensor_type: None }),
        other => {
            return Err(EurocYamlError::NotAMapping {
                found: describe(&other),
            });
        }
    };
    let keys = Keys {
        map: &map,
        label: None,
    };
    let sensor_type = match map.get("sensor_type") {
        None | Some(Value::Null) => None,
        Some(Value::String(s)) => Some(s.trim().to_string()),
        Some(other) => {
            return Err(EurocYamlError::WrongType {
                key: "sensor_type",
                expected: "a string",
                found: describe(other),
            });
        }
    };
    match sensor_type.as_deref() {
        Some("camera") => parse_camera(&keys, name).map(SensorYaml::Camera),
        Some("imu") => parse_imu(&keys, ImuKind::GyroAccel).map(SensorYaml::Imu),
        Some("orientation") => parse_imu(&keys, ImuKind::Orientation).map(SensorYaml::Imu),
        _ => Ok(SensorYaml::Other { sensor_type }),
    }
}

/// Strip OpenCV's `%YAML:1.0` directive (keeping line numbers) and parse to a generic value.
pub(super) fn parse_yaml_value(text: &str) -> Result<Value, EurocYamlError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let cleaned: String = text
        .lines()
        .map(|line| {
            if line.trim_start().starts_with("%YAML") {
                ""
            } else {
                line
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    serde_saphyr::from_str::<Value>(&cleaned).map_err(|e| EurocYamlError::Syntax {
        message: first_line(&e.to_string()),
    })
}

/// The first line of a (multi-line, with source excerpt) parser message, without `error: `.
fn first_line(message: &str) -> String {
    let line = message.lines().next().unwrap_or_default().trim();
    line.strip_prefix("error: ").unwrap_or(line).to_string()
}

pub(super) fn describe(v: &Value) -> String {
    match v {
        Value::Null => "nothing (null)".to_string(),
        Value::Bool(b) => format!("the boolean {b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) => format!("the string {s:?}"),
        Value::Array(a) => format!("a list of {} items", a.len()),
        Value::Object(_) => "a mapping".to_string(),
    }
}

/// Typed access to the required keys of one sensor file (or of one camera of a Kalibr
/// camchain: `label` names it in errors).
pub(super) struct Keys<'a> {
    pub(super) map: &'a serde_json::Map<String, Value>,
    pub(super) label: Option<&'a str>,
}

impl Keys<'_> {
    fn sensor_type(&self) -> String {
        if let Some(label) = self.label {
            return label.to_string();
        }
        self.map
            .get("sensor_type")
            .and_then(Value::as_str)
            .unwrap_or("?")
            .to_string()
    }

    pub(super) fn required(&self, key: &'static str) -> Result<&Value, EurocYamlError> {
        match self.map.get(key) {
            Some(Value::Null) | None => Err(EurocYamlError::MissingKey {
                key,
                sensor_type: self.sensor_type(),
            }),
            Some(v) => Ok(v),
        }
    }

    pub(super) fn number(&self, key: &'static str) -> Result<f64, EurocYamlError> {
        let v = self.required(key)?;
        number_of(v).ok_or_else(|| EurocYamlError::WrongType {
            key,
            expected: "a finite number",
            found: describe(v),
        })
    }

    pub(super) fn optional_number(&self, key: &'static str) -> Result<Option<f64>, EurocYamlError> {
        match self.map.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(_) => self.number(key).map(Some),
        }
    }

    pub(super) fn string(&self, key: &'static str) -> Result<String, EurocYamlError> {
        let v = self.required(key)?;
        v.as_str()
            .map(|s| s.trim().to_string())
            .ok_or_else(|| EurocYamlError::WrongType {
                key,
                expected: "a string",
                found: describe(v),
            })
    }

    pub(super) fn numbers(&self, key: &'static str) -> Result<Vec<f64>, EurocYamlError> {
        let v = self.required(key)?;
        let wrong = || EurocYamlError::WrongType {
            key,
            expected: "a list of finite numbers",
            found: describe(v),
        };
        let items = v.as_array().ok_or_else(wrong)?;
        items
            .iter()
            .map(|item| number_of(item).ok_or_else(wrong))
            .collect()
    }

    /// `T_BS` as 16 row-major numbers: `{rows: 4, cols: 4, data: [16]}`, `[16]` or `[[4]; 4]`.
    pub(super) fn transform(&self, key: &'static str) -> Result<Isometry3<f64>, EurocYamlError> {
        let v = self.required(key)?;
        let wrong = || EurocYamlError::WrongType {
            key,
            expected: "a 4x4 matrix ({rows: 4, cols: 4, data: [16 numbers]})",
            found: describe(v),
        };
        let data: Vec<f64> = match v {
            Value::Object(m) => {
                for dim in ["rows", "cols"] {
                    if let Some(d) = m.get(dim)
                        && d.as_f64() != Some(4.0)
                    {
                        return Err(EurocYamlError::Invalid {
                            key,
                            problem: format!("{dim} is {d}, expected 4"),
                        });
                    }
                }
                let data = m.get("data").and_then(Value::as_array).ok_or_else(wrong)?;
                data.iter()
                    .map(|x| number_of(x).ok_or_else(wrong))
                    .collect::<Result<_, _>>()?
            }
            Value::Array(rows) if rows.iter().all(Value::is_array) => {
                if rows.len() != 4 {
                    return Err(wrong());
                }
                let mut out = Vec::with_capacity(16);
                for row in rows {
                    let row = row.as_array().ok_or_else(wrong)?;
                    if row.len() != 4 {
                        return Err(wrong());
                    }
                    for x in row {
                        out.push(number_of(x).ok_or_else(wrong)?);
                    }
                }
                out
            }
            Value::Array(items) => items
                .iter()
                .map(|x| number_of(x).ok_or_else(wrong))
                .collect::<Result<_, _>>()?,
            _ => return Err(wrong()),
        };
        isometry_from_row_major(&data, key)
            .map_err(|source| EurocYamlError::Transform { key, source })
    }
}

fn number_of(v: &Value) -> Option<f64> {
    v.as_f64().filter(|x| x.is_finite())
}

fn parse_camera(keys: &Keys<'_>, name: &str) -> Result<CalibratedCamera, EurocYamlError> {
    let body_from_cam = keys.transform("T_BS")?;
    let rate_hz = keys.number("rate_hz")?;
    if rate_hz <= 0.0 {
        return Err(EurocYamlError::Invalid {
            key: "rate_hz",
            problem: format!("{rate_hz} Hz must be positive"),
        });
    }
    Ok(CalibratedCamera {
        camera: pinhole(keys, name, "distortion_coefficients")?,
        body_from_cam,
        rate_hz: Some(rate_hz),
    })
}

/// A pinhole camera with radial-tangential distortion: `resolution`, `camera_model`,
/// `intrinsics`, `distortion_model` and the coefficients under `coefficients_key` (EuRoC's
/// `distortion_coefficients`, Kalibr's `distortion_coeffs`).
pub(super) fn pinhole(
    keys: &Keys<'_>,
    name: &str,
    coefficients_key: &'static str,
) -> Result<Camera, EurocYamlError> {
    let resolution = keys.numbers("resolution")?;
    let [w, h] = resolution[..] else {
        return Err(EurocYamlError::Invalid {
            key: "resolution",
            problem: format!("expected [width, height], got {} numbers", resolution.len()),
        });
    };
    let size = |v: f64| (v >= 1.0 && v.fract() == 0.0 && v <= f64::from(u32::MAX)).then_some(v);
    let (Some(w), Some(h)) = (size(w), size(h)) else {
        return Err(EurocYamlError::Invalid {
            key: "resolution",
            problem: format!("[{w}, {h}] must be positive whole numbers"),
        });
    };

    let model = keys.string("camera_model")?;
    if model != "pinhole" {
        return Err(EurocYamlError::Unsupported {
            key: "camera_model",
            value: model,
            supported: "pinhole",
        });
    }
    let intrinsics = keys.numbers("intrinsics")?;
    let [fx, fy, cx, cy] = intrinsics[..] else {
        return Err(EurocYamlError::Invalid {
            key: "intrinsics",
            problem: format!(
                "expected [fu, fv, cu, cv], got {} numbers",
                intrinsics.len()
            ),
        });
    };

    let dist_model = keys.string("distortion_model")?;
    if !matches!(
        dist_model.as_str(),
        "radial-tangential" | "radtan" | "plumb_bob"
    ) {
        return Err(EurocYamlError::Unsupported {
            key: "distortion_model",
            value: dist_model,
            supported: "radial-tangential (radtan, plumb_bob)",
        });
    }
    let coeffs = keys.numbers(coefficients_key)?;
    let dist = Distortion::from_coefficients(&coeffs).ok_or_else(|| EurocYamlError::Invalid {
        key: coefficients_key,
        problem: format!(
            "expected [k1, k2, p1, p2] or [k1, k2, p1, p2, k3], got {} numbers",
            coeffs.len()
        ),
    })?;

    let camera = Camera {
        name: name.to_string(),
        width: w as u32,
        height: h as u32,
        fx,
        fy,
        cx,
        cy,
        dist,
    };
    // Reuse the calibration checks (positive focal lengths, finite values).
    Calibration {
        medium: Medium::Air,
        cameras: vec![CalibratedCamera {
            camera: camera.clone(),
            body_from_cam: Isometry3::identity(),
            rate_hz: None,
        }],
        imu: None,
    }
    .validate()
    .map_err(|source| EurocYamlError::Invalid {
        key: "intrinsics",
        problem: source.to_string(),
    })?;
    Ok(camera)
}

fn parse_imu(keys: &Keys<'_>, kind: ImuKind) -> Result<ImuCalibration, EurocYamlError> {
    let body_from_imu = keys.transform("T_BS")?;
    let rate_hz = keys.number("rate_hz")?;
    if rate_hz <= 0.0 {
        return Err(EurocYamlError::Invalid {
            key: "rate_hz",
            problem: format!("{rate_hz} Hz must be positive"),
        });
    }
    let defaults = ImuNoise::default();
    let noise = match kind {
        ImuKind::GyroAccel => ImuNoise {
            gyro_noise_density_rad_s_sqrt_hz: non_negative(keys, "gyroscope_noise_density")?,
            gyro_random_walk_rad_s2_sqrt_hz: non_negative(keys, "gyroscope_random_walk")?,
            accel_noise_density_m_s2_sqrt_hz: non_negative(keys, "accelerometer_noise_density")?,
            accel_random_walk_m_s3_sqrt_hz: non_negative(keys, "accelerometer_random_walk")?,
            orientation_noise_rad: defaults.orientation_noise_rad,
        },
        ImuKind::Orientation => ImuNoise {
            orientation_noise_rad: match keys.optional_number("orientation_noise_rad")? {
                Some(v) if v < 0.0 => {
                    return Err(EurocYamlError::Invalid {
                        key: "orientation_noise_rad",
                        problem: format!("{v} must not be negative"),
                    });
                }
                Some(v) => v,
                None => defaults.orientation_noise_rad,
            },
            ..defaults
        },
    };
    Ok(ImuCalibration {
        kind,
        body_from_imu,
        rate_hz,
        noise,
        time_offset_ns: 0,
    })
}

fn non_negative(keys: &Keys<'_>, key: &'static str) -> Result<f64, EurocYamlError> {
    let v = keys.number(key)?;
    if v < 0.0 {
        return Err(EurocYamlError::Invalid {
            key,
            problem: format!("{v} must not be negative"),
        });
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    const CAM0: &str = "%YAML:1.0
# General sensor definitions.
sensor_type: camera
comment: VI-Sensor cam0 (MT9M034)

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975,
         0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768,
        -0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949,
         0.0, 0.0, 0.0, 1.0]

# Camera specific definitions.
rate_hz: 20
resolution: [752, 480]
camera_model: pinhole
intrinsics: [458.654, 457.296, 367.215, 248.375] #fu, fv, cu, cv
distortion_model: radial-tangential
distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]
";

    const IMU0: &str = "%YAML:1.0
sensor_type: imu
comment: VI-Sensor IMU (ADIS16448)
T_BS:
  cols: 4
  rows: 4
  data: [1.0, 0.0, 0.0, 0.0,
         0.0, 1.0, 0.0, 0.0,
         0.0, 0.0, 1.0, 0.0,
         0.0, 0.0, 0.0, 1.0]
rate_hz: 200
gyroscope_noise_density: 1.6968e-04     # [ rad / s / sqrt(Hz) ]
gyroscope_random_walk: 1.9393e-05       # [ rad / s^2 / sqrt(Hz) ]
accelerometer_noise_density: 2.0000e-3  # [ m / s^2 / sqrt(Hz) ]
accelerometer_random_walk: 3.0000e-3    # [ m / s^3 / sqrt(Hz) ]
";

    fn camera(text: &str) -> CalibratedCamera {
        match parse_sensor_yaml(text, "cam0") {
            Ok(SensorYaml::Camera(c)) => c,
            other => panic!("expected a camera, got {other:?}"),
        }
    }

    #[test]
    fn euroc_camera_with_opencv_directive() {
        let cam = camera(CAM0);
        let c = &cam.camera;
        assert_eq!(c.name, "cam0");
        assert_eq!((c.width, c.height), (752, 480));
        assert_eq!(
            (c.fx, c.fy, c.cx, c.cy),
            (458.654, 457.296, 367.215, 248.375)
        );
        assert_eq!(
            <[f64; 5]>::from(c.dist),
            [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
        );
        assert_eq!(cam.rate_hz, Some(20.0));
        let t = cam.body_from_cam.translation.vector;
        assert!((t.x + 0.0216401454975).abs() < 1e-12);
        assert!((t.y + 0.064676986768).abs() < 1e-12);
        assert!((t.z - 0.00981073058949).abs() < 1e-12);
        let m = cam.body_from_cam.to_homogeneous();
        assert!((m[(0, 1)] + 0.999880929698).abs() < 1e-6);
        assert!((m[(1, 0)] - 0.999557249008).abs() < 1e-6);
    }

    #[test]
    fn euroc_imu() {
        let Ok(SensorYaml::Imu(imu)) = parse_sensor_yaml(IMU0, "imu0") else {
            panic!("not an IMU");
        };
        assert_eq!(imu.kind, ImuKind::GyroAccel);
        assert_eq!(imu.rate_hz, 200.0);
        assert_eq!(imu.noise.gyro_noise_density_rad_s_sqrt_hz, 1.6968e-4);
        assert_eq!(imu.noise.gyro_random_walk_rad_s2_sqrt_hz, 1.9393e-5);
        assert_eq!(imu.noise.accel_noise_density_m_s2_sqrt_hz, 2.0e-3);
        assert_eq!(imu.noise.accel_random_walk_m_s3_sqrt_hz, 3.0e-3);
        assert_eq!(imu.body_from_imu, Isometry3::identity());
        assert_eq!(imu.time_offset_ns, 0);
    }

    #[test]
    fn orientation_extension_defaults_its_noise() {
        let text =
            "sensor_type: orientation\nT_BS: [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\nrate_hz: 100\n";
        let Ok(SensorYaml::Imu(imu)) = parse_sensor_yaml(text, "orient0") else {
            panic!("not an orientation sensor");
        };
        assert_eq!(imu.kind, ImuKind::Orientation);
        assert_eq!(imu.noise, ImuNoise::default());
    }

    #[test]
    fn five_coefficients_and_plumb_bob_and_nested_matrix() {
        let text = CAM0
            .replace("radial-tangential", "plumb_bob")
            .replace("1.76187114e-05]", "1.76187114e-05, 0.001]");
        assert_eq!(camera(&text).camera.dist.k3, 0.001);
        let nested = "sensor_type: camera\nT_BS: [[1,0,0,0.1],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n\
            rate_hz: 10\nresolution: [640, 480]\ncamera_model: pinhole\n\
            intrinsics: [500, 500, 320, 240]\ndistortion_model: radtan\n\
            distortion_coefficients: [0, 0, 0, 0]\nextra_tool_key: {a: 1}\n";
        assert_eq!(camera(nested).body_from_cam.translation.vector.x, 0.1);
    }

    #[test]
    fn other_sensor_types_are_tolerated() {
        let gt =
            "%YAML:1.0\n# Trivial pose for sensor\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1.0]\n";
        assert_eq!(
            parse_sensor_yaml(gt, "gt0").ok(),
            Some(SensorYaml::Other { sensor_type: None })
        );
        let vi = "sensor_type: visual-inertial\ncomment: batch solution\n";
        assert_eq!(
            parse_sensor_yaml(vi, "state_groundtruth_estimate0").ok(),
            Some(SensorYaml::Other {
                sensor_type: Some("visual-inertial".to_string())
            })
        );
        assert!(matches!(
            parse_sensor_yaml("", "x"),
            Ok(SensorYaml::Other { sensor_type: None })
        ));
    }

    #[test]
    fn missing_and_ill_typed_keys_are_named() {
        let missing = CAM0.replace("rate_hz: 20\n", "");
        let err = parse_sensor_yaml(&missing, "cam0").unwrap_err();
        assert!(matches!(
            err,
            EurocYamlError::MissingKey { key: "rate_hz", .. }
        ));
        assert!(err.to_string().contains("rate_hz"), "{err}");

        let typed = CAM0.replace("[752, 480]", "wide");
        let err = parse_sensor_yaml(&typed, "cam0").unwrap_err();
        assert!(matches!(
            err,
            EurocYamlError::WrongType {
                key: "resolution",
                ..
            }
        ));

        let short = CAM0.replace("[458.654, 457.296, 367.215, 248.375]", "[458.654, 457.296]");
        let err = parse_sensor_yaml(&short, "cam0").unwrap_err();
        assert!(matches!(
            err,
            EurocYamlError::Invalid {
                key: "intrinsics",
                ..
            }
        ));

        let noise = IMU0.replace(
            "gyroscope_random_walk: 1.9393e-05",
            "gyroscope_random_walk: x",
        );
        let err = parse_sensor_yaml(&noise, "imu0").unwrap_err();
        assert!(matches!(
            err,
            EurocYamlError::WrongType {
                key: "gyroscope_random_walk",
                ..
            }
        ));
    }

    #[test]
    fn unsupported_models_are_rejected() {
        let fisheye = CAM0.replace("radial-tangential", "equidistant");
        let err = parse_sensor_yaml(&fisheye, "cam0").unwrap_err();
        assert!(matches!(
            err,
            EurocYamlError::Unsupported {
                key: "distortion_model",
                ..
            }
        ));
        assert!(err.to_string().contains("equidistant"), "{err}");
        let omni = CAM0.replace("camera_model: pinhole", "camera_model: omni");
        assert!(matches!(
            parse_sensor_yaml(&omni, "cam0"),
            Err(EurocYamlError::Unsupported {
                key: "camera_model",
                ..
            })
        ));
    }

    #[test]
    fn bad_transform_and_bad_values() {
        let scaled = CAM0.replace("0.0148655429818, -0.999880929698", "2.0, -0.999880929698");
        assert!(matches!(
            parse_sensor_yaml(&scaled, "cam0"),
            Err(EurocYamlError::Transform { key: "T_BS", .. })
        ));
        let rows = CAM0.replace("rows: 4", "rows: 3");
        assert!(matches!(
            parse_sensor_yaml(&rows, "cam0"),
            Err(EurocYamlError::Invalid { key: "T_BS", .. })
        ));
        let fx = CAM0.replace("[458.654,", "[-458.654,");
        assert!(matches!(
            parse_sensor_yaml(&fx, "cam0"),
            Err(EurocYamlError::Invalid { .. })
        ));
        let rate = IMU0.replace("rate_hz: 200", "rate_hz: 0");
        assert!(matches!(
            parse_sensor_yaml(&rate, "imu0"),
            Err(EurocYamlError::Invalid { key: "rate_hz", .. })
        ));
    }

    #[test]
    fn syntax_errors_are_one_line_with_the_file_line() {
        let err = parse_sensor_yaml(
            "%YAML:1.0\nsensor_type: camera\nT_BS: [1, 2\nrate_hz: 3\n",
            "c",
        )
        .unwrap_err();
        let EurocYamlError::Syntax { message } = &err else {
            panic!("expected a syntax error, got {err:?}");
        };
        assert!(!message.contains('\n'));
        assert!(message.contains("line"), "{message}");
        assert!(matches!(
            parse_sensor_yaml("- 1\n- 2\n", "c"),
            Err(EurocYamlError::NotAMapping { .. })
        ));
    }
}
