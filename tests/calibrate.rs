//! `reefmap calibrate` end to end: OpenCV's real stereo set against OpenCV 5.1's own results,
//! rendered underwater boards of the L-shaped rig against the calibration that made them, and
//! bad inputs refused in one line.

mod common;
use common::{data, reefmap, simulate};

use std::path::{Path, PathBuf};

use reefmap::rig::Calibration;

/// `reefmap calibrate ARGS --json`, asserting it succeeds: its report.
fn calibrate_json(args: &[&str]) -> serde_json::Value {
    let mut all = vec!["calibrate"];
    all.extend_from_slice(args);
    all.push("--json");
    let o = reefmap(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("one JSON object on stdout")
}

/// Run `reefmap ARGS`, expecting exit 2 and one line on stderr: that line.
fn refused(args: &[&str]) -> String {
    let o = reefmap(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    err
}

fn images(dir: &Path, prefix: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                n.starts_with(prefix) && (n.ends_with(".jpg") || n.ends_with(".png"))
            })
        })
        .map(|p| p.to_str().unwrap().to_string())
        .collect();
    v.sort();
    v
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

#[test]
#[ignore = "needs REEFMAP_DATA (../shared/data)"]
fn opencvs_stereo_set_calibrates_as_opencv_does() {
    let dir = data("chessboard_opencv");
    let (left, right) = (images(&dir, "left"), images(&dir, "right"));
    assert_eq!((left.len(), right.len()), (13, 13));
    let reference: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("opencv_calib_reference.json")).unwrap(),
    )
    .unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("left.yaml");
    let mut args: Vec<&str> = left.iter().map(String::as_str).collect();
    args.extend([
        "--board", "9x6", "--square", "0.025", "--k3", "--medium", "air",
    ]);
    args.extend(["--out", out.to_str().unwrap()]);
    let mono = calibrate_json(&args);
    eprintln!("left: {mono}");
    let cam = &mono["cameras"][0];
    let k = &reference["left_mono_default"]["K"];
    let (fx, fy) = (k[0][0].as_f64().unwrap(), k[1][1].as_f64().unwrap());
    assert!(
        relative(cam["fx"].as_f64().unwrap(), fx) < 0.005,
        "fx {} vs {fx}",
        cam["fx"]
    );
    assert!(
        relative(cam["fy"].as_f64().unwrap(), fy) < 0.005,
        "fy {} vs {fy}",
        cam["fy"]
    );
    let opencv_rms = reference["left_mono_default"]["rms"].as_f64().unwrap();
    assert!(
        mono["rms_px"].as_f64().unwrap() <= 1.1 * opencv_rms,
        "{}",
        mono["rms_px"]
    );
    assert_eq!(mono["found"][0], 13);
    // The file reads back as a reefmap calibration of one camera, in air.
    let calib = Calibration::from_yaml_file(&out).unwrap();
    assert_eq!(calib.cameras.len(), 1);
    assert_eq!(calib.medium, reefmap::rig::Medium::Air);

    // The pair: the baseline within 0.5 % of OpenCV's.
    let out = tmp.path().join("pair.yaml");
    let mut args: Vec<&str> = left.iter().map(String::as_str).collect();
    args.push("--right");
    args.extend(right.iter().map(String::as_str));
    args.extend([
        "--board", "9x6", "--square", "0.025", "--k3", "--medium", "air",
    ]);
    args.extend(["--out", out.to_str().unwrap()]);
    let pair = calibrate_json(&args);
    eprintln!("pair: {pair}");
    let baseline = reference["stereo_calib_sample_flags"]["baseline_m"]
        .as_f64()
        .unwrap();
    let got = pair["baseline_m"].as_f64().unwrap();
    assert!(
        relative(got, baseline) < 0.005,
        "baseline {got} vs {baseline}"
    );
    assert_eq!(pair["pairs"][0]["orientation"], "horizontal");
    // OpenCV's convention: t is cam0's origin in cam1, about -baseline along x.
    assert!(pair["t"][0].as_f64().unwrap() < -0.08);
}

/// The L-shaped rig's board views in turbid water (lamp falloff, blur, noise, boards cut by
/// the border), calibrated: every camera's intrinsics and both baselines against the truth.
#[test]
fn rendered_underwater_boards_give_the_rigs_calibration() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    simulate(
        &sim,
        &["--board-views", "16", "--water", "turbid", "--seed", "3"],
    );
    let board = sim.join("board");
    let cams: Vec<Vec<String>> = (0..3)
        .map(|k| images(&board.join(format!("cam{k}")), ""))
        .collect();
    assert!(cams.iter().all(|c| c.len() == 16));
    let out = tmp.path().join("calib.yaml");
    let mut args: Vec<&str> = cams[0].iter().map(String::as_str).collect();
    args.push("--right");
    args.extend(cams[1].iter().map(String::as_str));
    args.push("--below");
    args.extend(cams[2].iter().map(String::as_str));
    args.extend([
        "--board",
        "9x6",
        "--square",
        "0.05",
        "--k3",
        "--out",
        out.to_str().unwrap(),
    ]);
    let r = calibrate_json(&args);
    eprintln!("{r}");
    let truth = Calibration::from_yaml_file(&board.join("truth.yaml")).unwrap();
    let got = Calibration::from_yaml_file(&out).unwrap();
    assert_eq!(got.medium, reefmap::rig::Medium::Water);
    for (k, (t, g)) in truth.cameras.iter().zip(&got.cameras).enumerate() {
        let (t, g) = (&t.camera, &g.camera);
        assert!(
            relative(g.fx, t.fx) < 0.002,
            "cam{k} fx {} vs {}",
            g.fx,
            t.fx
        );
        assert!(
            relative(g.fy, t.fy) < 0.002,
            "cam{k} fy {} vs {}",
            g.fy,
            t.fy
        );
        assert!(
            (g.cx - t.cx).abs() < 1.5 && (g.cy - t.cy).abs() < 1.5,
            "cam{k} centre"
        );
    }
    let (tp, gp) = (truth.pairs_with_reference(), got.pairs_with_reference());
    for (t, g) in tp.iter().zip(&gp) {
        assert_eq!(t.orientation, g.orientation);
        assert!(
            relative(g.baseline_m, t.baseline_m) < 0.005,
            "cam{} baseline {} vs {}",
            g.other,
            g.baseline_m,
            t.baseline_m
        );
    }
    // Every camera found the board in most views, some of them cut by the border.
    for k in 0..3 {
        assert!(r["found"][k].as_u64().unwrap() >= 12, "{}", r["found"]);
    }
    let partial = r["images"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|i| i["corners"].as_u64().unwrap() > 0 && i["complete"] == false)
        .count();
    eprintln!("partial boards used or reported: {partial}");
}

#[test]
fn bad_inputs_are_one_line() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = tmp.path().join("sim");
    simulate(&sim, &["--board-views", "4", "--rig", "euroc"]);
    let cam0 = images(&sim.join("board/cam0"), "");
    let cam1 = images(&sim.join("board/cam1"), "");
    let out = tmp.path().join("c.yaml");
    let out_s = out.to_str().unwrap();
    // No board anywhere: a gray image.
    let gray: PathBuf = tmp.path().join("gray.png");
    image::GrayImage::from_pixel(64, 48, image::Luma([128]))
        .save(&gray)
        .unwrap();
    let line = refused(&[
        "calibrate",
        gray.to_str().unwrap(),
        "--board",
        "9x6",
        "--square",
        "0.05",
        "--out",
        out_s,
    ]);
    assert!(line.contains("no 9x6 chessboard"), "{line}");
    // A board size that does not fit the board.
    let mut args = vec!["calibrate"];
    args.extend(cam0.iter().map(String::as_str));
    args.extend(["--board", "12x9", "--square", "0.05", "--out", out_s]);
    let line = refused(&args);
    assert!(line.contains("12x9"), "{line}");
    // Mismatched left / right counts.
    let mut args = vec!["calibrate"];
    args.extend(cam0.iter().map(String::as_str));
    args.push("--right");
    args.extend(cam1[..3].iter().map(String::as_str));
    args.extend(["--board", "9x6", "--square", "0.05", "--out", out_s]);
    let line = refused(&args);
    assert!(
        line.contains("--right") && line.contains("3 images"),
        "{line}"
    );
    // A missing image, a bad board size.
    let line = refused(&[
        "calibrate",
        "/nonexistent/view.png",
        "--board",
        "9x6",
        "--square",
        "0.05",
        "--out",
        out_s,
    ]);
    assert!(line.contains("/nonexistent/view.png"), "{line}");
    let line = refused(&[
        "calibrate",
        &cam0[0],
        "--board",
        "9by6",
        "--square",
        "0.05",
        "--out",
        out_s,
    ]);
    assert!(line.contains("9by6"), "{line}");
    assert!(!out.exists(), "nothing written on a refusal");
}
