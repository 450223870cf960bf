//! `reefmap enhance` and `process --enhance` run as a binary: outputs, scores, errors (hermetic
//! images written here), and the real EUVP pairs (`REEFMAP_DATA`; ignored without it).

mod common;
use common::{data, reefmap};

use std::path::Path;

use image::{GrayImage, Luma, Rgb, RgbImage};
use serde_json::Value;

/// A blue-green textured image and a "reference" with the cast removed.
fn write_pair(raw: &Path, reference: &Path, name: &str, w: u32, h: u32) {
    let texture = |x: u32, y: u32| ((x * 7 + y * 13) % 64 + (x / 5 + y / 3) % 40) as u8;
    let img = RgbImage::from_fn(w, h, |x, y| {
        let t = texture(x, y);
        Rgb([15 + t / 3, 70 + t, 90 + t])
    });
    let refimg = RgbImage::from_fn(w, h, |x, y| {
        let t = texture(x, y);
        Rgb([60 + t, 70 + t, 65 + t])
    });
    img.save(raw.join(format!("{name}.png"))).unwrap();
    refimg.save(reference.join(format!("{name}.jpg"))).unwrap();
}

fn run_json(args: &[&str]) -> Value {
    let o = reefmap(args);
    assert!(
        o.status.success(),
        "exit {:?}: {}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    let stdout = String::from_utf8(o.stdout).unwrap();
    assert_eq!(stdout.trim_end().lines().count(), 1, "{stdout}");
    serde_json::from_str(&stdout).expect("one JSON object")
}

/// Exit code 2 and one line on stderr that contains `needle`.
fn assert_bad_input(args: &[&str], needle: &str) {
    let o = reefmap(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "stderr: {stderr}");
    assert_eq!(stderr.trim_end().lines().count(), 1, "one line: {stderr}");
    assert!(stderr.contains(needle), "{needle:?} not in {stderr}");
}

#[test]
fn a_folder_is_enhanced_written_and_scored() {
    let dir = tempfile::tempdir().unwrap();
    let (raw, refs, out) = (
        dir.path().join("raw"),
        dir.path().join("ref"),
        dir.path().join("out"),
    );
    std::fs::create_dir_all(&raw).unwrap();
    std::fs::create_dir_all(&refs).unwrap();
    write_pair(&raw, &refs, "a", 64, 48);
    write_pair(&raw, &refs, "b", 40, 30);
    let v = run_json(&[
        "enhance",
        raw.to_str().unwrap(),
        "--method",
        "gray-world",
        "--out",
        out.to_str().unwrap(),
        "--reference",
        refs.to_str().unwrap(),
        "--repeat",
        "3",
        "--json",
    ]);
    assert_eq!(v["method"], "gray-world");
    assert_eq!(v["images"], 2);
    assert_eq!(v["repeat"], 3);
    for key in [
        "ms_per_image",
        "psnr",
        "ssim",
        "mean_gradient",
        "uciqe",
        "uiqm",
    ] {
        assert!(
            v[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {}",
            v[key]
        );
    }
    // The outputs: PNG, same size as the inputs, and what the library computes.
    for (name, w, h) in [("a", 64, 48), ("b", 40, 30)] {
        let written = image::open(out.join(format!("{name}.png"))).unwrap();
        assert_eq!((written.width(), written.height()), (w, h));
        let input = image::open(raw.join(format!("{name}.png"))).unwrap();
        let expected = reefmap::enhance::enhance(
            &input,
            reefmap::enhance::Method::GrayWorld,
            &reefmap::enhance::EnhanceParams::default(),
        )
        .unwrap();
        assert_eq!(written.to_rgb8(), expected.to_rgb8(), "{name}");
    }
    // The balance removes most of the cast: PSNR against the reference better than the raw's.
    let none = run_json(&[
        "enhance",
        raw.to_str().unwrap(),
        "--method",
        "none",
        "--out",
        dir.path().join("none").to_str().unwrap(),
        "--reference",
        refs.to_str().unwrap(),
        "--json",
    ]);
    assert!(
        v["psnr"].as_f64().unwrap() > none["psnr"].as_f64().unwrap() + 3.0,
        "{} against {}",
        v["psnr"],
        none["psnr"]
    );
    let per: Vec<&Value> = v["per_image"].as_array().unwrap().iter().collect();
    assert_eq!(per.len(), 2);
    let mean_psnr = per.iter().map(|p| p["psnr"].as_f64().unwrap()).sum::<f64>() / 2.0;
    assert!((mean_psnr - v["psnr"].as_f64().unwrap()).abs() < 1e-9);
}

#[test]
fn one_image_and_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let img = GrayImage::from_fn(50, 40, |x, y| Luma([((x * 5 + y * 3) % 200) as u8]));
    let path = dir.path().join("frame.png");
    img.save(&path).unwrap();
    let out = dir.path().join("one");
    let v = run_json(&[
        "enhance",
        path.to_str().unwrap(),
        "--method",
        "clahe",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(v["images"], 1);
    assert!(v.get("psnr").is_none(), "no reference, no PSNR: {v}");
    let written = image::open(out.join("frame.png")).unwrap();
    assert!(matches!(written, image::DynamicImage::ImageLuma8(_)));
    // A recording: every camera's images under their camera's folder.
    let dive = dir.path().join("dive");
    common::simulate(&dive, &["--seconds", "0.2", "--fps", "10"]);
    let out = dir.path().join("rec");
    let v = run_json(&[
        "enhance",
        dive.to_str().unwrap(),
        "--method",
        "median",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let cams: Vec<String> = (0..3).map(|i| format!("cam{i}")).collect();
    let mut n = 0;
    for cam in &cams {
        let src = dive.join("mav0").join(cam).join("data");
        for entry in std::fs::read_dir(&src).unwrap() {
            let name = entry.unwrap().file_name();
            assert!(out.join(cam).join(&name).exists(), "{cam}/{name:?}");
            n += 1;
        }
    }
    assert!(n >= 6);
    assert_eq!(v["images"], n);
}

/// Issue 14: a gray recording's frames are judged against their own camera's earlier ones,
/// scored against `sim.json`: the plume's frames are filtered, the clean ones pass untouched
/// (each camera's first frame, with nothing to compare with, is filtered).
#[test]
fn iamf_judges_a_gray_recordings_frames_against_their_camera() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    common::simulate(
        &dive,
        &["--seconds", "3", "--fps", "5", "--sediment", "1:1"],
    );
    let out = dir.path().join("out");
    let v = run_json(&[
        "enhance",
        dive.to_str().unwrap(),
        "--method",
        "iamf",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
    let sim: Value =
        serde_json::from_str(&std::fs::read_to_string(dive.join("sim.json")).unwrap()).unwrap();
    let s = &v["sediment"];
    let holding: u64 = (0..3)
        .map(|c| {
            sim["sediment_frames"][format!("cam{c}")]
                .as_array()
                .unwrap()
                .len() as u64
        })
        .sum();
    assert!(holding >= 6, "{sim}");
    assert_eq!(s["true_positive"], holding, "{s}");
    assert_eq!(s["false_positive"], 3, "only the first frames: {s}");
    let frames = sim["frames"].as_u64().unwrap() as usize;
    let params = reefmap::enhance::IamfParams::default();
    for (k, image) in v["per_image"].as_array().unwrap().iter().enumerate() {
        let (camera, index) = (format!("cam{}", k / frames), k % frames);
        let name = image["name"].as_str().unwrap();
        let input = image::open(dive.join("mav0").join(&camera).join("data").join(name)).unwrap();
        let written = image::open(out.join(&camera).join(name)).unwrap();
        let expected = if image["sediment"] == true {
            reefmap::enhance::improved_adaptive_median(&input, &params)
        } else {
            input.clone()
        };
        assert_eq!(written.as_bytes(), expected.as_bytes(), "{camera} {index}");
        assert_eq!(image["sediment_fraction"].is_null(), index == 0, "{image}");
    }
}

#[test]
fn bad_input_is_one_line_and_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let raw = dir.path().join("raw");
    std::fs::create_dir_all(&raw).unwrap();
    let good = GrayImage::from_pixel(20, 20, Luma([9]));
    good.save(raw.join("good.png")).unwrap();
    let out = dir.path().join("out");
    let (raw_s, out_s) = (raw.to_str().unwrap(), out.to_str().unwrap());
    // An unknown method.
    assert_bad_input(
        &["enhance", raw_s, "--method", "sharpen", "--out", out_s],
        "sharpen",
    );
    // A file that is not an image, among images.
    std::fs::write(raw.join("broken.png"), b"not a png").unwrap();
    assert_bad_input(
        &["enhance", raw_s, "--method", "clahe", "--out", out_s],
        "broken.png",
    );
    std::fs::remove_file(raw.join("broken.png")).unwrap();
    // A reference missing for an image.
    let refs = dir.path().join("refs");
    std::fs::create_dir_all(&refs).unwrap();
    assert_bad_input(
        &[
            "enhance",
            raw_s,
            "--method",
            "clahe",
            "--out",
            out_s,
            "--reference",
            refs.to_str().unwrap(),
        ],
        "good",
    );
    // A reference of another size.
    GrayImage::from_pixel(10, 10, Luma([9]))
        .save(refs.join("good.png"))
        .unwrap();
    assert_bad_input(
        &[
            "enhance",
            raw_s,
            "--method",
            "clahe",
            "--out",
            out_s,
            "--reference",
            refs.to_str().unwrap(),
        ],
        "differ in size",
    );
    // Nothing to enhance, no such input, zero repeats.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_bad_input(
        &[
            "enhance",
            empty.to_str().unwrap(),
            "--method",
            "clahe",
            "--out",
            out_s,
        ],
        "no images",
    );
    assert_bad_input(
        &[
            "enhance",
            "/no/such/thing.png",
            "--method",
            "clahe",
            "--out",
            out_s,
        ],
        "/no/such/thing.png",
    );
    assert_bad_input(
        &[
            "enhance", raw_s, "--method", "clahe", "--out", out_s, "--repeat", "0",
        ],
        "--repeat",
    );
    // process: an unknown method too.
    assert_bad_input(
        &["process", raw_s, "--out", out_s, "--enhance", "sharpen"],
        "sharpen",
    );
}

#[test]
fn process_enhance_times_the_stage() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    common::simulate(&dive, &["--seconds", "1"]);
    let plain = common::process_json(&dive, &dir.path().join("plain"), &[]);
    assert_eq!(plain["enhance"], "none");
    assert_eq!(plain["stage_ms"]["enhance"], 0.0);
    let clahe = common::process_json(&dive, &dir.path().join("clahe"), &["--enhance", "clahe"]);
    assert_eq!(clahe["enhance"], "clahe");
    assert!(clahe["stage_ms"]["enhance"].as_f64().unwrap() > 0.0);
    assert_eq!(clahe["frames"], plain["frames"]);
    // The images changed, so the odometry saw other images: the trajectory is not the same
    // file (and both tracked every frame of this clear second).
    let a = std::fs::read(dir.path().join("plain/trajectory.tum")).unwrap();
    let b = std::fs::read(dir.path().join("clahe/trajectory.tum")).unwrap();
    assert_ne!(a, b);
    assert_eq!(clahe["tracking_lost_frames"], 0);
}

/// The EUVP pairs: the best method scores at least what OpenCV's CLAHE on L of Lab (clip 2,
/// 8x8) and a gray-world balance score on the same images (measured with OpenCV 5.1.0 and
/// scikit-image 0.26.0: CLAHE 15.52 dB / 0.6293, gray world 17.38 dB / 0.6737), and our CLAHE
/// and gray world come within 0.1 dB / 0.005 of those (JPEG decoders differ by a level here
/// and there).
#[test]
#[ignore = "needs REEFMAP_DATA (run with --include-ignored)"]
fn euvp_scores_match_opencv_and_the_best_beats_them() {
    let raw = data("underwater/euvp_pairs/raw");
    let refs = data("underwater/euvp_pairs/reference");
    let dir = tempfile::tempdir().unwrap();
    let score = |m: &str| {
        let v = run_json(&[
            "enhance",
            raw.to_str().unwrap(),
            "--method",
            m,
            "--out",
            dir.path().join(m).to_str().unwrap(),
            "--reference",
            refs.to_str().unwrap(),
            "--json",
        ]);
        assert_eq!(v["images"], 23);
        (v["psnr"].as_f64().unwrap(), v["ssim"].as_f64().unwrap())
    };
    let clahe = score("clahe");
    let gray_world = score("gray-world");
    assert!(
        (clahe.0 - 15.52).abs() < 0.1 && (clahe.1 - 0.6293).abs() < 0.005,
        "{clahe:?}"
    );
    assert!(
        (gray_world.0 - 17.38).abs() < 0.1 && (gray_world.1 - 0.6737).abs() < 0.005,
        "{gray_world:?}"
    );
    let best = score("white-patch");
    assert!(best.0 >= 17.38 && best.1 >= 0.6737, "{best:?}");
}
