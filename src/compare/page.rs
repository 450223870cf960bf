//! `report.html` of a comparison: one self-contained page in the style of a run's page
//! ([`crate::report`], whose skeleton, helpers and chart style it reuses), in five sections,
//! each an `<section id=...>` with an `<h2>`:
//!
//! | id | what |
//! |---|---|
//! | `table` | every row of `compare.json`, each naming its folder, linked to the run's own `report.html` where the folder has one |
//! | `ate` | the ATE as % of the path per scored run, horizontal bars; the runs without an ATE in a note |
//! | `trajectories` | `trajectories.svg` inline (every run over the truth, top and side views) |
//! | `error` | the position error over time of every scored run, after its row's alignment |
//! | `tracking` | the inliers per frame of every run (its `frames.csv`), and one band per run of where each frame's pose came from and where tracking was lost |
//!
//! The errors are those the ATE sums ([`super::AlignedTrack`]). Times are seconds from the
//! truth's first stamp (without a truth, from the earliest frame of any run). Row `k` of the
//! table has colour `k` on every chart, shown as a swatch in the table.
//!
//! The page loads nothing: the style is the run page's inline style, the charts inline SVG
//! from plotters. A missing truth, a failed run or an unreadable `frames.csv` is a note on
//! the page, never an error.

use std::ops::Range;
use std::path::Path;

use crate::error::bad_input;
use crate::io::atomic::write_bytes_atomic;
use crate::io::tum::StampedPose;
use crate::odometry::{FrameStatus, PoseSource};
use crate::report::ReportError;
use crate::report::parts::{Section, css_rgb, escape, figure, format_number, note, page};

use super::plot::{self, Band, Bar, Series};
use super::{AlignedTrack, Comparison, Row, align_name, label};

/// The page's name in the comparison's folder (a run's page has the same name in its folder).
pub const REPORT_FILE: &str = "report.html";

/// A run's per-frame status file in its folder ([`crate::job`] writes it).
const FRAMES_FILE: &str = "frames.csv";

/// What the page shows: the comparison and what its folder holds.
#[derive(Debug, Clone)]
pub(crate) struct PageInput<'a> {
    pub comparison: &'a Comparison,
    /// The ground truth the runs were scored against, when there is one.
    pub truth: Option<&'a [StampedPose]>,
    /// The scored runs, aligned onto the truth.
    pub tracks: &'a [AlignedTrack],
    /// `trajectories.svg`'s document, when it was drawn.
    pub trajectories_svg: Option<&'a str>,
    /// Per row: whether the run's folder holds its own `report.html`.
    pub has_report: Vec<bool>,
    /// Per row: the run's frame statuses, or why there are none.
    pub frames: Vec<Result<Vec<FrameStatus>, String>>,
}

impl<'a> PageInput<'a> {
    /// The page's input, with each run's `report.html` and `frames.csv` looked up under `out`.
    pub(crate) fn gather(
        out: &Path,
        comparison: &'a Comparison,
        truth: Option<&'a [StampedPose]>,
        tracks: &'a [AlignedTrack],
        trajectories_svg: Option<&'a str>,
    ) -> Self {
        let runs = &comparison.runs;
        let has_report = runs
            .iter()
            .map(|r| out.join(&r.dir).join(REPORT_FILE).is_file())
            .collect();
        let frames = runs
            .iter()
            .map(|r| {
                if failed(r) {
                    return Err("the run failed".to_string());
                }
                let path = out.join(&r.dir).join(FRAMES_FILE);
                let text = std::fs::read_to_string(&path)
                    .map_err(|e| format!("cannot read {}/{FRAMES_FILE}: {e}", r.dir))?;
                parse_frames(&text).map_err(|e| format!("{}/{FRAMES_FILE}: {e}", r.dir))
            })
            .collect();
        Self {
            comparison,
            truth,
            tracks,
            trajectories_svg,
            has_report,
            frames,
        }
    }
}

/// Whether the row is a run that failed.
fn failed(row: &Row) -> bool {
    row.note.as_deref().is_some_and(|n| n.starts_with("failed"))
}

/// Write the page of `input` to `path`, atomically.
///
/// # Errors
/// A drawing failure ([`ReportError`]), or `path` cannot be written (bad input naming it).
pub(crate) fn write(path: &Path, input: &PageInput<'_>) -> anyhow::Result<()> {
    let html = render(input)?;
    write_bytes_atomic(path, html.as_bytes()).map_err(|e| bad_input(path, e))
}

/// The page of `input`.
///
/// # Errors
/// A drawing failure. Missing inputs are notes on the page.
pub(crate) fn render(input: &PageInput<'_>) -> Result<String, ReportError> {
    let time = TimeAxis::of(input);
    let sections = [
        table_section(input),
        ate_section(input)?,
        trajectories_section(input),
        error_section(input, &time)?,
        tracking_section(input, &time)?,
    ];
    let title = format!("reefmap compare: {}", input.comparison.input.display());
    Ok(page(&title, &sections))
}

/// The time axis the error and tracking charts share, so that they line up one above the
/// other.
#[derive(Debug, Clone, PartialEq)]
struct TimeAxis {
    /// The origin: the truth's first stamp, else the earliest frame of any run (0 without
    /// either).
    t0_ns: i64,
    /// Seconds from the origin, over the truth, the errors and the frames.
    range_s: Range<f64>,
}

impl TimeAxis {
    fn of(input: &PageInput<'_>) -> Self {
        let truth = || input.truth.into_iter().flatten().map(|p| p.t_ns);
        let frames = || {
            input
                .frames
                .iter()
                .filter_map(|f| f.as_ref().ok())
                .flatten()
                .map(|s| s.t_ns)
        };
        let errors = input
            .tracks
            .iter()
            .flat_map(|t| t.errors.iter().map(|e| e.0));
        let t0_ns = truth().min().or_else(|| frames().min()).unwrap_or(0);
        let stamps = truth().chain(frames()).chain(errors);
        Self {
            t0_ns,
            range_s: plot::time_span(stamps.map(|t| seconds(t, t0_ns))),
        }
    }

    fn seconds(&self, t_ns: i64) -> f64 {
        seconds(t_ns, self.t0_ns)
    }
}

/// Seconds of `t_ns` after `t0_ns`.
fn seconds(t_ns: i64, t0_ns: i64) -> f64 {
    t_ns.saturating_sub(t0_ns) as f64 * 1e-9
}

/// `value` for a table cell: [`format_number`], `-` where there is none.
fn cell(value: Option<f64>) -> String {
    value.map_or_else(|| "-".to_string(), format_number)
}

/// The comparison table: every row, its colour, its folder (linked to its own page).
fn table_section(input: &PageInput<'_>) -> Section {
    const COLUMNS: [(&str, bool); 14] = [
        ("run", false),
        ("mode", false),
        ("method", false),
        ("align", false),
        ("ATE (m)", true),
        ("ATE (% of path)", true),
        ("scale", true),
        ("init frame", true),
        ("lost frames", true),
        ("keyframes", true),
        ("map points", true),
        ("mean matches", true),
        ("fps", true),
        ("note", false),
    ];
    let mut html = String::from("<table class=\"figures compare\">\n<thead><tr>");
    for (name, numeric) in COLUMNS {
        let align = if numeric { "right" } else { "left" };
        html.push_str(&format!(
            "<th style=\"text-align:{align};padding:2px 10px\">{}</th>",
            escape(name)
        ));
    }
    html.push_str("</tr></thead>\n<tbody>\n");
    let count = |v: Option<usize>| v.map_or_else(|| "-".to_string(), |v| v.to_string());
    for (k, r) in input.comparison.runs.iter().enumerate() {
        let c = plot::colour(k);
        let dir = escape(&r.dir);
        let name = if input.has_report.get(k).copied().unwrap_or(false) {
            format!("<a href=\"{dir}/{REPORT_FILE}\">{dir}</a>")
        } else {
            dir.clone()
        };
        let values = [
            cell(r.ate_rmse_m),
            cell(r.ate_percent_of_path),
            cell(r.scale),
            count(r.initialization_frame),
            count(r.tracking_lost_frames),
            count(r.keyframes),
            count(r.map_points),
            cell(r.mean_matches),
            r.fps.map_or_else(|| "-".to_string(), |v| format!("{v:.1}")),
        ];
        html.push_str(&format!(
            "<tr class=\"run\" data-dir=\"{dir}\"><td><span class=\"swatch\" \
             style=\"background:{};margin-left:0\"></span>{name}</td><td>{}</td><td>{}</td>\
             <td>{}</td>",
            css_rgb([c.0, c.1, c.2]),
            escape(&r.mode),
            escape(r.method.name()),
            r.align.map_or("-", align_name),
        ));
        for v in values {
            html.push_str(&format!("<td class=\"value\">{}</td>", escape(&v)));
        }
        html.push_str(&format!(
            "<td style=\"max-width:420px\">{}</td></tr>\n",
            escape(r.note.as_deref().unwrap_or(""))
        ));
    }
    html.push_str("</tbody>\n</table>");
    let caption = "One row per run, in its folder (linked to the run's own page where it has \
                   one). ATE after the alignment of each row (sim3: rotation, translation and \
                   scale, for the monocular runs, whose scale is unknown; se3: rotation and \
                   translation, for the metric stereo run); scale is the Sim(3) scale found \
                   (metres per map unit); mean matches are the mean inliers of the motion \
                   solve; fps was measured with two runs sharing the machine.";
    Section::new("table", "Comparison", figure(&html, &escape(caption)))
}

/// Why a row has no ATE, for a note.
fn why_no_ate(row: &Row, has_truth: bool) -> String {
    match (&row.note, has_truth) {
        (Some(n), _) => n.clone(),
        (None, false) => "no ground truth".into(),
        (None, true) => "not scored against the truth".into(),
    }
}

/// The ATE as % of the path per scored run.
fn ate_section(input: &PageInput<'_>) -> Result<Section, ReportError> {
    let runs = &input.comparison.runs;
    let bars: Vec<Bar> = runs
        .iter()
        .enumerate()
        .filter_map(|(k, r)| {
            Some(Bar {
                label: label(r),
                colour: plot::colour(k),
                ate_percent_of_path: r.ate_percent_of_path?,
                ate_rmse_m: r.ate_rmse_m.unwrap_or(f64::NAN),
            })
        })
        .collect();
    let missing: Vec<String> = runs
        .iter()
        .filter(|r| r.ate_percent_of_path.is_none())
        .map(|r| format!("{} ({})", label(r), why_no_ate(r, input.truth.is_some())))
        .collect();
    let mut body = String::new();
    if bars.is_empty() {
        body.push_str(&note("No run has an ATE."));
    } else {
        let svg = plot::ate_bars_svg(&bars)?;
        let caption = "ATE RMSE of each run as a percentage of the truth's path length, after \
                       its row's alignment (Sim(3) for the monocular runs, SE(3) for the stereo \
                       run); the ATE in metres beside each bar.";
        body.push_str(&figure(&svg, &escape(caption)));
    }
    if !missing.is_empty() {
        body.push('\n');
        body.push_str(&note(&format!("No ATE: {}.", missing.join("; "))));
    }
    Ok(Section::new("ate", "ATE", body))
}

/// `trajectories.svg` inline.
fn trajectories_section(input: &PageInput<'_>) -> Section {
    let body = match input.trajectories_svg {
        None => note("No ground truth: no trajectories to draw over it (give --gt)."),
        Some(svg) => {
            let mut body = figure(
                svg,
                &escape(
                    "Every scored run's positions over the ground truth (grey), in the \
                     truth's frame after the run's alignment, seen from above (x, y) and from \
                     the side (x, z); the same figure as trajectories.svg.",
                ),
            );
            if input.tracks.is_empty() {
                body.push('\n');
                body.push_str(&note("No run could be aligned onto the truth."));
            }
            body
        }
    };
    Section::new("trajectories", "Trajectories", body)
}

/// The position error over time of every scored run.
fn error_section(input: &PageInput<'_>, time: &TimeAxis) -> Result<Section, ReportError> {
    if input.truth.is_none() {
        let body = note("No ground truth: no position error.");
        return Ok(Section::new("error", "Position error", body));
    }
    let scored: Vec<&AlignedTrack> = input
        .tracks
        .iter()
        .filter(|t| !t.errors.is_empty())
        .collect();
    if scored.is_empty() {
        let body = note("No run could be aligned onto the truth: no position error.");
        return Ok(Section::new("error", "Position error", body));
    }
    let series: Vec<Series> = scored
        .iter()
        .map(|t| Series {
            label: t.label.clone(),
            colour: plot::colour(t.row),
            points: t
                .errors
                .iter()
                .map(|&(t_ns, e)| (time.seconds(t_ns), e))
                .collect(),
        })
        .collect();
    let svg = plot::time_lines_svg(
        "position error",
        time.range_s.clone(),
        "position error (m)",
        1e-6,
        &series,
    )?;
    let rmse: Vec<String> = scored
        .iter()
        .map(|t| {
            let n = t.errors.len().max(1) as f64;
            let rmse = (t.errors.iter().map(|e| e.1 * e.1).sum::<f64>() / n).sqrt();
            format!("{} {} m", t.label, format_number(rmse))
        })
        .collect();
    let caption = format!(
        "Position error of each scored run over time, after its row's alignment: the distance \
         between each aligned pose and the truth's pose nearest in time (within 10 ms), the \
         errors its ATE sums; time from the truth's first stamp. RMSE: {}.",
        rmse.join(", ")
    );
    Ok(Section::new(
        "error",
        "Position error",
        figure(&svg, &escape(&caption)),
    ))
}

/// The inliers per frame and the pose-source bands of every run with readable frames.
fn tracking_section(input: &PageInput<'_>, time: &TimeAxis) -> Result<Section, ReportError> {
    let runs = &input.comparison.runs;
    let with_frames: Vec<(usize, &Row, &[FrameStatus])> = runs
        .iter()
        .zip(&input.frames)
        .enumerate()
        .filter_map(|(k, (r, f))| Some((k, r, f.as_ref().ok()?.as_slice())))
        .collect();
    let missing: Vec<String> = runs
        .iter()
        .zip(&input.frames)
        .filter_map(|(r, f)| f.as_ref().err().map(|e| format!("{} ({e})", label(r))))
        .collect();
    let mut body = String::new();
    if with_frames.is_empty() {
        body.push_str(&note("No run's frame statuses could be read."));
    } else {
        let series: Vec<Series> = with_frames
            .iter()
            .map(|&(k, r, st)| Series {
                label: label(r),
                colour: plot::colour(k),
                points: st
                    .iter()
                    .map(|s| (time.seconds(s.t_ns), s.inliers as f64))
                    .collect(),
            })
            .collect();
        let svg = plot::time_lines_svg(
            "inliers",
            time.range_s.clone(),
            "inliers per frame",
            1.0,
            &series,
        )?;
        let origin = if input.truth.is_some() {
            "the truth's first stamp"
        } else {
            "the earliest frame"
        };
        let caption = format!(
            "Inliers of the motion estimate per frame of each run (its frames.csv), time from \
             {origin}."
        );
        body.push_str(&figure(&svg, &escape(&caption)));
        let bands: Vec<Band> = with_frames
            .iter()
            .map(|&(_, r, st)| Band {
                label: label(r),
                statuses: st,
            })
            .collect();
        let svg = plot::bands_svg(&bands, time.t0_ns, time.range_s.clone())?;
        let lost: Vec<String> = with_frames
            .iter()
            .map(|(_, r, st)| format!("{} {} of {}", label(r), plot::lost_frames(st), st.len()))
            .collect();
        let caption = format!(
            "Where each frame's pose came from, per run, and where tracking was lost after \
             the initialisation (red); lost frames: {}.",
            lost.join(", ")
        );
        body.push('\n');
        body.push_str(&figure(&svg, &escape(&caption)));
    }
    if !missing.is_empty() {
        body.push('\n');
        body.push_str(&note(&format!(
            "No frame statuses: {}.",
            missing.join("; ")
        )));
    }
    Ok(Section::new("tracking", "Tracking", body))
}

/// `frames.csv`'s rows (`t_ns,tracks,correspondences,inliers,lost,source,keyframe`, the
/// columns found by their header's names).
///
/// # Errors
/// A missing column, a short line or a field that does not parse, as text naming the line.
fn parse_frames(text: &str) -> Result<Vec<FrameStatus>, String> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .ok_or("the file is empty")?
        .split(',')
        .map(str::trim)
        .collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| format!("no column {name}"))
    };
    let [t, tracks, correspondences, inliers, lost, source, keyframe] = [
        "t_ns",
        "tracks",
        "correspondences",
        "inliers",
        "lost",
        "source",
        "keyframe",
    ]
    .map(column);
    let (t, tracks, correspondences, inliers) = (t?, tracks?, correspondences?, inliers?);
    let (lost, source, keyframe) = (lost?, source?, keyframe?);
    lines
        .enumerate()
        .filter(|(_, line)| !line.trim().is_empty())
        .map(|(i, line)| {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            let line_no = i + 2;
            let field = |c: usize| {
                fields
                    .get(c)
                    .copied()
                    .ok_or_else(|| format!("line {line_no}: too few fields"))
            };
            let number = |c: usize| {
                field(c)?
                    .parse::<usize>()
                    .map_err(|e| format!("line {line_no}: {}: {e}", header[c]))
            };
            let flag = |c: usize| match field(c)? {
                "0" => Ok(false),
                "1" => Ok(true),
                other => Err(format!(
                    "line {line_no}: {}: {other:?} is not 0 or 1",
                    header[c]
                )),
            };
            Ok(FrameStatus {
                t_ns: field(t)?
                    .parse::<i64>()
                    .map_err(|e| format!("line {line_no}: t_ns: {e}"))?,
                tracks: number(tracks)?,
                correspondences: number(correspondences)?,
                inliers: number(inliers)?,
                lost: flag(lost)?,
                source: pose_source(field(source)?)
                    .ok_or_else(|| format!("line {line_no}: unknown source"))?,
                keyframe: flag(keyframe)?,
            })
        })
        .collect()
}

/// The pose source named as `frames.csv` names it ([`PoseSource::as_str`]).
fn pose_source(name: &str) -> Option<PoseSource> {
    [
        PoseSource::Vision,
        PoseSource::Inertial,
        PoseSource::ConstantVelocity,
        PoseSource::Uninitialised,
    ]
    .into_iter()
    .find(|s| s.as_str() == name)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::enhance::Method;
    use crate::eval::Alignment;
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

    const SECTION_IDS: [&str; 5] = ["table", "ate", "trajectories", "error", "tracking"];

    fn row(dir: &str, mode: &str, method: Method, ate: Option<f64>, note: Option<&str>) -> Row {
        Row {
            mode: mode.into(),
            method,
            dir: dir.into(),
            align: ate.map(|_| Alignment::Sim3),
            ate_rmse_m: ate.map(|a| a * 0.1),
            ate_percent_of_path: ate,
            scale: ate.map(|_| 1.5),
            initialization_frame: ate.map(|_| 3),
            tracking_lost_frames: ate.map(|_| 0),
            keyframes: ate.map(|_| 4),
            map_points: ate.map(|_| 500),
            mean_matches: ate.map(|_| 120.0),
            fps: ate.map(|_| 30.0),
            note: note.map(str::to_string),
        }
    }

    fn comparison() -> Comparison {
        Comparison {
            input: "/dives/<one>".into(),
            runs: vec![
                row(
                    "mono-none",
                    "mono",
                    Method::None,
                    None,
                    Some("failed: --camera 7: the rig has 3 cameras"),
                ),
                row("mono-clahe", "mono", Method::Clahe, Some(0.8), None),
                row("stereo", "trinocular", Method::None, None, None),
            ],
        }
    }

    fn statuses(n: usize) -> Vec<FrameStatus> {
        (0..n)
            .map(|i| FrameStatus {
                t_ns: 1_000_000_000 + i as i64 * 66_666_667,
                tracks: 200,
                correspondences: 180,
                inliers: 150 + i % 7,
                lost: (5..8).contains(&i),
                source: if i < 2 {
                    PoseSource::Uninitialised
                } else if (5..8).contains(&i) {
                    PoseSource::ConstantVelocity
                } else {
                    PoseSource::Vision
                },
                keyframe: i % 5 == 0,
            })
            .collect()
    }

    fn assert_self_contained(html: &str) {
        for id in SECTION_IDS {
            assert!(html.contains(&format!("<section id=\"{id}\">")), "{id}");
        }
        let http = html.matches("http").count();
        let svg_ns = html.matches("xmlns=\"http://www.w3.org/2000/svg\"").count();
        assert_eq!(http, svg_ns, "only the SVG namespace may name http");
        assert!(!html.contains("<script") && !html.contains("<link") && !html.contains("src="));
    }

    #[test]
    fn a_failed_row_and_no_truth_are_notes_not_errors() {
        let c = comparison();
        let input = PageInput::gather(Path::new("/nonexistent/cmp"), &c, None, &[], None);
        assert_eq!(input.has_report, [false, false, false]);
        assert_eq!(input.frames[0], Err("the run failed".to_string()));
        let html = render(&input).unwrap();
        assert_self_contained(&html);
        assert!(html.contains("<title>reefmap compare: /dives/&lt;one&gt;</title>"));
        assert_eq!(html.matches("<tr class=\"run\"").count(), 3);
        assert!(html.contains("failed: --camera 7: the rig has 3 cameras"));
        assert!(!html.contains("href=\"mono-clahe/report.html\""));
        assert!(html.contains("No ground truth: no trajectories"));
        assert!(html.contains("No ground truth: no position error."));
        assert!(html.contains("No run&#39;s frame statuses could be read."));
        // The one scored row is a bar; the others are named with their reason.
        assert!(html.contains("mono clahe") && html.contains("0.8 % (0.08 m)"));
        assert!(html.contains("mono none (failed: --camera 7"));
        assert!(html.contains("trinocular none (no ground truth)"));
    }

    #[test]
    fn truth_tracks_and_frames_draw_every_chart() {
        let c = comparison();
        let truth: Vec<StampedPose> = (0..40)
            .map(|i| StampedPose {
                t_ns: 1_000_000_000 + i * 33_333_333,
                world_from_frame: Isometry3::from_parts(
                    Translation3::new(0.1 * i as f64, 0.0, 0.0),
                    UnitQuaternion::identity(),
                ),
            })
            .collect();
        let track = AlignedTrack {
            row: 1,
            label: "mono clahe".into(),
            positions: truth
                .iter()
                .map(|p| p.world_from_frame.translation.vector + Vector3::new(0.0, 0.01, 0.0))
                .collect(),
            errors: truth.iter().map(|p| (p.t_ns, 0.01)).collect(),
        };
        let tracks = [track];
        let svg = plot::trajectories_svg(&truth, &tracks).unwrap();
        let input = PageInput {
            comparison: &c,
            truth: Some(&truth),
            tracks: &tracks,
            trajectories_svg: Some(&svg),
            has_report: vec![false, true, true],
            frames: vec![
                Err("the run failed".into()),
                Ok(statuses(20)),
                Err("cannot read stereo/frames.csv: gone".into()),
            ],
        };
        let html = render(&input).unwrap();
        assert_self_contained(&html);
        assert!(html.contains("<a href=\"mono-clahe/report.html\">mono-clahe</a>"));
        assert!(html.contains("<a href=\"stereo/report.html\">stereo</a>"));
        assert!(html.contains("RMSE: mono clahe 0.01 m."));
        assert!(html.contains("position error (m)") && html.contains("inliers per frame"));
        assert!(html.contains("lost frames: mono clahe 3 of 20."));
        assert!(html.contains("trinocular none (cannot read stereo/frames.csv: gone)"));
        // Lost frames are red whatever their source: the legend has no constant velocity.
        assert!(html.contains("\nuninitialised\n") && html.contains("\nlost\n"));
        assert!(!html.contains("constant_velocity"));
        // The truth's first stamp is the origin; the axis spans the truth and the frames.
        let time = TimeAxis::of(&input);
        assert_eq!(time.t0_ns, 1_000_000_000);
        let last_truth_s = 39.0 * 33_333_333e-9;
        assert!(time.range_s.start == 0.0 && (time.range_s.end - last_truth_s).abs() < 1e-9);
    }

    #[test]
    fn frames_csv_parses_by_column_name_and_names_bad_lines() {
        let text = "t_ns,tracks,correspondences,inliers,lost,source,keyframe\n\
                    100,10,9,8,0,vision,1\n\
                    200,5,4,0,1,inertial,0\n\n";
        let st = parse_frames(text).unwrap();
        assert_eq!(st.len(), 2);
        assert_eq!(st[1].source, PoseSource::Inertial);
        assert!(st[0].keyframe && st[1].lost && st[0].inliers == 8);
        assert_eq!(parse_frames(""), Err("the file is empty".to_string()));
        let missing = parse_frames("t_ns,tracks\n1,2\n").unwrap_err();
        assert!(missing.contains("no column correspondences"), "{missing}");
        let bad = "t_ns,tracks,correspondences,inliers,lost,source,keyframe\n1,2,3,4,0,warp,0\n";
        assert_eq!(parse_frames(bad), Err("line 2: unknown source".to_string()));
        let short = "t_ns,tracks,correspondences,inliers,lost,source,keyframe\n1,2\n";
        assert!(parse_frames(short).unwrap_err().starts_with("line 2:"));
        for s in statuses(10) {
            assert_eq!(pose_source(s.source.as_str()), Some(s.source));
        }
    }
}
