//! Batch ML against the physical limit, and the choice of its global start.

use rssi_locator::core::batch::{BatchSolverConfig, cramer_rao_bound_m, estimate_batch};
use rssi_locator::core::config::{GlobalStart, SessionConfig};
use rssi_locator::core::geometry::{Point3, Sample};
use rssi_locator::core::rng::SeededRng;
use rssi_locator::core::simulator::{World, WorldConfig};

fn solver(config: &SessionConfig) -> BatchSolverConfig<'_> {
    BatchSolverConfig::from_session(config)
}

/// A closed square flown at `altitude_m` with corners `(±half, ±half)` around `centre`.
fn square(world: &mut World, centre: &Point3, half_m: f64, altitude_m: f64) -> Vec<Sample> {
    let corners = [
        (-1.0, -1.0),
        (1.0, -1.0),
        (1.0, 1.0),
        (-1.0, 1.0),
        (-1.0, -1.0),
    ];
    let mut samples = Vec::new();
    for w in corners.windows(2) {
        let a = Point3::new(
            centre.x_m + half_m * w[0].0,
            centre.y_m + half_m * w[0].1,
            altitude_m,
        );
        let b = Point3::new(
            centre.x_m + half_m * w[1].0,
            centre.y_m + half_m * w[1].1,
            altitude_m,
        );
        let mut leg = world.fly_leg(&a, &b, 10.0);
        if !samples.is_empty() {
            leg.remove(0); // the corner was sampled at the end of the previous side
        }
        samples.extend(leg);
    }
    samples
}

#[test]
fn batch_ml_rmse_is_within_15_percent_of_the_cramer_rao_bound() {
    let config = SessionConfig::default();
    let source = Point3::new(37.0, -21.0, 0.0);
    let trials = 300;
    let mut sum_sq = 0.0;
    let mut bound = None;
    for t in 0..trials {
        let mut world = World::new(
            WorldConfig {
                source,
                ..WorldConfig::default()
            },
            1000 + t,
        );
        let samples = square(&mut world, &Point3::new(0.0, 0.0, 0.0), 200.0, 100.0);
        if bound.is_none() {
            bound = cramer_rao_bound_m(&samples, &source, &config.channel, 2, None);
        }
        let mut rng = SeededRng::from_seed(t);
        let b = estimate_batch(&samples, solver(&config), &[], &mut rng);
        sum_sq += b.estimate.horizontal_distance_m(&source).powi(2);
    }
    let rmse = (sum_sq / trials as f64).sqrt();
    let crb = bound.unwrap();
    println!(
        "square 400 m, σ = 2 dB, {trials} trials: RMSE {rmse:.3} m, CRB {crb:.3} m, ratio {:.3}",
        rmse / crb
    );
    assert!(rmse <= 1.15 * crb, "RMSE {rmse} vs CRB {crb}");
    // An estimator cannot beat the bound by much (Monte Carlo spread of 300 trials ≈ 4 %).
    assert!(
        rmse >= 0.9 * crb,
        "RMSE {rmse} below CRB {crb}: the bound or the test is wrong"
    );
}

/// Half the cases: a random partial flight (1–6 straight legs of 100 m in
/// random directions from a random start); the other half: a closed square of
/// side 100–600 m flown around a random point near the source. σ = 2–6 dB.
fn random_case(rng: &mut SeededRng, case: u64) -> (Vec<Sample>, Point3) {
    if case.is_multiple_of(2) {
        return random_flight(rng);
    }
    let source = Point3::new(
        rng.uniform_in(-400.0, 400.0),
        rng.uniform_in(-400.0, 400.0),
        0.0,
    );
    let mut world_config = WorldConfig {
        source,
        ..WorldConfig::default()
    };
    world_config.channel.shadowing_sigma_db = rng.uniform_in(2.0, 6.0);
    let mut world = World::new(world_config, rng.next_seed());
    let centre = Point3::new(
        source.x_m + rng.uniform_in(-100.0, 100.0),
        source.y_m + rng.uniform_in(-100.0, 100.0),
        0.0,
    );
    let half = rng.uniform_in(50.0, 300.0);
    (square(&mut world, &centre, half, 100.0), source)
}

/// A random partial flight: 1–6 straight legs of 100 m in random directions
/// from a random start, σ = 2–6 dB, over the default ROI.
fn random_flight(rng: &mut SeededRng) -> (Vec<Sample>, Point3) {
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
    let legs = 1 + (rng.uniform() * 6.0) as usize;
    let mut at = Point3::new(
        rng.uniform_in(-500.0, 500.0),
        rng.uniform_in(-500.0, 500.0),
        100.0,
    );
    let mut samples = Vec::new();
    for _ in 0..legs {
        let h = rng.uniform_in(0.0, std::f64::consts::TAU);
        let to = Point3::new(at.x_m + 100.0 * h.cos(), at.y_m + 100.0 * h.sin(), 100.0);
        samples.extend(world.fly_leg(&at, &to, 10.0));
        at = to;
    }
    (samples, source)
}

#[test]
fn the_default_global_start_is_the_more_reliable_one() {
    let base = SessionConfig::default();
    let mut reference_config = base;
    reference_config.batch.grid_points_per_axis = 160;
    reference_config.batch.multistarts = 12;
    reference_config.batch.global_start = GlobalStart::GridMultistart;
    let mut cases_rng = SeededRng::from_seed(31);
    let cases = 300;
    let mut found = [0usize; 2];
    let mut evaluations = [0usize; 2];
    for case in 0..cases {
        let (samples, _) = random_case(&mut cases_rng, case);
        let mut rng = SeededRng::from_seed(case);
        let reference = estimate_batch(&samples, solver(&reference_config), &[], &mut rng);
        for (i, start) in [GlobalStart::GridMultistart, GlobalStart::Pso]
            .into_iter()
            .enumerate()
        {
            let mut c = base;
            c.batch.global_start = start;
            let r = estimate_batch(&samples, solver(&c), &[], &mut rng);
            evaluations[i] += r.evaluations;
            if r.cost <= reference.cost * (1.0 + 1e-9) + 1e-12 {
                found[i] += 1;
            }
        }
    }
    println!(
        "global optimum found: grid multistart {}/{cases} ({} evaluations/solve), PSO {}/{cases} ({} evaluations/solve)",
        found[0],
        evaluations[0] / cases as usize,
        found[1],
        evaluations[1] / cases as usize
    );
    let cases = cases as usize;
    let default_index = match base.batch.global_start {
        GlobalStart::GridMultistart => 0,
        GlobalStart::Pso => 1,
    };
    assert!(
        found[default_index] >= found[1 - default_index],
        "the default global start is the less reliable: {found:?}"
    );
    assert!(
        found[default_index] as f64 >= 0.9 * cases as f64,
        "default global start found the optimum in {found:?} of {cases}"
    );
}
