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
//!   unique index on `uav_id WHERE status = 'active'` makes "one active
//!   session per UAV" atomic across replicas) and, for an imported session
//!   that arrives with legs, the INSERT of each leg row.
//! - `append_leg` is one transaction: `UPDATE sessions … WHERE id = $ AND
//!   version = $expected` (zero rows: a conflict, nothing written) and an
//!   INSERT of the leg row, whose primary key `(session_id, sequence)` makes
//!   a duplicate leg impossible even past the version check. The leg is
//!   acknowledged only after COMMIT (SQLite: WAL with `synchronous=FULL`).
//! - The core session is stored as JSON (serde_json with `float_roundtrip`:
//!   every f64, the RNG state included, reads back bit for bit). Each write
//!   checks that the JSON reads back equal before committing it.

use std::str::FromStr as _;
use std::time::Duration;

use sqlx::Row as _;
use sqlx::postgres::{PgPool, PgPoolOptions};
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};

use super::{
    LegAppend, LegRecord, ListQuery, Page, SessionId, SessionRecord, SessionStore, StatusCounts,
    StoreError, StoreFuture,
};
use rssi_core::session::{Session, SessionStatus};

/// How long a connection waits for SQLite's write lock before a write fails.
const SQLITE_BUSY_TIMEOUT: Duration = Duration::from_secs(10);
/// How long a request waits for a free pooled connection.
const ACQUIRE_TIMEOUT: Duration = Duration::from_secs(10);
/// Pooled connections of a SQLite file (one writer at a time; readers in parallel under WAL).
const SQLITE_MAX_CONNECTIONS: u32 = 4;
/// Pooled connections to PostgreSQL per process.
const POSTGRES_MAX_CONNECTIONS: u32 = 8;

fn backend(e: impl std::fmt::Display) -> StoreError {
    StoreError::Backend(e.to_string())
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

/// The session as JSON, checked to read back equal (a non-finite number,
/// which JSON cannot hold, would otherwise be lost at the next restart).
fn encode_session(session: &Session) -> Result<String, StoreError> {
    let json = serde_json::to_string(session).map_err(backend)?;
    let back: Session = serde_json::from_str(&json)
        .map_err(|e| StoreError::Backend(format!("session state does not read back: {e}")))?;
    if &back != session {
        return Err(StoreError::Backend(
            "session state does not read back equal from JSON".to_owned(),
        ));
    }
    Ok(json)
}

fn decode_session(json: &str) -> Result<Session, StoreError> {
    serde_json::from_str(json)
        .map_err(|e| StoreError::Backend(format!("stored session state is unreadable: {e}")))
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
    ($name:ident, $engine:literal) => {
        impl $name {
            async fn fetch(&self, id: &SessionId) -> Result<Option<SessionRecord>, StoreError> {
                let row = sqlx::query(
                    "SELECT uav_id, created_at_ms, updated_at_ms, version, state \
                     FROM sessions WHERE id = $1",
                )
                .bind(id.as_str())
                .fetch_optional(&self.pool)
                .await
                .map_err(backend)?;
                let Some(row) = row else { return Ok(None) };
                let session = decode_session(row.try_get::<&str, _>("state").map_err(backend)?)?;
                // Legs are append-only: read after the state, cut to the
                // state's length, they are the state's legs exactly.
                let rows = sqlx::query(
                    "SELECT sequence, fingerprint, received_at_ms FROM legs \
                     WHERE session_id = $1 AND sequence <= $2 ORDER BY sequence",
                )
                .bind(id.as_str())
                .bind(session.legs().len() as i64)
                .fetch_all(&self.pool)
                .await
                .map_err(backend)?;
                let mut legs = Vec::with_capacity(rows.len());
                for r in rows {
                    legs.push(LegRecord {
                        sequence: to_u64(r.try_get("sequence").map_err(backend)?)?,
                        fingerprint: r.try_get("fingerprint").map_err(backend)?,
                        received_at_ms: to_u64(r.try_get("received_at_ms").map_err(backend)?)?,
                    });
                }
                if legs.len() != session.legs().len() {
                    // Deleted between the two reads.
                    return Ok(None);
                }
                Ok(Some(SessionRecord {
                    id: id.clone(),
                    uav_id: row.try_get("uav_id").map_err(backend)?,
                    created_at_ms: to_u64(row.try_get("created_at_ms").map_err(backend)?)?,
                    updated_at_ms: to_u64(row.try_get("updated_at_ms").map_err(backend)?)?,
                    version: to_u64(row.try_get("version").map_err(backend)?)?,
                    session,
                    legs,
                }))
            }

            async fn insert(&self, record: SessionRecord) -> Result<SessionRecord, StoreError> {
                record.check_legs()?;
                let state = encode_session(&record.session)?;
                let outcomes = record
                    .session
                    .outcomes()
                    .iter()
                    .map(|o| serde_json::to_string(o).map_err(backend))
                    .collect::<Result<Vec<String>, StoreError>>()?;
                let mut tx = self.pool.begin().await.map_err(backend)?;
                let inserted = sqlx::query(
                    "INSERT INTO sessions (id, uav_id, status, created_at_ms, updated_at_ms, version, state) \
                     VALUES ($1, $2, $3, $4, $5, $6, $7)",
                )
                .bind(record.id.as_str())
                .bind(&record.uav_id)
                .bind(status_text(record.status()))
                .bind(to_i64(record.created_at_ms)?)
                .bind(to_i64(record.updated_at_ms)?)
                .bind(to_i64(record.version)?)
                .bind(&state)
                .execute(&mut *tx)
                .await;
                if let Err(e) = inserted {
                    let _ = tx.rollback().await;
                    return Err(self.create_conflict(&record, e).await);
                }
                // An imported session arrives with its legs: their rows go in
                // the same transaction, so a failed import leaves nothing.
                for (leg, outcome) in record.legs.iter().zip(&outcomes) {
                    let row = sqlx::query(
                        "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms, outcome) \
                         VALUES ($1, $2, $3, $4, $5)",
                    )
                    .bind(record.id.as_str())
                    .bind(to_i64(leg.sequence)?)
                    .bind(&leg.fingerprint)
                    .bind(to_i64(leg.received_at_ms)?)
                    .bind(outcome)
                    .execute(&mut *tx)
                    .await;
                    if let Err(e) = row {
                        let _ = tx.rollback().await;
                        return Err(backend(e));
                    }
                }
                tx.commit().await.map_err(backend)?;
                Ok(record)
            }

            /// Why the INSERT of `record` failed: its id taken, its UAV busy, or the backend.
            async fn create_conflict(&self, record: &SessionRecord, e: sqlx::Error) -> StoreError {
                if !is_unique_violation(&e) {
                    return backend(e);
                }
                match self.fetch(&record.id).await {
                    Ok(Some(_)) => return StoreError::DuplicateId(record.id.clone()),
                    Ok(None) => {}
                    Err(other) => return other,
                }
                let existing: Result<Option<String>, sqlx::Error> = sqlx::query_scalar(
                    "SELECT id FROM sessions WHERE uav_id = $1 AND status = 'active'",
                )
                .bind(&record.uav_id)
                .fetch_optional(&self.pool)
                .await;
                match existing {
                    Ok(existing) => match existing.as_deref().and_then(SessionId::parse) {
                        Some(existing) => StoreError::ActiveSessionExists {
                            uav_id: record.uav_id.clone(),
                            existing,
                        },
                        // The active session closed in the meantime.
                        None => backend(e),
                    },
                    Err(lookup) => backend(lookup),
                }
            }

            async fn append(
                &self,
                id: &SessionId,
                append: LegAppend,
                now_ms: u64,
            ) -> Result<SessionRecord, StoreError> {
                let sequence = append.leg.sequence;
                if sequence == 0 || append.session.legs().len() as u64 != sequence {
                    return Err(StoreError::LegOutOfOrder {
                        got: sequence,
                        legs: append.session.legs().len().saturating_sub(1) as u64,
                    });
                }
                let outcome = append
                    .session
                    .outcomes()
                    .last()
                    .ok_or_else(|| backend("the appended session has no outcome"))?;
                let outcome = serde_json::to_string(outcome).map_err(backend)?;
                let state = encode_session(&append.session)?;
                let mut tx = self.pool.begin().await.map_err(backend)?;
                let updated = sqlx::query(
                    "UPDATE sessions SET version = version + 1, status = $1, state = $2, updated_at_ms = $3 \
                     WHERE id = $4 AND version = $5",
                )
                .bind(status_text(append.session.status()))
                .bind(&state)
                .bind(to_i64(now_ms)?)
                .bind(id.as_str())
                .bind(to_i64(append.expected_version)?)
                .execute(&mut *tx)
                .await
                .map_err(backend)?;
                if updated.rows_affected() == 0 {
                    let current: Option<i64> =
                        sqlx::query_scalar("SELECT version FROM sessions WHERE id = $1")
                            .bind(id.as_str())
                            .fetch_optional(&mut *tx)
                            .await
                            .map_err(backend)?;
                    tx.rollback().await.map_err(backend)?;
                    return match current {
                        None => Err(StoreError::NotFound(id.clone())),
                        Some(current) => Err(StoreError::VersionConflict {
                            id: id.clone(),
                            expected: append.expected_version,
                            current: to_u64(current)?,
                        }),
                    };
                }
                let leg = sqlx::query(
                    "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms, outcome) \
                     VALUES ($1, $2, $3, $4, $5)",
                )
                .bind(id.as_str())
                .bind(to_i64(sequence)?)
                .bind(&append.leg.fingerprint)
                .bind(to_i64(append.leg.received_at_ms)?)
                .bind(&outcome)
                .execute(&mut *tx)
                .await;
                if let Err(e) = leg {
                    let _ = tx.rollback().await;
                    return Err(if is_unique_violation(&e) {
                        StoreError::LegOutOfOrder {
                            got: sequence,
                            legs: sequence,
                        }
                    } else {
                        backend(e)
                    });
                }
                tx.commit().await.map_err(backend)?;
                self.fetch(id)
                    .await?
                    .ok_or_else(|| StoreError::NotFound(id.clone()))
            }

            async fn page(&self, query: ListQuery) -> Result<Page, StoreError> {
                let uav = query.uav_id.clone();
                let status = query.status.map(status_text);
                let total: i64 = sqlx::query_scalar(
                    "SELECT COUNT(*) FROM sessions \
                     WHERE (CAST($1 AS TEXT) IS NULL OR uav_id = $1) AND (CAST($2 AS TEXT) IS NULL OR status = $2)",
                )
                .bind(uav.as_deref())
                .bind(status)
                .fetch_one(&self.pool)
                .await
                .map_err(backend)?;
                let ids: Vec<String> = sqlx::query_scalar(
                    "SELECT id FROM sessions \
                     WHERE (CAST($1 AS TEXT) IS NULL OR uav_id = $1) AND (CAST($2 AS TEXT) IS NULL OR status = $2) \
                     ORDER BY created_at_ms, pk LIMIT $3 OFFSET $4",
                )
                .bind(uav.as_deref())
                .bind(status)
                .bind(i64::try_from(query.limit).unwrap_or(i64::MAX))
                .bind(i64::try_from(query.offset).unwrap_or(i64::MAX))
                .fetch_all(&self.pool)
                .await
                .map_err(backend)?;
                let mut items = Vec::with_capacity(ids.len());
                for id in ids.iter().filter_map(|i| SessionId::parse(i)) {
                    if let Some(record) = self.fetch(&id).await? {
                        items.push(record);
                    }
                }
                Ok(Page {
                    items,
                    total: usize::try_from(total).unwrap_or(usize::MAX),
                })
            }

            async fn remove(&self, id: &SessionId) -> Result<bool, StoreError> {
                let mut tx = self.pool.begin().await.map_err(backend)?;
                sqlx::query("DELETE FROM legs WHERE session_id = $1")
                    .bind(id.as_str())
                    .execute(&mut *tx)
                    .await
                    .map_err(backend)?;
                let deleted = sqlx::query("DELETE FROM sessions WHERE id = $1")
                    .bind(id.as_str())
                    .execute(&mut *tx)
                    .await
                    .map_err(backend)?;
                tx.commit().await.map_err(backend)?;
                Ok(deleted.rows_affected() > 0)
            }

            async fn counts(&self) -> Result<StatusCounts, StoreError> {
                let rows = sqlx::query("SELECT status, COUNT(*) AS n FROM sessions GROUP BY status")
                    .fetch_all(&self.pool)
                    .await
                    .map_err(backend)?;
                let mut counts = StatusCounts::default();
                for r in rows {
                    let n = to_u64(r.try_get("n").map_err(backend)?)?;
                    match r.try_get::<&str, _>("status").map_err(backend)? {
                        "active" => counts.active = n,
                        "converged" => counts.converged = n,
                        _ => counts.terminated += n,
                    }
                }
                Ok(counts)
            }
        }

        impl SessionStore for $name {
            fn engine(&self) -> &'static str {
                $engine
            }

            fn create(&self, record: SessionRecord) -> StoreFuture<'_, SessionRecord> {
                Box::pin(self.insert(record))
            }

            fn get<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, Option<SessionRecord>> {
                Box::pin(self.fetch(id))
            }

            fn list(&self, query: ListQuery) -> StoreFuture<'_, Page> {
                Box::pin(self.page(query))
            }

            fn append_leg<'a>(
                &'a self,
                id: &'a SessionId,
                append: LegAppend,
                now_ms: u64,
            ) -> StoreFuture<'a, SessionRecord> {
                Box::pin(self.append(id, append, now_ms))
            }

            fn delete<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, bool> {
                Box::pin(self.remove(id))
            }

            fn count_by_status(&self) -> StoreFuture<'_, StatusCounts> {
                Box::pin(self.counts())
            }

            fn delete_stale(&self, updated_before_ms: u64) -> StoreFuture<'_, u64> {
                Box::pin(async move {
                    // The legs go with their session (ON DELETE CASCADE), in
                    // the same statement; a session whose row a concurrent
                    // leg just rewrote no longer matches and stays.
                    sqlx::query("DELETE FROM sessions WHERE updated_at_ms < $1")
                        .bind(to_i64(updated_before_ms)?)
                        .execute(&self.pool)
                        .await
                        .map(|r| r.rows_affected())
                        .map_err(backend)
                })
            }

            fn ping(&self) -> StoreFuture<'_, ()> {
                Box::pin(async move {
                    sqlx::query("SELECT 1")
                        .execute(&self.pool)
                        .await
                        .map(|_| ())
                        .map_err(backend)
                })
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
pub struct SqliteStore {
    pool: SqlitePool,
}

impl SqliteStore {
    /// Open (creating the file when missing) and migrate the database at
    /// `url` (`sqlite://path`); the parent directory must exist.
    pub async fn connect(url: &str) -> Result<Self, StoreError> {
        let options = SqliteConnectOptions::from_str(url)
            .map_err(backend)?
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(SQLITE_BUSY_TIMEOUT);
        let pool = SqlitePoolOptions::new()
            .max_connections(SQLITE_MAX_CONNECTIONS)
            .acquire_timeout(ACQUIRE_TIMEOUT)
            .connect_with(options)
            .await
            .map_err(backend)?;
        sqlx::migrate!("./migrations/sqlite")
            .run(&pool)
            .await
            .map_err(backend)?;
        Ok(Self { pool })
    }
}

sql_engine!(SqliteStore, "sqlite");

/// Sessions in PostgreSQL, shared by every replica that connects to it.
pub struct PostgresStore {
    pool: PgPool,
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
            .map_err(backend)?;
        sqlx::migrate!("./migrations/postgres")
            .run(&pool)
            .await
            .map_err(backend)?;
        Ok(Self { pool })
    }
}

sql_engine!(PostgresStore, "postgres");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::test_support::leg;
    use rssi_core::config::SessionConfig;
    use rssi_core::geometry::Point3;

    #[tokio::test]
    async fn sqlite_file_keeps_sessions_and_compares_and_swaps_versions() {
        let dir =
            std::env::temp_dir().join(format!("rssi-sql-unit-{}", super::super::random_u64()));
        std::fs::create_dir_all(&dir).unwrap();
        let url = format!("sqlite://{}", dir.join("t.db").display());
        let store = SqliteStore::connect(&url).await.unwrap();
        let session =
            Session::new(SessionConfig::default(), Point3::new(0.0, 0.0, 0.0), 9).unwrap();
        let rec = SessionRecord::new(SessionId::generate(), "uav-1".into(), session, 1_000);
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

        let mut s = a.session.clone();
        s.ingest_leg(&leg(s.start(), s.first_waypoint())).unwrap();
        let append = LegAppend {
            expected_version: 1,
            session: s,
            leg: LegRecord {
                sequence: 1,
                fingerprint: "f".into(),
                received_at_ms: 2_000,
            },
        };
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

    #[tokio::test]
    async fn sqlite_creates_an_imported_session_with_its_legs_or_nothing() {
        let dir =
            std::env::temp_dir().join(format!("rssi-sql-unit-{}", super::super::random_u64()));
        std::fs::create_dir_all(&dir).unwrap();
        let url = format!("sqlite://{}", dir.join("t.db").display());
        let store = SqliteStore::connect(&url).await.unwrap();
        let mut session =
            Session::new(SessionConfig::default(), Point3::new(0.0, 0.0, 0.0), 9).unwrap();
        let first = session.first_waypoint();
        session.ingest_leg(&leg(session.start(), first)).unwrap();
        let second = session.next_waypoint().unwrap();
        session.ingest_leg(&leg(first, second)).unwrap();
        let mut rec = SessionRecord::new(SessionId::generate(), "uav-1".into(), session, 1_000);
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
        let outcomes: Vec<String> =
            sqlx::query_scalar("SELECT outcome FROM legs WHERE session_id = $1 ORDER BY sequence")
                .bind(rec.id.as_str())
                .fetch_all(&store.pool)
                .await
                .unwrap();
        let outcomes: Vec<rssi_core::session::LegOutcome> = outcomes
            .iter()
            .map(|o| serde_json::from_str(o).unwrap())
            .collect();
        assert_eq!(outcomes.as_slice(), rec.session.outcomes());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
