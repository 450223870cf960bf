//! Binary little-endian PLY writers and readers for triangle meshes and point clouds, with
//! optional normals and colours (MeshLab, CloudCompare and Open3D read them).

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
    write_ply(path, vertices, None, colors, Some(triangles))
}

/// Write a triangle mesh with optional vertex normals (`float nx ny nz`) and colours
/// atomically; the layout of [`write_mesh_ply`] plus the normals after the position.
///
/// # Errors
/// As [`write_mesh_ply`]; `InvalidInput` also when normals do not match the vertices.
pub fn write_mesh_ply_with_normals(
    path: &Path,
    vertices: &[Vector3<f32>],
    normals: Option<&[Vector3<f32>]>,
    colors: Option<&[[u8; 3]]>,
    triangles: &[[u32; 3]],
) -> io::Result<()> {
    write_ply(path, vertices, normals, colors, Some(triangles))
}

/// Write a point cloud (`float x y z`, optional `float nx ny nz`, optional
/// `uchar red green blue`; no face element) atomically.
///
/// # Errors
/// I/O errors; `InvalidInput` when normals or colours do not match the points.
pub fn write_cloud_ply(
    path: &Path,
    points: &[Vector3<f32>],
    normals: Option<&[Vector3<f32>]>,
    colors: Option<&[[u8; 3]]>,
) -> io::Result<()> {
    write_ply(path, points, normals, colors, None)
}

fn invalid_input(message: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, message.to_string())
}

fn write_ply(
    path: &Path,
    vertices: &[Vector3<f32>],
    normals: Option<&[Vector3<f32>]>,
    colors: Option<&[[u8; 3]]>,
    triangles: Option<&[[u32; 3]]>,
) -> io::Result<()> {
    if colors.is_some_and(|c| c.len() != vertices.len()) {
        return Err(invalid_input("one colour per vertex"));
    }
    if normals.is_some_and(|n| n.len() != vertices.len()) {
        return Err(invalid_input("one normal per vertex"));
    }
    if triangles
        .unwrap_or_default()
        .iter()
        .flatten()
        .any(|&i| i as usize >= vertices.len() || i > i32::MAX as u32)
    {
        return Err(invalid_input("triangle index out of range"));
    }
    write_atomic(path, |w| {
        write!(
            w,
            "ply\nformat binary_little_endian 1.0\ncomment written by reefmap\nelement vertex {}\n\
             property float x\nproperty float y\nproperty float z\n",
            vertices.len()
        )?;
        if normals.is_some() {
            write!(
                w,
                "property float nx\nproperty float ny\nproperty float nz\n"
            )?;
        }
        if colors.is_some() {
            write!(
                w,
                "property uchar red\nproperty uchar green\nproperty uchar blue\n"
            )?;
        }
        if let Some(triangles) = triangles {
            write!(
                w,
                "element face {}\nproperty list uchar int vertex_indices\n",
                triangles.len()
            )?;
        }
        writeln!(w, "end_header")?;
        for (i, v) in vertices.iter().enumerate() {
            for c in v.iter() {
                w.write_all(&c.to_le_bytes())?;
            }
            if let Some(normals) = normals {
                for c in normals[i].iter() {
                    w.write_all(&c.to_le_bytes())?;
                }
            }
            if let Some(colors) = colors {
                w.write_all(&colors[i])?;
            }
        }
        for t in triangles.unwrap_or_default() {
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

/// A point cloud (or a mesh's vertices) read back from a binary PLY.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyCloud {
    /// Positions.
    pub points: Vec<Vector3<f32>>,
    /// `nx ny nz` where the file has them.
    pub normals: Option<Vec<Vector3<f32>>>,
    /// `red green blue` where the file has them.
    pub colors: Option<Vec<[u8; 3]>>,
}

fn bad(message: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, message.to_string())
}

/// The parts of a binary little-endian PLY this module reads: the vertex element's scalar
/// properties (name, byte offset, type) and stride, the face element's list layout.
struct Layout {
    header_len: usize,
    vertices: usize,
    stride: usize,
    props: Vec<(String, usize, String)>,
    faces: usize,
}

fn scalar_size(kind: &str) -> Option<usize> {
    match kind {
        "char" | "uchar" | "int8" | "uint8" => Some(1),
        "short" | "ushort" | "int16" | "uint16" => Some(2),
        "int" | "uint" | "float" | "int32" | "uint32" | "float32" => Some(4),
        "double" | "float64" => Some(8),
        _ => None,
    }
}

fn layout(bytes: &[u8]) -> io::Result<Layout> {
    let end = b"end_header\n";
    let header_len = bytes
        .windows(end.len())
        .position(|w| w == end)
        .ok_or_else(|| bad("no end_header"))?
        + end.len();
    let header =
        std::str::from_utf8(&bytes[..header_len]).map_err(|_| bad("header is not text"))?;
    if !header.starts_with("ply") {
        return Err(bad("not a PLY file"));
    }
    if !header.contains("format binary_little_endian 1.0") {
        return Err(bad("not binary little-endian"));
    }
    let mut element = String::new();
    let mut out = Layout {
        header_len,
        vertices: 0,
        stride: 0,
        props: Vec::new(),
        faces: 0,
    };
    for line in header.lines() {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["element", name, count] => {
                let count: usize = count.parse().map_err(|_| bad("bad element count"))?;
                element = (*name).to_string();
                match *name {
                    "vertex" => out.vertices = count,
                    "face" => out.faces = count,
                    _ if count > 0 => return Err(bad("unsupported element")),
                    _ => {}
                }
            }
            ["property", "list", count, index, _]
                if element == "face"
                    && (scalar_size(count) != Some(1) || scalar_size(index) != Some(4)) =>
            {
                return Err(bad("face lists must be uchar counts of int indices"));
            }
            ["property", kind, name] if element == "vertex" => {
                let size = scalar_size(kind).ok_or_else(|| bad("unknown property type"))?;
                out.props
                    .push(((*name).to_string(), out.stride, (*kind).to_string()));
                out.stride += size;
            }
            ["property", ..] if element == "vertex" => {
                return Err(bad("list properties on vertices are not supported"));
            }
            _ => {}
        }
    }
    Ok(out)
}

impl Layout {
    fn offset(&self, name: &str, kinds: &[&str]) -> io::Result<Option<usize>> {
        match self.props.iter().find(|(n, _, _)| n == name) {
            None => Ok(None),
            Some((_, off, kind)) if kinds.contains(&kind.as_str()) => Ok(Some(*off)),
            Some(_) => Err(bad(
                "unsupported property type for x y z, normals or colours",
            )),
        }
    }

    /// Offsets of three properties: all present or none.
    fn triple(&self, names: [&str; 3], kinds: &[&str]) -> io::Result<Option<[usize; 3]>> {
        let o = [
            self.offset(names[0], kinds)?,
            self.offset(names[1], kinds)?,
            self.offset(names[2], kinds)?,
        ];
        match o {
            [Some(a), Some(b), Some(c)] => Ok(Some([a, b, c])),
            [None, None, None] => Ok(None),
            _ => Err(bad("incomplete property triple")),
        }
    }
}

fn f32_at(bytes: &[u8], p: usize) -> f32 {
    f32::from_le_bytes([bytes[p], bytes[p + 1], bytes[p + 2], bytes[p + 3]])
}

/// The vertex element of a binary PLY and the position after it.
fn read_vertices(bytes: &[u8], l: &Layout) -> io::Result<(PlyCloud, usize)> {
    const FLOAT: &[&str] = &["float", "float32"];
    const UCHAR: &[&str] = &["uchar", "uint8"];
    let xyz = l
        .triple(["x", "y", "z"], FLOAT)?
        .ok_or_else(|| bad("no float x y z"))?;
    let nxyz = l.triple(["nx", "ny", "nz"], FLOAT)?;
    let rgb = l.triple(["red", "green", "blue"], UCHAR)?;
    let size = l
        .vertices
        .checked_mul(l.stride)
        .ok_or_else(|| bad("vertex count too large"))?;
    if l.header_len + size > bytes.len() {
        return Err(bad("truncated"));
    }
    let mut cloud = PlyCloud {
        points: Vec::with_capacity(l.vertices),
        normals: nxyz.map(|_| Vec::with_capacity(l.vertices)),
        colors: rgb.map(|_| Vec::with_capacity(l.vertices)),
    };
    let mut pos = l.header_len;
    for _ in 0..l.vertices {
        let v = |o: [usize; 3]| {
            Vector3::new(
                f32_at(bytes, pos + o[0]),
                f32_at(bytes, pos + o[1]),
                f32_at(bytes, pos + o[2]),
            )
        };
        cloud.points.push(v(xyz));
        if let (Some(n), Some(o)) = (cloud.normals.as_mut(), nxyz) {
            n.push(v(o));
        }
        if let (Some(c), Some(o)) = (cloud.colors.as_mut(), rgb) {
            c.push([bytes[pos + o[0]], bytes[pos + o[1]], bytes[pos + o[2]]]);
        }
        pos += l.stride;
    }
    Ok((cloud, pos))
}

/// Read the vertices of a binary little-endian PLY (a point cloud, or a mesh's vertices):
/// float x y z, optional float nx ny nz, optional uchar red green blue; other scalar
/// properties are skipped.
///
/// # Errors
/// `InvalidData` for another layout or a truncated file.
pub fn read_cloud_ply(path: &Path) -> io::Result<PlyCloud> {
    let bytes = std::fs::read(path)?;
    let l = layout(&bytes)?;
    Ok(read_vertices(&bytes, &l)?.0)
}

/// Read a binary little-endian PLY mesh with float x y z, optional uchar colours and int
/// triangle lists (the layout [`write_mesh_ply`] writes; normals and other scalar vertex
/// properties are skipped).
///
/// # Errors
/// `InvalidData` for any other layout or a truncated file.
pub fn read_mesh_ply(path: &Path) -> io::Result<PlyMesh> {
    let bytes = std::fs::read(path)?;
    let l = layout(&bytes)?;
    let (cloud, mut pos) = read_vertices(&bytes, &l)?;
    let nv = cloud.points.len();
    let mut triangles = Vec::with_capacity(l.faces);
    for _ in 0..l.faces {
        if pos + 13 > bytes.len() {
            return Err(bad("truncated"));
        }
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
        vertices: cloud.points,
        colors: cloud.colors,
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

    #[test]
    fn cloud_and_mesh_with_normals_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let v = vec![Vector3::new(0.5, -1.0, 2.0), Vector3::new(1.0, 0.0, 0.25)];
        let n = vec![Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.6, 0.8, 0.0)];
        let c = vec![[9, 8, 7], [255, 0, 1]];
        let path = dir.path().join("c.ply");
        write_cloud_ply(&path, &v, Some(&n), Some(&c)).unwrap();
        let text = std::fs::read(&path).unwrap();
        let header = String::from_utf8_lossy(&text[..200]);
        assert!(header.contains("property float nx\nproperty float ny\nproperty float nz"));
        assert!(!header.contains("element face"));
        let back = read_cloud_ply(&path).unwrap();
        assert_eq!(back.points, v);
        assert_eq!(back.normals.unwrap(), n);
        assert_eq!(back.colors.unwrap(), c);
        write_cloud_ply(&path, &v, None, None).unwrap();
        let back = read_cloud_ply(&path).unwrap();
        assert!(back.normals.is_none() && back.colors.is_none());
        assert!(write_cloud_ply(&path, &v, Some(&n[..1]), None).is_err());

        let v3 = vec![v[0], v[1], Vector3::new(0.0, 0.0, 0.0)];
        let n3 = vec![n[0], n[1], n[0]];
        let mesh = dir.path().join("m.ply");
        write_mesh_ply_with_normals(&mesh, &v3, Some(&n3), None, &[[0, 1, 2]]).unwrap();
        let m = read_mesh_ply(&mesh).unwrap();
        assert_eq!(m.vertices, v3);
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert_eq!(read_cloud_ply(&mesh).unwrap().normals.unwrap(), n3);
        std::fs::write(&mesh, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
        assert!(read_cloud_ply(&mesh).is_err());
    }
}
