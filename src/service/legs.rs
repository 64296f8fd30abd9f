//! Legs: ingest one (idempotent by sequence number, committed by
//! compare-and-swap, with the batch grid cache around the solve), list and get.

use std::sync::Arc;

use tracing::Instrument as _;

use super::checks::{leg_problem, session_closed};
use super::records::{fingerprint, load_session, outcome_view, parse_session_id, record_frame};
use super::solve::solve_kind;
use super::time::now_ms;
use super::{Service, ServiceError};
use crate::geodesy::translate::leg_samples;
use crate::storage::{LegAppend, LegRecord, SessionId, SessionRecord, StoreError};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{EstimatorDto, LegDetail, LegList, LegOutcomeView, SampleDto};
use rssi_core::config::EstimatorKind;
use rssi_core::geometry::Sample;
use rssi_core::session::{Session, SessionStatus};
use rssi_core::validation::ValidLeg;

/// How often a leg post re-reads the session after losing a compare-and-swap.
const MAX_CAS_ATTEMPTS: usize = 4;

/// What a post of `sequence` with `fingerprint` means for the stored record.
enum Plan {
    Replay(usize),
    Ingest,
}

fn plan(record: &SessionRecord, sequence: u64, fingerprint: &str) -> Result<Plan, Problem> {
    let expected = record.next_sequence();
    if sequence == 0 {
        return Err(
            Problem::new(ProblemCode::InvalidBody, "sequence numbers start at 1")
                .with_field("/sequence"),
        );
    }
    if sequence < expected {
        let index = (sequence - 1) as usize;
        let same = record
            .legs
            .get(index)
            .is_some_and(|l| l.fingerprint == fingerprint);
        return if same {
            Ok(Plan::Replay(index))
        } else {
            Err(Problem::new(
                ProblemCode::LegConflict,
                format!(
                    "leg {sequence} is already stored with different samples; the session expects leg {expected} next"
                ),
            )
            .with_field("/sequence")
            .with_expected_sequence(expected))
        };
    }
    if record.status() != SessionStatus::Active {
        let reason = record
            .session
            .last_outcome()
            .and_then(|o| o.stop_reason.as_ref())
            .map_or_else(|| "stopped".to_owned(), |r| r.describe());
        return Err(session_closed(record.status().into(), &reason));
    }
    if sequence > expected {
        return Err(Problem::new(
            ProblemCode::SequenceGap,
            format!("leg {sequence} was posted but the session expects leg {expected} next"),
        )
        .with_field("/sequence")
        .with_expected_sequence(expected));
    }
    Ok(Plan::Ingest)
}

/// What a post of a leg did.
#[derive(Debug, Clone)]
pub enum Ingested {
    /// The leg was solved and committed: its answer.
    Created(LegOutcomeView),
    /// A retry of a stored leg: the answer stored with it.
    Replayed(LegOutcomeView),
}

/// Ingest leg `sequence` of session `id` of `tenant` as posted: the
/// samples in the session's frame (ENU positions, or
/// latitude/longitude/altitude in a `wgs84` session) translated to ENU with
/// the frame stored at creation (it never changes, so one read decides). A
/// retry of a stored leg (same sequence, same samples) is answered from the
/// store; otherwise the leg is checked, solved on the pool and committed by
/// compare-and-swap, re-reading the session when another writer won. The
/// read that gives the frame is the first attempt's: one copy of the session
/// per attempt, not two.
pub async fn ingest_posted(
    service: &Service,
    tenant: &str,
    id: &str,
    sequence: u64,
    samples: &[SampleDto],
) -> Result<Ingested, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, tenant, &sid, id).await?;
    let frame = record_frame(&record);
    let samples = leg_samples(frame.as_ref(), samples)?;
    let print = fingerprint(&samples);
    let span = tracing::info_span!("leg", session.id = %sid, leg.sequence = sequence);
    let target = Target {
        tenant,
        sid: &sid,
        id,
    };
    ingest_with_retries(service, target, sequence, samples, print, record)
        .instrument(span)
        .await
}

/// The session a leg is posted to: its tenant, its id and the id as written.
#[derive(Clone, Copy)]
struct Target<'a> {
    tenant: &'a str,
    sid: &'a SessionId,
    id: &'a str,
}

/// Up to [`MAX_CAS_ATTEMPTS`] rounds of read, decide, solve and commit; the
/// first round decides on `first_read`, the session as read for the frame.
async fn ingest_with_retries(
    service: &Service,
    target: Target<'_>,
    sequence: u64,
    mut samples: Vec<Sample>,
    print: String,
    first_read: SessionRecord,
) -> Result<Ingested, ServiceError> {
    let Target { tenant, sid, id } = target;
    let mut checked: Option<Arc<ValidLeg>> = None;
    let adding = samples.len();
    let mut first_read = Some(first_read);
    for _attempt in 0..MAX_CAS_ATTEMPTS {
        let record = match first_read.take() {
            Some(record) => record,
            None => load_session(service, tenant, sid, id).await?,
        };
        if let Plan::Replay(index) = plan(&record, sequence, &print)? {
            service.metrics().leg_replayed();
            tracing::info!("leg retry answered from the store");
            let view = outcome_view(&record, index)
                .ok_or_else(|| ServiceError::internal("stored leg without an outcome"))?;
            return Ok(Ingested::Replayed(view));
        }
        // A session's limits never change: the samples are checked once,
        // on the first attempt that gets this far, and shared after that.
        let leg = match &checked {
            Some(leg) => Arc::clone(leg),
            None => {
                service.limits().check_leg(samples.len())?;
                let leg =
                    ValidLeg::for_session(std::mem::take(&mut samples), record.session.config())
                        .map_err(|e| leg_problem(&e))?;
                Arc::clone(checked.insert(Arc::new(leg)))
            }
        };
        // The session may have grown since the last attempt: checked each time.
        let held = record.session.legs().iter().map(Vec::len).sum();
        service.limits().check_session_samples(held, adding)?;
        let version = record.version;
        let session = solve_leg(service, tenant, sid, record.session, leg).await?;
        let leg_record = LegRecord {
            sequence,
            fingerprint: print.clone(),
            received_at_ms: now_ms(),
        };
        if let Some(view) = commit(service, sid, version, session, leg_record).await? {
            return Ok(Ingested::Created(view));
        }
    }
    Err(Problem::new(
        ProblemCode::ConcurrentUpdate,
        "the session kept changing while this leg was solved; retry the same request",
    )
    .into())
}

/// The stored session (read for this attempt alone, so it is moved in,
/// not copied) with `leg` ingested, solved on the pool. A batch
/// session borrows its grid sums from the process's cache for the solve and
/// gives them back whatever happens next (they check themselves against the
/// legs); the store keeps the session alone. Other sessions have no grid
/// sums and take no cache slot.
async fn solve_leg(
    service: &Service,
    tenant: &str,
    sid: &SessionId,
    mut session: Session,
    leg: Arc<ValidLeg>,
) -> Result<Session, ServiceError> {
    let estimator = session.config().estimator;
    let kind = solve_kind(estimator.into());
    let batch = estimator == EstimatorKind::BatchMl;
    if batch {
        let cached = service.grid_caches().take(sid);
        service.metrics().grid_cache_lookup(cached.is_some());
        if let Some(cache) = cached {
            session.restore_grid_cache(cache);
        }
    }
    let (mut session, result) = service
        .solver()
        .run(tenant, kind, move || {
            let result = session.ingest_valid_leg(&leg);
            (session, result)
        })
        .await?;
    if batch {
        service
            .grid_caches()
            .put(sid.clone(), session.take_grid_cache());
    }
    result.map_err(|e| leg_problem(&e))?;
    Ok(session)
}

/// Append the leg by compare-and-swap on the `version` the session was read at:
/// its answer, or `None` when another writer committed first (the caller
/// re-reads and decides again: it may have been this very leg, posted twice
/// at once).
async fn commit(
    service: &Service,
    sid: &SessionId,
    version: u64,
    session: Session,
    leg: LegRecord,
) -> Result<Option<LegOutcomeView>, ServiceError> {
    let estimator = EstimatorDto::from(session.config().estimator);
    let index = (leg.sequence - 1) as usize;
    let now = leg.received_at_ms;
    let append = LegAppend {
        expected_version: version,
        session,
        leg,
    };
    match service.store().append_leg(sid, append, now).await {
        Ok(updated) => {
            service.metrics().leg_ingested(estimator.as_str());
            service.events().leg_committed();
            let view = outcome_view(&updated, index)
                .ok_or_else(|| ServiceError::internal("committed leg without an outcome"))?;
            tracing::info!(
                session.status = updated.status().as_str(),
                estimate.x_m = view.estimate.position.x_m,
                estimate.y_m = view.estimate.position.y_m,
                "leg ingested"
            );
            Ok(Some(view))
        }
        Err(StoreError::VersionConflict { .. } | StoreError::LegOutOfOrder { .. }) => {
            tracing::debug!("lost a compare-and-swap; re-reading the session");
            Ok(None)
        }
        Err(e) => Err(e.into()),
    }
}

/// Every leg of session `id` of `tenant` with its outcome, in order.
pub async fn list(service: &Service, tenant: &str, id: &str) -> Result<LegList, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, tenant, &sid, id).await?;
    let items = (0..record.session.outcomes().len())
        .filter_map(|k| outcome_view(&record, k))
        .collect();
    Ok(LegList {
        session_id: id.to_owned(),
        items,
    })
}

/// Leg `sequence` (1-based) of session `id`: its samples and its outcome.
pub async fn get(
    service: &Service,
    tenant: &str,
    id: &str,
    sequence: u64,
) -> Result<LegDetail, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, tenant, &sid, id).await?;
    let not_found = || {
        Problem::new(
            ProblemCode::LegNotFound,
            format!(
                "session {id} has {} legs; there is no leg {sequence}",
                record.legs.len()
            ),
        )
    };
    let index =
        usize::try_from(sequence.checked_sub(1).ok_or_else(not_found)?).map_err(|_| not_found())?;
    let outcome = outcome_view(&record, index).ok_or_else(not_found)?;
    let samples = record
        .session
        .legs()
        .get(index)
        .map(|leg| leg.iter().map(SampleDto::from).collect())
        .unwrap_or_default();
    Ok(LegDetail { outcome, samples })
}
