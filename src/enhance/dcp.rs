//! Dark channel prior dehazing (He, Sun & Tang, CVPR 2009 / TPAMI 2011) with the transmission
//! refined by the guided filter (He, Sun & Tang, TPAMI 2013), and its underwater variant UDCP
//! (Drews, do Nascimento, Moraes, Botelho & Campos, ICCV workshops 2013), whose dark channel
//! leaves out red (absorbed first under water).
//!
//! With intensities in [0, 1], the image model is `I = J t + A (1 - t)`. Here:
//! 1. the dark channel `D(x) = min over the patch around x of min over the channels of I`
//!    (a 15x15 patch; channels: all for DCP, green and blue for UDCP, the one for gray);
//! 2. the atmospheric (veiling) light `A`: among the brightest 0.1 % of `D` (at least one
//!    pixel; ties at the boundary taken in row order), the colour of the pixel whose channels
//!    (those of step 1) sum highest (the first in row order among equals);
//! 3. the transmission `t = 1 - omega * dark channel of I / A` (omega 0.95: a little haze
//!    kept, for depth perception);
//! 4. `t` refined by the guided filter with the image's gray level as the guide (radius 40 px,
//!    epsilon 1e-3; windows clipped at the border, as the box filter of He's code), computed
//!    as He & Sun's fast guided filter: the coefficients on 4x subsampled planes (radius 10),
//!    bilinearly upsampled (`guided_subsample` 1 gives the full-resolution filter; the
//!    transmission is smooth, so the two differ little: see the tests);
//! 5. `J = (I - A) / max(t, t0) + A` for every channel, t0 = 0.1, rounded and clamped.
//!
//! The minimum filters are separable (a square's minimum is the minimum of its rows' minima;
//! van Herk / Gil-Werman along the rows); the box filters are running sums (O(1) per pixel),
//! in `f64`; the planes are `f32`. A gray image's dark channel is filtered on its 8-bit levels
//! (the minimum commutes with the scale), its raw transmission and guide are read from
//! 256-entry tables, and the fast guided filter's output is made a row at a time as the
//! recovery needs it: the same arithmetic as the colour path's planes, without them.

use image::{DynamicImage, GrayImage, RgbImage};
use rayon::prelude::*;

/// DCP / UDCP parameters (the papers' values as defaults).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DcpParams {
    /// Side of the dark channel's patch (odd).
    pub patch: u32,
    /// Fraction of the haze removed.
    pub omega: f64,
    /// Lower bound of the transmission in the recovery.
    pub t0: f64,
    /// Fraction of the dark channel's brightest pixels the veiling light is chosen among.
    pub bright_fraction: f64,
    /// The guided filter's window radius (px; 0: no refinement) and regularisation.
    pub guided_radius: u32,
    pub guided_eps: f64,
    /// The fast guided filter's subsampling (He & Sun 2015; 1: the filter at full resolution).
    pub guided_subsample: u32,
}

impl Default for DcpParams {
    fn default() -> Self {
        Self {
            patch: 15,
            omega: 0.95,
            t0: 0.1,
            bright_fraction: 0.001,
            guided_radius: 40,
            guided_eps: 1e-3,
            guided_subsample: 4,
        }
    }
}

/// A sample the minimum filters run on: `f32` planes and 8-bit levels.
pub trait MinSample: Copy + Send + Sync {
    /// Larger than or equal to every sample (the padding).
    const TOP: Self;
    fn min2(self, other: Self) -> Self;
}

impl MinSample for f32 {
    const TOP: Self = f32::INFINITY;
    #[inline(always)]
    fn min2(self, other: Self) -> Self {
        self.min(other)
    }
}

impl MinSample for u8 {
    const TOP: Self = u8::MAX;
    #[inline(always)]
    fn min2(self, other: Self) -> Self {
        self.min(other)
    }
}

/// The minimum over `[i - r, i + r]` of `line` (clipped at the ends) for every `i`, by van
/// Herk / Gil-Werman: three comparisons per value whatever `r`. The line, padded with the
/// largest sample by `r` on either side, is cut into blocks of `k = 2r + 1`; within each block
/// a running minimum from the left (`g`) and from the right (`h`); the window starting at
/// padded index `j` spans at most two blocks, and its minimum is `min(h[j], g[j + k - 1])`.
fn min_1d<T: MinSample>(line: &[T], r: usize, g: &mut Vec<T>, h: &mut Vec<T>, out: &mut [T]) {
    let n = line.len();
    let k = 2 * r + 1;
    let len = (n + 2 * r).div_ceil(k) * k;
    // The padded line in `h`, read as `g` is written; `h` then overwritten in place (each
    // block's right-to-left minimum only reads its own block's values at or after it).
    h.clear();
    h.resize(len, T::TOP);
    h[r..r + n].copy_from_slice(line);
    g.clear();
    g.resize(len, T::TOP);
    for (gb, hb) in g.chunks_exact_mut(k).zip(h.chunks_exact_mut(k)) {
        let mut m = T::TOP;
        for (gv, &v) in gb.iter_mut().zip(hb.iter()) {
            m = m.min2(v);
            *gv = m;
        }
        let mut m = T::TOP;
        for hv in hb.iter_mut().rev() {
            m = m.min2(*hv);
            *hv = m;
        }
    }
    for (i, o) in out.iter_mut().enumerate() {
        *o = h[i].min2(g[i + k - 1]);
    }
}

/// The minimum over the `(2r + 1)²` square around each pixel (clipped at the borders):
/// rows, then columns (a square's minimum is the minimum of its rows' minima).
pub fn min_filter<T: MinSample>(px: &[T], w: usize, h: usize, r: usize) -> Vec<T> {
    let mut rows = vec![T::TOP; w * h];
    rows.par_chunks_mut(w.max(1)).enumerate().for_each_init(
        || (Vec::new(), Vec::new()),
        |(g, hh), (y, out)| min_1d(&px[y * w..(y + 1) * w], r, g, hh, out),
    );
    // Columns: each output row the element-wise minimum of its window's rows (vectorised).
    let mut out = vec![T::TOP; w * h];
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, o)| {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        o.copy_from_slice(&rows[a * w..(a + 1) * w]);
        for yy in a + 1..=b {
            for (v, &u) in o.iter_mut().zip(&rows[yy * w..(yy + 1) * w]) {
                *v = v.min2(u);
            }
        }
    });
    out
}

/// The mean over the `(2r + 1)²` square around each pixel, clipped at the borders: running
/// sums, the columns' over the window's rows updated row by row, then each row's over the
/// window's columns (O(1) per pixel).
pub fn box_mean(px: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
    let mut out = vec![0.0; w * h];
    let mut col = vec![0.0; w];
    // Rows [0, r] (clipped) for the first output row.
    for row in px.chunks_exact(w).take(r.min(h - 1) + 1) {
        for (c, &v) in col.iter_mut().zip(row) {
            *c += v;
        }
    }
    for y in 0..h {
        if y > 0 {
            if y + r < h {
                for (c, &v) in col.iter_mut().zip(&px[(y + r) * w..(y + r + 1) * w]) {
                    *c += v;
                }
            }
            if y > r {
                let gone = y - r - 1;
                for (c, &v) in col.iter_mut().zip(&px[gone * w..(gone + 1) * w]) {
                    *c -= v;
                }
            }
        }
        let rows_in = ((y + r).min(h - 1) + 1 - y.saturating_sub(r)) as f64;
        let o = &mut out[y * w..(y + 1) * w];
        let mut s: f64 = col[..=r.min(w - 1)].iter().sum();
        for x in 0..w {
            if x > 0 {
                if x + r < w {
                    s += col[x + r];
                }
                if x > r {
                    s -= col[x - r - 1];
                }
            }
            let cols_in = ((x + r).min(w - 1) + 1 - x.saturating_sub(r)) as f64;
            o[x] = s / (rows_in * cols_in);
        }
    }
    out
}

/// He's guided filter of `p` with the gray guide `guide` (both `w x h`, values in [0, 1]).
pub fn guided_filter(guide: &[f64], p: &[f64], w: usize, h: usize, r: usize, eps: f64) -> Vec<f64> {
    let (ma, mb) = guided_coefficients(guide, p, w, h, r, eps);
    (0..w * h).map(|k| ma[k] * guide[k] + mb[k]).collect()
}

/// The box means of the guided filter's linear coefficients `a` and `b` (`q = mean_a I +
/// mean_b`).
fn guided_coefficients(
    guide: &[f64],
    p: &[f64],
    w: usize,
    h: usize,
    r: usize,
    eps: f64,
) -> (Vec<f64>, Vec<f64>) {
    let mean = |v: &[f64]| box_mean(v, w, h, r);
    let prod = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).collect::<Vec<_>>();
    let (mi, mp) = (mean(guide), mean(p));
    let (mii, mip) = (mean(&prod(guide, guide)), mean(&prod(guide, p)));
    let a: Vec<f64> = (0..w * h)
        .map(|k| (mip[k] - mi[k] * mp[k]) / (mii[k] - mi[k] * mi[k] + eps))
        .collect();
    let b: Vec<f64> = (0..w * h).map(|k| mp[k] - a[k] * mi[k]).collect();
    (mean(&a), mean(&b))
}

/// The mean of each `s x s` block of a `w x h` plane whose sample `k` is `at(k)` (the last
/// blocks of a row or column cut by the border), as `f64`, summed in row order: the plane at
/// `1 / s` of its size (rounded up).
fn block_means(
    at: impl Fn(usize) -> f32 + Sync,
    w: usize,
    h: usize,
    s: usize,
) -> (Vec<f64>, usize, usize) {
    let (sw, sh) = (w.div_ceil(s), h.div_ceil(s));
    let mut out = vec![0.0; sw * sh];
    out.par_chunks_mut(sw).enumerate().for_each(|(by, row)| {
        let ys = by * s..((by + 1) * s).min(h);
        let rows = ys.len() as f64;
        for y in ys {
            for (bx, o) in row.iter_mut().enumerate() {
                let xs = bx * s..((bx + 1) * s).min(w);
                *o += (y * w + xs.start..y * w + xs.end)
                    .map(|k| f64::from(at(k)))
                    .sum::<f64>();
            }
        }
        for (bx, o) in row.iter_mut().enumerate() {
            let cols = (((bx + 1) * s).min(w) - bx * s) as f64;
            *o /= rows * cols;
        }
    });
    (out, sw, sh)
}

/// He & Sun's fast guided filter ("Fast Guided Filter", arXiv:1505.00996, 2015), row by row:
/// the linear coefficients computed on the guide and input subsampled by `s` (block means,
/// window radius `r / s`), their box means bilinearly upsampled (block centres at
/// `(i + 0.5) s`, clamped at the border), and `q = mean_a I + mean_b` at full resolution.
/// The upsampling is separable: each block row's coefficients are widened to full width once
/// (the same products and sums, in the same order, as interpolating each output pixel from
/// its four block centres), and each output row blends two of those rows.
struct FastGuided {
    w: usize,
    sh: usize,
    s: usize,
    /// Each block row's `mean_a` and `mean_b` at full width (`sh x w`).
    wide_a: Vec<f32>,
    wide_b: Vec<f32>,
}

impl FastGuided {
    /// The filter of the `w x h` input `p` with the guide `guide` (samples by index).
    fn new(
        guide: impl Fn(usize) -> f32 + Sync,
        p: impl Fn(usize) -> f32 + Sync,
        (w, h): (usize, usize),
        r: usize,
        eps: f64,
        s: usize,
    ) -> Self {
        let s = s.max(1);
        let (gi, sw, sh) = block_means(guide, w, h, s);
        let (pi, _, _) = block_means(p, w, h, s);
        let (ma, mb) = guided_coefficients(&gi, &pi, sw, sh, (r / s).max(1).min(r), eps);
        let columns: Vec<(usize, usize, f32)> = (0..w).map(|x| Self::around(x, sw, s)).collect();
        let widen = |m: &[f64]| -> Vec<f32> {
            let m: Vec<f32> = m.iter().map(|&v| v as f32).collect();
            let mut out = vec![0.0_f32; w * sh];
            out.par_chunks_mut(w.max(1))
                .enumerate()
                .for_each(|(by, row)| {
                    let src = &m[by * sw..(by + 1) * sw];
                    for (o, &(x0, x1, wx)) in row.iter_mut().zip(&columns) {
                        *o = src[x0] * (1.0 - wx) + src[x1] * wx;
                    }
                });
            out
        };
        Self {
            w,
            sh,
            s,
            wide_a: widen(&ma),
            wide_b: widen(&mb),
        }
    }

    /// The two block rows or columns (of `n`) around pixel `pos` and the second one's weight.
    fn around(pos: usize, n: usize, s: usize) -> (usize, usize, f32) {
        let f = (pos as f32 + 0.5) / s as f32 - 0.5;
        if f <= 0.0 {
            return (0, 0, 0.0);
        }
        let lo = (f.floor() as usize).min(n - 1);
        let hi = (lo + 1).min(n - 1);
        (lo, hi, f - lo as f32)
    }

    /// Row `y` of the output into `out`, `guide` the guide's row (both `w` long).
    fn row(&self, y: usize, guide: &[f32], out: &mut [f32]) {
        let w = self.w;
        let (y0, y1, wy) = Self::around(y, self.sh, self.s);
        let (a0, a1) = (
            &self.wide_a[y0 * w..(y0 + 1) * w],
            &self.wide_a[y1 * w..(y1 + 1) * w],
        );
        let (b0, b1) = (
            &self.wide_b[y0 * w..(y0 + 1) * w],
            &self.wide_b[y1 * w..(y1 + 1) * w],
        );
        let (out, guide) = (&mut out[..w], &guide[..w]);
        for x in 0..w {
            let a = a0[x] * (1.0 - wy) + a1[x] * wy;
            let b = b0[x] * (1.0 - wy) + b1[x] * wy;
            out[x] = a * guide[x] + b;
        }
    }
}

/// [`FastGuided`] on planes: the filtered plane. `s = 1` is the guided filter.
pub fn fast_guided_filter(
    guide: &[f32],
    p: &[f32],
    w: usize,
    h: usize,
    r: usize,
    eps: f64,
    s: usize,
) -> Vec<f32> {
    let filter = FastGuided::new(|k| guide[k], |k| p[k], (w, h), r, eps, s);
    let mut q = vec![0.0_f32; w * h];
    q.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, row)| {
        filter.row(y, &guide[y * w..(y + 1) * w], row);
    });
    q
}

/// The `count` brightest pixels of the dark channel: every pixel above the value of rank
/// `count`, then those at that value in row order until there are `count` (exactly `count`
/// pixels, ties at the boundary broken by position, so the choice does not depend on the
/// selection algorithm). The dark channel of an 8-bit image holds levels over 255, so the
/// value of rank `count` comes from a 256-bin histogram of the levels.
fn brightest_pixels(dark: &[f32], count: usize) -> Vec<usize> {
    let levels: Vec<u8> = dark
        .iter()
        .map(|&d| super::round_to_level(d * 255.0))
        .collect();
    brightest_levels(&levels, count)
}

/// [`brightest_pixels`] of a dark channel given as its levels.
fn brightest_levels(levels: &[u8], count: usize) -> Vec<usize> {
    let count = count.clamp(1, levels.len().max(1));
    let mut hist = [0usize; 256];
    for &l in levels {
        hist[usize::from(l)] += 1;
    }
    // The level of rank `count` from the top, and how many lie above it.
    let (mut threshold, mut above) = (0, 0);
    for l in (0..256).rev() {
        if above + hist[l] >= count {
            threshold = l;
            break;
        }
        above += hist[l];
    }
    let mut ties = count - above;
    (0..levels.len())
        .filter(|&k| {
            let l = usize::from(levels[k]);
            if l > threshold {
                true
            } else if l == threshold && ties > 0 {
                ties -= 1;
                true
            } else {
                false
            }
        })
        .collect()
}

/// Steps 1 and 2: the veiling light of `w x h` planes `channels` (values in [0, 1]) whose
/// dark channel (a `patch`-sided square) looks at the channels `used`: among the brightest
/// `bright_fraction` of the dark channel (at least one pixel), the colour of the pixel whose
/// `used` channels sum highest; every channel at least 1e-3. Shared with
/// [`super::hazelines`].
pub(crate) fn veiling_light(
    channels: &[Vec<f64>],
    used: &[usize],
    w: usize,
    h: usize,
    patch: u32,
    bright_fraction: f64,
) -> Vec<f64> {
    let pixel_min: Vec<f32> = (0..w * h)
        .map(|k| {
            used.iter()
                .map(|&c| channels[c][k] as f32)
                .fold(f32::INFINITY, f32::min)
        })
        .collect();
    let dark = min_filter(&pixel_min, w, h, patch as usize / 2);
    let count = ((bright_fraction * (w * h) as f64).ceil() as usize).clamp(1, w * h);
    let sum = |k: usize| used.iter().map(|&c| channels[c][k]).sum::<f64>();
    let brightest = brightest_pixels(&dark, count)
        .into_iter()
        .fold(None, |best: Option<usize>, k| match best {
            Some(b) if sum(b) >= sum(k) => Some(b),
            _ => Some(k),
        })
        .unwrap_or(0);
    channels.iter().map(|ch| ch[brightest].max(1e-3)).collect()
}

/// Dehaze `img` by the dark channel prior; `underwater` leaves red out of the dark channel
/// (UDCP). Gray images use their one channel.
pub fn dehaze(img: &DynamicImage, params: &DcpParams, underwater: bool) -> DynamicImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return img.clone();
    }
    let colour = img.color().has_color();
    let bytes: Vec<u8> = if colour {
        img.to_rgb8().into_raw()
    } else {
        img.to_luma8().into_raw()
    };
    let nc = if colour { 3 } else { 1 };
    // The channels the dark channel looks at.
    let used: &[usize] = match (colour, underwater) {
        (false, _) => &[0],
        (true, false) => &[0, 1, 2],
        (true, true) => &[1, 2],
    };
    let r = params.patch as usize / 2;
    // Each pixel's minimum over the used channels, each divided by `scale` (levels / 255).
    let pixel_min = |scale: [f32; 3]| -> Vec<f32> {
        let inv = scale.map(|s| 1.0 / (255.0 * s));
        let mut out = vec![0.0_f32; w * h];
        out.par_chunks_mut(w)
            .zip(bytes.par_chunks(w * nc))
            .for_each(|(o, row)| {
                for (o, px) in o.iter_mut().zip(row.chunks_exact(nc)) {
                    *o = used
                        .iter()
                        .map(|&c| f32::from(px[c]) * inv[c])
                        .fold(f32::INFINITY, f32::min);
                }
            });
        out
    };
    // A gray image's dark channel is taken on its 8-bit levels: a minimum commutes with the
    // scale 1 / 255, and the levels are what `brightest_pixels` would round the scaled plane
    // back to (`gray_levels_round_trip`). The planes below are then read from 256-entry tables
    // of the colour path's arithmetic, so both give the same bytes.
    let count = ((params.bright_fraction * (w * h) as f64).ceil() as usize).clamp(1, w * h);
    let (gray_dark, candidates) = if nc == 1 {
        let levels = min_filter(&bytes, w, h, r);
        let candidates = brightest_levels(&levels, count);
        (Some(levels), candidates)
    } else {
        let plane = min_filter(&pixel_min([1.0; 3]), w, h, r);
        (None, brightest_pixels(&plane, count))
    };
    // The veiling light: among the dark channel's brightest `bright_fraction`, the brightest
    // in the used channels (the first in row order among equals).
    let sum = |k: usize| {
        used.iter()
            .map(|&c| u32::from(bytes[k * nc + c]))
            .sum::<u32>()
    };
    let brightest = candidates
        .into_iter()
        .max_by_key(|&k| (sum(k), std::cmp::Reverse(k)))
        .unwrap_or(0);
    let veil: [f32; 3] = std::array::from_fn(|c| {
        (f32::from(bytes[brightest * nc + c.min(nc - 1)]) / 255.0).max(1e-3)
    });
    let omega = params.omega as f32;
    // The dark channel of I / A: with one channel it is the dark channel over A (the minimum
    // commutes with a positive scale), else the minima again over the scaled channels.
    // The raw transmission `1 - omega * dark(I / A)`: a gray image's from a table of its
    // dark levels, a colour image's as a plane.
    let (scale, inv0) = (1.0 / 255.0_f32, 1.0 / veil[used[0]]);
    let t_table: [f32; 256] = std::array::from_fn(|v| 1.0 - omega * ((v as f32 * scale) * inv0));
    let raw_t: Vec<f32> = match &gray_dark {
        Some(_) => Vec::new(),
        // The colour dark channel of I / A: the minima again over the scaled channels.
        None => min_filter(&pixel_min(veil), w, h, r)
            .iter()
            .map(|d| 1.0 - omega * d)
            .collect(),
    };
    let raw_at = |k: usize| match &gray_dark {
        Some(levels) => t_table[usize::from(levels[k])],
        None => raw_t[k],
    };
    // The guide: the gray level in [0, 1] (a colour image's luma).
    let guide_of = |src: &[u8], out: &mut [f32]| {
        if colour {
            for (o, px) in out.iter_mut().zip(src.chunks_exact(3)) {
                *o = (0.299 * f32::from(px[0])
                    + 0.587 * f32::from(px[1])
                    + 0.114 * f32::from(px[2]))
                    / 255.0;
            }
        } else {
            for (o, &v) in out.iter_mut().zip(src) {
                *o = f32::from(v) / 255.0;
            }
        }
    };
    let filter = (params.guided_radius > 0).then(|| {
        let (r, eps, s) = (
            params.guided_radius as usize,
            params.guided_eps,
            params.guided_subsample as usize,
        );
        if colour {
            let mut luma = vec![0.0_f32; w * h];
            luma.par_chunks_mut(w)
                .zip(bytes.par_chunks(3 * w))
                .for_each(|(o, src)| guide_of(src, o));
            FastGuided::new(|k| luma[k], |k| raw_t[k], (w, h), r, eps, s)
        } else {
            let g_table: [f32; 256] = std::array::from_fn(|v| v as f32 / 255.0);
            FastGuided::new(
                |k| g_table[usize::from(bytes[k])],
                raw_at,
                (w, h),
                r,
                eps,
                s,
            )
        }
    });
    // J = (I - A) / max(t, t0) + A, per sample, a row of `t` at a time.
    let t0 = params.t0 as f32;
    let mut out = vec![0u8; w * h * nc];
    out.par_chunks_mut(w * nc)
        .zip(bytes.par_chunks(w * nc))
        .enumerate()
        .for_each_init(
            || (vec![0.0_f32; w], vec![0.0_f32; w]),
            |(t, guide), (y, (o, src))| {
                match &filter {
                    Some(f) => {
                        guide_of(src, guide);
                        f.row(y, guide, t);
                    }
                    None => t
                        .iter_mut()
                        .enumerate()
                        .for_each(|(x, v)| *v = raw_at(y * w + x)),
                }
                for ((op, sp), &tk) in o.chunks_exact_mut(nc).zip(src.chunks_exact(nc)).zip(&*t) {
                    let inv = 1.0 / tk.max(t0);
                    for c in 0..nc {
                        let a = veil[c] * 255.0;
                        op[c] = super::round_to_level((f32::from(sp[c]) - a) * inv + a);
                    }
                }
            },
        );
    if colour {
        RgbImage::from_raw(w as u32, h as u32, out).map_or_else(|| img.clone(), Into::into)
    } else {
        GrayImage::from_raw(w as u32, h as u32, out).map_or_else(|| img.clone(), Into::into)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plane(w: usize, h: usize) -> Vec<f64> {
        (0..w * h)
            .map(|k| ((k * 2_654_435_761) % 1000) as f64 / 1000.0)
            .collect()
    }

    #[test]
    fn min_and_box_filters_equal_their_definitions() {
        let (w, h) = (23, 17);
        let p = plane(w, h);
        let p32: Vec<f32> = p.iter().map(|&v| v as f32).collect();
        for r in [0, 1, 3, 12] {
            let (fast_min, fast_mean) = (min_filter(&p32, w, h, r), box_mean(&p, w, h, r));
            for y in 0..h {
                for x in 0..w {
                    let (mut m, mut s, mut n) = (f64::INFINITY, 0.0, 0);
                    for yy in y.saturating_sub(r)..=(y + r).min(h - 1) {
                        for xx in x.saturating_sub(r)..=(x + r).min(w - 1) {
                            m = m.min(p[yy * w + xx]);
                            s += p[yy * w + xx];
                            n += 1;
                        }
                    }
                    assert_eq!(fast_min[y * w + x], m as f32, "r {r} ({x}, {y})");
                    assert!((fast_mean[y * w + x] - s / n as f64).abs() < 1e-12);
                }
            }
        }
    }

    /// The guided filter of an image by itself with a tiny epsilon keeps it (it is locally
    /// linear in its guide with slope 1); a constant input stays constant.
    #[test]
    fn guided_filter_keeps_its_guide_and_constants() {
        let (w, h) = (30, 20);
        let g = plane(w, h);
        let q = guided_filter(&g, &g, w, h, 4, 1e-9);
        assert!(g.iter().zip(&q).all(|(a, b)| (a - b).abs() < 1e-5));
        let c = vec![0.3; w * h];
        let q = guided_filter(&g, &c, w, h, 4, 1e-3);
        assert!(q.iter().all(|v| (v - 0.3).abs() < 1e-12));
    }

    /// The fast guided filter with no subsampling is the guided filter; with subsampling it
    /// stays close to it on a smooth input (a transmission-like ramp with a step) and exact on
    /// constants; sizes that the factor does not divide work.
    #[test]
    fn fast_guided_filter_against_the_full_one() {
        for (w, h) in [(64, 48), (67, 45)] {
            let g = plane(w, h);
            let p: Vec<f64> = (0..w * h)
                .map(|k| {
                    0.3 + 0.4 * (k % w) as f64 / w as f64 + if k / w > h / 2 { 0.1 } else { 0.0 }
                })
                .collect();
            let (g32, p32): (Vec<f32>, Vec<f32>) = (
                g.iter().map(|&v| v as f32).collect(),
                p.iter().map(|&v| v as f32).collect(),
            );
            let full = guided_filter(&g, &p, w, h, 8, 1e-3);
            let same = fast_guided_filter(&g32, &p32, w, h, 8, 1e-3, 1);
            let worst = full
                .iter()
                .zip(&same)
                .map(|(a, b)| (a - f64::from(*b)).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-5, "{w}x{h}: s = 1 off by {worst}");
            let fast = fast_guided_filter(&g32, &p32, w, h, 8, 1e-3, 4);
            let mean_err = full
                .iter()
                .zip(&fast)
                .map(|(a, b)| (a - f64::from(*b)).abs())
                .sum::<f64>()
                / (w * h) as f64;
            assert!(
                mean_err < 0.02,
                "{w}x{h}: s = 4 off by {mean_err} on average"
            );
            let c = vec![0.3_f32; w * h];
            let q = fast_guided_filter(&g32, &c, w, h, 8, 1e-3, 4);
            assert!(q.iter().all(|v| (v - 0.3).abs() < 1e-5));
        }
    }

    /// The histogram's selection equals a sort's: the `count` largest, ties at the boundary
    /// in row order.
    #[test]
    fn gray_levels_round_trip() {
        // The gray path's dark channel on levels equals the scaled plane's, rounded back.
        let inv = 1.0 / (255.0 * 1.0_f32);
        for v in 0..=255u8 {
            assert_eq!(super::super::round_to_level(f32::from(v) * inv * 255.0), v);
        }
        let px: Vec<u8> = (0..57 * 31)
            .map(|k| ((k * 37 + k / 7) % 256) as u8)
            .collect();
        let scaled: Vec<f32> = px.iter().map(|&v| f32::from(v) * inv).collect();
        let (levels, plane) = (min_filter(&px, 57, 31, 7), min_filter(&scaled, 57, 31, 7));
        for (&l, &p) in levels.iter().zip(&plane) {
            assert_eq!(f32::from(l) * inv, p);
        }
        assert_eq!(brightest_levels(&levels, 40), brightest_pixels(&plane, 40));
    }

    #[test]
    fn brightest_pixels_are_the_sorted_top() {
        let dark: Vec<f32> = (0..5000)
            .map(|k| ((k * 2_654_435_761_usize) % 256) as f32 * (1.0 / 255.0))
            .collect();
        for count in [1, 5, 19, 20, 21, 500, 4999, 5000] {
            let mut order: Vec<usize> = (0..dark.len()).collect();
            // Stable: by value descending, then by position.
            order.sort_by(|&a, &b| dark[b].total_cmp(&dark[a]).then(a.cmp(&b)));
            let mut expected = order[..count].to_vec();
            expected.sort_unstable();
            assert_eq!(brightest_pixels(&dark, count), expected, "count {count}");
        }
    }

    /// A scene `J` behind a known haze: uniform transmission 0.6 and veiling light
    /// (0.2, 0.6, 0.8) (blue-green water). The scene has dark pixels in every patch, borders
    /// included (so the prior holds), and a patch of open water (the veil alone). The recovery finds the veil and undoes the
    /// haze to within a few levels on the scene.
    #[test]
    fn a_gray_image_dehazes_as_its_colour_copy() {
        // The gray path (dark levels, tables, rows) against the colour path on the same image
        // with three equal channels: the same dark channel and veil, and a transmission and
        // guide that differ only by rounding.
        let gray = crate::enhance::clahe::tests::test_image(97, 73);
        let rgb = RgbImage::from_fn(97, 73, |x, y| {
            let v = gray.get_pixel(x, y).0[0];
            image::Rgb([v, v, v])
        });
        for params in [
            DcpParams::default(),
            DcpParams {
                guided_radius: 0,
                ..DcpParams::default()
            },
            DcpParams {
                guided_subsample: 1,
                guided_radius: 8,
                ..DcpParams::default()
            },
        ] {
            let a = dehaze(&DynamicImage::ImageLuma8(gray.clone()), &params, false).to_luma8();
            let b = dehaze(&DynamicImage::ImageRgb8(rgb.clone()), &params, false).to_rgb8();
            let mut worst = 0;
            for (p, q) in a.pixels().zip(b.pixels()) {
                assert!(q.0[0] == q.0[1] && q.0[1] == q.0[2]);
                worst = worst.max(p.0[0].abs_diff(q.0[0]));
            }
            // (The colour path scales by 1 / (255 A), the gray one by 1 / 255 then 1 / A.)
            assert!(worst <= 1, "{params:?}: {worst} levels apart");
        }
    }

    #[test]
    fn dcp_undoes_a_known_haze() {
        // Sides of 4k + 1, so the border rows and columns hold dark pixels too.
        let (w, h) = (65, 49);
        let veil = [0.2, 0.6, 0.8];
        let t = 0.6;
        let scene = |x: usize, y: usize, c: usize| -> f64 {
            // A dark pixel every 4 px in each direction, texture elsewhere.
            if x.is_multiple_of(4) && y.is_multiple_of(4) {
                0.0
            } else {
                0.3 + 0.4 * (((x * 7 + y * 3 + c * 11) % 10) as f64 / 10.0)
            }
        };
        let hazy = RgbImage::from_fn(w as u32, h as u32, |x, y| {
            let (x, y) = (x as usize, y as usize);
            image::Rgb(std::array::from_fn(|c| {
                // The top-left 16x16 is the open water: pure veil.
                let i = if x < 16 && y < 16 {
                    veil[c]
                } else {
                    scene(x, y, c) * t + veil[c] * (1.0 - t)
                };
                (i * 255.0).round() as u8
            }))
        });
        let params = DcpParams {
            omega: 1.0,
            guided_radius: 0,
            patch: 5,
            ..DcpParams::default()
        };
        let out = dehaze(&DynamicImage::ImageRgb8(hazy), &params, false).to_rgb8();
        let mut worst = 0.0_f64;
        for y in 20..h - 4 {
            for x in 20..w - 4 {
                for c in 0..3 {
                    let expected = scene(x, y, c) * 255.0;
                    worst = worst
                        .max((f64::from(out.get_pixel(x as u32, y as u32).0[c]) - expected).abs());
                }
            }
        }
        assert!(worst <= 3.0, "worst {worst} levels off");
    }

    #[test]
    fn outputs_keep_size_and_type() {
        let gray = DynamicImage::ImageLuma8(GrayImage::from_fn(33, 21, |x, y| {
            image::Luma([(x * 5 + y) as u8])
        }));
        let out = dehaze(&gray, &DcpParams::default(), false);
        assert_eq!(
            (out.width(), out.height(), out.color()),
            (33, 21, image::ColorType::L8)
        );
        let rgb = DynamicImage::ImageRgb8(RgbImage::from_fn(33, 21, |x, y| {
            image::Rgb([x as u8, (y * 9) as u8, 200])
        }));
        for underwater in [false, true] {
            let out = dehaze(&rgb, &DcpParams::default(), underwater);
            assert_eq!(
                (out.width(), out.height(), out.color()),
                (33, 21, image::ColorType::Rgb8)
            );
        }
    }
}
