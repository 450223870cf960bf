//! The model section: a top view of the map's points, each cell of a square grid coloured by
//! the highest point in it (Turbo over the cells' 1st to 99th percentile of height), empty
//! cells a neutral grey, with axes in the world's units and a colour bar of z.
//!
//! The grid has one cell per pixel of the plot (about [`LONG_SIDE_PX`] on the longer side,
//! the same scale on both axes), so the raster is drawn unscaled. Points are sparse at that
//! resolution where the map is thin: [`FILL_PASSES`] passes give an empty cell the mean of its
//! filled neighbours where at least [`FILL_MIN_NEIGHBOURS`] of the 8 are filled, which closes
//! pinholes without growing the map's outline. The raster is a PNG inside the plot's SVG (an
//! `<image>` over the plotting area), drawn with plotters' axes around it.

use std::ops::Range;

use image::{DynamicImage, RgbImage};
use nalgebra::Vector3;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use super::ReportError;
use super::html;
use super::plots::{Area, DESC_FONT, LABEL_FONT, draw_error, finite_bounds, tick_label};
use super::raster::{encode_png, quantile, turbo, turbo_stops, unit};
use super::summary::format_number;

const FIGURE: &str = "model";
/// The longer side of the grid, cells (= pixels).
pub(crate) const LONG_SIDE_PX: u32 = 800;
/// The shorter side's least size, cells, so that a narrow transect stays visible.
const SHORT_SIDE_MIN_PX: u32 = 240;
/// The smallest extent of an axis, metres (a map of one point).
const MIN_SPAN_M: f64 = 0.01;
const FILL_PASSES: usize = 2;
/// The largest cell-size factor for sparse maps, and the [`cover`] a factor must reach.
const MAX_COARSEN: u32 = 8;
const MIN_COVER: f64 = 0.6;
const FILL_MIN_NEIGHBOURS: usize = 4;
/// The colour of empty cells.
const EMPTY: [u8; 3] = [214, 214, 214];
const MARGIN: u32 = 12;
const X_LABEL_AREA: u32 = 45;
const Y_LABEL_AREA: u32 = 70;
/// Width of the colour bar's area, pixels.
const COLOUR_BAR_W: u32 = 120;

/// The grid's placement: the world extent of its cells.
#[derive(Debug, Clone, PartialEq)]
struct Grid {
    width: u32,
    height: u32,
    /// World x of the left edge and y of the top edge, metres.
    x0: f64,
    y1: f64,
    /// Cell size, metres.
    cell_m: f64,
}

impl Grid {
    /// The world ranges the grid covers.
    fn ranges(&self) -> (Range<f64>, Range<f64>) {
        let x1 = self.x0 + self.cell_m * f64::from(self.width);
        let y0 = self.y1 - self.cell_m * f64::from(self.height);
        (self.x0..x1, y0..self.y1)
    }

    /// The cell of world `(x, y)`, clamped to the grid: (column, row from the top).
    fn cell(&self, x: f64, y: f64) -> (u32, u32) {
        let clamp = |v: f64, n: u32| (v.floor().max(0.0) as u32).min(n - 1);
        (
            clamp((x - self.x0) / self.cell_m, self.width),
            clamp((self.y1 - y) / self.cell_m, self.height),
        )
    }

    /// The grid of cells `factor` times as large, from the same corner, covering this one.
    fn coarsened(&self, factor: u32) -> Grid {
        Grid {
            width: self.width.div_ceil(factor),
            height: self.height.div_ceil(factor),
            x0: self.x0,
            y1: self.y1,
            cell_m: self.cell_m * f64::from(factor),
        }
    }
}

/// The share of the cells next to a filled one (in its 3 x 3 neighbourhood, itself included)
/// that are filled: near 1 for a dense map, low where points lie cells apart.
fn cover(cells: &[f32], width: u32, height: u32) -> f64 {
    let (w, h) = (width as i64, height as i64);
    let filled = |r: i64, c: i64| {
        (0..h).contains(&r) && (0..w).contains(&c) && !cells[(r * w + c) as usize].is_nan()
    };
    let (mut occupied, mut near) = (0usize, 0usize);
    for r in 0..h {
        for c in 0..w {
            if filled(r, c) {
                occupied += 1;
                near += 1;
            } else if NEIGHBOURS.iter().any(|&(dr, dc)| filled(r + dr, c + dc)) {
                near += 1;
            }
        }
    }
    if near == 0 {
        1.0
    } else {
        occupied as f64 / near as f64
    }
}

/// The highest z per cell at the finest coarsening of `grid` (factor 1 to [`MAX_COARSEN`])
/// whose [`cover`] reaches [`MIN_COVER`], and that factor: a sparse map gets larger cells
/// rather than a speckle of isolated pixels.
fn coarse_cells(points: &[Vector3<f32>], grid: &Grid) -> (u32, Grid, Vec<f32>) {
    let mut best = None;
    for factor in 1..=MAX_COARSEN {
        let coarse = grid.coarsened(factor);
        let cells = highest_z(points, &coarse);
        let c = cover(&cells, coarse.width, coarse.height);
        if c >= MIN_COVER || factor == MAX_COARSEN {
            best = Some((factor, coarse, cells));
            break;
        }
    }
    best.unwrap_or_else(|| (1, grid.clone(), highest_z(points, grid)))
}

/// `cells` of `coarse` (a grid `factor` times coarser) sampled at each cell of `fine`.
fn upsample(cells: &[f32], coarse: &Grid, factor: u32, fine: &Grid) -> Vec<f32> {
    let mut out = Vec::with_capacity(fine.width as usize * fine.height as usize);
    for r in 0..fine.height {
        for c in 0..fine.width {
            out.push(cells[(r / factor) as usize * coarse.width as usize + (c / factor) as usize]);
        }
    }
    out
}

/// The grid's size in cells for a map `x_span` by `y_span` metres: [`LONG_SIDE_PX`] on the
/// longer side, the shorter in proportion (at least [`SHORT_SIDE_MIN_PX`]).
fn grid_size(x_span: f64, y_span: f64) -> (u32, u32) {
    let short = |ratio: f64| {
        ((f64::from(LONG_SIDE_PX) * ratio).round() as u32).clamp(SHORT_SIDE_MIN_PX, LONG_SIDE_PX)
    };
    if x_span >= y_span {
        (LONG_SIDE_PX, short(y_span / x_span))
    } else {
        (short(x_span / y_span), LONG_SIDE_PX)
    }
}

/// A grid of `size` cells over the bounds, one scale on both axes, centred, 2 % spare.
fn place_grid(x: (f64, f64), y: (f64, f64), size: (u32, u32)) -> Grid {
    let (x_span, y_span) = ((x.1 - x.0).max(MIN_SPAN_M), (y.1 - y.0).max(MIN_SPAN_M));
    let (w, h) = (size.0.max(1), size.1.max(1));
    let cell_m = (x_span / f64::from(w)).max(y_span / f64::from(h)) * 1.02;
    Grid {
        width: w,
        height: h,
        x0: 0.5 * (x.0 + x.1) - 0.5 * cell_m * f64::from(w),
        y1: 0.5 * (y.0 + y.1) + 0.5 * cell_m * f64::from(h),
        cell_m,
    }
}

/// The highest z of the points in each cell (row-major from the top; NaN where empty).
fn highest_z(points: &[Vector3<f32>], grid: &Grid) -> Vec<f32> {
    let mut cells = vec![f32::NAN; grid.width as usize * grid.height as usize];
    for p in points.iter().filter(|p| p.iter().all(|v| v.is_finite())) {
        let (c, r) = grid.cell(f64::from(p.x), f64::from(p.y));
        let cell = &mut cells[r as usize * grid.width as usize + c as usize];
        if cell.is_nan() || p.z > *cell {
            *cell = p.z;
        }
    }
    cells
}

/// One hole-filling pass (see the module docs).
fn fill_holes(cells: &[f32], width: u32, height: u32) -> Vec<f32> {
    let (w, h) = (width as i64, height as i64);
    let mut out = cells.to_vec();
    for r in 0..h {
        for c in 0..w {
            if !cells[(r * w + c) as usize].is_nan() {
                continue;
            }
            let (mut n, mut sum) = (0usize, 0.0f32);
            for (dr, dc) in NEIGHBOURS {
                let (rr, cc) = (r + dr, c + dc);
                if (0..h).contains(&rr) && (0..w).contains(&cc) {
                    let v = cells[(rr * w + cc) as usize];
                    if !v.is_nan() {
                        n += 1;
                        sum += v;
                    }
                }
            }
            if n >= FILL_MIN_NEIGHBOURS {
                out[(r * w + c) as usize] = sum / n as f32;
            }
        }
    }
    out
}

const NEIGHBOURS: [(i64, i64); 8] = [
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, -1),
    (0, 1),
    (1, -1),
    (1, 0),
    (1, 1),
];

/// The height raster, coloured over `colour_range`, empty cells [`EMPTY`].
fn colour_cells(cells: &[f32], width: u32, height: u32, colour_range: (f64, f64)) -> RgbImage {
    RgbImage::from_fn(width, height, |c, r| {
        let v = cells[r as usize * width as usize + c as usize];
        let rgb = if v.is_nan() {
            EMPTY
        } else {
            turbo(unit(f64::from(v), colour_range.0, colour_range.1))
        };
        image::Rgb(rgb)
    })
}

/// The 1st and 99th percentile of the filled cells, at least 1 mm apart.
fn colour_range(cells: &[f32]) -> (f64, f64) {
    let mut filled: Vec<f32> = cells.iter().copied().filter(|v| !v.is_nan()).collect();
    filled.sort_by(f32::total_cmp);
    let (lo, hi) = (quantile(&filled, 0.01), quantile(&filled, 0.99));
    if hi - lo < 1e-3 {
        let mid = 0.5 * (lo + hi);
        (mid - 5e-4, mid + 5e-4)
    } else {
        (lo, hi)
    }
}

/// The section's HTML for `points` (a note when none is finite); `caption_note` is appended
/// to the caption (e.g. that a monocular map's unit is not the metre).
///
/// # Errors
/// A drawing or encoding failure.
pub(crate) fn figure(points: &[Vector3<f32>], caption_note: &str) -> Result<String, ReportError> {
    let coord = |axis: usize| {
        finite_bounds(
            points
                .iter()
                .filter(|p| p.iter().all(|v| v.is_finite()))
                .map(move |p| f64::from(p[axis])),
        )
    };
    let (x, y, z) = (coord(0), coord(1), coord(2));
    if x.0 > x.1 {
        return Ok(html::note("The map has no points: no model to show."));
    }
    let size = grid_size((x.1 - x.0).max(MIN_SPAN_M), (y.1 - y.0).max(MIN_SPAN_M));
    let (svg, grid, cell_m) = draw(points, x, y, size)?;
    let (xr, yr) = grid.ranges();
    let caption = format!(
        "Top view of the map's {} points, each {} m cell coloured by its highest point \
         (grey: empty); x {}..{} m, y {}..{} m; z from {} to {} m, colours over the cells' \
         1st to 99th percentile.{caption_note}",
        points.len(),
        format_number(cell_m),
        format_number(xr.start),
        format_number(xr.end),
        format_number(yr.start),
        format_number(yr.end),
        format_number(z.0),
        format_number(z.1),
    );
    Ok(html::figure(&svg, &html::escape(&caption)))
}

/// The SVG (axes, the raster over the plotting area, the colour bar), the grid of its pixels
/// and the size of the cells it coloured (a multiple of the pixel for a sparse map), metres.
fn draw(
    points: &[Vector3<f32>],
    x: (f64, f64),
    y: (f64, f64),
    size: (u32, u32),
) -> Result<(String, Grid, f64), ReportError> {
    let err = draw_error(FIGURE);
    let total = (
        size.0 + Y_LABEL_AREA + 2 * MARGIN + COLOUR_BAR_W,
        size.1 + X_LABEL_AREA + 2 * MARGIN,
    );
    let mut svg = String::new();
    let (grid, cell_m, pixel_rect, png) = {
        let root = SVGBackend::with_string(&mut svg, total).into_drawing_area();
        root.fill(&WHITE).map_err(&err)?;
        let (main, bar) = root.split_horizontally(total.0 - COLOUR_BAR_W);
        let probe = chart_builder(&main)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .map_err(&err)?;
        let grid = place_grid(x, y, probe.plotting_area().dim_in_pixel());
        let (xr, yr) = grid.ranges();
        let labels = (tick_label(&xr), tick_label(&yr));
        let mut ctx = chart_builder(&main)
            .build_cartesian_2d(xr, yr)
            .map_err(&err)?;
        draw_axes(&mut ctx, &labels.0, &labels.1)?;
        let (factor, coarse, mut cells) = coarse_cells(points, &grid);
        for _ in 0..FILL_PASSES {
            cells = fill_holes(&cells, coarse.width, coarse.height);
        }
        let range = colour_range(&cells);
        draw_colour_bar(&bar, range)?;
        let cells = upsample(&cells, &coarse, factor, &grid);
        let image = colour_cells(&cells, grid.width, grid.height, range);
        let png = encode_png(&DynamicImage::ImageRgb8(image), "model")?;
        let pixel_rect = ctx.plotting_area().get_pixel_range();
        root.present().map_err(&err)?;
        (grid, coarse.cell_m, pixel_rect, png)
    };
    let image_tag = format!(
        "<image x=\"{}\" y=\"{}\" width=\"{}\" height=\"{}\" preserveAspectRatio=\"none\" \
         style=\"image-rendering:pixelated\" href=\"{}\"/>\n",
        pixel_rect.0.start,
        pixel_rect.1.start,
        grid.width,
        grid.height,
        html::png_data_uri(&png)
    );
    let end = svg.rfind("</svg>").ok_or(ReportError::Draw {
        figure: FIGURE,
        message: "the SVG has no closing tag".into(),
    })?;
    svg.insert_str(end, &image_tag);
    Ok((svg, grid, cell_m))
}

/// The map chart's coordinates: world x and y, metres.
type MapCoord = Cartesian2d<RangedCoordf64, RangedCoordf64>;

/// The builder of the map's chart (the same for the probe and the real chart).
fn chart_builder<'a, 'b>(area: &'a Area<'b>) -> ChartBuilder<'a, 'b, SVGBackend<'b>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(MARGIN)
        .x_label_area_size(X_LABEL_AREA)
        .y_label_area_size(Y_LABEL_AREA);
    builder
}

/// The axes and labels of the map's chart.
fn draw_axes(
    ctx: &mut ChartContext<'_, SVGBackend<'_>, MapCoord>,
    x_label: &dyn Fn(&f64) -> String,
    y_label: &dyn Fn(&f64) -> String,
) -> Result<(), ReportError> {
    ctx.configure_mesh()
        .x_desc("x (m)")
        .y_desc("y (m)")
        .label_style(("sans-serif", LABEL_FONT))
        .axis_desc_style(("sans-serif", DESC_FONT))
        .x_label_formatter(x_label)
        .y_label_formatter(y_label)
        .disable_mesh()
        .draw()
        .map_err(draw_error(FIGURE))
}

/// The colour bar of z: Turbo from `range.0` (bottom) to `range.1` (top), labelled in metres.
fn draw_colour_bar(area: &Area<'_>, range: (f64, f64)) -> Result<(), ReportError> {
    let err = draw_error(FIGURE);
    let mut ctx = ChartBuilder::on(area)
        .margin(MARGIN)
        .margin_left(16)
        .x_label_area_size(X_LABEL_AREA)
        .right_y_label_area_size(70)
        .build_cartesian_2d(0.0..1.0, range.0..range.1)
        .map_err(&err)?;
    let steps = turbo_stops(128);
    let step_m = (range.1 - range.0) / steps.len() as f64;
    let cells = steps.iter().enumerate().map(|(i, rgb)| {
        let lo = range.0 + step_m * i as f64;
        Rectangle::new(
            [(0.0, lo), (1.0, lo + step_m)],
            RGBColor(rgb[0], rgb[1], rgb[2]).filled(),
        )
    });
    ctx.draw_series(cells).map_err(&err)?;
    // The unit below the bar (a rotated axis description would read top to bottom).
    let unit_style = TextStyle::from(("sans-serif", DESC_FONT).into_font())
        .pos(Pos::new(HPos::Center, VPos::Top));
    let unit_label = EmptyElement::at((0.5, range.0)) + Text::new("z (m)", (0, 14), unit_style);
    ctx.draw_series(std::iter::once(unit_label)).map_err(&err)?;
    ctx.configure_mesh()
        .label_style(("sans-serif", LABEL_FONT))
        .axis_desc_style(("sans-serif", DESC_FONT))
        .y_label_formatter(&tick_label(&(range.0..range.1)))
        .set_tick_mark_size(LabelAreaPosition::Right, 8)
        .disable_mesh()
        .disable_x_axis()
        .draw()
        .map_err(&err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_keeps_the_scale_and_covers_the_points() {
        assert_eq!(grid_size(5.0, 2.0), (800, 320));
        assert_eq!(grid_size(1.0, 4.0), (240, 800));
        assert_eq!(grid_size(10.0, 0.1), (800, 240));
        let g = place_grid((0.0, 5.0), (-1.0, 1.0), (800, 320));
        let (xr, yr) = g.ranges();
        assert!(xr.start < 0.0 && xr.end > 5.0 && yr.start < -1.0 && yr.end > 1.0);
        assert_eq!(g.cell(xr.start, yr.end), (0, 0));
        assert_eq!(g.cell(xr.end + 1.0, yr.start - 1.0), (799, 319));
    }

    #[test]
    fn cells_take_the_highest_point() {
        let g = place_grid((0.0, 1.0), (0.0, 1.0), (2, 2));
        let points = [
            Vector3::new(0.1, 0.9, 1.0),
            Vector3::new(0.2, 0.8, 3.0),
            Vector3::new(0.9, 0.1, -2.0),
            Vector3::new(f32::NAN, 0.1, 9.0),
        ];
        let cells = highest_z(&points, &g);
        assert_eq!(cells[0], 3.0);
        assert_eq!(cells[3], -2.0);
        assert!(cells[1].is_nan() && cells[2].is_nan());
    }

    #[test]
    fn holes_fill_inside_but_the_outline_stays() {
        // A 5x5 block with a pinhole in the middle, inside a 7x7 empty grid.
        let mut cells = vec![f32::NAN; 49];
        for r in 1..6 {
            for c in 1..6 {
                cells[r * 7 + c] = 2.0;
            }
        }
        cells[3 * 7 + 3] = f32::NAN;
        let filled = fill_holes(&cells, 7, 7);
        assert_eq!(filled[3 * 7 + 3], 2.0);
        assert!(filled[0].is_nan(), "corner outside stays empty");
        assert!(
            filled[3 * 7].is_nan(),
            "edge beside the block: 3 neighbours, stays empty"
        );
    }

    #[test]
    fn sparse_maps_get_larger_cells() {
        // Points 4 cells apart on the finest grid: isolated pixels there, a full picture at 4x.
        let g = place_grid((0.0, 1.0), (0.0, 0.5), (400, 200));
        let step = 4.0 * g.cell_m;
        let points: Vec<Vector3<f32>> = (0..100)
            .flat_map(|i| (0..50).map(move |j| (i, j)))
            .map(|(i, j)| {
                Vector3::new(
                    (step * (i as f64 + 0.5)) as f32,
                    (0.5 - step * (j as f64 + 0.5)) as f32,
                    0.0,
                )
            })
            .filter(|p| p.x < 1.0 && p.y > 0.0)
            .collect();
        let fine = highest_z(&points, &g);
        assert!(cover(&fine, g.width, g.height) < 0.2);
        let (factor, coarse, cells) = coarse_cells(&points, &g);
        assert!((3..=4).contains(&factor), "factor {factor}");
        assert!(cover(&cells, coarse.width, coarse.height) >= MIN_COVER);
        let up = upsample(&cells, &coarse, factor, &g);
        assert_eq!(up.len(), fine.len());
        let filled = up.iter().filter(|v| !v.is_nan()).count() as f64 / up.len() as f64;
        assert!(filled > 0.6, "{filled}");
        // A dense map keeps the finest grid.
        let dense: Vec<Vector3<f32>> = (0..400 * 200)
            .map(|k| {
                Vector3::new(
                    (g.x0 + g.cell_m * ((k % 400) as f64 + 0.5)) as f32,
                    (g.y1 - g.cell_m * ((k / 400) as f64 + 0.5)) as f32,
                    1.0,
                )
            })
            .collect();
        assert_eq!(coarse_cells(&dense, &g).0, 1);
    }

    #[test]
    fn flat_and_single_point_maps_draw() {
        let one = [Vector3::new(1.0f32, 2.0, 3.0)];
        let html = figure(&one, "").unwrap();
        assert!(html.contains("data:image/png;base64,"));
        assert!(
            figure(&[Vector3::new(f32::NAN, 0.0, 0.0)], "")
                .unwrap()
                .contains("no points")
        );
    }
}
