//! Information-driven planning against heading toward the estimate
//! on identical seeded flights. A measurement, not a gate: it
//! takes about three minutes, so it is `#[ignore]`d and run by hand:
//! `cargo test --release --test core_planning -- --ignored --nocapture`.
//! The figures it printed are in docs/RESULTS.md.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

#[path = "common/trial_flight.rs"]
mod trial_flight;

use rssi_core::config::{EstimatorKind, PlanningMode, SessionConfig};
use rssi_core::geometry::Point3;
use rssi_core::session::Session;
use rssi_locator::experiments::summary::ErrorSummary;
use rssi_locator::simulation::{ShadowingModel, World, WorldConfig, fly_closed_loop};

use trial_flight::fly_trial;

fn closed_loop(mode: PlanningMode, sigma_db: f64, flights: u64) -> ErrorSummary {
    closed_loop_with(2026, sigma_db, flights, |c| c.planner.mode = mode)
}

/// `flights` seeded flights of the default batch session changed by `configure`.
fn closed_loop_with(
    seed: u64,
    sigma_db: f64,
    flights: u64,
    configure: impl Fn(&mut SessionConfig),
) -> ErrorSummary {
    let errors: Vec<f64> = (0..flights)
        .map(|t| {
            let (_, record) = fly_trial(seed, t, sigma_db, ShadowingModel::Iid, |config| {
                config.estimator = EstimatorKind::BatchMl;
                configure(config);
            });
            record.final_error_m.unwrap()
        })
        .collect();
    ErrorSummary::from_errors(&errors)
}

#[test]
#[ignore = "a 3-minute measurement; run with --ignored --nocapture (figures in docs/RESULTS.md)"]
fn information_driven_vs_toward_estimate() {
    for sigma in [2.0, 4.0, 6.0] {
        for mode in [
            PlanningMode::InformationDriven,
            PlanningMode::TowardEstimate,
        ] {
            let s = closed_loop(mode, sigma, 100);
            println!(
                "{mode:?} σ={sigma} dB: median {:.1} m, p90 {:.1} m, success {:.0} %",
                s.median_m,
                s.p90_m,
                100.0 * s.success_rate
            );
        }
    }
}

/// How the default leg bounds were chosen (docs/ALGORITHM_CHOICES.md), on
/// flights of seed 77, not the experiment's 2026: the longest leg of the
/// information planner, how many lengths it compares, and what estimating the
/// decorrelation distance costs on i.i.d. data.
#[test]
#[ignore = "a measurement of a few minutes; run with --release --ignored --nocapture"]
fn information_leg_lengths() {
    for sigma in [4.0, 6.0] {
        for (max_leg_length_m, lengths, estimate_decorrelation) in [
            (100.0, 2, true),
            (200.0, 2, true),
            (200.0, 4, true),
            (200.0, 4, false),
            (300.0, 3, true),
        ] {
            let s = closed_loop_with(77, sigma, 100, |c| {
                c.planner.mode = PlanningMode::InformationDriven;
                c.planner.max_leg_length_m = max_leg_length_m;
                c.planner.information_lengths = lengths;
                c.planner.min_leg_length_m = if max_leg_length_m > 250.0 {
                    100.0
                } else {
                    50.0
                };
                c.batch.estimate_decorrelation = estimate_decorrelation;
            });
            println!(
                "σ={sigma} dB, legs up to {max_leg_length_m} m, {lengths} lengths, decorrelation estimated {estimate_decorrelation}: median {:.1} m, p90 {:.1} m, success {:.0} %",
                s.median_m,
                s.p90_m,
                100.0 * s.success_rate
            );
        }
    }
}

#[test]
fn information_driven_flights_stay_in_the_airspace_and_find_an_easy_source() {
    // σ = 2 dB, start 150 m from the source: the information planner must localise it.
    let mut config = SessionConfig::default();
    config.planner.mode = PlanningMode::InformationDriven;
    let source = Point3::new(100.0, -50.0, 0.0);
    let zones = vec![rssi_core::planner::Polygon {
        vertices_m: vec![[150.0, 50.0], [300.0, 50.0], [300.0, 200.0], [150.0, 200.0]],
    }];
    let mut hits = 0;
    for seed in 0..10 {
        let mut session =
            Session::with_no_fly_zones(config, Point3::new(0.0, 60.0, 0.0), seed, zones.clone())
                .unwrap();
        let mut world = World::new(
            WorldConfig {
                source,
                ..WorldConfig::default()
            },
            100 + seed,
        );
        let record = fly_closed_loop(&mut session, &mut world).unwrap();
        for o in &record.outcomes {
            if let Some(w) = o.next_waypoint {
                assert!(config.roi.contains_horizontal(&w));
                assert!(
                    !zones[0].contains(w.x_m, w.y_m),
                    "waypoint {w:?} in the no-fly zone"
                );
            }
        }
        if record.final_error_m.unwrap() < 20.0 {
            hits += 1;
        }
    }
    assert!(hits >= 9, "found in {hits}/10");
}
