//! `/v1/sessions/{id}/legs`: post a leg (idempotent by sequence number), list and get legs.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderName, HeaderValue, StatusCode};

use super::auth::Caller;
use super::extract::{ApiJson, ApiPath};
use super::{AppState, location_headers};
use crate::service::legs::{self as use_case, Ingested};
use crate::wire::problem::Problem;
use crate::wire::{LegCreate, LegDetail, LegList, LegOutcomeView};

/// Set on a 200 answer that replays a stored leg.
pub const IDEMPOTENT_REPLAY: HeaderName = HeaderName::from_static("idempotent-replay");

fn leg_location(id: &str, sequence: u64) -> HeaderMap {
    location_headers(&format!("/v1/sessions/{id}/legs/{sequence}"))
}

/// Post the next leg of a session.
///
/// Fly from where the previous leg ended (the session's `start` for leg 1)
/// to the `next_waypoint` you were given and post the samples with the next
/// `sequence` number. The answer (201) has the leg's own estimate and
/// confidence, the session's estimate with covariance and 95 % ellipse, the
/// next waypoint, and the status with its reason.
///
/// Retries are safe: the same `sequence` with the same samples returns the
/// stored answer with 200 and `Idempotent-Replay: true`, and counts nothing
/// twice. The same `sequence` with other samples is 409 `leg_conflict`, a
/// skipped number 409 `sequence_gap` (both say `expected_sequence`), and a
/// converged or terminated session answers 409 `session_closed`. A solve
/// that outlasts the time limit answers 503 `solve_timeout` and stores nothing.
#[utoipa::path(
    post,
    path = "/v1/sessions/{id}/legs",
    tag = "legs",
    params(("id" = String, Path, description = "Session id (32 hex digits).")),
    request_body = LegCreate,
    responses(
        (status = 201, description = "Leg ingested.", body = LegOutcomeView,
            headers(("Location" = String, description = "Path of the stored leg"))),
        (status = 200, description = "Retry of a stored leg: the stored answer.", body = LegOutcomeView,
            headers(("Idempotent-Replay" = String, description = "`true`"))),
        (status = 400, description = "Malformed JSON (`malformed_json`).", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "`sequence_gap`, `leg_conflict`, `session_closed` or `concurrent_update`.", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large (`payload_too_large`).", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not `application/json` (`unsupported_media_type`).", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Samples rejected (`invalid_body`, `non_finite_number`, `too_few_samples`, `too_many_samples`, `altitude_not_positive`, `out_of_range`, `degenerate_leg`); `field` names the sample.", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The solve outlasted the time limit (`solve_timeout`) or the session store failed (`storage_unavailable`); nothing was stored; retry after `Retry-After` seconds.", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn leg_create(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiJson(body): ApiJson<LegCreate>,
) -> Result<(StatusCode, HeaderMap, Json<LegOutcomeView>), Problem> {
    let sequence = body.sequence;
    match use_case::ingest_posted(
        state.service(),
        caller.tenant(),
        &id,
        sequence,
        &body.samples,
    )
    .await?
    {
        Ingested::Created(view) => {
            Ok((StatusCode::CREATED, leg_location(&id, sequence), Json(view)))
        }
        Ingested::Replayed(view) => {
            let mut headers = HeaderMap::new();
            headers.insert(IDEMPOTENT_REPLAY, HeaderValue::from_static("true"));
            Ok((StatusCode::OK, headers, Json(view)))
        }
    }
}

/// List a session's legs with their outcomes, in order.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}/legs",
    tag = "legs",
    params(("id" = String, Path, description = "Session id (32 hex digits).")),
    responses(
        (status = 200, description = "The legs.", body = LegList),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn leg_list(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<LegList>, Problem> {
    Ok(Json(
        use_case::list(state.service(), caller.tenant(), &id).await?,
    ))
}

/// Get one leg: its samples and its outcome.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}/legs/{sequence}",
    tag = "legs",
    params(
        ("id" = String, Path, description = "Session id (32 hex digits)."),
        ("sequence" = u64, Path, description = "Leg sequence number (1-based)."),
    ),
    responses(
        (status = 200, description = "The leg.", body = LegDetail),
        (status = 400, description = "`sequence` is not a number (`invalid_parameter`).", body = Problem, content_type = "application/problem+json"),
        (status = 404, description = "No such session or leg (`session_not_found`, `leg_not_found`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn leg_get(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, sequence)): ApiPath<(String, u64)>,
) -> Result<Json<LegDetail>, Problem> {
    Ok(Json(
        use_case::get(state.service(), caller.tenant(), &id, sequence).await?,
    ))
}
