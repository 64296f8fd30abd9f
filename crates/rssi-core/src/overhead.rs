//! Samples taken nearly straight above the source (issue 15, item 5).
//!
//! Real UAV logs read 10–20 dB low overhead: the transmitter's and the
//! receiver's antennas have a null toward the zenith, which the log-distance
//! model knows nothing of. A reading at a high elevation angle, seen from
//! the source, then pulls the fit away from where it was taken. The option
//! `batch.max_elevation_deg` refits without the readings above that angle
//! as seen from the first fit's estimate.

use super::batch::{
    BatchEstimate, BatchSolverConfig, GridCache, estimate_batch_from_starts,
    estimate_batch_with_cache,
};
use super::geometry::{Point3, Sample};
use super::rng::SeededRng;

/// Elevation angle of `sensor` seen from `source`, degrees (90: straight above).
pub fn elevation_deg(source: &Point3, sensor: &Point3) -> f64 {
    (sensor.z_m - source.z_m)
        .atan2(sensor.horizontal_distance_m(source))
        .to_degrees()
}

/// [`estimate_batch_with_cache`], then, with `batch.max_elevation_deg` set
/// and some readings above it as seen from that estimate, the same solve on
/// the other readings (warm-started from the first estimate, on a grid of
/// their own) whenever at least half of the samples and
/// `batch.min_samples_after_elevation_gate` remain. The answer's
/// `overhead_excluded` counts the readings left out, and its outlier
/// indices stay indices into `samples`.
pub fn estimate_batch_gated(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    extra_starts: &[Point3],
    rng: &mut SeededRng,
    cache: &mut GridCache,
) -> BatchEstimate {
    let mut fresh = GridCache::default();
    let mut first_solve = true;
    gate_overhead(samples, config, extra_starts, |subset, starts| {
        // The session's grid sums serve the first solve (of every sample)
        // only; the subset's grid is its own.
        let grid = if std::mem::take(&mut first_solve) {
            &mut *cache
        } else {
            &mut fresh
        };
        estimate_batch_with_cache(subset, config, starts, rng, grid)
    })
}

/// [`estimate_batch_from_starts`] gated as [`estimate_batch_gated`] is: the
/// pooled fit beside a `progressive` session's fused point.
pub fn estimate_batch_from_starts_gated(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    starts: &[Point3],
) -> BatchEstimate {
    gate_overhead(samples, config, starts, |subset, starts| {
        estimate_batch_from_starts(subset, config, starts)
    })
}

/// `solve` on `samples`, then on the readings below `batch.max_elevation_deg`
/// as seen from its estimate (with that estimate as one more start), as
/// [`estimate_batch_gated`] describes.
fn gate_overhead(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    extra_starts: &[Point3],
    mut solve: impl FnMut(&[Sample], &[Point3]) -> BatchEstimate,
) -> BatchEstimate {
    let first = solve(samples, extra_starts);
    let Some(limit_deg) = config.batch.max_elevation_deg else {
        return first;
    };
    let kept: Vec<usize> = (0..samples.len())
        .filter(|&k| elevation_deg(&first.estimate, &samples[k].position) <= limit_deg)
        .collect();
    let enough = kept.len() * 2 >= samples.len()
        && kept.len() >= config.batch.min_samples_after_elevation_gate;
    if kept.len() == samples.len() || !enough {
        return first;
    }
    let subset: Vec<Sample> = kept.iter().map(|&k| samples[k]).collect();
    let mut starts = extra_starts.to_vec();
    starts.push(first.estimate);
    let mut second = solve(&subset, &starts);
    second.outliers = second.outliers.iter().map(|&k| kept[k]).collect();
    second.overhead_excluded = samples.len() - kept.len();
    second.evaluations += first.evaluations;
    second.starts += first.starts;
    second
}
