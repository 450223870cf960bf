//! Bags written by other tools are read right: the bags of `tests/data/bags/` were written by
//! Python's `mcap` + `mcap-ros2-support` (little-endian CDR, zstd and lz4 chunks, raw and
//! compressed images, row padding) and `rosbags` (big-endian CDR, unchunked, mono16
//! big-endian), one without a summary; `expected.json` holds what those tools decode
//! (`make_bags.py` wrote both).

mod common;

use std::path::{Path, PathBuf};

use common::reefmap;
use reefmap::io::bag::{Bag, BagTopics, read_bag};
use reefmap::io::euroc::ImageSource;
use reefmap::rig::Medium;
use serde_json::Value;

fn bags() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/bags")
}

fn expected() -> Value {
    let text = std::fs::read_to_string(bags().join("expected.json")).expect("expected.json");
    serde_json::from_str(&text).expect("json")
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * (1.0 + a.abs().max(b.abs()))
}

fn read(name: &str) -> Bag {
    read_bag(&bags().join(name), &BagTopics::default(), Medium::Air)
        .unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn check_topics(name: &str, bag: &Bag, want: &Value) {
    for (topic, t) in want["topics"].as_object().expect("topics") {
        let got = bag
            .topics
            .iter()
            .find(|r| &r.topic == topic)
            .unwrap_or_else(|| panic!("{name}: {topic} not found"));
        assert_eq!(
            got.type_name,
            t["type"].as_str().expect("type"),
            "{name} {topic}"
        );
        assert_eq!(Some(got.count), t["count"].as_u64(), "{name} {topic}");
        assert_eq!(got.undecodable, 0, "{name} {topic}: {:?}", got.problem);
    }
}

fn check_images(name: &str, bag: &Bag, want: &Value) {
    let Some(images) = want["images"].as_object() else {
        return;
    };
    for (topic, spec) in images {
        let stream = bag
            .recording
            .cameras
            .iter()
            .find(|c| {
                matches!(c.entries.first().map(|e| &e.source),
                    Some(ImageSource::Bag(b)) if &b.topic == topic)
            })
            .unwrap_or_else(|| panic!("{name}: no camera on {topic}"));
        let frames = spec["frames"].as_array().expect("frames");
        assert_eq!(stream.entries.len(), frames.len(), "{name} {topic}");
        let tolerance = spec["tolerance"].as_i64().expect("tolerance");
        let (w, h) = (
            spec["width"].as_u64().expect("width") as u32,
            spec["height"].as_u64().expect("height") as u32,
        );
        for (entry, frame) in stream.entries.iter().zip(frames) {
            assert_eq!(
                Some(entry.t_ns),
                frame["stamp_ns"].as_i64(),
                "{name} {topic}"
            );
            let img = entry
                .source
                .read()
                .unwrap_or_else(|e| panic!("{name} {topic}: {e}"));
            assert_eq!((img.width(), img.height()), (w, h), "{name} {topic}");
            let got: Vec<i64> = match spec["canonical"].as_str().expect("canonical") {
                "gray8" => img
                    .to_luma8()
                    .into_raw()
                    .into_iter()
                    .map(i64::from)
                    .collect(),
                "gray16" => img
                    .as_luma16()
                    .unwrap_or_else(|| panic!("{name} {topic}: not 16-bit"))
                    .as_raw()
                    .iter()
                    .map(|&v| i64::from(v))
                    .collect(),
                "rgb8" => img
                    .to_rgb8()
                    .into_raw()
                    .into_iter()
                    .map(i64::from)
                    .collect(),
                other => panic!("{name} {topic}: canonical {other}"),
            };
            let want: Vec<i64> = frame["pixels"]
                .as_array()
                .expect("pixels")
                .iter()
                .map(|v| v.as_i64().expect("pixel"))
                .collect();
            assert_eq!(got.len(), want.len(), "{name} {topic}");
            let worst = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .max()
                .unwrap_or(0);
            assert!(
                worst <= tolerance,
                "{name} {topic} at {}: off by {worst}",
                entry.t_ns
            );
        }
    }
}

fn check_imu(name: &str, bag: &Bag, want: &Value) {
    let Some(imus) = want["imu"].as_object().filter(|m| !m.is_empty()) else {
        assert!(bag.recording.imu.is_none(), "{name}: an IMU");
        return;
    };
    let (topic, spec) = imus.iter().next().expect("one IMU");
    let imu = bag.recording.imu.as_ref().expect("IMU");
    assert_eq!(&imu.name, topic);
    let stamps: Vec<i64> = spec["stamps_ns"]
        .as_array()
        .expect("stamps")
        .iter()
        .map(|v| v.as_i64().expect("stamp"))
        .collect();
    assert_eq!(
        imu.samples.iter().map(|s| s.t_ns).collect::<Vec<_>>(),
        stamps,
        "{name}"
    );
    for (k, s) in imu.samples.iter().enumerate() {
        let (g, a) = (f64s(&spec["gyro"][k]), f64s(&spec["accel"][k]));
        for i in 0..3 {
            assert!(close(s.gyro_rad_s[i], g[i]), "{name} gyro {k}");
            assert!(close(s.accel_m_s2[i], a[i]), "{name} accel {k}");
        }
    }
}

#[test]
fn python_written_bags_decode_as_their_writers_decode_them() {
    let e = expected();
    let all = e["bags"].as_object().expect("bags");
    assert_eq!(all.len(), 5);
    for (name, want) in all {
        if want["images"].is_null() {
            continue;
        }
        let bag = read(name);
        check_topics(name, &bag, want);
        check_images(name, &bag, want);
        check_imu(name, &bag, want);
        if let Some(gt) = want["ground_truth"]
            .as_object()
            .and_then(|g| g.values().next())
        {
            let states = &bag.recording.ground_truth.as_ref().expect("gt").states;
            let positions = gt["positions"].as_array().expect("positions");
            assert_eq!(states.len(), positions.len(), "{name}");
            for (s, p) in states.iter().zip(positions) {
                let p = f64s(p);
                for (got, want) in s.world_from_body.translation.vector.iter().zip(&p) {
                    assert!(close(*got, *want), "{name}");
                }
            }
        }
    }
}

#[test]
fn the_python_bags_calibrations_come_from_camera_info_and_tf_static() {
    let quarter =
        nalgebra::UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
    // With an IMU the body is the IMU's frame; the cameras hang from `body`, as does the IMU
    // (identity).
    let raw = read("py_raw_le.mcap");
    let calib = raw
        .recording
        .calibration
        .as_ref()
        .unwrap_or_else(|| panic!("py_raw_le: {:?}", raw.calibration_problem));
    assert_eq!(calib.cameras.len(), 2);
    for (k, x) in [0.05, 0.15].into_iter().enumerate() {
        let c = &calib.cameras[k];
        assert_eq!((c.camera.width, c.camera.height), (32, 24));
        assert_eq!(
            (c.camera.fx, c.camera.fy, c.camera.cx, c.camera.cy),
            (30.0, 31.0, 15.5, 11.5)
        );
        assert_eq!(
            <[f64; 5]>::from(c.camera.dist),
            [-0.1, 0.01, 0.001, -0.002, 0.0]
        );
        let t = c.body_from_cam.translation.vector;
        assert!(
            (t - nalgebra::Vector3::new(x, 0.0, -0.03)).norm() < 1e-12,
            "{t}"
        );
        assert!(c.body_from_cam.rotation.angle_to(&quarter) < 1e-12);
        assert_eq!(c.rate_hz, Some(20.0));
    }
    let imu = calib.imu.as_ref().expect("imu");
    assert_eq!(imu.rate_hz, 200.0);
    // Per-sample variances 2e-6 and 8e-4 at 200 Hz.
    assert!(close(imu.noise.gyro_noise_density_rad_s_sqrt_hz, 1e-4));
    assert!(close(imu.noise.accel_noise_density_m_s2_sqrt_hz, 2e-3));
    // Two cameras without /tf_static: where cam1 sits is unknown, and the bag says so.
    let compressed = read("py_compressed.mcap");
    assert!(compressed.recording.calibration.is_none());
    assert!(
        compressed
            .calibration_problem
            .as_deref()
            .is_some_and(|p| p.contains("/tf_static") && p.contains("cam1")),
        "{:?}",
        compressed.calibration_problem
    );
    // One of them alone (named by topic): the body is its frame, its camera_info its camera.
    let one = read_bag(
        &bags().join("py_compressed.mcap"),
        &BagTopics {
            cameras: vec!["/cam1/image_raw/compressed".into()],
            ..BagTopics::default()
        },
        Medium::Air,
    )
    .expect("one camera");
    let calib = one.recording.calibration.as_ref().expect("calibration");
    assert_eq!(calib.cameras.len(), 1);
    assert_eq!(
        calib.cameras[0].body_from_cam,
        nalgebra::Isometry3::identity()
    );
    assert_eq!(calib.cameras[0].camera.fx, 30.0);
    // The big-endian bag has no camera_info: no calibration, and says why.
    let be = read("py_big_endian_unchunked.mcap");
    assert!(be.recording.calibration.is_none());
    assert!(
        be.calibration_problem
            .as_deref()
            .is_some_and(|p| p.contains("/cam0/camera_info")),
        "{:?}",
        be.calibration_problem
    );
}

#[test]
fn a_python_bag_without_images_is_refused_in_one_line() {
    let path = bags().join("py_no_images.mcap");
    let p = path.to_str().expect("utf-8");
    let o = reefmap(&["inspect", p, "--json"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains(p) && err.contains("no images in the bag") && err.contains("/chatter"),
        "{err}"
    );
}
