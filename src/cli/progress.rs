//! Progress bars on stderr (indicatif) for the long commands: shown on a terminal only, never
//! with `--quiet` or `--json` or when stderr is piped, so that scripts see nothing but their
//! output. Each bar says its stage and its rate.

use std::io::IsTerminal;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressState, ProgressStyle};

use crate::job::Observer;
use crate::odometry::FrameStatus;

/// Whether a command with these flags shows a bar.
pub fn visible(quiet: bool, json: bool) -> bool {
    !quiet && !json && std::io::stderr().is_terminal()
}

/// A bar counting `unit` (e.g. `frames`) under the stage `stage`, with the rate per second and
/// the time left; hidden unless `show`.
pub fn bar(show: bool, stage: &str, unit: &'static str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
    let template =
        format!("{{msg:>9}} {{wide_bar}} {{pos}}/{{len}} {unit}, {{rate}}, {{eta}} left");
    let style = ProgressStyle::with_template(&template)
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .with_key(
            "rate",
            move |state: &ProgressState, w: &mut dyn std::fmt::Write| {
                let rate = state.per_sec();
                let _ = if unit == "frames" {
                    write!(w, "{rate:.1} fps")
                } else {
                    write!(w, "{rate:.1} {unit}/s")
                };
            },
        );
    bar.set_style(style);
    bar.set_message(stage.to_string());
    bar
}

/// A job's progress: one step per frame through the odometry, the stage after it
/// (`map`, `viz`, `report`) as the message.
pub struct JobProgress(pub ProgressBar);

impl JobProgress {
    /// The bar of `process` or `demo` (hidden unless `show`).
    pub fn new(show: bool) -> Self {
        Self(bar(show, "tracking", "frames"))
    }

    pub fn finish(&self) {
        self.0.finish_and_clear();
    }
}

impl Observer for JobProgress {
    fn started(&self, frames: usize) {
        self.0.set_length(frames as u64);
        self.0.reset_elapsed();
    }

    fn frame_done(&self, _status: &FrameStatus) {
        self.0.inc(1);
    }

    fn stage(&self, name: &'static str) {
        self.0.set_message(name);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quiet_json_and_pipes_hide_the_bar() {
        assert!(!visible(true, false));
        assert!(!visible(false, true));
        // Tests run with stderr captured or piped: no terminal.
        if !std::io::stderr().is_terminal() {
            assert!(!visible(false, false));
        }
        assert!(bar(false, "x", "frames").is_hidden());
    }
}
