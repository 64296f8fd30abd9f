//! The progressive localisation session: a pure, serialisable state machine.
//!
//! `Session::new(config, start, seed)` → `first_waypoint()` → `ingest_leg(samples)`
//! per leg, each answering with a [`LegOutcome`]. Same inputs and seed give
//! bit-identical outputs; an invalid leg is rejected with a [`LegError`] and
//! leaves the session unchanged.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::baselines::{trilateration, weighted_centroid};
use super::batch::{BatchEstimate, BatchSolverConfig, GridCache};
use super::confidence::{leg_confidence, pair_confidence, pair_residuals};
use super::config::PlanningMode;
use super::config::{EstimatorKind, FusedCovariance, SessionConfig};
use super::fusion::{
    FusionState, LegContribution, fuse, fused_covariance, measurement_covariance,
    pooled_fit_covariance,
};
use super::geometry::{Covariance, ErrorEllipse, Point3, Sample};
use super::leg::{LegEstimate, LegSolverConfig, estimate_leg, mean_altitude_m};
use super::overhead::estimate_batch_gated;
use super::planner::{self, Airspace, LegPlan, Polygon, Posterior};
use super::rng::SeededRng;
use super::validation::{
    ConfigError, ValidLeg, check_leg_for, config_error, validate_no_fly_zones,
};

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
    /// `progressive`: the Kalman filter's own covariance (the paper's `P`,
    /// from the fixed or leg-geometry reference covariance), kept under its
    /// own name; `covariance` is the honest one of [`fused_covariance`].
    #[serde(default)]
    pub reference_covariance: Option<Covariance>,
    /// The estimate lies on the ROI's horizontal boundary: the source may be
    /// outside the search area.
    #[serde(default)]
    pub on_roi_boundary: bool,
    /// Batch ML details when the batch estimator is flown.
    pub batch: Option<BatchEstimate>,
    /// Where to fly next; `None` once the session has stopped.
    pub next_waypoint: Option<Point3>,
    pub next_leg_plan: Option<LegPlan>,
    pub status: SessionStatus,
    pub stop_reason: Option<StopReason>,
}

/// A number in a message: as written when of ordinary size, in scientific
/// notation when huge or tiny (`1e308`, not its 309 digits).
pub struct Compact(pub f64);

impl Compact {
    /// Magnitudes shown in full lie in `[SMALLEST, LARGEST)` (or are zero).
    const SMALLEST: f64 = 1e-4;
    const LARGEST: f64 = 1e15;
}

impl std::fmt::Display for Compact {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let magnitude = self.0.abs();
        if self.0 == 0.0
            || (Self::SMALLEST..Self::LARGEST).contains(&magnitude)
            || !self.0.is_finite()
        {
            write!(f, "{}", self.0)
        } else {
            write!(f, "{:e}", self.0)
        }
    }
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
    #[error("sample {index}: altitude {} m must be above the ground (> 0)", Compact(*.altitude_m))]
    AltitudeNotPositive { index: usize, altitude_m: f64 },
    #[error(
        "sample {index}: {field} = {} is outside [{}, {}]",
        Compact(*.value),
        Compact(*.min),
        Compact(*.max)
    )]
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
    #[error(
        "sample {index}: position is {outside_m:.0} m outside the region of interest (at most {limit_m:.0} m, one ROI diagonal, is accepted): are the samples in the session's local frame?"
    )]
    FarOutsideRoi {
        index: usize,
        outside_m: f64,
        limit_m: f64,
    },
}

/// Check a configuration and a start point before a session is made of them.
pub fn validate_config(config: &SessionConfig, start: &Point3) -> Result<(), ConfigError> {
    config.validate()?;
    if !start.is_finite() || !config.roi.contains_horizontal(start) {
        return Err(config_error(
            "start",
            "must be a finite point inside the region of interest",
        ));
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
        validate_no_fly_zones(&no_fly_zones, &start)?;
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

    /// Ingest one leg, checking its samples first. On error nothing changes.
    pub fn ingest_leg(&mut self, samples: &[Sample]) -> Result<LegOutcome, LegError> {
        self.ensure_active()?;
        check_leg_for(samples, &self.config)?;
        self.ingest_checked(samples)
    }

    /// Ingest a leg already checked (against this session's limits; one
    /// checked against others is checked again). On error nothing changes.
    pub fn ingest_valid_leg(&mut self, leg: &ValidLeg) -> Result<LegOutcome, LegError> {
        self.ensure_active()?;
        if !leg.checked_for(&self.config) {
            check_leg_for(leg.samples(), &self.config)?;
        }
        self.ingest_checked(leg.samples())
    }

    fn ensure_active(&self) -> Result<(), LegError> {
        match self.status {
            SessionStatus::Active => Ok(()),
            status => Err(LegError::SessionClosed { status }),
        }
    }

    fn ingest_checked(&mut self, samples: &[Sample]) -> Result<LegOutcome, LegError> {
        let config = self.config;
        let dims = config.roi.search_dims();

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
        let mut reference_covariance = None;
        // Every sample with this leg's, copied once for whatever needs them.
        let all = std::cell::OnceCell::new();
        let all_samples = || {
            all.get_or_init(|| {
                let mut all = self.all_samples();
                all.extend_from_slice(samples);
                all
            })
            .as_slice()
        };
        // The covariance the information planner scores candidates with, when
        // not the reported one.
        let mut planner_covariance = None;
        let (estimate, covariance) = match config.estimator {
            EstimatorKind::Progressive => {
                let r = measurement_covariance(
                    &config.fusion,
                    leg_confidence,
                    leg.covariance.as_ref(),
                    dims,
                );
                let mut state = fuse(
                    fusion.as_ref(),
                    &leg.estimate,
                    &r,
                    config.fusion.process_noise_m2,
                );
                // Matrix weights (leg geometry) can extrapolate beyond every
                // leg estimate; the source is searched inside the ROI only.
                // (Scalar weights, the paper's fixed p0, never leave the hull.)
                state.estimate = config.roi.clamp(&state.estimate);
                let legs: Vec<LegContribution<'_>> = self
                    .outcomes
                    .iter()
                    .map(|o| LegContribution {
                        estimate: &o.leg.estimate,
                        confidence: o.leg_confidence,
                        covariance: o.leg.covariance.as_ref(),
                    })
                    .chain(std::iter::once(LegContribution {
                        estimate: &leg.estimate,
                        confidence: leg_confidence,
                        covariance: leg.covariance.as_ref(),
                    }))
                    .collect();
                let of_legs = fused_covariance(
                    &config.fusion,
                    &legs,
                    &state.estimate,
                    dims,
                    ELLIPSE_PROBABILITY,
                );
                let honest = match config.fusion.covariance {
                    FusedCovariance::PooledFit => {
                        pooled_fit_covariance(all_samples(), &config, &state.estimate)
                    }
                    FusedCovariance::Legs => of_legs.clone(),
                };
                // Where to fly follows the legs' covariance whichever is
                // reported: on the realistic world the planner fed the pooled
                // fit's held the source less often (docs/RESULTS.md).
                planner_covariance = of_legs;
                reference_covariance = Some(state.covariance.clone());
                let out = (state.estimate, honest);
                fusion = Some(state);
                out
            }
            EstimatorKind::BatchMl => {
                let solver = BatchSolverConfig::from_session(&config);
                let extra: Vec<Point3> = prior.into_iter().collect();
                let b = estimate_batch_gated(
                    all_samples(),
                    solver,
                    &extra,
                    &mut rng,
                    &mut grid_cache.0,
                );
                let out = (b.estimate, b.covariance.clone());
                batch = Some(b);
                out
            }
            EstimatorKind::WeightedCentroid => {
                let c =
                    weighted_centroid(all_samples(), config.roi.z_min_m).unwrap_or(leg.estimate);
                (c, None)
            }
            EstimatorKind::Trilateration => {
                let t = trilateration(
                    all_samples(),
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
                    let posterior = Posterior {
                        samples: all_samples(),
                        channel: &config.channel,
                        estimate,
                        // The batch fit's local curvature: the allowances for
                        // model error widen the ellipse, not where to fly.
                        covariance: batch
                            .as_ref()
                            .and_then(|b| b.curvature_covariance.as_ref())
                            .or(planner_covariance.as_ref())
                            .or(covariance.as_ref()),
                        legs_flown: leg_number,
                        // The correlation this leg's batch fit reckons its
                        // information with, else the configured one.
                        decorrelation_m: batch.as_ref().map_or(config.batch.decorrelation_m, |b| {
                            b.information_decorrelation_m
                        }),
                        // And its white share, when the planner is to take it.
                        nugget_fraction: batch
                            .as_ref()
                            .filter(|_| config.batch.information_nugget)
                            .and_then(|b| b.information_nugget_fraction)
                            .unwrap_or(0.0),
                        // A fit that does not whiten is as precise as its
                        // sandwich under that structure.
                        plain_fit: config.batch.plain_fit_information
                            && batch.as_ref().is_some_and(|b| b.decorrelation_m.is_none()),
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
            reference_covariance,
            on_roi_boundary: config.roi.on_horizontal_edge(&estimate),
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
            // A still estimate whose ellipse is still wide has stalled, not converged.
            let uncertainty_agrees =
                ellipse.is_none_or(|e| e.semi_major_m <= t.converge_max_radius95_m);
            if self.outcomes.len() >= window
                && uncertainty_agrees
                && !self.config.roi.on_horizontal_edge(estimate)
            {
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

/// The part of a [`Session`] that does not grow with its legs: everything
/// but the legs' samples and outcomes, plus the number of legs and the last
/// estimate (so that a listing needs no leg). A store keeps it in one small
/// record rewritten per leg, and each leg ([`SessionLeg`]) in a record of its
/// own written once: [`Session::into_parts`] splits a session so,
/// [`Session::from_parts`] rebuilds it, checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionHead {
    config: SessionConfig,
    seed: u64,
    rng: SeededRng,
    start: Point3,
    first_waypoint: Point3,
    fusion: Option<FusionState>,
    status: SessionStatus,
    no_fly_zones: Vec<Polygon>,
    /// How many legs the session holds.
    leg_count: usize,
    /// The session's estimate after its last leg (`None` before the first).
    last_estimate: Option<Point3>,
}

impl SessionHead {
    pub fn config(&self) -> &SessionConfig {
        &self.config
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn status(&self) -> SessionStatus {
        self.status
    }

    /// How many legs the session holds.
    pub fn leg_count(&self) -> usize {
        self.leg_count
    }

    /// The session's estimate after its last leg (`None` before the first).
    pub fn last_estimate(&self) -> Option<Point3> {
        self.last_estimate
    }
}

/// One ingested leg of a [`Session`]: its samples and the session's answer to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionLeg {
    pub samples: Vec<Sample>,
    pub outcome: LegOutcome,
}

/// Why [`Session::from_parts`] refused a head and legs: they do not make one session.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum PartsError {
    #[error("the head counts {head} legs, {given} were given")]
    LegCount { head: usize, given: usize },
    #[error("leg {index} (1-based) answers as leg {leg_number}")]
    LegNumber { index: usize, leg_number: usize },
    #[error("leg {index} (1-based) holds no samples")]
    NoSamples { index: usize },
    #[error("leg {index} (1-based) was answered by another estimator than the session's")]
    Estimator { index: usize },
    #[error("leg {index} (1-based) stopped the session, yet more legs follow it")]
    StoppedEarly { index: usize },
    #[error("the head's status is {head:?}, the last leg left the session {last:?}")]
    Status {
        head: SessionStatus,
        last: SessionStatus,
    },
    #[error("the head's last estimate is not the last leg's estimate")]
    LastEstimate,
}

impl Session {
    /// The head of this session (a copy; the legs stay).
    pub fn head(&self) -> SessionHead {
        SessionHead {
            config: self.config,
            seed: self.seed,
            rng: self.rng.clone(),
            start: self.start,
            first_waypoint: self.first_waypoint,
            fusion: self.fusion.clone(),
            status: self.status,
            no_fly_zones: self.no_fly_zones.clone(),
            leg_count: self.legs.len(),
            last_estimate: self.outcomes.last().map(|o| o.estimate),
        }
    }

    /// Leg `index` (0-based) of this session, copied: what a store appends.
    pub fn leg_part(&self, index: usize) -> Option<SessionLeg> {
        Some(SessionLeg {
            samples: self.legs.get(index)?.clone(),
            outcome: self.outcomes.get(index)?.clone(),
        })
    }

    /// The head and every leg, in order. [`Session::from_parts`] rebuilds the
    /// same session (the batch solver's grid sums, derived state, are dropped
    /// and rebuilt on the next leg, with the same answers).
    pub fn into_parts(self) -> (SessionHead, Vec<SessionLeg>) {
        let head = self.head();
        let legs = self
            .legs
            .into_iter()
            .zip(self.outcomes)
            .map(|(samples, outcome)| SessionLeg { samples, outcome })
            .collect();
        (head, legs)
    }

    /// The session of `head` and `legs` (in order), checked to be one: as
    /// many legs as the head counts, numbered 1, 2, …, none empty, all
    /// answered by the session's estimator, only the last one stopping the
    /// session and leaving it in the head's status, the head's last estimate
    /// the last leg's.
    pub fn from_parts(head: SessionHead, legs: Vec<SessionLeg>) -> Result<Self, PartsError> {
        if legs.len() != head.leg_count {
            return Err(PartsError::LegCount {
                head: head.leg_count,
                given: legs.len(),
            });
        }
        for (leg, index) in legs.iter().zip(1usize..) {
            if leg.outcome.leg_number != index {
                return Err(PartsError::LegNumber {
                    index,
                    leg_number: leg.outcome.leg_number,
                });
            }
            if leg.samples.is_empty() {
                return Err(PartsError::NoSamples { index });
            }
            if leg.outcome.estimator != head.config.estimator {
                return Err(PartsError::Estimator { index });
            }
            if index < legs.len() && leg.outcome.status != SessionStatus::Active {
                return Err(PartsError::StoppedEarly { index });
            }
        }
        let last = legs
            .last()
            .map_or(SessionStatus::Active, |l| l.outcome.status);
        if last != head.status {
            return Err(PartsError::Status {
                head: head.status,
                last,
            });
        }
        if legs.last().map(|l| l.outcome.estimate) != head.last_estimate {
            return Err(PartsError::LastEstimate);
        }
        let (samples, outcomes) = legs.into_iter().map(|l| (l.samples, l.outcome)).unzip();
        Ok(Self {
            config: head.config,
            seed: head.seed,
            rng: head.rng,
            start: head.start,
            first_waypoint: head.first_waypoint,
            legs: samples,
            outcomes,
            fusion: head.fusion,
            status: head.status,
            no_fly_zones: head.no_fly_zones,
            grid_cache: DerivedGridCache::default(),
        })
    }
}

#[cfg(test)]
mod parts_tests {
    #![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

    use super::*;

    /// Eleven noise-free samples from `from` to `to`, a source at (40, 300).
    fn leg(from: Point3, to: Point3) -> Vec<Sample> {
        (0..=10)
            .map(|k| {
                let t = f64::from(k) / 10.0;
                let p = Point3::new(
                    from.x_m + t * (to.x_m - from.x_m),
                    from.y_m + t * (to.y_m - from.y_m),
                    from.z_m + t * (to.z_m - from.z_m),
                );
                let d_m = (p.x_m - 40.0).hypot(p.y_m - 300.0).hypot(p.z_m);
                Sample::new(p, -40.0 - 20.0 * (d_m / 10.0).log10())
            })
            .collect()
    }

    /// A session of `estimator` after `legs` legs (fewer if it stopped).
    fn flown(estimator: EstimatorKind, legs: usize) -> Session {
        let config = SessionConfig {
            estimator,
            ..SessionConfig::default()
        };
        let mut s = Session::new(config, Point3::new(10.0, -20.0, 0.0), 77).unwrap();
        let mut from = s.start();
        for _ in 0..legs {
            let Some(to) = s.next_waypoint() else { break };
            s.ingest_leg(&leg(from, to)).unwrap();
            from = to;
        }
        s
    }

    /// Short, erratic legs (3–6 readings anywhere in the ROI, any power)
    /// give a `progressive` session's pooled fit too little to fit or an
    /// ill-posed fit: every answer still has either no covariance or a
    /// finite, positive semidefinite one, and never a panic.
    #[test]
    fn the_pooled_fit_covariance_survives_short_erratic_legs() {
        let mut rng = SeededRng::from_seed(2027);
        let mut answered = 0;
        for seed in 0..40 {
            let config = SessionConfig {
                estimator: EstimatorKind::Progressive,
                ..SessionConfig::default()
            };
            let mut s = Session::new(config, Point3::new(0.0, 0.0, 100.0), seed).unwrap();
            for _ in 0..6 {
                let n = 3 + (rng.next_u64() % 4) as usize;
                let leg: Vec<Sample> = (0..n)
                    .map(|_| {
                        let p = Point3::new(
                            rng.uniform_in(-600.0, 600.0),
                            rng.uniform_in(-600.0, 600.0),
                            100.0,
                        );
                        Sample::new(p, rng.uniform_in(-110.0, -30.0))
                    })
                    .collect();
                let Ok(outcome) = s.ingest_leg(&leg) else {
                    continue;
                };
                answered += 1;
                if let Some(c) = &outcome.covariance {
                    let m = c.to_matrix();
                    assert!(c.is_finite(), "{c:?}");
                    assert!(m[(0, 0)] >= 0.0 && m[(1, 1)] >= 0.0, "{c:?}");
                    assert!(
                        m[(0, 0)] * m[(1, 1)] - m[(0, 1)] * m[(1, 0)]
                            >= -1e-6 * m[(0, 0)] * m[(1, 1)],
                        "{c:?}"
                    );
                }
                if s.status() != SessionStatus::Active {
                    break;
                }
            }
        }
        assert!(answered > 100, "only {answered} legs answered");
    }

    #[test]
    fn rebuilt_session_equals_the_original_and_flies_on_bit_for_bit() {
        for estimator in [
            EstimatorKind::Progressive,
            EstimatorKind::BatchMl,
            EstimatorKind::WeightedCentroid,
        ] {
            for legs in [0, 1, 4] {
                let mut original = flown(estimator, legs);
                let (head, parts) = original.clone().into_parts();
                assert_eq!(head, original.head());
                assert_eq!(head.leg_count(), original.legs().len());
                assert_eq!(
                    head.last_estimate(),
                    original.last_outcome().map(|o| o.estimate)
                );
                for (k, part) in parts.iter().enumerate() {
                    assert_eq!(original.leg_part(k).as_ref(), Some(part));
                }
                let mut rebuilt = Session::from_parts(head, parts).unwrap();
                assert_eq!(rebuilt, original, "{estimator:?} after {legs} legs");
                // The next leg: the same answer, every bit (Debug prints each f64 exactly).
                let Some(to) = original.next_waypoint() else {
                    continue;
                };
                let from = original.legs().last().map_or(original.start(), |l| {
                    l.last().map_or(original.start(), |s| s.position)
                });
                let next = leg(from, to);
                let a = original.ingest_leg(&next).unwrap();
                let b = rebuilt.ingest_leg(&next).unwrap();
                assert_eq!(format!("{a:?}"), format!("{b:?}"));
                assert_eq!(rebuilt, original);
            }
        }
    }

    #[test]
    fn parts_that_are_not_one_session_are_refused() {
        let session = flown(EstimatorKind::WeightedCentroid, 3);
        assert_eq!(session.legs().len(), 3, "the fixture flies three legs");
        let (head, legs) = session.into_parts();

        let mut short = legs.clone();
        short.pop();
        assert_eq!(
            Session::from_parts(head.clone(), short),
            Err(PartsError::LegCount { head: 3, given: 2 })
        );

        let mut swapped = legs.clone();
        swapped.swap(0, 1);
        assert_eq!(
            Session::from_parts(head.clone(), swapped),
            Err(PartsError::LegNumber {
                index: 1,
                leg_number: 2
            })
        );

        let mut empty = legs.clone();
        empty[1].samples.clear();
        assert_eq!(
            Session::from_parts(head.clone(), empty),
            Err(PartsError::NoSamples { index: 2 })
        );

        let mut other = legs.clone();
        other[2].outcome.estimator = EstimatorKind::BatchMl;
        assert_eq!(
            Session::from_parts(head.clone(), other),
            Err(PartsError::Estimator { index: 3 })
        );

        let mut stopped = legs.clone();
        stopped[0].outcome.status = SessionStatus::Converged;
        assert_eq!(
            Session::from_parts(head.clone(), stopped),
            Err(PartsError::StoppedEarly { index: 1 })
        );

        let mut closed = head.clone();
        closed.status = SessionStatus::Terminated;
        assert_eq!(
            Session::from_parts(closed, legs.clone()),
            Err(PartsError::Status {
                head: SessionStatus::Terminated,
                last: SessionStatus::Active
            })
        );

        let mut moved = head.clone();
        moved.last_estimate = Some(Point3::new(1.0, 2.0, 3.0));
        assert_eq!(
            Session::from_parts(moved, legs.clone()),
            Err(PartsError::LastEstimate)
        );

        assert!(Session::from_parts(head, legs).is_ok());
    }
}
