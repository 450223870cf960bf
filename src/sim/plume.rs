//! Near-bottom sediment plumes (issue 14: frames for the sediment classifier and the improved
//! adaptive median, [`crate::enhance::sediment`]).
//!
//! A plume ([`super::Sediment`], `simulate --sediment START:LEN`) is a cloud of brown-grey silt
//! stirred up from the seabed: a 3D extinction field in the world frame, so every camera of a
//! rig sees the same cloud through its own rays, with parallax. At dive time `t` inside its
//! stretch, with `u = (t - start) / len` in `[0, 1)`:
//!
//! - centre `c(t) = c_mid + x_dir (X_OFFSET_M - DRIFT_M_S (t - t_mid))` on the sand level
//!   (z = 0): `c_mid` is where cam0's optical axis meets z = 0 at mid-stretch `t_mid` and
//!   `x_dir` cam0's image x axis made horizontal, so the cloud drifts across the view while the
//!   diver swims over it;
//! - radius `R(u) = R0 + (R1 - R0) smoothstep(0, 0.6, u)` and height scale
//!   `H(u) = H0 + (H1 - H0) smoothstep(0, 0.7, u)`: it rises from the seabed and grows;
//! - extinction `sigma(p) = A(u) m(p) exp(-max(z, 0) / H(u))` (per metre, the same for R, G and
//!   B), densest on the bottom; `A(u) = TAU_PEAK env(u) / H(u)`, so the column through the
//!   centre has optical depth `TAU_PEAK env(u)` at its densest, with the envelope
//!   `env(u) = smoothstep(0, 0.2, u) (1 - smoothstep(0.8, 1, u))` (it thickens, then settles);
//! - the horizontal mask `m = smoothstep(0, EDGE, 1 - q) (0.75 + 0.25 n)`, `q = |p - c| / R +
//!   0.35 n`, with `n` a fractal value noise ([`super::noise::fbm`], feature size 0.22 m,
//!   seeded by the dive's seed and the plume's index) that moves with the cloud: billowy, soft
//!   edges and clumps, over part of the frame.
//!
//! Rendering ([`super::render`]): along each pixel's ray from the camera to the surface it
//! meets, the field is integrated by the midpoint rule in [`STEPS`] steps over the part of the
//! ray below the plume's top (`4 H`), front to back: each step's opacity
//! `alpha = 1 - e^{-sigma ds}` blends in the silt's single-scattered light
//! `S_c = SEDIMENT_RADIANCE_c * (AMBIENT + (1 - AMBIENT) * lamp)`, `lamp` the rig lamp's beam
//! (spot² / d², 1 on its axis at 1.6 m, at most 2) at that point, and the surface radiance
//! behind is attenuated by the plume's transmittance `T`. The water's own colouring of the
//! silt's light is folded into [`SEDIMENT_RADIANCE`] (a near-bottom cloud seen at about the
//! camera's altitude everywhere), so the cloud keeps its brown-grey tint in clear and turbid
//! water; gray cameras see its luminance as they see everything. Marine snow is drawn after
//! the plume (the flakes drift in the water column above it). Rays that meet nothing (open
//! water) see no plume.
//!
//! Coverage (`sim.json`'s `sediment_frames`): a pixel is covered when the plume's opacity
//! `1 - T` is at least [`COVER_MIN_OPACITY`]; a camera's frame holds sediment when at least
//! [`COVER_MIN_FRACTION`] of its pixels are covered.
//!
//! Determinism: the plume is a pure function of the seed, the base motion and time (no random
//! stream is drawn), so frames outside its stretch are byte-identical to the dive without it.

use nalgebra::{Vector2, Vector3};

use super::noise::fbm;

/// Steps of the midpoint rule along each ray through the plume.
pub const STEPS: usize = 8;
/// Radius of the cloud (m) as it rises, and when grown.
pub const R0_M: f64 = 0.18;
pub const R1_M: f64 = 0.45;
/// Height scale of the density (m) as it rises, and when grown.
pub const H0_M: f64 = 0.04;
pub const H1_M: f64 = 0.30;
/// Peak optical depth of the column through the cloud's centre.
pub const TAU_PEAK: f64 = 1.8;
/// Width of the soft edge, as a fraction of the radius.
pub const EDGE: f32 = 0.45;
/// Offset of the centre at mid-stretch along cam0's image x axis (m).
pub const X_OFFSET_M: f64 = 0.22;
/// Drift of the cloud across the view (m/s, against cam0's image x axis).
pub const DRIFT_M_S: f64 = 0.12;
/// Linear-light radiance of the lit silt (R, G, B): brown-grey.
pub const SEDIMENT_RADIANCE: [f32; 3] = [0.30, 0.235, 0.155];
/// Share of the silt's light that does not depend on the lamp (daylight and multiple
/// scattering).
pub const AMBIENT: f32 = 0.35;
/// Opacity from which a pixel counts as covered by the plume.
pub const COVER_MIN_OPACITY: f32 = 0.3;
/// Covered share of a camera's pixels from which its frame holds sediment.
pub const COVER_MIN_FRACTION: f64 = 0.1;

/// A plume laid out for one [`super::Sediment`] stretch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plume {
    pub start_s: f64,
    pub len_s: f64,
    /// Centre on the sand level at mid-stretch (world x, y; m).
    pub centre_mid: Vector2<f64>,
    /// Unit horizontal direction of cam0's image x axis at mid-stretch.
    pub x_dir: Vector2<f64>,
    /// Seed of the plume's noise.
    pub seed: u64,
}

/// A plume at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlumeState {
    pub centre: [f32; 2],
    pub radius_m: f32,
    pub height_m: f32,
    /// Extinction on the bottom at the centre, before the mask (per metre).
    pub sigma_per_m: f32,
    /// Offset of the noise pattern (moves with the cloud, slowly evolving).
    noise_offset: [f64; 2],
    seed: u64,
}

fn smoothstep(a: f64, b: f64, x: f64) -> f64 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn smoothstep32(a: f32, b: f32, x: f32) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

impl Plume {
    /// The plume at dive time `t_s`; `None` outside its stretch `[start, start + len)`.
    pub fn at(&self, t_s: f64) -> Option<PlumeState> {
        let u = (t_s - self.start_s) / self.len_s;
        if !(0.0..1.0).contains(&u) {
            return None;
        }
        let t_mid = self.start_s + 0.5 * self.len_s;
        let c = self.centre_mid + self.x_dir * (X_OFFSET_M - DRIFT_M_S * (t_s - t_mid));
        let radius = R0_M + (R1_M - R0_M) * smoothstep(0.0, 0.6, u);
        let height = H0_M + (H1_M - H0_M) * smoothstep(0.0, 0.7, u);
        let env = smoothstep(0.0, 0.2, u) * (1.0 - smoothstep(0.8, 1.0, u));
        Some(PlumeState {
            centre: [c.x as f32, c.y as f32],
            radius_m: radius as f32,
            height_m: height as f32,
            sigma_per_m: (TAU_PEAK * env / height) as f32,
            noise_offset: [c.x - 0.05 * t_s, c.y + 0.03 * t_s],
            seed: self.seed,
        })
    }
}

impl PlumeState {
    /// Height of the plume's top (m): above it the density is below `e^-4` of the bottom's.
    pub fn top_m(&self) -> f32 {
        4.0 * self.height_m
    }

    /// Largest horizontal distance from the centre with any density (m).
    pub fn reach_m(&self) -> f32 {
        // q >= |p - c| / R - 0.35 (the noise is in [-1, 1]): nothing beyond 1.35 R.
        1.36 * self.radius_m
    }

    /// Extinction at `p` (world, m), per metre.
    pub fn sigma(&self, p: [f32; 3]) -> f32 {
        let (dx, dy) = (p[0] - self.centre[0], p[1] - self.centre[1]);
        let d = (dx * dx + dy * dy).sqrt();
        if d > self.reach_m() || self.sigma_per_m <= 0.0 {
            return 0.0;
        }
        let n = fbm(
            self.seed,
            f64::from(dx) + self.noise_offset[0],
            f64::from(dy) + self.noise_offset[1],
            0.22,
            3,
            0.5,
        );
        let q = d / self.radius_m + 0.35 * n;
        let mask = smoothstep32(0.0, EDGE, 1.0 - q) * (0.75 + 0.25 * n);
        if mask <= 0.0 {
            return 0.0;
        }
        self.sigma_per_m * mask * (-p[2].max(0.0) / self.height_m).exp()
    }
}

/// What a ray through a plume sees: the plume's transmittance (R, G, B alike) and the silt
/// light it adds (linear, before vignetting).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlumeRay {
    pub transmittance: f32,
    pub radiance: [f32; 3],
}

/// Integrate `plume` along the segment from `from` (the camera) to `to` (the surface point),
/// with the lamp at `lamp_pos` shining along `lamp_axis` with intensity `power` (see the
/// module docs).
pub fn march(
    plume: &PlumeState,
    from: [f32; 3],
    to: [f32; 3],
    lamp_pos: [f32; 3],
    lamp_axis: [f32; 3],
    power: f32,
) -> PlumeRay {
    let clear = PlumeRay {
        transmittance: 1.0,
        radiance: [0.0; 3],
    };
    let top = plume.top_m();
    // Only the part of the ray below the plume's top: s in [s0, 1].
    let dz = to[2] - from[2];
    let s0 = if from[2] <= top {
        0.0
    } else if to[2] >= top || dz >= 0.0 {
        return clear;
    } else {
        (top - from[2]) / dz
    };
    let at = |s: f32| std::array::from_fn::<f32, 3, _>(|c| from[c] + s * (to[c] - from[c]));
    // Cull: the segment's horizontal distance to the centre.
    let (a, b) = (at(s0), to);
    let seg = Vector2::new(b[0] - a[0], b[1] - a[1]);
    let rel = Vector2::new(plume.centre[0] - a[0], plume.centre[1] - a[1]);
    let k = if seg.norm_squared() > 0.0 {
        (rel.dot(&seg) / seg.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    if (rel - seg * k).norm() > plume.reach_m() {
        return clear;
    }
    let len = {
        let v = Vector3::new(b[0] - a[0], b[1] - a[1], b[2] - a[2]);
        v.norm()
    };
    let ds = len / STEPS as f32;
    // Normalisation of the lamp: 1 on its axis at 1.6 m.
    let lamp_norm = 1.6 * 1.6 / power.max(1e-6);
    let (mut t, mut radiance) = (1.0_f32, [0.0_f32; 3]);
    for i in 0..STEPS {
        let s = s0 + (1.0 - s0) * (i as f32 + 0.5) / STEPS as f32;
        let p = at(s);
        let sigma = plume.sigma(p);
        if sigma <= 0.0 {
            continue;
        }
        let alpha = 1.0 - (-sigma * ds).exp();
        let to_lamp = [lamp_pos[0] - p[0], lamp_pos[1] - p[1], lamp_pos[2] - p[2]];
        let d2 =
            (to_lamp[0] * to_lamp[0] + to_lamp[1] * to_lamp[1] + to_lamp[2] * to_lamp[2]).max(1e-4);
        let d = d2.sqrt();
        let spot =
            (-(lamp_axis[0] * to_lamp[0] + lamp_axis[1] * to_lamp[1] + lamp_axis[2] * to_lamp[2])
                / d)
                .max(0.0);
        let lamp = (power * spot * spot / d2 * lamp_norm).min(2.0);
        let light = AMBIENT + (1.0 - AMBIENT) * lamp;
        for c in 0..3 {
            radiance[c] += t * alpha * SEDIMENT_RADIANCE[c] * light;
        }
        t *= 1.0 - alpha;
    }
    PlumeRay {
        transmittance: t,
        radiance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plume() -> Plume {
        Plume {
            start_s: 2.0,
            len_s: 3.0,
            centre_mid: Vector2::new(1.0, -0.5),
            x_dir: Vector2::new(0.0, 1.0),
            seed: 7,
        }
    }

    #[test]
    fn plume_lives_in_its_stretch_and_grows() {
        let p = plume();
        assert!(p.at(1.999).is_none());
        assert!(p.at(5.0).is_none());
        let (early, mid) = (p.at(2.1).unwrap(), p.at(3.5).unwrap());
        assert!(early.radius_m < mid.radius_m && early.height_m < mid.height_m);
        // At mid-stretch the centre is offset along x_dir by X_OFFSET_M.
        assert!((f64::from(mid.centre[1]) - (-0.5 + X_OFFSET_M)).abs() < 1e-6);
        // Denser near the bottom, nothing far away.
        let c = mid.centre;
        let low = mid.sigma([c[0], c[1], 0.0]);
        let high = mid.sigma([c[0], c[1], 0.3]);
        assert!(low > 2.0 * high && high > 0.0, "{low} {high}");
        assert_eq!(mid.sigma([c[0] + 2.0, c[1], 0.0]), 0.0);
    }

    #[test]
    fn a_ray_through_the_centre_is_veiled_and_one_beside_it_is_clear() {
        let s = plume().at(3.5).unwrap();
        let c = s.centre;
        let lamp = [c[0], c[1], 1.6];
        let down = [0.0, 0.0, -1.0];
        let through = march(&s, [c[0], c[1], 1.6], [c[0], c[1], 0.0], lamp, down, 1.9);
        assert!(through.transmittance < 0.6, "{through:?}");
        // Brown-grey: red above green above blue.
        let r = through.radiance;
        assert!(r[0] > r[1] && r[1] > r[2] && r[2] > 0.0, "{r:?}");
        let beside = march(
            &s,
            [c[0] + 1.5, c[1], 1.6],
            [c[0] + 1.5, c[1], 0.0],
            lamp,
            down,
            1.9,
        );
        assert_eq!(beside.transmittance, 1.0);
    }
}
