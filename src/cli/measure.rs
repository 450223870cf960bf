//! `reefmap measure CLOUD.ply --a X,Y,Z --b X,Y,Z [--radius 0.06] [--snap marker|nearest]
//! [--json]`: the distance between two picked points of a point cloud (issue 6, the paper's
//! check with two survey markers a known distance apart).
//!
//! Each rough pick (world coordinates, metres, e.g. read off in CloudCompare) is refined before
//! measuring: `marker` (the default) finds the centre of the survey marker (a bright disc in a
//! dark ring) within `--radius` of the pick ([`crate::map::locate_marker`]); `nearest` snaps it to
//! the nearest cloud point ([`crate::map::measure_distance`]). The distance is the Euclidean one
//! between the refined points.
//!
//! With `--json`, one object on stdout: `distance_m`, `a` and `b` (each `x`, `y`, `z`, `points`:
//! points of the marker's disc, 1 for `nearest`, and `offset_m`: how far the pick moved), `snap`.

use std::path::PathBuf;

use nalgebra::Vector3;
use serde::Serialize;

use super::{bad_argument, bad_input};
use crate::io::ply::read_cloud_ply;
use crate::map::{CloudPoint, MapError, locate_marker, measure_distance};

/// How a pick is refined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Snap {
    /// The centre of the survey marker near the pick.
    Marker,
    /// The nearest cloud point.
    Nearest,
}

/// The distance between two picked points of a point cloud.
#[derive(Debug, clap::Args)]
#[command(allow_negative_numbers = true)]
pub struct Args {
    /// The point cloud: a PLY, ASCII or binary (`cloud.ply` of `reefmap process`).
    pub cloud: PathBuf,
    /// First pick, `X,Y,Z` in metres (world frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_pick, allow_hyphen_values = true)]
    pub a: Vector3<f64>,
    /// Second pick, `X,Y,Z` in metres (world frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_pick, allow_hyphen_values = true)]
    pub b: Vector3<f64>,
    /// Search radius about each pick for `--snap marker` (m).
    #[arg(long, default_value_t = 0.06)]
    pub radius: f64,
    /// How picks are refined: the marker's centre or the nearest cloud point.
    #[arg(long, value_enum, default_value_t = Snap::Marker)]
    pub snap: Snap,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// `X,Y,Z` (three finite numbers, commas, optional spaces).
fn parse_pick(text: &str) -> Result<Vector3<f64>, String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [x, y, z] = parts.as_slice() else {
        return Err(format!("expected X,Y,Z in metres, got {text:?}"));
    };
    let num = |v: &str| match v.parse::<f64>() {
        Ok(n) if n.is_finite() => Ok(n),
        _ => Err(format!("{v:?} in {text:?} is not a finite number")),
    };
    Ok(Vector3::new(num(x)?, num(y)?, num(z)?))
}

/// One refined pick in the report.
#[derive(Debug, Serialize)]
struct End {
    x: f64,
    y: f64,
    z: f64,
    points: usize,
    offset_m: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    distance_m: f64,
    a: End,
    b: End,
    snap: Snap,
}

impl Args {
    pub fn run(&self) -> anyhow::Result<()> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(bad_argument(format!(
                "--radius {}: must be a positive number of metres",
                self.radius
            )));
        }
        let ply = read_cloud_ply(&self.cloud).map_err(|e| bad_input(&self.cloud, e))?;
        if ply.points.is_empty() {
            return Err(bad_input(&self.cloud, "the point cloud has no points"));
        }
        if self.snap == Snap::Marker && ply.colors.is_none() {
            return Err(bad_input(
                &self.cloud,
                "the cloud has no colours: --snap marker needs intensities (use --snap nearest)",
            ));
        }
        let cloud: Vec<CloudPoint> = ply
            .points
            .iter()
            .enumerate()
            .map(|(i, &p)| CloudPoint {
                p_in_world: p,
                normal: ply
                    .normals
                    .as_ref()
                    .and_then(|n| n.get(i).copied())
                    .unwrap_or_else(Vector3::zeros),
                color: ply
                    .colors
                    .as_ref()
                    .and_then(|c| c.get(i).copied())
                    .unwrap_or([0; 3]),
                weight: 1.0,
                count: 1,
            })
            .collect();
        let end = |p: Vector3<f64>, points, offset_m| End {
            x: p.x,
            y: p.y,
            z: p.z,
            points,
            offset_m,
        };
        let report = match self.snap {
            Snap::Marker => {
                let locate = |flag: &str, pick: Vector3<f64>| {
                    locate_marker(&cloud, pick, self.radius).map_err(|e| match e {
                        e @ (MapError::NothingNearPick { .. } | MapError::NoMarker { .. }) => {
                            bad_input(&self.cloud, format!("{flag}: {e}"))
                        }
                        other => anyhow::Error::new(other),
                    })
                };
                let (fa, fb) = (locate("--a", self.a)?, locate("--b", self.b)?);
                Report {
                    distance_m: (fa.centre_in_world - fb.centre_in_world).norm(),
                    a: end(fa.centre_in_world, fa.points, fa.offset_m),
                    b: end(fb.centre_in_world, fb.points, fb.offset_m),
                    snap: self.snap,
                }
            }
            Snap::Nearest => {
                let m = measure_distance(&cloud, self.a, self.b)
                    .map_err(|e| bad_input(&self.cloud, e))?;
                Report {
                    distance_m: m.distance_m,
                    a: end(m.a_snapped, 1, m.a_offset_m),
                    b: end(m.b_snapped, 1, m.b_offset_m),
                    snap: self.snap,
                }
            }
        };
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
        } else {
            let show = |e: &End| {
                format!(
                    "({:.4}, {:.4}, {:.4}) [{} points, moved {:.1} mm]",
                    e.x,
                    e.y,
                    e.z,
                    e.points,
                    e.offset_m * 1e3
                )
            };
            println!(
                "{:.4} m between {} and {}",
                report.distance_m,
                show(&report.a),
                show(&report.b)
            );
        }
        Ok(())
    }
}
