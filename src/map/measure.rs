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
//!
//! [`locate_marker`] refines a rough pick to the centre of a survey marker: a bright disc inside
//! a dark ring (the simulator's `--markers`, or a printed target), as seen in the cloud's
//! intensity (the mean of each point's colour channels). Among the points within `radius_m` of
//! the current centre `c` (the neighbourhood) and within `2 radius_m` (the context):
//! 1. three-class Otsu thresholds `t1 < t2` on their intensities (256 bins; the pair that
//!    maximises the between-class variance `sum_k w_k (m_k - m)^2`: dark ring, ground, disc),
//!    the brightest and darkest class means differing by at least [`MIN_MARKER_CONTRAST`] grey
//!    levels, else there is no marker; `t = t2` separates the disc from the ground, which may be
//!    nearly as bright under a strong lamp;
//! 2. the bright points (`I >= t`) of the context are split into connected blobs, two points
//!    being linked when closer than `2 s`, `s` the median nearest-neighbour spacing of the
//!    context (about 7 mm for the fused 1 cm octree leaves of `reefmap process`), so the dark
//!    ring cuts the disc off from bright ground around it;
//! 3. the marker is the heaviest blob whose centre lies within `radius_m` of `c` and that stays
//!    clear of the context's rim (no point within `2 s` of the sphere `|p - c| = 2 radius_m`:
//!    bright ground that runs out of the context is not a marker), its centre the weighted
//!    centroid `sum w_i p_i / sum w_i`, `w_i = I_i - t + 1` (points near the disc's edge,
//!    partly dark, count less: sub-point precision for a symmetric disc).
//!
//! The search runs twice, the second time about the first centre (so the neighbourhood is
//! centred on the disc). Limits: the pick must be within `radius_m` of the true centre, and the
//! disc should fill a good part of the neighbourhood (a 3 cm disc: `radius_m` of 4-8 cm), for
//! the thresholds are drawn from it; the centroid of a disc draped over a curved surface lies
//! off the surface by its sagitta (0.5 mm for a 3 cm disc on a 1 m radius of curvature).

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
    let mut d = surface_distances(points, truth)?;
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
    Ok(points
        .par_iter()
        .map(|p| {
            let q = parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
            f64::from(mesh.distance_to_local_point(q, false))
        })
        .collect())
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

/// Least difference between the mean intensities of the dark and the bright class (grey levels
/// of 255) for [`locate_marker`] to see a marker.
pub const MIN_MARKER_CONTRAST: f64 = 30.0;

/// A survey marker found by [`locate_marker`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MarkerFix {
    /// The marker's centre: the weighted centroid of its bright disc (m, world).
    pub centre_in_world: Vector3<f64>,
    /// Points of the bright disc.
    pub points: usize,
    /// `|centre - pick|` (m).
    pub offset_m: f64,
    /// Mean intensity of the bright class minus the dark class (grey levels).
    pub contrast: f64,
}

/// Three-class Otsu thresholds of `values` (0..=255): the bin edges `t1 < t2` that maximise
/// the between-class variance `sum_k w_k m_k^2` (the total mean being fixed), and the
/// difference of the brightest and the darkest class means; `None` with fewer than three
/// distinct bins.
fn otsu3(values: &[f64]) -> Option<(f64, f64, f64)> {
    let mut hist = [0.0f64; 256];
    for &v in values {
        hist[v.clamp(0.0, 255.0) as usize] += 1.0;
    }
    // Prefix sums of counts and intensity sums: class [a, b) has w = W[b] - W[a].
    let (mut w, mut s) = ([0.0f64; 257], [0.0f64; 257]);
    for i in 0..256 {
        w[i + 1] = w[i] + hist[i];
        s[i + 1] = s[i] + hist[i] * i as f64;
    }
    let class = |a: usize, b: usize| (w[b] - w[a], s[b] - s[a]);
    let mut best: Option<(f64, usize, usize)> = None;
    for t1 in 1..255 {
        let (w0, s0) = class(0, t1);
        if w0 == 0.0 {
            continue;
        }
        for t2 in t1 + 1..256 {
            let ((w1, s1), (w2, s2)) = (class(t1, t2), class(t2, 256));
            if w1 == 0.0 || w2 == 0.0 {
                continue;
            }
            let between = s0 * s0 / w0 + s1 * s1 / w1 + s2 * s2 / w2;
            if best.is_none_or(|b| between > b.0) {
                best = Some((between, t1, t2));
            }
        }
    }
    best.map(|(_, t1, t2)| {
        let ((w0, s0), (w2, s2)) = (class(0, t1), class(t2, 256));
        (t1 as f64, t2 as f64, s2 / w2 - s0 / w0)
    })
}

/// One pass of [`locate_marker`] about `centre`: the heaviest bright blob clear of the rim.
fn marker_pass(
    cloud: &[CloudPoint],
    centre: Vector3<f64>,
    radius_m: f64,
) -> Result<(Vector3<f64>, usize, f64), MapError> {
    let no_marker = |contrast: f64| MapError::NoMarker {
        pick: [centre.x, centre.y, centre.z],
        radius_m,
        contrast,
    };
    // The context (twice the radius) for tracing blobs; the neighbourhood for the statistics.
    let context = 2.0 * radius_m;
    let near: Vec<(Vector3<f64>, f64)> = cloud
        .iter()
        .map(|p| (p.p_in_world.cast::<f64>(), p))
        .filter(|(q, _)| q.iter().all(|v| v.is_finite()) && (q - centre).norm() <= context)
        .map(|(q, p)| {
            let i = p.color.iter().map(|&c| f64::from(c)).sum::<f64>() / 3.0;
            (q, i)
        })
        .collect();
    let inner: Vec<usize> = (0..near.len())
        .filter(|&i| (near[i].0 - centre).norm() <= radius_m)
        .collect();
    if inner.is_empty() {
        return Err(MapError::NothingNearPick {
            pick: [centre.x, centre.y, centre.z],
            radius_m,
        });
    }
    let intensities: Vec<f64> = inner.iter().map(|&i| near[i].1).collect();
    let (_, t, contrast) = otsu3(&intensities).ok_or_else(|| no_marker(0.0))?;
    if contrast < MIN_MARKER_CONTRAST || inner.len() < 4 {
        return Err(no_marker(contrast));
    }
    // Link distance from the median nearest-neighbour spacing.
    let mut spacing: Vec<f64> = near
        .iter()
        .enumerate()
        .map(|(i, a)| {
            near.iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, b)| (a.0 - b.0).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    spacing.sort_unstable_by(f64::total_cmp);
    let link = 2.0 * spacing[spacing.len() / 2];
    let bright: Vec<usize> = (0..near.len()).filter(|&i| near[i].1 >= t).collect();
    // Connected blobs of bright points (flood fill; the neighbourhood is small).
    let mut blob = vec![usize::MAX; bright.len()];
    let mut best: Option<(f64, Vector3<f64>, usize)> = None;
    for seed in 0..bright.len() {
        if blob[seed] != usize::MAX {
            continue;
        }
        blob[seed] = seed;
        let mut stack = vec![seed];
        let mut members = Vec::new();
        while let Some(k) = stack.pop() {
            members.push(k);
            for (m, id) in blob.iter_mut().enumerate() {
                if *id == usize::MAX && (near[bright[k]].0 - near[bright[m]].0).norm() < link {
                    *id = seed;
                    stack.push(m);
                }
            }
        }
        let on_rim = members
            .iter()
            .any(|&k| (near[bright[k]].0 - centre).norm() > context - link);
        if on_rim {
            continue;
        }
        let (mut weight, mut sum) = (0.0, Vector3::zeros());
        for &k in &members {
            let (p, i) = near[bright[k]];
            weight += i - t + 1.0;
            sum += p * (i - t + 1.0);
        }
        let within = weight > 0.0 && (sum / weight - centre).norm() <= radius_m;
        if within && best.is_none_or(|b| weight > b.0) {
            best = Some((weight, sum / weight, members.len()));
        }
    }
    let (_, found, points) = best.ok_or_else(|| no_marker(contrast))?;
    Ok((found, points, contrast))
}

/// The centre of the survey marker (a bright disc in a dark ring) near `pick`: the method of
/// the module docs, run about `pick` and again about its result.
///
/// # Errors
/// [`MapError::NothingNearPick`] when no cloud point lies within `radius_m` of the pick (or of
/// the first estimate); [`MapError::NoMarker`] when the neighbourhood has too little contrast
/// or no bright blob clear of its rim; [`MapError::InvalidParams`] for a non-finite pick or a
/// non-positive radius.
///
/// # Example
/// ```
/// use nalgebra::Vector3;
/// use reefmap::map::{CloudPoint, locate_marker};
/// // A gray plane on a 1 cm grid with a white disc of radius 3 cm in a black ring to 4.5 cm.
/// let mut cloud = Vec::new();
/// for j in -15..=15 {
///     for i in -15..=15 {
///         let p = Vector3::new(i as f32 * 0.01, j as f32 * 0.01, 0.0);
///         let r = p.norm();
///         let v = if r < 0.03 { 240 } else if r < 0.045 { 10 } else { 120 };
///         cloud.push(CloudPoint { p_in_world: p, normal: Vector3::z(), color: [v; 3], weight: 1.0, count: 1 });
///     }
/// }
/// let fix = locate_marker(&cloud, Vector3::new(0.02, 0.0, 0.0), 0.06).unwrap();
/// assert!(fix.centre_in_world.norm() < 0.005);
/// ```
pub fn locate_marker(
    cloud: &[CloudPoint],
    pick: Vector3<f64>,
    radius_m: f64,
) -> Result<MarkerFix, MapError> {
    if !(pick.iter().all(|v| v.is_finite()) && radius_m.is_finite() && radius_m > 0.0) {
        return Err(MapError::InvalidParams {
            reason: format!(
                "marker pick ({}, {}, {}) with radius {radius_m} m: need a finite pick and a \
                 positive radius",
                pick.x, pick.y, pick.z
            ),
        });
    }
    let (first, _, _) = marker_pass(cloud, pick, radius_m)?;
    let (centre, points, contrast) = marker_pass(cloud, first, radius_m)?;
    Ok(MarkerFix {
        centre_in_world: centre,
        points,
        offset_m: (centre - pick).norm(),
        contrast,
    })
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

    /// A tilted gray plane sampled on a jittered 1 cm grid (seeded) with a marker centred at
    /// `centre`: intensity 235 inside 3 cm, 12 in the ring to 4.5 cm, 100..140 ground, each
    /// point's intensity the mean over its 1 cm cell (as fused octree leaves blur it).
    fn marker_cloud(centre: Vector3<f64>) -> Vec<CloudPoint> {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(3);
        let height = |x: f64, y: f64| 0.2 + 0.15 * x - 0.1 * y;
        let level = |x: f64, y: f64| {
            let r = (x - centre.x).hypot(y - centre.y);
            if r < 0.03 {
                235.0
            } else if r < 0.045 {
                12.0
            } else {
                120.0 + 20.0 * (37.0 * x).sin() * (41.0 * y).cos()
            }
        };
        let mut cloud = Vec::new();
        for j in -25..=25 {
            for i in -25..=25 {
                let (x, y) = (
                    centre.x + 0.0037 + f64::from(i) * 0.01 + rng.random_range(-0.002..0.002),
                    centre.y - 0.0021 + f64::from(j) * 0.01 + rng.random_range(-0.002..0.002),
                );
                let mut v = 0.0;
                for sj in 0..5 {
                    for si in 0..5 {
                        let dx = (f64::from(si) - 2.0) * 0.002;
                        let dy = (f64::from(sj) - 2.0) * 0.002;
                        v += level(x + dx, y + dy) / 25.0;
                    }
                }
                let z = height(x, y) + rng.random_range(-0.001..0.001);
                cloud.push(CloudPoint {
                    p_in_world: Vector3::new(x as f32, y as f32, z as f32),
                    normal: Vector3::z(),
                    color: [v.round() as u8; 3],
                    weight: 1.0,
                    count: 1,
                });
            }
        }
        cloud
    }

    #[test]
    fn locate_marker_recovers_the_disc_centre_from_an_offset_pick() {
        let (x, y) = (1.2345, -0.4321);
        let centre = Vector3::new(x, y, 0.2 + 0.15 * x - 0.1 * y);
        let cloud = marker_cloud(centre);
        for offset in [
            Vector3::new(0.02, 0.0, 0.0),
            Vector3::new(0.0, -0.02, 0.005),
            Vector3::new(-0.014, 0.014, -0.01),
        ] {
            let fix = locate_marker(&cloud, centre + offset, 0.06).unwrap();
            let err = (fix.centre_in_world - centre).norm();
            assert!(err < 0.005, "offset {offset:?}: {fix:?}, error {err} m");
            assert!((12..=40).contains(&fix.points), "{fix:?}");
            assert!((fix.offset_m - (fix.centre_in_world - centre - offset).norm()).abs() < 1e-12);
            assert!(fix.contrast > 100.0);
        }
        // Far from the cloud; ground only (bright ground running off the neighbourhood is no
        // marker); uniform intensity; a bad radius.
        assert!(matches!(
            locate_marker(&cloud, centre + Vector3::new(0.0, 0.0, 1.0), 0.06),
            Err(MapError::NothingNearPick { .. })
        ));
        assert!(matches!(
            locate_marker(&cloud, centre + Vector3::new(0.18, 0.0, 0.027), 0.06),
            Err(MapError::NoMarker { .. })
        ));
        let flat: Vec<CloudPoint> = cloud
            .iter()
            .map(|p| CloudPoint {
                color: [128; 3],
                ..*p
            })
            .collect();
        assert!(matches!(
            locate_marker(&flat, centre, 0.06),
            Err(MapError::NoMarker { .. })
        ));
        assert!(locate_marker(&cloud, centre, 0.0).is_err());
        assert!(locate_marker(&cloud, Vector3::new(f64::NAN, 0.0, 0.0), 0.06).is_err());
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
