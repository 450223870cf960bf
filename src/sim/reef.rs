//! The simulated reef: a seeded heightfield (sand with ripples, rocks, coral heads) over a
//! rectangle of the world's x-y plane (z up), and an albedo texture at millimetre scale.
//!
//! The true surface is the triangle mesh through the heightfield's vertices (cell `cell_m`,
//! each cell split along its (i, j)-(i+1, j+1) diagonal); the renderer draws exactly these
//! triangles and `truth/seabed.ply` holds exactly them. The albedo is a function of the world
//! point only (Lambertian), so every camera sees the same texture; its finest detail
//! (sand grains, coral polyps) is at the 2-7 mm scale that a camera 1-2 m away resolves, and it
//! is stored on a `texel_m` grid for bilinear lookup.

use nalgebra::Vector3;
use rand::{Rng, RngExt};
use rayon::prelude::*;

use super::noise::{fbm, hash, value_noise};
use crate::io::ply::PlyMesh;

/// What covers the sea floor at a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Material {
    Sand,
    Rock,
    /// Coral head `k` (its palette colour).
    Coral(u8),
}

/// Reef generation parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReefParams {
    /// Heightfield cell size.
    pub cell_m: f64,
    /// Albedo texel size.
    pub texel_m: f64,
    pub corals_per_m2: f64,
    pub rocks_per_m2: f64,
}

impl Default for ReefParams {
    fn default() -> Self {
        Self {
            cell_m: 0.01,
            texel_m: 0.002,
            corals_per_m2: 1.0,
            rocks_per_m2: 0.22,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Feature {
    x: f64,
    y: f64,
    radius_m: f64,
    height_m: f64,
    kind: Material,
    seed: u64,
}

/// Linear albedo of a survey marker's white disc ([`Reef::paint_marker`]).
pub const MARKER_WHITE: f32 = 0.9;

/// Linear albedo of a survey marker's black ring.
pub const MARKER_BLACK: f32 = 0.03;

/// Texels per tile side of the albedo texture (a power of two).
const TILE: usize = 8;

/// Cells per culling block along each axis.
pub const BLOCK_CELLS: usize = 16;

/// Height bounds of one block of `BLOCK_CELLS` x `BLOCK_CELLS` cells.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlockBounds {
    pub z_min: f32,
    pub z_max: f32,
}

/// The generated reef.
#[derive(Debug, Clone)]
pub struct Reef {
    pub x0: f64,
    pub y0: f64,
    pub cell_m: f64,
    /// Vertex counts along x and y.
    pub nx: usize,
    pub ny: usize,
    heights: Vec<f32>,
    normals: Vec<[f32; 3]>,
    blocks: Vec<BlockBounds>,
    pub blocks_x: usize,
    pub blocks_y: usize,
    pub texel_m: f64,
    tx: usize,
    ty: usize,
    /// Linear albedo in [0, 1], scaled to u8, in tiles of `TILE` x `TILE` texels (see
    /// [`Reef::texel_index`]) so that nearby texels share cache lines in every direction.
    albedo: Vec<[u8; 3]>,
    tiles_x: usize,
}

const CORAL_PALETTE: [[f32; 3]; 6] = [
    [0.78, 0.46, 0.34],
    [0.56, 0.36, 0.62],
    [0.55, 0.62, 0.34],
    [0.82, 0.76, 0.62],
    [0.72, 0.36, 0.40],
    [0.40, 0.55, 0.52],
];

struct Generator {
    seed: u64,
    ripple_dir: (f64, f64),
    features: Vec<Feature>,
    bucket_m: f64,
    bx0: f64,
    by0: f64,
    bnx: usize,
    bny: usize,
    buckets: Vec<Vec<u32>>,
}

impl Generator {
    fn new(x: (f64, f64), y: (f64, f64), params: &ReefParams, rng: &mut impl Rng) -> Self {
        let seed: u64 = rng.random();
        let area = (x.1 - x.0) * (y.1 - y.0);
        let mut features = Vec::new();
        let mut add = |rng: &mut dyn FnMut() -> f64,
                       n: usize,
                       kind: fn(u8) -> Material,
                       r: (f64, f64),
                       h: (f64, f64)| {
            for k in 0..n {
                features.push(Feature {
                    x: x.0 + rng() * (x.1 - x.0),
                    y: y.0 + rng() * (y.1 - y.0),
                    radius_m: r.0 + rng() * (r.1 - r.0),
                    height_m: h.0 + rng() * (h.1 - h.0),
                    kind: kind((k % CORAL_PALETTE.len()) as u8),
                    seed: (rng() * 1e15) as u64,
                });
            }
        };
        let mut draw = || rng.random::<f64>();
        add(
            &mut draw,
            (area * params.rocks_per_m2).round() as usize,
            |_| Material::Rock,
            (0.2, 0.5),
            (0.08, 0.22),
        );
        add(
            &mut draw,
            (area * params.corals_per_m2).round() as usize,
            Material::Coral,
            (0.14, 0.42),
            (0.15, 0.5),
        );
        let theta = draw() * std::f64::consts::PI;
        let bucket_m = 0.5;
        let bnx = ((x.1 - x.0) / bucket_m).ceil() as usize + 1;
        let bny = ((y.1 - y.0) / bucket_m).ceil() as usize + 1;
        let mut buckets = vec![Vec::new(); bnx * bny];
        for (i, f) in features.iter().enumerate() {
            let r = f.radius_m * 1.25;
            let (i0, i1) = (
                ((f.x - r - x.0) / bucket_m).floor().max(0.0) as usize,
                ((f.x + r - x.0) / bucket_m).floor().max(0.0) as usize,
            );
            let (j0, j1) = (
                ((f.y - r - y.0) / bucket_m).floor().max(0.0) as usize,
                ((f.y + r - y.0) / bucket_m).floor().max(0.0) as usize,
            );
            for j in j0..=j1.min(bny - 1) {
                for ii in i0..=i1.min(bnx - 1) {
                    buckets[j * bnx + ii].push(i as u32);
                }
            }
        }
        Self {
            seed,
            ripple_dir: (theta.cos(), theta.sin()),
            features,
            bucket_m,
            bx0: x.0,
            by0: y.0,
            bnx,
            bny,
            buckets,
        }
    }

    fn sand_height(&self, x: f64, y: f64) -> f64 {
        let undulation = 0.035 * f64::from(fbm(self.seed, x, y, 1.2, 3, 0.5));
        let along = x * self.ripple_dir.0 + y * self.ripple_dir.1;
        let warp = 1.5 * f64::from(fbm(self.seed ^ 1, x, y, 0.4, 2, 0.5));
        let ripple = 0.006 * (std::f64::consts::TAU * along / 0.085 + warp).sin();
        undulation + ripple
    }

    /// Height and material at a world point.
    fn sample(&self, x: f64, y: f64) -> (f64, Material) {
        let base = self.sand_height(x, y);
        let mut best = (base, Material::Sand);
        let bi = ((x - self.bx0) / self.bucket_m).floor();
        let bj = ((y - self.by0) / self.bucket_m).floor();
        if bi < 0.0 || bj < 0.0 || bi as usize >= self.bnx || bj as usize >= self.bny {
            return best;
        }
        for &fi in &self.buckets[bj as usize * self.bnx + bi as usize] {
            let f = &self.features[fi as usize];
            let (dx, dy) = (x - f.x, y - f.y);
            let d = (dx * dx + dy * dy).sqrt();
            if d > f.radius_m * 1.25 {
                continue;
            }
            let (ux, uy) = if d > 1e-9 {
                (dx / d, dy / d)
            } else {
                (1.0, 0.0)
            };
            let lobes = f64::from(value_noise(f.seed, 1.7 * ux + 3.0, 1.7 * uy + 3.0));
            let s = d / (f.radius_m * (1.0 + 0.2 * lobes));
            if s >= 1.0 {
                continue;
            }
            let q = 1.0 - s * s;
            let h = match f.kind {
                Material::Coral(_) => {
                    let lumps = 0.025 * f64::from(fbm(f.seed, x, y, 0.06, 3, 0.5));
                    f.height_m * q.powf(0.45) + lumps * q
                }
                _ => {
                    f.height_m
                        * q.powf(1.2)
                        * (1.0 + 0.15 * f64::from(fbm(f.seed, x, y, 0.15, 2, 0.5)))
                }
            };
            if base + h > best.0 {
                best = (base + h, f.kind);
            }
        }
        best
    }

    fn albedo(&self, x: f64, y: f64, material: Material) -> [f32; 3] {
        let s = self.seed;
        match material {
            Material::Sand => {
                let broad = 0.88 + 0.12 * fbm(s ^ 2, x, y, 0.3, 3, 0.5);
                let mid = 0.92 + 0.08 * fbm(s ^ 3, x, y, 0.02, 2, 0.5);
                let grain = smoothstep(0.25, 0.6, value_noise(s ^ 4, x / 0.005, y / 0.005));
                let fine = 1.0 - 0.38 * grain;
                let k = broad * mid * fine;
                [0.72 * k, 0.66 * k, 0.52 * k]
            }
            Material::Rock => {
                let k = 0.65 + 0.35 * fbm(s ^ 5, x, y, 0.08, 5, 0.6);
                let algae = smoothstep(0.1, 0.45, fbm(s ^ 6, x, y, 0.25, 3, 0.5));
                let speck = 0.85 + 0.15 * value_noise(s ^ 7, x / 0.006, y / 0.006);
                let base = [0.42 * k, 0.40 * k, 0.36 * k];
                let green = [0.30 * k, 0.44 * k, 0.22 * k];
                std::array::from_fn(|c| speck * (base[c] + algae * (green[c] - base[c])))
            }
            Material::Coral(k) => {
                let p = CORAL_PALETTE[usize::from(k) % CORAL_PALETTE.len()];
                let wx = x + 0.006 * f64::from(value_noise(s ^ 8, x / 0.02, y / 0.02));
                let wy = y + 0.006 * f64::from(value_noise(s ^ 9, x / 0.02, y / 0.02));
                // Polyps: a jittered lattice (period 12 mm, warped) mixed with non-periodic
                // blotches at the 5-8 mm scale, so the texture repeats only loosely, as coral does.
                let period = 0.012;
                let lattice =
                    (0.5 + 0.5
                        * (std::f64::consts::TAU * wx / period).cos()
                        * (std::f64::consts::TAU * wy / period).cos()) as f32;
                let blotch = smoothstep(-0.2, 0.4, value_noise(s ^ 11, x / 0.0065, y / 0.0065));
                let polyp = 0.45 + 0.3 * lattice + 0.25 * blotch;
                let var = 0.75 + 0.25 * fbm(s ^ 10, x, y, 0.05, 4, 0.6);
                p.map(|v| v * polyp * var)
            }
        }
    }
}

/// Index of texel `(i, j)` in the tiled layout.
#[inline]
fn texel_index(tiles_x: usize, i: usize, j: usize) -> usize {
    (((j / TILE) * tiles_x + i / TILE) * TILE + j % TILE) * TILE + i % TILE
}

fn smoothstep(e0: f32, e1: f32, v: f32) -> f32 {
    let t = ((v - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl Reef {
    /// Generate a reef covering `x` by `y` (metres, world frame).
    pub fn generate(x: (f64, f64), y: (f64, f64), params: &ReefParams, rng: &mut impl Rng) -> Self {
        let gen_ = Generator::new(x, y, params, rng);
        let cell = params.cell_m;
        let nx = ((x.1 - x.0) / cell).ceil() as usize + 1;
        let ny = ((y.1 - y.0) / cell).ceil() as usize + 1;
        let heights: Vec<f32> = (0..ny)
            .into_par_iter()
            .flat_map_iter(|j| {
                let gen_ = &gen_;
                (0..nx).map(move |i| {
                    gen_.sample(x.0 + i as f64 * cell, y.0 + j as f64 * cell).0 as f32
                })
            })
            .collect();
        let h = |i: usize, j: usize| heights[j.min(ny - 1) * nx + i.min(nx - 1)];
        let normals: Vec<[f32; 3]> = (0..ny * nx)
            .map(|k| {
                let (i, j) = (k % nx, k / nx);
                let dzdx = (h(i + 1, j) - h(i.saturating_sub(1), j))
                    / (cell as f32 * ((i + 1).min(nx - 1) - i.saturating_sub(1)) as f32);
                let dzdy = (h(i, j + 1) - h(i, j.saturating_sub(1)))
                    / (cell as f32 * ((j + 1).min(ny - 1) - j.saturating_sub(1)) as f32);
                let n = Vector3::new(-dzdx, -dzdy, 1.0).normalize();
                [n.x, n.y, n.z]
            })
            .collect();
        let blocks_x = (nx - 1).div_ceil(BLOCK_CELLS);
        let blocks_y = (ny - 1).div_ceil(BLOCK_CELLS);
        let blocks = (0..blocks_x * blocks_y)
            .map(|b| {
                let (bi, bj) = (b % blocks_x, b / blocks_x);
                let (mut z_min, mut z_max) = (f32::INFINITY, f32::NEG_INFINITY);
                for j in bj * BLOCK_CELLS..=((bj + 1) * BLOCK_CELLS).min(ny - 1) {
                    for i in bi * BLOCK_CELLS..=((bi + 1) * BLOCK_CELLS).min(nx - 1) {
                        z_min = z_min.min(h(i, j));
                        z_max = z_max.max(h(i, j));
                    }
                }
                BlockBounds { z_min, z_max }
            })
            .collect();
        let texel = params.texel_m;
        let tx = ((x.1 - x.0) / texel).ceil() as usize + 1;
        let ty = ((y.1 - y.0) / texel).ceil() as usize + 1;
        let rows: Vec<Vec<[u8; 3]>> = (0..ty)
            .into_par_iter()
            .map(|j| {
                (0..tx)
                    .map(|i| {
                        let (px, py) = (x.0 + i as f64 * texel, y.0 + j as f64 * texel);
                        let (_, material) = gen_.sample(px, py);
                        gen_.albedo(px, py, material)
                            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                    })
                    .collect()
            })
            .collect();
        let tiles_x = tx.div_ceil(TILE);
        let mut albedo = vec![[0u8; 3]; tiles_x * ty.div_ceil(TILE) * TILE * TILE];
        for (j, row) in rows.iter().enumerate() {
            for (i, &c) in row.iter().enumerate() {
                albedo[texel_index(tiles_x, i, j)] = c;
            }
        }
        Self {
            x0: x.0,
            y0: y.0,
            cell_m: cell,
            nx,
            ny,
            heights,
            normals,
            blocks,
            blocks_x,
            blocks_y,
            texel_m: texel,
            tx,
            ty,
            albedo,
            tiles_x,
        }
    }

    /// The vertex `(i, j)` in world coordinates.
    #[inline]
    pub fn vertex(&self, i: usize, j: usize) -> Vector3<f64> {
        Vector3::new(
            self.x0 + i as f64 * self.cell_m,
            self.y0 + j as f64 * self.cell_m,
            f64::from(self.heights[j * self.nx + i]),
        )
    }

    /// Height bounds of block `(bi, bj)`.
    pub fn block(&self, bi: usize, bj: usize) -> BlockBounds {
        self.blocks[bj * self.blocks_x + bi]
    }

    /// Height of the true (triangulated) surface at `(x, y)`; `None` outside the reef.
    pub fn height_at(&self, x: f64, y: f64) -> Option<f64> {
        let u = (x - self.x0) / self.cell_m;
        let v = (y - self.y0) / self.cell_m;
        if !(u >= 0.0 && v >= 0.0 && u <= (self.nx - 1) as f64 && v <= (self.ny - 1) as f64) {
            return None;
        }
        let (i, j) = (
            (u.floor() as usize).min(self.nx - 2),
            (v.floor() as usize).min(self.ny - 2),
        );
        let (fu, fv) = (u - i as f64, v - j as f64);
        let h = |a: usize, b: usize| f64::from(self.heights[b * self.nx + a]);
        let (h00, h10, h01, h11) = (h(i, j), h(i + 1, j), h(i, j + 1), h(i + 1, j + 1));
        // Triangles (00, 10, 11) when fu >= fv, else (00, 11, 01).
        Some(if fu >= fv {
            h00 + fu * (h10 - h00) + fv * (h11 - h10)
        } else {
            h00 + fv * (h01 - h00) + fu * (h11 - h01)
        })
    }

    /// Smooth shading normal at `(x, y)` (bilinear between vertex normals).
    #[inline]
    pub fn normal_at(&self, x: f32, y: f32) -> [f32; 3] {
        let inv = (1.0 / self.cell_m) as f32;
        let u = ((x - self.x0 as f32) * inv).clamp(0.0, (self.nx - 1) as f32);
        let v = ((y - self.y0 as f32) * inv).clamp(0.0, (self.ny - 1) as f32);
        let (i, j) = ((u as usize).min(self.nx - 2), (v as usize).min(self.ny - 2));
        let (fu, fv) = (u - i as f32, v - j as f32);
        let k = j * self.nx + i;
        let (a, b, c, d) = (
            self.normals[k],
            self.normals[k + 1],
            self.normals[k + self.nx],
            self.normals[k + self.nx + 1],
        );
        let mut out = [0.0; 3];
        for k in 0..3 {
            let top = a[k] + fu * (b[k] - a[k]);
            let bot = c[k] + fu * (d[k] - c[k]);
            out[k] = top + fv * (bot - top);
        }
        let len = (out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
            .sqrt()
            .max(1e-6);
        out.map(|v| v / len)
    }

    /// Linear albedo at `(x, y)`, bilinear between texels.
    #[inline]
    pub fn albedo_at(&self, x: f32, y: f32) -> [f32; 3] {
        let inv = (1.0 / self.texel_m) as f32;
        let u = ((x - self.x0 as f32) * inv).clamp(0.0, (self.tx - 1) as f32);
        let v = ((y - self.y0 as f32) * inv).clamp(0.0, (self.ty - 1) as f32);
        let (i, j) = ((u as usize).min(self.tx - 2), (v as usize).min(self.ty - 2));
        let (fu, fv) = (u - i as f32, v - j as f32);
        let t = |i: usize, j: usize| self.albedo[texel_index(self.tiles_x, i, j)];
        let (a, b, c, d) = (t(i, j), t(i + 1, j), t(i, j + 1), t(i + 1, j + 1));
        std::array::from_fn(|k| {
            let top = f32::from(a[k]) + fu * (f32::from(b[k]) - f32::from(a[k]));
            let bot = f32::from(c[k]) + fu * (f32::from(d[k]) - f32::from(c[k]));
            (top + fv * (bot - top)) * (1.0 / 255.0)
        })
    }

    /// Paint a flat survey marker into the albedo, centred at `(x, y)`: a white disc of radius
    /// `disc_m` (albedo [`MARKER_WHITE`]) inside a black ring out to `ring_m` (albedo
    /// [`MARKER_BLACK`]), seen from above (the pattern is a function of the horizontal
    /// distance `r` to the centre, draped over the relief like the rest of the texture).
    ///
    /// Each texel takes the coverage-weighted mix of what lies under it (4 x 4 samples per
    /// texel, the texel's footprint being `[x - t/2, x + t/2]` around its centre), so the edges
    /// are anti-aliased and the painted pattern is symmetric about the centre to a fraction of
    /// a texel, wherever the centre falls on the texel grid. Texels outside the reef are skipped.
    pub fn paint_marker(&mut self, x: f64, y: f64, disc_m: f64, ring_m: f64) {
        const SUB: usize = 4;
        let t = self.texel_m;
        let reach = ring_m + t;
        let i0 = ((x - reach - self.x0) / t).floor().max(0.0) as usize;
        let i1 = (((x + reach - self.x0) / t).ceil().max(0.0) as usize).min(self.tx - 1);
        let j0 = ((y - reach - self.y0) / t).floor().max(0.0) as usize;
        let j1 = (((y + reach - self.y0) / t).ceil().max(0.0) as usize).min(self.ty - 1);
        for j in j0..=j1 {
            for i in i0..=i1 {
                let (cx, cy) = (self.x0 + i as f64 * t, self.y0 + j as f64 * t);
                let (mut white, mut black) = (0usize, 0usize);
                for sj in 0..SUB {
                    for si in 0..SUB {
                        let px = cx + ((si as f64 + 0.5) / SUB as f64 - 0.5) * t;
                        let py = cy + ((sj as f64 + 0.5) / SUB as f64 - 0.5) * t;
                        let r = (px - x).hypot(py - y);
                        if r < disc_m {
                            white += 1;
                        } else if r < ring_m {
                            black += 1;
                        }
                    }
                }
                if white + black == 0 {
                    continue;
                }
                let k = texel_index(self.tiles_x, i, j);
                let n = (SUB * SUB) as f32;
                let (fw, fb) = (white as f32 / n, black as f32 / n);
                let old = self.albedo[k];
                self.albedo[k] = std::array::from_fn(|c| {
                    let v = fw * MARKER_WHITE
                        + fb * MARKER_BLACK
                        + (1.0 - fw - fb) * f32::from(old[c]) / 255.0;
                    (v.clamp(0.0, 1.0) * 255.0).round() as u8
                });
            }
        }
    }

    /// The true surface as a triangle mesh: vertices (f32 world coordinates), sRGB vertex
    /// colours, triangles.
    pub fn mesh(&self) -> PlyMesh {
        let mut vertices = Vec::with_capacity(self.nx * self.ny);
        let mut colors = Vec::with_capacity(self.nx * self.ny);
        for j in 0..self.ny {
            for i in 0..self.nx {
                let v = self.vertex(i, j);
                vertices.push(v.cast::<f32>());
                colors.push(
                    self.albedo_at(v.x as f32, v.y as f32)
                        .map(|c| (c.powf(1.0 / 2.2) * 255.0).round() as u8),
                );
            }
        }
        let mut triangles = Vec::with_capacity(2 * (self.nx - 1) * (self.ny - 1));
        let id = |i: usize, j: usize| (j * self.nx + i) as u32;
        for j in 0..self.ny - 1 {
            for i in 0..self.nx - 1 {
                triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
        PlyMesh {
            vertices,
            colors: Some(colors),
            triangles,
        }
    }

    /// A deterministic fingerprint of the generated surface and texture (for tests).
    pub fn fingerprint(&self) -> u64 {
        let h = self
            .heights
            .iter()
            .fold(0u64, |acc, v| hash(acc, &[u64::from(v.to_bits())]));
        self.albedo.iter().step_by(97).fold(h, |acc, c| {
            hash(acc, &[u64::from(c[0]), u64::from(c[1]), u64::from(c[2])])
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    fn small() -> Reef {
        Reef::generate(
            (0.0, 2.0),
            (-1.0, 1.0),
            &ReefParams::default(),
            &mut ChaCha8Rng::seed_from_u64(9),
        )
    }

    #[test]
    fn surface_matches_vertices_and_has_relief() {
        let reef = small();
        let v = reef.vertex(37, 51);
        assert!((reef.height_at(v.x, v.y).unwrap() - v.z).abs() < 1e-9);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for j in 0..reef.ny {
            for i in 0..reef.nx {
                let z = reef.vertex(i, j).z;
                lo = lo.min(z);
                hi = hi.max(z);
            }
        }
        assert!(hi - lo > 0.15, "relief {lo}..{hi}");
        assert!(reef.height_at(-5.0, 0.0).is_none());
    }

    #[test]
    fn same_seed_same_reef() {
        assert_eq!(small().fingerprint(), small().fingerprint());
        let other = Reef::generate(
            (0.0, 2.0),
            (-1.0, 1.0),
            &ReefParams::default(),
            &mut ChaCha8Rng::seed_from_u64(10),
        );
        assert_ne!(small().fingerprint(), other.fingerprint());
    }

    #[test]
    fn texture_has_fine_detail() {
        // Neighbouring samples 3 mm apart differ noticeably on average: detail at the mm scale.
        let reef = small();
        let mut diff = 0.0;
        let n = 2000;
        for k in 0..n {
            let x = 0.2 + (k as f64) * 0.0007;
            let a = reef.albedo_at(x as f32, 0.1);
            let b = reef.albedo_at((x + 0.003) as f32, 0.1);
            diff += f64::from((a[1] - b[1]).abs());
        }
        assert!(
            diff / n as f64 > 0.01,
            "mean 3 mm difference {}",
            diff / n as f64
        );
    }
}
