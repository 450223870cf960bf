//! `report.html` for a run (see [`crate::report`]): the run's summary, poses, statuses and
//! cloud (held in memory, [`Views`]), and a keyframe's preview (the middle keyframe, decoded and enhanced again; for the
//! stereo and trinocular paths rectified, with its disparity).

use image::DynamicImage;

use super::inputs::Inputs;
use super::viz::Views;
use super::{JobConfig, Summary};
use crate::enhance::{EnhanceParams, enhance};
use crate::eval::Alignment;
use crate::odometry::{FrameStatus, StereoOdometry};
use crate::report::{ReportInput, write_report};

/// The file's name in the output folder.
pub const REPORT_FILE: &str = "report.html";

/// A keyframe's image (rectified where the path rectifies) and its disparity.
pub(super) struct Preview {
    pub image: DynamicImage,
    pub disparity: Option<crate::stereo::DisparityMap>,
}

/// The middle keyframe's synchronised frame.
fn middle_keyframe<'a>(
    inputs: &'a Inputs,
    statuses: &[FrameStatus],
) -> Option<&'a crate::io::euroc::SyncedFrame> {
    let keyframes: Vec<i64> = statuses
        .iter()
        .filter(|s| s.keyframe)
        .map(|s| s.t_ns)
        .collect();
    let t = *keyframes.get(keyframes.len() / 2)?;
    inputs.frames.iter().find(|f| f.t_ns == t)
}

/// The frame's images of the mode's cameras, enhanced as the run enhanced them, gray.
fn gray_images(
    inputs: &Inputs,
    config: &JobConfig,
    frame: &crate::io::euroc::SyncedFrame,
) -> anyhow::Result<Vec<image::GrayImage>> {
    let loaded = frame
        .load()
        .map_err(|e| crate::error::bad_input(&e.path, &e.kind))?;
    inputs
        .cameras
        .iter()
        .map(|&i| {
            let img = &loaded.images[i];
            Ok(enhance(img, config.enhance, &EnhanceParams::default())?.to_luma8())
        })
        .collect()
}

/// The stereo path's preview: the middle keyframe through the front end again.
pub(super) fn stereo_preview(
    vo: &StereoOdometry,
    inputs: &Inputs,
    config: &JobConfig,
) -> anyhow::Result<Option<Preview>> {
    let Some(frame) = middle_keyframe(inputs, &vo.statuses) else {
        return Ok(None);
    };
    let images = gray_images(inputs, config, frame)?;
    let prepared = vo.front_end().prepare(frame.t_ns, &images)?;
    Ok(Some(Preview {
        image: DynamicImage::ImageLuma8(prepared.reference),
        disparity: Some(prepared.disparity),
    }))
}

/// The monocular path's preview: the middle keyframe's image as the camera saw it.
pub(super) fn mono_preview(
    statuses: &[FrameStatus],
    inputs: &Inputs,
    config: &JobConfig,
) -> anyhow::Result<Option<Preview>> {
    let Some(frame) = middle_keyframe(inputs, statuses) else {
        return Ok(None);
    };
    let images = gray_images(inputs, config, frame)?;
    Ok(images.into_iter().next().map(|g| Preview {
        image: DynamicImage::ImageLuma8(g),
        disparity: None,
    }))
}

/// Write `report.html` in the run's output folder; the time it took (ms).
///
/// # Errors
/// The page cannot be written.
pub(super) fn write_page(
    config: &JobConfig,
    inputs: &Inputs,
    summary: &Summary,
    views: &Views<'_>,
    preview: Option<&Preview>,
    align: Alignment,
) -> anyhow::Result<f64> {
    let started = std::time::Instant::now();
    let summary = serde_json::to_value(summary)?;
    let disparity = preview
        .and_then(|p| p.disparity.as_ref())
        .map(|d| (d.data.as_slice(), d.width as u32, d.height as u32));
    let input = ReportInput {
        title: format!("reefmap process: {}", config.input.display()),
        summary: &summary,
        body_poses: views.body_poses,
        truth: inputs.truth.as_deref(),
        align,
        statuses: views.statuses,
        keyframe_image: preview.map(|p| &p.image),
        disparity,
        cloud: views.cloud,
    };
    write_report(&config.out.join(REPORT_FILE), &input)?;
    Ok(started.elapsed().as_secs_f64() * 1e3)
}
