//! `report.html` from synthetic runs: every section present and in order, nothing loaded from
//! outside the page, the embedded PNGs decodable at the expected sizes, the error of a rigidly
//! (or similarly) moved truth at zero after the alignment, notes where inputs are missing, no
//! panics on degenerate inputs, and atomic writes that name the file on failure.

use base64::Engine as _;
use image::{DynamicImage, GrayImage};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use reefmap::eval::Alignment;
use reefmap::io::tum::StampedPose;
use reefmap::odometry::{FrameStatus, PoseSource};
use reefmap::report::{ReportInput, render_report, write_report};
use serde_json::{Value, json};

const SECTION_IDS: [&str; 8] = [
    "summary",
    "trajectory",
    "error",
    "tracking",
    "pose-source",
    "timings",
    "keyframe",
    "model",
];
const FRAME_NS: i64 = 33_333_333;
const T0_NS: i64 = 1_700_000_000_000_000_000;

/// A circle of radius 2 m with a gentle bob, turning with the path, `n` poses at 30 Hz.
fn circle(n: usize) -> Vec<StampedPose> {
    (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / n as f64;
            let p = Vector3::new(2.0 * a.cos(), 2.0 * a.sin(), 0.2 * (3.0 * a).sin());
            StampedPose {
                t_ns: T0_NS + i as i64 * FRAME_NS,
                world_from_frame: Isometry3::from_parts(
                    Translation3::from(p),
                    UnitQuaternion::from_euler_angles(0.05 * a.sin(), 0.0, a),
                ),
            }
        })
        .collect()
}

/// `poses` scaled by `scale` about the origin, then rotated and shifted.
fn moved(poses: &[StampedPose], scale: f64) -> Vec<StampedPose> {
    let motion = Isometry3::new(Vector3::new(10.0, -4.0, 1.5), Vector3::new(0.2, -0.1, 0.9));
    poses
        .iter()
        .map(|p| {
            let position = motion * Point3::from(p.world_from_frame.translation.vector * scale);
            StampedPose {
                t_ns: p.t_ns,
                world_from_frame: Isometry3::from_parts(
                    Translation3::from(position.coords),
                    motion.rotation * p.world_from_frame.rotation,
                ),
            }
        })
        .collect()
}

/// Frame statuses for `poses`: vision, with an inertial lost stretch (frames 120..150) and a
/// keyframe every 20 frames.
fn statuses(poses: &[StampedPose]) -> Vec<FrameStatus> {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let lost = (120..150).contains(&i);
            let tracks = if lost { 20 } else { 400 + (i * 37 % 100) };
            FrameStatus {
                t_ns: p.t_ns,
                tracks,
                correspondences: tracks * 9 / 10,
                inliers: if lost { 0 } else { tracks * 8 / 10 },
                lost,
                source: if lost {
                    PoseSource::Inertial
                } else {
                    PoseSource::Vision
                },
                keyframe: i % 20 == 0,
            }
        })
        .collect()
}

fn summary() -> Value {
    json!({
        "frames": 300,
        "duration_s": 9.9666666667,
        "fps": 18.4773,
        "mode": "stereo",
        "inertial": "gyro_accel",
        "gyro_bias_rad_s": [0.00015955930275459934, 0.009151041960155006, -0.0030446184681736936],
        "initialization_frame": null,
        "ate_rmse_m": 0.0009982062307353457,
        "stage_ms": {
            "enhance": 0.0,
            "rectify": 9597.66,
            "disparity": 15993.97,
            "tracks": 17956.45,
            "motion": 1522.9,
            "map": 11712.36,
        },
        "nested": { "level": { "deep": 3 } },
    })
}

/// A 320 x 240 gray gradient.
fn gradient() -> DynamicImage {
    DynamicImage::ImageLuma8(GrayImage::from_fn(320, 240, |x, y| {
        image::Luma([((x + y) * 255 / (320 + 240)) as u8])
    }))
}

/// A 320 x 240 disparity ramp (5 to 68 px) with invalid holes: NaN, 0, negative, infinite.
fn disparity_ramp() -> Vec<f32> {
    (0..240u32)
        .flat_map(|y| {
            (0..320u32).map(move |x| {
                let hole = (100..120).contains(&y) && x % 7 == 0;
                match (hole, x % 4) {
                    (true, 0) => f32::NAN,
                    (true, 1) => 0.0,
                    (true, 2) => -1.0,
                    (true, _) => f32::INFINITY,
                    (false, _) => 5.0 + x as f32 * 0.2,
                }
            })
        })
        .collect()
}

/// A bumpy surface 4 m x 2 m, a point every 2 cm.
fn bumpy_cloud() -> Vec<Vector3<f32>> {
    let mut points = Vec::new();
    for i in 0..200 {
        for j in 0..100 {
            let (x, y) = (-2.0 + 0.02 * i as f32, -1.0 + 0.02 * j as f32);
            points.push(Vector3::new(
                x,
                y,
                0.1 * (3.0 * x).sin() * (2.0 * y).cos() - 1.5,
            ));
        }
    }
    points
}

/// The inputs a report borrows from.
struct Run {
    summary: Value,
    poses: Vec<StampedPose>,
    truth: Vec<StampedPose>,
    statuses: Vec<FrameStatus>,
    image: DynamicImage,
    disparity: Vec<f32>,
    cloud: Vec<Vector3<f32>>,
}

impl Run {
    /// A 300-pose circle with a truth moved rigidly (`truth_scale` 1) or by a similarity.
    fn new(truth_scale: f64) -> Self {
        let poses = circle(300);
        Self {
            summary: summary(),
            truth: moved(&poses, truth_scale),
            statuses: statuses(&poses),
            poses,
            image: gradient(),
            disparity: disparity_ramp(),
            cloud: bumpy_cloud(),
        }
    }

    fn input(&self, align: Alignment) -> ReportInput<'_> {
        ReportInput {
            title: "reefmap process: /data/dive <1> & \"quotes\"".into(),
            summary: &self.summary,
            body_poses: &self.poses,
            truth: Some(&self.truth),
            align,
            statuses: &self.statuses,
            keyframe_image: Some(&self.image),
            disparity: Some((&self.disparity, 320, 240)),
            cloud: Some(&self.cloud),
        }
    }
}

/// An input with nothing optional and no poses or statuses.
fn bare_input(summary: &Value) -> ReportInput<'_> {
    ReportInput {
        title: "bare".into(),
        summary,
        body_poses: &[],
        truth: None,
        align: Alignment::Se3,
        statuses: &[],
        keyframe_image: None,
        disparity: None,
        cloud: None,
    }
}

/// The HTML of one section (from its tag to the next `</section>`).
fn section<'a>(page: &'a str, id: &str) -> &'a str {
    let start = page
        .find(&format!("<section id=\"{id}\">"))
        .unwrap_or_else(|| panic!("no section {id}"));
    let end = start + page[start..].find("</section>").expect("section end");
    &page[start..end]
}

/// The PNGs embedded in `html`, decoded, in order.
fn embedded_pngs(html: &str) -> Vec<DynamicImage> {
    const PREFIX: &str = "data:image/png;base64,";
    html.match_indices(PREFIX)
        .map(|(at, _)| {
            let rest = &html[at + PREFIX.len()..];
            let end = rest.find('"').expect("closing quote");
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(&rest[..end])
                .expect("base64");
            assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "PNG signature");
            image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).expect("png")
        })
        .collect()
}

/// `html` with the payload of every `data:` URI removed (the prefix kept).
fn without_data_uris(html: &str) -> String {
    let mut out = String::new();
    let mut rest = html;
    while let Some(at) = rest.find(";base64,") {
        let (head, tail) = rest.split_at(at + ";base64,".len());
        out.push_str(head);
        rest = &tail[tail.find('"').unwrap_or(tail.len())..];
    }
    out.push_str(rest);
    out
}

/// The RMSE of the error section (its `data-rmse-m` attribute).
fn rmse_m(page: &str) -> f64 {
    let error = section(page, "error");
    let key = "data-rmse-m=\"";
    let at = error.find(key).expect("data-rmse-m") + key.len();
    let end = at + error[at..].find('"').expect("quote");
    error[at..end].parse().expect("a number")
}

#[test]
fn every_section_is_present_in_order() {
    let run = Run::new(1.0);
    let page = render_report(&run.input(Alignment::Se3)).unwrap();
    let positions: Vec<usize> = SECTION_IDS
        .iter()
        .map(|id| {
            let tag = format!("<section id=\"{id}\">");
            assert_eq!(page.matches(&tag).count(), 1, "section {id}");
            page.find(&tag).unwrap()
        })
        .collect();
    assert!(positions.windows(2).all(|w| w[0] < w[1]), "{positions:?}");
    for id in SECTION_IDS {
        assert!(section(&page, id).contains("<h2>"), "{id} has a heading");
    }
    assert!(page.contains("reefmap process: /data/dive &lt;1&gt; &amp; &quot;quotes&quot;"));
    assert!(!page.contains("<1>"));
    // The summary's figures: scalars, inline arrays, flattened objects; stage_ms elsewhere.
    let summary = section(&page, "summary");
    assert!(summary.contains(">stereo<") && summary.contains(">9.967<"));
    assert!(summary.contains("[0.0001596, 0.009151, -0.003045]"));
    assert!(summary.contains("nested.level.deep"));
    assert!(!summary.contains("stage_ms"));
    let timings = section(&page, "timings");
    assert!(timings.contains("<svg") && timings.contains("tracks") && !timings.contains("enhance"));
    assert!(section(&page, "trajectory").contains("ground truth"));
    assert!(section(&page, "pose-source").contains("30 lost frames of 300"));
    assert!(section(&page, "tracking").contains("15 keyframes"));
}

#[test]
fn the_page_loads_nothing_from_outside() {
    let run = Run::new(1.0);
    let page = render_report(&run.input(Alignment::Se3)).unwrap();
    // Base64 data may spell anything: leave it out.
    let lower = without_data_uris(&page).to_lowercase();
    assert!(lower.contains("src=\"data:image/png;base64,\""));
    assert!(!lower.contains("src=\"http") && !lower.contains("src='http"));
    assert!(!lower.contains("<script") && !lower.contains("<link") && !lower.contains("url("));
    let namespace = "xmlns=\"http://www.w3.org/2000/svg\"";
    let svgs = lower.matches("<svg").count();
    assert!(svgs >= 6, "{svgs} SVGs");
    assert_eq!(lower.matches(namespace).count(), svgs);
    // Every http reference is an SVG namespace.
    assert_eq!(lower.matches("http").count(), svgs);
    assert!(!lower.contains("href=\"http"));
}

#[test]
fn embedded_images_are_pngs_of_the_expected_size() {
    let run = Run::new(1.0);
    let page = render_report(&run.input(Alignment::Se3)).unwrap();
    let keyframe = embedded_pngs(section(&page, "keyframe"));
    assert_eq!(keyframe.len(), 2);
    assert_eq!((keyframe[0].width(), keyframe[0].height()), (320, 240));
    assert_eq!(keyframe[0].color(), image::ColorType::L8);
    assert_eq!((keyframe[1].width(), keyframe[1].height()), (320, 240));
    // Invalid disparities are black, valid ones coloured.
    let disparity = keyframe[1].to_rgb8();
    assert_eq!(disparity.get_pixel(0, 100).0, [0, 0, 0]);
    assert_ne!(disparity.get_pixel(1, 100).0, [0, 0, 0]);
    let caption = section(&page, "keyframe");
    assert!(
        caption.contains("min 5 px") && caption.contains("max 68.8 px"),
        "{caption}"
    );
    let model = embedded_pngs(section(&page, "model"));
    assert_eq!(model.len(), 1);
    let (w, h) = (model[0].width(), model[0].height());
    assert_eq!(w.max(h), 800, "{w} x {h}");
    // A 4 m x 2 m map: half as tall as wide, give or take the margins.
    assert!((380..=420).contains(&h), "{w} x {h}");
    assert_eq!(embedded_pngs(&page).len(), 3);
}

#[test]
fn a_rigidly_moved_truth_has_no_error_after_se3() {
    let run = Run::new(1.0);
    let page = render_report(&run.input(Alignment::Se3)).unwrap();
    let rmse = rmse_m(&page);
    assert!(rmse < 1e-6, "rmse {rmse}");
    assert!(section(&page, "error").contains("RMSE"));
    assert!(section(&page, "error").contains("300 matched poses"));
    assert!(section(&page, "trajectory").contains("SE(3)"));
}

#[test]
fn a_scaled_truth_needs_sim3_and_reports_its_scale() {
    let run = Run::new(2.0);
    let page = render_report(&run.input(Alignment::Sim3)).unwrap();
    assert!(rmse_m(&page) < 1e-6, "rmse {}", rmse_m(&page));
    assert!(section(&page, "trajectory").contains("Sim(3)"));
    assert!(section(&page, "trajectory").contains("scale 2)"));
    let rigid = render_report(&run.input(Alignment::Se3)).unwrap();
    assert!(rmse_m(&rigid) > 0.5, "rmse {}", rmse_m(&rigid));
}

#[test]
fn missing_inputs_give_notes() {
    let run = Run::new(1.0);
    let input = ReportInput {
        truth: None,
        keyframe_image: None,
        disparity: None,
        cloud: None,
        ..run.input(Alignment::Se3)
    };
    let page = render_report(&input).unwrap();
    assert!(section(&page, "trajectory").contains("no ground truth"));
    assert!(section(&page, "trajectory").contains("<svg"));
    assert!(section(&page, "error").contains("No ground truth"));
    assert!(section(&page, "keyframe").contains("No keyframe image"));
    assert!(section(&page, "keyframe").contains("No disparity map"));
    assert!(section(&page, "model").contains("No map"));
    assert!(embedded_pngs(&page).is_empty());

    let empty = json!({});
    let page = render_report(&bare_input(&empty)).unwrap();
    for id in SECTION_IDS {
        section(&page, id);
    }
    assert!(section(&page, "tracking").contains("No frame statuses"));
    assert!(section(&page, "pose-source").contains("No frame statuses"));
    assert!(section(&page, "timings").contains("No stage timings"));
    assert!(section(&page, "summary").contains("no figures"));
}

#[test]
fn degenerate_inputs_do_not_panic() {
    let summary = summary();
    let one = circle(1);
    let st = statuses(&one);
    let flat = vec![Vector3::new(1.0f32, 1.0, 1.0); 5];
    let input = ReportInput {
        body_poses: &one,
        truth: Some(&one),
        statuses: &st,
        cloud: Some(&flat),
        disparity: Some((&[1.0f32, 2.0][..], 3, 3)),
        ..bare_input(&summary)
    };
    let page = render_report(&input).unwrap();
    assert!(section(&page, "error").contains("No position error"));
    assert!(section(&page, "keyframe").contains("No disparity preview"));
    assert!(!page.contains("NaN,") && !page.contains(",NaN"));

    // NaN positions, a truth that never overlaps in time, zero ranges.
    let mut poses = circle(50);
    poses[10].world_from_frame.translation.vector.x = f64::NAN;
    let late: Vec<StampedPose> = circle(50)
        .into_iter()
        .map(|p| StampedPose {
            t_ns: p.t_ns + 1_000_000_000_000,
            ..p
        })
        .collect();
    let still = vec![
        StampedPose {
            t_ns: T0_NS,
            world_from_frame: Isometry3::identity(),
        };
        3
    ];
    for (estimate, truth) in [(&poses, &late), (&still, &still), (&poses, &poses)] {
        let st = statuses(estimate);
        let input = ReportInput {
            body_poses: estimate,
            truth: Some(truth),
            statuses: &st,
            ..bare_input(&summary)
        };
        let page = render_report(&input).unwrap();
        assert!(!page.contains("NaN,") && !page.contains(",NaN"));
        section(&page, "model");
    }
}

#[test]
fn long_series_are_thinned() {
    let poses = circle(20_000);
    let st = statuses(&poses);
    let summary = summary();
    let truth = moved(&poses, 1.0);
    let input = ReportInput {
        body_poses: &poses,
        truth: Some(&truth),
        statuses: &st,
        ..bare_input(&summary)
    };
    let page = render_report(&input).unwrap();
    let longest = page
        .split("points=\"")
        .skip(1)
        .map(|rest| rest[..rest.find('"').unwrap()].split_whitespace().count())
        .max()
        .unwrap();
    assert!(longest <= 2001, "a line of {longest} points");
    assert!(page.len() < 2_000_000, "{} bytes", page.len());
}

#[test]
fn write_report_writes_the_page() {
    let run = Run::new(1.0);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("report.html");
    write_report(&path, &run.input(Alignment::Se3)).unwrap();
    let written = std::fs::read_to_string(&path).unwrap();
    assert_eq!(written, render_report(&run.input(Alignment::Se3)).unwrap());
    let leftovers: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
    assert_eq!(leftovers.len(), 1, "no temporary file left");
}

#[test]
fn a_write_into_a_missing_folder_names_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("no-such-folder").join("report.html");
    let summary = summary();
    let err = write_report(&path, &bare_input(&summary)).unwrap_err();
    let message = format!("{err:#}");
    assert!(message.contains(&path.display().to_string()), "{message}");
    assert!(err.downcast_ref::<reefmap::error::BadInput>().is_some());
}
