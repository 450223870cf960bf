//! Absolute orientation: the rigid transform `b_from_a` that best maps points `a_i` onto
//! `b_i`, minimising `sum w_i |b_i - (R a_i + t)|²`, in closed form with a unit quaternion
//! (Horn, "Closed-form solution of absolute orientation using unit quaternions", JOSA A 4(4),
//! 1987, section 4): with centred points, `M = sum w a'_i b'_iᵀ` and the symmetric 4x4 matrix
//! `N(M)` (Horn's eq. 28), the rotation is the eigenvector of `N`'s largest eigenvalue, and
//! `t = b̄ - R ā`. A unit quaternion is always a proper rotation (det +1), also for near-planar
//! point sets where SVD-based methods must correct a reflection.

use nalgebra::{Isometry3, Matrix3, Matrix4, Quaternion, Translation3, UnitQuaternion, Vector3};

/// Errors of the closed form.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum HornError {
    #[error("{points} point pairs: at least 3 are needed")]
    TooFewPoints { points: usize },
    #[error("weights must be finite and non-negative with a positive sum")]
    BadWeights,
    #[error(
        "the points are (nearly) collinear: rotation about their line is undetermined (spread {spread:.3e})"
    )]
    Degenerate { spread: f64 },
}

/// `b_from_a` from weighted point pairs (`weights = None`: all 1).
///
/// # Errors
/// Fewer than 3 pairs, bad weights, or collinear points.
///
/// # Example
/// ```
/// use nalgebra::{Isometry3, Vector3};
/// use reefmap::geometry::horn::absolute_orientation;
/// let truth = Isometry3::new(Vector3::new(0.1, -0.2, 0.3), Vector3::new(0.2, 0.1, -0.4));
/// let a = [Vector3::new(0.0, 0.0, 1.0), Vector3::new(1.0, 0.0, 2.0), Vector3::new(0.0, 1.0, 1.5)];
/// let b: Vec<_> = a.iter().map(|p| truth * nalgebra::Point3::from(*p)).map(|p| p.coords).collect();
/// let fit = absolute_orientation(&a, &b, None)?;
/// assert!((fit.translation.vector - truth.translation.vector).norm() < 1e-12);
/// # Ok::<(), reefmap::geometry::horn::HornError>(())
/// ```
pub fn absolute_orientation(
    a: &[Vector3<f64>],
    b: &[Vector3<f64>],
    weights: Option<&[f64]>,
) -> Result<Isometry3<f64>, HornError> {
    let n = a.len().min(b.len());
    if n < 3 || a.len() != b.len() || weights.is_some_and(|w| w.len() != n) {
        return Err(HornError::TooFewPoints { points: n });
    }
    let w = |i: usize| weights.map_or(1.0, |w| w[i]);
    let total: f64 = (0..n).map(w).sum();
    if !(total.is_finite() && total > 0.0) || (0..n).any(|i| !(w(i).is_finite() && w(i) >= 0.0)) {
        return Err(HornError::BadWeights);
    }
    let ca = (0..n).map(|i| a[i] * w(i)).sum::<Vector3<f64>>() / total;
    let cb = (0..n).map(|i| b[i] * w(i)).sum::<Vector3<f64>>() / total;
    let mut m = Matrix3::zeros();
    let mut scatter = Matrix3::zeros();
    for i in 0..n {
        let (pa, pb) = (a[i] - ca, b[i] - cb);
        m += pa * pb.transpose() * w(i);
        scatter += pa * pa.transpose() * w(i);
    }
    // Collinear points: the scatter of `a` has rank 1.
    let eig = scatter.symmetric_eigenvalues();
    let mut e: Vec<f64> = eig.iter().copied().collect();
    e.sort_by(f64::total_cmp);
    if e[1] <= 1e-12 * e[2].max(1e-300) {
        return Err(HornError::Degenerate { spread: e[1] });
    }
    let (sxx, sxy, sxz) = (m[(0, 0)], m[(0, 1)], m[(0, 2)]);
    let (syx, syy, syz) = (m[(1, 0)], m[(1, 1)], m[(1, 2)]);
    let (szx, szy, szz) = (m[(2, 0)], m[(2, 1)], m[(2, 2)]);
    #[rustfmt::skip]
    let nmat = Matrix4::new(
        sxx + syy + szz, syz - szy,        szx - sxz,        sxy - syx,
        syz - szy,       sxx - syy - szz,  sxy + syx,        szx + sxz,
        szx - sxz,       sxy + syx,        -sxx + syy - szz, syz + szy,
        sxy - syx,       szx + sxz,        syz + szy,        -sxx - syy + szz,
    );
    let se = nmat.symmetric_eigen();
    let (k, _) = se
        .eigenvalues
        .iter()
        .enumerate()
        .fold((0, f64::NEG_INFINITY), |best, (i, &v)| {
            if v > best.1 { (i, v) } else { best }
        });
    let q = se.eigenvectors.column(k);
    let rotation = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    let t = cb - rotation * ca;
    Ok(Isometry3::from_parts(Translation3::from(t), rotation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};

    fn cloud(n: usize, flat: f64, rng: &mut ChaCha8Rng) -> Vec<Vector3<f64>> {
        (0..n)
            .map(|_| {
                Vector3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    1.5 + flat * rng.random_range(-1.0..1.0),
                )
            })
            .collect()
    }

    #[test]
    fn recovers_exact_transforms_to_1e9() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for k in 0..50 {
            let truth = Isometry3::new(
                Vector3::new(
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                    rng.random_range(-2.0..2.0),
                ),
                Vector3::new(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                ) * (k as f64 / 50.0),
            );
            // Every fifth set is nearly planar (a reef seen from above).
            let a = cloud(20, if k % 5 == 0 { 1e-4 } else { 0.5 }, &mut rng);
            let b: Vec<_> = a
                .iter()
                .map(|p| (truth * nalgebra::Point3::from(*p)).coords)
                .collect();
            let fit = absolute_orientation(&a, &b, None).unwrap();
            assert!(fit.rotation.angle_to(&truth.rotation) < 1e-9, "set {k}");
            assert!(
                (fit.translation.vector - truth.translation.vector).norm() < 1e-9,
                "set {k}"
            );
            assert!((fit.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn weights_and_degenerate_sets() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let truth = Isometry3::new(Vector3::new(0.3, 0.0, -0.1), Vector3::new(0.0, 0.2, 0.1));
        let a = cloud(10, 0.3, &mut rng);
        let mut b: Vec<_> = a
            .iter()
            .map(|p| (truth * nalgebra::Point3::from(*p)).coords)
            .collect();
        b[0] += Vector3::new(5.0, 0.0, 0.0);
        let mut w = vec![1.0; 10];
        w[0] = 0.0;
        let fit = absolute_orientation(&a, &b, Some(&w)).unwrap();
        assert!(fit.rotation.angle_to(&truth.rotation) < 1e-9);
        let line: Vec<_> = (0..5)
            .map(|i| Vector3::new(i as f64, 2.0 * i as f64, 1.0))
            .collect();
        assert!(matches!(
            absolute_orientation(&line, &line, None),
            Err(HornError::Degenerate { .. })
        ));
        assert!(matches!(
            absolute_orientation(&a[..2], &b[..2], None),
            Err(HornError::TooFewPoints { .. })
        ));
        assert!(matches!(
            absolute_orientation(&a, &b, Some(&[-1.0; 10])),
            Err(HornError::BadWeights)
        ));
    }
}
