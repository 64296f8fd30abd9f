//! The settings of a session or a one-shot solve, with their defaults and their mapping onto the core configuration.

use super::*;

/// The search box: where the source may be and where the UAV may fly, m.
/// `z_min_m = z_max_m` (default 0) searches a ground-level source in 2-D;
/// `z_max_m > z_min_m` also searches its height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[schema(example = json!({"x_min_m": -625.0, "x_max_m": 625.0, "y_min_m": -625.0, "y_max_m": 625.0, "z_min_m": 0.0, "z_max_m": 0.0}))]
pub struct RegionSettings {
    /// West edge, m (default −625).
    pub x_min_m: f64,
    /// East edge, m (default 625).
    pub x_max_m: f64,
    /// South edge, m (default −625).
    pub y_min_m: f64,
    /// North edge, m (default 625).
    pub y_max_m: f64,
    /// Lowest source height, m (default 0).
    pub z_min_m: f64,
    /// Highest source height, m (default 0).
    pub z_max_m: f64,
}

impl Default for RegionSettings {
    fn default() -> Self {
        (&SessionConfig::default().roi).into()
    }
}

impl From<&RegionOfInterest> for RegionSettings {
    fn from(r: &RegionOfInterest) -> Self {
        Self {
            x_min_m: r.x_min_m,
            x_max_m: r.x_max_m,
            y_min_m: r.y_min_m,
            y_max_m: r.y_max_m,
            z_min_m: r.z_min_m,
            z_max_m: r.z_max_m,
        }
    }
}

impl RegionSettings {
    pub fn to_core(&self) -> RegionOfInterest {
        RegionOfInterest {
            x_min_m: self.x_min_m,
            x_max_m: self.x_max_m,
            y_min_m: self.y_min_m,
            y_max_m: self.y_max_m,
            z_min_m: self.z_min_m,
            z_max_m: self.z_max_m,
        }
    }
}

/// The channel model `R = P − κ(h)·log10(d) + ε` with `κ(h) = 10·A·h^B`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[schema(example = json!({"frequency_ghz": 2.45, "a": 2.772, "b": -0.04724, "shadowing_sigma_db": 2.0}))]
pub struct ChannelSettings {
    /// Carrier frequency, GHz (default 2.45).
    pub frequency_ghz: f64,
    /// `A` of `κ(h) = 10·A·h^B`, dimensionless (default 2.772).
    pub a: f64,
    /// `B` of `κ(h) = 10·A·h^B`, dimensionless (default −0.04724).
    pub b: f64,
    /// Standard deviation σ of the shadowing ε, dB (default 2).
    pub shadowing_sigma_db: f64,
}

impl Default for ChannelSettings {
    fn default() -> Self {
        (&ChannelConfig::default()).into()
    }
}

impl From<&ChannelConfig> for ChannelSettings {
    fn from(c: &ChannelConfig) -> Self {
        Self {
            frequency_ghz: c.frequency_ghz,
            a: c.a,
            b: c.b,
            shadowing_sigma_db: c.shadowing_sigma_db,
        }
    }
}

impl ChannelSettings {
    pub fn apply(&self, c: &mut ChannelConfig) {
        c.frequency_ghz = self.frequency_ghz;
        c.a = self.a;
        c.b = self.b;
        c.shadowing_sigma_db = self.shadowing_sigma_db;
    }
}

/// Flight geometry of the search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[schema(example = json!({"leg_length_m": 100.0, "sample_spacing_m": 10.0, "altitude_m": 100.0, "heading_candidates": 72, "planning": "information_driven", "min_leg_length_m": 50.0, "max_leg_length_m": 200.0, "information_headings": 24, "information_lengths": 4, "opening_legs": 2, "approach_distance_m": 200.0}))]
pub struct FlightSettings {
    /// Length of one leg toward the estimate (the paper's `L`), m (default 100).
    pub leg_length_m: f64,
    /// Distance between two samples along a leg, m (default 10).
    pub sample_spacing_m: f64,
    /// Flight altitude above ground, m (default 100).
    pub altitude_m: f64,
    /// Headings tried before a waypoint leaving the ROI is clamped into it (default 72).
    pub heading_candidates: u32,
    /// How the next leg is chosen (default `information_driven`; `toward_estimate` is the paper's).
    pub planning: PlanningModeDto,
    /// Shortest leg the information-driven planner may choose, m, ≤ `max_leg_length_m` (default 50).
    pub min_leg_length_m: f64,
    /// Longest leg the information-driven planner flies, m (default 200): its
    /// opening and approach legs and its longest candidate (`leg_length_m` is
    /// the paper's leg, flown by `toward_estimate`).
    pub max_leg_length_m: f64,
    /// Headings the information-driven planner compares (default 24).
    pub information_headings: u32,
    /// Leg lengths, evenly spaced from `min_leg_length_m` to `max_leg_length_m`, it compares per heading (default 4).
    pub information_lengths: u32,
    /// Legs of the opening pattern (a seeded heading, then a right angle) before information drives the plan (default 2).
    pub opening_legs: u32,
    /// The information-driven planner heads toward the estimate while farther
    /// than this from it, m, ≥ 0 (default 200; 0: always toward the estimate).
    pub approach_distance_m: f64,
}

/// The planner's policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlanningModeDto {
    /// The paper: one leg length toward the estimate (across the previous leg when within it).
    TowardEstimate,
    /// The default: toward the estimate until within `approach_distance_m`
    /// of it, then the candidate leg that most shrinks the expected posterior
    /// uncertainty (mean Cramér–Rao variance over points of the current posterior).
    #[default]
    InformationDriven,
}

impl From<PlanningMode> for PlanningModeDto {
    fn from(m: PlanningMode) -> Self {
        match m {
            PlanningMode::TowardEstimate => Self::TowardEstimate,
            PlanningMode::InformationDriven => Self::InformationDriven,
        }
    }
}

impl From<PlanningModeDto> for PlanningMode {
    fn from(m: PlanningModeDto) -> Self {
        match m {
            PlanningModeDto::TowardEstimate => Self::TowardEstimate,
            PlanningModeDto::InformationDriven => Self::InformationDriven,
        }
    }
}

impl Default for FlightSettings {
    fn default() -> Self {
        (&PlannerConfig::default()).into()
    }
}

impl From<&PlannerConfig> for FlightSettings {
    fn from(p: &PlannerConfig) -> Self {
        Self {
            leg_length_m: p.leg_length_m,
            sample_spacing_m: p.sample_spacing_m,
            altitude_m: p.altitude_m,
            heading_candidates: u32::try_from(p.heading_candidates).unwrap_or(u32::MAX),
            planning: p.mode.into(),
            min_leg_length_m: p.min_leg_length_m,
            max_leg_length_m: p.max_leg_length_m,
            information_headings: u32::try_from(p.information_headings).unwrap_or(u32::MAX),
            information_lengths: u32::try_from(p.information_lengths).unwrap_or(u32::MAX),
            opening_legs: u32::try_from(p.opening_legs).unwrap_or(u32::MAX),
            approach_distance_m: p.approach_distance_m,
        }
    }
}

impl FlightSettings {
    pub fn apply(&self, p: &mut PlannerConfig) {
        p.leg_length_m = self.leg_length_m;
        p.sample_spacing_m = self.sample_spacing_m;
        p.altitude_m = self.altitude_m;
        p.heading_candidates = self.heading_candidates as usize;
        p.mode = self.planning.into();
        p.min_leg_length_m = self.min_leg_length_m;
        p.max_leg_length_m = self.max_leg_length_m;
        p.information_headings = self.information_headings as usize;
        p.information_lengths = self.information_lengths as usize;
        p.opening_legs = self.opening_legs as usize;
        p.approach_distance_m = self.approach_distance_m;
    }
}

/// How a leg's fit is scored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[schema(example = json!({"mode": "two_sided", "min_confidence": 0.001}))]
pub struct ConfidenceSettings {
    /// Scoring formula (default `two_sided`).
    pub mode: ConfidenceModeDto,
    /// Lower clamp of a leg's confidence, in (0, 1] (default 0.001).
    pub min_confidence: f64,
}

impl Default for ConfidenceSettings {
    fn default() -> Self {
        (&ConfidenceConfig::default()).into()
    }
}

impl From<&ConfidenceConfig> for ConfidenceSettings {
    fn from(c: &ConfidenceConfig) -> Self {
        Self {
            mode: c.mode.into(),
            min_confidence: c.min_confidence,
        }
    }
}

impl ConfidenceSettings {
    pub fn apply(&self, c: &mut ConfidenceConfig) {
        c.mode = self.mode.into();
        c.min_confidence = self.min_confidence;
    }
}

/// When a session stops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
#[schema(example = json!({"max_legs": 30, "min_legs": 5, "converge_move_m": 0.5, "converge_window_legs": 3}))]
pub struct TerminationSettings {
    /// Terminated after this many legs, 1–10000 (default 30).
    pub max_legs: u32,
    /// No convergence is declared before this many legs, at most
    /// `max_legs` (a larger value is a contradiction, 422). Absent: 5, or
    /// `max_legs` when that is smaller.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_legs: Option<u32>,
    /// Converged when the estimate moved less than this over the window, m (default 0.5).
    pub converge_move_m: f64,
    /// The convergence window, legs (default 3).
    pub converge_window_legs: u32,
    /// Converged when the 95 % ellipse's semi-major axis falls below this, m (default: off).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_radius95_m: Option<f64>,
    /// A still estimate counts as converged only when its 95 % ellipse's
    /// semi-major axis is at most this, m, > 0 (default 100): the
    /// uncertainty must agree, not only the movement. Estimators without an
    /// ellipse (weighted centroid, trilateration) are judged on movement alone.
    pub converge_max_radius95_m: f64,
}

impl Default for TerminationSettings {
    /// The defaults, with `min_legs` left to follow `max_legs`.
    fn default() -> Self {
        Self {
            min_legs: None,
            ..(&TerminationConfig::default()).into()
        }
    }
}

fn to_u32(v: usize) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

impl From<&TerminationConfig> for TerminationSettings {
    fn from(t: &TerminationConfig) -> Self {
        Self {
            max_legs: to_u32(t.max_legs),
            min_legs: Some(to_u32(t.min_legs)),
            converge_move_m: t.converge_move_m,
            converge_window_legs: to_u32(t.converge_window_legs),
            target_radius95_m: t.target_radius95_m,
            converge_max_radius95_m: t.converge_max_radius95_m,
        }
    }
}

impl TerminationSettings {
    pub fn apply(&self, t: &mut TerminationConfig) {
        t.min_legs = TerminationConfig::default().min_legs;
        t.set_max_legs(self.max_legs as usize);
        if let Some(legs) = self.min_legs {
            t.min_legs = legs as usize;
        }
        t.converge_move_m = self.converge_move_m;
        t.converge_window_legs = self.converge_window_legs as usize;
        t.target_radius95_m = self.target_radius95_m;
        t.converge_max_radius95_m = self.converge_max_radius95_m;
    }
}

/// Particle swarm optimisation (the per-leg global search).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PsoSettings {
    /// Swarm size, 1–10000 (default 40).
    pub particles: u32,
    /// Inertia weight ω (default 0.72).
    pub inertia: f64,
    /// Cognitive coefficient c1 (default 1.49).
    pub cognitive: f64,
    /// Social coefficient c2 (default 1.49).
    pub social: f64,
    /// Iteration cap, ≤ 100000 (default 100).
    pub max_iterations: u32,
    /// Stop after this many iterations without relative improvement `stall_rel_tol` (default 20).
    pub stall_iterations: u32,
    /// Relative improvement that resets the stall counter (default 1e-9).
    pub stall_rel_tol: f64,
    /// Initial velocities uniform in ±(this × box width) (default 0.1).
    pub initial_velocity_fraction: f64,
    /// Velocities clamped to ±(this × box width) (default 0.25).
    pub max_velocity_fraction: f64,
}

impl Default for PsoSettings {
    fn default() -> Self {
        (&PsoConfig::default()).into()
    }
}

impl From<&PsoConfig> for PsoSettings {
    fn from(p: &PsoConfig) -> Self {
        Self {
            particles: to_u32(p.particles),
            inertia: p.inertia,
            cognitive: p.cognitive,
            social: p.social,
            max_iterations: to_u32(p.max_iterations),
            stall_iterations: to_u32(p.stall_iterations),
            stall_rel_tol: p.stall_rel_tol,
            initial_velocity_fraction: p.initial_velocity_fraction,
            max_velocity_fraction: p.max_velocity_fraction,
        }
    }
}

impl PsoSettings {
    pub fn apply(&self, p: &mut PsoConfig) {
        p.particles = self.particles as usize;
        p.inertia = self.inertia;
        p.cognitive = self.cognitive;
        p.social = self.social;
        p.max_iterations = self.max_iterations as usize;
        p.stall_iterations = self.stall_iterations as usize;
        p.stall_rel_tol = self.stall_rel_tol;
        p.initial_velocity_fraction = self.initial_velocity_fraction;
        p.max_velocity_fraction = self.max_velocity_fraction;
    }
}

/// Levenberg–Marquardt refinement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LmSettings {
    /// Relative cost reduction below which LM stops (default 1e-12).
    pub ftol: f64,
    /// Relative step below which LM stops (default 1e-12).
    pub xtol: f64,
    /// Residual/Jacobian orthogonality below which LM stops (default 1e-14).
    pub gtol: f64,
    /// At most `patience × (parameters + 1)` evaluations (default 100).
    pub patience: u32,
}

impl Default for LmSettings {
    fn default() -> Self {
        (&LmConfig::default()).into()
    }
}

impl From<&LmConfig> for LmSettings {
    fn from(l: &LmConfig) -> Self {
        Self {
            ftol: l.ftol,
            xtol: l.xtol,
            gtol: l.gtol,
            patience: to_u32(l.patience),
        }
    }
}

impl LmSettings {
    pub fn apply(&self, l: &mut LmConfig) {
        l.ftol = self.ftol;
        l.xtol = self.xtol;
        l.gtol = self.gtol;
        l.patience = self.patience as usize;
    }
}

/// The batch maximum-likelihood solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct BatchSettings {
    /// Global start of the solve (default `grid_multistart`).
    pub global_start: GlobalStartDto,
    /// Search of the `grid_multistart` grid (default `exhaustive`, also the
    /// search of exports written before the field existed; `coarse_to_fine`
    /// is about 2× faster on a fresh solve).
    pub grid_search: GridSearchDto,
    /// Grid points per horizontal axis, 2–1000 (default 48).
    pub grid_points_per_axis: u32,
    /// LM runs from this many of the best grid cells, 1–100 (default 8).
    pub multistarts: u32,
    /// Loss of the fit (default `{"kind": "least_squares"}`).
    pub loss: RobustLossDto,
    /// At most this many IRLS reweighting rounds of a robust loss, 0–1000 (default 20).
    pub irls_iterations: u32,
    /// With a robust loss, IRLS runs from this many of the least-squares
    /// solutions with the lowest robust objective, 1–100 (default 2).
    pub robust_starts: u32,
    /// A sample whose standardised residual exceeds this many σ is reported
    /// in `outliers`, σ units, > 0 (default 3).
    pub outlier_threshold_sigma: f64,
    /// Decorrelation distance of the shadowing along the flight, m, > 0: the
    /// residuals are whitened with the exponential (Gudmundson) model.
    /// Absent or `null` (the default): independent samples.
    #[schema(nullable = true)]
    pub decorrelation_m: Option<f64>,
    /// Sensor floor, dBm: readings at or below it are censored (the power is
    /// only known to be at most the floor) and fitted one-sided instead of as
    /// measurements. Absent or `null` (the default): every reading is a measurement.
    #[schema(nullable = true)]
    pub sensor_floor_dbm: Option<f64>,
    /// When `decorrelation_m` is absent, estimate the shadowing's
    /// decorrelation distance from the residuals of an i.i.d. fit and refit
    /// whitened with it when they show one; the distance used is reported in
    /// the leg's `batch.decorrelation_m` (default false: the i.i.d. fit is
    /// the estimate, which on the realistic world ends closer to the source
    /// more often, while `structured_covariance` and
    /// `structured_information` still take its uncertainty under the
    /// structure the residuals show).
    pub estimate_decorrelation: bool,
    /// How the shadowing's structure is estimated from the residuals, for
    /// the whitening (`estimate_decorrelation`) and for the uncertainty:
    /// estimate the white ("nugget") share of
    /// the shadowing and the decorrelation distance together from a binned
    /// correlogram of the residuals (pairs up to 50 m apart, co-located ones
    /// included) and whiten with both, unless the correlated share is
    /// within two of its standard errors of 0 (then i.i.d.) (default true).
    /// False: the lag-one rule for the distance, the white share from
    /// consecutive readings at one spot, at least 1 %, so a difference of
    /// two such readings is amplified at most 10 times and far less when the
    /// data show a white share.
    pub estimate_nugget: bool,
    /// Estimate a scale `s` of the path-loss exponent (`κ = s·κ(h)`) jointly
    /// with the source (default false).
    pub estimate_exponent: bool,
    /// Standard deviation of a Gaussian prior `s ~ N(1, std²)` on the
    /// estimated scale, dimensionless, > 0: the fit is then the MAP one,
    /// weighed against the residuals' own σ, and never falls back. Absent or
    /// `null` (the default): no prior, the `exponent_max_std` rule.
    #[schema(nullable = true)]
    pub exponent_prior_std: Option<f64>,
    /// Without a prior, the estimated scale is used only when its standard
    /// deviation is at most this, dimensionless, > 0 (default 0.05); otherwise `s = 1`.
    pub exponent_max_std: f64,
    /// Lower bound of the exponent scale, dimensionless, 0 < min < 1 (default 0.5).
    pub exponent_scale_min: f64,
    /// Upper bound of the exponent scale, dimensionless, > 1 (default 2).
    pub exponent_scale_max: f64,
    /// Report the covariance with `max(σ, σ̂)`, σ̂ the residual standard
    /// deviation, so that model error widens the ellipse (default true).
    pub inflate_covariance: bool,
    /// When the residuals show a spatial structure (decorrelation distance
    /// and white share), report the fit's covariance under that structure,
    /// over every pair of samples and widened for σ estimated from the
    /// samples' effective number, whenever it is wider than the i.i.d. one
    /// (default true; docs/ALGORITHM_CHOICES.md).
    pub structured_covariance: bool,
    /// Refit without the readings whose elevation angle, seen from the first
    /// fit's estimate, exceeds this, degrees, 0 < angle ≤ 90 (an antenna
    /// null overhead reads them 10–20 dB low); the refit is made when at
    /// least half of the readings, and 8, remain. Absent or `null` (the
    /// default): every reading is fitted.
    #[schema(nullable = true)]
    pub max_elevation_deg: Option<f64>,
    /// Standard deviation of the path-loss exponent's scale that the
    /// reported covariance allows for when the exponent is not estimated,
    /// dimensionless, > 0 (default 0.2: real flights show exponents ±20 %
    /// from the configured model); `null`: the exponent is taken as exact
    /// (the paper's model).
    #[schema(nullable = true)]
    pub exponent_uncertainty: Option<f64>,
    /// With `structured_covariance`, widen the reported covariance for the
    /// shadowing structure having been estimated: scaled up (never down) by
    /// the largest ratio of the sandwich covariance under a more correlated
    /// structure (the decorrelation distance at the upper end of its 68 %
    /// profile interval, the white share 1.96 standard errors lower) to the
    /// one under the estimate; nothing changes where the fit finds no
    /// structure (default true).
    pub structure_allowance: bool,
    /// Widen the covariance until its 95 % ellipse holds the
    /// likelihood-ratio region, found on a grid of this many points per
    /// horizontal axis over the ROI, 2–256 (default 32); `null`: no such
    /// widening (`likelihood_mass_points_per_axis` is its own setting).
    #[schema(nullable = true)]
    pub likelihood_region_points_per_axis: Option<u32>,
    /// Widen the covariance also until its 95 % ellipse holds 95 % of the
    /// likelihood's mass over the ROI, found on a grid of this many points
    /// per horizontal axis, 2–256 (default 16): a sharp peak where the
    /// flight passed, amid a likelihood nearly flat over a wide area, no
    /// longer reports a small ellipse; `null`: no such widening.
    #[schema(nullable = true)]
    pub likelihood_mass_points_per_axis: Option<u32>,
    /// With `structured_covariance`, when the fit is not whitened, let the
    /// estimated structure still set how much the samples carry: the
    /// likelihood-ratio region is taken from the cost whitened with it (the
    /// i.i.d. cost of correlated residuals is too sharp, its region too
    /// small), and the information planner aims by it: by the plain fit's
    /// covariance under it with `plain_fit_information`, else by its Fisher
    /// information whitened with its decorrelation distance (default true).
    pub structured_information: bool,
    /// Which sample pairs the whitening by the estimated structure links,
    /// for the whitened refit and for the likelihood-ratio region (default
    /// `flight_order`).
    pub correlation_pairs: CorrelationPairsDto,
    /// How the shadowing's structure (decorrelation distance and white
    /// share) is estimated from the residuals with `estimate_nugget`
    /// (default `likelihood`).
    pub structure_estimate: StructureEstimateDto,
    /// With `structured_information`, the information planner takes the
    /// estimated white share of the shadowing too, not only its
    /// decorrelation distance (default true).
    pub information_nugget: bool,
    /// With `structured_information` and a fit that is not whitened, the
    /// information planner scores legs by that plain fit's covariance under
    /// the estimated structure (the sandwich over every pair of samples),
    /// not by the whitened Fisher information, which credits what only a
    /// whitening fit uses (default true).
    pub plain_fit_information: bool,
}

impl Default for BatchSettings {
    fn default() -> Self {
        (&BatchConfig::default()).into()
    }
}

impl From<&BatchConfig> for BatchSettings {
    fn from(b: &BatchConfig) -> Self {
        Self {
            global_start: match b.global_start {
                GlobalStart::GridMultistart => GlobalStartDto::GridMultistart,
                GlobalStart::Pso => GlobalStartDto::Pso,
            },
            grid_search: b.grid_search.into(),
            grid_points_per_axis: to_u32(b.grid_points_per_axis),
            multistarts: to_u32(b.multistarts),
            loss: b.loss.into(),
            irls_iterations: to_u32(b.irls_iterations),
            robust_starts: to_u32(b.robust_starts),
            outlier_threshold_sigma: b.outlier_threshold_sigma,
            decorrelation_m: b.decorrelation_m,
            sensor_floor_dbm: b.sensor_floor_dbm,
            estimate_decorrelation: b.estimate_decorrelation,
            estimate_nugget: b.estimate_nugget,
            estimate_exponent: b.estimate_exponent,
            exponent_prior_std: b.exponent_prior_std,
            exponent_max_std: b.exponent_max_std,
            exponent_scale_min: b.exponent_scale_min,
            exponent_scale_max: b.exponent_scale_max,
            inflate_covariance: b.inflate_covariance,
            structured_covariance: b.structured_covariance,
            max_elevation_deg: b.max_elevation_deg,
            exponent_uncertainty: b.exponent_uncertainty,
            structure_allowance: b.structure_allowance,
            likelihood_region_points_per_axis: b.likelihood_region_points_per_axis.map(to_u32),
            likelihood_mass_points_per_axis: b.likelihood_mass_points_per_axis.map(to_u32),
            structured_information: b.structured_information,
            correlation_pairs: b.correlation_pairs.into(),
            structure_estimate: b.structure_estimate.into(),
            information_nugget: b.information_nugget,
            plain_fit_information: b.plain_fit_information,
        }
    }
}

impl BatchSettings {
    pub fn apply(&self, b: &mut BatchConfig) {
        b.global_start = match self.global_start {
            GlobalStartDto::GridMultistart => GlobalStart::GridMultistart,
            GlobalStartDto::Pso => GlobalStart::Pso,
        };
        b.grid_search = self.grid_search.into();
        b.grid_points_per_axis = self.grid_points_per_axis as usize;
        b.multistarts = self.multistarts as usize;
        b.loss = self.loss.into();
        b.irls_iterations = self.irls_iterations as usize;
        b.robust_starts = self.robust_starts as usize;
        b.outlier_threshold_sigma = self.outlier_threshold_sigma;
        b.decorrelation_m = self.decorrelation_m;
        b.sensor_floor_dbm = self.sensor_floor_dbm;
        b.estimate_decorrelation = self.estimate_decorrelation;
        b.estimate_nugget = self.estimate_nugget;
        b.estimate_exponent = self.estimate_exponent;
        b.exponent_prior_std = self.exponent_prior_std;
        b.exponent_max_std = self.exponent_max_std;
        b.exponent_scale_min = self.exponent_scale_min;
        b.exponent_scale_max = self.exponent_scale_max;
        b.inflate_covariance = self.inflate_covariance;
        b.structured_covariance = self.structured_covariance;
        b.max_elevation_deg = self.max_elevation_deg;
        b.exponent_uncertainty = self.exponent_uncertainty;
        b.structure_allowance = self.structure_allowance;
        b.likelihood_region_points_per_axis =
            self.likelihood_region_points_per_axis.map(|p| p as usize);
        b.likelihood_mass_points_per_axis =
            self.likelihood_mass_points_per_axis.map(|p| p as usize);
        b.structured_information = self.structured_information;
        b.correlation_pairs = self.correlation_pairs.into();
        b.structure_estimate = self.structure_estimate.into();
        b.information_nugget = self.information_nugget;
        b.plain_fit_information = self.plain_fit_information;
    }
}

/// Per-leg estimator knobs beyond PSO and LM.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct LegSolverSettings {
    /// Two minima whose costs differ by less than this fraction are a mirror ambiguity (default 1e-6).
    pub mirror_rel_tol: f64,
    /// A mirror image closer than this to the estimate is no ambiguity, m (default 1).
    pub mirror_min_separation_m: f64,
}

impl Default for LegSolverSettings {
    fn default() -> Self {
        (&LegEstimatorConfig::default()).into()
    }
}

impl From<&LegEstimatorConfig> for LegSolverSettings {
    fn from(l: &LegEstimatorConfig) -> Self {
        Self {
            mirror_rel_tol: l.mirror_rel_tol,
            mirror_min_separation_m: l.mirror_min_separation_m,
        }
    }
}

impl LegSolverSettings {
    pub fn apply(&self, l: &mut LegEstimatorConfig) {
        l.mirror_rel_tol = self.mirror_rel_tol;
        l.mirror_min_separation_m = self.mirror_min_separation_m;
    }
}

/// The progressive estimator's confidence-weighted Kalman fusion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct FusionSettings {
    /// Reference measurement covariance (default `{"kind": "fixed", "p0_m2": 10000}`).
    pub reference_covariance: ReferenceCovarianceDto,
    /// Leg weighting (default `confidence`).
    pub weighting: FusionWeightingDto,
    /// Process noise per leg, m² (default 0: the source does not move).
    pub process_noise_m2: f64,
    /// Floor of a leg-geometry variance, m² (default 1).
    pub min_leg_variance_m2: f64,
    /// Ceiling of a leg-geometry variance, m² (default 1e8).
    pub max_leg_variance_m2: f64,
    /// What the fused estimate's covariance and 95 % ellipse are derived
    /// from (default `pooled_fit`); the fused point is the paper's either way.
    pub covariance: FusedCovarianceDto,
    /// How the pooled fit of `covariance: pooled_fit` estimates the
    /// shadowing's structure (default `correlogram`); every other setting
    /// of that fit is the `batch` section's.
    pub pooled_structure_estimate: StructureEstimateDto,
    /// Whether the pooled fit of `covariance: pooled_fit` widens its
    /// covariance for the likelihood's mass as
    /// `batch.likelihood_mass_points_per_axis` says (default false: that
    /// fit's ellipse already allows for the fused point's offset, and held
    /// the source in more than 98 % of encircling flights with it).
    pub pooled_likelihood_mass_region: bool,
}

impl Default for FusionSettings {
    fn default() -> Self {
        (&FusionConfig::default()).into()
    }
}

impl From<&FusionConfig> for FusionSettings {
    fn from(f: &FusionConfig) -> Self {
        Self {
            reference_covariance: match f.reference_covariance {
                ReferenceCovariance::Fixed { p0_m2 } => ReferenceCovarianceDto::Fixed { p0_m2 },
                ReferenceCovariance::LegGeometry => ReferenceCovarianceDto::LegGeometry,
            },
            weighting: match f.weighting {
                FusionWeighting::Confidence => FusionWeightingDto::Confidence,
                FusionWeighting::Equal => FusionWeightingDto::Equal,
            },
            process_noise_m2: f.process_noise_m2,
            min_leg_variance_m2: f.min_leg_variance_m2,
            max_leg_variance_m2: f.max_leg_variance_m2,
            covariance: f.covariance.into(),
            pooled_structure_estimate: f.pooled_structure_estimate.into(),
            pooled_likelihood_mass_region: f.pooled_likelihood_mass_region,
        }
    }
}

impl FusionSettings {
    pub fn apply(&self, f: &mut FusionConfig) {
        f.reference_covariance = match self.reference_covariance {
            ReferenceCovarianceDto::Fixed { p0_m2 } => ReferenceCovariance::Fixed { p0_m2 },
            ReferenceCovarianceDto::LegGeometry => ReferenceCovariance::LegGeometry,
        };
        f.weighting = match self.weighting {
            FusionWeightingDto::Confidence => FusionWeighting::Confidence,
            FusionWeightingDto::Equal => FusionWeighting::Equal,
        };
        f.process_noise_m2 = self.process_noise_m2;
        f.min_leg_variance_m2 = self.min_leg_variance_m2;
        f.max_leg_variance_m2 = self.max_leg_variance_m2;
        f.covariance = self.covariance.into();
        f.pooled_structure_estimate = self.pooled_structure_estimate.into();
        f.pooled_likelihood_mass_region = self.pooled_likelihood_mass_region;
    }
}

/// Solver knobs; every member is optional and defaults as documented.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SolverSettings {
    /// Particle swarm of the per-leg estimate (and of a PSO batch start).
    pub pso: PsoSettings,
    /// Levenberg–Marquardt refinement.
    pub lm: LmSettings,
    /// Batch maximum likelihood.
    pub batch: BatchSettings,
    /// Per-leg mirror-ambiguity handling.
    pub leg: LegSolverSettings,
    /// Progressive fusion.
    pub fusion: FusionSettings,
}

impl From<&SessionConfig> for SolverSettings {
    fn from(c: &SessionConfig) -> Self {
        Self {
            pso: (&c.pso).into(),
            lm: (&c.lm).into(),
            batch: (&c.batch).into(),
            leg: (&c.leg).into(),
            fusion: (&c.fusion).into(),
        }
    }
}

impl SolverSettings {
    pub fn apply(&self, c: &mut SessionConfig) {
        self.pso.apply(&mut c.pso);
        self.lm.apply(&mut c.lm);
        self.batch.apply(&mut c.batch);
        self.leg.apply(&mut c.leg);
        self.fusion.apply(&mut c.fusion);
    }
}

/// Map a core configuration field path (`planner.leg_length_m`) to the JSON
/// pointer of the same setting in a create-session body (`/flight/leg_length_m`).
pub fn config_field_pointer(core_field: &str) -> String {
    let (head, rest) = core_field
        .split_once('.')
        .map_or((core_field, None), |(h, r)| (h, Some(r)));
    let prefix = match head {
        "planner" => "/flight".to_owned(),
        "pso" | "lm" | "batch" | "leg" | "fusion" => format!("/solver/{head}"),
        other => format!("/{other}"),
    };
    match rest {
        Some(rest) => format!("{prefix}/{}", rest.replace('.', "/")),
        None => prefix,
    }
}
