//! Statistical tests of the closed loop over many seeded simulated flights.
//! Thresholds are a little beyond what was measured (the constants at the
//! bottom, also in README.md's table), so a regression fails.

use rssi_core::config::{EstimatorKind, PlanningMode, SessionConfig};
use rssi_locator::experiments::summary::ErrorSummary;
use rssi_locator::simulation::{ShadowingModel, Trial, WorldConfig, fly_closed_loop};

struct Stats {
    median_m: f64,
    p90_m: f64,
    success: f64,
    mean_legs: f64,
    /// Fraction of flights whose final 95 % ellipse holds the source.
    coverage: f64,
}

fn closed_loop(estimator: EstimatorKind, sigma_db: f64, flights: u64, seed: u64) -> Stats {
    closed_loop_in(estimator, sigma_db, ShadowingModel::Iid, flights, seed)
}

fn closed_loop_in(
    estimator: EstimatorKind,
    sigma_db: f64,
    shadowing: ShadowingModel,
    flights: u64,
    seed: u64,
) -> Stats {
    let mut errors = Vec::new();
    let mut legs = 0usize;
    let mut covered = 0usize;
    for t in 0..flights {
        let trial = Trial::draw(seed, t, &SessionConfig::default().roi);
        let (source, start) = (trial.source, trial.random_start);
        let mut config = SessionConfig {
            estimator,
            ..SessionConfig::default()
        };
        config.planner.mode = PlanningMode::for_simulated_flight(estimator);
        config.channel.shadowing_sigma_db = sigma_db;
        let mut session = trial.session(config, start).unwrap();
        let mut world_config = WorldConfig {
            source,
            shadowing,
            ..WorldConfig::default()
        };
        world_config.channel.shadowing_sigma_db = sigma_db;
        let mut world = trial.world(world_config);
        let record = fly_closed_loop(&mut session, &mut world).unwrap();
        errors.push(record.final_error_m.unwrap());
        legs += record.legs.len();
        let last = record.outcomes.last().unwrap();
        if last
            .error_ellipse
            .is_some_and(|e| e.contains(&last.estimate, &source))
        {
            covered += 1;
        }
    }
    let summary = ErrorSummary::from_errors(&errors);
    let stats = Stats {
        median_m: summary.median_m,
        p90_m: summary.p90_m,
        success: summary.success_rate,
        mean_legs: legs as f64 / flights as f64,
        coverage: covered as f64 / flights as f64,
    };
    println!(
        "{estimator:?} σ={sigma_db} dB {shadowing:?}, {flights} flights: median {:.1} m, p90 {:.1} m, success {:.1} %, mean legs {:.1}, coverage {:.1} %",
        stats.median_m,
        stats.p90_m,
        100.0 * stats.success,
        stats.mean_legs,
        100.0 * stats.coverage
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

/// Issue 5's goals from a random start within 30 legs: success ≥ 95 % at
/// σ = 4 dB and ≥ 80 % at 6 dB (measured 100 % and 90 % over these flights).
#[test]
fn batch_ml_at_4_and_6_db_meets_the_success_goals_and_its_measured_level() {
    for (sigma, measured, goal) in [
        (4.0, MEASURED_BATCH_4DB, 0.95),
        (6.0, MEASURED_BATCH_6DB, 0.80),
    ] {
        let s = closed_loop(EstimatorKind::BatchMl, sigma, FLIGHTS, SEED);
        assert!(s.success >= goal, "σ {sigma}: success {} < goal", s.success);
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

/// Closed loop under correlated shadowing (50 m, σ = 4 dB), the default
/// session told nothing about it: the final 95 % ellipse stays honest, and
/// the error stays at its measured level (here median 24.2 m, p90 56.0 m,
/// coverage 91 %; the planning experiment's 200 flights: median 22.1 m,
/// against a median of about 15.8 m for an ideal 6 km flight around the source).
#[test]
fn batch_ml_under_correlated_shadowing_keeps_an_honest_ellipse() {
    let correlated = ShadowingModel::Correlated {
        decorrelation_m: 50.0,
    };
    let s = closed_loop_in(EstimatorKind::BatchMl, 4.0, correlated, FLIGHTS, SEED);
    // Binomial standard error at 92 % over 100 flights: 2.7 %.
    assert!(
        (0.85..=0.99).contains(&s.coverage),
        "coverage {}",
        s.coverage
    );
    let measured = MEASURED_BATCH_CORRELATED_4DB;
    assert!(s.median_m < measured.0 * 1.2, "median {}", s.median_m);
    assert!(s.p90_m < measured.1 * 1.3, "p90 {}", s.p90_m);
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
const MEASURED_BATCH_2DB: (f64, f64, f64) = (3.3, 5.8, 1.0);
const MEASURED_BATCH_4DB: (f64, f64, f64) = (6.4, 13.0, 1.0);
const MEASURED_BATCH_6DB: (f64, f64, f64) = (10.1, 19.7, 0.90);
const MEASURED_BATCH_CORRELATED_4DB: (f64, f64) = (24.2, 56.0);
// The paper's per-leg method succeeds in 1 %, 0 % and 0 % of flights: its
// success rate cannot regress measurably, so its bounds are on median and p90.
const MEASURED_PROGRESSIVE_2DB: (f64, f64) = (449.2, 870.5);
const MEASURED_PROGRESSIVE_4DB: (f64, f64) = (527.4, 942.4);
const MEASURED_PROGRESSIVE_6DB: (f64, f64) = (530.6, 1014.8);
