//! Surface nets on a signed distance derived from the fused cloud at one octree level.
//!
//! # The field
//! Samples lie on the lattice `q = k s` (`s` = the level's cell size, `k` integer), only near
//! occupied cells: the corners of every cell holding a point, dilated by one cell, so the work
//! scales with the surface, not its bounding box. At a sample the signed distance is the
//! kernel-weighted mean of the distances to the tangent planes of the fused points within
//! `r = radius_cells · s`:
//! `f(q) = Σ w_i n_iᵀ (q - p_i) / Σ w_i`, `w_i = (1 - |q - p_i|² / r²)²`,
//! positive on the side the normals face (towards the cameras). A sample with no point within
//! `r` is undefined.
//!
//! # Surface nets (Gibson 1998, "Constrained elastic surface nets")
//! Every cube of 8 defined samples with a sign change gets one vertex: the mean of the zero
//! crossings on its edges (linear interpolation). Every lattice edge with a sign change whose 4
//! surrounding cubes have vertices gives a quad, split into two triangles, wound so the face
//! normal points along `+∇f` (right-handed, counter-clockwise seen from outside). Vertex
//! normals and colours are the same kernel blend of the points' normals and colours at the
//! vertex; vertices no triangle uses are dropped. A closed, fully sampled surface gives a
//! closed mesh; the borders of a patch stay open.

use std::path::Path;

use nalgebra::Vector3;
use rayon::prelude::*;

use super::MapError;
use super::octree::{CellMap, CloudPoint, Octree};
use crate::io::{obj::write_mesh_obj, ply::write_mesh_ply_with_normals};

/// Mesh extraction settings.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeshParams {
    /// Kernel radius of the signed distance, in cells of the level. Larger kernels close more
    /// holes but bridge occlusion gaps and round off relief: on the default simulated dive (level
    /// 15, 2 cm cells) 1.5 cells gave a mesh 1.3 cm from the true seabed, 2 cells 1.9 cm.
    pub radius_cells: f64,
}

impl Default for MeshParams {
    fn default() -> Self {
        Self { radius_cells: 1.5 }
    }
}

/// A triangle mesh with per-vertex normals and colours.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    /// Positions (m, world frame).
    pub vertices: Vec<Vector3<f32>>,
    /// Unit normals, one per vertex.
    pub normals: Vec<Vector3<f32>>,
    /// Colours, one per vertex.
    pub colors: Vec<[u8; 3]>,
    /// Counter-clockwise seen from the side the normals face.
    pub triangles: Vec<[u32; 3]>,
}

impl Mesh {
    /// Write binary little-endian PLY with normals and colours, atomically.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_ply(&self, path: &Path) -> std::io::Result<()> {
        write_mesh_ply_with_normals(
            path,
            &self.vertices,
            Some(&self.normals),
            Some(&self.colors),
            &self.triangles,
        )
    }

    /// Write OBJ with normals and vertex colours, atomically.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_obj(&self, path: &Path) -> std::io::Result<()> {
        write_mesh_obj(
            path,
            &self.vertices,
            Some(&self.normals),
            Some(&self.colors),
            &self.triangles,
        )
    }
}

/// The mesh of `octree` read at `level` (see the module docs).
///
/// # Errors
/// [`MapError::LevelTooDeep`]; [`MapError::InvalidParams`] for a non-positive radius.
pub fn extract_mesh(octree: &Octree, level: u32, params: &MeshParams) -> Result<Mesh, MapError> {
    let cloud = octree.points_at_level(level)?;
    mesh_from_cloud(&cloud, octree.cell_size_m(level), params)
}

type Key = [i64; 3];

fn add(k: Key, d: [i64; 3]) -> Key {
    [k[0] + d[0], k[1] + d[1], k[2] + d[2]]
}

/// Points binned by lattice cell `floor(p / s)`.
struct Field<'a> {
    cloud: &'a [CloudPoint],
    bins: CellMap<Key, Vec<u32>>,
    s: f64,
    r: f64,
}

/// The kernel blend at `q`: signed distance, normal, colour; `None` with no point within `r`.
struct Blend {
    sdf: f64,
    normal: Vector3<f64>,
    color: [f64; 3],
}

impl Field<'_> {
    fn blend(&self, q: &Vector3<f64>) -> Option<Blend> {
        let lo = ((q - Vector3::repeat(self.r)) / self.s).map(|v| v.floor() as i64);
        let hi = ((q + Vector3::repeat(self.r)) / self.s).map(|v| v.floor() as i64);
        let (mut ws, mut sdf, mut n, mut c) = (0.0, 0.0, Vector3::zeros(), [0.0; 3]);
        for x in lo.x..=hi.x {
            for y in lo.y..=hi.y {
                for z in lo.z..=hi.z {
                    let Some(bin) = self.bins.get(&[x, y, z]) else {
                        continue;
                    };
                    for &i in bin {
                        let pt = &self.cloud[i as usize];
                        let p = pt.p_in_world.cast::<f64>();
                        let d2 = (q - p).norm_squared() / (self.r * self.r);
                        if d2 >= 1.0 {
                            continue;
                        }
                        let w = (1.0 - d2) * (1.0 - d2);
                        let np = pt.normal.cast::<f64>();
                        ws += w;
                        sdf += w * np.dot(&(q - p));
                        n += w * np;
                        for (ck, pk) in c.iter_mut().zip(pt.color) {
                            *ck += w * f64::from(pk);
                        }
                    }
                }
            }
        }
        (ws > 0.0).then(|| Blend {
            sdf: sdf / ws,
            normal: if n.norm() > 0.0 { n.normalize() } else { n },
            color: c.map(|v| v / ws),
        })
    }
}

/// Surface nets on the field of `cloud` with lattice spacing `voxel_m` (module docs).
/// Deterministic: the same in parallel as in serial.
///
/// # Errors
/// [`MapError::InvalidParams`] for a non-positive voxel or radius.
pub fn mesh_from_cloud(
    cloud: &[CloudPoint],
    voxel_m: f64,
    params: &MeshParams,
) -> Result<Mesh, MapError> {
    if !(voxel_m.is_finite() && voxel_m > 0.0) {
        return Err(MapError::InvalidParams {
            reason: format!("mesh voxel {voxel_m} m must be positive"),
        });
    }
    if !(params.radius_cells.is_finite() && params.radius_cells > 0.0) {
        return Err(MapError::InvalidParams {
            reason: format!("radius_cells {} must be positive", params.radius_cells),
        });
    }
    let s = voxel_m;
    let mut bins: CellMap<Key, Vec<u32>> = CellMap::default();
    for (i, p) in cloud.iter().enumerate() {
        let p = p.p_in_world.cast::<f64>();
        if !p.iter().all(|v| v.is_finite()) {
            continue;
        }
        let k = (p / s).map(|v| v.floor() as i64);
        bins.entry([k.x, k.y, k.z]).or_default().push(i as u32);
    }
    let field = Field {
        cloud,
        bins,
        s,
        r: params.radius_cells * s,
    };
    // Samples: corners of occupied cells, dilated by one cell.
    let mut samples: Vec<Key> = field
        .bins
        .keys()
        .flat_map(|&k| {
            (-1..=2).flat_map(move |x| {
                (-1..=2).flat_map(move |y| (-1..=2).map(move |z| add(k, [x, y, z])))
            })
        })
        .collect();
    samples.sort_unstable();
    samples.dedup();
    let at = |k: &Key| Vector3::new(k[0] as f64, k[1] as f64, k[2] as f64) * s;
    let values: Vec<Option<f64>> = samples
        .par_iter()
        .map(|k| field.blend(&at(k)).map(|b| b.sdf))
        .collect();
    let sdf: CellMap<Key, f64> = samples
        .iter()
        .zip(&values)
        .filter_map(|(k, v)| v.map(|v| (*k, v)))
        .collect();

    // One vertex per cube (min corner k) with 8 defined corners and a sign change.
    const CORNERS: [[i64; 3]; 8] = [
        [0, 0, 0],
        [1, 0, 0],
        [0, 1, 0],
        [1, 1, 0],
        [0, 0, 1],
        [1, 0, 1],
        [0, 1, 1],
        [1, 1, 1],
    ];
    const EDGES: [(usize, usize); 12] = [
        (0, 1),
        (2, 3),
        (4, 5),
        (6, 7),
        (0, 2),
        (1, 3),
        (4, 6),
        (5, 7),
        (0, 4),
        (1, 5),
        (2, 6),
        (3, 7),
    ];
    let cube_vertices: Vec<Option<Vector3<f64>>> = samples
        .par_iter()
        .map(|k| {
            let mut f = [0.0; 8];
            for (c, o) in CORNERS.iter().enumerate() {
                f[c] = *sdf.get(&add(*k, *o))?;
            }
            let mut sum = Vector3::zeros();
            let mut n = 0;
            for &(a, b) in &EDGES {
                if (f[a] < 0.0) != (f[b] < 0.0) {
                    let t = f[a] / (f[a] - f[b]);
                    let pa = at(&add(*k, CORNERS[a]));
                    let pb = at(&add(*k, CORNERS[b]));
                    sum += pa + (pb - pa) * t;
                    n += 1;
                }
            }
            (n > 0).then(|| sum / f64::from(n))
        })
        .collect();
    let mut index: CellMap<Key, u32> = CellMap::default();
    let mut positions: Vec<Vector3<f64>> = Vec::new();
    for (k, v) in samples.iter().zip(&cube_vertices) {
        if let Some(v) = v {
            index.insert(*k, positions.len() as u32);
            positions.push(*v);
        }
    }

    // Quads across the lattice edges with a sign change.
    let mut triangles = Vec::new();
    for k in &samples {
        let Some(&f0) = sdf.get(k) else { continue };
        for a in 0..3 {
            let (u, v) = ((a + 1) % 3, (a + 2) % 3);
            let mut e = [0i64; 3];
            e[a] = 1;
            let Some(&f1) = sdf.get(&add(*k, e)) else {
                continue;
            };
            if (f0 < 0.0) == (f1 < 0.0) {
                continue;
            }
            let mut du = [0i64; 3];
            du[u] = -1;
            let mut dv = [0i64; 3];
            dv[v] = -1;
            let cubes = [add(add(*k, du), dv), add(*k, dv), *k, add(*k, du)];
            let ids: Option<Vec<u32>> = cubes.iter().map(|c| index.get(c).copied()).collect();
            let Some(q) = ids else { continue };
            if f0 < 0.0 {
                triangles.push([q[0], q[1], q[2]]);
                triangles.push([q[0], q[2], q[3]]);
            } else {
                triangles.push([q[0], q[2], q[1]]);
                triangles.push([q[0], q[3], q[2]]);
            }
        }
    }

    // Cubes whose quads were all cut off (a neighbour without a vertex) leave vertices that no
    // triangle uses: dropped, keeping the order of the rest.
    let mut remap = vec![u32::MAX; positions.len()];
    for t in &triangles {
        for &i in t {
            remap[i as usize] = 0;
        }
    }
    let mut used = 0u32;
    for r in &mut remap {
        if *r == 0 {
            *r = used;
            used += 1;
        }
    }
    let positions: Vec<Vector3<f64>> = positions
        .iter()
        .zip(&remap)
        .filter(|(_, r)| **r != u32::MAX)
        .map(|(p, _)| *p)
        .collect();
    for t in &mut triangles {
        *t = t.map(|i| remap[i as usize]);
    }

    let shading: Vec<(Vector3<f32>, [u8; 3])> = positions
        .par_iter()
        .map(|p| match field.blend(p) {
            Some(b) => (
                b.normal.cast::<f32>(),
                b.color.map(|c| c.round().clamp(0.0, 255.0) as u8),
            ),
            None => (Vector3::zeros(), [0; 3]),
        })
        .collect();
    Ok(Mesh {
        vertices: positions.iter().map(|p| p.cast::<f32>()).collect(),
        normals: shading.iter().map(|s| s.0).collect(),
        colors: shading.iter().map(|s| s.1).collect(),
        triangles,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::octree::{MapPoint, OctreeParams};
    use nalgebra::Matrix3;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};
    use std::collections::HashMap as Map;

    fn map_point(p: Vector3<f64>) -> MapPoint {
        MapPoint {
            p_in_world: p,
            cov_in_world: Matrix3::identity() * 1e-6,
            color: [120, 130, 140],
        }
    }

    /// Each directed edge once and its reverse once: closed, consistently wound.
    fn closed_and_consistent(mesh: &Mesh) -> bool {
        let mut edges: Map<(u32, u32), usize> = Map::new();
        for t in &mesh.triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                *edges.entry((a, b)).or_default() += 1;
            }
        }
        edges
            .iter()
            .all(|(&(a, b), &n)| n == 1 && edges.get(&(b, a)) == Some(&1))
    }

    fn every_vertex_used(mesh: &Mesh) -> bool {
        let mut used = vec![false; mesh.vertices.len()];
        for t in &mesh.triangles {
            for &i in t {
                used[i as usize] = true;
            }
        }
        used.iter().all(|&u| u) && mesh.normals.len() == used.len()
    }

    fn face_normal(mesh: &Mesh, t: &[u32; 3]) -> Vector3<f32> {
        let [a, b, c] = t.map(|i| mesh.vertices[i as usize]);
        (b - a).cross(&(c - a))
    }

    #[test]
    fn plane_mesh_lies_on_the_plane_and_faces_the_camera() {
        let mut tree = Octree::new(OctreeParams {
            leaf_size_m: 0.02,
            depth: 12,
            ..OctreeParams::default()
        })
        .unwrap();
        let z0 = 0.0123;
        let pts: Vec<MapPoint> = (0..100 * 100)
            .map(|i| {
                map_point(Vector3::new(
                    0.005 * (i % 100) as f64,
                    0.005 * (i / 100) as f64,
                    z0,
                ))
            })
            .collect();
        tree.insert(&pts, Vector3::new(0.25, 0.25, 1.6));
        let mesh = extract_mesh(&tree, tree.finest_level(), &MeshParams::default()).unwrap();
        assert!(mesh.triangles.len() > 400, "{}", mesh.triangles.len());
        for v in &mesh.vertices {
            assert!((f64::from(v.z) - z0).abs() < 0.05 * 0.02, "{v}");
        }
        for n in &mesh.normals {
            assert!(n.z > 0.99);
        }
        for t in &mesh.triangles {
            assert!(face_normal(&mesh, t).z > 0.0);
        }
        assert!(mesh.colors.iter().all(|c| *c == [120, 130, 140]));
        assert!(every_vertex_used(&mesh));
    }

    #[test]
    fn sphere_mesh_is_closed_consistent_and_on_the_sphere() {
        let voxel = 0.02;
        let mut tree = Octree::new(OctreeParams {
            leaf_size_m: voxel,
            depth: 12,
            ..OctreeParams::default()
        })
        .unwrap();
        let radius = 0.15;
        let center = Vector3::new(0.31, -0.2, 0.05);
        // A Fibonacci sphere, each point seen from outside along its normal.
        let n = 20_000;
        let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
        for i in 0..n {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let t = golden * i as f64;
            let dir = Vector3::new(r * t.cos(), r * t.sin(), z);
            tree.insert(&[map_point(center + dir * radius)], center + dir * 2.0);
        }
        // A sphere with one point per cell on average needs a kernel of 2 cells to be closed
        // (1.5 leaves pinholes where the points thin out).
        let mesh = extract_mesh(
            &tree,
            tree.finest_level(),
            &MeshParams { radius_cells: 2.0 },
        )
        .unwrap();
        assert!(mesh.triangles.len() > 1000);
        assert!(closed_and_consistent(&mesh));
        for v in &mesh.vertices {
            let d = (v.cast::<f64>() - center).norm() - radius;
            assert!(d.abs() < 0.25 * voxel, "{d}");
        }
        // Outward faces and normals.
        for t in &mesh.triangles {
            let c = mesh.vertices[t[0] as usize].cast::<f64>() - center;
            assert!(face_normal(&mesh, t).cast::<f64>().dot(&c) > 0.0);
        }
        for (v, nrm) in mesh.vertices.iter().zip(&mesh.normals) {
            let out = (v.cast::<f64>() - center).normalize();
            assert!(nrm.cast::<f64>().dot(&out) > 0.95);
        }
    }

    #[test]
    fn a_sparse_cloud_leaves_no_vertex_without_a_triangle() {
        // Thirty points scattered over 10 cm at 2 cm cells: cubes with a sign change whose
        // neighbours have no vertex give vertices that no quad reaches (kept, this test fails).
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let cloud: Vec<CloudPoint> = (0..30)
            .map(|_| CloudPoint {
                p_in_world: Vector3::new(
                    rng.random_range(0.0..0.1),
                    rng.random_range(0.0..0.1),
                    rng.random_range(0.0..0.02),
                ),
                normal: Vector3::z(),
                color: [1, 2, 3],
                weight: 1.0,
                count: 1,
            })
            .collect();
        let m = mesh_from_cloud(&cloud, 0.02, &MeshParams::default()).unwrap();
        assert!(!m.triangles.is_empty());
        assert!(every_vertex_used(&m));
    }

    #[test]
    fn bad_params_are_errors_and_an_empty_cloud_gives_an_empty_mesh() {
        assert!(mesh_from_cloud(&[], 0.0, &MeshParams::default()).is_err());
        let p = MeshParams { radius_cells: -1.0 };
        assert!(mesh_from_cloud(&[], 0.01, &p).is_err());
        let m = mesh_from_cloud(&[], 0.01, &MeshParams::default()).unwrap();
        assert!(m.vertices.is_empty() && m.triangles.is_empty());
    }
}
