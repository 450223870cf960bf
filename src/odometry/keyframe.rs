//! Keyframes: the frame that tracks and motions are measured from, where its features are
//! expected in the next frame (the KLT guesses, moved by the predicted motion), when it must be
//! replaced, and taking a new one.

use image::GrayImage;
use nalgebra::{Isometry3, Vector2, Vector3};
use rayon::prelude::*;

use super::front_end::disparity_at;
use super::stereo::StereoOdometry;
use crate::stereo::DisparityMap;
use crate::stereo::compute_disparity_multi;
use crate::stereo::disparity::Partner;
use crate::track::features::{FeatureParams, good_features};
use crate::track::klt::{PointTemplates, Pyramid, Track, templates, track_with};

/// A pair's own disparity further than this from the multi-baseline one (in the first pair's
/// px) is a mismatch of that pair, not a measurement.
const MAX_PARTNER_GAP_PX: f64 = 1.0;

/// Features tried with each set of KLT guesses before the frame's tracking.
const PROBE_FEATURES: usize = 48;

/// The frame that tracks and motions are measured from.
pub(super) struct Keyframe {
    pub(super) t_ns: i64,
    pub(super) pyramid: Pyramid,
    /// Each feature's KLT templates in `pyramid`, computed once for every frame tracked from it.
    pub(super) templates: Vec<PointTemplates>,
    pub(super) disparity: DisparityMap,
    pub(super) world_from_rect: Isometry3<f64>,
    /// Features in the keyframe, and where each was last seen.
    pub(super) points: Vec<(u64, Vector2<f64>)>,
    /// Each feature's point in the keyframe's rectified camera, where its disparity is valid.
    pub(super) points_in_rect: Vec<Option<Vector3<f64>>>,
    /// Each feature's disparity against each partner of a trinocular rig (in the order of
    /// [`super::front_end::FrontEnd::partners`]), from that pair alone and given in the first
    /// pair's units (the pair's own pixels over its baseline ratio), offset not applied: for
    /// the local window ([`super::window::WindowParams::per_partner`]; empty without it, for a
    /// stereo rig, or where the multi-baseline disparity is not valid).
    pub(super) partner_disparities: Vec<Vec<Option<f64>>>,
    pub(super) last_seen: Vec<Vector2<f64>>,
    /// The disparity offset its frames are measured with (px).
    pub(super) offset_px: f64,
}

impl Keyframe {
    /// Where each feature was seen in the frame of `tracks` (the next frame's guesses); the
    /// features not tracked keep where they were seen before.
    pub(super) fn seen_in(&self, tracks: &[Track]) -> Vec<Vector2<f64>> {
        let mut last = self.last_seen.clone();
        for t in tracks {
            if let Some(k) = self.points.iter().position(|p| p.0 == t.id) {
                last[k] = t.to;
            }
        }
        last
    }
}

impl StereoOdometry {
    /// Where each keyframe feature should appear in the current frame, as offsets from the
    /// feature (the KLT guess): moved by the predicted motion from where it was last seen (the
    /// previous frame was tracked) or from the keyframe (it was not).
    fn guesses(
        &self,
        kf: &Keyframe,
        world_from_prev: &Isometry3<f64>,
        world_from_pred: &Isometry3<f64>,
        prev_tracked: bool,
    ) -> Vec<Vector2<f64>> {
        let (from, from_pixels): (Isometry3<f64>, &[Vector2<f64>]) = if prev_tracked {
            (*world_from_prev, &kf.last_seen)
        } else {
            (kf.world_from_rect, &[])
        };
        let pred_from_from = world_from_pred.inverse() * from;
        let from_from_kf = from.inverse() * kf.world_from_rect;
        kf.points
            .iter()
            .enumerate()
            .map(|(i, (_, p))| {
                let seen = from_pixels.get(i).copied().unwrap_or(*p);
                let moved = match kf.points_in_rect[i] {
                    Some(x_kf) => {
                        let z = (from_from_kf * nalgebra::Point3::from(x_kf)).z;
                        let x_from = self.ray(&seen) * z;
                        self.project(&(pred_from_from * nalgebra::Point3::from(x_from)).coords)
                    }
                    None => self.project(&(pred_from_from.rotation * self.ray(&seen))),
                };
                moved.unwrap_or(seen) - p
            })
            .collect()
    }

    /// The predicted guesses, or the last-seen ones when a probe of a few features tracks
    /// better with those (a poor motion prediction, e.g. jerky hand-held motion without an
    /// IMU): both are tried on every `n / probe` -th feature and the one with more tracks wins
    /// (ties to an inertial prediction; a constant-velocity one must win outright).
    pub(super) fn choose_guesses(
        &self,
        kf: &Keyframe,
        next: &Pyramid,
        world_from_prev: &Isometry3<f64>,
        world_from_pred: &Isometry3<f64>,
        prev_tracked: bool,
    ) -> Vec<Vector2<f64>> {
        let last: Vec<Vector2<f64>> = kf
            .points
            .iter()
            .zip(&kf.last_seen)
            .map(|(p, s)| s - p.1)
            .collect();
        if !self.params.predict_tracks {
            return last;
        }
        let predicted = self.guesses(kf, world_from_prev, world_from_pred, prev_tracked);
        if predicted == last {
            return last;
        }
        let step = (kf.points.len() / PROBE_FEATURES).max(1);
        let probe: Vec<usize> = (0..kf.points.len()).step_by(step).collect();
        let points: Vec<(u64, Vector2<f64>)> = probe.iter().map(|&i| kf.points[i]).collect();
        let score = |g: &[Vector2<f64>]| {
            let sub: Vec<Vector2<f64>> = probe.iter().map(|&i| g[i]).collect();
            let templates: Vec<&PointTemplates> = probe.iter().map(|&i| &kf.templates[i]).collect();
            track_with(
                &kf.pyramid,
                &templates,
                next,
                &points,
                Some(&sub),
                &self.params.klt,
            )
            .len()
        };
        let (from_last, from_predicted) = (score(&last), score(&predicted));
        // The inertial prediction is trusted on ties; the constant-velocity one (no IMU) only
        // when it tracks more (it misleads on jerky hand-held motion, and helps where the
        // image moves far between frames, as when driving).
        let wins = if self.inertial.is_some() {
            from_predicted >= from_last
        } else {
            from_predicted > from_last
        };
        if wins { predicted } else { last }
    }

    /// Make the frame at `t_ns` the keyframe when it has texture: enough corners with a valid
    /// disparity (noise in open water makes corners, not matches), or no keyframe yet. A blank
    /// frame keeps the old keyframe. Its features: the `carried` ones (the old keyframe's
    /// inliers, under their ids, so that their landmarks are seen again), then fresh corners
    /// away from them up to the feature budget. Whether it was taken.
    pub(super) fn take_keyframe(
        &mut self,
        t_ns: i64,
        pyramid: Pyramid,
        disparity: &DisparityMap,
        (reference, partners): (&GrayImage, &[GrayImage]),
        carried: &[(u64, Vector2<f64>)],
    ) -> bool {
        let avoid: Vec<Vector2<f64>> = carried.iter().map(|c| c.1).collect();
        let fresh_params = FeatureParams {
            max_features: self
                .params
                .features
                .max_features
                .saturating_sub(carried.len()),
            ..self.params.features
        };
        let features = good_features(pyramid.base(), &fresh_params, &avoid);
        let textured = features
            .iter()
            .map(|f| &f.pixel)
            .chain(&avoid)
            .filter(|p| disparity_at(disparity, p).is_some())
            .count()
            >= self.params.min_keyframe_features;
        if !(textured || self.keyframe.is_none()) {
            return false;
        }
        let mut points: Vec<(u64, Vector2<f64>)> = carried.to_vec();
        points.extend(features.iter().map(|f| {
            self.next_id += 1;
            (self.next_id, f.pixel)
        }));
        // The replaced keyframe's measurement of the offset is committed, and the new
        // keyframe's frames use the updated estimate.
        self.offset.commit();
        let offset_px = self.offset.offset_px();
        let points_in_rect = points
            .iter()
            .map(|(_, p)| {
                let d = disparity_at(disparity, p)?;
                self.geometry.point(p.x, p.y, f64::from(d) + offset_px)
            })
            .collect();
        let partner_disparities = self.partner_disparities(reference, partners, disparity, &points);
        let last_seen = points.iter().map(|p| p.1).collect();
        if let Some(aid) = self.inertial.as_mut() {
            let elapsed = self
                .last_bias_commit_ns
                .map_or(0.0, |t| (t_ns - t) as f64 * 1e-9);
            aid.commit_bias(elapsed);
            self.last_bias_commit_ns = Some(t_ns);
        }
        let templates = points
            .par_iter()
            .map(|&(_, p)| templates(&pyramid, p, &self.params.klt))
            .collect();
        self.keyframe = Some(Keyframe {
            t_ns,
            pyramid,
            templates,
            // Keyframes are a few frames in ten: the copy is paid only for them.
            disparity: disparity.clone(),
            world_from_rect: self.world_from_rect,
            points,
            points_in_rect,
            partner_disparities,
            last_seen,
            offset_px,
        });
        self.keyframes += 1;
        true
    }

    /// Each point's disparity against each partner of a trinocular rig (see
    /// [`Keyframe::partner_disparities`]): each pair's own dense disparity (the same matcher on
    /// that pair alone, over the pair's share of the range), kept where it is within
    /// [`MAX_PARTNER_GAP_PX`] of the multi-baseline one. A stereo rig's one partner is the
    /// multi-baseline disparity itself: nothing to add.
    fn partner_disparities(
        &self,
        reference: &GrayImage,
        partners: &[GrayImage],
        disparity: &DisparityMap,
        points: &[(u64, Vector2<f64>)],
    ) -> Vec<Vec<Option<f64>>> {
        let wp = &self.params.window;
        let layout = self.front.partners();
        if wp.keyframes < 2 || !wp.per_partner || layout.len() < 2 || layout.len() != partners.len()
        {
            return vec![Vec::new(); points.len()];
        }
        let maps: Vec<Option<DisparityMap>> = layout
            .par_iter()
            .zip(partners)
            .map(|(&(along, ratio), image)| {
                let mut params = self.front.disparity.clone();
                let r = f64::from(ratio);
                params.num_disparities =
                    ((f64::from(params.num_disparities) * r).ceil() as u32).max(1);
                params.min_disparity = (f64::from(params.min_disparity) * r).floor() as i32;
                let pair = [Partner {
                    image,
                    along,
                    ratio: 1.0,
                }];
                compute_disparity_multi(reference, &pair, &params).ok()
            })
            .collect();
        points
            .iter()
            .map(|(_, p)| {
                let Some(d) = disparity_at(disparity, p) else {
                    return Vec::new();
                };
                maps.iter()
                    .zip(&layout)
                    .map(|(map, &(_, ratio))| {
                        let dj = f64::from(disparity_at(map.as_ref()?, p)?) / f64::from(ratio);
                        ((dj - f64::from(d)).abs() <= MAX_PARTNER_GAP_PX).then_some(dj)
                    })
                    .collect()
            })
            .collect()
    }
}
