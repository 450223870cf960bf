//! Finding a frame again in a map: a keyframe's points tracked by KLT into the frame, then PnP.
//!
//! KLT needs a guess of where each point went. Two sources, tried in turn:
//! 1. the predicted pose (constant velocity, the gyro's rotation), which places each map
//!    point directly: right after a short loss;
//! 2. the coarse registration of the keyframe's image against the frame
//!    ([`crate::track::register`], the rotation between them taken out first): after a long
//!    loss, when the prediction has drifted, or against a map given up earlier, for which there
//!    is no prediction at all.
//!
//! Either guess only starts a first round: its PnP (a few inliers suffice) places the guesses of
//! a second round, whose PnP with at least [`MonoParams::reloc_min_inliers`] inliers gives the
//! pose.

use image::GrayImage;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector2, Vector3};
use rand::rngs::ChaCha8Rng;

use super::MonoParams;
use super::map::MonoMap;
use crate::geometry::pnp::{PnpCorrespondence, PnpFit, PnpParams, ransac_pnp};
use crate::rig::Camera;
use crate::track::klt::{KltParams, Pyramid, track};
use crate::track::register::{RegisterParams, register_tiles};

/// Inliers the first round needs (its pose only places the second round's guesses).
const FIRST_ROUND_INLIERS: usize = 12;
/// The registration's tiles (columns, rows) and how far each tile's shift may be from the
/// whole image's (pixels of the pyramid's top level).
const REGISTRATION_TILES: (usize, usize) = (4, 3);
const REGISTRATION_TILE_RADIUS: isize = 8;

/// A keyframe as relocalisation needs it: its time and pose, its image, and where its tracks
/// with a live map point were (pixel, point).
#[derive(Debug, Clone)]
pub(super) struct KeyframeView {
    pub t_ns: i64,
    pub cam_from_world: Isometry3<f64>,
    pub image: GrayImage,
    pub seen: Vec<(Vector2<f64>, usize)>,
}

/// Tracks found again in a frame: `(pixel, normalised, map point)` each.
pub(super) type FoundTracks = Vec<(Vector2<f64>, Vector2<f64>, usize)>;

/// Where the first round's guesses come from.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hints {
    /// The predicted `cam_from_world` of the frame, where there is one.
    pub predicted: Option<Isometry3<f64>>,
    /// The rotation `cam_frame_from_cam_keyframe` (the gyro's, or the prediction's), for the
    /// registration; the identity is assumed without it.
    pub frame_from_keyframe: Option<UnitQuaternion<f64>>,
}

/// What the search needs: the camera, the parameters, the map and one of its keyframes.
pub(super) struct Lookup<'a> {
    pub camera: &'a Camera,
    pub params: &'a MonoParams,
    pub map: &'a MonoMap,
    pub view: &'a KeyframeView,
}

impl Lookup<'_> {
    /// The frame `next` found in the map: the PnP fit and, one for one with its inliers, the
    /// tracks (module docs). `None` when neither guess leads to a pose.
    pub fn find(
        &self,
        next: &Pyramid,
        hints: &Hints,
        rng: &mut ChaCha8Rng,
    ) -> Option<(PnpFit, FoundTracks)> {
        let seen: Vec<(Vector2<f64>, usize)> = self
            .view
            .seen
            .iter()
            .copied()
            .filter(|(_, p)| !self.map.points[*p].bad)
            .collect();
        if seen.is_empty() {
            return None;
        }
        let kf = Pyramid::new(&self.view.image, self.params.klt.levels);
        let rough = PnpParams {
            min_inliers: FIRST_ROUND_INLIERS,
            ..self.params.pnp
        };
        let first_pose = |guesses: &[Option<Vector2<f64>>], rng: &mut ChaCha8Rng| {
            let (_, correspondences) = self.track(&kf, next, &seen, guesses);
            ransac_pnp(&correspondences, &rough, rng)
                .ok()
                .map(|f| f.cam_from_world)
        };
        let predicted = hints
            .predicted
            .and_then(|pose| first_pose(&self.guesses_from_pose(&seen, &pose), rng));
        let pose = predicted.or_else(|| {
            let guesses = self.registered_guesses(&kf, next, &seen, hints)?;
            first_pose(&guesses, rng)
        })?;
        let (tracks, correspondences) =
            self.track(&kf, next, &seen, &self.guesses_from_pose(&seen, &pose));
        let params = PnpParams {
            min_inliers: self.params.reloc_min_inliers,
            ..self.params.pnp
        };
        let fit = ransac_pnp(&correspondences, &params, rng).ok()?;
        let kept: FoundTracks = tracks
            .into_iter()
            .zip(&fit.inliers)
            .filter_map(|(t, &inlier)| inlier.then_some(t))
            .collect();
        Some((
            PnpFit {
                inlier_count: kept.len(),
                inliers: vec![true; kept.len()],
                ..fit
            },
            kept,
        ))
    }

    /// Each point's displacement from the keyframe to where `cam_from_world` projects it.
    fn guesses_from_pose(
        &self,
        seen: &[(Vector2<f64>, usize)],
        cam_from_world: &Isometry3<f64>,
    ) -> Vec<Option<Vector2<f64>>> {
        seen.iter()
            .map(|(pixel, p)| {
                let q = cam_from_world * Point3::from(self.map.points[*p].p_in_world);
                self.camera.project(&q.coords).map(|at| at - pixel)
            })
            .collect()
    }

    /// Each point's displacement from the registration of the keyframe's image against `next`
    /// at the pyramids' top level: the keyframe's pixel turned by the rotation, then shifted.
    fn registered_guesses(
        &self,
        kf: &Pyramid,
        next: &Pyramid,
        seen: &[(Vector2<f64>, usize)],
        hints: &Hints,
    ) -> Option<Vec<Option<Vector2<f64>>>> {
        let rotation = hints.frame_from_keyframe.unwrap_or_default();
        let camera = self.camera;
        // A pixel of one view to the other's, through the rotation `a_from_b`.
        let turn = |pixel: Vector2<f64>, a_from_b: &UnitQuaternion<f64>| {
            let ray = camera.unproject(&pixel).ok()?;
            camera.project(&(a_from_b * ray))
        };
        let (reference, scale) = kf.top();
        let (current, _) = next.top();
        let keyframe_from_frame = rotation.inverse();
        let warp = |x: f64, y: f64| {
            turn(Vector2::new(x, y) * scale, &keyframe_from_frame)
                .map(|p| (p.x / scale, p.y / scale))
        };
        let shifts = register_tiles(
            reference,
            current,
            &warp,
            &RegisterParams::default(),
            REGISTRATION_TILES,
            REGISTRATION_TILE_RADIUS,
        );
        let shifts = shifts?;
        Some(
            seen.iter()
                .map(|(pixel, _)| {
                    let at = turn(*pixel, &rotation)?;
                    let global = shifts.global;
                    let local = shifts.at(at.x / scale + global.dx, at.y / scale + global.dy);
                    Some(at + Vector2::new(local.dx, local.dy) * scale - pixel)
                })
                .collect(),
        )
    }

    /// The keyframe's points `seen` tracked by KLT from `kf` into `next` from `guesses` (points
    /// without one are left out): `(pixel, normalised, point)` and the PnP correspondences.
    fn track(
        &self,
        kf: &Pyramid,
        next: &Pyramid,
        seen: &[(Vector2<f64>, usize)],
        guesses: &[Option<Vector2<f64>>],
    ) -> (FoundTracks, Vec<PnpCorrespondence>) {
        let mut points: Vec<(u64, Vector2<f64>)> = Vec::with_capacity(seen.len());
        let mut displacements: Vec<Vector2<f64>> = Vec::with_capacity(seen.len());
        for (i, ((pixel, _), g)) in seen.iter().zip(guesses).enumerate() {
            if let Some(g) = g {
                points.push((i as u64, *pixel));
                displacements.push(*g);
            }
        }
        // Across the seconds of a loss the lamp lights a point differently: the window's gain
        // and offset are fitted.
        let klt = KltParams {
            compensate_brightness: true,
            ..self.params.klt
        };
        let found = track(kf, next, &points, Some(&displacements), &klt);
        let mut tracks = Vec::new();
        let mut correspondences = Vec::new();
        for t in &found {
            let point = seen[t.id as usize].1;
            let Ok(ray) = self.camera.unproject(&t.to) else {
                continue;
            };
            let normalized = Vector2::new(ray.x, ray.y);
            correspondences.push(PnpCorrespondence {
                p_in_world: self.map.points[point].p_in_world,
                observed: normalized,
            });
            tracks.push((t.to, normalized, point));
        }
        (tracks, correspondences)
    }
}

/// The scale between two maps seen in one frame: the median, over the frame's points found in
/// the `old` map that have a point of the `new` map within `radius_px` in the image, of the
/// ratio of their depths (old over new); the ratio of the median depths when fewer than
/// `min_pairs` such neighbours are found. `old` and `new` are `(pixel, depth)`; `None` without
/// positive depths.
pub(super) fn depth_ratio(
    old: &[(Vector2<f64>, f64)],
    new: &[(Vector2<f64>, f64)],
    radius_px: f64,
    min_pairs: usize,
) -> Option<f64> {
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (!v.is_empty()).then(|| v[v.len() / 2])
    };
    let old: Vec<_> = old.iter().filter(|o| o.1 > 0.0).collect();
    let new: Vec<_> = new.iter().filter(|n| n.1 > 0.0).collect();
    let ratios: Vec<f64> = old
        .iter()
        .filter_map(|(u, z_old)| {
            let (d, z_new) = new
                .iter()
                .map(|(v, z)| ((u - v).norm(), *z))
                .min_by(|a, b| a.0.total_cmp(&b.0))?;
            (d <= radius_px).then(|| z_old / z_new)
        })
        .collect();
    if ratios.len() >= min_pairs {
        return median(ratios);
    }
    let (a, b) = (
        median(old.iter().map(|o| o.1).collect())?,
        median(new.iter().map(|n| n.1).collect())?,
    );
    Some(a / b)
}

/// The depth of `p_in_world` in the camera at `cam_from_world`.
pub(super) fn depth(cam_from_world: &Isometry3<f64>, p_in_world: &Vector3<f64>) -> f64 {
    (cam_from_world * Point3::from(*p_in_world)).z
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_depth_ratio_pairs_neighbours_and_falls_back_on_medians() {
        let old: Vec<(Vector2<f64>, f64)> = (0..20)
            .map(|i| {
                (
                    Vector2::new(10.0 * f64::from(i), 0.0),
                    1.0 + 0.1 * f64::from(i),
                )
            })
            .collect();
        // The new map's points 3 px beside the old ones, at a quarter of their depth.
        let new: Vec<(Vector2<f64>, f64)> = old
            .iter()
            .map(|(u, z)| (u + Vector2::new(0.0, 3.0), z / 4.0))
            .collect();
        let r = depth_ratio(&old, &new, 5.0, 10).unwrap();
        assert!((r - 4.0).abs() < 1e-12, "{r}");
        // Too far apart to pair: the medians.
        let r = depth_ratio(&old, &new, 1.0, 10).unwrap();
        assert!((r - 4.0).abs() < 1e-12, "{r}");
        assert_eq!(depth_ratio(&old, &[], 5.0, 10), None);
    }
}
