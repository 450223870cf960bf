//! EuRoC/ASL folders (placeholder, filled in by the EuRoC work).

pub mod writer;
