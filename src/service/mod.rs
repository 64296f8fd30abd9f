//! The use cases of the service, free of HTTP: create, list, read and delete
//! sessions; ingest a leg (idempotent by sequence number, committed by
//! compare-and-swap); locate without a session; export, import and replay.
//! They speak the JSON contract's types ([`crate::wire`]) and the core's,
//! and answer [`ServiceError`]s, which the HTTP layer renders.
//!
//! - [`sessions`], [`legs`], [`locate`], [`export`]: the use cases per
//!   resource; they share [`records`] (stored sessions and their views),
//!   [`checks`] (requests into core values, refusals into problems),
//!   [`solve`] and, for import, [`replay`]; never each other.
//! - [`replay`]: export documents and their verified replay (also `rssi-locator replay`).
//! - [`solve`]: the bounded blocking pool the solves run on.
//! - [`grid_caches`]: batch grid sums kept in memory between legs.
//! - [`metrics`]: the counters the use cases keep (rendered by `/metrics`).
//! - [`events`]: the event stream of a session, derived from its stored record.
//! - [`time`]: the clock and its RFC 3339 text.
#![allow(
    clippy::result_large_err,
    reason = "a Problem is the cold path: one ~180-byte move per rejected request, next to the JSON it becomes"
)]

pub mod checks;
pub mod error;
pub mod events;
pub mod export;
pub mod grid_caches;
pub mod legs;
pub mod locate;
pub mod metrics;
pub mod records;
pub mod replay;
pub mod sessions;
pub mod solve;
pub mod time;

use std::sync::Arc;
use std::time::Duration;

pub use error::ServiceError;

use crate::storage::SessionStore;
use crate::wire::problem::{Problem, ProblemCode};
use grid_caches::GridCaches;
use metrics::Metrics;
use solve::SolvePool;

/// Service settings (the `serve` flags).
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    /// Largest accepted request body, bytes (413 beyond).
    pub max_body_bytes: usize,
    /// Time limit of one solve, including the wait for a permit.
    pub solve_timeout: Duration,
    /// Solves that may run at once.
    pub solve_concurrency: usize,
    /// Largest accepted body of `POST /v1/sessions/import`, bytes (413 beyond).
    pub max_import_bytes: usize,
    /// Sessions whose batch grid sums are kept in memory between legs (0: none).
    pub grid_cache_sessions: usize,
    /// Event streams: store polling, keep-alives, the bound on open streams.
    pub events: events::EventsConfig,
    /// What one leg, session and tenant may hold.
    pub fair_use: FairUse,
    /// Solves that may wait for a permit; beyond, `503 overloaded` at once.
    pub solve_queue: usize,
    /// Running plus waiting solves one tenant may hold (0: half of
    /// `solve_concurrency + solve_queue`, at least `solve_concurrency`).
    pub solve_per_tenant: usize,
    /// Time constant of each tenant's decayed solver time, by which a free
    /// solver goes to the tenant that used the least recently.
    pub solve_usage_decay: Duration,
    /// Requests per second of one tenant (0: no limit) and its burst.
    pub rate_limit_per_s: u32,
    pub rate_limit_burst: u32,
    /// Origins allowed by CORS (`--cors-origin`); none: no CORS headers.
    pub cors_origins: Vec<String>,
}

/// Fair-use limits (issue 12): one client posting maximal legs, sessions or
/// imports cannot take the solvers or the store from the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FairUse {
    /// Samples of one leg (below the core's own cap of 10 000).
    pub max_samples_per_leg: usize,
    /// Samples of all a session's legs together, so that one batch solve
    /// (which re-fits every sample of its session) costs a bounded time.
    pub max_samples_per_session: usize,
    /// `termination.max_legs` a session may ask for.
    pub max_legs_per_session: usize,
    /// Sessions one tenant may hold (finished ones count until deleted or expired).
    pub max_sessions_per_tenant: usize,
}

/// Default samples per leg: a 1 km leg sampled every metre; the default
/// flight samples 21 per leg, and a 10 000-sample leg took 1.3 s (issue 12).
pub const DEFAULT_MAX_SAMPLES_PER_LEG: usize = 1_000;
/// Default samples of a whole session: 8× the README's default flight (30
/// legs of 21 samples, 630) and 10× the longest real recording (about 500
/// samples a route); it bounds one batch leg's solve to 5 000 samples, well
/// under the time a normal leg waits for a solver (docs/RELIABILITY.md,
/// Starvation).
pub const DEFAULT_MAX_SAMPLES_PER_SESSION: usize = 5_000;
/// Default leg budget a session may ask for (the default asks for 30).
pub const DEFAULT_MAX_LEGS_PER_SESSION: usize = 1_000;
/// Default sessions per tenant.
pub const DEFAULT_MAX_SESSIONS_PER_TENANT: usize = 10_000;
/// Default solves waiting for a permit, per solver slot.
pub const DEFAULT_SOLVE_QUEUE_PER_SLOT: usize = 32;

impl Default for FairUse {
    fn default() -> Self {
        Self {
            max_samples_per_leg: DEFAULT_MAX_SAMPLES_PER_LEG,
            max_samples_per_session: DEFAULT_MAX_SAMPLES_PER_SESSION,
            max_legs_per_session: DEFAULT_MAX_LEGS_PER_SESSION,
            max_sessions_per_tenant: DEFAULT_MAX_SESSIONS_PER_TENANT,
        }
    }
}

impl FairUse {
    /// A leg of `samples` samples, or `422 too_many_samples` naming the limit.
    pub fn check_leg(&self, samples: usize) -> Result<(), Problem> {
        if samples > self.max_samples_per_leg {
            return Err(Problem::new(
                ProblemCode::TooManySamples,
                format!(
                    "the leg has {samples} samples; this server takes at most {} per leg (--max-samples-per-leg)",
                    self.max_samples_per_leg
                ),
            )
            .with_field("/samples"));
        }
        Ok(())
    }

    /// A leg of `adding` samples onto a session holding `held`, or
    /// `422 too_many_samples` naming the limit.
    pub fn check_session_samples(&self, held: usize, adding: usize) -> Result<(), Problem> {
        let total = held.saturating_add(adding);
        if total > self.max_samples_per_session {
            return Err(Problem::new(
                ProblemCode::TooManySamples,
                format!(
                    "the session holds {held} samples and the leg adds {adding}, {total} in all; this server takes at most {} per session (--max-samples-per-session): start a new session",
                    self.max_samples_per_session
                ),
            )
            .with_field("/samples"));
        }
        Ok(())
    }

    /// A session's configuration within the limits, or `422 invalid_config` naming the limit.
    pub fn check_session(&self, config: &rssi_core::config::SessionConfig) -> Result<(), Problem> {
        let asked = config.termination.max_legs;
        if asked > self.max_legs_per_session {
            return Err(Problem::new(
                ProblemCode::InvalidConfig,
                format!(
                    "termination.max_legs: {asked} asked; this server allows at most {} legs per session (--max-legs-per-session)",
                    self.max_legs_per_session
                ),
            )
            .with_field("/termination/max_legs"));
        }
        Ok(())
    }

    /// A tenant holding `held` sessions may create one more, or `409 quota_exceeded`.
    pub fn check_tenant_sessions(&self, held: usize) -> Result<(), Problem> {
        if held >= self.max_sessions_per_tenant {
            return Err(Problem::new(
                ProblemCode::QuotaExceeded,
                format!(
                    "the tenant holds {held} sessions; this server allows at most {} per tenant (--max-sessions-per-tenant): delete finished ones first",
                    self.max_sessions_per_tenant
                ),
            ));
        }
        Ok(())
    }
}

/// Default body limit: 2 MiB, about 20 000 samples.
pub const DEFAULT_MAX_BODY_BYTES: usize = 2 * 1024 * 1024;
/// Default solve time limit.
pub const DEFAULT_SOLVE_TIMEOUT: Duration = Duration::from_secs(10);

/// Number of CPUs the process may use (1 when unknown).
pub fn available_cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            max_body_bytes: DEFAULT_MAX_BODY_BYTES,
            solve_timeout: DEFAULT_SOLVE_TIMEOUT,
            solve_concurrency: available_cpus(),
            max_import_bytes: export::DEFAULT_MAX_IMPORT_BYTES,
            grid_cache_sessions: grid_caches::DEFAULT_GRID_CACHE_SESSIONS,
            events: events::EventsConfig::default(),
            fair_use: FairUse::default(),
            solve_queue: DEFAULT_SOLVE_QUEUE_PER_SLOT * available_cpus(),
            solve_per_tenant: 0,
            solve_usage_decay: solve::DEFAULT_SOLVE_USAGE_DECAY,
            rate_limit_per_s: crate::auth::DEFAULT_RATE_LIMIT_PER_S,
            rate_limit_burst: crate::auth::DEFAULT_RATE_LIMIT_BURST,
            cors_origins: Vec::new(),
        }
    }
}

/// What every use case works with: the store, the solver pool, the grid
/// caches and the counters.
pub struct Service {
    store: Arc<dyn SessionStore>,
    solver: SolvePool,
    metrics: Arc<Metrics>,
    max_import_bytes: usize,
    grid_caches: GridCaches,
    events: events::EventHub,
    fair_use: FairUse,
}

impl Service {
    pub fn new(config: &ServiceConfig, store: Arc<dyn SessionStore>) -> Self {
        let metrics = Arc::new(Metrics::new());
        let solver = SolvePool::new(
            config.solve_concurrency,
            config.solve_timeout,
            config.solve_queue,
            config.solve_per_tenant,
            Arc::clone(&metrics),
        )
        .with_usage_decay(config.solve_usage_decay);
        Self {
            store,
            solver,
            metrics,
            max_import_bytes: config.max_import_bytes,
            grid_caches: GridCaches::new(config.grid_cache_sessions),
            events: events::EventHub::new(config.events),
            fair_use: config.fair_use,
        }
    }

    pub fn store(&self) -> &dyn SessionStore {
        self.store.as_ref()
    }

    pub fn solver(&self) -> &SolvePool {
        &self.solver
    }

    pub fn metrics(&self) -> &Metrics {
        &self.metrics
    }

    /// The batch grid sums of recently flown sessions.
    pub fn grid_caches(&self) -> &GridCaches {
        &self.grid_caches
    }

    /// The event streams' settings, slots and wake-up signal.
    pub fn events(&self) -> &events::EventHub {
        &self.events
    }

    /// The fair-use limits.
    pub fn limits(&self) -> &FairUse {
        &self.fair_use
    }

    /// Largest accepted body of `POST /v1/sessions/import`, bytes.
    pub fn max_import_bytes(&self) -> usize {
        self.max_import_bytes
    }
}
