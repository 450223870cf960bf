//! The error contract of PRODUCT.md, for the library's jobs and the command line alike: an error
//! caused by the user's input is a [`BadInput`] somewhere in the `anyhow` chain (exit code 2, one
//! line naming the file and the problem); everything else is an internal failure (exit code 1).

use std::fmt;
use std::path::{Path, PathBuf};

/// An error caused by the user's input: exit code 2, one line naming the file and the problem.
#[derive(Debug)]
pub struct BadInput {
    pub path: Option<PathBuf>,
    pub message: String,
}

impl fmt::Display for BadInput {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.path {
            Some(path) => write!(f, "{}: {}", path.display(), self.message),
            None => write!(f, "{}", self.message),
        }
    }
}

impl std::error::Error for BadInput {}

/// Wrap `error` as bad input about `path` (exit code 2).
pub fn bad_input(path: impl AsRef<Path>, error: impl fmt::Display) -> anyhow::Error {
    anyhow::Error::new(BadInput {
        path: Some(path.as_ref().to_path_buf()),
        message: one_line(&error.to_string()),
    })
}

/// Bad input that concerns no single file (a flag value, say).
pub fn bad_argument(error: impl fmt::Display) -> anyhow::Error {
    anyhow::Error::new(BadInput {
        path: None,
        message: one_line(&error.to_string()),
    })
}

/// `text` on one line: its words joined by single spaces.
pub fn one_line(text: &str) -> String {
    text.split_whitespace().collect::<Vec<_>>().join(" ")
}
