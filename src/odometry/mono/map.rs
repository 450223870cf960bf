//! The monocular path's map: keyframes with their poses, map points with their observations,
//! and the KLT tracks that tie the current frame to them; new points triangulated at each
//! keyframe, the local bundle adjustment over the last keyframes, and the culling of points
//! that do not fit.

use nalgebra::{Isometry3, Vector2, Vector3};

use super::MonoParams;
use crate::geometry::two_view::triangulate;
use crate::odometry::bundle::{BundleObservation, BundleParams, BundleProblem, bundle_adjust};

/// Keyframes at the old end of the local window held fixed (with the older keyframes that see
/// its points).
const FIXED_IN_WINDOW: usize = 2;

/// A feature followed through the frames.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureTrack {
    pub id: u64,
    /// Where it is in the current frame: pixel (distorted image) and undistorted normalised.
    pub pixel: Vector2<f64>,
    pub normalized: Vector2<f64>,
    /// The keyframe it was detected in and where (normalised): the first view of a new point.
    pub birth: Option<(usize, Vector2<f64>)>,
    /// Its map point, once triangulated.
    pub point: Option<usize>,
}

/// A keyframe: its time and pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonoKeyframe {
    pub t_ns: i64,
    pub cam_from_world: Isometry3<f64>,
}

/// A triangulated point and the keyframes that see it.
#[derive(Debug, Clone, PartialEq)]
pub struct MonoPoint {
    pub p_in_world: Vector3<f64>,
    /// `(keyframe, normalised observation)`.
    pub observations: Vec<(usize, Vector2<f64>)>,
    /// Culled: no longer used for tracking or adjusted.
    pub bad: bool,
}

/// Keyframes and points of one map.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MonoMap {
    pub keyframes: Vec<MonoKeyframe>,
    pub points: Vec<MonoPoint>,
}

impl MonoMap {
    /// Points that are not culled.
    pub fn live_points(&self) -> usize {
        self.points.iter().filter(|p| !p.bad).count()
    }

    /// Add a keyframe; its index.
    pub fn add_keyframe(&mut self, t_ns: i64, cam_from_world: Isometry3<f64>) -> usize {
        self.keyframes.push(MonoKeyframe {
            t_ns,
            cam_from_world,
        });
        self.keyframes.len() - 1
    }

    /// Add a point seen by `observations`; its index.
    pub fn add_point(
        &mut self,
        p_in_world: Vector3<f64>,
        observations: Vec<(usize, Vector2<f64>)>,
    ) -> usize {
        self.points.push(MonoPoint {
            p_in_world,
            observations,
            bad: false,
        });
        self.points.len() - 1
    }

    /// At the newest keyframe `kf`: record where the tracks with a point see it, and triangulate
    /// the tracks without one between the keyframe they were born in and `kf` (in front of both,
    /// parallax and reprojection within `params.limits`). The number of new points.
    pub fn extend(&mut self, kf: usize, tracks: &mut [FeatureTrack], params: &MonoParams) -> usize {
        let cam_from_world = self.keyframes[kf].cam_from_world;
        let mut added = 0;
        for t in tracks.iter_mut() {
            if let Some(p) = t.point {
                if !self.points[p].bad {
                    self.points[p].observations.push((kf, t.normalized));
                }
                continue;
            }
            let Some((birth, first)) = t.birth else {
                continue;
            };
            if birth == kf {
                continue;
            }
            let birth_from_world = self.keyframes[birth].cam_from_world;
            let cam_from_birth = cam_from_world * birth_from_world.inverse();
            let Some(tri) = triangulate(&cam_from_birth, &first, &t.normalized) else {
                continue;
            };
            if tri.check(&params.limits).is_err() {
                continue;
            }
            let p_in_world = birth_from_world.inverse() * nalgebra::Point3::from(tri.p_in_cam1);
            t.point =
                Some(self.add_point(p_in_world.coords, vec![(birth, first), (kf, t.normalized)]));
            added += 1;
        }
        added
    }

    /// The local bundle adjustment over the last `params.window` keyframes and the points they
    /// see (at least two of their observations in the window), the oldest two keyframes of the
    /// window fixed (a monocular window's gauge: position, orientation and scale) and so are the
    /// older keyframes that see those points (their observations hold the points); then every
    /// observation left with a residual above `params.cull_px` is dropped and points seen fewer
    /// than twice are culled. The adjustment's report and the number of culled points.
    pub fn local_bundle_adjustment(
        &mut self,
        params: &MonoParams,
    ) -> (crate::odometry::bundle::BundleReport, usize) {
        let n = self.keyframes.len();
        let first = n.saturating_sub(params.window.max(3));
        let in_window = |k: usize| k >= first;
        let point_ids: Vec<usize> = self
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                !p.bad && p.observations.iter().filter(|o| in_window(o.0)).count() >= 2
            })
            .map(|(i, _)| i)
            .collect();
        // The window's keyframes, then (fixed) the older ones that see its points.
        let mut slot: std::collections::BTreeMap<usize, usize> =
            (first..n).map(|k| (k, k - first)).collect();
        let mut poses: Vec<usize> = (first..n).collect();
        for &i in &point_ids {
            for &(k, _) in &self.points[i].observations {
                if let std::collections::btree_map::Entry::Vacant(e) = slot.entry(k) {
                    e.insert(poses.len());
                    poses.push(k);
                }
            }
        }
        let mut problem = BundleProblem {
            cam_from_world: poses
                .iter()
                .map(|&k| self.keyframes[k].cam_from_world)
                .collect(),
            fixed: poses.iter().map(|&k| k < first + FIXED_IN_WINDOW).collect(),
            points_in_world: point_ids
                .iter()
                .map(|&i| self.points[i].p_in_world)
                .collect(),
            observations: Vec::new(),
        };
        for (j, &i) in point_ids.iter().enumerate() {
            for &(k, m) in &self.points[i].observations {
                problem.observations.push(BundleObservation {
                    pose: slot[&k],
                    point: j,
                    normalized: m,
                });
            }
        }
        let bundle = BundleParams {
            focal_px: params.focal_px,
            ..params.bundle
        };
        let report = bundle_adjust(&mut problem, &bundle);
        for (pose, &k) in problem.cam_from_world.iter().zip(&poses) {
            self.keyframes[k].cam_from_world = *pose;
        }
        let mut culled = 0;
        for (j, &i) in point_ids.iter().enumerate() {
            let p = problem.points_in_world[j];
            let keyframes = &self.keyframes;
            let point = &mut self.points[i];
            point.p_in_world = p;
            point.observations.retain(|&(k, m)| {
                crate::odometry::bundle::residual(
                    &keyframes[k].cam_from_world,
                    &p,
                    &m,
                    params.focal_px,
                )
                .is_some_and(|r| r.norm() <= params.cull_px)
            });
            if point.observations.len() < 2 {
                point.bad = true;
                culled += 1;
            }
        }
        (report, culled)
    }
}
