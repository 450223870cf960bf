//! ROS 2 bags (MCAP) in and out: a dive written as a bag reads back to the EuRoC folder's
//! streams and calibration exactly, in every chunking and compression; the two formats
//! process to the same trajectory; the real EuRoC slice bag gives the EuRoC folder's
//! trajectory; rosbag2's own test bags are read without a crash and refused in one line.

mod common;

use std::path::{Path, PathBuf};

use common::{data, reefmap, simulate};
use reefmap::io::bag::{BagTopics, BagWriteOptions, read_bag, write_bag};
use reefmap::io::euroc::{ImageSource, ReadOptions, read_euroc};
use reefmap::job::{JobConfig, Silent};
use reefmap::rig::{Calibration, Medium};

fn positions(path: &Path) -> Vec<(i64, [f64; 3])> {
    std::fs::read_to_string(path)
        .expect("trajectory")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<&str> = l.split_whitespace().collect();
            let t: f64 = v[0].parse().expect("t");
            let p = [1, 2, 3].map(|i| v[i].parse::<f64>().expect("number"));
            ((t * 1e6).round() as i64, p)
        })
        .collect()
}

/// The largest distance between the two trajectories' positions at equal stamps (m); both
/// must hold the same stamps.
fn max_difference(a: &Path, b: &Path) -> f64 {
    let (a, b) = (positions(a), positions(b));
    assert_eq!(a.len(), b.len(), "pose counts");
    a.iter()
        .zip(&b)
        .map(|((ta, pa), (tb, pb))| {
            assert_eq!(ta, tb, "stamps");
            (0..3).map(|i| (pa[i] - pb[i]).powi(2)).sum::<f64>().sqrt()
        })
        .fold(0.0, f64::max)
}

fn assert_same_calibration(a: &Calibration, b: &Calibration) {
    assert_eq!(a.cameras.len(), b.cameras.len());
    for (x, y) in a.cameras.iter().zip(&b.cameras) {
        let (p, q) = (&x.camera, &y.camera);
        assert_eq!((p.width, p.height), (q.width, q.height));
        for (u, v) in [(p.fx, q.fx), (p.fy, q.fy), (p.cx, q.cx), (p.cy, q.cy)] {
            assert!((u - v).abs() < 1e-12, "{u} vs {v}");
        }
        let (d, e): ([f64; 5], [f64; 5]) = (p.dist.into(), q.dist.into());
        assert_eq!(d, e);
        assert!(
            x.body_from_cam.to_homogeneous().relative_eq(
                &y.body_from_cam.to_homogeneous(),
                1e-12,
                1e-12
            ),
            "{} vs {}",
            x.body_from_cam,
            y.body_from_cam
        );
    }
    let (i, j) = (a.imu.as_ref().expect("imu"), b.imu.as_ref().expect("imu"));
    assert_eq!(i.rate_hz, j.rate_hz);
    let rel = |u: f64, v: f64| ((u - v) / u).abs() < 1e-12;
    assert!(rel(
        i.noise.gyro_noise_density_rad_s_sqrt_hz,
        j.noise.gyro_noise_density_rad_s_sqrt_hz
    ));
    assert!(rel(
        i.noise.accel_noise_density_m_s2_sqrt_hz,
        j.noise.accel_noise_density_m_s2_sqrt_hz
    ));
}

#[test]
fn a_dive_written_as_a_bag_reads_back_exactly_in_every_layout() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "0.4", "--fps", "10"]);
    let rec = read_euroc(&dive, &ReadOptions::default()).expect("the dive");
    let calib = rec.calibration.clone().expect("calibration");
    let layouts = [
        ("zstd", BagWriteOptions::default()),
        (
            "lz4",
            BagWriteOptions {
                compression: Some(mcap::Compression::Lz4),
                ..BagWriteOptions::default()
            },
        ),
        (
            "stored",
            BagWriteOptions {
                compression: None,
                ..BagWriteOptions::default()
            },
        ),
        (
            "unchunked",
            BagWriteOptions {
                compression: None,
                chunked: false,
                png: false,
                ..BagWriteOptions::default()
            },
        ),
        (
            "png",
            BagWriteOptions {
                png: true,
                ..BagWriteOptions::default()
            },
        ),
    ];
    for (name, options) in layouts {
        let path = dir.path().join(format!("{name}.mcap"));
        let written = write_bag(&rec, &calib, &path, options).expect("write");
        assert_eq!(written.images, 3 * 4, "{name}");
        let bag = read_bag(&path, &BagTopics::default(), Medium::Air).expect(name);
        let back = &bag.recording;
        assert_eq!(back.cameras.len(), 3, "{name}");
        for (c, d) in rec.cameras.iter().zip(&back.cameras) {
            let stamps = |s: &reefmap::io::euroc::CameraStream| -> Vec<i64> {
                s.entries.iter().map(|e| e.t_ns).collect()
            };
            assert_eq!(stamps(c), stamps(d), "{name}");
            for (e, f) in c.entries.iter().zip(&d.entries) {
                assert!(matches!(f.source, ImageSource::Bag(_)));
                let (x, y) = (e.source.read().expect("png"), f.source.read().expect("bag"));
                assert_eq!(x.to_luma8(), y.to_luma8(), "{name}: image at {}", e.t_ns);
            }
        }
        let (i, j) = (
            rec.imu.as_ref().expect("imu"),
            back.imu.as_ref().expect("imu"),
        );
        assert_eq!(i.samples, j.samples, "{name}");
        let (g, h) = (
            rec.ground_truth.as_ref().expect("gt"),
            back.ground_truth.as_ref().expect("gt"),
        );
        assert_eq!(g.states.len(), h.states.len());
        for (s, t) in g.states.iter().zip(&h.states) {
            assert_eq!(s.t_ns, t.t_ns);
            assert!(s.world_from_body.to_homogeneous().relative_eq(
                &t.world_from_body.to_homogeneous(),
                1e-12,
                1e-12
            ));
        }
        assert!(bag.calibration_problem.is_none(), "{name}");
        assert_same_calibration(&calib, back.calibration.as_ref().expect("calibration"));
        // The frames are the folder's frames.
        assert_eq!(
            rec.synchronised(1_000_000).len(),
            back.synchronised(1_000_000).len()
        );
    }
}

#[test]
fn a_simulated_dive_as_mcap_and_as_euroc_processes_to_the_same_trajectory() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (euroc, bag) = (dir.path().join("euroc"), dir.path().join("bag"));
    simulate(&euroc, &["--seconds", "2", "--fps", "10"]);
    simulate(&bag, &["--seconds", "2", "--fps", "10", "--format", "mcap"]);
    assert!(bag.join("dive.mcap").is_file() && !bag.join("mav0").exists());
    assert!(bag.join("truth").join("seabed.ply").is_file());
    let run = |input: PathBuf, out: &str| {
        let out = dir.path().join(out);
        let s = reefmap::job::run(&JobConfig::new(input, &out), &Silent).expect("process");
        (s, out.join("trajectory.tum"))
    };
    let (a, ta) = run(euroc, "out_euroc");
    // The folder holding dive.mcap, and the bag itself.
    let (b, tb) = run(bag.clone(), "out_bag_folder");
    let (c, tc) = run(bag.join("dive.mcap"), "out_bag");
    assert_eq!((a.frames, b.frames, c.frames), (20, 20, 20));
    assert_eq!(a.mode, b.mode);
    let d = max_difference(&ta, &tb);
    eprintln!("EuRoC against MCAP: {:.3} um apart at most", d * 1e6);
    // Measured 0.25 um: the quaternions and noise densities round-trip to the last bits.
    assert!(d < 1e-5, "{d} m");
    assert_eq!(max_difference(&tb, &tc), 0.0);
    // The ground truth came from /gt/pose.
    assert!(b.ate.is_some() && a.ate.is_some());
}

#[test]
fn a_bag_without_images_or_not_mcap_is_refused_in_one_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dive = dir.path().join("dive");
    simulate(
        &dive,
        &["--seconds", "0.3", "--fps", "10", "--format", "mcap"],
    );
    let bag = dive.join("dive.mcap");
    let o = reefmap(&["inspect", bag.to_str().expect("utf-8"), "--json"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(v["format"], "mcap");
    let streams = v["streams"].as_array().expect("streams");
    let cam0 = streams
        .iter()
        .find(|s| s["name"] == "/cam0/image_raw")
        .expect("cam0");
    assert_eq!(cam0["kind"], "image");
    assert_eq!(cam0["type"], "sensor_msgs/msg/Image");
    assert_eq!(cam0["count"], 3);
    assert_eq!(cam0["encoding"], "mono8");
    assert_eq!(
        (cam0["width"].as_u64(), cam0["height"].as_u64()),
        (Some(640), Some(480))
    );
    assert_eq!(v["synchronised_frames"], 3);
    assert!(
        v["calibration"]["cameras"]
            .as_array()
            .is_some_and(|c| c.len() == 3)
    );

    // Not MCAP, truncated, and no images: exit 2, one line naming the file.
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not a bag at all").expect("write");
    let bytes = std::fs::read(&bag).expect("bag");
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let strings = dir.path().join("strings.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(
            std::fs::File::create(&strings).expect("create"),
        ))
        .expect("writer");
        let schema = w
            .add_schema("std_msgs/msg/String", "ros2msg", b"string data\n")
            .expect("schema");
        let ch = w
            .add_channel(schema, "/chatter", "cdr", &Default::default())
            .expect("channel");
        for k in 0..3_u64 {
            let data = [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0];
            w.write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id: ch,
                    sequence: k as u32,
                    log_time: k,
                    publish_time: k,
                },
                &data,
            )
            .expect("message");
        }
        w.finish().expect("finish");
    }
    for (path, expected) in [
        (&junk, "not a readable MCAP file"),
        (&cut, "not a readable MCAP file"),
        (&strings, "no images in the bag"),
    ] {
        let p = path.to_str().expect("utf-8");
        let out = dir.path().join("out");
        for args in [
            vec!["inspect", p],
            vec!["process", p, "--out", out.to_str().expect("utf-8")],
        ] {
            let o = reefmap(&args);
            let err = String::from_utf8_lossy(&o.stderr);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
            assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
            assert!(err.contains(p), "{args:?}: {err}");
            if args[0] == "inspect" {
                assert!(err.contains(expected), "{args:?}: {err}");
            } else {
                assert!(
                    err.contains(expected) || err.contains("no camera images"),
                    "{args:?}: {err}"
                );
            }
        }
    }
}

/// A copy of the EuRoC folder `src` (images linked, not copied) holding only the camera
/// frames and IMU samples at `cam_stamps` / `imu_stamps`, without ground truth.
fn euroc_cut(src: &Path, dst: &Path, cam_stamps: &[i64], imu_stamps: &[i64]) {
    for cam in ["cam0", "cam1"] {
        let d = dst.join("mav0").join(cam);
        std::fs::create_dir_all(d.join("data")).expect("mkdir");
        std::fs::copy(
            src.join("mav0").join(cam).join("sensor.yaml"),
            d.join("sensor.yaml"),
        )
        .expect("sensor.yaml");
        let mut csv = String::from("#timestamp [ns],filename\n");
        for t in cam_stamps {
            let name = format!("{t}.png");
            std::os::unix::fs::symlink(
                src.join("mav0").join(cam).join("data").join(&name),
                d.join("data").join(&name),
            )
            .expect("link");
            csv.push_str(&format!("{t},{name}\n"));
        }
        std::fs::write(d.join("data.csv"), csv).expect("csv");
    }
    let imu = dst.join("mav0").join("imu0");
    std::fs::create_dir_all(&imu).expect("mkdir");
    std::fs::copy(
        src.join("mav0").join("imu0").join("sensor.yaml"),
        imu.join("sensor.yaml"),
    )
    .expect("imu sensor.yaml");
    let text =
        std::fs::read_to_string(src.join("mav0").join("imu0").join("data.csv")).expect("imu");
    let keep: std::collections::HashSet<i64> = imu_stamps.iter().copied().collect();
    let rows: String = text
        .lines()
        .filter(|l| {
            l.starts_with('#')
                || l.split(',')
                    .next()
                    .and_then(|t| t.trim().parse::<i64>().ok())
                    .is_some_and(|t| keep.contains(&t))
        })
        .map(|l| format!("{l}\n"))
        .collect();
    assert_eq!(
        rows.lines().count(),
        imu_stamps.len() + 1,
        "every IMU stamp found"
    );
    std::fs::write(imu.join("data.csv"), rows).expect("imu csv");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn the_euroc_slice_bag_gives_the_euroc_folders_trajectory() {
    let bag_path = data("mcap/euroc_V1_01_slice.mcap");
    let folder = data("euroc_v1_01_micro");
    let bag = read_bag(&bag_path, &BagTopics::default(), Medium::Air).expect("bag");
    let rec = &bag.recording;
    assert_eq!(rec.cameras.len(), 2);
    assert!(rec.calibration.is_none() && bag.calibration_problem.is_some());
    let stamps: Vec<i64> = rec.cameras[0].entries.iter().map(|e| e.t_ns).collect();
    assert_eq!(stamps.len(), 20);
    let imu: Vec<i64> = rec
        .imu
        .as_ref()
        .expect("imu")
        .samples
        .iter()
        .map(|s| s.t_ns)
        .collect();
    assert_eq!(imu.len(), 191);
    assert_eq!(rec.ground_truth.as_ref().expect("gt").states.len(), 20);
    // The decoded images are the folder's PNGs, byte for byte.
    for cam in 0..2 {
        for e in rec.cameras[cam].entries.iter().step_by(7) {
            let png = folder
                .join("mav0")
                .join(format!("cam{cam}"))
                .join("data")
                .join(format!("{}.png", e.t_ns));
            let a = image::open(&png).expect("png").to_luma8();
            let b = e.source.read().expect("bag image").to_luma8();
            assert_eq!(a, b, "cam{cam} at {}", e.t_ns);
        }
    }
    // The IMU samples are the folder's rows.
    let folder_rec = read_euroc(&folder, &ReadOptions::default()).expect("folder");
    let rows: std::collections::HashMap<i64, _> = folder_rec
        .imu
        .as_ref()
        .expect("imu")
        .samples
        .iter()
        .map(|s| (s.t_ns, *s))
        .collect();
    for s in &rec.imu.as_ref().expect("imu").samples {
        assert_eq!(rows.get(&s.t_ns), Some(s), "IMU sample at {}", s.t_ns);
    }

    // Processed with the folder's calibration, the bag and a folder cut to the same frames
    // and samples give one trajectory.
    let dir = tempfile::tempdir().expect("tempdir");
    let cut = dir.path().join("cut");
    euroc_cut(&folder, &cut, &stamps, &imu);
    let from_bag = dir.path().join("from_bag");
    let from_folder = dir.path().join("from_folder");
    let config = |input: &Path, out: &Path| JobConfig {
        calib: Some(folder.clone()),
        ..JobConfig::new(input, out)
    };
    let a = reefmap::job::run(&config(&bag_path, &from_bag), &Silent).expect("bag run");
    let b = reefmap::job::run(&config(&cut, &from_folder), &Silent).expect("folder run");
    assert_eq!((a.frames, b.frames), (20, 20));
    let d = max_difference(
        &from_bag.join("trajectory.tum"),
        &from_folder.join("trajectory.tum"),
    );
    eprintln!(
        "EuRoC slice: bag and folder {:.3} um apart at most",
        d * 1e6
    );
    assert!(d < 1e-3, "{d} m");
    // The bag's own ground truth scores the bag's run.
    assert!(a.ate.is_some());
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn rosbag2_test_bags_are_inspected_and_refused_cleanly() {
    let dir = data("mcap/rosbag2");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .expect("folder")
        .map(|e| e.expect("entry").path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 20);
    for f in &files {
        // The library reads every one (none holds an image).
        let bag = read_bag(f, &BagTopics::default(), Medium::Air)
            .unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        assert!(bag.recording.cameras.is_empty(), "{}", f.display());
        // `inspect` says so in one line, exit 2.
        let o = reefmap(&["inspect", f.to_str().expect("utf-8"), "--json"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{}: {err}", f.display());
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.contains("no images in the bag"), "{err}");
    }
    let topic = |bag: &reefmap::io::bag::Bag, name: &str| {
        bag.topics
            .iter()
            .find(|t| t.topic == name)
            .cloned()
            .unwrap_or_else(|| panic!("{name}"))
    };
    // The wrong-encoding bag: read, its topics marked.
    let wrong = read_bag(
        &dir.join("rosbag2_tests__resources__mcap__wrong_rmw_test__wrong_rmw_test_0.mcap"),
        &BagTopics::default(),
        Medium::Air,
    )
    .expect("wrong rmw");
    let t = topic(&wrong, "/test_topic");
    assert_eq!(t.message_encoding, "wrong_format");
    assert!(t.problem.as_deref().is_some_and(|p| p.contains("not CDR")));

    // A split bag: a rosbag2 folder of three files, with and without its metadata.yaml.
    let split = tempfile::tempdir().expect("tempdir");
    let names: Vec<String> = (0..3).map(|i| format!("multiple_files_{i}.mcap")).collect();
    for n in &names {
        std::os::unix::fs::symlink(
            dir.join(format!(
                "rosbag2_py__test__resources__mcap__reindex_test_bags__multiple_files__{n}"
            )),
            split.path().join(n),
        )
        .expect("link");
    }
    let count = || {
        let bag = read_bag(split.path(), &BagTopics::default(), Medium::Air).expect("split bag");
        assert_eq!(bag.files.len(), 3);
        topic(&bag, "/chatter").count
    };
    assert_eq!(count(), 1324 + 1324 + 529);
    std::fs::write(
        split.path().join("metadata.yaml"),
        format!(
            "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n  relative_file_paths:\n    - {}\n    - {}\n    - {}\n",
            names[0], names[1], names[2]
        ),
    )
    .expect("metadata");
    assert_eq!(count(), 1324 + 1324 + 529);
    // A metadata.yaml naming a file that is not there.
    std::fs::write(
        split.path().join("metadata.yaml"),
        "rosbag2_bagfile_information:\n  relative_file_paths:\n    - gone_0.mcap\n",
    )
    .expect("metadata");
    let e = read_bag(split.path(), &BagTopics::default(), Medium::Air).expect_err("missing file");
    assert!(e.to_string().contains("gone_0.mcap"), "{e}");
}
