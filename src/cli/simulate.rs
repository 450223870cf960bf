//! `reefmap simulate --rig RIG --out DIR [--seconds S] [--fps F] [--seed N] [--water clear|turbid]
//! [--blackout START:LEN]... [--jolt T]... [--sediment START:LEN]... [--markers D]`: write a synthetic dive with exact ground truth as an
//! EuRoC/ASL folder.

use std::path::PathBuf;

use anyhow::Context;

use super::{bad_argument, bad_input};
use crate::rig::rigfile::{Rig, RigError};
use crate::sim::{Blackout, DiveFormat, Sediment, SimError, SimParams, WaterKind, simulate};

/// Write a synthetic reef dive with ground truth (EuRoC/ASL folder, groundtruth.tum,
/// groundtruth_cam0.tum, truth/seabed.ply).
#[derive(Debug, clap::Args)]
pub struct Args {
    /// A shipped rig (aquasensor-v1, aquasensor-v2, euroc, rov-mono) or a rig .toml file.
    #[arg(long, default_value = "aquasensor-v1")]
    pub rig: String,
    /// Output folder (created; what an earlier run left there is replaced at the end).
    #[arg(long)]
    pub out: PathBuf,
    /// Dive length in seconds.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Frame rate (default: the rig's camera rate).
    #[arg(long)]
    pub fps: Option<f64>,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Water preset.
    #[arg(long, value_enum, default_value_t = WaterKind::Clear)]
    pub water: WaterKind,
    /// Textureless frames from START for LEN seconds (from the dive start; repeatable): every
    /// camera sees only the water's veiling light, as in a sediment cloud. E.g. 4.25:1.5.
    #[arg(long, value_name = "START:LEN")]
    pub blackout: Vec<Blackout>,
    /// A knock centred at T seconds (repeatable): a smooth 1 s bump of 17 deg roll and 20 cm
    /// sway, in the ground truth and the IMU. Centre it in a 1.5 s blackout (T = START + 0.75)
    /// to test IMU aiding through textureless frames.
    #[arg(long, value_name = "T")]
    pub jolt: Vec<f64>,
    /// Start with a turn on the spot: the diver starts turned 90 deg and turns back over S
    /// seconds while holding the place, then swims (a mostly rotating start for the monocular
    /// initialisation). 0: none.
    #[arg(long, default_value_t = 0.0)]
    pub spin_start: f64,
    /// The diver's forward speed along the transect (m/s; 0: hovering over one spot).
    #[arg(long, value_name = "M/S", default_value_t = crate::sim::motion::MotionParams::default().speed_m_s)]
    pub speed: f64,
    /// A near-bottom sediment plume from START for LEN seconds (from the dive start;
    /// repeatable): a soft-edged brown-grey cloud of silt rises from the seabed, grows and
    /// drifts across part of the view, the reef partly visible through it; sim.json lists the
    /// stretches (`sediment`) and the frames that hold sediment per camera
    /// (`sediment_frames`). E.g. 3:3.
    #[arg(long, value_name = "START:LEN")]
    pub sediment: Vec<Sediment>,
    /// Paint two flat survey markers (white disc of 3 cm radius in a black ring to 4.5 cm) D
    /// metres apart on the reef, both in view around mid-dive; sim.json records their true
    /// centres (`markers`) and 3D distance (`marker_distance_m`). E.g. 0.635.
    #[arg(long, value_name = "D")]
    pub markers: Option<f64>,
    /// Scale the IMU's initial gyro and accelerometer biases (default 1; per axis N(0, 0.004
    /// rad/s) and N(0, 0.03 m/s²) at 1). E.g. 4 for a poorly calibrated accelerometer.
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    pub imu_bias_scale: f64,
    /// Write the dive as an EuRoC/ASL folder (`mav0/`) or as a ROS 2 bag (`dive.mcap`:
    /// images, camera info, IMU, `/tf_static`, ground truth on `/gt/pose`); the truth files
    /// beside it either way.
    #[arg(long, value_enum, default_value_t = DiveFormat::Euroc)]
    pub format: DiveFormat,
    /// Instead of a dive, N chessboard captures by every camera of the rig, for `reefmap
    /// calibrate`: a 9x6 board (inner corners) of 5 cm squares held 0.6-1.1 m in front of the
    /// rig, tilted, some cut by a border; in air with `--water clear`, in turbid water with lamp
    /// falloff, blur and noise with `--water turbid`. Writes `DIR/board/camK/NNN.png` and the
    /// true calibration `DIR/board/truth.yaml`.
    #[arg(long, value_name = "N")]
    pub board_views: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Print one JSON object with what was written and the timings.
    #[arg(long)]
    pub json: bool,
}

/// Map a rig loading error to bad input about the right file.
pub fn rig_error(rig: &str, err: RigError) -> anyhow::Error {
    match err {
        RigError::Calib { path, source } => bad_input(path, source),
        other => bad_input(rig, other),
    }
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        if let Some(n) = self.board_views {
            return self.boards(n);
        }
        let report = self.render(super::progress::visible(self.quiet, self.json))?;
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
        } else if !self.quiet {
            let d = &report.dive;
            println!(
                "wrote {}: {} frames x {} cameras ({}x{}), {} inertial samples, {:.2} m of path; rendered in {:.1} s ({:.1} s in all)",
                self.out.display(),
                d.frames,
                d.cameras,
                d.width,
                d.height,
                d.imu_samples,
                d.path_length_m,
                report.render_s,
                report.wall_s
            );
        }
        Ok(())
    }

    /// `--board-views N`: the board captures and their truth.
    fn boards(&self, n: usize) -> anyhow::Result<()> {
        use crate::sim::board::{Board, BoardLook, board_capture};
        let rig = Rig::load(&self.rig).map_err(|e| rig_error(&self.rig, e))?;
        if n == 0 {
            return Err(bad_argument("--board-views 0: at least 1"));
        }
        let board = Board {
            cols: 9,
            rows: 6,
            square_m: 0.05,
        };
        let look = match self.water {
            crate::sim::WaterKind::Clear => BoardLook {
                seed: self.seed,
                ..BoardLook::default()
            },
            crate::sim::WaterKind::Turbid => BoardLook::underwater(self.seed),
        };
        let dir = self.out.join("board");
        let bar = super::progress::bar(
            super::progress::visible(self.quiet, self.json),
            "rendering",
            "captures",
        );
        bar.set_length(n as u64);
        let mut written = 0;
        for i in 0..n {
            // One capture at a time (each is several images).
            let capture = board_capture(&rig.calib, &board, i, &look, self.seed)
                .ok_or_else(|| anyhow::anyhow!("the rig has no cameras"))?;
            for (k, image) in capture.images.iter().enumerate() {
                let folder = dir.join(format!("cam{k}"));
                std::fs::create_dir_all(&folder).map_err(|e| bad_input(&folder, e))?;
                let path = folder.join(format!("{i:03}.png"));
                let mut bytes = Vec::new();
                image
                    .write_to(
                        &mut std::io::Cursor::new(&mut bytes),
                        image::ImageFormat::Png,
                    )
                    .map_err(|e| bad_input(&path, e))?;
                crate::io::atomic::write_bytes_atomic(&path, &bytes)
                    .map_err(|e| bad_input(&path, e))?;
                written += 1;
            }
            bar.inc(1);
        }
        bar.finish_and_clear();
        let truth = dir.join("truth.yaml");
        crate::io::atomic::write_bytes_atomic(&truth, rig.calib.to_yaml_string().as_bytes())
            .map_err(|e| bad_input(&truth, e))?;
        if self.json {
            println!(
                "{}",
                serde_json::json!({"captures": n, "images": written, "board": "9x6", "square_m": board.square_m, "dir": dir, "truth": truth})
            );
        } else if !self.quiet {
            println!(
                "wrote {n} board captures ({written} images, 9x6 inner corners of 0.05 m) to {}; the true calibration is {}",
                dir.display(),
                truth.display()
            );
        }
        Ok(())
    }

    /// Write the dive, with a progress bar when `show`; what was written.
    ///
    /// # Errors
    /// Bad arguments (parameters, markers), an unknown rig or bad rig files, I/O.
    pub fn render(&self, show: bool) -> anyhow::Result<crate::sim::SimReport> {
        let rig = Rig::load(&self.rig).map_err(|e| rig_error(&self.rig, e))?;
        if self.out.exists() && !self.out.is_dir() {
            return Err(bad_input(&self.out, "exists and is not a folder"));
        }
        let params = SimParams {
            seconds: self.seconds,
            fps: self.fps,
            seed: self.seed,
            water: self.water,
            blackouts: self.blackout.clone(),
            sediment: self.sediment.clone(),
            jolts: self.jolt.clone(),
            motion: crate::sim::motion::MotionParams {
                spin_start_s: self.spin_start,
                speed_m_s: self.speed,
                ..crate::sim::motion::MotionParams::default()
            },
            markers: self.markers,
            imu_bias_scale: self.imu_bias_scale,
            format: self.format,
            ..SimParams::default()
        };
        let bar = super::progress::bar(show, "rendering", "frames");
        let progress = |done: usize, total: usize| {
            if done == 0 {
                // The rate counts from the first frame, not from the world's set-up.
                bar.reset_elapsed();
            }
            bar.set_length(total as u64);
            bar.set_position(done as u64);
        };
        let report = match simulate(&rig, &params, &self.out, &progress) {
            Ok(r) => r,
            Err(
                e @ (SimError::BadParameter { .. }
                | SimError::MarkersOutOfRange { .. }
                | SimError::MarkerOffReef { .. }),
            ) => return Err(bad_argument(e)),
            Err(e) => return Err(anyhow::Error::new(e)).context("simulate"),
        };
        bar.finish_and_clear();
        Ok(report)
    }
}
