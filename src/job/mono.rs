//! The job in the monocular mode: one camera's frames through the loader (and its
//! enhancement) into the monocular odometry; the trajectory (up to scale, scored after a
//! Sim(3) alignment), `frames.csv`, the triangulated points as `cloud.ply`, and the summary.

use std::time::Instant;

use super::inputs::Inputs;
use super::viz::{CloudSnapshot, SnapshotClock};
use super::{JobConfig, Observer, ProcessMs, Summary, lost_frames, mean_matches, outputs, stages};
use crate::eval::{Alignment, ate};
use crate::io::ply::write_cloud_ply;
use crate::odometry::{MonoOdometry, MonoParams};

/// Run the monocular job on `inputs` (the mode's one camera in `inputs.cameras`).
///
/// # Errors
/// An unreadable image (bad input), a cancelled job, or an internal failure.
pub(super) fn run(
    config: &JobConfig,
    inputs: Inputs,
    observer: &dyn Observer,
    wall: Instant,
) -> anyhow::Result<Summary> {
    let camera = inputs.cameras[0];
    let calibrated = &inputs.calib.cameras[camera];
    let mut vo = MonoOdometry::new(
        calibrated.camera.clone(),
        calibrated.body_from_cam,
        MonoParams::default(),
    );
    let mut inputs = inputs;
    let inertial = match &inputs.aid {
        Some(a) if a.has_gyro() => "gyro",
        _ => "none",
    };
    if let Some(a) = inputs.aid.take().filter(|a| a.has_gyro()) {
        vo = vo.with_inertial(a);
    }
    std::fs::create_dir_all(&config.out).map_err(|e| crate::error::bad_input(&config.out, e))?;
    observer.started(inputs.frames.len());
    let (enhance_ms, snapshots) = track(&mut vo, &inputs, config.enhance, observer)?;
    observer.stage("map");
    outputs::write_odometry(&config.out, &vo.body_poses, &vo.statuses, &inputs.calib)?;
    let t_map = Instant::now();
    let positions: Vec<nalgebra::Vector3<f32>> = vo
        .points_in_world()
        .iter()
        .map(|p| p.cast::<f32>())
        .collect();
    write_cloud_ply(&config.out.join("cloud.ply"), &positions, None, None)?;
    let map_ms = t_map.elapsed().as_secs_f64() * 1e3;
    let views = super::viz::Views {
        body_poses: &vo.body_poses,
        statuses: &vo.statuses,
        cloud: Some(&positions),
        snapshots: &snapshots,
        mesh: None,
        camera,
    };
    observer.stage("viz");
    let viz_ms = super::viz::write_viz(&config.out, &inputs.frames, &inputs.calib, &views)?.ms;
    let ate = inputs
        .truth
        .as_ref()
        .and_then(|t| ate(t, &vo.body_poses, Alignment::Sim3));
    let wall_s = wall.elapsed().as_secs_f64();
    let frames = &inputs.frames;
    let n = vo.statuses.len();
    let mut summary = Summary {
        frames: n,
        duration_s: (frames[frames.len() - 1].t_ns - frames[0].t_ns) as f64 * 1e-9,
        wall_s,
        fps: n as f64 / wall_s.max(1e-9),
        mode: inputs.mode,
        enhance: config.enhance,
        initialization_frame: vo.initialization_frame,
        keyframes: vo.keyframes - vo.keyframes_culled,
        tracking_lost_frames: lost_frames(&vo.statuses),
        map_points: vo.map_points(),
        mean_matches: mean_matches(&vo.statuses),
        camera: Some(camera),
        maps: Some(vo.maps_started),
        maps_joined: Some(vo.maps_joined),
        relocalisations: Some(vo.relocalisations),
        keyframes_culled: Some(vo.keyframes_culled),
        window_adjustments: None,
        window_mean_points: None,
        not_initialised: vo.initialization_frame.is_none().then(|| {
            vo.last_init_failure
                .clone()
                .unwrap_or_else(|| "no second view of the reference was tried".into())
        }),
        inertial,
        gyro_bias_rad_s: vo.gyro_bias_rad_s().map(|b| [b.x, b.y, b.z]),
        levelling_deg: None,
        disparity_offset_px: 0.0,
        points: positions.len(),
        octree_nodes: 0,
        mesh_triangles: 0,
        peak_rss_mb: outputs::peak_rss_mb(),
        stage_ms: ProcessMs {
            enhance: enhance_ms,
            odometry: vo.stage_ms,
            map: map_ms,
            mesh: 0.0,
            viz: viz_ms,
            report: 0.0,
        },
        ate,
        surface_error_mean_m: None,
        surface_error_p95_m: None,
        mesh_surface_error_mean_m: None,
        mesh_surface_error_p95_m: None,
    };
    observer.stage("report");
    let t_preview = Instant::now();
    let preview = super::page::mono_preview(&vo.statuses, &inputs, config)?;
    let preview_ms = t_preview.elapsed().as_secs_f64() * 1e3;
    let page_ms = super::page::write_page(
        config,
        &inputs,
        &summary,
        &views,
        preview.as_ref(),
        Alignment::Sim3,
    )?;
    summary.stage_ms.report = preview_ms + page_ms;
    let text = serde_json::to_string_pretty(&summary)?;
    crate::io::atomic::write_bytes_atomic(&config.out.join("summary.json"), text.as_bytes())?;
    Ok(summary)
}

/// The loader on its own thread (decoding and enhancing ahead), the odometry here; the time
/// spent enhancing (ms), and the map's points as they grew.
fn track(
    vo: &mut MonoOdometry,
    inputs: &Inputs,
    method: crate::enhance::Method,
    observer: &dyn Observer,
) -> anyhow::Result<(f64, Vec<CloudSnapshot>)> {
    let pool = stages::enhance_pool()?;
    let mut clock = SnapshotClock::new(&inputs.frames);
    let mut snapshots = Vec::new();
    std::thread::scope(|scope| -> anyhow::Result<(f64, Vec<CloudSnapshot>)> {
        let (image_tx, image_rx) = std::sync::mpsc::sync_channel::<stages::Loaded>(2);
        let (frames, cameras) = (&inputs.frames, &inputs.cameras);
        let loader = scope.spawn(move || stages::load(frames, cameras, method, &pool, &image_tx));
        let tracked = (|| -> anyhow::Result<()> {
            for loaded in image_rx {
                if observer.cancelled() {
                    anyhow::bail!("cancelled");
                }
                let (t_ns, images) = loaded?;
                let status = vo.push(t_ns, &images[0]);
                if clock.due(t_ns) {
                    let points = vo.points_in_world();
                    snapshots.push((t_ns, points.iter().map(|p| p.cast::<f32>()).collect()));
                }
                observer.frame_done(&status);
            }
            Ok(())
        })();
        let enhance_ms = loader
            .join()
            .map_err(|_| anyhow::anyhow!("the frame loader panicked"))?;
        tracked?;
        Ok((enhance_ms, std::mem::take(&mut snapshots)))
    })
}
