//! RFC 9457 problem details: every error the service answers, in one shape.
//!
//! `type` is `urn:rssi-locator:problem:<code>`; `code` is the same closed set
//! of machine-readable names ([`ProblemCode`]) for clients that switch on it.
//! Validation problems name the offending input in `field`: a JSON pointer
//! into the request body (`/samples/3/rssi_dbm`) or the name of a query or
//! path parameter (`limit`).

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::SessionStatusDto;

/// Media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// Prefix of every problem `type`.
pub const PROBLEM_TYPE_PREFIX: &str = "urn:rssi-locator:problem:";

/// Machine-readable problem codes. New codes may be added; existing ones keep
/// their meaning and status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ProblemCode {
    /// 400: the body is not JSON (syntax error, truncated, empty).
    MalformedJson,
    /// 415: the body is not declared as `application/json`.
    UnsupportedMediaType,
    /// 422: the JSON does not match the schema (wrong type, missing or unknown field).
    InvalidBody,
    /// 422: a number is not finite (e.g. `1e999`) or not representable.
    NonFiniteNumber,
    /// 400: a path or query parameter is invalid or unknown.
    InvalidParameter,
    /// 422: the session or solver configuration is rejected (`field` names it).
    InvalidConfig,
    /// 422: a leg has fewer samples than the estimator needs.
    TooFewSamples,
    /// 422: a leg has more samples than the limit.
    TooManySamples,
    /// 422: a sample's altitude is not above the ground.
    AltitudeNotPositive,
    /// 422: a sample value is outside its plausible range.
    OutOfRange,
    /// 422: all samples of a leg lie (almost) at one point.
    DegenerateLeg,
    /// 422: the method found no estimate for these samples (e.g. trilateration without intersections).
    NoEstimate,
    /// 422: a session export's `format` is not one this server reads.
    UnsupportedExportFormat,
    /// 422: a replayed leg (or the final result) of an imported export differs from the
    /// recorded one; `field` points at the first difference, `recorded` and `replayed` show it.
    ReplayMismatch,
    /// 422: a latitude, longitude or height is not a place, or a session's
    /// frame is missing its origin or mixes ENU and geodetic positions.
    InvalidCoordinate,
    /// 422: a map export of a session without an origin (declare `frame.origin`).
    NotGeoreferenced,
    /// 404: no route has this path.
    NotFound,
    /// 404: no session has this id.
    SessionNotFound,
    /// 404: the session has no leg with this sequence number.
    LegNotFound,
    /// 405: the route exists but not with this method.
    MethodNotAllowed,
    /// 413: the body exceeds the configured limit.
    PayloadTooLarge,
    /// 409: the UAV already flies an active session (`existing_session` links it).
    UavHasActiveSession,
    /// 409: the leg's sequence number skips ahead (`expected_sequence` says which is next).
    SequenceGap,
    /// 409: a leg with this sequence number was stored with a different body.
    LegConflict,
    /// 409: the session has converged or terminated and takes no more legs.
    SessionClosed,
    /// 409: the session changed concurrently too many times; retry.
    ConcurrentUpdate,
    /// 503: the solve did not finish within the time limit; nothing was stored.
    SolveTimeout,
    /// 503: the service is shutting down or its store is unavailable.
    NotReady,
    /// 503: the session store failed (disk full, I/O error, database
    /// unreachable); nothing of the request was stored. Retry after `Retry-After` seconds.
    StorageUnavailable,
    /// 503: the bound on concurrent event streams is reached; retry after `Retry-After` seconds.
    TooManyStreams,
    /// 504: the request was not answered within the server's overall
    /// deadline (`--request-timeout-ms`); what was not answered was not stored. Retry.
    RequestTimeout,
    /// 500: a bug or a storage failure; the detail is logged, not returned.
    InternalError,
    /// 401: no API key, a malformed `Authorization` header, or a key that is unknown or revoked.
    Unauthorized,
    /// 403: the key's role does not allow this operation (e.g. a `read` key posting).
    Forbidden,
    /// 429: the tenant sent more requests than its rate limit; retry after `Retry-After` seconds.
    RateLimited,
    /// 503: more solves are waiting than the queue holds; nothing was stored,
    /// retry after `Retry-After` seconds.
    Overloaded,
    /// 409: the tenant holds as many sessions as `--max-sessions-per-tenant` allows.
    QuotaExceeded,
}

impl ProblemCode {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::MalformedJson => "malformed_json",
            Self::UnsupportedMediaType => "unsupported_media_type",
            Self::InvalidBody => "invalid_body",
            Self::NonFiniteNumber => "non_finite_number",
            Self::InvalidParameter => "invalid_parameter",
            Self::InvalidConfig => "invalid_config",
            Self::TooFewSamples => "too_few_samples",
            Self::TooManySamples => "too_many_samples",
            Self::AltitudeNotPositive => "altitude_not_positive",
            Self::OutOfRange => "out_of_range",
            Self::DegenerateLeg => "degenerate_leg",
            Self::NoEstimate => "no_estimate",
            Self::UnsupportedExportFormat => "unsupported_export_format",
            Self::ReplayMismatch => "replay_mismatch",
            Self::InvalidCoordinate => "invalid_coordinate",
            Self::NotGeoreferenced => "not_georeferenced",
            Self::NotFound => "not_found",
            Self::SessionNotFound => "session_not_found",
            Self::LegNotFound => "leg_not_found",
            Self::MethodNotAllowed => "method_not_allowed",
            Self::PayloadTooLarge => "payload_too_large",
            Self::UavHasActiveSession => "uav_has_active_session",
            Self::SequenceGap => "sequence_gap",
            Self::LegConflict => "leg_conflict",
            Self::SessionClosed => "session_closed",
            Self::ConcurrentUpdate => "concurrent_update",
            Self::SolveTimeout => "solve_timeout",
            Self::NotReady => "not_ready",
            Self::StorageUnavailable => "storage_unavailable",
            Self::TooManyStreams => "too_many_streams",
            Self::RequestTimeout => "request_timeout",
            Self::InternalError => "internal_error",
            Self::Unauthorized => "unauthorized",
            Self::Forbidden => "forbidden",
            Self::RateLimited => "rate_limited",
            Self::Overloaded => "overloaded",
            Self::QuotaExceeded => "quota_exceeded",
        }
    }

    /// The HTTP status of this code (part of the contract: a code keeps its status).
    pub fn status(self) -> u16 {
        match self {
            Self::MalformedJson | Self::InvalidParameter => 400,
            Self::UnsupportedMediaType => 415,
            Self::InvalidBody
            | Self::NonFiniteNumber
            | Self::InvalidConfig
            | Self::TooFewSamples
            | Self::TooManySamples
            | Self::AltitudeNotPositive
            | Self::OutOfRange
            | Self::DegenerateLeg
            | Self::NoEstimate
            | Self::UnsupportedExportFormat
            | Self::ReplayMismatch
            | Self::InvalidCoordinate
            | Self::NotGeoreferenced => 422,
            Self::NotFound | Self::SessionNotFound | Self::LegNotFound => 404,
            Self::MethodNotAllowed => 405,
            Self::PayloadTooLarge => 413,
            Self::UavHasActiveSession
            | Self::SequenceGap
            | Self::LegConflict
            | Self::SessionClosed
            | Self::ConcurrentUpdate
            | Self::QuotaExceeded => 409,
            Self::SolveTimeout
            | Self::NotReady
            | Self::StorageUnavailable
            | Self::TooManyStreams
            | Self::Overloaded => 503,
            Self::RequestTimeout => 504,
            Self::InternalError => 500,
            Self::Unauthorized => 401,
            Self::Forbidden => 403,
            Self::RateLimited => 429,
        }
    }

    pub fn title(self) -> &'static str {
        match self {
            Self::MalformedJson => "The request body is not valid JSON",
            Self::UnsupportedMediaType => "The request body must be application/json",
            Self::InvalidBody => "The request body does not match the schema",
            Self::NonFiniteNumber => "A number is not finite",
            Self::InvalidParameter => "A path or query parameter is invalid",
            Self::InvalidConfig => "The configuration is invalid",
            Self::TooFewSamples => "Too few samples",
            Self::TooManySamples => "Too many samples",
            Self::AltitudeNotPositive => "A sample altitude is not above the ground",
            Self::OutOfRange => "A sample value is out of range",
            Self::DegenerateLeg => "The leg has no extent",
            Self::NoEstimate => "No estimate could be made",
            Self::UnsupportedExportFormat => "The session export's format is not supported",
            Self::ReplayMismatch => "The replayed session differs from the recorded one",
            Self::InvalidCoordinate => "A geodetic coordinate or frame is invalid",
            Self::NotGeoreferenced => "The session has no geodetic origin",
            Self::NotFound => "No such route",
            Self::SessionNotFound => "No such session",
            Self::LegNotFound => "No such leg",
            Self::MethodNotAllowed => "Method not allowed on this route",
            Self::PayloadTooLarge => "The request body is too large",
            Self::UavHasActiveSession => "The UAV already has an active session",
            Self::SequenceGap => "The leg sequence number skips ahead",
            Self::LegConflict => "A different leg with this sequence number is stored",
            Self::SessionClosed => "The session takes no more legs",
            Self::ConcurrentUpdate => "The session was changed concurrently",
            Self::SolveTimeout => "The solve did not finish in time",
            Self::NotReady => "The service is not ready",
            Self::StorageUnavailable => "The session store is unavailable",
            Self::TooManyStreams => "Too many event streams are open",
            Self::RequestTimeout => "The request was not answered in time",
            Self::InternalError => "Internal error",
            Self::Unauthorized => "A valid API key is required",
            Self::Forbidden => "The API key's role does not allow this",
            Self::RateLimited => "Too many requests",
            Self::Overloaded => "The service is overloaded",
            Self::QuotaExceeded => "The tenant's session quota is reached",
        }
    }

    pub fn type_uri(self) -> String {
        format!("{PROBLEM_TYPE_PREFIX}{}", self.as_str())
    }
}

/// An RFC 9457 problem details object (`application/problem+json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "type": "urn:rssi-locator:problem:sequence_gap",
    "code": "sequence_gap",
    "title": "The leg sequence number skips ahead",
    "status": 409,
    "detail": "leg 5 was posted but the session expects leg 3 next",
    "instance": "/v1/sessions/5f0c3b9e2a7d4c1e8b6a9d0f1e2c3b4a/legs",
    "expected_sequence": 3
}))]
pub struct Problem {
    /// Stable URI of the problem type: `urn:rssi-locator:problem:<code>`.
    #[serde(rename = "type")]
    pub problem_type: String,
    /// The problem type's machine-readable code.
    pub code: ProblemCode,
    /// Short summary of the problem type (the same for every occurrence).
    pub title: String,
    /// HTTP status code of this response.
    pub status: u16,
    /// What went wrong this time, for a human.
    pub detail: String,
    /// The request path this problem occurred on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub instance: Option<String>,
    /// The offending input: a JSON pointer into the body (`/samples/3/rssi_dbm`)
    /// or a parameter name (`limit`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// For `sequence_gap` and `leg_conflict`: the sequence number the session expects next.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expected_sequence: Option<u64>,
    /// For `session_closed`: the session's status (`converged` or `terminated`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub session_status: Option<SessionStatusDto>,
    /// For `uav_has_active_session`: path of the UAV's active session.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub existing_session: Option<String>,
    /// For `replay_mismatch`: the recorded value at `field` (absent when the
    /// recording has nothing there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recorded: Option<Box<serde_json::Value>>,
    /// For `replay_mismatch`: the replayed value at `field` (absent when the
    /// replay has nothing there).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replayed: Option<Box<serde_json::Value>>,
}

impl Problem {
    pub fn new(code: ProblemCode, detail: impl Into<String>) -> Self {
        Self {
            problem_type: code.type_uri(),
            code,
            title: code.title().to_owned(),
            status: code.status(),
            detail: detail.into(),
            instance: None,
            field: None,
            expected_sequence: None,
            session_status: None,
            existing_session: None,
            recorded: None,
            replayed: None,
        }
    }

    /// 400 `invalid_parameter` for the query or path parameter `name`.
    pub fn invalid_parameter(name: &str, detail: impl Into<String>) -> Self {
        Self::new(ProblemCode::InvalidParameter, detail).with_field(name)
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    pub fn with_instance(mut self, instance: impl Into<String>) -> Self {
        self.instance = Some(instance.into());
        self
    }

    pub fn with_expected_sequence(mut self, sequence: u64) -> Self {
        self.expected_sequence = Some(sequence);
        self
    }

    /// A 500 whose cause is logged here (once) and not returned to the client.
    pub fn internal(cause: impl std::fmt::Display) -> Self {
        tracing::error!(error = %cause, "internal error");
        Self::new(
            ProblemCode::InternalError,
            "the server failed to handle the request; the cause is logged",
        )
    }
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.status, self.code.as_str(), self.detail)
    }
}
