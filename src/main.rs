//! The `reefmap` binary: a thin shell over [`reefmap::cli::run`].

use std::process::ExitCode;

fn main() -> ExitCode {
    reefmap::cli::main_exit_code()
}
