//! `reefmap stereo LEFT RIGHT (--calib FILE | --rectified --max-disp N) --out DISP.pfm`: one
//! disparity map of the first image. `.pfm` output holds float disparities (invalid = +inf),
//! `.png` 16-bit disparity x16 (0 = invalid). With `--gt`, the map is scored against ground
//! truth (bad-N over every pixel with valid ground truth, a missing estimate counting as bad).

use std::path::{Path, PathBuf};
use std::time::Instant;

use image::GrayImage;
use serde::Serialize;

use super::{bad_argument, bad_input};
use crate::rig::Calibration;
use crate::rig::calib::PairOrientation;
use crate::stereo::disparity::{Along, Partner};
use crate::stereo::disparity::{DisparityMode, DisparityParams};
use crate::stereo::eval::{DisparityScore, read_ground_truth, score};
use crate::stereo::points::RectifiedGeometry;
use crate::stereo::rectify::{Rectification, RectifyParams};
use crate::stereo::{DisparityMap, compute_disparity_multi};

/// Compute one disparity map of the first image.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The reference (left) image.
    pub left: PathBuf,
    /// The second (right) image.
    pub right: PathBuf,
    /// A third image (L-shaped trinocular rig: the camera below the reference); the costs of
    /// both pairs are summed at equal depth.
    #[arg(long)]
    pub third: Option<PathBuf>,
    /// Calibration (reefmap calib YAML) of the cameras in the order LEFT, RIGHT, THIRD: the
    /// images are rectified first, and the map is of the rectified reference image.
    #[arg(long, conflicts_with = "rectified")]
    pub calib: Option<PathBuf>,
    /// The images are already rectified (RIGHT beside LEFT at +x, THIRD below it at +y).
    #[arg(long)]
    pub rectified: bool,
    /// With --rectified --third: the vertical baseline over the horizontal one.
    #[arg(long, default_value_t = 1.0)]
    pub third_ratio: f32,
    /// Largest disparity searched (needed with --rectified; with --calib the default covers
    /// surfaces 1 m away: `f b / 1 m`, within 63..=255); the range is min-disp..=max-disp.
    #[arg(long)]
    pub max_disp: Option<u32>,
    /// Smallest disparity searched.
    #[arg(long, default_value_t = 0)]
    pub min_disp: i32,
    /// Matcher: fast (pyramid block matching) or quality (census + semi-global matching).
    #[arg(long, value_enum, default_value_t = ModeArg::Fast)]
    pub mode: ModeArg,
    /// Output: .pfm (float, invalid = +inf) or .png (16-bit, disparity x16, 0 = invalid).
    #[arg(long)]
    pub out: PathBuf,
    /// Run the computation N times and report the median time.
    #[arg(long, default_value_t = 1)]
    pub repeat: u32,
    /// Ground-truth disparity to score against (PFM, or PNG/PGM holding scale x disparity).
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Scale of an integer ground-truth image (Middlebury: tsukuba 16, venus 8, teddy/cones 4).
    #[arg(long, default_value_t = 1.0)]
    pub gt_scale: f32,
    /// Pixels at the border left out of the score.
    #[arg(long, default_value_t = 0)]
    pub gt_border: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    Fast,
    Quality,
}

#[derive(Debug, Serialize)]
struct Report {
    width: usize,
    height: usize,
    mode: &'static str,
    min_disparity: i32,
    num_disparities: u32,
    valid_fraction: f64,
    disparity_ms: f64,
    repeat: u32,
    #[serde(skip_serializing_if = "Option::is_none")]
    score: Option<DisparityScore>,
}

fn read_gray(path: &Path) -> anyhow::Result<GrayImage> {
    let img = image::open(path).map_err(|e| bad_input(path, e))?;
    Ok(img.to_luma8())
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        let ext = self
            .out
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("pfm" | "png")) {
            return Err(bad_input(&self.out, "output must end in .pfm or .png"));
        }
        if self.rectified == self.calib.is_some() {
            return Err(bad_argument(
                "give either --calib FILE or --rectified --max-disp N",
            ));
        }
        if self.max_disp.is_none() && self.calib.is_none() {
            return Err(bad_argument("--rectified needs --max-disp N"));
        }
        if self.repeat == 0 {
            return Err(bad_argument("--repeat must be at least 1"));
        }
        let mut images = vec![read_gray(&self.left)?, read_gray(&self.right)?];
        let mut paths = vec![&self.left, &self.right];
        if let Some(third) = &self.third {
            images.push(read_gray(third)?);
            paths.push(third);
        }
        for (img, path) in images.iter().zip(&paths).skip(1) {
            if img.dimensions() != images[0].dimensions() {
                return Err(bad_input(
                    path,
                    format!(
                        "is {}x{}, the left image {}x{}",
                        img.width(),
                        img.height(),
                        images[0].width(),
                        images[0].height()
                    ),
                ));
            }
        }
        // Rectify with the calibration, or take the images as they are.
        let (auto_max_disp, reference, partner_images, layout) = match &self.calib {
            Some(calib_path) => {
                let calib =
                    Calibration::from_file(calib_path).map_err(|e| bad_input(calib_path, e))?;
                if calib.cameras.len() < images.len() {
                    return Err(bad_input(
                        calib_path,
                        format!(
                            "has {} cameras for {} images",
                            calib.cameras.len(),
                            images.len()
                        ),
                    ));
                }
                for (i, (img, path)) in images.iter().zip(&paths).enumerate() {
                    let c = &calib.cameras[i].camera;
                    if img.dimensions() != (c.width, c.height) {
                        return Err(bad_input(
                            path,
                            format!(
                                "is {}x{}, calibration camera {} is {}x{}",
                                img.width(),
                                img.height(),
                                c.name,
                                c.width,
                                c.height
                            ),
                        ));
                    }
                }
                let indices: Vec<usize> = (0..images.len()).collect();
                let rect = Rectification::new(&calib, &indices, &RectifyParams::default())
                    .map_err(|e| bad_input(calib_path, e))?;
                let rectified = images
                    .iter()
                    .enumerate()
                    .map(|(i, img)| rect.remap(i, img))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| bad_input(calib_path, e))?;
                // The horizontal pair first: the map is in its disparity units.
                let mut pairs: Vec<_> = rect.pairs().to_vec();
                pairs.sort_by_key(|p| p.orientation != PairOrientation::Horizontal);
                if pairs.iter().any(|p| p.baseline_m <= 0.0) {
                    return Err(bad_input(
                        calib_path,
                        "the second and third cameras must sit right of and below the first (swap the images)",
                    ));
                }
                let b0 = pairs[0].baseline_m;
                let layout: Vec<(usize, Along, f32)> = pairs
                    .iter()
                    .map(|p| {
                        let along = if p.orientation == PairOrientation::Horizontal {
                            Along::X
                        } else {
                            Along::Y
                        };
                        (p.other, along, (p.baseline_m / b0) as f32)
                    })
                    .collect();
                let mut rectified = rectified.into_iter();
                let reference = rectified.next().unwrap_or_default();
                let cam = rect.camera();
                let geometry = RectifiedGeometry {
                    focal_px: cam.fx,
                    cx: cam.cx,
                    cy: cam.cy,
                    baseline_m: b0,
                };
                (
                    geometry.default_max_disparity(),
                    reference,
                    rectified.collect::<Vec<_>>(),
                    layout
                        .into_iter()
                        .map(|(i, a, r)| (i - 1, a, r))
                        .collect::<Vec<_>>(),
                )
            }
            None => {
                let mut it = images.into_iter();
                let reference = it.next().unwrap_or_default();
                let rest: Vec<_> = it.collect();
                let mut layout = vec![(0, Along::X, 1.0)];
                if rest.len() > 1 {
                    if !(self.third_ratio.is_finite() && self.third_ratio > 0.0) {
                        return Err(bad_argument(format!(
                            "--third-ratio {} must be positive",
                            self.third_ratio
                        )));
                    }
                    layout.push((1, Along::Y, self.third_ratio));
                }
                (63, reference, rest, layout)
            }
        };
        let max_disp = self.max_disp.unwrap_or(auto_max_disp);
        if i64::from(max_disp) < i64::from(self.min_disp) {
            return Err(bad_argument(format!(
                "--max-disp {max_disp} is below --min-disp {}",
                self.min_disp
            )));
        }
        let partners: Vec<Partner<'_>> = layout
            .iter()
            .map(|&(i, along, ratio)| Partner {
                image: &partner_images[i],
                along,
                ratio,
            })
            .collect();
        let params = DisparityParams {
            mode: match self.mode {
                ModeArg::Fast => DisparityMode::Fast,
                ModeArg::Quality => DisparityMode::Quality,
            },
            min_disparity: self.min_disp,
            num_disparities: (i64::from(max_disp) - i64::from(self.min_disp) + 1) as u32,
            ..DisparityParams::default()
        };
        let truth = match &self.gt {
            Some(path) => {
                Some(read_ground_truth(path, self.gt_scale).map_err(|e| bad_input(path, e))?)
            }
            None => None,
        };
        let mut times = Vec::new();
        let mut map = DisparityMap::invalid(0, 0);
        for _ in 0..self.repeat {
            let start = Instant::now();
            map = compute_disparity_multi(&reference, &partners, &params)
                .map_err(|e| bad_input(&self.left, e))?;
            times.push(start.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        let score = match (&truth, &self.gt) {
            (Some(t), Some(path)) => {
                Some(score(&map, t, self.gt_border).map_err(|e| bad_input(path, e))?)
            }
            _ => None,
        };
        if ext.as_deref() == Some("pfm") {
            crate::io::pfm::write_pfm(&self.out, &map)?;
        } else {
            crate::io::pfm::write_png16(&self.out, &map)?;
        }
        let report = Report {
            width: map.width,
            height: map.height,
            mode: match self.mode {
                ModeArg::Fast => "fast",
                ModeArg::Quality => "quality",
            },
            min_disparity: params.min_disparity,
            num_disparities: params.num_disparities,
            valid_fraction: map.valid_fraction(),
            disparity_ms: times[times.len() / 2],
            repeat: self.repeat,
            score,
        };
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
        } else {
            println!(
                "{}x{} {} disparities {}..{}: {:.1} % valid, {:.2} ms",
                report.width,
                report.height,
                report.mode,
                self.min_disp,
                max_disp,
                100.0 * report.valid_fraction,
                report.disparity_ms
            );
            if let Some(s) = score {
                println!(
                    "against ground truth: bad-1 {:.2} %, bad-2 {:.2} %, bad-4 {:.2} %, coverage {:.1} %, MAE {:.3} px",
                    100.0 * s.bad_1,
                    100.0 * s.bad_2,
                    100.0 * s.bad_4,
                    100.0 * s.coverage,
                    s.mae_px
                );
            }
        }
        Ok(())
    }
}
