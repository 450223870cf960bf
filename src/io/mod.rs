//! Readers and writers: EuRoC/ASL folders, TUM trajectories, PLY meshes, atomic file writes.

pub mod atomic;
pub mod euroc;
pub mod pfm;
pub mod ply;
pub mod tum;
