//! Operations: `/healthz`, `/readyz`, `/metrics`, `/openapi.json`.

use axum::Json;
use axum::body::Body;
use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};

use super::AppState;
use crate::service::metrics::OPENMETRICS_CONTENT_TYPE;
use crate::wire::Health;
use crate::wire::problem::{Problem, ProblemCode};

fn health_body(state: &AppState, status: &str) -> Health {
    Health {
        status: status.to_owned(),
        version: env!("CARGO_PKG_VERSION").to_owned(),
        store: state.store().engine().to_owned(),
    }
}

/// Liveness: 200 while the process serves HTTP.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "operations",
    responses((status = 200, description = "Alive.", body = Health))
)]
pub async fn health(State(state): State<AppState>) -> Json<Health> {
    Json(health_body(&state, "ok"))
}

/// Readiness: 200 when the store answers and the service is not shutting down.
#[utoipa::path(
    get,
    path = "/readyz",
    tag = "operations",
    responses(
        (status = 200, description = "Ready for traffic.", body = Health),
        (status = 503, description = "Draining or store unavailable (`not_ready`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn ready(State(state): State<AppState>) -> Result<Json<Health>, Problem> {
    if state.is_draining() {
        return Err(Problem::new(
            ProblemCode::NotReady,
            "the service is shutting down",
        ));
    }
    state.store().ping().await.map_err(|e| {
        Problem::new(
            ProblemCode::NotReady,
            format!("the session store is unavailable: {e}"),
        )
    })?;
    Ok(Json(health_body(&state, "ok")))
}

/// Prometheus metrics as OpenMetrics text (`application/openmetrics-text;
/// version=1.0.0`, which Prometheus scrapes natively; ends in `# EOF`):
/// request counts and latency per route and status, sessions by status,
/// legs ingested, solve times.
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "operations",
    responses((status = 200, description = "OpenMetrics text (ends in `# EOF`).", body = String, content_type = "application/openmetrics-text; version=1.0.0; charset=utf-8"))
)]
pub async fn metrics(State(state): State<AppState>) -> Response {
    let counts = state.store().count_by_status().await.unwrap_or_default();
    typed_body(OPENMETRICS_CONTENT_TYPE, state.metrics().render(counts))
}

/// This OpenAPI 3.1 document.
#[utoipa::path(
    get,
    path = "/openapi.json",
    tag = "operations",
    responses((status = 200, description = "The OpenAPI document.", content_type = "application/json"))
)]
pub async fn openapi_document(State(state): State<AppState>) -> Response {
    typed_body("application/json", state.openapi_json().to_owned())
}

/// A 200 of `body` as `content_type`: the one way a document that is not a
/// JSON value (metrics text, the OpenAPI document, the live pages' assets) is served.
pub(super) fn typed_body(content_type: &'static str, body: impl Into<Body>) -> Response {
    (
        [(header::CONTENT_TYPE, HeaderValue::from_static(content_type))],
        body.into(),
    )
        .into_response()
}
