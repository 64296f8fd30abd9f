//! Request ids (tower-http's `SetRequestId`/`PropagateRequestId`), the
//! request span and access log (tower-http's `TraceLayer`), request metrics,
//! and the problem safety net.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use axum::body::{Body, to_bytes};
use axum::extract::{ConnectInfo, MatchedPath, Request, State};
use axum::http::{HeaderValue, Method, Uri, header};
use axum::middleware::Next;
use axum::response::Response;
use tower_http::classify::{ServerErrorsAsFailures, SharedClassifier};
use tower_http::request_id::{MakeRequestId, RequestId};
use tower_http::trace::{DefaultOnBodyChunk, TraceLayer};
use tracing::Span;

use super::AppState;
use super::problem::{code_for_status, render};
use crate::wire::problem::{PROBLEM_JSON, Problem, ProblemCode};

/// The request-id header, read and answered.
pub const REQUEST_ID: &str = "x-request-id";
/// Largest error body read back by the safety net, bytes.
const MAX_ERROR_BODY: usize = 64 * 1024;
/// Route label of requests no route matched (bounded cardinality).
const UNMATCHED_ROUTE: &str = "unmatched";

/// Fallback of unknown paths.
pub async fn route_not_found(method: Method, uri: Uri) -> Problem {
    Problem::new(
        ProblemCode::NotFound,
        format!("no route for {method} {}", uri.path()),
    )
}

/// Fallback of known paths with a method they do not serve (axum adds `Allow`).
pub async fn method_not_allowed(method: Method, uri: Uri) -> Problem {
    Problem::new(
        ProblemCode::MethodNotAllowed,
        format!(
            "{} does not accept {method}; see the Allow header",
            uri.path()
        ),
    )
}

/// The `x-request-id` of a request that came without one: 16 hex digits.
#[derive(Debug, Clone, Copy, Default)]
pub struct NewRequestId;

impl MakeRequestId for NewRequestId {
    fn make_request_id<B>(&mut self, _request: &axum::http::Request<B>) -> Option<RequestId> {
        let id = format!("{:016x}", crate::storage::random_u64());
        HeaderValue::from_str(&id).ok().map(RequestId::new)
    }
}

fn route_of<B>(req: &axum::http::Request<B>) -> &str {
    req.extensions()
        .get::<MatchedPath>()
        .map_or(UNMATCHED_ROUTE, MatchedPath::as_str)
}

/// The span of one request: every log line of its handling carries the
/// method, the route template and the request id (set by `SetRequestId`
/// outside this layer: the client's own, or a new one).
fn request_span<B>(req: &axum::http::Request<B>) -> Span {
    let id = req
        .headers()
        .get(REQUEST_ID)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-");
    tracing::info_span!(
        "http.request",
        http.method = %req.method(),
        http.route = %route_of(req),
        http.request_id = %id,
    )
}

/// What the access log says of a request beyond its response, left in the
/// response's extensions by [`observe`] (tower-http's `OnResponse` sees only
/// the response): the path, the client's address and the tenant.
#[derive(Debug, Clone)]
struct Answered {
    path: String,
    /// `ip:port` of the connection, `-` when the server did not record it.
    client: String,
    /// The tenant of the request's key (`default` on a server without
    /// keys), `-` for a request that was not authenticated.
    tenant: String,
}

/// The access log line `request`: path, status, duration, client address
/// and tenant, in the request's span (which carries the request id).
fn access_log(response: &Response, latency: Duration, _span: &Span) {
    let answered = response.extensions().get::<Answered>();
    let field = |f: fn(&Answered) -> &str| answered.map_or("-", f);
    tracing::info!(
        http.path = %field(|a| a.path.as_str()),
        http.status = response.status().as_u16(),
        http.duration_ms = latency.as_secs_f64() * 1e3,
        client.address = %field(|a| a.client.as_str()),
        tenant = %field(|a| a.tenant.as_str()),
        "request"
    );
}

/// How the request span is made ([`request_span`]).
type MakeRequestSpan = fn(&Request) -> Span;
/// How the access log line is written ([`access_log`]).
type AccessLog = fn(&Response, Duration, &Span);
/// tower-http's `TraceLayer` with the span and access log of this server.
pub type RequestTraceLayer = TraceLayer<
    SharedClassifier<ServerErrorsAsFailures>,
    MakeRequestSpan,
    (),
    AccessLog,
    DefaultOnBodyChunk,
    (),
    (),
>;

/// tower-http's `TraceLayer` as the request span and the access log (one
/// `info` line per answer; no extra start, failure or end-of-stream lines).
pub fn trace_layer() -> RequestTraceLayer {
    TraceLayer::new_for_http()
        .make_span_with(request_span as MakeRequestSpan)
        .on_request(())
        .on_response(access_log as AccessLog)
        .on_eos(())
        .on_failure(())
}

/// Inside the span: request metrics, and the guarantee that every error
/// body is `application/problem+json`.
pub async fn observe(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let started = Instant::now();
    let method = req.method().clone();
    let path = req.uri().path().to_owned();
    let route = route_of(&req).to_owned();
    let client = req
        .extensions()
        .get::<ConnectInfo<SocketAddr>>()
        .map_or_else(|| "-".to_owned(), |c| c.0.to_string());
    let response = next.run(req).await;
    // The principal the authentication layer left on the response; read
    // before the safety net, which may rebuild the response.
    let tenant = response
        .extensions()
        .get::<crate::auth::Principal>()
        .map_or_else(|| "-".to_owned(), |p| p.tenant.clone());
    let mut response = ensure_problem(response, &path).await;
    state.metrics().observe_request(
        method.as_str(),
        &route,
        response.status().as_u16(),
        started.elapsed(),
    );
    response.extensions_mut().insert(Answered {
        path,
        client,
        tenant,
    });
    response
}

/// Turn any error response that is not a problem (a rejection of axum's own)
/// into one, and fill in `instance` of problems that lack it.
async fn ensure_problem(response: Response, path: &str) -> Response {
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes() == PROBLEM_JSON.as_bytes());
    let (parts, body) = response.into_parts();
    let bytes = to_bytes(body, MAX_ERROR_BODY).await.unwrap_or_default();
    let mut problem = if is_problem {
        match serde_json::from_slice::<Problem>(&bytes) {
            Ok(p) => p,
            Err(_) => return Response::from_parts(parts, Body::from(bytes)),
        }
    } else {
        let text = String::from_utf8_lossy(&bytes).trim().to_owned();
        let detail = if text.is_empty() {
            status.canonical_reason().unwrap_or("error").to_owned()
        } else {
            text
        };
        let mut p = Problem::new(code_for_status(status), detail);
        p.status = status.as_u16();
        p
    };
    if problem.instance.is_none() {
        problem.instance = Some(path.to_owned());
    }
    let mut rebuilt = render(&problem);
    // Keep what the original response said beyond its body (Allow, Retry-After, Location).
    for (name, value) in &parts.headers {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            rebuilt.headers_mut().insert(name, value.clone());
        }
    }
    *rebuilt.status_mut() = status;
    rebuilt
}

/// Just inside the overall request deadline (tower-http's `TimeoutLayer`,
/// which answers an empty 504): that answer as the problem
/// `504 request_timeout`, logged and counted like every other.
pub async fn deadline_problem(
    State((state, deadline_ms)): State<(AppState, u64)>,
    req: Request,
    next: Next,
) -> Response {
    let started = Instant::now();
    let method = req.method().clone();
    let path = req.uri().path().to_owned();
    let response = next.run(req).await;
    let is_problem = response.headers().contains_key(header::CONTENT_TYPE);
    if response.status() != axum::http::StatusCode::GATEWAY_TIMEOUT || is_problem {
        return response;
    }
    let elapsed = started.elapsed();
    let mut problem = Problem::new(
        ProblemCode::RequestTimeout,
        format!(
            "the request was not answered within the server's deadline of {deadline_ms} ms (--request-timeout-ms); retry: a leg the server stored is answered by its retry"
        ),
    );
    problem.instance = Some(path.clone());
    state
        .metrics()
        .observe_request(method.as_str(), "deadline", 504, elapsed);
    tracing::warn!(http.method = %method, http.path = %path, http.duration_ms = elapsed.as_secs_f64() * 1e3, "request deadline passed");
    let mut response = render(&problem);
    if let Ok(v) = HeaderValue::from_str("1") {
        response.headers_mut().insert(header::RETRY_AFTER, v);
    }
    response
}
