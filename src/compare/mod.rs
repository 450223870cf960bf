//! `reefmap compare`: one recording through the monocular path with each enhancement method and
//! through the stereo / trinocular path, side by side (the GAN paper's Tables 2-4): each run's
//! outputs in `DIR/mono-METHOD/` and `DIR/stereo/`, `compare.json`, `compare.md` and
//! `trajectories.svg` (every trajectory over the ground truth, top and side views, each after
//! its row's alignment: Sim(3) for the monocular runs, whose scale is unknown, SE(3) for the
//! metric stereo run).
//!
//! Runs are independent jobs ([`crate::job::run`]), two at a time (both cores); a run that fails
//! is a row that says why, not a failed comparison. Their `fps` is measured while another run
//! shares the machine, so it reads lower than the run alone.

mod plot;

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde::Serialize;

use crate::enhance::Method;
use crate::eval::Alignment;
use crate::io::tum::{StampedPose, read_tum};
use crate::job::{JobConfig, Silent, Summary};
use crate::rig::rigfile::Mode;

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
fn run_all(runs: &[Planned], parallel: usize) -> Vec<Row> {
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
                    let row = match crate::job::run(&r.config, &Silent) {
                        Ok(s) => Row::from_summary(&r.dir, r.method, &s),
                        Err(e) => Row::failed(&r.dir, r.mode_label, r.method, &e),
                    };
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

/// Run the comparison and write `compare.json`, `compare.md` and `trajectories.svg`.
///
/// # Errors
/// An unreadable recording, an output folder that cannot be written, or no run planned (bad
/// input). Failed runs are rows.
pub fn run(config: &CompareConfig) -> anyhow::Result<Comparison> {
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
    let rows = run_all(&runs, config.parallel);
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
    if let Some(truth) = truth(config, recording) {
        let tracks = aligned_tracks(&config.out, &comparison.runs, &truth);
        let svg = plot::trajectories_svg(&truth, &tracks)?;
        crate::io::atomic::write_bytes_atomic(
            &config.out.join("trajectories.svg"),
            svg.as_bytes(),
        )?;
    }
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

/// Each scored run's positions carried into the truth's frame by its alignment.
fn aligned_tracks(
    out: &Path,
    rows: &[Row],
    truth: &[StampedPose],
) -> Vec<(String, Vec<nalgebra::Vector3<f64>>)> {
    rows.iter()
        .filter_map(|r| {
            let align = r.align?;
            let poses = read_tum(&out.join(&r.dir).join("trajectory.tum")).ok()?;
            let a = crate::eval::ate(truth, &poses, align)?;
            let label = format!("{} {}", r.mode, r.method.name());
            let positions = poses
                .iter()
                .map(|p| {
                    a.truth_from_estimate
                        .apply(&p.world_from_frame.translation.vector)
                })
                .collect();
            Some((label, positions))
        })
        .collect()
}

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
        let align = r.align.map_or("-".to_string(), |a| {
            serde_json::to_value(a)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default()
        });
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
