//! The feature-matching study of the monocular path (issue 14, item 6; PRODUCT.md section 9):
//! how well ORB features match across a dive after each enhancement method, as the
//! underwater-SLAM papers report it.
//!
//! For an EuRoC/ASL folder (a simulated dive or a real recording), camera 0's images in time
//! order: every `step`-th frame `k` (default 5) is matched against frame `k + d` for each
//! interval `d` (default 20 and 30) with ORB and Lowe's ratio test ([`crate::track::orb`]).
//! Each image is enhanced by the caller's function, converted to gray (`to_luma8`, after the
//! enhancement) and its features extracted once (frames in parallel; the result does not depend
//! on the number of threads). Per interval:
//!
//! - `success_rate`: the fraction of pairs with more than `min_matches` (50) matches;
//! - `mean_matches`: the mean number of matches per pair;
//! - `error_rate`, when the folder carries the truth: the fraction of the checked matches that
//!   land more than `error_px` (3 px) from where the true geometry puts them. A match from
//!   keypoint `a` in frame `k` to keypoint `b` in frame `k + d` is checked by unprojecting `a`
//!   through the calibrated, distorted camera ([`Camera::unproject`]), casting that ray with
//!   the true `world_from_cam0` of frame `k` against the true surface (parry3d `TriMesh` ray
//!   cast), projecting the hit with the true pose of frame `k + d` into the distorted image
//!   ([`Camera::project`]) and comparing with `b`. A hit that projects behind the camera is an
//!   error. Matches whose ray misses the surface (open water, or a ray through a shared edge
//!   that parry's non-watertight test lets through) or that cannot be unprojected are **not
//!   counted** (`checked_matches` says how many were).
//!
//! # The truth
//!
//! A simulated dive's folder (`reefmap simulate --out DIR`) holds `DIR/groundtruth_cam0.tum`
//! (`world_from_cam0` at every frame stamp), `DIR/truth/seabed.ply` (the rendered surface) and
//! `DIR/calib.yaml` (the calibration the renderer used). These are looked for in the folder
//! given and, when it is the `mav0/` folder itself, in its parent. The camera comes from
//! `calib.yaml`, else from `mav0/cam0/sensor.yaml`. When the pose file or the surface is
//! missing there is no truth and `error_rate` is `None`; when they are there but cannot be read
//! (or there is no calibration to go with them), the study fails: a silently skipped check
//! would look like a clean one. A frame's pose is the one stamped within 1 ms of its image.
//!
//! # What the error rate includes
//!
//! Matches on things that move (fish, marine snow) are errors: the ray goes through them to
//! the seabed behind. Occlusion is not modelled (a point hidden in frame `k + d` has no true
//! match, so matching it is an error either way). Keypoints sit on their pyramid level's
//! integer grid (no sub-pixel refinement), up to `1.2^l / 2` level-0 px per axis from the
//! corner, so a correct match of the coarsest levels (level 7: 1.8 px in each image) can miss
//! the 3 px bound. The ratio test is the only filter (no geometric verification), as in the
//! papers' measure, so on the simulated dives most errors are plain mismatches: the tests'
//! dive has error rates of 0.52 and 0.73 at 0.5 s and 1 s apart, with a median error of 4 px
//! but an upper quartile of 56 px. The check itself is not biased: the sub-pixel NCC position
//! of image patches sits 0.01 px (median per axis) from the transfer, 97 % within 1 px, on the
//! 1024x768 clear dive 20 frames apart (test `the_truth_transfer_has_no_sub_pixel_bias`). On
//! that dive (`simulate --rig aquasensor-v2 --seconds 6`) the errors at 20 frames are far off,
//! not just past 3 px: of the checked matches 20 % are within 1 px, 9 % 1-2, 1.6 % 2-3, 1.0 %
//! 3-5, 0.8 % 5-10 and 68 % beyond 10 px (the errors' median 408 px). What they are, measured:
//! matches on bright things that move, marine snow (flakes that all look alike) and the
//! fishes' pale bands (42 % of the errors there, 1 of the 354 correct matches, have a grey
//! level above 170 within 4 px; 82 % of the errors on the turbid dive), and on the sand's fine
//! speckle an ill-conditioned orientation (at grid pixels the intensity centroid of the 31 px
//! disc lies a median 0.17 px from its centre, and the angle moves a median 19 deg between
//! frames 20 apart while the camera turns 0.4 deg about its axis) that decorrelates the
//! steered BRIEF (true keypoint pairs a median 50 bits apart, 22 one frame apart; the nearest
//! neighbour at 37-41). Only 22 % of the features have a counterpart detected within 3 px 20
//! frames later. Unsteered descriptors (angle 0; a trial, not an option) lower the rates to
//! 0.50 and 0.73. OpenCV 5.1's ORB
//! (`ORB_create(1000)`, the same ratio test), checked by this same code on the same 1024x768
//! dive, has error rates within a few points of reefmap's (0.63 and 0.89 against 0.69 and
//! 0.88 at 20 and 30 frames), with fewer matches.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

use image::DynamicImage;
use nalgebra::{Isometry3, Point3, Vector2};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::TriMesh;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::io::euroc::{EurocError, ImageEntry, ReadOptions, read_euroc};
use crate::io::ply::{PlyMesh, read_mesh_ply};
use crate::io::tum::{StampedPose, TumError, read_tum};
use crate::rig::{CalibError, Calibration, Camera};
use crate::track::orb::{
    MatchParams, OrbError, OrbFeature, OrbParams, match_features, orb_features,
};

/// The truth files of a simulated dive, relative to its folder.
pub const TRUTH_POSES: &str = "groundtruth_cam0.tum";
pub const TRUTH_SURFACE: &str = "truth/seabed.ply";
pub const TRUTH_CALIBRATION: &str = "calib.yaml";

/// Largest difference between an image's stamp and its true pose's (1 ms).
pub const POSE_TOLERANCE_NS: i64 = 1_000_000;

/// Parameters of [`matching_study`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StudyParams {
    /// Every `step`-th frame is matched forward (5: fast; 1: every frame).
    pub step: usize,
    /// Frame intervals `d` of the pairs `(k, k + d)` (the papers' 20 and 30).
    pub intervals: Vec<usize>,
    /// A pair succeeds with more than this many matches (the papers' 50).
    pub min_matches: usize,
    /// A checked match is an error when it lands more than this far from the truth (px).
    pub error_px: f64,
    pub orb: OrbParams,
    pub matching: MatchParams,
}

impl Default for StudyParams {
    fn default() -> Self {
        Self {
            step: 5,
            intervals: vec![20, 30],
            min_matches: 50,
            error_px: 3.0,
            orb: OrbParams::default(),
            matching: MatchParams::default(),
        }
    }
}

/// The outcome for one frame interval.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IntervalResult {
    pub interval: usize,
    /// Pairs `(k, k + interval)` matched (0 when the recording is shorter than the interval;
    /// the rates are then 0).
    pub pairs: usize,
    /// Fraction of the pairs with more than `min_matches` matches.
    pub success_rate: f64,
    pub mean_matches: f64,
    /// Fraction of the checked matches off by more than `error_px`; `None` without truth or
    /// with nothing checked.
    pub error_rate: Option<f64>,
    /// Matches checked against the truth (those whose ray met the surface).
    pub checked_matches: usize,
    /// Checked matches that were errors.
    pub error_matches: usize,
}

/// The outcome of [`matching_study`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StudyResult {
    pub intervals: Vec<IntervalResult>,
    /// Frames of camera 0.
    pub frames: usize,
    /// Frames whose features were extracted (those in some pair).
    pub frames_extracted: usize,
    /// Mean number of features per extracted frame.
    pub mean_features: f64,
    /// Whether the matches were checked against the truth.
    pub truth: bool,
    /// Wall time of the study: reading, enhancing, extracting, matching and checking (ms).
    pub ms_total: f64,
}

/// Errors of the study; each names the file or folder.
#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error(transparent)]
    Euroc(#[from] EurocError),
    #[error("{path}: the recording has no camera images")]
    NoImages { path: PathBuf },
    #[error("{path}: {source}")]
    Poses {
        path: PathBuf,
        #[source]
        source: TumError,
    },
    #[error("{path}: cannot read the surface: {source}")]
    Surface {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: bad truth: {problem}")]
    BadTruth { path: PathBuf, problem: String },
    #[error("{path}: {source}")]
    Calibration {
        path: PathBuf,
        #[source]
        source: CalibError,
    },
    #[error("study parameter {what} = {value} is out of range ({expected})")]
    BadParameter {
        what: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error(transparent)]
    Orb(#[from] OrbError),
}

/// The true geometry of a dive: camera 0's model, its true poses and the true surface.
pub struct Truth {
    pub camera: Camera,
    /// `world_from_cam0`, sorted by time.
    pub world_from_cam0: Vec<StampedPose>,
    surface: TriMesh,
}

impl Truth {
    /// From its parts; `source` names the surface in errors.
    ///
    /// # Errors
    /// [`StudyError::BadTruth`] for a surface without triangles or one parry rejects, and for no
    /// poses.
    pub fn new(
        camera: Camera,
        mut world_from_cam0: Vec<StampedPose>,
        surface: &PlyMesh,
        source: &Path,
    ) -> Result<Self, StudyError> {
        let bad = |problem: String| StudyError::BadTruth {
            path: source.to_path_buf(),
            problem,
        };
        if world_from_cam0.is_empty() {
            return Err(bad("no true poses".into()));
        }
        if surface.triangles.is_empty() {
            return Err(bad("the surface has no triangles".into()));
        }
        let vertices: Vec<parry3d::math::Vector> = surface
            .vertices
            .iter()
            .map(|v| parry3d::math::Vector::new(v.x, v.y, v.z))
            .collect();
        let surface = TriMesh::new(vertices, surface.triangles.clone())
            .map_err(|e| bad(format!("the surface: {e}")))?;
        world_from_cam0.sort_by_key(|p| p.t_ns);
        Ok(Self {
            camera,
            world_from_cam0,
            surface,
        })
    }

    /// The true pose stamped within [`POSE_TOLERANCE_NS`] of `t_ns` (the nearest).
    pub fn pose_at(&self, t_ns: i64) -> Option<Isometry3<f64>> {
        let poses = &self.world_from_cam0;
        let i = poses.partition_point(|p| p.t_ns < t_ns);
        [i.checked_sub(1), Some(i)]
            .into_iter()
            .flatten()
            .filter_map(|j| poses.get(j))
            .min_by_key(|p| (p.t_ns - t_ns).abs())
            .filter(|p| (p.t_ns - t_ns).abs() <= POSE_TOLERANCE_NS)
            .map(|p| p.world_from_frame)
    }

    /// Where the true geometry puts the point seen at `pixel_a` from `world_from_a` when it is
    /// seen from `world_from_b`: the ray through `pixel_a` cast against the surface, its hit
    /// projected into the (distorted) image.
    pub fn transfer(
        &self,
        world_from_a: &Isometry3<f64>,
        pixel_a: &Vector2<f64>,
        world_from_b: &Isometry3<f64>,
    ) -> Transfer {
        let Ok(ray_in_cam) = self.camera.unproject(pixel_a) else {
            return Transfer::Miss;
        };
        let dir = world_from_a.rotation * ray_in_cam.normalize();
        let origin = world_from_a.translation.vector;
        let ray = Ray::new(
            parry3d::math::Vector::new(origin.x as f32, origin.y as f32, origin.z as f32),
            parry3d::math::Vector::new(dir.x as f32, dir.y as f32, dir.z as f32),
        );
        let Some(toi) = self.surface.cast_local_ray(&ray, 1.0e4, true) else {
            return Transfer::Miss;
        };
        let hit = Point3::from(origin + dir * f64::from(toi));
        let in_b = world_from_b.inverse_transform_point(&hit);
        match self.camera.project(&in_b.coords) {
            Some(pixel) => Transfer::Pixel(pixel),
            None => Transfer::Behind,
        }
    }

    /// Whether the match of `pixel_a` (pose `world_from_a`) to `pixel_b` (pose `world_from_b`)
    /// is off by more than `error_px` from [`Truth::transfer`]; `None` when the ray misses
    /// (not counted). A point behind camera `b` is an error.
    pub fn is_error(
        &self,
        world_from_a: &Isometry3<f64>,
        pixel_a: &Vector2<f64>,
        world_from_b: &Isometry3<f64>,
        pixel_b: &Vector2<f64>,
        error_px: f64,
    ) -> Option<bool> {
        match self.transfer(world_from_a, pixel_a, world_from_b) {
            Transfer::Miss => None,
            Transfer::Behind => Some(true),
            Transfer::Pixel(p) => Some((p - pixel_b).norm() > error_px),
        }
    }
}

/// Where [`Truth::transfer`] puts a pixel in the other view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Transfer {
    /// The pixel's ray does not meet the surface (or the pixel cannot be unprojected).
    Miss,
    /// The surface point is behind the other camera.
    Behind,
    /// The surface point's (distorted) pixel in the other view; it may lie off the image.
    Pixel(Vector2<f64>),
}

/// The first of `bases` holding `name`.
fn find_in(bases: &[PathBuf], name: &str) -> Option<PathBuf> {
    bases.iter().map(|b| b.join(name)).find(|p| p.exists())
}

/// Read a dive's truth (see the module docs): `None` when its poses or surface are absent.
///
/// # Errors
/// Unreadable or invalid poses, surface or calibration, or truth files without any calibration.
pub fn read_truth(
    dir: &Path,
    fallback_camera: Option<&Camera>,
) -> Result<Option<Truth>, StudyError> {
    let mut bases = vec![dir.to_path_buf()];
    if dir.file_name().is_some_and(|n| n == "mav0")
        && let Some(parent) = dir.parent()
    {
        bases.push(parent.to_path_buf());
    }
    let (Some(poses_path), Some(surface_path)) =
        (find_in(&bases, TRUTH_POSES), find_in(&bases, TRUTH_SURFACE))
    else {
        return Ok(None);
    };
    let poses = read_tum(&poses_path).map_err(|source| StudyError::Poses {
        path: poses_path.clone(),
        source,
    })?;
    let surface = read_mesh_ply(&surface_path).map_err(|source| StudyError::Surface {
        path: surface_path.clone(),
        source,
    })?;
    let camera = match find_in(&bases, TRUTH_CALIBRATION) {
        Some(path) => {
            let calib =
                Calibration::from_file(&path).map_err(|source| StudyError::Calibration {
                    path: path.clone(),
                    source,
                })?;
            calib
                .cameras
                .first()
                .map(|c| c.camera.clone())
                .ok_or(StudyError::BadTruth {
                    path,
                    problem: "no cameras".into(),
                })?
        }
        None => fallback_camera
            .cloned()
            .ok_or_else(|| StudyError::BadTruth {
                path: poses_path.clone(),
                problem: "no calibration for the truth check (calib.yaml or mav0/cam0/sensor.yaml)"
                    .into(),
            })?,
    };
    Truth::new(camera, poses, &surface, &surface_path).map(Some)
}

/// Run the study on the EuRoC/ASL folder `dir` with the enhancement `enhance` (see the module
/// docs).
///
/// # Errors
/// [`StudyError`] for a missing or invalid folder, a recording without camera images, an
/// unreadable image, unreadable or inconsistent truth, or bad parameters.
///
/// # Example
/// ```no_run
/// use reefmap::eval::matching::{matching_study, StudyParams};
/// let identity = |img: &image::DynamicImage| img.clone();
/// let result = matching_study("dive".as_ref(), &identity, &StudyParams::default())?;
/// for i in &result.intervals {
///     println!("{}: {:.2} success, {:?} errors", i.interval, i.success_rate, i.error_rate);
/// }
/// # Ok::<(), reefmap::eval::matching::StudyError>(())
/// ```
pub fn matching_study(
    dir: &Path,
    enhance: &(dyn Fn(&DynamicImage) -> DynamicImage + Sync),
    params: &StudyParams,
) -> Result<StudyResult, StudyError> {
    let start = Instant::now();
    check_params(params)?;
    let recording = read_euroc(dir, &ReadOptions::default())?;
    let cam0 = recording
        .cameras
        .first()
        .filter(|c| !c.entries.is_empty())
        .ok_or_else(|| StudyError::NoImages {
            path: recording.root.clone(),
        })?;
    let fallback = cam0.calibration.as_ref().map(|c| &c.camera);
    let truth = read_truth(dir, fallback)?;
    let mut result = study_frames(&cam0.entries, enhance, params, truth.as_ref())?;
    result.ms_total = start.elapsed().as_secs_f64() * 1e3;
    Ok(result)
}

fn check_params(params: &StudyParams) -> Result<(), StudyError> {
    let bad = |what, value: f64, expected| {
        Err(StudyError::BadParameter {
            what,
            value,
            expected,
        })
    };
    if params.step == 0 {
        return bad("step", 0.0, "at least 1");
    }
    if params.intervals.contains(&0) {
        return bad("intervals", 0.0, "each at least 1");
    }
    if !(params.error_px.is_finite() && params.error_px > 0.0) {
        return bad("error_px", params.error_px, "a positive number of pixels");
    }
    params.orb.validate()?;
    Ok(())
}

/// Per pair: matches, checked matches, errors.
struct PairOutcome {
    matches: usize,
    checked: usize,
    errors: usize,
}

/// The study on a list of frames (in time order) with an optional truth; `ms_total` is the
/// time spent here.
///
/// # Errors
/// As [`matching_study`]; [`StudyError::BadTruth`] when the truth's camera differs in size
/// from the images.
pub fn study_frames(
    frames: &[ImageEntry],
    enhance: &(dyn Fn(&DynamicImage) -> DynamicImage + Sync),
    params: &StudyParams,
    truth: Option<&Truth>,
) -> Result<StudyResult, StudyError> {
    let start = Instant::now();
    check_params(params)?;
    let n = frames.len();
    let pairs: Vec<Vec<(usize, usize)>> = params
        .intervals
        .iter()
        .map(|&d| {
            (0..n)
                .step_by(params.step)
                .filter(|k| k + d < n)
                .map(|k| (k, k + d))
                .collect()
        })
        .collect();
    let needed: Vec<usize> = pairs
        .iter()
        .flatten()
        .flat_map(|&(a, b)| [a, b])
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    let extracted: Vec<(usize, Vec<OrbFeature>, (u32, u32))> = needed
        .par_iter()
        .map(|&i| {
            let image = frames[i].source.read()?;
            let gray = enhance(&image).to_luma8();
            let size = gray.dimensions();
            Ok((i, orb_features(&gray, &params.orb)?, size))
        })
        .collect::<Result<_, StudyError>>()?;
    if let (Some(truth), Some((i, _, size))) = (truth, extracted.first())
        && *size != (truth.camera.width, truth.camera.height)
    {
        return Err(StudyError::BadTruth {
            path: frames[*i].source.path().to_path_buf(),
            problem: format!(
                "the image is {}x{}, the calibrated camera {}x{}",
                size.0, size.1, truth.camera.width, truth.camera.height
            ),
        });
    }
    let mut features: Vec<Option<Vec<OrbFeature>>> = vec![None; n];
    for (i, f, _) in extracted {
        features[i] = Some(f);
    }
    let empty = Vec::new();
    let of = |i: usize| features[i].as_ref().unwrap_or(&empty);
    let intervals = params
        .intervals
        .iter()
        .zip(&pairs)
        .map(|(&interval, pairs)| {
            let outcomes: Vec<PairOutcome> = pairs
                .par_iter()
                .map(|&(a, b)| {
                    let (fa, fb) = (of(a), of(b));
                    let matches = match_features(fa, fb, &params.matching);
                    let mut outcome = PairOutcome {
                        matches: matches.len(),
                        checked: 0,
                        errors: 0,
                    };
                    let poses = truth.and_then(|t| {
                        Some((t, t.pose_at(frames[a].t_ns)?, t.pose_at(frames[b].t_ns)?))
                    });
                    if let Some((truth, pose_a, pose_b)) = poses {
                        for m in &matches {
                            let pa = Vector2::new(f64::from(fa[m.a].x), f64::from(fa[m.a].y));
                            let pb = Vector2::new(f64::from(fb[m.b].x), f64::from(fb[m.b].y));
                            if let Some(error) =
                                truth.is_error(&pose_a, &pa, &pose_b, &pb, params.error_px)
                            {
                                outcome.checked += 1;
                                outcome.errors += usize::from(error);
                            }
                        }
                    }
                    outcome
                })
                .collect();
            let count = outcomes.len();
            let per_pair = |x: usize| {
                if count == 0 {
                    0.0
                } else {
                    x as f64 / count as f64
                }
            };
            let successes = outcomes
                .iter()
                .filter(|o| o.matches > params.min_matches)
                .count();
            let checked: usize = outcomes.iter().map(|o| o.checked).sum();
            let errors: usize = outcomes.iter().map(|o| o.errors).sum();
            IntervalResult {
                interval,
                pairs: count,
                success_rate: per_pair(successes),
                mean_matches: per_pair(outcomes.iter().map(|o| o.matches).sum()),
                error_rate: (truth.is_some() && checked > 0)
                    .then(|| errors as f64 / checked as f64),
                checked_matches: checked,
                error_matches: errors,
            }
        })
        .collect();
    let extracted_count = features.iter().flatten().count();
    let total_features: usize = features.iter().flatten().map(Vec::len).sum();
    Ok(StudyResult {
        intervals,
        frames: n,
        frames_extracted: extracted_count,
        mean_features: if extracted_count == 0 {
            0.0
        } else {
            total_features as f64 / extracted_count as f64
        },
        truth: truth.is_some(),
        ms_total: start.elapsed().as_secs_f64() * 1e3,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::rigfile::Rig;
    use crate::sim::{SimParams, simulate};

    /// A 3 s dive at 10 fps of a single 480x270 camera (the ROV camera at a quarter of its
    /// size: same field of view), written to a temporary folder.
    fn small_dive(seed: u64) -> tempfile::TempDir {
        let mut rig = Rig::load("rov-mono").unwrap();
        let (w, h) = (480, 270);
        rig.file.cameras[0].width = w;
        rig.file.cameras[0].height = h;
        let cam = &mut rig.calib.cameras[0].camera;
        let s = f64::from(w) / f64::from(cam.width);
        cam.fx *= s;
        cam.fy *= s;
        cam.cx = (cam.cx + 0.5) * s - 0.5;
        cam.cy = (cam.cy + 0.5) * s - 0.5;
        cam.width = w;
        cam.height = h;
        let dir = tempfile::tempdir().unwrap();
        let params = SimParams {
            seconds: 3.0,
            fps: Some(10.0),
            seed,
            ..SimParams::default()
        };
        simulate(&rig, &params, dir.path(), &|_, _| {}).unwrap();
        dir
    }

    fn test_params() -> StudyParams {
        StudyParams {
            step: 2,
            intervals: vec![5, 10],
            orb: OrbParams {
                max_features: 500,
                ..OrbParams::default()
            },
            ..StudyParams::default()
        }
    }

    #[test]
    fn the_study_on_a_simulated_dive_matches_well_and_the_truth_can_fail_it() {
        let dive = small_dive(3);
        let identity = |img: &DynamicImage| img.clone();
        let params = test_params();
        let result = matching_study(dive.path(), &identity, &params).unwrap();
        eprintln!("{}", serde_json::to_string_pretty(&result).unwrap());
        assert_eq!(result.frames, 30);
        assert!(result.truth);
        assert_eq!(result.intervals.len(), 2);
        assert_eq!(result.intervals[0].pairs, 13);
        assert_eq!(result.intervals[1].pairs, 10);
        // Measured on this dive (480x270, 500 features, 0.5 s and 1 s apart): success 1.0 and
        // 0.8, 78 and 54 matches a pair, error rates 0.52 and 0.73. The errors are mismatches,
        // not rounding: their median is 4 px but their upper quartile 56 px, and they have a
        // larger mean Hamming distance (28-38 bits) than the matches within 3 px (15-21 bits)
        // (on the study's 1024x768 dive: marine-snow flakes matched to one another and the
        // sand speckle's unstable orientation, see the module docs), and the ratio test alone
        // (no geometric check) keeps many of them. The bounds leave room for small changes of
        // the detector, not for a broken check.
        let (short, long) = (&result.intervals[0], &result.intervals[1]);
        assert!(
            short.success_rate >= 0.9 && long.success_rate >= 0.7,
            "{result:?}"
        );
        assert!(
            short.mean_matches > 60.0 && long.mean_matches > 40.0,
            "{result:?}"
        );
        for i in &result.intervals {
            assert!(i.checked_matches * 10 > i.pairs * 40 * 9, "{i:?}");
        }
        assert!(short.error_rate.unwrap() < 0.62, "{short:?}");
        assert!(long.error_rate.unwrap() < 0.82, "{long:?}");
        assert!(short.error_rate < long.error_rate);

        // The same dive, its true trajectory drifting 1 cm per frame along world x: the pairs'
        // relative poses are 5 to 10 cm off, 10 to 20 px at this range (1.6 m, f = 350 px).
        let recording = read_euroc(dive.path(), &ReadOptions::default()).unwrap();
        let entries = &recording.cameras[0].entries;
        let good = read_truth(dive.path(), None).unwrap().unwrap();
        let drifted: Vec<StampedPose> = good
            .world_from_cam0
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut q = *p;
                q.world_from_frame.translation.vector.x += 0.01 * i as f64;
                q
            })
            .collect();
        let surface = read_mesh_ply(&dive.path().join(TRUTH_SURFACE)).unwrap();
        let wrong = Truth::new(good.camera.clone(), drifted, &surface, dive.path()).unwrap();
        let bad = study_frames(entries, &identity, &params, Some(&wrong)).unwrap();
        let again = study_frames(entries, &identity, &params, Some(&good)).unwrap();
        for ((g, b), r) in again
            .intervals
            .iter()
            .zip(&bad.intervals)
            .zip(&result.intervals)
        {
            assert_eq!(g.error_rate, r.error_rate);
            let (g, b) = (g.error_rate.unwrap(), b.error_rate.unwrap());
            assert!(
                b > 0.9 && b > g + 0.15,
                "error rate {g} with the truth, {b} with a drift"
            );
        }
    }

    /// Normalised cross-correlation of the 11x11 patches around `a` in `ia` and `b` in `ib`.
    fn ncc(
        ia: &image::GrayImage,
        a: (i64, i64),
        ib: &image::GrayImage,
        b: (i64, i64),
    ) -> Option<f64> {
        let mut pa = Vec::new();
        let mut pb = Vec::new();
        for dy in -5..=5 {
            for dx in -5..=5 {
                let (xa, ya, xb, yb) = (a.0 + dx, a.1 + dy, b.0 + dx, b.1 + dy);
                let inside = |x: i64, y: i64, im: &image::GrayImage| {
                    x >= 0 && y >= 0 && x < i64::from(im.width()) && y < i64::from(im.height())
                };
                if !inside(xa, ya, ia) || !inside(xb, yb, ib) {
                    return None;
                }
                pa.push(f64::from(ia.get_pixel(xa as u32, ya as u32).0[0]));
                pb.push(f64::from(ib.get_pixel(xb as u32, yb as u32).0[0]));
            }
        }
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (ma, mb) = (mean(&pa), mean(&pb));
        let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
        for (x, y) in pa.iter().zip(&pb) {
            sab += (x - ma) * (y - mb);
            saa += (x - ma) * (x - ma);
            sbb += (y - mb) * (y - mb);
        }
        (saa > 0.0 && sbb > 0.0).then(|| sab / (saa * sbb).sqrt())
    }

    #[test]
    fn the_truth_transfers_pixels_to_where_the_image_shows_them() {
        // Independent of ORB: the patch around a pixel of frame 0 correlates with the patch
        // around its transfer into frame 8 far better than with patches 4 px beside it.
        let dive = small_dive(5);
        let truth = read_truth(dive.path(), None).unwrap().unwrap();
        let recording = read_euroc(dive.path(), &ReadOptions::default()).unwrap();
        let entries = &recording.cameras[0].entries;
        let (ka, kb) = (0, 8);
        let ia = entries[ka].source.read().unwrap().to_luma8();
        let ib = entries[kb].source.read().unwrap().to_luma8();
        let pa = truth.pose_at(entries[ka].t_ns).unwrap();
        let pb = truth.pose_at(entries[kb].t_ns).unwrap();
        let (mut at, mut beside, mut n) = (0.0, 0.0, 0);
        for y in (20..250).step_by(10) {
            for x in (20..460).step_by(10) {
                let Transfer::Pixel(q) =
                    truth.transfer(&pa, &Vector2::new(f64::from(x), f64::from(y)), &pb)
                else {
                    continue;
                };
                let q = (q.x.round() as i64, q.y.round() as i64);
                let a = (i64::from(x), i64::from(y));
                let (Some(c0), Some(c1), Some(c2)) = (
                    ncc(&ia, a, &ib, q),
                    ncc(&ia, a, &ib, (q.0 + 4, q.1)),
                    ncc(&ia, a, &ib, (q.0, q.1 + 4)),
                ) else {
                    continue;
                };
                at += c0;
                beside += 0.5 * (c1 + c2);
                n += 1;
            }
        }
        let (at, beside) = (at / f64::from(n), beside / f64::from(n));
        eprintln!("{n} pixels: NCC {at:.3} at the transfer, {beside:.3} 4 px beside it");
        assert!(
            n > 300 && at > 0.6 && at > beside + 0.3,
            "NCC {at} at, {beside} beside ({n})"
        );
    }

    /// Median (x, y) offset, in pixels, of where the images put the patches of grid pixels of
    /// frame `ka` in frame `kb` (the best NCC within 4 px of the transfer, refined to a
    /// sub-pixel by a parabola per axis) from where `truth` transfers them, and the fraction
    /// of them within 1 px; only patches whose best NCC exceeds 0.8 count.
    fn transfer_offsets(
        dive: &Path,
        truth: &Truth,
        ka: usize,
        kb: usize,
        shift: f64,
    ) -> (f64, f64, f64, usize) {
        let recording = read_euroc(dive, &ReadOptions::default()).unwrap();
        let entries = &recording.cameras[0].entries;
        let ia = entries[ka].source.read().unwrap().to_luma8();
        let ib = entries[kb].source.read().unwrap().to_luma8();
        let pa = truth.pose_at(entries[ka].t_ns).unwrap();
        let pb = truth.pose_at(entries[kb].t_ns).unwrap();
        let s = 4_i64;
        let (mut dx, mut dy, mut within) = (Vec::new(), Vec::new(), 0);
        for y in (20..250).step_by(8) {
            for x in (20..460).step_by(8) {
                let Transfer::Pixel(q) =
                    truth.transfer(&pa, &Vector2::new(f64::from(x), f64::from(y)), &pb)
                else {
                    continue;
                };
                let q = q + Vector2::new(shift, shift);
                let q0 = (q.x.round() as i64, q.y.round() as i64);
                let a = (i64::from(x), i64::from(y));
                let score = |ox: i64, oy: i64| ncc(&ia, a, &ib, (q0.0 + ox, q0.1 + oy));
                let mut best = (f64::MIN, 0, 0);
                for oy in -s..=s {
                    for ox in -s..=s {
                        if let Some(c) = score(ox, oy)
                            && c > best.0
                        {
                            best = (c, ox, oy);
                        }
                    }
                }
                let (c, ox, oy) = best;
                if c < 0.8 || ox.abs() == s || oy.abs() == s {
                    continue;
                }
                let (Some(l), Some(r), Some(u), Some(d)) = (
                    score(ox - 1, oy),
                    score(ox + 1, oy),
                    score(ox, oy - 1),
                    score(ox, oy + 1),
                ) else {
                    continue;
                };
                let vertex = |m: f64, p: f64| 0.5 * (m - p) / (m - 2.0 * c + p).min(-1e-9);
                let ex = (q0.0 + ox) as f64 + vertex(l, r) - q.x;
                let ey = (q0.1 + oy) as f64 + vertex(u, d) - q.y;
                within += usize::from(ex.hypot(ey) <= 1.0);
                dx.push(ex);
                dy.push(ey);
            }
        }
        let n = dx.len();
        let median = |mut v: Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        (median(dx), median(dy), within as f64 / n as f64, n)
    }

    #[test]
    fn the_truth_transfer_has_no_sub_pixel_bias() {
        // The check of the study counts a match off by 3 px as an error, so the transfer must
        // be far more accurate than that: a half-pixel convention slip (pixel centres at
        // integers in the renderer, the camera model and the keypoints) or a pose a frame off
        // would bias it. On the images themselves, the sub-pixel NCC position of the patch
        // around a grid pixel of frame 0 sits within 0.1 px (median per axis) of the transfer,
        // 1 frame and 8 frames later (measured: 0.00-0.03 px; on the 1024x768 clear dive of
        // the study, 20 frames apart, 0.01 px with 97 % within 1 px). A half-pixel shift of
        // the transfer is caught.
        let dive = small_dive(5);
        let truth = read_truth(dive.path(), None).unwrap().unwrap();
        for kb in [1, 8] {
            let (mx, my, within, n) = transfer_offsets(dive.path(), &truth, 0, kb, 0.0);
            eprintln!(
                "0 -> {kb}: {n} patches, median offset ({mx:.3}, {my:.3}) px, {within:.3} within 1 px"
            );
            assert!(n > 300, "{n} patches");
            assert!(
                mx.abs() < 0.1 && my.abs() < 0.1,
                "median offset ({mx}, {my})"
            );
            assert!(within > 0.9, "{within} within 1 px");
            let (sx, sy, _, _) = transfer_offsets(dive.path(), &truth, 0, kb, 0.5);
            assert!(sx < -0.4 && sy < -0.4, "half a pixel off: ({sx}, {sy})");
        }
    }

    #[test]
    fn without_truth_there_is_no_error_rate_and_bad_folders_fail() {
        let dive = small_dive(4);
        std::fs::remove_file(dive.path().join(TRUTH_POSES)).unwrap();
        let identity = |img: &DynamicImage| img.clone();
        let params = StudyParams {
            step: 10,
            ..test_params()
        };
        let result = matching_study(dive.path(), &identity, &params).unwrap();
        assert!(!result.truth);
        assert!(
            result
                .intervals
                .iter()
                .all(|i| i.error_rate.is_none() && i.pairs > 0)
        );
        // A dark enhancement leaves nothing to match.
        let black = |img: &DynamicImage| {
            DynamicImage::ImageLuma8(image::GrayImage::new(img.width(), img.height()))
        };
        let dark = matching_study(dive.path(), &black, &params).unwrap();
        assert!(
            dark.intervals
                .iter()
                .all(|i| i.success_rate == 0.0 && i.mean_matches == 0.0)
        );
        // A corrupt surface is an error, not a skipped check.
        std::fs::copy(
            dive.path().join("groundtruth.tum"),
            dive.path().join(TRUTH_POSES),
        )
        .unwrap();
        std::fs::write(dive.path().join(TRUTH_SURFACE), b"ply\nnot really\n").unwrap();
        assert!(matches!(
            matching_study(dive.path(), &identity, &params),
            Err(StudyError::Surface { .. })
        ));
        assert!(matches!(
            matching_study(&dive.path().join("missing"), &identity, &params),
            Err(StudyError::Euroc(_))
        ));
        let zero_step = StudyParams { step: 0, ..params };
        assert!(matches!(
            matching_study(dive.path(), &identity, &zero_step),
            Err(StudyError::BadParameter { .. })
        ));
    }
}
