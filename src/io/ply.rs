//! PLY writers (binary little-endian) and readers (ASCII and binary of either byte order, as
//! MeshLab, CloudCompare, Open3D and plyfile write them) for triangle meshes and point clouds,
//! with optional normals and colours.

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

/// A triangle mesh read from a PLY.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyMesh {
    pub vertices: Vec<Vector3<f32>>,
    pub colors: Option<Vec<[u8; 3]>>,
    pub triangles: Vec<[u32; 3]>,
}

/// A point cloud (or a mesh's vertices) read from a PLY.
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

/// A property's scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(kind: &str) -> io::Result<Self> {
        Ok(match kind {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return Err(bad(&format!("unknown property type {kind}"))),
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Property {
    Scalar(Scalar, String),
    /// A list: the count's type, the items' type, the name.
    List(Scalar, Scalar, String),
}

#[derive(Debug, Clone, PartialEq)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    LittleEndian,
    BigEndian,
}

/// The header: the body's format and its elements in file order, and where the body starts.
struct Header {
    format: Format,
    elements: Vec<Element>,
    body: usize,
}

fn header(bytes: &[u8]) -> io::Result<Header> {
    if !bytes.starts_with(b"ply") {
        return Err(bad("not a PLY file"));
    }
    let end = b"end_header";
    let at = bytes
        .windows(end.len())
        .position(|w| w == end)
        .ok_or_else(|| bad("no end_header"))?;
    // The line ends with LF or CR LF.
    let mut body = at + end.len();
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) != Some(&b'\n') {
        return Err(bad("end_header is not followed by a line break"));
    }
    body += 1;
    let text = std::str::from_utf8(&bytes[..at]).map_err(|_| bad("header is not text"))?;
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    for line in text.lines().skip(1) {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", kind, version] => {
                if !version.starts_with('1') {
                    return Err(bad(&format!("unsupported PLY version {version}")));
                }
                format = Some(match *kind {
                    "ascii" => Format::Ascii,
                    "binary_little_endian" => Format::LittleEndian,
                    "binary_big_endian" => Format::BigEndian,
                    _ => return Err(bad(&format!("unknown format {kind}"))),
                });
            }
            ["element", name, count] => elements.push(Element {
                name: (*name).to_string(),
                count: count.parse().map_err(|_| bad("bad element count"))?,
                properties: Vec::new(),
            }),
            ["property", "list", count, item, name] => elements
                .last_mut()
                .ok_or_else(|| bad("a property before any element"))?
                .properties
                .push(Property::List(
                    Scalar::parse(count)?,
                    Scalar::parse(item)?,
                    (*name).to_string(),
                )),
            ["property", kind, name] => elements
                .last_mut()
                .ok_or_else(|| bad("a property before any element"))?
                .properties
                .push(Property::Scalar(Scalar::parse(kind)?, (*name).to_string())),
            _ => return Err(bad(&format!("bad header line: {line}"))),
        }
    }
    Ok(Header {
        format: format.ok_or_else(|| bad("no format line"))?,
        elements,
        body,
    })
}

/// Values of the body, one after the other, in any of the three formats.
struct Body<'a> {
    bytes: &'a [u8],
    pos: usize,
    format: Format,
}

impl Body<'_> {
    fn value(&mut self, kind: Scalar) -> io::Result<f64> {
        if self.format == Format::Ascii {
            return self.token(kind);
        }
        let n = kind.size();
        let raw = self
            .bytes
            .get(self.pos..self.pos + n)
            .ok_or_else(|| bad("truncated"))?;
        self.pos += n;
        let mut b = [0u8; 8];
        b[..n].copy_from_slice(raw);
        if self.format == Format::BigEndian {
            b[..n].reverse();
        }
        Ok(match kind {
            Scalar::I8 => f64::from(b[0] as i8),
            Scalar::U8 => f64::from(b[0]),
            Scalar::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Scalar::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Scalar::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Scalar::F64 => f64::from_le_bytes(b),
        })
    }

    /// The next whitespace-separated number of an ASCII body.
    fn token(&mut self, kind: Scalar) -> io::Result<f64> {
        let rest = &self.bytes[self.pos.min(self.bytes.len())..];
        let start = rest
            .iter()
            .position(|c| !c.is_ascii_whitespace())
            .ok_or_else(|| bad("truncated"))?;
        let len = rest[start..]
            .iter()
            .position(u8::is_ascii_whitespace)
            .unwrap_or(rest.len() - start);
        self.pos += start + len;
        let word =
            std::str::from_utf8(&rest[start..start + len]).map_err(|_| bad("not a number"))?;
        let v = if kind.is_float() {
            word.parse::<f64>().ok()
        } else {
            word.parse::<i64>().ok().map(|i| i as f64)
        };
        v.ok_or_else(|| bad(&format!("not a number: {word}")))
    }

    /// A list's items (its count first).
    fn list(&mut self, count: Scalar, item: Scalar, out: &mut Vec<f64>) -> io::Result<()> {
        let n = self.value(count)?;
        if !(n >= 0.0 && n.fract() == 0.0) {
            return Err(bad("bad list length"));
        }
        out.clear();
        for _ in 0..n as usize {
            out.push(self.value(item)?);
        }
        Ok(())
    }
}

/// What this module keeps of a PLY: the vertices' positions, normals and colours, and the
/// faces (polygons split into triangles).
struct Parsed {
    cloud: PlyCloud,
    triangles: Vec<[u32; 3]>,
}

/// The index of the scalar property named `name` in `element`.
fn index_of(element: &Element, name: &str) -> Option<usize> {
    element
        .properties
        .iter()
        .position(|p| matches!(p, Property::Scalar(_, n) if n == name))
}

/// Three scalar properties: all present or none.
fn triple(element: &Element, names: [&str; 3]) -> io::Result<Option<[usize; 3]>> {
    match names.map(|n| index_of(element, n)) {
        [Some(a), Some(b), Some(c)] => Ok(Some([a, b, c])),
        [None, None, None] => Ok(None),
        _ => Err(bad(&format!(
            "incomplete {} {} {}",
            names[0], names[1], names[2]
        ))),
    }
}

/// A colour channel: integer types as they are (clamped to 0-255), floats scaled from 0-1.
fn channel(element: &Element, index: usize, v: f64) -> u8 {
    let float = matches!(&element.properties[index], Property::Scalar(k, _) if k.is_float());
    let v = if float { v * 255.0 } else { v };
    v.round().clamp(0.0, 255.0) as u8
}

fn parse(bytes: &[u8]) -> io::Result<Parsed> {
    let h = header(bytes)?;
    let mut body = Body {
        bytes,
        pos: h.body,
        format: h.format,
    };
    let mut out = Parsed {
        cloud: PlyCloud {
            points: Vec::new(),
            normals: None,
            colors: None,
        },
        triangles: Vec::new(),
    };
    let mut seen_vertices = false;
    let mut row: Vec<f64> = Vec::new();
    let (mut list, mut other): (Vec<f64>, Vec<f64>) = (Vec::new(), Vec::new());
    for element in &h.elements {
        // Capacity from the file is capped: a corrupt count must not allocate gigabytes.
        let cap = element.count.min(bytes.len());
        match element.name.as_str() {
            "vertex" => {
                if seen_vertices {
                    return Err(bad("two vertex elements"));
                }
                seen_vertices = true;
                let xyz = triple(element, ["x", "y", "z"])?.ok_or_else(|| bad("no x y z"))?;
                let nxyz = triple(element, ["nx", "ny", "nz"])?;
                let rgb = triple(element, ["red", "green", "blue"])?;
                let c = &mut out.cloud;
                c.points.reserve(cap);
                c.normals = nxyz.map(|_| Vec::with_capacity(cap));
                c.colors = rgb.map(|_| Vec::with_capacity(cap));
                for _ in 0..element.count {
                    row.clear();
                    for p in &element.properties {
                        match p {
                            Property::Scalar(k, _) => row.push(body.value(*k)?),
                            Property::List(n, k, _) => {
                                body.list(*n, *k, &mut list)?;
                                row.push(0.0);
                            }
                        }
                    }
                    let v = |i: [usize; 3]| {
                        Vector3::new(row[i[0]] as f32, row[i[1]] as f32, row[i[2]] as f32)
                    };
                    c.points.push(v(xyz));
                    if let (Some(n), Some(i)) = (c.normals.as_mut(), nxyz) {
                        n.push(v(i));
                    }
                    if let (Some(colors), Some(i)) = (c.colors.as_mut(), rgb) {
                        colors.push(i.map(|i| channel(element, i, row[i])));
                    }
                }
            }
            "face" => {
                let Some(at) = element.properties.iter().position(|p| {
                    matches!(p, Property::List(_, _, n) if n == "vertex_indices" || n == "vertex_index")
                }) else {
                    return Err(bad("faces without vertex_indices"));
                };
                out.triangles.reserve(cap);
                let nv = out.cloud.points.len() as f64;
                for _ in 0..element.count {
                    for (i, p) in element.properties.iter().enumerate() {
                        match p {
                            Property::Scalar(k, _) => {
                                body.value(*k)?;
                            }
                            Property::List(n, k, _) if i == at => {
                                body.list(*n, *k, &mut list)?;
                                if list.len() < 3 {
                                    return Err(bad("a face with fewer than 3 vertices"));
                                }
                                if list.iter().any(|&v| !(v >= 0.0 && v < nv)) {
                                    return Err(bad("vertex index out of range"));
                                }
                                // A polygon is split as a fan from its first vertex.
                                for k in 1..list.len() - 1 {
                                    out.triangles.push([
                                        list[0] as u32,
                                        list[k] as u32,
                                        list[k + 1] as u32,
                                    ]);
                                }
                            }
                            Property::List(n, k, _) => body.list(*n, *k, &mut other)?,
                        }
                    }
                }
            }
            _ => {
                // Other elements (edges, materials, ...) are read past.
                for _ in 0..element.count {
                    for p in &element.properties {
                        match p {
                            Property::Scalar(k, _) => {
                                body.value(*k)?;
                            }
                            Property::List(n, k, _) => body.list(*n, *k, &mut list)?,
                        }
                    }
                }
            }
        }
    }
    if !seen_vertices {
        return Err(bad("no vertex element"));
    }
    Ok(out)
}

/// Read the vertices of a PLY (a point cloud, or a mesh's vertices): ASCII or binary of either
/// byte order, `x y z` of any scalar type in any property order, and where the file has them
/// `nx ny nz` and `red green blue` (integer channels as they are, float ones scaled from 0-1);
/// other properties and elements are read past.
///
/// # Errors
/// `InvalidData` for a file that is not a PLY, lacks `x y z`, or is truncated.
pub fn read_cloud_ply(path: &Path) -> io::Result<PlyCloud> {
    Ok(parse(&std::fs::read(path)?)?.cloud)
}

/// Read a PLY mesh: the vertices as [`read_cloud_ply`] reads them (normals dropped) and the
/// faces' `vertex_indices` (or `vertex_index`) lists of any integer types, polygons split into
/// triangles as a fan from their first vertex.
///
/// # Errors
/// As [`read_cloud_ply`]; `InvalidData` also for faces without an index list, with fewer than
/// three vertices, or with an index out of range.
pub fn read_mesh_ply(path: &Path) -> io::Result<PlyMesh> {
    let parsed = parse(&std::fs::read(path)?)?;
    Ok(PlyMesh {
        vertices: parsed.cloud.points,
        colors: parsed.cloud.colors,
        triangles: parsed.triangles,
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
        // No vertex element.
        std::fs::write(&mesh, b"ply\nformat ascii 1.0\nend_header\n").unwrap();
        assert!(read_cloud_ply(&mesh).is_err());
    }

    fn read_text(text: &str) -> io::Result<PlyMesh> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.ply");
        std::fs::write(&path, text).unwrap();
        read_mesh_ply(&path)
    }

    const HEAD: &str = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n\
                        property float y\nproperty float z\n";

    #[test]
    fn ascii_float_colours_scale_and_bad_files_give_errors() {
        let m = read_text(
            "ply\nformat ascii 1.0\nelement vertex 2\nproperty double z\nproperty float red\n\
             property float green\nproperty float blue\nproperty double y\nproperty double x\n\
             end_header\n3 1 0.5 0 2 1\n6 0 0 1 5 4\n",
        )
        .unwrap();
        assert_eq!(
            m.vertices,
            vec![Vector3::new(1.0, 2.0, 3.0), Vector3::new(4.0, 5.0, 6.0)]
        );
        assert_eq!(m.colors.unwrap(), vec![[255, 128, 0], [0, 0, 255]]);
        assert!(m.triangles.is_empty());
        let faces = |f: &str| {
            read_text(&format!(
                "{HEAD}element face 1\nproperty list uchar int vertex_indices\nend_header\n\
                 0 0 0\n1 0 0\n0 1 0\n{f}\n"
            ))
        };
        assert_eq!(faces("3 2 1 0").unwrap().triangles, vec![[2, 1, 0]]);
        for (face, why) in [
            ("3 0 1 3", "vertex index out of range"),
            ("2 0 1", "a face with fewer than 3 vertices"),
            ("3 0 1", "truncated"),
            ("3 0 1 x", "not a number: x"),
        ] {
            let e = faces(face).unwrap_err();
            assert_eq!(e.to_string(), why, "{face}");
        }
        for (text, why) in [
            ("plx\n", "not a PLY file"),
            ("ply\nformat ascii 1.0\nelement vertex 1\n", "no end_header"),
            ("ply\nelement vertex 0\nend_header\n", "no format line"),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty half x\nend_header\n",
                "unknown property type half",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
                "incomplete x y z",
            ),
            (
                "ply\nformat ascii 1.0\nelement vertex 1\nproperty float quality\nend_header\n1\n",
                "no x y z",
            ),
            (
                "ply\nformat binary_middle_endian 1.0\nend_header\n",
                "unknown format binary_middle_endian",
            ),
        ] {
            assert_eq!(read_text(text).unwrap_err().to_string(), why, "{text}");
        }
        // A binary body cut short.
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cut.ply");
        write_mesh_ply(&path, &[Vector3::zeros(); 3], None, &[[0, 1, 2]]).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        std::fs::write(&path, &bytes[..bytes.len() - 2]).unwrap();
        assert_eq!(read_mesh_ply(&path).unwrap_err().to_string(), "truncated");
    }
}
