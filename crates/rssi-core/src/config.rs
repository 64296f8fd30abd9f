//! Every tunable number of the core, one config type per concern, with the
//! defaults documented beside them (and in `docs/ALGORITHM_CHOICES.md`).

use serde::{Deserialize, Serialize};

use super::geometry::RegionOfInterest;

/// The UAV-to-ground channel (docs/METHOD.md §1): `R = P − κ(h)·log10(d) + ε`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ChannelConfig {
    /// Carrier frequency, GHz (the paper prints "2450 Hz"; it is 2.45 GHz).
    pub frequency_ghz: f64,
    /// `A` of `κ(h) = 10·A·h^B`.
    pub a: f64,
    /// `B` of `κ(h) = 10·A·h^B`.
    pub b: f64,
    /// Standard deviation of the shadowing term ε, dB.
    pub shadowing_sigma_db: f64,
}

impl Default for ChannelConfig {
    fn default() -> Self {
        Self {
            frequency_ghz: 2.45,
            a: 2.772,
            b: -0.04724,
            shadowing_sigma_db: 2.0,
        }
    }
}

/// Particle swarm optimisation (docs/METHOD.md §2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PsoConfig {
    pub particles: usize,
    /// Inertia weight ω.
    pub inertia: f64,
    /// Cognitive coefficient c1 (pull toward the particle's own best).
    pub cognitive: f64,
    /// Social coefficient c2 (pull toward the swarm's best).
    pub social: f64,
    pub max_iterations: usize,
    /// Stop when the best cost has not improved by `stall_rel_tol` (relative)
    /// for this many consecutive iterations.
    pub stall_iterations: usize,
    pub stall_rel_tol: f64,
    /// Initial velocities are uniform in ±(this × box width) per axis.
    pub initial_velocity_fraction: f64,
    /// Velocities are clamped to ±(this × box width) per axis.
    pub max_velocity_fraction: f64,
}

impl Default for PsoConfig {
    fn default() -> Self {
        Self {
            particles: 40,
            inertia: 0.72,
            cognitive: 1.49,
            social: 1.49,
            max_iterations: 100,
            stall_iterations: 20,
            stall_rel_tol: 1e-9,
            initial_velocity_fraction: 0.1,
            max_velocity_fraction: 0.25,
        }
    }
}

/// Levenberg–Marquardt (MINPACK `lmder` port of the `levenberg-marquardt` crate).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LmConfig {
    /// Relative reduction of the cost below which LM stops.
    pub ftol: f64,
    /// Relative step length below which LM stops (‖Δx‖ < ε of the paper).
    pub xtol: f64,
    /// Orthogonality of residuals and Jacobian columns below which LM stops.
    pub gtol: f64,
    /// At most `patience × (parameters + 1)` residual evaluations.
    pub patience: usize,
}

impl Default for LmConfig {
    fn default() -> Self {
        Self {
            ftol: 1e-12,
            xtol: 1e-12,
            gtol: 1e-14,
            patience: 100,
        }
    }
}

/// How a leg's fit is scored (docs/METHOD.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ConfidenceMode {
    /// `c = erfc(|z|/√2)`: the probability of a residual at least this large; 1 for a perfect fit.
    #[default]
    TwoSided,
    /// `c = Φ(z)`: the paper's literal formula (asymmetric, 0.5 on perfect data).
    PaperCdf,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ConfidenceConfig {
    pub mode: ConfidenceMode,
    /// Lower clamp of a leg's confidence so the fusion never divides by zero.
    pub min_confidence: f64,
}

impl Default for ConfidenceConfig {
    fn default() -> Self {
        Self {
            mode: ConfidenceMode::TwoSided,
            min_confidence: 1e-3,
        }
    }
}

/// The reference measurement covariance `p0` of the Kalman fusion (docs/METHOD.md §4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ReferenceCovariance {
    /// The paper's literal form: `R_i = (p0 / l_i)·I` with a fixed `p0`, m².
    Fixed { p0_m2: f64 },
    /// `R_i = C_i / l_i`, where `C_i` is the leg estimate's covariance from the
    /// LM Jacobian of its distance ratios and the shadowing σ: the same
    /// confidence weighting, with a covariance in m² that knows the geometry.
    LegGeometry,
}

/// How per-leg estimates are weighted in the fusion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FusionWeighting {
    /// `R_i ∝ 1 / l_i` (the paper).
    #[default]
    Confidence,
    /// Every leg weighs the same (ablation of the confidence score).
    Equal,
}

/// What a `progressive` session's reported covariance (its 95 % ellipse)
/// is derived from; the fused point is the paper's either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum FusedCovariance {
    /// A batch fit of every sample so far, started from the fused point
    /// (no grid search): its covariance, with every allowance of the batch
    /// estimator, plus the outer product of the fused point's offset from
    /// the fit's optimum (docs/METHOD.md §4). The legs' errors are not
    /// independent (they share the field, the exponent error and the
    /// antenna's null), and one fit of all samples sees what they share.
    PooledFit,
    /// The legs' own covariances propagated through the fusion weights, or
    /// the scatter of the per-leg estimates, whichever is larger (no fit of
    /// the pooled samples). What every session stored before this setting
    /// existed used (a stored configuration without the field reads as this
    /// one, so it replays bit for bit).
    #[default]
    Legs,
}

impl FusedCovariance {
    /// The covariance a stored configuration without the field used.
    pub fn stored_before_the_setting() -> Self {
        Self::Legs
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FusionConfig {
    pub reference_covariance: ReferenceCovariance,
    pub weighting: FusionWeighting,
    /// Process noise `Q = q·I`, m² per leg (0: the source does not move).
    pub process_noise_m2: f64,
    /// Floor and ceiling of a leg-geometry variance, m², so that a leg that
    /// carries no position (variance in km²) or a perfect one (0) stays usable.
    pub min_leg_variance_m2: f64,
    pub max_leg_variance_m2: f64,
    /// What the fused estimate's covariance is derived from.
    /// (Absent from a stored configuration: the legs', as before the option existed.)
    #[serde(default = "FusedCovariance::stored_before_the_setting")]
    pub covariance: FusedCovariance,
    /// How the pooled fit of [`FusedCovariance::PooledFit`] estimates the
    /// shadowing's structure (the batch settings give everything else).
    #[serde(default)]
    pub pooled_structure_estimate: StructureEstimate,
    /// Whether the pooled fit of [`FusedCovariance::PooledFit`] widens its
    /// covariance for the likelihood's mass as the batch settings say
    /// ([`BatchConfig::likelihood_mass_points_per_axis`]); off by default
    /// (and when absent from a stored configuration): the pooled covariance
    /// already adds the fused point's offset from the fit.
    #[serde(default)]
    pub pooled_likelihood_mass_region: bool,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            reference_covariance: ReferenceCovariance::Fixed { p0_m2: 10_000.0 },
            weighting: FusionWeighting::Confidence,
            process_noise_m2: 0.0,
            min_leg_variance_m2: 1.0,
            max_leg_variance_m2: 1e8,
            covariance: FusedCovariance::PooledFit,
            // Three to six times cheaper per fit than the likelihood on the
            // realistic world's hovered flights (about the same on the
            // ground route), and the better calibrated of the two on the
            // selection seed (docs/RESULTS.md).
            pooled_structure_estimate: StructureEstimate::Correlogram,
            // With it, the pooled fit's ellipse held the source in
            // 93.5–98.5 % of the realistic world's trials per scenario on
            // the selection seed (93.0–97.0 % without it), over the band
            // on the encircling route.
            pooled_likelihood_mass_region: false,
        }
    }
}

/// Flight geometry of the progressive search (docs/METHOD.md §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlannerConfig {
    /// Length `L` of one leg toward the estimate (the paper's rule), m.
    pub leg_length_m: f64,
    /// Distance between two samples along a leg, m.
    pub sample_spacing_m: f64,
    /// Flight altitude above ground, m.
    pub altitude_m: f64,
    /// How many headings (evenly spaced turns) are tried before a waypoint
    /// that would leave the region of interest is clamped into it.
    pub heading_candidates: usize,
    /// How the next leg is chosen.
    pub mode: PlanningMode,
    /// Shortest leg the information-driven planner may choose, m.
    pub min_leg_length_m: f64,
    /// Longest leg the information-driven planner flies, m: its opening and
    /// approach legs, and the longest candidate (`leg_length_m` is the paper's
    /// `L`, flown by `TowardEstimate`).
    pub max_leg_length_m: f64,
    /// Headings the information-driven planner compares.
    pub information_headings: usize,
    /// Leg lengths, evenly spaced from `min_leg_length_m` to `max_leg_length_m`, it compares.
    pub information_lengths: usize,
    /// Legs flown as the opening pattern before information drives the plan:
    /// leg 1 on a seeded heading, leg 2 at a right angle to it.
    pub opening_legs: usize,
    /// The information-driven planner heads toward the estimate while the
    /// UAV is farther than this from it, m (0: always toward the estimate; a
    /// distance beyond the ROI: information from the first leg after the opening).
    pub approach_distance_m: f64,
}

/// The planner's policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PlanningMode {
    /// The paper: `L` toward the estimate (across the previous leg when within `L`).
    TowardEstimate,
    /// The default: toward the estimate while farther than
    /// `approach_distance_m` from it, then the candidate leg that most
    /// shrinks the expected posterior uncertainty: the mean, over points of
    /// the current posterior, of the Cramér–Rao horizontal variance of all
    /// samples plus the candidate's (docs/RESULTS.md has the comparison).
    #[default]
    InformationDriven,
}

impl PlanningMode {
    /// The planner a simulated flight of `estimator` uses in the tests,
    /// experiments and `rssi-locator fly`: the paper's rule for the paper's
    /// progressive method (its figures are the paper's flight), the session
    /// default for every other estimator.
    pub fn for_simulated_flight(estimator: EstimatorKind) -> Self {
        match estimator {
            EstimatorKind::Progressive => Self::TowardEstimate,
            _ => PlannerConfig::default().mode,
        }
    }
}

impl PlannerConfig {
    /// The longest leg `mode` flies, m: `leg_length_m` toward the estimate,
    /// `max_leg_length_m` information-driven.
    pub fn longest_leg_m(&self) -> f64 {
        match self.mode {
            PlanningMode::TowardEstimate => self.leg_length_m,
            PlanningMode::InformationDriven => self.max_leg_length_m,
        }
    }
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            leg_length_m: 100.0,
            sample_spacing_m: 10.0,
            altitude_m: 100.0,
            heading_candidates: 72,
            mode: PlanningMode::InformationDriven,
            min_leg_length_m: 50.0,
            max_leg_length_m: 200.0,
            information_headings: 24,
            information_lengths: 4,
            opening_legs: 2,
            approach_distance_m: 200.0,
        }
    }
}

/// When a session stops, each with a stated reason.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TerminationConfig {
    /// The session is terminated after this many legs.
    pub max_legs: usize,
    /// No convergence is declared before this many legs.
    pub min_legs: usize,
    /// Converged when the estimate moved less than this, m, over the last
    /// `converge_window_legs` legs.
    pub converge_move_m: f64,
    pub converge_window_legs: usize,
    /// Converged when the 95 % error ellipse's semi-major axis falls below this, m.
    pub target_radius95_m: Option<f64>,
    /// "Estimate settled" needs the 95 % ellipse's semi-major axis at most
    /// this, m (an estimator without an ellipse is judged on movement alone).
    pub converge_max_radius95_m: f64,
}

impl Default for TerminationConfig {
    fn default() -> Self {
        Self {
            max_legs: 30,
            min_legs: 5,
            converge_move_m: 0.5,
            converge_window_legs: 3,
            target_radius95_m: None,
            converge_max_radius95_m: 100.0,
        }
    }
}

impl TerminationConfig {
    /// Set the leg budget, lowering `min_legs` to it when it is larger (a
    /// `min_legs` above `max_legs` is a contradiction the validation refuses).
    pub fn set_max_legs(&mut self, max_legs: usize) {
        self.max_legs = max_legs;
        self.min_legs = self.min_legs.min(max_legs);
    }
}

/// Which estimator a session flies with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorKind {
    /// The paper: per-leg PSO-LM on distance ratios, confidence-weighted Kalman fusion.
    Progressive,
    /// Maximum likelihood over every sample of the session (docs/METHOD.md §7).
    #[default]
    BatchMl,
    /// Iterative weighted centroid (baseline of §6), flown as its own policy.
    WeightedCentroid,
    /// RSSI-difference trilateration over all samples (baseline of §6), flown as its own policy.
    Trilateration,
}

/// The global start of the batch ML solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GlobalStart {
    /// Cost on a regular grid over the ROI, LM from the best few local minima
    /// of the grid (the default: see `docs/ALGORITHM_CHOICES.md` for the
    /// measured comparison, repeated by tests/core_efficiency.rs).
    #[default]
    GridMultistart,
    /// PSO over the ROI, LM from its best.
    Pso,
}

/// Which pairs of samples a whitening by an estimated shadowing structure
/// links (the whitened refit, `estimate_decorrelation`, and the
/// likelihood-ratio region, `structured_information`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CorrelationPairs {
    /// Each sample with the one observed before it along the flight (a
    /// Kalman filter of the correlated part, O(n) per evaluation): two
    /// samples close in space but far apart in the flight (crossing legs, a
    /// spot hovered again later) count as independent. What every session
    /// stored before the setting existed used (a stored configuration
    /// without the field reads as this one).
    #[default]
    FlightOrder,
    /// Every pair of observed samples: the whitening is the inverse
    /// Cholesky factor of their n × n correlation matrix (O(n³) once per
    /// solve, O(n²) per cost evaluation), the generalised least-squares
    /// cost of the geostatistical model.
    AllPairs,
}

/// How the shadowing's structure is estimated from the residuals of the
/// i.i.d. fit (with `estimate_nugget`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum StructureEstimate {
    /// A binned correlogram of residual pairs up to `decorrelation_max_lag_m`
    /// apart, fitted by weighted least squares. What every session stored
    /// before the setting existed used.
    #[default]
    Correlogram,
    /// The restricted (REML) likelihood of the samples over every pair, on
    /// a grid of distances and white shares (a Cholesky factor per
    /// candidate) up to `structure_likelihood_max_samples` observed
    /// samples, the correlogram above.
    Likelihood,
}

/// How the grid of the [`GlobalStart::GridMultistart`] start is searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GridSearch {
    /// Every cell of the `grid_points_per_axis` grid; LM from its best
    /// `multistarts` local minima, and the whitened refit from all of them
    /// again. What every session stored before this setting existed used
    /// (a stored configuration without the field reads as this one, so it
    /// replays bit for bit). The default: on the realistic world the coarse
    /// search's median error was higher in half the scenarios
    /// (docs/PERFORMANCE.md).
    #[default]
    Exhaustive,
    /// A grid of `coarse_grid_fraction` of the points per axis; LM from its best
    /// `coarse_multistarts` local minima, the extra starts (a session's
    /// previous estimate) and their mirror images across the flight: the
    /// same minimum as a dense grid and LM in the agreement test
    /// (tests/batch_agreement.rs) for a fraction of the grid's cost.
    CoarseToFine,
}

impl GridSearch {
    /// The search a stored configuration without the field used.
    pub fn stored_before_the_setting() -> Self {
        Self::Exhaustive
    }
}

/// The loss of the batch fit, on residuals in units of σ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum RobustLoss {
    /// Plain least squares (maximum likelihood for Gaussian shadowing).
    #[default]
    LeastSquares,
    /// Huber: quadratic within `threshold`·σ, linear beyond (IRLS weight `threshold/|z|`).
    Huber { threshold: f64 },
    /// Cauchy: weight `1/(1 + (z/scale)²)`; discounts gross outliers almost entirely.
    Cauchy { scale: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BatchConfig {
    pub global_start: GlobalStart,
    /// Exhaustive or coarse-to-fine search of the grid start.
    /// (Absent from a stored configuration: exhaustive, as before the option existed.)
    #[serde(default = "GridSearch::stored_before_the_setting")]
    pub grid_search: GridSearch,
    /// Grid points per horizontal axis (the z axis, when searched, gets a third of them).
    pub grid_points_per_axis: usize,
    /// LM runs from this many of the best grid cells (local minima first).
    pub multistarts: usize,
    /// Grid points per horizontal axis of the coarse-to-fine search, as a
    /// fraction of `grid_points_per_axis` (rounded; 48 → 32), so that a finer
    /// grid asked for stays finer.
    pub coarse_grid_fraction: f64,
    /// LM runs from this many of the best coarse grid cells (local minima first).
    pub coarse_multistarts: usize,
    /// Robust loss, solved by iteratively reweighted least squares.
    pub loss: RobustLoss,
    /// At most this many reweighting rounds of IRLS.
    pub irls_iterations: usize,
    /// With a robust loss, IRLS runs from this many of the least-squares
    /// solutions (those with the lowest robust objective).
    pub robust_starts: usize,
    /// A sample whose standardised residual exceeds this many σ is flagged as an outlier.
    pub outlier_threshold_sigma: f64,
    /// Decorrelation distance of the shadowing, m: the residuals are whitened
    /// with the exponential (Gudmundson) model along the flight. `None`: i.i.d.
    pub decorrelation_m: Option<f64>,
    /// Estimate a scale `s` of the path-loss exponent (`κ = s·κ(h)`) jointly
    /// with the source; falls back to `s = 1` when its standard deviation
    /// exceeds `exponent_max_std` (the geometry cannot tell).
    pub estimate_exponent: bool,
    /// Standard deviation of a Gaussian prior `s ~ N(1, std²)` on the
    /// exponent scale: the estimate is then the MAP one and never falls
    /// back (`exponent_max_std` applies only without a prior, `None`).
    pub exponent_prior_std: Option<f64>,
    pub exponent_max_std: f64,
    pub exponent_scale_min: f64,
    pub exponent_scale_max: f64,
    /// When `decorrelation_m` is not configured, estimate the decorrelation
    /// distance from the residuals of an i.i.d. fit and refit whitened with
    /// it; the residuals must show a correlation of at least
    /// `decorrelation_min_correlation` over `decorrelation_min_pairs`
    /// consecutive pairs at most `decorrelation_max_lag_m` apart. Off (the
    /// default): the estimate is the i.i.d. fit's, which on the realistic
    /// world ends closer to the source more often than the whitened refit
    /// (docs/RESULTS.md), while its uncertainty still follows the estimated
    /// structure (`structured_covariance`, `structured_information`).
    pub estimate_decorrelation: bool,
    pub decorrelation_max_lag_m: f64,
    pub decorrelation_min_pairs: usize,
    pub decorrelation_min_correlation: f64,
    /// Residuals of a smaller RMS than this, dB, are rounding (a noise-free
    /// fit), not shadowing: no correlation is estimated from them.
    pub decorrelation_min_residual_db: f64,
    /// The estimated distance is clamped to this range, m.
    pub decorrelation_range_m: (f64, f64),
    /// Estimate the white ("nugget") share of the shadowing beside its
    /// decorrelation distance, from a binned correlogram of the residuals,
    /// and whiten with both (the default: on the realistic world it is as
    /// accurate as the lag-one rule and its ellipse covers more often,
    /// docs/RESULTS.md). Off: the decorrelation distance from the lag-one
    /// rule, the white share from consecutive co-located readings
    /// (`colocated_within_m`), at least `min_nugget_fraction`, which on a
    /// dense route without repeated spots whitens as if there were no
    /// nugget. A stored configuration without the field reads as off, the
    /// rule of the sessions stored before it existed.
    #[serde(default)]
    pub estimate_nugget: bool,
    /// Distance bins of that correlogram over `decorrelation_max_lag_m`.
    pub correlogram_bins: usize,
    /// A bin with fewer pairs than this does not enter the fit.
    pub correlogram_min_bin_pairs: usize,
    /// Pairs are taken within this many samples of each other in flight order.
    pub correlogram_window_samples: usize,
    /// The correlogram's correlated share must be at least this many of its
    /// standard errors under independence, or the fit stays i.i.d.: the
    /// structure is estimated with its uncertainty, and a share the data
    /// cannot tell from 0 is not used. A stored configuration without the
    /// field reads as 0 (no such test), as every session stored before it
    /// was solved, so those replay unchanged.
    #[serde(default)]
    pub correlogram_min_share_z: f64,
    /// Readings at most this far apart count as taken at one spot, m: their
    /// residuals' correlation tells the white share of the shadowing.
    pub colocated_within_m: f64,
    /// The white share of every estimated whitening is at least this, so a
    /// difference of two readings at one spot is amplified at most
    /// `1/√min_nugget_fraction` times (the pure AR(1) whitening amplified it
    /// `1/√MIN_INNOVATION_VARIANCE` = 10 times).
    pub min_nugget_fraction: f64,
    /// Sensor floor, dBm: readings at or below it are censored (the true
    /// power is only known to be ≤ the floor) and fitted by a one-sided
    /// hinge instead of as measurements. `None`: every reading is a measurement.
    pub sensor_floor_dbm: Option<f64>,
    /// Report the covariance with `max(σ, σ̂)`, σ̂ the residual standard
    /// deviation, so that model error widens the ellipse instead of hiding.
    pub inflate_covariance: bool,
    /// When the residuals show a spatial structure (decorrelation distance
    /// and white share, estimated as for the whitening), report the
    /// covariance of the fit under that structure (the sandwich over every
    /// pair of samples, widened for σ estimated from the effective number of
    /// samples) whenever it is wider than the i.i.d. one: correlated
    /// shadowing and smooth model error make neighbouring residuals agree,
    /// so the samples carry less than their count.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub structured_covariance: bool,
    /// Refit without the readings whose elevation angle, seen from the first
    /// fit's estimate, exceeds this, degrees (an antenna null overhead reads
    /// them 10–20 dB low). `None`: every reading is fitted.
    pub max_elevation_deg: Option<f64>,
    /// Standard deviation of the path-loss exponent's scale `s` that the
    /// reported covariance allows for when the exponent is not estimated,
    /// dimensionless: the covariance gains `g·gᵀ·std²`, `g = ∂θ̂/∂s` (real
    /// flights show exponents ±20 % from the configured model). `None`: the
    /// exponent is taken as exact.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub exponent_uncertainty: Option<f64>,
    /// With `structured_covariance`, widen the reported covariance for the
    /// shadowing structure having been estimated: scaled (never narrowed)
    /// by the largest generalised eigenvalue of the sandwich under a more
    /// correlated structure (the decorrelation distance at the upper end of
    /// its 68 % profile interval, the white share 1.96 standard errors
    /// lower) against the sandwich under the estimate. Nothing changes
    /// where the fit finds no structure.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub structure_allowance: bool,
    /// Widen the covariance until its 95 % ellipse holds the likelihood-ratio
    /// region, found on a grid of this many points per horizontal axis over
    /// the ROI (a second minimum nearly as good as the estimate, or a long
    /// curved valley, which the curvature at the estimate cannot show).
    /// `None`: no such widening (the likelihood-mass widening, next, is
    /// its own setting).
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub likelihood_region_points_per_axis: Option<usize>,
    /// Widen the covariance also until its 95 % ellipse holds 95 % of the
    /// likelihood's mass over the ROI, found on a grid of this many points
    /// per horizontal axis beyond rings about the estimate (the likelihood,
    /// tempered by what the covariance allows for the noise before the
    /// exponent's allowance, taken as a density over the ROI). A likelihood nearly flat
    /// over a wide area with a sharp peak where the flight passed holds
    /// most of its mass away from the peak, which the likelihood ratio does
    /// not see: a peak among the samples that noise or model error made is
    /// as sharp as a true one. `None`: no such widening.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub likelihood_mass_points_per_axis: Option<usize>,
    /// With `structured_covariance` and a fit that was not whitened, the
    /// estimated structure still sets how much the samples carry: the
    /// likelihood-ratio region is read off the cost whitened with it (the
    /// i.i.d. cost of correlated residuals is too sharp, its region too
    /// small), and the information planner aims by it
    /// ([`crate::batch::BatchEstimate::information_decorrelation_m`]): the
    /// plain fit's covariance under it with `plain_fit_information`, else
    /// its Fisher information whitened with its decorrelation distance.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub structured_information: bool,
    /// Which sample pairs the whitening by an estimated structure links.
    #[serde(default)]
    pub correlation_pairs: CorrelationPairs,
    /// How the structure is estimated.
    #[serde(default)]
    pub structure_estimate: StructureEstimate,
    /// With `structured_information`, the information planner whitens its
    /// Fisher information with the estimated white share too (the Kalman
    /// filter the fit whitens with), not as if the shadowing had none.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub information_nugget: bool,
    /// With `structured_information` and a fit that is not whitened, the
    /// information planner scores legs by that plain fit's covariance under
    /// the estimated structure (the sandwich over every pair of samples),
    /// not by the whitened Fisher information, which credits the
    /// differences of neighbouring readings that only a whitening fit uses.
    /// (Absent from a stored configuration: off, as before the option existed.)
    #[serde(default)]
    pub plain_fit_information: bool,
    /// The likelihood estimate is made up to this many observed samples
    /// (its cost grows as their cube); a longer flight has pairs enough for
    /// the correlogram, which it then uses.
    pub structure_likelihood_max_samples: usize,
    /// The likelihood estimate takes a structure only when twice its log
    /// likelihood ratio against i.i.d. shadowing is at least this (5.99:
    /// χ² with 2 degrees of freedom at 95 %).
    pub structure_min_likelihood_ratio: f64,
    /// The likelihood estimate's structure widens the ellipse (the sandwich
    /// covariance, the region's whitened cost, the structure allowance)
    /// when twice its log likelihood ratio against i.i.d. shadowing is at
    /// least this; by default the planner's threshold, 5.99 (also when
    /// absent from a stored configuration).
    #[serde(default = "stored_covariance_structure_min_likelihood_ratio")]
    pub covariance_structure_min_likelihood_ratio: f64,
    /// The refit without overhead readings is made only when at least this
    /// many readings (and half of them) remain.
    pub min_samples_after_elevation_gate: usize,
}

/// Twice the log likelihood ratio a structure needs to be taken for the
/// whitened refit and the planner: χ² with 2 degrees of freedom at 95 %.
pub const STRUCTURE_MIN_LIKELIHOOD_RATIO: f64 = 5.99;

/// The same for the ellipse, by default the planner's (0 would let any
/// structure that fits the samples at least as well as i.i.d. shadowing
/// widen it: measured in docs/RESULTS.md, "The ellipse's structure
/// threshold", not the default).
pub const COVARIANCE_STRUCTURE_MIN_LIKELIHOOD_RATIO: f64 = STRUCTURE_MIN_LIKELIHOOD_RATIO;

fn stored_covariance_structure_min_likelihood_ratio() -> f64 {
    COVARIANCE_STRUCTURE_MIN_LIKELIHOOD_RATIO
}

impl Default for BatchConfig {
    fn default() -> Self {
        Self {
            global_start: GlobalStart::GridMultistart,
            grid_search: GridSearch::Exhaustive,
            grid_points_per_axis: 48,
            multistarts: 8,
            coarse_grid_fraction: 2.0 / 3.0,
            coarse_multistarts: 6,
            loss: RobustLoss::LeastSquares,
            irls_iterations: 20,
            robust_starts: 2,
            outlier_threshold_sigma: 3.0,
            decorrelation_m: None,
            estimate_decorrelation: false,
            decorrelation_max_lag_m: 50.0,
            decorrelation_min_pairs: 20,
            decorrelation_min_correlation: 0.1,
            decorrelation_min_residual_db: 1e-3,
            decorrelation_range_m: (1.0, 10_000.0),
            estimate_nugget: true,
            correlogram_bins: 5,
            correlogram_min_bin_pairs: 5,
            correlogram_window_samples: 64,
            correlogram_min_share_z: 2.0,
            colocated_within_m: 1.0,
            min_nugget_fraction: 0.01,
            sensor_floor_dbm: None,
            estimate_exponent: false,
            exponent_prior_std: None,
            exponent_max_std: 0.05,
            exponent_scale_min: 0.5,
            exponent_scale_max: 2.0,
            inflate_covariance: true,
            structured_covariance: true,
            max_elevation_deg: None,
            exponent_uncertainty: Some(0.2),
            structure_allowance: true,
            likelihood_region_points_per_axis: Some(32),
            likelihood_mass_points_per_axis: Some(16),
            structured_information: true,
            correlation_pairs: CorrelationPairs::FlightOrder,
            structure_estimate: StructureEstimate::Likelihood,
            information_nugget: true,
            plain_fit_information: true,
            structure_likelihood_max_samples: 72,
            structure_min_likelihood_ratio: STRUCTURE_MIN_LIKELIHOOD_RATIO,
            covariance_structure_min_likelihood_ratio: COVARIANCE_STRUCTURE_MIN_LIKELIHOOD_RATIO,
            min_samples_after_elevation_gate: 8,
        }
    }
}

/// What a sample may hold before it is rejected as implausible.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SampleLimits {
    pub max_abs_coordinate_m: f64,
    pub max_altitude_m: f64,
    pub min_rssi_dbm: f64,
    pub max_rssi_dbm: f64,
    /// A leg whose samples all lie within this distance of each other is rejected.
    pub min_leg_span_m: f64,
    pub max_samples_per_leg: usize,
    /// A sample farther outside the ROI than this many ROI diagonals
    /// (horizontally) is rejected as a likely frame mix-up.
    pub max_roi_diagonals_outside: f64,
}

impl Default for SampleLimits {
    fn default() -> Self {
        Self {
            max_abs_coordinate_m: 1.0e6,
            max_altitude_m: 20_000.0,
            min_rssi_dbm: -200.0,
            max_rssi_dbm: 60.0,
            min_leg_span_m: 0.5,
            max_samples_per_leg: 10_000,
            max_roi_diagonals_outside: 1.0,
        }
    }
}

/// Per-leg estimator knobs beyond PSO and LM.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LegEstimatorConfig {
    /// Two minima whose costs differ by less than this fraction (plus 1e-12
    /// absolute) count as a mirror ambiguity.
    pub mirror_rel_tol: f64,
    /// A mirror image closer than this to the estimate (source near the track) is no ambiguity, m.
    pub mirror_min_separation_m: f64,
}

impl Default for LegEstimatorConfig {
    fn default() -> Self {
        Self {
            mirror_rel_tol: 1e-6,
            mirror_min_separation_m: 1.0,
        }
    }
}

/// The baselines of the paper's comparison (docs/METHOD.md §6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BaselineConfig {
    /// At most this many sample triples enter the trilateration (an even
    /// stride through all triples beyond it).
    pub max_triples: usize,
    /// Ratios closer to 1 than this make an Apollonius "circle" a line.
    pub ratio_unity_tol: f64,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        Self {
            max_triples: 2000,
            ratio_unity_tol: 1e-9,
        }
    }
}

/// Everything a localisation session needs, with documented defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SessionConfig {
    pub roi: RegionOfInterest,
    pub channel: ChannelConfig,
    pub estimator: EstimatorKind,
    pub pso: PsoConfig,
    pub lm: LmConfig,
    pub leg: LegEstimatorConfig,
    pub confidence: ConfidenceConfig,
    pub fusion: FusionConfig,
    pub batch: BatchConfig,
    pub baseline: BaselineConfig,
    pub planner: PlannerConfig,
    pub termination: TerminationConfig,
    pub limits: SampleLimits,
}

impl Default for SessionConfig {
    fn default() -> Self {
        Self {
            roi: RegionOfInterest::ground(-625.0, 625.0, -625.0, 625.0),
            channel: ChannelConfig::default(),
            estimator: EstimatorKind::default(),
            pso: PsoConfig::default(),
            lm: LmConfig::default(),
            leg: LegEstimatorConfig::default(),
            confidence: ConfidenceConfig::default(),
            fusion: FusionConfig::default(),
            batch: BatchConfig::default(),
            baseline: BaselineConfig::default(),
            planner: PlannerConfig::default(),
            termination: TerminationConfig::default(),
            limits: SampleLimits::default(),
        }
    }
}
