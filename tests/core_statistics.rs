//! Statistical tests of the closed loop over many seeded simulated flights.
//! Thresholds are a little beyond what was measured (the constants at the
//! bottom, also in README.md's table), so a regression fails.

use rssi_locator::core::config::{EstimatorKind, PlanningMode, SessionConfig};
use rssi_locator::core::geometry::Point3;
use rssi_locator::core::rng::SeededRng;
use rssi_locator::core::session::Session;
use rssi_locator::core::simulator::{World, WorldConfig, fly_closed_loop};
use rssi_locator::experiments::summary::ErrorSummary;

struct Stats {
    median_m: f64,
    p90_m: f64,
    success: f64,
    mean_legs: f64,
}

fn closed_loop(estimator: EstimatorKind, sigma_db: f64, flights: u64, seed: u64) -> Stats {
    let mut errors = Vec::new();
    let mut legs = 0usize;
    for t in 0..flights {
        let mut trial = SeededRng::for_stream(seed, t);
        let source = Point3::new(
            trial.uniform_in(-625.0, 625.0),
            trial.uniform_in(-625.0, 625.0),
            0.0,
        );
        let start = Point3::new(
            trial.uniform_in(-625.0, 625.0),
            trial.uniform_in(-625.0, 625.0),
            0.0,
        );
        let mut config = SessionConfig {
            estimator,
            ..SessionConfig::default()
        };
        config.planner.mode = PlanningMode::for_simulated_flight(estimator);
        config.channel.shadowing_sigma_db = sigma_db;
        let mut session = Session::new(config, start, trial.next_seed()).unwrap();
        let mut world_config = WorldConfig {
            source,
            ..WorldConfig::default()
        };
        world_config.channel.shadowing_sigma_db = sigma_db;
        let mut world = World::new(world_config, trial.next_seed());
        let record = fly_closed_loop(&mut session, &mut world).unwrap();
        errors.push(record.final_error_m.unwrap());
        legs += record.legs.len();
    }
    let summary = ErrorSummary::from_errors(&errors);
    let stats = Stats {
        median_m: summary.median_m,
        p90_m: summary.p90_m,
        success: summary.success_rate,
        mean_legs: legs as f64 / flights as f64,
    };
    println!(
        "{estimator:?} σ={sigma_db} dB, {flights} flights: median {:.1} m, p90 {:.1} m, success {:.1} %, mean legs {:.1}",
        stats.median_m,
        stats.p90_m,
        100.0 * stats.success,
        stats.mean_legs
    );
    stats
}

/// Flights per statistical test (the issue asks for at least 100).
const FLIGHTS: u64 = 100;
const SEED: u64 = 2026;

#[test]
fn batch_ml_at_2_db_finds_the_source_in_95_percent_of_flights() {
    let s = closed_loop(EstimatorKind::BatchMl, 2.0, FLIGHTS, SEED);
    assert!(s.success >= 0.95, "success {}", s.success);
    assert!(
        s.median_m < MEASURED_BATCH_2DB.0 * 1.2,
        "median {}",
        s.median_m
    );
    assert!(s.p90_m < MEASURED_BATCH_2DB.1 * 1.3, "p90 {}", s.p90_m);
}

#[test]
fn batch_ml_at_4_and_6_db_stays_at_its_measured_level() {
    for (sigma, measured) in [(4.0, MEASURED_BATCH_4DB), (6.0, MEASURED_BATCH_6DB)] {
        let s = closed_loop(EstimatorKind::BatchMl, sigma, FLIGHTS, SEED);
        assert!(
            s.median_m < measured.0 * 1.2,
            "σ {sigma}: median {}",
            s.median_m
        );
        assert!(s.p90_m < measured.1 * 1.3, "σ {sigma}: p90 {}", s.p90_m);
        assert!(
            s.success >= measured.2 - 0.08,
            "σ {sigma}: success {}",
            s.success
        );
    }
}

#[test]
fn progressive_stays_at_its_measured_level() {
    for (sigma, measured) in [
        (2.0, MEASURED_PROGRESSIVE_2DB),
        (4.0, MEASURED_PROGRESSIVE_4DB),
        (6.0, MEASURED_PROGRESSIVE_6DB),
    ] {
        let s = closed_loop(EstimatorKind::Progressive, sigma, FLIGHTS, SEED);
        assert!(
            s.median_m < measured.0 * 1.15,
            "σ {sigma}: median {}",
            s.median_m
        );
        assert!(s.p90_m < measured.1 * 1.15, "σ {sigma}: p90 {}", s.p90_m);
    }
}

// Measured (median m, p90 m, success) with FLIGHTS and SEED above; see README.md.
const MEASURED_BATCH_2DB: (f64, f64, f64) = (4.8, 9.2, 1.0);
const MEASURED_BATCH_4DB: (f64, f64, f64) = (10.6, 22.1, 0.86);
const MEASURED_BATCH_6DB: (f64, f64, f64) = (22.2, 522.6, 0.47);
// The paper's per-leg method succeeds in 1 %, 0 % and 0 % of flights: its
// success rate cannot regress measurably, so its bounds are on median and p90.
const MEASURED_PROGRESSIVE_2DB: (f64, f64) = (449.2, 870.5);
const MEASURED_PROGRESSIVE_4DB: (f64, f64) = (527.4, 942.4);
const MEASURED_PROGRESSIVE_6DB: (f64, f64) = (530.6, 1014.8);
