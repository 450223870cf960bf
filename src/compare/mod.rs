//! `reefmap compare`: one recording through the monocular path with each enhancement method and
//! through the stereo / trinocular path, side by side (the GAN paper's Tables 2-4): each run's
//! outputs in `DIR/mono-METHOD/` and `DIR/stereo/`, `compare.json`, `compare.md`,
//! `trajectories.svg` (every trajectory over the ground truth, top and side views, each after
//! its row's alignment: Sim(3) for the monocular runs, whose scale is unknown, SE(3) for the
//! metric stereo run) and `report.html` (the table, the charts and links to each run's own
//! page, `page.rs`).
//!
//! Runs are independent jobs ([`crate::job::run`]), two at a time (both cores); a run that fails
//! is a row that says why, not a failed comparison. Their `fps` is measured while another run
//! shares the machine, so it reads lower than the run alone. The caller follows the runs
//! through an [`Observer`] (the command line's progress bar); the comparison prints nothing.

mod page;
mod plot;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::Vector3;
use serde::Serialize;

use crate::enhance::Method;
use crate::eval::Alignment;
use crate::io::tum::{StampedPose, read_tum};
use crate::job::{JobConfig, Silent, Summary};
use crate::rig::rigfile::Mode;

pub use page::REPORT_FILE;

/// What a running comparison tells its caller; every method has a default that does nothing.
/// The methods are called from the runs' threads, in the order the runs start and finish.
pub trait Observer: Sync {
    /// The comparison will make these runs (their folders under the output folder), in the
    /// table's order.
    fn planned(&self, _runs: &[&str]) {}
    /// The run in the folder `dir` started.
    fn run_started(&self, _dir: &str) {}
    /// A run finished, failed runs too: its row.
    fn run_finished(&self, _row: &Row) {}
}

/// No one is watching.
impl Observer for Silent {}

/// What to compare.
#[derive(Debug, Clone, PartialEq)]
pub struct CompareConfig {
    pub input: PathBuf,
    pub out: PathBuf,
    /// The enhancement methods of the monocular runs.
    pub methods: Vec<Method>,
    /// Add the stereo / trinocular run (when the recording has two cameras or more).
    pub stereo: bool,
    pub calib: Option<PathBuf>,
    pub gt: Option<PathBuf>,
    /// The monocular runs' camera (`None`: cam0).
    pub camera: Option<usize>,
    /// Runs at once.
    pub parallel: usize,
}

/// One run's row of `compare.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// `mono`, `stereo` or `trinocular`.
    pub mode: String,
    pub method: Method,
    /// The run's folder under the comparison's.
    pub dir: String,
    pub align: Option<Alignment>,
    pub ate_rmse_m: Option<f64>,
    pub ate_percent_of_path: Option<f64>,
    pub scale: Option<f64>,
    pub initialization_frame: Option<usize>,
    pub tracking_lost_frames: Option<usize>,
    pub keyframes: Option<usize>,
    pub map_points: Option<usize>,
    pub mean_matches: Option<f64>,
    pub fps: Option<f64>,
    /// Why the run failed, or why a monocular run never initialised.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
}

impl Row {
    fn from_summary(dir: &str, method: Method, s: &Summary) -> Self {
        Self {
            mode: mode_name(s.mode).into(),
            method,
            dir: dir.into(),
            align: s.ate.map(|a| a.align),
            ate_rmse_m: s.ate.map(|a| a.ate_rmse_m),
            ate_percent_of_path: s.ate.map(|a| a.ate_percent_of_path),
            scale: s.ate.map(|a| a.scale),
            initialization_frame: s.initialization_frame,
            tracking_lost_frames: Some(s.tracking_lost_frames),
            keyframes: Some(s.keyframes),
            map_points: Some(s.map_points),
            mean_matches: Some(s.mean_matches),
            fps: Some(s.fps),
            note: s
                .not_initialised
                .clone()
                .map(|w| format!("not initialised: {w}")),
        }
    }

    fn failed(dir: &str, mode: &str, method: Method, error: &anyhow::Error) -> Self {
        Self {
            mode: mode.into(),
            method,
            dir: dir.into(),
            align: None,
            ate_rmse_m: None,
            ate_percent_of_path: None,
            scale: None,
            initialization_frame: None,
            tracking_lost_frames: None,
            keyframes: None,
            map_points: None,
            mean_matches: None,
            fps: None,
            note: Some(format!(
                "failed: {}",
                crate::error::one_line(&format!("{error:#}"))
            )),
        }
    }
}

/// `compare.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    pub input: PathBuf,
    pub runs: Vec<Row>,
}

/// An alignment as `compare.json` names it.
fn align_name(align: Alignment) -> &'static str {
    match align {
        Alignment::Se3 => "se3",
        Alignment::Sim3 => "sim3",
        Alignment::None => "none",
    }
}

fn mode_name(mode: Mode) -> &'static str {
    match mode {
        Mode::Mono => "mono",
        Mode::Stereo => "stereo",
        Mode::Trinocular => "trinocular",
    }
}

/// One planned run.
struct Planned {
    dir: String,
    mode_label: &'static str,
    method: Method,
    config: JobConfig,
}

fn plan(config: &CompareConfig, cameras: usize) -> Vec<Planned> {
    let base = |dir: &str| JobConfig {
        calib: config.calib.clone(),
        gt: config.gt.clone(),
        ..JobConfig::new(config.input.clone(), config.out.join(dir))
    };
    let mut runs: Vec<Planned> = config
        .methods
        .iter()
        .map(|&m| {
            let dir = format!("mono-{}", m.name());
            Planned {
                config: JobConfig {
                    mode: Some(Mode::Mono),
                    enhance: m,
                    camera: config.camera,
                    ..base(&dir)
                },
                dir,
                mode_label: "mono",
                method: m,
            }
        })
        .collect();
    // A one-camera recording has no stereo run (its default mode would be mono again).
    if config.stereo && cameras >= 2 {
        runs.push(Planned {
            config: base("stereo"),
            dir: "stereo".into(),
            mode_label: "stereo",
            method: Method::None,
        });
    }
    runs
}

/// Run every planned job, `parallel` at a time, in the plan's order of rows.
fn run_all(runs: &[Planned], parallel: usize, observer: &dyn Observer) -> Vec<Row> {
    let next = AtomicUsize::new(0);
    let rows: Mutex<Vec<Option<Row>>> = Mutex::new(vec![None; runs.len()]);
    std::thread::scope(|scope| {
        for _ in 0..parallel.clamp(1, runs.len().max(1)) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    let Some(r) = runs.get(i) else {
                        break;
                    };
                    observer.run_started(&r.dir);
                    let row = match crate::job::run(&r.config, &Silent) {
                        Ok(s) => Row::from_summary(&r.dir, r.method, &s),
                        Err(e) => Row::failed(&r.dir, r.mode_label, r.method, &e),
                    };
                    observer.run_finished(&row);
                    if let Ok(mut rows) = rows.lock() {
                        rows[i] = Some(row);
                    }
                }
            });
        }
    });
    rows.into_inner()
        .unwrap_or_default()
        .into_iter()
        .flatten()
        .collect()
}

/// Run the comparison and write `compare.json`, `compare.md`, `trajectories.svg` (with a
/// ground truth) and `report.html`, telling `observer` as the runs start and finish.
///
/// # Errors
/// An unreadable recording, an output folder that cannot be written, or no run planned (bad
/// input); a drawing failure of the page (internal). Failed runs are rows.
pub fn run(config: &CompareConfig, observer: &dyn Observer) -> anyhow::Result<Comparison> {
    let (recording, _) = crate::io::read_recording(
        &config.input,
        &crate::io::bag::BagTopics::default(),
        crate::rig::Medium::Air,
    )
    .map_err(|e| crate::error::bad_input(&e.path, &e.kind))?;
    let runs = plan(config, recording.cameras.len());
    if runs.is_empty() {
        return Err(crate::error::bad_argument(
            "nothing to compare: give --methods or keep the stereo run",
        ));
    }
    std::fs::create_dir_all(&config.out).map_err(|e| crate::error::bad_input(&config.out, e))?;
    let dirs: Vec<&str> = runs.iter().map(|r| r.dir.as_str()).collect();
    observer.planned(&dirs);
    let rows = run_all(&runs, config.parallel, observer);
    let comparison = Comparison {
        input: config.input.clone(),
        runs: rows,
    };
    let json = serde_json::to_string_pretty(&comparison)?;
    crate::io::atomic::write_bytes_atomic(&config.out.join("compare.json"), json.as_bytes())?;
    crate::io::atomic::write_bytes_atomic(
        &config.out.join("compare.md"),
        markdown(&comparison).as_bytes(),
    )?;
    let truth = truth(config, recording);
    let tracks = truth.as_deref().map_or_else(Vec::new, |t| {
        aligned_tracks(&config.out, &comparison.runs, t)
    });
    let svg = match &truth {
        Some(truth) => {
            let svg = plot::trajectories_svg(truth, &tracks)?;
            crate::io::atomic::write_bytes_atomic(
                &config.out.join("trajectories.svg"),
                svg.as_bytes(),
            )?;
            Some(svg)
        }
        None => None,
    };
    let page = page::PageInput::gather(
        &config.out,
        &comparison,
        truth.as_deref(),
        &tracks,
        svg.as_deref(),
    );
    page::write(&config.out.join(REPORT_FILE), &page)?;
    Ok(comparison)
}

/// The ground truth the runs were scored against (`--gt`, or the recording's own).
fn truth(
    config: &CompareConfig,
    recording: crate::io::euroc::EurocRecording,
) -> Option<Vec<StampedPose>> {
    if let Some(gt) = &config.gt {
        return read_tum(gt).ok();
    }
    crate::job::inputs::recorded_truth(&recording)
}

/// The name of a row on the charts: its mode and method, `mono clahe`.
fn label(row: &Row) -> String {
    format!("{} {}", row.mode, row.method.name())
}

/// A scored run in the truth's frame, after its row's alignment.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct AlignedTrack {
    /// The run's row in the table (its colour on every chart).
    pub row: usize,
    /// The row's name on the charts (`mono clahe`).
    pub label: String,
    /// Every pose's position, aligned, in the run's order.
    pub positions: Vec<Vector3<f64>>,
    /// Per pose associated with the truth, in the run's order: its stamp and the distance
    /// between its aligned position and the truth's, metres (the errors the ATE sums).
    pub errors: Vec<(i64, f64)>,
}

/// Each scored run's positions carried into the truth's frame by its alignment, and their
/// errors, with the ATE's association (nearest stamp within 10 ms) and alignment
/// ([`crate::eval::ate`]).
fn aligned_tracks(out: &Path, rows: &[Row], truth: &[StampedPose]) -> Vec<AlignedTrack> {
    rows.iter()
        .enumerate()
        .filter_map(|(row, r)| {
            let align = r.align?;
            let poses = read_tum(&out.join(&r.dir).join("trajectory.tum")).ok()?;
            let a = crate::eval::ate(truth, &poses, align)?;
            let aligned = |p: &StampedPose| {
                a.truth_from_estimate
                    .apply(&p.world_from_frame.translation.vector)
            };
            let mut pairs = crate::eval::associate(
                &crate::eval::ate::as_trajectory(truth),
                &crate::eval::ate::as_trajectory(&poses),
                MAX_DIFF_S,
            )
            .ok()?;
            pairs.sort_by_key(|p| p.est);
            let errors = pairs
                .iter()
                .map(|p| {
                    let e =
                        aligned(&poses[p.est]) - truth[p.gt].world_from_frame.translation.vector;
                    (poses[p.est].t_ns, e.norm())
                })
                .collect();
            Some(AlignedTrack {
                row,
                label: label(r),
                positions: poses.iter().map(aligned).collect(),
                errors,
            })
        })
        .collect()
}

/// The largest stamp difference of an associated pair, seconds ([`crate::eval::ate`]'s).
const MAX_DIFF_S: f64 = 0.01;

/// `compare.md`: the table, one row per run.
pub fn markdown(c: &Comparison) -> String {
    let f = |v: Option<f64>, digits: usize| v.map_or("-".into(), |v| format!("{v:.digits$}"));
    let u = |v: Option<usize>| v.map_or("-".into(), |v| v.to_string());
    let mut s = format!(
        "# reefmap compare: {}\n\nATE after the alignment of each row (`sim3`: rotation, translation and scale, for the monocular runs, whose scale is unknown; `se3`: rotation and translation, for the metric stereo run); `scale` is the Sim(3) scale found (metres per map unit). `fps` was measured with two runs sharing the machine.\n\n",
        c.input.display()
    );
    s.push_str("| mode | method | align | ATE (m) | ATE (% of path) | scale | init frame | lost frames | keyframes | map points | mean matches | fps | note |\n");
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in &c.runs {
        let align = r.align.map_or("-", align_name);
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
            r.mode,
            r.method.name(),
            align,
            f(r.ate_rmse_m, 4),
            f(r.ate_percent_of_path, 3),
            f(r.scale, 4),
            u(r.initialization_frame),
            u(r.tracking_lost_frames),
            u(r.keyframes),
            u(r.map_points),
            f(r.mean_matches, 1),
            f(r.fps, 1),
            r.note.as_deref().unwrap_or(""),
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_names_are_those_of_compare_json() {
        for a in [Alignment::Se3, Alignment::Sim3, Alignment::None] {
            assert_eq!(serde_json::to_value(a).unwrap(), align_name(a));
        }
    }

    /// What an observer saw, in order.
    #[derive(Default)]
    struct Seen(Mutex<Vec<String>>);

    impl Observer for Seen {
        fn run_started(&self, dir: &str) {
            self.0.lock().unwrap().push(format!("start {dir}"));
        }

        fn run_finished(&self, row: &Row) {
            self.0.lock().unwrap().push(format!("end {}", row.dir));
        }
    }

    #[test]
    fn the_observer_sees_every_run_start_and_finish_and_failures_are_rows() {
        let config = CompareConfig {
            input: "/nonexistent/dive".into(),
            out: "/nonexistent/cmp".into(),
            methods: vec![Method::None, Method::Clahe, Method::Median],
            stereo: true,
            calib: None,
            gt: None,
            camera: None,
            parallel: 2,
        };
        let runs = plan(&config, 3);
        let seen = Seen::default();
        let rows = run_all(&runs, 2, &seen);
        let dirs: Vec<&str> = rows.iter().map(|r| r.dir.as_str()).collect();
        assert_eq!(dirs, ["mono-none", "mono-clahe", "mono-median", "stereo"]);
        assert!(rows.iter().all(failed_row));
        let seen = seen.0.into_inner().unwrap();
        assert_eq!(seen.len(), 8);
        for dir in dirs {
            let start = seen.iter().position(|s| *s == format!("start {dir}"));
            let end = seen.iter().position(|s| *s == format!("end {dir}"));
            assert!(start.unwrap() < end.unwrap(), "{dir}: {seen:?}");
        }
    }

    fn failed_row(row: &Row) -> bool {
        row.note
            .as_deref()
            .is_some_and(|n| n.starts_with("failed: "))
    }
}
