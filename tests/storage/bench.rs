//! Leg-ingestion throughput and latency per engine, and storage size per
//! session (docs/PERFORMANCE.md, "Storage"). `#[ignore]`d: it measures, it
//! does not check. Run it with
//!
//!   cargo test --release --test storage bench -- --ignored --nocapture
//!
//! (PostgreSQL too: `.ci/with-postgres.sh cargo test --release --test storage bench -- --ignored --nocapture`).
//! Sessions use the `weighted_centroid` estimator, whose solve takes
//! microseconds, so that the figures are the HTTP + storage path of a leg,
//! not the batch solve (docs/PERFORMANCE.md, "Numerical core").

use std::time::{Duration, Instant};

use rssi_locator::cli::fly::FlightSpec;
use rssi_locator::wire::EstimatorDto;
use sqlx::Connection as _;

use crate::support::{Flight, Server, TempDir, http, post_leg, run_tag};

const CLIENTS: u64 = 4;
const SESSIONS_PER_CLIENT: u64 = 5;
const LEGS_PER_SESSION: u32 = 30;

fn spec(uav: String, trial: u64) -> FlightSpec {
    let mut spec = FlightSpec::trial(2026, trial, EstimatorDto::WeightedCentroid, 2.0);
    spec.uav_id = uav;
    spec.max_legs = LEGS_PER_SESSION;
    spec
}

/// Fly `CLIENTS` concurrent clients, each `SESSIONS_PER_CLIENT` sessions of
/// up to `LEGS_PER_SESSION` legs; returns every leg post's latency and the wall time.
async fn load(base: &str) -> (Vec<Duration>, Duration, u64) {
    let started = Instant::now();
    let tasks: Vec<_> = (0..CLIENTS)
        .map(|c| {
            let base = base.to_owned();
            tokio::spawn(async move {
                let http = http();
                let mut latencies = Vec::new();
                for s in 0..SESSIONS_PER_CLIENT {
                    let trial = 1000 + c * SESSIONS_PER_CLIENT + s;
                    let uav = format!("bench-{c}-{s}-{}", run_tag());
                    let mut flight = Flight::create(&http, &base, spec(uav, trial)).await;
                    while let Some(leg) = flight.next_leg() {
                        let t = Instant::now();
                        let (status, body) = post_leg(&http, &base, &flight.session_id, &leg)
                            .await
                            .unwrap();
                        latencies.push(t.elapsed());
                        assert_eq!(status, 201, "{body}");
                        flight.acknowledge(body);
                    }
                }
                latencies
            })
        })
        .collect();
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    (all, started.elapsed(), CLIENTS * SESSIONS_PER_CLIENT)
}

fn report(engine: &str, latencies: &mut [Duration], wall: Duration, bytes: Option<f64>) {
    latencies.sort();
    let q =
        |p: f64| latencies[((latencies.len() - 1) as f64 * p).round() as usize].as_secs_f64() * 1e3;
    let size = bytes.map_or_else(|| "-".to_owned(), |b| format!("{:.0} KiB", b / 1024.0));
    println!(
        "| {engine} | {} | {:.0} legs/s | {:.2} ms | {:.2} ms | {:.2} ms | {size} |",
        latencies.len(),
        latencies.len() as f64 / wall.as_secs_f64(),
        q(0.5),
        q(0.99),
        latencies.last().unwrap().as_secs_f64() * 1e3,
    );
}

/// Bytes of both tables with their indexes and TOAST.
async fn pg_size(conn: &mut sqlx::PgConnection) -> i64 {
    sqlx::query_scalar::<_, i64>(
        "SELECT (pg_total_relation_size('sessions') + pg_total_relation_size('legs'))::BIGINT",
    )
    .fetch_one(conn)
    .await
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "a measurement for docs/PERFORMANCE.md, not a check"]
async fn bench_leg_ingestion_per_engine() {
    println!(
        "| engine | legs | throughput | p50 | p99 | max | storage per {LEGS_PER_SESSION}-leg session |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    {
        let server = Server::start("memory:");
        let (mut l, wall, _) = load(&server.base).await;
        report("memory", &mut l, wall, None);
    }
    {
        let dir = TempDir::new("bench");
        let url = dir.sqlite_url();
        let server = Server::start(&url);
        let (mut l, wall, n) = load(&server.base).await;
        drop(server);
        // Checkpoint the WAL into the file, then measure the file.
        let mut conn = sqlx::SqliteConnection::connect(&url).await.unwrap();
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)")
            .execute(&mut conn)
            .await
            .unwrap();
        conn.close().await.unwrap();
        let file = std::fs::metadata(dir.0.join("rssi-locator.db"))
            .unwrap()
            .len();
        report(
            "sqlite (WAL, synchronous=FULL)",
            &mut l,
            wall,
            Some(file as f64 / n as f64),
        );
    }
    if let Ok(url) = std::env::var("RSSI_LOCATOR_TEST_POSTGRES_URL") {
        let mut conn = sqlx::PgConnection::connect(&url).await.unwrap();
        // The server migrates at start: measure the tables after that.
        let server = Server::start(&url);
        let before = pg_size(&mut conn).await;
        let (mut l, wall, n) = load(&server.base).await;
        drop(server);
        sqlx::query("VACUUM (ANALYZE) sessions")
            .execute(&mut conn)
            .await
            .unwrap();
        let after = pg_size(&mut conn).await;
        report(
            "postgres",
            &mut l,
            wall,
            Some((after - before) as f64 / n as f64),
        );
    } else {
        println!("(PostgreSQL not measured: RSSI_LOCATOR_TEST_POSTGRES_URL is not set)");
    }
}
