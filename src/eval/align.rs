//! Least-squares similarity alignment of two point sets (Umeyama, "Least-squares estimation of
//! transformation parameters between two point patterns", IEEE TPAMI 13(4), 1991), as evo's
//! `geometry.umeyama_alignment` computes it.
//!
//! Find `R, t, c` minimising `1/n sum |y_i - (c R x_i + t)|²`. With the means `μx, μy`, the
//! variance `σx² = 1/n sum |x_i - μx|²` (eq. 36) and the covariance
//! `Σxy = 1/n sum (y_i - μy)(x_i - μx)ᵀ` (eq. 38) with SVD `Σxy = U D Vᵀ`:
//! `S = diag(1, 1, -1)` if `det U det V < 0` else `I` (eq. 39, 43),
//! `R = U S Vᵀ` (eq. 40), `c = tr(D S) / σx²` (eq. 42) or 1 without scale, and
//! `t = μy - c R μx` (eq. 41). The sign flip goes on the smallest singular value.
//!
//! Limits: the covariance must have rank at least 2 (evo raises otherwise: points on a line
//! leave the rotation about it undetermined); with scale, `x` must not collapse to a point.

use nalgebra::{Matrix3, Vector3};

use super::formats::PoseMatrix;

/// A similarity `y = scale * rotation * x + translation_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub rotation: Matrix3<f64>,
    pub translation_m: Vector3<f64>,
    pub scale: f64,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Self {
        Self {
            rotation: Matrix3::identity(),
            translation_m: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// Apply to a point.
    pub fn apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * (self.scale * x) + self.translation_m
    }

    /// Apply to a pose as evo's `trajectory.align` does: scale its position (`scale(s)`),
    /// then left-multiply by `[R | t]` (`transform`).
    pub fn apply_to_pose(&self, pose: &PoseMatrix) -> PoseMatrix {
        let scaled = PoseMatrix {
            rotation: pose.rotation,
            translation_m: self.scale * pose.translation_m,
        };
        PoseMatrix {
            rotation: self.rotation,
            translation_m: self.translation_m,
        }
        .compose(&scaled)
    }
}

/// Errors of the alignment.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum AlignError {
    #[error("{points} points to align: at least 3 are needed")]
    TooFewPoints { points: usize },
    #[error(
        "degenerate covariance (rank {rank} < 2): the points lie on a line, the alignment is undetermined"
    )]
    Degenerate { rank: usize },
    #[error("the estimated positions all coincide (variance {variance_m2:e} m²): no scale")]
    NoSpread { variance_m2: f64 },
}

/// The similarity (`with_scale`) or rigid transform mapping `x` onto `y`.
///
/// # Errors
/// [`AlignError`] for fewer than 3 pairs, unequal lengths, or degenerate point sets.
///
/// # Example
/// ```
/// use nalgebra::{Rotation3, Vector3};
/// use reefmap::eval::align::umeyama;
/// let r = Rotation3::from_euler_angles(0.1, -0.2, 0.3).into_inner();
/// let x = [Vector3::new(0.0, 0.0, 0.0), Vector3::new(1.0, 0.0, 0.0),
///          Vector3::new(0.0, 2.0, 0.0), Vector3::new(0.0, 0.0, 3.0)];
/// let y: Vec<_> = x.iter().map(|p| 2.5 * (r * p) + Vector3::new(1.0, 2.0, 3.0)).collect();
/// let sim = umeyama(&x, &y, true)?;
/// assert!((sim.scale - 2.5).abs() < 1e-12);
/// assert!((sim.rotation - r).norm() < 1e-12);
/// # Ok::<(), reefmap::eval::align::AlignError>(())
/// ```
pub fn umeyama(
    x: &[Vector3<f64>],
    y: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity, AlignError> {
    let n = x.len();
    if n < 3 || y.len() != n {
        return Err(AlignError::TooFewPoints {
            points: n.min(y.len()),
        });
    }
    let nf = n as f64;
    let mean_x = x.iter().sum::<Vector3<f64>>() / nf;
    let mean_y = y.iter().sum::<Vector3<f64>>() / nf;
    let sigma_x = x.iter().map(|p| (p - mean_x).norm_squared()).sum::<f64>() / nf;
    let mut outer = Matrix3::zeros();
    for (px, py) in x.iter().zip(y) {
        outer += (py - mean_y) * (px - mean_x).transpose();
    }
    let cov = outer / nf;
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(AlignError::Degenerate { rank: 0 });
    };
    let d = svd.singular_values;
    let rank = d.iter().filter(|&&s| s > f64::EPSILON).count();
    if rank < 2 {
        return Err(AlignError::Degenerate { rank });
    }
    // S flips the direction of the smallest singular value when U Vᵀ would be a reflection.
    let mut s = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        let smallest = d.imin();
        s[smallest] = -1.0;
    }
    let rotation = u * Matrix3::from_diagonal(&s) * v_t;
    let scale = if with_scale {
        if sigma_x <= 0.0 || !sigma_x.is_finite() {
            return Err(AlignError::NoSpread {
                variance_m2: sigma_x,
            });
        }
        d.component_mul(&s).sum() / sigma_x
    } else {
        1.0
    };
    let translation_m = mean_y - scale * (rotation * mean_x);
    Ok(Similarity {
        rotation,
        translation_m,
        scale,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn cloud() -> Vec<Vector3<f64>> {
        (0..20)
            .map(|i| {
                let f = f64::from(i);
                Vector3::new((0.7 * f).sin() * 3.0, (0.3 * f).cos() * 2.0, 0.1 * f)
            })
            .collect()
    }

    #[test]
    fn recovers_a_known_similarity() {
        let r = Rotation3::from_euler_angles(0.4, -1.2, 2.9).into_inner();
        let t = Vector3::new(-3.0, 0.5, 10.0);
        let x = cloud();
        let y: Vec<_> = x.iter().map(|p| 0.37 * (r * p) + t).collect();
        let sim = umeyama(&x, &y, true).unwrap();
        assert!((sim.scale - 0.37).abs() < 1e-12);
        assert!((sim.rotation - r).norm() < 1e-12);
        assert!((sim.translation_m - t).norm() < 1e-12);
        assert!((sim.rotation.determinant() - 1.0).abs() < 1e-12);
        let rigid = umeyama(&x, &y.iter().map(|p| p / 0.37).collect::<Vec<_>>(), false).unwrap();
        assert_eq!(rigid.scale, 1.0);
        assert!((rigid.rotation - r).norm() < 1e-12);
    }

    #[test]
    fn planar_points_give_a_proper_rotation() {
        let x: Vec<_> = cloud()
            .iter()
            .map(|p| Vector3::new(p.x, p.y, 0.0))
            .collect();
        let r = Rotation3::from_euler_angles(0.0, 0.0, 0.5).into_inner();
        let y: Vec<_> = x.iter().map(|p| r * p).collect();
        let sim = umeyama(&x, &y, false).unwrap();
        assert!((sim.rotation - r).norm() < 1e-12);
    }

    #[test]
    fn degenerate_sets_are_errors() {
        let line: Vec<_> = (0..5).map(|i| Vector3::x() * f64::from(i)).collect();
        assert!(matches!(
            umeyama(&line, &line, false),
            Err(AlignError::Degenerate { .. })
        ));
        assert!(matches!(
            umeyama(&line[..2], &line[..2], false),
            Err(AlignError::TooFewPoints { points: 2 })
        ));
    }
}
