//! `reefmap simulate` end to end: the written dive reads back with `inspect` and the EuRoC
//! reader, its IMU agrees with its ground truth, and the same seed gives the same bytes.

mod common;
use common::reefmap;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::UnitQuaternion;
use reefmap::io::euroc::{GroundTruthState, ImuSample, ReadOptions, read_euroc};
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
    // 200 Hz from -0.5 s to half a second after the last frame (5/6 s): 367 samples, as
    // simulate reports.
    assert_eq!(imus[0]["count"], 367);
    assert_eq!(imus[0]["count"], report["imu_samples"]);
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

/// Gyro integrated (midpoint rule) over IMU samples `start..end` against the ground-truth
/// relative rotation: (error, error with the true bias removed) in degrees.
fn gyro_error_deg(
    imu: &[ImuSample],
    gt: &[GroundTruthState],
    start: usize,
    end: usize,
) -> (f64, f64) {
    let (mut q, mut q_unbiased) = (UnitQuaternion::identity(), UnitQuaternion::identity());
    for k in start..end {
        let dt = (imu[k + 1].t_ns - imu[k].t_ns) as f64 * 1e-9;
        let w = (imu[k].gyro_rad_s + imu[k + 1].gyro_rad_s) * 0.5;
        let b = (gt[k].gyro_bias_rad_s.unwrap() + gt[k + 1].gyro_bias_rad_s.unwrap()) * 0.5;
        q *= UnitQuaternion::from_scaled_axis(w * dt);
        q_unbiased *= UnitQuaternion::from_scaled_axis((w - b) * dt);
    }
    let truth = gt[start].world_from_body.rotation.inverse() * gt[end].world_from_body.rotation;
    (
        q.angle_to(&truth).to_degrees(),
        q_unbiased.angle_to(&truth).to_degrees(),
    )
}

/// Accelerometer residual of IMU sample `k` (1 <= k < len - 1): the measured specific force less
/// the true bias against R^T (a + g), with the acceleration from the ground-truth velocity. It
/// is within the accelerometer's white noise (2e-3 / sqrt(0.005 s) = 0.028 m/s^2 per axis).
fn accel_residual(imu: &[ImuSample], gt: &[GroundTruthState], k: usize) -> f64 {
    let dt = (gt[k + 1].t_ns - gt[k - 1].t_ns) as f64 * 1e-9;
    let a =
        (gt[k + 1].velocity_in_world_m_s.unwrap() - gt[k - 1].velocity_in_world_m_s.unwrap()) / dt;
    let expected =
        gt[k].world_from_body.rotation.inverse() * (a + nalgebra::Vector3::new(0.0, 0.0, 9.81));
    (imu[k].accel_m_s2 - gt[k].accel_bias_m_s2.unwrap() - expected).norm()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The IMU samples and ground-truth states of a simulated dive (one state per sample).
fn imu_and_truth(dir: &Path) -> (Vec<ImuSample>, Vec<GroundTruthState>) {
    let rec = read_euroc(dir, &ReadOptions::default()).unwrap();
    let imu = rec.imu.expect("imu0").samples;
    let gt = rec.ground_truth.expect("ground truth").states;
    assert_eq!(imu.len(), gt.len());
    assert!(imu.iter().zip(&gt).all(|(i, g)| i.t_ns == g.t_ns));
    (imu, gt)
}

#[test]
fn simulated_imu_is_consistent_with_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    simulate(
        dir.path(),
        &["--seconds", "6", "--fps", "1", "--seed", "11"],
    );
    let (imu, gt) = imu_and_truth(dir.path());
    // 200 Hz from half a second before the first frame (0 s) to half a second after the last
    // (5 s): 6 s, 1201 samples, each with its ground-truth state.
    assert_eq!(imu.len(), 1201);
    assert_eq!(
        imu.last().unwrap().t_ns - imu[0].t_ns,
        6_000_000_000,
        "-0.5 .. 5.5 s"
    );
    assert!(
        gt.iter()
            .all(|s| s.gyro_bias_rad_s.is_some() && s.accel_bias_m_s2.is_some())
    );
    // Gyro integrated over 0.5 s windows against the relative ground-truth rotation.
    let window = 100; // 0.5 s at 200 Hz
    let (mut errors_deg, mut errors_unbiased_deg): (Vec<f64>, Vec<f64>) = (0..imu.len() - window)
        .step_by(window)
        .map(|start| gyro_error_deg(&imu, &gt, start, start + window))
        .unzip();
    let (m, mu) = (median(&mut errors_deg), median(&mut errors_unbiased_deg));
    // Every full 0.5 s window of the 6 s: 12.
    assert_eq!(errors_deg.len(), 12);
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
    let mut residuals: Vec<f64> = (1..imu.len() - 1)
        .map(|k| accel_residual(&imu, &gt, k))
        .collect();
    // Every sample but the first and the last (central differences of the velocity).
    assert_eq!(residuals.len(), 1199);
    let m = median(&mut residuals);
    assert!(m < 0.06, "median accelerometer residual {m} m/s^2");
}

/// Texture of an 8-bit image: blurred by a 5x5 box (edges clamped) to average the sensor noise
/// down, then the standard deviation inside each 32x32 tile (so that the smooth vignetting
/// hardly counts), averaged over the tiles; in grey levels.
fn texture(png: &[u8]) -> f64 {
    let img = image::load_from_memory(png).unwrap().to_luma8();
    let (w, h) = (img.width() as i64, img.height() as i64);
    let at = |x: i64, y: i64| {
        f64::from(img.get_pixel(x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32)[0])
    };
    let blurred = |x: i64, y: i64| {
        let mut s = 0.0;
        for dy in -2..=2 {
            for dx in -2..=2 {
                s += at(x + dx, y + dy);
            }
        }
        s / 25.0
    };
    let tile = 32;
    let mut stds = Vec::new();
    for ty in 0..h / tile {
        for tx in 0..w / tile {
            let v: Vec<f64> = (0..tile * tile)
                .map(|k| blurred(tx * tile + k % tile, ty * tile + k / tile))
                .collect();
            let mean = v.iter().sum::<f64>() / v.len() as f64;
            let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / v.len() as f64;
            stds.push(var.sqrt());
        }
    }
    stds.iter().sum::<f64>() / stds.len() as f64
}

#[test]
fn issue5_blackout_frames_have_no_texture_and_the_rest_is_unchanged() {
    let (plain, dark) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let args = ["--seconds", "1.2", "--fps", "5", "--seed", "3"];
    simulate(plain.path(), &args);
    let report = simulate(
        dark.path(),
        &[&args[..], &["--blackout", "0.4:0.4"]].concat(),
    );
    assert_eq!(report["blackouts"], serde_json::json!([[0.4, 0.4]]));
    let sim_json: Value =
        serde_json::from_slice(&std::fs::read(dark.path().join("sim.json")).unwrap()).unwrap();
    assert_eq!(sim_json["blackouts"], serde_json::json!([[0.4, 0.4]]));
    let (fp, fd) = (all_files(plain.path()), all_files(dark.path()));
    assert_eq!(fp.keys().collect::<Vec<_>>(), fd.keys().collect::<Vec<_>>());
    // Frames at 0.4 and 0.6 s are blank in all three cameras; everything else but sim.json
    // is byte-identical to the dive without the blackout.
    let blank_stamps = ["1700000000400000000.png", "1700000000600000000.png"];
    let mut blank = 0;
    for (path, bytes) in &fp {
        let name = path.file_name().unwrap().to_str().unwrap();
        if blank_stamps.contains(&name) {
            blank += 1;
            let (textured, veiled) = (texture(bytes), texture(&fd[path]));
            assert!(
                veiled < 1.0 && textured > 8.0 * veiled,
                "{}: texture {veiled} grey levels with the blackout, {textured} without",
                path.display()
            );
        } else if name != "sim.json" {
            assert!(bytes == &fd[path], "{} differs", path.display());
        }
    }
    assert_eq!(blank, 6);
}

/// Mean of `|a - b|` over the pixels and channels of two PNGs, and the share of pixels whose
/// red channel (or gray level) rose by more than 10 levels.
fn change(a: &[u8], b: &[u8]) -> (f64, f64) {
    let (a, b) = (
        image::load_from_memory(a).unwrap().to_rgb8(),
        image::load_from_memory(b).unwrap().to_rgb8(),
    );
    let mean = a
        .as_raw()
        .iter()
        .zip(b.as_raw())
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.as_raw().len() as f64;
    let redder = a
        .pixels()
        .zip(b.pixels())
        .filter(|(p, q)| i32::from(q.0[0]) - i32::from(p.0[0]) > 10)
        .count() as f64
        / f64::from(a.width() * a.height());
    (mean, redder)
}

#[test]
fn issue14_sediment_plume_veils_part_of_its_frames_and_the_rest_is_unchanged() {
    let (plain, silty) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let args = ["--seconds", "1.2", "--fps", "5", "--seed", "3"];
    simulate(plain.path(), &args);
    let report = simulate(
        silty.path(),
        &[&args[..], &["--sediment", "0.2:0.8"]].concat(),
    );
    let expected = serde_json::json!([{"start_s": 0.2, "len_s": 0.8}]);
    assert_eq!(report["sediment"], expected);
    let sim_json: Value =
        serde_json::from_slice(&std::fs::read(silty.path().join("sim.json")).unwrap()).unwrap();
    assert_eq!(sim_json["sediment"], expected);
    // Frames 1..=4 (0.2 .. 0.8 s) are in the stretch; the plume is thin and small as it rises
    // (frames 1, 2) and covers part of every camera's view from mid-stretch (frame 3).
    let frames = &sim_json["sediment_frames"];
    for cam in ["cam0", "cam1", "cam2"] {
        let list: Vec<u64> = frames[cam]
            .as_array()
            .unwrap_or_else(|| panic!("{cam} in {frames}"))
            .iter()
            .map(|v| v.as_u64().unwrap())
            .collect();
        assert!(list.iter().all(|k| (1..=4).contains(k)), "{cam}: {list:?}");
        assert!(list.contains(&3), "{cam}: {list:?}");
    }
    let (fp, fs) = (all_files(plain.path()), all_files(silty.path()));
    assert_eq!(fp.keys().collect::<Vec<_>>(), fs.keys().collect::<Vec<_>>());
    let mid = ["1700000000600000000.png"];
    let stretch = [
        "1700000000200000000.png",
        "1700000000400000000.png",
        "1700000000600000000.png",
        "1700000000800000000.png",
    ];
    let mut veiled = 0;
    for (path, bytes) in &fp {
        let name = path.file_name().unwrap().to_str().unwrap();
        if mid.contains(&name) {
            veiled += 1;
            // Part of the frame, not all of it: the texture stays (no blackout), some pixels
            // change a lot and most of the frame stays.
            let (mean, brighter) = change(bytes, &fs[path]);
            assert!(mean > 1.0, "{}: mean change {mean}", path.display());
            assert!(
                (0.05..0.8).contains(&brighter),
                "{}: {brighter} of the pixels brighter",
                path.display()
            );
            assert!(
                texture(&fs[path]) > 0.4 * texture(bytes),
                "{}",
                path.display()
            );
        } else if !stretch.contains(&name) && name != "sim.json" {
            assert!(bytes == &fs[path], "{} differs", path.display());
        }
    }
    assert_eq!(veiled, 3);
    // One thread gives the same bytes as several.
    let single = tempfile::tempdir().unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_reefmap"))
        .args(
            [
                &[
                    "simulate",
                    "--out",
                    single.path().to_str().unwrap(),
                    "--quiet",
                ],
                &args[..],
                &["--sediment", "0.2:0.8"],
            ]
            .concat(),
        )
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let one = all_files(single.path());
    for (path, bytes) in &fs {
        assert!(
            bytes == &one[path],
            "{} differs with one thread",
            path.display()
        );
    }
}

#[test]
fn issue5_jolt_rolls_and_sways_the_ground_truth_and_the_imu_follows() {
    let (plain, jolted) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let args = ["--seconds", "3", "--fps", "2", "--seed", "11"];
    simulate(plain.path(), &args);
    let report = simulate(jolted.path(), &[&args[..], &["--jolt", "1.5"]].concat());
    assert_eq!(report["jolts"], serde_json::json!([1.5]));
    let (_, gt0) = imu_and_truth(plain.path());
    let (imu, gt) = imu_and_truth(jolted.path());
    let t_s = |g: &GroundTruthState| (g.t_ns - 1_700_000_000_000_000_000) as f64 * 1e-9;
    // 200 Hz from -0.5 s to 3 s (half a second after the last frame, 2.5 s): 701 states.
    assert_eq!((gt0.len(), gt.len()), (701, 701));
    let (mut peak, mut calm, mut bumped) = (None, 0, 0);
    for (a, b) in gt0.iter().zip(&gt) {
        assert_eq!(a.t_ns, b.t_ns);
        let t = t_s(b);
        let d_roll_deg = a
            .world_from_body
            .rotation
            .angle_to(&b.world_from_body.rotation)
            .to_degrees();
        let d = b.world_from_body.translation.vector - a.world_from_body.translation.vector;
        // Only the sway (world y) moves.
        assert!(d.x.abs() < 1e-9 && d.z.abs() < 1e-9, "t = {t}: {d}");
        if (t - 1.5).abs() > 0.5 + 1e-6 {
            assert!(
                d_roll_deg < 1e-6 && d.y.abs() < 1e-9,
                "t = {t}: {d_roll_deg} deg, {} m",
                d.y
            );
            calm += 1;
        } else {
            // Inside the jolt's second the roll and the sway follow the bump sin^4(pi s),
            // s = t - 1 s, to their peaks of 17 degrees and 20 cm.
            let bump = (std::f64::consts::PI * (t - 1.0)).sin().powi(4);
            assert!(
                (d_roll_deg - 17.0 * bump).abs() < 1e-3 && (d.y - 0.20 * bump).abs() < 1e-6,
                "t = {t}: {d_roll_deg} deg, {} m against the bump {bump}",
                d.y
            );
            bumped += 1;
        }
        if (t - 1.5).abs() < 1e-6 {
            peak = Some((d_roll_deg, d.y));
        }
    }
    // -0.5 .. 0.995 s and 2.005 .. 3 s are calm (300 + 200 states), 1 .. 2 s jolted (201).
    assert_eq!((calm, bumped), (500, 201));
    let (roll_deg, sway_m) = peak.expect("a ground-truth state at the jolt's centre");
    assert!((roll_deg - 17.0).abs() < 1e-3, "peak roll {roll_deg} deg");
    assert!((sway_m - 0.20).abs() < 1e-6, "peak sway {sway_m} m");
    // The roll is about the diver's forward axis (the AQUASENSOR body x).
    let k = gt.iter().position(|g| (t_s(g) - 1.5).abs() < 1e-6).unwrap();
    let rel = gt0[k].world_from_body.rotation.inverse() * gt[k].world_from_body.rotation;
    let axis = rel.axis().unwrap();
    assert!(axis.x.abs() > 0.999_999, "{axis:?}");
    // Gyro integrated across the whole jolt (0.9 .. 2.1 s) and over 0.25 s windows inside it.
    let index = |t: f64| gt.iter().position(|g| (t_s(g) - t).abs() < 1e-6).unwrap();
    let (e, eu) = gyro_error_deg(&imu, &gt, index(0.9), index(2.1));
    assert!(
        e < 0.5 && eu < 0.05,
        "gyro across the jolt: {e} deg, {eu} deg bias-corrected"
    );
    for w in 0..4 {
        let t = 1.0 + 0.25 * f64::from(w);
        let (e, eu) = gyro_error_deg(&imu, &gt, index(t), index(t + 0.25));
        assert!(
            e < 0.2 && eu < 0.03,
            "gyro {t} .. {} s: {e} deg, {eu} deg",
            t + 0.25
        );
    }
    // The specific force stays exact through the jolt.
    let mut residuals: Vec<f64> = (index(1.0)..index(2.0))
        .map(|k| accel_residual(&imu, &gt, k))
        .collect();
    let m = median(&mut residuals);
    assert!(
        m < 0.06,
        "median accelerometer residual in the jolt {m} m/s^2"
    );
    // The world is the same: same reef, and the frames away from the jolt are unchanged.
    let (fp, fj) = (all_files(plain.path()), all_files(jolted.path()));
    assert!(fp[Path::new("truth/seabed.ply")] == fj[Path::new("truth/seabed.ply")]);
    for stamp in [
        "1700000000000000000",
        "1700000000500000000",
        "1700000002500000000",
    ] {
        let png = PathBuf::from(format!("mav0/cam0/data/{stamp}.png"));
        assert!(fp[&png] == fj[&png], "{} differs", png.display());
    }
    let png = PathBuf::from("mav0/cam0/data/1700000001500000000.png");
    assert!(fp[&png] != fj[&png], "the jolt moves the view");
}

#[test]
fn issue5_jolt_reaches_the_orientation_sensor() {
    let (plain, jolted) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let args = ["--rig", "aquasensor-v2", "--seconds", "2", "--fps", "1"];
    simulate(plain.path(), &args);
    simulate(jolted.path(), &[&args[..], &["--jolt", "0.5"]].concat());
    let orient = |dir: &Path| {
        read_euroc(dir, &ReadOptions::default())
            .unwrap()
            .orientation
            .expect("orient0")
            .samples
    };
    let (o0, o) = (orient(plain.path()), orient(jolted.path()));
    let at = |samples: &[reefmap::io::euroc::OrientationSample], t_ns: i64| {
        samples
            .iter()
            .min_by_key(|s| (s.t_ns - t_ns).abs())
            .unwrap()
            .world_from_sensor
    };
    let peak = 1_700_000_000_500_000_000;
    let d_deg = at(&o0, peak).angle_to(&at(&o, peak)).to_degrees();
    assert!(
        (d_deg - 17.0).abs() < 0.5,
        "orientation sensor: {d_deg} deg at the jolt"
    );
    let calm = 1_700_000_001_500_000_000;
    assert!(at(&o0, calm).angle_to(&at(&o, calm)).to_degrees() < 0.5);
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
    // Without a 6-DOF IMU the ground truth is one state per frame: 0 and 0.2 s.
    assert_eq!(gt.len(), 2);
    let samples = &orientation.samples;
    // 100 Hz from half a second before the first frame to half a second after the last:
    // -0.5 .. 0.7 s, 121 samples, 10 ms apart.
    assert_eq!(samples.len(), 121);
    assert!(
        samples
            .windows(2)
            .all(|w| w[1].t_ns - w[0].t_ns == 10_000_000)
    );
    assert_eq!(samples[0].t_ns + 500_000_000, gt[0].t_ns);
    // The orientation sensor reads the true attitude to within its noise (0.25 degrees per
    // axis) and heading error (below 0.6 degrees): every sample at a frame, and every sample
    // between the two frames against the ground truth interpolated (the diver turns by a
    // fraction of a degree in 0.2 s).
    let mut at_frames = 0;
    let mut between = 0;
    let mut worst_deg = 0.0_f64;
    for s in samples {
        let Some(k) = gt
            .windows(2)
            .position(|w| w[0].t_ns <= s.t_ns && s.t_ns <= w[1].t_ns)
        else {
            continue;
        };
        let (g0, g1) = (&gt[k], &gt[k + 1]);
        let u = (s.t_ns - g0.t_ns) as f64 / (g1.t_ns - g0.t_ns) as f64;
        let truth = g0
            .world_from_body
            .rotation
            .slerp(&g1.world_from_body.rotation, u);
        let error_deg = s.world_from_sensor.angle_to(&truth).to_degrees();
        assert!(error_deg < 2.0, "t_ns {}: {error_deg} deg", s.t_ns);
        worst_deg = worst_deg.max(error_deg);
        if s.t_ns == g0.t_ns || s.t_ns == g1.t_ns {
            at_frames += 1;
        } else {
            between += 1;
        }
    }
    assert_eq!((at_frames, between), (2, 19), "worst {worst_deg} deg");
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
        vec!["simulate", "--out", out, "--blackout", "0.5:0"],
        vec!["simulate", "--out", out, "--blackout=-1:2"],
        vec!["simulate", "--out", out, "--blackout", "19:2"],
        vec!["simulate", "--out", out, "--blackout", "3"],
        vec!["simulate", "--out", out, "--blackout", "x:1"],
        vec!["simulate", "--out", out, "--sediment", "0.5:0"],
        vec!["simulate", "--out", out, "--sediment=-1:2"],
        vec!["simulate", "--out", out, "--sediment", "19:2"],
        vec!["simulate", "--out", out, "--sediment", "x:1"],
        vec!["simulate", "--out", out, "--jolt", "25"],
        vec!["simulate", "--out", out, "--jolt", "-0.5"],
        vec!["simulate", "--out", out, "--speed=-0.1"],
        vec!["simulate", "--out", out, "--speed", "3"],
        vec!["simulate", "--out", out, "--speed", "NaN"],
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
