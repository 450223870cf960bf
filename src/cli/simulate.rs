//! `reefmap simulate` (placeholder).

/// Write a synthetic reef dive.
#[derive(Debug, clap::Args)]
pub struct Args {}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        anyhow::bail!("simulate is not built yet")
    }
}
