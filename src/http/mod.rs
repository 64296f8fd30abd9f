//! The HTTP layer: axum routes over the use cases of [`crate::service`],
//! documented with utoipa. Handlers are thin: they take the request apart
//! (extractors that reject with problems), call one use case and answer its
//! result or the problem of its error.
//!
//! - [`sessions`], [`legs`], [`export`], [`locate`], [`ops`], [`events`]: handlers (`<resource>_<action>`).
//! - [`ui`]: the live pages, embedded.
//! - [`problem`]: problems as responses, and `From<ServiceError> for Problem`.
//! - [`extract`]: extractors whose rejections are problems.
//! - [`middleware`]: request ids, access logs, request metrics, problem fallbacks.
#![allow(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~180-byte move per rejected request, next to the JSON it becomes"
)]
#![expect(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~170-byte move per rejected request, next to the JSON it becomes"
)]

pub mod auth;
pub mod events;
pub mod export;
pub mod extract;
pub mod legs;
pub mod locate;
mod middleware;
pub mod ops;
pub mod problem;
pub mod sessions;
pub mod ui;

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use crate::service::Service;
use crate::service::metrics::Metrics;
pub use crate::service::{
    DEFAULT_MAX_BODY_BYTES, DEFAULT_SOLVE_TIMEOUT, ServiceConfig, available_cpus,
};
use crate::storage::SessionStore;
use crate::wire::problem::{Problem, ProblemCode};

/// Shared state of every handler: the service, and what only HTTP needs
/// (the drain flag behind `/readyz`, the served OpenAPI document).
#[derive(Clone)]
pub struct AppState {
    inner: Arc<AppInner>,
}

struct AppInner {
    service: Service,
    draining: AtomicBool,
    openapi_json: String,
    authenticator: crate::auth::Authenticator,
    limiter: crate::auth::TenantLimiter,
}

impl AppState {
    /// A server without keys (every request is the `default` tenant's, as
    /// on loopback): for tests and embedding.
    pub fn new(config: &ServiceConfig, store: Arc<dyn SessionStore>) -> Self {
        let keys = Arc::new(crate::storage::MemoryStore::new());
        Self::with_keys(config, store, keys, false)
    }

    /// A server whose requests are authenticated against `keys`;
    /// `require_keys: false` serves requests without a key as the `default`
    /// tenant (see [`crate::auth::start_rule`]).
    pub fn with_keys(
        config: &ServiceConfig,
        store: Arc<dyn SessionStore>,
        keys: Arc<dyn crate::storage::KeyStore>,
        require_keys: bool,
    ) -> Self {
        Self {
            inner: Arc::new(AppInner {
                service: Service::new(config, store),
                draining: AtomicBool::new(false),
                openapi_json: openapi_json(),
                authenticator: crate::auth::Authenticator::new(keys, require_keys),
                limiter: crate::auth::TenantLimiter::new(
                    config.rate_limit_per_s,
                    config.rate_limit_burst,
                ),
            }),
        }
    }

    /// Who sent a request.
    pub fn authenticator(&self) -> &crate::auth::Authenticator {
        &self.inner.authenticator
    }

    /// The per-tenant rate limits.
    pub fn limiter(&self) -> &crate::auth::TenantLimiter {
        &self.inner.limiter
    }

    /// The use cases.
    pub fn service(&self) -> &Service {
        &self.inner.service
    }

    pub fn store(&self) -> &dyn SessionStore {
        self.inner.service.store()
    }

    pub fn metrics(&self) -> &Metrics {
        self.inner.service.metrics()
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

/// Version of the API contract (`info.version` of the OpenAPI document):
/// bumped on every change of the contract and recorded in CHANGELOG.md,
/// independent of the crate's version.
pub const API_VERSION: &str = "0.2.0";

#[derive(OpenApi)]
#[openapi(
    info(
        title = "rssi-locator",
        description = "Localises a radio interference source from UAV RSSI samples. \
A session guides one UAV leg by leg: post each leg's samples, get the leg's own estimate, \
the session's fused estimate with covariance and 95 % error ellipse, and the next waypoint. \
Coordinates are metres in a local east-north-up frame, or, in a session declaring a `wgs84` \
`frame`, WGS84 latitude/longitude in and both frames out (the map exports need a declared origin); \
errors are RFC 9457 problem details \
(`application/problem+json`) with a stable `type` `urn:rssi-locator:problem:<code>`.",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "sessions", description = "One progressive localisation flight per UAV."),
        (name = "legs", description = "The legs of a session and their outcomes."),
        (name = "locate", description = "One-shot estimates without a session."),
        (name = "operations", description = "Health, readiness, metrics and this document."),
        (name = "ui", description = "The live pages for the ground station (HTML), embedded in the binary."),
    ),
    components(schemas(
        Problem,
        ProblemCode,
        export::ExportFormatName,
        crate::wire::StatusEvent,
        crate::wire::WaypointEvent,
        crate::wire::StreamEndEvent
    ))
)]
struct ApiDoc;

/// Every route, documented. Nothing is routed outside this function.
pub fn api_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .routes(routes!(sessions::session_create, sessions::session_list))
        .routes(routes!(sessions::session_get, sessions::session_delete))
        .routes(routes!(export::session_export))
        .routes(routes!(events::session_events))
        .routes(routes!(export::session_import))
        .routes(routes!(legs::leg_create, legs::leg_list))
        .routes(routes!(legs::leg_get))
        .routes(routes!(locate::locate))
        .routes(routes!(ops::health))
        .routes(routes!(ops::ready))
        .routes(routes!(ops::metrics))
        .routes(routes!(ops::openapi_document))
        .routes(routes!(ui::ui_index))
        .routes(routes!(ui::ui_session))
        .routes(routes!(ui::ui_script))
        .routes(routes!(ui::ui_style))
}

/// The OpenAPI document as utoipa generates it from the code (before
/// [`strict_openapi`] writes the validation rules in).
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (_, mut doc) = api_router().split_for_parts();
    doc.info.version = API_VERSION.to_owned();
    add_security(&mut doc);
    doc
}

/// `doc` as JSON with the server's validation rules, links and
/// generator-friendly shapes written in ([`crate::wire::spec::tighten`]):
/// JSON, because utoipa's types cannot hold some of them (a reference with
/// a default).
pub fn strict_openapi(doc: &utoipa::openapi::OpenApi) -> Result<serde_json::Value, String> {
    let mut value = serde_json::to_value(doc).map_err(|e| e.to_string())?;
    crate::wire::spec::tighten(&mut value, crate::service::sessions::MAX_PAGE_LIMIT)?;
    Ok(value)
}

/// Name of the API-key security scheme in the OpenAPI document.
const BEARER_SCHEME: &str = "bearer";

/// The `bearer` security scheme, and on every operation its requirement
/// (none on the public probes and this document) with the answers that
/// [`auth::authenticate`] may give instead of the operation's own.
fn add_security(doc: &mut utoipa::openapi::OpenApi) {
    use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityRequirement};
    use utoipa::openapi::{ContentBuilder, Ref, ResponseBuilder};
    let components = doc.components.get_or_insert_with(Default::default);
    components.add_security_scheme(
        BEARER_SCHEME,
        utoipa::openapi::security::SecurityScheme::Http(
            HttpBuilder::new()
                .scheme(HttpAuthScheme::Bearer)
                .bearer_format("rsl_<64 hex digits>")
                .description(Some(
                    "An API key made by `rssi-locator keys create`, sent as \
                     `Authorization: Bearer <key>`. A server started without keys on a loopback \
                     address (or with `--insecure-no-auth`) also serves requests without one.",
                ))
                .build(),
        ),
    );
    let problem = |description: &str| {
        ResponseBuilder::new()
            .description(description)
            .content(
                crate::wire::problem::PROBLEM_JSON,
                ContentBuilder::new()
                    .schema(Some(Ref::from_schema_name("Problem")))
                    .build(),
            )
            .build()
    };
    for (path, item) in doc.paths.paths.iter_mut() {
        let public = auth::is_public(path);
        let admin = auth::ADMIN_PATHS.contains(&path.as_str());
        let operations = [
            &mut item.get,
            &mut item.post,
            &mut item.put,
            &mut item.patch,
            &mut item.delete,
            &mut item.head,
        ];
        for op in operations.into_iter().flatten() {
            if public {
                // An empty requirement: no credentials needed.
                op.security = Some(vec![SecurityRequirement::default()]);
                continue;
            }
            op.security = Some(vec![SecurityRequirement::new(
                BEARER_SCHEME,
                Vec::<String>::new(),
            )]);
            let responses = &mut op.responses.responses;
            responses.entry("401".to_owned()).or_insert_with(|| {
                problem("No API key, a malformed `Authorization` header, or a key that is unknown or revoked (`unauthorized`).").into()
            });
            responses.entry("403".to_owned()).or_insert_with(|| {
                problem(if admin {
                    "The key's role is not `admin` (`forbidden`)."
                } else {
                    "The key's role does not allow this operation: reading needs `read`, anything else `write` (`forbidden`)."
                })
                .into()
            });
            responses.entry("429".to_owned()).or_insert_with(|| {
                problem("The tenant sent more requests than its rate limit (`rate_limited`); retry after `Retry-After` seconds.").into()
            });
        }
    }
}

/// The OpenAPI document as served and committed in `openapi/openapi.json`
/// (strict, pretty, trailing newline).
pub fn openapi_json() -> String {
    let strict = strict_openapi(&openapi()).map_err(|e| {
        tracing::error!(error = %e, "could not write the validation rules into the OpenAPI document");
    });
    let document = match strict {
        Ok(value) => serde_json::to_string_pretty(&value),
        Err(()) => serde_json::to_string_pretty(&openapi()),
    };
    match document {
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

/// Headers of a 201: `Location` of what was created.
pub(crate) fn location_headers(path: &str) -> axum::http::HeaderMap {
    let mut headers = axum::http::HeaderMap::new();
    if let Ok(location) = axum::http::HeaderValue::from_str(path) {
        headers.insert(axum::http::header::LOCATION, location);
    }
    headers
}

/// The complete application: routes, problem fallbacks, body limit,
/// authentication, CORS (when origins are configured), metrics, request ids
/// and access logs.
pub fn app(config: &ServiceConfig, state: AppState) -> Router {
    let (router, _) = api_router().split_for_parts();
    let router = router
        .fallback(middleware::route_not_found)
        .method_not_allowed_fallback(middleware::method_not_allowed)
        .layer(DefaultBodyLimit::max(config.max_body_bytes))
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            auth::authenticate,
        ));
    let router = match cors_layer(&config.cors_origins) {
        Some(cors) => router.layer(cors),
        None => router,
    };
    router
        .layer(axum::middleware::from_fn_with_state(
            state.clone(),
            middleware::observe,
        ))
        // outermost first: an `x-request-id` on every request (the client's
        // own or a new one), the span and access log, the id on every answer
        .layer(tower_http::request_id::PropagateRequestIdLayer::x_request_id())
        .layer(middleware::trace_layer())
        .layer(tower_http::request_id::SetRequestIdLayer::x_request_id(
            middleware::NewRequestId,
        ))
        .with_state(state)
}

/// CORS for browsers on `origins` (`--cors-origin`, exact origins such as
/// `https://ops.example.com`); `None` (no CORS headers at all) when there
/// are none. Preflights pass without a key; the real request needs one.
fn cors_layer(origins: &[String]) -> Option<tower_http::cors::CorsLayer> {
    use axum::http::{HeaderName, HeaderValue, Method, header};
    let origins: Vec<HeaderValue> = origins
        .iter()
        .filter_map(|o| HeaderValue::from_str(o).ok())
        .collect();
    if origins.is_empty() {
        return None;
    }
    Some(
        tower_http::cors::CorsLayer::new()
            .allow_origin(origins)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([
                header::AUTHORIZATION,
                header::CONTENT_TYPE,
                HeaderName::from_static("x-request-id"),
            ])
            .expose_headers([
                header::LOCATION,
                header::RETRY_AFTER,
                HeaderName::from_static("x-request-id"),
            ]),
    )
}

/// On SIGTERM, how long the server keeps accepting and answering requests
/// with `/readyz` at `503 not_ready` before it stops accepting, ms: long
/// enough for a load balancer polling readiness every second to notice and
/// send new requests elsewhere, short beside the usual 10 s stop timeout of
/// a container engine (this plus the drain of in-flight requests).
pub const DEFAULT_SHUTDOWN_NOT_READY_MS: u64 = 1_000;

/// How long a connection may take to send a request's head, and stay idle
/// between requests, ms (hyper's header-read timeout covers both): a client
/// that connects and sends nothing, or a head byte by byte, is cut off.
pub const DEFAULT_HEADER_READ_TIMEOUT_MS: u64 = 10_000;
/// Longest pause between two pieces of a request body, ms, before the request
/// fails (a body that stalls holds a connection and a handler).
pub const DEFAULT_BODY_TIMEOUT_MS: u64 = 30_000;
/// Connections served at once; further ones wait in the listen backlog until
/// one closes. Below the usual 1 024 open files, with room for the store's.
pub const DEFAULT_MAX_CONNECTIONS: usize = 512;
/// Longest time one request may take from its head to its answer, ms,
/// before it is answered `504 request_timeout`: above the solve timeout
/// ([`DEFAULT_SOLVE_TIMEOUT`], 10 s) so that a slow solve is still answered
/// by its own `503 solve_timeout`, and above the body timeout's pauses.
pub const DEFAULT_REQUEST_TIMEOUT_MS: u64 = 60_000;
/// Connections one client address may hold open at once; further ones are
/// closed as soon as they are accepted, so that a client holding many
/// (half-open) connections cannot take every slot of `max_connections`.
pub const DEFAULT_MAX_CONNECTIONS_PER_CLIENT: usize = 64;
/// Pause after a failed `accept` (e.g. out of file descriptors) before the next.
const ACCEPT_ERROR_BACKOFF: Duration = Duration::from_millis(50);

/// How [`serve`] treats connections and a shutdown.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServeOptions {
    /// After the shutdown signal: still accepting, `/readyz` at 503.
    pub not_ready: Duration,
    /// Then: no longer accepting, in-flight requests may finish this long.
    pub drain: Duration,
    /// Header-read and keep-alive idle timeout of each connection.
    pub header_read_timeout: Duration,
    /// Longest pause within a request body.
    pub body_timeout: Duration,
    /// Connections served at once.
    pub max_connections: usize,
    /// Connections served at once for one client address.
    pub max_connections_per_client: usize,
    /// Overall deadline of one request, head to answer.
    pub request_timeout: Duration,
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            not_ready: Duration::from_millis(DEFAULT_SHUTDOWN_NOT_READY_MS),
            drain: Duration::from_secs(8),
            header_read_timeout: Duration::from_millis(DEFAULT_HEADER_READ_TIMEOUT_MS),
            body_timeout: Duration::from_millis(DEFAULT_BODY_TIMEOUT_MS),
            max_connections: DEFAULT_MAX_CONNECTIONS,
            max_connections_per_client: DEFAULT_MAX_CONNECTIONS_PER_CLIENT,
            request_timeout: Duration::from_millis(DEFAULT_REQUEST_TIMEOUT_MS),
        }
    }
}

/// Serve `router` on `listener` until `shutdown` resolves; then mark the
/// service not ready and keep serving for `options.not_ready` (so that
/// readiness probes see the 503 and traffic moves away), then stop accepting
/// and let in-flight requests finish for at most `options.drain`.
///
/// At most `options.max_connections` connections are served at once (the
/// next waits for a free slot before it is accepted); each is closed when its
/// request head takes longer than `options.header_read_timeout` or it idles
/// that long between requests; a request body pausing longer than
/// `options.body_timeout` fails; a client address holding
/// `options.max_connections_per_client` connections has its next ones
/// closed at once; a request not answered within `options.request_timeout`
/// is answered `504 request_timeout` (its handler is dropped: what it had
/// not handed to the store is not stored, and a leg it had committed or
/// queued for the SQLite writer, which commits it all the same, is answered
/// by a retry, legs being idempotent).
pub async fn serve(
    listener: tokio::net::TcpListener,
    router: Router,
    state: AppState,
    shutdown: impl Future<Output = ()> + Send + 'static,
    options: ServeOptions,
) -> std::io::Result<()> {
    use hyper_util::rt::{TokioIo, TokioTimer};
    let router = router
        .layer(tower_http::timeout::TimeoutLayer::with_status_code(
            axum::http::StatusCode::GATEWAY_TIMEOUT,
            options.request_timeout,
        ))
        .layer(axum::middleware::from_fn_with_state(
            (
                state.clone(),
                u64::try_from(options.request_timeout.as_millis()).unwrap_or(u64::MAX),
            ),
            middleware::deadline_problem,
        ))
        .layer(tower_http::timeout::RequestBodyTimeoutLayer::new(
            options.body_timeout,
        ));
    let per_client = ClientConnections::new(options.max_connections_per_client);
    let signal = async move {
        shutdown.await;
        state.begin_drain();
        tracing::info!(
            shutdown.not_ready_ms = options.not_ready.as_millis() as u64,
            "shutting down: /readyz answers 503, still accepting requests"
        );
        tokio::time::sleep(options.not_ready).await;
        tracing::info!(
            shutdown.drain_ms = options.drain.as_millis() as u64,
            "shutting down: no longer accepting, finishing in-flight requests"
        );
    };
    tokio::pin!(signal);
    let slots = Arc::new(tokio::sync::Semaphore::new(options.max_connections.max(1)));
    let graceful = hyper_util::server::graceful::GracefulShutdown::new();
    let mut http1 = hyper::server::conn::http1::Builder::new();
    http1
        .timer(TokioTimer::new())
        .header_read_timeout(options.header_read_timeout);
    loop {
        let slot = tokio::select! {
            () = &mut signal => break,
            slot = Arc::clone(&slots).acquire_owned() => match slot {
                Ok(slot) => slot,
                Err(_) => break,
            },
        };
        let stream = tokio::select! {
            () = &mut signal => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => match per_client.admit(peer.ip()) {
                    Some(admitted) => (stream, peer, admitted),
                    None => {
                        tracing::debug!(client = %peer.ip(), "connection refused: per-client limit");
                        continue;
                    }
                },
                Err(e) => {
                    tracing::warn!(error = %e, "accept failed; retrying");
                    tokio::time::sleep(ACCEPT_ERROR_BACKOFF).await;
                    continue;
                }
            },
        };
        let (stream, peer, admitted) = stream;
        // The client's address, for the access log (`ConnectInfo`).
        let with_peer = tower::ServiceExt::map_request(
            router.clone(),
            move |mut req: hyper::Request<hyper::body::Incoming>| {
                req.extensions_mut()
                    .insert(axum::extract::ConnectInfo(peer));
                req
            },
        );
        let service = hyper_util::service::TowerToHyperService::new(with_peer);
        let connection = graceful.watch(http1.serve_connection(TokioIo::new(stream), service));
        tokio::spawn(async move {
            if let Err(e) = connection.await {
                tracing::debug!(error = %e, "connection closed with an error");
            }
            drop(admitted);
            drop(slot);
        });
    }
    drop(listener);
    tokio::select! {
        () = graceful.shutdown() => {
            tracing::info!("server stopped");
        }
        () = tokio::time::sleep(options.drain) => {
            tracing::warn!("drain time passed with requests still in flight; closing them");
        }
    }
    Ok(())
}

/// Open connections per client address, for the per-client cap of [`serve`].
#[derive(Clone)]
struct ClientConnections {
    max_per_client: usize,
    open: Arc<std::sync::Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>,
}

/// One admitted connection; counted until dropped.
struct Admitted {
    client: std::net::IpAddr,
    open: Arc<std::sync::Mutex<std::collections::HashMap<std::net::IpAddr, usize>>>,
}

impl ClientConnections {
    fn new(max_per_client: usize) -> Self {
        Self {
            max_per_client: max_per_client.max(1),
            open: Arc::default(),
        }
    }

    /// `Some` while `client` holds fewer than the cap.
    fn admit(&self, client: std::net::IpAddr) -> Option<Admitted> {
        let mut open = self.open.lock().unwrap_or_else(|p| p.into_inner());
        let count = open.entry(client).or_insert(0);
        if *count >= self.max_per_client {
            return None;
        }
        *count += 1;
        Some(Admitted {
            client,
            open: Arc::clone(&self.open),
        })
    }
}

impl Drop for Admitted {
    fn drop(&mut self) {
        let mut open = self.open.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(count) = open.get_mut(&self.client) {
            *count -= 1;
            if *count == 0 {
                open.remove(&self.client);
            }
        }
    }
}

#[cfg(test)]
mod client_connection_tests {
    use super::*;

    #[test]
    fn a_client_is_admitted_up_to_its_cap_and_again_once_one_closes() {
        let cap = ClientConnections::new(2);
        let a: std::net::IpAddr = [127, 0, 0, 1].into();
        let b: std::net::IpAddr = [127, 0, 0, 2].into();
        let first = cap.admit(a);
        let second = cap.admit(a);
        assert!(first.is_some() && second.is_some());
        assert!(cap.admit(a).is_none());
        assert!(cap.admit(b).is_some(), "another client is not held back");
        drop(first);
        assert!(cap.admit(a).is_some());
        drop(second);
    }
}

#[cfg(test)]
mod openapi_tests {
    #[test]
    fn the_validation_rules_are_written_into_the_document() {
        let (_, doc) = super::api_router().split_for_parts();
        if let Err(e) = super::strict_openapi(&doc) {
            panic!("{e}");
        }
    }
}
