//! `reefmap calibrate IMAGES... --board COLSxROWS --square S [--right IMAGES...] [--below
//! IMAGES...] [--medium water|air] [--k3] [--format reefmap|kalibr] --out FILE [--debug DIR]
//! [--json]`: Zhang calibration of one camera, a stereo pair or an L-shaped triple from
//! chessboard views ([`crate::calibrate`]); writes a calibration file.

use std::path::PathBuf;

use crate::calibrate::detect::BoardSize;
use crate::calibrate::zhang::CalibParams;
use crate::calibrate::{CalibrateConfig, calibrate};
use crate::error::bad_argument;
use crate::io::calib_files::{ExportFormat, export_calibration};
use crate::rig::Medium;

/// Where the board was seen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MediumArg {
    Water,
    Air,
}

/// Calibrate a camera, a stereo pair or an L-shaped triple from chessboard views.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// cam0's images of the board (one per capture).
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// The board's inner corners, columns x rows (OpenCV's patternSize), e.g. 9x6.
    #[arg(long, value_parser = parse_board)]
    pub board: BoardSize,
    /// The side of a square (m).
    #[arg(long)]
    pub square: f64,
    /// cam1's images (beside cam0), one per capture, in the order of IMAGES.
    #[arg(long, num_args = 1..)]
    pub right: Vec<PathBuf>,
    /// cam2's images (below cam0: the L-shaped rig's third camera), in the order of IMAGES.
    #[arg(long, num_args = 1..)]
    pub below: Vec<PathBuf>,
    /// Where the board was seen (written into the calibration).
    #[arg(long, value_enum, default_value_t = MediumArg::Water)]
    pub medium: MediumArg,
    /// Estimate k3 too (wide lenses; off for narrow ones).
    #[arg(long)]
    pub k3: bool,
    /// The calibration file's format.
    #[arg(long, value_enum, default_value_t = ExportFormat::Reefmap)]
    pub format: ExportFormat,
    /// The calibration file to write.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the corners found on every view into this folder.
    #[arg(long)]
    pub debug: Option<PathBuf>,
    /// Print the result as one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn parse_board(s: &str) -> Result<BoardSize, String> {
    let (c, r) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("{s:?}: columns x rows of inner corners, e.g. 9x6"))?;
    let parse = |v: &str| {
        v.trim()
            .parse::<usize>()
            .map_err(|_| format!("{s:?}: columns x rows of inner corners, e.g. 9x6"))
    };
    Ok(BoardSize {
        cols: parse(c)?,
        rows: parse(r)?,
    })
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        if !self.below.is_empty() && self.right.is_empty() {
            return Err(bad_argument(
                "--below needs --right: the L-shaped rig's pair first",
            ));
        }
        let mut images = vec![self.images.clone()];
        for list in [&self.right, &self.below] {
            if !list.is_empty() {
                images.push(list.clone());
            }
        }
        let (calib, report) = calibrate(&CalibrateConfig {
            images,
            board: self.board,
            square_m: self.square,
            medium: match self.medium {
                MediumArg::Water => Medium::Water,
                MediumArg::Air => Medium::Air,
            },
            params: CalibParams {
                k3: self.k3,
                ..CalibParams::default()
            },
            debug: self.debug.clone(),
        })?;
        let written = export_calibration(&calib, &self.out, self.format)?;
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
            return Ok(());
        }
        let found: Vec<String> = report
            .found
            .iter()
            .enumerate()
            .map(|(k, f)| format!("cam{k} {f}/{}", self.images.len()))
            .collect();
        println!("board found: {}", found.join(", "));
        for c in &report.cameras {
            println!(
                "{}: fx {:.2} fy {:.2} cx {:.2} cy {:.2} dist [{:.4}, {:.4}, {:.5}, {:.5}, {:.4}], {} views, RMS {:.3} px",
                c.name,
                c.fx,
                c.fy,
                c.cx,
                c.cy,
                c.dist[0],
                c.dist[1],
                c.dist[2],
                c.dist[3],
                c.dist[4],
                c.views_used,
                c.rms_px
            );
        }
        for p in &report.pairs {
            println!(
                "cam{}: {} of cam0, baseline {:.4} m",
                p.camera, p.orientation, p.baseline_m
            );
        }
        for row in report.images.iter().filter(|r| r.note.is_some()) {
            println!(
                "{}: {}",
                row.image.display(),
                row.note.as_deref().unwrap_or_default()
            );
        }
        println!(
            "RMS {:.3} px; wrote {}",
            report.rms_px,
            written
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        Ok(())
    }
}
