//! Calibration: intrinsics, distortion and extrinsics of every camera, the IMU's extrinsic,
//! noise and time offset, and the medium the rig was calibrated in.
//!
//! The file format (`calib/*.yaml`) is reefmap's own and strict: unknown keys are an error.
//! Extrinsics are 4x4 row-major `T_body_<sensor>` matrices mapping sensor coordinates into the
//! body frame (EuRoC's `T_BS`). The IMU time offset follows Kalibr: `t_imu = t_cam + time_offset_s`.
//!
//! Which camera pairs are horizontal or vertical follows from the extrinsics
//! ([`Calibration::pair_geometry`]), never from names.

use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::camera::Camera;

/// Errors reading or checking a calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibError {
    #[error("cannot read: {0}")]
    Io(#[from] std::io::Error),
    #[error("invalid calibration YAML: {0}")]
    Yaml(String),
    #[error("{what}: not a rigid transform (rotation error {error:.2e}, last row {last_row:?})")]
    NotRigid {
        what: String,
        error: f64,
        last_row: [f64; 4],
    },
    #[error("camera {name}: {problem}")]
    BadCamera { name: String, problem: String },
    #[error("calibration has no cameras")]
    NoCameras,
    #[error("{0}")]
    Invalid(String),
}

/// Where the rig was calibrated: refraction at a flat port changes the intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Medium {
    #[default]
    Water,
    Air,
}

/// One camera with its extrinsic.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibratedCamera {
    pub camera: Camera,
    /// Maps camera coordinates into the body frame (EuRoC `T_BS`).
    pub body_from_cam: Isometry3<f64>,
    /// Frame rate, when the calibration or recording says.
    pub rate_hz: Option<f64>,
}

/// What kind of inertial sensor the rig carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImuKind {
    /// 6-DOF: gyroscope and accelerometer.
    #[default]
    GyroAccel,
    /// 3-DOF absolute orientation sensor (InertiaCube-style).
    Orientation,
}

/// Continuous-time noise densities (Kalibr / EuRoC `sensor.yaml` conventions).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuNoise {
    pub gyro_noise_density_rad_s_sqrt_hz: f64,
    pub gyro_random_walk_rad_s2_sqrt_hz: f64,
    pub accel_noise_density_m_s2_sqrt_hz: f64,
    pub accel_random_walk_m_s3_sqrt_hz: f64,
    /// White noise of a 3-DOF orientation sensor's output, per axis.
    pub orientation_noise_rad: f64,
}

impl Default for ImuNoise {
    /// The ADIS16448 of the EuRoC VI-sensor.
    fn default() -> Self {
        Self {
            gyro_noise_density_rad_s_sqrt_hz: 1.6968e-4,
            gyro_random_walk_rad_s2_sqrt_hz: 1.9393e-5,
            accel_noise_density_m_s2_sqrt_hz: 2.0e-3,
            accel_random_walk_m_s3_sqrt_hz: 3.0e-3,
            orientation_noise_rad: 0.2_f64.to_radians(),
        }
    }
}

/// The IMU: extrinsic, rate, noise and time offset.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuCalibration {
    pub kind: ImuKind,
    /// Maps IMU coordinates into the body frame (identity when the body is the IMU).
    pub body_from_imu: Isometry3<f64>,
    pub rate_hz: f64,
    pub noise: ImuNoise,
    /// `t_imu = t_cam + time_offset_ns` (Kalibr's `timeshift_cam_imu`).
    pub time_offset_ns: i64,
}

/// A whole rig's calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    pub medium: Medium,
    /// cam0 first: the reference camera.
    pub cameras: Vec<CalibratedCamera>,
    pub imu: Option<ImuCalibration>,
}

/// How a second camera sits relative to the reference camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PairOrientation {
    /// Baseline mostly along the reference camera's x axis: horizontal epipolar lines.
    Horizontal,
    /// Baseline mostly along the reference camera's y axis: vertical epipolar lines.
    Vertical,
    /// Baseline mostly along the optical axis: no useful stereo.
    Axial,
}

/// Geometry of the pair (reference camera, `other`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairGeometry {
    pub other: usize,
    pub orientation: PairOrientation,
    pub baseline_m: f64,
    /// The other camera's centre in the reference camera's frame.
    pub other_centre_in_ref: Vector3<f64>,
}

impl Calibration {
    /// Where camera `other` sits relative to camera `reference`, from the extrinsics alone.
    ///
    /// # Errors
    /// [`CalibError::Invalid`] when either index is out of range or they are equal.
    pub fn pair_geometry(
        &self,
        reference: usize,
        other: usize,
    ) -> Result<PairGeometry, CalibError> {
        if reference == other || reference >= self.cameras.len() || other >= self.cameras.len() {
            return Err(CalibError::Invalid(format!(
                "no camera pair ({reference}, {other}) in a rig of {} cameras",
                self.cameras.len()
            )));
        }
        let ref_from_other =
            self.cameras[reference].body_from_cam.inverse() * self.cameras[other].body_from_cam;
        let c = ref_from_other.translation.vector;
        let (ax, ay, az) = (c.x.abs(), c.y.abs(), c.z.abs());
        let orientation = if ax >= ay && ax >= az {
            PairOrientation::Horizontal
        } else if ay >= az {
            PairOrientation::Vertical
        } else {
            PairOrientation::Axial
        };
        Ok(PairGeometry {
            other,
            orientation,
            baseline_m: c.norm(),
            other_centre_in_ref: c,
        })
    }

    /// Every camera paired with cam0, with its orientation.
    pub fn pairs_with_reference(&self) -> Vec<PairGeometry> {
        (1..self.cameras.len())
            .filter_map(|i| self.pair_geometry(0, i).ok())
            .collect()
    }

    /// Check intrinsics and extrinsics.
    ///
    /// # Errors
    /// The first problem found.
    pub fn validate(&self) -> Result<(), CalibError> {
        if self.cameras.is_empty() {
            return Err(CalibError::NoCameras);
        }
        for cam in &self.cameras {
            let c = &cam.camera;
            let bad = |problem: String| CalibError::BadCamera {
                name: c.name.clone(),
                problem,
            };
            if c.width == 0 || c.height == 0 {
                return Err(bad(format!("image size {}x{}", c.width, c.height)));
            }
            for (key, v) in [("fx", c.fx), ("fy", c.fy)] {
                if !(v.is_finite() && v > 0.0) {
                    return Err(bad(format!("{key} = {v} must be positive")));
                }
            }
            for (key, v) in [("cx", c.cx), ("cy", c.cy)] {
                if !v.is_finite() {
                    return Err(bad(format!("{key} = {v} must be finite")));
                }
            }
            let d: [f64; 5] = c.dist.into();
            if d.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("distortion {d:?} must be finite")));
            }
        }
        if let Some(imu) = &self.imu
            && !(imu.rate_hz.is_finite() && imu.rate_hz > 0.0)
        {
            return Err(CalibError::Invalid(format!(
                "IMU rate {} Hz must be positive",
                imu.rate_hz
            )));
        }
        Ok(())
    }

    /// Read a calibration in any format reefmap imports: an OpenCV `FileStorage` file (detected
    /// by its `camera_matrix`, `M1` or `K1`, see [`super::opencv_yaml`]), a Kalibr camchain
    /// (detected by its `cam0` entry; with Kalibr's `imu.yaml` where it sits beside a
    /// `camchain-imucam.yaml`, see [`super::kalibr`]) or reefmap's own file.
    ///
    /// # Errors
    /// As [`Self::from_yaml_file`], or the camchain's problem.
    pub fn from_file(path: &Path) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path)?;
        if super::opencv_yaml::is_opencv_calibration(&text) {
            let calib = super::opencv_yaml::parse_opencv_calibration(&text)
                .map_err(|e| CalibError::Invalid(format!("OpenCV calibration: {e}")))?;
            calib.validate()?;
            return Ok(calib);
        }
        if !super::kalibr::is_camchain(&text) {
            return Self::from_yaml_str(&text);
        }
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default();
        let imu_path = name
            .contains("camchain-imucam")
            .then(|| path.with_file_name(name.replace("camchain-imucam", "imu")));
        let imu_text = match imu_path.filter(|p| p.is_file()) {
            Some(p) => Some(std::fs::read_to_string(p)?),
            None => None,
        };
        let calib = super::kalibr::parse_camchain(&text, imu_text.as_deref())
            .map_err(|e| CalibError::Invalid(format!("Kalibr camchain: {e}")))?;
        calib.validate()?;
        Ok(calib)
    }

    /// Read a reefmap calibration file.
    ///
    /// # Errors
    /// I/O, YAML syntax, unknown keys, non-rigid extrinsics, invalid intrinsics.
    pub fn from_yaml_file(path: &Path) -> Result<Self, CalibError> {
        Self::from_yaml_str(&std::fs::read_to_string(path)?)
    }

    /// Parse a reefmap calibration file's text.
    ///
    /// # Errors
    /// As [`Calibration::from_yaml_file`].
    pub fn from_yaml_str(text: &str) -> Result<Self, CalibError> {
        let file: CalibFile =
            serde_saphyr::from_str(text).map_err(|e| CalibError::Yaml(e.to_string()))?;
        let cameras = file
            .cameras
            .into_iter()
            .map(|c| {
                Ok(CalibratedCamera {
                    body_from_cam: isometry_from_row_major(&c.T_body_cam, &c.name)?,
                    rate_hz: c.rate_hz,
                    camera: Camera {
                        name: c.name,
                        width: c.width,
                        height: c.height,
                        fx: c.fx,
                        fy: c.fy,
                        cx: c.cx,
                        cy: c.cy,
                        dist: c.dist,
                    },
                })
            })
            .collect::<Result<Vec<_>, CalibError>>()?;
        let imu = file
            .imu
            .map(|i| {
                Ok::<_, CalibError>(ImuCalibration {
                    kind: i.kind,
                    body_from_imu: isometry_from_row_major(&i.T_body_imu, "imu")?,
                    rate_hz: i.rate_hz,
                    noise: i.noise,
                    time_offset_ns: (i.time_offset_s * 1e9).round() as i64,
                })
            })
            .transpose()?;
        let calib = Self {
            medium: file.medium,
            cameras,
            imu,
        };
        calib.validate()?;
        Ok(calib)
    }

    /// Write as a reefmap calibration file.
    pub fn to_yaml_string(&self) -> String {
        let file = CalibFile {
            medium: self.medium,
            cameras: self
                .cameras
                .iter()
                .map(|c| CameraEntry {
                    name: c.camera.name.clone(),
                    width: c.camera.width,
                    height: c.camera.height,
                    fx: c.camera.fx,
                    fy: c.camera.fy,
                    cx: c.camera.cx,
                    cy: c.camera.cy,
                    dist: c.camera.dist,
                    rate_hz: c.rate_hz,
                    T_body_cam: row_major_from_isometry(&c.body_from_cam),
                })
                .collect(),
            imu: self.imu.as_ref().map(|i| ImuEntry {
                kind: i.kind,
                T_body_imu: row_major_from_isometry(&i.body_from_imu),
                rate_hz: i.rate_hz,
                noise: i.noise,
                time_offset_s: i.time_offset_ns as f64 * 1e-9,
            }),
        };
        let mut text = String::from("# reefmap calibration\n");
        text.push_str(&serde_saphyr::to_string(&file).unwrap_or_default());
        text
    }
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CalibFile {
    #[serde(default)]
    medium: Medium,
    cameras: Vec<CameraEntry>,
    #[serde(default)]
    imu: Option<ImuEntry>,
}

#[allow(non_snake_case)]
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct CameraEntry {
    name: String,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    dist: super::camera::Distortion,
    #[serde(default)]
    rate_hz: Option<f64>,
    T_body_cam: Vec<f64>,
}

#[allow(non_snake_case)]
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ImuEntry {
    #[serde(default)]
    kind: ImuKind,
    T_body_imu: Vec<f64>,
    rate_hz: f64,
    #[serde(default)]
    noise: ImuNoise,
    #[serde(default)]
    time_offset_s: f64,
}

/// A 4x4 row-major rigid transform (16 numbers) as an isometry.
///
/// # Errors
/// [`CalibError::NotRigid`] when the matrix has the wrong size, a rotation block that is not
/// orthonormal with det +1 (to 1e-6), or a last row other than `0 0 0 1`.
pub fn isometry_from_row_major(m: &[f64], what: &str) -> Result<Isometry3<f64>, CalibError> {
    if m.len() != 16 {
        return Err(CalibError::Invalid(format!(
            "{what}: a 4x4 transform needs 16 numbers, got {}",
            m.len()
        )));
    }
    let mat = Matrix4::from_row_slice(m);
    let rot: Matrix3<f64> = mat.fixed_view::<3, 3>(0, 0).into_owned();
    let last_row = [m[12], m[13], m[14], m[15]];
    let orth_error = (rot.transpose() * rot - Matrix3::identity()).abs().max();
    let det = rot.determinant();
    let row_ok = last_row[..3].iter().all(|v| v.abs() < 1e-9) && (last_row[3] - 1.0).abs() < 1e-9;
    if !m.iter().all(|v| v.is_finite()) || orth_error > 1e-6 || (det - 1.0).abs() > 1e-6 || !row_ok
    {
        return Err(CalibError::NotRigid {
            what: what.to_string(),
            error: orth_error.max((det - 1.0).abs()),
            last_row,
        });
    }
    // Re-orthonormalise the (already nearly orthonormal) block so the isometry is exact.
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&rot));
    Ok(Isometry3::from_parts(
        Translation3::new(m[3], m[7], m[11]),
        rotation,
    ))
}

/// An isometry as 16 row-major numbers.
pub fn row_major_from_isometry(iso: &Isometry3<f64>) -> Vec<f64> {
    let m = iso.to_homogeneous();
    (0..4)
        .flat_map(|r| (0..4).map(move |c| m[(r, c)]))
        .collect()
}
