//! Numerical work off the async threads: `spawn_blocking`, bounded by a
//! fair scheduler, a queue and a time limit.
//!
//! At most `concurrency` solves run and at most `queue` more wait for a
//! solver; a solve beyond that is refused at once with `503 overloaded` and
//! `Retry-After` (load shedding: a flood queues no unbounded work). One
//! tenant may hold at most `per_tenant` of those places, so that a tenant
//! flooding the solvers is shed while the others still find room.
//!
//! When a solver frees, it goes to a waiting solve of the tenant that has
//! used the least solver time recently (least attained service: the sum of
//! its solve durations, each decayed by `exp(-age / usage_decay)`), ties
//! first come, first served; a tenant already running its fair share of the
//! solvers (`ceil(concurrency / tenants running or waiting)`) is passed over
//! while a tenant below its share waits. A solver is never left idle while a
//! solve waits.
//!
//! The time limit covers the wait for a solver and the solve. When it passes
//! the caller gets a 503 and nothing is committed (the core computes on
//! copies), and the solve is cancelled: a waiting one leaves the wait list at
//! once, a running one sees the flag ([`rssi_core::cancel`]) in the core's
//! loops and returns within one iteration, so its solver is free again at
//! once and its result is dropped. A request dropped while its solve waits
//! or runs is treated the same way.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

use tokio::sync::{Semaphore, oneshot};
use tracing::Instrument as _;

use rssi_core::cancel::CancelFlag;

use super::ServiceError;
use super::metrics::Metrics;
use crate::wire::EstimatorDto;
use crate::wire::problem::{Problem, ProblemCode};

/// Default time constant of a tenant's decayed solver time: what it used
/// about this long ago counts `1/e` of what it uses now.
pub const DEFAULT_SOLVE_USAGE_DECAY: Duration = Duration::from_secs(10);
/// A tenant with nothing running or waiting is forgotten once its last
/// solve is this many decay constants old (its usage is below `e^-8`, 0.03 %,
/// of what it was).
const FORGET_AFTER_DECAY_CONSTANTS: u32 = 8;

#[derive(Debug, Clone)]
pub struct SolvePool {
    scheduler: Arc<Scheduler>,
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

/// How many solves run and wait, and per tenant (for tests and metrics).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PoolLoad {
    /// Solves holding a solver.
    pub running: usize,
    /// Solves waiting for one.
    pub waiting: usize,
    /// Places of the admission bound in use (running plus waiting, a
    /// place being freed included).
    pub admitted: usize,
}

impl SolvePool {
    /// `concurrency` solves at once, `queue` more waiting, each tenant at
    /// most `per_tenant` of them (0: half of them, at least `concurrency`);
    /// solver time decays with [`DEFAULT_SOLVE_USAGE_DECAY`].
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
            scheduler: Arc::new(Scheduler::new(concurrency, DEFAULT_SOLVE_USAGE_DECAY)),
            admitted: Arc::new(Semaphore::new(concurrency.saturating_add(queue))),
            timeout,
            concurrency,
            queue,
            metrics,
        }
    }

    /// The same pool with solver time decaying with time constant `decay`
    /// (at least 1 ms).
    #[must_use]
    pub fn with_usage_decay(mut self, decay: Duration) -> Self {
        self.scheduler = Arc::new(Scheduler::new(self.concurrency, decay));
        self
    }

    /// Solves running, waiting and admitted now.
    pub fn load(&self) -> PoolLoad {
        let (running, waiting) = self.scheduler.counts();
        PoolLoad {
            running,
            waiting,
            admitted: self
                .admitted_capacity()
                .saturating_sub(self.admitted.available_permits()),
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
        let scheduler = Arc::clone(&self.scheduler);
        let tenant = tenant.to_owned();
        let metrics = Arc::clone(&self.metrics);
        let cancel = CancelFlag::new();
        let solve_cancel = cancel.clone();
        // However this call ends (the time limit, a dropped request, the
        // request deadline), the solve stops: nobody waits for it any more.
        let _cancel_on_drop = CancelOnDrop(cancel);
        let job = async move {
            let mut permit = Scheduler::acquire(&scheduler, tenant).await?;
            tokio::task::spawn_blocking(move || {
                span.in_scope(|| {
                    let started = Instant::now();
                    let out = rssi_core::cancel::with_cancel(&solve_cancel, work);
                    let elapsed = started.elapsed();
                    // The solver is the tenant's until here: its time counts.
                    permit.used(elapsed);
                    drop((permit, admission, share));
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

/// Who gets the next free solver: a wait list under a mutex, each waiter
/// woken through its own oneshot channel with the solver's [`RunPermit`].
#[derive(Debug)]
struct Scheduler {
    concurrency: usize,
    decay: Duration,
    state: Mutex<SchedulerState>,
}

#[derive(Debug, Default)]
struct SchedulerState {
    running: usize,
    next_ticket: u64,
    /// In arrival order (tickets increase).
    waiters: Vec<Waiter>,
    tenants: HashMap<String, TenantUsage>,
}

#[derive(Debug)]
struct Waiter {
    ticket: u64,
    tenant: String,
    wake: oneshot::Sender<RunPermit>,
}

#[derive(Debug, Default)]
struct TenantUsage {
    running: usize,
    waiting: usize,
    /// Decayed solver time, seconds, as of `at`.
    used_s: f64,
    at: Option<Instant>,
}

impl TenantUsage {
    /// Decayed solver time at `now`, seconds.
    fn used_at(&self, now: Instant, decay: Duration) -> f64 {
        self.at.map_or(0.0, |at| {
            let age = now.saturating_duration_since(at).as_secs_f64();
            self.used_s * (-age / decay.as_secs_f64()).exp()
        })
    }

    fn add(&mut self, now: Instant, decay: Duration, used: Duration) {
        self.used_s = self.used_at(now, decay) + used.as_secs_f64();
        self.at = Some(now);
    }

    fn idle(&self) -> bool {
        self.running == 0 && self.waiting == 0
    }
}

/// A solver held by a tenant; dropping it frees the solver and hands it on.
#[derive(Debug)]
struct RunPermit {
    scheduler: Arc<Scheduler>,
    tenant: String,
    used: Duration,
}

impl RunPermit {
    /// The solver time to charge the tenant when this permit drops.
    fn used(&mut self, elapsed: Duration) {
        self.used = elapsed;
    }
}

impl Drop for RunPermit {
    fn drop(&mut self) {
        self.scheduler.release(&self.tenant, self.used);
    }
}

/// A queued solve's place in the wait list, removed when dropped (the
/// solve timed out or its request was dropped before it got a solver).
struct WaitGuard {
    scheduler: Arc<Scheduler>,
    ticket: u64,
}

impl Drop for WaitGuard {
    fn drop(&mut self) {
        self.scheduler.leave(self.ticket);
    }
}

impl Scheduler {
    fn new(concurrency: usize, decay: Duration) -> Self {
        Self {
            concurrency: concurrency.max(1),
            decay: decay.max(Duration::from_millis(1)),
            state: Mutex::default(),
        }
    }

    fn lock(&self) -> MutexGuard<'_, SchedulerState> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn counts(&self) -> (usize, usize) {
        let state = self.lock();
        (state.running, state.waiters.len())
    }

    /// A solver for `tenant`, once the scheduler gives it one.
    async fn acquire(this: &Arc<Self>, tenant: String) -> Result<RunPermit, ServiceError> {
        let (wake, woken) = oneshot::channel();
        let ticket = {
            let mut state = this.lock();
            let ticket = state.next_ticket;
            state.next_ticket += 1;
            state.tenants.entry(tenant.clone()).or_default().waiting += 1;
            state.waiters.push(Waiter {
                ticket,
                tenant,
                wake,
            });
            ticket
        };
        let _place = WaitGuard {
            scheduler: Arc::clone(this),
            ticket,
        };
        this.dispatch();
        // Dropped here (time limit, request gone): `_place` leaves the list;
        // a permit sent meanwhile is dropped with the channel and frees its
        // solver.
        woken
            .await
            .map_err(|e| ServiceError::internal(format!("solve scheduler dropped a waiter: {e}")))
    }

    /// A waiter gone before it got a solver leaves the list.
    fn leave(&self, ticket: u64) {
        let mut state = self.lock();
        if let Some(at) = state.waiters.iter().position(|w| w.ticket == ticket) {
            let gone = state.waiters.remove(at);
            Self::forget_waiting(&mut state, &gone.tenant);
        }
    }

    fn forget_waiting(state: &mut SchedulerState, tenant: &str) {
        if let Some(usage) = state.tenants.get_mut(tenant) {
            usage.waiting = usage.waiting.saturating_sub(1);
        }
    }

    /// A solver freed by `tenant` after `used` of solver time.
    fn release(self: &Arc<Self>, tenant: &str, used: Duration) {
        {
            let mut state = self.lock();
            state.running = state.running.saturating_sub(1);
            let now = Instant::now();
            if let Some(usage) = state.tenants.get_mut(tenant) {
                usage.running = usage.running.saturating_sub(1);
                usage.add(now, self.decay, used);
            }
            let forget = self.decay.saturating_mul(FORGET_AFTER_DECAY_CONSTANTS);
            state.tenants.retain(|_, usage| {
                !usage.idle()
                    || usage
                        .at
                        .is_some_and(|at| now.saturating_duration_since(at) < forget)
            });
        }
        self.dispatch();
    }

    /// Hand free solvers to the chosen waiters. The permits are sent with
    /// the lock released: a waiter gone meanwhile drops its permit, which
    /// frees the solver again (and dispatches anew).
    fn dispatch(self: &Arc<Self>) {
        let mut grants = Vec::new();
        {
            let mut state = self.lock();
            let now = Instant::now();
            while state.running < self.concurrency {
                let Some(at) = Self::next(&state, self.concurrency, self.decay, now) else {
                    break;
                };
                let waiter = state.waiters.remove(at);
                state.running += 1;
                let usage = state.tenants.entry(waiter.tenant.clone()).or_default();
                usage.waiting = usage.waiting.saturating_sub(1);
                usage.running += 1;
                grants.push(waiter);
            }
        }
        for waiter in grants {
            let permit = RunPermit {
                scheduler: Arc::clone(self),
                tenant: waiter.tenant,
                used: Duration::ZERO,
            };
            // A receiver gone: the permit comes back and is dropped here.
            drop(waiter.wake.send(permit));
        }
    }

    /// The index of the waiter to run next: tenants below their fair share
    /// first, then the least decayed solver time, then the earliest arrival.
    fn next(
        state: &SchedulerState,
        concurrency: usize,
        decay: Duration,
        now: Instant,
    ) -> Option<usize> {
        let active = state.tenants.values().filter(|u| !u.idle()).count().max(1);
        let share = concurrency.div_ceil(active);
        let key = |w: &Waiter| {
            state.tenants.get(&w.tenant).map_or((false, 0.0), |u| {
                (u.running >= share, u.used_at(now, decay))
            })
        };
        let mut best: Option<(usize, (bool, f64))> = None;
        for (at, waiter) in state.waiters.iter().enumerate() {
            let candidate = key(waiter);
            // Strictly better only: among equals the earlier arrival stays.
            let better = best.is_none_or(|(_, (full, used))| {
                (candidate.0, candidate.1)
                    .partial_cmp(&(full, used))
                    .is_some_and(std::cmp::Ordering::is_lt)
            });
            if better {
                best = Some((at, candidate));
            }
        }
        best.map(|(at, _)| at)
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

#[cfg(test)]
mod tests {
    use super::*;

    const DECAY: Duration = Duration::from_secs(10);

    /// A wait list of `waiters` (tenant names, in arrival order) with each
    /// tenant's running solves and solver time (seconds, as of `now`).
    fn state(now: Instant, usage: &[(&str, usize, f64)], waiters: &[&str]) -> SchedulerState {
        let mut state = SchedulerState::default();
        for &(tenant, running, used_s) in usage {
            state.running += running;
            state.tenants.insert(
                tenant.to_owned(),
                TenantUsage {
                    running,
                    waiting: 0,
                    used_s,
                    at: Some(now),
                },
            );
        }
        for tenant in waiters {
            let (wake, _) = oneshot::channel();
            let ticket = state.next_ticket;
            state.next_ticket += 1;
            state
                .tenants
                .entry((*tenant).to_owned())
                .or_default()
                .waiting += 1;
            state.waiters.push(Waiter {
                ticket,
                tenant: (*tenant).to_owned(),
                wake,
            });
        }
        state
    }

    fn chosen(state: &SchedulerState, concurrency: usize, now: Instant) -> Option<&str> {
        Scheduler::next(state, concurrency, DECAY, now).map(|at| state.waiters[at].tenant.as_str())
    }

    #[test]
    fn the_tenant_with_the_least_solver_time_goes_first_whatever_its_arrival() {
        let now = Instant::now();
        let s = state(
            now,
            &[("heavy", 0, 5.0), ("light", 0, 0.2), ("busy", 1, 9.0)],
            &["heavy", "heavy", "light", "heavy"],
        );
        assert_eq!(chosen(&s, 2, now), Some("light"));
    }

    #[test]
    fn among_equal_solver_times_the_earliest_arrival_goes_first() {
        let now = Instant::now();
        let s = state(now, &[("b", 0, 1.0), ("a", 0, 1.0)], &["b", "a", "b"]);
        let at = Scheduler::next(&s, 1, DECAY, now);
        assert_eq!(at, Some(0), "the first of the list");
        let fresh = state(now, &[], &["new-1", "new-2"]);
        assert_eq!(chosen(&fresh, 1, now), Some("new-1"));
    }

    #[test]
    fn a_tenant_at_its_fair_share_is_passed_over_while_another_waits_below_it() {
        let now = Instant::now();
        // Two solvers, two tenants: a share of one each. `a` has used less
        // but runs one already; `b` runs none.
        let s = state(now, &[("a", 1, 0.1), ("b", 0, 3.0)], &["a", "b"]);
        assert_eq!(chosen(&s, 2, now), Some("b"));
        // Alone, a tenant may take every solver (none is left idle).
        let alone = state(now, &[("a", 1, 0.1)], &["a"]);
        assert_eq!(chosen(&alone, 2, now), Some("a"));
        // Above its share while the others are above theirs too: the least
        // used still gets the free solver.
        let all_full = state(
            now,
            &[("a", 2, 0.5), ("b", 2, 0.1), ("c", 1, 0.0), ("d", 1, 0.0)],
            &["a", "b"],
        );
        assert_eq!(chosen(&all_full, 7, now), Some("b"));
    }

    #[test]
    fn solver_time_decays_with_its_time_constant() {
        let then = Instant::now();
        let mut usage = TenantUsage::default();
        usage.add(then, DECAY, Duration::from_secs(4));
        let later = then + DECAY;
        let left = usage.used_at(later, DECAY);
        assert!((left - 4.0 / std::f64::consts::E).abs() < 1e-9, "{left}");
        usage.add(later, DECAY, Duration::from_secs(1));
        assert!((usage.used_s - (left + 1.0)).abs() < 1e-9);
        // An older heavy use falls below a recent light one in time.
        let with_old = |now: Instant| {
            let mut s = state(now, &[("light", 0, 1.0)], &["old", "light"]);
            if let Some(old) = s.tenants.get_mut("old") {
                old.used_s = 20.0;
                old.at = Some(then);
            }
            s
        };
        // One constant on, 20 s is 7.4 s: still heavier than 1 s now.
        assert_eq!(chosen(&with_old(later), 1, later), Some("light"));
        // Four constants on it is 0.37 s: lighter than 1 s now.
        let four = then + DECAY * 4;
        assert_eq!(chosen(&with_old(four), 1, four), Some("old"));
    }

    async fn until(what: &str, pool: &SolvePool, holds: impl Fn(PoolLoad) -> bool) {
        let started = Instant::now();
        while !holds(pool.load()) {
            assert!(
                started.elapsed() < Duration::from_secs(10),
                "{what}: {:?}",
                pool.load()
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn waiters_dropped_while_queued_leave_the_list_and_leak_nothing() {
        let pool = SolvePool::new(1, Duration::from_secs(30), 4, 0, Arc::new(Metrics::new()));
        let (release, gate) = std::sync::mpsc::channel::<()>();
        let busy = {
            let pool = pool.clone();
            tokio::spawn(async move {
                pool.run("busy", "test", move || {
                    let _ = gate.recv();
                })
                .await
            })
        };
        until("the solver busy", &pool, |l| l.running == 1).await;
        // A request dropped while it waits (its task aborted) ...
        let aborted = {
            let pool = pool.clone();
            tokio::spawn(async move { pool.run("a", "test", || ()).await })
        };
        // ... and one whose caller gave up after 50 ms.
        let gave_up =
            tokio::time::timeout(Duration::from_millis(50), pool.run("b", "test", || ())).await;
        assert!(gave_up.is_err(), "it waited, the solver being busy");
        until("one waiting", &pool, |l| l.waiting == 1).await;
        aborted.abort();
        assert!(aborted.await.unwrap_err().is_cancelled());
        assert_eq!(
            pool.load(),
            PoolLoad {
                running: 1,
                waiting: 0,
                admitted: 1
            },
            "both left the wait list and gave their places back"
        );
        release.send(()).unwrap();
        assert!(busy.await.unwrap().is_ok());
        until("all free", &pool, |l| l == PoolLoad::default()).await;
        // Every place is there again: one solver and four waiting.
        let (release, gate) = std::sync::mpsc::channel::<()>();
        let gate = Arc::new(Mutex::new(gate));
        let mut held = Vec::new();
        for k in 0..5 {
            let pool = pool.clone();
            let gate = Arc::clone(&gate);
            held.push(tokio::spawn(async move {
                pool.run(&format!("t{k}"), "test", move || {
                    let _ = gate.lock().map(|g| g.recv());
                })
                .await
            }));
        }
        until("five admitted", &pool, |l| {
            l.admitted == 5 && l.waiting == 4
        })
        .await;
        for _ in 0..5 {
            release.send(()).unwrap();
        }
        for h in held {
            assert!(h.await.unwrap().is_ok());
        }
        assert_eq!(pool.load(), PoolLoad::default());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_admission_bound_holds_under_a_burst() {
        // One solver, three waiting places, no tenant limit in the way.
        let pool = SolvePool::new(1, Duration::from_secs(30), 3, 100, Arc::new(Metrics::new()));
        let (release, gate) = std::sync::mpsc::channel::<()>();
        let gate = Arc::new(Mutex::new(gate));
        let mut calls = Vec::new();
        for k in 0..10 {
            let pool = pool.clone();
            let gate = Arc::clone(&gate);
            calls.push(tokio::spawn(async move {
                pool.run(&format!("t{k}"), "test", move || {
                    let _ = gate.lock().map(|g| g.recv());
                })
                .await
            }));
        }
        until("four admitted", &pool, |l| l.admitted == 4).await;
        // The six others were refused at once, while the four are held.
        let mut shed = 0;
        let mut pending = Vec::new();
        for call in calls {
            if call.is_finished() {
                let err = call.await.unwrap().unwrap_err();
                assert_eq!(Problem::from(err).code, ProblemCode::Overloaded);
                shed += 1;
            } else {
                pending.push(call);
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
        assert_eq!(pool.load().running, 1);
        assert_eq!(pool.load().waiting, 3);
        for _ in 0..pending.len() {
            release.send(()).unwrap();
        }
        let mut served = 0;
        for call in pending {
            if call.await.unwrap().is_ok() {
                served += 1;
            } else {
                shed += 1;
            }
        }
        assert_eq!((served, shed), (4, 6));
        assert_eq!(pool.load(), PoolLoad::default());
    }
}
