//! Synchronised multi-camera frames: the images of all cameras whose timestamps agree within a
//! tolerance, decoded lazily one frame at a time.
//!
//! Matching: cam0 (the first stream) is the reference. For each of its images, every other
//! camera contributes its nearest not-yet-used image within the tolerance; a reference image
//! that some camera cannot match is dropped, and so are images of the other cameras that no
//! reference image matches. EuRoC stamps a stereo pair with equal times, so the default
//! tolerance of 1 ms only absorbs writers that round. The frame's time is cam0's.

use image::DynamicImage;

use super::{CameraStream, EurocError, ImageSource};

/// Default tolerance of [`synchronise`]: 1 ms.
pub const DEFAULT_SYNC_TOLERANCE_NS: i64 = 1_000_000;

/// One synchronised frame, not decoded: one image source per camera, in camera order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SyncedFrame {
    /// cam0's timestamp.
    pub t_ns: i64,
    /// Each camera's timestamp, in camera order (equal to `t_ns` within the tolerance).
    pub camera_t_ns: Vec<i64>,
    pub images: Vec<ImageSource>,
}

impl SyncedFrame {
    /// Decode this frame's images.
    ///
    /// # Errors
    /// The first image that cannot be read (see [`read_image`]).
    pub fn load(&self) -> Result<Frame, EurocError> {
        // A bag's images in the order they lie in the file, so that its reader moves forward.
        let mut order: Vec<usize> = (0..self.images.len()).collect();
        order.sort_by_key(|&i| self.images[i].bag_position());
        let mut images: Vec<Option<DynamicImage>> = vec![None; self.images.len()];
        for i in order {
            images[i] = Some(self.images[i].read()?);
        }
        Ok(Frame {
            t_ns: self.t_ns,
            images: images.into_iter().flatten().collect(),
        })
    }
}

/// One decoded synchronised frame: one image per camera, in camera order (cam0 first).
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// cam0's timestamp.
    pub t_ns: i64,
    pub images: Vec<DynamicImage>,
}

/// Match the cameras' images in time (see the module docs). With no camera the result is
/// empty; with one camera every image is a frame.
pub fn synchronise(cameras: &[CameraStream], tolerance_ns: i64) -> Vec<SyncedFrame> {
    let Some((reference, others)) = cameras.split_first() else {
        return Vec::new();
    };
    let tolerance_ns = tolerance_ns.max(0);
    let mut next = vec![0_usize; others.len()];
    let mut frames = Vec::with_capacity(reference.entries.len());
    'frames: for entry in &reference.entries {
        let t = entry.t_ns;
        let mut chosen = Vec::with_capacity(others.len());
        for (k, cam) in others.iter().enumerate() {
            let entries = &cam.entries;
            let mut j = next[k];
            while j < entries.len() && entries[j].t_ns < t.saturating_sub(tolerance_ns) {
                j += 1;
            }
            next[k] = j;
            // The nearest of the candidates at or after t - tolerance.
            let best = (j..entries.len())
                .take_while(|&i| entries[i].t_ns <= t.saturating_add(tolerance_ns))
                .min_by_key(|&i| entries[i].t_ns.abs_diff(t));
            match best {
                Some(i) => chosen.push(i),
                None => continue 'frames,
            }
        }
        let mut camera_t_ns = vec![t];
        let mut images = vec![entry.source.clone()];
        for (k, &i) in chosen.iter().enumerate() {
            camera_t_ns.push(others[k].entries[i].t_ns);
            images.push(others[k].entries[i].source.clone());
            next[k] = i + 1;
        }
        frames.push(SyncedFrame {
            t_ns: t,
            camera_t_ns,
            images,
        });
    }
    frames
}

/// Iterator over decoded synchronised frames; holds only the sources, decodes on `next`.
#[derive(Debug, Clone)]
pub struct Frames {
    frames: std::vec::IntoIter<SyncedFrame>,
}

impl Frames {
    pub(crate) fn new(frames: Vec<SyncedFrame>) -> Self {
        Self {
            frames: frames.into_iter(),
        }
    }
}

impl Iterator for Frames {
    type Item = Result<Frame, EurocError>;

    fn next(&mut self) -> Option<Self::Item> {
        self.frames.next().map(|f| f.load())
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.frames.size_hint()
    }
}

impl ExactSizeIterator for Frames {}

#[cfg(test)]
mod tests {
    use std::path::PathBuf;

    use super::*;
    use crate::io::euroc::ImageEntry;

    fn stream(name: &str, stamps: &[i64]) -> CameraStream {
        CameraStream {
            name: name.to_string(),
            folder: PathBuf::from(name),
            entries: stamps
                .iter()
                .map(|&t| ImageEntry {
                    t_ns: t,
                    source: ImageSource::File(PathBuf::from(format!("{name}/{t}.png"))),
                })
                .collect(),
            listed_rows: stamps.len(),
            calibration: None,
        }
    }

    #[test]
    fn equal_stamps_match_and_gaps_drop_frames() {
        let cams = [
            stream("cam0", &[0, 50, 100, 150]),
            stream("cam1", &[0, 100, 150, 200]),
        ];
        let f = synchronise(&cams, 0);
        let t: Vec<i64> = f.iter().map(|f| f.t_ns).collect();
        assert_eq!(t, [0, 100, 150]);
        assert_eq!(f[1].images[1].path(), PathBuf::from("cam1/100.png"));
    }

    #[test]
    fn tolerance_picks_the_nearest_and_uses_each_image_once() {
        let ms = 1_000_000;
        let cams = [
            stream("cam0", &[0, 50 * ms, 100 * ms]),
            stream(
                "cam1",
                &[-ms / 2, ms / 4, 50 * ms + 2 * ms, 100 * ms - ms / 3],
            ),
            stream("cam2", &[0, 50 * ms, 100 * ms]),
        ];
        let f = synchronise(&cams, DEFAULT_SYNC_TOLERANCE_NS);
        assert_eq!(f.len(), 2);
        assert_eq!(f[0].camera_t_ns, [0, ms / 4, 0]);
        assert_eq!(f[1].t_ns, 100 * ms);
        assert_eq!(f[1].camera_t_ns[1], 100 * ms - ms / 3);
        assert_eq!(synchronise(&cams, 3 * ms).len(), 3);
    }

    #[test]
    fn one_camera_and_none() {
        assert_eq!(synchronise(&[stream("cam0", &[1, 2, 3])], 0).len(), 3);
        assert!(synchronise(&[], 0).is_empty());
    }
}
