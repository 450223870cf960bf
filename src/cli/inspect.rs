//! `reefmap inspect INPUT [--json]`: what an EuRoC/ASL recording holds (a bag: see
//! [`super::inspect_bag`]).
//!
//! One stream per sensor folder: cameras (`kind: image`, size and encoding from the first
//! image's header only), `imu0` (`kind: imu`), `orient0` (`kind: imu`, type
//! `euroc/orientation`) and the ground truth (`kind: other`). Rates are `1 / median period`;
//! a gap is an interval between consecutive rows longer than 1.5 median periods. Also: the
//! number of synchronised camera frames (1 ms tolerance), rows of a camera's `data.csv` whose
//! image is missing, the `sensor.yaml` calibration, and warnings where the calibration and the
//! data disagree. No image is decoded.
//!
//! With `--json`, one JSON object on stdout; the stable keys are those of PRODUCT.md
//! (`streams: [{name, kind, type, count, rate_hz, width, height, encoding}]`), the others
//! (`gaps`, `synchronised_frames`, `calibration`, `warnings`, `timings`) are documented on
//! [`Report`].

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::cli::bad_input;
use crate::io::calib_files::ExportFormat;
use crate::io::euroc::{
    DEFAULT_SYNC_TOLERANCE_NS, EurocError, ReadOptions, probe_image, read_euroc,
};
use crate::rig::calib::PairOrientation;
use crate::rig::{Calibration, ImuKind, Medium};

/// A gap is an interval longer than this many median periods.
const GAP_FACTOR: f64 = 1.5;
/// At most this many gaps per stream are listed (`gap_count` counts them all).
const MAX_LISTED_GAPS: usize = 50;

/// Tell what a recording holds.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// An EuRoC/ASL folder (the folder holding `mav0/`, or `mav0/` itself), or a ROS 2 bag
    /// (an `.mcap` file or a rosbag2 folder).
    pub input: PathBuf,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Write the recording's calibration (its `sensor.yaml` files, or a bag's `camera_info`
    /// and `/tf_static`) to this file.
    #[arg(long, value_name = "FILE")]
    pub export_calib: Option<PathBuf>,
    /// The format of `--export-calib`: reefmap's file, or a Kalibr camchain (with an IMU,
    /// name it `PREFIX-camchain-imucam.yaml`: `PREFIX-imu.yaml` is written beside it).
    #[arg(long, value_enum, default_value_t = ExportFormat::Reefmap)]
    pub export_format: ExportFormat,
}

impl Args {
    /// Write the calibration `--export-calib` asks for.
    fn export(&self, calib: Option<&Calibration>, why_none: Option<&str>) -> anyhow::Result<()> {
        let Some(path) = &self.export_calib else {
            return Ok(());
        };
        let calib = calib.ok_or_else(|| {
            bad_input(
                &self.input,
                format!(
                    "--export-calib: the recording carries no calibration{}",
                    why_none.map(|w| format!(" ({w})")).unwrap_or_default()
                ),
            )
        })?;
        crate::io::calib_files::export_calibration(calib, path, self.export_format)?;
        Ok(())
    }
}

impl Args {
    /// Inspect the recording and print the report (a table, or JSON with `--json`).
    ///
    /// # Errors
    /// Bad input (exit code 2) naming the file when the folder, a CSV or a `sensor.yaml` is
    /// missing or malformed; I/O errors writing stdout.
    pub fn run(&self) -> anyhow::Result<()> {
        let started = Instant::now();
        let ms = || Timings {
            total_ms: started.elapsed().as_secs_f64() * 1e3,
        };
        if crate::io::bag::is_bag(&self.input) {
            let (report, calib) = super::inspect_bag::inspect_bag(&self.input)
                .map_err(|e| bad_input(&e.path, &e.kind))?;
            self.export(calib.as_ref(), report.calibration_problem.as_deref())?;
            let report = super::inspect_bag::BagReport {
                timings: ms(),
                ..report
            };
            return self.print(&report, || super::inspect_bag::render_bag_table(&report));
        }
        let (report, calib) = inspect(&self.input).map_err(|e| bad_input(&e.path, &e.kind))?;
        self.export(
            calib.as_ref(),
            Some("no sensor.yaml in every camera folder"),
        )?;
        let report = Report {
            timings: ms(),
            ..report
        };
        self.print(&report, || render_table(&report))
    }

    /// The report on stdout: one JSON object with `--json`, else the table.
    fn print<T: Serialize>(
        &self,
        report: &T,
        table: impl FnOnce() -> String,
    ) -> anyhow::Result<()> {
        let mut out = std::io::stdout().lock();
        if self.json {
            serde_json::to_writer(&mut out, report)?;
            writeln!(out)?;
        } else {
            write!(out, "{}", table())?;
        }
        out.flush()?;
        Ok(())
    }
}

/// The `--json` object.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub input: String,
    /// Always `euroc` for now.
    pub format: &'static str,
    /// The `mav0/` folder.
    pub root: String,
    pub streams: Vec<StreamReport>,
    /// Every stream's gaps (up to 50 per stream), in stream order.
    pub gaps: Vec<GapReport>,
    /// Camera frames matched across all cameras within `sync_tolerance_ms`.
    pub synchronised_frames: usize,
    pub sync_tolerance_ms: f64,
    /// From the `sensor.yaml` files, when every camera has one.
    pub calibration: Option<CalibrationReport>,
    /// Disagreements between the calibration and the data, missing images.
    pub warnings: Vec<String>,
    pub timings: Timings,
}

/// One stream.
#[derive(Debug, Clone, Serialize)]
pub struct StreamReport {
    pub name: String,
    /// `image`, `imu` or `other`.
    pub kind: &'static str,
    /// `euroc/image`, `euroc/imu`, `euroc/orientation` or `euroc/ground_truth`.
    #[serde(rename = "type")]
    pub type_name: &'static str,
    pub count: usize,
    /// `1 / median period`; `null` with fewer than 2 rows.
    pub rate_hz: Option<f64>,
    /// Image streams: from the first image's header; else `null`.
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// Image streams: `mono8`, `mono16`, `rgb8` or `rgba8`; else `null`.
    pub encoding: Option<&'static str>,
    pub start_ns: Option<i64>,
    pub end_ns: Option<i64>,
    pub duration_s: Option<f64>,
    pub gap_count: usize,
    /// Image streams: rows of `data.csv` (≥ `count`) and those whose image is missing.
    pub listed_rows: Option<usize>,
    pub missing_images: Option<usize>,
    pub folder: String,
}

/// One interval longer than 1.5 median periods between consecutive rows of a stream.
#[derive(Debug, Clone, Serialize)]
pub struct GapReport {
    pub stream: String,
    pub after_ns: i64,
    pub before_ns: i64,
    pub duration_s: f64,
    pub median_period_s: f64,
}

/// The calibration, in the keys of `calibrate --json`.
#[derive(Debug, Clone, Serialize)]
pub struct CalibrationReport {
    pub medium: &'static str,
    pub cameras: Vec<CameraReport>,
    /// Each camera paired with cam0.
    pub pairs: Vec<PairReport>,
    pub imu: Option<ImuReport>,
}

#[derive(Debug, Clone, Serialize)]
pub struct CameraReport {
    pub name: String,
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// `[k1, k2, p1, p2, k3]`.
    pub dist: [f64; 5],
    pub rate_hz: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct PairReport {
    pub reference: String,
    pub other: String,
    /// `horizontal`, `vertical` or `axial`.
    pub orientation: &'static str,
    pub baseline_m: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct ImuReport {
    /// `gyro_accel` or `orientation`.
    pub kind: &'static str,
    pub rate_hz: f64,
    pub gyro_noise_density_rad_s_sqrt_hz: f64,
    pub gyro_random_walk_rad_s2_sqrt_hz: f64,
    pub accel_noise_density_m_s2_sqrt_hz: f64,
    pub accel_random_walk_m_s3_sqrt_hz: f64,
    pub orientation_noise_rad: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Timings {
    pub total_ms: f64,
}

/// Median period and gaps of a sorted list of timestamps.
struct Timing {
    median_period_ns: Option<i64>,
    gaps: Vec<(i64, i64)>,
}

fn timing(stamps: &[i64]) -> Timing {
    let mut deltas: Vec<i64> = stamps
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .collect();
    if deltas.is_empty() {
        return Timing {
            median_period_ns: None,
            gaps: Vec::new(),
        };
    }
    deltas.sort_unstable();
    let n = deltas.len();
    let median = if n % 2 == 1 {
        deltas[n / 2]
    } else {
        deltas[n / 2 - 1] + (deltas[n / 2] - deltas[n / 2 - 1]) / 2
    };
    let limit = GAP_FACTOR * median as f64;
    let gaps = stamps
        .windows(2)
        .filter(|w| w[1].saturating_sub(w[0]) as f64 > limit)
        .map(|w| (w[0], w[1]))
        .collect();
    Timing {
        median_period_ns: Some(median).filter(|m| *m > 0),
        gaps,
    }
}

/// Everything about one stream except what is kind-specific.
fn stream_report(
    name: &str,
    kind: &'static str,
    type_name: &'static str,
    folder: &Path,
    stamps: &[i64],
    gaps: &mut Vec<GapReport>,
) -> StreamReport {
    let t = timing(stamps);
    for &(after_ns, before_ns) in t.gaps.iter().take(MAX_LISTED_GAPS) {
        gaps.push(GapReport {
            stream: name.to_string(),
            after_ns,
            before_ns,
            duration_s: before_ns.saturating_sub(after_ns) as f64 * 1e-9,
            median_period_s: t.median_period_ns.unwrap_or(0) as f64 * 1e-9,
        });
    }
    let start_ns = stamps.first().copied();
    let end_ns = stamps.last().copied();
    StreamReport {
        name: name.to_string(),
        kind,
        type_name,
        count: stamps.len(),
        rate_hz: t.median_period_ns.map(|p| 1e9 / p as f64),
        width: None,
        height: None,
        encoding: None,
        start_ns,
        end_ns,
        duration_s: start_ns
            .zip(end_ns)
            .map(|(a, b)| b.saturating_sub(a) as f64 * 1e-9),
        gap_count: t.gaps.len(),
        listed_rows: None,
        missing_images: None,
        folder: folder.display().to_string(),
    }
}

/// Build the report (timings left at 0).
///
/// # Errors
/// The reader's error, or the first image whose header cannot be read.
pub fn inspect(input: &Path) -> Result<(Report, Option<Calibration>), EurocError> {
    let rec = read_euroc(input, &ReadOptions::default())?;
    let mut streams = Vec::new();
    let mut gaps = Vec::new();
    let mut warnings = Vec::new();

    for cam in &rec.cameras {
        let stamps: Vec<i64> = cam.entries.iter().map(|e| e.t_ns).collect();
        let mut s = stream_report(
            &cam.name,
            "image",
            "euroc/image",
            &cam.folder,
            &stamps,
            &mut gaps,
        );
        if let Some(first) = cam.entries.first() {
            let info = probe_image(first.source.path())?;
            s.width = Some(info.width);
            s.height = Some(info.height);
            s.encoding = Some(info.encoding.as_str());
            if let Some(c) = &cam.calibration
                && (c.camera.width, c.camera.height) != (info.width, info.height)
            {
                warnings.push(format!(
                    "{}: sensor.yaml resolution {}x{} but images are {}x{}",
                    cam.name, c.camera.width, c.camera.height, info.width, info.height
                ));
            }
        }
        if let (Some(c), Some(measured)) = (&cam.calibration, s.rate_hz)
            && let Some(stated) = c.rate_hz
            && (measured - stated).abs() > 0.05 * stated
        {
            warnings.push(format!(
                "{}: sensor.yaml rate {stated} Hz but images come at {measured:.3} Hz",
                cam.name
            ));
        }
        s.listed_rows = Some(cam.listed_rows);
        s.missing_images = Some(cam.missing_images());
        if cam.missing_images() > 0 {
            warnings.push(format!(
                "{}: data.csv lists {} rows but only {} images exist in data/",
                cam.name,
                cam.listed_rows,
                cam.entries.len()
            ));
        }
        streams.push(s);
    }
    if let Some(imu) = &rec.imu {
        let stamps: Vec<i64> = imu.samples.iter().map(|s| s.t_ns).collect();
        let s = stream_report(
            &imu.name,
            "imu",
            "euroc/imu",
            &imu.folder,
            &stamps,
            &mut gaps,
        );
        if let (Some(c), Some(measured)) = (&imu.calibration, s.rate_hz)
            && (measured - c.rate_hz).abs() > 0.05 * c.rate_hz
        {
            warnings.push(format!(
                "{}: sensor.yaml rate {} Hz but samples come at {measured:.3} Hz",
                imu.name, c.rate_hz
            ));
        }
        streams.push(s);
    }
    if let Some(o) = &rec.orientation {
        let stamps: Vec<i64> = o.samples.iter().map(|s| s.t_ns).collect();
        streams.push(stream_report(
            &o.name,
            "imu",
            "euroc/orientation",
            &o.folder,
            &stamps,
            &mut gaps,
        ));
    }
    if let Some(gt) = &rec.ground_truth {
        let stamps: Vec<i64> = gt.states.iter().map(|s| s.t_ns).collect();
        streams.push(stream_report(
            &gt.name,
            "other",
            "euroc/ground_truth",
            &gt.folder,
            &stamps,
            &mut gaps,
        ));
    }

    Ok((
        Report {
            input: input.display().to_string(),
            format: "euroc",
            root: rec.root.display().to_string(),
            streams,
            gaps,
            synchronised_frames: rec.synchronised(DEFAULT_SYNC_TOLERANCE_NS).len(),
            sync_tolerance_ms: DEFAULT_SYNC_TOLERANCE_NS as f64 * 1e-6,
            calibration: rec.calibration.as_ref().map(calibration_report),
            warnings,
            timings: Timings { total_ms: 0.0 },
        },
        rec.calibration,
    ))
}

pub(crate) fn calibration_report(calib: &Calibration) -> CalibrationReport {
    let cameras = calib
        .cameras
        .iter()
        .map(|c| CameraReport {
            name: c.camera.name.clone(),
            width: c.camera.width,
            height: c.camera.height,
            fx: c.camera.fx,
            fy: c.camera.fy,
            cx: c.camera.cx,
            cy: c.camera.cy,
            dist: c.camera.dist.into(),
            rate_hz: c.rate_hz,
        })
        .collect();
    let name = |i: usize| {
        calib
            .cameras
            .get(i)
            .map(|c| c.camera.name.clone())
            .unwrap_or_default()
    };
    let pairs = calib
        .pairs_with_reference()
        .into_iter()
        .map(|p| PairReport {
            reference: name(0),
            other: name(p.other),
            orientation: match p.orientation {
                PairOrientation::Horizontal => "horizontal",
                PairOrientation::Vertical => "vertical",
                PairOrientation::Axial => "axial",
            },
            baseline_m: p.baseline_m,
        })
        .collect();
    CalibrationReport {
        medium: match calib.medium {
            Medium::Air => "air",
            Medium::Water => "water",
        },
        cameras,
        pairs,
        imu: calib.imu.as_ref().map(|i| ImuReport {
            kind: match i.kind {
                ImuKind::GyroAccel => "gyro_accel",
                ImuKind::Orientation => "orientation",
            },
            rate_hz: i.rate_hz,
            gyro_noise_density_rad_s_sqrt_hz: i.noise.gyro_noise_density_rad_s_sqrt_hz,
            gyro_random_walk_rad_s2_sqrt_hz: i.noise.gyro_random_walk_rad_s2_sqrt_hz,
            accel_noise_density_m_s2_sqrt_hz: i.noise.accel_noise_density_m_s2_sqrt_hz,
            accel_random_walk_m_s3_sqrt_hz: i.noise.accel_random_walk_m_s3_sqrt_hz,
            orientation_noise_rad: i.noise.orientation_noise_rad,
        }),
    }
}

fn or_dash<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "-".to_string(), |v| v.to_string())
}

/// The human-readable report.
fn render_table(r: &Report) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "EuRoC/ASL recording {}", r.root);
    let _ = writeln!(
        s,
        "{:<30} {:<6} {:<19} {:>8} {:>9} {:>10} {:<8} {:>10} {:>5}",
        "stream", "kind", "type", "count", "rate_hz", "size", "encoding", "duration_s", "gaps"
    );
    for st in &r.streams {
        let size = match (st.width, st.height) {
            (Some(w), Some(h)) => format!("{w}x{h}"),
            _ => "-".to_string(),
        };
        let _ = writeln!(
            s,
            "{:<30} {:<6} {:<19} {:>8} {:>9} {:>10} {:<8} {:>10} {:>5}",
            st.name,
            st.kind,
            st.type_name,
            st.count,
            or_dash(st.rate_hz.map(|v| format!("{v:.2}"))),
            size,
            or_dash(st.encoding),
            or_dash(st.duration_s.map(|v| format!("{v:.2}"))),
            st.gap_count
        );
    }
    let _ = writeln!(
        s,
        "synchronised camera frames: {} (tolerance {} ms)",
        r.synchronised_frames, r.sync_tolerance_ms
    );
    match &r.calibration {
        Some(c) => {
            let _ = writeln!(s, "calibration (sensor.yaml, medium {}):", c.medium);
            for cam in &c.cameras {
                let _ = writeln!(
                    s,
                    "  {:<8} {}x{}  fx {:.3} fy {:.3} cx {:.3} cy {:.3}  dist {:?}",
                    cam.name, cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, cam.dist
                );
            }
            for p in &c.pairs {
                let _ = writeln!(
                    s,
                    "  {}-{}: {} baseline {:.4} m",
                    p.reference, p.other, p.orientation, p.baseline_m
                );
            }
            if let Some(imu) = &c.imu {
                let _ = if imu.kind == "orientation" {
                    writeln!(
                        s,
                        "  imu: orientation {} Hz, noise {:.3e} rad",
                        imu.rate_hz, imu.orientation_noise_rad
                    )
                } else {
                    writeln!(
                        s,
                        "  imu: {} {} Hz, gyro {:.3e} rad/s/sqrt(Hz), accel {:.3e} m/s^2/sqrt(Hz)",
                        imu.kind,
                        imu.rate_hz,
                        imu.gyro_noise_density_rad_s_sqrt_hz,
                        imu.accel_noise_density_m_s2_sqrt_hz
                    )
                };
            }
        }
        None if r.streams.iter().any(|st| st.kind == "image") => {
            let _ = writeln!(s, "calibration: none (not every camera has a sensor.yaml)");
        }
        None => {
            let _ = writeln!(s, "calibration: none (no cameras)");
        }
    }
    if r.gaps.is_empty() {
        let _ = writeln!(s, "gaps: none");
    } else {
        let _ = writeln!(s, "gaps (longer than {GAP_FACTOR} median periods):");
        for g in &r.gaps {
            let _ = writeln!(
                s,
                "  {:<30} {:.6} s after t = {} ns (median period {:.6} s)",
                g.stream, g.duration_s, g.after_ns, g.median_period_s
            );
        }
    }
    for w in &r.warnings {
        let _ = writeln!(s, "warning: {w}");
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_rate_and_gaps() {
        let stamps = [0, 10, 20, 30, 60, 70, 71];
        let t = timing(&stamps);
        assert_eq!(t.median_period_ns, Some(10));
        assert_eq!(t.gaps, vec![(30, 60)]);
        assert!(timing(&[5]).median_period_ns.is_none());
        assert!(timing(&[]).gaps.is_empty());
        // Extreme stamps from a broken file must not overflow.
        assert_eq!(timing(&[i64::MIN, 0, i64::MAX]).gaps.len(), 0);
    }
}
