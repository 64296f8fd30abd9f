//! Legs: ingest one (idempotent by sequence number, committed by
//! compare-and-swap, with the batch grid cache around the solve), list and get.

use tracing::Instrument as _;

use super::sessions::{load_session, parse_session_id};
use super::time::{now_ms, rfc3339_utc};
use super::{Service, ServiceError};
use crate::storage::{LegAppend, LegRecord, SessionId, SessionRecord, StoreError};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{EstimatorDto, LegDetail, LegList, LegOutcomeView, SampleDto, SessionStatusDto};
use rssi_core::config::EstimatorKind;
use rssi_core::geometry::Sample;
use rssi_core::session::{LegError, SessionStatus};
use rssi_core::validation::ValidLeg;

/// How often a leg post re-reads the session after losing a compare-and-swap.
const MAX_CAS_ATTEMPTS: usize = 4;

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

fn sample_pointer(index: usize, field: &str) -> String {
    format!("/samples/{index}/{}", field.replace('.', "/"))
}

/// The problem of a leg the core rejects.
pub(crate) fn leg_problem(e: &LegError) -> Problem {
    let detail = e.to_string();
    match e {
        LegError::SessionClosed { status } => session_closed((*status).into(), &detail),
        LegError::TooFewSamples { .. } => {
            Problem::new(ProblemCode::TooFewSamples, detail).with_field("/samples")
        }
        LegError::TooManySamples { .. } => {
            Problem::new(ProblemCode::TooManySamples, detail).with_field("/samples")
        }
        LegError::NonFinite { index, field } => Problem::new(ProblemCode::NonFiniteNumber, detail)
            .with_field(sample_pointer(*index, field)),
        LegError::AltitudeNotPositive { index, .. } => {
            Problem::new(ProblemCode::AltitudeNotPositive, detail)
                .with_field(sample_pointer(*index, "position.z_m"))
        }
        LegError::OutOfRange { index, field, .. } => {
            Problem::new(ProblemCode::OutOfRange, detail).with_field(sample_pointer(*index, field))
        }
        LegError::Degenerate { .. } => {
            Problem::new(ProblemCode::DegenerateLeg, detail).with_field("/samples")
        }
    }
}

fn session_closed(status: SessionStatusDto, reason: &str) -> Problem {
    let word = match status {
        SessionStatusDto::Active => "active",
        SessionStatusDto::Converged => "converged",
        SessionStatusDto::Terminated => "terminated",
    };
    let mut p = Problem::new(
        ProblemCode::SessionClosed,
        format!(
            "the session is {word} ({reason}) and takes no more legs; create a new session to fly again"
        ),
    );
    p.session_status = Some(status);
    p
}

pub(crate) fn outcome_view(record: &SessionRecord, index: usize) -> Option<LegOutcomeView> {
    let outcome = record.session.outcomes().get(index)?;
    let samples = record.session.legs().get(index)?;
    let received = record.legs.get(index).map_or(0, |l| l.received_at_ms);
    Some(LegOutcomeView::new(
        record.id.as_str(),
        outcome,
        samples.len(),
        rfc3339_utc(received),
    ))
}

/// The `kind` label of a leg solve (metrics, logs).
pub(crate) fn solve_kind(estimator: EstimatorDto) -> &'static str {
    match estimator {
        EstimatorDto::Progressive => "leg_progressive",
        EstimatorDto::BatchMl => "leg_batch_ml",
        EstimatorDto::WeightedCentroid => "leg_weighted_centroid",
        EstimatorDto::Trilateration => "leg_trilateration",
    }
}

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

/// Ingest leg `sequence` of session `id` (as the client wrote it): a retry
/// of a stored leg (same sequence, same samples) is answered from the store;
/// otherwise the leg is checked, solved on the pool and committed by
/// compare-and-swap, re-reading the session when another writer won.
pub async fn ingest(
    service: &Service,
    id: &str,
    sequence: u64,
    samples: Vec<Sample>,
) -> Result<Ingested, ServiceError> {
    let sid = parse_session_id(id)?;
    let print = fingerprint(&samples);
    let span = tracing::info_span!("leg", session.id = %sid, leg.sequence = sequence);
    ingest_with_retries(service, &sid, id, sequence, samples, print)
        .instrument(span)
        .await
}

async fn ingest_with_retries(
    service: &Service,
    sid: &SessionId,
    id: &str,
    sequence: u64,
    samples: Vec<Sample>,
    print: String,
) -> Result<Ingested, ServiceError> {
    for _attempt in 0..MAX_CAS_ATTEMPTS {
        let record = load_session(service, sid, id).await?;
        match plan(&record, sequence, &print)? {
            Plan::Replay(index) => {
                service.metrics().leg_replayed();
                tracing::info!("leg retry answered from the store");
                let view = outcome_view(&record, index)
                    .ok_or_else(|| ServiceError::internal("stored leg without an outcome"))?;
                return Ok(Ingested::Replayed(view));
            }
            Plan::Ingest => {}
        }
        let config = *record.session.config();
        let leg = ValidLeg::for_session(samples.clone(), &config).map_err(|e| leg_problem(&e))?;

        let estimator = EstimatorDto::from(config.estimator);
        let kind = solve_kind(estimator);
        let mut session = record.session.clone();
        // Only batch sessions have grid sums: others must not take cache slots.
        let batch = config.estimator == EstimatorKind::BatchMl;
        if batch {
            let cached = service.grid_caches().take(sid);
            service.metrics().grid_cache_lookup(cached.is_some());
            if let Some(cache) = cached {
                session.restore_grid_cache(cache);
            }
        }
        let (mut session, result) = service
            .solver()
            .run(kind, move || {
                let result = session.ingest_valid_leg(&leg);
                (session, result)
            })
            .await?;
        // The sums go back to the process's cache whatever happens next (they
        // check themselves against the legs); the store keeps the session alone.
        if batch {
            service
                .grid_caches()
                .put(sid.clone(), session.take_grid_cache());
        }
        result.map_err(|e| leg_problem(&e))?;

        let now = now_ms();
        let append = LegAppend {
            expected_version: record.version,
            session,
            leg: LegRecord {
                sequence,
                fingerprint: print.clone(),
                received_at_ms: now,
            },
        };
        match service.store().append_leg(sid, append, now).await {
            Ok(updated) => {
                service.metrics().leg_ingested(estimator.as_str());
                let index = (sequence - 1) as usize;
                let view = outcome_view(&updated, index)
                    .ok_or_else(|| ServiceError::internal("committed leg without an outcome"))?;
                tracing::info!(
                    session.status = updated.status().as_str(),
                    estimate.x_m = view.estimate.position.x_m,
                    estimate.y_m = view.estimate.position.y_m,
                    "leg ingested"
                );
                return Ok(Ingested::Created(view));
            }
            Err(StoreError::VersionConflict { .. } | StoreError::LegOutOfOrder { .. }) => {
                // Someone else committed first: re-read and decide again (it
                // may have been this very leg, posted twice at once).
                tracing::debug!("lost a compare-and-swap; re-reading the session");
            }
            Err(e) => return Err(e.into()),
        }
    }
    Err(Problem::new(
        ProblemCode::ConcurrentUpdate,
        "the session kept changing while this leg was solved; retry the same request",
    )
    .into())
}

/// Every leg of session `id` with its outcome, in order.
pub async fn list(service: &Service, id: &str) -> Result<LegList, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, &sid, id).await?;
    let items = (0..record.session.outcomes().len())
        .filter_map(|k| outcome_view(&record, k))
        .collect();
    Ok(LegList {
        session_id: id.to_owned(),
        items,
    })
}

/// Leg `sequence` (1-based) of session `id`: its samples and its outcome.
pub async fn get(service: &Service, id: &str, sequence: u64) -> Result<LegDetail, ServiceError> {
    let sid = parse_session_id(id)?;
    let record = load_session(service, &sid, id).await?;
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
