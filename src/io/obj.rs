//! Wavefront OBJ writer for triangle meshes: `v x y z [r g b]` (colour as floats in 0..1, the
//! vertex-colour extension MeshLab, CloudCompare and Open3D read), `vn nx ny nz`, and
//! `f a//a b//b c//c` (1-based) or `f a b c` without normals.

use std::io::{self, Write};
use std::path::Path;

use nalgebra::Vector3;

use super::atomic::write_atomic;

/// Write a triangle mesh as OBJ text, atomically.
///
/// # Errors
/// I/O errors; `InvalidInput` when normals or colours do not match the vertices or an index is
/// out of range.
pub fn write_mesh_obj(
    path: &Path,
    vertices: &[Vector3<f32>],
    normals: Option<&[Vector3<f32>]>,
    colors: Option<&[[u8; 3]]>,
    triangles: &[[u32; 3]],
) -> io::Result<()> {
    let invalid = |m: &str| io::Error::new(io::ErrorKind::InvalidInput, m.to_string());
    if colors.is_some_and(|c| c.len() != vertices.len()) {
        return Err(invalid("one colour per vertex"));
    }
    if normals.is_some_and(|n| n.len() != vertices.len()) {
        return Err(invalid("one normal per vertex"));
    }
    if triangles
        .iter()
        .flatten()
        .any(|&i| i as usize >= vertices.len())
    {
        return Err(invalid("triangle index out of range"));
    }
    write_atomic(path, |w| {
        writeln!(w, "# written by reefmap")?;
        for (i, v) in vertices.iter().enumerate() {
            write!(w, "v {} {} {}", v.x, v.y, v.z)?;
            if let Some(c) = colors {
                let c = c[i].map(|x| f32::from(x) / 255.0);
                write!(w, " {:.4} {:.4} {:.4}", c[0], c[1], c[2])?;
            }
            writeln!(w)?;
        }
        for n in normals.unwrap_or_default() {
            writeln!(w, "vn {} {} {}", n.x, n.y, n.z)?;
        }
        for t in triangles {
            let [a, b, c] = t.map(|i| i + 1);
            if normals.is_some() {
                writeln!(w, "f {a}//{a} {b}//{b} {c}//{c}")?;
            } else {
                writeln!(w, "f {a} {b} {c}")?;
            }
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_vertices_normals_colours_and_one_based_faces() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.obj");
        let v = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.0),
            Vector3::new(0.0, 1.0, 0.5),
        ];
        let n = vec![Vector3::z(); 3];
        let c = vec![[255, 0, 0], [0, 255, 0], [0, 0, 255]];
        write_mesh_obj(&path, &v, Some(&n), Some(&c), &[[0, 1, 2]]).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.contains("v 1 0 0 0.0000 1.0000 0.0000\n"), "{text}");
        assert!(text.contains("vn 0 0 1\n"));
        assert!(text.contains("f 1//1 2//2 3//3\n"));
        assert!(write_mesh_obj(&path, &v, None, None, &[[0, 1, 3]]).is_err());
    }
}
