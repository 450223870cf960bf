//! `reefmap inspect BAG [--json]`: what a ROS 2 bag holds (see [`crate::io::bag`]).
//!
//! One stream per topic, with the stable keys of `inspect` (`name` is the topic, `type` the
//! ROS type, `kind` `image`, `imu`, `camera_info` or `other`) and what only a bag has: bytes, message
//! encoding, image encodings seen, out-of-order stamps, undecodable messages. Rates and gaps
//! are those of the header stamps (of the log times for types without a header). Also: the
//! topics chosen as cameras, IMU and ground truth, the synchronised frames, the calibration
//! the bag carries or why it has none. A bag without images is bad input: one line, exit 2.

use std::path::Path;

use serde::Serialize;

use super::inspect::{CalibrationReport, GapReport, Timings, calibration_report};
use crate::io::bag::{BagTopics, TopicReport, msgs, read_bag};
use crate::io::euroc::{DEFAULT_SYNC_TOLERANCE_NS, EurocError};
use crate::rig::{Calibration, Medium};

/// The `--json` object of a bag.
#[derive(Debug, Clone, Serialize)]
pub struct BagReport {
    pub input: String,
    /// `mcap`.
    pub format: &'static str,
    pub files: Vec<String>,
    pub streams: Vec<BagStream>,
    pub gaps: Vec<GapReport>,
    /// The camera topics, cam0 first.
    pub cameras: Vec<String>,
    pub imu: Option<String>,
    pub ground_truth: Option<String>,
    pub synchronised_frames: usize,
    pub sync_tolerance_ms: f64,
    pub calibration: Option<CalibrationReport>,
    pub calibration_problem: Option<String>,
    pub warnings: Vec<String>,
    pub timings: Timings,
}

/// One topic.
#[derive(Debug, Clone, Serialize)]
pub struct BagStream {
    pub name: String,
    /// `image`, `imu`, `camera_info` or `other`.
    pub kind: &'static str,
    #[serde(flatten)]
    pub topic: TopicReport,
    /// The most common image encoding.
    pub encoding: Option<String>,
}

fn kind(type_name: &str) -> &'static str {
    match msgs::canonical_type(type_name).as_str() {
        msgs::IMAGE | msgs::COMPRESSED_IMAGE => "image",
        msgs::IMU => "imu",
        msgs::CAMERA_INFO => "camera_info",
        _ => "other",
    }
}

/// Whether the bag's cameras are several image topics that no convention orders.
fn unconventional(bag: &crate::io::bag::Bag) -> bool {
    let names: Vec<&str> = bag
        .topics
        .iter()
        .filter(|t| kind(&t.type_name) == "image" && t.count > 0)
        .map(|t| t.topic.as_str())
        .collect();
    names.len() > 1
        && !names.iter().all(|t| {
            t.trim_start_matches('/')
                .split('/')
                .next()
                .and_then(|f| f.strip_prefix("cam"))
                .is_some_and(|n| n.parse::<u32>().is_ok())
        })
}

/// Inspect a bag (timings left at 0).
///
/// # Errors
/// The reader's error; a bag without image messages.
pub fn inspect_bag(input: &Path) -> Result<(BagReport, Option<Calibration>), EurocError> {
    let topics = BagTopics {
        every_image_topic: true,
        ..BagTopics::default()
    };
    let bag = read_bag(input, &topics, Medium::Air)?;
    let mut warnings = Vec::new();
    if unconventional(&bag) {
        warnings.push(
            "the image topics are not named /camN/...: process needs --camera-topics in order, or a --rig that names them"
                .to_string(),
        );
    }
    let mut gaps = Vec::new();
    let streams: Vec<BagStream> = bag
        .topics
        .iter()
        .map(|t| {
            let period_s = t.rate_hz.map_or(0.0, |r| 1.0 / r);
            for &[after, length] in &t.gaps {
                gaps.push(GapReport {
                    stream: t.topic.clone(),
                    after_ns: after,
                    before_ns: after + length,
                    duration_s: length as f64 * 1e-9,
                    median_period_s: period_s,
                });
            }
            if t.out_of_order > 0 {
                warnings.push(format!(
                    "{}: {} message(s) stamped earlier than the one before",
                    t.topic, t.out_of_order
                ));
            }
            if let Some(p) = &t.problem {
                warnings.push(format!("{}: {p}", t.topic));
            }
            BagStream {
                name: t.topic.clone(),
                kind: kind(&t.type_name),
                encoding: t
                    .encodings
                    .iter()
                    .max_by_key(|(_, n)| **n)
                    .map(|(e, _)| e.clone()),
                topic: t.clone(),
            }
        })
        .collect();
    if !streams
        .iter()
        .any(|s| s.kind == "image" && s.topic.count > 0)
    {
        let types: Vec<String> = bag
            .topics
            .iter()
            .map(|t| format!("{} ({})", t.topic, t.type_name))
            .collect();
        return Err(EurocError::new(
            input,
            crate::io::euroc::EurocErrorKind::Bag {
                problem: format!(
                    "no images in the bag (no sensor_msgs/msg/Image or CompressedImage topic; it holds {})",
                    if types.is_empty() {
                        "no messages".to_string()
                    } else {
                        types.join(", ")
                    }
                ),
            },
        ));
    }
    let rec = &bag.recording;
    let cameras: Vec<String> = rec
        .cameras
        .iter()
        .filter_map(|c| match c.entries.first().map(|e| &e.source) {
            Some(crate::io::euroc::ImageSource::Bag(b)) => Some(b.topic.clone()),
            _ => None,
        })
        .collect();
    let report = BagReport {
        input: input.display().to_string(),
        format: "mcap",
        files: bag.files.iter().map(|f| f.display().to_string()).collect(),
        streams,
        gaps,
        cameras,
        imu: rec.imu.as_ref().map(|i| i.name.clone()),
        ground_truth: rec.ground_truth.as_ref().map(|g| g.name.clone()),
        synchronised_frames: rec.synchronised(DEFAULT_SYNC_TOLERANCE_NS).len(),
        sync_tolerance_ms: DEFAULT_SYNC_TOLERANCE_NS as f64 * 1e-6,
        calibration: rec.calibration.as_ref().map(calibration_report),
        calibration_problem: bag.calibration_problem,
        warnings,
        timings: Timings { total_ms: 0.0 },
    };
    Ok((report, bag.recording.calibration))
}

/// The human-readable report.
pub fn render_bag_table(r: &BagReport) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "ROS 2 bag {} ({} file(s))", r.input, r.files.len());
    let _ = writeln!(
        s,
        "{:<32} {:<11} {:<32} {:>8} {:>9} {:>10} {:<10} {:>12} {:>5}",
        "topic", "kind", "type", "count", "rate_hz", "size", "encoding", "bytes", "gaps"
    );
    for st in &r.streams {
        let size = match (st.topic.width, st.topic.height) {
            (Some(w), Some(h)) => format!("{w}x{h}"),
            _ => "-".to_string(),
        };
        let _ = writeln!(
            s,
            "{:<32} {:<11} {:<32} {:>8} {:>9} {:>10} {:<10} {:>12} {:>5}",
            st.name,
            st.kind,
            st.topic.type_name,
            st.topic.count,
            st.topic
                .rate_hz
                .map_or_else(|| "-".to_string(), |v| format!("{v:.2}")),
            size,
            st.encoding.clone().unwrap_or_else(|| "-".into()),
            st.topic.bytes,
            st.topic.gap_count
        );
    }
    let _ = writeln!(
        s,
        "cameras: {}; imu: {}; ground truth: {}; {} synchronised frames",
        if r.cameras.is_empty() {
            "-".to_string()
        } else {
            r.cameras.join(", ")
        },
        r.imu.as_deref().unwrap_or("-"),
        r.ground_truth.as_deref().unwrap_or("-"),
        r.synchronised_frames
    );
    match (&r.calibration, &r.calibration_problem) {
        (Some(c), _) => {
            let _ = writeln!(
                s,
                "calibration: {} camera(s) from camera_info and /tf_static{}",
                c.cameras.len(),
                if c.imu.is_some() { ", IMU" } else { "" }
            );
        }
        (None, Some(p)) => {
            let _ = writeln!(s, "calibration: none ({p}): give --calib FILE to process");
        }
        (None, None) => {}
    }
    for w in &r.warnings {
        let _ = writeln!(s, "warning: {w}");
    }
    s
}
