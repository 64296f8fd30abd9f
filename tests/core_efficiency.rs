//! Batch ML against the physical limit, and the choice of its global start.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/batch_solver.rs"]
mod batch_solver;
#[path = "common/random_walk.rs"]
mod random_walk;
use random_walk::random_walk;
#[path = "common/square.rs"]
mod square;

use rssi_core::batch::{cramer_rao_bound_m, estimate_batch};
use rssi_core::config::{GlobalStart, SessionConfig};
use rssi_core::geometry::{Point3, Sample};
use rssi_core::rng::SeededRng;
use rssi_locator::simulation::{World, WorldConfig};

use batch_solver::solver;
use square::square;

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

/// A world with a source uniform in `[-half_width_m, half_width_m]²` and
/// σ uniform in 2–6 dB, seeded from `rng`.
fn random_world(rng: &mut SeededRng, half_width_m: f64) -> (World, Point3) {
    let source = Point3::new(
        rng.uniform_in(-half_width_m, half_width_m),
        rng.uniform_in(-half_width_m, half_width_m),
        0.0,
    );
    let mut world_config = WorldConfig {
        source,
        ..WorldConfig::default()
    };
    world_config.channel.shadowing_sigma_db = rng.uniform_in(2.0, 6.0);
    (World::new(world_config, rng.next_seed()), source)
}

/// Half the cases: a random partial flight (1–6 straight legs of 100 m in
/// random directions from a random start); the other half: a closed square of
/// side 100–600 m flown around a random point near the source. σ = 2–6 dB.
fn random_case(rng: &mut SeededRng, case: u64) -> (Vec<Sample>, Point3) {
    if case.is_multiple_of(2) {
        return random_flight(rng);
    }
    let (mut world, source) = random_world(rng, 400.0);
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
    let (mut world, source) = random_world(rng, 625.0);
    let legs = 1 + (rng.uniform() * 6.0) as usize;
    (random_walk(&mut world, rng, legs), source)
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

/// Samples every `spacing_m` along the polyline `path` (east, north at
/// `altitude_m`), until `flight_m` has been flown.
fn along(path: &[(f64, f64)], spacing_m: f64, flight_m: f64, altitude_m: f64) -> Vec<Sample> {
    let sample = |p: (f64, f64)| Sample::new(Point3::new(p.0, p.1, altitude_m), 0.0);
    let mut samples = vec![sample(path[0])];
    let (mut since_last_m, mut flown_m) = (0.0, 0.0);
    for w in path.windows(2) {
        let step_m = (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1);
        since_last_m += step_m;
        flown_m += step_m;
        if since_last_m >= spacing_m {
            samples.push(sample(w[1]));
            since_last_m = 0.0;
        }
        if flown_m >= flight_m {
            break;
        }
    }
    samples
}

/// The floor under correlated shadowing (against the goal "no worse than twice the
/// clean error"): 6 km of ideal flight over the source, as circles, rose
/// curves and a lawnmower, at 4 dB. Correlated samples (50 m) add little
/// beyond the change of the mean RSSI along the path, so no pattern comes
/// within 2.5× of the best i.i.d. bound (measured: best correlated 18.8 m
/// RMS, circle of 50 m; best i.i.d. 6.7 m, circle of 100 m; docs/RESULTS.md).
#[test]
fn correlated_shadowing_bounds_every_ideal_flight_far_above_the_iid_one() {
    let mut config = SessionConfig::default();
    config.channel.shadowing_sigma_db = 4.0;
    let source = Point3::new(0.0, 0.0, 0.0);
    let (spacing_m, flight_m, altitude_m) = (10.0, 6000.0, 100.0);
    let fine = |curve: &dyn Fn(f64) -> (f64, f64), t_max: f64| -> Vec<(f64, f64)> {
        (0..400_000)
            .map(|i| curve(t_max * i as f64 / 400_000.0))
            .collect()
    };
    let mut paths: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    for r in [25.0, 50.0, 100.0, 150.0, 200.0] {
        let turns_rad = 1.01 * flight_m / r;
        paths.push((
            format!("circle {r} m"),
            fine(&|t| (r * t.cos(), r * t.sin()), turns_rad),
        ));
    }
    for (radius_m, petals) in [(200.0, 3.0), (150.0, 5.0)] {
        let rose = move |t: f64| {
            let r = radius_m * (petals * t).cos();
            (r * t.cos(), r * t.sin())
        };
        paths.push((format!("rose {radius_m} m × {petals}"), fine(&rose, 200.0)));
    }
    let mut lawnmower = Vec::new();
    for pass in 0..(flight_m / 400.0) as usize {
        let y = -200.0 + 50.0 * (pass % 9) as f64;
        let (a, b) = if pass % 2 == 0 {
            (-200.0, 200.0)
        } else {
            (200.0, -200.0)
        };
        lawnmower.extend((0..=400).map(|i| (a + (b - a) * i as f64 / 400.0, y)));
    }
    paths.push(("lawnmower 400 m".to_owned(), lawnmower));
    let (mut best_correlated_m, mut best_iid_m) = (f64::INFINITY, f64::INFINITY);
    for (name, path) in &paths {
        let samples = along(path, spacing_m, flight_m, altitude_m);
        let crb = |d: Option<f64>| cramer_rao_bound_m(&samples, &source, &config.channel, 2, d);
        let (correlated, iid) = (crb(Some(50.0)).unwrap(), crb(None).unwrap());
        println!(
            "{name}: {} samples, CRB {correlated:.1} m correlated, {iid:.1} m i.i.d.",
            samples.len()
        );
        best_correlated_m = best_correlated_m.min(correlated);
        best_iid_m = best_iid_m.min(iid);
    }
    assert!(
        best_correlated_m > 2.5 * best_iid_m,
        "best correlated {best_correlated_m} m vs best i.i.d. {best_iid_m} m"
    );
}
