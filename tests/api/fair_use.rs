//! Fair use (issue 12): limits on samples per leg and per session, legs per
//! session and sessions per tenant, each a 4xx problem naming its flag; load
//! shedding in front of the solvers; a free solver given to the tenant that
//! used the least solver time; a timed-out solve cancelled so that its
//! permit is free at once. (The import size limit: `tests/api/export.rs`,
//! `an_import_over_the_limit_is_413`.)

use std::sync::Arc;
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use rssi_core::geometry::Point3;
use rssi_locator::service::metrics::Metrics;
use rssi_locator::service::solve::{PoolLoad, SolvePool};
use rssi_locator::service::{FairUse, ServiceConfig, ServiceError};
use rssi_locator::wire::problem::{Problem, ProblemCode};
use rssi_locator::wire::{SampleDto, SessionCreate};

use crate::support::{
    ProblemResponse, leg_between, next_leg, point, post_next_leg, spawn_app_with,
};

fn limited(fair_use: FairUse) -> ServiceConfig {
    ServiceConfig {
        fair_use,
        ..ServiceConfig::default()
    }
}

#[tokio::test]
async fn a_leg_over_the_sample_limit_is_422_naming_the_limit() {
    let app = spawn_app_with(limited(FairUse {
        max_samples_per_leg: 21,
        ..FairUse::default()
    }))
    .await;
    let s = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    let source = Point3::new(200.0, 150.0, 0.0);
    let mut leg = leg_between(1, point(&s.start), point(&s.first_waypoint), source, 7);
    assert_eq!(leg.samples.len(), 21, "the default leg is at the limit");
    let extra: SampleDto = leg.samples[20];
    leg.samples.push(extra);
    let path = format!("/v1/sessions/{}/legs", s.id);
    let r = app
        .post_json(&path, &serde_json::to_value(&leg).unwrap())
        .await;
    let p = ProblemResponse::from(r).await;
    let body = p.assert(422, "too_many_samples");
    assert_eq!(body["field"], "/samples");
    let detail = body["detail"].as_str().unwrap();
    assert!(
        detail.contains("--max-samples-per-leg") && detail.contains("22"),
        "{detail}"
    );
    leg.samples.pop();
    let r = app
        .post_json(&path, &serde_json::to_value(&leg).unwrap())
        .await;
    assert_eq!(r.status(), StatusCode::CREATED, "at the limit it is taken");
}

#[tokio::test]
async fn a_session_over_its_sample_total_is_422_naming_the_limit_and_so_is_its_import() {
    let source = Point3::new(200.0, 150.0, 0.0);
    // Two default legs of 21 samples fit in 50, a third does not.
    let app = spawn_app_with(limited(FairUse {
        max_samples_per_session: 50,
        ..FairUse::default()
    }))
    .await;
    let s = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    post_next_leg(&app, &s.id, source).await;
    let second = next_leg(&app, &s.id, source).await;
    let second = serde_json::to_value(&second).unwrap();
    let path = format!("/v1/sessions/{}/legs", s.id);
    assert_eq!(
        app.post_json(&path, &second).await.status(),
        StatusCode::CREATED
    );
    let third = next_leg(&app, &s.id, source).await;
    assert_eq!(third.samples.len(), 21);
    let r = app
        .post_json(&path, &serde_json::to_value(&third).unwrap())
        .await;
    let p = ProblemResponse::from(r).await;
    let body = p.assert(422, "too_many_samples");
    assert_eq!(body["field"], "/samples");
    let detail = body["detail"].as_str().unwrap();
    assert!(
        detail.contains("--max-samples-per-session")
            && detail.contains("42")
            && detail.contains("63"),
        "{detail}"
    );
    // A retry of a stored leg is still answered from the store.
    assert_eq!(app.post_json(&path, &second).await.status(), StatusCode::OK);
    let view = app.api.get_session(&s.id).await.unwrap();
    assert_eq!(view.next_sequence, 3, "nothing was stored");

    // Its export (42 samples) imports where 50 are allowed, not where 41 are.
    let doc: serde_json::Value = app.get_json(&format!("/v1/sessions/{}/export", s.id)).await;
    app.api.delete_session(&s.id).await.unwrap();
    let r = app.post_json("/v1/sessions/import", &doc).await;
    assert_eq!(r.status(), StatusCode::CREATED, "at the limit it is taken");
    let strict = spawn_app_with(limited(FairUse {
        max_samples_per_session: 41,
        ..FairUse::default()
    }))
    .await;
    let r = strict.post_json("/v1/sessions/import", &doc).await;
    let p = ProblemResponse::from(r).await;
    let body = p.assert(422, "too_many_samples");
    assert_eq!(body["field"], "/legs");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("--max-samples-per-session"),
        "{body}"
    );
    let list: serde_json::Value = strict.get("/v1/sessions").await.json().await.unwrap();
    assert_eq!(list["total"], 0, "nothing was imported");
}

#[tokio::test]
async fn a_session_asking_for_more_legs_than_the_limit_is_422_naming_it() {
    let app = spawn_app_with(limited(FairUse {
        max_legs_per_session: 40,
        ..FairUse::default()
    }))
    .await;
    let mut req = SessionCreate::new("uav-1", 0.0, 0.0);
    req.termination.max_legs = 41;
    let r = app
        .post_json("/v1/sessions", &serde_json::to_value(&req).unwrap())
        .await;
    let p = ProblemResponse::from(r).await;
    let body = p.assert(422, "invalid_config");
    assert_eq!(body["field"], "/termination/max_legs");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("--max-legs-per-session"),
        "{body}"
    );
    req.termination.max_legs = 40;
    app.create_session(&req).await;
}

#[tokio::test]
async fn a_tenant_at_its_session_quota_is_409_until_it_deletes_one() {
    let app = spawn_app_with(limited(FairUse {
        max_sessions_per_tenant: 2,
        ..FairUse::default()
    }))
    .await;
    let first = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    app.create_session(&SessionCreate::new("uav-2", 0.0, 0.0))
        .await;
    let third = serde_json::to_value(SessionCreate::new("uav-3", 0.0, 0.0)).unwrap();
    let p = ProblemResponse::from(app.post_json("/v1/sessions", &third).await).await;
    let body = p.assert(409, "quota_exceeded");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("--max-sessions-per-tenant"),
        "{body}"
    );
    let list: serde_json::Value = app.get("/v1/sessions").await.json().await.unwrap();
    assert_eq!(list["total"], 2, "nothing was stored");
    app.api.delete_session(&first.id).await.unwrap();
    let r = app.post_json("/v1/sessions", &third).await;
    assert_eq!(r.status(), StatusCode::CREATED);
}

fn code_of(result: Result<(), ServiceError>) -> Option<ProblemCode> {
    result.err().map(|e| Problem::from(e).code)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn solves_beyond_the_queue_are_shed_at_once_with_503_overloaded() {
    let metrics = Arc::new(Metrics::new());
    // One solver, one waiting place, each tenant up to both.
    let pool = SolvePool::new(1, Duration::from_secs(30), 1, 2, Arc::clone(&metrics));
    let (release, wait) = std::sync::mpsc::channel::<()>();
    let wait = Arc::new(std::sync::Mutex::new(wait));
    let blocked = |pool: SolvePool, wait: Arc<std::sync::Mutex<std::sync::mpsc::Receiver<()>>>| {
        tokio::spawn(async move {
            pool.run("a", "test", move || {
                let _ = wait.lock().unwrap().recv();
            })
            .await
        })
    };
    let running = blocked(pool.clone(), Arc::clone(&wait));
    let queued = blocked(pool.clone(), Arc::clone(&wait));
    tokio::time::sleep(Duration::from_millis(200)).await;
    let started = Instant::now();
    let shed = pool.run("b", "test", || ()).await;
    assert!(
        started.elapsed() < Duration::from_millis(100),
        "refused at once"
    );
    let problem = Problem::from(shed.unwrap_err());
    assert_eq!(problem.code, ProblemCode::Overloaded);
    assert_eq!(problem.status, 503);
    let response = axum::response::IntoResponse::into_response(problem);
    assert_eq!(response.headers()["retry-after"], "1");
    assert!(
        metrics
            .render(Default::default())
            .contains("rssi_locator_solves_shed_total 1")
    );
    release.send(()).unwrap();
    release.send(()).unwrap();
    assert!(running.await.unwrap().is_ok());
    assert!(queued.await.unwrap().is_ok());
    // Room again: a solve is admitted.
    assert_eq!(code_of(pool.run("b", "test", || ()).await), None);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_tenant_beyond_its_share_is_shed_while_another_is_admitted() {
    // One solver, room for four waiting, one place per tenant.
    let pool = SolvePool::new(1, Duration::from_secs(30), 4, 1, Arc::new(Metrics::new()));
    let (release, wait) = std::sync::mpsc::channel::<()>();
    let busy = {
        let pool = pool.clone();
        tokio::spawn(async move {
            pool.run("abuser", "test", move || {
                let _ = wait.recv();
            })
            .await
        })
    };
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(
        code_of(pool.run("abuser", "test", || ()).await),
        Some(ProblemCode::Overloaded),
        "the abuser's second solve is shed"
    );
    let other = {
        let pool = pool.clone();
        tokio::spawn(async move { pool.run("normal", "test", || 7).await })
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert!(!other.is_finished(), "waits for the one solver");
    release.send(()).unwrap();
    assert!(busy.await.unwrap().is_ok());
    assert_eq!(
        other.await.unwrap().unwrap(),
        7,
        "the other tenant was admitted"
    );
    assert_eq!(
        code_of(pool.run("abuser", "test", || ()).await),
        None,
        "its share is back"
    );
}

/// Poll `pool` until `holds`, at most 10 s.
async fn until_load(pool: &SolvePool, holds: impl Fn(PoolLoad) -> bool) {
    let started = Instant::now();
    while !holds(pool.load()) {
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "{:?}",
            pool.load()
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_free_solver_goes_to_the_tenant_that_used_the_least_not_the_first_to_queue() {
    // One solver (first come, first served would run `heavy` first).
    let pool = SolvePool::new(1, Duration::from_secs(30), 8, 0, Arc::new(Metrics::new()));
    pool.run("heavy", "test", || {
        std::thread::sleep(Duration::from_millis(100))
    })
    .await
    .unwrap();
    let (release, gate) = std::sync::mpsc::channel::<()>();
    let busy = {
        let pool = pool.clone();
        tokio::spawn(async move {
            pool.run("busy", "test", move || {
                let _ = gate.recv();
            })
            .await
        })
    };
    until_load(&pool, |l| l.running == 1).await;
    let order = Arc::new(std::sync::Mutex::new(Vec::new()));
    let queue = |tenant: &'static str| {
        let pool = pool.clone();
        let order = Arc::clone(&order);
        tokio::spawn(async move {
            pool.run(tenant, "test", move || order.lock().unwrap().push(tenant))
                .await
        })
    };
    let heavy = queue("heavy");
    until_load(&pool, |l| l.waiting == 1).await;
    let light = queue("light");
    until_load(&pool, |l| l.waiting == 2).await;
    release.send(()).unwrap();
    for h in [
        busy.await.unwrap(),
        heavy.await.unwrap(),
        light.await.unwrap(),
    ] {
        assert!(h.is_ok());
    }
    assert_eq!(*order.lock().unwrap(), ["light", "heavy"]);
    assert_eq!(pool.load(), PoolLoad::default(), "every place given back");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_timed_out_solve_is_cancelled_and_frees_its_permit_at_once() {
    let pool = SolvePool::new(
        1,
        Duration::from_millis(200),
        4,
        0,
        Arc::new(Metrics::new()),
    );
    // A solve that would never end unless cancelled (as the core's loops are).
    let stopped = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = Arc::clone(&stopped);
    let forever = pool.run("t", "test", move || {
        while !rssi_core::cancel::cancelled() {
            std::thread::sleep(Duration::from_millis(1));
        }
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
    });
    assert_eq!(code_of(forever.await), Some(ProblemCode::SolveTimeout));
    // The only permit is free again within moments, not never.
    let started = Instant::now();
    assert_eq!(code_of(pool.run("t", "test", || ()).await), None);
    assert!(
        started.elapsed() < Duration::from_millis(150),
        "the next solve waited {:?}",
        started.elapsed()
    );
    assert!(
        stopped.load(std::sync::atomic::Ordering::SeqCst),
        "the solve saw the flag"
    );
}

/// A `pso_lm` locate of `samples` with a swarm of 300 000 evaluations.
fn heavy_locate(samples: &[SampleDto]) -> serde_json::Value {
    serde_json::json!({
        "method": "pso_lm",
        "samples": samples,
        "solver": {"pso": {"particles": 300, "max_iterations": 1000, "stall_iterations": 1000}},
    })
}

async fn time_of(app: &crate::support::TestApp, body: &serde_json::Value) -> (u16, Duration) {
    let started = Instant::now();
    let status = app.post_json("/v1/locate", body).await.status().as_u16();
    (status, started.elapsed())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_solve_that_times_out_is_cancelled_and_the_solver_is_free_at_once() {
    let source = Point3::new(200.0, 150.0, 0.0);
    let leg = leg_between(
        1,
        Point3::new(0.0, 0.0, 100.0),
        Point3::new(200.0, 0.0, 100.0),
        source,
        7,
    );
    // 1 000 samples: the leg's 21 flown again and again.
    let samples: Vec<SampleDto> = leg.samples.iter().cycle().take(1_000).cloned().collect();
    let heavy = heavy_locate(&samples);
    let cheap = serde_json::json!({"method": "weighted_centroid", "samples": leg.samples});

    // Uncancelled, on a server with time to spare: how long the solve takes.
    let patient = spawn_app_with(ServiceConfig {
        solve_timeout: Duration::from_secs(120),
        solve_concurrency: 1,
        ..ServiceConfig::default()
    })
    .await;
    let (status, full) = time_of(&patient, &heavy).await;
    assert_eq!(status, 200);

    // With a 50 ms limit: 503 at the limit, and the one solver takes the
    // next request as soon as the swarm sees the flag (one iteration).
    let app = spawn_app_with(ServiceConfig {
        solve_timeout: Duration::from_millis(50),
        solve_concurrency: 1,
        ..ServiceConfig::default()
    })
    .await;
    let started = Instant::now();
    let (status, _) = time_of(&app, &heavy).await;
    assert_eq!(status, 503);
    let (status, _) = time_of(&app, &cheap).await;
    assert_eq!(status, 200);
    let freed = started.elapsed();
    println!(
        "uncancelled solve {full:?}; timed out, cancelled and the next solve answered after {freed:?}"
    );
    assert!(
        freed * 4 < full,
        "the solver was busy {freed:?} for a solve of {full:?}"
    );
}

/// What one UAV flew: every leg post's latency and how many were stored.
#[derive(Default)]
struct Flown {
    latencies: Vec<Duration>,
    stored: usize,
    /// How many leg posts were answered with each status.
    statuses: std::collections::BTreeMap<u16, usize>,
}

/// One UAV flying sessions back to back for `run` against `base` with
/// `key` (the default flight: 21 samples a leg).
async fn fly_for(
    http: reqwest::Client,
    base: String,
    key: String,
    uav: String,
    run: Duration,
    leg_samples: Option<usize>,
    max_legs: u32,
) -> Flown {
    let source = Point3::new(200.0, 150.0, 0.0);
    let started = Instant::now();
    let mut latencies = Vec::new();
    let mut stored = 0;
    let mut statuses = std::collections::BTreeMap::new();
    let mut seed = 0;
    while started.elapsed() < run {
        seed += 1;
        let mut req = SessionCreate::new(uav.as_str(), 0.0, 0.0);
        req.termination.max_legs = max_legs;
        let r = http
            .post(format!("{base}/v1/sessions"))
            .bearer_auth(&key)
            .json(&req)
            .send()
            .await
            .unwrap();
        if r.status() != StatusCode::CREATED {
            tokio::time::sleep(Duration::from_millis(50)).await;
            continue;
        }
        let s: rssi_locator::wire::SessionView = r.json().await.unwrap();
        let mut from = point(&s.start);
        let mut to = point(&s.first_waypoint);
        let mut sequence = 1;
        loop {
            let mut leg = leg_between(sequence, from, to, source, seed * 1000 + sequence);
            if let Some(n) = leg_samples {
                leg.samples = leg.samples.iter().cycle().take(n).cloned().collect();
            }
            let sent = Instant::now();
            let r = http
                .post(format!("{base}/v1/sessions/{}/legs", s.id))
                .bearer_auth(&key)
                .json(&leg)
                .send()
                .await
                .unwrap();
            let status = r.status();
            *statuses.entry(status.as_u16()).or_insert(0) += 1;
            if status == StatusCode::UNPROCESSABLE_ENTITY {
                // The session is full (its sample total): an abuser starts
                // another one.
                latencies.push(sent.elapsed());
                break;
            }
            if status != StatusCode::CREATED {
                // Shed, limited or timed out: an abuser keeps trying (a
                // pause, so that this test's own client does not spin).
                latencies.push(sent.elapsed());
                tokio::time::sleep(Duration::from_millis(10)).await;
                if started.elapsed() >= run {
                    break;
                }
                continue;
            }
            latencies.push(sent.elapsed());
            stored += 1;
            let o: rssi_locator::wire::LegOutcomeView = r.json().await.unwrap();
            match o.next_waypoint {
                Some(next) if started.elapsed() < run => {
                    from = to;
                    to = point(&next);
                    sequence += 1;
                }
                _ => break,
            }
        }
        let _ = http
            .delete(format!("{base}/v1/sessions/{}", s.id))
            .bearer_auth(&key)
            .send()
            .await;
    }
    Flown {
        latencies,
        stored,
        statuses,
    }
}

fn p99(mut all: Vec<Duration>) -> (usize, Duration, Duration) {
    all.sort();
    let n = all.len();
    let at = |q: f64| all[((n as f64 * q).ceil() as usize).clamp(1, n) - 1];
    (n, at(0.5), at(0.99))
}

/// One round's figures: the normal UAVs' legs, median and p99 latency,
/// and the abusive legs stored.
struct Round {
    legs: usize,
    median: Duration,
    p99: Duration,
    abusive_stored: usize,
    /// The abusive leg posts' answers, by status.
    abusive_statuses: std::collections::BTreeMap<u16, usize>,
}

/// 20 normal UAVs (one tenant each, default legs) for `run`, with or
/// without two abusive tenants posting maximal legs from 8 connections
/// each, on a server with the default settings.
async fn starvation_round(abusers: bool, run: Duration) -> Round {
    let store = Arc::new(rssi_locator::storage::MemoryStore::new());
    let config = ServiceConfig::default();
    let state =
        rssi_locator::http::AppState::with_keys(&config, store.clone(), store.clone(), true);
    let app = crate::support::spawn_app_with_state(config, state).await;
    let mut normal = Vec::new();
    for k in 0..20 {
        let (key, record) = rssi_locator::auth::generate_key(
            &format!("fleet-{k}"),
            rssi_locator::auth::Role::Write,
            1,
        )
        .unwrap();
        rssi_locator::storage::KeyStore::create_key(store.as_ref(), record)
            .await
            .unwrap();
        normal.push(tokio::spawn(fly_for(
            app.http.clone(),
            app.base.clone(),
            key,
            format!("uav-{k}"),
            run,
            None,
            30,
        )));
    }
    let mut abusive = Vec::new();
    if abusers {
        for a in 0..2 {
            let (key, record) = rssi_locator::auth::generate_key(
                &format!("abuser-{a}"),
                rssi_locator::auth::Role::Write,
                1,
            )
            .unwrap();
            rssi_locator::storage::KeyStore::create_key(store.as_ref(), record)
                .await
                .unwrap();
            for c in 0..8 {
                abusive.push(tokio::spawn(fly_for(
                    app.http.clone(),
                    app.base.clone(),
                    key.clone(),
                    format!("abuse-{a}-{c}"),
                    run,
                    Some(rssi_locator::service::DEFAULT_MAX_SAMPLES_PER_LEG),
                    rssi_locator::service::DEFAULT_MAX_LEGS_PER_SESSION as u32,
                )));
            }
        }
    }
    let mut all = Vec::new();
    for h in normal {
        all.extend(h.await.unwrap().latencies);
    }
    let mut abusive_stored = 0;
    let mut abusive_statuses = std::collections::BTreeMap::new();
    for h in abusive {
        let flown = h.await.unwrap();
        abusive_stored += flown.stored;
        for (status, n) in flown.statuses {
            *abusive_statuses.entry(status).or_insert(0) += n;
        }
    }
    let (legs, median, p99) = p99(all);
    Round {
        legs,
        median,
        p99,
        abusive_stored,
        abusive_statuses,
    }
}

/// The starvation measurement of issue 12 (slow: two 30 s rounds), figures
/// in docs/RELIABILITY.md: `cargo test --test api starvation -- --ignored --nocapture`.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "a 60 s measurement; run by hand"]
async fn starvation_normal_uavs_p99_with_two_abusers_is_within_twice_without() {
    let run = Duration::from_secs(30);
    let without = starvation_round(false, run).await;
    let with = starvation_round(true, run).await;
    let per_s = |n: usize| n as f64 / run.as_secs_f64();
    println!(
        "without abusers: {} legs ({:.1}/s), median {:?}, p99 {:?}; with two: {} legs ({:.1}/s), median {:?}, p99 {:?}, {} abusive legs of {} samples stored ({:.1}/s), abusive leg posts by status {:?}",
        without.legs,
        per_s(without.legs),
        without.median,
        without.p99,
        with.legs,
        per_s(with.legs),
        with.median,
        with.p99,
        with.abusive_stored,
        rssi_locator::service::DEFAULT_MAX_SAMPLES_PER_LEG,
        per_s(with.abusive_stored),
        with.abusive_statuses,
    );
    assert!(
        with.p99 <= without.p99 * 2,
        "p99 {:?} with abusers, {:?} without",
        with.p99,
        without.p99
    );
}
