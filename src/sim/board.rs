//! Chessboard views for calibration: a flat board of known squares seen by a known camera
//! (pinhole + Brown-Conrady distortion, [`Camera`]) through water, lit by a lamp beside the
//! camera, blurred and noisy as a diver's in-water calibration views are. The true corner
//! pixels come with each view, so a calibration can be scored against the camera that made it.
//!
//! The board: `cols x rows` inner corners (OpenCV's `patternSize` order), so `(cols + 1) x
//! (rows + 1)` squares of `square_m`, inside a white margin of one square. Board frame: the
//! inner corner `(c, r)` at `(c * square_m, r * square_m, 0)`, z into the board (away from the
//! printed face, so that a board squarely facing a camera has the camera's axes); the square
//! left of and above corner (0, 0) is black.
//!
//! Each pixel is the mean of 4 x 4 rays through it (pixel centres at integer coordinates; a
//! pixel covers `x - 0.5 .. x + 0.5`), undistorted through the camera (the centre exactly,
//! the others by the distortion's local inverse Jacobian) and cut with the board's plane. Radiance, as the simulator's water model ([`super::render`]) has it, in one
//! gray channel (green): `L = albedo * E * exp(-2 eta d) + B * (1 - exp(-eta d))` with the
//! lamp's irradiance `E` falling off as `cos / d^2` from its position (beside the camera: the
//! light is uneven across the board), `d` the range; without water `L = albedo`. Then a
//! Gaussian blur (the port and the focus), and Gaussian noise in 8-bit levels, seeded.

use image::GrayImage;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use super::render::Water;
use crate::rig::Camera;

/// Rays per pixel along each axis.
const SUPERSAMPLE: usize = 4;
/// Albedo of the printed black and white, and of the surroundings.
const BLACK: f32 = 0.06;
const WHITE: f32 = 0.85;
/// The range at which the lamp's irradiance on a white square exposes it at [`WHITE`] (m).
const LAMP_REFERENCE_M: f64 = 0.6;

/// A chessboard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Board {
    /// Inner corners along a row.
    pub cols: usize,
    /// Inner corners along a column.
    pub rows: usize,
    pub square_m: f64,
}

impl Board {
    /// The inner corners in the board frame, row-major: `(c * square, r * square, 0)`.
    pub fn points(&self) -> Vec<Vector3<f64>> {
        (0..self.rows)
            .flat_map(|r| {
                (0..self.cols).map(move |c| {
                    Vector3::new(c as f64 * self.square_m, r as f64 * self.square_m, 0.0)
                })
            })
            .collect()
    }

    /// The printed albedo at `(x, y)` in the board frame; `None` off the board (margin
    /// included).
    fn albedo(&self, x: f64, y: f64) -> Option<f32> {
        let s = self.square_m;
        // Squares span -s .. cols * s (x) and -s .. rows * s (y); one square of margin.
        let (x0, x1) = (-2.0 * s, (self.cols as f64 + 1.0) * s);
        let (y0, y1) = (-2.0 * s, (self.rows as f64 + 1.0) * s);
        if !(x0..x1).contains(&x) || !(y0..y1).contains(&y) {
            return None;
        }
        let (i, j) = ((x / s).floor(), (y / s).floor());
        let in_squares = i >= -1.0 && j >= -1.0 && i < self.cols as f64 && j < self.rows as f64;
        if !in_squares {
            return Some(WHITE);
        }
        let black = (i + j).rem_euclid(2.0) == 0.0;
        Some(if black { BLACK } else { WHITE })
    }
}

/// How a view looks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardLook {
    /// The water between camera and board (`None`: air, even light).
    pub water: Option<Water>,
    /// The lamp in the camera frame (m); with water only.
    pub lamp_in_cam: Vector3<f64>,
    /// Gaussian blur (px).
    pub blur_sigma_px: f64,
    /// Gaussian noise (8-bit levels).
    pub noise_levels: f32,
    /// Albedo of what lies around the board.
    pub background: f32,
    pub seed: u64,
}

impl Default for BoardLook {
    /// Air, sharp, a little noise.
    fn default() -> Self {
        Self {
            water: None,
            lamp_in_cam: Vector3::new(0.15, -0.1, 0.0),
            blur_sigma_px: 0.0,
            noise_levels: 1.0,
            background: 0.35,
            seed: 1,
        }
    }
}

impl BoardLook {
    /// A diver's in-water view: turbid coastal water, the lamp 20 cm beside the camera, blur
    /// of 1.2 px and noise of 3 levels.
    pub fn underwater(seed: u64) -> Self {
        Self {
            water: Some(Water::turbid()),
            lamp_in_cam: Vector3::new(0.2, -0.1, 0.0),
            blur_sigma_px: 1.2,
            noise_levels: 3.0,
            background: 0.25,
            seed,
        }
    }
}

/// One synchronised capture of a board by every camera of a rig.
#[derive(Debug, Clone)]
pub struct BoardCapture {
    /// `body_from_board`.
    pub body_from_board: Isometry3<f64>,
    /// Each camera's view, in the calibration's order.
    pub images: Vec<GrayImage>,
    /// Each camera's true corners ([`true_corners`]).
    pub corners: Vec<Vec<Option<Vector2<f64>>>>,
}

/// `n` captures of `board` by every camera of `calib`, as a diver holds a board in front of
/// the rig: the board's centre 0.6-1.1 m in front of cam0, tilted up to 35 degrees about each
/// axis in its plane and turned up to 25 degrees in it, mostly in view; every fourth capture
/// pushed towards an image border so that the board is cut by it in some cameras. Poses and
/// noise seeded by `seed`.
pub fn board_captures(
    calib: &crate::rig::Calibration,
    board: &Board,
    n: usize,
    look: &BoardLook,
    seed: u64,
) -> Vec<BoardCapture> {
    (0..n)
        .filter_map(|i| board_capture(calib, board, i, look, seed))
        .collect()
}

/// Capture `i` of [`board_captures`] alone (the same images: each capture has its own seed);
/// `None` for a calibration without cameras.
pub fn board_capture(
    calib: &crate::rig::Calibration,
    board: &Board,
    i: usize,
    look: &BoardLook,
    seed: u64,
) -> Option<BoardCapture> {
    use rand::RngExt;
    let cam0 = calib.cameras.first()?;
    let mut rng =
        rand::rngs::ChaCha8Rng::seed_from_u64(super::noise::hash(seed, &[0xb0a2d, i as u64]));
    let centre = Vector3::new(
        (board.cols as f64 - 1.0) * board.square_m / 2.0,
        (board.rows as f64 - 1.0) * board.square_m / 2.0,
        0.0,
    );
    let d = rng.random_range(0.6..1.1);
    let reach = if i % 4 == 3 { 0.35 } else { 0.12 };
    let (ux, uy) = (
        rng.random_range(-reach..reach),
        rng.random_range(-reach..reach),
    );
    let tilt = 35f64.to_radians();
    let rotation = UnitQuaternion::from_euler_angles(
        rng.random_range(-tilt..tilt),
        rng.random_range(-tilt..tilt),
        rng.random_range(-25f64.to_radians()..25f64.to_radians()),
    );
    let cam0_from_board = Isometry3::from_parts(
        Translation3::from(Vector3::new(ux * d, uy * d, d) - rotation * centre),
        rotation,
    );
    let body_from_board = cam0.body_from_cam * cam0_from_board;
    let (images, corners) = calib
        .cameras
        .iter()
        .enumerate()
        .map(|(k, c)| {
            let cam_from_board = c.body_from_cam.inverse() * body_from_board;
            let look = BoardLook {
                seed: super::noise::hash(look.seed ^ seed, &[i as u64, k as u64]),
                ..*look
            };
            (
                render_board(board, &c.camera, &cam_from_board, &look),
                true_corners(board, &c.camera, &cam_from_board),
            )
        })
        .unzip();
    Some(BoardCapture {
        body_from_board,
        images,
        corners,
    })
}

/// The true pixel of every inner corner, row-major as [`Board::points`]; `None` where the
/// corner is behind the camera or outside the image.
pub fn true_corners(
    board: &Board,
    camera: &Camera,
    cam_from_board: &Isometry3<f64>,
) -> Vec<Option<Vector2<f64>>> {
    let (w, h) = (f64::from(camera.width), f64::from(camera.height));
    board
        .points()
        .iter()
        .map(|p| {
            camera
                .project(&(cam_from_board * Point3::from(*p)).coords)
                .filter(|q| q.x >= -0.5 && q.y >= -0.5 && q.x < w - 0.5 && q.y < h - 0.5)
        })
        .collect()
}

/// Render the board as `camera` sees it from `cam_from_board`.
pub fn render_board(
    board: &Board,
    camera: &Camera,
    cam_from_board: &Isometry3<f64>,
    look: &BoardLook,
) -> GrayImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let board_from_cam = cam_from_board.inverse();
    // The board's plane in the camera frame: n . p = n . t.
    let normal = cam_from_board.rotation * Vector3::z();
    let offset = normal.dot(&cam_from_board.translation.vector);
    let radiance = |ray: &Vector3<f64>| -> f32 {
        let denom = normal.dot(ray);
        let s = if denom.abs() > 1e-12 {
            offset / denom
        } else {
            -1.0
        };
        let hit = ray * s;
        let on_board = (s > 0.0)
            .then(|| {
                let b = board_from_cam * Point3::from(hit);
                board.albedo(b.x, b.y)
            })
            .flatten();
        let Some(water) = look.water else {
            return on_board.unwrap_or(look.background);
        };
        let eta = f64::from(water.eta_per_m[1]);
        let veil = water.backscatter[1];
        // What lies around the board is far away: the veil alone, dimmed albedo.
        let (albedo, d, surface) = match on_board {
            Some(a) => (a, hit.norm(), Some(hit)),
            None => (look.background, 3.0, None),
        };
        let lit = surface.map_or(0.05, |p| {
            let to_lamp = look.lamp_in_cam - p;
            let r = to_lamp.norm().max(1e-3);
            let cos = (normal.dot(&to_lamp) / r).abs();
            cos * (LAMP_REFERENCE_M / r).powi(2)
        });
        let direct = f64::from(albedo) * lit * (-2.0 * eta * (d - LAMP_REFERENCE_M)).exp();
        (direct as f32) + veil * (1.0 - (-eta * d).exp() as f32)
    };
    // One undistortion per pixel; its sub-pixel rays follow the distortion's local inverse
    // Jacobian (the second-order error over half a pixel is far below the noise).
    let scale = nalgebra::Matrix2::new(1.0 / camera.fx, 0.0, 0.0, 1.0 / camera.fy);
    let mut values = vec![0f32; w * h];
    values.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, v) in row.iter_mut().enumerate() {
            let centre = Vector2::new(x as f64, y as f64);
            // Beyond the distortion's fold the pixel sees nothing of the board.
            let Some((xn, step)) = camera.unproject(&centre).ok().and_then(|ray| {
                let xn = Vector2::new(ray.x, ray.y);
                let step = camera.distort_jacobian(&xn).try_inverse()? * scale;
                Some((xn, step))
            }) else {
                *v = look.background;
                continue;
            };
            let mut sum = 0.0;
            for sy in 0..SUPERSAMPLE {
                for sx in 0..SUPERSAMPLE {
                    let delta = Vector2::new(
                        (sx as f64 + 0.5) / SUPERSAMPLE as f64 - 0.5,
                        (sy as f64 + 0.5) / SUPERSAMPLE as f64 - 0.5,
                    );
                    let q = xn + step * delta;
                    sum += radiance(&Vector3::new(q.x, q.y, 1.0));
                }
            }
            *v = sum / (SUPERSAMPLE * SUPERSAMPLE) as f32;
        }
    });
    if look.blur_sigma_px > 0.0 {
        values = gaussian_blur(&values, w, h, look.blur_sigma_px);
    }
    let mut rng = rand::rngs::ChaCha8Rng::seed_from_u64(look.seed);
    let mut image = GrayImage::new(camera.width, camera.height);
    for (p, v) in image.pixels_mut().zip(&values) {
        let noise: f32 = StandardNormal.sample(&mut rng);
        let level = v * 255.0 + noise * look.noise_levels;
        p.0[0] = level.round().clamp(0.0, 255.0) as u8;
    }
    image
}

/// Separable Gaussian blur with clamped borders.
fn gaussian_blur(values: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32)
        .collect();
    let total: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / total).collect();
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    let mut tmp = vec![0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, out) in row.iter_mut().enumerate() {
            *out = kernel
                .iter()
                .enumerate()
                .map(|(k, c)| c * values[y * w + clamp(x as isize + k as isize - radius, w)])
                .sum();
        }
    });
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            *o = kernel
                .iter()
                .enumerate()
                .map(|(k, c)| c * tmp[clamp(y as isize + k as isize - radius, h) * w + x])
                .sum();
        }
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Distortion;

    fn camera() -> Camera {
        Camera {
            name: "cam0".into(),
            width: 320,
            height: 240,
            fx: 268.0,
            fy: 268.0,
            cx: 171.0,
            cy: 117.5,
            dist: Distortion {
                k1: -0.26,
                k2: -0.05,
                p1: 0.0018,
                p2: -0.0003,
                k3: 0.25,
            },
        }
    }

    const BOARD: Board = Board {
        cols: 9,
        rows: 6,
        square_m: 0.025,
    };

    /// The board's centre 0.5 m in front of the camera, turned by `tilt` about x.
    fn pose(tilt_deg: f64) -> Isometry3<f64> {
        let centre = Vector3::new(4.0 * 0.025, 2.5 * 0.025, 0.0);
        let rotation = UnitQuaternion::from_euler_angles(tilt_deg.to_radians(), 0.0, 0.0);
        Isometry3::from_parts(
            Translation3::from(Vector3::new(0.0, 0.0, 0.5) - rotation * centre),
            rotation,
        )
    }

    #[test]
    fn the_corner_between_two_black_squares_sits_where_the_camera_projects_it() {
        let cam = camera();
        let look = BoardLook {
            noise_levels: 0.0,
            ..BoardLook::default()
        };
        let img = render_board(&BOARD, &cam, &pose(20.0), &look);
        let corners = true_corners(&BOARD, &cam, &pose(20.0));
        assert!(corners.iter().all(Option::is_some));
        // Around each inner corner: dark up-left and down-right, light in the other two
        // quadrants (the square above-left of corner (0, 0) is black, colours alternate).
        for (k, c) in corners.iter().enumerate() {
            let c = c.unwrap();
            let (col, row) = (k % BOARD.cols, k / BOARD.cols);
            let at = |dx: f64, dy: f64| {
                f32::from(
                    img.get_pixel((c.x + dx).round() as u32, (c.y + dy).round() as u32)
                        .0[0],
                )
            };
            let d = 3.0;
            let (ul, ur, dl, dr) = (at(-d, -d), at(d, -d), at(-d, d), at(d, d));
            let parity_black = (col + row) % 2 == 0;
            let (dark, light) = if parity_black {
                (ul.max(dr), ur.min(dl))
            } else {
                (ur.max(dl), ul.min(dr))
            };
            assert!(
                light - dark > 100.0,
                "corner {col},{row}: {ul} {ur} {dl} {dr}"
            );
        }
        // Deterministic.
        assert_eq!(img, render_board(&BOARD, &cam, &pose(20.0), &look));
    }

    #[test]
    fn water_dims_the_far_side_and_veils_the_black() {
        let cam = camera();
        let air = render_board(&BOARD, &cam, &pose(40.0), &BoardLook::default());
        let wet = render_board(&BOARD, &cam, &pose(40.0), &BoardLook::underwater(3));
        let mean = |img: &GrayImage| {
            img.pixels().map(|p| f64::from(p.0[0])).sum::<f64>() / img.len() as f64
        };
        assert!((mean(&air) - mean(&wet)).abs() > 1.0);
        // The contrast between a black and a white square drops in water.
        let corners = true_corners(&BOARD, &cam, &pose(40.0));
        let c = corners[BOARD.cols * 3 + 4].unwrap();
        let contrast = |img: &GrayImage| {
            let at = |dx: f64, dy: f64| {
                f64::from(
                    img.get_pixel((c.x + dx).round() as u32, (c.y + dy).round() as u32)
                        .0[0],
                )
            };
            (at(4.0, -4.0) - at(-4.0, -4.0)).abs()
        };
        assert!(
            contrast(&wet) < 0.8 * contrast(&air),
            "{} {}",
            contrast(&wet),
            contrast(&air)
        );
    }

    #[test]
    fn captures_see_the_board_in_every_camera_and_some_cut_by_a_border() {
        let rig = crate::rig::rigfile::Rig::load("aquasensor-v1").unwrap();
        let board = Board {
            cols: 9,
            rows: 6,
            square_m: 0.05,
        };
        let captures = board_captures(&rig.calib, &board, 4, &BoardLook::default(), 4);
        assert_eq!(captures.len(), 4);
        let mut cut = 0;
        for c in &captures {
            assert_eq!(c.images.len(), 3);
            for corners in &c.corners {
                let seen = corners.iter().filter(|p| p.is_some()).count();
                assert!(seen > 0);
                cut += usize::from(seen < corners.len());
            }
        }
        assert!(cut > 0, "no board cut by a border");
        let again = board_captures(&rig.calib, &board, 4, &BoardLook::default(), 4);
        assert_eq!(captures[3].images, again[3].images);
    }

    #[test]
    fn corners_outside_the_image_are_none() {
        let cam = camera();
        let shifted = Isometry3::from_parts(
            Translation3::new(0.25, 0.0, 0.0),
            UnitQuaternion::identity(),
        ) * pose(0.0);
        let corners = true_corners(&BOARD, &cam, &shifted);
        let seen = corners.iter().filter(|c| c.is_some()).count();
        assert!(seen > 0 && seen < corners.len(), "{seen}");
    }
}
