//! Writing a recording as a ROS 2 bag (one `.mcap` file): images on `/camN/image_raw` with
//! `/camN/camera_info` beside each, the IMU on `/imu0`, the ground truth on `/gt/pose`, and
//! `/tf_static` hanging every sensor from [`super::BODY_FRAME`].

use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

use nalgebra::Isometry3;

use super::images::raw_from_image;
use super::{BODY_FRAME, DEFAULT_GT_TOPIC, DEFAULT_IMU_TOPIC, bag_error, msgs};
use crate::io::euroc::{EurocError, EurocRecording};
use crate::rig::Calibration;

/// How [`write_bag`] writes.
#[derive(Debug, Clone)]
pub struct BagWriteOptions {
    /// Chunk compression (`None`: stored).
    pub compression: Option<mcap::Compression>,
    /// Chunked (with message indexes and a summary) or one record after another.
    pub chunked: bool,
    /// Images as `sensor_msgs/msg/CompressedImage` PNG instead of raw `Image`.
    pub png: bool,
    /// The cameras' image topics, cam0 first (a rig file's; `/compressed` is added for PNG,
    /// and each `camera_info` goes beside its image topic). Empty, or a camera beyond the
    /// list: `/camN/image_raw`.
    pub camera_topics: Vec<String>,
    /// The IMU's topic (`None`: `/imu0`).
    pub imu_topic: Option<String>,
}

impl Default for BagWriteOptions {
    fn default() -> Self {
        Self {
            compression: Some(mcap::Compression::Zstd),
            chunked: true,
            png: false,
            camera_topics: Vec::new(),
            imu_topic: None,
        }
    }
}

/// What was written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BagWriteReport {
    pub messages: u64,
    pub images: u64,
    pub bytes: u64,
}

enum Event {
    Image { camera: usize, index: usize },
    Imu(usize),
    Truth(usize),
}

fn stamp(path: &Path, t_ns: i64) -> Result<(msgs::Time, u64), EurocError> {
    let time = msgs::Time::from_ns(t_ns)
        .ok_or_else(|| bag_error(path, format!("stamp {t_ns} ns does not fit a ROS time")))?;
    let log = u64::try_from(t_ns)
        .map_err(|_| bag_error(path, format!("stamp {t_ns} ns is before 1970")))?;
    Ok((time, log))
}

fn quaternion(q: &nalgebra::UnitQuaternion<f64>) -> msgs::Quaternion {
    msgs::Quaternion {
        x: q.i,
        y: q.j,
        z: q.k,
        w: q.w,
    }
}

fn vector(v: &nalgebra::Vector3<f64>) -> msgs::Vector3 {
    msgs::Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

fn transform(
    parent: &str,
    child: &str,
    t: msgs::Time,
    iso: &Isometry3<f64>,
) -> msgs::TransformStamped {
    msgs::TransformStamped {
        header: msgs::Header {
            stamp: t,
            frame_id: parent.into(),
        },
        child_frame_id: child.into(),
        transform: msgs::Transform {
            translation: vector(&iso.translation.vector),
            rotation: quaternion(&iso.rotation),
        },
    }
}

/// Write `rec`'s streams with `calib` (its cameras in `rec`'s order) to `path`, atomically
/// (a temporary file beside it, renamed at the end).
///
/// # Errors
/// An image that cannot be read, a stamp outside ROS time, I/O (named with the file).
pub fn write_bag(
    rec: &EurocRecording,
    calib: &Calibration,
    path: &Path,
    options: BagWriteOptions,
) -> Result<BagWriteReport, EurocError> {
    let tmp = path.with_extension("mcap.partial");
    let result = std::fs::File::create(&tmp)
        .map_err(|e| EurocError::io(&tmp, e))
        .and_then(|f| write_to(rec, calib, BufWriter::new(f), path, options));
    match result {
        Ok(report) => {
            std::fs::rename(&tmp, path).map_err(|e| EurocError::io(path, e))?;
            Ok(report)
        }
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            Err(e)
        }
    }
}

fn write_to<W: Write + Seek>(
    rec: &EurocRecording,
    calib: &Calibration,
    sink: W,
    path: &Path,
    options: BagWriteOptions,
) -> Result<BagWriteReport, EurocError> {
    let err = |e: mcap::McapError| bag_error(path, format!("cannot write MCAP: {e}"));
    let enc = |e: String| bag_error(path, format!("cannot encode a message: {e}"));
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .library(concat!("reefmap ", env!("CARGO_PKG_VERSION")))
        .compression(options.compression)
        .use_chunks(options.chunked)
        .create(sink)
        .map_err(err)?;
    let mut schemas: BTreeMap<&str, u16> = BTreeMap::new();
    let mut channel = |w: &mut mcap::Writer<W>, topic: &str, ty: &'static str| {
        let schema = match schemas.get(ty) {
            Some(&id) => id,
            None => {
                let text = msgs::schema_text(ty).unwrap_or_default();
                let id = w.add_schema(ty, "ros2msg", text.as_bytes())?;
                schemas.insert(ty, id);
                id
            }
        };
        w.add_channel(schema, topic, "cdr", &BTreeMap::new())
    };
    let image_type = if options.png {
        msgs::COMPRESSED_IMAGE
    } else {
        msgs::IMAGE
    };
    let n_cams = rec.cameras.len().min(calib.cameras.len());
    let mut cam_channels = Vec::with_capacity(n_cams);
    for k in 0..n_cams {
        let raw = options
            .camera_topics
            .get(k)
            .cloned()
            .unwrap_or_else(|| format!("/cam{k}/image_raw"));
        let topic = if options.png {
            format!("{raw}/compressed")
        } else {
            raw
        };
        let image = channel(&mut w, &topic, image_type).map_err(err)?;
        let info = channel(&mut w, &super::info_topic(&topic), msgs::CAMERA_INFO).map_err(err)?;
        cam_channels.push((image, info));
    }
    let imu = match (&rec.imu, &calib.imu) {
        (Some(s), Some(c)) if !s.samples.is_empty() => Some((
            s,
            c,
            channel(
                &mut w,
                options.imu_topic.as_deref().unwrap_or(DEFAULT_IMU_TOPIC),
                msgs::IMU,
            )
            .map_err(err)?,
        )),
        _ => None,
    };
    let truth = match &rec.ground_truth {
        Some(gt) if !gt.states.is_empty() => Some((
            gt,
            channel(&mut w, DEFAULT_GT_TOPIC, msgs::POSE_STAMPED).map_err(err)?,
        )),
        _ => None,
    };
    let tf_channel = channel(&mut w, "/tf_static", msgs::TF_MESSAGE).map_err(err)?;

    let mut events: Vec<(i64, u8, Event)> = Vec::new();
    for (camera, stream) in rec.cameras.iter().take(n_cams).enumerate() {
        for (index, e) in stream.entries.iter().enumerate() {
            events.push((e.t_ns, 1, Event::Image { camera, index }));
        }
    }
    if let Some((s, _, _)) = imu {
        events.extend(
            s.samples
                .iter()
                .enumerate()
                .map(|(i, x)| (x.t_ns, 0, Event::Imu(i))),
        );
    }
    if let Some((gt, _)) = truth {
        events.extend(
            gt.states
                .iter()
                .enumerate()
                .map(|(i, x)| (x.t_ns, 2, Event::Truth(i))),
        );
    }
    events.sort_by_key(|(t, order, _)| (*t, *order));

    let mut report = BagWriteReport::default();
    let mut images = 0_u64;
    let mut sequence = 0_u32;
    let mut put = |w: &mut mcap::Writer<W>, channel_id: u16, log: u64, data: &[u8]| {
        sequence = sequence.wrapping_add(1);
        report.messages += 1;
        report.bytes += data.len() as u64;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: log,
                publish_time: log,
            },
            data,
        )
    };

    let first = events.first().map_or(0, |e| e.0);
    let (t0, log0) = stamp(path, first)?;
    let mut transforms: Vec<msgs::TransformStamped> = calib
        .cameras
        .iter()
        .take(n_cams)
        .enumerate()
        .map(|(k, c)| transform(BODY_FRAME, &format!("cam{k}"), t0, &c.body_from_cam))
        .collect();
    if let Some((_, c, _)) = imu {
        transforms.push(transform(BODY_FRAME, "imu0", t0, &c.body_from_imu));
    }
    let tf_bytes = msgs::encode(&msgs::TfMessage { transforms }).map_err(enc)?;
    put(&mut w, tf_channel, log0, &tf_bytes).map_err(err)?;

    for (t_ns, _, event) in &events {
        let (time, log) = stamp(path, *t_ns)?;
        match *event {
            Event::Image { camera, index } => {
                let entry = &rec.cameras[camera].entries[index];
                let image = entry.source.read()?;
                let frame_id = format!("cam{camera}");
                let header = msgs::Header {
                    stamp: time,
                    frame_id: frame_id.clone(),
                };
                let bytes = if options.png {
                    let mut png = Vec::new();
                    image
                        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
                        .map_err(|e| bag_error(path, format!("cannot encode PNG: {e}")))?;
                    msgs::encode(&msgs::CompressedImage {
                        header: header.clone(),
                        format: "png".into(),
                        data: serde_bytes::ByteBuf::from(png),
                    })
                } else {
                    raw_from_image(&image, header.clone()).and_then(|m| msgs::encode(&m))
                }
                .map_err(enc)?;
                let (image_channel, info_channel) = cam_channels[camera];
                put(&mut w, image_channel, log, &bytes).map_err(err)?;
                let cam = &calib.cameras[camera].camera;
                let info = msgs::CameraInfo {
                    header,
                    height: cam.height,
                    width: cam.width,
                    distortion_model: "plumb_bob".into(),
                    d: vec![
                        cam.dist.k1,
                        cam.dist.k2,
                        cam.dist.p1,
                        cam.dist.p2,
                        cam.dist.k3,
                    ],
                    k: [cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0],
                    r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                    p: [
                        cam.fx, 0.0, cam.cx, 0.0, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
                    ],
                    binning_x: 0,
                    binning_y: 0,
                    roi: msgs::RegionOfInterest::default(),
                };
                put(
                    &mut w,
                    info_channel,
                    log,
                    &msgs::encode(&info).map_err(enc)?,
                )
                .map_err(err)?;
                images += 1;
            }
            Event::Imu(i) => {
                let Some((s, c, id)) = imu else { continue };
                let x = &s.samples[i];
                let rate = c.rate_hz.max(1e-9);
                let var_g = c.noise.gyro_noise_density_rad_s_sqrt_hz.powi(2) * rate;
                let var_a = c.noise.accel_noise_density_m_s2_sqrt_hz.powi(2) * rate;
                let diag = |v: f64| [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v];
                let mut no_orientation = [0.0; 9];
                no_orientation[0] = -1.0;
                let m = msgs::Imu {
                    header: msgs::Header {
                        stamp: time,
                        frame_id: "imu0".into(),
                    },
                    orientation: msgs::Quaternion {
                        x: 0.0,
                        y: 0.0,
                        z: 0.0,
                        w: 1.0,
                    },
                    orientation_covariance: no_orientation,
                    angular_velocity: vector(&x.gyro_rad_s),
                    angular_velocity_covariance: diag(var_g),
                    linear_acceleration: vector(&x.accel_m_s2),
                    linear_acceleration_covariance: diag(var_a),
                };
                put(&mut w, id, log, &msgs::encode(&m).map_err(enc)?).map_err(err)?;
            }
            Event::Truth(i) => {
                let Some((gt, id)) = truth else { continue };
                let pose = &gt.states[i].world_from_body;
                let m = msgs::PoseStamped {
                    header: msgs::Header {
                        stamp: time,
                        frame_id: "world".into(),
                    },
                    pose: msgs::Pose {
                        position: vector(&pose.translation.vector),
                        orientation: quaternion(&pose.rotation),
                    },
                };
                put(&mut w, id, log, &msgs::encode(&m).map_err(enc)?).map_err(err)?;
            }
        }
    }
    w.finish().map_err(err)?;
    Ok(BagWriteReport { images, ..report })
}
