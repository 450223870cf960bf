//! Scoring a disparity map against ground truth, as the Middlebury and KITTI benchmarks do:
//! over every pixel with valid ground truth, the fraction whose estimate is missing or off by
//! more than a threshold ("bad-N"), and the mean absolute error over pixels valid in both.

use std::path::Path;

use serde::Serialize;

use super::DisparityMap;

/// Scores of one disparity map.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DisparityScore {
    /// Pixels with valid ground truth.
    pub gt_pixels: usize,
    /// Of those, the fraction with an estimate.
    pub coverage: f64,
    /// Fraction of ground-truth pixels missing or off by more than 0.5, 1, 2, 4 px.
    pub bad_0_5: f64,
    pub bad_1: f64,
    pub bad_2: f64,
    pub bad_4: f64,
    /// Mean absolute error over pixels valid in both (px).
    pub mae_px: f64,
}

/// Errors of scoring.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("estimate is {est_w}x{est_h}, ground truth {gt_w}x{gt_h}")]
    SizeMismatch {
        est_w: usize,
        est_h: usize,
        gt_w: usize,
        gt_h: usize,
    },
    #[error("ground truth has no valid pixel")]
    EmptyGroundTruth,
    #[error("cannot read ground truth: {0}")]
    Read(String),
}

/// Score `estimate` against `truth`; a border of `border_px` pixels is left out.
///
/// # Errors
/// Sizes differ, or no ground-truth pixel is valid.
pub fn score(
    estimate: &DisparityMap,
    truth: &DisparityMap,
    border_px: usize,
) -> Result<DisparityScore, EvalError> {
    if (estimate.width, estimate.height) != (truth.width, truth.height) {
        return Err(EvalError::SizeMismatch {
            est_w: estimate.width,
            est_h: estimate.height,
            gt_w: truth.width,
            gt_h: truth.height,
        });
    }
    let (mut n, mut covered, mut abs_sum) = (0usize, 0usize, 0.0f64);
    let mut bad = [0usize; 4];
    let thresholds = [0.5f32, 1.0, 2.0, 4.0];
    for y in border_px..truth.height.saturating_sub(border_px) {
        for x in border_px..truth.width.saturating_sub(border_px) {
            let Some(t) = truth.get(x, y) else { continue };
            n += 1;
            match estimate.get(x, y) {
                Some(e) => {
                    covered += 1;
                    let err = (e - t).abs();
                    abs_sum += f64::from(err);
                    for (b, th) in bad.iter_mut().zip(thresholds) {
                        if err > th {
                            *b += 1;
                        }
                    }
                }
                None => bad.iter_mut().for_each(|b| *b += 1),
            }
        }
    }
    if n == 0 {
        return Err(EvalError::EmptyGroundTruth);
    }
    let frac = |k: usize| k as f64 / n as f64;
    Ok(DisparityScore {
        gt_pixels: n,
        coverage: frac(covered),
        bad_0_5: frac(bad[0]),
        bad_1: frac(bad[1]),
        bad_2: frac(bad[2]),
        bad_4: frac(bad[3]),
        mae_px: if covered > 0 {
            abs_sum / covered as f64
        } else {
            f64::NAN
        },
    })
}

/// Read a ground-truth disparity image: a PFM, or an 8/16-bit PNG/PGM holding `scale * d` with
/// 0 meaning unknown (Middlebury: tsukuba x16, venus x8, teddy and cones x4; KITTI x256).
///
/// # Errors
/// [`EvalError::Read`] for unreadable files.
pub fn read_ground_truth(path: &Path, scale: f32) -> Result<DisparityMap, EvalError> {
    if path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("pfm"))
    {
        return crate::io::pfm::read_pfm(path).map_err(|e| EvalError::Read(e.to_string()));
    }
    let img = image::open(path)
        .map_err(|e| EvalError::Read(e.to_string()))?
        .to_luma16();
    // `to_luma16` scales 8-bit values by 257; undo it for 8-bit files.
    let eight_bit = image::ImageReader::open(path)
        .ok()
        .and_then(|r| r.with_guessed_format().ok())
        .and_then(|r| r.into_decoder().ok())
        .is_some_and(|d| image::ImageDecoder::color_type(&d).bytes_per_pixel() == 1);
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = img
        .into_raw()
        .into_iter()
        .map(|v| {
            let raw = if eight_bit {
                f32::from(v / 257)
            } else {
                f32::from(v)
            };
            if raw > 0.0 {
                raw / scale
            } else {
                f32::INFINITY
            }
        })
        .collect();
    Ok(DisparityMap {
        width: w,
        height: h,
        data,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_estimates_count_as_bad() {
        let truth = DisparityMap {
            width: 4,
            height: 1,
            data: vec![10.0, 10.0, f32::INFINITY, 10.0],
        };
        let est = DisparityMap {
            width: 4,
            height: 1,
            data: vec![10.4, 11.5, 3.0, f32::INFINITY],
        };
        let s = score(&est, &truth, 0).unwrap();
        assert_eq!(s.gt_pixels, 3);
        assert!((s.coverage - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.bad_1 - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.bad_2 - 1.0 / 3.0).abs() < 1e-12);
        assert!((s.mae_px - 0.95).abs() < 1e-6);
        assert!(score(&est, &DisparityMap::invalid(4, 1), 0).is_err());
        assert!(score(&est, &DisparityMap::invalid(3, 1), 0).is_err());
    }
}
