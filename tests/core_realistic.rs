//! The plain grid fit (`rssi_core::baselines::grid_fit`) on realistic flight
//! geometries: noise-free samples give the source back exactly when it lies
//! on a grid node, and within the grid's quantisation when it does not.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

use rssi_core::baselines::{GRID_FIT_STEP_M, grid_fit};
use rssi_core::config::ChannelConfig;
use rssi_core::geometry::{Point3, Sample};
use rssi_locator::simulation::{REALISTIC_ROI, RealisticConditions, RealisticTrial, Route};

/// Noise-free samples of the model the grid fit assumes, at a realistic
/// trial's pre-planned hovers, from `source`.
fn noise_free_route(
    trial: &RealisticTrial,
    source: &Point3,
    channel: &ChannelConfig,
) -> Vec<Sample> {
    trial
        .route
        .as_ref()
        .unwrap()
        .iter()
        .flatten()
        .map(|p| Sample::new(*p, channel.mean_rssi_dbm(-35.0, source, p)))
        .collect()
}

#[test]
fn grid_fit_recovers_noise_free_sources_on_realistic_routes() {
    let channel = ChannelConfig::default();
    let roi = REALISTIC_ROI;
    for route in [Route::Encircle, Route::Survey] {
        let conditions = RealisticConditions {
            route,
            ..RealisticConditions::default()
        };
        for t in 0..6 {
            let trial = RealisticTrial::draw(2026, t, &roi, &conditions);
            // The trial's source moved to its nearest grid node: exact.
            let node =
                |v: f64, lo: f64| lo + ((v - lo) / GRID_FIT_STEP_M).round() * GRID_FIT_STEP_M;
            let on_node = Point3::new(
                node(trial.source.x_m, roi.x_min_m),
                node(trial.source.y_m, roi.y_min_m),
                0.0,
            );
            let fit = grid_fit(
                &noise_free_route(&trial, &on_node, &channel),
                &channel,
                &roi,
                GRID_FIT_STEP_M,
            )
            .unwrap();
            assert!(
                fit.estimate.horizontal_distance_m(&on_node) < 1e-9,
                "{route:?} trial {t}: {fit:?} vs {on_node:?}"
            );
            assert!(fit.residual_sigma_db < 1e-9);
            // Off the grid: within a node's reach (the nearest node is within
            // step/√2; an elongated cost may pick its neighbour, within step·√2).
            let fit = grid_fit(
                &noise_free_route(&trial, &trial.source, &channel),
                &channel,
                &roi,
                GRID_FIT_STEP_M,
            )
            .unwrap();
            let err = fit.estimate.horizontal_distance_m(&trial.source);
            assert!(
                err <= GRID_FIT_STEP_M * 2f64.sqrt() + 1e-9,
                "{route:?} trial {t}: {err} m"
            );
        }
    }
}

/// Trials of the realistic-world coverage test (issue 15 asks for ≥ 200).
const COVERAGE_TRIALS: usize = 200;

/// Seed of the coverage test: used for nothing else (the defaults were
/// chosen on 5151, docs/RESULTS.md reports 7331).
const COVERAGE_SEED: u64 = 4242;

/// Measured on seed 4242: `progressive` 0.925 (its covariance from the
/// pooled fit, `fusion.covariance: pooled_fit`; 0.990 from the legs'),
/// `batch_ml` 0.930 (0.890 without the likelihood-mass widening, 0.865
/// without the structure allowance as well) (2-core VM, 2026-12-18 and
/// 2026-12-25, `cargo test --test core_realistic realistic_world --
/// --nocapture`). Each lower bound is the measured share less about two
/// binomial standard errors (0.019 and 0.018); the upper bounds are the
/// goal's 98 %, which the legs' kilometre-wide ellipse exceeded.
const PROGRESSIVE_COVERAGE_MIN: f64 = 0.88;
const PROGRESSIVE_COVERAGE_MAX: f64 = 0.98;
const BATCH_COVERAGE_MIN: f64 = 0.89;
const BATCH_COVERAGE_MAX: f64 = 0.98;

/// Share of the trials of `row` on the default realistic world whose final
/// 95 % ellipse holds the source.
fn realistic_coverage(row_name: &str) -> f64 {
    use rayon::prelude::*;
    use rssi_locator::experiments::ExperimentOptions;
    use rssi_locator::experiments::realistic::{REALISTIC_ROWS, run_realistic_trial};
    let row = REALISTIC_ROWS.iter().find(|r| r.name == row_name).unwrap();
    let conditions = RealisticConditions::default();
    let options = ExperimentOptions {
        seed: COVERAGE_SEED,
        progress: false,
        ..ExperimentOptions::default()
    };
    let covered: Vec<bool> = (0..COVERAGE_TRIALS)
        .into_par_iter()
        .map(|t| {
            run_realistic_trial(row, &conditions, &options, t)
                .unwrap()
                .covered
                .expect("the estimator reports an ellipse")
        })
        .collect();
    covered.iter().filter(|c| **c).count() as f64 / covered.len() as f64
}

/// The 95 % ellipse on the realistic world (model wrong on purpose: 200
/// trials, seed 4242). Issue 15's goal is 90–98 % for every estimator:
/// both meet it on this world (`progressive` 92.5 %, `batch_ml` 93.0 %;
/// per scenario the batch ellipse still under-covers over the antenna
/// null, docs/RESULTS.md). The lower bounds are the measured shares less
/// about two binomial standard errors, so a narrowing of either ellipse
/// fails here, and the upper bounds the goal's 98 %.
#[test]
fn realistic_world_ellipse_coverage_over_200_trials() {
    let progressive = realistic_coverage("estimator=progressive");
    let batch = realistic_coverage("defaults");
    eprintln!(
        "realistic coverage, {COVERAGE_TRIALS} trials: progressive {progressive:.3}, batch_ml {batch:.3}"
    );
    assert!(
        (PROGRESSIVE_COVERAGE_MIN..=PROGRESSIVE_COVERAGE_MAX).contains(&progressive),
        "progressive coverage {progressive}"
    );
    assert!(
        (BATCH_COVERAGE_MIN..=BATCH_COVERAGE_MAX).contains(&batch),
        "batch_ml coverage {batch}"
    );
}

/// Trials per scenario of the one-shot-versus-session test (9 scenarios).
const SAME_OPTIMUM_TRIALS_PER_SCENARIO: u64 = 25;

/// Seed of the one-shot-versus-session test: used for nothing else.
const SAME_OPTIMUM_SEED: u64 = 4243;

/// Relative slack on the cost comparison: the two solves' LM may stop a
/// hair apart in the same minimum (seen: 8e-9 relative, 1e-7 m apart).
const SAME_OPTIMUM_COST_SLACK: f64 = 1e-6;

/// A one-shot batch solve of a finished session's samples (what
/// `POST /v1/locate` runs: no previous estimate, a fresh grid) reaches a
/// minimum as low as the session's own last batch solve (which had the
/// previous leg's estimate as an extra start and its cached grid sums), on
/// every trial of every realistic scenario with the defaults. Measured on
/// seed 4243: 225 of 225.
#[test]
fn a_one_shot_solve_reaches_the_sessions_optimum_on_the_realistic_world() {
    use rayon::prelude::*;
    use rssi_core::batch::{BatchSolverConfig, GridCache};
    use rssi_core::config::SessionConfig;
    use rssi_core::overhead::estimate_batch_gated;
    use rssi_core::rng::SeededRng;
    use rssi_locator::experiments::realistic::realistic_scenarios;
    use rssi_locator::simulation::fly_realistic;
    let cases: Vec<(&str, RealisticConditions, u64)> = realistic_scenarios()
        .into_iter()
        .flat_map(|(name, c)| (0..SAME_OPTIMUM_TRIALS_PER_SCENARIO).map(move |t| (name, c, t)))
        .collect();
    let worse: Vec<String> = cases
        .par_iter()
        .filter_map(|(name, conditions, t)| {
            let trial = RealisticTrial::draw(SAME_OPTIMUM_SEED, *t, &REALISTIC_ROI, conditions);
            let config = trial.session_config(SessionConfig::default(), &REALISTIC_ROI, conditions);
            let mut session = trial.session(config).unwrap();
            let mut world = trial.world();
            let record = fly_realistic(&mut session, &mut world, &trial).unwrap();
            let session_fit = record.outcomes.last().unwrap().batch.clone().unwrap();
            let one_shot = estimate_batch_gated(
                &session.all_samples(),
                BatchSolverConfig::from_session(&config),
                &[],
                &mut SeededRng::from_seed(*t),
                &mut GridCache::default(),
            );
            (one_shot.cost > session_fit.cost * (1.0 + SAME_OPTIMUM_COST_SLACK)).then(|| {
                format!(
                    "{name} trial {t}: one-shot cost {} at {:?}, session {} at {:?}",
                    one_shot.cost, one_shot.estimate, session_fit.cost, session_fit.estimate
                )
            })
        })
        .collect();
    assert!(
        worse.is_empty(),
        "{} of {}: {worse:#?}",
        worse.len(),
        cases.len()
    );
}
