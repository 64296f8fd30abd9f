//! One file to back up: after a clean stop (SIGTERM, nothing killed) the
//! `.db` file alone holds every session, its WAL checkpointed away; `backup
//! --to` copies a running server's store consistently, never over an
//! existing file; and a second server on the same file fails at start.

use std::process::Command;
use std::time::Duration;

use rssi_locator::storage::{SessionId, SessionStore, SqliteStore};

use crate::support::{BIN, Flight, Server, TempDir, http, run_tag, spec};

/// Sessions flown before the stop or the backup.
const SESSIONS: u64 = 6;
/// Legs acknowledged per session (the sessions stay active: a budget of 8).
const LEGS_PER_SESSION: usize = 2;
const MAX_LEGS: u32 = 8;
/// How long a clean stop may take (the drain is idle: no request in flight).
const STOP_LIMIT: Duration = Duration::from_secs(20);

/// Fly `SESSIONS` sessions of `LEGS_PER_SESSION` acknowledged legs each;
/// returns their ids.
async fn fly_sessions(base: &str, tag: &str) -> Vec<String> {
    let http = http();
    let mut ids = Vec::new();
    for trial in 0..SESSIONS {
        let uav = format!("{tag}-{}-{trial}", run_tag());
        let mut flight = Flight::create(&http, base, spec(&uav, trial, MAX_LEGS)).await;
        for _ in 0..LEGS_PER_SESSION {
            let leg = flight.next_leg().unwrap();
            flight.post_until_acknowledged(&http, base, &leg).await;
        }
        ids.push(flight.session_id.clone());
    }
    ids
}

/// Every one of `ids` is in the SQLite file `file` with its legs.
async fn assert_holds_every_session(file: &std::path::Path, ids: &[String]) {
    let store = SqliteStore::connect(&format!("sqlite://{}", file.display()))
        .await
        .unwrap();
    for id in ids {
        let record = store
            .get(&SessionId::parse(id).unwrap())
            .await
            .unwrap()
            .unwrap_or_else(|| panic!("session {id} is not in {}", file.display()));
        assert_eq!(record.legs.len(), LEGS_PER_SESSION, "legs of {id}");
    }
}

fn wal_of(db: &std::path::Path) -> std::path::PathBuf {
    let mut wal = db.as_os_str().to_owned();
    wal.push("-wal");
    wal.into()
}

fn file_len(path: &std::path::Path) -> u64 {
    std::fs::metadata(path).map_or(0, |m| m.len())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_clean_stop_leaves_every_session_in_the_db_file_alone() {
    let dir = TempDir::new("clean-stop");
    let db = dir.0.join("rssi-locator.db");
    let server = Server::start(&dir.sqlite_url());
    let ids = fly_sessions(&server.base, "stop").await;
    let wal_before = file_len(&wal_of(&db));
    assert!(
        wal_before > 0,
        "the sessions were committed to the WAL, not yet to the .db file"
    );

    let status = tokio::task::spawn_blocking(move || server.terminate(STOP_LIMIT))
        .await
        .unwrap();
    assert_eq!(status.code(), Some(0), "serve exits 0 on SIGTERM");
    let wal_after = file_len(&wal_of(&db));
    println!(
        "clean stop: WAL {wal_before} bytes before SIGTERM, {wal_after} after; .db {} bytes",
        file_len(&db)
    );
    assert_eq!(wal_after, 0, "the WAL is checkpointed into the .db file");

    // Only the .db file, copied elsewhere, holds every session.
    let elsewhere = TempDir::new("clean-stop-copy");
    let copy = elsewhere.0.join("copy.db");
    std::fs::copy(&db, &copy).unwrap();
    assert_holds_every_session(&copy, &ids).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn backup_copies_a_running_servers_store_and_never_overwrites() {
    let dir = TempDir::new("backup");
    let url = dir.sqlite_url();
    let server = Server::start(&url);
    let ids = fly_sessions(&server.base, "backup").await;

    let target = TempDir::new("backup-target");
    let copy = target.0.join("backup.db");
    let started = std::time::Instant::now();
    let out = Command::new(BIN)
        .args(["backup", "--to"])
        .arg(&copy)
        .args(["--database-url", &url])
        .output()
        .unwrap();
    let elapsed = started.elapsed();
    assert!(
        out.status.success(),
        "backup failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    println!(
        "backup of a running server: {} bytes in {elapsed:?}: {}",
        file_len(&copy),
        String::from_utf8_lossy(&out.stdout).trim()
    );
    assert!(
        !wal_of(&copy).exists(),
        "the copy is one self-contained file"
    );
    // The server goes on serving while and after the copy is taken.
    let (status, _) =
        crate::support::get_json(&http(), &format!("{}/v1/sessions/{}", server.base, ids[0])).await;
    assert_eq!(status, reqwest::StatusCode::OK);
    assert_holds_every_session(&copy, &ids).await;

    // An existing file is never overwritten.
    let size = file_len(&copy);
    let again = Command::new(BIN)
        .args(["backup", "--to"])
        .arg(&copy)
        .args(["--database-url", &url])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert_eq!(again.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("refusing to overwrite"), "{stderr}");
    assert_eq!(file_len(&copy), size);

    // PostgreSQL is backed up by pg_dump: the advice, exit 1, nothing written.
    let pg_target = target.0.join("pg.dump");
    let pg = Command::new(BIN)
        .args(["backup", "--to"])
        .arg(&pg_target)
        .args([
            "--database-url",
            "postgres://rssi:secret@db.invalid:5432/rssi",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&pg.stderr);
    assert_eq!(pg.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("pg_dump --format=custom"), "{stderr}");
    assert!(
        !stderr.contains("secret"),
        "the password is redacted: {stderr}"
    );
    assert!(!pg_target.exists());
}

#[test]
fn a_second_server_on_the_same_sqlite_file_fails_at_start() {
    let dir = TempDir::new("lock");
    let url = dir.sqlite_url();
    let first = Server::start(&url);
    let second = Command::new(BIN)
        .args(["serve", "--listen", "127.0.0.1:0", "--database-url", &url])
        .env_remove("RSSI_LOCATOR_LISTEN")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("is in use by another rssi-locator process")
            && stderr.contains(&format!("pid {}", first.child.id())),
        "{stderr}"
    );
    // The first server still serves; once it has stopped, the file is free.
    let health = Command::new(BIN)
        .args(["healthcheck", "--url", &format!("{}/readyz", first.base)])
        .status()
        .unwrap();
    assert!(health.success());
    assert_eq!(first.terminate(STOP_LIMIT).code(), Some(0));
    let again = Server::start(&url);
    assert_eq!(again.terminate(STOP_LIMIT).code(), Some(0));
}
