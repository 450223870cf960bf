//! `trajectories.svg`: every scored run's positions over the ground truth, in the truth's frame
//! (after each run's alignment), seen from above (x, y) and from the side (x, z), drawn with
//! plotters' SVG backend.

use nalgebra::Vector3;
use plotters::prelude::*;

use crate::io::tum::StampedPose;

/// Line colours of the runs (the truth is black): sixteen distinct ones, one per method.
const PALETTE: [RGBColor; 16] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(0, 0, 128),
    RGBColor(128, 0, 0),
    RGBColor(0, 128, 128),
    RGBColor(255, 215, 0),
    RGBColor(128, 128, 0),
    RGBColor(255, 0, 255),
];

/// Legend entries per row, below the panels.
const LEGEND_COLUMNS: usize = 5;

/// The range of `values` with a margin of 5 % (at least 1 cm).
fn range(values: impl Iterator<Item = f64>) -> std::ops::Range<f64> {
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        return 0.0..1.0;
    }
    let margin = (0.05 * (hi - lo)).max(0.01);
    (lo - margin)..(hi + margin)
}

/// The SVG document: two panels (top and side view), the truth and every run, with a legend.
///
/// # Errors
/// A drawing failure of the backend.
pub fn trajectories_svg(
    truth: &[StampedPose],
    runs: &[(String, Vec<Vector3<f64>>)],
) -> anyhow::Result<String> {
    let truth_xyz: Vec<Vector3<f64>> = truth
        .iter()
        .map(|p| p.world_from_frame.translation.vector)
        .collect();
    let all = || truth_xyz.iter().chain(runs.iter().flat_map(|r| r.1.iter()));
    let (xr, yr, zr) = (
        range(all().map(|p| p.x)),
        range(all().map(|p| p.y)),
        range(all().map(|p| p.z)),
    );
    let mut svg = String::new();
    {
        let legend_rows = (runs.len() + 1).div_ceil(LEGEND_COLUMNS) as u32;
        let legend_h = 16 + 22 * legend_rows;
        let root = SVGBackend::with_string(&mut svg, (1400, 600 + legend_h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_error)?;
        let (plots, legend) = root.split_vertically(600);
        let panels = plots.split_evenly((1, 2));
        let views: [(&str, &str, usize, std::ops::Range<f64>); 2] = [
            ("top view (x, y)", "y (m)", 1, yr),
            ("side view (x, z)", "z (m)", 2, zr),
        ];
        for (area, (title, y_label, axis, y_range)) in panels.iter().zip(views) {
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(xr.clone(), y_range)
                .map_err(draw_error)?;
            chart
                .configure_mesh()
                .x_desc("x (m)")
                .y_desc(y_label)
                .draw()
                .map_err(draw_error)?;
            let line = |p: &Vector3<f64>| (p.x, p[axis]);
            chart
                .draw_series(LineSeries::new(
                    truth_xyz.iter().map(line),
                    BLACK.stroke_width(3),
                ))
                .map_err(draw_error)?;
            for (i, (_, positions)) in runs.iter().enumerate() {
                let colour = PALETTE[i % PALETTE.len()];
                chart
                    .draw_series(LineSeries::new(
                        positions.iter().map(line),
                        colour.stroke_width(1),
                    ))
                    .map_err(draw_error)?;
            }
        }
        // The legend below both panels, row by row.
        let entries = std::iter::once(("ground truth", BLACK, 3)).chain(
            runs.iter()
                .enumerate()
                .map(|(i, (label, _))| (label.as_str(), PALETTE[i % PALETTE.len()], 2)),
        );
        for (k, (label, colour, width)) in entries.enumerate() {
            let x = 80 + 260 * (k % LEGEND_COLUMNS) as i32;
            let y = 12 + 22 * (k / LEGEND_COLUMNS) as i32;
            legend
                .draw(&PathElement::new(
                    vec![(x, y), (x + 30, y)],
                    colour.stroke_width(width),
                ))
                .map_err(draw_error)?;
            legend
                .draw(&Text::new(
                    label.to_string(),
                    (x + 38, y - 7),
                    ("sans-serif", 14),
                ))
                .map_err(draw_error)?;
        }
        root.present().map_err(draw_error)?;
    }
    Ok(svg)
}

fn draw_error(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow::anyhow!("drawing trajectories.svg: {e}")
}
