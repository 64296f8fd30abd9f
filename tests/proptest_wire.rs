//! Property tests over what a client can send (issue 12): leg and locate
//! bodies, well-formed or not, through the JSON contract and the whole
//! application in-process, and random samples through the core's ingest.
//! Properties: no panic anywhere, no 5xx but a solve timeout, every
//! refusal a problem naming its code, every accepted leg a finite estimate.
//! `PROPTEST_CASES` raises the case count for a longer run by hand.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use axum::body::Body;
use axum::http::Request;
use proptest::prelude::*;
use rssi_core::config::SessionConfig;
use rssi_core::geometry::{Point3, Sample};
use rssi_core::session::Session;
use rssi_core::validation::ValidLeg;
use rssi_locator::http::{self, AppState};
use rssi_locator::service::ServiceConfig;
use rssi_locator::storage::MemoryStore;
use rssi_locator::wire::json::parse_json;
use rssi_locator::wire::{LegCreate, LocateRequest};
use serde_json::{Value, json};
use tower::ServiceExt as _;

/// Cases of each property in `cargo test` (bounded for CI).
const CASES: u32 = 64;

fn config() -> ProptestConfig {
    ProptestConfig {
        cases: std::env::var("PROPTEST_CASES")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(CASES),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// A number as a careless client sends it: ordinary, extreme, or zero.
fn number() -> impl Strategy<Value = f64> {
    prop_oneof![
        4 => -700.0..700.0_f64,
        1 => -2.0e6..2.0e6_f64,
        1 => Just(0.0),
        1 => Just(f64::MAX),
        1 => Just(-f64::MAX),
        1 => Just(f64::MIN_POSITIVE),
        1 => Just(1e-300),
    ]
}

/// A sample as JSON, sometimes with a field missing, extra or mistyped.
fn sample_json() -> impl Strategy<Value = Value> {
    (number(), number(), number(), -250.0..80.0_f64, 0_u8..12).prop_map(|(x, y, z, r, damage)| {
        let z = if damage < 8 { z.abs().min(500.0) } else { z };
        let mut s = json!({"position": {"x_m": x, "y_m": y, "z_m": z}, "rssi_dbm": r});
        match damage {
            8 => s["rssi_dbm"] = json!("loud"),
            9 => {
                s["position"].as_object_mut().unwrap().remove("y_m");
            }
            10 => s["extra"] = json!(1),
            11 => s["timestamp_s"] = json!(-1.5),
            _ => {}
        }
        s
    })
}

/// A leg body: a sequence (often 1) and 0 to 40 samples.
fn leg_json() -> impl Strategy<Value = Value> {
    (
        prop_oneof![4 => Just(json!(1)), 1 => any::<i64>().prop_map(|s| json!(s)), 1 => Just(json!("1"))],
        prop::collection::vec(sample_json(), 0..40),
    )
        .prop_map(|(sequence, samples)| json!({"sequence": sequence, "samples": samples}))
}

/// A locate body with a random method and sometimes a hostile setting.
fn locate_json() -> impl Strategy<Value = Value> {
    (
        prop::sample::select(vec![
            "pso_lm",
            "batch_ml",
            "trilateration",
            "weighted_centroid",
            "nope",
        ]),
        prop::collection::vec(sample_json(), 0..30),
        0_u8..6,
        any::<u64>(),
    )
        .prop_map(|(method, samples, setting, seed)| {
            let mut body = json!({"method": method, "samples": samples, "seed": seed});
            match setting {
                1 => body["roi"] = json!({"x_min_m": 10.0, "x_max_m": -10.0}),
                2 => body["channel"] = json!({"shadowing_sigma_db": 0.0}),
                3 => body["roi"] = json!({"z_min_m": 0.0, "z_max_m": 300.0}),
                4 => body["seed"] = json!(seed.to_string()),
                _ => {}
            }
            body
        })
}

/// The text of `body`, sometimes cut short (malformed JSON).
fn text_of(body: &Value, cut: Option<usize>) -> String {
    let text = body.to_string();
    match cut {
        Some(at) if at < text.len() && text.is_char_boundary(at) => text[..at].to_owned(),
        _ => text,
    }
}

/// The whole application in-process, with a session of `uav`.
fn app_with_session(runtime: &tokio::runtime::Runtime) -> (axum::Router, String) {
    let config = ServiceConfig::default();
    let state = AppState::new(&config, Arc::new(MemoryStore::new()));
    let app = http::app(&config, state);
    let created = runtime.block_on(post(
        &app,
        "/v1/sessions",
        json!({"uav_id": "prop", "start": {"x_m": 0.0, "y_m": 0.0}}).to_string(),
    ));
    assert_eq!(created.0, 201, "{}", created.1);
    let id = created.1["id"].as_str().unwrap().to_owned();
    (app, id)
}

/// Requests posted to the application so far, and how many were answered 2xx.
static POSTED: AtomicU64 = AtomicU64::new(0);
static ACCEPTED: AtomicU64 = AtomicU64::new(0);
/// A running tally on stderr every this many requests (seen with `--nocapture`).
const TALLY_EVERY: u64 = 1000;

async fn post(app: &axum::Router, path: &str, body: String) -> (u16, Value) {
    let request = Request::post(path)
        .header("content-type", "application/json")
        .body(Body::from(body))
        .unwrap();
    let response = app.clone().oneshot(request).await.unwrap();
    let status = response.status().as_u16();
    let accepted = ACCEPTED.fetch_add(u64::from(response.status().is_success()), Ordering::Relaxed)
        + u64::from(response.status().is_success());
    let posted = POSTED.fetch_add(1, Ordering::Relaxed) + 1;
    if posted.is_multiple_of(TALLY_EVERY) {
        eprintln!("proptest_wire: {posted} requests to the application, {accepted} of them 2xx");
    }
    let content_type = response
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_owned())
        .unwrap_or_default();
    let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
        .await
        .unwrap();
    let value: Value = serde_json::from_slice(&bytes).unwrap();
    if status >= 400 {
        assert_eq!(content_type, "application/problem+json", "{value}");
        assert!(value["code"].is_string(), "{value}");
    }
    (status, value)
}

/// What every answer must be: not a server error (but a solve timeout).
fn acceptable(status: u16, body: &Value) -> Result<(), TestCaseError> {
    prop_assert!(
        status < 500 || body["code"] == "solve_timeout",
        "{status}: {body}"
    );
    Ok(())
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn leg_and_locate_json_never_panics_the_contract(leg in leg_json(), locate in locate_json(), cut in prop::option::of(0_usize..2000)) {
        // Either a value or a problem; a problem of a readable body names its field.
        for text in [text_of(&leg, cut), text_of(&locate, cut)] {
            if let Err(p) = parse_json::<LegCreate>(text.as_bytes()) {
                prop_assert!(p.status == 400 || p.status == 422, "{p:?}");
            }
            if let Err(p) = parse_json::<LocateRequest>(text.as_bytes()) {
                prop_assert!(p.status == 400 || p.status == 422, "{p:?}");
                prop_assert!(p.status == 400 || p.field.is_some(), "{p:?}");
            }
        }
    }

    #[test]
    fn legs_posted_to_the_application_are_answered_never_with_a_server_error(legs in prop::collection::vec((leg_json(), prop::option::of(0_usize..1500)), 1..4)) {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let (app, id) = app_with_session(&runtime);
        let path = format!("/v1/sessions/{id}/legs");
        for (leg, cut) in &legs {
            let (status, body) = runtime.block_on(post(&app, &path, text_of(leg, *cut)));
            acceptable(status, &body)?;
            if status == 201 {
                let p = &body["estimate"]["position"];
                prop_assert!(p["x_m"].as_f64().is_some_and(f64::is_finite), "{body}");
            }
        }
    }

    #[test]
    fn locate_bodies_are_answered_never_with_a_server_error(locate in locate_json(), cut in prop::option::of(0_usize..1500)) {
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        let config = ServiceConfig::default();
        let app = http::app(&config, AppState::new(&config, Arc::new(MemoryStore::new())));
        let (status, body) = runtime.block_on(post(&app, "/v1/locate", text_of(&locate, cut)));
        acceptable(status, &body)?;
        if status == 200 {
            prop_assert!(body["estimate"]["x_m"].as_f64().is_some_and(f64::is_finite), "{body}");
        }
    }

    #[test]
    fn the_core_ingests_or_refuses_any_samples(raw in prop::collection::vec((number(), number(), number(), -250.0..80.0_f64), 0..40), seed in any::<u64>()) {
        let config = SessionConfig::default();
        let samples: Vec<Sample> = raw
            .iter()
            .map(|&(x, y, z, r)| Sample::new(Point3::new(x, y, z.abs().min(500.0)), r))
            .collect();
        let mut session = Session::new(config, Point3::new(0.0, 0.0, 0.0), seed).unwrap();
        if let Ok(leg) = ValidLeg::for_session(samples, &config) {
            if let Ok(outcome) = session.ingest_valid_leg(&leg) {
                let e = outcome.estimate;
                prop_assert!(e.x_m.is_finite() && e.y_m.is_finite() && e.z_m.is_finite(), "{e:?}");
                prop_assert_eq!(session.legs().len(), 1);
            } else {
                prop_assert!(session.legs().is_empty());
            }
        }
    }
}
