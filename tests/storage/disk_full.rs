//! A really full disk under the SQLite file: a small tmpfs mounted by the
//! test (root only; skipped with the reason printed elsewhere), filled to the
//! last byte while sessions and legs keep coming. Every 201/200 must be
//! readable afterwards, and after a clean restart (0 false acknowledgements);
//! every failure must be `503 storage_unavailable` with `Retry-After`, never
//! a 500; `/readyz` must say 503 while the disk is full; and once space is
//! freed the same server takes sessions and legs again, without a restart.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use rssi_locator::storage::{SessionId, SessionStore, SqliteStore};
use rssi_locator::wire::SessionView;

use crate::support::{Flight, Server, TempDir, http, run_tag, spec};

/// Size of the tmpfs: room for the database, its WAL and a few sessions.
const TMPFS_SIZE: &str = "3m";
/// Sessions created before the disk is filled (they must survive it).
const SESSIONS_BEFORE: u64 = 2;
/// Sessions attempted while the disk is full, and legs attempted in each.
const SESSIONS_WHILE_FULL: u64 = 12;
const LEGS_PER_SESSION: usize = 3;
/// Sessions flown after the space is freed (all must be acknowledged).
const SESSIONS_AFTER: u64 = 3;
const MAX_LEGS: u32 = 8;
/// How long `/readyz` may take to turn 200 again once space is free.
const RECOVERY_LIMIT: Duration = Duration::from_secs(15);
const STOP_LIMIT: Duration = Duration::from_secs(20);
/// Fill-and-free rounds on one server (the reported bug got worse with each).
const ROUNDS: usize = 3;

/// A tmpfs mounted on a fresh temporary directory, unmounted on drop.
struct Tmpfs {
    dir: TempDir,
}

impl Tmpfs {
    /// `Err(reason)` when this process cannot mount one.
    fn mount(size: &str) -> Result<Self, String> {
        let uid = Command::new("id")
            .arg("-u")
            .output()
            .map_err(|e| format!("cannot run id -u: {e}"))?;
        if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
            return Err("not running as root, cannot mount a tmpfs".to_owned());
        }
        let dir = TempDir::new("disk-full");
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(&dir.0)
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if !out.status.success() {
            return Err(format!(
                "mount -t tmpfs failed: {}",
                String::from_utf8_lossy(&out.stderr).trim()
            ));
        }
        Ok(Self { dir })
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir.0).status();
    }
}

/// Write `path` until the file system refuses another byte; returns the bytes written.
fn fill(path: &Path) -> u64 {
    let mut file = std::fs::File::create(path).unwrap();
    let block = vec![0xa5_u8; 4096];
    let mut written = 0;
    loop {
        match file.write(&block) {
            Ok(0) | Err(_) => break,
            Ok(n) => written += n as u64,
        }
    }
    // The last partial page: byte by byte.
    while let Ok(1) = file.write(&block[..1]) {
        written += 1;
    }
    let _ = file.sync_all();
    written
}

/// What the server answered during the run.
#[derive(Default, Debug)]
struct Tally {
    /// Acknowledged sessions and the number of legs acknowledged in each.
    acknowledged: Vec<(String, usize)>,
    refused_creates: usize,
    refused_legs: usize,
    /// Any other answer to a create or a leg (a 500, a 409, ...): must stay empty.
    unexpected: Vec<String>,
}

/// A 503 must be `storage_unavailable` with `Retry-After`; anything else is unexpected.
fn check_refusal(status: StatusCode, retry_after: Option<&str>, body: &str, tally: &mut Tally) {
    let is_storage = status == StatusCode::SERVICE_UNAVAILABLE
        && retry_after.is_some()
        && serde_json::from_str::<serde_json::Value>(body)
            .is_ok_and(|p| p["code"] == "storage_unavailable");
    if !is_storage {
        tally
            .unexpected
            .push(format!("{status} (Retry-After {retry_after:?}): {body}"));
    }
}

/// The status, `Retry-After` and body of a response.
async fn answer(r: reqwest::Response) -> (StatusCode, Option<String>, String) {
    let status = r.status();
    let retry_after = r
        .headers()
        .get("retry-after")
        .and_then(|v| v.to_str().ok())
        .map(str::to_owned);
    (status, retry_after, r.text().await.unwrap())
}

/// Try `count` sessions; returns the flights of those acknowledged (with no legs yet).
async fn create(base: &str, tag: &str, count: u64, tally: &mut Tally) -> Vec<Flight> {
    let http = http();
    let mut flights = Vec::new();
    for trial in 0..count {
        let spec = spec(&format!("{tag}-{}-{trial}", run_tag()), trial, MAX_LEGS);
        let r = http
            .post(format!("{base}/v1/sessions"))
            .json(&spec.session_request())
            .send()
            .await
            .unwrap();
        let (status, retry_after, body) = answer(r).await;
        if status == StatusCode::CREATED {
            let view: SessionView = serde_json::from_str(&body).unwrap();
            flights.push(Flight::from_session(spec, view));
        } else {
            tally.refused_creates += 1;
            check_refusal(status, retry_after.as_deref(), &body, tally);
        }
    }
    flights
}

/// Post up to `legs` legs of each flight, a flight stopping at its first
/// refusal; records every flight as acknowledged with its acknowledged legs.
async fn fly(base: &str, flights: &mut [Flight], legs: usize, tally: &mut Tally) {
    let http = http();
    for flight in flights {
        let mut acknowledged = flight.answers.len();
        for _ in 0..legs {
            let leg = flight.next_leg().unwrap();
            let r = http
                .post(format!("{base}/v1/sessions/{}/legs", flight.session_id))
                .json(&leg)
                .send()
                .await
                .unwrap();
            let (status, retry_after, body) = answer(r).await;
            if status == StatusCode::CREATED {
                flight.acknowledge(serde_json::from_str(&body).unwrap());
                acknowledged += 1;
            } else {
                tally.refused_legs += 1;
                check_refusal(status, retry_after.as_deref(), &body, tally);
                break;
            }
        }
        match tally
            .acknowledged
            .iter_mut()
            .find(|(id, _)| *id == flight.session_id)
        {
            Some(entry) => entry.1 = acknowledged,
            None => tally
                .acknowledged
                .push((flight.session_id.clone(), acknowledged)),
        }
    }
}

async fn ready(base: &str) -> StatusCode {
    http()
        .get(format!("{base}/readyz"))
        .send()
        .await
        .unwrap()
        .status()
}

/// Acknowledged sessions (or legs) missing from `store`: each a false acknowledgement.
async fn false_acknowledgements(store: &dyn SessionStore, tally: &Tally) -> Vec<String> {
    let mut missing = Vec::new();
    for (id, legs) in &tally.acknowledged {
        match store.get(&SessionId::parse(id).unwrap()).await.unwrap() {
            None => missing.push(format!("session {id}")),
            Some(record) if record.legs.len() < *legs => missing.push(format!(
                "session {id}: {} of {legs} acknowledged legs",
                record.legs.len()
            )),
            Some(_) => {}
        }
    }
    missing
}

/// Over HTTP: every acknowledged session and leg reads back.
async fn unreadable_over_http(base: &str, tally: &Tally) -> Vec<String> {
    let http = http();
    let mut missing = Vec::new();
    for (id, legs) in &tally.acknowledged {
        for sequence in 1..=*legs {
            let r = http
                .get(format!("{base}/v1/sessions/{id}/legs/{sequence}"))
                .send()
                .await
                .unwrap();
            if r.status() != StatusCode::OK {
                missing.push(format!("{id} leg {sequence}: {}", r.status()));
            }
        }
    }
    missing
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_never_acknowledges_a_lost_write_and_recovers_without_restart() {
    let tmpfs = match Tmpfs::mount(TMPFS_SIZE) {
        Ok(t) => t,
        Err(reason) => {
            println!("SKIPPED disk-full test: {reason} (CI runs it as root)");
            return;
        }
    };
    let db: PathBuf = tmpfs.dir.0.join("rssi-locator.db");
    let url = format!("sqlite://{}", db.display());
    let server = Server::start(&url);
    let filler = tmpfs.dir.0.join("filler");
    let mut tally = Tally::default();
    let mut refused_so_far = 0;
    for round in 0..ROUNDS {
        let tag = format!("r{round}");
        let mut before = create(
            &server.base,
            &format!("{tag}-before"),
            SESSIONS_BEFORE,
            &mut tally,
        )
        .await;
        fly(&server.base, &mut before, 1, &mut tally).await;
        assert!(tally.unexpected.is_empty(), "{:#?}", tally.unexpected);
        let refused_before = tally.refused_creates + tally.refused_legs;
        assert_eq!(
            refused_before, refused_so_far,
            "nothing refused with space free"
        );

        let filled = fill(&filler);
        // While full: more legs of the sessions that exist, and new sessions with legs.
        fly(&server.base, &mut before, LEGS_PER_SESSION, &mut tally).await;
        let mut new = create(
            &server.base,
            &format!("{tag}-full"),
            SESSIONS_WHILE_FULL,
            &mut tally,
        )
        .await;
        fly(&server.base, &mut new, LEGS_PER_SESSION, &mut tally).await;
        let refused = tally.refused_creates + tally.refused_legs - refused_before;
        refused_so_far = tally.refused_creates + tally.refused_legs;
        let ready_while_full = ready(&server.base).await;
        let unreadable_while_full = unreadable_over_http(&server.base, &tally).await;

        // Space again: the same process recovers by itself.
        std::fs::remove_file(&filler).unwrap();
        let freed = Instant::now();
        while ready(&server.base).await != StatusCode::OK {
            assert!(
                freed.elapsed() < RECOVERY_LIMIT,
                "/readyz not 200 within {RECOVERY_LIMIT:?} of freeing space"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let recovered_after = freed.elapsed();
        let mut after = Tally::default();
        let mut flights = create(
            &server.base,
            &format!("{tag}-after"),
            SESSIONS_AFTER,
            &mut after,
        )
        .await;
        fly(&server.base, &mut flights, LEGS_PER_SESSION, &mut after).await;
        let unreadable_after = unreadable_over_http(&server.base, &tally).await;

        println!(
            "disk-full round {round} ({TMPFS_SIZE} tmpfs, filler {filled} bytes): so far {} sessions with {} legs acknowledged; \
             {refused} writes refused while full, /readyz {ready_while_full} while full, \
             200 again {recovered_after:?} after freeing; afterwards {} of {SESSIONS_AFTER} sessions with {} legs acknowledged",
            tally.acknowledged.len(),
            tally.acknowledged.iter().map(|(_, l)| l).sum::<usize>(),
            after.acknowledged.len(),
            after.acknowledged.iter().map(|(_, l)| l).sum::<usize>(),
        );
        assert!(tally.unexpected.is_empty(), "{:#?}", tally.unexpected);
        assert!(
            refused > 0,
            "the disk was never full enough to refuse a write: the test tested nothing"
        );
        assert_eq!(
            ready_while_full,
            StatusCode::SERVICE_UNAVAILABLE,
            "/readyz while the store fails"
        );
        assert!(
            unreadable_while_full.is_empty(),
            "{unreadable_while_full:#?}"
        );
        assert!(unreadable_after.is_empty(), "{unreadable_after:#?}");
        assert!(after.unexpected.is_empty(), "{:#?}", after.unexpected);
        assert_eq!(
            after
                .acknowledged
                .iter()
                .filter(|(_, legs)| *legs == LEGS_PER_SESSION)
                .count() as u64,
            SESSIONS_AFTER,
            "after recovery every session and leg is acknowledged: {after:?}"
        );
        tally.acknowledged.extend(after.acknowledged);
    }

    // Durable, not just cached: after a clean stop, the file itself.
    assert_eq!(server.terminate(STOP_LIMIT).code(), Some(0));
    let store = SqliteStore::connect(&url).await.unwrap();
    let lost = false_acknowledgements(&store, &tally).await;
    store.close().await.unwrap();
    drop(store);
    println!(
        "disk full: {ROUNDS} rounds, {} sessions and {} legs acknowledged, {} creates and {} legs refused, {} false acknowledgements",
        tally.acknowledged.len(),
        tally.acknowledged.iter().map(|(_, l)| l).sum::<usize>(),
        tally.refused_creates,
        tally.refused_legs,
        lost.len()
    );
    assert!(lost.is_empty(), "false acknowledgements: {lost:#?}");
}
