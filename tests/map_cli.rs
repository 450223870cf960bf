//! `reefmap mesh` as a binary (issue 6): a small octree built and saved through the library,
//! meshed to PLY and OBJ, read at a coarser level, written as a point cloud; bad files and
//! flags give exit code 2 with one line naming the problem.

mod common;
use common::reefmap;

use nalgebra::{Matrix3, Vector3};
use reefmap::io::ply::{read_cloud_ply, read_mesh_ply};
use reefmap::map::{MapPoint, Octree, OctreeParams};
use serde_json::Value;

/// A 30 cm x 30 cm patch of a gently curved surface, seen from 1.6 m above.
fn saved_octree(dir: &std::path::Path) -> std::path::PathBuf {
    let mut tree = Octree::new(OctreeParams::default()).unwrap();
    let pts: Vec<MapPoint> = (0..120 * 120)
        .map(|i| {
            let (x, y) = (0.0025 * (i % 120) as f64, 0.0025 * (i / 120) as f64);
            MapPoint {
                p_in_world: Vector3::new(x, y, 0.05 * (6.0 * x).sin()),
                cov_in_world: Matrix3::from_diagonal(&Vector3::new(1e-6, 1e-6, 4e-6)),
                color: [90, 140, 180],
            }
        })
        .collect();
    tree.insert(&pts, Vector3::new(0.15, 0.15, 1.6));
    let path = dir.join("map.octree");
    tree.save(&path).unwrap();
    path
}

fn json(out: &std::process::Output) -> Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// `reefmap ARGS` (with `--json`): its object, checked against the contract of `mesh --json`
/// (exactly the keys `vertices`, `triangles`, `level`, `cell_size_m`, `ms`; the leaf is the
/// default 1 cm, doubling per level above the finest, 16), and `ms` (reading the level and
/// meshing, without file I/O) against the wall time of the whole process, which also loads
/// the octree, writes the file and starts up: finite, positive and smaller.
fn mesh_json(args: &[&str]) -> Value {
    let start = std::time::Instant::now();
    let out = reefmap(args);
    let wall_ms = start.elapsed().as_secs_f64() * 1e3;
    let v = json(&out);
    let mut keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
    keys.sort_unstable();
    assert_eq!(
        keys,
        ["cell_size_m", "level", "ms", "triangles", "vertices"],
        "{v}"
    );
    let level = v["level"].as_u64().unwrap();
    let expected_cell_m = 0.01 * f64::from(1u32 << (16 - level));
    let cell_m = v["cell_size_m"].as_f64().unwrap();
    assert!((cell_m - expected_cell_m).abs() < 1e-12, "{v}");
    let ms = v["ms"].as_f64().unwrap();
    assert!(
        ms.is_finite() && ms > 0.0 && ms < wall_ms,
        "ms {ms} against {wall_ms:.1} ms for the whole process: {v}"
    );
    v
}

#[test]
fn mesh_writes_ply_obj_and_points_with_json() {
    let dir = tempfile::tempdir().unwrap();
    let map = saved_octree(dir.path());
    let map = map.to_str().unwrap();
    let ply = dir.path().join("mesh.ply");
    let v = mesh_json(&["mesh", map, "--out", ply.to_str().unwrap(), "--json"]);
    assert_eq!(v["level"], 16);
    let triangles = v["triangles"].as_u64().unwrap();
    assert!(triangles > 500, "{v}");
    let mesh = read_mesh_ply(&ply).unwrap();
    assert_eq!(mesh.triangles.len() as u64, triangles);
    assert_eq!(mesh.vertices.len() as u64, v["vertices"].as_u64().unwrap());
    assert!(read_cloud_ply(&ply).unwrap().normals.is_some());
    assert!(mesh.colors.unwrap().iter().all(|c| *c == [90, 140, 180]));

    let obj = dir.path().join("mesh_l15.obj");
    let v15 = mesh_json(&[
        "mesh",
        map,
        "--level",
        "15",
        "--out",
        obj.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(v15["level"], 15);
    assert!(v15["triangles"].as_u64().unwrap() < triangles);
    let text = std::fs::read_to_string(&obj).unwrap();
    // The OBJ holds what the JSON counts.
    let lines = |tag: &str| text.lines().filter(|l| l.starts_with(tag)).count() as u64;
    assert_eq!(lines("v "), v15["vertices"].as_u64().unwrap());
    assert_eq!(lines("vn "), v15["vertices"].as_u64().unwrap());
    assert_eq!(lines("f "), v15["triangles"].as_u64().unwrap());
    assert!(text.lines().any(|l| l.starts_with("vn ")));
    assert!(
        text.lines()
            .any(|l| l.starts_with("f ") && l.contains("//"))
    );

    // A wider kernel reaches further past the patch's border: more triangles.
    let with_radius = |r: &str| {
        let out = dir.path().join(format!("mesh_r{r}.ply"));
        mesh_json(&[
            "mesh",
            map,
            "--radius",
            r,
            "--out",
            out.to_str().unwrap(),
            "--json",
        ])["triangles"]
            .as_u64()
            .unwrap()
    };
    let (narrow, wide) = (with_radius("1"), with_radius("3"));
    assert!(narrow > 300 && wide > narrow, "{narrow} {wide}");

    let cloud = dir.path().join("cloud.ply");
    let vc = mesh_json(&[
        "mesh",
        map,
        "--points",
        "--out",
        cloud.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(vc["triangles"], 0);
    let c = read_cloud_ply(&cloud).unwrap();
    assert_eq!(c.points.len() as u64, vc["vertices"].as_u64().unwrap());
    assert!(c.normals.unwrap().iter().all(|n| n.z > 0.8));
}

#[test]
fn bad_map_files_and_flags_exit_2_with_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let map = saved_octree(dir.path());
    let out = dir.path().join("m.ply");
    let out = out.to_str().unwrap();
    let junk = dir.path().join("junk.octree");
    std::fs::write(&junk, b"not an octree at all").unwrap();
    let bytes = std::fs::read(&map).unwrap();
    let cut = dir.path().join("cut.octree");
    std::fs::write(&cut, &bytes[..bytes.len() - 10]).unwrap();
    let missing = dir.path().join("missing.octree");
    for (path, needle) in [
        (&junk, "bad magic"),
        (&cut, "truncated"),
        (&missing, "missing.octree"),
    ] {
        let o = reefmap(&["mesh", path.to_str().unwrap(), "--out", out]);
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains(path.file_name().unwrap().to_str().unwrap()),
            "{err}"
        );
        assert!(err.contains(needle), "{err}");
    }
    let map = map.to_str().unwrap();
    for args in [
        vec!["mesh", map, "--level", "17", "--out", out],
        vec!["mesh", map, "--out", "m.stl"],
        vec!["mesh", map, "--points", "--out", "c.obj"],
        vec!["mesh", map, "--radius", "0", "--out", out],
        vec!["mesh", map, "--radius", "-1", "--out", out],
        vec!["mesh", map, "--radius", "nan", "--out", out],
        vec!["mesh", map, "--radius", "2", "--points", "--out", out],
    ] {
        let o = reefmap(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert_eq!(String::from_utf8_lossy(&o.stderr).lines().count(), 1);
    }
    assert!(!std::path::Path::new("m.stl").exists());
}
