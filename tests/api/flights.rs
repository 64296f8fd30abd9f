//! Seeded closed-loop flights over HTTP: the statistics of the core's
//! closed-loop test (`tests/core_statistics.rs`), bit-identity with the
//! in-process flights, and concurrent UAVs that do not interfere.

use std::sync::Arc;
use std::time::Instant;

use rssi_core::config::EstimatorKind;
use rssi_core::geometry::{ErrorEllipse, Point3};
use rssi_core::session::{LegOutcome, SessionStatus};
use rssi_locator::cli::fly::{FlightResult, FlightSpec, RetryPolicy, fly};
use rssi_locator::service::ServiceConfig;
use rssi_locator::simulation::{FlightRecord, ShadowingModel, Trial};
use rssi_locator::storage::{SessionStore, SqliteStore};
use rssi_locator::wire::{EstimatorDto, LegOutcomeView, SessionCreate, SessionStatusDto};
use tokio::task::JoinSet;

use crate::support::{
    TempDir, TestApp, counter, next_leg, point, spawn_app, spawn_app_on, spawn_app_with,
};

#[path = "../common/trial_flight.rs"]
mod trial_flight;

#[path = "../common/statistics.rs"]
mod statistics;

use statistics::{FLIGHTS, FlightEnd, SEED, Stats, bounds};

/// σ of the flights over HTTP (a row of the core's statistics).
const SIGMA_DB: f64 = 2.0;
/// Flights in the air at once.
const CONCURRENT_FLIGHTS: usize = 6;

/// The in-process flight of trial `t`, flown by the very function of
/// `tests/core_statistics.rs` (not through `FlightSpec`, so that a mapping
/// slip in the CLI's spec would show up as a mismatch).
fn core_flight(estimator: EstimatorKind, t: u64) -> (Trial, FlightRecord) {
    statistics::flight(estimator, SIGMA_DB, ShadowingModel::Iid, t)
}

fn kind(e: EstimatorDto) -> EstimatorKind {
    match e {
        EstimatorDto::Progressive => EstimatorKind::Progressive,
        EstimatorDto::BatchMl => EstimatorKind::BatchMl,
        EstimatorDto::WeightedCentroid => EstimatorKind::WeightedCentroid,
        EstimatorDto::Trilateration => EstimatorKind::Trilateration,
    }
}

fn status(s: SessionStatus) -> SessionStatusDto {
    match s {
        SessionStatus::Active => SessionStatusDto::Active,
        SessionStatus::Converged => SessionStatusDto::Converged,
        SessionStatus::Terminated => SessionStatusDto::Terminated,
    }
}

/// Every number the HTTP answer shares with the core outcome, bit for bit.
fn assert_same_outcome(http: &LegOutcomeView, core: &LegOutcome, what: &str) {
    let bits =
        |p: &rssi_locator::wire::Position| [p.x_m.to_bits(), p.y_m.to_bits(), p.z_m.to_bits()];
    let core_bits = |p: &Point3| [p.x_m.to_bits(), p.y_m.to_bits(), p.z_m.to_bits()];
    assert_eq!(http.sequence, core.leg_number as u64, "{what}");
    assert_eq!(
        bits(&http.estimate.position),
        core_bits(&core.estimate),
        "{what}: estimate"
    );
    assert_eq!(
        bits(&http.leg_estimate.position),
        core_bits(&core.leg.estimate),
        "{what}: leg estimate"
    );
    assert_eq!(
        http.leg_estimate.confidence.to_bits(),
        core.leg_confidence.to_bits(),
        "{what}: leg confidence"
    );
    assert_eq!(
        http.estimate.confidence.to_bits(),
        core.estimate_confidence.to_bits(),
        "{what}: estimate confidence"
    );
    let http_cov: Option<Vec<u64>> = http
        .estimate
        .covariance
        .as_ref()
        .map(|c| c.matrix_m2.iter().flatten().map(|v| v.to_bits()).collect());
    let core_cov: Option<Vec<u64>> = core
        .covariance
        .as_ref()
        .map(|c| c.values_m2.iter().map(|v| v.to_bits()).collect());
    assert_eq!(http_cov, core_cov, "{what}: covariance");
    assert_eq!(
        http.estimate
            .error_ellipse
            .map(|e| e.semi_major_m.to_bits()),
        core.error_ellipse.map(|e| e.semi_major_m.to_bits()),
        "{what}: ellipse"
    );
    assert_eq!(
        http.next_waypoint.as_ref().map(bits),
        core.next_waypoint.as_ref().map(core_bits),
        "{what}: next waypoint"
    );
    assert_eq!(http.status, status(core.status), "{what}: status");
}

fn assert_same_flight(http: &FlightResult, core: &FlightRecord, what: &str) {
    assert_eq!(http.outcomes.len(), core.outcomes.len(), "{what}: legs");
    for (h, c) in http.outcomes.iter().zip(&core.outcomes) {
        assert_same_outcome(h, c, &format!("{what} leg {}", c.leg_number));
    }
    assert_eq!(http.status, status(core.status), "{what}: final status");
}

/// Fly `trials` over HTTP, at most `CONCURRENT_FLIGHTS` at once.
async fn fly_many(
    app: &TestApp,
    estimator: EstimatorDto,
    trials: &[u64],
) -> Vec<(u64, FlightResult)> {
    let gate = Arc::new(tokio::sync::Semaphore::new(CONCURRENT_FLIGHTS));
    let mut set = JoinSet::new();
    for &t in trials {
        let api = app.api.clone();
        let gate = Arc::clone(&gate);
        set.spawn(async move {
            let _permit = gate.acquire_owned().await.unwrap();
            let spec = FlightSpec::trial(SEED, t, estimator, SIGMA_DB);
            let result = fly(&api, &spec, RetryPolicy::default(), |_, _| {})
                .await
                .unwrap_or_else(|e| panic!("flight {t} failed: {e}"));
            (t, result)
        });
    }
    let mut out = Vec::new();
    while let Some(r) = set.join_next().await {
        out.push(r.unwrap());
    }
    out.sort_by_key(|(t, _)| *t);
    out
}

/// How a flight over HTTP ended: its final error, whether its final 95 %
/// ellipse holds the source, its legs.
fn http_end(spec: &FlightSpec, flight: &FlightResult) -> FlightEnd {
    let last = flight.outcomes.last().unwrap();
    let estimate = point(&last.estimate.position);
    FlightEnd {
        error_m: flight.final_error_m.unwrap(),
        covered: last.estimate.error_ellipse.is_some_and(|e| {
            ErrorEllipse {
                probability: e.probability,
                semi_major_m: e.semi_major_m,
                semi_minor_m: e.semi_minor_m,
                orientation_deg: e.orientation_deg,
            }
            .contains(&estimate, &spec.source)
        }),
        legs: flight.outcomes.len(),
    }
}

/// The flights of the core's statistics over HTTP: every one equals its
/// in-process flight bit for bit, so their figures are the core's, and the
/// core's bounds (one set, tests/common/statistics.rs) hold for them.
async fn closed_loop_over_http(estimator: EstimatorDto) -> Stats {
    let app = spawn_app().await;
    let started = Instant::now();
    let trials: Vec<u64> = (0..FLIGHTS).collect();
    let flights = fly_many(&app, estimator, &trials).await;
    let legs: usize = flights.iter().map(|(_, f)| f.outcomes.len()).sum();
    println!(
        "HTTP {} σ={SIGMA_DB} dB, {FLIGHTS} flights ({legs} legs) in {:.1} s",
        estimator.as_str(),
        started.elapsed().as_secs_f64(),
    );
    let (ends, centre): (Vec<FlightEnd>, Vec<FlightEnd>) = flights
        .iter()
        .map(|(t, flight)| {
            let spec = FlightSpec::trial(SEED, *t, estimator, SIGMA_DB);
            let (trial, core) = core_flight(kind(estimator), *t);
            let what = format!("{} trial {t}", estimator.as_str());
            assert_same_flight(flight, &core, &what);
            let end = http_end(&spec, flight);
            assert_eq!(end, FlightEnd::of(&trial, &core), "{what}");
            (end, FlightEnd::roi_centre(&trial.source))
        })
        .unzip();
    let stats = Stats::of(&ends);
    bounds(kind(estimator), SIGMA_DB, ShadowingModel::Iid).assert_holds(
        &format!(
            "HTTP {} σ={SIGMA_DB} dB, {FLIGHTS} flights",
            estimator.as_str()
        ),
        &stats,
        &Stats::of(&centre),
    );
    stats
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn batch_ml_flights_over_http_localise_like_the_core() {
    let s = closed_loop_over_http(EstimatorDto::BatchMl).await;
    assert!(s.success >= 0.95, "success {:.1} %", 100.0 * s.success);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn progressive_flights_over_http_localise_like_the_core() {
    closed_loop_over_http(EstimatorDto::Progressive).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_uavs_do_not_interfere() {
    let app = spawn_app().await;
    // Six UAVs (trials 100..106, both estimators) in the air at once ...
    let trials: Vec<u64> = (100..106).collect();
    let mut set = JoinSet::new();
    for (k, &t) in trials.iter().enumerate() {
        let api = app.api.clone();
        let estimator = if k % 2 == 0 {
            EstimatorDto::BatchMl
        } else {
            EstimatorDto::Progressive
        };
        set.spawn(async move {
            let spec = FlightSpec::trial(SEED, t, estimator, SIGMA_DB);
            let r = fly(&api, &spec, RetryPolicy::default(), |_, _| {})
                .await
                .unwrap();
            (t, estimator, r)
        });
    }
    let mut together = Vec::new();
    while let Some(r) = set.join_next().await {
        together.push(r.unwrap());
    }
    assert_eq!(together.len(), trials.len());
    // ... answer exactly what each flight answers alone, over HTTP and in-process.
    let alone_app = spawn_app().await;
    for (t, estimator, flight) in &together {
        let spec = FlightSpec::trial(SEED, *t, *estimator, SIGMA_DB);
        let alone = fly(&alone_app.api, &spec, RetryPolicy::default(), |_, _| {})
            .await
            .unwrap();
        assert_eq!(flight.outcomes.len(), alone.outcomes.len(), "trial {t}");
        for (a, b) in flight.outcomes.iter().zip(&alone.outcomes) {
            assert_eq!(a.estimate, b.estimate, "trial {t} leg {}", a.sequence);
            assert_eq!(
                a.next_waypoint, b.next_waypoint,
                "trial {t} leg {}",
                a.sequence
            );
        }
        let (_, core) = core_flight(kind(*estimator), *t);
        assert_same_flight(flight, &core, &format!("concurrent trial {t}"));
        // The store holds each session's own legs.
        let legs = app.api.list_legs(&flight.session.id).await.unwrap();
        assert_eq!(legs.items.len(), flight.outcomes.len());
        assert_eq!(
            legs.items.last().map(|l| &l.estimate),
            flight.outcomes.last().map(|o| &o.estimate)
        );
    }
}

/// On SQLite a session is read back from the file for every leg, without
/// the batch grid sums; the service keeps them in memory between legs. The
/// flights are the in-process ones bit for bit with the cache and without it,
/// and every leg after a flight's first finds its sums.
#[tokio::test]
async fn batch_flights_on_sqlite_keep_their_grid_sums_and_equal_the_in_process_ones() {
    let trials: Vec<u64> = (0..3).collect();
    for sessions_kept in [
        rssi_locator::service::grid_caches::DEFAULT_GRID_CACHE_SESSIONS,
        0,
    ] {
        let dir = TempDir::new("grid-cache");
        let store: Arc<dyn SessionStore> =
            Arc::new(SqliteStore::connect(&dir.sqlite_url()).await.unwrap());
        let config = ServiceConfig {
            grid_cache_sessions: sessions_kept,
            ..ServiceConfig::default()
        };
        let app = spawn_app_on(config, store).await;
        let flights = fly_many(&app, EstimatorDto::BatchMl, &trials).await;
        let mut legs = 0u64;
        for (t, flight) in &flights {
            let (_, core) = core_flight(EstimatorKind::BatchMl, *t);
            assert_same_flight(
                flight,
                &core,
                &format!("sqlite, {sessions_kept} kept, trial {t}"),
            );
            legs += flight.outcomes.len() as u64;
        }
        let metrics = app.get("/metrics").await.text().await.unwrap();
        let hits = counter(
            &metrics,
            "rssi_locator_grid_cache_lookups_total{result=\"hit\"}",
        );
        let misses = counter(
            &metrics,
            "rssi_locator_grid_cache_lookups_total{result=\"miss\"}",
        );
        assert_eq!(hits + misses, legs);
        if sessions_kept > 0 {
            assert_eq!(
                misses,
                trials.len() as u64,
                "one miss per flight, its first leg"
            );
        } else {
            assert_eq!(hits, 0);
        }
    }
}

/// Sessions of the other estimators have no grid sums and take no cache
/// slot: with room for one session, a batch session keeps its sums while a
/// progressive session flies in between.
#[tokio::test]
async fn only_batch_sessions_take_a_grid_cache_slot() {
    let app = spawn_app_with(ServiceConfig {
        grid_cache_sessions: 1,
        ..ServiceConfig::default()
    })
    .await;
    let source = Point3::new(150.0, -100.0, 0.0);
    let session = |uav: &str, estimator| {
        let mut req = SessionCreate::new(uav, -200.0, 250.0);
        req.estimator = estimator;
        req.seed = Some(5);
        req
    };
    let batch = app
        .create_session(&session("uav-batch", EstimatorDto::BatchMl))
        .await;
    let other = app
        .create_session(&session("uav-paper", EstimatorDto::Progressive))
        .await;
    for id in [&batch.id, &other.id, &batch.id] {
        let leg = next_leg(&app, id, source).await;
        app.api.post_leg(id, &leg).await.unwrap();
    }
    let metrics = app.get("/metrics").await.text().await.unwrap();
    let lookups = |result: &str| {
        counter(
            &metrics,
            &format!("rssi_locator_grid_cache_lookups_total{{result=\"{result}\"}}"),
        )
    };
    assert_eq!(lookups("miss"), 1, "the batch session's first leg");
    assert_eq!(lookups("hit"), 1, "its second leg found its sums");
}
