//! Median filters: the square median of OpenCV's `medianBlur` (3x3 or 5x5, borders
//! replicated) and the adaptive median filter of Gonzalez & Woods (Digital Image Processing,
//! 3rd ed., sec. 5.3.3): per pixel the window grows from 3x3 until its median is no impulse
//! (`min < median < max`) or the window reaches `max_window`; the pixel keeps its value when
//! it is no impulse itself (`min < z < max`), else takes the median (at the largest window,
//! the median either way). Colour images are filtered per channel.

use image::{DynamicImage, GrayImage, RgbImage};
use rayon::prelude::*;

/// The square median's window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MedianParams {
    /// Side of the window: 3 or 5 (the papers use 3; OpenCV's fast 8-bit sizes).
    pub ksize: u32,
}

impl Default for MedianParams {
    fn default() -> Self {
        Self { ksize: 3 }
    }
}

/// The adaptive median's largest window.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdaptiveMedianParams {
    /// Largest side of the window (odd, at least 3): 7 as in Gonzalez & Woods' example.
    pub max_window: u32,
}

impl Default for AdaptiveMedianParams {
    fn default() -> Self {
        Self { max_window: 7 }
    }
}

/// Errors of the median filters.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MedianError {
    #[error("median window {ksize}: 3 or 5")]
    Window { ksize: u32 },
    #[error("adaptive median window {max_window}: odd and at least 3")]
    AdaptiveWindow { max_window: u32 },
}

/// The window of radius `r` around `(x, y)` of channel `ch` of an image with `c` interleaved
/// channels, borders replicated, into `buf`.
fn window(
    px: &[u8],
    (w, h, c): (usize, usize, usize),
    x: usize,
    y: usize,
    ch: usize,
    r: usize,
    buf: &mut Vec<u8>,
) {
    buf.clear();
    for dy in 0..=2 * r {
        let yy = (y + dy).saturating_sub(r).min(h - 1);
        let row = &px[yy * w * c..(yy + 1) * w * c];
        for dx in 0..=2 * r {
            buf.push(row[(x + dx).saturating_sub(r).min(w - 1) * c + ch]);
        }
    }
}

/// The median of a window of odd length (at most 49 values).
fn median_of(buf: &mut [u8]) -> u8 {
    let k = buf.len() / 2;
    *buf.select_nth_unstable(k).1
}

/// Bytes per block of the 5x5 selection: one AVX2 register, two SSE2 ones.
const BLOCK: usize = 32;

/// Every row of an image with `c` interleaved channels extended by `r` replicated pixels on
/// either side and `BLOCK` spare bytes at the end (so that whole blocks can be read).
fn padded_rows(px: &[u8], w: usize, h: usize, c: usize, r: usize) -> Vec<Vec<u8>> {
    (0..h)
        .map(|y| {
            let row = &px[y * w * c..(y + 1) * w * c];
            let mut out = vec![0u8; (w + 2 * r) * c + BLOCK];
            out[r * c..(r + w) * c].copy_from_slice(row);
            for i in 0..r {
                out.copy_within(r * c..(r + 1) * c, i * c);
                out.copy_within((r + w - 1) * c..(r + w) * c, (r + w + i) * c);
            }
            out
        })
        .collect()
}

/// Rows per parallel task: enough work per task that rayon's overhead does not show.
const ROWS_PER_TASK: usize = 16;

#[inline(always)]
fn sort2(a: &mut u8, b: &mut u8) {
    let (lo, hi) = ((*a).min(*b), (*a).max(*b));
    *a = lo;
    *b = hi;
}

/// `v` from 0, `c` and `2c` on, `n` long each (a window's three columns).
#[inline(always)]
fn shifted(v: &[u8], n: usize, c: usize) -> [&[u8]; 3] {
    [&v[..n], &v[c..c + n], &v[2 * c..2 * c + n]]
}

#[inline(always)]
fn med3(a: u8, b: u8, c: u8) -> u8 {
    a.min(b).max(a.max(b).min(c))
}

/// One output row of the 3x3 median from the rows above, at and below it (`out.len()` samples
/// each, not padded): each column's three values sorted once (shared by the three windows
/// that hold it), then per pixel the median of nine is the median of the largest of the three
/// lows, the median of the three middles and the smallest of the three highs (Paeth's
/// method), all in loops over the row that the compiler vectorises.
#[inline(always)]
fn median3_row(rows: [&[u8]; 3], c: usize, out: &mut [u8], cols: &mut [Vec<u8>; 3]) {
    let n = out.len();
    let len = n + 2 * c;
    let [lo, md, hi] = cols;
    for v in [&mut *lo, &mut *md, &mut *hi] {
        v.resize(len, 0);
    }
    // The rows are not padded: the border columns repeat the first and last pixel's.
    let (r0, r1, r2) = (&rows[0][..n], &rows[1][..n], &rows[2][..n]);
    {
        let (lo, md, hi) = (&mut lo[c..c + n], &mut md[c..c + n], &mut hi[c..c + n]);
        for j in 0..n {
            let (mut a, mut b, mut d) = (r0[j], r1[j], r2[j]);
            sort2(&mut a, &mut b);
            sort2(&mut b, &mut d);
            sort2(&mut a, &mut b);
            lo[j] = a;
            md[j] = b;
            hi[j] = d;
        }
    }
    for v in [&mut *lo, &mut *md, &mut *hi] {
        v.copy_within(c..2 * c, 0);
        v.copy_within(n..n + c, n + c);
    }
    let (lo, md, hi) = (&lo[..], &md[..], &hi[..]);
    let ([l0, l1, l2], [m0, m1, m2], [h0, h1, h2]) =
        (shifted(lo, n, c), shifted(md, n, c), shifted(hi, n, c));
    for j in 0..n {
        let a = l0[j].max(l1[j]).max(l2[j]);
        let b = med3(m0[j], m1[j], m2[j]);
        let d = h0[j].min(h1[j]).min(h2[j]);
        out[j] = med3(a, b, d);
    }
}

#[inline(always)]
fn sort2_block(v: &mut [[u8; BLOCK]; 14], i: usize, j: usize) {
    debug_assert!(i < j);
    let (head, tail) = v.split_at_mut(j);
    for (a, b) in head[i].iter_mut().zip(tail[0].iter_mut()) {
        sort2(a, b);
    }
}

/// Forgetful selection's round `i` over `v[i..14]`: the smallest value to `v[i]` and the
/// largest to `v[13]`, both to be dropped.
#[inline(always)]
fn drop_extremes(v: &mut [[u8; BLOCK]; 14], i: usize) {
    for j in i + 1..14 {
        sort2_block(v, i, j);
    }
    for j in i + 1..13 {
        sort2_block(v, j, 13);
    }
}

/// One output row of the 5x5 median, `BLOCK` bytes at a time, by forgetful selection
/// (Paeth): of the first 14 values the smallest and largest cannot be the median of 25 and
/// are dropped, the next value joins, and so on until one remains (168 compare-exchanges,
/// every index a constant once the rounds are unrolled).
#[inline(always)]
fn median5_row(rows: [&[u8]; 5], c: usize, out: &mut [u8]) {
    let mut start = 0;
    while start < out.len() {
        let v = median5_block(rows, c, start);
        let end = (start + BLOCK).min(out.len());
        out[start..end].copy_from_slice(&v[..end - start]);
        start = end;
    }
}

/// The 5x5 medians of the `BLOCK` samples from `start` on (rows padded by 2 pixels).
#[inline(always)]
fn median5_block(rows: [&[u8]; 5], c: usize, start: usize) -> [u8; BLOCK] {
    let load = |k: usize| -> [u8; BLOCK] {
        let o = start + (k % 5) * c;
        let mut b = [0u8; BLOCK];
        b.copy_from_slice(&rows[k / 5][o..o + BLOCK]);
        b
    };
    let mut v: [[u8; BLOCK]; 14] = std::array::from_fn(load);
    macro_rules! rounds {
        ($($i:literal)*) => {$(
            drop_extremes(&mut v, $i);
            v[13] = load(14 + $i);
        )*};
    }
    rounds!(0 1 2 3 4 5 6 7 8 9 10);
    drop_extremes(&mut v, 11);
    v[12]
}

/// The 5x5 minima and maxima of the `BLOCK` samples from `start` on (rows padded by 2).
#[inline(always)]
fn extremes5_block(rows: [&[u8]; 5], c: usize, start: usize) -> ([u8; BLOCK], [u8; BLOCK]) {
    let (mut lo, mut hi) = ([u8::MAX; BLOCK], [u8::MIN; BLOCK]);
    for row in rows {
        for dx in 0..5 {
            let o = start + dx * c;
            for ((l, u), &v) in lo.iter_mut().zip(hi.iter_mut()).zip(&row[o..o + BLOCK]) {
                *l = (*l).min(v);
                *u = (*u).max(v);
            }
        }
    }
    (lo, hi)
}

/// The 5x5 median, minimum and maximum of a block, built for AVX2 where the CPU has it.
fn stage5_block(rows: [&[u8]; 5], c: usize, start: usize) -> [[u8; BLOCK]; 3] {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `stage5_block_avx2` needs only AVX2, detected just above.
            return unsafe { stage5_block_avx2(rows, c, start) };
        }
    }
    stage5_block_baseline(rows, c, start)
}

#[inline(always)]
fn stage5_block_baseline(rows: [&[u8]; 5], c: usize, start: usize) -> [[u8; BLOCK]; 3] {
    let (lo, hi) = extremes5_block(rows, c, start);
    [median5_block(rows, c, start), lo, hi]
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn stage5_block_avx2(rows: [&[u8]; 5], c: usize, start: usize) -> [[u8; BLOCK]; 3] {
    stage5_block_baseline(rows, c, start)
}

fn median3_row_dispatch(rows: [&[u8]; 3], c: usize, out: &mut [u8], cols: &mut [Vec<u8>; 3]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `median3_row_avx2` needs only AVX2, detected just above.
            unsafe { median3_row_avx2(rows, c, out, cols) };
            return;
        }
    }
    median3_row(rows, c, out, cols);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn median3_row_avx2(rows: [&[u8]; 3], c: usize, out: &mut [u8], cols: &mut [Vec<u8>; 3]) {
    median3_row(rows, c, out, cols);
}

fn median5_row_dispatch(rows: [&[u8]; 5], c: usize, out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `median5_row_avx2` needs only AVX2, detected just above.
            unsafe { median5_row_avx2(rows, c, out) };
            return;
        }
    }
    median5_row(rows, c, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn median5_row_avx2(rows: [&[u8]; 5], c: usize, out: &mut [u8]) {
    median5_row(rows, c, out);
}

/// The square median (radius 1 or 2) of an image of `w x h` pixels with `c` interleaved
/// channels, each channel alone, rows in parallel.
fn median_interleaved(px: &[u8], w: usize, h: usize, c: usize, r: usize) -> Vec<u8> {
    let n = (w * c).max(1);
    // The 3x3 median reads the rows as they are; the 5x5 one reads whole blocks of padded rows.
    let padded = if r == 1 {
        Vec::new()
    } else {
        padded_rows(px, w, h, c, r)
    };
    let row_at = |y: usize, dy: usize| {
        let yy = (y + dy).saturating_sub(r).min(h - 1);
        if r == 1 {
            &px[yy * n..(yy + 1) * n]
        } else {
            padded[yy].as_slice()
        }
    };
    let mut out = vec![0u8; w * h * c];
    out.par_chunks_mut(n * ROWS_PER_TASK)
        .enumerate()
        .for_each_init(
            || [Vec::new(), Vec::new(), Vec::new()],
            |cols, (t, rows)| {
                for (k, row) in rows.chunks_mut(n).enumerate() {
                    let y = t * ROWS_PER_TASK + k;
                    if r == 1 {
                        let rows = [row_at(y, 0), row_at(y, 1), row_at(y, 2)];
                        median3_row_dispatch(rows, c, row, cols);
                    } else {
                        let rows = [0, 1, 2, 3, 4].map(|dy| row_at(y, dy));
                        median5_row_dispatch(rows, c, row);
                    }
                }
            },
        );
    out
}

/// The 3x3 minimum and maximum of every sample of a row of `lo.len()` samples from the rows
/// above, at and below it (padded by 2 pixels); `scratch` holds the column extremes.
fn extremes3_row(
    rows: [&[u8]; 3],
    c: usize,
    lo: &mut [u8],
    hi: &mut [u8],
    scratch: &mut [Vec<u8>; 3],
) {
    let n = lo.len();
    let len = n + 2 * c;
    let [cmin, cmax, _] = scratch;
    cmin.clear();
    cmin.resize(len, u8::MAX);
    cmax.clear();
    cmax.resize(len, u8::MIN);
    for row in rows {
        for ((a, b), &v) in cmin.iter_mut().zip(cmax.iter_mut()).zip(&row[c..c + len]) {
            *a = (*a).min(v);
            *b = (*b).max(v);
        }
    }
    let ([l0, l1, l2], [h0, h1, h2]) = (shifted(cmin, n, c), shifted(cmax, n, c));
    for j in 0..n {
        lo[j] = l0[j].min(l1[j]).min(l2[j]);
        hi[j] = h0[j].max(h1[j]).max(h2[j]);
    }
}

/// Gonzalez & Woods' stage B once the window's median is no impulse: the pixel itself where it
/// is no impulse either, else the median.
#[inline]
fn stage_b(z: u8, lo: u8, med: u8, hi: u8) -> u8 {
    if lo < z && z < hi { z } else { med }
}

/// The adaptive median of an image with `c` interleaved channels, rows in parallel. Per row
/// the 3x3 stage for every sample at once from the fast 3x3 median and extremes; where some
/// sample's 3x3 median is an impulse (`min == median` or `median == max`: flat or saturated
/// patches) the row's 5x5 median and extremes follow the same way; only the samples whose
/// 5x5 median is an impulse too grow further, one at a time.
fn adaptive_interleaved(px: &[u8], w: usize, h: usize, c: usize, max_r: usize) -> Vec<u8> {
    let n = (w * c).max(1);
    let padded = padded_rows(px, w, h, c, 2);
    let row_at = |y: usize, dy: usize| padded[(y + dy).saturating_sub(2).min(h - 1)].as_slice();
    let raw_at = |y: usize, dy: usize| {
        let yy = (y + dy).saturating_sub(1).min(h - 1);
        &px[yy * n..(yy + 1) * n]
    };
    let mut out = vec![0u8; w * h * c];
    out.par_chunks_mut(n * ROWS_PER_TASK)
        .enumerate()
        .for_each_init(
            || {
                let cols = [Vec::new(), Vec::new(), Vec::new()];
                (cols, [vec![0u8; n], vec![0u8; n], vec![0u8; n]], Vec::new())
            },
            |(cols, [med, lo, hi], buf), (t, rows)| {
                for (k, row) in rows.chunks_mut(n).enumerate() {
                    let y = t * ROWS_PER_TASK + k;
                    let src = &px[y * n..(y + 1) * n];
                    median3_row_dispatch([raw_at(y, 0), raw_at(y, 1), raw_at(y, 2)], c, med, cols);
                    extremes3_row([row_at(y, 1), row_at(y, 2), row_at(y, 3)], c, lo, hi, cols);
                    let mut grow = false;
                    for j in 0..n {
                        let ok = lo[j] < med[j] && med[j] < hi[j];
                        row[j] = if ok {
                            stage_b(src[j], lo[j], med[j], hi[j])
                        } else {
                            med[j]
                        };
                        grow |= !ok;
                    }
                    if !grow || max_r < 2 {
                        continue;
                    }
                    // Block by block where some sample's 3x3 median is an impulse: the 5x5 stage.
                    let rows5 = [0, 1, 2, 3, 4].map(|dy| row_at(y, dy));
                    for b0 in (0..n).step_by(BLOCK) {
                        let b1 = (b0 + BLOCK).min(n);
                        let grows = |j: usize| !(lo[j] < med[j] && med[j] < hi[j]);
                        if !(b0..b1).any(grows) {
                            continue;
                        }
                        let [m5, l5, h5] = stage5_block(rows5, c, b0);
                        for j in (b0..b1).filter(|&j| grows(j)) {
                            let (z, i) = (src[j], j - b0);
                            if l5[i] < m5[i] && m5[i] < h5[i] {
                                row[j] = stage_b(z, l5[i], m5[i], h5[i]);
                                continue;
                            }
                            row[j] = m5[i];
                            let (x, ch) = (j / c, j % c);
                            for r in 3..=max_r {
                                window(px, (w, h, c), x, y, ch, r, buf);
                                let (l, u) = buf
                                    .iter()
                                    .fold((u8::MAX, u8::MIN), |(a, b), &v| (a.min(v), b.max(v)));
                                let m = median_of(buf);
                                row[j] = m;
                                if l < m && m < u {
                                    row[j] = stage_b(z, l, m, u);
                                    break;
                                }
                            }
                        }
                    }
                }
            },
        );
    out
}

/// A filter of interleaved samples applied to a gray or colour image (other layouts as RGB).
fn interleaved(
    img: &DynamicImage,
    f: impl Fn(&[u8], usize, usize, usize) -> Vec<u8>,
) -> DynamicImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return img.clone();
    }
    match img {
        DynamicImage::ImageLuma8(g) => {
            GrayImage::from_raw(w as u32, h as u32, f(g.as_raw(), w, h, 1))
                .map_or_else(|| img.clone(), Into::into)
        }
        DynamicImage::ImageRgb8(rgb) => {
            RgbImage::from_raw(w as u32, h as u32, f(rgb.as_raw(), w, h, 3))
                .map_or_else(|| img.clone(), Into::into)
        }
        _ if img.color().has_color() => interleaved(&DynamicImage::ImageRgb8(img.to_rgb8()), f),
        _ => interleaved(&DynamicImage::ImageLuma8(img.to_luma8()), f),
    }
}

/// Apply a plane filter to every channel of a gray or colour image (other layouts as RGB).
pub(crate) fn per_channel(
    img: &DynamicImage,
    f: impl Fn(&[u8], usize, usize) -> Vec<u8>,
) -> DynamicImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 {
        return img.clone();
    }
    if !img.color().has_color() {
        let g = img.to_luma8();
        let out = f(g.as_raw(), w, h);
        return GrayImage::from_raw(w as u32, h as u32, out)
            .map_or_else(|| img.clone(), Into::into);
    }
    let rgb = img.to_rgb8();
    let planes: Vec<Vec<u8>> = (0..3)
        .map(|c| {
            let plane: Vec<u8> = rgb.pixels().map(|p| p.0[c]).collect();
            f(&plane, w, h)
        })
        .collect();
    let out: Vec<u8> = (0..w * h)
        .flat_map(|i| [planes[0][i], planes[1][i], planes[2][i]])
        .collect();
    RgbImage::from_raw(w as u32, h as u32, out).map_or_else(|| img.clone(), Into::into)
}

/// The square median (`medianBlur`), per channel.
///
/// # Errors
/// A window other than 3 or 5.
pub fn median(img: &DynamicImage, params: &MedianParams) -> Result<DynamicImage, MedianError> {
    if !matches!(params.ksize, 3 | 5) {
        return Err(MedianError::Window {
            ksize: params.ksize,
        });
    }
    let r = params.ksize as usize / 2;
    Ok(interleaved(img, |px, w, h, c| {
        median_interleaved(px, w, h, c, r)
    }))
}

/// The adaptive median filter, per channel.
///
/// # Errors
/// A largest window that is even or below 3.
pub fn adaptive_median(
    img: &DynamicImage,
    params: &AdaptiveMedianParams,
) -> Result<DynamicImage, MedianError> {
    if params.max_window < 3 || params.max_window.is_multiple_of(2) {
        return Err(MedianError::AdaptiveWindow {
            max_window: params.max_window,
        });
    }
    let max_r = params.max_window as usize / 2;
    Ok(interleaved(img, |px, w, h, c| {
        adaptive_interleaved(px, w, h, c, max_r)
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn noise_image(w: u32, h: u32, seed: u64) -> GrayImage {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        GrayImage::from_fn(w, h, |_, _| image::Luma([rng.random_range(0..=255u8)]))
    }

    fn channel(rgb: &RgbImage, c: usize) -> GrayImage {
        GrayImage::from_fn(rgb.width(), rgb.height(), |x, y| {
            image::Luma([rgb.get_pixel(x, y).0[c]])
        })
    }

    /// The adaptive median by its definition (Gonzalez & Woods' stages A and B per pixel).
    fn slow_adaptive(img: &GrayImage, max_r: i64) -> GrayImage {
        GrayImage::from_fn(img.width(), img.height(), |x, y| {
            let z = img.get_pixel(x, y).0[0];
            let mut value = z;
            for r in 1..=max_r {
                let v = sorted_window(img, x, y, r);
                let (lo, med, hi) = (v[0], v[v.len() / 2], v[v.len() - 1]);
                value = med;
                if lo < med && med < hi {
                    if lo < z && z < hi {
                        value = z;
                    }
                    break;
                }
            }
            image::Luma([value])
        })
    }

    /// Noise over flat patches and saturated spots: windows grow to every size.
    fn patchy_image(w: u32, h: u32, seed: u64) -> GrayImage {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(seed);
        GrayImage::from_fn(w, h, |x, y| {
            let v = if (x / 9 + y / 7) % 3 == 0 {
                100
            } else {
                rng.random_range(0..=255u8)
            };
            let impulse = rng.random_range(0..10u8);
            image::Luma([match impulse {
                0 => 0,
                1 => 255,
                _ => v,
            }])
        })
    }

    #[test]
    fn adaptive_median_equals_the_definition() {
        for (w, h, seed) in [(1, 1, 1), (3, 8, 2), (70, 23, 3)] {
            let img = patchy_image(w, h, seed);
            for max_window in [3, 5, 7] {
                let fast = adaptive_median(
                    &DynamicImage::ImageLuma8(img.clone()),
                    &AdaptiveMedianParams { max_window },
                )
                .unwrap()
                .to_luma8();
                let slow = slow_adaptive(&img, i64::from(max_window / 2));
                assert_eq!(fast, slow, "{w}x{h} max {max_window}");
            }
        }
        let rgb = RgbImage::from_fn(41, 13, |x, y| {
            let (a, b, c) = (
                patchy_image(41, 13, 4).get_pixel(x, y).0[0],
                patchy_image(41, 13, 5).get_pixel(x, y).0[0],
                patchy_image(41, 13, 6).get_pixel(x, y).0[0],
            );
            image::Rgb([a, b, c])
        });
        let out = adaptive_median(
            &DynamicImage::ImageRgb8(rgb.clone()),
            &AdaptiveMedianParams::default(),
        )
        .unwrap()
        .to_rgb8();
        for c in 0..3 {
            let expected = slow_adaptive(&channel(&rgb, c), 3);
            assert!(
                out.enumerate_pixels()
                    .all(|(x, y, p)| p.0[c] == expected.get_pixel(x, y).0[0]),
                "channel {c}"
            );
        }
    }

    /// The AVX2 builds of the row kernels give the baseline's bytes.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_rows_equal_the_baseline_rows() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: only the baseline rows run here");
            return;
        }
        let img = noise_image(101, 5, 9);
        let padded = padded_rows(img.as_raw(), 101, 5, 1, 2);
        let rows: Vec<&[u8]> = padded.iter().map(Vec::as_slice).collect();
        let (mut a, mut b) = (vec![0u8; 101], vec![0u8; 101]);
        median5_row([rows[0], rows[1], rows[2], rows[3], rows[4]], 1, &mut a);
        // SAFETY: AVX2 detected above.
        unsafe { median5_row_avx2([rows[0], rows[1], rows[2], rows[3], rows[4]], 1, &mut b) };
        assert_eq!(a, b);
        let five = [rows[0], rows[1], rows[2], rows[3], rows[4]];
        for start in [0, 33, 101 - 1] {
            // SAFETY: AVX2 detected above.
            let wide = unsafe { stage5_block_avx2(five, 1, start) };
            assert_eq!(
                stage5_block_baseline(five, 1, start),
                wide,
                "block at {start}"
            );
        }
        let mut cols = [Vec::new(), Vec::new(), Vec::new()];
        let raw: Vec<&[u8]> = img.as_raw().chunks(101).collect();
        median3_row([raw[0], raw[1], raw[2]], 1, &mut a, &mut cols);
        // SAFETY: AVX2 detected above.
        unsafe { median3_row_avx2([raw[0], raw[1], raw[2]], 1, &mut b, &mut cols) };
        assert_eq!(a, b);
    }

    /// The median by its definition: the window's values with the borders replicated, sorted,
    /// the middle one.
    fn slow_median(img: &GrayImage, r: i64) -> GrayImage {
        GrayImage::from_fn(img.width(), img.height(), |x, y| {
            let v = sorted_window(img, x, y, r);
            image::Luma([v[v.len() / 2]])
        })
    }

    /// The values of the window of radius `r` around `(x, y)`, borders replicated, sorted.
    fn sorted_window(img: &GrayImage, x: u32, y: u32, r: i64) -> Vec<u8> {
        let (w, h) = (i64::from(img.width()), i64::from(img.height()));
        let mut v = Vec::new();
        for dy in -r..=r {
            for dx in -r..=r {
                let xx = (i64::from(x) + dx).clamp(0, w - 1) as u32;
                let yy = (i64::from(y) + dy).clamp(0, h - 1) as u32;
                v.push(img.get_pixel(xx, yy).0[0]);
            }
        }
        v.sort_unstable();
        v
    }

    #[test]
    fn median_equals_the_definition() {
        for (w, h) in [(1, 1), (2, 7), (31, 17), (77, 9)] {
            let img = noise_image(w, h, 3);
            for ksize in [3, 5] {
                let fast = median(
                    &DynamicImage::ImageLuma8(img.clone()),
                    &MedianParams { ksize },
                )
                .unwrap()
                .to_luma8();
                assert_eq!(
                    fast,
                    slow_median(&img, i64::from(ksize / 2)),
                    "{w}x{h} k{ksize}"
                );
            }
        }
        // Colour: each channel alone.
        let rgb = RgbImage::from_fn(45, 11, |x, y| {
            image::Rgb([(x * 13) as u8, (y * 29) as u8, ((x * y * 7) % 256) as u8])
        });
        for ksize in [3, 5] {
            let out = median(
                &DynamicImage::ImageRgb8(rgb.clone()),
                &MedianParams { ksize },
            )
            .unwrap()
            .to_rgb8();
            for c in 0..3 {
                let expected = slow_median(&channel(&rgb, c), i64::from(ksize / 2));
                assert!(
                    out.enumerate_pixels()
                        .all(|(x, y, p)| p.0[c] == expected.get_pixel(x, y).0[0]),
                    "channel {c}, k{ksize}"
                );
            }
        }
        assert_eq!(
            median(
                &DynamicImage::ImageLuma8(noise_image(4, 4, 1)),
                &MedianParams { ksize: 4 }
            ),
            Err(MedianError::Window { ksize: 4 })
        );
    }

    /// Salt and pepper on a smooth ramp: the adaptive median restores the impulses and leaves
    /// the clean pixels exactly as they were (a plain median would also blur the ramp's detail).
    #[test]
    fn adaptive_median_removes_impulses_and_keeps_the_rest() {
        let clean = GrayImage::from_fn(40, 30, |x, y| image::Luma([(40 + 3 * x + 2 * y) as u8]));
        let mut noisy = clean.clone();
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(5);
        let mut hit = Vec::new();
        for _ in 0..120 {
            let (x, y) = (rng.random_range(0..40), rng.random_range(0..30));
            noisy.put_pixel(
                x,
                y,
                image::Luma([if rng.random_bool(0.5) { 0 } else { 255 }]),
            );
            hit.push((x, y));
        }
        let out = adaptive_median(
            &DynamicImage::ImageLuma8(noisy.clone()),
            &AdaptiveMedianParams::default(),
        )
        .unwrap()
        .to_luma8();
        let mut restored_error = 0u32;
        for (x, y, p) in out.enumerate_pixels() {
            let truth = clean.get_pixel(x, y).0[0];
            if hit.contains(&(x, y)) {
                restored_error = restored_error.max(u32::from(p.0[0].abs_diff(truth)));
            } else {
                // Unhit pixels of a strictly increasing ramp are never their window's extreme
                // unless on the image's border corner: they stay.
                let n = noisy.get_pixel(x, y).0[0];
                if n == truth && x > 0 && y > 0 && x < 39 && y < 29 {
                    assert_eq!(p.0[0], truth, "({x}, {y})");
                }
            }
        }
        // An impulse becomes a median of its neighbours on the ramp: within a few levels.
        assert!(
            restored_error <= 12,
            "worst restored impulse off by {restored_error}"
        );
        assert_eq!(
            adaptive_median(
                &DynamicImage::ImageLuma8(clean),
                &AdaptiveMedianParams { max_window: 4 }
            ),
            Err(MedianError::AdaptiveWindow { max_window: 4 })
        );
    }
}
