//! The comparison's charts, drawn with plotters' SVG backend in the style of a run's report
//! ([`crate::report`]: its fonts, grid and legend swatches):
//! - `trajectories.svg`: every scored run's positions over the ground truth, in the truth's
//!   frame (after each run's alignment), seen from above (x, y) and from the side (x, z);
//! - for `report.html`: lines over time, one per run (position error, inliers), horizontal
//!   bars (ATE as % of path) and one band per run of its pose source and lost frames.
//!
//! Row `k` of the table has colour `k` of [`PALETTE`] on every chart (the truth is black or
//! grey), so that one run reads the same everywhere. Legends wrap onto further rows where
//! there are more runs than fit on one.

use std::ops::Range;

use nalgebra::Vector3;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::io::tum::StampedPose;
use crate::odometry::{FrameStatus, PoseSource};
use crate::report::ReportError;
use crate::report::parts::{
    Area, DESC_FONT, GREEN, GREY, GRID, LABEL_FONT, LEGEND_H, ORANGE, PURPLE, RED_, Swatch,
    draw_error as report_draw_error, draw_legend, finite_bounds, format_number, series_lines,
    thin_min_max, tick_label,
};

use super::AlignedTrack;

/// Line colours of the runs (the truth is grey): sixteen distinct ones, one per method.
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

/// The colour of the table's row `row` on every chart.
pub(super) fn colour(row: usize) -> RGBColor {
    PALETTE[row % PALETTE.len()]
}

/// Legend entries per row of `trajectories.svg`, below the panels.
const LEGEND_COLUMNS: usize = 5;
/// The truth's line in `trajectories.svg` (as in a run's report: wide and grey, under the
/// runs' lines).
const TRUTH_COLOUR: RGBColor = RGBColor(110, 110, 110);
const TRUTH_WIDTH: u32 = 4;
const RUN_WIDTH: u32 = 2;

/// The range of `values` with a margin of 5 % (at least 1 cm).
fn range(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = finite_bounds(values);
    if lo > hi {
        return 0.0..1.0;
    }
    let margin = (0.05 * (hi - lo)).max(0.01);
    (lo - margin)..(hi + margin)
}

/// The SVG document: two panels (top and side view), the truth and every run, with a legend.
///
/// # Errors
/// A drawing failure of the backend.
pub(super) fn trajectories_svg(
    truth: &[StampedPose],
    runs: &[AlignedTrack],
) -> anyhow::Result<String> {
    let truth_xyz: Vec<Vector3<f64>> = truth
        .iter()
        .map(|p| p.world_from_frame.translation.vector)
        .collect();
    let all = || {
        truth_xyz
            .iter()
            .chain(runs.iter().flat_map(|r| r.positions.iter()))
    };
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
        let views: [(&str, &str, usize, Range<f64>); 2] = [
            ("top view (x, y)", "y (m)", 1, yr),
            ("side view (x, z)", "z (m)", 2, zr),
        ];
        for (area, (title, y_label, axis, y_range)) in panels.iter().zip(views) {
            let (x_tick, y_tick) = (tick_label(&xr), tick_label(&y_range));
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 20))
                .margin(12)
                .x_label_area_size(45)
                .y_label_area_size(70)
                .build_cartesian_2d(xr.clone(), y_range)
                .map_err(draw_error)?;
            chart
                .configure_mesh()
                .x_desc("x (m)")
                .y_desc(y_label)
                .label_style(("sans-serif", LABEL_FONT))
                .axis_desc_style(("sans-serif", DESC_FONT))
                .x_label_formatter(&x_tick)
                .y_label_formatter(&y_tick)
                .light_line_style(GRID)
                .max_light_lines(1)
                .draw()
                .map_err(draw_error)?;
            let line = |p: &Vector3<f64>| (p.x, p[axis]);
            chart
                .draw_series(LineSeries::new(
                    truth_xyz.iter().map(line),
                    TRUTH_COLOUR.stroke_width(TRUTH_WIDTH),
                ))
                .map_err(draw_error)?;
            for run in runs {
                chart
                    .draw_series(LineSeries::new(
                        run.positions.iter().map(line),
                        colour(run.row).stroke_width(RUN_WIDTH),
                    ))
                    .map_err(draw_error)?;
            }
        }
        // The legend below both panels, row by row.
        let entries = std::iter::once(("ground truth", TRUTH_COLOUR, TRUTH_WIDTH)).chain(
            runs.iter()
                .map(|run| (run.label.as_str(), colour(run.row), RUN_WIDTH + 1)),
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
                    (x + 38, y),
                    TextStyle::from(("sans-serif", LABEL_FONT).into_font())
                        .pos(Pos::new(HPos::Left, VPos::Center)),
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

/// Width of the page's charts, pixels (as a run's report's wide charts).
const WIDE: u32 = 1300;
/// Margins and label areas of the page's charts, pixels.
const MARGIN: u32 = 12;
const X_LABEL_AREA: u32 = 45;
const Y_LABEL_AREA: u32 = 80;
/// Height of the plotting part of a chart over time (below its legend), pixels.
const TIME_PLOT_H: u32 = 340;
/// Height of one bar or band row, pixels.
const ROW_H: u32 = 32;

/// One run's line on a chart over time.
#[derive(Debug, Clone)]
pub(super) struct Series {
    pub label: String,
    pub colour: RGBColor,
    /// `(seconds, value)`; non-finite points break the line.
    pub points: Vec<(f64, f64)>,
}

/// The horizontal room [`draw_legend`] takes for an entry labelled `label`, pixels.
fn legend_entry_px(label: &str) -> i32 {
    34 + 8 * label.chars().count() as i32 + 30
}

/// `entries` in legend rows, each at most `width` pixels wide from `x0`, in order.
fn legend_rows(entries: Vec<(Swatch, String)>, x0: i32, width: i32) -> Vec<Vec<(Swatch, String)>> {
    let mut rows: Vec<Vec<(Swatch, String)>> = Vec::new();
    let mut x = x0;
    for entry in entries {
        let w = legend_entry_px(&entry.1);
        match rows.last_mut() {
            Some(row) if x + w <= width => row.push(entry),
            _ => {
                rows.push(vec![entry]);
                x = x0;
            }
        }
        x += w;
    }
    rows
}

/// Draw `rows` of legend entries, one strip of [`LEGEND_H`] each, into `area`.
fn draw_legend_rows(
    area: &Area<'_>,
    x0: i32,
    rows: &[Vec<(Swatch, String)>],
    figure: &'static str,
) -> Result<(), ReportError> {
    if rows.is_empty() {
        return Ok(());
    }
    for (strip, row) in area.split_evenly((rows.len(), 1)).iter().zip(rows) {
        draw_legend(strip, x0, row, figure)?;
    }
    Ok(())
}

/// The span of `values` (finite ones): `lo..hi`, a second wide where there is one value or
/// none.
pub(super) fn time_span(values: impl Iterator<Item = f64>) -> Range<f64> {
    let (lo, hi) = finite_bounds(values);
    if lo > hi {
        0.0..1.0
    } else if lo == hi {
        lo..lo + 1.0
    } else {
        lo..hi
    }
}

/// `0..` the largest finite value plus 8 %, at least `0..min_span`.
fn zero_based(values: impl Iterator<Item = f64>, min_span: f64) -> Range<f64> {
    let (_, hi) = finite_bounds(values);
    let top = if hi.is_finite() {
        hi.max(0.0) * 1.08
    } else {
        0.0
    };
    0.0..top.max(min_span)
}

/// Lines over time on `time`, one per series, a legend above (wrapping onto more rows), the
/// y axis from 0 (at least `y_min_span` high).
///
/// # Errors
/// A drawing failure.
pub(super) fn time_lines_svg(
    figure: &'static str,
    time: Range<f64>,
    y_desc: &str,
    y_min_span: f64,
    series: &[Series],
) -> Result<String, ReportError> {
    let err = report_draw_error(figure);
    let x0 = (MARGIN + Y_LABEL_AREA) as i32;
    let entries = series
        .iter()
        .map(|s| (Swatch::Line(s.colour, 3), s.label.clone()))
        .collect();
    let rows = legend_rows(entries, x0, WIDE as i32);
    let legend_h = LEGEND_H * rows.len() as u32;
    let y_range = zero_based(
        series.iter().flat_map(|s| s.points.iter().map(|p| p.1)),
        y_min_span,
    );
    let (x_tick, y_tick) = (tick_label(&time), tick_label(&y_range));
    let mut svg = String::new();
    {
        let root =
            SVGBackend::with_string(&mut svg, (WIDE, legend_h + TIME_PLOT_H)).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let (legend, plot) = root.split_vertically(legend_h);
        draw_legend_rows(&legend, x0, &rows, figure)?;
        let mut ctx = ChartBuilder::on(&plot)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(time, y_range)
            .map_err(&err)?;
        ctx.configure_mesh()
            .x_desc("time (s)")
            .y_desc(y_desc)
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", DESC_FONT))
            .x_label_formatter(&x_tick)
            .y_label_formatter(&y_tick)
            .light_line_style(GRID)
            .max_light_lines(1)
            .draw()
            .map_err(&err)?;
        for s in series {
            for piece in series_lines(&s.points, thin_min_max) {
                ctx.draw_series(LineSeries::new(piece, s.colour.stroke_width(2)))
                    .map_err(&err)?;
            }
        }
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

/// One run's bar of the ATE chart.
#[derive(Debug, Clone)]
pub(super) struct Bar {
    pub label: String,
    pub colour: RGBColor,
    pub ate_percent_of_path: f64,
    pub ate_rmse_m: f64,
}

/// The room for the longest of `labels` left of a chart's rows, pixels (at least the usual
/// y label area).
fn name_area_px<'a>(labels: impl Iterator<Item = &'a str>) -> u32 {
    let longest = labels.map(|l| l.chars().count()).max().unwrap_or(0) as u32;
    (longest * 9 + 24).max(Y_LABEL_AREA)
}

/// Horizontal bars of the ATE as % of path, one per run in the table's order from the top,
/// each labelled with its name on the left and its figures on the right.
///
/// # Errors
/// A drawing failure.
pub(super) fn ate_bars_svg(bars: &[Bar]) -> Result<String, ReportError> {
    let figure = "ATE";
    let err = report_draw_error(figure);
    let n = bars.len();
    let longest = bars
        .iter()
        .map(|b| b.ate_percent_of_path)
        .filter(|v| v.is_finite())
        .fold(0.0, f64::max);
    let x_range = 0.0..(longest * 1.45).max(1e-3);
    let x_tick = tick_label(&x_range);
    let height = 2 * MARGIN + X_LABEL_AREA + ROW_H * n as u32 + 10;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDE, height)).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let mut ctx = ChartBuilder::on(&root)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(name_area_px(bars.iter().map(|b| b.label.as_str())))
            .build_cartesian_2d(x_range, 0.0..n.max(1) as f64)
            .map_err(&err)?;
        ctx.configure_mesh()
            .x_desc("ATE (% of path length)")
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", DESC_FONT))
            .x_label_formatter(&x_tick)
            .disable_y_mesh()
            .disable_y_axis()
            .light_line_style(GRID)
            .max_light_lines(1)
            .draw()
            .map_err(&err)?;
        let row_of = |k: usize| (n - 1 - k) as f64;
        let rects = bars.iter().enumerate().map(|(k, b)| {
            let value = if b.ate_percent_of_path.is_finite() {
                b.ate_percent_of_path
            } else {
                0.0
            };
            Rectangle::new(
                [(0.0, row_of(k) + 0.18), (value, row_of(k) + 0.82)],
                b.colour.filled(),
            )
        });
        ctx.draw_series(rects).map_err(&err)?;
        let font = || TextStyle::from(("sans-serif", LABEL_FONT).into_font());
        for (k, b) in bars.iter().enumerate() {
            let value = if b.ate_percent_of_path.is_finite() {
                b.ate_percent_of_path
            } else {
                0.0
            };
            let (x0, y) = ctx.backend_coord(&(0.0, row_of(k) + 0.5));
            let (x1, _) = ctx.backend_coord(&(value, row_of(k) + 0.5));
            let left = font().pos(Pos::new(HPos::Right, VPos::Center));
            root.draw(&Text::new(b.label.clone(), (x0 - 8, y), left))
                .map_err(&err)?;
            let text = format!(
                "{} % ({} m)",
                format_number(b.ate_percent_of_path),
                format_number(b.ate_rmse_m)
            );
            let right = font().pos(Pos::new(HPos::Left, VPos::Center));
            root.draw(&Text::new(text, (x1 + 6, y), right))
                .map_err(&err)?;
        }
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

/// What a band shows at a frame: lost, or where its pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Lost,
    Source(PoseSource),
}

impl State {
    /// A frame's state: lost where tracking was lost after the initialisation (as the
    /// summary's `tracking_lost_frames` counts), else its pose source.
    fn of(s: &FrameStatus, initialised: bool) -> Self {
        if s.lost && initialised {
            Self::Lost
        } else {
            Self::Source(s.source)
        }
    }

    /// Every frame's state, in order: the frames before the first initialised one are
    /// never lost.
    fn all(statuses: &[FrameStatus]) -> Vec<Self> {
        let mut initialised = false;
        statuses
            .iter()
            .map(|s| {
                initialised |= s.source != PoseSource::Uninitialised;
                Self::of(s, initialised)
            })
            .collect()
    }

    fn colour(self) -> RGBColor {
        match self {
            Self::Lost => RED_,
            Self::Source(PoseSource::Vision) => GREEN,
            Self::Source(PoseSource::Inertial) => ORANGE,
            Self::Source(PoseSource::ConstantVelocity) => PURPLE,
            Self::Source(PoseSource::Uninitialised) => GREY,
        }
    }

    fn label(self) -> &'static str {
        match self {
            Self::Lost => "lost",
            Self::Source(s) => s.as_str(),
        }
    }
}

/// Every state, in the legend's order.
const STATES: [State; 5] = [
    State::Source(PoseSource::Vision),
    State::Source(PoseSource::Inertial),
    State::Source(PoseSource::ConstantVelocity),
    State::Source(PoseSource::Uninitialised),
    State::Lost,
];

/// Runs of consecutive frames in one state: `(start_s, end_s, state)`, a frame lasting until
/// the next one (the last one the median frame interval, 1/30 s for a single frame).
fn state_runs(statuses: &[FrameStatus], seconds: impl Fn(i64) -> f64) -> Vec<(f64, f64, State)> {
    let times: Vec<f64> = statuses.iter().map(|s| seconds(s.t_ns)).collect();
    let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let last_gap = gaps.get(gaps.len() / 2).copied().unwrap_or(1.0 / 30.0);
    let mut runs: Vec<(f64, f64, State)> = Vec::new();
    for (i, (state, &t)) in State::all(statuses).into_iter().zip(&times).enumerate() {
        let end = times.get(i + 1).copied().unwrap_or(t + last_gap);
        match runs.last_mut() {
            Some(run) if run.2 == state => run.1 = end,
            _ => runs.push((t, end, state)),
        }
    }
    runs
}

/// The frames lost after the initialisation (the red ones of a band).
pub(super) fn lost_frames(statuses: &[FrameStatus]) -> usize {
    State::all(statuses)
        .into_iter()
        .filter(|s| *s == State::Lost)
        .count()
}

/// One run's band: its label and its frames.
#[derive(Debug, Clone)]
pub(super) struct Band<'a> {
    pub label: String,
    pub statuses: &'a [FrameStatus],
}

/// One band per run (the table's order from the top) over `time`: each frame coloured by
/// where its pose came from, red where tracking was lost after the initialisation; `t0_ns`
/// is the axis' origin.
///
/// # Errors
/// A drawing failure.
pub(super) fn bands_svg(
    bands: &[Band<'_>],
    t0_ns: i64,
    time: Range<f64>,
) -> Result<String, ReportError> {
    let figure = "pose source";
    let err = report_draw_error(figure);
    let seconds = |t_ns: i64| t_ns.saturating_sub(t0_ns) as f64 * 1e-9;
    let n = bands.len();
    let name_px = name_area_px(bands.iter().map(|b| b.label.as_str()));
    let entries = STATES
        .iter()
        .filter(|&&state| {
            bands
                .iter()
                .any(|b| State::all(b.statuses).contains(&state))
        })
        .map(|&state| (Swatch::Block(state.colour()), state.label().to_string()))
        .collect();
    let x0 = (MARGIN + name_px) as i32;
    let rows = legend_rows(entries, x0, WIDE as i32);
    let legend_h = LEGEND_H * rows.len() as u32;
    let height = legend_h + 2 * MARGIN + X_LABEL_AREA + ROW_H * n as u32 + 10;
    let x_tick = tick_label(&time);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDE, height)).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let (legend, plot) = root.split_vertically(legend_h);
        draw_legend_rows(&legend, x0, &rows, figure)?;
        let mut ctx = ChartBuilder::on(&plot)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(name_px)
            .build_cartesian_2d(time.clone(), 0.0..n.max(1) as f64)
            .map_err(&err)?;
        ctx.configure_mesh()
            .x_desc("time (s)")
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", DESC_FONT))
            .x_label_formatter(&x_tick)
            .disable_y_mesh()
            .disable_y_axis()
            .light_line_style(GRID)
            .max_light_lines(1)
            .draw()
            .map_err(&err)?;
        let row_of = |k: usize| (n - 1 - k) as f64;
        let clamp = |t: f64| t.clamp(time.start, time.end);
        for (k, band) in bands.iter().enumerate() {
            let (lo, hi) = (row_of(k) + 0.15, row_of(k) + 0.85);
            let rects = state_runs(band.statuses, seconds)
                .into_iter()
                .map(move |(a, b, state)| {
                    Rectangle::new([(clamp(a), lo), (clamp(b), hi)], state.colour().filled())
                });
            ctx.draw_series(rects).map_err(&err)?;
        }
        let style = TextStyle::from(("sans-serif", LABEL_FONT).into_font())
            .pos(Pos::new(HPos::Right, VPos::Center));
        for (k, band) in bands.iter().enumerate() {
            let (px, py) = ctx.backend_coord(&(time.start, row_of(k) + 0.5));
            root.draw(&Text::new(band.label.clone(), (px - 8, py), style.clone()))
                .map_err(&err)?;
        }
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn status(t_ns: i64, lost: bool, source: PoseSource) -> FrameStatus {
        FrameStatus {
            t_ns,
            tracks: 100,
            correspondences: 90,
            inliers: 80,
            lost,
            source,
            keyframe: false,
        }
    }

    #[test]
    fn legends_wrap_onto_rows_that_fit() {
        let entries: Vec<(Swatch, String)> = (0..20)
            .map(|i| (Swatch::Line(colour(i), 3), format!("mono method-{i:02}")))
            .collect();
        let rows = legend_rows(entries, 92, WIDE as i32);
        assert!(rows.len() > 1);
        assert_eq!(rows.iter().map(Vec::len).sum::<usize>(), 20);
        for row in &rows {
            let w: i32 = row.iter().map(|e| legend_entry_px(&e.1)).sum();
            assert!(92 + w <= WIDE as i32, "{w}");
        }
        assert!(legend_rows(Vec::new(), 0, 100).is_empty());
    }

    #[test]
    fn states_merge_neighbours_and_lost_after_initialisation_wins_over_the_source() {
        let st = [
            status(0, true, PoseSource::Uninitialised),
            status(100_000_000, false, PoseSource::Vision),
            status(200_000_000, true, PoseSource::Inertial),
            status(300_000_000, true, PoseSource::Inertial),
            status(400_000_000, false, PoseSource::Vision),
        ];
        let runs = state_runs(&st, |t| t as f64 * 1e-9);
        let states: Vec<State> = runs.iter().map(|r| r.2).collect();
        assert_eq!(
            states,
            [
                State::Source(PoseSource::Uninitialised),
                State::Source(PoseSource::Vision),
                State::Lost,
                State::Source(PoseSource::Vision),
            ]
        );
        assert!((runs[2].0 - 0.2).abs() < 1e-12 && (runs[2].1 - 0.4).abs() < 1e-12);
        assert!((runs[3].1 - 0.5).abs() < 1e-12);
        assert_eq!(lost_frames(&st), 2);
        let again = [
            status(0, true, PoseSource::Uninitialised),
            status(1, false, PoseSource::Vision),
            status(2, true, PoseSource::Uninitialised),
        ];
        assert_eq!(State::all(&again)[2], State::Lost);
        assert_eq!(lost_frames(&again), 1);
    }

    #[test]
    fn charts_draw_empty_and_degenerate_inputs() {
        let svg = time_lines_svg("t", 0.0..1.0, "m", 1e-6, &[]).unwrap();
        assert!(svg.starts_with("<svg"));
        let one = Series {
            label: "a<b".into(),
            colour: colour(0),
            points: vec![(0.5, f64::NAN), (0.6, 2.0)],
        };
        let svg = time_lines_svg("t", time_span([0.6].into_iter()), "m", 1e-6, &[one]).unwrap();
        assert!(svg.contains("a&lt;b") && !svg.contains("NaN"));
        let bars = [Bar {
            label: "mono none".into(),
            colour: colour(1),
            ate_percent_of_path: 0.0,
            ate_rmse_m: 0.0,
        }];
        assert!(ate_bars_svg(&bars).unwrap().contains("mono none"));
        assert!(ate_bars_svg(&[]).unwrap().starts_with("<svg"));
        let st = [status(0, false, PoseSource::Vision)];
        let band = Band {
            label: "stereo".into(),
            statuses: &st,
        };
        let svg = bands_svg(&[band], 0, 0.0..1.0).unwrap();
        assert!(svg.contains("stereo") && svg.contains("vision"));
        assert_eq!(time_span(std::iter::empty()), 0.0..1.0);
        assert_eq!(zero_based([f64::NAN].into_iter(), 1.0), 0.0..1.0);
    }
}
