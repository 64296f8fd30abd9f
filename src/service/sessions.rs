//! Sessions: create (every check of a create request), list, get, delete.

use super::time::{now_ms, rfc3339_utc};
use super::{Service, ServiceError};
use crate::storage::{ListQuery, SessionId, SessionRecord, random_u64};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{
    SessionConfigView, SessionCreate, SessionLinks, SessionPage, SessionSummary, SessionView,
    config_field_pointer,
};
use rssi_core::geometry::Point3;
use rssi_core::planner::Polygon;
use rssi_core::session::Session;
use rssi_core::validation::ConfigError;

/// Default and largest page size of a listing.
pub const DEFAULT_PAGE_LIMIT: usize = 50;
pub const MAX_PAGE_LIMIT: usize = 500;
/// Server-drawn seeds stay below 2^53 so that any JSON client holds them exactly.
const SEED_MASK: u64 = (1 << 53) - 1;

pub fn session_path(id: &str) -> String {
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
    service: &Service,
    sid: &SessionId,
    id: &str,
) -> Result<SessionRecord, ServiceError> {
    service
        .store()
        .get(sid)
        .await?
        .ok_or_else(|| session_not_found(id).into())
}

/// The message of an invalid `uav_id`, wherever it is given.
pub(crate) const UAV_ID_RULE: &str = "uav_id must be 1-128 characters of A-Z a-z 0-9 . _ : -";

/// The 404 of session `id`.
pub fn session_not_found(id: &str) -> Problem {
    Problem::new(
        ProblemCode::SessionNotFound,
        format!("there is no session {id}"),
    )
}

/// A configuration the core rejects, as the 422 `invalid_config` naming the
/// request's field (`/flight/sample_spacing_m`) in `field` and, dotted, in
/// the detail.
pub(crate) fn config_problem(e: &ConfigError) -> Problem {
    let pointer = config_field_pointer(&e.field);
    let name = pointer.trim_start_matches('/').replace('/', ".");
    Problem::new(ProblemCode::InvalidConfig, format!("{name}: {}", e.message)).with_field(pointer)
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
    let config = body.to_config();
    let start = Point3::new(body.start.x_m, body.start.y_m, 0.0);
    let zones: Vec<Polygon> = body
        .no_fly_zones
        .iter()
        .map(|z| Polygon {
            vertices_m: z.vertices_m.clone(),
        })
        .collect();
    Session::with_no_fly_zones(config, start, seed, zones).map_err(|e| config_problem(&e))
}

/// Create a session (a server-drawn seed when the request has none).
pub async fn create(service: &Service, body: SessionCreate) -> Result<SessionView, ServiceError> {
    let seed = body.seed.unwrap_or_else(|| random_u64() & SEED_MASK);
    let session = session_from_request(&body, seed)?;
    let record = SessionRecord::new(SessionId::generate(), body.uav_id, session, now_ms());
    let record = service.store().create(record).await?;
    let view = session_view(&record);
    service
        .metrics()
        .session_created(view.config.estimator.as_str());
    tracing::info!(
        session.id = %record.id,
        uav.id = %record.uav_id,
        session.seed = view.seed,
        session.estimator = view.config.estimator.as_str(),
        "session created"
    );
    Ok(view)
}

/// One page of sessions, oldest first, with the link to the next page.
pub async fn list(service: &Service, query: ListQuery) -> Result<SessionPage, ServiceError> {
    let page = service.store().list(query.clone()).await?;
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
    Ok(SessionPage {
        items: page.items.iter().map(session_summary).collect(),
        total: page.total as u64,
        limit: query.limit as u64,
        offset: query.offset as u64,
        next,
    })
}

/// The session `id` as the client wrote it.
pub async fn get(service: &Service, id: &str) -> Result<SessionView, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, &sid, id).await?;
    Ok(session_view(&record))
}

/// Delete session `id` and its legs.
pub async fn delete(service: &Service, id: &str) -> Result<(), ServiceError> {
    let sid = parse_session_id(id)?;
    if service.store().delete(&sid).await? {
        tracing::info!(session.id = %sid, "session deleted");
        Ok(())
    } else {
        Err(session_not_found(id).into())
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
}
