//! The committed OpenAPI document is what the code generates, and every
//! route of the router is in it (and answers).

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;

use rssi_locator::http::{self, AppState};
use rssi_locator::service::ServiceConfig;
use rssi_locator::storage::MemoryStore;
use serde_json::Value;

use crate::support::{
    COMMITTED_OPENAPI, committed_openapi_json, committed_openapi_path, spawn_app,
};

#[test]
fn generated_openapi_json_is_up_to_date() {
    let generated = http::openapi_json();
    if committed_openapi_json() != generated {
        if std::env::var_os("UPDATE_OPENAPI").is_some() {
            std::fs::write(committed_openapi_path(), &generated).unwrap();
            return;
        }
        panic!(
            "{COMMITTED_OPENAPI} is stale. Regenerate it with\n\n    cargo run -- openapi > {COMMITTED_OPENAPI}\n\n(or run this test with UPDATE_OPENAPI=1) and commit the result."
        );
    }
}

/// (path, methods) of every route the router serves, read from axum's
/// `Debug` output of the router before fallbacks and layers: axum has no
/// public route listing, and `Debug` prints each route id's path and `Allow` header.
fn router_routes() -> BTreeMap<String, BTreeSet<String>> {
    let state = AppState::new(&ServiceConfig::default(), Arc::new(MemoryStore::new()));
    let full = format!("{:?}", http::bare_router(state));
    // Only the main path router; the fallback router has route ids of its own.
    let start = full
        .find("path_router: PathRouter")
        .expect("axum's Router Debug layout");
    let end = full
        .find("fallback_router:")
        .expect("axum's Router Debug layout");
    let text = &full[start..end];
    let mut methods_by_id: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    let mut path_by_id: BTreeMap<String, String> = BTreeMap::new();
    let mut rest = text;
    while let Some(at) = rest.find("RouteId(") {
        rest = &rest[at + "RouteId(".len()..];
        let Some(close) = rest.find(')') else { break };
        let id = rest[..close].to_owned();
        let after = rest[close + 1..].trim_start_matches(':').trim_start();
        if let Some(quoted) = after.strip_prefix('"') {
            let end = quoted.find('"').unwrap();
            path_by_id.insert(id, quoted[..end].to_owned());
        } else if after.starts_with("MethodRouter") {
            let marker = "allow_header: Bytes(b\"";
            let start = after
                .find(marker)
                .expect("allow header in the Debug output")
                + marker.len();
            let end = after[start..].find('"').unwrap();
            let methods = after[start..start + end]
                .split(',')
                .filter(|m| *m != "HEAD") // axum adds HEAD to every GET
                .map(str::to_owned)
                .collect();
            methods_by_id.insert(id, methods);
        }
    }
    assert!(!path_by_id.is_empty(), "no routes parsed from {text}");
    path_by_id
        .into_iter()
        .map(|(id, path)| {
            let methods = methods_by_id.remove(&id).unwrap_or_default();
            (path, methods)
        })
        .collect()
}

/// (path, methods) of every operation in the committed document.
fn documented_routes() -> BTreeMap<String, BTreeSet<String>> {
    let doc: Value = serde_json::from_str(&committed_openapi_json()).unwrap();
    doc["paths"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(path, item)| {
            let methods = item
                .as_object()
                .unwrap()
                .keys()
                .filter(|k| ["get", "post", "put", "patch", "delete"].contains(&k.as_str()))
                .map(|k| k.to_ascii_uppercase())
                .collect();
            (path.clone(), methods)
        })
        .collect()
}

#[test]
fn every_route_in_the_router_is_in_the_document() {
    let routes = router_routes();
    let documented = documented_routes();
    assert_eq!(
        routes, documented,
        "router routes (left) and OpenAPI paths (right) differ"
    );
    for expected in [
        "/v1/sessions",
        "/v1/sessions/{id}",
        "/v1/sessions/{id}/legs",
        "/v1/sessions/{id}/legs/{sequence}",
        "/v1/sessions/{id}/export",
        "/v1/sessions/import",
        "/v1/locate",
        "/healthz",
        "/readyz",
        "/metrics",
        "/openapi.json",
    ] {
        assert!(routes.contains_key(expected), "{expected} is not routed");
    }
}

#[tokio::test]
async fn every_documented_operation_is_routed_and_documented_with_problems() {
    let app = spawn_app().await;
    // The served document is the committed file, to the byte.
    let served = app.get("/openapi.json").await.text().await.unwrap();
    assert!(
        served == committed_openapi_json(),
        "GET /openapi.json differs from {COMMITTED_OPENAPI}"
    );
    let doc: Value = serde_json::from_str(&served).unwrap();
    for (path, methods) in documented_routes() {
        let concrete = path
            .replace("{id}", "0123456789abcdef0123456789abcdef")
            .replace("{sequence}", "1");
        for method in methods {
            let m = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
            let r = app
                .http
                .request(m, app.url(&concrete))
                .send()
                .await
                .unwrap();
            let status = r.status();
            let body = r.text().await.unwrap();
            assert!(
                !body.contains("urn:rssi-locator:problem:not_found")
                    && !body.contains("urn:rssi-locator:problem:method_not_allowed"),
                "{method} {path} is documented but not routed: {status} {body}"
            );
            assert!(
                !status.is_server_error(),
                "{method} {path}: {status} {body}"
            );
        }
    }
    // Every error response in the document is a problem.
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            for (code, response) in op["responses"].as_object().unwrap() {
                if code.starts_with('4') || code.starts_with('5') {
                    assert!(
                        response["content"]
                            .get("application/problem+json")
                            .is_some(),
                        "{method} {path} {code} is not documented as a problem"
                    );
                }
            }
        }
    }
    // Every schema has a description or is a documented enum/object.
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    for name in [
        "SessionCreate",
        "LegCreate",
        "LegOutcomeView",
        "Problem",
        "LocateRequest",
        "SessionExport",
        "SampleDto",
        "Position",
    ] {
        assert!(schemas.contains_key(name), "{name} missing");
        assert!(
            schemas[name].get("description").is_some() || schemas[name].get("example").is_some(),
            "{name} undocumented"
        );
    }
}
