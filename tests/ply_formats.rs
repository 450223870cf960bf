//! PLY files as other tools write them (plyfile, trimesh and MeshLab's own VCG writer through
//! pymeshlab, by `tests/data/ply/make.py`):
//! ASCII and binary of both byte orders, float and double positions, properties in any order,
//! extra properties and elements, quads. And `reefmap process` scoring a dive whose true
//! seabed is an ASCII PLY as it scores the binary one.

mod common;
use common::{process_json, simulate};

use std::io::Write;
use std::path::Path;

use nalgebra::Vector3;
use reefmap::io::ply::{read_cloud_ply, read_mesh_ply};

const FILES: [&str; 6] = [
    "plyfile_ascii_quad.ply",
    "plyfile_le_double.ply",
    "plyfile_be_float_quad.ply",
    "plyfile_be_double.ply",
    "trimesh_ascii.ply",
    "trimesh_binary.ply",
];

#[test]
fn every_file_reads_as_the_square_it_holds() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ply");
    let xyz = [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(1.0, 0.0, 0.25),
        Vector3::new(1.0, 1.0, -0.25),
        Vector3::new(0.0, 1.0, -0.5),
    ];
    let rgb = vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]];
    for name in FILES {
        let path = dir.join(name);
        let mesh = read_mesh_ply(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(mesh.vertices, xyz, "{name}");
        assert_eq!(mesh.colors.as_ref(), Some(&rgb), "{name}");
        // The quad is split as a fan from its first vertex: the same two triangles.
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]], "{name}");
        let cloud = read_cloud_ply(&path).unwrap();
        assert_eq!(cloud.points, xyz, "{name}");
        assert!(cloud.normals.is_none());
    }
}

#[test]
fn meshlab_files_read_with_their_normals_and_colours() {
    // MeshLab writes doubles, area-weighted normals (not unit), RGBA colours and a quality.
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/ply");
    let xyz = [
        Vector3::new(0.0, 0.0, 0.0),
        Vector3::new(1.0, 0.0, 0.25),
        Vector3::new(1.0, 1.0, -0.25),
        Vector3::new(0.0, 1.0, -0.5),
    ];
    // The square lies in the plane z = 0.25 x - 0.5 y: its normal is (-0.25, 0.5, 1).
    let up = Vector3::new(-0.25f32, 0.5, 1.0).normalize();
    for name in ["meshlab_ascii.ply", "meshlab_binary.ply"] {
        let path = dir.join(name);
        let mesh = read_mesh_ply(&path).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(mesh.vertices, xyz, "{name}");
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]], "{name}");
        assert_eq!(
            mesh.colors,
            Some(vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]]),
            "{name}"
        );
        let cloud = read_cloud_ply(&path).unwrap();
        assert_eq!(cloud.points, xyz, "{name}");
        let normals = cloud.normals.expect("MeshLab wrote normals");
        assert_eq!(normals.len(), 4);
        for n in normals {
            assert!(
                n.norm() > 1.0,
                "{name}: MeshLab's normals are not unit: {n}"
            );
            assert!(n.normalize().dot(&up) > 1.0 - 1e-6, "{name}: {n}");
        }
    }
}

/// Write `mesh` as an ASCII PLY (x y z, faces), with CR LF line ends, as some tools do.
fn write_ascii(path: &Path, vertices: &[Vector3<f32>], triangles: &[[u32; 3]]) {
    let mut f = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    write!(
        f,
        "ply\r\nformat ascii 1.0\r\ncomment as CloudCompare would\r\nelement vertex {}\r\n\
         property float x\r\nproperty float y\r\nproperty float z\r\nelement face {}\r\n\
         property list uchar int vertex_indices\r\nend_header\r\n",
        vertices.len(),
        triangles.len()
    )
    .unwrap();
    for v in vertices {
        // Rust prints the shortest decimal that reads back as the same f32.
        write!(f, "{} {} {}\r\n", v.x, v.y, v.z).unwrap();
    }
    for t in triangles {
        write!(f, "3 {} {} {}\r\n", t[0], t[1], t[2]).unwrap();
    }
}

#[test]
fn process_scores_a_dive_against_an_ascii_seabed_as_against_the_binary_one() {
    let dir = tempfile::tempdir().unwrap();
    let dive = dir.path().join("dive");
    simulate(&dive, &["--seconds", "1", "--fps", "15", "--seed", "2"]);
    let seabed = dive.join("truth/seabed.ply");
    let binary = process_json(&dive, &dir.path().join("binary"), &[]);
    let mesh = read_mesh_ply(&seabed).unwrap();
    write_ascii(&seabed, &mesh.vertices, &mesh.triangles);
    let back = read_mesh_ply(&seabed).unwrap();
    assert_eq!(back.vertices, mesh.vertices);
    assert_eq!(back.triangles, mesh.triangles);
    let ascii = process_json(&dive, &dir.path().join("ascii"), &[]);
    for key in ["surface_error_mean_m", "mesh_surface_error_mean_m"] {
        assert!(binary[key].as_f64().is_some(), "{key}: {binary}");
        assert_eq!(ascii[key], binary[key], "{key}");
    }
}
