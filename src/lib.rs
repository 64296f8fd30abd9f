//! rssi-locator: progressive UAV localisation of radio interference sources.
//!
//! - `rssi_core` (crate `crates/rssi-core`): the numerics (no HTTP, JSON, async or storage).
//! - [`simulation`]: the synthetic world, the virtual UAV and the one trial draw.
//! - [`experiments`]: the Monte Carlo evaluation (CSV tables, plots).
//! - [`storage`]: the session store trait and its engines.
//! - [`api`]: the HTTP service (axum, utoipa) and a typed client.
//! - [`cli`]: the `rssi-locator` command line.

pub mod api;
pub mod cli;
pub mod experiments;
pub mod simulation;
pub mod storage;
