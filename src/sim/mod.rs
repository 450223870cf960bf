//! The simulator: a seeded synthetic reef dive with exact ground truth (PRODUCT.md section 10).
//!
//! A reef surface with texture ([`reef`]), a rig moving with smooth 6-DOF diver motion
//! ([`motion`]), underwater image formation per colour channel with lens distortion, marine snow,
//! fish and sensor noise ([`render`], [`fauna`]), and IMU samples with noise and bias ([`imu`]).
//! [`simulate`] writes the dive as an EuRoC/ASL folder plus `groundtruth.tum` (body frame),
//! `groundtruth_cam0.tum`, `truth/seabed.ply` (the true surface), `calib.yaml` (the rig's
//! calibration, which the renderer used as truth) and `sim.json` (the parameters).
//!
//! Determinism: every random draw comes from a ChaCha8 stream seeded from `(seed, purpose)`
//! (and the camera and frame for image noise), so the same seed gives byte-identical output
//! however many threads render. Clocks: frame `k` is stamped `T0_NS + round(k / fps * 1e9)`.
//!
//! Events (issue 5, for testing IMU aiding through textureless water): a [`Blackout`] makes the
//! frames in `[start_s, start_s + len_s)` show only the water's veiling light (a sediment cloud:
//! no reef, no fauna, the usual vignetting and sensor noise); a jolt ([`motion::Jolt`]) knocks
//! the diver with a smooth bump of roll and sway, which the ground truth and the IMU include.
//! The world (reef extent, snow, fish) is laid out for the motion without jolts, so a dive with
//! events sees the same reef as the dive without them, and its frames outside the blackouts
//! and jolts are byte-identical to that dive's.
//!
//! Sediment (issue 14, for the sediment classifier and the improved adaptive median): a
//! [`Sediment`] stretch raises a near-bottom plume of brown-grey silt ([`plume`]) that rises
//! from the seabed, grows and drifts across part of the view for the frames stamped in
//! `[start_s, start_s + len_s)`, rendered through the normal image formation of every camera
//! (a blackout frame shows only the veil, plume or not). `sim.json` lists the stretches
//! (`sediment: [{start_s, len_s}]`) and, per camera folder, the frames that hold sediment
//! (`sediment_frames: {"cam0": [frame indices], ...}`): those where at least
//! [`plume::COVER_MIN_FRACTION`] of the pixels see the plume at an opacity of at least
//! [`plume::COVER_MIN_OPACITY`]. Frames outside the stretches are byte-identical to the dive
//! without them.
//!
//! Survey markers (issue 6, the paper's check of measured distances): with
//! [`SimParams::markers`] = `Some(D)` two flat markers (a white disc of radius
//! [`MARKER_DISC_M`] in a black ring out to [`MARKER_RING_M`]) are painted into the reef's albedo
//! ([`reef::Reef::paint_marker`]), so every camera renders them through the normal pipeline.
//! They lie `D` apart horizontally, symmetric about the point `c` where cam0's optical axis meets
//! the mean sand level (z = 0) at a time `t_m` near mid-dive, along cam0's image x axis
//! `u` (made horizontal): `m± = c ± (D / 2) u`, so both are in view together around `t_m`
//! (the diver swims along the image's y axis). Like a diver laying them on open ground, `t_m` is
//! the time in `[0.35, 0.65] * seconds` (31 candidates) where the flatter of the two sites is
//! flattest: the least `max(relief(m+), relief(m-))`, the relief being the height range over the
//! marker's ring. Their true centres are on the rendered surface,
//! `z = h(x, y)` ([`reef::Reef::height_at`]); `sim.json` records them (`markers`) and their true
//! 3D distance (`marker_distance_m`, which differs from `D` by the height difference only). `D`
//! must be more than [`MIN_MARKER_DISTANCE_M`] and at most [`max_marker_distance_m`], 70 % of
//! cam0's horizontal footprint at the diving altitude.

pub mod board;
pub mod fauna;
pub mod imu;
pub mod motion;
pub mod noise;
pub mod pair;
pub mod plume;
pub mod reef;
pub mod render;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use image::ImageEncoder;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use nalgebra::{Isometry3, Vector2, Vector3};
use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use crate::io::euroc::writer::{
    write_camera_sensor_yaml, write_groundtruth_csv, write_image_list, write_imu_csv,
    write_imu_sensor_yaml, write_orientation_csv,
};
use crate::io::euroc::{GroundTruthState, ImuSample};
use crate::io::ply::write_mesh_ply;
use crate::io::tum::{StampedPose, write_tum};
use crate::rig::rigfile::Rig;
use fauna::{Fish, Snowflake};
use imu::InertialRecord;
use motion::{DiverMotion, Jolt, MotionParams};
use reef::{Reef, ReefParams};
use render::{Lamp, Scene, Sensor, Water};

/// Time stamp of the first frame (2023-11-14T22:13:20Z), like EuRoC's absolute stamps.
pub const T0_NS: i64 = 1_700_000_000_000_000_000;

/// How a dive is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum DiveFormat {
    /// An EuRoC/ASL folder (`mav0/`).
    #[default]
    Euroc,
    /// A ROS 2 bag, `dive.mcap` (see [`crate::io::bag::write_bag`]).
    Mcap,
}

/// The bag's name inside a dive folder written as MCAP.
pub const DIVE_BAG: &str = "dive.mcap";

/// Water presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum WaterKind {
    Clear,
    Turbid,
}

impl WaterKind {
    pub fn water(self) -> Water {
        match self {
            Self::Clear => Water::clear(),
            Self::Turbid => Water::turbid(),
        }
    }
}

/// A stretch of textureless frames: every camera sees only the water's veiling light for the
/// frames stamped in `[start_s, start_s + len_s)` (seconds from the first frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blackout {
    pub start_s: f64,
    pub len_s: f64,
}

impl Blackout {
    /// Whether the frame at `rel_ns` (nanoseconds from the first frame) is blacked out; the
    /// ends are rounded to whole nanoseconds, so the test is exact.
    pub fn contains(&self, rel_ns: i64) -> bool {
        let start_ns = (self.start_s * 1e9).round() as i64;
        let end_ns = ((self.start_s + self.len_s) * 1e9).round() as i64;
        (start_ns..end_ns).contains(&rel_ns)
    }
}

impl std::str::FromStr for Blackout {
    type Err = String;

    /// `START:LEN` in seconds, e.g. `4.25:1.5`.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let (start, len) = text
            .split_once(':')
            .ok_or_else(|| format!("expected START:LEN in seconds, got {text:?}"))?;
        let num = |v: &str| {
            v.trim()
                .parse::<f64>()
                .map_err(|e| format!("{v:?} in {text:?} is not a number: {e}"))
        };
        Ok(Self {
            start_s: num(start)?,
            len_s: num(len)?,
        })
    }
}

/// A stretch of a near-bottom sediment plume ([`plume`]) in the frames stamped in
/// `[start_s, start_s + len_s)` (seconds from the first frame); parsed from `START:LEN` as
/// [`Blackout`] is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sediment {
    pub start_s: f64,
    pub len_s: f64,
}

impl std::str::FromStr for Sediment {
    type Err = String;

    /// `START:LEN` in seconds, e.g. `3:3`.
    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let b: Blackout = text.parse()?;
        Ok(Self {
            start_s: b.start_s,
            len_s: b.len_s,
        })
    }
}

/// Parameters of a simulated dive. The event lists (`blackouts`, `jolts`) are empty by default,
/// and then the dive is exactly the one without them.
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    pub seconds: f64,
    /// Frame rate; `None`: the rig's camera rate.
    pub fps: Option<f64>,
    pub seed: u64,
    pub water: WaterKind,
    pub reef: ReefParams,
    pub motion: MotionParams,
    pub fish: usize,
    /// Stretches of textureless frames.
    pub blackouts: Vec<Blackout>,
    /// Stretches of a near-bottom sediment plume.
    pub sediment: Vec<Sediment>,
    /// Centres (seconds from the first frame) of jolts ([`Jolt::at`]).
    pub jolts: Vec<f64>,
    /// Horizontal distance between two painted survey markers (m); `None`: no markers.
    pub markers: Option<f64>,
    /// Scale of the IMU's initial gyro and accelerometer biases (1: the simulator's default,
    /// see [`imu::simulate_inertial`]; 0: none). The same seed draws the same biases, scaled.
    pub imu_bias_scale: f64,
    /// How the dive is written.
    pub format: DiveFormat,
}

impl SimParams {
    /// Whether the frame at `rel_ns` (nanoseconds from the first frame) is blacked out.
    pub fn blacked_out(&self, rel_ns: i64) -> bool {
        self.blackouts.iter().any(|b| b.contains(rel_ns))
    }

    /// Check the events against the dive's length.
    ///
    /// # Errors
    /// [`SimError::BadParameter`] for a blackout or sediment stretch that starts before 0 or
    /// ends after the dive, a non-positive length, a jolt centred outside the dive, or a speed
    /// outside 0-2 m/s.
    pub fn check_events(&self) -> Result<(), SimError> {
        let bad = |what, value, expected| {
            Err(SimError::BadParameter {
                what,
                value,
                expected,
            })
        };
        let stretches = self
            .blackouts
            .iter()
            .map(|b| (true, b.start_s, b.len_s))
            .chain(self.sediment.iter().map(|s| (false, s.start_s, s.len_s)));
        for (blackout, start_s, len_s) in stretches {
            let what = |b: &'static str, s: &'static str| if blackout { b } else { s };
            if !(start_s.is_finite() && start_s >= 0.0 && start_s < self.seconds) {
                return bad(
                    what("blackout START", "sediment START"),
                    start_s,
                    "0 <= START < seconds (seconds from the dive start)",
                );
            }
            if !(len_s.is_finite() && len_s > 0.0) {
                return bad(
                    what("blackout LEN", "sediment LEN"),
                    len_s,
                    "LEN > 0 seconds",
                );
            }
            if start_s + len_s > self.seconds + 1e-9 {
                return bad(
                    what("blackout START + LEN", "sediment START + LEN"),
                    start_s + len_s,
                    "the stretch ends inside the dive: START + LEN <= seconds",
                );
            }
        }
        if !(self.imu_bias_scale.is_finite() && self.imu_bias_scale >= 0.0) {
            return bad("IMU bias scale", self.imu_bias_scale, "a scale >= 0");
        }
        let speed = self.motion.speed_m_s;
        if !(speed.is_finite() && (0.0..=2.0).contains(&speed)) {
            return bad("speed", speed, "0 <= M/S <= 2 (a diver's forward speed)");
        }
        let spin = self.motion.spin_start_s;
        if !(spin.is_finite() && spin >= 0.0 && spin < self.seconds) {
            return bad(
                "spin start",
                spin,
                "0 <= S < seconds (0: no turn on the spot)",
            );
        }
        for &t in &self.jolts {
            if !(t.is_finite() && (0.0..=self.seconds).contains(&t)) {
                return bad(
                    "jolt T",
                    t,
                    "0 <= T <= seconds (seconds from the dive start)",
                );
            }
        }
        Ok(())
    }
}

impl Default for SimParams {
    /// The default dive: 20 s, the rig's frame rate, seed 1, clear water, two fish.
    fn default() -> Self {
        Self {
            seconds: 20.0,
            fps: None,
            seed: 1,
            water: WaterKind::Clear,
            reef: ReefParams::default(),
            motion: MotionParams::default(),
            fish: 2,
            blackouts: Vec::new(),
            sediment: Vec::new(),
            jolts: Vec::new(),
            markers: None,
            imu_bias_scale: 1.0,
            format: DiveFormat::Euroc,
        }
    }
}

/// Errors of a simulation.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{what} = {value} is out of range ({expected})")]
    BadParameter {
        what: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error(
        "markers {distance_m} m apart is out of range ({min_m} < D <= {max_m} m, so that both \
         markers are in cam0's view together)"
    )]
    MarkersOutOfRange {
        distance_m: f64,
        min_m: f64,
        max_m: f64,
    },
    #[error("survey marker at ({x:.3}, {y:.3}) m falls outside the reef")]
    MarkerOffReef { x: f64, y: f64 },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot encode image: {message}")]
    Encode { path: PathBuf, message: String },
    #[error("{0}")]
    Bag(#[from] crate::io::euroc::EurocError),
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// What a simulated dive holds (deterministic: written to `sim.json`).
#[derive(Debug, Clone, Serialize)]
pub struct DiveSummary {
    pub rig: String,
    pub seed: u64,
    pub water: WaterKind,
    pub seconds: f64,
    pub fps: f64,
    pub frames: usize,
    pub cameras: usize,
    pub width: u32,
    pub height: u32,
    pub imu_samples: usize,
    pub path_length_m: f64,
    pub reef_triangles: usize,
    pub marine_snow: usize,
    pub fish: usize,
    /// `[start_s, len_s]` of each blackout (left out when there are none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub blackouts: Vec<[f64; 2]>,
    /// Each sediment stretch (left out when there are none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub sediment: Vec<Sediment>,
    /// Per camera folder (`cam0`, ...), the indices of the frames that hold sediment (see the
    /// module docs; left out without sediment stretches).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sediment_frames: Option<BTreeMap<String, Vec<usize>>>,
    /// Centre of each jolt in seconds (left out when there are none).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub jolts: Vec<f64>,
    /// Length of the turn on the spot at the start (s; left out without one).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub spin_start_s: Option<f64>,
    /// The diver's forward speed (m/s).
    pub speed_m_s: f64,
    /// True centres `[x, y, z]` (m, world) of the survey markers, on the rendered surface (left
    /// out without markers).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub markers: Vec<[f64; 3]>,
    /// True 3D distance between the two markers (m; left out without markers).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub marker_distance_m: Option<f64>,
    /// Scale of the IMU's initial biases (left out at the default, 1).
    #[serde(skip_serializing_if = "is_one")]
    pub imu_bias_scale: f64,
}

fn is_one(x: &f64) -> bool {
    *x == 1.0
}

/// What a simulation wrote, and how long it took.
#[derive(Debug, Clone, Serialize)]
pub struct SimReport {
    #[serde(flatten)]
    pub dive: DiveSummary,
    pub render_s: f64,
    pub wall_s: f64,
}

/// The seeded world of a dive: everything but the images.
pub struct World {
    pub motion: DiverMotion,
    pub reef: Reef,
    pub fish: Vec<Fish>,
    fish_mesh: Vec<fauna::ObjectMesh>,
    pub snow: Vec<Snowflake>,
    pub water: Water,
    /// Maps the lamp's frame (z along its beam) into the body frame.
    pub body_from_lamp: Isometry3<f64>,
    /// True centres of the painted survey markers (empty without markers).
    pub markers: Vec<Vector3<f64>>,
    /// One plume per sediment stretch.
    pub plumes: Vec<plume::Plume>,
}

/// Radius of a survey marker's white disc (m).
pub const MARKER_DISC_M: f64 = 0.03;

/// Outer radius of a survey marker's black ring (m).
pub const MARKER_RING_M: f64 = 0.045;

/// Smallest distance between the two survey markers (m, exclusive).
pub const MIN_MARKER_DISTANCE_M: f64 = 0.1;

/// Largest distance between the two survey markers (m) for `rig` and `motion`: 70 % of cam0's
/// footprint along its image x axis at the diving altitude,
/// `0.7 * 2 * altitude * min(cx, width - cx) / fx`.
pub fn max_marker_distance_m(rig: &Rig, motion: &MotionParams) -> f64 {
    let cam = &rig.calib.cameras[0].camera;
    let half = cam.cx.min(f64::from(cam.width) - cam.cx) / cam.fx;
    0.7 * 2.0 * motion.altitude_m * half
}

/// Height range of `reef` over the disc of radius `radius_m` about `(x, y)` (9 x 9 samples);
/// infinite where part of it is off the reef.
fn relief_m(reef: &Reef, x: f64, y: f64, radius_m: f64) -> f64 {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for j in -4..=4 {
        for i in -4..=4 {
            let (dx, dy) = (f64::from(i) / 4.0 * radius_m, f64::from(j) / 4.0 * radius_m);
            if dx.hypot(dy) > radius_m * 1.0001 {
                continue;
            }
            match reef.height_at(x + dx, y + dy) {
                Some(z) => {
                    lo = lo.min(z);
                    hi = hi.max(z);
                }
                None => return f64::INFINITY,
            }
        }
    }
    hi - lo
}

/// The marker sites of the module docs: the candidate time near mid-dive with the flattest
/// pair of sites ([`marker_sites_at`]).
fn marker_sites(
    reef: &Reef,
    motion: &DiverMotion,
    body_from_cam0: &Isometry3<f64>,
    seconds: f64,
    distance_m: f64,
) -> [(f64, f64); 2] {
    let candidates = 31;
    let mut best = (
        f64::INFINITY,
        marker_sites_at(motion, body_from_cam0, 0.5 * seconds, distance_m),
    );
    for k in 0..candidates {
        let t = seconds * (0.35 + 0.3 * k as f64 / (candidates - 1) as f64);
        let sites = marker_sites_at(motion, body_from_cam0, t, distance_m);
        let relief = sites
            .iter()
            .map(|&(x, y)| relief_m(reef, x, y, MARKER_RING_M))
            .fold(0.0, f64::max);
        if relief < best.0 {
            best = (relief, sites);
        }
    }
    best.1
}

/// `c ± (D / 2) u` about the point `c` where cam0's optical axis at `t_s` meets z = 0, `u`
/// cam0's image x axis made horizontal.
fn marker_sites_at(
    motion: &DiverMotion,
    body_from_cam0: &Isometry3<f64>,
    t_s: f64,
    distance_m: f64,
) -> [(f64, f64); 2] {
    let (c, u) = axis_on_sand(motion, body_from_cam0, t_s);
    let half = 0.5 * distance_m;
    [
        (c.x - half * u.x, c.y - half * u.y),
        (c.x + half * u.x, c.y + half * u.y),
    ]
}

/// The point `c` where cam0's optical axis at `t_s` meets z = 0 and cam0's image x axis `u`
/// made horizontal (unit).
fn axis_on_sand(
    motion: &DiverMotion,
    body_from_cam0: &Isometry3<f64>,
    t_s: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let world_from_cam0 = motion.state(t_s).world_from_body * body_from_cam0;
    let origin = world_from_cam0.translation.vector;
    let axis = world_from_cam0.rotation * Vector3::z();
    // The camera looks down (axis.z < 0); fall back to the point below it otherwise.
    let c = if axis.z < -0.2 {
        origin + axis * (-origin.z / axis.z)
    } else {
        origin
    };
    let x_axis = world_from_cam0.rotation * Vector3::x();
    let h = Vector3::new(x_axis.x, x_axis.y, 0.0);
    let u = if h.norm() > 1e-6 {
        h.normalize()
    } else {
        Vector3::y()
    };
    (c, u)
}

fn rng_for(seed: u64, purpose: &[u64]) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(noise::hash(seed, purpose))
}

const PURPOSE_MOTION: u64 = 1;
const PURPOSE_REEF: u64 = 2;
const PURPOSE_SNOW: u64 = 3;
const PURPOSE_FISH: u64 = 4;
const PURPOSE_IMU: u64 = 5;
const PURPOSE_NOISE: u64 = 6;
const PURPOSE_SEDIMENT: u64 = 7;

impl World {
    /// Build the world for `rig` and `params`.
    ///
    /// # Errors
    /// [`SimError::BadParameter`] for a non-positive duration or events outside the dive
    /// ([`SimParams::check_events`]).
    pub fn new(rig: &Rig, params: &SimParams) -> Result<Self, SimError> {
        if !(params.seconds.is_finite() && params.seconds > 0.0 && params.seconds <= 3600.0) {
            return Err(SimError::BadParameter {
                what: "seconds",
                value: params.seconds,
                expected: "0 < seconds <= 3600",
            });
        }
        params.check_events()?;
        // The diver holds the rig so that cam0 looks straight down at the reef.
        let mount = motion::mount_looking_down(&rig.calib.cameras[0].body_from_cam.rotation);
        // The world is laid out for the motion without jolts (see the module docs).
        let base_motion = DiverMotion::random(
            params.motion,
            mount,
            &mut rng_for(params.seed, &[PURPOSE_MOTION]),
        );
        // The reef covers what any camera can see from anywhere on the path, with margin.
        let (mut lo, mut hi) = (
            Vector3::repeat(f64::INFINITY),
            Vector3::repeat(f64::NEG_INFINITY),
        );
        let steps = (params.seconds * 10.0).ceil() as usize + 10;
        for k in 0..=steps {
            let t = -0.5 + (params.seconds + 1.0) * k as f64 / steps as f64;
            let p = base_motion.state(t).world_from_body.translation.vector;
            lo = lo.inf(&p);
            hi = hi.sup(&p);
        }
        let half_fov = rig
            .calib
            .cameras
            .iter()
            .map(|c| {
                let cam = &c.camera;
                (cam.cx.max(f64::from(cam.width) - cam.cx) / cam.fx)
                    .max(cam.cy.max(f64::from(cam.height) - cam.cy) / cam.fy)
            })
            .fold(0.0, f64::max);
        let margin = params.motion.altitude_m * half_fov * 1.4 + 0.5;
        let mut reef = Reef::generate(
            (lo.x - margin, hi.x + margin),
            (lo.y - margin, hi.y + margin),
            &params.reef,
            &mut rng_for(params.seed, &[PURPOSE_REEF]),
        );
        let mut markers = Vec::new();
        if let Some(distance_m) = params.markers {
            let max_m = max_marker_distance_m(rig, &params.motion);
            if !(distance_m.is_finite()
                && distance_m > MIN_MARKER_DISTANCE_M
                && distance_m <= max_m)
            {
                return Err(SimError::MarkersOutOfRange {
                    distance_m,
                    min_m: MIN_MARKER_DISTANCE_M,
                    max_m: (max_m * 1e3).floor() / 1e3,
                });
            }
            for (x, y) in marker_sites(
                &reef,
                &base_motion,
                &rig.calib.cameras[0].body_from_cam,
                params.seconds,
                distance_m,
            ) {
                let z = reef
                    .height_at(x, y)
                    .ok_or(SimError::MarkerOffReef { x, y })?;
                reef.paint_marker(x, y, MARKER_DISC_M, MARKER_RING_M);
                markers.push(Vector3::new(x, y, z));
            }
        }
        let water = params.water.water();
        let current = Vector3::new(0.04, 0.02, 0.0);
        let drift = current * (params.seconds + 1.0);
        let snow = fauna::marine_snow(
            Vector3::new(lo.x - 1.5 - drift.x, lo.y - 1.5 - drift.y, 0.0),
            Vector3::new(hi.x + 1.5, hi.y + 1.5, hi.z + 0.3),
            water.snow_per_m3,
            current,
            &mut rng_for(params.seed, &[PURPOSE_SNOW]),
        );
        let fish = fauna::school(
            params.fish,
            params.motion.speed_m_s,
            0.55,
            params.seconds,
            &mut rng_for(params.seed, &[PURPOSE_FISH]),
        );
        let fish_mesh = fish.iter().map(|f| f.mesh(12, 20)).collect();
        // Plumes, laid out for the motion without jolts, like the rest of the world.
        let plumes = params
            .sediment
            .iter()
            .enumerate()
            .map(|(j, s)| {
                let (c, u) = axis_on_sand(
                    &base_motion,
                    &rig.calib.cameras[0].body_from_cam,
                    s.start_s + 0.5 * s.len_s,
                );
                plume::Plume {
                    start_s: s.start_s,
                    len_s: s.len_s,
                    centre_mid: Vector2::new(c.x, c.y),
                    x_dir: Vector2::new(u.x, u.y),
                    seed: noise::hash(params.seed, &[PURPOSE_SEDIMENT, j as u64]),
                }
            })
            .collect();
        let motion = base_motion.with_jolts(params.jolts.iter().map(|&t| Jolt::at(t)).collect());
        // The lamp sits beside cam0 and shines along its optical axis.
        let body_from_cam0 = rig.calib.cameras[0].body_from_cam;
        let body_from_lamp = Isometry3::from_parts(
            (body_from_cam0.translation.vector
                + body_from_cam0.rotation * Vector3::new(0.05, -0.08, 0.0))
            .into(),
            body_from_cam0.rotation,
        );
        Ok(Self {
            motion,
            reef,
            fish,
            fish_mesh,
            snow,
            water,
            body_from_lamp,
            markers,
            plumes,
        })
    }

    /// The scene at dive time `t_s` as seen from the body pose at that time.
    pub fn scene(&self, t_s: f64) -> Scene<'_> {
        let world_from_body = self.motion.state(t_s).world_from_body;
        Scene {
            reef: &self.reef,
            fish: &self.fish,
            fish_mesh: &self.fish_mesh,
            snow: &self.snow,
            water: self.water,
            lamp: Lamp {
                world_from_lamp: world_from_body * self.body_from_lamp,
                power: 1.9,
            },
            t_s,
            // Overlapping stretches: the first plume in the list.
            plume: self.plumes.iter().find_map(|p| p.at(t_s)),
        }
    }
}

/// The sensor model of camera `index` of a rig.
pub fn sensor_for(rig: &Rig, index: usize) -> Sensor {
    Sensor::new(
        rig.file.cameras.get(index).is_some_and(|c| c.color),
        [1.0, 0.96, 1.04, 0.98][index % 4],
    )
}

/// Simulate a dive with `rig` and write it under `out` (created if needed). Files are first
/// written to a temporary folder inside `out` and moved into place at the end, so a failed run
/// leaves an earlier dive in `out` intact. `progress(done, total)` is called after each frame.
///
/// # Errors
/// Bad parameters, I/O and encoding errors (naming the file).
pub fn simulate(
    rig: &Rig,
    params: &SimParams,
    out: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SimReport, SimError> {
    let wall = Instant::now();
    let fps = params.fps.unwrap_or_else(|| rig.file.cameras[0].rate_hz);
    if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
        return Err(SimError::BadParameter {
            what: "fps",
            value: fps,
            expected: "0 < fps <= 1000",
        });
    }
    let world = World::new(rig, params)?;
    std::fs::create_dir_all(out).map_err(io_err(out))?;
    let tmp = out.join(format!(".reefmap-simulate-{}", std::process::id()));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(io_err(&tmp))?;
    }
    let result = write_dive(rig, params, fps, &world, &tmp, progress).and_then(|report| {
        if params.format == DiveFormat::Mcap {
            as_bag(rig, &tmp)?;
        }
        Ok(report)
    });
    let report = match result {
        Ok(report) => report,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    // Move into place: replace what an earlier run left under the same names, and the other
    // format's recording (so that `out` holds one).
    let other = match params.format {
        DiveFormat::Euroc => out.join(DIVE_BAG),
        DiveFormat::Mcap => out.join("mav0"),
    };
    if other.is_dir() {
        std::fs::remove_dir_all(&other).map_err(io_err(&other))?;
    } else if other.is_file() {
        std::fs::remove_file(&other).map_err(io_err(&other))?;
    }
    for entry in std::fs::read_dir(&tmp).map_err(io_err(&tmp))? {
        let entry = entry.map_err(io_err(&tmp))?;
        let target = out.join(entry.file_name());
        if target.is_dir() {
            std::fs::remove_dir_all(&target).map_err(io_err(&target))?;
        }
        std::fs::rename(entry.path(), &target).map_err(io_err(&target))?;
    }
    std::fs::remove_dir(&tmp).map_err(io_err(&tmp))?;
    Ok(SimReport {
        wall_s: wall.elapsed().as_secs_f64(),
        ..report
    })
}

/// Turn the EuRoC folder written in `dir` into `dir/dive.mcap` (and remove `dir/mav0`).
fn as_bag(rig: &Rig, dir: &Path) -> Result<(), SimError> {
    let rec = crate::io::euroc::read_euroc_named(
        dir,
        &crate::io::euroc::ReadOptions::default(),
        &rig.folder_names(),
    )?;
    let options = crate::io::bag::BagWriteOptions {
        camera_topics: rig.file.cameras.iter().map(|c| c.topic.clone()).collect(),
        imu_topic: rig.file.imu.as_ref().map(|i| i.topic.clone()),
        ..crate::io::bag::BagWriteOptions::default()
    };
    crate::io::bag::write_bag(&rec, &rig.calib, &dir.join(DIVE_BAG), options)?;
    let mav0 = dir.join("mav0");
    std::fs::remove_dir_all(&mav0).map_err(io_err(&mav0))
}

fn encode_png(image: &image::DynamicImage, path: &Path) -> Result<(), SimError> {
    let mut bytes = Vec::with_capacity(image.as_bytes().len() / 2);
    PngEncoder::new_with_quality(&mut bytes, CompressionType::Fast, FilterType::Sub)
        .write_image(
            image.as_bytes(),
            image.width(),
            image.height(),
            image.color().into(),
        )
        .map_err(|e| SimError::Encode {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    crate::io::atomic::write_bytes_atomic(path, &bytes).map_err(io_err(path))
}

fn write_dive(
    rig: &Rig,
    params: &SimParams,
    fps: f64,
    world: &World,
    dir: &Path,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Result<SimReport, SimError> {
    let mav0 = dir.join("mav0");
    let n_frames = ((params.seconds * fps + 1e-9).floor() as usize).max(1);
    let stamps: Vec<i64> = (0..n_frames)
        .map(|k| T0_NS + (k as f64 / fps * 1e9).round() as i64)
        .collect();
    let rel_s = |t_ns: i64| (t_ns - T0_NS) as f64 * 1e-9;
    for (i, cam) in rig.calib.cameras.iter().enumerate() {
        let folder = mav0.join(&rig.file.cameras[i].folder);
        let data = folder.join("data");
        std::fs::create_dir_all(&data).map_err(io_err(&data))?;
        write_camera_sensor_yaml(
            &folder.join("sensor.yaml"),
            cam,
            fps,
            &format!("reefmap simulated {} ({})", cam.camera.name, rig.file.name),
        )
        .map_err(io_err(&folder))?;
        write_image_list(&folder.join("data.csv"), &stamps).map_err(io_err(&folder))?;
    }

    // Images: frames in parallel, each with its own noise stream.
    let render_start = Instant::now();
    let done = AtomicUsize::new(0);
    let n_cams = rig.calib.cameras.len();
    let holds_sediment: Vec<AtomicBool> = (0..n_cams * n_frames)
        .map(|_| AtomicBool::new(false))
        .collect();
    (0..n_frames).into_par_iter().try_for_each_init(
        render::Scratch::new,
        |scratch, k| -> Result<(), SimError> {
            let t = rel_s(stamps[k]);
            let blank = params.blacked_out(stamps[k] - T0_NS);
            let scene = world.scene(t);
            let world_from_body = world.motion.state(t).world_from_body;
            for (i, cam) in rig.calib.cameras.iter().enumerate() {
                let mut rng = rng_for(params.seed, &[PURPOSE_NOISE, i as u64, k as u64]);
                let view = if blank {
                    render::render_veil(
                        &world.water,
                        &cam.camera,
                        &sensor_for(rig, i),
                        scratch,
                        &mut rng,
                    )
                } else {
                    render::render_view(
                        &scene,
                        &cam.camera,
                        &(world_from_body * cam.body_from_cam),
                        &sensor_for(rig, i),
                        scratch,
                        &mut rng,
                    )
                };
                let path = mav0
                    .join(&rig.file.cameras[i].folder)
                    .join("data")
                    .join(format!("{}.png", stamps[k]));
                if view.sediment_cover >= plume::COVER_MIN_FRACTION {
                    holds_sediment[i * n_frames + k].store(true, Ordering::Relaxed);
                }
                encode_png(&view.image, &path)?;
            }
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, n_frames);
            Ok(())
        },
    )?;
    let render_s = render_start.elapsed().as_secs_f64();

    // Inertial sensor: from half a second before the first frame to half a second after the last.
    let t_last = rel_s(stamps[n_frames - 1]);
    let mut imu_samples = 0;
    let mut gt_bias = Vec::new();
    if let (Some(imu), Some(rig_imu)) = (&rig.calib.imu, &rig.file.imu) {
        let folder = mav0.join(&rig_imu.folder);
        std::fs::create_dir_all(&folder).map_err(io_err(&folder))?;
        write_imu_sensor_yaml(
            &folder.join("sensor.yaml"),
            imu,
            &format!("reefmap simulated {:?} ({})", imu.kind, rig.file.name),
        )
        .map_err(io_err(&folder))?;
        let record = imu::simulate_inertial(
            &world.motion,
            imu,
            T0_NS,
            -0.5,
            t_last + 0.5,
            params.imu_bias_scale,
            &mut rng_for(params.seed, &[PURPOSE_IMU]),
        );
        let csv = folder.join("data.csv");
        match record {
            InertialRecord::Imu(samples) => {
                imu_samples = samples.len();
                let rows: Vec<ImuSample> = samples
                    .iter()
                    .map(|s| ImuSample {
                        t_ns: s.t_ns,
                        gyro_rad_s: s.gyro_rad_s,
                        accel_m_s2: s.accel_m_s2,
                    })
                    .collect();
                write_imu_csv(&csv, &rows).map_err(io_err(&csv))?;
                gt_bias = samples;
            }
            InertialRecord::Orientation(samples) => {
                imu_samples = samples.len();
                write_orientation_csv(&csv, &samples).map_err(io_err(&csv))?;
            }
        }
    }

    // Ground truth: the body state at the IMU rate (EuRoC style) with the true biases, and the
    // body and cam0 poses at every frame (TUM).
    let gt_dir = mav0.join("state_groundtruth_estimate0");
    std::fs::create_dir_all(&gt_dir).map_err(io_err(&gt_dir))?;
    // Without a 6-DOF IMU the state has no biases: the file then has 11 columns.
    let gt_rows: Vec<GroundTruthState> = if gt_bias.is_empty() {
        stamps
            .iter()
            .map(|&t| {
                let s = world.motion.state(rel_s(t));
                GroundTruthState {
                    t_ns: t,
                    world_from_body: s.world_from_body,
                    velocity_in_world_m_s: Some(s.velocity_in_world_m_s),
                    gyro_bias_rad_s: None,
                    accel_bias_m_s2: None,
                }
            })
            .collect()
    } else {
        gt_bias
            .iter()
            .map(|b| {
                let s = world.motion.state(rel_s(b.t_ns));
                GroundTruthState {
                    t_ns: b.t_ns,
                    world_from_body: s.world_from_body,
                    velocity_in_world_m_s: Some(s.velocity_in_world_m_s),
                    gyro_bias_rad_s: Some(b.gyro_bias_rad_s),
                    accel_bias_m_s2: Some(b.accel_bias_m_s2),
                }
            })
            .collect()
    };
    let gt_csv = gt_dir.join("data.csv");
    write_groundtruth_csv(&gt_csv, &gt_rows).map_err(io_err(&gt_csv))?;
    let body_poses: Vec<StampedPose> = stamps
        .iter()
        .map(|&t| StampedPose {
            t_ns: t,
            world_from_frame: world.motion.state(rel_s(t)).world_from_body,
        })
        .collect();
    let cam0_poses = crate::io::tum::reframed(&body_poses, &rig.calib.cameras[0].body_from_cam);
    let path_length_m = body_poses
        .windows(2)
        .map(|w| {
            (w[1].world_from_frame.translation.vector - w[0].world_from_frame.translation.vector)
                .norm()
        })
        .fold(0.0, |a, b| a + b);
    for (name, poses) in [
        ("groundtruth.tum", &body_poses),
        ("groundtruth_cam0.tum", &cam0_poses),
    ] {
        let path = dir.join(name);
        write_tum(&path, poses).map_err(io_err(&path))?;
    }

    // The true surface and the calibration the renderer used.
    let truth = dir.join("truth");
    std::fs::create_dir_all(&truth).map_err(io_err(&truth))?;
    let mesh = world.reef.mesh();
    let seabed = truth.join("seabed.ply");
    write_mesh_ply(
        &seabed,
        &mesh.vertices,
        mesh.colors.as_deref(),
        &mesh.triangles,
    )
    .map_err(io_err(&seabed))?;
    let calib_path = dir.join("calib.yaml");
    crate::io::atomic::write_bytes_atomic(&calib_path, rig.calib.to_yaml_string().as_bytes())
        .map_err(io_err(&calib_path))?;

    let cam0 = &rig.calib.cameras[0].camera;
    let dive = DiveSummary {
        rig: rig.file.name.clone(),
        seed: params.seed,
        water: params.water,
        seconds: params.seconds,
        fps,
        frames: n_frames,
        cameras: rig.calib.cameras.len(),
        width: cam0.width,
        height: cam0.height,
        imu_samples,
        path_length_m,
        reef_triangles: mesh.triangles.len(),
        marine_snow: world.snow.len(),
        fish: world.fish.len(),
        blackouts: params
            .blackouts
            .iter()
            .map(|b| [b.start_s, b.len_s])
            .collect(),
        sediment: params.sediment.clone(),
        sediment_frames: (!params.sediment.is_empty()).then(|| {
            (0..n_cams)
                .map(|i| {
                    let frames = (0..n_frames)
                        .filter(|&k| holds_sediment[i * n_frames + k].load(Ordering::Relaxed))
                        .collect();
                    (rig.file.cameras[i].folder.clone(), frames)
                })
                .collect()
        }),
        jolts: params.jolts.clone(),
        spin_start_s: (params.motion.spin_start_s > 0.0).then_some(params.motion.spin_start_s),
        speed_m_s: params.motion.speed_m_s,
        markers: world.markers.iter().map(|m| [m.x, m.y, m.z]).collect(),
        marker_distance_m: match world.markers.as_slice() {
            [a, b] => Some((a - b).norm()),
            _ => None,
        },
        imu_bias_scale: params.imu_bias_scale,
    };
    let json = dir.join("sim.json");
    let text = serde_json::to_string_pretty(&dive).unwrap_or_default();
    crate::io::atomic::write_bytes_atomic(&json, text.as_bytes()).map_err(io_err(&json))?;
    Ok(SimReport {
        dive,
        render_s,
        wall_s: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blackout_parses_start_colon_len() {
        let b: Blackout = "4.25:1.5".parse().unwrap();
        assert_eq!(
            b,
            Blackout {
                start_s: 4.25,
                len_s: 1.5
            }
        );
        for bad in ["4.25", "a:1", "1:", ":1", "1:2:3"] {
            assert!(bad.parse::<Blackout>().is_err(), "{bad}");
        }
        // Half-open in whole nanoseconds.
        assert!(!b.contains(4_249_999_999));
        assert!(b.contains(4_250_000_000));
        assert!(b.contains(5_749_999_999));
        assert!(!b.contains(5_750_000_000));
    }

    #[test]
    fn events_outside_the_dive_are_bad_parameters() {
        let with = |blackouts: Vec<(f64, f64)>, jolts: Vec<f64>| SimParams {
            seconds: 6.0,
            blackouts: blackouts
                .into_iter()
                .map(|(start_s, len_s)| Blackout { start_s, len_s })
                .collect(),
            jolts,
            ..SimParams::default()
        };
        assert!(
            with(vec![(0.0, 6.0), (2.25, 1.5)], vec![0.0, 3.0, 6.0])
                .check_events()
                .is_ok()
        );
        for params in [
            with(vec![(-0.1, 1.0)], vec![]),
            with(vec![(6.0, 0.5)], vec![]),
            with(vec![(1.0, 0.0)], vec![]),
            with(vec![(1.0, -1.0)], vec![]),
            with(vec![(5.0, 1.5)], vec![]),
            with(vec![(f64::NAN, 1.0)], vec![]),
            with(vec![(1.0, f64::INFINITY)], vec![]),
            with(vec![], vec![-0.5]),
            with(vec![], vec![6.5]),
            with(vec![], vec![f64::NAN]),
        ] {
            assert!(
                matches!(params.check_events(), Err(SimError::BadParameter { .. })),
                "{params:?}"
            );
        }
        let silt = |start_s: f64, len_s: f64| SimParams {
            seconds: 6.0,
            sediment: vec![Sediment { start_s, len_s }],
            ..SimParams::default()
        };
        assert!(silt(0.0, 6.0).check_events().is_ok());
        assert_eq!(
            "3:3".parse::<Sediment>(),
            Ok(Sediment {
                start_s: 3.0,
                len_s: 3.0
            })
        );
        assert!("3".parse::<Sediment>().is_err());
        for params in [
            silt(-0.1, 1.0),
            silt(6.0, 0.5),
            silt(1.0, 0.0),
            silt(5.0, 1.5),
            silt(f64::NAN, 1.0),
        ] {
            assert!(
                matches!(params.check_events(), Err(SimError::BadParameter { .. })),
                "{params:?}"
            );
        }
    }
}
