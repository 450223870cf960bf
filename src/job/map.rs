//! The map's policy in the job: which points of a frame join the octree, the free-space rays
//! cast through it (and when), and the final map: carved, pruned, the fused cloud, the saved
//! octree and the mesh.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use nalgebra::{Isometry3, Vector3};

use crate::io::ply::write_cloud_ply;
use crate::map::{MapPoint, Mesh, MeshParams, Octree, OctreeParams, PruneParams, extract_mesh};

/// Every this many rectified pixels (rows and columns) a frame adds a point to the map.
pub(super) const MAP_STEP_PX: usize = 4;
/// Points with a larger depth standard deviation stay out of the map (m).
pub(super) const MAP_MAX_SIGMA_Z_M: f64 = 0.025;
/// Leaves fused from fewer points are left out of the final cloud (and of the snapshots of
/// the map as it grows).
pub(super) const MIN_LEAF_COUNT: u32 = 10;
/// A frame's free-space rays are cast through the map this many frames later.
const CARVE_DELAY_FRAMES: usize = 45;
/// Every this many map points of a frame casts a free-space ray.
const CARVE_EVERY: usize = 8;

/// Free-space rays waiting to be cast: each frame's eye and its rays' ends.
pub(super) type Rays = Vec<(Vector3<f64>, Vec<Vector3<f64>>)>;

/// The empty map, centred on the start.
pub(super) fn new_octree(start: &Isometry3<f64>) -> anyhow::Result<Octree> {
    Ok(Octree::new(OctreeParams {
        center_m: start.translation.vector.into(),
        ..OctreeParams::default()
    })?)
}

/// The map as the frames come: each frame's points fused, and its free-space rays cast
/// [`CARVE_DELAY_FRAMES`] frames later (so that rays before a fish came and after it left both
/// see through it).
pub(super) struct Fusion {
    pub octree: Octree,
    rays: VecDeque<(Vector3<f64>, Vec<Vector3<f64>>)>,
}

impl Fusion {
    pub fn new(octree: Octree) -> Self {
        Self {
            octree,
            rays: VecDeque::new(),
        }
    }

    /// Fuse one frame's points seen from `eye`.
    pub fn add(&mut self, points: &[MapPoint], eye: Vector3<f64>) {
        // A subsample of the points cast free-space rays, each stopped three standard
        // deviations (along the ray) short of its point.
        let ends: Vec<Vector3<f64>> = points
            .iter()
            .step_by(CARVE_EVERY)
            .map(|p| {
                let ray = p.p_in_world - eye;
                let dir = ray / ray.norm().max(1e-9);
                let var = (dir.transpose() * p.cov_in_world * dir)[(0, 0)];
                p.p_in_world - dir * (3.0 * var.max(0.0).sqrt())
            })
            .collect();
        self.rays.push_back((eye, ends));
        self.octree.insert(points, eye);
        if self.rays.len() > CARVE_DELAY_FRAMES
            && let Some((eye, ends)) = self.rays.pop_front()
        {
            self.octree
                .carve(eye, &ends, self.octree.params().leaf_size_m);
        }
    }

    /// The octree and the rays not cast yet.
    pub fn into_parts(self) -> (Octree, Rays) {
        (self.octree, self.rays.into_iter().collect())
    }
}

/// The final map, written.
pub(super) struct FinalMap {
    /// The fused cloud's positions (`cloud.ply`).
    pub positions: Vec<nalgebra::Vector3<f32>>,
    pub mesh: Mesh,
    pub points: usize,
    pub octree_nodes: usize,
    pub mesh_triangles: usize,
    /// Time of the final map's steps, and of the mesh (ms).
    pub ms: f64,
    pub mesh_ms: f64,
}

/// Carve with the last frames' rays, prune, and write the fused cloud at the finest level
/// (`cloud.ply`), the octree (`map.octree`) and the mesh one level coarser (`mesh.ply`).
pub(super) fn finish(mut octree: Octree, rays: &Rays, out: &Path) -> anyhow::Result<FinalMap> {
    let t_map = Instant::now();
    let margin = octree.params().leaf_size_m;
    octree.carve_frames(rays, margin);
    // Leaves seen in fewer than ten frames are mismatches, marine snow, passing fish, or the
    // tails of the depth noise (a surface 1.3 cm noisy in depth spreads over three 1 cm
    // layers; the outer ones gather few, biased observations).
    octree.prune(&PruneParams {
        min_count: MIN_LEAF_COUNT,
        max_miss_ratio: 0.5,
        ..PruneParams::default()
    });
    let cloud = octree.points_at_level(octree.finest_level())?;
    let positions: Vec<nalgebra::Vector3<f32>> = cloud.iter().map(|p| p.p_in_world).collect();
    let normals: Vec<nalgebra::Vector3<f32>> = cloud.iter().map(|p| p.normal).collect();
    let colors: Vec<[u8; 3]> = cloud.iter().map(|p| p.color).collect();
    write_cloud_ply(
        &out.join("cloud.ply"),
        &positions,
        Some(&normals),
        Some(&colors),
    )?;
    octree.save(&out.join("map.octree"))?;
    let ms = t_map.elapsed().as_secs_f64() * 1e3;
    let t_mesh = Instant::now();
    let mesh = extract_mesh(
        &octree,
        octree.finest_level().saturating_sub(1),
        &MeshParams::default(),
    )?;
    mesh.write_ply(&out.join("mesh.ply"))?;
    let mesh_ms = t_mesh.elapsed().as_secs_f64() * 1e3;
    Ok(FinalMap {
        points: cloud.len(),
        octree_nodes: octree.len(),
        mesh_triangles: mesh.triangles.len(),
        positions,
        mesh,
        ms,
        mesh_ms,
    })
}
