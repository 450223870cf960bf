//! Coarse registration of two views of the seabed: the image shift that best lines up a
//! reference image (warped first, e.g. by the rotation between the views) with the current one,
//! by normalised cross-correlation over their overlap.
//!
//! It places KLT's guesses where there is no pose to predict them from: a frame found again
//! after a long loss, against a keyframe seen seconds earlier. A downward camera over a reef
//! sees, once the rotation is taken out, mostly a shift (the parallax of the reef's relief and
//! a change of height are left to KLT and the PnP that follow).
//!
//! - Both images are contrast-normalised first (each pixel less its local mean, over its local
//!   standard deviation but no less than the image's median one), so that light that moves
//!   with the camera (the rig's lamp, the vignetting) does not pull the shift towards zero, and
//!   the noise of flat sand is not raised to the contrast of the rocks.
//! - The search is coarse to fine: every shift on a half-resolution copy, then the best one
//!   refined to the pixel and, by a parabola through the neighbours' scores, below it.
//!   [`register_exhaustive`] searches every shift at full resolution: the reference the test
//!   holds the fast search to.

use super::ImageF32;

/// Registration parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegisterParams {
    /// The largest shift looked for, as a fraction of the image's width and height.
    pub max_shift: f64,
    /// The overlap a shift must leave, as a fraction of the image.
    pub min_overlap: f64,
    /// Radius of the local mean and deviation of the contrast normalisation (pixels).
    pub contrast_radius: usize,
    /// Correlations below this are no registration.
    pub min_score: f64,
}

impl Default for RegisterParams {
    fn default() -> Self {
        Self {
            max_shift: 0.6,
            min_overlap: 0.3,
            contrast_radius: 3,
            min_score: 0.2,
        }
    }
}

/// The shift found: `current(x) ≈ warped_reference(x - (dx, dy))`, in the images' pixels, and
/// its correlation (-1 to 1).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shift {
    pub dx: f64,
    pub dy: f64,
    pub score: f64,
}

/// A contrast-normalised image: values where defined, `None` outside the warped reference.
#[derive(Debug, Clone)]
struct Normalised {
    width: usize,
    height: usize,
    data: Vec<Option<f32>>,
}

impl Normalised {
    /// `values` less their local mean over their local deviation (a box of `radius`, over the
    /// defined pixels), the deviation no less than its median over the image.
    fn new(width: usize, height: usize, values: &[Option<f32>], radius: usize) -> Self {
        let integral = |f: &dyn Fn(Option<f32>) -> f64| {
            let mut s = vec![0.0f64; (width + 1) * (height + 1)];
            for y in 0..height {
                let mut row = 0.0;
                for x in 0..width {
                    row += f(values[y * width + x]);
                    s[(y + 1) * (width + 1) + x + 1] = s[y * (width + 1) + x + 1] + row;
                }
            }
            s
        };
        let sum = integral(&|v| v.map_or(0.0, f64::from));
        let sum2 = integral(&|v| v.map_or(0.0, |v| f64::from(v) * f64::from(v)));
        let count = integral(&|v| if v.is_some() { 1.0 } else { 0.0 });
        let boxed = |s: &[f64], x0: usize, y0: usize, x1: usize, y1: usize| {
            let w = width + 1;
            s[y1 * w + x1] - s[y0 * w + x1] - s[y1 * w + x0] + s[y0 * w + x0]
        };
        // Each defined pixel less its local mean, and its local deviation.
        let mut centred = vec![None; width * height];
        let mut deviations = Vec::new();
        for y in 0..height {
            let (y0, y1) = (y.saturating_sub(radius), (y + radius + 1).min(height));
            for x in 0..width {
                let Some(v) = values[y * width + x] else {
                    continue;
                };
                let (x0, x1) = (x.saturating_sub(radius), (x + radius + 1).min(width));
                let n = boxed(&count, x0, y0, x1, y1);
                let mean = boxed(&sum, x0, y0, x1, y1) / n;
                let deviation = (boxed(&sum2, x0, y0, x1, y1) / n - mean * mean)
                    .max(0.0)
                    .sqrt();
                centred[y * width + x] = Some((f64::from(v) - mean, deviation));
                deviations.push(deviation);
            }
        }
        // Over the local deviation, but no less than the median one (and 1 level): flat water
        // and sand are not raised to the contrast of the rocks.
        deviations.sort_by(f64::total_cmp);
        let floor = deviations
            .get(deviations.len() / 2)
            .copied()
            .unwrap_or(0.0)
            .max(1.0);
        let data = centred
            .iter()
            .map(|c| c.map(|(d, s)| (d / s.max(floor)) as f32))
            .collect();
        Self {
            width,
            height,
            data,
        }
    }

    /// Half resolution: the mean of each 2x2 block's defined pixels.
    fn halved(&self) -> Self {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut data = vec![None; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0;
                let mut n = 0;
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    if let Some(v) = self.data[(2 * y + dy) * self.width + 2 * x + dx] {
                        s += v;
                        n += 1;
                    }
                }
                data[y * w + x] = (n > 0).then(|| s / n as f32);
            }
        }
        Self {
            width: w,
            height: h,
            data,
        }
    }
}

/// A rectangle of the current image: `[x0, x1) x [y0, y1)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Region {
    x0: isize,
    y0: isize,
    x1: isize,
    y1: isize,
}

impl Region {
    fn whole(image: &Normalised) -> Self {
        Self {
            x0: 0,
            y0: 0,
            x1: image.width as isize,
            y1: image.height as isize,
        }
    }

    fn area(&self) -> usize {
        ((self.x1 - self.x0) * (self.y1 - self.y0)).max(0) as usize
    }
}

/// The correlation of `current(x)` with `reference(x - (dx, dy))` over their overlap inside
/// `region`, `None` when the overlap is below `min_pixels`.
fn correlation(
    reference: &Normalised,
    current: &Normalised,
    region: Region,
    (dx, dy): (isize, isize),
    min_pixels: usize,
) -> Option<f64> {
    let (w, h) = (current.width as isize, current.height as isize);
    let (x0, x1) = (dx.max(region.x0), (w + dx).min(region.x1));
    let (y0, y1) = (dy.max(region.y0), (h + dy).min(region.y1));
    if x1 <= x0 || y1 <= y0 {
        return None;
    }
    let (mut ab, mut aa, mut bb) = (0.0f64, 0.0f64, 0.0f64);
    let mut n = 0usize;
    for y in y0..y1 {
        let c = &current.data[(y * w) as usize..((y + 1) * w) as usize];
        let r = &reference.data[((y - dy) * w) as usize..((y - dy + 1) * w) as usize];
        for x in x0..x1 {
            if let (Some(a), Some(b)) = (c[x as usize], r[(x - dx) as usize]) {
                ab += f64::from(a * b);
                aa += f64::from(a * a);
                bb += f64::from(b * b);
                n += 1;
            }
        }
    }
    (n >= min_pixels && aa > 0.0 && bb > 0.0).then(|| ab / (aa * bb).sqrt())
}

/// The best integer shift within `dx_range` x `dy_range` (over `region`).
fn best_shift(
    reference: &Normalised,
    current: &Normalised,
    region: Region,
    dx_range: std::ops::RangeInclusive<isize>,
    dy_range: std::ops::RangeInclusive<isize>,
    min_pixels: usize,
) -> Option<(isize, isize, f64)> {
    let mut best: Option<(isize, isize, f64)> = None;
    for dy in dy_range {
        for dx in dx_range.clone() {
            if let Some(s) = correlation(reference, current, region, (dx, dy), min_pixels)
                && best.is_none_or(|b| s > b.2)
            {
                best = Some((dx, dy, s));
            }
        }
    }
    best
}

/// The reference warped onto the current image's grid (`warp` maps a current pixel to the
/// reference's), and both contrast-normalised; the size check.
fn prepare(
    reference: &ImageF32,
    current: &ImageF32,
    warp: &dyn Fn(f64, f64) -> Option<(f64, f64)>,
    params: &RegisterParams,
) -> (Normalised, Normalised) {
    let (w, h) = (current.width, current.height);
    let warped: Vec<Option<f32>> = (0..w * h)
        .map(|i| {
            let (x, y) = warp((i % w) as f64, (i / w) as f64)?;
            reference.sample(x as f32, y as f32)
        })
        .collect();
    let plain: Vec<Option<f32>> = current.data.iter().map(|&v| Some(v)).collect();
    (
        Normalised::new(w, h, &warped, params.contrast_radius),
        Normalised::new(w, h, &plain, params.contrast_radius),
    )
}

/// The largest shift and the overlap in pixels for an image of `w` x `h`.
fn limits(w: usize, h: usize, params: &RegisterParams) -> (isize, isize, usize) {
    (
        (params.max_shift * w as f64).round() as isize,
        (params.max_shift * h as f64).round() as isize,
        (params.min_overlap * (w * h) as f64).ceil() as usize,
    )
}

/// Register `current` against `reference` warped by `warp` (a current pixel to the reference
/// pixel it sees; `None` where it sees none): the shift, or `None` when no shift leaves the
/// overlap or reaches [`RegisterParams::min_score`]. Coarse to fine (module docs).
pub fn register(
    reference: &ImageF32,
    current: &ImageF32,
    warp: &dyn Fn(f64, f64) -> Option<(f64, f64)>,
    params: &RegisterParams,
) -> Option<Shift> {
    let (r, c) = prepare(reference, current, warp, params);
    global_shift(&r, &c, params)
}

/// [`register`] on the normalised images.
fn global_shift(r: &Normalised, c: &Normalised, params: &RegisterParams) -> Option<Shift> {
    let (rh, ch) = (r.halved(), c.halved());
    let (mx, my, min_pixels) = limits(ch.width, ch.height, params);
    let (cx, cy, _) = best_shift(&rh, &ch, Region::whole(&ch), -mx..=mx, -my..=my, min_pixels)?;
    let (mx, my, min_pixels) = limits(c.width, c.height, params);
    let (fx, fy) = (2 * cx, 2 * cy);
    let region = Region::whole(c);
    let (dx, dy, score) = best_shift(
        r,
        c,
        region,
        (fx - 2).max(-mx)..=(fx + 2).min(mx),
        (fy - 2).max(-my)..=(fy + 2).min(my),
        min_pixels,
    )?;
    finish(r, c, region, (dx, dy, score), min_pixels, params)
}

/// [`register`]'s reference: every shift at full resolution.
pub fn register_exhaustive(
    reference: &ImageF32,
    current: &ImageF32,
    warp: &dyn Fn(f64, f64) -> Option<(f64, f64)>,
    params: &RegisterParams,
) -> Option<Shift> {
    let (r, c) = prepare(reference, current, warp, params);
    let (mx, my, min_pixels) = limits(c.width, c.height, params);
    let region = Region::whole(&c);
    let best = best_shift(&r, &c, region, -mx..=mx, -my..=my, min_pixels)?;
    finish(&r, &c, region, best, min_pixels, params)
}

/// The shift of each tile of the current image: the parts of a reef nearer the camera move
/// further than the sand below them, and one shift cannot place both.
#[derive(Debug, Clone, PartialEq)]
pub struct TileShifts {
    /// The whole image's shift.
    pub global: Shift,
    cols: usize,
    rows: usize,
    width: usize,
    height: usize,
    /// Row-major; `None` where the tile's own search found nothing above the score.
    tiles: Vec<Option<Shift>>,
}

impl TileShifts {
    /// The shift at the current image's pixel `(x, y)`: its tile's, else the global one.
    pub fn at(&self, x: f64, y: f64) -> Shift {
        let col = ((x * self.cols as f64 / self.width as f64).floor().max(0.0) as usize)
            .min(self.cols - 1);
        let row = ((y * self.rows as f64 / self.height as f64).floor().max(0.0) as usize)
            .min(self.rows - 1);
        self.tiles[row * self.cols + col].unwrap_or(self.global)
    }
}

/// [`register`], then each of `cols` x `rows` tiles of the current image searched on its own
/// pixels within `radius` of the global shift.
pub fn register_tiles(
    reference: &ImageF32,
    current: &ImageF32,
    warp: &dyn Fn(f64, f64) -> Option<(f64, f64)>,
    params: &RegisterParams,
    (cols, rows): (usize, usize),
    radius: isize,
) -> Option<TileShifts> {
    let (r, c) = prepare(reference, current, warp, params);
    let global = global_shift(&r, &c, params)?;
    let (cols, rows) = (cols.max(1), rows.max(1));
    let (gx, gy) = (global.dx.round() as isize, global.dy.round() as isize);
    let mut tiles = Vec::with_capacity(cols * rows);
    for row in 0..rows {
        for col in 0..cols {
            let region = Region {
                x0: (col * c.width / cols) as isize,
                y0: (row * c.height / rows) as isize,
                x1: ((col + 1) * c.width / cols) as isize,
                y1: ((row + 1) * c.height / rows) as isize,
            };
            let min_pixels = (params.min_overlap * region.area() as f64).ceil() as usize;
            tiles.push(
                best_shift(
                    &r,
                    &c,
                    region,
                    gx - radius..=gx + radius,
                    gy - radius..=gy + radius,
                    min_pixels,
                )
                .and_then(|best| finish(&r, &c, region, best, min_pixels, params)),
            );
        }
    }
    Some(TileShifts {
        global,
        cols,
        rows,
        width: c.width,
        height: c.height,
        tiles,
    })
}

/// The integer shift refined below the pixel by a parabola through each axis' neighbours, and
/// the score check.
fn finish(
    r: &Normalised,
    c: &Normalised,
    region: Region,
    (dx, dy, score): (isize, isize, f64),
    min_pixels: usize,
    params: &RegisterParams,
) -> Option<Shift> {
    if score < params.min_score {
        return None;
    }
    let offset = |minus: Option<f64>, plus: Option<f64>| match (minus, plus) {
        (Some(m), Some(p)) => {
            let curvature = m + p - 2.0 * score;
            if curvature < 0.0 {
                (0.5 * (m - p) / curvature).clamp(-0.5, 0.5)
            } else {
                0.0
            }
        }
        _ => 0.0,
    };
    let at = |x: isize, y: isize| correlation(r, c, region, (x, y), min_pixels);
    Some(Shift {
        dx: dx as f64 + offset(at(dx - 1, dy), at(dx + 1, dy)),
        dy: dy as f64 + offset(at(dx, dy - 1), at(dx, dy + 1)),
        score,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    /// A smooth random texture of `w` x `h` (blurred noise, levels 0-255).
    fn texture(w: usize, h: usize, seed: u64) -> ImageF32 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise: Vec<f32> = (0..w * h).map(|_| rng.random_range(0.0..255.0)).collect();
        let mut data = vec![0.0; w * h];
        let r = 2isize;
        for y in 0..h as isize {
            for x in 0..w as isize {
                let (mut s, mut n) = (0.0, 0.0);
                for j in -r..=r {
                    for i in -r..=r {
                        let (u, v) = (x + i, y + j);
                        if u >= 0 && v >= 0 && u < w as isize && v < h as isize {
                            s += noise[(v as usize) * w + u as usize];
                            n += 1.0;
                        }
                    }
                }
                data[(y as usize) * w + x as usize] = s / n;
            }
        }
        ImageF32 {
            width: w,
            height: h,
            data,
        }
    }

    /// The `w` x `h` window of `t` at `(x0, y0)`, lit by a lamp fixed to the camera (bright in
    /// the middle, a third as bright in the corners).
    fn view(t: &ImageF32, x0: usize, y0: usize, w: usize, h: usize) -> ImageF32 {
        let mut data = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (
                    (x as f32 - w as f32 / 2.0) / w as f32,
                    (y as f32 - h as f32 / 2.0) / h as f32,
                );
                let lamp = 1.0 - 1.3 * (u * u + v * v);
                data.push(t.at(x0 + x, y0 + y) * lamp);
            }
        }
        ImageF32 {
            width: w,
            height: h,
            data,
        }
    }

    /// An 80 x 60 image of `level(x, y)`.
    fn image_80x60(level: impl Fn(usize, usize) -> f32) -> ImageF32 {
        ImageF32 {
            width: 80,
            height: 60,
            data: (0..80 * 60).map(|i| level(i % 80, i / 80)).collect(),
        }
    }

    fn identity(x: f64, y: f64) -> Option<(f64, f64)> {
        Some((x, y))
    }

    #[test]
    fn a_shifted_view_under_a_moving_lamp_is_found_as_the_full_search_finds_it() {
        let t = texture(240, 180, 3);
        let reference = view(&t, 60, 50, 80, 60);
        let params = RegisterParams::default();
        for (x0, y0) in [(60, 50), (90, 40), (35, 75), (100, 70), (30, 30)] {
            let current = view(&t, x0, y0, 80, 60);
            let fast = register(&reference, &current, &identity, &params).expect("registered");
            let slow =
                register_exhaustive(&reference, &current, &identity, &params).expect("registered");
            // current(x) = t(x + o_c) = reference(x + o_c - o_r): the shift is o_r - o_c.
            let (ex, ey) = (60.0 - x0 as f64, 50.0 - y0 as f64);
            assert!(
                (fast.dx - ex).abs() < 0.5 && (fast.dy - ey).abs() < 0.5,
                "({x0}, {y0}): {fast:?}"
            );
            assert_eq!((fast.dx, fast.dy), (slow.dx, slow.dy), "({x0}, {y0})");
            assert!(fast.score > 0.8, "{fast:?}");
        }
    }

    #[test]
    fn the_warp_is_taken_out_before_the_shift() {
        // The current view is the reference turned by 180 degrees and shifted by (7, -4).
        let t = texture(200, 160, 5);
        let reference = view(&t, 60, 50, 80, 60);
        let current = image_80x60(|x, y| t.at(60 + 79 - x + 7, 50 + 59 - y - 4));
        let turned = |x: f64, y: f64| Some((79.0 - x, 59.0 - y));
        let params = RegisterParams::default();
        let s = register(&reference, &current, &turned, &params).expect("registered");
        // current(x) = t(o + (79, 59) - (x - (7, -4))) = warped(x - (7, -4)).
        assert!(
            (s.dx - 7.0).abs() < 0.5 && (s.dy + 4.0).abs() < 0.5,
            "{s:?}"
        );
        let plain = register(&reference, &current, &identity, &params);
        assert!(plain.is_none_or(|p| p.score < 0.5), "{plain:?}");
    }

    #[test]
    fn tiles_find_their_own_shifts_where_one_shift_cannot_place_the_view() {
        // The current view's left half moved by (4, 6) against the reference, its right half
        // (the near reef) by (12, 6).
        let t = texture(240, 180, 9);
        let reference = view(&t, 60, 50, 80, 60);
        let current = image_80x60(|x, y| {
            let dx = if x < 40 { 4 } else { 12 };
            t.at(60 + x - dx, 50 + y - 6)
        });
        let params = RegisterParams::default();
        let tiles =
            register_tiles(&reference, &current, &identity, &params, (4, 3), 10).expect("tiles");
        for (x, ex) in [(5.0, 4.0), (30.0, 4.0), (50.0, 12.0), (75.0, 12.0)] {
            for y in [5.0, 30.0, 55.0] {
                let s = tiles.at(x, y);
                assert!(
                    (s.dx - ex).abs() < 0.5 && (s.dy - 6.0).abs() < 0.5,
                    "({x}, {y}): {s:?}"
                );
            }
        }
        // The global shift is one of the two.
        let g = tiles.global;
        assert!(
            ((g.dx - 4.0).abs() < 0.5 || (g.dx - 12.0).abs() < 0.5) && (g.dy - 6.0).abs() < 0.5,
            "{g:?}"
        );
    }

    #[test]
    fn unrelated_or_flat_views_are_not_registered() {
        let a = view(&texture(80, 60, 1), 0, 0, 80, 60);
        let b = view(&texture(80, 60, 2), 0, 0, 80, 60);
        let params = RegisterParams {
            min_score: 0.5,
            ..RegisterParams::default()
        };
        assert_eq!(register(&a, &b, &identity, &params), None);
        let flat = ImageF32 {
            width: 80,
            height: 60,
            data: vec![12.0; 80 * 60],
        };
        assert_eq!(register(&a, &flat, &identity, &params), None);
    }
}
