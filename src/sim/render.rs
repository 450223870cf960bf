//! The simulator's renderer: z-buffered rasterisation of the reef heightfield and the fish
//! through the calibrated (distorted) camera model, then underwater image formation, marine
//! snow, optics blur and sensor noise.
//!
//! Geometry: every mesh vertex is projected exactly (pinhole + Brown-Conrady, pixel centres at
//! integer coordinates); inside a triangle the world point is interpolated perspective-
//! correctly. Triangles are 2-6 px across, so the distortion's curvature inside one is far
//! below 0.01 px.
//!
//! Image formation per colour channel `c` (PRODUCT.md section 10):
//! `I_c = J_c e^{-eta_c r} + B_c (1 - e^{-eta_c r})`, with `r` the range from the camera,
//! `J_c = albedo_c (E_light e^{-eta_c d} + E_ambient_c)` the radiance leaving the surface,
//! `E_light = P spot(angle) cos(incidence) / d^2` from the rig's lamp at distance `d`, and
//! `E_ambient_c` the attenuated daylight from above, brighter on surfaces facing up. The
//! result is vignetted (`cos^4`-like), blurred by a small optics PSF, corrupted by shot and
//! read noise, gamma encoded and quantised to 8 bits. A near-bottom sediment plume
//! ([`super::plume`]), when the scene holds one, is integrated along every pixel's ray between
//! the image formation and the marine snow.

use image::{DynamicImage, GrayImage, RgbImage};
use nalgebra::{Isometry3, Vector2, Vector3};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use super::fauna::{Fish, ObjectMesh, Snowflake};
use super::plume::{self, PlumeState};
use super::reef::{BLOCK_CELLS, Reef};
use crate::rig::Camera;

/// Optical properties of the water (per channel R, G, B).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Water {
    /// Attenuation coefficient `eta(lambda)`.
    pub eta_per_m: [f32; 3],
    /// Veiling light `B(lambda)` seen through an infinite path.
    pub backscatter: [f32; 3],
    /// Daylight irradiance reaching the reef from above.
    pub ambient: [f32; 3],
    /// Marine snow density.
    pub snow_per_m3: f64,
}

impl Water {
    /// Clear tropical water (Jerlov type I-II).
    pub fn clear() -> Self {
        Self {
            eta_per_m: [0.38, 0.07, 0.05],
            backscatter: [0.02, 0.10, 0.14],
            ambient: [0.02, 0.10, 0.13],
            snow_per_m3: 60.0,
        }
    }

    /// Turbid coastal water: strong attenuation, green-grey veiling light, more snow.
    pub fn turbid() -> Self {
        Self {
            eta_per_m: [0.75, 0.40, 0.48],
            backscatter: [0.09, 0.22, 0.20],
            ambient: [0.01, 0.05, 0.05],
            snow_per_m3: 300.0,
        }
    }
}

/// The rig's lamp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lamp {
    pub world_from_lamp: Isometry3<f64>,
    /// Radiant intensity on the axis (scaled so a 0.7-albedo patch 1.6 m away exposes well).
    pub power: f32,
}

/// Sensor model of one camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensor {
    pub color: bool,
    /// Exposure gain of this camera (cameras differ by a few per cent).
    pub gain: f32,
    pub full_well_e: f32,
    pub read_noise_e: f32,
}

impl Sensor {
    /// The simulator's sensor (6000 e⁻ full well, 6 e⁻ read noise) with a given exposure gain.
    pub fn new(color: bool, gain: f32) -> Self {
        Self {
            color,
            gain,
            full_well_e: 6000.0,
            read_noise_e: 6.0,
        }
    }
}

/// One rendered view: the 8-bit image and the true depth (camera z, metres; `+inf` where the
/// ray meets open water) of every pixel.
#[derive(Debug, Clone)]
pub struct View {
    pub image: DynamicImage,
    pub depth_m: Vec<f32>,
    /// Share of the pixels covered by a sediment plume (opacity at least
    /// [`plume::COVER_MIN_OPACITY`]); 0 without one.
    pub sediment_cover: f64,
}

/// Everything visible, at one instant.
pub struct Scene<'a> {
    pub reef: &'a Reef,
    pub fish: &'a [Fish],
    pub fish_mesh: &'a [ObjectMesh],
    pub snow: &'a [Snowflake],
    pub water: Water,
    pub lamp: Lamp,
    pub t_s: f64,
    /// The sediment plume in the water at `t_s`, if any.
    pub plume: Option<PlumeState>,
}

impl<'a> Scene<'a> {
    /// The reef alone (no fish, no marine snow) at time 0, lit by a lamp of `power` at
    /// `world_from_lamp`.
    pub fn reef_only(
        reef: &'a Reef,
        water: Water,
        world_from_lamp: Isometry3<f64>,
        power: f32,
    ) -> Self {
        Self {
            reef,
            fish: &[],
            fish_mesh: &[],
            snow: &[],
            water,
            lamp: Lamp {
                world_from_lamp,
                power,
            },
            t_s: 0.0,
            plume: None,
        }
    }
}

const NEAR_M: f64 = 0.05;
const NO_HIT: u8 = u8::MAX;

struct Projector<'a> {
    camera: &'a Camera,
    cam_from_world: Isometry3<f64>,
    /// Normalised radius² beyond which the distortion polynomial is not trusted.
    r2_max: f64,
    /// Normalised half-extent used for culling.
    xn_lim: f64,
    yn_lim: f64,
}

#[derive(Clone, Copy)]
struct Projected {
    u: f32,
    v: f32,
    z: f32,
}

impl<'a> Projector<'a> {
    fn new(camera: &'a Camera, world_from_cam: &Isometry3<f64>) -> Self {
        let corners = [
            (0.0, 0.0),
            (f64::from(camera.width) - 1.0, 0.0),
            (0.0, f64::from(camera.height) - 1.0),
            (
                f64::from(camera.width) - 1.0,
                f64::from(camera.height) - 1.0,
            ),
        ];
        let (mut xn_lim, mut yn_lim) = (0.0_f64, 0.0_f64);
        for (u, v) in corners {
            xn_lim = xn_lim.max(((u - camera.cx) / camera.fx).abs());
            yn_lim = yn_lim.max(((v - camera.cy) / camera.fy).abs());
        }
        // Generous margins: distortion moves the image corners' rays outward or inward.
        xn_lim *= 1.35;
        yn_lim *= 1.35;
        let mut r2_max = xn_lim * xn_lim + yn_lim * yn_lim;
        // Stop where the radial map r -> r * radial(r) stops increasing.
        let d = camera.dist;
        let steps = 200;
        for k in 1..=steps {
            let r = (r2_max.sqrt()) * k as f64 / steps as f64;
            let r2 = r * r;
            let slope = 1.0 + 3.0 * d.k1 * r2 + 5.0 * d.k2 * r2 * r2 + 7.0 * d.k3 * r2 * r2 * r2;
            if slope <= 0.05 {
                r2_max = r2 * 0.95;
                break;
            }
        }
        Self {
            camera,
            cam_from_world: world_from_cam.inverse(),
            r2_max,
            xn_lim,
            yn_lim,
        }
    }

    #[inline]
    fn project(&self, p_in_world: &Vector3<f64>) -> Option<Projected> {
        let p = self.cam_from_world.transform_vector(p_in_world)
            + self.cam_from_world.translation.vector;
        if p.z < NEAR_M {
            return None;
        }
        let xn = Vector2::new(p.x / p.z, p.y / p.z);
        if xn.norm_squared() > self.r2_max {
            return None;
        }
        let xd = self.camera.distort(&xn);
        Some(Projected {
            u: (self.camera.fx * xd.x + self.camera.cx) as f32,
            v: (self.camera.fy * xd.y + self.camera.cy) as f32,
            z: p.z as f32,
        })
    }

    /// False when the box certainly projects outside the image.
    fn box_visible(&self, lo: &Vector3<f64>, hi: &Vector3<f64>) -> bool {
        let mut all = [true; 4];
        for k in 0..8 {
            let c = Vector3::new(
                if k & 1 == 0 { lo.x } else { hi.x },
                if k & 2 == 0 { lo.y } else { hi.y },
                if k & 4 == 0 { lo.z } else { hi.z },
            );
            let p = self.cam_from_world * nalgebra::Point3::from(c);
            if p.z < NEAR_M {
                // Part of the box is behind the camera: keep it (triangles are clipped later).
                return true;
            }
            let (xn, yn) = (p.x / p.z, p.y / p.z);
            all[0] &= xn < -self.xn_lim;
            all[1] &= xn > self.xn_lim;
            all[2] &= yn < -self.yn_lim;
            all[3] &= yn > self.yn_lim;
        }
        !all.iter().any(|&a| a)
    }
}

/// Depth, world point and object of each pixel.
struct Target {
    width: usize,
    height: usize,
    depth: Vec<f32>,
    point: Vec<[f32; 3]>,
    object: Vec<u8>,
}

impl Target {
    fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            depth: vec![f32::INFINITY; width * height],
            point: vec![[0.0; 3]; width * height],
            object: vec![NO_HIT; width * height],
        }
    }

    fn reset(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.depth.clear();
        self.depth.resize(width * height, f32::INFINITY);
        self.point.resize(width * height, [0.0; 3]);
        self.object.clear();
        self.object.resize(width * height, NO_HIT);
    }

    /// Rasterise one triangle: pixel centres at integer coordinates, inclusive edges, depth
    /// test on camera z, perspective-correct interpolation of the world point.
    fn triangle(&mut self, p: [Projected; 3], a: [[f32; 3]; 3], object: u8) {
        let area = (p[1].u - p[0].u) * (p[2].v - p[0].v) - (p[1].v - p[0].v) * (p[2].u - p[0].u);
        if area.abs() < 1e-8 {
            return;
        }
        let inv_area = 1.0 / area;
        let u_min = p
            .iter()
            .map(|q| q.u)
            .fold(f32::INFINITY, f32::min)
            .ceil()
            .max(0.0);
        let u_max = p
            .iter()
            .map(|q| q.u)
            .fold(f32::NEG_INFINITY, f32::max)
            .floor()
            .min(self.width as f32 - 1.0);
        let v_min = p
            .iter()
            .map(|q| q.v)
            .fold(f32::INFINITY, f32::min)
            .ceil()
            .max(0.0);
        let v_max = p
            .iter()
            .map(|q| q.v)
            .fold(f32::NEG_INFINITY, f32::max)
            .floor()
            .min(self.height as f32 - 1.0);
        if u_min > u_max || v_min > v_max {
            return;
        }
        let iz = [1.0 / p[0].z, 1.0 / p[1].z, 1.0 / p[2].z];
        let edge = |a: &Projected, b: &Projected, x: f32, y: f32| {
            (b.u - a.u) * (y - a.v) - (b.v - a.v) * (x - a.u)
        };
        for y in v_min as usize..=v_max as usize {
            let yf = y as f32;
            for x in u_min as usize..=u_max as usize {
                let xf = x as f32;
                let w0 = edge(&p[1], &p[2], xf, yf) * inv_area;
                let w1 = edge(&p[2], &p[0], xf, yf) * inv_area;
                let w2 = 1.0 - w0 - w1;
                if w0 < -1e-6 || w1 < -1e-6 || w2 < -1e-6 {
                    continue;
                }
                let (b0, b1, b2) = (w0 * iz[0], w1 * iz[1], w2 * iz[2]);
                let inv_z = b0 + b1 + b2;
                let z = 1.0 / inv_z;
                let k = y * self.width + x;
                if z < self.depth[k] {
                    self.depth[k] = z;
                    self.point[k] =
                        std::array::from_fn(|c| (b0 * a[0][c] + b1 * a[1][c] + b2 * a[2][c]) * z);
                    self.object[k] = object;
                }
            }
        }
    }
}

/// Buffers reused from view to view (one per worker thread).
pub struct Scratch {
    target: Target,
    linear: Vec<[f32; 3]>,
    tmp: Vec<[f32; 3]>,
}

impl Scratch {
    pub fn new() -> Self {
        Self {
            target: Target::new(0, 0),
            linear: Vec::new(),
            tmp: Vec::new(),
        }
    }
}

impl Default for Scratch {
    fn default() -> Self {
        Self::new()
    }
}

/// Render the scene through `camera` at pose `world_from_cam`.
pub fn render_view(
    scene: &Scene<'_>,
    camera: &Camera,
    world_from_cam: &Isometry3<f64>,
    sensor: &Sensor,
    scratch: &mut Scratch,
    rng: &mut impl Rng,
) -> View {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let proj = Projector::new(camera, world_from_cam);
    let target = &mut scratch.target;
    target.reset(w, h);
    rasterise_reef(scene.reef, &proj, target);
    for (k, (fish, mesh)) in scene.fish.iter().zip(scene.fish_mesh).enumerate() {
        let pose = fish.pose(scene.t_s);
        let world: Vec<Vector3<f64>> = mesh
            .vertices
            .iter()
            .map(|v| pose * nalgebra::Point3::from(*v))
            .map(|p| p.coords)
            .collect();
        let projected: Vec<Option<Projected>> = world.iter().map(|p| proj.project(p)).collect();
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| i as usize);
            if let (Some(pa), Some(pb), Some(pc)) = (projected[a], projected[b], projected[c]) {
                let attr = [a, b, c].map(|i| world[i].cast::<f32>().into());
                target.triangle([pa, pb, pc], attr, (k + 1) as u8);
            }
        }
    }
    scratch.linear.resize(w * h, [0.0; 3]);
    shade(
        scene,
        camera,
        world_from_cam,
        target,
        sensor,
        &mut scratch.linear,
    );
    let sediment_cover = scene.plume.as_ref().map_or(0.0, |p| {
        composite_plume(
            p,
            scene,
            camera,
            world_from_cam,
            target,
            sensor,
            &mut scratch.linear,
        )
    });
    draw_snow(
        scene,
        &proj,
        camera,
        world_from_cam,
        target,
        &mut scratch.linear,
    );
    blur3(&mut scratch.linear, &mut scratch.tmp, w, h);
    let image = finish(&scratch.linear, w, h, sensor, rng);
    View {
        image,
        depth_m: target.depth.clone(),
        sediment_cover,
    }
}

/// Blend the plume into the linear image `out` (see [`plume`]); returns the share of pixels
/// covered.
fn composite_plume(
    plume: &PlumeState,
    scene: &Scene<'_>,
    camera: &Camera,
    world_from_cam: &Isometry3<f64>,
    target: &Target,
    sensor: &Sensor,
    out: &mut [[f32; 3]],
) -> f64 {
    let (w, h) = (target.width, target.height);
    let f3 = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    let centre = f3(world_from_cam.translation.vector);
    let lamp_pos = f3(scene.lamp.world_from_lamp.translation.vector);
    let lamp_axis = f3(scene.lamp.world_from_lamp.rotation * Vector3::z());
    let (inv_fx, inv_fy) = ((1.0 / camera.fx) as f32, (1.0 / camera.fy) as f32);
    let (cx, cy) = (camera.cx as f32, camera.cy as f32);
    let mut covered = 0usize;
    for y in 0..h {
        let yn = (y as f32 - cy) * inv_fy;
        for x in 0..w {
            let k = y * w + x;
            if target.object[k] == NO_HIT {
                continue;
            }
            let ray = plume::march(
                plume,
                centre,
                target.point[k],
                lamp_pos,
                lamp_axis,
                scene.lamp.power,
            );
            if ray.transmittance >= 1.0 {
                continue;
            }
            if 1.0 - ray.transmittance >= plume::COVER_MIN_OPACITY {
                covered += 1;
            }
            let v = vignette((x as f32 - cx) * inv_fx, yn, sensor.gain);
            out[k] = std::array::from_fn(|c| out[k][c] * ray.transmittance + ray.radiance[c] * v);
        }
    }
    covered as f64 / (w * h).max(1) as f64
}

fn rasterise_reef(reef: &Reef, proj: &Projector<'_>, target: &mut Target) {
    let n = BLOCK_CELLS + 1;
    let mut cache: Vec<Option<Projected>> = vec![None; n * n];
    let mut world: Vec<[f32; 3]> = vec![[0.0; 3]; n * n];
    for bj in 0..reef.blocks_y {
        for bi in 0..reef.blocks_x {
            let bounds = reef.block(bi, bj);
            let (i0, j0) = (bi * BLOCK_CELLS, bj * BLOCK_CELLS);
            let (i1, j1) = (
                (i0 + BLOCK_CELLS).min(reef.nx - 1),
                (j0 + BLOCK_CELLS).min(reef.ny - 1),
            );
            let lo = Vector3::new(
                reef.x0 + i0 as f64 * reef.cell_m,
                reef.y0 + j0 as f64 * reef.cell_m,
                f64::from(bounds.z_min),
            );
            let hi = Vector3::new(
                reef.x0 + i1 as f64 * reef.cell_m,
                reef.y0 + j1 as f64 * reef.cell_m,
                f64::from(bounds.z_max),
            );
            if !proj.box_visible(&lo, &hi) {
                continue;
            }
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let v = reef.vertex(i, j);
                    let k = (j - j0) * n + (i - i0);
                    cache[k] = proj.project(&v);
                    world[k] = [v.x as f32, v.y as f32, v.z as f32];
                }
            }
            for j in j0..j1 {
                for i in i0..i1 {
                    let k00 = (j - j0) * n + (i - i0);
                    let (k10, k01, k11) = (k00 + 1, k00 + n, k00 + n + 1);
                    if let (Some(a), Some(b), Some(c)) = (cache[k00], cache[k10], cache[k11]) {
                        target.triangle([a, b, c], [world[k00], world[k10], world[k11]], 0);
                    }
                    if let (Some(a), Some(b), Some(c)) = (cache[k00], cache[k11], cache[k01]) {
                        target.triangle([a, b, c], [world[k00], world[k11], world[k01]], 0);
                    }
                }
            }
        }
    }
}

/// cos^4-like vignetting (times the camera's gain) at normalised image coordinates `(xn, yn)`,
/// from the pixel's (approximate) ray angle.
#[inline]
fn vignette(xn: f32, yn: f32, gain: f32) -> f32 {
    let c2 = 1.0 / (1.0 + xn * xn + yn * yn);
    (0.35 + 0.65 * c2 * c2) * gain
}

/// A view with no texture at all (a sediment cloud or open water, [`super::Blackout`]): every
/// pixel sees the veiling light `B` of `water`, then vignetting, optics blur, sensor noise and
/// gamma as [`render_view`] applies them. The depth is `+inf` everywhere.
pub fn render_veil(
    water: &Water,
    camera: &Camera,
    sensor: &Sensor,
    scratch: &mut Scratch,
    rng: &mut impl Rng,
) -> View {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let (inv_fx, inv_fy) = ((1.0 / camera.fx) as f32, (1.0 / camera.fy) as f32);
    let (cx, cy) = (camera.cx as f32, camera.cy as f32);
    scratch.linear.clear();
    scratch.linear.extend((0..w * h).map(|k| {
        let (x, y) = ((k % w) as f32, (k / w) as f32);
        let v = vignette((x - cx) * inv_fx, (y - cy) * inv_fy, sensor.gain);
        water.backscatter.map(|b| b * v)
    }));
    blur3(&mut scratch.linear, &mut scratch.tmp, w, h);
    View {
        image: finish(&scratch.linear, w, h, sensor, rng),
        depth_m: vec![f32::INFINITY; w * h],
        sediment_cover: 0.0,
    }
}

/// Linear radiance of every pixel into `out`. Object ids: 0 is the reef, `1 + k` is fish `k`.
fn shade(
    scene: &Scene<'_>,
    camera: &Camera,
    world_from_cam: &Isometry3<f64>,
    target: &Target,
    sensor: &Sensor,
    out: &mut [[f32; 3]],
) {
    let (w, h) = (target.width, target.height);
    let water = scene.water;
    let f3 = |v: Vector3<f64>| [v.x as f32, v.y as f32, v.z as f32];
    let centre = f3(world_from_cam.translation.vector);
    let lamp_pos = f3(scene.lamp.world_from_lamp.translation.vector);
    let lamp_axis = f3(scene.lamp.world_from_lamp.rotation * Vector3::z());
    let power = scene.lamp.power;
    let fish_poses: Vec<Isometry3<f64>> = scene.fish.iter().map(|f| f.pose(scene.t_s)).collect();
    let dot = |a: [f32; 3], b: [f32; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let (inv_fx, inv_fy) = ((1.0 / camera.fx) as f32, (1.0 / camera.fy) as f32);
    let (cx, cy) = (camera.cx as f32, camera.cy as f32);
    for y in 0..h {
        let yn = (y as f32 - cy) * inv_fy;
        for x in 0..w {
            let k = y * w + x;
            let vignette = vignette((x as f32 - cx) * inv_fx, yn, sensor.gain);
            let obj = target.object[k];
            if obj == NO_HIT {
                out[k] = water.backscatter.map(|b| b * vignette);
                continue;
            }
            let p = target.point[k];
            let (albedo, normal) = if obj == 0 {
                (
                    scene.reef.albedo_at(p[0], p[1]),
                    scene.reef.normal_at(p[0], p[1]),
                )
            } else {
                let fish = &scene.fish[usize::from(obj) - 1];
                let pose = &fish_poses[usize::from(obj) - 1];
                let p64 = nalgebra::Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                let local = pose.inverse_transform_point(&p64).coords;
                (fish.albedo(&local), f3(pose.rotation * fish.normal(&local)))
            };
            let view = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            let r = dot(view, view).sqrt();
            let to_lamp = [lamp_pos[0] - p[0], lamp_pos[1] - p[1], lamp_pos[2] - p[2]];
            let d2 = dot(to_lamp, to_lamp).max(1e-6);
            let d = d2.sqrt();
            let cos_inc = (dot(normal, to_lamp) / d).max(0.0);
            let spot = (-dot(lamp_axis, to_lamp) / d).max(0.0);
            let e_lamp = power * spot * spot * cos_inc / d2;
            let up = 0.5 + 0.5 * normal[2];
            out[k] = std::array::from_fn(|c| {
                let eta = water.eta_per_m[c];
                let t_view = (-eta * r).exp();
                let t_lamp = (-eta * d).exp();
                let j = albedo[c] * (e_lamp * t_lamp + water.ambient[c] * up);
                (j * t_view + water.backscatter[c] * (1.0 - t_view)) * vignette
            });
        }
    }
}

fn draw_snow(
    scene: &Scene<'_>,
    proj: &Projector<'_>,
    camera: &Camera,
    world_from_cam: &Isometry3<f64>,
    target: &Target,
    img: &mut [[f32; 3]],
) {
    let (w, h) = (target.width as i64, target.height as i64);
    let centre = world_from_cam.translation.vector;
    let lamp_pos = scene.lamp.world_from_lamp.translation.vector;
    let lamp_axis = scene.lamp.world_from_lamp.rotation * Vector3::z();
    for flake in scene.snow {
        let p = flake.position(scene.t_s);
        let Some(q) = proj.project(&p) else { continue };
        let (cu, cv) = (q.u.round() as i64, q.v.round() as i64);
        if cu < -8 || cv < -8 || cu >= w + 8 || cv >= h + 8 {
            continue;
        }
        let sigma = ((camera.fx as f32) * flake.radius_m as f32 / q.z).clamp(0.5, 6.0);
        let reach = (2.5 * sigma).ceil() as i64;
        let to_lamp = lamp_pos - p;
        let d = to_lamp.norm();
        let spot = lamp_axis.dot(&(-to_lamp / d.max(1e-9))).max(0.0).powi(2);
        let e = scene.lamp.power * (spot / (d * d).max(1e-4)) as f32;
        let r = (p - centre).norm() as f32;
        let water = scene.water;
        let radiance: [f32; 3] =
            std::array::from_fn(|c| 0.9 * e * (-water.eta_per_m[c] * (d as f32 + r)).exp());
        // Small flakes cover only part of a pixel.
        let coverage = ((camera.fx as f32) * flake.radius_m as f32 / q.z / sigma)
            .min(1.0)
            .powi(2);
        for y in (cv - reach).max(0)..=(cv + reach).min(h - 1) {
            for x in (cu - reach).max(0)..=(cu + reach).min(w - 1) {
                let k = (y * w + x) as usize;
                if target.depth[k] <= q.z {
                    continue;
                }
                let (dx, dy) = (x as f32 - q.u, y as f32 - q.v);
                let alpha = coverage * (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
                for c in 0..3 {
                    img[k][c] += alpha * (radiance[c] - img[k][c]);
                }
            }
        }
    }
}

/// The optics PSF: a separable [0.15 0.7 0.15] kernel (sigma about 0.55 px), edges clamped;
/// in place, with `tmp` as scratch.
fn blur3(img: &mut [[f32; 3]], tmp: &mut Vec<[f32; 3]>, w: usize, h: usize) {
    tmp.resize(w * h, [0.0; 3]);
    for y in 0..h {
        let row = &img[y * w..(y + 1) * w];
        for x in 0..w {
            let (l, r) = (row[x.saturating_sub(1)], row[(x + 1).min(w - 1)]);
            tmp[y * w + x] = std::array::from_fn(|c| 0.15 * (l[c] + r[c]) + 0.7 * row[x][c]);
        }
    }
    for y in 0..h {
        let (up, down) = (y.saturating_sub(1), (y + 1).min(h - 1));
        for x in 0..w {
            let (a, b, m) = (tmp[up * w + x], tmp[down * w + x], tmp[y * w + x]);
            img[y * w + x] = std::array::from_fn(|c| 0.15 * (a[c] + b[c]) + 0.7 * m[c]);
        }
    }
}

/// Shot and read noise, gamma 1/2.2, 8-bit quantisation; gray cameras see luminance.
fn finish(
    img: &[[f32; 3]],
    w: usize,
    h: usize,
    sensor: &Sensor,
    rng: &mut impl Rng,
) -> DynamicImage {
    // Gamma through a table of 4096 linear steps (finer than the 8-bit output needs).
    const STEPS: usize = 4096;
    let lut: Vec<u8> = (0..=STEPS)
        .map(|i| ((i as f32 / STEPS as f32).powf(1.0 / 2.2) * 255.0).round() as u8)
        .collect();
    let read2 = sensor.read_noise_e * sensor.read_noise_e;
    let inv_well = 1.0 / sensor.full_well_e;
    let mut noisy = |v: f32| -> u8 {
        let e = v.max(0.0) * sensor.full_well_e;
        let n: f32 = StandardNormal.sample(rng);
        let v = ((e + (e + read2).sqrt() * n) * inv_well).clamp(0.0, 1.0);
        lut[(v * STEPS as f32 + 0.5) as usize]
    };
    if sensor.color {
        let mut out = RgbImage::new(w as u32, h as u32);
        for (px, v) in out.pixels_mut().zip(img) {
            px.0 = [noisy(v[0]), noisy(v[1]), noisy(v[2])];
        }
        DynamicImage::ImageRgb8(out)
    } else {
        let mut out = GrayImage::new(w as u32, h as u32);
        for (px, v) in out.pixels_mut().zip(img) {
            px.0 = [noisy(0.299 * v[0] + 0.587 * v[1] + 0.114 * v[2])];
        }
        DynamicImage::ImageLuma8(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::rigfile::Rig;
    use crate::sim::reef::ReefParams;
    use nalgebra::{Translation3, UnitQuaternion};
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    /// Depth along a pixel's ray by marching and bisecting on the true surface.
    fn ray_cast_depth(
        reef: &Reef,
        camera: &Camera,
        world_from_cam: &Isometry3<f64>,
        u: f64,
        v: f64,
    ) -> Option<f64> {
        let ray_in_cam = camera.unproject(&Vector2::new(u, v)).ok()?;
        let origin = world_from_cam.translation.vector;
        let dir = world_from_cam.rotation * ray_in_cam;
        let above = |t: f64| {
            let p = origin + dir * t;
            reef.height_at(p.x, p.y).map(|h| p.z - h)
        };
        let (mut t0, step) = (0.3, 0.002);
        while t0 < 5.0 {
            let t1 = t0 + step;
            if above(t1)? < 0.0 {
                let (mut lo, mut hi) = (t0, t1);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if above(mid)? > 0.0 {
                        lo = mid
                    } else {
                        hi = mid
                    }
                }
                return Some(0.5 * (lo + hi));
            }
            t0 = t1;
        }
        None
    }

    #[test]
    fn rendered_depth_equals_ray_cast_on_the_true_surface() {
        let rig = Rig::load("aquasensor-v1").unwrap();
        let camera = &rig.calib.cameras[1].camera; // distorted, off-centre principal point
        let reef = Reef::generate(
            (-1.5, 1.5),
            (-1.2, 1.2),
            &ReefParams::default(),
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        // Looking down from 1.5 m, tilted by a few degrees.
        let world_from_cam = Isometry3::from_parts(
            Translation3::new(0.1, -0.05, 1.5),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.08, -0.05, 0.3),
        );
        let scene = Scene::reef_only(&reef, Water::clear(), world_from_cam, 1.9);
        let sensor = Sensor::new(false, 1.0);
        let view = render_view(
            &scene,
            camera,
            &world_from_cam,
            &sensor,
            &mut Scratch::new(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        let mut errors = Vec::new();
        for v in (0..camera.height).step_by(23) {
            for u in (0..camera.width).step_by(29) {
                let rendered = f64::from(view.depth_m[(v * camera.width + u) as usize]);
                let cast =
                    ray_cast_depth(&reef, camera, &world_from_cam, f64::from(u), f64::from(v))
                        .expect("the ray meets the reef");
                errors.push((rendered - cast).abs());
            }
        }
        errors.sort_by(f64::total_cmp);
        let p95 = errors[errors.len() * 95 / 100];
        assert!(errors.len() > 400);
        assert!(
            errors[errors.len() / 2] < 1e-5,
            "median depth error {} m",
            errors[errors.len() / 2]
        );
        // Only pixels on occlusion edges may differ (the step of the ray march skips slivers).
        assert!(p95 < 1e-4, "95th percentile depth error {p95} m");
    }

    #[test]
    fn open_water_shows_the_veiling_light() {
        let rig = Rig::load("aquasensor-v1").unwrap();
        let camera = &rig.calib.cameras[0].camera;
        let reef = Reef::generate(
            (-0.5, 0.5),
            (-0.5, 0.5),
            &ReefParams::default(),
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        // Looking up at the surface: nothing but water.
        let world_from_cam =
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.5), UnitQuaternion::identity());
        let scene = Scene::reef_only(&reef, Water::turbid(), world_from_cam, 1.9);
        let sensor = Sensor::new(true, 1.0);
        let view = render_view(
            &scene,
            camera,
            &world_from_cam,
            &sensor,
            &mut Scratch::new(),
            &mut ChaCha8Rng::seed_from_u64(1),
        );
        assert!(view.depth_m.iter().all(|d| d.is_infinite()));
        let rgb = view.image.to_rgb8();
        let centre = rgb.get_pixel(camera.width / 2, camera.height / 2).0;
        // Turbid water is green-grey: green and blue above red.
        assert!(centre[1] > centre[0] && centre[2] > centre[0], "{centre:?}");
    }

    #[test]
    fn veil_is_the_open_water_view() {
        // With nothing in view, render_view and render_veil see the same light through the same
        // vignetting, blur, noise and gamma: the images are byte-identical for one noise seed.
        let rig = Rig::load("aquasensor-v1").unwrap();
        let camera = &rig.calib.cameras[1].camera;
        let reef = Reef::generate(
            (-0.5, 0.5),
            (-0.5, 0.5),
            &ReefParams::default(),
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        let world_from_cam =
            Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.5), UnitQuaternion::identity());
        for (water, color) in [(Water::clear(), false), (Water::turbid(), true)] {
            let scene = Scene::reef_only(&reef, water, world_from_cam, 1.9);
            let sensor = Sensor::new(color, 0.96);
            let mut scratch = Scratch::new();
            let open = render_view(
                &scene,
                camera,
                &world_from_cam,
                &sensor,
                &mut scratch,
                &mut ChaCha8Rng::seed_from_u64(9),
            );
            let veil = render_veil(
                &water,
                camera,
                &sensor,
                &mut scratch,
                &mut ChaCha8Rng::seed_from_u64(9),
            );
            assert_eq!(open.image, veil.image);
            assert!(veil.depth_m.iter().all(|d| d.is_infinite()));
        }
    }
}
