//! Sessions: create (every check of a create request), list, get, delete.

use super::checks::session_from_request;
use super::records::{
    load_session, parse_session_id, session_not_found, session_summary, session_view,
};
use super::time::now_ms;
use super::{Service, ServiceError};
use crate::geodesy::translate::SessionFrame;
use crate::storage::{ListQuery, SessionId, SessionRecord, random_u64};
use crate::wire::{SessionCreate, SessionPage, SessionView};

/// Default and largest page size of a listing.
pub const DEFAULT_PAGE_LIMIT: usize = 50;
pub const MAX_PAGE_LIMIT: usize = 500;
/// Server-drawn seeds stay below 2^53 so that any JSON client holds them exactly.
const SEED_MASK: u64 = (1 << 53) - 1;

/// Create a session of `tenant` (a server-drawn seed when the request has none).
pub async fn create(
    service: &Service,
    tenant: &str,
    body: SessionCreate,
) -> Result<SessionView, ServiceError> {
    let seed = body.seed.unwrap_or_else(|| random_u64() & SEED_MASK);
    let (session, frame) = session_from_request(&body, seed)?;
    service.limits().check_session(session.config())?;
    check_tenant_quota(service, tenant).await?;
    let record = SessionRecord::new(
        SessionId::generate(),
        tenant.to_owned(),
        body.uav_id,
        session,
        now_ms(),
    )
    .with_frame(frame.as_ref().map(SessionFrame::to_stored));
    let record = service.store().create(record).await?;
    let view = session_view(&record);
    service
        .metrics()
        .session_created(view.config.estimator.as_str());
    tracing::info!(
        session.id = %record.id,
        tenant = %record.tenant,
        uav.id = %record.uav_id,
        session.seed = view.seed,
        session.estimator = view.config.estimator.as_str(),
        "session created"
    );
    Ok(view)
}

/// `tenant` may hold no more sessions than `--max-sessions-per-tenant`
/// (checked before the insert: creates racing each other may overshoot by
/// the number of them in flight).
pub(crate) async fn check_tenant_quota(
    service: &Service,
    tenant: &str,
) -> Result<(), ServiceError> {
    let held = service
        .store()
        .list(ListQuery {
            tenant: tenant.to_owned(),
            limit: 0,
            ..ListQuery::default()
        })
        .await?
        .total;
    service.limits().check_tenant_sessions(held)?;
    Ok(())
}

/// One page of `tenant`'s sessions, oldest first, with the link to the next page.
pub async fn list(
    service: &Service,
    tenant: &str,
    mut query: ListQuery,
) -> Result<SessionPage, ServiceError> {
    query.tenant = tenant.to_owned();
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

/// The session `id` (as the client wrote it) of `tenant`.
pub async fn get(service: &Service, tenant: &str, id: &str) -> Result<SessionView, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, tenant, &sid, id).await?;
    Ok(session_view(&record))
}

/// Delete session `id` of `tenant` and its legs (the owner is checked
/// first; it never changes, so the check cannot go stale).
pub async fn delete(service: &Service, tenant: &str, id: &str) -> Result<(), ServiceError> {
    let sid = parse_session_id(id)?;
    load_session(service, tenant, &sid, id).await?;
    if service.store().delete(&sid).await? {
        tracing::info!(session.id = %sid, "session deleted");
        Ok(())
    } else {
        Err(session_not_found(id).into())
    }
}
