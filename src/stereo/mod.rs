//! Stereo: rectification of a pair or an L-shaped trinocular rig to one image plane, and dense
//! disparity (pyramid block matching with a left-right check; census + semi-global matching).
//!
//! Disparity convention: for a horizontal pair whose second camera sits at +x of the reference
//! (to its right), a reference pixel `(x, y)` matches `(x - d, y)` in the second image; for a
//! vertical pair whose second camera sits at +y (below), it matches `(x, y - d)`. Depth is
//! `Z = f b / d` with `f` the rectified focal length in pixels and `b` the baseline.

pub mod disparity;
pub mod sgm;

/// A dense disparity map of the reference image; invalid pixels hold `f32::INFINITY` (as PFM
/// files from reefmap do).
#[derive(Debug, Clone, PartialEq)]
pub struct DisparityMap {
    pub width: usize,
    pub height: usize,
    /// Row-major, `width * height` values.
    pub data: Vec<f32>,
}

impl DisparityMap {
    /// A map with every pixel invalid.
    pub fn invalid(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![f32::INFINITY; width * height],
        }
    }

    /// The disparity at `(x, y)`, `None` where invalid or outside.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> Option<f32> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let d = self.data[y * self.width + x];
        d.is_finite().then_some(d)
    }

    /// Fraction of pixels with a valid disparity.
    pub fn valid_fraction(&self) -> f64 {
        if self.data.is_empty() {
            return 0.0;
        }
        self.data.iter().filter(|d| d.is_finite()).count() as f64 / self.data.len() as f64
    }
}
