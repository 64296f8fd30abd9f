//! The in-memory engine: one mutex over a map. Every operation holds the lock
//! for its whole (short, non-async) body, which makes each one atomic.
//!
//! The sessions read or written last are kept decoded, up to
//! [`DECODED_SESSION_SAMPLES`] samples of them all; beyond that the least
//! recently used are encoded (never the one used last, however large) as
//! stored bodies ([`super::body`]: CBOR, deflated): its head, and all its
//! legs in one deflate stream (about a third smaller than a body per
//! leg, which the SQL stores write because an append needs it; a session
//! whose legs exceed 16 MiB of CBOR, far beyond the default limits, takes
//! more legs bodies, so that every one reads back), so an idle
//! session costs its bytes, not its decoded form, and a flight's next leg
//! finds its session decoded. A decoded session is shared (an `Arc`)
//! between the store and the operations that read it: a read or a write
//! copies it for its caller after the lock is released, and an idle session
//! is encoded outside the lock from the shared one and kept encoded only if
//! nothing used it meanwhile; reading an encoded session decodes it.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};

use super::body::{decode_body, decode_legs, encode_head, encode_legs};
use super::decoded::DECODED_SESSION_SAMPLES;
use super::recently_used::RecentlyUsed;
use super::{
    ApiKeyRecord, KeyStore, LegAppend, LegRecord, ListQuery, Page, SessionId, SessionListing,
    SessionRecord, SessionStore, StatusCounts, StoreError, StoreFuture,
};
use rssi_core::session::{Session, SessionHead, SessionStatus};

/// A stored session's state: decoded while in use, encoded once idle.
#[derive(Debug)]
enum Body {
    /// On the heap (a decoded session is 1.3 KB before its heap parts, an
    /// encoded one 48 bytes), shared with the reads and writes that copy it
    /// after the lock is released.
    Decoded(Arc<Session>),
    /// The head, and every leg's samples and answer in one body (in more
    /// only for a session too long for one, [`super::body::encode_legs`]).
    Encoded { head: Vec<u8>, legs: Vec<Vec<u8>> },
}

/// One stored session: its metadata, its state, its leg records.
#[derive(Debug)]
struct Stored {
    tenant: String,
    uav_id: String,
    created_at_ms: u64,
    updated_at_ms: u64,
    version: u64,
    frame: Option<String>,
    status: SessionStatus,
    legs: Vec<LegRecord>,
    body: Body,
}

impl Stored {
    fn of(record: &SessionRecord) -> Self {
        Self {
            tenant: record.tenant.clone(),
            uav_id: record.uav_id.clone(),
            created_at_ms: record.created_at_ms,
            updated_at_ms: record.updated_at_ms,
            version: record.version,
            frame: record.frame.clone(),
            status: record.status(),
            legs: record.legs.clone(),
            body: Body::Decoded(Arc::new(record.session.clone())),
        }
    }

    /// The session, decoding its bodies (and keeping it decoded) when it is encoded.
    fn session(&mut self, id: &SessionId) -> Result<&Arc<Session>, StoreError> {
        if let Body::Encoded { head, legs } = &self.body {
            let session =
                Session::from_parts(decode_body(head, "session head")?, decode_legs(legs)?)
                    .map_err(|e| {
                        StoreError::Backend(format!("stored session {id} does not rebuild: {e}"))
                    })?;
            self.body = Body::Decoded(Arc::new(session));
        }
        match &self.body {
            Body::Decoded(session) => Ok(session),
            Body::Encoded { .. } => Err(StoreError::Backend(format!(
                "stored session {id} stayed encoded"
            ))),
        }
    }

    fn head(&self) -> Result<SessionHead, StoreError> {
        match &self.body {
            Body::Decoded(session) => Ok(session.head()),
            Body::Encoded { head, .. } => decode_body(head, "session head"),
        }
    }

    fn shared(&self, id: &SessionId, session: Arc<Session>) -> SharedRecord {
        SharedRecord {
            id: id.clone(),
            tenant: self.tenant.clone(),
            uav_id: self.uav_id.clone(),
            created_at_ms: self.created_at_ms,
            updated_at_ms: self.updated_at_ms,
            version: self.version,
            session,
            legs: self.legs.clone(),
            frame: self.frame.clone(),
        }
    }
}

/// A stored session's record whose session is still the store's own:
/// [`SharedRecord::into_record`] copies it, once the lock is released, so
/// that no other request waits for the copy.
struct SharedRecord {
    id: SessionId,
    tenant: String,
    uav_id: String,
    created_at_ms: u64,
    updated_at_ms: u64,
    version: u64,
    session: Arc<Session>,
    legs: Vec<LegRecord>,
    frame: Option<String>,
}

impl SharedRecord {
    fn into_record(self) -> SessionRecord {
        SessionRecord {
            id: self.id,
            tenant: self.tenant,
            uav_id: self.uav_id,
            created_at_ms: self.created_at_ms,
            updated_at_ms: self.updated_at_ms,
            version: self.version,
            session: Arc::unwrap_or_clone(self.session),
            legs: self.legs,
            frame: self.frame,
        }
    }
}

fn samples_of(session: &Session) -> usize {
    session.legs().iter().map(Vec::len).sum()
}

/// `session` as stored bodies: its head and its legs.
fn encode(session: &Session) -> Result<Body, StoreError> {
    Ok(Body::Encoded {
        head: encode_head(&session.head())?,
        legs: encode_legs(session)?,
    })
}

#[derive(Debug, Default)]
struct Inner {
    sessions: BTreeMap<SessionId, Stored>,
    /// (tenant, UAV id) → its active session (at most one).
    active_by_uav: HashMap<(String, String), SessionId>,
    /// Insertion order, so that sessions created in the same millisecond list
    /// in the order they were created (a SQL engine uses its row id).
    insertion: HashMap<SessionId, u64>,
    next_insertion: u64,
    /// API keys in creation order.
    keys: Vec<ApiKeyRecord>,
    /// The decoded sessions by last use, each with its samples.
    decoded: RecentlyUsed<usize>,
    /// Samples of the sessions in `decoded`.
    decoded_samples: usize,
}

/// Sessions kept in process memory; lost on restart.
#[derive(Debug)]
pub struct MemoryStore {
    inner: Mutex<Inner>,
    /// Samples of all decoded sessions beyond which the least recently used
    /// are encoded (all but the one used last, if it alone holds more).
    decoded_capacity_samples: usize,
}

impl Default for MemoryStore {
    fn default() -> Self {
        Self::with_decoded_samples(DECODED_SESSION_SAMPLES)
    }
}

impl MemoryStore {
    pub fn new() -> Self {
        Self::default()
    }

    /// A store that keeps at most `samples` samples' worth of sessions
    /// decoded (0: a session is encoded as soon as the write or read that
    /// used it is done).
    pub fn with_decoded_samples(samples: usize) -> Self {
        Self {
            inner: Mutex::default(),
            decoded_capacity_samples: samples,
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // Every critical section leaves the maps consistent before it can
        // panic, so a poisoned lock still guards valid data.
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Encode the least recently used decoded sessions until the decoded
    /// ones hold at most the capacity's samples, or only the session used
    /// last is left (with a capacity above 0). Each is encoded outside the
    /// lock, and kept encoded only if it was not used meanwhile.
    fn encode_idle(&self) {
        loop {
            let (id, version, session) = {
                let mut inner = self.lock();
                // The session used last stays decoded however large (unless
                // nothing is kept decoded): encoding a session larger than
                // the capacity after every use would cost its whole size per leg.
                let only_the_last_used =
                    inner.decoded.len() <= 1 && self.decoded_capacity_samples > 0;
                if inner.decoded_samples <= self.decoded_capacity_samples || only_the_last_used {
                    return;
                }
                let Some((id, samples)) = inner.decoded.pop_oldest_entry() else {
                    return;
                };
                inner.decoded_samples -= samples;
                match inner.sessions.get(&id) {
                    Some(Stored {
                        version,
                        body: Body::Decoded(session),
                        ..
                    }) => (id, *version, Arc::clone(session)),
                    _ => continue,
                }
            };
            let body = match encode(&session) {
                Ok(body) => body,
                Err(e) => {
                    // Kept decoded (it no longer counts against the capacity).
                    tracing::error!(session.id = %id, error = %e, "could not encode an idle session");
                    continue;
                }
            };
            let mut inner = self.lock();
            let used_meanwhile = inner.decoded.contains(&id);
            if let Some(stored) = inner.sessions.get_mut(&id)
                && stored.version == version
                && !used_meanwhile
            {
                stored.body = body;
            }
        }
    }
}

impl Inner {
    /// `id` (holding `samples` samples, decoded) is now the most recently used.
    fn used(&mut self, id: &SessionId, samples: usize) {
        let before = self.decoded.insert(id.clone(), samples).unwrap_or(0);
        self.decoded_samples = self.decoded_samples - before + samples;
    }

    fn forget(&mut self, id: &SessionId) {
        if let Some(samples) = self.decoded.remove(id) {
            self.decoded_samples -= samples;
        }
    }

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
        self.used(&record.id, samples_of(&record.session));
        self.sessions.insert(record.id.clone(), Stored::of(&record));
        Ok(record)
    }

    fn get(&mut self, id: &SessionId) -> Result<Option<SharedRecord>, StoreError> {
        let Some(stored) = self.sessions.get_mut(id) else {
            return Ok(None);
        };
        let session = Arc::clone(stored.session(id)?);
        let record = stored.shared(id, session);
        self.used(id, samples_of(&record.session));
        Ok(Some(record))
    }

    fn append_leg(
        &mut self,
        id: &SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> Result<SharedRecord, StoreError> {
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
        let session = Arc::new(append.session);
        record.body = Body::Decoded(Arc::clone(&session));
        record.status = session.status();
        record.legs.push(append.leg);
        record.version += 1;
        record.updated_at_ms = now_ms;
        let updated = record.shared(id, session);
        self.used(id, samples_of(&updated.session));
        let key = (updated.tenant.clone(), updated.uav_id.clone());
        if updated.session.status() != SessionStatus::Active
            && self.active_by_uav.get(&key) == Some(id)
        {
            self.active_by_uav.remove(&key);
        }
        Ok(updated)
    }

    fn list(&self, query: &ListQuery) -> Result<Page, StoreError> {
        let mut matching: Vec<(&SessionId, &Stored)> = self
            .sessions
            .iter()
            .filter(|(_, r)| r.tenant == query.tenant)
            .filter(|(_, r)| query.uav_id.as_ref().is_none_or(|u| &r.uav_id == u))
            .filter(|(_, r)| query.status.is_none_or(|s| r.status == s))
            .collect();
        let total = matching.len();
        if query.limit == 0 {
            // A count (the tenant quota asks for one per create): no order needed.
            return Ok(Page {
                items: Vec::new(),
                total,
            });
        }
        let order = |id: &SessionId, r: &Stored| (r.created_at_ms, self.insertion.get(id).copied());
        matching.sort_by_key(|(id, r)| order(id, r));
        let items = matching
            .into_iter()
            .skip(query.offset)
            .take(query.limit)
            .map(|(id, r)| {
                Ok(SessionListing {
                    id: id.clone(),
                    tenant: r.tenant.clone(),
                    uav_id: r.uav_id.clone(),
                    created_at_ms: r.created_at_ms,
                    updated_at_ms: r.updated_at_ms,
                    version: r.version,
                    head: r.head()?,
                    frame: r.frame.clone(),
                })
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        Ok(Page { items, total })
    }

    fn delete(&mut self, id: &SessionId) -> bool {
        match self.sessions.remove(id) {
            Some(record) => {
                self.insertion.remove(id);
                self.forget(id);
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
            .iter()
            .filter(|(_, r)| r.updated_at_ms < updated_before_ms)
            .map(|(id, _)| id.clone())
            .collect();
        for id in &stale {
            self.delete(id);
        }
        stale.len() as u64
    }

    fn counts(&self) -> StatusCounts {
        let mut counts = StatusCounts::default();
        for r in self.sessions.values() {
            match r.status {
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
        self.encode_idle();
        Box::pin(async move { result })
    }

    fn get<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, Option<SessionRecord>> {
        let shared = self.lock().get(id);
        let result = shared.map(|r| r.map(SharedRecord::into_record));
        self.encode_idle();
        Box::pin(async move { result })
    }

    fn list(&self, query: ListQuery) -> StoreFuture<'_, Page> {
        let page = self.lock().list(&query);
        Box::pin(async move { page })
    }

    fn append_leg<'a>(
        &'a self,
        id: &'a SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> StoreFuture<'a, SessionRecord> {
        let shared = self.lock().append_leg(id, append, now_ms);
        let result = shared.map(SharedRecord::into_record);
        self.encode_idle();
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
    use crate::storage::test_support::{leg, next_leg, record};
    use rssi_core::session::Session;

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

        let append = next_leg(&a, "f", 2_000);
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

    /// With nothing kept decoded, every read decodes the stored bodies and
    /// answers what the writes answered, bit for bit, and the flight goes
    /// on from it identically.
    #[test]
    fn a_session_read_back_from_its_bodies_is_the_one_written() {
        let cached = MemoryStore::new();
        let bodies_only = MemoryStore::with_decoded_samples(0);
        let rec = record("uav-3", 11);
        for store in [&cached, &bodies_only] {
            block_on(store.create(rec.clone())).expect("create");
        }
        // Each leg is flown from the session read back from the bodies.
        let mut read = rec.clone();
        for sequence in 1..=4 {
            let append = next_leg(&read, &format!("f{sequence}"), 1_000 + sequence);
            let answers: Vec<SessionRecord> = [&cached, &bodies_only]
                .iter()
                .map(|s| block_on(s.append_leg(&rec.id, append.clone(), 2_000 + sequence)).unwrap())
                .collect();
            assert_eq!(answers[0], answers[1]);
            let encoded = |store: &MemoryStore| {
                matches!(store.lock().sessions[&rec.id].body, Body::Encoded { .. })
            };
            assert!(encoded(&bodies_only), "idle at once beyond a capacity of 0");
            assert!(!encoded(&cached), "kept decoded within the capacity");
            read = block_on(bodies_only.get(&rec.id)).unwrap().unwrap();
            assert_eq!(read, answers[0], "leg {sequence}: decoded from the bodies");
        }
        let page = block_on(bodies_only.list(ListQuery {
            tenant: "t".into(),
            limit: 10,
            ..ListQuery::default()
        }))
        .unwrap();
        assert_eq!(
            page.items,
            vec![SessionListing::of(
                &block_on(cached.get(&rec.id)).unwrap().unwrap()
            )]
        );
    }

    /// A session of `uav` created in `store` and flown `legs` legs there.
    fn flown(store: &MemoryStore, uav: &str, seed: u64, legs: u64) -> SessionRecord {
        let mut rec = block_on(store.create(record(uav, seed))).expect("create");
        for sequence in 1..=legs {
            let append = next_leg(&rec, &format!("f{sequence}"), 1_000 + sequence);
            rec = block_on(store.append_leg(&rec.id, append, 2_000 + sequence)).expect("append");
        }
        rec
    }

    /// An idle session's legs are kept in one body, smaller than the legs'
    /// bodies apiece (as a SQL store writes them), and read back the same.
    #[test]
    fn an_idle_session_keeps_its_legs_in_one_smaller_body() {
        let store = MemoryStore::with_decoded_samples(0);
        let rec = flown(&store, "uav-7", 7, 6);
        let legs_apiece: usize = (0..rec.session.legs().len())
            .map(|k| {
                crate::storage::body::encoded_leg(&rec.session, k)
                    .unwrap()
                    .len()
            })
            .sum();
        let kept = match &store.lock().sessions[&rec.id].body {
            Body::Encoded { legs, .. } => {
                assert_eq!(legs.len(), 1, "one legs body");
                legs[0].len()
            }
            Body::Decoded(_) => panic!("idle at once beyond a capacity of 0"),
        };
        assert!(
            kept < legs_apiece,
            "one body of {kept} bytes against {legs_apiece} apiece"
        );
        assert_eq!(block_on(store.get(&rec.id)).unwrap(), Some(rec));
    }

    /// Legs too many for one body's bound are cut into bodies in order, each
    /// within the bound unless it holds a single leg, and read back the same;
    /// within the bound they stay one body.
    #[test]
    fn legs_beyond_one_bodys_bound_take_more_bodies_in_order() {
        use crate::storage::body::{decode_legs, encode_legs_within};
        let rec = flown(&MemoryStore::new(), "uav-8", 8, 7);
        let legs: Vec<_> = (0..7).map(|k| rec.session.leg_part(k).unwrap()).collect();
        let inflated = |body: &[u8]| {
            miniz_oxide::inflate::decompress_to_vec(body)
                .expect("inflates")
                .len()
        };
        let mut whole = Vec::new();
        encode_legs_within(&legs, usize::MAX, &mut whole).unwrap();
        assert_eq!(whole.len(), 1);
        let largest_leg = legs
            .iter()
            .map(|leg| {
                let mut one = Vec::new();
                encode_legs_within(std::slice::from_ref(leg), usize::MAX, &mut one).unwrap();
                inflated(&one[0])
            })
            .max()
            .unwrap();
        // Room for about two legs a body: several bodies, each within it.
        let bound = 2 * largest_leg + largest_leg / 2;
        let mut cut = Vec::new();
        encode_legs_within(&legs, bound, &mut cut).unwrap();
        assert!(
            cut.len() > 2 && cut.len() < legs.len(),
            "{} bodies",
            cut.len()
        );
        assert!(cut.iter().all(|b| inflated(b) <= bound));
        assert_eq!(decode_legs(&cut).unwrap(), legs);
        // A bound below one leg: a body per leg.
        let mut apiece = Vec::new();
        encode_legs_within(&legs, 1, &mut apiece).unwrap();
        assert_eq!(apiece.len(), legs.len());
        assert_eq!(decode_legs(&apiece).unwrap(), legs);
    }

    /// A session holding more samples than the whole capacity stays decoded
    /// while it is the one used last (it is not encoded after every leg);
    /// the others are encoded, and it is once another is used after it.
    #[test]
    fn the_session_used_last_stays_decoded_beyond_the_capacity() {
        // One 11-sample leg is more than the capacity.
        let store = MemoryStore::with_decoded_samples(5);
        let (big, other) = (record("uav-big", 3), record("uav-other", 4));
        let encoded =
            |id: &SessionId| matches!(store.lock().sessions[id].body, Body::Encoded { .. });
        block_on(store.create(other.clone())).expect("create");
        block_on(store.create(big.clone())).expect("create");
        let mut read = big.clone();
        for sequence in 1..=3 {
            let append = next_leg(&read, &format!("b{sequence}"), 1_000 + sequence);
            read = block_on(store.append_leg(&big.id, append, 2_000 + sequence)).expect("leg");
            assert!(
                !encoded(&big.id),
                "leg {sequence}: the session used last is decoded"
            );
            assert!(encoded(&other.id), "leg {sequence}: the other is encoded");
        }
        let before = read;
        block_on(store.get(&other.id)).expect("get").expect("found");
        assert!(encoded(&big.id), "encoded once another was used after it");
        assert!(!encoded(&other.id));
        let after = block_on(store.get(&big.id)).expect("get").expect("found");
        assert_eq!(after, before, "decoded from its bodies, unchanged");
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
