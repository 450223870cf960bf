//! The odometry's front end run ahead (as `reefmap process` runs it, on its own thread) gives
//! the same poses as running it in line, bit for bit.

mod common;
use common::simulate;

use nalgebra::Isometry3;
use reefmap::io::euroc::{
    DEFAULT_SYNC_TOLERANCE_NS, EurocRecording, ReadOptions, SyncedFrame, read_euroc,
};
use reefmap::odometry::{StereoOdometry, VoParams, WindowParams};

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

/// The 6 s dive (15 fps, seed 3) the window's tests run on, in a temporary folder.
fn short_dive() -> (tempfile::TempDir, EurocRecording) {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "6", "--fps", "15", "--seed", "3"]);
    let rec = read_euroc(&dive, &ReadOptions::default()).unwrap();
    (dir, rec)
}

/// Every frame through the odometry, in line.
fn push_all(vo: &mut StereoOdometry, frames: &[SyncedFrame]) {
    for f in frames {
        let frame = f.load().unwrap();
        let images: Vec<_> = frame.images.iter().map(|i| i.to_luma8()).collect();
        vo.push(f.t_ns, &images).unwrap();
    }
}

/// The local window on a short dive: keyframes keep their inlier features, so landmarks are
/// seen from several keyframes; every adjustment lowers its cost; every frame's pose is its
/// keyframe's (as adjusted) times the motion solved from it; and the window's trajectory is
/// better than the keyframe chain's alone.
#[test]
fn the_local_window_adjusts_keyframes_that_share_landmarks() {
    let (_dir, rec) = short_dive();
    let calib = rec.calibration.clone().unwrap();
    let truth = reefmap::job::inputs::recorded_truth(&rec).unwrap();
    let frames = rec.synchronised(DEFAULT_SYNC_TOLERANCE_NS);
    let run = |params: VoParams| {
        let mut vo =
            StereoOdometry::new(&calib, &[0, 1, 2], Isometry3::identity(), params).unwrap();
        push_all(&mut vo, &frames);
        vo
    };
    let on = run(VoParams::default());
    let off = run(VoParams {
        window: WindowParams {
            keyframes: 0,
            ..WindowParams::default()
        },
        ..VoParams::default()
    });
    assert!(off.window_reports.is_empty());
    assert!(
        on.window_reports.len() >= 3,
        "{} adjustments",
        on.window_reports.len()
    );
    for r in &on.window_reports {
        assert!(r.points >= 30, "{r:?}");
        assert!(r.bundle.final_cost <= r.bundle.initial_cost, "{r:?}");
        assert!(r.bundle.final_rms < 2.0, "{r:?}");
    }
    // The frame poses the map takes are the ones written.
    for (i, p) in on.body_poses.iter().enumerate() {
        let body = on.frame_pose(i).unwrap() * on.body_from_rect().inverse();
        assert!((body.translation.vector - p.world_from_frame.translation.vector).norm() < 1e-12);
    }
    assert!(on.frame_pose(on.body_poses.len()).is_none());
    assert!(on.settled_frames() < on.body_poses.len());
    let ate = |vo: &StereoOdometry| {
        reefmap::eval::ate::ate_se3(&truth, &vo.body_poses)
            .unwrap()
            .ate_percent_of_path
    };
    let (a_on, a_off) = (ate(&on), ate(&off));
    eprintln!("6 s dive: ATE {a_on:.3} % with the window, {a_off:.3} % without");
    assert!(a_on < a_off, "{a_on} vs {a_off}");
}

/// The window's IMU and trinocular measurements on a short dive run as `reefmap process` runs
/// it (the IMU aiding, the start at the accelerometer's level): the keyframes carry the
/// accelerometer's up as a prior; measured per partner, most views carry the pairs' own
/// disparities; and none of it leaves the trajectory far from the truth.
#[test]
fn the_window_takes_the_gravity_direction_and_each_partners_disparity() {
    let (_dir, rec) = short_dive();
    let calib = rec.calibration.clone().unwrap();
    let truth = reefmap::job::inputs::recorded_truth(&rec).unwrap();
    let frames = rec.synchronised(DEFAULT_SYNC_TOLERANCE_NS);
    let run = |window: WindowParams| {
        let aid = reefmap::job::inputs::inertial_aid(&rec, &calib).unwrap();
        let level = aid
            .level_start(frames[0].t_ns, 500_000_000, 2_000_000_000)
            .unwrap();
        let start = Isometry3::from_parts(nalgebra::Translation3::identity(), level);
        let params = VoParams {
            window,
            ..VoParams::default()
        };
        let mut vo = StereoOdometry::new(&calib, &[0, 1, 2], start, params)
            .unwrap()
            .with_inertial(aid);
        push_all(&mut vo, &frames);
        let ate = reefmap::eval::ate::ate_se3(&truth, &vo.body_poses)
            .unwrap()
            .ate_percent_of_path;
        (vo.window_reports, ate)
    };
    let (plain, ate_plain) = run(WindowParams::default());
    let (no_gravity, ate_no_gravity) = run(WindowParams {
        gravity_sigma_rad: 0.0,
        ..WindowParams::default()
    });
    let (partners, ate_partners) = run(WindowParams {
        per_partner: true,
        ..WindowParams::default()
    });
    eprintln!(
        "6 s dive with its IMU: ATE {ate_plain:.4} %, {ate_no_gravity:.4} % without the gravity \
         priors, {ate_partners:.4} % per partner"
    );
    assert!(plain.len() >= 3, "{} adjustments", plain.len());
    // Every keyframe has its up but those of the first 1.2 s (the accelerometer's 1 s span
    // and the 0.2 s of its velocities reach back before the dive): here the first two.
    let last = plain.last().unwrap();
    assert!(last.gravity_priors >= 3, "{last:?}");
    assert!(
        plain.iter().all(|r| r.keyframes - r.gravity_priors <= 2),
        "{plain:?}"
    );
    assert!(no_gravity.iter().all(|r| r.gravity_priors == 0));
    assert!(plain.iter().all(|r| r.partner_views == 0));
    for r in &partners {
        assert!(2 * r.partner_views >= r.views, "{r:?}");
        // Views with both pairs' disparities give two residuals each.
        assert!(r.bundle.active > r.views + r.partner_views / 2, "{r:?}");
    }
    for ate in [ate_plain, ate_no_gravity, ate_partners] {
        assert!(ate < 0.2, "{ate} %");
    }
}
