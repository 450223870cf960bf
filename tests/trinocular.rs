//! Trinocular fusion on a simulated frame: the AQUASENSOR V1 rig's three distorted cameras are
//! rendered, rectified to one image plane, and matched as the horizontal pair, the vertical pair,
//! and all three with costs summed at equal depth, by the fast and by the quality matcher. Truth:
//! the same instant rendered through the rectified reference camera, whose depth gives `f b / Z`
//! exactly.

use reefmap::rig::calib::PairOrientation;
use reefmap::rig::rigfile::Rig;
use reefmap::sim::render::{Scratch, render_view};
use reefmap::sim::{SimParams, World, sensor_for};
use reefmap::stereo::disparity::{Along, DisparityMode, DisparityParams, Partner};
use reefmap::stereo::eval::{DisparityScore, score};
use reefmap::stereo::rectify::{Rectification, RectifyParams};
use reefmap::stereo::sgm::{SgmParams, SgmSearch};
use reefmap::stereo::{DisparityMap, compute_disparity_multi};

use rand::SeedableRng;
use rand::rngs::ChaCha8Rng;

/// One rendered, rectified trinocular frame with its true disparity.
struct Frame {
    rectified: Vec<image::GrayImage>,
    /// The horizontal and the vertical partner's index in `rectified`.
    horizontal: usize,
    vertical: usize,
    /// The vertical baseline over the horizontal one.
    ratio: f32,
    /// In units of the horizontal pair's disparity; only where both partners see the point
    /// (unless the frame was made with [`frame_with_strips_at`]).
    truth: DisparityMap,
}

/// The frame at dive time `t`, scored where both partners see the point.
fn frame_at(rig: &Rig, world: &World, rect: &Rectification, t: f64) -> Frame {
    frame_with(rig, world, rect, t, false)
}

/// The frame at dive time `t`, scored over the whole image: the strips along the left and top
/// borders, which only one pair sees, included.
fn frame_with_strips_at(rig: &Rig, world: &World, rect: &Rectification, t: f64) -> Frame {
    frame_with(rig, world, rect, t, true)
}

fn frame_with(rig: &Rig, world: &World, rect: &Rectification, t: f64, strips: bool) -> Frame {
    let scene = world.scene(t);
    let world_from_body = world.motion.state(t).world_from_body;
    let mut scratch = Scratch::new();
    let images: Vec<image::GrayImage> = rig
        .calib
        .cameras
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let mut rng = ChaCha8Rng::seed_from_u64(i as u64 + (t * 1000.0) as u64);
            render_view(
                &scene,
                &c.camera,
                &(world_from_body * c.body_from_cam),
                &sensor_for(rig, i),
                &mut scratch,
                &mut rng,
            )
            .image
            .to_luma8()
        })
        .collect();
    let rectified: Vec<image::GrayImage> =
        (0..3).map(|i| rect.remap(i, &images[i]).unwrap()).collect();
    let horizontal = rect
        .pairs()
        .iter()
        .find(|p| p.orientation == PairOrientation::Horizontal)
        .unwrap();
    let vertical = rect
        .pairs()
        .iter()
        .find(|p| p.orientation == PairOrientation::Vertical)
        .unwrap();
    assert!(horizontal.baseline_m > 0.0 && vertical.baseline_m > 0.0);
    // Truth in the rectified reference frame, in units of the horizontal pair's disparity.
    let cam = rect.camera().clone();
    let world_from_rect = world_from_body * rect.body_from_rect(0).unwrap();
    let truth_view = render_view(
        &scene,
        &cam,
        &world_from_rect,
        &sensor_for(rig, 0),
        &mut scratch,
        &mut ChaCha8Rng::seed_from_u64(9),
    );
    let fb = (cam.fx * horizontal.baseline_m) as f32;
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut truth = DisparityMap {
        width: w,
        height: h,
        data: truth_view
            .depth_m
            .iter()
            .map(|&z| if z.is_finite() { fb / z } else { f32::INFINITY })
            .collect(),
    };
    // Score where both partners see the point: leave out the strips only one pair covers.
    for (k, d) in truth.data.iter_mut().enumerate() {
        if !strips && (k % w < 80 || k / w < 80) {
            *d = f32::INFINITY;
        }
    }
    Frame {
        rectified,
        horizontal: horizontal.other,
        vertical: vertical.other,
        ratio: (vertical.baseline_m / horizontal.baseline_m) as f32,
        truth,
    }
}

/// bad-N scores of (horizontal pair, vertical pair, fused) with the matcher `dp` selects.
fn scores(frame: &Frame, dp: &DisparityParams) -> [DisparityScore; 3] {
    let right = Partner {
        image: &frame.rectified[frame.horizontal],
        along: Along::X,
        ratio: 1.0,
    };
    let below = |ratio| Partner {
        image: &frame.rectified[frame.vertical],
        along: Along::Y,
        ratio,
    };
    let reference = &frame.rectified[0];
    let h_only = compute_disparity_multi(reference, &[right], dp).unwrap();
    let v_own = compute_disparity_multi(reference, &[below(1.0)], dp).unwrap();
    let v_only = DisparityMap {
        data: v_own.data.iter().map(|d| d / frame.ratio).collect(),
        ..v_own
    };
    let fused = compute_disparity_multi(reference, &[right, below(frame.ratio)], dp).unwrap();
    [
        score(&h_only, &frame.truth, 4).unwrap(),
        score(&v_only, &frame.truth, 4).unwrap(),
        score(&fused, &frame.truth, 4).unwrap(),
    ]
}

/// bad-N scores of (horizontal pair, vertical pair, fused) at dive time `t`, fast mode.
fn scores_at(rig: &Rig, world: &World, rect: &Rectification, t: f64) -> [DisparityScore; 3] {
    let dp = DisparityParams {
        num_disparities: 64,
        ..DisparityParams::default()
    };
    scores(&frame_at(rig, world, rect, t), &dp)
}

#[test]
fn trinocular_fusion_beats_either_pair_on_a_simulated_frame() {
    let rig = Rig::load("aquasensor-v1").unwrap();
    let params = SimParams {
        seconds: 2.0,
        seed: 21,
        ..SimParams::default()
    };
    let mut world = World::new(&rig, &params).unwrap();
    // The reef alone: fish and marine snow are the ego-motion's outliers, not the matcher's.
    world.fish.clear();
    world.snow.clear();
    let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default()).unwrap();
    let [sh, sv, sf] = scores_at(&rig, &world, &rect, 1.0);
    eprintln!("horizontal {sh:?}\nvertical {sv:?}\nfused {sf:?}");
    // Measured (deterministic; the bounds a tenth above): fused bad-1 0.79 %, MAE 0.172 px;
    // the pairs 1.82 and 1.84 %.
    assert!(sf.bad_1 < 0.0087, "fused bad-1 {}", sf.bad_1);
    assert!(sf.mae_px < 0.19, "fused MAE {} px", sf.mae_px);
    assert!(
        sf.bad_1 < sh.bad_1 && sf.bad_1 < sv.bad_1,
        "bad-1: fused {} vs {} / {}",
        sf.bad_1,
        sh.bad_1,
        sv.bad_1
    );
    assert!(
        sf.bad_2 < sh.bad_2 && sf.bad_2 < sv.bad_2,
        "bad-2: fused {} vs {} / {}",
        sf.bad_2,
        sh.bad_2,
        sv.bad_2
    );
}

/// Over the whole frame each pair has a strip it cannot see (the horizontal pair along the left
/// border, the vertical one along the top); there the fused costs must follow the pair that sees
/// the point. With a match outside a partner costing the truncation, the strips took the
/// disparities that keep the match inside, and fusion lost to the pair beside.
#[test]
fn fast_fusion_beats_either_pair_over_the_whole_frame() {
    let rig = Rig::load("aquasensor-v1").unwrap();
    let params = SimParams {
        seconds: 2.0,
        seed: 21,
        ..SimParams::default()
    };
    let mut world = World::new(&rig, &params).unwrap();
    world.fish.clear();
    world.snow.clear();
    let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default()).unwrap();
    let dp = DisparityParams {
        num_disparities: 64,
        ..DisparityParams::default()
    };
    let [sh, sv, sf] = scores(&frame_with_strips_at(&rig, &world, &rect, 1.0), &dp);
    eprintln!("horizontal {sh:?}\nvertical {sv:?}\nfused {sf:?}");
    // Measured: fused bad-1 8.47 %, the pairs 8.96 and 11.36 %.
    assert!(sf.bad_1 < 0.093, "fused bad-1 {}", sf.bad_1);
    assert!(
        sf.bad_1 < sh.bad_1 && sf.bad_1 < sv.bad_1,
        "bad-1: fused {} vs {} / {}",
        sf.bad_1,
        sh.bad_1,
        sv.bad_1
    );
}

/// The default dive (seed 1, fish and marine snow included), ten frames spread over its 20 s:
/// fused bad pixels below either pair's on average. Prints the table of the closing note.
#[test]
fn trinocular_fusion_on_the_default_dive() {
    let rig = Rig::load("aquasensor-v1").unwrap();
    let world = World::new(&rig, &SimParams::default()).unwrap();
    let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default()).unwrap();
    let mut sums = [[0.0f64; 5]; 3];
    let n = 10;
    for k in 0..n {
        let scores = scores_at(&rig, &world, &rect, 1.0 + 1.9 * k as f64);
        for (sum, s) in sums.iter_mut().zip(scores) {
            sum[0] += s.bad_1 / n as f64;
            sum[1] += s.bad_2 / n as f64;
            sum[2] += s.mae_px / n as f64;
            sum[3] += s.coverage / n as f64;
            sum[4] += s.bad_4 / n as f64;
        }
    }
    for (name, s) in ["horizontal", "vertical", "fused"].iter().zip(&sums) {
        eprintln!(
            "{name:>10}: bad-1 {:.2} %, bad-2 {:.2} %, bad-4 {:.2} %, coverage {:.2} %, MAE {:.3} px",
            100.0 * s[0],
            100.0 * s[1],
            100.0 * s[4],
            100.0 * s[3],
            s[2]
        );
    }
    let [h, v, f] = sums;
    // Measured (deterministic; the bounds a tenth above): bad-1 13.45 / 13.85 / 12.05 %,
    // bad-2 11.22 / 11.65 / 10.27 %, MAE 0.750 / 0.599 / 0.553 px (horizontal / vertical /
    // fused); fused coverage 93.0 %.
    assert!(
        f[0] < 0.133 && f[1] < 0.113,
        "fused bad-1 {}, bad-2 {}",
        f[0],
        f[1]
    );
    assert!(
        f[2] < 0.61 && f[3] > 0.92,
        "fused MAE {} px, coverage {}",
        f[2],
        f[3]
    );
    assert!(
        f[1] < h[1] && f[1] < v[1],
        "bad-2: fused {} vs {} / {}",
        f[1],
        h[1],
        v[1]
    );
    assert!(
        f[0] < h[0] && f[0] < v[0],
        "bad-1: fused {} vs {} / {}",
        f[0],
        h[0],
        v[0]
    );
}

/// The quality matcher's parameters for the simulated frames: census + SGM over 64 disparities.
fn quality() -> DisparityParams {
    DisparityParams {
        mode: DisparityMode::Quality,
        num_disparities: 64,
        ..DisparityParams::default()
    }
}

#[test]
fn quality_trinocular_fusion_beats_either_pair_on_a_simulated_frame() {
    let rig = Rig::load("aquasensor-v1").unwrap();
    let params = SimParams {
        seconds: 2.0,
        seed: 21,
        ..SimParams::default()
    };
    let mut world = World::new(&rig, &params).unwrap();
    world.fish.clear();
    world.snow.clear();
    let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default()).unwrap();
    let frame = frame_at(&rig, &world, &rect, 1.0);
    for search in [SgmSearch::Pyramid, SgmSearch::Full] {
        let dp = DisparityParams {
            sgm: SgmParams {
                search,
                ..SgmParams::default()
            },
            ..quality()
        };
        let [sh, sv, sf] = scores(&frame, &dp);
        eprintln!("{search:?}\nhorizontal {sh:?}\nvertical {sv:?}\nfused {sf:?}");
        // Measured: fused bad-1 0.52 % (pyramid) and 0.49 % (full), MAE 0.174 px; the pairs
        // 1.4-1.8 %.
        assert!(sf.bad_1 < 0.0058, "{search:?} fused bad-1 {}", sf.bad_1);
        assert!(sf.mae_px < 0.19, "{search:?} fused MAE {} px", sf.mae_px);
        assert!(
            sf.bad_1 < sh.bad_1 && sf.bad_1 < sv.bad_1,
            "{search:?} bad-1: fused {} vs {} / {}",
            sf.bad_1,
            sh.bad_1,
            sv.bad_1
        );
        assert!(
            sf.bad_2 <= sh.bad_2 && sf.bad_2 <= sv.bad_2,
            "{search:?} bad-2: fused {} vs {} / {}",
            sf.bad_2,
            sh.bad_2,
            sv.bad_2
        );
    }
}

/// The default dive (seed 1, fish and marine snow included), ten frames spread over its 20 s,
/// quality mode: fused bad pixels below either pair's on average, and below the fast mode's
/// fusion. Prints the table of the module docs of `stereo::sgm`.
#[test]
fn quality_trinocular_fusion_on_the_default_dive() {
    let rig = Rig::load("aquasensor-v1").unwrap();
    let world = World::new(&rig, &SimParams::default()).unwrap();
    let rect = Rectification::new(&rig.calib, &[0, 1, 2], &RectifyParams::default()).unwrap();
    let fast = DisparityParams {
        num_disparities: 64,
        ..DisparityParams::default()
    };
    // [quality horizontal, vertical, fused, fast fused] x [bad-1, bad-2, bad-4, coverage, MAE]
    let mut sums = [[0.0f64; 5]; 4];
    let n = 10;
    for k in 0..n {
        let frame = frame_at(&rig, &world, &rect, 1.0 + 1.9 * k as f64);
        let [h, v, f] = scores(&frame, &quality());
        let [_, _, ff] = scores(&frame, &fast);
        for (sum, s) in sums.iter_mut().zip([h, v, f, ff]) {
            sum[0] += s.bad_1 / n as f64;
            sum[1] += s.bad_2 / n as f64;
            sum[2] += s.bad_4 / n as f64;
            sum[3] += s.coverage / n as f64;
            sum[4] += s.mae_px / n as f64;
        }
    }
    let names = [
        "quality horizontal",
        "quality vertical",
        "quality fused",
        "fast fused",
    ];
    for (name, s) in names.iter().zip(&sums) {
        eprintln!(
            "{name:>18}: bad-1 {:.2} %, bad-2 {:.2} %, bad-4 {:.2} %, coverage {:.2} %, MAE {:.3} px",
            100.0 * s[0],
            100.0 * s[1],
            100.0 * s[2],
            100.0 * s[3],
            s[4]
        );
    }
    let [h, v, f, ff] = sums;
    // The table of the module docs of `stereo::sgm` (deterministic; the bounds a tenth above):
    // quality bad-1 3.05 / 2.79 / 1.62 % (horizontal / vertical / fused), fused bad-2 0.56 %,
    // MAE 0.213 px; fast fused bad-1 12.05 %.
    assert!(
        h[0] < 0.034 && v[0] < 0.031,
        "pairs bad-1 {} / {}",
        h[0],
        v[0]
    );
    assert!(
        f[0] < 0.018 && f[1] < 0.0062,
        "fused bad-1 {}, bad-2 {}",
        f[0],
        f[1]
    );
    assert!(f[4] < 0.235, "fused MAE {} px", f[4]);
    assert!(ff[0] < 0.133, "fast fused bad-1 {}", ff[0]);
    for (i, name) in [(0, "bad-1"), (1, "bad-2")] {
        assert!(
            f[i] < h[i] && f[i] < v[i] && f[i] < ff[i],
            "{name}: quality fused {} vs pairs {} / {}, fast fused {}",
            f[i],
            h[i],
            v[i],
            ff[i]
        );
    }
}
