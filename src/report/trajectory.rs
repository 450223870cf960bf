//! The trajectory section: the estimated positions over the ground truth, seen from above
//! (x, y) and from the side (x, z), in two panels side by side with one scale for both axes of
//! both panels (metres per pixel), so that shapes and heights are not distorted.
//!
//! With a ground truth the estimate is drawn after its alignment onto the truth, in the truth's
//! frame ([`super::truth`]); without one, or when the comparison fails, the estimate alone in
//! the run's world frame, with a note.

use std::ops::Range;

use nalgebra::Vector3;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::eval::Alignment;
use crate::io::tum::StampedPose;

use super::ReportError;
use super::html;
use super::plots::{
    self, Area, BLUE, DESC_FONT, GREEN, GRID, LABEL_FONT, LEGEND_H, Swatch, draw_error,
    finite_bounds, series_lines, thin_stride, tick_label,
};
use super::truth::{self, CompareError, TruthComparison};

const FIGURE: &str = "trajectory";
/// A panel's width, pixels (two side by side).
const PANEL_W: u32 = 650;
/// The height of a panel's title strip, pixels.
const TITLE_H: u32 = 28;
/// The least and most height of a panel's plotting area, pixels: as tall as the data need
/// at the scale the x extent sets, within these.
const PLOT_H: (u32, u32) = (180, 420);
/// The smallest extent shown on an axis, metres.
const MIN_SPAN_M: f64 = 0.1;
/// Extra room around the data, a fraction of the scale.
const MARGIN_FRACTION: f64 = 0.08;
const TRUTH_COLOUR: RGBColor = RGBColor(110, 110, 110);
const MARGIN: u32 = 10;
const X_LABEL_AREA: u32 = 45;
const Y_LABEL_AREA: u32 = 70;

/// What the panels draw: the estimate's positions, and the truth's when there are any.
struct Paths<'a> {
    estimate: &'a [Vector3<f64>],
    truth: Option<&'a [Vector3<f64>]>,
}

/// The section's HTML: the figure and its caption.
///
/// # Errors
/// A drawing failure.
pub(crate) fn section_body(
    body_poses: &[StampedPose],
    comparison: Option<&Result<TruthComparison, CompareError>>,
    align: Alignment,
) -> Result<String, ReportError> {
    let own: Vec<Vector3<f64>> = body_poses.iter().map(truth::position).collect();
    let (paths, caption) = match comparison {
        Some(Ok(c)) => (
            Paths {
                estimate: &c.estimate_xyz,
                truth: Some(&c.truth_xyz),
            },
            format!(
                "The estimate ({} poses) over the ground truth after {}, over {} matched \
                 poses, in the truth's frame; one scale on every axis.",
                body_poses.len(),
                truth::alignment_phrase(align, &c.alignment),
                c.errors.len()
            ),
        ),
        Some(Err(e)) => (
            Paths {
                estimate: &own,
                truth: None,
            },
            format!(
                "The estimate alone ({} poses) in the run's world frame: the ground truth \
                 could not be compared ({e}); one scale on every axis.",
                body_poses.len()
            ),
        ),
        None => (
            Paths {
                estimate: &own,
                truth: None,
            },
            format!(
                "The estimate alone ({} poses) in the run's world frame: no ground truth; \
                 one scale on every axis.",
                body_poses.len()
            ),
        ),
    };
    let svg = panels_svg(&paths)?;
    Ok(html::figure(&svg, &html::escape(&caption)))
}

/// The two panels and the legend as one SVG.
fn panels_svg(paths: &Paths<'_>) -> Result<String, ReportError> {
    let err = draw_error(FIGURE);
    let all = || {
        paths
            .estimate
            .iter()
            .chain(paths.truth.into_iter().flatten())
    };
    let bounds = [0, 1, 2].map(|axis| finite_bounds(all().map(|p| p[axis])));
    let plot_h = plot_height(bounds, PANEL_W - 2 * MARGIN - Y_LABEL_AREA);
    let size = (
        2 * PANEL_W,
        LEGEND_H + TITLE_H + plot_h + 2 * MARGIN + X_LABEL_AREA,
    );
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let (legend, plot) = root.split_vertically(LEGEND_H);
        draw_legend(&legend, paths)?;
        let panels = plot.split_evenly((1, 2));
        let titles = ["top view (x, y)", "side view (x, z)"];
        let mut charts = Vec::new();
        for (panel, title) in panels.iter().zip(titles) {
            let (title_area, chart_area) = panel.split_vertically(TITLE_H);
            let style = TextStyle::from(("sans-serif", 20).into_font())
                .pos(Pos::new(HPos::Center, VPos::Center));
            let centre = ((PANEL_W / 2) as i32, (TITLE_H / 2) as i32);
            title_area
                .draw(&Text::new(title, centre, style))
                .map_err(&err)?;
            charts.push(chart_area);
        }
        let (pw, ph) = plotting_size(&charts[0])?;
        let [x_range, y_range, z_range] = equal_scale(bounds, (pw, ph));
        draw_panel(&charts[0], paths, 1, (x_range.clone(), y_range), "y (m)")?;
        draw_panel(&charts[1], paths, 2, (x_range, z_range), "z (m)")?;
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

/// The plotting height that shows the larger of the y and z extents at the scale the x
/// extent sets on `plot_w` pixels, within [`PLOT_H`].
fn plot_height(bounds: [(f64, f64); 3], plot_w: u32) -> u32 {
    let span = |(lo, hi): (f64, f64)| {
        if lo > hi {
            MIN_SPAN_M
        } else {
            (hi - lo).max(MIN_SPAN_M)
        }
    };
    let ratio = span(bounds[1]).max(span(bounds[2])) / span(bounds[0]);
    let wanted = (f64::from(plot_w) * ratio).ceil();
    (wanted.min(f64::from(PLOT_H.1)) as u32).max(PLOT_H.0)
}

/// The legend strip: estimate, truth where there is one, the start.
fn draw_legend(area: &Area<'_>, paths: &Paths<'_>) -> Result<(), ReportError> {
    let mut entries = vec![(Swatch::Line(BLUE, 3), "estimate".to_string())];
    if paths.truth.is_some() {
        entries.push((Swatch::Line(TRUTH_COLOUR, 5), "ground truth".to_string()));
    }
    entries.push((Swatch::Dot(GREEN), "start".to_string()));
    plots::draw_legend(area, (MARGIN + Y_LABEL_AREA) as i32, &entries, FIGURE)
}

/// The plotting area's size in pixels of a panel (without its margins and label areas).
fn plotting_size(area: &Area<'_>) -> Result<(u32, u32), ReportError> {
    let probe = chart_builder(area)
        .build_cartesian_2d(0.0..1.0, 0.0..1.0)
        .map_err(draw_error(FIGURE))?;
    Ok(probe.plotting_area().dim_in_pixel())
}

/// The builder of a panel's chart (the same margins for the probe and the real chart).
fn chart_builder<'a, 'b>(area: &'a Area<'b>) -> ChartBuilder<'a, 'b, SVGBackend<'b>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA);
    builder
}

/// Ranges of x, y and z with one metres-per-pixel scale for a plotting area of `pixels`
/// (x horizontal; y and z vertical), each centred on its data, at least [`MIN_SPAN_M`] wide.
fn equal_scale(bounds: [(f64, f64); 3], pixels: (u32, u32)) -> [Range<f64>; 3] {
    let (pw, ph) = (f64::from(pixels.0.max(1)), f64::from(pixels.1.max(1)));
    let centre_span = |(lo, hi): (f64, f64)| {
        if lo > hi {
            (0.0, MIN_SPAN_M)
        } else {
            (0.5 * (lo + hi), (hi - lo).max(MIN_SPAN_M))
        }
    };
    let [x, y, z] = bounds.map(centre_span);
    let m_per_px = (x.1 / pw).max(y.1 / ph).max(z.1 / ph) * (1.0 + 2.0 * MARGIN_FRACTION);
    let around = |(centre, _): (f64, f64), px: f64| {
        let half = 0.5 * m_per_px * px;
        (centre - half)..(centre + half)
    };
    [around(x, pw), around(y, ph), around(z, ph)]
}

/// One panel: truth below, estimate above, the start dot; `axis` 1 (y) or 2 (z) vertical.
fn draw_panel(
    area: &Area<'_>,
    paths: &Paths<'_>,
    axis: usize,
    ranges: (Range<f64>, Range<f64>),
    y_desc: &str,
) -> Result<(), ReportError> {
    let err = draw_error(FIGURE);
    let (x_label, y_label) = (tick_label(&ranges.0), tick_label(&ranges.1));
    let mut ctx = chart_builder(area)
        .build_cartesian_2d(ranges.0, ranges.1)
        .map_err(&err)?;
    ctx.configure_mesh()
        .x_desc("x (m)")
        .y_desc(y_desc)
        .label_style(("sans-serif", LABEL_FONT))
        .axis_desc_style(("sans-serif", DESC_FONT))
        .x_label_formatter(&x_label)
        .y_label_formatter(&y_label)
        .light_line_style(GRID)
        .max_light_lines(1)
        .draw()
        .map_err(&err)?;
    let project =
        |ps: &[Vector3<f64>]| -> Vec<(f64, f64)> { ps.iter().map(|p| (p.x, p[axis])).collect() };
    if let Some(truth) = paths.truth {
        for line in series_lines(&project(truth), thin_stride) {
            ctx.draw_series(LineSeries::new(line, TRUTH_COLOUR.stroke_width(4)))
                .map_err(&err)?;
        }
    }
    let estimate = series_lines(&project(paths.estimate), thin_stride);
    for line in &estimate {
        ctx.draw_series(LineSeries::new(line.iter().copied(), BLUE.stroke_width(2)))
            .map_err(&err)?;
    }
    if let Some(&start) = estimate.first().and_then(|l| l.first()) {
        ctx.draw_series(std::iter::once(Circle::new(start, 5, GREEN.filled())))
            .map_err(&err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_scale_keeps_metres_per_pixel_equal() {
        let [x, y, z] = equal_scale([(0.0, 10.0), (-1.0, 1.0), (5.0, 5.0)], (500, 300));
        let per_px = |r: &Range<f64>, px: f64| (r.end - r.start) / px;
        assert!((per_px(&x, 500.0) - per_px(&y, 300.0)).abs() < 1e-12);
        assert!((per_px(&x, 500.0) - per_px(&z, 300.0)).abs() < 1e-12);
        assert!(x.start < 0.0 && x.end > 10.0);
        assert!((0.5 * (z.start + z.end) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn panels_are_as_tall_as_the_data_need() {
        assert_eq!(plot_height([(0.0, 5.0), (-0.1, 0.1), (0.0, 0.3)], 560), 180);
        assert_eq!(plot_height([(0.0, 5.0), (-1.0, 1.0), (0.0, 0.3)], 560), 224);
        assert_eq!(plot_height([(0.0, 1.0), (0.0, 5.0), (0.0, 0.3)], 560), 420);
        let none = (f64::INFINITY, f64::NEG_INFINITY);
        assert_eq!(plot_height([none; 3], 560), 420);
    }

    #[test]
    fn equal_scale_pads_empty_and_constant_data() {
        let none = (f64::INFINITY, f64::NEG_INFINITY);
        let [x, y, _] = equal_scale([none, (2.0, 2.0), none], (100, 100));
        assert!(x.end - x.start >= MIN_SPAN_M);
        assert!(y.start < 2.0 && y.end > 2.0);
    }

    #[test]
    fn panels_draw_empty_single_and_nan_paths() {
        for estimate in [
            vec![],
            vec![Vector3::new(1.0, 2.0, 3.0)],
            vec![
                Vector3::zeros(),
                Vector3::new(f64::NAN, 0.0, 0.0),
                Vector3::x(),
            ],
        ] {
            let svg = panels_svg(&Paths {
                estimate: &estimate,
                truth: None,
            })
            .unwrap();
            assert!(svg.contains("top view") && !svg.contains("NaN"));
        }
    }
}
