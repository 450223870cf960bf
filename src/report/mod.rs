//! `report.html`: one self-contained page per run, for a person to look at.
//!
//! The page gathers a run's figures and plots in eight sections, in this order, each an
//! `<section id=...>` with an `<h2>`:
//!
//! | id | what |
//! |---|---|
//! | `summary` | `summary.json`'s scalar figures as a table (`summary.rs`) |
//! | `trajectory` | top (x-y) and side (x-z) views of the estimate over the aligned ground truth (`trajectory.rs`) |
//! | `error` | the position error over time after the alignment, and its RMSE (`plots.rs`) |
//! | `tracking` | tracks and inliers per frame, keyframes marked (`plots.rs`) |
//! | `pose-source` | where each frame's pose came from, and the lost stretches (`plots.rs`) |
//! | `timings` | `summary.json`'s `stage_ms` as horizontal bars (`plots.rs`) |
//! | `keyframe` | a rectified keyframe image beside its disparity (`raster.rs`) |
//! | `model` | a top view of the map's points, coloured by height (`model.rs`) |
//!
//! The page loads nothing: the style is inline, plots are inline SVG drawn with plotters'
//! SVG backend, and raster images are PNGs in `data:` URIs. The only `http` in it is the SVG
//! namespace of each `<svg>`.
//!
//! The ground truth is compared as `reefmap eval` does ([`crate::eval`]): poses associated by
//! the nearest timestamp within 10 ms, the estimate's positions aligned onto the truth's by
//! Umeyama (SE(3) for a metric run, Sim(3) for a monocular one), and the error of a pose the
//! distance between its aligned position and the truth's (`truth.rs`). With truth, the
//! trajectory is drawn in the truth's frame; without, in the run's own world frame. Times are
//! seconds from the first frame (of the statuses or the poses, whichever is earlier).
//!
//! Conventions: world frame z up, metres, seconds; colours of scalar fields (disparity,
//! height) follow Google's Turbo colormap (`raster::turbo`).
//!
//! Limits: the plots are static (no zoom); lines are thinned to at most
//! 2000 points per series (`plots::MAX_SERIES_POINTS`); images wider or taller than
//! 1024 pixels (`raster::MAX_PREVIEW_SIDE`) are scaled down.

mod html;
mod model;
mod plots;
mod raster;
mod summary;
mod trajectory;
mod truth;

use std::path::Path;

use image::DynamicImage;
use nalgebra::Vector3;

use crate::error::bad_input;
use crate::eval::Alignment;
use crate::io::atomic::write_bytes_atomic;
use crate::io::tum::StampedPose;
use crate::odometry::FrameStatus;

use html::Section;
use plots::TimeAxis;
use truth::TruthComparison;

/// The pieces of this page that other pages reuse so that they look like it (the comparison's
/// page, [`crate::compare`]): the skeleton and its helpers, the charts' fonts, colours and
/// helpers, the number format.
pub(crate) mod parts {
    pub(crate) use super::html::{Section, css_rgb, escape, figure, note, page};
    pub(crate) use super::plots::{
        Area, DESC_FONT, GREEN, GREY, GRID, LABEL_FONT, LEGEND_H, ORANGE, PURPLE, RED_, Swatch,
        draw_error, draw_legend, finite_bounds, series_lines, thin_min_max, tick_label,
    };
    pub(crate) use super::summary::format_number;
}

/// Everything a report shows, borrowed from the run.
#[derive(Debug, Clone)]
pub struct ReportInput<'a> {
    /// The page's title, e.g. `"reefmap process: /data/dive1"` (escaped on the page).
    pub title: String,
    /// The content of `summary.json`: its scalar fields go into the summary table, its
    /// `stage_ms` (an object of stage name -> milliseconds) into the timings chart.
    pub summary: &'a serde_json::Value,
    /// The body's estimated poses, world frame z up.
    pub body_poses: &'a [StampedPose],
    /// The body's ground truth, not aligned, when known.
    pub truth: Option<&'a [StampedPose]>,
    /// How the estimate is aligned onto the truth: [`Alignment::Se3`] for stereo runs,
    /// [`Alignment::Sim3`] for monocular ones.
    pub align: Alignment,
    /// Per-frame status of the odometry.
    pub statuses: &'a [FrameStatus],
    /// A keyframe's rectified cam0 image (gray or colour), when the run has one.
    pub keyframe_image: Option<&'a DynamicImage>,
    /// The same keyframe's disparity: row-major `f32`, `(values, width, height)`; invalid
    /// pixels are non-finite or `<= 0`.
    pub disparity: Option<(&'a [f32], u32, u32)>,
    /// The map's points in the world frame (z up), when the run has a map.
    pub cloud: Option<&'a [Vector3<f32>]>,
}

/// Errors of drawing or encoding a part of the page (internal failures, not bad input).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("drawing the {figure} plot: {message}")]
    Draw {
        figure: &'static str,
        message: String,
    },
    #[error("encoding the {image} image as PNG: {message}")]
    Encode {
        image: &'static str,
        message: String,
    },
}

/// Write the report of `input` to `path`, atomically (a reader never sees half a page).
///
/// # Errors
/// A drawing or encoding failure ([`ReportError`]), or an I/O error writing `path`, as bad
/// input naming the file ([`crate::error::BadInput`]).
///
/// # Example
/// ```
/// use reefmap::eval::Alignment;
/// use reefmap::report::{ReportInput, write_report};
/// # let dir = tempfile::tempdir().unwrap();
/// let summary = serde_json::json!({ "frames": 0 });
/// let input = ReportInput {
///     title: "empty run".into(),
///     summary: &summary,
///     body_poses: &[],
///     truth: None,
///     align: Alignment::Se3,
///     statuses: &[],
///     keyframe_image: None,
///     disparity: None,
///     cloud: None,
/// };
/// let path = dir.path().join("report.html");
/// write_report(&path, &input)?;
/// assert!(std::fs::read_to_string(&path)?.contains("id=\"summary\""));
/// # Ok::<(), anyhow::Error>(())
/// ```
pub fn write_report(path: &Path, input: &ReportInput<'_>) -> anyhow::Result<()> {
    let page = render_report(input)?;
    write_bytes_atomic(path, page.as_bytes()).map_err(|e| bad_input(path, e))
}

/// The page of `input` as a string: what [`write_report`] writes.
///
/// # Errors
/// A drawing or encoding failure ([`ReportError`]). Missing or degenerate inputs (no poses,
/// no truth, an alignment that fails, no images, no cloud) are not errors: their sections
/// carry a note instead.
pub fn render_report(input: &ReportInput<'_>) -> anyhow::Result<String> {
    let t0_ns = first_stamp_ns(input.body_poses, input.statuses);
    let stamps = input.body_poses.iter().map(|p| p.t_ns);
    let time = TimeAxis::new(stamps.chain(input.statuses.iter().map(|s| s.t_ns)), t0_ns);
    let comparison = input
        .truth
        .map(|truth| truth::compare(input.body_poses, truth, input.align));
    let sections = [
        summary_section(input.summary),
        trajectory_section(input.body_poses, comparison.as_ref(), input.align)?,
        error_section(comparison.as_ref(), input.align, &time)?,
        tracking_section(input.statuses, &time)?,
        pose_source_section(input.statuses, &time)?,
        timings_section(input.summary)?,
        keyframe_section(input.keyframe_image, input.disparity)?,
        model_section(input.cloud, input.align)?,
    ];
    Ok(html::page(&input.title, &sections))
}

/// The earliest of the first pose's and the first status's stamps (0 when there are none):
/// the origin of every time axis.
fn first_stamp_ns(poses: &[StampedPose], statuses: &[FrameStatus]) -> i64 {
    let firsts = [
        poses.first().map(|p| p.t_ns),
        statuses.first().map(|s| s.t_ns),
    ];
    firsts.into_iter().flatten().min().unwrap_or(0)
}

/// Seconds of `t_ns` after `t0_ns`.
fn seconds_since(t_ns: i64, t0_ns: i64) -> f64 {
    t_ns.saturating_sub(t0_ns) as f64 * 1e-9
}

fn summary_section(summary: &serde_json::Value) -> Section {
    Section::new("summary", "Summary", summary::table(summary))
}

fn trajectory_section(
    body_poses: &[StampedPose],
    comparison: Option<&Result<TruthComparison, truth::CompareError>>,
    align: Alignment,
) -> Result<Section, ReportError> {
    let body = trajectory::section_body(body_poses, comparison, align)?;
    Ok(Section::new("trajectory", "Trajectory", body))
}

fn error_section(
    comparison: Option<&Result<TruthComparison, truth::CompareError>>,
    align: Alignment,
    time: &TimeAxis,
) -> Result<Section, ReportError> {
    let body = match comparison {
        None => html::note("No ground truth: no position error."),
        Some(Err(e)) => html::note(&format!("No position error: {e}.")),
        Some(Ok(c)) => {
            let svg = plots::error_svg(c, time)?;
            let caption = format!(
                "Position error of the estimate after {}, over {} matched poses: RMSE \
                 <b class=\"rmse\">{}</b> m, mean {} m, max {} m.",
                truth::alignment_phrase(align, &c.alignment),
                c.errors.len(),
                summary::format_number(c.rmse_m),
                summary::format_number(c.mean_m),
                summary::format_number(c.max_m),
            );
            let attr = format!("data-rmse-m=\"{:e}\"", c.rmse_m);
            html::figure_with(&attr, &svg, &caption)
        }
    };
    Ok(Section::new("error", "Position error", body))
}

fn tracking_section(statuses: &[FrameStatus], time: &TimeAxis) -> Result<Section, ReportError> {
    let body = if statuses.is_empty() {
        html::note("No frame statuses.")
    } else {
        let svg = plots::tracking_svg(statuses, time)?;
        let keyframes = statuses.iter().filter(|s| s.keyframe).count();
        let caption = format!(
            "Tracked features and inliers of the motion estimate per frame, {} frames; the \
             {keyframes} keyframes are marked by dots on the inlier line.",
            statuses.len()
        );
        html::figure(&svg, &caption)
    };
    Ok(Section::new("tracking", "Tracking", body))
}

fn pose_source_section(statuses: &[FrameStatus], time: &TimeAxis) -> Result<Section, ReportError> {
    let body = if statuses.is_empty() {
        html::note("No frame statuses.")
    } else {
        let svg = plots::pose_source_svg(statuses, time)?;
        html::figure(&svg, &html::escape(&plots::pose_source_caption(statuses)))
    };
    Ok(Section::new("pose-source", "Pose source", body))
}

fn timings_section(summary: &serde_json::Value) -> Result<Section, ReportError> {
    let stages = summary::stage_timings(summary);
    let body = if stages.is_empty() {
        html::note("No stage timings (summary.json has no non-zero stage_ms).")
    } else {
        let svg = plots::timings_svg(&stages)?;
        let total: f64 = stages.iter().map(|(_, ms)| ms).sum();
        let caption = format!(
            "Time spent per stage (summary.json's stage_ms), largest first, as milliseconds \
             and % of their sum, {} ms; stages on other threads overlap in wall time, stages \
             with 0 ms are left out.",
            summary::format_number(total)
        );
        html::figure(&svg, &html::escape(&caption))
    };
    Ok(Section::new("timings", "Timings", body))
}

fn keyframe_section(
    image: Option<&DynamicImage>,
    disparity: Option<(&[f32], u32, u32)>,
) -> Result<Section, ReportError> {
    let mut figures = Vec::new();
    match image {
        None => figures.push(html::note("No keyframe image.")),
        Some(img) => figures.push(raster::keyframe_figure(img)?),
    }
    match disparity {
        None => figures.push(html::note("No disparity map.")),
        Some((values, w, h)) => figures.push(raster::disparity_figure(values, w, h)?),
    }
    let body = html::row(&figures);
    Ok(Section::new("keyframe", "Keyframe", body))
}

fn model_section(cloud: Option<&[Vector3<f32>]>, align: Alignment) -> Result<Section, ReportError> {
    let note = match align {
        Alignment::Sim3 => " A monocular map: its unit is the map's own, metres only up to scale.",
        Alignment::Se3 | Alignment::None => "",
    };
    let body = match cloud {
        None => html::note("No map: the run has no point cloud."),
        Some(points) => model::figure(points, note)?,
    };
    Ok(Section::new("model", "Reef model (top view)", body))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::odometry::PoseSource;
    use nalgebra::Isometry3;

    fn pose(t_ns: i64) -> StampedPose {
        StampedPose {
            t_ns,
            world_from_frame: Isometry3::identity(),
        }
    }

    fn status(t_ns: i64) -> FrameStatus {
        FrameStatus {
            t_ns,
            tracks: 0,
            correspondences: 0,
            inliers: 0,
            lost: false,
            source: PoseSource::Uninitialised,
            keyframe: false,
        }
    }

    #[test]
    fn time_origin_is_the_earliest_first_stamp() {
        assert_eq!(first_stamp_ns(&[], &[]), 0);
        assert_eq!(first_stamp_ns(&[pose(50)], &[]), 50);
        assert_eq!(first_stamp_ns(&[pose(50)], &[status(20), status(60)]), 20);
        assert!((seconds_since(1_500_000_020, 20) - 1.5).abs() < 1e-12);
    }
}
