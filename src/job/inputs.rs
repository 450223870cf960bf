//! What a job reads before its first frame: the recording, its calibration, the cameras of the
//! mode, the ground truth (for scoring only), the inertial aid and the start's level.

use nalgebra::Isometry3;

use super::JobConfig;
use crate::error::{bad_argument, bad_input};
use crate::imu::{BiasParams, InertialAid, InertialData};
use crate::io::bag::BagTopics;
use crate::io::calib_files::load_calibration;
use crate::io::euroc::FolderNames;
use crate::io::euroc::{EurocRecording, ReadOptions, SyncedFrame};
use crate::io::read_recording_named;
use crate::io::tum::{StampedPose, read_tum};
use crate::rig::rigfile::{Mode, Rig, RigError};
use crate::rig::{Calibration, ImuKind};

/// The start's level is the accelerometer's mean over this long a window (ns)...
const START_WINDOW_NS: i64 = 500_000_000;
/// ... the first still enough one that begins within this long of the first frame (ns).
const START_SEARCH_NS: i64 = 2_000_000_000;

/// A job's inputs, read and checked.
pub struct Inputs {
    pub recording: EurocRecording,
    pub calib: Calibration,
    pub mode: Mode,
    /// The cameras the mode uses, reference first.
    pub cameras: Vec<usize>,
    /// The ground truth, to score the run (never to start it).
    pub truth: Option<Vec<StampedPose>>,
    /// The synchronised frames (at least one).
    pub frames: Vec<SyncedFrame>,
    pub aid: Option<InertialAid>,
    /// `world_from_body` of the first frame.
    pub start: Isometry3<f64>,
}

/// Read and check the inputs of `config`.
///
/// # Errors
/// Bad input: an unreadable recording, calibration or ground truth, a mode the cameras do not
/// allow, no synchronised frames.
pub fn read(config: &JobConfig) -> anyhow::Result<Inputs> {
    let rig = config.rig.as_deref().map(load_rig).transpose()?;
    let (topics, folders) = stream_names(config, rig.as_ref());
    let (recording, calibration_problem) = read_recording_named(
        &config.input,
        &topics,
        &folders,
        ReadOptions::default().medium,
    )
    .map_err(|e| bad_input(&e.path, &e.kind))?;
    if recording.cameras.is_empty() {
        return Err(bad_input(
            &config.input,
            "no camera images in the recording (a bag needs sensor_msgs/msg/Image or CompressedImage topics)",
        ));
    }
    let calib = match (&config.calib, &recording.calibration, &rig) {
        (Some(path), _, _) => load_calibration(path, config.calib_format)?,
        (None, Some(own), _) => own.clone(),
        (None, None, Some(rig)) => rig.calib.clone(),
        (None, None, None) => {
            let why = match calibration_problem {
                Some(p) => format!("no calibration in the bag ({p})"),
                None => "no sensor.yaml calibration in the recording".to_string(),
            };
            return Err(bad_input(
                &config.input,
                format!("{why}: give --calib FILE or --rig RIG"),
            ));
        }
    };
    let n_cams = recording.cameras.len().min(calib.cameras.len());
    let rig_mode = rig.as_ref().and_then(|r| r.file.processing.mode);
    let mode = config
        .mode
        .or(rig_mode)
        .unwrap_or_else(|| Mode::for_cameras(n_cams));
    let cameras: Vec<usize> = match mode {
        Mode::Trinocular if n_cams >= 3 => vec![0, 1, 2],
        Mode::Stereo if n_cams >= 2 => vec![0, 1],
        Mode::Mono => match config.camera.unwrap_or(0) {
            c if c < n_cams => vec![c],
            c => {
                return Err(bad_argument(format!(
                    "--camera {c}: the recording and calibration have {n_cams} camera(s)"
                )));
            }
        },
        _ => {
            return Err(bad_input(
                &config.input,
                format!("{mode:?} mode needs more cameras than the {n_cams} found"),
            ));
        }
    };
    let truth: Option<Vec<StampedPose>> = match (&config.gt, &recording.ground_truth) {
        (Some(path), _) => Some(read_tum(path).map_err(|e| bad_input(path, e))?),
        (None, Some(_)) => recorded_truth(&recording),
        (None, None) => None,
    };
    let frames = recording.synchronised(crate::io::euroc::DEFAULT_SYNC_TOLERANCE_NS);
    if frames.is_empty() {
        return Err(bad_input(&config.input, "no synchronised camera frames"));
    }
    let aid = if config.no_imu {
        None
    } else {
        inertial_aid(&recording, &calib)
    };
    // The start is the accelerometer's level (or the orientation sensor's attitude), never the
    // ground truth's pose: the truth only scores the run (see `summary.json`), so a recording
    // gives the same trajectory and map with or without it. Without an inertial sensor the
    // start is the identity.
    let level = aid
        .as_ref()
        .and_then(|a| a.level_start(frames[0].t_ns, START_WINDOW_NS, START_SEARCH_NS));
    let start = level.map_or_else(Isometry3::identity, |q| {
        Isometry3::from_parts(nalgebra::Translation3::identity(), q)
    });
    Ok(Inputs {
        recording,
        calib,
        mode,
        cameras,
        truth,
        frames,
        aid,
        start,
    })
}

/// A shipped rig by name or a rig file by path; an unknown name is a bad argument, a bad
/// file bad input naming it.
fn load_rig(name_or_path: &str) -> anyhow::Result<Rig> {
    Rig::load(name_or_path).map_err(|e| match e {
        RigError::Unknown { .. } => bad_argument(format!("--rig: {e}")),
        RigError::Calib { ref path, .. } => bad_input(path.clone(), e),
        e => bad_input(name_or_path, e),
    })
}

/// The topics and folders the streams are in: the flags', else the rig's, else the
/// conventions ([`crate::io::bag`], [`crate::io::euroc`]).
fn stream_names(config: &JobConfig, rig: Option<&Rig>) -> (BagTopics, FolderNames) {
    let mut topics = config.topics.clone();
    let Some(rig) = rig else {
        return (topics, FolderNames::default());
    };
    let by = format!("rig {}", rig.file.name);
    if topics.cameras.is_empty() {
        topics.cameras = rig.file.cameras.iter().map(|c| c.topic.clone()).collect();
        topics.cameras_named_by = Some(by.clone());
    }
    if let Some(imu) = rig
        .file
        .imu
        .as_ref()
        .filter(|i| i.kind == ImuKind::GyroAccel)
        && topics.imu.is_none()
    {
        topics.imu = Some(imu.topic.clone());
        topics.imu_named_by = Some(by);
    }
    (topics, rig.folder_names())
}

/// The recording's own ground truth (`state_groundtruth_estimate0`) as body poses.
pub fn recorded_truth(rec: &EurocRecording) -> Option<Vec<StampedPose>> {
    let gt = rec.ground_truth.as_ref()?;
    Some(
        gt.states
            .iter()
            .map(|s| StampedPose {
                t_ns: s.t_ns,
                world_from_frame: s.world_from_body,
            })
            .collect(),
    )
}

/// The inertial aid from the recording's `imu0` (gyro + accelerometer) or else `orient0`, with
/// the calibration's IMU entry (or the stream's own `sensor.yaml`); `None` without either.
pub fn inertial_aid(rec: &EurocRecording, calib: &Calibration) -> Option<InertialAid> {
    if let Some(imu) = rec.imu.as_ref().filter(|s| s.samples.len() > 1) {
        let c = calib
            .imu
            .clone()
            .filter(|c| c.kind == crate::rig::ImuKind::GyroAccel)
            .or_else(|| imu.calibration.clone())?;
        return Some(InertialAid::new(
            InertialData::Gyro(imu.samples.clone()),
            c,
            BiasParams::default(),
        ));
    }
    let orient = rec.orientation.as_ref().filter(|s| s.samples.len() > 1)?;
    let c = calib
        .imu
        .clone()
        .filter(|c| c.kind == crate::rig::ImuKind::Orientation)
        .or_else(|| orient.calibration.clone())?;
    Some(InertialAid::new(
        InertialData::Orientation(orient.samples.clone()),
        c,
        BiasParams::default(),
    ))
}
