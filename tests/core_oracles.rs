//! Oracle tests of the numerical core: exact recovery from noise-free data,
//! analytic Jacobians against finite differences, replay from a seed, and
//! each invalid-leg error.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/batch_solver.rs"]
mod batch_solver;

use nalgebra::DMatrix;
use rssi_core::batch::{ProfiledMlProblem, cramer_rao_bound_m, estimate_batch, ml_covariance};
use rssi_core::config::{ChannelConfig, EstimatorKind, GlobalStart, SessionConfig};
use rssi_core::geometry::{Point3, RegionOfInterest, Sample, leg_positions};
use rssi_core::information::{FisherInformation, PlainFitCovariance};
use rssi_core::leg::{DistanceRatioProblem, LegSolverConfig, estimate_leg, mirror_across_track};
use rssi_core::lm::{ResidualModel, numerical_jacobian};
use rssi_core::rng::SeededRng;
use rssi_core::session::{LegError, Session, SessionStatus};
use rssi_locator::simulation::{World, WorldConfig, fly_closed_loop};

use batch_solver::solver;

const P_DBM: f64 = -20.0;

fn noise_free(source: &Point3, positions: &[Point3]) -> Vec<Sample> {
    let ch = ChannelConfig::default();
    positions
        .iter()
        .map(|p| Sample::new(*p, ch.mean_rssi_dbm(P_DBM, source, p)))
        .collect()
}

fn straight_leg(from: (f64, f64), to: (f64, f64), altitude: f64) -> Vec<Point3> {
    leg_positions(
        &Point3::new(from.0, from.1, altitude),
        &Point3::new(to.0, to.1, altitude),
        10.0,
    )
}

fn leg_config(config: &SessionConfig) -> LegSolverConfig<'_> {
    LegSolverConfig::from_session(config)
}

#[test]
fn one_straight_leg_recovers_the_source_up_to_its_mirror_image() {
    let config = SessionConfig::default();
    let mut rng = SeededRng::from_seed(1);
    for (i, source) in [
        Point3::new(40.0, 90.0, 0.0),
        Point3::new(-30.0, -60.0, 0.0),
        Point3::new(120.0, 45.0, 0.0),
    ]
    .iter()
    .enumerate()
    {
        let samples = noise_free(source, &straight_leg((0.0, 0.0), (100.0, 0.0), 100.0));
        let est = estimate_leg(&samples, leg_config(&config), None, &mut rng);
        let mirror = mirror_across_track(&samples, source).unwrap();
        let err = est
            .estimate
            .distance_m(source)
            .min(est.estimate.distance_m(&mirror));
        assert!(
            err < 0.01,
            "case {i}: estimate {:?}, source {source:?}, error {err}",
            est.estimate
        );
        assert!(
            est.mirror_ambiguous,
            "a straight level leg is mirror-ambiguous"
        );
        assert!(!est.ambiguity_resolved, "no prior on the first leg");
    }
}

#[test]
fn the_prior_settles_the_mirror_ambiguity() {
    let config = SessionConfig::default();
    let source = Point3::new(40.0, 90.0, 0.0);
    let samples = noise_free(&source, &straight_leg((0.0, 0.0), (100.0, 0.0), 100.0));
    for seed in 0..5 {
        let mut rng = SeededRng::from_seed(seed);
        let prior = Point3::new(0.0, 200.0, 0.0);
        let est = estimate_leg(&samples, leg_config(&config), Some(&prior), &mut rng);
        assert!(est.ambiguity_resolved);
        assert!(
            est.estimate.distance_m(&source) < 0.01,
            "{:?}",
            est.estimate
        );
        let prior_south = Point3::new(0.0, -200.0, 0.0);
        let est = estimate_leg(&samples, leg_config(&config), Some(&prior_south), &mut rng);
        assert!((est.estimate.y_m + 90.0).abs() < 0.01, "{:?}", est.estimate);
    }
}

#[test]
fn a_bent_trajectory_recovers_the_source_exactly() {
    let config = SessionConfig::default();
    let source = Point3::new(-140.0, 75.0, 0.0);
    let mut positions = straight_leg((0.0, 0.0), (100.0, 0.0), 100.0);
    positions.extend(
        straight_leg((100.0, 0.0), (100.0, 100.0), 100.0)
            .into_iter()
            .skip(1),
    );
    let samples = noise_free(&source, &positions);
    let mut rng = SeededRng::from_seed(2);
    let leg = estimate_leg(&samples, leg_config(&config), None, &mut rng);
    assert!(
        leg.estimate.distance_m(&source) < 0.01,
        "per-leg on bent path: {:?}",
        leg.estimate
    );
    assert!(!leg.mirror_ambiguous);
    for start in [GlobalStart::GridMultistart, GlobalStart::Pso] {
        let mut c = config;
        c.batch.global_start = start;
        let b = estimate_batch(&samples, solver(&c), &[], &mut rng);
        assert!(
            b.estimate.distance_m(&source) < 0.01,
            "batch {start:?}: {:?}",
            b.estimate
        );
        assert!(
            (b.power_dbm - P_DBM).abs() < 1e-6,
            "profiled power {}",
            b.power_dbm
        );
        assert!(b.cost < 1e-12);
    }
}

#[test]
fn three_d_search_recovers_an_elevated_source() {
    let mut config = SessionConfig::default();
    config.roi = RegionOfInterest {
        z_min_m: 0.0,
        z_max_m: 60.0,
        ..config.roi
    };
    let source = Point3::new(60.0, -40.0, 35.0);
    let mut positions = Vec::new();
    // Two altitudes and a turn make height observable.
    positions.extend(straight_leg((-100.0, 0.0), (100.0, 0.0), 80.0));
    positions.extend(straight_leg((100.0, 0.0), (100.0, -150.0), 120.0));
    positions.extend(straight_leg((100.0, -150.0), (-50.0, -150.0), 100.0));
    let samples = noise_free(&source, &positions);
    let mut rng = SeededRng::from_seed(3);
    let b = estimate_batch(&samples, solver(&config), &[], &mut rng);
    assert!(b.estimate.distance_m(&source) < 0.01, "{:?}", b.estimate);
}

/// `noise_free` samples with N(0, 2 dB) shadowing drawn from `rng`.
fn noisy(source: &Point3, positions: &[Point3], rng: &mut SeededRng) -> Vec<Sample> {
    let mut samples = noise_free(source, positions);
    for s in samples.iter_mut() {
        s.rssi_dbm += rng.normal(0.0, 2.0);
    }
    samples
}

/// The analytic Jacobian of `problem` at `x` equals central differences of `step`.
fn assert_jacobian_exact(problem: &impl ResidualModel, x: &[f64], step: f64, what: &str) {
    let analytic = problem.jacobian(x);
    let numeric = numerical_jacobian(problem, x, step);
    let scale = analytic.amax().max(1e-12);
    assert!(
        (analytic - numeric).amax() / scale < 1e-6,
        "{what} at {x:?}"
    );
}

/// A ground point uniform in `[-half_m, half_m]²`.
fn ground_point(rng: &mut SeededRng, half_m: f64) -> Point3 {
    Point3::new(
        rng.uniform_in(-half_m, half_m),
        rng.uniform_in(-half_m, half_m),
        0.0,
    )
}

/// A point uniform in `[-400, 400]^dims`.
fn random_point(rng: &mut SeededRng, dims: usize) -> Vec<f64> {
    (0..dims).map(|_| rng.uniform_in(-400.0, 400.0)).collect()
}

#[test]
fn ratio_jacobian_matches_central_differences() {
    let mut rng = SeededRng::from_seed(4);
    for dims in [2, 3] {
        for _ in 0..50 {
            let source = ground_point(&mut rng, 500.0);
            let a = (rng.uniform_in(-300.0, 300.0), rng.uniform_in(-300.0, 300.0));
            let h = rng.uniform_in(30.0, 150.0);
            let s = noisy(
                &source,
                &straight_leg(a, (a.0 + 70.0, a.1 + 70.0), h),
                &mut rng,
            );
            let problem =
                DistanceRatioProblem::new(&s, ChannelConfig::default().kappa_db(h), dims, 0.0);
            let x = random_point(&mut rng, dims);
            assert_jacobian_exact(&problem, &x, 1e-4, &format!("dims {dims}"));
        }
    }
}

#[test]
fn profiled_ml_jacobian_matches_central_differences() {
    let mut rng = SeededRng::from_seed(5);
    for dims in [2, 3] {
        for _ in 0..50 {
            let source = ground_point(&mut rng, 500.0);
            let mut positions =
                straight_leg((-50.0, 0.0), (50.0, 0.0), rng.uniform_in(50.0, 120.0));
            positions.extend(straight_leg(
                (50.0, 0.0),
                (50.0, 100.0),
                rng.uniform_in(50.0, 120.0),
            ));
            let s = noisy(&source, &positions, &mut rng);
            let problem = ProfiledMlProblem::new(&s, &ChannelConfig::default(), dims, 0.0);
            let x = random_point(&mut rng, dims);
            assert_jacobian_exact(&problem, &x, 1e-4, &format!("dims {dims}"));
        }
    }
}

/// With censored samples (some hinges active, some not) and whitening, the
/// Jacobian is exact wherever the active set is the same within the step.
#[test]
fn censored_whitened_profiled_ml_jacobian_matches_central_differences() {
    let mut rng = SeededRng::from_seed(8);
    let step = 1e-4;
    let zero_pattern =
        |r: &nalgebra::DVector<f64>| -> Vec<bool> { r.iter().map(|v| *v == 0.0).collect() };
    let mut mixed_points = 0;
    for _ in 0..60 {
        let source = ground_point(&mut rng, 300.0);
        let mut positions = straight_leg((-150.0, 0.0), (150.0, 0.0), 100.0);
        positions.extend(straight_leg((150.0, 0.0), (150.0, 300.0), 100.0));
        let s = noisy(&source, &positions, &mut rng);
        let mut readings: Vec<f64> = s.iter().map(|x| x.rssi_dbm).collect();
        readings.sort_by(f64::total_cmp);
        let floor = readings[readings.len() / 3];
        let problem = ProfiledMlProblem::new(&s, &ChannelConfig::default(), 2, 0.0)
            .with_sensor_floor(Some(floor))
            .with_decorrelation(Some(rng.uniform_in(20.0, 80.0)));
        assert!(problem.censored_count() >= s.len() / 3);
        let x = [rng.uniform_in(-400.0, 400.0), rng.uniform_in(-400.0, 400.0)];
        let pattern = zero_pattern(&problem.residuals(&x));
        let stable = (0..2).all(|c| {
            [-step, step].iter().all(|h| {
                let mut y = x;
                y[c] += h;
                zero_pattern(&problem.residuals(&y)) == pattern
            })
        });
        let inactive = pattern.iter().filter(|z| **z).count();
        if !stable || inactive == 0 || inactive >= problem.censored_count() {
            continue;
        }
        mixed_points += 1;
        assert_jacobian_exact(&problem, &x, step, &format!("{inactive} inactive hinges"));
    }
    assert!(
        mixed_points >= 20,
        "only {mixed_points} points had some hinges active and some not"
    );
}

#[test]
fn ml_covariance_at_the_truth_equals_the_cramer_rao_bound() {
    // The profiled Jacobian is the Schur complement of the full (x, y, P) FIM.
    let ch = ChannelConfig::default();
    let source = Point3::new(30.0, 20.0, 0.0);
    let mut positions = straight_leg((-200.0, -200.0), (200.0, -200.0), 100.0);
    positions.extend(straight_leg((200.0, -200.0), (200.0, 200.0), 100.0));
    let samples = noise_free(&source, &positions);
    for decorrelation_m in [None, Some(40.0)] {
        let problem =
            ProfiledMlProblem::new(&samples, &ch, 2, 0.0).with_decorrelation(decorrelation_m);
        let cov =
            ml_covariance(&problem, &[source.x_m, source.y_m], ch.shadowing_sigma_db).unwrap();
        let crb = cramer_rao_bound_m(&samples, &source, &ch, 2, decorrelation_m).unwrap();
        assert!(
            (cov.horizontal_rms_m() - crb).abs() < 1e-9 * crb,
            "{decorrelation_m:?}: {} vs {crb}",
            cov.horizontal_rms_m()
        );
    }
}

/// `∂μ_k/∂(x, y, P)` of each sample at 100 m altitude: the rows of `G`.
fn mean_gradients(ch: &ChannelConfig, source: &Point3, positions: &[Point3]) -> DMatrix<f64> {
    let kappa = ch.kappa_db(100.0);
    DMatrix::from_fn(positions.len(), 3, |k, c| {
        let p = positions[k];
        let d2 = source.distance_m(&p).powi(2);
        match c {
            0 => -kappa / std::f64::consts::LN_10 * (source.x_m - p.x_m) / d2,
            1 => -kappa / std::f64::consts::LN_10 * (source.y_m - p.y_m) / d2,
            _ => 1.0,
        }
    })
}

/// The path length flown up to each position, m.
fn path_lengths_m(positions: &[Point3]) -> Vec<f64> {
    let mut path_m = vec![0.0; positions.len()];
    for k in 1..positions.len() {
        path_m[k] = path_m[k - 1] + positions[k].distance_m(&positions[k - 1]);
    }
    path_m
}

/// The whitened bound against its closed form `GᵀΣ⁻¹G` with the dense
/// Gudmundson covariance `Σ_ij = σ²·exp(−(path length from i to j)/d_c)`,
/// which is what AR(1) along the flight means; and correlation costs
/// information (the bound is larger than the i.i.d. one).
#[test]
fn correlated_cramer_rao_bound_equals_the_dense_covariance_form() {
    let ch = ChannelConfig::default();
    let source = Point3::new(30.0, 20.0, 0.0);
    let mut positions = straight_leg((-200.0, -200.0), (200.0, -200.0), 100.0);
    positions.extend(straight_leg((200.0, -190.0), (200.0, 200.0), 100.0));
    let samples = noise_free(&source, &positions);
    let decorrelation_m = 60.0;
    let n = samples.len();
    let path_m = path_lengths_m(&positions);
    let sigma2 = ch.shadowing_sigma_db.powi(2);
    let cov = DMatrix::from_fn(n, n, |i, j| {
        sigma2 * (-(path_m[i] - path_m[j]).abs() / decorrelation_m).exp()
    });
    let g = mean_gradients(&ch, &source, &positions);
    let fim = g.transpose() * cov.try_inverse().unwrap() * &g;
    let inv = fim.try_inverse().unwrap();
    let dense = (inv[(0, 0)] + inv[(1, 1)]).sqrt();
    let whitened = cramer_rao_bound_m(&samples, &source, &ch, 2, Some(decorrelation_m)).unwrap();
    assert!(
        (whitened - dense).abs() < 1e-6 * dense,
        "{whitened} vs {dense}"
    );
    let iid = cramer_rao_bound_m(&samples, &source, &ch, 2, None).unwrap();
    assert!(whitened > 1.5 * iid, "{whitened} vs i.i.d. {iid}");
}

fn flight(
    estimator: EstimatorKind,
    seed: u64,
) -> (Session, rssi_locator::simulation::FlightRecord) {
    let config = SessionConfig {
        estimator,
        ..SessionConfig::default()
    };
    let mut session = Session::new(config, Point3::new(-300.0, 250.0, 0.0), seed).unwrap();
    let world = WorldConfig {
        source: Point3::new(150.0, -120.0, 0.0),
        ..WorldConfig::default()
    };
    let mut w = World::new(world, seed ^ 0xABCD);
    let record = fly_closed_loop(&mut session, &mut w).unwrap();
    (session, record)
}

#[test]
fn a_session_replays_bit_for_bit_from_its_seed() {
    for estimator in [
        EstimatorKind::Progressive,
        EstimatorKind::BatchMl,
        EstimatorKind::WeightedCentroid,
        EstimatorKind::Trilateration,
    ] {
        let (a, ra) = flight(estimator, 77);
        let (b, rb) = flight(estimator, 77);
        assert_eq!(ra, rb, "{estimator:?}");
        assert_eq!(a, b);
        // Bitwise, not only PartialEq on floats:
        let ea = ra.final_estimate.unwrap();
        let eb = rb.final_estimate.unwrap();
        assert_eq!(ea.x_m.to_bits(), eb.x_m.to_bits());
        let (_, rc) = flight(estimator, 78);
        assert_ne!(
            ra.outcomes, rc.outcomes,
            "another seed flies another flight"
        );
    }
}

#[test]
fn a_session_resumed_from_a_clone_continues_identically() {
    let (_, full) = flight(EstimatorKind::Progressive, 5);
    // Re-ingest the same legs into a fresh session, cloning half way.
    let config = SessionConfig {
        estimator: EstimatorKind::Progressive,
        ..SessionConfig::default()
    };
    let mut s = Session::new(config, Point3::new(-300.0, 250.0, 0.0), 5).unwrap();
    let half = full.legs.len() / 2;
    for leg in &full.legs[..half] {
        s.ingest_leg(leg).unwrap();
    }
    let mut resumed = s.clone();
    for (i, leg) in full.legs[half..].iter().enumerate() {
        let o = resumed.ingest_leg(leg).unwrap();
        assert_eq!(o, full.outcomes[half + i]);
    }
}

/// The batch solver keeps grid sums between legs (`GridCache`); a session
/// restored from JSON has none and rebuilds them. Both must give the same
/// outcomes bit for bit, with i.i.d. and whitened residuals, in 2-D and 3-D.
#[test]
fn a_batch_session_restored_from_json_after_every_leg_continues_bit_identically() {
    let mut whitened = SessionConfig::default();
    whitened.batch.decorrelation_m = Some(50.0);
    let mut three_d = SessionConfig::default();
    three_d.roi = RegionOfInterest {
        z_min_m: 0.0,
        z_max_m: 60.0,
        ..three_d.roi
    };
    three_d.batch.grid_points_per_axis = 18;
    for (name, config) in [
        ("i.i.d.", SessionConfig::default()),
        ("whitened", whitened),
        ("3-D", three_d),
    ] {
        let start = Point3::new(-300.0, 250.0, 0.0);
        let mut kept = Session::new(config, start, 9).unwrap();
        let mut w = World::new(
            WorldConfig {
                source: Point3::new(150.0, -120.0, 20.0),
                ..WorldConfig::default()
            },
            9,
        );
        let record = fly_closed_loop(&mut kept, &mut w).unwrap();
        assert!(record.legs.len() >= 5, "{name}: {} legs", record.legs.len());
        let mut restored = Session::new(config, start, 9).unwrap();
        for (i, leg) in record.legs.iter().enumerate() {
            let json = serde_json::to_string(&restored).unwrap();
            restored = serde_json::from_str(&json).unwrap();
            let o = restored.ingest_leg(leg).unwrap();
            assert_eq!(
                serde_json::to_string(&o).unwrap(),
                serde_json::to_string(&record.outcomes[i]).unwrap(),
                "{name}: leg {}",
                i + 1
            );
        }
    }
}

fn leg_at(n: usize) -> Vec<Sample> {
    let source = Point3::new(100.0, 100.0, 0.0);
    noise_free(
        &source,
        &straight_leg((0.0, 0.0), (10.0 * (n as f64 - 1.0), 0.0), 100.0),
    )
}

/// A predicate recognising the expected error of one invalid-leg case.
type ErrorCheck = fn(&LegError) -> bool;

#[test]
fn each_invalid_leg_is_rejected_and_leaves_the_session_unchanged() {
    let mut session =
        Session::new(SessionConfig::default(), Point3::new(0.0, 0.0, 0.0), 9).unwrap();
    let before = session.clone();
    let good = leg_at(11);
    let mut cases: Vec<(Vec<Sample>, ErrorCheck)> = Vec::new();
    cases.push((leg_at(2), |e| {
        matches!(e, LegError::TooFewSamples { got: 2, min: 3 })
    }));
    let mut nan = good.clone();
    nan[4].rssi_dbm = f64::NAN;
    cases.push((
        nan,
        |e| matches!(e, LegError::NonFinite { index: 4, field } if field == "rssi_dbm"),
    ));
    let mut inf = good.clone();
    inf[2].position.x_m = f64::INFINITY;
    cases.push((
        inf,
        |e| matches!(e, LegError::NonFinite { index: 2, field } if field == "position.x_m"),
    ));
    let one_point: Vec<Sample> = (0..5).map(|_| good[0]).collect();
    cases.push((one_point, |e| matches!(e, LegError::Degenerate { .. })));
    let mut ground = good.clone();
    ground[3].position.z_m = 0.0;
    cases.push((ground, |e| {
        matches!(e, LegError::AltitudeNotPositive { index: 3, .. })
    }));
    let mut loud = good.clone();
    loud[1].rssi_dbm = 500.0;
    cases.push((
        loud,
        |e| matches!(e, LegError::OutOfRange { index: 1, field, .. } if field == "rssi_dbm"),
    ));
    let mut far = good.clone();
    far[0].position.y_m = 1e9;
    cases.push((
        far,
        |e| matches!(e, LegError::OutOfRange { index: 0, field, .. } if field == "position.y_m"),
    ));
    for (i, (leg, check)) in cases.into_iter().enumerate() {
        let err = session.ingest_leg(&leg).unwrap_err();
        assert!(check(&err), "case {i}: {err:?}");
        assert_eq!(session, before, "case {i} changed the session");
    }
    session.ingest_leg(&good).unwrap();
    assert_eq!(session.outcomes().len(), 1);
}

#[test]
fn three_d_sessions_need_four_samples() {
    let mut config = SessionConfig::default();
    config.roi.z_max_m = 50.0;
    let mut session = Session::new(config, Point3::new(0.0, 0.0, 0.0), 1).unwrap();
    let err = session.ingest_leg(&leg_at(3)).unwrap_err();
    assert_eq!(err, LegError::TooFewSamples { got: 3, min: 4 });
}

#[test]
fn a_stopped_session_refuses_legs() {
    let mut config = SessionConfig::default();
    config.termination.set_max_legs(2);
    let mut session = Session::new(config, Point3::new(0.0, 0.0, 0.0), 1).unwrap();
    session.ingest_leg(&leg_at(11)).unwrap();
    let o = session.ingest_leg(&leg_at(11)).unwrap();
    assert_eq!(o.status, SessionStatus::Terminated);
    assert!(o.next_waypoint.is_none());
    let err = session.ingest_leg(&leg_at(11)).unwrap_err();
    assert_eq!(
        err,
        LegError::SessionClosed {
            status: SessionStatus::Terminated
        }
    );
}

#[test]
fn invalid_configurations_name_their_field() {
    let mut c = SessionConfig::default();
    c.planner.leg_length_m = -1.0;
    let e = Session::new(c, Point3::default(), 1).unwrap_err();
    assert_eq!(e.field, "planner.leg_length_m");
    let e = Session::new(SessionConfig::default(), Point3::new(5000.0, 0.0, 0.0), 1).unwrap_err();
    assert_eq!(e.field, "start");
    let mut c = SessionConfig::default();
    c.channel.shadowing_sigma_db = f64::NAN;
    assert_eq!(
        Session::new(c, Point3::default(), 1).unwrap_err().field,
        "channel.shadowing_sigma_db"
    );
}

/// With a white share `τ`, the planner's information (the Kalman filter's
/// innovations along the flight) against its closed form `GᵀΣ⁻¹G`,
/// `Σ_ij = σ²[τ δ_ij + (1 − τ)·exp(−(path length from i to j)/d_c)]`, and
/// not the AR(1) model's (which puts all the variance in the correlated part).
#[test]
fn the_information_with_a_nugget_equals_the_dense_covariance_form() {
    let ch = ChannelConfig::default();
    let source = Point3::new(30.0, 20.0, 0.0);
    let mut positions = straight_leg((-200.0, -200.0), (200.0, -200.0), 100.0);
    positions.extend(straight_leg((200.0, -190.0), (200.0, 200.0), 100.0));
    let (decorrelation_m, tau) = (60.0, 0.35);
    let n = positions.len();
    let path_m = path_lengths_m(&positions);
    let sigma2 = ch.shadowing_sigma_db.powi(2);
    let cov = DMatrix::from_fn(n, n, |i, j| {
        let white = if i == j { tau } else { 0.0 };
        sigma2 * (white + (1.0 - tau) * (-(path_m[i] - path_m[j]).abs() / decorrelation_m).exp())
    });
    let g = mean_gradients(&ch, &source, &positions);
    let fim = g.transpose() * cov.try_inverse().unwrap() * &g;
    let inv = fim.try_inverse().unwrap();
    let dense = inv[(0, 0)] + inv[(1, 1)];
    let variance = |tau: f64| {
        let mut information =
            FisherInformation::new(source, &ch, 2, Some(decorrelation_m)).with_nugget(tau);
        information.add(positions.iter().copied());
        information.horizontal_variance_m2().unwrap()
    };
    let filtered = variance(tau);
    assert!(
        (filtered - dense).abs() < 1e-6 * dense,
        "{filtered} vs {dense}"
    );
    let ar1 = variance(0.0);
    assert!(
        (filtered - ar1).abs() > 0.1 * ar1,
        "{filtered} vs AR(1) {ar1}"
    );
}

/// The plain fit's covariance under correlated shadowing (what the planner
/// scores legs by when the fit does not whiten) against its closed form
/// `σ² A⁻¹ B A⁻¹`, `A = GᵀG`, `B = GᵀCG`,
/// `C_ij = τ δ_ij + (1 − τ) exp(−|p_i − p_j|/d_c)` over every pair; a leg
/// scored with a table of correlations equals the leg added (and a table
/// that does not fit is made afresh rather than misread); the plain fit
/// is never more precise than the generalised least squares of the same
/// covariance (Gauss–Markov), and with an all-white share it is the i.i.d. bound.
#[test]
fn the_plain_fit_covariance_equals_its_dense_sandwich_form() {
    let ch = ChannelConfig::default();
    let source = Point3::new(30.0, 20.0, 0.0);
    let first = straight_leg((-200.0, -200.0), (200.0, -200.0), 100.0);
    let second = straight_leg((200.0, -190.0), (-100.0, 200.0), 100.0);
    let positions: Vec<Point3> = first.iter().chain(second.iter()).copied().collect();
    let n = positions.len();
    let sigma2 = ch.shadowing_sigma_db.powi(2);
    let g = mean_gradients(&ch, &source, &positions);
    let horizontal = |m: &DMatrix<f64>| m[(0, 0)] + m[(1, 1)];
    for (decorrelation_m, tau) in [(60.0, 0.35), (40.0, 0.01), (80.0, 1.0)] {
        let correlation = DMatrix::from_fn(n, n, |i, j| {
            let white = if i == j { tau } else { 0.0 };
            white + (1.0 - tau) * (-positions[i].distance_m(&positions[j]) / decorrelation_m).exp()
        });
        let a_inv = (g.transpose() * &g).try_inverse().unwrap();
        let sandwich = &a_inv * (g.transpose() * &correlation * &g) * &a_inv * sigma2;
        let dense = horizontal(&sandwich);
        let mut covariance = PlainFitCovariance::new(source, &ch, 2, decorrelation_m, tau);
        covariance.add(&first);
        let table = covariance.correlations(&second);
        let scored = covariance
            .horizontal_variance_with_m2(&second, &table)
            .unwrap();
        // A table that does not fit the leg is not trusted: it is made afresh.
        let short = covariance
            .horizontal_variance_with_m2(&second, &table[1..])
            .unwrap();
        assert_eq!(short.to_bits(), scored.to_bits());
        covariance.add(&second);
        let added = covariance.horizontal_variance_m2().unwrap();
        assert!((added - dense).abs() < 1e-9 * dense, "{added} vs {dense}");
        assert!((scored - added).abs() < 1e-9 * dense, "{scored} vs {added}");
        let gls = (g.transpose() * (correlation * sigma2).try_inverse().unwrap() * &g)
            .try_inverse()
            .unwrap();
        assert!(dense >= horizontal(&gls) * (1.0 - 1e-9), "{dense} vs GLS");
        let iid = horizontal(&(a_inv * sigma2));
        if tau == 1.0 {
            assert!((dense - iid).abs() < 1e-9 * iid, "{dense} vs i.i.d. {iid}");
        } else {
            assert!(dense > 1.5 * iid, "τ {tau}: {dense} vs i.i.d. {iid}");
        }
    }
}
