//! rssi-locator: progressive UAV localisation of radio interference sources.
//!
//! - [`core`]: the numerics (no HTTP, JSON or storage).

pub mod core;
