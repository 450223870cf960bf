//! ROS 2 bags in MCAP: one `.mcap` file, a split bag, or a rosbag2 folder (`metadata.yaml`
//! listing its `.mcap` files, or just the files), read as a recording and written from one.
//!
//! Reading is streamed: [`read_bag`] walks every file once in file order with the `mcap`
//! crate's linear reader (chunked or not, zstd / lz4 / none, with or without a summary: the
//! summary is never needed), keeping the IMU, camera info, `/tf_static` and ground-truth
//! messages and, for each image, only its stamp and its place in the file. An image is
//! decoded when its frame is loaded ([`BagImage::read`]), by a reader that moves forward
//! through the file and starts again only when asked for an earlier message. A bag is never
//! held in memory whole. CDR is read in either byte order.
//!
//! Topics: the cameras are `--camera-topics` (or a rig file's topics) when given, else every
//! image topic named `/camN/...` (`sensor_msgs/msg/Image` or `CompressedImage`) by N, else the
//! bag's one image topic; the IMU is `--imu-topic` (or the rig's), else `/imu0`, else the one
//! `sensor_msgs/msg/Imu` topic;
//! the ground truth is `--gt-topic`, else `/gt/pose` (`geometry_msgs/msg/PoseStamped`, the
//! body's pose in the world). Each camera's image stamps are its header stamps; cameras are
//! synchronised by stamp as in an EuRoC folder.
//!
//! Calibration, when the bag carries one: each camera's `camera_info` beside its image topic
//! (`/cam0/image_raw` -> `/cam0/camera_info`; `plumb_bob`, or `rational_polynomial` with its
//! extra terms zero; other models are named as unsupported), and `/tf_static` for where the
//! cameras sit. The body frame is the IMU's frame (its messages' `frame_id`) when there is an
//! IMU, else cam0's. The IMU's noise densities come from its messages' covariances (the
//! per-sample variance is density² x rate), its bias random walks are the defaults.
//! Anything missing leaves the recording without a calibration, with the reason
//! ([`Bag::calibration_problem`]): `--calib FILE` then supplies it.

mod images;
pub mod msgs;
mod write;

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

pub use self::images::{BagImage, BagImages};
pub use self::write::{BagWriteOptions, write_bag};
use super::euroc::{
    CameraStream, EurocError, EurocErrorKind, EurocRecording, GroundTruthState, GroundTruthStream,
    ImageEntry, ImageSource, ImuSample, ImuStream,
};
use crate::rig::{CalibratedCamera, Calibration, Camera, Distortion, ImuCalibration, ImuKind};
use crate::rig::{ImuNoise, Medium};

/// The default topics (see the module docs).
pub const DEFAULT_IMU_TOPIC: &str = "/imu0";
pub const DEFAULT_GT_TOPIC: &str = "/gt/pose";
/// The frame `simulate --format mcap` and [`write_bag`] hang every sensor from.
pub const BODY_FRAME: &str = "body";

/// Which topics hold what (the module docs say the defaults).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct BagTopics {
    /// cam0 first; empty: by convention.
    pub cameras: Vec<String>,
    pub imu: Option<String>,
    pub ground_truth: Option<String>,
    /// Who named `cameras`, for errors (`None`: `--camera-topics`; e.g. `rig aquasensor-v1`).
    pub cameras_named_by: Option<String>,
    /// Who named `imu`, for errors (`None`: `--imu-topic`).
    pub imu_named_by: Option<String>,
    /// When no convention names the cameras, take every image topic in name order rather
    /// than refuse (`inspect`, which lists what a bag holds and processes nothing).
    pub every_image_topic: bool,
}

/// A bag read as a recording.
#[derive(Debug, Clone)]
pub struct Bag {
    /// The streams; cameras' images are [`ImageSource::Bag`] entries.
    pub recording: EurocRecording,
    /// Why `recording.calibration` is `None`, when it is.
    pub calibration_problem: Option<String>,
    /// Every topic, for `inspect`.
    pub topics: Vec<TopicReport>,
    /// The files, in order.
    pub files: Vec<PathBuf>,
}

/// What one topic holds (`inspect`'s `streams` rows, plus what only a bag has).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicReport {
    pub topic: String,
    /// The schema's name as the bag spells it.
    #[serde(rename = "type")]
    pub type_name: String,
    pub message_encoding: String,
    pub count: u64,
    /// 1 / the median interval between header stamps (log times where the type has no
    /// header), when there are two messages or more.
    pub rate_hz: Option<f64>,
    pub bytes: u64,
    /// Image encodings (`mono8`, `rgb8`, `jpeg` ...) and their counts.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub encodings: BTreeMap<String, u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub height: Option<u32>,
    /// Intervals longer than 1.5 median intervals: `[start_ns, length_ns]`, at most 50.
    pub gaps: Vec<[i64; 2]>,
    pub gap_count: usize,
    /// Messages whose stamp is earlier than the one before on the topic.
    pub out_of_order: u64,
    /// Messages that could not be decoded (the first problem in `problem`).
    pub undecodable: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
}

const GAP_FACTOR: f64 = 1.5;
const MAX_LISTED_GAPS: usize = 50;

/// Whether `input` looks like a bag: a `.mcap` file, or a folder with a `metadata.yaml` or
/// `.mcap` files and no `mav0/`.
pub fn is_bag(input: &Path) -> bool {
    if input.is_file() {
        return input
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("mcap"));
    }
    if !input.is_dir() || input.join("mav0").is_dir() {
        return false;
    }
    input.join("metadata.yaml").is_file() || mcap_files_in(input).is_ok_and(|f| !f.is_empty())
}

fn mcap_files_in(dir: &Path) -> Result<Vec<PathBuf>, EurocError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| EurocError::io(dir, e))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
        })
        .collect();
    files.sort();
    Ok(files)
}

fn bag_error(path: &Path, problem: impl Into<String>) -> EurocError {
    EurocError::new(
        path,
        EurocErrorKind::Bag {
            problem: problem.into(),
        },
    )
}

/// The files of a bag, in order: the file itself; a rosbag2 folder's `metadata.yaml`
/// `relative_file_paths`; else the folder's `.mcap` files by name.
///
/// # Errors
/// A missing input, a `metadata.yaml` that cannot be read or names a missing file, a folder
/// without `.mcap` files.
pub fn bag_files(input: &Path) -> Result<Vec<PathBuf>, EurocError> {
    let meta = std::fs::metadata(input).map_err(|e| EurocError::io(input, e))?;
    if meta.is_file() {
        return Ok(vec![input.to_path_buf()]);
    }
    let metadata = input.join("metadata.yaml");
    if metadata.is_file() {
        let text = std::fs::read_to_string(&metadata).map_err(|e| EurocError::io(&metadata, e))?;
        let listed = rosbag2_files(&text).map_err(|p| bag_error(&metadata, p))?;
        let mut files = Vec::new();
        for name in listed {
            let path = input.join(&name);
            if !path.is_file() {
                return Err(bag_error(
                    &metadata,
                    format!("lists {name}, which is not in the folder"),
                ));
            }
            if path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
            {
                files.push(path);
            } else {
                return Err(bag_error(
                    &metadata,
                    format!("lists {name}: only MCAP storage is read (not sqlite3)"),
                ));
            }
        }
        if !files.is_empty() {
            return Ok(files);
        }
    }
    let files = mcap_files_in(input)?;
    if files.is_empty() {
        return Err(bag_error(input, "no .mcap files in the folder"));
    }
    Ok(files)
}

/// `rosbag2_bagfile_information.relative_file_paths` of a `metadata.yaml`.
fn rosbag2_files(text: &str) -> Result<Vec<String>, String> {
    #[derive(serde::Deserialize)]
    struct Info {
        #[serde(default)]
        relative_file_paths: Vec<String>,
    }
    #[derive(serde::Deserialize)]
    struct Metadata {
        rosbag2_bagfile_information: Info,
    }
    let m: Metadata =
        serde_saphyr::from_str(text).map_err(|e| format!("not rosbag2 metadata: {e}"))?;
    Ok(m.rosbag2_bagfile_information.relative_file_paths)
}

/// An image message's leading fields: enough for its stamp, size and encoding.
#[derive(serde::Deserialize)]
struct ImageLead {
    header: msgs::Header,
    height: u32,
    width: u32,
    encoding: String,
}

#[derive(serde::Deserialize)]
struct CompressedLead {
    header: msgs::Header,
    format: String,
}

/// One topic's running tally during the scan.
#[derive(Default)]
struct Tally {
    type_name: String,
    canonical: String,
    message_encoding: String,
    count: u64,
    bytes: u64,
    stamps: Vec<i64>,
    encodings: BTreeMap<String, u64>,
    size: Option<(u32, u32)>,
    undecodable: u64,
    problem: Option<String>,
    /// Images: (stamp, file, ordinal, frame id).
    images: Vec<(i64, usize, u64)>,
    frame_id: Option<String>,
}

impl Tally {
    fn fail(&mut self, problem: String) {
        self.undecodable += 1;
        self.problem.get_or_insert(problem);
    }
}

/// Read a bag (see the module docs): every stream's stamps and samples, the calibration
/// when the bag carries one, and a report of every topic. No image is decoded.
///
/// # Errors
/// A [`EurocErrorKind::Bag`] error naming the file: not MCAP, truncated or corrupt records,
/// an unknown compression, a rosbag2 `metadata.yaml` that cannot be read; a camera or IMU
/// topic named by `topics` that the bag lacks.
pub fn read_bag(input: &Path, topics: &BagTopics, medium: Medium) -> Result<Bag, EurocError> {
    let files = bag_files(input)?;
    let mut tallies: BTreeMap<String, Tally> = BTreeMap::new();
    let mut imu_msgs: BTreeMap<String, Vec<(ImuSample, [f64; 2], String)>> = BTreeMap::new();
    let mut infos: HashMap<String, msgs::CameraInfo> = HashMap::new();
    let mut poses: BTreeMap<String, Vec<(i64, Isometry3<f64>)>> = BTreeMap::new();
    let mut tf: Vec<msgs::TransformStamped> = Vec::new();
    for (file_index, file) in files.iter().enumerate() {
        images::scan(file, &mut |ordinal, message| {
            let channel = &message.channel;
            let tally = tallies.entry(channel.topic.clone()).or_insert_with(|| {
                let type_name = channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                Tally {
                    canonical: msgs::canonical_type(&type_name),
                    type_name,
                    message_encoding: channel.message_encoding.clone(),
                    ..Tally::default()
                }
            });
            tally.count += 1;
            tally.bytes += message.data.len() as u64;
            let log_ns = i64::try_from(message.log_time).unwrap_or(i64::MAX);
            if tally.message_encoding != "cdr" {
                tally.stamps.push(log_ns);
                return;
            }
            let data = &message.data[..];
            match tally.canonical.as_str() {
                msgs::IMAGE => match msgs::decode::<ImageLead>(data) {
                    Ok(m) => {
                        let t = m.header.stamp.ns();
                        tally.stamps.push(t);
                        *tally.encodings.entry(m.encoding).or_default() += 1;
                        tally.size.get_or_insert((m.width, m.height));
                        tally.frame_id.get_or_insert(m.header.frame_id);
                        tally.images.push((t, file_index, ordinal));
                    }
                    Err(e) => tally.fail(e),
                },
                msgs::COMPRESSED_IMAGE => match msgs::decode::<CompressedLead>(data) {
                    Ok(m) => {
                        let t = m.header.stamp.ns();
                        tally.stamps.push(t);
                        *tally.encodings.entry(m.format).or_default() += 1;
                        tally.frame_id.get_or_insert(m.header.frame_id);
                        tally.images.push((t, file_index, ordinal));
                    }
                    Err(e) => tally.fail(e),
                },
                msgs::IMU => match msgs::decode::<msgs::Imu>(data) {
                    Ok(m) => {
                        let t = m.header.stamp.ns();
                        tally.stamps.push(t);
                        let g = m.angular_velocity;
                        let a = m.linear_acceleration;
                        imu_msgs.entry(channel.topic.clone()).or_default().push((
                            ImuSample {
                                t_ns: t,
                                gyro_rad_s: Vector3::new(g.x, g.y, g.z),
                                accel_m_s2: Vector3::new(a.x, a.y, a.z),
                            },
                            [
                                m.angular_velocity_covariance[0],
                                m.linear_acceleration_covariance[0],
                            ],
                            m.header.frame_id,
                        ));
                    }
                    Err(e) => tally.fail(e),
                },
                msgs::CAMERA_INFO => match msgs::decode::<msgs::CameraInfo>(data) {
                    Ok(m) => {
                        tally.stamps.push(m.header.stamp.ns());
                        infos.entry(channel.topic.clone()).or_insert(m);
                    }
                    Err(e) => tally.fail(e),
                },
                msgs::TF_MESSAGE => match msgs::decode::<msgs::TfMessage>(data) {
                    Ok(m) => {
                        tally.stamps.push(log_ns);
                        if channel.topic == "/tf_static" {
                            tf.extend(m.transforms);
                        }
                    }
                    Err(e) => tally.fail(e),
                },
                msgs::POSE_STAMPED => match msgs::decode::<msgs::PoseStamped>(data) {
                    Ok(m) => {
                        let t = m.header.stamp.ns();
                        tally.stamps.push(t);
                        poses
                            .entry(channel.topic.clone())
                            .or_default()
                            .push((t, isometry(&m.pose.position, &m.pose.orientation)));
                    }
                    Err(e) => tally.fail(e),
                },
                // Any other type: its log time (a header is not guaranteed).
                _ => tally.stamps.push(log_ns),
            }
        })?;
    }

    let reports: Vec<TopicReport> = tallies.iter().map(|(topic, t)| report(topic, t)).collect();
    let image_topics: Vec<&String> = tallies
        .iter()
        .filter(|(_, t)| !t.images.is_empty())
        .map(|(topic, _)| topic)
        .collect();
    let camera_topics = choose_cameras(input, topics, &tallies, &image_topics)?;
    let store = Arc::new(BagImages::new(files.clone()));

    let mut cameras = Vec::with_capacity(camera_topics.len());
    for (k, topic) in camera_topics.iter().enumerate() {
        let tally = &tallies[topic];
        let mut images = tally.images.clone();
        images.sort_by_key(|&(t, f, o)| (t, f, o));
        images.dedup_by_key(|&mut (t, _, _)| t);
        let entries = images
            .iter()
            .map(|&(t_ns, file, ordinal)| ImageEntry {
                t_ns,
                source: ImageSource::Bag(BagImage {
                    store: Arc::clone(&store),
                    file,
                    ordinal,
                    topic: topic.clone(),
                }),
            })
            .collect::<Vec<_>>();
        cameras.push(CameraStream {
            name: format!("cam{k}"),
            folder: files[0].clone(),
            listed_rows: entries.len(),
            entries,
            calibration: None,
        });
    }

    let imu_topic = match &topics.imu {
        Some(t) if imu_msgs.contains_key(t) => Some(t.clone()),
        Some(t) => {
            return Err(bag_error(
                input,
                format!(
                    "{} {t}: no sensor_msgs/msg/Imu messages on that topic",
                    topics.imu_named_by.as_deref().unwrap_or("--imu-topic")
                ),
            ));
        }
        None if imu_msgs.contains_key(DEFAULT_IMU_TOPIC) => Some(DEFAULT_IMU_TOPIC.to_string()),
        None if imu_msgs.len() == 1 => imu_msgs.keys().next().cloned(),
        None => None,
    };
    let imu_raw = imu_topic.and_then(|t| imu_msgs.remove(&t).map(|m| (t, m)));
    let imu = imu_raw.as_ref().map(|(topic, msgs)| {
        let mut samples: Vec<ImuSample> = msgs.iter().map(|(s, _, _)| *s).collect();
        samples.sort_by_key(|s| s.t_ns);
        samples.dedup_by_key(|s| s.t_ns);
        ImuStream {
            name: topic.clone(),
            folder: files[0].clone(),
            samples,
            calibration: None,
        }
    });

    let gt_topic = topics
        .ground_truth
        .clone()
        .unwrap_or_else(|| DEFAULT_GT_TOPIC.to_string());
    let ground_truth = poses.remove(&gt_topic).map(|mut p| {
        p.sort_by_key(|(t, _)| *t);
        p.dedup_by_key(|(t, _)| *t);
        GroundTruthStream {
            name: gt_topic.clone(),
            folder: files[0].clone(),
            states: p
                .into_iter()
                .map(|(t_ns, pose)| GroundTruthState {
                    t_ns,
                    world_from_body: pose,
                    velocity_in_world_m_s: None,
                    gyro_bias_rad_s: None,
                    accel_bias_m_s2: None,
                })
                .collect(),
        }
    });

    let imu_frame = imu_raw.as_ref().map(|(_, m)| {
        let rate = rate_hz(&m.iter().map(|(s, _, _)| s.t_ns).collect::<Vec<_>>());
        (
            m.first().map(|(_, _, f)| f.clone()).unwrap_or_default(),
            rate,
            m,
        )
    });
    let calibration = bag_calibration(&camera_topics, &tallies, &infos, &tf, imu_frame, medium);
    let (calibration, calibration_problem) = match calibration {
        Ok(c) => (Some(c), None),
        Err(p) => (None, Some(p)),
    };
    let mut recording = EurocRecording {
        root: input.to_path_buf(),
        cameras,
        imu,
        orientation: None,
        ground_truth,
        calibration,
    };
    if let (Some(stream), Some(c)) = (recording.imu.as_mut(), recording.calibration.as_ref()) {
        stream.calibration = c.imu.clone();
    }
    if let Some(c) = recording.calibration.clone() {
        for (stream, cam) in recording.cameras.iter_mut().zip(c.cameras) {
            stream.calibration = Some(cam);
        }
    }
    Ok(Bag {
        recording,
        calibration_problem,
        topics: reports,
        files,
    })
}

fn choose_cameras(
    input: &Path,
    topics: &BagTopics,
    tallies: &BTreeMap<String, Tally>,
    image_topics: &[&String],
) -> Result<Vec<String>, EurocError> {
    if !topics.cameras.is_empty() {
        for t in &topics.cameras {
            if tallies.get(t).is_none_or(|x| x.images.is_empty()) {
                return Err(bag_error(
                    input,
                    format!(
                        "{}: no image messages on {t} (image topics: {})",
                        topics
                            .cameras_named_by
                            .as_deref()
                            .unwrap_or("--camera-topics"),
                        list(image_topics)
                    ),
                ));
            }
        }
        return Ok(topics.cameras.clone());
    }
    let mut numbered: Vec<(u32, &String)> = image_topics
        .iter()
        .filter_map(|t| {
            let first = t.trim_start_matches('/').split('/').next()?;
            let n = first.strip_prefix("cam")?.parse::<u32>().ok()?;
            Some((n, *t))
        })
        .collect();
    numbered.sort();
    numbered.dedup_by_key(|(n, _)| *n);
    if !numbered.is_empty() {
        return Ok(numbered.into_iter().map(|(_, t)| t.clone()).collect());
    }
    match image_topics {
        [] => Ok(Vec::new()),
        [one] => Ok(vec![(*one).clone()]),
        many if topics.every_image_topic => Ok(many.iter().map(|t| (*t).clone()).collect()),
        many => Err(bag_error(
            input,
            format!(
                "image topics {} are not named /camN/...: name the cameras in order with --camera-topics, or give the --rig that names them",
                list(many)
            ),
        )),
    }
}

fn list(topics: &[&String]) -> String {
    if topics.is_empty() {
        "none".into()
    } else {
        topics
            .iter()
            .map(|t| t.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    }
}

fn isometry(p: &msgs::Vector3, q: &msgs::Quaternion) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
    )
}

/// 1 / the median interval of `stamps` (in the order given).
fn rate_hz(stamps: &[i64]) -> Option<f64> {
    let mut sorted = stamps.to_vec();
    sorted.sort_unstable();
    let mut d: Vec<i64> = sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|&d| d > 0)
        .collect();
    if d.is_empty() {
        return None;
    }
    d.sort_unstable();
    Some(1e9 / d[d.len() / 2] as f64)
}

fn report(topic: &str, t: &Tally) -> TopicReport {
    let rate = rate_hz(&t.stamps);
    let out_of_order = t.stamps.windows(2).filter(|w| w[1] < w[0]).count() as u64;
    let mut sorted = t.stamps.clone();
    sorted.sort_unstable();
    let mut gaps = Vec::new();
    let mut gap_count = 0;
    if let Some(r) = rate {
        let limit = GAP_FACTOR * 1e9 / r;
        for w in sorted.windows(2) {
            if (w[1] - w[0]) as f64 > limit {
                gap_count += 1;
                if gaps.len() < MAX_LISTED_GAPS {
                    gaps.push([w[0], w[1] - w[0]]);
                }
            }
        }
    }
    let problem = if t.message_encoding != "cdr" {
        Some(format!(
            "message encoding {:?} is not CDR: not decoded",
            t.message_encoding
        ))
    } else {
        t.problem.clone()
    };
    TopicReport {
        topic: topic.to_string(),
        type_name: t.type_name.clone(),
        message_encoding: t.message_encoding.clone(),
        count: t.count,
        rate_hz: rate,
        bytes: t.bytes,
        encodings: t.encodings.clone(),
        width: t.size.map(|s| s.0),
        height: t.size.map(|s| s.1),
        gaps,
        gap_count,
        out_of_order,
        undecodable: t.undecodable,
        problem,
    }
}

/// `camera_info` beside an image topic: `/a/image_raw[/compressed]` -> `/a/camera_info`.
pub(crate) fn info_topic(image_topic: &str) -> String {
    let trimmed = image_topic
        .strip_suffix("/compressed")
        .unwrap_or(image_topic);
    match trimmed.rsplit_once('/') {
        Some((ns, _)) => format!("{ns}/camera_info"),
        None => "camera_info".to_string(),
    }
}

/// A camera from its `CameraInfo`.
fn camera_from_info(name: &str, info: &msgs::CameraInfo) -> Result<Camera, String> {
    let model = info.distortion_model.as_str();
    let d = &info.d;
    let extra_zero = d.iter().skip(5).all(|&c| c == 0.0);
    let dist = match model {
        "plumb_bob" | "rational_polynomial" if extra_zero => {
            let mut c = [0.0; 5];
            for (dst, src) in c.iter_mut().zip(d) {
                *dst = *src;
            }
            Distortion::from_coefficients(&c)
                .ok_or_else(|| format!("{name}: bad distortion coefficients"))?
        }
        "rational_polynomial" => {
            return Err(format!(
                "{name}: rational_polynomial with nonzero k4..k6 is not supported (plumb_bob)"
            ));
        }
        "" if d.iter().all(|&c| c == 0.0) => Distortion::default(),
        other => {
            return Err(format!(
                "{name}: distortion_model {other:?} is not supported (plumb_bob, rational_polynomial)"
            ));
        }
    };
    let k = &info.k;
    if !(k[0] > 0.0 && k[4] > 0.0) {
        return Err(format!("{name}: camera_info has no intrinsics (K is zero)"));
    }
    Ok(Camera {
        name: name.to_string(),
        width: info.width,
        height: info.height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
        dist,
    })
}

/// `a_from_b` through the static transforms (each is `parent_from_child`), by a breadth-first
/// walk of the tree in both directions.
fn static_transform(tf: &[msgs::TransformStamped], a: &str, b: &str) -> Option<Isometry3<f64>> {
    if a == b {
        return Some(Isometry3::identity());
    }
    let mut edges: HashMap<&str, Vec<(&str, Isometry3<f64>)>> = HashMap::new();
    for t in tf {
        let parent = t.header.frame_id.trim_start_matches('/');
        let child = t.child_frame_id.trim_start_matches('/');
        let p_from_c = isometry(&t.transform.translation, &t.transform.rotation);
        edges.entry(parent).or_default().push((child, p_from_c));
        edges
            .entry(child)
            .or_default()
            .push((parent, p_from_c.inverse()));
    }
    let a = a.trim_start_matches('/');
    let b = b.trim_start_matches('/');
    let mut seen: HashMap<&str, Isometry3<f64>> = HashMap::from([(a, Isometry3::identity())]);
    let mut queue = VecDeque::from([a]);
    while let Some(f) = queue.pop_front() {
        let a_from_f = seen[f];
        for (g, f_from_g) in edges.get(f).into_iter().flatten() {
            if !seen.contains_key(g) {
                seen.insert(g, a_from_f * f_from_g);
                queue.push_back(g);
            }
        }
    }
    seen.get(b).copied()
}

type ImuMessages = Vec<(ImuSample, [f64; 2], String)>;

fn bag_calibration(
    camera_topics: &[String],
    tallies: &BTreeMap<String, Tally>,
    infos: &HashMap<String, msgs::CameraInfo>,
    tf: &[msgs::TransformStamped],
    imu: Option<(String, Option<f64>, &ImuMessages)>,
    medium: Medium,
) -> Result<Calibration, String> {
    if camera_topics.is_empty() {
        return Err("no camera topics".into());
    }
    let mut cams = Vec::with_capacity(camera_topics.len());
    for (k, topic) in camera_topics.iter().enumerate() {
        let it = info_topic(topic);
        let info = infos
            .get(&it)
            .ok_or_else(|| format!("no {it} (sensor_msgs/msg/CameraInfo) for {topic}"))?;
        let camera = camera_from_info(&format!("cam{k}"), info)?;
        let frame = if info.header.frame_id.is_empty() {
            tallies[topic].frame_id.clone().unwrap_or_default()
        } else {
            info.header.frame_id.clone()
        };
        cams.push((camera, frame, rate_hz(&tallies[topic].stamps)));
    }
    let body_frame = match &imu {
        Some((f, _, _)) => f.clone(),
        None => cams[0].1.clone(),
    };
    let mut cameras = Vec::with_capacity(cams.len());
    for (camera, frame, rate) in cams {
        let body_from_cam = static_transform(tf, &body_frame, &frame).ok_or_else(|| {
            format!("no /tf_static path from the body frame {body_frame:?} to the camera frame {frame:?}")
        })?;
        cameras.push(CalibratedCamera {
            camera,
            body_from_cam,
            rate_hz: rate,
        });
    }
    let imu = imu.map(|(_, rate, msgs)| {
        let rate = rate.unwrap_or(200.0);
        let defaults = ImuNoise::default();
        let density = |k: usize, default: f64| {
            let var: Vec<f64> = msgs.iter().map(|(_, c, _)| c[k]).collect();
            var.first()
                .copied()
                .filter(|v| *v > 0.0 && v.is_finite())
                .map_or(default, |v| (v / rate).sqrt())
        };
        ImuCalibration {
            kind: ImuKind::GyroAccel,
            body_from_imu: Isometry3::identity(),
            rate_hz: rate,
            noise: ImuNoise {
                gyro_noise_density_rad_s_sqrt_hz: density(
                    0,
                    defaults.gyro_noise_density_rad_s_sqrt_hz,
                ),
                accel_noise_density_m_s2_sqrt_hz: density(
                    1,
                    defaults.accel_noise_density_m_s2_sqrt_hz,
                ),
                ..defaults
            },
            time_offset_ns: 0,
        }
    });
    let calib = Calibration {
        medium,
        cameras,
        imu,
    };
    calib.validate().map_err(|e| e.to_string())?;
    Ok(calib)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tf(parent: &str, child: &str, x: f64) -> msgs::TransformStamped {
        msgs::TransformStamped {
            header: msgs::Header {
                stamp: msgs::Time::default(),
                frame_id: parent.into(),
            },
            child_frame_id: child.into(),
            transform: msgs::Transform {
                translation: msgs::Vector3 { x, y: 0.0, z: 0.0 },
                rotation: msgs::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: std::f64::consts::FRAC_1_SQRT_2,
                    w: std::f64::consts::FRAC_1_SQRT_2,
                },
            },
        }
    }

    #[test]
    fn static_transforms_chain_both_ways() {
        let tree = [tf("body", "imu", 1.0), tf("body", "cam0", 2.0)];
        let imu_from_cam = static_transform(&tree, "imu", "cam0").unwrap();
        let body_from_imu = static_transform(&tree, "body", "imu").unwrap();
        let body_from_cam = static_transform(&tree, "/body", "cam0").unwrap();
        assert!((body_from_imu * imu_from_cam).to_homogeneous().relative_eq(
            &body_from_cam.to_homogeneous(),
            1e-12,
            1e-12
        ));
        assert!(static_transform(&tree, "imu", "nowhere").is_none());
        assert_eq!(
            static_transform(&tree, "x", "x"),
            Some(Isometry3::identity())
        );
    }

    #[test]
    fn camera_info_beside_the_image_topic() {
        assert_eq!(info_topic("/cam0/image_raw"), "/cam0/camera_info");
        assert_eq!(
            info_topic("/cam0/image_raw/compressed"),
            "/cam0/camera_info"
        );
        assert_eq!(info_topic("/a/b/image"), "/a/b/camera_info");
    }

    #[test]
    fn camera_info_models() {
        let mut info = msgs::CameraInfo {
            header: msgs::Header::default(),
            height: 480,
            width: 640,
            distortion_model: "plumb_bob".into(),
            d: vec![-0.1, 0.01, 0.001, -0.002, 0.0],
            k: [500.0, 0.0, 320.0, 0.0, 501.0, 240.0, 0.0, 0.0, 1.0],
            r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p: [0.0; 12],
            binning_x: 0,
            binning_y: 0,
            roi: msgs::RegionOfInterest::default(),
        };
        let c = camera_from_info("cam0", &info).unwrap();
        assert_eq!((c.fx, c.fy, c.cx, c.cy), (500.0, 501.0, 320.0, 240.0));
        assert_eq!((c.dist.k1, c.dist.p2), (-0.1, -0.002));
        info.distortion_model = "rational_polynomial".into();
        info.d = vec![-0.1, 0.01, 0.001, -0.002, 0.0, 0.0, 0.0, 0.0];
        assert!(camera_from_info("cam0", &info).is_ok());
        info.d[6] = 0.3;
        assert!(camera_from_info("cam0", &info).is_err());
        info.distortion_model = "equidistant".into();
        let e = camera_from_info("cam0", &info).unwrap_err();
        assert!(
            e.contains("equidistant") && e.contains("not supported"),
            "{e}"
        );
    }

    #[test]
    fn rosbag2_metadata_lists_files() {
        let text = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths:\n    - a_0.mcap\n    - a_1.mcap\n  duration:\n    nanoseconds: 5\n";
        assert_eq!(rosbag2_files(text).unwrap(), vec!["a_0.mcap", "a_1.mcap"]);
        assert!(rosbag2_files("x: 1").is_err());
    }

    #[test]
    fn rates_and_gaps() {
        let mut t = Tally {
            message_encoding: "cdr".into(),
            ..Tally::default()
        };
        t.stamps = vec![0, 100, 200, 300, 250, 700, 800];
        let r = report("/x", &t);
        assert_eq!(r.rate_hz, Some(1e9 / 100.0));
        assert_eq!(r.out_of_order, 1);
        assert_eq!(r.gap_count, 1);
        assert_eq!(r.gaps, vec![[300, 400]]);
    }
}
