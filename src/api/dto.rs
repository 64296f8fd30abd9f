//! The JSON shapes of the API and their explicit mapping to and from core types.
//!
//! Core types stay free of `utoipa` and JSON concerns; every DTO here maps
//! field by field, starting from the core defaults, so a field added to the
//! core appears in the API only when it is added here.
//!
//! Frame: local east-north-up (x east, y north, z up), metres. Angles are
//! degrees counter-clockwise from east. Covariances are m².

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use rssi_core::batch::BatchEstimate;
use rssi_core::config::{
    BatchConfig, ChannelConfig, ConfidenceConfig, ConfidenceMode, EstimatorKind, FusionConfig,
    FusionWeighting, GlobalStart, LegEstimatorConfig, LmConfig, PlannerConfig, PlanningMode,
    PsoConfig, ReferenceCovariance, RobustLoss, SessionConfig, TerminationConfig,
};
use rssi_core::geometry::{Covariance, ErrorEllipse, Point3, RegionOfInterest, Sample};
use rssi_core::leg::LegEstimate;
use rssi_core::planner::LegPlan;
use rssi_core::pso::PsoStop;
use rssi_core::session::{LegOutcome, SessionStatus, StopReason};

// ---------------------------------------------------------------- geometry

/// A point in the local east-north-up frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"x_m": 120.5, "y_m": -43.0, "z_m": 100.0}))]
pub struct Position {
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Up, m: altitude above ground for a UAV, height for a source (0 on the ground).
    pub z_m: f64,
}

impl From<Point3> for Position {
    fn from(p: Point3) -> Self {
        Self {
            x_m: p.x_m,
            y_m: p.y_m,
            z_m: p.z_m,
        }
    }
}

impl From<Position> for Point3 {
    fn from(p: Position) -> Self {
        Point3::new(p.x_m, p.y_m, p.z_m)
    }
}

/// Where the UAV starts, m. Legs fly at `flight.altitude_m`, so a given `z_m` is ignored.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"x_m": -300.0, "y_m": 250.0}))]
pub struct StartPosition {
    /// East, m.
    pub x_m: f64,
    /// North, m.
    pub y_m: f64,
    /// Ignored (the session flies at `flight.altitude_m`), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub z_m: Option<f64>,
}

/// One RSSI measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"position": {"x_m": 10.0, "y_m": 20.0, "z_m": 100.0}, "rssi_dbm": -71.25, "timestamp_s": 1718000000.5}))]
pub struct SampleDto {
    /// Sensor position; `z_m` is the altitude above ground and must be > 0, m.
    pub position: Position,
    /// Received signal strength, dBm.
    pub rssi_dbm: f64,
    /// Seconds since an epoch of your choice; stored, never used by the solvers, s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub timestamp_s: Option<f64>,
}

impl From<SampleDto> for Sample {
    fn from(s: SampleDto) -> Self {
        Sample {
            position: s.position.into(),
            rssi_dbm: s.rssi_dbm,
            timestamp_s: s.timestamp_s,
        }
    }
}

impl From<&Sample> for SampleDto {
    fn from(s: &Sample) -> Self {
        Self {
            position: s.position.into(),
            rssi_dbm: s.rssi_dbm,
            timestamp_s: s.timestamp_s,
        }
    }
}

/// A covariance matrix of the source coordinates, m².
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"axes": ["x", "y"], "matrix_m2": [[12.5, -1.5], [-1.5, 8.0]]}))]
pub struct CovarianceDto {
    /// Coordinate order of the rows and columns: `["x", "y"]` or `["x", "y", "z"]`.
    pub axes: Vec<String>,
    /// Symmetric matrix, rows in `axes` order, m².
    pub matrix_m2: Vec<Vec<f64>>,
}

impl From<&Covariance> for CovarianceDto {
    fn from(c: &Covariance) -> Self {
        let axes = ["x", "y", "z"]
            .iter()
            .take(c.dims)
            .map(|a| (*a).to_owned())
            .collect();
        let matrix_m2 = c
            .values_m2
            .chunks(c.dims.max(1))
            .map(<[f64]>::to_vec)
            .collect();
        Self { axes, matrix_m2 }
    }
}

/// A horizontal error ellipse centred on the estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"probability": 0.95, "semi_major_m": 9.8, "semi_minor_m": 6.1, "orientation_deg": 33.0}))]
pub struct ErrorEllipseDto {
    /// Probability that the ellipse holds the source (0.95).
    pub probability: f64,
    /// Semi-major axis, m.
    pub semi_major_m: f64,
    /// Semi-minor axis, m.
    pub semi_minor_m: f64,
    /// Direction of the major axis, degrees counter-clockwise from east.
    pub orientation_deg: f64,
}

impl From<&ErrorEllipse> for ErrorEllipseDto {
    fn from(e: &ErrorEllipse) -> Self {
        Self {
            probability: e.probability,
            semi_major_m: e.semi_major_m,
            semi_minor_m: e.semi_minor_m,
            orientation_deg: e.orientation_deg,
        }
    }
}

// ---------------------------------------------------------------- enums

/// Which estimator a session flies with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum EstimatorDto {
    /// The paper: per-leg PSO-LM on distance ratios, confidence-weighted Kalman fusion.
    Progressive,
    /// Maximum likelihood over every sample of the session (the default: it
    /// localises far better, see README).
    #[default]
    BatchMl,
    /// Iterative weighted centroid of all samples (a baseline).
    WeightedCentroid,
    /// RSSI-difference trilateration over all samples (a baseline).
    Trilateration,
}

impl From<EstimatorDto> for EstimatorKind {
    fn from(e: EstimatorDto) -> Self {
        match e {
            EstimatorDto::Progressive => EstimatorKind::Progressive,
            EstimatorDto::BatchMl => EstimatorKind::BatchMl,
            EstimatorDto::WeightedCentroid => EstimatorKind::WeightedCentroid,
            EstimatorDto::Trilateration => EstimatorKind::Trilateration,
        }
    }
}

impl From<EstimatorKind> for EstimatorDto {
    fn from(e: EstimatorKind) -> Self {
        match e {
            EstimatorKind::Progressive => Self::Progressive,
            EstimatorKind::BatchMl => Self::BatchMl,
            EstimatorKind::WeightedCentroid => Self::WeightedCentroid,
            EstimatorKind::Trilateration => Self::Trilateration,
        }
    }
}

impl EstimatorDto {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Progressive => "progressive",
            Self::BatchMl => "batch_ml",
            Self::WeightedCentroid => "weighted_centroid",
            Self::Trilateration => "trilateration",
        }
    }
}

/// Status of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SessionStatusDto {
    /// Takes legs.
    Active,
    /// Stopped because the estimate settled or its uncertainty reached the target.
    Converged,
    /// Stopped because the leg budget is spent.
    Terminated,
}

impl From<SessionStatus> for SessionStatusDto {
    fn from(s: SessionStatus) -> Self {
        match s {
            SessionStatus::Active => Self::Active,
            SessionStatus::Converged => Self::Converged,
            SessionStatus::Terminated => Self::Terminated,
        }
    }
}

impl From<SessionStatusDto> for SessionStatus {
    fn from(s: SessionStatusDto) -> Self {
        match s {
            SessionStatusDto::Active => Self::Active,
            SessionStatusDto::Converged => Self::Converged,
            SessionStatusDto::Terminated => Self::Terminated,
        }
    }
}

/// How a leg's fit is scored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ConfidenceModeDto {
    /// `c = erfc(|z|/√2)`: 1 for a perfect fit (the default).
    #[default]
    TwoSided,
    /// `c = Φ(z)`: the paper's literal formula (0.5 on perfect data).
    PaperCdf,
}

impl From<ConfidenceModeDto> for ConfidenceMode {
    fn from(m: ConfidenceModeDto) -> Self {
        match m {
            ConfidenceModeDto::TwoSided => Self::TwoSided,
            ConfidenceModeDto::PaperCdf => Self::PaperCdf,
        }
    }
}

impl From<ConfidenceMode> for ConfidenceModeDto {
    fn from(m: ConfidenceMode) -> Self {
        match m {
            ConfidenceMode::TwoSided => Self::TwoSided,
            ConfidenceMode::PaperCdf => Self::PaperCdf,
        }
    }
}

/// Global start of the batch ML solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum GlobalStartDto {
    /// Cost on a regular grid over the ROI, LM from the best local minima (the default).
    #[default]
    GridMultistart,
    /// PSO over the ROI, LM from its best.
    Pso,
}

/// Loss of the batch fit, on residuals in units of σ; robust losses are
/// solved by iteratively reweighted least squares (IRLS).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum RobustLossDto {
    /// Plain least squares: maximum likelihood for Gaussian shadowing (the default).
    #[default]
    LeastSquares,
    /// Huber: quadratic within `threshold`·σ, linear beyond.
    Huber {
        /// Where the loss turns linear, in units of σ (> 0; 1.345 is the usual choice).
        threshold: f64,
    },
    /// Cauchy: IRLS weight `1/(1 + (z/scale)²)`; discounts gross outliers almost entirely.
    Cauchy {
        /// Scale of the weight, in units of σ (> 0; 2.385 is the usual choice).
        scale: f64,
    },
}

impl From<RobustLoss> for RobustLossDto {
    fn from(l: RobustLoss) -> Self {
        match l {
            RobustLoss::LeastSquares => Self::LeastSquares,
            RobustLoss::Huber { threshold } => Self::Huber { threshold },
            RobustLoss::Cauchy { scale } => Self::Cauchy { scale },
        }
    }
}

impl From<RobustLossDto> for RobustLoss {
    fn from(l: RobustLossDto) -> Self {
        match l {
            RobustLossDto::LeastSquares => Self::LeastSquares,
            RobustLossDto::Huber { threshold } => Self::Huber { threshold },
            RobustLossDto::Cauchy { scale } => Self::Cauchy { scale },
        }
    }
}

/// Weighting of the per-leg estimates in the progressive fusion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FusionWeightingDto {
    /// `R_i ∝ 1 / l_i` (the paper, the default).
    #[default]
    Confidence,
    /// Every leg weighs the same.
    Equal,
}

/// Reference measurement covariance of the progressive fusion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum ReferenceCovarianceDto {
    /// The paper: `R_i = (p0 / l_i)·I`.
    Fixed {
        /// `p0`, m² (default 10000).
        p0_m2: f64,
    },
    /// `R_i = C_i / l_i` with `C_i` from the leg geometry and σ.
    LegGeometry,
}

/// How the next waypoint was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum LegPlanDto {
    /// Leg 1: a seeded random heading from the start.
    RandomHeading,
    /// One leg length toward the estimate.
    TowardEstimate,
    /// Within a leg length of the estimate (or the opening pattern's second leg): across the previous leg.
    AcrossPreviousLeg,
    /// The candidate leg that most shrinks the expected posterior uncertainty.
    InformationDriven,
}

impl From<LegPlan> for LegPlanDto {
    fn from(p: LegPlan) -> Self {
        match p {
            LegPlan::RandomHeading => Self::RandomHeading,
            LegPlan::TowardEstimate => Self::TowardEstimate,
            LegPlan::AcrossPreviousLeg => Self::AcrossPreviousLeg,
            LegPlan::InformationDriven => Self::InformationDriven,
        }
    }
}

/// Why the particle swarm stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PsoStopDto {
    MaxIterations,
    Stagnation,
}

impl From<PsoStop> for PsoStopDto {
    fn from(s: PsoStop) -> Self {
        match s {
            PsoStop::MaxIterations => Self::MaxIterations,
            PsoStop::Stagnation => Self::Stagnation,
        }
    }
}

/// Kind of a stop reason.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StopKindDto {
    /// The estimate moved less than `threshold_m` over the last `window_legs` legs.
    EstimateSettled,
    /// The 95 % ellipse's semi-major axis fell below `target_m`.
    TargetUncertainty,
    /// `max_legs` legs were flown.
    MaxLegs,
    /// The region of interest and the no-fly zones leave no leg to fly.
    NoAllowedLeg,
}

/// Why a session stopped taking legs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"kind": "estimate_settled", "description": "estimate moved 0.212 m over the last 3 legs (threshold 0.5 m)", "moved_m": 0.212, "threshold_m": 0.5, "window_legs": 3}))]
pub struct StopReasonDto {
    /// Which rule stopped the session.
    pub kind: StopKindDto,
    /// The reason in words.
    pub description: String,
    /// `estimate_settled`: largest move of the estimate over the window, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub moved_m: Option<f64>,
    /// `estimate_settled`: the convergence threshold, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threshold_m: Option<f64>,
    /// `estimate_settled`: the window, legs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window_legs: Option<u64>,
    /// `target_uncertainty`: the 95 % semi-major axis reached, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub radius95_m: Option<f64>,
    /// `target_uncertainty`: the target, m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_m: Option<f64>,
    /// `max_legs`: the leg budget.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_legs: Option<u64>,
}

impl From<&StopReason> for StopReasonDto {
    fn from(r: &StopReason) -> Self {
        let mut dto = Self {
            kind: StopKindDto::MaxLegs,
            description: r.describe(),
            moved_m: None,
            threshold_m: None,
            window_legs: None,
            radius95_m: None,
            target_m: None,
            max_legs: None,
        };
        match *r {
            StopReason::EstimateSettled {
                moved_m,
                threshold_m,
                window_legs,
            } => {
                dto.kind = StopKindDto::EstimateSettled;
                dto.moved_m = Some(moved_m);
                dto.threshold_m = Some(threshold_m);
                dto.window_legs = Some(window_legs as u64);
            }
            StopReason::TargetUncertainty {
                radius95_m,
                target_m,
            } => {
                dto.kind = StopKindDto::TargetUncertainty;
                dto.radius95_m = Some(radius95_m);
                dto.target_m = Some(target_m);
            }
            StopReason::MaxLegs { max_legs } => {
                dto.kind = StopKindDto::MaxLegs;
                dto.max_legs = Some(max_legs as u64);
            }
            StopReason::NoAllowedLeg => dto.kind = StopKindDto::NoAllowedLeg,
        }
        dto
    }
}

// ---------------------------------------------------------------- settings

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
    /// No convergence is declared before this many legs (default 5).
    pub min_legs: u32,
    /// Converged when the estimate moved less than this over the window, m (default 0.5).
    pub converge_move_m: f64,
    /// The convergence window, legs (default 3).
    pub converge_window_legs: u32,
    /// Converged when the 95 % ellipse's semi-major axis falls below this, m (default: off).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target_radius95_m: Option<f64>,
}

impl Default for TerminationSettings {
    fn default() -> Self {
        (&TerminationConfig::default()).into()
    }
}

fn to_u32(v: usize) -> u32 {
    u32::try_from(v).unwrap_or(u32::MAX)
}

impl From<&TerminationConfig> for TerminationSettings {
    fn from(t: &TerminationConfig) -> Self {
        Self {
            max_legs: to_u32(t.max_legs),
            min_legs: to_u32(t.min_legs),
            converge_move_m: t.converge_move_m,
            converge_window_legs: to_u32(t.converge_window_legs),
            target_radius95_m: t.target_radius95_m,
        }
    }
}

impl TerminationSettings {
    pub fn apply(&self, t: &mut TerminationConfig) {
        t.max_legs = self.max_legs as usize;
        t.min_legs = self.min_legs as usize;
        t.converge_move_m = self.converge_move_m;
        t.converge_window_legs = self.converge_window_legs as usize;
        t.target_radius95_m = self.target_radius95_m;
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
    /// When `decorrelation_m` is absent, estimate the decorrelation distance
    /// from the residuals of an i.i.d. fit (lag-one correlation of
    /// consecutive samples at most 50 m apart, exponential model) and refit
    /// whitened with it when they show one (default true). The distance used
    /// is reported in the leg's `batch.decorrelation_m`.
    pub estimate_decorrelation: bool,
    /// Estimate a scale `s` of the path-loss exponent (`κ = s·κ(h)`) jointly
    /// with the source (default false).
    pub estimate_exponent: bool,
    /// The estimated scale is used only when its standard deviation is at
    /// most this, dimensionless, > 0 (default 0.05); otherwise `s = 1`.
    pub exponent_max_std: f64,
    /// Lower bound of the exponent scale, dimensionless, 0 < min < 1 (default 0.5).
    pub exponent_scale_min: f64,
    /// Upper bound of the exponent scale, dimensionless, > 1 (default 2).
    pub exponent_scale_max: f64,
    /// Report the covariance with `max(σ, σ̂)`, σ̂ the residual standard
    /// deviation, so that model error widens the ellipse (default true).
    pub inflate_covariance: bool,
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
            grid_points_per_axis: to_u32(b.grid_points_per_axis),
            multistarts: to_u32(b.multistarts),
            loss: b.loss.into(),
            irls_iterations: to_u32(b.irls_iterations),
            robust_starts: to_u32(b.robust_starts),
            outlier_threshold_sigma: b.outlier_threshold_sigma,
            decorrelation_m: b.decorrelation_m,
            sensor_floor_dbm: b.sensor_floor_dbm,
            estimate_decorrelation: b.estimate_decorrelation,
            estimate_exponent: b.estimate_exponent,
            exponent_max_std: b.exponent_max_std,
            exponent_scale_min: b.exponent_scale_min,
            exponent_scale_max: b.exponent_scale_max,
            inflate_covariance: b.inflate_covariance,
        }
    }
}

impl BatchSettings {
    pub fn apply(&self, b: &mut BatchConfig) {
        b.global_start = match self.global_start {
            GlobalStartDto::GridMultistart => GlobalStart::GridMultistart,
            GlobalStartDto::Pso => GlobalStart::Pso,
        };
        b.grid_points_per_axis = self.grid_points_per_axis as usize;
        b.multistarts = self.multistarts as usize;
        b.loss = self.loss.into();
        b.irls_iterations = self.irls_iterations as usize;
        b.robust_starts = self.robust_starts as usize;
        b.outlier_threshold_sigma = self.outlier_threshold_sigma;
        b.decorrelation_m = self.decorrelation_m;
        b.sensor_floor_dbm = self.sensor_floor_dbm;
        b.estimate_decorrelation = self.estimate_decorrelation;
        b.estimate_exponent = self.estimate_exponent;
        b.exponent_max_std = self.exponent_max_std;
        b.exponent_scale_min = self.exponent_scale_min;
        b.exponent_scale_max = self.exponent_scale_max;
        b.inflate_covariance = self.inflate_covariance;
    }

    /// The checks the core does not make of the robust-fit knobs: the JSON
    /// pointer (under `/solver/batch`) and message of the first violation.
    pub fn check(&self) -> Result<(), (&'static str, &'static str)> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        match self.loss {
            RobustLossDto::Huber { threshold } if !positive(threshold) => {
                return Err(("/solver/batch/loss/threshold", "must be positive"));
            }
            RobustLossDto::Cauchy { scale } if !positive(scale) => {
                return Err(("/solver/batch/loss/scale", "must be positive"));
            }
            _ => {}
        }
        if self.irls_iterations > MAX_IRLS_ITERATIONS {
            return Err(("/solver/batch/irls_iterations", "must be at most 1000"));
        }
        if !positive(self.outlier_threshold_sigma) {
            return Err(("/solver/batch/outlier_threshold_sigma", "must be positive"));
        }
        if self.robust_starts == 0 || self.robust_starts > MAX_ROBUST_STARTS {
            return Err(("/solver/batch/robust_starts", "must be between 1 and 100"));
        }
        if self.decorrelation_m.is_some_and(|d| !positive(d)) {
            return Err(("/solver/batch/decorrelation_m", "must be positive"));
        }
        if self.sensor_floor_dbm.is_some_and(|f| !f.is_finite()) {
            return Err(("/solver/batch/sensor_floor_dbm", "must be a finite number"));
        }
        if !positive(self.exponent_max_std) {
            return Err(("/solver/batch/exponent_max_std", "must be positive"));
        }
        if !(self.exponent_scale_min > 0.0 && self.exponent_scale_min < 1.0) {
            return Err(("/solver/batch/exponent_scale_min", "must be in (0, 1)"));
        }
        if !(self.exponent_scale_max > 1.0 && self.exponent_scale_max.is_finite()) {
            return Err((
                "/solver/batch/exponent_scale_max",
                "must be a finite number above 1",
            ));
        }
        Ok(())
    }
}

/// Largest accepted `solver.batch.irls_iterations`.
pub const MAX_IRLS_ITERATIONS: u32 = 1000;
/// Largest accepted `solver.batch.robust_starts`.
pub const MAX_ROBUST_STARTS: u32 = 100;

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
    /// Floor of a leg-geometry variance, m² (default 1e-6).
    pub min_leg_variance_m2: f64,
    /// Ceiling of a leg-geometry variance, m² (default 1e8).
    pub max_leg_variance_m2: f64,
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

// ---------------------------------------------------------------- sessions

/// Body of `POST /v1/sessions`. Only `uav_id` and `start` are required.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "uav_id": "uav-7",
    "start": {"x_m": -300.0, "y_m": 250.0},
    "roi": {"x_min_m": -625.0, "x_max_m": 625.0, "y_min_m": -625.0, "y_max_m": 625.0},
    "channel": {"shadowing_sigma_db": 2.0},
    "flight": {"leg_length_m": 100.0, "sample_spacing_m": 10.0, "altitude_m": 100.0},
    "estimator": "batch_ml",
    "termination": {"max_legs": 30},
    "seed": 42
}))]
pub struct SessionCreate {
    /// The UAV flying the session: 1–128 characters of `A-Z a-z 0-9 . _ : -`.
    pub uav_id: String,
    /// Where the UAV is now; must lie inside the ROI.
    pub start: StartPosition,
    /// Search box (default ±625 m around the origin, ground-level source).
    #[serde(default)]
    pub roi: RegionSettings,
    /// Channel model (defaults: 2.45 GHz, A = 2.772, B = −0.04724, σ = 2 dB).
    #[serde(default)]
    pub channel: ChannelSettings,
    /// Leg length, sample spacing and altitude (defaults 100 m, 10 m, 100 m).
    #[serde(default)]
    pub flight: FlightSettings,
    /// Estimator (default `batch_ml`).
    #[serde(default)]
    pub estimator: EstimatorDto,
    /// Leg confidence scoring (default `two_sided`).
    #[serde(default)]
    pub confidence: ConfidenceSettings,
    /// Solver knobs.
    #[serde(default)]
    pub solver: SolverSettings,
    /// Stop rules (default: at most 30 legs, converged when the estimate
    /// moves < 0.5 m over 3 legs after at least 5).
    #[serde(default)]
    pub termination: TerminationSettings,
    /// Seed of every random choice of the session; drawn by the server (< 2^53) when omitted, and reported.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Polygons the planner never sends the UAV into or across (default none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub no_fly_zones: Vec<NoFlyZone>,
}

/// A no-fly zone: a simple polygon in the local east-north frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"vertices_m": [[150.0, 50.0], [300.0, 50.0], [300.0, 200.0], [150.0, 200.0]]}))]
pub struct NoFlyZone {
    /// Vertices `[east, north]`, m, in order around the polygon (3 to 256 of them).
    pub vertices_m: Vec<[f64; 2]>,
}

/// Most no-fly zones a session takes.
pub const MAX_NO_FLY_ZONES: usize = 64;
/// Most vertices a no-fly zone takes.
pub const MAX_NO_FLY_VERTICES: usize = 256;

impl SessionCreate {
    /// A request for `uav_id` starting at `(x_m, y_m)` with every default.
    pub fn new(uav_id: impl Into<String>, x_m: f64, y_m: f64) -> Self {
        Self {
            uav_id: uav_id.into(),
            start: StartPosition {
                x_m,
                y_m,
                z_m: None,
            },
            roi: RegionSettings::default(),
            channel: ChannelSettings::default(),
            flight: FlightSettings::default(),
            estimator: EstimatorDto::default(),
            confidence: ConfidenceSettings::default(),
            solver: SolverSettings::default(),
            termination: TerminationSettings::default(),
            seed: None,
            no_fly_zones: Vec::new(),
        }
    }

    /// The core configuration this request asks for.
    pub fn to_config(&self) -> SessionConfig {
        let mut c = SessionConfig {
            roi: self.roi.to_core(),
            estimator: self.estimator.into(),
            ..SessionConfig::default()
        };
        self.channel.apply(&mut c.channel);
        self.flight.apply(&mut c.planner);
        self.confidence.apply(&mut c.confidence);
        self.solver.apply(&mut c);
        self.termination.apply(&mut c.termination);
        c
    }
}

/// The effective configuration of a session (every default filled in).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionConfigView {
    /// Search box, m.
    pub roi: RegionSettings,
    /// Channel model.
    pub channel: ChannelSettings,
    /// Flight geometry, m.
    pub flight: FlightSettings,
    /// Estimator.
    pub estimator: EstimatorDto,
    /// Leg confidence scoring.
    pub confidence: ConfidenceSettings,
    /// Solver knobs.
    pub solver: SolverSettings,
    /// Stop rules.
    pub termination: TerminationSettings,
}

impl From<&SessionConfig> for SessionConfigView {
    fn from(c: &SessionConfig) -> Self {
        Self {
            roi: (&c.roi).into(),
            channel: (&c.channel).into(),
            flight: (&c.planner).into(),
            estimator: c.estimator.into(),
            confidence: (&c.confidence).into(),
            solver: c.into(),
            termination: (&c.termination).into(),
        }
    }
}

/// The session's current estimate of the source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct EstimateView {
    /// Estimated source position, m (`z_m` is the source height).
    pub position: Position,
    /// The estimator that produced it.
    pub estimator: EstimatorDto,
    /// Mean pair confidence of this estimate over every leg so far, in (0, 1].
    pub confidence: f64,
    /// Covariance of the estimate, m² (absent for the weighted centroid and trilateration, or when singular).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<CovarianceDto>,
    /// 95 % horizontal error ellipse (absent without a covariance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_ellipse: Option<ErrorEllipseDto>,
}

impl From<&LegOutcome> for EstimateView {
    fn from(o: &LegOutcome) -> Self {
        Self {
            position: o.estimate.into(),
            estimator: o.estimator.into(),
            confidence: o.estimate_confidence,
            covariance: o.covariance.as_ref().map(Into::into),
            error_ellipse: o.error_ellipse.as_ref().map(Into::into),
        }
    }
}

/// Links of a session resource (paths relative to the server).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionLinks {
    /// This session.
    #[serde(rename = "self")]
    pub self_: String,
    /// Its legs (GET lists them, POST adds one).
    pub legs: String,
}

impl SessionLinks {
    pub fn for_id(id: &str) -> Self {
        Self {
            self_: format!("/v1/sessions/{id}"),
            legs: format!("/v1/sessions/{id}/legs"),
        }
    }
}

/// A localisation session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionView {
    /// Session id (32 hex digits).
    pub id: String,
    /// The UAV flying it.
    pub uav_id: String,
    /// `active` until a stop rule fires.
    pub status: SessionStatusDto,
    /// Why the session stopped (absent while active).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_reason: Option<StopReasonDto>,
    /// Seed of the session's random choices (given or drawn by the server).
    pub seed: u64,
    /// Store version; increases with every committed leg.
    pub version: u64,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// RFC 3339 UTC.
    pub updated_at: String,
    /// Start of the first leg, at the flight altitude, m.
    pub start: Position,
    /// End of the first leg, m.
    pub first_waypoint: Position,
    /// Where to fly the next leg to, m (absent once stopped). The next leg
    /// starts where the previous one ended (the start, for leg 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_waypoint: Option<Position>,
    /// Sequence number the next leg must carry.
    pub next_sequence: u64,
    /// Legs ingested so far.
    pub legs_ingested: u64,
    /// The current estimate (absent before the first leg).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<EstimateView>,
    /// The effective configuration.
    pub config: SessionConfigView,
    /// Paths of this session and its legs.
    pub links: SessionLinks,
}

/// One entry of a session listing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "id": "6119ee47a2572aa6404643439a5b4fc5", "uav_id": "uav-7", "status": "active",
    "estimator": "batch_ml", "legs_ingested": 1,
    "estimate": {"x_m": -333.39, "y_m": 366.62, "z_m": 0.0},
    "created_at": "2026-12-13T20:36:27.297Z", "updated_at": "2026-12-13T20:36:33.093Z",
    "links": {"self": "/v1/sessions/6119ee47a2572aa6404643439a5b4fc5", "legs": "/v1/sessions/6119ee47a2572aa6404643439a5b4fc5/legs"}
}))]
pub struct SessionSummary {
    /// Session id (32 hex digits).
    pub id: String,
    /// The UAV flying it.
    pub uav_id: String,
    /// Its status.
    pub status: SessionStatusDto,
    /// Its estimator.
    pub estimator: EstimatorDto,
    /// Legs ingested so far.
    pub legs_ingested: u64,
    /// Current estimate, m (absent before the first leg).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<Position>,
    /// RFC 3339 UTC.
    pub created_at: String,
    /// RFC 3339 UTC.
    pub updated_at: String,
    /// Paths of this session and its legs.
    pub links: SessionLinks,
}

/// A page of sessions, oldest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SessionPage {
    /// This page.
    pub items: Vec<SessionSummary>,
    /// Sessions matching the filter, over all pages.
    pub total: u64,
    /// Page size asked for.
    pub limit: u64,
    /// Sessions skipped before this page.
    pub offset: u64,
    /// The next page (absent on the last).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next: Option<String>,
}

// ---------------------------------------------------------------- legs

/// Body of `POST /v1/sessions/{id}/legs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "sequence": 1,
    "samples": [
        {"position": {"x_m": -300.0, "y_m": 250.0, "z_m": 100.0}, "rssi_dbm": -68.1},
        {"position": {"x_m": -290.0, "y_m": 250.0, "z_m": 100.0}, "rssi_dbm": -67.4},
        {"position": {"x_m": -280.0, "y_m": 250.0, "z_m": 100.0}, "rssi_dbm": -67.9},
        {"position": {"x_m": -270.0, "y_m": 250.0, "z_m": 100.0}, "rssi_dbm": -66.2}
    ]
}))]
pub struct LegCreate {
    /// 1-based number of this leg. Posting a stored number again with the
    /// same samples returns the stored answer; anything else but the next number is a 409.
    pub sequence: u64,
    /// The leg's samples in flight order (at least 3 for a ground source, 4 when the height is searched).
    pub samples: Vec<SampleDto>,
}

/// The per-leg PSO-LM estimate and its solver report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "position": {"x_m": -312.55, "y_m": 359.16, "z_m": 0.0},
    "confidence": 0.6585, "cost": 0.0618, "kappa_db": 22.30,
    "pso_iterations": 62, "pso_stop": "stagnation", "lm_evaluations": 3,
    "lm_termination": "Converged { ftol: true, xtol: false }",
    "mirror_ambiguous": false, "ambiguity_resolved": false,
    "covariance": {"axes": ["x", "y"], "matrix_m2": [[46934.8, -67219.6], [-67219.6, 105833.8]]}
}))]
pub struct LegEstimateView {
    /// The leg's own estimate of the source, m.
    pub position: Position,
    /// Confidence `l_i` of this leg's estimate, in [min_confidence, 1].
    pub confidence: f64,
    /// `½ Σ r_j²` of the distance-ratio residuals, dimensionless.
    pub cost: f64,
    /// Path-loss slope κ for the leg's mean altitude, dB/decade.
    pub kappa_db: f64,
    /// Swarm iterations run.
    pub pso_iterations: u64,
    /// Why the swarm stopped.
    pub pso_stop: PsoStopDto,
    /// Residual evaluations of the LM refinement.
    pub lm_evaluations: u64,
    /// Why LM stopped.
    pub lm_termination: String,
    /// The estimate's mirror image across the leg fits as well.
    pub mirror_ambiguous: bool,
    /// The ambiguity was settled against the previous estimate.
    pub ambiguity_resolved: bool,
    /// Covariance of the leg estimate from its geometry and σ, m² (absent when singular).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<CovarianceDto>,
}

impl LegEstimateView {
    pub fn new(leg: &LegEstimate, confidence: f64) -> Self {
        Self {
            position: leg.estimate.into(),
            confidence,
            cost: leg.cost,
            kappa_db: leg.kappa_db,
            pso_iterations: leg.pso_iterations as u64,
            pso_stop: leg.pso_stop.into(),
            lm_evaluations: leg.lm_evaluations as u64,
            lm_termination: leg.lm_termination.as_text(),
            mirror_ambiguous: leg.mirror_ambiguous,
            ambiguity_resolved: leg.ambiguity_resolved,
            covariance: leg.covariance.as_ref().map(Into::into),
        }
    }
}

/// Details of a batch maximum-likelihood solve.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BatchView {
    /// Estimated source position, m.
    pub position: Position,
    /// Profiled lumped power `P*` at 1 m, dBm.
    pub power_dbm: f64,
    /// `½ Σ e_k²` at the estimate, dB².
    pub cost_db2: f64,
    /// Residual standard deviation, dB (absent without spare samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_sigma_db: Option<f64>,
    /// σ of the reported covariance, dB: the configured σ, or the residual
    /// σ̂ when larger and `inflate_covariance` is on.
    pub covariance_sigma_db: f64,
    /// The estimated path-loss exponent scale, when `estimate_exponent` was
    /// on and the geometry determined it (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exponent: Option<ExponentView>,
    /// `estimate_exponent` was on but the scale was too uncertain: the fit used `s = 1`.
    pub exponent_fallback: bool,
    /// Indices of the samples flagged as outliers (standardised residual above
    /// `outlier_threshold_sigma`), 0-based over every sample of the session
    /// in flight order (leg 1's samples first).
    pub outliers: Vec<u64>,
    /// Samples at or below `sensor_floor_dbm`, fitted as censored.
    pub censored: u64,
    /// Decorrelation distance the residuals were whitened with, m (`null`: i.i.d.).
    #[schema(nullable = true)]
    pub decorrelation_m: Option<f64>,
    /// `decorrelation_m` was estimated from the residuals (`estimate_decorrelation`).
    pub decorrelation_estimated: bool,
    /// IRLS reweighting rounds of the chosen start (0 for least squares).
    pub irls_iterations: u64,
    /// LM runs made.
    pub starts: u64,
    /// Cost evaluations in all.
    pub evaluations: u64,
}

/// A jointly estimated path-loss exponent scale `s` (`κ = s·κ(h)`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExponentView {
    /// `s`, dimensionless; 1 is the configured channel model.
    pub scale: f64,
    /// Standard deviation of `s`, dimensionless.
    pub scale_std: f64,
}

impl From<&BatchEstimate> for BatchView {
    fn from(b: &BatchEstimate) -> Self {
        Self {
            position: b.estimate.into(),
            power_dbm: b.power_dbm,
            cost_db2: b.cost,
            residual_sigma_db: b.residual_sigma_db,
            covariance_sigma_db: b.covariance_sigma_db,
            exponent: b.exponent.map(|e| ExponentView {
                scale: e.scale,
                scale_std: e.scale_std,
            }),
            exponent_fallback: b.exponent_fallback,
            outliers: b.outliers.iter().map(|&i| i as u64).collect(),
            censored: b.censored as u64,
            decorrelation_m: b.decorrelation_m,
            decorrelation_estimated: b.decorrelation_estimated,
            irls_iterations: b.irls_iterations as u64,
            starts: b.starts as u64,
            evaluations: b.evaluations as u64,
        }
    }
}

/// The answer to one leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "session_id": "6119ee47a2572aa6404643439a5b4fc5",
    "sequence": 1,
    "sample_count": 6,
    "received_at": "2026-12-13T20:36:33.093Z",
    "leg_estimate": {
        "position": {"x_m": -312.55, "y_m": 359.16, "z_m": 0.0},
        "confidence": 0.6585, "cost": 0.0618, "kappa_db": 22.30,
        "pso_iterations": 62, "pso_stop": "stagnation", "lm_evaluations": 3,
        "lm_termination": "Converged { ftol: true, xtol: false }",
        "mirror_ambiguous": false, "ambiguity_resolved": false,
        "covariance": {"axes": ["x", "y"], "matrix_m2": [[46934.8, -67219.6], [-67219.6, 105833.8]]}
    },
    "estimate": {
        "position": {"x_m": -333.39, "y_m": 366.62, "z_m": 0.0},
        "estimator": "batch_ml",
        "confidence": 0.6445,
        "covariance": {"axes": ["x", "y"], "matrix_m2": [[92487.1, -103426.7], [-103426.7, 125523.1]]},
        "error_ellipse": {"probability": 0.95, "semi_major_m": 1131.6, "semi_minor_m": 159.9, "orientation_deg": -49.5}
    },
    "batch": {
        "position": {"x_m": -333.39, "y_m": 366.62, "z_m": 0.0},
        "power_dbm": -31.73, "cost_db2": 6.06, "residual_sigma_db": 2.01, "starts": 8, "evaluations": 2421
    },
    "next_waypoint": {"x_m": -301.09, "y_m": 348.74, "z_m": 100.0},
    "next_leg_plan": "toward_estimate",
    "status": "active"
}))]
pub struct LegOutcomeView {
    /// The session's id.
    pub session_id: String,
    /// The leg's sequence number.
    pub sequence: u64,
    /// Samples in the leg.
    pub sample_count: u64,
    /// When the leg was committed, RFC 3339 UTC.
    pub received_at: String,
    /// The leg's own PSO-LM estimate and confidence.
    pub leg_estimate: LegEstimateView,
    /// The session's estimate after this leg (fused, batch or centroid),
    /// with covariance and 95 % ellipse.
    pub estimate: EstimateView,
    /// Batch ML details (`batch_ml` sessions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch: Option<BatchView>,
    /// Where to fly the next leg to, from the end of this one, m (absent once stopped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_waypoint: Option<Position>,
    /// How the next waypoint was chosen.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_leg_plan: Option<LegPlanDto>,
    /// Session status after this leg.
    pub status: SessionStatusDto,
    /// Why the session stopped (when this leg stopped it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_reason: Option<StopReasonDto>,
}

impl LegOutcomeView {
    pub fn new(
        session_id: &str,
        outcome: &LegOutcome,
        sample_count: usize,
        received_at: String,
    ) -> Self {
        Self {
            session_id: session_id.to_owned(),
            sequence: outcome.leg_number as u64,
            sample_count: sample_count as u64,
            received_at,
            leg_estimate: LegEstimateView::new(&outcome.leg, outcome.leg_confidence),
            estimate: outcome.into(),
            batch: outcome.batch.as_ref().map(Into::into),
            next_waypoint: outcome.next_waypoint.map(Into::into),
            next_leg_plan: outcome.next_leg_plan.map(Into::into),
            status: outcome.status.into(),
            stop_reason: outcome.stop_reason.as_ref().map(Into::into),
        }
    }
}

/// A session's legs with their outcomes, in order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LegList {
    /// The session's id.
    pub session_id: String,
    /// One answer per leg, leg 1 first.
    pub items: Vec<LegOutcomeView>,
}

/// One stored leg: its samples and its outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LegDetail {
    /// The answer the leg got.
    pub outcome: LegOutcomeView,
    /// The samples as posted.
    pub samples: Vec<SampleDto>,
}

// ---------------------------------------------------------------- export

/// The `format` of the session exports this server writes and reads.
pub const SESSION_EXPORT_FORMAT: &str = "rssi-locator.session-export/1";

/// A session as one self-describing JSON document: how it was created, every
/// leg as posted with the answer it got, and where it ended.
/// `GET /v1/sessions/{id}/export` writes it; `POST /v1/sessions/import` and
/// `rssi-locator replay` re-create the session from `request` and replay
/// `legs` through the solver, checking every answer against the recorded one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SessionExport {
    /// Format and version of this document: `rssi-locator.session-export/1`.
    pub format: String,
    /// The exported session (informational: an import does not read it).
    pub source: ExportSource,
    /// The create request that re-creates the session: what it was created
    /// with, every default filled in and the seed explicit (`seed` is required
    /// on import).
    pub request: SessionCreate,
    /// Every leg in order, leg 1 first.
    pub legs: Vec<ExportedLeg>,
    /// The session after its last leg.
    pub result: ExportResult,
}

/// Where an export comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportSource {
    /// Id of the exported session.
    pub session_id: String,
    /// Its UAV.
    pub uav_id: String,
    /// When it was created, RFC 3339 UTC.
    pub created_at: String,
    /// When it was last written, RFC 3339 UTC.
    pub updated_at: String,
    /// Its store version when exported.
    pub version: u64,
    /// When the export was made, RFC 3339 UTC.
    pub exported_at: String,
    /// The program that wrote the export (`rssi-locator <version>`).
    pub generator: String,
}

/// One leg as posted and the answer it got.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportedLeg {
    /// The leg's sequence number (leg k of the array has sequence k + 1).
    pub sequence: u64,
    /// When the leg was committed, RFC 3339 UTC.
    pub received_at: String,
    /// The idempotency fingerprint of the samples (`fnv1a64:…`, over the
    /// exact bits of every number); checked on a verifying import.
    pub fingerprint: String,
    /// The samples as posted.
    pub samples: Vec<SampleDto>,
    /// The answer the leg got (as `POST /v1/sessions/{id}/legs` returned it).
    pub outcome: LegOutcomeView,
}

/// Where a session stands after its last leg.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExportResult {
    /// Status after the last leg.
    pub status: SessionStatusDto,
    /// Why the session stopped (absent while active).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_reason: Option<StopReasonDto>,
    /// Legs ingested.
    pub legs_ingested: u64,
    /// The final estimate (absent without legs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<EstimateView>,
    /// Where the next leg would go (absent once stopped), m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub next_waypoint: Option<Position>,
}

impl From<&rssi_core::session::Session> for ExportResult {
    fn from(s: &rssi_core::session::Session) -> Self {
        let last = s.last_outcome();
        Self {
            status: s.status().into(),
            stop_reason: last.and_then(|o| o.stop_reason.as_ref()).map(Into::into),
            legs_ingested: s.legs().len() as u64,
            estimate: last.map(Into::into),
            next_waypoint: s.next_waypoint().map(Into::into),
        }
    }
}

impl SessionCreate {
    /// The request that re-creates `session` for `uav_id`: its configuration
    /// with every default filled in, its start, seed and no-fly zones.
    /// `None` when the session holds a setting the API cannot express.
    pub fn recreating(uav_id: &str, session: &rssi_core::session::Session) -> Option<Self> {
        let view = SessionConfigView::from(session.config());
        let request = Self {
            uav_id: uav_id.to_owned(),
            start: StartPosition {
                x_m: session.start().x_m,
                y_m: session.start().y_m,
                z_m: None,
            },
            roi: view.roi,
            channel: view.channel,
            flight: view.flight,
            estimator: view.estimator,
            confidence: view.confidence,
            solver: view.solver,
            termination: view.termination,
            seed: Some(session.seed()),
            no_fly_zones: session
                .no_fly_zones()
                .iter()
                .map(|z| NoFlyZone {
                    vertices_m: z.vertices_m.clone(),
                })
                .collect(),
        };
        (request.to_config() == *session.config()).then_some(request)
    }
}

// ---------------------------------------------------------------- locate

/// Method of a one-shot estimate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum LocateMethod {
    /// The paper's per-leg estimator: PSO then LM on distance ratios.
    PsoLm,
    /// Maximum likelihood over all samples, with covariance.
    BatchMl,
    /// RSSI-difference trilateration (median of Apollonius intersections).
    Trilateration,
    /// Power-weighted centroid of the sample positions.
    WeightedCentroid,
}

impl LocateMethod {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::PsoLm => "pso_lm",
            Self::BatchMl => "batch_ml",
            Self::Trilateration => "trilateration",
            Self::WeightedCentroid => "weighted_centroid",
        }
    }
}

/// Body of `POST /v1/locate`: one estimate from a set of samples, no session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "method": "batch_ml",
    "samples": [
        {"position": {"x_m": 0.0, "y_m": 0.0, "z_m": 100.0}, "rssi_dbm": -60.2},
        {"position": {"x_m": 50.0, "y_m": 0.0, "z_m": 100.0}, "rssi_dbm": -58.9},
        {"position": {"x_m": 100.0, "y_m": 0.0, "z_m": 100.0}, "rssi_dbm": -58.1},
        {"position": {"x_m": 100.0, "y_m": 50.0, "z_m": 100.0}, "rssi_dbm": -55.7},
        {"position": {"x_m": 100.0, "y_m": 100.0, "z_m": 100.0}, "rssi_dbm": -53.0}
    ]
}))]
pub struct LocateRequest {
    /// The estimator to run.
    pub method: LocateMethod,
    /// The samples (at least 3 for a ground source, 4 when the height is searched).
    pub samples: Vec<SampleDto>,
    /// Search box (default ±625 m, ground-level source).
    #[serde(default)]
    pub roi: RegionSettings,
    /// Channel model (defaults as for sessions).
    #[serde(default)]
    pub channel: ChannelSettings,
    /// Confidence scoring of the `pso_lm` estimate.
    #[serde(default)]
    pub confidence: ConfidenceSettings,
    /// Solver knobs.
    #[serde(default)]
    pub solver: SolverSettings,
    /// Seed of the swarm (`pso_lm`, `batch_ml` with a PSO start); drawn when omitted, and reported.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
}

/// A one-shot estimate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({
    "method": "batch_ml",
    "estimate": {"x_m": 48.7, "y_m": 81.2, "z_m": 0.0},
    "covariance": {"axes": ["x", "y"], "matrix_m2": [[95.1, -10.2], [-10.2, 140.8]]},
    "error_ellipse": {"probability": 0.95, "semi_major_m": 29.3, "semi_minor_m": 23.7, "orientation_deg": 101.2},
    "sample_count": 21,
    "seed": 5,
    "batch_ml": {"position": {"x_m": 48.7, "y_m": 81.2, "z_m": 0.0}, "power_dbm": -20.1, "cost_db2": 0.0, "residual_sigma_db": 0.01, "starts": 8, "evaluations": 2390}
}))]
pub struct LocateResponse {
    /// The estimator that ran.
    pub method: LocateMethod,
    /// Estimated source position, m.
    pub estimate: Position,
    /// Covariance, m² (`pso_lm` and `batch_ml` when defined).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub covariance: Option<CovarianceDto>,
    /// 95 % horizontal error ellipse (with a covariance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error_ellipse: Option<ErrorEllipseDto>,
    /// Samples used.
    pub sample_count: u64,
    /// The seed used.
    pub seed: u64,
    /// `pso_lm`: the solver report with the leg confidence.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pso_lm: Option<LegEstimateView>,
    /// `batch_ml`: the solver report.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub batch_ml: Option<BatchView>,
}

// ---------------------------------------------------------------- ops

/// Liveness or readiness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"status": "ok", "version": "0.1.0", "store": "memory"}))]
pub struct Health {
    /// `ok`, or `unavailable` (readiness only).
    pub status: String,
    /// Service version.
    pub version: String,
    /// Storage engine.
    pub store: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_equal_the_core_defaults() {
        let req = SessionCreate::new("u", 0.0, 0.0);
        assert_eq!(req.to_config(), SessionConfig::default());
        let view = SessionConfigView::from(&SessionConfig::default());
        assert_eq!(view.solver, SolverSettings::default());
    }

    #[test]
    fn a_session_is_recreated_by_its_export_request() {
        use rssi_core::session::Session;
        let mut req = SessionCreate::new("u", 10.0, -20.0);
        req.estimator = EstimatorDto::Progressive;
        req.flight.leg_length_m = 80.0;
        req.solver.batch.loss = RobustLossDto::Cauchy { scale: 2.385 };
        req.solver.batch.decorrelation_m = Some(30.0);
        req.solver.fusion.reference_covariance = ReferenceCovarianceDto::LegGeometry;
        req.termination.target_radius95_m = Some(5.0);
        req.no_fly_zones = vec![NoFlyZone {
            vertices_m: vec![[100.0, 100.0], [200.0, 100.0], [150.0, 200.0]],
        }];
        let zones = req
            .no_fly_zones
            .iter()
            .map(|z| rssi_core::planner::Polygon {
                vertices_m: z.vertices_m.clone(),
            })
            .collect();
        let session =
            Session::with_no_fly_zones(req.to_config(), Point3::new(10.0, -20.0, 0.0), 77, zones)
                .unwrap();
        let again = SessionCreate::recreating("u", &session).unwrap();
        assert_eq!(again.to_config(), req.to_config());
        assert_eq!(again.seed, Some(77));
        assert_eq!(again.no_fly_zones, req.no_fly_zones);
        assert_eq!((again.start.x_m, again.start.y_m), (10.0, -20.0));
        // A setting the API cannot express makes the session unexportable, not wrong.
        let mut config = req.to_config();
        config.limits.max_samples_per_leg = 7;
        let odd = Session::new(config, Point3::new(0.0, 0.0, 0.0), 1).unwrap();
        assert!(SessionCreate::recreating("u", &odd).is_none());
    }

    #[test]
    fn config_fields_map_to_body_pointers() {
        assert_eq!(
            config_field_pointer("planner.leg_length_m"),
            "/flight/leg_length_m"
        );
        assert_eq!(config_field_pointer("start"), "/start");
        assert_eq!(
            config_field_pointer("pso.particles"),
            "/solver/pso/particles"
        );
        assert_eq!(
            config_field_pointer("fusion.reference_covariance.p0_m2"),
            "/solver/fusion/reference_covariance/p0_m2"
        );
        assert_eq!(config_field_pointer("roi.x_max_m"), "/roi/x_max_m");
    }
}
