//! `reefmap calibrate`: a camera, a stereo pair or an L-shaped triple calibrated from views of a
//! chessboard held in front of the rig (in the water, where the port's refraction changes the
//! intrinsics). The steps, each in its own file:
//! 1. [`detect`]: the board's inner corners in every image, sub-pixel, with their indices;
//!    boards cut by the image border give the corners they show.
//! 2. [`zhang`]: Zhang's method per camera (homographies, the closed-form intrinsics, the
//!    views' poses), then Levenberg-Marquardt over the intrinsics, the distortion and every
//!    view's pose; views far worse than the rest are dropped and reported.
//! 3. [`rig`]: with more cameras, one Levenberg-Marquardt over every camera's intrinsics and
//!    distortion, their poses relative to cam0 and the board's pose at every capture.
//!
//! The result is a [`Calibration`] with the body frame at cam0 (`T_body_cam0` the identity);
//! which pair is horizontal and which vertical follows from the extrinsics, as everywhere.

pub mod detect;
pub mod rig;
pub mod zhang;

use std::path::{Path, PathBuf};
use std::time::Instant;

use image::GrayImage;
use nalgebra::{Isometry3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

use crate::error::{bad_argument, bad_input};
use crate::rig::calib::PairOrientation;
use crate::rig::{CalibratedCamera, Calibration, Medium};
use detect::{BoardSize, DetectParams, Detection, detect_chessboard};
use zhang::CalibParams;

/// What to calibrate.
#[derive(Debug, Clone)]
pub struct CalibrateConfig {
    /// Each camera's images, cam0 first; with several cameras, image `i` of each is one
    /// synchronised capture.
    pub images: Vec<Vec<PathBuf>>,
    pub board: BoardSize,
    /// The side of a square (m).
    pub square_m: f64,
    pub medium: Medium,
    pub params: CalibParams,
    /// Draw the corners found on every view into this folder.
    pub debug: Option<PathBuf>,
}

/// One image's detection, for the report.
#[derive(Debug, Clone, Serialize)]
pub struct ImageRow {
    pub camera: usize,
    pub image: PathBuf,
    /// Corners found (0: no board).
    pub corners: usize,
    /// Every corner of the board found.
    pub complete: bool,
    /// The view's reprojection RMS after the calibration (px), when it was used.
    pub rms_px: Option<f64>,
    /// Why the view was not used, when it was not.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

/// One calibrated camera, as `--json` prints it.
#[derive(Debug, Clone, Serialize)]
pub struct CameraRow {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]`.
    pub dist: [f64; 5],
    pub views_used: usize,
    pub rms_px: f64,
}

/// A camera against cam0: OpenCV's `stereoCalibrate` convention, `p_cam = R p_cam0 + t`.
#[derive(Debug, Clone, Serialize)]
pub struct PairRow {
    pub camera: usize,
    /// `horizontal` or `vertical` (or `axial`), from the extrinsics.
    pub orientation: &'static str,
    pub baseline_m: f64,
    #[serde(rename = "R")]
    pub r: [[f64; 3]; 3],
    pub t: [f64; 3],
}

/// `calibrate --json` (PRODUCT.md's keys: `rms_px`, `cameras`, and for pairs `baseline_m`,
/// `R`, `t` of cam1).
#[derive(Debug, Clone, Serialize)]
pub struct CalibrateReport {
    /// Over every corner of every view used, all cameras.
    pub rms_px: f64,
    pub cameras: Vec<CameraRow>,
    /// cam1 against cam0 (a pair or a triple).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub baseline_m: Option<f64>,
    #[serde(rename = "R", skip_serializing_if = "Option::is_none")]
    pub r: Option<[[f64; 3]; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub t: Option<[f64; 3]>,
    /// Every camera but cam0 against cam0.
    pub pairs: Vec<PairRow>,
    pub medium: Medium,
    pub images: Vec<ImageRow>,
    /// Views with the board found, per camera.
    pub found: Vec<usize>,
    pub detect_ms: f64,
    pub solve_ms: f64,
}

/// The board's corners of one view: board points (z = 0, metres) with their pixels.
type View = Vec<zhang::BoardCorner>;

fn board_view(d: &Detection, square_m: f64) -> View {
    d.corners
        .iter()
        .map(|c| {
            (
                Vector3::new(c.col as f64 * square_m, c.row as f64 * square_m, 0.0),
                c.pixel,
            )
        })
        .collect()
}

fn read_gray(path: &Path) -> anyhow::Result<GrayImage> {
    let img = image::open(path).map_err(|e| bad_input(path, e))?;
    Ok(img.to_luma8())
}

/// Calibrate: the calibration, and the report.
///
/// # Errors
/// Bad input, each one line naming the file or flag: no images, unreadable images, cameras
/// with different numbers of images, images of one camera with different sizes, a board found
/// in too few views (or nowhere, e.g. a `--board` size that does not fit), a calibration that
/// does not converge.
pub fn calibrate(config: &CalibrateConfig) -> anyhow::Result<(Calibration, CalibrateReport)> {
    let n_cams = config.images.len();
    if n_cams == 0 || config.images[0].is_empty() {
        return Err(bad_argument("no images to calibrate from"));
    }
    let n = config.images[0].len();
    for (k, list) in config.images.iter().enumerate().skip(1) {
        if list.len() != n {
            return Err(bad_argument(format!(
                "{} has {} images, the first camera {n}: the views must be synchronised captures, one image per camera each",
                flag_name(k),
                list.len()
            )));
        }
    }
    if !(config.square_m > 0.0 && config.square_m.is_finite()) {
        return Err(bad_argument(format!(
            "--square {}: a positive size in metres",
            config.square_m
        )));
    }
    if config.board.cols < 2 || config.board.rows < 2 {
        return Err(bad_argument("--board: at least 2x2 inner corners"));
    }
    let t_detect = Instant::now();
    let jobs: Vec<(usize, &PathBuf)> = config
        .images
        .iter()
        .enumerate()
        .flat_map(|(k, list)| list.iter().map(move |p| (k, p)))
        .collect();
    let params = DetectParams::default();
    let detected: Vec<anyhow::Result<(GrayImage, Option<Detection>)>> = jobs
        .par_iter()
        .map(|(_, path)| {
            let img = read_gray(path)?;
            let d = detect_chessboard(&img, config.board, &params);
            Ok((img, d))
        })
        .collect();
    let detect_ms = t_detect.elapsed().as_secs_f64() * 1e3;
    let mut sizes: Vec<Option<(u32, u32)>> = vec![None; n_cams];
    let mut detections: Vec<Vec<Option<Detection>>> = vec![Vec::with_capacity(n); n_cams];
    for ((k, path), result) in jobs.iter().zip(detected) {
        let (img, d) = result?;
        match sizes[*k] {
            None => sizes[*k] = Some(img.dimensions()),
            Some(s) if s != img.dimensions() => {
                return Err(bad_input(
                    path,
                    format!(
                        "{}x{}, the camera's other images are {}x{}",
                        img.width(),
                        img.height(),
                        s.0,
                        s.1
                    ),
                ));
            }
            Some(_) => {}
        }
        if let (Some(dir), Some(d)) = (&config.debug, d.as_ref()) {
            write_debug(dir, *k, path, &img, d)?;
        }
        detections[*k].push(d);
    }
    let found: Vec<usize> = detections
        .iter()
        .map(|v| v.iter().filter(|d| d.is_some()).count())
        .collect();
    for (k, &f) in found.iter().enumerate() {
        if f == 0 {
            return Err(bad_argument(format!(
                "no {}x{} chessboard found in any of the {n} images of {} (is --board the count of inner corners, columns x rows?)",
                config.board.cols,
                config.board.rows,
                flag_name(k)
            )));
        }
    }
    let names: Vec<String> = (0..n_cams).map(|k| format!("cam{k}")).collect();
    let views: Vec<Vec<Option<View>>> = detections
        .iter()
        .map(|v| {
            v.iter()
                .map(|d| d.as_ref().map(|d| board_view(d, config.square_m)))
                .collect()
        })
        .collect();
    // A failed calibration says where the board was found (too few views: often a --board
    // that is not the board's).
    let seen = |e: zhang::CalibrateError| {
        let counts: Vec<String> = detections
            .iter()
            .enumerate()
            .map(|(k, v)| {
                let complete = v.iter().flatten().filter(|d| d.complete).count();
                format!("{} {} of {n} ({complete} complete)", flag_name(k), found[k])
            })
            .collect();
        bad_argument(format!(
            "calibration: {e}; the {}x{} board was found in {}",
            config.board.cols,
            config.board.rows,
            counts.join(", ")
        ))
    };
    let t_solve = Instant::now();
    // Each view's RMS in each camera when it was used, else why not.
    let mut outcome: Vec<Vec<ViewOutcome>> = vec![vec![ViewOutcome::NotFound; n]; n_cams];
    let (cameras, cam0_from_cam, per_camera_rms, rms_px) = if n_cams == 1 {
        let (w, h) = sizes[0].unwrap_or_default();
        let index: Vec<usize> = (0..n).filter(|&i| views[0][i].is_some()).collect();
        let only: Vec<View> = views[0].iter().flatten().cloned().collect();
        let mono = zhang::calibrate_camera(&names[0], w, h, &only, &config.params).map_err(seen)?;
        for v in &mono.views {
            if let Some(&i) = index.get(v.index) {
                outcome[0][i] = ViewOutcome::of(v.used, v.rms_px, v.note.as_deref());
            }
        }
        (
            vec![mono.camera],
            vec![Isometry3::identity()],
            vec![mono.rms_px],
            mono.rms_px,
        )
    } else {
        let captures: Vec<rig::RigView> = (0..n)
            .map(|i| rig::RigView {
                per_camera: views.iter().map(|v| v[i].clone()).collect(),
            })
            .collect();
        let sizes: Vec<(u32, u32)> = sizes.iter().map(|s| s.unwrap_or_default()).collect();
        let name_refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let r = rig::calibrate_rig(&name_refs, &sizes, &captures, &config.params).map_err(seen)?;
        for d in &r.detections {
            if let Some(slot) = outcome.get_mut(d.camera).and_then(|o| o.get_mut(d.capture)) {
                *slot = ViewOutcome::of(d.used, d.rms_px, d.note.as_deref());
            }
        }
        (r.cameras, r.cam0_from_cam, r.per_camera_rms_px, r.rms_px)
    };
    let solve_ms = t_solve.elapsed().as_secs_f64() * 1e3;
    let calib = Calibration {
        medium: config.medium,
        cameras: cameras
            .iter()
            .zip(&cam0_from_cam)
            .map(|(c, pose)| CalibratedCamera {
                camera: c.clone(),
                body_from_cam: *pose,
                rate_hz: None,
            })
            .collect(),
        imu: None,
    };
    calib
        .validate()
        .map_err(|e| bad_argument(format!("calibration: {e}")))?;
    let mut images = Vec::new();
    for (k, list) in config.images.iter().enumerate() {
        for (i, path) in list.iter().enumerate() {
            let d = detections[k][i].as_ref();
            let (rms_px, note) = match &outcome[k][i] {
                ViewOutcome::NotFound => (None, Some("no board found".to_string())),
                ViewOutcome::Used(rms) => (Some(*rms), None),
                ViewOutcome::Left(why) => (None, Some(why.clone())),
            };
            images.push(ImageRow {
                camera: k,
                image: path.clone(),
                corners: d.map_or(0, |d| d.corners.len()),
                complete: d.is_some_and(|d| d.complete),
                rms_px,
                note,
            });
        }
    }
    let camera_rows: Vec<CameraRow> = cameras
        .iter()
        .enumerate()
        .map(|(k, c)| CameraRow {
            name: c.name.clone(),
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            dist: c.dist.into(),
            views_used: outcome[k]
                .iter()
                .filter(|o| matches!(o, ViewOutcome::Used(_)))
                .count(),
            rms_px: per_camera_rms.get(k).copied().unwrap_or(f64::NAN),
        })
        .collect();
    let pairs: Vec<PairRow> = calib
        .pairs_with_reference()
        .iter()
        .map(|g| {
            let cam_from_cam0 = cam0_from_cam[g.other].inverse();
            let m = cam_from_cam0.rotation.to_rotation_matrix();
            let m = m.matrix();
            let t = cam_from_cam0.translation.vector;
            PairRow {
                camera: g.other,
                orientation: match g.orientation {
                    PairOrientation::Horizontal => "horizontal",
                    PairOrientation::Vertical => "vertical",
                    PairOrientation::Axial => "axial",
                },
                baseline_m: g.baseline_m,
                r: [
                    [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
                    [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
                    [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
                ],
                t: [t.x, t.y, t.z],
            }
        })
        .collect();
    let first = pairs.iter().find(|p| p.camera == 1);
    let report = CalibrateReport {
        rms_px,
        cameras: camera_rows,
        baseline_m: first.map(|p| p.baseline_m),
        r: first.map(|p| p.r),
        t: first.map(|p| p.t),
        pairs,
        medium: config.medium,
        images,
        found,
        detect_ms,
        solve_ms,
    };
    Ok((calib, report))
}

/// What became of one image's view.
#[derive(Debug, Clone, PartialEq)]
enum ViewOutcome {
    NotFound,
    /// Used, with its RMS (px).
    Used(f64),
    /// Found but not used: why.
    Left(String),
}

impl ViewOutcome {
    fn of(used: bool, rms_px: f64, note: Option<&str>) -> Self {
        if used {
            Self::Used(rms_px)
        } else {
            Self::Left(note.unwrap_or("not used").to_string())
        }
    }
}

/// How the command line names camera `k`'s images.
fn flag_name(k: usize) -> &'static str {
    match k {
        0 => "IMAGES",
        1 => "--right",
        2 => "--below",
        _ => "a camera",
    }
}

/// `DIR/camK_NAME.png`: the view with each corner found marked by a cross coloured by its
/// row, and a line through each row in order (so the ordering shows).
fn write_debug(
    dir: &Path,
    camera: usize,
    path: &Path,
    img: &GrayImage,
    d: &Detection,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| bad_input(dir, e))?;
    let mut rgb = image::DynamicImage::ImageLuma8(img.clone()).to_rgb8();
    let rows = d.corners.iter().map(|c| c.row).max().unwrap_or(0) + 1;
    let color = |row: usize| -> [u8; 3] {
        let t = row as f32 / rows.max(2).saturating_sub(1) as f32;
        [
            (255.0 * (1.0 - t)) as u8,
            (255.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8,
            (255.0 * t) as u8,
        ]
    };
    let mut plot = |x: f64, y: f64, c: [u8; 3]| {
        let (x, y) = (x.round(), y.round());
        if x >= 0.0 && y >= 0.0 && (x as u32) < rgb.width() && (y as u32) < rgb.height() {
            rgb.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    };
    for pair in d.corners.windows(2) {
        if pair[0].row == pair[1].row {
            let (a, b) = (pair[0].pixel, pair[1].pixel);
            let steps = (b - a).norm().ceil().max(1.0) as usize;
            for s in 0..=steps {
                let p = a + (b - a) * (s as f64 / steps as f64);
                plot(p.x, p.y, color(pair[0].row));
            }
        }
    }
    for c in &d.corners {
        for k in -4i32..=4 {
            let k = f64::from(k);
            plot(c.pixel.x + k, c.pixel.y, color(c.row));
            plot(c.pixel.x, c.pixel.y + k, color(c.row));
        }
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "view".into());
    let out = dir.join(format!("cam{camera}_{stem}.png"));
    let mut bytes = Vec::new();
    rgb.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| bad_input(&out, e))?;
    crate::io::atomic::write_bytes_atomic(&out, &bytes).map_err(|e| bad_input(&out, e))
}
