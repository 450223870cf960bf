//! The monocular path after a long loss: the map given up is taken up again where it is seen
//! again, before a new map exists (resumed) or after (the new map joined into it by a
//! similarity), so that the trajectory stays in one frame and one scale.

mod common;
use common::{process_json, simulate};

use std::collections::HashMap;
use std::path::Path;

use image::{GrayImage, Luma};
use reefmap::eval::{Alignment, ate};
use reefmap::io::tum::{StampedPose, read_tum};
use reefmap::odometry::{MonoOdometry, MonoParams};
use reefmap::rig::calib::Calibration;

#[test]
fn a_long_blackout_over_a_slow_swim_is_resumed_in_the_same_map() {
    // 4 s of textureless water (60 frames) while the diver swims 0.1 m/s: the map is given up
    // after 45 lost frames, and found again by the registration of the images once the
    // blackout ends.
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(
        &dive,
        &[
            "--seconds",
            "10",
            "--fps",
            "15",
            "--seed",
            "6",
            "--speed",
            "0.1",
            "--blackout",
            "3:4",
        ],
    );
    let s = process_json(&dive, &dir.path().join("out"), &["--mode", "mono"]);
    assert_eq!(s["maps"], 1, "{s}");
    assert_eq!(s["relocalisations"], 1, "{s}");
    // Every blackout frame is lost (predicted, then waiting for a map).
    assert!(s["tracking_lost_frames"].as_u64().unwrap() >= 60, "{s}");
    // 2.3 % here.
    let ate = s["ate_percent_of_path"].as_f64().unwrap();
    assert!(ate < 3.0, "ATE {ate} %");
}

#[test]
fn a_map_started_after_a_long_loss_is_joined_where_the_old_one_is_seen_again() {
    // The diver swims frames 0-59 of a dive, the view goes flat for 60 frames, then the diver
    // swims back from frame 139 to frame 20: the new map starts far from the old one and
    // reaches it again at frame 60.
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "10", "--fps", "15", "--seed", "6"]);
    let calib = Calibration::from_file(&dive.join("calib.yaml")).unwrap();
    let cam = &calib.cameras[0];
    let images = frames(&dive.join("mav0/cam0/data"));
    let truth: HashMap<i64, StampedPose> = read_tum(&dive.join("groundtruth.tum"))
        .unwrap()
        .into_iter()
        .map(|p| (p.t_ns, p))
        .collect();
    let order: Vec<Option<usize>> = (0..60)
        .map(Some)
        .chain(std::iter::repeat_n(None, 60))
        .chain((20..140).rev().map(Some))
        .collect();
    let (w, h) = image::image_dimensions(&images[0].1).unwrap();
    let flat = GrayImage::from_pixel(w, h, Luma([90]));
    let mut vo = MonoOdometry::new(cam.camera.clone(), cam.body_from_cam, MonoParams::default());
    let mut restamped_truth = Vec::new();
    let t0 = images[0].0;
    for (k, frame) in order.iter().enumerate() {
        let t_ns = t0 + (k as f64 * 1e9 / 15.0).round() as i64;
        let image = match frame {
            Some(f) => {
                let (t, path) = &images[*f];
                restamped_truth.push(StampedPose {
                    t_ns,
                    world_from_frame: truth[t].world_from_frame,
                });
                image::open(path).unwrap().to_luma8()
            }
            None => flat.clone(),
        };
        vo.push(t_ns, &image);
    }
    assert_eq!(vo.maps_started, 2);
    assert_eq!(vo.maps_joined, 1);
    // One frame and one scale: the way back is scored with the way out (0.17 % here; 14 %, 0.63
    // m, with the two maps left apart).
    let e = ate(&restamped_truth, &vo.body_poses, Alignment::Sim3).unwrap();
    assert!(e.matched >= 170, "{}", e.matched);
    assert!(e.ate_percent_of_path < 3.0, "{e:?}");
}

/// A camera folder's frames in time order: `(t_ns, path)`.
fn frames(dir: &Path) -> Vec<(i64, std::path::PathBuf)> {
    let mut v: Vec<(i64, std::path::PathBuf)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let path = e.unwrap().path();
            let t = path.file_stem().unwrap().to_str().unwrap().parse().unwrap();
            (t, path)
        })
        .collect();
    v.sort();
    v
}
