//! The generic hypothesise-and-verify loop (RANSAC, Fischler and Bolles 1981) shared by the
//! two-view ([`super::two_view`]) and PnP ([`super::pnp`]) estimators, in the style of
//! [`super::ransac`]: draw `sample_size` distinct items with the passed-in generator, solve for
//! up to several models, count the items whose squared error is below `threshold2`, keep the
//! best model (more inliers, ties to the lower truncated cost `sum min(e², threshold²)`), refit
//! each new best on its inliers while that gains inliers (LO-RANSAC, Chum et al. 2003), and stop
//! after `N = log(1 - p) / log(1 - w^s)` draws for the inlier ratio `w` of the best model so far.
//! A seed fixes the result.

use rand::{Rng, RngExt};

use super::ransac::RansacError;

/// The loop's settings (the estimators' parameter structs carry them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct LoopSettings {
    pub confidence: f64,
    pub max_iterations: usize,
    /// Squared error below which an item is an inlier.
    pub threshold2: f64,
    /// Fewer inliers than this is no consensus (at least the sample size).
    pub min_inliers: usize,
}

/// The winner of [`consensus`].
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Consensus<M> {
    pub model: M,
    pub inliers: Vec<bool>,
    pub inlier_count: usize,
    pub iterations: usize,
}

/// `k` distinct indices below `n` (rejection sampling; `k <= n`).
pub(crate) fn sample_indices(n: usize, k: usize, rng: &mut impl Rng) -> Vec<usize> {
    let mut out: Vec<usize> = Vec::with_capacity(k);
    while out.len() < k {
        let i = rng.random_range(0..n);
        if !out.contains(&i) {
            out.push(i);
        }
    }
    out
}

/// The inlier flags, their count and the truncated cost of `model`.
pub(crate) fn classify<T, M>(
    model: &M,
    items: &[T],
    threshold2: f64,
    error2: &impl Fn(&M, &T) -> f64,
) -> (Vec<bool>, usize, f64) {
    let mut cost = 0.0;
    let flags: Vec<bool> = items
        .iter()
        .map(|it| {
            let e = error2(model, it);
            // NaN compares false: an undefined error is an outlier.
            let inlier = e < threshold2;
            cost += if inlier { e } else { threshold2 };
            inlier
        })
        .collect();
    let n = flags.iter().filter(|&&f| f).count();
    (flags, n, cost)
}

/// Refit rounds of the local optimisation at most.
const LOCAL_ROUNDS: usize = 4;

/// Refit `model` on its inliers and re-classify while that gains inliers (or lowers the cost at
/// an equal count).
fn optimise<T: Copy, M>(
    model: M,
    items: &[T],
    settings: &LoopSettings,
    error2: &impl Fn(&M, &T) -> f64,
    refit: &impl Fn(&M, &[T]) -> Option<M>,
) -> (M, Vec<bool>, usize, f64) {
    let (mut flags, mut count, mut cost) = classify(&model, items, settings.threshold2, error2);
    let mut model = model;
    for _ in 0..LOCAL_ROUNDS {
        let inliers: Vec<T> = items
            .iter()
            .zip(&flags)
            .filter(|(_, f)| **f)
            .map(|(p, _)| *p)
            .collect();
        let Some(next) = refit(&model, &inliers) else {
            break;
        };
        let (f, c, s) = classify(&next, items, settings.threshold2, error2);
        if c > count || (c == count && s < cost) {
            (model, flags, count, cost) = (next, f, c, s);
        } else {
            break;
        }
    }
    (model, flags, count, cost)
}

/// The hypothesise-and-verify loop.
///
/// `hypotheses` gets the drawn sample and returns its models (none, one, or several, as a
/// minimal solver does); `error2` is an item's squared error under a model; `refit` fits a model
/// to a set of inliers (starting from the current one), `None` when it cannot.
///
/// # Errors
/// [`RansacError::TooFew`] with fewer items than `max(min_inliers, sample_size)`;
/// [`RansacError::NoConsensus`] when the best model has fewer than that many inliers.
pub(crate) fn consensus<T: Copy, M, R: Rng>(
    items: &[T],
    sample_size: usize,
    settings: &LoopSettings,
    rng: &mut R,
    hypotheses: impl Fn(&[T]) -> Vec<M>,
    error2: impl Fn(&M, &T) -> f64,
    refit: impl Fn(&M, &[T]) -> Option<M>,
) -> Result<Consensus<M>, RansacError> {
    let n = items.len();
    let needed = settings.min_inliers.max(sample_size);
    if n < needed {
        return Err(RansacError::TooFew { pairs: n, needed });
    }
    let mut best: Option<(M, usize, f64)> = None;
    let mut limit = settings.max_iterations;
    let mut it = 0;
    let mut sample: Vec<T> = Vec::with_capacity(sample_size);
    while it < limit {
        it += 1;
        sample.clear();
        sample.extend(
            sample_indices(n, sample_size, rng)
                .into_iter()
                .map(|i| items[i]),
        );
        for model in hypotheses(&sample) {
            let (_, count, cost) = classify(&model, items, settings.threshold2, &error2);
            let better = |c: usize, s: f64| {
                best.as_ref()
                    .is_none_or(|(_, bc, bs)| c > *bc || (c == *bc && s < *bs))
            };
            if !better(count, cost) {
                continue;
            }
            let (model, _, count, cost) = if count >= sample_size {
                optimise(model, items, settings, &error2, &refit)
            } else {
                (model, Vec::new(), count, cost)
            };
            if !better(count, cost) {
                continue;
            }
            best = Some((model, count, cost));
            let w = count as f64 / n as f64;
            let denom = (1.0 - w.powi(sample_size as i32)).ln();
            if denom < 0.0 {
                let needed_its = ((1.0 - settings.confidence).ln() / denom).ceil();
                limit = limit.min(needed_its.max(1.0) as usize);
            }
        }
    }
    let Some((model, count, _)) = best else {
        return Err(RansacError::NoConsensus {
            inliers: 0,
            pairs: n,
            needed,
        });
    };
    if count < needed {
        return Err(RansacError::NoConsensus {
            inliers: count,
            pairs: n,
            needed,
        });
    }
    let (model, inliers, inlier_count, _) = optimise(model, items, settings, &error2, &refit);
    Ok(Consensus {
        model,
        inliers,
        inlier_count,
        iterations: it,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand::rngs::ChaCha8Rng;

    #[test]
    fn samples_are_distinct_and_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let s = sample_indices(6, 5, &mut rng);
            assert!(s.iter().all(|&i| i < 6));
            let mut d = s.clone();
            d.sort_unstable();
            d.dedup();
            assert_eq!(d.len(), 5);
        }
    }

    /// A 1D line fit `y = a x`: a tenth are outliers; the loop finds `a` and the outliers.
    #[test]
    fn fits_a_line_through_outliers() {
        let items: Vec<(f64, f64)> = (0..50)
            .map(|i| {
                let x = i as f64 * 0.1 + 0.1;
                (x, if i % 10 == 0 { 7.0 } else { 2.0 * x })
            })
            .collect();
        let settings = LoopSettings {
            confidence: 0.999,
            max_iterations: 100,
            threshold2: 1e-6,
            min_inliers: 10,
        };
        let fit = consensus(
            &items,
            1,
            &settings,
            &mut ChaCha8Rng::seed_from_u64(1),
            |s: &[(f64, f64)]| vec![s[0].1 / s[0].0],
            |a: &f64, p: &(f64, f64)| (p.1 - a * p.0).powi(2),
            |_, inl: &[(f64, f64)]| {
                let (sxy, sxx) = inl
                    .iter()
                    .fold((0.0, 0.0), |(a, b), p| (a + p.0 * p.1, b + p.0 * p.0));
                (sxx > 0.0).then(|| sxy / sxx)
            },
        )
        .expect("consensus");
        assert!((fit.model - 2.0).abs() < 1e-12);
        assert_eq!(fit.inlier_count, 45);
        assert!(
            fit.inliers
                .iter()
                .enumerate()
                .all(|(i, &f)| f == (i % 10 != 0))
        );
    }
}
