//! Trajectory files as evo reads them: TUM, EuRoC/ASL csv and KITTI odometry poses.
//!
//! - **TUM** (`t x y z qx qy qz qw`, whitespace separated, `#` comments): time in seconds,
//!   Hamilton quaternion in x y z w order (evo `file_interface.read_tum_trajectory_file`).
//! - **EuRoC csv** (`state_groundtruth_estimate0/data.csv`: `#timestamp, p_x, p_y, p_z, q_w,
//!   q_x, q_y, q_z, ...`): time in integer nanoseconds, quaternion in **w x y z** order, further
//!   columns (velocity, biases) ignored (evo `read_euroc_csv_trajectory`).
//! - **KITTI** (12 numbers a line: the 3x4 row-major matrix `[R | t]` of `world_from_cam`): no
//!   timestamps, so a KITTI trajectory is associated with another one by index, as evo's
//!   `kitti` mode does (a `times.txt` beside it plays no part there either). The rotation block
//!   is kept as written, not re-orthonormalised, because evo computes with it as written.
//!
//! The format is detected from the content: a `,` in the first data line (or a `.csv`
//! extension) means EuRoC, 8 numbers TUM, 12 numbers KITTI.
//!
//! Timestamps are kept as `f64` seconds exactly as evo holds them (the TUM field parsed as a
//! float; the EuRoC nanoseconds parsed as a float and divided by 1e9), not as the integer
//! nanoseconds used elsewhere in reefmap: the association compares time differences with
//! `max_diff`, and only the same floating-point values give the same pairs at the boundary.
//!
//! Quaternions become rotation matrices with the formula of `transformations.quaternion_matrix`
//! that evo uses (normalising by `sqrt(2 / |q|²)`); a quaternion whose norm is off 1 by more
//! than [`QUATERNION_NORM_TOLERANCE`] is rejected as a sign of a wrong column order.

use std::io;
use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// Largest accepted `| |q| - 1 |` of a file's quaternion.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-2;

/// A pose as evo holds it: a 3x3 rotation block and a translation in metres, mapping frame
/// coordinates into the world (`p_world = rotation * p_frame + translation_m`). The rotation
/// block is a rotation up to the rounding of the file it came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseMatrix {
    pub rotation: Matrix3<f64>,
    pub translation_m: Vector3<f64>,
}

impl PoseMatrix {
    /// The identity pose.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation_m: Vector3::zeros(),
        }
    }

    /// `self * other` as 4x4 matrices.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation_m: self.rotation * other.translation_m + self.translation_m,
        }
    }

    /// The inverse with the transposed rotation block (evo `lie.se3_inverse`).
    pub fn inverse(&self) -> Self {
        let r_inv = self.rotation.transpose();
        Self {
            rotation: r_inv,
            translation_m: -(r_inv * self.translation_m),
        }
    }

    /// `self⁻¹ * other` (evo `lie.relative_se3`).
    pub fn relative_to(&self, other: &Self) -> Self {
        self.inverse().compose(other)
    }

    /// Rotation matrix of a Hamilton quaternion `w + xi + yj + zk` of any non-zero norm, as
    /// `transformations.quaternion_matrix` computes it.
    pub fn rotation_from_quaternion(w: f64, x: f64, y: f64, z: f64) -> Matrix3<f64> {
        let n = w * w + x * x + y * y + z * z;
        if n < f64::EPSILON * 4.0 {
            return Matrix3::identity();
        }
        let s = (2.0 / n).sqrt();
        let q = [w * s, x * s, y * s, z * s];
        let o = |i: usize, j: usize| q[i] * q[j];
        Matrix3::new(
            1.0 - o(2, 2) - o(3, 3),
            o(1, 2) - o(3, 0),
            o(1, 3) + o(2, 0),
            o(1, 2) + o(3, 0),
            1.0 - o(1, 1) - o(3, 3),
            o(2, 3) - o(1, 0),
            o(1, 3) - o(2, 0),
            o(2, 3) + o(1, 0),
            1.0 - o(1, 1) - o(2, 2),
        )
    }
}

/// The file formats [`parse_trajectory`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TrajectoryFormat {
    /// `t x y z qx qy qz qw`, seconds.
    Tum,
    /// `timestamp_ns, px, py, pz, qw, qx, qy, qz, ...`.
    Euroc,
    /// 12 numbers: 3x4 row-major `[R | t]`, no time.
    Kitti,
}

impl TrajectoryFormat {
    /// Whether poses of this format carry timestamps.
    pub fn is_stamped(self) -> bool {
        self != Self::Kitti
    }

    /// The lower-case name (`tum`, `euroc`, `kitti`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Tum => "tum",
            Self::Euroc => "euroc",
            Self::Kitti => "kitti",
        }
    }
}

/// One pose of a trajectory: time in seconds (`None` for KITTI) and `world_from_frame`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryPose {
    pub t_s: Option<f64>,
    pub world_from_frame: PoseMatrix,
}

/// A trajectory read from a file, in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    pub format: TrajectoryFormat,
    pub poses: Vec<TrajectoryPose>,
}

/// Errors reading a trajectory file.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    #[error("cannot read: {source}")]
    Io {
        #[from]
        source: io::Error,
    },
    #[error("holds no poses")]
    Empty,
    #[error("line {line}: {problem}")]
    Line { line: usize, problem: String },
}

/// Read a trajectory file, detecting its format (a `.csv` extension means EuRoC).
///
/// # Errors
/// I/O errors, [`FormatError::Line`] naming the first malformed line, [`FormatError::Empty`].
pub fn read_trajectory(path: &Path) -> Result<Trajectory, FormatError> {
    let text = std::fs::read_to_string(path)?;
    let csv = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    parse_trajectory(&text, csv.then_some(TrajectoryFormat::Euroc))
}

/// Parse a trajectory's text; `format = None` detects it from the first data line. Blank
/// lines and lines starting with `#` are skipped.
///
/// # Errors
/// [`FormatError::Line`] naming the first malformed line (wrong number of fields, a value
/// that is not a finite number, a quaternion of norm far from 1), [`FormatError::Empty`].
///
/// # Example
/// ```
/// use reefmap::eval::formats::{parse_trajectory, TrajectoryFormat};
/// let traj = parse_trajectory("1.5 1 2 3 0 0 0 1\n", None)?;
/// assert_eq!(traj.format, TrajectoryFormat::Tum);
/// assert_eq!(traj.poses[0].t_s, Some(1.5));
/// assert_eq!(traj.poses[0].world_from_frame.translation_m.y, 2.0);
/// # Ok::<(), reefmap::eval::formats::FormatError>(())
/// ```
pub fn parse_trajectory(
    text: &str,
    format: Option<TrajectoryFormat>,
) -> Result<Trajectory, FormatError> {
    let mut format = format;
    let mut poses = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let line_no = i + 1;
        let fmt = match format {
            Some(f) => f,
            None => {
                let f = detect(line).ok_or_else(|| FormatError::Line {
                    line: line_no,
                    problem: format!(
                        "{} fields: expected 8 (TUM: t x y z qx qy qz qw), 12 (KITTI: 3x4 pose) or a comma-separated EuRoC row",
                        line.split_whitespace().count()
                    ),
                })?;
                format = Some(f);
                f
            }
        };
        let pose = parse_line(line, fmt).map_err(|problem| FormatError::Line {
            line: line_no,
            problem,
        })?;
        poses.push(pose);
    }
    match format {
        Some(format) if !poses.is_empty() => Ok(Trajectory { format, poses }),
        _ => Err(FormatError::Empty),
    }
}

fn detect(line: &str) -> Option<TrajectoryFormat> {
    if line.contains(',') {
        return Some(TrajectoryFormat::Euroc);
    }
    match line.split_whitespace().count() {
        8 => Some(TrajectoryFormat::Tum),
        12 => Some(TrajectoryFormat::Kitti),
        _ => None,
    }
}

fn number(field: &str) -> Result<f64, String> {
    field
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("{field:?} is not a finite number"))
}

fn quaternion_rotation(w: f64, x: f64, y: f64, z: f64) -> Result<Matrix3<f64>, String> {
    let norm = (w * w + x * x + y * y + z * z).sqrt();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(format!(
            "quaternion norm {norm:.6} is not 1 (wrong column order?)"
        ));
    }
    Ok(PoseMatrix::rotation_from_quaternion(w, x, y, z))
}

fn parse_line(line: &str, format: TrajectoryFormat) -> Result<TrajectoryPose, String> {
    match format {
        TrajectoryFormat::Tum => {
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.len() != 8 {
                return Err(format!(
                    "expected 8 numbers (t x y z qx qy qz qw), found {}",
                    fields.len()
                ));
            }
            let v = fields
                .iter()
                .map(|f| number(f))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(TrajectoryPose {
                t_s: Some(v[0]),
                world_from_frame: PoseMatrix {
                    rotation: quaternion_rotation(v[7], v[4], v[5], v[6])?,
                    translation_m: Vector3::new(v[1], v[2], v[3]),
                },
            })
        }
        TrajectoryFormat::Euroc => {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() < 8 {
                return Err(format!(
                    "expected at least 8 comma-separated values (timestamp_ns, p xyz, q wxyz), found {}",
                    fields.len()
                ));
            }
            let v = fields[..8]
                .iter()
                .map(|f| number(f))
                .collect::<Result<Vec<_>, _>>()?;
            Ok(TrajectoryPose {
                t_s: Some(v[0] / 1e9),
                world_from_frame: PoseMatrix {
                    rotation: quaternion_rotation(v[4], v[5], v[6], v[7])?,
                    translation_m: Vector3::new(v[1], v[2], v[3]),
                },
            })
        }
        TrajectoryFormat::Kitti => {
            let fields: Vec<&str> = line.split_whitespace().collect();
            if fields.len() != 12 {
                return Err(format!(
                    "expected 12 numbers (3x4 row-major pose), found {}",
                    fields.len()
                ));
            }
            let v = fields
                .iter()
                .map(|f| number(f))
                .collect::<Result<Vec<_>, _>>()?;
            let rotation = Matrix3::new(v[0], v[1], v[2], v[4], v[5], v[6], v[8], v[9], v[10]);
            if (rotation.determinant() - 1.0).abs() > 0.1 {
                return Err(format!(
                    "the 3x3 block has determinant {:.4}, not a rotation",
                    rotation.determinant()
                ));
            }
            Ok(TrajectoryPose {
                t_s: None,
                world_from_frame: PoseMatrix {
                    rotation,
                    translation_m: Vector3::new(v[3], v[7], v[11]),
                },
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn detects_the_three_formats() {
        let tum = parse_trajectory("# c\n1.0 1 2 3 0 0 0 1\n2.0 1 2 3 0 0 0 1\n", None).unwrap();
        assert_eq!(tum.format, TrajectoryFormat::Tum);
        assert_eq!(tum.poses.len(), 2);
        let euroc = parse_trajectory(
            "#timestamp, px, py, pz, qw, qx, qy, qz, vx\n1500000000,1,2,3,1,0,0,0,9\n",
            None,
        )
        .unwrap();
        assert_eq!(euroc.format, TrajectoryFormat::Euroc);
        assert_eq!(euroc.poses[0].t_s, Some(1.5));
        assert_eq!(
            euroc.poses[0].world_from_frame.rotation,
            Matrix3::identity()
        );
        let kitti = parse_trajectory("1 0 0 4 0 1 0 5 0 0 1 6\n", None).unwrap();
        assert_eq!(kitti.format, TrajectoryFormat::Kitti);
        assert_eq!(kitti.poses[0].t_s, None);
        assert_eq!(
            kitti.poses[0].world_from_frame.translation_m,
            Vector3::new(4.0, 5.0, 6.0)
        );
    }

    #[test]
    fn quaternion_orders_agree() {
        // 90 degrees about z: TUM x y z w = 0 0 s s, EuRoC w x y z = s 0 0 s.
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let tum = parse_trajectory(&format!("0 0 0 0 0 0 {s} {s}\n"), None).unwrap();
        let euroc = parse_trajectory(&format!("0,0,0,0,{s},0,0,{s}\n"), None).unwrap();
        let r = tum.poses[0].world_from_frame.rotation;
        assert!((r - euroc.poses[0].world_from_frame.rotation).norm() < 1e-15);
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-15);
    }

    #[test]
    fn malformed_lines_are_named() {
        let err = parse_trajectory("1 0 0 0 0 0 0 1\n2 0 0 x 0 0 0 1\n", None).unwrap_err();
        assert!(matches!(err, FormatError::Line { line: 2, .. }), "{err}");
        let err = parse_trajectory("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", None).unwrap_err();
        assert!(matches!(err, FormatError::Line { line: 2, .. }), "{err}");
        let err = parse_trajectory("1 2 3\n", None).unwrap_err();
        assert!(matches!(err, FormatError::Line { line: 1, .. }), "{err}");
        let err = parse_trajectory("1 0 0 0 0 0 0 2\n", None).unwrap_err();
        assert!(err.to_string().contains("norm"), "{err}");
        assert!(matches!(
            parse_trajectory("# only a comment\n", None),
            Err(FormatError::Empty)
        ));
    }

    #[test]
    fn inverse_and_relative() {
        let a = PoseMatrix {
            rotation: PoseMatrix::rotation_from_quaternion(0.9, 0.1, -0.3, 0.2),
            translation_m: Vector3::new(1.0, -2.0, 0.5),
        };
        let id = a.relative_to(&a);
        assert!((id.rotation - Matrix3::identity()).norm() < 1e-14);
        assert!(id.translation_m.norm() < 1e-14);
    }
}
