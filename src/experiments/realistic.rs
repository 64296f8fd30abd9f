//! `rssi-locator experiment realistic` (issue 15): every session option of
//! today, on and off, on a fixed set of realistic worlds, against the plain
//! grid fit and the weighted centroid on the same samples.
//!
//! Both lists are data: a row is a name and a function that configures the
//! session ([`REALISTIC_ROWS`]), a scenario a name and the conditions its
//! trials are drawn under ([`realistic_scenarios`]). A new option is one line
//! in [`REALISTIC_ROWS`].
//!
//! Common random numbers: trial `t` of a scenario draws its world, flight
//! geometry and seeds from `(seed, t)` alone ([`RealisticTrial::draw`]), the
//! same for every row; a pre-planned route then gives every row the same
//! samples, a closed loop the same world.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Mutex, PoisonError};

use anyhow::Context;
use rayon::prelude::*;

use super::summary::{SUCCESS_RADIUS_M, quantile};
use super::{CAUCHY_SCALE, ExperimentOptions, progress_counter, write_file};
use crate::simulation::{REALISTIC_ROI, RealisticConditions, RealisticTrial, Route, fly_realistic};
use rssi_core::baselines::{GRID_FIT_STEP_M, grid_fit, weighted_centroid};
use rssi_core::config::ChannelConfig;
use rssi_core::config::{
    CorrelationPairs, EstimatorKind, FusedCovariance, GlobalStart, GridSearch, PlanningMode,
    RobustLoss, SessionConfig, StructureEstimate,
};
use rssi_core::geometry::{Point3, RegionOfInterest, Sample};

/// Errors below this count as a success at real-air flight lengths, m.
pub const REAL_AIR_SUCCESS_RADIUS_M: f64 = 50.0;

/// Prior σ of the exponent-prior row: the ±20 % exponent spread real
/// flights show (issue 15), as one standard deviation.
pub const EXPONENT_PRIOR_STD: f64 = 0.2;

/// Huber threshold of the `batch.loss=huber` row, in σ (95 % efficiency on Gaussian data).
pub const HUBER_THRESHOLD: f64 = 1.345;

/// The σ of the `channel.shadowing_sigma_db=8` row, dB: about what a plain
/// fit's residuals show on real flights (8–17 dB, issue 15).
pub const TOLD_REAL_AIR_SIGMA_DB: f64 = 8.0;

/// The receiver floor the `batch.sensor_floor_dbm` row tells the fit, dBm
/// (the realistic world's, [`crate::simulation::world::REALISTIC_FLOOR_DBM`]).
pub const TOLD_FLOOR_DBM: f64 = crate::simulation::world::REALISTIC_FLOOR_DBM;

/// One row of the table: a name and what it changes in the session defaults.
#[derive(Debug, Clone, Copy)]
pub struct RealisticRow {
    pub name: &'static str,
    pub configure: fn(&mut SessionConfig),
}

/// Every row: the session defaults, then each option of today flipped from
/// its default, then the baselines flown as estimators. One line per row.
#[rustfmt::skip]
pub const REALISTIC_ROWS: &[RealisticRow] = &[
    RealisticRow { name: "defaults", configure: |_| {} },
    RealisticRow { name: "batch.grid_search=coarse_to_fine", configure: |c| c.batch.grid_search = GridSearch::CoarseToFine },
    RealisticRow { name: "batch.estimate_decorrelation=true", configure: |c| c.batch.estimate_decorrelation = true },
    RealisticRow { name: "batch.estimate_nugget=false", configure: |c| c.batch.estimate_nugget = false },
    RealisticRow { name: "batch.estimate_exponent=true", configure: |c| c.batch.estimate_exponent = true },
    RealisticRow { name: "batch.estimate_exponent=true;exponent_prior_std=0.2", configure: |c| { c.batch.estimate_exponent = true; c.batch.exponent_prior_std = Some(EXPONENT_PRIOR_STD); } },
    RealisticRow { name: "batch.loss=huber", configure: |c| c.batch.loss = RobustLoss::Huber { threshold: HUBER_THRESHOLD } },
    RealisticRow { name: "batch.loss=cauchy", configure: |c| c.batch.loss = RobustLoss::Cauchy { scale: CAUCHY_SCALE } },
    RealisticRow { name: "batch.inflate_covariance=false", configure: |c| c.batch.inflate_covariance = false },
    RealisticRow { name: "batch.structured_covariance=false", configure: |c| c.batch.structured_covariance = false },
    RealisticRow { name: "batch.exponent_uncertainty=null", configure: |c| c.batch.exponent_uncertainty = None },
    RealisticRow { name: "batch.structure_allowance=false", configure: |c| c.batch.structure_allowance = false },
    RealisticRow { name: "batch.likelihood_region_points_per_axis=null", configure: |c| c.batch.likelihood_region_points_per_axis = None },
    RealisticRow { name: "batch.likelihood_mass_points_per_axis=null", configure: |c| c.batch.likelihood_mass_points_per_axis = None },
    RealisticRow { name: "batch.structured_information=false", configure: |c| c.batch.structured_information = false },
    RealisticRow { name: "batch.correlation_pairs=all_pairs", configure: |c| c.batch.correlation_pairs = CorrelationPairs::AllPairs },
    RealisticRow { name: "batch.structure_estimate=correlogram", configure: |c| c.batch.structure_estimate = StructureEstimate::Correlogram },
    RealisticRow { name: "batch.information_nugget=false", configure: |c| c.batch.information_nugget = false },
    RealisticRow { name: "batch.plain_fit_information=false", configure: |c| c.batch.plain_fit_information = false },
    RealisticRow { name: "batch.structure_estimate=correlogram;information_nugget=false;plain_fit_information=false", configure: |c| { c.batch.structure_estimate = StructureEstimate::Correlogram; c.batch.information_nugget = false; c.batch.plain_fit_information = false } },
    RealisticRow { name: "batch.estimate_decorrelation=true;correlation_pairs=all_pairs", configure: |c| { c.batch.estimate_decorrelation = true; c.batch.correlation_pairs = CorrelationPairs::AllPairs } },
    RealisticRow { name: "batch.max_elevation_deg=45", configure: |c| c.batch.max_elevation_deg = Some(45.0) },
    RealisticRow { name: "batch.max_elevation_deg=60", configure: |c| c.batch.max_elevation_deg = Some(60.0) },
    RealisticRow { name: "batch.sensor_floor_dbm=-95", configure: |c| c.batch.sensor_floor_dbm = Some(TOLD_FLOOR_DBM) },
    RealisticRow { name: "batch.global_start=pso", configure: |c| c.batch.global_start = GlobalStart::Pso },
    RealisticRow { name: "batch.covariance_structure_min_likelihood_ratio=0", configure: |c| c.batch.covariance_structure_min_likelihood_ratio = 0.0 },
    RealisticRow { name: "channel.shadowing_sigma_db=8", configure: |c| c.channel.shadowing_sigma_db = TOLD_REAL_AIR_SIGMA_DB },
    RealisticRow { name: "planner.mode=toward_estimate", configure: |c| c.planner.mode = PlanningMode::TowardEstimate },
    RealisticRow { name: "estimator=progressive", configure: |c| c.estimator = EstimatorKind::Progressive },
    RealisticRow { name: "estimator=progressive;fusion.covariance=legs", configure: |c| { c.estimator = EstimatorKind::Progressive; c.fusion.covariance = FusedCovariance::Legs } },
    RealisticRow { name: "estimator=progressive;fusion.pooled_structure_estimate=likelihood", configure: |c| { c.estimator = EstimatorKind::Progressive; c.fusion.pooled_structure_estimate = StructureEstimate::Likelihood } },
    RealisticRow { name: "estimator=progressive;fusion.pooled_likelihood_mass_region=true", configure: |c| { c.estimator = EstimatorKind::Progressive; c.fusion.pooled_likelihood_mass_region = true } },
    RealisticRow { name: "estimator=weighted_centroid", configure: |c| c.estimator = EstimatorKind::WeightedCentroid },
    RealisticRow { name: "estimator=trilateration", configure: |c| c.estimator = EstimatorKind::Trilateration },
];

/// The fixed scenario set: the default realistic world (closed loop around
/// the keep-out zone), the pre-planned routes, a strong nugget, the exponent
/// ±20 %, and flights allowed overhead with the antenna null on and off.
pub fn realistic_scenarios() -> Vec<(&'static str, RealisticConditions)> {
    let base = RealisticConditions::default();
    vec![
        ("realistic", base),
        (
            "encircle",
            RealisticConditions {
                route: Route::Encircle,
                ..base
            },
        ),
        (
            "survey",
            RealisticConditions {
                route: Route::Survey,
                ..base
            },
        ),
        (
            "strong_nugget",
            RealisticConditions {
                readings_per_hover: 1,
                nugget_sigma_db: (6.0, 10.0),
                ..base
            },
        ),
        (
            "exponent_minus_20pct",
            RealisticConditions {
                exponent_scale: (0.8, 0.8),
                ..base
            },
        ),
        (
            "exponent_plus_20pct",
            RealisticConditions {
                exponent_scale: (1.2, 1.2),
                ..base
            },
        ),
        (
            "overflight_null",
            RealisticConditions {
                keep_out_m: None,
                ..base
            },
        ),
        (
            "overflight_no_null",
            RealisticConditions {
                keep_out_m: None,
                overhead_null_depth_db: None,
                ..base
            },
        ),
        ("ground_route", ground_route_conditions()),
    ]
}

/// A receiver driven and walked around a fixed transmitter on hilly ground
/// (issue 15's second recording): 10 legs of 46–50 single readings 3–6 m
/// apart (460–500 samples) on a loop around the source beyond the keep-out
/// zone, at hand height, with fast fading as the nugget and terrain as a
/// strong correlated field. No hovers, so nothing is repeated.
pub fn ground_route_conditions() -> RealisticConditions {
    RealisticConditions {
        route: Route::Encircle,
        altitude_m: (GROUND_ROUTE_HEIGHT_M, GROUND_ROUTE_HEIGHT_M),
        hover_spacing_m: (3.0, 6.0),
        legs: (10, 10),
        hovers_per_leg: (46, 50),
        readings_per_hover: 1,
        nugget_sigma_db: (4.0, 8.0),
        field_sigma_db: Some((4.0, 8.0)),
        decorrelation_m: (50.0, 200.0),
        repeats: None,
        ..RealisticConditions::default()
    }
}

/// Receiver height of the ground route, m: a hand-held or car-roof antenna.
pub const GROUND_ROUTE_HEIGHT_M: f64 = 1.5;

/// What one trial of one row gave.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RealisticOutcome {
    /// Horizontal error of the session's final estimate, m.
    pub error_m: f64,
    /// Whether the final 95 % ellipse holds the source (`None`: no ellipse).
    pub covered: Option<bool>,
    pub legs_flown: usize,
    /// Errors of the plain grid fit and the weighted centroid on the samples
    /// the session was given, m (`None`: no fit).
    pub grid_fit_error_m: Option<f64>,
    pub centroid_error_m: Option<f64>,
}

/// `conditions` without noise (`--noise-free`): the nugget and the field at 0 dB.
fn noise_free(mut conditions: RealisticConditions) -> RealisticConditions {
    conditions.nugget_sigma_db = (0.0, 0.0);
    conditions.field_sigma_db = conditions.field_sigma_db.map(|_| (0.0, 0.0));
    conditions
}

/// `grid_fit`'s estimate of every sample set fitted so far, keyed by the
/// samples' bits and their exponents': the rows that fly the same samples
/// (every row of a pre-planned route, the rows that change only what is
/// reported) share one fit. The fit is a pure function of its key, so the
/// memo changes no figure, only how often the same one is computed.
#[derive(Default)]
pub struct GridFitMemo {
    estimates: Mutex<HashMap<Vec<u64>, Option<Point3>>>,
}

impl GridFitMemo {
    /// [`grid_fit`]'s estimate on `samples` over `roi` with the default step.
    fn estimate(
        &self,
        samples: &[Sample],
        channel: &ChannelConfig,
        roi: &RegionOfInterest,
    ) -> Option<Point3> {
        let key: Vec<u64> = samples
            .iter()
            .flat_map(|s| {
                let p = &s.position;
                [p.x_m, p.y_m, p.z_m, s.rssi_dbm, channel.kappa_db(p.z_m)].map(f64::to_bits)
            })
            .collect();
        let known = self.lock().get(&key).copied();
        known.unwrap_or_else(|| {
            let estimate = grid_fit(samples, channel, roi, GRID_FIT_STEP_M).map(|g| g.estimate);
            self.lock().insert(key, estimate);
            estimate
        })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<Vec<u64>, Option<Point3>>> {
        self.estimates
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }
}

/// Fly trial `t` of `row` under `conditions`.
pub fn run_realistic_trial(
    row: &RealisticRow,
    conditions: &RealisticConditions,
    options: &ExperimentOptions,
    t: usize,
) -> anyhow::Result<RealisticOutcome> {
    run_realistic_trial_with(row, conditions, options, t, &GridFitMemo::default())
}

/// [`run_realistic_trial`] with the scenario's [`GridFitMemo`].
pub fn run_realistic_trial_with(
    row: &RealisticRow,
    conditions: &RealisticConditions,
    options: &ExperimentOptions,
    t: usize,
    grid_fits: &GridFitMemo,
) -> anyhow::Result<RealisticOutcome> {
    let conditions = if options.noise_free {
        noise_free(*conditions)
    } else {
        *conditions
    };
    let roi = REALISTIC_ROI;
    let trial = RealisticTrial::draw(options.seed, t as u64, &roi, &conditions);
    let mut config = trial.session_config(SessionConfig::default(), &roi, &conditions);
    (row.configure)(&mut config);
    let mut session = trial.session(config).context("realistic configuration")?;
    let mut world = trial.world();
    let record = fly_realistic(&mut session, &mut world, &trial).context("realistic leg")?;
    let last = record
        .outcomes
        .last()
        .context("a realistic flight flew no leg")?;
    let samples = session.all_samples();
    let error = |p: &Point3| p.horizontal_distance_m(&trial.source);
    Ok(RealisticOutcome {
        error_m: error(&last.estimate),
        covered: last
            .error_ellipse
            .map(|e| e.contains(&last.estimate, &trial.source)),
        legs_flown: record.outcomes.len(),
        grid_fit_error_m: grid_fits
            .estimate(&samples, &config.channel, &roi)
            .map(|g| error(&g)),
        centroid_error_m: weighted_centroid(&samples, roi.z_min_m).map(|c| error(&c)),
    })
}

/// One line of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct RealisticSummary {
    pub scenario: &'static str,
    pub row: &'static str,
    pub trials: usize,
    pub success_20m: f64,
    pub success_50m: f64,
    pub median_m: f64,
    pub p90_m: f64,
    /// Fraction of trials whose 95 % ellipse holds the source, over those with one (`None`: none has).
    pub coverage: Option<f64>,
    pub mean_legs_flown: f64,
    pub grid_fit_median_m: f64,
    pub grid_fit_p90_m: f64,
    pub centroid_median_m: f64,
    pub centroid_p90_m: f64,
    /// Fraction of trials in which the row's error is below the grid fit's on the same samples.
    pub beats_grid_fit: f64,
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

fn fraction(outcomes: &[RealisticOutcome], f: impl Fn(&RealisticOutcome) -> bool) -> f64 {
    outcomes.iter().filter(|o| f(o)).count() as f64 / outcomes.len().max(1) as f64
}

/// Summarise the trials of one row in one scenario.
pub fn summarise(
    scenario: &'static str,
    row: &'static str,
    outcomes: &[RealisticOutcome],
) -> RealisticSummary {
    let errors = sorted(outcomes.iter().map(|o| o.error_m).collect());
    let grid = sorted(outcomes.iter().filter_map(|o| o.grid_fit_error_m).collect());
    let centroid = sorted(outcomes.iter().filter_map(|o| o.centroid_error_m).collect());
    let judged: Vec<bool> = outcomes.iter().filter_map(|o| o.covered).collect();
    RealisticSummary {
        scenario,
        row,
        trials: outcomes.len(),
        success_20m: fraction(outcomes, |o| o.error_m < SUCCESS_RADIUS_M),
        success_50m: fraction(outcomes, |o| o.error_m < REAL_AIR_SUCCESS_RADIUS_M),
        median_m: quantile(&errors, 0.5),
        p90_m: quantile(&errors, 0.9),
        coverage: (!judged.is_empty())
            .then(|| judged.iter().filter(|c| **c).count() as f64 / judged.len() as f64),
        mean_legs_flown: outcomes.iter().map(|o| o.legs_flown as f64).sum::<f64>()
            / outcomes.len().max(1) as f64,
        grid_fit_median_m: quantile(&grid, 0.5),
        grid_fit_p90_m: quantile(&grid, 0.9),
        centroid_median_m: quantile(&centroid, 0.5),
        centroid_p90_m: quantile(&centroid, 0.9),
        beats_grid_fit: fraction(outcomes, |o| {
            o.grid_fit_error_m.is_some_and(|g| o.error_m < g)
        }),
    }
}

/// Header of `realistic.csv`.
pub const REALISTIC_HEADER: &str = "scenario,row,trials,success_20m,success_50m,median_m,p90_m,coverage,mean_legs_flown,grid_fit_median_m,grid_fit_p90_m,centroid_median_m,centroid_p90_m,beats_grid_fit";

fn summary_csv(s: &RealisticSummary) -> String {
    format!(
        "{},{},{},{:.4},{:.4},{:.2},{:.2},{},{:.2},{:.2},{:.2},{:.2},{:.2},{:.4}",
        s.scenario,
        s.row,
        s.trials,
        s.success_20m,
        s.success_50m,
        s.median_m,
        s.p90_m,
        s.coverage.map_or_else(String::new, |c| format!("{c:.4}")),
        s.mean_legs_flown,
        s.grid_fit_median_m,
        s.grid_fit_p90_m,
        s.centroid_median_m,
        s.centroid_p90_m,
        s.beats_grid_fit
    )
}

/// The items of `all` named in `wanted` (all of them for `None`), in the
/// order of `all`; an unknown name is an error that lists the known ones.
fn chosen<T>(
    all: Vec<T>,
    wanted: Option<&[String]>,
    name: impl Fn(&T) -> &'static str,
    what: &str,
) -> anyhow::Result<Vec<T>> {
    let Some(wanted) = wanted else {
        return Ok(all);
    };
    let known: Vec<&'static str> = all.iter().map(&name).collect();
    if let Some(unknown) = wanted.iter().find(|w| !known.contains(&w.as_str())) {
        anyhow::bail!("unknown {what} {unknown:?}; known: {}", known.join(", "));
    }
    Ok(all
        .into_iter()
        .filter(|t| wanted.iter().any(|w| w == name(t)))
        .collect())
}

/// Every row of [`REALISTIC_ROWS`] (or those `options.rows` names) in every
/// scenario of [`realistic_scenarios`] (or those `options.scenarios` names),
/// `options.trials` trials each, seeded by
/// `options.seed`; writes `realistic.csv`. The flight geometry is drawn per
/// trial (`--altitude-m` does not apply).
pub fn realistic_experiment(options: &ExperimentOptions) -> anyhow::Result<Vec<PathBuf>> {
    let scenarios = chosen(
        realistic_scenarios(),
        options.scenarios.as_deref(),
        |s| s.0,
        "scenario",
    )?;
    let rows = chosen(
        REALISTIC_ROWS.to_vec(),
        options.rows.as_deref(),
        |r| r.name,
        "row",
    )?;
    let mut csv = format!("{REALISTIC_HEADER}\n");
    for (name, conditions) in &scenarios {
        let jobs: Vec<(usize, usize)> = (0..rows.len())
            .flat_map(|r| (0..options.trials).map(move |t| (r, t)))
            .collect();
        let tick = progress_counter(jobs.len(), name, options);
        let grid_fits = GridFitMemo::default();
        let results: Vec<anyhow::Result<(usize, RealisticOutcome)>> = jobs
            .par_iter()
            .map(|&(r, t)| {
                let out = run_realistic_trial_with(&rows[r], conditions, options, t, &grid_fits)
                    .with_context(|| format!("{name}, {}, trial {t}", rows[r].name))
                    .map(|o| (r, o));
                tick();
                out
            })
            .collect();
        let mut by_row: Vec<Vec<RealisticOutcome>> = vec![Vec::new(); rows.len()];
        for result in results {
            let (r, o) = result?;
            by_row[r].push(o);
        }
        for (row, outcomes) in rows.iter().zip(&by_row) {
            csv.push_str(&summary_csv(&summarise(name, row.name, outcomes)));
            csv.push('\n');
        }
    }
    let path = options.out_dir.join("realistic.csv");
    write_file(&path, &csv)?;
    Ok(vec![path])
}
