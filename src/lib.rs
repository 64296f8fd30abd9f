//! rssi-locator: progressive UAV localisation of radio interference sources.
//!
//! - [`core`]: the numerics (no HTTP, JSON or storage).
//! - [`experiments`]: the Monte Carlo evaluation (CSV tables, plots).

pub mod core;
pub mod experiments;
