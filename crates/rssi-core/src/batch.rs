//! Maximum likelihood over every sample of a session (docs/METHOD.md §7), its
//! covariance, and the Cramér–Rao bound.
//!
//! `min_{θ,P} Σ_k (R_k − P + κ_k·log10 d_k(θ))²` with `P` profiled out:
//! `P*(θ) = mean_k(R_k + κ_k·log10 d_k)`, so the residual is the centred
//! `R + g(θ)`, `g_k = κ_k·log10 d_k`, and its exact Jacobian is the centred
//! `∂g/∂θ` (variable projection). At the optimum this equals LM on `(θ, P)`.

use std::collections::BTreeMap;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::bounded_log::{
    LOG10_OF_ROOT_ERROR_BOUND, half_squared_norm_bounds, log10_of_root, max_abs_log10_distance,
};
use super::channel::{MIN_DISTANCE_M, innovation_std, shadowing_correlation};
use super::cholesky::LowerCholesky;
use super::config::{
    BatchConfig, ChannelConfig, CorrelationPairs, GlobalStart, GridSearch, LmConfig, PsoConfig,
    RobustLoss, StructureEstimate,
};
use super::geometry::{
    Covariance, Point3, RegionOfInterest, Sample, chi_square_2d, chi_square_2d_probability,
};
use super::information::FisherInformation;
use super::leg::mirror_across_track;
use super::lm::{self, LmStop, ResidualModel};
use super::pso;
use super::rng::SeededRng;
use super::session::ELLIPSE_PROBABILITY;
use super::simd;

/// The profiled least-squares problem over all samples.
///
/// Parameters: the source coordinates, then (when the exponent is estimated)
/// a scale `s` of the path-loss exponent, `κ_k = s·κ(h_k)`. With
/// `a_k = R_k + s·κ_k·log10 d_k` (each sample's implied `P`), the residual is
/// `r = M a − u·P*` with `M = D·W` (`D`: square roots of IRLS weights, `W`:
/// the AR(1) whitening of spatially correlated shadowing), `u = M·1` and the
/// profiled `P* = uᵀMa/uᵀu`; the exact Jacobian is `(I − uuᵀ/uᵀu)·M·∂a/∂x`.
#[derive(Debug, Clone)]
pub struct ProfiledMlProblem {
    positions: Vec<Point3>,
    rssi_dbm: Vec<f64>,
    kappa_db: Vec<f64>,
    dims: usize,
    z_fixed_m: f64,
    /// For each sample, the previous observed sample and the correlation of
    /// their shadowing (`ρ = 0`: first observed, or censored); `None`: i.i.d.
    correlation: Option<Vec<(usize, f64)>>,
    /// Decorrelation distance the whitening was built with, m.
    decorrelation_m: Option<f64>,
    /// Share of the shadowing variance that is white (the "nugget"), 0–1:
    /// 0 is the pure AR(1) model; above 0 the residuals are whitened by the
    /// innovations of a Kalman filter of the correlated part seen in white
    /// noise, which never amplifies a difference by more than `1/√nugget`.
    nugget_fraction: f64,
    /// Per observed sample `(ρ, 1/√S, K)` of that filter (`None`: AR(1) or i.i.d.).
    innovations: Option<Vec<(f64, f64, f64)>>,
    /// Which pairs of samples the whitening links: each with the one before
    /// it along the flight, or every pair.
    pairs: CorrelationPairs,
    /// With [`CorrelationPairs::AllPairs`] and a structure: the lower
    /// Cholesky factor `L` of the samples' correlation matrix
    /// `τI + (1 − τ)exp(−d_ij/d_c)` (a censored sample correlated with
    /// none), and the whitening is `L⁻¹`. Shared between clones: it is
    /// n × n and never changes once built.
    pair_factor: Option<Arc<DMatrix<f64>>>,
    /// Samples at or below the sensor floor: they only say `R_k ≤ floor`,
    /// held as the hinge `(P − c_k)₊` with `c_k` the implied power of a
    /// reading at the floor (their `rssi_dbm` is the floor).
    censored: Vec<bool>,
    /// IRLS weights (all 1 for plain least squares).
    weights: Vec<f64>,
    /// Their square roots (the `D` of `M = D·W`), kept with them: the cost
    /// takes one per row at every evaluation.
    sqrt_weights: Vec<f64>,
    estimate_exponent: bool,
    /// Weight `w` of the Gaussian prior on the exponent scale, dB: one extra
    /// residual `w·(s − 1)` (`w = σ/prior_std`), so the fit is the MAP
    /// estimate under `s ~ N(1, prior_std²)`. `None`: no prior.
    exponent_prior_weight_db: Option<f64>,
    /// `u = M·1`, kept current by the setters of `M`.
    unit: DVector<f64>,
}

impl ProfiledMlProblem {
    pub fn new(samples: &[Sample], channel: &ChannelConfig, dims: usize, z_fixed_m: f64) -> Self {
        Self {
            positions: samples.iter().map(|s| s.position).collect(),
            rssi_dbm: samples.iter().map(|s| s.rssi_dbm).collect(),
            kappa_db: samples
                .iter()
                .map(|s| channel.kappa_db(s.position.z_m))
                .collect(),
            dims,
            z_fixed_m,
            correlation: None,
            decorrelation_m: None,
            nugget_fraction: 0.0,
            innovations: None,
            pairs: CorrelationPairs::FlightOrder,
            pair_factor: None,
            censored: vec![false; samples.len()],
            weights: vec![1.0; samples.len()],
            sqrt_weights: vec![1.0; samples.len()],
            estimate_exponent: false,
            exponent_prior_weight_db: None,
            unit: DVector::from_element(samples.len(), 1.0),
        }
    }

    /// Whiten for exponentially correlated shadowing (Gudmundson) along the
    /// flight: `ρ_k = exp(−‖p_k − p_j‖/d_c)`, `j` the previous observed
    /// (not censored) sample.
    pub fn with_decorrelation(mut self, decorrelation_m: Option<f64>) -> Self {
        self.decorrelation_m = decorrelation_m.filter(|d| *d > 0.0);
        self.nugget_fraction = 0.0;
        self.pairs = CorrelationPairs::FlightOrder;
        self.refresh_whitening();
        self
    }

    /// Whiten for shadowing of covariance `σ²(τ δ_ij + (1 − τ) exp(−d_ij/d_c))`
    /// along the flight: a white share `τ = nugget_fraction` (0–1) beside the
    /// exponentially correlated part. `τ = 0` is [`Self::with_decorrelation`].
    pub fn with_correlation(mut self, decorrelation_m: Option<f64>, nugget_fraction: f64) -> Self {
        self.decorrelation_m = decorrelation_m.filter(|d| *d > 0.0);
        self.nugget_fraction = nugget_fraction.clamp(0.0, 1.0);
        self.refresh_whitening();
        self
    }

    /// Whiten for an estimated shadowing `structure` over the sample pairs
    /// `pairs` names: along the flight ([`Self::with_correlation`]), or over
    /// every pair of observed samples by the Cholesky factor of their
    /// correlation (O(n³) once, O(n²) per evaluation), so that samples close
    /// in space but far apart in the flight (crossing legs, a spot hovered
    /// again) do not count as independent.
    pub fn with_structure(
        mut self,
        structure: ShadowingStructure,
        pairs: CorrelationPairs,
    ) -> Self {
        self.pairs = pairs;
        self.with_correlation(Some(structure.decorrelation_m), structure.nugget_fraction)
    }

    /// The white share of the shadowing variance the whitening assumes.
    pub fn nugget_fraction(&self) -> f64 {
        self.nugget_fraction
    }

    /// Treat readings at or below `floor_dbm` as censored (`None`: none are).
    pub fn with_sensor_floor(mut self, floor_dbm: Option<f64>) -> Self {
        if let Some(floor) = floor_dbm {
            for (r, c) in self.rssi_dbm.iter_mut().zip(self.censored.iter_mut()) {
                *c = *r <= floor;
                if *c {
                    *r = floor;
                }
            }
        }
        self.refresh_whitening();
        self
    }

    /// Number of censored samples.
    pub fn censored_count(&self) -> usize {
        self.censored.iter().filter(|c| **c).count()
    }

    fn refresh_whitening(&mut self) {
        self.correlation = self.decorrelation_m.map(|d| {
            let mut previous: Option<usize> = None;
            (0..self.positions.len())
                .map(|k| {
                    if self.censored[k] {
                        return (k, 0.0);
                    }
                    let link = match previous {
                        Some(j) => (
                            j,
                            shadowing_correlation(&self.positions[j], &self.positions[k], d),
                        ),
                        None => (k, 0.0),
                    };
                    previous = Some(k);
                    link
                })
                .collect()
        });
        let tau = self.nugget_fraction;
        self.innovations = match &self.correlation {
            Some(links) if tau > 0.0 => {
                // Scalar Kalman filter of the correlated part (variance 1 − τ)
                // observed in white noise (variance τ); the gains depend on the
                // positions only, so they are computed once.
                let mut posterior = 0.0;
                Some(
                    links
                        .iter()
                        .enumerate()
                        .map(|(k, &(_, rho))| {
                            if self.censored[k] {
                                return (0.0, 1.0, 0.0);
                            }
                            let prior = rho * rho * posterior + (1.0 - rho * rho) * (1.0 - tau);
                            let innovation = prior + tau;
                            let gain = prior / innovation;
                            posterior = (1.0 - gain) * prior;
                            (rho, 1.0 / innovation.sqrt(), gain)
                        })
                        .collect(),
                )
            }
            _ => None,
        };
        self.pair_factor = match (self.pairs, self.decorrelation_m) {
            (CorrelationPairs::AllPairs, Some(d)) if tau > 0.0 => self.correlation_factor(d, tau),
            _ => None,
        };
        self.unit = self.transform(DVector::from_element(self.positions.len(), 1.0));
    }

    /// The lower Cholesky factor of the samples' correlation matrix under
    /// decorrelation distance `d` and white share `tau` > 0 (positive
    /// definite: its least eigenvalue is at least `tau`, co-located samples
    /// included); `None` if the factorisation fails all the same.
    fn correlation_factor(&self, d: f64, tau: f64) -> Option<Arc<DMatrix<f64>>> {
        let n = self.positions.len();
        let mut factor = LowerCholesky::new();
        factor
            .factor(n, |i, j| {
                if i == j {
                    1.0
                } else if self.censored[i] || self.censored[j] {
                    0.0
                } else {
                    (1.0 - tau) * shadowing_correlation(&self.positions[i], &self.positions[j], d)
                }
            })
            .then(|| Arc::new(factor.into_matrix()))
    }

    /// Also estimate the path-loss exponent's scale `s` (the last parameter).
    pub fn with_exponent_estimation(mut self, on: bool) -> Self {
        self.estimate_exponent = on;
        self
    }

    /// A Gaussian prior `s ~ N(1, prior_std²)` on the exponent scale, for
    /// residuals of standard deviation `sigma_db` (`None`: no prior).
    pub fn with_exponent_prior(mut self, prior_std: Option<f64>, sigma_db: f64) -> Self {
        self.exponent_prior_weight_db = prior_std
            .filter(|p| *p > 0.0 && p.is_finite())
            .map(|p| sigma_db / p);
        self
    }

    /// The prior's residual row, when the exponent is estimated under one.
    fn prior_row(&self) -> Option<f64> {
        self.exponent_prior_weight_db
            .filter(|_| self.estimate_exponent)
    }

    pub fn set_weights(&mut self, weights: Vec<f64>) {
        debug_assert_eq!(weights.len(), self.positions.len());
        self.sqrt_weights = weights.iter().map(|w| w.sqrt()).collect();
        self.weights = weights;
        self.unit = self.transform(DVector::from_element(self.positions.len(), 1.0));
    }

    /// Number of parameters: the source coordinates (+ the exponent scale).
    pub fn parameters(&self) -> usize {
        self.dims + usize::from(self.estimate_exponent)
    }

    fn point(&self, x: &[f64]) -> Point3 {
        Point3::new(
            x[0],
            x[1],
            if self.dims > 2 { x[2] } else { self.z_fixed_m },
        )
    }

    fn exponent_scale(&self, x: &[f64]) -> f64 {
        if self.estimate_exponent {
            x[self.dims]
        } else {
            1.0
        }
    }

    /// `a_k = R_k + s·κ_k·log10 d_k(θ)`: each sample's implied `P`.
    fn implied_power(&self, x: &[f64]) -> DVector<f64> {
        let p = self.point(x);
        let s = self.exponent_scale(x);
        let mut implied = DVector::zeros(self.positions.len());
        self.log_distances_into(&p, 0, implied.as_mut_slice());
        for ((a, r), k) in implied.iter_mut().zip(&self.rssi_dbm).zip(&self.kappa_db) {
            *a = r + s * k * *a;
        }
        implied
    }

    /// `log10 d_k(p)` of samples `first..first + out.len()` into `out`, each
    /// distance floored at [`MIN_DISTANCE_M`]: all the distances first (the
    /// compiler packs their square roots), then their logarithms.
    fn log_distances_into(&self, p: &Point3, first: usize, out: &mut [f64]) {
        for (l, position) in out.iter_mut().zip(&self.positions[first..]) {
            *l = p.distance_m(position).max(MIN_DISTANCE_M);
        }
        for l in out.iter_mut() {
            *l = l.log10();
        }
    }

    /// `W·v`: the whitening of the observed samples (along the flight: the
    /// AR(1) or the nugget filter; over every pair: `L⁻¹`), identity for
    /// i.i.d. shadowing and for censored samples.
    fn whiten(&self, v: &mut DVector<f64>) {
        if let Some(factor) = &self.pair_factor {
            // `L` is the factor of a positive definite matrix: its diagonal
            // is positive, so the solve cannot fail.
            factor.solve_lower_triangular_mut(v);
            return;
        }
        if let Some(steps) = &self.innovations {
            let mut state = 0.0;
            for (k, &(rho, inverse_std, gain)) in steps.iter().enumerate() {
                if self.censored[k] {
                    continue;
                }
                let predicted = rho * state;
                let innovation = v[k] - predicted;
                state = predicted + gain * innovation;
                v[k] = innovation * inverse_std;
            }
            return;
        }
        if let Some(links) = &self.correlation {
            for k in (1..v.len()).rev() {
                let (j, rho) = links[k];
                if rho != 0.0 {
                    v[k] = (v[k] - rho * v[j]) / innovation_std(rho);
                }
            }
        }
    }

    /// [`Self::transform`] leaves every vector as it is, bit for bit: no
    /// whitening and unit weights (multiplying by 1 is exact).
    fn transform_is_identity(&self) -> bool {
        self.pair_factor.is_none()
            && self.innovations.is_none()
            && self.correlation.is_none()
            && self.sqrt_weights.iter().all(|w| *w == 1.0)
    }

    /// The profiled `P*` for transformed implied powers `ma`, and which rows
    /// enter the fit: every observed sample, and each censored one whose
    /// hinge is active (`P* > c_k`, i.e. the model predicts it above the
    /// floor). `P*` minimises the convex `Σ_obs (ma − P·u)² + Σ_cens (P·u − ma)₊²`,
    /// solved exactly by scanning the censored thresholds in order.
    fn profile(&self, ma: &DVector<f64>) -> (f64, Vec<bool>) {
        let u = &self.unit;
        let (mut num, mut den) = (0.0, 0.0);
        let mut thresholds: Vec<(f64, usize)> = Vec::new();
        for k in 0..ma.len() {
            if !self.censored[k] {
                num += u[k] * ma[k];
                den += u[k] * u[k];
            } else if u[k] > 0.0 {
                thresholds.push((ma[k] / u[k], k));
            }
        }
        let mut active: Vec<bool> = self.censored.iter().map(|c| !c).collect();
        if thresholds.is_empty() {
            return (num / den.max(f64::MIN_POSITIVE), active);
        }
        thresholds.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut p = thresholds[0].0;
        for m in 0..=thresholds.len() {
            if m > 0 {
                let k = thresholds[m - 1].1;
                num += u[k] * ma[k];
                den += u[k] * u[k];
                active[k] = true;
            }
            if den <= 0.0 {
                continue;
            }
            p = num / den;
            if thresholds.get(m).is_none_or(|t| p <= t.0) {
                break;
            }
        }
        (p, active)
    }

    /// `M·v = D·W·v`.
    fn transform(&self, mut v: DVector<f64>) -> DVector<f64> {
        self.whiten(&mut v);
        for (x, root) in v.iter_mut().zip(&self.sqrt_weights) {
            *x *= root;
        }
        v
    }

    fn unit_column(&self) -> &DVector<f64> {
        &self.unit
    }

    /// `M·a − P*·u` for implied powers `a`, the rows out of the fit zeroed:
    /// the residuals without the exponent prior's row.
    fn residuals_of_implied(&self, a: DVector<f64>) -> DVector<f64> {
        let u = self.unit_column();
        let ma = self.transform(a);
        let (p, active) = self.profile(&ma);
        let mut r = ma - u * p;
        zero_outside_fit(&mut r, &active);
        r
    }

    /// `r` with the exponent prior's row appended, when there is one.
    fn with_prior_row(&self, r: DVector<f64>, x: &[f64]) -> DVector<f64> {
        match self.prior_row() {
            Some(w) => {
                let n = r.len();
                r.insert_row(n, w * (self.exponent_scale(x) - 1.0))
            }
            None => r,
        }
    }

    /// The profiled power `P*(θ)`, dBm.
    pub fn power_dbm(&self, x: &[f64]) -> f64 {
        self.profile(&self.transform(self.implied_power(x))).0
    }

    /// Whitened residuals `W(a − P*·1)` without the IRLS weights, dB: the
    /// standardised innovations the robust loss and the outlier flags judge
    /// (0 for a censored sample the model puts below the floor).
    pub fn whitened_residuals(&self, x: &[f64]) -> DVector<f64> {
        let a = self.implied_power(x);
        let (p, active) = self.profile(&self.transform(a.clone()));
        let mut e = a.add_scalar(-p);
        self.whiten(&mut e);
        zero_outside_fit(&mut e, &active);
        e
    }

    /// The cost at `x` (the same bits as [`ResidualModel::cost`]), or `None`
    /// as soon as a prefix of the samples shows it above `bound`: the
    /// profiled cost of the first `m` rows of `M·a` is a lower bound of the
    /// whole cost (the other rows' terms are not negative, and a power
    /// profiled over fewer rows fits them at least as well), and row `k`
    /// depends on the samples up to `k` only (both whitenings run forward
    /// along the flight). The prefix is checked every [`PREFIX_CHECK_ROWS`]
    /// rows with a relative margin far above rounding, so `None` is a cost
    /// the full sum would put above `bound` too. With censored samples, or
    /// fewer than [`PREFIX_MIN_SAMPLES`], the cost is computed whole. The likelihood-region scan skips most of its
    /// points so, before most of their log-distances are taken.
    fn cost_unless_above(&self, x: &[f64], bound: f64) -> Option<f64> {
        let n = self.positions.len();
        if n < PREFIX_MIN_SAMPLES
            || self.censored.contains(&true)
            || self.pair_factor.is_some()
            || !bound.is_finite()
        {
            return Some(self.cost(x));
        }
        let p = self.point(x);
        let s = self.exponent_scale(x);
        let mut implied = Vec::with_capacity(n);
        let mut state = 0.0;
        let (mut vv, mut uv, mut uu) = (0.0, 0.0, 0.0);
        let mut log_distance = [0.0; PREFIX_CHECK_ROWS];
        for k in 0..n {
            if k % PREFIX_CHECK_ROWS == 0 {
                // The log-distances of the rows up to the next check.
                let rows = PREFIX_CHECK_ROWS.min(n - k);
                self.log_distances_into(&p, k, &mut log_distance[..rows]);
            }
            // As `implied_power` computes it, bit for bit.
            implied.push(
                self.rssi_dbm[k] + s * self.kappa_db[k] * log_distance[k % PREFIX_CHECK_ROWS],
            );
            // The bound's sums shift by the first implied power: the
            // profiled cost ignores a constant, and the sums stay small.
            let shifted = |j: usize| implied[j] - implied[0];
            let a = shifted(k);
            let whitened = match (&self.innovations, &self.correlation) {
                (Some(steps), _) => {
                    let (rho, inverse_std, gain) = steps[k];
                    let predicted = rho * state;
                    let innovation = a - predicted;
                    state = predicted + gain * innovation;
                    innovation * inverse_std
                }
                (None, Some(links)) => {
                    let (j, rho) = links[k];
                    if rho != 0.0 && j < k {
                        (a - rho * shifted(j)) / innovation_std(rho)
                    } else {
                        a
                    }
                }
                (None, None) => a,
            };
            let v = whitened * self.sqrt_weights[k];
            let u = self.unit[k];
            vv += v * v;
            uv += u * v;
            uu += u * u;
            if (k + 1) % PREFIX_CHECK_ROWS == 0 && k + 1 < n {
                let lower = 0.5 * (vv - uv * uv / uu.max(f64::MIN_POSITIVE));
                if lower.is_finite() && lower > bound + PREFIX_BOUND_MARGIN * (bound.abs() + vv) {
                    return None;
                }
            }
        }
        let r = self.with_prior_row(self.residuals_of_implied(DVector::from_vec(implied)), x);
        let c = 0.5 * r.norm_squared();
        Some(if c.is_finite() { c } else { f64::INFINITY })
    }

    /// Bounds on [`Self::cost_unless_above`] at `LANES` points, the other
    /// parameters (the exponent scale) those of `x`, from the bounded
    /// logarithm: `Above` when even the cost's lower bound over a prefix or
    /// the whole lies above `bound`, else `(lower, upper)` around the exact
    /// cost. `screen` must be this problem's, for `x`'s exponent scale.
    ///
    /// Each point's rows are a chain of dependent operations (the
    /// whitening's state), and interleaved points let the processor overlap
    /// the chains. The rows are shifted by each point's first implied power,
    /// as [`Self::cost_unless_above`] sums them; no censored sample and no
    /// factor over every pair (as [`RegionScreen::new`] requires), so each
    /// row's link is to the row before it.
    #[inline(always)]
    fn screened_costs_unless_above<const LANES: usize>(
        &self,
        points: [Point3; LANES],
        x: &[f64],
        bound: f64,
        screen: &RegionScreen,
    ) -> [ScreenedCost; LANES] {
        let n = self.positions.len();
        let s = self.exponent_scale(x);
        let min_squared = MIN_DISTANCE_M * MIN_DISTANCE_M;
        let check_prefix = n >= PREFIX_MIN_SAMPLES && bound.is_finite();
        let mut first = [0.0; LANES];
        let mut previous = [0.0; LANES];
        let mut state = [0.0; LANES];
        let (mut vv, mut uv, mut uu) = ([0.0; LANES], [0.0; LANES], 0.0);
        let mut above = [false; LANES];
        let mut log_distance = [[0.0; LANES]; PREFIX_CHECK_ROWS];
        for k in 0..n {
            if k % PREFIX_CHECK_ROWS == 0 {
                let rows = PREFIX_CHECK_ROWS.min(n - k);
                for (logs, position) in log_distance[..rows].iter_mut().zip(&self.positions[k..]) {
                    for (l, p) in logs.iter_mut().zip(&points) {
                        let (dx, dy, dz) = (
                            p.x_m - position.x_m,
                            p.y_m - position.y_m,
                            p.z_m - position.z_m,
                        );
                        *l = log10_of_root((dx * dx + dy * dy + dz * dz).max(min_squared));
                    }
                }
            }
            let logs = &log_distance[k % PREFIX_CHECK_ROWS];
            let slope = s * self.kappa_db[k];
            let (u, weight) = (self.unit[k], self.sqrt_weights[k]);
            // Each row's implied powers, shifted by the first row's.
            let rssi_dbm = self.rssi_dbm[k];
            let mut a = [0.0; LANES];
            for lane in 0..LANES {
                let implied = rssi_dbm + slope * logs[lane];
                if k == 0 {
                    first[lane] = implied;
                }
                a[lane] = implied - first[lane];
            }
            // Whitened, the same whitening in every lane.
            let mut whitened = a;
            match (&self.innovations, &self.correlation) {
                (Some(steps), _) => {
                    let (rho, inverse_std, gain) = steps[k];
                    for lane in 0..LANES {
                        let predicted = rho * state[lane];
                        let innovation = a[lane] - predicted;
                        state[lane] = predicted + gain * innovation;
                        whitened[lane] = innovation * inverse_std;
                    }
                }
                (None, Some(links)) => {
                    let (j, rho) = links[k];
                    debug_assert!(rho == 0.0 || j + 1 == k);
                    if rho != 0.0 && j < k {
                        let innovation = innovation_std(rho);
                        for lane in 0..LANES {
                            whitened[lane] = (a[lane] - rho * previous[lane]) / innovation;
                        }
                    }
                }
                (None, None) => {}
            }
            previous = a;
            for lane in 0..LANES {
                let v = whitened[lane] * weight;
                vv[lane] += v * v;
                uv[lane] += u * v;
            }
            uu += u * u;
            if check_prefix && (k + 1) % PREFIX_CHECK_ROWS == 0 && k + 1 < n {
                for lane in 0..LANES {
                    let cost = 0.5 * (vv[lane] - uv[lane] * uv[lane] / uu.max(f64::MIN_POSITIVE));
                    let lower = screen.lower_bound(cost, vv[lane], k + 1);
                    above[lane] |= lower.is_finite()
                        && lower > bound + PREFIX_BOUND_MARGIN * (bound.abs() + vv[lane]);
                }
                if above.iter().all(|a| *a) {
                    return [const { ScreenedCost::Above }; LANES];
                }
            }
        }
        let prior = self
            .prior_row()
            .map_or(0.0, |w| 0.5 * (w * (s - 1.0)).powi(2));
        std::array::from_fn(|lane| {
            if above[lane] {
                return ScreenedCost::Above;
            }
            let cost = 0.5 * (vv[lane] - uv[lane] * uv[lane] / uu.max(f64::MIN_POSITIVE));
            let (lower, upper) = screen.bounds(cost, vv[lane], n);
            let (lower, upper) = (lower + prior, upper + prior * (1.0 + 8.0 * f64::EPSILON));
            if lower.is_finite() && upper.is_finite() {
                ScreenedCost::Between(lower, upper)
            } else {
                ScreenedCost::Between(0.0, f64::INFINITY)
            }
        })
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }
}

impl ResidualModel for ProfiledMlProblem {
    fn residuals(&self, x: &[f64]) -> DVector<f64> {
        self.with_prior_row(self.residuals_of_implied(self.implied_power(x)), x)
    }

    fn jacobian(&self, x: &[f64]) -> DMatrix<f64> {
        let mut g = self.implied_jacobian(x);
        // Project onto the complement of u over the rows in the fit (all of
        // them without censoring: the centred Jacobian of variable projection).
        let censoring = self.censored.contains(&true);
        if !censoring && self.transform_is_identity() {
            self.project_plain_columns(&mut g);
        } else {
            self.project_columns(&mut g, x, censoring);
        }
        match self.prior_row() {
            Some(w) => {
                let rows = g.nrows();
                let mut with_prior = g.insert_row(rows, 0.0);
                with_prior[(rows, self.dims)] = w;
                with_prior
            }
            None => g,
        }
    }
}

impl ProfiledMlProblem {
    /// The Jacobian of the implied powers `a(x)` (the samples' rows, not
    /// transformed).
    fn implied_jacobian(&self, x: &[f64]) -> DMatrix<f64> {
        let p = self.point(x);
        let s = self.exponent_scale(x);
        let mut g = DMatrix::zeros(self.positions.len(), self.parameters());
        for (k, pos) in self.positions.iter().enumerate() {
            let d = p.distance_m(pos).max(MIN_DISTANCE_M);
            let scale = s * self.kappa_db[k] / std::f64::consts::LN_10 / (d * d);
            let delta = [p.x_m - pos.x_m, p.y_m - pos.y_m, p.z_m - pos.z_m];
            for c in 0..self.dims {
                g[(k, c)] = scale * delta[c];
            }
            if self.estimate_exponent {
                g[(k, self.dims)] = self.kappa_db[k] * d.log10();
            }
        }
        g
    }

    /// Each column `g` of the Jacobian of the implied powers at `x` as
    /// `P·M·g`: transformed, the rows out of the fit zeroed, and projected
    /// onto the complement of `u` over the rows in the fit.
    fn project_columns(&self, g: &mut DMatrix<f64>, x: &[f64], censoring: bool) {
        let n = self.positions.len();
        let active = if censoring {
            self.profile(&self.transform(self.implied_power(x))).1
        } else {
            vec![true; n]
        };
        let mut u = self.unit_column().clone();
        zero_outside_fit(&mut u, &active);
        let uu = u.norm_squared().max(f64::MIN_POSITIVE);
        for c in 0..g.ncols() {
            let mut mg = self.transform(g.column(c).into_owned());
            zero_outside_fit(&mut mg, &active);
            let projected = &mg - &u * (u.dot(&mg) / uu);
            g.set_column(c, &projected);
        }
    }

    /// [`Self::project_columns`] where the transform is the identity and
    /// every row is in the fit (the default i.i.d. fit without censoring),
    /// with the same bits: the transform and the zeroing change nothing
    /// there, so each column is projected in place, without the copies.
    fn project_plain_columns(&self, g: &mut DMatrix<f64>) {
        let u = self.unit_column();
        let uu = u.norm_squared().max(f64::MIN_POSITIVE);
        for mut column in g.column_iter_mut() {
            let along_u = u.dot(&column) / uu;
            for (entry, u_k) in column.iter_mut().zip(u.iter()) {
                *entry -= u_k * along_u;
            }
        }
    }
}

/// Zero the rows of `v` that are not in the fit (inactive censored samples).
fn zero_outside_fit(v: &mut DVector<f64>, active: &[bool]) {
    for (x, in_fit) in v.iter_mut().zip(active) {
        if !in_fit {
            *x = 0.0;
        }
    }
}

/// The jointly estimated path-loss exponent scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExponentEstimate {
    /// `s` of `κ = s·κ(h)`; 1 is the configured model.
    pub scale: f64,
    pub scale_std: f64,
}

/// A batch solve, reported in full.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchEstimate {
    pub estimate: Point3,
    /// The profiled lumped power `P*`, dBm.
    pub power_dbm: f64,
    /// `½ Σ r_k²` of the (whitened, weighted) residuals at the estimate, dB².
    pub cost: f64,
    /// Residual standard deviation `sqrt(Σr²/(n − p))`, dB (`None` without spare samples).
    pub residual_sigma_db: Option<f64>,
    /// σ of the reported covariance: the configured σ, or σ̂ when larger and
    /// `inflate_covariance` is on, dB.
    pub covariance_sigma_db: f64,
    /// `σ²(JᵀJ)⁻¹` of the source coordinates, m²; `None` when singular.
    pub covariance: Option<Covariance>,
    /// The exponent scale when it was estimated and the geometry supported it.
    pub exponent: Option<ExponentEstimate>,
    /// Exponent estimation was asked for but fell back to the configured value.
    pub exponent_fallback: bool,
    /// Indices (in session order) of samples whose standardised residual
    /// exceeds the outlier threshold.
    pub outliers: Vec<usize>,
    /// Samples at or below the sensor floor, fitted as censored.
    #[serde(default)]
    pub censored: usize,
    /// Decorrelation distance the residuals were whitened with, m (`None`: i.i.d.).
    #[serde(default)]
    pub decorrelation_m: Option<f64>,
    /// White share of the shadowing variance the whitening assumed (`None`: i.i.d.).
    #[serde(default)]
    pub nugget_fraction: Option<f64>,
    /// `decorrelation_m` was estimated from the residuals of an i.i.d. fit.
    #[serde(default)]
    pub decorrelation_estimated: bool,
    /// Decorrelation distance the information of these samples is reckoned
    /// with, m: the whitening's, or, for a fit not whitened, the estimated
    /// structure's under `batch.structured_information` (`None`: i.i.d.).
    /// The information planner aims by it.
    #[serde(default)]
    pub information_decorrelation_m: Option<f64>,
    /// White share of the shadowing variance of that structure (`None`: i.i.d.).
    #[serde(default)]
    pub information_nugget_fraction: Option<f64>,
    /// How well the residuals told that structure, when it was estimated
    /// from them by the correlogram (`batch.estimate_nugget`; `None`
    /// otherwise).
    #[serde(default)]
    pub information_structure_uncertainty: Option<StructureUncertainty>,
    /// Effective number of independent samples under the shadowing structure
    /// the covariance was widened with (`None`: none was estimated; the
    /// covariance is then the i.i.d. one).
    #[serde(default)]
    pub effective_samples: Option<f64>,
    /// How much `batch.structure_allowance` widened the covariance (the
    /// factor it was scaled by, at least 1; `None`: not applied).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub structure_allowance_factor: Option<f64>,
    /// The covariance before the allowances for model error (exponent
    /// uncertainty, likelihood region): the local curvature's, which the
    /// planner aims its legs with (`None` in estimates stored before it).
    #[serde(default)]
    pub curvature_covariance: Option<Covariance>,
    /// Readings left out of the fit as taken too far overhead
    /// (`batch.max_elevation_deg`, [`crate::overhead`]).
    #[serde(default)]
    pub overhead_excluded: usize,
    /// Plain spread `sqrt(Σe²/(n − p))` of the unweighted residuals at the
    /// estimate, dB (equal to `residual_sigma_db` for least squares).
    #[serde(default)]
    pub residual_spread_db: Option<f64>,
    /// Robust scale `1.4826·MAD` of those residuals, dB: the σ the robust
    /// loss and the outlier flags judge residuals on.
    #[serde(default)]
    pub robust_scale_db: Option<f64>,
    /// IRLS reweighting rounds of the chosen start (0 for least squares).
    pub irls_iterations: usize,
    /// LM starts tried.
    pub starts: usize,
    /// Cost evaluations of the global start plus LM evaluations.
    pub evaluations: usize,
    /// Why the last LM run of the chosen start stopped (`None` only in
    /// estimates stored before the reason was recorded).
    #[serde(default)]
    pub lm_termination: Option<LmStop>,
}

/// Everything the batch solver needs from a session's configuration.
#[derive(Debug, Clone, Copy)]
pub struct BatchSolverConfig<'a> {
    pub roi: &'a RegionOfInterest,
    pub channel: &'a ChannelConfig,
    pub batch: &'a BatchConfig,
    pub pso: &'a PsoConfig,
    pub lm: &'a LmConfig,
}

impl<'a> BatchSolverConfig<'a> {
    /// The batch solver settings of a session configuration.
    pub fn from_session(config: &'a super::config::SessionConfig) -> Self {
        Self {
            roi: &config.roi,
            channel: &config.channel,
            batch: &config.batch,
            pso: &config.pso,
            lm: &config.lm,
        }
    }
}

impl RobustLoss {
    /// IRLS weight of a standardised residual.
    pub fn weight(&self, z: f64) -> f64 {
        match *self {
            RobustLoss::LeastSquares => 1.0,
            RobustLoss::Huber { threshold } => {
                if z.abs() <= threshold {
                    1.0
                } else {
                    threshold / z.abs()
                }
            }
            RobustLoss::Cauchy { scale } => 1.0 / (1.0 + (z / scale).powi(2)),
        }
    }

    /// `ψ'(z)`, the derivative of the influence `ψ(z) = w(z)·z`.
    pub fn psi_derivative(&self, z: f64) -> f64 {
        match *self {
            RobustLoss::LeastSquares => 1.0,
            RobustLoss::Huber { threshold } => {
                if z.abs() <= threshold {
                    1.0
                } else {
                    0.0
                }
            }
            RobustLoss::Cauchy { scale } => {
                let u = (z / scale).powi(2);
                (1.0 - u) / (1.0 + u).powi(2)
            }
        }
    }

    /// The loss `ρ(z)` whose minimisation IRLS performs.
    pub fn rho(&self, z: f64) -> f64 {
        match *self {
            RobustLoss::LeastSquares => 0.5 * z * z,
            RobustLoss::Huber { threshold } => {
                if z.abs() <= threshold {
                    0.5 * z * z
                } else {
                    threshold * z.abs() - 0.5 * threshold * threshold
                }
            }
            RobustLoss::Cauchy { scale } => 0.5 * scale * scale * (1.0 + (z / scale).powi(2)).ln(),
        }
    }
}

/// The residuals' own scale: `1.4826·MAD` (σ for Gaussian data; the MAD
/// ignores up to half of the samples as outliers, so they never pass as
/// noise), at least [`MIN_ROBUST_SCALE_FRACTION`] of the configured σ so
/// noise-free data stay finite. The configured σ is a prior only: real
/// shadowing of 8–17 dB is judged on its own scale, not on 2 dB.
pub fn robust_scale_db(residuals: &[f64], sigma_db: f64) -> f64 {
    let mut v = residuals.to_vec();
    if v.is_empty() {
        return sigma_db;
    }
    v.sort_by(f64::total_cmp);
    let median = v[v.len() / 2];
    let mut dev: Vec<f64> = v.iter().map(|x| (x - median).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let mad = dev[dev.len() / 2];
    (MAD_TO_SIGMA * mad).max(MIN_ROBUST_SCALE_FRACTION * sigma_db)
}

/// `σ = 1.4826·MAD` for Gaussian data.
pub const MAD_TO_SIGMA: f64 = 1.4826;
/// Floor of the robust scale as a fraction of the configured σ.
pub const MIN_ROBUST_SCALE_FRACTION: f64 = 1e-3;

/// Change in IRLS weights below which reweighting stops.
const IRLS_WEIGHT_TOLERANCE: f64 = 1e-4;
/// Relative change of the robust scale below which reweighting stops.
const IRLS_SCALE_TOLERANCE: f64 = 1e-3;

/// One fitted start: the parameters, the problem with its final weights, the objective.
struct Fit {
    x: Vec<f64>,
    problem: ProfiledMlProblem,
    objective: f64,
    irls_iterations: usize,
    evaluations: usize,
    /// Why the last LM run of this start stopped.
    termination: LmStop,
    /// The robust scale of the last reweighting round, dB (the start's for least squares).
    scale_db: f64,
}

/// LM (and IRLS, for a robust loss) from one start.
fn fit_from(
    mut problem: ProfiledMlProblem,
    start: &[f64],
    lower: &[f64],
    upper: &[f64],
    config: &BatchSolverConfig<'_>,
    scale_db: f64,
) -> Fit {
    let loss = config.batch.loss;
    let sigma = config.channel.shadowing_sigma_db;
    let mut scale_db = scale_db;
    let mut r = lm::refine_in_box(&problem, start, lower, upper, config.lm);
    let mut evaluations = r.evaluations;
    let mut rounds = 0;
    if loss != RobustLoss::LeastSquares {
        for _ in 0..config.batch.irls_iterations {
            let e = problem.whitened_residuals(&r.estimate);
            // The scale follows the residuals round by round (outliers
            // pull the first fit, so its scale is too wide).
            let previous_scale_db = scale_db;
            scale_db = robust_scale_db(e.as_slice(), sigma);
            let weights: Vec<f64> = e.iter().map(|v| loss.weight(v / scale_db)).collect();
            let change = weights
                .iter()
                .zip(&problem.weights)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            // Weights can settle while the scale (and with it the fit) still
            // shrinks round by round: stop only when both have settled.
            let scale_settled =
                (scale_db - previous_scale_db).abs() <= IRLS_SCALE_TOLERANCE * previous_scale_db;
            if change < IRLS_WEIGHT_TOLERANCE && scale_settled {
                break;
            }
            problem.set_weights(weights);
            r = lm::refine_in_box(&problem, &r.estimate, lower, upper, config.lm);
            evaluations += r.evaluations;
            rounds += 1;
        }
    }
    let objective = match loss {
        RobustLoss::LeastSquares => r.cost,
        _ => problem
            .whitened_residuals(&r.estimate)
            .iter()
            .map(|v| loss.rho(v / scale_db))
            .sum(),
    };
    Fit {
        x: r.estimate,
        problem,
        objective,
        irls_iterations: rounds,
        evaluations,
        termination: r.termination,
        scale_db,
    }
}

/// The best fit over `starts` (each a point in the source coordinates; the
/// exponent scale, when estimated, starts at 1). With a robust loss, every
/// start first gets plain least squares; IRLS then runs from the
/// `robust_starts` least-squares solutions with the lowest robust objective
/// (IRLS from every start costs its rounds many times over and, measured on
/// the planning experiment, chose the same basin).
fn best_fit(
    problem: &ProfiledMlProblem,
    starts: &[Vec<f64>],
    config: &BatchSolverConfig<'_>,
) -> (Fit, usize) {
    let (mut lower, mut upper) = config.roi.bounds();
    if problem.parameters() > lower.len() {
        lower.push(config.batch.exponent_scale_min);
        upper.push(config.batch.exponent_scale_max);
    }
    let least_squares = BatchConfig {
        loss: RobustLoss::LeastSquares,
        ..*config.batch
    };
    let ls_config = BatchSolverConfig {
        batch: &least_squares,
        ..*config
    };
    let sigma = config.channel.shadowing_sigma_db;
    let mut evaluations = 0;
    let mut fits: Vec<Fit> = Vec::with_capacity(starts.len());
    for start in starts {
        if !fits.is_empty() && crate::cancel::cancelled() {
            break;
        }
        let mut x = start.clone();
        x.resize(problem.parameters(), 1.0);
        let fit = fit_from(problem.clone(), &x, &lower, &upper, &ls_config, sigma);
        evaluations += fit.evaluations;
        fits.push(fit);
    }
    let loss = config.batch.loss;
    let mut scale_db = sigma;
    if loss != RobustLoss::LeastSquares {
        // One scale for every start, from the residuals of the best
        // least-squares fit, so the robust objectives compare.
        if let Some(best) = fits
            .iter()
            .min_by(|a, b| a.objective.total_cmp(&b.objective))
        {
            scale_db = robust_scale_db(best.problem.whitened_residuals(&best.x).as_slice(), sigma);
        }
        let robust_objective = |fit: &Fit| {
            fit.problem
                .whitened_residuals(&fit.x)
                .iter()
                .map(|v| loss.rho(v / scale_db))
                .sum::<f64>()
        };
        let mut ranked: Vec<(f64, Fit)> = fits
            .into_iter()
            .map(|f| (robust_objective(&f), f))
            .collect();
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        fits = ranked
            .into_iter()
            .take(config.batch.robust_starts.max(1))
            .map(|(_, ls)| {
                let fit = fit_from(problem.clone(), &ls.x, &lower, &upper, config, scale_db);
                evaluations += fit.evaluations;
                fit
            })
            .collect();
    }
    if loss != RobustLoss::LeastSquares {
        // Objectives compare on one scale: the narrowest the fits reached.
        let common = fits
            .iter()
            .map(|f| f.scale_db)
            .fold(f64::INFINITY, f64::min);
        if common.is_finite() {
            for fit in &mut fits {
                fit.objective = fit
                    .problem
                    .whitened_residuals(&fit.x)
                    .iter()
                    .map(|v| loss.rho(v / common))
                    .sum();
            }
        }
    }
    let best = fits.into_iter().reduce(|best, fit| {
        if fit.objective < best.objective {
            fit
        } else {
            best
        }
    });
    let fit = best.unwrap_or_else(|| {
        let mut centre: Vec<f64> = config
            .roi
            .centre()
            .to_vector(config.roi.search_dims())
            .iter()
            .copied()
            .collect();
        centre.resize(problem.parameters(), 1.0);
        fit_from(problem.clone(), &centre, &lower, &upper, config, scale_db)
    });
    (fit, evaluations)
}

/// Solve the batch ML problem. `extra_starts` (e.g. the previous estimate)
/// get an LM run of their own beside the global start's.
pub fn estimate_batch(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    extra_starts: &[Point3],
    rng: &mut SeededRng,
) -> BatchEstimate {
    estimate_batch_with_cache(
        samples,
        config,
        extra_starts,
        rng,
        &mut GridCache::default(),
    )
}

/// [`estimate_batch`] keeping the global start's grid sums in `cache`, so
/// that a session re-solving a growing sample set pays only for its new
/// samples on the grid (same result as a fresh solve, bit for bit).
pub fn estimate_batch_with_cache(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    extra_starts: &[Point3],
    rng: &mut SeededRng,
    cache: &mut GridCache,
) -> BatchEstimate {
    let dims = config.roi.search_dims();
    let problem = ProfiledMlProblem::new(samples, config.channel, dims, config.roi.z_min_m)
        .with_sensor_floor(config.batch.sensor_floor_dbm)
        .with_decorrelation(config.batch.decorrelation_m);
    let (lower, upper) = config.roi.bounds();
    let coarse_to_fine = config.batch.global_start == GlobalStart::GridMultistart
        && config.batch.grid_search == GridSearch::CoarseToFine;
    let (mut starts, evaluations) = match config.batch.global_start {
        GlobalStart::GridMultistart if coarse_to_fine => grid_starts(
            samples,
            &config,
            cache,
            (config.batch.grid_points_per_axis as f64 * config.batch.coarse_grid_fraction).round()
                as usize,
            config.batch.coarse_multistarts,
        ),
        GlobalStart::GridMultistart => grid_starts(
            samples,
            &config,
            cache,
            config.batch.grid_points_per_axis,
            config.batch.multistarts,
        ),
        GlobalStart::Pso => {
            let r = pso::minimise(|x: &[f64]| problem.cost(x), &lower, &upper, config.pso, rng);
            (vec![r.best], r.evaluations)
        }
    };
    let as_start = |p: &Point3| start_at(&config, p);
    for s in extra_starts {
        starts.push(as_start(s));
        // The coarse search warm-starts from the previous estimate's mirror
        // image too: the ambiguity a flight along a line leaves open.
        if coarse_to_fine && let Some(image) = mirror_across_track(samples, s) {
            starts.push(as_start(&image));
        }
    }
    fit_from_starts(&problem, starts, evaluations, config)
}

/// A batch fit of `samples` from the given starts alone, without the
/// global search: the pooled fit beside a `progressive` session's fused
/// point, started from that point (and whatever else the caller knows).
/// Every step after the search (whitened refit, covariance and its
/// allowances, outliers) is the one of [`estimate_batch`].
pub fn estimate_batch_from_starts(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    starts: &[Point3],
) -> BatchEstimate {
    let dims = config.roi.search_dims();
    let problem = ProfiledMlProblem::new(samples, config.channel, dims, config.roi.z_min_m)
        .with_sensor_floor(config.batch.sensor_floor_dbm)
        .with_decorrelation(config.batch.decorrelation_m);
    let starts = starts.iter().map(|p| start_at(&config, p)).collect();
    fit_from_starts(&problem, starts, 0, config)
}

/// The parameter vector of an LM start at `p`, held inside the ROI.
fn start_at(config: &BatchSolverConfig<'_>, p: &Point3) -> Vec<f64> {
    let dims = config.roi.search_dims();
    config
        .roi
        .clamp(p)
        .to_vector(dims)
        .iter()
        .copied()
        .collect()
}

/// Everything of a batch solve after its starts are chosen.
fn fit_from_starts(
    problem: &ProfiledMlProblem,
    mut starts: Vec<Vec<f64>>,
    mut evaluations: usize,
    config: BatchSolverConfig<'_>,
) -> BatchEstimate {
    let dims = config.roi.search_dims();
    let sigma = config.channel.shadowing_sigma_db;
    let mut model = fit_model(problem, &starts, &config);
    evaluations += model.evaluations;
    let mut decorrelation_estimated = false;
    // The shadowing's structure, read off the i.i.d. fit's residuals: for
    // the whitened refit and the planner's information where the data
    // reject i.i.d. shadowing (`structure_min_likelihood_ratio`), for the
    // ellipse where they reject it at `covariance_structure_min_likelihood_ratio`
    // (the correlogram's structure serves both).
    let ((structure, structure_uncertainty), (ellipse_structure, ellipse_uncertainty)) = if config
        .batch
        .decorrelation_m
        .is_none()
        && (config.batch.estimate_decorrelation || config.batch.structured_covariance)
    {
        let unzip = |found: Option<(ShadowingStructure, StructureUncertainty)>| {
            found.map_or((None, None), |(st, u)| (Some(st), Some(u)))
        };
        let split = |found| {
            let pair = unzip(found);
            (pair, pair)
        };
        if config.batch.estimate_nugget {
            let (problem, x) = (&model.fit.problem, &model.fit.x);
            match config.batch.structure_estimate {
                StructureEstimate::Correlogram => {
                    split(estimate_shadowing_structure(problem, x, config.batch))
                }
                StructureEstimate::Likelihood => {
                    match likelihood_shadowing_structure(problem, x, config.batch) {
                        None => split(estimate_shadowing_structure(problem, x, config.batch)),
                        Some(found) => {
                            let at =
                                |min_ratio| unzip(LikelihoodStructure::at_least(found, min_ratio));
                            (
                                at(config.batch.structure_min_likelihood_ratio),
                                at(config.batch.covariance_structure_min_likelihood_ratio),
                            )
                        }
                    }
                }
            }
        } else {
            let lag_one = estimate_decorrelation_m(&model.fit.problem, &model.fit.x, config.batch)
                .map(|d| ShadowingStructure {
                    decorrelation_m: d,
                    nugget_fraction: colocated_nugget_fraction(
                        &model.fit.problem,
                        &model.fit.x,
                        config.batch,
                    )
                    .unwrap_or(config.batch.min_nugget_fraction),
                });
            ((lag_one, None), (lag_one, None))
        }
    } else {
        ((None, None), (None, None))
    };
    if config.batch.estimate_decorrelation
        && let Some(structure) = structure
    {
        let whitened = problem
            .clone()
            .with_structure(structure, config.batch.correlation_pairs);
        // The whitening can move the optimum to another basin: every
        // start again (warm-starting from the i.i.d. optimum and its
        // mirror image alone missed it in 3 % of the agreement test's solves).
        starts.push(model.fit.x[..dims].to_vec());
        model = fit_model(&whitened, &starts, &config);
        evaluations += model.evaluations;
        decorrelation_estimated = true;
    }
    let FittedModel {
        fit,
        exponent_std,
        exponent_fallback,
        ..
    } = model;
    let x = &fit.x;
    let n = fit.problem.len() - fit.problem.censored_count();
    let free = fit.problem.parameters() + 1;
    let cost = fit.problem.cost(x);
    let residual_sigma_db = (n > free).then(|| (2.0 * cost / (n - free) as f64).sqrt());
    // The unweighted residuals at the estimate: their plain spread (what a
    // robust fit's reweighted cost hides) and their robust scale.
    let plain = fit.problem.whitened_residuals(x);
    let residual_spread_db = (n > free).then(|| (plain.norm_squared() / (n - free) as f64).sqrt());
    let observed: Vec<f64> = plain
        .iter()
        .zip(&fit.problem.censored)
        .filter(|(_, c)| !**c)
        .map(|(e, _)| *e)
        .collect();
    let robust_scale = robust_scale_db(&observed, sigma);
    let loss = config.batch.loss;
    let (covariance_sigma_db, covariance) = if loss == RobustLoss::LeastSquares {
        let s = match (config.batch.inflate_covariance, residual_sigma_db) {
            (true, Some(s)) => sigma.max(s),
            _ => sigma,
        };
        (s, parameter_covariance(&fit.problem, x, s))
    } else {
        robust_covariance(&fit.problem, x, loss, robust_scale, sigma, config.batch)
    };
    let (mut covariance_sigma_db, mut covariance) = (covariance_sigma_db, covariance);
    let mut effective_samples = None;
    // The sandwich under the ellipse's structure, which the structure
    // allowance reads again.
    let mut ellipse_sandwich = None;
    if config.batch.structured_covariance
        && let Some(structure) = ellipse_structure
        && let Some((_, _, variance)) = iid_residuals(&fit.problem, x, config.batch)
    {
        // σ of the correlated model: the plain residuals' spread (dof
        // corrected), at least the configured σ; then widened for having
        // been estimated from the samples' effective number.
        let spread_db = (variance * n as f64 / (n.saturating_sub(free)).max(1) as f64).sqrt();
        let total_db = if config.batch.inflate_covariance {
            sigma.max(spread_db)
        } else {
            sigma
        };
        ellipse_sandwich = structured_sandwich(&fit.problem, x, structure);
        if let Some((c, n_eff)) = ellipse_sandwich
            .as_ref()
            .and_then(|s| s.covariance(total_db).map(|c| (c, s.effective_samples)))
        {
            let widened = c * estimated_scale_widening(n_eff - free as f64, ELLIPSE_PROBABILITY);
            let trace = |m: &DMatrix<f64>| (0..dims).map(|d| m[(d, d)]).sum::<f64>();
            if covariance
                .as_ref()
                .is_none_or(|old| trace(&widened) > trace(old))
            {
                covariance = Some(widened);
                covariance_sigma_db = total_db;
            }
            effective_samples = Some(n_eff);
        }
    }
    let curvature_covariance = covariance.as_ref().and_then(|c| horizontal_block(c, dims));
    // What the covariance allows for the noise (its structure, σ estimated),
    // before the exponent's bias: the likelihood's mass is tempered by it.
    let noise_covariance = config
        .batch
        .likelihood_mass_points_per_axis
        .and_then(|_| covariance.clone());
    // Model error: the exponent the fit assumed is itself uncertain.
    if let Some(std) = config.batch.exponent_uncertainty
        && exponent_std.is_none()
        && let Some(c) = covariance.as_mut()
        && let Some(g) = exponent_sensitivity(&fit.problem, x)
    {
        let mut block = c.view_mut((0, 0), (dims, dims));
        block += &g * g.transpose() * (std * std);
    }
    // An i.i.d. fit of correlated residuals has a cost too sharp for its
    // likelihood region: the region is read off the cost whitened with the
    // estimated structure instead (the whitened fit's own cost already is).
    let structured = |structure: Option<ShadowingStructure>| {
        (config.batch.structured_covariance
            && config.batch.structured_information
            && !decorrelation_estimated)
            .then_some(structure)
            .flatten()
            .map(|st| {
                fit.problem
                    .clone()
                    .with_structure(st, config.batch.correlation_pairs)
            })
    };
    let structured_region = structured(ellipse_structure);
    let region_problem = structured_region.as_ref().unwrap_or(&fit.problem);
    // Nonlinearity and other minima: widen until the ellipse holds every
    // point the likelihood cannot tell from the estimate, and most of the
    // likelihood's mass over the ROI.
    let (region_points, mass_points) = (
        config.batch.likelihood_region_points_per_axis,
        config.batch.likelihood_mass_points_per_axis,
    );
    if (region_points.is_some() || mass_points.is_some())
        && let Some(c) = covariance.as_mut()
        && let Some(naive) = parameter_covariance(region_problem, x, covariance_sigma_db)
    {
        let scan = |points| RegionScan {
            roi: config.roi,
            points,
            screened: true,
        };
        let region = region_points.map_or(1.0, |points| {
            likelihood_region_widening(
                region_problem,
                x,
                c,
                &naive,
                covariance_sigma_db,
                &scan(points),
            )
        });
        let mass = mass_points.map_or(1.0, |points| {
            let tempering = MassTempering {
                noise: noise_covariance.as_ref().unwrap_or(c),
                naive: &naive,
            };
            likelihood_mass_widening(
                region_problem,
                x,
                c,
                &tempering,
                covariance_sigma_db,
                &scan(points),
            )
        });
        *c *= region.max(mass);
    }
    // The structure was itself estimated: allow for a more correlated one.
    let mut allowance = None;
    if config.batch.structure_allowance
        && config.batch.structured_covariance
        && let (Some(structure), Some(uncertainty)) = (ellipse_structure, ellipse_uncertainty)
        && let Some(c) = covariance.as_mut()
    {
        let factor = allowance_factor_given(
            &fit.problem,
            x,
            structure,
            uncertainty,
            config.batch.min_nugget_fraction,
            ellipse_sandwich.as_ref(),
        );
        *c *= factor;
        allowance = Some(factor);
    }
    let covariance = covariance.and_then(|c| horizontal_block(&c, dims));
    // The structure the samples' information is reckoned with: the
    // whitening's, else the one the data reject i.i.d. shadowing for (the
    // region's, when it is the same).
    let information_problem = if structure == ellipse_structure {
        None
    } else {
        structured(structure)
    };
    let information = if fit.problem.decorrelation_m.is_some() {
        Some(&fit.problem)
    } else if structure == ellipse_structure {
        structured_region.as_ref()
    } else {
        information_problem.as_ref()
    }
    .filter(|p| p.decorrelation_m.is_some());
    // Judged on the data's own (robust) scale wherever it is wider than the
    // configured σ: 8–17 dB shadowing is not 60 % outliers at a 2 dB prior.
    let outlier_scale_db = robust_scale.max(sigma);
    let threshold = config.batch.outlier_threshold_sigma;
    let outliers = plain
        .iter()
        .enumerate()
        .filter(|(_, e)| (*e / outlier_scale_db).abs() > threshold)
        .map(|(k, _)| k)
        .collect();
    BatchEstimate {
        estimate: Point3::from_vector(&DVector::from_column_slice(&x[..dims]), config.roi.z_min_m),
        power_dbm: fit.problem.power_dbm(x),
        cost,
        residual_sigma_db,
        covariance_sigma_db,
        covariance,
        exponent: exponent_std.map(|sd| ExponentEstimate {
            scale: x[dims],
            scale_std: sd,
        }),
        exponent_fallback,
        outliers,
        censored: fit.problem.censored_count(),
        decorrelation_m: fit.problem.decorrelation_m,
        nugget_fraction: fit
            .problem
            .decorrelation_m
            .map(|_| fit.problem.nugget_fraction),
        decorrelation_estimated,
        information_decorrelation_m: information.and_then(|p| p.decorrelation_m),
        information_nugget_fraction: information.map(ProfiledMlProblem::nugget_fraction),
        information_structure_uncertainty: information.and(structure_uncertainty),
        effective_samples,
        structure_allowance_factor: allowance,
        curvature_covariance,
        overhead_excluded: 0,
        residual_spread_db,
        robust_scale_db: Some(robust_scale),
        irls_iterations: fit.irls_iterations,
        starts: starts.len(),
        evaluations,
        lm_termination: Some(fit.termination.clone()),
    }
}

/// The best fit of one problem, with the exponent when it is estimated.
struct FittedModel {
    fit: Fit,
    exponent_std: Option<f64>,
    exponent_fallback: bool,
    evaluations: usize,
}

/// The best fit from `starts`: with the exponent scale when asked and the
/// geometry supports it, else with the configured exponent.
fn fit_model(
    problem: &ProfiledMlProblem,
    starts: &[Vec<f64>],
    config: &BatchSolverConfig<'_>,
) -> FittedModel {
    let dims = problem.dims;
    let sigma = config.channel.shadowing_sigma_db;
    let mut evaluations = 0;
    let mut exponent_fallback = false;
    if config.batch.estimate_exponent
        && let Some(prior_std) = config.batch.exponent_prior_std
    {
        // MAP under s ~ N(1, prior_std²): weak geometry leaves s near 1,
        // informative geometry moves it; no fallback. The prior is weighed
        // against the residuals' own σ (the larger of the configured one
        // and a fixed-exponent fit's σ̂), so a noisy flight does not let
        // the data overrule it on nothing.
        let (fixed, ev) = best_fit(problem, starts, config);
        evaluations += ev;
        let n = fixed.problem.len() - fixed.problem.censored_count();
        let free = fixed.problem.parameters() + 1;
        let fixed_sigma_db = if n > free {
            (2.0 * fixed.problem.cost(&fixed.x) / (n - free) as f64).sqrt()
        } else {
            sigma
        };
        let scale_sigma_db = sigma.max(fixed_sigma_db);
        let with_s = problem
            .clone()
            .with_exponent_estimation(true)
            .with_exponent_prior(Some(prior_std), scale_sigma_db);
        let mut with_starts: Vec<Vec<f64>> = starts.to_vec();
        with_starts.push(fixed.x[..dims].to_vec());
        let (fit, ev) = best_fit(&with_s, &with_starts, config);
        evaluations += ev;
        let std = parameter_covariance(&fit.problem, &fit.x, scale_sigma_db)
            .map(|c| c[(dims, dims)].sqrt())
            .filter(|sd| sd.is_finite());
        return FittedModel {
            fit,
            exponent_std: std,
            exponent_fallback,
            evaluations,
        };
    }
    if config.batch.estimate_exponent {
        let with_s = problem.clone().with_exponent_estimation(true);
        let (fit, ev) = best_fit(&with_s, starts, config);
        evaluations += ev;
        let std = parameter_covariance(&fit.problem, &fit.x, sigma).map(|c| c[(dims, dims)].sqrt());
        match std {
            Some(sd) if sd.is_finite() && sd <= config.batch.exponent_max_std => {
                return FittedModel {
                    fit,
                    exponent_std: Some(sd),
                    exponent_fallback,
                    evaluations,
                };
            }
            _ => exponent_fallback = true,
        }
    }
    let (fit, ev) = best_fit(problem, starts, config);
    FittedModel {
        fit,
        exponent_std: None,
        exponent_fallback,
        evaluations: evaluations + ev,
    }
}

/// The shadowing's decorrelation distance from the residuals of `problem`
/// fitted at `x` (with its exponent scale when it was estimated, so that a
/// corrected exponent leaves no smooth residual behind): the correlation `ρ̂` of consecutive observed residuals at most
/// `decorrelation_max_lag_m` apart (bias-corrected), mapped through the exponential model,
/// `d̂ = −Δ̄/ln ρ̂` (`Δ̄` their mean spacing), clamped to the configured range.
/// `None` (i.i.d.) with fewer than `decorrelation_min_pairs` pairs, residuals
/// of RMS below `decorrelation_min_residual_db`, or `ρ̂ < decorrelation_min_correlation`.
pub fn estimate_decorrelation_m(
    problem: &ProfiledMlProblem,
    x: &[f64],
    config: &BatchConfig,
) -> Option<f64> {
    let e = problem
        .clone()
        .with_decorrelation(None)
        .whitened_residuals(x);
    let (mut sxy, mut sxx, mut syy, mut spacing_m, mut pairs) = (0.0, 0.0, 0.0, 0.0, 0usize);
    for k in 1..e.len() {
        if problem.censored[k] || problem.censored[k - 1] {
            continue;
        }
        let d = problem.positions[k].distance_m(&problem.positions[k - 1]);
        if d <= 0.0 || d > config.decorrelation_max_lag_m {
            continue;
        }
        sxy += e[k - 1] * e[k];
        sxx += e[k - 1] * e[k - 1];
        syy += e[k] * e[k];
        spacing_m += d;
        pairs += 1;
    }
    // Residuals at rounding level (a noise-free fit) show no shadowing.
    let negligible = config.decorrelation_min_residual_db.powi(2) * pairs as f64;
    if pairs < config.decorrelation_min_pairs || sxx <= negligible || syy <= negligible {
        return None;
    }
    // Lag-one correlation of a series whose mean was estimated is biased low
    // by about (1 + 3ρ)/n (Marriott & Pope 1954); undo that first.
    let raw = sxy / (sxx * syy).sqrt();
    let n = pairs as f64;
    let rho = (n * raw + 1.0) / (n - 3.0);
    if rho.is_nan() || rho < config.decorrelation_min_correlation {
        return None;
    }
    let (lo, hi) = config.decorrelation_range_m;
    let d = -(spacing_m / pairs as f64) / rho.min(MAX_ESTIMATED_CORRELATION).ln();
    d.is_finite().then(|| d.clamp(lo, hi))
}

/// `ρ̂` above this is taken as this (`ln ρ̂ → 0` would give an infinite distance).
const MAX_ESTIMATED_CORRELATION: f64 = 0.999;

/// The shadowing's spatial structure: decorrelation distance and white share.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShadowingStructure {
    pub decorrelation_m: f64,
    /// White ("nugget") share of the variance, `batch.min_nugget_fraction`–1.
    pub nugget_fraction: f64,
}

/// How well the samples tell their shadowing structure, from whichever
/// estimate made it: [`likelihood_shadowing_structure`] (profile intervals
/// of the restricted likelihood on its grid) or [`estimate_shadowing_structure`]
/// (the correlogram, under independence of the residual pairs). Both are
/// too narrow (tests/core_uncertainty.rs measures how much).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StructureUncertainty {
    /// Standard error of the white share: the likelihood's 95 % profile
    /// interval over 2 × 1.96, or the correlogram's `1/√Σ n_b f_b²`.
    pub nugget_fraction_std: f64,
    /// The decorrelation distances, m, of the 68 % profile interval: the
    /// likelihood's `2Δℓ ≤ 1`, or the correlogram's fits within one unit of
    /// weighted squared error of the estimate's (its ends at the ends of
    /// the candidate distances when the data do not bound it).
    pub decorrelation_interval_m: (f64, f64),
}

/// The i.i.d. residuals of `problem` at `x` (exponent scale included when
/// estimated), the observed (not censored) samples and their residual
/// variance, dB²: what the correlation estimates read. `None` with fewer
/// than 3 observed samples or residuals at rounding level (a noise-free fit).
fn iid_residuals(
    problem: &ProfiledMlProblem,
    x: &[f64],
    config: &BatchConfig,
) -> Option<(DVector<f64>, Vec<usize>, f64)> {
    let e = problem
        .clone()
        .with_decorrelation(None)
        .whitened_residuals(x);
    let observed: Vec<usize> = (0..e.len()).filter(|k| !problem.censored[*k]).collect();
    if observed.len() < 3 {
        return None;
    }
    let variance = residual_variance(&e, &observed, config)?;
    Some((e, observed, variance))
}

/// The mean square of `e` over the `observed` samples, dB², or `None` at
/// rounding level (RMS below `decorrelation_min_residual_db`: no shadowing
/// to read a structure from).
fn residual_variance(e: &DVector<f64>, observed: &[usize], config: &BatchConfig) -> Option<f64> {
    let variance = observed.iter().map(|k| e[*k] * e[*k]).sum::<f64>() / observed.len() as f64;
    (variance > config.decorrelation_min_residual_db.powi(2)).then_some(variance)
}

/// The white share of the shadowing told by readings repeated at one spot:
/// `1 − ρ̂₀`, `ρ̂₀` the correlation of the i.i.d. fit's residuals over
/// consecutive readings at most `colocated_within_m` apart (a hover; a spot
/// revisited later says as much about time as about space), at least
/// `min_nugget_fraction`. `None` with fewer than
/// `correlogram_min_bin_pairs` such pairs or negligible residuals.
pub fn colocated_nugget_fraction(
    problem: &ProfiledMlProblem,
    x: &[f64],
    config: &BatchConfig,
) -> Option<f64> {
    let (e, observed, variance) = iid_residuals(problem, x, config)?;
    let (mut product, mut pairs) = (0.0, 0usize);
    for w in observed.windows(2) {
        let (i, j) = (w[0], w[1]);
        if problem.positions[i].distance_m(&problem.positions[j]) <= config.colocated_within_m {
            product += e[i] * e[j];
            pairs += 1;
        }
    }
    if pairs < config.correlogram_min_bin_pairs.max(1) {
        return None;
    }
    let correlation = product / pairs as f64 / variance;
    Some((1.0 - correlation).clamp(config.min_nugget_fraction, 1.0))
}

/// Distance candidates of the correlogram fit, log-spaced over the range.
const CORRELOGRAM_DISTANCE_CANDIDATES: usize = 64;

/// The geostatistical model `ρ(d) = (1 − τ)·exp(−d/d_c)` fitted to the
/// residuals of `problem` at `x` (i.i.d. residuals, exponent scale included
/// when estimated, times the IRLS weights of a robust fit): the empirical
/// correlation of residual pairs at most `decorrelation_max_lag_m` apart
/// (within `correlogram_window_samples` of each other in flight order), in
/// `correlogram_bins` distance bins from 0
/// (co-located and repeated positions fall in the first), fitted by weighted
/// least squares (pair counts as weights; `1 − τ` in closed form for each
/// distance on a log grid). `None` (i.i.d.) when the data cannot tell: fewer
/// than `decorrelation_min_pairs` pairs, fewer than two bins of at least
/// `correlogram_min_bin_pairs` pairs (distance and nugget are then not
/// separable), negligible residuals, or a correlated share below
/// `decorrelation_min_correlation` or below `correlogram_min_share_z` of
/// its standard errors under independence. With the structure, how well the
/// correlogram tells it.
pub fn estimate_shadowing_structure(
    problem: &ProfiledMlProblem,
    x: &[f64],
    config: &BatchConfig,
) -> Option<(ShadowingStructure, StructureUncertainty)> {
    let (e, observed, _) = iid_residuals(problem, x, config)?;
    // A robust fit's influence-limited residuals `w_k·e_k` (`s·ψ(e/s)`): an
    // outlier it down-weights does not make its neighbours look correlated.
    // Least squares (every weight 1): the residuals themselves.
    let e = e.component_mul(&DVector::from_column_slice(&problem.weights));
    let variance = residual_variance(&e, &observed, config)?;
    let bins = config.correlogram_bins.max(1);
    let max_lag_m = config.decorrelation_max_lag_m;
    let width_m = max_lag_m / bins as f64;
    let mut products = vec![0.0; bins];
    let mut distances = vec![0.0; bins];
    let mut counts = vec![0usize; bins];
    let window = config.correlogram_window_samples.max(1);
    for (a, &i) in observed.iter().enumerate() {
        for &j in observed.iter().skip(a + 1).take(window) {
            let d = problem.positions[i].distance_m(&problem.positions[j]);
            if d > max_lag_m {
                continue;
            }
            let b = ((d / width_m) as usize).min(bins - 1);
            products[b] += e[i] * e[j];
            distances[b] += d;
            counts[b] += 1;
        }
    }
    let pairs: usize = counts.iter().sum();
    let usable: Vec<(f64, f64, f64)> = (0..bins)
        .filter(|b| counts[*b] >= config.correlogram_min_bin_pairs.max(1))
        .map(|b| {
            let n = counts[b] as f64;
            (distances[b] / n, products[b] / n / variance, n)
        })
        .collect();
    if pairs < config.decorrelation_min_pairs || usable.len() < 2 {
        return None;
    }

    let (lo, hi) = config.decorrelation_range_m;
    // (distance, share, weighted squared error, Σ n_b f_b²)
    let mut best: Option<(f64, f64, f64, f64)> = None;
    // Each candidate distance with its best fit's weighted squared error.
    let mut profile = Vec::with_capacity(CORRELOGRAM_DISTANCE_CANDIDATES);
    for step in 0..CORRELOGRAM_DISTANCE_CANDIDATES {
        let t = step as f64 / (CORRELOGRAM_DISTANCE_CANDIDATES - 1) as f64;
        let d_c = lo * (hi / lo).powf(t);
        let (mut num, mut den) = (0.0, 0.0);
        for &(d, _, n) in &usable {
            let f = (-d / d_c).exp();
            den += n * f * f;
        }
        for &(d, rho, n) in &usable {
            num += n * rho * (-d / d_c).exp();
        }
        let share = (num / den.max(f64::MIN_POSITIVE)).clamp(0.0, 1.0);
        let sse: f64 = usable
            .iter()
            .map(|&(d, rho, n)| n * (rho - share * (-d / d_c).exp()).powi(2))
            .sum();
        profile.push((d_c, sse));
        if best.is_none_or(|b| sse < b.2) {
            best = Some((d_c, share, sse, den));
        }
    }
    let (decorrelation_m, share, best_sse, den) = best?;
    // Under independence each pair's product is uncorrelated with every
    // other pair's, of variance ≈ 1 in units of the variance, so the share's
    // standard error is 1/√(Σ n_b f_b²): a share within
    // `correlogram_min_share_z` of them is one the data cannot tell from 0.
    let share_z = share * den.sqrt();
    if share.is_nan()
        || share < config.decorrelation_min_correlation
        || share_z < config.correlogram_min_share_z
    {
        return None;
    }
    // Each bin's mean correlation has variance ≈ 1/n_b under independence,
    // so the weighted squared error is a χ²: the distances within 1 of its
    // minimum, outward from the estimate, are its 68 % profile interval.
    let within = |(_, sse): &(f64, f64)| *sse <= best_sse + 1.0;
    let at = profile
        .iter()
        .position(|(d, _)| *d == decorrelation_m)
        .unwrap_or(0);
    let low = profile[..=at]
        .iter()
        .rev()
        .take_while(|p| within(p))
        .last()
        .map_or(decorrelation_m, |p| p.0);
    let high = profile[at..]
        .iter()
        .take_while(|p| within(p))
        .last()
        .map_or(decorrelation_m, |p| p.0);
    Some((
        ShadowingStructure {
            decorrelation_m,
            nugget_fraction: (1.0 - share).max(config.min_nugget_fraction),
        },
        StructureUncertainty {
            nugget_fraction_std: 1.0 / den.sqrt(),
            decorrelation_interval_m: (low, high),
        },
    ))
}

/// Candidate decorrelation distances of [`likelihood_shadowing_structure`],
/// log-spaced over the distances the samples can tell.
const LIKELIHOOD_DISTANCE_CANDIDATES: usize = 16;

/// χ²₁ quantiles of a profile interval: 68.3 % (one standard error) and 95 %.
const PROFILE_CHI_SQUARE_68: f64 = 1.0;
const PROFILE_CHI_SQUARE_95: f64 = 3.841;
/// The standard normal's 97.5 % quantile: a 95 % interval spans ±this many
/// standard errors.
const NORMAL_QUANTILE_975: f64 = 1.96;

/// Candidate white shares of [`likelihood_shadowing_structure`] besides 1
/// (i.i.d.): `min_nugget_fraction`, then tenths up to 0.9.
const LIKELIHOOD_NUGGET_TENTHS: usize = 9;

/// The shadowing structure `σ²(τ δ_ij + (1 − τ) exp(−d_ij/d_c))` that
/// maximises the restricted (REML) likelihood of the implied powers of
/// `problem` at `x` over every pair of observed samples, the power profiled
/// and the position linearised at `x` (`X = [1, ∂a/∂θ]`, `p` columns) by
/// generalised least squares, σ² in closed form:
/// `ℓ = −½[(m − p)·ln(q/(m − p)) + ln|R| + ln|XᵀR⁻¹X|]`, `q` the GLS
/// residuals' `R⁻¹` norm, on a grid of distances and white shares. Unlike
/// the correlogram it sees pairs at every distance, and the restricted
/// likelihood allows for what the fitted power and position absorb of the
/// field, which a correlogram of residuals reads as a shorter distance. The
/// best candidate comes with its likelihood ratio against the i.i.d. model
/// (`τ = 1`), which the caller tests; `Some(None)` when no candidate has a
/// finite likelihood; `None` (not tried) with more observed
/// samples than `structure_likelihood_max_samples` (a Cholesky factor per
/// candidate, O(m³); a long flight has pairs enough for the correlogram),
/// fewer than `decorrelation_min_pairs`, or negligible residuals.
/// The uncertainty: the distance's profile interval `2Δℓ ≤ 1` (68 %), and
/// as the white share's standard error its 95 % profile interval
/// (`2Δℓ ≤ 3.84`) over 2 × 1.96, at least half a grid step.
#[allow(
    clippy::option_option,
    reason = "not tried is not the same as no finite optimum"
)]
pub fn likelihood_shadowing_structure(
    problem: &ProfiledMlProblem,
    x: &[f64],
    config: &BatchConfig,
) -> Option<Option<LikelihoodStructure>> {
    let observed: Vec<usize> = (0..problem.len())
        .filter(|k| !problem.censored[*k])
        .collect();
    let m = observed.len();
    if m < config.decorrelation_min_pairs.max(4) || m > config.structure_likelihood_max_samples {
        return None;
    }
    let implied = problem.implied_power(x);
    let a = DVector::from_iterator(m, observed.iter().map(|&k| implied[k]));
    let centred = a.add_scalar(-a.mean());
    if centred.norm_squared() <= config.decorrelation_min_residual_db.powi(2) * m as f64 {
        return None;
    }
    // The mean model, linearised at the estimate: the power and the
    // implied power's derivatives in the source coordinates (what the fit
    // of the position absorbs of the field, a correlogram reads as a
    // shorter distance).
    let source = problem.point(x);
    let s = problem.exponent_scale(x);
    let dims = problem.dims;
    let mean_model = DMatrix::from_fn(m, 1 + dims, |i, c| {
        if c == 0 {
            return 1.0;
        }
        let position = &problem.positions[observed[i]];
        let d = source.distance_m(position).max(MIN_DISTANCE_M);
        let delta = [
            source.x_m - position.x_m,
            source.y_m - position.y_m,
            source.z_m - position.z_m,
        ];
        s * problem.kappa_db[observed[i]] / std::f64::consts::LN_10 / (d * d) * delta[c - 1]
    });
    let fixed = mean_model.ncols();
    if m <= fixed + 2 {
        return None;
    }
    let dof = (m - fixed) as f64;
    // `ℓ` for the whitened mean model `w` and observations `z`.
    let likelihood = |w: &DMatrix<f64>, z: &DVector<f64>, log_det: f64| -> Option<f64> {
        let normal = w.transpose() * w;
        let beta = normal.clone().cholesky()?.solve(&(w.transpose() * z));
        let q = (z - w * beta).norm_squared();
        let l = -0.5 * (dof * (q / dof).ln() + log_det + normal.determinant().ln());
        l.is_finite().then_some(l)
    };
    let iid = likelihood(&mean_model, &a, 0.0)?;
    let distance = DMatrix::from_fn(m, m, |i, j| {
        problem.positions[observed[i]].distance_m(&problem.positions[observed[j]])
    });
    // `ℓ` under `R = (1 − τ)·C + τ·I`, `C` the candidate's correlations
    // below the diagonal (column-major, as `factor`): factored and solved
    // with nalgebra's rounding (`cholesky`), in buffers kept over the grid.
    let mut factor = LowerCholesky::new();
    let mut whitened = Vec::with_capacity(m * (fixed + 1));
    let mut restricted = |correlated: &[f64], tau: f64| -> Option<f64> {
        let off_diagonal = 1.0 - tau;
        if !factor.factor(m, |i, j| {
            if i == j {
                1.0
            } else {
                correlated[i + j * m] * off_diagonal
            }
        }) {
            return None;
        }
        let log_det = factor.log_determinant();
        whitened.clear();
        whitened.extend_from_slice(mean_model.as_slice());
        whitened.extend_from_slice(a.as_slice());
        if !factor.solve_lower_in_place(&mut whitened) {
            return None;
        }
        let (w, z) = whitened.split_at(m * fixed);
        likelihood(
            &DMatrix::from_column_slice(m, fixed, w),
            &DVector::from_column_slice(z),
            log_det,
        )
    };
    // Candidate distances between half the closest spacing and twice the
    // widest (shorter ones look white, longer ones like a constant the
    // power absorbs), within `decorrelation_range_m`.
    let (closest, widest) = distance
        .iter()
        .filter(|d| **d > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(c, w), d| (c.min(*d), w.max(*d)));
    let (range_lo, range_hi) = config.decorrelation_range_m;
    let (lo, hi) = match (range_lo.max(0.5 * closest), range_hi.min(2.0 * widest)) {
        (lo, hi) if lo < hi => (lo, hi),
        _ => (range_lo, range_hi),
    };
    let distances: Vec<f64> = (0..LIKELIHOOD_DISTANCE_CANDIDATES)
        .map(|k| lo * (hi / lo).powf(k as f64 / (LIKELIHOOD_DISTANCE_CANDIDATES - 1) as f64))
        .collect();
    let nuggets: Vec<f64> = std::iter::once(config.min_nugget_fraction)
        .chain((1..=LIKELIHOOD_NUGGET_TENTHS).map(|k| k as f64 / 10.0))
        .filter(|t| *t < 1.0)
        .collect();
    // ℓ over the grid, rows the distances, columns the white shares.
    let mut surface = DMatrix::from_element(distances.len(), nuggets.len(), f64::NEG_INFINITY);
    let mut correlated = vec![0.0; m * m];
    for (i, d_c) in distances.iter().enumerate() {
        for col in 0..m {
            for row in col + 1..m {
                correlated[row + col * m] = (-distance[(row, col)] / d_c).exp();
            }
        }
        for (j, tau) in nuggets.iter().enumerate() {
            if let Some(l) = restricted(&correlated, *tau) {
                surface[(i, j)] = l;
            }
        }
    }
    let (best_i, best_j) = (0..surface.len())
        .map(|k| (k % distances.len(), k / distances.len()))
        .max_by(|p, q| surface[*p].total_cmp(&surface[*q]))?;
    let best = surface[(best_i, best_j)];
    if !best.is_finite() {
        return Some(None);
    }
    // The contiguous run of candidates around the best whose profile is
    // within `chi_square / 2` of the maximum.
    let interval = |profile: &[f64], at: usize, chi_square: f64| -> (usize, usize) {
        let within = |k: usize| 2.0 * (best - profile[k]) <= chi_square;
        let low = (0..at)
            .rev()
            .take_while(|k| within(*k))
            .last()
            .unwrap_or(at);
        let high = (at + 1..profile.len())
            .take_while(|k| within(*k))
            .last()
            .unwrap_or(at);
        (low, high)
    };
    let by_distance: Vec<f64> = (0..distances.len()).map(|i| surface.row(i).max()).collect();
    let by_nugget: Vec<f64> = (0..nuggets.len())
        .map(|j| surface.column(j).max())
        .collect();
    let (d_low, d_high) = interval(&by_distance, best_i, PROFILE_CHI_SQUARE_68);
    let (t_low, t_high) = interval(&by_nugget, best_j, PROFILE_CHI_SQUARE_95);
    let half_step = 0.5 / LIKELIHOOD_NUGGET_TENTHS as f64;
    Some(Some(LikelihoodStructure {
        structure: ShadowingStructure {
            decorrelation_m: distances[best_i],
            nugget_fraction: nuggets[best_j],
        },
        uncertainty: StructureUncertainty {
            nugget_fraction_std: ((nuggets[t_high] - nuggets[t_low]) / (2.0 * NORMAL_QUANTILE_975))
                .max(half_step),
            decorrelation_interval_m: (distances[d_low], distances[d_high]),
        },
        likelihood_ratio: 2.0 * (best - iid),
    }))
}

/// The restricted likelihood's best structure on its grid
/// ([`likelihood_shadowing_structure`]), its uncertainty, and twice its log
/// likelihood ratio against i.i.d. shadowing (what the thresholds
/// `structure_min_likelihood_ratio` and
/// `covariance_structure_min_likelihood_ratio` are compared with).
#[derive(Debug, Clone, Copy)]
pub struct LikelihoodStructure {
    pub structure: ShadowingStructure,
    pub uncertainty: StructureUncertainty,
    pub likelihood_ratio: f64,
}

impl LikelihoodStructure {
    /// The structure and its uncertainty when the ratio reaches `min_ratio`.
    fn at_least(
        found: Option<Self>,
        min_ratio: f64,
    ) -> Option<(ShadowingStructure, StructureUncertainty)> {
        found
            .filter(|f| f.likelihood_ratio >= min_ratio)
            .map(|f| (f.structure, f.uncertainty))
    }
}

/// Covariance of a robust (M-estimator) fit: Huber's sandwich
/// `s²·mean(ψ²)/mean(ψ')²·(J₀ᵀJ₀)⁻¹` on the unweighted whitened Jacobian
/// `J₀`, with `s` the residuals' robust scale and `z = e/s`, so that
/// down-weighting outliers never shrinks the ellipse below what the
/// residuals that remain support. With `inflate_covariance` off, `s` is the
/// configured σ. Returns the σ it used (`s·sqrt(mean(ψ²))/mean(ψ')`, dB) and the matrix.
fn robust_covariance(
    problem: &ProfiledMlProblem,
    x: &[f64],
    loss: RobustLoss,
    robust_scale_db: f64,
    sigma_db: f64,
    config: &BatchConfig,
) -> (f64, Option<DMatrix<f64>>) {
    let scale_db = if config.inflate_covariance {
        robust_scale_db.max(sigma_db)
    } else {
        sigma_db
    };
    let mut plain = problem.clone();
    plain.set_weights(vec![1.0; plain.len()]);
    let e = plain.whitened_residuals(x);
    let (mut psi2, mut dpsi, mut n) = (0.0, 0.0, 0usize);
    for (k, v) in e.iter().enumerate() {
        if problem.censored[k] {
            continue;
        }
        let z = v / scale_db;
        psi2 += (loss.weight(z) * z).powi(2);
        dpsi += loss.psi_derivative(z);
        n += 1;
    }
    if n == 0 || dpsi <= 0.0 {
        return (scale_db, None);
    }
    let (psi2, dpsi) = (psi2 / n as f64, dpsi / n as f64);
    let effective_db = scale_db * psi2.sqrt() / dpsi;
    (effective_db, parameter_covariance(&plain, x, effective_db))
}

/// How much wider the position covariance of `problem` fitted at `x` is
/// under a more correlated structure than `structure`, within what the
/// samples tell of it (`uncertainty`): the decorrelation distance at the
/// upper end of its 68 % interval and the white share 1.96 standard errors
/// lower (at least `min_nugget_fraction`). The largest generalised
/// eigenvalue of the two sandwich covariances' position blocks
/// (`batch.structure_allowance`), at least 1; 1 where either is singular.
pub fn structure_allowance_factor(
    problem: &ProfiledMlProblem,
    x: &[f64],
    structure: ShadowingStructure,
    uncertainty: StructureUncertainty,
    min_nugget_fraction: f64,
) -> f64 {
    allowance_factor_given(
        problem,
        x,
        structure,
        uncertainty,
        min_nugget_fraction,
        None,
    )
}

/// [`structure_allowance_factor`], given the sandwich under `structure`
/// when the caller has it already (the same factor, bit for bit).
fn allowance_factor_given(
    problem: &ProfiledMlProblem,
    x: &[f64],
    structure: ShadowingStructure,
    uncertainty: StructureUncertainty,
    min_nugget_fraction: f64,
    estimated_sandwich: Option<&Sandwich>,
) -> f64 {
    let wider = ShadowingStructure {
        decorrelation_m: uncertainty
            .decorrelation_interval_m
            .1
            .max(structure.decorrelation_m),
        nugget_fraction: (structure.nugget_fraction
            - NORMAL_QUANTILE_975 * uncertainty.nugget_fraction_std)
            .max(min_nugget_fraction),
    };
    let dims = problem.dims;
    // σ cancels in the ratio.
    let block = |sandwich: &Sandwich| {
        sandwich
            .covariance(1.0)
            .map(|c| c.view((0, 0), (dims, dims)).into_owned())
    };
    let estimated = match estimated_sandwich {
        Some(known) => block(known),
        None => structured_sandwich(problem, x, structure)
            .as_ref()
            .and_then(block),
    };
    let widened = structured_sandwich(problem, x, wider)
        .as_ref()
        .and_then(block);
    let (Some(estimated), Some(widened)) = (estimated, widened) else {
        return 1.0;
    };
    let Some(factor) = estimated.cholesky() else {
        return 1.0;
    };
    let Some(inverse) = factor.l().try_inverse() else {
        return 1.0;
    };
    let relative = &inverse * widened * inverse.transpose();
    let largest = relative
        .symmetric_eigenvalues()
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    if largest.is_finite() {
        largest.max(1.0)
    } else {
        1.0
    }
}

/// Covariance of the parameters of `problem` fitted at `x` when the
/// shadowing is spatially correlated, `Σ = σ²[τ·I + (1 − τ)·exp(−d_ij/L)]`
/// (`structure` gives `L` and `τ`, over every pair of observed samples, not
/// only consecutive ones): the sandwich `(JᵀJ)⁻¹ Jᵀ M Σ Mᵀ J (JᵀJ)⁻¹`, `M`
/// the fit's own whitening and weighting, `J` its projected Jacobian. This is
/// the covariance of the fit actually made, whichever whitening it used (for
/// an i.i.d. fit of correlated data it is the one that tells the truth; for
/// a fit whitened with the same structure it is about `σ²(JᵀJ)⁻¹`).
///
/// Also returns the effective number of independent samples
/// `n_eff = n²/Σ_ij ρ_ij²` (`ρ` the correlation of the observed samples),
/// the degrees of freedom σ was estimated with.
pub fn structured_covariance(
    problem: &ProfiledMlProblem,
    x: &[f64],
    structure: ShadowingStructure,
    sigma_db: f64,
) -> Option<(DMatrix<f64>, f64)> {
    let sandwich = structured_sandwich(problem, x, structure)?;
    Some((sandwich.covariance(sigma_db)?, sandwich.effective_samples))
}

/// The parts of [`structured_covariance`] that do not depend on σ, so that
/// one sandwich serves every σ (the reported covariance's and the structure
/// allowance's, which is reckoned at σ = 1): `Σ` is σ² times the
/// correlation, and σ² multiplies the meat alone.
#[derive(Debug, Clone)]
pub struct Sandwich {
    /// `(JᵀJ)⁻¹`.
    bread: DMatrix<f64>,
    /// `Jᵀ M R Mᵀ J`, `R` the correlation of the samples: the meat at σ = 1.
    meat_per_variance: DMatrix<f64>,
    /// The exponent prior's row's part of the meat at σ = 1, when there is one.
    prior_per_variance: Option<DMatrix<f64>>,
    /// `n_eff = n²/Σ_ij ρ_ij²`.
    pub effective_samples: f64,
}

impl Sandwich {
    /// The sandwich covariance at σ = `sigma_db`; `None` when not finite.
    pub fn covariance(&self, sigma_db: f64) -> Option<DMatrix<f64>> {
        let variance = sigma_db * sigma_db;
        let mut meat = &self.meat_per_variance * variance;
        if let Some(prior) = &self.prior_per_variance {
            meat += prior * variance;
        }
        let cov = &self.bread * meat * &self.bread;
        cov.iter().all(|v| v.is_finite()).then_some(cov)
    }
}

/// The σ-free parts of [`structured_covariance`]; `None` when no sample is
/// observed or `JᵀJ` is singular.
pub fn structured_sandwich(
    problem: &ProfiledMlProblem,
    x: &[f64],
    structure: ShadowingStructure,
) -> Option<Sandwich> {
    let n = problem.len();
    let tau = structure.nugget_fraction.clamp(0.0, 1.0);
    let observed = problem.censored.iter().filter(|c| !**c).count();
    if observed == 0 {
        return None;
    }
    // ρ_ij of the observed samples (a censored one is correlated with none),
    // each pair's exponential taken once: the distance, so the correlation,
    // is the same bit for bit either way round.
    let mut x_matrix = DMatrix::zeros(n, n);
    for c in 0..n {
        x_matrix[(c, c)] = 1.0;
        for i in (c + 1)..n {
            let rho = if problem.censored[i] || problem.censored[c] {
                0.0
            } else {
                (1.0 - tau)
                    * shadowing_correlation(
                        &problem.positions[c],
                        &problem.positions[i],
                        structure.decorrelation_m,
                    )
            };
            x_matrix[(i, c)] = rho;
            x_matrix[(c, i)] = rho;
        }
    }
    // X = M·Σ (column c: M applied to Σ's column c, in place); then
    // M·Σ·Mᵀ·J = M·Xᵀ·J, accumulated a column of M·Xᵀ at a time (Σ
    // symmetric), so neither M·Σ·Mᵀ nor a second n × n matrix is held.
    // Where M is the identity (an i.i.d. unweighted fit), X = Σ and the
    // column of M·Xᵀ is Σ's own column: the same values, not copied.
    let identity = problem.transform_is_identity();
    let mut squares = 0.0;
    for c in 0..n {
        let column = x_matrix.column(c);
        if !problem.censored[c] {
            squares += column
                .iter()
                .zip(&problem.censored)
                .filter(|(_, censored)| !**censored)
                .map(|(r, _)| r * r)
                .sum::<f64>();
        }
        if !identity {
            let transformed = problem.transform(column.into_owned());
            x_matrix.set_column(c, &transformed);
        }
    }
    let j = problem.jacobian(x);
    let samples = j.rows(0, n);
    let samples_by_column = samples.transpose();
    let mut right = DMatrix::zeros(n, samples.ncols());
    for c in 0..n {
        if identity {
            right.ger(1.0, &x_matrix.column(c), &samples_by_column.column(c), 1.0);
        } else {
            let column = problem.transform(x_matrix.row(c).transpose());
            right.ger(1.0, &column, &samples_by_column.column(c), 1.0);
        }
    }
    let bread = (j.transpose() * &j).try_inverse()?;
    let meat_per_variance = samples.transpose() * right;
    // The exponent prior's row: an independent residual of variance σ².
    let prior_per_variance = (j.nrows() > n).then(|| {
        let prior = j.rows(n, j.nrows() - n);
        prior.transpose() * prior
    });
    Some(Sandwich {
        bread,
        meat_per_variance,
        prior_per_variance,
        effective_samples: (observed * observed) as f64 / squares,
    })
}

/// The source coordinates' block of a parameter covariance, when finite
/// and positive on the diagonal.
fn horizontal_block(c: &DMatrix<f64>, dims: usize) -> Option<Covariance> {
    let block = c.view((0, 0), (dims, dims)).into_owned();
    let cov = Covariance::from_matrix(&block);
    (cov.is_finite() && (0..dims).all(|d| block[(d, d)] > 0.0)).then_some(cov)
}

/// `∂θ̂/∂s`: how far the fitted source of `problem` at `x` (fixed exponent)
/// moves per unit of the exponent's scale `s`, m, from the linearised
/// normal equations `−(J_θᵀJ_θ)⁻¹J_θᵀJ_s` at `s = 1`. `None` when singular.
pub fn exponent_sensitivity(problem: &ProfiledMlProblem, x: &[f64]) -> Option<DVector<f64>> {
    let dims = problem.dims;
    let with_scale = problem.clone().with_exponent_estimation(true);
    let mut at = x[..dims].to_vec();
    at.push(1.0);
    let j = with_scale.jacobian(&at);
    let position = j.columns(0, dims);
    let scale = j.column(dims);
    let normal = (position.transpose() * position).try_inverse()?;
    let g = -(normal * (position.transpose() * scale));
    g.iter().all(|v| v.is_finite()).then_some(g)
}

/// Rows between the checks of [`ProfiledMlProblem::cost_unless_above`].
const PREFIX_CHECK_ROWS: usize = 8;

/// Samples below which that bound is not tried: a short flight's scan
/// saves less than the bound's sums cost (measured: an 11- and a 33-sample
/// fresh solve 8–9 % slower with it, a 330-sample one 16 % faster).
const PREFIX_MIN_SAMPLES: usize = 64;

/// Relative margin of that bound, in units of the cost and the sums it is
/// made of: many orders above their rounding, far below any cost difference
/// the likelihood region resolves.
const PREFIX_BOUND_MARGIN: f64 = 1e-9;

/// The likelihood-region scan's grid: `points × points` over the ROI, and
/// whether the screen ([`RegionScreen`]) decides the points it can (the
/// same verdicts as the exact cost; `false` only to test that).
struct RegionScan<'a> {
    roi: &'a RegionOfInterest,
    points: usize,
    screened: bool,
}

/// Points the likelihood-region and likelihood-mass scans' screen takes at
/// a time.
const SCAN_LANES: usize = 8;

/// Points per ring of the likelihood-region scan (`likelihood_region_widening`).
const SCAN_RING_POINTS: usize = 64;

/// What the screened scan knows of a point's cost.
enum ScreenedCost {
    /// Above the bound, for certain.
    Above,
    /// Between these bounds.
    Between(f64, f64),
}

/// The bounds of the likelihood-region scan's screen, fixed by the problem.
///
/// The exact and the screened cost are both `½‖P·v‖²` (plus the exponent
/// prior's row, the same for both) with `P` the projection off `u = M·1`,
/// and the shift by the first implied power lies along `u`, so over any
/// prefix of the rows their square roots differ by at most the norm of
/// the rows' differences. Each row's difference is bounded by carrying the
/// implied powers' bound (the logarithm's bound times `|s·κ_k|`, plus the
/// rounding of each path) through the whitening with absolute values,
/// together with a bound on the rows' size for the rounding of the sums.
/// Every term is doubled.
struct RegionScreen {
    /// `Σ_{j≤k}` of the squared bound on row `j`'s difference, by row.
    prefix_error_sq: Vec<f64>,
    /// `Σ_{j≤k}` of the squared bound on row `j`'s size, by row.
    prefix_size_sq: Vec<f64>,
}

impl RegionScreen {
    /// The screen of `problem` at exponent scale `s` for points in `roi`;
    /// `None` where the scan's prefix rule does not apply (censored
    /// samples, a factor over every pair).
    fn new(problem: &ProfiledMlProblem, roi: &RegionOfInterest, s: f64) -> Option<Self> {
        if problem.censored.contains(&true) || problem.pair_factor.is_some() || !s.is_finite() {
            return None;
        }
        let (lower, upper) = roi.bounds();
        let rounding = 8.0 * f64::EPSILON;
        // Each row's implied-power error and size, dB.
        let rows: Vec<(f64, f64)> = problem
            .positions
            .iter()
            .zip(problem.rssi_dbm.iter().zip(&problem.kappa_db))
            .map(|(p, (r, k))| {
                let max_abs_log =
                    max_abs_log10_distance(p, &lower, &upper, problem.z_fixed_m, MIN_DISTANCE_M);
                let slope = (s * k).abs();
                let size = r.abs() + slope * max_abs_log;
                (slope * LOG10_OF_ROOT_ERROR_BOUND + rounding * size, size)
            })
            .collect();
        // The shifted rows are at most twice the largest size.
        let shifted_size = 2.0 * rows.iter().map(|r| r.1).fold(0.0, f64::max);
        let (mut state_error, mut state_size) = (0.0f64, 0.0f64);
        let mut prefix_error_sq = Vec::with_capacity(rows.len());
        let mut prefix_size_sq = Vec::with_capacity(rows.len());
        let (mut error_sq, mut size_sq) = (0.0, 0.0);
        for (k, (offset_error, _)) in rows.iter().enumerate() {
            let (error, size) = match (&problem.innovations, &problem.correlation) {
                (Some(steps), _) => {
                    let (rho, inverse_std, gain) = steps[k];
                    let innovation_size = shifted_size + rho.abs() * state_size;
                    let innovation_error =
                        offset_error + rho.abs() * state_error + rounding * innovation_size;
                    state_size = rho.abs() * state_size + gain.abs() * innovation_size;
                    state_error = rho.abs() * state_error
                        + gain.abs() * innovation_error
                        + rounding * state_size;
                    (
                        innovation_error * inverse_std.abs(),
                        innovation_size * inverse_std.abs(),
                    )
                }
                (None, Some(links)) => {
                    let (j, rho) = links[k];
                    if rho != 0.0 && j < k {
                        let scale = 1.0 / innovation_std(rho);
                        let size = shifted_size * (1.0 + rho.abs());
                        (
                            (offset_error + rho.abs() * rows[j].0 + rounding * size) * scale,
                            size * scale,
                        )
                    } else {
                        (offset_error + rounding * shifted_size, shifted_size)
                    }
                }
                (None, None) => (offset_error + rounding * shifted_size, shifted_size),
            };
            let weight = problem.sqrt_weights[k].abs();
            let row_error = 2.0 * (error + rounding * size) * weight;
            error_sq += row_error * row_error;
            size_sq += (size * weight).powi(2);
            prefix_error_sq.push(error_sq);
            prefix_size_sq.push(size_sq);
        }
        Some(Self {
            prefix_error_sq,
            prefix_size_sq,
        })
    }

    /// A lower bound on the exact cost of the whole flight, from the
    /// screened cost `cost` of its first `rows` rows (sums `Σv² = vv`).
    fn lower_bound(&self, cost: f64, vv: f64, rows: usize) -> f64 {
        self.bounds_over(cost, vv, rows).0 - self.sums_rounding(self.rows(), 0.0)
    }

    /// `(lower, upper)` on the exact cost from the screened cost `cost` of
    /// the first `rows` rows (`Σv² = vv`).
    fn bounds(&self, cost: f64, vv: f64, rows: usize) -> (f64, f64) {
        let (lower, upper) = self.bounds_over(cost, vv, rows);
        let exact = self.sums_rounding(rows, 0.0);
        (lower - exact, upper + exact)
    }

    fn rows(&self) -> usize {
        self.prefix_error_sq.len()
    }

    /// The rounding of a cost's sums over `rows` rows: on the exact rows'
    /// sizes, and on the screened ones' `Σv² = screened_vv`.
    fn sums_rounding(&self, rows: usize, screened_vv: f64) -> f64 {
        let size_sq = rows
            .checked_sub(1)
            .and_then(|k| self.prefix_size_sq.get(k))
            .copied()
            .unwrap_or(0.0);
        16.0 * (rows as f64 + 2.0) * f64::EPSILON * (size_sq + screened_vv + 1.0)
    }

    /// Bounds on the exact *mathematical* cost of the first `rows` rows
    /// from their screened cost (its own rounding allowed for).
    fn bounds_over(&self, cost: f64, vv: f64, rows: usize) -> (f64, f64) {
        let error = rows
            .checked_sub(1)
            .and_then(|k| self.prefix_error_sq.get(k))
            .map_or(f64::INFINITY, |e| e.sqrt());
        half_squared_norm_bounds(cost, self.sums_rounding(rows, vv.max(0.0)), error)
    }
}

/// The factor (≥ 1) by which the covariance `c` of the fit of `problem` at
/// `x` must grow for its 95 % ellipse to hold the likelihood-ratio region:
/// every point `p` of a `points × points` grid over the ROI (horizontal; the
/// other parameters at their fitted values) with
/// `cost(p) − cost(x) ≤ ½·σ²·χ²₂(0.95)·f`, `σ` the covariance's σ and
/// `f = tr c / tr naive` how much `c` already exceeds the naive
/// `σ²(JᵀJ)⁻¹` (correlation, estimated σ, exponent error). For a cost that
/// is quadratic over the region this is 1 (up to the grid's step); a second
/// minimum nearly as good, or a long curved valley, widens the ellipse to
/// cover it, as a covariance from the curvature at one point cannot.
/// `problem` may be whitened where the fit was not: `cost(x)` is then above
/// that cost's minimum, so the region holds every point the same threshold
/// above that minimum would, the whitened optimum among them, and more.
/// The points are screened first ([`RegionScreen`], `scan.screened`): the
/// exact cost is taken only where the screen's bounds straddle the
/// threshold, so the factor is the exact scan's, bit for bit.
fn likelihood_region_widening(
    problem: &ProfiledMlProblem,
    x: &[f64],
    c: &DMatrix<f64>,
    naive: &DMatrix<f64>,
    sigma_db: f64,
    scan: &RegionScan<'_>,
) -> f64 {
    let (roi, points) = (scan.roi, scan.points);
    let chi_square = chi_square_2d(ELLIPSE_PROBABILITY);
    let h = c.view((0, 0), (2, 2)).into_owned();
    let naive_trace = naive[(0, 0)] + naive[(1, 1)];
    let (Some(inverse), true) = (h.clone().try_inverse(), naive_trace > 0.0) else {
        return 1.0;
    };
    let f = ((h[(0, 0)] + h[(1, 1)]) / naive_trace).max(1.0);
    let threshold = 0.5 * sigma_db * sigma_db * chi_square * f;
    let best = problem.cost(x);
    let points = points.max(2);
    let mut at = x.to_vec();
    let screen =
        RegionScreen::new(problem, roi, problem.exponent_scale(x)).filter(|_| scan.screened);
    let bound = best + threshold;
    let grid = |i: usize, lo: f64, hi: f64| lo + i as f64 / (points - 1) as f64 * (hi - lo);
    let z_m = problem.point(x).z_m;
    let point_at = |k: usize| {
        Point3::new(
            grid(k % points, roi.x_min_m, roi.x_max_m),
            grid(k / points, roi.y_min_m, roi.y_max_m),
            z_m,
        )
    };
    // The factor is the largest Mahalanobis distance `m` of a point in the
    // region, at least χ²: only points outside the ellipse can raise it.
    // They are visited in rings of decreasing `m` (each ring in grid order,
    // so that the lanes of a chunk are neighbours, whose costs the screen
    // settles at about the same sample); within a ring only points farther
    // than the widest found so far are tried, and after a ring that found
    // one no later ring can hold a farther point.
    let metric = Mahalanobis2::new(&inverse);
    let (xs, ys): (Vec<f64>, Vec<f64>) = (0..points)
        .map(|i| {
            (
                grid(i, roi.x_min_m, roi.x_max_m) - x[0],
                grid(i, roi.y_min_m, roi.y_max_m) - x[1],
            )
        })
        .unzip();
    let mut outside: Vec<(f64, usize)> = (0..points * points)
        .filter_map(|k| {
            let m = metric.squared(xs[k % points], ys[k / points]);
            (m.is_finite() && m > chi_square).then_some((m, k))
        })
        .collect();
    let farthest_first =
        |a: &(f64, usize), b: &(f64, usize)| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1));
    let mut widest = chi_square;
    let mut rest = &mut outside[..];
    while !rest.is_empty() {
        let size = SCAN_RING_POINTS.min(rest.len());
        if size < rest.len() {
            rest.select_nth_unstable_by(size - 1, farthest_first);
        }
        let (ring, later) = rest.split_at_mut(size);
        rest = later;
        ring.sort_unstable_by_key(|(_, k)| *k);
        for chunk in ring.chunks(SCAN_LANES) {
            if chunk.iter().all(|(m, _)| *m <= widest) {
                continue;
            }
            // The screen decides the points far from the threshold, a few
            // at a time (the subtraction is monotone, so its verdict is the
            // exact cost's); the exact cost decides the rest.
            let lane_point = |lane: usize| point_at(chunk[lane.min(chunk.len() - 1)].1);
            let verdicts = screen.as_ref().map(|screen| {
                simd::widest_lanes(ScreenedLanes::<SCAN_LANES> {
                    problem,
                    points: std::array::from_fn(lane_point),
                    x,
                    bound,
                    screen,
                })
            });
            for (lane, (m, _)) in chunk.iter().enumerate() {
                if *m <= widest {
                    continue;
                }
                match verdicts.as_ref().map(|v| &v[lane]) {
                    Some(ScreenedCost::Above) => continue,
                    Some(ScreenedCost::Between(lower, _)) if lower - best > threshold => continue,
                    Some(ScreenedCost::Between(_, upper)) if upper - best <= threshold => {}
                    _ => {
                        let p = lane_point(lane);
                        (at[0], at[1]) = (p.x_m, p.y_m);
                        match problem.cost_unless_above(&at, bound) {
                            None => continue,
                            Some(cost) if cost - best > threshold => continue,
                            Some(_) => {}
                        }
                    }
                }
                widest = *m;
            }
        }
        if widest > chi_square {
            break;
        }
    }
    widest / chi_square
}

/// Points of the likelihood-mass scan whose cost is more than this many
/// tempered units (`σ²·f`) above the estimate's weigh less than `e^−25`
/// (1.4·10⁻¹¹) of their share each, and are left out.
const MASS_CUTOFF_TEMPERED: f64 = 25.0;

/// Outer Mahalanobis distances² of the rings the likelihood-mass scan
/// integrates the mode with: the last is `χ²₂(0.999)`, and `χ²₂(0.95)` is
/// one of them, so that a Gaussian likelihood gives the factor 1.
const MASS_RING_RADII_SQ: [f64; 6] = [
    1.0,
    2.5,
    4.0,
    5.991_464_547_107_979,
    9.0,
    13.815_510_557_964_274,
];

/// Directions per ring of the likelihood-mass scan.
const MASS_RING_DIRECTIONS: usize = 12;

/// What the likelihood-mass widening tempers the likelihood by: the fit's
/// covariance before the exponent's allowance (its structure, σ estimated)
/// against the naive `σ²(JᵀJ)⁻¹`. The exponent's allowance is a bias the
/// ellipse must hold, not noise: tempered by it, the likelihood of a
/// flight that pins the source down would spread over the ROI.
struct MassTempering<'a> {
    noise: &'a DMatrix<f64>,
    naive: &'a DMatrix<f64>,
}

/// The factor (≥ 1) by which the covariance `c` of the fit of `problem` at
/// `x` must grow for its 95 % ellipse to hold 95 % of the likelihood's
/// mass over the ROI (`batch.likelihood_mass_points_per_axis`): the
/// likelihood `exp(−[cost(p) − cost(x)]/(σ²·f))`, tempered by
/// `f = tr noise / tr naive` ([`MassTempering`]), taken as a density over
/// the horizontal plane within the ROI (the other parameters at their
/// fitted values); a point more than [`MASS_CUTOFF_TEMPERED`] tempered
/// units above the estimate's cost weighs nothing.
///
/// Near the estimate the mass is integrated in the coordinates of the
/// tempered likelihood's own curvature, `T = f·naive` (conditional on the
/// other parameters), out to Mahalanobis distance² `χ²₂(0.999)` under `T`:
/// in rings split into [`MASS_RING_DIRECTIONS`] sectors, each cut where
/// its central ray leaves the ROI, each sector's mass the Gaussian of
/// `T`'s over that part times the likelihood's ratio to that Gaussian at
/// the radius where the Gaussian's density is its mean over the part (so
/// a likelihood flat over the sector is integrated exactly, as is the
/// Gaussian of `T`). Beyond, each point of a `points × points` grid over the ROI counts
/// its cell's area (half on an edge, a quarter at a corner: the
/// trapezoid rule) times its likelihood (taken relative to the lowest cost
/// found: on a whitened cost the fit did not minimise, points lie below the
/// estimate's). Each sector's mass lies along its ray spread as the
/// Gaussian's, each grid point's at the point; the factor is the smallest
/// Mahalanobis distance² under `c`, over `χ²₂(0.95)`, within which 95 % of
/// the sum lies. For a likelihood that is the Gaussian of `c` it is 1;
/// for one nearly flat over a wide area it grows to take that area in,
/// however sharp the mode; a `c` wider than `T` (the exponent's
/// allowance) holds the mode without counting it short. The grid's points
/// are screened first (`scan.screened`, as in
/// [`likelihood_region_widening`]): the exact cost is taken only where the
/// screen cannot place a point above the cutoff, so the factor is the
/// exact scan's, bit for bit.
fn likelihood_mass_widening(
    problem: &ProfiledMlProblem,
    x: &[f64],
    c: &DMatrix<f64>,
    tempering: &MassTempering<'_>,
    sigma_db: f64,
    scan: &RegionScan<'_>,
) -> f64 {
    let (roi, points) = (scan.roi, scan.points.max(2));
    let chi_square = chi_square_2d(ELLIPSE_PROBABILITY);
    let h = c.view((0, 0), (2, 2)).into_owned();
    let (noise, naive) = (tempering.noise, tempering.naive);
    let naive_trace = naive[(0, 0)] + naive[(1, 1)];
    // The tempered likelihood's curvature over the horizontal plane, the
    // other parameters held: the inverse of the information's 2 × 2 block.
    let conditional = naive
        .clone()
        .try_inverse()
        .and_then(|information| information.view((0, 0), (2, 2)).into_owned().try_inverse());
    let (Some(inverse), Some(conditional), true) =
        (h.try_inverse(), conditional, naive_trace > 0.0)
    else {
        return 1.0;
    };
    let f = ((noise[(0, 0)] + noise[(1, 1)]) / naive_trace).max(1.0);
    let curvature = conditional * f;
    let (Some(curvature_inverse), Some(factor)) =
        (curvature.clone().try_inverse(), curvature.cholesky())
    else {
        return 1.0;
    };
    let l = factor.l();
    let temperature = sigma_db * sigma_db * f;
    let best = problem.cost(x);
    let cutoff = best + MASS_CUTOFF_TEMPERED * temperature;
    let mut at = x.to_vec();
    // The cost at a horizontal point, `None` outside the ROI or beyond
    // the cutoff (it weighs nothing).
    let mut cost_at = |px: f64, py: f64| {
        if !(roi.x_min_m..=roi.x_max_m).contains(&px) || !(roi.y_min_m..=roi.y_max_m).contains(&py)
        {
            return None;
        }
        (at[0], at[1]) = (px, py);
        problem
            .cost_unless_above(&at, cutoff)
            .filter(|cost| *cost <= cutoff)
    };
    let metric = Mahalanobis2::new(&inverse);
    // The Gaussian of `T` has mass 2π·√det T; each sector a share.
    let sector_mass = std::f64::consts::TAU * l[(0, 0)] * l[(1, 1)] / MASS_RING_DIRECTIONS as f64;
    // The sectors, each with its mass per unit of likelihood and its cost.
    let mut sectors: Vec<(MassSector, f64)> =
        Vec::with_capacity(MASS_RING_RADII_SQ.len() * MASS_RING_DIRECTIONS);
    let rays: Vec<(f64, f64, f64)> = (0..MASS_RING_DIRECTIONS)
        .map(|k| {
            let angle = std::f64::consts::TAU * (k as f64 + 0.5) / MASS_RING_DIRECTIONS as f64;
            let (u, v) = (angle.cos(), angle.sin());
            let (dx, dy) = (l[(0, 0)] * u, l[(1, 0)] * u + l[(1, 1)] * v);
            // Where the ray leaves the ROI, as a distance² under `T`.
            let exit = |d: f64, at: f64, lo: f64, hi: f64| {
                if d > 0.0 {
                    (hi - at) / d
                } else if d < 0.0 {
                    (lo - at) / d
                } else {
                    f64::INFINITY
                }
            };
            let t = exit(dx, x[0], roi.x_min_m, roi.x_max_m)
                .min(exit(dy, x[1], roi.y_min_m, roi.y_max_m))
                .max(0.0);
            (dx, dy, t * t)
        })
        .collect();
    let mut inner = 0.0;
    for &outer in &MASS_RING_RADII_SQ {
        for &(dx, dy, exit_sq) in &rays {
            // The sector's part within the ROI, along its ray.
            let outer = outer.min(exit_sq);
            let share = chi_square_2d_probability(outer) - chi_square_2d_probability(inner);
            if share.is_nan() || share <= 0.0 {
                continue;
            }
            // The Gaussian's density over the distance², ½·e^(−m/2), equals
            // its mean over that part, share / (outer − inner), at `m`.
            let m = -2.0 * (2.0 * share / (outer - inner)).ln();
            let radius = m.sqrt();
            if let Some(cost) = cost_at(x[0] + radius * dx, x[1] + radius * dy) {
                let per_likelihood = sector_mass * share / (-0.5 * m).exp();
                let sector = MassSector {
                    per_unit: metric.squared(dx, dy),
                    inner,
                    outer,
                    held_inner: chi_square_2d_probability(inner),
                    held_outer: chi_square_2d_probability(outer),
                    mass: per_likelihood,
                };
                sectors.push((sector, cost));
            }
        }
        inner = outer;
    }
    let mode_radius = inner;
    let step = |lo: f64, hi: f64| (hi - lo) / (points - 1) as f64;
    let cell_m2 = step(roi.x_min_m, roi.x_max_m) * step(roi.y_min_m, roi.y_max_m);
    let grid = |i: usize, lo: f64, hi: f64| lo + i as f64 * step(lo, hi);
    let trapezoid = |i: usize| if i == 0 || i + 1 == points { 0.5 } else { 1.0 };
    let mode_metric = Mahalanobis2::new(&curvature_inverse);
    let grid_point = |k: usize| {
        let (i, j) = (k % points, k / points);
        (
            grid(i, roi.x_min_m, roi.x_max_m),
            grid(j, roi.y_min_m, roi.y_max_m),
        )
    };
    let outside_rings: Vec<usize> = (0..points * points)
        .filter(|&k| {
            let (px, py) = grid_point(k);
            mode_metric.squared(px - x[0], py - x[1]) > mode_radius
        })
        .collect();
    // The screen rules out the points whose cost lies above the cutoff
    // for certain, a few at a time (they weigh nothing, as the exact cost
    // would say); the exact cost weighs the rest.
    let screen =
        RegionScreen::new(problem, roi, problem.exponent_scale(x)).filter(|_| scan.screened);
    let z_m = problem.point(x).z_m;
    // (Mahalanobis distance² under `c`, area, cost) of the grid points
    // beyond the rings.
    let mut beyond: Vec<(f64, f64, f64)> = Vec::new();
    for chunk in outside_rings.chunks(SCAN_LANES) {
        let lane_point = |lane: usize| {
            let (px, py) = grid_point(chunk[lane.min(chunk.len() - 1)]);
            Point3::new(px, py, z_m)
        };
        let verdicts = screen.as_ref().map(|screen| {
            simd::widest_lanes(ScreenedLanes::<SCAN_LANES> {
                problem,
                points: std::array::from_fn(lane_point),
                x,
                bound: cutoff,
                screen,
            })
        });
        for (lane, &k) in chunk.iter().enumerate() {
            match verdicts.as_ref().map(|v| &v[lane]) {
                Some(ScreenedCost::Above) => continue,
                Some(ScreenedCost::Between(lower, _)) if *lower > cutoff => continue,
                _ => {}
            }
            let (px, py) = grid_point(k);
            let (i, j) = (k % points, k / points);
            if let Some(cost) = cost_at(px, py) {
                let area_m2 = cell_m2 * trapezoid(i) * trapezoid(j);
                beyond.push((metric.squared(px - x[0], py - x[1]), area_m2, cost));
            }
        }
    }
    // The likelihood relative to the lowest cost found (on a whitened cost
    // the fit did not minimise, lower than the estimate's), so that no
    // weight exceeds 1 and none is capped.
    let lowest = sectors
        .iter()
        .map(|s| s.1)
        .chain(beyond.iter().map(|b| b.2))
        .fold(best, f64::min);
    let likelihood = |cost: f64| (-(cost - lowest) / temperature).exp();
    let sectors: Vec<MassSector> = sectors
        .into_iter()
        .map(|(sector, cost)| MassSector {
            mass: sector.mass * likelihood(cost),
            ..sector
        })
        .collect();
    let beyond: Vec<(f64, f64)> = beyond
        .into_iter()
        .map(|(m, area_m2, cost)| (m, area_m2 * likelihood(cost)))
        .filter(|b| b.1 > 0.0)
        .collect();
    let total =
        sectors.iter().map(|s| s.mass).sum::<f64>() + beyond.iter().map(|b| b.1).sum::<f64>();
    if !(total > 0.0 && total.is_finite()) {
        return 1.0;
    }
    // The mass within Mahalanobis distance² `m` under `c`.
    let held = |m: f64| {
        let in_sectors: f64 = sectors.iter().map(|sector| sector.held_within(m)).sum();
        in_sectors + beyond.iter().filter(|b| b.0 <= m).map(|b| b.1).sum::<f64>()
    };
    let target = ELLIPSE_PROBABILITY * total;
    if held(chi_square) >= target {
        return 1.0;
    }
    let farthest = sectors
        .iter()
        .map(|s| s.per_unit * s.outer)
        .chain(beyond.iter().map(|b| b.0))
        .fold(chi_square, f64::max);
    // The smallest distance² holding the target, by bisection: `held` is
    // monotone in it.
    let (mut lo, mut hi) = (chi_square, farthest);
    for _ in 0..MASS_BISECTION_STEPS {
        let mid = 0.5 * (lo + hi);
        if held(mid) >= target {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi / chi_square
}

/// A sector of the likelihood-mass widening's rings: its mass lies along
/// its ray between Mahalanobis distances² `inner` and `outer` under the
/// tempered likelihood's curvature, spread as that Gaussian's.
struct MassSector {
    /// Mahalanobis distance² under the reported covariance per unit of it
    /// under the curvature, along the ray.
    per_unit: f64,
    inner: f64,
    outer: f64,
    /// The Gaussian's mass within `inner` and within `outer`.
    held_inner: f64,
    held_outer: f64,
    mass: f64,
}

impl MassSector {
    /// The part of the sector's mass within Mahalanobis distance² `m` under
    /// the reported covariance.
    fn held_within(&self, m: f64) -> f64 {
        if !(self.mass > 0.0 && m > self.inner * self.per_unit) {
            return 0.0;
        }
        if m >= self.outer * self.per_unit {
            return self.mass;
        }
        let reached = chi_square_2d_probability(m / self.per_unit);
        self.mass * (reached - self.held_inner) / (self.held_outer - self.held_inner)
    }
}

/// Bisection steps of the likelihood-mass widening's distance: each halves
/// the interval, so 64 reach the last bits of any finite one.
const MASS_BISECTION_STEPS: usize = 64;

/// [`ProfiledMlProblem::screened_costs_unless_above`] as a [`simd::Kernel`].
struct ScreenedLanes<'a, const LANES: usize> {
    problem: &'a ProfiledMlProblem,
    points: [Point3; LANES],
    x: &'a [f64],
    bound: f64,
    screen: &'a RegionScreen,
}

impl<const LANES: usize> simd::Kernel for ScreenedLanes<'_, LANES> {
    type Output = [ScreenedCost; LANES];

    #[inline(always)]
    fn run(self) -> Self::Output {
        self.problem
            .screened_costs_unless_above(self.points, self.x, self.bound, self.screen)
    }
}

/// `dᵀ·A·d` for a 2 × 2 matrix `A`, in the order nalgebra evaluates
/// `(dᵀ * A * d)[(0, 0)]` (test `the_scalar_mahalanobis_distance_is_nalgebras`).
struct Mahalanobis2 {
    a: [[f64; 2]; 2],
}

impl Mahalanobis2 {
    fn new(a: &DMatrix<f64>) -> Self {
        Self {
            a: [[a[(0, 0)], a[(0, 1)]], [a[(1, 0)], a[(1, 1)]]],
        }
    }

    fn squared(&self, d0: f64, d1: f64) -> f64 {
        let a = &self.a;
        let row = [d0 * a[0][0] + d1 * a[1][0], d0 * a[0][1] + d1 * a[1][1]];
        row[0] * d0 + row[1] * d1
    }
}

/// How much wider (in variance) a `probability` region in the horizontal
/// plane must be when its scale was estimated from `dof` degrees of freedom
/// rather than known: `2·F₂,ν(p)/χ²₂(p)` with the closed form
/// `2·F₂,ν(p) = ν·(α^(−2/ν) − 1)`, `α = 1 − p` (1 for infinite `dof`; a
/// `dof` below 1 is taken as 1).
pub fn estimated_scale_widening(dof: f64, probability: f64) -> f64 {
    if !dof.is_finite() {
        return 1.0;
    }
    let nu = dof.max(1.0);
    let alpha = 1.0 - probability;
    (nu * (alpha.powf(-2.0 / nu) - 1.0) / chi_square_2d(probability)).max(1.0)
}

/// `σ²(JᵀJ)⁻¹` of all parameters of `problem` at `x`.
fn parameter_covariance(
    problem: &ProfiledMlProblem,
    x: &[f64],
    sigma_db: f64,
) -> Option<DMatrix<f64>> {
    let j = problem.jacobian(x);
    let cov = (j.transpose() * &j).try_inverse()? * sigma_db.powi(2);
    cov.iter().all(|v| v.is_finite()).then_some(cov)
}

/// `σ²(JᵀJ)⁻¹` of the profiled problem at `x`.
pub fn ml_covariance(problem: &ProfiledMlProblem, x: &[f64], sigma_db: f64) -> Option<Covariance> {
    let cov = parameter_covariance(problem, x, sigma_db)?;
    let c = Covariance::from_matrix(&cov);
    (c.is_finite() && (0..c.dims).all(|d| cov[(d, d)] > 0.0)).then_some(c)
}

/// The global start's grid over the box and the running sums of the profiled
/// cost at each of its cells.
///
/// At a cell the profiled cost is `½(Σv² − (Σuv)²/Σu²)` with `v = W(a − c)`,
/// `u = W·1` (`a`: the samples' implied powers there, `c`: the first of them,
/// a shift the profiled cost ignores and that keeps the sums small, `W`: the
/// AR(1) whitening). Each term depends on one sample and its predecessor only,
/// so when a session's samples grow the sums take the new samples alone
/// instead of re-evaluating the whole grid. The arithmetic is the same
/// sequence either way: a kept cache gives bit-identical costs to a fresh one.
///
/// Every cell's sums are kept *screened*: with the bounded logarithm
/// ([`crate::bounded_log`]) instead of `log10`, packed into SIMD lanes,
/// with a bound on how far each screened cost can lie from the exact one.
/// The exact sums are kept only for the cells a start selection could not
/// decide without them (the candidate minima and their neighbours), so the
/// starts are those of the exact grid, bit for bit (test
/// `grid_starts_are_those_of_the_exact_grid`).
/// Derived data: never serialised, rebuilt whenever it does not match.
#[derive(Clone, Default)]
pub struct GridCache {
    layout: Option<GridLayout>,
    /// Samples summed so far, and the last of them (to notice a different history).
    seen: usize,
    last: Option<Sample>,
    /// Position of the last observed (not censored) sample summed.
    last_observed: Option<Point3>,
    /// Every cell's sums with the bounded logarithm.
    screened: ScreenedCells,
    /// The exact sums of the cells a selection needed, by cell index.
    exact: BTreeMap<usize, CellSums>,
    bound: ScreenBound,
}

impl std::fmt::Debug for GridCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GridCache")
            .field("cells", &self.screened.len())
            .field("exact_cells", &self.exact.len())
            .field("samples_summed", &self.seen)
            .finish()
    }
}

/// What bounds the distance between a cell's screened and exact costs.
///
/// Both are `½‖P·v‖²` with `P` the projection off `u` (the same vector for
/// both), so `|‖P·ṽ‖ − ‖P·v‖| ≤ ‖ṽ − v‖` once the shift (which `P` removes)
/// is set aside: each row's `ṽ_k − v_k` is at most the implied powers'
/// errors `e_k + |ρ_k|·e_(k−1)` over the innovation, with `e_k` the
/// logarithm's bound times `|κ_k|` plus a few roundings of each path; the
/// sums' own rounding is allowed for on the costs. Every term is doubled.
#[derive(Clone, Copy, Debug, Default)]
struct ScreenBound {
    /// `Σ_k (bound on |ṽ_k − v_k|)²` over the rows summed.
    squared_v_error: f64,
    /// The bound on the last observed row's implied power error, dB.
    previous_offset_error_db: f64,
    /// The first observed row's (the shift's) implied power error, dB.
    first_offset_error_db: f64,
    /// The largest `|R_k| + |κ_k|·max|log10 d|` of the rows summed, dB.
    max_offset_db: f64,
    /// Observed rows summed.
    rows: usize,
}

impl ScreenBound {
    fn add(&mut self, row: &GridRow, sample: &Sample, layout: &GridLayout) {
        let max_abs_log = max_abs_log10_distance(
            &sample.position,
            &layout.lower,
            &layout.upper,
            layout.z_fixed_m,
            MIN_DISTANCE_M,
        );
        let size = row.rssi_dbm.abs() + row.kappa_db.abs() * max_abs_log;
        self.max_offset_db = self.max_offset_db.max(size);
        let rounding = 8.0 * f64::EPSILON;
        let offset_error = row.kappa_db.abs() * LOG10_OF_ROOT_ERROR_BOUND + rounding * size;
        if row.first {
            self.first_offset_error_db = offset_error;
        }
        let v_error = 2.0
            * (offset_error
                + row.rho.abs() * self.previous_offset_error_db
                + 4.0 * rounding * self.max_offset_db)
            / row.innovation;
        self.squared_v_error += v_error * v_error;
        self.previous_offset_error_db = offset_error;
        self.rows += 1;
    }

    /// `(lower, upper)` bounds on the exact cost of a cell whose screened
    /// sums are `screened`; `(0, +∞)` where they are not finite.
    fn cost_bounds(&self, screened: &CellSums) -> (f64, f64) {
        let n = self.rows as f64;
        let v_error = self.squared_v_error.sqrt();
        let rounding = 16.0 * (n + 2.0) * f64::EPSILON;
        let screened_cost = screened.cost();
        let screened_rounding = rounding * (screened.vv + 1.0);
        // The exact sums' Σv², which the shift moves by at most its error times ‖u‖.
        let exact_vv = (screened.vv.max(0.0).sqrt()
            + v_error
            + self.first_offset_error_db * screened.uu.max(0.0).sqrt()
            + 1.0)
            .powi(2);
        let exact_rounding = rounding * exact_vv;
        let (lower, upper) = half_squared_norm_bounds(screened_cost, screened_rounding, v_error);
        let (lower, upper) = (lower - exact_rounding, upper + exact_rounding);
        if lower.is_finite() && upper.is_finite() {
            (lower.max(0.0), upper)
        } else {
            (0.0, f64::INFINITY)
        }
    }
}

/// What the sums depend on besides the samples.
#[derive(Debug, Clone, PartialEq)]
struct GridLayout {
    channel: ChannelConfig,
    points_per_axis: usize,
    lower: Vec<f64>,
    upper: Vec<f64>,
    z_fixed_m: f64,
    decorrelation_m: Option<f64>,
    /// Censored samples (at or below the floor) stay out of the grid.
    sensor_floor_dbm: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
struct CellSums {
    point: Point3,
    shift_dbm: f64,
    previous_db: f64,
    vv: f64,
    uv: f64,
    uu: f64,
}

impl CellSums {
    fn at(point: Point3) -> Self {
        Self {
            point,
            shift_dbm: 0.0,
            previous_db: 0.0,
            vv: 0.0,
            uv: 0.0,
            uu: 0.0,
        }
    }

    /// Add `row` with the log-distance `log_distance` (exact or screened).
    #[inline(always)]
    fn add(&mut self, row: &GridRow, log_distance: f64) {
        row.add_to(
            log_distance,
            &mut self.shift_dbm,
            &mut self.previous_db,
            &mut self.vv,
            &mut self.uv,
        );
        self.uu += row.u * row.u;
    }

    /// The profiled cost at the cell (+∞ where it is not finite).
    fn cost(&self) -> f64 {
        let cost = 0.5 * (self.vv - self.uv * self.uv / self.uu.max(f64::MIN_POSITIVE)).max(0.0);
        if cost.is_finite() {
            cost
        } else {
            f64::INFINITY
        }
    }
}

/// One observed sample's part of the grid sums, the same at every cell.
#[derive(Debug, Clone, Copy)]
struct GridRow {
    rssi_dbm: f64,
    kappa_db: f64,
    /// The first observed sample (its implied power is the shift).
    first: bool,
    rho: f64,
    innovation: f64,
    u: f64,
}

impl GridRow {
    /// One cell's running sums with this row added at the log-distance
    /// `log_distance`: the one arithmetic of [`CellSums::add`] and of
    /// [`ScreenedCells::add`] (`Σu²`, the same at every cell, aside).
    #[inline(always)]
    fn add_to(
        &self,
        log_distance: f64,
        shift_dbm: &mut f64,
        previous_db: &mut f64,
        vv: &mut f64,
        uv: &mut f64,
    ) {
        let a = self.rssi_dbm + self.kappa_db * log_distance;
        if self.first {
            *shift_dbm = a;
        }
        let b = a - *shift_dbm;
        let v = (b - self.rho * *previous_db) / self.innovation;
        *previous_db = b;
        *vv += v * v;
        *uv += self.u * v;
    }
}

impl GridLayout {
    /// The row of `sample` after the observed sample `last_observed` (which
    /// it becomes); `None` for a censored sample, which stays out of the grid.
    fn row(&self, sample: &Sample, last_observed: &mut Option<Point3>) -> Option<GridRow> {
        if self.sensor_floor_dbm.is_some_and(|f| sample.rssi_dbm <= f) {
            return None;
        }
        let (rho, innovation) = match (*last_observed, self.decorrelation_m) {
            (Some(previous), Some(d)) => {
                let rho = shadowing_correlation(&previous, &sample.position, d);
                (rho, innovation_std(rho))
            }
            _ => (0.0, 1.0),
        };
        let first = last_observed.is_none();
        *last_observed = Some(sample.position);
        Some(GridRow {
            rssi_dbm: sample.rssi_dbm,
            kappa_db: self.channel.kappa_db(sample.position.z_m),
            first,
            rho,
            innovation,
            u: (1.0 - rho) / innovation,
        })
    }

    /// The exact sums at `point` over `samples`, row by row as
    /// [`GridCache::update`] adds them (so the same bits).
    fn exact_sums(&self, point: Point3, samples: &[Sample]) -> CellSums {
        let mut sums = CellSums::at(point);
        let mut last_observed = None;
        for sample in samples {
            if let Some(row) = self.row(sample, &mut last_observed) {
                sums.add(&row, exact_log_distance(&point, sample));
            }
        }
        sums
    }
}

/// `log10` of the distance from a cell to a sample, floored at [`MIN_DISTANCE_M`].
#[inline(always)]
fn exact_log_distance(point: &Point3, sample: &Sample) -> f64 {
    point
        .distance_m(&sample.position)
        .max(MIN_DISTANCE_M)
        .log10()
}

impl GridLayout {
    fn z_layers(&self) -> usize {
        if self.lower.len() > 2 {
            (self.points_per_axis / 3).max(2)
        } else {
            1
        }
    }

    /// Cell centres, x fastest, then y, then z.
    fn cells(&self) -> Vec<Point3> {
        let g = self.points_per_axis;
        let gz = self.z_layers();
        let axis = |d: usize, i: usize, count: usize| {
            if count == 1 {
                0.5 * (self.lower[d] + self.upper[d])
            } else {
                self.lower[d] + (self.upper[d] - self.lower[d]) * i as f64 / (count - 1) as f64
            }
        };
        let mut points = Vec::with_capacity(g * g * gz);
        for iz in 0..gz {
            for iy in 0..g {
                for ix in 0..g {
                    let z = if self.lower.len() > 2 {
                        axis(2, iz, gz)
                    } else {
                        self.z_fixed_m
                    };
                    points.push(Point3::new(axis(0, ix, g), axis(1, iy, g), z));
                }
            }
        }
        points
    }
}

/// [`GridCache::update`] as a [`simd::Kernel`].
struct GridUpdate<'a> {
    cache: &'a mut GridCache,
    samples: &'a [Sample],
    layout: GridLayout,
}

impl simd::Kernel for GridUpdate<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        self.cache.update(self.samples, self.layout);
    }
}

/// Grid cells a [`GridCache`] update takes at a time (squared distances,
/// then their bounded logarithms, then the sums).
const GRID_UPDATE_BLOCK: usize = 16;

/// Every cell's screened sums, one array per quantity (the cells' points
/// and each of [`CellSums`]'s running sums but `uu`, which is the same at
/// every cell), so that an update's loop over the cells reads and writes
/// contiguous values the compiler packs into lanes. Each cell's arithmetic
/// is [`CellSums::add`]'s ([`GridRow::add_to`]): the same bits (test
/// `the_screened_cells_have_the_bits_of_cell_sums`).
#[derive(Clone, Default)]
struct ScreenedCells {
    x_m: Vec<f64>,
    y_m: Vec<f64>,
    z_m: Vec<f64>,
    shift_dbm: Vec<f64>,
    previous_db: Vec<f64>,
    vv: Vec<f64>,
    uv: Vec<f64>,
    uu: f64,
}

impl ScreenedCells {
    fn at(points: &[Point3]) -> Self {
        let zeros = vec![0.0; points.len()];
        Self {
            x_m: points.iter().map(|p| p.x_m).collect(),
            y_m: points.iter().map(|p| p.y_m).collect(),
            z_m: points.iter().map(|p| p.z_m).collect(),
            shift_dbm: zeros.clone(),
            previous_db: zeros.clone(),
            vv: zeros.clone(),
            uv: zeros,
            uu: 0.0,
        }
    }

    fn len(&self) -> usize {
        self.x_m.len()
    }

    fn point(&self, i: usize) -> Point3 {
        Point3::new(self.x_m[i], self.y_m[i], self.z_m[i])
    }

    /// Cell `i`'s sums.
    fn sums(&self, i: usize) -> CellSums {
        CellSums {
            point: self.point(i),
            shift_dbm: self.shift_dbm[i],
            previous_db: self.previous_db[i],
            vv: self.vv[i],
            uv: self.uv[i],
            uu: self.uu,
        }
    }

    /// Add `row`, the sample at `position`, to every cell with the bounded
    /// logarithm of its distance (squared distance floored at
    /// `min_squared`): [`GridRow::add_to`] at each cell, in blocks of
    /// [`GRID_UPDATE_BLOCK`] cells (their logarithms, then their sums).
    #[inline(always)]
    fn add(&mut self, row: &GridRow, position: &Point3, min_squared: f64) {
        let cells = self.len();
        for first in (0..cells).step_by(GRID_UPDATE_BLOCK) {
            let end = (first + GRID_UPDATE_BLOCK).min(cells);
            let mut log_distance = [0.0; GRID_UPDATE_BLOCK];
            let log_distance = &mut log_distance[..end - first];
            let points = self.x_m[first..end]
                .iter()
                .zip(&self.y_m[first..end])
                .zip(&self.z_m[first..end]);
            for (l, ((x, y), z)) in log_distance.iter_mut().zip(points) {
                let (dx, dy, dz) = (x - position.x_m, y - position.y_m, z - position.z_m);
                *l = log10_of_root((dx * dx + dy * dy + dz * dz).max(min_squared));
            }
            let sums = self.shift_dbm[first..end]
                .iter_mut()
                .zip(&mut self.previous_db[first..end])
                .zip(self.vv[first..end].iter_mut().zip(&mut self.uv[first..end]));
            for (l, ((shift, previous), (vv, uv))) in log_distance.iter().zip(sums) {
                row.add_to(*l, shift, previous, vv, uv);
            }
        }
        self.uu += row.u * row.u;
    }
}

impl GridCache {
    /// [`Self::update`] compiled for AVX2 where the processor has it (the
    /// same sums, bit for bit).
    fn update_on_widest_lanes(&mut self, samples: &[Sample], layout: GridLayout) {
        simd::widest_lanes(GridUpdate {
            cache: self,
            samples,
            layout,
        });
    }

    /// Bring the sums up to `samples` (rebuilding them when the layout or the
    /// history differs from what was summed). Always inlined, so that
    /// [`GridUpdate`] compiles it for the lanes it runs on.
    #[inline(always)]
    fn update(&mut self, samples: &[Sample], layout: GridLayout) {
        let history_matches = self.seen <= samples.len()
            && (self.seen == 0 || self.last.as_ref() == Some(&samples[self.seen - 1]));
        if self.layout.as_ref() != Some(&layout) || !history_matches {
            self.screened = ScreenedCells::at(&layout.cells());
            self.exact.clear();
            self.bound = ScreenBound::default();
            self.seen = 0;
            self.last_observed = None;
            self.layout = Some(layout);
        }
        let Some(layout) = &self.layout else {
            return;
        };
        let min_squared = MIN_DISTANCE_M * MIN_DISTANCE_M;
        for (index, sample) in samples.iter().enumerate().skip(self.seen) {
            if crate::cancel::cancelled() {
                // Sums over the samples before `index` exactly: a later
                // update goes on from there.
                self.seen = index;
                self.last = index.checked_sub(1).and_then(|i| samples.get(i)).copied();
                return;
            }
            let Some(row) = layout.row(sample, &mut self.last_observed) else {
                continue;
            };
            self.bound.add(&row, sample, layout);
            self.screened.add(&row, &sample.position, min_squared);
            for cell in self.exact.values_mut() {
                let l = exact_log_distance(&cell.point, sample);
                cell.add(&row, l);
            }
        }
        self.seen = samples.len();
        self.last = samples.last().copied();
    }

    /// The exact cost of cell `i`, its sums computed over the samples summed
    /// so far if no selection needed them before.
    fn exact_cost(&mut self, i: usize, samples: &[Sample]) -> f64 {
        if let Some(sums) = self.exact.get(&i) {
            return sums.cost();
        }
        let (Some(layout), true) = (&self.layout, i < self.screened.len()) else {
            return f64::INFINITY;
        };
        let point = self.screened.point(i);
        let sums = layout.exact_sums(point, &samples[..self.seen.min(samples.len())]);
        self.exact.insert(i, sums);
        sums.cost()
    }

    /// Every cell's exact cost (each cell's sums kept from now on).
    #[cfg(test)]
    fn exact_costs(&mut self, samples: &[Sample]) -> Vec<f64> {
        (0..self.screened.len())
            .map(|i| self.exact_cost(i, samples))
            .collect()
    }
}

/// Grid of `points_per_axis` over the box; LM starts at the lowest local
/// minima of the grid, then the lowest cells, `multistarts` in all.
///
/// The cells are screened by their cost bounds ([`GridCache`]); the exact
/// cost is taken only where a bound leaves the choice open, and the choice
/// is then the one the exact costs of every cell give: the local minima
/// (no neighbour strictly lower) in cell order, sorted by cost (ties in
/// cell order), then, if fewer than `multistarts`, the lowest other cells.
fn grid_starts(
    samples: &[Sample],
    config: &BatchSolverConfig<'_>,
    cache: &mut GridCache,
    points_per_axis: usize,
    multistarts: usize,
) -> (Vec<Vec<f64>>, usize) {
    let (lower, upper) = config.roi.bounds();
    let dims = lower.len();
    let layout = GridLayout {
        channel: *config.channel,
        points_per_axis: points_per_axis.max(2),
        lower,
        upper,
        z_fixed_m: config.roi.z_min_m,
        decorrelation_m: config.batch.decorrelation_m.filter(|d| *d > 0.0),
        sensor_floor_dbm: config.batch.sensor_floor_dbm,
    };
    let g = layout.points_per_axis;
    let gz = layout.z_layers();
    cache.update_on_widest_lanes(samples, layout);
    let chosen = lowest_cells(cache, samples, g, gz, multistarts);
    let cells = cache.screened.len();
    let starts = chosen
        .into_iter()
        .map(|i| {
            cache
                .screened
                .point(i)
                .to_vector(dims)
                .iter()
                .copied()
                .collect()
        })
        .collect();
    (starts, cells)
}

/// The `count` cells [`grid_starts`] starts from, by index.
fn lowest_cells(
    cache: &mut GridCache,
    samples: &[Sample],
    g: usize,
    gz: usize,
    count: usize,
) -> Vec<usize> {
    let cells = cache.screened.len();
    if count == 0 || cells == 0 {
        return Vec::new();
    }
    let bounds: Vec<(f64, f64)> = (0..cells)
        .map(|i| cache.bound.cost_bounds(&cache.screened.sums(i)))
        .collect();
    let neighbours = |i: usize| {
        let (ix, iy, iz) = (i % g, (i / g) % g, i / (g * g));
        NEIGHBOURS.iter().filter_map(move |(dx, dy)| {
            let (nx, ny) = (ix as i64 + dx, iy as i64 + dy);
            (nx >= 0 && ny >= 0 && (nx as usize) < g && (ny as usize) < g)
                .then(|| (iz * g + ny as usize) * g + nx as usize)
        })
    };
    debug_assert_eq!(cells, g * g * gz);
    // A local minimum for certain: no neighbour can be lower. Possibly one:
    // no neighbour is lower for certain.
    let certain: Vec<usize> = (0..cells)
        .filter(|&i| neighbours(i).all(|j| bounds[j].0 >= bounds[i].1))
        .collect();
    let mut candidates: Vec<usize> = (0..cells)
        .filter(|&i| neighbours(i).all(|j| bounds[j].1 >= bounds[i].0))
        .collect();
    if certain.len() >= count {
        // The `count` lowest minima cost at most the count-th lowest upper
        // bound of the certain ones.
        let mut uppers: Vec<f64> = certain.iter().map(|&i| bounds[i].1).collect();
        uppers.sort_by(f64::total_cmp);
        let threshold = uppers[count - 1];
        candidates.retain(|&i| bounds[i].0 <= threshold);
    }
    let mut minima: Vec<(usize, f64)> = Vec::new();
    for &i in &candidates {
        let c = cache.exact_cost(i, samples);
        let lower_neighbour = neighbours(i).any(|j| cache.exact_cost(j, samples) < c);
        if !lower_neighbour {
            minima.push((i, c));
        }
    }
    // Stable: equal costs stay in cell order.
    minima.sort_by(|a, b| a.1.total_cmp(&b.1));
    let mut chosen: Vec<usize> = minima.into_iter().take(count).map(|(i, _)| i).collect();
    if chosen.len() < count {
        // Every minimum is chosen; the rest are the lowest other cells, each
        // costing at most the count-th lowest upper bound of all.
        let mut uppers: Vec<f64> = bounds.iter().map(|b| b.1).collect();
        uppers.sort_by(f64::total_cmp);
        let threshold = uppers[count.min(cells) - 1];
        let mut lowest: Vec<(usize, f64)> = (0..cells)
            .filter(|&i| bounds[i].0 <= threshold)
            .map(|i| (i, cache.exact_cost(i, samples)))
            .collect();
        lowest.sort_by(|a, b| a.1.total_cmp(&b.1));
        for (i, _) in lowest {
            if chosen.len() >= count {
                break;
            }
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
    }
    chosen
}

/// The eight neighbours of a grid cell in its layer.
const NEIGHBOURS: [(i64, i64); 8] = [
    (-1, -1),
    (-1, 0),
    (-1, 1),
    (0, -1),
    (0, 1),
    (1, -1),
    (1, 0),
    (1, 1),
];

/// Cramér–Rao bound on the horizontal position error, m, for a source at
/// `source` seen from `samples` (in flight order) with shadowing σ, i.i.d. or
/// (with `decorrelation_m`) AR(1)-correlated along the flight:
/// `sqrt(trace([FIM⁻¹]_xy))` of [`FisherInformation`]. `None` when the
/// information matrix is singular (the data carry no position).
pub fn cramer_rao_bound_m(
    samples: &[Sample],
    source: &Point3,
    channel: &ChannelConfig,
    dims: usize,
    decorrelation_m: Option<f64>,
) -> Option<f64> {
    let mut information = FisherInformation::new(*source, channel, dims, decorrelation_m);
    information.add(samples.iter().map(|s| s.position));
    information.horizontal_variance_m2().map(f64::sqrt)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SessionConfig;

    /// Samples along a bent line flown out and back over itself, with noise.
    fn revisiting_samples(channel: &ChannelConfig, source: &Point3) -> Vec<Sample> {
        let mut rng = SeededRng::from_seed(29);
        (0..60)
            .map(|k| {
                // Out along the line for 30 samples, then back over it.
                let t = if k < 30 {
                    k as f64
                } else {
                    (59 - k) as f64 + 0.5
                };
                let position = Point3::new(-200.0 + 12.0 * t, 40.0 + 0.2 * t * t, 50.0);
                let d = position.distance_m(source);
                Sample::new(
                    position,
                    -30.0 - channel.kappa_db(50.0) * d.log10() + 3.0 * rng.standard_normal(),
                )
            })
            .collect()
    }

    /// The all-pairs whitening's cost is the generalised least-squares cost
    /// of the geostatistical model in closed form,
    /// `½·min_P (a − P·1)ᵀ R⁻¹ (a − P·1)` with `R = τI + (1 − τ)exp(−d/L)`
    /// inverted directly, on a flight that crosses its own track; and on a
    /// flight that never comes back (a straight line, where the exponential
    /// part is Markov along the flight) it is the flight-order filter's cost.
    #[test]
    fn the_all_pairs_whitening_is_the_gls_cost() {
        let channel = SessionConfig::default().channel;
        let source = Point3::new(60.0, -90.0, 0.0);
        let structure = ShadowingStructure {
            decorrelation_m: 45.0,
            nugget_fraction: 0.3,
        };
        let samples = revisiting_samples(&channel, &source);
        let problem = ProfiledMlProblem::new(&samples, &channel, 2, 0.0)
            .with_structure(structure, CorrelationPairs::AllPairs);
        let n = samples.len();
        let r = DMatrix::from_fn(n, n, |i, j| {
            let d = samples[i].position.distance_m(&samples[j].position);
            if i == j {
                1.0
            } else {
                (1.0 - structure.nugget_fraction) * (-d / structure.decorrelation_m).exp()
            }
        });
        let r_inverse = r.try_inverse().unwrap();
        let ones = DVector::from_element(n, 1.0);
        for x in [[60.0, -90.0], [-150.0, 200.0], [300.0, 10.0]] {
            let a = problem.implied_power(&x);
            let p = (ones.transpose() * &r_inverse * &a)[(0, 0)]
                / (ones.transpose() * &r_inverse * &ones)[(0, 0)];
            let e = &a - &ones * p;
            let closed_form = 0.5 * (e.transpose() * &r_inverse * &e)[(0, 0)];
            let cost = problem.cost(&x);
            assert!(
                (cost - closed_form).abs() <= 1e-9 * closed_form,
                "at {x:?}: {cost} vs {closed_form}"
            );
            assert!((problem.power_dbm(&x) - p).abs() < 1e-9);
        }
        let flight_order = ProfiledMlProblem::new(&samples, &channel, 2, 0.0)
            .with_structure(structure, CorrelationPairs::FlightOrder);
        let x = [60.0, -90.0];
        assert!(
            (flight_order.cost(&x) - problem.cost(&x)).abs() > 1e-3 * problem.cost(&x),
            "a crossing flight's pairs matter"
        );

        // The same readings flown along a straight line, out only.
        let line: Vec<Sample> = samples[..30]
            .iter()
            .enumerate()
            .map(|(k, s)| {
                Sample::new(
                    Point3::new(-200.0 + 12.0 * k as f64, 40.0, 50.0),
                    s.rssi_dbm,
                )
            })
            .collect();
        let all_pairs = ProfiledMlProblem::new(&line, &channel, 2, 0.0)
            .with_structure(structure, CorrelationPairs::AllPairs);
        let along = ProfiledMlProblem::new(&line, &channel, 2, 0.0)
            .with_structure(structure, CorrelationPairs::FlightOrder);
        for x in [[60.0, -90.0], [-150.0, 200.0]] {
            let (a, b) = (all_pairs.cost(&x), along.cost(&x));
            assert!((a - b).abs() <= 1e-9 * a, "at {x:?}: {a} vs {b}");
        }
    }

    /// The all-pairs whitening's Jacobian is the finite difference of its
    /// residuals (a censored sample among them).
    #[test]
    fn the_all_pairs_jacobian_matches_finite_differences() {
        let channel = SessionConfig::default().channel;
        let source = Point3::new(60.0, -90.0, 0.0);
        let mut samples = revisiting_samples(&channel, &source);
        samples[7].rssi_dbm = -200.0;
        let problem = ProfiledMlProblem::new(&samples, &channel, 2, 0.0)
            .with_sensor_floor(Some(-150.0))
            .with_structure(
                ShadowingStructure {
                    decorrelation_m: 30.0,
                    nugget_fraction: 0.2,
                },
                CorrelationPairs::AllPairs,
            )
            .with_exponent_estimation(true);
        assert_eq!(problem.censored_count(), 1);
        let x = [-20.0, 35.0, 1.1];
        let j = problem.jacobian(&x);
        let h = 1e-6;
        for c in 0..3 {
            let (mut up, mut down) = (x, x);
            up[c] += h;
            down[c] -= h;
            let numeric = (problem.residuals(&up) - problem.residuals(&down)) / (2.0 * h);
            let error = (&numeric - j.column(c)).amax();
            assert!(
                error < 1e-5 * numeric.amax().max(1.0),
                "column {c}: {error}"
            );
        }
    }

    /// The cost with a prefix bound is the cost, bit for bit, wherever it
    /// answers one, and it never gives up on a point whose cost is not above
    /// the bound (i.i.d., AR(1)-whitened, with a nugget, reweighted, with
    /// the exponent estimated under a prior; bounds at and just below the
    /// cost); it does give up on most points far from the samples' optimum,
    /// which is the likelihood scan's saving.
    /// Problems over one 80-sample flight for the prefix-bound tests: i.i.d.,
    /// AR(1), the nugget filter, IRLS weights, the exponent under a prior;
    /// with the ROI and the source.
    fn prefix_test_problems() -> (
        Vec<(&'static str, ProfiledMlProblem)>,
        RegionOfInterest,
        Point3,
    ) {
        let config = SessionConfig::default();
        let (channel, roi) = (config.channel, config.roi);
        let mut rng = SeededRng::from_seed(11);
        let source = Point3::new(120.0, -80.0, 0.0);
        let samples: Vec<Sample> = (0..80)
            .map(|k| {
                let t = k as f64;
                let position =
                    Point3::new(-250.0 + 8.0 * t, 60.0 + 3.0 * (t * 0.3).sin() * 40.0, 100.0);
                let d = position.distance_m(&source);
                Sample::new(
                    position,
                    -30.0 - channel.kappa_db(100.0) * d.log10() + 4.0 * rng.standard_normal(),
                )
            })
            .collect();
        let base = ProfiledMlProblem::new(&samples, &channel, 2, roi.z_min_m);
        let mut weighted = base.clone();
        weighted.set_weights(
            (0..samples.len())
                .map(|k| 0.2 + (k % 5) as f64 * 0.3)
                .collect(),
        );
        let problems = vec![
            ("iid", base.clone()),
            ("ar1", base.clone().with_decorrelation(Some(30.0))),
            ("nugget", base.clone().with_correlation(Some(30.0), 0.4)),
            ("weighted", weighted),
            (
                "exponent",
                base.clone()
                    .with_exponent_estimation(true)
                    .with_exponent_prior(Some(0.2), 4.0),
            ),
            (
                "short nugget",
                ProfiledMlProblem::new(&samples[..40], &channel, 2, roi.z_min_m)
                    .with_correlation(Some(30.0), 0.4),
            ),
        ];
        (problems, roi, source)
    }

    /// The 15 × 15 grid over `roi` the prefix and screen tests evaluate,
    /// at exponent scale 0.9.
    fn test_grid_points(roi: &RegionOfInterest) -> impl Iterator<Item = [f64; 3]> + '_ {
        (0..15).flat_map(move |iy| {
            (0..15).map(move |ix| {
                [
                    roi.x_min_m + (roi.x_max_m - roi.x_min_m) * ix as f64 / 14.0,
                    roi.y_min_m + (roi.y_max_m - roi.y_min_m) * iy as f64 / 14.0,
                    0.9,
                ]
            })
        })
    }

    /// The structured sandwich skips `transform` exactly where it is the
    /// identity: an i.i.d. unweighted problem leaves every vector as it is,
    /// bit for bit, and each whitening or weighting is seen as not the identity.
    #[test]
    fn transform_is_identity_only_where_it_changes_nothing() {
        let (problems, _, _) = prefix_test_problems();
        let v = DVector::from_fn(problems[0].1.len(), |k, _| 1.0 + 0.37 * k as f64);
        for (name, problem) in &problems {
            let expected = matches!(*name, "iid" | "exponent");
            assert_eq!(problem.transform_is_identity(), expected, "{name}");
            if expected {
                let same = problem.transform(v.clone());
                assert!(
                    same.iter()
                        .zip(v.iter())
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{name}"
                );
            }
        }
    }

    /// The Jacobian's in-place projection of an i.i.d. unweighted fit has
    /// the bits of the general one (transform, zeroing, projection), at
    /// every point of a grid, with and without the exponent's column.
    #[test]
    fn the_plain_projection_has_the_bits_of_the_general_one() {
        let (problems, roi, _) = prefix_test_problems();
        let mut compared = 0;
        for (name, problem) in problems.iter().filter(|(_, p)| p.transform_is_identity()) {
            for x in test_grid_points(&roi) {
                let g = problem.implied_jacobian(&x);
                let (mut plain, mut general) = (g.clone(), g);
                problem.project_plain_columns(&mut plain);
                problem.project_columns(&mut general, &x, false);
                assert!(
                    plain
                        .iter()
                        .zip(general.iter())
                        .all(|(a, b)| a.to_bits() == b.to_bits()),
                    "{name} at {x:?}"
                );
                compared += 1;
            }
        }
        assert!(compared > 50, "{compared} points compared");
    }

    #[test]
    fn the_cost_with_a_prefix_bound_is_the_cost_or_above_the_bound() {
        let (problems, roi, source) = prefix_test_problems();
        let problems = &problems[..5];
        let (mut checked, mut far, mut pruned_far) = (0, 0, 0);
        for (name, problem) in problems {
            let best = problem.cost(&[source.x_m, source.y_m, 1.0]);
            for x in test_grid_points(&roi) {
                let cost = problem.cost(&x);
                for bound in [cost, cost * (1.0 - 1e-6), cost - 1e-9, cost * 0.5] {
                    match problem.cost_unless_above(&x, bound) {
                        Some(c) => assert_eq!(c.to_bits(), cost.to_bits(), "{name} at {x:?}"),
                        None => assert!(
                            cost > bound,
                            "{name}: {cost} at {x:?} given up on below {bound}"
                        ),
                    }
                    checked += 1;
                }
                // A scan's bound is a little above the best cost.
                if cost > 1.6 * best {
                    far += 1;
                    if problem.cost_unless_above(&x, 1.2 * best).is_none() {
                        pruned_far += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 5 * 15 * 15 * 4);
        eprintln!("{pruned_far} of {far} far points pruned");
        assert!(far > 100, "only {far} far points");
        assert!(
            2 * pruned_far > far,
            "pruned only {pruned_far} of {far} far points"
        );
    }

    /// The screen's verdict at the one point `x`.
    fn screened_at(
        problem: &ProfiledMlProblem,
        x: &[f64],
        bound: f64,
        screen: &RegionScreen,
    ) -> ScreenedCost {
        let [verdict] = problem.screened_costs_unless_above([problem.point(x)], x, bound, screen);
        verdict
    }

    #[test]
    fn the_screened_cost_holds_the_exact_cost_or_is_above_the_bound() {
        let (problems, roi, source) = prefix_test_problems();
        let (mut far, mut decided_far) = (0, 0);
        let mut widest: f64 = 0.0;
        for (name, problem) in &problems {
            let best = problem.cost(&[source.x_m, source.y_m, 1.0]);
            let screen = RegionScreen::new(problem, &roi, 0.9).unwrap();
            for x in test_grid_points(&roi) {
                let cost = problem.cost(&x);
                for bound in [
                    cost,
                    cost * (1.0 - 1e-6),
                    cost * 0.5,
                    2.0 * cost,
                    1.2 * best,
                ] {
                    match screened_at(problem, &x, bound, &screen) {
                        ScreenedCost::Above => assert!(
                            cost > bound,
                            "{name}: {cost} at {x:?} screened out below {bound}"
                        ),
                        ScreenedCost::Between(lower, upper) => {
                            assert!(
                                lower <= cost && cost <= upper,
                                "{name} at {x:?}: {lower} {cost} {upper}"
                            );
                            widest = widest.max((upper - lower) / (1.0 + cost));
                        }
                    }
                }
                if cost > 1.6 * best {
                    far += 1;
                    let verdict = screened_at(problem, &x, 1.2 * best, &screen);
                    if matches!(verdict, ScreenedCost::Above) {
                        decided_far += 1;
                    }
                }
            }
        }
        // Each row's bound holds the rows' difference itself (the shift aside:
        // unshifted rows), not only the costs made of them.
        for (name, problem) in &problems {
            let screen = RegionScreen::new(problem, &roi, 1.0).unwrap();
            for k in 0..40 {
                let at = [-600.0 + 30.0 * k as f64, 500.0 - 25.0 * k as f64, 1.0];
                let p = problem.point(&at);
                let exact = problem.transform(problem.implied_power(&at));
                let screened: Vec<f64> = (0..problem.len())
                    .map(|j| {
                        let d = problem.positions[j].distance_m(&p).max(MIN_DISTANCE_M);
                        problem.rssi_dbm[j] + problem.kappa_db[j] * log10_of_root(d * d)
                    })
                    .collect();
                let screened = problem.transform(DVector::from_vec(screened));
                let mut previous = 0.0;
                for (j, (a, b)) in exact.iter().zip(screened.iter()).enumerate() {
                    let row_bound = (screen.prefix_error_sq[j] - previous).sqrt();
                    previous = screen.prefix_error_sq[j];
                    assert!(
                        (a - b).abs() <= row_bound,
                        "{name}, row {j}: {a} {b} {row_bound:e}"
                    );
                }
            }
        }
        // Tight, and deciding the far points without their exact cost.
        assert!(widest < 1e-6, "widest relative bound {widest:e}");
        assert!(far > 100 && 2 * decided_far > far, "{decided_far} of {far}");
        // Censored samples and a factor over every pair are not screened.
        let (_, problem) = &problems[0];
        let mut censored = problem.clone();
        censored.censored[3] = true;
        assert!(RegionScreen::new(&censored, &roi, 1.0).is_none());
    }

    /// The likelihood-region factor by the whole scan: every point in grid
    /// order, each with its exact cost.
    fn full_scan_widening(
        problem: &ProfiledMlProblem,
        x: &[f64],
        c: &DMatrix<f64>,
        naive: &DMatrix<f64>,
        sigma_db: f64,
        roi: &RegionOfInterest,
        points: usize,
    ) -> f64 {
        let chi_square = chi_square_2d(ELLIPSE_PROBABILITY);
        let h = c.view((0, 0), (2, 2)).into_owned();
        let inverse = h.clone().try_inverse().unwrap();
        let f = ((h[(0, 0)] + h[(1, 1)]) / (naive[(0, 0)] + naive[(1, 1)])).max(1.0);
        let threshold = 0.5 * sigma_db * sigma_db * chi_square * f;
        let best = problem.cost(x);
        let mut at = x.to_vec();
        let mut widest = chi_square;
        for iy in 0..points {
            for ix in 0..points {
                let u = ix as f64 / (points - 1) as f64;
                let v = iy as f64 / (points - 1) as f64;
                at[0] = roi.x_min_m + u * (roi.x_max_m - roi.x_min_m);
                at[1] = roi.y_min_m + v * (roi.y_max_m - roi.y_min_m);
                match problem.cost_unless_above(&at, best + threshold) {
                    None => continue,
                    Some(cost) if cost - best > threshold => continue,
                    Some(_) => {}
                }
                let d = nalgebra::Vector2::new(at[0] - x[0], at[1] - x[1]);
                let m = (d.transpose() * inverse.fixed_view::<2, 2>(0, 0) * d)[(0, 0)];
                if m.is_finite() {
                    widest = widest.max(m);
                }
            }
        }
        widest / chi_square
    }

    /// Readings of a 5 × 8 hover grid 15 m apart at 10 m, about 380 m
    /// from the source, under 8 dB of shadowing, one of them 15 dB high (a
    /// reflection): they tell little of where the source is, but the fit
    /// finds a sharp minimum under the high reading.
    fn uninformative_samples(channel: &ChannelConfig, source: &Point3, seed: u64) -> Vec<Sample> {
        let mut rng = SeededRng::from_seed(seed);
        let high = (rng.uniform() * 40.0) as usize;
        (0..40)
            .map(|k| {
                let position = Point3::new(
                    -30.0 + 15.0 * (k % 5) as f64,
                    200.0 + 15.0 * (k / 5) as f64,
                    10.0,
                );
                let d = position.distance_m(source);
                let reflection = if k == high { 15.0 } else { 0.0 };
                Sample::new(
                    position,
                    -30.0 - channel.kappa_db(10.0) * d.log10()
                        + 8.0 * rng.standard_normal()
                        + reflection,
                )
            })
            .collect()
    }

    /// The fit without the mass widening of [`uninformative_samples`] of
    /// `seed` about a source at (−20, −130) m: its problem, estimate, σ and
    /// naive covariance, a likelihood nearly flat over much of the ROI.
    fn flat_likelihood(seed: u64) -> (ProfiledMlProblem, [f64; 3], f64, DMatrix<f64>) {
        let mut config = SessionConfig::default();
        config.batch.likelihood_mass_points_per_axis = None;
        let (channel, roi) = (config.channel, config.roi);
        let samples = uninformative_samples(&channel, &Point3::new(-20.0, -130.0, 0.0), seed);
        let fit = estimate_batch(
            &samples,
            BatchSolverConfig::from_session(&config),
            &[],
            &mut SeededRng::from_seed(seed),
        );
        let problem = ProfiledMlProblem::new(&samples, &channel, 2, roi.z_min_m);
        let x = [fit.estimate.x_m, fit.estimate.y_m, 1.0];
        let sigma_db = fit.residual_sigma_db.unwrap();
        let naive = parameter_covariance(&problem, &x, sigma_db).unwrap();
        (problem, x, sigma_db, naive)
    }

    /// The mass widening's factor on the default 16-point grid when the
    /// covariance, and what it allows for the noise, is the naive one.
    fn mass_factor_at_curvature(
        problem: &ProfiledMlProblem,
        x: &[f64],
        naive: &DMatrix<f64>,
        sigma_db: f64,
        roi: &RegionOfInterest,
    ) -> f64 {
        let scan = RegionScan {
            roi,
            points: 16,
            screened: true,
        };
        let tempering = MassTempering {
            noise: naive,
            naive,
        };
        likelihood_mass_widening(problem, x, naive, &tempering, sigma_db, &scan)
    }

    /// The share of the likelihood's mass, `exp(−[cost(p) − cost(x)]/σ²)`
    /// summed over a fine grid of the ROI, that the ellipse of `c` scaled
    /// by `factor` holds (the oracle of the likelihood-mass widening).
    fn mass_share_held(
        problem: &ProfiledMlProblem,
        x: &[f64],
        c: &DMatrix<f64>,
        sigma_db: f64,
        roi: &RegionOfInterest,
        factor: f64,
    ) -> f64 {
        const FINE: usize = 301;
        let inverse = c.view((0, 0), (2, 2)).into_owned().try_inverse().unwrap();
        let radius = factor * chi_square_2d(ELLIPSE_PROBABILITY);
        let best = problem.cost(x);
        let (mut total, mut held) = (0.0, 0.0);
        let mut at = x.to_vec();
        for iy in 0..FINE {
            for ix in 0..FINE {
                let step =
                    |i: usize, lo: f64, hi: f64| lo + (hi - lo) * i as f64 / (FINE - 1) as f64;
                (at[0], at[1]) = (
                    step(ix, roi.x_min_m, roi.x_max_m),
                    step(iy, roi.y_min_m, roi.y_max_m),
                );
                let w = (-(problem.cost(&at) - best) / (sigma_db * sigma_db)).exp();
                total += w;
                let d = nalgebra::Vector2::new(at[0] - x[0], at[1] - x[1]);
                if (d.transpose() * &inverse * d)[(0, 0)] <= radius {
                    held += w;
                }
            }
        }
        held / total
    }

    /// Where the samples say little, the likelihood is nearly flat over
    /// much of the ROI and peaks sharply among them: the likelihood-ratio
    /// region around the peak holds a small share of the likelihood's
    /// mass, and the mass widening's ellipse holds 95 % of it (93–97 %), as
    /// a fine grid's sum tells (its rings and 16-point grid against
    /// 301 × 301 exact costs).
    #[test]
    fn the_mass_widening_holds_95_percent_of_the_likelihoods_mass() {
        let roi = SessionConfig::default().roi;
        let mut widened = 0;
        for seed in 1..=30 {
            let (problem, x, sigma_db, naive) = flat_likelihood(seed);
            let scan = |points| RegionScan {
                roi: &roi,
                points,
                screened: true,
            };
            let mass = mass_factor_at_curvature(&problem, &x, &naive, sigma_db, &roi);
            let ratio =
                likelihood_region_widening(&problem, &x, &naive, &naive, sigma_db, &scan(32));
            let held = mass_share_held(&problem, &x, &naive, sigma_db, &roi, mass);
            let held_by_ratio = mass_share_held(&problem, &x, &naive, sigma_db, &roi, ratio);
            // Every ellipse holds at least 93 % of the mass; a widened one
            // at most 97 %.
            assert!(
                held >= 0.93,
                "seed {seed}: factor {mass} holds {held} of the mass"
            );
            assert!(
                mass == 1.0 || held <= 0.97,
                "seed {seed}: factor {mass} holds {held} of the mass"
            );
            if mass > 2.0 * ratio && held_by_ratio < 0.8 {
                widened += 1;
            }
        }
        // 4 of these 30 (seeded): the rest have a likelihood-ratio region
        // as wide, or a likelihood with nothing to widen for.
        assert!(
            widened >= 4,
            "only {widened} of 30 likelihoods are flat enough to tell"
        );
    }

    /// Over the 30 seeded flat likelihoods of [`flat_likelihood`], each
    /// case's widened ellipse (`factor_and_held` gives its factor and the
    /// share of the exact mass it holds, `None` to skip the seed) holds at
    /// least `min_held` of the mass, and at most 97 % where it widens; at
    /// least 20 widen.
    fn assert_mass_held(min_held: f64, mut factor_and_held: impl FnMut(u64) -> Option<(f64, f64)>) {
        let mut widened = 0;
        for seed in 1..=30 {
            let Some((factor, held)) = factor_and_held(seed) else {
                continue;
            };
            assert!(
                held >= min_held,
                "seed {seed}: factor {factor} holds {held} of the mass"
            );
            if factor > 1.0 {
                widened += 1;
                assert!(
                    held <= 0.97,
                    "seed {seed}: factor {factor} holds {held} of the mass"
                );
            }
        }
        assert!(widened >= 20, "only {widened} of 30 widened");
    }

    /// A covariance wider than the tempered likelihood's own curvature (an
    /// allowance for the exponent's bias, here the naive one with twice
    /// its standard deviation along x) still gets the factor that makes
    /// its ellipse hold 95 % of the mass (93–97 %, where it widens), not a
    /// wider one: the rings follow the likelihood, so its mode is counted
    /// whole however much wider the ellipse is.
    #[test]
    fn the_mass_widening_of_a_wider_covariance_holds_95_percent_of_the_mass() {
        let roi = SessionConfig::default().roi;
        let scan = RegionScan {
            roi: &roi,
            points: 16,
            screened: true,
        };
        assert_mass_held(0.93, |seed| {
            let (problem, x, sigma_db, naive) = flat_likelihood(seed);
            let stretch = DMatrix::from_diagonal(&DVector::from_vec(vec![2.0, 1.0]));
            let wider = &stretch * &naive * &stretch;
            let tempering = MassTempering {
                noise: &naive,
                naive: &naive,
            };
            let factor =
                likelihood_mass_widening(&problem, &x, &wider, &tempering, sigma_db, &scan);
            let held = mass_share_held(&problem, &x, &wider, sigma_db, &roi, factor);
            Some((factor, held))
        });
    }

    /// Read at a point that is not the cost's minimum (as the whitened cost
    /// is at the i.i.d. fit's estimate), the likelihood is higher elsewhere
    /// than there: those points weigh more than the point itself, and the
    /// ellipse about it still holds 95 % of the mass (92–97 %: the mode,
    /// 150 m away, is summed on the coarse grid, not in the rings; weighed
    /// no more than the point itself, it held up to 97.6 %).
    #[test]
    fn the_mass_widening_about_a_point_off_the_minimum_holds_95_percent_of_the_mass() {
        let roi = SessionConfig::default().roi;
        assert_mass_held(0.92, |seed| {
            let (problem, x, sigma_db, naive) = flat_likelihood(seed);
            let off = [x[0] + 120.0, x[1] - 90.0, x[2]];
            if !(roi.x_min_m..=roi.x_max_m).contains(&off[0])
                || !(roi.y_min_m..=roi.y_max_m).contains(&off[1])
            {
                return None;
            }
            let factor = mass_factor_at_curvature(&problem, &off, &naive, sigma_db, &roi);
            let held = mass_share_held(&problem, &off, &naive, sigma_db, &roi, factor);
            Some((factor, held))
        });
    }

    /// Where the samples pin the source down, the likelihood's mass lies
    /// in its mode and the mass widening leaves the ellipse as it is.
    #[test]
    fn the_mass_widening_leaves_a_sharp_likelihood_alone() {
        // The rings end at χ²₂(0.999) and have χ²₂(0.95) as a boundary.
        let radii = MASS_RING_RADII_SQ;
        assert!((radii[3] - chi_square_2d(ELLIPSE_PROBABILITY)).abs() < 1e-12);
        assert!((radii[radii.len() - 1] - chi_square_2d(0.999)).abs() < 1e-12);
        let config = SessionConfig::default();
        let (channel, roi) = (config.channel, config.roi);
        let source = Point3::new(30.0, -40.0, 0.0);
        let mut rng = SeededRng::from_seed(5);
        // Loops of 24 and 48 hovers 60 m and 150 m out, about the source,
        // 3 dB of shadowing.
        let samples: Vec<Sample> = (0..72)
            .map(|k| {
                let (n, radius_m, j) = if k < 24 {
                    (24, 60.0, k)
                } else {
                    (48, 150.0, k - 24)
                };
                let a = j as f64 * std::f64::consts::TAU / n as f64;
                let position = Point3::new(radius_m * a.cos(), radius_m * a.sin(), 40.0);
                let d = position.distance_m(&source);
                Sample::new(
                    position,
                    -30.0 - channel.kappa_db(40.0) * d.log10() + 3.0 * rng.standard_normal(),
                )
            })
            .collect();
        let problem = ProfiledMlProblem::new(&samples, &channel, 2, roi.z_min_m);
        let fit = estimate_batch(
            &samples,
            BatchSolverConfig::from_session(&config),
            &[],
            &mut SeededRng::from_seed(1),
        );
        let x = [fit.estimate.x_m, fit.estimate.y_m, 1.0];
        let sigma_db = fit.residual_sigma_db.unwrap();
        let naive = parameter_covariance(&problem, &x, sigma_db).unwrap();
        let factor = mass_factor_at_curvature(&problem, &x, &naive, sigma_db, &roi);
        assert!((1.0..1.05).contains(&factor), "factor {factor}");
        let held = mass_share_held(&problem, &x, &naive, sigma_db, &roi, 1.0);
        assert!(
            (0.93..=0.97).contains(&held),
            "the ellipse holds {held} of the mass"
        );
    }

    #[test]
    fn the_scalar_mahalanobis_distance_is_nalgebras() {
        let mut rng = SeededRng::from_seed(6883);
        for _ in 0..20_000 {
            let mut draw = || rng.normal(0.0, 1.0) * 10f64.powf(rng.uniform_in(-4.0, 4.0));
            let a = DMatrix::from_fn(2, 2, |_, _| draw());
            let d = nalgebra::Vector2::new(draw(), draw());
            let theirs = (d.transpose() * a.fixed_view::<2, 2>(0, 0) * d)[(0, 0)];
            let ours = Mahalanobis2::new(&a).squared(d[0], d[1]);
            assert_eq!(ours.to_bits(), theirs.to_bits(), "{a} {d}");
        }
    }

    /// A covariance tilted off the axes with `variance_m2` along x, and the
    /// naive one it exceeds by a quarter: the screened scans' test cases.
    fn tilted_covariance(variance_m2: f64) -> (DMatrix<f64>, DMatrix<f64>) {
        let c = DMatrix::from_row_slice(
            2,
            2,
            &[
                variance_m2,
                0.3 * variance_m2,
                0.3 * variance_m2,
                1.5 * variance_m2,
            ],
        );
        let naive = &c * 0.8;
        (c, naive)
    }

    /// The likelihood-mass widening with its grid screened is the exact
    /// scan's, bit for bit, whatever share of the grid the cutoff leaves.
    #[test]
    fn the_screened_mass_scan_gives_the_exact_scans_factor() {
        let (problems, roi, source) = prefix_test_problems();
        let (mut widened, mut beyond_cutoff) = (0, 0);
        for (name, problem) in &problems {
            let x = [source.x_m + 15.0, source.y_m - 10.0, 1.0];
            let screened = RegionScreen::new(problem, &roi, problem.exponent_scale(&x)).is_some();
            for (variance_m2, sigma_db) in [(100.0, 4.0), (900.0, 8.0), (2500.0, 16.0), (40.0, 2.0)]
            {
                let (c, naive) = tilted_covariance(variance_m2);
                let tempering = MassTempering {
                    noise: &c,
                    naive: &naive,
                };
                let factor = |screened| {
                    let scan = RegionScan {
                        roi: &roi,
                        points: 16,
                        screened,
                    };
                    likelihood_mass_widening(problem, &x, &c, &tempering, sigma_db, &scan)
                };
                let exact = factor(false);
                assert_eq!(
                    factor(true).to_bits(),
                    exact.to_bits(),
                    "{name}, {variance_m2} m², {sigma_db} dB"
                );
                if exact > 1.0 {
                    widened += 1;
                }
                // Points above the cutoff (25 units tempered by f = 1.25)
                // on a 15 × 15 grid: the screen has points to rule out.
                let cutoff = problem.cost(&x) + MASS_CUTOFF_TEMPERED * sigma_db * sigma_db * 1.25;
                if screened {
                    beyond_cutoff += test_grid_points(&roi)
                        .filter(|p| problem.cost(&[p[0], p[1], x[2]]) > cutoff)
                        .count();
                }
            }
        }
        assert!(widened >= 4, "only {widened} factors above 1");
        assert!(
            beyond_cutoff > 1000,
            "only {beyond_cutoff} points for the screen to rule out"
        );
    }

    #[test]
    fn the_screened_region_scan_gives_the_exact_scans_factor() {
        let (problems, roi, source) = prefix_test_problems();
        let (mut widened, mut just_outside) = (0, 0);
        for (name, problem) in &problems {
            let x = [source.x_m + 15.0, source.y_m - 10.0, 1.0];
            for (variance_m2, sigma_db) in [(100.0, 4.0), (900.0, 4.0), (2500.0, 6.0), (40.0, 2.0)]
            {
                let (c, naive) = tilted_covariance(variance_m2);
                let factor = |screened| {
                    let scan = RegionScan {
                        roi: &roi,
                        points: 32,
                        screened,
                    };
                    likelihood_region_widening(problem, &x, &c, &naive, sigma_db, &scan)
                };
                let exact = full_scan_widening(problem, &x, &c, &naive, sigma_db, &roi, 32);
                assert_eq!(
                    factor(true).to_bits(),
                    exact.to_bits(),
                    "{name}, {variance_m2} m²"
                );
                assert_eq!(
                    factor(false).to_bits(),
                    exact.to_bits(),
                    "{name}, {variance_m2} m²"
                );
                if exact > 1.0 {
                    widened += 1;
                }
                // Points just outside the region: a screen that let them in
                // would widen the factor.
                let threshold =
                    0.5 * sigma_db * sigma_db * chi_square_2d(ELLIPSE_PROBABILITY) * 1.25;
                let best = problem.cost(&x);
                for iy in 0..32 {
                    for ix in 0..32 {
                        let at = [
                            roi.x_min_m + (roi.x_max_m - roi.x_min_m) * ix as f64 / 31.0,
                            roi.y_min_m + (roi.y_max_m - roi.y_min_m) * iy as f64 / 31.0,
                            1.0,
                        ];
                        let excess = problem.cost(&at) - best - threshold;
                        if excess > 0.0 && excess < 0.5 * threshold {
                            just_outside += 1;
                        }
                    }
                }
            }
        }
        assert!(
            widened >= 6,
            "only {widened} scans widened: the test decides nothing"
        );
        assert!(
            just_outside >= 20,
            "only {just_outside} points near the regions' edges"
        );
    }

    /// The grid sums give the profiled cost of [`ProfiledMlProblem`] at every
    /// cell, i.i.d. and whitened, and the same bits whether summed at once or
    /// leg by leg.
    #[test]
    fn grid_sums_equal_the_profiled_cost_at_every_cell() {
        let config = SessionConfig::default();
        let (channel, roi) = (config.channel, config.roi);
        let mut rng = SeededRng::from_seed(3);
        let samples: Vec<Sample> = (0..40)
            .map(|k| {
                let t = k as f64;
                Sample::new(
                    Point3::new(-200.0 + 9.0 * t, 50.0 + 4.0 * t, 100.0),
                    -60.0 + 3.0 * rng.standard_normal(),
                )
            })
            .collect();
        for decorrelation_m in [None, Some(40.0)] {
            let (lower, upper) = roi.bounds();
            let layout = GridLayout {
                channel,
                points_per_axis: 7,
                lower,
                upper,
                z_fixed_m: roi.z_min_m,
                decorrelation_m,
                sensor_floor_dbm: None,
            };
            let mut at_once = GridCache::default();
            at_once.update(&samples, layout.clone());
            // Every cell's exact sums kept from the first leg on, then added
            // to leg by leg.
            let mut by_leg = GridCache::default();
            by_leg.update(&samples[..10], layout.clone());
            by_leg.exact_costs(&samples[..10]);
            for n in (20..=samples.len()).step_by(10) {
                by_leg.update(&samples[..n], layout.clone());
            }
            let problem = ProfiledMlProblem::new(&samples, &channel, 2, roi.z_min_m)
                .with_decorrelation(decorrelation_m);
            let costs = at_once.exact_costs(&samples);
            let leg_costs = by_leg.exact_costs(&samples);
            assert_eq!(costs.len(), 49);
            let points = (0..at_once.screened.len()).map(|i| at_once.screened.point(i));
            for (point, (cost, leg_cost)) in points.zip(costs.iter().zip(leg_costs)) {
                let exact = problem.cost(&[point.x_m, point.y_m]);
                assert!(
                    (cost - exact).abs() <= 1e-9 * exact.max(1.0),
                    "{cost} vs {exact}"
                );
                assert_eq!(cost.to_bits(), leg_cost.to_bits());
            }
        }
    }

    /// Samples over `roi` for the grid tests: noise-free, noisy or flat,
    /// some of them repeated, some below a floor.
    fn grid_test_samples(rng: &mut SeededRng, roi: &RegionOfInterest, kind: usize) -> Vec<Sample> {
        let channel = ChannelConfig::default();
        let source = Point3::new(
            rng.uniform_in(roi.x_min_m - 200.0, roi.x_max_m + 200.0),
            rng.uniform_in(roi.y_min_m - 200.0, roi.y_max_m + 200.0),
            0.0,
        );
        let count = 3 + (rng.uniform() * 80.0) as usize;
        let mut samples: Vec<Sample> = (0..count)
            .map(|_| {
                let p = Point3::new(
                    rng.uniform_in(roi.x_min_m, roi.x_max_m),
                    rng.uniform_in(roi.y_min_m, roi.y_max_m),
                    rng.uniform_in(20.0, 120.0),
                );
                let r = match kind % 3 {
                    0 => channel.mean_rssi_dbm(-20.0, &source, &p),
                    1 => channel.mean_rssi_dbm(-20.0, &source, &p) + 6.0 * rng.standard_normal(),
                    _ => -70.0,
                };
                Sample::new(p, r)
            })
            .collect();
        if kind.is_multiple_of(2) {
            let again: Vec<Sample> = samples.iter().take(4).copied().collect();
            samples.extend(again);
        }
        samples
    }

    fn grid_test_layout(rng: &mut SeededRng, roi: &RegionOfInterest, kind: usize) -> GridLayout {
        let (lower, upper) = roi.bounds();
        GridLayout {
            channel: ChannelConfig::default(),
            points_per_axis: 2 + (rng.uniform() * 14.0) as usize,
            lower,
            upper,
            z_fixed_m: roi.z_min_m,
            decorrelation_m: (kind % 4 < 2).then(|| rng.uniform_in(10.0, 300.0)),
            sensor_floor_dbm: kind.is_multiple_of(5).then_some(-80.0),
        }
    }

    #[test]
    fn screened_bounds_hold_the_exact_cost_at_every_cell() {
        let mut rng = SeededRng::from_seed(4711);
        let roi = RegionOfInterest::ground(-400.0, 500.0, -300.0, 350.0);
        let mut widest: f64 = 0.0;
        for kind in 0..40 {
            let samples = grid_test_samples(&mut rng, &roi, kind);
            let layout = grid_test_layout(&mut rng, &roi, kind);
            let mut cache = GridCache::default();
            // In two steps, as a session's legs add to the sums.
            let half = samples.len() / 2;
            cache.update(&samples[..half], layout.clone());
            cache.update(&samples, layout);
            for i in 0..cache.screened.len() {
                let (lower, upper) = cache.bound.cost_bounds(&cache.screened.sums(i));
                let exact = cache.exact_cost(i, &samples);
                assert!(
                    lower <= exact && exact <= upper,
                    "{kind}: {lower} {exact} {upper}"
                );
                widest = widest.max((upper - lower) / (1.0 + exact));
            }
        }
        // Tight enough to leave almost every cell to the screen alone.
        assert!(widest < 1e-6, "widest relative bound {widest:e}");
    }

    /// Every field of a cell's sums, as bits.
    fn sum_bits(c: &CellSums) -> [u64; 8] {
        [
            c.point.x_m.to_bits(),
            c.point.y_m.to_bits(),
            c.point.z_m.to_bits(),
            c.shift_dbm.to_bits(),
            c.previous_db.to_bits(),
            c.vv.to_bits(),
            c.uv.to_bits(),
            c.uu.to_bits(),
        ]
    }

    /// Each cell's screened sums, kept one array per quantity, are those of
    /// [`CellSums::add`] with the bounded logarithm of that cell's distance
    /// to each sample, bit for bit, on the widest lanes, after each of two
    /// steps as a session's legs add to them.
    #[test]
    fn the_screened_cells_have_the_bits_of_cell_sums() {
        let mut rng = SeededRng::from_seed(4717);
        let roi = RegionOfInterest::ground(-400.0, 500.0, -300.0, 350.0);
        let min_squared = MIN_DISTANCE_M * MIN_DISTANCE_M;
        let mut cells = 0;
        for kind in 0..40 {
            let samples = grid_test_samples(&mut rng, &roi, kind);
            let layout = grid_test_layout(&mut rng, &roi, kind);
            let mut cache = GridCache::default();
            for upto in [samples.len() / 2, samples.len()] {
                cache.update_on_widest_lanes(&samples[..upto], layout.clone());
                for (i, point) in layout.cells().into_iter().enumerate() {
                    let mut reference = CellSums::at(point);
                    let mut last_observed = None;
                    for sample in &samples[..upto] {
                        if let Some(row) = layout.row(sample, &mut last_observed) {
                            let p = &sample.position;
                            let (dx, dy, dz) =
                                (point.x_m - p.x_m, point.y_m - p.y_m, point.z_m - p.z_m);
                            let squared = (dx * dx + dy * dy + dz * dz).max(min_squared);
                            reference.add(&row, log10_of_root(squared));
                        }
                    }
                    let screened = cache.screened.sums(i);
                    assert_eq!(
                        sum_bits(&screened),
                        sum_bits(&reference),
                        "{kind}, cell {i}: {screened:?} against {reference:?}"
                    );
                    cells += 1;
                }
            }
        }
        assert!(cells > 2000, "only {cells} cells compared");
    }

    /// The grid sums on AVX2 (where this processor has it) are the
    /// baseline build's, bit for bit, after each of two steps (half the
    /// samples, then all), as a session's legs add to them.
    #[test]
    fn the_grid_sums_have_their_bits_on_the_widest_lanes() {
        if !simd::has_wider_lanes() {
            eprintln!("this processor has no AVX2: both paths are the baseline's");
        }
        let mut rng = SeededRng::from_seed(4713);
        let roi = RegionOfInterest::ground(-400.0, 500.0, -300.0, 350.0);
        let mut cells = 0;
        for kind in 0..40 {
            let samples = grid_test_samples(&mut rng, &roi, kind);
            let layout = grid_test_layout(&mut rng, &roi, kind);
            let half = samples.len() / 2;
            let (mut baseline, mut widest) = (GridCache::default(), GridCache::default());
            for upto in [half, samples.len()] {
                simd::baseline_lanes(GridUpdate {
                    cache: &mut baseline,
                    samples: &samples[..upto],
                    layout: layout.clone(),
                });
                widest.update_on_widest_lanes(&samples[..upto], layout.clone());
                assert_eq!(baseline.screened.len(), widest.screened.len());
                for i in 0..baseline.screened.len() {
                    let (a, b) = (baseline.screened.sums(i), widest.screened.sums(i));
                    assert_eq!(sum_bits(&a), sum_bits(&b), "{kind}: {a:?} against {b:?}");
                    cells += 1;
                }
                assert_eq!(
                    format!("{:?}", baseline.bound),
                    format!("{:?}", widest.bound)
                );
            }
        }
        assert!(cells > 2000, "only {cells} cells compared");
    }

    /// The region scan's screened costs on AVX2 (where this processor has
    /// it) are the baseline build's, bit for bit.
    #[test]
    fn the_screened_costs_have_their_bits_on_the_widest_lanes() {
        if !simd::has_wider_lanes() {
            eprintln!("this processor has no AVX2: both paths are the baseline's");
        }
        let (problems, roi, source) = prefix_test_problems();
        let bits = |verdicts: [ScreenedCost; SCAN_LANES]| {
            verdicts.map(|v| match v {
                ScreenedCost::Above => None,
                ScreenedCost::Between(lower, upper) => Some((lower.to_bits(), upper.to_bits())),
            })
        };
        let (mut compared, mut above) = (0, 0);
        for (name, problem) in &problems {
            let scale = problem.exponent_scale(&[source.x_m, source.y_m, 0.9]);
            let Some(screen) = RegionScreen::new(problem, &roi, scale) else {
                continue;
            };
            let best = problem.cost(&[source.x_m, source.y_m, 0.9]);
            let points: Vec<[f64; 3]> = test_grid_points(&roi).collect();
            for chunk in points.chunks_exact(SCAN_LANES) {
                let x = chunk[0];
                let lanes: [Point3; SCAN_LANES] = std::array::from_fn(|lane| {
                    problem.point(&[chunk[lane][0], chunk[lane][1], x[2]])
                });
                for bound in [1.2 * best, problem.cost(&x), f64::INFINITY] {
                    let kernel = || ScreenedLanes::<SCAN_LANES> {
                        problem,
                        points: lanes,
                        x: &x,
                        bound,
                        screen: &screen,
                    };
                    let baseline = bits(simd::baseline_lanes(kernel()));
                    let widest = bits(simd::widest_lanes(kernel()));
                    assert_eq!(baseline, widest, "{name} at {chunk:?} below {bound}");
                    above += baseline.iter().filter(|v| v.is_none()).count();
                    compared += SCAN_LANES;
                }
            }
        }
        // Every problem screened: every whole chunk of the 225 points, three bounds.
        assert_eq!(
            compared,
            problems.len() * (225 / SCAN_LANES) * SCAN_LANES * 3
        );
        assert!(above > 100, "only {above} points screened out");
    }

    /// The starts of the exact grid: every cell's exact cost, the local
    /// minima in cell order sorted by cost, then the lowest other cells.
    fn exact_grid_starts(costs: &[f64], g: usize, gz: usize, count: usize) -> Vec<usize> {
        let index = |ix: usize, iy: usize, iz: usize| (iz * g + iy) * g + ix;
        let mut minima = Vec::new();
        for iz in 0..gz {
            for iy in 0..g {
                for ix in 0..g {
                    let c = costs[index(ix, iy, iz)];
                    let lower_neighbour = NEIGHBOURS.iter().any(|(dx, dy)| {
                        let (nx, ny) = (ix as i64 + dx, iy as i64 + dy);
                        nx >= 0
                            && ny >= 0
                            && (nx as usize) < g
                            && (ny as usize) < g
                            && costs[index(nx as usize, ny as usize, iz)] < c
                    });
                    if !lower_neighbour {
                        minima.push(index(ix, iy, iz));
                    }
                }
            }
        }
        let by_cost = |a: &usize, b: &usize| costs[*a].total_cmp(&costs[*b]);
        minima.sort_by(by_cost);
        let mut chosen: Vec<usize> = minima.into_iter().take(count).collect();
        let mut all: Vec<usize> = (0..costs.len()).collect();
        all.sort_by(by_cost);
        for i in all {
            if chosen.len() >= count {
                break;
            }
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
        chosen
    }

    #[test]
    fn grid_starts_are_those_of_the_exact_grid() {
        let mut rng = SeededRng::from_seed(8088);
        let mut exact_share = 0.0;
        let mut layers_tried = false;
        for kind in 0..120 {
            let roi = if kind % 7 == 3 {
                layers_tried = true;
                RegionOfInterest {
                    x_min_m: -300.0,
                    x_max_m: 300.0,
                    y_min_m: -300.0,
                    y_max_m: 300.0,
                    z_min_m: 0.0,
                    z_max_m: 60.0,
                }
            } else {
                RegionOfInterest::ground(-300.0, 300.0, -250.0, 300.0)
            };
            let samples = grid_test_samples(&mut rng, &roi, kind);
            let layout = grid_test_layout(&mut rng, &roi, kind);
            let (g, gz) = (layout.points_per_axis, layout.z_layers());
            let count = (rng.uniform() * 20.0) as usize;
            let mut cache = GridCache::default();
            cache.update(&samples, layout.clone());
            let chosen = lowest_cells(&mut cache, &samples, g, gz, count);
            exact_share += cache.exact.len() as f64 / cache.screened.len() as f64;
            let mut reference = GridCache::default();
            reference.update(&samples, layout);
            let costs = reference.exact_costs(&samples);
            assert_eq!(
                chosen,
                exact_grid_starts(&costs, g, gz, count),
                "case {kind}"
            );
        }
        assert!(layers_tried);
        // What the screen saves: on average most cells never need their exact cost.
        assert!(
            exact_share / 120.0 < 0.6,
            "exact share {}",
            exact_share / 120.0
        );
    }
}
