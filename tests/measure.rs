//! Issue 6, the paper's check: two survey markers a known distance apart in a simulated scene,
//! reconstructed by `reefmap process` and measured with `reefmap measure` from rough picks.

mod common;
use common::{reefmap, simulate};

use nalgebra::Vector3;
use reefmap::eval::ate_se3;
use reefmap::io::tum::read_tum;
use serde_json::Value;

/// A pick `dx` along the truth's x from a marker's centre (truth frame), in the map's frame:
/// the run's world is its own (level, heading and origin at the start), related to the truth's
/// by the trajectory's SE(3) alignment `to_truth`.
fn pick(centre: &Value, dx: f64, to_truth: &reefmap::eval::align::Similarity) -> String {
    let c = Vector3::from_fn(|i, _| centre[i].as_f64().unwrap()) + Vector3::new(dx, 0.0, 0.0);
    let p = to_truth.rotation.transpose() * (c - to_truth.translation_m);
    format!("{},{},{}", p.x, p.y, p.z)
}

/// A measured end's `x`, `y`, `z` (the map's frame).
fn xyz(e: &Value) -> Vector3<f64> {
    Vector3::from_fn(|i, _| e[["x", "y", "z"][i]].as_f64().unwrap())
}

/// A measured end in the truth's frame.
fn end_in_truth(e: &Value, to_truth: &reefmap::eval::align::Similarity) -> Vector3<f64> {
    to_truth.apply(&xyz(e))
}

fn assert_bad_input(args: &[&str], names: &str) {
    let o = reefmap(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    assert!(err.contains(names), "{args:?}: {err}");
}

#[test]
fn issue6_markers_a_known_distance_apart_are_measured_to_a_centimetre() {
    let dir = tempfile::tempdir().unwrap();
    let (dive, out) = (dir.path().join("dive"), dir.path().join("out"));
    simulate(
        &dive,
        &[
            "--seconds",
            "3",
            "--fps",
            "15",
            "--seed",
            "4",
            "--markers",
            "0.635",
        ],
    );
    let sim: Value =
        serde_json::from_slice(&std::fs::read(dive.join("sim.json")).unwrap()).unwrap();
    let markers = sim["markers"].as_array().unwrap();
    assert_eq!(markers.len(), 2);
    let m: Vec<[f64; 3]> = markers
        .iter()
        .map(|c| std::array::from_fn(|i| c[i].as_f64().unwrap()))
        .collect();
    let horizontal = (m[0][0] - m[1][0]).hypot(m[0][1] - m[1][1]);
    assert!((horizontal - 0.635).abs() < 1e-9, "{horizontal}");
    let truth = sim["marker_distance_m"].as_f64().unwrap();
    let dz = m[0][2] - m[1][2];
    assert!((truth - (horizontal * horizontal + dz * dz).sqrt()).abs() < 1e-12);

    let o = reefmap(&[
        "process",
        dive.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cloud = out.join("cloud.ply");
    let to_truth = ate_se3(
        &read_tum(&dive.join("groundtruth.tum")).unwrap(),
        &read_tum(&out.join("trajectory.tum")).unwrap(),
    )
    .expect("aligned")
    .truth_from_estimate;
    let (a, b) = (
        pick(&markers[0], 0.02, &to_truth),
        pick(&markers[1], 0.02, &to_truth),
    );
    let measure = |snap: &str| -> Value {
        let o = reefmap(&[
            "measure",
            cloud.to_str().unwrap(),
            "--a",
            &a,
            "--b",
            &b,
            "--snap",
            snap,
            "--json",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let v = measure("marker");
    let measured = v["distance_m"].as_f64().unwrap();
    let error_mm = (measured - truth) * 1e3;
    eprintln!("true {truth:.4} m, measured {measured:.4} m, error {error_mm:.1} mm: {v}");
    assert_eq!(v["snap"], "marker");
    // Measured on this dive: 2.9 mm short; a centimetre bounds it. (3.3 mm when the run
    // started at the truth's first pose.)
    assert!(error_mm.abs() < 10.0, "error {error_mm} mm");
    for (end, truth) in [("a", m[0]), ("b", m[1])] {
        let e = &v[end];
        // Through the trajectory's alignment, which the markers, 1.2-1.7 m from the camera
        // path it is fitted to, feel as 1 cm per half degree: 13.6 and 9.6 mm measured. (Before,
        // the run shared the truth's frame and the centres were 4.3 and 2.2 mm off.)
        let off = (end_in_truth(e, &to_truth) - Vector3::from(truth)).norm();
        eprintln!("marker {end}: centre {:.1} mm from the truth", off * 1e3);
        assert!(off < 0.02, "{end}: centre {} mm from the truth", off * 1e3);
        assert!(e["points"].as_u64().unwrap() >= 10, "{e}");
        let moved = e["offset_m"].as_f64().unwrap();
        assert!((0.01..0.03).contains(&moved), "{end} moved {moved} m");
    }
    // Nearest-point snapping keeps the picks' 2 cm error: each end is the cloud's point next
    // to the pick, about 2 cm from the centre the marker snap found (both in the map's frame).
    // The picks, placed through the alignment, lie up to a centimetre off the surface. Both picks are off the same way, so the distance
    // itself comes out close.
    let n = measure("nearest");
    assert_eq!(n["snap"], "nearest");
    let nearest_error_mm = (n["distance_m"].as_f64().unwrap() - truth) * 1e3;
    for end in ["a", "b"] {
        let e = &n[end];
        assert_eq!(e["points"], 1, "{e}");
        let off = (xyz(e) - xyz(&v[end])).norm();
        let moved = e["offset_m"].as_f64().unwrap();
        eprintln!(
            "nearest {end}: {:.1} mm from the marker's centre, moved {:.1} mm",
            off * 1e3,
            moved * 1e3
        );
        assert!((0.015..0.025).contains(&off), "{end}: {} mm off", off * 1e3);
        assert!(moved < 0.015, "{end} moved {} mm", moved * 1e3);
    }
    eprintln!("nearest: error {nearest_error_mm:.1} mm");
    assert!(nearest_error_mm.abs() < 10.0, "error {nearest_error_mm} mm");

    // Bad input: a pick that does not parse, a pick far from the cloud or off any marker, a
    // missing or broken file.
    let c = cloud.to_str().unwrap();
    assert_bad_input(&["measure", c, "--a", "1,2", "--b", &b], "X,Y,Z");
    assert_bad_input(&["measure", c, "--a", "1,x,2", "--b", &b], "\"x\"");
    assert_bad_input(&["measure", c, "--a", "50,50,50", "--b", &b], "--a");
    let ground = pick(&markers[1], 0.25, &to_truth);
    assert_bad_input(&["measure", c, "--a", &a, "--b", &ground], "--b");
    assert_bad_input(
        &["measure", c, "--a", &a, "--b", &b, "--radius", "0"],
        "--radius",
    );
    let missing = dir.path().join("missing.ply");
    assert_bad_input(
        &["measure", missing.to_str().unwrap(), "--a", &a, "--b", &b],
        "missing.ply",
    );
    let broken = dir.path().join("broken.ply");
    std::fs::write(&broken, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
    assert_bad_input(
        &["measure", broken.to_str().unwrap(), "--a", &a, "--b", &b],
        "broken.ply",
    );
}

#[test]
fn marker_distances_out_of_view_are_bad_arguments() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("dive");
    for d in ["0.05", "5", "nan", "-1"] {
        assert_bad_input(
            &[
                "simulate",
                "--out",
                out.to_str().unwrap(),
                "--seconds",
                "0.2",
                "--markers",
                d,
            ],
            "markers",
        );
    }
    assert!(!out.join("sim.json").exists());
}
