//! `reefmap compare INPUT --out DIR [--methods LIST] [--no-stereo] [--json]`: the monocular path
//! with each enhancement method and the stereo / trinocular path on one recording, side by side
//! ([`crate::compare`]).

use std::path::PathBuf;

use crate::compare::CompareConfig;
use crate::enhance::Method;

/// Compare monocular runs (one per enhancement method) with the stereo run on one recording.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An EuRoC/ASL folder (holding `mav0/`, or `mav0/` itself).
    pub input: PathBuf,
    /// Output folder: each run in `DIR/mono-METHOD/` and `DIR/stereo/`, then `compare.json`,
    /// `compare.md` and `trajectories.svg`.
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
    /// Print `compare.json` on stdout instead of the table.
    #[arg(long)]
    pub json: bool,
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        let methods = if self.methods.is_empty() {
            Method::per_frame()
        } else {
            self.methods.clone()
        };
        let comparison = crate::compare::run(&CompareConfig {
            input: self.input.clone(),
            out: self.out.clone(),
            methods,
            stereo: !self.no_stereo,
            calib: self.calib.clone(),
            gt: self.gt.clone(),
            camera: self.camera,
            parallel: self.parallel,
        })?;
        if self.json {
            println!("{}", serde_json::to_string(&comparison)?);
        } else {
            print!("{}", crate::compare::markdown(&comparison));
        }
        Ok(())
    }
}
