//! The stereo / trinocular path's local window: the last keyframes, the points (landmarks) they
//! see, and the bundle adjustment over them at each new keyframe ([`super::bundle`], stereo
//! views).
//!
//! A feature that is still an inlier when its keyframe is replaced stays a feature of the new
//! keyframe under the same id (fresh corners fill the rest), so one landmark is seen from
//! several keyframes and the window constrains their poses jointly. Each keyframe's view of a
//! landmark is the rectified reference image's `(x, y, d)` (the front end's disparity, for a
//! trinocular rig the multi-baseline one in the first pair's units, corrected by the keyframe's
//! disparity offset), weighted by the error model; with [`WindowParams::per_partner`] a
//! trinocular keyframe's view is one residual per partner instead (`WindowView`, each pair's
//! own disparity). Where a gyro aids the odometry, its rotation between consecutive keyframes
//! enters as a prior, and once the world is level the accelerometer's up at each keyframe as a
//! gravity-direction prior ([`WindowParams::gravity_sigma_rad`]): the gyro's rotations tie the
//! keyframes' tilts to one another and to the oldest (fixed) keyframe, the up ties each one to
//! gravity, and between adjustments the odometry's tilt filter (`StereoOdometry::correct_tilt`)
//! bounds the run's tilt drift.
//!
//! The oldest keyframe of the window is fixed (the gauge; see [`super::bundle`] for why it is
//! fixed rather than marginalised). After the adjustment every frame measured from a moved
//! keyframe takes its new pose (the frame's motion from its keyframe stays as it was solved),
//! the current frame and the motion model move with the newest keyframe, and views that no
//! longer fit (Mahalanobis distance above [`WindowParams::cull`]) leave the window.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use nalgebra::{Isometry3, Matrix3, Vector3};

use super::bundle::{
    BundleObservation, BundleParams, BundleProblem, BundleReport, GravityDirection, Measured,
    RelativeRotation, bundle_adjust, stereo_residual,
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
    /// Deviation (rad) of the accelerometer's up at a keyframe as a gravity-direction prior on
    /// the keyframe's tilt, once the world is level; 0: no gravity priors. The up is the mean
    /// specific force over the [`GRAVITY_SPAN_NS`] before the keyframe (an orientation sensor:
    /// its up), and it is compared with the mean acceleration the frames' poses show over
    /// that span, plus g up. The accelerometer bias (0.2-0.4 deg for MEMS IMUs), not modelled,
    /// makes up most of the deviation.
    pub gravity_sigma_rad: f64,
    /// For a trinocular rig, measure each keyframe feature's disparity against every partner
    /// separately (each pair's own dense disparity at the keyframe) and give the window one
    /// residual per partner (`WindowView`); else the multi-baseline disparity alone. Off by
    /// default: on the simulated trinocular dives the pairs' own disparities gave a worse
    /// trajectory than the multi-baseline one (the record
    /// `benches/runs/2026-12-22-gravity-partners.md`).
    pub per_partner: bool,
}

/// The accelerometer's up at a keyframe is averaged over this long before it.
pub const GRAVITY_SPAN_NS: i64 = 1_000_000_000;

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
            gravity_sigma_rad: 0.5_f64.to_radians(),
            per_partner: false,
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
    /// Its views of landmarks.
    pub(super) views: Vec<WindowView>,
}

/// A keyframe's view of a landmark.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct WindowView {
    pub(super) id: u64,
    /// `(x, y, d)` with the dense disparity (the disparity offset applied).
    pub(super) observed: Vector3<f64>,
    /// Each partner's own disparity (in the first pair's units, the offset applied) and its
    /// baseline ratio; empty: the view is the dense disparity's.
    pub(super) partners: Vec<(f64, f64)>,
}

impl WindowView {
    /// The view's measurements: the dense disparity's alone, or one per partner, `(x, y, d_j)`
    /// with `σ_d` in the pair's own pixels (`σ_d / ratio` in the first pair's) and the whole
    /// information shared out among the partners. The pairs' disparities share the reference
    /// image's patch (its noise, its texture, its foreshortening), so their errors are not
    /// independent: shared out, two pairs know a view as well as the multi-baseline disparity
    /// does (and measured better than counting each pair in full), and what the partners add
    /// is a robust loss and a cull per pair.
    fn measurements(&self, information: &Matrix3<f64>) -> Vec<Measured> {
        if self.partners.is_empty() {
            return vec![Measured::Stereo {
                observed: self.observed,
                information: *information,
            }];
        }
        let share = 1.0 / self.partners.len() as f64;
        self.partners
            .iter()
            .map(|&(d, ratio)| Measured::Stereo {
                observed: Vector3::new(self.observed.x, self.observed.y, d),
                information: Matrix3::from_diagonal(&Vector3::new(
                    information[(0, 0)] * share,
                    information[(1, 1)] * share,
                    information[(2, 2)] * ratio * ratio * share,
                )),
            })
            .collect()
    }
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
    /// Views adjusted (a keyframe's sight of a landmark), and those measured per partner
    /// ([`WindowParams::per_partner`]) among them.
    pub views: usize,
    pub partner_views: usize,
    /// Keyframes with a gravity-direction prior.
    pub gravity_priors: usize,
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
        let layout = self.front.partners();
        let mut views = Vec::new();
        for (((id, _), p), dj) in kf
            .points
            .iter()
            .zip(&kf.points_in_rect)
            .zip(&kf.partner_disparities)
        {
            let Some(p) = p else {
                continue;
            };
            let Some(observed) = camera.project(p) else {
                continue;
            };
            let partners = dj
                .iter()
                .zip(&layout)
                .filter_map(|(d, (_, ratio))| d.map(|d| (d + kf.offset_px, f64::from(*ratio))))
                .collect();
            views.push(WindowView {
                id: *id,
                observed,
                partners,
            });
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
            .flat_map(|k| k.views.iter().map(|v| v.id))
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
            for v in &k.views {
                *count.entry(v.id).or_default() += 1;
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
        let (mut views, mut partner_views) = (0, 0);
        for (i, k) in win.keyframes.iter().enumerate() {
            for v in &k.views {
                if let Some(&point) = slot.get(&v.id) {
                    views += 1;
                    partner_views += usize::from(!v.partners.is_empty());
                    for measured in v.measurements(&information) {
                        problem.observations.push(BundleObservation {
                            pose: i,
                            point,
                            measured,
                        });
                    }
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
        if wp.gravity_sigma_rad > 0.0 && self.world_settled() {
            let information = wp.gravity_sigma_rad.powi(-2);
            let accelerometer = self.inertial.as_ref().is_some_and(|a| a.has_gyro());
            for (i, k) in win.keyframes.iter().enumerate() {
                // An accelerometer measures the acceleration less gravity: its mean over the
                // span points along the frames' mean acceleration plus g up.
                let a = if accelerometer {
                    self.vision_acceleration(k.t_ns, GRAVITY_SPAN_NS)
                } else {
                    Some(Vector3::zeros())
                };
                let (Some(up_in_cam), Some(a)) = (self.up_in_rect(k.t_ns), a) else {
                    continue;
                };
                let up_in_world = (a + Vector3::z() * crate::imu::GRAVITY_M_S2).normalize();
                problem.gravity_priors.push(GravityDirection {
                    pose: i,
                    up_in_world,
                    up_in_cam,
                    information,
                });
            }
        }
        let gravity_priors = problem.gravity_priors.len();
        let bundle = bundle_adjust(&mut problem, &wp.bundle);
        let camera = self.geometry.projection();
        let win = &mut self.window;
        for (k, cam_from_world) in win.keyframes.iter_mut().zip(&problem.cam_from_world) {
            k.world_from_rect = cam_from_world.inverse();
        }
        for (id, p) in ids.iter().zip(&problem.points_in_world) {
            win.landmarks.insert(*id, *p);
        }
        // A view leaves when none of its measurements fits; a partner's measurement that does
        // not fit (as a whole `(x, y, d_j)` of its pair) leaves the view.
        let mut culled_views = 0;
        for (k, cam_from_world) in win.keyframes.iter_mut().zip(&problem.cam_from_world) {
            let before = k.views.len();
            let landmarks = &win.landmarks;
            let fits = |observed: &Vector3<f64>, information: &Matrix3<f64>, id: &u64| {
                stereo_residual(cam_from_world, &landmarks[id], observed, &camera)
                    .is_some_and(|r| (r.transpose() * information * r)[(0, 0)] <= wp.cull * wp.cull)
            };
            k.views.retain_mut(|v| {
                if !slot.contains_key(&v.id) {
                    return true;
                }
                if v.partners.is_empty() {
                    return fits(&v.observed, &information, &v.id);
                }
                let (x, y) = (v.observed.x, v.observed.y);
                v.partners.retain(|&(d, ratio)| {
                    let mut pair = information;
                    pair[(2, 2)] *= ratio * ratio;
                    fits(&Vector3::new(x, y, d), &pair, &v.id)
                });
                !v.partners.is_empty()
            });
            culled_views += before - k.views.len();
        }
        WindowReport {
            bundle,
            keyframes: problem.cam_from_world.len(),
            points: ids.len(),
            culled_views,
            views,
            partner_views,
            gravity_priors,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_view_with_partners_shares_its_image_position_out_and_weighs_each_pair() {
        let information = Matrix3::from_diagonal(&Vector3::new(11.0, 11.0, 16.0));
        let fused = WindowView {
            id: 1,
            observed: Vector3::new(100.0, 50.0, 20.0),
            partners: Vec::new(),
        };
        assert_eq!(
            fused.measurements(&information),
            vec![Measured::Stereo {
                observed: fused.observed,
                information,
            }]
        );
        let split = WindowView {
            partners: vec![(20.1, 1.0), (19.9, 1.5)],
            ..fused
        };
        let measured = split.measurements(&information);
        assert_eq!(measured.len(), 2);
        let mut xy = 0.0;
        for (m, (d, ratio)) in measured.iter().zip(&split.partners) {
            let Measured::Stereo {
                observed,
                information: w,
            } = m
            else {
                panic!("a stereo view");
            };
            assert_eq!(*observed, Vector3::new(100.0, 50.0, *d));
            // sigma_d in the pair's own pixels is sigma_d / ratio in the first pair's, shared
            // out between the two.
            assert!((w[(2, 2)] - 16.0 * ratio * ratio * 0.5).abs() < 1e-12);
            assert_eq!(w[(0, 0)], w[(1, 1)]);
            xy += w[(0, 0)];
        }
        // Together they know the image position as well as one view does.
        assert!((xy - 11.0).abs() < 1e-12);
    }
}
