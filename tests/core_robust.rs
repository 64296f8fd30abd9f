//! Estimators that survive model error: robust loss, exponent
//! estimation, whitening, and the coverage of the reported 95 % ellipse.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/batch_solver.rs"]
mod batch_solver;
#[path = "common/square.rs"]
mod square;

use rssi_core::batch::estimate_batch;
use rssi_core::config::{RobustLoss, SessionConfig};
use rssi_core::geometry::{Point3, Sample};
use rssi_core::rng::SeededRng;
use rssi_core::session::ELLIPSE_PROBABILITY;
use rssi_locator::simulation::{ShadowingModel, World, WorldConfig};

use batch_solver::solver;
use square::square;

fn noise_free_world(source: Point3) -> WorldConfig {
    let mut w = WorldConfig {
        source,
        ..WorldConfig::default()
    };
    w.channel.shadowing_sigma_db = 0.0;
    w
}

#[test]
fn a_robust_loss_recovers_the_source_where_least_squares_does_not() {
    let source = Point3::new(60.0, -35.0, 0.0);
    let mut world = World::new(noise_free_world(source), 1);
    let mut samples = square(&mut world, &Point3::new(0.0, 0.0, 0.0), 200.0, 100.0);
    // Corrupt 20 % of the samples by +20 dB, chosen by a seeded draw.
    let mut rng = SeededRng::from_seed(99);
    let n = samples.len();
    let mut corrupted = Vec::new();
    while corrupted.len() < n / 5 {
        let k = (rng.uniform() * n as f64) as usize;
        if !corrupted.contains(&k) {
            corrupted.push(k);
            samples[k].rssi_dbm += 20.0;
        }
    }
    let mut plain = SessionConfig::default();
    plain.batch.inflate_covariance = false;
    let ls = estimate_batch(&samples, solver(&plain), &[], &mut rng);
    let ls_error = ls.estimate.horizontal_distance_m(&source);
    for loss in [
        RobustLoss::Cauchy { scale: 2.385 },
        RobustLoss::Huber { threshold: 1.345 },
    ] {
        let mut robust = plain;
        robust.batch.loss = loss;
        let r = estimate_batch(&samples, solver(&robust), &[], &mut rng);
        let error = r.estimate.horizontal_distance_m(&source);
        println!(
            "{loss:?}: robust error {error:.4} m, least squares {ls_error:.2} m, {} outliers flagged, {} IRLS rounds, robust scale {:?} dB",
            r.outliers.len(),
            r.irls_iterations,
            r.robust_scale_db
        );
        // Cauchy redescends (outliers weigh ~0); Huber keeps a bounded pull,
        // cut by the MAD scale (measured: 0.005 m and 0.018 m).
        let limit = match loss {
            RobustLoss::Cauchy { .. } => 0.01,
            _ => 0.05,
        };
        assert!(error < limit, "{loss:?}: robust error {error} m");
        let mut flagged = r.outliers.clone();
        flagged.sort_unstable();
        corrupted.sort_unstable();
        assert_eq!(
            flagged, corrupted,
            "the flagged samples are exactly the corrupted ones"
        );
    }
    assert!(
        ls_error > 10.0,
        "least squares error {ls_error} m: the corruption is too weak to test anything"
    );
}

/// Two squares of different sizes around the origin, at 100 m: ranges from
/// ~100 m to ~400 m.
fn two_squares(world: &mut World) -> Vec<Sample> {
    let centre = Point3::new(0.0, 0.0, 0.0);
    let mut samples = square(world, &centre, 100.0, 100.0);
    samples.extend(square(world, &centre, 300.0, 100.0));
    samples
}

#[test]
fn the_path_loss_exponent_is_recovered_from_an_informative_geometry() {
    let source = Point3::new(-40.0, 25.0, 0.0);
    // The truth's exponent is 10 % steeper than the estimator's model.
    let mut truth = noise_free_world(source);
    truth.exponent_scale = 1.1;
    let mut world = World::new(truth, 2);
    let samples = two_squares(&mut world);
    let mut config = SessionConfig::default();
    config.batch.estimate_exponent = true;
    let mut rng = SeededRng::from_seed(3);
    let r = estimate_batch(&samples, solver(&config), &[], &mut rng);
    let e = r
        .exponent
        .expect("informative geometry: the exponent is estimated");
    assert!((e.scale - 1.1).abs() < 1e-6, "{e:?}");
    assert!(
        r.estimate.horizontal_distance_m(&source) < 0.01,
        "{:?}",
        r.estimate
    );
    assert!(!r.exponent_fallback);

    // With σ = 2 dB the estimate is within 3 of its standard deviations, and the
    // position is far better than with the wrong fixed exponent.
    let mut noisy = truth;
    noisy.channel.shadowing_sigma_db = 2.0;
    let mut hits = 0;
    let trials = 40;
    let (mut fixed_sq, mut joint_sq) = (0.0, 0.0);
    for t in 0..trials {
        let mut world = World::new(noisy, 100 + t);
        let s = two_squares(&mut world);
        let r = estimate_batch(&s, solver(&config), &[], &mut rng);
        if let Some(e) = r.exponent
            && (e.scale - 1.1).abs() < 3.0 * e.scale_std
        {
            hits += 1;
        }
        joint_sq += r.estimate.horizontal_distance_m(&source).powi(2);
        let fixed = estimate_batch(&s, solver(&SessionConfig::default()), &[], &mut rng);
        fixed_sq += fixed.estimate.horizontal_distance_m(&source).powi(2);
    }
    println!(
        "exponent within 3σ in {hits}/{trials}; RMSE joint {:.2} m, fixed exponent {:.2} m",
        (joint_sq / trials as f64).sqrt(),
        (fixed_sq / trials as f64).sqrt()
    );
    assert!(hits >= trials - 2, "{hits}/{trials}");
}

#[test]
fn exponent_estimation_falls_back_when_one_leg_cannot_tell() {
    let source = Point3::new(300.0, 400.0, 0.0);
    let mut truth = noise_free_world(source);
    truth.channel.shadowing_sigma_db = 2.0;
    let mut world = World::new(truth, 4);
    let samples = world.fly_leg(
        &Point3::new(-400.0, -400.0, 100.0),
        &Point3::new(-300.0, -400.0, 100.0),
        10.0,
    );
    let mut config = SessionConfig::default();
    config.batch.estimate_exponent = true;
    let r = estimate_batch(&samples, solver(&config), &[], &mut SeededRng::from_seed(5));
    assert!(
        r.exponent.is_none() && r.exponent_fallback,
        "{:?}",
        r.exponent
    );
}

/// Fraction of trials whose 95 % ellipse holds the source.
fn coverage(
    trials: u64,
    world: impl Fn(u64) -> World,
    config: &SessionConfig,
    source: &Point3,
) -> f64 {
    let mut inside = 0;
    for t in 0..trials {
        let mut w = world(t);
        let samples = square(&mut w, &Point3::new(0.0, 0.0, 0.0), 200.0, 100.0);
        let r = estimate_batch(&samples, solver(config), &[], &mut SeededRng::from_seed(t));
        let e = r
            .covariance
            .expect("informative geometry")
            .error_ellipse(ELLIPSE_PROBABILITY);
        if e.contains(&r.estimate, source) {
            inside += 1;
        }
    }
    inside as f64 / trials as f64
}

#[test]
fn the_95_percent_ellipse_covers_the_source_in_about_95_percent_of_trials() {
    let source = Point3::new(37.0, -21.0, 0.0);
    let trials = 300;
    let iid = |t: u64| {
        World::new(
            WorldConfig {
                source,
                ..WorldConfig::default()
            },
            5000 + t,
        )
    };
    let c = coverage(trials, iid, &SessionConfig::default(), &source);
    println!("i.i.d. σ = 2 dB: coverage {:.1} %", 100.0 * c);
    // Binomial standard error at 95 % over 300 trials: 1.3 %.
    assert!((0.91..=0.985).contains(&c), "i.i.d. coverage {c}");

    // Correlated shadowing (50 m): the i.i.d. covariance is overconfident;
    // whitening with the correlation model restores the coverage.
    let correlated = |t: u64| {
        World::new(
            WorldConfig {
                source,
                shadowing: ShadowingModel::Correlated {
                    decorrelation_m: 50.0,
                },
                ..WorldConfig::default()
            },
            7000 + t,
        )
    };
    // The plain i.i.d. covariance, `σ²(JᵀJ)⁻¹` and nothing else.
    let mut iid_config = SessionConfig::default();
    iid_config.batch.estimate_decorrelation = false;
    iid_config.batch.structured_covariance = false;
    iid_config.batch.exponent_uncertainty = None;
    iid_config.batch.likelihood_region_points_per_axis = None;
    iid_config.batch.likelihood_mass_points_per_axis = None;
    let naive = coverage(trials, correlated, &iid_config, &source);
    // The default: the same i.i.d. fit with the covariance and likelihood
    // region read off the residuals' structure, honest without whitening.
    let structured_config = SessionConfig::default();
    assert!(!structured_config.batch.estimate_decorrelation);
    let structured = coverage(trials, correlated, &structured_config, &source);
    println!(
        "correlated 50 m: coverage of the i.i.d. fit with the structured covariance {:.1} %",
        100.0 * structured
    );
    // Measured 97.0 % (96.0 % without the likelihood-mass widening, 95.0 %
    // without the structure allowance as well; before the mass widening,
    // 97.3 % with the structure from the lag-one rule and the likelihood
    // region of the i.i.d. cost).
    assert!(
        (0.90..=0.985).contains(&structured),
        "structured coverage {structured}"
    );
    let mut whitened_config = SessionConfig::default();
    whitened_config.batch.decorrelation_m = Some(50.0);
    let whitened = coverage(trials, correlated, &whitened_config, &source);
    println!(
        "correlated 50 m: coverage i.i.d. fit {:.1} %, whitened {:.1} %",
        100.0 * naive,
        100.0 * whitened
    );
    assert!(
        naive < 0.85,
        "the i.i.d. fit should be overconfident under correlation: {naive}"
    );
    // Measured 98.3 % (97.7 % without the likelihood-mass widening): on
    // this world the ellipse's allowance for an exponent error it does not
    // have already makes it wide, and the mass widens it by two trials of
    // 300 more.
    assert!(
        (0.90..=0.985).contains(&whitened),
        "whitened coverage {whitened}"
    );
    // The whitened refit with the distance estimated from the residuals.
    let mut estimated_config = SessionConfig::default();
    estimated_config.batch.estimate_decorrelation = true;
    let estimated = coverage(trials, correlated, &estimated_config, &source);
    println!(
        "correlated 50 m: coverage with the estimated decorrelation distance {:.1} %",
        100.0 * estimated
    );
    // Measured 97.3 % with the default covariance allowances and the joint
    // nugget estimate (97.0 % without the likelihood-mass widening, 96.0 %
    // without the structure allowance as well; before the mass widening,
    // 97.3 % with the lag-one rule, 90.7 % before the allowances): the
    // estimated distance is biased short (median 33 m for 50 m), so the
    // lower bound sits one binomial standard error below 90 %.
    assert!(
        (0.88..=0.985).contains(&estimated),
        "coverage with the estimated distance {estimated}"
    );
}

#[test]
fn censored_readings_at_the_sensor_floor_are_fitted_one_sided() {
    let source = Point3::new(260.0, 140.0, 0.0);
    let centre = Point3::new(0.0, 0.0, 0.0);
    // The floor where about a third of the flight reads nothing: the far side.
    let mut clear = World::new(noise_free_world(source), 1);
    let mut readings: Vec<f64> = square(&mut clear, &centre, 200.0, 100.0)
        .iter()
        .map(|s| s.rssi_dbm)
        .collect();
    readings.sort_by(f64::total_cmp);
    let floor_dbm = readings[readings.len() / 3];
    let mut truth = noise_free_world(source);
    truth.sensor_floor_dbm = floor_dbm;
    let samples = square(&mut World::new(truth, 1), &centre, 200.0, 100.0);
    let at_floor = samples.iter().filter(|s| s.rssi_dbm <= floor_dbm).count();
    assert!(at_floor >= samples.len() / 3, "{at_floor} at the floor");

    // Floor readings taken as i.i.d. measurements (the estimated whitening
    // would read their systematic residuals as correlation and soften the bias).
    let mut plain = SessionConfig::default();
    plain.batch.estimate_decorrelation = false;
    let naive = estimate_batch(&samples, solver(&plain), &[], &mut SeededRng::from_seed(1));
    let naive_error = naive.estimate.horizontal_distance_m(&source);
    let mut censoring = plain;
    censoring.batch.sensor_floor_dbm = Some(floor_dbm);
    let fit = estimate_batch(
        &samples,
        solver(&censoring),
        &[],
        &mut SeededRng::from_seed(1),
    );
    let error = fit.estimate.horizontal_distance_m(&source);
    println!(
        "sensor floor {floor_dbm:.1} dBm, {at_floor}/{} censored: censored fit {error:.4} m, floor readings as measurements {naive_error:.2} m",
        samples.len()
    );
    assert_eq!(fit.censored, at_floor);
    assert!(
        error < 0.01,
        "noise-free observed samples are fitted exactly: {error} m"
    );
    assert!(
        naive_error > 10.0,
        "readings clipped at the floor bias the plain fit: {naive_error} m"
    );
}

/// World with exponentially correlated shadowing (σ = 2 dB).
fn correlated_world(source: Point3, decorrelation_m: f64, seed: u64) -> World {
    World::new(
        WorldConfig {
            source,
            shadowing: ShadowingModel::Correlated { decorrelation_m },
            ..WorldConfig::default()
        },
        seed,
    )
}

#[test]
fn the_decorrelation_distance_is_estimated_from_the_residuals() {
    let source = Point3::new(37.0, -21.0, 0.0);
    let mut config = SessionConfig::default();
    config.batch.estimate_decorrelation = true;
    let trials = 40;
    let mut estimates = Vec::new();
    let mut iid_flagged = 0;
    for t in 0..trials {
        let mut w = correlated_world(source, 50.0, 900 + t);
        let samples = square(&mut w, &Point3::new(0.0, 0.0, 0.0), 200.0, 100.0);
        let r = estimate_batch(&samples, solver(&config), &[], &mut SeededRng::from_seed(t));
        if let (true, Some(d)) = (r.decorrelation_estimated, r.decorrelation_m) {
            estimates.push(d);
        }
        let mut iid = World::new(
            WorldConfig {
                source,
                ..WorldConfig::default()
            },
            1900 + t,
        );
        let samples = square(&mut iid, &Point3::new(0.0, 0.0, 0.0), 200.0, 100.0);
        let r = estimate_batch(&samples, solver(&config), &[], &mut SeededRng::from_seed(t));
        if r.decorrelation_estimated {
            iid_flagged += 1;
        }
    }
    estimates.sort_by(f64::total_cmp);
    let median = estimates.get(estimates.len() / 2).copied().unwrap_or(0.0);
    println!(
        "decorrelation 50 m: estimated in {}/{trials} trials, median {median:.1} m (range {:.1}–{:.1}); i.i.d. data whitened in {iid_flagged}/{trials}",
        estimates.len(),
        estimates.first().copied().unwrap_or(0.0),
        estimates.last().copied().unwrap_or(0.0)
    );
    // A path-loss exponent 20 % off (σ = 0.5 dB) leaves smooth residuals along the flight
    // unless the fitted exponent is used for them: i.i.d. shadowing under a
    // jointly estimated exponent must not look correlated.
    let mut joint = config;
    joint.batch.estimate_exponent = true;
    joint.channel.shadowing_sigma_db = 0.5;
    let mut exponent_flagged = 0;
    for t in 0..trials {
        let mut truth = WorldConfig {
            source,
            exponent_scale: 1.2,
            ..WorldConfig::default()
        };
        truth.channel.shadowing_sigma_db = 0.5;
        let mut w = World::new(truth, 2900 + t);
        let samples = square(&mut w, &Point3::new(0.0, 0.0, 0.0), 200.0, 100.0);
        let r = estimate_batch(&samples, solver(&joint), &[], &mut SeededRng::from_seed(t));
        if r.decorrelation_estimated {
            exponent_flagged += 1;
        }
    }
    println!(
        "exponent 20 % off, σ = 0.5 dB, estimated jointly: i.i.d. data whitened in {exponent_flagged}/{trials}"
    );
    assert!(estimates.len() >= 38, "{} estimates", estimates.len());
    assert!(
        exponent_flagged <= 10,
        "i.i.d. data under an estimated exponent whitened in {exponent_flagged}/{trials}"
    );
    assert!((30.0..=80.0).contains(&median), "median {median} m");
    assert!(
        iid_flagged <= 10,
        "i.i.d. data whitened in {iid_flagged}/{trials}"
    );
}

#[test]
fn a_stored_configuration_without_the_newer_correlogram_settings_keeps_the_old_rule() {
    use rssi_core::config::BatchConfig;
    // Sessions stored before these settings existed were solved with the
    // lag-one rule and without the correlogram's share test.
    let mut stored = serde_json::to_value(BatchConfig::default()).unwrap();
    let fields = stored.as_object_mut().unwrap();
    fields.remove("estimate_nugget");
    fields.remove("correlogram_min_share_z");
    let read: BatchConfig = serde_json::from_value(stored).unwrap();
    assert!(!read.estimate_nugget);
    assert_eq!(read.correlogram_min_share_z, 0.0);
    let default = BatchConfig::default();
    assert!(default.estimate_nugget);
    assert!(default.correlogram_min_share_z > 0.0);
}
