//! `reefmap demo [--out DIR]`: simulate the default trinocular + IMU reef dive, process it,
//! compare with its ground truth, leave every output in DIR (default `demo-out/`), and print a
//! short table.

use std::path::PathBuf;

use super::progress::{JobProgress, visible};
use super::simulate;

/// Simulate the default dive, process it and score it against its ground truth.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output folder: the dive in `DIR/dive/`, the results in `DIR/`.
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// Dive length (shorter for a quick look).
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Seed of the dive.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
    /// Print `summary.json` on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        let show = visible(self.quiet, self.json);
        let dive = self.out.join("dive");
        simulate::Args {
            rig: "aquasensor-v1".into(),
            out: dive.clone(),
            seconds: self.seconds,
            fps: None,
            seed: self.seed,
            water: crate::sim::WaterKind::Clear,
            blackout: Vec::new(),
            jolt: Vec::new(),
            spin_start: 0.0,
            speed: crate::sim::motion::MotionParams::default().speed_m_s,
            sediment: Vec::new(),
            markers: None,
            imu_bias_scale: 1.0,
            format: crate::sim::DiveFormat::Euroc,
            board_views: None,
            quiet: self.quiet,
            json: self.json,
        }
        .render(show)?;
        // The table below replaces process's own lines.
        let progress = JobProgress::new(show);
        let summary = crate::job::run(
            &crate::job::JobConfig::new(dive, self.out.clone()),
            &progress,
        );
        progress.finish();
        let summary = summary?;
        if self.json {
            println!("{}", serde_json::to_string(&summary)?);
        } else {
            let ate =
                |f: fn(&crate::eval::AteSummary) -> f64| summary.ate.as_ref().map_or(f64::NAN, f);
            println!(
                "reefmap demo: AQUASENSOR V1 trinocular dive, {:.0} s, seed {}",
                self.seconds, self.seed
            );
            println!("  {:<22} {:>10}", "frames", summary.frames);
            println!("  {:<22} {:>10.1}", "fps", summary.fps);
            println!("  {:<22} {:>10}", "keyframes", summary.keyframes);
            println!(
                "  {:<22} {:>10}",
                "tracking lost frames", summary.tracking_lost_frames
            );
            println!(
                "  {:<22} {:>10.3} m",
                "path length",
                ate(|a| a.path_length_m)
            );
            println!("  {:<22} {:>10.4} m", "ATE RMSE", ate(|a| a.ate_rmse_m));
            println!(
                "  {:<22} {:>10.2} %",
                "ATE / path",
                ate(|a| a.ate_percent_of_path)
            );
            println!("outputs in {}", self.out.display());
            println!(
                "report: {}",
                self.out.join(crate::job::REPORT_FILE).display()
            );
        }
        Ok(())
    }
}
