//! The batch fit on flights shaped like real UAV logs: hovers of repeated
//! readings at one spot, the take-off spot hovered several times, a white
//! share in the shadowing. Whitening must never make such a flight worse
//! than the i.i.d. fit; the fused progressive covariance must follow its
//! closed form; far-away and contradictory inputs are refused.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/batch_solver.rs"]
mod batch_solver;

use rssi_core::batch::estimate_batch;
use rssi_core::config::SessionConfig;
use rssi_core::fusion::{LegContribution, fused_covariance};
use rssi_core::geometry::{Covariance, Point3, Sample};
use rssi_core::rng::SeededRng;
use rssi_core::session::{ELLIPSE_PROBABILITY, LegError, Session};
use rssi_locator::simulation::{ShadowingModel, SnrNoise, SnrReading, World, WorldConfig};

use batch_solver::solver;

/// Trials per comparison.
const TRIALS: u64 = 200;
const ALTITUDE_M: f64 = 40.0;

/// 8 legs of 6 hover points 25 m apart (each hovered twice: two readings at
/// one spot) on a star around the ROI centre, 80–205 m out, after the
/// take-off spot is hovered three times.
fn hover_flight(world: &mut World) -> Vec<Sample> {
    let take_off = Point3::new(-300.0, -300.0, ALTITUDE_M);
    let mut samples = Vec::new();
    for _ in 0..3 {
        samples.extend(world.fly_leg(&take_off, &take_off, 10.0));
    }
    for leg in 0..8 {
        let heading = leg as f64 * std::f64::consts::TAU / 8.0 + 0.3;
        for hover in 0..6 {
            let r = 80.0 + 25.0 * hover as f64;
            let p = Point3::new(r * heading.cos(), r * heading.sin(), ALTITUDE_M);
            samples.extend(world.fly_leg(&p, &p, 10.0));
        }
    }
    samples
}

fn source_of(t: u64) -> Point3 {
    let mut rng = SeededRng::from_seed(31_000 + t);
    Point3::new(
        rng.uniform_in(-100.0, 100.0),
        rng.uniform_in(-100.0, 100.0),
        0.0,
    )
}

/// Median horizontal error of `config` over the trials of `world`, and in
/// how many trials the fit was whitened.
fn median_error_m(world: impl Fn(u64) -> World, config: &SessionConfig) -> (f64, usize) {
    let mut whitened = 0;
    let mut errors: Vec<f64> = (0..TRIALS)
        .map(|t| {
            let mut w = world(t);
            let source = w.config().source;
            let samples = hover_flight(&mut w);
            let r = estimate_batch(&samples, solver(config), &[], &mut SeededRng::from_seed(t));
            whitened += usize::from(r.decorrelation_m.is_some());
            r.estimate.horizontal_distance_m(&source)
        })
        .collect();
    errors.sort_by(f64::total_cmp);
    (errors[errors.len() / 2], whitened)
}

/// The i.i.d. fit (the default), whitened with the jointly estimated
/// nugget, and whitened with the lag-one rule.
fn configs(sigma_db: f64) -> [(&'static str, SessionConfig); 3] {
    let mut iid = SessionConfig::default();
    iid.channel.shadowing_sigma_db = sigma_db;
    assert!(!iid.batch.estimate_decorrelation);
    let mut whitened = iid;
    whitened.batch.estimate_decorrelation = true;
    let mut lag_one = whitened;
    lag_one.batch.estimate_nugget = false;
    [
        ("i.i.d. (default)", iid),
        ("whitened", whitened),
        ("lag-one", lag_one),
    ]
}

#[test]
fn whitening_is_never_worse_than_the_iid_fit_on_hovered_flights() {
    let sigma_db = 6.0;
    let iid_world = |t: u64| {
        let mut c = WorldConfig {
            source: source_of(t),
            ..WorldConfig::default()
        };
        c.channel.shadowing_sigma_db = sigma_db;
        World::new(c, 41_000 + t)
    };
    // Correlated shadowing (100 m along the flight) plus a white share: the
    // per-leg awgn of the paper's SNR model, ≈ 3 dB at these levels.
    let nugget_world = |t: u64| {
        let mut c = WorldConfig {
            source: source_of(t),
            shadowing: ShadowingModel::Correlated {
                decorrelation_m: 100.0,
            },
            snr: Some(SnrNoise {
                snr_db: 25.0,
                reading: SnrReading::Dbm,
            }),
            ..WorldConfig::default()
        };
        c.channel.shadowing_sigma_db = sigma_db;
        World::new(c, 51_000 + t)
    };
    for (world_name, world) in [
        ("i.i.d.", &iid_world as &dyn Fn(u64) -> World),
        ("correlated + nugget", &nugget_world),
    ] {
        let medians: Vec<(&str, (f64, usize))> = configs(sigma_db)
            .iter()
            .map(|(name, c)| (*name, median_error_m(world, c)))
            .collect();
        println!("{world_name} shadowing, {TRIALS} hovered flights: median error {medians:?}");
        let iid = medians[0].1.0;
        if world_name != "i.i.d." {
            // Measured: 40.1 m (nugget estimated) and 41.3 m (lag-one rule) against 43.4 m.
            for (name, (median, whitened)) in &medians[1..] {
                assert!(
                    *whitened > TRIALS as usize / 2,
                    "{name} whitened {whitened}"
                );
                assert!(
                    *median < iid,
                    "{world_name}: {name} median {median:.1} m is no better than the i.i.d. fit's {iid:.1} m"
                );
            }
        }
        for (name, (median, _)) in &medians[1..] {
            assert!(
                *median <= 1.05 * iid,
                "{world_name}: {name} median {median:.1} m is worse than the i.i.d. fit's {iid:.1} m"
            );
        }
    }
}

#[test]
fn the_fused_covariance_is_the_larger_of_propagated_and_scaled_scatter() {
    let config = SessionConfig::default().fusion;
    let small = Covariance::from_matrix(&nalgebra::DMatrix::from_row_slice(
        2,
        2,
        &[4.0, 0.0, 0.0, 9.0],
    ));
    // Three legs of equal confidence: w = 1/3, n = 3.
    let points = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(30.0, 0.0, 0.0),
        Point3::new(0.0, 60.0, 0.0),
    ];
    let fused = Point3::new(10.0, 20.0, 0.0);
    let legs: Vec<LegContribution<'_>> = points
        .iter()
        .map(|p| LegContribution {
            estimate: p,
            confidence: 0.5,
            covariance: Some(&small),
        })
        .collect();
    let c = fused_covariance(&config, &legs, &fused, 2, ELLIPSE_PROBABILITY)
        .unwrap()
        .to_matrix();
    // Scatter: Σ w²(x − x̄)(x − x̄)ᵀ = (1/9)·[[600, −600], [−600, 2400]]…
    let (sxx, sxy, syy) = (
        (100.0 + 400.0 + 100.0) / 9.0,
        (200.0 - 400.0 - 400.0) / 9.0,
        (400.0 + 400.0 + 1600.0) / 9.0,
    );
    // …times n/(n−1) = 1.5 and Hotelling's T²/χ² at n = 3: 2·(0.05^−2 − 1)/(−2 ln 0.05).
    let factor = 1.5 * 2.0 * (400.0 - 1.0) / (-2.0 * 0.05f64.ln());
    for (got, want) in [
        (c[(0, 0)], sxx * factor),
        (c[(0, 1)], sxy * factor),
        (c[(1, 1)], syy * factor),
    ] {
        assert!((got - want).abs() < 1e-9 * want.abs(), "{got} vs {want}");
    }
    // Legs that agree exactly keep the propagated Σ w² C = C/3.
    let same: Vec<LegContribution<'_>> = (0..3)
        .map(|_| LegContribution {
            estimate: &fused,
            confidence: 0.5,
            covariance: Some(&small),
        })
        .collect();
    let c = fused_covariance(&config, &same, &fused, 2, ELLIPSE_PROBABILITY)
        .unwrap()
        .to_matrix();
    assert!((c[(0, 0)] - 4.0 / 3.0).abs() < 1e-12 && (c[(1, 1)] - 3.0).abs() < 1e-12);
}

#[test]
fn contradictory_termination_and_far_away_samples_are_refused() {
    let mut config = SessionConfig::default();
    config.termination.max_legs = 4;
    config.termination.min_legs = 6;
    let e = Session::new(config, Point3::new(0.0, 0.0, 0.0), 1).unwrap_err();
    assert_eq!(e.field, "termination.min_legs");

    let mut session =
        Session::new(SessionConfig::default(), Point3::new(0.0, 0.0, 0.0), 1).unwrap();
    // Latitude/longitude-sized numbers mistaken for metres are fine (near the
    // origin); a sample 2 km beyond the 1250 m box (diagonal 1768 m) is not.
    let leg: Vec<Sample> = (0..5)
        .map(|k| Sample::new(Point3::new(2400.0 + 10.0 * k as f64, 0.0, 50.0), -60.0))
        .collect();
    match session.ingest_leg(&leg) {
        Err(LegError::FarOutsideRoi { index, limit_m, .. }) => {
            assert_eq!(index, 0);
            assert!((limit_m - 1250.0 * 2f64.sqrt()).abs() < 1e-9);
        }
        other => panic!("{other:?}"),
    }
    // One diagonal out is still a flight.
    let near: Vec<Sample> = (0..5)
        .map(|k| Sample::new(Point3::new(1500.0 + 10.0 * k as f64, 0.0, 50.0), -60.0))
        .collect();
    assert!(session.ingest_leg(&near).is_ok());
}

/// A square flight of half-side 200 m at 40 m around (300, 0): the UAV
/// stays 125 m or more inside the ROI's east edge (x = 625 m).
fn east_square(world: &mut World) -> Vec<Sample> {
    let corners = [
        (100.0, -200.0),
        (500.0, -200.0),
        (500.0, 200.0),
        (100.0, 200.0),
        (100.0, -200.0),
    ];
    corners
        .windows(2)
        .flat_map(|w| {
            world.fly_leg(
                &Point3::new(w[0].0, w[0].1, ALTITUDE_M),
                &Point3::new(w[1].0, w[1].1, ALTITUDE_M),
                10.0,
            )
        })
        .collect()
}

#[test]
fn an_estimate_on_the_roi_edge_is_refined_along_it() {
    // Noise-free, the source 75 m beyond the east edge: the best point of
    // the ROI lies on the edge; a brute-force scan along it (5 mm steps) is
    // the oracle. (Snapped to a grid node, the estimate was up to 13 m off.)
    let source = Point3::new(700.0, 60.0, 0.0);
    let mut truth = WorldConfig {
        source,
        ..WorldConfig::default()
    };
    truth.channel.shadowing_sigma_db = 0.0;
    let samples = east_square(&mut World::new(truth, 3));
    // The model cannot fit a source beyond the box: its residuals are a
    // smooth misfit, not shadowing to whiten (the oracle is the i.i.d. cost).
    let mut config = SessionConfig::default();
    config.batch.estimate_decorrelation = false;
    let r = estimate_batch(&samples, solver(&config), &[], &mut SeededRng::from_seed(3));
    assert!(
        config.roi.on_horizontal_edge(&r.estimate),
        "{:?}",
        r.estimate
    );
    assert_eq!(r.estimate.x_m, config.roi.x_max_m);
    let problem = rssi_core::batch::ProfiledMlProblem::new(&samples, &config.channel, 2, 0.0);
    use rssi_core::lm::ResidualModel as _;
    let best_y = (0..=250_000)
        .map(|k| -625.0 + 0.005 * k as f64)
        .min_by(|a, b| {
            problem
                .cost(&[config.roi.x_max_m, *a])
                .total_cmp(&problem.cost(&[config.roi.x_max_m, *b]))
        })
        .unwrap();
    assert!(
        (r.estimate.y_m - best_y).abs() < 0.01,
        "edge estimate y = {} m, brute force {best_y} m",
        r.estimate.y_m
    );

    // 20 m inside the edge with σ = 4 dB: the unconstrained optimum often
    // leaves the box; the estimate stays within twice the Cramér–Rao bound
    // (median over 100 flights).
    let source = Point3::new(605.0, 60.0, 0.0);
    let mut config = SessionConfig::default();
    config.channel.shadowing_sigma_db = 4.0;
    let (mut errors, mut bounds, mut on_edge) = (Vec::new(), Vec::new(), 0);
    for t in 0..100 {
        let mut truth = WorldConfig {
            source,
            ..WorldConfig::default()
        };
        truth.channel.shadowing_sigma_db = 4.0;
        let samples = east_square(&mut World::new(truth, 61_000 + t));
        let r = estimate_batch(&samples, solver(&config), &[], &mut SeededRng::from_seed(t));
        on_edge += usize::from(config.roi.on_horizontal_edge(&r.estimate));
        errors.push(r.estimate.horizontal_distance_m(&source));
        bounds.push(
            rssi_core::batch::cramer_rao_bound_m(&samples, &source, &config.channel, 2, None)
                .unwrap(),
        );
    }
    errors.sort_by(f64::total_cmp);
    bounds.sort_by(f64::total_cmp);
    let (median, crb) = (errors[50], bounds[50]);
    println!(
        "source 20 m inside the edge: median error {median:.1} m, CRB {crb:.1} m, on the edge in {on_edge}/100"
    );
    assert!(
        on_edge > 0,
        "the case never reaches the edge: it tests nothing"
    );
    assert!(median < 2.0 * crb, "median error {median} m, CRB {crb} m");
}

/// Median error, median estimated exponent scale and how often the scale
/// was used, over hovered flights in a world whose exponent is `scale` × the
/// configured one.
fn exponent_trials(scale: f64, config: &SessionConfig) -> (f64, f64, usize) {
    let (mut errors, mut scales, mut used) = (Vec::new(), Vec::new(), 0);
    for t in 0..TRIALS {
        let mut truth = WorldConfig {
            source: source_of(t),
            exponent_scale: scale,
            ..WorldConfig::default()
        };
        truth.channel.shadowing_sigma_db = 4.0;
        let mut w = World::new(truth, 71_000 + t);
        let samples = hover_flight(&mut w);
        let r = estimate_batch(&samples, solver(config), &[], &mut SeededRng::from_seed(t));
        errors.push(r.estimate.horizontal_distance_m(&truth.source));
        if let Some(e) = r.exponent {
            used += 1;
            scales.push(e.scale);
        }
    }
    errors.sort_by(f64::total_cmp);
    scales.sort_by(f64::total_cmp);
    let median_scale = scales.get(scales.len() / 2).copied().unwrap_or(1.0);
    (errors[errors.len() / 2], median_scale, used)
}

#[test]
fn an_exponent_prior_recovers_a_15_percent_exponent_error_from_hovers() {
    let mut fixed = SessionConfig::default();
    fixed.channel.shadowing_sigma_db = 4.0;
    let mut threshold = fixed;
    threshold.batch.estimate_exponent = true;
    let mut prior = threshold;
    prior.batch.exponent_prior_std = Some(0.2);
    let mut results = Vec::new();
    for scale in [1.15, 1.0] {
        let f = exponent_trials(scale, &fixed);
        let th = exponent_trials(scale, &threshold);
        let p = exponent_trials(scale, &prior);
        println!(
            "exponent ×{scale}: median error fixed {:.1} m; threshold rule {:.1} m (scale {:.3}, used {}/{TRIALS}); prior 0.2 {:.1} m (scale {:.3}, used {}/{TRIALS})",
            f.0, th.0, th.1, th.2, p.0, p.1, p.2
        );
        results.push((f, th, p));
    }
    // Measured: ×1.15: fixed 9.3 m, threshold rule 9.3 m (never engages),
    // prior 8.6 m with a median scale of 1.117; ×1.0: 9.3, 9.3 and 9.9 m.
    let (f, th, p) = results[0];
    assert_eq!(th.2, 0, "the threshold rule now engages: re-measure");
    assert_eq!(p.2, TRIALS as usize, "the prior always estimates the scale");
    assert!(
        p.1 > 1.08 && p.1 < 1.2,
        "median scale {} for a 1.15 exponent",
        p.1
    );
    assert!(
        p.0 < f.0,
        "prior {} m is no better than fixed {} m",
        p.0,
        f.0
    );
    let (f, _, p) = results[1];
    assert!(
        (p.1 - 1.0).abs() < 0.02,
        "median scale {} for the right exponent",
        p.1
    );
    assert!(
        p.0 < 1.1 * f.0,
        "prior {} m against fixed {} m on the right exponent",
        p.0,
        f.0
    );
}
