//! The map stage: every frame's points fused into one sparse octree in the world frame, read at
//! any level of detail, pruned, meshed, saved and measured against a known surface.
//!
//! Data flow: a frame's [`crate::stereo::points::StereoPoint`]s, moved into the world frame
//! (`p_in_world = R p_in_rect + t`, `cov_in_world = R cov_in_rect Rᵀ`), become
//! [`MapPoint`]s and go into [`Octree::insert`] with the camera centre; the octree keeps, per
//! finest leaf, the information-weighted sum of its points (see [`octree`]). [`Octree::prune`]
//! drops isolated leaves, [`Octree::points_at_level`] reads the fused cloud (with normals) at any
//! level, [`mesh::extract_mesh`] runs surface nets on a signed distance derived from that cloud,
//! and [`measure`] scores a cloud or mesh against a ground-truth surface and measures the
//! distance between two picked points.
//!
//! Conventions: world frame z up, metres; levels count from the root (level 0, one cell
//! covering the whole volume) down to the finest leaves ([`Octree::finest_level`] = `depth`).

pub mod measure;
pub mod mesh;
pub mod octree;

pub use measure::{
    MarkerFix, Measurement, SurfaceError, locate_marker, measure_distance, surface_distances,
    surface_error,
};
pub use mesh::{Mesh, MeshParams, extract_mesh, mesh_from_cloud};
pub use octree::{
    CloudPoint, InsertStats, MapPoint, Octree, OctreeParams, PruneParams, PruneStats,
};

use std::path::PathBuf;

/// Errors of the map stage.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// Octree parameters that cannot describe a volume.
    #[error("invalid octree parameters: {reason}")]
    InvalidParams {
        /// What is wrong.
        reason: String,
    },
    /// A level deeper than the octree's leaves.
    #[error("level {level} is deeper than the finest level {finest}")]
    LevelTooDeep {
        /// The level asked for.
        level: u32,
        /// The octree's finest level (its depth).
        finest: u32,
    },
    /// A saved octree that is not one, or is damaged.
    #[error("{path}: {reason}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A ground-truth surface that cannot be used.
    #[error("ground-truth surface unusable: {reason}")]
    BadSurface {
        /// What is wrong.
        reason: String,
    },
    /// No cloud point near a pick.
    #[error("no cloud points within {radius_m} m of ({:.3}, {:.3}, {:.3})", pick[0], pick[1], pick[2])]
    NothingNearPick {
        /// The pick (m, world).
        pick: [f64; 3],
        /// The search radius (m).
        radius_m: f64,
    },
    /// No bright marker disc near a pick.
    #[error(
        "no marker (a bright disc in a dark ring) within {radius_m} m of ({:.3}, {:.3}, {:.3}) \
         (intensity contrast {contrast:.0} grey levels)",
        pick[0], pick[1], pick[2]
    )]
    NoMarker {
        /// The pick (m, world).
        pick: [f64; 3],
        /// The search radius (m).
        radius_m: f64,
        /// Bright minus dark class mean intensity (grey levels; 0 when uniform).
        contrast: f64,
    },
    /// An empty cloud where points are needed.
    #[error("the point cloud is empty")]
    EmptyCloud,
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
}
