//! Command line: a clap derive [`Command`] enum with one file per subcommand.
//!
//! Exit codes (PRODUCT.md): 0 on success, 2 on bad input (one line on stderr naming the file and
//! the problem), 1 on internal failure. A subcommand marks an error as bad input by wrapping it
//! with [`bad_input`] (the contract lives in [`crate::error`]); everything else is an internal failure.

pub mod calibrate;
pub mod compare;
pub mod demo;
pub mod enhance;
pub mod eval;
pub mod inspect;
pub mod inspect_bag;
pub mod measure;
pub mod mesh;
pub mod process;
pub mod progress;
pub mod simulate;
pub mod stereo;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// reefmap: camera trajectory and 3D reef model from an underwater camera rig.
#[derive(Debug, Parser)]
#[command(name = "reefmap", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Write a synthetic reef dive with exact ground truth (EuRoC/ASL folder or ROS 2 bag).
    #[command(allow_negative_numbers = true)]
    Simulate(simulate::Args),
    /// Simulate the default trinocular dive, process it, compare with its ground truth.
    Demo(demo::Args),
    /// The main job: a recording (EuRoC/ASL folder or ROS 2 bag) into a camera trajectory.
    Process(process::Args),
    /// Monocular runs (one per enhancement method) beside the stereo run on one recording.
    Compare(compare::Args),
    /// One disparity map of the first image of a pair (PFM or 16-bit PNG).
    Stereo(stereo::Args),
    /// Calibrate a camera, a stereo pair or an L-shaped triple from chessboard views.
    Calibrate(calibrate::Args),
    /// Tell what a recording holds: streams, counts, rates, image sizes and encodings, gaps.
    Inspect(inspect::Args),
    /// ATE and RPE of a trajectory against ground truth (TUM, EuRoC csv or KITTI), as evo.
    Eval(eval::Args),
    /// Enhance an image, a folder or a recording's images; score them (UCIQE, UIQM, and PSNR
    /// and SSIM against references).
    Enhance(enhance::Args),
    /// A mesh or point cloud from a saved octree (`map.octree`) at a chosen level.
    Mesh(mesh::Args),
    /// The distance between two picked points of a cloud, each refined to a marker's centre.
    Measure(measure::Args),
}

use crate::error::one_line;
pub use crate::error::{BadInput, bad_argument, bad_input};

/// Parse the arguments and run the command.
///
/// # Errors
/// Whatever the subcommand returns; [`BadInput`] in the chain means exit code 2.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match &cli.command {
        Command::Simulate(args) => args.run(),
        Command::Inspect(args) => args.run(),
        Command::Stereo(args) => args.run(),
        Command::Calibrate(args) => args.run(),
        Command::Process(args) => args.run(),
        Command::Compare(args) => args.run(),
        Command::Demo(args) => args.run(),
        Command::Eval(args) => args.run(),
        Command::Enhance(args) => args.run(),
        Command::Mesh(args) => args.run(),
        Command::Measure(args) => args.run(),
    }
}

/// Parse `std::env::args`, run, and map the outcome to the exit code of PRODUCT.md.
pub fn main_exit_code() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) if err.use_stderr() => {
            // One line: clap's first line, without the usage block that follows it.
            let text = err.render().to_string();
            let first = text.lines().next().unwrap_or("error: invalid arguments");
            eprintln!("{first} (see --help)");
            return ExitCode::from(2);
        }
        Err(err) => {
            let _ = err.print();
            return ExitCode::SUCCESS;
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            if let Some(bad) = err.chain().find_map(|e| e.downcast_ref::<BadInput>()) {
                eprintln!("error: {bad}");
                ExitCode::from(2)
            } else {
                eprintln!("error: {}", one_line(&format!("{err:#}")));
                ExitCode::from(1)
            }
        }
    }
}
