//! `reefmap demo`: the default dive (seed 1, 20 s at 30 fps, the AQUASENSOR V1 trinocular rig
//! and its IMU) simulated, processed without its answers and scored, end to end; and the table
//! of a shortened run.

mod common;
use common::reefmap;

/// `reefmap demo --out DIR ARGS...`, asserting it succeeds: its stdout and `summary.json`.
fn demo(out: &std::path::Path, args: &[&str]) -> (String, serde_json::Value) {
    let mut all = vec!["demo", "--out", out.to_str().unwrap()];
    all.extend_from_slice(args);
    let o = reefmap(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    (String::from_utf8_lossy(&o.stdout).into_owned(), summary)
}

#[test]
fn demo_prints_its_table_and_writes_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let (table, summary) = demo(&out, &["--seconds", "1"]);
    assert!(
        table.contains("ATE RMSE") && table.contains("frames"),
        "{table}"
    );
    for file in [
        "summary.json",
        "trajectory.tum",
        "trajectory_cam0.tum",
        "cloud.ply",
        "mesh.ply",
        "map.octree",
        "dive/groundtruth.tum",
        "dive/truth/seabed.ply",
    ] {
        assert!(out.join(file).exists(), "no {file}");
    }
    assert_eq!(summary["frames"], 30);
    assert_eq!(summary["tracking_lost_frames"], 0);
}

/// The headline dive: the figures README and the issues quote, held near what they are.
#[test]
fn the_default_dive_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let (_, v) = demo(&out, &["--json"]);
    eprintln!("{v}");
    assert_eq!(v["frames"], 600);
    assert_eq!(v["tracking_lost_frames"], 0);
    assert_eq!(v["inertial"], "gyro_accel");
    let ate = v["ate_percent_of_path"].as_f64().unwrap();
    let cloud_mm = v["surface_error_mean_m"].as_f64().unwrap() * 1e3;
    let mesh_mm = v["mesh_surface_error_mean_m"].as_f64().unwrap() * 1e3;
    eprintln!("ATE {ate:.4} % of path, cloud {cloud_mm:.2} mm, mesh {mesh_mm:.2} mm");
    // Measured: ATE 0.0186 % of path, cloud 5.91 mm, mesh 5.46 mm with the window's gravity
    // priors (0.033 %, 6.01 and 5.66 mm before them; 0.125 %, 6.11 and 5.30 mm before the local
    // window and the KLT's brightness gain). The run is deterministic, but a change anywhere
    // moves these (seeds 2, 4, 5: 0.061, 0.031, 0.044 %): the bounds sit above by a third for
    // the ATE, a tenth for the surfaces.
    assert!(ate < 0.025, "ATE {ate} % of path");
    assert!(
        cloud_mm < 6.5,
        "cloud {cloud_mm} mm from the true surface on average"
    );
    assert!(
        mesh_mm < 6.0,
        "mesh {mesh_mm} mm from the true surface on average"
    );
    assert!(v["points"].as_u64().unwrap() > 150_000, "{}", v["points"]);
    assert!(
        v["mesh_triangles"].as_u64().unwrap() > 50_000,
        "{}",
        v["mesh_triangles"]
    );
}
