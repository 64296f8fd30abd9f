//! The SQL engines: SQLite (embedded, the default of `rssi-locator serve`)
//! and PostgreSQL (several replicas on one database), both with `sqlx`.
//!
//! The SQL text is the same for both (`$n` placeholders, `RETURNING`, a
//! partial unique index); only the DDL differs, so the engines are one
//! macro instantiated twice over the two pool types. Schema: see
//! `migrations/{sqlite,postgres}/`, embedded in the binary by `sqlx::migrate!`
//! and applied at start.
//!
//! - `create` is one transaction: the INSERT of the session row (the partial
//!   unique index on `(tenant, uav_id) WHERE status = 'active'` makes "one active
//!   session per UAV of a tenant" atomic across replicas) and, for an imported session
//!   that arrives with legs, the INSERT of each leg row.
//! - `append_leg` is one transaction: `UPDATE sessions … WHERE id = $ AND
//!   version = $expected` (zero rows: a conflict, nothing written) and an
//!   INSERT of the leg row, whose primary key `(session_id, sequence)` makes
//!   a duplicate leg impossible even past the version check. The leg is
//!   acknowledged only after COMMIT (SQLite: WAL with `synchronous=FULL`).
//!   SQLite commits concurrent legs in groups: one transaction, each leg in
//!   a savepoint of its own, one fsync for all ([`SqliteStore`]).
//! - A session is stored split (layout 3, `sessions.layout`): its head
//!   ([`SessionHead`]: config, RNG and fusion state, status, leg count, last
//!   estimate) in `sessions.head`, rewritten by every leg, and each leg
//!   ([`SessionLeg`](rssi_core::session::SessionLeg): samples and answer)
//!   in `legs.body`, written once by its own append; so a leg writes the
//!   same bytes whatever its number. Both are stored bodies
//!   ([`super::body`]): CBOR (ciborium: binary floats, shortened only where
//!   no bit is lost) with field names numbered, deflated (miniz_oxide):
//!   about 580 bytes for an 11-sample leg, about 710 for a head. CBOR gives back every f64 bit for
//!   bit, the RNG state included; each write checks that what it encoded
//!   reads back equal before committing it. A listing decodes heads only;
//!   `get` decodes every leg and rebuilds the session
//!   ([`Session::from_parts`], which checks that head and legs agree).
//! - Rows of the earlier layouts (1: the whole session as JSON in
//!   `sessions.state`; 2: the head as JSON in `state`, the legs as now) are
//!   converted at connect, one session per transaction, and read as they are
//!   should one remain; the next leg appended to one converts it.

use std::str::FromStr as _;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use sqlx::Row as _;
use sqlx::pool::PoolConnection;
use sqlx::postgres::{PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

use super::body::{EncodedLeg, decode_body, decode_leg, encode_head, encoded_leg};
use super::decoded::{DecodedSessions, RowStamp};
use super::{
    ApiKeyRecord, KeyStore, LegAppend, LegRecord, ListQuery, Page, SessionId, SessionListing,
    SessionRecord, SessionStore, StatusCounts, StoreError, StoreFuture,
};
use rssi_core::session::{Session, SessionHead, SessionStatus};

/// How long a connection waits for SQLite's write lock before a write fails.
const SQLITE_BUSY_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a request waits for a free pooled connection.
const ACQUIRE_TIMEOUT: Duration = Duration::from_secs(10);
/// Pooled connections of a SQLite file (one writer at a time; readers in parallel under WAL).
const SQLITE_MAX_CONNECTIONS: u32 = 4;
/// Pooled connections to PostgreSQL per process.
const POSTGRES_MAX_CONNECTIONS: u32 = 8;
/// Most legs one SQLite commit carries (see [`SqliteStore`]'s writer).
const SQLITE_COMMIT_GROUP_MAX_LEGS: usize = 64;
/// Legs that may wait for the SQLite writer; a post beyond them waits to queue.
const SQLITE_WRITER_QUEUE_LEGS: usize = 1024;

fn backend(e: impl std::fmt::Display) -> StoreError {
    StoreError::Backend(e.to_string())
}

/// A `sqlx` error as a store error: what a working engine could fail with
/// now and not later (I/O, a full disk, a lock, the pool or the connection)
/// is [`StoreError::Unavailable`]; a row this code cannot decode, or a
/// constraint it broke (the unique ones it expects are handled before), is a bug.
fn db(e: sqlx::Error) -> StoreError {
    if let Some(database) = e.as_database_error()
        && !matches!(database.kind(), sqlx::error::ErrorKind::Other)
    {
        return StoreError::Backend(e.to_string());
    }
    match e {
        sqlx::Error::ColumnDecode { .. }
        | sqlx::Error::ColumnNotFound(_)
        | sqlx::Error::ColumnIndexOutOfBounds { .. }
        | sqlx::Error::TypeNotFound { .. }
        | sqlx::Error::Decode(_)
        | sqlx::Error::Encode(_)
        | sqlx::Error::RowNotFound => StoreError::Backend(e.to_string()),
        other => StoreError::Unavailable(other.to_string()),
    }
}

/// A pooled connection for one write, closed instead of returned to the
/// pool unless the write ended cleanly ([`WriteConn::finish`] with anything
/// but [`StoreError::Unavailable`]). After a failed COMMIT (a full disk, an
/// I/O error) SQLite may have rolled the transaction back by itself while
/// `sqlx` still counts it open; the next transaction on that connection
/// would then be a mere savepoint whose "commit" stores nothing durable.
/// A fresh connection has no such state, so the store recovers by itself.
struct WriteConn<DB: sqlx::Database> {
    conn: PoolConnection<DB>,
    clean: bool,
}

impl<DB: sqlx::Database> WriteConn<DB> {
    async fn acquire(pool: &sqlx::Pool<DB>) -> Result<Self, StoreError> {
        Ok(Self {
            conn: pool.acquire().await.map_err(db)?,
            clean: false,
        })
    }

    fn connection(&mut self) -> &mut DB::Connection {
        &mut self.conn
    }

    async fn begin(&mut self) -> Result<sqlx::Transaction<'_, DB>, StoreError> {
        sqlx::Connection::begin(&mut *self.conn).await.map_err(db)
    }

    /// Record how the write ended; a write dropped before this (a cancelled
    /// request) also closes its connection.
    fn finish<T>(&mut self, result: &Result<T, StoreError>) {
        self.clean = !matches!(result, Err(StoreError::Unavailable(_)));
    }
}

impl<DB: sqlx::Database> Drop for WriteConn<DB> {
    fn drop(&mut self) {
        if !self.clean {
            self.conn.close_on_drop();
        }
    }
}

fn status_text(status: SessionStatus) -> &'static str {
    match status {
        SessionStatus::Active => "active",
        SessionStatus::Converged => "converged",
        SessionStatus::Terminated => "terminated",
    }
}

fn to_i64(v: u64) -> Result<i64, StoreError> {
    i64::try_from(v).map_err(|_| StoreError::Backend(format!("{v} does not fit a BIGINT")))
}

fn to_u64(v: i64) -> Result<u64, StoreError> {
    u64::try_from(v).map_err(|_| StoreError::Backend(format!("stored value {v} is negative")))
}

/// `sessions.layout` of a row holding the whole session as JSON in `state`
/// (before issue 14); converted at connect.
const LAYOUT_WHOLE: i64 = 1;
/// `sessions.layout` of a row holding the head as JSON in `state`, each leg
/// in its own `legs.body`; converted at connect.
const LAYOUT_SPLIT: i64 = 2;
/// `sessions.layout` of a row holding the head as a stored body (see
/// [`super::body`]) in `head`, `state` NULL, each leg in its own
/// `legs.body`: what this version writes.
const LAYOUT_COMPACT: i64 = 3;
/// Sessions of an earlier layout converted per query of the conversion at connect.
const CONVERSION_BATCH: i64 = 100;

/// A head of layout 2 (JSON).
fn decode_json_head(json: &str) -> Result<SessionHead, StoreError> {
    serde_json::from_str(json)
        .map_err(|e| StoreError::Backend(format!("stored session head is unreadable: {e}")))
}

/// A whole session as layout 1 stored it.
fn decode_session(json: &str) -> Result<Session, StoreError> {
    serde_json::from_str(json)
        .map_err(|e| StoreError::Backend(format!("stored session state is unreadable: {e}")))
}

/// The head of a `sessions` row of `layout` from its `state` and `head`.
fn decode_row_head(
    layout: i64,
    state: Option<&str>,
    head: Option<&[u8]>,
) -> Result<SessionHead, StoreError> {
    let state =
        || state.ok_or_else(|| backend(format!("a session of layout {layout} has no state")));
    match layout {
        LAYOUT_COMPACT => decode_body(
            head.ok_or_else(|| backend("a session of layout 3 has no head"))?,
            "session head",
        ),
        LAYOUT_SPLIT => decode_json_head(state()?),
        LAYOUT_WHOLE => Ok(decode_session(state()?)?.head()),
        other => Err(StoreError::Backend(format!(
            "stored session layout {other} is unknown"
        ))),
    }
}

fn is_unique_violation(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(d) if d.is_unique_violation())
}

/// Which engine a `--database-url` names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DatabaseUrl {
    /// `memory:`: the in-memory engine.
    Memory,
    /// `sqlite://path` (or `sqlite:path`).
    Sqlite(String),
    /// `postgres://…` or `postgresql://…`.
    Postgres(String),
}

impl DatabaseUrl {
    pub fn parse(url: &str) -> Result<Self, String> {
        if url == "memory:" {
            Ok(Self::Memory)
        } else if url.starts_with("sqlite:") {
            Ok(Self::Sqlite(url.to_owned()))
        } else if url.starts_with("postgres://") || url.starts_with("postgresql://") {
            Ok(Self::Postgres(url.to_owned()))
        } else {
            Err(format!(
                "unsupported database URL {url:?}: use memory:, sqlite://<file> or postgres://…"
            ))
        }
    }
}

macro_rules! sql_engine {
    ($name:ident, $engine:literal, $db:ty) => {
        impl $name {
            async fn fetch(&self, id: &SessionId) -> Result<Option<SessionRecord>, StoreError> {
                let row = sqlx::query(
                    "SELECT tenant, uav_id, created_at_ms, updated_at_ms, version, state, head, frame, layout \
                     FROM sessions WHERE id = $1",
                )
                .bind(id.as_str())
                .fetch_optional(&self.pool)
                .await
                .map_err(db)?;
                let Some(row) = row else { return Ok(None) };
                let stamp = RowStamp {
                    version: to_u64(row.try_get("version").map_err(db)?)?,
                    updated_at_ms: to_u64(row.try_get("updated_at_ms").map_err(db)?)?,
                };
                let meta = |session: Session, legs: Vec<LegRecord>| -> Result<SessionRecord, StoreError> {
                    Ok(SessionRecord {
                        id: id.clone(),
                        tenant: row.try_get("tenant").map_err(db)?,
                        uav_id: row.try_get("uav_id").map_err(db)?,
                        created_at_ms: to_u64(row.try_get("created_at_ms").map_err(db)?)?,
                        updated_at_ms: stamp.updated_at_ms,
                        version: stamp.version,
                        session,
                        legs,
                        frame: row.try_get("frame").map_err(db)?,
                    })
                };
                if let Some((session, legs)) = self.decoded.get(id, stamp) {
                    return meta(session, legs).map(Some);
                }
                let layout: i64 = row.try_get("layout").map_err(db)?;
                let state: Option<&str> = row.try_get("state").map_err(db)?;
                let (head, whole) = match (layout, state) {
                    (LAYOUT_WHOLE, Some(state)) => {
                        let session = decode_session(state)?;
                        (session.head(), Some(session))
                    }
                    _ => (
                        decode_row_head(layout, state, row.try_get("head").map_err(db)?)?,
                        None,
                    ),
                };
                let count = head.leg_count();
                // Legs are append-only: read after the head, cut to the
                // head's count, they are the head's legs exactly.
                let rows = sqlx::query(
                    "SELECT sequence, fingerprint, received_at_ms, body FROM legs \
                     WHERE session_id = $1 AND sequence <= $2 ORDER BY sequence",
                )
                .bind(id.as_str())
                .bind(i64::try_from(count).map_err(backend)?)
                .fetch_all(&self.pool)
                .await
                .map_err(db)?;
                if rows.len() != count {
                    // Deleted between the two reads.
                    return Ok(None);
                }
                let mut legs = Vec::with_capacity(rows.len());
                let mut parts = Vec::with_capacity(rows.len());
                for r in rows {
                    let sequence = to_u64(r.try_get("sequence").map_err(db)?)?;
                    if whole.is_none() {
                        let body: Option<&[u8]> = r.try_get("body").map_err(db)?;
                        let body = body.ok_or_else(|| {
                            backend(format!("leg {sequence} of session {id} has no body"))
                        })?;
                        parts.push(decode_leg(body)?);
                    }
                    legs.push(LegRecord {
                        sequence,
                        fingerprint: r.try_get("fingerprint").map_err(db)?,
                        received_at_ms: to_u64(r.try_get("received_at_ms").map_err(db)?)?,
                    });
                }
                let session = match whole {
                    Some(session) => session,
                    None => Session::from_parts(head, parts).map_err(|e| {
                        backend(format!("stored session {id} does not rebuild: {e}"))
                    })?,
                };
                self.decoded.put(id, stamp, &session, &legs);
                meta(session, legs).map(Some)
            }

            /// Convert every session of an earlier layout (1: the whole session
            /// as JSON in `sessions.state`; 2: the head as JSON in `state`) to
            /// layout 3 (the head as a body in `head`, each leg in its
            /// `legs.body`), one session per transaction; the version stays (the
            /// session is the same). Returns how many were converted. Replicas
            /// converting together convert each session once (the UPDATE is
            /// guarded by the layout).
            async fn convert_earlier_sessions(&self) -> Result<u64, StoreError> {
                let mut converted = 0;
                loop {
                    let ids: Vec<String> = sqlx::query_scalar(
                        "SELECT id FROM sessions WHERE layout IN ($1, $2) ORDER BY pk LIMIT $3",
                    )
                    .bind(LAYOUT_WHOLE)
                    .bind(LAYOUT_SPLIT)
                    .bind(CONVERSION_BATCH)
                    .fetch_all(&self.pool)
                    .await
                    .map_err(db)?;
                    if ids.is_empty() {
                        return Ok(converted);
                    }
                    let mut progress = false;
                    for id in &ids {
                        let mut conn = WriteConn::acquire(&self.pool).await?;
                        let result = Self::convert_on(&mut conn, id).await;
                        conn.finish(&result);
                        if result? {
                            converted += 1;
                        }
                        progress = true;
                    }
                    if !progress {
                        return Ok(converted);
                    }
                }
            }

            /// Convert session `id` if it is still of layout 1 or 2; `true` when it was.
            async fn convert_on(conn: &mut WriteConn<$db>, id: &str) -> Result<bool, StoreError> {
                let mut tx = conn.begin().await?;
                let row: Option<(i64, Option<String>)> = sqlx::query_as(
                    "SELECT layout, state FROM sessions WHERE id = $1 AND layout IN ($2, $3)",
                )
                .bind(id)
                .bind(LAYOUT_WHOLE)
                .bind(LAYOUT_SPLIT)
                .fetch_optional(&mut *tx)
                .await
                .map_err(db)?;
                let Some((layout, state)) = row else {
                    tx.rollback().await.map_err(db)?;
                    return Ok(false);
                };
                let state = state
                    .ok_or_else(|| backend(format!("session {id} of layout {layout} has no state")))?;
                // Layout 1 holds the legs too: their bodies are written below.
                let whole = match layout {
                    LAYOUT_WHOLE => Some(decode_session(&state)?),
                    _ => None,
                };
                let head = match &whole {
                    Some(session) => session.head(),
                    None => decode_json_head(&state)?,
                };
                let updated = sqlx::query(
                    "UPDATE sessions SET head = $1, state = NULL, layout = $2 WHERE id = $3 AND layout = $4",
                )
                .bind(encode_head(&head)?)
                .bind(LAYOUT_COMPACT)
                .bind(id)
                .bind(layout)
                .execute(&mut *tx)
                .await
                .map_err(db)?;
                if updated.rows_affected() == 0 {
                    tx.rollback().await.map_err(db)?;
                    return Ok(false);
                }
                if let Some(session) = &whole {
                    for k in 0..session.legs().len() {
                        let body = encoded_leg(session, k)?;
                        let leg = sqlx::query(
                            "UPDATE legs SET body = $1 WHERE session_id = $2 AND sequence = $3",
                        )
                        .bind(body.as_slice())
                        .bind(id)
                        .bind(to_i64(k as u64 + 1)?)
                        .execute(&mut *tx)
                        .await
                        .map_err(db)?;
                        if leg.rows_affected() != 1 {
                            tx.rollback().await.map_err(db)?;
                            return Err(StoreError::Backend(format!(
                                "session {id} holds {} legs in its state but has no row of leg {}",
                                session.legs().len(),
                                k + 1
                            )));
                        }
                    }
                }
                tx.commit().await.map_err(db)?;
                Ok(true)
            }

            async fn insert(&self, record: SessionRecord) -> Result<SessionRecord, StoreError> {
                let mut conn = WriteConn::acquire(&self.pool).await?;
                let result = self.insert_on(&mut conn, &record).await;
                conn.finish(&result);
                // The connection goes back before the conflict is looked
                // into: that reads through the pool, and creates holding one
                // connection while waiting for another would take every
                // connection of the pool and wait for one another.
                drop(conn);
                match result? {
                    None => Ok(record),
                    Some(refused) => Err(self.create_conflict(&record, refused).await),
                }
            }

            /// The create's transaction: `Ok(None)` once committed,
            /// `Ok(Some(e))` when the engine refused the session's row
            /// (rolled back; [`Self::create_conflict`] says why).
            async fn insert_on(
                &self,
                conn: &mut WriteConn<$db>,
                record: &SessionRecord,
            ) -> Result<Option<sqlx::Error>, StoreError> {
                record.check_legs()?;
                let head = encode_head(&record.session.head())?;
                let bodies = (0..record.legs.len())
                    .map(|k| encoded_leg(&record.session, k))
                    .collect::<Result<Vec<Vec<u8>>, StoreError>>()?;
                let mut tx = conn.begin().await?;
                let inserted = sqlx::query(
                    "INSERT INTO sessions (id, uav_id, status, created_at_ms, updated_at_ms, version, head, frame, tenant, layout) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10)",
                )
                .bind(record.id.as_str())
                .bind(&record.uav_id)
                .bind(status_text(record.status()))
                .bind(to_i64(record.created_at_ms)?)
                .bind(to_i64(record.updated_at_ms)?)
                .bind(to_i64(record.version)?)
                .bind(head.as_slice())
                .bind(record.frame.as_deref())
                .bind(&record.tenant)
                .bind(LAYOUT_COMPACT)
                .execute(&mut *tx)
                .await;
                if let Err(e) = inserted {
                    tx.rollback().await.map_err(db)?;
                    return Ok(Some(e));
                }
                // An imported session arrives with its legs: their rows go in
                // the same transaction, so a failed import leaves nothing.
                for (leg, body) in record.legs.iter().zip(&bodies) {
                    let row = sqlx::query(
                        "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms, body) \
                         VALUES ($1, $2, $3, $4, $5)",
                    )
                    .bind(record.id.as_str())
                    .bind(to_i64(leg.sequence)?)
                    .bind(&leg.fingerprint)
                    .bind(to_i64(leg.received_at_ms)?)
                    .bind(body.as_slice())
                    .execute(&mut *tx)
                    .await;
                    if let Err(e) = row {
                        tx.rollback().await.map_err(db)?;
                        return Err(db(e));
                    }
                }
                tx.commit().await.map_err(db)?;
                Ok(None)
            }

            /// Why the INSERT of `record` failed: its id taken, its UAV busy, or the backend.
            async fn create_conflict(&self, record: &SessionRecord, e: sqlx::Error) -> StoreError {
                if !is_unique_violation(&e) {
                    return db(e);
                }
                match self.fetch(&record.id).await {
                    Ok(Some(_)) => return StoreError::DuplicateId(record.id.clone()),
                    Ok(None) => {}
                    Err(other) => return other,
                }
                let existing: Result<Option<String>, sqlx::Error> = sqlx::query_scalar(
                    "SELECT id FROM sessions WHERE tenant = $1 AND uav_id = $2 AND status = 'active'",
                )
                .bind(&record.tenant)
                .bind(&record.uav_id)
                .fetch_optional(&self.pool)
                .await;
                match existing {
                    Ok(existing) => match existing.as_deref().and_then(SessionId::parse) {
                        Some(existing) => StoreError::ActiveSessionExists {
                            uav_id: record.uav_id.clone(),
                            existing,
                        },
                        // The active session closed in the meantime: a retry succeeds.
                        None => StoreError::Unavailable(e.to_string()),
                    },
                    Err(lookup) => db(lookup),
                }
            }

            async fn append(
                &self,
                id: &SessionId,
                append: LegAppend,
                now_ms: u64,
            ) -> Result<SessionRecord, StoreError> {
                let append = self.commit_leg(id, append, now_ms).await?;
                self.appended(id, append, now_ms).await
            }

            /// One append in a transaction of its own on a connection of
            /// `pool`; `Ok` once it is committed.
            async fn append_alone(
                pool: &sqlx::Pool<$db>,
                id: &SessionId,
                append: &LegAppend,
                encoded: &EncodedLeg,
                now_ms: u64,
            ) -> Result<(), StoreError> {
                let mut conn = WriteConn::acquire(pool).await?;
                let result = async {
                    let mut tx = conn.begin().await?;
                    match Self::append_statements(&mut *tx, id, append, encoded, now_ms).await {
                        Ok(()) => tx.commit().await.map_err(db),
                        Err(e) => {
                            tx.rollback().await.map_err(db)?;
                            Err(e)
                        }
                    }
                }
                .await;
                conn.finish(&result);
                result
            }

            /// The record `append` committed, without decoding a leg: a
            /// session's metadata never changes after its create, and its
            /// legs are append-only, so the new record is the committed
            /// session with the stored leg records up to its own.
            async fn appended(
                &self,
                id: &SessionId,
                append: LegAppend,
                now_ms: u64,
            ) -> Result<SessionRecord, StoreError> {
                let not_found = || StoreError::NotFound(id.clone());
                let row = sqlx::query(
                    "SELECT tenant, uav_id, created_at_ms, frame FROM sessions WHERE id = $1",
                )
                .bind(id.as_str())
                .fetch_optional(&self.pool)
                .await
                .map_err(db)?
                .ok_or_else(not_found)?;
                let legs = sqlx::query(
                    "SELECT sequence, fingerprint, received_at_ms FROM legs \
                     WHERE session_id = $1 AND sequence <= $2 ORDER BY sequence",
                )
                .bind(id.as_str())
                .bind(to_i64(append.leg.sequence)?)
                .fetch_all(&self.pool)
                .await
                .map_err(db)?
                .iter()
                .map(|r| {
                    Ok(LegRecord {
                        sequence: to_u64(r.try_get("sequence").map_err(db)?)?,
                        fingerprint: r.try_get("fingerprint").map_err(db)?,
                        received_at_ms: to_u64(r.try_get("received_at_ms").map_err(db)?)?,
                    })
                })
                .collect::<Result<Vec<LegRecord>, StoreError>>()?;
                if legs.len() != append.session.legs().len() {
                    // Deleted since the commit.
                    return Err(not_found());
                }
                let stamp = RowStamp {
                    version: append.expected_version + 1,
                    updated_at_ms: now_ms,
                };
                self.decoded.put(id, stamp, &append.session, &legs);
                Ok(SessionRecord {
                    id: id.clone(),
                    tenant: row.try_get("tenant").map_err(db)?,
                    uav_id: row.try_get("uav_id").map_err(db)?,
                    created_at_ms: to_u64(row.try_get("created_at_ms").map_err(db)?)?,
                    updated_at_ms: now_ms,
                    version: stamp.version,
                    session: append.session,
                    legs,
                    frame: row.try_get("frame").map_err(db)?,
                })
            }

            /// The append's statements, in the transaction (or savepoint)
            /// `tx` is in. On an error the caller rolls `tx` back: the
            /// statements may have written part of the append.
            async fn append_statements(
                tx: &mut <$db as sqlx::Database>::Connection,
                id: &SessionId,
                append: &LegAppend,
                encoded: &EncodedLeg,
                now_ms: u64,
            ) -> Result<(), StoreError> {
                let sequence = append.leg.sequence;
                let EncodedLeg { body, head } = encoded;
                let now = to_i64(now_ms)?;
                let expected = to_i64(append.expected_version)?;
                let update = |layout: Option<i64>| {
                    sqlx::query(
                        "UPDATE sessions SET version = version + 1, status = $1, head = $2, state = NULL, \
                         updated_at_ms = $3, layout = $6 \
                         WHERE id = $4 AND version = $5 AND (CAST($7 AS BIGINT) IS NULL OR layout = $7)",
                    )
                    .bind(status_text(append.session.status()))
                    .bind(head.as_slice())
                    .bind(now)
                    .bind(id.as_str())
                    .bind(expected)
                    .bind(LAYOUT_COMPACT)
                    .bind(layout)
                };
                let updated = update(Some(LAYOUT_COMPACT))
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                if updated.rows_affected() == 0 {
                    let select_current = || {
                        sqlx::query_as::<_, (i64, i64)>(
                            "SELECT version, layout FROM sessions WHERE id = $1",
                        )
                        .bind(id.as_str())
                    };
                    let current = select_current()
                        .fetch_optional(&mut *tx)
                        .await
                        .map_err(db)?;
                    // At the expected version, the row is of an earlier layout
                    // (this append converts it: the head is rewritten anyway,
                    // and the bodies of its earlier legs are written too if
                    // they are still in its state, layout 1), or another
                    // replica's conversion at connect made it the current one
                    // between the two statements: the append is made again.
                    let retried = match current {
                        Some((version, layout)) if to_u64(version)? == append.expected_version => {
                            let earlier = matches!(layout, LAYOUT_WHOLE | LAYOUT_SPLIT);
                            let again = update((!earlier).then_some(LAYOUT_COMPACT))
                                .execute(&mut *tx)
                                .await
                                .map_err(db)?;
                            (again.rows_affected() == 1).then_some(layout)
                        }
                        _ => None,
                    };
                    match retried {
                        Some(layout) => {
                            if layout == LAYOUT_WHOLE {
                                for k in 0..append.session.legs().len() - 1 {
                                    let earlier = encoded_leg(&append.session, k)?;
                                    sqlx::query(
                                        "UPDATE legs SET body = $1 WHERE session_id = $2 AND sequence = $3",
                                    )
                                    .bind(earlier.as_slice())
                                    .bind(id.as_str())
                                    .bind(to_i64(k as u64 + 1)?)
                                    .execute(&mut *tx)
                                    .await
                                    .map_err(db)?;
                                }
                            }
                        }
                        None => {
                            // As the row is now (a retry that found the version moved on).
                            let current = select_current()
                                .fetch_optional(&mut *tx)
                                .await
                                .map_err(db)?;
                            return match current {
                                None => Err(StoreError::NotFound(id.clone())),
                                Some((current, _)) => Err(StoreError::VersionConflict {
                                    id: id.clone(),
                                    expected: append.expected_version,
                                    current: to_u64(current)?,
                                }),
                            };
                        }
                    }
                }
                let leg = sqlx::query(
                    "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms, body) \
                     VALUES ($1, $2, $3, $4, $5)",
                )
                .bind(id.as_str())
                .bind(to_i64(sequence)?)
                .bind(&append.leg.fingerprint)
                .bind(to_i64(append.leg.received_at_ms)?)
                .bind(body.as_slice())
                .execute(&mut *tx)
                .await;
                match leg {
                    Ok(_) => Ok(()),
                    Err(e) if is_unique_violation(&e) => Err(StoreError::LegOutOfOrder {
                        got: sequence,
                        legs: sequence,
                    }),
                    Err(e) => Err(db(e)),
                }
            }

            async fn page(&self, query: ListQuery) -> Result<Page, StoreError> {
                let uav = query.uav_id.clone();
                let status = query.status.map(status_text);
                let total: i64 = sqlx::query_scalar(
                    "SELECT COUNT(*) FROM sessions WHERE tenant = $3 \
                     AND (CAST($1 AS TEXT) IS NULL OR uav_id = $1) AND (CAST($2 AS TEXT) IS NULL OR status = $2)",
                )
                .bind(uav.as_deref())
                .bind(status)
                .bind(&query.tenant)
                .fetch_one(&self.pool)
                .await
                .map_err(db)?;
                // The session rows only: a listing decodes heads, no leg.
                let rows = sqlx::query(
                    "SELECT id, tenant, uav_id, created_at_ms, updated_at_ms, version, state, head, frame, layout \
                     FROM sessions WHERE tenant = $5 \
                     AND (CAST($1 AS TEXT) IS NULL OR uav_id = $1) AND (CAST($2 AS TEXT) IS NULL OR status = $2) \
                     ORDER BY created_at_ms, pk LIMIT $3 OFFSET $4",
                )
                .bind(uav.as_deref())
                .bind(status)
                .bind(i64::try_from(query.limit).unwrap_or(i64::MAX))
                .bind(i64::try_from(query.offset).unwrap_or(i64::MAX))
                .bind(&query.tenant)
                .fetch_all(&self.pool)
                .await
                .map_err(db)?;
                let mut items = Vec::with_capacity(rows.len());
                for row in rows {
                    let id: String = row.try_get("id").map_err(db)?;
                    let Some(id) = SessionId::parse(&id) else {
                        continue;
                    };
                    let layout: i64 = row.try_get("layout").map_err(db)?;
                    items.push(SessionListing {
                        id,
                        tenant: row.try_get("tenant").map_err(db)?,
                        uav_id: row.try_get("uav_id").map_err(db)?,
                        created_at_ms: to_u64(row.try_get("created_at_ms").map_err(db)?)?,
                        updated_at_ms: to_u64(row.try_get("updated_at_ms").map_err(db)?)?,
                        version: to_u64(row.try_get("version").map_err(db)?)?,
                        head: decode_row_head(
                            layout,
                            row.try_get("state").map_err(db)?,
                            row.try_get("head").map_err(db)?,
                        )?,
                        frame: row.try_get("frame").map_err(db)?,
                    });
                }
                Ok(Page {
                    items,
                    total: usize::try_from(total).unwrap_or(usize::MAX),
                })
            }

            async fn remove(&self, id: &SessionId) -> Result<bool, StoreError> {
                let mut conn = WriteConn::acquire(&self.pool).await?;
                let result = self.remove_on(&mut conn, id).await;
                conn.finish(&result);
                self.decoded.forget(id);
                result
            }

            async fn remove_on(
                &self,
                conn: &mut WriteConn<$db>,
                id: &SessionId,
            ) -> Result<bool, StoreError> {
                let mut tx = conn.begin().await?;
                sqlx::query("DELETE FROM legs WHERE session_id = $1")
                    .bind(id.as_str())
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                let deleted = sqlx::query("DELETE FROM sessions WHERE id = $1")
                    .bind(id.as_str())
                    .execute(&mut *tx)
                    .await
                    .map_err(db)?;
                tx.commit().await.map_err(db)?;
                Ok(deleted.rows_affected() > 0)
            }

            async fn counts(&self) -> Result<StatusCounts, StoreError> {
                let rows = sqlx::query("SELECT status, COUNT(*) AS n FROM sessions GROUP BY status")
                    .fetch_all(&self.pool)
                    .await
                    .map_err(db)?;
                let mut counts = StatusCounts::default();
                for r in rows {
                    let n = to_u64(r.try_get("n").map_err(db)?)?;
                    match r.try_get::<&str, _>("status").map_err(db)? {
                        "active" => counts.active = n,
                        "converged" => counts.converged = n,
                        _ => counts.terminated += n,
                    }
                }
                Ok(counts)
            }
        }

        impl $name {
            /// The conversion of sessions of layouts 1 and 2, logged when it converted any.
            async fn convert_at_connect(&self) -> Result<(), StoreError> {
                let converted = self.convert_earlier_sessions().await?;
                if converted > 0 {
                    tracing::info!(
                        store = $engine,
                        sessions.converted = converted,
                        "stored sessions converted to the current layout"
                    );
                }
                Ok(())
            }

            /// `write`'s result, noting whether the engine works: the first
            /// failure is logged and sends [`SessionStore::ping`] to the write
            /// probe; the next success is logged as the recovery.
            async fn tracked<T>(
                &self,
                write: impl std::future::Future<Output = Result<T, StoreError>>,
            ) -> Result<T, StoreError> {
                let result = write.await;
                match &result {
                    Ok(_) => {
                        if self.failing.swap(false, Ordering::SeqCst) {
                            tracing::info!(store = $engine, "session store works again");
                        }
                    }
                    Err(StoreError::Unavailable(e)) => {
                        if !self.failing.swap(true, Ordering::SeqCst) {
                            tracing::error!(store = $engine, error = %e, "session store failing");
                        }
                    }
                    Err(_) => {}
                }
                result
            }

            /// A write of one small row, through the same path as a session
            /// write: it fails while the disk is full or the database read-only.
            async fn probe_write(&self) -> Result<(), StoreError> {
                let mut conn = WriteConn::acquire(&self.pool).await?;
                let result = sqlx::query(
                    "INSERT INTO store_probe (id, writes) VALUES (1, 1) \
                     ON CONFLICT (id) DO UPDATE SET writes = store_probe.writes + 1",
                )
                .execute(conn.connection())
                .await
                .map(|_| ())
                .map_err(db);
                conn.finish(&result);
                result
            }
        }

        impl SessionStore for $name {
            fn engine(&self) -> &'static str {
                $engine
            }

            fn create(&self, record: SessionRecord) -> StoreFuture<'_, SessionRecord> {
                Box::pin(self.tracked(self.insert(record)))
            }

            fn get<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, Option<SessionRecord>> {
                Box::pin(self.tracked(self.fetch(id)))
            }

            fn list(&self, query: ListQuery) -> StoreFuture<'_, Page> {
                Box::pin(self.tracked(self.page(query)))
            }

            fn append_leg<'a>(
                &'a self,
                id: &'a SessionId,
                append: LegAppend,
                now_ms: u64,
            ) -> StoreFuture<'a, SessionRecord> {
                Box::pin(self.tracked(self.append(id, append, now_ms)))
            }

            fn delete<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, bool> {
                Box::pin(self.tracked(self.remove(id)))
            }

            fn count_by_status(&self) -> StoreFuture<'_, StatusCounts> {
                Box::pin(self.tracked(self.counts()))
            }

            fn delete_stale(&self, updated_before_ms: u64) -> StoreFuture<'_, u64> {
                Box::pin(self.tracked(async move {
                    // The legs go with their session (ON DELETE CASCADE), in
                    // the same statement; a session whose row a concurrent
                    // leg just rewrote no longer matches and stays.
                    sqlx::query("DELETE FROM sessions WHERE updated_at_ms < $1")
                        .bind(to_i64(updated_before_ms)?)
                        .execute(&self.pool)
                        .await
                        .map(|r| r.rows_affected())
                        .map_err(db)
                }))
            }

            fn ping(&self) -> StoreFuture<'_, ()> {
                Box::pin(async move {
                    self.writer_running()?;
                    if self.failing.load(Ordering::SeqCst) {
                        // A read works on a full disk: only a write says
                        // whether the store takes sessions again.
                        return self.tracked(self.probe_write()).await;
                    }
                    sqlx::query("SELECT 1")
                        .execute(&self.pool)
                        .await
                        .map(|_| ())
                        .map_err(db)
                })
            }

            fn close(&self) -> StoreFuture<'_, ()> {
                Box::pin(self.shutdown())
            }
        }

        impl $name {
            /// A row of `api_keys` as a record.
            fn key_from_row(
                row: &<$db as sqlx::Database>::Row,
            ) -> Result<ApiKeyRecord, StoreError> {
                let role: String = row.try_get("role").map_err(db)?;
                Ok(ApiKeyRecord {
                    id: row.try_get("id").map_err(db)?,
                    tenant: row.try_get("tenant").map_err(db)?,
                    role: crate::auth::Role::parse(&role).ok_or_else(|| {
                        StoreError::Backend(format!("stored key role {role:?} is unknown"))
                    })?,
                    key_hash: row.try_get("key_hash").map_err(db)?,
                    created_at_ms: to_u64(row.try_get("created_at_ms").map_err(db)?)?,
                    revoked_at_ms: row
                        .try_get::<Option<i64>, _>("revoked_at_ms")
                        .map_err(db)?
                        .map(to_u64)
                        .transpose()?,
                })
            }
        }

        impl KeyStore for $name {
            fn create_key(&self, key: ApiKeyRecord) -> StoreFuture<'_, ()> {
                Box::pin(self.tracked(async move {
                    sqlx::query(
                        "INSERT INTO api_keys (id, tenant, role, key_hash, created_at_ms, revoked_at_ms) \
                         VALUES ($1, $2, $3, $4, $5, NULL)",
                    )
                    .bind(&key.id)
                    .bind(&key.tenant)
                    .bind(key.role.as_str())
                    .bind(&key.key_hash)
                    .bind(to_i64(key.created_at_ms)?)
                    .execute(&self.pool)
                    .await
                    .map(|_| ())
                    .map_err(db)
                }))
            }

            fn find_key<'a>(&'a self, key_hash: &'a str) -> StoreFuture<'a, Option<ApiKeyRecord>> {
                Box::pin(self.tracked(async move {
                    let row = sqlx::query(
                        "SELECT id, tenant, role, key_hash, created_at_ms, revoked_at_ms \
                         FROM api_keys WHERE key_hash = $1",
                    )
                    .bind(key_hash)
                    .fetch_optional(&self.pool)
                    .await
                    .map_err(db)?;
                    row.map(|r| Self::key_from_row(&r)).transpose()
                }))
            }

            fn list_keys(&self) -> StoreFuture<'_, Vec<ApiKeyRecord>> {
                Box::pin(self.tracked(async move {
                    let rows = sqlx::query(
                        "SELECT id, tenant, role, key_hash, created_at_ms, revoked_at_ms \
                         FROM api_keys ORDER BY created_at_ms, id",
                    )
                    .fetch_all(&self.pool)
                    .await
                    .map_err(db)?;
                    rows.iter().map(Self::key_from_row).collect()
                }))
            }

            fn revoke_key<'a>(&'a self, id: &'a str, now_ms: u64) -> StoreFuture<'a, bool> {
                Box::pin(self.tracked(async move {
                    sqlx::query(
                        "UPDATE api_keys SET revoked_at_ms = $1 WHERE id = $2 AND revoked_at_ms IS NULL",
                    )
                    .bind(to_i64(now_ms)?)
                    .bind(id)
                    .execute(&self.pool)
                    .await
                    .map(|r| r.rows_affected() > 0)
                    .map_err(db)
                }))
            }
        }

        impl std::fmt::Debug for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.debug_struct(stringify!($name)).finish_non_exhaustive()
            }
        }
    };
}

/// Sessions in a SQLite file: WAL journal, `synchronous=FULL`, so that a
/// committed leg survives a crash of the process or of the machine.
///
/// Legs are committed by one writer task, in groups: the legs posted while
/// the previous commit waits for its `fsync` go into the next transaction
/// together (up to [`SQLITE_COMMIT_GROUP_MAX_LEGS`]), each in a savepoint of
/// its own, so one fsync makes them all durable and none is acknowledged
/// before it. A leg that fails alone (a version conflict, a leg out of
/// order) is rolled back to its savepoint and the others commit; a failure
/// of the engine (a full disk, an I/O error) rolls back the whole group and
/// is every leg's answer. A leg that arrives alone is committed alone, as
/// soon as it arrives: nothing waits for company.
pub struct SqliteStore {
    pool: SqlitePool,
    /// The queue of the writer task that commits legs ([`write_leg_groups`]).
    writer: tokio::sync::mpsc::Sender<PendingLeg>,
    /// That task, so that `/readyz` can tell when it has ended.
    writer_task: tokio::task::JoinHandle<()>,
    /// What the writer has committed.
    commits: Arc<CommitCounts>,
    /// The last operation failed for want of the engine (see `tracked`).
    failing: AtomicBool,
    /// Sessions read or written last, decoded (see [`DecodedSessions`]).
    decoded: DecodedSessions,
    /// The lock on `<file>.lock` that keeps a second server off this file
    /// (`None` for an in-memory database); released when the store drops.
    _lock: Option<std::fs::File>,
}

/// Suffix of the lock file beside a SQLite database.
pub const SQLITE_LOCK_SUFFIX: &str = ".lock";

/// The lock file of the SQLite database at `file`.
pub fn sqlite_lock_path(file: &std::path::Path) -> std::path::PathBuf {
    let mut path = file.as_os_str().to_owned();
    path.push(SQLITE_LOCK_SUFFIX);
    path.into()
}

/// Take the exclusive lock of the database at `file` (an OS file lock on
/// `<file>.lock`, released by the OS when the process ends, however it ends),
/// or say which process holds it. Two servers writing one SQLite file would
/// each keep their own caches and confuse every client; the second one
/// fails at start instead. A separate lock file, not the database: SQLite's
/// own POSIX locks on the database are dropped when the process closes any
/// descriptor of it, and this lock must not interfere with them.
fn lock_sqlite_file(file: &std::path::Path) -> Result<std::fs::File, StoreError> {
    use std::io::{Read as _, Seek as _, Write as _};
    let path = sqlite_lock_path(file);
    let mut lock = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(|e| StoreError::Unavailable(format!("cannot open {}: {e}", path.display())))?;
    match lock.try_lock() {
        Ok(()) => {}
        Err(std::fs::TryLockError::WouldBlock) => {
            let mut holder = String::new();
            let _ = lock.read_to_string(&mut holder);
            let holder = holder.trim();
            return Err(StoreError::Unavailable(format!(
                "the database {} is in use by another rssi-locator process{} (it holds the lock on {}); \
                 stop it first, or give this server its own --database-url",
                file.display(),
                if holder.is_empty() {
                    String::new()
                } else {
                    format!(" (pid {holder})")
                },
                path.display()
            )));
        }
        Err(std::fs::TryLockError::Error(e)) => {
            return Err(StoreError::Unavailable(format!(
                "cannot lock {}: {e}",
                path.display()
            )));
        }
    }
    // Who holds the lock, for the error of the next one to try.
    let written = lock
        .set_len(0)
        .and_then(|()| lock.rewind())
        .and_then(|()| writeln!(lock, "{}", std::process::id()));
    if let Err(e) = written {
        tracing::warn!(lock = %path.display(), error = %e, "cannot write the pid into the lock file");
    }
    Ok(lock)
}

/// Whether a SQLite URL names an in-memory database (nothing to lock or back up).
fn is_in_memory(url: &str) -> bool {
    url.contains(":memory:") || url.contains("mode=memory")
}

impl SqliteStore {
    /// Open (creating the file when missing) and migrate the database at
    /// `url` (`sqlite://path`); the parent directory must exist. Fails when
    /// another process has the database open through this function.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        Self::connect_with_lock(url, true).await
    }

    /// Open and migrate the database at `url` without taking the server's
    /// lock: for `rssi-locator keys`, which writes a key row beside a
    /// running server (SQLite's own locking orders the two writers).
    pub async fn connect_beside_server(url: &str) -> Result<Self, StoreError> {
        Self::connect_with_lock(url, false).await
    }

    async fn connect_with_lock(url: &str, server_lock: bool) -> Result<Self, StoreError> {
        let options = SqliteConnectOptions::from_str(url)
            .map_err(db)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(SQLITE_BUSY_TIMEOUT);
        let lock = if is_in_memory(url) || !server_lock {
            None
        } else {
            Some(lock_sqlite_file(options.get_filename())?)
        };
        let pool = SqlitePoolOptions::new()
            .max_connections(SQLITE_MAX_CONNECTIONS)
            .acquire_timeout(ACQUIRE_TIMEOUT)
            .connect_with(options)
            .await
            .map_err(db)?;
        sqlx::migrate!("./migrations/sqlite")
            .run(&pool)
            .await
            .map_err(|e| StoreError::Unavailable(e.to_string()))?;
        let (writer, queue) = tokio::sync::mpsc::channel(SQLITE_WRITER_QUEUE_LEGS);
        let commits = Arc::new(CommitCounts::default());
        let writer_task = tokio::spawn(write_leg_groups(pool.clone(), queue, commits.clone()));
        let store = Self {
            pool,
            writer,
            writer_task,
            commits,
            failing: AtomicBool::new(false),
            decoded: DecodedSessions::default(),
            _lock: lock,
        };
        store.convert_at_connect().await?;
        Ok(store)
    }

    /// Checkpoint the whole write-ahead log into the database file and
    /// truncate it, then close every connection (SQLite removes the `-wal`
    /// and `-shm` files when the last one closes). Logs how many WAL frames
    /// were copied; a checkpoint that other connections block is an error.
    async fn shutdown(&self) -> Result<(), StoreError> {
        let checkpoint: Result<(i64, i64, i64), StoreError> =
            sqlx::query_as("PRAGMA wal_checkpoint(TRUNCATE)")
                .fetch_one(&self.pool)
                .await
                .map_err(db);
        self.pool.close().await;
        let (busy, log_frames, checkpointed_frames) = checkpoint?;
        if busy != 0 {
            return Err(StoreError::Unavailable(format!(
                "the WAL checkpoint was blocked ({checkpointed_frames} of {log_frames} frames copied)"
            )));
        }
        let tally = self.commit_tally();
        tracing::info!(
            store = "sqlite",
            wal.frames = log_frames,
            wal.checkpointed = checkpointed_frames,
            legs.committed = tally.legs,
            legs.commits = tally.commits,
            "session store checkpointed and closed"
        );
        Ok(())
    }
}

impl SqliteStore {
    /// Commit one leg through the writer; the append back once it is durable.
    async fn commit_leg(
        &self,
        id: &SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> Result<LegAppend, StoreError> {
        let stopped = || StoreError::Unavailable("the SQLite writer has stopped".to_owned());
        // Encoded here, on the post's own task: the writer only writes.
        let encoded = EncodedLeg::of(&append)?;
        let (reply, outcome) = tokio::sync::oneshot::channel();
        let leg = PendingLeg {
            id: id.clone(),
            append,
            encoded,
            now_ms,
            reply,
        };
        self.writer.send(leg).await.map_err(|_| stopped())?;
        let (append, committed) = outcome.await.map_err(|_| {
            StoreError::Unavailable(
                "the leg's commit ended without an answer; retry the post".to_owned(),
            )
        })?;
        committed.map(|()| append)
    }

    /// Whether the writer still runs: without it no leg commits, so the
    /// store is not ready (`/readyz` answers 503 and says why).
    fn writer_running(&self) -> Result<(), StoreError> {
        if self.writer_task.is_finished() {
            return Err(StoreError::Unavailable(
                "the SQLite writer has stopped; restart the service".to_owned(),
            ));
        }
        Ok(())
    }

    /// The commits the writer has made and the legs they held.
    pub fn commit_tally(&self) -> CommitTally {
        CommitTally {
            commits: self.commits.commits.load(Ordering::Relaxed),
            legs: self.commits.legs.load(Ordering::Relaxed),
        }
    }
}

/// A leg waiting for the SQLite writer, and where its outcome goes (with
/// the append handed back, which the caller answers from).
struct PendingLeg {
    id: SessionId,
    append: LegAppend,
    encoded: EncodedLeg,
    now_ms: u64,
    reply: tokio::sync::oneshot::Sender<(LegAppend, Result<(), StoreError>)>,
}

/// Counters of the SQLite writer.
#[derive(Debug, Default)]
struct CommitCounts {
    commits: AtomicU64,
    legs: AtomicU64,
}

/// Commits of the SQLite writer and the legs they held: as many commits
/// as legs while legs arrive one at a time, fewer under concurrent load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommitTally {
    pub commits: u64,
    pub legs: u64,
}

/// The SQLite writer: each turn takes every leg waiting (up to
/// [`SQLITE_COMMIT_GROUP_MAX_LEGS`]) and commits them together. Runs until
/// the store is dropped. A post cancelled while its leg waits here does
/// not cancel the leg: it is committed, and a retry of the post gets the
/// stored answer.
async fn write_leg_groups(
    pool: SqlitePool,
    mut queue: tokio::sync::mpsc::Receiver<PendingLeg>,
    commits: Arc<CommitCounts>,
) {
    let mut group = Vec::with_capacity(SQLITE_COMMIT_GROUP_MAX_LEGS);
    while queue
        .recv_many(&mut group, SQLITE_COMMIT_GROUP_MAX_LEGS)
        .await
        > 0
    {
        // A panic while committing ends that group (its posts lose their
        // reply and are answered 503 `storage_unavailable`), not the writer.
        let committing = std::panic::AssertUnwindSafe(commit_legs(&pool, &group));
        let Ok(outcomes) = futures_util::FutureExt::catch_unwind(committing).await else {
            tracing::error!(
                "a group of legs panicked while committing: its posts are answered 503"
            );
            group.clear();
            continue;
        };
        let committed = outcomes.iter().filter(|o| o.is_ok()).count() as u64;
        if committed > 0 {
            commits.commits.fetch_add(1, Ordering::Relaxed);
            commits.legs.fetch_add(committed, Ordering::Relaxed);
        }
        for (leg, outcome) in group.drain(..).zip(outcomes) {
            // A post that was cancelled has no one to answer.
            let _ = leg.reply.send((leg.append, outcome));
        }
    }
}

/// The outcome of each leg of `group`: one leg alone in its own
/// transaction, several through [`commit_group`].
async fn commit_legs(pool: &SqlitePool, group: &[PendingLeg]) -> Vec<Result<(), StoreError>> {
    if let [leg] = group {
        vec![SqliteStore::append_alone(pool, &leg.id, &leg.append, &leg.encoded, leg.now_ms).await]
    } else {
        commit_group(pool, group).await
    }
}

/// The outcome of each leg of `group`, all in one transaction, each in a
/// savepoint: a leg that fails alone is rolled back alone; a failure of the
/// engine (or of the commit) rolls back every leg and is every leg's outcome.
async fn commit_group(pool: &SqlitePool, group: &[PendingLeg]) -> Vec<Result<(), StoreError>> {
    let mut conn = match WriteConn::acquire(pool).await {
        Ok(conn) => conn,
        Err(e) => return vec![Err(e); group.len()],
    };
    let result = async {
        let mut tx = conn.begin().await?;
        let mut outcomes = Vec::with_capacity(group.len());
        for leg in group {
            let mut savepoint = sqlx::Connection::begin(&mut *tx).await.map_err(db)?;
            match SqliteStore::append_statements(
                &mut savepoint,
                &leg.id,
                &leg.append,
                &leg.encoded,
                leg.now_ms,
            )
            .await
            {
                Ok(()) => {
                    savepoint.commit().await.map_err(db)?;
                    outcomes.push(Ok(()));
                }
                // Dropping the transaction rolls every leg back.
                Err(e @ StoreError::Unavailable(_)) => return Err(e),
                Err(e) => {
                    savepoint.rollback().await.map_err(db)?;
                    outcomes.push(Err(e));
                }
            }
        }
        tx.commit().await.map_err(db)?;
        Ok(outcomes)
    }
    .await;
    conn.finish(&result);
    result.unwrap_or_else(|e| vec![Err(e); group.len()])
}

impl PostgresStore {
    /// Commit one leg in a transaction of its own: PostgreSQL commits
    /// concurrent transactions side by side (and groups their WAL flushes
    /// itself), so legs are not grouped here.
    async fn commit_leg(
        &self,
        id: &SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> Result<LegAppend, StoreError> {
        let encoded = EncodedLeg::of(&append)?;
        Self::append_alone(&self.pool, id, &append, &encoded, now_ms)
            .await
            .map(|()| append)
    }
}

/// A consistent copy of the SQLite database at `url` in the new file `to`,
/// taken while servers may be writing to it (`VACUUM INTO` reads one
/// snapshot, so the copy holds every leg committed before it started and
/// none half-written). Refuses to overwrite `to`, and does not create the
/// source when it is missing. Returns the size of the copy, bytes.
pub async fn backup_sqlite(url: &str, to: &std::path::Path) -> Result<u64, StoreError> {
    use sqlx::Connection as _;
    if is_in_memory(url) {
        return Err(StoreError::Unavailable(
            "an in-memory database has nothing to back up".to_owned(),
        ));
    }
    if to.exists() {
        return Err(StoreError::Unavailable(format!(
            "{} already exists; refusing to overwrite it",
            to.display()
        )));
    }
    let target = to
        .to_str()
        .ok_or_else(|| StoreError::Unavailable(format!("{} is not a UTF-8 path", to.display())))?;
    let options = SqliteConnectOptions::from_str(url)
        .map_err(db)?
        .create_if_missing(false)
        .busy_timeout(SQLITE_BUSY_TIMEOUT);
    let mut conn = sqlx::SqliteConnection::connect_with(&options)
        .await
        .map_err(db)?;
    let copied = sqlx::query("VACUUM INTO $1")
        .bind(target)
        .execute(&mut conn)
        .await
        .map_err(db);
    let _ = conn.close().await;
    copied?;
    // VACUUM INTO writes the copy without syncing it: sync before saying done.
    let file = std::fs::File::open(to)
        .map_err(|e| StoreError::Unavailable(format!("cannot open {}: {e}", to.display())))?;
    file.sync_all()
        .map_err(|e| StoreError::Unavailable(format!("cannot sync {}: {e}", to.display())))?;
    file.metadata()
        .map(|m| m.len())
        .map_err(|e| StoreError::Unavailable(format!("cannot stat {}: {e}", to.display())))
}

sql_engine!(SqliteStore, "sqlite", sqlx::Sqlite);

/// Sessions in PostgreSQL, shared by every replica that connects to it.
pub struct PostgresStore {
    pool: PgPool,
    /// The last operation failed for want of the engine (see `tracked`).
    failing: AtomicBool,
    /// Sessions read or written last, decoded (see [`DecodedSessions`]).
    decoded: DecodedSessions,
}

impl PostgresStore {
    /// Connect and migrate (the migrator takes an advisory lock, so replicas
    /// starting together migrate once).
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        let pool = PgPoolOptions::new()
            .max_connections(POSTGRES_MAX_CONNECTIONS)
            .acquire_timeout(ACQUIRE_TIMEOUT)
            .connect(url)
            .await
            .map_err(db)?;
        sqlx::migrate!("./migrations/postgres")
            .run(&pool)
            .await
            .map_err(|e| StoreError::Unavailable(e.to_string()))?;
        let store = Self {
            pool,
            failing: AtomicBool::new(false),
            decoded: DecodedSessions::default(),
        };
        store.convert_at_connect().await?;
        Ok(store)
    }

    /// Close every connection (the server owns durability).
    async fn shutdown(&self) -> Result<(), StoreError> {
        self.pool.close().await;
        Ok(())
    }

    /// PostgreSQL commits on the request's own task: no writer to watch.
    #[allow(
        clippy::unnecessary_wraps,
        clippy::unused_self,
        reason = "the per-engine hook of the shared `ping`"
    )]
    fn writer_running(&self) -> Result<(), StoreError> {
        Ok(())
    }
}

sql_engine!(PostgresStore, "postgres", sqlx::Postgres);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::test_support::{leg, next_leg, record};
    use rssi_core::config::SessionConfig;
    use rssi_core::geometry::Point3;

    /// A fresh directory for a test's SQLite file, and the file's URL.
    fn temp_sqlite() -> (std::path::PathBuf, String) {
        let dir =
            std::env::temp_dir().join(format!("rssi-sql-unit-{}", super::super::random_u64()));
        std::fs::create_dir_all(&dir).unwrap();
        let url = format!("sqlite://{}", dir.join("t.db").display());
        (dir, url)
    }

    #[tokio::test]
    async fn sqlite_file_keeps_sessions_and_compares_and_swaps_versions() {
        let (dir, url) = temp_sqlite();
        let store = SqliteStore::connect(&url).await.unwrap();
        let rec = record("uav-1", 9);
        let a = store.create(rec.clone()).await.unwrap();
        let mut other = rec.clone();
        other.id = SessionId::generate();
        assert!(matches!(
            store.create(other).await,
            Err(StoreError::ActiveSessionExists { .. })
        ));
        assert!(matches!(
            store.create(rec.clone()).await,
            Err(StoreError::DuplicateId(_))
        ));

        let append = next_leg(&a, "f", 2_000);
        let updated = store
            .append_leg(&a.id, append.clone(), 2_000)
            .await
            .unwrap();
        assert_eq!(updated.version, 2);
        assert!(matches!(
            store.append_leg(&a.id, append, 3_000).await,
            Err(StoreError::VersionConflict {
                expected: 1,
                current: 2,
                ..
            })
        ));
        drop(store);
        // Reopened: the same record, bit for bit.
        let store = SqliteStore::connect(&url).await.unwrap();
        assert_eq!(store.get(&a.id).await.unwrap(), Some(updated));
        let page = store
            .list(ListQuery {
                tenant: "t".into(),
                uav_id: Some("uav-1".into()),
                status: Some(SessionStatus::Active),
                limit: 10,
                offset: 0,
            })
            .await
            .unwrap();
        assert_eq!(page.total, 1);
        assert_eq!(store.count_by_status().await.unwrap().active, 1);
        // Last written at 2000 ms: kept by a cutoff at 2000, expired (legs too) by 2001.
        assert_eq!(store.delete_stale(2_000).await.unwrap(), 0);
        let mut fresh = rec.clone();
        fresh.id = SessionId::generate();
        fresh.uav_id = "uav-2".into();
        fresh.updated_at_ms = 5_000;
        store.create(fresh.clone()).await.unwrap();
        assert_eq!(store.delete_stale(2_001).await.unwrap(), 1);
        assert_eq!(store.get(&a.id).await.unwrap(), None);
        let legs: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM legs")
            .fetch_one(&store.pool)
            .await
            .unwrap();
        assert_eq!(legs, 0, "the expired session's legs went with it");
        assert!(store.delete(&fresh.id).await.unwrap());
        assert!(!store.delete(&fresh.id).await.unwrap());
        assert_eq!(store.get(&fresh.id).await.unwrap(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A store whose writer has ended is not ready, and a leg posted to it
    /// is refused as unavailable (503), not left waiting.
    #[tokio::test]
    async fn a_store_without_its_writer_is_not_ready() {
        let (_dir, url) = temp_sqlite();
        let store = SqliteStore::connect(&url).await.unwrap();
        let created = store.create(record("uav", 1)).await.unwrap();
        store.ping().await.unwrap();
        store.writer_task.abort();
        while !store.writer_task.is_finished() {
            tokio::task::yield_now().await;
        }
        let not_ready = store.ping().await;
        assert!(
            matches!(&not_ready, Err(StoreError::Unavailable(m)) if m.contains("writer")),
            "{not_ready:?}"
        );
        let append = next_leg(&created, "f", 2_000);
        let refused = store.append_leg(&created.id, append, 2_000).await;
        assert!(
            matches!(refused, Err(StoreError::Unavailable(_))),
            "{refused:?}"
        );
    }

    /// Legs posted together are committed together, one transaction with a
    /// savepoint per leg: a leg that fails (a stale version, a session that
    /// does not exist, the loser of two posts of one leg) fails alone, the
    /// others are committed, and all of it is in the file once reopened.
    #[tokio::test]
    async fn concurrent_legs_commit_in_groups_and_a_leg_that_fails_fails_alone() {
        let (dir, url) = temp_sqlite();
        let store = Arc::new(SqliteStore::connect(&url).await.unwrap());
        let mut appends = Vec::new();
        let mut ids = Vec::new();
        for k in 0..24 {
            let created = store.create(record(&format!("uav-{k}"), k)).await.unwrap();
            let append = next_leg(&created, &format!("f{k}"), 2_000);
            ids.push(created.id.clone());
            appends.push((created.id, append));
        }
        let mut stale = appends[0].1.clone();
        stale.expected_version = 7;
        let twice = appends[1].clone();
        let missing = (SessionId::generate(), appends[2].1.clone());
        appends.push((ids[0].clone(), stale));
        appends.push(twice);
        appends.push(missing);
        let before = store.commit_tally();
        // Spawned together on this test's one thread: every post is queued
        // before the writer next runs.
        let posts: Vec<_> = appends
            .into_iter()
            .map(|(id, append)| {
                let store = store.clone();
                tokio::spawn(async move { store.append_leg(&id, append, 2_000).await })
            })
            .collect();
        let mut outcomes = Vec::new();
        for post in posts {
            outcomes.push(post.await.unwrap());
        }
        let tally = store.commit_tally();
        assert_eq!(tally.legs - before.legs, 24, "each session's leg, once");
        assert!(
            tally.commits - before.commits < 5,
            "{} commits for 24 legs: not grouped",
            tally.commits - before.commits
        );
        assert!(
            outcomes[..24]
                .iter()
                .all(|o| o.as_ref().is_ok_and(|r| r.version == 2))
        );
        assert!(matches!(
            outcomes[24],
            Err(StoreError::VersionConflict {
                expected: 7,
                current: 2,
                ..
            })
        ));
        assert!(matches!(
            outcomes[25],
            Err(StoreError::VersionConflict {
                expected: 1,
                current: 2,
                ..
            })
        ));
        assert!(matches!(outcomes[26], Err(StoreError::NotFound(_))));
        let answered: Vec<SessionRecord> =
            outcomes[..24].iter().map(|o| o.clone().unwrap()).collect();
        drop(store);
        let store = SqliteStore::connect(&url).await.unwrap();
        for (id, answer) in ids.iter().zip(&answered) {
            let stored = store.get(id).await.unwrap().unwrap();
            assert_eq!(
                &stored, answer,
                "what was acknowledged is what the file holds"
            );
            assert_eq!(stored.legs.len(), 1);
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A session kept decoded by one store is read again from the rows once
    /// another writer (a replica) has committed a leg to it; a kept read
    /// answers the same record as a read from the rows.
    #[tokio::test]
    async fn a_decoded_session_is_never_served_after_another_writer_moved_it_on() {
        let (dir, url) = temp_sqlite();
        let (a, b) = (
            SqliteStore::connect(&url).await.unwrap(),
            SqliteStore::connect_beside_server(&url).await.unwrap(),
        );
        let rec = record("u", 9);
        a.create(rec.clone()).await.unwrap();
        let append_to =
            |record: &SessionRecord, at_ms: u64| next_leg(record, &format!("f{at_ms}"), at_ms);
        let first = a
            .append_leg(&rec.id, append_to(&rec, 2_000), 2_000)
            .await
            .unwrap();
        assert_eq!(a.decoded.len(), 1);
        // Kept by `a`: the same record as `b` reads from the rows.
        let kept = a.get(&rec.id).await.unwrap().unwrap();
        assert_eq!(kept, first);
        assert_eq!(b.get(&rec.id).await.unwrap().unwrap(), first);
        // `b` commits leg 2: `a` reads it, not its kept leg-1 session.
        let second = b
            .append_leg(&rec.id, append_to(&first, 3_000), 3_000)
            .await
            .unwrap();
        assert_eq!(second.version, 3);
        let seen = a.get(&rec.id).await.unwrap().unwrap();
        assert_eq!(seen, second);
        assert_eq!(seen.session.legs().len(), 2);
        // Deleted through `b`: gone for `a` too.
        assert!(b.delete(&rec.id).await.unwrap());
        assert_eq!(a.get(&rec.id).await.unwrap(), None);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn sqlite_creates_an_imported_session_with_its_legs_or_nothing() {
        let (dir, url) = temp_sqlite();
        let store = SqliteStore::connect(&url).await.unwrap();
        let mut session =
            Session::new(SessionConfig::default(), Point3::new(0.0, 0.0, 0.0), 9).unwrap();
        let first = session.first_waypoint();
        session.ingest_leg(&leg(session.start(), first)).unwrap();
        let second = session.next_waypoint().unwrap();
        session.ingest_leg(&leg(first, second)).unwrap();
        let mut rec = SessionRecord::new(
            SessionId::generate(),
            "t".into(),
            "uav-1".into(),
            session,
            1_000,
        );
        rec.version = 3;
        rec.legs = (1..=2)
            .map(|sequence| LegRecord {
                sequence,
                fingerprint: format!("f{sequence}"),
                received_at_ms: 1_000,
            })
            .collect();

        // Legs that do not match the session's: refused, nothing stored.
        let mut short = rec.clone();
        short.legs.pop();
        assert!(matches!(
            store.create(short).await,
            Err(StoreError::LegOutOfOrder { .. })
        ));
        let mut misnumbered = rec.clone();
        misnumbered.legs[1].sequence = 3;
        assert!(matches!(
            store.create(misnumbered).await,
            Err(StoreError::LegOutOfOrder { got: 3, legs: 1 })
        ));
        assert_eq!(store.get(&rec.id).await.unwrap(), None);

        store.create(rec.clone()).await.unwrap();
        drop(store);
        let store = SqliteStore::connect(&url).await.unwrap();
        assert_eq!(store.get(&rec.id).await.unwrap(), Some(rec.clone()));
        let bodies: Vec<Vec<u8>> =
            sqlx::query_scalar("SELECT body FROM legs WHERE session_id = $1 ORDER BY sequence")
                .bind(rec.id.as_str())
                .fetch_all(&store.pool)
                .await
                .unwrap();
        let outcomes: Vec<rssi_core::session::LegOutcome> = bodies
            .iter()
            .map(|b| decode_leg(b).unwrap().outcome)
            .collect();
        assert_eq!(outcomes.as_slice(), rec.session.outcomes());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
