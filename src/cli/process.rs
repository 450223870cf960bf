//! `reefmap process INPUT --out DIR [--calib FILE] [--mode trinocular|stereo] [--enhance METHOD]
//! [--gt FILE]`:
//! the main job on an EuRoC/ASL folder (a simulated dive or a real recording): stereo or
//! trinocular visual odometry, written as `trajectory.tum` (body frame), `trajectory_cam0.tum`,
//! `frames.csv` (per-frame status) and `summary.json`.

use std::io::IsTerminal;
use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Isometry3;
use serde::Serialize;

use super::{bad_argument, bad_input};
use crate::enhance::{EnhanceParams, Method};
use crate::eval::{AteSummary, ate_se3};
use crate::imu::{BiasParams, InertialAid, InertialData};
use crate::io::euroc::{EurocRecording, ReadOptions, read_euroc};
use crate::io::ply::{read_mesh_ply, write_cloud_ply};
use crate::io::tum::{StampedPose, read_tum, write_tum};
use crate::map::{
    MapPoint, MeshParams, Octree, OctreeParams, PruneParams, extract_mesh, surface_error,
};
use crate::odometry::{StageMs, StereoOdometry, VoParams};
use crate::rig::Calibration;
use crate::rig::rigfile::Mode;

/// Every this many rectified pixels (rows and columns) a frame adds a point to the map.
const MAP_STEP_PX: usize = 4;
/// A frame's free-space rays are cast through the map this many frames later.
const CARVE_DELAY_FRAMES: usize = 45;
/// Every this many map points of a frame casts a free-space ray.
const CARVE_EVERY: usize = 8;
/// The start's level is the accelerometer's mean over this long a window (ns)...
const START_WINDOW_NS: i64 = 500_000_000;
/// ... the first still enough one that begins within this long of the first frame (ns).
const START_SEARCH_NS: i64 = 2_000_000_000;
/// The frames' points wait for the world's levelling (see `VoParams::level_at_first_gravity`)
/// at most this many tracked frames; after them the world stays as it is.
const MAX_WAIT_FOR_LEVEL_FRAMES: usize = 150;
/// Points with a larger depth standard deviation stay out of the map (m).
const MAP_MAX_SIGMA_Z_M: f64 = 0.025;

/// Process a recording into a trajectory.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An EuRoC/ASL folder (holding `mav0/`, or `mav0/` itself).
    pub input: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Calibration to use instead of the recording's `sensor.yaml` files.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Processing mode (default: what the cameras allow).
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Largest disparity searched (rectified pixels). Default from the calibration: enough
    /// for surfaces 1 m from the reference camera (`f b / 1 m`, at least 63, at most 255).
    #[arg(long)]
    pub max_disp: Option<u32>,
    /// Enhance every camera's images with this method before rectification (the time is
    /// `stage_ms.enhance`); colour images are enhanced in colour, then turned gray.
    #[arg(long, value_enum, default_value_t = Method::None)]
    pub enhance: Method,
    /// Vision only: no gyro, accelerometer or orientation sensor (the baseline).
    #[arg(long)]
    pub no_imu: bool,
    /// Ground truth (TUM) to score against, when the recording carries none.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Print `summary.json` on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Serialize)]
struct Summary {
    frames: usize,
    duration_s: f64,
    wall_s: f64,
    fps: f64,
    mode: Mode,
    /// The enhancement every image went through (`none`: the images as recorded).
    enhance: Method,
    keyframes: usize,
    tracking_lost_frames: usize,
    /// Which inertial sensor aided the run: `gyro_accel`, `orientation` or `none`.
    inertial: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    gyro_bias_rad_s: Option<[f64; 3]>,
    /// How far the first gravity measurement of the vision poses and the accelerometer turned
    /// the accelerometer's start level (deg): the acceleration the rig had in the start window
    /// (see `StereoOdometry::correct_tilt`). With an accelerometer.
    #[serde(skip_serializing_if = "Option::is_none")]
    levelling_deg: Option<f64>,
    /// The estimated disparity offset at the end (px; see `stereo::offset`).
    disparity_offset_px: f64,
    /// Fused points in `cloud.ply`, leaves of `map.octree`, triangles of `mesh.ply`.
    points: usize,
    octree_nodes: usize,
    mesh_triangles: usize,
    peak_rss_mb: Option<f64>,
    stage_ms: ProcessMs,
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    ate: Option<AteSummary>,
    /// Mean and 95th-percentile distance of `cloud.ply` to `truth/seabed.ply` (m), and of
    /// `mesh.ply`'s vertices, after the trajectory's SE(3) alignment.
    #[serde(skip_serializing_if = "Option::is_none")]
    surface_error_mean_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    surface_error_p95_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    mesh_surface_error_mean_m: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    mesh_surface_error_p95_m: Option<f64>,
}

/// Stage times (ms): the odometry's, and the map's.
#[derive(Debug, Serialize)]
struct ProcessMs {
    /// Enhancing the images (`--enhance`), on the loader's thread.
    enhance: f64,
    #[serde(flatten)]
    odometry: StageMs,
    map: f64,
    mesh: f64,
}

/// Peak resident memory of this process (MiB), from `/proc/self/status` where there is one.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        let wall = Instant::now();
        let rec = read_euroc(&self.input, &ReadOptions::default())
            .map_err(|e| bad_input(&e.path, &e.kind))?;
        let calib = match &self.calib {
            Some(path) => Calibration::from_yaml_file(path).map_err(|e| bad_input(path, e))?,
            None => rec.calibration.clone().ok_or_else(|| {
                bad_input(
                    &self.input,
                    "no sensor.yaml calibration in the recording: give --calib FILE",
                )
            })?,
        };
        let n_cams = rec.cameras.len().min(calib.cameras.len());
        let mode = self.mode.unwrap_or_else(|| Mode::for_cameras(n_cams));
        let cameras: Vec<usize> = match mode {
            Mode::Trinocular if n_cams >= 3 => vec![0, 1, 2],
            Mode::Stereo if n_cams >= 2 => vec![0, 1],
            Mode::Mono => {
                return Err(bad_argument(
                    "the monocular path is not built yet; use --mode stereo or trinocular",
                ));
            }
            _ => {
                return Err(bad_input(
                    &self.input,
                    format!("{mode:?} mode needs more cameras than the {n_cams} found"),
                ));
            }
        };
        let truth: Option<Vec<StampedPose>> = match (&self.gt, &rec.ground_truth) {
            (Some(path), _) => Some(read_tum(path).map_err(|e| bad_input(path, e))?),
            (None, Some(gt)) => Some(
                gt.states
                    .iter()
                    .map(|s| StampedPose {
                        t_ns: s.t_ns,
                        world_from_frame: s.world_from_body,
                    })
                    .collect(),
            ),
            (None, None) => None,
        };
        let frames = rec.synchronised(crate::io::euroc::DEFAULT_SYNC_TOLERANCE_NS);
        if frames.is_empty() {
            return Err(bad_input(&self.input, "no synchronised camera frames"));
        }
        let aid = if self.no_imu {
            None
        } else {
            inertial_aid(&rec, &calib)
        };
        // The start is the accelerometer's level (or the orientation sensor's attitude), never
        // the ground truth's pose: the truth only scores the run (see `summary.json`), so a
        // recording gives the same trajectory and map with or without it. Without an inertial
        // sensor the start is the identity.
        let level = aid
            .as_ref()
            .and_then(|a| a.level_start(frames[0].t_ns, START_WINDOW_NS, START_SEARCH_NS));
        let start = level.map_or_else(Isometry3::identity, |q| {
            Isometry3::from_parts(nalgebra::Translation3::identity(), q)
        });
        if self.max_disp == Some(0) {
            return Err(bad_argument("--max-disp must be at least 1"));
        }
        let mut vo = StereoOdometry::new(&calib, &cameras, start, VoParams::default())
            .map_err(|e| bad_input(self.calib.as_ref().unwrap_or(&self.input), e))?;
        let max_disp = self
            .max_disp
            .unwrap_or_else(|| vo.geometry().default_max_disparity());
        vo = vo.with_disparities(max_disp.saturating_add(1));
        let inertial = match &aid {
            None => "none",
            Some(a) if a.has_gyro() => "gyro_accel",
            Some(_) => "orientation",
        };
        if let Some(a) = aid {
            vo = vo.with_inertial(a);
        }
        std::fs::create_dir_all(&self.out).map_err(|e| bad_input(&self.out, e))?;
        let octree = Octree::new(OctreeParams {
            center_m: start.translation.vector.into(),
            ..OctreeParams::default()
        })?;
        let show = !self.quiet && !self.json && std::io::stderr().is_terminal();
        let bar = if show {
            indicatif::ProgressBar::new(frames.len() as u64)
        } else {
            indicatif::ProgressBar::hidden()
        };
        // Four stages in a pipeline: a loader decodes the next frames' images, the front end
        // rectifies them, matches them and builds the pyramid (the images alone decide those),
        // the odometry runs here, and the map fuses the last tracked frame's points; each stage
        // keeps the order of the frames, so the results equal a serial run. (Two front ends on
        // alternate frames kept the 2 cores busier but gave no more frames per second.)
        type Rays = Vec<(nalgebra::Vector3<f64>, Vec<nalgebra::Vector3<f64>>)>;
        let (frames, cameras) = (&frames, &cameras);
        let (octree, rays, mut map_ms, enhance_ms) =
            std::thread::scope(|scope| -> anyhow::Result<(Octree, Rays, f64, f64)> {
                let (frame_tx, frame_rx) = std::sync::mpsc::sync_channel(2);
                let (map_tx, map_rx) =
                    std::sync::mpsc::sync_channel::<(Vec<MapPoint>, nalgebra::Vector3<f64>)>(2);
                let (image_tx, image_rx) = std::sync::mpsc::sync_channel(2);
                let method = self.enhance;
                // The enhancement runs on its own one-thread pool: the methods' parallel rows
                // would otherwise queue behind the front end's work in the global pool, and the
                // loader would wait for them instead of overlapping them (same result either
                // way: every method equals its serial run).
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .thread_name(|_| "enhance".into())
                    .build()
                    .map_err(|e| anyhow::anyhow!("the enhancement's thread: {e}"))?;
                let loader = scope.spawn(move || {
                    let params = EnhanceParams::default();
                    let mut enhance_ms = 0.0;
                    for f in frames {
                        let loaded =
                            f.load()
                                .map_err(|e| bad_input(&e.path, &e.kind))
                                .and_then(|frame| {
                                    let t = Instant::now();
                                    let images = cameras
                                        .iter()
                                        .map(|&i| match method {
                                            Method::None => Ok(frame.images[i].to_luma8()),
                                            m => pool
                                                .install(|| {
                                                    crate::enhance::enhance(
                                                        &frame.images[i],
                                                        m,
                                                        &params,
                                                    )
                                                })
                                                .map(|e| e.to_luma8()),
                                        })
                                        .collect::<Result<Vec<image::GrayImage>, _>>()?;
                                    if method != Method::None {
                                        enhance_ms += t.elapsed().as_secs_f64() * 1e3;
                                    }
                                    Ok((f.t_ns, images))
                                });
                        let failed = loaded.is_err();
                        if image_tx.send(loaded).is_err() || failed {
                            break;
                        }
                    }
                    enhance_ms
                });
                let front = vo.front_end();
                let front_end = scope.spawn(move || {
                    for loaded in image_rx {
                        let prepared =
                            loaded.and_then(|(t_ns, images): (i64, Vec<image::GrayImage>)| {
                                Ok(front.prepare(t_ns, &images)?)
                            });
                        let failed = prepared.is_err();
                        if frame_tx.send(prepared).is_err() || failed {
                            break;
                        }
                    }
                });
                let mapper = scope.spawn(move || {
                    let mut octree = octree;
                    let mut rays: std::collections::VecDeque<(
                        nalgebra::Vector3<f64>,
                        Vec<nalgebra::Vector3<f64>>,
                    )> = std::collections::VecDeque::new();
                    let mut ms = 0.0;
                    for (points, eye) in map_rx {
                        let t_map = Instant::now();
                        // Free-space rays, cast CARVE_DELAY_FRAMES frames later (so that rays
                        // before a fish came and after it left both see through it): a
                        // subsample, each stopped three standard deviations (along the ray)
                        // short of its point.
                        let ends: Vec<nalgebra::Vector3<f64>> = points
                            .iter()
                            .step_by(CARVE_EVERY)
                            .map(|p| {
                                let ray = p.p_in_world - eye;
                                let dir = ray / ray.norm().max(1e-9);
                                let var = (dir.transpose() * p.cov_in_world * dir)[(0, 0)];
                                p.p_in_world - dir * (3.0 * var.max(0.0).sqrt())
                            })
                            .collect();
                        rays.push_back((eye, ends));
                        octree.insert(&points, eye);
                        if rays.len() > CARVE_DELAY_FRAMES
                            && let Some((eye, ends)) = rays.pop_front()
                        {
                            octree.carve(eye, &ends, octree.params().leaf_size_m);
                        }
                        ms += t_map.elapsed().as_secs_f64() * 1e3;
                    }
                    (octree, rays.into_iter().collect::<Rays>(), ms)
                });
                // Until the first gravity measurement has levelled the world (half a second of
                // tracked frames in), the frames' points wait here, then join the map turned as
                // the poses were.
                let mut waiting: Vec<(Vec<MapPoint>, nalgebra::Vector3<f64>)> = Vec::new();
                'frames: for loaded in frame_rx {
                    let was_settled = vo.world_settled();
                    let status = vo.push_prepared(loaded?);
                    if !vo.world_settled() && waiting.len() >= MAX_WAIT_FOR_LEVEL_FRAMES {
                        vo.give_up_levelling();
                    }
                    if vo.world_settled() && !was_settled {
                        // This frame levelled the world (or gave up): the points before it
                        // turn as the poses did.
                        let turn = vo.levelling();
                        for (points, eye) in waiting.drain(..) {
                            let sent = match turn {
                                Some(c) => (turned_points(points, &c), c * eye),
                                None => (points, eye),
                            };
                            if map_tx.send(sent).is_err() {
                                break 'frames;
                            }
                        }
                    }
                    if !status.lost {
                        let points = vo.frame_points(MAP_STEP_PX, MAP_MAX_SIGMA_Z_M);
                        let eye = vo.eye_in_world();
                        if !vo.world_settled() {
                            waiting.push((points, eye));
                        } else if map_tx.send((points, eye)).is_err() {
                            break;
                        }
                    }
                    bar.inc(1);
                }
                // Never levelled (no gravity measurement in a short recording): as they are.
                for sent in waiting {
                    if map_tx.send(sent).is_err() {
                        break;
                    }
                }
                drop(map_tx);
                let enhance_ms = loader
                    .join()
                    .map_err(|_| anyhow::anyhow!("the frame loader panicked"))?;
                front_end
                    .join()
                    .map_err(|_| anyhow::anyhow!("the front end panicked"))?;
                let (octree, rays, map_ms) = mapper
                    .join()
                    .map_err(|_| anyhow::anyhow!("the map thread panicked"))?;
                Ok((octree, rays, map_ms, enhance_ms))
            })?;
        let mut octree = octree;
        bar.finish_and_clear();
        let body_from_cam0 = calib.cameras[0].body_from_cam;
        let cam0: Vec<StampedPose> = vo
            .body_poses
            .iter()
            .map(|p| StampedPose {
                t_ns: p.t_ns,
                world_from_frame: p.world_from_frame * body_from_cam0,
            })
            .collect();
        write_tum(&self.out.join("trajectory.tum"), &vo.body_poses)?;
        write_tum(&self.out.join("trajectory_cam0.tum"), &cam0)?;
        crate::io::atomic::write_atomic(&self.out.join("frames.csv"), |w| {
            writeln!(
                w,
                "t_ns,tracks,correspondences,inliers,lost,source,keyframe"
            )?;
            for s in &vo.statuses {
                writeln!(
                    w,
                    "{},{},{},{},{},{},{}",
                    s.t_ns,
                    s.tracks,
                    s.correspondences,
                    s.inliers,
                    u8::from(s.lost),
                    s.source.as_str(),
                    u8::from(s.keyframe)
                )?;
            }
            Ok(())
        })?;
        // The map: carve with the last frames' rays, prune, the fused cloud at the finest level,
        // the mesh one level coarser.
        let t_map = Instant::now();
        let margin = octree.params().leaf_size_m;
        octree.carve_frames(&rays, margin);
        drop(rays);
        // Leaves seen in fewer than ten frames are mismatches, marine snow, passing fish, or the
        // tails of the depth noise (a surface 1.3 cm noisy in depth spreads over three 1 cm
        // layers; the outer ones gather few, biased observations).
        octree.prune(&PruneParams {
            min_count: 10,
            max_miss_ratio: 0.5,
            ..PruneParams::default()
        });
        let cloud = octree.points_at_level(octree.finest_level())?;
        let positions: Vec<nalgebra::Vector3<f32>> = cloud.iter().map(|p| p.p_in_world).collect();
        let normals: Vec<nalgebra::Vector3<f32>> = cloud.iter().map(|p| p.normal).collect();
        let colors: Vec<[u8; 3]> = cloud.iter().map(|p| p.color).collect();
        write_cloud_ply(
            &self.out.join("cloud.ply"),
            &positions,
            Some(&normals),
            Some(&colors),
        )?;
        octree.save(&self.out.join("map.octree"))?;
        map_ms += t_map.elapsed().as_secs_f64() * 1e3;
        let t_mesh = Instant::now();
        let mesh = extract_mesh(
            &octree,
            octree.finest_level().saturating_sub(1),
            &MeshParams::default(),
        )?;
        mesh.write_ply(&self.out.join("mesh.ply"))?;
        let mesh_ms = t_mesh.elapsed().as_secs_f64() * 1e3;
        let ate = truth.as_ref().and_then(|t| ate_se3(t, &vo.body_poses));
        // Against the simulator's true surface, when the input has one: the map's points carried
        // into the truth's world frame by the trajectory's SE(3) alignment, as the ATE aligns.
        let seabed = rec.root.join("..").join("truth").join("seabed.ply");
        let (cloud_error, mesh_error) = if let (Some(a), true) = (ate, seabed.exists()) {
            let truth_mesh = read_mesh_ply(&seabed).map_err(|e| bad_input(&seabed, e))?;
            let as_f64 = |v: &[nalgebra::Vector3<f32>]| -> Vec<nalgebra::Vector3<f64>> {
                v.iter()
                    .map(|p| a.truth_from_estimate.apply(&p.cast::<f64>()))
                    .collect()
            };
            (
                surface_error(&as_f64(&positions), &truth_mesh).ok(),
                surface_error(&as_f64(&mesh.vertices), &truth_mesh).ok(),
            )
        } else {
            (None, None)
        };
        let wall_s = wall.elapsed().as_secs_f64();
        let n = vo.body_poses.len();
        let duration_s = (frames[frames.len() - 1].t_ns - frames[0].t_ns) as f64 * 1e-9;
        let summary = Summary {
            frames: n,
            duration_s,
            wall_s,
            fps: n as f64 / wall_s.max(1e-9),
            mode,
            enhance: self.enhance,
            keyframes: vo.keyframes,
            tracking_lost_frames: vo.statuses.iter().filter(|s| s.lost).count(),
            inertial,
            gyro_bias_rad_s: vo.gyro_bias_rad_s().map(|b| [b.x, b.y, b.z]),
            levelling_deg: vo.levelling().map(|c| c.angle().to_degrees()),
            disparity_offset_px: vo.disparity_offset_px(),
            points: cloud.len(),
            octree_nodes: octree.len(),
            mesh_triangles: mesh.triangles.len(),
            peak_rss_mb: peak_rss_mb(),
            stage_ms: ProcessMs {
                enhance: enhance_ms,
                odometry: vo.stage_ms,
                map: map_ms,
                mesh: mesh_ms,
            },
            ate,
            surface_error_mean_m: cloud_error.map(|e| e.mean_m),
            surface_error_p95_m: cloud_error.map(|e| e.p95_m),
            mesh_surface_error_mean_m: mesh_error.map(|e| e.mean_m),
            mesh_surface_error_p95_m: mesh_error.map(|e| e.p95_m),
        };
        let text = serde_json::to_string_pretty(&summary)?;
        crate::io::atomic::write_bytes_atomic(&self.out.join("summary.json"), text.as_bytes())?;
        if self.json {
            println!("{}", serde_json::to_string(&summary)?);
        } else if !self.quiet {
            println!(
                "{} frames in {:.1} s ({:.1} fps), {} lost",
                summary.frames, wall_s, summary.fps, summary.tracking_lost_frames
            );
            if let Some(a) = summary.ate {
                println!(
                    "ATE RMSE {:.4} m over {:.2} m of path ({:.2} %)",
                    a.ate_rmse_m, a.path_length_m, a.ate_percent_of_path
                );
            }
        }
        Ok(())
    }
}

/// The inertial aid from the recording's `imu0` (gyro + accelerometer) or else `orient0`, with
/// the calibration's IMU entry (or the stream's own `sensor.yaml`); `None` without either.
/// Map points turned by `c` about the world origin (positions, covariances).
fn turned_points(mut points: Vec<MapPoint>, c: &nalgebra::UnitQuaternion<f64>) -> Vec<MapPoint> {
    let r = c.to_rotation_matrix().into_inner();
    for p in &mut points {
        p.p_in_world = c * p.p_in_world;
        p.cov_in_world = r * p.cov_in_world * r.transpose();
    }
    points
}

fn inertial_aid(rec: &EurocRecording, calib: &Calibration) -> Option<InertialAid> {
    if let Some(imu) = rec.imu.as_ref().filter(|s| s.samples.len() > 1) {
        let c = calib
            .imu
            .clone()
            .filter(|c| c.kind == crate::rig::ImuKind::GyroAccel)
            .or_else(|| imu.calibration.clone())?;
        return Some(InertialAid::new(
            InertialData::Gyro(imu.samples.clone()),
            c,
            BiasParams::default(),
        ));
    }
    let orient = rec.orientation.as_ref().filter(|s| s.samples.len() > 1)?;
    let c = calib
        .imu
        .clone()
        .filter(|c| c.kind == crate::rig::ImuKind::Orientation)
        .or_else(|| orient.calibration.clone())?;
    Some(InertialAid::new(
        InertialData::Orientation(orient.samples.clone()),
        c,
        BiasParams::default(),
    ))
}
