//! The report's charts, drawn with plotters' SVG backend into strings: the position error, the
//! tracking counts, the pose-source band and the stage timings; and the pieces every chart
//! shares (axis ranges that survive empty or constant data, thinning of long series, breaking
//! lines at non-finite values, a legend strip, text placed at data coordinates).
//!
//! Conventions: time axes are seconds from the run's first frame; one SVG user unit is one
//! pixel at the page's natural size; fonts are the browser's `sans-serif` (plotters' SVG text,
//! laid out by the browser).

use std::ops::Range;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::odometry::{FrameStatus, PoseSource};

use super::ReportError;
use super::seconds_since;
use super::summary::format_number;
use super::truth::TruthComparison;

/// The most points drawn per series; longer series are thinned.
pub(crate) const MAX_SERIES_POINTS: usize = 2000;

/// A drawing area of the SVG backend.
pub(crate) type Area<'a> = DrawingArea<SVGBackend<'a>, Shift>;

/// Width of the wide single-panel charts, pixels.
const WIDE: u32 = 1300;
/// Height of the legend strip above a chart, pixels.
pub(crate) const LEGEND_H: u32 = 30;
/// Font sizes (plotters' size; the SVG's font-size is this / 1.24).
pub(crate) const LABEL_FONT: u32 = 16;
pub(crate) const DESC_FONT: u32 = 18;

pub(crate) const BLUE: RGBColor = RGBColor(31, 119, 180);
pub(crate) const ORANGE: RGBColor = RGBColor(255, 127, 14);
pub(crate) const GREEN: RGBColor = RGBColor(44, 160, 44);
pub(crate) const RED_: RGBColor = RGBColor(214, 39, 40);
pub(crate) const PURPLE: RGBColor = RGBColor(148, 103, 189);
pub(crate) const GREY: RGBColor = RGBColor(150, 150, 150);
const ROW_BACKGROUND: RGBColor = RGBColor(240, 240, 240);

/// The time axis shared by the error, tracking and pose-source charts, so that they line up
/// one above the other: seconds from `t0_ns`, from the first stamp to one frame interval
/// after the last.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TimeAxis {
    pub t0_ns: i64,
    pub range_s: Range<f64>,
}

impl TimeAxis {
    /// The axis over `stamps_ns` (any order), its origin at `t0_ns`; `0..1` s without stamps.
    pub(crate) fn new(stamps_ns: impl Iterator<Item = i64>, t0_ns: i64) -> Self {
        let mut stamps: Vec<i64> = stamps_ns.collect();
        stamps.sort_unstable();
        stamps.dedup();
        let range_s = match (stamps.first(), stamps.last()) {
            (Some(&first), Some(&last)) if last > first => {
                let interval_ns = (last - first) / (stamps.len() as i64 - 1);
                seconds_since(first, t0_ns)..seconds_since(last.saturating_add(interval_ns), t0_ns)
            }
            (Some(&first), _) => {
                let start = seconds_since(first, t0_ns);
                start..start + 1.0
            }
            _ => 0.0..1.0,
        };
        Self { t0_ns, range_s }
    }

    /// Seconds of `t_ns` on this axis.
    pub(crate) fn seconds(&self, t_ns: i64) -> f64 {
        seconds_since(t_ns, self.t0_ns)
    }
}

/// The drawing failure of `figure` as a [`ReportError`].
pub(crate) fn draw_error(
    figure: &'static str,
) -> impl Fn(DrawingAreaErrorKind<std::io::Error>) -> ReportError {
    move |e| ReportError::Draw {
        figure,
        message: e.to_string(),
    }
}

/// `0..` the largest finite value plus 8 % (at least `min_span`); below 0 too where a value
/// is negative.
fn zero_based_range(values: impl Iterator<Item = f64>, min_span: f64) -> Range<f64> {
    let (lo, hi) = finite_bounds(values);
    if lo > hi {
        return 0.0..min_span;
    }
    let (lo, hi) = (lo.min(0.0), hi.max(0.0));
    let top = (hi + 0.08 * (hi - lo)).max(lo + min_span);
    let bottom = if lo < 0.0 { lo - 0.08 * (hi - lo) } else { 0.0 };
    bottom..top
}

/// The smallest and largest finite value (`+inf, -inf` when there is none).
pub(crate) fn finite_bounds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

/// `points` split where a coordinate is not finite: the pieces of a line to draw.
pub(crate) fn finite_runs(points: &[(f64, f64)]) -> Vec<Vec<(f64, f64)>> {
    let mut runs = Vec::new();
    let mut current = Vec::new();
    for &(x, y) in points {
        if x.is_finite() && y.is_finite() {
            current.push((x, y));
        } else if !current.is_empty() {
            runs.push(std::mem::take(&mut current));
        }
    }
    if !current.is_empty() {
        runs.push(current);
    }
    runs
}

/// Every `k`-th point and the last, at most about `max_points`: for paths (trajectories).
pub(crate) fn thin_stride(points: &[(f64, f64)], max_points: usize) -> Vec<(f64, f64)> {
    let max_points = max_points.max(2);
    if points.len() <= max_points {
        return points.to_vec();
    }
    let k = points.len().div_ceil(max_points - 1);
    let mut out: Vec<(f64, f64)> = points.iter().step_by(k).copied().collect();
    if !(points.len() - 1).is_multiple_of(k) {
        out.extend(points.last());
    }
    out
}

/// The lowest and highest point of each bucket, in their order, at most `max_points`: for
/// time series, where a stride would miss the peaks.
pub(crate) fn thin_min_max(points: &[(f64, f64)], max_points: usize) -> Vec<(f64, f64)> {
    let max_points = max_points.max(2);
    if points.len() <= max_points {
        return points.to_vec();
    }
    let bucket = points.len().div_ceil(max_points / 2);
    let mut out = Vec::with_capacity(max_points);
    for chunk in points.chunks(bucket) {
        let mut lo = 0;
        let mut hi = 0;
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = (lo.min(hi), lo.max(hi));
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    out
}

/// A way of thinning a series to at most a number of points.
pub(crate) type Thinning = fn(&[(f64, f64)], usize) -> Vec<(f64, f64)>;

/// The lines of a series: split at non-finite points, each piece thinned by `thin` to its
/// share of [`MAX_SERIES_POINTS`].
pub(crate) fn series_lines(points: &[(f64, f64)], thin: Thinning) -> Vec<Vec<(f64, f64)>> {
    let runs = finite_runs(points);
    let total: usize = runs.iter().map(Vec::len).sum();
    runs.iter()
        .map(|run| thin(run, (MAX_SERIES_POINTS * run.len()).div_ceil(total.max(1))))
        .collect()
}

/// How a legend entry is drawn.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Swatch {
    Line(RGBColor, u32),
    Block(RGBColor),
    Dot(RGBColor),
}

/// A legend strip: the entries from left to right, starting `x0` pixels in.
pub(crate) fn draw_legend(
    area: &Area<'_>,
    x0: i32,
    entries: &[(Swatch, String)],
    figure: &'static str,
) -> Result<(), ReportError> {
    let err = draw_error(figure);
    let y = area.dim_in_pixel().1 as i32 / 2;
    let style = TextStyle::from(("sans-serif", LABEL_FONT).into_font())
        .pos(Pos::new(HPos::Left, VPos::Center));
    let mut x = x0;
    for (swatch, label) in entries {
        match *swatch {
            Swatch::Line(c, w) => area
                .draw(&PathElement::new(
                    vec![(x, y), (x + 28, y)],
                    c.stroke_width(w),
                ))
                .map_err(&err)?,
            Swatch::Block(c) => area
                .draw(&Rectangle::new(
                    [(x + 4, y - 7), (x + 24, y + 7)],
                    c.filled(),
                ))
                .map_err(&err)?,
            Swatch::Dot(c) => area
                .draw(&Circle::new((x + 14, y), 4, c.filled()))
                .map_err(&err)?,
        }
        area.draw(&Text::new(label.clone(), (x + 34, y), style.clone()))
            .map_err(&err)?;
        x += 34 + 8 * label.chars().count() as i32 + 30;
    }
    Ok(())
}

/// Tick labels of an axis over `range`: [`format_number`], with ticks within a billionth of
/// the span from 0 shown as `0` (not `-2.22e-16`).
pub(crate) fn tick_label(range: &Range<f64>) -> impl Fn(&f64) -> String + use<> {
    let zero = (range.end - range.start).abs() * 1e-9;
    move |v: &f64| {
        if v.abs() <= zero {
            "0".to_string()
        } else {
            format_number(*v)
        }
    }
}

/// The colour of the light grid lines, one between two labelled ones.
pub(crate) const GRID: RGBColor = RGBColor(238, 238, 238);

/// One line of a time chart.
struct Line {
    label: String,
    colour: RGBColor,
    width: u32,
    points: Vec<(f64, f64)>,
}

/// Markers on a time chart (e.g. keyframes).
struct Dots {
    label: String,
    colour: RGBColor,
    points: Vec<(f64, f64)>,
}

/// A chart of values over time: lines, dots, a legend strip above.
struct TimeChart {
    time: Range<f64>,
    figure: &'static str,
    height: u32,
    y_desc: &'static str,
    /// The smallest span of the y axis (its unit's scale).
    y_min_span: f64,
    lines: Vec<Line>,
    dots: Option<Dots>,
}

/// Margins and label areas of the single-panel charts, pixels.
const MARGIN: u32 = 12;
const X_LABEL_AREA: u32 = 45;
const Y_LABEL_AREA: u32 = 80;

/// Draw `chart` into an SVG string.
fn time_chart_svg(chart: &TimeChart) -> Result<String, ReportError> {
    let err = draw_error(chart.figure);
    let all_points = || {
        chart
            .lines
            .iter()
            .flat_map(|l| l.points.iter())
            .chain(chart.dots.iter().flat_map(|d| d.points.iter()))
    };
    let x_range = chart.time.clone();
    let y_range = zero_based_range(all_points().map(|p| p.1), chart.y_min_span);
    let (x_label, y_label) = (tick_label(&x_range), tick_label(&y_range));
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDE, chart.height)).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let (legend, plot) = root.split_vertically(LEGEND_H);
        let mut entries: Vec<(Swatch, String)> = chart
            .lines
            .iter()
            .map(|l| (Swatch::Line(l.colour, l.width + 1), l.label.clone()))
            .collect();
        if let Some(d) = &chart.dots {
            entries.push((Swatch::Dot(d.colour), d.label.clone()));
        }
        draw_legend(
            &legend,
            (MARGIN + Y_LABEL_AREA) as i32,
            &entries,
            chart.figure,
        )?;
        let mut ctx = ChartBuilder::on(&plot)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(x_range, y_range)
            .map_err(&err)?;
        ctx.configure_mesh()
            .x_desc("time (s)")
            .y_desc(chart.y_desc)
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", DESC_FONT))
            .x_label_formatter(&x_label)
            .y_label_formatter(&y_label)
            .light_line_style(GRID)
            .max_light_lines(1)
            .draw()
            .map_err(&err)?;
        for line in &chart.lines {
            for piece in series_lines(&line.points, thin_min_max) {
                ctx.draw_series(LineSeries::new(piece, line.colour.stroke_width(line.width)))
                    .map_err(&err)?;
            }
        }
        if let Some(d) = &chart.dots {
            let points = series_lines(&d.points, thin_stride).concat();
            ctx.draw_series(
                points
                    .into_iter()
                    .map(|p| Circle::new(p, 3, d.colour.filled())),
            )
            .map_err(&err)?;
        }
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

/// The position error over time (seconds from `t0_ns`), and the RMSE as a thin grey line.
pub(crate) fn error_svg(c: &TruthComparison, time: &TimeAxis) -> Result<String, ReportError> {
    let points: Vec<(f64, f64)> = c
        .errors
        .iter()
        .map(|&(t, e)| (time.seconds(t), e))
        .collect();
    let (first, last) = finite_bounds(points.iter().map(|p| p.0));
    let rmse_line = if first <= last && c.rmse_m.is_finite() {
        vec![(first, c.rmse_m), (last, c.rmse_m)]
    } else {
        Vec::new()
    };
    time_chart_svg(&TimeChart {
        time: time.range_s.clone(),
        figure: "position error",
        height: 360,
        y_desc: "position error (m)",
        y_min_span: 1e-6,
        lines: vec![
            Line {
                label: "RMSE".into(),
                colour: GREY,
                width: 1,
                points: rmse_line,
            },
            Line {
                label: "position error".into(),
                colour: RED_,
                width: 2,
                points,
            },
        ],
        dots: None,
    })
}

/// Tracks and inliers per frame over time, keyframes as dots on the inlier line.
pub(crate) fn tracking_svg(
    statuses: &[FrameStatus],
    time: &TimeAxis,
) -> Result<String, ReportError> {
    let t = |s: &FrameStatus| time.seconds(s.t_ns);
    let tracks = statuses.iter().map(|s| (t(s), s.tracks as f64)).collect();
    let inliers = statuses.iter().map(|s| (t(s), s.inliers as f64)).collect();
    let keyframes = statuses
        .iter()
        .filter(|s| s.keyframe)
        .map(|s| (t(s), s.inliers as f64))
        .collect();
    time_chart_svg(&TimeChart {
        time: time.range_s.clone(),
        figure: "tracking",
        height: 380,
        y_desc: "features per frame",
        y_min_span: 1.0,
        lines: vec![
            Line {
                label: "tracks".into(),
                colour: BLUE,
                width: 2,
                points: tracks,
            },
            Line {
                label: "inliers".into(),
                colour: ORANGE,
                width: 2,
                points: inliers,
            },
        ],
        dots: Some(Dots {
            label: "keyframe".into(),
            colour: GREEN,
            points: keyframes,
        }),
    })
}

/// The colour of a pose source in the band.
fn source_colour(source: PoseSource) -> RGBColor {
    match source {
        PoseSource::Vision => GREEN,
        PoseSource::Inertial => ORANGE,
        PoseSource::ConstantVelocity => PURPLE,
        PoseSource::Uninitialised => GREY,
    }
}

/// Every pose source, in the legend's order.
const SOURCES: [PoseSource; 4] = [
    PoseSource::Vision,
    PoseSource::Inertial,
    PoseSource::ConstantVelocity,
    PoseSource::Uninitialised,
];

/// Runs of consecutive frames with the same `key`: `(start_s, end_s, key)`, a frame lasting
/// until the next one (the last one the median frame interval, 1/30 s for a single frame).
fn runs_of<K: PartialEq + Copy>(
    statuses: &[FrameStatus],
    t0_ns: i64,
    key: impl Fn(&FrameStatus) -> K,
) -> Vec<(f64, f64, K)> {
    let times: Vec<f64> = statuses
        .iter()
        .map(|s| seconds_since(s.t_ns, t0_ns))
        .collect();
    let mut gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let last_gap = gaps.get(gaps.len() / 2).copied().unwrap_or(1.0 / 30.0);
    let mut runs: Vec<(f64, f64, K)> = Vec::new();
    for (i, s) in statuses.iter().enumerate() {
        let end = times.get(i + 1).copied().unwrap_or(times[i] + last_gap);
        let k = key(s);
        match runs.last_mut() {
            Some(run) if run.2 == k => run.1 = end,
            _ => runs.push((times[i], end, k)),
        }
    }
    runs
}

/// Rows of the pose-source band (y ranges in chart units).
const SOURCE_ROW: (f64, f64) = (1.1, 1.9);
const LOST_ROW: (f64, f64) = (0.1, 0.9);

/// The pose source of each frame as a coloured band, and the lost frames as a red band below.
pub(crate) fn pose_source_svg(
    statuses: &[FrameStatus],
    time: &TimeAxis,
) -> Result<String, ReportError> {
    let t0_ns = time.t0_ns;
    let figure = "pose source";
    let err = draw_error(figure);
    let sources = runs_of(statuses, t0_ns, |s| s.source);
    let lost = runs_of(statuses, t0_ns, |s| s.lost);
    let x_range = time.range_s.clone();
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDE, 200)).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let (legend, plot) = root.split_vertically(LEGEND_H);
        let mut entries: Vec<(Swatch, String)> = SOURCES
            .iter()
            .filter(|&&src| statuses.iter().any(|s| s.source == src))
            .map(|&src| (Swatch::Block(source_colour(src)), src.as_str().to_string()))
            .collect();
        entries.push((Swatch::Block(RED_), "lost".into()));
        draw_legend(&legend, (MARGIN + Y_LABEL_AREA) as i32, &entries, figure)?;
        let mut ctx = ChartBuilder::on(&plot)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(x_range.clone(), 0.0..2.0)
            .map_err(&err)?;
        ctx.configure_mesh()
            .x_desc("time (s)")
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", DESC_FONT))
            .x_label_formatter(&tick_label(&x_range))
            .disable_y_mesh()
            .disable_y_axis()
            .light_line_style(GRID)
            .max_light_lines(1)
            .draw()
            .map_err(&err)?;
        for row in [SOURCE_ROW, LOST_ROW] {
            ctx.draw_series(std::iter::once(Rectangle::new(
                [(x_range.start, row.0), (x_range.end, row.1)],
                ROW_BACKGROUND.filled(),
            )))
            .map_err(&err)?;
        }
        let bars = sources.iter().map(|&(a, b, src)| {
            Rectangle::new(
                [(a, SOURCE_ROW.0), (b, SOURCE_ROW.1)],
                source_colour(src).filled(),
            )
        });
        ctx.draw_series(bars).map_err(&err)?;
        let lost_bars = lost
            .iter()
            .filter(|r| r.2)
            .map(|&(a, b, _)| Rectangle::new([(a, LOST_ROW.0), (b, LOST_ROW.1)], RED_.filled()));
        ctx.draw_series(lost_bars).map_err(&err)?;
        let style = TextStyle::from(("sans-serif", LABEL_FONT).into_font())
            .pos(Pos::new(HPos::Right, VPos::Center));
        for (label, row) in [("source", SOURCE_ROW), ("lost", LOST_ROW)] {
            let (px, py) = ctx.backend_coord(&(x_range.start, 0.5 * (row.0 + row.1)));
            root.draw(&Text::new(label, (px - 8, py), style.clone()))
                .map_err(&err)?;
        }
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

/// The pose-source caption: the lost frames and the frames per source.
pub(crate) fn pose_source_caption(statuses: &[FrameStatus]) -> String {
    let lost = statuses.iter().filter(|s| s.lost).count();
    let share = 100.0 * lost as f64 / statuses.len().max(1) as f64;
    let counts: Vec<String> = SOURCES
        .iter()
        .filter_map(|&src| {
            let n = statuses.iter().filter(|s| s.source == src).count();
            (n > 0).then(|| format!("{} {n}", src.as_str()))
        })
        .collect();
    format!(
        "Where each frame's pose came from (top band) and the frames where tracking was lost \
         (red, bottom band): {lost} lost frames of {} ({} %); frames per source: {}.",
        statuses.len(),
        percent(share),
        counts.join(", ")
    )
}

/// A share in percent with one decimal (`0.5`, `12.3`), `0` and `100` bare.
fn percent(share: f64) -> String {
    if share == 0.0 || share == 100.0 {
        format!("{share}")
    } else {
        format!("{share:.1}")
    }
}

/// Horizontal bars of the stage timings (largest first, from the top), each labelled with
/// its milliseconds and its share of the sum.
pub(crate) fn timings_svg(stages: &[(String, f64)]) -> Result<String, ReportError> {
    let figure = "timings";
    let err = draw_error(figure);
    let n = stages.len();
    let total: f64 = stages.iter().map(|s| s.1).sum();
    let longest = stages.iter().map(|s| s.1).fold(0.0, f64::max);
    let name_px = stages
        .iter()
        .map(|s| s.0.chars().count())
        .max()
        .unwrap_or(0) as u32
        * 9
        + 24;
    let height = 2 * MARGIN + X_LABEL_AREA + 32 * n as u32 + 10;
    let x_range = 0.0..(longest * 1.35).max(1e-3);
    let x_label = tick_label(&x_range);
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, height)).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let mut ctx = ChartBuilder::on(&root)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(name_px.max(Y_LABEL_AREA))
            .build_cartesian_2d(x_range, 0.0..n as f64)
            .map_err(&err)?;
        ctx.configure_mesh()
            .x_desc("time (ms)")
            .label_style(("sans-serif", LABEL_FONT))
            .axis_desc_style(("sans-serif", DESC_FONT))
            .x_label_formatter(&x_label)
            .disable_y_mesh()
            .disable_y_axis()
            .light_line_style(GRID)
            .max_light_lines(1)
            .draw()
            .map_err(&err)?;
        let row_of = |k: usize| (n - 1 - k) as f64;
        let bars = stages.iter().enumerate().map(|(k, (_, ms))| {
            Rectangle::new(
                [(0.0, row_of(k) + 0.18), (*ms, row_of(k) + 0.82)],
                BLUE.filled(),
            )
        });
        ctx.draw_series(bars).map_err(&err)?;
        let font = || TextStyle::from(("sans-serif", LABEL_FONT).into_font());
        for (k, (name, ms)) in stages.iter().enumerate() {
            let (x0, y) = ctx.backend_coord(&(0.0, row_of(k) + 0.5));
            let (x1, _) = ctx.backend_coord(&(*ms, row_of(k) + 0.5));
            let left = font().pos(Pos::new(HPos::Right, VPos::Center));
            root.draw(&Text::new(name.clone(), (x0 - 8, y), left))
                .map_err(&err)?;
            let value = format!("{} ms ({:.1} %)", format_number(*ms), 100.0 * ms / total);
            let right = font().pos(Pos::new(HPos::Left, VPos::Center));
            root.draw(&Text::new(value, (x1 + 6, y), right))
                .map_err(&err)?;
        }
        root.present().map_err(&err)?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_survive_empty_constant_and_nan_data() {
        assert_eq!(zero_based_range(std::iter::empty(), 1.0), 0.0..1.0);
        assert_eq!(
            zero_based_range([0.0, 0.0, f64::NAN].into_iter(), 1e-6),
            0.0..1e-6
        );
        let r = zero_based_range([-1.0, 1.0].into_iter(), 1.0);
        assert!((r.start + 1.16).abs() < 1e-12 && (r.end - 1.16).abs() < 1e-12);
        let r = zero_based_range([5.0, 10.0].into_iter(), 1.0);
        assert!(r.start == 0.0 && (r.end - 10.8).abs() < 1e-12);
    }

    #[test]
    fn lines_break_at_nan_and_are_thinned() {
        let pts = [(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (3.0, 4.0)];
        assert_eq!(
            finite_runs(&pts),
            vec![vec![(0.0, 1.0)], vec![(2.0, 3.0), (3.0, 4.0)]]
        );
        let long: Vec<(f64, f64)> = (0..10_001).map(|i| (i as f64, (i % 7) as f64)).collect();
        let thin = thin_stride(&long, 2000);
        assert!(thin.len() <= 2001, "{}", thin.len());
        assert_eq!(thin.last(), long.last());
        let spiky: Vec<(f64, f64)> = (0..10_000)
            .map(|i| (i as f64, if i == 4321 { 100.0 } else { 0.0 }))
            .collect();
        let thin = thin_min_max(&spiky, 2000);
        assert!(thin.len() <= 2000);
        assert!(thin.contains(&(4321.0, 100.0)));
        let lines = series_lines(&long, thin_min_max);
        assert!(lines.iter().map(Vec::len).sum::<usize>() <= MAX_SERIES_POINTS);
    }

    fn status(t_ns: i64, source: PoseSource, lost: bool) -> FrameStatus {
        FrameStatus {
            t_ns,
            tracks: 10,
            correspondences: 8,
            inliers: 6,
            lost,
            source,
            keyframe: false,
        }
    }

    #[test]
    fn time_axis_spans_one_interval_past_the_last_stamp() {
        let axis = TimeAxis::new([300, 100, 200, 200].into_iter(), 100);
        assert!(axis.range_s.start == 0.0 && (axis.range_s.end - 3e-7).abs() < 1e-18);
        assert_eq!(axis.seconds(1_000_000_100), 1.0);
        assert_eq!(
            TimeAxis::new([5_000_000_000].into_iter(), 0).range_s,
            5.0..6.0
        );
        assert_eq!(TimeAxis::new(std::iter::empty(), 0).range_s, 0.0..1.0);
    }

    #[test]
    fn runs_merge_equal_neighbours() {
        let st: Vec<FrameStatus> = (0..6)
            .map(|i| {
                let src = if (2..4).contains(&i) {
                    PoseSource::Inertial
                } else {
                    PoseSource::Vision
                };
                status(i * 100_000_000, src, (2..4).contains(&i))
            })
            .collect();
        let runs = runs_of(&st, 0, |s| s.source);
        assert_eq!(runs.len(), 3);
        assert!((runs[1].0 - 0.2).abs() < 1e-12 && (runs[1].1 - 0.4).abs() < 1e-12);
        assert!((runs[2].1 - 0.6).abs() < 1e-12);
        let caption = pose_source_caption(&st);
        assert!(caption.contains("2 lost frames of 6"), "{caption}");
        assert!(caption.contains("vision 4, inertial 2"), "{caption}");
    }

    #[test]
    fn charts_draw_single_frames_and_empty_series() {
        let one = [status(0, PoseSource::Vision, false)];
        let time = TimeAxis::new(one.iter().map(|s| s.t_ns), 0);
        assert!(tracking_svg(&one, &time).unwrap().starts_with("<svg"));
        assert!(pose_source_svg(&one, &time).unwrap().contains("source"));
        let svg = timings_svg(&[("a<b".into(), 1.0)]).unwrap();
        assert!(svg.contains("a&lt;b") && svg.contains("100.0 %"));
    }
}
