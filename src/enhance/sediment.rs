//! The near-bottom sediment pipeline (issue 14; PRODUCT.md's `iamf` method): classify a frame
//! as holding suspended sediment by colour in HSV with position weights, and filter only the
//! frames that do with the improved adaptive median filter (IAMF), following the near-bottom
//! ORB-SLAM3 paper's front end. Clean frames pass through untouched (byte-identical).
//!
//! # The classifier ([`classify`])
//!
//! Colour frames: a pixel is sediment-like when its HSV colour (OpenCV's 8-bit conversion:
//! `V = max`, `S = (max - min) / max`, `H` in degrees from the largest channel) lies in the
//! brown-yellow-grey range of suspended silt, by default `H in [15, 65] deg`,
//! `S in [0.08, 0.6]`, `V in [0.2, 0.9]` (brown and khaki hues, from grey-brown to tan, neither
//! black nor blown out). Blue and green water (`H` about 150-200 deg), the reef's blue-green
//! and grey rocks and the yellow-green fish (`H` about 85 deg) fall outside it. Each pixel is
//! weighted by its row: the upper [`SedimentParams::upper_share`] (60 %) of the rows weigh
//! [`SedimentParams::upper_weight`] (1.0), the lower 40 % [`SedimentParams::lower_weight`]
//! (0.5), as the paper weights the upper part of a forward-and-down looking frame higher (the
//! lower part is the near seabed, where sand looks like silt). The weighted fraction
//! `f = sum_p w(p) s(p) / sum_p w(p)` (in `[0, 1]`) is compared with a fixed discriminant
//! threshold: the frame holds sediment when `f >= threshold`.
//!
//! The colour threshold [`SedimentParams::threshold`] = 0.03 was chosen on simulated training
//! dives of seeds 101 (clear water) and 102 (turbid), `simulate --rig aquasensor-v2 --seconds
//! 10 --fps 5 --sediment 3:3`, both cameras, against their `sim.json` `sediment_frames`: the
//! most accurate threshold on a 0.0025 grid was 0.0275 (197 of 200 frames right), rounded up.
//! Otsu's between-class criterion on the same fractions ([`otsu_threshold`], label-free) gives
//! 0.088, which misses the thin plumes at the stretches' ends. The dives scored in the issue's
//! report use seed 1, never used for the choice.
//!
//! Gray frames have no hue, and no rule that looks at one gray frame alone separated the
//! simulated gray dives (`aquasensor-v1`, same seeds): a plume over sand or rock looks like
//! either in luminance, and turbid water flattens every frame's texture as much as the plume
//! does. What does separate them is the frame against its own camera's recent frames: a plume
//! brightens the part of the view it covers (its backscatter) and, in clear water, takes away
//! that part's fine texture, where the view's own content, sand or rock, keeps its level and
//! texture from frame to frame or changes both together. So gray frames of a stream (a
//! recording's camera, in time order: [`SedimentStream`]) are judged by [`GrayRule::Stream`],
//! the default:
//!
//! - the frame is cut into blocks of about [`SedimentParams::gray_block`] pixels (40: 16 x 12
//!   on a 640x480 frame), and each block gives its median level `m` and its texture, the gap
//!   `g` from its 10th percentile to its median (bright marine snow does not move either);
//! - the block's baseline is the median of each over the same block in the stream's frames of
//!   the last [`SedimentParams::gray_baseline_s`] seconds (5): `m0`, `g0`;
//! - the block is sediment-like when it has brightened, `m - m0 >` [`SedimentParams::gray_rise`]
//!   (12 levels), and has not gained texture, `g <=` [`SedimentParams::gray_gap_ratio`]
//!   `* g0` (0.6);
//! - blocks are weighted by the row of their centre, as pixels are for colour, and the frame
//!   holds sediment when the weighted fraction reaches [`SedimentParams::gray_stream_threshold`].
//!
//! Every frame enters the baseline, so a plume that covers the same part of the view for more
//! than half the baseline's span becomes the baseline and is no longer seen (a baseline of
//! clean frames only could lock out every later frame after a lasting change of scene). A
//! stream's first frame has nothing to compare with and is filtered, as is a gray image judged
//! alone ([`classify`], [`iamf`]). The parameters were chosen on simulated gray training dives,
//! seeds 101 (clear) and 102 (turbid) with `--seconds 10 --fps 5 --sediment 3:3`, and seeds
//! 103 (clear, 20 s) and 104 (turbid, 10 s) without sediment at the rig's 30 fps, every camera:
//! on a grid of rises 8-16 levels and gap ratios 0.6-0.9, (12, 0.6) was the one whose
//! sediment frames' smallest fraction stood furthest above the clean frames' largest
//! (0.046 against 0.039: all 3000 frames right), and the threshold, 0.042, lies between them
//! (near their geometric mean, 0.0426; on a 640x480 frame the fractions step by 1/152).
//! The dives scored in the issue's report use other seeds.
//!
//! The single-frame rules are kept as options: [`GrayRule::Texture`] calls a pixel
//! sediment-like when its value is in `[val_min, val_max]` and the standard deviation of the
//! gray levels in the [`SedimentParams::gray_window`]-square around it is at most
//! [`SedimentParams::gray_max_std`] levels (a low-contrast, mid-gray haze), with the same row
//! weights and [`SedimentParams::gray_threshold`]; [`GrayRule::RelativeTexture`] compares the
//! window's deviation with the frame's median one instead. On the 5 fps training dives the best
//! thresholds of either were right on 265 and 256 of 300 frames, no better than calling every
//! frame clean (246). [`GrayRule::AlwaysFilter`] filters every gray frame.
//!
//! # The improved adaptive median filter ([`improved_adaptive_median`])
//!
//! Per channel, per pixel `z` at `(x, y)`, borders replicated. The window of radius `r` is the
//! `(2r + 1)²` square; its neighbourhood `N_r` the window less the centre, its border `B_r` the
//! ring at Chebyshev distance `r`. Starting at `r = 1` (3x3):
//!
//! 1. Pauta on the border: a border pixel `b` is an outlier when `|b - mean| > k sigma`, the
//!    mean and (population) standard deviation taken over the clean neighbourhood (`N_r` less
//!    the outliers found in the inner rings) without `b` itself. Readings: with `b` included,
//!    one value among 8 can never exceed 3 sigma (the largest z-score of `n` values is
//!    `(n - 1) / sqrt(n)`), so `b` is left out; and several impulses in one border mask each
//!    other, so the border is tested as Rosner's generalised ESD does: up to half of it is
//!    taken out one by one, most deviant first, each tested against what remains, and the
//!    outliers are all pixels taken out up to the last one that failed the test.
//! 2. When the border holds an outlier, the window is too contaminated for its statistics: grow
//!    to `r + 1`, up to the largest window [`IamfParams::max_window`] (7x7).
//! 3. At the final window, the centre is compared with the mean and standard deviation of
//!    the clean neighbourhood (`N_r` less every border outlier flagged on the way): when
//!    `|z - mean| > k sigma` it is replaced by the median of the whole window (centre
//!    included, as the adaptive median does), else it keeps its value.
//!
//! `k` is [`IamfParams::k_sigma`] (3, the Pauta criterion). All sums are integers, and the
//! tests compare `(n v - S)²` with `k² (n S₂ - S²)` in `f64` (exact integers below 2^53), so the
//! result does not depend on the summation order: rows run in parallel (rayon) and equal the
//! serial, slow reference. A flat neighbourhood (`sigma = 0`) flags any differing pixel.
//!
//! The plane is read with its borders replicated, and a row is decided [`LANES`] pixels at a
//! time where `k²` is an integer up to 16 and the window at most 7x7 (the defaults): each
//! pixel's ring sorted by a sorting network in a byte lane of its own, the ESD's steps run in
//! `i32` lanes (the sums fit, and the integer Pauta test decides as the `f64` one does), and
//! a smallest and a largest value equally far from the mean settled lane by lane in ring
//! order, as the per-pixel path settles them. Other parameters take the per-pixel path. The
//! tests hold the two paths, and the AVX2 build of the blocks, equal on images full of ties.

use std::collections::VecDeque;

use image::DynamicImage;
use rayon::prelude::*;

/// What [`classify`] does with gray images.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum GrayRule {
    /// Blocks brightened and smoothed against the stream's recent frames (module docs); a
    /// frame judged alone, without a stream, is filtered.
    Stream,
    /// Low local texture at a mid value (see the module docs).
    Texture,
    /// Local texture low against the frame's own: the window's standard deviation at most
    /// [`SedimentParams::gray_rel_std`] times the frame's median one, at a mid value.
    RelativeTexture,
    /// Every gray frame holds sediment (is filtered).
    AlwaysFilter,
}

/// Parameters of the sediment classifier (module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SedimentParams {
    /// Hue range of sediment (degrees, inclusive).
    pub hue_min_deg: f32,
    pub hue_max_deg: f32,
    /// Saturation range (`(max - min) / max`, inclusive).
    pub sat_min: f32,
    pub sat_max: f32,
    /// Value range (`max / 255`, inclusive); also the gray rule's.
    pub val_min: f32,
    pub val_max: f32,
    /// Share of the rows, from the top, weighted by `upper_weight`; the rest by `lower_weight`.
    pub upper_share: f32,
    pub upper_weight: f32,
    pub lower_weight: f32,
    /// Weighted fraction from which a colour frame holds sediment.
    pub threshold: f64,
    /// What gray frames get.
    pub gray: GrayRule,
    /// Side of the gray rule's texture window (odd).
    pub gray_window: u32,
    /// Largest standard deviation (gray levels) of a sediment-like pixel's window.
    pub gray_max_std: f32,
    /// Weighted fraction from which a gray frame holds sediment (the texture rules; not chosen
    /// on data, see the module docs).
    pub gray_threshold: f64,
    /// [`GrayRule::RelativeTexture`]'s share of the frame's median standard deviation.
    pub gray_rel_std: f32,
    /// [`GrayRule::Stream`]: the blocks' side (pixels; the frame is cut into
    /// `max(1, width / side)` x `max(1, height / side)` near-equal blocks).
    pub gray_block: u32,
    /// [`GrayRule::Stream`]: how far back the baseline reaches (seconds).
    pub gray_baseline_s: f64,
    /// [`GrayRule::Stream`]: the rise of a block's median over its baseline's (gray levels)
    /// beyond which it may be sediment.
    pub gray_rise: f32,
    /// [`GrayRule::Stream`]: the largest share of its baseline's texture a sediment block keeps.
    pub gray_gap_ratio: f32,
    /// [`GrayRule::Stream`]: weighted fraction of sediment blocks from which a frame holds
    /// sediment.
    pub gray_stream_threshold: f64,
}

impl Default for SedimentParams {
    fn default() -> Self {
        Self {
            hue_min_deg: 15.0,
            hue_max_deg: 65.0,
            sat_min: 0.08,
            sat_max: 0.6,
            val_min: 0.2,
            val_max: 0.9,
            upper_share: 0.6,
            upper_weight: 1.0,
            lower_weight: 0.5,
            threshold: 0.03,
            gray: GrayRule::Stream,
            gray_window: 7,
            gray_max_std: 4.0,
            gray_threshold: 0.2,
            gray_rel_std: 0.5,
            gray_block: 40,
            gray_baseline_s: 5.0,
            gray_rise: 12.0,
            gray_gap_ratio: 0.6,
            gray_stream_threshold: GRAY_STREAM_THRESHOLD,
        }
    }
}

/// [`SedimentParams::gray_stream_threshold`]'s default (module docs: near the geometric mean of
/// the training dives' smallest sediment fraction, 0.046, and largest clean one, 0.039).
const GRAY_STREAM_THRESHOLD: f64 = 0.042;

/// The classifier's outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SedimentVerdict {
    /// Row-weighted share of sediment-like pixels (blocks, for [`GrayRule::Stream`]), in
    /// `[0, 1]`; `None` where the frame could not be measured (a gray frame with nothing to
    /// compare with under [`GrayRule::Stream`]).
    pub weighted_fraction: Option<f64>,
    /// Whether the frame holds sediment (`weighted_fraction >= threshold`, or no measure).
    pub sediment: bool,
}

/// Parameters of the improved adaptive median (module docs).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IamfParams {
    /// Largest window side: odd, 3 to 15 (even values are taken one lower, others clamped).
    pub max_window: u32,
    /// The Pauta criterion's multiple of sigma.
    pub k_sigma: f64,
    /// The classifier that [`iamf`] runs first.
    pub sediment: SedimentParams,
}

impl Default for IamfParams {
    fn default() -> Self {
        Self {
            max_window: 7,
            k_sigma: 3.0,
            sediment: SedimentParams::default(),
        }
    }
}

/// HSV of an 8-bit RGB pixel: hue in degrees `[0, 360)`, saturation and value in `[0, 1]`
/// (OpenCV's `cvtColor(COLOR_RGB2HSV)` before its 8-bit scaling).
#[inline]
pub fn hsv(p: [u8; 3]) -> (f32, f32, f32) {
    let [r, g, b] = p.map(f32::from);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    let v = max / 255.0;
    let s = if max > 0.0 { d / max } else { 0.0 };
    let h = if d == 0.0 {
        0.0
    } else if max == r {
        60.0 * (g - b) / d
    } else if max == g {
        120.0 + 60.0 * (b - r) / d
    } else {
        240.0 + 60.0 * (r - g) / d
    };
    (if h < 0.0 { h + 360.0 } else { h }, s, v)
}

/// Row weights of an image of `height` rows.
fn row_weights(height: usize, p: &SedimentParams) -> Vec<f64> {
    let upper = (f64::from(p.upper_share) * height as f64).round() as usize;
    (0..height)
        .map(|y| {
            f64::from(if y < upper {
                p.upper_weight
            } else {
                p.lower_weight
            })
        })
        .collect()
}

/// Whether each pixel of a gray plane is sediment-like by the texture rule.
fn gray_mask(px: &[u8], w: usize, h: usize, p: &SedimentParams) -> Vec<bool> {
    let r = (p.gray_window.max(1) / 2) as usize;
    // Integral images of v and v² ((w + 1) x (h + 1)).
    let (iw, ih) = (w + 1, h + 1);
    let mut s1 = vec![0u64; iw * ih];
    let mut s2 = vec![0u64; iw * ih];
    for y in 0..h {
        let (mut a, mut b) = (0u64, 0u64);
        for x in 0..w {
            let v = u64::from(px[y * w + x]);
            a += v;
            b += v * v;
            s1[(y + 1) * iw + x + 1] = s1[y * iw + x + 1] + a;
            s2[(y + 1) * iw + x + 1] = s2[y * iw + x + 1] + b;
        }
    }
    let (lo, hi) = (p.val_min * 255.0, p.val_max * 255.0);
    let vars: Vec<f64> = (0..w * h)
        .map(|k| {
            let (x, y) = (k % w, k / w);
            // The window clipped to the image.
            let (x0, x1) = (x.saturating_sub(r), (x + r + 1).min(w));
            let (y0, y1) = (y.saturating_sub(r), (y + r + 1).min(h));
            let sum =
                |s: &[u64]| s[y1 * iw + x1] + s[y0 * iw + x0] - s[y0 * iw + x1] - s[y1 * iw + x0];
            let n = ((x1 - x0) * (y1 - y0)) as f64;
            let (a, b) = (sum(&s1) as f64, sum(&s2) as f64);
            (b / n - (a / n) * (a / n)).max(0.0)
        })
        .collect();
    let max_var = if p.gray == GrayRule::RelativeTexture {
        let mut sorted = vars.clone();
        let mid = sorted.len() / 2;
        let median = *sorted.select_nth_unstable_by(mid, f64::total_cmp).1;
        f64::from(p.gray_rel_std) * f64::from(p.gray_rel_std) * median
    } else {
        f64::from(p.gray_max_std) * f64::from(p.gray_max_std)
    };
    vars.iter()
        .zip(px)
        .map(|(&var, &v)| {
            let v = f32::from(v);
            v >= lo && v <= hi && var <= max_var
        })
        .collect()
}

/// Classify a frame as holding sediment or not (module docs), the frame judged alone: a gray
/// frame under [`GrayRule::Stream`] has nothing to compare with and holds sediment (use a
/// [`SedimentStream`] for a camera's frames in time order).
///
/// # Example
/// ```
/// use reefmap::enhance::{SedimentParams, classify};
/// let blue = image::RgbImage::from_pixel(64, 48, image::Rgb([20, 90, 130]));
/// let v = classify(&image::DynamicImage::ImageRgb8(blue), &SedimentParams::default());
/// assert!(!v.sediment && v.weighted_fraction == Some(0.0));
/// ```
pub fn classify(img: &DynamicImage, p: &SedimentParams) -> SedimentVerdict {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return SedimentVerdict {
            weighted_fraction: Some(0.0),
            sediment: false,
        };
    }
    let gray = !img.color().has_color();
    if gray && p.gray == GrayRule::Stream {
        return SedimentVerdict {
            weighted_fraction: None,
            sediment: true,
        };
    }
    let weights = row_weights(h, p);
    let total: f64 = weights.iter().sum::<f64>() * w as f64;
    let (count_rows, threshold, always): (Vec<usize>, f64, bool) = if !gray {
        let rgb = img.to_rgb8();
        let counts = rgb
            .as_raw()
            .par_chunks(3 * w)
            .map(|row| {
                row.chunks_exact(3)
                    .filter(|c| {
                        let (hh, s, v) = hsv([c[0], c[1], c[2]]);
                        (p.hue_min_deg..=p.hue_max_deg).contains(&hh)
                            && (p.sat_min..=p.sat_max).contains(&s)
                            && (p.val_min..=p.val_max).contains(&v)
                    })
                    .count()
            })
            .collect();
        (counts, p.threshold, false)
    } else {
        let g = img.to_luma8();
        let mask = gray_mask(g.as_raw(), w, h, p);
        let counts = mask
            .chunks(w)
            .map(|row| row.iter().filter(|&&m| m).count())
            .collect();
        (counts, p.gray_threshold, p.gray == GrayRule::AlwaysFilter)
    };
    let weighted: f64 = count_rows
        .iter()
        .zip(&weights)
        .map(|(&c, &wt)| c as f64 * wt)
        .sum();
    let weighted_fraction = if total > 0.0 { weighted / total } else { 0.0 };
    SedimentVerdict {
        weighted_fraction: Some(weighted_fraction),
        sediment: always || weighted_fraction >= threshold,
    }
}

/// One gray frame's blocks for [`GrayRule::Stream`]: per block, in row-major order, its
/// median level and its texture (the median less the 10th percentile), each the lower of the
/// two middle samples' ranks (`sorted[floor(q (n - 1))]`).
#[derive(Debug, Clone, PartialEq)]
struct Blocks8 {
    cols: usize,
    rows: usize,
    level: Vec<u8>,
    gap: Vec<u8>,
    /// Each block row's weight (module docs).
    row_weight: Vec<f64>,
}

/// The `i`-th of `n` near-equal parts of `0..len`.
fn part(i: usize, n: usize, len: usize) -> std::ops::Range<usize> {
    i * len / n..(i + 1) * len / n
}

/// The blocks of a `w` x `h` gray plane (`w`, `h` > 0).
fn block_stats(px: &[u8], w: usize, h: usize, p: &SedimentParams) -> Blocks8 {
    let side = p.gray_block.max(1) as usize;
    let (cols, rows) = ((w / side).max(1), (h / side).max(1));
    let mut col_of = vec![0usize; w];
    for c in 0..cols {
        col_of[part(c, cols, w)].fill(c);
    }
    let upper = (f64::from(p.upper_share) * h as f64).round() as usize;
    let mut level = Vec::with_capacity(cols * rows);
    let mut gap = Vec::with_capacity(cols * rows);
    let mut row_weight = Vec::with_capacity(rows);
    let mut hist = vec![[0u32; 256]; cols];
    for r in 0..rows {
        let ys = part(r, rows, h);
        let centre = (ys.start + ys.end) / 2;
        row_weight.push(f64::from(if centre < upper {
            p.upper_weight
        } else {
            p.lower_weight
        }));
        hist.iter_mut().for_each(|hh| hh.fill(0));
        for y in ys.clone() {
            for (&v, &c) in px[y * w..(y + 1) * w].iter().zip(&col_of) {
                hist[c][usize::from(v)] += 1;
            }
        }
        for (c, hh) in hist.iter().enumerate() {
            let n = (ys.len() * part(c, cols, w).len()) as u64;
            let rank = |q: u64| (q * (n - 1)) / 100;
            let (p10, p50) = (quantile(hh, rank(10)), quantile(hh, rank(50)));
            level.push(p50);
            gap.push(p50 - p10);
        }
    }
    Blocks8 {
        cols,
        rows,
        level,
        gap,
        row_weight,
    }
}

/// The level at (0-based) `rank` of a histogram's sorted samples.
fn quantile(hist: &[u32; 256], rank: u64) -> u8 {
    let mut seen = 0u64;
    for (v, &c) in hist.iter().enumerate() {
        seen += u64::from(c);
        if seen > rank {
            return v as u8;
        }
    }
    255
}

/// The median of `values` (the mean of the two middle ones for an even count; `values` is
/// reordered); `values` is not empty.
fn median_u8(values: &mut [u8]) -> f32 {
    let n = values.len();
    let (lower, &mut mid, _) = values.select_nth_unstable(n / 2);
    if n % 2 == 1 {
        f32::from(mid)
    } else {
        let below = lower.iter().copied().max().unwrap_or(mid);
        (f32::from(below) + f32::from(mid)) * 0.5
    }
}

/// A camera's frames judged in time order (module docs): colour frames, and gray ones under
/// a single-frame [`GrayRule`], as [`classify`] judges them; gray frames under
/// [`GrayRule::Stream`] against the stream's recent frames.
///
/// # Example
/// ```
/// use reefmap::enhance::{SedimentParams, SedimentStream};
/// let sand = |level: u8| {
///     image::DynamicImage::ImageLuma8(image::GrayImage::from_fn(80, 80, |x, y| {
///         image::Luma([level + ((x * 7 + y * 13) % 20) as u8])
///     }))
/// };
/// let mut stream = SedimentStream::new(SedimentParams::default());
/// assert!(stream.classify(&sand(100), 0).sediment); // nothing to compare with yet
/// assert!(!stream.classify(&sand(100), 33_000_000).sediment);
/// ```
#[derive(Debug, Clone)]
pub struct SedimentStream {
    params: SedimentParams,
    /// Earlier gray frames' blocks and times, oldest first.
    history: VecDeque<(i64, Blocks8)>,
}

impl SedimentStream {
    pub fn new(params: SedimentParams) -> Self {
        Self {
            params,
            history: VecDeque::new(),
        }
    }

    /// Judge the stream's frame taken at `t_ns`. Judging a frame again, or an earlier one,
    /// first forgets the frames from `t_ns` on, so a frame never counts in its own baseline.
    pub fn classify(&mut self, img: &DynamicImage, t_ns: i64) -> SedimentVerdict {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let p = &self.params;
        if img.color().has_color() || p.gray != GrayRule::Stream || w == 0 || h == 0 {
            return classify(img, p);
        }
        let gray;
        let px = match img {
            DynamicImage::ImageLuma8(g) => g.as_raw(),
            other => {
                gray = other.to_luma8();
                gray.as_raw()
            }
        };
        let blocks = block_stats(px, w, h, p);
        let span = (p.gray_baseline_s.max(0.0) * 1e9) as i64;
        self.history.retain(|(t, b)| {
            *t < t_ns
                && t_ns.saturating_sub(*t) <= span
                && (b.cols, b.rows) == (blocks.cols, blocks.rows)
        });
        let verdict = if self.history.is_empty() {
            SedimentVerdict {
                weighted_fraction: None,
                sediment: true,
            }
        } else {
            let fraction = self.fraction(&blocks);
            SedimentVerdict {
                weighted_fraction: Some(fraction),
                sediment: fraction >= p.gray_stream_threshold,
            }
        };
        self.history.push_back((t_ns, blocks));
        verdict
    }

    /// The weighted fraction of `now`'s blocks that brightened and lost texture against the
    /// history's medians (the history is not empty and has `now`'s grid).
    fn fraction(&self, now: &Blocks8) -> f64 {
        let p = &self.params;
        let mut levels = Vec::with_capacity(self.history.len());
        let mut gaps = Vec::with_capacity(self.history.len());
        let (mut hit, mut total) = (0.0, 0.0);
        for r in 0..now.rows {
            let weight = now.row_weight[r];
            for c in 0..now.cols {
                let k = r * now.cols + c;
                levels.clear();
                gaps.clear();
                for (_, b) in &self.history {
                    levels.push(b.level[k]);
                    gaps.push(b.gap[k]);
                }
                let (m0, g0) = (median_u8(&mut levels), median_u8(&mut gaps));
                let brighter = f32::from(now.level[k]) - m0 > p.gray_rise;
                let smoother = f32::from(now.gap[k]) <= p.gray_gap_ratio * g0;
                if brighter && smoother {
                    hit += weight;
                }
                total += weight;
            }
        }
        if total > 0.0 { hit / total } else { 0.0 }
    }
}

/// Otsu's threshold of values in `[0, 1]` (256 bins): the bin edge that maximises the
/// between-class variance `w0 w1 (m0 - m1)²`; 0.5 for fewer than two distinct bins. How the
/// classifier's thresholds were chosen (module docs).
pub fn otsu_threshold(values: &[f64]) -> f64 {
    let mut hist = [0u64; 256];
    for &v in values {
        hist[(v.clamp(0.0, 1.0) * 255.0).round() as usize] += 1;
    }
    let n = values.len() as f64;
    let total: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &c)| i as f64 * c as f64)
        .sum();
    let (mut best, mut best_t) = (0.0, None);
    let (mut w0, mut s0) = (0.0, 0.0);
    for (t, &c) in hist.iter().enumerate().take(255) {
        w0 += c as f64;
        s0 += t as f64 * c as f64;
        let w1 = n - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (s0 / w0, (total - s0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best * (1.0 + 1e-12) {
            best = between;
            best_t = Some((t, t));
        } else if between >= best * (1.0 - 1e-12) {
            // A plateau of equal splits (an empty gap between the classes): its middle.
            best_t = best_t.map(|(a, _)| (a, t));
        }
    }
    // The split falls between bin t and t + 1.
    best_t.map_or(0.5, |(a, b)| ((a + b) as f64 * 0.5 + 0.5) / 255.0)
}

/// Largest window radius (15x15).
const MAX_RADIUS: usize = 7;

/// Largest window radius of the parameters (module docs of [`IamfParams::max_window`]).
fn max_radius(p: &IamfParams) -> usize {
    (p.max_window.clamp(3, 2 * MAX_RADIUS as u32 + 1) as usize - 1) / 2
}

/// Whether `v` is more than `sqrt(k2)` standard deviations from the mean of `m` values with
/// sum `a` and sum of squares `q`: `(m v - a)² > k2 (m q - a²)`, exact in `f64`.
#[inline]
fn pauta_outlier(v: i64, m: i64, a: i64, q: i64, k2: f64) -> bool {
    let dev = (m * v - a) as f64;
    dev * dev > k2 * (m * q - a * a) as f64
}

/// The ring at Chebyshev distance `r` in the order both the filter and its reference use: the
/// top and bottom rows interleaved left to right, then the left and right columns top down.
fn ring_offsets(r: isize) -> impl Iterator<Item = (isize, isize)> {
    (-r..=r)
        .flat_map(move |d| [(d, -r), (d, r)])
        .chain((-r + 1..r).flat_map(move |d| [(-r, d), (r, d)]))
}

/// What IAMF does with one pixel.
enum Decision {
    /// It keeps its value.
    Keep(u8),
    /// It takes the median of the window of this radius.
    Median(usize),
}

/// Samples in the largest ring (radius [`MAX_RADIUS`]).
const RING_MAX: usize = 8 * MAX_RADIUS;

/// The IAMF decision of one pixel of value `z` (module docs): `ring(r, buf)` writes the ring
/// at radius `r` into `buf` (in [`ring_offsets`]' order) and returns its length.
#[inline(always)]
fn iamf_decide(
    z: i64,
    max_r: usize,
    k2: f64,
    mut ring: impl FnMut(usize, &mut [i64; RING_MAX]) -> usize,
) -> Decision {
    let mut buf = [0i64; RING_MAX];
    // Sums over the clean neighbourhood (the window less the centre and the flagged pixels).
    let (mut n, mut s1, mut s2) = (0i64, 0i64, 0i64);
    let mut r_final = max_r;
    for r in 1..=max_r {
        let len = ring(r, &mut buf);
        let ring = &buf[..len];
        for &b in ring {
            n += 1;
            s1 += b;
            s2 += b * b;
        }
        // Generalised ESD with the Pauta test: take out up to half the border, most deviant
        // first; the outliers are the first `last + 1` taken out, `last` the latest step
        // whose pixel was a Pauta outlier of what remained. The most deviant of what remains
        // is its smallest or its largest value, so the ring is sorted once (by value, then
        // position in the ring) and taken from both ends; only the values enter the sums, and
        // the ring's order decides only between a smallest and a largest value equally far
        // from the mean: the one met first in the ring (module docs' "first of equals").
        let mut keys = [0i64; RING_MAX];
        for (i, (k, &b)) in keys.iter_mut().zip(ring).enumerate() {
            *k = b * RING_MAX as i64 + i as i64;
        }
        let keys = &mut keys[..len];
        keys.sort_unstable();
        let value = |k: i64| k / RING_MAX as i64;
        let index = |k: i64| k % RING_MAX as i64;
        let (mut tn, mut t1, mut t2) = (n, s1, s2);
        let mut taken_values = [0i64; RING_MAX];
        let (mut lo, mut hi) = (0usize, len - 1);
        let (mut taken, mut last) = (0, None);
        while taken < len / 2 {
            let (vl, vh) = (value(keys[lo]), value(keys[hi]));
            let (dl, dh) = ((tn * vl - t1).abs(), (tn * vh - t1).abs());
            let take_low = if dl != dh || vl == vh {
                dl >= dh
            } else {
                // The largest value's pixels are taken first in ring order too: of its group
                // (sorted by position), as many as were taken from the top come first.
                let top = |i: usize| value(keys[i]) == vh;
                let group_start = (0..=hi).rev().take_while(|&i| top(i)).last().unwrap_or(hi);
                let group_end = (hi..len).take_while(|&i| top(i)).last().unwrap_or(hi);
                let first_high = index(keys[group_start + (group_end - hi)]);
                index(keys[lo]) < first_high
            };
            let b = if take_low { vl } else { vh };
            let (m, a, q) = (tn - 1, t1 - b, t2 - b * b);
            if m == 0 {
                break;
            }
            if pauta_outlier(b, m, a, q, k2) {
                last = Some(taken);
            }
            if take_low {
                lo += 1;
            } else {
                hi -= 1;
            }
            taken_values[taken] = b;
            taken += 1;
            (tn, t1, t2) = (m, a, q);
        }
        // The outliers' sums out of the clean ones.
        let Some(last) = last else {
            r_final = r;
            break;
        };
        for &b in &taken_values[..=last] {
            n -= 1;
            s1 -= b;
            s2 -= b * b;
        }
    }
    if n > 0 && !pauta_outlier(z, n, s1, s2, k2) {
        Decision::Keep(z as u8)
    } else {
        Decision::Median(r_final)
    }
}

/// The `k²` of the block path: an integer up to 16 (k up to 4), with windows up to 7x7, where
/// `i32` sums and the integer Pauta test decide exactly as the `f64` form does; `None`
/// otherwise (every pixel takes the per-pixel path).
fn block_k2(max_r: usize, k2: f64) -> Option<i32> {
    (max_r <= BLOCK_MAX_RADIUS && k2.fract() == 0.0 && (0.0..=16.0).contains(&k2))
        .then_some(k2 as i32)
}

/// The plane with its borders replicated `r` pixels out on every side (row-major, width
/// `w + 2r`): a window read from it is the window of the clamped reads.
fn replicate_borders(px: &[u8], w: usize, h: usize, r: usize) -> Vec<u8> {
    let pw = w + 2 * r;
    let mut out = vec![0u8; pw * (h + 2 * r)];
    for (py, row) in out.chunks_exact_mut(pw).enumerate() {
        let y = py.saturating_sub(r).min(h - 1);
        let src = &px[y * w..(y + 1) * w];
        row[r..r + w].copy_from_slice(src);
        row[..r].fill(src[0]);
        row[r + w..].fill(src[w - 1]);
    }
    out
}

fn iamf_plane(px: &[u8], w: usize, h: usize, max_r: usize, k_sigma: f64) -> Vec<u8> {
    iamf_plane_with(px, w, h, max_r, k_sigma, true)
}

/// [`iamf_plane`], with the block path where it applies (`blocks`) or every pixel alone.
fn iamf_plane_with(
    px: &[u8],
    w: usize,
    h: usize,
    max_r: usize,
    k_sigma: f64,
    blocks: bool,
) -> Vec<u8> {
    let k2 = k_sigma * k_sigma;
    let block_k2 = block_k2(max_r, k2).filter(|_| blocks);
    // Every window is read from the padded plane, so that none needs a clamped read.
    let padded = replicate_borders(px, w, h, max_r);
    let pw = w + 2 * max_r;
    // Each ring's offsets from the centre in the padded plane.
    let offsets: Vec<Vec<isize>> = (0..=max_r)
        .map(|r| {
            ring_offsets(r as isize)
                .map(|(dx, dy)| dy * pw as isize + dx)
                .collect()
        })
        .collect();
    let blocks = block_k2.map(|k2| Blocks {
        px: &padded,
        offsets: &offsets,
        max_r,
        k2,
        networks: Networks::new(),
    });
    // The last block of a row ends at its last pixel (it may overlap the one before it, whose
    // pixels it decides again, the same way).
    let last_block = w.checked_sub(LANES);
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each_init(Vec::new, |window, (y, row)| {
            // The padded index of pixel (x, y).
            let centre = |x: usize| (y + max_r) * pw + x + max_r;
            let decide = |x: usize| -> Decision {
                let c = centre(x);
                iamf_decide(i64::from(padded[c]), max_r, k2, |r, buf| {
                    for (b, &d) in buf.iter_mut().zip(&offsets[r]) {
                        *b = i64::from(padded[c.wrapping_add_signed(d)]);
                    }
                    offsets[r].len()
                })
            };
            let mut apply = |x: usize, decided: Decision| -> u8 {
                match decided {
                    Decision::Keep(v) => v,
                    Decision::Median(r) => {
                        let c = centre(x);
                        window.clear();
                        for dy in 0..=2 * r {
                            let start = c + dy * pw - r * pw - r;
                            window.extend_from_slice(&padded[start..start + 2 * r + 1]);
                        }
                        let mid = window.len() / 2;
                        *window.select_nth_unstable(mid).1
                    }
                }
            };
            match (&blocks, last_block) {
                (Some(b), Some(last)) => {
                    let mut x = 0;
                    while x < w {
                        let x0 = x.min(last);
                        let decided = block_decide_dispatch(b, centre(x0));
                        for (l, d) in decided.into_iter().enumerate().skip(x - x0) {
                            row[x0 + l] = apply(x0 + l, d);
                        }
                        x = x0 + LANES;
                    }
                }
                _ => {
                    for (x, o) in row.iter_mut().enumerate() {
                        *o = apply(x, decide(x));
                    }
                }
            }
        });
    out
}

/// Pixels of one row that the block path decides together (one byte lane each).
const LANES: usize = 32;

/// Largest radius of the block path: its sums fit `i32` up to 7x7 windows.
const BLOCK_MAX_RADIUS: usize = 3;

/// Batcher's odd-even merge sort network for `n` values, as compare-exchange pairs `(i, j)`,
/// `i < j` (the network for the next power of two with the pairs that touch an index
/// `>= n` left out: those only ever meet values larger than all others).
fn sorting_network(n: usize) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    let mut p = 1;
    while p < n {
        let mut k = p;
        while k >= 1 {
            let mut j = k % p;
            while j + k < n {
                for i in 0..k.min(n - j - k) {
                    if (i + j) / (2 * p) == (i + j + k) / (2 * p) {
                        pairs.push((i + j, i + j + k));
                    }
                }
                j += 2 * k;
            }
            k /= 2;
        }
        p *= 2;
    }
    pairs
}

/// The sorting networks of the block path's rings (8, 16 and 24 values).
struct Networks([Vec<(usize, usize)>; BLOCK_MAX_RADIUS]);

/// What the block path reads: the padded plane, its rings' offsets, the largest radius, the
/// integer `k²`, and the rings' sorting networks.
struct Blocks<'a> {
    px: &'a [u8],
    offsets: &'a [Vec<isize>],
    max_r: usize,
    k2: i32,
    networks: Networks,
}

impl Networks {
    fn new() -> Self {
        Self(std::array::from_fn(|i| sorting_network(8 * (i + 1))))
    }
}

/// The block path's state of [`LANES`] pixels: sums over the clean neighbourhood, whether a
/// pixel still grows its window, and its final radius.
struct BlockState {
    n: [i32; LANES],
    s1: [i32; LANES],
    s2: [i32; LANES],
    growing: [bool; LANES],
    r_final: [u8; LANES],
}

/// `a` where `mask` is all ones, `b` where it is zero (bitwise, so that the compiler keeps it
/// in registers rather than making masked stores of it).
#[inline(always)]
fn blend(mask: i32, a: i32, b: i32) -> i32 {
    b ^ ((a ^ b) & mask)
}

/// [`blend`] in `i16`.
#[inline(always)]
fn blend16(mask: i16, a: i16, b: i16) -> i16 {
    b ^ ((a ^ b) & mask)
}

/// Sort each lane of `v` by a sorting network.
#[inline(always)]
fn sort_lanes<const LEN: usize>(v: &mut [[u8; LANES]; LEN], network: &[(usize, usize)]) {
    for &(i, j) in network {
        let (head, tail) = v.split_at_mut(j);
        for (a, b) in head[i].iter_mut().zip(tail[0].iter_mut()) {
            let (lo, hi) = ((*a).min(*b), (*a).max(*b));
            (*a, *b) = (lo, hi);
        }
    }
}

/// Lane by lane, the two ends of what remains of a sorted ring after `t` values were taken
/// out, `lo[lane]` of them from the bottom: the values at `lo` and at `LEN - 1 - t + lo`
/// (masked blends over the `t + 1` possible `lo`, so that the lanes stay in registers).
#[inline(always)]
fn ends<const LEN: usize>(
    sorted: &[[u8; LANES]; LEN],
    lo: &[u8; LANES],
    t: usize,
) -> ([u8; LANES], [u8; LANES]) {
    let (mut vl, mut vh) = ([0u8; LANES], [0u8; LANES]);
    for k in 0..=t {
        for l in 0..LANES {
            let mask = 0u8.wrapping_sub(u8::from(lo[l] == k as u8));
            vl[l] |= sorted[k][l] & mask;
            vh[l] |= sorted[LEN - 1 - t + k][l] & mask;
        }
    }
    (vl, vh)
}

/// Whether lane `l` takes its low end at a tie: a smallest value `vl` (sorted index `lo`) and
/// a largest `vh` (`hi`) equally far from the mean. As the scalar path decides: the pixel
/// met first in the ring, the low group being taken in ring order from its bottom and the
/// high group in ring order from its top (bit `k` of a mask is ring position `k`).
fn tie_takes_low<const LEN: usize>(
    ring: &[[u8; LANES]; LEN],
    l: usize,
    (vl, vh): (u8, u8),
    (lo, hi): (usize, usize),
) -> bool {
    let (mut eq_low, mut eq_high, mut below_low, mut up_to_high) = (0u32, 0u32, 0usize, 0usize);
    for (k, v) in ring.iter().enumerate() {
        let v = v[l];
        eq_low |= u32::from(v == vl) << k;
        eq_high |= u32::from(v == vh) << k;
        below_low += usize::from(v < vl);
        up_to_high += usize::from(v <= vh);
    }
    // The position of the `n`-th (from 0) set bit.
    let nth = |mut mask: u32, n: usize| {
        for _ in 0..n {
            mask &= mask.wrapping_sub(1);
        }
        mask.trailing_zeros()
    };
    nth(eq_low, lo - below_low) < nth(eq_high, up_to_high - 1 - hi)
}

/// Ring `LEN / 8` of the block (module docs' steps 1 and 2, every lane at once, in the scalar
/// [`iamf_decide`]'s order): each lane's ring sorted by a network, the generalised ESD over
/// both ends with the exact integer Pauta test (a smallest and a largest value equally far
/// from the mean settled lane by lane as the scalar path settles them), the outliers' sums
/// taken out of the growing lanes.
#[inline(always)]
fn block_ring<const LEN: usize>(
    ring: &[[u8; LANES]; LEN],
    network: &[(usize, usize)],
    k2: i32,
    st: &mut BlockState,
) {
    let r = (LEN / 8) as u8;
    let (mut a, mut q) = ([0i32; LANES], [0i32; LANES]);
    for v in ring {
        for l in 0..LANES {
            let b = i32::from(v[l]);
            a[l] += b;
            q[l] += b * b;
        }
    }
    for l in 0..LANES {
        let g = i32::from(st.growing[l]);
        st.n[l] += g * LEN as i32;
        st.s1[l] += g * a[l];
        st.s2[l] += g * q[l];
    }
    let mut sorted = *ring;
    sort_lanes(&mut sorted, network);
    // Counts and sums in `i16` (at most 48 values of at most 255: |n v - S| <= 12240 and
    // |m b - a| <= 24225), sums of squares and the Pauta test's products in `i32`.
    let narrow = |v: &[i32; LANES]| -> [i16; LANES] { std::array::from_fn(|l| v[l] as i16) };
    let (mut tn, mut t1, mut t2) = (narrow(&st.n), narrow(&st.s1), st.s2);
    let (mut kn, mut k1, mut kq) = (tn, t1, t2);
    let mut lo = [0u8; LANES];
    for t in 0..LEN / 2 {
        let (vl, vh) = ends(&sorted, &lo, t);
        let mut take_low = [false; LANES];
        let mut tie = [false; LANES];
        for l in 0..LANES {
            let (bl, bh) = (i16::from(vl[l]), i16::from(vh[l]));
            let (dl, dh) = ((tn[l] * bl - t1[l]).abs(), (tn[l] * bh - t1[l]).abs());
            take_low[l] = dl >= dh;
            tie[l] = st.growing[l] && dl == dh && bl != bh;
        }
        if tie.iter().any(|&t| t) {
            for l in (0..LANES).filter(|&l| tie[l]) {
                let lo = usize::from(lo[l]);
                take_low[l] = tie_takes_low(ring, l, (vl[l], vh[l]), (lo, LEN - 1 - t + lo));
            }
        }
        for l in 0..LANES {
            let (bl, bh) = (i16::from(vl[l]), i16::from(vh[l]));
            let b = blend16(-i16::from(take_low[l]), bl, bh);
            let (m, a) = (tn[l] - 1, t1[l] - b);
            let q = t2[l] - i32::from(b) * i32::from(b);
            let dev = i32::from(m * b - a);
            let (m32, a32) = (i32::from(m), i32::from(a));
            let outlier = dev * dev > k2 * (m32 * q - a32 * a32);
            kn[l] = blend16(-i16::from(outlier), m, kn[l]);
            k1[l] = blend16(-i16::from(outlier), a, k1[l]);
            kq[l] = blend(-i32::from(outlier), q, kq[l]);
            lo[l] += u8::from(take_low[l]);
            (tn[l], t1[l], t2[l]) = (m, a, q);
        }
    }
    for l in 0..LANES {
        if st.growing[l] {
            // A clean border (the ESD flagged nothing) ends the growth at this radius.
            if i32::from(kn[l]) == st.n[l] {
                st.growing[l] = false;
                st.r_final[l] = r;
            }
            (st.n[l], st.s1[l], st.s2[l]) = (i32::from(kn[l]), i32::from(k1[l]), kq[l]);
        }
    }
}

/// The IAMF decisions of the [`LANES`] pixels from `centre` on (all at least `max_r` from
/// every border).
#[inline(always)]
fn block_decide(b: &Blocks, centre: usize) -> [Decision; LANES] {
    let Blocks {
        px,
        offsets,
        max_r,
        k2,
        ref networks,
    } = *b;
    let mut st = BlockState {
        n: [0; LANES],
        s1: [0; LANES],
        s2: [0; LANES],
        growing: [true; LANES],
        r_final: [max_r as u8; LANES],
    };
    macro_rules! ring {
        ($len:literal) => {{
            let r = $len / 8;
            let ring: [[u8; LANES]; $len] = std::array::from_fn(|k| {
                let start = centre.wrapping_add_signed(offsets[r][k]);
                let mut lane = [0u8; LANES];
                lane.copy_from_slice(&px[start..start + LANES]);
                lane
            });
            block_ring::<$len>(&ring, &networks.0[r - 1], k2, &mut st);
        }};
    }
    ring!(8);
    if max_r >= 2 && st.growing.iter().any(|&g| g) {
        ring!(16);
    }
    if max_r >= 3 && st.growing.iter().any(|&g| g) {
        ring!(24);
    }
    let mut z = [0u8; LANES];
    z.copy_from_slice(&px[centre..centre + LANES]);
    std::array::from_fn(|l| {
        let (n, s1, s2) = (st.n[l], st.s1[l], st.s2[l]);
        let dev = n * i32::from(z[l]) - s1;
        if n > 0 && dev * dev <= k2 * (n * s2 - s1 * s1) {
            Decision::Keep(z[l])
        } else {
            Decision::Median(usize::from(st.r_final[l]))
        }
    })
}

/// [`block_decide`], built for AVX2 where the CPU has it.
fn block_decide_dispatch(b: &Blocks, centre: usize) -> [Decision; LANES] {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `block_decide_avx2` needs only AVX2, detected just above.
            return unsafe { block_decide_avx2(b, centre) };
        }
    }
    block_decide(b, centre)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn block_decide_avx2(b: &Blocks, centre: usize) -> [Decision; LANES] {
    block_decide(b, centre)
}

/// The improved adaptive median filter on every frame, per channel (module docs); 8-bit gray
/// or RGB out (other layouts are read as RGB).
///
/// # Example
/// ```
/// use reefmap::enhance::{IamfParams, improved_adaptive_median};
/// let mut img = image::GrayImage::from_pixel(9, 9, image::Luma([100]));
/// img.put_pixel(4, 4, image::Luma([255]));
/// let out = improved_adaptive_median(&image::DynamicImage::ImageLuma8(img), &IamfParams::default());
/// assert_eq!(out.to_luma8().get_pixel(4, 4).0, [100]);
/// ```
pub fn improved_adaptive_median(img: &DynamicImage, p: &IamfParams) -> DynamicImage {
    let max_r = max_radius(p);
    super::median::per_channel(img, |px, w, h| iamf_plane(px, w, h, max_r, p.k_sigma))
}

/// The `iamf` enhancement: [`classify`] with `p.sediment`, then the improved adaptive median
/// on the frames that hold sediment; the others are returned untouched (a byte-identical
/// copy).
pub fn iamf(img: &DynamicImage, p: &IamfParams) -> DynamicImage {
    if classify(img, &p.sediment).sediment {
        improved_adaptive_median(img, p)
    } else {
        img.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{GrayImage, RgbImage};
    use rand::{RngExt, SeedableRng};

    /// The IAMF by its definition, per pixel: lists of values, the statistics recomputed from
    /// them for every test.
    fn slow_iamf(img: &GrayImage, max_r: i64, k: f64) -> GrayImage {
        let (w, h) = (i64::from(img.width()), i64::from(img.height()));
        let at = |x: i64, y: i64| -> i64 {
            i64::from(
                img.get_pixel(x.clamp(0, w - 1) as u32, y.clamp(0, h - 1) as u32)
                    .0[0],
            )
        };
        let stats = |v: &[i64]| {
            let n = v.len() as f64;
            let mean = v.iter().sum::<i64>() as f64 / n;
            let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n;
            (mean, var)
        };
        // |v - mean| > k sigma of `others`, in the exact integer form the filter uses (the
        // float form decides the same except at exact ties, which the integer form settles).
        let outlier = |v: i64, others: &[i64]| -> bool {
            let n = others.len() as i64;
            let s: i64 = others.iter().sum();
            let q: i64 = others.iter().map(|o| o * o).sum();
            let exact = pauta_outlier(v, n, s, q, k * k);
            let (mean, var) = stats(others);
            let float = (v as f64 - mean).abs() > k * var.sqrt();
            if ((v as f64 - mean).abs() - k * var.sqrt()).abs() > 1e-6 {
                assert_eq!(exact, float, "{v} {others:?}");
            }
            exact
        };
        GrayImage::from_fn(img.width(), img.height(), |x, y| {
            let (x, y) = (i64::from(x), i64::from(y));
            let z = at(x, y);
            let mut clean: Vec<i64> = Vec::new();
            let mut r_final = max_r;
            for r in 1..=max_r {
                let mut border: Vec<i64> = ring_offsets(r as isize)
                    .map(|(dx, dy)| at(x + dx as i64, y + dy as i64))
                    .collect();
                clean.extend(&border);
                // Take out the most deviant half of the border one by one, testing each
                // against what remains; the outliers are all taken out up to the last that
                // failed the test.
                let mut remaining = clean.clone();
                let mut taken: Vec<i64> = Vec::new();
                let mut last = None;
                while taken.len() < (8 * r as usize) / 2 {
                    // |b - mean| times n, in integers (ties as the filter breaks them).
                    let (n, sum) = (remaining.len() as i64, remaining.iter().sum::<i64>());
                    let dev = |b: i64| (n * b - sum).abs();
                    let mut i = 0;
                    for j in 1..border.len() {
                        if dev(border[j]) > dev(border[i]) {
                            i = j;
                        }
                    }
                    let b = border.remove(i);
                    let pos = remaining.iter().position(|&c| c == b).unwrap();
                    remaining.remove(pos);
                    if remaining.is_empty() {
                        break;
                    }
                    if outlier(b, &remaining) {
                        last = Some(taken.len());
                    }
                    taken.push(b);
                }
                let any = last.is_some();
                if let Some(l) = last {
                    for b in &taken[..=l] {
                        let pos = clean.iter().position(|c| c == b).unwrap();
                        clean.remove(pos);
                    }
                }
                if !any {
                    r_final = r;
                    break;
                }
            }
            if !clean.is_empty() && !outlier(z, &clean) {
                return image::Luma([z as u8]);
            }
            let mut all: Vec<i64> = (-r_final..=r_final)
                .flat_map(|dy| (-r_final..=r_final).map(move |dx| at(x + dx, y + dy)))
                .collect();
            all.sort_unstable();
            image::Luma([all[all.len() / 2] as u8])
        })
    }

    /// A smooth random texture with salt-and-pepper impulses at `density`.
    fn noisy_gray(w: u32, h: u32, density: f64, seed: u64) -> (GrayImage, GrayImage) {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        let clean = GrayImage::from_fn(w, h, |x, y| {
            let v = 110.0 + 40.0 * (x as f64 * 0.21).sin() * (y as f64 * 0.17).cos();
            image::Luma([(v + rng.random_range(-3.0..3.0)) as u8])
        });
        let mut noisy = clean.clone();
        for p in noisy.pixels_mut() {
            if rng.random_bool(density) {
                p.0[0] = if rng.random_bool(0.5) { 0 } else { 255 };
            }
        }
        (clean, noisy)
    }

    #[test]
    fn iamf_equals_the_slow_definition() {
        for (w, h, seed) in [(1, 1, 1), (2, 5, 2), (17, 13, 3), (33, 21, 4), (70, 12, 5)] {
            let (_, noisy) = noisy_gray(w, h, 0.1, seed);
            // Also pure random images (every window textured).
            let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed + 50);
            let random =
                GrayImage::from_fn(w, h, |_, _| image::Luma([rng.random_range(0..=255u8)]));
            // Few levels: many pixels equally far from a mean, so the ring's order decides
            // which is taken out first.
            let levels = GrayImage::from_fn(w, h, |_, _| {
                image::Luma([[10, 20, 30, 200][rng.random_range(0..4usize)]])
            });
            let symmetric = GrayImage::from_fn(w, h, |_, _| {
                image::Luma([[40, 50, 50, 50, 60][rng.random_range(0..5usize)]])
            });
            for img in [noisy, random, levels, symmetric] {
                for max_window in [3, 5, 7] {
                    let p = IamfParams {
                        max_window,
                        ..IamfParams::default()
                    };
                    let fast = improved_adaptive_median(&DynamicImage::ImageLuma8(img.clone()), &p);
                    assert_eq!(
                        fast.to_luma8(),
                        slow_iamf(&img, i64::from(max_window / 2), 3.0),
                        "{w}x{h} window {max_window}"
                    );
                }
            }
        }
        // Colour: each channel alone.
        let (_, a) = noisy_gray(23, 17, 0.08, 8);
        let (_, b) = noisy_gray(23, 17, 0.08, 9);
        let (_, c) = noisy_gray(23, 17, 0.08, 10);
        let rgb = RgbImage::from_fn(23, 17, |x, y| {
            image::Rgb([
                a.get_pixel(x, y).0[0],
                b.get_pixel(x, y).0[0],
                c.get_pixel(x, y).0[0],
            ])
        });
        let out = improved_adaptive_median(&DynamicImage::ImageRgb8(rgb), &IamfParams::default());
        assert_eq!(out.color(), image::ColorType::Rgb8);
        let out = out.to_rgb8();
        for (c, plane) in [a, b, c].iter().enumerate() {
            let expected = slow_iamf(plane, 3, 3.0);
            assert!(
                out.enumerate_pixels()
                    .all(|(x, y, p)| p.0[c] == expected.get_pixel(x, y).0[0]),
                "channel {c}"
            );
        }
    }

    /// Noisy, random, few-level and symmetric images (the last two full of ties).
    fn test_planes(w: u32, h: u32, seed: u64) -> Vec<GrayImage> {
        let (_, noisy) = noisy_gray(w, h, 0.1, seed);
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed + 50);
        let random = GrayImage::from_fn(w, h, |_, _| image::Luma([rng.random_range(0..=255u8)]));
        let levels = GrayImage::from_fn(w, h, |_, _| {
            image::Luma([[10, 20, 30, 200][rng.random_range(0..4usize)]])
        });
        let symmetric = GrayImage::from_fn(w, h, |_, _| {
            image::Luma([[40, 50, 50, 50, 60][rng.random_range(0..5usize)]])
        });
        // A smooth ramp with a little noise: flat windows, as in rendered or hazy frames.
        let smooth = GrayImage::from_fn(w, h, |x, y| {
            image::Luma([(100 + (x + y) / 9 + rng.random_range(0..2u32)) as u8])
        });
        vec![noisy, random, levels, symmetric, smooth]
    }

    #[test]
    fn blocks_equal_pixels_alone() {
        for (w, h, seed) in [(32, 7, 61), (33, 9, 62), (95, 17, 63), (200, 24, 64)] {
            for img in test_planes(w, h, seed) {
                for max_window in [3, 5, 7] {
                    let r = (max_window - 1) / 2;
                    let (w, h) = (w as usize, h as usize);
                    let blocks = iamf_plane_with(img.as_raw(), w, h, r, 3.0, true);
                    let alone = iamf_plane_with(img.as_raw(), w, h, r, 3.0, false);
                    assert_eq!(blocks, alone, "{w}x{h} window {max_window}");
                }
            }
        }
        // Another integer k^2 (k = 2), and a k whose square is not an integer (no blocks).
        let img = &test_planes(80, 12, 65)[0];
        for k in [2.0, 2.5] {
            assert_eq!(
                iamf_plane_with(img.as_raw(), 80, 12, 3, k, true),
                iamf_plane_with(img.as_raw(), 80, 12, 3, k, false),
                "k {k}"
            );
        }
        assert_eq!(block_k2(3, 6.25), None);
        assert_eq!(block_k2(4, 9.0), None);
    }

    #[test]
    fn sorting_networks_sort() {
        // The 0-1 principle: a network that sorts every 0-1 input sorts every input.
        for n in [8, 16] {
            let net = sorting_network(n);
            for bits in 0u32..1 << n {
                let mut v: Vec<u8> = (0..n).map(|i| (bits >> i & 1) as u8).collect();
                for &(i, j) in &net {
                    if v[i] > v[j] {
                        v.swap(i, j);
                    }
                }
                assert!(v.windows(2).all(|p| p[0] <= p[1]), "n {n} input {bits:b}");
            }
        }
        // 24 values: 2^24 inputs are too many here; random ones and every 0-1 input with at
        // most three ones or three zeros.
        let net = sorting_network(24);
        let sorts = |mut v: Vec<u8>| {
            for &(i, j) in &net {
                if v[i] > v[j] {
                    v.swap(i, j);
                }
            }
            v.windows(2).all(|p| p[0] <= p[1])
        };
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(66);
        for _ in 0..20_000 {
            assert!(sorts(
                (0..24).map(|_| rng.random_range(0..=255u8)).collect()
            ));
        }
        for a in 0..24 {
            for b in a..24 {
                for c in b..24 {
                    let ones: Vec<u8> = (0..24)
                        .map(|i| u8::from(i == a || i == b || i == c))
                        .collect();
                    assert!(sorts(ones.clone()));
                    assert!(sorts(ones.iter().map(|v| 1 - v).collect()));
                }
            }
        }
    }

    #[test]
    fn avx2_blocks_equal_the_baseline_blocks() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: only the baseline blocks run here");
            return;
        }
        for img in test_planes(40, 9, 67) {
            let padded = replicate_borders(img.as_raw(), 40, 9, 3);
            let pw = 46;
            let offsets: Vec<Vec<isize>> = (0..=3)
                .map(|r| {
                    ring_offsets(r)
                        .map(|(dx, dy)| dy * pw as isize + dx)
                        .collect()
                })
                .collect();
            for (y, x) in [(0, 0), (4, 3), (8, 8)] {
                let c = (y + 3) * pw + x + 3;
                let key = |d: &[Decision; LANES]| -> Vec<(u8, usize)> {
                    d.iter()
                        .map(|d| match d {
                            Decision::Keep(v) => (*v, 0),
                            Decision::Median(r) => (0, *r),
                        })
                        .collect()
                };
                let b = Blocks {
                    px: &padded,
                    offsets: &offsets,
                    max_r: 3,
                    k2: 9,
                    networks: Networks::new(),
                };
                let base = block_decide(&b, c);
                // SAFETY: AVX2 detected above.
                let wide = unsafe { block_decide_avx2(&b, c) };
                assert_eq!(key(&base), key(&wide), "block at ({x}, {y})");
            }
        }
    }

    #[test]
    fn parallel_rows_equal_one_thread() {
        let (_, noisy) = noisy_gray(160, 120, 0.1, 21);
        let img = DynamicImage::ImageLuma8(noisy);
        let many = improved_adaptive_median(&img, &IamfParams::default());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let one = pool.install(|| improved_adaptive_median(&img, &IamfParams::default()));
        assert_eq!(many, one);
    }

    #[test]
    fn salt_and_pepper_is_removed_to_a_bound() {
        for density in [0.05, 0.1, 0.2] {
            let (clean, noisy) = noisy_gray(120, 90, density, 31);
            let out = improved_adaptive_median(
                &DynamicImage::ImageLuma8(noisy.clone()),
                &IamfParams::default(),
            )
            .to_luma8();
            let mae = |a: &GrayImage| {
                a.pixels()
                    .zip(clean.pixels())
                    .map(|(p, q)| f64::from(p.0[0].abs_diff(q.0[0])))
                    .sum::<f64>()
                    / f64::from(a.width() * a.height())
            };
            let impulses_left = out
                .pixels()
                .zip(clean.pixels())
                .filter(|(p, q)| p.0[0].abs_diff(q.0[0]) > 40)
                .count() as f64
                / f64::from(out.width() * out.height());
            let (before, after) = (mae(&noisy), mae(&out));
            // Measured (mean absolute error against the clean image, levels): 5 %: 6.4 -> 0.15,
            // 10 %: 12.9 -> 0.32, 20 %: 25.7 -> 1.01; pixels off by more than 40 levels after:
            // 0, 0.02 %, 0.3 %.
            assert!(
                after < 0.06 * before && after < 1.5,
                "{density}: {before} -> {after}"
            );
            assert!(
                impulses_left < 0.01,
                "{density}: {impulses_left} off by > 40 left"
            );
        }
    }

    /// A reef-like blue-green texture (no brown).
    fn reef(w: u32, h: u32, seed: u64) -> RgbImage {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        RgbImage::from_fn(w, h, |x, y| {
            let t = 0.5 + 0.5 * ((x as f64 * 0.3).sin() * (y as f64 * 0.23).cos());
            let n = rng.random_range(-12.0..12.0);
            image::Rgb([
                (30.0 + 40.0 * t + n) as u8,
                (90.0 + 70.0 * t + n) as u8,
                (100.0 + 60.0 * t + n) as u8,
            ])
        })
    }

    fn fraction(v: &SedimentVerdict) -> f64 {
        v.weighted_fraction.expect("a measured frame")
    }

    /// A gray seabed of speckle and ripples seen from `dx` pixels along, at level `base`.
    fn sand(w: u32, h: u32, dx: u32, base: f32) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            let u = x + dx;
            // Speckle from a hash of the seabed position: the same sand wherever it is seen.
            let hash = (u.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)) % 97;
            let ripple = 8.0 * (u as f32 * 0.21).sin();
            image::Luma([(base + ripple + hash as f32 * 0.3 - 14.0).clamp(0.0, 255.0) as u8])
        })
    }

    /// `img` under a soft plume of `level` centred at (`cx`, `cy`), opacity up to `alpha`.
    fn plume(img: &GrayImage, cx: f32, cy: f32, level: f32, alpha: f32) -> GrayImage {
        let mut out = img.clone();
        for (x, y, px) in out.enumerate_pixels_mut() {
            let d = ((x as f32 - cx) / 120.0).hypot((y as f32 - cy) / 80.0);
            let a = (alpha * (1.5 * (1.0 - d)).clamp(0.0, 1.0)).min(alpha);
            px.0[0] = (f32::from(px.0[0]) * (1.0 - a) + level * a).round() as u8;
        }
        out
    }

    #[test]
    fn a_gray_plume_is_sediment_against_the_stream_and_the_moving_seabed_is_not() {
        let mut stream = SedimentStream::new(SedimentParams::default());
        let frame_ns = 33_333_333;
        let gray = |g: GrayImage| DynamicImage::ImageLuma8(g);
        // The first frame has nothing to compare with.
        let first = stream.classify(&gray(sand(320, 240, 0, 110.0)), 0);
        assert!(first.sediment && first.weighted_fraction.is_none());
        // The seabed slides by, the lights slowly brighten: clean.
        for k in 1..40 {
            let v = stream.classify(
                &gray(sand(320, 240, 3 * k, 110.0 + 0.2 * k as f32)),
                k as i64 * frame_ns,
            );
            assert!(!v.sediment && fraction(&v) == 0.0, "frame {k}: {v:?}");
        }
        // A plume over the upper middle: brighter and smoother there.
        let t = 40 * frame_ns;
        let seabed = sand(320, 240, 120, 118.0);
        let cloudy = plume(&seabed, 160.0, 80.0, 170.0, 0.7);
        let v = stream.classify(&gray(cloudy.clone()), t);
        assert!(v.sediment && fraction(&v) > 0.05, "{v:?}");
        // Judging the frame again gives the same verdict (its first judgement is forgotten).
        assert_eq!(stream.classify(&gray(cloudy), t), v);
        // A brighter view that keeps its texture, or a darker one, is not sediment.
        let mut lit = SedimentStream::new(SedimentParams::default());
        let mut dark = SedimentStream::new(SedimentParams::default());
        for k in 0..10 {
            lit.classify(&gray(sand(320, 240, 3 * k, 100.0)), k as i64 * frame_ns);
            dark.classify(&gray(sand(320, 240, 3 * k, 140.0)), k as i64 * frame_ns);
        }
        let brighter = lit.classify(&gray(sand(320, 240, 30, 130.0)), 10 * frame_ns);
        assert!(!brighter.sediment, "{brighter:?}");
        let rock = dark.classify(
            &gray(plume(&sand(320, 240, 30, 140.0), 160.0, 80.0, 40.0, 0.8)),
            10 * frame_ns,
        );
        assert!(!rock.sediment, "{rock:?}");
        // Frames older than the baseline's span are forgotten: after a long gap there is
        // nothing to compare with.
        let later = stream.classify(&gray(seabed), t + 6_000_000_000);
        assert!(later.sediment && later.weighted_fraction.is_none());
        // Colour frames are judged as `classify` judges them.
        let reef = DynamicImage::ImageRgb8(reef(160, 120, 1));
        assert_eq!(
            stream.classify(&reef, t + 7_000_000_000),
            classify(&reef, &SedimentParams::default())
        );
    }

    #[test]
    fn block_statistics_equal_sorting_each_block() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(12);
        let p = SedimentParams::default();
        for (w, h) in [(97usize, 61usize), (40, 40), (13, 7), (200, 90)] {
            let px: Vec<u8> = (0..w * h).map(|_| rng.random_range(0..=255u8)).collect();
            let b = block_stats(&px, w, h, &p);
            let side = p.gray_block as usize;
            assert_eq!((b.cols, b.rows), ((w / side).max(1), (h / side).max(1)));
            let mut covered = 0;
            for r in 0..b.rows {
                for c in 0..b.cols {
                    let (xs, ys) = (part(c, b.cols, w), part(r, b.rows, h));
                    let mut v: Vec<u8> = ys
                        .clone()
                        .flat_map(|y| xs.clone().map(move |x| (x, y)))
                        .map(|(x, y)| px[y * w + x])
                        .collect();
                    covered += v.len();
                    v.sort_unstable();
                    let at = |q: usize| v[q * (v.len() - 1) / 100];
                    let k = r * b.cols + c;
                    assert_eq!(
                        (b.level[k], b.gap[k]),
                        (at(50), at(50) - at(10)),
                        "{w}x{h} {r} {c}"
                    );
                }
            }
            assert_eq!(covered, w * h);
        }
        for n in 1..12usize {
            let mut v: Vec<u8> = (0..n).map(|_| rng.random_range(0..=255u8)).collect();
            let mut sorted = v.clone();
            sorted.sort_unstable();
            let expected = if n % 2 == 1 {
                f32::from(sorted[n / 2])
            } else {
                (f32::from(sorted[n / 2 - 1]) + f32::from(sorted[n / 2])) * 0.5
            };
            assert_eq!(median_u8(&mut v), expected, "{n}");
        }
    }

    #[test]
    fn a_brown_cloud_above_is_sediment_and_a_clean_reef_is_not() {
        let p = SedimentParams::default();
        let clean = reef(160, 120, 1);
        let v = classify(&DynamicImage::ImageRgb8(clean.clone()), &p);
        assert!(!v.sediment && fraction(&v) < 0.01, "{v:?}");
        // A soft brown-grey cloud over the upper middle, blended over the reef.
        let mut cloudy = clean.clone();
        for (x, y, px) in cloudy.enumerate_pixels_mut() {
            let d = ((x as f32 - 80.0) / 50.0).hypot((y as f32 - 35.0) / 30.0);
            let a = (2.0 * (1.0 - d)).clamp(0.0, 0.85);
            let brown = [150.0, 128.0, 100.0];
            px.0 = std::array::from_fn(|c| (f32::from(px.0[c]) * (1.0 - a) + brown[c] * a) as u8);
        }
        let v = classify(&DynamicImage::ImageRgb8(cloudy.clone()), &p);
        assert!(v.sediment && fraction(&v) > 0.1, "{v:?}");
        // The same cloud low in the frame weighs less.
        let flipped = image::imageops::flip_vertical(&cloudy);
        let low = classify(&DynamicImage::ImageRgb8(flipped), &p);
        assert!(fraction(&low) < fraction(&v), "{low:?} {v:?}");
        // iamf: the clean frame passes untouched, the cloudy one is filtered.
        let ip = IamfParams::default();
        let clean_img = DynamicImage::ImageRgb8(clean);
        assert_eq!(iamf(&clean_img, &ip).as_bytes(), clean_img.as_bytes());
        let cloudy_img = DynamicImage::ImageRgb8(cloudy);
        assert_eq!(
            iamf(&cloudy_img, &ip),
            improved_adaptive_median(&cloudy_img, &ip)
        );
    }

    #[test]
    fn gray_rule_flags_a_flat_haze_and_not_texture() {
        let p = SedimentParams {
            gray: GrayRule::Texture,
            ..SedimentParams::default()
        };
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(4);
        let textured =
            GrayImage::from_fn(120, 90, |_, _| image::Luma([rng.random_range(60..200u8)]));
        let v = classify(&DynamicImage::ImageLuma8(textured.clone()), &p);
        assert!(!v.sediment && fraction(&v) < 0.01, "{v:?}");
        let haze = GrayImage::from_fn(120, 90, |x, _| image::Luma([(120 + x % 3) as u8]));
        let v = classify(&DynamicImage::ImageLuma8(haze), &p);
        assert!(v.sediment && fraction(&v) > 0.99, "{v:?}");
        let always = SedimentParams {
            gray: GrayRule::AlwaysFilter,
            ..p
        };
        let img = DynamicImage::ImageLuma8(textured);
        assert!(classify(&img, &always).sediment);
        let textured_only = IamfParams {
            sediment: p,
            ..IamfParams::default()
        };
        let out = iamf(&img, &textured_only);
        assert_eq!(out.as_bytes(), img.as_bytes());
        // By default a gray frame judged alone has nothing to compare with: it is filtered.
        assert_eq!(SedimentParams::default().gray, GrayRule::Stream);
        let alone = classify(&img, &SedimentParams::default());
        assert!(alone.sediment && alone.weighted_fraction.is_none());
        assert_eq!(
            iamf(&img, &IamfParams::default()),
            improved_adaptive_median(&img, &IamfParams::default())
        );
    }

    #[test]
    fn sizes_and_types_are_kept() {
        let p = IamfParams::default();
        for img in [
            DynamicImage::ImageLuma8(GrayImage::new(7, 3)),
            DynamicImage::ImageRgb8(RgbImage::new(5, 9)),
            DynamicImage::ImageLuma8(GrayImage::new(0, 0)),
        ] {
            let out = improved_adaptive_median(&img, &p);
            assert_eq!(
                (out.width(), out.height(), out.color()),
                (img.width(), img.height(), img.color())
            );
        }
        assert_eq!(
            classify(
                &DynamicImage::ImageLuma8(GrayImage::new(0, 0)),
                &SedimentParams::default()
            )
            .weighted_fraction,
            Some(0.0)
        );
    }

    #[test]
    fn otsu_splits_two_clusters() {
        let v: Vec<f64> = (0..50)
            .map(|i| 0.01 + 0.0005 * f64::from(i))
            .chain((0..20).map(|i| 0.3 + 0.002 * f64::from(i)))
            .collect();
        let t = otsu_threshold(&v);
        assert!(t > 0.04 && t < 0.3, "{t}");
    }

    #[test]
    fn hsv_matches_the_textbook() {
        assert_eq!(hsv([255, 0, 0]), (0.0, 1.0, 1.0));
        assert_eq!(hsv([0, 255, 0]).0, 120.0);
        assert_eq!(hsv([0, 0, 255]).0, 240.0);
        assert_eq!(hsv([255, 0, 255]).0, 300.0);
        let (h, s, v) = hsv([150, 130, 110]);
        assert!(
            (h - 30.0).abs() < 1e-4
                && (s - 40.0 / 150.0).abs() < 1e-6
                && (v - 150.0 / 255.0).abs() < 1e-6
        );
        assert_eq!(hsv([90, 90, 90]), (0.0, 0.0, 90.0 / 255.0));
    }
}
