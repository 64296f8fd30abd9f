//! The batch solver of a session's settings, as the core's tests call it
//! (included with `#[path]` by tests/core_efficiency.rs, tests/core_oracles.rs
//! and tests/core_robust.rs).

use rssi_core::batch::BatchSolverConfig;
use rssi_core::config::SessionConfig;

/// The batch solver settings of `config`.
pub fn solver(config: &SessionConfig) -> BatchSolverConfig<'_> {
    BatchSolverConfig::from_session(config)
}
