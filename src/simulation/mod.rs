//! The simulator: a synthetic world standing in for the paper's ray-traced
//! campus (docs/METHOD.md §8), a virtual UAV flying a session through it, and
//! the one seeded trial draw. No service path uses it: it serves the
//! experiments, the tests, the benches and `rssi-locator fly`.
//!
//! - [`world`]: the hidden truth and its noise ([`World`], [`WorldConfig`]).
//! - [`flight`]: a closed-loop flight ([`fly_closed_loop`], [`FlightRecord`]).
//! - [`trial`]: source, starts and seeds of trial `t` ([`Trial::draw`]).

pub mod flight;
pub mod trial;
pub mod world;

pub use flight::{FlightRecord, fly_closed_loop};
pub use trial::{NEAR_START_MAX_M, NEAR_START_MIN_M, Trial};
pub use world::{
    NlosModel, ShadowingModel, SnrNoise, SnrReading, World, WorldConfig, apply_awgn_measured,
};
