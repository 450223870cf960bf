//! The monocular path: one camera's frames into a trajectory up to scale, on the same core as
//! the stereo path (corners, KLT, RANSAC, LM, the inertial aid's gyro).
//!
//! Each frame ([`MonoOdometry::push`]):
//! 1. **Tracks**: every feature followed from the previous frame by pyramidal KLT with its
//!    forward-backward check (the guess moved by the gyro's rotation where there is one), and
//!    undistorted to normalised coordinates with the camera model.
//! 2. **Initialisation** (until a map exists): the first frame with enough corners is the
//!    reference; each later frame tries the two-view initialisation against it
//!    ([`crate::geometry::two_view::initialize`]: a homography and an essential matrix by
//!    RANSAC, ORB-SLAM's score ratio choosing between them, so a flat seabed works; cheirality,
//!    parallax and ambiguity checks). A weak attempt waits for more motion; when the reference's
//!    tracks thin out below [`MonoParams::min_init_tracks`] or
//!    [`MonoParams::max_init_frames`] pass (the camera mostly turned), the current frame becomes
//!    the new reference instead of waiting. The map's scale is the two views' baseline (`|t| =
//!    1`); the world frame is the reference camera's.
//! 3. **Tracking**: the tracks with a map point give 2D-3D correspondences; P3P in RANSAC with
//!    a fourth point, then LM on the reprojection error with a Huber loss
//!    ([`crate::geometry::pnp::ransac_pnp`]). Tracks whose point is an outlier are dropped.
//! 4. **Keyframes**: a tracked frame becomes a keyframe when its inliers fall below
//!    [`MonoParams::keyframe_ratio`] of the last keyframe's, when the live tracks thin below
//!    [`MonoParams::min_tracks`], or [`MonoParams::max_keyframe_gap`] frames after the last.
//!    There, the tracks with a point add an observation, the others are triangulated between
//!    the keyframe they were born in and this one (parallax and reprojection checks), the local
//!    bundle adjustment runs over the last [`MonoParams::window`] keyframes (the oldest two
//!    fixed: the gauge), points that no longer fit are culled, redundant keyframes are culled
//!    ([`MonoMap::cull_redundant_keyframes`]: ORB-SLAM's rule, 90 % of a keyframe's points
//!    seen by three other keyframes), and new corners are detected away from the live tracks.
//! 5. **Lost and relocalised**: a frame with too few inliers is looked for against the last
//!    keyframe ([`reloc`]): its points tracked by KLT from the keyframe's image, each guessed
//!    where the predicted pose (constant velocity in SE(3), the rotation from the gyro where
//!    there is one) puts it, or, when that finds nothing, where the coarse registration of the
//!    keyframe's image against the frame puts it (the rotation taken out first, a shift per
//!    tile: [`crate::track::register`]); a first PnP on those places the guesses of a second
//!    round, and a second PnP with at least [`MonoParams::reloc_min_inliers`] inliers gives the
//!    pose. The tracks then start anew on its inliers, each with its map point: the same map,
//!    scale and frame. Otherwise the frame takes the predicted pose and is marked lost. ORB
//!    descriptors were tried for this and matched too poorly on the reef's sand (see
//!    `benches/runs/2026-12-20-mono.md`).
//! 6. **Given up and joined again**: after [`MonoParams::reinit_after_lost`] lost frames in a
//!    row the map is given up and the path initialises anew, but the map is kept with its last
//!    keyframe. Each frame waiting for the new map, and each keyframe of the new map, is looked
//!    for in it (the registration's guesses, the gyro's rotation since its keyframe):
//!    - found before a new map exists, the old map goes on (*resumed*: a relocalisation); the
//!      lost frames' predicted poses are replaced by the interpolation between the last pose
//!      it found and this one;
//!    - found at a keyframe of the new map, the new map is *joined* into it: its poses and
//!      points moved into the old frame by the similarity that puts this frame at both poses
//!      (the scale: the median ratio of the depths of the two maps' points near each other in
//!      this frame), the lost frames between them interpolated, and tracking goes on in the
//!      old map (the new map's points kept for the cloud).
//!
//!    One map is kept for this: of two given up, the one with more keyframes.
//!
//! The gyro (when the recording has one) predicts each frame's rotation, is a prior on it in
//! the PnP's final refinement (the rotation since the last keyframe on top of the keyframe's,
//! weighed by the gyro's covariance against observations of [`MonoParams::sigma_px`]:
//! [`crate::geometry::pnp::PnpRotationPrior`]), holds the rotation between each two
//! neighbours of the local bundle adjustment's window (with its covariance, as the stereo
//! path's window does), and the vision rotations between keyframes teach its bias, as in the
//! stereo path. The scale stays unknown: the trajectory is scored after a Sim(3) alignment.

pub mod map;
mod reloc;

use image::GrayImage;
use nalgebra::{Isometry3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;

use super::bundle::BundleParams;
use super::{FrameStatus, PoseSource, StageMs};
use crate::geometry::lm::RotationPrior;
use crate::geometry::pnp::{
    PnpCorrespondence, PnpFit, PnpParams, PnpRotationPrior, ransac_pnp_with_prior,
};
use crate::geometry::two_view::{Correspondence, InitParams, PointLimits, initialize};
use crate::imu::InertialAid;
use crate::io::tum::StampedPose;
use crate::rig::Camera;
use crate::track::features::{FeatureParams, good_features};
use crate::track::klt::{KltParams, Pyramid, track};
use map::{FeatureTrack, MonoMap};
use reloc::{FoundTracks, Hints, KeyframeView, Lookup, depth, depth_ratio};

/// Parameters of the monocular path.
#[derive(Debug, Clone, PartialEq)]
pub struct MonoParams {
    pub features: FeatureParams,
    pub klt: KltParams,
    pub init: InitParams,
    pub pnp: PnpParams,
    /// New points: parallax and reprojection limits (normalised units).
    pub limits: PointLimits,
    pub bundle: BundleParams,
    /// The camera's focal length (px): pixel thresholds to normalised units. Set from the
    /// camera by [`MonoOdometry::new`].
    pub focal_px: f64,
    /// Image noise (px): the initialisation's and the PnP's thresholds are in its units.
    pub sigma_px: f64,
    /// A keyframe's observations with a residual above this after the local BA are dropped (px).
    pub cull_px: f64,
    /// Keyframes in the local bundle adjustment.
    pub window: usize,
    /// A keyframe is redundant when this share of its points...
    pub redundant_share: f64,
    /// ... is seen by at least this many other keyframes (ORB-SLAM: 90 %, 3).
    pub redundant_views: usize,
    /// A frame becomes a keyframe when its inliers fall below this fraction of the last
    /// keyframe's...
    pub keyframe_ratio: f64,
    /// ... or fewer live tracks than this remain...
    pub min_tracks: usize,
    /// ... or this many frames after the last keyframe.
    pub max_keyframe_gap: usize,
    /// The initialisation's reference is replaced when fewer of its tracks than this remain...
    pub min_init_tracks: usize,
    /// ... or this many frames after it without an initialisation.
    pub max_init_frames: usize,
    /// A frame with fewer PnP inliers than this is lost.
    pub min_inliers: usize,
    /// Lost frames in a row after which the map is given up and the path initialises anew.
    pub reinit_after_lost: usize,
    /// Relocalisation needs this many PnP inliers among the last keyframe's points tracked
    /// into a lost frame.
    pub reloc_min_inliers: usize,
    pub seed: u64,
}

impl Default for MonoParams {
    fn default() -> Self {
        Self {
            features: FeatureParams {
                max_features: 800,
                ..FeatureParams::default()
            },
            // The brightness compensation that the stereo path tracks with helps the simulated
            // dives here too (0.188 -> 0.143 % on the default one) but lets EuRoC MH01 and
            // KITTI initialise a frame or two earlier, on pairs that give a poorer start
            // (0.276 -> 0.68 %, 0.796 -> 0.98 %): off until the initialisation no longer
            // hangs on that (benches/runs/2026-12-20-stereo-ba.md).
            klt: KltParams {
                compensate_brightness: false,
                ..KltParams::default()
            },
            init: InitParams {
                parallax_rank: Some(50),
                epipolar_max_ratio: Some(0.40),
                ..InitParams::default()
            },
            pnp: PnpParams::default(),
            limits: PointLimits::default(),
            bundle: BundleParams::default(),
            focal_px: 500.0,
            sigma_px: 1.0,
            cull_px: 4.0,
            window: 8,
            redundant_share: 0.9,
            redundant_views: 3,
            keyframe_ratio: 0.8,
            min_tracks: 250,
            max_keyframe_gap: 10,
            min_init_tracks: 80,
            max_init_frames: 30,
            min_inliers: 15,
            reinit_after_lost: 45,
            reloc_min_inliers: 30,
            seed: 1,
        }
    }
}

/// Where the path stands.
#[derive(Debug, Clone)]
enum State {
    /// No map and no reference yet.
    Empty,
    /// No map: waiting for a second view of the reference (its index in the frames, time, and
    /// the tracks' normalised points there by id).
    Initialising {
        reference_t_ns: i64,
        reference_frame: usize,
        at_reference: Vec<(u64, Vector2<f64>)>,
    },
    /// A map to track against.
    Tracking,
}

/// Joining two maps: an old point and a new one closer than this in the frame (px) give a
/// ratio of depths, the scale between the maps...
const JOIN_PAIR_RADIUS_PX: f64 = 30.0;
/// ... from at least this many pairs (else the ratio of the median depths).
const JOIN_MIN_PAIRS: usize = 10;

/// A map given up after a long loss, kept to be joined again where it is seen (module docs,
/// step 6): the map, its last keyframe, and where its poses end in the trajectory.
#[derive(Debug, Clone)]
struct GivenUp {
    map: MonoMap,
    view: KeyframeView,
    /// The index in `body_poses` of the first pose after the last one the map found: from there
    /// on, the lost frames' predictions, then the next map's poses.
    first_after: usize,
}

/// The running monocular odometry.
pub struct MonoOdometry {
    params: MonoParams,
    camera: Camera,
    body_from_cam: Isometry3<f64>,
    inertial: Option<InertialAid>,
    state: State,
    pub map: MonoMap,
    tracks: Vec<FeatureTrack>,
    previous: Option<Pyramid>,
    /// The last two poses (`cam_from_world`) with their times, for the constant velocity.
    last: Option<(i64, Isometry3<f64>)>,
    before_last: Option<(i64, Isometry3<f64>)>,
    /// Inliers at the last keyframe, and frames since it.
    keyframe_inliers: usize,
    frames_since_keyframe: usize,
    lost_in_a_row: usize,
    last_bias_commit_ns: Option<i64>,
    next_id: u64,
    frame_index: usize,
    rng: ChaCha8Rng,
    /// Why the last initialisation attempt failed (while there is no map).
    pub last_init_failure: Option<String>,
    /// The last keyframe's image and its tracks with a live map point (pixel, point): what a
    /// lost frame is relocalised against.
    last_keyframe_view: Option<KeyframeView>,
    /// The map given up after a long loss, while it is not joined again.
    given_up: Option<GivenUp>,
    /// The index in `body_poses` of the current map's first pose.
    map_first_pose: usize,
    /// The points of maps joined into this one (in its frame): they are in the cloud, not
    /// tracked against.
    joined_points: Vec<Vector3<f64>>,
    /// Frames recovered by relocalisation after a loss (in the map they were lost in).
    pub relocalisations: usize,
    /// The first frame (index) with a pose from a map, how many maps were started, and how many
    /// of them were joined to the map given up before them.
    pub initialization_frame: Option<usize>,
    pub maps_started: usize,
    pub maps_joined: usize,
    pub keyframes: usize,
    /// Keyframes culled as redundant (of `keyframes`).
    pub keyframes_culled: usize,
    pub stage_ms: StageMs,
    pub statuses: Vec<FrameStatus>,
    /// `world_from_body` of every frame with a pose (from the first initialisation on).
    pub body_poses: Vec<StampedPose>,
}

impl MonoOdometry {
    /// Set up for `camera` (mounted at `body_from_cam`).
    pub fn new(camera: Camera, body_from_cam: Isometry3<f64>, mut params: MonoParams) -> Self {
        params.focal_px = 0.5 * (camera.fx + camera.fy);
        let f = params.focal_px;
        params.init.sigma = params.sigma_px / f;
        params.pnp.threshold = 5.991f64.sqrt() * params.sigma_px / f;
        params.pnp.lm.huber = Some(5.991f64.sqrt() * params.sigma_px / f);
        params.limits.max_reprojection_error = 2.0 * 5.991f64.sqrt() * params.sigma_px / f;
        params.pnp.min_inliers = params.min_inliers;
        Self {
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            params,
            camera,
            body_from_cam,
            inertial: None,
            state: State::Empty,
            map: MonoMap::default(),
            tracks: Vec::new(),
            previous: None,
            last: None,
            before_last: None,
            keyframe_inliers: 0,
            frames_since_keyframe: 0,
            lost_in_a_row: 0,
            last_bias_commit_ns: None,
            next_id: 0,
            frame_index: 0,
            last_init_failure: None,
            last_keyframe_view: None,
            given_up: None,
            map_first_pose: 0,
            joined_points: Vec::new(),
            relocalisations: 0,
            initialization_frame: None,
            maps_started: 0,
            maps_joined: 0,
            keyframes: 0,
            keyframes_culled: 0,
            stage_ms: StageMs::default(),
            statuses: Vec::new(),
            body_poses: Vec::new(),
        }
    }

    /// Aid the odometry with a gyro (the rotation prediction and its bias).
    #[must_use]
    pub fn with_inertial(mut self, aid: InertialAid) -> Self {
        self.inertial = Some(aid);
        self
    }

    /// The gyro bias estimate (rad/s, IMU frame), when a gyro aids the odometry.
    pub fn gyro_bias_rad_s(&self) -> Option<nalgebra::Vector3<f64>> {
        self.inertial
            .as_ref()
            .and_then(InertialAid::gyro_bias_rad_s)
    }

    /// Process one gray frame.
    pub fn push(&mut self, t_ns: i64, image: &GrayImage) -> FrameStatus {
        let t0 = std::time::Instant::now();
        let pyramid = Pyramid::new(image, self.params.klt.levels);
        let rotation = self.predicted_rotation(t_ns);
        self.follow_tracks(&pyramid, rotation.as_ref());
        let t1 = std::time::Instant::now();
        let mut status = FrameStatus {
            t_ns,
            tracks: self.tracks.len(),
            correspondences: 0,
            inliers: 0,
            lost: false,
            source: PoseSource::Vision,
            keyframe: false,
        };
        if matches!(self.state, State::Tracking) {
            self.track_frame(t_ns, image, &pyramid, rotation, &mut status);
            if status.keyframe && self.given_up.is_some() {
                self.join(t_ns, &pyramid, &mut status);
            }
        } else if !self.resume(t_ns, &pyramid, &mut status) {
            self.initialise(t_ns, image, &pyramid, &mut status);
        }
        self.previous = Some(pyramid);
        self.frame_index += 1;
        let t2 = std::time::Instant::now();
        self.stage_ms.tracks += (t1 - t0).as_secs_f64() * 1e3;
        self.stage_ms.motion += (t2 - t1).as_secs_f64() * 1e3;
        self.statuses.push(status);
        status
    }

    /// The rotation `cam_cur_from_cam_prev` from the gyro between the last pose and `t_ns`.
    fn predicted_rotation(&self, t_ns: i64) -> Option<UnitQuaternion<f64>> {
        let (t_prev, _) = self.last?;
        let r = self.inertial.as_ref()?.body_rotation(t_prev, t_ns).ok()?;
        let q = self.body_from_cam.rotation;
        Some((q.inverse() * r.body0_from_body1 * q).inverse())
    }

    /// Follow every track into `next` (KLT from the previous frame, the guess moved by
    /// `rotation` when there is one) and undistort where each landed; tracks lost or leaving
    /// the camera's model are dropped.
    fn follow_tracks(&mut self, next: &Pyramid, rotation: Option<&UnitQuaternion<f64>>) {
        let Some(prev) = &self.previous else {
            return;
        };
        let points: Vec<(u64, Vector2<f64>)> =
            self.tracks.iter().map(|t| (t.id, t.pixel)).collect();
        let guesses: Option<Vec<Vector2<f64>>> = rotation.map(|r| {
            self.tracks
                .iter()
                .map(|t| {
                    let ray = nalgebra::Vector3::new(t.normalized.x, t.normalized.y, 1.0);
                    self.camera
                        .project(&(r * ray))
                        .map_or(Vector2::zeros(), |p| p - t.pixel)
                })
                .collect()
        });
        let found = track(prev, next, &points, guesses.as_deref(), &self.params.klt);
        let mut by_id: std::collections::HashMap<u64, Vector2<f64>> =
            found.iter().map(|t| (t.id, t.to)).collect();
        let camera = &self.camera;
        self.tracks.retain_mut(|t| {
            let Some(to) = by_id.remove(&t.id) else {
                return false;
            };
            let Ok(ray) = camera.unproject(&to) else {
                return false;
            };
            t.pixel = to;
            t.normalized = Vector2::new(ray.x, ray.y);
            true
        });
    }

    /// New corners away from the live tracks, born at keyframe `birth` (`None`: before a map).
    fn detect(&mut self, pyramid: &Pyramid, birth: Option<usize>) {
        let avoid: Vec<Vector2<f64>> = self.tracks.iter().map(|t| t.pixel).collect();
        let wanted = self
            .params
            .features
            .max_features
            .saturating_sub(self.tracks.len());
        if wanted == 0 {
            return;
        }
        let params = FeatureParams {
            max_features: wanted,
            ..self.params.features
        };
        for f in good_features(pyramid.base(), &params, &avoid) {
            let Ok(ray) = self.camera.unproject(&f.pixel) else {
                continue;
            };
            let normalized = Vector2::new(ray.x, ray.y);
            self.next_id += 1;
            self.tracks.push(FeatureTrack {
                id: self.next_id,
                pixel: f.pixel,
                normalized,
                birth: birth.map(|k| (k, normalized)),
                point: None,
            });
        }
    }

    /// Before a map: make this frame the reference, or try to initialise against it.
    fn initialise(
        &mut self,
        t_ns: i64,
        image: &GrayImage,
        pyramid: &Pyramid,
        status: &mut FrameStatus,
    ) {
        status.lost = true;
        status.source = PoseSource::Uninitialised;
        let restart = match &self.state {
            State::Initialising {
                reference_frame,
                at_reference,
                ..
            } => {
                let alive = self
                    .tracks
                    .iter()
                    .filter(|t| at_reference.binary_search_by_key(&t.id, |a| a.0).is_ok())
                    .count();
                alive < self.params.min_init_tracks
                    || self.frame_index - reference_frame > self.params.max_init_frames
            }
            State::Empty | State::Tracking => true,
        };
        if restart {
            self.start_reference(t_ns, pyramid);
            return;
        }
        let State::Initialising {
            reference_t_ns,
            at_reference,
            ..
        } = &self.state
        else {
            return;
        };
        let reference_t_ns = *reference_t_ns;
        let (ids, pairs): (Vec<u64>, Vec<Correspondence>) = self
            .tracks
            .iter()
            .filter_map(|t| {
                let i = at_reference.binary_search_by_key(&t.id, |a| a.0).ok()?;
                Some((t.id, (at_reference[i].1, t.normalized)))
            })
            .unzip();
        status.correspondences = pairs.len();
        let init = match initialize(&pairs, &self.params.init, &mut self.rng) {
            Ok(init) => init,
            Err(e) => {
                let mut moved: Vec<f64> = pairs.iter().map(|(a, b)| (b - a).norm()).collect();
                moved.sort_by(f64::total_cmp);
                let median_px = moved
                    .get(moved.len() / 2)
                    .map_or(0.0, |m| m * self.params.focal_px);
                self.last_init_failure = Some(format!(
                    "the tracks moved a median {median_px:.1} px from the reference (frame {}); last attempt: {e}",
                    self.frame_index
                ));
                return;
            }
        };
        // The map: the reference at the origin, this frame at the two views' pose.
        let map = MonoMap::default();
        self.map = map;
        let k0 = self.map.add_keyframe(reference_t_ns, Isometry3::identity());
        let k1 = self.map.add_keyframe(t_ns, init.cam2_from_cam1);
        let mut id_to_point = std::collections::HashMap::new();
        for p in &init.points {
            let (a, b) = pairs[p.index];
            let index = self.map.add_point(p.p_in_cam1, vec![(k0, a), (k1, b)]);
            id_to_point.insert(ids[p.index], index);
        }
        for t in &mut self.tracks {
            t.point = id_to_point.get(&t.id).copied();
            t.birth = None;
        }
        // Tracks of the reference that did not make a point are born at this keyframe.
        for t in self.tracks.iter_mut().filter(|t| t.point.is_none()) {
            t.birth = Some((k1, t.normalized));
        }
        self.state = State::Tracking;
        self.maps_started += 1;
        self.keyframes += 2;
        self.initialization_frame.get_or_insert(self.frame_index);
        self.keyframe_inliers = init.points.len();
        self.frames_since_keyframe = 0;
        self.lost_in_a_row = 0;
        status.lost = false;
        status.source = PoseSource::Vision;
        status.inliers = init.points.len();
        status.keyframe = true;
        self.before_last = None;
        self.last = None;
        self.map_first_pose = self.body_poses.len();
        // The reference's pose, unless an earlier map already gave its frame one (a restart).
        if self
            .body_poses
            .last()
            .is_none_or(|p| p.t_ns < reference_t_ns)
        {
            self.record_pose(reference_t_ns, Isometry3::identity());
        }
        self.record_pose(t_ns, init.cam2_from_cam1);
        self.remember_keyframe_view(image);
        self.detect(pyramid, Some(k1));
    }

    /// This frame becomes the initialisation's reference: fresh corners, no map.
    fn start_reference(&mut self, t_ns: i64, pyramid: &Pyramid) {
        self.tracks.clear();
        self.map = MonoMap::default();
        self.detect(pyramid, None);
        let mut at_reference: Vec<(u64, Vector2<f64>)> =
            self.tracks.iter().map(|t| (t.id, t.normalized)).collect();
        at_reference.sort_by_key(|a| a.0);
        self.state = State::Initialising {
            reference_t_ns: t_ns,
            reference_frame: self.frame_index,
            at_reference,
        };
    }

    /// The predicted `cam_from_world`: constant velocity in SE(3) from the last two poses, the
    /// rotation from the gyro where there is one.
    fn predicted_pose(&self, t_ns: i64, rotation: Option<UnitQuaternion<f64>>) -> Isometry3<f64> {
        let Some((t1, last)) = self.last else {
            return Isometry3::identity();
        };
        let mut step = match self.before_last {
            Some((t0, before)) if t1 > t0 => {
                // The motion per nanosecond, scaled to this frame's interval.
                let delta = last * before.inverse();
                let s = (t_ns - t1) as f64 / (t1 - t0) as f64;
                crate::geometry::se3::exp(&(crate::geometry::se3::log(&delta) * s))
            }
            _ => Isometry3::identity(),
        };
        if let Some(r) = rotation {
            step.rotation = r;
        }
        step * last
    }

    /// The gyro's prior on the rotation of `cam_from_world` at `t_ns`: the rotation since the
    /// last keyframe on top of the keyframe's, with the gyro's covariance (its noise and the
    /// bias's uncertainty) turned into the camera frame and onto the prior's right perturbation.
    /// Weighed against observations of [`MonoParams::sigma_px`].
    fn rotation_prior(&self, t_ns: i64) -> Option<PnpRotationPrior> {
        let kf = self.map.keyframes.last()?;
        let r = self.inertial.as_ref()?.body_rotation(kf.t_ns, t_ns).ok()?;
        let q = self.body_from_cam.rotation;
        // cam_kf_from_cam = R Exp(e_c), e_c in the camera frame.
        let kf_from_cam = q.inverse() * r.body0_from_body1 * q;
        let a = q.inverse().to_rotation_matrix().into_inner();
        let cov_cam = a * r.cov_rad2 * a.transpose();
        // cam_from_world = Exp(-e_c) R_p = R_p Exp(-R_pᵀ e_c).
        let rotation = kf_from_cam.inverse() * kf.cam_from_world.rotation;
        let b = rotation.inverse().to_rotation_matrix().into_inner();
        Some(PnpRotationPrior {
            prior: RotationPrior {
                rotation,
                cov_rad2: b * cov_cam * b.transpose(),
            },
            sigma_obs: self.params.sigma_px / self.params.focal_px,
        })
    }

    /// Record a frame's pose (`cam_from_world`) in the trajectory and the motion model.
    fn record_pose(&mut self, t_ns: i64, cam_from_world: Isometry3<f64>) {
        self.before_last = self.last;
        self.last = Some((t_ns, cam_from_world));
        self.body_poses.push(StampedPose {
            t_ns,
            world_from_frame: cam_from_world.inverse() * self.body_from_cam.inverse(),
        });
    }

    /// With a map: PnP against it, a keyframe when due, or the prediction when lost.
    fn track_frame(
        &mut self,
        t_ns: i64,
        image: &GrayImage,
        pyramid: &Pyramid,
        rotation: Option<UnitQuaternion<f64>>,
        status: &mut FrameStatus,
    ) {
        let predicted = self.predicted_pose(t_ns, rotation);
        let with_point: Vec<(usize, PnpCorrespondence)> = self
            .tracks
            .iter()
            .enumerate()
            .filter_map(|(i, t)| {
                let p = &self.map.points[t.point?];
                (!p.bad).then_some((
                    i,
                    PnpCorrespondence {
                        p_in_world: p.p_in_world,
                        observed: t.normalized,
                    },
                ))
            })
            .collect();
        status.correspondences = with_point.len();
        let correspondences: Vec<PnpCorrespondence> = with_point.iter().map(|(_, c)| *c).collect();
        let prior = self.rotation_prior(t_ns);
        let fit = ransac_pnp_with_prior(
            &correspondences,
            &self.params.pnp,
            prior.as_ref(),
            &mut self.rng,
        )
        .ok()
        .filter(|f| f.inlier_count >= self.params.min_inliers);
        let relocalised = fit.is_none();
        let Some(fit) = fit.or_else(|| self.relocalise(t_ns, pyramid, &predicted)) else {
            status.lost = true;
            status.source = if rotation.is_some() {
                PoseSource::Inertial
            } else {
                PoseSource::ConstantVelocity
            };
            self.lost_in_a_row += 1;
            self.record_pose(t_ns, predicted);
            if self.lost_in_a_row >= self.params.reinit_after_lost {
                self.give_up();
                self.start_reference(t_ns, pyramid);
            }
            return;
        };
        self.lost_in_a_row = 0;
        status.inliers = fit.inlier_count;
        // Tracks whose point is an outlier have slipped (or the point is wrong): dropped. (A
        // relocalised frame's tracks are its inliers already.)
        if !relocalised {
            let mut drop = vec![false; self.tracks.len()];
            for ((i, _), inlier) in with_point.iter().zip(&fit.inliers) {
                drop[*i] = !inlier;
            }
            let mut k = 0;
            self.tracks.retain(|_| {
                k += 1;
                !drop[k - 1]
            });
        } else {
            // The constant velocity restarts here, not from the predicted poses of the gap.
            self.last = None;
        }
        let pose = fit.cam_from_world;
        self.frames_since_keyframe += 1;
        let due = (fit.inlier_count as f64)
            < self.params.keyframe_ratio * self.keyframe_inliers as f64
            || self.tracks.len() < self.params.min_tracks
            || self.frames_since_keyframe >= self.params.max_keyframe_gap;
        if !due {
            self.record_pose(t_ns, pose);
            return;
        }
        let pose = self.take_keyframe(t_ns, pose, pyramid, image);
        status.keyframe = true;
        self.keyframe_inliers = fit.inlier_count;
        self.record_pose(t_ns, pose);
    }

    /// Make this frame (at `cam_from_world`) a keyframe (module docs, step 4); its pose after
    /// the local bundle adjustment.
    fn take_keyframe(
        &mut self,
        t_ns: i64,
        cam_from_world: Isometry3<f64>,
        pyramid: &Pyramid,
        image: &GrayImage,
    ) -> Isometry3<f64> {
        let kf = self.map.add_keyframe(t_ns, cam_from_world);
        self.map.extend(kf, &mut self.tracks, &self.params);
        let (inertial, body_from_cam) = (self.inertial.as_ref(), &self.body_from_cam);
        let prior = |t0: i64, t1: i64| keyframe_rotation_prior(inertial?, body_from_cam, t0, t1);
        self.map.local_bundle_adjustment(&self.params, &prior);
        let births: Vec<usize> = self
            .tracks
            .iter()
            .filter(|t| t.point.is_none())
            .filter_map(|t| t.birth.map(|b| b.0))
            .collect();
        let (culled, _) = self.map.cull_redundant_keyframes(&births, &self.params);
        self.keyframes_culled += culled;
        for t in &mut self.tracks {
            if t.point.is_some_and(|p| self.map.points[p].bad) {
                t.point = None;
                t.birth = Some((kf, t.normalized));
            }
        }
        self.keyframes += 1;
        self.frames_since_keyframe = 0;
        let pose = self.map.keyframes[kf].cam_from_world;
        self.teach_bias(kf);
        self.remember_keyframe_view(image);
        self.detect(pyramid, Some(kf));
        pose
    }

    /// Keep this keyframe's image and its tracks with a live map point for relocalisation.
    fn remember_keyframe_view(&mut self, image: &GrayImage) {
        let seen: Vec<(Vector2<f64>, usize)> = self
            .tracks
            .iter()
            .filter_map(|t| {
                t.point
                    .filter(|&p| !self.map.points[p].bad)
                    .map(|p| (t.pixel, p))
            })
            .collect();
        let Some(kf) = self.map.keyframes.last() else {
            return;
        };
        self.last_keyframe_view = Some(KeyframeView {
            t_ns: kf.t_ns,
            cam_from_world: kf.cam_from_world,
            image: image.clone(),
            seen,
        });
    }

    /// The rotation `cam_frame_from_cam_keyframe` by the gyro from `keyframe_t_ns` to `t_ns`.
    fn gyro_from_keyframe(&self, keyframe_t_ns: i64, t_ns: i64) -> Option<UnitQuaternion<f64>> {
        let r = self
            .inertial
            .as_ref()?
            .body_rotation(keyframe_t_ns, t_ns)
            .ok()?;
        let q = self.body_from_cam.rotation;
        Some((q.inverse() * r.body0_from_body1 * q).inverse())
    }

    /// The tracks start anew on `found` (a relocalisation's inliers), each with its map point.
    fn restart_tracks(&mut self, found: FoundTracks) {
        self.tracks.clear();
        for (pixel, normalized, point) in found {
            self.next_id += 1;
            self.tracks.push(FeatureTrack {
                id: self.next_id,
                pixel,
                normalized,
                birth: None,
                point: Some(point),
            });
        }
    }

    /// A lost frame found again in the map against its last keyframe ([`reloc`]: the guesses
    /// from the predicted pose, else from the registration of the images). On success the
    /// tracks start anew on the inliers, each with its map point (the frame is then tracked as
    /// any other, and becomes a keyframe when its inliers are few against the last keyframe's).
    fn relocalise(
        &mut self,
        t_ns: i64,
        next: &Pyramid,
        predicted: &Isometry3<f64>,
    ) -> Option<PnpFit> {
        let view = self.last_keyframe_view.as_ref()?;
        let frame_from_keyframe = self
            .gyro_from_keyframe(view.t_ns, t_ns)
            .unwrap_or(predicted.rotation * view.cam_from_world.rotation.inverse());
        let hints = Hints {
            predicted: Some(*predicted),
            frame_from_keyframe: Some(frame_from_keyframe),
        };
        let lookup = Lookup {
            camera: &self.camera,
            params: &self.params,
            map: &self.map,
            view,
        };
        let (fit, found) = lookup.find(next, &hints, &mut self.rng)?;
        self.restart_tracks(found);
        self.relocalisations += 1;
        Some(fit)
    }

    /// The map is given up after a long loss: kept, with its last keyframe, to be joined again.
    /// One map is kept: when one given up earlier is still apart, the one with more keyframes
    /// (a map started on the marine snow of a blackout lives a few frames); the other stays
    /// apart in the trajectory.
    fn give_up(&mut self) {
        let Some(view) = self.last_keyframe_view.take() else {
            return;
        };
        let Some(first_after) = self.body_poses.len().checked_sub(self.lost_in_a_row) else {
            return;
        };
        if self
            .given_up
            .as_ref()
            .is_some_and(|g| g.map.live_keyframes() >= self.map.live_keyframes())
        {
            return;
        }
        self.given_up = Some(GivenUp {
            map: std::mem::take(&mut self.map),
            view,
            first_after,
        });
    }

    /// The frame `next` looked for in the map given up last (the registration's guesses, the
    /// gyro's rotation where there is one).
    fn find_in_given_up(&mut self, t_ns: i64, next: &Pyramid) -> Option<(PnpFit, FoundTracks)> {
        let given = self.given_up.as_ref()?;
        let hints = Hints {
            predicted: None,
            frame_from_keyframe: self.gyro_from_keyframe(given.view.t_ns, t_ns),
        };
        let lookup = Lookup {
            camera: &self.camera,
            params: &self.params,
            map: &given.map,
            view: &given.view,
        };
        lookup.find(next, &hints, &mut self.rng)
    }

    /// Before a new map exists: the frame found in the map given up, which then goes on (the
    /// lost frames' predicted poses replaced by the interpolation between the last pose it
    /// found and this one). Whether it was.
    fn resume(&mut self, t_ns: i64, next: &Pyramid, status: &mut FrameStatus) -> bool {
        let Some((fit, found)) = self.find_in_given_up(t_ns, next) else {
            return false;
        };
        let Some(given) = self.given_up.take() else {
            return false;
        };
        self.map = given.map;
        self.last_keyframe_view = Some(given.view);
        self.restart_tracks(found);
        self.state = State::Tracking;
        self.relocalisations += 1;
        self.take_up_again(&fit);
        let end = self.world_from_body(&fit.cam_from_world);
        self.bridge(given.first_after, self.body_poses.len(), t_ns, &end);
        self.before_last = None;
        self.last = None;
        status.tracks = self.tracks.len();
        status.correspondences = fit.inlier_count;
        status.inliers = fit.inlier_count;
        status.lost = false;
        status.source = PoseSource::Vision;
        self.record_pose(t_ns, fit.cam_from_world);
        true
    }

    /// At a keyframe of a map started after a long loss: the frame found in the map given up
    /// joins the two (module docs, step 6). The new map's poses and points are moved into the
    /// old one's frame by the similarity that puts this frame at both poses, its scale the
    /// ratio of the depths of the two maps' points seen here; the lost frames between them are
    /// interpolated; tracking goes on in the old map, the new one's points kept for the cloud.
    fn join(&mut self, t_ns: i64, next: &Pyramid, status: &mut FrameStatus) {
        let Some((_, cam_from_new)) = self.last.filter(|l| l.0 == t_ns) else {
            return;
        };
        let Some((fit, found)) = self.find_in_given_up(t_ns, next) else {
            return;
        };
        let Some(given) = self.given_up.take() else {
            return;
        };
        let cam_from_old = fit.cam_from_world;
        let old: Vec<(Vector2<f64>, f64)> = found
            .iter()
            .map(|(pixel, _, p)| {
                (
                    *pixel,
                    depth(&cam_from_old, &given.map.points[*p].p_in_world),
                )
            })
            .collect();
        let new: Vec<(Vector2<f64>, f64)> = self
            .tracks
            .iter()
            .filter_map(|t| {
                let p = self.map.points.get(t.point?).filter(|p| !p.bad)?;
                Some((t.pixel, depth(&cam_from_new, &p.p_in_world)))
            })
            .collect();
        let Some(scale) = depth_ratio(&old, &new, JOIN_PAIR_RADIUS_PX, JOIN_MIN_PAIRS)
            .filter(|s| s.is_finite() && *s > 0.0)
        else {
            self.given_up = Some(given);
            return;
        };
        // old_from_new(x) = cam_from_old⁻¹ (scale · cam_from_new(x)).
        let rotation = cam_from_old.rotation.inverse() * cam_from_new.rotation;
        let translation = cam_from_old.rotation.inverse()
            * (scale * cam_from_new.translation.vector - cam_from_old.translation.vector);
        let move_point = |p: &Vector3<f64>| scale * (rotation * p) + translation;
        let cam_from_body = self.body_from_cam.inverse();
        for p in &mut self.body_poses[self.map_first_pose..] {
            let world_from_cam = p.world_from_frame * self.body_from_cam;
            let moved = Isometry3::from_parts(
                move_point(&world_from_cam.translation.vector).into(),
                rotation * world_from_cam.rotation,
            );
            p.world_from_frame = moved * cam_from_body;
        }
        if let Some(first) = self.body_poses.get(self.map_first_pose).copied() {
            self.bridge(
                given.first_after,
                self.map_first_pose,
                first.t_ns,
                &first.world_from_frame,
            );
        }
        self.joined_points.extend(
            self.map
                .points
                .iter()
                .filter(|p| !p.bad)
                .map(|p| move_point(&p.p_in_world)),
        );
        self.map = given.map;
        self.last_keyframe_view = Some(given.view);
        self.restart_tracks(found);
        self.maps_joined += 1;
        self.take_up_again(&fit);
        // This frame's pose is the old map's.
        if let Some(last) = self.body_poses.last_mut() {
            last.world_from_frame = cam_from_old.inverse() * cam_from_body;
        }
        self.before_last = None;
        self.last = Some((t_ns, cam_from_old));
        status.tracks = self.tracks.len();
        status.inliers = fit.inlier_count;
    }

    /// The counters of a map taken up again at a frame found in it by `fit`.
    fn take_up_again(&mut self, fit: &PnpFit) {
        self.lost_in_a_row = 0;
        self.keyframe_inliers = fit.inlier_count;
        self.frames_since_keyframe = 0;
        // The next bias measurement spans the loss, from the map's last keyframe.
        self.last_bias_commit_ns = self.map.keyframes.last().map(|k| k.t_ns);
    }

    /// `world_from_body` of a camera at `cam_from_world`.
    fn world_from_body(&self, cam_from_world: &Isometry3<f64>) -> Isometry3<f64> {
        cam_from_world.inverse() * self.body_from_cam.inverse()
    }

    /// The poses `body_poses[from..to]` (lost frames' predictions) replaced by the
    /// interpolation in time between the pose before them and `end` (`world_from_body` at
    /// `end_t_ns`): the translation linear, the rotation by slerp.
    fn bridge(&mut self, from: usize, to: usize, end_t_ns: i64, end: &Isometry3<f64>) {
        let Some(start) = from
            .checked_sub(1)
            .and_then(|i| self.body_poses.get(i).copied())
        else {
            return;
        };
        let span = (end_t_ns - start.t_ns) as f64;
        if span <= 0.0 {
            return;
        }
        let to = to.min(self.body_poses.len());
        for p in self.body_poses.iter_mut().take(to).skip(from) {
            let f = ((p.t_ns - start.t_ns) as f64 / span).clamp(0.0, 1.0);
            p.world_from_frame = start.world_from_frame.lerp_slerp(end, f);
        }
    }

    /// The vision rotation from the previous keyframe to keyframe `kf` teaches the gyro bias;
    /// the measurement of the interval before is committed.
    fn teach_bias(&mut self, kf: usize) {
        let Some(aid) = self.inertial.as_mut().filter(|a| a.has_gyro()) else {
            return;
        };
        if kf == 0 {
            return;
        }
        let (a, b) = (self.map.keyframes[kf - 1], self.map.keyframes[kf]);
        let q = self.body_from_cam.rotation;
        // body_a_from_body_b = body_from_cam cam_a_from_cam_b cam_from_body.
        let cam_a_from_cam_b = a.cam_from_world.rotation * b.cam_from_world.rotation.inverse();
        let body = q * cam_a_from_cam_b * q.inverse();
        let elapsed = self
            .last_bias_commit_ns
            .map_or(0.0, |t| (a.t_ns - t) as f64 * 1e-9);
        aid.commit_bias(elapsed);
        self.last_bias_commit_ns = Some(a.t_ns);
        aid.observe_vision(a.t_ns, b.t_ns, &body);
    }

    /// Live map points (with those of the maps joined into it).
    pub fn map_points(&self) -> usize {
        self.map.live_points() + self.joined_points.len()
    }

    /// The live map points in the world, with those of the maps joined into it (for
    /// `cloud.ply`).
    pub fn points_in_world(&self) -> Vec<nalgebra::Vector3<f64>> {
        self.map
            .points
            .iter()
            .filter(|p| !p.bad)
            .map(|p| p.p_in_world)
            .chain(self.joined_points.iter().copied())
            .collect()
    }
}

/// The gyro's rotation between two keyframe times as a prior on `cam1_from_cam0` (with the
/// covariance of a right perturbation), for the local bundle adjustment.
fn keyframe_rotation_prior(
    inertial: &InertialAid,
    body_from_cam: &Isometry3<f64>,
    t0_ns: i64,
    t1_ns: i64,
) -> Option<RotationPrior> {
    let r = inertial.body_rotation(t0_ns, t1_ns).ok()?;
    let q = body_from_cam.rotation;
    let a = q.inverse().to_rotation_matrix().into_inner();
    let cam0_from_cam1 = q.inverse() * r.body0_from_body1 * q;
    let m = cam0_from_cam1.to_rotation_matrix().into_inner();
    Some(RotationPrior {
        rotation: cam0_from_cam1.inverse(),
        cov_rad2: m * (a * r.cov_rad2 * a.transpose()) * m.transpose(),
    })
}
