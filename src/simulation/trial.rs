//! The one trial draw: what "trial `t` of seed `s`" means, everywhere.
//!
//! The experiments, the statistical tests, the benches and `rssi-locator fly`
//! all take their hidden source, their starts and their seeds from
//! [`Trial::draw`], so trial `t` of seed `s` is the same flight in each of them.

use rssi_core::config::SessionConfig;
use rssi_core::geometry::{Point3, RegionOfInterest};
use rssi_core::rng::SeededRng;
use rssi_core::session::Session;
use rssi_core::validation::ConfigError;

use super::world::{World, WorldConfig};

/// Distance range of a "near" start from the source, m.
pub const NEAR_START_MIN_M: f64 = 100.0;
pub const NEAR_START_MAX_M: f64 = 200.0;

/// The hidden truth, the starts and the seeds of one seeded trial.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trial {
    /// The hidden source: uniform over the ROI, at the ROI's lowest height.
    pub source: Point3,
    /// A start uniform over the ROI, at ground level (the session flies at its altitude).
    pub random_start: Point3,
    /// A start 100–200 m from the source in a uniform direction, clamped to the ROI.
    pub near_start: Point3,
    /// Seed of the session's RNG (PSO, first heading).
    pub session_seed: u64,
    /// Seed of the world's noise.
    pub world_seed: u64,
}

impl Trial {
    /// Trial `t` of an experiment seeded with `seed` over `roi`. Every value
    /// comes from the stream `SeededRng::for_stream(seed, t)`, in this order:
    /// source x, y; random start x, y; near-start distance and direction;
    /// session seed; world seed.
    pub fn draw(seed: u64, t: u64, roi: &RegionOfInterest) -> Self {
        let mut rng = SeededRng::for_stream(seed, t);
        let source = Point3::new(
            rng.uniform_in(roi.x_min_m, roi.x_max_m),
            rng.uniform_in(roi.y_min_m, roi.y_max_m),
            roi.z_min_m,
        );
        let random_start = Point3::new(
            rng.uniform_in(roi.x_min_m, roi.x_max_m),
            rng.uniform_in(roi.y_min_m, roi.y_max_m),
            0.0,
        );
        let r = rng.uniform_in(NEAR_START_MIN_M, NEAR_START_MAX_M);
        let phi = rng.uniform_in(0.0, std::f64::consts::TAU);
        let near = roi.clamp(&Point3::new(
            source.x_m + r * phi.cos(),
            source.y_m + r * phi.sin(),
            0.0,
        ));
        Self {
            source,
            random_start,
            near_start: Point3::new(near.x_m, near.y_m, 0.0),
            session_seed: rng.next_seed(),
            world_seed: rng.next_seed(),
        }
    }

    /// The trial's world: `template` (channel, shadowing, noise) with the trial's source.
    pub fn world(&self, template: WorldConfig) -> World {
        World::new(
            WorldConfig {
                source: self.source,
                ..template
            },
            self.world_seed,
        )
    }

    /// A session of `config` from `start` with the trial's session seed.
    pub fn session(&self, config: SessionConfig, start: Point3) -> Result<Session, ConfigError> {
        Session::new(config, start, self.session_seed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draw_is_a_pure_function_of_seed_and_trial() {
        let roi = SessionConfig::default().roi;
        assert_eq!(Trial::draw(2026, 3, &roi), Trial::draw(2026, 3, &roi));
        assert_ne!(Trial::draw(2026, 3, &roi), Trial::draw(2026, 4, &roi));
        assert_ne!(Trial::draw(2026, 3, &roi), Trial::draw(2027, 3, &roi));
    }

    #[test]
    fn draws_lie_where_they_claim() {
        let roi = SessionConfig::default().roi;
        for t in 0..200 {
            let trial = Trial::draw(7, t, &roi);
            for p in [trial.source, trial.random_start, trial.near_start] {
                assert!(p.x_m >= roi.x_min_m && p.x_m <= roi.x_max_m, "{p:?}");
                assert!(p.y_m >= roi.y_min_m && p.y_m <= roi.y_max_m, "{p:?}");
            }
            let near = trial.near_start.horizontal_distance_m(&trial.source);
            // Clamping to the ROI can only bring the start closer.
            assert!(near <= NEAR_START_MAX_M + 1e-9, "trial {t}: {near} m");
            assert_ne!(trial.session_seed, trial.world_seed);
        }
    }
}
