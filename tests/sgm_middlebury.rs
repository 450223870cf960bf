//! Census + SGM on the classic Middlebury pairs (Scharstein & Szeliski 2002, 2003), read from
//! `$REEFMAP_DATA/middlebury`. Metric: bad-2px = fraction of the pixels with known ground truth
//! (nonzero) whose estimate is invalid or off by more than 2 px. The bounds are what OpenCV's
//! `StereoSGBM` scores on these files on this project's machine, and within a tenth of a point
//! of what this matcher scored when the bounds were set.
//!
//! Run with `REEFMAP_DATA=/path/to/data cargo test --release --test sgm_middlebury -- --ignored`
//! (`--nocapture` shows the table). Compute time is a benchmark: `cargo bench --bench stereo`.

mod common;

use std::path::PathBuf;

use image::GrayImage;
use reefmap::stereo::DisparityMap;
use reefmap::stereo::sgm::{SgmParams, SgmSearch, sgm_disparity};

struct Pair {
    name: &'static str,
    left: &'static str,
    right: &'static str,
    truth: &'static str,
    /// Ground-truth gray value per pixel of disparity.
    scale: f32,
    num_disparities: u32,
    /// OpenCV StereoSGBM's bad-2px here, as a fraction.
    sgbm_bad2: f64,
    /// This matcher's bad-2px with the default (pyramid) search and the fill, as measured when
    /// the bounds were set (deterministic: integer costs and aggregation), as a fraction; the
    /// full search's in the table of `stereo::sgm`.
    measured_bad2: f64,
}

/// A regression shows as more than this many points of bad-2px above `measured_bad2` (a
/// tenth of a point: room for a compiler's floating-point choices in the sub-pixel fit, not
/// for a change of the matcher).
const REGRESSION_POINTS: f64 = 0.1;

const PAIRS: [Pair; 4] = [
    Pair {
        name: "tsukuba",
        left: "im3.png",
        right: "im4.png",
        truth: "disp3.pgm",
        scale: 16.0,
        num_disparities: 16,
        sgbm_bad2: 0.058,
        measured_bad2: 0.0462,
    },
    Pair {
        name: "venus",
        left: "im2.png",
        right: "im6.png",
        truth: "disp2.pgm",
        scale: 8.0,
        num_disparities: 32,
        sgbm_bad2: 0.093,
        measured_bad2: 0.0177,
    },
    Pair {
        name: "teddy",
        left: "im2.png",
        right: "im6.png",
        truth: "disp2.png",
        scale: 4.0,
        num_disparities: 64,
        sgbm_bad2: 0.245,
        measured_bad2: 0.0940,
    },
    Pair {
        name: "cones",
        left: "im2.png",
        right: "im6.png",
        truth: "disp2.png",
        scale: 4.0,
        num_disparities: 64,
        sgbm_bad2: 0.217,
        measured_bad2: 0.1080,
    },
];

fn pair(name: &str) -> &'static Pair {
    PAIRS
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no pair {name}"))
}

fn data_dir() -> PathBuf {
    common::data("middlebury")
}

fn gray(path: &std::path::Path) -> GrayImage {
    image::open(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .to_luma8()
}

/// Left and right gray images and the ground truth (0 = unknown) in pixels.
fn load(p: &Pair) -> (GrayImage, GrayImage, Vec<f32>) {
    let dir = data_dir().join(p.name);
    let left = gray(&dir.join(p.left));
    let right = gray(&dir.join(p.right));
    let gt = gray(&dir.join(p.truth));
    assert_eq!(
        left.dimensions(),
        gt.dimensions(),
        "{}: ground-truth size",
        p.name
    );
    let truth = gt.as_raw().iter().map(|&v| v as f32 / p.scale).collect();
    (left, right, truth)
}

/// bad-2px over the pixels with known ground truth; an invalid estimate counts as bad.
fn bad2(disp: &DisparityMap, truth: &[f32]) -> f64 {
    assert_eq!(disp.data.len(), truth.len());
    let (mut bad, mut n) = (0usize, 0usize);
    for (&d, &t) in disp.data.iter().zip(truth) {
        if t <= 0.0 {
            continue;
        }
        n += 1;
        if !d.is_finite() || (d - t).abs() > 2.0 {
            bad += 1;
        }
    }
    bad as f64 / n as f64
}

fn params(p: &Pair) -> SgmParams {
    SgmParams {
        num_disparities: p.num_disparities,
        ..SgmParams::default()
    }
}

fn check(name: &str) {
    let p = pair(name);
    let (left, right, truth) = load(p);
    let max_gt = truth.iter().copied().fold(0.0f32, f32::max);
    assert!(
        max_gt < p.num_disparities as f32,
        "{name}: ground truth reaches {max_gt}, beyond the range"
    );
    let disp = sgm_disparity(&left, &right, &params(p)).expect("census SGM");
    let b = bad2(&disp, &truth);
    eprintln!(
        "{name}: bad-2px {:.2} % (OpenCV SGBM {:.1} %)",
        100.0 * b,
        100.0 * p.sgbm_bad2
    );
    assert!(
        b < p.sgbm_bad2,
        "{name}: bad-2px {b:.4} not below SGBM's {}",
        p.sgbm_bad2
    );
    assert!(
        100.0 * (b - p.measured_bad2) < REGRESSION_POINTS,
        "{name}: bad-2px {:.2} %, {:.2} % measured when the bound was set",
        100.0 * b,
        100.0 * p.measured_bad2
    );
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn tsukuba_bad2_beats_sgbm() {
    check("tsukuba");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn venus_bad2_beats_sgbm() {
    check("venus");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn teddy_bad2_beats_sgbm() {
    check("teddy");
}

#[test]
#[ignore = "needs REEFMAP_DATA"]
fn cones_bad2_beats_sgbm() {
    check("cones");
}

/// The full table: full range and pyramid, with and without the fill (printed with
/// `--nocapture`). Both searches with the fill must beat SGBM on every pair; without the fill
/// holes count as errors, so those columns are only shown.
#[test]
#[ignore = "needs REEFMAP_DATA"]
fn middlebury_table() {
    eprintln!(
        "pair      full+fill  full  pyramid+fill  pyramid  (bad-2px %, valid % without fill)"
    );
    for p in &PAIRS {
        let (left, right, truth) = load(p);
        let mut line = format!("{:<9}", p.name);
        for search in [SgmSearch::Full, SgmSearch::Pyramid] {
            for fill in [true, false] {
                let params = SgmParams {
                    search,
                    fill_invalid: fill,
                    ..params(p)
                };
                let disp = sgm_disparity(&left, &right, &params).expect("census SGM");
                let bad = bad2(&disp, &truth);
                line += &format!(" {:6.2}", 100.0 * bad);
                if fill {
                    assert!(
                        bad < p.sgbm_bad2,
                        "{} {search:?}: bad-2 {bad:.4} not below SGBM's {}",
                        p.name,
                        p.sgbm_bad2
                    );
                } else {
                    line += &format!(" ({:.1})", 100.0 * disp.valid_fraction());
                }
            }
        }
        eprintln!("{line}");
    }
}
