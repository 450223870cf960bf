//! Measuring a reconstruction: distance of points to a ground-truth surface, and the distance
//! between two picked points snapped to the cloud.
//!
//! [`surface_error`] projects every point onto the true triangle mesh (parry3d's `TriMesh`
//! point projection on its BVH, unsigned: a point is projected to the surface even inside a
//! closed mesh) and summarises the distances (mean, median, 95th percentile, max). parry works
//! in f32 glam types: points are converted at the boundary, which limits the resolution to
//! about 1e-7 of the coordinates' magnitude (0.1 µm at 1 m). The projections run in parallel;
//! the distances are collected in input order, so the result equals the serial one.
//!
//! [`measure_distance`] snaps two picked points to their nearest cloud points (a kiddo k-d
//! tree) and returns the distance between the snapped points, with how far each pick moved.

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use nalgebra::Vector3;
use parry3d::query::PointQuery;
use parry3d::shape::TriMesh;
use rayon::prelude::*;
use serde::Serialize;

use super::MapError;
use super::octree::CloudPoint;
use crate::io::ply::PlyMesh;

/// Distances of points to a surface (m).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SurfaceError {
    /// Mean distance.
    pub mean_m: f64,
    /// Median distance.
    pub median_m: f64,
    /// 95th percentile (nearest rank).
    pub p95_m: f64,
    /// Largest distance.
    pub max_m: f64,
    /// Points measured.
    pub count: usize,
}

/// The distance of every point in `points` to the surface `truth`, summarised.
///
/// # Errors
/// [`MapError::EmptyCloud`] without points; [`MapError::BadSurface`] when `truth` has no
/// triangles or parry rejects it.
///
/// # Example
/// ```
/// use nalgebra::Vector3;
/// use reefmap::io::ply::PlyMesh;
/// use reefmap::map::surface_error;
/// let plane = PlyMesh {
///     vertices: vec![
///         Vector3::new(-1.0, -1.0, 0.0),
///         Vector3::new(1.0, -1.0, 0.0),
///         Vector3::new(1.0, 1.0, 0.0),
///         Vector3::new(-1.0, 1.0, 0.0),
///     ],
///     colors: None,
///     triangles: vec![[0, 1, 2], [0, 2, 3]],
/// };
/// let e = surface_error(&[Vector3::new(0.2, 0.1, 0.01), Vector3::new(0.0, 0.0, -0.03)], &plane)
///     .unwrap();
/// assert!((e.mean_m - 0.02).abs() < 1e-6);
/// assert!((e.max_m - 0.03).abs() < 1e-6);
/// ```
pub fn surface_error(points: &[Vector3<f64>], truth: &PlyMesh) -> Result<SurfaceError, MapError> {
    if points.is_empty() {
        return Err(MapError::EmptyCloud);
    }
    if truth.triangles.is_empty() {
        return Err(MapError::BadSurface {
            reason: "no triangles".into(),
        });
    }
    let vertices: Vec<parry3d::math::Vector> = truth
        .vertices
        .iter()
        .map(|v| parry3d::math::Vector::new(v.x, v.y, v.z))
        .collect();
    let mesh =
        TriMesh::new(vertices, truth.triangles.clone()).map_err(|e| MapError::BadSurface {
            reason: e.to_string(),
        })?;
    let mut d = distances(points, &mesh);
    d.sort_unstable_by(f64::total_cmp);
    let n = d.len();
    let median_m = if n % 2 == 1 {
        d[n / 2]
    } else {
        0.5 * (d[n / 2 - 1] + d[n / 2])
    };
    let rank = ((0.95 * n as f64).ceil() as usize).clamp(1, n) - 1;
    Ok(SurfaceError {
        mean_m: d.iter().sum::<f64>() / n as f64,
        median_m,
        p95_m: d[rank],
        max_m: d[n - 1],
        count: n,
    })
}

fn distances(points: &[Vector3<f64>], mesh: &TriMesh) -> Vec<f64> {
    points
        .par_iter()
        .map(|p| {
            let q = parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
            f64::from(mesh.distance_to_local_point(q, false))
        })
        .collect()
}

/// The distance of each point to the surface `truth` (m), in the order of `points`.
///
/// # Errors
/// As [`surface_error`].
pub fn surface_distances(points: &[Vector3<f64>], truth: &PlyMesh) -> Result<Vec<f64>, MapError> {
    if truth.triangles.is_empty() {
        return Err(MapError::BadSurface {
            reason: "no triangles".into(),
        });
    }
    let vertices: Vec<parry3d::math::Vector> = truth
        .vertices
        .iter()
        .map(|v| parry3d::math::Vector::new(v.x, v.y, v.z))
        .collect();
    let mesh =
        TriMesh::new(vertices, truth.triangles.clone()).map_err(|e| MapError::BadSurface {
            reason: e.to_string(),
        })?;
    Ok(distances(points, &mesh))
}

/// The distance between two picked points, each snapped to its nearest cloud point.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Measurement {
    /// The cloud point nearest the first pick.
    pub a_snapped: Vector3<f64>,
    /// The cloud point nearest the second pick.
    pub b_snapped: Vector3<f64>,
    /// `|a_snapped - b_snapped|` (m).
    pub distance_m: f64,
    /// How far the first pick moved to snap (m).
    pub a_offset_m: f64,
    /// How far the second pick moved to snap (m).
    pub b_offset_m: f64,
}

/// Snap `a` and `b` to their nearest points of `cloud` and measure between the snaps.
///
/// # Errors
/// [`MapError::EmptyCloud`] for a cloud without (finite) points.
pub fn measure_distance(
    cloud: &[CloudPoint],
    a: Vector3<f64>,
    b: Vector3<f64>,
) -> Result<Measurement, MapError> {
    let entries: Vec<[f32; 3]> = cloud
        .iter()
        .map(|p| p.p_in_world)
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(|p| [p.x, p.y, p.z])
        .collect();
    if entries.is_empty() {
        return Err(MapError::EmptyCloud);
    }
    let tree: ImmutableKdTree<f32, 3> =
        ImmutableKdTree::new_from_slice(&entries).map_err(|_| MapError::EmptyCloud)?;
    let snap = |q: Vector3<f64>| {
        let hit = tree
            .query(&[q.x as f32, q.y as f32, q.z as f32])
            .nearest_one::<SquaredEuclidean<f32>>()
            .execute();
        let p = entries[hit.item as usize];
        Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
    };
    let (sa, sb) = (snap(a), snap(b));
    Ok(Measurement {
        a_snapped: sa,
        b_snapped: sb,
        distance_m: (sa - sb).norm(),
        a_offset_m: (sa - a).norm(),
        b_offset_m: (sb - b).norm(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_plane(z: f32) -> PlyMesh {
        let n = 11;
        let vertices = (0..n * n)
            .map(|i| Vector3::new((i % n) as f32 * 0.1, (i / n) as f32 * 0.1, z))
            .collect();
        let mut triangles = Vec::new();
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let id = |i: usize, j: usize| (j * n + i) as u32;
                triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        PlyMesh {
            vertices,
            colors: None,
            triangles,
        }
    }

    #[test]
    fn surface_error_of_known_offsets() {
        let truth = grid_plane(0.5);
        let offsets: Vec<f64> = (1..=100).map(|i| f64::from(i) * 1e-3).collect();
        let points: Vec<Vector3<f64>> = offsets
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let s = if i % 2 == 0 { 1.0 } else { -1.0 };
                Vector3::new(0.0093 * i as f64, 0.95 - 0.009 * i as f64, 0.5 + s * o)
            })
            .collect();
        let e = surface_error(&points, &truth).unwrap();
        assert_eq!(e.count, 100);
        assert!((e.mean_m - 0.0505).abs() < 1e-6, "{e:?}");
        assert!((e.median_m - 0.0505).abs() < 1e-6);
        assert!((e.p95_m - 0.095).abs() < 1e-6);
        assert!((e.max_m - 0.1).abs() < 1e-6);
        // Beyond the border: distance to the edge.
        let out = surface_error(&[Vector3::new(1.3, 0.5, 0.9)], &truth).unwrap();
        assert!((out.max_m - 0.5).abs() < 1e-6);
        assert!(surface_error(&[], &truth).is_err());
        let empty = PlyMesh {
            vertices: vec![],
            colors: None,
            triangles: vec![],
        };
        assert!(surface_error(&points, &empty).is_err());
    }

    #[test]
    fn measure_snaps_to_the_nearest_points() {
        let cloud: Vec<CloudPoint> = (0..100)
            .map(|i| CloudPoint {
                p_in_world: Vector3::new(0.01 * i as f32, 0.0, 0.0),
                normal: Vector3::z(),
                color: [0; 3],
                weight: 1.0,
                count: 1,
            })
            .collect();
        let m = measure_distance(
            &cloud,
            Vector3::new(0.101, 0.002, 0.0),
            Vector3::new(0.702, 0.0, -0.003),
        )
        .unwrap();
        assert!((m.a_snapped - Vector3::new(0.1, 0.0, 0.0)).norm() < 1e-6);
        assert!((m.b_snapped - Vector3::new(0.7, 0.0, 0.0)).norm() < 1e-6);
        assert!((m.distance_m - 0.6).abs() < 1e-6);
        assert!((m.a_offset_m - (1e-6f64 + 4e-6).sqrt()).abs() < 1e-6);
        assert!(measure_distance(&[], Vector3::zeros(), Vector3::zeros()).is_err());
    }
}
