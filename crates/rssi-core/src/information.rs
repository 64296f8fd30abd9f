//! Fisher information of a source position from where the samples were taken:
//! the Cramér–Rao bound of the batch estimator, and what the
//! information-driven planner minimises.
//!
//! The parameters are `θ = (x, y[, z], P)`; a sample at `p` has
//! `∂μ/∂θ = (−κ(h)/ln10 · (θ − p)/d², 1)`. Under correlated shadowing along
//! the flight (AR(1), or with a white share the Kalman filter of its
//! correlated part) the rows are whitened as the estimator whitens its
//! residuals, so `FIM = GᵀΣ⁻¹G` (tests/core_oracles.rs checks both against
//! the dense covariance). Every sample counts as a measurement: sensor-floor
//! censoring, which the estimator handles, is not modelled here.

use nalgebra::DMatrix;

use super::channel::{MIN_DISTANCE_M, innovation_std, shadowing_correlation};
use super::config::ChannelConfig;
use super::geometry::Point3;

/// The parameters: up to three coordinates and the lumped power.
const MAX_PARAMETERS: usize = 4;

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
    matrix: [[f64; MAX_PARAMETERS]; MAX_PARAMETERS],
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
        let kappa = self.channel.kappa_db(sensor.z_m);
        let d2 = self.source.distance_m(sensor).max(MIN_DISTANCE_M).powi(2);
        let delta = [
            self.source.x_m - sensor.x_m,
            self.source.y_m - sensor.y_m,
            self.source.z_m - sensor.z_m,
        ];
        let mut g = [0.0; MAX_PARAMETERS];
        for c in 0..self.dims {
            g[c] = -kappa / std::f64::consts::LN_10 * delta[c] / d2;
        }
        g[self.dims] = 1.0;
        g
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
