//! The monocular path (`process --mode mono`) on a simulated dive and on real sequences: it
//! initialises early, loses no frame, and its Sim(3)-aligned trajectory stays within the
//! figures of a plain OpenCV monocular VO; a slice with too little motion is reported as not
//! initialised rather than given a made-up trajectory.

mod common;
use common::{data, process_json, simulate};

#[test]
fn a_simulated_dive_is_tracked_up_to_scale() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "4", "--fps", "15", "--seed", "3"]);
    let out = dir.path().join("out");
    let s = process_json(&dive, &out, &["--mode", "mono"]);
    assert_eq!(s["mode"], "mono");
    assert_eq!(s["camera"], 0);
    assert_eq!(s["maps"], 1);
    let init = s["initialization_frame"].as_u64().expect("initialised");
    assert!(init <= 10, "initialised at frame {init}");
    assert_eq!(s["tracking_lost_frames"], 0, "{s}");
    assert_eq!(s["align"], "sim3");
    // 0.55 % here; the trinocular path gets 0.37 % on this dive.
    let ate = s["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 1.0, "ATE {ate} % of path");
    assert!(s["map_points"].as_u64().unwrap() > 500);
    assert!(s["mean_matches"].as_f64().unwrap() > 100.0);
    // Every frame from the initialisation's reference on has a pose, in time order.
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    let stamps: Vec<f64> = tum
        .lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| l.split_whitespace().next().unwrap().parse().unwrap())
        .collect();
    assert!(stamps.windows(2).all(|w| w[0] < w[1]));
    assert!(stamps.len() >= 60 - init as usize);
    let frames = std::fs::read_to_string(out.join("frames.csv")).unwrap();
    assert_eq!(frames.lines().count(), 61);
    assert!(frames.contains(",uninitialised,"));
    // The same recording gives the same trajectory.
    let again = dir.path().join("again");
    process_json(&dive, &again, &["--mode", "mono"]);
    assert_eq!(
        tum,
        std::fs::read_to_string(again.join("trajectory.tum")).unwrap()
    );
}

#[test]
fn a_camera_the_rig_does_not_have_is_bad_input() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "0.4", "--fps", "10", "--seed", "3"]);
    let o = common::reefmap(&[
        "process",
        dive.to_str().unwrap(),
        "--out",
        dir.path().join("out").to_str().unwrap(),
        "--mode",
        "mono",
        "--camera",
        "5",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("--camera 5"), "{err}");
}

/// Monocular on a real sequence, scored against its cam0 ground truth.
fn mono_on(sequence: &str) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let seq = data(sequence);
    let gt = seq.join("groundtruth_cam0.tum");
    process_json(
        &seq,
        &dir.path().join("out"),
        &["--mode", "mono", "--gt", gt.to_str().unwrap()],
    )
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn euroc_mh01_motion_beats_the_opencv_mono_baseline() {
    let s = mono_on("euroc_mh01_motion");
    // The plain OpenCV monocular VO: 0.30 % of path (Sim3), initialised at frame 2.
    let ate = s["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 0.30, "ATE {ate} %");
    assert!(s["initialization_frame"].as_u64().unwrap() <= 10, "{s}");
    assert_eq!(s["tracking_lost_frames"], 0);
    assert!(s["matched"].as_u64().unwrap() >= 110);
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn kitti_seq2_beats_the_opencv_mono_baseline() {
    let s = mono_on("kitti_seq2");
    // The plain OpenCV monocular VO: 1.83 % of path (Sim3).
    let ate = s["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 1.83, "ATE {ate} %");
    assert_eq!(s["tracking_lost_frames"], 0);
    assert!(s["matched"].as_u64().unwrap() >= 45, "{s}");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn the_micro_slice_is_not_initialised_for_want_of_motion() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let s = process_json(&data("euroc_v1_01_micro"), &out, &["--mode", "mono"]);
    assert!(s["initialization_frame"].is_null(), "{s}");
    let why = s["not_initialised"].as_str().unwrap();
    assert!(why.contains("moved a median"), "{why}");
    let tum = std::fs::read_to_string(out.join("trajectory.tum")).unwrap();
    assert_eq!(tum.lines().filter(|l| !l.starts_with('#')).count(), 0);
}

#[test]
fn a_turn_on_the_spot_before_the_swim_initialises_soon_after_the_first_translation() {
    // 90 deg of yaw over 4 s on the spot; the forward speed ramps up from 3.5 s (frame 52).
    let (sim, s) = mono_on_an_8_s_dive(&["--seed", "5", "--spin-start", "4"]);
    assert_eq!(sim["spin_start_s"], 4.0);
    let init = s["initialization_frame"].as_u64().expect("initialised");
    assert!(init <= 52 + 30, "initialised at frame {init}");
    assert_eq!(s["tracking_lost_frames"], 0);
    assert_eq!(s["maps"], 1);
    // 1.8 % here (the plain OpenCV monocular VO: 4.2 %); the trinocular path gets 0.11 %.
    let ate = s["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 4.0, "ATE {ate} %");
}

#[test]
fn a_blackout_is_crossed_by_relocalising_against_the_last_keyframe() {
    // 1 s of textureless water (15 frames): every track is lost.
    let (_, s) = mono_on_an_8_s_dive(&["--seed", "6", "--blackout", "3:1"]);
    // One map: the same scale and frame before and after (a new map gave 26.6 % here).
    assert_eq!(s["maps"], 1, "{s}");
    assert!(s["relocalisations"].as_u64().unwrap() >= 1);
    assert_eq!(s["tracking_lost_frames"], 15, "{s}");
    // 0.57 % here.
    let ate = s["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 1.5, "ATE {ate} %");
}

/// An 8 s dive at 15 fps with `args` through the monocular path: its `sim.json` and summary.
fn mono_on_an_8_s_dive(args: &[&str]) -> (serde_json::Value, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    let mut all = vec!["--seconds", "8", "--fps", "15"];
    all.extend_from_slice(args);
    simulate(&dive, &all);
    let sim =
        serde_json::from_str(&std::fs::read_to_string(dive.join("sim.json")).unwrap()).unwrap();
    let s = process_json(&dive, &dir.path().join("out"), &["--mode", "mono"]);
    (sim, s)
}
