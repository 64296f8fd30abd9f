//! Authentication and tenants (issue 12): API keys, roles, isolation of one
//! tenant's sessions from another's, the start rule without keys, and the
//! `keys` subcommand against a running server.

use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use reqwest::StatusCode;
use rssi_locator::auth::{Role, generate_key};
use rssi_locator::http::AppState;
use rssi_locator::service::ServiceConfig;
use rssi_locator::storage::{KeyStore, MemoryStore};
use rssi_locator::wire::{SessionCreate, SessionView};
use serde_json::Value;

use crate::support::{
    BIN, ProblemResponse, Server, TempDir, TestApp, leg_between, point, spawn_app_with_state,
};

/// A server that requires keys, over one memory store holding both the
/// sessions and the keys; returns it with the keys' store.
async fn app_with_keys(config: ServiceConfig) -> (TestApp, Arc<MemoryStore>) {
    let store = Arc::new(MemoryStore::new());
    let state = AppState::with_keys(&config, store.clone(), store.clone(), true);
    (spawn_app_with_state(config, state).await, store)
}

/// A new key of `tenant` with `role` in `keys`: (the key, its id).
async fn key(keys: &MemoryStore, tenant: &str, role: Role) -> (String, String) {
    let (secret, record) = generate_key(tenant, role, 1).unwrap();
    let id = record.id.clone();
    keys.create_key(record).await.unwrap();
    (secret, id)
}

async fn send(
    app: &TestApp,
    method: reqwest::Method,
    path: &str,
    key: Option<&str>,
    body: Option<&Value>,
) -> reqwest::Response {
    let mut request = app.http.request(method, app.url(path));
    if let Some(key) = key {
        request = request.bearer_auth(key);
    }
    if let Some(body) = body {
        request = request
            .header("content-type", "application/json")
            .body(body.to_string());
    }
    request.send().await.unwrap()
}

async fn create(app: &TestApp, key: &str, uav: &str) -> SessionView {
    let body = serde_json::to_value(SessionCreate::new(uav, 0.0, 0.0)).unwrap();
    let r = send(
        app,
        reqwest::Method::POST,
        "/v1/sessions",
        Some(key),
        Some(&body),
    )
    .await;
    assert_eq!(r.status(), StatusCode::CREATED);
    r.json().await.unwrap()
}

fn first_leg(s: &SessionView) -> Value {
    let leg = leg_between(
        1,
        point(&s.start),
        point(&s.first_waypoint),
        rssi_core::geometry::Point3::new(200.0, 150.0, 0.0),
        7,
    );
    serde_json::to_value(leg).unwrap()
}

#[tokio::test]
async fn another_tenants_session_is_404_for_every_operation_and_stays_intact() {
    let (app, keys) = app_with_keys(ServiceConfig::default()).await;
    let (a, _) = key(&keys, "acme", Role::Write).await;
    let (b, _) = key(&keys, "rival", Role::Admin).await;
    let s = create(&app, &a, "uav-1").await;
    let id = &s.id;
    let leg = first_leg(&s);

    // What a session that does not exist answers, for comparison.
    let missing = "0123456789abcdef0123456789abcdef";
    let absent = ProblemResponse::from(
        send(
            &app,
            reqwest::Method::GET,
            &format!("/v1/sessions/{missing}"),
            Some(&b),
            None,
        )
        .await,
    )
    .await;
    absent.assert(404, "session_not_found");

    use reqwest::Method;
    let attempts: [(Method, String, Option<&Value>); 6] = [
        (Method::GET, format!("/v1/sessions/{id}"), None),
        (Method::GET, format!("/v1/sessions/{id}/legs"), None),
        (Method::GET, format!("/v1/sessions/{id}/legs/1"), None),
        (Method::GET, format!("/v1/sessions/{id}/export"), None),
        (Method::POST, format!("/v1/sessions/{id}/legs"), Some(&leg)),
        (Method::DELETE, format!("/v1/sessions/{id}"), None),
    ];
    for (method, path, body) in &attempts {
        let r = send(&app, method.clone(), path, Some(&b), *body).await;
        let p = ProblemResponse::from(r).await;
        let body = p.assert(404, "session_not_found");
        // Word for word what a missing session says (its id aside).
        assert_eq!(
            body["detail"]
                .as_str()
                .unwrap()
                .replace(id.as_str(), missing),
            absent.body["detail"],
            "{method} {path}"
        );
    }
    // The rival's list is empty; the same UAV name is free for it (no 409
    // that would name the other tenant's session).
    let list: Value = send(&app, Method::GET, "/v1/sessions", Some(&b), None)
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(list["total"], 0, "{list}");
    assert_eq!(list["items"].as_array().unwrap().len(), 0);
    let theirs = create(&app, &b, "uav-1").await;
    assert_ne!(theirs.id, s.id);

    // The owner sees its session untouched and flies on.
    let mine: SessionView = send(
        &app,
        Method::GET,
        &format!("/v1/sessions/{id}"),
        Some(&a),
        None,
    )
    .await
    .json()
    .await
    .unwrap();
    assert_eq!(mine, s, "nothing the rival did changed it");
    let r = send(
        &app,
        Method::POST,
        &format!("/v1/sessions/{id}/legs"),
        Some(&a),
        Some(&leg),
    )
    .await;
    assert_eq!(r.status(), StatusCode::CREATED);
    let list: Value = send(&app, Method::GET, "/v1/sessions", Some(&a), None)
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(list["total"], 1, "{list}");
    assert_eq!(list["items"][0]["id"], s.id.as_str());
    let r = send(
        &app,
        Method::GET,
        &format!("/v1/sessions/{id}/export"),
        Some(&a),
        None,
    )
    .await;
    assert_eq!(r.status(), StatusCode::OK);
    let r = send(
        &app,
        Method::DELETE,
        &format!("/v1/sessions/{id}"),
        Some(&a),
        None,
    )
    .await;
    assert_eq!(r.status(), StatusCode::NO_CONTENT);
}

#[tokio::test]
async fn absent_malformed_wrong_and_revoked_keys_are_401_problems() {
    let (app, keys) = app_with_keys(ServiceConfig::default()).await;
    let (good, good_id) = key(&keys, "acme", Role::Write).await;
    let (other, _) = generate_key("acme", Role::Write, 1).unwrap();
    let cases: [(&str, Option<String>); 5] = [
        ("absent", None),
        ("basic", Some("Basic dXNlcjpwYXNz".to_owned())),
        ("empty bearer", Some("Bearer ".to_owned())),
        ("never stored", Some(format!("Bearer {other}"))),
        (
            "truncated",
            Some(format!("Bearer {}", &good[..good.len() - 1])),
        ),
    ];
    for (what, header) in cases {
        let mut r = app.http.get(app.url("/v1/sessions"));
        if let Some(h) = header {
            r = r.header("authorization", h);
        }
        let r = r.send().await.unwrap();
        assert_eq!(r.headers()["www-authenticate"], "Bearer", "{what}");
        let p = ProblemResponse::from(r).await;
        assert_eq!(
            p.assert(401, "unauthorized")["field"],
            "Authorization",
            "{what}"
        );
    }
    let r = send(
        &app,
        reqwest::Method::GET,
        "/v1/sessions",
        Some(&good),
        None,
    )
    .await;
    assert_eq!(r.status(), StatusCode::OK);
    // Probes and the document need no key.
    for path in ["/healthz", "/readyz", "/openapi.json"] {
        assert_eq!(app.get(path).await.status(), StatusCode::OK, "{path}");
    }
    assert!(keys.revoke_key(&good_id, 2).await.unwrap());
    let r = send(
        &app,
        reqwest::Method::GET,
        "/v1/sessions",
        Some(&good),
        None,
    )
    .await;
    let p = ProblemResponse::from(r).await;
    assert!(
        p.assert(401, "unauthorized")["detail"]
            .as_str()
            .unwrap()
            .contains("revoked")
    );
}

#[tokio::test]
async fn roles_read_cannot_write_and_only_admin_reads_metrics() {
    let (app, keys) = app_with_keys(ServiceConfig::default()).await;
    let (read, _) = key(&keys, "acme", Role::Read).await;
    let (write, _) = key(&keys, "acme", Role::Write).await;
    let (admin, _) = key(&keys, "acme", Role::Admin).await;
    let s = create(&app, &write, "uav-1").await;
    use reqwest::Method;
    let body = serde_json::to_value(SessionCreate::new("uav-2", 0.0, 0.0)).unwrap();
    let leg = first_leg(&s);
    let refused: [(Method, String, Option<&Value>); 4] = [
        (Method::POST, "/v1/sessions".to_owned(), Some(&body)),
        (
            Method::POST,
            format!("/v1/sessions/{}/legs", s.id),
            Some(&leg),
        ),
        (Method::DELETE, format!("/v1/sessions/{}", s.id), None),
        (Method::GET, "/metrics".to_owned(), None),
    ];
    for (method, path, body) in &refused {
        let p =
            ProblemResponse::from(send(&app, method.clone(), path, Some(&read), *body).await).await;
        p.assert(403, "forbidden");
    }
    // Reading works, and nothing was changed by the refusals.
    let r = send(
        &app,
        Method::GET,
        &format!("/v1/sessions/{}", s.id),
        Some(&read),
        None,
    )
    .await;
    assert_eq!(r.status(), StatusCode::OK);
    let seen: SessionView = r.json().await.unwrap();
    assert_eq!(seen, s);
    let list: Value = send(&app, Method::GET, "/v1/sessions", Some(&read), None)
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(list["total"], 1);
    let p =
        ProblemResponse::from(send(&app, Method::GET, "/metrics", Some(&write), None).await).await;
    p.assert(403, "forbidden");
    let r = send(&app, Method::GET, "/metrics", Some(&admin), None).await;
    assert_eq!(r.status(), StatusCode::OK);
}

#[tokio::test]
async fn a_tenant_over_its_rate_limit_is_429_and_others_are_not() {
    let config = ServiceConfig {
        rate_limit_per_s: 1,
        rate_limit_burst: 3,
        ..ServiceConfig::default()
    };
    let (app, keys) = app_with_keys(config).await;
    let (a, _) = key(&keys, "acme", Role::Read).await;
    let (b, _) = key(&keys, "rival", Role::Read).await;
    for _ in 0..3 {
        let r = send(&app, reqwest::Method::GET, "/v1/sessions", Some(&a), None).await;
        assert_eq!(r.status(), StatusCode::OK);
    }
    let r = send(&app, reqwest::Method::GET, "/v1/sessions", Some(&a), None).await;
    let wait: u64 = r.headers()["retry-after"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(wait, 1, "a second at most at 1 request per second");
    ProblemResponse::from(r).await.assert(429, "rate_limited");
    let r = send(&app, reqwest::Method::GET, "/v1/sessions", Some(&b), None).await;
    assert_eq!(r.status(), StatusCode::OK, "another tenant is not limited");
}

#[test]
fn serve_refuses_a_non_loopback_address_without_keys_unless_told() {
    let out = Command::new(BIN)
        .args([
            "serve",
            "--listen",
            "0.0.0.0:0",
            "--database-url",
            "memory:",
        ])
        .env_remove("RSSI_LOCATOR_INSECURE_NO_AUTH")
        .stdout(Stdio::null())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("refusing to serve on 0.0.0.0:0 without API keys"),
        "{stderr}"
    );
    // With the explicit opt-out it serves (and says it is unauthenticated):
    // the flag, or its variable as a container sets it (`1`, `true`).
    for (flag, env) in [
        (Some("--insecure-no-auth"), None),
        (None, Some("1")),
        (None, Some("true")),
    ] {
        let mut command = Command::new(BIN);
        command
            .args([
                "serve",
                "--listen",
                "0.0.0.0:0",
                "--database-url",
                "memory:",
                "--log-format",
                "json",
            ])
            .args(flag)
            .env_remove("RSSI_LOCATOR_INSECURE_NO_AUTH");
        if let Some(value) = env {
            command.env("RSSI_LOCATOR_INSECURE_NO_AUTH", value);
        }
        let mut child = command
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let (mut warned, mut serving) = (false, false);
        for line in std::io::BufRead::lines(std::io::BufReader::new(stderr)).map_while(Result::ok) {
            warned |= line.contains("WITHOUT authentication");
            if line.contains("rssi-locator serving") {
                serving = true;
                break;
            }
        }
        let _ = child.kill();
        let _ = child.wait();
        assert!(serving, "{flag:?} {env:?}: the server starts");
        assert!(warned, "{flag:?} {env:?}: the open server logs a warning");
    }
    // `0` is not the opt-out.
    let out = Command::new(BIN)
        .args([
            "serve",
            "--listen",
            "0.0.0.0:0",
            "--database-url",
            "memory:",
        ])
        .env("RSSI_LOCATOR_INSECURE_NO_AUTH", "0")
        .stdout(Stdio::null())
        .output()
        .unwrap();
    assert!(
        !out.status.success(),
        "RSSI_LOCATOR_INSECURE_NO_AUTH=0 still refuses"
    );
}

fn keys_cli(url: &str, args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .arg("keys")
        .args(args)
        .args(["--database-url", url])
        .output()
        .unwrap()
}

#[tokio::test]
async fn keys_create_list_revoke_round_trip_beside_a_running_server() {
    let dir = TempDir::new("keys");
    let url = dir.sqlite_url();
    let out = keys_cli(&url, &["create", "--tenant", "acme", "--role", "write"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let secret = String::from_utf8(out.stdout).unwrap().trim().to_owned();
    assert!(secret.starts_with("rsl_") && secret.len() == 68, "{secret}");
    let listed = String::from_utf8(keys_cli(&url, &["list"]).stdout).unwrap();
    let row: Vec<&str> = listed.lines().nth(1).unwrap().split('\t').collect();
    let id = row[0].to_owned();
    assert!(id.starts_with("key_"), "{listed}");
    assert_eq!(&row[1..3], ["acme", "write"], "{listed}");
    assert_eq!(row[4], "-", "not revoked yet");
    assert!(
        !listed.contains(&secret[4..]),
        "the key itself is never listed"
    );
    // Neither the database nor its write-ahead log holds the key.
    for entry in std::fs::read_dir(&dir.0).unwrap() {
        let bytes = std::fs::read(entry.unwrap().path()).unwrap();
        assert!(
            !bytes.windows(64).any(|w| w == &secret.as_bytes()[4..]),
            "the store holds the key's hash only"
        );
    }

    // A server on this store requires keys (there is one) and logs who asked.
    let server = Server::spawn(&["--database-url", &url], |_| {});
    let http = reqwest::Client::new();
    let sessions = format!("{}/v1/sessions", server.base);
    assert_eq!(
        http.get(&sessions).send().await.unwrap().status(),
        StatusCode::UNAUTHORIZED
    );
    let r = http
        .get(&sessions)
        .bearer_auth(&secret)
        .header("x-request-id", "auth-round-trip")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let line = server.wait_for_log("the access log line", Duration::from_secs(10), |l| {
        l["message"] == "request" && l["span"]["http.request_id"] == "auth-round-trip"
    });
    assert_eq!(line["tenant"], "acme", "{line}");
    assert!(
        line["client.address"]
            .as_str()
            .is_some_and(|a| a.starts_with("127.0.0.1:")),
        "{line}"
    );

    // Revoked while the server runs: the next request is refused.
    let out = keys_cli(&url, &["revoke", &id]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r = http
        .get(&sessions)
        .bearer_auth(&secret)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    let listed = String::from_utf8(keys_cli(&url, &["list"]).stdout).unwrap();
    let row: Vec<&str> = listed.lines().nth(1).unwrap().split('\t').collect();
    assert_ne!(row[4], "-", "revoked at a time: {listed}");
    let again = keys_cli(&url, &["revoke", &id]);
    assert!(
        !again.status.success(),
        "a second revoke says there is no active key"
    );
    let memory = keys_cli("memory:", &["list"]);
    assert!(!memory.status.success());
}

#[tokio::test]
async fn cors_is_off_by_default_and_answers_only_the_configured_origin() {
    let preflight = |app: &TestApp, origin: &str| {
        app.http
            .request(reqwest::Method::OPTIONS, app.url("/v1/sessions"))
            .header("origin", origin)
            .header("access-control-request-method", "POST")
            .header(
                "access-control-request-headers",
                "authorization, content-type",
            )
            .send()
    };
    let (plain, _) = app_with_keys(ServiceConfig::default()).await;
    let r = preflight(&plain, "https://ops.example.com").await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());

    let (app, keys) = app_with_keys(ServiceConfig {
        cors_origins: vec!["https://ops.example.com".to_owned()],
        ..ServiceConfig::default()
    })
    .await;
    let r = preflight(&app, "https://ops.example.com").await.unwrap();
    assert!(r.status().is_success(), "{}", r.status());
    assert_eq!(
        r.headers()["access-control-allow-origin"],
        "https://ops.example.com"
    );
    let allowed = r.headers()["access-control-allow-headers"]
        .to_str()
        .unwrap()
        .to_ascii_lowercase();
    assert!(allowed.contains("authorization"), "{allowed}");
    let r = preflight(&app, "https://evil.example.com").await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    // The real request still needs its key.
    let r = app
        .http
        .get(app.url("/v1/sessions"))
        .header("origin", "https://ops.example.com")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    assert_eq!(
        r.headers()["access-control-allow-origin"],
        "https://ops.example.com"
    );
    let (k, _) = key(&keys, "acme", Role::Read).await;
    let r = send(&app, reqwest::Method::GET, "/v1/sessions", Some(&k), None).await;
    assert_eq!(r.status(), StatusCode::OK);
}
