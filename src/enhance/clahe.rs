//! Contrast-limited adaptive histogram equalisation (Zuiderveld 1994), as OpenCV 4/5's
//! `cv::createCLAHE(clip_limit, tile_grid)->apply` computes it on 8-bit images.
//!
//! The image is cut into `tiles_x x tiles_y` tiles; where its size is not a multiple of the
//! grid it is first extended on the right and bottom by mirroring without repeating the edge
//! (`BORDER_REFLECT_101`) to the next multiple, and the tiles are that extended size over the
//! grid. Each tile's 256-bin histogram is clipped at `max(1, floor(clip_limit * area / 256))`
//! counts (no clipping for `clip_limit <= 0`); the clipped excess is spread evenly over the
//! bins (`excess / 256` each) and what remains one count at a time, every
//! `max(256 / residual, 1)`-th bin from the first. Each tile's look-up table is its
//! cumulative histogram times `255 / area`, rounded (ties to even, as `cvRound`). Every pixel
//! of the original image blends the tables of the four tiles around it bilinearly by its
//! position relative to the tile centres (`x / tile_w - 0.5`, clamped to the outer tiles),
//! in `f32`, rounded to the nearest level.
//!
//! Colour images ([`clahe`]) are equalised on L of Lab as the underwater papers do (OpenCV:
//! `cvtColor(RGB2Lab)`, CLAHE of the L plane, `cvtColor(Lab2RGB)`), in OpenCV's 8-bit Lab
//! encoding ([`super::lab`]): a and b are kept. The Lab conversion is not OpenCV's fixed-point
//! one, so colour results differ from OpenCV's by a few levels where CLAHE's tables are steep
//! (`colour_clahe_is_close_to_opencvs`).

use image::{DynamicImage, GrayImage};
use rayon::prelude::*;

use super::round_to_level;

/// CLAHE's parameters: OpenCV's defaults are 40 and 8x8; the underwater papers use a clip of
/// 2 (the default here).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClaheParams {
    /// Clip limit, in multiples of a flat histogram's bin height (<= 0: no clipping).
    pub clip_limit: f64,
    /// Tiles across and down.
    pub tiles_x: u32,
    pub tiles_y: u32,
}

impl Default for ClaheParams {
    fn default() -> Self {
        Self {
            clip_limit: 2.0,
            tiles_x: 8,
            tiles_y: 8,
        }
    }
}

/// `BORDER_REFLECT_101` index into `0..n` (`n > 1`): `c b | a b c | b a`.
fn reflect_101(i: usize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n - 1);
    let m = i % period;
    if m < n { m } else { period - m }
}

/// Each tile's look-up table, `tiles_y * tiles_x` tables of 256 levels, and the tile size.
fn tile_luts(img: &GrayImage, p: &ClaheParams) -> (Vec<[u8; 256]>, usize, usize) {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (tx, ty) = (p.tiles_x as usize, p.tiles_y as usize);
    // The extended size: OpenCV pads by `tiles - size % tiles` only where it does not divide.
    let ext = |n: usize, t: usize| {
        if n.is_multiple_of(t) {
            n
        } else {
            n + t - n % t
        }
    };
    let (ew, eh) = (ext(w, tx), ext(h, ty));
    let (tile_w, tile_h) = (ew / tx, eh / ty);
    let area = tile_w * tile_h;
    let clip = if p.clip_limit > 0.0 {
        ((p.clip_limit * area as f64 / 256.0) as usize).max(1)
    } else {
        0
    };
    let scale = 255.0_f32 / area as f32;
    // The image the tables are counted on: the input, or its mirrored extension.
    let extended: std::borrow::Cow<'_, [u8]> = if (ew, eh) == (w, h) {
        std::borrow::Cow::Borrowed(img.as_raw())
    } else {
        let px = img.as_raw();
        std::borrow::Cow::Owned(
            (0..ew * eh)
                .map(|k| px[reflect_101(k / ew, h) * w + reflect_101(k % ew, w)])
                .collect(),
        )
    };
    let luts = (0..tx * ty)
        .into_par_iter()
        .map(|t| {
            let (i, j) = (t % tx, t / tx);
            let mut hist = [0usize; 256];
            for y in j * tile_h..(j + 1) * tile_h {
                for &v in &extended[y * ew + i * tile_w..y * ew + (i + 1) * tile_w] {
                    hist[usize::from(v)] += 1;
                }
            }
            if clip > 0 {
                let mut excess = 0;
                for b in &mut hist {
                    if *b > clip {
                        excess += *b - clip;
                        *b = clip;
                    }
                }
                let batch = excess / 256;
                let mut residual = excess - batch * 256;
                for b in &mut hist {
                    *b += batch;
                }
                if let Some(step) = 256usize.checked_div(residual) {
                    let step = step.max(1);
                    let mut k = 0;
                    while k < 256 && residual > 0 {
                        hist[k] += 1;
                        k += step;
                        residual -= 1;
                    }
                }
            }
            let mut lut = [0u8; 256];
            let mut sum = 0usize;
            for (l, &b) in lut.iter_mut().zip(&hist) {
                sum += b;
                *l = round_to_level(sum as f32 * scale);
            }
            lut
        })
        .collect();
    (luts, tile_w, tile_h)
}

/// CLAHE of a gray image; an empty image or an empty grid comes back unchanged. Rows run in
/// parallel; the result equals a serial run (each pixel is computed alone).
pub fn clahe_gray(img: &GrayImage, params: &ClaheParams) -> GrayImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    if w == 0 || h == 0 || params.tiles_x == 0 || params.tiles_y == 0 {
        return img.clone();
    }
    let (tx, ty) = (params.tiles_x as usize, params.tiles_y as usize);
    let (luts, tile_w, tile_h) = tile_luts(img, params);
    let (inv_w, inv_h) = (1.0_f32 / tile_w as f32, 1.0_f32 / tile_h as f32);
    // The two tiles around a position and the weight of the second.
    let side = |pos: usize, inv: f32, tiles: usize| {
        let f = pos as f32 * inv - 0.5;
        let first = f.floor();
        let a = f - first;
        let first = first as i64;
        let lo = first.max(0) as usize;
        let hi = ((first + 1).min(tiles as i64 - 1)).max(0) as usize;
        (lo, hi, a)
    };
    // Per column: the offsets of its two tiles' tables in a row of tables, and the weights.
    let columns: Vec<(usize, usize, f32, f32)> = (0..w)
        .map(|x| {
            let (c1, c2, xa) = side(x, inv_w, tx);
            (c1 * 256, c2 * 256, xa, 1.0 - xa)
        })
        .collect();
    // The tables as f32, one row of tiles after the other (64 KB for 8x8 tiles).
    let table: Vec<f32> = luts.iter().flatten().map(|&v| f32::from(v)).collect();
    let src = img.as_raw();
    let mut out = vec![0u8; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        let (t1, t2, ya) = side(y, inv_h, ty);
        let row_len = tx * 256;
        let upper = &table[t1 * row_len..(t1 + 1) * row_len];
        let lower = &table[t2 * row_len..(t2 + 1) * row_len];
        blend_row_dispatch([upper, lower], ya, &src[y * w..(y + 1) * w], &columns, row);
    });
    GrayImage::from_raw(w as u32, h as u32, out).unwrap_or_else(|| img.clone())
}

/// One row of the bilinear blend: each pixel's level through the upper and lower row of tile
/// tables (`tables[0]`, `tables[1]`, weight `ya` on the lower), between its two tile columns
/// (`columns`: both tables' offsets and weights), in OpenCV's order of operations.
#[inline(always)]
fn blend_row(
    tables: [&[f32]; 2],
    ya: f32,
    src: &[u8],
    columns: &[(usize, usize, f32, f32)],
    row: &mut [u8],
) {
    let [upper, lower] = tables;
    let ya1 = 1.0 - ya;
    for ((o, &v), &(c1, c2, xa, xa1)) in row.iter_mut().zip(src).zip(columns) {
        let v = usize::from(v);
        let top = upper[c1 + v] * xa1 + upper[c2 + v] * xa;
        let bottom = lower[c1 + v] * xa1 + lower[c2 + v] * xa;
        *o = round_to_level(top * ya1 + bottom * ya);
    }
}

/// [`blend_row`], built for AVX2 (gathers; no FMA, so the same bytes) where the CPU has it.
fn blend_row_dispatch(
    tables: [&[f32]; 2],
    ya: f32,
    src: &[u8],
    columns: &[(usize, usize, f32, f32)],
    row: &mut [u8],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: `blend_row_avx2` needs only AVX2, detected just above.
            unsafe { blend_row_avx2(tables, ya, src, columns, row) };
            return;
        }
    }
    blend_row(tables, ya, src, columns, row);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn blend_row_avx2(
    tables: [&[f32]; 2],
    ya: f32,
    src: &[u8],
    columns: &[(usize, usize, f32, f32)],
    row: &mut [u8],
) {
    blend_row(tables, ya, src, columns, row);
}

/// CLAHE of a gray image, or of L of Lab for a colour one (alpha dropped).
pub fn clahe(img: &DynamicImage, params: &ClaheParams) -> DynamicImage {
    if !img.color().has_color() {
        return DynamicImage::ImageLuma8(clahe_gray(&img.to_luma8(), params));
    }
    let rgb = img.to_rgb8();
    let (w, h) = rgb.dimensions();
    let [l, a, b] = super::lab::to_lab8(&rgb);
    let l = GrayImage::from_raw(w, h, l).map(|l| clahe_gray(&l, params).into_raw());
    match l {
        Some(l) => DynamicImage::ImageRgb8(super::lab::from_lab8(w, h, &[l, a, b])),
        None => DynamicImage::ImageRgb8(rgb),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A fixed test image (no RNG): smooth shading and a pseudo-random texture.
    pub(crate) fn test_image(w: u32, h: u32) -> GrayImage {
        GrayImage::from_fn(w, h, |x, y| {
            let shade = 60.0 + 40.0 * (x as f64 / 9.0).sin() + 0.8 * y as f64;
            let noise = ((u64::from(x) * 131 + u64::from(y) * 977) * 2_654_435_761 % 61) as f64;
            image::Luma([(shade + noise).clamp(0.0, 255.0) as u8])
        })
    }

    /// OpenCV 5.1.0's output (`opencv-python-headless`), committed: for sizes that divide the
    /// grid and sizes that need the mirrored extension.
    ///
    /// ```python
    /// import cv2, numpy as np
    /// def img(w, h):
    ///     x, y = np.meshgrid(np.arange(w), np.arange(h))
    ///     shade = 60.0 + 40.0 * np.sin(x / 9.0) + 0.8 * y
    ///     noise = ((x.astype(np.uint64) * 131 + y.astype(np.uint64) * 977) * 2654435761 % 61).astype(float)
    ///     return np.clip(shade + noise, 0, 255).astype(np.uint8)
    /// for (w, h) in [(64, 48), (67, 45)]:
    ///     cv2.imwrite(f"tests/data/clahe_opencv_{w}x{h}.png", cv2.createCLAHE(2.0, (8, 8)).apply(img(w, h)))
    /// ```
    #[test]
    fn clahe_equals_opencv() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
        for (w, h) in [(64, 48), (67, 45)] {
            let input = test_image(w, h);
            let expected = image::open(dir.join(format!("clahe_opencv_{w}x{h}.png")))
                .expect("committed OpenCV output")
                .to_luma8();
            let ours = clahe_gray(&input, &ClaheParams::default());
            let differ = ours
                .iter()
                .zip(expected.iter())
                .filter(|(a, b)| a != b)
                .count();
            let worst = ours
                .iter()
                .zip(expected.iter())
                .map(|(a, b)| a.abs_diff(*b))
                .max()
                .unwrap_or(0);
            assert!(worst <= 1, "{w}x{h}: off by {worst}");
            assert_eq!(
                differ, 0,
                "{w}x{h}: {differ} pixels differ (by at most {worst})"
            );
        }
    }

    /// Without clipping and with one tile, CLAHE is plain histogram equalisation of the whole
    /// image: the cumulative histogram, scaled.
    #[test]
    fn one_tile_without_clipping_is_histogram_equalisation() {
        let input = test_image(40, 30);
        let params = ClaheParams {
            clip_limit: 0.0,
            tiles_x: 1,
            tiles_y: 1,
        };
        let ours = clahe_gray(&input, &params);
        let mut hist = [0usize; 256];
        for &v in input.iter() {
            hist[usize::from(v)] += 1;
        }
        let mut cdf = [0usize; 256];
        let mut s = 0;
        for (c, h) in cdf.iter_mut().zip(hist) {
            s += h;
            *c = s;
        }
        for (&o, &i) in ours.iter().zip(input.iter()) {
            let expected = (cdf[usize::from(i)] as f64 * 255.0 / 1200.0).round();
            assert!(
                (f64::from(o) - expected).abs() <= 0.5 + 1e-9,
                "{i}: {o} vs {expected}"
            );
        }
    }

    /// A clip of 1 count per bin over flat-ish tiles: the clip keeps the table near the
    /// identity's slope (every bin holds at most `clip + spread`).
    #[test]
    fn clipping_bounds_the_slope() {
        let input = test_image(64, 48);
        let p = ClaheParams {
            clip_limit: 1.0,
            ..ClaheParams::default()
        };
        let (luts, tw, th) = tile_luts(&input, &p);
        assert_eq!((tw, th), (8, 6));
        for lut in &luts {
            // clip = max(1, 1 * 48 / 256) = 1 count; with the spread, at most 2 counts a bin:
            // a step of at most 2 * 255 / 48 levels.
            for pair in lut.windows(2) {
                assert!(pair[1] >= pair[0]);
                assert!(f64::from(pair[1] - pair[0]) <= 2.0 * 255.0 / 48.0 + 1.0);
            }
        }
        assert_eq!(reflect_101(67, 67), 65);
        assert_eq!(reflect_101(70, 67), 62);
    }

    /// The AVX2 build of the blend gives the baseline's bytes.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx2_blend_equals_the_baseline_blend() {
        if !std::arch::is_x86_feature_detected!("avx2") {
            eprintln!("no AVX2 on this CPU: only the baseline blend runs here");
            return;
        }
        let tables: Vec<f32> = (0..2 * 3 * 256).map(|k| ((k * 37) % 256) as f32).collect();
        let (upper, lower) = tables.split_at(3 * 256);
        let src: Vec<u8> = (0..301).map(|k| ((k * 53) % 256) as u8).collect();
        let columns: Vec<(usize, usize, f32, f32)> = (0..301)
            .map(|x| {
                let a = (x % 17) as f32 / 17.0;
                ((x / 120) * 256, ((x / 120 + 1).min(2)) * 256, a, 1.0 - a)
            })
            .collect();
        for ya in [0.0, 0.3, 0.5, 0.99] {
            let (mut a, mut b) = (vec![0u8; 301], vec![0u8; 301]);
            blend_row([upper, lower], ya, &src, &columns, &mut a);
            // SAFETY: AVX2 detected above.
            unsafe { blend_row_avx2([upper, lower], ya, &src, &columns, &mut b) };
            assert_eq!(a, b, "ya {ya}");
        }
    }

    #[test]
    fn parallel_equals_serial() {
        let input = test_image(67, 45);
        let run = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a thread pool")
                .install(|| clahe_gray(&input, &ClaheParams::default()))
        };
        assert_eq!(run(1), run(4));
    }

    #[test]
    fn output_has_the_input_size() {
        for (w, h) in [(1, 1), (3, 70), (67, 45)] {
            let out = clahe_gray(&test_image(w, h), &ClaheParams::default());
            assert_eq!(out.dimensions(), (w, h));
        }
    }

    /// OpenCV 5.1.0's CLAHE on L of Lab (clip 2, 8x8) of a fixed colour image, committed:
    ///
    /// ```python
    /// x, y = np.meshgrid(np.arange(67, dtype=np.uint64), np.arange(45, dtype=np.uint64))
    /// h = lambda k: ((x * 131 + y * 977 + k) * 2654435761 % 97)
    /// img = np.stack([(20 + x) + h(1) // 4, (60 + 2 * y) + h(2) // 2, (90 + x + y) + h(3) // 3], -1).astype(np.uint8)
    /// lab = cv2.cvtColor(img, cv2.COLOR_RGB2Lab); lab[..., 0] = cv2.createCLAHE(2.0, (8, 8)).apply(lab[..., 0])
    /// cv2.imwrite("tests/data/clahe_lab_opencv_67x45.png", cv2.cvtColor(lab, cv2.COLOR_Lab2RGB)[..., ::-1])
    /// ```
    #[test]
    fn colour_clahe_is_close_to_opencvs() {
        let input = image::RgbImage::from_fn(67, 45, |x, y| {
            let h =
                |k: u64| ((u64::from(x) * 131 + u64::from(y) * 977 + k) * 2_654_435_761 % 97) as u8;
            image::Rgb([
                (20 + x) as u8 + h(1) / 4,
                (60 + 2 * y) as u8 + h(2) / 2,
                (90 + x + y) as u8 + h(3) / 3,
            ])
        });
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/clahe_lab_opencv_67x45.png");
        let expected = image::open(path)
            .expect("committed OpenCV output")
            .to_rgb8();
        let ours = clahe(&DynamicImage::ImageRgb8(input), &ClaheParams::default()).to_rgb8();
        let diffs: Vec<u8> = ours
            .as_raw()
            .iter()
            .zip(expected.as_raw())
            .map(|(a, b)| a.abs_diff(*b))
            .collect();
        let worst = diffs.iter().copied().max().unwrap_or(0);
        let over_one = diffs.iter().filter(|&&d| d > 1).count();
        let mean = diffs.iter().map(|&d| f64::from(d)).sum::<f64>() / diffs.len() as f64;
        let p = crate::enhance::psnr(
            &DynamicImage::ImageRgb8(expected.clone()),
            &DynamicImage::ImageRgb8(ours.clone()),
        )
        .unwrap_or(0.0);
        eprintln!("clahe lab: worst {worst}, {over_one} samples over 1, mean {mean}, PSNR {p}");
        // The Lab planes differ from OpenCV's fixed-point ones by a level in some pixels, and
        // CLAHE's steep tables on this low-contrast image amplify that: measured worst 21, mean
        // 2.13 levels. The gray CLAHE itself is exact (`clahe_equals_opencv`).
        assert!(mean < 2.3 && p > 36.0, "mean {mean}, PSNR {p}");
    }
}
