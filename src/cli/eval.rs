//! `reefmap eval GT EST [--align se3|sim3|none] [--max-diff S] [--delta N] [--json]`: ATE and
//! RPE of an estimated trajectory against ground truth, as evo computes `evo_ape` / `evo_rpe`
//! (see [`crate::eval`]). Either file may be TUM, EuRoC csv or KITTI (detected from content).
//!
//! With `--json`, one object on stdout. Stable keys (PRODUCT.md): `matched` (associated pairs),
//! `align`, `scale` (Sim(3)'s estimated scale, 1 otherwise), `ate` and `rpe`, each `{rmse,
//! mean, median, std, min, max, sse}` in metres; `rpe.rot_deg` the same statistics of the RPE
//! rotation in degrees. Also: `rpe.pairs`, `gt` / `est` (`path`, `format`, `poses`),
//! `max_diff_s`, `delta_frames`, `eval_ms`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use super::{bad_argument, bad_input};
use crate::eval::{
    Alignment, ErrorStats, EvalParams, Evaluation, Trajectory, evaluate, read_trajectory,
};

/// ATE and RPE of a trajectory against ground truth.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Ground-truth trajectory (TUM, EuRoC csv or KITTI).
    pub gt: PathBuf,
    /// Estimated trajectory (TUM, EuRoC csv or KITTI).
    pub est: PathBuf,
    /// Alignment of the estimate onto the ground truth (Umeyama): rigid, with scale, or none.
    #[arg(long, value_enum, default_value_t = AlignArg::Se3)]
    pub align: AlignArg,
    /// Largest time difference of an associated pose pair, seconds.
    #[arg(long, default_value_t = 0.01, allow_negative_numbers = true)]
    pub max_diff: f64,
    /// RPE delta, frames.
    #[arg(long, default_value_t = 1)]
    pub delta: usize,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AlignArg {
    Se3,
    Sim3,
    None,
}

impl From<AlignArg> for Alignment {
    fn from(a: AlignArg) -> Self {
        match a {
            AlignArg::Se3 => Alignment::Se3,
            AlignArg::Sim3 => Alignment::Sim3,
            AlignArg::None => Alignment::None,
        }
    }
}

#[derive(Debug, Serialize)]
struct FileReport {
    path: String,
    format: &'static str,
    poses: usize,
}

#[derive(Debug, Serialize)]
struct RpeReport {
    #[serde(flatten)]
    translation: ErrorStats,
    rot_deg: ErrorStats,
    pairs: usize,
}

#[derive(Debug, Serialize)]
struct Report {
    matched: usize,
    align: &'static str,
    scale: f64,
    ate: ErrorStats,
    rpe: RpeReport,
    gt: FileReport,
    est: FileReport,
    max_diff_s: f64,
    delta_frames: usize,
    eval_ms: f64,
}

fn read(path: &Path) -> anyhow::Result<Trajectory> {
    read_trajectory(path).map_err(|e| bad_input(path, e))
}

fn file_report(path: &Path, t: &Trajectory) -> FileReport {
    FileReport {
        path: path.display().to_string(),
        format: t.format.name(),
        poses: t.poses.len(),
    }
}

impl Args {
    /// Validate the flags into [`EvalParams`].
    fn params(&self) -> anyhow::Result<EvalParams> {
        if !(self.max_diff.is_finite() && self.max_diff >= 0.0) {
            return Err(bad_argument(format!(
                "--max-diff {} must be a non-negative number of seconds",
                self.max_diff
            )));
        }
        if self.delta == 0 {
            return Err(bad_argument("--delta must be at least 1 frame"));
        }
        Ok(EvalParams {
            align: self.align.into(),
            max_diff_s: self.max_diff,
            delta_frames: self.delta,
        })
    }

    pub fn run(&self) -> anyhow::Result<()> {
        let params = self.params()?;
        let gt = read(&self.gt)?;
        let est = read(&self.est)?;
        let start = Instant::now();
        let eval: Evaluation = evaluate(&gt, &est, &params).map_err(|e| {
            bad_input(
                &self.est,
                format!("against ground truth {}: {e}", self.gt.display()),
            )
        })?;
        let eval_ms = start.elapsed().as_secs_f64() * 1e3;
        let report = Report {
            matched: eval.pairs.len(),
            align: eval.align.name(),
            scale: eval.alignment.scale,
            ate: eval.ate,
            rpe: RpeReport {
                translation: eval.rpe.translation,
                rot_deg: eval.rpe.rotation_deg,
                pairs: eval.rpe.pairs,
            },
            gt: file_report(&self.gt, &gt),
            est: file_report(&self.est, &est),
            max_diff_s: params.max_diff_s,
            delta_frames: params.delta_frames,
            eval_ms,
        };
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
            return Ok(());
        }
        println!(
            "{} of {} estimated poses matched to {} ground-truth poses ({} / {}), align {}, scale {:.6}",
            report.matched,
            report.est.poses,
            report.gt.poses,
            report.est.format,
            report.gt.format,
            report.align,
            report.scale
        );
        println!(
            "{:<14} {:>10} {:>10} {:>10} {:>10} {:>10} {:>10}",
            "", "rmse", "mean", "median", "std", "min", "max"
        );
        let row = |name: &str, s: &ErrorStats| {
            println!(
                "{name:<14} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>10.6} {:>10.6}",
                s.rmse, s.mean, s.median, s.std, s.min, s.max
            );
        };
        row("ATE (m)", &report.ate);
        row(
            &format!("RPE/{} (m)", params.delta_frames),
            &report.rpe.translation,
        );
        row(
            &format!("RPE/{} (deg)", params.delta_frames),
            &report.rpe.rot_deg,
        );
        Ok(())
    }
}
