//! The frames through four threads in a pipeline: a loader decodes the next frames' images (and
//! enhances them), the front end rectifies them, matches them and builds the pyramid (the
//! images alone decide those), the odometry runs on the caller's thread, and the map fuses the
//! tracked frames' points once the local window has adjusted their poses. Each stage keeps the
//! order of the frames, so the results equal a serial run. (Two front ends on alternate frames
//! kept the 2 cores busier but gave no more frames per second.)

use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Instant;

use image::GrayImage;
use nalgebra::Isometry3;

use super::Observer;
use super::map::{Fusion, MAP_MAX_SIGMA_Z_M, MAP_STEP_PX, MIN_LEAF_COUNT, Rays};
use super::viz::{CloudSnapshot, SnapshotClock};
use crate::enhance::{EnhanceParams, Method, StreamEnhancer};
use crate::error::bad_input;
use crate::io::euroc::SyncedFrame;
use crate::map::Octree;
use crate::odometry::{FrontEnd, PreparedFrame, RectPoint, StereoOdometry, rect_points_in_world};

/// The frames' points wait for the world's levelling (see `VoParams::level_at_first_gravity`)
/// at most this many tracked frames; after them the world stays as it is.
const MAX_WAIT_FOR_LEVEL_FRAMES: usize = 150;

/// A tracked frame's points wait for the local window to adjust its pose (see
/// [`StereoOdometry::settled_frames`]) at most this many frames (hovering over one spot takes no
/// keyframe); a frame's points are about 0.5 MB.
const MAX_PENDING_FRAMES: usize = 90;

/// What the threads hand back besides the odometry's own record.
pub(super) struct Ran {
    pub octree: Octree,
    /// Free-space rays not cast yet.
    pub rays: Rays,
    /// Time fusing the frames into the map, and enhancing the images (ms).
    pub map_ms: f64,
    pub enhance_ms: f64,
    /// The map as it grew (for `viz.mcap`), outside `map_ms`.
    pub snapshots: Vec<CloudSnapshot>,
}

/// One frame's images, loaded (and enhanced), in the order of the odometry's cameras.
pub(super) type Loaded = anyhow::Result<(i64, Vec<GrayImage>)>;
/// One frame's points for the map, in its rectified camera, its pose (`world_from_rect`; the
/// eye is its origin) and its stamp. The map thread moves them into the world.
type FramePoints = (Vec<RectPoint>, Isometry3<f64>, i64);

/// Run every frame through the threads.
///
/// # Errors
/// An unreadable image (bad input), images that do not match the calibration, a cancelled
/// job, or a panicked thread.
pub(super) fn run(
    vo: &mut StereoOdometry,
    frames: &[SyncedFrame],
    cameras: &[usize],
    method: Method,
    octree: Octree,
    observer: &dyn Observer,
) -> anyhow::Result<Ran> {
    // The enhancement runs on its own one-thread pool: the methods' parallel rows would
    // otherwise queue behind the front end's work in the global pool, and the loader would wait
    // for them instead of overlapping them (same result either way: every method equals its
    // serial run).
    let pool = enhance_pool()?;
    std::thread::scope(|scope| -> anyhow::Result<Ran> {
        let (frame_tx, frame_rx) = sync_channel(2);
        // Room for a keyframe's worth of frames: they settle together when the next keyframe's
        // adjustment comes, and the odometry should not wait for the map to fuse them.
        let (map_tx, map_rx) = sync_channel::<FramePoints>(MAX_PENDING_FRAMES + 2);
        let (image_tx, image_rx) = sync_channel(2);
        let loader = scope.spawn(move || load(frames, cameras, method, &pool, &image_tx));
        let front = vo.front_end();
        let front_end = scope.spawn(move || prepare(&front, image_rx, &frame_tx));
        let mut clock = SnapshotClock::new(frames);
        let mapper = scope.spawn(move || {
            let mut fusion = Fusion::new(octree);
            let mut ms = 0.0;
            let mut snapshots = Vec::new();
            for (points, pose, t_ns) in map_rx {
                let (points, eye) = (
                    rect_points_in_world(&points, &pose),
                    pose.translation.vector,
                );
                let t_map = Instant::now();
                fusion.add(&points, eye);
                ms += t_map.elapsed().as_secs_f64() * 1e3;
                if clock.due(t_ns) {
                    snapshots.push((t_ns, fusion.octree.preview_positions(MIN_LEAF_COUNT)));
                }
            }
            let (octree, rays) = fusion.into_parts();
            (octree, rays, ms, snapshots)
        });
        let tracked = track(vo, frame_rx, &map_tx, observer);
        drop(map_tx);
        let enhance_ms = loader
            .join()
            .map_err(|_| anyhow::anyhow!("the frame loader panicked"))?;
        front_end
            .join()
            .map_err(|_| anyhow::anyhow!("the front end panicked"))?;
        let (octree, rays, map_ms, snapshots) = mapper
            .join()
            .map_err(|_| anyhow::anyhow!("the map thread panicked"))?;
        tracked?;
        Ok(Ran {
            octree,
            rays,
            map_ms,
            enhance_ms,
            snapshots,
        })
    })
}

/// The enhancement's own one-thread pool (see [`run`]).
pub(super) fn enhance_pool() -> anyhow::Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .thread_name(|_| "enhance".into())
        .build()
        .map_err(|e| anyhow::anyhow!("the enhancement's thread: {e}"))
}

/// The loader: each frame's images decoded, enhanced with `method` on `pool`, turned gray, and
/// sent on; the time spent enhancing (ms). Stops at the first error (sent on) or when the front
/// end has gone.
pub(super) fn load(
    frames: &[SyncedFrame],
    cameras: &[usize],
    method: Method,
    pool: &rayon::ThreadPool,
    image_tx: &SyncSender<Loaded>,
) -> f64 {
    // One stream a camera: `iamf` judges a gray frame against its camera's earlier ones.
    let mut streams: Vec<StreamEnhancer> = cameras
        .iter()
        .map(|_| StreamEnhancer::new(method, EnhanceParams::default()))
        .collect();
    let mut enhance_ms = 0.0;
    for f in frames {
        let loaded = f
            .load()
            .map_err(|e| bad_input(&e.path, &e.kind))
            .and_then(|frame| {
                let t = Instant::now();
                let images = cameras
                    .iter()
                    .zip(&mut streams)
                    .map(|(&i, stream)| match method {
                        Method::None => Ok(frame.images[i].to_luma8()),
                        _ => pool
                            .install(|| stream.enhance(&frame.images[i], f.t_ns))
                            .map(|e| e.to_luma8()),
                    })
                    .collect::<Result<Vec<GrayImage>, _>>()?;
                if method != Method::None {
                    enhance_ms += t.elapsed().as_secs_f64() * 1e3;
                }
                Ok((f.t_ns, images))
            });
        let failed = loaded.is_err();
        if image_tx.send(loaded).is_err() || failed {
            break;
        }
    }
    enhance_ms
}

/// The front end: each loaded frame prepared and sent on, until an error (sent on) or the
/// odometry has gone.
fn prepare(
    front: &FrontEnd,
    image_rx: Receiver<Loaded>,
    frame_tx: &SyncSender<anyhow::Result<PreparedFrame>>,
) {
    for loaded in image_rx {
        let prepared = loaded.and_then(|(t_ns, images)| Ok(front.prepare(t_ns, &images)?));
        let failed = prepared.is_err();
        if frame_tx.send(prepared).is_err() || failed {
            break;
        }
    }
}

/// A tracked frame's points in its rectified camera, waiting for the local window to adjust
/// the frame's pose: the frame's index and its points.
type Pending = (usize, Vec<RectPoint>);

/// The pending frame's points with the frame's pose as it stands now.
fn adjusted(vo: &StereoOdometry, (index, points): Pending) -> Option<FramePoints> {
    let t_ns = vo.body_poses.get(index)?.t_ns;
    Some((points, vo.frame_pose(index)?, t_ns))
}

/// The odometry on every prepared frame, each tracked frame's points sent to the map once the
/// local window has adjusted its pose ([`StereoOdometry::settled_frames`]), at the pose as it
/// then stands. Until the first gravity measurement has levelled the world (half a second of tracked
/// frames in), the frames' points wait here, then join the map turned as the poses were.
fn track(
    vo: &mut StereoOdometry,
    frame_rx: Receiver<anyhow::Result<PreparedFrame>>,
    map_tx: &SyncSender<FramePoints>,
    observer: &dyn Observer,
) -> anyhow::Result<()> {
    let mut waiting: Vec<FramePoints> = Vec::new();
    let mut pending: std::collections::VecDeque<Pending> = std::collections::VecDeque::new();
    'frames: for prepared in frame_rx {
        if observer.cancelled() {
            anyhow::bail!("cancelled");
        }
        let was_settled = vo.world_settled();
        let status = vo.push_prepared(prepared?);
        if !vo.world_settled() && waiting.len() >= MAX_WAIT_FOR_LEVEL_FRAMES {
            vo.give_up_levelling();
        }
        if vo.world_settled() && !was_settled {
            // This frame levelled the world (or gave up): the points before it turn as the
            // poses did.
            let turn = vo
                .levelling()
                .map(|c| Isometry3::from_parts(nalgebra::Translation3::identity(), c));
            for (points, pose, t_ns) in waiting.drain(..) {
                let sent = (points, turn.map_or(pose, |c| c * pose), t_ns);
                if map_tx.send(sent).is_err() {
                    break 'frames;
                }
            }
        }
        if !status.lost {
            pending.push_back((
                vo.body_poses.len() - 1,
                vo.frame_points_in_rect(MAP_STEP_PX, MAP_MAX_SIGMA_Z_M),
            ));
        }
        let settled = vo.settled_frames();
        while pending
            .front()
            .is_some_and(|p| p.0 < settled || pending.len() > MAX_PENDING_FRAMES)
        {
            let Some(p) = pending.pop_front() else {
                break;
            };
            let Some(ready) = adjusted(vo, p) else {
                continue;
            };
            if !vo.world_settled() {
                waiting.push(ready);
            } else if map_tx.send(ready).is_err() {
                break 'frames;
            }
        }
        observer.frame_done(&status);
    }
    // The last frames with their final poses; never levelled (no gravity measurement in a short
    // recording): as they are.
    let rest: Vec<FramePoints> = pending
        .into_iter()
        .filter_map(|p| adjusted(vo, p))
        .collect();
    for sent in waiting.into_iter().chain(rest) {
        if map_tx.send(sent).is_err() {
            break;
        }
    }
    Ok(())
}
