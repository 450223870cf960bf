//! The main job as a library type: a recording in, the trajectory, the map and `summary.json`
//! out. `process`, `demo` and `compare` call [`run`]; the command line only parses flags into a
//! [`JobConfig`] and prints the [`Summary`]. Progress and cancellation go through an
//! [`Observer`].
//!
//! The steps, each in its own file:
//! 1. [`inputs`]: the recording, its calibration, the cameras of the mode, the ground truth
//!    (scoring only), the inertial aid and the start's level.
//! 2. `stages`: the frames through four threads (loader with the enhancement, front end,
//!    odometry, map), each keeping the frames' order, so the results equal a serial run.
//! 3. `map`: the map's sampling and carving policy, and the final map (carve, prune, cloud,
//!    octree, mesh).
//! 4. `outputs`: the trajectories, `frames.csv`, the errors against the truth and the summary.
//! 5. [`viz`]: `viz.mcap`, the run for Foxglove; `page`: `report.html` ([`crate::report`]).
//!
//! Errors follow [`crate::error`]: bad input is a [`crate::error::BadInput`] in the chain.

pub mod inputs;
mod map;
mod mono;
mod outputs;
mod page;
pub use page::REPORT_FILE;
mod stages;
pub mod viz;

use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use crate::enhance::Method;
use crate::error::{bad_argument, bad_input};
use crate::eval::AteSummary;
use crate::odometry::{FrameStatus, StageMs, StereoOdometry, VoParams};
use crate::rig::rigfile::Mode;

/// What to run: the flags of `process`.
#[derive(Debug, Clone, PartialEq)]
pub struct JobConfig {
    /// An EuRoC/ASL folder (holding `mav0/`, or `mav0/` itself), or a ROS 2 bag (an `.mcap`
    /// file or a rosbag2 folder).
    pub input: PathBuf,
    /// Output folder.
    pub out: PathBuf,
    /// A bag's topics (the defaults: [`crate::io::bag`]); those given here win over the rig's.
    pub topics: crate::io::bag::BagTopics,
    /// A rig: a shipped rig's name (`aquasensor-v1`) or a rig file (`rigs/*.toml`). Its camera
    /// and IMU folders or topics name the streams, its mode is the default mode, and its
    /// calibration is used when neither `calib` nor the recording gives one.
    pub rig: Option<String>,
    /// Calibration to use instead of the recording's own (a file in any format
    /// [`crate::io::calib_files`] reads, or an EuRoC folder).
    pub calib: Option<PathBuf>,
    /// The format of `calib`.
    pub calib_format: crate::io::calib_files::CalibFormat,
    /// Processing mode (`None`: what the cameras allow).
    pub mode: Option<Mode>,
    /// Largest disparity searched (rectified pixels; `None`: from the calibration).
    pub max_disp: Option<u32>,
    /// The enhancement every image goes through before rectification.
    pub enhance: Method,
    /// Vision only: no gyro, accelerometer or orientation sensor.
    pub no_imu: bool,
    /// Ground truth (TUM) to score against, when the recording carries none.
    pub gt: Option<PathBuf>,
    /// The camera of the monocular mode (`None`: cam0).
    pub camera: Option<usize>,
}

impl JobConfig {
    /// The defaults of `process INPUT --out OUT`.
    pub fn new(input: impl Into<PathBuf>, out: impl Into<PathBuf>) -> Self {
        Self {
            input: input.into(),
            out: out.into(),
            topics: crate::io::bag::BagTopics::default(),
            rig: None,
            calib: None,
            calib_format: crate::io::calib_files::CalibFormat::Auto,
            mode: None,
            max_disp: None,
            enhance: Method::None,
            no_imu: false,
            gt: None,
            camera: None,
        }
    }
}

/// What a running job tells its caller; every method has a default that does nothing.
pub trait Observer: Sync {
    /// The job will process `frames` frames.
    fn started(&self, _frames: usize) {}
    /// One more frame went through the odometry.
    fn frame_done(&self, _status: &FrameStatus) {}
    /// The job moved on to a stage after the frames: `map` (the final map and mesh), `viz`
    /// (`viz.mcap`), `report` (`report.html`).
    fn stage(&self, _name: &'static str) {}
    /// Whether the caller wants the job to stop (checked once per frame; a stopped job
    /// returns an error and writes no outputs).
    fn cancelled(&self) -> bool {
        false
    }
}

/// An observer that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl Observer for Silent {}

/// `summary.json` (PRODUCT.md's keys).
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub frames: usize,
    pub duration_s: f64,
    pub wall_s: f64,
    pub fps: f64,
    pub mode: Mode,
    /// The enhancement every image went through (`none`: the images as recorded).
    pub enhance: Method,
    /// The first frame (index) with a pose from a map: 0 for the stereo paths; `null` when a
    /// monocular run never initialised.
    pub initialization_frame: Option<usize>,
    pub keyframes: usize,
    /// Frames without a measured pose after the initialisation (a monocular run's frames waiting
    /// for a new map after a long loss among them).
    pub tracking_lost_frames: usize,
    /// Points of the map: the fused cloud's (stereo), the triangulated points' (monocular).
    pub map_points: usize,
    /// Mean inliers of the motion solve over the tracked frames.
    pub mean_matches: f64,
    /// The camera of a monocular run.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera: Option<usize>,
    /// Maps a monocular run started (more than one: it was lost long enough to start anew).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub maps: Option<usize>,
    /// Of those, the maps joined into the one given up before them where it was seen again
    /// (`maps - maps_joined` frames of reference in the trajectory).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub maps_joined: Option<usize>,
    /// Lost frames a monocular run found again against its last keyframe.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relocalisations: Option<usize>,
    /// Keyframes a monocular run culled as redundant (`keyframes` counts those it kept).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keyframes_culled: Option<usize>,
    /// Bundle adjustments of the stereo path's local window, and the points (landmarks seen
    /// from two of its keyframes or more) each held on average.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window_adjustments: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub window_mean_points: Option<f64>,
    /// Why a monocular run that never initialised did not (its last attempt's reason, or that
    /// no attempt was made).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub not_initialised: Option<String>,
    /// Which inertial sensor aided the run: `gyro_accel`, `orientation` or `none`.
    pub inertial: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gyro_bias_rad_s: Option<[f64; 3]>,
    /// How far the first gravity measurement of the vision poses and the accelerometer turned
    /// the accelerometer's start level (deg): the acceleration the rig had in the start window
    /// (see `StereoOdometry::correct_tilt`). With an accelerometer.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub levelling_deg: Option<f64>,
    /// The estimated disparity offset at the end (px; see `stereo::offset`).
    pub disparity_offset_px: f64,
    /// Points in `cloud.ply`, leaves of `map.octree`, triangles of `mesh.ply` (0 and 0 for a
    /// monocular run: its map is the triangulated points, without an octree or a mesh).
    pub points: usize,
    pub octree_nodes: usize,
    pub mesh_triangles: usize,
    pub peak_rss_mb: Option<f64>,
    pub stage_ms: ProcessMs,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub ate: Option<AteSummary>,
    /// Mean and 95th-percentile distance of `cloud.ply` to `truth/seabed.ply` (m), and of
    /// `mesh.ply`'s vertices, after the trajectory's SE(3) alignment.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub surface_error_mean_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub surface_error_p95_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesh_surface_error_mean_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesh_surface_error_p95_m: Option<f64>,
}

/// Stage times (ms): the odometry's, and the map's.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ProcessMs {
    /// Enhancing the images (`--enhance`), on the loader's thread.
    pub enhance: f64,
    #[serde(flatten)]
    pub odometry: StageMs,
    pub map: f64,
    pub mesh: f64,
    /// Writing `viz.mcap`.
    pub viz: f64,
    /// Writing `report.html` (its keyframe preview included; after the summary it shows).
    pub report: f64,
}

/// Run the job: every output in `config.out` (`trajectory.tum`, `trajectory_cam0.tum`,
/// `frames.csv`, `cloud.ply`, `map.octree`, `mesh.ply`, `viz.mcap`, `report.html`,
/// `summary.json`), and the summary.
///
/// # Errors
/// Bad input (a [`crate::error::BadInput`] in the chain: an unreadable recording or
/// calibration, a mode the cameras do not allow, a bad flag value), a cancelled job, or an
/// internal failure.
pub fn run(config: &JobConfig, observer: &dyn Observer) -> anyhow::Result<Summary> {
    let wall = Instant::now();
    let inputs = inputs::read(config)?;
    if inputs.mode == Mode::Mono {
        return mono::run(config, inputs, observer, wall);
    }
    if config.max_disp == Some(0) {
        return Err(bad_argument("--max-disp must be at least 1"));
    }
    let mut vo = StereoOdometry::new(
        &inputs.calib,
        &inputs.cameras,
        inputs.start,
        VoParams::default(),
    )
    .map_err(|e| bad_input(config.calib.as_ref().unwrap_or(&config.input), e))?;
    let max_disp = config
        .max_disp
        .unwrap_or_else(|| vo.geometry().default_max_disparity());
    vo = vo.with_disparities(max_disp.saturating_add(1));
    let inertial = match &inputs.aid {
        None => "none",
        Some(a) if a.has_gyro() => "gyro_accel",
        Some(_) => "orientation",
    };
    let mut inputs = inputs;
    if let Some(a) = inputs.aid.take() {
        vo = vo.with_inertial(a);
    }
    std::fs::create_dir_all(&config.out).map_err(|e| bad_input(&config.out, e))?;
    let octree = map::new_octree(&inputs.start)?;
    observer.started(inputs.frames.len());
    let ran = stages::run(
        &mut vo,
        &inputs.frames,
        &inputs.cameras,
        config.enhance,
        octree,
        observer,
    )?;
    observer.stage("map");
    outputs::write_odometry(&config.out, &vo.body_poses, &vo.statuses, &inputs.calib)?;
    let map = map::finish(ran.octree, &ran.rays, &config.out)?;
    let snapshots = ran.snapshots;
    let errors = outputs::score(&inputs, &vo, &map)?;
    let views = viz::Views {
        body_poses: &vo.body_poses,
        statuses: &vo.statuses,
        cloud: Some(&map.positions),
        snapshots: &snapshots,
        mesh: Some(&map.mesh),
        camera: inputs.cameras[0],
    };
    observer.stage("viz");
    let viz_ms = viz::write_viz(&config.out, &inputs.frames, &inputs.calib, &views)?.ms;
    let wall_s = wall.elapsed().as_secs_f64();
    let n = vo.body_poses.len();
    let frames = &inputs.frames;
    let duration_s = (frames[frames.len() - 1].t_ns - frames[0].t_ns) as f64 * 1e-9;
    let mut summary = Summary {
        frames: n,
        duration_s,
        wall_s,
        fps: n as f64 / wall_s.max(1e-9),
        mode: inputs.mode,
        enhance: config.enhance,
        initialization_frame: Some(0),
        keyframes: vo.keyframes,
        tracking_lost_frames: lost_frames(&vo.statuses),
        map_points: map.points,
        mean_matches: mean_matches(&vo.statuses),
        camera: None,
        maps: None,
        maps_joined: None,
        relocalisations: None,
        keyframes_culled: None,
        window_adjustments: Some(vo.window_reports.len()),
        window_mean_points: (!vo.window_reports.is_empty()).then(|| {
            vo.window_reports
                .iter()
                .map(|r| r.points as f64)
                .sum::<f64>()
                / vo.window_reports.len() as f64
        }),
        not_initialised: None,
        inertial,
        gyro_bias_rad_s: vo.gyro_bias_rad_s().map(|b| [b.x, b.y, b.z]),
        levelling_deg: vo.levelling().map(|c| c.angle().to_degrees()),
        disparity_offset_px: vo.disparity_offset_px(),
        points: map.points,
        octree_nodes: map.octree_nodes,
        mesh_triangles: map.mesh_triangles,
        peak_rss_mb: outputs::peak_rss_mb(),
        stage_ms: ProcessMs {
            enhance: ran.enhance_ms,
            odometry: vo.stage_ms,
            map: ran.map_ms + map.ms,
            mesh: map.mesh_ms,
            viz: viz_ms,
            report: 0.0,
        },
        ate: errors.ate,
        surface_error_mean_m: errors.cloud.map(|e| e.mean_m),
        surface_error_p95_m: errors.cloud.map(|e| e.p95_m),
        mesh_surface_error_mean_m: errors.mesh.map(|e| e.mean_m),
        mesh_surface_error_p95_m: errors.mesh.map(|e| e.p95_m),
    };
    observer.stage("report");
    let t_preview = Instant::now();
    let preview = page::stereo_preview(&vo, &inputs, config)?;
    let preview_ms = t_preview.elapsed().as_secs_f64() * 1e3;
    let page_ms = page::write_page(
        config,
        &inputs,
        &summary,
        &views,
        preview.as_ref(),
        crate::eval::Alignment::Se3,
    )?;
    summary.stage_ms.report = preview_ms + page_ms;
    let text = serde_json::to_string_pretty(&summary)?;
    crate::io::atomic::write_bytes_atomic(&config.out.join("summary.json"), text.as_bytes())?;
    Ok(summary)
}

/// Frames lost after the initialisation.
fn lost_frames(statuses: &[FrameStatus]) -> usize {
    statuses
        .iter()
        .skip_while(|s| s.source == crate::odometry::PoseSource::Uninitialised)
        .filter(|s| s.lost)
        .count()
}

/// Mean inliers over the frames tracked after the initialisation (the first frame of a stereo
/// run, which has nothing to match, left out).
fn mean_matches(statuses: &[FrameStatus]) -> f64 {
    let tracked: Vec<usize> = statuses
        .iter()
        .filter(|s| !s.lost && s.inliers > 0)
        .map(|s| s.inliers)
        .collect();
    if tracked.is_empty() {
        return 0.0;
    }
    tracked.iter().sum::<usize>() as f64 / tracked.len() as f64
}
