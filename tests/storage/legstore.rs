//! Storage that grows by the leg (issue 14): a leg appended to a SQLite
//! store writes the same bytes whatever its number, a 30-leg session takes
//! 24 KiB or less (a third of the whole-state layout's bytes or less), and
//! stores written by the earlier layouts (the whole session as JSON in its
//! row; the head as JSON in its row, as the store of commit c5f8a9a wrote
//! it) open converted and read back equal.
//!
//! These drive [`SqliteStore`] directly with core sessions flown over the
//! simulator (the `weighted_centroid` estimator, whose solve takes
//! microseconds, as in tests/storage/bench.rs): the store is what is measured.

use rssi_core::config::{EstimatorKind, SessionConfig};
use rssi_core::geometry::Point3;
use rssi_core::session::Session;
use rssi_locator::cli::fly::FlightSpec;
use rssi_locator::simulation::World;
use rssi_locator::storage::{
    LegAppend, LegRecord, ListQuery, SessionId, SessionRecord, SessionStore, SqliteStore,
};
use rssi_locator::wire::EstimatorDto;
use sqlx::Connection as _;

use crate::support::TempDir;

/// Samples per leg of these flights (the default leg length over the default spacing).
const SAMPLES_PER_LEG: usize = 11;
/// The SQLite file of a [`TempDir`].
const DB_FILE: &str = "rssi-locator.db";

/// A flight of `legs` legs exactly: a session that may not stop earlier
/// (`min_legs = max_legs`), its simulated world and where the UAV is.
struct Flight {
    session: Session,
    world: World,
    position: Point3,
}

/// The flight spec of trial `trial`.
fn spec(trial: u64) -> FlightSpec {
    FlightSpec::trial(2026, trial, EstimatorDto::WeightedCentroid, 2.0)
}

impl Flight {
    fn new(trial: u64, legs: usize) -> Self {
        let spec = spec(trial);
        let request = spec.session_request();
        let mut config: SessionConfig = request.to_config();
        assert_eq!(config.estimator, EstimatorKind::WeightedCentroid);
        config.termination.max_legs = legs;
        config.termination.min_legs = legs;
        let start = Point3::new(spec.start.x_m, spec.start.y_m, 0.0);
        let session = Session::new(config, start, spec.session_seed).unwrap();
        Self {
            position: session.start(),
            session,
            world: spec.world(),
        }
    }

    /// Fly and ingest the next leg; the append that stores it.
    fn next(&mut self, expected_version: u64) -> LegAppend {
        let to = self.session.next_waypoint().expect("the session is active");
        // Spaced so that every leg has 11 samples, as in the issue's figures.
        let spacing_m = self.position.distance_m(&to) / (SAMPLES_PER_LEG - 1) as f64;
        let samples = self.world.fly_leg(&self.position, &to, spacing_m);
        assert_eq!(samples.len(), SAMPLES_PER_LEG);
        self.session.ingest_leg(&samples).unwrap();
        self.position = to;
        let sequence = self.session.legs().len() as u64;
        LegAppend {
            expected_version,
            session: self.session.clone(),
            leg: LegRecord {
                sequence,
                fingerprint: rssi_locator::service::records::fingerprint(&samples),
                received_at_ms: 1_000 + sequence,
            },
        }
    }
}

fn record(uav: &str, session: Session) -> SessionRecord {
    SessionRecord::new(
        SessionId::generate(),
        "t".into(),
        uav.into(),
        session,
        1_000,
    )
}

/// Copy the WAL into the file and empty it (nothing else may be reading).
async fn checkpoint(conn: &mut sqlx::SqliteConnection) {
    let (busy, _, _): (i64, i64, i64) = sqlx::query_as("PRAGMA wal_checkpoint(TRUNCATE)")
        .fetch_one(&mut *conn)
        .await
        .unwrap();
    assert_eq!(busy, 0, "the checkpoint was blocked");
}

fn file_len(path: &std::path::Path) -> u64 {
    std::fs::metadata(path).map_or(0, |m| m.len())
}

/// What writes the sessions of a measurement: this version's store, or the
/// previous layout's statements (main before issue 14: every leg rewrote
/// the whole session as JSON in `sessions.state` and wrote its answer's JSON
/// in `legs.outcome`) replayed on the previous schema, so that the same
/// measurement shows the growth it is there to catch.
enum Writer {
    Store(SqliteStore),
    Previous(sqlx::SqliteConnection),
}

impl Writer {
    /// A fresh database in `dir`.
    async fn open(dir: &TempDir, previous: bool) -> Self {
        let url = dir.sqlite_url();
        if !previous {
            return Self::Store(SqliteStore::connect(&url).await.unwrap());
        }
        let options = <sqlx::sqlite::SqliteConnectOptions as std::str::FromStr>::from_str(&url)
            .unwrap()
            .create_if_missing(true)
            .journal_mode(sqlx::sqlite::SqliteJournalMode::Wal)
            .synchronous(sqlx::sqlite::SqliteSynchronous::Full)
            .foreign_keys(true);
        let mut conn = sqlx::SqliteConnection::connect_with(&options)
            .await
            .unwrap();
        sqlx::migrate::Migrator::new(old_migrations(&dir.0))
            .await
            .unwrap()
            .run(&mut conn)
            .await
            .unwrap();
        Self::Previous(conn)
    }

    async fn create(&mut self, record: SessionRecord) -> SessionRecord {
        match self {
            Self::Store(store) => store.create(record).await.unwrap(),
            Self::Previous(conn) => {
                write_old_layout(conn, &record).await;
                record
            }
        }
    }

    /// Commit `append` to `record` (as the previous version's `append_leg` did).
    async fn append(&mut self, record: SessionRecord, append: LegAppend) -> SessionRecord {
        match self {
            Self::Store(store) => store.append_leg(&record.id, append, 5_000).await.unwrap(),
            Self::Previous(conn) => {
                let mut tx = conn.begin().await.unwrap();
                let updated = sqlx::query(
                    "UPDATE sessions SET version = version + 1, status = $1, state = $2, updated_at_ms = $3 \
                     WHERE id = $4 AND version = $5",
                )
                .bind(append.session.status().as_str())
                .bind(serde_json::to_string(&append.session).unwrap())
                .bind(5_000_i64)
                .bind(record.id.as_str())
                .bind(append.expected_version as i64)
                .execute(&mut *tx)
                .await
                .unwrap();
                assert_eq!(updated.rows_affected(), 1);
                let outcome = append.session.last_outcome().unwrap();
                sqlx::query(
                    "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms, outcome) \
                     VALUES ($1, $2, $3, $4, $5)",
                )
                .bind(record.id.as_str())
                .bind(append.leg.sequence as i64)
                .bind(&append.leg.fingerprint)
                .bind(append.leg.received_at_ms as i64)
                .bind(serde_json::to_string(outcome).unwrap())
                .execute(&mut *tx)
                .await
                .unwrap();
                tx.commit().await.unwrap();
                let mut record = record;
                record.session = append.session;
                record.legs.push(append.leg);
                record.version += 1;
                record.updated_at_ms = 5_000;
                record
            }
        }
    }

    /// Checkpoint the WAL into the file and close.
    async fn close(self) {
        match self {
            Self::Store(store) => store.close().await.unwrap(),
            Self::Previous(mut conn) => {
                checkpoint(&mut conn).await;
                conn.close().await.unwrap();
            }
        }
    }
}

/// Legs in the bytes-per-leg flight.
const LONG_FLIGHT_LEGS: usize = 300;

/// Bytes of WAL written by each leg's commit over a 300-leg session.
async fn wal_bytes_per_leg(previous: bool) -> (Vec<u64>, i64) {
    let dir = TempDir::new("legstore-bytes");
    let mut writer = Writer::open(&dir, previous).await;
    let mut meter = sqlx::SqliteConnection::connect(&dir.sqlite_url())
        .await
        .unwrap();
    let wal = dir.0.join(format!("{DB_FILE}-wal"));
    let page_size: i64 = sqlx::query_scalar("PRAGMA page_size")
        .fetch_one(&mut meter)
        .await
        .unwrap();
    let mut flight = Flight::new(7, LONG_FLIGHT_LEGS);
    let mut stored = writer
        .create(record("uav-bytes", flight.session.clone()))
        .await;
    let mut wal_bytes = Vec::with_capacity(LONG_FLIGHT_LEGS);
    for _ in 0..LONG_FLIGHT_LEGS {
        let append = flight.next(stored.version);
        checkpoint(&mut meter).await;
        assert_eq!(file_len(&wal), 0, "the checkpoint emptied the WAL");
        stored = writer.append(stored, append).await;
        wal_bytes.push(file_len(&wal));
    }
    assert_eq!(stored.legs.len(), LONG_FLIGHT_LEGS);
    assert_eq!(
        stored.session, flight.session,
        "the store gives back the session"
    );
    meter.close().await.unwrap();
    writer.close().await;
    (wal_bytes, page_size)
}

/// Mean bytes per leg of the 20 legs about leg 10 (legs 1-20) and about leg 290 (legs 281-300).
fn early_and_late(per_leg: &[u64]) -> (f64, f64) {
    let mean = |legs: &[u64]| legs.iter().sum::<u64>() as f64 / legs.len() as f64;
    (mean(&per_leg[..20]), mean(&per_leg[per_leg.len() - 20..]))
}

#[tokio::test]
async fn bytes_written_per_leg_do_not_grow_with_the_leg_number() {
    // Per-leg figures are means over 20 legs about leg 10 and about leg 290:
    // one leg may write a page more than the next where a B-tree page splits.
    // They must agree within one WAL frame (a page and its 24-byte header).
    let (now, page_size) = wal_bytes_per_leg(false).await;
    let (previous, _) = wal_bytes_per_leg(true).await;
    let frame = (page_size + 24) as f64;
    for (name, per_leg) in [("this layout", &now), ("the previous layout", &previous)] {
        let (early, late) = early_and_late(per_leg);
        println!(
            "{name}: WAL bytes per leg, legs 1-20 {early:.0} ({:.2} frames of {page_size} B), \
             legs 281-300 {late:.0} ({:.2} frames); leg 10 {} B, leg 290 {} B",
            early / frame,
            late / frame,
            per_leg[9],
            per_leg[289],
        );
    }
    let (early, late) = early_and_late(&now);
    assert!(
        (late - early).abs() <= frame,
        "WAL bytes per leg went from {early:.0} (legs 1-20) to {late:.0} (legs 281-300): {now:?}"
    );
    // The measurement sees the growth it is there to catch.
    let (early, late) = early_and_late(&previous);
    assert!(
        late > early + frame,
        "the previous layout's legs 281-300 ({late:.0} B) should cost more than legs 1-20 ({early:.0} B)"
    );
}

/// Bytes of the SQLite file (after a checkpoint) per 30-leg session, over 20 sessions.
async fn bytes_per_30_leg_session(previous: bool) -> u64 {
    const SESSIONS: u64 = 20;
    const LEGS: usize = 30;
    let dir = TempDir::new("legstore-size");
    let file = dir.0.join(DB_FILE);
    let writer = Writer::open(&dir, previous).await;
    writer.close().await;
    let empty = file_len(&file);
    let mut writer = if previous {
        let options =
            <sqlx::sqlite::SqliteConnectOptions as std::str::FromStr>::from_str(&dir.sqlite_url())
                .unwrap()
                .journal_mode(sqlx::sqlite::SqliteJournalMode::Wal)
                .synchronous(sqlx::sqlite::SqliteSynchronous::Full)
                .foreign_keys(true);
        Writer::Previous(
            sqlx::SqliteConnection::connect_with(&options)
                .await
                .unwrap(),
        )
    } else {
        Writer::open(&dir, false).await
    };
    for trial in 0..SESSIONS {
        let mut flight = Flight::new(100 + trial, LEGS);
        let mut stored = writer
            .create(record(&format!("uav-{trial}"), flight.session.clone()))
            .await;
        for _ in 0..LEGS {
            let append = flight.next(stored.version);
            stored = writer.append(stored, append).await;
        }
        assert_eq!(stored.legs.len(), LEGS);
    }
    writer.close().await;
    let full = file_len(&file);
    let per_session = (full - empty) / SESSIONS;
    println!(
        "{}: SQLite file {empty} B empty, {full} B with {SESSIONS} sessions of {LEGS} legs of \
         {SAMPLES_PER_LEG} samples: {per_session} B ({:.1} KiB) per session",
        if previous {
            "the previous layout"
        } else {
            "this layout"
        },
        per_session as f64 / 1024.0
    );
    per_session
}

/// The issue's goal for a 30-leg session of 11-sample legs on SQLite, bytes.
const SESSION_BUDGET_BYTES: u64 = 24 * 1024;

#[tokio::test]
async fn a_30_leg_session_takes_24_kib_or_less_on_sqlite() {
    let now = bytes_per_30_leg_session(false).await;
    assert!(
        now <= SESSION_BUDGET_BYTES,
        "{now} B per 30-leg session, more than {SESSION_BUDGET_BYTES} B"
    );
}

#[tokio::test]
async fn a_30_leg_session_takes_a_third_of_the_previous_layouts_bytes_or_less() {
    let now = bytes_per_30_leg_session(false).await;
    let previous = bytes_per_30_leg_session(true).await;
    assert!(
        3 * now <= previous,
        "{now} B per session, the previous layout {previous} B"
    );
}

/// The SQLite migrations before the one named `first_left_out` (all of
/// them: `None`), as a directory the migrator can run.
fn migrations_before(dir: &std::path::Path, first_left_out: Option<&str>) -> std::path::PathBuf {
    let from = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("migrations/sqlite");
    let to = dir.join(format!(
        "migrations-before-{}",
        first_left_out.unwrap_or("none")
    ));
    std::fs::create_dir_all(&to).unwrap();
    for entry in std::fs::read_dir(&from).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if first_left_out.is_none_or(|first| name.as_str() < first) {
            std::fs::copy(from.join(&name), to.join(&name)).unwrap();
        }
    }
    to
}

/// The migrations of the previous layout (those before issue 14's), as a
/// directory the migrator can run.
fn old_migrations(dir: &std::path::Path) -> std::path::PathBuf {
    migrations_before(dir, Some("20261217000002_leg_rows.sql"))
}

/// The migrations of layout 2 (up to issue 14's first), as a directory the migrator can run.
fn layout_2_migrations(dir: &std::path::Path) -> std::path::PathBuf {
    migrations_before(dir, Some("20261217000003_compact_head.sql"))
}

/// Rows of layout 2 as the store of commit c5f8a9a wrote them (three
/// sessions), and those sessions as JSON.
const LAYOUT_2_ROWS: &str = include_str!("../fixtures/store-layout-2.sql");
const LAYOUT_2_SESSIONS: &str = include_str!("../fixtures/store-layout-2-sessions.json");

/// The UAV and frame of each session of [`LAYOUT_2_ROWS`], as its writer gave them.
const LAYOUT_2_UAVS: [(&str, Option<&str>); 3] = [
    ("uav-split-active", None),
    ("uav-split-finished", Some(r#"{"kind":"enu"}"#)),
    ("uav-split-fresh", None),
];

/// A session of [`LAYOUT_2_SESSIONS`].
#[derive(serde::Deserialize)]
struct Layout2Session {
    id: String,
    trial: u64,
    max_legs: usize,
    /// Where the UAV is after the session's last leg.
    position: Point3,
    session: Session,
    #[serde(skip)]
    uav_id: String,
    #[serde(skip)]
    frame: Option<String>,
}

impl Layout2Session {
    fn all() -> Vec<Self> {
        let mut all: Vec<Self> = serde_json::from_str(LAYOUT_2_SESSIONS).unwrap();
        assert_eq!(all.len(), LAYOUT_2_UAVS.len());
        for (session, (uav, frame)) in all.iter_mut().zip(LAYOUT_2_UAVS) {
            session.uav_id = uav.to_owned();
            session.frame = frame.map(str::to_owned);
        }
        all
    }

    /// The record the rows of this session hold, as the fixture's writer
    /// made it ([`record`], then [`Flight::next`] per leg, appended at 5 000 ms).
    fn record(&self) -> SessionRecord {
        let legs = self.session.legs();
        SessionRecord {
            id: SessionId::parse(&self.id).unwrap(),
            tenant: "t".into(),
            uav_id: self.uav_id.clone(),
            created_at_ms: 1_000,
            updated_at_ms: if legs.is_empty() { 1_000 } else { 5_000 },
            version: legs.len() as u64 + 1,
            session: self.session.clone(),
            legs: (1..)
                .zip(legs)
                .map(|(sequence, samples)| LegRecord {
                    sequence,
                    fingerprint: rssi_locator::service::records::fingerprint(samples),
                    received_at_ms: 1_000 + sequence,
                })
                .collect(),
            frame: self.frame.clone(),
        }
    }

    /// This session's record under another id, tenant and UAV.
    fn record_as(&self, tenant: &str, uav: &str) -> SessionRecord {
        SessionRecord {
            id: SessionId::generate(),
            tenant: tenant.into(),
            uav_id: uav.into(),
            ..self.record()
        }
    }

    /// The fixture's rows of this session as those of `record` (of
    /// [`Self::record_as`]), in SQLite's SQL (blobs as `X'…'`).
    fn rows_as(&self, record: &SessionRecord) -> String {
        let head = format!("VALUES ('{}', '{}', ", self.id, self.uav_id);
        let tail = ", 't', 2);";
        let rows: String = LAYOUT_2_ROWS
            .lines()
            .filter(|line| line.contains(&self.id))
            .map(|line| {
                let line = if line.starts_with("INSERT INTO sessions") {
                    assert!(line.contains(&head) && line.ends_with(tail), "{line}");
                    line.replace(
                        &head,
                        &format!("VALUES ('{}', '{}', ", record.id.as_str(), record.uav_id),
                    )
                    .replace(tail, &format!(", '{}', 2);", record.tenant))
                } else {
                    line.replace(&self.id, record.id.as_str())
                };
                line + "\n"
            })
            .collect();
        assert_eq!(rows.lines().count(), self.session.legs().len() + 1);
        rows
    }

    /// The flight on from this session's last leg (over a world of the same
    /// spec, whose next samples need not be those of the original flight).
    fn flight(&self) -> Flight {
        assert_eq!(
            self.session.head().config().termination.max_legs,
            self.max_legs
        );
        Flight {
            session: self.session.clone(),
            world: spec(self.trial).world(),
            position: self.position,
        }
    }
}

/// Write `record` as the previous version did: the whole session as JSON in
/// `sessions.state`, each leg's answer as JSON in `legs.outcome`.
async fn write_old_layout(conn: &mut sqlx::SqliteConnection, record: &SessionRecord) {
    write_whole_session(conn, record, true).await;
}

/// The rows of `record` of layout 1, with `legs.outcome` on the previous
/// schema, without on this one (a row no conversion saw).
async fn write_whole_session(
    conn: &mut sqlx::SqliteConnection,
    record: &SessionRecord,
    outcome_column: bool,
) {
    sqlx::query(
        "INSERT INTO sessions (id, uav_id, status, created_at_ms, updated_at_ms, version, state, frame, tenant) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9)",
    )
    .bind(record.id.as_str())
    .bind(&record.uav_id)
    .bind(record.session.status().as_str())
    .bind(record.created_at_ms as i64)
    .bind(record.updated_at_ms as i64)
    .bind(record.version as i64)
    .bind(serde_json::to_string(&record.session).unwrap())
    .bind(record.frame.as_deref())
    .bind(&record.tenant)
    .execute(&mut *conn)
    .await
    .unwrap();
    for (leg, outcome) in record.legs.iter().zip(record.session.outcomes()) {
        sqlx::query(if outcome_column {
            "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms, outcome) \
             VALUES ($1, $2, $3, $4, $5)"
        } else {
            "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms) \
             VALUES ($1, $2, $3, $4)"
        })
        .bind(record.id.as_str())
        .bind(leg.sequence as i64)
        .bind(&leg.fingerprint)
        .bind(leg.received_at_ms as i64)
        .bind(serde_json::to_string(outcome).unwrap())
        .execute(&mut *conn)
        .await
        .unwrap();
    }
}

/// A record of `uav` after `legs` legs of `flight` (the legs' records as the service writes them).
fn flown_record(uav: &str, flight: &mut Flight, legs: usize) -> SessionRecord {
    let mut rec = record(uav, flight.session.clone());
    for _ in 0..legs {
        let append = flight.next(rec.version);
        rec.session = append.session;
        rec.legs.push(append.leg);
        rec.version += 1;
        rec.updated_at_ms = 5_000;
    }
    rec
}

#[tokio::test]
async fn stores_of_the_earlier_layouts_open_converted_and_read_back_equal() {
    const STORED_0_1_0: &str = include_str!("../fixtures/stored-session-0.1.0.json");
    let dir = TempDir::new("legstore-migrate");
    let url = dir.sqlite_url();
    let file = dir.0.join(DB_FILE);

    // The schema before issue 14, and rows of layout 1 as its version wrote them.
    let options = <sqlx::sqlite::SqliteConnectOptions as std::str::FromStr>::from_str(&url)
        .unwrap()
        .create_if_missing(true);
    let mut old = sqlx::SqliteConnection::connect_with(&options)
        .await
        .unwrap();
    sqlx::migrate::Migrator::new(old_migrations(&dir.0))
        .await
        .unwrap()
        .run(&mut old)
        .await
        .unwrap();
    let mut active = Flight::new(1, 30);
    let mut finished = Flight::new(2, 3);
    let fresh = Flight::new(3, 30);
    let mut legacy = record(
        "uav-0.1.0",
        serde_json::from_str::<Session>(STORED_0_1_0).unwrap(),
    );
    legacy.legs = (1..=legacy.session.legs().len() as u64)
        .map(|sequence| LegRecord {
            sequence,
            fingerprint: format!("f{sequence}"),
            received_at_ms: 2_000 + sequence,
        })
        .collect();
    legacy.version = legacy.legs.len() as u64 + 1;
    let mut records = vec![
        flown_record("uav-active", &mut active, 5),
        flown_record("uav-finished", &mut finished, 3),
        record("uav-fresh", fresh.session.clone()),
        legacy,
    ];
    records[1].frame = Some(r#"{"kind":"enu"}"#.to_owned());
    assert_ne!(records[1].status().as_str(), "active");
    for r in &records {
        write_old_layout(&mut old, r).await;
    }
    // Then layout 2's schema (the rows above stay of layout 1 on it, as if no
    // server of layout 2 had opened the file), and rows of layout 2 as the
    // store of commit c5f8a9a wrote them.
    sqlx::migrate::Migrator::new(layout_2_migrations(&dir.0))
        .await
        .unwrap()
        .run(&mut old)
        .await
        .unwrap();
    sqlx::raw_sql(LAYOUT_2_ROWS)
        .execute(&mut old)
        .await
        .unwrap();
    let split = Layout2Session::all();
    let first_split = records.len();
    records.extend(split.iter().map(Layout2Session::record));
    let layouts: Vec<i64> = sqlx::query_scalar("SELECT layout FROM sessions ORDER BY pk")
        .fetch_all(&mut old)
        .await
        .unwrap();
    assert_eq!(layouts, [1, 1, 1, 1, 2, 2, 2]);
    old.close().await.unwrap();

    // Opened by this version: converted, and every record reads back equal.
    let store = SqliteStore::connect(&url).await.unwrap();
    for r in &records {
        assert_eq!(store.get(&r.id).await.unwrap().as_ref(), Some(r));
    }
    let page = store
        .list(ListQuery {
            tenant: "t".into(),
            limit: 10,
            ..ListQuery::default()
        })
        .await
        .unwrap();
    assert_eq!(page.total, records.len());
    for (listed, r) in page.items.iter().zip(&records) {
        assert_eq!(listed.id, r.id);
        assert_eq!(listed.head, r.session.head());
        assert_eq!(listed.frame, r.frame);
    }
    let mut conn = sqlx::SqliteConnection::connect(&url).await.unwrap();
    let (old_rows, bodiless): (i64, i64) = sqlx::query_as(
        "SELECT (SELECT COUNT(*) FROM sessions WHERE layout <> 3 OR state IS NOT NULL OR head IS NULL), \
         (SELECT COUNT(*) FROM legs WHERE body IS NULL)",
    )
    .fetch_one(&mut conn)
    .await
    .unwrap();
    assert_eq!((old_rows, bodiless), (0, 0), "every row converted");

    // The converted sessions fly on as the ones that never were stored.
    for (index, mut flight) in [(0, active), (first_split, split[0].flight())] {
        let legs = records[index].legs.len();
        let append = flight.next(records[index].version);
        let expected_session = append.session.clone();
        let updated = store
            .append_leg(&records[index].id, append, 6_000)
            .await
            .unwrap();
        assert_eq!(updated.session, expected_session);
        assert_eq!(updated.legs.len(), legs + 1);
        assert_eq!(store.get(&records[index].id).await.unwrap(), Some(updated));
    }

    // Rows of layouts 1 and 2 written while the store is open (no conversion
    // ran on them) read back equal too, and their next leg converts them.
    let mut late = Flight::new(4, 30);
    let late_whole = flown_record("uav-late", &mut late, 2);
    write_whole_session(&mut conn, &late_whole, false).await;
    let late_split = split[0].record_as("t", "uav-late-split");
    sqlx::raw_sql(&split[0].rows_as(&late_split))
        .execute(&mut conn)
        .await
        .unwrap();
    let mut updates = Vec::new();
    for (record, mut flight) in [(late_whole, late), (late_split, split[0].flight())] {
        assert_eq!(store.get(&record.id).await.unwrap().as_ref(), Some(&record));
        let append = flight.next(record.version);
        let expected_session = append.session.clone();
        let updated = store.append_leg(&record.id, append, 6_000).await.unwrap();
        assert_eq!(updated.session, expected_session);
        let (layout, stateful, bodiless): (i64, i64, i64) = sqlx::query_as(
            "SELECT (SELECT layout FROM sessions WHERE id = $1), \
             (SELECT COUNT(*) FROM sessions WHERE id = $1 AND (state IS NOT NULL OR head IS NULL)), \
             (SELECT COUNT(*) FROM legs WHERE session_id = $1 AND body IS NULL)",
        )
        .bind(record.id.as_str())
        .fetch_one(&mut conn)
        .await
        .unwrap();
        assert_eq!((layout, stateful, bodiless), (3, 0, 0));
        updates.push(updated);
    }
    conn.close().await.unwrap();
    drop(store);
    let store = SqliteStore::connect(&url).await.unwrap();
    for updated in updates {
        assert_eq!(
            store.get(&updated.id).await.unwrap(),
            Some(updated),
            "reopened"
        );
    }
    assert!(file_len(&file) > 0);
}

/// The rows of `record` of layout 1 in PostgreSQL (this schema: no
/// `legs.outcome`), as a session stored before the migration is after it.
async fn write_whole_session_pg(conn: &mut sqlx::PgConnection, record: &SessionRecord) {
    // One transaction: a server of another test that starts meanwhile
    // converts layout-1 sessions at connect, and a session row without its
    // leg rows yet would be refused there (and that server exit).
    let mut tx = sqlx::Connection::begin(&mut *conn).await.unwrap();
    sqlx::query(
        "INSERT INTO sessions (id, uav_id, status, created_at_ms, updated_at_ms, version, state, frame, tenant, layout) \
         VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, 1)",
    )
    .bind(record.id.as_str())
    .bind(&record.uav_id)
    .bind(record.session.status().as_str())
    .bind(record.created_at_ms as i64)
    .bind(record.updated_at_ms as i64)
    .bind(record.version as i64)
    .bind(serde_json::to_string(&record.session).unwrap())
    .bind(record.frame.as_deref())
    .bind(&record.tenant)
    .execute(&mut *tx)
    .await
    .unwrap();
    for leg in &record.legs {
        sqlx::query(
            "INSERT INTO legs (session_id, sequence, fingerprint, received_at_ms) VALUES ($1, $2, $3, $4)",
        )
        .bind(record.id.as_str())
        .bind(leg.sequence as i64)
        .bind(&leg.fingerprint)
        .bind(leg.received_at_ms as i64)
        .execute(&mut *tx)
        .await
        .unwrap();
    }
    tx.commit().await.unwrap();
}

#[tokio::test]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn postgres_converts_sessions_of_the_earlier_layouts_and_reads_them_back_equal() {
    let url = std::env::var("RSSI_LOCATOR_TEST_POSTGRES_URL")
        .expect("RSSI_LOCATOR_TEST_POSTGRES_URL is not set: this test needs PostgreSQL");
    let tag = crate::support::run_tag();
    let store = rssi_locator::storage::PostgresStore::connect(&url)
        .await
        .unwrap();
    let mut conn = sqlx::PgConnection::connect(&url).await.unwrap();
    let mut active = Flight::new(21, 30);
    let mut stored = flown_record(&format!("pg-convert-{tag}"), &mut active, 4);
    stored.tenant = format!("pg-convert-{tag}");
    write_whole_session_pg(&mut conn, &stored).await;
    let split = Layout2Session::all();
    let stored_split = split[1].record_as(&stored.tenant, &format!("pg-split-{tag}"));
    write_layout_2_pg(&mut conn, &split[1], &stored_split).await;
    // Read as layouts 1 and 2 by the store already open, converted by the next one.
    for r in [&stored, &stored_split] {
        assert_eq!(store.get(&r.id).await.unwrap().as_ref(), Some(r));
    }
    let reopened = rssi_locator::storage::PostgresStore::connect(&url)
        .await
        .unwrap();
    for r in [&stored, &stored_split] {
        assert_eq!(reopened.get(&r.id).await.unwrap().as_ref(), Some(r));
        assert_eq!(
            layout_pg(&mut conn, &r.id).await,
            (3, 0, 0),
            "converted at connect"
        );
    }
    let page = reopened
        .list(ListQuery {
            tenant: stored.tenant.clone(),
            limit: 10,
            ..ListQuery::default()
        })
        .await
        .unwrap();
    assert_eq!(page.total, 2);
    assert_eq!(page.items[0].head, stored.session.head());
    assert_eq!(page.items[1].head, stored_split.session.head());

    // Rows of layouts 1 and 2 no conversion saw: their next leg converts them.
    let mut late = Flight::new(22, 30);
    let mut late_record = flown_record(&format!("pg-late-{tag}"), &mut late, 3);
    late_record.tenant = stored.tenant.clone();
    write_whole_session_pg(&mut conn, &late_record).await;
    let late_split = split[0].record_as(&stored.tenant, &format!("pg-late-split-{tag}"));
    write_layout_2_pg(&mut conn, &split[0], &late_split).await;
    let mut ids = vec![stored.id.clone(), stored_split.id.clone()];
    for (record, mut flight) in [(late_record, late), (late_split, split[0].flight())] {
        assert_eq!(
            reopened.get(&record.id).await.unwrap().as_ref(),
            Some(&record)
        );
        let append = flight.next(record.version);
        let expected = append.session.clone();
        let updated = reopened
            .append_leg(&record.id, append, 6_000)
            .await
            .unwrap();
        assert_eq!(updated.session, expected);
        assert_eq!(layout_pg(&mut conn, &record.id).await, (3, 0, 0));
        assert_eq!(store.get(&record.id).await.unwrap(), Some(updated));
        ids.push(record.id);
    }
    for id in &ids {
        assert!(reopened.delete(id).await.unwrap());
    }
    conn.close().await.unwrap();
}

/// The rows of `fixture` in PostgreSQL as those of `record` (of
/// [`Layout2Session::record_as`]), as the store of commit c5f8a9a wrote them.
async fn write_layout_2_pg(
    conn: &mut sqlx::PgConnection,
    fixture: &Layout2Session,
    record: &SessionRecord,
) {
    // PostgreSQL reads a bytea literal as '\x…', not X'…'.
    let rows = fixture.rows_as(record).replace(" X'", " '\\x");
    sqlx::raw_sql(&rows).execute(&mut *conn).await.unwrap();
}

/// Session `id`'s layout, whether it still has a `state` or lacks a `head`
/// (1 or 0), and how many of its legs have no body.
async fn layout_pg(conn: &mut sqlx::PgConnection, id: &SessionId) -> (i64, i64, i64) {
    sqlx::query_as(
        "SELECT (SELECT layout FROM sessions WHERE id = $1), \
         (SELECT COUNT(*) FROM sessions WHERE id = $1 AND (state IS NOT NULL OR head IS NULL)), \
         (SELECT COUNT(*) FROM legs WHERE session_id = $1 AND body IS NULL)",
    )
    .bind(id.as_str())
    .fetch_one(conn)
    .await
    .unwrap()
}
