//! Trial `t` of a seed flown in-process in closed loop, as every statistical
//! test flies it: shared by tests/core_statistics.rs, tests/core_planning.rs
//! and tests/api/flights.rs (included with `#[path]`).

use rssi_core::config::SessionConfig;
use rssi_locator::simulation::{FlightRecord, ShadowingModel, Trial, WorldConfig, fly_closed_loop};

/// Trial `t` of `seed` from its random start: the default session changed by
/// `configure` (after its channel is told σ = `sigma_db`), in a world of
/// `shadowing` with σ = `sigma_db`. Returns the trial (its source) and the flight.
pub fn fly_trial(
    seed: u64,
    t: u64,
    sigma_db: f64,
    shadowing: ShadowingModel,
    configure: impl FnOnce(&mut SessionConfig),
) -> (Trial, FlightRecord) {
    let trial = Trial::draw(seed, t, &SessionConfig::default().roi);
    let mut config = SessionConfig::default();
    config.channel.shadowing_sigma_db = sigma_db;
    configure(&mut config);
    let mut session = trial.session(config, trial.random_start).unwrap();
    let mut world_config = WorldConfig {
        source: trial.source,
        shadowing,
        ..WorldConfig::default()
    };
    world_config.channel.shadowing_sigma_db = sigma_db;
    let mut world = trial.world(world_config);
    let record = fly_closed_loop(&mut session, &mut world).unwrap();
    (trial, record)
}
