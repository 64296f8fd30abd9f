//! Sessions that survive restarts: the real `rssi-locator serve`
//! binary on SQLite files in temporary directories, killed with SIGKILL in
//! the middle of a flight under load and restarted on the same file; and the
//! same against PostgreSQL (`#[ignore]`d, run by `.ci/run`, which starts a
//! server and sets `RSSI_LOCATOR_TEST_POSTGRES_URL`).

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

mod backup;
mod bench;
mod conflicts;
mod disk_full;
mod expiry;
mod legstore;
mod postgres;
mod restart;
mod support;
