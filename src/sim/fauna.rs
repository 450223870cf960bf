//! Things that move in the water: drifting marine snow and swimming fish. Both are real 3D
//! objects seen consistently by every camera, and both move independently of the reef: the
//! outliers that robust ego-motion must reject.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, RngExt};

/// One particle of marine snow: a small bright flake drifting with the current, sinking
/// slowly and wobbling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Snowflake {
    pub start_in_world: Vector3<f64>,
    pub drift_m_s: Vector3<f64>,
    pub wobble_m: f64,
    pub wobble_rad_s: f64,
    pub phase_rad: f64,
    pub radius_m: f64,
}

impl Snowflake {
    /// Position at `t_s`.
    pub fn position(&self, t_s: f64) -> Vector3<f64> {
        let a = self.wobble_rad_s * t_s + self.phase_rad;
        self.start_in_world
            + self.drift_m_s * t_s
            + Vector3::new(a.sin(), (1.3 * a).cos(), 0.5 * (0.7 * a).sin()) * self.wobble_m
    }
}

/// Scatter `density_per_m3` flakes through the box `lo..hi`, drifting with `current_m_s`.
pub fn marine_snow(
    lo: Vector3<f64>,
    hi: Vector3<f64>,
    density_per_m3: f64,
    current_m_s: Vector3<f64>,
    rng: &mut impl Rng,
) -> Vec<Snowflake> {
    let volume = (hi - lo).iter().product::<f64>().max(0.0);
    let n = (volume * density_per_m3).round() as usize;
    (0..n)
        .map(|_| {
            let start = Vector3::new(
                rng.random_range(lo.x..hi.x),
                rng.random_range(lo.y..hi.y),
                rng.random_range(lo.z..hi.z),
            );
            // Drifted back by the current so that the box stays populated during the dive.
            Snowflake {
                start_in_world: start,
                drift_m_s: current_m_s
                    + Vector3::new(
                        rng.random_range(-0.01..0.01),
                        rng.random_range(-0.01..0.01),
                        -rng.random_range(0.002..0.01),
                    ),
                wobble_m: rng.random_range(0.002..0.01),
                wobble_rad_s: rng.random_range(0.5..2.0),
                phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
                radius_m: rng.random_range(0.0008..0.003),
            }
        })
        .collect()
}

/// A triangle mesh in an object's own frame.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectMesh {
    pub vertices: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

/// A fish: an ellipsoid body swimming along a wavy path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fish {
    pub start_in_world: Vector3<f64>,
    pub velocity_m_s: Vector3<f64>,
    pub weave_m: f64,
    pub weave_rad_s: f64,
    pub phase_rad: f64,
    /// Semi-axes: length (x, forward), width (y), height (z).
    pub semi_axes_m: Vector3<f64>,
    pub pattern_seed: u64,
}

impl Fish {
    /// `world_from_fish` at `t_s`: x along the swimming direction, z up.
    pub fn pose(&self, t_s: f64) -> Isometry3<f64> {
        let v = self.velocity_m_s;
        let speed = v.xy().norm().max(1e-6);
        let side = Vector3::new(-v.y / speed, v.x / speed, 0.0);
        let a = self.weave_rad_s * t_s + self.phase_rad;
        let position = self.start_in_world + v * t_s + side * (self.weave_m * a.sin());
        let lateral_rate = self.weave_m * self.weave_rad_s * a.cos();
        let heading = v.y.atan2(v.x) + (lateral_rate / speed).atan();
        // A slow pitch as the fish rises and dips.
        let pitch = 0.15 * (0.5 * a).sin();
        Isometry3::from_parts(
            Translation3::from(position),
            UnitQuaternion::from_euler_angles(0.0, pitch, heading),
        )
    }

    /// Linear albedo at a point on the body in fish coordinates: dark vertical bands on a
    /// yellow-silver body, a pale belly.
    pub fn albedo(&self, p_in_fish: &Vector3<f64>) -> [f32; 3] {
        let u = p_in_fish.x / self.semi_axes_m.x;
        let band = (0.5 + 0.5 * (u * 9.0 + (self.pattern_seed % 7) as f64).cos()) as f32;
        let belly = ((-p_in_fish.z / self.semi_axes_m.z).clamp(0.0, 1.0)) as f32;
        let base = [0.70, 0.60, 0.22];
        let dark = [0.08, 0.08, 0.10];
        let k = if band > 0.7 { 1.0 } else { 0.0 };
        std::array::from_fn(|c| {
            let body = base[c] + k * (dark[c] - base[c]);
            body + belly * (0.85 - body)
        })
    }

    /// Outward normal in fish coordinates.
    pub fn normal(&self, p_in_fish: &Vector3<f64>) -> Vector3<f64> {
        let s = self.semi_axes_m;
        Vector3::new(
            p_in_fish.x / (s.x * s.x),
            p_in_fish.y / (s.y * s.y),
            p_in_fish.z / (s.z * s.z),
        )
        .normalize()
    }

    /// The body as a triangle mesh in fish coordinates.
    pub fn mesh(&self, rings: usize, segments: usize) -> ObjectMesh {
        let s = self.semi_axes_m;
        let mut vertices = vec![Vector3::new(s.x, 0.0, 0.0)];
        for r in 1..rings {
            let theta = std::f64::consts::PI * r as f64 / rings as f64;
            for k in 0..segments {
                let phi = std::f64::consts::TAU * k as f64 / segments as f64;
                vertices.push(Vector3::new(
                    s.x * theta.cos(),
                    s.y * theta.sin() * phi.cos(),
                    s.z * theta.sin() * phi.sin(),
                ));
            }
        }
        vertices.push(Vector3::new(-s.x, 0.0, 0.0));
        let last = (vertices.len() - 1) as u32;
        let ring = |r: usize, k: usize| (1 + (r - 1) * segments + k % segments) as u32;
        let mut triangles = Vec::new();
        for k in 0..segments {
            triangles.push([0, ring(1, k), ring(1, k + 1)]);
            triangles.push([last, ring(rings - 1, k + 1), ring(rings - 1, k)]);
        }
        for r in 1..rings - 1 {
            for k in 0..segments {
                triangles.push([ring(r, k), ring(r + 1, k), ring(r + 1, k + 1)]);
                triangles.push([ring(r, k), ring(r + 1, k + 1), ring(r, k + 1)]);
            }
        }
        ObjectMesh {
            vertices,
            triangles,
        }
    }
}

/// Fish that accompany a diver swimming along +x at `diver_speed_m_s` from `x_start`, at
/// `height_m` above the sand: the first swims with the diver (in view most of the dive), the
/// others cross the transect.
pub fn school(
    n: usize,
    diver_speed_m_s: f64,
    height_m: f64,
    duration_s: f64,
    rng: &mut impl Rng,
) -> Vec<Fish> {
    (0..n)
        .map(|k| {
            let length = rng.random_range(0.08..0.14);
            let semi_axes = Vector3::new(length, length * 0.28, length * 0.4);
            if k == 0 {
                Fish {
                    start_in_world: Vector3::new(
                        rng.random_range(-0.3..0.3),
                        rng.random_range(-0.3..0.3),
                        height_m,
                    ),
                    velocity_m_s: Vector3::new(
                        diver_speed_m_s * rng.random_range(0.8..1.2),
                        0.0,
                        0.0,
                    ),
                    weave_m: 0.25,
                    weave_rad_s: std::f64::consts::TAU / rng.random_range(5.0..9.0),
                    phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
                    semi_axes_m: semi_axes,
                    pattern_seed: rng.random(),
                }
            } else {
                // Crosses the transect under the diver at a random time.
                let t_cross = rng.random_range(0.0..duration_s.max(0.1));
                let dir = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
                let speed = rng.random_range(0.2..0.4);
                Fish {
                    start_in_world: Vector3::new(
                        diver_speed_m_s * t_cross,
                        -dir * speed * t_cross,
                        height_m + rng.random_range(-0.15..0.15),
                    ),
                    velocity_m_s: Vector3::new(0.0, dir * speed, 0.0),
                    weave_m: 0.1,
                    weave_rad_s: std::f64::consts::TAU / rng.random_range(3.0..6.0),
                    phase_rad: rng.random_range(0.0..std::f64::consts::TAU),
                    semi_axes_m: semi_axes,
                    pattern_seed: rng.random(),
                }
            }
        })
        .collect()
}
