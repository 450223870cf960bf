//! A sparse, pointer-free octree in the world frame that fuses every frame's points.
//!
//! # Layout
//! The octree covers a cube of side `leaf_size_m · 2^depth` centred on `center_m`. A point `p`
//! falls in the finest cell `i = floor((p - center) / leaf_size) + 2^(depth-1)` (per axis,
//! `0 ≤ i < 2^depth`; points outside are counted and dropped). Cells are named by the Morton
//! key of `i` (21 bits per axis at most, x in the lowest bit). Only finest leaves are stored, in
//! one hash map from key to a fixed-size [`Leaf`]: no node is boxed. The cell of a leaf at
//! level `l` (level 0 = the root, level `depth` = the leaves, see [`Octree::finest_level`]) is
//! `key >> 3 (depth - l)`; since Morton order sorts children of one cell next to each other, a
//! coarser level is read by one pass over the sorted leaves.
//!
//! # Fusion
//! A point with covariance `Σ_i` carries the information `W_i = Σ_i⁻¹`. A leaf keeps
//! `A = Σ W_i` and `b = Σ W_i (p_i - c)` relative to its centre `c` (small numbers, so f64
//! keeps full precision however many frames see it), and the fused point is the
//! information-weighted mean `p = c + A⁻¹ b` — the maximum-likelihood point under Gaussian
//! noise — with covariance `A⁻¹`. Colour is averaged with the scalar weights
//! `w_i = 3 / tr Σ_i`; the leaf also counts its observations and sums the unit directions from
//! each point to its camera, which orients normals. Sums commute, so the result does not depend
//! on insertion order beyond float rounding, and a leaf's size is fixed: memory grows with the
//! surveyed volume, not with the number of frames that see it.
//!
//! Merging children into a parent is the same sum, re-referenced to the parent's centre:
//! `b' = Σ (b_k + A_k (c_k - c'))`.
//!
//! # Normals
//! A point read at a level takes the normal of the PCA of the fused points in its
//! 27-neighbourhood at that level (the eigenvector of the smallest eigenvalue of their scatter
//! matrix), oriented towards the summed viewing direction; with fewer than 3 neighbours the
//! normal is the viewing direction itself.
//!
//! # Pruning and its limits
//! [`Octree::prune`] removes leaves with fewer than `min_neighbours` other occupied leaves whose
//! centres lie within `radius_m`, leaves seen fewer than `min_count` times, and leaves that
//! more rays saw through than `max_miss_ratio` times their observations. The misses come from
//! [`Octree::carve`] (free-space evidence): each frame casts a subsample of its rays through the
//! octree, from the camera to `margin_m` short of each measured point, and every existing leaf
//! on the way was seen through. A fish that swam on, or a mismatch floating in front of the
//! reef, is seen through by the frames after it; a surface leaf is not (its rays end on it).
//!
//! # File format (`map.octree`, little-endian)
//! `b"REEFOCT\0"`, version `u32` (= 2), `leaf_size_m f64`, `depth u32`, `center_m 3×f64`,
//! leaf count `u64`, then per leaf (sorted by key) `key u64`, `A` (xx xy xz yy yz zz) `6×f64`,
//! `b 3×f64`, `weight f64`, weighted colour sum `3×f64`, view sum `3×f64`, `count u32`,
//! `misses u32`.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::path::Path;

use nalgebra::{Isometry3, Matrix3, Point3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::MapError;
use crate::io::atomic::write_bytes_atomic;

/// Octree geometry.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OctreeParams {
    /// Side of a finest leaf (m). 1 cm: below the per-point depth noise of ~1-1.5 cm at 1.6 m,
    /// so averaging over frames, not the leaf size, limits the accuracy.
    pub leaf_size_m: f64,
    /// Levels below the root (1..=21); the volume's side is `leaf_size_m · 2^depth`
    /// (16 levels of 1 cm: 655 m).
    pub depth: u32,
    /// Centre of the volume in the world frame (m).
    pub center_m: [f64; 3],
}

impl Default for OctreeParams {
    fn default() -> Self {
        Self {
            leaf_size_m: 0.01,
            depth: 16,
            center_m: [0.0; 3],
        }
    }
}

impl OctreeParams {
    /// Check that the parameters describe a volume.
    ///
    /// # Errors
    /// [`MapError::InvalidParams`] for a non-positive or non-finite leaf size, a depth outside
    /// 1..=21 or a non-finite centre.
    pub fn validate(&self) -> Result<(), MapError> {
        let bad = |reason: String| Err(MapError::InvalidParams { reason });
        if !(self.leaf_size_m.is_finite() && self.leaf_size_m > 0.0) {
            return bad(format!(
                "leaf_size_m {} must be a positive number of metres",
                self.leaf_size_m
            ));
        }
        if !(1..=MAX_DEPTH).contains(&self.depth) {
            return bad(format!("depth {} must be in 1..={MAX_DEPTH}", self.depth));
        }
        if self.center_m.iter().any(|c| !c.is_finite()) {
            return bad("center_m must be finite".into());
        }
        Ok(())
    }
}

/// Pruning thresholds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PruneParams {
    /// Neighbourhood radius, between leaf centres (m).
    pub radius_m: f64,
    /// A leaf with fewer other occupied leaves within `radius_m` is removed.
    pub min_neighbours: usize,
    /// A leaf seen fewer times is removed (1 keeps all).
    pub min_count: u32,
    /// A leaf that more rays saw through than this times its observations is removed (a fish
    /// that swam on, a mismatch in front of the surface).
    pub max_miss_ratio: f64,
}

impl Default for PruneParams {
    fn default() -> Self {
        Self {
            radius_m: 0.025,
            min_neighbours: 4,
            min_count: 1,
            max_miss_ratio: 1.0,
        }
    }
}

/// One point of a frame, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapPoint {
    /// Position (m).
    pub p_in_world: Vector3<f64>,
    /// Covariance (m²), from the disparity error model.
    pub cov_in_world: Matrix3<f64>,
    /// Colour (gray rigs: the intensity in all three channels).
    pub color: [u8; 3],
}

impl MapPoint {
    /// A point of the rectified reference camera moved into the world:
    /// `p = T p_in_rect`, `Σ = R Σ_rect Rᵀ`.
    pub fn from_rect(
        world_from_rect: &Isometry3<f64>,
        p_in_rect: &Vector3<f64>,
        cov_in_rect: &Matrix3<f64>,
        color: [u8; 3],
    ) -> Self {
        let r = world_from_rect.rotation.to_rotation_matrix();
        Self {
            p_in_world: world_from_rect
                .transform_point(&Point3::from(*p_in_rect))
                .coords,
            cov_in_world: r.matrix() * cov_in_rect * r.matrix().transpose(),
            color,
        }
    }
}

/// A fused point read from the octree at some level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudPoint {
    /// Information-weighted mean (m).
    pub p_in_world: Vector3<f32>,
    /// Unit normal, oriented towards the cameras that saw it.
    pub normal: Vector3<f32>,
    /// Weighted mean colour.
    pub color: [u8; 3],
    /// `3 / tr(A⁻¹)`: the inverse mean variance of the fused point (1/m²).
    pub weight: f32,
    /// Observations fused into it.
    pub count: u32,
}

/// What one [`Octree::insert`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct InsertStats {
    /// Points fused.
    pub inserted: usize,
    /// Points with a non-finite position or a covariance that is not positive definite.
    pub rejected: usize,
    /// Points outside the octree's volume.
    pub outside: usize,
}

/// What one [`Octree::prune`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PruneStats {
    /// Leaves removed.
    pub removed: usize,
    /// Leaves kept.
    pub kept: usize,
}

/// The fused content of one finest leaf (fixed size, see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Leaf {
    /// `A = Σ W_i`, upper triangle xx xy xz yy yz zz.
    info: [f64; 6],
    /// `b = Σ W_i (p_i - c)`.
    info_p: [f64; 3],
    /// `Σ w_i`.
    weight: f64,
    /// `Σ w_i rgb_i`.
    color: [f64; 3],
    /// `Σ unit(eye - p_i)`.
    view: [f64; 3],
    /// Observations.
    count: u32,
    /// Rays that passed through the leaf to a surface behind it (free-space evidence).
    misses: u32,
}

impl Leaf {
    /// Observations fused into this leaf.
    pub fn count(&self) -> u32 {
        self.count
    }

    /// Rays seen through this leaf (see [`Octree::carve`]).
    pub fn misses(&self) -> u32 {
        self.misses
    }

    fn info_matrix(&self) -> Matrix3<f64> {
        let a = &self.info;
        Matrix3::new(a[0], a[1], a[2], a[1], a[3], a[4], a[2], a[4], a[5])
    }

    /// Add `other`, whose sums are relative to a centre `shift` away from this one's
    /// (`shift = c_other - c_self`).
    fn merge(&mut self, other: &Leaf, shift: &Vector3<f64>) {
        for k in 0..6 {
            self.info[k] += other.info[k];
        }
        let a_shift = other.info_matrix() * shift;
        for k in 0..3 {
            self.info_p[k] += other.info_p[k] + a_shift[k];
            self.color[k] += other.color[k];
            self.view[k] += other.view[k];
        }
        self.weight += other.weight;
        self.count += other.count;
        self.misses += other.misses;
    }
}

const MAX_DEPTH: u32 = 21;
const MAGIC: &[u8; 8] = b"REEFOCT\0";
const VERSION: u32 = 2;
const HEADER_BYTES: usize = 8 + 4 + 8 + 4 + 24 + 8;
const LEAF_BYTES: usize = 8 + 48 + 24 + 8 + 24 + 24 + 4 + 4;

/// A multiplicative hash for Morton keys (Fx-style): fast, with no random state, so the map
/// behaves the same in every run.
#[derive(Debug, Clone, Copy, Default)]
pub struct KeyHasher(u64);

impl Hasher for KeyHasher {
    fn finish(&self) -> u64 {
        self.0
    }

    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(u64::from(b));
        }
    }

    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x517c_c1b7_2722_0a95);
    }

    fn write_i64(&mut self, x: i64) {
        self.write_u64(x as u64);
    }
}

/// A hash map keyed by cell keys or coordinates, hashed with [`KeyHasher`].
pub type CellMap<K, V> = HashMap<K, V, BuildHasherDefault<KeyHasher>>;

type LeafMap = HashMap<u64, Leaf, BuildHasherDefault<KeyHasher>>;

/// The sparse octree of fused points (see the module docs).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Octree {
    params: OctreeParams,
    leaves: LeafMap,
    /// Keys of the occupied blocks of `BLOCK_LEVELS` levels above the leaves (8 cm at 1 cm
    /// leaves), so free-space rays skip empty water a block at a time.
    blocks: CellMap<u64, u32>,
}

/// Levels between a leaf and its block (a block is `2^3` leaves on a side).
const BLOCK_LEVELS: u32 = 3;

/// Spread the low 21 bits of `v` to every third bit.
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x1f_0000_0000_ffff;
    x = (x | x << 16) & 0x1f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

/// Inverse of [`spread`].
fn compact(v: u64) -> u64 {
    let mut x = v & 0x1249_2492_4924_9249;
    x = (x | x >> 2) & 0x10c3_0c30_c30c_30c3;
    x = (x | x >> 4) & 0x100f_00f0_0f00_f00f;
    x = (x | x >> 8) & 0x1f_0000_ff00_00ff;
    x = (x | x >> 16) & 0x1f_0000_0000_ffff;
    x = (x | x >> 32) & 0x1f_ffff;
    x
}

/// Morton key of cell coordinates.
pub fn morton_encode(i: [u32; 3]) -> u64 {
    spread(u64::from(i[0])) | spread(u64::from(i[1])) << 1 | spread(u64::from(i[2])) << 2
}

/// Cell coordinates of a Morton key.
pub fn morton_decode(key: u64) -> [u32; 3] {
    [
        compact(key) as u32,
        compact(key >> 1) as u32,
        compact(key >> 2) as u32,
    ]
}

impl Octree {
    /// An empty octree.
    ///
    /// # Errors
    /// [`MapError::InvalidParams`] as [`OctreeParams::validate`].
    ///
    /// # Example
    /// ```
    /// use nalgebra::{Matrix3, Vector3};
    /// use reefmap::map::{MapPoint, Octree, OctreeParams};
    /// let mut tree = Octree::new(OctreeParams::default()).unwrap();
    /// let p = MapPoint {
    ///     p_in_world: Vector3::new(0.1, 0.2, -1.0),
    ///     cov_in_world: Matrix3::identity() * 1e-4,
    ///     color: [200, 200, 200],
    /// };
    /// tree.insert(&[p, p], Vector3::new(0.0, 0.0, 0.6));
    /// assert_eq!(tree.len(), 1);
    /// ```
    pub fn new(params: OctreeParams) -> Result<Self, MapError> {
        params.validate()?;
        Ok(Self {
            params,
            leaves: LeafMap::default(),
            blocks: CellMap::default(),
        })
    }

    /// The geometry.
    pub fn params(&self) -> &OctreeParams {
        &self.params
    }

    /// Occupied finest leaves.
    pub fn len(&self) -> usize {
        self.leaves.len()
    }

    /// No leaf is occupied.
    pub fn is_empty(&self) -> bool {
        self.leaves.is_empty()
    }

    /// The level of the finest leaves (= `depth`; the root is level 0).
    pub fn finest_level(&self) -> u32 {
        self.params.depth
    }

    /// Side of a cell at `level` (m).
    pub fn cell_size_m(&self, level: u32) -> f64 {
        self.params.leaf_size_m
            * f64::from(1u32 << (self.params.depth - level.min(self.params.depth)))
    }

    /// Total observations fused.
    pub fn observations(&self) -> u64 {
        self.leaves.values().map(|l| u64::from(l.count)).sum()
    }

    /// Heap and inline memory of the octree (bytes): the hash map's capacity times its entry
    /// size plus its one control byte per slot (hashbrown's layout).
    pub fn memory_bytes(&self) -> usize {
        std::mem::size_of::<Self>()
            + self.leaves.capacity() * (std::mem::size_of::<(u64, Leaf)>() + 1)
            + self.blocks.capacity() * (std::mem::size_of::<(u64, u32)>() + 1)
    }

    /// The finest cell of `p`, `None` outside the volume.
    fn cell_of(&self, p: &Vector3<f64>) -> Option<[u32; 3]> {
        let half = f64::from(1u32 << (self.params.depth - 1));
        let n = f64::from(1u32 << (self.params.depth - 1)) * 2.0;
        let mut out = [0u32; 3];
        for k in 0..3 {
            let i = ((p[k] - self.params.center_m[k]) / self.params.leaf_size_m).floor() + half;
            if !(i >= 0.0 && i < n) {
                return None;
            }
            out[k] = i as u32;
        }
        Some(out)
    }

    /// Centre of cell `i` at `level` (m).
    fn cell_center(&self, i: [u32; 3], level: u32) -> Vector3<f64> {
        let size = self.cell_size_m(level);
        let half_cells = f64::from(1u32 << level) / 2.0;
        Vector3::from_fn(|k, _| {
            self.params.center_m[k] + (f64::from(i[k]) - half_cells + 0.5) * size
        })
    }

    /// Fuse one frame's points, seen from the camera centre `eye_in_world`.
    ///
    /// Points with a non-finite position or a covariance without a Cholesky factor are
    /// rejected, points outside the volume dropped; both are counted, neither is an error.
    pub fn insert(&mut self, points: &[MapPoint], eye_in_world: Vector3<f64>) -> InsertStats {
        let mut stats = InsertStats::default();
        let depth = self.params.depth;
        for point in points {
            let p = point.p_in_world;
            let Some(info) = information(&point.cov_in_world) else {
                stats.rejected += 1;
                continue;
            };
            if !p.iter().all(|v| v.is_finite()) {
                stats.rejected += 1;
                continue;
            }
            let Some(cell) = self.cell_of(&p) else {
                stats.outside += 1;
                continue;
            };
            let d = p - self.cell_center(cell, depth);
            let b = info * d;
            let w = 3.0 / point.cov_in_world.trace();
            let to_eye = eye_in_world - p;
            let view = if to_eye.norm() > 0.0 {
                to_eye.normalize()
            } else {
                Vector3::zeros()
            };
            let key = morton_encode(cell);
            let leaf = self.leaves.entry(key).or_insert_with(|| {
                *self.blocks.entry(key >> (3 * BLOCK_LEVELS)).or_insert(0) += 1;
                Leaf::default()
            });
            let a = [
                info[(0, 0)],
                info[(0, 1)],
                info[(0, 2)],
                info[(1, 1)],
                info[(1, 2)],
                info[(2, 2)],
            ];
            for (acc, v) in leaf.info.iter_mut().zip(a) {
                *acc += v;
            }
            for k in 0..3 {
                leaf.info_p[k] += b[k];
                leaf.color[k] += w * f64::from(point.color[k]);
                leaf.view[k] += view[k];
            }
            leaf.weight += w;
            leaf.count += 1;
            stats.inserted += 1;
        }
        stats
    }

    /// Free-space evidence: walk each ray from `eye_in_world` towards its measured `ends`,
    /// stopping `margin_m` short of it (beyond the depth noise), and count a miss in every
    /// existing leaf the ray passes through: the camera saw through it. Leaves are not created.
    /// Returns the misses counted. Carving depends on the order of the frames (a ray only
    /// carves leaves that exist when it is cast), unlike the fusion itself.
    pub fn carve(
        &mut self,
        eye_in_world: Vector3<f64>,
        ends: &[Vector3<f64>],
        margin_m: f64,
    ) -> usize {
        let hits = self.seen_through(&eye_in_world, ends, margin_m);
        self.count_misses(&hits)
    }

    /// [`Self::carve`] for many frames at once (`(eye, ends)` each), the lookups in parallel;
    /// the same counts as carving them one by one after all were inserted.
    pub fn carve_frames(
        &mut self,
        frames: &[(Vector3<f64>, Vec<Vector3<f64>>)],
        margin_m: f64,
    ) -> usize {
        let hits: Vec<Vec<u64>> = frames
            .par_iter()
            .map(|(eye, ends)| self.seen_through(eye, ends, margin_m))
            .collect();
        hits.iter().map(|h| self.count_misses(h)).sum()
    }

    fn count_misses(&mut self, keys: &[u64]) -> usize {
        let mut n = 0;
        for key in keys {
            if let Some(leaf) = self.leaves.get_mut(key) {
                leaf.misses += 1;
                n += 1;
            }
        }
        n
    }

    fn rebuild_blocks(&mut self) {
        let mut blocks = CellMap::default();
        for key in self.leaves.keys() {
            *blocks.entry(key >> (3 * BLOCK_LEVELS)).or_insert(0u32) += 1;
        }
        self.blocks = blocks;
    }

    /// The existing leaves the rays pass through (once per ray each), in ray order. The ray is
    /// sampled every leaf size; in a block without leaves it jumps to the block's far side.
    fn seen_through(
        &self,
        eye_in_world: &Vector3<f64>,
        ends: &[Vector3<f64>],
        margin_m: f64,
    ) -> Vec<u64> {
        // Leaf-sized steps: a ray crossing a leaf's corner for less than that may skip it (a
        // miss not counted, never a false one).
        let step = self.params.leaf_size_m;
        let block_m = step * f64::from(1u32 << BLOCK_LEVELS);
        let half = f64::from(1u32 << (self.params.depth - 1));
        let mut keys = Vec::new();
        for end in ends {
            let ray = end - eye_in_world;
            let length = ray.norm() - margin_m;
            if !(length > 0.0 && length.is_finite()) {
                continue;
            }
            let dir = ray / ray.norm();
            let mut last = None;
            let mut s = 0.5 * step;
            while s < length {
                let p = eye_in_world + dir * s;
                let Some(cell) = self.cell_of(&p) else {
                    s += step;
                    continue;
                };
                let key = morton_encode(cell);
                if !self.blocks.contains_key(&(key >> (3 * BLOCK_LEVELS))) {
                    // Jump past the empty block: the smallest distance to its far faces,
                    // then on by the same phase of leaf steps.
                    let mut exit = f64::INFINITY;
                    for k in 0..3 {
                        let first = (cell[k] >> BLOCK_LEVELS) << BLOCK_LEVELS;
                        let lo = (f64::from(first) - half) * step + self.params.center_m[k];
                        let hi = lo + block_m;
                        let t = if dir[k] > 1e-12 {
                            (hi - p[k]) / dir[k]
                        } else if dir[k] < -1e-12 {
                            (lo - p[k]) / dir[k]
                        } else {
                            f64::INFINITY
                        };
                        exit = exit.min(t);
                    }
                    let jump = ((exit / step).floor()).max(0.0) * step;
                    s += jump + step;
                    continue;
                }
                if last != Some(key) {
                    last = Some(key);
                    if self.leaves.contains_key(&key) {
                        keys.push(key);
                    }
                }
                s += step;
            }
        }
        keys
    }

    /// Remove isolated, rarely seen and seen-through leaves (see the module docs and
    /// [`Self::carve`]).
    pub fn prune(&mut self, params: &PruneParams) -> PruneStats {
        let reach = (params.radius_m / self.params.leaf_size_m).max(0.0);
        let r = reach.ceil() as i64;
        let offsets: Vec<[i64; 3]> = (-r..=r)
            .flat_map(|x| (-r..=r).flat_map(move |y| (-r..=r).map(move |z| [x, y, z])))
            .filter(|o| {
                *o != [0, 0, 0]
                    && ((o[0] * o[0] + o[1] * o[1] + o[2] * o[2]) as f64) <= reach * reach
            })
            .collect();
        let n = 1i64 << self.params.depth;
        let leaves = &self.leaves;
        let mut keys: Vec<u64> = leaves.keys().copied().collect();
        keys.sort_unstable();
        let remove: Vec<u64> = keys
            .par_iter()
            .filter(|key| {
                let leaf = &leaves[*key];
                if leaf.count < params.min_count {
                    return true;
                }
                if f64::from(leaf.misses) > params.max_miss_ratio * f64::from(leaf.count) {
                    return true;
                }
                let c = morton_decode(**key);
                let mut found = 0;
                for o in &offsets {
                    let q = [
                        i64::from(c[0]) + o[0],
                        i64::from(c[1]) + o[1],
                        i64::from(c[2]) + o[2],
                    ];
                    if q.iter().any(|&v| v < 0 || v >= n) {
                        continue;
                    }
                    let qk = morton_encode([q[0] as u32, q[1] as u32, q[2] as u32]);
                    if leaves.contains_key(&qk) {
                        found += 1;
                        if found >= params.min_neighbours {
                            return false;
                        }
                    }
                }
                found < params.min_neighbours
            })
            .copied()
            .collect();
        for key in &remove {
            self.leaves.remove(key);
        }
        self.rebuild_blocks();
        PruneStats {
            removed: remove.len(),
            kept: self.leaves.len(),
        }
    }

    /// The leaves sorted by key (Morton order).
    /// The fused positions of the leaves fused from at least `min_count` points, in key order:
    /// [`Self::points_at_level`]'s positions at the finest level without its normals,
    /// colours or any pruning, for a cheap look at the map while it grows (`viz.mcap`'s cloud
    /// snapshots).
    pub fn preview_positions(&self, min_count: u32) -> Vec<Vector3<f32>> {
        let depth = self.params.depth;
        self.sorted_leaves()
            .into_iter()
            .filter(|(_, leaf)| leaf.count >= min_count)
            .filter_map(|(key, leaf)| {
                let d = leaf
                    .info_matrix()
                    .cholesky()?
                    .solve(&Vector3::from(leaf.info_p));
                let p = self.cell_center(morton_decode(key), depth) + d;
                p.iter().all(|v| v.is_finite()).then(|| p.cast::<f32>())
            })
            .collect()
    }

    fn sorted_leaves(&self) -> Vec<(u64, &Leaf)> {
        let mut v: Vec<(u64, &Leaf)> = self.leaves.iter().map(|(k, l)| (*k, l)).collect();
        v.sort_unstable_by_key(|(k, _)| *k);
        v
    }

    /// The fused cells at `level`, sorted by key, each merged from its leaves (sums relative to
    /// the cell's centre).
    fn cells_at_level(&self, level: u32) -> Result<Vec<(u64, Leaf)>, MapError> {
        let depth = self.params.depth;
        if level > depth {
            return Err(MapError::LevelTooDeep {
                level,
                finest: depth,
            });
        }
        let shift = 3 * (depth - level);
        let sorted = self.sorted_leaves();
        let mut cells: Vec<(u64, Leaf)> = Vec::new();
        for (key, leaf) in sorted {
            let parent = key >> shift;
            let parent_center = self.cell_center(morton_decode(parent), level);
            let d = self.cell_center(morton_decode(key), depth) - parent_center;
            match cells.last_mut() {
                Some((k, acc)) if *k == parent => acc.merge(leaf, &d),
                _ => {
                    let mut acc = Leaf::default();
                    acc.merge(leaf, &d);
                    cells.push((parent, acc));
                }
            }
        }
        Ok(cells)
    }

    /// The fused point cloud at `level` (0 = root … [`Self::finest_level`]), coarse cells
    /// merging their leaves by information, with PCA normals (module docs). Sorted by Morton
    /// key; the same in parallel as in serial.
    ///
    /// # Errors
    /// [`MapError::LevelTooDeep`] for a level below the leaves.
    pub fn points_at_level(&self, level: u32) -> Result<Vec<CloudPoint>, MapError> {
        let cells = self.cells_at_level(level)?;
        let fused: Vec<Option<(Vector3<f64>, f64)>> = cells
            .par_iter()
            .map(|(key, cell)| {
                let a = cell.info_matrix();
                let chol = a.cholesky()?;
                let d = chol.solve(&Vector3::from(cell.info_p));
                let p = self.cell_center(morton_decode(*key), level) + d;
                let weight = 3.0 / chol.inverse().trace();
                (p.iter().all(|v| v.is_finite()) && weight.is_finite()).then_some((p, weight))
            })
            .collect();
        let index: HashMap<u64, usize, BuildHasherDefault<KeyHasher>> = cells
            .iter()
            .enumerate()
            .filter(|(i, _)| fused[*i].is_some())
            .map(|(i, (k, _))| (*k, i))
            .collect();
        let n = 1i64 << level;
        let points = cells
            .par_iter()
            .enumerate()
            .filter_map(|(i, (key, cell))| {
                let (p, weight) = fused[i]?;
                let c = morton_decode(*key);
                let mut neighbours: Vec<Vector3<f64>> = Vec::with_capacity(27);
                for dx in -1i64..=1 {
                    for dy in -1i64..=1 {
                        for dz in -1i64..=1 {
                            let q = [
                                i64::from(c[0]) + dx,
                                i64::from(c[1]) + dy,
                                i64::from(c[2]) + dz,
                            ];
                            if q.iter().any(|&v| v < 0 || v >= n) {
                                continue;
                            }
                            let qk = morton_encode([q[0] as u32, q[1] as u32, q[2] as u32]);
                            if let Some(&j) = index.get(&qk)
                                && let Some((pj, _)) = fused[j]
                            {
                                neighbours.push(pj);
                            }
                        }
                    }
                }
                let view = Vector3::from(cell.view);
                let normal = orient(pca_normal(&neighbours).unwrap_or(view), &view);
                let color = cell.color.map(|c| {
                    if cell.weight > 0.0 {
                        (c / cell.weight).round().clamp(0.0, 255.0) as u8
                    } else {
                        0
                    }
                });
                Some(CloudPoint {
                    p_in_world: p.cast::<f32>(),
                    normal: normal.cast::<f32>(),
                    color,
                    weight: weight as f32,
                    count: cell.count,
                })
            })
            .collect();
        Ok(points)
    }

    /// The file bytes (module docs).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(HEADER_BYTES + LEAF_BYTES * self.leaves.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&self.params.leaf_size_m.to_le_bytes());
        out.extend_from_slice(&self.params.depth.to_le_bytes());
        for c in self.params.center_m {
            out.extend_from_slice(&c.to_le_bytes());
        }
        out.extend_from_slice(&(self.leaves.len() as u64).to_le_bytes());
        for (key, leaf) in self.sorted_leaves() {
            out.extend_from_slice(&key.to_le_bytes());
            for v in leaf
                .info
                .iter()
                .chain(&leaf.info_p)
                .chain(std::iter::once(&leaf.weight))
                .chain(&leaf.color)
                .chain(&leaf.view)
            {
                out.extend_from_slice(&v.to_le_bytes());
            }
            out.extend_from_slice(&leaf.count.to_le_bytes());
            out.extend_from_slice(&leaf.misses.to_le_bytes());
        }
        out
    }

    /// Parse [`Self::to_bytes`]; `path` only names the source in errors.
    ///
    /// # Errors
    /// [`MapError::BadFile`]: bad magic, unsupported version, invalid parameters, truncated
    /// data, a leaf count that does not match the length, a key outside the volume, a duplicate
    /// key or a non-finite value.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, MapError> {
        let bad = |reason: String| MapError::BadFile {
            path: path.to_path_buf(),
            reason,
        };
        if bytes.len() < 8 || &bytes[..8] != MAGIC {
            return Err(bad("not a reefmap octree (bad magic)".into()));
        }
        if bytes.len() < HEADER_BYTES {
            return Err(bad(format!(
                "truncated header ({} of {HEADER_BYTES} bytes)",
                bytes.len()
            )));
        }
        let mut r = Reader { bytes, pos: 8 };
        let version = r.u32();
        if version != VERSION {
            return Err(bad(format!(
                "unsupported octree version {version} (this build reads {VERSION})"
            )));
        }
        let leaf_size_m = r.f64();
        let depth = r.u32();
        let center_m = [r.f64(), r.f64(), r.f64()];
        let params = OctreeParams {
            leaf_size_m,
            depth,
            center_m,
        };
        params.validate().map_err(|e| bad(e.to_string()))?;
        let count = r.u64();
        let expected = (count as u128) * LEAF_BYTES as u128 + HEADER_BYTES as u128;
        if (bytes.len() as u128) < expected {
            return Err(bad(format!(
                "truncated: {count} leaves need {expected} bytes, the file has {}",
                bytes.len()
            )));
        }
        if (bytes.len() as u128) > expected {
            return Err(bad(format!(
                "leaf count {count} does not match the file length ({} bytes, expected \
                 {expected})",
                bytes.len()
            )));
        }
        let count = count as usize;
        let mut leaves = LeafMap::with_capacity_and_hasher(count, Default::default());
        for _ in 0..count {
            let key = r.u64();
            if depth < MAX_DEPTH && key >> (3 * depth) != 0 || key >> 63 != 0 {
                return Err(bad(format!(
                    "leaf key {key} outside a depth-{depth} octree"
                )));
            }
            let mut vals = [0.0f64; 16];
            for v in &mut vals {
                *v = r.f64();
            }
            if vals.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("leaf {key} holds a non-finite value")));
            }
            let leaf = Leaf {
                info: [vals[0], vals[1], vals[2], vals[3], vals[4], vals[5]],
                info_p: [vals[6], vals[7], vals[8]],
                weight: vals[9],
                color: [vals[10], vals[11], vals[12]],
                view: [vals[13], vals[14], vals[15]],
                count: r.u32(),
                misses: r.u32(),
            };
            if leaves.insert(key, leaf).is_some() {
                return Err(bad(format!("leaf key {key} appears twice")));
            }
        }
        let mut tree = Self {
            params,
            leaves,
            blocks: CellMap::default(),
        };
        tree.rebuild_blocks();
        Ok(tree)
    }

    /// Write the octree to `path` atomically (module docs for the format).
    ///
    /// # Errors
    /// [`MapError::Io`].
    pub fn save(&self, path: &Path) -> Result<(), MapError> {
        write_bytes_atomic(path, &self.to_bytes()).map_err(|source| MapError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Read an octree written by [`Self::save`].
    ///
    /// # Errors
    /// [`MapError::Io`] when the file cannot be read, [`MapError::BadFile`] as
    /// [`Self::from_bytes`].
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let bytes = std::fs::read(path).map_err(|source| MapError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }
}

/// Little-endian reads from a buffer whose length was checked before.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        if let Some(src) = self.bytes.get(self.pos..self.pos + N) {
            out.copy_from_slice(src);
        }
        self.pos += N;
        out
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
}

/// `Σ⁻¹` of a symmetric positive-definite covariance, `None` otherwise.
fn information(cov: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if !cov.iter().all(|v| v.is_finite()) {
        return None;
    }
    let sym = (cov + cov.transpose()) * 0.5;
    let inv = sym.cholesky()?.inverse();
    let inv = (inv + inv.transpose()) * 0.5;
    inv.iter().all(|v| v.is_finite()).then_some(inv)
}

/// Normal of the best-fit plane of `points` (PCA), `None` for fewer than 3 points.
fn pca_normal(points: &[Vector3<f64>]) -> Option<Vector3<f64>> {
    if points.len() < 3 {
        return None;
    }
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let scatter = points
        .iter()
        .map(|p| (p - mean) * (p - mean).transpose())
        .sum::<Matrix3<f64>>();
    let eig = SymmetricEigen::new(scatter);
    let i = eig.eigenvalues.imin();
    let n = eig.eigenvectors.column(i).into_owned();
    (n.norm() > 0.0).then(|| n.normalize())
}

/// `n` flipped to face `view`, unit length (or zero when both are zero).
fn orient(n: Vector3<f64>, view: &Vector3<f64>) -> Vector3<f64> {
    let n = if n.norm() > 0.0 { n.normalize() } else { n };
    if n.dot(view) < 0.0 { -n } else { n }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use proptest::test_runner::{Config, RngAlgorithm, TestRng, TestRunner};

    fn point(x: f64, y: f64, z: f64, sigma: f64) -> MapPoint {
        MapPoint {
            p_in_world: Vector3::new(x, y, z),
            cov_in_world: Matrix3::identity() * sigma * sigma,
            color: [100, 150, 200],
        }
    }

    #[test]
    fn morton_round_trip() {
        for i in [
            [0, 0, 0],
            [1, 2, 3],
            [0x1f_ffff, 5, 0x10_0000],
            [65535, 1, 32768],
        ] {
            assert_eq!(morton_decode(morton_encode(i)), i);
        }
        assert_eq!(morton_encode([1, 0, 0]), 1);
        assert_eq!(morton_encode([0, 1, 0]), 2);
        assert_eq!(morton_encode([0, 0, 1]), 4);
    }

    #[test]
    fn fuses_by_information() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        // Two points in one leaf, the second 4 times as precise in z.
        let mut a = point(0.001, 0.002, 0.003, 0.01);
        let mut b = point(0.001, 0.002, 0.008, 0.01);
        a.cov_in_world[(2, 2)] = 4e-4;
        b.cov_in_world[(2, 2)] = 1e-4;
        a.color = [0, 0, 0];
        b.color = [255, 255, 255];
        let stats = tree.insert(&[a, b], Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(stats.inserted, 2);
        let cloud = tree.points_at_level(tree.finest_level()).unwrap();
        assert_eq!(cloud.len(), 1);
        let p = cloud[0].p_in_world;
        assert!(
            (p.z - (0.003 * 0.25 + 0.008 * 1.0) / 1.25).abs() < 1e-6,
            "{p}"
        );
        assert!((p.x - 0.001).abs() < 1e-7);
        assert_eq!(cloud[0].count, 2);
        assert!(cloud[0].normal.z > 0.99);
        // Scalar colour weights 3/tr: 1/(2e-4+4e-4) vs 1/(2e-4+1e-4): white weighs 2/3.
        assert_eq!(cloud[0].color, [170, 170, 170]);
    }

    #[test]
    fn preview_positions_are_the_finest_clouds_positions() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        let pts: Vec<MapPoint> = (0..40)
            .map(|i| {
                point(
                    0.013 * f64::from(i % 7),
                    0.021 * f64::from(i),
                    0.004 * f64::from(i % 3),
                    0.01,
                )
            })
            .collect();
        tree.insert(&pts, Vector3::new(0.0, 0.0, 1.0));
        tree.insert(&pts[..10], Vector3::new(0.0, 0.1, 1.0));
        let cloud = tree.points_at_level(tree.finest_level()).unwrap();
        let positions: Vec<Vector3<f32>> = cloud.iter().map(|p| p.p_in_world).collect();
        assert_eq!(tree.preview_positions(0), positions);
        let twice: Vec<Vector3<f32>> = cloud
            .iter()
            .filter(|p| p.count >= 2)
            .map(|p| p.p_in_world)
            .collect();
        assert!(!twice.is_empty() && twice.len() < positions.len());
        assert_eq!(tree.preview_positions(2), twice);
    }

    #[test]
    fn rejects_bad_points_and_counts_outside() {
        let mut tree = Octree::new(OctreeParams {
            depth: 4,
            ..OctreeParams::default()
        })
        .unwrap();
        let mut singular = point(0.0, 0.0, 0.0, 0.01);
        singular.cov_in_world[(2, 2)] = 0.0;
        let nan = point(f64::NAN, 0.0, 0.0, 0.01);
        let far = point(1.0, 0.0, 0.0, 0.01);
        let stats = tree.insert(&[singular, nan, far], Vector3::zeros());
        assert_eq!(
            stats,
            InsertStats {
                inserted: 0,
                rejected: 2,
                outside: 1
            }
        );
        assert!(tree.is_empty());
        assert!(
            Octree::new(OctreeParams {
                leaf_size_m: 0.0,
                ..OctreeParams::default()
            })
            .is_err()
        );
    }

    #[test]
    fn memory_is_flat_when_the_same_area_is_seen_again() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        let frame: Vec<MapPoint> = (0..2500)
            .map(|i| point(0.01 * (i % 50) as f64, 0.01 * (i / 50) as f64, 0.0, 0.01))
            .collect();
        tree.insert(&frame, Vector3::new(0.0, 0.0, 1.6));
        let (len, mem) = (tree.len(), tree.memory_bytes());
        for _ in 0..50 {
            tree.insert(&frame, Vector3::new(0.0, 0.0, 1.6));
        }
        assert_eq!(tree.len(), len);
        assert_eq!(tree.memory_bytes(), mem);
        assert_eq!(tree.observations(), 51 * 2500);
    }

    #[test]
    fn prune_removes_an_isolated_point_and_keeps_a_cluster() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        let mut pts = Vec::new();
        for i in 0..10 {
            for j in 0..10 {
                pts.push(point(
                    0.01 * i as f64 + 0.005,
                    0.01 * j as f64 + 0.005,
                    0.0,
                    0.01,
                ));
            }
        }
        pts.push(point(0.5, 0.5, 0.5, 0.01));
        tree.insert(&pts, Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(tree.len(), 101);
        let stats = tree.prune(&PruneParams::default());
        assert_eq!(
            stats,
            PruneStats {
                removed: 1,
                kept: 100
            }
        );
        assert!(
            tree.points_at_level(tree.finest_level())
                .unwrap()
                .iter()
                .all(|p| p.p_in_world.z.abs() < 1e-6)
        );
    }

    #[test]
    fn carving_removes_what_later_frames_see_through_and_keeps_the_floor() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        let grid = |z: f64, x0: f64, n: usize| -> Vec<MapPoint> {
            (0..n * n)
                .map(|k| {
                    point(
                        x0 + 0.01 * (k % n) as f64 + 0.005,
                        x0 + 0.01 * (k / n) as f64 + 0.005,
                        z,
                        0.003,
                    )
                })
                .collect()
        };
        let eye = Vector3::new(0.2, 0.2, 1.6);
        // A floor at z = 0 and a "fish" patch at z = 0.5, under the camera, seen in two frames.
        let floor = grid(0.005, 0.0, 40);
        let fish = grid(0.505, 0.17, 6);
        for _ in 0..2 {
            tree.insert(&floor, eye);
            tree.insert(&fish, eye);
        }
        // The fish swims on: five frames see the floor through where it was.
        let ends: Vec<Vector3<f64>> = floor.iter().map(|p| p.p_in_world).collect();
        for _ in 0..5 {
            assert!(tree.carve(eye, &ends, 0.04) > 0);
            tree.insert(&floor, eye);
        }
        let before = tree.len();
        tree.prune(&PruneParams::default());
        let points = tree.points_at_level(tree.finest_level()).unwrap();
        assert_eq!(before - tree.len(), 36, "the fish's 36 leaves go");
        assert!(points.iter().all(|p| p.p_in_world.z.abs() < 0.01));
        assert_eq!(points.len(), 1600, "the floor stays");
    }

    #[test]
    fn block_skipping_rays_see_the_same_leaves_as_plain_stepping() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(3);
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        // Sparse clumps of leaves in a 1 m box.
        let mut pts = Vec::new();
        for _ in 0..40 {
            let c = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(0.0..0.6),
            );
            for _ in 0..30 {
                let d = Vector3::new(
                    rng.random_range(-0.03..0.03),
                    rng.random_range(-0.03..0.03),
                    rng.random_range(-0.03..0.03),
                );
                let p = c + d;
                pts.push(point(p.x, p.y, p.z, 0.003));
            }
        }
        tree.insert(&pts, Vector3::new(0.0, 0.0, 1.6));
        let eye = Vector3::new(0.05, -0.02, 1.6);
        let ends: Vec<Vector3<f64>> = (0..2000)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-0.7..0.7),
                    rng.random_range(-0.7..0.7),
                    rng.random_range(-0.1..0.2),
                )
            })
            .collect();
        // The slow reference: a lookup at every step.
        let step = tree.params.leaf_size_m;
        let mut reference = Vec::new();
        for end in &ends {
            let ray = end - eye;
            let length = ray.norm() - 0.01;
            let dir = ray / ray.norm();
            let mut last = None;
            let mut s = 0.5 * step;
            while s < length {
                if let Some(cell) = tree.cell_of(&(eye + dir * s)) {
                    let key = morton_encode(cell);
                    if last != Some(key) {
                        last = Some(key);
                        if tree.leaves.contains_key(&key) {
                            reference.push(key);
                        }
                    }
                }
                s += step;
            }
        }
        let fast = tree.seen_through(&eye, &ends, 0.01);
        assert!(reference.len() > 100, "{} hits", reference.len());
        assert_eq!(fast, reference);
    }

    #[test]
    fn coarse_levels_merge_children() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        let pts: Vec<MapPoint> = (0..64)
            .map(|i| {
                point(
                    0.01 * (i % 8) as f64 + 0.005,
                    0.01 * (i / 8) as f64 + 0.005,
                    0.0301,
                    0.01,
                )
            })
            .collect();
        tree.insert(&pts, Vector3::new(0.0, 0.0, 1.0));
        let finest = tree.finest_level();
        assert_eq!(tree.points_at_level(finest).unwrap().len(), 64);
        let coarse = tree.points_at_level(finest - 3).unwrap();
        assert_eq!(coarse.len(), 1);
        assert_eq!(coarse[0].count, 64);
        assert!((coarse[0].p_in_world - Vector3::new(0.04, 0.04, 0.0301)).norm() < 1e-6);
        assert_eq!(tree.points_at_level(0).unwrap().len(), 1);
        assert!(matches!(
            tree.points_at_level(finest + 1),
            Err(MapError::LevelTooDeep { .. })
        ));
    }

    #[test]
    fn pca_normals_of_a_tilted_plane_face_the_camera() {
        let mut tree = Octree::new(OctreeParams::default()).unwrap();
        let n = Vector3::new(0.3, -0.2, 1.0).normalize();
        let u = n.cross(&Vector3::x()).normalize();
        let v = n.cross(&u);
        let pts: Vec<MapPoint> = (0..900)
            .map(|i| {
                let p = u * (0.005 * (i % 30) as f64) + v * (0.005 * (i / 30) as f64);
                point(p.x, p.y, p.z, 0.001)
            })
            .collect();
        tree.insert(&pts, Vector3::new(0.0, 0.0, 2.0));
        let cloud = tree.points_at_level(tree.finest_level()).unwrap();
        let good = cloud
            .iter()
            .filter(|p| p.normal.cast::<f64>().dot(&n) > 0.98)
            .count();
        assert!(
            good as f64 > 0.9 * cloud.len() as f64,
            "{good} of {}",
            cloud.len()
        );
    }

    #[test]
    fn save_load_round_trip_is_exact_and_damage_is_reported() {
        let mut tree = Octree::new(OctreeParams {
            center_m: [1.0, -2.0, 0.5],
            ..OctreeParams::default()
        })
        .unwrap();
        let pts: Vec<MapPoint> = (0..500)
            .map(|i| point(1.0 + 0.0037 * i as f64, -2.0 + 0.001 * i as f64, 0.3, 0.012))
            .collect();
        tree.insert(&pts, Vector3::new(1.0, -2.0, 2.0));
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("map.octree");
        tree.save(&path).unwrap();
        let back = Octree::load(&path).unwrap();
        assert_eq!(back, tree);
        let bytes = tree.to_bytes();
        let err = |b: &[u8]| Octree::from_bytes(b, &path).unwrap_err().to_string();
        assert!(err(b"PLY\nnope").contains("bad magic"));
        let mut v = bytes.clone();
        v[8] = 9;
        assert!(err(&v).contains("unsupported octree version 9"));
        assert!(err(&bytes[..bytes.len() - 3]).contains("truncated"));
        assert!(err(&bytes[..20]).contains("truncated header"));
        let mut longer = bytes.clone();
        longer.extend_from_slice(&[0; LEAF_BYTES]);
        assert!(err(&longer).contains("does not match"));
        assert!(err(&longer).contains("map.octree"));
    }

    #[test]
    fn fusion_does_not_depend_on_insertion_order() {
        let mut runner = TestRunner::new_with_rng(
            Config {
                cases: 32,
                ..Config::default()
            },
            TestRng::from_seed(RngAlgorithm::ChaCha, &[7; 32]),
        );
        let strategy = (
            proptest::collection::vec(
                (
                    -0.05f64..0.05,
                    -0.05f64..0.05,
                    -0.05f64..0.05,
                    1e-3f64..2e-2,
                    -0.5f64..0.5,
                    0u8..=255,
                ),
                1..200,
            ),
            any::<u64>(),
            1usize..8,
        );
        runner
            .run(&strategy, |(raw, seed, chunks)| {
                let pts: Vec<MapPoint> = raw
                    .iter()
                    .map(|&(x, y, z, s, c, g)| {
                        let l = Matrix3::new(s, 0.0, 0.0, c * s, s, 0.0, 0.0, c * s, 3.0 * s);
                        MapPoint {
                            p_in_world: Vector3::new(x, y, z),
                            cov_in_world: l * l.transpose(),
                            color: [g, g / 2, 255 - g],
                        }
                    })
                    .collect();
                let eye = Vector3::new(0.0, 0.0, 1.0);
                let mut a = Octree::new(OctreeParams::default()).unwrap();
                a.insert(&pts, eye);
                // A seeded shuffle, inserted in several frames.
                let mut order: Vec<usize> = (0..pts.len()).collect();
                let mut state = seed | 1;
                for i in (1..order.len()).rev() {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    order.swap(i, (state % (i as u64 + 1)) as usize);
                }
                let shuffled: Vec<MapPoint> = order.iter().map(|&i| pts[i]).collect();
                let mut b = Octree::new(OctreeParams::default()).unwrap();
                for chunk in shuffled.chunks(shuffled.len().div_ceil(chunks)) {
                    b.insert(chunk, eye);
                }
                prop_assert_eq!(a.len(), b.len());
                for level in [a.finest_level(), a.finest_level() - 2] {
                    let ca = a.points_at_level(level).unwrap();
                    let cb = b.points_at_level(level).unwrap();
                    prop_assert_eq!(ca.len(), cb.len());
                    for (p, q) in ca.iter().zip(&cb) {
                        prop_assert!((p.p_in_world - q.p_in_world).norm() < 1e-6);
                        prop_assert!(p.normal.dot(&q.normal) > 0.9999);
                        prop_assert_eq!(p.count, q.count);
                        prop_assert!((p.weight - q.weight).abs() <= 1e-4 * p.weight);
                        for k in 0..3 {
                            prop_assert!(
                                (i16::from(p.color[k]) - i16::from(q.color[k])).abs() <= 1
                            );
                        }
                    }
                }
                Ok(())
            })
            .unwrap();
    }
}
