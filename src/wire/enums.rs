//! The closed sets of names the contract uses (estimators, statuses, modes).

use super::*;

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

/// How the grid of the `grid_multistart` start is searched.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum GridSearchDto {
    /// Every cell of the `grid_points_per_axis` grid, LM from its best
    /// `multistarts` local minima, the whitened refit from all of them again
    /// (what an export written before the setting existed gets on import, so
    /// it replays bit for bit). The default.
    #[default]
    Exhaustive,
    /// A grid of two thirds of `grid_points_per_axis` per axis (32 × 32 by
    /// default), LM from its best 6 local minima, the previous estimate and
    /// its mirror image across the flight: about 2× faster on a fresh
    /// 110-sample solve, the same minimum in 399 of 400 agreement solves, a
    /// higher median error in half the realistic scenarios.
    CoarseToFine,
}

impl From<GridSearch> for GridSearchDto {
    fn from(g: GridSearch) -> Self {
        match g {
            GridSearch::Exhaustive => Self::Exhaustive,
            GridSearch::CoarseToFine => Self::CoarseToFine,
        }
    }
}

impl From<GridSearchDto> for GridSearch {
    fn from(g: GridSearchDto) -> Self {
        match g {
            GridSearchDto::Exhaustive => Self::Exhaustive,
            GridSearchDto::CoarseToFine => Self::CoarseToFine,
        }
    }
}

/// Which sample pairs a whitening by the estimated shadowing structure links.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CorrelationPairsDto {
    /// Each sample with the one before it along the flight (O(n) per
    /// evaluation): samples close in space but far apart in the flight
    /// count as independent. What an export written before the setting
    /// existed gets on import, so it replays bit for bit.
    #[default]
    FlightOrder,
    /// Every pair of samples: the generalised least-squares cost of the
    /// geostatistical model (an n × n Cholesky factor per solve, O(n²) per
    /// evaluation).
    AllPairs,
}

impl From<CorrelationPairs> for CorrelationPairsDto {
    fn from(p: CorrelationPairs) -> Self {
        match p {
            CorrelationPairs::FlightOrder => Self::FlightOrder,
            CorrelationPairs::AllPairs => Self::AllPairs,
        }
    }
}

impl From<CorrelationPairsDto> for CorrelationPairs {
    fn from(p: CorrelationPairsDto) -> Self {
        match p {
            CorrelationPairsDto::FlightOrder => Self::FlightOrder,
            CorrelationPairsDto::AllPairs => Self::AllPairs,
        }
    }
}

/// How the shadowing's structure is estimated from the residuals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StructureEstimateDto {
    /// A binned correlogram of residual pairs up to 50 m apart, fitted by
    /// weighted least squares. What an export written before the setting
    /// existed gets on import, so it replays bit for bit.
    #[default]
    Correlogram,
    /// The restricted (REML) likelihood of the samples over every pair of
    /// them, on a grid of decorrelation distances and white shares, for
    /// flights of up to 72 observed samples; longer ones use the correlogram.
    Likelihood,
}

impl From<StructureEstimate> for StructureEstimateDto {
    fn from(e: StructureEstimate) -> Self {
        match e {
            StructureEstimate::Correlogram => Self::Correlogram,
            StructureEstimate::Likelihood => Self::Likelihood,
        }
    }
}

impl From<StructureEstimateDto> for StructureEstimate {
    fn from(e: StructureEstimateDto) -> Self {
        match e {
            StructureEstimateDto::Correlogram => Self::Correlogram,
            StructureEstimateDto::Likelihood => Self::Likelihood,
        }
    }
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

/// What a `progressive` session's covariance and 95 % ellipse are derived from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FusedCovarianceDto {
    /// A batch fit of every sample so far, started from the fused point:
    /// its covariance (with the batch estimator's allowances for the
    /// estimated structure, the exponent and the likelihood region) plus
    /// the outer product of the fused point's offset from the fit's
    /// optimum. The default.
    #[default]
    PooledFit,
    /// The legs' covariances propagated through the fusion weights, or the
    /// scatter of the per-leg estimates, whichever is larger; no fit of the
    /// pooled samples, so cheaper per leg, but kilometres wide on the
    /// realistic world (docs/RESULTS.md). What an export written before
    /// the setting existed gets on import.
    Legs,
}

impl From<FusedCovariance> for FusedCovarianceDto {
    fn from(c: FusedCovariance) -> Self {
        match c {
            FusedCovariance::PooledFit => Self::PooledFit,
            FusedCovariance::Legs => Self::Legs,
        }
    }
}

impl From<FusedCovarianceDto> for FusedCovariance {
    fn from(c: FusedCovarianceDto) -> Self {
        match c {
            FusedCovarianceDto::PooledFit => Self::PooledFit,
            FusedCovarianceDto::Legs => Self::Legs,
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
