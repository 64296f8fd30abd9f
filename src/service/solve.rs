//! Numerical work off the async threads: `spawn_blocking`, bounded by a
//! semaphore and a time limit.
//!
//! The limit covers the wait for a permit and the solve. When it passes the
//! caller gets a 503 and nothing is committed (the core computes on copies);
//! the blocking thread cannot be interrupted, so it finishes its solve, keeps
//! its permit until then, and its result is dropped. The permits therefore
//! bound the CPU the solver takes even under a flood of timed-out requests.

use std::sync::Arc;
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;
use tracing::Instrument as _;

use super::ServiceError;
use super::metrics::Metrics;
use crate::wire::EstimatorDto;
use crate::wire::problem::{Problem, ProblemCode};

#[derive(Debug, Clone)]
pub struct SolvePool {
    permits: Arc<Semaphore>,
    timeout: Duration,
    metrics: Arc<Metrics>,
}

impl SolvePool {
    pub fn new(concurrency: usize, timeout: Duration, metrics: Arc<Metrics>) -> Self {
        Self {
            permits: Arc::new(Semaphore::new(concurrency.max(1))),
            timeout,
            metrics,
        }
    }

    /// Run `work` on the blocking pool within the time limit, in the current tracing span.
    pub async fn run<T, F>(&self, kind: &'static str, work: F) -> Result<T, ServiceError>
    where
        F: FnOnce() -> T + Send + 'static,
        T: Send + 'static,
    {
        let span = tracing::Span::current();
        let permits = Arc::clone(&self.permits);
        let metrics = Arc::clone(&self.metrics);
        let job = async move {
            let permit = permits
                .acquire_owned()
                .await
                .map_err(|e| ServiceError::internal(format!("solve semaphore closed: {e}")))?;
            tokio::task::spawn_blocking(move || {
                let _permit = permit;
                span.in_scope(|| {
                    let started = Instant::now();
                    let out = work();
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

/// The `kind` label of a leg solve (metrics, logs).
pub fn solve_kind(estimator: EstimatorDto) -> &'static str {
    match estimator {
        EstimatorDto::Progressive => "leg_progressive",
        EstimatorDto::BatchMl => "leg_batch_ml",
        EstimatorDto::WeightedCentroid => "leg_weighted_centroid",
        EstimatorDto::Trilateration => "leg_trilateration",
    }
}
