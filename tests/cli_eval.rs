//! `reefmap eval` as a binary: `--json` keys, Sim(3) recovery, timestamp association, the three
//! file formats, bad input, and (with `REEFMAP_DATA`) every pair of evo 1.38.1's reference
//! figures in `trajectories/evo_reference.json`.

mod common;
use common::{data, reefmap};

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use serde_json::Value;

/// A smooth test trajectory: `(t_s, rotation, position)` at 30 Hz.
fn trajectory(n: usize) -> Vec<(f64, Rotation3<f64>, Vector3<f64>)> {
    (0..n)
        .map(|i| {
            let f = i as f64;
            let t = 100.0 + f / 30.0;
            let r = Rotation3::from_euler_angles(0.3 * (0.05 * f).sin(), 0.02 * f, -0.01 * f);
            let p = Vector3::new(
                2.0 * (0.03 * f).cos(),
                1.5 * (0.05 * f).sin(),
                0.2 * (0.07 * f).sin() + 0.01 * f,
            );
            (t, r, p)
        })
        .collect()
}

/// TUM text with round-trip exact numbers.
fn tum_text(poses: &[(f64, Rotation3<f64>, Vector3<f64>)]) -> String {
    let mut s = String::from("# t x y z qx qy qz qw\n");
    for (t, r, p) in poses {
        let q = UnitQuaternion::from_rotation_matrix(r);
        writeln!(
            s,
            "{t} {} {} {} {} {} {} {}",
            p.x, p.y, p.z, q.i, q.j, q.k, q.w
        )
        .unwrap();
    }
    s
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn eval_json(args: &[&str]) -> Value {
    let mut all = vec!["eval"];
    all.extend_from_slice(args);
    all.push("--json");
    let o = reefmap(&all);
    assert!(
        o.status.success(),
        "{all:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn sim3_of_a_known_similarity_gives_zero_error_and_the_scale() {
    let dir = tempfile::tempdir().unwrap();
    let est = trajectory(120);
    // gt_i = S est_i with S = (scale 2.5, R, t): positions s R p + t, rotations R R_i.
    let (scale, r, t) = (
        2.5,
        Rotation3::from_euler_angles(0.4, -0.7, 2.0),
        Vector3::new(3.0, -1.0, 0.5),
    );
    let gt: Vec<_> = est
        .iter()
        .map(|(ts, ri, pi)| (*ts, r * ri, scale * (r * pi) + t))
        .collect();
    let gt_path = write(dir.path(), "gt.tum", &tum_text(&gt));
    let est_path = write(dir.path(), "est.tum", &tum_text(&est));
    let v = eval_json(&[s(&gt_path), s(&est_path), "--align", "sim3"]);
    for key in ["matched", "align", "scale", "ate", "rpe"] {
        assert!(v.get(key).is_some(), "missing {key}: {v}");
    }
    for key in ["rmse", "mean", "median", "std", "min", "max", "sse"] {
        assert!(v["ate"][key].is_f64(), "ate.{key}: {v}");
        assert!(v["rpe"][key].is_f64(), "rpe.{key}: {v}");
        assert!(v["rpe"]["rot_deg"][key].is_f64(), "rpe.rot_deg.{key}: {v}");
    }
    assert_eq!(v["matched"], 120);
    assert_eq!(v["align"], "sim3");
    assert!((v["scale"].as_f64().unwrap() - scale).abs() < 1e-12, "{v}");
    assert!(v["ate"]["rmse"].as_f64().unwrap() < 1e-11, "{v}");
    assert!(v["ate"]["max"].as_f64().unwrap() < 1e-11, "{v}");
    assert!(v["rpe"]["rmse"].as_f64().unwrap() < 1e-11, "{v}");
    assert!(v["rpe"]["rot_deg"]["max"].as_f64().unwrap() < 1e-6, "{v}");
    // SE(3) cannot absorb the scale; no alignment leaves the whole offset.
    let se3 = eval_json(&[s(&gt_path), s(&est_path), "--align", "se3"]);
    assert_eq!(se3["scale"], 1.0);
    assert!(se3["ate"]["rmse"].as_f64().unwrap() > 0.1, "{se3}");
    let none = eval_json(&[s(&gt_path), s(&est_path), "--align", "none"]);
    assert!(
        none["ate"]["rmse"].as_f64().unwrap() > se3["ate"]["rmse"].as_f64().unwrap(),
        "{none}"
    );
}

#[test]
fn association_with_a_time_offset() {
    let dir = tempfile::tempdir().unwrap();
    let gt = trajectory(90);
    // Every third pose, 4 ms late: each finds its gt pose within the default 10 ms.
    let est: Vec<_> = gt
        .iter()
        .step_by(3)
        .map(|(t, r, p)| (t + 0.004, *r, *p))
        .collect();
    let gt_path = write(dir.path(), "gt.tum", &tum_text(&gt));
    let est_path = write(dir.path(), "est.tum", &tum_text(&est));
    let v = eval_json(&[s(&gt_path), s(&est_path)]);
    assert_eq!(v["matched"], 30);
    assert!(v["ate"]["rmse"].as_f64().unwrap() < 1e-12, "{v}");
    assert_eq!(v["rpe"]["pairs"], 29);
    // The ground truth as an EuRoC csv (ns, p, q as w x y z, extra columns) gives the same.
    let mut csv = String::from("#timestamp, p_x, p_y, p_z, q_w, q_x, q_y, q_z, v_x\n");
    for (t, r, p) in &gt {
        let q = UnitQuaternion::from_rotation_matrix(r);
        let t_ns = (t * 1e9).round() as i64;
        writeln!(
            csv,
            "{t_ns},{},{},{},{},{},{},{},0.5",
            p.x, p.y, p.z, q.w, q.i, q.j, q.k
        )
        .unwrap();
    }
    let csv_path = write(dir.path(), "data.csv", &csv);
    let w = eval_json(&[s(&csv_path), s(&est_path)]);
    assert_eq!(w["gt"]["format"], "euroc");
    assert_eq!(w["matched"], 30);
    assert!(w["ate"]["rmse"].as_f64().unwrap() < 1e-9, "{w}");
    // 6 ms late with --max-diff 0.005: nothing pairs, which is bad input.
    let late: Vec<_> = est.iter().map(|(t, r, p)| (t + 0.002, *r, *p)).collect();
    let late_path = write(dir.path(), "late.tum", &tum_text(&late));
    let o = reefmap(&["eval", s(&gt_path), s(&late_path), "--max-diff", "0.005"]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("late.tum") && err.contains("no pose pair"),
        "{err}"
    );
    let v = eval_json(&[s(&gt_path), s(&late_path), "--max-diff", "0.007"]);
    assert_eq!(v["matched"], 30);
}

#[test]
fn kitti_files_pair_by_index_and_the_table_prints() {
    let dir = tempfile::tempdir().unwrap();
    let poses = trajectory(40);
    let kitti = |shift: f64| -> String {
        let mut s = String::new();
        for (_, r, p) in &poses {
            let m = r.matrix();
            writeln!(
                s,
                "{} {} {} {} {} {} {} {} {} {} {} {}",
                m[(0, 0)],
                m[(0, 1)],
                m[(0, 2)],
                p.x + shift,
                m[(1, 0)],
                m[(1, 1)],
                m[(1, 2)],
                p.y,
                m[(2, 0)],
                m[(2, 1)],
                m[(2, 2)],
                p.z
            )
            .unwrap();
        }
        s
    };
    let gt = write(dir.path(), "gt.txt", &kitti(0.0));
    let est = write(dir.path(), "est.txt", &kitti(1.0));
    let v = eval_json(&[s(&gt), s(&est), "--align", "none"]);
    assert_eq!(v["gt"]["format"], "kitti");
    assert_eq!(v["matched"], 40);
    assert!(
        (v["ate"]["mean"].as_f64().unwrap() - 1.0).abs() < 1e-12,
        "{v}"
    );
    assert!(v["rpe"]["rmse"].as_f64().unwrap() < 1e-12, "{v}");
    let v = eval_json(&[s(&gt), s(&est), "--delta", "10"]);
    assert_eq!(v["rpe"]["pairs"], 3);
    assert!(v["ate"]["rmse"].as_f64().unwrap() < 1e-12, "{v}");
    // Without --json: a short table.
    let o = reefmap(&["eval", s(&gt), s(&est)]);
    assert!(o.status.success());
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("ATE (m)") && out.contains("RPE/1 (deg)"),
        "{out}"
    );
    // Index association needs equal lengths.
    let short: String = kitti(0.0)
        .lines()
        .take(30)
        .map(|l| format!("{l}\n"))
        .collect();
    let short = write(dir.path(), "short.txt", &short);
    let o = reefmap(&["eval", s(&gt), s(&short)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("equal lengths"));
}

#[test]
fn bad_input_exits_2_with_one_line_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = write(dir.path(), "good.tum", &tum_text(&trajectory(10)));
    let bad = write(
        dir.path(),
        "bad.tum",
        "# header\n1.0 0 0 0 0 0 0 1\n1.1 0 0 zero 0 0 0 1\n",
    );
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["eval", s(&good), s(&bad)], "bad.tum: line 3"),
        (vec!["eval", s(&bad), s(&good)], "bad.tum: line 3"),
        (vec!["eval", s(&good), "/nonexistent/est.tum"], "est.tum"),
        (
            vec!["eval", s(&good), s(&good), "--max-diff", "-1"],
            "--max-diff",
        ),
        (vec!["eval", s(&good), s(&good), "--delta", "0"], "--delta"),
        (
            vec!["eval", s(&good), s(&good), "--align", "affine"],
            "affine",
        ),
    ];
    for (args, needle) in cases {
        let o = reefmap(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(o.stdout.is_empty(), "{args:?}");
    }
}

/// Reference entries whose estimate is not in the shared data folder (evo's test data holds
/// it, the copy here does not): their figures cannot be reproduced until the file is added.
const NOT_IN_SHARED_DATA: &[&str] = &["KITTI_00_SPTAM.txt"];

/// The files behind a reference key `<estimate>_vs_<ground truth>_<alignment>`.
fn reference_files(key: &str) -> (&'static str, &'static str) {
    let est = key.split("_vs_").next().unwrap_or(key);
    match est {
        "fr2_desk_ORB" => ("fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt"),
        "fr2_desk_ORB_kf_mono" => ("fr2_desk_groundtruth.txt", "fr2_desk_ORB_kf_mono.txt"),
        "fr1_xyz_rgbdslam" => (
            "freiburg1_xyz-groundtruth.txt",
            "freiburg1_xyz-rgbdslam.txt",
        ),
        "V102" => ("V102_groundtruth.csv", "V102.txt"),
        "KITTI00_ORB" => ("KITTI_00_gt.txt", "KITTI_00_ORB.txt"),
        "KITTI00_SPTAM" => ("KITTI_00_gt.txt", "KITTI_00_SPTAM.txt"),
        other => {
            panic!("evo_reference.json has an entry {key:?} ({other}) this test does not know")
        }
    }
}

fn assert_close(what: &str, got: &Value, want: &Value) {
    let (g, w) = (got.as_f64().unwrap(), want.as_f64().unwrap());
    assert!(
        (g - w).abs() <= 1e-6 * w.abs(),
        "{what}: reefmap {g:e}, evo {w:e} (relative {:e})",
        (g - w).abs() / w.abs()
    );
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn matches_evo_on_every_reference_pair() {
    let reference_path = data("trajectories/evo_reference.json");
    let reference: Value =
        serde_json::from_str(&std::fs::read_to_string(&reference_path).unwrap()).unwrap();
    let mut checked = Vec::new();
    let mut missing = Vec::new();
    for (key, want) in reference.as_object().unwrap() {
        if !want.is_object() {
            continue; // "evo_version"
        }
        let (gt_name, est_name) = reference_files(key);
        let align = match (want["align"].as_bool(), want["correct_scale"].as_bool()) {
            (Some(false), _) => "none",
            (Some(true), Some(true)) => "sim3",
            (Some(true), _) => "se3",
            _ => panic!("{key}: no \"align\" flag"),
        };
        let gt = data(&format!("trajectories/{gt_name}"));
        let est_path = gt.with_file_name(est_name);
        if !est_path.exists() && NOT_IN_SHARED_DATA.contains(&est_name) {
            missing.push(key.clone());
            continue;
        }
        let est = data(&format!("trajectories/{est_name}"));
        let max_diff = want["max_diff"].as_f64().unwrap().to_string();
        let got = eval_json(&[
            s(&gt),
            s(&est),
            "--align",
            align,
            "--max-diff",
            &max_diff,
            "--delta",
            "1",
        ]);
        assert_eq!(got["matched"], want["n_pairs"], "{key}: matched pairs");
        assert_eq!(got["align"], align, "{key}");
        for stat in ["rmse", "mean", "median", "std", "min", "max", "sse"] {
            assert_close(&format!("{key} ATE {stat}"), &got["ate"][stat], &want[stat]);
            assert_close(
                &format!("{key} RPE {stat}"),
                &got["rpe"][stat],
                &want["rpe_trans_delta1frame"][stat],
            );
        }
        if align != "sim3" {
            assert_eq!(got["scale"], 1.0, "{key}");
        }
        checked.push(key.clone());
    }
    eprintln!(
        "matched evo on {} entries: {checked:?}; not reproducible here (estimate file absent): {missing:?}",
        checked.len()
    );
    assert!(checked.len() >= 7, "only {checked:?}");
    // Only the known-absent estimates may be left out; any other missing file has failed above.
    assert!(missing.len() <= NOT_IN_SHARED_DATA.len(), "{missing:?}");
}
