//! The service's metrics, kept in one `prometheus-client` registry per
//! service instance (several servers in one process keep separate counts)
//! and encoded as OpenMetrics text.
//!
//! prometheus-client appends `_total` to a counter's samples: counters are
//! registered without it, so the exposed sample names are the documented ones
//! (`rssi_locator_legs_ingested_total`, …); the `# HELP`/`# TYPE` lines name
//! the family without the suffix, as OpenMetrics wants.

use std::sync::{Mutex, PoisonError};
use std::time::Duration;

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::{Registry, Unit};

use crate::storage::StatusCounts;

/// The media type of [`Metrics::render`]'s text (Prometheus scrapes it natively).
pub const OPENMETRICS_CONTENT_TYPE: &str =
    "application/openmetrics-text; version=1.0.0; charset=utf-8";

/// Upper bounds of the HTTP latency buckets, s.
const HTTP_BUCKETS_S: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
];
/// Upper bounds of the solve-time buckets, s.
const SOLVE_BUCKETS_S: &[f64] = &[
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];

/// Labels of the HTTP request metrics; `route` is the matched route template
/// (bounded cardinality), never the raw path.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct RequestLabels {
    method: String,
    route: String,
    status: u16,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct EstimatorLabels {
    estimator: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct KindLabels {
    kind: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct StatusLabels {
    status: &'static str,
}

#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ResultLabels {
    result: &'static str,
}

fn http_histogram() -> Histogram {
    Histogram::new(HTTP_BUCKETS_S.iter().copied())
}

fn solve_histogram() -> Histogram {
    Histogram::new(SOLVE_BUCKETS_S.iter().copied())
}

/// The service's counters and histograms.
#[derive(Debug)]
pub struct Metrics {
    /// Behind a lock only because the session gauges are set from the store
    /// just before each encoding: two scrapes at once must not interleave.
    registry: Mutex<Registry>,
    requests: Family<RequestLabels, Counter>,
    request_duration: Family<RequestLabels, Histogram, fn() -> Histogram>,
    sessions: Family<StatusLabels, Gauge>,
    sessions_active: Gauge,
    sessions_created: Family<EstimatorLabels, Counter>,
    legs_ingested: Family<EstimatorLabels, Counter>,
    legs_replayed: Counter,
    grid_cache_lookups: Family<ResultLabels, Counter>,
    solve_duration: Family<KindLabels, Histogram, fn() -> Histogram>,
    solve_timeouts: Counter,
    solves_shed: Counter,
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let metrics = Self {
            registry: Mutex::new(Registry::default()),
            requests: Family::default(),
            request_duration: Family::new_with_constructor(http_histogram),
            sessions: Family::default(),
            sessions_active: Gauge::default(),
            sessions_created: Family::default(),
            legs_ingested: Family::default(),
            legs_replayed: Counter::default(),
            grid_cache_lookups: Family::default(),
            solve_duration: Family::new_with_constructor(solve_histogram),
            solve_timeouts: Counter::default(),
            solves_shed: Counter::default(),
        };
        // Both results are exposed from the start, at 0, as before.
        for result in ["hit", "miss"] {
            drop(
                metrics
                    .grid_cache_lookups
                    .get_or_create(&ResultLabels { result }),
            );
        }
        metrics.register_all();
        metrics
    }

    fn register_all(&self) {
        let mut registry = self.registry.lock().unwrap_or_else(PoisonError::into_inner);
        let r = &mut *registry;
        r.register(
            "rssi_locator_http_requests",
            "HTTP requests answered, by method, route and status",
            self.requests.clone(),
        );
        r.register_with_unit(
            "rssi_locator_http_request_duration",
            "Time to answer an HTTP request, by method, route and status",
            Unit::Seconds,
            self.request_duration.clone(),
        );
        r.register(
            "rssi_locator_sessions",
            "Sessions in the store, by status",
            self.sessions.clone(),
        );
        r.register(
            "rssi_locator_sessions_active",
            "Sessions that take legs",
            self.sessions_active.clone(),
        );
        r.register(
            "rssi_locator_sessions_created",
            "Sessions created, by estimator",
            self.sessions_created.clone(),
        );
        r.register(
            "rssi_locator_legs_ingested",
            "Legs committed, by estimator (retries not counted)",
            self.legs_ingested.clone(),
        );
        r.register(
            "rssi_locator_legs_replayed",
            "Retried legs answered from the store",
            self.legs_replayed.clone(),
        );
        r.register(
            "rssi_locator_grid_cache_lookups",
            "Batch legs that found (hit) or rebuilt (miss) their session's grid sums in memory",
            self.grid_cache_lookups.clone(),
        );
        r.register_with_unit(
            "rssi_locator_solve_duration",
            "Compute time of a solve, by kind",
            Unit::Seconds,
            self.solve_duration.clone(),
        );
        r.register(
            "rssi_locator_solve_timeouts",
            "Solves answered 503 for the time limit",
            self.solve_timeouts.clone(),
        );
        r.register(
            "rssi_locator_solves_shed",
            "Solves answered 503 overloaded: the queue in front of the solvers was full",
            self.solves_shed.clone(),
        );
    }

    /// One HTTP request. `route` is the matched route template (bounded cardinality).
    pub fn observe_request(&self, method: &str, route: &str, status: u16, elapsed: Duration) {
        let labels = RequestLabels {
            method: method.to_owned(),
            route: route.to_owned(),
            status,
        };
        self.requests.get_or_create(&labels).inc();
        self.request_duration
            .get_or_create(&labels)
            .observe(elapsed.as_secs_f64());
    }

    /// One finished solve of `kind` (e.g. `leg_batch_ml`, `locate_pso_lm`).
    pub fn observe_solve(&self, kind: &'static str, elapsed: Duration) {
        self.solve_duration
            .get_or_create(&KindLabels { kind })
            .observe(elapsed.as_secs_f64());
    }

    pub fn leg_ingested(&self, estimator: &'static str) {
        self.legs_ingested
            .get_or_create(&EstimatorLabels { estimator })
            .inc();
    }

    pub fn leg_replayed(&self) {
        self.legs_replayed.inc();
    }

    /// A batch leg looked for its session's grid sums in memory.
    pub fn grid_cache_lookup(&self, hit: bool) {
        let result = if hit { "hit" } else { "miss" };
        self.grid_cache_lookups
            .get_or_create(&ResultLabels { result })
            .inc();
    }

    pub fn session_created(&self, estimator: &'static str) {
        self.sessions_created
            .get_or_create(&EstimatorLabels { estimator })
            .inc();
    }

    pub fn solve_timed_out(&self) {
        self.solve_timeouts.inc();
    }

    /// A solve refused because the queue in front of the solvers was full.
    pub fn solve_shed(&self) {
        self.solves_shed.inc();
    }

    /// The OpenMetrics text ([`OPENMETRICS_CONTENT_TYPE`], ending in `# EOF`);
    /// `sessions` comes from the store at scrape time.
    pub fn render(&self, sessions: StatusCounts) -> String {
        let registry = self.registry.lock().unwrap_or_else(PoisonError::into_inner);
        for (status, n) in [
            ("active", sessions.active),
            ("converged", sessions.converged),
            ("terminated", sessions.terminated),
        ] {
            self.sessions
                .get_or_create(&StatusLabels { status })
                .set(gauge_value(n));
        }
        self.sessions_active.set(gauge_value(sessions.active));
        let mut out = String::new();
        if let Err(e) = encode(&mut out, &registry) {
            // Writing into a String cannot fail; should the encoder refuse, say so.
            tracing::error!(error = %e, "could not encode the metrics");
        }
        out
    }
}

/// A store count as a gauge value (saturating: a count beyond `i64` is not real).
fn gauge_value<N: TryInto<i64>>(n: N) -> i64 {
    n.try_into().unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_is_cumulative() {
        let m = Metrics::new();
        m.observe_request("GET", "/healthz", 200, Duration::from_micros(500));
        m.observe_request("GET", "/healthz", 200, Duration::from_millis(30));
        let text = m.render(StatusCounts::default());
        assert!(text.contains(
            "rssi_locator_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"} 2"
        ));
        // prometheus-client writes `le` first among a bucket's labels.
        assert!(text.contains("rssi_locator_http_request_duration_seconds_bucket{le=\"0.001\",method=\"GET\",route=\"/healthz\",status=\"200\"} 1"));
        assert!(text.contains("rssi_locator_http_request_duration_seconds_bucket{le=\"0.05\",method=\"GET\",route=\"/healthz\",status=\"200\"} 2"));
        assert!(text.contains("rssi_locator_http_request_duration_seconds_bucket{le=\"+Inf\",method=\"GET\",route=\"/healthz\",status=\"200\"} 2"));
        assert!(text.contains("rssi_locator_sessions_active 0"));
    }

    #[test]
    fn two_instances_keep_separate_counts() {
        let (a, b) = (Metrics::new(), Metrics::new());
        a.leg_replayed();
        a.leg_replayed();
        b.leg_replayed();
        let count = |m: &Metrics| {
            m.render(StatusCounts::default()).lines().find_map(|l| {
                l.strip_prefix("rssi_locator_legs_replayed_total ")?
                    .parse::<u64>()
                    .ok()
            })
        };
        assert_eq!(count(&a), Some(2));
        assert_eq!(count(&b), Some(1));
    }
}
