//! The per-frame work that depends on the images alone: rectification of every camera, the
//! (multi-baseline) disparity of the reference image, and its KLT pyramid.

use std::sync::Arc;
use std::time::Instant;

use image::GrayImage;
use nalgebra::{Isometry3, Vector2};

use super::{OdometryError, StageMs};
use crate::rig::Calibration;
use crate::rig::calib::PairOrientation;
use crate::stereo::disparity::{Along, DisparityParams, Partner};
use crate::stereo::points::RectifiedGeometry;
use crate::stereo::rectify::{Rectification, RectifyParams};
use crate::stereo::{DisparityMap, compute_disparity_multi};
use crate::track::klt::Pyramid;

/// The per-frame work that depends on the images alone: rectification of every camera, the
/// (multi-baseline) disparity of the reference image, and its KLT pyramid. Cheap to clone (the
/// remap tables are shared), so frames can be prepared on another thread ahead of the
/// odometry: the results are the same as preparing them in line.
#[derive(Debug, Clone)]
pub struct FrontEnd {
    rect: Arc<Rectification>,
    /// (rectified camera index in the remap, direction, baseline ratio) of each partner.
    partners: Vec<(usize, Along, f32)>,
    pub(super) disparity: DisparityParams,
    klt_levels: usize,
    /// The rectified reference camera and the first pair's baseline.
    geometry: RectifiedGeometry,
    body_from_rect: Isometry3<f64>,
}

/// One frame's images after the [`FrontEnd`].
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub t_ns: i64,
    /// The rectified reference image.
    pub reference: GrayImage,
    /// The rectified partner images, in the order of [`FrontEnd::partners`].
    pub partners: Vec<GrayImage>,
    pub disparity: DisparityMap,
    pub pyramid: Pyramid,
    /// Time spent: `rectify`, `disparity`, and the pyramid under `tracks`.
    pub ms: StageMs,
}

impl FrontEnd {
    /// Rectify the cameras `cameras` of `calib` (reference first; its partners right of or
    /// below it, the first partner found along a horizontal pair) for the disparity with
    /// `disparity` and pyramids of `klt_levels` levels.
    ///
    /// # Errors
    /// A calibration that cannot be rectified, fewer than two cameras, or partners placed
    /// otherwise.
    pub fn new(
        calib: &Calibration,
        cameras: &[usize],
        disparity: DisparityParams,
        klt_levels: usize,
    ) -> Result<Self, OdometryError> {
        if cameras.len() < 2 {
            return Err(OdometryError::Setup(
                "stereo odometry needs at least two cameras".into(),
            ));
        }
        let rect = Rectification::new(calib, cameras, &RectifyParams::default())?;
        let mut pairs = rect.pairs().to_vec();
        pairs.sort_by_key(|p| p.orientation != PairOrientation::Horizontal);
        if pairs.iter().any(|p| p.baseline_m <= 0.0) {
            return Err(OdometryError::Setup(
                "partners must sit right of / below the reference camera".into(),
            ));
        }
        let along = |p: &crate::stereo::rectify::RectifiedPair| {
            if p.orientation == PairOrientation::Horizontal {
                Along::X
            } else {
                Along::Y
            }
        };
        let b0 = pairs[0].baseline_m;
        let partners = pairs
            .iter()
            .map(|p| {
                let index = cameras
                    .iter()
                    .position(|&c| c == p.other)
                    .filter(|&i| i > 0)
                    .ok_or_else(|| {
                        OdometryError::Setup(format!("camera {} is not a partner", p.other))
                    })?;
                Ok((index, along(p), (p.baseline_m / b0) as f32))
            })
            .collect::<Result<Vec<_>, OdometryError>>()?;
        if along(&pairs[0]) != Along::X {
            return Err(OdometryError::Setup(
                "the first pair must be horizontal".into(),
            ));
        }
        let cam = rect.camera();
        let geometry = RectifiedGeometry {
            focal_px: cam.fx,
            cx: cam.cx,
            cy: cam.cy,
            baseline_m: b0,
        };
        let body_from_rect = rect
            .body_from_rect(cameras[0])
            .ok_or_else(|| OdometryError::Setup("no rectified reference".into()))?;
        Ok(Self {
            rect: Arc::new(rect),
            partners,
            disparity,
            klt_levels,
            geometry,
            body_from_rect,
        })
    }

    /// The rectified reference camera: focal length, principal point, first pair's baseline.
    pub fn geometry(&self) -> RectifiedGeometry {
        self.geometry
    }

    /// `body_from_rect` of the rectified reference camera.
    pub fn body_from_rect(&self) -> Isometry3<f64> {
        self.body_from_rect
    }

    /// Each partner's direction and baseline ratio (its disparity per unit of the map's), the
    /// first partner's (horizontal, ratio 1) first.
    pub fn partners(&self) -> Vec<(Along, f32)> {
        self.partners.iter().map(|&(_, a, r)| (a, r)).collect()
    }

    /// Rectify, match and build the pyramid of one synchronised frame (images in the order of
    /// the odometry's cameras).
    ///
    /// # Errors
    /// Images that do not match the calibration.
    pub fn prepare(&self, t_ns: i64, images: &[GrayImage]) -> Result<PreparedFrame, OdometryError> {
        let start = Instant::now();
        let mut rectified = images
            .iter()
            .enumerate()
            .map(|(i, img)| self.rect.remap(self.rect.cameras()[i], img))
            .collect::<Result<Vec<_>, _>>()?;
        let t1 = Instant::now();
        let partners: Vec<Partner<'_>> = self
            .partners
            .iter()
            .map(|&(i, along, ratio)| Partner {
                image: &rectified[i],
                along,
                ratio,
            })
            .collect();
        let disparity = compute_disparity_multi(&rectified[0], &partners, &self.disparity)
            .map_err(|e| OdometryError::Setup(e.to_string()))?;
        let t2 = Instant::now();
        let pyramid = Pyramid::new(&rectified[0], self.klt_levels);
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        let partners = self
            .partners
            .iter()
            .map(|&(i, _, _)| std::mem::take(&mut rectified[i]))
            .collect();
        Ok(PreparedFrame {
            t_ns,
            reference: rectified.swap_remove(0),
            partners,
            disparity,
            pyramid,
            ms: StageMs {
                rectify: ms(start, t1),
                disparity: ms(t1, t2),
                tracks: ms(t2, t3),
                motion: 0.0,
                bundle: 0.0,
            },
        })
    }
}

/// The disparity at a sub-pixel position: bilinear between the four neighbours when all are
/// valid and agree within 1 px (no interpolation across depth edges).
pub fn disparity_at(map: &DisparityMap, p: &Vector2<f64>) -> Option<f32> {
    if !(p.x >= 0.0 && p.y >= 0.0) {
        return None;
    }
    let (x0, y0) = (p.x.floor() as usize, p.y.floor() as usize);
    let (fx, fy) = ((p.x - x0 as f64) as f32, (p.y - y0 as f64) as f32);
    let (a, b, c, d) = (
        map.get(x0, y0)?,
        map.get(x0 + 1, y0)?,
        map.get(x0, y0 + 1)?,
        map.get(x0 + 1, y0 + 1)?,
    );
    let (lo, hi) = (a.min(b).min(c).min(d), a.max(b).max(c).max(d));
    if hi - lo > 1.0 {
        return None;
    }
    let top = a + fx * (b - a);
    let bot = c + fx * (d - c);
    Some(top + fy * (bot - top))
}
