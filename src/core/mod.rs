//! The numerical core: channel model, simulator, solvers, fusion, planner and
//! the session state machine. It knows nothing of HTTP, JSON or storage.

pub mod baselines;
pub mod batch;
pub mod channel;
pub mod confidence;
pub mod config;
pub mod fusion;
pub mod geometry;
pub mod information;
pub mod leg;
pub mod lm;
pub mod planner;
pub mod pso;
pub mod rng;
pub mod session;
pub mod simulator;
