//! Joint calibration of several cameras that see the same board at the same times: a stereo
//! pair or an L-shaped triple (OpenCV's `stereoCalibrate`, for any number of cameras).
//!
//! # Problem
//!
//! A capture ([`RigView`]) holds, per camera, its detection of the board (board corners and
//! pixels, as in [`super::zhang`]) or nothing. [`calibrate_rig`] estimates every camera's
//! intrinsics and distortion, each camera's pose in cam0 (`cam0_from_cam`, `[0]` the identity;
//! `p_in_cam0 = cam0_from_cam[i] * p_in_cam_i`, so its translation is camera `i`'s centre in
//! cam0 and its norm the baseline) and the board's pose `cam0_from_board` in every capture that
//! some camera saw.
//!
//! # Method
//!
//! 1. Each camera alone: [`calibrate_camera`] on its detections (with the same
//!    [`CalibParams`]; views it skips or drops stay out of the joint solve).
//! 2. Relative poses: over the captures that camera `i` and cam0 both used, the samples
//!    `cam0_from_board * inverse(cami_from_board)`, averaged robustly: the translation by its
//!    componentwise median, the rotation by the geodesic L1 median on SO(3) (Weiszfeld's
//!    iteration in the tangent space of [`so3`], started at the sample nearest the others).
//! 3. Board poses: `cam0_from_board` from cam0's own calibration where cam0 used the capture;
//!    otherwise from the first camera `i` that did, as `cam0_from_cam_i * cami_from_board`
//!    (such captures are kept: they still constrain camera `i` and the board, and through
//!    them the relative pose).
//! 4. One Levenberg-Marquardt over all intrinsics, the relative poses `cam_i_from_cam0` and the
//!    board poses: the bundle of [`super::zhang`] (its module docs give the parameterisation,
//!    Jacobians, Schur complement on the intrinsics and relative poses, damping and stopping),
//!    then detections whose RMS is far above the rest of their camera's are dropped and the
//!    problem re-solved ([`CalibParams::outlier_ratio`]).
//!
//! # Limits
//!
//! - Every camera `i >= 1` must share at least one used capture with cam0 (a chain through
//!   another camera is not followed): else [`CalibrateError::NoCommonCaptures`].
//! - Each camera needs [`super::zhang::MIN_VIEWS`] usable detections of its own.
//! - The captures must be synchronised and the board rigid; a detection's corners must be the
//!   same board corners in every camera (same numbering).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::zhang::{
    BoardBundle, BoardCorner, BundleObservation, BundleState, CalibParams, CalibrateError,
    FreeIntrinsics, MonoCalibration, calibrate_camera, check_params, solve_dropping_outliers,
};
use crate::geometry::lm::Termination;
use crate::geometry::so3;
use crate::rig::Camera;

/// One synchronised capture: each camera's detection of the board, if any.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RigView {
    /// Indexed by camera, in the rig's order (cam0 first).
    pub per_camera: Vec<Option<Vec<BoardCorner>>>,
}

/// What became of one camera's detection in one capture.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionReport {
    pub capture: usize,
    pub camera: usize,
    /// The detection's RMS under the final model (px); NaN when it never entered the joint
    /// solve.
    pub rms_px: f64,
    /// Whether the joint solve used it.
    pub used: bool,
    /// Why it was not used (skipped or dropped by the camera's own calibration, or dropped by
    /// the joint one); `None` when used.
    pub note: Option<String>,
}

/// The result of [`calibrate_rig`].
#[derive(Debug, Clone, PartialEq)]
pub struct RigCalibration {
    pub cameras: Vec<Camera>,
    /// Per camera, its pose in cam0 (`[0]` the identity).
    pub cam0_from_cam: Vec<Isometry3<f64>>,
    /// RMS reprojection error over every corner used, all cameras (px).
    pub rms_px: f64,
    /// The same per camera (px).
    pub per_camera_rms_px: Vec<f64>,
    /// Per camera, the standard deviations of its intrinsics from the joint solve's covariance
    /// (as [`MonoCalibration::intrinsics_std`]).
    pub intrinsics_std: Vec<[f64; 9]>,
    /// The captures the joint solve used (by any camera), ascending.
    pub views_used: Vec<usize>,
    /// Per capture, the board in cam0; `None` for a capture no camera used.
    pub board_poses: Vec<Option<Isometry3<f64>>>,
    /// One report per detection given (capture-major).
    pub detections: Vec<DetectionReport>,
    /// Each camera's own calibration, which started the joint solve.
    pub mono: Vec<MonoCalibration>,
    /// Levenberg-Marquardt iterations of the joint solve (all rounds).
    pub iterations: usize,
    /// How the last joint solve ended.
    pub termination: Termination,
}

/// Check the shape of the input: as many names as sizes (at least one), and every capture with
/// one slot per camera.
fn check_shape(
    names: &[&str],
    sizes: &[(u32, u32)],
    views: &[RigView],
) -> Result<(), CalibrateError> {
    if names.len() != sizes.len() || names.is_empty() {
        return Err(CalibrateError::RigShape {
            names: names.len(),
            sizes: sizes.len(),
        });
    }
    for (capture, view) in views.iter().enumerate() {
        if view.per_camera.len() != names.len() {
            return Err(CalibrateError::CaptureShape {
                capture,
                got: view.per_camera.len(),
                expected: names.len(),
            });
        }
    }
    Ok(())
}

/// A robust average of poses mapping the same frames: the componentwise median of the
/// translations and the geodesic L1 median of the rotations (Weiszfeld's iteration in the
/// tangent space, from the sample with the least summed angle to the others). `None` when
/// empty.
pub fn robust_mean_pose(samples: &[Isometry3<f64>]) -> Option<Isometry3<f64>> {
    let median = |axis: usize| {
        let mut v: Vec<f64> = samples.iter().map(|p| p.translation.vector[axis]).collect();
        v.sort_by(f64::total_cmp);
        let n = v.len();
        if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        }
    };
    let spread = |r: &UnitQuaternion<f64>| -> f64 {
        samples
            .iter()
            .map(|s| so3::rotation_angle_between(r, &s.rotation))
            .sum()
    };
    let mut rotation = samples
        .iter()
        .map(|s| s.rotation)
        .min_by(|a, b| spread(a).total_cmp(&spread(b)))?;
    for _ in 0..50 {
        let (mut sum, mut weight) = (Vector3::zeros(), 0.0);
        for s in samples {
            let v = so3::log(&(rotation.inverse() * s.rotation));
            // A sample at the current estimate has no direction; leaving it out lets the
            // iteration move off the sample it started on.
            if v.norm() > 1e-12 {
                sum += v / v.norm();
                weight += 1.0 / v.norm();
            }
        }
        if weight == 0.0 {
            break;
        }
        let step = sum / weight;
        if !step.iter().all(|v| v.is_finite()) {
            break;
        }
        rotation *= so3::exp(&step);
        if step.norm() < 1e-14 {
            break;
        }
    }
    let translation = Translation3::new(median(0), median(1), median(2));
    Some(Isometry3::from_parts(translation, rotation))
}

/// Per camera, the detections it has, as `(capture, corners)`.
fn detections_of(views: &[RigView], camera: usize) -> Vec<(usize, &Vec<BoardCorner>)> {
    views
        .iter()
        .enumerate()
        .filter_map(|(capture, v)| v.per_camera[camera].as_ref().map(|d| (capture, d)))
        .collect()
}

/// Calibrate a rig of cameras seeing the same board in synchronised captures (module docs).
///
/// `names` and `sizes` (width, height in pixels) give the cameras, cam0 first; each capture
/// lists one detection (or `None`) per camera.
///
/// # Errors
/// - [`CalibrateError::RigShape`] or [`CalibrateError::CaptureShape`] for mismatched input.
/// - Any error of [`calibrate_camera`] for one of the cameras.
/// - [`CalibrateError::NoCommonCaptures`] when a camera shares no used capture with cam0.
/// - [`CalibrateError::LmFailed`] when the joint initial guess cannot be projected.
///
/// ```no_run
/// use reefmap::calibrate::rig::{RigView, calibrate_rig};
/// use reefmap::calibrate::zhang::CalibParams;
/// # let captures: Vec<RigView> = Vec::new();
/// let rig = calibrate_rig(&["left", "right"], &[(640, 480); 2], &captures, &CalibParams::default())?;
/// println!("baseline {:.4} m", rig.cam0_from_cam[1].translation.vector.norm());
/// # Ok::<(), reefmap::calibrate::zhang::CalibrateError>(())
/// ```
pub fn calibrate_rig(
    names: &[&str],
    sizes: &[(u32, u32)],
    views: &[RigView],
    params: &CalibParams,
) -> Result<RigCalibration, CalibrateError> {
    check_params(params)?;
    check_shape(names, sizes, views)?;
    let n = names.len();
    // 1. Each camera alone; `mono_pose[c][capture]` is its cam_from_board where it used it.
    let mut mono = Vec::with_capacity(n);
    let mut mono_pose = vec![vec![None; views.len()]; n];
    let mut notes = vec![vec![None; views.len()]; n];
    for c in 0..n {
        let found = detections_of(views, c);
        let list: Vec<Vec<BoardCorner>> = found.iter().map(|(_, d)| (*d).clone()).collect();
        let calib = calibrate_camera(names[c], sizes[c].0, sizes[c].1, &list, params)?;
        for (j, (capture, _)) in found.iter().enumerate() {
            mono_pose[c][*capture] = calib.cam_from_board[j];
            notes[c][*capture] = calib.views[j]
                .note
                .as_ref()
                .map(|note| format!("{}'s own calibration: {note}", names[c]));
        }
        mono.push(calib);
    }
    // 2. Relative poses from the captures shared with cam0.
    let mut cam_from_cam0 = vec![Isometry3::identity(); n];
    for c in 1..n {
        let samples: Vec<Isometry3<f64>> = (0..views.len())
            .filter_map(|k| Some(mono_pose[0][k]? * mono_pose[c][k]?.inverse()))
            .collect();
        let cam0_from_cam =
            robust_mean_pose(&samples).ok_or_else(|| CalibrateError::NoCommonCaptures {
                camera: names[c].into(),
            })?;
        cam_from_cam0[c] = cam0_from_cam.inverse();
    }
    // 3. Board poses, from cam0 where it used the capture, else from the first camera that did.
    let mut block_of = vec![None; views.len()];
    let mut cam0_from_board = Vec::new();
    for k in 0..views.len() {
        let pose = (0..n).find_map(|c| mono_pose[c][k].map(|p| cam_from_cam0[c].inverse() * p));
        if let Some(pose) = pose {
            block_of[k] = Some(cam0_from_board.len());
            cam0_from_board.push(pose);
        }
    }
    let mut observations = Vec::new();
    for (k, view) in views.iter().enumerate() {
        for (c, detection) in view.per_camera.iter().enumerate() {
            if let (Some(corners), Some(block), Some(_)) = (detection, block_of[k], mono_pose[c][k])
            {
                observations.push(BundleObservation {
                    camera: c,
                    capture: block,
                    corners: corners.as_slice(),
                    active: true,
                });
            }
        }
    }
    // 4. The joint solve.
    let mut bundle = BoardBundle {
        free: FreeIntrinsics::from_params(params),
        observations,
    };
    let state = BundleState {
        cameras: mono.iter().map(|m| m.camera.clone()).collect(),
        cam_from_cam0,
        cam0_from_board,
    };
    let solution = solve_dropping_outliers(&mut bundle, state, params, "rig")?;
    let capture_of: Vec<usize> = (0..views.len())
        .filter(|&k| block_of[k].is_some())
        .collect();
    for d in &solution.dropped {
        let obs = &bundle.observations[d.observation];
        notes[obs.camera][capture_of[obs.capture]] = Some(format!(
            "dropped by the joint solve: RMS {:.3} px above the outlier threshold {:.3} px",
            d.rms_px, d.threshold_px
        ));
    }
    let mut rms = vec![vec![f64::NAN; views.len()]; n];
    let mut used = vec![vec![false; views.len()]; n];
    for (i, obs) in bundle.observations.iter().enumerate() {
        let k = capture_of[obs.capture];
        rms[obs.camera][k] = solution.observation_rms_px[i];
        used[obs.camera][k] = obs.active;
    }
    let detections = views
        .iter()
        .enumerate()
        .flat_map(|(k, v)| {
            let (rms, used, notes) = (&rms, &used, &notes);
            v.per_camera
                .iter()
                .enumerate()
                .filter(|(_, d)| d.is_some())
                .map(move |(c, _)| DetectionReport {
                    capture: k,
                    camera: c,
                    rms_px: rms[c][k],
                    used: used[c][k],
                    note: notes[c][k].clone(),
                })
        })
        .collect();
    let views_used: Vec<usize> = (0..views.len())
        .filter(|&k| (0..n).any(|c| used[c][k]))
        .collect();
    let board_poses = (0..views.len())
        .map(|k| {
            let block = block_of[k]?;
            views_used
                .contains(&k)
                .then_some(solution.state.cam0_from_board[block])
        })
        .collect();
    Ok(RigCalibration {
        cam0_from_cam: solution
            .state
            .cam_from_cam0
            .iter()
            .map(|p| p.inverse())
            .collect(),
        rms_px: solution.rms_px(&bundle, None),
        per_camera_rms_px: (0..n).map(|c| solution.rms_px(&bundle, Some(c))).collect(),
        intrinsics_std: (0..n)
            .map(|c| bundle.intrinsics_std(&solution.state, c))
            .collect(),
        views_used,
        board_poses,
        detections,
        mono,
        iterations: solution.iterations,
        termination: solution.termination,
        cameras: solution.state.cameras,
    })
}

#[cfg(test)]
mod tests {
    use super::super::zhang::fixtures::*;
    use super::*;
    use crate::geometry::se3;
    use crate::rig::Distortion;
    use nalgebra::{Point3, Vector2, Vector6};
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    /// A second camera unlike the first (other intrinsics and distortion).
    fn other_camera(name: &str) -> Camera {
        Camera {
            name: name.into(),
            fx: 542.0,
            fy: 541.0,
            cx: 328.0,
            cy: 247.0,
            dist: Distortion::from([-0.28, 0.10, -0.0006, 0.0013, -0.02]),
            ..true_camera(name)
        }
    }

    /// `cam0_from_cam` of the stereo pair: 0.0835 m to the right, turned by about a degree.
    fn stereo_extrinsic() -> Isometry3<f64> {
        Isometry3::new(
            Vector3::new(0.0835, 0.001, -0.0027),
            Vector3::new(-0.018, -0.021, 0.005),
        )
    }

    /// Rendered captures of a rig given as `(cam0_from_cam, camera)`, and the board poses.
    fn captures(
        rig: &[(Isometry3<f64>, Camera)],
        count: usize,
        sigma_px: f64,
        seed: u64,
    ) -> (Vec<RigView>, Vec<Isometry3<f64>>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let cams: Vec<_> = rig.iter().map(|(e, c)| (e.inverse(), c.clone())).collect();
        let poses: Vec<_> = (0..count).map(|_| random_pose(&mut rng, &cams)).collect();
        let views = poses
            .iter()
            .map(|pose| RigView {
                per_camera: cams
                    .iter()
                    .map(|(cam_from_cam0, cam)| {
                        Some(render(cam, &(cam_from_cam0 * pose), sigma_px, &mut rng))
                    })
                    .collect(),
            })
            .collect();
        (views, poses)
    }

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    fn k3() -> CalibParams {
        CalibParams {
            k3: true,
            ..CalibParams::default()
        }
    }

    fn calibrate(rig: &[(Isometry3<f64>, Camera)], views: &[RigView]) -> RigCalibration {
        let names: Vec<&str> = rig.iter().map(|(_, c)| c.name.as_str()).collect();
        let sizes: Vec<_> = rig.iter().map(|(_, c)| (c.width, c.height)).collect();
        calibrate_rig(&names, &sizes, views, &k3()).unwrap()
    }

    #[test]
    fn relative_pose_jacobians_match_central_differences() {
        let cams = vec![true_camera("a"), other_camera("b")];
        let state = BundleState {
            cameras: cams,
            cam_from_cam0: vec![Isometry3::identity(), stereo_extrinsic().inverse()],
            cam0_from_board: vec![Isometry3::new(
                Vector3::new(-0.1, -0.05, 0.5),
                Vector3::new(0.3, 0.4, -0.2),
            )],
        };
        let corner = (Vector3::new(0.15, 0.075, 0.0), Vector2::new(310.0, 250.0));
        let bundle = BoardBundle {
            free: FreeIntrinsics {
                k3: true,
                fix_aspect: false,
            },
            observations: Vec::new(),
        };
        let lin = bundle.linearise_point(&state, 1, 0, &corner).unwrap();
        let r = |s: &BundleState| BoardBundle::residual(s, 1, 0, &corner).unwrap();
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for k in 0..6 {
            let mut xi = Vector6::zeros();
            xi[k] = h;
            let relative = |xi: &Vector6<f64>| {
                let mut s = state.clone();
                s.cam_from_cam0[1] = se3::exp(xi) * s.cam_from_cam0[1];
                s
            };
            let board = |xi: &Vector6<f64>| {
                let mut s = state.clone();
                s.cam0_from_board[0] = se3::exp(xi) * s.cam0_from_board[0];
                s
            };
            let numeric = (r(&relative(&xi)) - r(&relative(&-xi))) / (2.0 * h);
            let err = (lin.d_cam_from_cam0.column(k) - numeric).norm() / numeric.norm().max(1.0);
            assert!(err < 1e-6, "relative pose column {k}: {err:e}");
            worst = worst.max(err);
            let numeric = (r(&board(&xi)) - r(&board(&-xi))) / (2.0 * h);
            let err = (lin.d_cam0_from_board.column(k) - numeric).norm() / numeric.norm().max(1.0);
            assert!(
                err < 1e-6,
                "board pose through camera 1, column {k}: {err:e}"
            );
            worst = worst.max(err);
        }
        // Camera 1's intrinsics: fx moves u by x_d of the point in camera 1.
        let q = state.cam_from_cam0[1] * (state.cam0_from_board[0] * Point3::from(corner.0));
        let xd = state.cameras[1].distort(&Vector2::new(q.x / q.z, q.y / q.z));
        assert!((lin.d_intrinsics[(0, 0)] - xd.x).abs() < 1e-15);
        assert!(worst < 1e-6);
    }

    #[test]
    fn robust_mean_pose_ignores_an_outlier() {
        let truth = stereo_extrinsic();
        let mut samples: Vec<_> = (0..7)
            .map(|i| {
                let d = 1e-4 * (i as f64 - 3.0);
                se3::exp(&Vector6::new(d, -d, d, d, 0.5 * d, -d)) * truth
            })
            .collect();
        samples.push(Isometry3::new(
            Vector3::new(1.0, 2.0, 3.0),
            Vector3::new(0.5, 0.2, 0.1),
        ));
        let mean = robust_mean_pose(&samples).unwrap();
        assert!((mean.translation.vector - truth.translation.vector).norm() < 1e-3);
        assert!(so3::rotation_angle_between(&mean.rotation, &truth.rotation) < 1e-3);
        assert!(robust_mean_pose(&[]).is_none());
        let one = robust_mean_pose(&[truth]).unwrap();
        assert!((one.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-15);
    }

    #[test]
    fn noise_free_stereo_pair_recovers_the_baseline_and_intrinsics() {
        let rig = [
            (Isometry3::identity(), true_camera("left")),
            (stereo_extrinsic(), other_camera("right")),
        ];
        let (views, poses) = captures(&rig, 12, 0.0, 11);
        let calib = calibrate(&rig, &views);
        let baseline = calib.cam0_from_cam[1].translation.vector.norm();
        let truth = stereo_extrinsic();
        assert!(
            rel(baseline, truth.translation.vector.norm()) < 1e-6,
            "{baseline}"
        );
        assert!((calib.cam0_from_cam[1].to_homogeneous() - truth.to_homogeneous()).norm() < 1e-7);
        assert_eq!(calib.cam0_from_cam[0], Isometry3::identity());
        for ((_, cam), est) in rig.iter().zip(&calib.cameras) {
            assert!(
                rel(est.fx, cam.fx) < 1e-6 && rel(est.fy, cam.fy) < 1e-6,
                "{est:?}"
            );
            assert!((est.cx - cam.cx).abs() < 1e-4 && (est.dist.k1 - cam.dist.k1).abs() < 1e-6);
        }
        assert!(calib.rms_px < 1e-6 && calib.per_camera_rms_px.iter().all(|r| *r < 1e-6));
        assert_eq!(calib.views_used, (0..12).collect::<Vec<_>>());
        for (est, truth) in calib.board_poses.iter().zip(&poses) {
            assert!((est.unwrap().to_homogeneous() - truth.to_homogeneous()).norm() < 1e-7);
        }
        assert!(calib.detections.iter().all(|d| d.used && d.note.is_none()));
    }

    #[test]
    fn noisy_stereo_pair_gives_the_baseline_within_half_a_percent() {
        let rig = [
            (Isometry3::identity(), true_camera("left")),
            (stereo_extrinsic(), other_camera("right")),
        ];
        let (views, _) = captures(&rig, 13, 0.1, 12);
        let calib = calibrate(&rig, &views);
        let baseline = calib.cam0_from_cam[1].translation.vector.norm();
        let truth = stereo_extrinsic().translation.vector.norm();
        eprintln!(
            "noisy stereo: baseline {baseline:.6} m (truth {truth:.6}), rms {:.4} px {:?}, fx \
             {:.3} {:.3}, {} iterations",
            calib.rms_px,
            calib.per_camera_rms_px,
            calib.cameras[0].fx,
            calib.cameras[1].fx,
            calib.iterations
        );
        assert!(rel(baseline, truth) < 5e-3);
        assert!((0.12..0.15).contains(&calib.rms_px));
        assert!(rel(calib.cameras[1].fx, 542.0) < 2e-3);
        // The joint solve fits at least as well as the two cameras alone.
        for (m, r) in calib.mono.iter().zip(&calib.per_camera_rms_px) {
            assert!(
                *r >= m.rms_px - 1e-9 && *r < m.rms_px * 1.05,
                "{r} vs {}",
                m.rms_px
            );
        }
    }

    fn l_triple() -> [(Isometry3<f64>, Camera); 3] {
        [
            (Isometry3::identity(), true_camera("cam0")),
            (
                Isometry3::new(
                    Vector3::new(0.10, 0.0, 0.0),
                    Vector3::new(0.0, -0.01, 0.004),
                ),
                other_camera("cam1"),
            ),
            (
                Isometry3::new(
                    Vector3::new(0.0, 0.10, 0.0),
                    Vector3::new(0.012, 0.0, -0.003),
                ),
                Camera {
                    fx: 530.0,
                    fy: 531.5,
                    cx: 318.0,
                    cy: 242.0,
                    ..true_camera("cam2")
                },
            ),
        ]
    }

    #[test]
    fn l_shaped_triple_recovers_both_baselines() {
        let rig = l_triple();
        for (sigma, tolerance) in [(0.0, 1e-6), (0.1, 5e-3)] {
            let (views, _) = captures(&rig, 12, sigma, 13);
            let calib = calibrate(&rig, &views);
            for (c, (cam0_from_cam, _)) in rig.iter().enumerate().skip(1) {
                let est = calib.cam0_from_cam[c].translation.vector;
                let truth = cam0_from_cam.translation.vector;
                eprintln!("triple, noise {sigma} px: camera {c} at {est:?} (truth {truth:?})");
                assert!(rel(est.norm(), truth.norm()) < tolerance, "{est:?}");
                assert!(
                    (est - truth).norm() < tolerance * 2.0 * truth.norm(),
                    "{est:?}"
                );
            }
            assert!(calib.rms_px < if sigma == 0.0 { 1e-6 } else { 0.15 });
        }
    }

    #[test]
    fn partial_views_and_missing_cameras_are_used() {
        let rig = l_triple();
        let (mut views, poses) = captures(&rig, 14, 0.0, 14);
        views[0].per_camera[0] = None; // only cam1 and cam2
        views[1].per_camera[1] = None;
        views[2].per_camera[2] = None;
        views[3].per_camera = vec![None, None, views[3].per_camera[2].clone()];
        views[4].per_camera = vec![None; 3]; // nobody
        // A partial detection: cam1 sees only the board's first three rows.
        let partial: Vec<BoardCorner> = views[5].per_camera[1]
            .as_ref()
            .unwrap()
            .iter()
            .filter(|(p, _)| p.y < 0.06)
            .cloned()
            .collect();
        assert_eq!(partial.len(), 27);
        views[5].per_camera[1] = Some(partial);
        // Too few corners in one detection: skipped and reported, not fatal.
        views[6].per_camera[2].as_mut().unwrap().truncate(3);
        let calib = calibrate(&rig, &views);
        assert_eq!(
            calib.views_used,
            [0, 1, 2, 3, 5, 6, 7, 8, 9, 10, 11, 12, 13]
        );
        assert!(calib.board_poses[4].is_none());
        for k in [0, 3] {
            let est = calib.board_poses[k].unwrap();
            assert!(
                (est.to_homogeneous() - poses[k].to_homogeneous()).norm() < 1e-7,
                "{k}"
            );
        }
        for ((cam0_from_cam, _), est) in rig.iter().zip(&calib.cam0_from_cam) {
            assert!((est.to_homogeneous() - cam0_from_cam.to_homogeneous()).norm() < 1e-7);
        }
        let skipped = calib
            .detections
            .iter()
            .find(|d| d.capture == 6 && d.camera == 2)
            .unwrap();
        assert!(!skipped.used && skipped.rms_px.is_nan());
        assert!(
            skipped.note.as_deref().unwrap().contains("3 corners"),
            "{skipped:?}"
        );
        assert_eq!(calib.detections.len(), 3 * 14 - 8);
        assert!(calib.rms_px < 1e-6);
    }

    #[test]
    fn bad_shapes_and_disconnected_cameras_are_errors() {
        let rig = [
            (Isometry3::identity(), true_camera("left")),
            (stereo_extrinsic(), other_camera("right")),
        ];
        let (mut views, _) = captures(&rig, 8, 0.0, 15);
        let params = k3();
        let sizes = [(640, 480); 2];
        assert!(matches!(
            calibrate_rig(&["left"], &sizes, &views, &params),
            Err(CalibrateError::RigShape { names: 1, sizes: 2 })
        ));
        assert!(matches!(
            calibrate_rig(&[], &[], &views, &params),
            Err(CalibrateError::RigShape { .. })
        ));
        let mut short = views.clone();
        short[3].per_camera.pop();
        assert!(matches!(
            calibrate_rig(&["left", "right"], &sizes, &short, &params),
            Err(CalibrateError::CaptureShape {
                capture: 3,
                got: 1,
                expected: 2
            })
        ));
        // Left sees captures 0-3, right 4-7: no capture in common.
        for (k, v) in views.iter_mut().enumerate() {
            v.per_camera[usize::from(k < 4)] = None;
        }
        let err = calibrate_rig(&["left", "right"], &sizes, &views, &params).unwrap_err();
        assert_eq!(
            err,
            CalibrateError::NoCommonCaptures {
                camera: "right".into()
            }
        );
        assert!(
            err.to_string()
                .starts_with("rig: camera right never sees the board")
        );
    }

    #[test]
    fn opencv_sample_stereo_pair_gives_opencv_baseline() {
        let (left, right) = (opencv_views("left"), opencv_views("right"));
        let views: Vec<RigView> = left
            .into_iter()
            .zip(right)
            .map(|(l, r)| RigView {
                per_camera: vec![Some(l), Some(r)],
            })
            .collect();
        let start = std::time::Instant::now();
        let calib = calibrate_rig(&["left", "right"], &[(640, 480); 2], &views, &k3()).unwrap();
        let ms = start.elapsed().as_secs_f64() * 1e3;
        let t = calib.cam0_from_cam[1].translation.vector;
        let baseline = t.norm();
        let dropped: Vec<_> = calib
            .detections
            .iter()
            .filter(|d| !d.used)
            .map(|d| (d.capture, d.camera))
            .collect();
        eprintln!(
            "opencv stereo: baseline {baseline:.6} m, t {t:?}, rms {:.4} px {:?}, dropped \
             {dropped:?}, left fx {:.3} fy {:.3} cx {:.3} cy {:.3}, right fx {:.3} fy {:.3} cx \
             {:.3} cy {:.3}, {} iterations ({:?}), {ms:.1} ms",
            calib.rms_px,
            calib.per_camera_rms_px,
            calib.cameras[0].fx,
            calib.cameras[0].fy,
            calib.cameras[0].cx,
            calib.cameras[0].cy,
            calib.cameras[1].fx,
            calib.cameras[1].fy,
            calib.cameras[1].cx,
            calib.cameras[1].cy,
            calib.iterations,
            calib.termination
        );
        for d in calib.detections.iter().filter(|d| !d.used) {
            eprintln!("  capture {} camera {}: {:?}", d.capture, d.camera, d.note);
        }
        // OpenCV 5.1 stereoCalibrate (opencv_calib_reference.json): 0.083505 m.
        assert!(rel(baseline, 0.0835) < 5e-3, "baseline {baseline}");
        // The right camera sits to the right of the left one (x > 0 in cam0).
        assert!(
            t.x > 0.08 && t.y.abs() < 0.005 && t.z.abs() < 0.005,
            "{t:?}"
        );
        assert_eq!(dropped, [(1, 0), (1, 1)]);
        assert!(calib.rms_px < 0.32, "rms {}", calib.rms_px);
        // OpenCV 5.1 on the same 12 pairs (calibrateCamera per camera, then stereoCalibrate
        // with CALIB_USE_INTRINSIC_GUESS): baseline 0.0833056 m, RMS 0.296189 px.
        assert!(rel(baseline, 0.0833056) < 1e-4, "baseline {baseline}");
        assert!(
            (calib.rms_px - 0.296189).abs() < 1e-4,
            "rms {}",
            calib.rms_px
        );
        // Every detection kept, as OpenCV's stereoCalibrate does: with these corners and every
        // intrinsic free (CALIB_USE_INTRINSIC_GUESS from each camera's calibrateCamera, k3
        // free), OpenCV 5.1 gives a baseline of 0.0834532 m at an RMS of 0.4447 px.
        let keep = CalibParams {
            outlier_ratio: f64::INFINITY,
            ..k3()
        };
        let all = calibrate_rig(&["left", "right"], &[(640, 480); 2], &views, &keep).unwrap();
        let baseline = all.cam0_from_cam[1].translation.vector.norm();
        eprintln!(
            "opencv stereo, every detection: baseline {baseline:.6} m, rms {:.4} px {:?}, left fx \
             {:.3} right fx {:.3}, std {:?}",
            all.rms_px,
            all.per_camera_rms_px,
            all.cameras[0].fx,
            all.cameras[1].fx,
            all.intrinsics_std
        );
        assert!(rel(baseline, 0.0835) < 5e-3, "baseline {baseline}");
        assert!(rel(baseline, 0.0834532) < 1e-3, "baseline {baseline}");
        assert!(all.rms_px <= 1.01 * 0.4447, "rms {}", all.rms_px);
    }
}
