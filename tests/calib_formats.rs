//! Calibration formats: EuRoC's rig as a Kalibr camchain-imucam, as OpenCV's FileStorage
//! files (written by OpenCV itself) and its cam0 as a ROS CameraInfo YAML imports to the
//! numbers of its `sensor.yaml` files, reefmap's
//! own calibration round-trips through Kalibr's files, and `reefmap process --calib` takes a
//! Kalibr camchain as it takes reefmap's file.

mod common;
use common::{process_json, simulate};

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use reefmap::io::tum::read_tum;
use reefmap::rig::Calibration;
use reefmap::rig::euroc_yaml::{SensorYaml, read_sensor_yaml};
use reefmap::rig::kalibr::{parse_camchain, to_camchain_string, to_imu_yaml_string};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/calib")
        .join(name)
}

fn pose_gap(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        (a.translation.vector - b.translation.vector).norm(),
        a.rotation.angle_to(&b.rotation),
    )
}

fn euroc_camera(n: usize) -> reefmap::rig::CalibratedCamera {
    match read_sensor_yaml(
        &data(&format!("euroc_cam{n}_sensor.yaml")),
        &format!("cam{n}"),
    ) {
        Ok(SensorYaml::Camera(c)) => c,
        other => panic!("cam{n}: {other:?}"),
    }
}

#[test]
fn euroc_as_a_kalibr_camchain_imports_to_its_sensor_yaml_numbers() {
    let text = std::fs::read_to_string(data("euroc-camchain-imucam.yaml")).unwrap();
    let kalibr = parse_camchain(&text, None).unwrap();
    assert_eq!(kalibr.cameras.len(), 2);
    // The time shift is zero: no IMU entry without Kalibr's imu.yaml.
    assert!(kalibr.imu.is_none());
    for (n, k) in kalibr.cameras.iter().enumerate() {
        let e = euroc_camera(n);
        assert_eq!(k.camera.name, e.camera.name);
        assert_eq!(
            (
                k.camera.width,
                k.camera.height,
                k.camera.fx,
                k.camera.fy,
                k.camera.cx,
                k.camera.cy
            ),
            (
                e.camera.width,
                e.camera.height,
                e.camera.fx,
                e.camera.fy,
                e.camera.cx,
                e.camera.cy
            )
        );
        assert_eq!(k.camera.dist, e.camera.dist);
        // EuRoC's T_BS is rigid to about 1e-9 only; both imports make it rigid.
        let (t, r) = pose_gap(&k.body_from_cam, &e.body_from_cam);
        assert!(t < 1e-8 && r < 1e-8, "cam{n}: {t} m, {r} rad");
    }
    // Without the T_cam_imu entries the body is cam0 and cam1 comes from T_cn_cnm1.
    let mut chain = String::new();
    let mut skip = 0;
    for line in text.lines() {
        if line.trim_start().starts_with("T_cam_imu") {
            skip = 5;
        }
        if skip > 0 {
            skip -= 1;
            continue;
        }
        chain.push_str(line);
        chain.push('\n');
    }
    let chained = parse_camchain(&chain, None).unwrap();
    assert_eq!(chained.cameras[0].body_from_cam, Isometry3::identity());
    let (e0, e1) = (euroc_camera(0), euroc_camera(1));
    let (t, r) = pose_gap(
        &chained.cameras[1].body_from_cam,
        &(e0.body_from_cam.inverse() * e1.body_from_cam),
    );
    assert!(t < 1e-8 && r < 1e-8, "{t} m, {r} rad");
    // cam1 without either transform cannot be placed.
    let broken = chain.replace("T_cn_cnm1", "T_other");
    let e = parse_camchain(&broken, None).unwrap_err().to_string();
    assert!(e.contains("T_cn_cnm1"), "{e}");
}

#[test]
fn euroc_as_opencv_files_imports_to_its_sensor_yaml_numbers() {
    let (e0, e1) = (euroc_camera(0), euroc_camera(1));
    let same_intrinsics = |a: &reefmap::rig::Camera, b: &reefmap::rig::Camera| {
        assert_eq!((a.width, a.height), (b.width, b.height));
        for (x, y) in [(a.fx, b.fx), (a.fy, b.fy), (a.cx, b.cx), (a.cy, b.cy)] {
            assert_eq!(x, y);
        }
        assert_eq!(a.dist, b.dist);
    };
    let stereo = Calibration::from_file(&data("euroc-opencv-stereo.yml")).unwrap();
    assert_eq!(stereo.cameras.len(), 2);
    assert!(stereo.imu.is_none());
    same_intrinsics(&stereo.cameras[0].camera, &e0.camera);
    same_intrinsics(&stereo.cameras[1].camera, &e1.camera);
    // The body is cam0; R, T place cam1 relative to it.
    assert_eq!(stereo.cameras[0].body_from_cam, Isometry3::identity());
    let (t, r) = pose_gap(
        &stereo.cameras[1].body_from_cam,
        &(e0.body_from_cam.inverse() * e1.body_from_cam),
    );
    assert!(t < 1e-8 && r < 1e-8, "{t} m, {r} rad");
    // The same rig as a Kalibr camchain: the same relative pose.
    let text = std::fs::read_to_string(data("euroc-camchain-imucam.yaml")).unwrap();
    let kalibr = parse_camchain(&text, None).unwrap();
    let (t, r) = pose_gap(
        &stereo.cameras[1].body_from_cam,
        &(kalibr.cameras[0].body_from_cam.inverse() * kalibr.cameras[1].body_from_cam),
    );
    assert!(t < 1e-8 && r < 1e-8, "{t} m, {r} rad");
    let single = Calibration::from_file(&data("euroc-opencv-cam0.yml")).unwrap();
    assert_eq!(single.cameras.len(), 1);
    same_intrinsics(&single.cameras[0].camera, &e0.camera);
    // A camera matrix with skew, or a missing size, is refused with the key named.
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.yml");
    let text = std::fs::read_to_string(data("euroc-opencv-cam0.yml")).unwrap();
    std::fs::write(&bad, text.replacen("458.654, 0.,", "458.654, 0.5,", 1)).unwrap();
    let e = Calibration::from_file(&bad).unwrap_err().to_string();
    assert!(e.contains("camera_matrix") && e.contains("skew"), "{e}");
    std::fs::write(&bad, text.replace("image_width", "width")).unwrap();
    let e = Calibration::from_file(&bad).unwrap_err().to_string();
    assert!(e.contains("image_width"), "{e}");
}

/// A ROS CameraInfo YAML (as `camera_calibration` saves one camera; `make_ros.py`) imports to
/// the camera's `sensor.yaml` numbers; a model reefmap does not have is refused by name.
#[test]
fn euroc_cam0_as_a_ros_camera_info_imports_to_its_sensor_yaml_numbers() {
    let e0 = euroc_camera(0);
    let ros = Calibration::from_file(&data("euroc-ros-cam0.yaml")).unwrap();
    assert_eq!(ros.cameras.len(), 1);
    assert!(ros.imu.is_none());
    let (a, b) = (&ros.cameras[0].camera, &e0.camera);
    assert_eq!((a.width, a.height), (b.width, b.height));
    assert_eq!((a.fx, a.fy, a.cx, a.cy), (b.fx, b.fy, b.cx, b.cy));
    assert_eq!(a.dist, b.dist);
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("fisheye.yaml");
    let text = std::fs::read_to_string(data("euroc-ros-cam0.yaml")).unwrap();
    std::fs::write(&bad, text.replace("plumb_bob", "equidistant")).unwrap();
    let e = Calibration::from_file(&bad).unwrap_err().to_string();
    assert!(
        e.contains("distortion_model") && e.contains("equidistant"),
        "{e}"
    );
}

#[test]
fn reefmaps_calibration_round_trips_through_kalibrs_files() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut original =
        Calibration::from_yaml_file(&root.join("calib/aquasensor_v1_water.yaml")).unwrap();
    original.medium = reefmap::rig::Medium::Air;
    let imu = original.imu.as_mut().unwrap();
    assert_eq!(imu.body_from_imu, Isometry3::identity());
    imu.time_offset_ns = 2_500_000;
    let dir = tempfile::tempdir().unwrap();
    let camchain = dir.path().join("rig-camchain-imucam.yaml");
    std::fs::write(&camchain, to_camchain_string(&original).unwrap()).unwrap();
    // Without the IMU's file the time shift has nowhere to go: refused, the key named.
    let e = Calibration::from_file(&camchain).unwrap_err().to_string();
    assert!(
        e.contains("timeshift_cam_imu") && e.contains("imu.yaml"),
        "{e}"
    );
    let imu = original.imu.as_ref().unwrap();
    std::fs::write(dir.path().join("rig-imu.yaml"), to_imu_yaml_string(imu)).unwrap();
    let back = Calibration::from_file(&camchain).unwrap();
    assert_eq!(back.cameras.len(), original.cameras.len());
    for (b, o) in back.cameras.iter().zip(&original.cameras) {
        assert_eq!(b.camera, o.camera);
        let (t, r) = pose_gap(&b.body_from_cam, &o.body_from_cam);
        assert!(t < 1e-12 && r < 1e-12, "{}: {t} m, {r} rad", o.camera.name);
    }
    let b = back.imu.as_ref().unwrap();
    assert_eq!(b.body_from_imu, imu.body_from_imu);
    assert_eq!(
        (b.rate_hz, b.time_offset_ns),
        (imu.rate_hz, imu.time_offset_ns)
    );
    assert_eq!(
        b.noise.gyro_noise_density_rad_s_sqrt_hz,
        imu.noise.gyro_noise_density_rad_s_sqrt_hz
    );
    assert_eq!(
        b.noise.accel_random_walk_m_s3_sqrt_hz,
        imu.noise.accel_random_walk_m_s3_sqrt_hz
    );
    // A camera with k3 has no place in Kalibr's radtan.
    let mut k3 = original.clone();
    k3.cameras[0].camera.dist.k3 = 0.01;
    assert!(to_camchain_string(&k3).is_err());
}

#[test]
fn process_takes_a_kalibr_camchain_as_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "1", "--fps", "15", "--seed", "3"]);
    let own = dive.join("calib.yaml");
    let calib = Calibration::from_file(&own).unwrap();
    let camchain = dir.path().join("dive-camchain-imucam.yaml");
    std::fs::write(&camchain, to_camchain_string(&calib).unwrap()).unwrap();
    if let Some(imu) = &calib.imu {
        std::fs::write(dir.path().join("dive-imu.yaml"), to_imu_yaml_string(imu)).unwrap();
    }
    let (a, b) = (dir.path().join("own"), dir.path().join("kalibr"));
    process_json(&dive, &a, &["--calib", own.to_str().unwrap()]);
    process_json(&dive, &b, &["--calib", camchain.to_str().unwrap()]);
    let (ta, tb) = (
        read_tum(&a.join("trajectory.tum")).unwrap(),
        read_tum(&b.join("trajectory.tum")).unwrap(),
    );
    assert_eq!(ta.len(), tb.len());
    for (pa, pb) in ta.iter().zip(&tb) {
        let (t, r) = pose_gap(&pa.world_from_frame, &pb.world_from_frame);
        assert!(t < 1e-6 && r < 1e-6, "{t} m, {r} rad");
    }
}

#[test]
fn inspect_exports_a_recordings_calibration_and_every_format_reads_it_back() {
    use reefmap::io::calib_files::{CalibFormat, load_calibration};
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "0.3", "--fps", "10"]);
    let truth = Calibration::from_file(&dive.join("calib.yaml")).unwrap();
    // The folder itself reads as its sensor.yaml files (EuRoC keeps no medium: air).
    let folder = load_calibration(&dive, CalibFormat::Auto).unwrap();
    assert_eq!(folder.cameras.len(), 3);
    for (f, t) in folder.cameras.iter().zip(&truth.cameras) {
        assert_eq!(f.camera, t.camera);
        let (dt, dr) = pose_gap(&f.body_from_cam, &t.body_from_cam);
        assert!(dt < 1e-12 && dr < 1e-12);
    }
    let inspect = |file: &Path, format: &str| {
        let o = common::reefmap(&[
            "inspect",
            dive.to_str().unwrap(),
            "--export-calib",
            file.to_str().unwrap(),
            "--export-format",
            format,
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    // reefmap's file: the same numbers (extrinsics stored as matrices, back as quaternions to
    // the last bit), and exported again the same bytes.
    let own = dir.path().join("rig.yaml");
    inspect(&own, "reefmap");
    let back = load_calibration(&own, CalibFormat::Reefmap).unwrap();
    assert_eq!(back, load_calibration(&own, CalibFormat::Auto).unwrap());
    assert_eq!((back.medium, &back.imu), (folder.medium, &folder.imu));
    for (a, b) in back.cameras.iter().zip(&folder.cameras) {
        assert_eq!((&a.camera, a.rate_hz), (&b.camera, b.rate_hz));
        let (dt, dr) = pose_gap(&a.body_from_cam, &b.body_from_cam);
        assert!(dt < 1e-15 && dr < 1e-15, "{dt} m {dr} rad");
    }
    let again = dir.path().join("rig-again.yaml");
    reefmap::io::calib_files::export_calibration(
        &back,
        &again,
        reefmap::io::calib_files::ExportFormat::Reefmap,
    )
    .unwrap();
    // A second round: everything but the rotations' last bits (a matrix in the file, a
    // quaternion in memory) is the same.
    let twice = load_calibration(&again, CalibFormat::Reefmap).unwrap();
    for (a, b) in twice.cameras.iter().zip(&back.cameras) {
        assert_eq!(a.camera, b.camera);
        let (dt, dr) = pose_gap(&a.body_from_cam, &b.body_from_cam);
        assert!(dt == 0.0 && dr < 1e-15, "{dt} m {dr} rad");
    }
    // Kalibr's camchain and imu.yaml: the same rig to the last bits of the chained poses.
    let camchain = dir.path().join("rig-camchain-imucam.yaml");
    inspect(&camchain, "kalibr");
    assert!(dir.path().join("rig-imu.yaml").is_file());
    for format in [CalibFormat::Auto, CalibFormat::Kalibr] {
        let k = load_calibration(&camchain, format).unwrap();
        assert_eq!(k.cameras.len(), 3);
        for (a, b) in k.cameras.iter().zip(&folder.cameras) {
            assert_eq!(a.camera, b.camera);
            let (dt, dr) = pose_gap(&a.body_from_cam, &b.body_from_cam);
            assert!(dt < 1e-12 && dr < 1e-12, "{dt} m {dr} rad");
        }
        let (i, j) = (k.imu.as_ref().unwrap(), folder.imu.as_ref().unwrap());
        assert_eq!((i.rate_hz, i.noise), (j.rate_hz, j.noise));
    }
    let k = load_calibration(&camchain, CalibFormat::Kalibr).unwrap();
    let again = dir.path().join("again-camchain-imucam.yaml");
    reefmap::io::calib_files::export_calibration(
        &k,
        &again,
        reefmap::io::calib_files::ExportFormat::Kalibr,
    )
    .unwrap();
    // Kalibr's imu.yaml holds no rotation: the same bytes.
    assert_eq!(
        std::fs::read(dir.path().join("rig-imu.yaml")).unwrap(),
        std::fs::read(dir.path().join("again-imu.yaml")).unwrap()
    );
    // A Kalibr export with an IMU under another name is refused, naming the rule.
    let o = common::reefmap(&[
        "inspect",
        dive.to_str().unwrap(),
        "--export-calib",
        dir.path().join("rig.kalibr.yaml").to_str().unwrap(),
        "--export-format",
        "kalibr",
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("camchain-imucam"), "{err}");
    // One camera's EuRoC sensor.yaml reads as a one-camera rig, detected or named.
    let cam0 = dive.join("mav0/cam0/sensor.yaml");
    for format in [CalibFormat::Auto, CalibFormat::Euroc] {
        let c = load_calibration(&cam0, format).unwrap();
        assert_eq!(c.cameras.len(), 1);
        assert_eq!(c.cameras[0].camera, folder.cameras[0].camera);
    }
    // A format named wrongly is one line naming the file.
    for (file, format) in [
        (&own, CalibFormat::Kalibr),
        (&camchain, CalibFormat::Opencv),
        (&cam0, CalibFormat::Reefmap),
    ] {
        let e = load_calibration(file, format).unwrap_err().to_string();
        assert!(e.contains(file.to_str().unwrap()), "{e}");
        assert_eq!(e.lines().count(), 1, "{e}");
    }
    // `process --calib-format` takes the named format.
    let out = dir.path().join("out");
    process_json(
        &dive,
        &out,
        &[
            "--calib",
            camchain.to_str().unwrap(),
            "--calib-format",
            "kalibr",
            "--quiet",
        ],
    );
}
