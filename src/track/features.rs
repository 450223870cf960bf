//! Good features to track (Shi and Tomasi, "Good features to track", CVPR 1994): the smaller
//! eigenvalue of the structure tensor `G = sum_w [gx² gx gy; gx gy gy²]` over a window, kept
//! where it is a local maximum above `quality_level` times a robust best (the local maximum at
//! rank `max_features / 4`: OpenCV `goodFeaturesToTrack` takes the single best, which a few
//! bright snowflakes would set), at least `min_distance_px` apart. Spatial bucketing: the image
//! is cut into `buckets_x x buckets_y` cells, each of which may take its share of the features
//! first, so that a strongly textured coral head cannot take every feature and leave the sand
//! without.

use nalgebra::Vector2;
use rayon::prelude::*;

use super::ImageF32;

/// Detector parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureParams {
    pub max_features: usize,
    /// Relative to the score of the corner at rank `max_features / 4`.
    pub quality_level: f32,
    pub min_distance_px: f32,
    /// Half width of the structure-tensor window.
    pub block_radius: usize,
    pub buckets_x: usize,
    pub buckets_y: usize,
    /// Pixels at the border where no feature is placed.
    pub border_px: usize,
}

impl Default for FeatureParams {
    fn default() -> Self {
        Self {
            max_features: 600,
            quality_level: 0.01,
            min_distance_px: 8.0,
            block_radius: 2,
            buckets_x: 8,
            buckets_y: 6,
            border_px: 8,
        }
    }
}

/// A detected corner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    pub pixel: Vector2<f64>,
    /// Smaller eigenvalue of the structure tensor.
    pub score: f32,
}

/// Minimum-eigenvalue map of `img`.
pub fn min_eigen_map(img: &ImageF32, block_radius: usize) -> Vec<f32> {
    let (w, h) = (img.width, img.height);
    let mut gxx = vec![0.0f32; w * h];
    let mut gxy = vec![0.0f32; w * h];
    let mut gyy = vec![0.0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let gx = 0.5 * (img.at(x + 1, y) - img.at(x - 1, y));
            let gy = 0.5 * (img.at(x, y + 1) - img.at(x, y - 1));
            let i = y * w + x;
            gxx[i] = gx * gx;
            gxy[i] = gx * gy;
            gyy[i] = gy * gy;
        }
    }
    let r = block_radius;
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let (x, y) = (i % w, i / w);
            if x < r + 1 || y < r + 1 || x + r + 1 >= w || y + r + 1 >= h {
                return 0.0;
            }
            let (mut a, mut b, mut c) = (0.0f32, 0.0f32, 0.0f32);
            for yy in y - r..=y + r {
                for xx in x - r..=x + r {
                    let j = yy * w + xx;
                    a += gxx[j];
                    b += gxy[j];
                    c += gyy[j];
                }
            }
            0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt()
        })
        .collect()
}

/// Detect up to `params.max_features` corners, strongest first within each bucket's share,
/// away from the points in `avoid` (existing tracks) by `min_distance_px`.
pub fn good_features(
    img: &ImageF32,
    params: &FeatureParams,
    avoid: &[Vector2<f64>],
) -> Vec<Feature> {
    let (w, h) = (img.width, img.height);
    if w < 2 * params.border_px + 3 || h < 2 * params.border_px + 3 || params.max_features == 0 {
        return Vec::new();
    }
    let score = min_eigen_map(img, params.block_radius);
    let b = params.border_px.max(params.block_radius + 2);
    // Local maxima.
    let mut candidates: Vec<(f32, usize, usize)> = Vec::new();
    for y in b..h - b {
        for x in b..w - b {
            let s = score[y * w + x];
            if s <= 0.0 {
                continue;
            }
            let is_max =
                (y - 1..=y + 1).all(|yy| (x - 1..=x + 1).all(|xx| score[yy * w + xx] <= s));
            if is_max {
                candidates.push((s, x, y));
            }
        }
    }
    // Strongest first; ties broken by position so the order is deterministic.
    candidates.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.2.cmp(&b.2)).then(a.1.cmp(&b.1)));
    // The quality threshold is relative to a robust "strongest": the corner at rank
    // `max_features / 4`, not the single best, which in turbid water is a lamp-lit snowflake a
    // hundred times brighter than the reef's texture.
    let Some(&(best, _, _)) =
        candidates.get((params.max_features / 4).min(candidates.len().saturating_sub(1)))
    else {
        return Vec::new();
    };
    let threshold = params.quality_level * best;
    candidates.retain(|c| c.0 >= threshold);
    let cell = params.min_distance_px.max(1.0);
    let (gw, gh) = (
        (w as f32 / cell).ceil() as usize + 1,
        (h as f32 / cell).ceil() as usize + 1,
    );
    let mut grid: Vec<Vec<Vector2<f64>>> = vec![Vec::new(); gw * gh];
    let cell_of = |p: &Vector2<f64>| {
        (
            ((p.x as f32 / cell) as usize).min(gw - 1),
            ((p.y as f32 / cell) as usize).min(gh - 1),
        )
    };
    let far_enough = |grid: &Vec<Vec<Vector2<f64>>>, p: &Vector2<f64>| {
        let (cx, cy) = cell_of(p);
        let d2 = f64::from(params.min_distance_px).powi(2);
        (cy.saturating_sub(1)..=(cy + 1).min(gh - 1)).all(|gy| {
            (cx.saturating_sub(1)..=(cx + 1).min(gw - 1)).all(|gx| {
                grid[gy * gw + gx]
                    .iter()
                    .all(|q| (q - p).norm_squared() >= d2)
            })
        })
    };
    for p in avoid {
        let (cx, cy) = cell_of(p);
        grid[cy * gw + cx].push(*p);
    }
    let (bx, by) = (params.buckets_x.max(1), params.buckets_y.max(1));
    let share = params.max_features.div_ceil(bx * by);
    let bucket = |x: usize, y: usize| (x * bx / w).min(bx - 1) + (y * by / h).min(by - 1) * bx;
    let mut per_bucket = vec![0usize; bx * by];
    let mut taken = vec![false; candidates.len()];
    let mut out = Vec::new();
    // First pass: each bucket up to its share; second pass: the rest, strongest first.
    for pass in 0..2 {
        for (k, &(s, x, y)) in candidates.iter().enumerate() {
            if out.len() >= params.max_features {
                break;
            }
            if taken[k] || (pass == 0 && per_bucket[bucket(x, y)] >= share) {
                continue;
            }
            let p = Vector2::new(x as f64, y as f64);
            if !far_enough(&grid, &p) {
                continue;
            }
            taken[k] = true;
            per_bucket[bucket(x, y)] += 1;
            let (cx, cy) = cell_of(&p);
            grid[cy * gw + cx].push(p);
            out.push(Feature { pixel: p, score: s });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stereo::disparity::tests::texture;

    fn textured(w: usize, h: usize, seed: u64) -> ImageF32 {
        ImageF32 {
            width: w,
            height: h,
            data: texture(w as u32, h as u32, seed),
        }
    }

    #[test]
    fn features_cover_every_bucket_and_keep_their_distance() {
        let img = textured(320, 240, 1);
        let params = FeatureParams::default();
        let f = good_features(&img, &params, &[]);
        assert!(f.len() > 300, "{} features", f.len());
        let mut seen = vec![false; params.buckets_x * params.buckets_y];
        for a in &f {
            let bx = (a.pixel.x as usize * params.buckets_x / 320).min(params.buckets_x - 1);
            let by = (a.pixel.y as usize * params.buckets_y / 240).min(params.buckets_y - 1);
            seen[by * params.buckets_x + bx] = true;
        }
        assert!(seen.iter().all(|&s| s), "a bucket without features");
        for (i, a) in f.iter().enumerate() {
            for b in &f[i + 1..] {
                assert!((a.pixel - b.pixel).norm() >= f64::from(params.min_distance_px) - 1e-9);
            }
        }
    }

    #[test]
    fn bucketing_spreads_features_over_a_half_textured_image() {
        // Strong texture on the left, weak (but trackable) texture on the right.
        let mut img = textured(320, 240, 2);
        for y in 0..240 {
            for x in 160..320 {
                let v = &mut img.data[y * 320 + x];
                *v = 128.0 + (*v - 128.0) * 0.15;
            }
        }
        let params = FeatureParams {
            max_features: 200,
            quality_level: 0.001,
            ..FeatureParams::default()
        };
        let f = good_features(&img, &params, &[]);
        let right = f.iter().filter(|a| a.pixel.x >= 160.0).count();
        assert!(
            right * 3 > f.len(),
            "{right} of {} features on the weak half",
            f.len()
        );
    }

    #[test]
    fn a_few_bright_specks_do_not_blind_the_detector_to_faint_texture() {
        // Turbid water: the reef's texture at a twentieth of its contrast, and thirty lamp-lit
        // snowflakes (5 px discs, far brighter corners than any of the texture's).
        let (w, h) = (320, 240);
        let mut img = textured(w, h, 4);
        for v in &mut img.data {
            *v = 100.0 + 0.05 * *v;
        }
        let specks: Vec<(usize, usize)> = (0..30)
            .map(|k| (20 + (k * 97) % 280, 20 + (k * 53) % 200))
            .collect();
        for &(cx, cy) in &specks {
            for y in cy - 2..=cy + 2 {
                for x in cx - 2..=cx + 2 {
                    img.data[y * w + x] = 250.0;
                }
            }
        }
        let f = good_features(&img, &FeatureParams::default(), &[]);
        let on_texture = f
            .iter()
            .filter(|f| {
                specks
                    .iter()
                    .all(|&(x, y)| (f.pixel - Vector2::new(x as f64, y as f64)).norm() > 6.0)
            })
            .count();
        assert!(
            on_texture > 400,
            "{on_texture} of {} features on the texture",
            f.len()
        );
    }

    #[test]
    fn flat_image_has_no_features_and_existing_points_are_avoided() {
        let flat = ImageF32 {
            width: 100,
            height: 80,
            data: vec![77.0; 8000],
        };
        assert!(good_features(&flat, &FeatureParams::default(), &[]).is_empty());
        let img = textured(200, 150, 3);
        let first = good_features(&img, &FeatureParams::default(), &[]);
        let avoid: Vec<_> = first.iter().map(|f| f.pixel).collect();
        let again = good_features(&img, &FeatureParams::default(), &avoid);
        for a in &again {
            assert!(avoid.iter().all(|p| (p - a.pixel).norm() >= 8.0 - 1e-9));
        }
    }
}
