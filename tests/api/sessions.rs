//! Session lifecycle over HTTP: create, idempotent legs, conflicts, closed
//! sessions, one active session per UAV, listing, deletion, time limits and
//! graceful shutdown.

use std::time::Duration;

use rssi_core::config::PlannerConfig;
use rssi_core::geometry::Point3;
use rssi_locator::service::ServiceConfig;
use rssi_locator::wire::{
    LegCreate, LegOutcomeView, RobustLossDto, SessionCreate, SessionStatusDto, SessionView,
};
use serde_json::{Value, json};

use crate::support::{
    HeldRequest, ProblemResponse, TestApp, leg_between, point, spawn_app, spawn_app_with,
    wait_until,
};

/// Samples of a default first leg: 200 m every 10 m, both ends.
const FIRST_LEG_SAMPLES: u64 = 21;

const SOURCE: Point3 = Point3::new(200.0, 150.0, 0.0);

/// Leg 1 of `session`: from its start to its first waypoint.
fn first_leg(session: &SessionView) -> LegCreate {
    leg_between(
        1,
        point(&session.start),
        point(&session.first_waypoint),
        SOURCE,
        7,
    )
}

async fn post_leg(app: &TestApp, id: &str, leg: &LegCreate) -> reqwest::Response {
    app.post_json(
        &format!("/v1/sessions/{id}/legs"),
        &serde_json::to_value(leg).unwrap(),
    )
    .await
}

#[tokio::test]
async fn create_answers_201_with_location_first_waypoint_and_reported_seed() {
    let app = spawn_app().await;
    let r = app
        .post_json(
            "/v1/sessions",
            &json!({"uav_id": "uav-1", "start": {"x_m": -300.0, "y_m": 250.0}}),
        )
        .await;
    assert_eq!(r.status(), 201);
    let location = r.headers()["location"].to_str().unwrap().to_owned();
    let s: SessionView = r.json().await.unwrap();
    assert_eq!(location, format!("/v1/sessions/{}", s.id));
    assert_eq!(s.status, SessionStatusDto::Active);
    assert_eq!(s.next_sequence, 1);
    assert_eq!(s.legs_ingested, 0);
    assert_eq!(s.next_waypoint, Some(s.first_waypoint));
    assert_eq!(s.start.z_m, 100.0, "legs fly at the default altitude");
    assert!(s.seed < 1 << 53, "a drawn seed survives any JSON client");
    assert_eq!(s.config.estimator.as_str(), "batch_ml");
    // The default information-driven planner opens with its longest leg.
    let leg_length = point(&s.start).distance_m(&point(&s.first_waypoint));
    assert!(
        (leg_length - PlannerConfig::default().max_leg_length_m).abs() < 1e-9,
        "leg length {leg_length}"
    );

    let again: SessionView = app.get_json(&location).await;
    assert_eq!(again, s);

    // A given seed is used and reported.
    let mut req = SessionCreate::new("uav-2", 0.0, 0.0);
    req.seed = Some(u64::MAX);
    assert_eq!(app.create_session(&req).await.seed, u64::MAX);
}

#[tokio::test]
async fn leg_answer_carries_estimates_covariance_ellipse_and_next_waypoint() {
    let app = spawn_app().await;
    // A fixed seed: with a random one the first leg's heading, and so whether
    // one straight leg yields a finite covariance, changed from run to run.
    let mut req = SessionCreate::new("uav-1", 0.0, 0.0);
    req.seed = Some(7);
    let s = app.create_session(&req).await;
    let r = post_leg(&app, &s.id, &first_leg(&s)).await;
    assert_eq!(r.status(), 201);
    assert_eq!(
        r.headers()["location"],
        format!("/v1/sessions/{}/legs/1", s.id).as_str()
    );
    let body: Value = r.json().await.unwrap();
    for key in [
        "leg_estimate",
        "estimate",
        "next_waypoint",
        "status",
        "batch",
    ] {
        assert!(body.get(key).is_some(), "{key} missing in {body}");
    }
    let o: LegOutcomeView = serde_json::from_value(body).unwrap();
    assert_eq!(o.sequence, 1);
    assert_eq!(o.sample_count, FIRST_LEG_SAMPLES);
    assert!(o.leg_estimate.confidence > 0.0 && o.leg_estimate.confidence <= 1.0);
    let cov = o
        .estimate
        .covariance
        .as_ref()
        .expect("batch ML has a covariance");
    assert_eq!(cov.axes, ["x", "y"]);
    assert_eq!(cov.matrix_m2.len(), 2);
    assert_eq!(cov.matrix_m2[0][1], cov.matrix_m2[1][0]);
    let e = o.estimate.error_ellipse.expect("ellipse");
    assert_eq!(e.probability, 0.95);
    assert!(e.semi_major_m >= e.semi_minor_m);
    assert_eq!(o.status, SessionStatusDto::Active);
    assert!(o.stop_reason.is_none());

    let batch = o.batch.as_ref().expect("batch view");
    // Least squares by default: no reweighting, no exponent, σ of the covariance reported.
    assert_eq!(batch.irls_iterations, 0);
    assert!(batch.exponent.is_none() && !batch.exponent_fallback);
    assert!(batch.covariance_sigma_db >= 2.0, "{batch:?}");

    let after: SessionView = app.api.get_session(&s.id).await.unwrap();
    assert_eq!(after.legs_ingested, 1);
    assert_eq!(after.next_sequence, 2);
    assert_eq!(after.version, 2);
    assert_eq!(after.next_waypoint, o.next_waypoint);
    assert_eq!(after.estimate.as_ref(), Some(&o.estimate));

    let detail: Value = app.get_json(&format!("/v1/sessions/{}/legs/1", s.id)).await;
    assert_eq!(
        detail["samples"].as_array().unwrap().len() as u64,
        FIRST_LEG_SAMPLES
    );
    assert_eq!(detail["outcome"]["sequence"], 1);
}

#[tokio::test]
async fn robust_batch_settings_are_echoed_and_reported_per_leg() {
    let app = spawn_app().await;
    let mut req = SessionCreate::new("uav-robust", 0.0, 0.0);
    req.solver.batch.loss = RobustLossDto::Huber { threshold: 1.345 };
    req.solver.batch.irls_iterations = 7;
    req.solver.batch.decorrelation_m = Some(25.0);
    req.solver.batch.estimate_exponent = true;
    let s = app.create_session(&req).await;
    assert_eq!(s.config.solver.batch, req.solver.batch);
    let body: Value = post_leg(&app, &s.id, &first_leg(&s))
        .await
        .json()
        .await
        .unwrap();
    let batch = &body["batch"];
    for key in [
        "covariance_sigma_db",
        "exponent_fallback",
        "outliers",
        "irls_iterations",
    ] {
        assert!(batch.get(key).is_some(), "{key} missing in {batch}");
    }
    let o: LegOutcomeView = serde_json::from_value(body).unwrap();
    let batch = o.batch.expect("batch view");
    assert!(batch.irls_iterations <= 7, "{batch:?}");
    // One straight leg cannot pin the exponent down: it is either estimated or the fallback.
    assert!(
        batch.exponent.is_some() != batch.exponent_fallback,
        "{batch:?}"
    );
    assert!(
        batch.outliers.iter().all(|&i| i < FIRST_LEG_SAMPLES),
        "{batch:?}"
    );
}

#[tokio::test]
async fn a_retried_leg_returns_the_stored_answer_and_counts_once() {
    let app = spawn_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    let leg = first_leg(&s);
    let first = post_leg(&app, &s.id, &leg).await;
    assert_eq!(first.status(), 201);
    let first: Value = first.json().await.unwrap();

    // The same request again, e.g. after the answer was lost on a flaky link.
    let retry = post_leg(&app, &s.id, &leg).await;
    assert_eq!(retry.status(), 200);
    assert_eq!(retry.headers()["idempotent-replay"], "true");
    let retry: Value = retry.json().await.unwrap();
    assert_eq!(retry, first);

    let after = app.api.get_session(&s.id).await.unwrap();
    assert_eq!(after.legs_ingested, 1, "no double count");
    assert_eq!(after.version, 2);
    let metrics = app.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains("rssi_locator_legs_ingested_total{estimator=\"batch_ml\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("rssi_locator_legs_replayed_total 1"),
        "{metrics}"
    );

    // Leg 2, then a retry of leg 1 is still answered from the store.
    let o: LegOutcomeView = serde_json::from_value(first).unwrap();
    let leg2 = leg_between(
        2,
        point(&s.first_waypoint),
        point(o.next_waypoint.as_ref().unwrap()),
        SOURCE,
        8,
    );
    assert_eq!(post_leg(&app, &s.id, &leg2).await.status(), 201);
    assert_eq!(post_leg(&app, &s.id, &leg).await.status(), 200);
    assert_eq!(post_leg(&app, &s.id, &leg2).await.status(), 200);
    assert_eq!(app.api.get_session(&s.id).await.unwrap().legs_ingested, 2);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn simultaneous_identical_posts_commit_one_leg() {
    let app = spawn_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    let leg = first_leg(&s);
    let mut set = tokio::task::JoinSet::new();
    for _ in 0..4 {
        let (api, id, leg) = (app.api.clone(), s.id.clone(), leg.clone());
        set.spawn(async move { api.post_leg(&id, &leg).await.unwrap().status.as_u16() });
    }
    let mut statuses = Vec::new();
    while let Some(status) = set.join_next().await {
        statuses.push(status.unwrap());
    }
    statuses.sort_unstable();
    assert_eq!(statuses, [200, 200, 200, 201]);
    assert_eq!(app.api.get_session(&s.id).await.unwrap().legs_ingested, 1);
}

#[tokio::test]
async fn a_different_body_or_a_gap_is_409_with_the_expected_sequence() {
    let app = spawn_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    let leg = first_leg(&s);
    assert_eq!(post_leg(&app, &s.id, &leg).await.status(), 201);

    let mut changed = leg.clone();
    changed.samples[3].rssi_dbm += 0.5;
    let p = ProblemResponse::from(post_leg(&app, &s.id, &changed).await).await;
    let body = p.assert(409, "leg_conflict");
    assert_eq!(body["expected_sequence"], 2);
    assert_eq!(body["field"], "/sequence");

    let mut gap = leg.clone();
    gap.sequence = 5;
    let p = ProblemResponse::from(post_leg(&app, &s.id, &gap).await).await;
    let body = p.assert(409, "sequence_gap");
    assert_eq!(body["expected_sequence"], 2);
    assert!(body["detail"].as_str().unwrap().contains("expects leg 2"));

    let mut zero = leg;
    zero.sequence = 0;
    let p = ProblemResponse::from(post_leg(&app, &s.id, &zero).await).await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/sequence");
    assert_eq!(app.api.get_session(&s.id).await.unwrap().legs_ingested, 1);
}

/// Fly `session` (from its start) until it stops; returns the last answer.
async fn fly_until_stopped(app: &TestApp, s: &SessionView) -> (LegOutcomeView, LegCreate) {
    let mut from = point(&s.start);
    let mut to = point(&s.first_waypoint);
    let mut sequence = 1;
    loop {
        let leg = leg_between(sequence, from, to, SOURCE, 100 + sequence);
        let o = app.api.post_leg(&s.id, &leg).await.unwrap().body;
        if o.status != SessionStatusDto::Active {
            assert!(o.next_waypoint.is_none());
            return (o, leg);
        }
        from = to;
        to = point(o.next_waypoint.as_ref().unwrap());
        sequence += 1;
        assert!(sequence <= 40, "the session never stopped");
    }
}

#[tokio::test]
async fn a_terminated_session_refuses_further_legs() {
    let app = spawn_app().await;
    let mut req = SessionCreate::new("uav-1", 0.0, 0.0);
    req.termination.max_legs = 2;
    let s = app.create_session(&req).await;
    let (last, last_leg) = fly_until_stopped(&app, &s).await;
    assert_eq!(last.sequence, 2);
    assert_eq!(last.status, SessionStatusDto::Terminated);
    let reason = last.stop_reason.as_ref().unwrap();
    assert_eq!(reason.max_legs, Some(2));
    assert_eq!(reason.description, "maximum of 2 legs reached");

    let extra = leg_between(
        3,
        Point3::new(0.0, 0.0, 100.0),
        Point3::new(100.0, 0.0, 100.0),
        SOURCE,
        1,
    );
    let p = ProblemResponse::from(post_leg(&app, &s.id, &extra).await).await;
    let body = p.assert(409, "session_closed");
    assert_eq!(body["session_status"], "terminated");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("maximum of 2 legs"),
        "{body}"
    );
    // A retry of the last leg is still answered from the store.
    assert_eq!(post_leg(&app, &s.id, &last_leg).await.status(), 200);

    let view = app.api.get_session(&s.id).await.unwrap();
    assert_eq!(view.status, SessionStatusDto::Terminated);
    assert!(view.next_waypoint.is_none());
    assert_eq!(view.stop_reason.as_ref(), Some(reason));
}

#[tokio::test]
async fn a_converged_session_refuses_further_legs() {
    let app = spawn_app().await;
    let mut req = SessionCreate::new("uav-1", 0.0, 0.0);
    // Converged as soon as the 95 % ellipse is under 10 km, after 2 legs.
    req.termination.min_legs = Some(2);
    req.termination.target_radius95_m = Some(10_000.0);
    let s = app.create_session(&req).await;
    let (last, _) = fly_until_stopped(&app, &s).await;
    assert_eq!(last.status, SessionStatusDto::Converged);
    assert!(last.sequence >= 2, "no convergence before min_legs");
    let reason = last.stop_reason.unwrap();
    assert_eq!(reason.target_m, Some(10_000.0));
    assert!(reason.radius95_m.unwrap() < 10_000.0);

    let extra = leg_between(
        last.sequence + 1,
        Point3::new(0.0, 0.0, 100.0),
        Point3::new(100.0, 0.0, 100.0),
        SOURCE,
        1,
    );
    let p = ProblemResponse::from(post_leg(&app, &s.id, &extra).await).await;
    assert_eq!(
        p.assert(409, "session_closed")["session_status"],
        "converged"
    );

    // The UAV is free to start again.
    assert_eq!(
        app.api
            .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
            .await
            .unwrap()
            .status,
        SessionStatusDto::Active
    );
}

#[tokio::test]
async fn a_second_active_session_for_a_uav_is_409_with_a_link() {
    let app = spawn_app().await;
    let first = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    let r = app
        .post_json(
            "/v1/sessions",
            &json!({"uav_id": "uav-1", "start": {"x_m": 10.0, "y_m": 0.0}}),
        )
        .await;
    let location = r
        .headers()
        .get("location")
        .map(|v| v.to_str().unwrap().to_owned());
    let p = ProblemResponse::from(r).await;
    let body = p.assert(409, "uav_has_active_session");
    let link = format!("/v1/sessions/{}", first.id);
    assert_eq!(body["existing_session"], link.as_str());
    assert_eq!(location.as_deref(), Some(link.as_str()));
    // Another UAV is fine, and after a delete so is this one.
    app.create_session(&SessionCreate::new("uav-2", 0.0, 0.0))
        .await;
    let d = app.http.delete(app.url(&link)).send().await.unwrap();
    assert_eq!(d.status(), 204);
    app.create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
}

#[tokio::test]
async fn sessions_are_listed_by_uav_status_and_page() {
    let app = spawn_app().await;
    let mut ids = Vec::new();
    for k in 0..5 {
        let mut req = SessionCreate::new(format!("uav-{k}"), 0.0, 0.0);
        req.termination.max_legs = 1;
        ids.push(app.create_session(&req).await.id);
    }
    let page: Value = app.get_json("/v1/sessions?limit=2").await;
    assert_eq!(page["total"], 5);
    assert_eq!(page["items"].as_array().unwrap().len(), 2);
    assert_eq!(page["items"][0]["id"], ids[0].as_str());
    assert_eq!(page["next"], "/v1/sessions?limit=2&offset=2");
    let last: Value = app.get_json("/v1/sessions?limit=2&offset=4").await;
    assert_eq!(last["items"].as_array().unwrap().len(), 1);
    assert!(last.get("next").is_none());

    let one: Value = app.get_json("/v1/sessions?uav_id=uav-3").await;
    assert_eq!(one["total"], 1);
    assert_eq!(one["items"][0]["id"], ids[3].as_str());

    // Terminate uav-0's session with its one leg.
    let s = app.api.get_session(&ids[0]).await.unwrap();
    app.api.post_leg(&s.id, &first_leg(&s)).await.unwrap();
    let done: Value = app.get_json("/v1/sessions?status=terminated").await;
    assert_eq!(done["total"], 1);
    assert_eq!(done["items"][0]["legs_ingested"], 1);
    let active: Value = app.get_json("/v1/sessions?status=active").await;
    assert_eq!(active["total"], 4);
    let metrics = app.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains("rssi_locator_sessions_active 4"),
        "{metrics}"
    );

    let legs: Value = app.get_json(&format!("/v1/sessions/{}/legs", s.id)).await;
    assert_eq!(legs["items"].as_array().unwrap().len(), 1);
    assert_eq!(legs["items"][0]["status"], "terminated");
}

#[tokio::test]
async fn a_solve_over_the_time_limit_is_503_and_stores_nothing() {
    let app = spawn_app_with(ServiceConfig {
        solve_timeout: Duration::from_millis(1),
        ..ServiceConfig::default()
    })
    .await;
    // A fine grid makes the batch solve take far longer than 1 ms.
    let mut req = SessionCreate::new("uav-1", 0.0, 0.0);
    req.solver.batch.grid_points_per_axis = 1000;
    let s = app.create_session(&req).await;
    let r = post_leg(&app, &s.id, &first_leg(&s)).await;
    assert_eq!(r.headers()["retry-after"], "1");
    ProblemResponse::from(r).await.assert(503, "solve_timeout");
    let after = app.api.get_session(&s.id).await.unwrap();
    assert_eq!(after.legs_ingested, 0);
    assert_eq!(after, s, "the session is unchanged");
    let metrics = app.get("/metrics").await.text().await.unwrap();
    assert!(
        metrics.contains("rssi_locator_solve_timeouts_total 1"),
        "{metrics}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn graceful_shutdown_finishes_the_request_in_flight() {
    let app = spawn_app().await;
    let samples: Vec<Value> = (0..21)
        .map(|k| {
            let x = -100.0 + 10.0 * k as f64;
            json!({"position": {"x_m": x, "y_m": 10.0, "z_m": 100.0}, "rssi_dbm": -60.0 - (x - 50.0).abs() / 50.0})
        })
        .collect();
    let body = json!({"method": "batch_ml", "samples": samples}).to_string();
    let addr = app.base.trim_start_matches("http://").to_owned();
    // The request is in flight at the server from its `100 Continue` on, and
    // cannot complete before its body is sent (`go`), whatever the timing.
    let (in_flight_tx, in_flight) = tokio::sync::oneshot::channel();
    let (go, go_rx) = tokio::sync::oneshot::channel::<()>();
    let request = tokio::task::spawn_blocking(move || {
        let held = HeldRequest::open(&addr, "POST", "/v1/locate", body.into_bytes());
        in_flight_tx.send(()).unwrap();
        go_rx.blocking_recv().unwrap();
        held.finish()
    });
    in_flight.await.expect("the server reads the request");

    let base = app.base.clone();
    let state = app.state.clone();
    let stopped = tokio::spawn(app.shutdown());
    // Readiness drops while the request is in flight (its body is not sent yet).
    wait_until("the service drains", Duration::from_secs(10), || {
        state.is_draining()
    })
    .await;
    assert!(!request.is_finished() && !stopped.is_finished());
    go.send(()).unwrap();
    let (status, head, text) = request.await.unwrap();
    assert_eq!(
        status, 200,
        "the in-flight request gets its answer: {head}\n{text}"
    );
    let answer: Value = serde_json::from_str(&text).unwrap();
    assert!(answer["estimate"]["x_m"].is_f64(), "{answer}");
    stopped.await.unwrap().unwrap();
    // New connections are refused once the server has stopped.
    assert!(reqwest::get(format!("{base}/healthz")).await.is_err());
}

#[tokio::test]
async fn readiness_and_metrics() {
    let app = spawn_app().await;
    let ready: Value = app.get_json("/readyz").await;
    assert_eq!(ready["status"], "ok");
    assert_eq!(ready["store"], "memory");

    let s = app
        .create_session(&SessionCreate::new("uav-1", 0.0, 0.0))
        .await;
    app.api.post_leg(&s.id, &first_leg(&s)).await.unwrap();
    let r = app.get("/metrics").await;
    assert!(
        r.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("application/openmetrics-text; version=1.0.0")
    );
    let text = r.text().await.unwrap();
    for line in [
        "rssi_locator_http_requests_total{method=\"POST\",route=\"/v1/sessions/{id}/legs\",status=\"201\"} 1",
        "rssi_locator_http_request_duration_seconds_count{method=\"POST\",route=\"/v1/sessions\",status=\"201\"} 1",
        "rssi_locator_solve_duration_seconds_count{kind=\"leg_batch_ml\"} 1",
        "rssi_locator_sessions_created_total{estimator=\"batch_ml\"} 1",
        "rssi_locator_sessions_active 1",
        "# TYPE rssi_locator_solve_duration_seconds histogram",
    ] {
        assert!(text.contains(line), "{line} missing in\n{text}");
    }

    // While draining, readiness answers 503 (liveness stays 200).
    app.state.begin_drain();
    ProblemResponse::from(app.get("/readyz").await)
        .await
        .assert(503, "not_ready");
    assert_eq!(app.get("/healthz").await.status(), 200);
}

#[tokio::test]
async fn a_batch_answer_reports_the_shadowing_structure_it_estimated_with_its_uncertainty() {
    let app = spawn_app().await;
    // A fixed seed: the first waypoint, and with it the leg, is drawn.
    let mut req = SessionCreate::new("uav-structure", 0.0, 0.0);
    req.seed = Some(7);
    let s = app.create_session(&req).await;
    // The first leg and a turn of 200 m (41 readings; a structure was found
    // in each of 20 seeds' such legs, in 11 of 20 straight 21-reading ones).
    let mut leg = first_leg(&s);
    let (from, to) = (point(&s.start), point(&s.first_waypoint));
    let turn = Point3::new(
        to.x_m - (to.y_m - from.y_m),
        to.y_m + (to.x_m - from.x_m),
        to.z_m,
    );
    leg.samples.extend(
        leg_between(1, to, turn, SOURCE, 8)
            .samples
            .into_iter()
            .skip(1),
    );
    // A smooth field along it (terrain, buildings): neighbouring readings
    // share their shadowing, which the residuals show.
    for sample in &mut leg.samples {
        let p = sample.position.as_ref().unwrap();
        sample.rssi_dbm += 6.0 * ((p.x_m + p.y_m) / 20.0).sin();
    }
    let r = post_leg(&app, &s.id, &leg).await;
    assert_eq!(r.status(), 201);
    let body: Value = r.json().await.unwrap();
    let batch = &body["batch"];
    // The default fit is not whitened; the structure is what its
    // uncertainty is reckoned with.
    assert!(
        batch.get("decorrelation_m").is_none_or(Value::is_null),
        "{batch}"
    );
    let distance = batch["information_decorrelation_m"]
        .as_f64()
        .expect("a structure");
    let white = batch["information_nugget_fraction"].as_f64().unwrap();
    assert!((0.0..1.0).contains(&white), "{batch}");
    let std = batch["information_nugget_fraction_std"].as_f64().unwrap();
    assert!(std > 0.0 && std < 1.0, "{batch}");
    let interval: Vec<f64> =
        serde_json::from_value(batch["information_decorrelation_interval_m"].clone()).unwrap();
    assert_eq!(interval.len(), 2);
    assert!(
        interval[0] <= distance && distance <= interval[1],
        "{batch}"
    );

    // A one-shot locate on the same samples reports the same structure.
    let samples = serde_json::to_value(&leg.samples).unwrap();
    let located: Value = app
        .post_json(
            "/v1/locate",
            &json!({"method": "batch_ml", "samples": samples, "seed": 1}),
        )
        .await
        .json()
        .await
        .unwrap();
    let one_shot = &located["batch_ml"];
    for key in [
        "information_decorrelation_m",
        "information_nugget_fraction",
        "information_nugget_fraction_std",
        "information_decorrelation_interval_m",
    ] {
        assert_eq!(one_shot[key], batch[key], "{key}: {one_shot}");
    }
}

/// `solver.fusion.covariance` says what a `progressive` answer's covariance
/// is derived from. Both settings are echoed in the session's
/// configuration and fly the same legs to the same fused point (the
/// paper's); the pooled fit's covariance is not the legs'.
#[tokio::test]
async fn a_progressive_sessions_covariance_follows_its_fusion_setting() {
    let app = spawn_app().await;
    let mut last_answers = Vec::new();
    for setting in ["pooled_fit", "legs"] {
        let r = app
            .post_json(
                "/v1/sessions",
                &json!({
                    "uav_id": format!("fusion-{setting}"),
                    "start": {"x_m": 300.0, "y_m": -250.0},
                    "estimator": "progressive",
                    "seed": 11,
                    "solver": {"fusion": {"covariance": setting}}
                }),
            )
            .await;
        assert_eq!(r.status(), 201);
        let created: Value = r.json().await.unwrap();
        assert_eq!(created["config"]["solver"]["fusion"]["covariance"], setting);
        let id = created["id"].as_str().unwrap().to_owned();
        let mut answer = Value::Null;
        for _ in 0..4 {
            answer = crate::support::post_next_leg(&app, &id, SOURCE).await;
        }
        last_answers.push(answer);
    }
    let (pooled, legs) = (&last_answers[0]["estimate"], &last_answers[1]["estimate"]);
    assert_eq!(pooled["position"], legs["position"]);
    assert!(pooled["error_ellipse"]["semi_major_m"].is_f64());
    assert_ne!(pooled["covariance"], legs["covariance"]);

    // The default is the pooled fit; a name that is neither is refused.
    let defaults: Value = app
        .post_json(
            "/v1/sessions",
            &json!({"uav_id": "fusion-default", "start": {"x_m": 0.0, "y_m": 0.0}}),
        )
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(
        defaults["config"]["solver"]["fusion"]["covariance"],
        "pooled_fit"
    );
    let p = ProblemResponse::from(
        app.post_json(
            "/v1/sessions",
            &json!({"uav_id": "fusion-bad", "start": {"x_m": 0.0, "y_m": 0.0},
                    "solver": {"fusion": {"covariance": "wide"}}}),
        )
        .await,
    )
    .await;
    assert_eq!(
        p.assert(422, "invalid_body")["field"],
        "/solver/fusion/covariance"
    );
}
