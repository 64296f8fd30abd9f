//! The event stream of a session (`GET /v1/sessions/{id}/events`), free of
//! HTTP: the events are derived from the stored record alone, so they survive
//! restarts and are the same on every replica sharing a store.
//!
//! Every leg `k` (1-based) of a record yields, in order: a `leg` event with
//! the leg's answer (id `3k`), a `status` event when the leg changed the
//! status (id `3k + 1`), and a `waypoint` event with the next waypoint while
//! the session is active (id `3k + 2`); the creation yields `status` (id 1)
//! and the first `waypoint` (id 2). Ids grow with the log, so a client
//! reconnecting with `Last-Event-ID: n` is sent exactly the events after `n`.
//!
//! An open stream learns of new legs by re-reading the record from the store
//! every [`EventsConfig::poll_interval`] (the latency bound across replicas),
//! and at once when this process commits a leg ([`EventHub::leg_committed`]).
//! At most [`EventsConfig::max_streams`] streams are open at once per process.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};

use super::records::{load_session, outcome_view, parse_session_id};
use super::{Service, ServiceError};
use crate::storage::{SessionId, SessionRecord};
use crate::wire::problem::{Problem, ProblemCode};
use crate::wire::{
    LegOutcomeView, SessionStatusDto, StatusEvent, StreamEndEvent, StreamEndReason, WaypointEvent,
};
use rssi_core::session::SessionStatus;

/// Default of [`EventsConfig::poll_interval`], ms: a leg committed by another
/// replica reaches an open stream within this (plus one store read); a few
/// reads per second per stream.
pub const DEFAULT_EVENT_POLL_MS: u64 = 500;
/// Default of [`EventsConfig::keep_alive`], ms: below the usual 30–60 s idle
/// timeout of proxies and load balancers.
pub const DEFAULT_EVENT_KEEP_ALIVE_MS: u64 = 15_000;
/// Default of [`EventsConfig::max_streams`]: each open stream holds a
/// connection (of [`crate::http::DEFAULT_MAX_CONNECTIONS`]) and polls the store.
pub const DEFAULT_MAX_EVENT_STREAMS: usize = 64;

/// Event ids per leg: `leg`, `status`, `waypoint`.
const IDS_PER_LEG: u64 = 3;

/// Settings of the event streams (the `serve` flags `--events-*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventsConfig {
    /// How often an open stream re-reads its session from the store.
    pub poll_interval: Duration,
    /// Idle time after which a stream sends a keep-alive comment.
    pub keep_alive: Duration,
    /// Streams open at once; one more is `503 too_many_streams`.
    pub max_streams: usize,
}

impl Default for EventsConfig {
    fn default() -> Self {
        Self {
            poll_interval: Duration::from_millis(DEFAULT_EVENT_POLL_MS),
            keep_alive: Duration::from_millis(DEFAULT_EVENT_KEEP_ALIVE_MS),
            max_streams: DEFAULT_MAX_EVENT_STREAMS,
        }
    }
}

/// What the streams of one process share: the settings, the stream slots,
/// and the signal of a leg committed here.
pub struct EventHub {
    config: EventsConfig,
    slots: Arc<Semaphore>,
    commits: watch::Sender<u64>,
}

impl EventHub {
    pub fn new(config: EventsConfig) -> Self {
        Self {
            config,
            slots: Arc::new(Semaphore::new(config.max_streams)),
            commits: watch::Sender::new(0),
        }
    }

    pub fn config(&self) -> &EventsConfig {
        &self.config
    }

    /// Wake the open streams: this process committed a leg.
    pub fn leg_committed(&self) {
        self.commits.send_modify(|n| *n = n.wrapping_add(1));
    }

    /// Streams open now.
    pub fn open_streams(&self) -> usize {
        self.config
            .max_streams
            .saturating_sub(self.slots.available_permits())
    }
}

/// One event of a session's log.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionEvent {
    /// Position in the log (the SSE `id`).
    pub id: u64,
    pub data: EventData,
}

/// The kinds of event and their data.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(untagged)]
pub enum EventData {
    Leg(Box<LegOutcomeView>),
    Status(StatusEvent),
    Waypoint(WaypointEvent),
}

impl EventData {
    /// The SSE `event` name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Leg(_) => "leg",
            Self::Status(_) => "status",
            Self::Waypoint(_) => "waypoint",
        }
    }
}

/// The events of `record` with an id above `after` (all when `None`), in order.
pub fn events_after(record: &SessionRecord, after: Option<u64>) -> Vec<SessionEvent> {
    let session_id = record.id.to_string();
    let first_leg = after.map_or(0, |a| a / IDS_PER_LEG);
    let legs = record.session.outcomes().len() as u64;
    let mut events = Vec::new();
    for k in first_leg..=legs {
        let base = k.saturating_mul(IDS_PER_LEG);
        let index = k.saturating_sub(1) as usize;
        let (status, previous, stop_reason, waypoint, plan) = if k == 0 {
            (
                SessionStatus::Active,
                None,
                None,
                Some(record.session.first_waypoint()),
                None,
            )
        } else {
            let Some(outcome) = record.session.outcomes().get(index) else {
                break;
            };
            let previous = match index.checked_sub(1) {
                Some(p) => record
                    .session
                    .outcomes()
                    .get(p)
                    .map_or(SessionStatus::Active, |o| o.status),
                None => SessionStatus::Active,
            };
            if let Some(view) = outcome_view(record, index) {
                events.push(SessionEvent {
                    id: base,
                    data: EventData::Leg(Box::new(view)),
                });
            }
            (
                outcome.status,
                Some(previous),
                outcome.stop_reason.as_ref().map(Into::into),
                outcome.next_waypoint,
                outcome.next_leg_plan.map(Into::into),
            )
        };
        if previous != Some(status) {
            events.push(SessionEvent {
                id: base + 1,
                data: EventData::Status(StatusEvent {
                    session_id: session_id.clone(),
                    legs_ingested: k,
                    status: SessionStatusDto::from(status),
                    stop_reason,
                }),
            });
        }
        if let Some(waypoint) = waypoint.filter(|_| status == SessionStatus::Active) {
            events.push(SessionEvent {
                id: base + 2,
                data: EventData::Waypoint(WaypointEvent {
                    session_id: session_id.clone(),
                    sequence: k + 1,
                    waypoint: waypoint.into(),
                    next_leg_plan: plan,
                }),
            });
        }
    }
    events.retain(|e| after.is_none_or(|a| e.id > a));
    events
}

/// The `Last-Event-ID` header: an id this stream sent (a decimal number).
pub fn parse_last_event_id(text: &str) -> Result<u64, Problem> {
    text.trim().parse::<u64>().map_err(|_| {
        Problem::invalid_parameter(
            "Last-Event-ID",
            format!("Last-Event-ID must be the id of an event of this stream (a decimal number), not {text:?}"),
        )
    })
}

/// What a stream sends next.
#[derive(Debug, Clone, PartialEq)]
pub enum StreamItem {
    Event(SessionEvent),
    /// The last item: the stream closes after it.
    End(StreamEndEvent),
}

/// Where the stream stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Open,
    /// Send what is pending, then this end.
    Ending(StreamEndReason),
    Closed,
}

/// One open event stream: what it has sent, what it still has to send, and
/// its slot among [`EventsConfig::max_streams`] (freed when it is dropped).
pub struct EventStream {
    sid: SessionId,
    after: Option<u64>,
    version: Option<u64>,
    pending: VecDeque<SessionEvent>,
    phase: Phase,
    commits: watch::Receiver<u64>,
    poll_interval: Duration,
    _slot: OwnedSemaphorePermit,
}

impl EventStream {
    /// Open the stream of session `id` (as the client wrote it) of
    /// `tenant`, resuming after `last_event_id` when given: 404 for an
    /// unknown session or another tenant's, 400 for an unreadable id, 503
    /// `too_many_streams` when every slot is taken. (A session's tenant
    /// never changes, so the re-reads need not check it again.)
    pub async fn open(
        service: &Service,
        tenant: &str,
        id: &str,
        last_event_id: Option<&str>,
    ) -> Result<Self, ServiceError> {
        let sid = parse_session_id(id)?;
        let after = last_event_id.map(parse_last_event_id).transpose()?;
        let hub = service.events();
        let mut commits = hub.commits.subscribe();
        commits.borrow_and_update();
        let record = load_session(service, tenant, &sid, id).await?;
        let slot = Arc::clone(&hub.slots).try_acquire_owned().map_err(|_| {
            Problem::new(
                ProblemCode::TooManyStreams,
                format!(
                    "{} event streams are open, the most this server keeps; retry later",
                    hub.config.max_streams
                ),
            )
        })?;
        let mut stream = Self {
            sid,
            after,
            version: None,
            pending: VecDeque::new(),
            phase: Phase::Open,
            commits,
            poll_interval: hub.config.poll_interval,
            _slot: slot,
        };
        stream.absorb(Some(&record));
        Ok(stream)
    }

    /// The next item, waiting for the session to change when nothing is
    /// pending; `None` once the stream is over, or when `stop()` says so
    /// (checked after each wait: the server is shutting down).
    pub async fn next(
        &mut self,
        service: &Service,
        stop: &(dyn Fn() -> bool + Send + Sync),
    ) -> Option<StreamItem> {
        loop {
            if let Some(event) = self.pending.pop_front() {
                self.after = Some(event.id);
                return Some(StreamItem::Event(event));
            }
            match self.phase {
                Phase::Closed => return None,
                Phase::Ending(reason) => {
                    self.phase = Phase::Closed;
                    return Some(StreamItem::End(StreamEndEvent {
                        session_id: self.sid.to_string(),
                        reason,
                    }));
                }
                Phase::Open => {}
            }
            tokio::select! {
                () = tokio::time::sleep(self.poll_interval) => {}
                changed = self.commits.changed() => {
                    if changed.is_err() {
                        tokio::time::sleep(self.poll_interval).await;
                    }
                }
            }
            if stop() {
                return None;
            }
            self.commits.borrow_and_update();
            match service.store().get(&self.sid).await {
                Ok(record) => self.absorb(record.as_ref()),
                Err(e) => {
                    tracing::warn!(session.id = %self.sid, error = %e, "event stream: store read failed; retrying");
                }
            }
        }
    }

    /// Queue what `record` (`None`: deleted) holds beyond what was queued.
    fn absorb(&mut self, record: Option<&SessionRecord>) {
        let Some(record) = record else {
            self.phase = Phase::Ending(StreamEndReason::Deleted);
            return;
        };
        if self.version != Some(record.version) {
            let queued = self.pending.back().map(|e| e.id).or(self.after);
            self.pending.extend(events_after(record, queued));
            self.version = Some(record.version);
        }
        if record.status() != SessionStatus::Active {
            self.phase = Phase::Ending(StreamEndReason::Finished);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::test_support::leg;
    use rssi_core::config::SessionConfig;
    use rssi_core::geometry::Point3;
    use rssi_core::session::Session;

    fn record_with_legs(n: usize) -> SessionRecord {
        let start = Point3::new(-300.0, 0.0, 100.0);
        let session = Session::new(SessionConfig::default(), start, 7).unwrap();
        let mut record = SessionRecord::new(
            SessionId::generate(),
            crate::auth::DEFAULT_TENANT.into(),
            "uav".into(),
            session,
            0,
        );
        let mut from = start;
        for k in 0..n {
            let to = record.session.next_waypoint().unwrap();
            record.session.ingest_leg(&leg(from, to)).unwrap();
            record.legs.push(crate::storage::LegRecord {
                sequence: k as u64 + 1,
                fingerprint: String::new(),
                received_at_ms: 0,
            });
            from = to;
        }
        record
    }

    #[test]
    fn the_log_is_status_waypoint_then_per_leg_leg_waypoint_with_growing_ids() {
        let record = record_with_legs(2);
        let events = events_after(&record, None);
        let names: Vec<_> = events.iter().map(|e| (e.id, e.data.name())).collect();
        assert_eq!(
            names,
            [
                (1, "status"),
                (2, "waypoint"),
                (3, "leg"),
                (5, "waypoint"),
                (6, "leg"),
                (8, "waypoint")
            ]
        );
        // Resuming after any id gives exactly the tail.
        for cut in 0..=9 {
            let tail = events_after(&record, Some(cut));
            let expected: Vec<_> = events.iter().filter(|e| e.id > cut).cloned().collect();
            assert_eq!(tail, expected, "after {cut}");
        }
    }

    #[test]
    fn a_finished_session_ends_with_its_status_and_no_waypoint() {
        let mut record = record_with_legs(0);
        let mut from = record.session.start();
        while record.session.status() == SessionStatus::Active {
            let to = record.session.next_waypoint().unwrap();
            record.session.ingest_leg(&leg(from, to)).unwrap();
            record.legs.push(crate::storage::LegRecord {
                sequence: record.legs.len() as u64 + 1,
                fingerprint: String::new(),
                received_at_ms: 0,
            });
            from = to;
        }
        let events = events_after(&record, None);
        let last = events.last().unwrap();
        let n = record.legs.len() as u64;
        assert_eq!(last.id, 3 * n + 1);
        match &last.data {
            EventData::Status(s) => {
                assert_ne!(s.status, SessionStatusDto::Active);
                assert!(s.stop_reason.is_some());
                assert_eq!(s.legs_ingested, n);
            }
            other => panic!("last event {other:?}"),
        }
        assert_eq!(
            events.iter().filter(|e| e.data.name() == "status").count(),
            2
        );
    }

    #[test]
    fn last_event_id_must_be_a_number() {
        assert_eq!(parse_last_event_id(" 12 ").unwrap(), 12);
        let p = parse_last_event_id("12a").unwrap_err();
        assert_eq!(p.code, ProblemCode::InvalidParameter);
        assert_eq!(p.field.as_deref(), Some("Last-Event-ID"));
    }
}
