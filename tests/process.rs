//! `reefmap process` end to end on a short seeded simulated dive: the real binary, its output
//! files, and an ATE bound against the simulator's ground truth.

mod common;
use common::{process_json, reefmap, simulate};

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
    // The map lies on the true seabed, at the bounds (after the trajectory's SE(3)
    // alignment: 4.6 mm and 4.6 mm measured on this dive).
    let surface = v["surface_error_mean_m"].as_f64().unwrap();
    assert!(
        surface < 0.010,
        "cloud {surface} m from the true surface on average"
    );
    let mesh = v["mesh_surface_error_mean_m"].as_f64().unwrap();
    assert!(
        mesh < 0.015,
        "mesh {mesh} m from the true surface on average"
    );
    let percent = v["ate_percent_of_path"].as_f64().unwrap();
    assert!(percent < 3.0, "ATE {percent} % of path");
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
    // Dead reckoning through 1.5 s of blank water: on seeds 6 to 9 of this dive the ATE with the
    // IMU spreads over 1.0-2.8 % of path (this seed: 2.2 %), 3.3-3.4 % without it here.
    assert!(a <= 2.5, "ATE with the IMU {a} % of path");
    assert!(a * 1.5 <= b, "with the IMU {a} %, without {b} %");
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
/// comes from the calibration (22 % of path with 63, 0.12 % measured with the default).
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
    assert!(percent < 1.0, "ATE {percent} % of path");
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
    let ate = v["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 6.0, "ATE {ate} % of path");
}
