//! The monocular path's map: keyframes with their poses, map points with their observations,
//! and the KLT tracks that tie the current frame to them; new points triangulated at each
//! keyframe, the local bundle adjustment over the last keyframes, and the culling of points
//! that do not fit.

use nalgebra::{Isometry3, Vector2, Vector3};

use super::MonoParams;
use crate::geometry::lm::RotationPrior;
use crate::geometry::two_view::triangulate;
use crate::odometry::bundle::{
    BundleObservation, BundleParams, BundleProblem, Measured, RelativeRotation, bundle_adjust,
};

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
    /// Culled as redundant ([`MonoMap::cull_redundant_keyframes`]): its observations are gone,
    /// it leaves the local window, and its pose is no longer adjusted.
    pub redundant: bool,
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

    /// Keyframes that are not culled as redundant.
    pub fn live_keyframes(&self) -> usize {
        self.keyframes.iter().filter(|k| !k.redundant).count()
    }

    /// The local window: the last `window` (at least 3) keyframes that are not redundant,
    /// oldest first.
    fn window(&self, window: usize) -> Vec<usize> {
        let mut w: Vec<usize> = (0..self.keyframes.len())
            .rev()
            .filter(|&k| !self.keyframes[k].redundant)
            .take(window.max(3))
            .collect();
        w.reverse();
        w
    }

    /// Cull the window's redundant keyframes, as ORB-SLAM's local mapping does: a keyframe
    /// (neither of the window's two fixed ones nor the newest two) whose live points are, for
    /// at least `params.redundant_share` of them, seen by `params.redundant_views` other
    /// keyframes that are not redundant. A keyframe some track still waits in (`births`: born
    /// there, not yet triangulated) is kept, since that track's first view is its pose. A
    /// culled keyframe's observations leave its points; points left with fewer than two are
    /// culled. The number of keyframes and of points culled.
    pub fn cull_redundant_keyframes(
        &mut self,
        births: &[usize],
        params: &MonoParams,
    ) -> (usize, usize) {
        let window = self.window(params.window);
        if window.len() <= FIXED_IN_WINDOW + 2 {
            return (0, 0);
        }
        let (mut keyframes, mut points) = (0, 0);
        for &c in &window[FIXED_IN_WINDOW..window.len() - 2] {
            if births.contains(&c) {
                continue;
            }
            let (mut seen, mut covered) = (0usize, 0usize);
            for p in self.points.iter().filter(|p| !p.bad) {
                if !p.observations.iter().any(|o| o.0 == c) {
                    continue;
                }
                seen += 1;
                let others = p
                    .observations
                    .iter()
                    .filter(|o| o.0 != c && !self.keyframes[o.0].redundant)
                    .count();
                covered += usize::from(others >= params.redundant_views);
            }
            if seen == 0 || (covered as f64) < params.redundant_share * seen as f64 {
                continue;
            }
            self.keyframes[c].redundant = true;
            keyframes += 1;
            for p in self.points.iter_mut().filter(|p| !p.bad) {
                let before = p.observations.len();
                p.observations.retain(|o| o.0 != c);
                if p.observations.len() < before && p.observations.len() < 2 {
                    p.bad = true;
                    points += 1;
                }
            }
        }
        (keyframes, points)
    }

    /// Add a keyframe; its index.
    pub fn add_keyframe(&mut self, t_ns: i64, cam_from_world: Isometry3<f64>) -> usize {
        self.keyframes.push(MonoKeyframe {
            t_ns,
            cam_from_world,
            redundant: false,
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

    /// The local bundle adjustment over the last `params.window` keyframes that are not
    /// redundant and the points they see (at least two of their observations in the window),
    /// the oldest two keyframes of the
    /// window fixed (a monocular window's gauge: position, orientation and scale) and so are the
    /// older keyframes that see those points (their observations hold the points); then every
    /// observation left with a residual above `params.cull_px` is dropped and points seen fewer
    /// than twice are culled. `rotation_prior(t0, t1)` (the gyro's, where there is one) is a
    /// prior on the rotation between each two neighbours of the window. The adjustment's report
    /// and the number of culled points.
    pub fn local_bundle_adjustment(
        &mut self,
        params: &MonoParams,
        rotation_prior: &dyn Fn(i64, i64) -> Option<RotationPrior>,
    ) -> (crate::odometry::bundle::BundleReport, usize) {
        let window = self.window(params.window);
        let in_window = |k: usize| window.binary_search(&k).is_ok();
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
            window.iter().enumerate().map(|(i, &k)| (k, i)).collect();
        let mut poses: Vec<usize> = window.clone();
        for &i in &point_ids {
            for &(k, _) in &self.points[i].observations {
                if let std::collections::btree_map::Entry::Vacant(e) = slot.entry(k) {
                    e.insert(poses.len());
                    poses.push(k);
                }
            }
        }
        let mut problem = BundleProblem::new(
            poses
                .iter()
                .map(|&k| self.keyframes[k].cam_from_world)
                .collect(),
            (0..poses.len())
                .map(|i| i < FIXED_IN_WINDOW || i >= window.len())
                .collect(),
            point_ids
                .iter()
                .map(|&i| self.points[i].p_in_world)
                .collect(),
        );
        for (j, &i) in point_ids.iter().enumerate() {
            for &(k, m) in &self.points[i].observations {
                problem.observations.push(BundleObservation {
                    pose: slot[&k],
                    point: j,
                    measured: Measured::Normalized(m),
                });
            }
        }
        for (i, pair) in window.windows(2).enumerate() {
            let (a, b) = (&self.keyframes[pair[0]], &self.keyframes[pair[1]]);
            if let Some(prior) = rotation_prior(a.t_ns, b.t_ns) {
                problem.rotation_priors.push(RelativeRotation {
                    from: i,
                    to: i + 1,
                    prior,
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

#[cfg(test)]
mod tests {
    use super::*;

    /// `n` keyframes one step apart and `points` points, point `i` seen by the keyframes
    /// `seen(i)`.
    fn map(n: usize, points: usize, seen: impl Fn(usize) -> Vec<usize>) -> MonoMap {
        let mut m = MonoMap::default();
        for k in 0..n {
            m.add_keyframe(k as i64, Isometry3::translation(0.1 * k as f64, 0.0, 0.0));
        }
        for i in 0..points {
            let obs = seen(i)
                .into_iter()
                .map(|k| (k, Vector2::new(0.01 * i as f64, 0.0)))
                .collect();
            m.add_point(Vector3::new(0.0, 0.0, 2.0), obs);
        }
        m
    }

    /// Six keyframes 0.1 m apart along x over a field of points 2 m away, each turned a little
    /// about its optical axis, and the points' exact views.
    fn window_over_points() -> (MonoMap, Vec<Isometry3<f64>>) {
        let truth: Vec<Isometry3<f64>> = (0..6)
            .map(|k| {
                let k = f64::from(k);
                Isometry3::new(
                    Vector3::new(-0.1 * k, 0.0, 0.0),
                    Vector3::new(0.0, 0.0, 0.01 * k),
                )
            })
            .collect();
        let mut m = MonoMap::default();
        for (k, pose) in truth.iter().enumerate() {
            m.add_keyframe(k as i64 * 100_000_000, *pose);
        }
        for i in 0..60 {
            let p = Vector3::new(
                -0.6 + 0.04 * f64::from(i % 30),
                -0.4 + 0.8 * f64::from(i / 30),
                2.0 + 0.2 * f64::from(i % 7) / 7.0,
            );
            let obs = truth
                .iter()
                .enumerate()
                .map(|(k, pose)| {
                    let q = pose * nalgebra::Point3::from(p);
                    (k, Vector2::new(q.x / q.z, q.y / q.z))
                })
                .collect();
            m.add_point(p, obs);
        }
        (m, truth)
    }

    #[test]
    fn the_gyros_relative_rotations_enter_the_local_bundle_adjustment() {
        let params = MonoParams::default();
        let no_prior = |_: i64, _: i64| None;
        // Exact views, and a prior that says keyframe 4 turned 2 degrees more about the optical
        // axis than keyframe 3 did, with a tiny covariance: the prior wins.
        let turn = |t0: i64, t1: i64| {
            let extra = if t1 == 400_000_000 {
                2f64.to_radians()
            } else {
                0.0
            };
            let (k0, k1) = (t0 as f64 / 1e8, t1 as f64 / 1e8);
            Some(RotationPrior {
                rotation: nalgebra::UnitQuaternion::from_scaled_axis(Vector3::new(
                    0.0,
                    0.0,
                    0.01 * (k1 - k0) + extra,
                )),
                cov_rad2: nalgebra::Matrix3::identity() * 1e-12,
            })
        };
        let relative = |m: &MonoMap, a: usize, b: usize| {
            (m.keyframes[b].cam_from_world.rotation
                * m.keyframes[a].cam_from_world.rotation.inverse())
            .scaled_axis()
            .z
        };
        let (mut plain, truth) = window_over_points();
        plain.local_bundle_adjustment(&params, &no_prior);
        for (k, pose) in truth.iter().enumerate() {
            let moved = plain.keyframes[k]
                .cam_from_world
                .rotation
                .angle_to(&pose.rotation);
            assert!(
                moved < 1e-9,
                "keyframe {k} moved {moved} rad without a prior"
            );
        }
        let (mut held, _) = window_over_points();
        held.local_bundle_adjustment(&params, &turn);
        let turned = relative(&held, 3, 4);
        assert!(
            (turned - (0.01 + 2f64.to_radians())).abs() < 1e-4,
            "keyframes 3 to 4 turned {turned} rad"
        );
        // The fixed two and the rotations between the others are as the prior says.
        assert!(
            held.keyframes[0]
                .cam_from_world
                .rotation
                .angle_to(&truth[0].rotation)
                < 1e-12
        );
        assert!((relative(&held, 4, 5) - 0.01).abs() < 1e-4);
    }

    #[test]
    fn keyframes_whose_points_others_see_are_culled() {
        let params = MonoParams::default();
        // Every point seen by all 8 keyframes: the four between the fixed two and the newest
        // two are candidates, and each is redundant while three others still see its points.
        let mut m = map(8, 20, |_| (0..8).collect());
        let (kf, pts) = m.cull_redundant_keyframes(&[], &params);
        assert_eq!((kf, pts), (4, 0));
        assert_eq!(m.live_keyframes(), 4);
        assert!(m.points.iter().all(|p| p.observations.len() == 4));
        assert!((2..6).all(|k| m.keyframes[k].redundant));
        // The window now skips them: the next culling finds nothing to take.
        assert_eq!(m.window(8), vec![0, 1, 6, 7]);
        assert_eq!(m.cull_redundant_keyframes(&[], &params), (0, 0));
    }

    #[test]
    fn keyframes_with_their_own_points_or_waiting_tracks_stay() {
        let params = MonoParams::default();
        // Half of keyframe 3's points are seen only by it and keyframe 4: not redundant.
        let mut m = map(
            8,
            20,
            |i| if i < 10 { vec![3, 4] } else { (0..8).collect() },
        );
        let (kf, _) = m.cull_redundant_keyframes(&[3], &params);
        // 2, 4 and 5 go (4's own points are seen by 3 alone: 10 of 20 are covered, it stays)...
        assert!(!m.keyframes[3].redundant, "a track waits in keyframe 3");
        assert!(!m.keyframes[4].redundant);
        assert_eq!(kf, 2);
        assert!(m.keyframes[2].redundant && m.keyframes[5].redundant);
        // ... and without the waiting track keyframe 3 stays for its own points too.
        let mut m = map(
            8,
            20,
            |i| if i < 10 { vec![3, 4] } else { (0..8).collect() },
        );
        m.cull_redundant_keyframes(&[], &params);
        assert!(!m.keyframes[3].redundant && !m.keyframes[4].redundant);
    }

    #[test]
    fn a_point_left_with_one_view_is_culled() {
        let params = MonoParams {
            redundant_share: 0.5,
            ..MonoParams::default()
        };
        // Point 0 is seen by keyframes 2 and 3 only; the other 3 points by all: keyframe 2 is
        // redundant (3 of 4 points covered), and point 0 keeps one view.
        let mut m = map(8, 4, |i| if i == 0 { vec![2, 3] } else { (0..8).collect() });
        let (kf, pts) = m.cull_redundant_keyframes(&[], &params);
        assert!(m.keyframes[2].redundant);
        assert!(kf >= 1 && pts == 1 && m.points[0].bad);
    }
}
