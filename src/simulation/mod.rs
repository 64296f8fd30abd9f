//! The simulator: a synthetic world standing in for the paper's ray-traced
//! campus (docs/METHOD.md §8), a virtual UAV flying a session through it, and
//! the one seeded trial draw. No service path uses it: it serves the
//! experiments, the tests, the benches and `rssi-locator fly`.
//!
//! - [`world`]: the hidden truth and its noise ([`World`], [`WorldConfig`]).
//! - [`flight`]: a closed-loop flight ([`fly_closed_loop`], [`FlightRecord`]).
//! - [`trial`]: source, starts and seeds of trial `t` ([`Trial::draw`]), and
//!   the realistic trials of issue 15 ([`RealisticTrial::draw`] under
//!   [`RealisticConditions`]).

pub mod flight;
pub mod trial;
pub mod world;

pub use flight::{FlightRecord, fly_closed_loop, fly_realistic};
pub use trial::{
    NEAR_START_MAX_M, NEAR_START_MIN_M, REALISTIC_KEEP_OUT_M, REALISTIC_ROI, RealisticConditions,
    RealisticTrial, Route, Trial, keep_out_polygon,
};
pub use world::{
    CorrelatedField, NlosModel, OverheadNull, RealisticEffects, RepeatedHovers, ShadowingModel,
    SnrNoise, SnrReading, World, WorldConfig, apply_awgn_measured,
};
