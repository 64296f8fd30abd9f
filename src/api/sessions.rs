//! `/v1/sessions`: create, list, get, delete.

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use utoipa::IntoParams;

use super::AppState;
use super::dto::{
    BatchSettings, SessionConfigView, SessionCreate, SessionLinks, SessionPage, SessionStatusDto,
    SessionSummary, SessionView, config_field_pointer,
};
use super::dto::{MAX_NO_FLY_VERTICES, MAX_NO_FLY_ZONES};
use super::extract::{ApiJson, ApiPath, ApiQuery};
use super::problem::{Problem, ProblemCode};
use super::time::{now_ms, rfc3339_utc};
use crate::storage::{ListQuery, SessionId, SessionRecord, StoreError, random_u64};
use rssi_core::geometry::Point3;
use rssi_core::planner::Polygon;
use rssi_core::session::Session;

/// Largest accepted `flight.heading_candidates` (the planner loops over them).
pub const MAX_HEADING_CANDIDATES: u32 = 3600;
/// Largest accepted `solver.lm.patience`.
pub const MAX_LM_PATIENCE: u32 = 10_000;
/// Largest accepted `solver.pso.particles × solver.pso.max_iterations`.
pub const MAX_PSO_EVALUATIONS: u64 = 2_000_000;
/// Default and largest page size of a listing.
pub const DEFAULT_PAGE_LIMIT: usize = 50;
pub const MAX_PAGE_LIMIT: usize = 500;
/// Server-drawn seeds stay below 2^53 so that any JSON client holds them exactly.
const SEED_MASK: u64 = (1 << 53) - 1;

pub(crate) fn session_path(id: &str) -> String {
    format!("/v1/sessions/{id}")
}

/// `true` for 1–128 characters of `A-Z a-z 0-9 . _ : -`.
pub fn valid_uav_id(uav_id: &str) -> bool {
    (1..=128).contains(&uav_id.len())
        && uav_id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'_' | b':' | b'-'))
}

/// Path parameter `id`: an unknown or malformed id is the same 404.
pub(crate) fn parse_session_id(id: &str) -> Result<SessionId, Problem> {
    SessionId::parse(id).ok_or_else(|| session_not_found(id))
}

/// The stored session `sid` (`id` as the client wrote it), or its 404.
pub(crate) async fn load_session(
    state: &AppState,
    sid: &SessionId,
    id: &str,
) -> Result<SessionRecord, Problem> {
    state
        .store()
        .get(sid)
        .await
        .map_err(store_problem)?
        .ok_or_else(|| session_not_found(id))
}

/// The message of an invalid `uav_id`, wherever it is given.
pub(crate) const UAV_ID_RULE: &str = "uav_id must be 1-128 characters of A-Z a-z 0-9 . _ : -";

/// Headers of a 201: `Location` of what was created.
pub(crate) fn location_headers(path: &str) -> HeaderMap {
    let mut headers = HeaderMap::new();
    if let Ok(location) = HeaderValue::from_str(path) {
        headers.insert(header::LOCATION, location);
    }
    headers
}

pub(crate) fn session_not_found(id: &str) -> Problem {
    Problem::new(
        ProblemCode::SessionNotFound,
        format!("there is no session {id}"),
    )
}

pub(crate) fn store_problem(e: StoreError) -> Problem {
    match e {
        StoreError::NotFound(id) => session_not_found(id.as_str()),
        StoreError::ActiveSessionExists { uav_id, existing } => {
            let mut p = Problem::new(
                ProblemCode::UavHasActiveSession,
                format!(
                    "UAV {uav_id} already flies the active session {existing}; finish or delete it first"
                ),
            )
            .with_field("/uav_id");
            p.existing_session = Some(session_path(existing.as_str()));
            p
        }
        other => Problem::internal(other),
    }
}

/// Solver limits the core does not bound but the API must (a solve cannot
/// be interrupted once started).
pub(crate) fn check_solver_limits(
    pso_particles: u32,
    pso_iterations: u32,
    lm_patience: u32,
) -> Result<(), Problem> {
    if u64::from(pso_particles) * u64::from(pso_iterations) > MAX_PSO_EVALUATIONS {
        return Err(Problem::new(
            ProblemCode::InvalidConfig,
            format!(
                "solver.pso.particles × solver.pso.max_iterations must be at most {MAX_PSO_EVALUATIONS}"
            ),
        )
        .with_field("/solver/pso/max_iterations"));
    }
    if lm_patience > MAX_LM_PATIENCE {
        return Err(Problem::new(
            ProblemCode::InvalidConfig,
            format!("solver.lm.patience must be at most {MAX_LM_PATIENCE}"),
        )
        .with_field("/solver/lm/patience"));
    }
    Ok(())
}

/// The robust batch-fit knobs (`BatchSettings::check`) as a 422 `invalid_config`.
pub(crate) fn check_batch_settings(batch: &BatchSettings) -> Result<(), Problem> {
    batch.check().map_err(|(pointer, message)| {
        let name = pointer.trim_start_matches('/').replace('/', ".");
        Problem::new(ProblemCode::InvalidConfig, format!("{name} {message}")).with_field(pointer)
    })
}

pub(crate) fn session_view(record: &SessionRecord) -> SessionView {
    let s = &record.session;
    let last = s.last_outcome();
    SessionView {
        id: record.id.to_string(),
        uav_id: record.uav_id.clone(),
        status: s.status().into(),
        stop_reason: last.and_then(|o| o.stop_reason.as_ref()).map(Into::into),
        seed: s.seed(),
        version: record.version,
        created_at: rfc3339_utc(record.created_at_ms),
        updated_at: rfc3339_utc(record.updated_at_ms),
        start: s.start().into(),
        first_waypoint: s.first_waypoint().into(),
        next_waypoint: s.next_waypoint().map(Into::into),
        next_sequence: record.next_sequence(),
        legs_ingested: s.legs().len() as u64,
        estimate: last.map(Into::into),
        config: SessionConfigView::from(s.config()),
        links: SessionLinks::for_id(record.id.as_str()),
    }
}

fn session_summary(record: &SessionRecord) -> SessionSummary {
    let s = &record.session;
    SessionSummary {
        id: record.id.to_string(),
        uav_id: record.uav_id.clone(),
        status: s.status().into(),
        estimator: s.config().estimator.into(),
        legs_ingested: s.legs().len() as u64,
        estimate: s.last_outcome().map(|o| o.estimate.into()),
        created_at: rfc3339_utc(record.created_at_ms),
        updated_at: rfc3339_utc(record.updated_at_ms),
        links: SessionLinks::for_id(record.id.as_str()),
    }
}

/// The core session a create request asks for, with `seed`, after every
/// check of `POST /v1/sessions`; a problem's `field` points into `body`.
pub(crate) fn session_from_request(body: &SessionCreate, seed: u64) -> Result<Session, Problem> {
    if !valid_uav_id(&body.uav_id) {
        return Err(Problem::new(ProblemCode::InvalidBody, UAV_ID_RULE).with_field("/uav_id"));
    }
    if body.flight.heading_candidates == 0
        || body.flight.heading_candidates > MAX_HEADING_CANDIDATES
    {
        return Err(Problem::new(
            ProblemCode::InvalidConfig,
            format!("flight.heading_candidates must be between 1 and {MAX_HEADING_CANDIDATES}"),
        )
        .with_field("/flight/heading_candidates"));
    }
    check_solver_limits(
        body.solver.pso.particles,
        body.solver.pso.max_iterations,
        body.solver.lm.patience,
    )?;
    check_batch_settings(&body.solver.batch)?;
    let config = body.to_config();
    let start = Point3::new(body.start.x_m, body.start.y_m, 0.0);
    if body.no_fly_zones.len() > MAX_NO_FLY_ZONES {
        return Err(Problem::new(
            ProblemCode::InvalidConfig,
            format!("at most {MAX_NO_FLY_ZONES} no-fly zones"),
        )
        .with_field("/no_fly_zones"));
    }
    for (i, zone) in body.no_fly_zones.iter().enumerate() {
        if zone.vertices_m.len() < 3 || zone.vertices_m.len() > MAX_NO_FLY_VERTICES {
            return Err(Problem::new(
                ProblemCode::InvalidConfig,
                format!("a no-fly zone needs 3 to {MAX_NO_FLY_VERTICES} vertices"),
            )
            .with_field(format!("/no_fly_zones/{i}/vertices_m")));
        }
    }
    let zones: Vec<Polygon> = body
        .no_fly_zones
        .iter()
        .map(|z| Polygon {
            vertices_m: z.vertices_m.clone(),
        })
        .collect();
    Session::with_no_fly_zones(config, start, seed, zones).map_err(|e| {
        Problem::new(
            ProblemCode::InvalidConfig,
            format!("{}: {}", e.field, e.message),
        )
        .with_field(config_field_pointer(&e.field))
    })
}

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
    )
)]
pub async fn session_create(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<SessionCreate>,
) -> Result<(StatusCode, HeaderMap, Json<SessionView>), Problem> {
    let seed = body.seed.unwrap_or_else(|| random_u64() & SEED_MASK);
    let session = session_from_request(&body, seed)?;
    let record = SessionRecord::new(SessionId::generate(), body.uav_id, session, now_ms());
    let record = state.store().create(record).await.map_err(store_problem)?;
    let view = session_view(&record);
    state
        .metrics()
        .session_created(view.config.estimator.as_str());
    tracing::info!(
        session.id = %record.id,
        uav.id = %record.uav_id,
        session.seed = view.seed,
        session.estimator = view.config.estimator.as_str(),
        "session created"
    );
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
    ApiQuery(pairs): ApiQuery,
) -> Result<Json<SessionPage>, Problem> {
    let query = parse_list_query(pairs)?;
    let page = state
        .store()
        .list(query.clone())
        .await
        .map_err(store_problem)?;
    let next_offset = query.offset + page.items.len();
    let next = (next_offset < page.total && !page.items.is_empty()).then(|| {
        let mut url = format!("/v1/sessions?limit={}&offset={next_offset}", query.limit);
        if let Some(uav) = &query.uav_id {
            url.push_str(&format!("&uav_id={uav}"));
        }
        if let Some(status) = query.status {
            url.push_str(&format!("&status={}", status.as_str()));
        }
        url
    });
    Ok(Json(SessionPage {
        items: page.items.iter().map(session_summary).collect(),
        total: page.total as u64,
        limit: query.limit as u64,
        offset: query.offset as u64,
        next,
    }))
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
    ApiPath(id): ApiPath<String>,
) -> Result<Json<SessionView>, Problem> {
    let sid = parse_session_id(&id)?;
    let record = load_session(&state, &sid, &id).await?;
    Ok(Json(session_view(&record)))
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
    ApiPath(id): ApiPath<String>,
) -> Result<StatusCode, Problem> {
    let sid = parse_session_id(&id)?;
    if state.store().delete(&sid).await.map_err(store_problem)? {
        tracing::info!(session.id = %sid, "session deleted");
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(session_not_found(&id))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uav_ids() {
        assert!(valid_uav_id("uav-7"));
        assert!(valid_uav_id("fleet:a.b_c-1"));
        assert!(!valid_uav_id(""));
        assert!(!valid_uav_id("a b"));
        assert!(!valid_uav_id(&"x".repeat(129)));
    }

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
