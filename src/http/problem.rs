//! Problems as HTTP responses: the status, the headers, the one log line, and
//! the single mapping of a [`ServiceError`] onto the contract's [`Problem`].

use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use crate::service::ServiceError;
use crate::storage::StoreError;
use crate::wire::problem::{PROBLEM_JSON, Problem, ProblemCode};

/// `Retry-After` of a 503 that a retry may cure (a solve that timed out, a
/// failing store), seconds: soon enough for a UAV in flight, and the store's
/// failure flag is re-probed by every `/readyz` meanwhile.
pub const RETRY_AFTER_S: &str = "1";

/// The generic code of a bare HTTP status (the safety net for responses
/// that did not come from a handler).
pub fn code_for_status(status: StatusCode) -> ProblemCode {
    match status {
        StatusCode::NOT_FOUND => ProblemCode::NotFound,
        StatusCode::METHOD_NOT_ALLOWED => ProblemCode::MethodNotAllowed,
        StatusCode::PAYLOAD_TOO_LARGE => ProblemCode::PayloadTooLarge,
        StatusCode::UNSUPPORTED_MEDIA_TYPE => ProblemCode::UnsupportedMediaType,
        StatusCode::UNPROCESSABLE_ENTITY => ProblemCode::InvalidBody,
        StatusCode::SERVICE_UNAVAILABLE => ProblemCode::NotReady,
        StatusCode::GATEWAY_TIMEOUT => ProblemCode::RequestTimeout,
        StatusCode::UNAUTHORIZED => ProblemCode::Unauthorized,
        StatusCode::FORBIDDEN => ProblemCode::Forbidden,
        StatusCode::TOO_MANY_REQUESTS => ProblemCode::RateLimited,
        s if s.is_client_error() => ProblemCode::InvalidParameter,
        _ => ProblemCode::InternalError,
    }
}

/// The HTTP status of `problem`.
pub fn status_code(problem: &Problem) -> StatusCode {
    StatusCode::from_u16(problem.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
}

impl From<ServiceError> for Problem {
    fn from(error: ServiceError) -> Self {
        match error {
            ServiceError::Rejected(problem) => *problem,
            ServiceError::Store(StoreError::NotFound(id)) => {
                crate::service::records::session_not_found(id.as_str())
            }
            ServiceError::Store(StoreError::ActiveSessionExists { uav_id, existing }) => {
                let mut p = Problem::new(
                    ProblemCode::UavHasActiveSession,
                    format!(
                        "UAV {uav_id} already flies the active session {existing}; finish or delete it first"
                    ),
                )
                .with_field("/uav_id");
                p.existing_session = Some(crate::service::records::session_path(existing.as_str()));
                p
            }
            ServiceError::Store(StoreError::Unavailable(cause)) => Problem::new(
                ProblemCode::StorageUnavailable,
                format!("the session store failed, nothing was stored; retry later ({cause})"),
            ),
            ServiceError::Store(other) => Problem::internal(other),
            ServiceError::Internal(cause) => Problem::internal(cause),
        }
    }
}

impl IntoResponse for ServiceError {
    fn into_response(self) -> Response {
        Problem::from(self).into_response()
    }
}

impl IntoResponse for Problem {
    /// Logs the problem once, here (an internal error was logged with its
    /// cause by [`Problem::internal`]), then renders it.
    fn into_response(self) -> Response {
        match self.code {
            ProblemCode::InternalError => {}
            _ if status_code(&self).is_server_error() => {
                tracing::warn!(problem.code = self.code.as_str(), problem.detail = %self.detail, "request failed");
            }
            _ => {
                tracing::debug!(problem.code = self.code.as_str(), problem.detail = %self.detail, "request rejected");
            }
        }
        render(&self)
    }
}

/// The response of `problem`, without logging (for a problem already logged).
pub fn render(problem: &Problem) -> Response {
    let body = match serde_json::to_vec(problem) {
        Ok(body) => body,
        Err(_) => br#"{"type":"urn:rssi-locator:problem:internal_error","code":"internal_error","title":"Internal error","status":500,"detail":"problem serialisation failed"}"#.to_vec(),
    };
    let mut response = (status_code(problem), body).into_response();
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    if matches!(
        problem.code,
        ProblemCode::SolveTimeout
            | ProblemCode::StorageUnavailable
            | ProblemCode::TooManyStreams
            | ProblemCode::Overloaded
    ) {
        headers.insert(header::RETRY_AFTER, HeaderValue::from_static(RETRY_AFTER_S));
    }
    if problem.code == ProblemCode::Unauthorized {
        headers.insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
    }
    if let Some(existing) = problem
        .existing_session
        .as_deref()
        .and_then(|e| HeaderValue::from_str(e).ok())
    {
        headers.insert(header::LOCATION, existing);
    }
    response
}
