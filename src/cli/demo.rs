//! `reefmap demo [--out DIR]`: simulate the default trinocular + IMU reef dive, process it,
//! compare with its ground truth, leave every output in DIR (default `demo-out/`), and print a
//! short table.

use std::path::PathBuf;

use super::{process, simulate};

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
            sediment: Vec::new(),
            markers: None,
            imu_bias_scale: 1.0,
            quiet: true,
            json: false,
        }
        .run()?;
        process::Args {
            input: dive,
            out: self.out.clone(),
            calib: None,
            mode: None,
            max_disp: None,
            enhance: crate::enhance::Method::None,
            no_imu: false,
            gt: None,
            // The table below replaces process's own lines.
            quiet: true,
            json: self.json,
        }
        .run()?;
        if !self.json {
            let text = std::fs::read_to_string(self.out.join("summary.json"))?;
            let s: serde_json::Value = serde_json::from_str(&text)?;
            let num = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
            println!(
                "reefmap demo: AQUASENSOR V1 trinocular dive, {:.0} s, seed {}",
                self.seconds, self.seed
            );
            println!("  {:<22} {:>10}", "frames", s["frames"]);
            println!("  {:<22} {:>10.1}", "fps", num("fps"));
            println!("  {:<22} {:>10}", "keyframes", s["keyframes"]);
            println!(
                "  {:<22} {:>10}",
                "tracking lost frames", s["tracking_lost_frames"]
            );
            println!("  {:<22} {:>10.3} m", "path length", num("path_length_m"));
            println!("  {:<22} {:>10.4} m", "ATE RMSE", num("ate_rmse_m"));
            println!(
                "  {:<22} {:>10.2} %",
                "ATE / path",
                num("ate_percent_of_path")
            );
            println!("outputs in {}", self.out.display());
        }
        Ok(())
    }
}
