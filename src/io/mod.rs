//! Readers and writers: EuRoC/ASL folders, ROS 2 bags (MCAP), TUM trajectories, PLY meshes and clouds, OBJ
//! meshes, atomic file writes.

pub mod atomic;
pub mod bag;
pub mod calib_files;
pub mod euroc;
pub mod obj;
pub mod pfm;
pub mod ply;
pub mod tum;

use std::path::Path;

use self::bag::{BagTopics, read_bag};
use self::euroc::{EurocError, EurocRecording, FolderNames, ReadOptions, read_euroc_named};
use crate::rig::Medium;

/// Read a recording: a ROS 2 bag (see [`bag::is_bag`]) or an EuRoC/ASL folder; with a bag,
/// why it carries no calibration, when it does not.
///
/// # Errors
/// As [`read_bag`] or [`read_euroc`], naming the file.
pub fn read_recording(
    input: &Path,
    topics: &BagTopics,
    medium: Medium,
) -> Result<(EurocRecording, Option<String>), EurocError> {
    read_recording_named(input, topics, &FolderNames::default(), medium)
}

/// [`read_recording`] with an EuRoC folder's streams in the folders `folders` names (a rig
/// file's; a bag's topics are `topics`).
///
/// # Errors
/// As [`read_recording`], and a named camera folder that is not there.
pub fn read_recording_named(
    input: &Path,
    topics: &BagTopics,
    folders: &FolderNames,
    medium: Medium,
) -> Result<(EurocRecording, Option<String>), EurocError> {
    if bag::is_bag(input) {
        let bag = read_bag(input, topics, medium)?;
        Ok((bag.recording, bag.calibration_problem))
    } else {
        Ok((
            read_euroc_named(input, &ReadOptions { medium }, folders)?,
            None,
        ))
    }
}
