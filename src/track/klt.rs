//! Pyramidal Lucas-Kanade tracking (Bouguet, "Pyramidal implementation of the Lucas Kanade
//! feature tracker", Intel 2000; OpenCV `calcOpticalFlowPyrLK`).
//!
//! Each level of the pyramid is the previous one smoothed with the 5-tap binomial kernel
//! `[1 4 6 4 1] / 16` and decimated by 2. At the coarsest level the displacement guess `g`
//! (zero, or a prediction such as the gyro's) is refined by Gauss-Newton iterations on the
//! window's brightness constancy: `G v = b`, `G = sum [Ix² IxIy; IxIy Iy²]` from the template's
//! gradients, `b = sum (T - J(x + g + v)) [Ix, Iy]`, until the step is below `epsilon_px` or
//! `max_iterations`; then `g = 2 (g + v)` seeds the next finer level. All samples are bilinear,
//! so the result is sub-pixel. A track is kept only if tracking back from its end lands within
//! `fb_threshold_px` of its start (forward-backward check, Kalal et al. 2010), its window is
//! textured (`min_eigen`, the smaller eigenvalue of `G` per window pixel), and its mean absolute
//! residual is below `max_residual`.
//!
//! With [`KltParams::compensate_brightness`] the window's brightness constancy becomes
//! `T ≈ α J + β` (Jin, Favaro and Soatto 2001): at each iteration `α` and `β` match the moved
//! window's mean and standard deviation to the template's, and the residual is
//! `T - (α J(x + g + v) + β)`. A rig's own lamp lights the reef from the camera, so a patch's
//! brightness changes as the rig moves (the spot's falloff and the distance's square move over
//! the reef); without the compensation half of a keyframe's features failed the
//! forward-backward check within half a second of a simulated dive.

use image::GrayImage;
use nalgebra::{Matrix2, Vector2};
use rayon::prelude::*;

use super::ImageF32;

/// Tracker parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KltParams {
    /// Half width of the window: `(2r+1)²` pixels.
    pub window_radius: usize,
    /// Pyramid levels above full resolution.
    pub levels: usize,
    pub max_iterations: usize,
    pub epsilon_px: f32,
    pub fb_threshold_px: f32,
    /// Smallest eigenvalue of `G` per window pixel (gray levels² per px²).
    pub min_eigen: f32,
    /// Largest mean absolute brightness residual at the end (gray levels).
    pub max_residual: f32,
    /// Fit a gain and an offset of the window's brightness at each iteration (module docs).
    pub compensate_brightness: bool,
}

impl Default for KltParams {
    fn default() -> Self {
        Self {
            window_radius: 7,
            levels: 3,
            max_iterations: 30,
            epsilon_px: 0.01,
            fb_threshold_px: 0.5,
            min_eigen: 0.5,
            max_residual: 20.0,
            compensate_brightness: true,
        }
    }
}

/// One level: the image and its central-difference gradients.
#[derive(Debug, Clone)]
struct Level {
    img: ImageF32,
    gx: ImageF32,
    gy: ImageF32,
}

/// An image pyramid with gradients, built once per frame and reused for every point.
#[derive(Debug, Clone)]
pub struct Pyramid {
    levels: Vec<Level>,
}

fn gradients(img: &ImageF32) -> (ImageF32, ImageF32) {
    let (w, h) = (img.width, img.height);
    let mut gx = vec![0.0; w * h];
    let mut gy = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (xl, xr) = (x.saturating_sub(1), (x + 1).min(w - 1));
            let (yu, yd) = (y.saturating_sub(1), (y + 1).min(h - 1));
            gx[y * w + x] = (img.at(xr, y) - img.at(xl, y)) / (xr - xl).max(1) as f32;
            gy[y * w + x] = (img.at(x, yd) - img.at(x, yu)) / (yd - yu).max(1) as f32;
        }
    }
    (
        ImageF32 {
            width: w,
            height: h,
            data: gx,
        },
        ImageF32 {
            width: w,
            height: h,
            data: gy,
        },
    )
}

fn downsample(img: &ImageF32) -> ImageF32 {
    let (w, h) = (img.width, img.height);
    let k = [1.0f32, 4.0, 6.0, 4.0, 1.0];
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            tmp[y * w + x] = (0..5)
                .map(|i| k[i] * img.at(clamp(x as isize + i as isize - 2, w), y))
                .sum::<f32>()
                / 16.0;
        }
    }
    let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
    let mut out = vec![0.0; nw * nh];
    for y in 0..nh {
        for x in 0..nw {
            out[y * nw + x] = (0..5)
                .map(|i| k[i] * tmp[clamp(2 * y as isize + i as isize - 2, h) * w + 2 * x])
                .sum::<f32>()
                / 16.0;
        }
    }
    ImageF32 {
        width: nw,
        height: nh,
        data: out,
    }
}

impl Pyramid {
    /// Build `levels` levels above the image (fewer if the image gets too small).
    pub fn new(img: &GrayImage, levels: usize) -> Self {
        let mut imgs = vec![ImageF32::from_gray(img)];
        for _ in 0..levels {
            let last = &imgs[imgs.len() - 1];
            if last.width < 16 || last.height < 16 {
                break;
            }
            let next = downsample(last);
            imgs.push(next);
        }
        let levels = imgs
            .into_iter()
            .map(|img| {
                let (gx, gy) = gradients(&img);
                Level { img, gx, gy }
            })
            .collect();
        Self { levels }
    }

    /// The full-resolution image.
    pub fn base(&self) -> &ImageF32 {
        &self.levels[0].img
    }

    /// The coarsest level's image and its scale (full-resolution pixels per pixel: `2^level`).
    pub fn top(&self) -> (&ImageF32, f64) {
        let top = self.levels.len() - 1;
        (&self.levels[top].img, f64::from(1u32 << top))
    }
}

/// A point followed from one frame into the next.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Track {
    pub id: u64,
    pub from: Vector2<f64>,
    pub to: Vector2<f64>,
    /// Mean absolute brightness residual of the window at `to` (gray levels).
    pub residual: f32,
    /// Distance between `from` and the point tracked back from `to` (px).
    pub fb_error_px: f32,
}

/// The template side of one point at one level of the previous pyramid: its window, the
/// window's gradients and the inverse of their structure tensor. It depends on the previous
/// image alone, so a keyframe's points compute it once for every frame tracked from it.
#[derive(Debug, Clone)]
struct Template {
    values: Vec<f32>,
    grad: Vec<(f32, f32)>,
    inv: Matrix2<f32>,
    /// For the brightness fit: the values' mean and sum of squares about it, and the sums
    /// `Σ T ∇T` and `Σ ∇T`.
    mean: f32,
    spread: f32,
    sum_tg: Vector2<f32>,
    sum_g: Vector2<f32>,
}

/// The templates of one point at every level of a pyramid (`None` where the window is
/// untextured or leaves the image): see [`templates`] and [`track_with`].
#[derive(Debug, Clone)]
pub struct PointTemplates {
    levels: Vec<Option<Template>>,
}

/// The templates of the point `p` in `prev`, for [`track_with`].
pub fn templates(prev: &Pyramid, p: Vector2<f64>, params: &KltParams) -> PointTemplates {
    let top = prev.levels.len().min(params.levels + 1);
    PointTemplates {
        levels: (0..top)
            .map(|level| template_at(&prev.levels[level], p, level, params))
            .collect(),
    }
}

/// Track `p` from `prev` into `next` starting from the displacement `guess`: the end point and
/// its residual, or `None` (untextured window, left the image, did not converge).
pub fn track_point(
    prev: &Pyramid,
    next: &Pyramid,
    p: Vector2<f64>,
    guess: Vector2<f64>,
    params: &KltParams,
) -> Option<(Vector2<f64>, f32)> {
    track_point_from(&templates(prev, p, params), next, p, guess, params)
}

/// [`track_point`] with the point's templates computed beforehand.
fn track_point_from(
    templates: &PointTemplates,
    next: &Pyramid,
    p: Vector2<f64>,
    guess: Vector2<f64>,
    params: &KltParams,
) -> Option<(Vector2<f64>, f32)> {
    let top = templates
        .levels
        .len()
        .min(next.levels.len())
        .min(params.levels + 1);
    if top == 0 {
        return None;
    }
    let top = top - 1;
    let r = params.window_radius as isize;
    let n = ((2 * r + 1) * (2 * r + 1)) as usize;
    let mut g = guess.cast::<f32>() / (1u32 << top) as f32;
    let mut moved = vec![0.0f32; n];
    let mut residual = 0.0;
    for level in (0..=top).rev() {
        let step = templates.levels[level]
            .as_ref()
            .and_then(|t| iterate(&next.levels[level], t, p, g, level, params, &mut moved));
        match (step, level) {
            (Some((v, res)), _) => {
                residual = res;
                g = if level > 0 { (g + v) * 2.0 } else { g + v };
            }
            // A coarse level too flat or too close to the border to refine keeps the guess
            // (as OpenCV does); only full resolution decides.
            (None, l) if l > 0 => g *= 2.0,
            (None, _) => return None,
        }
    }
    let end = Vector2::new(p.x + f64::from(g.x), p.y + f64::from(g.y));
    let last = &next.levels[0].img;
    let inside = end.x >= 0.0
        && end.y >= 0.0
        && end.x <= (last.width - 1) as f64
        && end.y <= (last.height - 1) as f64;
    inside.then_some((end, residual))
}

/// The `(2r+1)²` window of `img` centred at `(cx, cy)`, bilinear with the weights every sample
/// of the window shares; false when any sample falls outside the image.
fn window(img: &ImageF32, cx: f32, cy: f32, r: isize, out: &mut [f32]) -> bool {
    if !(cx.is_finite() && cy.is_finite()) {
        return false;
    }
    let (fx0, fy0) = ((cx - r as f32).floor(), (cy - r as f32).floor());
    let (x0, y0) = (fx0 as isize, fy0 as isize);
    let side = 2 * r + 1;
    if x0 < 0 || y0 < 0 || x0 + side >= img.width as isize || y0 + side >= img.height as isize {
        return false;
    }
    let (ax, ay) = (cx - r as f32 - fx0, cy - r as f32 - fy0);
    let (w00, w10, w01, w11) = (
        (1.0 - ax) * (1.0 - ay),
        ax * (1.0 - ay),
        (1.0 - ax) * ay,
        ax * ay,
    );
    let w = img.width;
    let (x0, y0, side) = (x0 as usize, y0 as usize, side as usize);
    for j in 0..side {
        let top = &img.data[(y0 + j) * w + x0..(y0 + j) * w + x0 + side + 1];
        let bot = &img.data[(y0 + j + 1) * w + x0..(y0 + j + 1) * w + x0 + side + 1];
        let dst = &mut out[j * side..(j + 1) * side];
        for i in 0..side {
            dst[i] = w00 * top[i] + w10 * top[i + 1] + w01 * bot[i] + w11 * bot[i + 1];
        }
    }
    true
}

/// The template of `p` at one level of the previous pyramid (`p` in full-resolution pixels).
fn template_at(a: &Level, p: Vector2<f64>, level: usize, params: &KltParams) -> Option<Template> {
    let r = params.window_radius as isize;
    let n = ((2 * r + 1) * (2 * r + 1)) as usize;
    let scale = (1u32 << level) as f32;
    let pl = Vector2::new(p.x as f32 / scale, p.y as f32 / scale);
    let mut values = vec![0.0f32; n];
    let mut gx = vec![0.0f32; n];
    let mut gy = vec![0.0f32; n];
    if !window(&a.img, pl.x, pl.y, r, &mut values)
        || !window(&a.gx, pl.x, pl.y, r, &mut gx)
        || !window(&a.gy, pl.x, pl.y, r, &mut gy)
    {
        return None;
    }
    let mut grad = vec![(0.0f32, 0.0f32); n];
    let mut gm = Matrix2::<f32>::zeros();
    for k in 0..n {
        let (ix, iy) = (gx[k], gy[k]);
        grad[k] = (ix, iy);
        gm[(0, 0)] += ix * ix;
        gm[(0, 1)] += ix * iy;
        gm[(1, 1)] += iy * iy;
    }
    gm[(1, 0)] = gm[(0, 1)];
    let (gxx, gxy, gyy) = (gm[(0, 0)], gm[(0, 1)], gm[(1, 1)]);
    let min_eig = 0.5 * (gxx + gyy) - (0.25 * (gxx - gyy).powi(2) + gxy * gxy).sqrt();
    if min_eig / (n as f32) < params.min_eigen {
        return None;
    }
    let inv = gm.try_inverse()?;
    let mean = values.iter().sum::<f32>() / n as f32;
    let spread = values.iter().map(|v| (v - mean) * (v - mean)).sum();
    let (mut sum_tg, mut sum_g) = (Vector2::zeros(), Vector2::zeros());
    for (&v, &(ix, iy)) in values.iter().zip(&grad) {
        sum_tg += Vector2::new(v * ix, v * iy);
        sum_g += Vector2::new(ix, iy);
    }
    Some(Template {
        values,
        grad,
        inv,
        mean,
        spread,
        sum_tg,
        sum_g,
    })
}

/// One pass over the moved window for the brightness fit: the gain and offset `(α, β)` that
/// give `α J + β` the template's mean and spread (`(1, mean difference)` for a flat window), and
/// the Gauss-Newton right-hand side `Σ (T - α J - β) ∇T`, from the template's precomputed sums
/// (the window is summed about the template's mean, which keeps the single-precision spread
/// exact enough).
fn brightness_step(t: &Template, moved: &[f32]) -> (f32, f32, Vector2<f32>) {
    let n = moved.len().max(1) as f32;
    let (mut s1, mut s2, mut sgx, mut sgy) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for (&m, &(ix, iy)) in moved.iter().zip(&t.grad) {
        let d = m - t.mean;
        s1 += d;
        s2 += d * d;
        sgx += d * ix;
        sgy += d * iy;
    }
    let spread = s2 - s1 * s1 / n;
    let gain = if spread > 1e-6 {
        (t.spread / spread).sqrt()
    } else {
        1.0
    };
    let offset = t.mean - gain * (t.mean + s1 / n);
    // Σ J ∇T = Σ d ∇T + mean Σ ∇T.
    let sum_jg = Vector2::new(sgx, sgy) + t.sum_g * t.mean;
    (gain, offset, t.sum_tg - sum_jg * gain - t.sum_g * offset)
}

/// Gauss-Newton refinement of the displacement at one level: the step `v` added to the guess
/// `g` (both in this level's pixels) and the final mean absolute residual.
fn iterate(
    b: &Level,
    t: &Template,
    p: Vector2<f64>,
    g: Vector2<f32>,
    level: usize,
    params: &KltParams,
    moved: &mut [f32],
) -> Option<(Vector2<f32>, f32)> {
    let r = params.window_radius as isize;
    let n = t.values.len();
    let scale = (1u32 << level) as f32;
    let pl = Vector2::new(p.x as f32 / scale, p.y as f32 / scale);
    let mut v = Vector2::<f32>::zeros();
    let mut residual = f32::INFINITY;
    let mut fit = None;
    for _ in 0..params.max_iterations {
        if !window(&b.img, pl.x + g.x + v.x, pl.y + g.y + v.y, r, moved) {
            return None;
        }
        let bvec = if params.compensate_brightness {
            // The residual is summed once, after the last iteration.
            let (gain, offset, bvec) = brightness_step(t, moved);
            fit = Some((gain, offset));
            bvec
        } else {
            let mut bvec = Vector2::<f32>::zeros();
            let mut abs_sum = 0.0;
            for ((&tv, &mv), &(ix, iy)) in t.values.iter().zip(moved.iter()).zip(&t.grad) {
                let e = tv - mv;
                abs_sum += e.abs();
                bvec.x += e * ix;
                bvec.y += e * iy;
            }
            residual = abs_sum / n as f32;
            bvec
        };
        let step = t.inv * bvec;
        v += step;
        if !(v.x.is_finite() && v.y.is_finite()) {
            return None;
        }
        if step.norm() < params.epsilon_px {
            break;
        }
    }
    // The residual of the last window sampled, as the plain loop measures it.
    if let Some((gain, offset)) = fit {
        let abs_sum: f32 = t
            .values
            .iter()
            .zip(moved.iter())
            .map(|(&tv, &mv)| (tv - (gain * mv + offset)).abs())
            .sum();
        residual = abs_sum / n as f32;
    }
    Some((v, residual))
}

/// Track every `(id, point)` from `prev` into `next`, with optional per-point displacement
/// guesses, keeping those that pass the forward-backward, texture and residual checks. Points
/// are independent, so the rayon-parallel result equals the serial one.
pub fn track(
    prev: &Pyramid,
    next: &Pyramid,
    points: &[(u64, Vector2<f64>)],
    guesses: Option<&[Vector2<f64>]>,
    params: &KltParams,
) -> Vec<Track> {
    let templates: Vec<PointTemplates> = points
        .par_iter()
        .map(|&(_, p)| templates(prev, p, params))
        .collect();
    let refs: Vec<&PointTemplates> = templates.iter().collect();
    track_with(prev, &refs, next, points, guesses, params)
}

/// [`track`] with each point's templates in `prev` computed beforehand ([`templates`]; a
/// keyframe's serve every frame tracked from it): the same tracks.
pub fn track_with(
    prev: &Pyramid,
    templates: &[&PointTemplates],
    next: &Pyramid,
    points: &[(u64, Vector2<f64>)],
    guesses: Option<&[Vector2<f64>]>,
    params: &KltParams,
) -> Vec<Track> {
    points
        .par_iter()
        .zip(templates)
        .enumerate()
        .filter_map(|(i, (&(id, p), t))| {
            let guess = guesses
                .and_then(|g| g.get(i).copied())
                .unwrap_or_else(Vector2::zeros);
            let (to, residual) = track_point_from(t, next, p, guess, params)?;
            if residual > params.max_residual {
                return None;
            }
            let (back, _) = track_point(next, prev, to, p - to, params)?;
            let fb = (back - p).norm() as f32;
            (fb <= params.fb_threshold_px).then_some(Track {
                id,
                from: p,
                to,
                residual,
                fb_error_px: fb,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::features::{FeatureParams, good_features};

    /// A texture and the same texture moved by `(dx, dy)` (bilinear resampling).
    /// A multi-scale texture (fBm from 60 px down to 2 px) and the same texture moved by
    /// `(dx, dy)`: content at `p` in the first image is at `p + (dx, dy)` in the second.
    fn shifted_pair(w: u32, h: u32, dx: f32, dy: f32, seed: u64) -> (GrayImage, GrayImage) {
        let at = |x: f32, y: f32| {
            let v = crate::sim::noise::fbm(seed, f64::from(x), f64::from(y), 60.0, 6, 0.75);
            (128.0 + 160.0 * v).round().clamp(0.0, 255.0) as u8
        };
        let a = GrayImage::from_fn(w, h, |x, y| image::Luma([at(x as f32, y as f32)]));
        let b = GrayImage::from_fn(w, h, |x, y| image::Luma([at(x as f32 - dx, y as f32 - dy)]));
        (a, b)
    }

    fn median_error(dx: f32, dy: f32, guess: Option<Vector2<f64>>) -> (f64, usize, usize) {
        let (a, b) = shifted_pair(320, 240, dx, dy, 5);
        let (pa, pb) = (Pyramid::new(&a, 3), Pyramid::new(&b, 3));
        let feats = good_features(
            pa.base(),
            &FeatureParams {
                border_px: 24,
                ..FeatureParams::default()
            },
            &[],
        );
        let points: Vec<(u64, Vector2<f64>)> = feats
            .iter()
            .enumerate()
            .map(|(i, f)| (i as u64, f.pixel))
            .collect();
        let guesses = guess.map(|g| vec![g; points.len()]);
        let tracks = track(&pa, &pb, &points, guesses.as_deref(), &KltParams::default());
        let mut errs: Vec<f64> = tracks
            .iter()
            .map(|t| ((t.to - t.from) - Vector2::new(f64::from(dx), f64::from(dy))).norm())
            .collect();
        errs.sort_by(f64::total_cmp);
        (errs[errs.len() / 2], tracks.len(), points.len())
    }

    #[test]
    fn templates_computed_once_serve_every_next_frame() {
        // One previous frame, two next frames (moved by different amounts): the templates of
        // the previous frame's points, computed once, give the tracks `track` gives for each.
        let (a, b1) = shifted_pair(320, 240, 2.3, -1.2, 5);
        let (_, b2) = shifted_pair(320, 240, -4.6, 3.1, 5);
        let prev = Pyramid::new(&a, 3);
        let params = KltParams::default();
        let feats = good_features(prev.base(), &FeatureParams::default(), &[]);
        let points: Vec<(u64, Vector2<f64>)> = feats
            .iter()
            .enumerate()
            .map(|(i, f)| (i as u64, f.pixel))
            .collect();
        let cached: Vec<PointTemplates> = points
            .iter()
            .map(|&(_, p)| templates(&prev, p, &params))
            .collect();
        let refs: Vec<&PointTemplates> = cached.iter().collect();
        for b in [&b1, &b2] {
            let next = Pyramid::new(b, 3);
            let fresh = track(&prev, &next, &points, None, &params);
            assert!(fresh.len() > 100, "{} tracks", fresh.len());
            assert_eq!(
                track_with(&prev, &refs, &next, &points, None, &params),
                fresh
            );
        }
    }

    #[test]
    fn brightness_compensation_tracks_through_a_lamps_falloff() {
        // The next frame moved and lit differently: a gain falling from 1.3 to 0.7 across the
        // image and an offset, as a rig's lamp does when it moves over the reef.
        let (a, mut b) = shifted_pair(320, 240, 2.6, -1.4, 8);
        for (x, _, p) in b.enumerate_pixels_mut() {
            let gain = 1.3 - 0.6 * x as f32 / 320.0;
            p.0[0] = (f32::from(p.0[0]) * gain - 12.0).round().clamp(0.0, 255.0) as u8;
        }
        let (pa, pb) = (Pyramid::new(&a, 3), Pyramid::new(&b, 3));
        let feats = good_features(pa.base(), &FeatureParams::default(), &[]);
        let points: Vec<(u64, Vector2<f64>)> = feats
            .iter()
            .enumerate()
            .map(|(i, f)| (i as u64, f.pixel))
            .collect();
        let outcome = |compensate_brightness: bool| {
            let params = KltParams {
                compensate_brightness,
                ..KltParams::default()
            };
            let tracks = track(&pa, &pb, &points, None, &params);
            let mut errs: Vec<f64> = tracks
                .iter()
                .map(|t| ((t.to - t.from) - Vector2::new(2.6, -1.4)).norm())
                .collect();
            errs.sort_by(f64::total_cmp);
            (tracks.len(), errs.get(errs.len() / 2).copied())
        };
        let (kept, err) = outcome(true);
        let (kept_plain, _) = outcome(false);
        assert!(kept * 10 > points.len() * 9, "{kept} of {}", points.len());
        assert!(err.is_some_and(|e| e < 0.05), "median error {err:?} px");
        assert!(kept_plain < kept, "{kept_plain} vs {kept}");
        // Without a change of brightness the fit is the identity: the same tracks as the plain
        // tracker, to rounding.
        let (a, b) = shifted_pair(320, 240, 2.6, -1.4, 8);
        let (pa, pb) = (Pyramid::new(&a, 3), Pyramid::new(&b, 3));
        let with = track(&pa, &pb, &points, None, &KltParams::default());
        let plain = track(
            &pa,
            &pb,
            &points,
            None,
            &KltParams {
                compensate_brightness: false,
                ..KltParams::default()
            },
        );
        let common = with
            .iter()
            .filter_map(|t| plain.iter().find(|u| u.id == t.id).map(|u| (t, u)))
            .collect::<Vec<_>>();
        assert!(common.len() * 10 > with.len() * 9);
        let mut d: Vec<f64> = common.iter().map(|(t, u)| (t.to - u.to).norm()).collect();
        d.sort_by(f64::total_cmp);
        assert!(
            d[d.len() / 2] < 0.02,
            "median difference {} px",
            d[d.len() / 2]
        );
    }

    #[test]
    fn recovers_a_subpixel_shift() {
        let (err, kept, total) = median_error(2.37, -1.61, None);
        assert!(err < 0.05, "median error {err} px");
        assert!(kept * 10 > total * 9, "{kept} of {total} kept");
    }

    #[test]
    fn pyramid_recovers_a_large_shift_and_a_guess_helps() {
        let (err, kept, total) = median_error(14.3, 9.8, None);
        assert!(err < 0.05, "median error {err} px");
        assert!(kept * 10 > total * 8, "{kept} of {total} kept");
        let (err, kept_guess, _) = median_error(31.2, -22.6, Some(Vector2::new(30.0, -22.0)));
        assert!(err < 0.05, "median error with a guess {err} px");
        assert!(kept_guess * 10 > total * 8);
    }

    #[test]
    fn forward_backward_check_rejects_an_occluded_point() {
        let (a, mut b) = shifted_pair(200, 160, 1.5, 0.5, 6);
        // Something (a fish) covers the neighbourhood of (100, 80) in the next frame.
        for y in 70..92 {
            for x in 90..112 {
                b.put_pixel(
                    x,
                    y,
                    image::Luma([if (x / 3 + y / 5) % 2 == 0 { 20 } else { 230 }]),
                );
            }
        }
        let (pa, pb) = (Pyramid::new(&a, 2), Pyramid::new(&b, 2));
        let points = vec![
            (0, Vector2::new(100.0, 80.0)),
            (1, Vector2::new(40.0, 40.0)),
        ];
        let tracks = track(&pa, &pb, &points, None, &KltParams::default());
        assert!(
            tracks.iter().all(|t| t.id != 0),
            "the occluded point survived: {tracks:?}"
        );
        assert!(tracks.iter().any(|t| t.id == 1), "the free point was lost");
    }

    #[test]
    fn parallel_equals_serial_and_flat_windows_fail() {
        let (a, b) = shifted_pair(200, 160, 3.2, 1.1, 7);
        let (pa, pb) = (Pyramid::new(&a, 3), Pyramid::new(&b, 3));
        let points: Vec<(u64, Vector2<f64>)> = (0..60)
            .map(|i| {
                (
                    i,
                    Vector2::new(30.0 + 2.3 * i as f64, 40.0 + 1.1 * i as f64),
                )
            })
            .collect();
        let par = track(&pa, &pb, &points, None, &KltParams::default());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let ser = pool.install(|| track(&pa, &pb, &points, None, &KltParams::default()));
        assert_eq!(par, ser);
        let flat = Pyramid::new(&GrayImage::from_pixel(100, 100, image::Luma([90])), 2);
        assert!(
            track_point(
                &flat,
                &flat,
                Vector2::new(50.0, 50.0),
                Vector2::zeros(),
                &KltParams::default()
            )
            .is_none()
        );
    }
}
