//! The plain grid fit (`rssi_core::baselines::grid_fit`) on realistic flight
//! geometries: noise-free samples give the source back exactly when it lies
//! on a grid node, and within the grid's quantisation when it does not.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

use rssi_core::baselines::{GRID_FIT_STEP_M, grid_fit};
use rssi_core::config::ChannelConfig;
use rssi_core::geometry::{Point3, Sample};
use rssi_locator::simulation::{REALISTIC_ROI, RealisticConditions, RealisticTrial, Route};

/// Noise-free samples of the model the grid fit assumes, at a realistic
/// trial's pre-planned hovers, from `source`.
fn noise_free_route(
    trial: &RealisticTrial,
    source: &Point3,
    channel: &ChannelConfig,
) -> Vec<Sample> {
    trial
        .route
        .as_ref()
        .unwrap()
        .iter()
        .flatten()
        .map(|p| Sample::new(*p, channel.mean_rssi_dbm(-35.0, source, p)))
        .collect()
}

#[test]
fn grid_fit_recovers_noise_free_sources_on_realistic_routes() {
    let channel = ChannelConfig::default();
    let roi = REALISTIC_ROI;
    for route in [Route::Encircle, Route::Survey] {
        let conditions = RealisticConditions {
            route,
            ..RealisticConditions::default()
        };
        for t in 0..6 {
            let trial = RealisticTrial::draw(2026, t, &roi, &conditions);
            // The trial's source moved to its nearest grid node: exact.
            let node =
                |v: f64, lo: f64| lo + ((v - lo) / GRID_FIT_STEP_M).round() * GRID_FIT_STEP_M;
            let on_node = Point3::new(
                node(trial.source.x_m, roi.x_min_m),
                node(trial.source.y_m, roi.y_min_m),
                0.0,
            );
            let fit = grid_fit(
                &noise_free_route(&trial, &on_node, &channel),
                &channel,
                &roi,
                GRID_FIT_STEP_M,
            )
            .unwrap();
            assert!(
                fit.estimate.horizontal_distance_m(&on_node) < 1e-9,
                "{route:?} trial {t}: {fit:?} vs {on_node:?}"
            );
            assert!(fit.residual_sigma_db < 1e-9);
            // Off the grid: within a node's reach (the nearest node is within
            // step/√2; an elongated cost may pick its neighbour, within step·√2).
            let fit = grid_fit(
                &noise_free_route(&trial, &trial.source, &channel),
                &channel,
                &roi,
                GRID_FIT_STEP_M,
            )
            .unwrap();
            let err = fit.estimate.horizontal_distance_m(&trial.source);
            assert!(
                err <= GRID_FIT_STEP_M * 2f64.sqrt() + 1e-9,
                "{route:?} trial {t}: {err} m"
            );
        }
    }
}
