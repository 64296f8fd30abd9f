//! Numerical work off the async threads: `spawn_blocking`, bounded by a
//! semaphore, a queue and a time limit.
//!
//! At most `concurrency` solves run and at most `queue` more wait for a
//! permit; a solve beyond that is refused at once with `503 overloaded` and
//! `Retry-After` (load shedding: a flood queues no unbounded work). One
//! tenant may hold at most `per_tenant` of those places, so that a tenant
//! flooding the solvers is shed while the others still find room. The time
//! limit covers the wait for a permit and the solve. When it passes the
//! caller gets a 503 and nothing is committed (the core computes on copies),
//! and the solve is cancelled: the core's loops see the flag
//! ([`rssi_core::cancel`]) and return within one iteration, so its permit is
//! free again at once and its result is dropped.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;
use tracing::Instrument as _;

use rssi_core::cancel::CancelFlag;

use super::ServiceError;
use super::metrics::Metrics;
use crate::wire::EstimatorDto;
use crate::wire::problem::{Problem, ProblemCode};

#[derive(Debug, Clone)]
pub struct SolvePool {
    permits: Arc<Semaphore>,
    /// Running plus waiting solves.
    admitted: Arc<Semaphore>,
    /// Running plus waiting solves per tenant.
    tenants: Arc<Mutex<HashMap<String, usize>>>,
    per_tenant: usize,
    timeout: Duration,
    concurrency: usize,
    queue: usize,
    metrics: Arc<Metrics>,
}

impl SolvePool {
    /// `concurrency` solves at once, `queue` more waiting, each tenant at
    /// most `per_tenant` of them (0: half of them, at least `concurrency`).
    pub fn new(
        concurrency: usize,
        timeout: Duration,
        queue: usize,
        per_tenant: usize,
        metrics: Arc<Metrics>,
    ) -> Self {
        let concurrency = concurrency.max(1);
        Self {
            tenants: Arc::default(),
            per_tenant: if per_tenant == 0 {
                concurrency.max(concurrency.saturating_add(queue) / 2)
            } else {
                per_tenant
            },
            permits: Arc::new(Semaphore::new(concurrency)),
            admitted: Arc::new(Semaphore::new(concurrency.saturating_add(queue))),
            timeout,
            concurrency,
            queue,
            metrics,
        }
    }

    /// Run `work` for `tenant` on the blocking pool within the time limit,
    /// in the current tracing span.
    pub async fn run<T, F>(
        &self,
        tenant: &str,
        kind: &'static str,
        work: F,
    ) -> Result<T, ServiceError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        let span = tracing::Span::current();
        let Some(share) = TenantShare::take(&self.tenants, tenant, self.per_tenant) else {
            self.metrics.solve_shed();
            return Err(Problem::new(
                ProblemCode::Overloaded,
                format!(
                    "this tenant has {} solves running or waiting, its share of the solvers; nothing was stored, retry later",
                    self.per_tenant
                ),
            )
            .into());
        };
        let Ok(admission) = Arc::clone(&self.admitted).try_acquire_owned() else {
            self.metrics.solve_shed();
            return Err(Problem::new(
                ProblemCode::Overloaded,
                format!(
                    "{} solves are running or waiting, as many as this server queues; nothing was stored, retry later",
                    self.admitted_capacity()
                ),
            )
            .into());
        };
        let permits = Arc::clone(&self.permits);
        let metrics = Arc::clone(&self.metrics);
        let cancel = CancelFlag::new();
        let solve_cancel = cancel.clone();
        // However this call ends (the time limit, a dropped request, the
        // request deadline), the solve stops: nobody waits for it any more.
        let _cancel_on_drop = CancelOnDrop(cancel);
        let job = async move {
            let permit = permits
                .acquire_owned()
                .await
                .map_err(|e| ServiceError::internal(format!("solve semaphore closed: {e}")))?;
            tokio::task::spawn_blocking(move || {
                let _permits = (permit, admission, share);
                span.in_scope(|| {
                    let started = Instant::now();
                    let out = rssi_core::cancel::with_cancel(&solve_cancel, work);
                    let elapsed = started.elapsed();
                    metrics.observe_solve(kind, elapsed);
                    tracing::debug!(
                        solve.kind = kind,
                        solve.duration_ms = elapsed.as_secs_f64() * 1e3,
                        "solve finished"
                    );
                    out
                })
            })
            .await
            .map_err(|e| ServiceError::internal(format!("solve task failed: {e}")))
        };
        match tokio::time::timeout(self.timeout, job.in_current_span()).await {
            Ok(result) => result,
            Err(_) => {
                // Logged once, by the problem's response.
                self.metrics.solve_timed_out();
                Err(Problem::new(
                    ProblemCode::SolveTimeout,
                    format!(
                        "the {kind} solve did not finish within {} ms; nothing was stored, retry later",
                        self.timeout.as_millis()
                    ),
                )
                .into())
            }
        }
    }
}

/// A tenant's place among the admitted solves, given back when dropped.
struct TenantShare {
    tenants: Arc<Mutex<HashMap<String, usize>>>,
    tenant: String,
}

impl TenantShare {
    /// A place for `tenant`, or `None` when it holds `limit` already.
    fn take(
        tenants: &Arc<Mutex<HashMap<String, usize>>>,
        tenant: &str,
        limit: usize,
    ) -> Option<Self> {
        let mut map = tenants.lock().unwrap_or_else(PoisonError::into_inner);
        let held = map.entry(tenant.to_owned()).or_insert(0);
        if *held >= limit {
            return None;
        }
        *held += 1;
        Some(Self {
            tenants: Arc::clone(tenants),
            tenant: tenant.to_owned(),
        })
    }
}

impl Drop for TenantShare {
    fn drop(&mut self) {
        let mut map = self.tenants.lock().unwrap_or_else(PoisonError::into_inner);
        if let Some(held) = map.get_mut(&self.tenant) {
            *held = held.saturating_sub(1);
            if *held == 0 {
                map.remove(&self.tenant);
            }
        }
    }
}

/// Cancels its solve when dropped.
struct CancelOnDrop(CancelFlag);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

impl SolvePool {
    /// Solves that may run or wait at once.
    fn admitted_capacity(&self) -> usize {
        self.concurrency.saturating_add(self.queue)
    }
}

/// The `kind` label of a leg solve (metrics, logs).
pub fn solve_kind(estimator: EstimatorDto) -> &'static str {
    match estimator {
        EstimatorDto::Progressive => "leg_progressive",
        EstimatorDto::BatchMl => "leg_batch_ml",
        EstimatorDto::WeightedCentroid => "leg_weighted_centroid",
        EstimatorDto::Trilateration => "leg_trilateration",
    }
}
