//! Every error is RFC 9457 `application/problem+json` with a stable type and
//! code, the offending field named for validation errors; never a 500 or
//! one of axum's plain-text rejections.

use rssi_locator::service::ServiceConfig;
use rssi_locator::wire::SessionCreate;
use serde_json::{Value, json};

use crate::support::{ProblemResponse, TestApp, spawn_app, spawn_app_with, split_response};

fn sample(x: f64, rssi: Value) -> Value {
    json!({"position": {"x_m": x, "y_m": 0.0, "z_m": 100.0}, "rssi_dbm": rssi})
}

fn leg(samples: Vec<Value>) -> Value {
    json!({"sequence": 1, "samples": samples})
}

fn good_samples() -> Vec<Value> {
    (0..11)
        .map(|k| sample(10.0 * k as f64, json!(-60.0 - k as f64 * 0.3)))
        .collect()
}

async fn new_session(app: &TestApp) -> String {
    app.create_session(&SessionCreate::new("uav-err", 0.0, 0.0))
        .await
        .id
}

async fn problem(r: reqwest::Response) -> ProblemResponse {
    ProblemResponse::from(r).await
}

#[tokio::test]
async fn malformed_json_is_400() {
    let app = spawn_app().await;
    let id = new_session(&app).await;
    for body in [
        r#"{"sequence": 1, "samples": ["#,
        "not json",
        "",
        r#"{"sequence":1,"samples":[]} trailing"#,
    ] {
        let p = problem(app.post_raw(&format!("/v1/sessions/{id}/legs"), body).await).await;
        p.assert(400, "malformed_json");
    }
    let p = problem(app.post_raw("/v1/sessions", "{").await).await;
    p.assert(400, "malformed_json");
}

#[tokio::test]
async fn wrong_types_missing_and_unknown_fields_are_422_with_a_pointer() {
    let app = spawn_app().await;
    let id = new_session(&app).await;
    let path = format!("/v1/sessions/{id}/legs");

    let mut samples = good_samples();
    samples[3]["rssi_dbm"] = json!("strong");
    let p = problem(app.post_json(&path, &leg(samples)).await).await;
    assert_eq!(
        p.assert(422, "invalid_body")["field"],
        "/samples/3/rssi_dbm"
    );

    let mut samples = good_samples();
    samples[2]["position"]
        .as_object_mut()
        .unwrap()
        .remove("z_m");
    let p = problem(app.post_json(&path, &leg(samples)).await).await;
    assert_eq!(
        p.assert(422, "invalid_body")["field"],
        "/samples/2/position/z_m"
    );

    let p = problem(
        app.post_json(&path, &json!({"samples": good_samples()}))
            .await,
    )
    .await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/sequence");

    let mut body = leg(good_samples());
    body["colour"] = json!("red");
    let p = problem(app.post_json(&path, &body).await).await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/colour");

    let p = problem(
        app.post_json(&path, &json!({"sequence": -1, "samples": []}))
            .await,
    )
    .await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/sequence");

    let p = problem(
        app.post_json(
            "/v1/sessions",
            &json!({"uav_id": "u", "start": {"x_m": 0.0, "y_m": 0.0}, "estimator": "magic"}),
        )
        .await,
    )
    .await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/estimator");

    let p = problem(app.post_json("/v1/sessions", &json!({"uav_id": "u"})).await).await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/start");

    let p = problem(
        app.post_json(
            "/v1/sessions",
            &json!({"uav_id": "has space", "start": {"x_m": 0.0, "y_m": 0.0}}),
        )
        .await,
    )
    .await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/uav_id");
}

#[tokio::test]
async fn non_finite_numbers_are_422() {
    let app = spawn_app().await;
    let id = new_session(&app).await;
    // JSON has no NaN or Infinity; a literal beyond f64 is how infinity arrives.
    let mut samples: Vec<String> = good_samples().iter().map(Value::to_string).collect();
    samples[4] =
        r#"{"position": {"x_m": 40.0, "y_m": 1e999, "z_m": 100.0}, "rssi_dbm": -61.0}"#.to_owned();
    let body = format!(r#"{{"sequence": 1, "samples": [{}]}}"#, samples.join(","));
    let p = problem(app.post_raw(&format!("/v1/sessions/{id}/legs"), body).await).await;
    assert_eq!(
        p.assert(422, "non_finite_number")["field"],
        "/samples/4/position/y_m"
    );

    for literal in ["NaN", "Infinity", "-Infinity"] {
        let body = format!(
            r#"{{"method": "pso_lm", "samples": [{{"position": {{"x_m": {literal}, "y_m": 0, "z_m": 100}}, "rssi_dbm": -60}}]}}"#
        );
        let p = problem(app.post_raw("/v1/locate", body).await).await;
        let body = p.assert(422, "non_finite_number");
        assert_eq!(
            body["field"], "/samples/0/position/x_m",
            "{literal}: {body}"
        );
    }

    let p = problem(
        app.post_raw(
            "/v1/sessions",
            r#"{"uav_id": "u", "start": {"x_m": -1e400, "y_m": 0}}"#,
        )
        .await,
    )
    .await;
    assert_eq!(p.assert(422, "non_finite_number")["field"], "/start/x_m");
}

#[tokio::test]
async fn samples_the_core_rejects_are_422_naming_the_sample() {
    let app = spawn_app().await;
    let id = new_session(&app).await;
    let path = format!("/v1/sessions/{id}/legs");

    let p = problem(
        app.post_json(&path, &leg(good_samples()[..2].to_vec()))
            .await,
    )
    .await;
    let body = p.assert(422, "too_few_samples");
    assert_eq!(body["field"], "/samples");
    assert!(body["detail"].as_str().unwrap().contains("at least 3"));

    let mut samples = good_samples();
    samples[5]["position"]["z_m"] = json!(0.0);
    let p = problem(app.post_json(&path, &leg(samples)).await).await;
    assert_eq!(
        p.assert(422, "altitude_not_positive")["field"],
        "/samples/5/position/z_m"
    );

    let mut samples = good_samples();
    samples[6]["rssi_dbm"] = json!(500.0);
    let p = problem(app.post_json(&path, &leg(samples)).await).await;
    assert_eq!(
        p.assert(422, "out_of_range")["field"],
        "/samples/6/rssi_dbm"
    );

    // A sample two ROI diagonals (3.5 km) outside the default 1250 m box:
    // a frame mix-up, not a flight.
    let mut samples = good_samples();
    samples[2]["position"]["x_m"] = json!(5000.0);
    let p = problem(app.post_json(&path, &leg(samples)).await).await;
    let body = p.assert(422, "out_of_range");
    assert_eq!(body["field"], "/samples/2/position");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("outside the region of interest"),
        "{body}"
    );

    let still: Vec<Value> = (0..5).map(|_| sample(3.0, json!(-60.0))).collect();
    let p = problem(app.post_json(&path, &leg(still)).await).await;
    p.assert(422, "degenerate_leg");

    // Nothing was stored by any of these.
    assert_eq!(app.api.get_session(&id).await.unwrap().legs_ingested, 0);

    // The same rules for a one-shot locate.
    let p = problem(
        app.post_json(
            "/v1/locate",
            &json!({"method": "batch_ml", "samples": good_samples()[..1].to_vec()}),
        )
        .await,
    )
    .await;
    p.assert(422, "too_few_samples");
}

#[tokio::test]
async fn invalid_configuration_is_422_naming_the_setting() {
    let app = spawn_app().await;
    let cases = [
        (
            json!({"flight": {"leg_length_m": -5.0}}),
            "/flight/leg_length_m",
        ),
        (
            json!({"roi": {"x_min_m": 10.0, "x_max_m": -10.0}}),
            "/roi/x_max_m",
        ),
        (
            json!({"channel": {"shadowing_sigma_db": 0.0}}),
            "/channel/shadowing_sigma_db",
        ),
        (
            json!({"solver": {"pso": {"particles": 0}}}),
            "/solver/pso/particles",
        ),
        (
            json!({"termination": {"max_legs": 0}}),
            "/termination/max_legs",
        ),
        (json!({"start": {"x_m": 5000.0, "y_m": 0.0}}), "/start"),
        (
            json!({"flight": {"heading_candidates": 1000000}}),
            "/flight/heading_candidates",
        ),
        (
            json!({"solver": {"pso": {"particles": 10000, "max_iterations": 100000}}}),
            "/solver/pso/max_iterations",
        ),
        (
            json!({"solver": {"batch": {"loss": {"kind": "huber", "threshold": 0.0}}}}),
            "/solver/batch/loss/threshold",
        ),
        (
            json!({"solver": {"batch": {"loss": {"kind": "cauchy", "scale": -1.0}}}}),
            "/solver/batch/loss/scale",
        ),
        (
            json!({"solver": {"batch": {"irls_iterations": 1001}}}),
            "/solver/batch/irls_iterations",
        ),
        (
            json!({"solver": {"batch": {"outlier_threshold_sigma": 0.0}}}),
            "/solver/batch/outlier_threshold_sigma",
        ),
        (
            json!({"solver": {"batch": {"decorrelation_m": 0.0}}}),
            "/solver/batch/decorrelation_m",
        ),
        (
            json!({"solver": {"batch": {"exponent_max_std": 0.0}}}),
            "/solver/batch/exponent_max_std",
        ),
        (
            json!({"solver": {"batch": {"exponent_scale_min": 1.0}}}),
            "/solver/batch/exponent_scale_min",
        ),
        (
            json!({"solver": {"batch": {"exponent_scale_max": 1.0}}}),
            "/solver/batch/exponent_scale_max",
        ),
        // Contradictory settings: no convergence could ever be declared.
        (
            json!({"termination": {"max_legs": 4, "min_legs": 6}}),
            "/termination/min_legs",
        ),
        (
            json!({"flight": {"min_leg_length_m": 300.0, "max_leg_length_m": 100.0}}),
            "/flight/min_leg_length_m",
        ),
        (
            json!({"termination": {"converge_max_radius95_m": 0.0}}),
            "/termination/converge_max_radius95_m",
        ),
    ];
    for (patch, field) in cases {
        let mut body = json!({"uav_id": "uav-cfg", "start": {"x_m": 0.0, "y_m": 0.0}});
        for (k, v) in patch.as_object().unwrap() {
            body[k] = v.clone();
        }
        let p = problem(app.post_json("/v1/sessions", &body).await).await;
        assert_eq!(p.assert(422, "invalid_config")["field"], field, "{body}");
    }
}

#[tokio::test]
async fn unknown_sessions_legs_and_routes_are_404_wrong_methods_405() {
    let app = spawn_app().await;
    let missing = "0123456789abcdef0123456789abcdef";
    for path in [
        format!("/v1/sessions/{missing}"),
        format!("/v1/sessions/{missing}/legs"),
        "/v1/sessions/not-an-id".to_owned(),
    ] {
        problem(app.get(&path).await)
            .await
            .assert(404, "session_not_found");
    }
    let p = problem(
        app.post_json(
            &format!("/v1/sessions/{missing}/legs"),
            &leg(good_samples()),
        )
        .await,
    )
    .await;
    p.assert(404, "session_not_found");
    let d = app
        .http
        .delete(app.url(&format!("/v1/sessions/{missing}")))
        .send()
        .await
        .unwrap();
    problem(d).await.assert(404, "session_not_found");

    let id = new_session(&app).await;
    problem(app.get(&format!("/v1/sessions/{id}/legs/1")).await)
        .await
        .assert(404, "leg_not_found");
    problem(app.get(&format!("/v1/sessions/{id}/legs/0")).await)
        .await
        .assert(404, "leg_not_found");
    problem(app.get(&format!("/v1/sessions/{id}/legs/first")).await)
        .await
        .assert(400, "invalid_parameter");

    problem(app.get("/v2/nothing").await)
        .await
        .assert(404, "not_found");
    problem(app.get("/").await).await.assert(404, "not_found");

    let r = app.http.put(app.url("/v1/sessions")).send().await.unwrap();
    let allow = r.headers()["allow"].to_str().unwrap().to_owned();
    assert!(allow.contains("POST") && allow.contains("GET"), "{allow}");
    problem(r).await.assert(405, "method_not_allowed");
    let r = app.http.delete(app.url("/healthz")).send().await.unwrap();
    problem(r).await.assert(405, "method_not_allowed");
}

#[tokio::test]
async fn bad_query_parameters_are_400_naming_them() {
    let app = spawn_app().await;
    for (query, field) in [
        ("limit=abc", "limit"),
        ("limit=0", "limit"),
        ("limit=100000", "limit"),
        ("offset=-1", "offset"),
        ("status=flying", "status"),
        ("uav_id=a%20b", "uav_id"),
        ("colour=red", "colour"),
    ] {
        let p = problem(app.get(&format!("/v1/sessions?{query}")).await).await;
        assert_eq!(
            p.assert(400, "invalid_parameter")["field"],
            field,
            "{query}"
        );
    }
}

#[tokio::test]
async fn wrong_content_type_is_415_and_oversized_bodies_413() {
    let app = spawn_app_with(ServiceConfig {
        max_body_bytes: 4096,
        ..ServiceConfig::default()
    })
    .await;
    let r = app
        .http
        .post(app.url("/v1/sessions"))
        .header("content-type", "text/plain")
        .body(r#"{"uav_id": "u", "start": {"x_m": 0, "y_m": 0}}"#)
        .send()
        .await
        .unwrap();
    problem(r).await.assert(415, "unsupported_media_type");
    let r = app
        .http
        .post(app.url("/v1/locate"))
        .body("{}")
        .send()
        .await
        .unwrap();
    problem(r).await.assert(415, "unsupported_media_type");

    let many: Vec<Value> = (0..200).map(|k| sample(k as f64, json!(-60.0))).collect();
    let body = json!({"method": "weighted_centroid", "samples": many}).to_string();
    assert!(body.len() > 4096);
    let p = problem(app.post_raw("/v1/locate", body.clone()).await).await;
    p.assert(413, "payload_too_large");
    // Without a Content-Length (chunked), the limit holds too.
    let (status, head, text) = chunked_post(&app, "/v1/locate", body.as_bytes()).await;
    assert_eq!(status, 413, "{head}\n{text}");
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: application/problem+json"),
        "{head}"
    );
    assert!(
        text.contains("urn:rssi-locator:problem:payload_too_large"),
        "{text}"
    );
}

/// POST `body` with `Transfer-Encoding: chunked` over a raw socket; returns
/// the status, the head and the body text (de-chunking skipped: errors are small).
async fn chunked_post(app: &TestApp, path: &str, body: &[u8]) -> (u16, String, String) {
    let addr = app.base.trim_start_matches("http://").to_owned();
    let path = path.to_owned();
    let body = body.to_vec();
    tokio::task::spawn_blocking(move || chunked_post_blocking(&addr, &path, &body))
        .await
        .unwrap()
}

fn chunked_post_blocking(addr: &str, path: &str, body: &[u8]) -> (u16, String, String) {
    use std::io::{Read, Write};
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    let mut request = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
    )
    .into_bytes();
    for chunk in body.chunks(1000) {
        request.extend_from_slice(format!("{:x}\r\n", chunk.len()).as_bytes());
        request.extend_from_slice(chunk);
        request.extend_from_slice(b"\r\n");
    }
    request.extend_from_slice(b"0\r\n\r\n");
    // The server may answer and close before reading everything.
    let _ = stream.write_all(&request);
    let mut response = Vec::new();
    let _ = stream.read_to_end(&mut response);
    split_response(&response)
}

#[tokio::test]
async fn locate_answers_every_method_and_no_estimate_is_422() {
    let app = spawn_app().await;
    let samples: Vec<Value> = (0..21)
        .map(|k| {
            let x = -100.0 + 10.0 * k as f64;
            let d = ((x - 50.0).powi(2) + 80.0f64.powi(2) + 100.0f64.powi(2)).sqrt();
            sample(x, json!(-20.0 - 27.0 * d.log10()))
        })
        .collect();
    for method in ["pso_lm", "batch_ml", "trilateration", "weighted_centroid"] {
        let r = app
            .post_json(
                "/v1/locate",
                &json!({"method": method, "samples": samples, "seed": 5}),
            )
            .await;
        assert_eq!(r.status(), 200, "{method}");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["method"], method);
        assert_eq!(body["seed"], 5);
        assert_eq!(body["sample_count"], 21);
        assert!(body["estimate"]["x_m"].is_f64(), "{body}");
        let has_cov = matches!(method, "pso_lm" | "batch_ml");
        assert_eq!(
            body.get("covariance").is_some(),
            has_cov,
            "{method}: {body}"
        );
    }
    let p = problem(
        app.post_json(
            "/v1/locate",
            &json!({"method": "guess", "samples": samples}),
        )
        .await,
    )
    .await;
    assert_eq!(p.assert(422, "invalid_body")["field"], "/method");

    // Equal RSSI everywhere: every distance ratio is exactly 1, so each
    // triple's two Apollonius loci are the perpendicular bisectors of two
    // pairs of samples on one line, parallel lines that never meet. No triple
    // has a solution: trilateration must answer 422, never an estimate.
    let flat: Vec<Value> = (0..6)
        .map(|k| sample(10.0 * k as f64, json!(-60.0)))
        .collect();
    let p = problem(
        app.post_json(
            "/v1/locate",
            &json!({"method": "trilateration", "samples": flat}),
        )
        .await,
    )
    .await;
    assert_eq!(p.assert(422, "no_estimate")["field"], "/samples");
}

#[tokio::test]
async fn no_fly_zones_are_validated_and_respected() {
    let app = spawn_app().await;
    // A start inside a zone, and a zone of two vertices, are rejected with the field named.
    let inside = json!({"uav_id": "nfz-1", "start": {"x_m": 0.0, "y_m": 0.0},
        "no_fly_zones": [{"vertices_m": [[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]]}]});
    let p = problem(app.post_json("/v1/sessions", &inside).await).await;
    assert_eq!(p.assert(422, "invalid_config")["field"], "/start");
    let degenerate = json!({"uav_id": "nfz-2", "start": {"x_m": 0.0, "y_m": 0.0},
        "no_fly_zones": [{"vertices_m": [[100.0, 100.0], [200.0, 100.0]]}]});
    let p = problem(app.post_json("/v1/sessions", &degenerate).await).await;
    assert_eq!(
        p.assert(422, "invalid_config")["field"],
        "/no_fly_zones/0/vertices_m"
    );
    // A zone covering every heading but one: the first waypoint avoids it.
    let ring = json!({"uav_id": "nfz-3", "start": {"x_m": 0.0, "y_m": 0.0}, "seed": 3,
        "no_fly_zones": [{"vertices_m": [[-300.0, -300.0], [300.0, -300.0], [300.0, -20.0], [-300.0, -20.0]]}]});
    let r = app.post_json("/v1/sessions", &ring).await;
    assert_eq!(r.status(), 201);
    let v: Value = r.json().await.unwrap();
    let w = &v["next_waypoint"];
    assert!(
        w["y_m"].as_f64().unwrap() > -20.0,
        "first waypoint {w} lies in the zone"
    );
}
