//! The one trial draw: what "trial `t` of seed `s`" means, everywhere.
//!
//! The experiments, the statistical tests, the benches and `rssi-locator fly`
//! all take their hidden source, their starts and their seeds from
//! [`Trial::draw`], so trial `t` of seed `s` is the same flight in each of them.

use serde::{Deserialize, Serialize};

use rssi_core::config::SessionConfig;
use rssi_core::geometry::{Point3, RegionOfInterest};
use rssi_core::planner::Polygon;
use rssi_core::rng::SeededRng;
use rssi_core::session::Session;
use rssi_core::validation::ConfigError;

use super::world::{
    CorrelatedField, DEFAULT_FIELD_FEATURES, OverheadNull, REALISTIC_FLOOR_DBM,
    REALISTIC_NULL_DEPTH_DB, REALISTIC_READINGS_PER_HOVER, REALISTIC_REPEAT_PROBABILITY,
    REALISTIC_TAKEOFF_HOVERS, RealisticEffects, RepeatedHovers, World, WorldConfig,
};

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

/// How a realistic trial's flight is routed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Route {
    /// The session plans every leg (the closed loop), around the keep-out zone.
    ClosedLoop,
    /// A pre-planned loop around the source (centre off the source): the
    /// route of a team that knows roughly where the transmitter is.
    Encircle,
    /// A pre-planned lawnmower on one side of the source: radial rows, one
    /// per leg, side by side.
    Survey,
}

/// The distribution of realistic trials (issue 15): each `(lo, hi)` range is
/// drawn uniformly per trial (`lo == hi`: fixed), each `Option` switches an
/// effect off with `None`. Every value is drawn whatever the switches, in a
/// fixed order, so scenarios that differ in one switch fly the same sources,
/// starts and noise draws (common random numbers).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RealisticConditions {
    pub route: Route,
    /// Flight altitude above ground, m.
    pub altitude_m: (f64, f64),
    /// Distance between consecutive hovers, m.
    pub hover_spacing_m: (f64, f64),
    /// Legs of a flight (inclusive range).
    pub legs: (usize, usize),
    /// Hovers of a leg (inclusive range; both ends of a leg are hovers).
    pub hovers_per_leg: (usize, usize),
    /// The source is uniform over the ROI shrunk by this on every side, m.
    pub source_margin_m: f64,
    /// Horizontal distance of the take-off spot (or the route) from the source, m.
    pub start_distance_m: (f64, f64),
    /// The transmitter's power, dBm: unknown to the estimators.
    pub eirp_dbm: (f64, f64),
    /// True exponent over the configured one (0.8–1.2: ±20 %).
    pub exponent_scale: (f64, f64),
    pub readings_per_hover: usize,
    /// σ of each reading's white noise (the nugget), dB.
    pub nugget_sigma_db: (f64, f64),
    /// σ of the correlated shadowing field, dB (`None`: no field).
    pub field_sigma_db: Option<(f64, f64)>,
    pub decorrelation_m: (f64, f64),
    pub field_features: usize,
    /// Depth of the antenna null overhead, dB (`None`: isotropic).
    pub overhead_null_depth_db: Option<f64>,
    /// The receiver's lock-loss floor, dBm (`None`: no floor).
    pub floor_dbm: Option<f64>,
    pub repeats: Option<RepeatedHovers>,
    /// The UAV never comes closer to the source than this, m: a no-fly zone
    /// around it for the closed loop, the route's geometry otherwise (`None`:
    /// it may fly overhead).
    pub keep_out_m: Option<f64>,
}

/// Keep-out radius of the realistic conditions, m (the source lies outside the flyable area).
pub const REALISTIC_KEEP_OUT_M: f64 = 100.0;
/// Vertices of the keep-out polygon: it circumscribes the keep-out circle,
/// so every point outside it is at least the radius from the source.
pub const KEEP_OUT_VERTICES: usize = 24;
/// An encircling route's radius is at least the keep-out radius plus this, m.
pub const ENCIRCLE_CLEARANCE_M: f64 = 40.0;
/// Largest radius of an encircling route, m (a longer route loops again).
pub const ENCIRCLE_MAX_RADIUS_M: f64 = 200.0;
/// The encircling route's centre is off the source by up to this fraction of its clearance.
pub const ENCIRCLE_MAX_OFFSET_FRACTION: f64 = 0.5;

impl Default for RealisticConditions {
    /// The realistic world of issue 15 with every effect on.
    fn default() -> Self {
        Self {
            route: Route::ClosedLoop,
            altitude_m: (30.0, 50.0),
            hover_spacing_m: (20.0, 40.0),
            legs: (7, 11),
            hovers_per_leg: (4, 6),
            source_margin_m: 250.0,
            start_distance_m: (150.0, 250.0),
            eirp_dbm: (10.0, 30.0),
            exponent_scale: (0.8, 1.2),
            readings_per_hover: REALISTIC_READINGS_PER_HOVER,
            nugget_sigma_db: (3.0, 9.0),
            field_sigma_db: Some((2.0, 6.0)),
            decorrelation_m: (25.0, 100.0),
            field_features: DEFAULT_FIELD_FEATURES,
            overhead_null_depth_db: Some(REALISTIC_NULL_DEPTH_DB),
            floor_dbm: Some(REALISTIC_FLOOR_DBM),
            repeats: Some(RepeatedHovers {
                takeoff_hovers: REALISTIC_TAKEOFF_HOVERS,
                repeat_probability: REALISTIC_REPEAT_PROBABILITY,
            }),
            keep_out_m: Some(REALISTIC_KEEP_OUT_M),
        }
    }
}

/// Region of interest of the realistic trials: a 1 km box.
pub const REALISTIC_ROI: RegionOfInterest = RegionOfInterest::ground(-500.0, 500.0, -500.0, 500.0);

/// The sensor floor of a world without a receiver floor, dBm (below any reading).
const NO_FLOOR_DBM: f64 = -1000.0;

/// One realistic trial: the hidden world, the flight's geometry and the seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RealisticTrial {
    pub source: Point3,
    /// Take-off spot (ground level): the closed loop's start, a route's first hover.
    pub start: Point3,
    pub altitude_m: f64,
    pub hover_spacing_m: f64,
    pub legs: usize,
    /// The pre-planned legs' hovers (`None`: the session plans, closed loop).
    pub route: Option<Vec<Vec<Point3>>>,
    /// The keep-out zone as the session's no-fly zone (empty without one).
    pub no_fly_zones: Vec<Polygon>,
    pub world: WorldConfig,
    pub session_seed: u64,
    pub world_seed: u64,
}

fn draw_range(rng: &mut SeededRng, (lo, hi): (f64, f64)) -> f64 {
    rng.uniform_in(lo, hi)
}

fn draw_count(rng: &mut SeededRng, (lo, hi): (usize, usize)) -> usize {
    let span = hi.saturating_sub(lo) + 1;
    (lo + (rng.uniform() * span as f64) as usize).min(hi.max(lo))
}

/// A regular polygon of [`KEEP_OUT_VERTICES`] circumscribing the circle of
/// `radius_m` around `centre`.
pub fn keep_out_polygon(centre: &Point3, radius_m: f64) -> Polygon {
    let n = KEEP_OUT_VERTICES;
    let circumradius = radius_m / (std::f64::consts::PI / n as f64).cos();
    Polygon {
        vertices_m: (0..n)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / n as f64;
                [
                    centre.x_m + circumradius * a.cos(),
                    centre.y_m + circumradius * a.sin(),
                ]
            })
            .collect(),
    }
}

impl RealisticTrial {
    /// Trial `t` of seed `seed` under `conditions` over `roi`. Every value
    /// comes from `SeededRng::for_stream(seed, t)`, in this order: source x,
    /// y; start distance, direction; altitude; spacing; legs; hovers of each
    /// of the most legs; EIRP; exponent; nugget σ; field σ; decorrelation;
    /// route offset and phase; session seed; world seed.
    pub fn draw(seed: u64, t: u64, roi: &RegionOfInterest, c: &RealisticConditions) -> Self {
        let mut rng = SeededRng::for_stream(seed, t);
        let m = c.source_margin_m;
        let source = Point3::new(
            rng.uniform_in(roi.x_min_m + m, roi.x_max_m - m),
            rng.uniform_in(roi.y_min_m + m, roi.y_max_m - m),
            roi.z_min_m,
        );
        let distance_m = draw_range(&mut rng, c.start_distance_m);
        let direction = rng.uniform_in(0.0, std::f64::consts::TAU);
        let altitude_m = draw_range(&mut rng, c.altitude_m);
        let hover_spacing_m = draw_range(&mut rng, c.hover_spacing_m);
        let legs = draw_count(&mut rng, c.legs).max(1);
        let hovers: Vec<usize> = (0..c.legs.1.max(c.legs.0))
            .map(|_| draw_count(&mut rng, c.hovers_per_leg).max(2))
            .collect();
        let eirp_dbm = draw_range(&mut rng, c.eirp_dbm);
        let exponent_scale = draw_range(&mut rng, c.exponent_scale);
        let nugget_sigma_db = draw_range(&mut rng, c.nugget_sigma_db);
        let field_u = rng.uniform();
        let decorrelation_m = draw_range(&mut rng, c.decorrelation_m);
        let offset_u = rng.uniform();
        let phase = rng.uniform_in(0.0, std::f64::consts::TAU);
        let session_seed = rng.next_seed();
        let world_seed = rng.next_seed();

        let field = c.field_sigma_db.map(|(lo, hi)| CorrelatedField {
            sigma_db: lo + (hi - lo) * field_u,
            decorrelation_m,
            features: c.field_features,
        });
        let channel = rssi_core::config::ChannelConfig {
            shadowing_sigma_db: 0.0,
            ..Default::default()
        };
        let world = WorldConfig {
            source,
            eirp_dbm,
            channel,
            exponent_scale,
            sensor_floor_dbm: c.floor_dbm.unwrap_or(NO_FLOOR_DBM),
            effects: Some(RealisticEffects {
                readings_per_hover: c.readings_per_hover.max(1),
                nugget_sigma_db,
                field,
                overhead_null: c
                    .overhead_null_depth_db
                    .map(|depth_db| OverheadNull { depth_db }),
                repeats: c.repeats,
            }),
            ..WorldConfig::default()
        };
        let hovers = &hovers[..legs.min(hovers.len())];
        let at = |x: f64, y: f64| {
            let p = roi.clamp(&Point3::new(x, y, 0.0));
            Point3::new(p.x_m, p.y_m, altitude_m)
        };
        let keep_out_m = c.keep_out_m.unwrap_or(0.0);
        let route = match c.route {
            Route::ClosedLoop => None,
            Route::Encircle => {
                let steps: usize = hovers.iter().map(|h| h - 1).sum();
                let min_radius_m = keep_out_m + ENCIRCLE_CLEARANCE_M;
                let radius_m = (steps as f64 * hover_spacing_m / std::f64::consts::TAU)
                    .clamp(min_radius_m, ENCIRCLE_MAX_RADIUS_M.max(min_radius_m));
                let offset_m = ENCIRCLE_MAX_OFFSET_FRACTION * (radius_m - keep_out_m) * offset_u;
                let centre = (
                    source.x_m + offset_m * direction.cos(),
                    source.y_m + offset_m * direction.sin(),
                );
                // One loop when the route is short, the drawn spacing (and
                // more than a loop) when it is long.
                let step_rad =
                    (hover_spacing_m / radius_m).max(std::f64::consts::TAU / steps.max(1) as f64);
                let mut k = 0usize;
                let mut legs_out = Vec::with_capacity(hovers.len());
                for &h in hovers {
                    legs_out.push(
                        (0..h)
                            .map(|i| {
                                let a = phase + (k + i) as f64 * step_rad;
                                at(centre.0 + radius_m * a.cos(), centre.1 + radius_m * a.sin())
                            })
                            .collect::<Vec<_>>(),
                    );
                    k += h - 1;
                }
                Some(legs_out)
            }
            Route::Survey => {
                // Radial rows from `distance_m` outward; rows side by side
                // along the tangent, alternating direction. Pointed at the
                // ROI's centre side when it would leave the ROI.
                let rows = hovers.len();
                let mut dir = direction;
                let reach_m = distance_m + (c.hovers_per_leg.1.max(2) - 1) as f64 * hover_spacing_m;
                let far = Point3::new(
                    source.x_m + reach_m * dir.cos(),
                    source.y_m + reach_m * dir.sin(),
                    0.0,
                );
                if !roi.contains_horizontal(&far) {
                    dir += std::f64::consts::PI;
                }
                let (u, v) = ((dir.cos(), dir.sin()), (-dir.sin(), dir.cos()));
                let legs_out = hovers
                    .iter()
                    .enumerate()
                    .map(|(j, &h)| {
                        let lateral = (j as f64 - 0.5 * (rows as f64 - 1.0)) * hover_spacing_m;
                        (0..h)
                            .map(|i| {
                                let i = if j % 2 == 0 { i } else { h - 1 - i };
                                let radial =
                                    distance_m.max(keep_out_m) + i as f64 * hover_spacing_m;
                                at(
                                    source.x_m + radial * u.0 + lateral * v.0,
                                    source.y_m + radial * u.1 + lateral * v.1,
                                )
                            })
                            .collect::<Vec<_>>()
                    })
                    .collect();
                Some(legs_out)
            }
        };
        let start = match route
            .as_ref()
            .and_then(|r| r.first())
            .and_then(|l| l.first())
        {
            Some(p) => Point3::new(p.x_m, p.y_m, 0.0),
            None => {
                let p = roi.clamp(&Point3::new(
                    source.x_m + distance_m * direction.cos(),
                    source.y_m + distance_m * direction.sin(),
                    0.0,
                ));
                Point3::new(p.x_m, p.y_m, 0.0)
            }
        };
        let no_fly_zones = match c.keep_out_m {
            Some(r) if r > 0.0 => vec![keep_out_polygon(&source, r)],
            _ => Vec::new(),
        };
        Self {
            source,
            start,
            altitude_m,
            hover_spacing_m,
            legs: route.as_ref().map_or(legs, Vec::len),
            route,
            no_fly_zones,
            world,
            session_seed,
            world_seed,
        }
    }

    /// `base` with the trial's flight: the ROI, the altitude, hover spacing,
    /// legs of the drawn hover counts (`min..max` hovers: `(min − 1)..(max − 1)`
    /// spacings; the paper's `L` in between) and the leg budget.
    pub fn session_config(
        &self,
        mut base: SessionConfig,
        roi: &RegionOfInterest,
        c: &RealisticConditions,
    ) -> SessionConfig {
        base.roi = *roi;
        base.planner.altitude_m = self.altitude_m;
        base.planner.sample_spacing_m = self.hover_spacing_m;
        let (lo, hi) = (
            c.hovers_per_leg.0.max(2),
            c.hovers_per_leg.1.max(c.hovers_per_leg.0).max(2),
        );
        base.planner.min_leg_length_m = (lo - 1) as f64 * self.hover_spacing_m;
        base.planner.max_leg_length_m = (hi - 1) as f64 * self.hover_spacing_m;
        base.planner.leg_length_m =
            0.5 * (base.planner.min_leg_length_m + base.planner.max_leg_length_m);
        base.termination.max_legs = self.legs;
        base
    }

    /// The trial's world, seeded.
    pub fn world(&self) -> World {
        World::new(self.world, self.world_seed)
    }

    /// A session of `config` from the take-off spot with the trial's seed
    /// and its keep-out zone as no-fly zone.
    pub fn session(&self, config: SessionConfig) -> Result<Session, ConfigError> {
        Session::with_no_fly_zones(
            config,
            self.start,
            self.session_seed,
            self.no_fly_zones.clone(),
        )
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
