//! The coarse-to-fine batch search against a slow exhaustive reference: the
//! same minimum in at least 99.5 % of seeded solves (issue 14, item 1).

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/random_walk.rs"]
mod random_walk;

use random_walk::random_walk;
use rssi_core::batch::{BatchEstimate, BatchSolverConfig, estimate_batch};
use rssi_core::config::{BatchConfig, GridSearch, SessionConfig};
use rssi_core::geometry::{Point3, Sample};
use rssi_core::rng::SeededRng;
use rssi_locator::simulation::{World, WorldConfig};

/// Share of the solves that must find the reference's minimum.
const AGREEMENT: f64 = 0.995;
/// Two minima within this are one, m (LM stops at `xtol`, not at the bit).
const SAME_POINT_M: f64 = 0.5;
/// Or within this relative cost: in the flat valley of a short flight LM
/// stops (by `xtol`) up to this far above the reference's stop from another
/// start in the same basin (measured: 8e-5 at most among such pairs).
const SAME_COST: f64 = 1e-4;

/// A seeded flight over the default ROI: a source uniform in it, σ 2–6 dB,
/// 1–12 straight legs of 100 m (11 samples each) in random directions from
/// a random start.
fn flight(rng: &mut SeededRng) -> Vec<Sample> {
    let source = Point3::new(
        rng.uniform_in(-625.0, 625.0),
        rng.uniform_in(-625.0, 625.0),
        0.0,
    );
    let mut world_config = WorldConfig {
        source,
        ..WorldConfig::default()
    };
    world_config.channel.shadowing_sigma_db = rng.uniform_in(2.0, 6.0);
    let mut world = World::new(world_config, rng.next_seed());
    let legs = 1 + (rng.uniform() * 12.0) as usize;
    random_walk(&mut world, rng, legs)
}

/// `fast` reached the minimum `reference` found: no higher cost, or the same point.
fn agrees(fast: &BatchEstimate, reference: &BatchEstimate) -> bool {
    fast.cost <= reference.cost * (1.0 + SAME_COST) + 1e-9
        || fast.estimate.horizontal_distance_m(&reference.estimate) <= SAME_POINT_M
}

fn solve(samples: &[Sample], config: &SessionConfig, seed: u64) -> BatchEstimate {
    let mut rng = SeededRng::from_seed(seed);
    estimate_batch(
        samples,
        BatchSolverConfig::from_session(config),
        &[],
        &mut rng,
    )
}

/// Run `cases` seeded flights through both configurations; the share of agreement.
fn agreement(fast: &SessionConfig, reference: &SessionConfig, cases: u64, seed: u64) -> f64 {
    let mut rng = SeededRng::from_seed(seed);
    let mut agreed = 0;
    let mut disagreements = Vec::new();
    for case in 0..cases {
        let samples = flight(&mut rng);
        let f = solve(&samples, fast, case);
        let r = solve(&samples, reference, case);
        if agrees(&f, &r) {
            agreed += 1;
        } else {
            disagreements.push((case, samples.len(), f.cost, r.cost));
        }
    }
    let share = agreed as f64 / cases as f64;
    println!(
        "agreement {agreed}/{cases}; disagreements (case, samples, cost, reference cost): {disagreements:?}"
    );
    share
}

#[test]
fn coarse_to_fine_finds_the_minimum_of_a_dense_grid_and_lm() {
    // The plain i.i.d. least-squares fit, so that both minimise one cost.
    let mut fast = SessionConfig::default();
    fast.batch.estimate_decorrelation = false;
    fast.batch.grid_search = GridSearch::CoarseToFine;
    // The slow exhaustive reference: twice the default grid, twice the starts.
    let mut reference = fast;
    reference.batch.grid_search = GridSearch::Exhaustive;
    reference.batch.grid_points_per_axis = 96;
    reference.batch.multistarts = 16;
    let share = agreement(&fast, &reference, 400, 14);
    assert!(share >= AGREEMENT, "agreement {share}");
}

#[test]
fn the_coarse_solve_agrees_with_the_exhaustive_default() {
    // With the whitened refit (decorrelation estimated from the residuals,
    // `estimate_decorrelation`), which starts again from every start; the
    // default i.i.d. fit is the test above.
    let mut fast = SessionConfig::default();
    fast.batch.estimate_decorrelation = true;
    fast.batch.grid_search = GridSearch::CoarseToFine;
    let mut exhaustive = fast;
    exhaustive.batch.grid_search = GridSearch::Exhaustive;
    let share = agreement(&fast, &exhaustive, 400, 15);
    assert!(share >= AGREEMENT, "agreement {share}");
}

/// `RSSI_LOCATOR_SWEEP=1`: the agreement of coarse grids and start counts
/// (a measurement for choosing the defaults, not a check).
#[test]
fn sweep_of_coarse_settings() {
    if std::env::var_os("RSSI_LOCATOR_SWEEP").is_none() {
        return;
    }
    let mut reference = SessionConfig::default();
    reference.batch.estimate_decorrelation = false;
    reference.batch.grid_search = GridSearch::Exhaustive;
    reference.batch.grid_points_per_axis = 96;
    reference.batch.multistarts = 16;
    for (points, starts) in [(16, 4), (16, 8), (24, 4), (24, 8), (32, 6), (48, 8)] {
        let mut fast = reference;
        fast.batch.grid_search = GridSearch::CoarseToFine;
        fast.batch.grid_points_per_axis = 48;
        fast.batch.coarse_grid_fraction = points as f64 / 48.0;
        fast.batch.coarse_multistarts = starts;
        let share = agreement(&fast, &reference, 400, 14);
        println!("coarse {points} x {points}, {starts} starts: {share}");
    }
}

#[test]
fn a_stored_configuration_without_the_setting_keeps_the_exhaustive_search() {
    // Whatever the rest of the stored configuration says, a missing
    // `grid_search` is the search that existed before the setting.
    let coarse = BatchConfig {
        grid_search: GridSearch::CoarseToFine,
        ..BatchConfig::default()
    };
    let mut stored = serde_json::to_value(coarse).unwrap();
    stored.as_object_mut().unwrap().remove("grid_search");
    let read: BatchConfig = serde_json::from_value(stored).unwrap();
    assert_eq!(read.grid_search, GridSearch::Exhaustive);
    assert_eq!(BatchConfig::default().grid_search, GridSearch::Exhaustive);
}
