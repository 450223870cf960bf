//! Readers and writers: EuRoC/ASL folders, TUM trajectories, PLY meshes and clouds, OBJ
//! meshes, atomic file writes.

pub mod atomic;
pub mod euroc;
pub mod obj;
pub mod pfm;
pub mod ply;
pub mod tum;
