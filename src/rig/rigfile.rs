//! Rig description files (`rigs/*.toml`): cameras (name, role, resolution, colour or gray,
//! rate, folder and topic names), the IMU, processing defaults, and which calibration to use.
//!
//! The shipped rigs and their calibrations are embedded in the binary, so `--rig aquasensor-v1`
//! works on a fresh machine; a path to a `.toml` file loads a rig of the user's, with its
//! `calib` path taken relative to the rig file. Unknown keys are an error.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::calib::{CalibError, Calibration, ImuKind};

/// Errors loading a rig.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("cannot read: {0}")]
    Io(#[from] std::io::Error),
    #[error("invalid rig TOML: {0}")]
    Toml(String),
    #[error("unknown rig {name:?} (shipped rigs: {known}; or give a path to a .toml file)")]
    Unknown { name: String, known: String },
    #[error("calibration {path}: {source}")]
    Calib {
        path: String,
        #[source]
        source: CalibError,
    },
    #[error("rig {rig}: {problem}")]
    Mismatch { rig: String, problem: String },
}

/// What a camera is for in the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraRole {
    /// cam0: the frame disparity and tracks are computed in.
    Reference,
    /// Any other camera; its pairing (horizontal or vertical) follows from the extrinsics.
    Secondary,
}

/// Processing mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Trinocular,
    Stereo,
    Mono,
}

impl Mode {
    /// The mode a number of cameras allows.
    pub fn for_cameras(n: usize) -> Self {
        match n {
            0 | 1 => Self::Mono,
            2 => Self::Stereo,
            _ => Self::Trinocular,
        }
    }
}

/// One camera of a rig file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigCamera {
    pub name: String,
    pub role: CameraRole,
    pub width: u32,
    pub height: u32,
    /// Colour (rgb8) or gray (mono8) images.
    pub color: bool,
    pub rate_hz: f64,
    /// Folder under `mav0/` in an EuRoC/ASL recording.
    pub folder: String,
    /// Topic in a ROS 2 recording.
    pub topic: String,
}

/// The IMU of a rig file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigImu {
    pub kind: ImuKind,
    pub rate_hz: f64,
    pub folder: String,
    pub topic: String,
}

/// Processing defaults of a rig.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Processing {
    /// The mode when `--mode` is not given; `None`: what the cameras allow.
    pub mode: Option<Mode>,
}

/// A rig description (`rigs/*.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    pub name: String,
    pub description: String,
    /// The calibration to use: relative to the rig file, or a shipped `calib/` file.
    pub calib: String,
    pub cameras: Vec<RigCamera>,
    #[serde(default)]
    pub imu: Option<RigImu>,
    #[serde(default)]
    pub processing: Processing,
}

/// A rig with its calibration loaded and checked against it.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub file: RigFile,
    pub calib: Calibration,
}

/// Rigs shipped in `rigs/`, embedded: (name, file text).
pub const SHIPPED_RIGS: &[(&str, &str)] = &[
    (
        "aquasensor-v1",
        include_str!("../../rigs/aquasensor_v1.toml"),
    ),
    (
        "aquasensor-v2",
        include_str!("../../rigs/aquasensor_v2.toml"),
    ),
    ("euroc", include_str!("../../rigs/euroc.toml")),
    ("rov-mono", include_str!("../../rigs/rov_mono.toml")),
];

/// Calibrations shipped in `calib/`, embedded: (file name, text).
pub const SHIPPED_CALIBS: &[(&str, &str)] = &[
    (
        "aquasensor_v1_water.yaml",
        include_str!("../../calib/aquasensor_v1_water.yaml"),
    ),
    (
        "aquasensor_v1_air.yaml",
        include_str!("../../calib/aquasensor_v1_air.yaml"),
    ),
    (
        "aquasensor_v2_water.yaml",
        include_str!("../../calib/aquasensor_v2_water.yaml"),
    ),
    (
        "aquasensor_v2_air.yaml",
        include_str!("../../calib/aquasensor_v2_air.yaml"),
    ),
    ("euroc_air.yaml", include_str!("../../calib/euroc_air.yaml")),
    (
        "rov_mono_water.yaml",
        include_str!("../../calib/rov_mono_water.yaml"),
    ),
];

impl RigFile {
    /// Parse a rig file's text.
    ///
    /// # Errors
    /// TOML syntax or unknown keys.
    pub fn from_toml_str(text: &str) -> Result<Self, RigError> {
        toml::from_str(text).map_err(|e| RigError::Toml(e.to_string()))
    }
}

impl Rig {
    /// Load a shipped rig by name (`aquasensor-v1`) or a rig file by path, with its calibration.
    ///
    /// # Errors
    /// Unknown name, unreadable or invalid files, a calibration that does not match the rig.
    pub fn load(name_or_path: &str) -> Result<Self, RigError> {
        if let Some((_, text)) = SHIPPED_RIGS.iter().find(|(n, _)| *n == name_or_path) {
            let file = RigFile::from_toml_str(text)?;
            let calib = shipped_calib(&file.calib)?;
            return Self::new(file, calib);
        }
        let path = Path::new(name_or_path);
        if !path.exists() {
            return Err(RigError::Unknown {
                name: name_or_path.to_string(),
                known: SHIPPED_RIGS
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            });
        }
        let file = RigFile::from_toml_str(&std::fs::read_to_string(path)?)?;
        let calib_path: PathBuf = path.parent().unwrap_or(Path::new(".")).join(&file.calib);
        let calib = if calib_path.exists() {
            Calibration::from_yaml_file(&calib_path).map_err(|source| RigError::Calib {
                path: calib_path.display().to_string(),
                source,
            })?
        } else {
            shipped_calib(&file.calib)?
        };
        Self::new(file, calib)
    }

    /// Pair a rig file with a calibration, checking that they describe the same cameras.
    ///
    /// # Errors
    /// [`RigError::Mismatch`] when camera names, order, sizes or the IMU's presence differ.
    pub fn new(file: RigFile, calib: Calibration) -> Result<Self, RigError> {
        let mismatch = |problem: String| RigError::Mismatch {
            rig: file.name.clone(),
            problem,
        };
        if file.cameras.len() != calib.cameras.len() {
            return Err(mismatch(format!(
                "{} cameras in the rig file, {} in the calibration",
                file.cameras.len(),
                calib.cameras.len()
            )));
        }
        for (i, (rc, cc)) in file.cameras.iter().zip(&calib.cameras).enumerate() {
            if rc.name != cc.camera.name {
                return Err(mismatch(format!(
                    "camera {i} is {:?} in the rig file, {:?} in the calibration",
                    rc.name, cc.camera.name
                )));
            }
            if (rc.width, rc.height) != (cc.camera.width, cc.camera.height) {
                return Err(mismatch(format!(
                    "{}: {}x{} in the rig file, {}x{} in the calibration",
                    rc.name, rc.width, rc.height, cc.camera.width, cc.camera.height
                )));
            }
            if (rc.role == CameraRole::Reference) != (i == 0) {
                return Err(mismatch(format!(
                    "{}: the reference camera must come first, and only once",
                    rc.name
                )));
            }
        }
        if file.imu.is_some() != calib.imu.is_some() {
            return Err(mismatch(
                "the rig file and the calibration disagree on whether there is an IMU".into(),
            ));
        }
        if let (Some(ri), Some(ci)) = (&file.imu, &calib.imu)
            && ri.kind != ci.kind
        {
            return Err(mismatch(format!(
                "IMU kind {:?} in the rig file, {:?} in the calibration",
                ri.kind, ci.kind
            )));
        }
        Ok(Self { file, calib })
    }

    /// The folders of an EuRoC/ASL recording of this rig: its cameras' in its order, its
    /// IMU's (or orientation sensor's).
    pub fn folder_names(&self) -> crate::io::euroc::FolderNames {
        let mut names = crate::io::euroc::FolderNames {
            cameras: self.file.cameras.iter().map(|c| c.folder.clone()).collect(),
            named_by: format!("rig {}", self.file.name),
            ..crate::io::euroc::FolderNames::default()
        };
        match &self.file.imu {
            Some(imu) if imu.kind == ImuKind::GyroAccel => names.imu = imu.folder.clone(),
            Some(imu) => names.orientation = imu.folder.clone(),
            None => {}
        }
        names
    }

    /// The mode to process in: the rig's default, else what the cameras allow.
    pub fn default_mode(&self) -> Mode {
        self.file
            .processing
            .mode
            .unwrap_or_else(|| Mode::for_cameras(self.file.cameras.len()))
    }
}

fn shipped_calib(name: &str) -> Result<Calibration, RigError> {
    let file_name = Path::new(name)
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or(name);
    let (_, text) = SHIPPED_CALIBS
        .iter()
        .find(|(n, _)| *n == file_name)
        .ok_or_else(|| RigError::Calib {
            path: name.to_string(),
            source: CalibError::Invalid("no such calibration file".into()),
        })?;
    Calibration::from_yaml_str(text).map_err(|source| RigError::Calib {
        path: name.to_string(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::calib::PairOrientation;

    #[test]
    fn every_shipped_rig_loads_with_its_calibration() {
        for (name, _) in SHIPPED_RIGS {
            let rig = Rig::load(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(rig.file.name, *name);
        }
        for (name, text) in SHIPPED_CALIBS {
            Calibration::from_yaml_str(text).unwrap_or_else(|e| panic!("{name}: {e}"));
        }
    }

    #[test]
    fn trinocular_pairs_follow_from_extrinsics() {
        let rig = Rig::load("aquasensor-v1").unwrap();
        let pairs = rig.calib.pairs_with_reference();
        assert_eq!(pairs.len(), 2);
        assert_eq!(pairs[0].orientation, PairOrientation::Horizontal);
        assert_eq!(pairs[1].orientation, PairOrientation::Vertical);
        assert!((pairs[0].baseline_m - 0.10).abs() < 1e-6);
        assert!((pairs[1].baseline_m - 0.10).abs() < 1e-6);
        assert_eq!(rig.default_mode(), Mode::Trinocular);
        // Swapping the cameras' names does not change what the geometry says.
        let mut calib = rig.calib.clone();
        calib.cameras.swap(1, 2);
        let pairs = calib.pairs_with_reference();
        assert_eq!(pairs[0].orientation, PairOrientation::Vertical);
        assert_eq!(pairs[1].orientation, PairOrientation::Horizontal);
    }

    #[test]
    fn unknown_keys_are_errors() {
        let (_, text) = SHIPPED_RIGS[0];
        let typo = text.replace("rate_hz = 200.0", "rate_hz = 200.0\nrate_hzz = 3.0");
        assert!(matches!(
            RigFile::from_toml_str(&typo),
            Err(RigError::Toml(_))
        ));
        let (_, calib) = SHIPPED_CALIBS[0];
        let typo = calib.replacen("fx:", "fxx:", 1);
        assert!(matches!(
            Calibration::from_yaml_str(&typo),
            Err(CalibError::Yaml(_))
        ));
    }

    #[test]
    fn calibration_yaml_round_trips() {
        let rig = Rig::load("aquasensor-v1").unwrap();
        let text = rig.calib.to_yaml_string();
        let back = Calibration::from_yaml_str(&text).unwrap();
        assert_eq!(back.cameras.len(), 3);
        for (a, b) in back.cameras.iter().zip(&rig.calib.cameras) {
            assert_eq!(a.camera, b.camera);
            assert!(
                (a.body_from_cam.to_homogeneous() - b.body_from_cam.to_homogeneous())
                    .abs()
                    .max()
                    < 1e-12
            );
        }
        assert_eq!(back.imu, rig.calib.imu);
    }

    #[test]
    fn non_rigid_extrinsic_is_rejected() {
        let (_, calib) = SHIPPED_CALIBS[0];
        let skewed = calib.replacen("T_body_cam: [0.0, -1,", "T_body_cam: [0.3, -1,", 1);
        assert!(matches!(
            Calibration::from_yaml_str(&skewed),
            Err(CalibError::NotRigid { .. })
        ));
    }
}
