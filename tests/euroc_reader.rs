//! The EuRoC/ASL reader on folders written here (hermetic) and on the shared real data
//! (`REEFMAP_DATA`; those tests are ignored without it: run them with `--include-ignored`).

mod common;
use common::data;

use std::fs;
use std::path::{Path, PathBuf};

use image::{GrayImage, ImageBuffer, Luma, Rgb, RgbImage};
use reefmap::io::euroc::{EurocErrorKind, EurocRecording, ReadOptions, read_euroc};
use reefmap::io::tum::parse_tum;
use reefmap::rig::calib::PairOrientation;
use reefmap::rig::{ImuKind, Medium};

// ---------------------------------------------------------------- helpers

fn read(path: &Path) -> EurocRecording {
    match read_euroc(path, &ReadOptions::default()) {
        Ok(rec) => rec,
        Err(err) => panic!("reading {}: {err}", path.display()),
    }
}

const T0: i64 = 1_000_000_000_000;
const FRAME_NS: i64 = 50_000_000;

fn camera_yaml(tx: f64) -> String {
    format!(
        "%YAML:1.0\n# General sensor definitions.\nsensor_type: camera\ncomment: tiny\n\
         T_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, {tx},\n         0.0, 1.0, 0.0, 0.0,\n\
         \x20        0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\nrate_hz: 20\n\
         resolution: [8, 6]\ncamera_model: pinhole\nintrinsics: [10.5, 10.25, 3.5, 2.5] #fu, fv, cu, cv\n\
         distortion_model: radial-tangential\ndistortion_coefficients: [-0.1, 0.01, 0.001, -0.002]\n"
    )
}

const IMU_YAML: &str = "%YAML:1.0\nsensor_type: imu\ncomment: tiny IMU\nT_BS:\n  cols: 4\n  rows: 4\n  \
    data: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]\n\
    rate_hz: 200\ngyroscope_noise_density: 1.6968e-04\ngyroscope_random_walk: 1.9393e-05\n\
    accelerometer_noise_density: 2.0000e-3\naccelerometer_random_walk: 3.0000e-3\n";

/// A small stereo + IMU + orientation + ground-truth recording under `dir/mav0`: 5 rows per
/// camera, cam1's last image missing on disk, an IMU file with `\r\n`, a header, a blank line
/// and spaces after commas. Returns `dir`.
fn write_tiny(dir: &Path) -> PathBuf {
    let mav0 = dir.join("mav0");
    for (cam, tx) in [("cam0", 0.0), ("cam1", 0.1)] {
        let folder = mav0.join(cam);
        fs::create_dir_all(folder.join("data")).unwrap();
        let mut csv = String::from("#timestamp [ns],filename\n");
        for k in 0..5_i64 {
            let t = T0 + k * FRAME_NS;
            csv.push_str(&format!("{t},{t}.png\n"));
            if cam == "cam1" && k == 4 {
                continue; // listed, not on disk
            }
            let offset = if cam == "cam1" { 100 } else { 0 };
            GrayImage::from_fn(8, 6, |x, y| Luma([(offset + k * 10) as u8 + (x + y) as u8]))
                .save(folder.join("data").join(format!("{t}.png")))
                .unwrap();
        }
        fs::write(folder.join("data.csv"), csv).unwrap();
        fs::write(folder.join("sensor.yaml"), camera_yaml(tx)).unwrap();
    }

    let imu = mav0.join("imu0");
    fs::create_dir_all(&imu).unwrap();
    let mut csv = String::from(
        "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],\
         a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]\r\n\r\n",
    );
    for k in 0..41_i64 {
        let t = T0 + k * 5_000_000;
        csv.push_str(&format!(
            "{t}, {:.3}, -0.002, 0.003, 0.1, 0.2, 9.81\r\n",
            k as f64 * 0.001
        ));
    }
    fs::write(imu.join("data.csv"), csv).unwrap();
    fs::write(imu.join("sensor.yaml"), IMU_YAML).unwrap();

    let orient = mav0.join("orient0");
    fs::create_dir_all(&orient).unwrap();
    let h = std::f64::consts::FRAC_1_SQRT_2;
    fs::write(
        orient.join("data.csv"),
        format!(
            "#timestamp [ns],q_w,q_x,q_y,q_z\n{T0},1,0,0,0\n{},{h},0,0,{h}\n",
            T0 + 10_000_000
        ),
    )
    .unwrap();

    let gt = mav0.join("state_groundtruth_estimate0");
    fs::create_dir_all(&gt).unwrap();
    fs::write(
        gt.join("data.csv"),
        format!(
            "#timestamp,px,py,pz,qw,qx,qy,qz\n{T0},1,2,3,1,0,0,0\n{},1.5,2,3,0,1,0,0\n",
            T0 + FRAME_NS
        ),
    )
    .unwrap();
    dir.to_path_buf()
}

// ---------------------------------------------------------------- hermetic

#[test]
fn tiny_folder_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let rec = read(&write_tiny(dir.path()));
    assert_eq!(rec.root, dir.path().join("mav0"));
    let names: Vec<&str> = rec.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["cam0", "cam1"]);
    assert_eq!(rec.cameras[0].entries.len(), 5);
    assert_eq!(rec.cameras[0].entries[1].t_ns, T0 + FRAME_NS);

    let imu = rec.imu.as_ref().unwrap();
    assert_eq!(imu.samples.len(), 41);
    assert_eq!(imu.samples[2].t_ns, T0 + 10_000_000);
    assert_eq!(imu.samples[2].gyro_rad_s.x, 0.002);
    assert_eq!(imu.samples[2].accel_m_s2.z, 9.81);
    let imu_cal = imu.calibration.as_ref().unwrap();
    assert_eq!(imu_cal.rate_hz, 200.0);

    let orient = rec.orientation.as_ref().unwrap();
    assert_eq!(orient.samples.len(), 2);
    let yaw = orient.samples[1].world_from_sensor.euler_angles().2;
    assert!((yaw - std::f64::consts::FRAC_PI_2).abs() < 1e-12);

    let gt = rec.ground_truth.as_ref().unwrap();
    assert_eq!(gt.name, "state_groundtruth_estimate0");
    assert_eq!(gt.states.len(), 2);
    assert_eq!(gt.states[1].world_from_body.translation.vector.x, 1.5);
    assert!((gt.states[1].world_from_body.rotation.angle() - std::f64::consts::PI).abs() < 1e-12);
    assert!(gt.states[0].velocity_in_world_m_s.is_none());
    assert!(gt.states[0].accel_bias_m_s2.is_none());

    let calib = rec.calibration.as_ref().unwrap();
    assert_eq!(calib.medium, Medium::Air);
    assert_eq!(calib.cameras.len(), 2);
    let c0 = &calib.cameras[0].camera;
    assert_eq!(
        (c0.width, c0.height, c0.fx, c0.fy, c0.cx, c0.cy),
        (8, 6, 10.5, 10.25, 3.5, 2.5)
    );
    assert_eq!(<[f64; 5]>::from(c0.dist), [-0.1, 0.01, 0.001, -0.002, 0.0]);
    assert_eq!(calib.imu.as_ref().unwrap().kind, ImuKind::GyroAccel);
    let pair = calib.pair_geometry(0, 1).unwrap();
    assert_eq!(pair.orientation, PairOrientation::Horizontal);
    assert!((pair.baseline_m - 0.1).abs() < 1e-12);
}

#[test]
fn listed_rows_without_images_are_dropped() {
    let dir = tempfile::tempdir().unwrap();
    let rec = read(&write_tiny(dir.path()));
    let cam1 = &rec.cameras[1];
    assert_eq!(cam1.listed_rows, 5);
    assert_eq!(cam1.entries.len(), 4);
    assert_eq!(cam1.missing_images(), 1);
    assert!(cam1.entries.iter().all(|e| e.source.path().is_file()));
    assert_eq!(rec.synchronised(0).len(), 4);
}

#[test]
fn frames_decode_one_at_a_time() {
    let dir = tempfile::tempdir().unwrap();
    let rec = read(&write_tiny(dir.path()));
    let frames = rec.frames();
    assert_eq!(frames.len(), 4);
    for (k, frame) in frames.enumerate() {
        let frame = frame.unwrap();
        assert_eq!(frame.t_ns, T0 + k as i64 * FRAME_NS);
        assert_eq!(frame.images.len(), 2);
        let left = frame.images[0].as_luma8().unwrap();
        let right = frame.images[1].as_luma8().unwrap();
        assert_eq!(left.dimensions(), (8, 6));
        assert_eq!(left.get_pixel(0, 0)[0], (k * 10) as u8);
        assert_eq!(right.get_pixel(2, 1)[0], (100 + k * 10 + 3) as u8);
    }
}

#[test]
fn mav0_itself_is_accepted() {
    let dir = tempfile::tempdir().unwrap();
    write_tiny(dir.path());
    let rec = read(&dir.path().join("mav0"));
    assert_eq!(rec.root, dir.path().join("mav0"));
    assert_eq!(rec.cameras.len(), 2);
}

#[test]
fn medium_is_an_option() {
    let dir = tempfile::tempdir().unwrap();
    let options = ReadOptions {
        medium: Medium::Water,
    };
    let rec = read_euroc(&write_tiny(dir.path()), &options).unwrap();
    assert_eq!(rec.calibration.unwrap().medium, Medium::Water);
}

#[test]
fn stamps_within_the_tolerance_are_synchronised() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    // Shift cam1's stamps by 0.4 ms (file names unchanged).
    let csv = root.join("mav0/cam1/data.csv");
    let text = fs::read_to_string(&csv).unwrap();
    let shifted: String = text
        .lines()
        .map(|l| match l.split_once(',') {
            Some((t, f)) if !l.starts_with('#') => {
                format!("{},{f}\n", t.parse::<i64>().unwrap() + 400_000)
            }
            _ => format!("{l}\n"),
        })
        .collect();
    fs::write(&csv, shifted).unwrap();
    let rec = read(&root);
    assert_eq!(rec.frames().len(), 4);
    assert_eq!(rec.synchronised(0).len(), 0);
    assert_eq!(
        rec.synchronised(1_000_000)[0].camera_t_ns,
        [T0, T0 + 400_000]
    );
}

#[test]
fn malformed_rows_name_the_file_and_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    let csv = root.join("mav0/imu0/data.csv");
    let mut text = fs::read_to_string(&csv).unwrap();
    text.push_str("1000300000000, 0.1, 0.2\r\n"); // line 44: 3 fields
    fs::write(&csv, &text).unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert_eq!(err.path, csv);
    assert!(
        matches!(err.kind, EurocErrorKind::Csv { line: 44, .. }),
        "{err}"
    );
    let message = err.to_string();
    assert!(
        message.contains("imu0/data.csv") && message.contains("line 44"),
        "{message}"
    );

    let text = text.replace(
        "0.1, 0.2, 9.81\r\n1000300000000, 0.1, 0.2\r\n",
        "0.1, 0.2, 9.81\r\n",
    );
    let text = text.replace(
        ", 0.003, 0.1, 0.2, 9.81\r\n",
        ", 0.003, 0.1, 0.2, 9.81x\r\n",
    );
    fs::write(&csv, text).unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(err.kind, EurocErrorKind::Csv { line: 3, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("9.81x"), "{err}");
}

#[test]
fn bad_camera_csv_and_unordered_stamps() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    let csv = root.join("mav0/cam0/data.csv");
    fs::write(&csv, "#timestamp [ns],filename\n20,a.png\n10,b.png\n").unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert_eq!(err.path, csv);
    assert!(
        matches!(err.kind, EurocErrorKind::Csv { line: 3, .. }),
        "{err}"
    );
    fs::write(&csv, "#timestamp [ns],filename\n1.5e9,a.png\n").unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(err.kind, EurocErrorKind::Csv { line: 2, .. }),
        "{err}"
    );
}

#[test]
fn bad_sensor_yaml_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    let yaml = root.join("mav0/cam1/sensor.yaml");
    fs::write(
        &yaml,
        camera_yaml(0.1).replace("radial-tangential", "equidistant"),
    )
    .unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert_eq!(err.path, yaml);
    assert!(err.to_string().contains("equidistant"), "{err}");

    fs::write(&yaml, camera_yaml(0.1).replace("rate_hz: 20\n", "")).unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert!(err.to_string().contains("rate_hz"), "{err}");

    fs::write(&yaml, IMU_YAML).unwrap();
    let err = read_euroc(&root, &ReadOptions::default()).unwrap_err();
    assert!(
        matches!(err.kind, EurocErrorKind::WrongSensorType { .. }),
        "{err}"
    );
}

#[test]
fn a_camera_without_sensor_yaml_means_no_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    fs::remove_file(root.join("mav0/cam1/sensor.yaml")).unwrap();
    let rec = read(&root);
    assert!(rec.calibration.is_none());
    assert!(rec.cameras[0].calibration.is_some());
    assert!(rec.cameras[1].calibration.is_none());
}

#[test]
fn missing_folder_and_missing_mav0() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let err = read_euroc(&missing, &ReadOptions::default()).unwrap_err();
    assert!(matches!(err.kind, EurocErrorKind::NotFound));
    assert_eq!(err.path, missing);
    let err = read_euroc(dir.path(), &ReadOptions::default()).unwrap_err();
    assert!(matches!(err.kind, EurocErrorKind::NoMav0), "{err}");
    fs::create_dir(dir.path().join("mav0")).unwrap();
    let err = read_euroc(dir.path(), &ReadOptions::default()).unwrap_err();
    assert!(matches!(err.kind, EurocErrorKind::NoStreams), "{err}");
}

#[test]
fn rgb_and_16_bit_cameras_sorted_numerically() {
    let dir = tempfile::tempdir().unwrap();
    let mav0 = dir.path().join("mav0");
    for cam in ["cam10", "cam2", "cam0"] {
        let folder = mav0.join(cam);
        fs::create_dir_all(folder.join("data")).unwrap();
        fs::write(folder.join("data.csv"), "#t,f\n5,5.png\n").unwrap();
        let png = folder.join("data/5.png");
        match cam {
            "cam0" => RgbImage::from_pixel(3, 2, Rgb([10, 20, 30]))
                .save(png)
                .unwrap(),
            "cam2" => ImageBuffer::<Luma<u16>, Vec<u16>>::from_pixel(3, 2, Luma([4000]))
                .save(png)
                .unwrap(),
            _ => GrayImage::from_pixel(3, 2, Luma([7])).save(png).unwrap(),
        }
    }
    let rec = read(dir.path());
    let names: Vec<&str> = rec.cameras.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["cam0", "cam2", "cam10"]);
    assert!(rec.calibration.is_none());
    let frame = rec.frames().next().unwrap().unwrap();
    assert_eq!(
        frame.images[0].as_rgb8().unwrap().get_pixel(2, 1),
        &Rgb([10, 20, 30])
    );
    assert_eq!(
        frame.images[1].as_luma16().unwrap().get_pixel(0, 0)[0],
        4000
    );
    assert_eq!(frame.images[2].as_luma8().unwrap().get_pixel(0, 0)[0], 7);
}

#[test]
fn gt0_with_velocity_and_biases() {
    let dir = tempfile::tempdir().unwrap();
    let gt = dir.path().join("mav0/gt0");
    fs::create_dir_all(&gt).unwrap();
    fs::write(
        gt.join("data.csv"),
        "#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []\n\
         10,0,0,0,1,0,0,0,0.1,0.2,0.3,0.01,0.02,0.03,-0.1,-0.2,-0.3\n",
    )
    .unwrap();
    fs::write(
        gt.join("sensor.yaml"),
        "%YAML:1.0\n# Trivial pose for sensor\nT_BS: {cols: 4}\n",
    )
    .unwrap();
    let rec = read(dir.path());
    let state = rec.ground_truth.as_ref().unwrap().states[0];
    assert_eq!(state.velocity_in_world_m_s.unwrap().z, 0.3);
    assert_eq!(state.gyro_bias_rad_s.unwrap().y, 0.02);
    assert_eq!(state.accel_bias_m_s2.unwrap().x, -0.1);
    assert!(rec.cameras.is_empty() && rec.imu.is_none());
    assert_eq!(rec.frames().len(), 0);
}

// ---------------------------------------------------------------- shared real data

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn v1_01_micro_has_95_stereo_frames_and_intersects_cam1() {
    let rec = read(&data("euroc_v1_01_micro"));
    assert_eq!(rec.cameras.len(), 2);
    let (cam0, cam1) = (&rec.cameras[0], &rec.cameras[1]);
    assert_eq!((cam0.name.as_str(), cam1.name.as_str()), ("cam0", "cam1"));
    assert_eq!(cam0.entries.len(), 95);
    assert_eq!(cam0.listed_rows, 95);
    assert_eq!(cam1.entries.len(), 95);
    assert_eq!(cam1.listed_rows, cam1.entries.len() + 4);
    assert_eq!(cam0.entries[0].t_ns, 1_403_715_273_262_142_976);

    let mut count = 0;
    for frame in rec.frames() {
        let frame = frame.unwrap();
        assert_eq!(frame.images.len(), 2);
        for img in &frame.images {
            let gray = img.as_luma8().expect("EuRoC images are 8-bit gray");
            assert_eq!(gray.dimensions(), (752, 480));
        }
        count += 1;
    }
    assert_eq!(count, 95);
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
// The literals are copied from the file's text, digit for digit.
#[allow(clippy::excessive_precision)]
fn v1_01_micro_imu_has_29120_rows() {
    let rec = read(&data("euroc_v1_01_micro"));
    let imu = rec.imu.unwrap();
    assert_eq!(imu.samples.len(), 29120);
    let first = &imu.samples[0];
    assert_eq!(first.t_ns, 1_403_715_273_262_142_976);
    assert_eq!(first.gyro_rad_s.x, -0.0020943951023931952);
    assert_eq!(first.gyro_rad_s.z, 0.07749261878854824);
    assert_eq!(first.accel_m_s2.x, 9.0874956666666655);
    assert_eq!(first.accel_m_s2.z, -3.6938381666666662);
    // At near rest the accelerometer reads about g.
    let norm = first.accel_m_s2.norm();
    assert!((norm - 9.81).abs() < 0.2, "{norm}");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn v1_01_micro_calibration_equals_sensor_yaml() {
    let rec = read(&data("euroc_v1_01_micro"));
    let calib = rec.calibration.unwrap();
    assert_eq!(calib.medium, Medium::Air);
    let c0 = &calib.cameras[0];
    assert_eq!(c0.camera.name, "cam0");
    assert_eq!((c0.camera.width, c0.camera.height), (752, 480));
    assert_eq!(
        (c0.camera.fx, c0.camera.fy, c0.camera.cx, c0.camera.cy),
        (458.654, 457.296, 367.215, 248.375)
    );
    assert_eq!(
        <[f64; 5]>::from(c0.camera.dist),
        [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.0]
    );
    assert_eq!(c0.rate_hz, Some(20.0));
    let t = c0.body_from_cam.translation.vector;
    assert!((t.x + 0.0216401454975).abs() < 1e-12);
    assert!((t.y + 0.064676986768).abs() < 1e-12);
    assert!((t.z - 0.00981073058949).abs() < 1e-12);
    let r = c0.body_from_cam.to_homogeneous();
    assert!((r[(0, 0)] - 0.0148655429818).abs() < 1e-6);
    assert!((r[(2, 2)] - 0.999660727178).abs() < 1e-6);

    let c1 = &calib.cameras[1].camera;
    assert_eq!(
        (c1.fx, c1.fy, c1.cx, c1.cy),
        (457.587, 456.134, 379.999, 255.238)
    );
    assert_eq!(
        <[f64; 5]>::from(c1.dist),
        [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05, 0.0]
    );

    let imu = calib.imu.as_ref().unwrap();
    assert_eq!(imu.kind, ImuKind::GyroAccel);
    assert_eq!(imu.rate_hz, 200.0);
    assert_eq!(imu.noise.gyro_noise_density_rad_s_sqrt_hz, 1.6968e-4);
    assert_eq!(imu.noise.gyro_random_walk_rad_s2_sqrt_hz, 1.9393e-5);
    assert_eq!(imu.noise.accel_noise_density_m_s2_sqrt_hz, 2.0e-3);
    assert_eq!(imu.noise.accel_random_walk_m_s3_sqrt_hz, 3.0e-3);

    // The VI-sensor's stereo baseline is about 11 cm, horizontal.
    let pair = calib.pairs_with_reference()[0];
    assert_eq!(pair.orientation, PairOrientation::Horizontal);
    assert!(
        (pair.baseline_m - 0.110).abs() < 0.001,
        "{}",
        pair.baseline_m
    );
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn v1_01_micro_ground_truth_matches_its_tum_copy() {
    let rec = read(&data("euroc_v1_01_micro"));
    let gt = rec.ground_truth.unwrap();
    assert_eq!(gt.name, "state_groundtruth_estimate0");
    assert_eq!(gt.states.len(), 2895);
    let first = &gt.states[0];
    assert_eq!(first.t_ns, 1_403_715_273_262_142_976);
    let p = first.world_from_body.translation.vector;
    assert_eq!((p.x, p.y, p.z), (0.878895, 2.1834, 0.948427));
    let q = first.world_from_body.rotation;
    assert!(
        (q.w - 0.069433).abs() < 1e-5 && (q.i + 0.824237).abs() < 1e-5,
        "{q:?}"
    );
    assert!((first.velocity_in_world_m_s.unwrap().x - 0.00157587).abs() < 1e-12);
    assert!((first.gyro_bias_rad_s.unwrap().z - 0.0770299).abs() < 1e-12);
    assert!((first.accel_bias_m_s2.unwrap().y - 0.0659796).abs() < 1e-12);

    let tum =
        parse_tum(&fs::read_to_string(data("euroc_v1_01_micro/groundtruth.tum")).unwrap()).unwrap();
    // The TUM copy prints seconds with 5 decimals.
    let same = tum
        .iter()
        .find(|p| (p.t_ns - first.t_ns).abs() < 10_000)
        .expect("first stamp in the TUM copy");
    let dp = (same.world_from_frame.translation.vector - p).norm();
    let dq = same.world_from_frame.rotation.angle_to(&q);
    assert!(dp < 1e-5 && dq < 1e-4, "dp {dp} dq {dq}");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn kitti_seq2_has_51_frames_and_a_537_mm_baseline() {
    let rec = read(&data("kitti_seq2"));
    assert!(rec.imu.is_none());
    let frames: Vec<_> = rec.frames().collect();
    assert_eq!(frames.len(), 51);
    let last = frames.last().unwrap().as_ref().unwrap();
    for img in &last.images {
        assert_eq!((img.width(), img.height()), (1241, 376));
    }
    let calib = rec.calibration.unwrap();
    assert_eq!(calib.cameras[0].camera.fx, 718.856);
    assert_eq!(calib.cameras[0].camera.width, 1241);
    let pair = calib.pair_geometry(0, 1).unwrap();
    assert_eq!(pair.orientation, PairOrientation::Horizontal);
    assert!(
        (pair.baseline_m - 0.537).abs() < 0.001,
        "{}",
        pair.baseline_m
    );
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn mh01_motion_has_120_frames() {
    let rec = read(&data("euroc_mh01_motion"));
    assert_eq!(rec.synchronised(0).len(), 120);
    assert_eq!(rec.frames().len(), 120);
    assert!(rec.imu.is_none() && rec.ground_truth.is_none());
    let calib = rec.calibration.as_ref().unwrap();
    assert_eq!(calib.cameras.len(), 2);
    assert!(calib.imu.is_none());
    let first = rec.frames().next().unwrap().unwrap();
    assert_eq!(
        (first.images[1].width(), first.images[1].height()),
        (752, 480)
    );
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn v1_02_imu_reads_gt0() {
    let rec = read(&data("euroc_v1_02_imu"));
    assert!(rec.cameras.is_empty());
    assert_eq!(rec.imu.as_ref().unwrap().samples.len(), 7999);
    let gt = rec.ground_truth.as_ref().unwrap();
    assert_eq!(gt.name, "gt0");
    assert_eq!(gt.states.len(), 3340);
    assert!(gt.states[0].accel_bias_m_s2.is_some());
}
