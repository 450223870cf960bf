//! `reefmap simulate` end to end: the written dive reads back with `inspect` and the EuRoC
//! reader, its IMU agrees with its ground truth, and the same seed gives the same bytes.

mod common;
use common::reefmap;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::UnitQuaternion;
use reefmap::io::euroc::{ReadOptions, read_euroc};
use reefmap::io::tum::read_tum;
use serde_json::Value;

fn simulate(out: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["simulate", "--out", out.to_str().unwrap(), "--json"];
    args.extend_from_slice(extra);
    let o = reefmap(&args);
    assert!(
        o.status.success(),
        "simulate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).expect("one JSON object")
}

fn all_files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                out.insert(
                    path.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&path).unwrap(),
                );
            }
        }
    }
    out
}

#[test]
fn simulated_dive_reads_back_with_inspect() {
    let dir = tempfile::tempdir().unwrap();
    let report = simulate(dir.path(), &["--seconds", "1", "--fps", "6", "--seed", "3"]);
    assert_eq!(report["frames"], 6);
    assert_eq!(report["cameras"], 3);
    let o = reefmap(&["inspect", dir.path().to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: Value = serde_json::from_slice(&o.stdout).unwrap();
    let streams = v["streams"].as_array().unwrap();
    let images: Vec<&Value> = streams.iter().filter(|s| s["kind"] == "image").collect();
    assert_eq!(images.len(), 3, "{streams:?}");
    for s in &images {
        assert_eq!(s["count"], 6);
        assert_eq!(s["width"], 640);
        assert_eq!(s["height"], 480);
        assert_eq!(s["encoding"], "mono8");
        assert!((s["rate_hz"].as_f64().unwrap() - 6.0).abs() < 0.01);
    }
    let imus: Vec<&Value> = streams.iter().filter(|s| s["kind"] == "imu").collect();
    assert_eq!(imus.len(), 1);
    assert!(
        (imus[0]["rate_hz"].as_f64().unwrap() - 200.0).abs() < 2.0,
        "{}",
        imus[0]
    );
    // The calibration read back from sensor.yaml is the rig's, and the pairing follows from it.
    let rec = read_euroc(dir.path(), &ReadOptions::default()).unwrap();
    let calib = rec.calibration.clone().expect("sensor.yaml calibration");
    let rig = reefmap::rig::rigfile::Rig::load("aquasensor-v1").unwrap();
    for (a, b) in calib.cameras.iter().zip(&rig.calib.cameras) {
        assert_eq!(a.camera, b.camera);
        assert!(
            (a.body_from_cam.to_homogeneous() - b.body_from_cam.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
    }
    assert_eq!(rec.synchronised(1_000_000).len(), 6);
    // Ground truth files: one pose per frame.
    assert_eq!(
        read_tum(&dir.path().join("groundtruth.tum")).unwrap().len(),
        6
    );
    assert_eq!(
        read_tum(&dir.path().join("groundtruth_cam0.tum"))
            .unwrap()
            .len(),
        6
    );
    let seabed = reefmap::io::ply::read_mesh_ply(&dir.path().join("truth/seabed.ply")).unwrap();
    assert_eq!(
        seabed.triangles.len() as u64,
        report["reef_triangles"].as_u64().unwrap()
    );
}

#[test]
fn simulated_imu_is_consistent_with_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        dir.path(),
        &["--seconds", "6", "--fps", "1", "--seed", "11"],
    );
    let rec = read_euroc(dir.path(), &ReadOptions::default()).unwrap();
    let imu = rec.imu.expect("imu0").samples;
    let gt = rec.ground_truth.expect("ground truth").states;
    assert_eq!(imu.len(), gt.len());
    assert!(
        gt.iter()
            .all(|s| s.gyro_bias_rad_s.is_some() && s.accel_bias_m_s2.is_some())
    );
    // Gyro integrated over 0.5 s windows against the relative ground-truth rotation.
    let window = 100; // 0.5 s at 200 Hz
    let mut errors_deg = Vec::new();
    let mut errors_unbiased_deg = Vec::new();
    for start in (0..imu.len() - window).step_by(window) {
        let (mut q, mut q_unbiased) = (UnitQuaternion::identity(), UnitQuaternion::identity());
        for k in start..start + window {
            let dt = (imu[k + 1].t_ns - imu[k].t_ns) as f64 * 1e-9;
            // Midpoint rule on the rate.
            let w = (imu[k].gyro_rad_s + imu[k + 1].gyro_rad_s) * 0.5;
            let b = (gt[k].gyro_bias_rad_s.unwrap() + gt[k + 1].gyro_bias_rad_s.unwrap()) * 0.5;
            q *= UnitQuaternion::from_scaled_axis(w * dt);
            q_unbiased *= UnitQuaternion::from_scaled_axis((w - b) * dt);
        }
        let truth = gt[start].world_from_body.rotation.inverse()
            * gt[start + window].world_from_body.rotation;
        errors_deg.push(q.angle_to(&truth).to_degrees());
        errors_unbiased_deg.push(q_unbiased.angle_to(&truth).to_degrees());
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (m, mu) = (median(&mut errors_deg), median(&mut errors_unbiased_deg));
    assert!(errors_deg.len() >= 12);
    assert!(m < 0.3, "median gyro error over 0.5 s: {m} deg");
    assert!(
        mu < 0.05,
        "median bias-corrected gyro error over 0.5 s: {mu} deg"
    );
    // Accelerometer: mean norm of the specific force is gravity.
    let mean_norm = imu.iter().map(|s| s.accel_m_s2.norm()).sum::<f64>() / imu.len() as f64;
    assert!(
        (mean_norm - 9.81).abs() < 0.05,
        "mean |accel| = {mean_norm}"
    );
    // Specific force: R^T (a + g) with the acceleration from the ground-truth velocity, to
    // within the accelerometer's white noise (2e-3 / sqrt(0.005 s) = 0.028 m/s^2 per axis).
    let mut residuals: Vec<f64> = (1..imu.len() - 1)
        .map(|k| {
            let dt = (gt[k + 1].t_ns - gt[k - 1].t_ns) as f64 * 1e-9;
            let a = (gt[k + 1].velocity_in_world_m_s.unwrap()
                - gt[k - 1].velocity_in_world_m_s.unwrap())
                / dt;
            let expected = gt[k].world_from_body.rotation.inverse()
                * (a + nalgebra::Vector3::new(0.0, 0.0, 9.81));
            (imu[k].accel_m_s2 - gt[k].accel_bias_m_s2.unwrap() - expected).norm()
        })
        .collect();
    let m = median(&mut residuals);
    assert!(m < 0.06, "median accelerometer residual {m} m/s^2");
}

#[test]
fn same_seed_gives_byte_identical_output() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let args = ["--seconds", "0.5", "--fps", "6", "--seed", "5"];
    simulate(a.path(), &args);
    simulate(b.path(), &args);
    simulate(c.path(), &["--seconds", "0.5", "--fps", "6", "--seed", "6"]);
    let (fa, fb, fc) = (
        all_files(a.path()),
        all_files(b.path()),
        all_files(c.path()),
    );
    assert!(fa.len() > 20, "{} files", fa.len());
    assert_eq!(fa.keys().collect::<Vec<_>>(), fb.keys().collect::<Vec<_>>());
    for (path, bytes) in &fa {
        assert!(
            bytes == &fb[path],
            "{} differs between two runs with one seed",
            path.display()
        );
    }
    let image = fa
        .keys()
        .find(|p| p.extension().is_some_and(|e| e == "png"))
        .unwrap();
    assert_ne!(fa[image], fc[image], "another seed gives another dive");
}

#[test]
fn stereo_colour_rig_with_orientation_sensor() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        dir.path(),
        &[
            "--rig",
            "aquasensor-v2",
            "--seconds",
            "0.4",
            "--fps",
            "5",
            "--water",
            "turbid",
        ],
    );
    let rec = read_euroc(dir.path(), &ReadOptions::default()).unwrap();
    assert_eq!(rec.cameras.len(), 2);
    assert!(rec.imu.is_none());
    let orientation = rec.orientation.clone().expect("orient0");
    assert_eq!(
        orientation.calibration.expect("orient0/sensor.yaml").kind,
        reefmap::rig::ImuKind::Orientation
    );
    let gt = rec.ground_truth.clone().expect("ground truth").states;
    // The orientation sensor reads the true attitude to within its noise and heading error.
    for s in &orientation.samples {
        let truth = gt.iter().min_by_key(|g| (g.t_ns - s.t_ns).abs()).unwrap();
        if (truth.t_ns - s.t_ns).abs() < 1_000_000 {
            assert!(
                s.world_from_sensor
                    .angle_to(&truth.world_from_body.rotation)
                    .to_degrees()
                    < 2.0
            );
        }
    }
    let frame = rec.frames().next().unwrap().unwrap();
    assert_eq!(frame.images[0].color(), image::ColorType::Rgb8);
    assert_eq!(
        (frame.images[0].width(), frame.images[0].height()),
        (1024, 768)
    );
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    for args in [
        vec!["simulate", "--out", out, "--rig", "no-such-rig"],
        vec!["simulate", "--out", out, "--seconds", "-1"],
        vec!["simulate", "--out", out, "--no-such-flag"],
        vec!["simulate", "--out", out, "--fps", "0"],
    ] {
        let o = reefmap(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    }
    // A rig file with a typo names the file.
    let rig = dir.path().join("bad.toml");
    std::fs::write(&rig, "name = \"x\"\nnme = 3\n").unwrap();
    let o = reefmap(&["simulate", "--out", out, "--rig", rig.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad.toml"));
    // Nothing was written by the failed runs.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}
