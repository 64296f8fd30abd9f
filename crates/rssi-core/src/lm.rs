//! Levenberg–Marquardt refinement through the `levenberg-marquardt` crate
//! (a MINPACK port), with the box handled by a bounded start plus a box check.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt, TerminationReason};
use nalgebra::{DMatrix, DVector, Dyn, Owned};
use serde::{Deserialize, Serialize};

use super::config::LmConfig;

/// A least-squares problem: residuals `r(x)` and their analytic Jacobian.
pub trait ResidualModel {
    fn residuals(&self, x: &[f64]) -> DVector<f64>;
    fn jacobian(&self, x: &[f64]) -> DMatrix<f64>;

    /// `f(x) = ½ Σ r(x)²`; +∞ where the residuals are not finite.
    fn cost(&self, x: &[f64]) -> f64 {
        let c = 0.5 * self.residuals(x).norm_squared();
        if c.is_finite() { c } else { f64::INFINITY }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LmReport {
    pub estimate: Vec<f64>,
    /// `½ Σ r²` at the estimate.
    pub cost: f64,
    /// Residual evaluations LM made (the crate does not count iterations).
    pub evaluations: usize,
    /// Why LM stopped.
    pub termination: LmStop,
    /// The unconstrained optimum left the box and was replaced (docs/METHOD.md §2).
    pub box_check_applied: bool,
}

/// Why Levenberg–Marquardt stopped: the project's own enum, so that what is
/// stored and served does not depend on how the solver crate prints its reasons.
///
/// It is stored and served as a fixed text ([`LmStop::as_text`], e.g.
/// `Converged { ftol: true, xtol: false }`), which [`str::parse`] reads back;
/// the texts are those sessions and exports have always carried.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum LmStop {
    /// The `ftol` or `xtol` criterion was met.
    Converged { ftol: bool, xtol: bool },
    /// The residuals are exactly zero.
    ResidualsZero,
    /// The residuals are orthogonal to the Jacobian's columns (the `gtol` criterion).
    Orthogonal,
    /// The evaluation budget (`patience`) ran out.
    LostPatience,
    /// A tolerance is below what machine precision can reach; the text says which.
    NoImprovementPossible(String),
    /// The residuals or the Jacobian were not finite; the text says where.
    Numerical(String),
    /// The model gave no residuals or Jacobian; the text says which.
    User(String),
    /// No parameters to fit.
    NoParameters,
    /// No residuals to fit.
    NoResiduals,
    /// The residuals or the Jacobian had the wrong shape; the text says which.
    WrongDimensions(String),
}

impl LmStop {
    /// Whether the stop is a (local) optimum rather than a budget or a failure.
    pub fn is_success(&self) -> bool {
        matches!(
            self,
            Self::Converged { .. } | Self::ResidualsZero | Self::Orthogonal
        )
    }

    /// The stored and served text of this reason.
    pub fn as_text(&self) -> String {
        match self {
            Self::Converged { ftol, xtol } => format!("Converged {{ ftol: {ftol}, xtol: {xtol} }}"),
            Self::ResidualsZero => "ResidualsZero".to_owned(),
            Self::Orthogonal => "Orthogonal".to_owned(),
            Self::LostPatience => "LostPatience".to_owned(),
            Self::NoParameters => "NoParameters".to_owned(),
            Self::NoResiduals => "NoResiduals".to_owned(),
            Self::NoImprovementPossible(what) => format!("NoImprovementPossible({what:?})"),
            Self::Numerical(what) => format!("Numerical({what:?})"),
            Self::User(what) => format!("User({what:?})"),
            Self::WrongDimensions(what) => format!("WrongDimensions({what:?})"),
        }
    }
}

impl std::fmt::Display for LmStop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.as_text())
    }
}

impl From<LmStop> for String {
    fn from(stop: LmStop) -> Self {
        stop.as_text()
    }
}

/// A text that is no [`LmStop::as_text`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("not a Levenberg–Marquardt stop reason: {0:?}")]
pub struct UnknownLmStop(pub String);

impl std::str::FromStr for LmStop {
    type Err = UnknownLmStop;

    fn from_str(text: &str) -> Result<Self, Self::Err> {
        let unknown = || UnknownLmStop(text.to_owned());
        let simple = match text {
            "ResidualsZero" => Some(Self::ResidualsZero),
            "Orthogonal" => Some(Self::Orthogonal),
            "LostPatience" => Some(Self::LostPatience),
            "NoParameters" => Some(Self::NoParameters),
            "NoResiduals" => Some(Self::NoResiduals),
            _ => None,
        };
        if let Some(stop) = simple {
            return Ok(stop);
        }
        if let Some(flags) = text
            .strip_prefix("Converged { ftol: ")
            .and_then(|rest| rest.strip_suffix(" }"))
        {
            let (ftol, xtol) = flags.split_once(", xtol: ").ok_or_else(unknown)?;
            let flag = |v: &str| v.parse::<bool>().map_err(|_| unknown());
            return Ok(Self::Converged {
                ftol: flag(ftol)?,
                xtol: flag(xtol)?,
            });
        }
        let (name, rest) = text.split_once("(\"").ok_or_else(unknown)?;
        let what = rest.strip_suffix("\")").ok_or_else(unknown)?.to_owned();
        match name {
            "NoImprovementPossible" => Ok(Self::NoImprovementPossible(what)),
            "Numerical" => Ok(Self::Numerical(what)),
            "User" => Ok(Self::User(what)),
            "WrongDimensions" => Ok(Self::WrongDimensions(what)),
            _ => Err(unknown()),
        }
    }
}

impl TryFrom<String> for LmStop {
    type Error = UnknownLmStop;

    fn try_from(text: String) -> Result<Self, Self::Error> {
        text.parse()
    }
}

impl From<&TerminationReason> for LmStop {
    fn from(reason: &TerminationReason) -> Self {
        match reason {
            TerminationReason::Converged { ftol, xtol } => Self::Converged {
                ftol: *ftol,
                xtol: *xtol,
            },
            TerminationReason::ResidualsZero => Self::ResidualsZero,
            TerminationReason::Orthogonal => Self::Orthogonal,
            TerminationReason::LostPatience => Self::LostPatience,
            TerminationReason::NoParameters => Self::NoParameters,
            TerminationReason::NoResiduals => Self::NoResiduals,
            TerminationReason::NoImprovementPossible(what) => {
                Self::NoImprovementPossible((*what).to_owned())
            }
            TerminationReason::Numerical(what) => Self::Numerical((*what).to_owned()),
            TerminationReason::User(what) => Self::User((*what).to_owned()),
            TerminationReason::WrongDimensions(what) => Self::WrongDimensions((*what).to_owned()),
        }
    }
}

struct Adapter<'a, M: ResidualModel> {
    model: &'a M,
    x: DVector<f64>,
}

impl<M: ResidualModel> LeastSquaresProblem<f64, Dyn, Dyn> for Adapter<'_, M> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        // A cancelled solve: no residuals ends the minimisation at once.
        if crate::cancel::cancelled() {
            return None;
        }
        let r = self.model.residuals(self.x.as_slice());
        r.iter().all(|v| v.is_finite()).then_some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let j = self.model.jacobian(self.x.as_slice());
        j.iter().all(|v| v.is_finite()).then_some(j)
    }
}

/// Refine `start` by LM. The crate has no bounds, so: LM runs unconstrained
/// from a start inside the box; an optimum that leaves the box is clamped back
/// into it, and whichever of the clamped point and the start is cheaper is kept.
pub fn refine<M: ResidualModel>(
    model: &M,
    start: &[f64],
    lower: &[f64],
    upper: &[f64],
    config: &LmConfig,
) -> LmReport {
    let (free_optimum, evaluations, termination) = unconstrained(model, start, config);
    let mut estimate = free_optimum.unwrap_or_else(|| start.to_vec());
    let inside = estimate
        .iter()
        .enumerate()
        .all(|(d, v)| *v >= lower[d] && *v <= upper[d]);
    let mut box_check_applied = false;
    if !inside {
        box_check_applied = true;
        let clamped: Vec<f64> = estimate
            .iter()
            .enumerate()
            .map(|(d, v)| v.clamp(lower[d], upper[d]))
            .collect();
        estimate = if model.cost(&clamped) <= model.cost(start) {
            clamped
        } else {
            start.to_vec()
        };
    }
    let cost = model.cost(&estimate);
    LmReport {
        estimate,
        cost,
        evaluations,
        termination,
        box_check_applied,
    }
}

/// LM from `start` without the box: the optimum (`None` when not finite),
/// the evaluations and the stop.
fn unconstrained<M: ResidualModel>(
    model: &M,
    start: &[f64],
    config: &LmConfig,
) -> (Option<Vec<f64>>, usize, LmStop) {
    let solver = LevenbergMarquardt::new()
        .with_ftol(config.ftol)
        .with_xtol(config.xtol)
        .with_gtol(config.gtol)
        .with_patience(config.patience);
    let (done, report) = solver.minimize(Adapter {
        model,
        x: DVector::from_column_slice(start),
    });
    let optimum: Vec<f64> = done.x.iter().copied().collect();
    (
        optimum.iter().all(|v| v.is_finite()).then_some(optimum),
        report.number_of_evaluations,
        LmStop::from(&report.termination),
    )
}

/// `model` over some of its parameters, the others held at `full`'s values.
struct Restricted<'a, M: ResidualModel> {
    model: &'a M,
    full: Vec<f64>,
    free: Vec<usize>,
}

impl<M: ResidualModel> Restricted<'_, M> {
    fn expand(&self, x: &[f64]) -> Vec<f64> {
        let mut full = self.full.clone();
        for (v, &d) in x.iter().zip(&self.free) {
            full[d] = *v;
        }
        full
    }
}

impl<M: ResidualModel> ResidualModel for Restricted<'_, M> {
    fn residuals(&self, x: &[f64]) -> DVector<f64> {
        self.model.residuals(&self.expand(x))
    }

    fn jacobian(&self, x: &[f64]) -> DMatrix<f64> {
        let j = self.model.jacobian(&self.expand(x));
        j.select_columns(self.free.iter())
    }
}

/// [`refine`] that keeps refining on the box's faces: when the unconstrained
/// optimum leaves the box, the coordinates it crossed are held at their
/// bounds and LM runs again over the others (an active-set step, repeated
/// while it leaves the box and lowers the cost), so an optimum on the
/// boundary is found continuously instead of falling back to the start.
/// The batch fit uses it; the paper's per-leg estimate keeps [`refine`].
pub fn refine_in_box<M: ResidualModel>(
    model: &M,
    start: &[f64],
    lower: &[f64],
    upper: &[f64],
    config: &LmConfig,
) -> LmReport {
    let (free_optimum, evaluations, termination) = unconstrained(model, start, config);
    let start_cost = model.cost(start);
    let Some(free_optimum) = free_optimum else {
        return LmReport {
            estimate: start.to_vec(),
            cost: start_cost,
            evaluations,
            termination,
            box_check_applied: false,
        };
    };
    // Where LM went without the box, clamped onto it: the face it crossed.
    let mut x: Vec<f64> = free_optimum
        .iter()
        .enumerate()
        .map(|(d, v)| v.clamp(lower[d], upper[d]))
        .collect();
    let mut report = LmReport {
        estimate: x.clone(),
        cost: model.cost(&x),
        evaluations,
        termination,
        box_check_applied: x != free_optimum,
    };
    if !report.box_check_applied {
        return report;
    }
    let mut cost = report.cost;
    for _ in 0..start.len() {
        let free: Vec<usize> = (0..x.len())
            .filter(|&d| x[d] > lower[d] && x[d] < upper[d])
            .collect();
        if free.is_empty() || free.len() == x.len() {
            break;
        }
        let restricted = Restricted {
            model,
            full: x.clone(),
            free: free.clone(),
        };
        let sub_start: Vec<f64> = free.iter().map(|&d| x[d]).collect();
        let sub_lower: Vec<f64> = free.iter().map(|&d| lower[d]).collect();
        let sub_upper: Vec<f64> = free.iter().map(|&d| upper[d]).collect();
        let sub = refine(&restricted, &sub_start, &sub_lower, &sub_upper, config);
        report.evaluations += sub.evaluations;
        let candidate = restricted.expand(&sub.estimate);
        let candidate_cost = model.cost(&candidate);
        if candidate_cost >= cost {
            break;
        }
        x = candidate;
        cost = candidate_cost;
        report.termination = sub.termination;
        if !sub.box_check_applied {
            break;
        }
    }
    report.estimate = x;
    report.cost = cost;
    if start_cost < report.cost {
        // The start inside the box is better than anything on its faces.
        report.estimate = start.to_vec();
        report.cost = start_cost;
    }
    report
}

/// Central finite-difference Jacobian, for tests of the analytic ones.
pub fn numerical_jacobian<M: ResidualModel>(model: &M, x: &[f64], step: f64) -> DMatrix<f64> {
    let m = model.residuals(x).len();
    let mut j = DMatrix::zeros(m, x.len());
    for d in 0..x.len() {
        let mut plus = x.to_vec();
        let mut minus = x.to_vec();
        plus[d] += step;
        minus[d] -= step;
        let diff = (model.residuals(&plus) - model.residuals(&minus)) / (2.0 * step);
        j.set_column(d, &diff);
    }
    j
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every reason, with the text stored in sessions and exports.
    fn every_stop() -> Vec<(LmStop, &'static str)> {
        vec![
            (
                LmStop::Converged {
                    ftol: true,
                    xtol: false,
                },
                "Converged { ftol: true, xtol: false }",
            ),
            (
                LmStop::Converged {
                    ftol: false,
                    xtol: true,
                },
                "Converged { ftol: false, xtol: true }",
            ),
            (LmStop::ResidualsZero, "ResidualsZero"),
            (LmStop::Orthogonal, "Orthogonal"),
            (LmStop::LostPatience, "LostPatience"),
            (LmStop::NoParameters, "NoParameters"),
            (LmStop::NoResiduals, "NoResiduals"),
            (
                LmStop::NoImprovementPossible("ftol".into()),
                "NoImprovementPossible(\"ftol\")",
            ),
            (
                LmStop::Numerical("jacobian".into()),
                "Numerical(\"jacobian\")",
            ),
            (LmStop::User("residuals".into()), "User(\"residuals\")"),
            (
                LmStop::WrongDimensions("jacobian".into()),
                "WrongDimensions(\"jacobian\")",
            ),
        ]
    }

    #[test]
    fn stop_texts_are_fixed_and_read_back() {
        for (stop, text) in every_stop() {
            assert_eq!(stop.as_text(), text);
            assert_eq!(text.parse::<LmStop>(), Ok(stop.clone()), "{text}");
        }
        for bad in [
            "",
            "Converged",
            "Converged { ftol: yes, xtol: false }",
            "Other(\"x\")",
        ] {
            assert!(bad.parse::<LmStop>().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_crate_reasons_map_to_the_texts_sessions_always_stored() {
        // The stored texts were the crate's Debug output; the mapping keeps them.
        let reasons = [
            TerminationReason::Converged {
                ftol: true,
                xtol: false,
            },
            TerminationReason::Converged {
                ftol: false,
                xtol: true,
            },
            TerminationReason::ResidualsZero,
            TerminationReason::Orthogonal,
            TerminationReason::LostPatience,
            TerminationReason::NoParameters,
            TerminationReason::NoResiduals,
            TerminationReason::NoImprovementPossible("ftol"),
            TerminationReason::Numerical("jacobian"),
            TerminationReason::User("residuals"),
            TerminationReason::WrongDimensions("jacobian"),
        ];
        for (reason, (stop, text)) in reasons.iter().zip(every_stop()) {
            assert_eq!(LmStop::from(reason), stop);
            assert_eq!(LmStop::from(reason).as_text(), text);
            // In this crate version the texts are also its Debug output, which
            // is what sessions and exports stored before the enum existed.
            assert_eq!(format!("{reason:?}"), text);
        }
    }
}
