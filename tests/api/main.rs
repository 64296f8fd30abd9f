//! End-to-end tests of the HTTP service: a real server on `127.0.0.1:0`
//! per test, driven with reqwest. One test binary, one module per concern.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

mod auth;
mod cli;
mod compat;
mod errors;
mod events;
mod examples;
mod export;
mod fair_use;
mod flights;
mod geodetic;
mod hardening;
mod map_export;
mod observability;
mod openapi;
mod sessions;
mod spec_strict;
mod storage_faults;
mod support;
mod ui;
