//! Why the batch fit's 95 % ellipse under-covers on the realistic world
//! (docs/RESULTS.md, "Why the batch ellipse under-covers"): for each
//! scenario, the share of trials of the session defaults whose region holds
//! the source, for the ellipse before the structure allowance (`without
//! allowance`: the defaults with `batch.structure_allowance=false`) and for
//! five regions a user cannot have but the simulator can:
//!
//! - `wald-true`: the sandwich covariance of the (i.i.d.) fit under the
//!   world's true shadowing structure (σ, white share and decorrelation
//!   distance);
//! - `lr-true`: the likelihood-ratio region of the cost the default ellipse's
//!   region is read from (the i.i.d. fit's cost whitened along the flight
//!   order, `batch.structured_information`), under that structure,
//!   `2·[C(source) − min C] / σ² ≤ χ²₂(0.95)` (minimum over a 5 m grid);
//! - `lr-true + exponent`: the same with the world's true path-loss exponent;
//! - `full GLS + exponent`: the likelihood-ratio region of the generalised
//!   least-squares cost under the true covariance of every pair of samples,
//!   `σ²[τI + (1−τ)exp(−d/L)]`, and the true exponent;
//! - `jackknife`: the leg jackknife's covariance with Hotelling's factor.
//!
//! Then regions a user could have, each from a fit re-solved on the same
//! samples:
//!
//! - `all pairs, estimated`: the ellipse (without the allowance) of the fit with
//!   `batch.correlation_pairs=all_pairs` (every pair, the estimated structure);
//! - `∪ gate 45°`, `∪ huber`: the ellipse without the allowance or that of the fit with
//!   `batch.max_elevation_deg=45` (with `batch.loss=huber`): either holds it;
//! - `+ distance allowance`: the covariance without the allowance scaled by the largest
//!   ratio of the sandwich with the decorrelation distance at the upper end
//!   of its 68 % interval to the sandwich under the estimated structure
//!   (never narrowed); `+ structure allowance`: the fit with
//!   `batch.structure_allowance` (the same with the white share 1.96
//!   standard errors lower as well), the default's reported ellipse.
//!
//! A second table gives the median error of the defaults, of `grid_fit`,
//! and of the GLS estimate (the grid minimum of that cost) under the true
//! structure, with the configured and with the true exponent, and in how
//! many trials `grid_fit`'s point has a lower i.i.d. cost than the
//! default's estimate (more than two of its grid steps away: the default's
//! search missed that basin), and in how many of those it is closer.
//!
//! `cargo run --example realistic_coverage_diagnosis -- TRIALS SEED`
//! (defaults 100 and 7331); `DIAGNOSIS_SCENARIOS=a,b` runs only those.

#![allow(
    clippy::unwrap_used,
    reason = "a diagnosis run by hand panics on purpose"
)]

use rayon::prelude::*;
use rssi_core::baselines::{GRID_FIT_STEP_M, grid_fit};
use rssi_core::batch::{
    BatchSolverConfig, ProfiledMlProblem, ShadowingStructure, StructureUncertainty, estimate_batch,
    estimated_scale_widening, structure_allowance_factor, structured_covariance,
};
use rssi_core::config::{CorrelationPairs, RobustLoss, SessionConfig};
use rssi_core::geometry::{Point3, chi_square_2d};
use rssi_core::rng::SeededRng;
use rssi_locator::experiments::realistic::{HUBER_THRESHOLD, realistic_scenarios};
use rssi_locator::simulation::{REALISTIC_ROI, RealisticTrial, fly_realistic};

/// Probability of every region here.
const PROBABILITY: f64 = 0.95;
/// Step of the grid the likelihood-ratio region's minimum is searched on, m.
const LR_GRID_STEP_M: f64 = 5.0;

/// `eᵀ C⁻¹ e` of a horizontal error under a 2 × 2 covariance.
fn mahalanobis_squared(c: [[f64; 2]; 2], e: [f64; 2]) -> f64 {
    let det = c[0][0] * c[1][1] - c[0][1] * c[1][0];
    (c[1][1] * e[0] * e[0] - 2.0 * c[0][1] * e[0] * e[1] + c[0][0] * e[1] * e[1]) / det
}

/// Which regions of one trial hold the source, in the table's column order.
fn trial_coverage(
    seed: u64,
    t: u64,
    conditions: &rssi_locator::simulation::RealisticConditions,
) -> TrialDiagnosis {
    let roi = REALISTIC_ROI;
    let trial = RealisticTrial::draw(seed, t, &roi, conditions);
    let mut config = trial.session_config(SessionConfig::default(), &roi, conditions);
    // Every region below is one change from the covariance before the
    // structure allowance; `+ structure allowance` is the default's own.
    // The allowance moves no estimate, and no leg on the reported seed
    // (7331: the realistic table's row without it flies the defaults' legs).
    config.batch.structure_allowance = false;
    // The fit the oracles below rebuild: i.i.d. on every sample (no whitened
    // refit, no overhead gate, no censoring), its region read off the cost
    // whitened with the estimated structure.
    let batch = config.batch;
    assert!(
        !batch.estimate_decorrelation
            && batch.structured_covariance
            && batch.structured_information
            && batch.max_elevation_deg.is_none()
            && batch.sensor_floor_dbm.is_none(),
        "the defaults are no longer the fit this diagnosis rebuilds"
    );
    let mut session = trial.session(config).unwrap();
    let mut world = trial.world();
    let record = fly_realistic(&mut session, &mut world, &trial).unwrap();
    let last = record.outcomes.last().unwrap();
    let error = [
        last.estimate.x_m - trial.source.x_m,
        last.estimate.y_m - trial.source.y_m,
    ];
    let chi = chi_square_2d(PROBABILITY);
    let without_allowance = last
        .error_ellipse
        .is_some_and(|e| e.contains(&last.estimate, &trial.source));

    // The world's true structure: σ² = σ_c² + σ_w²/N, white share σ_w²/N / σ².
    let effects = trial.world.effects.unwrap();
    let (field_db, decorrelation_m) = effects
        .field
        .map(|f| (f.sigma_db, f.decorrelation_m))
        .unwrap_or((0.0, 1.0));
    let white_db2 = effects.nugget_sigma_db.powi(2) / effects.readings_per_hover as f64;
    let total_db = (field_db * field_db + white_db2).sqrt();
    let structure = ShadowingStructure {
        decorrelation_m,
        nugget_fraction: white_db2 / (total_db * total_db),
    };
    let samples = session.all_samples();
    let problem = ProfiledMlProblem::new(&samples, &config.channel, 2, roi.z_min_m);
    let at = [last.estimate.x_m, last.estimate.y_m];
    let wald_true =
        structured_covariance(&problem, &at, structure, total_db).is_some_and(|(c, _)| {
            mahalanobis_squared([[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]], error) <= chi
        });

    let whitened = problem
        .clone()
        .with_structure(structure, batch.correlation_pairs);
    let cost = |x: f64, y: f64| 0.5 * whitened.whitened_residuals(&[x, y]).norm_squared();
    let (minimum, _) = grid_minimum(&cost, at);
    let lr_true =
        2.0 * (cost(trial.source.x_m, trial.source.y_m) - minimum) / (total_db * total_db) <= chi;

    let mut true_channel = config.channel;
    true_channel.a *= trial.world.exponent_scale;
    let exact = ProfiledMlProblem::new(&samples, &true_channel, 2, roi.z_min_m)
        .with_structure(structure, batch.correlation_pairs);
    let cost_exact = |x: f64, y: f64| 0.5 * exact.whitened_residuals(&[x, y]).norm_squared();
    let (minimum_exact, _) = grid_minimum(&cost_exact, at);
    let lr_exact = 2.0 * (cost_exact(trial.source.x_m, trial.source.y_m) - minimum_exact)
        / (total_db * total_db)
        <= chi;
    // Full GLS under the true covariance σ²[τI + (1−τ)exp(−d/L)] (every
    // pair, not only consecutive samples) and the true exponent.
    let n = samples.len();
    let tau = structure.nugget_fraction;
    let sigma_matrix = nalgebra::DMatrix::from_fn(n, n, |i, j| {
        let d = samples[i]
            .position
            .horizontal_distance_m(&samples[j].position);
        total_db
            * total_db
            * (if i == j { tau } else { 0.0 } + (1.0 - tau) * (-d / decorrelation_m).exp())
    });
    // Σ = L·Lᵀ: whitened by one triangular solve, `w = L⁻¹r`, the profiled
    // cost is `(r − P·1)ᵀΣ⁻¹(r − P·1) = wᵀw − (uᵀw)²/uᵀu`, `u = L⁻¹1`.
    let lower = sigma_matrix.cholesky().unwrap().unpack();
    let mut unit = nalgebra::DVector::from_element(n, 1.0);
    assert!(lower.solve_lower_triangular_mut(&mut unit));
    let unit_squared = unit.norm_squared();
    // The GLS cost of a source at (x, y) under `channel`, power profiled out.
    let gls_cost_with = |channel: rssi_core::config::ChannelConfig| {
        let (lower, unit) = (&lower, &unit);
        let samples = &samples;
        move |x: f64, y: f64| {
            let source = Point3::new(x, y, roi.z_min_m);
            let mut w = nalgebra::DVector::from_fn(n, |k, _| {
                let s = &samples[k];
                s.rssi_dbm
                    + channel.kappa_db(s.position.z_m)
                        * source.distance_m(&s.position).max(1e-3).log10()
            });
            assert!(lower.solve_lower_triangular_mut(&mut w));
            let uw = unit.dot(&w);
            w.norm_squared() - uw * uw / unit_squared
        }
    };
    let gls_true_exponent = gls_cost_with(true_channel);
    let (minimum_gls, gls_true_exponent_at) = grid_minimum(&gls_true_exponent, at);
    let lr_gls = gls_true_exponent(trial.source.x_m, trial.source.y_m) - minimum_gls <= chi;
    let (_, gls_configured_at) = grid_minimum(&gls_cost_with(config.channel), at);
    let error_of = |p: [f64; 2]| (p[0] - trial.source.x_m).hypot(p[1] - trial.source.y_m);
    let grid_fit_at = grid_fit(&samples, &config.channel, &config.roi, GRID_FIT_STEP_M)
        .map(|g| [g.estimate.x_m, g.estimate.y_m]);
    let grid_fit_error_m = grid_fit_at.map_or(f64::NAN, error_of);
    // The i.i.d. cost both estimates minimise: is the default's minimum the
    // lower one, or did its search miss the basin `grid_fit`'s 5 m grid found?
    let iid_cost = |p: [f64; 2]| 0.5 * problem.whitened_residuals(&p).norm_squared();
    let search_missed = grid_fit_at.is_some_and(|g| {
        let (default_cost, grid_cost) = (iid_cost(at), iid_cost(g));
        grid_cost < default_cost - 1e-6 * default_cost.abs().max(1.0)
            && (g[0] - at[0]).hypot(g[1] - at[1]) > 2.0 * GRID_FIT_STEP_M
    });
    // Leg jackknife: the fit without each leg in turn.
    let legs = session.legs();
    let g = legs.len() as f64;
    let solver = BatchSolverConfig::from_session(&config);
    let estimates: Vec<Point3> = (0..legs.len())
        .map(|i| {
            let rest: Vec<_> = legs
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .flat_map(|(_, l)| l.iter().copied())
                .collect();
            estimate_batch(
                &rest,
                solver,
                &[last.estimate],
                &mut SeededRng::from_seed(t),
            )
            .estimate
        })
        .collect();
    let mean = [
        estimates.iter().map(|p| p.x_m).sum::<f64>() / g,
        estimates.iter().map(|p| p.y_m).sum::<f64>() / g,
    ];
    let mut jackknife = [[0.0; 2]; 2];
    for p in &estimates {
        let d = [p.x_m - mean[0], p.y_m - mean[1]];
        for a in 0..2 {
            for b in 0..2 {
                jackknife[a][b] += (g - 1.0) / g * d[a] * d[b];
            }
        }
    }
    let hotelling = (g - 1.0) / (g - 2.0) * estimated_scale_widening(g - 2.0, PROBABILITY);
    let jackknife_covers = mahalanobis_squared(jackknife, error) <= chi * hotelling;
    // The fit re-solved on the same samples with one setting changed: does
    // its reported ellipse hold the source?
    let variant_covers = |change: fn(&mut rssi_core::config::BatchConfig)| {
        let mut variant = config;
        change(&mut variant.batch);
        let fit = estimate_batch(
            &samples,
            BatchSolverConfig::from_session(&variant),
            &[last.estimate],
            &mut SeededRng::from_seed(t),
        );
        fit.covariance.is_some_and(|c| {
            c.error_ellipse(PROBABILITY)
                .contains(&fit.estimate, &trial.source)
        })
    };
    // The default fit's covariance widened for the structure estimate's own
    // uncertainty by the decorrelation distance alone (the white share's
    // standard error taken as 0); `batch.structure_allowance` below widens
    // for both.
    let default_fit = estimate_batch(
        &samples,
        BatchSolverConfig::from_session(&config),
        &[last.estimate],
        &mut SeededRng::from_seed(t),
    );
    let with_distance_allowance = match (
        default_fit.covariance.as_ref(),
        default_fit.information_decorrelation_m,
        default_fit.information_nugget_fraction,
        default_fit.information_structure_uncertainty,
    ) {
        (Some(c), Some(decorrelation_m), Some(nugget_fraction), Some(u)) => {
            let at_fit = [default_fit.estimate.x_m, default_fit.estimate.y_m];
            let factor = structure_allowance_factor(
                &problem,
                &at_fit,
                ShadowingStructure {
                    decorrelation_m,
                    nugget_fraction,
                },
                StructureUncertainty {
                    nugget_fraction_std: 0.0,
                    ..u
                },
                config.batch.min_nugget_fraction,
            );
            let h = c.horizontal().map(|row| row.map(|v| v * factor));
            let e = [
                default_fit.estimate.x_m - trial.source.x_m,
                default_fit.estimate.y_m - trial.source.y_m,
            ];
            mahalanobis_squared(h, e) <= chi
        }
        _ => without_allowance,
    };
    let with_structure_allowance = variant_covers(|b| b.structure_allowance = true);
    let all_pairs = variant_covers(|b| b.correlation_pairs = CorrelationPairs::AllPairs);
    let gated = variant_covers(|b| b.max_elevation_deg = Some(45.0));
    let huber = variant_covers(|b| {
        b.loss = RobustLoss::Huber {
            threshold: HUBER_THRESHOLD,
        }
    });
    TrialDiagnosis {
        covered: [
            without_allowance,
            wald_true,
            lr_true,
            lr_exact,
            lr_gls,
            jackknife_covers,
            all_pairs,
            without_allowance || gated,
            without_allowance || huber,
            with_distance_allowance,
            with_structure_allowance,
        ],
        errors_m: [
            error_of(at),
            grid_fit_error_m,
            error_of(gls_configured_at),
            error_of(gls_true_exponent_at),
        ],
        search_missed,
    }
}

/// What one trial tells.
struct TrialDiagnosis {
    /// Which regions hold the source, in the coverage table's column order.
    covered: [bool; 11],
    /// Horizontal errors, m: the defaults, `grid_fit`, the GLS estimate under
    /// the true structure (configured exponent), and with the true exponent.
    errors_m: [f64; 4],
    /// `grid_fit`'s point has a lower i.i.d. cost than the default's
    /// estimate and lies more than two of its grid steps away.
    search_missed: bool,
}

/// The lowest of `cost` at `start` and on a grid of `LR_GRID_STEP_M` over
/// the ROI, and where it is.
fn grid_minimum(cost: &impl Fn(f64, f64) -> f64, start: [f64; 2]) -> (f64, [f64; 2]) {
    let roi = REALISTIC_ROI;
    let steps_x = ((roi.x_max_m - roi.x_min_m) / LR_GRID_STEP_M) as usize;
    let steps_y = ((roi.y_max_m - roi.y_min_m) / LR_GRID_STEP_M) as usize;
    let mut best = (cost(start[0], start[1]), start);
    for iy in 0..=steps_y {
        for ix in 0..=steps_x {
            let at = [
                roi.x_min_m + ix as f64 * LR_GRID_STEP_M,
                roi.y_min_m + iy as f64 * LR_GRID_STEP_M,
            ];
            let c = cost(at[0], at[1]);
            if c < best.0 {
                best = (c, at);
            }
        }
    }
    best
}

fn main() {
    let mut args = std::env::args().skip(1);
    let trials: u64 = args.next().map_or(100, |a| a.parse().unwrap());
    let seed: u64 = args.next().map_or(7331, |a| a.parse().unwrap());
    let mut medians = Vec::new();
    println!(
        "| scenario | without allowance | wald-true | lr-true | lr-true + exponent | full GLS + exponent | jackknife | all pairs, estimated | ∪ gate 45° | ∪ huber | + distance allowance | + structure allowance (defaults) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    let only = std::env::var("DIAGNOSIS_SCENARIOS").ok();
    for (name, conditions) in realistic_scenarios() {
        if only
            .as_ref()
            .is_some_and(|o| !o.split(',').any(|s| s == name))
        {
            continue;
        }
        let seen: Vec<TrialDiagnosis> = (0..trials)
            .into_par_iter()
            .map(|t| trial_coverage(seed, t, &conditions))
            .collect();
        let share =
            |k: usize| 100.0 * seen.iter().filter(|d| d.covered[k]).count() as f64 / trials as f64;
        println!(
            "| {name} | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % | {:.0} % |",
            share(0),
            share(1),
            share(2),
            share(3),
            share(4),
            share(5),
            share(6),
            share(7),
            share(8),
            share(9),
            share(10)
        );
        let median = |k: usize| {
            let mut e: Vec<f64> = seen.iter().map(|d| d.errors_m[k]).collect();
            e.sort_by(f64::total_cmp);
            e[e.len() / 2]
        };
        let missed: Vec<&TrialDiagnosis> = seen.iter().filter(|d| d.search_missed).collect();
        let grid_fit_closer = missed
            .iter()
            .filter(|d| d.errors_m[1] < d.errors_m[0])
            .count();
        medians.push((
            name,
            [median(0), median(1), median(2), median(3)],
            (missed.len(), grid_fit_closer),
        ));
    }
    println!();
    println!(
        "| scenario | defaults median m | grid_fit median m | GLS, true structure, median m | GLS, true structure + exponent, median m | grid_fit lower cost | of which grid_fit closer |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, m, (missed, closer)) in medians {
        println!(
            "| {name} | {:.1} | {:.1} | {:.1} | {:.1} | {missed} | {closer} |",
            m[0], m[1], m[2], m[3]
        );
    }
}
