//! Export and import: a session as one JSON document, and a new session
//! replayed from one (see [`super::replay`] for what is replayed and compared).

use std::sync::Arc;

use tracing::Instrument as _;

use super::checks::session_closed;
use super::records::{fingerprint, load_session, parse_session_id, record_frame, session_view};
use super::replay::{ExportDocument, Replay, export_session};
use super::solve::solve_kind;
use super::time::now_ms;
use super::{Service, ServiceError};
use crate::geodesy::exports::{self, MapSession};
use crate::geodesy::translate::{SessionFrame, request_frame};
use crate::storage::{LegRecord, ListQuery, SessionId, SessionRecord, StoreError};
use crate::wire::ExportJson;
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{EstimatorDto, SessionExport, SessionStatusDto, SessionView, enu_samples};
use rssi_core::geometry::Sample;
use rssi_core::session::SessionStatus;

/// Default largest body of `POST /v1/sessions/import`: 8 MiB, a session
/// of about 2 000 legs of 21 samples with their answers (a 4.7 MB import
/// took 7 s of server time, issue 12).
pub const DEFAULT_MAX_IMPORT_BYTES: usize = 8 * 1024 * 1024;

/// An export of an active session cannot be imported under a UAV that has an
/// active session: say so before replaying its legs. (The store's create is
/// still the rule's authority, should a session start in between.)
async fn refuse_busy_uav(
    service: &Service,
    tenant: &str,
    doc: &ExportDocument,
    uav_id: &str,
) -> Result<(), ServiceError> {
    if doc.export().result.status != SessionStatusDto::Active {
        return Ok(());
    }
    let busy = service
        .store()
        .list(ListQuery {
            tenant: tenant.to_owned(),
            uav_id: Some(uav_id.to_owned()),
            status: Some(SessionStatus::Active),
            limit: 1,
            offset: 0,
        })
        .await?;
    match busy.items.into_iter().next() {
        Some(existing) => Err(StoreError::ActiveSessionExists {
            uav_id: uav_id.to_owned(),
            existing: existing.id,
        }
        .into()),
        None => Ok(()),
    }
}

async fn import_replayed(
    service: &Service,
    tenant: &str,
    id: SessionId,
    doc: Arc<ExportDocument>,
    verify: bool,
    uav_id: Option<String>,
) -> Result<SessionView, ServiceError> {
    let mut replay = Replay::start(&doc, verify, uav_id.as_deref())?;
    let uav_id = uav_id.unwrap_or_else(|| doc.export().request.uav_id.clone());
    service.limits().check_session(replay.session().config())?;
    super::sessions::check_tenant_quota(service, tenant).await?;
    refuse_busy_uav(service, tenant, &doc, &uav_id).await?;
    let estimator = EstimatorDto::from(replay.session().config().estimator);
    let kind = solve_kind(estimator);
    let mut held = 0_usize;
    for leg in &doc.export().legs {
        service.limits().check_leg(leg.samples.len())?;
        service
            .limits()
            .check_session_samples(held, leg.samples.len())
            .map_err(|p| p.with_field("/legs"))?;
        held = held.saturating_add(leg.samples.len());
    }
    for index in 0..doc.leg_count() {
        let leg_doc = Arc::clone(&doc);
        let (back, result) = service
            .solver()
            .run(tenant, kind, move || {
                let result = replay.step(&leg_doc, index);
                (replay, result)
            })
            .await?;
        replay = back;
        if let Some(mismatch) = result?.mismatch {
            return Err(mismatch.problem().into());
        }
    }
    if let Some(mismatch) = replay.check_result(&doc)? {
        return Err(mismatch.problem().into());
    }

    let now = now_ms();
    let legs = doc
        .export()
        .legs
        .iter()
        .map(|leg| {
            // Every leg replayed, so every sample converts.
            let samples: Vec<Sample> = enu_samples(&leg.samples).unwrap_or_default();
            LegRecord {
                sequence: leg.sequence,
                fingerprint: fingerprint(&samples),
                received_at_ms: now,
            }
        })
        .collect::<Vec<_>>();
    let frame = request_frame(&doc.export().request)?;
    let mut record = SessionRecord::new(id, tenant.to_owned(), uav_id, replay.into_session(), now)
        .with_frame(frame.as_ref().map(SessionFrame::to_stored));
    // One write per leg after the create, as if they had been posted.
    record.version += legs.len() as u64;
    record.legs = legs;
    let record = service.store().create(record).await?;
    let view = session_view(&record);
    service.metrics().session_created(estimator.as_str());
    tracing::info!(
        uav.id = %record.uav_id,
        session.legs = record.legs.len(),
        session.status = record.status().as_str(),
        "session imported"
    );
    Ok(view)
}

/// The export document of session `id` of `tenant`.
pub async fn export(
    service: &Service,
    tenant: &str,
    id: &str,
) -> Result<SessionExport, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, tenant, &sid, id).await?;
    Ok(export_session(&record, now_ms())?)
}

/// Import an export document (up to `--max-import-bytes` of JSON, parsed
/// off the async threads) as a new session: replay every leg through the
/// solver (comparing each answer with the recorded one when `verify`), then
/// store the session and all its legs at once, under `uav_id` or the
/// export's UAV.
pub async fn import(
    service: &Service,
    tenant: &str,
    bytes: Vec<u8>,
    verify: bool,
    uav_id: Option<String>,
) -> Result<SessionView, ServiceError> {
    let doc = tokio::task::spawn_blocking(move || ExportDocument::parse(&bytes))
        .await
        .map_err(|e| ServiceError::internal(format!("export parse task failed: {e}")))??;
    let doc = Arc::new(doc);
    let id = SessionId::generate();
    let span = tracing::info_span!(
        "import",
        session.id = %id,
        source.session_id = %doc.export().source.session_id,
        import.verify = verify
    );
    import_replayed(service, tenant, id, doc, verify, uav_id)
        .instrument(span)
        .await
}

/// A map export's format (`GET /v1/sessions/{id}/export?format=`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MapFormat {
    /// GeoJSON (RFC 7946), `application/geo+json`.
    GeoJson,
    /// KML 2.2, `application/vnd.google-earth.kml+xml`.
    Kml,
    /// The next leg as a QGroundControl `.plan` mission, `application/json`.
    QgcPlan,
}

impl MapFormat {
    /// The media type of the document.
    pub fn content_type(self) -> &'static str {
        match self {
            Self::GeoJson => "application/geo+json",
            Self::Kml => "application/vnd.google-earth.kml+xml",
            Self::QgcPlan => "application/json",
        }
    }

    /// The file name extension of the document.
    pub fn extension(self) -> &'static str {
        match self {
            Self::GeoJson => "geojson",
            Self::Kml => "kml",
            Self::QgcPlan => "plan",
        }
    }
}

/// Session `id` of `tenant` as a map document of `format`. A session without a
/// geodetic origin (ENU without `frame.origin`) has no place on a map: 422
/// `not_georeferenced`; a stopped session has no next leg to plan: 422
/// `session_closed` for the `.plan`.
pub async fn map_export(
    service: &Service,
    tenant: &str,
    id: &str,
    format: MapFormat,
) -> Result<String, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, tenant, &sid, id).await?;
    let frame = record_frame(&record).ok_or_else(|| {
        Problem::new(
            ProblemCode::NotGeoreferenced,
            format!(
                "session {id} is in ENU metres without a geodetic origin, so it has no place on a map; create it with frame.origin (or frame.kind wgs84)"
            ),
        )
        .with_field("format")
    })?;
    let map = MapSession {
        session_id: record.id.as_str(),
        uav_id: &record.uav_id,
        session: &record.session,
        frame: &frame,
    };
    let text = match format {
        MapFormat::GeoJson => exports::geojson(&map).to_string(),
        MapFormat::Kml => exports::kml(&map),
        MapFormat::QgcPlan => {
            let plan = exports::plan(&map).ok_or_else(|| {
                session_closed(
                    record.status().into(),
                    "the session has stopped: there is no next leg to plan",
                )
            })?;
            serde_json::to_string(&ExportJson::Plan(Box::new(plan)))
                .map_err(|e| ServiceError::internal(format!("plan serialisation: {e}")))?
        }
    };
    Ok(text)
}
