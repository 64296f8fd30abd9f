//! The batch fit's covariance under spatially correlated shadowing
//! (`batch.structured_covariance`): its closed form on white shadowing, and
//! a Monte Carlo oracle: over many fields drawn with a known exponential
//! covariance, the spread of the i.i.d. fit's estimates is what the
//! structured covariance says, and several times what the i.i.d. one says.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/batch_solver.rs"]
mod batch_solver;

use nalgebra::{DMatrix, DVector};
use rssi_core::batch::{
    ProfiledMlProblem, ShadowingStructure, StructureUncertainty, estimate_batch,
    estimated_scale_widening, structure_allowance_factor, structured_covariance,
};
use rssi_core::channel::shadowing_correlation;
use rssi_core::config::{SessionConfig, StructureEstimate};
use rssi_core::geometry::{Point3, Sample};
use rssi_core::lm::ResidualModel;
use rssi_core::rng::SeededRng;

use batch_solver::solver;

const ALTITUDE_M: f64 = 40.0;
const EIRP_DBM: f64 = 20.0;
const SOURCE: Point3 = Point3::new(30.0, -20.0, 0.0);

/// Two closed loops around the ROI centre, 60 m and 120 m out, of 24
/// and 48 hovers (about 16 m apart).
fn loop_positions() -> Vec<Point3> {
    [(24, 60.0), (48, 120.0)]
        .into_iter()
        .flat_map(|(n, radius_m)| {
            (0..n).map(move |k| {
                let a = k as f64 * std::f64::consts::TAU / n as f64;
                Point3::new(radius_m * a.cos(), radius_m * a.sin(), ALTITUDE_M)
            })
        })
        .collect()
}

fn noise_free(config: &SessionConfig, positions: &[Point3]) -> Vec<Sample> {
    let p = config.channel.reference_power_dbm(EIRP_DBM);
    positions
        .iter()
        .map(|pos| Sample::new(*pos, config.channel.mean_rssi_dbm(p, &SOURCE, pos)))
        .collect()
}

/// `σ²[τ·I + (1 − τ)·exp(−d/L)]` over `positions`.
fn field_covariance(positions: &[Point3], s: ShadowingStructure, sigma_db: f64) -> DMatrix<f64> {
    let n = positions.len();
    DMatrix::from_fn(n, n, |i, j| {
        let white = if i == j { s.nugget_fraction } else { 0.0 };
        let correlated = (1.0 - s.nugget_fraction)
            * shadowing_correlation(&positions[i], &positions[j], s.decorrelation_m);
        sigma_db * sigma_db * (white + correlated)
    })
}

/// `clean` plus one draw of the field whose covariance `cholesky` factors.
fn with_field(
    clean: &[Sample],
    cholesky: &nalgebra::Cholesky<f64, nalgebra::Dyn>,
    rng: &mut SeededRng,
) -> Vec<Sample> {
    let z = DVector::from_fn(clean.len(), |_, _| rng.standard_normal());
    let noise = cholesky.l() * z;
    clean
        .iter()
        .zip(noise.iter())
        .map(|(s, e)| Sample::new(s.position, s.rssi_dbm + e))
        .collect()
}

/// The loops' noise-free samples under `config`, and the same with one
/// draw of a 60 m field with a 30 % white share, σ 3 dB.
fn one_correlated_field(config: &SessionConfig) -> (Vec<Sample>, Vec<Sample>) {
    let positions = loop_positions();
    let clean = noise_free(config, &positions);
    let structure = ShadowingStructure {
        decorrelation_m: 60.0,
        nugget_fraction: 0.3,
    };
    let cholesky = field_covariance(&positions, structure, 3.0)
        .cholesky()
        .unwrap();
    let samples = with_field(&clean, &cholesky, &mut SeededRng::for_stream(20_261_218, 0));
    (clean, samples)
}

/// `clean` with white shadowing of σ 3 dB drawn from `rng`.
fn white_field(clean: &[Sample], mut rng: SeededRng) -> Vec<Sample> {
    clean
        .iter()
        .map(|s| Sample::new(s.position, s.rssi_dbm + 3.0 * rng.standard_normal()))
        .collect()
}

fn config() -> SessionConfig {
    let mut c = SessionConfig::default();
    c.batch.estimate_decorrelation = false;
    c.batch.structured_covariance = false;
    c.batch.inflate_covariance = false;
    c
}

/// The noise-free loop's positions, its i.i.d. problem and the source's
/// coordinates.
fn loop_problem() -> (Vec<Point3>, ProfiledMlProblem, [f64; 2]) {
    let config = config();
    let positions = loop_positions();
    let samples = noise_free(&config, &positions);
    let problem = ProfiledMlProblem::new(&samples, &config.channel, 2, 0.0);
    (positions, problem, [SOURCE.x_m, SOURCE.y_m])
}

#[test]
fn on_white_shadowing_the_structured_covariance_is_the_iid_one() {
    let (positions, problem, x) = loop_problem();
    let white = ShadowingStructure {
        decorrelation_m: 50.0,
        nugget_fraction: 1.0,
    };
    let sigma_db = 3.0;
    let (structured, n_eff) = structured_covariance(&problem, &x, white, sigma_db).unwrap();
    let j = problem.jacobian(&x);
    let iid = (j.transpose() * &j).try_inverse().unwrap() * sigma_db * sigma_db;
    assert!(
        (n_eff - positions.len() as f64).abs() < 1e-9,
        "n_eff {n_eff}"
    );
    for (a, b) in structured.iter().zip(iid.iter()) {
        assert!((a - b).abs() <= 1e-9 * b.abs().max(1.0), "{a} vs {b}");
    }
}

/// The structured covariance of an i.i.d. fit (no whitening, no weights)
/// against its dense closed form `σ²(JᵀJ)⁻¹ JᵀRJ (JᵀJ)⁻¹`,
/// `R_ij = τδ_ij + (1 − τ)exp(−d_ij/L)` over every pair, at two σ (the
/// covariance is quadratic in σ), with `n_eff = n²/Σ_ij R_ij²`.
#[test]
fn the_structured_covariance_of_an_iid_fit_equals_its_dense_sandwich_form() {
    let (positions, problem, x) = loop_problem();
    let j = problem.jacobian(&x);
    let bread = (j.transpose() * &j).try_inverse().unwrap();
    let n = positions.len() as f64;
    for (decorrelation_m, nugget_fraction) in [(60.0, 0.3), (25.0, 0.01), (200.0, 0.8)] {
        let structure = ShadowingStructure {
            decorrelation_m,
            nugget_fraction,
        };
        let correlation = field_covariance(&positions, structure, 1.0);
        let dense = &bread * (j.transpose() * &correlation * &j) * &bread;
        let squares: f64 = correlation.iter().map(|r| r * r).sum();
        for sigma_db in [1.0, 3.5] {
            let (structured, n_eff) =
                structured_covariance(&problem, &x, structure, sigma_db).unwrap();
            let expected = &dense * (sigma_db * sigma_db);
            for (a, b) in structured.iter().zip(expected.iter()) {
                assert!(
                    (a - b).abs() <= 1e-9 * expected.abs().max(),
                    "L {decorrelation_m}, τ {nugget_fraction}, σ {sigma_db}: {a} vs {b}"
                );
            }
            assert!(
                (n_eff - n * n / squares).abs() <= 1e-9 * n_eff,
                "n_eff {n_eff}"
            );
        }
    }
}

#[test]
fn the_widening_for_an_estimated_scale_is_the_f_quantile_ratio() {
    // 2·F(2, ν; 0.95) from tables: ν = 10 → 2·4.103, ν = 30 → 2·3.316.
    let chi2 = 5.991_464_547;
    for (nu, f) in [(10.0, 4.102_821), (30.0, 3.315_830)] {
        let w = estimated_scale_widening(nu, 0.95);
        assert!((w * chi2 - 2.0 * f).abs() < 1e-4, "ν {nu}: {}", w * chi2);
    }
    assert_eq!(estimated_scale_widening(f64::INFINITY, 0.95), 1.0);
    assert!(estimated_scale_widening(1e9, 0.95) - 1.0 < 1e-6);
}

/// Trials of the Monte Carlo oracle.
const TRIALS: u64 = 300;

#[test]
fn the_structured_covariance_matches_the_spread_of_fits_on_correlated_fields() {
    let config = config();
    let positions = loop_positions();
    let clean = noise_free(&config, &positions);
    let structure = ShadowingStructure {
        decorrelation_m: 60.0,
        nugget_fraction: 0.3,
    };
    let sigma_db = 1.5;
    let cholesky = field_covariance(&positions, structure, sigma_db)
        .cholesky()
        .unwrap();
    let mut errors = Vec::new();
    for t in 0..TRIALS {
        let mut rng = SeededRng::for_stream(20_261_217, t);
        let samples = with_field(&clean, &cholesky, &mut rng);
        let b = estimate_batch(&samples, solver(&config), &[], &mut rng);
        errors.push([b.estimate.x_m - SOURCE.x_m, b.estimate.y_m - SOURCE.y_m]);
    }
    let mut empirical = [[0.0; 2]; 2];
    for e in &errors {
        for i in 0..2 {
            for j in 0..2 {
                empirical[i][j] += e[i] * e[j] / TRIALS as f64;
            }
        }
    }
    let empirical_trace = empirical[0][0] + empirical[1][1];

    let problem = ProfiledMlProblem::new(&clean, &config.channel, 2, 0.0);
    let x = [SOURCE.x_m, SOURCE.y_m];
    let (structured, _) = structured_covariance(&problem, &x, structure, sigma_db).unwrap();
    let structured_trace = structured[(0, 0)] + structured[(1, 1)];
    let j = problem.jacobian(&x);
    let iid = (j.transpose() * &j).try_inverse().unwrap() * sigma_db * sigma_db;
    let iid_trace = iid[(0, 0)] + iid[(1, 1)];

    // The trace of a 300-trial sample covariance is within ±25 % of the
    // truth with overwhelming probability here; the i.i.d. covariance is
    // far outside that band.
    let ratio = empirical_trace / structured_trace;
    eprintln!(
        "trace of the estimates' covariance: empirical {empirical_trace:.2} m², \
         structured {structured_trace:.2} m², i.i.d. {iid_trace:.2} m²"
    );
    assert!(
        (0.75..=1.25).contains(&ratio),
        "empirical {empirical_trace:.1} m² vs structured {structured_trace:.1} m²"
    );
    assert!(
        empirical_trace > 2.0 * iid_trace,
        "empirical {empirical_trace:.1} m² vs i.i.d. {iid_trace:.1} m²"
    );
}

#[test]
fn an_unwhitened_fit_reports_the_structure_its_information_is_reckoned_with() {
    // One correlated field of the oracle above, fitted with the session
    // defaults: the estimate is the i.i.d. fit's, the planner's information
    // follows the estimated structure (`structured_information`).
    let defaults = SessionConfig::default();
    let (_, samples) = one_correlated_field(&defaults);
    let fit =
        |c: &SessionConfig| estimate_batch(&samples, solver(c), &[], &mut SeededRng::from_seed(1));

    let default = fit(&defaults);
    assert_eq!(
        default.decorrelation_m, None,
        "the default fit is not whitened"
    );
    let reckoned = default
        .information_decorrelation_m
        .expect("the residuals show the structure");
    assert!((10.0..=300.0).contains(&reckoned), "{reckoned} m");
    let white = default
        .information_nugget_fraction
        .expect("with its white share");
    assert!((0.0..1.0).contains(&white), "{white}");
    assert!(default.effective_samples.is_some());

    let mut plain = defaults;
    plain.batch.structured_information = false;
    let plain = fit(&plain);
    assert_eq!(
        plain.estimate, default.estimate,
        "the option moves no estimate"
    );
    assert_eq!(plain.information_decorrelation_m, None);
    assert_eq!(plain.information_nugget_fraction, None);

    let mut whitened = defaults;
    whitened.batch.estimate_decorrelation = true;
    let whitened = fit(&whitened);
    assert_eq!(
        whitened.information_decorrelation_m,
        whitened.decorrelation_m
    );
    assert_eq!(
        whitened.decorrelation_m,
        Some(reckoned),
        "the same structure estimate"
    );
    assert_eq!(
        whitened.information_nugget_fraction,
        whitened.nugget_fraction
    );
    assert_eq!(whitened.nugget_fraction, Some(white));
}

#[test]
fn the_correlogram_reports_the_structure_with_an_uncertainty_that_holds_the_truth() {
    // Over many fields of one known structure, fitted with the session
    // defaults: the white share's standard error and the decorrelation
    // distance's 68 % profile interval, both taken under independence of
    // the residual pairs, hold the true values a little less often than
    // they say (the pairs share samples: the uncertainty is a lower bound).
    let mut defaults = SessionConfig::default();
    defaults.batch.structure_estimate = StructureEstimate::Correlogram;
    let positions = loop_positions();
    let clean = noise_free(&defaults, &positions);
    let truth = ShadowingStructure {
        decorrelation_m: 60.0,
        nugget_fraction: 0.3,
    };
    let cholesky = field_covariance(&positions, truth, 3.0).cholesky().unwrap();
    let (mut found, mut share_held, mut distance_held) = (0, 0, 0);
    for trial in 0..TRIALS {
        let samples = with_field(
            &clean,
            &cholesky,
            &mut SeededRng::for_stream(20_261_219, trial),
        );
        let fit = estimate_batch(
            &samples,
            solver(&defaults),
            &[],
            &mut SeededRng::from_seed(1),
        );
        let (Some(white), Some(u)) = (
            fit.information_nugget_fraction,
            fit.information_structure_uncertainty,
        ) else {
            continue;
        };
        found += 1;
        let reckoned = fit.information_decorrelation_m.unwrap();
        let (low, high) = u.decorrelation_interval_m;
        assert!(
            low <= reckoned && reckoned <= high,
            "{low}–{high} m holds {reckoned} m"
        );
        assert!(u.nugget_fraction_std > 0.0 && u.nugget_fraction_std.is_finite());
        if (white - truth.nugget_fraction).abs() <= 1.96 * u.nugget_fraction_std {
            share_held += 1;
        }
        if (low..=high).contains(&truth.decorrelation_m) {
            distance_held += 1;
        }
    }
    let share = |k: u64| k as f64 / found as f64;
    eprintln!(
        "structure found in {found} of {TRIALS}; white share within 1.96 std: {:.0} %; \
         distance inside its 68 % interval: {:.0} %",
        100.0 * share(share_held),
        100.0 * share(distance_held)
    );
    // Measured: found in 254 of 300, the white share within 1.96 std in
    // 86 % (95 % nominal), the distance inside its interval in 52 % (68 %
    // nominal); the bounds leave about two binomial standard deviations
    // below and fail an uncertainty that is far too wide above.
    assert!(found >= TRIALS * 8 / 10, "{found}");
    assert!((0.80..=0.99).contains(&share(share_held)), "{share_held}");
    assert!(
        (0.45..=0.90).contains(&share(distance_held)),
        "{distance_held}"
    );
}

/// Per trial of `TRIALS` fields of `truth` on the loop (σ 3 dB), the
/// structure `config` reports with its uncertainty, or `None`.
fn reported_structures(
    config: &SessionConfig,
    truth: ShadowingStructure,
    stream: u64,
) -> Vec<Option<(f64, f64, StructureUncertainty)>> {
    let positions = loop_positions();
    let clean = noise_free(config, &positions);
    let cholesky = field_covariance(&positions, truth, 3.0).cholesky().unwrap();
    (0..TRIALS)
        .map(|trial| {
            let samples = with_field(&clean, &cholesky, &mut SeededRng::for_stream(stream, trial));
            let fit = estimate_batch(&samples, solver(config), &[], &mut SeededRng::from_seed(1));
            Some((
                fit.information_decorrelation_m?,
                fit.information_nugget_fraction?,
                fit.information_structure_uncertainty?,
            ))
        })
        .collect()
}

#[test]
fn the_likelihood_estimate_recovers_the_structure_and_leaves_white_shadowing_white() {
    // The restricted likelihood over every pair (the default estimate) on
    // fields of a known structure, and on white shadowing.
    let mut config = SessionConfig::default();
    config.batch.structure_estimate = StructureEstimate::Likelihood;
    let truth = ShadowingStructure {
        decorrelation_m: 60.0,
        nugget_fraction: 0.3,
    };
    let reported = reported_structures(&config, truth, 20_261_220);
    let found: Vec<_> = reported.iter().flatten().collect();
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let distance = median(found.iter().map(|f| f.0).collect());
    let white = median(found.iter().map(|f| f.1).collect());
    let share_held = found
        .iter()
        .filter(|f| (f.1 - truth.nugget_fraction).abs() <= 1.96 * f.2.nugget_fraction_std)
        .count() as f64
        / found.len() as f64;
    let distance_held = found
        .iter()
        .filter(|f| {
            (f.2.decorrelation_interval_m.0..=f.2.decorrelation_interval_m.1)
                .contains(&truth.decorrelation_m)
        })
        .count() as f64
        / found.len() as f64;
    let white_field = ShadowingStructure {
        decorrelation_m: 60.0,
        nugget_fraction: 1.0,
    };
    let false_alarms = reported_structures(&config, white_field, 20_261_221)
        .iter()
        .flatten()
        .count();
    eprintln!(
        "found {} of {TRIALS}: median distance {distance:.1} m, white share {white:.2}; \
         share within 1.96 std {:.0} %, distance inside its interval {:.0} %; \
         white fields read as structured: {false_alarms}",
        found.len(),
        100.0 * share_held,
        100.0 * distance_held
    );
    // Measured: found in 263 of 300, median distance 70.3 m, white share
    // 0.20 (read low: the field's short-range part looks white at the
    // loop's 16 m spacing), the share within 1.96 std in 75 %, the
    // distance inside its 68 % interval in 62 %, 2 of 300 white fields
    // read as structured (the likelihood-ratio test is at 95 %).
    assert!(found.len() >= 240, "{}", found.len());
    assert!((40.0..=100.0).contains(&distance), "{distance} m");
    assert!((0.1..=0.4).contains(&white), "{white}");
    assert!((0.6..=0.99).contains(&share_held), "{share_held}");
    assert!((0.5..=0.9).contains(&distance_held), "{distance_held}");
    assert!(false_alarms <= 15, "{false_alarms}");
}

/// `batch.structure_allowance` scales the reported covariance by exactly
/// [`structure_allowance_factor`] and moves nothing else; the factor is
/// more than 1 on a correlated field (its decorrelation distance's
/// interval reaches beyond the estimate), 1 when the structure is taken as
/// exact, and nothing changes where the fit finds no structure.
#[test]
fn the_structure_allowance_widens_the_covariance_by_its_factor_and_only_that() {
    let defaults = SessionConfig::default();
    let (clean, samples) = one_correlated_field(&defaults);
    let fit = |c: &SessionConfig, samples: &[Sample]| {
        estimate_batch(samples, solver(c), &[], &mut SeededRng::from_seed(1))
    };
    let allowed = defaults;
    assert!(allowed.batch.structure_allowance, "on by default");
    let mut without = defaults;
    without.batch.structure_allowance = false;
    let (plain, widened) = (fit(&without, &samples), fit(&allowed, &samples));
    assert_eq!(widened.estimate, plain.estimate, "no estimate moves");
    assert_eq!(widened.cost, plain.cost);

    let estimated = ShadowingStructure {
        decorrelation_m: plain.information_decorrelation_m.unwrap(),
        nugget_fraction: plain.information_nugget_fraction.unwrap(),
    };
    let uncertainty = plain.information_structure_uncertainty.unwrap();
    let problem = ProfiledMlProblem::new(&samples, &defaults.channel, 2, defaults.roi.z_min_m);
    let x = [plain.estimate.x_m, plain.estimate.y_m];
    let min_nugget = defaults.batch.min_nugget_fraction;
    let factor = structure_allowance_factor(&problem, &x, estimated, uncertainty, min_nugget);
    assert!(factor > 1.05, "a correlated field's factor: {factor}");
    assert_eq!(widened.structure_allowance_factor, Some(factor));
    assert_eq!(plain.structure_allowance_factor, None);
    let (p, w) = (
        plain.covariance.unwrap().values_m2,
        widened.covariance.unwrap().values_m2,
    );
    for (p, w) in p.iter().zip(&w) {
        assert!(
            (w - p * factor).abs() <= 1e-9 * p.abs().max(1.0),
            "{w} vs {p} × {factor}"
        );
    }
    // The structure taken as exact: no allowance.
    let exact = StructureUncertainty {
        nugget_fraction_std: 0.0,
        decorrelation_interval_m: (estimated.decorrelation_m, estimated.decorrelation_m),
    };
    let one = structure_allowance_factor(&problem, &x, estimated, exact, min_nugget);
    assert!((one - 1.0).abs() < 1e-9, "{one}");

    // White shadowing: the fit finds no structure, and the option changes nothing.
    let white = white_field(&clean, SeededRng::for_stream(20_261_218, 1));
    let (plain, widened) = (fit(&without, &white), fit(&allowed, &white));
    assert_eq!(
        plain.information_decorrelation_m, None,
        "white: no structure"
    );
    assert_eq!(widened.covariance, plain.covariance);
    assert_eq!(widened.structure_allowance_factor, None);
}

/// The ellipse's own structure threshold
/// (`batch.covariance_structure_min_likelihood_ratio`): on white shadowing
/// over many draws, at 0 the ellipse takes the likelihood's best structure
/// exactly when it fits at least as well as i.i.d. shadowing, and is then
/// at least as wide; the estimate and the planner's structure (its own
/// threshold, 5.99) do not move; at the default (the planner's 5.99) it
/// is the same fit as before the threshold existed.
#[test]
fn the_ellipse_takes_a_structure_at_its_own_threshold_and_nothing_else_moves() {
    use rssi_core::batch::likelihood_shadowing_structure;
    let defaults = SessionConfig::default();
    assert_eq!(
        defaults.batch.covariance_structure_min_likelihood_ratio,
        defaults.batch.structure_min_likelihood_ratio,
        "by default the ellipse's threshold is the planner's"
    );
    let mut at_zero = defaults;
    at_zero.batch.covariance_structure_min_likelihood_ratio = 0.0;
    let (clean, _) = one_correlated_field(&defaults);
    let fit = |c: &SessionConfig, samples: &[Sample]| {
        estimate_batch(samples, solver(c), &[], &mut SeededRng::from_seed(1))
    };
    let trace = |c: &rssi_core::geometry::Covariance| c.values_m2[0] + c.values_m2[3];
    let (mut weak, mut none, mut strong) = (0, 0, 0);
    for draw in 0..40 {
        let white = white_field(&clean, SeededRng::for_stream(20_261_219, draw));
        let (before, after) = (fit(&defaults, &white), fit(&at_zero, &white));
        assert_eq!(
            after.estimate, before.estimate,
            "draw {draw}: no estimate moves"
        );
        assert_eq!(
            after.information_decorrelation_m, before.information_decorrelation_m,
            "draw {draw}: the planner's structure does not move"
        );
        let problem = ProfiledMlProblem::new(&white, &defaults.channel, 2, defaults.roi.z_min_m);
        let x = [before.estimate.x_m, before.estimate.y_m];
        let ratio = likelihood_shadowing_structure(&problem, &x, &defaults.batch)
            .expect("tried: 72 samples")
            .map(|found| found.likelihood_ratio);
        let (b, a) = (before.covariance.unwrap(), after.covariance.unwrap());
        match ratio {
            Some(r) if r >= defaults.batch.structure_min_likelihood_ratio => {
                strong += 1;
                assert_eq!(a, b, "draw {draw}: a structure both take");
            }
            Some(r) if r >= 0.0 => {
                weak += 1;
                assert!(after.effective_samples.is_some(), "draw {draw}: ratio {r}");
                assert_eq!(before.effective_samples, None, "draw {draw}");
                assert!(trace(&a) >= trace(&b), "draw {draw}: {a:?} against {b:?}");
            }
            _ => {
                none += 1;
                assert_eq!(a, b, "draw {draw}: no structure fits better than i.i.d.");
            }
        }
    }
    // Each branch happened: white data give weak structures often.
    assert!(
        weak >= 5 && none + strong >= 1,
        "{weak} weak, {none} none, {strong} strong"
    );
}
