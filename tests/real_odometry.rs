//! `reefmap process` on the real sequences of the shared data, its `trajectory_cam0.tum`
//! scored with `reefmap eval` against the cam0 ground truth: the bounds are the plain OpenCV
//! stereo VO's figures that issue 4 asks reefmap to beat.

mod common;

use std::path::Path;

use common::{data, process_json, reefmap};

/// ATE RMSE of `est` against `gt` (m, SE(3)-aligned) as a percentage of `gt`'s path length.
fn ate_percent(gt: &Path, est: &Path) -> f64 {
    let o = reefmap(&[
        "eval",
        gt.to_str().expect("utf-8"),
        est.to_str().expect("utf-8"),
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    let rmse = v["ate"]["rmse"].as_f64().expect("ate");
    let text = std::fs::read_to_string(gt).expect("ground truth");
    let positions: Vec<[f64; 3]> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect();
            [v[1], v[2], v[3]]
        })
        .collect();
    let path: f64 = positions
        .windows(2)
        .map(|w| {
            ((w[1][0] - w[0][0]).powi(2)
                + (w[1][1] - w[0][1]).powi(2)
                + (w[1][2] - w[0][2]).powi(2))
            .sqrt()
        })
        .sum();
    100.0 * rmse / path
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn kitti_driving_beats_the_opencv_baseline_and_finds_the_disparity_offset() {
    let seq = data("kitti_seq2");
    let out = tempfile::tempdir().expect("tempdir");
    let summary = process_json(&seq, out.path(), &["--max-disp", "191", "--quiet"]);
    assert_eq!(summary["tracking_lost_frames"], 0);
    // The sequence's disparities read about 1 px low (a fixed offset of 1.0-1.25 px gives the
    // lowest ATE); without the online estimate each frame's motion comes out 12-15 % too long.
    let offset = summary["disparity_offset_px"].as_f64().expect("offset");
    assert!((0.4..1.5).contains(&offset), "offset {offset} px");
    let percent = ate_percent(
        &seq.join("groundtruth_cam0.tum"),
        &out.path().join("trajectory_cam0.tum"),
    );
    eprintln!("KITTI 2: ATE {percent:.3} % of path, offset {offset:.3} px");
    // The OpenCV stereo baseline reaches 3.09 %, the mono one 1.83 %; measured 0.487 % (offset
    // 0.935 px; 0.900 % before the local window and the KLT's brightness gain; deterministic,
    // the same from the identity and from the truth's first pose: no IMU here). A tenth above.
    assert!(percent < 0.54, "ATE {percent} % of path");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn euroc_hand_held_motion_beats_the_opencv_baseline() {
    let seq = data("euroc_mh01_motion");
    let out = tempfile::tempdir().expect("tempdir");
    let summary = process_json(&seq, out.path(), &["--quiet"]);
    assert_eq!(summary["tracking_lost_frames"], 0);
    let percent = ate_percent(
        &seq.join("groundtruth_cam0.tum"),
        &out.path().join("trajectory_cam0.tum"),
    );
    eprintln!("MH01 motion: ATE {percent:.3} % of path");
    // The OpenCV stereo baseline reaches 0.62 %, the mono one 0.30 %; measured 0.287 % (0.493 %
    // before the local window and the KLT's brightness gain; deterministic; no IMU in this
    // excerpt, so the start is the identity, as it was). A tenth above it.
    assert!(percent < 0.32, "ATE {percent} % of path");
    // A well-calibrated rig: the offset stays near zero.
    let offset = summary["disparity_offset_px"].as_f64().expect("offset");
    assert!(offset.abs() < 0.3, "offset {offset} px");
}
