//! Stored sessions as the use cases read them: the id a client writes, the
//! record behind it (or its 404), its views on the wire, and the fingerprint
//! that recognises a retried leg.

use rssi_core::geometry::Sample;

use super::time::rfc3339_utc;
use super::{Service, ServiceError};
use crate::geodesy::translate::SessionFrame;
use crate::storage::{SessionId, SessionListing, SessionRecord};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{
    EstimateView, LegOutcomeView, Position, SessionConfigView, SessionLinks, SessionSummary,
    SessionView,
};

/// The path of session `id` on the API.
pub fn session_path(id: &str) -> String {
    format!("/v1/sessions/{id}")
}

/// Path parameter `id`: an unknown or malformed id is the same 404.
pub(crate) fn parse_session_id(id: &str) -> Result<SessionId, Problem> {
    SessionId::parse(id).ok_or_else(|| session_not_found(id))
}

/// The stored session `sid` (`id` as the client wrote it) of `tenant`, or
/// its 404: another tenant's session is answered exactly as one that does
/// not exist, so that its existence does not leak.
pub(crate) async fn load_session(
    service: &Service,
    tenant: &str,
    sid: &SessionId,
    id: &str,
) -> Result<SessionRecord, ServiceError> {
    service
        .store()
        .get(sid)
        .await?
        .filter(|record| record.tenant == tenant)
        .ok_or_else(|| session_not_found(id).into())
}

/// The 404 of session `id`.
pub fn session_not_found(id: &str) -> Problem {
    Problem::new(
        ProblemCode::SessionNotFound,
        format!("there is no session {id}"),
    )
}

/// The declared frame of `record` (`None`: ENU without origin). A stored
/// frame that does not read back is a bug: logged, and the answers go
/// without their geodetic copy rather than fail.
pub(crate) fn record_frame(record: &SessionRecord) -> Option<SessionFrame> {
    stored_frame(&record.id, record.frame.as_deref())
}

fn stored_frame(id: &SessionId, frame: Option<&str>) -> Option<SessionFrame> {
    SessionFrame::from_stored(frame).unwrap_or_else(|p| {
        tracing::error!(session.id = %id, error = %p.detail, "stored frame unreadable");
        None
    })
}

pub(crate) fn session_view(record: &SessionRecord) -> SessionView {
    let s = &record.session;
    let last = s.last_outcome();
    let frame = record_frame(record);
    let mut estimate: Option<EstimateView> = last.map(Into::into);
    if let (Some(f), Some(e)) = (&frame, estimate.as_mut()) {
        f.annotate(e);
    }
    let next_waypoint: Option<Position> = s.next_waypoint().map(Into::into);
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
        next_waypoint,
        next_sequence: record.next_sequence(),
        legs_ingested: s.legs().len() as u64,
        geodetic: frame
            .as_ref()
            .map(|f| f.geodetic_view(estimate.as_ref(), next_waypoint)),
        frame: frame.as_ref().map(SessionFrame::view),
        estimate,
        config: SessionConfigView::from(s.config()),
        links: SessionLinks::for_id(record.id.as_str()),
    }
}

pub(crate) fn session_summary(record: &SessionListing) -> SessionSummary {
    let s = &record.head;
    SessionSummary {
        id: record.id.to_string(),
        uav_id: record.uav_id.clone(),
        status: s.status().into(),
        estimator: s.config().estimator.into(),
        legs_ingested: s.leg_count() as u64,
        estimate: s.last_estimate().map(Into::into),
        estimate_geodetic: stored_frame(&record.id, record.frame.as_deref())
            .zip(s.last_estimate())
            .map(|(f, e)| f.geo_position(e)),
        created_at: rfc3339_utc(record.created_at_ms),
        updated_at: rfc3339_utc(record.updated_at_ms),
        links: SessionLinks::for_id(record.id.as_str()),
    }
}

/// Fingerprint of a leg's samples: FNV-1a (64 bit) over the exact bits of
/// every number, stable across processes and versions (it is stored).
pub fn fingerprint(samples: &[Sample]) -> String {
    const OFFSET: u64 = 0xcbf2_9ce4_8422_2325;
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h = OFFSET;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= u64::from(*b);
            h = h.wrapping_mul(PRIME);
        }
    };
    eat(&(samples.len() as u64).to_le_bytes());
    for s in samples {
        for v in [s.position.x_m, s.position.y_m, s.position.z_m, s.rssi_dbm] {
            eat(&v.to_bits().to_le_bytes());
        }
        match s.timestamp_s {
            Some(t) => {
                eat(&[1]);
                eat(&t.to_bits().to_le_bytes());
            }
            None => eat(&[0]),
        }
    }
    format!("fnv1a64:{h:016x}")
}

pub(crate) fn outcome_view(record: &SessionRecord, index: usize) -> Option<LegOutcomeView> {
    let outcome = record.session.outcomes().get(index)?;
    let samples = record.session.legs().get(index)?;
    let received = record.legs.get(index).map_or(0, |l| l.received_at_ms);
    let mut view = LegOutcomeView::new(
        record.id.as_str(),
        outcome,
        samples.len(),
        rfc3339_utc(received),
    );
    if let Some(f) = record_frame(record) {
        f.annotate(&mut view.estimate);
        view.geodetic = Some(f.geodetic_view(Some(&view.estimate), view.next_waypoint));
    }
    Some(view)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rssi_core::geometry::Point3;

    #[test]
    fn fingerprint_sees_every_bit() {
        let a = vec![Sample::new(Point3::new(1.0, 2.0, 100.0), -60.0); 3];
        let mut b = a.clone();
        assert_eq!(fingerprint(&a), fingerprint(&b));
        b[2].rssi_dbm = f64::from_bits((-60.0f64).to_bits() + 1);
        assert_ne!(fingerprint(&a), fingerprint(&b));
        let mut c = a.clone();
        c[0].timestamp_s = Some(0.0);
        assert_ne!(fingerprint(&a), fingerprint(&c));
        assert!(fingerprint(&[]).starts_with("fnv1a64:"));
    }
}
