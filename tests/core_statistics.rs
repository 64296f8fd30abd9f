//! Statistical tests of the closed loop over many seeded simulated flights.
//! Every figure has a lower and an upper bound a little beyond what was
//! measured (the one set of constants at the bottom of
//! tests/common/statistics.rs, shared with tests/api/flights.rs, and in
//! README.md's table), so a regression fails; and each test checks that the
//! trivial guess, the ROI centre over the same flights, fails those bounds.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/trial_flight.rs"]
mod trial_flight;

#[path = "common/statistics.rs"]
mod statistics;

use rssi_core::config::EstimatorKind;
use rssi_locator::simulation::ShadowingModel;

use statistics::{FLIGHTS, FlightEnd, Stats, bounds, flight};

/// The figures of `FLIGHTS` flights and of the ROI centre over the same
/// flights, asserted against their row's bounds.
fn closed_loop(estimator: EstimatorKind, sigma_db: f64, shadowing: ShadowingModel) -> Stats {
    let (ends, centre): (Vec<FlightEnd>, Vec<FlightEnd>) = (0..FLIGHTS)
        .map(|t| {
            let (trial, record) = flight(estimator, sigma_db, shadowing, t);
            (
                FlightEnd::of(&trial, &record),
                FlightEnd::roi_centre(&trial.source),
            )
        })
        .unzip();
    let stats = Stats::of(&ends);
    bounds(estimator, sigma_db, shadowing).assert_holds(
        &format!("{estimator:?} σ={sigma_db} dB {shadowing:?}, {FLIGHTS} flights"),
        &stats,
        &Stats::of(&centre),
    );
    stats
}

#[test]
fn batch_ml_at_2_db_finds_the_source_in_95_percent_of_flights() {
    let s = closed_loop(EstimatorKind::BatchMl, 2.0, ShadowingModel::Iid);
    assert!(s.success >= 0.95, "success {}", s.success);
}

/// Issue 5's goals from a random start within 30 legs: success ≥ 95 % at
/// σ = 4 dB and ≥ 80 % at 6 dB.
#[test]
fn batch_ml_at_4_and_6_db_meets_the_success_goals_and_its_measured_level() {
    for (sigma, goal) in [(4.0, 0.95), (6.0, 0.80)] {
        let s = closed_loop(EstimatorKind::BatchMl, sigma, ShadowingModel::Iid);
        assert!(s.success >= goal, "σ {sigma}: success {} < goal", s.success);
    }
}

/// Closed loop under correlated shadowing (50 m, σ = 4 dB), the default
/// session told nothing about it: the final 95 % ellipse stays honest
/// (binomial standard error at 92 % over 100 flights: 2.7 %), and the error
/// stays at its measured level (the planning experiment's 200 flights:
/// median 22.1 m, against a median of about 15.8 m for an ideal 6 km flight
/// around the source).
#[test]
fn batch_ml_under_correlated_shadowing_keeps_an_honest_ellipse() {
    let correlated = ShadowingModel::Correlated {
        decorrelation_m: 50.0,
    };
    let s = closed_loop(EstimatorKind::BatchMl, 4.0, correlated);
    assert!(s.coverage >= 0.85, "coverage {}", s.coverage);
}

/// The paper's per-leg method: its median and p90 are bounded on both sides
/// (it succeeds in almost no flight, so its success rate cannot regress
/// measurably).
#[test]
fn progressive_stays_at_its_measured_level() {
    for sigma in [2.0, 4.0, 6.0] {
        closed_loop(EstimatorKind::Progressive, sigma, ShadowingModel::Iid);
    }
}
