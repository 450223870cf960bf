//! Issue 6, the paper's check: two survey markers a known distance apart in a simulated scene,
//! reconstructed by `reefmap process` and measured with `reefmap measure` from rough picks.

mod common;
use common::{reefmap, simulate};

use serde_json::Value;

fn pick(centre: &Value, dx: f64) -> String {
    let c: Vec<f64> = (0..3).map(|i| centre[i].as_f64().unwrap()).collect();
    format!("{},{},{}", c[0] + dx, c[1], c[2])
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
    let (a, b) = (pick(&markers[0], 0.02), pick(&markers[1], 0.02));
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
    // Measured on this dive: 3.3 mm short (centres 4.3 and 2.2 mm off); a centimetre bounds it.
    assert!(error_mm.abs() < 10.0, "error {error_mm} mm");
    for (end, truth) in [("a", m[0]), ("b", m[1])] {
        let e = &v[end];
        let off = (0..3)
            .map(|i| e[["x", "y", "z"][i]].as_f64().unwrap() - truth[i])
            .map(|d| d * d)
            .sum::<f64>()
            .sqrt();
        assert!(off < 0.01, "{end}: centre {} mm from the truth", off * 1e3);
        assert!(e["points"].as_u64().unwrap() >= 10, "{e}");
        let moved = e["offset_m"].as_f64().unwrap();
        assert!((0.01..0.03).contains(&moved), "{end} moved {moved} m");
    }
    // Nearest-point snapping keeps the picks' 2 cm error.
    let n = measure("nearest");
    assert_eq!(n["snap"], "nearest");
    assert_eq!(n["a"]["points"], 1);
    eprintln!(
        "nearest: {:.4} m, error {:.1} mm",
        n["distance_m"].as_f64().unwrap(),
        (n["distance_m"].as_f64().unwrap() - truth) * 1e3
    );

    // Bad input: a pick that does not parse, a pick far from the cloud or off any marker, a
    // missing or broken file.
    let c = cloud.to_str().unwrap();
    assert_bad_input(&["measure", c, "--a", "1,2", "--b", &b], "X,Y,Z");
    assert_bad_input(&["measure", c, "--a", "1,x,2", "--b", &b], "\"x\"");
    assert_bad_input(&["measure", c, "--a", "50,50,50", "--b", &b], "--a");
    let ground = pick(&markers[1], 0.25);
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
