//! Legs: the posted leg, its outcome and the solver reports.

use super::*;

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
    /// σ of the reported covariance, dB: for least squares the configured σ,
    /// or the residual σ̂ when larger and `inflate_covariance` is on; for a
    /// robust loss the effective σ of Huber's sandwich covariance
    /// (`s·sqrt(mean ψ²)/mean ψ'`, `s` the robust scale or the configured σ, the larger);
    /// with `effective_samples` present, the σ of the structured covariance
    /// (the plain residual spread or the configured σ, the larger).
    pub covariance_sigma_db: f64,
    /// The estimated path-loss exponent scale, when `estimate_exponent` was
    /// on and the geometry determined it (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exponent: Option<ExponentView>,
    /// `estimate_exponent` was on but the scale was too uncertain: the fit used `s = 1`.
    pub exponent_fallback: bool,
    /// Indices of the samples flagged as outliers (residual above
    /// `outlier_threshold_sigma` times the larger of `robust_scale_db` and
    /// the configured σ), 0-based over every sample of the session
    /// in flight order (leg 1's samples first).
    pub outliers: Vec<u64>,
    /// Samples at or below `sensor_floor_dbm`, fitted as censored.
    pub censored: u64,
    /// Decorrelation distance the residuals were whitened with, m (`null`: i.i.d.).
    #[schema(nullable = true)]
    pub decorrelation_m: Option<f64>,
    /// White ("nugget") share of the shadowing variance the whitening
    /// assumed, 0–1 (`null`: i.i.d.).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nugget_fraction: Option<f64>,
    /// `decorrelation_m` was estimated from the residuals (`estimate_decorrelation`).
    pub decorrelation_estimated: bool,
    /// Effective number of independent samples under the spatial structure
    /// the residuals show, when the covariance accounts for it
    /// (`structured_covariance`; absent: the i.i.d. covariance).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub effective_samples: Option<f64>,
    /// The factor `structure_allowance` scaled the covariance by, at least 1
    /// (absent: the option is off or the fit found no structure).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub structure_allowance_factor: Option<f64>,
    /// Decorrelation distance of the shadowing structure that the
    /// covariance's likelihood region and the planner reckon the samples'
    /// information with, m: the whitening's when the fit was whitened, else
    /// the one estimated from the residuals (`structured_information`);
    /// absent: i.i.d. (no structure found).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub information_decorrelation_m: Option<f64>,
    /// White ("nugget") share of that structure's variance, 0–1 (absent: i.i.d.).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub information_nugget_fraction: Option<f64>,
    /// Standard error of that white share, from the estimate that made the
    /// structure (`structure_estimate`: the likelihood's profile, or the
    /// correlogram's under independence of the residual pairs); both run
    /// narrow. Absent unless the structure was estimated from the residuals
    /// (`estimate_nugget`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub information_nugget_fraction_std: Option<f64>,
    /// The decorrelation distances, m, that the estimate cannot tell from
    /// `information_decorrelation_m`: its 68 % profile interval,
    /// `[low, high]` (an end at the shortest or longest distance the
    /// estimate tried: the data do not bound it); absent as the standard
    /// error is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub information_decorrelation_interval_m: Option<[f64; 2]>,
    /// Readings left out of the fit as taken too far overhead
    /// (`max_elevation_deg`; absent when none was).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub overhead_excluded: Option<u64>,
    /// Plain spread of the unweighted residuals at the estimate, dB (for a
    /// robust loss: what its reweighted `residual_sigma_db` hides).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_spread_db: Option<f64>,
    /// Robust scale (1.4826·MAD) of the residuals, dB: what the robust loss
    /// and the `outliers` flags judge residuals on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robust_scale_db: Option<f64>,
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
            nugget_fraction: b.nugget_fraction,
            decorrelation_estimated: b.decorrelation_estimated,
            effective_samples: b.effective_samples,
            structure_allowance_factor: b.structure_allowance_factor,
            information_decorrelation_m: b.information_decorrelation_m,
            information_nugget_fraction: b.information_nugget_fraction,
            information_nugget_fraction_std: b
                .information_structure_uncertainty
                .map(|u| u.nugget_fraction_std),
            information_decorrelation_interval_m: b
                .information_structure_uncertainty
                .map(|u| [u.decorrelation_interval_m.0, u.decorrelation_interval_m.1]),
            overhead_excluded: (b.overhead_excluded > 0).then_some(b.overhead_excluded as u64),
            residual_spread_db: b.residual_spread_db,
            robust_scale_db: b.robust_scale_db,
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
    /// The estimate, its ellipse and the next waypoint in WGS84 (sessions with an origin).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geodetic: Option<GeodeticView>,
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
            geodetic: None,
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
    /// The samples as posted (in a `wgs84` session: as translated to ENU, what the solvers saw).
    pub samples: Vec<SampleDto>,
}
