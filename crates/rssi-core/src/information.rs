//! Fisher information of a source position from where the samples were taken:
//! the Cramér–Rao bound of the batch estimator, and what the
//! information-driven planner minimises.
//!
//! The parameters are `θ = (x, y[, z], P)`; a sample at `p` has
//! `∂μ/∂θ = (−κ(h)/ln10 · (θ − p)/d², 1)`. Under correlated shadowing along
//! the flight (AR(1), or with a white share the Kalman filter of its
//! correlated part) the rows are whitened as the estimator whitens its
//! residuals, so `FIM = GᵀΣ⁻¹G` (tests/core_oracles.rs checks both against
//! the dense covariance). A fit that does not whiten is as precise as its
//! sandwich covariance under the structure ([`PlainFitCovariance`]), which
//! the planner minimises for it instead. Every sample counts as a
//! measurement: sensor-floor censoring, which the estimator handles, is not
//! modelled here.

use nalgebra::DMatrix;

use super::channel::{MIN_DISTANCE_M, innovation_std, shadowing_correlation};
use super::config::ChannelConfig;
use super::geometry::Point3;

/// The parameters: up to three coordinates and the lumped power.
const MAX_PARAMETERS: usize = 4;

/// A matrix over the parameters (the leading `dims + 1` rows and columns used).
type ParameterMatrix = [[f64; MAX_PARAMETERS]; MAX_PARAMETERS];

/// `∂μ/∂θ` of a sample at `sensor` for a source at `source`: the first
/// `dims` coordinates, then 1 for the lumped power.
fn mean_gradient(
    source: &Point3,
    channel: &ChannelConfig,
    dims: usize,
    sensor: &Point3,
) -> [f64; MAX_PARAMETERS] {
    let kappa = channel.kappa_db(sensor.z_m);
    let d2 = source.distance_m(sensor).max(MIN_DISTANCE_M).powi(2);
    let delta = [
        source.x_m - sensor.x_m,
        source.y_m - sensor.y_m,
        source.z_m - sensor.z_m,
    ];
    let mut g = [0.0; MAX_PARAMETERS];
    for c in 0..dims {
        g[c] = -kappa / std::f64::consts::LN_10 * delta[c] / d2;
    }
    g[dims] = 1.0;
    g
}

/// `trace([M]_xy)` of the `n × n` leading block inverse-sandwich
/// `A⁻¹ B A⁻¹`, times `sigma2`; `None` when `A` is singular.
fn sandwich_horizontal_variance(
    a: &ParameterMatrix,
    b: &ParameterMatrix,
    n: usize,
    sigma2: f64,
) -> Option<f64> {
    let a = DMatrix::from_fn(n, n, |r, c| a[r][c]);
    let b = DMatrix::from_fn(n, n, |r, c| b[r][c]);
    let a_inv = a.try_inverse()?;
    let m = &a_inv * b * &a_inv;
    let t = sigma2 * (m[(0, 0)] + m[(1, 1)]);
    (t.is_finite() && t > 0.0).then_some(t)
}

/// The covariance of the plain least-squares fit (i.i.d. residuals) of
/// samples whose shadowing is correlated, `σ²(τ δ_ij + (1 − τ) exp(−d_ij/d_c))`
/// over every pair: `A⁻¹ B A⁻¹` with `A = GᵀG` and `B = GᵀCG`, `C` that
/// correlation (the sandwich). This, not the whitened information
/// `GᵀΣ⁻¹G`, is how precise a fit that does not whiten is: the whitened
/// information credits the differences of neighbouring readings, which
/// only a whitening fit uses.
#[derive(Debug, Clone)]
pub struct PlainFitCovariance {
    source: Point3,
    channel: ChannelConfig,
    dims: usize,
    decorrelation_m: f64,
    nugget_fraction: f64,
    positions: Vec<Point3>,
    gradients: Vec<[f64; MAX_PARAMETERS]>,
    /// `GᵀG` (unscaled).
    bread: ParameterMatrix,
    /// `GᵀCG`, `C` the correlation matrix of the samples.
    meat: ParameterMatrix,
}

impl PlainFitCovariance {
    /// No samples yet, for a source at `source`, under a structure of
    /// decorrelation distance `decorrelation_m` and white share `nugget_fraction`.
    pub fn new(
        source: Point3,
        channel: &ChannelConfig,
        dims: usize,
        decorrelation_m: f64,
        nugget_fraction: f64,
    ) -> Self {
        Self {
            source,
            channel: *channel,
            dims: dims.clamp(2, 3),
            decorrelation_m: decorrelation_m.max(f64::MIN_POSITIVE),
            nugget_fraction: nugget_fraction.clamp(0.0, 1.0),
            positions: Vec::new(),
            gradients: Vec::new(),
            bread: [[0.0; MAX_PARAMETERS]; MAX_PARAMETERS],
            meat: [[0.0; MAX_PARAMETERS]; MAX_PARAMETERS],
        }
    }

    fn parameters(&self) -> usize {
        self.dims + 1
    }

    /// Correlation of two distinct samples' shadowing.
    fn correlation(&self, a: &Point3, b: &Point3) -> f64 {
        (1.0 - self.nugget_fraction) * shadowing_correlation(a, b, self.decorrelation_m)
    }

    /// The correlations of each of `new` with every sample added so far and
    /// with those of `new` before it, row by row (row `i`: `len() + i`
    /// values). They depend on the positions only, so one table serves
    /// every source position of [`Self::horizontal_variance_with_m2`].
    pub fn correlations(&self, new: &[Point3]) -> Vec<f64> {
        let mut table = Vec::with_capacity(new.len() * (self.positions.len() + new.len()));
        for (i, p) in new.iter().enumerate() {
            table.extend(self.positions.iter().map(|q| self.correlation(p, q)));
            table.extend(new[..i].iter().map(|q| self.correlation(p, q)));
        }
        table
    }

    /// Add samples taken at `positions`.
    pub fn add(&mut self, positions: &[Point3]) {
        let table = self.correlations(positions);
        self.add_with_correlations(positions, &table);
    }

    /// [`Self::add`] with `table` = [`Self::correlations`] of `positions`
    /// (computed once for every source position of the same samples).
    pub fn add_with_correlations(&mut self, positions: &[Point3], table: &[f64]) {
        let gradients = self.gradients_at(positions);
        let (bread, meat) = self.with(positions, &gradients, table);
        self.bread = bread;
        self.meat = meat;
        self.positions.extend_from_slice(positions);
        self.gradients.extend(gradients);
    }

    /// `∂μ/∂θ` of a sample at each of `positions`.
    fn gradients_at(&self, positions: &[Point3]) -> Vec<[f64; MAX_PARAMETERS]> {
        positions
            .iter()
            .map(|p| mean_gradient(&self.source, &self.channel, self.dims, p))
            .collect()
    }

    /// `GᵀG` and `GᵀCG` with `new` added (`new_gradients` = [`Self::gradients_at`]
    /// of `new`), `table` from [`Self::correlations`] (a table of another
    /// length is computed afresh instead).
    fn with(
        &self,
        new: &[Point3],
        new_gradients: &[[f64; MAX_PARAMETERS]],
        table: &[f64],
    ) -> (ParameterMatrix, ParameterMatrix) {
        let expected =
            new.len() * self.positions.len() + new.len() * new.len().saturating_sub(1) / 2;
        let own;
        let table = if table.len() == expected {
            table
        } else {
            own = self.correlations(new);
            &own
        };
        let n = self.parameters();
        let (mut bread, mut meat) = (self.bread, self.meat);
        let mut offset = 0;
        for (i, g) in new_gradients.iter().enumerate() {
            let row = &table[offset..offset + self.gradients.len() + i];
            offset += row.len();
            // h = Σ_j c_ij g_j over the samples before this one.
            let mut h = [0.0; MAX_PARAMETERS];
            for (c, gj) in row
                .iter()
                .zip(self.gradients.iter().chain(new_gradients[..i].iter()))
            {
                for k in 0..n {
                    h[k] += c * gj[k];
                }
            }
            for r in 0..n {
                for k in 0..n {
                    bread[r][k] += g[r] * g[k];
                    meat[r][k] += g[r] * g[k] + g[r] * h[k] + h[r] * g[k];
                }
            }
        }
        (bread, meat)
    }

    /// `trace([Cov]_xy)`, m², of the plain fit of the samples so far and
    /// `new` (`table` = [`Self::correlations`] of `new`); `None` when singular.
    pub fn horizontal_variance_with_m2(&self, new: &[Point3], table: &[f64]) -> Option<f64> {
        let (bread, meat) = self.with(new, &self.gradients_at(new), table);
        sandwich_horizontal_variance(&bread, &meat, self.parameters(), self.sigma2())
    }

    /// `trace([Cov]_xy)`, m², of the plain fit of the samples so far.
    pub fn horizontal_variance_m2(&self) -> Option<f64> {
        sandwich_horizontal_variance(&self.bread, &self.meat, self.parameters(), self.sigma2())
    }

    fn sigma2(&self) -> f64 {
        self.channel
            .shadowing_sigma_db
            .powi(2)
            .max(f64::MIN_POSITIVE)
    }
}

/// Fisher information accumulated sample by sample, in flight order.
#[derive(Debug, Clone)]
pub struct FisherInformation {
    source: Point3,
    channel: ChannelConfig,
    /// Coordinates estimated (2 or 3); the lumped power is the last parameter.
    dims: usize,
    decorrelation_m: Option<f64>,
    /// White share of the shadowing variance (0: the AR(1) model).
    nugget_fraction: f64,
    matrix: ParameterMatrix,
    /// The previous sample and its unwhitened gradient (for the AR(1) whitening).
    previous: Option<(Point3, [f64; MAX_PARAMETERS])>,
    /// With a white share: the previous sample, the filtered correlated
    /// part of each gradient component and its posterior variance (the
    /// Kalman filter the batch fit whitens its residuals with).
    filter: Option<(Point3, [f64; MAX_PARAMETERS], f64)>,
}

impl FisherInformation {
    /// No samples yet, for a source at `source`; `decorrelation_m`: `None` for i.i.d. shadowing.
    pub fn new(
        source: Point3,
        channel: &ChannelConfig,
        dims: usize,
        decorrelation_m: Option<f64>,
    ) -> Self {
        Self {
            source,
            channel: *channel,
            dims: dims.clamp(2, 3),
            decorrelation_m: decorrelation_m.filter(|d| *d > 0.0),
            nugget_fraction: 0.0,
            matrix: [[0.0; MAX_PARAMETERS]; MAX_PARAMETERS],
            previous: None,
            filter: None,
        }
    }

    /// Shadowing of covariance `σ²(τ δ_ij + (1 − τ) exp(−d_ij/d_c))` along
    /// the flight, `τ = nugget_fraction` (0–1): the rows are whitened by the
    /// innovations of the Kalman filter of the correlated part, as the batch
    /// fit whitens its residuals. 0 is the AR(1) model of [`Self::new`].
    pub fn with_nugget(mut self, nugget_fraction: f64) -> Self {
        self.nugget_fraction = nugget_fraction.clamp(0.0, 1.0);
        self
    }

    fn parameters(&self) -> usize {
        self.dims + 1
    }

    fn gradient(&self, sensor: &Point3) -> [f64; MAX_PARAMETERS] {
        mean_gradient(&self.source, &self.channel, self.dims, sensor)
    }

    /// Add samples taken at `positions`, continuing the flight of those added before.
    pub fn add(&mut self, positions: impl IntoIterator<Item = Point3>) {
        let n = self.parameters();
        let sigma2 = self
            .channel
            .shadowing_sigma_db
            .powi(2)
            .max(f64::MIN_POSITIVE);
        for p in positions {
            let g = self.gradient(&p);
            let mut row = g;
            let tau = self.nugget_fraction;
            if let (Some(d), true) = (self.decorrelation_m, tau > 0.0) {
                let (rho, mut state, posterior) = match self.filter {
                    Some((previous, state, posterior)) => {
                        (shadowing_correlation(&previous, &p, d), state, posterior)
                    }
                    None => (0.0, [0.0; MAX_PARAMETERS], 0.0),
                };
                let prior = rho * rho * posterior + (1.0 - rho * rho) * (1.0 - tau);
                let innovation = prior + tau;
                let gain = prior / innovation;
                for c in 0..n {
                    let predicted = rho * state[c];
                    let surprise = g[c] - predicted;
                    state[c] = predicted + gain * surprise;
                    row[c] = surprise / innovation.sqrt();
                }
                self.filter = Some((p, state, (1.0 - gain) * prior));
            } else if let (Some((previous, g_previous)), Some(d)) =
                (self.previous, self.decorrelation_m)
            {
                let rho = shadowing_correlation(&previous, &p, d);
                let innovation = innovation_std(rho);
                for c in 0..n {
                    row[c] = (g[c] - rho * g_previous[c]) / innovation;
                }
            }
            self.previous = Some((p, g));
            for r in 0..n {
                for c in 0..n {
                    self.matrix[r][c] += row[r] * row[c] / sigma2;
                }
            }
        }
    }

    /// `trace([FIM⁻¹]_xy)`, m²: the Cramér–Rao bound of the horizontal error
    /// variance; `None` when the information is singular.
    pub fn horizontal_variance_m2(&self) -> Option<f64> {
        let n = self.parameters();
        let fim = DMatrix::from_fn(n, n, |r, c| self.matrix[r][c]);
        let inv = fim.try_inverse()?;
        let t = inv[(0, 0)] + inv[(1, 1)];
        (t.is_finite() && t > 0.0).then_some(t)
    }
}
