//! `viz.mcap`, read back with the `mcap` crate: Foxglove's schemas (JSON), the right counts,
//! and the same trajectory, cloud and mesh as the run's other files; `report.html` beside it.

mod common;

use std::collections::BTreeMap;
use std::path::Path;

use base64::Engine as _;
use common::{process_json, simulate};
use serde_json::Value;

struct Topic {
    schema: String,
    schema_encoding: String,
    message_encoding: String,
    messages: Vec<Value>,
}

fn read_viz(path: &Path) -> BTreeMap<String, Topic> {
    let bytes = std::fs::read(path).expect("viz.mcap");
    let mut topics: BTreeMap<String, Topic> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).expect("mcap") {
        let m = m.expect("message");
        let schema = m.channel.schema.as_ref().expect("a schema");
        let t = topics
            .entry(m.channel.topic.clone())
            .or_insert_with(|| Topic {
                schema: schema.name.clone(),
                schema_encoding: schema.encoding.clone(),
                message_encoding: m.channel.message_encoding.clone(),
                messages: Vec::new(),
            });
        t.messages
            .push(serde_json::from_slice(&m.data).expect("JSON message"));
    }
    topics
}

fn tum_positions(path: &Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(path)
        .expect("tum")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split_whitespace()
                .map(|x| x.parse().expect("number"))
                .collect();
            [v[1], v[2], v[3]]
        })
        .collect()
}

fn ply_count(path: &Path, element: &str) -> usize {
    let bytes = std::fs::read(path).expect("ply");
    let text = String::from_utf8_lossy(&bytes[..bytes.len().min(2000)]).into_owned();
    text.lines()
        .find_map(|l| l.strip_prefix(&format!("element {element} ")))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("no element {element} in {}", path.display()))
}

#[test]
fn viz_mcap_holds_the_run_in_foxgloves_schemas() {
    let dir = tempfile::tempdir().expect("tempdir");
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "1.5", "--fps", "10"]);
    let out = dir.path().join("out");
    let summary = process_json(&dive, &out, &["--quiet"]);
    let frames = summary["frames"].as_u64().expect("frames") as usize;
    assert!(
        summary["stage_ms"]["viz"]
            .as_f64()
            .is_some_and(|ms| ms > 0.0)
    );
    let topics = read_viz(&out.join("viz.mcap"));
    for (topic, schema) in [
        ("/tf", "foxglove.FrameTransform"),
        ("/trajectory", "foxglove.PosesInFrame"),
        ("/cloud", "foxglove.PointCloud"),
        ("/mesh", "foxglove.SceneUpdate"),
        ("/camera/keyframe", "foxglove.CompressedImage"),
        ("/status", "reefmap.FrameStatus"),
    ] {
        let t = topics.get(topic).unwrap_or_else(|| panic!("{topic}"));
        assert_eq!(t.schema, schema);
        assert_eq!(
            (t.schema_encoding.as_str(), t.message_encoding.as_str()),
            ("jsonschema", "json")
        );
    }
    // A transform per frame, and one per camera.
    assert_eq!(topics["/tf"].messages.len(), frames + 3);
    assert_eq!(topics["/status"].messages.len(), frames);
    let keyframes = topics["/status"]
        .messages
        .iter()
        .filter(|s| s["keyframe"] == true)
        .count();
    assert!(keyframes >= 1);
    assert_eq!(topics["/camera/keyframe"].messages.len(), keyframes);
    let image = &topics["/camera/keyframe"].messages[0];
    assert_eq!(image["format"], "jpeg");
    let jpeg = base64::engine::general_purpose::STANDARD
        .decode(image["data"].as_str().expect("data"))
        .expect("base64");
    let decoded = image::load_from_memory(&jpeg).expect("jpeg");
    assert_eq!((decoded.width(), decoded.height()), (640, 480));

    // The last path is the whole trajectory.
    let path = topics["/trajectory"].messages.last().expect("a path");
    let poses = path["poses"].as_array().expect("poses");
    let tum = tum_positions(&out.join("trajectory.tum"));
    assert_eq!(poses.len(), tum.len());
    for (p, t) in poses.iter().zip(&tum) {
        for (k, axis) in ["x", "y", "z"].iter().enumerate() {
            let v = p["position"][axis].as_f64().expect("coordinate");
            assert!((v - t[k]).abs() < 1e-8, "{v} vs {}", t[k]);
        }
    }
    // The cloud as it grew, four times, then cloud.ply's; the mesh is mesh.ply's.
    let clouds = &topics["/cloud"].messages;
    assert_eq!(clouds.len(), 5);
    let points = |cloud: &serde_json::Value| {
        let data = base64::engine::general_purpose::STANDARD
            .decode(cloud["data"].as_str().expect("data"))
            .expect("base64");
        data.len() / cloud["point_stride"].as_u64().expect("stride") as usize
    };
    let stamp = |m: &serde_json::Value| {
        m["timestamp"]["sec"].as_i64().unwrap() * 1_000_000_000
            + m["timestamp"]["nsec"].as_i64().unwrap()
    };
    let counts: Vec<usize> = clouds.iter().map(points).collect();
    let stamps: Vec<i64> = clouds.iter().map(stamp).collect();
    eprintln!("cloud snapshots: {counts:?} points at {stamps:?} ns");
    assert!(stamps.windows(2).all(|w| w[0] < w[1]), "{stamps:?}");
    assert!(counts[3] > counts[0] && counts[3] > counts[2], "{counts:?}");
    assert_eq!(counts[4], ply_count(&out.join("cloud.ply"), "vertex"));
    let tri = &topics["/mesh"].messages[0]["entities"][0]["triangles"][0];
    assert_eq!(
        tri["indices"].as_array().expect("indices").len() / 3,
        ply_count(&out.join("mesh.ply"), "face")
    );
    assert_eq!(
        tri["points"].as_array().expect("points").len(),
        ply_count(&out.join("mesh.ply"), "vertex")
    );

    // report.html beside it: every section, the keyframe and its disparity, the model.
    let page = std::fs::read_to_string(out.join("report.html")).expect("report.html");
    for id in [
        "summary",
        "trajectory",
        "error",
        "tracking",
        "pose-source",
        "timings",
        "keyframe",
        "model",
    ] {
        assert!(page.contains(&format!("id=\"{id}\"")), "section {id}");
    }
    assert!(page.matches("data:image/png;base64,").count() >= 3);
    assert!(
        summary["stage_ms"]["report"]
            .as_f64()
            .is_some_and(|ms| ms > 0.0)
    );

    assert_eq!(image["frame_id"], "cam0");

    // The monocular path writes one too (its cloud, no mesh), its keyframes its camera's.
    let mono = dir.path().join("mono");
    process_json(
        &dive,
        &mono,
        &["--mode", "mono", "--camera", "1", "--quiet"],
    );
    let topics = read_viz(&mono.join("viz.mcap"));
    assert!(topics.contains_key("/cloud") && !topics.contains_key("/mesh"));
    let keyframes = &topics["/camera/keyframe"].messages;
    assert!(!keyframes.is_empty() && keyframes.iter().all(|m| m["frame_id"] == "cam1"));
    assert_eq!(topics["/cloud"].messages.len(), 5);
    assert_eq!(topics["/status"].messages.len(), frames);
    let page = std::fs::read_to_string(mono.join("report.html")).expect("mono report.html");
    assert!(page.contains("Sim(3)"));
}
