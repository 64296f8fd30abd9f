//! How far outside its reported 95 % ellipse the source lies when the
//! default session's ellipse misses it, per realistic scenario: the factor
//! by which the ellipse's axes would have to grow to hold the source
//! (`√((u/a)² + (v/b)²)` in the ellipse's own axes), binned. If the misses
//! were near the edge, a wider ellipse would mend the coverage; if they lie
//! far outside, the estimate is biased beyond what a covariance can allow
//! for (docs/RESULTS.md, "Why the batch ellipse under-covers"). Two more
//! columns say how large the ellipse is: the median semi-major axis, and
//! the factor of the axes at which it would hold the source in 95 % of the
//! trials (below 1: wider than it needs to be; a calibrated ellipse has 1).
//!
//! `cargo run --example coverage_margin -- <trials> <seed> [batch_ml|progressive] [pooled_fit|legs]`
//! (the estimator of the session, `batch_ml` by default, and for
//! `progressive` what its covariance is derived from, `fusion.covariance`,
//! the default `pooled_fit` unless given).

#![allow(
    clippy::unwrap_used,
    reason = "a diagnosis run by hand panics on purpose"
)]

use rayon::prelude::*;
use rssi_core::config::{EstimatorKind, FusedCovariance, SessionConfig};
use rssi_locator::experiments::realistic::realistic_scenarios;
use rssi_locator::simulation::{REALISTIC_ROI, RealisticConditions, RealisticTrial, fly_realistic};

/// Upper edges of the bins of the axis factor a miss needs.
const FACTOR_BINS: [f64; 5] = [1.1, 1.25, 1.5, 2.0, 4.0];

/// The final estimate's horizontal error, m, the factor its 95 % ellipse's
/// axes would need to hold the source (≤ 1: held) and its semi-major axis, m.
fn final_margin(
    seed: u64,
    t: u64,
    conditions: &RealisticConditions,
    estimator: EstimatorKind,
    covariance: FusedCovariance,
) -> (f64, f64, f64) {
    let roi = REALISTIC_ROI;
    let trial = RealisticTrial::draw(seed, t, &roi, conditions);
    let mut defaults = SessionConfig {
        estimator,
        ..SessionConfig::default()
    };
    defaults.fusion.covariance = covariance;
    let config = trial.session_config(defaults, &roi, conditions);
    let mut session = trial.session(config).unwrap();
    let mut world = trial.world();
    let record = fly_realistic(&mut session, &mut world, &trial).unwrap();
    let last = record.outcomes.last().unwrap();
    let ellipse = last.error_ellipse.unwrap();
    let (s, c) = ellipse.orientation_deg.to_radians().sin_cos();
    let (dx, dy) = (
        trial.source.x_m - last.estimate.x_m,
        trial.source.y_m - last.estimate.y_m,
    );
    let (u, v) = (dx * c + dy * s, -dx * s + dy * c);
    let factor = ((u / ellipse.semi_major_m).powi(2) + (v / ellipse.semi_minor_m).powi(2)).sqrt();
    (
        last.estimate.horizontal_distance_m(&trial.source),
        factor,
        ellipse.semi_major_m,
    )
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let trials: u64 = args.next().map_or(100, |a| a.parse().unwrap());
    let seed: u64 = args.next().map_or(6991, |a| a.parse().unwrap());
    let estimator = match args.next().as_deref() {
        None | Some("batch_ml") => EstimatorKind::BatchMl,
        Some("progressive") => EstimatorKind::Progressive,
        Some(other) => panic!("estimator {other}: batch_ml or progressive"),
    };
    let covariance = match args.next().as_deref() {
        None | Some("pooled_fit") => FusedCovariance::PooledFit,
        Some("legs") => FusedCovariance::Legs,
        Some(other) => panic!("covariance {other}: pooled_fit or legs"),
    };
    println!(
        "| scenario | coverage | misses | factor ≤ 1.1 | 1.1–1.25 | 1.25–1.5 | 1.5–2 | 2–4 | > 4 | median error m, held | median error m, missed | median semi-major m | factor for 95 % |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for (name, conditions) in realistic_scenarios() {
        let margins: Vec<(f64, f64, f64)> = (0..trials)
            .into_par_iter()
            .map(|t| final_margin(seed, t, &conditions, estimator, covariance))
            .collect();
        let missed: Vec<&(f64, f64, f64)> = margins.iter().filter(|(_, f, _)| *f > 1.0).collect();
        let mut bins = [0usize; FACTOR_BINS.len() + 1];
        for (_, f, _) in &missed {
            bins[FACTOR_BINS.iter().take_while(|edge| *f > **edge).count()] += 1;
        }
        let held_errors = margins
            .iter()
            .filter(|(_, f, _)| *f <= 1.0)
            .map(|(e, _, _)| *e);
        let mut factors: Vec<f64> = margins.iter().map(|(_, f, _)| *f).collect();
        factors.sort_by(f64::total_cmp);
        // The smallest factor that holds at least 95 % of the trials.
        let factor_95 = factors[(factors.len() * 95).div_ceil(100).max(1) - 1];
        println!(
            "| {name} | {:.0} % | {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.1} | {:.0} | {:.2} |",
            100.0 * (margins.len() - missed.len()) as f64 / margins.len() as f64,
            missed.len(),
            bins[0],
            bins[1],
            bins[2],
            bins[3],
            bins[4],
            bins[5],
            median(held_errors.collect()),
            median(missed.iter().map(|(e, _, _)| *e).collect()),
            median(margins.iter().map(|(_, _, a)| *a).collect()),
            factor_95,
        );
    }
}
