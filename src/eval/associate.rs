//! Timestamp association of two trajectories as evo 1.x does it
//! (`evo.core.sync.associate_trajectories` with `matching_time_indices`).
//!
//! The trajectory with fewer poses is the *short* one (the first, ground truth, when both have
//! the same number). For every pose of the short trajectory, in order, the pose of the long one
//! with the nearest timestamp is taken (`argmin |t_long - t_short|`, the first index on a tie);
//! the pair is kept when that difference is at most `max_diff_s`. The result is therefore not
//! strictly one-to-one: two short poses may take the same long pose, exactly as in evo (with
//! `max_diff` below half the long trajectory's period this cannot happen).
//!
//! The nearest neighbour is found by binary search when the long trajectory's timestamps are
//! sorted, by a full scan otherwise; both give evo's `argmin`. Differences are computed in
//! `f64` seconds like evo's, so that pairs at the `max_diff` boundary agree.
//!
//! Trajectories without timestamps (KITTI) are associated by index: both must have the same
//! number of poses, as in evo's `kitti` mode.

use super::formats::Trajectory;

/// One associated pair: indices into the ground-truth and the estimated trajectory.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Pair {
    pub gt: usize,
    pub est: usize,
}

/// Errors of the association.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssociateError {
    #[error(
        "no pose pair within {max_diff_s} s (ground truth {gt_first_s:.6}..{gt_last_s:.6} s, estimate {est_first_s:.6}..{est_last_s:.6} s)"
    )]
    NoMatches {
        max_diff_s: f64,
        gt_first_s: f64,
        gt_last_s: f64,
        est_first_s: f64,
        est_last_s: f64,
    },
    #[error(
        "association by index (a trajectory without timestamps) needs equal lengths: ground truth {gt_poses} poses, estimate {est_poses}"
    )]
    LengthMismatch { gt_poses: usize, est_poses: usize },
    #[error("max_diff {max_diff_s} s must be finite and non-negative")]
    BadMaxDiff { max_diff_s: f64 },
}

/// Associate `gt` and `est` (see the module docs).
///
/// # Errors
/// [`AssociateError::NoMatches`] when no pair is within `max_diff_s`,
/// [`AssociateError::LengthMismatch`] for index association of unequal lengths,
/// [`AssociateError::BadMaxDiff`].
///
/// # Example
/// ```
/// use reefmap::eval::associate::{associate, Pair};
/// use reefmap::eval::formats::parse_trajectory;
/// let gt = parse_trajectory("0.0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 1\n0.2 0 0 0 0 0 0 1\n", None)?;
/// let est = parse_trajectory("0.105 0 0 0 0 0 0 1\n0.3 0 0 0 0 0 0 1\n", None)?;
/// let pairs = associate(&gt, &est, 0.01)?;
/// assert_eq!(pairs, vec![Pair { gt: 1, est: 0 }]);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn associate(
    gt: &Trajectory,
    est: &Trajectory,
    max_diff_s: f64,
) -> Result<Vec<Pair>, AssociateError> {
    if !(max_diff_s.is_finite() && max_diff_s >= 0.0) {
        return Err(AssociateError::BadMaxDiff { max_diff_s });
    }
    let stamps = |t: &Trajectory| -> Option<Vec<f64>> { t.poses.iter().map(|p| p.t_s).collect() };
    let (Some(gt_t), Some(est_t)) = (stamps(gt), stamps(est)) else {
        if gt.poses.len() != est.poses.len() {
            return Err(AssociateError::LengthMismatch {
                gt_poses: gt.poses.len(),
                est_poses: est.poses.len(),
            });
        }
        return Ok((0..gt.poses.len())
            .map(|i| Pair { gt: i, est: i })
            .collect());
    };
    // evo: snd_longer = len(traj_2) > len(traj_1); the short one is matched into the long one.
    let est_longer = est_t.len() > gt_t.len();
    let (short, long) = if est_longer {
        (&gt_t, &est_t)
    } else {
        (&est_t, &gt_t)
    };
    let sorted = long.windows(2).all(|w| w[0] <= w[1]);
    let mut pairs = Vec::new();
    for (i_short, &t) in short.iter().enumerate() {
        let Some((i_long, diff)) = nearest(long, t, sorted) else {
            continue;
        };
        if diff <= max_diff_s {
            pairs.push(if est_longer {
                Pair {
                    gt: i_short,
                    est: i_long,
                }
            } else {
                Pair {
                    gt: i_long,
                    est: i_short,
                }
            });
        }
    }
    if pairs.is_empty() {
        let span = |t: &[f64]| {
            (
                t.first().copied().unwrap_or(f64::NAN),
                t.last().copied().unwrap_or(f64::NAN),
            )
        };
        let ((gt_first_s, gt_last_s), (est_first_s, est_last_s)) = (span(&gt_t), span(&est_t));
        return Err(AssociateError::NoMatches {
            max_diff_s,
            gt_first_s,
            gt_last_s,
            est_first_s,
            est_last_s,
        });
    }
    Ok(pairs)
}

/// numpy's `argmin(|stamps - t|)` (first index of the minimum) and the minimum.
fn nearest(stamps: &[f64], t: f64, sorted: bool) -> Option<(usize, f64)> {
    let diff = |k: usize| (stamps[k] - t).abs();
    if !sorted {
        let mut best: Option<(usize, f64)> = None;
        for k in 0..stamps.len() {
            let d = diff(k);
            if best.is_none_or(|(_, b)| d < b) {
                best = Some((k, d));
            }
        }
        return best;
    }
    // The first index with stamp >= t; the minimum is next to it. Rounding of a difference is
    // monotone, so |stamp - t| does not increase towards the crossing.
    let j = stamps.partition_point(|&s| s < t);
    let mut best: Option<(usize, f64)> = None;
    if j > 0 {
        best = Some((j - 1, diff(j - 1)));
    }
    if j < stamps.len() {
        let d = diff(j);
        if best.is_none_or(|(_, b)| d < b) {
            best = Some((j, d));
        }
    }
    let (mut k, d) = best?;
    // Ties (repeated stamps, equal rounded differences) go to the first index.
    while k > 0 && diff(k - 1) == d {
        k -= 1;
    }
    Some((k, d))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::formats::parse_trajectory;

    fn traj(stamps: &[f64]) -> Trajectory {
        let text: String = stamps
            .iter()
            .map(|t| format!("{t} 0 0 0 0 0 0 1\n"))
            .collect();
        parse_trajectory(&text, None).unwrap()
    }

    #[test]
    fn binary_search_equals_full_scan() {
        let long = [0.0, 0.1, 0.1, 0.2, 0.35, 0.5, 0.5, 0.9];
        for k in 0..200 {
            let t = -0.1 + f64::from(k) * 0.006;
            assert_eq!(nearest(&long, t, true), nearest(&long, t, false), "t = {t}");
        }
    }

    #[test]
    fn shorter_is_matched_into_longer() {
        let gt = traj(&[0.0, 0.1, 0.2, 0.3, 0.4]);
        let est = traj(&[0.101, 0.199, 0.5]);
        let pairs = associate(&gt, &est, 0.01).unwrap();
        assert_eq!(pairs, vec![Pair { gt: 1, est: 0 }, Pair { gt: 2, est: 1 }]);
        // Roles swapped: the estimate is longer now, each gt pose finds its nearest estimate.
        let pairs = associate(&est, &gt, 0.01).unwrap();
        assert_eq!(pairs, vec![Pair { gt: 0, est: 1 }, Pair { gt: 1, est: 2 }]);
    }

    #[test]
    fn not_one_to_one_like_evo() {
        let gt = traj(&[0.0, 1.0]);
        let est = traj(&[0.0, 0.004, 0.008]);
        // est is longer: gt 0.0 -> est 0 only.
        assert_eq!(
            associate(&gt, &est, 0.01).unwrap(),
            vec![Pair { gt: 0, est: 0 }]
        );
        // est shorter than gt: both est poses near 0 take gt 0.
        let gt = traj(&[0.0, 1.0, 2.0, 3.0]);
        let est = traj(&[0.0, 0.004, 0.008]);
        assert_eq!(associate(&gt, &est, 0.01).unwrap().len(), 3);
    }

    #[test]
    fn no_match_and_index_errors() {
        let gt = traj(&[0.0, 0.1]);
        let est = traj(&[5.0]);
        assert!(matches!(
            associate(&gt, &est, 0.01),
            Err(AssociateError::NoMatches { .. })
        ));
        let kitti = parse_trajectory("1 0 0 0 0 1 0 0 0 0 1 0\n", None).unwrap();
        assert!(matches!(
            associate(&gt, &kitti, 0.01),
            Err(AssociateError::LengthMismatch { .. })
        ));
        assert!(matches!(
            associate(&gt, &gt, -1.0),
            Err(AssociateError::BadMaxDiff { .. })
        ));
    }
}
