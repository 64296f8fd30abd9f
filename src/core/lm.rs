//! Levenberg–Marquardt refinement through the `levenberg-marquardt` crate
//! (a MINPACK port), with the box handled by a bounded start plus a box check.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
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
    /// The crate's termination reason, as text.
    pub termination: String,
    /// The unconstrained optimum left the box and was replaced (ALGORITHM.md §2).
    pub box_check_applied: bool,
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
    let solver = LevenbergMarquardt::new()
        .with_ftol(config.ftol)
        .with_xtol(config.xtol)
        .with_gtol(config.gtol)
        .with_patience(config.patience);
    let adapter = Adapter {
        model,
        x: DVector::from_column_slice(start),
    };
    let (done, report) = solver.minimize(adapter);
    let mut estimate: Vec<f64> = done.x.iter().copied().collect();
    if estimate.iter().any(|v| !v.is_finite()) {
        estimate = start.to_vec();
    }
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
        evaluations: report.number_of_evaluations,
        termination: format!("{:?}", report.termination),
        box_check_applied,
    }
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
