//! `reefmap process` end to end on a short seeded simulated dive: the real binary, its output
//! files, and an ATE bound against the simulator's ground truth.

mod common;
use common::{process_json, reefmap, simulate};

use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use reefmap::eval::ate_se3;
use reefmap::io::euroc::{ReadOptions, read_euroc};
use reefmap::io::tum::read_tum;
use serde_json::Value;

#[test]
fn simulated_trinocular_dive_is_tracked() {
    let dir = tempfile::tempdir().unwrap();
    let (dive, out) = (dir.path().join("dive"), dir.path().join("out"));
    simulate(&dive, &["--seconds", "3", "--fps", "15", "--seed", "4"]);
    let v = process_json(&dive, &out, &[]);
    eprintln!("{v}");
    assert_eq!(v["frames"], 45);
    assert_eq!(v["mode"], "trinocular");
    assert_eq!(v["tracking_lost_frames"], 0);
    for key in [
        "duration_s",
        "wall_s",
        "fps",
        "keyframes",
        "stage_ms",
        "ate_rmse_m",
        "path_length_m",
        "ate_percent_of_path",
        "rpe_rot_deg",
        "points",
        "octree_nodes",
        "mesh_triangles",
        "surface_error_mean_m",
    ] {
        assert!(v.get(key).is_some(), "summary without {key}");
    }
    assert!(v["points"].as_u64().unwrap() > 1000);
    assert!(v["mesh_triangles"].as_u64().unwrap() > 1000);
    // The map lies on the true seabed (after the trajectory's SE(3) alignment). Measured on
    // this dive: ATE 0.065 % of path, cloud 3.93 mm, mesh 3.87 mm with the local window and the
    // KLT's brightness gain (before them 0.107 %, 9.65 and 10.57 mm; a map of 3 s moves by a few
    // millimetres with its start). The bounds sit about 15 % above.
    let surface = v["surface_error_mean_m"].as_f64().unwrap();
    assert!(
        surface < 0.0045,
        "cloud {surface} m from the true surface on average"
    );
    let mesh = v["mesh_surface_error_mean_m"].as_f64().unwrap();
    assert!(
        mesh < 0.0045,
        "mesh {mesh} m from the true surface on average"
    );
    let percent = v["ate_percent_of_path"].as_f64().unwrap();
    assert!(percent < 0.075, "ATE {percent} % of path");
    for file in [
        "trajectory.tum",
        "trajectory_cam0.tum",
        "frames.csv",
        "summary.json",
        "cloud.ply",
        "mesh.ply",
        "map.octree",
    ] {
        assert!(out.join(file).exists(), "no {file}");
    }
    let traj = reefmap::io::tum::read_tum(&out.join("trajectory.tum")).unwrap();
    assert_eq!(traj.len(), 45);
}

#[test]
fn a_missing_recording_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let o = reefmap(&[
        "process",
        missing.to_str().unwrap(),
        "--out",
        dir.path().join("o").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("nope"), "{err}");
}

/// Issue 5's check in small: a blank stretch with a knock inside it. The IMU carries the
/// orientation and the dead-reckoned position through it, tracking resumes from the keyframe
/// before the gap, and every frame has a pose; without the IMU the trajectory is worse.
#[test]
fn the_imu_carries_the_trajectory_through_blank_water_and_a_knock() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(
        &dive,
        &[
            "--seconds",
            "5",
            "--fps",
            "15",
            "--seed",
            "6",
            "--blackout",
            "2:1.5",
            "--jolt",
            "2.75",
        ],
    );
    let run = |extra: &[&str], name: &str| -> Value {
        let out = dir.path().join(name);
        let v = process_json(&dive, &out, extra);
        eprintln!("{name}: {v}");
        let traj = reefmap::io::tum::read_tum(&out.join("trajectory.tum")).unwrap();
        assert_eq!(traj.len(), 75, "a pose for every frame");
        v
    };
    let imu = run(&[], "imu");
    let vision = run(&["--no-imu"], "vision");
    assert_eq!(imu["inertial"], "gyro_accel");
    assert_eq!(vision["inertial"], "none");
    // The 1.5 s blackout at 15 fps: 22 or 23 frames.
    let lost = imu["tracking_lost_frames"].as_u64().unwrap();
    assert!((20..=26).contains(&lost), "{lost} lost frames");
    let (a, b) = (
        imu["ate_percent_of_path"].as_f64().unwrap(),
        vision["ate_percent_of_path"].as_f64().unwrap(),
    );
    // Dead reckoning through 1.5 s of blank water. On seeds 6 to 11 of this dive the ATE with
    // the IMU is 0.92 (this seed), 0.73, 0.72, 0.68, 2.03 and 0.28 % of path, 2.6-4.1 %
    // without it (3.35 % here). With the truth's first pose as the start (before the world was
    // levelled at the first 0.5 s of tracking, the blackout, 2 s in, came before the first
    // gravity measurement) seeds 6-10 gave 1.3-2.8 %. A match outside one partner costing the
    // full truncation (before 59ed288) gives 0.81, 0.45, 1.06, 0.84, 4.10 and 0.61 %: a
    // quarter of it, as now, is better on four seeds of six and on average (0.89 against
    // 1.31 %). The bound sits above all seeds but the worst.
    assert!(a <= 1.5, "ATE with the IMU {a} % of path");
    assert!(a * 2.5 <= b, "with the IMU {a} %, without {b} %");
    let (ra, rb) = (
        imu["rpe_rot_deg"].as_f64().unwrap(),
        vision["rpe_rot_deg"].as_f64().unwrap(),
    );
    assert!(
        ra < rb,
        "RPE rotation with the IMU {ra} deg, without {rb} deg"
    );
    assert!(imu["gyro_bias_rad_s"].is_array());
}

/// The AQUASENSOR V2 rig end to end: a colour stereo pair at 1024x768 and 15 Hz with a 3-DOF
/// orientation sensor. Its disparities (130 px at 1 m) are beyond the V1 rig's 63: the range
/// comes from the calibration (22 % of path with 63; 0.163 % measured with the default, with the
/// orientation sensor's attitude as the start as with the truth's first pose before).
#[test]
fn the_v2_stereo_rig_with_its_orientation_sensor_is_tracked() {
    let dir = tempfile::tempdir().unwrap();
    let (dive, out) = (dir.path().join("dive"), dir.path().join("out"));
    simulate(
        &dive,
        &["--rig", "aquasensor-v2", "--seconds", "2", "--seed", "3"],
    );
    let v = process_json(&dive, &out, &[]);
    eprintln!("{v}");
    assert_eq!(v["frames"], 30);
    assert_eq!(v["mode"], "stereo");
    assert_eq!(v["inertial"], "orientation");
    assert_eq!(v["tracking_lost_frames"], 0);
    assert!(v["gyro_bias_rad_s"].is_null());
    let percent = v["ate_percent_of_path"].as_f64().unwrap();
    assert!(percent < 0.2, "ATE {percent} % of path");
}

#[test]
fn turbid_water_keeps_its_keyframes() {
    // Attenuation, backscatter and marine snow leave half the corners without a disparity; a
    // keyframe rule that counted them replaced the keyframe at every frame (90 of 90 here,
    // 9.8 % of path) instead of tracking from it.
    let dir = tempfile::tempdir().unwrap();
    let (dive, out) = (dir.path().join("dive"), dir.path().join("out"));
    simulate(
        &dive,
        &["--seed", "3", "--seconds", "3", "--water", "turbid"],
    );
    let v = process_json(&dive, &out, &["--no-imu", "--quiet"]);
    eprintln!("{v}");
    assert_eq!(v["frames"], 90);
    assert_eq!(v["tracking_lost_frames"], 0);
    let keyframes = v["keyframes"].as_u64().unwrap();
    assert!(keyframes < 45, "{keyframes} keyframes of 90");
    // Measured 2.67 % of path (the same from the truth's first pose and from the identity:
    // without an IMU the start is only a rigid change of frame).
    let ate = v["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 3.0, "ATE {ate} % of path");
}

/// A copy of the recording `from` at `to` without its ground truth
/// (`mav0/state_groundtruth_estimate0`); the truth's files beside it (`groundtruth.tum`,
/// `truth/`) stay, to score the run with `--gt`.
fn copy_without_truth(from: &Path, to: &Path) {
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_name() == "state_groundtruth_estimate0" {
            continue;
        }
        if entry.file_type().unwrap().is_dir() {
            std::fs::create_dir_all(&target).unwrap();
            copy_without_truth(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// Issue 13: the ground truth only scores. One dive processed with its ground truth inside and
/// again with it removed (scored with `--gt`, as a user would) gives the same trajectory, map
/// and figures, byte for byte: nothing the truth says reaches the estimate, its start
/// included. (Before, the start was the truth's first pose when there was one: the two runs
/// of this dive came out 0.79 mm apart after alignment, with ATEs of 5.85 and 5.56 mm.)
#[test]
fn the_truth_inside_a_recording_only_scores_it() {
    let dir = tempfile::tempdir().unwrap();
    let (dive, bare) = (dir.path().join("dive"), dir.path().join("bare"));
    simulate(&dive, &["--seconds", "4", "--fps", "15", "--seed", "2"]);
    std::fs::create_dir_all(&bare).unwrap();
    copy_without_truth(&dive, &bare);
    assert!(!bare.join("mav0/state_groundtruth_estimate0").exists());
    // Both scored against the same file (the truth inside is at the IMU's rate, and frames
    // associate with it a few milliseconds apart).
    let gt = dive.join("groundtruth.tum");
    let score = ["--gt", gt.to_str().unwrap()];
    let with = process_json(&dive, &dir.path().join("with"), &score);
    let without = process_json(&bare, &dir.path().join("without"), &score);
    eprintln!("with the truth inside: {with}\nwithout: {without}");
    for file in [
        "trajectory.tum",
        "trajectory_cam0.tum",
        "cloud.ply",
        "mesh.ply",
    ] {
        let read = |name: &str| std::fs::read(dir.path().join(name).join(file)).unwrap();
        assert!(read("with") == read("without"), "{file} differs");
    }
    let read = |name: &str| read_tum(&dir.path().join(name).join("trajectory.tum")).unwrap();
    let (a, b) = (read("with"), read("without"));
    assert_eq!(a.len(), 60);
    assert_eq!(b.len(), 60);
    // After SE(3) alignment the two agree to a small fraction of the ATE (they are the same run).
    let ate_m = with["ate_rmse_m"].as_f64().unwrap();
    let gap = ate_se3(&a, &b).expect("aligned");
    assert!(
        gap.ate_rmse_m <= 0.01 * ate_m,
        "the runs differ by {} m, ATE {ate_m} m",
        gap.ate_rmse_m
    );
    for key in [
        "ate_rmse_m",
        "ate_percent_of_path",
        "surface_error_mean_m",
        "mesh_surface_error_mean_m",
        "points",
        "mesh_triangles",
        "levelling_deg",
    ] {
        assert_eq!(with[key], without[key], "{key}");
    }
}

/// Issue 13: an accelerometer with four times the simulator's default bias (per axis
/// N(0, 0.12 m/s²)). The bias makes gravity look tilted by `|b_a| / g`, which neither the start
/// nor the levelling at the first gravity measurement can tell from a tilt: the world comes out
/// tilted by that much from the truth's level, rigidly, so the ATE stays near the default
/// bias's.
#[test]
fn an_accelerometer_bias_tilts_the_world_not_the_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let run = |scale: &str| -> (Value, PathBuf, PathBuf) {
        let dive = dir.path().join(format!("dive{scale}"));
        simulate(
            &dive,
            &[
                "--seconds",
                "6",
                "--fps",
                "15",
                "--seed",
                "1",
                "--imu-bias-scale",
                scale,
            ],
        );
        let out = dir.path().join(format!("out{scale}"));
        let v = process_json(&dive, &out, &[]);
        eprintln!("bias x{scale}: {v}");
        (v, dive, out)
    };
    let (plain, ..) = run("1");
    let (biased, dive, out) = run("4");
    assert_eq!(biased["tracking_lost_frames"], 0);
    let (a, b) = (
        plain["ate_percent_of_path"].as_f64().unwrap(),
        biased["ate_percent_of_path"].as_f64().unwrap(),
    );
    eprintln!("ATE {a:.3} % of path with the default bias, {b:.3} % with four times it");
    // Measured: 0.163 % with the default bias, 0.155 % with four times it.
    assert!(
        b < 0.2 && b < 1.25 * a,
        "ATE {b} % of path with the bias, {a} % without"
    );
    // The world's tilt from the truth's level, from the SE(3) alignment...
    let truth = read_tum(&dive.join("groundtruth.tum")).unwrap();
    let estimate = read_tum(&out.join("trajectory.tum")).unwrap();
    let r = ate_se3(&truth, &estimate)
        .expect("aligned")
        .truth_from_estimate
        .rotation;
    let z = Vector3::z();
    let tilt_deg = (r * z).angle(&z).to_degrees();
    // ... against the bias's apparent tilt where the world was levelled (the first gravity
    // measurement, over the first 2 s at 15 fps): the horizontal part of the bias turned into
    // the world, over g.
    let rec = read_euroc(&dive, &ReadOptions::default()).unwrap();
    let states = rec.ground_truth.expect("ground truth").states;
    let t_level = states[0].t_ns + 2_500_000_000;
    let s = states
        .iter()
        .min_by_key(|s| (s.t_ns - t_level).abs())
        .unwrap();
    let b_world = s.world_from_body.rotation * s.accel_bias_m_s2.expect("bias");
    let apparent_deg = (b_world.xy().norm() / 9.81).atan().to_degrees();
    eprintln!("world tilted {tilt_deg:.3} deg; the bias's apparent tilt {apparent_deg:.3} deg");
    // Measured: tilted 0.72 deg, the bias 0.85 deg.
    assert!(apparent_deg > 0.5, "a bias of {apparent_deg} deg");
    assert!(
        (tilt_deg - apparent_deg).abs() < 0.3,
        "world tilted {tilt_deg} deg, the bias {apparent_deg} deg"
    );
}
