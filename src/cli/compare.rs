//! `reefmap compare INPUT --out DIR [--methods LIST] [--no-stereo] [--quiet] [--json]`: the
//! monocular path with each enhancement method and the stereo / trinocular path on one
//! recording, side by side ([`crate::compare`]). On a terminal a progress bar on stderr counts
//! the finished runs and names those in flight (not with `--quiet` or `--json`); then the
//! table is printed (`--json`: `compare.json`; `--quiet`: nothing).

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Duration;

use crate::compare::{CompareConfig, Observer, Row};
use crate::enhance::Method;

/// Compare monocular runs (one per enhancement method) with the stereo run on one recording.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An EuRoC/ASL folder (holding `mav0/`, or `mav0/` itself).
    pub input: PathBuf,
    /// Output folder: each run in `DIR/mono-METHOD/` and `DIR/stereo/`, then `compare.json`,
    /// `compare.md`, `trajectories.svg` and `report.html`.
    #[arg(long)]
    pub out: PathBuf,
    /// The monocular runs' methods (comma-separated; default: all but haze-lines and
    /// haze-lines-uw, seconds a frame).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub methods: Vec<Method>,
    /// Leave out the stereo / trinocular run.
    #[arg(long)]
    pub no_stereo: bool,
    /// The monocular runs' camera (default cam0).
    #[arg(long)]
    pub camera: Option<usize>,
    /// Calibration to use instead of the recording's `sensor.yaml` files.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Ground truth (TUM) to score against, when the recording carries none.
    #[arg(long)]
    pub gt: Option<PathBuf>,
    /// Runs at once (default 2: both cores of the reference machine).
    #[arg(long, default_value_t = 2)]
    pub parallel: usize,
    /// No progress bar, and print nothing on success.
    #[arg(long)]
    pub quiet: bool,
    /// Print `compare.json` on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// A progress bar on stderr: one step per finished run, the runs in flight as its message.
struct Progress {
    bar: indicatif::ProgressBar,
    in_flight: Mutex<Vec<String>>,
}

impl Progress {
    fn new(bar: indicatif::ProgressBar) -> Self {
        Self {
            bar,
            in_flight: Mutex::new(Vec::new()),
        }
    }

    /// Change the runs in flight with `change` and show them.
    fn update(&self, change: impl FnOnce(&mut Vec<String>)) {
        if let Ok(mut runs) = self.in_flight.lock() {
            change(&mut runs);
            self.bar.set_message(runs.join(", "));
        }
    }
}

impl Observer for Progress {
    fn planned(&self, runs: &[&str]) {
        self.bar.set_length(runs.len() as u64);
    }

    fn run_started(&self, dir: &str) {
        self.update(|runs| runs.push(dir.to_string()));
    }

    fn run_finished(&self, row: &Row) {
        self.bar.inc(1);
        self.update(|runs| runs.retain(|r| *r != row.dir));
    }
}

/// The bar's look: elapsed time, the bar, finished / planned runs, the runs in flight.
const BAR_TEMPLATE: &str = "{elapsed_precise} [{bar:30}] {pos}/{len} runs  {msg}";

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        let methods = if self.methods.is_empty() {
            Method::per_frame()
        } else {
            self.methods.clone()
        };
        let show = super::progress::visible(self.quiet, self.json);
        let bar = if show {
            let bar = indicatif::ProgressBar::new(0);
            if let Ok(style) = indicatif::ProgressStyle::with_template(BAR_TEMPLATE) {
                bar.set_style(style.progress_chars("=> "));
            }
            bar.enable_steady_tick(Duration::from_millis(200));
            bar
        } else {
            indicatif::ProgressBar::hidden()
        };
        let progress = Progress::new(bar);
        let comparison = crate::compare::run(
            &CompareConfig {
                input: self.input.clone(),
                out: self.out.clone(),
                methods,
                stereo: !self.no_stereo,
                calib: self.calib.clone(),
                gt: self.gt.clone(),
                camera: self.camera,
                parallel: self.parallel,
            },
            &progress,
        );
        progress.bar.finish_and_clear();
        let comparison = comparison?;
        if self.json {
            println!("{}", serde_json::to_string(&comparison)?);
        } else if !self.quiet {
            print!("{}", crate::compare::markdown(&comparison));
        }
        Ok(())
    }
}
