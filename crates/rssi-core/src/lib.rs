//! The numerical core of rssi-locator: channel model, solvers (per-leg PSO +
//! Levenberg–Marquardt, batch maximum likelihood), confidence, Kalman fusion,
//! the planner and the session state machine.
//!
//! It is its own crate so that the dependency rule is a compile error: it
//! knows nothing of HTTP, JSON, async runtimes or storage (its only
//! dependencies are nalgebra, levenberg-marquardt, libm, serde's derives,
//! thiserror and pulp, the safe run-time choice of AVX2 behind [`simd`]).
//! The service, the simulator and the experiments build on it.

pub mod baselines;
pub mod batch;
pub mod bounded_log;
pub mod cancel;
pub mod channel;
pub mod cholesky;
pub mod confidence;
pub mod config;
pub mod fusion;
pub mod geometry;
pub mod information;
pub mod leg;
pub mod lm;
pub mod overhead;
pub mod planner;
pub mod pso;
pub mod rng;
pub mod session;
pub mod simd;
pub mod validation;
