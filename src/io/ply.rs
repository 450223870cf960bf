//! Binary little-endian PLY writer for triangle meshes and point clouds (MeshLab, CloudCompare
//! and Open3D read it).

use std::io::{self, Write};
use std::path::Path;

use nalgebra::Vector3;

use super::atomic::write_atomic;

/// Write a triangle mesh (`float x y z`, `uchar red green blue` when colours are given,
/// `list uchar int vertex_indices`) atomically.
///
/// # Errors
/// I/O errors; `InvalidInput` when colours do not match the vertices or an index is out of range.
pub fn write_mesh_ply(
    path: &Path,
    vertices: &[Vector3<f32>],
    colors: Option<&[[u8; 3]]>,
    triangles: &[[u32; 3]],
) -> io::Result<()> {
    if colors.is_some_and(|c| c.len() != vertices.len()) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "one colour per vertex",
        ));
    }
    if triangles
        .iter()
        .flatten()
        .any(|&i| i as usize >= vertices.len())
    {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "triangle index out of range",
        ));
    }
    write_atomic(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment written by reefmap\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\n",
            vertices.len()
        )?;
        if colors.is_some() {
            write!(
                w,
                "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            )?;
        }
        write!(
            w,
            "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
            triangles.len()
        )?;
        for (i, v) in vertices.iter().enumerate() {
            for c in v.iter() {
                w.write_all(&c.to_le_bytes())?;
            }
            if let Some(colors) = colors {
                w.write_all(&colors[i])?;
            }
        }
        for t in triangles {
            w.write_all(&[3u8])?;
            for &i in t {
                w.write_all(&(i as i32).to_le_bytes())?;
            }
        }
        Ok(())
    })
}

/// A triangle mesh read back from a binary PLY written by [`write_mesh_ply`].
#[derive(Debug, Clone, PartialEq)]
pub struct PlyMesh {
    pub vertices: Vec<Vector3<f32>>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub triangles: Vec<[u32; 3]>,
}

/// Read a binary little-endian PLY mesh with float x y z, optional uchar colours and int
/// triangle lists (the layout [`write_mesh_ply`] writes).
///
/// # Errors
/// `InvalidData` for any other layout or a truncated file.
pub fn read_mesh_ply(path: &Path) -> io::Result<PlyMesh> {
    let bytes = std::fs::read(path)?;
    let bad = |m: &str| io::Error::new(io::ErrorKind::InvalidData, m.to_string());
    let end = b"end_header\n";
    let header_len = bytes
        .windows(end.len())
        .position(|w| w == end)
        .ok_or_else(|| bad("no end_header"))?
        + end.len();
    let header =
        std::str::from_utf8(&bytes[..header_len]).map_err(|_| bad("header is not text"))?;
    if !header.contains("format binary_little_endian 1.0") {
        return Err(bad("not binary little-endian"));
    }
    let count = |element: &str| -> io::Result<usize> {
        header
            .lines()
            .find_map(|l| l.strip_prefix(&format!("element {element} ")))
            .and_then(|n| n.trim().parse().ok())
            .ok_or_else(|| bad("missing element count"))
    };
    let (nv, nf) = (count("vertex")?, count("face")?);
    let has_color = header.contains("property uchar red");
    let stride = 12 + if has_color { 3 } else { 0 };
    let mut pos = header_len;
    let need = |pos: usize, n: usize| {
        if pos + n > bytes.len() {
            Err(bad("truncated"))
        } else {
            Ok(())
        }
    };
    need(pos, nv * stride)?;
    let mut vertices = Vec::with_capacity(nv);
    let mut colors = has_color.then(|| Vec::with_capacity(nv));
    let f32_at =
        |p: usize| f32::from_le_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]]);
    for _ in 0..nv {
        vertices.push(Vector3::new(f32_at(pos), f32_at(pos + 4), f32_at(pos + 8)));
        if let Some(c) = colors.as_mut() {
            c.push([bytes[pos + 12], bytes[pos + 13], bytes[pos + 14]]);
        }
        pos += stride;
    }
    let mut triangles = Vec::with_capacity(nf);
    for _ in 0..nf {
        need(pos, 13)?;
        if bytes[pos] != 3 {
            return Err(bad("only triangles are supported"));
        }
        let i32_at =
            |p: usize| i32::from_le_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]]);
        let t = [i32_at(pos + 1), i32_at(pos + 5), i32_at(pos + 9)];
        if t.iter().any(|&i| i < 0 || i as usize >= nv) {
            return Err(bad("vertex index out of range"));
        }
        triangles.push([t[0] as u32, t[1] as u32, t[2] as u32]);
        pos += 13;
    }
    Ok(PlyMesh {
        vertices,
        colors,
        triangles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mesh_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.ply");
        let v = vec![
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 0.0, 0.5),
            Vector3::new(0.0, 1.0, -0.25),
        ];
        let c = vec![[1, 2, 3], [4, 5, 6], [7, 8, 9]];
        write_mesh_ply(&path, &v, Some(&c), &[[0, 1, 2]]).unwrap();
        let m = read_mesh_ply(&path).unwrap();
        assert_eq!(m.vertices, v);
        assert_eq!(m.colors.unwrap(), c);
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert!(write_mesh_ply(&path, &v, None, &[[0, 1, 3]]).is_err());
    }
}
