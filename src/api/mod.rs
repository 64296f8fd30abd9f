//! The HTTP service: axum routes over the core, documented with utoipa.
//!
//! - [`dto`]: JSON shapes and their mapping to core types.
//! - [`problem`]: RFC 9457 errors; [`extract`]: extractors that reject with them.
//! - [`sessions`], [`legs`], [`export`], [`locate`], [`ops`]: handlers (`<resource>_<action>`).
//! - [`replay`]: session exports and their verified replay (shared with `rssi-locator replay`).
//! - [`solve`]: the bounded blocking pool; [`metrics`]: Prometheus text.
//! - [`client`]: a typed client of this API (used by `rssi-locator fly` and the tests).
#![expect(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~170-byte move per rejected request, next to the JSON it becomes"
)]

pub mod client;
pub mod dto;
pub mod export;
pub mod extract;
pub mod grid_caches;
pub mod legs;
pub mod locate;
pub mod metrics;
mod middleware;
pub mod ops;
pub mod problem;
pub mod replay;
pub mod sessions;
pub mod solve;
pub mod time;

use std::future::{Future, IntoFuture};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::storage::SessionStore;
use grid_caches::GridCaches;
use metrics::Metrics;
use problem::{Problem, ProblemCode};
use solve::SolvePool;

/// Service settings (the `serve` flags).
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Largest accepted request body, bytes (413 beyond).
    pub max_body_bytes: usize,
    /// Time limit of one solve, including the wait for a permit.
    pub solve_timeout: Duration,
    /// Solves that may run at once.
    pub solve_concurrency: usize,
    /// Largest accepted body of `POST /v1/sessions/import`, bytes (413 beyond).
    pub max_import_bytes: usize,
    /// Sessions whose batch grid sums are kept in memory between legs (0: none).
    pub grid_cache_sessions: usize,
}

/// Default body limit: 2 MiB, about 20 000 samples.
pub const DEFAULT_MAX_BODY_BYTES: usize = 2 * 1024 * 1024;
/// Default solve time limit.
pub const DEFAULT_SOLVE_TIMEOUT: Duration = Duration::from_secs(10);

/// Number of CPUs the process may use (1 when unknown).
pub fn available_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            solve_timeout: DEFAULT_SOLVE_TIMEOUT,
            solve_concurrency: available_cpus(),
            max_import_bytes: export::DEFAULT_MAX_IMPORT_BYTES,
            grid_cache_sessions: grid_caches::DEFAULT_GRID_CACHE_SESSIONS,
        }
    }
}

/// Shared state of every handler.
#[derive(Clone)]
pub struct AppState {
    inner: Arc<AppInner>,
}

struct AppInner {
    store: Arc<dyn SessionStore>,
    solver: SolvePool,
    metrics: Arc<Metrics>,
    draining: AtomicBool,
    openapi_json: String,
    max_import_bytes: usize,
    grid_caches: GridCaches,
}

impl AppState {
    pub fn new(config: &ServiceConfig, store: Arc<dyn SessionStore>) -> Self {
        let metrics = Arc::new(Metrics::new());
        let solver = SolvePool::new(
            config.solve_concurrency,
            config.solve_timeout,
            Arc::clone(&metrics),
        );
        Self {
            inner: Arc::new(AppInner {
                store,
                solver,
                metrics,
                draining: AtomicBool::new(false),
                openapi_json: openapi_json(),
                max_import_bytes: config.max_import_bytes,
                grid_caches: GridCaches::new(config.grid_cache_sessions),
            }),
        }
    }

    pub fn store(&self) -> &dyn SessionStore {
        self.inner.store.as_ref()
    }

    pub fn solver(&self) -> &SolvePool {
        &self.inner.solver
    }

    pub fn metrics(&self) -> &Metrics {
        &self.inner.metrics
    }

    /// The batch grid sums of recently flown sessions.
    pub fn grid_caches(&self) -> &GridCaches {
        &self.inner.grid_caches
    }

    /// Largest accepted body of `POST /v1/sessions/import`, bytes.
    pub fn max_import_bytes(&self) -> usize {
        self.inner.max_import_bytes
    }

    /// The served OpenAPI document.
    pub fn openapi_json(&self) -> &str {
        &self.inner.openapi_json
    }

    /// From now on `/readyz` answers 503 so that load balancers stop sending traffic.
    pub fn begin_drain(&self) {
        self.inner.draining.store(true, Ordering::SeqCst);
    }

    pub fn is_draining(&self) -> bool {
        self.inner.draining.load(Ordering::SeqCst)
    }
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "rssi-locator",
        description = "Localises a radio interference source from UAV RSSI samples. \
A session guides one UAV leg by leg: post each leg's samples, get the leg's own estimate, \
the session's fused estimate with covariance and 95 % error ellipse, and the next waypoint. \
Coordinates are metres in a local east-north-up frame; errors are RFC 9457 problem details \
(`application/problem+json`) with a stable `type` `urn:rssi-locator:problem:<code>`.",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "sessions", description = "One progressive localisation flight per UAV."),
        (name = "legs", description = "The legs of a session and their outcomes."),
        (name = "locate", description = "One-shot estimates without a session."),
        (name = "operations", description = "Health, readiness, metrics and this document."),
    ),
    components(schemas(Problem, ProblemCode))
)]
struct ApiDoc;

/// Every route, documented. Nothing is routed outside this function.
pub fn api_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(sessions::session_create, sessions::session_list))
        .routes(routes!(sessions::session_get, sessions::session_delete))
        .routes(routes!(export::session_export))
        .routes(routes!(export::session_import))
        .routes(routes!(legs::leg_create, legs::leg_list))
        .routes(routes!(legs::leg_get))
        .routes(routes!(locate::locate))
        .routes(routes!(ops::health))
        .routes(routes!(ops::ready))
        .routes(routes!(ops::metrics))
        .routes(routes!(ops::openapi_document))
}

/// The OpenAPI document the code generates.
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (_, mut doc) = api_router().split_for_parts();
    doc.info.version = env!("CARGO_PKG_VERSION").to_owned();
    doc
}

/// The OpenAPI document as committed in `openapi/openapi.json` (pretty, trailing newline).
pub fn openapi_json() -> String {
    match serde_json::to_string_pretty(&openapi()) {
        Ok(mut text) => {
            text.push('\n');
            text
        }
        Err(e) => format!("{{\"error\": \"OpenAPI serialisation failed: {e}\"}}\n"),
    }
}

/// The routes alone, without fallbacks or layers (for route-coverage tests).
pub fn bare_router(state: AppState) -> Router {
    let (router, _) = api_router().split_for_parts();
    router.with_state(state)
}

/// The complete application: routes, problem fallbacks, body limit, metrics and logs.
pub fn app(config: &ServiceConfig, state: AppState) -> Router {
    let (router, _) = api_router().split_for_parts();
    router
        .fallback(middleware::route_not_found)
        .method_not_allowed_fallback(middleware::method_not_allowed)
        .layer(DefaultBodyLimit::max(config.max_body_bytes))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            middleware::observe,
        ))
        .with_state(state)
}

/// Serve `router` on `listener` until `shutdown` resolves; then stop
/// accepting, mark the service not ready, and let in-flight requests finish
/// for at most `drain`.
pub async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
    drain: Duration,
) -> std::io::Result<()> {
    let (drain_tx, drain_rx) = tokio::sync::oneshot::channel::<()>();
    let signal = async move {
        shutdown.await;
        state.begin_drain();
        tracing::info!(
            shutdown.drain_ms = drain.as_millis() as u64,
            "shutting down: finishing in-flight requests"
        );
        let _ = drain_tx.send(());
    };
    let server = axum::serve(listener, router)
        .with_graceful_shutdown(signal)
        .into_future();
    let deadline = async move {
        if drain_rx.await.is_ok() {
            tokio::time::sleep(drain).await;
        } else {
            std::future::pending::<()>().await;
        }
    };
    tokio::select! {
        result = server => {
            tracing::info!("server stopped");
            result
        }
        () = deadline => {
            tracing::warn!("drain time passed with requests still in flight; closing them");
            Ok(())
        }
    }
}
