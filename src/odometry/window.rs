//! The stereo / trinocular path's local window: the last keyframes, the points (landmarks) they
//! see, and the bundle adjustment over them at each new keyframe ([`super::bundle`], stereo
//! views).
//!
//! A feature that is still an inlier when its keyframe is replaced stays a feature of the new
//! keyframe under the same id (fresh corners fill the rest), so one landmark is seen from
//! several keyframes and the window constrains their poses jointly. Each keyframe's view of a
//! landmark is the rectified reference image's `(x, y, d)` (the front end's disparity, for a
//! trinocular rig the multi-baseline one in the first pair's units, corrected by the keyframe's
//! disparity offset), weighted by the error model. Where a gyro aids the odometry, its rotation
//! between consecutive keyframes enters as a prior.
//!
//! The oldest keyframe of the window is fixed (the gauge; see [`super::bundle`] for why it is
//! fixed rather than marginalised). After the adjustment every frame measured from a moved
//! keyframe takes its new pose (the frame's motion from its keyframe stays as it was solved),
//! the current frame and the motion model move with the newest keyframe, and views that no
//! longer fit (Mahalanobis distance above [`WindowParams::cull`]) leave the window.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use nalgebra::{Isometry3, Vector3};

use super::bundle::{
    BundleObservation, BundleParams, BundleProblem, BundleReport, Measured, RelativeRotation,
    bundle_adjust, stereo_residual,
};
use super::stereo::StereoOdometry;

/// A new keyframe seeing fewer of the window's landmarks than this starts a new window.
const MIN_SHARED_LANDMARKS: usize = 12;

/// Settings of the local window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowParams {
    /// Keyframes in the window (0 or 1: no bundle adjustment, and features do not outlive
    /// their keyframe: the odometry of each frame against one keyframe alone).
    pub keyframes: usize,
    pub bundle: BundleParams,
    /// Views whose Mahalanobis distance exceeds this after the adjustment leave the window.
    pub cull: f64,
}

impl Default for WindowParams {
    fn default() -> Self {
        Self {
            keyframes: 8,
            bundle: BundleParams {
                // sqrt(7.815): the 95 % quantile of a 3-d.o.f. chi-square.
                huber: Some(2.8),
                max_iterations: 10,
                ..BundleParams::default()
            },
            // sqrt(16.27): its 99.9 % quantile.
            cull: 4.03,
        }
    }
}

/// A keyframe of the window.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct WindowKeyframe {
    pub(super) t_ns: i64,
    pub(super) world_from_rect: Isometry3<f64>,
    /// The index (in `body_poses`) of the first frame measured from it: itself.
    pub(super) first_frame: usize,
    /// Landmark id and `(x, y, d)` (the disparity offset applied).
    pub(super) views: Vec<(u64, Vector3<f64>)>,
}

/// The window's keyframes (oldest first) and landmarks (world positions, by id).
#[derive(Debug, Clone, Default, PartialEq)]
pub(super) struct LocalWindow {
    pub(super) keyframes: VecDeque<WindowKeyframe>,
    pub(super) landmarks: BTreeMap<u64, Vector3<f64>>,
}

impl LocalWindow {
    /// Turn everything by `turn` (a change of the world frame).
    pub(super) fn turn(&mut self, turn: impl Fn(&Isometry3<f64>) -> Isometry3<f64>) {
        for k in &mut self.keyframes {
            k.world_from_rect = turn(&k.world_from_rect);
        }
        for p in self.landmarks.values_mut() {
            let moved = turn(&Isometry3::translation(p.x, p.y, p.z));
            *p = moved.translation.vector;
        }
    }
}

/// What one adjustment of the window did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowReport {
    pub bundle: BundleReport,
    pub keyframes: usize,
    pub points: usize,
    pub culled_views: usize,
}

impl StereoOdometry {
    /// The pose (`world_from_rect`) of frame `index` (in the order pushed) as it stands now.
    pub fn frame_pose(&self, index: usize) -> Option<Isometry3<f64>> {
        self.body_poses
            .get(index)
            .map(|p| p.world_from_frame * self.body_from_rect)
    }

    /// How many of the first frames have poses the local window has adjusted with a later
    /// keyframe: every frame before the newest keyframe (after it, the frames are measured from
    /// a keyframe no adjustment has moved yet). Without a window, every frame so far.
    pub fn settled_frames(&self) -> usize {
        if self.params.window.keyframes < 2 {
            return self.body_poses.len();
        }
        self.window
            .keyframes
            .back()
            .map_or(self.body_poses.len(), |k| k.first_frame)
    }

    /// Add the keyframe just taken to the window (its views, new landmarks for the features
    /// first seen here), drop the oldest beyond the window, and adjust: the poses of the
    /// frames measured from the moved keyframes, the current pose and the motion model follow.
    /// `None` when there is no window or nothing to adjust.
    pub(super) fn adjust_window(&mut self, frame_index: usize) -> Option<WindowReport> {
        let wp = self.params.window;
        if wp.keyframes < 2 {
            return None;
        }
        let kf = self.keyframe.as_ref()?;
        // A keyframe that shares too few landmarks with the window (taken after a lost stretch)
        // starts a new one.
        let shared = kf
            .points
            .iter()
            .filter(|(id, _)| self.window.landmarks.contains_key(id))
            .count();
        if shared < MIN_SHARED_LANDMARKS {
            self.window = LocalWindow::default();
        }
        let camera = self.geometry.projection();
        let mut views = Vec::new();
        for ((id, _), p) in kf.points.iter().zip(&kf.points_in_rect) {
            let Some(p) = p else {
                continue;
            };
            let Some(observed) = camera.project(p) else {
                continue;
            };
            views.push((*id, observed));
            self.window
                .landmarks
                .entry(*id)
                .or_insert_with(|| (kf.world_from_rect * nalgebra::Point3::from(*p)).coords);
        }
        self.window.keyframes.push_back(WindowKeyframe {
            t_ns: kf.t_ns,
            world_from_rect: kf.world_from_rect,
            first_frame: frame_index,
            views,
        });
        while self.window.keyframes.len() > wp.keyframes {
            self.window.keyframes.pop_front();
        }
        let seen: BTreeSet<u64> = self
            .window
            .keyframes
            .iter()
            .flat_map(|k| k.views.iter().map(|v| v.0))
            .collect();
        self.window.landmarks.retain(|id, _| seen.contains(id));
        if self.window.keyframes.len() < 2 {
            return None;
        }
        let report = self.solve_window();
        self.follow_window(frame_index);
        Some(report)
    }

    /// The bundle adjustment over the window: refined poses and landmarks written back, views
    /// that do not fit culled.
    fn solve_window(&mut self) -> WindowReport {
        let wp = self.params.window;
        let information = self.params.error_model.observation_information();
        let win = &self.window;
        // Landmarks seen at least twice in the window, in id order.
        let mut count: BTreeMap<u64, usize> = BTreeMap::new();
        for k in &win.keyframes {
            for (id, _) in &k.views {
                *count.entry(*id).or_default() += 1;
            }
        }
        let ids: Vec<u64> = count
            .into_iter()
            .filter(|(id, n)| *n >= 2 && win.landmarks.contains_key(id))
            .map(|(id, _)| id)
            .collect();
        let slot: BTreeMap<u64, usize> = ids.iter().enumerate().map(|(j, id)| (*id, j)).collect();
        let mut problem = BundleProblem::new(
            win.keyframes
                .iter()
                .map(|k| k.world_from_rect.inverse())
                .collect(),
            (0..win.keyframes.len()).map(|i| i == 0).collect(),
            ids.iter().map(|id| win.landmarks[id]).collect(),
        );
        problem.stereo = Some(self.geometry.projection());
        for (i, k) in win.keyframes.iter().enumerate() {
            for (id, observed) in &k.views {
                if let Some(&point) = slot.get(id) {
                    problem.observations.push(BundleObservation {
                        pose: i,
                        point,
                        measured: Measured::Stereo {
                            observed: *observed,
                            information,
                        },
                    });
                }
            }
        }
        if self.inertial.as_ref().is_some_and(|a| a.has_gyro()) {
            for i in 1..win.keyframes.len() {
                let (a, b) = (&win.keyframes[i - 1], &win.keyframes[i]);
                if let Some(prior) = self.rotation_prior(a.t_ns, b.t_ns) {
                    problem.rotation_priors.push(RelativeRotation {
                        from: i - 1,
                        to: i,
                        prior,
                    });
                }
            }
        }
        let bundle = bundle_adjust(&mut problem, &wp.bundle);
        let camera = self.geometry.projection();
        let win = &mut self.window;
        for (k, cam_from_world) in win.keyframes.iter_mut().zip(&problem.cam_from_world) {
            k.world_from_rect = cam_from_world.inverse();
        }
        for (id, p) in ids.iter().zip(&problem.points_in_world) {
            win.landmarks.insert(*id, *p);
        }
        let mut culled_views = 0;
        for (k, cam_from_world) in win.keyframes.iter_mut().zip(&problem.cam_from_world) {
            let before = k.views.len();
            let landmarks = &win.landmarks;
            k.views.retain(|(id, observed)| {
                if !slot.contains_key(id) {
                    return true;
                }
                stereo_residual(cam_from_world, &landmarks[id], observed, &camera)
                    .is_some_and(|r| (r.transpose() * information * r)[(0, 0)] <= wp.cull * wp.cull)
            });
            culled_views += before - k.views.len();
        }
        WindowReport {
            bundle,
            keyframes: problem.cam_from_world.len(),
            points: ids.len(),
            culled_views,
        }
    }

    /// After an adjustment: every frame measured from a window keyframe takes that keyframe's
    /// new pose times its motion from it; the current frame (the newest keyframe), the
    /// keyframe and the recent poses follow.
    fn follow_window(&mut self, frame_index: usize) {
        let win = &self.window;
        let Some(newest) = win.keyframes.back() else {
            return;
        };
        let body_from_rect_inv = self.body_from_rect.inverse();
        for (i, k) in win.keyframes.iter().enumerate() {
            let end = win
                .keyframes
                .get(i + 1)
                .map_or(frame_index, |n| n.first_frame)
                .min(self.keyframe_from_frame.len());
            for f in k.first_frame..end {
                let world_from_rect = k.world_from_rect * self.keyframe_from_frame[f];
                self.body_poses[f].world_from_frame = world_from_rect * body_from_rect_inv;
            }
        }
        self.world_from_rect = newest.world_from_rect;
        if let Some(kf) = self.keyframe.as_mut() {
            kf.world_from_rect = newest.world_from_rect;
        }
        // The recent poses of the motion model, from the frames' new poses.
        for (t_ns, pose) in self.recent.iter_mut() {
            if let Some(f) = self.body_poses.iter().rposition(|p| p.t_ns == *t_ns) {
                *pose = self.body_poses[f].world_from_frame * self.body_from_rect;
            }
        }
    }
}
