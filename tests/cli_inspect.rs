//! `reefmap inspect` run as a binary, on a folder written here (hermetic) and on the shared real
//! data (`REEFMAP_DATA`; those tests are ignored without it: run them with `--include-ignored`).

mod common;
use common::{data, reefmap};

use std::fs;
use std::path::{Path, PathBuf};

use image::{GrayImage, Luma, Rgb, RgbImage};
use serde_json::Value;

// ---------------------------------------------------------------- helpers

/// Run `reefmap inspect PATH --json`, check it succeeded and printed one JSON object only, and
/// that its `timings.total_ms` (the reading, without start-up and printing) is positive and
/// shorter than the whole process.
fn inspect_json(path: &Path) -> Value {
    let start = std::time::Instant::now();
    let out = reefmap(&["inspect", path.to_str().unwrap(), "--json"]);
    let wall_ms = start.elapsed().as_secs_f64() * 1e3;
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "exit {:?}, stderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        stdout.trim_end().lines().count(),
        1,
        "one line of JSON: {stdout}"
    );
    let value: Value = serde_json::from_str(&stdout).expect("stdout is one JSON object");
    assert!(value.is_object());
    let total_ms = value["timings"]["total_ms"].as_f64().unwrap();
    assert!(
        total_ms.is_finite() && total_ms > 0.0 && total_ms < wall_ms,
        "total_ms {total_ms} against {wall_ms:.1} ms for the whole process"
    );
    value
}

fn stream<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["streams"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["name"] == name)
        .unwrap_or_else(|| panic!("no stream {name} in {report}"))
}

/// `dir/mav0` with cam0 (gray 8x6, 4 rows), cam1 (RGB 8x6, 4 rows listed, 3 on disk) at
/// 20 Hz, and imu0 at 200 Hz (`\r\n`, header, one 20 ms gap).
fn write_tiny(dir: &Path) -> PathBuf {
    let mav0 = dir.join("mav0");
    let t0: i64 = 2_000_000_000;
    for cam in ["cam0", "cam1"] {
        let folder = mav0.join(cam);
        fs::create_dir_all(folder.join("data")).unwrap();
        let mut csv = String::from("#timestamp [ns],filename\r\n");
        for k in 0..4_i64 {
            let t = t0 + k * 50_000_000;
            csv.push_str(&format!("{t}, {t}.png\r\n"));
            let png = folder.join("data").join(format!("{t}.png"));
            match cam {
                "cam0" => GrayImage::from_pixel(8, 6, Luma([k as u8]))
                    .save(png)
                    .unwrap(),
                _ if k < 3 => RgbImage::from_pixel(8, 6, Rgb([1, 2, 3]))
                    .save(png)
                    .unwrap(),
                _ => {}
            }
        }
        fs::write(folder.join("data.csv"), csv).unwrap();
        fs::write(
            folder.join("sensor.yaml"),
            format!(
                "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: [1, 0, 0, {},\
                 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]\nrate_hz: 20\nresolution: [8, 6]\n\
                 camera_model: pinhole\nintrinsics: [10, 10, 3.5, 2.5]\n\
                 distortion_model: radial-tangential\ndistortion_coefficients: [0, 0, 0, 0]\n",
                if cam == "cam0" { 0.0 } else { 0.25 }
            ),
        )
        .unwrap();
    }
    let imu = mav0.join("imu0");
    fs::create_dir_all(&imu).unwrap();
    let mut csv = String::from("#timestamp [ns],wx,wy,wz,ax,ay,az\r\n");
    let mut t = t0;
    for k in 0..100 {
        t += if k == 50 { 20_000_000 } else { 5_000_000 };
        csv.push_str(&format!("{t}, 0, 0, 0, 0, 0, 9.81\r\n"));
    }
    fs::write(imu.join("data.csv"), csv).unwrap();
    dir.to_path_buf()
}

// ---------------------------------------------------------------- hermetic

#[test]
fn inspect_json_on_a_tiny_folder() {
    let dir = tempfile::tempdir().unwrap();
    let report = inspect_json(&write_tiny(dir.path()));
    let streams = report["streams"].as_array().unwrap();
    assert_eq!(streams.len(), 3);
    for s in streams {
        for key in [
            "name", "kind", "type", "count", "rate_hz", "width", "height", "encoding",
        ] {
            assert!(s.get(key).is_some(), "stream without {key}: {s}");
        }
    }
    let cam0 = stream(&report, "cam0");
    assert_eq!(cam0["kind"], "image");
    assert_eq!(cam0["type"], "euroc/image");
    assert_eq!(cam0["count"], 4);
    assert_eq!(
        (cam0["width"].as_u64(), cam0["height"].as_u64()),
        (Some(8), Some(6))
    );
    assert_eq!(cam0["encoding"], "mono8");
    assert!((cam0["rate_hz"].as_f64().unwrap() - 20.0).abs() < 1e-9);

    let cam1 = stream(&report, "cam1");
    assert_eq!(cam1["encoding"], "rgb8");
    assert_eq!(cam1["count"], 3);
    assert_eq!(cam1["listed_rows"], 4);
    assert_eq!(cam1["missing_images"], 1);

    let imu = stream(&report, "imu0");
    assert_eq!(imu["kind"], "imu");
    assert_eq!(imu["count"], 100);
    assert!(imu["width"].is_null() && imu["encoding"].is_null());
    assert!((imu["rate_hz"].as_f64().unwrap() - 200.0).abs() < 2.0);
    assert_eq!(imu["gap_count"], 1);

    let gaps = report["gaps"].as_array().unwrap();
    assert_eq!(gaps.len(), 1);
    assert_eq!(gaps[0]["stream"], "imu0");
    assert!((gaps[0]["duration_s"].as_f64().unwrap() - 0.020).abs() < 1e-12);
    assert_eq!(report["synchronised_frames"], 3);
    let pairs = &report["calibration"]["pairs"];
    assert_eq!(pairs[0]["orientation"], "horizontal");
    assert!((pairs[0]["baseline_m"].as_f64().unwrap() - 0.25).abs() < 1e-12);
}

#[test]
fn inspect_table_on_a_tiny_folder() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    let out = reefmap(&["inspect", root.join("mav0").to_str().unwrap()]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("cam0") && text.contains("8x6") && text.contains("mono8"),
        "{text}"
    );
    assert!(text.contains("rgb8") && text.contains("imu0"), "{text}");
    assert!(text.contains("synchronised camera frames: 3"), "{text}");
    assert!(text.contains("lists 4 rows but only 3 images"), "{text}");
}

/// Exit code 2 and exactly one line on stderr, which contains `needle`; nothing on stdout.
fn assert_bad_input(args: &[&str], needle: &str) {
    let out = reefmap(args);
    let stderr = String::from_utf8(out.stderr).unwrap();
    assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains(needle), "{needle:?} not in {stderr:?}");
    assert!(out.stdout.is_empty());
}

#[test]
fn missing_folder_exits_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_dive");
    let missing = missing.to_str().unwrap();
    assert_bad_input(&["inspect", missing, "--json"], missing);
    assert_bad_input(&["inspect", missing], "no such file or folder");
    let empty = dir.path().to_str().unwrap();
    assert_bad_input(&["inspect", empty, "--json"], "no mav0/");
}

#[test]
fn malformed_csv_and_yaml_exit_2_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let root = write_tiny(dir.path());
    let csv = root.join("mav0/imu0/data.csv");
    let mut text = fs::read_to_string(&csv).unwrap();
    text.push_str("3000000000000,1,2\r\n");
    fs::write(&csv, text).unwrap();
    let arg = root.to_str().unwrap();
    assert_bad_input(
        &["inspect", arg, "--json"],
        &format!("{}: line 102", csv.display()),
    );

    fs::write(&csv, "#t\n1,0,0,0,0,0,9.81\n").unwrap();
    let yaml = root.join("mav0/cam1/sensor.yaml");
    fs::write(
        &yaml,
        "%YAML:1.0\nsensor_type: camera\nT_BS: [1, 0\nrate_hz: 20\n",
    )
    .unwrap();
    assert_bad_input(&["inspect", arg, "--json"], &yaml.display().to_string());
}

// ---------------------------------------------------------------- shared real data

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn inspect_v1_01_micro() {
    let report = inspect_json(&data("euroc_v1_01_micro"));
    let streams = report["streams"].as_array().unwrap();
    assert_eq!(streams.len(), 4, "{report}");
    for name in ["cam0", "cam1"] {
        let cam = stream(&report, name);
        assert_eq!(cam["kind"], "image");
        assert_eq!(cam["count"], 95);
        assert_eq!(
            (cam["width"].as_u64(), cam["height"].as_u64()),
            (Some(752), Some(480))
        );
        assert_eq!(cam["encoding"], "mono8");
        assert!((cam["rate_hz"].as_f64().unwrap() - 20.0).abs() < 0.2);
    }
    assert_eq!(stream(&report, "cam1")["listed_rows"], 99);
    let imu = stream(&report, "imu0");
    assert_eq!(imu["kind"], "imu");
    assert_eq!(imu["count"], 29120);
    let rate = imu["rate_hz"].as_f64().unwrap();
    assert!(
        (rate - 200.0).abs() < 2.0,
        "IMU rate {rate} Hz not within 1 % of 200 Hz"
    );
    let gt = stream(&report, "state_groundtruth_estimate0");
    assert_eq!(gt["kind"], "other");
    assert_eq!(gt["count"], 2895);
    assert_eq!(report["synchronised_frames"], 95);
    assert_eq!(report["calibration"]["cameras"][0]["fx"], 458.654);
    assert_eq!(report["calibration"]["imu"]["rate_hz"], 200.0);
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn inspect_kitti_seq2_and_mh01() {
    let kitti = inspect_json(&data("kitti_seq2/mav0"));
    assert_eq!(kitti["streams"].as_array().unwrap().len(), 2);
    let cam0 = stream(&kitti, "cam0");
    assert_eq!(cam0["count"], 51);
    assert_eq!(
        (cam0["width"].as_u64(), cam0["height"].as_u64()),
        (Some(1241), Some(376))
    );
    assert!((cam0["rate_hz"].as_f64().unwrap() - 10.0).abs() < 0.1);
    let baseline = kitti["calibration"]["pairs"][0]["baseline_m"]
        .as_f64()
        .unwrap();
    assert!((baseline - 0.537).abs() < 0.001, "{baseline}");

    let mh01 = inspect_json(&data("euroc_mh01_motion"));
    assert_eq!(mh01["synchronised_frames"], 120);
    assert_eq!(stream(&mh01, "cam1")["count"], 120);
}
