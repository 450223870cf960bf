//! Two-view geometry for monocular initialisation (ORB-SLAM style): essential matrices
//! (Hartley-normalised 8-point and Stewénius' minimal 5-point), homographies (normalised DLT
//! and their decomposition), pose recovery by cheirality, linear triangulation, RANSAC drivers,
//! and ORB-SLAM's choice between a homography and an epipolar model.
//!
//! # Conventions
//!
//! - Every image point is in **normalised coordinates**: `x = K⁻¹ (u, v, 1)` with its last
//!   entry dropped, so the bearing ray is `(x, y, 1)`. A correspondence is a pair `(x1, x2)`
//!   of the same scene point seen in camera 1 and in camera 2.
//! - The relative pose is `cam2_from_cam1 = (R, t)`: `X2 = R X1 + t` for a point's coordinates
//!   in the two camera frames (the naming of [`super`]). Camera 1 is the reference: its centre
//!   is the origin, camera 2's centre is `-Rᵀ t` in camera 1. Monocular scale is unknown, so
//!   translations returned here have unit length unless stated.
//! - The essential matrix is `E = [t]x R`, with `x2ᵀ E x1 = 0` (Hartley and Zisserman,
//!   *Multiple View Geometry*, 2nd ed., eq. 9.12). A scene plane `nᵀ X1 = d` (unit `n`, `d > 0`
//!   the distance of camera 1 from the plane) gives the homography `H = R + (t / d) nᵀ` with
//!   `x2 ~ H x1` (H&Z eq. 13.2; Ma, Soatto, Kosecka and Sastry, *An Invitation to 3-D Vision*,
//!   eq. 5.41).
//! - **Thresholds are in normalised units**: a caller with a pixel threshold divides it by the
//!   focal length (`threshold = threshold_px / f`); likewise `sigma = sigma_px / f`.
//!
//! # Methods
//!
//! - [`essential_8point`]: Hartley's normalisation (H&Z alg. 11.1) then projection onto the
//!   essential manifold `U diag(1, 1, 0) Vᵀ` (H&Z §11.7.3 / result 9.18).
//! - [`essential_5point`]: Stewénius, Engels and Nistér, "Recent developments on direct relative
//!   orientation", ISPRS J. 60 (2006): `E = x X + y Y + z Z + W` over the null space of the five
//!   epipolar constraints; `det E = 0` and `2 E Eᵀ E - tr(E Eᵀ) E = 0` give 10 cubics in 20
//!   monomials; Gauss-Jordan elimination of the 10 cubic monomials and the 10x10 action matrix
//!   of multiplication by `x` on the basis `(x², xy, xz, y², yz, z², x, y, z, 1)`, whose real
//!   eigenvectors are the solutions (at most 10). The polynomial expansion is done by a small
//!   exact polynomial product here instead of pasted coefficients.
//! - [`homography_dlt`]: normalised DLT (H&Z alg. 4.2); [`decompose_homography`]: the SVD method
//!   of Ma et al. (§5.3.3, Algorithm 5.2 / Theorem 5.19), four candidates `(R, t / d, n)`, two
//!   removed by cheirality ([`select_homography_pose`]).
//! - [`decompose_essential`]: H&Z result 9.19, the four `(R, ±u3)`; [`recover_pose`] keeps the
//!   one with most points in front of both cameras.
//! - [`triangulate`]: linear (homogeneous DLT) triangulation (H&Z §12.2), with the parallax
//!   angle at the point and the reprojection errors in both views.
//! - [`ransac_essential`] (5-point samples, Sampson distance, 8-point refit of the inliers) and
//!   [`ransac_homography`] (4-point samples, symmetric transfer error, DLT refit) through the
//!   adaptive loop of [`super::ransac`].
//! - [`initialize`]: ORB-SLAM's model selection (Mur-Artal, Montiel and Tardós, "ORB-SLAM: a
//!   versatile and accurate monocular SLAM system", T-RO 2015, §IV, and its
//!   `Initializer::CheckHomography / CheckFundamental / ReconstructH / ReconstructF`).
//!
//! # Limits
//!
//! The 8-point and DLT fits minimise algebraic errors (no Gauss-Newton polish). The 5-point
//! solver needs five points in general position; its Gauss-Jordan step fails (no solutions) on
//! degenerate samples, e.g. all points on a plane through both centres. [`decompose_homography`]
//! returns the rotation only (`t = 0`) when `H` is a rotation (no baseline).

use nalgebra::{
    DMatrix, Isometry3, Matrix3, Rotation3, SMatrix, Translation3, UnitQuaternion, Vector2, Vector3,
};
use rand::Rng;

use super::consensus::{LoopSettings, consensus};
use super::ransac::RansacError;
use super::so3::hat;

/// A correspondence `(x1, x2)`: normalised coordinates in camera 1 and camera 2.
pub type Correspondence = (Vector2<f64>, Vector2<f64>);

/// The homogeneous bearing `(x, y, 1)` of a normalised point.
fn ray(x: &Vector2<f64>) -> Vector3<f64> {
    Vector3::new(x.x, x.y, 1.0)
}

/// The inhomogeneous point of `v`, `None` when `v.z` is (numerically) zero.
fn dehomogenise(v: &Vector3<f64>) -> Option<Vector2<f64>> {
    (v.z.abs() > 1e-12 * v.norm() && v.z.is_finite()).then(|| Vector2::new(v.x / v.z, v.y / v.z))
}

fn all_finite(pairs: &[Correspondence]) -> bool {
    pairs
        .iter()
        .all(|(a, b)| a.iter().chain(b.iter()).all(|v| v.is_finite()))
}

// ---------------------------------------------------------------------------------------------
// Essential matrix: 8-point
// ---------------------------------------------------------------------------------------------

/// Hartley's normalisation of a point set: the similarity `T` moving the centroid to the origin
/// and the mean distance to `√2`, and the moved points.
fn hartley_normalise(points: impl Iterator<Item = Vector2<f64>> + Clone) -> Option<Matrix3<f64>> {
    let n = points.clone().count() as f64;
    let c = points.clone().sum::<Vector2<f64>>() / n;
    let mean = points.map(|p| (p - c).norm()).sum::<f64>() / n;
    if !(mean.is_finite() && mean > 1e-300) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean;
    Some(Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

fn apply(t: &Matrix3<f64>, x: &Vector2<f64>) -> Vector2<f64> {
    Vector2::new(t[(0, 0)] * x.x + t[(0, 2)], t[(1, 1)] * x.y + t[(1, 2)])
}

/// The row of `x2ᵀ F x1 = 0` on `F` flattened row-major.
fn epipolar_row(x1: &Vector3<f64>, x2: &Vector3<f64>) -> [f64; 9] {
    let mut r = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            r[3 * i + j] = x2[i] * x1[j];
        }
    }
    r
}

/// The right singular vectors of the rows (at least 9 rows after zero padding), smallest
/// singular value last: the null space basis of the constraints.
fn right_singular_vectors(rows: &[[f64; 9]]) -> Option<SMatrix<f64, 9, 9>> {
    let m = rows.len().max(9);
    let mut a = DMatrix::<f64>::zeros(m, 9);
    for (i, r) in rows.iter().enumerate() {
        for (j, v) in r.iter().enumerate() {
            a[(i, j)] = *v;
        }
    }
    if a.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    let mut v = SMatrix::<f64, 9, 9>::zeros();
    for i in 0..9 {
        for j in 0..9 {
            v[(j, i)] = vt[(i, j)];
        }
    }
    Some(v)
}

fn matrix_from_column(v: &SMatrix<f64, 9, 9>, col: usize) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| v[(3 * i + j, col)])
}

/// The closest essential matrix (Frobenius) to `m`, scaled to singular values `(1, 1, 0)`.
pub fn project_to_essential(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    if m.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * vt)
}

/// The essential matrix of 8 or more correspondences by Hartley's normalised 8-point algorithm,
/// projected onto the essential manifold (singular values `(1, 1, 0)`).
///
/// `None` with fewer than 8 pairs, non-finite input, or coincident points.
///
/// ```
/// use nalgebra::{Isometry3, Point3, Vector2, Vector3};
/// use reefmap::geometry::two_view::essential_8point;
/// let cam2_from_cam1 = Isometry3::new(Vector3::new(1.0, 0.1, 0.0), Vector3::new(0.0, 0.1, 0.0));
/// let pairs: Vec<_> = (0..12)
///     .map(|i| {
///         let p = Point3::new((i % 4) as f64 - 1.5, (i / 4) as f64 - 1.0, 4.0 + (i % 3) as f64);
///         let q = cam2_from_cam1 * p;
///         (Vector2::new(p.x / p.z, p.y / p.z), Vector2::new(q.x / q.z, q.y / q.z))
///     })
///     .collect();
/// let e = essential_8point(&pairs).expect("general scene");
/// for (a, b) in &pairs {
///     let r = Vector3::new(b.x, b.y, 1.0).dot(&(e * Vector3::new(a.x, a.y, 1.0)));
///     assert!(r.abs() < 1e-9);
/// }
/// ```
pub fn essential_8point(pairs: &[Correspondence]) -> Option<Matrix3<f64>> {
    if pairs.len() < 8 || !all_finite(pairs) {
        return None;
    }
    let t1 = hartley_normalise(pairs.iter().map(|p| p.0))?;
    let t2 = hartley_normalise(pairs.iter().map(|p| p.1))?;
    let rows: Vec<[f64; 9]> = pairs
        .iter()
        .map(|(a, b)| epipolar_row(&ray(&apply(&t1, a)), &ray(&apply(&t2, b))))
        .collect();
    let v = right_singular_vectors(&rows)?;
    let f_normalised = matrix_from_column(&v, 8);
    // x2ᵀ F x1 = (T2 x2)ᵀ Fn (T1 x1).
    project_to_essential(&(t2.transpose() * f_normalised * t1))
}

// ---------------------------------------------------------------------------------------------
// Essential matrix: 5-point (Stewénius et al. 2006)
// ---------------------------------------------------------------------------------------------

/// A polynomial of degree at most 3 in `(x, y, z)`, coefficients over [`MONOMIALS`].
type Poly = [f64; 20];

/// The exponents of `x, y, z` of the 20 monomials, in the GRevLex order of Stewénius et al.:
/// the ten cubics first (eliminated), then the basis `x², xy, xz, y², yz, z², x, y, z, 1`.
const MONOMIALS: [(u8, u8, u8); 20] = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];

fn monomial_index(e: (u8, u8, u8)) -> Option<usize> {
    MONOMIALS.iter().position(|&m| m == e)
}

/// The product of two polynomials whose degrees sum to at most 3.
fn poly_mul(a: &Poly, b: &Poly) -> Poly {
    let mut out = [0.0; 20];
    for (i, &ca) in a.iter().enumerate() {
        if ca == 0.0 {
            continue;
        }
        for (j, &cb) in b.iter().enumerate() {
            if cb == 0.0 {
                continue;
            }
            let (ea, eb) = (MONOMIALS[i], MONOMIALS[j]);
            // Terms above degree 3 cannot occur for the products formed here.
            if let Some(k) = monomial_index((ea.0 + eb.0, ea.1 + eb.1, ea.2 + eb.2)) {
                out[k] += ca * cb;
            }
        }
    }
    out
}

fn poly_add(a: &Poly, b: &Poly, scale_b: f64) -> Poly {
    let mut out = *a;
    for (o, v) in out.iter_mut().zip(b) {
        *o += scale_b * v;
    }
    out
}

/// The ten cubic constraints on `E = x X + y Y + z Z + W` (one `det E = 0`, nine
/// `2 E Eᵀ E - tr(E Eᵀ) E = 0`), rows of a 10x20 matrix over [`MONOMIALS`].
fn five_point_constraints(basis: &[Matrix3<f64>; 4]) -> SMatrix<f64, 10, 20> {
    let e: [[Poly; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            let mut p = [0.0; 20];
            p[16] = basis[0][(i, j)];
            p[17] = basis[1][(i, j)];
            p[18] = basis[2][(i, j)];
            p[19] = basis[3][(i, j)];
            p
        })
    });
    // E Eᵀ (quadratic entries) and its trace.
    let eet: [[Poly; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            (0..3).fold([0.0; 20], |acc, k| {
                poly_add(&acc, &poly_mul(&e[i][k], &e[j][k]), 1.0)
            })
        })
    });
    let trace = poly_add(&poly_add(&eet[0][0], &eet[1][1], 1.0), &eet[2][2], 1.0);
    let mut rows = SMatrix::<f64, 10, 20>::zeros();
    // det E by the first row's cofactors.
    let minor = |a: usize, b: usize| {
        poly_add(
            &poly_mul(&e[1][a], &e[2][b]),
            &poly_mul(&e[1][b], &e[2][a]),
            -1.0,
        )
    };
    let det = poly_add(
        &poly_add(
            &poly_mul(&e[0][0], &minor(1, 2)),
            &poly_mul(&e[0][1], &minor(0, 2)),
            -1.0,
        ),
        &poly_mul(&e[0][2], &minor(0, 1)),
        1.0,
    );
    for (k, v) in det.iter().enumerate() {
        rows[(0, k)] = *v;
    }
    for i in 0..3 {
        for j in 0..3 {
            let eete = (0..3).fold([0.0; 20], |acc, k| {
                poly_add(&acc, &poly_mul(&eet[i][k], &e[k][j]), 1.0)
            });
            let c = poly_add(&eete, &poly_mul(&trace, &e[i][j]), -0.5);
            for (k, v) in c.iter().enumerate() {
                rows[(1 + 3 * i + j, k)] = 2.0 * v;
            }
        }
    }
    rows
}

/// The real eigenvalues of a square matrix (`|Im| <= tol (1 + |Re|)`), by the real Schur form.
pub(crate) fn real_eigenvalues(m: DMatrix<f64>, tol: f64) -> Vec<f64> {
    if m.iter().any(|v| !v.is_finite()) {
        return Vec::new();
    }
    let Some(schur) = nalgebra::linalg::Schur::try_new(m, f64::EPSILON, 10_000) else {
        return Vec::new();
    };
    schur
        .complex_eigenvalues()
        .iter()
        .filter(|c| c.im.abs() <= tol * (1.0 + c.re.abs()))
        .map(|c| c.re)
        .collect()
}

/// The unit vector `v` minimising `|A v|` (the last right singular vector).
fn null_vector(a: DMatrix<f64>) -> Option<nalgebra::DVector<f64>> {
    let n = a.ncols();
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    (vt.nrows() == n).then(|| vt.row(n - 1).transpose())
}

/// The essential matrices (up to 10, each with unit Frobenius norm) consistent with exactly
/// five correspondences, by Stewénius' action-matrix form of Nistér's solver.
///
/// Empty for fewer than 5 pairs, non-finite input, or degenerate configurations. Extra pairs
/// beyond five are ignored.
///
/// ```
/// use nalgebra::{Isometry3, Point3, Vector2, Vector3};
/// use reefmap::geometry::two_view::essential_5point;
/// let cam2_from_cam1 = Isometry3::new(Vector3::new(0.5, 0.1, 0.1), Vector3::new(0.1, -0.2, 0.05));
/// let points = [[0.1, 0.2, 3.0], [-0.7, 0.4, 5.0], [0.6, -0.5, 4.0], [-0.2, -0.6, 6.0], [0.9, 0.8, 3.5]];
/// let pairs: Vec<_> = points
///     .iter()
///     .map(|p| {
///         let p = Point3::new(p[0], p[1], p[2]);
///         let q = cam2_from_cam1 * p;
///         (Vector2::new(p.x / p.z, p.y / p.z), Vector2::new(q.x / q.z, q.y / q.z))
///     })
///     .collect();
/// let t = cam2_from_cam1.translation.vector;
/// let truth = reefmap::geometry::so3::hat(&t) * cam2_from_cam1.rotation.to_rotation_matrix().matrix();
/// let truth = truth / truth.norm();
/// let solutions = essential_5point(&pairs);
/// assert!(solutions.iter().any(|e| (e - truth).norm().min((e + truth).norm()) < 1e-8));
/// ```
pub fn essential_5point(pairs: &[Correspondence]) -> Vec<Matrix3<f64>> {
    if pairs.len() < 5 || !all_finite(&pairs[..5]) {
        return Vec::new();
    }
    let rows: Vec<[f64; 9]> = pairs[..5]
        .iter()
        .map(|(a, b)| epipolar_row(&ray(a), &ray(b)))
        .collect();
    let Some(v) = right_singular_vectors(&rows) else {
        return Vec::new();
    };
    let basis = [5, 6, 7, 8].map(|c| matrix_from_column(&v, c));
    let c = five_point_constraints(&basis);
    // Gauss-Jordan: the cubic monomials in terms of the basis, [I | B].
    let lhs: SMatrix<f64, 10, 10> = c.fixed_view::<10, 10>(0, 0).into_owned();
    let rhs: SMatrix<f64, 10, 10> = c.fixed_view::<10, 10>(0, 10).into_owned();
    let Some(b) = lhs.lu().solve(&rhs) else {
        return Vec::new();
    };
    let action = action_matrix(&b);
    real_eigenvalues(DMatrix::from_fn(10, 10, |i, j| action[(i, j)]), 1e-6)
        .into_iter()
        .filter_map(|x| {
            let shifted =
                DMatrix::from_fn(10, 10, |i, j| action[(i, j)] - if i == j { x } else { 0.0 });
            let w = null_vector(shifted)?;
            if w[9].abs() < 1e-12 {
                return None;
            }
            let (x, y, z) = (w[6] / w[9], w[7] / w[9], w[8] / w[9]);
            let e = basis[0] * x + basis[1] * y + basis[2] * z + basis[3];
            let n = e.norm();
            (n.is_finite() && n > 0.0).then(|| e / n)
        })
        .collect()
}

/// The matrix of multiplication by `x` on the basis `b = (x², xy, xz, y², yz, z², x, y, z, 1)`:
/// `x b = M b`, where the reduced constraints say `m_i = -B_i b` for the cubic monomial `i`.
fn action_matrix(b: &SMatrix<f64, 10, 10>) -> SMatrix<f64, 10, 10> {
    let mut m = SMatrix::<f64, 10, 10>::zeros();
    // x·x² = x³, x·xy = x²y, x·xz = x²z, x·y² = xy², x·yz = xyz, x·z² = xz²: cubics 0..6.
    for r in 0..6 {
        for k in 0..10 {
            m[(r, k)] = -b[(r, k)];
        }
    }
    // x·x = x², x·y = xy, x·z = xz, x·1 = x: basis entries 0, 1, 2 and 6.
    m[(6, 0)] = 1.0;
    m[(7, 1)] = 1.0;
    m[(8, 2)] = 1.0;
    m[(9, 6)] = 1.0;
    m
}

/// The squared Sampson distance of a correspondence to `x2ᵀ E x1 = 0` (H&Z eq. 11.9), in
/// normalised units squared.
pub fn sampson_distance2(e: &Matrix3<f64>, pair: &Correspondence) -> f64 {
    let (x1, x2) = (ray(&pair.0), ray(&pair.1));
    let ex1 = e * x1;
    let etx2 = e.transpose() * x2;
    let num = x2.dot(&ex1);
    let den = ex1.x * ex1.x + ex1.y * ex1.y + etx2.x * etx2.x + etx2.y * etx2.y;
    if den > 0.0 {
        num * num / den
    } else {
        f64::INFINITY
    }
}

// ---------------------------------------------------------------------------------------------
// Essential matrix: decomposition and pose recovery
// ---------------------------------------------------------------------------------------------

/// The four `cam2_from_cam1` poses of an essential matrix (H&Z result 9.19):
/// `(U W Vᵀ, ±u3)` and `(U Wᵀ Vᵀ, ±u3)` with `U`, `V` made proper rotations; `|t| = 1`.
///
/// `None` for a non-finite matrix.
pub fn decompose_essential(e: &Matrix3<f64>) -> Option<[Isometry3<f64>; 4]> {
    if e.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let svd = e.svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    // E and -E are the same essential matrix: flipping a column of U or a row of Vᵀ only
    // changes E's sign, and makes both proper rotations.
    if u.determinant() < 0.0 {
        u.column_mut(2).neg_mut();
    }
    if vt.determinant() < 0.0 {
        vt.row_mut(2).neg_mut();
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let ra = u * w * vt;
    let rb = u * w.transpose() * vt;
    let t: Vector3<f64> = u.column(2).into_owned();
    let pose = |r: &Matrix3<f64>, t: Vector3<f64>| {
        Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r)),
        )
    };
    Some([pose(&ra, t), pose(&ra, -t), pose(&rb, t), pose(&rb, -t)])
}

/// The pose chosen by [`recover_pose`] with its triangulated points.
#[derive(Debug, Clone, PartialEq)]
pub struct RecoveredPose {
    /// `|t| = 1`.
    pub cam2_from_cam1: Isometry3<f64>,
    /// Correspondences triangulated in front of both cameras under this pose.
    pub in_front: usize,
    /// The same count for the runner-up of the four candidates (a margin of ambiguity).
    pub second_in_front: usize,
    /// One per correspondence, in camera 1 at the scale `|t| = 1`; `None` where the rays
    /// are parallel.
    pub points: Vec<Option<Triangulation>>,
}

/// Correspondences with positive depth in both cameras under `cam2_from_cam1`.
fn count_in_front(points: &[Option<Triangulation>]) -> usize {
    points
        .iter()
        .flatten()
        .filter(|p| p.depth_in_cam1 > 0.0 && p.depth_in_cam2 > 0.0)
        .count()
}

/// Choose among candidate poses by cheirality: the one with the most points triangulated in
/// front of both cameras, with the runner-up's count.
fn best_by_cheirality(
    candidates: &[Isometry3<f64>],
    pairs: &[Correspondence],
) -> Option<RecoveredPose> {
    let mut scored: Vec<(usize, Isometry3<f64>, Vec<Option<Triangulation>>)> = candidates
        .iter()
        .map(|pose| {
            let pts: Vec<_> = pairs.iter().map(|(a, b)| triangulate(pose, a, b)).collect();
            (count_in_front(&pts), *pose, pts)
        })
        .collect();
    scored.sort_by_key(|s| std::cmp::Reverse(s.0));
    let second = scored.get(1).map_or(0, |s| s.0);
    let (in_front, cam2_from_cam1, points) = scored.into_iter().next()?;
    Some(RecoveredPose {
        cam2_from_cam1,
        in_front,
        second_in_front: second,
        points,
    })
}

/// The pose of `e` (of the four of [`decompose_essential`]) with the most correspondences
/// triangulated in front of both cameras, with the count and the points.
///
/// `None` for a non-finite `e`. Pass the inliers only: outliers vote at random.
pub fn recover_pose(e: &Matrix3<f64>, pairs: &[Correspondence]) -> Option<RecoveredPose> {
    best_by_cheirality(&decompose_essential(e)?, pairs)
}

// ---------------------------------------------------------------------------------------------
// Triangulation
// ---------------------------------------------------------------------------------------------

/// A point triangulated from two views.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Triangulation {
    pub p_in_cam1: Vector3<f64>,
    /// `z` in camera 1 and in camera 2 (positive in front).
    pub depth_in_cam1: f64,
    pub depth_in_cam2: f64,
    /// The angle at the point between the rays to the two camera centres (degrees).
    pub parallax_deg: f64,
    /// `|x1 - π(X1)|` and `|x2 - π(X2)|` in normalised units.
    pub reprojection_error_1: f64,
    pub reprojection_error_2: f64,
}

/// Limits a triangulated point must meet to be used (see [`Triangulation::check`]).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointLimits {
    pub min_parallax_deg: f64,
    /// In normalised units (`px / f`), for each view. The default is 4 px at `f = 500` px.
    pub max_reprojection_error: f64,
}

impl Default for PointLimits {
    fn default() -> Self {
        Self {
            min_parallax_deg: 1.0,
            max_reprojection_error: 4.0 / 500.0,
        }
    }
}

/// Why a triangulated point is rejected.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PointRejection {
    #[error("behind camera 1 (depth {depth})")]
    BehindCamera1 { depth: f64 },
    #[error("behind camera 2 (depth {depth})")]
    BehindCamera2 { depth: f64 },
    #[error("parallax {parallax_deg:.3} deg below {min_deg} deg")]
    LowParallax { parallax_deg: f64, min_deg: f64 },
    #[error("reprojection error {error:.3e} above {max:.3e} (normalised units)")]
    LargeReprojection { error: f64, max: f64 },
}

impl Triangulation {
    /// Accept the point when it is in front of both cameras, with at least the minimum
    /// parallax and at most the maximum reprojection error in both views (checked in that
    /// order).
    ///
    /// # Errors
    /// The first limit the point fails.
    pub fn check(&self, limits: &PointLimits) -> Result<(), PointRejection> {
        if self.depth_in_cam1 <= 0.0 {
            return Err(PointRejection::BehindCamera1 {
                depth: self.depth_in_cam1,
            });
        }
        if self.depth_in_cam2 <= 0.0 {
            return Err(PointRejection::BehindCamera2 {
                depth: self.depth_in_cam2,
            });
        }
        if self.parallax_deg.is_nan() || self.parallax_deg < limits.min_parallax_deg {
            return Err(PointRejection::LowParallax {
                parallax_deg: self.parallax_deg,
                min_deg: limits.min_parallax_deg,
            });
        }
        let error = self.reprojection_error_1.max(self.reprojection_error_2);
        if error.is_nan() || error > limits.max_reprojection_error {
            return Err(PointRejection::LargeReprojection {
                error,
                max: limits.max_reprojection_error,
            });
        }
        Ok(())
    }
}

/// Linear triangulation of `x1 ↔ x2` with camera 1 at `[I | 0]` and camera 2 at
/// `cam2_from_cam1 = [R | t]`: the homogeneous least-squares solution of
/// `x × (P X) = 0` in both views (H&Z §12.2), with the point's parallax and reprojection errors.
///
/// `None` when the solution is at infinity (parallel rays) or not finite.
///
/// ```
/// use nalgebra::{Isometry3, Point3, Vector2, Vector3};
/// use reefmap::geometry::two_view::triangulate;
/// let cam2_from_cam1 = Isometry3::translation(-1.0, 0.0, 0.0);
/// let p = Point3::new(0.5, 0.2, 4.0);
/// let q = cam2_from_cam1 * p;
/// let t = triangulate(&cam2_from_cam1, &Vector2::new(p.x / p.z, p.y / p.z), &Vector2::new(q.x / q.z, q.y / q.z))
///     .expect("finite");
/// assert!((t.p_in_cam1 - p.coords).norm() < 1e-12);
/// ```
pub fn triangulate(
    cam2_from_cam1: &Isometry3<f64>,
    x1: &Vector2<f64>,
    x2: &Vector2<f64>,
) -> Option<Triangulation> {
    let r = cam2_from_cam1.rotation.to_rotation_matrix().into_inner();
    let t = cam2_from_cam1.translation.vector;
    let mut p2 = SMatrix::<f64, 3, 4>::zeros();
    p2.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    p2.set_column(3, &t);
    let p1 = SMatrix::<f64, 3, 4>::identity();
    let mut a = nalgebra::Matrix4::<f64>::zeros();
    a.set_row(0, &(p1.row(2) * x1.x - p1.row(0)));
    a.set_row(1, &(p1.row(2) * x1.y - p1.row(1)));
    a.set_row(2, &(p2.row(2) * x2.x - p2.row(0)));
    a.set_row(3, &(p2.row(2) * x2.y - p2.row(1)));
    if a.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let vt = a.svd(false, true).v_t?;
    let h = vt.row(3);
    if h[3].abs() <= 1e-12 * h.norm() {
        return None;
    }
    let p_in_cam1 = Vector3::new(h[0] / h[3], h[1] / h[3], h[2] / h[3]);
    let p_in_cam2 = r * p_in_cam1 + t;
    let centre2 = -(r.transpose() * t);
    let (d1, d2) = (p_in_cam1, p_in_cam1 - centre2);
    let cos = (d1.dot(&d2) / (d1.norm() * d2.norm())).clamp(-1.0, 1.0);
    let err = |p: &Vector3<f64>, x: &Vector2<f64>| {
        dehomogenise(p).map_or(f64::INFINITY, |q| (q - x).norm())
    };
    Some(Triangulation {
        p_in_cam1,
        depth_in_cam1: p_in_cam1.z,
        depth_in_cam2: p_in_cam2.z,
        parallax_deg: cos.acos().to_degrees(),
        reprojection_error_1: err(&p_in_cam1, x1),
        reprojection_error_2: err(&p_in_cam2, x2),
    })
}

// ---------------------------------------------------------------------------------------------
// Homography
// ---------------------------------------------------------------------------------------------

/// The homography `x2 ~ H x1` of 4 or more correspondences by the normalised DLT (H&Z alg.
/// 4.2), scaled to unit Frobenius norm.
///
/// `None` with fewer than 4 pairs, non-finite input, or coincident points.
pub fn homography_dlt(pairs: &[Correspondence]) -> Option<Matrix3<f64>> {
    if pairs.len() < 4 || !all_finite(pairs) {
        return None;
    }
    let t1 = hartley_normalise(pairs.iter().map(|p| p.0))?;
    let t2 = hartley_normalise(pairs.iter().map(|p| p.1))?;
    let rows: Vec<[f64; 9]> = pairs
        .iter()
        .flat_map(|(a, b)| {
            let (p, q) = (apply(&t1, a), apply(&t2, b));
            let (x, y) = (p.x, p.y);
            [
                [0.0, 0.0, 0.0, -x, -y, -1.0, q.y * x, q.y * y, q.y],
                [x, y, 1.0, 0.0, 0.0, 0.0, -q.x * x, -q.x * y, -q.x],
            ]
        })
        .collect();
    let v = right_singular_vectors(&rows)?;
    let hn = matrix_from_column(&v, 8);
    let h = t2.try_inverse()? * hn * t1;
    let n = h.norm();
    (n.is_finite() && n > 0.0).then(|| h / n)
}

/// The squared transfer errors `|x2 - π(H x1)|²` and `|x1 - π(H⁻¹ x2)|²` (normalised units).
fn transfer_errors2(h: &Matrix3<f64>, h_inv: &Matrix3<f64>, pair: &Correspondence) -> (f64, f64) {
    let fwd =
        dehomogenise(&(h * ray(&pair.0))).map_or(f64::INFINITY, |p| (p - pair.1).norm_squared());
    let back = dehomogenise(&(h_inv * ray(&pair.1)))
        .map_or(f64::INFINITY, |p| (p - pair.0).norm_squared());
    (fwd, back)
}

/// The symmetric transfer error `|x2 - π(H x1)|² + |x1 - π(H⁻¹ x2)|²` (H&Z eq. 4.7), normalised
/// units squared; infinite for a singular `H`.
pub fn symmetric_transfer_error2(h: &Matrix3<f64>, pair: &Correspondence) -> f64 {
    h.try_inverse().map_or(f64::INFINITY, |hi| {
        let (a, b) = transfer_errors2(h, &hi, pair);
        a + b
    })
}

/// One decomposition of a homography: `H ∝ R + t_over_d nᵀ` for the plane `nᵀ X1 = d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HomographyDecomposition {
    pub cam2_from_cam1_rotation: UnitQuaternion<f64>,
    /// `t / d`: the translation of `cam2_from_cam1` in units of the plane's distance from
    /// camera 1.
    pub t_over_d: Vector3<f64>,
    /// The plane's unit normal in camera 1, `nᵀ X1 = d`, `d > 0`.
    pub normal_in_cam1: Vector3<f64>,
}

impl HomographyDecomposition {
    /// `cam2_from_cam1` with the translation `t / d` (the plane at unit distance).
    pub fn cam2_from_cam1(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.t_over_d),
            self.cam2_from_cam1_rotation,
        )
    }
}

fn rotation(m: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_matrix(m)
}

/// The homography's sign and scale fixed: divided by its middle singular value, and negated
/// if that makes `x2ᵀ H x1 > 0` for more correspondences (the depths ratio `λ2/λ1` of a
/// visible point is positive).
fn normalise_homography(h: &Matrix3<f64>, pairs: &[Correspondence]) -> Option<Matrix3<f64>> {
    let s = h.singular_values();
    let mut sv: Vec<f64> = s.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    if !(sv[1].is_finite() && sv[1] > 0.0) {
        return None;
    }
    let hn = h / sv[1];
    let positive = pairs
        .iter()
        .filter(|(a, b)| ray(b).dot(&(hn * ray(a))) > 0.0)
        .count();
    Some(if 2 * positive >= pairs.len() { hn } else { -hn })
}

/// The four decompositions `(R, t / d, n)` of a homography (Ma et al., *An Invitation to 3-D
/// Vision*, Algorithm 5.2): with `H` scaled to middle singular value 1 and signed by the
/// correspondences (`x2ᵀ H x1 > 0`), `Hᵀ H = V diag(σ1², 1, σ3²) Vᵀ`,
/// `u_± = (√(1 - σ3²) v1 ± √(σ1² - 1) v3) / √(σ1² - σ3²)`, `R = [H v2, H u, (H v2) × (H u)]
/// [v2, u, v2 × u]ᵀ`, `n = v2 × u`, `t / d = (H - R) n`, and the same with `(n, t)` negated.
/// Two of the four have the plane behind camera 1 for the given points (`nᵀ x1 < 0`);
/// [`select_homography_pose`] chooses by cheirality.
///
/// `pairs` only fix the sign of `H` (pass its inliers). When `H` is a rotation (`σ1 = σ3`, no
/// baseline) the one decomposition is `(H, 0, e_z)`. Empty for a non-finite or rank-deficient
/// `H`.
pub fn decompose_homography(
    h: &Matrix3<f64>,
    pairs: &[Correspondence],
) -> Vec<HomographyDecomposition> {
    if h.iter().any(|v| !v.is_finite()) {
        return Vec::new();
    }
    let Some(h) = normalise_homography(h, pairs) else {
        return Vec::new();
    };
    let eig = (h.transpose() * h).symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let (s1, s3) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[2]]);
    let v1: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
    let v2: Vector3<f64> = eig.eigenvectors.column(order[1]).into_owned();
    let v3: Vector3<f64> = eig.eigenvectors.column(order[2]).into_owned();
    if s1 - s3 < 1e-12 {
        return vec![HomographyDecomposition {
            cam2_from_cam1_rotation: rotation(&h),
            t_over_d: Vector3::zeros(),
            normal_in_cam1: Vector3::z(),
        }];
    }
    let (a, b, c) = (
        (1.0 - s3).max(0.0).sqrt(),
        (s1 - 1.0).max(0.0).sqrt(),
        (s1 - s3).sqrt(),
    );
    let mut out = Vec::with_capacity(4);
    for u in [(v1 * a + v3 * b) / c, (v1 * a - v3 * b) / c] {
        let big_u = Matrix3::from_columns(&[v2, u, v2.cross(&u)]);
        let (hv2, hu) = (h * v2, h * u);
        let big_w = Matrix3::from_columns(&[hv2, hu, hv2.cross(&hu)]);
        let r = big_w * big_u.transpose();
        let n = v2.cross(&u);
        let t = (h - r) * n;
        let rq = rotation(&r);
        out.push(HomographyDecomposition {
            cam2_from_cam1_rotation: rq,
            t_over_d: t,
            normal_in_cam1: n,
        });
        out.push(HomographyDecomposition {
            cam2_from_cam1_rotation: rq,
            t_over_d: -t,
            normal_in_cam1: -n,
        });
    }
    out
}

/// The decomposition of `h` with the most correspondences triangulated in front of both
/// cameras (the pose's translation is `t / d`, so the points are at the plane distance `d = 1`),
/// with its index in [`decompose_homography`]'s list.
///
/// `None` when `h` does not decompose.
pub fn select_homography_pose(
    h: &Matrix3<f64>,
    pairs: &[Correspondence],
) -> Option<(HomographyDecomposition, RecoveredPose)> {
    let candidates = decompose_homography(h, pairs);
    let poses: Vec<Isometry3<f64>> = candidates.iter().map(|c| c.cam2_from_cam1()).collect();
    let recovered = best_by_cheirality(&poses, pairs)?;
    let chosen = candidates
        .iter()
        .zip(&poses)
        .find(|(_, p)| **p == recovered.cam2_from_cam1)
        .map(|(c, _)| *c)?;
    Some((chosen, recovered))
}

// ---------------------------------------------------------------------------------------------
// RANSAC drivers
// ---------------------------------------------------------------------------------------------

/// Settings of [`ransac_essential`] and [`ransac_homography`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwoViewRansacParams {
    /// Probability of drawing at least one all-inlier sample.
    pub confidence: f64,
    pub max_iterations: usize,
    /// Inlier threshold in normalised units (`threshold_px / f`): on the Sampson distance for
    /// the essential matrix, on each direction's transfer error for the homography.
    pub threshold: f64,
    pub min_inliers: usize,
}

impl Default for TwoViewRansacParams {
    fn default() -> Self {
        Self {
            confidence: 0.999,
            max_iterations: 1000,
            // 1 px at a focal length of 500 px.
            threshold: 1.0 / 500.0,
            min_inliers: 15,
        }
    }
}

/// A robust fit of a 3x3 two-view model.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewFit {
    /// `E` (singular values `(1, 1, 0)`) or `H` (unit Frobenius norm).
    pub matrix: Matrix3<f64>,
    /// One flag per correspondence.
    pub inliers: Vec<bool>,
    pub inlier_count: usize,
    pub iterations: usize,
}

impl TwoViewFit {
    /// The inlier correspondences.
    pub fn inlier_pairs(&self, pairs: &[Correspondence]) -> Vec<Correspondence> {
        pairs
            .iter()
            .zip(&self.inliers)
            .filter(|(_, f)| **f)
            .map(|(p, _)| *p)
            .collect()
    }
}

fn settings(params: &TwoViewRansacParams, threshold2: f64) -> LoopSettings {
    LoopSettings {
        confidence: params.confidence,
        max_iterations: params.max_iterations,
        threshold2,
        min_inliers: params.min_inliers,
    }
}

/// The essential matrix of `pairs` by RANSAC over 5-point samples ([`essential_5point`]), with
/// inliers by the Sampson distance below `params.threshold`, adaptive iterations, and each new
/// best refit on its inliers by [`essential_8point`] while that gains inliers.
///
/// # Errors
/// [`RansacError::TooFew`] with fewer pairs than `max(min_inliers, 5)`,
/// [`RansacError::NoConsensus`] when no model reaches that many inliers.
pub fn ransac_essential(
    pairs: &[Correspondence],
    params: &TwoViewRansacParams,
    rng: &mut impl Rng,
) -> Result<TwoViewFit, RansacError> {
    let fit = consensus(
        pairs,
        5,
        &settings(params, params.threshold * params.threshold),
        rng,
        essential_5point,
        sampson_distance2,
        |_, inliers| essential_8point(inliers),
    )?;
    Ok(TwoViewFit {
        matrix: fit.model,
        inliers: fit.inliers,
        inlier_count: fit.inlier_count,
        iterations: fit.iterations,
    })
}

/// The larger of the two squared transfer errors: an inlier must transfer well both ways.
fn homography_error2(h: &Matrix3<f64>, pair: &Correspondence) -> f64 {
    h.try_inverse().map_or(f64::INFINITY, |hi| {
        let (a, b) = transfer_errors2(h, &hi, pair);
        a.max(b)
    })
}

/// The homography of `pairs` by RANSAC over 4-point samples ([`homography_dlt`]), inliers
/// those whose transfer errors in both directions (the terms of the symmetric transfer error)
/// are below `params.threshold`, adaptive iterations, DLT refits on the inliers.
///
/// # Errors
/// As [`ransac_essential`], with a minimal sample of 4.
pub fn ransac_homography(
    pairs: &[Correspondence],
    params: &TwoViewRansacParams,
    rng: &mut impl Rng,
) -> Result<TwoViewFit, RansacError> {
    let fit = consensus(
        pairs,
        4,
        &settings(params, params.threshold * params.threshold),
        rng,
        |s| homography_dlt(s).into_iter().collect(),
        homography_error2,
        |_, inliers| homography_dlt(inliers),
    )?;
    Ok(TwoViewFit {
        matrix: fit.model,
        inliers: fit.inliers,
        inlier_count: fit.inlier_count,
        iterations: fit.iterations,
    })
}

// ---------------------------------------------------------------------------------------------
// ORB-SLAM model selection and initialisation
// ---------------------------------------------------------------------------------------------

/// ORB-SLAM's chi-square gate for the homography (2 d.o.f., 95 %).
pub const CHI2_HOMOGRAPHY: f64 = 5.991;
/// ORB-SLAM's chi-square gate for the epipolar distance (1 d.o.f., 95 %).
pub const CHI2_EPIPOLAR: f64 = 3.841;

/// ORB-SLAM's homography score (`Initializer::CheckHomography`): for each correspondence and
/// each direction, `chi = |x' - π(H x)|² / σ²`; a term below [`CHI2_HOMOGRAPHY`] adds
/// `5.991 - chi`; a correspondence is an inlier when both directions pass. `sigma` is in
/// normalised units. A singular `H` scores 0 with no inliers.
pub fn score_homography(
    h: &Matrix3<f64>,
    pairs: &[Correspondence],
    sigma: f64,
) -> (f64, Vec<bool>) {
    let Some(hi) = h.try_inverse() else {
        return (0.0, vec![false; pairs.len()]);
    };
    let inv_s2 = 1.0 / (sigma * sigma);
    let mut score = 0.0;
    let flags = pairs
        .iter()
        .map(|p| {
            let (a, b) = transfer_errors2(h, &hi, p);
            let mut inlier = true;
            for chi in [a * inv_s2, b * inv_s2] {
                if chi > CHI2_HOMOGRAPHY || chi.is_nan() {
                    inlier = false;
                } else {
                    score += CHI2_HOMOGRAPHY - chi;
                }
            }
            inlier
        })
        .collect();
    (score, flags)
}

/// ORB-SLAM's fundamental-matrix score (`Initializer::CheckFundamental`) for an essential
/// matrix in normalised coordinates: for each correspondence and each image, `chi` is the
/// squared distance of the point to its epipolar line over `σ²`; a term below
/// [`CHI2_EPIPOLAR`] (3.841, one d.o.f.) adds `5.991 - chi` (ORB-SLAM scores with the
/// homography's constant so that the two scores are comparable); inliers pass both.
pub fn score_epipolar(e: &Matrix3<f64>, pairs: &[Correspondence], sigma: f64) -> (f64, Vec<bool>) {
    let inv_s2 = 1.0 / (sigma * sigma);
    let mut score = 0.0;
    let flags = pairs
        .iter()
        .map(|(a, b)| {
            let (x1, x2) = (ray(a), ray(b));
            let (l2, l1) = (e * x1, e.transpose() * x2);
            let num = x2.dot(&l2);
            let mut inlier = true;
            for l in [l2, l1] {
                let chi = num * num / (l.x * l.x + l.y * l.y) * inv_s2;
                if chi > CHI2_EPIPOLAR || chi.is_nan() {
                    inlier = false;
                } else {
                    score += CHI2_HOMOGRAPHY - chi;
                }
            }
            inlier
        })
        .collect();
    (score, flags)
}

/// Which model initialised the map.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TwoViewModel {
    Homography,
    Essential,
}

/// Settings of [`initialize`], ORB-SLAM's values by default (its pixel values at a focal length
/// of 500 px).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitParams {
    /// Measurement noise in normalised units (`sigma_px / f`); the RANSAC thresholds are
    /// `√5.991 σ` (homography) and `√3.841 σ` (Sampson), the reprojection limit `2 σ`.
    pub sigma: f64,
    pub confidence: f64,
    pub max_iterations: usize,
    /// Choose the homography when `S_H / (S_H + S_F)` exceeds this.
    pub homography_ratio: f64,
    /// With `Some(r)`, the essential matrix only when the ratio is below `r` (else
    /// [`InitError::Undecided`]): between `r` and `homography_ratio` a homography explains the
    /// views nearly as well, so the motion is close to a pure rotation (or the scene to a
    /// plane) and the translation the essential matrix gives is poorly determined.
    pub epipolar_max_ratio: Option<f64>,
    /// The parallax of the good points must reach this: their median, or with
    /// `parallax_rank = Some(k)` the `k`-th largest (ORB-SLAM's test, `k = 50`: enough points
    /// with parallax, whatever the rest have; forward motion leaves the points near the focus of
    /// expansion without any).
    pub min_parallax_deg: f64,
    pub parallax_rank: Option<usize>,
    /// At least this many good points (in front, reprojection below `2 σ`)…
    pub min_triangulated: usize,
    /// …and at least this fraction of the chosen model's inliers.
    pub min_good_fraction: f64,
    /// The runner-up pose must have fewer than this fraction of the best one's good points.
    pub ambiguity_ratio: f64,
}

impl Default for InitParams {
    fn default() -> Self {
        Self {
            sigma: 1.0 / 500.0,
            confidence: 0.999,
            max_iterations: 200,
            homography_ratio: 0.45,
            epipolar_max_ratio: None,
            min_parallax_deg: 1.0,
            parallax_rank: None,
            min_triangulated: 50,
            min_good_fraction: 0.9,
            ambiguity_ratio: 0.75,
        }
    }
}

/// One initial map point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitPoint {
    /// Index of its correspondence.
    pub index: usize,
    /// In camera 1, at the scale `|t| = 1`.
    pub p_in_cam1: Vector3<f64>,
    pub parallax_deg: f64,
}

/// A successful two-view initialisation.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewInit {
    pub model: TwoViewModel,
    /// `|t| = 1`.
    pub cam2_from_cam1: Isometry3<f64>,
    /// The good points (in front of both cameras, reprojection below `2 σ`).
    pub points: Vec<InitPoint>,
    pub median_parallax_deg: f64,
    /// ORB-SLAM's scores and `R_H = S_H / (S_H + S_F)`.
    pub score_homography: f64,
    pub score_epipolar: f64,
    pub ratio_homography: f64,
    /// The chosen model's inliers by its score.
    pub inliers: Vec<bool>,
}

/// Why two views do not initialise.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum InitError {
    #[error("{pairs} correspondences: at least {needed} are needed")]
    TooFewCorrespondences { pairs: usize, needed: usize },
    #[error("neither a homography nor an essential matrix fits")]
    NoModel,
    #[error(
        "a homography explains the views nearly as well as the essential matrix (ratio {ratio:.3})"
    )]
    Undecided { ratio: f64 },
    #[error("{model:?}: {inliers} inliers, at least {needed} are needed")]
    TooFewInliers {
        model: TwoViewModel,
        inliers: usize,
        needed: usize,
    },
    #[error("{model:?}: {triangulated} good points, at least {needed} are needed")]
    TooFewTriangulated {
        model: TwoViewModel,
        triangulated: usize,
        needed: usize,
    },
    #[error("{model:?}: parallax {parallax_deg:.3} deg below {min_deg} deg")]
    LowParallax {
        model: TwoViewModel,
        parallax_deg: f64,
        min_deg: f64,
    },
    #[error("{model:?}: ambiguous pose ({best} good points against {second})")]
    Ambiguous {
        model: TwoViewModel,
        best: usize,
        second: usize,
    },
}

/// A scored model.
struct Scored {
    matrix: Matrix3<f64>,
    score: f64,
    inliers: Vec<bool>,
}

fn fit_and_score(
    pairs: &[Correspondence],
    params: &InitParams,
    rng: &mut impl Rng,
) -> (Option<Scored>, Option<Scored>) {
    let ransac = |chi2: f64| TwoViewRansacParams {
        confidence: params.confidence,
        max_iterations: params.max_iterations,
        threshold: chi2.sqrt() * params.sigma,
        min_inliers: 8,
    };
    let h = ransac_homography(pairs, &ransac(CHI2_HOMOGRAPHY), rng)
        .ok()
        .map(|f| {
            let (score, inliers) = score_homography(&f.matrix, pairs, params.sigma);
            Scored {
                matrix: f.matrix,
                score,
                inliers,
            }
        });
    let e = ransac_essential(pairs, &ransac(CHI2_EPIPOLAR), rng)
        .ok()
        .map(|f| {
            let (score, inliers) = score_epipolar(&f.matrix, pairs, params.sigma);
            Scored {
                matrix: f.matrix,
                score,
                inliers,
            }
        });
    (h, e)
}

/// Candidate poses of the chosen model (unit translation).
fn candidate_poses(
    model: TwoViewModel,
    m: &Matrix3<f64>,
    inlier_pairs: &[Correspondence],
) -> Vec<Isometry3<f64>> {
    match model {
        TwoViewModel::Essential => decompose_essential(m).map_or(Vec::new(), |p| p.to_vec()),
        TwoViewModel::Homography => decompose_homography(m, inlier_pairs)
            .iter()
            .filter(|d| d.t_over_d.norm() > 0.0)
            .map(|d| {
                Isometry3::from_parts(
                    Translation3::from(d.t_over_d.normalize()),
                    d.cam2_from_cam1_rotation,
                )
            })
            .collect(),
    }
}

/// The good points of a pose: in front of both cameras, reprojection within the limit
/// (parallax is judged over the whole set afterwards).
fn good_points(
    pose: &Isometry3<f64>,
    pairs: &[Correspondence],
    index: &[usize],
    max_error: f64,
) -> Vec<InitPoint> {
    pairs
        .iter()
        .zip(index)
        .filter_map(|((a, b), &i)| {
            let t = triangulate(pose, a, b)?;
            let limits = PointLimits {
                min_parallax_deg: 0.0,
                max_reprojection_error: max_error,
            };
            t.check(&limits).ok().map(|_| InitPoint {
                index: i,
                p_in_cam1: t.p_in_cam1,
                parallax_deg: t.parallax_deg,
            })
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// ORB-SLAM's monocular initialisation from two views.
///
/// Fits a homography and an essential matrix by RANSAC (thresholds from `params.sigma`),
/// scores both as ORB-SLAM does ([`score_homography`], [`score_epipolar`]), and takes the
/// homography when `R_H = S_H / (S_H + S_F) > params.homography_ratio` (0.45, as the ORB-SLAM
/// paper). The chosen model's candidate poses are triangulated on its inliers; the best must
/// have at least `max(min_triangulated, min_good_fraction · inliers)` good points (in front of
/// both cameras, reprojection error at most `2 σ` in both views), a runner-up with fewer than
/// `ambiguity_ratio` times as many, and a parallax of at least `min_parallax_deg` (the median, or
/// with `parallax_rank` ORB-SLAM's `k`-th largest; ORB-SLAM also takes an ambiguity ratio of 0.7
/// for the fundamental matrix).
///
/// The pose's translation has unit length and the points are at that scale.
///
/// # Errors
/// See [`InitError`]: too few correspondences (8) or inliers, no model, too few good points,
/// too little parallax, or an ambiguous pose.
pub fn initialize(
    pairs: &[Correspondence],
    params: &InitParams,
    rng: &mut impl Rng,
) -> Result<TwoViewInit, InitError> {
    const NEEDED: usize = 8;
    if pairs.len() < NEEDED {
        return Err(InitError::TooFewCorrespondences {
            pairs: pairs.len(),
            needed: NEEDED,
        });
    }
    let (h, e) = fit_and_score(pairs, params, rng);
    let (sh, sf) = (
        h.as_ref().map_or(0.0, |s| s.score),
        e.as_ref().map_or(0.0, |s| s.score),
    );
    if sh + sf <= 0.0 {
        return Err(InitError::NoModel);
    }
    let ratio = sh / (sh + sf);
    if ratio <= params.homography_ratio && params.epipolar_max_ratio.is_some_and(|r| ratio >= r) {
        return Err(InitError::Undecided { ratio });
    }
    let (model, chosen) = match (ratio > params.homography_ratio, h, e) {
        (true, Some(h), _) => (TwoViewModel::Homography, h),
        (false, _, Some(e)) => (TwoViewModel::Essential, e),
        (_, Some(h), None) => (TwoViewModel::Homography, h),
        (_, None, Some(e)) => (TwoViewModel::Essential, e),
        (_, None, None) => return Err(InitError::NoModel),
    };
    let index: Vec<usize> = (0..pairs.len()).filter(|&i| chosen.inliers[i]).collect();
    let inlier_pairs: Vec<Correspondence> = index.iter().map(|&i| pairs[i]).collect();
    let needed = params
        .min_triangulated
        .max((params.min_good_fraction * inlier_pairs.len() as f64).ceil() as usize);
    if inlier_pairs.len() < params.min_triangulated {
        return Err(InitError::TooFewInliers {
            model,
            inliers: inlier_pairs.len(),
            needed: params.min_triangulated,
        });
    }
    let mut ranked: Vec<(Isometry3<f64>, Vec<InitPoint>)> =
        candidate_poses(model, &chosen.matrix, &inlier_pairs)
            .into_iter()
            .map(|p| {
                let good = good_points(&p, &inlier_pairs, &index, 2.0 * params.sigma);
                (p, good)
            })
            .collect();
    ranked.sort_by_key(|r| std::cmp::Reverse(r.1.len()));
    let second = ranked.get(1).map_or(0, |r| r.1.len());
    let Some((pose, points)) = ranked.into_iter().next() else {
        return Err(InitError::NoModel);
    };
    if points.len() < needed {
        return Err(InitError::TooFewTriangulated {
            model,
            triangulated: points.len(),
            needed,
        });
    }
    if second as f64 >= params.ambiguity_ratio * points.len() as f64 {
        return Err(InitError::Ambiguous {
            model,
            best: points.len(),
            second,
        });
    }
    let parallaxes: Vec<f64> = points.iter().map(|p| p.parallax_deg).collect();
    let tested = match params.parallax_rank {
        None => median(parallaxes.clone()),
        Some(k) => {
            let mut sorted = parallaxes.clone();
            sorted.sort_by(|a, b| b.total_cmp(a));
            let rank = k.saturating_sub(1).min(sorted.len().saturating_sub(1));
            sorted.get(rank).copied().unwrap_or(f64::NAN)
        }
    };
    let parallax = median(parallaxes);
    if tested.is_nan() || tested < params.min_parallax_deg {
        return Err(InitError::LowParallax {
            model,
            parallax_deg: tested,
            min_deg: params.min_parallax_deg,
        });
    }
    Ok(TwoViewInit {
        model,
        cam2_from_cam1: pose,
        points,
        median_parallax_deg: parallax,
        score_homography: sh,
        score_epipolar: sf,
        ratio_homography: ratio,
        inliers: chosen.inliers,
    })
}

/// `[t]x R` of a pose: the essential matrix of `cam2_from_cam1`.
pub fn essential_from_pose(cam2_from_cam1: &Isometry3<f64>) -> Matrix3<f64> {
    hat(&cam2_from_cam1.translation.vector)
        * cam2_from_cam1.rotation.to_rotation_matrix().into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;
    use rand::rngs::ChaCha8Rng;
    use rand::{RngExt, SeedableRng};
    use rand_distr::{Distribution, StandardNormal};

    /// A random relative pose: rotation up to ~0.3 rad, translation of length 0.3-1 in a
    /// random direction.
    fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        let w = Vector3::new(
            rng.random_range(-0.2..0.2),
            rng.random_range(-0.2..0.2),
            rng.random_range(-0.2..0.2),
        );
        let t = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-0.5..0.5),
        );
        Isometry3::new(t.normalize() * rng.random_range(0.3..1.0), w)
    }

    fn project(p: &Vector3<f64>) -> Vector2<f64> {
        Vector2::new(p.x / p.z, p.y / p.z)
    }

    /// Points in front of camera 1 (depth 2-8 m, within ±0.6 normalised) that are also in
    /// front of camera 2, with their correspondences.
    fn general_scene(
        pose: &Isometry3<f64>,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> (Vec<Vector3<f64>>, Vec<Correspondence>) {
        let mut pts = Vec::new();
        let mut pairs = Vec::new();
        while pairs.len() < n {
            let z: f64 = rng.random_range(2.0..8.0);
            let p = Vector3::new(
                rng.random_range(-0.6..0.6) * z,
                rng.random_range(-0.6..0.6) * z,
                z,
            );
            let q = (pose * Point3::from(p)).coords;
            if q.z < 0.5 {
                continue;
            }
            pts.push(p);
            pairs.push((project(&p), project(&q)));
        }
        (pts, pairs)
    }

    /// A plane tilted ~35 deg about x and ~20 deg about y, 4 m ahead of camera 1.
    fn plane() -> (Vector3<f64>, f64) {
        let n = UnitQuaternion::from_euler_angles(0.6, 0.35, 0.0) * Vector3::new(0.0, 0.0, 1.0);
        (n, 4.0)
    }

    fn planar_scene(pose: &Isometry3<f64>, n: usize, rng: &mut ChaCha8Rng) -> Vec<Correspondence> {
        let (normal, d) = plane();
        let mut pairs = Vec::new();
        while pairs.len() < n {
            let x = Vector2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
            let r = ray(&x);
            let lambda = d / normal.dot(&r);
            if lambda <= 0.0 {
                continue;
            }
            let q = (pose * Point3::from(r * lambda)).coords;
            if q.z < 0.5 {
                continue;
            }
            pairs.push((x, project(&q)));
        }
        pairs
    }

    fn add_noise(
        pairs: &mut [Correspondence],
        sigma: f64,
        outlier_fraction: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<bool> {
        let n = pairs.len();
        pairs
            .iter_mut()
            .enumerate()
            .map(|(i, (a, b))| {
                let g = |rng: &mut ChaCha8Rng| {
                    let s: f64 = StandardNormal.sample(rng);
                    s * sigma
                };
                *a += Vector2::new(g(rng), g(rng));
                *b += Vector2::new(g(rng), g(rng));
                let outlier = (i as f64) < outlier_fraction * n as f64;
                if outlier {
                    *b = Vector2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
                }
                !outlier
            })
            .collect()
    }

    /// `min(|a - b|, |a + b|)` of the unit-Frobenius versions.
    fn up_to_scale(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
        let (a, b) = (a / a.norm(), b / b.norm());
        (a - b).norm().min((a + b).norm())
    }

    fn rotation_error(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        a.angle_to(b)
    }

    fn direction_error(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
        (a.normalize() - b.normalize()).norm()
    }

    #[test]
    fn essential_from_pose_satisfies_the_epipolar_constraint_in_our_convention() {
        // Convention check: x2ᵀ [t]x R x1 = 0 for X2 = R X1 + t, and the opposite product
        // does not vanish.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let pose = random_pose(&mut rng);
        let (_, pairs) = general_scene(&pose, 20, &mut rng);
        let e = essential_from_pose(&pose);
        let max = pairs
            .iter()
            .map(|(a, b)| ray(b).dot(&(e * ray(a))).abs())
            .fold(0.0, f64::max);
        assert!(max < 1e-12, "{max}");
        let swapped = pairs
            .iter()
            .map(|(a, b)| ray(a).dot(&(e * ray(b))).abs())
            .fold(0.0, f64::max);
        assert!(swapped > 1e-3, "{swapped}");
    }

    #[test]
    fn eight_point_recovers_the_pose_on_exact_data() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for _ in 0..20 {
            let pose = random_pose(&mut rng);
            let (_, pairs) = general_scene(&pose, 30, &mut rng);
            let e = essential_8point(&pairs).expect("fit");
            let sv = e.singular_values();
            let mut s: Vec<f64> = sv.iter().copied().collect();
            s.sort_by(|a, b| b.total_cmp(a));
            assert!((s[0] - 1.0).abs() < 1e-12 && (s[1] - 1.0).abs() < 1e-12 && s[2] < 1e-12);
            assert!(up_to_scale(&e, &essential_from_pose(&pose)) < 1e-6);
            let rec = recover_pose(&e, &pairs).expect("pose");
            assert_eq!(rec.in_front, pairs.len());
            assert!(rotation_error(&rec.cam2_from_cam1.rotation, &pose.rotation) < 1e-6);
            let t_err = direction_error(
                &rec.cam2_from_cam1.translation.vector,
                &pose.translation.vector,
            );
            assert!(t_err < 1e-6, "translation direction error {t_err}");
        }
        assert!(essential_8point(&[(Vector2::zeros(), Vector2::zeros()); 7]).is_none());
    }

    #[test]
    fn five_point_has_the_truth_among_its_solutions_for_random_scenes() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut counts = Vec::new();
        for _ in 0..200 {
            let pose = random_pose(&mut rng);
            let (_, pairs) = general_scene(&pose, 5, &mut rng);
            let sols = essential_5point(&pairs);
            counts.push(sols.len());
            let truth = essential_from_pose(&pose);
            let best = sols
                .iter()
                .map(|e| up_to_scale(e, &truth))
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "best {best} of {} solutions", sols.len());
            // Every solution satisfies the five constraints and is essential.
            for e in &sols {
                for (a, b) in &pairs {
                    assert!(ray(b).dot(&(e * ray(a))).abs() < 1e-8);
                }
                assert!(e.determinant().abs() < 1e-8);
            }
            assert!(sols.len() <= 10);
        }
        // The truth is always found, so no scene gave zero solutions.
        assert!(counts.iter().all(|&c| (1..=10).contains(&c)));
    }

    #[test]
    fn homography_dlt_and_decomposition_recover_the_plane_and_motion() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (normal, d) = plane();
        for _ in 0..20 {
            let pose = random_pose(&mut rng);
            let pairs = planar_scene(&pose, 40, &mut rng);
            let h = homography_dlt(&pairs).expect("fit");
            let r = pose.rotation.to_rotation_matrix().into_inner();
            let truth = r + pose.translation.vector * normal.transpose() / d;
            assert!(up_to_scale(&h, &truth) < 1e-9);
            let cands = decompose_homography(&h, &pairs);
            assert_eq!(cands.len(), 4);
            let hit = cands.iter().any(|c| {
                rotation_error(&c.cam2_from_cam1_rotation, &pose.rotation) < 1e-6
                    && (c.normal_in_cam1 - normal).norm() < 1e-6
                    && (c.t_over_d - pose.translation.vector / d).norm() < 1e-6
            });
            assert!(hit, "{cands:?}");
            // Each candidate reproduces H (our sign and scale): H ∝ R + (t/d) nᵀ.
            for c in &cands {
                let m = c.cam2_from_cam1_rotation.to_rotation_matrix().into_inner()
                    + c.t_over_d * c.normal_in_cam1.transpose();
                assert!(up_to_scale(&m, &h) < 1e-9);
            }
            // Cheirality picks a candidate with every point in front of both cameras.
            let (chosen, rec) = select_homography_pose(&h, &pairs).expect("pose");
            assert_eq!(rec.in_front, pairs.len());
            assert!(
                pairs
                    .iter()
                    .all(|(a, _)| chosen.normal_in_cam1.dot(&ray(a)) > 0.0)
            );
        }
    }

    #[test]
    fn a_pure_rotation_homography_decomposes_to_the_rotation() {
        let r = UnitQuaternion::from_euler_angles(0.1, -0.2, 0.05);
        let h = r.to_rotation_matrix().into_inner() * 2.5;
        let x = Vector2::new(0.1, 0.2);
        let pair = (x, project(&(r * ray(&x))));
        let c = decompose_homography(&h, &[pair]);
        assert_eq!(c.len(), 1);
        assert!(rotation_error(&c[0].cam2_from_cam1_rotation, &r) < 1e-12);
        assert_eq!(c[0].t_over_d, Vector3::zeros());
    }

    #[test]
    fn triangulation_is_exact_and_flags_low_parallax_and_points_behind() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let pose = random_pose(&mut rng);
        let (pts, pairs) = general_scene(&pose, 50, &mut rng);
        for (p, (a, b)) in pts.iter().zip(&pairs) {
            let t = triangulate(&pose, a, b).expect("finite");
            assert!((t.p_in_cam1 - p).norm() < 1e-9 * p.norm());
            assert!(t.reprojection_error_1 < 1e-12 && t.reprojection_error_2 < 1e-12);
            // The parallax by its definition at the point.
            let c2 = pose.inverse() * Point3::origin();
            let expected = p.angle(&(p - c2.coords)).to_degrees();
            assert!((t.parallax_deg - expected).abs() < 1e-9);
            assert_eq!(t.check(&PointLimits::default()), Ok(()));
        }
        // A far point seen over a short baseline: low parallax.
        let small = Isometry3::translation(-0.01, 0.0, 0.0);
        let p = Vector3::new(0.3, -0.2, 20.0);
        let q = (small * Point3::from(p)).coords;
        let t = triangulate(&small, &project(&p), &project(&q)).expect("finite");
        assert!((t.p_in_cam1 - p).norm() < 1e-6);
        assert!(matches!(
            t.check(&PointLimits::default()),
            Err(PointRejection::LowParallax { .. })
        ));
        // A point behind both cameras projects where it would in front (x = X/Z): the DLT
        // finds it behind.
        let sideways = Isometry3::translation(-1.0, 0.0, 0.0);
        let p = Vector3::new(0.5, 0.2, -4.0);
        let q = (sideways * Point3::from(p)).coords;
        let t = triangulate(&sideways, &project(&p), &project(&q)).expect("finite");
        assert!((t.p_in_cam1 - p).norm() < 1e-9);
        assert!(matches!(
            t.check(&PointLimits::default()),
            Err(PointRejection::BehindCamera1 { .. })
        ));
        // In front of camera 1, behind camera 2 (camera 2 is 10 m forward).
        let forward = Isometry3::translation(0.2, 0.0, -10.0);
        let p = Vector3::new(0.5, 0.2, 4.0);
        let q = (forward * Point3::from(p)).coords;
        let t = triangulate(&forward, &project(&p), &project(&q)).expect("finite");
        assert!(matches!(
            t.check(&PointLimits::default()),
            Err(PointRejection::BehindCamera2 { .. })
        ));
        // A wrong correspondence: large reprojection error.
        let t = triangulate(&pose, &pairs[0].0, &(pairs[0].1 + Vector2::new(0.0, 0.05)))
            .expect("finite");
        assert!(matches!(
            t.check(&PointLimits::default()),
            Err(PointRejection::LargeReprojection { .. })
        ));
    }

    #[test]
    fn the_wrong_essential_decompositions_put_points_behind() {
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let pose = random_pose(&mut rng);
        let (_, pairs) = general_scene(&pose, 40, &mut rng);
        let cands = decompose_essential(&essential_from_pose(&pose)).expect("decomposes");
        let counts: Vec<usize> = cands
            .iter()
            .map(|c| {
                count_in_front(
                    &pairs
                        .iter()
                        .map(|(a, b)| triangulate(c, a, b))
                        .collect::<Vec<_>>(),
                )
            })
            .collect();
        assert_eq!(counts.iter().filter(|&&c| c == pairs.len()).count(), 1);
        let rec = recover_pose(&essential_from_pose(&pose), &pairs).expect("pose");
        assert!(rec.second_in_front < pairs.len());
    }

    const SIGMA: f64 = 0.5 / 500.0;

    #[test]
    fn ransac_essential_recovers_the_pose_through_noise_and_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for seed in 0..5 {
            let pose = random_pose(&mut rng);
            let (_, mut pairs) = general_scene(&pose, 300, &mut rng);
            let truth = add_noise(&mut pairs, SIGMA, 0.3, &mut rng);
            let params = TwoViewRansacParams {
                threshold: 2.0 * SIGMA,
                ..TwoViewRansacParams::default()
            };
            let fit = ransac_essential(&pairs, &params, &mut ChaCha8Rng::seed_from_u64(seed))
                .expect("fit");
            let wrong = fit
                .inliers
                .iter()
                .zip(&truth)
                .filter(|(a, b)| a != b)
                .count();
            assert!(wrong < 15, "{wrong} misclassified");
            let rec = recover_pose(&fit.matrix, &fit.inlier_pairs(&pairs)).expect("pose");
            let dr = rotation_error(&rec.cam2_from_cam1.rotation, &pose.rotation);
            let dt = direction_error(
                &rec.cam2_from_cam1.translation.vector,
                &pose.translation.vector,
            );
            assert!(dr < 2e-3 && dt < 2e-2, "rotation {dr} rad, direction {dt}");
        }
    }

    #[test]
    fn ransac_homography_recovers_the_plane_through_noise_and_outliers() {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let (normal, _) = plane();
        for seed in 0..5 {
            let pose = random_pose(&mut rng);
            let mut pairs = planar_scene(&pose, 300, &mut rng);
            let truth = add_noise(&mut pairs, SIGMA, 0.3, &mut rng);
            // Noise in both images: each transfer error has about 2σ² per coordinate, so
            // 4σ keeps ~98 % of the inliers in each direction.
            let params = TwoViewRansacParams {
                threshold: 4.0 * SIGMA,
                ..TwoViewRansacParams::default()
            };
            let fit = ransac_homography(&pairs, &params, &mut ChaCha8Rng::seed_from_u64(seed))
                .expect("fit");
            let wrong = fit
                .inliers
                .iter()
                .zip(&truth)
                .filter(|(a, b)| a != b)
                .count();
            assert!(wrong < 15, "{wrong} misclassified");
            let inl = fit.inlier_pairs(&pairs);
            let hit = decompose_homography(&fit.matrix, &inl).iter().any(|c| {
                rotation_error(&c.cam2_from_cam1_rotation, &pose.rotation) < 5e-3
                    && (c.normal_in_cam1 - normal).norm() < 5e-2
                    && direction_error(&c.t_over_d, &pose.translation.vector) < 5e-2
            });
            assert!(hit);
        }
    }

    #[test]
    fn forward_motion_initialises_on_the_kth_largest_parallax_not_the_median() {
        // Straight ahead: points near the focus of expansion have almost no parallax.
        let pose = Isometry3::new(Vector3::new(0.0, 0.0, -0.2), Vector3::new(0.0, 0.01, 0.0));
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let (_, mut pairs) = general_scene(&pose, 300, &mut rng);
        add_noise(&mut pairs, SIGMA, 0.0, &mut rng);
        let median = InitParams::default();
        let median_result = initialize(&pairs, &median, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(
            matches!(median_result, Err(InitError::LowParallax { .. })),
            "{:?}",
            median_result.map(|i| i.median_parallax_deg)
        );
        let ranked = InitParams {
            parallax_rank: Some(50),
            ..median
        };
        let init = match initialize(&pairs, &ranked, &mut ChaCha8Rng::seed_from_u64(1)) {
            Ok(init) => init,
            Err(e) => panic!("50 points with more than 1 deg: {e}"),
        };
        assert!(init.median_parallax_deg < 1.0);
        let mut p: Vec<f64> = init.points.iter().map(|q| q.parallax_deg).collect();
        p.sort_by(|a, b| b.total_cmp(a));
        assert!(p[49] >= 1.0);
        assert!(
            direction_error(
                &init.cam2_from_cam1.translation.vector,
                &pose.translation.vector
            ) < 5e-2
        );
    }

    #[test]
    fn an_essential_matrix_too_close_to_a_homography_is_undecided() {
        let pose = Isometry3::new(
            Vector3::new(0.6, 0.1, 0.05),
            Vector3::new(0.02, -0.08, 0.03),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (_, mut pairs) = general_scene(&pose, 200, &mut rng);
        add_noise(&mut pairs, SIGMA, 0.1, &mut rng);
        let params = InitParams::default();
        let ratio = initialize(&pairs, &params, &mut ChaCha8Rng::seed_from_u64(1))
            .expect("general initialisation")
            .ratio_homography;
        let strict = InitParams {
            epipolar_max_ratio: Some(ratio - 0.01),
            ..params
        };
        let result = initialize(&pairs, &strict, &mut ChaCha8Rng::seed_from_u64(1));
        assert!(
            matches!(result, Err(InitError::Undecided { .. })),
            "{:?}",
            result.map(|i| i.ratio_homography)
        );
        let lenient = InitParams {
            epipolar_max_ratio: Some(ratio + 0.01),
            ..params
        };
        assert!(initialize(&pairs, &lenient, &mut ChaCha8Rng::seed_from_u64(1)).is_ok());
    }

    #[test]
    fn model_selection_picks_h_for_a_plane_and_e_for_depth() {
        // ORB-SLAM's σ (1 px at f = 500 px) over matches with 0.5 px noise in both images. At
        // a σ equal to the noise an exact plane scores R_H ≈ 0.41 in expectation (the transfer
        // error has two degrees of freedom and the noise of both images, the epipolar distance
        // one), below 0.45: the rule relies on σ overstating the noise. See
        // `the_homography_ratio_of_a_plane_depends_on_sigma_over_the_noise`.
        let params = InitParams::default();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let pose = Isometry3::new(
            Vector3::new(0.6, 0.1, 0.05),
            Vector3::new(0.02, -0.08, 0.03),
        );

        let mut plane_pairs = planar_scene(&pose, 200, &mut rng);
        add_noise(&mut plane_pairs, SIGMA, 0.1, &mut rng);
        let init = initialize(&plane_pairs, &params, &mut ChaCha8Rng::seed_from_u64(1))
            .expect("planar initialisation");
        assert_eq!(init.model, TwoViewModel::Homography);
        assert!(init.ratio_homography > 0.45);
        assert!(rotation_error(&init.cam2_from_cam1.rotation, &pose.rotation) < 5e-3);
        assert!(
            direction_error(
                &init.cam2_from_cam1.translation.vector,
                &pose.translation.vector
            ) < 3e-2
        );

        let (pts, mut pairs) = general_scene(&pose, 200, &mut rng);
        add_noise(&mut pairs, SIGMA, 0.1, &mut rng);
        let init = initialize(&pairs, &params, &mut ChaCha8Rng::seed_from_u64(1))
            .expect("general initialisation");
        assert_eq!(init.model, TwoViewModel::Essential);
        assert!(init.ratio_homography < 0.45);
        assert!(rotation_error(&init.cam2_from_cam1.rotation, &pose.rotation) < 5e-3);
        assert!(
            direction_error(
                &init.cam2_from_cam1.translation.vector,
                &pose.translation.vector
            ) < 3e-2
        );
        assert!(init.points.len() >= 150, "{} points", init.points.len());
        assert!(init.median_parallax_deg > 1.0);
        // The points are the truth at the scale |t| = 1 (to a few per cent with this noise).
        let scale = pose.translation.vector.norm();
        let rel: Vec<f64> = init
            .points
            .iter()
            .map(|p| (p.p_in_cam1 * scale - pts[p.index]).norm() / pts[p.index].norm())
            .collect();
        let med = median(rel);
        assert!(med < 0.03, "median relative point error {med}");
    }

    #[test]
    fn the_homography_ratio_of_a_plane_depends_on_sigma_over_the_noise() {
        // The scores of the true H and E on an exact plane with noise σ in both images. In
        // expectation per direction: H, chi = |e|²/σ² ~ Exp(mean 4), 5.991 - 4 (1 - e^-1.498)
        // = 2.89; F, chi = 2 Z², 5.991 P(Z² < 1.92) - 2 P(χ²₃ < 1.92) = 4.17; R_H = 0.41.
        // With σ twice the noise: 4.99 against 5.47, R_H = 0.48.
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let pose = Isometry3::new(
            Vector3::new(0.3, 0.05, 0.02),
            Vector3::new(0.02, -0.04, 0.01),
        );
        let (normal, d) = plane();
        let mut pairs = planar_scene(&pose, 4000, &mut rng);
        add_noise(&mut pairs, SIGMA, 0.0, &mut rng);
        let r = pose.rotation.to_rotation_matrix().into_inner();
        let h = r + pose.translation.vector * normal.transpose() / d;
        let e = essential_from_pose(&pose);
        let ratio = |sigma: f64| {
            let sh = score_homography(&h, &pairs, sigma).0;
            let sf = score_epipolar(&e, &pairs, sigma).0;
            sh / (sh + sf)
        };
        let (matched, doubled) = (ratio(SIGMA), ratio(2.0 * SIGMA));
        assert!((matched - 0.41).abs() < 0.03, "R_H at σ = noise: {matched}");
        assert!(
            doubled > 0.45 && (doubled - 0.48).abs() < 0.03,
            "R_H at σ = 2 noise: {doubled}"
        );
        // Without noise both score the maximum: 2 · 5.991 each.
        let exact = planar_scene(&pose, 100, &mut rng);
        let sh = score_homography(&h, &exact, SIGMA).0;
        let sf = score_epipolar(&e, &exact, SIGMA).0;
        assert!((sh - 100.0 * 2.0 * CHI2_HOMOGRAPHY).abs() < 1e-6);
        assert!((sf - 100.0 * 2.0 * CHI2_HOMOGRAPHY).abs() < 1e-6);
    }

    #[test]
    fn a_plane_seen_head_on_with_a_narrow_view_is_ambiguous() {
        // A fronto-parallel plane over a narrow field of view: the second decomposition of H
        // keeps every point in front too, and the initialisation says so.
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let pose = Isometry3::new(Vector3::new(0.5, 0.0, 0.0), Vector3::new(0.0, 0.02, 0.0));
        let pairs: Vec<Correspondence> = (0..200)
            .map(|_| {
                let x = Vector2::new(rng.random_range(-0.1..0.1), rng.random_range(-0.1..0.1));
                let p = ray(&x) * 3.0;
                (x, project(&(pose * Point3::from(p)).coords))
            })
            .collect();
        let h = homography_dlt(&pairs).expect("fit");
        let cands = decompose_homography(&h, &pairs);
        let in_front = cands
            .iter()
            .filter(|c| {
                pairs
                    .iter()
                    .all(|(a, _)| c.normal_in_cam1.dot(&ray(a)) > 0.0)
            })
            .count();
        assert_eq!(in_front, 2);
        let params = InitParams {
            min_parallax_deg: 0.5,
            ..InitParams::default()
        };
        let err = initialize(&pairs, &params, &mut rng).expect_err("ambiguous");
        assert!(
            matches!(
                err,
                InitError::Ambiguous {
                    model: TwoViewModel::Homography,
                    ..
                }
            ),
            "{err:?}"
        );
    }

    #[test]
    fn weak_initialisations_say_why() {
        let params = InitParams {
            sigma: SIGMA,
            ..InitParams::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(10);
        assert!(matches!(
            initialize(
                &[(Vector2::zeros(), Vector2::zeros()); 5],
                &params,
                &mut rng
            ),
            Err(InitError::TooFewCorrespondences { .. })
        ));
        // A 2 cm baseline to a scene 5-10 m away: parallax well under a degree.
        let pose = Isometry3::new(Vector3::new(0.02, 0.0, 0.0), Vector3::new(0.0, 0.05, 0.0));
        let mut pairs = Vec::new();
        while pairs.len() < 200 {
            let z: f64 = rng.random_range(5.0..10.0);
            let p = Vector3::new(
                rng.random_range(-0.6..0.6) * z,
                rng.random_range(-0.6..0.6) * z,
                z,
            );
            pairs.push((project(&p), project(&(pose * Point3::from(p)).coords)));
        }
        add_noise(&mut pairs, SIGMA * 0.2, 0.0, &mut rng);
        let err = initialize(&pairs, &params, &mut rng).expect_err("weak");
        assert!(
            matches!(
                err,
                InitError::LowParallax { .. }
                    | InitError::Ambiguous { .. }
                    | InitError::TooFewTriangulated { .. }
            ),
            "{err:?}"
        );
        // Random pairs: no model has enough support.
        let junk: Vec<Correspondence> = (0..100)
            .map(|_| {
                (
                    Vector2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6)),
                    Vector2::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6)),
                )
            })
            .collect();
        assert!(initialize(&junk, &params, &mut rng).is_err());
    }
}
