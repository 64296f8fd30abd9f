//! `spawn_app()`: the real server on `127.0.0.1:0`, in-process, and helpers
//! that wrap its endpoints.

use std::sync::Arc;
use std::time::Duration;

use reqwest::{Response, StatusCode};
use rssi_core::geometry::Point3;
use rssi_locator::client::ApiClient;
use rssi_locator::http::{self, AppState};
use rssi_locator::service::ServiceConfig;
use rssi_locator::simulation::{World, WorldConfig};
use rssi_locator::storage::{MemoryStore, SessionStore};
use rssi_locator::wire::{LegCreate, Position, SampleDto, SessionCreate, SessionView};
use serde_json::Value;

pub struct TestApp {
    pub base: String,
    pub http: reqwest::Client,
    pub api: ApiClient,
    pub state: AppState,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    server: Option<tokio::task::JoinHandle<std::io::Result<()>>>,
}

fn init_logs() {
    // Quiet unless TEST_LOG is set (e.g. TEST_LOG=debug).
    if let Ok(filter) = std::env::var("TEST_LOG") {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
            .with_test_writer()
            .try_init();
    }
}

pub async fn spawn_app() -> TestApp {
    spawn_app_with(ServiceConfig::default()).await
}

pub async fn spawn_app_with(config: ServiceConfig) -> TestApp {
    spawn_app_on(config, Arc::new(MemoryStore::new())).await
}

/// The server on a given store (e.g. a SQLite file in a temporary directory).
pub async fn spawn_app_on(config: ServiceConfig, store: Arc<dyn SessionStore>) -> TestApp {
    let state = AppState::new(&config, store);
    spawn_app_with_state(config, state).await
}

/// The server over a given state (e.g. one that requires API keys).
pub async fn spawn_app_with_state(config: ServiceConfig, state: AppState) -> TestApp {
    init_logs();
    let router = http::app(&config, state.clone());
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(http::serve(
        listener,
        router,
        state.clone(),
        async move {
            let _ = rx.await;
        },
        http::ServeOptions {
            not_ready: Duration::ZERO,
            drain: Duration::from_secs(5),
            ..http::ServeOptions::default()
        },
    ));
    let base = format!("http://{addr}");
    TestApp {
        http: reqwest::Client::new(),
        api: ApiClient::new(&base, Duration::from_secs(60)).unwrap(),
        base,
        state,
        shutdown: Some(tx),
        server: Some(server),
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// This server's helpers, each sending `key` as `Authorization: Bearer`
    /// (for a server that requires API keys).
    pub fn with_key(mut self, key: &str) -> Self {
        let mut headers = reqwest::header::HeaderMap::new();
        headers.insert(
            reqwest::header::AUTHORIZATION,
            reqwest::header::HeaderValue::from_str(&format!("Bearer {key}")).unwrap(),
        );
        self.http = reqwest::Client::builder()
            .default_headers(headers)
            .build()
            .unwrap();
        self.api = ApiClient::with_key(&self.base, Duration::from_secs(60), Some(key)).unwrap();
        self
    }

    /// POST a raw body with `Content-Type: application/json`.
    pub async fn post_raw(&self, path: &str, body: impl Into<reqwest::Body>) -> Response {
        self.http
            .post(self.url(path))
            .header("content-type", "application/json")
            .body(body)
            .send()
            .await
            .unwrap()
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> Response {
        self.post_raw(path, body.to_string()).await
    }

    pub async fn get(&self, path: &str) -> Response {
        self.http.get(self.url(path)).send().await.unwrap()
    }

    /// GET `path` and decode its JSON body, whatever the status.
    pub async fn get_json<T: serde::de::DeserializeOwned>(&self, path: &str) -> T {
        self.get(path).await.json().await.unwrap()
    }

    /// POST `leg` to session `id`, expect 201, and decode the answer.
    pub async fn post_leg_created<T: serde::de::DeserializeOwned>(
        &self,
        id: &str,
        leg: &LegCreate,
    ) -> T {
        let r = self
            .post_json(
                &format!("/v1/sessions/{id}/legs"),
                &serde_json::to_value(leg).unwrap(),
            )
            .await;
        assert_eq!(r.status(), 201);
        r.json().await.unwrap()
    }

    pub async fn create_session(&self, body: &SessionCreate) -> SessionView {
        self.api.create_session(body).await.unwrap()
    }

    /// Trigger a graceful shutdown and wait for the server to stop.
    pub async fn shutdown(mut self) -> std::io::Result<()> {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        match self.server.take() {
            Some(h) => h.await.unwrap(),
            None => Ok(()),
        }
    }
}

/// A problem response: its status, content type and body.
pub struct ProblemResponse {
    pub status: StatusCode,
    pub content_type: String,
    pub body: Value,
}

impl ProblemResponse {
    pub async fn from(r: Response) -> Self {
        let status = r.status();
        let content_type = r
            .headers()
            .get("content-type")
            .map(|v| v.to_str().unwrap().to_owned())
            .unwrap_or_default();
        let text = r.text().await.unwrap();
        let body = serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("error body is not JSON ({e}): {text}"));
        Self {
            status,
            content_type,
            body,
        }
    }

    /// Assert the RFC 9457 shape, the status and the code; returns the body.
    pub fn assert(&self, status: u16, code: &str) -> &Value {
        assert_eq!(self.status.as_u16(), status, "status of {}", self.body);
        assert_eq!(
            self.content_type, "application/problem+json",
            "{}",
            self.body
        );
        assert_eq!(self.body["code"], code, "{}", self.body);
        assert_eq!(
            self.body["type"],
            format!("urn:rssi-locator:problem:{code}"),
            "{}",
            self.body
        );
        assert_eq!(self.body["status"], status, "{}", self.body);
        assert!(self.body["title"].is_string(), "{}", self.body);
        assert!(
            self.body["detail"].as_str().is_some_and(|d| !d.is_empty()),
            "{}",
            self.body
        );
        &self.body
    }
}

/// Leg `sequence` flown from `from` to `to` in a seeded world.
pub fn leg_between(
    sequence: u64,
    from: Point3,
    to: Point3,
    source: Point3,
    seed: u64,
) -> LegCreate {
    let mut world = World::new(
        WorldConfig {
            source,
            ..WorldConfig::default()
        },
        seed,
    );
    LegCreate {
        sequence,
        samples: world
            .fly_leg(&from, &to, 10.0)
            .iter()
            .map(SampleDto::from)
            .collect(),
    }
}

pub fn point(p: &Position) -> Point3 {
    Point3::new(p.x_m, p.y_m, p.z_m)
}

/// The next leg of session `id` (a source at `source`): from where its last
/// leg ended (its start before leg 1) to its next waypoint.
pub async fn next_leg(app: &TestApp, id: &str, source: Point3) -> LegCreate {
    let s = app.api.get_session(id).await.unwrap();
    let legs = app.api.list_legs(id).await.unwrap();
    let from = match legs.items.last() {
        None => point(&s.start),
        Some(_) => {
            let detail: Value = app
                .get_json(&format!("/v1/sessions/{id}/legs/{}", legs.items.len()))
                .await;
            let last = detail["samples"]
                .as_array()
                .unwrap()
                .last()
                .unwrap()
                .clone();
            let p: Position = serde_json::from_value(last["position"].clone()).unwrap();
            point(&p)
        }
    };
    let to = point(s.next_waypoint.as_ref().expect("an active session"));
    leg_between(s.next_sequence, from, to, source, 1000 + s.next_sequence)
}

/// Post the next leg of session `id` (a source at `source`); its answer as JSON.
pub async fn post_next_leg(app: &TestApp, id: &str, source: Point3) -> Value {
    let leg = next_leg(app, id, source).await;
    app.post_leg_created(id, &leg).await
}

/// The value of the counter line `name` (labels included) in a Prometheus text page.
pub fn counter(metrics: &str, name: &str) -> u64 {
    metrics
        .lines()
        .find_map(|l| l.strip_prefix(name)?.trim().parse().ok())
        .unwrap_or_else(|| panic!("no {name} in {metrics}"))
}

/// Wait until `condition` (a state of the server) holds; panics after `limit`.
pub async fn wait_until(what: &str, limit: Duration, condition: impl Fn() -> bool) {
    let deadline = tokio::time::Instant::now() + limit;
    while !condition() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "waited {limit:?} in vain: {what}"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
}

/// `value` without the members that name a session or a time.
pub fn without_ids_and_times(mut value: Value) -> Value {
    fn strip(v: &mut Value) {
        match v {
            Value::Object(map) => {
                for key in [
                    "id",
                    "session_id",
                    "uav_id",
                    "created_at",
                    "updated_at",
                    "received_at",
                    "exported_at",
                    "links",
                ] {
                    map.remove(key);
                }
                map.values_mut().for_each(strip);
            }
            Value::Array(items) => items.iter_mut().for_each(strip),
            _ => {}
        }
    }
    strip(&mut value);
    value
}

/// The committed OpenAPI document, relative to the package root.
pub const COMMITTED_OPENAPI: &str = "openapi/openapi.json";

pub fn committed_openapi_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(COMMITTED_OPENAPI)
}

/// The text of the committed OpenAPI document.
pub fn committed_openapi_json() -> String {
    std::fs::read_to_string(committed_openapi_path())
        .unwrap_or_else(|e| panic!("cannot read {COMMITTED_OPENAPI}: {e}"))
}

#[path = "../common/raw_http.rs"]
mod raw_http;
pub use raw_http::{HeldRequest, split_response};

#[path = "../common/serve.rs"]
mod serve;
pub use serve::{BIN, Server};

#[path = "../common/temp_dir.rs"]
mod temp_dir;
pub use temp_dir::TempDir;
