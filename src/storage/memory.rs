//! The in-memory engine: one mutex over a map. Every operation holds the lock
//! for its whole (short, non-async) body, which makes each one atomic.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Mutex, MutexGuard, PoisonError};

use super::{
    ApiKeyRecord, KeyStore, LegAppend, ListQuery, Page, SessionId, SessionListing, SessionRecord,
    SessionStore, StatusCounts, StoreError, StoreFuture,
};
use rssi_core::session::SessionStatus;

#[derive(Debug, Default)]
struct Inner {
    sessions: BTreeMap<SessionId, SessionRecord>,
    /// (tenant, UAV id) → its active session (at most one).
    active_by_uav: HashMap<(String, String), SessionId>,
    /// Insertion order, so that sessions created in the same millisecond list
    /// in the order they were created (a SQL engine uses its row id).
    insertion: HashMap<SessionId, u64>,
    next_insertion: u64,
    /// API keys in creation order.
    keys: Vec<ApiKeyRecord>,
}

/// Sessions kept in process memory; lost on restart.
#[derive(Debug, Default)]
pub struct MemoryStore {
    inner: Mutex<Inner>,
}

impl MemoryStore {
    pub fn new() -> Self {
        Self::default()
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // Every critical section leaves the maps consistent before it can
        // panic, so a poisoned lock still guards valid data.
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }
}

impl Inner {
    fn create(&mut self, record: SessionRecord) -> Result<SessionRecord, StoreError> {
        record.check_legs()?;
        if self.sessions.contains_key(&record.id) {
            return Err(StoreError::DuplicateId(record.id));
        }
        if record.status() == SessionStatus::Active {
            let key = (record.tenant.clone(), record.uav_id.clone());
            if let Some(existing) = self.active_by_uav.get(&key) {
                return Err(StoreError::ActiveSessionExists {
                    uav_id: record.uav_id,
                    existing: existing.clone(),
                });
            }
            self.active_by_uav.insert(key, record.id.clone());
        }
        self.insertion
            .insert(record.id.clone(), self.next_insertion);
        self.next_insertion += 1;
        self.sessions.insert(record.id.clone(), record.clone());
        Ok(record)
    }

    fn append_leg(
        &mut self,
        id: &SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> Result<SessionRecord, StoreError> {
        let record = self
            .sessions
            .get_mut(id)
            .ok_or_else(|| StoreError::NotFound(id.clone()))?;
        if record.version != append.expected_version {
            return Err(StoreError::VersionConflict {
                id: id.clone(),
                expected: append.expected_version,
                current: record.version,
            });
        }
        let legs = record.legs.len() as u64;
        if append.leg.sequence != legs + 1 || append.session.legs().len() as u64 != legs + 1 {
            return Err(StoreError::LegOutOfOrder {
                got: append.leg.sequence,
                legs,
            });
        }
        record.session = append.session;
        record.legs.push(append.leg);
        record.version += 1;
        record.updated_at_ms = now_ms;
        let updated = record.clone();
        let key = (updated.tenant.clone(), updated.uav_id.clone());
        if updated.status() != SessionStatus::Active && self.active_by_uav.get(&key) == Some(id) {
            self.active_by_uav.remove(&key);
        }
        Ok(updated)
    }

    fn list(&self, query: &ListQuery) -> Page {
        let mut matching: Vec<&SessionRecord> = self
            .sessions
            .values()
            .filter(|r| r.tenant == query.tenant)
            .filter(|r| query.uav_id.as_ref().is_none_or(|u| &r.uav_id == u))
            .filter(|r| query.status.is_none_or(|s| r.status() == s))
            .collect();
        let total = matching.len();
        if query.limit == 0 {
            // A count (the tenant quota asks for one per create): no order needed.
            return Page {
                items: Vec::new(),
                total,
            };
        }
        let order = |r: &SessionRecord| (r.created_at_ms, self.insertion.get(&r.id).copied());
        matching.sort_by_key(|r| order(r));
        let items = matching
            .into_iter()
            .skip(query.offset)
            .take(query.limit)
            .map(SessionListing::of)
            .collect();
        Page { items, total }
    }

    fn delete(&mut self, id: &SessionId) -> bool {
        match self.sessions.remove(id) {
            Some(record) => {
                self.insertion.remove(id);
                let key = (record.tenant, record.uav_id);
                if self.active_by_uav.get(&key) == Some(id) {
                    self.active_by_uav.remove(&key);
                }
                true
            }
            None => false,
        }
    }

    fn delete_stale(&mut self, updated_before_ms: u64) -> u64 {
        let stale: Vec<SessionId> = self
            .sessions
            .values()
            .filter(|r| r.updated_at_ms < updated_before_ms)
            .map(|r| r.id.clone())
            .collect();
        for id in &stale {
            self.delete(id);
        }
        stale.len() as u64
    }

    fn counts(&self) -> StatusCounts {
        let mut counts = StatusCounts::default();
        for r in self.sessions.values() {
            match r.status() {
                SessionStatus::Active => counts.active += 1,
                SessionStatus::Converged => counts.converged += 1,
                SessionStatus::Terminated => counts.terminated += 1,
            }
        }
        counts
    }
}

impl SessionStore for MemoryStore {
    fn engine(&self) -> &'static str {
        "memory"
    }

    fn create(&self, record: SessionRecord) -> StoreFuture<'_, SessionRecord> {
        let result = self.lock().create(record);
        Box::pin(async move { result })
    }

    fn get<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, Option<SessionRecord>> {
        let result = self.lock().sessions.get(id).cloned();
        Box::pin(async move { Ok(result) })
    }

    fn list(&self, query: ListQuery) -> StoreFuture<'_, Page> {
        let page = self.lock().list(&query);
        Box::pin(async move { Ok(page) })
    }

    fn append_leg<'a>(
        &'a self,
        id: &'a SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> StoreFuture<'a, SessionRecord> {
        let result = self.lock().append_leg(id, append, now_ms);
        Box::pin(async move { result })
    }

    fn delete<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, bool> {
        let deleted = self.lock().delete(id);
        Box::pin(async move { Ok(deleted) })
    }

    fn count_by_status(&self) -> StoreFuture<'_, StatusCounts> {
        let counts = self.lock().counts();
        Box::pin(async move { Ok(counts) })
    }

    fn delete_stale(&self, updated_before_ms: u64) -> StoreFuture<'_, u64> {
        let deleted = self.lock().delete_stale(updated_before_ms);
        Box::pin(async move { Ok(deleted) })
    }

    fn ping(&self) -> StoreFuture<'_, ()> {
        Box::pin(async { Ok(()) })
    }
}

impl KeyStore for MemoryStore {
    fn create_key(&self, key: ApiKeyRecord) -> StoreFuture<'_, ()> {
        let mut inner = self.lock();
        let taken = inner
            .keys
            .iter()
            .any(|k| k.id == key.id || k.key_hash == key.key_hash);
        let result = if taken {
            Err(StoreError::Backend(format!(
                "key {} already exists",
                key.id
            )))
        } else {
            inner.keys.push(key);
            Ok(())
        };
        Box::pin(async move { result })
    }

    fn find_key<'a>(&'a self, key_hash: &'a str) -> StoreFuture<'a, Option<ApiKeyRecord>> {
        let found = self
            .lock()
            .keys
            .iter()
            .find(|k| k.key_hash == key_hash)
            .cloned();
        Box::pin(async move { Ok(found) })
    }

    fn list_keys(&self) -> StoreFuture<'_, Vec<ApiKeyRecord>> {
        let keys = self.lock().keys.clone();
        Box::pin(async move { Ok(keys) })
    }

    fn revoke_key<'a>(&'a self, id: &'a str, now_ms: u64) -> StoreFuture<'a, bool> {
        let revoked = match self
            .lock()
            .keys
            .iter_mut()
            .find(|k| k.id == id && k.revoked_at_ms.is_none())
        {
            Some(key) => {
                key.revoked_at_ms = Some(now_ms);
                true
            }
            None => false,
        };
        Box::pin(async move { Ok(revoked) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::LegRecord;
    use crate::storage::test_support::leg;
    use rssi_core::config::SessionConfig;
    use rssi_core::geometry::Point3;
    use rssi_core::session::Session;

    fn record(uav: &str, seed: u64) -> SessionRecord {
        let session = Session::new(SessionConfig::default(), Point3::new(0.0, 0.0, 0.0), seed)
            .expect("default config is valid");
        SessionRecord::new(
            SessionId::generate(),
            "t".into(),
            uav.to_owned(),
            session,
            1_000,
        )
    }

    fn block_on<T>(f: StoreFuture<'_, T>) -> Result<T, StoreError> {
        tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("runtime")
            .block_on(f)
    }

    #[test]
    fn one_active_session_per_uav_and_cas_on_version() {
        let store = MemoryStore::new();
        let a = block_on(store.create(record("uav-1", 1))).expect("first create");
        let err = block_on(store.create(record("uav-1", 2))).expect_err("second active");
        assert_eq!(
            err,
            StoreError::ActiveSessionExists {
                uav_id: "uav-1".into(),
                existing: a.id.clone()
            }
        );
        block_on(store.create(record("uav-2", 3))).expect("other UAV");

        let mut session = a.session.clone();
        let samples = leg(session.start(), session.first_waypoint());
        session.ingest_leg(&samples).expect("leg ingests");
        let append = LegAppend {
            expected_version: 1,
            session: session.clone(),
            leg: LegRecord {
                sequence: 1,
                fingerprint: "f".into(),
                received_at_ms: 2_000,
            },
        };
        let updated = block_on(store.append_leg(&a.id, append.clone(), 2_000)).expect("cas ok");
        assert_eq!(updated.version, 2);
        assert_eq!(updated.legs.len(), 1);
        // The same expected version again: the swap fails, nothing changes.
        let err = block_on(store.append_leg(&a.id, append, 3_000)).expect_err("stale");
        assert!(matches!(
            err,
            StoreError::VersionConflict {
                expected: 1,
                current: 2,
                ..
            }
        ));
        let stored = block_on(store.get(&a.id)).expect("get").expect("present");
        assert_eq!(stored, updated);

        let page = block_on(store.list(ListQuery {
            tenant: "t".into(),
            uav_id: Some("uav-1".into()),
            limit: 10,
            ..ListQuery::default()
        }))
        .expect("list");
        assert_eq!(page.total, 1);
        assert!(block_on(store.delete(&a.id)).expect("delete"));
        assert!(!block_on(store.delete(&a.id)).expect("delete again"));
        block_on(store.create(record("uav-1", 4))).expect("UAV free again after delete");
        // Records were made at t = 1000 ms: a cutoff at 1000 keeps them, 1001 expires both left.
        assert_eq!(block_on(store.delete_stale(1_000)).expect("sweep"), 0);
        assert_eq!(block_on(store.delete_stale(1_001)).expect("sweep"), 2);
        assert_eq!(
            block_on(store.count_by_status()).expect("counts"),
            StatusCounts::default()
        );
    }

    #[test]
    fn stored_session_round_trips_through_json_and_continues_identically() {
        // What a SQL engine will do: serialise the core session, read it back.
        let rec = record("uav-9", 42);
        let mut a = rec.session.clone();
        a.ingest_leg(&leg(a.start(), a.first_waypoint()))
            .expect("leg 1");
        let json = serde_json::to_string(&a).expect("serialise");
        let mut b: Session = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(a, b);
        let w1 = a.start();
        let w2 = a.next_waypoint().expect("active");
        let next = leg(a.first_waypoint(), w2);
        assert_eq!(a.ingest_leg(&next), b.ingest_leg(&next));
        assert_ne!(w1, w2);
    }
}
