//! `reefmap mesh MAP [--level L] [--radius CELLS] --out FILE [--points] [--json]`: a mesh
//! (surface nets, see [`crate::map::mesh`]; kernel radius `CELLS`, default 1.5) or, with
//! `--points`, the fused point cloud with normals, from a saved `map.octree` at level `L`
//! (0 = root; default the finest). `.ply` gives binary little-endian PLY, `.obj` Wavefront OBJ
//! (meshes only).
//!
//! With `--json`, one object on stdout: `vertices` (points with `--points`), `triangles`,
//! `level`, `cell_size_m`, `ms` (reading the level and meshing, without file I/O).

use std::path::PathBuf;
use std::time::Instant;

use serde::Serialize;

use super::{bad_argument, bad_input};
use crate::io::ply::write_cloud_ply;
use crate::map::{MapError, MeshParams, Octree, extract_mesh};

/// A mesh or point cloud from a saved octree.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The saved octree (`map.octree` of `reefmap process`).
    pub map: PathBuf,
    /// Octree level (0 = root); default the finest.
    #[arg(long)]
    pub level: Option<u32>,
    /// Output file: `.ply` or `.obj`.
    #[arg(long)]
    pub out: PathBuf,
    /// Kernel radius of the mesh's signed distance, in cells of the level: larger closes more
    /// holes, smaller keeps more relief. Default 1.5, as `reefmap process` uses.
    #[arg(long, value_name = "CELLS")]
    pub radius: Option<f64>,
    /// Write the fused point cloud (with normals) instead of a mesh.
    #[arg(long)]
    pub points: bool,
    /// Print one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ply,
    Obj,
}

#[derive(Debug, Serialize)]
struct Report {
    vertices: usize,
    triangles: usize,
    level: u32,
    cell_size_m: f64,
    ms: f64,
}

impl Args {
    fn format(&self) -> anyhow::Result<Format> {
        let ext = self
            .out
            .extension()
            .map(|e| e.to_string_lossy().to_lowercase());
        match (ext.as_deref(), self.points) {
            (Some("ply"), _) => Ok(Format::Ply),
            (Some("obj"), false) => Ok(Format::Obj),
            (Some("obj"), true) => Err(bad_argument(format!(
                "--out {}: point clouds are written as .ply",
                self.out.display()
            ))),
            _ => Err(bad_argument(format!(
                "--out {}: the extension must be .ply or .obj",
                self.out.display()
            ))),
        }
    }

    pub fn run(&self) -> anyhow::Result<()> {
        let format = self.format()?;
        let octree = Octree::load(&self.map).map_err(|e| match e {
            MapError::BadFile { reason, .. } => bad_input(&self.map, reason),
            MapError::Io { source, .. } => bad_input(&self.map, source),
            other => bad_input(&self.map, other),
        })?;
        let level = self.level.unwrap_or(octree.finest_level());
        if level > octree.finest_level() {
            return Err(bad_argument(format!(
                "--level {level} is deeper than the octree's finest level {}",
                octree.finest_level()
            )));
        }
        let params = MeshParams {
            radius_cells: self.radius.unwrap_or(MeshParams::default().radius_cells),
        };
        if !(params.radius_cells.is_finite() && params.radius_cells > 0.0) {
            return Err(bad_argument(format!(
                "--radius {}: the kernel radius must be a positive number of cells",
                params.radius_cells
            )));
        }
        if self.points && self.radius.is_some() {
            return Err(bad_argument("--radius applies to meshes, not to --points"));
        }
        let start = Instant::now();
        let report = if self.points {
            let cloud = octree.points_at_level(level)?;
            let ms = start.elapsed().as_secs_f64() * 1e3;
            let points: Vec<_> = cloud.iter().map(|p| p.p_in_world).collect();
            let normals: Vec<_> = cloud.iter().map(|p| p.normal).collect();
            let colors: Vec<_> = cloud.iter().map(|p| p.color).collect();
            write_cloud_ply(&self.out, &points, Some(&normals), Some(&colors))
                .map_err(|e| anyhow::anyhow!("{}: {e}", self.out.display()))?;
            Report {
                vertices: cloud.len(),
                triangles: 0,
                level,
                cell_size_m: octree.cell_size_m(level),
                ms,
            }
        } else {
            let mesh = extract_mesh(&octree, level, &params)?;
            let ms = start.elapsed().as_secs_f64() * 1e3;
            match format {
                Format::Ply => mesh.write_ply(&self.out),
                Format::Obj => mesh.write_obj(&self.out),
            }
            .map_err(|e| anyhow::anyhow!("{}: {e}", self.out.display()))?;
            Report {
                vertices: mesh.vertices.len(),
                triangles: mesh.triangles.len(),
                level,
                cell_size_m: octree.cell_size_m(level),
                ms,
            }
        };
        if self.json {
            println!("{}", serde_json::to_string(&report)?);
        } else {
            println!(
                "{} vertices, {} triangles at level {} ({:.3} m cells) in {:.1} ms -> {}",
                report.vertices,
                report.triangles,
                report.level,
                report.cell_size_m,
                report.ms,
                self.out.display()
            );
        }
        Ok(())
    }
}
