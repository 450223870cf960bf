//! `viz.mcap`: a run to open in Foxglove. Foxglove's own schemas (`foxglove.*`), JSON-encoded
//! with their JSON Schemas (bytes as base64, times as `{sec, nsec}`), which Foxglove reads as
//! it reads its protobuf ones; zstd chunks.
//!
//! Topics:
//! - `/tf` (`foxglove.FrameTransform`): `world` -> `body` at every frame, and `body` -> `camN`
//!   once at the first;
//! - `/trajectory` (`foxglove.PosesInFrame`): the body's path so far, at every keyframe and at
//!   the last frame (the adjusted poses the run wrote, not the ones it had at that frame);
//! - `/cloud` (`foxglove.PointCloud`): the map as it grows, [`CLOUD_SNAPSHOTS`] times evenly
//!   spread over the run (the points fused so far, not yet pruned), then the final cloud at
//!   the last frame; `x y z` float32;
//! - `/mesh` (`foxglove.SceneUpdate`): the mesh as one triangle list at the last frame;
//! - `/camera/keyframe` (`foxglove.CompressedImage`): the reference camera's image (JPEG) at
//!   every keyframe (cam0, or a monocular run's `--camera`);
//! - `/status` (`reefmap.FrameStatus`, JSON): each frame's tracks, correspondences, inliers,
//!   whether it was lost, its pose source and whether it is a keyframe.

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

use base64::Engine as _;
use nalgebra::{Isometry3, Vector3};
use serde_json::{Value, json};

use crate::io::euroc::SyncedFrame;
use crate::io::tum::StampedPose;
use crate::odometry::FrameStatus;
use crate::rig::Calibration;

/// The file's name in the output folder.
pub const VIZ_FILE: &str = "viz.mcap";

/// What [`write_viz`] wrote, and how long it took (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VizReport {
    pub messages: u64,
    pub keyframe_images: usize,
    pub ms: f64,
}

/// Times the map is shown as it grows on `/cloud`, before the final cloud.
pub const CLOUD_SNAPSHOTS: usize = 4;

/// The map's points at a moment of the run: `(t_ns, positions in the world frame)`.
pub(super) type CloudSnapshot = (i64, Vec<Vector3<f32>>);

/// When the run takes its cloud snapshots: [`CLOUD_SNAPSHOTS`] times evenly spread between the
/// first and the last frame (both left out).
pub(super) struct SnapshotClock {
    /// The times still to come, latest first.
    due: Vec<i64>,
}

impl SnapshotClock {
    pub fn new(frames: &[SyncedFrame]) -> Self {
        let due = match (frames.first(), frames.last()) {
            (Some(a), Some(b)) if b.t_ns > a.t_ns => {
                let span = (b.t_ns - a.t_ns) as f64;
                let n = CLOUD_SNAPSHOTS as f64 + 1.0;
                (1..=CLOUD_SNAPSHOTS)
                    .rev()
                    .map(|k| a.t_ns + (span * k as f64 / n).round() as i64)
                    .collect()
            }
            _ => Vec::new(),
        };
        Self { due }
    }

    /// Whether a snapshot is due at a frame stamped `t_ns` (frames in time order): true once
    /// for every due time `t_ns` has reached (several passed at once are one snapshot).
    pub fn due(&mut self, t_ns: i64) -> bool {
        let mut passed = false;
        while self.due.last().is_some_and(|&d| d <= t_ns) {
            self.due.pop();
            passed = true;
        }
        passed
    }
}

/// What a run holds in memory for the files people look at (`viz.mcap`, `report.html`): no
/// output is read back from disk.
pub(super) struct Views<'a> {
    pub body_poses: &'a [StampedPose],
    pub statuses: &'a [FrameStatus],
    /// The map's points (`cloud.ply`), world frame.
    pub cloud: Option<&'a [Vector3<f32>]>,
    /// The map as it grew, in time order.
    pub snapshots: &'a [CloudSnapshot],
    /// The mesh (`mesh.ply`).
    pub mesh: Option<&'a crate::map::Mesh>,
    /// The camera whose keyframe images are shown: the mode's reference (a monocular run's
    /// `--camera`).
    pub camera: usize,
}

const TIME: &str = r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}}"#;
const VECTOR3: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"}}}"#;
const QUATERNION: &str = r#"{"type":"object","properties":{"x":{"type":"number"},"y":{"type":"number"},"z":{"type":"number"},"w":{"type":"number"}}}"#;

fn pose_schema() -> String {
    format!(
        r#"{{"type":"object","properties":{{"position":{VECTOR3},"orientation":{QUATERNION}}}}}"#
    )
}

/// The JSON Schema of each schema written (Foxglove's field names and types).
fn schema(name: &str) -> String {
    let pose = pose_schema();
    let body = match name {
        "foxglove.FrameTransform" => format!(
            r#""properties":{{"timestamp":{TIME},"parent_frame_id":{{"type":"string"}},"child_frame_id":{{"type":"string"}},"translation":{VECTOR3},"rotation":{QUATERNION}}}"#
        ),
        "foxglove.PosesInFrame" => format!(
            r#""properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"poses":{{"type":"array","items":{pose}}}}}"#
        ),
        "foxglove.PointCloud" => format!(
            r#""properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"pose":{pose},"point_stride":{{"type":"integer","minimum":0}},"fields":{{"type":"array","items":{{"type":"object","properties":{{"name":{{"type":"string"}},"offset":{{"type":"integer","minimum":0}},"type":{{"type":"integer"}}}}}}}},"data":{{"type":"string","contentEncoding":"base64"}}}}"#
        ),
        "foxglove.SceneUpdate" => {
            let color = r#"{"type":"object","properties":{"r":{"type":"number"},"g":{"type":"number"},"b":{"type":"number"},"a":{"type":"number"}}}"#;
            let triangles = format!(
                r#"{{"type":"array","items":{{"type":"object","properties":{{"pose":{pose},"points":{{"type":"array","items":{VECTOR3}}},"color":{color},"colors":{{"type":"array","items":{color}}},"indices":{{"type":"array","items":{{"type":"integer","minimum":0}}}}}}}}}}"#
            );
            let list = r#"{"type":"array","items":{"type":"object"}}"#;
            format!(
                r#""properties":{{"deletions":{list},"entities":{{"type":"array","items":{{"type":"object","properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"id":{{"type":"string"}},"lifetime":{TIME},"frame_locked":{{"type":"boolean"}},"metadata":{list},"arrows":{list},"cubes":{list},"spheres":{list},"cylinders":{list},"lines":{list},"triangles":{triangles},"texts":{list},"models":{list}}}}}}}}}"#
            )
        }
        "foxglove.CompressedImage" => format!(
            r#""properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"data":{{"type":"string","contentEncoding":"base64"}},"format":{{"type":"string"}}}}"#
        ),
        _ => r#""properties":{"t_ns":{"type":"integer"},"tracks":{"type":"integer"},"correspondences":{"type":"integer"},"inliers":{"type":"integer"},"lost":{"type":"boolean"},"source":{"type":"string"},"keyframe":{"type":"boolean"}}"#.to_string(),
    };
    format!(r#"{{"title":"{name}","type":"object",{body}}}"#)
}

fn time(t_ns: i64) -> Value {
    let t = t_ns.max(0);
    json!({"sec": t / 1_000_000_000, "nsec": t % 1_000_000_000})
}

fn vector(v: &Vector3<f64>) -> Value {
    json!({"x": v.x, "y": v.y, "z": v.z})
}

fn pose(p: &Isometry3<f64>) -> Value {
    let q = p.rotation;
    json!({
        "position": vector(&p.translation.vector),
        "orientation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
    })
}

fn transform(t_ns: i64, parent: &str, child: &str, p: &Isometry3<f64>) -> Value {
    let q = p.rotation;
    json!({
        "timestamp": time(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": vector(&p.translation.vector),
        "rotation": {"x": q.i, "y": q.j, "z": q.k, "w": q.w},
    })
}

/// A `foxglove.PointCloud` of `points` (world frame, `x y z` float32) at `t_ns`.
fn cloud_message(t_ns: i64, points: &[Vector3<f32>]) -> Value {
    let mut data = Vec::with_capacity(points.len() * 12);
    for p in points {
        for c in [p.x, p.y, p.z] {
            data.extend_from_slice(&c.to_le_bytes());
        }
    }
    json!({
        "timestamp": time(t_ns), "frame_id": "world", "pose": pose(&Isometry3::identity()),
        "point_stride": 12,
        "fields": [
            {"name": "x", "offset": 0, "type": 7},
            {"name": "y", "offset": 4, "type": 7},
            {"name": "z", "offset": 8, "type": 7},
        ],
        "data": base64::engine::general_purpose::STANDARD.encode(&data),
    })
}

struct Viz<W: std::io::Write + std::io::Seek> {
    writer: mcap::Writer<W>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

impl<W: std::io::Write + std::io::Seek> Viz<W> {
    fn channel(&mut self, topic: &'static str, schema_name: &str) -> mcap::McapResult<u16> {
        if let Some(&id) = self.channels.get(topic) {
            return Ok(id);
        }
        let schema_id =
            self.writer
                .add_schema(schema_name, "jsonschema", schema(schema_name).as_bytes())?;
        let id = self
            .writer
            .add_channel(schema_id, topic, "json", &BTreeMap::new())?;
        self.channels.insert(topic, id);
        Ok(id)
    }

    fn put(
        &mut self,
        topic: &'static str,
        schema_name: &str,
        t_ns: i64,
        msg: &Value,
    ) -> anyhow::Result<()> {
        let id = self.channel(topic, schema_name)?;
        let data = serde_json::to_vec(msg)?;
        self.sequence = self.sequence.wrapping_add(1);
        let log_time = u64::try_from(t_ns.max(0)).unwrap_or(0);
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: self.sequence,
                log_time,
                publish_time: log_time,
            },
            &data,
        )?;
        Ok(())
    }
}

/// A keyframe's image of `camera` as JPEG, decoded again from the recording.
fn keyframe_jpeg(frame: &SyncedFrame, camera: usize) -> anyhow::Result<Vec<u8>> {
    let image = frame
        .images
        .get(camera)
        .ok_or_else(|| anyhow::anyhow!("a frame without camera {camera}'s image"))?
        .read()
        .map_err(|e| crate::error::bad_input(&e.path, &e.kind))?;
    let mut bytes = Vec::new();
    let encoder = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, 85);
    if image.color().has_color() {
        image::DynamicImage::ImageRgb8(image.to_rgb8()).write_with_encoder(encoder)?;
    } else {
        image::DynamicImage::ImageLuma8(image.to_luma8()).write_with_encoder(encoder)?;
    }
    Ok(bytes)
}

/// Write `out/viz.mcap` from what the run holds in memory (`views`: its poses, statuses,
/// cloud and mesh) and its keyframes' images, decoded again; atomically (a temporary file
/// renamed at the end). Returns what was written and the time it took.
///
/// # Errors
/// A keyframe image that cannot be read again, I/O.
pub(super) fn write_viz(
    out: &Path,
    frames: &[SyncedFrame],
    calib: &Calibration,
    views: &Views<'_>,
) -> anyhow::Result<VizReport> {
    let started = std::time::Instant::now();
    let path = out.join(VIZ_FILE);
    let tmp = crate::io::atomic::temporary_path(&path);
    let result = write_to(&tmp, frames, calib, views);
    match result {
        Ok(report) => {
            std::fs::rename(&tmp, &path).map_err(|e| crate::error::bad_input(&path, e))?;
            Ok(VizReport {
                ms: started.elapsed().as_secs_f64() * 1e3,
                ..report
            })
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn write_to(
    tmp: &Path,
    frames: &[SyncedFrame],
    calib: &Calibration,
    views: &Views<'_>,
) -> anyhow::Result<VizReport> {
    let (body_poses, statuses) = (views.body_poses, views.statuses);
    let file = std::fs::File::create(tmp).map_err(|e| crate::error::bad_input(tmp, e))?;
    let writer = mcap::WriteOptions::new()
        .library(concat!("reefmap ", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .create(BufWriter::new(file))?;
    let mut viz = Viz {
        writer,
        channels: BTreeMap::new(),
        sequence: 0,
    };
    let Some(first) = body_poses.first() else {
        viz.writer.finish()?;
        return Ok(VizReport::default());
    };
    for (k, c) in calib.cameras.iter().enumerate() {
        let child = format!("cam{k}");
        viz.put(
            "/tf",
            "foxglove.FrameTransform",
            first.t_ns,
            &transform(first.t_ns, "body", &child, &c.body_from_cam),
        )?;
    }
    // Statuses in time order among the frames' messages.
    let mut pending = statuses.iter().peekable();
    let mut put_statuses = |viz: &mut Viz<_>, until: i64| -> anyhow::Result<()> {
        while let Some(s) = pending.next_if(|s| s.t_ns <= until) {
            viz.put(
                "/status",
                "reefmap.FrameStatus",
                s.t_ns,
                &json!({
                    "t_ns": s.t_ns, "tracks": s.tracks, "correspondences": s.correspondences,
                    "inliers": s.inliers, "lost": s.lost, "source": s.source.as_str(),
                    "keyframe": s.keyframe,
                }),
            )?;
        }
        Ok(())
    };
    let keyframes: std::collections::BTreeSet<i64> = statuses
        .iter()
        .filter(|s| s.keyframe)
        .map(|s| s.t_ns)
        .collect();
    let by_time: BTreeMap<i64, &SyncedFrame> = frames.iter().map(|f| (f.t_ns, f)).collect();
    let mut keyframe_images = 0;
    let last = body_poses.len() - 1;
    let mut snapshots = views.snapshots.iter().peekable();
    for (i, p) in body_poses.iter().enumerate() {
        put_statuses(&mut viz, p.t_ns)?;
        while let Some((t, points)) = snapshots.next_if(|(t, _)| *t <= p.t_ns) {
            viz.put(
                "/cloud",
                "foxglove.PointCloud",
                *t,
                &cloud_message(*t, points),
            )?;
        }
        viz.put(
            "/tf",
            "foxglove.FrameTransform",
            p.t_ns,
            &transform(p.t_ns, "world", "body", &p.world_from_frame),
        )?;
        let keyframe = keyframes.contains(&p.t_ns);
        if keyframe || i == last {
            let poses: Vec<Value> = body_poses[..=i]
                .iter()
                .map(|q| pose(&q.world_from_frame))
                .collect();
            viz.put(
                "/trajectory",
                "foxglove.PosesInFrame",
                p.t_ns,
                &json!({"timestamp": time(p.t_ns), "frame_id": "world", "poses": poses}),
            )?;
        }
        if keyframe && let Some(frame) = by_time.get(&p.t_ns) {
            let jpeg = keyframe_jpeg(frame, views.camera)?;
            viz.put(
                "/camera/keyframe",
                "foxglove.CompressedImage",
                p.t_ns,
                &json!({
                    "timestamp": time(p.t_ns), "frame_id": format!("cam{}", views.camera),
                    "data": base64::engine::general_purpose::STANDARD.encode(&jpeg),
                    "format": "jpeg",
                }),
            )?;
            keyframe_images += 1;
        }
    }
    put_statuses(&mut viz, i64::MAX)?;
    let t_end = body_poses[last].t_ns;
    let identity = pose(&Isometry3::identity());
    if let Some(cloud) = views.cloud {
        viz.put(
            "/cloud",
            "foxglove.PointCloud",
            t_end,
            &cloud_message(t_end, cloud),
        )?;
    }
    if let Some(mesh) = views.mesh {
        let points: Vec<Value> = mesh
            .vertices
            .iter()
            .map(|v| json!({"x": v.x, "y": v.y, "z": v.z}))
            .collect();
        let indices: Vec<u32> = mesh.triangles.iter().flatten().copied().collect();
        viz.put(
            "/mesh",
            "foxglove.SceneUpdate",
            t_end,
            &json!({
                "deletions": [],
                "entities": [{
                    "timestamp": time(t_end), "frame_id": "world", "id": "reef",
                    "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
                    "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
                    "triangles": [{
                        "pose": identity, "points": points,
                        "color": {"r": 0.85, "g": 0.62, "b": 0.45, "a": 1.0},
                        "colors": [], "indices": indices,
                    }],
                    "texts": [], "models": [],
                }],
            }),
        )?;
    }
    let messages = u64::from(viz.sequence);
    viz.writer.finish()?;
    Ok(VizReport {
        messages,
        keyframe_images,
        ms: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_schema_is_json_with_its_title() {
        for name in [
            "foxglove.FrameTransform",
            "foxglove.PosesInFrame",
            "foxglove.PointCloud",
            "foxglove.SceneUpdate",
            "foxglove.CompressedImage",
            "reefmap.FrameStatus",
        ] {
            let v: Value =
                serde_json::from_str(&schema(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert_eq!(v["title"], name);
            assert!(v["properties"].is_object(), "{name}");
        }
    }

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        assert_eq!(
            time(1_700_000_000_250_000_000),
            json!({"sec": 1_700_000_000_i64, "nsec": 250_000_000})
        );
        assert_eq!(time(-5), json!({"sec": 0, "nsec": 0}));
    }
}
