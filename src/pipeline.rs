//! Orchestration of the stereo / trinocular path, frame by frame (no compute of its own):
//! rectify every camera, disparity of the rectified reference image (multi-baseline for the
//! trinocular rig), KLT tracks in the reference camera from the current keyframe (seeded with
//! each track's last position), 3D-3D correspondences from the disparities at the keyframe and
//! the frame with the error model, RANSAC over Horn's closed form, Levenberg-Marquardt on the
//! inliers, and the pose as the keyframe's pose times the motion from it. Measuring against a
//! keyframe rather than the previous frame keeps the per-frame errors from adding up while the
//! keyframe lasts. A new keyframe (with fresh features) is taken when the inliers fall below
//! `keyframe_inlier_ratio` of the keyframe's features or below `min_tracks / 2`.
//!
//! Frames where the motion cannot be estimated (too few tracks, no consensus) keep the
//! previous frame's motion (constant velocity), are counted as tracking-lost, and start a new
//! keyframe. The IMU and the map come in later stages.

use std::time::Instant;

use image::GrayImage;
use nalgebra::{Isometry3, Vector2};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use serde::Serialize;

use crate::eval::formats::{PoseMatrix, Trajectory, TrajectoryFormat, TrajectoryPose};
use crate::eval::{Alignment, EvalParams, evaluate};
use crate::geometry::lm::{LmParams, PointPair, refine};
use crate::geometry::ransac::{RansacParams, ransac_rigid};
use crate::io::tum::StampedPose;
use crate::rig::Calibration;
use crate::rig::calib::PairOrientation;
use crate::stereo::disparity::{Along, DisparityParams, Partner};
use crate::stereo::points::{ErrorModel, RectifiedGeometry};
use crate::stereo::rectify::{Rectification, RectifyError, RectifyParams};
use crate::stereo::{DisparityMap, compute_disparity_multi};
use crate::track::features::{FeatureParams, good_features};
use crate::track::klt::{KltParams, Pyramid, track};

/// Parameters of the odometry.
#[derive(Debug, Clone, PartialEq)]
pub struct VoParams {
    pub disparity: DisparityParams,
    pub features: FeatureParams,
    pub klt: KltParams,
    pub ransac: RansacParams,
    pub lm: LmParams,
    pub error_model: ErrorModel,
    /// A keyframe is replaced when fewer inliers than half this remain.
    pub min_tracks: usize,
    /// ... or fewer than this fraction of its features.
    pub keyframe_inlier_ratio: f64,
    pub seed: u64,
}

impl Default for VoParams {
    fn default() -> Self {
        Self {
            disparity: DisparityParams::default(),
            features: FeatureParams::default(),
            klt: KltParams::default(),
            ransac: RansacParams::default(),
            lm: LmParams::default(),
            error_model: ErrorModel::default(),
            min_tracks: 300,
            keyframe_inlier_ratio: 0.3,
            seed: 1,
        }
    }
}

/// Time spent per stage, summed over the frames (milliseconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageMs {
    pub rectify: f64,
    pub disparity: f64,
    pub tracks: f64,
    pub motion: f64,
}

/// What happened at one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameStatus {
    pub t_ns: i64,
    pub tracks: usize,
    pub correspondences: usize,
    pub inliers: usize,
    pub lost: bool,
}

/// Errors setting up the odometry.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("rectification: {0}")]
    Rectify(#[from] RectifyError),
    #[error("{0}")]
    Setup(String),
}

/// The frame that tracks and motions are measured from.
struct Keyframe {
    pyramid: Pyramid,
    disparity: DisparityMap,
    world_from_rect: Isometry3<f64>,
    /// Features in the keyframe, and where each was last seen.
    points: Vec<(u64, Vector2<f64>)>,
    last_seen: Vec<Vector2<f64>>,
}

/// The running odometry.
pub struct StereoOdometry {
    params: VoParams,
    rect: Rectification,
    geometry: RectifiedGeometry,
    /// (rectified camera index in the remap, direction, baseline ratio) of each partner.
    partners: Vec<(usize, Along, f32)>,
    body_from_rect: Isometry3<f64>,
    world_from_rect: Isometry3<f64>,
    /// The previous frame's motion `cur_from_prev` (constant velocity).
    last_motion: Isometry3<f64>,
    keyframe: Option<Keyframe>,
    next_id: u64,
    /// Keyframes taken so far.
    pub keyframes: usize,
    rng: ChaCha8Rng,
    pub stage_ms: StageMs,
    pub statuses: Vec<FrameStatus>,
    pub body_poses: Vec<StampedPose>,
}

impl StereoOdometry {
    /// Set up for the cameras `cameras` of `calib` (reference first), starting at
    /// `world_from_body` (identity, or the ground truth's first pose).
    ///
    /// # Errors
    /// A calibration that cannot be rectified, or fewer than two cameras.
    pub fn new(
        calib: &Calibration,
        cameras: &[usize],
        world_from_body: Isometry3<f64>,
        params: VoParams,
    ) -> Result<Self, PipelineError> {
        if cameras.len() < 2 {
            return Err(PipelineError::Setup(
                "stereo odometry needs at least two cameras".into(),
            ));
        }
        let rect = Rectification::new(calib, cameras, &RectifyParams::default())?;
        let mut pairs = rect.pairs().to_vec();
        pairs.sort_by_key(|p| p.orientation != PairOrientation::Horizontal);
        if pairs.iter().any(|p| p.baseline_m <= 0.0) {
            return Err(PipelineError::Setup(
                "partners must sit right of / below the reference camera".into(),
            ));
        }
        let b0 = pairs[0].baseline_m;
        let along0 = if pairs[0].orientation == PairOrientation::Horizontal {
            Along::X
        } else {
            Along::Y
        };
        let partners = pairs
            .iter()
            .map(|p| {
                let along = if p.orientation == PairOrientation::Horizontal {
                    Along::X
                } else {
                    Along::Y
                };
                let index = cameras.iter().position(|&c| c == p.other).unwrap_or(0);
                (index, along, (p.baseline_m / b0) as f32)
            })
            .collect();
        if along0 != Along::X {
            return Err(PipelineError::Setup(
                "the first pair must be horizontal".into(),
            ));
        }
        let cam = rect.camera();
        let geometry = RectifiedGeometry {
            focal_px: cam.fx,
            cx: cam.cx,
            cy: cam.cy,
            baseline_m: b0,
        };
        let body_from_rect = rect
            .body_from_rect(cameras[0])
            .ok_or_else(|| PipelineError::Setup("no rectified reference".into()))?;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(params.seed),
            params,
            geometry,
            partners,
            body_from_rect,
            world_from_rect: world_from_body * body_from_rect,
            last_motion: Isometry3::identity(),
            keyframe: None,
            next_id: 0,
            keyframes: 0,
            rect,
            stage_ms: StageMs::default(),
            statuses: Vec::new(),
            body_poses: Vec::new(),
        })
    }

    /// `body_from_rect` of the reference camera.
    pub fn body_from_rect(&self) -> Isometry3<f64> {
        self.body_from_rect
    }

    /// Process one synchronised frame (images in the order of `cameras` given to `new`).
    ///
    /// # Errors
    /// Images that do not match the calibration.
    pub fn push(&mut self, t_ns: i64, images: &[GrayImage]) -> Result<FrameStatus, PipelineError> {
        let start = Instant::now();
        let rectified = images
            .iter()
            .enumerate()
            .map(|(i, img)| self.rect.remap(self.rect.cameras()[i], img))
            .collect::<Result<Vec<_>, _>>()?;
        let t1 = Instant::now();
        let partners: Vec<Partner<'_>> = self
            .partners
            .iter()
            .map(|&(i, along, ratio)| Partner {
                image: &rectified[i],
                along,
                ratio,
            })
            .collect();
        let disparity = compute_disparity_multi(&rectified[0], &partners, &self.params.disparity)
            .map_err(|e| PipelineError::Setup(e.to_string()))?;
        let t2 = Instant::now();
        let pyramid = Pyramid::new(&rectified[0], self.params.klt.levels);
        let mut status = FrameStatus {
            t_ns,
            tracks: 0,
            correspondences: 0,
            inliers: 0,
            lost: false,
        };
        let mut t3 = Instant::now();
        let mut new_keyframe = self.keyframe.is_none();
        let mut seen = None;
        if let Some(kf) = &self.keyframe {
            let guesses: Vec<Vector2<f64>> = kf
                .points
                .iter()
                .zip(&kf.last_seen)
                .map(|(p, s)| s - p.1)
                .collect();
            let tracks = track(
                &kf.pyramid,
                &pyramid,
                &kf.points,
                Some(&guesses),
                &self.params.klt,
            );
            t3 = Instant::now();
            status.tracks = tracks.len();
            let pairs: Vec<PointPair> = tracks
                .iter()
                .filter_map(|t| {
                    let da = disparity_at(&kf.disparity, &t.from)?;
                    let db = disparity_at(&disparity, &t.to)?;
                    let a = self.geometry.stereo_point(
                        t.from.x,
                        t.from.y,
                        f64::from(da),
                        &self.params.error_model,
                        None,
                    )?;
                    let b = self.geometry.stereo_point(
                        t.to.x,
                        t.to.y,
                        f64::from(db),
                        &self.params.error_model,
                        None,
                    )?;
                    Some(PointPair {
                        p_in_a: a.p_in_rect,
                        cov_a: a.cov_in_rect,
                        p_in_b: b.p_in_rect,
                        cov_b: b.cov_in_rect,
                    })
                })
                .collect();
            status.correspondences = pairs.len();
            let previous = self.world_from_rect;
            match ransac_rigid(&pairs, &self.params.ransac, &mut self.rng) {
                Ok(fit) => {
                    let inliers: Vec<PointPair> = pairs
                        .iter()
                        .zip(&fit.inliers)
                        .filter(|(_, f)| **f)
                        .map(|(p, _)| *p)
                        .collect();
                    let report = refine(&fit.b_from_a, &inliers, &self.params.lm);
                    status.inliers = inliers.len();
                    self.world_from_rect = kf.world_from_rect * report.b_from_a.inverse();
                }
                Err(_) => {
                    status.lost = true;
                    self.world_from_rect = previous * self.last_motion.inverse();
                }
            }
            self.last_motion = self.world_from_rect.inverse() * previous;
            let enough = status.inliers as f64
                >= self.params.keyframe_inlier_ratio * kf.points.len() as f64
                && status.inliers * 2 >= self.params.min_tracks;
            new_keyframe = status.lost || !enough;
            // Where each keyframe feature was seen now (the next frame's guess).
            let mut last = kf.last_seen.clone();
            for t in &tracks {
                if let Some(k) = kf.points.iter().position(|p| p.0 == t.id) {
                    last[k] = t.to;
                }
            }
            seen = Some(last);
        }
        let t4 = Instant::now();
        if new_keyframe {
            let features = good_features(pyramid.base(), &self.params.features, &[]);
            let points: Vec<(u64, Vector2<f64>)> = features
                .iter()
                .map(|f| {
                    self.next_id += 1;
                    (self.next_id, f.pixel)
                })
                .collect();
            let last_seen = points.iter().map(|p| p.1).collect();
            self.keyframe = Some(Keyframe {
                pyramid,
                disparity,
                world_from_rect: self.world_from_rect,
                points,
                last_seen,
            });
            self.keyframes += 1;
        } else if let (Some(kf), Some(last)) = (self.keyframe.as_mut(), seen) {
            kf.last_seen = last;
        }
        let t5 = Instant::now();
        self.stage_ms.rectify += (t1 - start).as_secs_f64() * 1e3;
        self.stage_ms.disparity += (t2 - t1).as_secs_f64() * 1e3;
        self.stage_ms.tracks += ((t3 - t2) + (t5 - t4)).as_secs_f64() * 1e3;
        self.stage_ms.motion += (t4 - t3).as_secs_f64() * 1e3;
        self.body_poses.push(StampedPose {
            t_ns,
            world_from_frame: self.world_from_rect * self.body_from_rect.inverse(),
        });
        self.statuses.push(status);
        Ok(status)
    }
}

/// The disparity at a sub-pixel position: bilinear between the four neighbours when all are
/// valid and agree within 1 px (no interpolation across depth edges).
pub fn disparity_at(map: &DisparityMap, p: &Vector2<f64>) -> Option<f32> {
    if !(p.x >= 0.0 && p.y >= 0.0) {
        return None;
    }
    let (x0, y0) = (p.x.floor() as usize, p.y.floor() as usize);
    let (fx, fy) = ((p.x - x0 as f64) as f32, (p.y - y0 as f64) as f32);
    let (a, b, c, d) = (
        map.get(x0, y0)?,
        map.get(x0 + 1, y0)?,
        map.get(x0, y0 + 1)?,
        map.get(x0 + 1, y0 + 1)?,
    );
    let (lo, hi) = (a.min(b).min(c).min(d), a.max(b).max(c).max(d));
    if hi - lo > 1.0 {
        return None;
    }
    let top = a + fx * (b - a);
    let bot = c + fx * (d - c);
    Some(top + fy * (bot - top))
}

/// Trajectory errors of a run against ground truth, as `reefmap eval` (and evo) compute them:
/// timestamps associated within 10 ms, SE(3) Umeyama alignment, ATE and RPE over 1 frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AteSummary {
    pub matched: usize,
    pub ate_rmse_m: f64,
    pub ate_mean_m: f64,
    pub ate_max_m: f64,
    pub rpe_rmse_m: f64,
    pub path_length_m: f64,
    pub ate_percent_of_path: f64,
}

fn as_trajectory(poses: &[StampedPose]) -> Trajectory {
    Trajectory {
        format: TrajectoryFormat::Tum,
        poses: poses
            .iter()
            .map(|p| TrajectoryPose {
                t_s: Some(p.t_ns as f64 * 1e-9),
                world_from_frame: PoseMatrix {
                    rotation: *p.world_from_frame.rotation.to_rotation_matrix().matrix(),
                    translation_m: p.world_from_frame.translation.vector,
                },
            })
            .collect(),
    }
}

/// Errors of `estimate` against `truth`; `None` when they cannot be associated or aligned.
pub fn ate_se3(truth: &[StampedPose], estimate: &[StampedPose]) -> Option<AteSummary> {
    let (gt, est) = (as_trajectory(truth), as_trajectory(estimate));
    let params = EvalParams {
        align: Alignment::Se3,
        max_diff_s: 0.01,
        delta_frames: 1,
    };
    let e = evaluate(&gt, &est, &params).ok()?;
    let path: f64 = e
        .pairs
        .windows(2)
        .map(|w| {
            (gt.poses[w[1].gt].world_from_frame.translation_m
                - gt.poses[w[0].gt].world_from_frame.translation_m)
                .norm()
        })
        .fold(0.0, |a, b| a + b);
    Some(AteSummary {
        matched: e.pairs.len(),
        ate_rmse_m: e.ate.rmse,
        ate_mean_m: e.ate.mean,
        ate_max_m: e.ate.max,
        rpe_rmse_m: e.rpe.translation.rmse,
        path_length_m: path,
        ate_percent_of_path: if path > 0.0 {
            100.0 * e.ate.rmse / path
        } else {
            f64::NAN
        },
    })
}
