//! `reefmap compare`: the monocular runs (one per method) and the stereo run side by side, each
//! in its own folder, with the table, the JSON, the plot and the page (`report.html`, loading
//! nothing, linking to each run's own page); a run that fails is a row that says so, not a
//! failed command.

mod common;
use common::{reefmap, simulate};

/// `compare --json` with `args` on a dive simulated with `sim`: the temporary folder (the
/// outputs in `cmp/`), and the printed JSON; the command must succeed.
fn compare(sim: &[&str], args: &[&str]) -> (tempfile::TempDir, serde_json::Value) {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, sim);
    let out = dir.path().join("cmp");
    let mut all = vec![
        "compare",
        dive.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    all.extend_from_slice(args);
    all.push("--json");
    let o = reefmap(&all);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let c = serde_json::from_slice(&o.stdout).unwrap();
    (dir, c)
}

/// The page's sections, in order.
const SECTION_IDS: [&str; 5] = ["table", "ate", "trajectories", "error", "tracking"];

/// `report.html` of a comparison: every section in order, nothing loaded from outside (the
/// only `http` the SVG namespace), one table row per run.
fn check_page(out: &std::path::Path, runs: usize) -> String {
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    let mut last = 0;
    for id in SECTION_IDS {
        let at = html
            .find(&format!("<section id=\"{id}\">"))
            .unwrap_or_else(|| panic!("no section {id}"));
        assert!(at > last, "{id} out of order");
        last = at;
    }
    for outside in ["src=\"http", "<script src", "<link"] {
        assert!(!html.contains(outside), "{outside}");
    }
    assert_eq!(
        html.matches("http").count(),
        html.matches("xmlns=\"http://www.w3.org/2000/svg\"").count()
    );
    assert_eq!(html.matches("<tr class=\"run\"").count(), runs);
    html
}

#[test]
fn compare_writes_one_row_per_run_and_the_plot() {
    let (dir, c) = compare(
        &["--seconds", "3", "--fps", "15", "--seed", "3"],
        &["--methods", "none,clahe"],
    );
    let out = dir.path().join("cmp");
    let runs = c["runs"].as_array().unwrap();
    let rows: Vec<(String, String, String)> = runs
        .iter()
        .map(|r| {
            (
                r["mode"].as_str().unwrap().to_string(),
                r["method"].as_str().unwrap().to_string(),
                r["align"].as_str().unwrap_or("-").to_string(),
            )
        })
        .collect();
    assert_eq!(
        rows,
        [
            ("mono".into(), "none".into(), "sim3".into()),
            ("mono".into(), "clahe".into(), "sim3".into()),
            ("trinocular".into(), "none".into(), "se3".into()),
        ]
    );
    for r in runs {
        assert!(r["ate_percent_of_path"].as_f64().unwrap() < 1.5, "{r}");
        assert_eq!(r["tracking_lost_frames"], 0, "{r}");
        for key in [
            "scale",
            "initialization_frame",
            "keyframes",
            "map_points",
            "mean_matches",
            "fps",
        ] {
            assert!(!r[key].is_null(), "{key} in {r}");
        }
    }
    for f in [
        "mono-none/trajectory.tum",
        "mono-clahe/summary.json",
        "stereo/cloud.ply",
    ] {
        assert!(out.join(f).exists(), "{f}");
    }
    let md = std::fs::read_to_string(out.join("compare.md")).unwrap();
    assert_eq!(
        md.lines()
            .filter(|l| l.starts_with("| mono") || l.starts_with("| trinocular"))
            .count(),
        3
    );
    let svg = std::fs::read_to_string(out.join("trajectories.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("ground truth") && svg.contains("mono clahe"));
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("compare.json")).unwrap()).unwrap();
    assert_eq!(on_disk, c);
    let html = check_page(&out, 3);
    for dir in ["mono-none", "mono-clahe", "stereo"] {
        assert!(out.join(dir).join("report.html").exists(), "{dir}");
        assert!(
            html.contains(&format!("<a href=\"{dir}/report.html\">")),
            "no link to {dir}"
        );
    }
    // Every run is scored: bars, error lines and inlier lines for each, no notes.
    assert!(!html.contains("No ATE") && !html.contains("No frame statuses"));
    assert!(html.contains("RMSE: mono none") && html.contains("trinocular none"));
}

#[test]
fn a_failed_run_is_a_row_not_a_failed_command() {
    // The rig has no camera 7: the monocular run fails, the stereo run does not.
    let (dir, c) = compare(
        &["--seconds", "1", "--fps", "10", "--seed", "3"],
        &["--methods", "none", "--camera", "7"],
    );
    let runs = c["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    assert!(
        runs[0]["note"]
            .as_str()
            .unwrap()
            .starts_with("failed: --camera 7"),
        "{}",
        runs[0]
    );
    assert!(runs[0]["ate_rmse_m"].is_null());
    assert!(runs[1]["ate_rmse_m"].as_f64().is_some(), "{}", runs[1]);
    // The page lists the failed run with its note, and links only to the run that has a page.
    let out = dir.path().join("cmp");
    let html = check_page(&out, 2);
    assert!(html.contains("failed: --camera 7"));
    assert!(!html.contains("href=\"mono-none/report.html\""));
    assert!(html.contains("href=\"stereo/report.html\""));
    assert!(html.contains("mono none (failed: --camera 7"));
}
