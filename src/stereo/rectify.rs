//! Rectification of a stereo pair or of the L-shaped trinocular rig to one common image plane,
//! from the calibration.
//!
//! # Problem
//!
//! After rectification every camera is replaced by a *virtual* pinhole camera with the same
//! centre, one shared orientation and one shared intrinsic matrix (no distortion, `fx = fy`):
//! the reference camera and a horizontal partner then see a scene point on the same image row,
//! a vertical partner on the same image column, and the disparities of both pairs are
//! `d = f b / Z` with the same `f`, so they differ only by the baseline ratio. This is
//! Fusiello, Trucco and Verri, "A compact algorithm for rectification of stereo pairs"
//! (Machine Vision and Applications 12, 2000), extended to three cameras (as Heinrichs and
//! Rodehorst, "Trinocular rectification for various camera setups", 2006), with OpenCV's
//! `stereoRectify` choice of the new intrinsics (`alpha`).
//!
//! # Conventions
//!
//! Camera frames are x right, y down, z forward (metres); pixel centres are at integer
//! coordinates. The reference camera is `cameras[0]` of [`Rectification::new`]; which partner
//! is horizontal and which vertical follows from [`Calibration::pair_geometry`] (the dominant
//! axis of the partner's centre in the reference frame), never from order or names.
//! "The rectified frame" (`rect`) is the rectified *reference* camera: centred on the
//! reference camera, rotated by `rect_from_cam` ([`Rectification::rect_from_cam`]). Camera
//! `i`'s rectified view has the same rotation and its own centre `c_i`
//! ([`RectifiedPair::centre_in_rect_m`]).
//!
//! # The common rotation
//!
//! Everything is first expressed in the reference camera's frame. With `h` the horizontal
//! partner's centre, `v` the vertical partner's centre and `m` the normalised mean of the
//! cameras' optical axes, the rows of `rect_from_ref` are the unit vectors `e_x, e_y, e_z`:
//!
//! - trinocular: `e_x = ±h/|h|`, `e_y = ±(v - (v·e_x) e_x)/|…|` (Gram-Schmidt),
//!   `e_z = e_x × e_y`, the normal of the plane of the three centres;
//! - stereo, horizontal partner: `e_x = ±h/|h|`, `e_y = (m × e_x)/|…|`, `e_z = e_x × e_y`,
//!   which makes `e_z` the unit vector orthogonal to the baseline closest to `m` (so both
//!   views turn by about the same angle, as in Bouguet's method);
//! - stereo, vertical partner: `e_y = ±v/|v|`, `e_x = (e_y × m)/|…|`, `e_z = e_x × e_y`.
//!
//! The signs make `e_x` and `e_y` agree with the reference camera's x and y axes, so the
//! rectified images are not mirrored; a partner left of (or above) the reference camera then
//! has a negative signed baseline and negative disparities ([`RectifiedPair::baseline_m`]).
//!
//! # The vertical pair's residual (non-perpendicular L)
//!
//! The horizontal partner's centre is `(b_h, 0, 0)` in `rect` by construction; the vertical
//! partner's is `(s, b_v, 0)` with `s = v·e_x`, zero only when the two baselines are
//! perpendicular. For a point at depth `Z` the vertical pair's pixels then differ by
//! `y_0 - y_2 = f b_v / Z` (the disparity) and `x_0 - x_2 = f s / Z = (s / b_v)(y_0 - y_2)`:
//! its epipolar lines are straight but lean by `s / b_v` px per pixel of disparity instead of
//! being columns. [`Rectification::vertical_pair_residual_px`] reports the largest such offset
//! over the image, `H |s / b_v|` for a disparity as large as the image height `H`; a matcher
//! searching a column should shift its search by `(s / b_v) d`
//! ([`RectifiedPair::cross_offset_m`] holds `s`). The shipped AQUASENSOR rig has exactly
//! perpendicular baselines (its misalignments are rotations, which rectification removes), so
//! its residual is 0 up to rounding.
//!
//! # The new intrinsics (`stereoRectify`'s `alpha`)
//!
//! The border of each source image's interpolable region (`0 <= u <= width - 1`, likewise
//! `v`, sampled every pixel) is undistorted and turned into `rect`, giving normalised
//! coordinates. Their bounding box over all cameras is the *outer* box; the *inner* box is the
//! intersection over cameras of `[max x of the left edge, min x of the right edge] x [max y of
//! the top edge, min y of the bottom edge]`, a rectangle inside every camera's valid region.
//! For an output of `W x H` pixels (`RectifyParams::size`, default the reference camera's) the
//! focal length that fits the inner box over the whole image is
//! `f_0 = max((W - 1)/inner_width, (H - 1)/inner_height)` (every rectified pixel valid), the
//! one that fits the whole outer box inside the image is
//! `f_1 = min((W - 1)/outer_width, (H - 1)/outer_height)` (every source pixel kept); the
//! result is `f = (1 - alpha) f_0 + alpha f_1`, and the principal point puts the centre of the
//! box `(1 - alpha) inner + alpha outer` at the image centre `((W - 1)/2, (H - 1)/2)`.
//!
//! # Remapping
//!
//! Each camera's [`RemapTable`] is built once in [`Rectification::new`]: rectified pixel →
//! ray `((x - cx)/f, (y - cy)/f, 1)` → `cam_from_rect` → [`Camera::project`] (which distorts) →
//! source pixel. Rays farther from the optical axis than the source image's border (with 2 %
//! margin) are invalid, so a ray past the distortion model's fold never wraps back into the
//! image. [`Rectification::remap`] applies it in fixed point (see [`super::remap`]).
//!
//! # Limits
//!
//! - Planar rectification: optical axes more than [`MAX_AXIS_TILT_DEG`] from the common z
//!   axis are refused (a rectified image would need a huge field of view), as are baselines
//!   shorter than [`MIN_BASELINE_M`], axial pairs and an L whose arms are closer than
//!   [`MIN_L_ANGLE_DEG`].
//! - Perspective cameras only (the model of [`Camera`]); refraction at a flat port is assumed
//!   absorbed in the in-water calibration.
//!
//! # Example
//!
//! ```
//! use reefmap::rig::rigfile::Rig;
//! use reefmap::rig::calib::PairOrientation;
//! use reefmap::stereo::rectify::{Rectification, RectifyParams};
//!
//! let rig = Rig::load("aquasensor-v1")?;
//! let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default())?;
//! assert_eq!(rect.orientation(1), Some(PairOrientation::Horizontal));
//! assert_eq!(rect.orientation(2), Some(PairOrientation::Vertical));
//! let f = rect.camera().fx;
//! // A point 1.5 m in front of the rectified cam0, seen by the horizontal pair at
//! // disparity f b / Z, comes back from that disparity.
//! let d = f * rect.pairs()[0].baseline_m / 1.5;
//! let p = rect.point_in_rect(300.0, 200.0, d, 1).expect("positive disparity");
//! assert!((p.z - 1.5).abs() < 1e-12);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use image::{GrayImage, RgbImage};
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::remap::{RemapError, RemapTable, bilinear_reference};
use crate::rig::calib::{Calibration, PairOrientation};
use crate::rig::camera::{Camera, CameraError, Distortion};

/// Baselines shorter than this are degenerate.
pub const MIN_BASELINE_M: f64 = 1e-4;

/// Largest accepted angle between a camera's optical axis and the common rectified z axis.
pub const MAX_AXIS_TILT_DEG: f64 = 45.0;

/// Smallest accepted angle between the horizontal and vertical baselines of a trinocular rig.
pub const MIN_L_ANGLE_DEG: f64 = 30.0;

/// Margin on the largest normalised radius a source image shows (module docs, Remapping).
const RADIUS_MARGIN: f64 = 1.02;

/// Relative enlargement of `f_0` so that the extreme border samples stay inside
/// the valid region despite rounding (a few thousandths of a pixel at the image edge).
const INNER_MARGIN: f64 = 1e-5;

/// Rectification parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RectifyParams {
    /// 0: crop so that every rectified pixel is valid; 1: shrink so that every source pixel
    /// is kept (OpenCV `stereoRectify`'s `alpha`); in between, interpolated.
    pub alpha: f64,
    /// Rectified image size `(width, height)`; `None`: the reference camera's.
    pub size: Option<(u32, u32)>,
}

impl Default for RectifyParams {
    fn default() -> Self {
        Self {
            alpha: 0.0,
            size: None,
        }
    }
}

/// Why a rectification cannot be built or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RectifyError {
    #[error("rectification needs 2 or 3 cameras, got {count}")]
    CameraCount { count: usize },
    #[error("camera {index} is not in the calibration ({count} cameras)")]
    NoSuchCamera { index: usize, count: usize },
    #[error("camera {index} is listed twice")]
    DuplicateCamera { index: usize },
    #[error("camera {camera}: {problem}")]
    BadCamera { camera: usize, problem: String },
    #[error("camera {other}: baseline {baseline_m:.3e} m to the reference is degenerate")]
    DegenerateBaseline { other: usize, baseline_m: f64 },
    #[error(
        "camera {other} sits along the reference's optical axis (centre {centre_in_ref_m:?} m): \
         no rectification"
    )]
    AxialPair {
        other: usize,
        centre_in_ref_m: [f64; 3],
    },
    #[error("a trinocular rig needs one horizontal and one vertical partner, got {orientations:?}")]
    NotLShaped { orientations: [PairOrientation; 2] },
    #[error(
        "the horizontal and vertical baselines are {angle_deg:.1} degrees apart \
         (at least {MIN_L_ANGLE_DEG} needed)"
    )]
    SkewedL { angle_deg: f64 },
    #[error(
        "camera {camera}: optical axis {angle_deg:.1} degrees from the rectified axis \
         (at most {MAX_AXIS_TILT_DEG})"
    )]
    AxisTilt { camera: usize, angle_deg: f64 },
    #[error("{what} = {value}: expected {expected}")]
    BadParameter {
        what: &'static str,
        value: f64,
        expected: &'static str,
    },
    #[error("camera {camera}: its image border cannot be undistorted: {source}")]
    Border {
        camera: usize,
        #[source]
        source: CameraError,
    },
    #[error("the cameras' views have no common region (alpha < 1 needs one)")]
    NoCommonView,
    #[error("camera {camera} is not part of this rectification")]
    NotRectified { camera: usize },
    #[error("camera {camera}: {source}")]
    Remap {
        camera: usize,
        #[source]
        source: RemapError,
    },
}

/// A rectified pair (reference camera, `other`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RectifiedPair {
    /// The partner's calibration index.
    pub other: usize,
    /// [`PairOrientation::Horizontal`] (same rows) or [`PairOrientation::Vertical`] (same
    /// columns).
    pub orientation: PairOrientation,
    /// Signed baseline along the pair's image axis (rectified x for a horizontal pair, y for a
    /// vertical one): positive when the partner is right of / below the reference camera.
    /// Disparity `d = f baseline_m / Z` (`f` of [`Rectification::camera`]).
    pub baseline_m: f64,
    /// The partner's centre along the other image axis: 0 for a horizontal pair, the
    /// non-perpendicularity `s` of the L for a vertical one (module docs).
    pub cross_offset_m: f64,
    /// The partner's centre in the rectified reference frame (z is 0 for every camera of a
    /// trinocular rig and for stereo).
    pub centre_in_rect_m: Vector3<f64>,
}

/// One camera's rectified view, without its table.
#[derive(Debug, Clone, PartialEq)]
struct ViewGeometry {
    index: usize,
    source: Camera,
    body_from_cam: Isometry3<f64>,
    rect_from_cam: UnitQuaternion<f64>,
    /// `rect_from_cam` inverted, as a matrix (the remap's inner loop).
    cam_from_rect: Matrix3<f64>,
    centre_in_rect_m: Vector3<f64>,
    /// Largest squared normalised radius of a valid ray (module docs, Remapping).
    max_radius2: f64,
}

/// One camera's rectification.
#[derive(Debug, Clone, PartialEq)]
struct View {
    geometry: ViewGeometry,
    table: RemapTable,
}

/// The rectification of 2 or 3 cameras to one image plane (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Rectification {
    camera: Camera,
    rect_from_body: UnitQuaternion<f64>,
    /// Reference first, then the partners in [`Rectification::pairs`] order.
    views: Vec<View>,
    pairs: Vec<RectifiedPair>,
}

/// The normalised rectified coordinates of one camera's source border.
struct Border {
    left: Vec<Vector2<f64>>,
    right: Vec<Vector2<f64>>,
    top: Vec<Vector2<f64>>,
    bottom: Vec<Vector2<f64>>,
    max_radius2: f64,
}

/// An axis-aligned box in normalised rectified coordinates.
#[derive(Debug, Clone, Copy)]
struct Box2 {
    left: f64,
    right: f64,
    top: f64,
    bottom: f64,
}

impl Box2 {
    fn width(&self) -> f64 {
        self.right - self.left
    }
    fn height(&self) -> f64 {
        self.bottom - self.top
    }
    fn lerp(&self, other: &Self, t: f64) -> Self {
        let mix = |a: f64, b: f64| a + (b - a) * t;
        Self {
            left: mix(self.left, other.left),
            right: mix(self.right, other.right),
            top: mix(self.top, other.top),
            bottom: mix(self.bottom, other.bottom),
        }
    }
}

impl Rectification {
    /// Rectify `cameras` of `calib`: `[reference, partner]` (stereo, horizontal or vertical)
    /// or `[reference, partner, partner]` (trinocular: one horizontal and one vertical
    /// partner, in either order). Builds each camera's remap table (rows in parallel).
    ///
    /// # Errors
    ///
    /// - [`RectifyError::CameraCount`], [`RectifyError::NoSuchCamera`],
    ///   [`RectifyError::DuplicateCamera`] for a bad camera list;
    ///   [`RectifyError::BadCamera`] for a camera smaller than 2x2 or with non-positive focal
    ///   lengths; [`RectifyError::BadParameter`] for `alpha` outside `[0, 1]` or a size below
    ///   2x2.
    /// - [`RectifyError::DegenerateBaseline`] (shorter than [`MIN_BASELINE_M`]),
    ///   [`RectifyError::AxialPair`], [`RectifyError::NotLShaped`],
    ///   [`RectifyError::SkewedL`], [`RectifyError::AxisTilt`] for geometry that cannot be
    ///   rectified to one plane.
    /// - [`RectifyError::Border`] when a source image's border cannot be undistorted, and
    ///   [`RectifyError::NoCommonView`] when `alpha < 1` and the views share no region.
    pub fn new(
        calib: &Calibration,
        cameras: &[usize],
        params: &RectifyParams,
    ) -> Result<Self, RectifyError> {
        check_inputs(calib, cameras, params)?;
        let reference = cameras[0];
        let body_from_ref = calib.cameras[reference].body_from_cam;

        // Classify the partners by the calibration, then order them horizontal first.
        let mut partners = Vec::with_capacity(2);
        for &other in &cameras[1..] {
            let geometry =
                calib
                    .pair_geometry(reference, other)
                    .map_err(|_| RectifyError::NoSuchCamera {
                        index: other,
                        count: calib.cameras.len(),
                    })?;
            // Written so that a NaN baseline is refused too.
            let long_enough = geometry.baseline_m >= MIN_BASELINE_M;
            if !long_enough {
                return Err(RectifyError::DegenerateBaseline {
                    other,
                    baseline_m: geometry.baseline_m,
                });
            }
            if geometry.orientation == PairOrientation::Axial {
                let c = geometry.other_centre_in_ref;
                return Err(RectifyError::AxialPair {
                    other,
                    centre_in_ref_m: [c.x, c.y, c.z],
                });
            }
            partners.push((other, geometry.orientation, geometry.other_centre_in_ref));
        }
        if let [(_, a, _), (_, b, _)] = partners[..] {
            if a == b {
                return Err(RectifyError::NotLShaped {
                    orientations: [a, b],
                });
            }
            if a == PairOrientation::Vertical {
                partners.swap(0, 1);
            }
        }

        // Optical axes in the reference frame, and their mean.
        let ref_from_cam =
            |i: usize| body_from_ref.rotation.inverse() * calib.cameras[i].body_from_cam.rotation;
        let axis_sum: Vector3<f64> = cameras
            .iter()
            .map(|&i| ref_from_cam(i) * Vector3::z())
            .sum();
        let mean_axis = axis_sum.try_normalize(1e-9).ok_or(RectifyError::AxisTilt {
            camera: partners[0].0,
            angle_deg: 180.0,
        })?;
        let rect_from_ref = common_rotation(&partners, &mean_axis)?;

        let mut geometries = Vec::with_capacity(cameras.len());
        let order = std::iter::once(reference).chain(partners.iter().map(|p| p.0));
        for index in order {
            let rect_from_cam = rect_from_ref * ref_from_cam(index);
            let tilt = (rect_from_cam * Vector3::z())
                .z
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            // Written so that NaN is refused.
            let aligned = tilt <= MAX_AXIS_TILT_DEG;
            if !aligned {
                return Err(RectifyError::AxisTilt {
                    camera: index,
                    angle_deg: tilt,
                });
            }
            let body_from_cam = calib.cameras[index].body_from_cam;
            let centre_in_ref = body_from_ref
                .inverse_transform_point(&Point3::from(body_from_cam.translation.vector));
            geometries.push(ViewGeometry {
                index,
                source: calib.cameras[index].camera.clone(),
                body_from_cam,
                rect_from_cam,
                cam_from_rect: rect_from_cam.inverse().to_rotation_matrix().into_inner(),
                centre_in_rect_m: rect_from_ref * centre_in_ref.coords,
                max_radius2: 0.0,
            });
        }

        // The new intrinsics from the source borders (module docs).
        let borders = geometries
            .iter()
            .map(border_in_rect)
            .collect::<Result<Vec<_>, _>>()?;
        let ref_camera = &calib.cameras[reference].camera;
        let (width, height) = params.size.unwrap_or((ref_camera.width, ref_camera.height));
        let camera = rectified_camera(&borders, width, height, params.alpha)?;
        let mut views = Vec::with_capacity(geometries.len());
        for (mut geometry, border) in geometries.into_iter().zip(&borders) {
            geometry.max_radius2 = border.max_radius2 * RADIUS_MARGIN * RADIUS_MARGIN;
            let table = RemapTable::from_fn(
                width,
                height,
                geometry.source.width,
                geometry.source.height,
                |x, y| source_pixel_of(&geometry, &camera, &Vector2::new(x.into(), y.into())),
            )
            .map_err(|source| RectifyError::Remap {
                camera: geometry.index,
                source,
            })?;
            views.push(View { geometry, table });
        }

        let pairs = views[1..]
            .iter()
            .zip(&partners)
            .map(|(view, &(other, orientation, _))| {
                let c = view.geometry.centre_in_rect_m;
                let (baseline_m, cross_offset_m) = match orientation {
                    PairOrientation::Vertical => (c.y, c.x),
                    _ => (c.x, c.y),
                };
                RectifiedPair {
                    other,
                    orientation,
                    baseline_m,
                    cross_offset_m,
                    centre_in_rect_m: c,
                }
            })
            .collect();
        let rect_from_body = views[0].geometry.rect_from_cam * body_from_ref.rotation.inverse();
        Ok(Self {
            camera,
            rect_from_body,
            views,
            pairs,
        })
    }

    /// The rectified pinhole camera shared by every view (`fx = fy`, no distortion).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The calibration indices of the rectified cameras: the reference first, then the
    /// partners in [`Rectification::pairs`] order (horizontal before vertical).
    pub fn cameras(&self) -> Vec<usize> {
        self.views.iter().map(|v| v.geometry.index).collect()
    }

    /// The pairs (reference, partner), horizontal before vertical.
    pub fn pairs(&self) -> &[RectifiedPair] {
        &self.pairs
    }

    /// The pair with partner `other`, if rectified.
    pub fn pair(&self, other: usize) -> Option<&RectifiedPair> {
        self.pairs.iter().find(|p| p.other == other)
    }

    /// The common orientation: maps body directions into the rectified frame.
    pub fn rect_from_body(&self) -> UnitQuaternion<f64> {
        self.rect_from_body
    }

    /// The rotation from camera `cam`'s frame into its rectified view (same centre); `None`
    /// for a camera not rectified here.
    pub fn rect_from_cam(&self, cam: usize) -> Option<UnitQuaternion<f64>> {
        self.view(cam).map(|v| v.geometry.rect_from_cam)
    }

    /// Camera `cam`'s rectified view in the body frame: the common orientation, the camera's
    /// own centre.
    pub fn body_from_rect(&self, cam: usize) -> Option<Isometry3<f64>> {
        let g = &self.view(cam)?.geometry;
        Some(Isometry3::from_parts(
            g.body_from_cam.translation,
            g.body_from_cam.rotation * g.rect_from_cam.inverse(),
        ))
    }

    /// The distance between the reference camera's centre and camera `cam`'s (0 for the
    /// reference itself); `None` for a camera not rectified here.
    pub fn baseline_m(&self, cam: usize) -> Option<f64> {
        self.view(cam).map(|v| v.geometry.centre_in_rect_m.norm())
    }

    /// How camera `cam` pairs with the reference; `None` for the reference itself and for a
    /// camera not rectified here.
    pub fn orientation(&self, cam: usize) -> Option<PairOrientation> {
        self.pair(cam).map(|p| p.orientation)
    }

    /// The largest horizontal offset, in rectified pixels, of the vertical pair's epipolar
    /// lines from image columns: `H |s / b_v|` (module docs); `None` without a vertical pair.
    pub fn vertical_pair_residual_px(&self) -> Option<f64> {
        let pair = self
            .pairs
            .iter()
            .find(|p| p.orientation == PairOrientation::Vertical)?;
        Some(f64::from(self.camera.height) * (pair.cross_offset_m / pair.baseline_m).abs())
    }

    /// The rectified pixel of a pixel of camera `cam`'s original (distorted) image: undistort,
    /// rotate into the rectified view, project with the rectified pinhole. `None` for a camera
    /// not rectified here or a pixel that cannot be undistorted or maps behind the view.
    pub fn rectify_point(&self, cam: usize, pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        let g = &self.view(cam)?.geometry;
        let ray = g.source.unproject(pixel).ok()?;
        self.camera.project(&(g.rect_from_cam * ray))
    }

    /// The original (distorted) pixel of camera `cam` that rectified pixel `rect_pixel` shows,
    /// which may lie outside the source image; `None` for a camera not rectified here or a ray
    /// the camera does not see (behind it, or beyond its image border's radius).
    pub fn source_pixel(&self, cam: usize, rect_pixel: &Vector2<f64>) -> Option<Vector2<f64>> {
        source_pixel_of(&self.view(cam)?.geometry, &self.camera, rect_pixel)
    }

    /// The point seen at rectified reference pixel `(x, y)` with disparity `disparity_px` in
    /// the pair with partner `pair`, in the rectified reference frame:
    /// `Z = f baseline_m / d`, `X = (x - cx) Z / f`, `Y = (y - cy) Z / f`. `None` for an
    /// unknown pair, a non-finite input or a disparity of the wrong sign (or 0).
    pub fn point_in_rect(
        &self,
        x: f64,
        y: f64,
        disparity_px: f64,
        pair: usize,
    ) -> Option<Vector3<f64>> {
        let pair = self.pair(pair)?;
        let f = self.camera.fx;
        let z = f * pair.baseline_m / disparity_px;
        let p = Vector3::new(
            (x - self.camera.cx) * z / f,
            (y - self.camera.cy) * z / f,
            z,
        );
        (z > 0.0 && p.iter().all(|c| c.is_finite())).then_some(p)
    }

    /// [`Rectification::point_in_rect`] in the original reference camera's frame (cam0 in
    /// reefmap's rigs).
    pub fn point_in_cam0(
        &self,
        x: f64,
        y: f64,
        disparity_px: f64,
        pair: usize,
    ) -> Option<Vector3<f64>> {
        let p = self.point_in_rect(x, y, disparity_px, pair)?;
        Some(self.views[0].geometry.rect_from_cam.inverse() * p)
    }

    /// Remap camera `cam`'s gray image to its rectified view (fixed-point bilinear, rows in
    /// parallel, 0 where the view sees outside the source image).
    ///
    /// # Errors
    ///
    /// [`RectifyError::NotRectified`] for a camera not rectified here;
    /// [`RectifyError::Remap`] when `src` is not the camera's image size.
    pub fn remap(&self, cam: usize, src: &GrayImage) -> Result<GrayImage, RectifyError> {
        let view = self
            .view(cam)
            .ok_or(RectifyError::NotRectified { camera: cam })?;
        view.table
            .remap_gray(src)
            .map_err(|source| RectifyError::Remap {
                camera: cam,
                source,
            })
    }

    /// [`Rectification::remap`] for an RGB image.
    ///
    /// # Errors
    ///
    /// As [`Rectification::remap`].
    pub fn remap_rgb(&self, cam: usize, src: &RgbImage) -> Result<RgbImage, RectifyError> {
        let view = self
            .view(cam)
            .ok_or(RectifyError::NotRectified { camera: cam })?;
        view.table
            .remap_rgb(src)
            .map_err(|source| RectifyError::Remap {
                camera: cam,
                source,
            })
    }

    /// The slow, obvious reference of [`Rectification::remap`]: per rectified pixel, the exact
    /// source position ([`Rectification::source_pixel`]) sampled by f64 bilinear
    /// interpolation; row-major, 0 where invalid.
    ///
    /// # Errors
    ///
    /// As [`Rectification::remap`].
    pub fn remap_reference(&self, cam: usize, src: &GrayImage) -> Result<Vec<f64>, RectifyError> {
        let g = &self
            .view(cam)
            .ok_or(RectifyError::NotRectified { camera: cam })?
            .geometry;
        if (src.width(), src.height()) != (g.source.width, g.source.height) {
            return Err(RectifyError::Remap {
                camera: cam,
                source: RemapError::SourceSize {
                    width: g.source.width,
                    height: g.source.height,
                    got_width: src.width(),
                    got_height: src.height(),
                },
            });
        }
        let (w, h) = (self.camera.width, self.camera.height);
        Ok((0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| {
                source_pixel_of(g, &self.camera, &Vector2::new(x.into(), y.into()))
                    .and_then(|s| bilinear_reference(src, &s))
                    .unwrap_or(0.0)
            })
            .collect())
    }

    /// Camera `cam`'s validity mask: 255 where its rectified view shows the source image, 0
    /// where [`Rectification::remap`] writes 0 for want of a source.
    ///
    /// # Errors
    ///
    /// [`RectifyError::NotRectified`] for a camera not rectified here.
    pub fn valid_mask(&self, cam: usize) -> Result<GrayImage, RectifyError> {
        let view = self
            .view(cam)
            .ok_or(RectifyError::NotRectified { camera: cam })?;
        Ok(view.table.valid_mask())
    }

    /// Camera `cam`'s remap table; `None` for a camera not rectified here.
    pub fn table(&self, cam: usize) -> Option<&RemapTable> {
        self.view(cam).map(|v| &v.table)
    }

    fn view(&self, cam: usize) -> Option<&View> {
        self.views.iter().find(|v| v.geometry.index == cam)
    }
}

/// Every precondition of [`Rectification::new`] that needs no geometry.
fn check_inputs(
    calib: &Calibration,
    cameras: &[usize],
    params: &RectifyParams,
) -> Result<(), RectifyError> {
    if !(2..=3).contains(&cameras.len()) {
        return Err(RectifyError::CameraCount {
            count: cameras.len(),
        });
    }
    for (k, &index) in cameras.iter().enumerate() {
        if index >= calib.cameras.len() {
            return Err(RectifyError::NoSuchCamera {
                index,
                count: calib.cameras.len(),
            });
        }
        if cameras[..k].contains(&index) {
            return Err(RectifyError::DuplicateCamera { index });
        }
        let c = &calib.cameras[index].camera;
        let bad = |problem: String| RectifyError::BadCamera {
            camera: index,
            problem,
        };
        if c.width < 2 || c.height < 2 {
            return Err(bad(format!(
                "image size {}x{} (at least 2x2)",
                c.width, c.height
            )));
        }
        if !(c.fx.is_finite() && c.fx > 0.0 && c.fy.is_finite() && c.fy > 0.0) {
            return Err(bad(format!(
                "focal lengths {} {} must be positive",
                c.fx, c.fy
            )));
        }
    }
    if !(params.alpha >= 0.0 && params.alpha <= 1.0) {
        return Err(RectifyError::BadParameter {
            what: "alpha",
            value: params.alpha,
            expected: "0 <= alpha <= 1",
        });
    }
    if let Some((w, h)) = params.size
        && (w < 2 || h < 2)
    {
        return Err(RectifyError::BadParameter {
            what: "size (smaller side)",
            value: f64::from(w.min(h)),
            expected: "at least 2x2 pixels",
        });
    }
    Ok(())
}

/// `rect_from_ref` from the partners' centres in the reference frame (horizontal first) and
/// the mean optical axis (module docs, The common rotation).
fn common_rotation(
    partners: &[(usize, PairOrientation, Vector3<f64>)],
    mean_axis: &Vector3<f64>,
) -> Result<UnitQuaternion<f64>, RectifyError> {
    let signed = |v: Vector3<f64>, axis: usize| if v[axis] < 0.0 { -v } else { v };
    let tilt_error = |camera: usize| RectifyError::AxisTilt {
        camera,
        angle_deg: 90.0,
    };
    let (e_x, e_y) = match partners {
        [(_, PairOrientation::Horizontal, h), (_, _, v)] => {
            let e_x = signed(h.normalize(), 0);
            let v_perp = v - e_x * v.dot(&e_x);
            let sin_angle = v_perp.norm() / v.norm();
            let open_enough = sin_angle >= MIN_L_ANGLE_DEG.to_radians().sin();
            if !open_enough {
                return Err(RectifyError::SkewedL {
                    angle_deg: sin_angle.clamp(0.0, 1.0).asin().to_degrees(),
                });
            }
            (e_x, signed(v_perp.normalize(), 1))
        }
        [(other, PairOrientation::Horizontal, h)] => {
            let e_x = signed(h.normalize(), 0);
            let e_y = mean_axis
                .cross(&e_x)
                .try_normalize(1e-9)
                .ok_or(tilt_error(*other))?;
            (e_x, e_y)
        }
        [(other, _, v)] => {
            let e_y = signed(v.normalize(), 1);
            let e_x = e_y
                .cross(mean_axis)
                .try_normalize(1e-9)
                .ok_or(tilt_error(*other))?;
            (e_x, e_y)
        }
        _ => {
            return Err(RectifyError::CameraCount {
                count: partners.len() + 1,
            });
        }
    };
    let e_z = e_x.cross(&e_y);
    // Columns e_x, e_y, e_z: ref_from_rect.
    let ref_from_rect = Rotation3::from_basis_unchecked(&[e_x, e_y, e_z]);
    Ok(UnitQuaternion::from_rotation_matrix(&ref_from_rect).inverse())
}

/// Camera `view`'s source border in normalised rectified coordinates (module docs).
fn border_in_rect(view: &ViewGeometry) -> Result<Border, RectifyError> {
    let cam = &view.source;
    let (u_max, v_max) = (f64::from(cam.width) - 1.0, f64::from(cam.height) - 1.0);
    let mut max_radius2 = 0.0_f64;
    let mut map = |u: f64, v: f64| -> Result<Vector2<f64>, RectifyError> {
        let ray = cam
            .unproject(&Vector2::new(u, v))
            .map_err(|source| RectifyError::Border {
                camera: view.index,
                source,
            })?;
        max_radius2 = max_radius2.max(ray.x * ray.x + ray.y * ray.y);
        let q = view.rect_from_cam * ray;
        let in_front = q.z > 1e-6;
        if !in_front {
            return Err(RectifyError::AxisTilt {
                camera: view.index,
                angle_deg: 90.0,
            });
        }
        Ok(Vector2::new(q.x / q.z, q.y / q.z))
    };
    let us: Vec<f64> = (0..cam.width).map(f64::from).collect();
    let vs: Vec<f64> = (0..cam.height).map(f64::from).collect();
    let left = vs
        .iter()
        .map(|&v| map(0.0, v))
        .collect::<Result<Vec<_>, _>>()?;
    let right = vs
        .iter()
        .map(|&v| map(u_max, v))
        .collect::<Result<Vec<_>, _>>()?;
    let top = us
        .iter()
        .map(|&u| map(u, 0.0))
        .collect::<Result<Vec<_>, _>>()?;
    let bottom = us
        .iter()
        .map(|&u| map(u, v_max))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Border {
        left,
        right,
        top,
        bottom,
        max_radius2,
    })
}

/// The shared rectified pinhole (module docs, The new intrinsics).
fn rectified_camera(
    borders: &[Border],
    width: u32,
    height: u32,
    alpha: f64,
) -> Result<Camera, RectifyError> {
    let mut inner = Box2 {
        left: f64::NEG_INFINITY,
        right: f64::INFINITY,
        top: f64::NEG_INFINITY,
        bottom: f64::INFINITY,
    };
    let mut outer = Box2 {
        left: f64::INFINITY,
        right: f64::NEG_INFINITY,
        top: f64::INFINITY,
        bottom: f64::NEG_INFINITY,
    };
    for b in borders {
        let max_x =
            |pts: &[Vector2<f64>]| pts.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max);
        let min_x = |pts: &[Vector2<f64>]| pts.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
        let max_y =
            |pts: &[Vector2<f64>]| pts.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
        let min_y = |pts: &[Vector2<f64>]| pts.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
        inner.left = inner.left.max(max_x(&b.left));
        inner.right = inner.right.min(min_x(&b.right));
        inner.top = inner.top.max(max_y(&b.top));
        inner.bottom = inner.bottom.min(min_y(&b.bottom));
        for pts in [&b.left, &b.right, &b.top, &b.bottom] {
            outer.left = outer.left.min(min_x(pts));
            outer.right = outer.right.max(max_x(pts));
            outer.top = outer.top.min(min_y(pts));
            outer.bottom = outer.bottom.max(max_y(pts));
        }
    }
    let (span_x, span_y) = (f64::from(width) - 1.0, f64::from(height) - 1.0);
    let f_outer = (span_x / outer.width()).min(span_y / outer.height());
    let (f, centre_box) = if alpha >= 1.0 {
        (f_outer, outer)
    } else {
        if !(inner.width() > 0.0 && inner.height() > 0.0) {
            return Err(RectifyError::NoCommonView);
        }
        let f_inner = (span_x / inner.width()).max(span_y / inner.height()) * (1.0 + INNER_MARGIN);
        (
            f_inner + (f_outer - f_inner) * alpha,
            inner.lerp(&outer, alpha),
        )
    };
    let mid_x = 0.5 * (centre_box.left + centre_box.right);
    let mid_y = 0.5 * (centre_box.top + centre_box.bottom);
    Ok(Camera {
        name: "rectified".into(),
        width,
        height,
        fx: f,
        fy: f,
        cx: 0.5 * span_x - f * mid_x,
        cy: 0.5 * span_y - f * mid_y,
        dist: Distortion::default(),
    })
}

/// The source pixel of rectified pixel `rect_pixel` in `view` (see
/// [`Rectification::source_pixel`]); the remap tables and the reference share it.
fn source_pixel_of(
    view: &ViewGeometry,
    camera: &Camera,
    rect_pixel: &Vector2<f64>,
) -> Option<Vector2<f64>> {
    let ray = Vector3::new(
        (rect_pixel.x - camera.cx) / camera.fx,
        (rect_pixel.y - camera.cy) / camera.fy,
        1.0,
    );
    let q = view.cam_from_rect * ray;
    let in_front = q.z > f64::EPSILON;
    if !in_front {
        return None;
    }
    let inv_z = 1.0 / q.z;
    let xn = Vector2::new(q.x * inv_z, q.y * inv_z);
    // Written so that NaN is refused.
    let seen = xn.norm_squared() <= view.max_radius2;
    if !seen {
        return None;
    }
    let pixel = view.source.normalized_to_pixel(&view.source.distort(&xn));
    (pixel.x.is_finite() && pixel.y.is_finite()).then_some(pixel)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::rigfile::Rig;
    use crate::sim::reef::{Reef, ReefParams};
    use crate::sim::render::{Scene, Scratch, Sensor, View as RenderedView, Water, render_view};
    use image::DynamicImage;
    use nalgebra::Translation3;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    fn calib(rig: &str) -> Calibration {
        Rig::load(rig).unwrap().calib
    }

    fn rectify(calib: &Calibration, cameras: &[usize]) -> Rectification {
        Rectification::new(calib, cameras, &RectifyParams::default()).unwrap()
    }

    /// Maps camera `b`'s coordinates into camera `a`'s.
    fn a_from_b(calib: &Calibration, a: usize, b: usize) -> Isometry3<f64> {
        calib.cameras[a].body_from_cam.inverse() * calib.cameras[b].body_from_cam
    }

    /// A rectified point's depth in the rectified reference frame.
    fn rect_depth(rect: &Rectification, p_in_cam0: &Vector3<f64>) -> f64 {
        let reference = rect.cameras()[0];
        (rect.rect_from_cam(reference).unwrap() * p_in_cam0).z
    }

    struct PairCheck {
        /// Largest |difference| of the coordinate that must agree, px.
        along_px: f64,
        /// Largest |disparity - f b / Z|, px.
        disparity_px: f64,
        /// Largest |cross-axis difference - (s / b) d|, px (vertical pairs).
        skew_px: f64,
        points: usize,
    }

    /// Random points 0.8-3 m in front of the reference camera, seen by it and by `other`,
    /// projected through the distorted cameras and rectified (test (a) of the issue).
    fn check_pair_with_random_points(
        calib: &Calibration,
        rect: &Rectification,
        other: usize,
        seed: u64,
    ) -> PairCheck {
        let reference = rect.cameras()[0];
        let pair = *rect.pair(other).unwrap();
        let f = rect.camera().fx;
        let cam0 = &calib.cameras[reference].camera;
        let cam1 = &calib.cameras[other].camera;
        let other_from_ref = a_from_b(calib, other, reference);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut check = PairCheck {
            along_px: 0.0,
            disparity_px: 0.0,
            skew_px: 0.0,
            points: 0,
        };
        for _ in 0..2000 {
            let pixel = Vector2::new(
                rng.random_range(0.0..f64::from(cam0.width) - 1.0),
                rng.random_range(0.0..f64::from(cam0.height) - 1.0),
            );
            let p0 = cam0.unproject(&pixel).unwrap() * rng.random_range(0.8..3.0);
            let Some(q1) = cam1.project(&(other_from_ref * Point3::from(p0)).coords) else {
                continue;
            };
            if !cam1.contains(&q1) {
                continue;
            }
            let q0 = cam0.project(&p0).unwrap();
            let r0 = rect.rectify_point(reference, &q0).unwrap();
            let r1 = rect.rectify_point(other, &q1).unwrap();
            let expected = f * pair.baseline_m / rect_depth(rect, &p0);
            let (along, disparity, cross) = match pair.orientation {
                PairOrientation::Vertical => (r0.x - r1.x, r0.y - r1.y, r0.x - r1.x),
                _ => (r0.y - r1.y, r0.x - r1.x, r0.y - r1.y),
            };
            let skew = pair.cross_offset_m / pair.baseline_m;
            check.skew_px = check.skew_px.max((cross - skew * disparity).abs());
            check.along_px = check.along_px.max(along.abs());
            check.disparity_px = check.disparity_px.max((disparity - expected).abs());
            check.points += 1;
        }
        check
    }

    #[test]
    fn trinocular_random_points_share_rows_with_cam1_and_columns_with_cam2() {
        let calib = calib("aquasensor-v1");
        let rect = rectify(&calib, &[0, 1, 2]);
        assert_eq!(rect.cameras(), vec![0, 1, 2]);
        let h = check_pair_with_random_points(&calib, &rect, 1, 1);
        let v = check_pair_with_random_points(&calib, &rect, 2, 2);
        let residual = rect.vertical_pair_residual_px().unwrap();
        eprintln!(
            "aquasensor-v1: f {:.3} px, c ({:.3}, {:.3}), pairs {:?}, vertical residual {residual:e} px; \
             0-1: rows {:e} px, disparity {:e} px ({} points); 0-2: columns {:e} px, disparity {:e} px ({} points)",
            rect.camera().fx,
            rect.camera().cx,
            rect.camera().cy,
            rect.pairs(),
            h.along_px,
            h.disparity_px,
            h.points,
            v.along_px,
            v.disparity_px,
            v.points
        );
        assert!(h.points > 1000 && v.points > 1000);
        assert!(h.along_px < 0.01 && h.disparity_px < 0.01);
        // The shipped L is perpendicular: the residual is rounding only.
        assert!(residual < 1e-9, "{residual}");
        assert!(v.along_px < 0.01 + residual && v.disparity_px < 0.01);
        // Both baselines are 10 cm, positive (cam1 right of cam0, cam2 below it).
        for pair in rect.pairs() {
            assert!((pair.baseline_m - 0.1).abs() < 1e-9, "{pair:?}");
            assert!(pair.cross_offset_m.abs() < 1e-12, "{pair:?}");
            assert!(pair.centre_in_rect_m.z.abs() < 1e-12, "{pair:?}");
        }
        assert_eq!(rect.baseline_m(0), Some(0.0));
        assert!((rect.baseline_m(2).unwrap() - 0.1).abs() < 1e-9);
        // Every rectified view shares the intrinsics: fx = fy, no distortion.
        let k = rect.camera();
        assert_eq!((k.fx, k.width, k.height), (k.fy, 640, 480));
        assert_eq!(k.dist, Distortion::default());
    }

    #[test]
    fn partners_are_identified_from_the_extrinsics_not_the_order() {
        let calib = calib("aquasensor-v1");
        let a = rectify(&calib, &[0, 1, 2]);
        let b = rectify(&calib, &[0, 2, 1]);
        assert_eq!(b.cameras(), vec![0, 1, 2]);
        assert_eq!(a.pairs(), b.pairs());
        assert_eq!(a.camera(), b.camera());
        assert_eq!(b.orientation(1), Some(PairOrientation::Horizontal));
        assert_eq!(b.orientation(2), Some(PairOrientation::Vertical));
        assert_eq!(b.orientation(0), None);
        // Renamed and swapped cameras: still classified by where they sit.
        let mut swapped = calib.clone();
        swapped.cameras.swap(1, 2);
        swapped.cameras[1].camera.name = "cam1".into();
        swapped.cameras[2].camera.name = "cam2".into();
        let c = rectify(&swapped, &[0, 1, 2]);
        assert_eq!(c.orientation(1), Some(PairOrientation::Vertical));
        assert_eq!(c.cameras(), vec![0, 2, 1]);
    }

    #[test]
    fn common_rotation_follows_the_baselines_and_the_reference_axes() {
        let calib = calib("aquasensor-v1");
        let rect = rectify(&calib, &[0, 1, 2]);
        let body_from_cam0 = calib.cameras[0].body_from_cam;
        let rect_from_body = rect.rect_from_body();
        let centre = |i: usize| calib.cameras[i].body_from_cam.translation.vector;
        let x = rect_from_body * (centre(1) - centre(0)).normalize();
        let y = rect_from_body * (centre(2) - centre(0)).normalize();
        assert!((x - Vector3::x()).norm() < 1e-12, "{x:?}");
        assert!((y - Vector3::y()).norm() < 1e-12, "{y:?}");
        let rect_from_cam0 = rect.rect_from_cam(0).unwrap();
        // The shipped baselines lie exactly along cam0's x and y axes: rect is cam0.
        assert!(rect_from_cam0.angle() < 1e-9, "{}", rect_from_cam0.angle());
        for i in 0..3 {
            let turn = rect.rect_from_cam(i).unwrap().angle().to_degrees();
            assert!(turn < 1.0, "camera {i} turns by {turn} degrees");
            let pose = rect.body_from_rect(i).unwrap();
            assert!((pose.translation.vector - centre(i)).norm() < 1e-15);
            assert!(pose.rotation.angle_to(&rect_from_body.inverse()) < 1e-12);
        }
        assert!(
            (rect_from_cam0 * body_from_cam0.rotation.inverse()).angle_to(&rect_from_body) < 1e-12
        );
    }

    #[test]
    fn non_perpendicular_l_reports_its_vertical_residual() {
        let mut calib = calib("aquasensor-v1");
        // Move cam2 by 1 cm along cam0's x axis: s = 0.01 m, b_v = 0.1 m.
        let x_cam0_in_body = calib.cameras[0].body_from_cam.rotation * Vector3::x();
        calib.cameras[2].body_from_cam.translation.vector += x_cam0_in_body * 0.01;
        let rect = rectify(&calib, &[0, 1, 2]);
        let pair = *rect.pair(2).unwrap();
        assert!((pair.cross_offset_m - 0.01).abs() < 1e-9, "{pair:?}");
        assert!((pair.baseline_m - 0.1).abs() < 1e-9, "{pair:?}");
        let residual = rect.vertical_pair_residual_px().unwrap();
        assert!((residual - 480.0 * 0.1).abs() < 1e-6, "{residual}");
        let v = check_pair_with_random_points(&calib, &rect, 2, 3);
        // Columns now differ by (s / b_v) d exactly, up to 48 px.
        assert!(
            v.skew_px < 0.01 && v.disparity_px < 0.01,
            "{} {}",
            v.skew_px,
            v.disparity_px
        );
        assert!(v.along_px > 1.0 && v.along_px <= residual, "{}", v.along_px);
        let h = check_pair_with_random_points(&calib, &rect, 1, 4);
        assert!(h.along_px < 0.01 && h.disparity_px < 0.01);
    }

    #[test]
    fn stereo_rigs_share_rows_and_a_vertical_pair_shares_columns() {
        for (rig, cameras) in [
            ("euroc", [0, 1]),
            ("aquasensor-v2", [0, 1]),
            ("aquasensor-v1", [0, 1]),
            ("aquasensor-v1", [0, 2]),
        ] {
            let calib = calib(rig);
            let rect = rectify(&calib, &cameras);
            let check = check_pair_with_random_points(&calib, &rect, cameras[1], 5);
            eprintln!(
                "{rig} {cameras:?}: f {:.3} px, {:?}, along {:e} px, disparity {:e} px ({} points)",
                rect.camera().fx,
                rect.pairs()[0],
                check.along_px,
                check.disparity_px,
                check.points
            );
            assert!(check.points > 500, "{rig}");
            assert!(
                check.along_px < 0.01 && check.disparity_px < 0.01,
                "{rig} {cameras:?}"
            );
            assert!(rect.pairs()[0].baseline_m > 0.0);
            assert!(rect.pairs()[0].cross_offset_m.abs() < 1e-12);
        }
        assert_eq!(
            rectify(&calib("aquasensor-v1"), &[0, 2]).orientation(2),
            Some(PairOrientation::Vertical)
        );
        assert_eq!(
            rectify(&calib("euroc"), &[0, 1]).vertical_pair_residual_px(),
            None
        );
    }

    #[test]
    fn a_partner_on_the_left_gets_a_negative_baseline_not_a_mirrored_image() {
        let calib = calib("euroc");
        let rect = rectify(&calib, &[1, 0]);
        let pair = rect.pairs()[0];
        assert_eq!(pair.orientation, PairOrientation::Horizontal);
        assert!(pair.baseline_m < -0.1, "{pair:?}");
        let check = check_pair_with_random_points(&calib, &rect, 0, 6);
        assert!(check.along_px < 0.01 && check.disparity_px < 0.01);
        // Not mirrored: the rectified reference looks like the original one.
        assert!(rect.rect_from_cam(1).unwrap().angle() < 0.1);
    }

    #[test]
    fn points_from_disparity_come_back_in_cam0() {
        let calib = calib("aquasensor-v1");
        let rect = rectify(&calib, &[0, 1, 2]);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..200 {
            let p = Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.4..0.4),
                rng.random_range(0.8..3.0),
            );
            for other in [1, 2] {
                let r0 = rect
                    .rectify_point(0, &calib.cameras[0].camera.project(&p).unwrap())
                    .unwrap();
                let p1 = (a_from_b(&calib, other, 0) * Point3::from(p)).coords;
                let r1 = rect
                    .rectify_point(other, &calib.cameras[other].camera.project(&p1).unwrap())
                    .unwrap();
                let d = if other == 1 { r0.x - r1.x } else { r0.y - r1.y };
                let back = rect.point_in_cam0(r0.x, r0.y, d, other).unwrap();
                assert!((back - p).norm() < 1e-9, "{p:?} -> {back:?}");
                let in_rect = rect.point_in_rect(r0.x, r0.y, d, other).unwrap();
                assert!((in_rect - rect.rect_from_cam(0).unwrap() * p).norm() < 1e-9);
            }
        }
        assert_eq!(rect.point_in_cam0(10.0, 10.0, 0.0, 1), None);
        assert_eq!(rect.point_in_cam0(10.0, 10.0, -3.0, 1), None);
        assert_eq!(rect.point_in_cam0(10.0, 10.0, f64::NAN, 1), None);
        assert_eq!(rect.point_in_cam0(10.0, 10.0, 3.0, 0), None);
        assert_eq!(rect.point_in_cam0(10.0, 10.0, 3.0, 7), None);
    }

    #[test]
    fn rectify_point_and_source_pixel_are_inverse() {
        for (rig, cameras) in [("euroc", vec![0, 1]), ("aquasensor-v1", vec![0, 1, 2])] {
            let calib = calib(rig);
            let rect = rectify(&calib, &cameras);
            for &cam in &cameras {
                for y in (0..rect.camera().height).step_by(31) {
                    for x in (0..rect.camera().width).step_by(29) {
                        let r = Vector2::new(f64::from(x), f64::from(y));
                        let s = rect.source_pixel(cam, &r).unwrap();
                        let back = rect.rectify_point(cam, &s).unwrap();
                        assert!(
                            (back - r).norm() < 1e-7,
                            "{rig} cam {cam}: {r:?} -> {s:?} -> {back:?}"
                        );
                    }
                }
            }
            assert_eq!(rect.source_pixel(5, &Vector2::zeros()), None);
            assert_eq!(rect.rectify_point(5, &Vector2::zeros()), None);
        }
    }

    #[test]
    fn alpha_zero_makes_every_rectified_pixel_valid_and_alpha_one_keeps_every_source_pixel() {
        for (rig, cameras) in [
            ("euroc", vec![0, 1]),
            ("aquasensor-v2", vec![0, 1]),
            ("aquasensor-v1", vec![0, 1, 2]),
        ] {
            let calib = calib(rig);
            let crop = rectify(&calib, &cameras);
            let keep = Rectification::new(
                &calib,
                &cameras,
                &RectifyParams {
                    alpha: 1.0,
                    size: None,
                },
            )
            .unwrap();
            let half = Rectification::new(
                &calib,
                &cameras,
                &RectifyParams {
                    alpha: 0.5,
                    size: None,
                },
            )
            .unwrap();
            let (f0, f1, fh) = (crop.camera().fx, keep.camera().fx, half.camera().fx);
            eprintln!(
                "{rig}: f alpha=0 {f0:.2}, alpha=0.5 {fh:.2}, alpha=1 {f1:.2}; source fx {}",
                calib.cameras[0].camera.fx
            );
            assert!(f0 > fh && fh > f1, "{rig}");
            for &cam in &cameras {
                let table = crop.table(cam).unwrap();
                assert_eq!(table.valid_fraction(), 1.0, "{rig} camera {cam} at alpha 0");
                assert!(
                    crop.valid_mask(cam)
                        .unwrap()
                        .pixels()
                        .all(|p| p.0[0] == 255)
                );
                // Every source border pixel lands inside the rectified image at alpha 1.
                let source = &calib.cameras[cam].camera;
                let k = keep.camera();
                let (w, h) = (
                    f64::from(source.width) - 1.0,
                    f64::from(source.height) - 1.0,
                );
                let border = (0..source.width)
                    .flat_map(|u| [(f64::from(u), 0.0), (f64::from(u), h)])
                    .chain(
                        (0..source.height).flat_map(|v| [(0.0, f64::from(v)), (w, f64::from(v))]),
                    );
                for (u, v) in border {
                    let r = keep.rectify_point(cam, &Vector2::new(u, v)).unwrap();
                    let inside = r.x > -1e-6
                        && r.x < f64::from(k.width) - 1.0 + 1e-6
                        && r.y > -1e-6
                        && r.y < f64::from(k.height) - 1.0 + 1e-6;
                    assert!(inside, "{rig} camera {cam}: ({u}, {v}) -> {r:?}");
                }
                assert!(keep.table(cam).unwrap().valid_fraction() < 1.0);
            }
        }
    }

    #[test]
    fn a_requested_size_scales_the_focal_length() {
        let calib = calib("aquasensor-v1");
        let full = rectify(&calib, &[0, 1, 2]);
        let half = Rectification::new(
            &calib,
            &[0, 1, 2],
            &RectifyParams {
                alpha: 0.0,
                size: Some((320, 240)),
            },
        )
        .unwrap();
        assert_eq!((half.camera().width, half.camera().height), (320, 240));
        let ratio = half.camera().fx / full.camera().fx;
        assert!((ratio - 319.0 / 639.0).abs() < 0.01, "{ratio}");
        assert_eq!(half.table(1).unwrap().valid_fraction(), 1.0);
    }

    fn noise_image(width: u32, height: u32, seed: u64) -> GrayImage {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let data = (0..width * height)
            .map(|_| rng.random_range(0..=255))
            .collect();
        GrayImage::from_raw(width, height, data).unwrap()
    }

    #[test]
    fn fast_remap_equals_the_f64_reference_within_one_gray_level() {
        for (rig, cameras, alpha) in [
            ("aquasensor-v1", vec![0, 1, 2], 0.0),
            ("euroc", vec![0, 1], 1.0),
        ] {
            let calib = calib(rig);
            let rect =
                Rectification::new(&calib, &cameras, &RectifyParams { alpha, size: None }).unwrap();
            for &cam in &cameras {
                let source = &calib.cameras[cam].camera;
                let src = noise_image(source.width, source.height, cam as u64);
                let fast = rect.remap(cam, &src).unwrap();
                let reference = rect.remap_reference(cam, &src).unwrap();
                let worst = fast
                    .as_raw()
                    .iter()
                    .zip(&reference)
                    .map(|(&a, &b)| (f64::from(a) - b).abs())
                    .fold(0.0, f64::max);
                assert!(
                    worst <= 1.0,
                    "{rig} camera {cam}: worst difference {worst} gray levels"
                );
                // Invalid pixels are 0 in both, and only there does the mask say so.
                let mask = rect.valid_mask(cam).unwrap();
                for ((m, &a), &b) in mask.as_raw().iter().zip(fast.as_raw()).zip(&reference) {
                    if *m == 0 {
                        assert_eq!((a, b), (0, 0.0));
                    }
                }
            }
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let v1 = calib("aquasensor-v1");
        let new = |calib: &Calibration, cameras: &[usize]| {
            Rectification::new(calib, cameras, &RectifyParams::default())
        };
        assert_eq!(
            new(&v1, &[0]).unwrap_err(),
            RectifyError::CameraCount { count: 1 }
        );
        assert_eq!(
            new(&v1, &[]).unwrap_err(),
            RectifyError::CameraCount { count: 0 }
        );
        assert_eq!(
            new(&v1, &[0, 1, 2, 0]).unwrap_err(),
            RectifyError::CameraCount { count: 4 }
        );
        assert_eq!(
            new(&v1, &[0, 3]).unwrap_err(),
            RectifyError::NoSuchCamera { index: 3, count: 3 }
        );
        assert_eq!(
            new(&v1, &[0, 1, 1]).unwrap_err(),
            RectifyError::DuplicateCamera { index: 1 }
        );
        // Coinciding centres.
        let mut same = v1.clone();
        same.cameras[1].body_from_cam.translation = same.cameras[0].body_from_cam.translation;
        let err = new(&same, &[0, 1]).unwrap_err();
        assert!(
            matches!(err, RectifyError::DegenerateBaseline { other: 1, baseline_m } if baseline_m < 1e-12),
            "{err}"
        );
        // cam1 in front of cam0.
        let mut axial = v1.clone();
        let z_cam0_in_body = axial.cameras[0].body_from_cam.rotation * Vector3::z();
        axial.cameras[1].body_from_cam.translation.vector =
            axial.cameras[0].body_from_cam.translation.vector + z_cam0_in_body * 0.1;
        let err = new(&axial, &[0, 1]).unwrap_err();
        assert!(
            matches!(err, RectifyError::AxialPair { other: 1, .. }),
            "{err}"
        );
        // Two horizontal partners.
        let mut two_h = v1.clone();
        let x_cam0_in_body = two_h.cameras[0].body_from_cam.rotation * Vector3::x();
        two_h.cameras[2].body_from_cam.translation.vector =
            two_h.cameras[0].body_from_cam.translation.vector - x_cam0_in_body * 0.1;
        assert_eq!(
            new(&two_h, &[0, 1, 2]).unwrap_err(),
            RectifyError::NotLShaped {
                orientations: [PairOrientation::Horizontal; 2]
            }
        );
        // A camera looking sideways.
        let mut sideways = v1.clone();
        sideways.cameras[1].body_from_cam.rotation *=
            UnitQuaternion::from_euler_angles(0.0, 1.2, 0.0);
        assert!(matches!(
            new(&sideways, &[0, 1]).unwrap_err(),
            RectifyError::AxisTilt { camera: 1, .. }
        ));
        // An L whose arms are 20 degrees apart.
        let mut skewed = v1.clone();
        let y_cam0_in_body = skewed.cameras[0].body_from_cam.rotation * Vector3::y();
        skewed.cameras[2].body_from_cam.translation.vector =
            skewed.cameras[0].body_from_cam.translation.vector
                + (x_cam0_in_body * 20_f64.to_radians().cos()
                    + y_cam0_in_body * 20_f64.to_radians().sin() * 1.5)
                    * 0.1;
        let err = new(&skewed, &[0, 1, 2]).unwrap_err();
        assert!(
            matches!(
                err,
                RectifyError::SkewedL { .. } | RectifyError::NotLShaped { .. }
            ),
            "{err}"
        );
        for alpha in [-0.1, 1.5, f64::NAN] {
            let err =
                Rectification::new(&v1, &[0, 1], &RectifyParams { alpha, size: None }).unwrap_err();
            assert!(
                matches!(err, RectifyError::BadParameter { what: "alpha", .. }),
                "{err}"
            );
        }
        let err = Rectification::new(
            &v1,
            &[0, 1],
            &RectifyParams {
                alpha: 0.0,
                size: Some((1, 100)),
            },
        )
        .unwrap_err();
        assert!(matches!(err, RectifyError::BadParameter { .. }), "{err}");
        let mut tiny = v1.clone();
        tiny.cameras[1].camera.width = 1;
        assert!(matches!(
            new(&tiny, &[0, 1]).unwrap_err(),
            RectifyError::BadCamera { camera: 1, .. }
        ));
        // Applying to the wrong image.
        let rect = new(&v1, &[0, 1]).unwrap();
        assert_eq!(
            rect.remap(2, &GrayImage::new(640, 480)).unwrap_err(),
            RectifyError::NotRectified { camera: 2 }
        );
        assert!(matches!(
            rect.remap(1, &GrayImage::new(320, 240)).unwrap_err(),
            RectifyError::Remap {
                camera: 1,
                source: RemapError::SourceSize { .. }
            }
        ));
        assert!(rect.remap_rgb(1, &RgbImage::new(640, 480)).is_ok());
        assert!(rect.remap_reference(1, &GrayImage::new(10, 10)).is_err());
    }

    #[test]
    fn params_default_and_reject_unknown_keys() {
        let params: RectifyParams = serde_json::from_str("{}").unwrap();
        assert_eq!(params, RectifyParams::default());
        let params: RectifyParams =
            serde_json::from_str(r#"{"alpha": 0.5, "size": [320, 240]}"#).unwrap();
        assert_eq!(
            params,
            RectifyParams {
                alpha: 0.5,
                size: Some((320, 240))
            }
        );
        assert!(serde_json::from_str::<RectifyParams>(r#"{"alpha": 0.5, "alpah": 1}"#).is_err());
    }

    // ---- Image level: rendered reef views (tests (b) and (c) of the issue). ----

    struct Rendered {
        views: Vec<RenderedView>,
        world_from_cam: Vec<Isometry3<f64>>,
    }

    /// Render a seeded reef from every camera of `calib` at one body pose, cam0 looking down
    /// from 1.5 m, tilted a little.
    fn render_rig(calib: &Calibration, cameras: &[usize], color: bool) -> Rendered {
        let reef = Reef::generate(
            (-2.5, 2.5),
            (-2.2, 2.2),
            &ReefParams::default(),
            &mut ChaCha8Rng::seed_from_u64(3),
        );
        let world_from_cam0 = Isometry3::from_parts(
            Translation3::new(0.1, -0.05, 1.5),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.08, -0.05, 0.3),
        );
        let world_from_body = world_from_cam0 * calib.cameras[cameras[0]].body_from_cam.inverse();
        let scene = Scene::reef_only(&reef, Water::clear(), world_from_cam0, 1.9);
        let sensor = Sensor::new(color, 1.0);
        let mut scratch = Scratch::new();
        let mut rendered = Rendered {
            views: Vec::new(),
            world_from_cam: Vec::new(),
        };
        for (k, &cam) in cameras.iter().enumerate() {
            let world_from_cam = world_from_body * calib.cameras[cam].body_from_cam;
            let view = render_view(
                &scene,
                &calib.cameras[cam].camera,
                &world_from_cam,
                &sensor,
                &mut scratch,
                &mut ChaCha8Rng::seed_from_u64(100 + k as u64),
            );
            rendered.views.push(view);
            rendered.world_from_cam.push(world_from_cam);
        }
        rendered
    }

    /// Bilinear depth of `view` at `p`, `None` near an edge of the surface or off the image.
    fn depth_at(view: &RenderedView, camera: &Camera, p: &Vector2<f64>) -> Option<f64> {
        let (x0, y0) = (p.x.floor(), p.y.floor());
        if x0 < 0.0
            || y0 < 0.0
            || x0 + 1.0 > f64::from(camera.width) - 1.0
            || y0 + 1.0 > f64::from(camera.height) - 1.0
        {
            return None;
        }
        let (x0, y0) = (x0 as usize, y0 as usize);
        let w = camera.width as usize;
        let d = |x: usize, y: usize| f64::from(view.depth_m[y * w + x]);
        let (a, b, c, e) = (d(x0, y0), d(x0 + 1, y0), d(x0, y0 + 1), d(x0 + 1, y0 + 1));
        let (lo, hi) = (a.min(b).min(c).min(e), a.max(b).max(c).max(e));
        if !hi.is_finite() || hi - lo > 0.01 {
            return None;
        }
        let (fx, fy) = (p.x - x0 as f64, p.y - y0 as f64);
        Some((a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + e * fx) * fy)
    }

    /// Surface points seen by the reference camera (true depth at pixel centres), checked to
    /// land on the same rectified row (horizontal) or column (vertical) in every partner that
    /// sees them unoccluded; returns the worst |difference| and the number of points.
    fn check_surface_points(
        calib: &Calibration,
        rect: &Rectification,
        rendered: &Rendered,
    ) -> Vec<(f64, f64, usize)> {
        let cameras = rect.cameras();
        let reference = cameras[0];
        let cam0 = &calib.cameras[reference].camera;
        let f = rect.camera().fx;
        let mut out = Vec::new();
        for (k, &other) in cameras.iter().enumerate().skip(1) {
            let pair = *rect.pair(other).unwrap();
            let cam = &calib.cameras[other].camera;
            let other_from_ref = rendered.world_from_cam[k].inverse() * rendered.world_from_cam[0];
            let (mut along, mut disparity, mut n) = (0.0_f64, 0.0_f64, 0);
            for v in (0..cam0.height).step_by(13) {
                for u in (0..cam0.width).step_by(11) {
                    let depth = f64::from(rendered.views[0].depth_m[(v * cam0.width + u) as usize]);
                    if !depth.is_finite() {
                        continue;
                    }
                    let q0 = Vector2::new(f64::from(u), f64::from(v));
                    let p0 = cam0.unproject(&q0).unwrap() * depth;
                    let p1 = (other_from_ref * Point3::from(p0)).coords;
                    let Some(q1) = cam.project(&p1).filter(|q| cam.contains(q)) else {
                        continue;
                    };
                    // Unoccluded in the partner: its own rendered depth agrees.
                    let seen = f64::from(
                        rendered.views[k].depth_m
                            [(q1.y.round() as u32 * cam.width + q1.x.round() as u32) as usize],
                    );
                    if (seen - p1.z).abs() > 0.01 {
                        continue;
                    }
                    let r0 = rect.rectify_point(reference, &q0).unwrap();
                    let r1 = rect.rectify_point(other, &q1).unwrap();
                    let expected = f * pair.baseline_m / rect_depth(rect, &p0);
                    let (a, d) = match pair.orientation {
                        PairOrientation::Vertical => (r0.x - r1.x, r0.y - r1.y),
                        _ => (r0.y - r1.y, r0.x - r1.x),
                    };
                    along = along.max(a.abs());
                    disparity = disparity.max((d - expected).abs());
                    n += 1;
                }
            }
            out.push((along, disparity, n));
        }
        out
    }

    /// Zero-mean SSD between a `2r+1` square of `a` at integer `(x, y)` and of `b` at
    /// `(x, y) - d dir` (bilinear), `None` where either leaves its valid region.
    fn zssd(
        a: &GrayImage,
        b: &GrayImage,
        x: u32,
        y: u32,
        d: f64,
        dir: &Vector2<f64>,
        r: i32,
    ) -> Option<f64> {
        let mut pa = Vec::new();
        let mut pb = Vec::new();
        for dy in -r..=r {
            for dx in -r..=r {
                let (xa, ya) = (x as i32 + dx, y as i32 + dy);
                if xa < 0 || ya < 0 || xa >= a.width() as i32 || ya >= a.height() as i32 {
                    return None;
                }
                pa.push(f64::from(a.get_pixel(xa as u32, ya as u32).0[0]));
                let q = Vector2::new(f64::from(xa), f64::from(ya)) - dir * d;
                pb.push(crate::stereo::remap::bilinear_reference(b, &q)?);
            }
        }
        let n = pa.len() as f64;
        let (ma, mb) = (pa.iter().sum::<f64>() / n, pb.iter().sum::<f64>() / n);
        Some(
            pa.iter()
                .zip(&pb)
                .map(|(p, q)| ((p - ma) - (q - mb)).powi(2))
                .sum(),
        )
    }

    /// Textured patches of the rectified reference image matched along the pair's epipolar line
    /// in the rectified partner (integer search ±3 px around the true disparity, then a
    /// parabola); returns |found - true| per patch.
    fn match_patches(
        calib: &Calibration,
        rect: &Rectification,
        rendered: &Rendered,
        rectified: &[GrayImage],
        k: usize,
    ) -> Vec<f64> {
        let cameras = rect.cameras();
        let (reference, other) = (cameras[0], cameras[k]);
        let pair = *rect.pair(other).unwrap();
        let skew = pair.cross_offset_m / pair.baseline_m;
        let dir = match pair.orientation {
            PairOrientation::Vertical => Vector2::new(skew, 1.0),
            _ => Vector2::new(1.0, skew),
        };
        let k_rect = rect.camera();
        let f = k_rect.fx;
        let cam0 = &calib.cameras[reference].camera;
        let cam0_from_rect = rect.rect_from_cam(reference).unwrap().inverse();
        // The true disparity at a rectified reference pixel, from the rendered depth.
        let true_disparity = |x: f64, y: f64| -> Option<f64> {
            let s = rect.source_pixel(reference, &Vector2::new(x, y))?;
            let z_cam0 = depth_at(&rendered.views[0], cam0, &s)?;
            let ray = cam0_from_rect * Vector3::new((x - k_rect.cx) / f, (y - k_rect.cy) / f, 1.0);
            Some(f * pair.baseline_m * ray.z / z_cam0)
        };
        let r = 6;
        let mut errors = Vec::new();
        for y in (20..k_rect.height - 20).step_by(17) {
            for x in (20..k_rect.width - 20).step_by(19) {
                let (xf, yf) = (f64::from(x), f64::from(y));
                let Some(d_true) = true_disparity(xf, yf) else {
                    continue;
                };
                // Smooth surface under the patch: the disparity varies by under 0.5 px.
                let corners = [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)]
                    .map(|(sx, sy)| true_disparity(xf + sx * f64::from(r), yf + sy * f64::from(r)));
                if corners
                    .iter()
                    .any(|c| c.is_none_or(|c| (c - d_true).abs() > 0.5))
                {
                    continue;
                }
                // Textured: a standard deviation of at least 6 gray levels.
                let patch: Vec<f64> = (-r..=r)
                    .flat_map(|dy| (-r..=r).map(move |dx| (dx, dy)))
                    .map(|(dx, dy)| {
                        f64::from(
                            rectified[0]
                                .get_pixel((x as i32 + dx) as u32, (y as i32 + dy) as u32)
                                .0[0],
                        )
                    })
                    .collect();
                let mean = patch.iter().sum::<f64>() / patch.len() as f64;
                let sd = (patch.iter().map(|p| (p - mean).powi(2)).sum::<f64>()
                    / patch.len() as f64)
                    .sqrt();
                if sd < 6.0 {
                    continue;
                }
                let d0 = d_true.round();
                let costs: Option<Vec<f64>> = (-4..=4)
                    .map(|j| {
                        zssd(
                            &rectified[0],
                            &rectified[k],
                            x,
                            y,
                            d0 + f64::from(j),
                            &dir,
                            r,
                        )
                    })
                    .collect();
                let Some(costs) = costs else { continue };
                let (best, _) = costs[1..costs.len() - 1].iter().enumerate().fold(
                    (0, f64::INFINITY),
                    |acc, (i, &c)| if c < acc.1 { (i + 1, c) } else { acc },
                );
                let (cm, c0, cp) = (costs[best - 1], costs[best], costs[best + 1]);
                let denom = cm - 2.0 * c0 + cp;
                let sub = if denom > 0.0 {
                    0.5 * (cm - cp) / denom
                } else {
                    0.0
                };
                let d_found = d0 + (best as f64 - 4.0) + sub;
                errors.push((d_found - d_true).abs());
            }
        }
        errors
    }

    fn summarise(errors: &mut [f64]) -> (f64, f64) {
        errors.sort_by(f64::total_cmp);
        (errors[errors.len() / 2], errors[errors.len() - 1])
    }

    #[test]
    fn rendered_trinocular_views_rectify_to_common_rows_and_columns() {
        let calib = calib("aquasensor-v1");
        let rect = rectify(&calib, &[0, 1, 2]);
        let rendered = render_rig(&calib, &[0, 1, 2], false);
        for (k, (along, disparity, n)) in check_surface_points(&calib, &rect, &rendered)
            .into_iter()
            .enumerate()
        {
            eprintln!(
                "aquasensor-v1 pair 0-{}: {n} surface points, along {along:e} px, disparity {disparity:e} px",
                k + 1
            );
            assert!(n > 500);
            assert!(
                along < 0.1 && disparity < 0.1,
                "pair 0-{}: {along} {disparity}",
                k + 1
            );
        }
        let rectified: Vec<GrayImage> = [0, 1, 2]
            .iter()
            .map(|&cam| {
                rect.remap(cam, &rendered.views[cam].image.to_luma8())
                    .unwrap()
            })
            .collect();
        for k in [1, 2] {
            let mut errors = match_patches(&calib, &rect, &rendered, &rectified, k);
            let (median, worst) = summarise(&mut errors);
            eprintln!(
                "aquasensor-v1 pair 0-{k}: {} patches, |d - f b / Z| median {median:.3} px, worst {worst:.3} px",
                errors.len()
            );
            assert!(errors.len() >= 30, "{}", errors.len());
            assert!(worst < 0.5, "pair 0-{k}: worst patch {worst} px");
            assert!(median < 0.15, "pair 0-{k}: median {median} px");
        }
    }

    #[test]
    fn rendered_stereo_views_rectify_to_common_rows() {
        for (rig, color) in [("euroc", false), ("aquasensor-v2", true)] {
            let calib = calib(rig);
            let rect = rectify(&calib, &[0, 1]);
            let rendered = render_rig(&calib, &[0, 1], color);
            let (along, disparity, n) = check_surface_points(&calib, &rect, &rendered)[0];
            eprintln!("{rig}: {n} surface points, along {along:e} px, disparity {disparity:e} px");
            assert!(n > 500 && along < 0.1 && disparity < 0.1, "{rig}");
            let rectified: Vec<GrayImage> = [0, 1]
                .iter()
                .map(|&cam| {
                    let image = &rendered.views[cam].image;
                    if color {
                        let rgb = rect.remap_rgb(cam, &image.to_rgb8()).unwrap();
                        DynamicImage::ImageRgb8(rgb).to_luma8()
                    } else {
                        rect.remap(cam, &image.to_luma8()).unwrap()
                    }
                })
                .collect();
            let mut errors = match_patches(&calib, &rect, &rendered, &rectified, 1);
            let (median, worst) = summarise(&mut errors);
            eprintln!(
                "{rig}: {} patches, |d - f b / Z| median {median:.3} px, worst {worst:.3} px",
                errors.len()
            );
            assert!(errors.len() >= 30, "{rig}: {}", errors.len());
            assert!(worst < 0.5, "{rig}: worst patch {worst} px");
            assert!(median < 0.15, "{rig}: median {median} px");
        }
    }

    /// The work the issue's timings covered (the trinocular rectification at 640x480, its gray
    /// and RGB remaps) in a one-thread pool and in a four-thread one (more threads than rows
    /// per chunk need not be cores): the tables and the images must be identical, as PRODUCT.md
    /// asks of parallel code, and the RGB remap must be the gray remap of each channel (the
    /// gray remap is checked against the f64 reference above). The timings themselves belong
    /// in `benches/stereo.rs`.
    #[test]
    fn rectification_and_remaps_do_not_depend_on_the_thread_count() {
        let calib = calib("aquasensor-v1");
        let cameras = [0, 1, 2];
        let planes: Vec<GrayImage> = (0..3).map(|c| noise_image(640, 480, 20 + c)).collect();
        let rgb = RgbImage::from_fn(640, 480, |x, y| {
            image::Rgb(std::array::from_fn(|c| planes[c].get_pixel(x, y).0[0]))
        });
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a thread pool");
            pool.install(|| {
                let rect = rectify(&calib, &cameras);
                let images: Vec<(Vec<GrayImage>, RgbImage)> = cameras
                    .iter()
                    .map(|&cam| {
                        let gray = planes.iter().map(|p| rect.remap(cam, p).unwrap()).collect();
                        (gray, rect.remap_rgb(cam, &rgb).unwrap())
                    })
                    .collect();
                (rect, images)
            })
        };
        let (one, one_images) = run(1);
        let (four, four_images) = run(4);
        assert!(
            one == four,
            "the rectification differs between 1 and 4 threads"
        );
        for (cam, ((gray, color), (gray4, color4))) in
            one_images.iter().zip(&four_images).enumerate()
        {
            assert!(
                gray == gray4 && color == color4,
                "camera {cam}: the remapped images differ between 1 and 4 threads"
            );
            // Every rectified pixel is valid at alpha 0, so every pixel is compared.
            assert_eq!(one.table(cam).unwrap().valid_fraction(), 1.0);
            for (c, plane) in gray.iter().enumerate() {
                let same = color
                    .pixels()
                    .zip(plane.pixels())
                    .filter(|(p, q)| p.0[c] == q.0[0])
                    .count();
                assert_eq!(same, 640 * 480, "camera {cam} channel {c}");
            }
            // Not a blank image: the noise comes through (mean near 127.5).
            let mean =
                gray[0].as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / (640.0 * 480.0);
            assert!((mean - 127.5).abs() < 5.0, "camera {cam}: mean {mean}");
        }
    }
}
