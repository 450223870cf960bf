//! `reefmap demo` in a shortened form: the default dive simulated, processed and scored.

mod common;
use common::reefmap;

#[test]
fn demo_runs_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let o = reefmap(&["demo", "--out", out.to_str().unwrap(), "--seconds", "1"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("ATE RMSE") && table.contains("frames"),
        "{table}"
    );
    for file in [
        "summary.json",
        "trajectory.tum",
        "trajectory_cam0.tum",
        "dive/groundtruth.tum",
        "dive/truth/seabed.ply",
    ] {
        assert!(out.join(file).exists(), "no {file}");
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["frames"], 30);
    assert!(
        summary["ate_percent_of_path"].as_f64().unwrap() < 3.0,
        "{summary}"
    );
}
