//! Tracks: good features to track (Shi-Tomasi) in the reference camera and pyramidal
//! Lucas-Kanade (Bouguet) into the next frame, with a forward-backward check.
//!
//! - [`features`]: corner detection with spatial bucketing so the whole image is used.
//! - [`klt`]: image pyramids and the tracker; one [`klt::Track`] per tracked point.
//! - [`register`]: the coarse shift between two views (relocalisation's guesses).
//! - [`orb`]: ORB features (FAST-9, Harris, pyramid, steered BRIEF) and Hamming matching, for
//!   the feature-matching study and, later, relocalisation and loop closure.
//!
//! Pixel centres are at integer coordinates (OpenCV's convention), as everywhere in reefmap.

pub mod features;
pub mod klt;
pub mod orb;
pub mod register;

/// A float gray image (values 0-255), row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageF32 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl ImageF32 {
    /// From an 8-bit gray image.
    pub fn from_gray(img: &image::GrayImage) -> Self {
        Self {
            width: img.width() as usize,
            height: img.height() as usize,
            data: img.as_raw().iter().map(|&v| f32::from(v)).collect(),
        }
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Bilinear sample at `(x, y)`; `None` outside `[0, w-1] x [0, h-1]`.
    #[inline]
    pub fn sample(&self, x: f32, y: f32) -> Option<f32> {
        if !(x >= 0.0 && y >= 0.0 && x <= (self.width - 1) as f32 && y <= (self.height - 1) as f32)
        {
            return None;
        }
        let (x0, y0) = (
            (x as usize).min(self.width.saturating_sub(2)),
            (y as usize).min(self.height.saturating_sub(2)),
        );
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let i = y0 * self.width + x0;
        let (a, b, c, d) = (
            self.data[i],
            self.data[i + 1],
            self.data[i + self.width],
            self.data[i + self.width + 1],
        );
        let top = a + fx * (b - a);
        let bot = c + fx * (d - c);
        Some(top + fy * (bot - top))
    }
}
