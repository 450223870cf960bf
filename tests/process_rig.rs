//! `reefmap process --rig RIG`: a rig file names where the streams are (an EuRoC recording's
//! folders, a bag's topics), gives the default mode, and gives the calibration when the
//! recording carries none. A rig of the user's with its own folder and topic names, written
//! by `simulate --rig`, processes as the shipped rig's conventional names do.

mod common;
use common::{process_json, reefmap, simulate};

use std::path::Path;

use reefmap::io::tum::read_tum;

/// The AQUASENSOR V1 rig with other names: folders `left/ right/ below/ adis/`, topics under
/// `/rig/`, its calibration the shipped one's (found by file name).
fn renamed_rig(dir: &Path) -> std::path::PathBuf {
    let text = include_str!("../rigs/aquasensor_v1.toml")
        .replace("name = \"aquasensor-v1\"", "name = \"renamed\"")
        .replace("folder = \"cam0\"", "folder = \"left\"")
        .replace("folder = \"cam1\"", "folder = \"right\"")
        .replace("folder = \"cam2\"", "folder = \"below\"")
        .replace("folder = \"imu0\"", "folder = \"adis\"")
        .replace("topic = \"/cam", "topic = \"/rig/cam")
        .replace("topic = \"/imu0\"", "topic = \"/rig/imu\"");
    assert!(text.contains("\"below\"") && text.contains("/rig/imu"));
    let path = dir.join("renamed.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The largest distance between two trajectories' positions, pose by pose (same stamps).
fn max_difference(a: &Path, b: &Path) -> f64 {
    let (a, b) = (read_tum(a).unwrap(), read_tum(b).unwrap());
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .map(|(p, q)| {
            assert_eq!(p.t_ns, q.t_ns);
            (p.world_from_frame.translation.vector - q.world_from_frame.translation.vector).norm()
        })
        .fold(0.0, f64::max)
}

/// Run `reefmap ARGS`, expecting exit 2 and one line on stderr: that line.
fn refused(args: &[&str]) -> String {
    let o = reefmap(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    err
}

#[test]
fn a_rig_names_the_folders_and_topics_and_gives_the_calibration() {
    let dir = tempfile::tempdir().unwrap();
    let rig = renamed_rig(dir.path());
    let rig = rig.to_str().unwrap();
    let sim = ["--seconds", "2", "--fps", "15", "--seed", "4"];
    let (plain, renamed, bag) = (
        dir.path().join("plain"),
        dir.path().join("renamed"),
        dir.path().join("bag"),
    );
    simulate(&plain, &sim);
    simulate(&renamed, &[&sim[..], &["--rig", rig]].concat());
    simulate(
        &bag,
        &[&sim[..], &["--rig", rig, "--format", "mcap"]].concat(),
    );
    for folder in ["left", "right", "below", "adis"] {
        assert!(renamed.join("mav0").join(folder).is_dir(), "{folder}/");
    }

    // The same dive under the rig's names is the same run.
    let out = |name: &str| dir.path().join(name);
    let a = process_json(&plain, &out("a"), &[]);
    let b = process_json(&renamed, &out("b"), &["--rig", rig]);
    assert_eq!(
        (a["frames"].as_u64(), a["mode"].as_str()),
        (Some(30), Some("trinocular"))
    );
    assert_eq!(b["mode"], "trinocular");
    let traj = |name: &str| out(name).join("trajectory.tum");
    assert_eq!(
        std::fs::read(traj("a")).unwrap(),
        std::fs::read(traj("b")).unwrap(),
        "the renamed folders give another trajectory"
    );
    // The bag's topics are the rig's: named by it, the bag is the same run (MCAP and EuRoC
    // differ by the images' and samples' encoding only, well under a millimetre).
    process_json(&bag.join("dive.mcap"), &out("c"), &["--rig", rig]);
    let d = max_difference(&traj("a"), &traj("c"));
    assert!(d < 1e-3, "bag named by the rig: {d} m from the folder");
    let line = refused(&[
        "process",
        bag.join("dive.mcap").to_str().unwrap(),
        "--out",
        out("x").to_str().unwrap(),
    ]);
    assert!(
        line.contains("/rig/cam0/image_raw") && line.contains("--rig"),
        "{line}"
    );
    // inspect lists such a bag, and says what process will need.
    let o = reefmap(&["inspect", bag.join("dive.mcap").to_str().unwrap()]);
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        text.contains("/rig/cam2/image_raw") && text.contains("not named /camN/"),
        "{text}"
    );

    // Without its sensor.yaml files the recording takes the rig's calibration (the same
    // numbers, printed and read back).
    for folder in ["left", "right", "below", "adis"] {
        std::fs::remove_file(renamed.join("mav0").join(folder).join("sensor.yaml")).unwrap();
    }
    let renamed_s = renamed.to_str().unwrap();
    let line = refused(&["process", renamed_s, "--out", out("y").to_str().unwrap()]);
    assert!(line.contains("--rig RIG"), "{line}");
    process_json(&renamed, &out("e"), &["--rig", rig]);
    let d = max_difference(&traj("a"), &traj("e"));
    assert!(
        d < 1e-6,
        "the rig's calibration: {d} m from the recording's"
    );

    // A folder the rig names and the recording lacks, an unknown rig: one line each.
    std::fs::rename(renamed.join("mav0/below"), renamed.join("mav0/under")).unwrap();
    let line = refused(&[
        "process",
        renamed_s,
        "--out",
        out("z").to_str().unwrap(),
        "--rig",
        rig,
    ]);
    assert!(
        line.contains("below/") && line.contains("rig renamed") && line.contains("under"),
        "{line}"
    );
    let line = refused(&[
        "process",
        renamed_s,
        "--out",
        out("z").to_str().unwrap(),
        "--rig",
        "aquasensor-v9",
    ]);
    assert!(line.contains("aquasensor-v1"), "{line}");
}

#[test]
fn the_rig_gives_the_default_mode() {
    // The EuRoC rig: cam0 and cam1 of a trinocular dive, stereo, as `--mode stereo` runs it.
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "2", "--fps", "15", "--seed", "5"]);
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let s = process_json(&dive, &a, &["--rig", "euroc"]);
    assert_eq!(s["mode"], "stereo");
    let t = process_json(&dive, &b, &["--mode", "stereo"]);
    assert_eq!(t["mode"], "stereo");
    assert_eq!(
        std::fs::read(a.join("trajectory.tum")).unwrap(),
        std::fs::read(b.join("trajectory.tum")).unwrap()
    );
    // The flag wins over the rig.
    let m = process_json(
        &dive,
        &dir.path().join("m"),
        &["--rig", "euroc", "--mode", "mono"],
    );
    assert_eq!(m["mode"], "mono");
}
