//! The odometry's front end run ahead (as `reefmap process` runs it, on its own thread) gives
//! the same poses as running it in line, bit for bit.

mod common;
use common::simulate;

use nalgebra::Isometry3;
use reefmap::io::euroc::{DEFAULT_SYNC_TOLERANCE_NS, ReadOptions, read_euroc};
use reefmap::odometry::{StereoOdometry, VoParams};

#[test]
fn front_end_ahead_equals_push_in_line() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "1", "--fps", "15", "--seed", "7"]);
    let rec = read_euroc(&dive, &ReadOptions::default()).unwrap();
    let calib = rec.calibration.clone().unwrap();
    let frames = rec.synchronised(DEFAULT_SYNC_TOLERANCE_NS);
    assert_eq!(frames.len(), 15);
    let cameras = [0, 1, 2];
    let new = || {
        StereoOdometry::new(&calib, &cameras, Isometry3::identity(), VoParams::default()).unwrap()
    };
    let (mut inline, mut ahead) = (new(), new());
    // Every frame prepared first, the odometry after: the front end never sees a pose.
    let front = ahead.front_end();
    let mut prepared = Vec::new();
    for f in &frames {
        let frame = f.load().unwrap();
        let images: Vec<_> = frame.images.iter().map(|i| i.to_luma8()).collect();
        inline.push(f.t_ns, &images).unwrap();
        prepared.push(front.prepare(f.t_ns, &images).unwrap());
    }
    for p in prepared {
        ahead.push_prepared(p);
    }
    assert_eq!(inline.statuses, ahead.statuses);
    assert_eq!(inline.body_poses, ahead.body_poses);
    assert!(inline.statuses.iter().filter(|s| !s.lost).count() >= 14);
}
