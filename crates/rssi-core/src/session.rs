//! The progressive localisation session: a pure, serialisable state machine.
//!
//! `Session::new(config, start, seed)` → `first_waypoint()` → `ingest_leg(samples)`
//! per leg, each answering with a [`LegOutcome`]. Same inputs and seed give
//! bit-identical outputs; an invalid leg is rejected with a [`LegError`] and
//! leaves the session unchanged.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::baselines::{trilateration, weighted_centroid};
use super::batch::{BatchEstimate, BatchSolverConfig, GridCache, estimate_batch_with_cache};
use super::confidence::{leg_confidence, pair_confidence, pair_residuals};
use super::config::PlanningMode;
use super::config::{EstimatorKind, SampleLimits, SessionConfig};
use super::fusion::{FusionState, fuse, measurement_covariance};
use super::geometry::{Covariance, ErrorEllipse, Point3, Sample};
use super::leg::{LegEstimate, LegSolverConfig, estimate_leg, mean_altitude_m};
use super::planner::{self, Airspace, LegPlan, Polygon, Posterior};
use super::rng::SeededRng;

/// Probability of the reported error ellipse.
pub const ELLIPSE_PROBABILITY: f64 = 0.95;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SessionStatus {
    Active,
    Converged,
    Terminated,
}

impl SessionStatus {
    pub fn as_str(&self) -> &'static str {
        match self {
            Self::Active => "active",
            Self::Converged => "converged",
            Self::Terminated => "terminated",
        }
    }
}

/// Why a session stopped taking legs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum StopReason {
    /// The estimate moved less than `threshold_m` over the last `window_legs` legs.
    EstimateSettled {
        moved_m: f64,
        threshold_m: f64,
        window_legs: usize,
    },
    /// The 95 % ellipse's semi-major axis fell below the target.
    TargetUncertainty { radius95_m: f64, target_m: f64 },
    /// The leg budget is spent.
    MaxLegs { max_legs: usize },
    /// The ROI and the no-fly zones leave no leg to fly from where the UAV is.
    NoAllowedLeg,
}

impl StopReason {
    pub fn describe(&self) -> String {
        match self {
            Self::EstimateSettled {
                moved_m,
                threshold_m,
                window_legs,
            } => format!(
                "estimate moved {moved_m:.3} m over the last {window_legs} legs (threshold {threshold_m} m)"
            ),
            Self::TargetUncertainty {
                radius95_m,
                target_m,
            } => {
                format!("95 % radius {radius95_m:.2} m is below the target {target_m} m")
            }
            Self::MaxLegs { max_legs } => format!("maximum of {max_legs} legs reached"),
            Self::NoAllowedLeg => {
                "the region of interest and the no-fly zones leave no leg to fly".to_owned()
            }
        }
    }
}

/// What the session answers to one leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LegOutcome {
    /// 1-based number of this leg.
    pub leg_number: usize,
    /// The leg's own PSO-LM estimate (computed for every estimator).
    pub leg: LegEstimate,
    /// Confidence `l_i` of the leg estimate (§3), in `[l_min, 1]`.
    pub leg_confidence: f64,
    /// The session's estimate after this leg (fused, batch or centroid).
    pub estimate: Point3,
    pub estimator: EstimatorKind,
    /// Mean §3 pair confidence of the session estimate over every leg so far.
    pub estimate_confidence: f64,
    /// Covariance of the estimate, m² (`None` for the weighted centroid and
    /// trilateration, which have none, or when singular).
    pub covariance: Option<Covariance>,
    pub error_ellipse: Option<ErrorEllipse>,
    /// Batch ML details when the batch estimator is flown.
    pub batch: Option<BatchEstimate>,
    /// Where to fly next; `None` once the session has stopped.
    pub next_waypoint: Option<Point3>,
    pub next_leg_plan: Option<LegPlan>,
    pub status: SessionStatus,
    pub stop_reason: Option<StopReason>,
}

/// A leg that cannot be ingested. Indices are 0-based sample positions in the leg.
#[derive(Debug, Clone, PartialEq, Error, Serialize, Deserialize)]
pub enum LegError {
    #[error("the session is {status:?} and takes no more legs")]
    SessionClosed { status: SessionStatus },
    #[error("a leg needs at least {min} samples, got {got}")]
    TooFewSamples { got: usize, min: usize },
    #[error("a leg holds at most {max} samples, got {got}")]
    TooManySamples { got: usize, max: usize },
    #[error("sample {index}: {field} is not a finite number")]
    NonFinite { index: usize, field: String },
    #[error("sample {index}: altitude {altitude_m} m must be above the ground (> 0)")]
    AltitudeNotPositive { index: usize, altitude_m: f64 },
    #[error("sample {index}: {field} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        index: usize,
        field: String,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error(
        "all samples lie within {span_m:.3} m of each other (at least {min_span_m} m of flight is needed)"
    )]
    Degenerate { span_m: f64, min_span_m: f64 },
}

/// A configuration that cannot start a session.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field}: {message}")]
pub struct ConfigError {
    /// Dotted path of the offending setting, e.g. `planner.leg_length_m`.
    pub field: String,
    pub message: String,
}

fn config_error(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        field: field.to_owned(),
        message: message.into(),
    }
}

/// Most headings a planner may compare per leg.
pub const MAX_PLANNER_CANDIDATES: usize = 3600;
/// Most leg lengths the information-driven planner may compare per heading.
pub const MAX_PLANNER_LENGTHS: usize = 100;

/// Check a configuration and a start point before a session is made of them.
pub fn validate_config(config: &SessionConfig, start: &Point3) -> Result<(), ConfigError> {
    let roi = &config.roi;
    let finite_pos = |v: f64| v.is_finite() && v > 0.0;
    for (name, v) in [
        ("roi.x_min_m", roi.x_min_m),
        ("roi.x_max_m", roi.x_max_m),
        ("roi.y_min_m", roi.y_min_m),
        ("roi.y_max_m", roi.y_max_m),
        ("roi.z_min_m", roi.z_min_m),
        ("roi.z_max_m", roi.z_max_m),
    ] {
        if !v.is_finite() || v.abs() > config.limits.max_abs_coordinate_m {
            return Err(config_error(
                name,
                "must be a finite coordinate within the sample limits",
            ));
        }
    }
    if roi.x_max_m <= roi.x_min_m {
        return Err(config_error(
            "roi.x_max_m",
            "must be greater than roi.x_min_m",
        ));
    }
    if roi.y_max_m <= roi.y_min_m {
        return Err(config_error(
            "roi.y_max_m",
            "must be greater than roi.y_min_m",
        ));
    }
    if roi.z_max_m < roi.z_min_m {
        return Err(config_error("roi.z_max_m", "must not be below roi.z_min_m"));
    }
    if !start.is_finite() || !roi.contains_horizontal(start) {
        return Err(config_error(
            "start",
            "must be a finite point inside the region of interest",
        ));
    }
    let ch = &config.channel;
    if !finite_pos(ch.frequency_ghz) {
        return Err(config_error("channel.frequency_ghz", "must be positive"));
    }
    if !ch.a.is_finite() || ch.a <= 0.0 {
        return Err(config_error("channel.a", "must be positive"));
    }
    if !ch.b.is_finite() {
        return Err(config_error("channel.b", "must be finite"));
    }
    if !finite_pos(ch.shadowing_sigma_db) {
        return Err(config_error(
            "channel.shadowing_sigma_db",
            "must be positive",
        ));
    }
    let pl = &config.planner;
    if !finite_pos(pl.leg_length_m) {
        return Err(config_error("planner.leg_length_m", "must be positive"));
    }
    if !finite_pos(pl.sample_spacing_m) || pl.sample_spacing_m > pl.leg_length_m {
        return Err(config_error(
            "planner.sample_spacing_m",
            "must be positive and at most the leg length",
        ));
    }
    if !finite_pos(pl.altitude_m) || pl.altitude_m > config.limits.max_altitude_m {
        return Err(config_error(
            "planner.altitude_m",
            "must be positive and within the altitude limit",
        ));
    }
    if !finite_pos(pl.max_leg_length_m) {
        return Err(config_error(
            "planner.max_leg_length_m",
            "must be a positive length",
        ));
    }
    if !finite_pos(pl.min_leg_length_m) || pl.min_leg_length_m > pl.max_leg_length_m {
        return Err(config_error(
            "planner.min_leg_length_m",
            "must be positive and at most max_leg_length_m",
        ));
    }
    if !(pl.approach_distance_m.is_finite() && pl.approach_distance_m >= 0.0) {
        return Err(config_error(
            "planner.approach_distance_m",
            "must be a finite distance of at least 0",
        ));
    }
    if pl.heading_candidates == 0 || pl.heading_candidates > MAX_PLANNER_CANDIDATES {
        return Err(config_error(
            "planner.heading_candidates",
            format!("must be between 1 and {MAX_PLANNER_CANDIDATES}"),
        ));
    }
    if pl.information_headings == 0 || pl.information_headings > MAX_PLANNER_CANDIDATES {
        return Err(config_error(
            "planner.information_headings",
            format!("must be between 1 and {MAX_PLANNER_CANDIDATES}"),
        ));
    }
    if pl.information_lengths == 0 || pl.information_lengths > MAX_PLANNER_LENGTHS {
        return Err(config_error(
            "planner.information_lengths",
            format!("must be between 1 and {MAX_PLANNER_LENGTHS}"),
        ));
    }
    let pso = &config.pso;
    if pso.particles == 0 || pso.particles > 10_000 {
        return Err(config_error("pso.particles", "must be between 1 and 10000"));
    }
    if pso.max_iterations > 100_000 {
        return Err(config_error("pso.max_iterations", "must be at most 100000"));
    }
    for (name, v) in [
        ("pso.inertia", pso.inertia),
        ("pso.cognitive", pso.cognitive),
        ("pso.social", pso.social),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(config_error(name, "must be a non-negative number"));
        }
    }
    if config.batch.grid_points_per_axis < 2 || config.batch.grid_points_per_axis > 1000 {
        return Err(config_error(
            "batch.grid_points_per_axis",
            "must be between 2 and 1000",
        ));
    }
    if config.batch.multistarts == 0 || config.batch.multistarts > 100 {
        return Err(config_error(
            "batch.multistarts",
            "must be between 1 and 100",
        ));
    }
    if config.batch.robust_starts == 0 || config.batch.robust_starts > 100 {
        return Err(config_error(
            "batch.robust_starts",
            "must be between 1 and 100",
        ));
    }
    if config
        .batch
        .sensor_floor_dbm
        .is_some_and(|f| !f.is_finite())
    {
        return Err(config_error(
            "batch.sensor_floor_dbm",
            "must be a finite number",
        ));
    }
    let (lo, hi) = config.batch.decorrelation_range_m;
    if !(finite_pos(lo)
        && finite_pos(hi)
        && lo <= hi
        && finite_pos(config.batch.decorrelation_max_lag_m))
    {
        return Err(config_error(
            "batch.decorrelation_range_m",
            "needs 0 < min ≤ max and a positive decorrelation_max_lag_m",
        ));
    }
    let conf = &config.confidence;
    if !(conf.min_confidence > 0.0 && conf.min_confidence <= 1.0) {
        return Err(config_error(
            "confidence.min_confidence",
            "must be in (0, 1]",
        ));
    }
    if let super::config::ReferenceCovariance::Fixed { p0_m2 } = config.fusion.reference_covariance
        && !finite_pos(p0_m2)
    {
        return Err(config_error(
            "fusion.reference_covariance.p0_m2",
            "must be positive",
        ));
    }
    if !config.fusion.process_noise_m2.is_finite() || config.fusion.process_noise_m2 < 0.0 {
        return Err(config_error(
            "fusion.process_noise_m2",
            "must be non-negative",
        ));
    }
    let t = &config.termination;
    if t.max_legs == 0 || t.max_legs > 10_000 {
        return Err(config_error(
            "termination.max_legs",
            "must be between 1 and 10000",
        ));
    }
    if t.converge_window_legs == 0 {
        return Err(config_error(
            "termination.converge_window_legs",
            "must be at least 1",
        ));
    }
    if !t.converge_move_m.is_finite() || t.converge_move_m < 0.0 {
        return Err(config_error(
            "termination.converge_move_m",
            "must be non-negative",
        ));
    }
    if let Some(target) = t.target_radius95_m
        && !finite_pos(target)
    {
        return Err(config_error(
            "termination.target_radius95_m",
            "must be positive",
        ));
    }
    Ok(())
}

/// Reject a leg that no estimator can use, naming the first sample at fault.
pub fn validate_leg(
    samples: &[Sample],
    limits: &SampleLimits,
    search_dims: usize,
) -> Result<(), LegError> {
    let min = if search_dims > 2 { 4 } else { 3 };
    if samples.len() < min {
        return Err(LegError::TooFewSamples {
            got: samples.len(),
            min,
        });
    }
    if samples.len() > limits.max_samples_per_leg {
        return Err(LegError::TooManySamples {
            got: samples.len(),
            max: limits.max_samples_per_leg,
        });
    }
    for (index, s) in samples.iter().enumerate() {
        let fields = [
            ("position.x_m", s.position.x_m),
            ("position.y_m", s.position.y_m),
            ("position.z_m", s.position.z_m),
            ("rssi_dbm", s.rssi_dbm),
        ];
        for (field, v) in fields {
            if !v.is_finite() {
                return Err(LegError::NonFinite {
                    index,
                    field: field.to_owned(),
                });
            }
        }
        if let Some(t) = s.timestamp_s
            && !t.is_finite()
        {
            return Err(LegError::NonFinite {
                index,
                field: "timestamp_s".to_owned(),
            });
        }
        for (field, v) in [
            ("position.x_m", s.position.x_m),
            ("position.y_m", s.position.y_m),
        ] {
            if v.abs() > limits.max_abs_coordinate_m {
                return Err(LegError::OutOfRange {
                    index,
                    field: field.to_owned(),
                    value: v,
                    min: -limits.max_abs_coordinate_m,
                    max: limits.max_abs_coordinate_m,
                });
            }
        }
        if s.position.z_m <= 0.0 {
            return Err(LegError::AltitudeNotPositive {
                index,
                altitude_m: s.position.z_m,
            });
        }
        if s.position.z_m > limits.max_altitude_m {
            return Err(LegError::OutOfRange {
                index,
                field: "position.z_m".to_owned(),
                value: s.position.z_m,
                min: 0.0,
                max: limits.max_altitude_m,
            });
        }
        if s.rssi_dbm < limits.min_rssi_dbm || s.rssi_dbm > limits.max_rssi_dbm {
            return Err(LegError::OutOfRange {
                index,
                field: "rssi_dbm".to_owned(),
                value: s.rssi_dbm,
                min: limits.min_rssi_dbm,
                max: limits.max_rssi_dbm,
            });
        }
    }
    let first = samples[0].position;
    let span_m = samples
        .iter()
        .map(|s| s.position.distance_m(&first))
        .fold(0.0, f64::max);
    if span_m < limits.min_leg_span_m {
        return Err(LegError::Degenerate {
            span_m,
            min_span_m: limits.min_leg_span_m,
        });
    }
    Ok(())
}

/// One progressive localisation flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Session {
    config: SessionConfig,
    seed: u64,
    rng: SeededRng,
    start: Point3,
    first_waypoint: Point3,
    legs: Vec<Vec<Sample>>,
    outcomes: Vec<LegOutcome>,
    fusion: Option<FusionState>,
    status: SessionStatus,
    /// Where the UAV must not fly.
    #[serde(default)]
    no_fly_zones: Vec<Polygon>,
    /// The batch solver's grid sums over the legs so far: derived from the
    /// legs, so neither serialised nor compared (a restored session rebuilds it
    /// on its next leg, with the same result).
    #[serde(skip)]
    grid_cache: DerivedGridCache,
}

/// [`GridCache`] as a session field: equal whatever it holds.
#[derive(Debug, Clone, Default)]
struct DerivedGridCache(GridCache);

impl PartialEq for DerivedGridCache {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

impl Session {
    /// A session flying from `start` (its altitude is ignored: legs fly at the
    /// planner's altitude), every random choice drawn from `seed`.
    pub fn new(config: SessionConfig, start: Point3, seed: u64) -> Result<Self, ConfigError> {
        Self::with_no_fly_zones(config, start, seed, Vec::new())
    }

    /// A session that never plans a leg into (or across) any of `no_fly_zones`.
    pub fn with_no_fly_zones(
        config: SessionConfig,
        start: Point3,
        seed: u64,
        no_fly_zones: Vec<Polygon>,
    ) -> Result<Self, ConfigError> {
        validate_config(&config, &start)?;
        for (i, zone) in no_fly_zones.iter().enumerate() {
            if !zone.is_valid() {
                return Err(config_error(
                    &format!("no_fly_zones.{i}"),
                    "a polygon needs at least 3 finite vertices",
                ));
            }
            if zone.contains(start.x_m, start.y_m) {
                return Err(config_error("start", "lies inside a no-fly zone"));
            }
        }
        let mut rng = SeededRng::from_seed(seed);
        let start = Point3::new(start.x_m, start.y_m, config.planner.altitude_m);
        let airspace = Airspace {
            roi: &config.roi,
            no_fly: &no_fly_zones,
        };
        let first_waypoint = planner::first_waypoint(&start, &config.planner, &airspace, &mut rng)
            .ok_or_else(|| config_error("no_fly_zones", "no leg can be flown from the start"))?;
        Ok(Self {
            config,
            seed,
            rng,
            start,
            first_waypoint,
            legs: Vec::new(),
            outcomes: Vec::new(),
            fusion: None,
            status: SessionStatus::Active,
            no_fly_zones,
            grid_cache: DerivedGridCache::default(),
        })
    }

    pub fn no_fly_zones(&self) -> &[Polygon] {
        &self.no_fly_zones
    }

    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn start(&self) -> Point3 {
        self.start
    }

    pub fn first_waypoint(&self) -> Point3 {
        self.first_waypoint
    }

    /// Take out the batch solver's grid sums (derived state, never stored),
    /// so that a service can keep them while the session itself is stored.
    pub fn take_grid_cache(&mut self) -> GridCache {
        std::mem::take(&mut self.grid_cache.0)
    }

    /// Give back grid sums, e.g. from [`Self::take_grid_cache`]: any sums will
    /// do, as they are checked against the legs and rebuilt when they do not
    /// match, so the answers are the same bits.
    pub fn restore_grid_cache(&mut self, cache: GridCache) {
        self.grid_cache = DerivedGridCache(cache);
    }

    pub fn status(&self) -> SessionStatus {
        self.status
    }

    pub fn legs(&self) -> &[Vec<Sample>] {
        &self.legs
    }

    pub fn outcomes(&self) -> &[LegOutcome] {
        &self.outcomes
    }

    pub fn last_outcome(&self) -> Option<&LegOutcome> {
        self.outcomes.last()
    }

    /// Where the UAV should fly now: the first waypoint, then each outcome's next one.
    pub fn next_waypoint(&self) -> Option<Point3> {
        match self.outcomes.last() {
            None => Some(self.first_waypoint),
            Some(o) => o.next_waypoint,
        }
    }

    /// Every sample of the session, in flight order.
    pub fn all_samples(&self) -> Vec<Sample> {
        self.legs.iter().flatten().copied().collect()
    }

    /// Ingest one leg. On error nothing changes.
    pub fn ingest_leg(&mut self, samples: &[Sample]) -> Result<LegOutcome, LegError> {
        if self.status != SessionStatus::Active {
            return Err(LegError::SessionClosed {
                status: self.status,
            });
        }
        let config = self.config;
        let dims = config.roi.search_dims();
        validate_leg(samples, &config.limits, dims)?;

        let mut rng = self.rng.clone();
        let prior = self.outcomes.last().map(|o| o.estimate);
        let leg_config = LegSolverConfig::from_session(&config);
        let leg = estimate_leg(samples, leg_config, prior.as_ref(), &mut rng);
        let sigma = config.channel.shadowing_sigma_db;
        let leg_confidence = leg_confidence(
            samples,
            &leg.estimate,
            leg.kappa_db,
            sigma,
            &config.confidence,
        );

        let mut fusion = self.fusion.clone();
        let mut grid_cache = std::mem::take(&mut self.grid_cache);
        let mut batch = None;
        let (estimate, covariance) = match config.estimator {
            EstimatorKind::Progressive => {
                let r = measurement_covariance(
                    &config.fusion,
                    leg_confidence,
                    leg.covariance.as_ref(),
                    dims,
                );
                let state = fuse(
                    fusion.as_ref(),
                    &leg.estimate,
                    &r,
                    config.fusion.process_noise_m2,
                );
                let out = (state.estimate, Some(state.covariance.clone()));
                fusion = Some(state);
                out
            }
            EstimatorKind::BatchMl => {
                let mut all = self.all_samples();
                all.extend_from_slice(samples);
                let solver = BatchSolverConfig::from_session(&config);
                let extra: Vec<Point3> = prior.into_iter().collect();
                let b =
                    estimate_batch_with_cache(&all, solver, &extra, &mut rng, &mut grid_cache.0);
                let out = (b.estimate, b.covariance.clone());
                batch = Some(b);
                out
            }
            EstimatorKind::WeightedCentroid => {
                let mut all = self.all_samples();
                all.extend_from_slice(samples);
                let c = weighted_centroid(&all, config.roi.z_min_m).unwrap_or(leg.estimate);
                (c, None)
            }
            EstimatorKind::Trilateration => {
                let mut all = self.all_samples();
                all.extend_from_slice(samples);
                let t = trilateration(
                    &all,
                    &config.channel,
                    &config.roi,
                    &config.baseline,
                    prior.as_ref(),
                );
                // No triple with a solution inside the ROI: keep the previous estimate (or the leg's).
                (t.or(prior).unwrap_or(leg.estimate), None)
            }
        };
        let error_ellipse = covariance
            .as_ref()
            .map(|c| c.error_ellipse(ELLIPSE_PROBABILITY));
        let estimate_confidence = self.estimate_confidence(samples, &estimate);

        let leg_number = self.legs.len() + 1;
        let (status, stop_reason) = self.stop_rule(leg_number, &estimate, error_ellipse.as_ref());
        let (mut status, mut stop_reason) = (status, stop_reason);
        let mut next_waypoint = None;
        let mut next_leg_plan = None;
        if status == SessionStatus::Active {
            let last = samples[samples.len() - 1].position;
            let first = samples[0].position;
            let heading = (last.y_m - first.y_m).atan2(last.x_m - first.x_m);
            let airspace = Airspace {
                roi: &config.roi,
                no_fly: &self.no_fly_zones,
            };
            let plan = match config.planner.mode {
                PlanningMode::TowardEstimate => {
                    planner::next_waypoint(&last, heading, &estimate, &config.planner, &airspace)
                }
                PlanningMode::InformationDriven => {
                    let mut all = self.all_samples();
                    all.extend_from_slice(samples);
                    let posterior = Posterior {
                        samples: &all,
                        channel: &config.channel,
                        estimate,
                        covariance: covariance.as_ref(),
                        legs_flown: leg_number,
                        // The batch fit's (configured or estimated) correlation, else the configured one.
                        decorrelation_m: batch
                            .as_ref()
                            .map_or(config.batch.decorrelation_m, |b| b.decorrelation_m),
                    };
                    planner::information_waypoint(
                        &last,
                        heading,
                        &posterior,
                        &config.planner,
                        &airspace,
                    )
                }
            };
            match plan {
                Some((w, p)) => {
                    next_waypoint = Some(w);
                    next_leg_plan = Some(p);
                }
                None => {
                    status = SessionStatus::Terminated;
                    stop_reason = Some(StopReason::NoAllowedLeg);
                }
            }
        }
        let outcome = LegOutcome {
            leg_number,
            leg,
            leg_confidence,
            estimate,
            estimator: config.estimator,
            estimate_confidence,
            covariance,
            error_ellipse,
            batch,
            next_waypoint,
            next_leg_plan,
            status,
            stop_reason,
        };
        // Commit: everything above was computed on copies.
        self.rng = rng;
        self.fusion = fusion;
        self.grid_cache = grid_cache;
        self.legs.push(samples.to_vec());
        self.outcomes.push(outcome.clone());
        self.status = status;
        Ok(outcome)
    }

    /// Mean two-sided/CDF pair confidence (§3, the session's mode) of `estimate`
    /// over every leg, the new one included.
    fn estimate_confidence(&self, new_leg: &[Sample], estimate: &Point3) -> f64 {
        let sigma = self.config.channel.shadowing_sigma_db;
        let mut sum = 0.0;
        let mut count = 0usize;
        for leg in self
            .legs
            .iter()
            .map(Vec::as_slice)
            .chain(std::iter::once(new_leg))
        {
            let kappa = self.config.channel.kappa_db(mean_altitude_m(leg));
            for z in pair_residuals(leg, estimate, kappa, sigma) {
                sum += pair_confidence(z, self.config.confidence.mode);
                count += 1;
            }
        }
        if count == 0 {
            return self.config.confidence.min_confidence;
        }
        (sum / count as f64).clamp(self.config.confidence.min_confidence, 1.0)
    }

    fn stop_rule(
        &self,
        leg_number: usize,
        estimate: &Point3,
        ellipse: Option<&ErrorEllipse>,
    ) -> (SessionStatus, Option<StopReason>) {
        let t = &self.config.termination;
        if leg_number >= t.min_legs {
            if let (Some(target), Some(e)) = (t.target_radius95_m, ellipse)
                && e.semi_major_m < target
            {
                return (
                    SessionStatus::Converged,
                    Some(StopReason::TargetUncertainty {
                        radius95_m: e.semi_major_m,
                        target_m: target,
                    }),
                );
            }
            let window = t.converge_window_legs;
            // An estimate held on the ROI's edge is the box stopping the solver, not convergence.
            if self.outcomes.len() >= window && !self.config.roi.on_horizontal_edge(estimate) {
                let moved_m = self.outcomes[self.outcomes.len() - window..]
                    .iter()
                    .map(|o| o.estimate.distance_m(estimate))
                    .fold(0.0, f64::max);
                if moved_m < t.converge_move_m {
                    return (
                        SessionStatus::Converged,
                        Some(StopReason::EstimateSettled {
                            moved_m,
                            threshold_m: t.converge_move_m,
                            window_legs: window,
                        }),
                    );
                }
            }
        }
        if leg_number >= t.max_legs {
            return (
                SessionStatus::Terminated,
                Some(StopReason::MaxLegs {
                    max_legs: t.max_legs,
                }),
            );
        }
        (SessionStatus::Active, None)
    }
}
