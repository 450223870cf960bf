//! The job's odometry outputs (`trajectory.tum`, `trajectory_cam0.tum`, `frames.csv`) and the
//! run's errors against its ground truth, when it has one.

use std::io::Write;
use std::path::Path;

use super::inputs::Inputs;
use super::map::FinalMap;
use crate::error::bad_input;
use crate::eval::{AteSummary, ate_se3};
use crate::io::ply::read_mesh_ply;
use crate::io::tum::{StampedPose, reframed, write_tum};
use crate::map::{SurfaceError, surface_error};
use crate::odometry::{FrameStatus, StereoOdometry};
use crate::rig::Calibration;

/// Write the body and cam0 trajectories and the per-frame status.
pub(super) fn write_odometry(
    out: &Path,
    body_poses: &[StampedPose],
    statuses: &[FrameStatus],
    calib: &Calibration,
) -> anyhow::Result<()> {
    let cam0 = reframed(body_poses, &calib.cameras[0].body_from_cam);
    write_tum(&out.join("trajectory.tum"), body_poses)?;
    write_tum(&out.join("trajectory_cam0.tum"), &cam0)?;
    crate::io::atomic::write_atomic(&out.join("frames.csv"), |w| {
        writeln!(
            w,
            "t_ns,tracks,correspondences,inliers,lost,source,keyframe"
        )?;
        for s in statuses {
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
    Ok(())
}

/// The run's errors against the truth.
pub(super) struct Errors {
    pub ate: Option<AteSummary>,
    /// The cloud's and the mesh's distances to the true surface.
    pub cloud: Option<SurfaceError>,
    pub mesh: Option<SurfaceError>,
}

/// The trajectory's errors against the ground truth and, against the simulator's true surface
/// when the input has one (`truth/seabed.ply` beside `mav0/`), the map's: its points carried
/// into the truth's world frame by the trajectory's SE(3) alignment, as the ATE aligns.
///
/// # Errors
/// A true surface that cannot be read (bad input).
pub(super) fn score(
    inputs: &Inputs,
    vo: &StereoOdometry,
    map: &FinalMap,
) -> anyhow::Result<Errors> {
    let ate = inputs
        .truth
        .as_ref()
        .and_then(|t| ate_se3(t, &vo.body_poses));
    let seabed = inputs
        .recording
        .root
        .join("..")
        .join("truth")
        .join("seabed.ply");
    let (cloud, mesh) = if let (Some(a), true) = (ate, seabed.exists()) {
        let truth_mesh = read_mesh_ply(&seabed).map_err(|e| bad_input(&seabed, e))?;
        let as_f64 = |v: &[nalgebra::Vector3<f32>]| -> Vec<nalgebra::Vector3<f64>> {
            v.iter()
                .map(|p| a.truth_from_estimate.apply(&p.cast::<f64>()))
                .collect()
        };
        (
            surface_error(&as_f64(&map.positions), &truth_mesh).ok(),
            surface_error(&as_f64(&map.mesh.vertices), &truth_mesh).ok(),
        )
    } else {
        (None, None)
    };
    Ok(Errors { ate, cloud, mesh })
}

/// Peak resident memory of this process (MiB), from `/proc/self/status` where there is one.
pub(super) fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}
