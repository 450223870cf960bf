//! Discovery and reading of an EuRoC/ASL folder (see [`super`] for the layout and rules).

use std::collections::HashSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};

use super::csv::rows;
use super::{
    CameraStream, EurocError, EurocErrorKind, EurocRecording, FolderNames, GROUND_TRUTH_FOLDERS,
    GroundTruthState, GroundTruthStream, ImageEntry, ImageSource, ImuSample, ImuStream,
    OrientationSample, OrientationStream, ReadOptions,
};
use crate::rig::euroc_yaml::{SensorYaml, read_sensor_yaml};
use crate::rig::{CalibratedCamera, Calibration, ImuCalibration, ImuKind};

/// How far from 1 the norm of a quaternion in a file may be before it is an error (files
/// print quaternions with about 6 digits).
const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// Read an EuRoC/ASL recording: the folder holding `mav0/`, or `mav0/` itself.
///
/// Reads every `data.csv` and `sensor.yaml`, lists the image folders, decodes no image.
///
/// # Errors
/// An [`EurocError`] naming the file or folder: [`EurocErrorKind::NotFound`],
/// [`EurocErrorKind::NotAFolder`], [`EurocErrorKind::NoMav0`] (neither `mav0/` nor sensor
/// folders inside), [`EurocErrorKind::NoStreams`] (`mav0/` without sensor folders),
/// [`EurocErrorKind::Io`], [`EurocErrorKind::Csv`] (a malformed row, with its line),
/// [`EurocErrorKind::SensorYaml`] / [`EurocErrorKind::WrongSensorType`] (a bad `sensor.yaml`).
///
/// # Example
/// ```no_run
/// use reefmap::io::euroc::{read_euroc, ReadOptions};
/// let rec = read_euroc("V1_01_easy".as_ref(), &ReadOptions::default())?;
/// for frame in rec.frames() {
///     let frame = frame?;
///     println!("{} ns: {} images", frame.t_ns, frame.images.len());
/// }
/// # Ok::<(), reefmap::io::euroc::EurocError>(())
/// ```
pub fn read_euroc(input: &Path, options: &ReadOptions) -> Result<EurocRecording, EurocError> {
    read_euroc_named(input, options, &FolderNames::default())
}

/// [`read_euroc`] with the streams in the folders `names` gives (a rig file's): only the
/// named camera folders, in that order, and the IMU and orientation sensor in their folders.
///
/// # Errors
/// As [`read_euroc`], and [`EurocErrorKind::MissingCamera`] for a named camera folder that is
/// not there.
pub fn read_euroc_named(
    input: &Path,
    options: &ReadOptions,
    names: &FolderNames,
) -> Result<EurocRecording, EurocError> {
    let meta = std::fs::metadata(input).map_err(|e| EurocError::io(input, e))?;
    if !meta.is_dir() {
        return Err(EurocError::new(input, EurocErrorKind::NotAFolder));
    }
    let mav0 = input.join("mav0");
    let (root, folders) = if mav0.is_dir() {
        let folders = sensor_folders(&mav0)?;
        if folders.is_empty() {
            return Err(EurocError::new(&mav0, EurocErrorKind::NoStreams));
        }
        (mav0, folders)
    } else {
        let folders = sensor_folders(input)?;
        if folders.is_empty() {
            return Err(EurocError::new(input, EurocErrorKind::NoMav0));
        }
        (input.to_path_buf(), folders)
    };

    let mut cameras = Vec::new();
    let mut imu = None;
    let mut orientation = None;
    let mut ground_truth: Option<(usize, GroundTruthStream)> = None;
    let mut image_folders = Vec::new();
    for folder in folders {
        let name = folder.name.as_str();
        if name == names.imu {
            imu = Some(read_imu(&folder)?);
        } else if name == names.orientation {
            orientation = Some(read_orientation(&folder)?);
        } else if let Some(rank) = GROUND_TRUTH_FOLDERS.iter().position(|g| *g == name) {
            if ground_truth.as_ref().is_none_or(|(r, _)| rank < *r) {
                ground_truth = Some((rank, read_ground_truth(&folder)?));
            }
        } else if folder.has_images {
            image_folders.push(folder);
        }
    }
    if names.cameras.is_empty() {
        for folder in &image_folders {
            cameras.push(read_camera(folder)?);
        }
        cameras.sort_by_key(|c| camera_order(&c.name));
    } else {
        for wanted in &names.cameras {
            let Some(folder) = image_folders.iter().find(|f| &f.name == wanted) else {
                let found: Vec<&str> = image_folders.iter().map(|f| f.name.as_str()).collect();
                return Err(EurocError::new(
                    &root,
                    EurocErrorKind::MissingCamera {
                        folder: wanted.clone(),
                        by: names.named_by.clone(),
                        found: if found.is_empty() {
                            "none".into()
                        } else {
                            found.join(", ")
                        },
                    },
                ));
            };
            cameras.push(read_camera(folder)?);
        }
    }

    let calibration = if !cameras.is_empty() && cameras.iter().all(|c| c.calibration.is_some()) {
        let imu_calibration = imu
            .as_ref()
            .and_then(|s| s.calibration.clone())
            .or_else(|| orientation.as_ref().and_then(|s| s.calibration.clone()));
        Some(Calibration {
            medium: options.medium,
            cameras: cameras
                .iter()
                .filter_map(|c| c.calibration.clone())
                .collect(),
            imu: imu_calibration,
        })
    } else {
        None
    };

    Ok(EurocRecording {
        root,
        cameras,
        imu,
        orientation,
        ground_truth: ground_truth.map(|(_, g)| g),
        calibration,
    })
}

/// A sub-folder of `mav0/` with a `data.csv`.
struct SensorFolder {
    name: String,
    path: PathBuf,
    has_images: bool,
}

impl SensorFolder {
    fn csv(&self) -> PathBuf {
        self.path.join("data.csv")
    }
}

fn sensor_folders(dir: &Path) -> Result<Vec<SensorFolder>, EurocError> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(|e| EurocError::io(dir, e))? {
        let entry = entry.map_err(|e| EurocError::io(dir, e))?;
        let path = entry.path();
        if !path.is_dir() || !path.join("data.csv").is_file() {
            continue;
        }
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        out.push(SensorFolder {
            name: name.to_string(),
            has_images: path.join("data").is_dir(),
            path,
        });
    }
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// cam0, cam1, ..., cam10 in numeric order, then any other camera folder by name.
fn camera_order(name: &str) -> (u8, u64, String) {
    match name.strip_prefix("cam").and_then(|n| n.parse::<u64>().ok()) {
        Some(n) => (0, n, name.to_string()),
        None => (1, 0, name.to_string()),
    }
}

fn read_text(path: &Path) -> Result<String, EurocError> {
    std::fs::read_to_string(path).map_err(|e| EurocError::io(path, e))
}

/// The folder's `sensor.yaml`, parsed, when it has one.
fn sensor_yaml(folder: &SensorFolder) -> Result<Option<SensorYaml>, EurocError> {
    let path = folder.path.join("sensor.yaml");
    if !path.is_file() {
        return Ok(None);
    }
    read_sensor_yaml(&path, &folder.name)
        .map(Some)
        .map_err(|source| EurocError::new(&path, EurocErrorKind::SensorYaml { source }))
}

fn wrong_sensor(folder: &SensorFolder, expected: &'static str, found: &str) -> EurocError {
    EurocError::new(
        folder.path.join("sensor.yaml"),
        EurocErrorKind::WrongSensorType {
            folder: folder.name.clone(),
            expected,
            found: found.to_string(),
        },
    )
}

fn read_camera(folder: &SensorFolder) -> Result<CameraStream, EurocError> {
    let calibration: Option<CalibratedCamera> = match sensor_yaml(folder)? {
        Some(SensorYaml::Camera(c)) => Some(c),
        Some(SensorYaml::Imu(i)) => {
            return Err(wrong_sensor(folder, "camera", imu_kind_name(i.kind)));
        }
        Some(SensorYaml::Other { .. }) | None => None,
    };

    let data_dir = folder.path.join("data");
    let on_disk: HashSet<OsString> = std::fs::read_dir(&data_dir)
        .map_err(|e| EurocError::io(&data_dir, e))?
        .filter_map(Result::ok)
        .map(|e| e.file_name())
        .collect();

    let csv = folder.csv();
    let text = read_text(&csv)?;
    let rows = rows(&csv, &text, &[2])?;
    let listed_rows = rows.len();
    let mut entries = Vec::with_capacity(listed_rows);
    for (t_ns, row) in rows {
        let filename = row.fields[1];
        if filename.is_empty() {
            return Err(EurocError::new(
                &csv,
                EurocErrorKind::Csv {
                    line: row.line,
                    problem: "empty file name".to_string(),
                },
            ));
        }
        let path = data_dir.join(filename);
        let exists = if filename.contains(['/', '\\']) {
            path.is_file()
        } else {
            on_disk.contains(std::ffi::OsStr::new(filename))
        };
        if exists {
            entries.push(ImageEntry {
                t_ns,
                source: ImageSource::File(path),
            });
        }
    }
    Ok(CameraStream {
        name: folder.name.clone(),
        folder: folder.path.clone(),
        entries,
        listed_rows,
        calibration,
    })
}

fn imu_kind_name(kind: ImuKind) -> &'static str {
    match kind {
        ImuKind::GyroAccel => "imu",
        ImuKind::Orientation => "orientation",
    }
}

fn read_imu(folder: &SensorFolder) -> Result<ImuStream, EurocError> {
    let calibration: Option<ImuCalibration> = match sensor_yaml(folder)? {
        Some(SensorYaml::Imu(i)) if i.kind == ImuKind::GyroAccel => Some(i),
        Some(SensorYaml::Imu(_)) => return Err(wrong_sensor(folder, "imu", "orientation")),
        Some(SensorYaml::Camera(_)) => return Err(wrong_sensor(folder, "imu", "camera")),
        Some(SensorYaml::Other { .. }) | None => None,
    };
    let csv = folder.csv();
    let text = read_text(&csv)?;
    let samples = rows(&csv, &text, &[7])?
        .into_iter()
        .map(|(t_ns, row)| {
            let [gx, gy, gz, ax, ay, az] = row.numbers::<6>(&csv, 1)?;
            Ok(ImuSample {
                t_ns,
                gyro_rad_s: Vector3::new(gx, gy, gz),
                accel_m_s2: Vector3::new(ax, ay, az),
            })
        })
        .collect::<Result<Vec<_>, EurocError>>()?;
    Ok(ImuStream {
        name: folder.name.clone(),
        folder: folder.path.clone(),
        samples,
        calibration,
    })
}

/// A unit quaternion from `w x y z` as read from row `line` of `csv`.
fn unit_quaternion(
    csv: &Path,
    line: usize,
    [w, x, y, z]: [f64; 4],
) -> Result<UnitQuaternion<f64>, EurocError> {
    let q = Quaternion::new(w, x, y, z);
    let norm = q.norm();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(EurocError::new(
            csv,
            EurocErrorKind::Csv {
                line,
                problem: format!("quaternion (w x y z) = ({w} {x} {y} {z}) has norm {norm}, not 1"),
            },
        ));
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

fn read_orientation(folder: &SensorFolder) -> Result<OrientationStream, EurocError> {
    let calibration = match sensor_yaml(folder)? {
        Some(SensorYaml::Imu(i)) => Some(ImuCalibration {
            kind: ImuKind::Orientation,
            ..i
        }),
        Some(SensorYaml::Camera(_)) => {
            return Err(wrong_sensor(folder, "orientation", "camera"));
        }
        Some(SensorYaml::Other { .. }) | None => None,
    };
    let csv = folder.csv();
    let text = read_text(&csv)?;
    let samples = rows(&csv, &text, &[5])?
        .into_iter()
        .map(|(t_ns, row)| {
            Ok(OrientationSample {
                t_ns,
                world_from_sensor: unit_quaternion(&csv, row.line, row.numbers::<4>(&csv, 1)?)?,
            })
        })
        .collect::<Result<Vec<_>, EurocError>>()?;
    Ok(OrientationStream {
        name: folder.name.clone(),
        folder: folder.path.clone(),
        samples,
        calibration,
    })
}

fn read_ground_truth(folder: &SensorFolder) -> Result<GroundTruthStream, EurocError> {
    let csv = folder.csv();
    let text = read_text(&csv)?;
    let states = rows(&csv, &text, &[8, 11, 14, 17])?
        .into_iter()
        .map(|(t_ns, row)| {
            let [px, py, pz] = row.numbers::<3>(&csv, 1)?;
            let q = unit_quaternion(&csv, row.line, row.numbers::<4>(&csv, 4)?)?;
            let n = row.fields.len();
            let vector = |from: usize| -> Result<Option<Vector3<f64>>, EurocError> {
                if n >= from + 3 {
                    let [a, b, c] = row.numbers::<3>(&csv, from)?;
                    Ok(Some(Vector3::new(a, b, c)))
                } else {
                    Ok(None)
                }
            };
            Ok(GroundTruthState {
                t_ns,
                world_from_body: Isometry3::from_parts(Translation3::new(px, py, pz), q),
                velocity_in_world_m_s: vector(8)?,
                gyro_bias_rad_s: vector(11)?,
                accel_bias_m_s2: vector(14)?,
            })
        })
        .collect::<Result<Vec<_>, EurocError>>()?;
    Ok(GroundTruthStream {
        name: folder.name.clone(),
        folder: folder.path.clone(),
        states,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cameras_sort_numerically() {
        let mut names = vec!["cam10", "cam2", "left", "cam0", "cam1"];
        names.sort_by_key(|n| camera_order(n));
        assert_eq!(names, ["cam0", "cam1", "cam2", "cam10", "left"]);
    }
}
