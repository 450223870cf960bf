//! EuRoC/ASL folders: the reader ([`read_euroc`]), a synchronised multi-camera frame iterator
//! ([`EurocRecording::frames`]), image reading ([`read_image`], [`probe_image`]), and the
//! writer ([`writer`]).
//!
//! # Layout
//!
//! The layout of the ETH ASL EuRoC MAV dataset (Burri et al. 2016, "The EuRoC micro aerial
//! vehicle datasets"), as Kalibr, OpenVINS, Kimera and ORB-SLAM read it:
//!
//! ```text
//! <input>/mav0/                       (the input may also be mav0/ itself)
//!   cam0/ data.csv  data/<t_ns>.png  sensor.yaml     any folder with data.csv + data/ is a camera
//!   cam1/ ...                                        sorted cam0, cam1, cam2, ... then by name
//!   imu0/ data.csv  sensor.yaml      t_ns, gyro x y z [rad/s], accel x y z [m/s²]
//!   orient0/ data.csv  sensor.yaml   t_ns, q_w, q_x, q_y, q_z  (reefmap's 3-DOF orientation
//!                                    sensor extension, InertiaCube-style)
//!   state_groundtruth_estimate0/ data.csv   (or gt0/) t_ns, p x y z [m], q w x y z, and
//!                                    optionally v x y z [m/s], gyro bias [rad/s], accel bias [m/s²]
//! ```
//!
//! A camera's `data.csv` is `t_ns, filename`. Its rows are intersected with the files that
//! exist in `data/` (the EuRoC V1_01 slice lists 4 more rows than it has images);
//! [`CameraStream::listed_rows`] keeps the number of rows read.
//!
//! # CSV rules
//!
//! Lines starting with `#` (the header) and blank lines are skipped; `\r\n` line endings, a
//! UTF-8 byte-order mark and spaces around fields are accepted. Timestamps are integer
//! nanoseconds and must increase strictly from row to row. A row with the wrong number of
//! fields, a field that is not a (finite) number, or a timestamp out of order is an error that
//! names the file and the line ([`EurocErrorKind::Csv`]).
//!
//! # Conventions
//!
//! Timestamps are `i64` nanoseconds. Quaternions are Hamilton, stored in EuRoC order `w x y z`
//! in the files. The body frame is the IMU frame (EuRoC's ground truth is the pose of the IMU);
//! without an IMU the extrinsics of `sensor.yaml` define it (cam0 usually has identity `T_BS`).
//! Ground truth is `world_from_body`; orientation samples are `world_from_sensor` in the
//! orientation sensor's own gravity-aligned reference frame. The calibration comes from the
//! folders' `sensor.yaml` files ([`crate::rig::euroc_yaml`]); its medium is
//! [`ReadOptions::medium`] (air by default: EuRoC was recorded in air).
//!
//! # Memory
//!
//! [`read_euroc`] reads the CSV files and lists the image folders, but opens no image; frames
//! are decoded one at a time by the [`Frames`] iterator.

mod csv;
mod image;
mod read;
mod sync;
pub mod writer;

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};

use crate::rig::euroc_yaml::EurocYamlError;
use crate::rig::{CalibratedCamera, Calibration, ImuCalibration, Medium};

pub use self::image::{ImageInfo, PixelEncoding, probe_image, read_image};
pub use self::read::{read_euroc, read_euroc_named};
pub use self::sync::{DEFAULT_SYNC_TOLERANCE_NS, Frame, Frames, SyncedFrame, synchronise};

/// Folder names of the ground truth, in order of preference.
pub const GROUND_TRUTH_FOLDERS: [&str; 2] = ["state_groundtruth_estimate0", "gt0"];
/// Folder name of the 6-DOF IMU.
pub const IMU_FOLDER: &str = "imu0";
/// Folder name of the 3-DOF orientation sensor (reefmap's extension).
pub const ORIENTATION_FOLDER: &str = "orient0";

/// Options of [`read_euroc`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReadOptions {
    /// The medium the `sensor.yaml` intrinsics were calibrated in (EuRoC: air).
    pub medium: Medium,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            medium: Medium::Air,
        }
    }
}

/// Which folders of `mav0/` hold which stream, when a rig file names them (`rigs/*.toml`);
/// the default is the convention: every image folder a camera (`cam0`, `cam1`, ... in numeric
/// order, then others by name), `imu0/` and `orient0/`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FolderNames {
    /// The camera folders, the reference camera first; empty: every image folder.
    pub cameras: Vec<String>,
    /// The 6-DOF IMU's folder.
    pub imu: String,
    /// The 3-DOF orientation sensor's folder.
    pub orientation: String,
    /// Who named the folders, for errors (e.g. `rig aquasensor-v1`).
    pub named_by: String,
}

impl Default for FolderNames {
    fn default() -> Self {
        Self {
            cameras: Vec::new(),
            imu: IMU_FOLDER.into(),
            orientation: ORIENTATION_FOLDER.into(),
            named_by: "convention".into(),
        }
    }
}

/// One EuRoC/ASL recording: every stream's rows and the calibration, no image data.
#[derive(Debug, Clone, PartialEq)]
pub struct EurocRecording {
    /// The `mav0/` folder.
    pub root: PathBuf,
    /// Camera streams, cam0 (the reference camera) first.
    pub cameras: Vec<CameraStream>,
    /// `imu0/`, when present.
    pub imu: Option<ImuStream>,
    /// `orient0/`, when present.
    pub orientation: Option<OrientationStream>,
    /// `state_groundtruth_estimate0/` or `gt0/`, when present.
    pub ground_truth: Option<GroundTruthStream>,
    /// The rig's calibration, when every camera folder has a camera `sensor.yaml`. Its IMU is
    /// `imu0`'s (kind gyro+accel), else `orient0`'s (kind orientation), when their
    /// `sensor.yaml` says.
    pub calibration: Option<Calibration>,
}

/// One camera folder.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraStream {
    /// The folder's name, e.g. `cam0`.
    pub name: String,
    /// The folder, e.g. `.../mav0/cam0`.
    pub folder: PathBuf,
    /// The rows of `data.csv` whose image exists in `data/`, in time order.
    pub entries: Vec<ImageEntry>,
    /// How many rows `data.csv` lists (at least `entries.len()`).
    pub listed_rows: usize,
    /// From the folder's `sensor.yaml`, when it has one.
    pub calibration: Option<CalibratedCamera>,
}

impl CameraStream {
    /// Rows of `data.csv` whose image is missing from `data/`.
    pub fn missing_images(&self) -> usize {
        self.listed_rows.saturating_sub(self.entries.len())
    }
}

/// One image of a camera stream.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageEntry {
    pub t_ns: i64,
    pub source: ImageSource,
}

/// Where an image lies: a file (`<camera folder>/data/<filename>`), or a message in a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ImageSource {
    File(PathBuf),
    Bag(crate::io::bag::BagImage),
}

impl ImageSource {
    /// Decode it (see [`read_image`] and [`crate::io::bag::BagImage::read`]).
    ///
    /// # Errors
    /// The file or message cannot be read or decoded, named with the file.
    pub fn read(&self) -> Result<::image::DynamicImage, EurocError> {
        match self {
            Self::File(path) => read_image(path),
            Self::Bag(b) => b.read(),
        }
    }

    /// The image file, or the bag file that holds the message.
    pub fn path(&self) -> &Path {
        match self {
            Self::File(path) => path,
            Self::Bag(b) => b.path(),
        }
    }

    /// A name for files made from it: the file's stem, or `t_ns` for a bag's message.
    pub fn stem(&self, t_ns: i64) -> String {
        match self {
            Self::File(path) => path
                .file_stem()
                .map_or_else(|| t_ns.to_string(), |s| s.to_string_lossy().into_owned()),
            Self::Bag(_) => t_ns.to_string(),
        }
    }

    /// Ordering key of the bag's reader (file, message), `None` for a file.
    fn bag_position(&self) -> Option<(usize, u64)> {
        match self {
            Self::File(_) => None,
            Self::Bag(b) => Some((b.file, b.ordinal)),
        }
    }
}

/// `imu0/`: 6-DOF samples.
#[derive(Debug, Clone, PartialEq)]
pub struct ImuStream {
    pub name: String,
    pub folder: PathBuf,
    pub samples: Vec<ImuSample>,
    /// From the folder's `sensor.yaml`, when it has one.
    pub calibration: Option<ImuCalibration>,
}

/// One row of `imu0/data.csv`, in the IMU frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuSample {
    pub t_ns: i64,
    /// Angular rate `w_RS_S` [rad/s].
    pub gyro_rad_s: Vector3<f64>,
    /// Specific force `a_RS_S` [m/s²] (reads +g upwards at rest).
    pub accel_m_s2: Vector3<f64>,
}

/// `orient0/`: 3-DOF absolute orientation samples.
#[derive(Debug, Clone, PartialEq)]
pub struct OrientationStream {
    pub name: String,
    pub folder: PathBuf,
    pub samples: Vec<OrientationSample>,
    /// From the folder's `sensor.yaml` (`sensor_type: orientation` or `imu`), when it has one;
    /// its kind is always [`crate::rig::ImuKind::Orientation`].
    pub calibration: Option<ImuCalibration>,
}

/// One row of `orient0/data.csv`: `#timestamp [ns],q_w,q_x,q_y,q_z`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientationSample {
    pub t_ns: i64,
    /// Maps sensor coordinates into the sensor's gravity-aligned reference frame (z up).
    pub world_from_sensor: UnitQuaternion<f64>,
}

/// The ground-truth folder.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruthStream {
    /// `state_groundtruth_estimate0` or `gt0`.
    pub name: String,
    pub folder: PathBuf,
    pub states: Vec<GroundTruthState>,
}

/// One row of the ground truth: the body (IMU) pose and, when the file has them, velocity and
/// IMU biases.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GroundTruthState {
    pub t_ns: i64,
    /// `p_RS_R` and `q_RS` (file order `w x y z`).
    pub world_from_body: Isometry3<f64>,
    /// `v_RS_R` [m/s], in the world frame.
    pub velocity_in_world_m_s: Option<Vector3<f64>>,
    /// `b_w_RS_S` [rad/s].
    pub gyro_bias_rad_s: Option<Vector3<f64>>,
    /// `b_a_RS_S` [m/s²].
    pub accel_bias_m_s2: Option<Vector3<f64>>,
}

impl EurocRecording {
    /// The camera frames matched across all cameras within [`DEFAULT_SYNC_TOLERANCE_NS`],
    /// decoded lazily one frame at a time.
    pub fn frames(&self) -> Frames {
        self.frames_with_tolerance(DEFAULT_SYNC_TOLERANCE_NS)
    }

    /// As [`EurocRecording::frames`] with a chosen tolerance (nanoseconds).
    pub fn frames_with_tolerance(&self, tolerance_ns: i64) -> Frames {
        Frames::new(synchronise(&self.cameras, tolerance_ns))
    }

    /// The index of the synchronised frames (paths only, nothing decoded).
    pub fn synchronised(&self, tolerance_ns: i64) -> Vec<SyncedFrame> {
        synchronise(&self.cameras, tolerance_ns)
    }
}

/// An error reading an EuRoC/ASL folder: the file or folder concerned, and what is wrong.
#[derive(Debug, thiserror::Error)]
#[error("{}: {kind}", path.display())]
pub struct EurocError {
    /// The file or folder the problem is in.
    pub path: PathBuf,
    pub kind: EurocErrorKind,
}

/// What is wrong, without the path (see [`EurocError`]).
#[derive(Debug, thiserror::Error)]
pub enum EurocErrorKind {
    #[error("no such file or folder")]
    NotFound,
    #[error("not a folder")]
    NotAFolder,
    #[error(
        "not an EuRoC/ASL recording: no mav0/ folder and no sensor folders (cam0/, imu0/ ...) with a data.csv"
    )]
    NoMav0,
    #[error("no sensor folders (cam0/, imu0/ ...) with a data.csv")]
    NoStreams,
    #[error("cannot read: {source}")]
    Io {
        #[source]
        source: std::io::Error,
    },
    #[error("line {line}: {problem}")]
    Csv { line: usize, problem: String },
    #[error("{source}")]
    SensorYaml {
        #[source]
        source: EurocYamlError,
    },
    #[error("sensor.yaml describes a {found} sensor, but {folder}/ holds {expected} data")]
    WrongSensorType {
        folder: String,
        expected: &'static str,
        found: String,
    },
    #[error("cannot decode image: {source}")]
    Image {
        #[source]
        source: ::image::ImageError,
    },
    #[error("unsupported pixel format {color} (supported: mono8, mono16, rgb8, rgba8)")]
    UnsupportedPixels { color: String },
    /// A camera folder the rig file names is not in the recording.
    #[error("no camera folder {folder}/, which {by} names (camera folders: {found})")]
    MissingCamera {
        folder: String,
        by: String,
        found: String,
    },
    /// A ROS 2 bag's problem (see [`crate::io::bag`]).
    #[error("{problem}")]
    Bag { problem: String },
}

impl EurocError {
    pub(crate) fn new(path: impl AsRef<Path>, kind: EurocErrorKind) -> Self {
        Self {
            path: path.as_ref().to_path_buf(),
            kind,
        }
    }

    pub(crate) fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        let kind = if source.kind() == std::io::ErrorKind::NotFound {
            EurocErrorKind::NotFound
        } else {
            EurocErrorKind::Io { source }
        };
        Self::new(path, kind)
    }
}
