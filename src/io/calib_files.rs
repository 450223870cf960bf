//! Calibrations as users hold them: any format `--calib` takes, detected or named, and the
//! two reefmap writes.
//!
//! Read: reefmap's own file, a Kalibr camchain (with Kalibr's `imu.yaml` beside a
//! `camchain-imucam.yaml`), an OpenCV `FileStorage` YAML (one camera, or a stereo pair's
//! `M1 D1 M2 D2 R T`), one camera's ROS `CameraInfo` YAML, an EuRoC `sensor.yaml` (one
//! camera), or an EuRoC/ASL folder (every `sensor.yaml`). Detection ([`CalibFormat::Auto`]): a
//! folder is EuRoC; a file with `sensor_type` is an EuRoC `sensor.yaml`; then as
//! [`Calibration::from_file`] detects. Written: reefmap's file and Kalibr's camchain (with its
//! `imu.yaml` when the rig has an IMU), atomically.

use std::path::{Path, PathBuf};

use crate::io::atomic::write_bytes_atomic;
use crate::io::euroc::{ReadOptions, read_euroc};
use crate::rig::euroc_yaml::{SensorYaml, parse_sensor_yaml};
use crate::rig::{Calibration, Medium, kalibr, opencv_yaml};

/// The format of a calibration file (`--calib-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CalibFormat {
    /// Detected from the file (module docs).
    #[default]
    Auto,
    /// reefmap's calibration file.
    Reefmap,
    /// A Kalibr camchain (`camchain.yaml`, `camchain-imucam.yaml`).
    Kalibr,
    /// An OpenCV `FileStorage` YAML, or a ROS `CameraInfo` YAML.
    Opencv,
    /// An EuRoC `sensor.yaml` (one camera) or an EuRoC/ASL folder.
    Euroc,
}

/// The formats reefmap writes (`--export-format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ExportFormat {
    #[default]
    Reefmap,
    Kalibr,
}

/// Read a calibration in `format`.
///
/// # Errors
/// One line naming the file and its problem (a folder that is no EuRoC recording, a file not
/// in the format named, an invalid calibration).
pub fn load_calibration(path: &Path, format: CalibFormat) -> anyhow::Result<Calibration> {
    let bad = |e: &dyn std::fmt::Display| crate::error::bad_input(path, e);
    if path.is_dir() {
        if !matches!(format, CalibFormat::Auto | CalibFormat::Euroc) {
            return Err(bad(&format!(
                "a folder is read as an EuRoC recording, not as {format:?}"
            )));
        }
        return read_euroc(path, &ReadOptions::default())
            .map_err(|e| crate::error::bad_input(&e.path, &e.kind))?
            .calibration
            .ok_or_else(|| bad(&"no sensor.yaml calibration in the recording"));
    }
    let text = std::fs::read_to_string(path).map_err(|e| bad(&e))?;
    let is_sensor_yaml = text
        .lines()
        .any(|l| l.trim_start().starts_with("sensor_type:"));
    let format = match format {
        CalibFormat::Auto if is_sensor_yaml => CalibFormat::Euroc,
        f => f,
    };
    let calib = match format {
        CalibFormat::Auto => Calibration::from_file(path).map_err(|e| bad(&e))?,
        CalibFormat::Reefmap => Calibration::from_yaml_str(&text).map_err(|e| bad(&e))?,
        CalibFormat::Kalibr => {
            if !kalibr::is_camchain(&text) {
                return Err(bad(&"not a Kalibr camchain (no cam0 entry)"));
            }
            Calibration::from_file(path).map_err(|e| bad(&e))?
        }
        CalibFormat::Opencv => {
            if !opencv_yaml::is_opencv_calibration(&text) {
                return Err(bad(
                    &"not an OpenCV or CameraInfo calibration (no camera_matrix, M1 or K1)",
                ));
            }
            Calibration::from_file(path).map_err(|e| bad(&e))?
        }
        CalibFormat::Euroc => match parse_sensor_yaml(&text, "cam0").map_err(|e| bad(&e))? {
            SensorYaml::Camera(camera) => {
                let calib = Calibration {
                    medium: Medium::Air,
                    cameras: vec![camera],
                    imu: None,
                };
                calib.validate().map_err(|e| bad(&e))?;
                calib
            }
            _ => {
                return Err(bad(
                    &"an EuRoC sensor.yaml of a camera is needed (give the recording's folder for the whole rig)",
                ));
            }
        },
    };
    Ok(calib)
}

/// The files [`export_calibration`] writes for `path` (the camchain and, with an IMU, Kalibr's
/// `imu.yaml` beside it).
///
/// # Errors
/// A Kalibr export of a rig with an IMU to a name without `camchain-imucam` (Kalibr's import,
/// and reefmap's, find the `imu.yaml` by that name).
pub fn export_paths(
    calib: &Calibration,
    path: &Path,
    format: ExportFormat,
) -> anyhow::Result<Vec<PathBuf>> {
    let mut paths = vec![path.to_path_buf()];
    if format == ExportFormat::Kalibr && calib.imu.is_some() {
        let name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or_default();
        if !name.contains("camchain-imucam") {
            return Err(crate::error::bad_input(
                path,
                "a Kalibr export of a rig with an IMU is named PREFIX-camchain-imucam.yaml (PREFIX-imu.yaml goes beside it)",
            ));
        }
        paths.push(path.with_file_name(name.replace("camchain-imucam", "imu")));
    }
    Ok(paths)
}

/// Write `calib` to `path` in `format` (atomically); the files written.
///
/// # Errors
/// As [`export_paths`]; a camera Kalibr's radtan cannot hold (a `k3`); I/O.
pub fn export_calibration(
    calib: &Calibration,
    path: &Path,
    format: ExportFormat,
) -> anyhow::Result<Vec<PathBuf>> {
    let paths = export_paths(calib, path, format)?;
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |e: std::io::Error| crate::error::bad_input(&p, e)
    };
    match format {
        ExportFormat::Reefmap => {
            write_bytes_atomic(path, calib.to_yaml_string().as_bytes()).map_err(io(path))?;
        }
        ExportFormat::Kalibr => {
            let text =
                kalibr::to_camchain_string(calib).map_err(|e| crate::error::bad_input(path, e))?;
            if let (Some(imu), Some(imu_path)) = (&calib.imu, paths.get(1)) {
                write_bytes_atomic(imu_path, kalibr::to_imu_yaml_string(imu).as_bytes())
                    .map_err(io(imu_path))?;
            }
            write_bytes_atomic(path, text.as_bytes()).map_err(io(path))?;
        }
    }
    Ok(paths)
}
