//! Session persistence behind one small, object-safe trait.
//!
//! A [`SessionRecord`] is everything a replica needs to serve a session: its
//! metadata (id, UAV, times, `version`), the core [`Session`] (config, RNG
//! state, every leg and outcome) and one [`LegRecord`] per leg holding the
//! fingerprint of the leg's request body for idempotent retries. A SQL
//! engine stores the session as its head ([`SessionHead`]: config, RNG and
//! fusion state, status, leg count; small, rewritten by each leg) in the
//! session's row and each leg ([`rssi_core::session::SessionLeg`]: samples
//! and answer) in that leg's row, written once: a leg costs the same bytes
//! whatever its number. A listing reads heads only ([`SessionListing`]).
//!
//! Writes are compare-and-swap on `version`: [`SessionStore::append_leg`]
//! succeeds only when the stored version is still the one the caller read,
//! so two replicas racing on one session never lose or duplicate a leg (the
//! loser re-reads and finds the leg already there, or a conflict to report).
//! The in-memory engine lives in [`memory`]; the SQLite and PostgreSQL
//! engines in [`sql`] implement the same trait: `create` is an INSERT guarded
//! by a partial unique index on `(tenant, uav_id) WHERE status = 'active'` (with the
//! leg rows, in the same transaction, of an imported session), `append_leg`
//! an `UPDATE … WHERE id = $ AND version = $` of the head plus an INSERT of
//! the leg row in one transaction (SQLite: in one savepoint of a transaction
//! that commits the legs posted at the same time together). [`open_with_keys`] picks the engine of a `--database-url`
//! (it also keeps the API keys: [`KeyStore`]).

pub mod body;
pub mod decoded;
pub mod memory;
pub mod recently_used;
pub mod sql;

use std::future::Future;
use std::pin::Pin;

use thiserror::Error;

use rssi_core::session::{Session, SessionHead, SessionStatus};

pub use memory::MemoryStore;
pub use sql::{DatabaseUrl, PostgresStore, SqliteStore};

/// A boxed future, so that `dyn SessionStore` stays object-safe without a
/// macro crate.
pub type StoreFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T, StoreError>> + Send + 'a>>;

/// A session identifier: 32 lowercase hexadecimal digits (128 random bits).
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SessionId(String);

impl SessionId {
    /// A fresh identifier with 128 random bits.
    pub fn generate() -> Self {
        Self(format!("{:016x}{:016x}", random_u64(), random_u64()))
    }

    /// `Some` when `text` has the shape of an identifier.
    pub fn parse(text: &str) -> Option<Self> {
        (text.len() == 32
            && text
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b)))
        .then(|| Self(text.to_owned()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for SessionId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// 64 unpredictable bits without a random-number crate: SipHash, keyed by
/// the OS-seeded per-process keys of `RandomState`, of the time and a counter.
/// Good for identifiers and default seeds; not a cryptographic secret.
pub fn random_u64() -> u64 {
    use std::collections::hash_map::RandomState;
    use std::hash::{BuildHasher, Hasher};
    use std::sync::atomic::{AtomicU64, Ordering};
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let mut hasher = RandomState::new().build_hasher();
    hasher.write_u64(COUNTER.fetch_add(1, Ordering::Relaxed));
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or_default();
    hasher.write_u128(now);
    hasher.finish()
}

/// What is kept of one ingested leg beside the core session's own copy of its
/// samples and outcome.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LegRecord {
    /// 1-based sequence number of the leg.
    pub sequence: u64,
    /// Fingerprint of the leg's samples (see `service::records::fingerprint`): a retry with
    /// the same sequence and fingerprint gets the stored answer.
    pub fingerprint: String,
    /// When the leg was committed, milliseconds since the Unix epoch.
    pub received_at_ms: u64,
}

/// One stored session.
#[derive(Debug, Clone, PartialEq)]
pub struct SessionRecord {
    pub id: SessionId,
    /// The tenant whose key created the session: only it sees the session.
    pub tenant: String,
    pub uav_id: String,
    pub created_at_ms: u64,
    pub updated_at_ms: u64,
    /// Incremented by every committed write; `append_leg` compares and swaps it.
    pub version: u64,
    /// The core state machine: config, RNG state, legs and outcomes.
    pub session: Session,
    /// One entry per leg of `session`, in order (`legs[k].sequence == k + 1`).
    pub legs: Vec<LegRecord>,
    /// The session's declared geodetic frame, JSON written and read by the
    /// service (`geodesy::translate::SessionFrame`), opaque to the store;
    /// set at creation, never changed. `None`: ENU without origin.
    pub frame: Option<String>,
}

impl SessionRecord {
    /// A fresh record of `tenant` at version 1 with no legs.
    pub fn new(
        id: SessionId,
        tenant: String,
        uav_id: String,
        session: Session,
        now_ms: u64,
    ) -> Self {
        Self {
            id,
            tenant,
            uav_id,
            created_at_ms: now_ms,
            updated_at_ms: now_ms,
            version: 1,
            session,
            legs: Vec::new(),
            frame: None,
        }
    }

    /// This record with the declared frame `frame` (JSON, see [`SessionRecord::frame`]).
    pub fn with_frame(mut self, frame: Option<String>) -> Self {
        self.frame = frame;
        self
    }

    pub fn status(&self) -> SessionStatus {
        self.session.status()
    }

    /// Sequence number the next leg must carry.
    pub fn next_sequence(&self) -> u64 {
        self.legs.len() as u64 + 1
    }

    /// `Ok` when `legs` describe exactly the session's legs: as many, numbered 1, 2, ….
    pub fn check_legs(&self) -> Result<(), StoreError> {
        let stored = self.session.legs().len() as u64;
        if self.legs.len() as u64 != stored {
            return Err(StoreError::LegOutOfOrder {
                got: self.legs.len() as u64,
                legs: stored,
            });
        }
        match self
            .legs
            .iter()
            .zip(1u64..)
            .find(|(leg, k)| leg.sequence != *k)
        {
            Some((leg, k)) => Err(StoreError::LegOutOfOrder {
                got: leg.sequence,
                legs: k - 1,
            }),
            None => Ok(()),
        }
    }
}

/// A leg to commit: the session state after ingesting it, and its record.
#[derive(Debug, Clone)]
pub struct LegAppend {
    /// The version the caller read; the write fails when it has moved on.
    pub expected_version: u64,
    /// The session after `ingest_leg` into the record read at
    /// `expected_version`. A SQL engine writes its head and its last leg
    /// only: the earlier legs are the stored ones, which the version check
    /// guarantees.
    pub session: Session,
    pub leg: LegRecord,
}

/// Filter and page of a session listing, oldest first (creation time, then
/// insertion order): always one tenant's sessions.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ListQuery {
    pub tenant: String,
    pub uav_id: Option<String>,
    pub status: Option<SessionStatus>,
    pub limit: usize,
    pub offset: usize,
}

/// A session as a listing shows it: its metadata and head, none of its legs
/// (a SQL engine reads and decodes the session row only).
#[derive(Debug, Clone, PartialEq)]
pub struct SessionListing {
    pub id: SessionId,
    pub tenant: String,
    pub uav_id: String,
    pub created_at_ms: u64,
    pub updated_at_ms: u64,
    pub version: u64,
    /// Config, status, leg count, last estimate (see [`SessionHead`]).
    pub head: SessionHead,
    /// The declared frame, as in [`SessionRecord::frame`].
    pub frame: Option<String>,
}

impl SessionListing {
    /// The listing of `record` (what `list` answers for it).
    pub fn of(record: &SessionRecord) -> Self {
        Self {
            id: record.id.clone(),
            tenant: record.tenant.clone(),
            uav_id: record.uav_id.clone(),
            created_at_ms: record.created_at_ms,
            updated_at_ms: record.updated_at_ms,
            version: record.version,
            head: record.session.head(),
            frame: record.frame.clone(),
        }
    }
}

/// One page of a listing and the number of sessions matching the filter.
#[derive(Debug, Clone)]
pub struct Page {
    pub items: Vec<SessionListing>,
    pub total: usize,
}

/// Sessions per status (the `sessions_active` gauge and friends).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StatusCounts {
    pub active: u64,
    pub converged: u64,
    pub terminated: u64,
}

#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum StoreError {
    #[error("UAV {uav_id} already has the active session {existing}")]
    ActiveSessionExists { uav_id: String, existing: SessionId },
    #[error("a session with id {0} already exists")]
    DuplicateId(SessionId),
    #[error("session {0} not found")]
    NotFound(SessionId),
    #[error("session {id} is at version {current}, not the expected {expected}")]
    VersionConflict {
        id: SessionId,
        expected: u64,
        current: u64,
    },
    #[error("leg {got} cannot follow {legs} stored legs")]
    LegOutOfOrder { got: u64, legs: u64 },
    /// The engine failed (disk full, I/O error, database locked or
    /// unreachable, pool exhausted): nothing of the operation was committed,
    /// and the same request may succeed later. Answered as `503
    /// storage_unavailable` with `Retry-After`.
    #[error("storage unavailable: {0}")]
    Unavailable(String),
    /// The engine answered something this code cannot read or write (a
    /// bug or a corrupt row): answered as a logged 500.
    #[error("storage backend: {0}")]
    Backend(String),
}

/// Where sessions live. Every method is one atomic operation of the engine.
pub trait SessionStore: Send + Sync + 'static {
    /// Short engine name for logs and `/readyz` (`memory`, `sqlite`, …).
    fn engine(&self) -> &'static str;

    /// Insert a new record, with the legs it already holds (an imported
    /// session; [`SessionRecord::check_legs`] must pass), all or nothing.
    /// Fails with `ActiveSessionExists` when its UAV already has an active
    /// session (checked atomically with the insert).
    fn create(&self, record: SessionRecord) -> StoreFuture<'_, SessionRecord>;

    fn get<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, Option<SessionRecord>>;

    fn list(&self, query: ListQuery) -> StoreFuture<'_, Page>;

    /// Commit one leg if the stored version is still `append.expected_version`;
    /// returns the record at its new version.
    fn append_leg<'a>(
        &'a self,
        id: &'a SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> StoreFuture<'a, SessionRecord>;

    /// `true` when a session was deleted.
    fn delete<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, bool>;

    fn count_by_status(&self) -> StoreFuture<'_, StatusCounts>;

    /// Delete every session, whatever its status, last written before
    /// `updated_before_ms` (ms since the Unix epoch), with its legs; returns
    /// how many. A session written concurrently is kept (it is no longer stale).
    fn delete_stale(&self, updated_before_ms: u64) -> StoreFuture<'_, u64>;

    /// Whether the engine can serve requests: a cheap query for SQL engines,
    /// and, after a write failed, a small write (so that a full disk keeps
    /// `/readyz` false until a write succeeds again).
    fn ping(&self) -> StoreFuture<'_, ()>;

    /// Make everything committed live in the database itself and release it,
    /// before the process exits: SQLite checkpoints its write-ahead log into
    /// the `.db` file (`wal_checkpoint(TRUNCATE)`) and closes its
    /// connections, so that a copy of the `.db` file alone holds every
    /// session. The store must not be used afterwards.
    fn close(&self) -> StoreFuture<'_, ()> {
        Box::pin(async { Ok(()) })
    }
}

/// One API key as stored: never the key itself, only its SHA-256.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiKeyRecord {
    /// Public identifier (`key_<16 hex>`), named by `keys list` and `keys revoke`.
    pub id: String,
    pub tenant: String,
    pub role: crate::auth::Role,
    /// SHA-256 of the key, hexadecimal (see [`crate::auth::hash_key`]).
    pub key_hash: String,
    pub created_at_ms: u64,
    /// When the key was revoked; a revoked key authenticates nothing.
    pub revoked_at_ms: Option<u64>,
}

/// Where API keys live: the same database as the sessions.
pub trait KeyStore: Send + Sync + 'static {
    /// Store a new key (its id and hash are unique).
    fn create_key(&self, key: ApiKeyRecord) -> StoreFuture<'_, ()>;

    /// The key whose SHA-256 is `key_hash`, revoked or not.
    fn find_key<'a>(&'a self, key_hash: &'a str) -> StoreFuture<'a, Option<ApiKeyRecord>>;

    /// Every key, oldest first.
    fn list_keys(&self) -> StoreFuture<'_, Vec<ApiKeyRecord>>;

    /// Revoke key `id` at `now_ms`; `false` when there is no such key or it
    /// was revoked already.
    fn revoke_key<'a>(&'a self, id: &'a str, now_ms: u64) -> StoreFuture<'a, bool>;
}

/// The session and key stores of one engine.
pub type Stores = (
    std::sync::Arc<dyn SessionStore>,
    std::sync::Arc<dyn KeyStore>,
);

fn both<S: SessionStore + KeyStore>(store: S) -> Stores {
    let store = std::sync::Arc::new(store);
    (store.clone(), store)
}

/// The engine a database URL names, connected and migrated (`memory:`,
/// `sqlite://<file>` whose directory must exist, or `postgres://…`), as both
/// the session and the key store.
pub async fn open_with_keys(url: &DatabaseUrl) -> Result<Stores, StoreError> {
    Ok(match url {
        DatabaseUrl::Memory => both(MemoryStore::new()),
        DatabaseUrl::Sqlite(u) => both(SqliteStore::connect(u).await?),
        DatabaseUrl::Postgres(u) => both(PostgresStore::connect(u).await?),
    })
}

/// The key store of a database URL, opened beside a running server (no
/// server lock): what `rssi-locator keys` works on. The in-memory engine
/// keeps nothing between processes, so it has no key store to manage.
pub async fn open_keys(url: &DatabaseUrl) -> Result<std::sync::Arc<dyn KeyStore>, StoreError> {
    Ok(match url {
        DatabaseUrl::Memory => {
            return Err(StoreError::Unavailable(
                "the in-memory store (memory:) keeps no keys between processes; \
                 use a sqlite:// or postgres:// database to manage keys"
                    .to_owned(),
            ));
        }
        DatabaseUrl::Sqlite(u) => std::sync::Arc::new(SqliteStore::connect_beside_server(u).await?),
        DatabaseUrl::Postgres(u) => std::sync::Arc::new(PostgresStore::connect(u).await?),
    })
}

/// Every `interval`, delete the sessions not written for `ttl` (finished ones
/// and idle active ones alike: the UAV may then start a new session). Runs
/// until the process ends.
pub async fn sweep_stale_sessions(
    store: std::sync::Arc<dyn SessionStore>,
    ttl: std::time::Duration,
    interval: std::time::Duration,
) {
    let mut ticks = tokio::time::interval(interval);
    ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        ticks.tick().await;
        let now_ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_millis() as u64);
        let cutoff = now_ms.saturating_sub(ttl.as_millis() as u64);
        match store.delete_stale(cutoff).await {
            Ok(0) => {}
            Ok(n) => tracing::info!(
                sessions.expired = n,
                session.ttl_s = ttl.as_secs(),
                "expired stale sessions"
            ),
            Err(e) => tracing::warn!(error = %e, "session expiry failed; retrying later"),
        }
    }
}

/// Helpers of the engines' unit tests.
#[cfg(test)]
pub(crate) mod test_support {
    use super::{LegAppend, LegRecord, SessionId, SessionRecord};
    use rssi_core::config::SessionConfig;
    use rssi_core::geometry::{Point3, Sample};
    use rssi_core::session::Session;

    /// A new session of tenant `t` for `uav`, the defaults started at the
    /// origin with `seed`, created at 1 000 ms.
    pub fn record(uav: &str, seed: u64) -> SessionRecord {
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

    /// The next leg of `record` as the service would append it: eleven
    /// samples ([`leg`]) from where its last leg ended (its start before
    /// the first) to its next waypoint.
    pub fn next_leg(record: &SessionRecord, fingerprint: &str, received_at_ms: u64) -> LegAppend {
        let mut session = record.session.clone();
        let from = session
            .legs()
            .last()
            .and_then(|l| l.last())
            .map_or(session.start(), |x| x.position);
        let to = session.next_waypoint().expect("an active session");
        session.ingest_leg(&leg(from, to)).expect("the leg ingests");
        LegAppend {
            expected_version: record.version,
            session,
            leg: LegRecord {
                sequence: record.legs.len() as u64 + 1,
                fingerprint: fingerprint.to_owned(),
                received_at_ms,
            },
        }
    }

    /// Eleven noise-free samples from `from` to `to` at 100 m, a source at (0, 300).
    pub fn leg(from: Point3, to: Point3) -> Vec<Sample> {
        (0..=10)
            .map(|k| {
                let t = f64::from(k) / 10.0;
                let p = Point3::new(
                    from.x_m + t * (to.x_m - from.x_m),
                    from.y_m + t * (to.y_m - from.y_m),
                    100.0,
                );
                Sample::new(
                    p,
                    -60.0 - 20.0 * (p.x_m.hypot(p.y_m - 300.0) / 100.0).log10(),
                )
            })
            .collect()
    }
}
