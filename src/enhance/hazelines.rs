//! Haze-lines dehazing: Berman, Treibitz & Avidan, "Non-Local Image Dehazing" (CVPR 2016), and
//! its underwater variant, Berman, Levy, Avidan & Treibitz, "Underwater Single Image Color
//! Restoration Using Haze-Lines and a New Quantitative Dataset" (TPAMI 2020; BMVC 2017 "Diving
//! into haze-lines"). Where the papers leave a detail open, the authors' MATLAB code
//! (`danaberman/non-local-dehazing`, `danaberman/underwater-hl`) is followed and named.
//!
//! With intensities in [0, 1] and the model `I = J t + A (1 - t)`, `I - A = (J - A) t`: the
//! pixels of one scene colour `J` at different distances lie on a line through the veiling
//! light `A`, a *haze-line*, at radii `r = |I - A| = t |J - A|`. A few hundred colours describe
//! a natural scene well, and the pixel of a line farthest from `A` is taken as haze-free.
//!
//! 1. `A`: DCP's estimate ([`super::dcp`]'s veiling light of the brightest dark-channel
//!    pixels, a 15x15 patch, all channels; for `underwater`, UDCP's, green and blue). The paper
//!    uses its own haze-lines air-light estimate (Berman et al., ICCP 2017), the underwater code
//!    the median of a texture-less region found by a structured edge detector: neither is here.
//! 2. `I_A = I - A` in spherical coordinates: the radius `r = |I_A|` and the direction
//!    `I_A / r`. The haze-line of a pixel is the nearest of `sphere_points` (1000) points on the
//!    unit sphere (a k-d tree, `kiddo`, on unit vectors; the nearest point in Euclidean
//!    distance is the one of largest cosine). The points are the Fibonacci (golden-angle)
//!    lattice, near-uniform, instead of the code's precomputed `TR1000.txt` tessellation.
//!    A pixel equal to `A` (`r = 0`) gets the direction `+z`.
//! 3. The initial transmission (paper eq. 10-11) `t~ = r / r_max`, `r_max` the largest radius on
//!    the pixel's line, clamped to `[t_min, 1]`, then raised to the dark-channel-like lower bound
//!    `t_LB = 1 - min_c I_c / A_c` (paper eq. 12: `J >= 0` in every channel).
//! 4. The regularised transmission (paper eq. 14-15) minimises
//!    `sum_x w(x) (t(x) - t~(x))^2 + lambda sum_x sum_{y in N4(x)} (t(x) - t(y))^2 / (|g(x) - g(y)|^2 + eps)`
//!    with `g` the input's gray level (the code's `wls_optimization`: Rec. 601 gray,
//!    `eps = 1e-5`; the paper writes the colour difference) and the per-pixel reliability
//!    `w = min(1, n / 50) * min(1, 3 max(0.001, s / s_max - 0.1))`, `n` the pixels on the line,
//!    `s` the standard deviation (N - 1) of the radii on the line, `s_max` the largest such `s`
//!    (a line with few pixels, or whose radii barely vary, says little about its haze-free
//!    colour); `w` is then stretched to `[0, 1]` and, as in the code, the first row's pixels of
//!    weight under 0.6 take weight 0.8 and the smallest `t~` of their column (a boundary
//!    condition for the sky). The minimiser solves `(W + L) t = W t~`, `W = diag(w)`, `L` the
//!    4-neighbour graph Laplacian with the edge weights above: symmetric positive definite
//!    when `lambda > 0` and some `w > 0`. It is solved matrix-free by conjugate gradients,
//!    warm-started at `t~`, until `|r| / |b| <= cg_tolerance` (1e-4; `b = W t~`) or
//!    `cg_max_iterations` (200). The flat 8-bit regions give edge weights up to `lambda / eps
//!    = 1e4` against data weights of at most 1, a stiff system: the Jacobi preconditioner
//!    alone left a relative residual of 0.15 after 400 iterations on a 97x65 test image, so
//!    the preconditioner is one V-cycle of an aggregation multigrid ([`solve_wls`]): 15
//!    iterations there, 46-84 on 600x450 / 691x561 photographs. A solve that stops at the cap
//!    is returned as it is, with its outcome in [`HazeLinesOutput::solve`]. Every reduction
//!    sums rows in order: the result does not depend on rayon's threads.
//! 5. `J = (I - (1 - leave_haze t) A) / max(t, t_min)` (the code's `leave_haze = 1.06` keeps a
//!    little haze), clipped to [0, 1], then the code's display stretch: one linear map for all
//!    channels taking the `stretch` (0.5 %) and `1 - stretch` quantiles of all samples to 0
//!    and 1, clipped; rounded to 8 bits.
//!
//! **Underwater** (colour only; TPAMI 2020 sec. 4-5): the red and green channels attenuate
//! faster than blue, `t_c = t_B^(beta_c / beta_B)`. Raising `A_R - I_R` to `beta_BR = beta_B /
//! beta_R` and `A_G - I_G` to `beta_BG` (sign kept) makes every channel scale with `t_B`, so
//! steps 2-4 run on the compensated vector and give `t_B`; with the code's two changes, `t~`
//! scaled by 0.9 (no object is within a metre) and the bound `max(t_LB,R^beta_BR,
//! t_LB,G^beta_BG, t_LB,B, 0.1)`, `t_LB,c = max(0, 1 - I_c / A_c)`. Then `t_B` in
//! `[0.1^beta_BR, 1]`, `t_R = t_B^(1 / beta_BR)`, `t_G = t_B^(1 / beta_BG)` in `[t_min, 1]`,
//! `J_c = (I_c - A_c) / t_c + A_c`, the code's normalisation (less `max(min J, -0.08)`, clip at
//! 0, divided by `min(max J, 1.6)`, clip at 1), and the stretch. The water type — the ratios
//! `(beta_BR, beta_BG)` — is one of [`WATER_TYPES`], the eight pairs of the authors'
//! `get_water_types('peak')` (Jerlov's water types at the camera's peak sensitivities, after
//! Solonenko & Mobley, "Inherent optical properties of Jerlov water types", Applied Optics
//! 2015), chosen by the gray-world criterion: the restored image whose three channel means
//! differ least (their standard deviation). Simplifications, all for speed or missing parts:
//! the criterion looks at the half of the pixels farthest from `A` in RGB (the code leaves out
//! the texture-less water region found by a structured edge detector, and drops types whose
//! transmission differs by less than 0.1 between objects and water); each
//! candidate type is restored with the code's own regulariser, the guided filter (radius 30,
//! epsilon 1e-3; here with the gray guide of [`super::dcp`] instead of the colour one), and the
//! chosen type's transmission is then recomputed by the weighted least squares of step 4.
//!
//! **Gray** images: a haze-line degenerates to one of the two directions of the 0-sphere,
//! brighter or darker than `A`, so the pixels form two lines (`I >= A` and `I < A`) and
//! steps 3-5 run unchanged (`r_max` the largest `|I - A|` on each side: a global rule).
//! `underwater` does nothing more for gray (no channels to compensate).
//!
//! Limits: a line whose farthest pixel is still hazy underestimates the haze of the whole line;
//! bright objects whose colour nears `A` (white sand in blue water) are taken for haze; DCP's
//! veil takes bright bubbles for the water (the authors' shipwreck photograph: `A = (0.73, 0.92,
//! 1.0)`), after which every object lies below `A` in red, red compensation only darkens it,
//! and the gray-world choice falls on the mildest type (5C); the regularisation is the slow
//! part (640x480: seconds, see `benches/enhance.rs`).

use image::{DynamicImage, GrayImage, RgbImage};
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use super::dcp::{guided_filter, veiling_light};
use super::round_to_level;

/// The water types the underwater variant chooses among: `(name, beta_BR, beta_BG)`, the
/// attenuation ratios `beta_B / beta_R` and `beta_B / beta_G` of the authors' code
/// (`get_water_types('peak')`, Jerlov's types at the peak sensitivities; values from the
/// attenuation spectra of Solonenko & Mobley 2015). The code lists the names I, IA, IB, II,
/// III, 1C, 3C, 5C, 7C, 9C for its eight pairs; the first eight are given here.
pub const WATER_TYPES: [(&str, f64, f64); 8] = [
    ("I", 0.1118, 0.4566),
    ("IA", 0.1452, 0.5499),
    ("IB", 0.1745, 0.6341),
    ("II", 0.2773, 0.7937),
    ("III", 0.4051, 0.9539),
    ("1C", 0.4642, 1.0930),
    ("3C", 0.6515, 1.1244),
    ("5C", 1.0000, 1.2725),
];

/// Haze-lines parameters (the papers' and their code's values as defaults).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HazeLinesParams {
    /// Points on the unit sphere, one per haze-line.
    pub sphere_points: usize,
    /// Weight of the smoothness term.
    pub lambda: f64,
    /// Regulariser of the smoothness weights `1 / (gray difference² + eps)`.
    pub gradient_eps: f64,
    /// Lower bound of the transmission (estimation and recovery).
    pub t_min: f64,
    /// Pixels on a line for full reliability.
    pub full_line_pixels: f64,
    /// Haze kept in the recovery (`J = (I - (1 - leave_haze t) A) / t`; 1: none kept).
    pub leave_haze: f64,
    /// Fraction of samples clipped at either end by the final stretch (0: no stretch).
    pub stretch: f64,
    /// Conjugate gradients: relative residual to stop at, and the most iterations.
    pub cg_tolerance: f64,
    pub cg_max_iterations: usize,
    /// The veiling light (DCP's estimate): the dark channel's patch side and the fraction of
    /// its brightest pixels looked at.
    pub veil_patch: u32,
    pub veil_bright_fraction: f64,
    /// Underwater: the initial transmission's scale, and the guided filter that regularises
    /// the candidate water types (radius in px, epsilon).
    pub underwater_t_scale: f64,
    pub underwater_guided_radius: u32,
    pub underwater_guided_eps: f64,
}

impl Default for HazeLinesParams {
    fn default() -> Self {
        Self {
            sphere_points: 1000,
            lambda: 0.1,
            gradient_eps: 1e-5,
            t_min: 0.1,
            full_line_pixels: 50.0,
            leave_haze: 1.06,
            stretch: 0.005,
            cg_tolerance: 1e-4,
            cg_max_iterations: 200,
            veil_patch: 15,
            veil_bright_fraction: 0.001,
            underwater_t_scale: 0.9,
            underwater_guided_radius: 30,
            underwater_guided_eps: 1e-3,
        }
    }
}

/// Parameters the method cannot run with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HazeLinesError {
    #[error("at least one sphere point is needed, got {sphere_points}")]
    NoSpherePoints { sphere_points: usize },
    #[error("t_min must lie in (0, 1], got {t_min}")]
    MinTransmission { t_min: f64 },
    #[error("lambda must be finite and >= 0, got {lambda}")]
    Lambda { lambda: f64 },
    #[error("stretch must lie in [0, 0.5), got {stretch}")]
    Stretch { stretch: f64 },
}

/// How the conjugate-gradient solve of the transmission ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CgOutcome {
    pub iterations: usize,
    /// `|b - A t| / |b|` at the end.
    pub relative_residual: f64,
    /// Whether it reached the tolerance (false: stopped at the iteration cap).
    pub converged: bool,
}

/// Everything [`haze_lines_with_transmission`] computes.
#[derive(Debug, Clone)]
pub struct HazeLinesOutput {
    /// The restored image, the input's size and type (8-bit gray or RGB).
    pub image: DynamicImage,
    /// The regularised transmission (for underwater, the blue channel's), row-major.
    pub transmission: Vec<f32>,
    /// The veiling light, one value per channel, in [0, 1].
    pub veil: Vec<f64>,
    /// Underwater colour images: the chosen [`WATER_TYPES`] entry.
    pub water_type: Option<&'static str>,
    pub solve: CgOutcome,
}

/// `n` near-uniform unit vectors: the Fibonacci lattice, `z_i = 1 - (2 i + 1) / n` and the
/// azimuth `i` golden angles.
pub fn sphere_points(n: usize) -> Vec<[f32; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2 * i + 1) as f64 / n as f64;
            let rho = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f64;
            [(rho * phi.cos()) as f32, (rho * phi.sin()) as f32, z as f32]
        })
        .collect()
}

/// For every unit vector of `dirs`, the index of the nearest of `points` (a k-d tree);
/// `points` must not be empty.
pub fn nearest_sphere_points(points: &[[f32; 3]], dirs: &[[f32; 3]]) -> Vec<u32> {
    let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(points) else {
        return vec![0; dirs.len()];
    };
    dirs.par_iter()
        .map(|d| {
            tree.query(d)
                .nearest_one::<SquaredEuclidean<f32>>()
                .execute()
                .item
        })
        .collect()
}

/// Per haze-line: the largest radius, the pixel count and the standard deviation (N - 1; 0
/// for one pixel) of the radii. Summed in pixel order.
struct LineStats {
    max_radius: Vec<f64>,
    count: Vec<usize>,
    std_radius: Vec<f64>,
}

fn line_stats(ids: &[u32], radius: &[f64], lines: usize) -> LineStats {
    let mut max_radius = vec![0.0_f64; lines];
    let mut count = vec![0usize; lines];
    let mut sum = vec![0.0_f64; lines];
    for (&i, &r) in ids.iter().zip(radius) {
        let i = i as usize;
        max_radius[i] = max_radius[i].max(r);
        count[i] += 1;
        sum[i] += r;
    }
    let mean: Vec<f64> = sum
        .iter()
        .zip(&count)
        .map(|(s, &n)| s / n.max(1) as f64)
        .collect();
    let mut sq = vec![0.0_f64; lines];
    for (&i, &r) in ids.iter().zip(radius) {
        let i = i as usize;
        sq[i] += (r - mean[i]) * (r - mean[i]);
    }
    let std_radius = sq
        .iter()
        .zip(&count)
        .map(|(s, &n)| {
            if n > 1 {
                (s / (n - 1) as f64).sqrt()
            } else {
                0.0
            }
        })
        .collect();
    LineStats {
        max_radius,
        count,
        std_radius,
    }
}

/// The haze-lines of `vectors` (one per pixel, `dim` = 1 or 3 values, already relative to
/// the veil): each pixel's line id and radius. One dimension: two lines, by sign.
fn haze_lines_of(vectors: &[Vec<f64>], points: &[[f32; 3]]) -> (Vec<u32>, Vec<f64>) {
    let n = vectors[0].len();
    if vectors.len() == 1 {
        let ids = vectors[0].iter().map(|&v| u32::from(v < 0.0)).collect();
        let radius = vectors[0].iter().map(|v| v.abs()).collect();
        return (ids, radius);
    }
    let radius: Vec<f64> = (0..n)
        .map(|k| vectors.iter().map(|c| c[k] * c[k]).sum::<f64>().sqrt())
        .collect();
    let dirs: Vec<[f32; 3]> = (0..n)
        .map(|k| {
            let r = radius[k];
            if r > 0.0 {
                std::array::from_fn(|c| (vectors[c][k] / r) as f32)
            } else {
                [0.0, 0.0, 1.0]
            }
        })
        .collect();
    (nearest_sphere_points(points, &dirs), radius)
}

/// Steps 3 and 4's inputs: the initial transmission `r / r_max` in `[t_min, 1]` (times
/// `scale`), and the stretched reliability of every pixel.
fn initial_transmission(
    ids: &[u32],
    radius: &[f64],
    lines: usize,
    p: &HazeLinesParams,
    scale: f64,
) -> (Vec<f64>, Vec<f64>) {
    let stats = line_stats(ids, radius, lines);
    let t: Vec<f64> = ids
        .iter()
        .zip(radius)
        .map(|(&i, &r)| {
            let m = stats.max_radius[i as usize];
            let t = if m > 0.0 { r / m } else { 0.0 };
            t.clamp(p.t_min, 1.0) * scale
        })
        .collect();
    let s_max = stats.std_radius.iter().copied().fold(0.0, f64::max);
    let weight: Vec<f64> = ids
        .iter()
        .map(|&i| {
            let i = i as usize;
            let count_w = (stats.count[i] as f64 / p.full_line_pixels).min(1.0);
            let s = if s_max > 0.0 {
                stats.std_radius[i] / s_max
            } else {
                0.0
            };
            count_w * (3.0 * (s - 0.1).max(0.001)).min(1.0)
        })
        .collect();
    let lo = weight.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = weight.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let weight = weight.iter().map(|v| (v - lo) / (hi - lo + 1e-5)).collect();
    (t, weight)
}

/// The first row's boundary condition of the authors' `wls_optimization`: its pixels of weight
/// under 0.6 take weight 0.8 and their column's smallest target.
fn top_row_condition(target: &mut [f64], weight: &mut [f64], w: usize) {
    for x in 0..w {
        if weight[x] < 0.6 {
            let col_min = target
                .iter()
                .skip(x)
                .step_by(w)
                .copied()
                .fold(f64::INFINITY, f64::min);
            weight[x] = 0.8;
            target[x] = col_min;
        }
    }
}

/// The smoothness weights `lambda / (|g(x) - g(y)|² + eps)` of the edges to the right
/// (`ex[k]`, 0 on the last column) and below (`ey[k]`, 0 on the last row).
fn edge_weights(gray: &[f64], w: usize, h: usize, lambda: f64, eps: f64) -> (Vec<f64>, Vec<f64>) {
    let mut ex = vec![0.0; w * h];
    let mut ey = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let k = y * w + x;
            if x + 1 < w {
                let d = gray[k] - gray[k + 1];
                ex[k] = lambda / (d * d + eps);
            }
            if y + 1 < h {
                let d = gray[k] - gray[k + w];
                ey[k] = lambda / (d * d + eps);
            }
        }
    }
    (ex, ey)
}

/// The sum over rows, each row's sum in order, then the rows' in order (the same whatever the
/// threads).
fn row_sum(w: usize, n: usize, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    let rows: Vec<f64> = (0..n.div_ceil(w))
        .into_par_iter()
        .map(|y| (y * w..((y + 1) * w).min(n)).map(&f).sum::<f64>())
        .collect();
    rows.iter().sum()
}

/// The grid operator `W + L` of one multigrid level: `w x h` unknowns, the data weights, the
/// right / down edge weights and the diagonal.
struct Level {
    w: usize,
    h: usize,
    weight: Vec<f64>,
    ex: Vec<f64>,
    ey: Vec<f64>,
    diag: Vec<f64>,
}

impl Level {
    fn new(w: usize, h: usize, weight: Vec<f64>, ex: Vec<f64>, ey: Vec<f64>) -> Self {
        let diag = (0..w * h)
            .map(|k| {
                let (x, y) = (k % w, k / w);
                let mut d = weight[k];
                if x + 1 < w {
                    d += ex[k];
                }
                if x > 0 {
                    d += ex[k - 1];
                }
                if y + 1 < h {
                    d += ey[k];
                }
                if y > 0 {
                    d += ey[k - w];
                }
                d.max(1e-300)
            })
            .collect();
        Self {
            w,
            h,
            weight,
            ex,
            ey,
            diag,
        }
    }

    /// `out = (W + L) v`, row by row.
    fn apply(&self, v: &[f64], out: &mut [f64]) {
        let (w, h) = (self.w, self.h);
        let (weight, ex, ey) = (&self.weight, &self.ex, &self.ey);
        let row = |(y, o): (usize, &mut [f64])| {
            for (x, ok) in o.iter_mut().enumerate() {
                let k = y * w + x;
                let mut s = weight[k] * v[k];
                if x + 1 < w {
                    s += ex[k] * (v[k] - v[k + 1]);
                }
                if x > 0 {
                    s += ex[k - 1] * (v[k] - v[k - 1]);
                }
                if y + 1 < h {
                    s += ey[k] * (v[k] - v[k + w]);
                }
                if y > 0 {
                    s += ey[k - w] * (v[k] - v[k - w]);
                }
                *ok = s;
            }
        };
        if w * h >= PARALLEL_MIN {
            out.par_chunks_mut(w).enumerate().for_each(row);
        } else {
            out.chunks_mut(w).enumerate().for_each(row);
        }
    }

    /// The Galerkin coarse operator `P^T (W + L) P` of the 2x2 aggregates (`P` constant on
    /// each): again data weights plus a 4-neighbour Laplacian, the aggregate's summed weights
    /// and, between neighbouring aggregates, the summed weights of the edges that cross.
    fn coarsen(&self) -> Self {
        let (w, h) = (self.w, self.h);
        let (cw, ch) = (w.div_ceil(2), h.div_ceil(2));
        let mut weight = vec![0.0; cw * ch];
        let mut ex = vec![0.0; cw * ch];
        let mut ey = vec![0.0; cw * ch];
        for y in 0..h {
            for x in 0..w {
                let (k, c) = (y * w + x, (y / 2) * cw + x / 2);
                weight[c] += self.weight[k];
                if x + 1 < w && !x.is_multiple_of(2) {
                    ex[c] += self.ex[k];
                }
                if y + 1 < h && !y.is_multiple_of(2) {
                    ey[c] += self.ey[k];
                }
            }
        }
        Self::new(cw, ch, weight, ex, ey)
    }

    /// The residual restricted to the next level (`P^T r`: sums over the aggregates).
    fn restrict(&self, r: &[f64], cw: usize, out: &mut [f64]) {
        out.iter_mut().for_each(|v| *v = 0.0);
        for (y, row) in r.chunks_exact(self.w).enumerate() {
            let o = &mut out[(y / 2) * cw..(y / 2 + 1) * cw];
            for (x, &v) in row.iter().enumerate() {
                o[x / 2] += v;
            }
        }
    }

    /// `z += P zc`: each aggregate's correction added to its pixels.
    fn prolong_add(&self, zc: &[f64], cw: usize, z: &mut [f64]) {
        for (y, row) in z.chunks_exact_mut(self.w).enumerate() {
            let c = &zc[(y / 2) * cw..(y / 2 + 1) * cw];
            for (x, v) in row.iter_mut().enumerate() {
                *v += c[x / 2];
            }
        }
    }

    /// `sweeps` damped Jacobi sweeps on `A z = r` (`az` scratch).
    fn smooth(&self, r: &[f64], z: &mut [f64], az: &mut [f64], sweeps: usize) {
        for _ in 0..sweeps {
            self.apply(z, az);
            let step = |((zk, &rk), (&ak, &dk)): ((&mut f64, &f64), (&f64, &f64))| {
                *zk += OMEGA * (rk - ak) / dk;
            };
            if z.len() >= PARALLEL_MIN {
                z.par_iter_mut()
                    .zip(r.par_iter())
                    .zip(az.par_iter().zip(self.diag.par_iter()))
                    .for_each(step);
            } else {
                z.iter_mut()
                    .zip(r)
                    .zip(az.iter().zip(&self.diag))
                    .for_each(step);
            }
        }
    }
}

/// Multigrid levels (finest first) down to at most [`COARSEST`] unknowns, solved there by
/// dense Cholesky.
struct Multigrid {
    levels: Vec<Level>,
    coarsest: Option<nalgebra::Cholesky<f64, nalgebra::Dyn>>,
}

/// Unknowns of the multigrid's coarsest level; Jacobi sweeps per side of a V-cycle, damping.
const COARSEST: usize = 256;
const SWEEPS: usize = 2;
const OMEGA: f64 = 2.0 / 3.0;
/// Unknowns from which a level's sweeps run in parallel (rayon's overhead dominates below).
const PARALLEL_MIN: usize = 1 << 16;

impl Multigrid {
    fn new(fine: Level) -> Self {
        let mut levels = vec![fine];
        while let Some(last) = levels.last() {
            if last.w * last.h <= COARSEST || (last.w == 1 && last.h == 1) {
                break;
            }
            let next = last.coarsen();
            levels.push(next);
        }
        let c = levels.last().expect("one level");
        let n = c.w * c.h;
        let mut a = nalgebra::DMatrix::<f64>::zeros(n, n);
        for k in 0..n {
            a[(k, k)] = c.diag[k];
            if k % c.w + 1 < c.w {
                a[(k, k + 1)] = -c.ex[k];
                a[(k + 1, k)] = -c.ex[k];
            }
            if k / c.w + 1 < c.h {
                a[(k, k + c.w)] = -c.ey[k];
                a[(k + c.w, k)] = -c.ey[k];
            }
        }
        Self {
            coarsest: a.cholesky(),
            levels,
        }
    }

    /// One V-cycle from zero for `A z = r` at level `l`: a fixed symmetric positive definite
    /// linear map of `r` (the same Jacobi sweeps before and after the coarse correction).
    fn v_cycle(&self, l: usize, r: &[f64]) -> Vec<f64> {
        let level = &self.levels[l];
        let n = r.len();
        if l + 1 == self.levels.len() {
            return match &self.coarsest {
                Some(ch) => ch
                    .solve(&nalgebra::DVector::from_column_slice(r))
                    .as_slice()
                    .to_vec(),
                None => r.iter().zip(&level.diag).map(|(r, d)| r / d).collect(),
            };
        }
        let mut z = vec![0.0; n];
        let mut az = vec![0.0; n];
        level.smooth(r, &mut z, &mut az, SWEEPS);
        level.apply(&z, &mut az);
        az.iter_mut().zip(r).for_each(|(a, &rk)| *a = rk - *a);
        let coarse = &self.levels[l + 1];
        let mut rc = vec![0.0; coarse.w * coarse.h];
        level.restrict(&az, coarse.w, &mut rc);
        let zc = self.v_cycle(l + 1, &rc);
        level.prolong_add(&zc, coarse.w, &mut z);
        level.smooth(r, &mut z, &mut az, SWEEPS);
        z
    }
}

/// Solves `(W + L) t = W target` on a `w`-wide grid: `W = diag(weight)`, `L` the 4-neighbour
/// Laplacian with the right / down edge weights `ex`, `ey` (see `edge_weights`), by
/// conjugate gradients from `target`, preconditioned by one V-cycle of an aggregation
/// multigrid (2x2 aggregates whose Galerkin operators keep the form `W + L`, two damped
/// Jacobi sweeps, omega 2/3, before and after each coarse correction, dense Cholesky on at
/// most 256 unknowns), until `|r| / |b| <= tolerance` or `max_iterations`. The matrix must be
/// positive definite (some weight > 0 on every connected part).
pub fn solve_wls(
    weight: &[f64],
    target: &[f64],
    ex: &[f64],
    ey: &[f64],
    w: usize,
    tolerance: f64,
    max_iterations: usize,
) -> (Vec<f64>, CgOutcome) {
    let n = target.len();
    let h = n / w.max(1);
    let mg = Multigrid::new(Level::new(w, h, weight.to_vec(), ex.to_vec(), ey.to_vec()));
    let fine = &mg.levels[0];
    let b: Vec<f64> = weight.iter().zip(target).map(|(a, t)| a * t).collect();
    let b_norm = row_sum(w, n, |k| b[k] * b[k]).sqrt();
    let mut x = target.to_vec();
    let mut q = vec![0.0; n];
    fine.apply(&x, &mut q);
    let mut r: Vec<f64> = b.iter().zip(&q).map(|(b, q)| b - q).collect();
    let mut z = mg.v_cycle(0, &r);
    let mut p = z.clone();
    let mut rz = row_sum(w, n, |k| r[k] * z[k]);
    let mut rr = row_sum(w, n, |k| r[k] * r[k]);
    let relative = |rr: f64| {
        if b_norm > 0.0 {
            rr.sqrt() / b_norm
        } else {
            rr.sqrt()
        }
    };
    let mut iterations = 0;
    while iterations < max_iterations && relative(rr) > tolerance {
        fine.apply(&p, &mut q);
        let pq = row_sum(w, n, |k| p[k] * q[k]);
        if pq <= 0.0 || !pq.is_finite() {
            break;
        }
        let alpha = rz / pq;
        x.par_iter_mut()
            .zip(r.par_iter_mut())
            .enumerate()
            .for_each(|(k, (xk, rk))| {
                *xk += alpha * p[k];
                *rk -= alpha * q[k];
            });
        z = mg.v_cycle(0, &r);
        let rz_new = row_sum(w, n, |k| r[k] * z[k]);
        rr = row_sum(w, n, |k| r[k] * r[k]);
        let beta = rz_new / rz;
        rz = rz_new;
        p.par_iter_mut()
            .zip(z.par_iter())
            .for_each(|(pk, zk)| *pk = zk + beta * *pk);
        iterations += 1;
    }
    let relative_residual = relative(rr);
    (
        x,
        CgOutcome {
            iterations,
            relative_residual,
            converged: relative_residual <= tolerance,
        },
    )
}

/// The regularised transmission of step 4 (`lambda = 0`: the data as they are).
fn regularise(
    mut target: Vec<f64>,
    mut weight: Vec<f64>,
    gray: &[f64],
    w: usize,
    h: usize,
    p: &HazeLinesParams,
) -> (Vec<f64>, CgOutcome) {
    if p.lambda == 0.0 {
        let outcome = CgOutcome {
            iterations: 0,
            relative_residual: 0.0,
            converged: true,
        };
        return (target, outcome);
    }
    top_row_condition(&mut target, &mut weight, w);
    let (ex, ey) = edge_weights(gray, w, h, p.lambda, p.gradient_eps);
    solve_wls(
        &weight,
        &target,
        &ex,
        &ey,
        w,
        p.cg_tolerance,
        p.cg_max_iterations,
    )
}

/// The `fraction` and `1 - fraction` quantiles of all samples mapped to 0 and 1 (clipped).
fn stretch(channels: &mut [Vec<f64>], fraction: f64) {
    if fraction <= 0.0 {
        return;
    }
    let mut all: Vec<f64> = channels.iter().flatten().copied().collect();
    let n = all.len();
    if n == 0 {
        return;
    }
    let lo_i = ((fraction * n as f64) as usize).min(n - 1);
    let hi_i = (((1.0 - fraction) * n as f64) as usize).min(n - 1);
    let lo = *all.select_nth_unstable_by(lo_i, f64::total_cmp).1;
    let hi = *all.select_nth_unstable_by(hi_i, f64::total_cmp).1;
    if hi > lo {
        for v in channels.iter_mut().flatten() {
            *v = ((*v - lo) / (hi - lo)).clamp(0.0, 1.0);
        }
    }
}

/// The underwater restoration of one water type from the blue transmission (see the module
/// docs), before the stretch.
fn restore_underwater(
    channels: &[Vec<f64>],
    veil: &[f64],
    t_blue: &[f64],
    beta_br: f64,
    beta_bg: f64,
    t_min: f64,
) -> Vec<Vec<f64>> {
    let lowest_blue = 0.1_f64.powf(beta_br);
    let exponents = [1.0 / beta_br, 1.0 / beta_bg, 1.0];
    let mut out: Vec<Vec<f64>> = (0..3)
        .map(|c| {
            channels[c]
                .iter()
                .zip(t_blue)
                .map(|(&i, &tb)| {
                    let t = tb
                        .clamp(lowest_blue, 1.0)
                        .powf(exponents[c])
                        .clamp(t_min, 1.0);
                    (i - veil[c]) / t + veil[c]
                })
                .collect()
        })
        .collect();
    let lo = out.iter().flatten().copied().fold(f64::INFINITY, f64::min);
    let shift = lo.max(-0.08);
    let hi = out
        .iter()
        .flatten()
        .map(|v| (v - shift).max(0.0))
        .fold(0.0, f64::max);
    let scale = hi.min(1.6);
    for v in out.iter_mut().flatten() {
        let s = (*v - shift).max(0.0);
        *v = if scale > 0.0 { (s / scale).min(1.0) } else { s };
    }
    out
}

/// The underwater compensated vectors `A - I` (red and green raised to their ratios, sign
/// kept), and the initial blue transmission with its reliability.
fn underwater_initial(
    channels: &[Vec<f64>],
    veil: &[f64],
    beta_br: f64,
    beta_bg: f64,
    points: &[[f32; 3]],
    p: &HazeLinesParams,
) -> (Vec<f64>, Vec<f64>) {
    let powers = [beta_br, beta_bg, 1.0];
    let compensated: Vec<Vec<f64>> = (0..3)
        .map(|c| {
            channels[c]
                .iter()
                .map(|&i| {
                    let d = veil[c] - i;
                    d.signum() * d.abs().powf(powers[c])
                })
                .collect()
        })
        .collect();
    let (ids, radius) = haze_lines_of(&compensated, points);
    let (mut t, weight) =
        initial_transmission(&ids, &radius, points.len(), p, p.underwater_t_scale);
    for (k, tk) in t.iter_mut().enumerate() {
        let bound = (0..3)
            .map(|c| (1.0 - channels[c][k] / veil[c]).max(0.0).powf(powers[c]))
            .fold(0.1, f64::max);
        *tk = tk.max(bound);
    }
    (t, weight)
}

/// The standard deviation (N - 1) of the channels' means: 0 for a gray-world image.
/// Over the pixels of `mask` (a stand-in for the code's non-water map).
fn gray_world_deviation(channels: &[Vec<f64>], mask: &[bool]) -> f64 {
    let count = mask.iter().filter(|&&m| m).count().max(1) as f64;
    let means: Vec<f64> = channels
        .iter()
        .map(|c| {
            c.iter()
                .zip(mask)
                .filter(|(_, m)| **m)
                .map(|(v, _)| v)
                .sum::<f64>()
                / count
        })
        .collect();
    let m = means.iter().sum::<f64>() / means.len() as f64;
    (means.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (means.len() - 1).max(1) as f64).sqrt()
}

fn check(p: &HazeLinesParams) -> Result<(), HazeLinesError> {
    if p.sphere_points == 0 {
        return Err(HazeLinesError::NoSpherePoints {
            sphere_points: p.sphere_points,
        });
    }
    if !(p.t_min > 0.0 && p.t_min <= 1.0) {
        return Err(HazeLinesError::MinTransmission { t_min: p.t_min });
    }
    if !(p.lambda.is_finite() && p.lambda >= 0.0) {
        return Err(HazeLinesError::Lambda { lambda: p.lambda });
    }
    if !(p.stretch >= 0.0 && p.stretch < 0.5) {
        return Err(HazeLinesError::Stretch { stretch: p.stretch });
    }
    Ok(())
}

/// Dehaze `img` by haze-lines; `underwater` (colour images) compensates red and green for
/// their faster attenuation and picks the water type (see the module docs). 8-bit gray or
/// RGB out, the input's size and type (other inputs are read as 8-bit RGB or gray).
///
/// # Errors
/// Parameters out of range ([`HazeLinesError`]).
///
/// # Example
/// ```
/// use reefmap::enhance::{HazeLinesParams, haze_lines};
/// let img = image::DynamicImage::ImageRgb8(image::RgbImage::from_fn(40, 30, |x, y| {
///     image::Rgb([(x * 3) as u8, 120 + y as u8, 180])
/// }));
/// let out = haze_lines(&img, &HazeLinesParams::default(), true).unwrap();
/// assert_eq!((out.width(), out.height()), (40, 30));
/// ```
pub fn haze_lines(
    img: &DynamicImage,
    p: &HazeLinesParams,
    underwater: bool,
) -> Result<DynamicImage, HazeLinesError> {
    haze_lines_with_transmission(img, p, underwater).map(|o| o.image)
}

/// [`haze_lines`] with its transmission, veil, water type and the solver's outcome.
///
/// # Errors
/// Parameters out of range ([`HazeLinesError`]).
pub fn haze_lines_with_transmission(
    img: &DynamicImage,
    p: &HazeLinesParams,
    underwater: bool,
) -> Result<HazeLinesOutput, HazeLinesError> {
    check(p)?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let colour = img.color().has_color();
    let channels: Vec<Vec<f64>> = if colour {
        let rgb = img.to_rgb8();
        (0..3)
            .map(|c| rgb.pixels().map(|px| f64::from(px.0[c]) / 255.0).collect())
            .collect()
    } else {
        vec![
            img.to_luma8()
                .iter()
                .map(|&v| f64::from(v) / 255.0)
                .collect(),
        ]
    };
    if w == 0 || h == 0 {
        let image = if colour {
            DynamicImage::ImageRgb8(img.to_rgb8())
        } else {
            DynamicImage::ImageLuma8(img.to_luma8())
        };
        return Ok(HazeLinesOutput {
            image,
            transmission: Vec::new(),
            veil: vec![0.0; channels.len()],
            water_type: None,
            solve: CgOutcome {
                iterations: 0,
                relative_residual: 0.0,
                converged: true,
            },
        });
    }
    let underwater = underwater && colour;
    let used: Vec<usize> = match (colour, underwater) {
        (false, _) => vec![0],
        (true, false) => vec![0, 1, 2],
        (true, true) => vec![1, 2],
    };
    let veil = veiling_light(&channels, &used, w, h, p.veil_patch, p.veil_bright_fraction);
    let gray: Vec<f64> = if colour {
        (0..w * h)
            .map(|k| 0.299 * channels[0][k] + 0.587 * channels[1][k] + 0.114 * channels[2][k])
            .collect()
    } else {
        channels[0].clone()
    };
    let points = sphere_points(p.sphere_points);
    let (mut restored, t, solve, water_type) = if underwater {
        // Each water type regularised by the guided filter, judged by the gray world.
        // Not water: the half of the pixels farthest from the veil (in RGB).
        let distance: Vec<f64> = (0..w * h)
            .map(|k| (0..3).map(|c| (channels[c][k] - veil[c]).powi(2)).sum())
            .collect();
        let mut sorted = distance.clone();
        let median = *sorted.select_nth_unstable_by(w * h / 2, f64::total_cmp).1;
        let not_water: Vec<bool> = distance.iter().map(|&d| d >= median).collect();
        let mut best: Option<(f64, usize)> = None;
        for (i, &(_, beta_br, beta_bg)) in WATER_TYPES.iter().enumerate() {
            let (t, _) = underwater_initial(&channels, &veil, beta_br, beta_bg, &points, p);
            let t = guided_filter(
                &gray,
                &t,
                w,
                h,
                p.underwater_guided_radius as usize,
                p.underwater_guided_eps,
            );
            let mut out = restore_underwater(&channels, &veil, &t, beta_br, beta_bg, p.t_min);
            stretch(&mut out, p.stretch);
            let dev = gray_world_deviation(&out, &not_water);
            if best.is_none_or(|(d, _)| dev < d) {
                best = Some((dev, i));
            }
        }
        let chosen = best.map_or(0, |(_, i)| i);
        let (name, beta_br, beta_bg) = WATER_TYPES[chosen];
        let (t0, weight) = underwater_initial(&channels, &veil, beta_br, beta_bg, &points, p);
        let (t, solve) = regularise(t0, weight, &gray, w, h, p);
        let out = restore_underwater(&channels, &veil, &t, beta_br, beta_bg, p.t_min);
        (out, t, solve, Some(name))
    } else {
        let relative: Vec<Vec<f64>> = channels
            .iter()
            .zip(&veil)
            .map(|(c, a)| c.iter().map(|i| i - a).collect())
            .collect();
        let (ids, radius) = haze_lines_of(&relative, &points);
        let lines = if colour { points.len() } else { 2 };
        let (mut t0, weight) = initial_transmission(&ids, &radius, lines, p, 1.0);
        for (k, tk) in t0.iter_mut().enumerate() {
            let lowest = channels
                .iter()
                .zip(&veil)
                .map(|(c, a)| c[k] / a)
                .fold(f64::INFINITY, f64::min);
            *tk = tk.max(1.0 - lowest);
        }
        let (t, solve) = regularise(t0, weight, &gray, w, h, p);
        let out: Vec<Vec<f64>> = channels
            .iter()
            .zip(&veil)
            .map(|(c, &a)| {
                c.iter()
                    .zip(&t)
                    .map(|(&i, &tk)| {
                        ((i - (1.0 - p.leave_haze * tk) * a) / tk.max(p.t_min)).clamp(0.0, 1.0)
                    })
                    .collect()
            })
            .collect();
        (out, t, solve, None)
    };
    stretch(&mut restored, p.stretch);
    let level = |c: usize, k: usize| round_to_level((restored[c][k] * 255.0) as f32);
    let image = if colour {
        let px: Vec<u8> = (0..w * h)
            .flat_map(|k| [level(0, k), level(1, k), level(2, k)])
            .collect();
        RgbImage::from_raw(w as u32, h as u32, px).map(DynamicImage::ImageRgb8)
    } else {
        let px: Vec<u8> = (0..w * h).map(|k| level(0, k)).collect();
        GrayImage::from_raw(w as u32, h as u32, px).map(DynamicImage::ImageLuma8)
    }
    .unwrap_or_else(|| img.clone());
    Ok(HazeLinesOutput {
        image,
        transmission: t.iter().map(|&v| v as f32).collect(),
        veil,
        water_type,
        solve,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn unit(rng: &mut impl rand::Rng) -> [f32; 3] {
        loop {
            let v: [f32; 3] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            if n > 0.1 && n <= 1.0 {
                return v.map(|c| c / n);
            }
        }
    }

    fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
        (0..3).map(|c| (a[c] - b[c]) * (a[c] - b[c])).sum()
    }

    /// The k-d tree's line of a direction is the brute-force nearest sphere point (or one
    /// as near, ties aside).
    #[test]
    fn clustering_equals_brute_force() {
        let points = sphere_points(1000);
        assert!(
            points
                .iter()
                .all(|p| (dist2(p, &[0.0; 3]) - 1.0).abs() < 1e-5)
        );
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(3);
        let dirs: Vec<[f32; 3]> = (0..20_000).map(|_| unit(&mut rng)).collect();
        let ids = nearest_sphere_points(&points, &dirs);
        for (d, &i) in dirs.iter().zip(&ids) {
            let best = points
                .iter()
                .map(|p| dist2(p, d))
                .fold(f32::INFINITY, f32::min);
            assert!(dist2(&points[i as usize], d) <= best + 1e-6);
        }
        // Near-uniform: every point owns some of 20 000 random directions, none too many.
        let mut count = vec![0usize; points.len()];
        for &i in &ids {
            count[i as usize] += 1;
        }
        assert!(count.iter().all(|&c| (3..=50).contains(&c)), "{count:?}");
    }

    /// The CG solve equals a dense direct solve of `(W + L) t = W t~` on a small grid.
    #[test]
    fn cg_equals_a_dense_solve() {
        let (w, h) = (7, 5);
        let n = w * h;
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(11);
        let weight: Vec<f64> = (0..n)
            .map(|k| {
                if k % 3 == 0 {
                    0.0
                } else {
                    rng.random_range(0.0..1.0)
                }
            })
            .collect();
        let target: Vec<f64> = (0..n).map(|_| rng.random_range(0.1..1.0)).collect();
        let gray: Vec<f64> = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
        let (ex, ey) = edge_weights(&gray, w, h, 0.1, 1e-2);
        let (t, outcome) = solve_wls(&weight, &target, &ex, &ey, w, 1e-13, 1000);
        assert!(outcome.converged, "{outcome:?}");
        let mut a = nalgebra::DMatrix::<f64>::zeros(n, n);
        let mut b = nalgebra::DVector::<f64>::zeros(n);
        for k in 0..n {
            a[(k, k)] += weight[k];
            b[k] = weight[k] * target[k];
            let mut edge = |j: usize, e: f64| {
                a[(k, k)] += e;
                a[(j, j)] += e;
                a[(k, j)] -= e;
                a[(j, k)] -= e;
            };
            if k % w + 1 < w {
                edge(k + 1, ex[k]);
            }
            if k / w + 1 < h {
                edge(k + w, ey[k]);
            }
        }
        let direct = a.lu().solve(&b).expect("regular");
        for k in 0..n {
            assert!(
                (t[k] - direct[k]).abs() < 1e-9,
                "{k}: {} {}",
                t[k],
                direct[k]
            );
        }
    }

    /// A scene of a few colours behind a known haze: the veil (0.15, 0.55, 0.75) and a
    /// transmission falling from 1 on the left to 0.35 on the right in steps, every colour
    /// seen unhazed in the first step; a patch of open water (the veil alone) at the top
    /// right. Without rounding, the initial transmission equals the truth. From the 8-bit
    /// image (no haze left, no stretch), the veil is found to a level; the bounded initial
    /// transmission alone (lambda 0) undoes the haze to 0.88 levels on average (t off by
    /// 0.008); the paper's smoothing blurs `t` across its steps, where same-coloured cells
    /// meet: 3.9 levels (t off by 0.024), measured when written.
    #[test]
    fn haze_lines_undo_a_known_haze() {
        let (w, h) = (97, 65); // sides of 4k + 1: dark pixels on every border
        let veil = [0.15, 0.55, 0.75];
        let palette = [
            [0.9, 0.2, 0.1],
            [0.1, 0.8, 0.2],
            [0.6, 0.9, 0.95],
            [0.7, 0.6, 0.0],
            [0.3, 0.05, 0.6],
            [0.0, 0.35, 0.3],
        ];
        let trans = |x: usize| 1.0 - 0.65 * ((x / 16) as f64 / 5.0);
        // A dark pixel every 4 px (so that every 5x5 patch's dark channel is under the
        // veil's), the palette in 4x4 cells elsewhere.
        let scene = |x: usize, y: usize| {
            if x.is_multiple_of(4) && y.is_multiple_of(4) {
                [0.02, 0.04, 0.06]
            } else {
                palette[(x / 4 + y / 4) % palette.len()]
            }
        };
        let water = |x: usize, y: usize| x >= 80 && y < 16;
        // Without rounding, the initial transmission is the truth.
        let relative: Vec<Vec<f64>> = (0..3)
            .map(|c| {
                (0..w * h)
                    .map(|k| {
                        let (x, y) = (k % w, k / w);
                        (scene(x, y)[c] - veil[c]) * trans(x)
                    })
                    .collect()
            })
            .collect();
        let points = sphere_points(1000);
        let (ids, radius) = haze_lines_of(&relative, &points);
        let (t0, _) = initial_transmission(&ids, &radius, 1000, &HazeLinesParams::default(), 1.0);
        for (k, t) in t0.iter().enumerate() {
            assert!((t - trans(k % w)).abs() < 1e-12, "{k}: {t}");
        }
        let hazy = RgbImage::from_fn(w as u32, h as u32, |x, y| {
            let (x, y) = (x as usize, y as usize);
            image::Rgb(std::array::from_fn(|c| {
                let i = if water(x, y) {
                    veil[c]
                } else {
                    scene(x, y)[c] * trans(x) + veil[c] * (1.0 - trans(x))
                };
                (i * 255.0).round() as u8
            }))
        });
        let img = DynamicImage::ImageRgb8(hazy);
        let params = HazeLinesParams {
            leave_haze: 1.0,
            stretch: 0.0,
            veil_patch: 5,
            ..HazeLinesParams::default()
        };
        // lambda 0: the bounded initial transmission alone; 0.1: the paper's smoothing.
        for (lambda, mean_bound, t_bound) in [(0.0, 1.2, 0.012), (0.1, 5.0, 0.035)] {
            let p = HazeLinesParams { lambda, ..params };
            let out = haze_lines_with_transmission(&img, &p, false).expect("valid");
            for (got, want) in out.veil.iter().zip(veil) {
                assert!((got - want).abs() < 1.0 / 255.0, "{:?}", out.veil);
            }
            assert!(out.solve.converged, "{:?}", out.solve);
            let (mut sum, mut t_sum, mut n) = (0.0, 0.0, 0usize);
            let rgb = out.image.to_rgb8();
            for y in 0..h {
                for x in 0..w {
                    if water(x, y) {
                        continue;
                    }
                    t_sum += (f64::from(out.transmission[y * w + x]) - trans(x)).abs();
                    for c in 0..3 {
                        let got = f64::from(rgb.get_pixel(x as u32, y as u32).0[c]);
                        sum += (got - scene(x, y)[c] * 255.0).abs();
                    }
                    n += 1;
                }
            }
            let (mean, t_mean) = (sum / (3 * n) as f64, t_sum / n as f64);
            eprintln!("lambda {lambda}: mean {mean:.3} levels, t {t_mean:.4}");
            assert!(
                mean <= mean_bound && t_mean <= t_bound,
                "lambda {lambda}: mean {mean} levels, t {t_mean}"
            );
        }
    }

    #[test]
    fn outputs_keep_size_and_type_and_bad_params_fail() {
        let gray = DynamicImage::ImageLuma8(GrayImage::from_fn(33, 21, |x, y| {
            image::Luma([(x * 5 + y) as u8])
        }));
        let rgb = DynamicImage::ImageRgb8(RgbImage::from_fn(33, 21, |x, y| {
            image::Rgb([x as u8, (y * 9) as u8, 200])
        }));
        let p = HazeLinesParams::default();
        for underwater in [false, true] {
            let out = haze_lines(&gray, &p, underwater).expect("valid");
            assert_eq!(
                (out.width(), out.height(), out.color()),
                (33, 21, image::ColorType::L8)
            );
            let out = haze_lines(&rgb, &p, underwater).expect("valid");
            assert_eq!(
                (out.width(), out.height(), out.color()),
                (33, 21, image::ColorType::Rgb8)
            );
        }
        let empty = DynamicImage::ImageRgb8(RgbImage::new(0, 0));
        assert_eq!(haze_lines(&empty, &p, false).expect("valid").width(), 0);
        let bad = HazeLinesParams { t_min: 0.0, ..p };
        assert!(matches!(
            haze_lines(&rgb, &bad, false),
            Err(HazeLinesError::MinTransmission { .. })
        ));
        let bad = HazeLinesParams {
            sphere_points: 0,
            ..p
        };
        assert!(haze_lines(&rgb, &bad, false).is_err());
    }

    /// One thread and the default pool give the same bytes and the same solve.
    #[test]
    fn parallel_equals_serial() {
        let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(8);
        let rgb = DynamicImage::ImageRgb8(RgbImage::from_fn(64, 48, |x, y| {
            let n: u8 = rng.random_range(0..30);
            image::Rgb([(x as u8) / 2 + n, 100 + (y as u8) + n, 190 - n])
        }));
        let p = HazeLinesParams::default();
        for underwater in [false, true] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .expect("pool");
            let serial = pool
                .install(|| haze_lines_with_transmission(&rgb, &p, underwater))
                .expect("valid");
            let parallel = haze_lines_with_transmission(&rgb, &p, underwater).expect("valid");
            assert_eq!(serial.image.as_bytes(), parallel.image.as_bytes());
            assert_eq!(serial.transmission, parallel.transmission);
            assert_eq!(serial.solve, parallel.solve);
        }
    }

    #[test]
    fn params_deserialise_partially_and_reject_typos() {
        let p: HazeLinesParams = serde_json::from_str(r#"{"lambda": 0.2}"#).expect("partial");
        assert_eq!(p.lambda, 0.2);
        assert_eq!(p.sphere_points, 1000);
        assert!(serde_json::from_str::<HazeLinesParams>(r#"{"lamda": 0.2}"#).is_err());
    }
}
