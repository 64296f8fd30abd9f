//! Criterion benchmarks of the numerical core: one per-leg solve (11
//! samples), one batch solve over 11–330 samples (the exhaustive grid, the
//! default, and the coarse-to-fine option), one over 110 samples under
//! correlated shadowing with and without the structure allowance, the
//! incremental batch solve
//! of a session's 30th leg, a whole 30-leg session.
//! Figures and machine: docs/PERFORMANCE.md. Run: `cargo bench --bench core`.

use std::hint::black_box;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use rssi_core::batch::{BatchSolverConfig, GridCache, estimate_batch, estimate_batch_with_cache};
use rssi_core::config::{EstimatorKind, GridSearch, PlanningMode, SessionConfig};
use rssi_core::geometry::{Point3, Sample};
use rssi_core::leg::{LegSolverConfig, estimate_leg};
use rssi_core::rng::SeededRng;
use rssi_core::session::Session;
use rssi_locator::simulation::{ShadowingModel, World, WorldConfig, fly_closed_loop};

fn world() -> WorldConfig {
    WorldConfig {
        source: Point3::new(180.0, -240.0, 0.0),
        ..WorldConfig::default()
    }
}

fn start() -> Point3 {
    Point3::new(-400.0, 350.0, 0.0)
}

/// The samples of the first `legs` legs of a seeded batch-ML flight on the
/// paper's path (100 m legs of 11 samples, so the sizes stay fixed).
fn flown_samples(legs: usize) -> Vec<Sample> {
    flown_samples_in(world(), legs)
}

/// [`flown_samples`] in the world `config`.
fn flown_samples_in(config: WorldConfig, legs: usize) -> Vec<Sample> {
    let mut session_config = SessionConfig::default();
    session_config.termination.set_max_legs(legs);
    session_config.planner.mode = PlanningMode::TowardEstimate;
    let mut session = Session::new(session_config, start(), 7).expect("valid config");
    let mut w = World::new(config, 8);
    let record = fly_closed_loop(&mut session, &mut w).expect("valid legs");
    record.legs.concat()
}

fn per_leg(c: &mut Criterion) {
    let config = SessionConfig::default();
    let leg = flown_samples(1);
    assert_eq!(leg.len(), 11);
    let solver = LegSolverConfig::from_session(&config);
    c.bench_function("per_leg_pso_lm_11_samples", |b| {
        let mut rng = SeededRng::from_seed(1);
        b.iter(|| estimate_leg(black_box(&leg), solver, None, &mut rng))
    });
}

/// The default configuration with the grid searched by `search`.
fn searched(search: GridSearch) -> SessionConfig {
    let mut config = SessionConfig::default();
    config.batch.grid_search = search;
    config
}

/// Suffix of a benchmark of the coarse-to-fine option (none: the default search).
fn suffix(search: GridSearch) -> &'static str {
    match search {
        GridSearch::Exhaustive => "",
        GridSearch::CoarseToFine => "_coarse_to_fine",
    }
}

fn batch(c: &mut Criterion) {
    for search in [GridSearch::CoarseToFine, GridSearch::Exhaustive] {
        let config = searched(search);
        let solver = BatchSolverConfig::from_session(&config);
        for legs in [1, 3, 10, 30] {
            let samples = flown_samples(legs);
            let name = format!("batch_ml_{}_samples{}", samples.len(), suffix(search));
            c.bench_function(&name, |b| {
                let mut rng = SeededRng::from_seed(1);
                b.iter(|| estimate_batch(black_box(&samples), solver, &[], &mut rng))
            });
        }
    }
}

/// A fresh batch solve over 10 legs (110 samples) flown under 50 m
/// correlated shadowing, whose fit finds the structure: with the default
/// structure allowance and without it (what the allowance costs).
fn structured(c: &mut Criterion) {
    let correlated = WorldConfig {
        shadowing: ShadowingModel::Correlated {
            decorrelation_m: 50.0,
        },
        ..world()
    };
    let samples = flown_samples_in(correlated, 10);
    let mut without = SessionConfig::default();
    without.batch.structure_allowance = false;
    for (config, suffix) in [
        (SessionConfig::default(), ""),
        (without, "_without_structure_allowance"),
    ] {
        let solver = BatchSolverConfig::from_session(&config);
        let fit = estimate_batch(&samples, solver, &[], &mut SeededRng::from_seed(1));
        assert_eq!(
            fit.structure_allowance_factor.is_some(),
            config.batch.structure_allowance,
            "the fit finds a structure to allow for"
        );
        let name = format!("batch_ml_{}_samples_correlated{suffix}", samples.len());
        c.bench_function(&name, |b| {
            let mut rng = SeededRng::from_seed(1);
            b.iter(|| estimate_batch(black_box(&samples), solver, &[], &mut rng))
        });
    }
}

/// Leg 30 of a batch session: the grid sums hold legs 1–29, the previous
/// estimate is an extra start (what `Session` does on every leg).
fn incremental(c: &mut Criterion) {
    let samples = flown_samples(30);
    let before = samples.len() - 11;
    for search in [GridSearch::CoarseToFine, GridSearch::Exhaustive] {
        let config = searched(search);
        let solver = BatchSolverConfig::from_session(&config);
        let mut cache = GridCache::default();
        let mut rng = SeededRng::from_seed(1);
        let previous =
            estimate_batch_with_cache(&samples[..before], solver, &[], &mut rng, &mut cache);
        let name = format!("batch_ml_incremental_leg_30{}", suffix(search));
        c.bench_function(&name, |b| {
            b.iter_batched(
                || cache.clone(),
                |mut cache| {
                    estimate_batch_with_cache(
                        black_box(&samples),
                        solver,
                        &[previous.estimate],
                        &mut rng,
                        &mut cache,
                    )
                },
                BatchSize::SmallInput,
            )
        });
    }
}

fn session(c: &mut Criterion) {
    let mut group = c.benchmark_group("session_30_legs");
    group.sample_size(10);
    for estimator in [EstimatorKind::BatchMl, EstimatorKind::Progressive] {
        let mut config = SessionConfig {
            estimator,
            ..SessionConfig::default()
        };
        // Fly all 30 legs: the convergence rule is off so every run does the same work.
        config.termination.converge_move_m = 0.0;
        group.bench_function(format!("{estimator:?}"), |b| {
            b.iter(|| {
                let mut s = Session::new(config, start(), 7).expect("valid config");
                let mut w = World::new(world(), 8);
                fly_closed_loop(&mut s, &mut w).expect("valid legs")
            })
        });
    }
    group.finish();
}

criterion_group!(benches, per_leg, batch, structured, incremental, session);
criterion_main!(benches);
