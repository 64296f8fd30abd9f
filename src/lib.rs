//! rssi-locator: progressive UAV localisation of radio interference sources.
//!
//! - [`core`]: the numerics (no HTTP, JSON or storage).
//! - [`experiments`]: the Monte Carlo evaluation (CSV tables, plots).
//! - [`storage`]: the session store trait and its engines.
//! - [`api`]: the HTTP service (axum, utoipa) and a typed client.
//! - [`cli`]: the `rssi-locator` command line.

pub mod api;
pub mod cli;
pub mod core;
pub mod experiments;
pub mod storage;
