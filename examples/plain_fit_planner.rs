//! The information planner's score under correlated shadowing, on the
//! simulator's own world: the same seeded closed-loop flights (as
//! tests/core_statistics.rs flies them) with `batch.plain_fit_information`
//! off, then on. Prints each setting's median, 90th percentile, success
//! (< 20 m) and 95 % ellipse coverage, how many flights end closer and
//! farther with it on, and each run's wall time on every core (rayon).
//!
//! `cargo run --example plain_fit_planner -- <flights> <seed> <σ dB> <decorrelation m, 0: i.i.d.>`

#![allow(
    clippy::unwrap_used,
    reason = "a comparison run by hand panics on purpose"
)]

#[path = "../tests/common/trial_flight.rs"]
mod trial_flight;

use rayon::prelude::*;
use rssi_core::config::{EstimatorKind, PlanningMode};
use rssi_locator::experiments::summary::ErrorSummary;
use rssi_locator::simulation::ShadowingModel;

/// How one flight ended: its final error, m, and whether its ellipse held the source.
fn fly(seed: u64, t: u64, sigma_db: f64, shadowing: ShadowingModel, plain: bool) -> (f64, bool) {
    let (trial, record) = trial_flight::fly_trial(seed, t, sigma_db, shadowing, |c| {
        c.estimator = EstimatorKind::BatchMl;
        c.planner.mode = PlanningMode::for_simulated_flight(EstimatorKind::BatchMl);
        c.batch.plain_fit_information = plain;
    });
    let last = record.outcomes.last().unwrap();
    let covered = last
        .error_ellipse
        .is_some_and(|e| e.contains(&last.estimate, &trial.source));
    (record.final_error_m.unwrap(), covered)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let flights: u64 = args[1].parse().unwrap();
    let seed: u64 = args[2].parse().unwrap();
    let sigma_db: f64 = args[3].parse().unwrap();
    let decorrelation_m: f64 = args[4].parse().unwrap();
    let shadowing = if decorrelation_m > 0.0 {
        ShadowingModel::Correlated { decorrelation_m }
    } else {
        ShadowingModel::Iid
    };
    println!("seed {seed}, {flights} flights, σ {sigma_db} dB, {shadowing:?}");
    let mut runs: Vec<Vec<f64>> = Vec::new();
    for plain in [false, true] {
        let started = std::time::Instant::now();
        let ends: Vec<(f64, bool)> = (0..flights)
            .into_par_iter()
            .map(|t| fly(seed, t, sigma_db, shadowing, plain))
            .collect();
        let wall_s = started.elapsed().as_secs_f64();
        let errors: Vec<f64> = ends.iter().map(|e| e.0).collect();
        let summary = ErrorSummary::from_errors(&errors);
        let coverage = ends.iter().filter(|e| e.1).count() as f64 / errors.len() as f64;
        println!(
            "plain_fit_information={plain}: median {:.1} m, p90 {:.1} m, success {:.0} %, coverage {:.0} %, {wall_s:.1} s wall",
            summary.median_m,
            summary.p90_m,
            100.0 * summary.success_rate,
            100.0 * coverage,
        );
        runs.push(errors);
    }
    let closer = runs[0].iter().zip(&runs[1]).filter(|(a, b)| b < a).count();
    let farther = runs[0].iter().zip(&runs[1]).filter(|(a, b)| b > a).count();
    println!("on against off: {closer} flights closer, {farther} farther");
}
