//! rssi-locator: progressive UAV localisation of radio interference sources.
//!
//! - `rssi_core` (crate `crates/rssi-core`): the numerics (no HTTP, JSON, async or storage).
//! - [`simulation`]: the synthetic world, the virtual UAV and the one trial draw.
//! - [`experiments`]: the Monte Carlo evaluation (CSV tables, plots).
//! - [`geodesy`]: WGS84 latitude/longitude to and from a session's ENU frame, map exports.
//! - [`wire`]: the JSON contract (shapes, OpenAPI schemas, problem documents).
//! - [`service`]: the use cases (sessions, legs, locate, export/import/replay), no HTTP.
//! - [`http`]: the axum server over the use cases (router, extractors, middleware).
//! - [`client`]: a typed client of the API (used by `rssi-locator fly` and the tests).
//! - [`storage`]: the session store trait and its engines.
//! - [`auth`]: API keys, tenants, roles, per-tenant rate limits.
//! - [`cli`]: the `rssi-locator` command line.

pub mod auth;
pub mod cli;
pub mod client;
pub mod experiments;
pub mod geodesy;
pub mod http;
pub mod service;
pub mod simulation;
pub mod storage;
pub mod wire;
