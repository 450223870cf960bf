//! TUM trajectory files: one pose a line, `t x y z qx qy qz qw`, time in seconds with 9
//! decimals (nanoseconds exactly), Hamilton quaternion in x y z w order. evo reads them.

use std::io::{self, Write};
use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use super::atomic::write_atomic;

/// One stamped pose `world_from_frame`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StampedPose {
    pub t_ns: i64,
    pub world_from_frame: Isometry3<f64>,
}

/// The same trajectory for another frame rigidly attached to the first: `world_from_frame`
/// becomes `world_from_frame * frame_from_other` (e.g. the body's poses into camera 0's with
/// `body_from_cam0`).
pub fn reframed(poses: &[StampedPose], frame_from_other: &Isometry3<f64>) -> Vec<StampedPose> {
    poses
        .iter()
        .map(|p| StampedPose {
            t_ns: p.t_ns,
            world_from_frame: p.world_from_frame * frame_from_other,
        })
        .collect()
}

/// Errors reading a TUM file.
#[derive(Debug, thiserror::Error)]
pub enum TumError {
    #[error("cannot read: {0}")]
    Io(#[from] io::Error),
    #[error("line {line}: {problem}")]
    Parse { line: usize, problem: String },
}

/// Seconds with 9 decimals from integer nanoseconds, exactly (no float rounding).
pub fn format_seconds(t_ns: i64) -> String {
    let sign = if t_ns < 0 { "-" } else { "" };
    let a = t_ns.unsigned_abs();
    format!("{sign}{}.{:09}", a / 1_000_000_000, a % 1_000_000_000)
}

/// Integer nanoseconds from a decimal seconds string, exactly for up to 9 decimals.
pub fn parse_seconds(s: &str) -> Option<i64> {
    let (neg, body) = match s.strip_prefix('-') {
        Some(rest) => (true, rest),
        None => (false, s),
    };
    if body.contains(['e', 'E']) {
        let v: f64 = s.parse().ok()?;
        return v.is_finite().then(|| (v * 1e9).round() as i64);
    }
    let (int, frac) = body.split_once('.').unwrap_or((body, ""));
    if int.is_empty() && frac.is_empty() {
        return None;
    }
    let int: i64 = if int.is_empty() { 0 } else { int.parse().ok()? };
    let mut frac_ns: i64 = 0;
    for (i, ch) in frac.chars().enumerate() {
        let d = ch.to_digit(10)? as i64;
        if i < 9 {
            frac_ns += d * 10_i64.pow(8 - i as u32);
        } else if i == 9 && d >= 5 {
            frac_ns += 1;
        }
    }
    let v = int.checked_mul(1_000_000_000)?.checked_add(frac_ns)?;
    Some(if neg { -v } else { v })
}

/// Write poses as a TUM file, atomically.
///
/// # Errors
/// I/O errors.
pub fn write_tum(path: &Path, poses: &[StampedPose]) -> io::Result<()> {
    write_atomic(path, |w| write_tum_to(w, poses))
}

/// Write poses in TUM format to any writer.
///
/// # Errors
/// I/O errors.
pub fn write_tum_to(w: &mut impl Write, poses: &[StampedPose]) -> io::Result<()> {
    for p in poses {
        let t = p.world_from_frame.translation.vector;
        let q = p.world_from_frame.rotation.quaternion();
        writeln!(
            w,
            "{} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            format_seconds(p.t_ns),
            t.x,
            t.y,
            t.z,
            q.i,
            q.j,
            q.k,
            q.w
        )?;
    }
    Ok(())
}

/// Parse a TUM file's text; `#` comments and blank lines are skipped.
///
/// # Errors
/// [`TumError::Parse`] naming the first bad line.
pub fn parse_tum(text: &str) -> Result<Vec<StampedPose>, TumError> {
    let mut poses = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let bad = |problem: String| TumError::Parse {
            line: i + 1,
            problem,
        };
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 8 {
            return Err(bad(format!("expected 8 numbers, found {}", fields.len())));
        }
        let t_ns =
            parse_seconds(fields[0]).ok_or_else(|| bad(format!("bad time {:?}", fields[0])))?;
        let mut v = [0.0; 7];
        for (k, f) in fields[1..].iter().enumerate() {
            v[k] = f
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| bad(format!("bad number {f:?}")))?;
        }
        let q = Quaternion::new(v[6], v[3], v[4], v[5]);
        if (q.norm() - 1.0).abs() > 1e-3 {
            return Err(bad(format!("quaternion norm {:.6} is not 1", q.norm())));
        }
        poses.push(StampedPose {
            t_ns,
            world_from_frame: Isometry3::from_parts(
                Translation3::new(v[0], v[1], v[2]),
                UnitQuaternion::from_quaternion(q),
            ),
        });
    }
    Ok(poses)
}

/// Read a TUM file.
///
/// # Errors
/// I/O or parse errors.
pub fn read_tum(path: &Path) -> Result<Vec<StampedPose>, TumError> {
    parse_tum(&std::fs::read_to_string(path)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn seconds_round_trip_exactly() {
        for t in [
            0_i64,
            1,
            999_999_999,
            1_403_715_273_262_142_976,
            -5,
            -1_000_000_001,
        ] {
            assert_eq!(parse_seconds(&format_seconds(t)), Some(t), "{t}");
        }
        assert_eq!(parse_seconds("1.5"), Some(1_500_000_000));
        assert_eq!(
            parse_seconds("1403715273.2621429765"),
            Some(1_403_715_273_262_142_977)
        );
        assert_eq!(parse_seconds("x"), None);
    }

    #[test]
    fn tum_round_trip() {
        let pose = StampedPose {
            t_ns: 1_403_715_273_262_142_976,
            world_from_frame: Isometry3::new(
                Vector3::new(1.0, -2.0, 0.5),
                Vector3::new(0.1, 0.2, -0.3),
            ),
        };
        let mut buf = Vec::new();
        write_tum_to(&mut buf, &[pose]).unwrap();
        let back = parse_tum(std::str::from_utf8(&buf).unwrap()).unwrap();
        assert_eq!(back[0].t_ns, pose.t_ns);
        assert!(
            (back[0].world_from_frame.translation.vector
                - pose.world_from_frame.translation.vector)
                .norm()
                < 1e-8
        );
        assert!(
            back[0]
                .world_from_frame
                .rotation
                .angle_to(&pose.world_from_frame.rotation)
                < 1e-8
        );
        assert!(parse_tum("1 2 3").is_err());
    }
}
