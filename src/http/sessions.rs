//! `/v1/sessions`: create, list, get, delete.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode};
use utoipa::IntoParams;

use super::auth::Caller;
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::{AppState, location_headers};
use crate::service::checks::{UAV_ID_RULE, valid_uav_id};
use crate::service::sessions::{self as use_case, DEFAULT_PAGE_LIMIT, MAX_PAGE_LIMIT};
use crate::storage::ListQuery;
use crate::wire::problem::Problem;
use crate::wire::{SessionCreate, SessionPage, SessionStatusDto, SessionView};

/// Create a session for a UAV.
///
/// Answers 201 with the session, its `Location`, and the first waypoint
/// (`next_waypoint`): fly leg 1 from `start` to it, sampling every
/// `flight.sample_spacing_m`, then post it as sequence 1. A UAV has at most
/// one active session: a second create answers 409 `uav_has_active_session`
/// whose `existing_session` (and `Location` header) links the active one.
#[utoipa::path(
    post,
    path = "/v1/sessions",
    tag = "sessions",
    request_body = SessionCreate,
    responses(
        (status = 201, description = "Session created; `next_waypoint` is the end of leg 1.", body = SessionView,
            headers(("Location" = String, description = "Path of the new session"))),
        (status = 400, description = "Malformed JSON (`malformed_json`).", body = Problem, content_type = "application/problem+json"),
        (status = 409, description = "The UAV already has an active session (`uav_has_active_session`).", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large (`payload_too_large`).", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not `application/json` (`unsupported_media_type`).", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Schema or configuration invalid (`invalid_body`, `non_finite_number`, `invalid_config`); `field` names it.", body = Problem, content_type = "application/problem+json"),
        (status = 503, description = "The session store failed (`storage_unavailable`); nothing was stored; retry after `Retry-After` seconds.", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(body): ApiJson<SessionCreate>,
) -> Result<(StatusCode, HeaderMap, Json<SessionView>), Problem> {
    let view = use_case::create(state.service(), caller.tenant(), body).await?;
    let headers = location_headers(&view.links.self_);
    Ok((StatusCode::CREATED, headers, Json(view)))
}

/// Query of `GET /v1/sessions`.
#[derive(Debug, Clone, Default, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct SessionListParams {
    /// Only sessions of this UAV.
    pub uav_id: Option<String>,
    /// Only sessions with this status.
    pub status: Option<SessionStatusDto>,
    /// Page size, 1–500 (default 50).
    pub limit: Option<u32>,
    /// Sessions to skip (default 0).
    pub offset: Option<u32>,
}

fn parse_list_query(pairs: Vec<(String, String)>) -> Result<ListQuery, Problem> {
    let mut query = ListQuery {
        limit: DEFAULT_PAGE_LIMIT,
        ..ListQuery::default()
    };
    for (name, value) in pairs {
        match name.as_str() {
            "uav_id" => {
                if !valid_uav_id(&value) {
                    return Err(Problem::invalid_parameter("uav_id", UAV_ID_RULE));
                }
                query.uav_id = Some(value);
            }
            "status" => {
                let status = match value.as_str() {
                    "active" => SessionStatusDto::Active,
                    "converged" => SessionStatusDto::Converged,
                    "terminated" => SessionStatusDto::Terminated,
                    _ => {
                        return Err(Problem::invalid_parameter(
                            "status",
                            "status must be one of active, converged, terminated",
                        ));
                    }
                };
                query.status = Some(status.into());
            }
            "limit" => {
                query.limit = value
                    .parse::<usize>()
                    .ok()
                    .filter(|l| (1..=MAX_PAGE_LIMIT).contains(l))
                    .ok_or_else(|| {
                        Problem::invalid_parameter(
                            "limit",
                            format!("limit must be an integer between 1 and {MAX_PAGE_LIMIT}"),
                        )
                    })?;
            }
            "offset" => {
                query.offset = value.parse::<u32>().map_err(|_| {
                    Problem::invalid_parameter("offset", "offset must be a non-negative integer")
                })? as usize;
            }
            other => {
                return Err(Problem::invalid_parameter(
                    other,
                    format!(
                        "unknown query parameter {other:?} (known: uav_id, status, limit, offset)"
                    ),
                ));
            }
        }
    }
    Ok(query)
}

/// List sessions, oldest first, optionally of one UAV or status.
#[utoipa::path(
    get,
    path = "/v1/sessions",
    tag = "sessions",
    params(SessionListParams),
    responses(
        (status = 200, description = "A page of sessions.", body = SessionPage),
        (status = 400, description = "A query parameter is invalid (`invalid_parameter`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_list(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(pairs): ApiQuery,
) -> Result<Json<SessionPage>, Problem> {
    let query = parse_list_query(pairs)?;
    Ok(Json(
        use_case::list(state.service(), caller.tenant(), query).await?,
    ))
}

/// Get a session: configuration, status, current estimate, next waypoint, legs so far.
#[utoipa::path(
    get,
    path = "/v1/sessions/{id}",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits).")),
    responses(
        (status = 200, description = "The session.", body = SessionView),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_get(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> Result<Json<SessionView>, Problem> {
    Ok(Json(
        use_case::get(state.service(), caller.tenant(), &id).await?,
    ))
}

/// Delete a session and its legs. Its UAV may then start a new one.
#[utoipa::path(
    delete,
    path = "/v1/sessions/{id}",
    tag = "sessions",
    params(("id" = String, Path, description = "Session id (32 hex digits).")),
    responses(
        (status = 204, description = "Deleted."),
        (status = 404, description = "No such session (`session_not_found`).", body = Problem, content_type = "application/problem+json"),
    )
)]
pub async fn session_delete(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> Result<StatusCode, Problem> {
    use_case::delete(state.service(), caller.tenant(), &id).await?;
    Ok(StatusCode::NO_CONTENT)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn list_query_names_the_bad_parameter() {
        let q = |pairs: &[(&str, &str)]| {
            parse_list_query(
                pairs
                    .iter()
                    .map(|(a, b)| ((*a).to_owned(), (*b).to_owned()))
                    .collect(),
            )
        };
        assert_eq!(q(&[]).map(|q| q.limit).ok(), Some(DEFAULT_PAGE_LIMIT));
        assert_eq!(
            q(&[("limit", "abc")]).err().and_then(|p| p.field),
            Some("limit".to_owned())
        );
        assert_eq!(
            q(&[("limit", "0")]).err().and_then(|p| p.field),
            Some("limit".to_owned())
        );
        assert_eq!(
            q(&[("colour", "red")]).err().and_then(|p| p.field),
            Some("colour".to_owned())
        );
        let ok = q(&[("uav_id", "u1"), ("status", "active"), ("offset", "5")]).ok();
        assert_eq!(ok.as_ref().map(|q| q.offset), Some(5));
    }
}
