//! The decoded sessions a SQL store read or wrote last, kept in this process.
//!
//! Reading a session from SQLite or PostgreSQL decodes every leg row
//! (inflate, CBOR), and a leg post reads its session first: without this the
//! decoding of all earlier legs, not the solve, is most of what a
//! `progressive` leg costs the server. An entry is used only while the
//! session row still carries the version and update time it was kept at, so
//! a session another replica has written since is read from the rows again,
//! never served stale: the answers are the same with or without it.

use std::sync::{Mutex, MutexGuard, PoisonError};

use super::recently_used::RecentlyUsed;
use super::{LegRecord, SessionId};
use rssi_core::session::Session;

/// Samples of all kept sessions together (a 30-leg session of 11-sample
/// legs holds 330, so about 400 such sessions); the least recently used
/// sessions go first beyond it. The in-memory store keeps as many decoded
/// ([`super::memory`]) and encodes the rest. The bound is in samples because a session's
/// size grows with them (its answers with its legs); its bytes were not
/// measured.
pub const DECODED_SESSION_SAMPLES: usize = 1 << 17;

/// What a session row says of the write it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RowStamp {
    pub version: u64,
    pub updated_at_ms: u64,
}

struct Entry {
    stamp: RowStamp,
    session: Session,
    legs: Vec<LegRecord>,
    samples: usize,
}

#[derive(Default)]
struct Entries {
    /// Samples of all entries.
    samples: usize,
    by_session: RecentlyUsed<Entry>,
}

impl Entries {
    fn remove(&mut self, id: &SessionId) {
        if let Some(old) = self.by_session.remove(id) {
            self.samples -= old.samples;
        }
    }
}

/// At most [`DECODED_SESSION_SAMPLES`] samples' worth of decoded sessions.
pub struct DecodedSessions {
    capacity_samples: usize,
    entries: Mutex<Entries>,
}

impl Default for DecodedSessions {
    fn default() -> Self {
        Self::new(DECODED_SESSION_SAMPLES)
    }
}

fn samples_of(session: &Session) -> usize {
    session.legs().iter().map(Vec::len).sum()
}

impl DecodedSessions {
    pub fn new(capacity_samples: usize) -> Self {
        Self {
            capacity_samples,
            entries: Mutex::new(Entries::default()),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Entries> {
        self.entries.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// The session and its leg records as kept at `stamp` (`None`: not
    /// kept, or kept at another write).
    pub fn get(&self, id: &SessionId, stamp: RowStamp) -> Option<(Session, Vec<LegRecord>)> {
        let mut entries = self.lock();
        let entry = entries.by_session.get_mut(id)?;
        (entry.stamp == stamp).then(|| (entry.session.clone(), entry.legs.clone()))
    }

    /// Keep `session` as the row holds it at `stamp`, dropping the least
    /// recently used beyond the capacity (a session larger than the whole
    /// capacity is not kept).
    pub fn put(&self, id: &SessionId, stamp: RowStamp, session: &Session, legs: &[LegRecord]) {
        let samples = samples_of(session);
        let mut entries = self.lock();
        entries.remove(id);
        if samples > self.capacity_samples {
            return;
        }
        entries.samples += samples;
        entries.by_session.insert(
            id.clone(),
            Entry {
                stamp,
                session: session.clone(),
                legs: legs.to_vec(),
                samples,
            },
        );
        while entries.samples > self.capacity_samples {
            let Some(old) = entries.by_session.pop_oldest() else {
                break;
            };
            entries.samples -= old.samples;
        }
    }

    pub fn forget(&self, id: &SessionId) {
        self.lock().remove(id);
    }

    /// Sessions kept.
    pub fn len(&self) -> usize {
        self.lock().by_session.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rssi_core::config::SessionConfig;
    use rssi_core::geometry::{Point3, Sample};

    fn session_with(samples: usize) -> Session {
        let mut config = SessionConfig::default();
        config.estimator = rssi_core::config::EstimatorKind::WeightedCentroid;
        let mut s = Session::new(config, Point3::new(0.0, 0.0, 100.0), 7).expect("valid config");
        let leg: Vec<Sample> = (0..samples)
            .map(|k| Sample {
                position: Point3::new(10.0 * k as f64, 0.0, 100.0),
                rssi_dbm: -60.0 - k as f64,
                timestamp_s: None,
            })
            .collect();
        s.ingest_leg(&leg).expect("leg");
        s
    }

    fn stamp(version: u64) -> RowStamp {
        RowStamp {
            version,
            updated_at_ms: 1_000 + version,
        }
    }

    #[test]
    fn an_entry_serves_only_the_write_it_was_kept_at() {
        let cache = DecodedSessions::new(100);
        let id = SessionId::generate();
        let s = session_with(5);
        cache.put(&id, stamp(2), &s, &[]);
        assert_eq!(cache.get(&id, stamp(2)).map(|(got, _)| got), Some(s));
        assert!(cache.get(&id, stamp(3)).is_none(), "a newer version");
        let moved = RowStamp {
            version: 2,
            updated_at_ms: 5,
        };
        assert!(
            cache.get(&id, moved).is_none(),
            "the same version written at another time"
        );
        cache.forget(&id);
        assert!(cache.get(&id, stamp(2)).is_none());
    }

    #[test]
    fn the_least_recently_used_go_first_beyond_the_sample_capacity() {
        let cache = DecodedSessions::new(12);
        let (a, b, c) = (
            SessionId::generate(),
            SessionId::generate(),
            SessionId::generate(),
        );
        let s = session_with(5);
        cache.put(&a, stamp(1), &s, &[]);
        cache.put(&b, stamp(1), &s, &[]);
        // `a` used after `b`: `b` is the oldest when `c` comes.
        assert!(cache.get(&a, stamp(1)).is_some());
        cache.put(&c, stamp(1), &s, &[]);
        assert_eq!(cache.len(), 2);
        assert!(cache.get(&b, stamp(1)).is_none());
        assert!(cache.get(&a, stamp(1)).is_some());
        assert!(cache.get(&c, stamp(1)).is_some());
        // Larger than the whole capacity: not kept, the others stay.
        cache.put(&b, stamp(2), &session_with(13), &[]);
        assert_eq!(cache.len(), 2);
        assert!(cache.get(&b, stamp(2)).is_none());
    }
}
