//! The `rssi-locator` command line: `serve`, `keys`, `backup`, `fly`, `replay`, `experiment`, `openapi`, `healthcheck`, `bench-load`.
//! Every flag can also be set by the `RSSI_LOCATOR_*` variable named in its help.

pub mod bench_load;
pub mod fly;
pub mod keys;
pub mod replay;

use std::future::Future;
use std::io::IsTerminal as _;
use std::net::SocketAddr;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};

use crate::client::ApiClient;
use crate::http::{self, AppState};
use crate::service::{self, ServiceConfig};
use crate::storage::DatabaseUrl;
use crate::wire::{EstimatorDto, SessionStatusDto};
use fly::{FlightSpec, RetryPolicy};
use rssi_core::geometry::Point3;

#[derive(Debug, Parser)]
#[command(
    name = "rssi-locator",
    version,
    about = "Localise a radio interference source from UAV RSSI samples, over HTTP."
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the HTTP service.
    Serve(ServeArgs),
    /// Manage the API keys in the session store: create, list, revoke.
    Keys(keys::KeysArgs),
    /// Copy the SQLite session store, consistently, while servers may be using it
    /// (for PostgreSQL: prints the `pg_dump` command to use and exits 1).
    Backup(BackupArgs),
    /// Fly a simulated UAV against a running server and report the final error.
    Fly(FlyArgs),
    /// Replay a session export offline and check every leg against the recording
    /// (exit 1 on a difference).
    Replay(replay::ReplayArgs),
    /// Print the OpenAPI document.
    Openapi,
    /// GET the health endpoint; exit 0 when it answers 200 (for container health checks).
    Healthcheck(HealthcheckArgs),
    /// Run a Monte Carlo experiment of the paper's evaluation (CSV tables, SVG/PNG figures).
    Experiment(crate::experiments::args::ExperimentArgs),
    /// Load-test a fresh server per store and estimator on loopback: concurrent
    /// simulated UAVs, legs/s, latency, errors, RSS per session, /healthz ceiling.
    BenchLoad(bench_load::BenchLoadArgs),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    Plain,
    Json,
}

#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// Address and port to listen on. Without API keys in the store the
    /// server starts only on a loopback address (or with --insecure-no-auth).
    #[arg(long, env = "RSSI_LOCATOR_LISTEN", default_value = "127.0.0.1:8080")]
    pub listen: SocketAddr,
    /// Serve on a non-loopback address without API keys: anyone who reaches
    /// the port can read and change every session. Only behind a trusted proxy.
    /// (The variable takes `true`/`false`, `1`/`0`, `yes`/`no`, `on`/`off`.)
    #[arg(long, env = "RSSI_LOCATOR_INSECURE_NO_AUTH", default_value_t = false,
          value_parser = clap::builder::BoolishValueParser::new())]
    pub insecure_no_auth: bool,
    /// Origin allowed to call the API from a browser (CORS), e.g.
    /// `https://ops.example.com`; repeat for more (comma-separated in the
    /// variable) [default: none, no CORS headers].
    #[arg(long = "cors-origin", env = "RSSI_LOCATOR_CORS_ORIGINS", value_delimiter = ',',
          value_parser = parse_cors_origin)]
    pub cors_origins: Vec<String>,
    /// Requests per second one tenant may send (sustained); 0: no limit.
    #[arg(long, env = "RSSI_LOCATOR_RATE_LIMIT_PER_S", default_value_t = crate::auth::DEFAULT_RATE_LIMIT_PER_S)]
    pub rate_limit_per_s: u32,
    /// Requests one tenant may send at once beyond its sustained rate.
    #[arg(long, env = "RSSI_LOCATOR_RATE_LIMIT_BURST", default_value_t = crate::auth::DEFAULT_RATE_LIMIT_BURST)]
    pub rate_limit_burst: u32,
    /// Samples one leg may hold (422 `too_many_samples` beyond).
    #[arg(long, env = "RSSI_LOCATOR_MAX_SAMPLES_PER_LEG", default_value_t = service::DEFAULT_MAX_SAMPLES_PER_LEG as u64,
          value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub max_samples_per_leg: u64,
    /// Samples all legs of one session may hold together, imports included
    /// (422 `too_many_samples` beyond).
    #[arg(long, env = "RSSI_LOCATOR_MAX_SAMPLES_PER_SESSION", default_value_t = service::DEFAULT_MAX_SAMPLES_PER_SESSION as u64,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_samples_per_session: u64,
    /// Legs a session may ask for (`termination.max_legs`; 422 `invalid_config` beyond).
    #[arg(long, env = "RSSI_LOCATOR_MAX_LEGS_PER_SESSION", default_value_t = service::DEFAULT_MAX_LEGS_PER_SESSION as u64,
          value_parser = clap::value_parser!(u64).range(1..=10_000))]
    pub max_legs_per_session: u64,
    /// Sessions one tenant may hold, finished ones included (409 `quota_exceeded` beyond).
    #[arg(long, env = "RSSI_LOCATOR_MAX_SESSIONS_PER_TENANT", default_value_t = service::DEFAULT_MAX_SESSIONS_PER_TENANT as u64,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_sessions_per_tenant: u64,
    /// Solves that may wait for a free solver; beyond, 503 `overloaded` at
    /// once [default: 32 per solver].
    #[arg(long, env = "RSSI_LOCATOR_SOLVE_QUEUE")]
    pub solve_queue: Option<u64>,
    /// Running plus waiting solves one tenant may hold; beyond, 503
    /// `overloaded` for that tenant only [default: half of the solvers and
    /// their queue, at least the solvers].
    #[arg(long, env = "RSSI_LOCATOR_SOLVE_PER_TENANT", value_parser = clap::value_parser!(u64).range(1..))]
    pub solve_per_tenant: Option<u64>,
    /// Time constant of each tenant's decayed solver time, ms: a free solver
    /// goes to the waiting tenant that used the least solver time, counting
    /// what it used this long ago 1/e.
    #[arg(long, env = "RSSI_LOCATOR_SOLVE_USAGE_DECAY_MS",
          default_value_t = service::solve::DEFAULT_SOLVE_USAGE_DECAY.as_millis() as u64,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub solve_usage_decay_ms: u64,
    /// Log format.
    #[arg(long, env = "RSSI_LOCATOR_LOG_FORMAT", value_enum, default_value_t = LogFormat::Plain)]
    pub log_format: LogFormat,
    /// Log filter (tracing-subscriber EnvFilter syntax, e.g. `info,rssi_locator=debug`).
    #[arg(long, env = "RSSI_LOCATOR_LOG", default_value = "info")]
    pub log: String,
    /// Largest accepted request body, bytes (413 beyond).
    #[arg(long, env = "RSSI_LOCATOR_MAX_BODY_BYTES", default_value_t = service::DEFAULT_MAX_BODY_BYTES)]
    pub max_body_bytes: usize,
    /// Largest accepted body of `POST /v1/sessions/import` (a session export), bytes (413 beyond).
    #[arg(long, env = "RSSI_LOCATOR_MAX_IMPORT_BYTES", default_value_t = service::export::DEFAULT_MAX_IMPORT_BYTES)]
    pub max_import_bytes: usize,
    /// Sessions whose batch grid sums are kept in memory between legs, so a
    /// batch leg costs only its own samples on the grid (0: re-sum every leg; 126 KiB each with the default 2-D grid, plus about 72 bytes per cell whose exact sums a start selection needed).
    #[arg(long, env = "RSSI_LOCATOR_GRID_CACHE_SESSIONS", default_value_t = service::grid_caches::DEFAULT_GRID_CACHE_SESSIONS)]
    pub grid_cache_sessions: usize,
    /// Time limit of one solve (a leg or a locate), ms; 503 beyond, nothing stored.
    #[arg(long, env = "RSSI_LOCATOR_SOLVE_TIMEOUT_MS", default_value_t = 10_000,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub solve_timeout_ms: u64,
    /// Solves that may run at once [default: number of CPUs].
    #[arg(long, env = "RSSI_LOCATOR_SOLVE_CONCURRENCY",
          value_parser = clap::value_parser!(u64).range(1..1025))]
    pub solve_concurrency: Option<u64>,
    /// On SIGINT/SIGTERM, how long the server keeps accepting requests while
    /// `/readyz` answers 503 `not_ready` (for load balancers to notice), ms.
    #[arg(long, env = "RSSI_LOCATOR_SHUTDOWN_NOT_READY_MS", default_value_t = http::DEFAULT_SHUTDOWN_NOT_READY_MS)]
    pub shutdown_not_ready_ms: u64,
    /// On SIGINT/SIGTERM, once it stops accepting, how long in-flight requests may take to finish, ms.
    #[arg(long, env = "RSSI_LOCATOR_SHUTDOWN_DRAIN_MS", default_value_t = 8_000)]
    pub shutdown_drain_ms: u64,
    /// How long a connection may take to send a request head, and may stay
    /// idle between requests, before it is closed, ms.
    #[arg(long, env = "RSSI_LOCATOR_HEADER_READ_TIMEOUT_MS", default_value_t = http::DEFAULT_HEADER_READ_TIMEOUT_MS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub header_read_timeout_ms: u64,
    /// Longest pause within a request body before the request fails, ms.
    #[arg(long, env = "RSSI_LOCATOR_BODY_TIMEOUT_MS", default_value_t = http::DEFAULT_BODY_TIMEOUT_MS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub body_timeout_ms: u64,
    /// Connections served at once; more wait to be accepted until one closes.
    #[arg(long, env = "RSSI_LOCATOR_MAX_CONNECTIONS", default_value_t = http::DEFAULT_MAX_CONNECTIONS as u64,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_connections: u64,
    /// Connections one client address may hold open at once; more are closed on accept.
    #[arg(long, env = "RSSI_LOCATOR_MAX_CONNECTIONS_PER_CLIENT", default_value_t = http::DEFAULT_MAX_CONNECTIONS_PER_CLIENT as u64,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub max_connections_per_client: u64,
    /// Overall deadline of one request, head to answer, ms; later it is answered 504 `request_timeout`.
    #[arg(long, env = "RSSI_LOCATOR_REQUEST_TIMEOUT_MS", default_value_t = http::DEFAULT_REQUEST_TIMEOUT_MS,
          value_parser = clap::value_parser!(u64).range(1..))]
    pub request_timeout_ms: u64,
    /// Where sessions are stored: `sqlite://<file>`, `postgres://user@host:port/db`,
    /// or `memory:` (lost on exit) [default: sqlite://<data dir>/rssi-locator.db].
    #[arg(long, env = "RSSI_LOCATOR_DATABASE_URL")]
    pub database_url: Option<String>,
    /// Directory of the default SQLite database; created when missing.
    #[arg(long, env = "RSSI_LOCATOR_DATA_DIR", default_value = "./data")]
    pub data_dir: std::path::PathBuf,
    /// Delete sessions (finished or idle) not written for this many seconds;
    /// a sweep runs every tenth of it (1 s to 60 s) [default: never].
    #[arg(long, env = "RSSI_LOCATOR_SESSION_TTL_S",
          value_parser = clap::value_parser!(u64).range(1..))]
    pub session_ttl_s: Option<u64>,
    /// How often an open event stream (`GET /v1/sessions/{id}/events`)
    /// re-reads its session from the store, ms: the most a leg committed by
    /// another replica waits to be streamed (one committed here is streamed at once).
    #[arg(long, env = "RSSI_LOCATOR_EVENTS_POLL_MS", default_value_t = service::events::DEFAULT_EVENT_POLL_MS,
          value_parser = clap::value_parser!(u64).range(10..))]
    pub events_poll_ms: u64,
    /// Idle time after which an event stream sends a keep-alive comment, ms.
    #[arg(long, env = "RSSI_LOCATOR_EVENTS_KEEP_ALIVE_MS", default_value_t = service::events::DEFAULT_EVENT_KEEP_ALIVE_MS,
          value_parser = clap::value_parser!(u64).range(100..))]
    pub events_keep_alive_ms: u64,
    /// Event streams open at once; one more is `503 too_many_streams`.
    #[arg(long, env = "RSSI_LOCATOR_MAX_EVENT_STREAMS", default_value_t = service::events::DEFAULT_MAX_EVENT_STREAMS as u64,
          value_parser = clap::value_parser!(u64).range(1..65_536))]
    pub max_event_streams: u64,
}

/// An origin for `--cors-origin`: `scheme://host[:port]`, nothing after.
fn parse_cors_origin(text: &str) -> Result<String, String> {
    let rest = text
        .strip_prefix("https://")
        .or_else(|| text.strip_prefix("http://"))
        .ok_or_else(|| {
            format!("{text:?} is not an origin: it must start with http:// or https://")
        })?;
    if rest.is_empty()
        || rest.contains('/')
        || !rest.is_ascii()
        || rest.contains(char::is_whitespace)
    {
        return Err(format!(
            "{text:?} is not an origin: scheme://host[:port], without a path"
        ));
    }
    Ok(text.to_owned())
}

/// Default SQLite file name inside the data directory.
pub const DEFAULT_DATABASE_FILE: &str = "rssi-locator.db";

impl ServeArgs {
    /// The database URL to open; creates the data directory when the URL is
    /// the default one.
    pub fn resolve_database_url(&self) -> anyhow::Result<DatabaseUrl> {
        if self.database_url.is_none() {
            std::fs::create_dir_all(&self.data_dir).with_context(|| {
                format!(
                    "cannot create the data directory {}",
                    self.data_dir.display()
                )
            })?;
        }
        resolve_database_url(self.database_url.as_deref(), &self.data_dir)
    }
}

/// `url`, or the default SQLite file of `data_dir` when there is none.
fn resolve_database_url(
    url: Option<&str>,
    data_dir: &std::path::Path,
) -> anyhow::Result<DatabaseUrl> {
    match url {
        Some(url) => DatabaseUrl::parse(url).map_err(anyhow::Error::msg),
        None => {
            let file = data_dir.join(DEFAULT_DATABASE_FILE);
            Ok(DatabaseUrl::Sqlite(format!("sqlite://{}", file.display())))
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct BackupArgs {
    /// The file to write the copy to; it must not exist yet. The copy is one
    /// self-contained SQLite file (no WAL beside it), openable with
    /// `serve --database-url sqlite://FILE`.
    #[arg(long, value_name = "FILE")]
    pub to: std::path::PathBuf,
    /// The store to copy, as for `serve` [default: sqlite://<data dir>/rssi-locator.db].
    #[arg(long, env = "RSSI_LOCATOR_DATABASE_URL")]
    pub database_url: Option<String>,
    /// Directory of the default SQLite database.
    #[arg(long, env = "RSSI_LOCATOR_DATA_DIR", default_value = "./data")]
    pub data_dir: std::path::PathBuf,
}

#[derive(Debug, Clone, clap::Args)]
pub struct FlyArgs {
    /// Base URL of the server.
    #[arg(
        long,
        env = "RSSI_LOCATOR_SERVER",
        default_value = "http://127.0.0.1:8080"
    )]
    pub server: String,
    /// UAV id [default: sim-<seed>-<trial>].
    #[arg(long, env = "RSSI_LOCATOR_FLY_UAV_ID")]
    pub uav_id: Option<String>,
    /// Experiment seed: with --trial it fixes the source, the start, the session seed and the noise.
    #[arg(long, env = "RSSI_LOCATOR_FLY_SEED", default_value_t = 2026)]
    pub seed: u64,
    /// Trial number within the experiment (trial t of `Trial::draw`, as in the experiments and tests).
    #[arg(long, env = "RSSI_LOCATOR_FLY_TRIAL", default_value_t = 0)]
    pub trial: u64,
    /// Source east coordinate, m [default: drawn from seed and trial].
    #[arg(long, env = "RSSI_LOCATOR_FLY_SOURCE_X_M", allow_hyphen_values = true)]
    pub source_x_m: Option<f64>,
    /// Source north coordinate, m [default: drawn].
    #[arg(long, env = "RSSI_LOCATOR_FLY_SOURCE_Y_M", allow_hyphen_values = true)]
    pub source_y_m: Option<f64>,
    /// Start east coordinate, m [default: drawn].
    #[arg(long, env = "RSSI_LOCATOR_FLY_START_X_M", allow_hyphen_values = true)]
    pub start_x_m: Option<f64>,
    /// Start north coordinate, m [default: drawn].
    #[arg(long, env = "RSSI_LOCATOR_FLY_START_Y_M", allow_hyphen_values = true)]
    pub start_y_m: Option<f64>,
    /// Shadowing σ of the world and the session's model, dB.
    #[arg(long, env = "RSSI_LOCATOR_FLY_SIGMA_DB", default_value_t = 2.0)]
    pub sigma_db: f64,
    /// Estimator of the session.
    #[arg(long, env = "RSSI_LOCATOR_FLY_ESTIMATOR", value_enum, default_value_t = FlyEstimator::BatchMl)]
    pub estimator: FlyEstimator,
    /// Leg budget of the session.
    #[arg(long, env = "RSSI_LOCATOR_FLY_MAX_LEGS", default_value_t = 30)]
    pub max_legs: u32,
    /// Delete the session when the flight ends.
    #[arg(long, env = "RSSI_LOCATOR_FLY_DELETE", default_value_t = false)]
    pub delete: bool,
    /// Per-request timeout, ms.
    #[arg(long, env = "RSSI_LOCATOR_FLY_TIMEOUT_MS", default_value_t = 30_000)]
    pub timeout_ms: u64,
    /// API key sent as `Authorization: Bearer <key>` (a `write` key; needed
    /// when the server has keys) [default: none].
    #[arg(long, env = "RSSI_LOCATOR_API_KEY", hide_env_values = true)]
    pub api_key: Option<String>,
    /// Frame of the session: `enu` (metres) or `wgs84` (latitude/longitude in
    /// and out, around --origin).
    #[arg(long, env = "RSSI_LOCATOR_FLY_FRAME", value_enum, default_value_t = FlyFrame::Enu)]
    pub frame: FlyFrame,
    /// `--frame wgs84`: the origin `LAT,LON,H` (degrees, degrees, metres above
    /// the WGS84 ellipsoid) under the simulated world's (0, 0).
    #[arg(long, env = "RSSI_LOCATOR_FLY_ORIGIN", allow_hyphen_values = true)]
    pub origin: Option<String>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum FlyFrame {
    Enu,
    Wgs84,
}

/// `LAT,LON,H` of `--origin`, checked.
fn parse_origin(text: &str) -> anyhow::Result<crate::geodesy::Geodetic> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [lat, lon, h] = parts.as_slice() else {
        anyhow::bail!("--origin must be LAT,LON,H (degrees, degrees, metres), not {text:?}");
    };
    let origin = crate::geodesy::Geodetic {
        lat_deg: lat
            .parse()
            .with_context(|| format!("--origin latitude {lat:?}"))?,
        lon_deg: lon
            .parse()
            .with_context(|| format!("--origin longitude {lon:?}"))?,
        height_m: h
            .parse()
            .with_context(|| format!("--origin height {h:?}"))?,
    };
    crate::geodesy::LocalFrame::new(origin)
        .map_err(|e| anyhow::anyhow!("--origin: {}", e.message))?;
    Ok(origin)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum FlyEstimator {
    Progressive,
    BatchMl,
    WeightedCentroid,
    Trilateration,
}

impl From<FlyEstimator> for EstimatorDto {
    fn from(e: FlyEstimator) -> Self {
        match e {
            FlyEstimator::Progressive => Self::Progressive,
            FlyEstimator::BatchMl => Self::BatchMl,
            FlyEstimator::WeightedCentroid => Self::WeightedCentroid,
            FlyEstimator::Trilateration => Self::Trilateration,
        }
    }
}

#[derive(Debug, Clone, clap::Args)]
pub struct HealthcheckArgs {
    /// URL to GET.
    #[arg(
        long,
        env = "RSSI_LOCATOR_HEALTHCHECK_URL",
        default_value = "http://127.0.0.1:8080/healthz"
    )]
    pub url: String,
    /// Give up after this long, ms.
    #[arg(
        long,
        env = "RSSI_LOCATOR_HEALTHCHECK_TIMEOUT_MS",
        default_value_t = 2_000
    )]
    pub timeout_ms: u64,
}

/// Entry point of the binary.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Serve(args) => run_serve(args),
        Command::Keys(args) => keys::run(&args),
        Command::Backup(args) => run_backup(&args),
        Command::Fly(args) => run_fly(args),
        Command::Replay(args) => replay::run(&args),
        Command::Openapi => {
            print!("{}", http::openapi_json());
            Ok(())
        }
        Command::Healthcheck(args) => run_healthcheck(args),
        Command::Experiment(args) => crate::experiments::args::run(&args),
        Command::BenchLoad(args) => bench_load::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("rssi-locator: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_logging(format: LogFormat, filter: &str) -> anyhow::Result<()> {
    let filter = tracing_subscriber::EnvFilter::try_new(filter)
        .with_context(|| format!("invalid log filter {filter:?}"))?;
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr);
    let installed = match format {
        LogFormat::Plain => builder.try_init(),
        LogFormat::Json => builder
            .json()
            .flatten_event(true)
            .with_span_list(false)
            .try_init(),
    };
    installed.map_err(|e| anyhow::anyhow!("cannot install the logger: {e}"))
}

/// Resolves on SIGINT or SIGTERM. The handlers are installed when this is
/// called, not when the future is first polled: a SIGTERM that arrives just
/// after the server says it serves must stop it cleanly, not kill it. Call
/// inside the runtime.
fn shutdown_signal() -> impl Future<Output = ()> + Send + 'static {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let interrupt = signal(SignalKind::interrupt());
        let terminate = signal(SignalKind::terminate());
        async move {
            let interrupt = async {
                match interrupt {
                    Ok(mut s) => {
                        s.recv().await;
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "cannot listen for SIGINT");
                        std::future::pending::<()>().await;
                    }
                }
            };
            let terminate = async {
                match terminate {
                    Ok(mut s) => {
                        s.recv().await;
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "cannot listen for SIGTERM");
                        std::future::pending::<()>().await;
                    }
                }
            };
            tokio::select! {
                () = interrupt => tracing::info!("SIGINT received"),
                () = terminate => tracing::info!("SIGTERM received"),
            }
        }
    }
    #[cfg(not(unix))]
    async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %e, "cannot listen for SIGINT");
            std::future::pending::<()>().await;
        }
        tracing::info!("SIGINT received");
    }
}

fn run_serve(args: ServeArgs) -> anyhow::Result<()> {
    init_logging(args.log_format, &args.log)?;
    let solve_concurrency = args
        .solve_concurrency
        .map_or_else(service::available_cpus, |n| n as usize);
    let as_usize = |n: u64| usize::try_from(n).unwrap_or(usize::MAX);
    let config = ServiceConfig {
        max_body_bytes: args.max_body_bytes,
        solve_timeout: Duration::from_millis(args.solve_timeout_ms),
        solve_concurrency,
        max_import_bytes: args.max_import_bytes,
        grid_cache_sessions: args.grid_cache_sessions,
        events: service::events::EventsConfig {
            poll_interval: Duration::from_millis(args.events_poll_ms),
            keep_alive: Duration::from_millis(args.events_keep_alive_ms),
            max_streams: usize::try_from(args.max_event_streams).unwrap_or(usize::MAX),
        },
        fair_use: service::FairUse {
            max_samples_per_leg: as_usize(args.max_samples_per_leg),
            max_samples_per_session: as_usize(args.max_samples_per_session),
            max_legs_per_session: as_usize(args.max_legs_per_session),
            max_sessions_per_tenant: as_usize(args.max_sessions_per_tenant),
        },
        solve_queue: args.solve_queue.map_or(
            service::DEFAULT_SOLVE_QUEUE_PER_SLOT.saturating_mul(solve_concurrency),
            as_usize,
        ),
        solve_per_tenant: args.solve_per_tenant.map_or(0, as_usize),
        solve_usage_decay: Duration::from_millis(args.solve_usage_decay_ms),
        rate_limit_per_s: args.rate_limit_per_s,
        rate_limit_burst: args.rate_limit_burst,
        cors_origins: args.cors_origins.clone(),
    };
    let drain = Duration::from_millis(args.shutdown_drain_ms);
    let database_url = args.resolve_database_url()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    let result = runtime.block_on(async {
        let (store, keys) = crate::storage::open_with_keys(&database_url)
            .await
            .with_context(|| format!("cannot open the session store {}", redact(&database_url)))?;
        let active_keys = keys
            .list_keys()
            .await
            .context("cannot read the API keys")?
            .iter()
            .filter(|k| k.revoked_at_ms.is_none())
            .count();
        let require_keys = crate::auth::start_rule(active_keys, args.listen, args.insecure_no_auth)
            .map_err(anyhow::Error::msg)?;
        if require_keys {
            tracing::info!(auth.keys = active_keys, "API keys required (Authorization: Bearer)");
        } else {
            tracing::warn!(
                listen = %args.listen,
                insecure_no_auth = args.insecure_no_auth,
                "no API keys in the store: serving WITHOUT authentication, every request is tenant `default`; \
                 create one with `rssi-locator keys create` and restart to require keys"
            );
        }
        if let Some(ttl_s) = args.session_ttl_s {
            let ttl = Duration::from_secs(ttl_s);
            let interval = (ttl / 10).clamp(Duration::from_secs(1), Duration::from_secs(60));
            tokio::spawn(crate::storage::sweep_stale_sessions(
                std::sync::Arc::clone(&store),
                ttl,
                interval,
            ));
        }
        let state = AppState::with_keys(&config, store, keys, require_keys);
        let router = http::app(&config, state.clone());
        let listener = tokio::net::TcpListener::bind(args.listen)
            .await
            .with_context(|| format!("cannot listen on {}", args.listen))?;
        let shutdown = shutdown_signal();
        tracing::info!(
            listen = %listener.local_addr().unwrap_or(args.listen),
            store = state.store().engine(),
            store.url = %redact(&database_url),
            session.ttl_s = args.session_ttl_s,
            solve.concurrency = config.solve_concurrency,
            solve.timeout_ms = config.solve_timeout.as_millis() as u64,
            http.max_body_bytes = config.max_body_bytes,
            http.max_import_bytes = config.max_import_bytes,
            grid_cache.sessions = config.grid_cache_sessions,
            auth.required = require_keys,
            rate_limit.per_s = config.rate_limit_per_s,
            rate_limit.burst = config.rate_limit_burst,
            solve.queue = config.solve_queue,
            solve.per_tenant = config.solve_per_tenant,
            solve.usage_decay_ms = args.solve_usage_decay_ms,
            limits.max_samples_per_leg = config.fair_use.max_samples_per_leg,
            limits.max_samples_per_session = config.fair_use.max_samples_per_session,
            limits.max_legs_per_session = config.fair_use.max_legs_per_session,
            limits.max_sessions_per_tenant = config.fair_use.max_sessions_per_tenant,
            cors.origins = config.cors_origins.len(),
            http.header_read_timeout_ms = args.header_read_timeout_ms,
            http.body_timeout_ms = args.body_timeout_ms,
            http.max_connections = args.max_connections,
            events.poll_ms = args.events_poll_ms,
            events.max_streams = args.max_event_streams,
            http.max_connections_per_client = args.max_connections_per_client,
            http.request_timeout_ms = args.request_timeout_ms,
            version = env!("CARGO_PKG_VERSION"),
            "rssi-locator serving"
        );
        let options = http::ServeOptions {
            not_ready: Duration::from_millis(args.shutdown_not_ready_ms),
            drain,
            header_read_timeout: Duration::from_millis(args.header_read_timeout_ms),
            body_timeout: Duration::from_millis(args.body_timeout_ms),
            max_connections: usize::try_from(args.max_connections).unwrap_or(usize::MAX),
            max_connections_per_client: usize::try_from(args.max_connections_per_client)
                .unwrap_or(usize::MAX),
            request_timeout: Duration::from_millis(args.request_timeout_ms),
        };
        let served = http::serve(listener, router, state.clone(), shutdown, options)
            .await
            .context("server failed");
        // Whatever the drain did, leave every committed write in the
        // database file itself (SQLite: the WAL checkpointed and removed).
        if let Err(e) = state.store().close().await {
            tracing::error!(error = %e, "the session store did not close cleanly");
        }
        served
    });
    // A solve still running past the drain (it cannot be interrupted) must
    // not hold the process: give the blocking pool a moment, then exit.
    runtime.shutdown_timeout(Duration::from_millis(500));
    result
}

fn run_backup(args: &BackupArgs) -> anyhow::Result<()> {
    let url = resolve_database_url(args.database_url.as_deref(), &args.data_dir)?;
    match &url {
        DatabaseUrl::Sqlite(u) => {
            let runtime = current_thread_runtime()?;
            let bytes = runtime
                .block_on(crate::storage::sql::backup_sqlite(u, &args.to))
                .with_context(|| format!("cannot back up {u} to {}", args.to.display()))?;
            println!("backup: {u} → {} ({bytes} bytes)", args.to.display());
            Ok(())
        }
        DatabaseUrl::Postgres(_) => anyhow::bail!(
            "a PostgreSQL store is backed up by PostgreSQL itself: \
             pg_dump --format=custom --file {} '{}' (restore with pg_restore)",
            args.to.display(),
            redact(&url)
        ),
        DatabaseUrl::Memory => anyhow::bail!("the in-memory store keeps nothing to back up"),
    }
}

/// The database URL for logs: a password in it is replaced by `***`.
fn redact(url: &DatabaseUrl) -> String {
    match url {
        DatabaseUrl::Memory => "memory:".to_owned(),
        DatabaseUrl::Sqlite(u) => u.clone(),
        DatabaseUrl::Postgres(u) => match (u.find("://"), u.rfind('@')) {
            (Some(scheme), Some(at)) if at > scheme => {
                let userinfo = &u[scheme + 3..at];
                match userinfo.split_once(':') {
                    Some((user, _)) => format!("{}{user}:***{}", &u[..scheme + 3], &u[at..]),
                    None => u.clone(),
                }
            }
            _ => u.clone(),
        },
    }
}

fn current_thread_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")
}

fn run_healthcheck(args: HealthcheckArgs) -> anyhow::Result<()> {
    let runtime = current_thread_runtime()?;
    runtime.block_on(async {
        let client = reqwest::Client::builder()
            .timeout(Duration::from_millis(args.timeout_ms))
            .build()?;
        let response = client
            .get(&args.url)
            .send()
            .await
            .with_context(|| format!("GET {} failed", args.url))?;
        anyhow::ensure!(
            response.status().is_success(),
            "GET {} answered {}",
            args.url,
            response.status()
        );
        Ok(())
    })
}

fn run_fly(args: FlyArgs) -> anyhow::Result<()> {
    init_logging(LogFormat::Plain, "warn")?;
    let mut spec = FlightSpec::trial(args.seed, args.trial, args.estimator.into(), args.sigma_db);
    if let Some(uav) = args.uav_id {
        spec.uav_id = uav;
    }
    spec.max_legs = args.max_legs;
    if let (Some(x), Some(y)) = (args.source_x_m, args.source_y_m) {
        spec.source = Point3::new(x, y, 0.0);
    } else if args.source_x_m.is_some() || args.source_y_m.is_some() {
        anyhow::bail!("give both --source-x-m and --source-y-m, or neither");
    }
    if let (Some(x), Some(y)) = (args.start_x_m, args.start_y_m) {
        spec.start = Point3::new(x, y, 0.0);
    } else if args.start_x_m.is_some() || args.start_y_m.is_some() {
        anyhow::bail!("give both --start-x-m and --start-y-m, or neither");
    }
    spec.wgs84_origin = match (args.frame, args.origin.as_deref()) {
        (FlyFrame::Enu, None) => None,
        (FlyFrame::Enu, Some(_)) => anyhow::bail!("--origin goes with --frame wgs84"),
        (FlyFrame::Wgs84, Some(text)) => Some(parse_origin(text)?),
        (FlyFrame::Wgs84, None) => anyhow::bail!("--frame wgs84 needs --origin LAT,LON,H"),
    };
    let runtime = current_thread_runtime()?;
    runtime.block_on(async {
        let client = ApiClient::with_key(
            &args.server,
            Duration::from_millis(args.timeout_ms),
            args.api_key.as_deref(),
        )?;
        println!(
            "fly: {} → {}, estimator {}, σ {} dB, hidden source ({:.1}, {:.1}) m, start ({:.1}, {:.1}) m",
            spec.uav_id,
            client.base_url(),
            spec.estimator.as_str(),
            spec.sigma_db,
            spec.source.x_m,
            spec.source.y_m,
            spec.start.x_m,
            spec.start.y_m
        );
        let result = fly::fly(&client, &spec, RetryPolicy::default(), |o, error_m| {
            let e = &o.estimate;
            let radius = e
                .error_ellipse
                .as_ref()
                .map_or_else(|| "-".to_owned(), |el| format!("{:.1} m", el.semi_major_m));
            println!(
                "leg {:>2}: estimate ({:>8.1}, {:>8.1}) m, error {:>7.1} m, 95% semi-major {:>9}, session confidence {:.3}, leg confidence {:.3}, {}",
                o.sequence,
                e.position.x_m,
                e.position.y_m,
                error_m,
                radius,
                e.confidence,
                o.leg_estimate.confidence,
                match o.status {
                    SessionStatusDto::Active => "active".to_owned(),
                    SessionStatusDto::Converged => format!(
                        "converged: {}",
                        o.stop_reason.as_ref().map_or("", |r| r.description.as_str())
                    ),
                    SessionStatusDto::Terminated => format!(
                        "terminated: {}",
                        o.stop_reason.as_ref().map_or("", |r| r.description.as_str())
                    ),
                }
            );
            if let Some(g) = o.geodetic.as_ref().and_then(|g| g.estimate) {
                println!(
                    "        estimate at lat {:.7}°, lon {:.7}°",
                    g.lat_deg, g.lon_deg
                );
            }
        })
        .await
        .context("flight failed")?;
        println!(
            "session {} ({}): {} legs, final error {} against the hidden source",
            result.session.id,
            match result.status {
                SessionStatusDto::Active => "active",
                SessionStatusDto::Converged => "converged",
                SessionStatusDto::Terminated => "terminated",
            },
            result.outcomes.len(),
            result
                .final_error_m
                .map_or_else(|| "-".to_owned(), |e| format!("{e:.2} m"))
        );
        if args.delete {
            client.delete_session(&result.session.id).await?;
        }
        Ok(())
    })
}
