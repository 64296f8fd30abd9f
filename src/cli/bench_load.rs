//! `rssi-locator bench-load`: the service under load on loopback. For each
//! store and estimator it starts a fresh `rssi-locator serve` child, measures
//! `/healthz` as the ceiling of the HTTP stack, then flies that many
//! concurrent simulated UAVs (11-sample legs, sessions of up to 30 legs, a
//! new session when one stops) for a fixed time, and reports legs/s, the
//! latency of a leg post (p50, p99), errors, the legs the server shed (503,
//! posted again after a pause, as a ground station does), the mean solve time
//! the server measured and the server's RSS growth per session
//! (docs/PERFORMANCE.md). The server runs with its defaults except the
//! connection and per-tenant limits, raised because every UAV is one client
//! and one tenant here.
//! `batch_ml` runs once per `--grid-searches` entry, so the exhaustive grid
//! search and the coarse-to-fine one are measured through the same server
//! build in the same run. `--idle-sessions N` measures memory instead: N
//! sessions of exactly `--idle-legs` legs, then the RSS growth per session,
//! over all of them and over the second half alone.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use clap::ValueEnum;

use super::FlyEstimator;
use super::fly::FlightSpec;
use crate::client::{ApiClient, ClientError};
use crate::wire::{GridSearchDto, LegCreate, SampleDto, SessionStatusDto};
use rssi_core::geometry::Point3;

#[derive(Debug, Clone, clap::Args)]
pub struct BenchLoadArgs {
    /// Concurrent simulated UAVs of each run.
    #[arg(long, value_delimiter = ',', default_values_t = [100usize, 1000])]
    pub uavs: Vec<usize>,
    /// Stores to measure (`postgres` needs `--postgres-url`).
    #[arg(long, value_delimiter = ',', value_enum, default_values_t = [BenchStore::Memory, BenchStore::Sqlite])]
    pub stores: Vec<BenchStore>,
    /// PostgreSQL URL of the `postgres` store (its tables are the server's own).
    #[arg(long, env = "RSSI_LOCATOR_TEST_POSTGRES_URL")]
    pub postgres_url: Option<String>,
    /// Estimators to measure.
    #[arg(long, value_delimiter = ',', value_enum, default_values_t = [FlyEstimator::BatchMl, FlyEstimator::Progressive])]
    pub estimators: Vec<FlyEstimator>,
    /// Batch grid searches of the `batch_ml` sessions, one run each
    /// (`exhaustive`: the default search; other estimators run once).
    #[arg(long, value_delimiter = ',', value_enum, default_values_t = [BenchGridSearch::Exhaustive])]
    pub grid_searches: Vec<BenchGridSearch>,
    /// Seconds of leg load per run.
    #[arg(long, default_value_t = 10)]
    pub duration_s: u64,
    /// Seconds of `/healthz` load per run, before the legs.
    #[arg(long, default_value_t = 3)]
    pub healthz_s: u64,
    /// Seed of the simulated flights (`FlightSpec::trial`).
    #[arg(long, default_value_t = 2026)]
    pub seed: u64,
    /// The server binary [default: this executable].
    #[arg(long)]
    pub server: Option<PathBuf>,
    /// Directory of the SQLite files (one per run, deleted after it) [default: the system temp dir].
    #[arg(long)]
    pub work_dir: Option<PathBuf>,
    /// Also write the rows as CSV to this file.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Also plot legs/s against concurrent UAVs per store and estimator, as
    /// `<PLOT>.svg` and `<PLOT>.png`.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Instead of the timed load: fly this many sessions of exactly
    /// `--idle-legs` legs each (as many at once as the first `--uavs`
    /// value), then report the growth of the server's RSS per session,
    /// the sessions now idle (0: the timed load).
    #[arg(long, default_value_t = 0)]
    pub idle_sessions: usize,
    /// Legs of each session of `--idle-sessions`.
    #[arg(long, default_value_t = 30)]
    pub idle_legs: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum BenchStore {
    Memory,
    Sqlite,
    Postgres,
}

/// `solver.batch.grid_search` of the sessions a run creates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum BenchGridSearch {
    CoarseToFine,
    Exhaustive,
}

impl From<BenchGridSearch> for GridSearchDto {
    fn from(g: BenchGridSearch) -> Self {
        match g {
            BenchGridSearch::CoarseToFine => Self::CoarseToFine,
            BenchGridSearch::Exhaustive => Self::Exhaustive,
        }
    }
}

/// Per-request timeout of the load clients: a queued leg is slow, not lost.
const CLIENT_TIMEOUT: Duration = Duration::from_secs(120);
/// How long the server may take to answer its first `/healthz`.
const SERVER_START_TIMEOUT: Duration = Duration::from_secs(30);
/// Connections the server accepts at once, in all and from one address (every
/// simulated UAV connects from loopback): above the largest UAV count.
const SERVER_MAX_CONNECTIONS: &str = "8192";
/// The server's per-tenant limits, off: every simulated UAV is the one tenant
/// of an open server, and these limits share a server between teams, so
/// they would measure the limit instead of the service (`--rate-limit-per-s`
/// 0 is no limit; the solve share is above any solver count plus queue).
const SERVER_RATE_LIMIT_PER_S: &str = "0";
const SERVER_SOLVE_PER_TENANT: &str = "1000000";
/// Pause of a UAV before it posts again a leg the server shed (503: its
/// solve queue was full), as a ground station retries.
const SHED_RETRY_PAUSE: Duration = Duration::from_millis(100);
/// Shadowing σ of the simulated flights, dB.
const SIGMA_DB: f64 = 2.0;

/// One measured run.
#[derive(Debug, Clone)]
pub struct LoadRow {
    pub store: BenchStore,
    pub estimator: FlyEstimator,
    /// The batch grid search (`None`: not a `batch_ml` run, the default).
    pub grid_search: Option<BenchGridSearch>,
    pub uavs: usize,
    pub legs: usize,
    pub legs_per_s: f64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// Requests that failed for good (the UAV gave up the session).
    pub errors: u64,
    /// Leg posts and session creations the server shed (503) and the UAV
    /// sent again.
    pub shed: u64,
    pub sessions: u64,
    pub healthz_per_s: f64,
    /// Mean solve time of the legs, from the server's own metrics, ms.
    pub mean_solve_ms: Option<f64>,
    /// Growth of the server's resident memory over the legs, per session, KiB.
    pub rss_kib_per_session: Option<f64>,
}

/// The server child, killed when dropped.
struct Server {
    child: Child,
    base: String,
    _sqlite: Option<TempFile>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A SQLite file and its WAL, removed when dropped.
struct TempFile(PathBuf);

impl Drop for TempFile {
    fn drop(&mut self) {
        for suffix in ["", "-wal", "-shm"] {
            let mut p = self.0.clone().into_os_string();
            p.push(suffix);
            let _ = std::fs::remove_file(PathBuf::from(p));
        }
    }
}

/// A free loopback port (bound, read, released).
fn free_port() -> anyhow::Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0")?;
    Ok(l.local_addr()?.port())
}

async fn start_server(
    args: &BenchLoadArgs,
    store: BenchStore,
    run: &str,
) -> anyhow::Result<Server> {
    let exe = match &args.server {
        Some(p) => p.clone(),
        None => std::env::current_exe().context("cannot find this executable")?,
    };
    let (url, sqlite) = match store {
        BenchStore::Memory => ("memory:".to_owned(), None),
        BenchStore::Sqlite => {
            let dir = args.work_dir.clone().unwrap_or_else(std::env::temp_dir);
            let file = dir.join(format!(
                "rssi-locator-bench-{}-{run}.db",
                std::process::id()
            ));
            (format!("sqlite://{}", file.display()), Some(TempFile(file)))
        }
        BenchStore::Postgres => (
            args.postgres_url
                .clone()
                .context("the postgres store needs --postgres-url")?,
            None,
        ),
    };
    let port = free_port()?;
    let child = Command::new(exe)
        .args([
            "serve",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--database-url",
            &url,
            "--max-connections",
            SERVER_MAX_CONNECTIONS,
            "--max-connections-per-client",
            SERVER_MAX_CONNECTIONS,
            "--rate-limit-per-s",
            SERVER_RATE_LIMIT_PER_S,
            "--solve-per-tenant",
            SERVER_SOLVE_PER_TENANT,
            "--log",
            "error",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot start the server")?;
    let server = Server {
        child,
        base: format!("http://127.0.0.1:{port}"),
        _sqlite: sqlite,
    };
    let client = ApiClient::new(&server.base, Duration::from_secs(1))?;
    let started = Instant::now();
    while client.health().await.is_err() {
        anyhow::ensure!(
            started.elapsed() < SERVER_START_TIMEOUT,
            "the server did not answer /healthz within {SERVER_START_TIMEOUT:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Ok(server)
}

/// Resident memory of process `pid`, KiB (Linux `/proc`; `None` elsewhere).
fn rss_kib(pid: u32) -> Option<f64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
}

/// `q`-quantile of sorted latencies, ms.
fn quantile_ms(sorted: &[Duration], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i].as_secs_f64() * 1e3
}

/// `/healthz` from `concurrency` tasks for `duration`: requests per second.
async fn healthz_rate(base: &str, concurrency: usize, duration: Duration) -> anyhow::Result<f64> {
    let client = ApiClient::new(base, CLIENT_TIMEOUT)?;
    let done = Arc::new(AtomicU64::new(0));
    let started = Instant::now();
    let tasks: Vec<_> = (0..concurrency)
        .map(|_| {
            let (client, done) = (client.clone(), Arc::clone(&done));
            tokio::spawn(async move {
                while started.elapsed() < duration {
                    if client.health().await.is_ok() {
                        done.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
        })
        .collect();
    for t in tasks {
        t.await?;
    }
    Ok(done.load(Ordering::Relaxed) as f64 / started.elapsed().as_secs_f64())
}

/// What one UAV task measured.
#[derive(Default)]
struct UavTally {
    latencies: Vec<Duration>,
    errors: u64,
    shed: u64,
    sessions: u64,
    /// The first failure for good, for the report.
    first_error: Option<String>,
}

impl UavTally {
    fn failed(&mut self, e: &ClientError) {
        self.errors += 1;
        self.first_error.get_or_insert_with(|| e.to_string());
    }
}

/// One UAV: sessions of simulated legs, one after the other, until `deadline`.
async fn fly_uav(
    client: ApiClient,
    run: String,
    uav: usize,
    estimator: FlyEstimator,
    grid_search: Option<BenchGridSearch>,
    seed: u64,
    deadline: Instant,
) -> UavTally {
    let mut tally = UavTally::default();
    let mut trial = uav as u64 * 1000;
    while Instant::now() < deadline {
        trial += 1;
        let spec = bench_flight(seed, trial, estimator, &run, uav);
        let mut request = spec.session_request();
        if let Some(g) = grid_search {
            request.solver.batch.grid_search = g.into();
        }
        fly_session(&client, &spec, &request, &mut tally, deadline).await;
    }
    tally
}

/// The simulated flight of `trial`, with a UAV id unique to this process
/// and run: a PostgreSQL database keeps the sessions of earlier runs, some
/// still active.
fn bench_flight(
    seed: u64,
    trial: u64,
    estimator: FlyEstimator,
    run: &str,
    uav: usize,
) -> FlightSpec {
    let mut spec = FlightSpec::trial(seed, trial, estimator.into(), SIGMA_DB);
    spec.uav_id = format!("load-{}-{run}-{uav}-{trial}", std::process::id());
    spec
}

/// Create one session of `request` and fly its legs until it stops or
/// `deadline` passes; a create or leg the server sheds is sent again.
async fn fly_session(
    client: &ApiClient,
    spec: &FlightSpec,
    request: &crate::wire::SessionCreate,
    tally: &mut UavTally,
    deadline: Instant,
) {
    let session = loop {
        match client.create_session(request).await {
            Ok(session) => break session,
            Err(e) if e.is_transient() => {
                tally.shed += 1;
                if Instant::now() >= deadline {
                    return;
                }
                tokio::time::sleep(SHED_RETRY_PAUSE).await;
            }
            Err(e) => {
                tally.failed(&e);
                return;
            }
        }
    };
    tally.sessions += 1;
    let spacing = session.config.flight.sample_spacing_m;
    let mut world = spec.world();
    let mut at = Point3::new(session.start.x_m, session.start.y_m, session.start.z_m);
    let mut next = session.next_waypoint;
    let mut sequence = 1;
    while let Some(to) = next {
        if Instant::now() >= deadline {
            break;
        }
        let to = Point3::new(to.x_m, to.y_m, to.z_m);
        let samples = world.fly_leg(&at, &to, spacing);
        let body = LegCreate {
            sequence,
            samples: samples.iter().map(SampleDto::from).collect(),
        };
        // Timed from the first post: a shed leg's wait counts.
        let sent = Instant::now();
        let posted = loop {
            match client.post_leg(&session.id, &body).await {
                Err(e) if e.is_transient() && Instant::now() < deadline => {
                    tally.shed += 1;
                    tokio::time::sleep(SHED_RETRY_PAUSE).await;
                }
                other => break other,
            }
        };
        match posted {
            Ok(answer) => {
                tally.latencies.push(sent.elapsed());
                next = match answer.body.status {
                    SessionStatusDto::Active => answer.body.next_waypoint,
                    _ => None,
                };
                at = to;
                sequence += 1;
            }
            // Shed until the run ended: not a failure of the server.
            Err(e) if e.is_transient() => break,
            Err(e) => {
                tally.failed(&e);
                break;
            }
        }
    }
}

/// Mean of the server's `rssi_locator_solve_duration_seconds` over leg solves, ms.
async fn mean_solve_ms(base: &str) -> Option<f64> {
    let text = reqwest::get(format!("{base}/metrics"))
        .await
        .ok()?
        .text()
        .await
        .ok()?;
    let value = |name: &str| -> f64 {
        text.lines()
            .filter(|l| l.starts_with(name) && l.contains("kind=\"leg_"))
            .filter_map(|l| l.rsplit(' ').next()?.parse::<f64>().ok())
            .sum()
    };
    let sum = value("rssi_locator_solve_duration_seconds_sum");
    let count = value("rssi_locator_solve_duration_seconds_count");
    (count > 0.0).then(|| sum / count * 1e3)
}

async fn run_one(
    args: &BenchLoadArgs,
    store: BenchStore,
    estimator: FlyEstimator,
    grid_search: Option<BenchGridSearch>,
    uavs: usize,
) -> anyhow::Result<LoadRow> {
    let run = format!("{store:?}-{estimator:?}-{grid_search:?}-{uavs}")
        .to_lowercase()
        .replace(|c: char| !c.is_ascii_alphanumeric() && c != '-', "");
    let server = start_server(args, store, &run).await?;
    let healthz_per_s =
        healthz_rate(&server.base, uavs, Duration::from_secs(args.healthz_s)).await?;
    let rss_before = rss_kib(server.child.id());
    let client = ApiClient::new(&server.base, CLIENT_TIMEOUT)?;
    let started = Instant::now();
    let deadline = started + Duration::from_secs(args.duration_s);
    let tasks: Vec<_> = (0..uavs)
        .map(|uav| {
            tokio::spawn(fly_uav(
                client.clone(),
                run.clone(),
                uav,
                estimator,
                grid_search,
                args.seed,
                deadline,
            ))
        })
        .collect();
    let mut latencies = Vec::new();
    let (mut errors, mut shed, mut sessions) = (0, 0, 0);
    let mut first_error = None;
    for t in tasks {
        let tally = t.await?;
        latencies.extend(tally.latencies);
        errors += tally.errors;
        shed += tally.shed;
        sessions += tally.sessions;
        first_error = first_error.or(tally.first_error);
    }
    if let Some(e) = first_error {
        eprintln!("{run}: {errors} requests failed; the first: {e}");
    }
    let wall = started.elapsed();
    let rss_after = rss_kib(server.child.id());
    latencies.sort();
    Ok(LoadRow {
        store,
        estimator,
        grid_search,
        uavs,
        legs: latencies.len(),
        legs_per_s: latencies.len() as f64 / wall.as_secs_f64(),
        p50_ms: quantile_ms(&latencies, 0.5),
        p99_ms: quantile_ms(&latencies, 0.99),
        errors,
        shed,
        sessions,
        healthz_per_s,
        mean_solve_ms: mean_solve_ms(&server.base).await,
        rss_kib_per_session: match (rss_before, rss_after) {
            (Some(b), Some(a)) if sessions > 0 => Some((a - b) / sessions as f64),
            _ => None,
        },
    })
}

/// One `--idle-sessions` measurement.
#[derive(Debug, Clone)]
pub struct IdleRow {
    pub store: BenchStore,
    pub estimator: FlyEstimator,
    pub sessions: u64,
    pub legs: usize,
    pub errors: u64,
    pub rss_before_kib: Option<f64>,
    /// Sessions flown when the RSS was read halfway, and that reading.
    pub halfway: Option<(u64, Option<f64>)>,
    pub rss_after_kib: Option<f64>,
}

impl IdleRow {
    /// RSS growth over the whole run, per session.
    fn kib_per_session(&self) -> Option<f64> {
        match (self.rss_before_kib, self.rss_after_kib) {
            (Some(b), Some(a)) if self.sessions > 0 => Some((a - b) / self.sessions as f64),
            _ => None,
        }
    }

    /// RSS growth over the second half of the sessions, per session: what
    /// one more idle session costs, without what the process allocates
    /// once (pools, caches filling up to their bound, the allocator's high
    /// water mark of the first solves).
    fn marginal_kib_per_session(&self) -> Option<f64> {
        match (self.halfway, self.rss_after_kib) {
            (Some((flown, Some(h))), Some(a)) if self.sessions > flown => {
                Some((a - h) / (self.sessions - flown) as f64)
            }
            _ => None,
        }
    }
}

/// How long the idle sessions may take to fly, in all.
const IDLE_FLIGHT_TIMEOUT: Duration = Duration::from_secs(3600);

/// Fly `args.idle_sessions` sessions of exactly `args.idle_legs` legs,
/// `concurrency` at a time, on a fresh server, and read its RSS before the
/// first and after the last.
async fn idle_one(
    args: &BenchLoadArgs,
    store: BenchStore,
    estimator: FlyEstimator,
    concurrency: usize,
) -> anyhow::Result<IdleRow> {
    let run = format!("idle-{store:?}-{estimator:?}").to_lowercase();
    let server = start_server(args, store, &run).await?;
    let client = ApiClient::new(&server.base, CLIENT_TIMEOUT)?;
    let rss_before_kib = rss_kib(server.child.id());
    let deadline = Instant::now() + IDLE_FLIGHT_TIMEOUT;
    let next = Arc::new(AtomicU64::new(0));
    let done = Arc::new(AtomicU64::new(0));
    let halfway = Arc::new(std::sync::OnceLock::new());
    let pid = server.child.id();
    let total = args.idle_sessions as u64;
    let tasks: Vec<_> = (0..concurrency.max(1))
        .map(|uav| {
            let (client, next, run) = (client.clone(), Arc::clone(&next), run.clone());
            let (done, halfway) = (Arc::clone(&done), Arc::clone(&halfway));
            let (seed, legs) = (args.seed, args.idle_legs);
            tokio::spawn(async move {
                let mut tally = UavTally::default();
                loop {
                    let trial = next.fetch_add(1, Ordering::Relaxed);
                    if trial >= total {
                        break;
                    }
                    let spec = bench_flight(seed, trial + 1, estimator, &run, uav);
                    let mut request = spec.session_request();
                    request.termination.max_legs = legs;
                    request.termination.min_legs = Some(legs);
                    let before = tally.sessions;
                    fly_session(&client, &spec, &request, &mut tally, deadline).await;
                    // Counted when flown: a refused create adds nothing to the RSS.
                    let flown = tally.sessions > before;
                    if flown && done.fetch_add(1, Ordering::Relaxed) + 1 == total / 2 {
                        let _ = halfway.set((total / 2, rss_kib(pid)));
                    }
                }
                tally
            })
        })
        .collect();
    let (mut sessions, mut legs, mut errors) = (0, 0, 0);
    let mut first_error = None;
    for t in tasks {
        let tally = t.await?;
        sessions += tally.sessions;
        legs += tally.latencies.len();
        errors += tally.errors;
        first_error = first_error.or(tally.first_error);
    }
    if let Some(e) = first_error {
        eprintln!("{run}: {errors} requests failed; the first: {e}");
    }
    Ok(IdleRow {
        store,
        estimator,
        sessions,
        legs,
        errors,
        rss_before_kib,
        halfway: halfway.get().copied(),
        rss_after_kib: rss_kib(pid),
    })
}

/// Every `--idle-sessions` combination, as a Markdown table.
fn run_idle(args: &BenchLoadArgs, runtime: &tokio::runtime::Runtime) -> anyhow::Result<()> {
    let concurrency = args.uavs.first().copied().unwrap_or(1);
    println!(
        "| store | estimator | sessions | legs per session | errors | RSS before MiB | RSS after MiB | RSS KiB per idle session | second half: KiB per idle session |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let mib = |kib: Option<f64>| optional(kib.map(|k| k / 1024.0), 1);
    for &store in &args.stores {
        for &estimator in &args.estimators {
            let r = runtime.block_on(idle_one(args, store, estimator, concurrency))?;
            let per_session = if r.sessions > 0 {
                r.legs as f64 / r.sessions as f64
            } else {
                0.0
            };
            println!(
                "| {} | {} | {} | {per_session:.1} | {} | {} | {} | {} | {} |",
                name(&r.store),
                name(&r.estimator),
                r.sessions,
                r.errors,
                mib(r.rss_before_kib),
                mib(r.rss_after_kib),
                optional(r.kib_per_session(), 1),
                optional(r.marginal_kib_per_session(), 1),
            );
        }
    }
    Ok(())
}

fn name<T: ValueEnum>(v: &T) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_owned())
        .unwrap_or_default()
}

fn optional(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.digits$}"))
}

/// The cells of one row, in the CSV header's order: rounded for the
/// Markdown table, or with more digits for the CSV (`precise`).
fn row_cells(r: &LoadRow, precise: bool) -> [String; 14] {
    let (rate_digits, latency_digits, solve_digits) = if precise { (1, 3, 4) } else { (0, 2, 3) };
    [
        name(&r.store),
        name(&r.estimator),
        r.grid_search.as_ref().map_or_else(|| "-".to_owned(), name),
        r.uavs.to_string(),
        r.legs.to_string(),
        format!("{:.rate_digits$}", r.legs_per_s),
        format!("{:.latency_digits$}", r.p50_ms),
        format!("{:.latency_digits$}", r.p99_ms),
        r.errors.to_string(),
        r.shed.to_string(),
        r.sessions.to_string(),
        optional(r.mean_solve_ms, solve_digits),
        format!("{:.0}", r.healthz_per_s),
        optional(r.rss_kib_per_session, 1),
    ]
}

/// Run every combination and print a Markdown table (and the CSV when asked).
pub fn run(args: &BenchLoadArgs) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    if args.idle_sessions > 0 {
        return run_idle(args, &runtime);
    }
    println!(
        "| store | estimator | grid search | UAVs | legs | legs/s | p50 ms | p99 ms | errors | shed | sessions | mean solve ms | /healthz req/s | RSS KiB/session |"
    );
    println!(
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    let mut csv = String::from(
        "store,estimator,grid_search,uavs,legs,legs_per_s,p50_ms,p99_ms,errors,shed,sessions,mean_solve_ms,healthz_per_s,rss_kib_per_session\n",
    );
    let mut rows = Vec::new();
    for &store in &args.stores {
        for &estimator in &args.estimators {
            let searches: Vec<Option<BenchGridSearch>> = if estimator == FlyEstimator::BatchMl {
                args.grid_searches.iter().copied().map(Some).collect()
            } else {
                vec![None]
            };
            for (grid_search, &uavs) in searches
                .iter()
                .flat_map(|g| args.uavs.iter().map(move |u| (*g, u)))
            {
                let r = runtime.block_on(run_one(args, store, estimator, grid_search, uavs))?;
                println!("| {} |", row_cells(&r, false).join(" | "));
                csv.push_str(&row_cells(&r, true).join(","));
                csv.push('\n');
                rows.push(r);
            }
        }
    }
    if let Some(path) = &args.csv {
        std::fs::write(path, csv).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(stem) = &args.plot {
        plot(stem, &rows)?;
    }
    Ok(())
}

/// Legs/s against concurrent UAVs, one line per store and estimator.
fn plot(stem: &std::path::Path, rows: &[LoadRow]) -> anyhow::Result<()> {
    let mut series: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in rows {
        let label = match &r.grid_search {
            Some(g) => format!("{} {} {}", name(&r.store), name(&r.estimator), name(g)),
            None => format!("{} {}", name(&r.store), name(&r.estimator)),
        };
        let point = (r.uavs as f64, r.legs_per_s);
        match series.iter_mut().find(|(l, _)| *l == label) {
            Some((_, points)) => points.push(point),
            None => series.push((label, vec![point])),
        }
    }
    for (_, points) in &mut series {
        points.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    crate::experiments::plot::line_chart(
        stem,
        "Leg ingestion under load (loopback, one server)",
        "concurrent UAVs",
        "legs/s",
        &series,
        None,
    )?;
    Ok(())
}
