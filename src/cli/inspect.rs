//! `reefmap inspect INPUT [--json]` (placeholder, filled in by the EuRoC work).

use std::path::PathBuf;

/// Tell what a recording holds.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An EuRoC/ASL folder (the folder holding `mav0/`, or `mav0/` itself).
    pub input: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        anyhow::bail!("inspect is not built yet")
    }
}
