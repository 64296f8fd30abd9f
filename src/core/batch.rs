//! Maximum likelihood over every sample of a session (ALGORITHM.md §7), its
//! covariance, and the Cramér–Rao bound.
//!
//! `min_{θ,P} Σ_k (R_k − P + κ_k·log10 d_k(θ))²` with `P` profiled out:
//! `P*(θ) = mean_k(R_k + κ_k·log10 d_k)`, so the residual is the centred
//! `R + g(θ)`, `g_k = κ_k·log10 d_k`, and its exact Jacobian is the centred
//! `∂g/∂θ` (variable projection). At the optimum this equals LM on `(θ, P)`.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::channel::MIN_DISTANCE_M;
use super::config::{BatchConfig, ChannelConfig, GlobalStart, LmConfig, PsoConfig};
use super::geometry::{Covariance, Point3, RegionOfInterest, Sample};
use super::lm::{self, ResidualModel};
use super::pso;
use super::rng::SeededRng;

/// The profiled least-squares problem over all samples.
#[derive(Debug, Clone)]
pub struct ProfiledMlProblem {
    positions: Vec<Point3>,
    rssi_dbm: Vec<f64>,
    kappa_db: Vec<f64>,
    dims: usize,
    z_fixed_m: f64,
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
        }
    }

    fn point(&self, x: &[f64]) -> Point3 {
        Point3::new(
            x[0],
            x[1],
            if self.dims > 2 { x[2] } else { self.z_fixed_m },
        )
    }

    /// `R_k + κ_k·log10 d_k(θ)`: each sample's implied `P`.
    fn implied_power(&self, x: &[f64]) -> DVector<f64> {
        let p = self.point(x);
        DVector::from_iterator(
            self.positions.len(),
            self.positions
                .iter()
                .zip(&self.rssi_dbm)
                .zip(&self.kappa_db)
                .map(|((pos, r), k)| r + k * p.distance_m(pos).max(MIN_DISTANCE_M).log10()),
        )
    }

    /// The profiled power `P*(θ)`, dBm.
    pub fn power_dbm(&self, x: &[f64]) -> f64 {
        self.implied_power(x).mean()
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
        let implied = self.implied_power(x);
        let mean = implied.mean();
        implied.add_scalar(-mean)
    }

    fn jacobian(&self, x: &[f64]) -> DMatrix<f64> {
        let p = self.point(x);
        let n = self.positions.len();
        let mut j = DMatrix::zeros(n, self.dims);
        for (k, pos) in self.positions.iter().enumerate() {
            let d2 = p.distance_m(pos).max(MIN_DISTANCE_M).powi(2);
            let scale = self.kappa_db[k] / std::f64::consts::LN_10 / d2;
            let delta = [p.x_m - pos.x_m, p.y_m - pos.y_m, p.z_m - pos.z_m];
            for c in 0..self.dims {
                j[(k, c)] = scale * delta[c];
            }
        }
        for c in 0..self.dims {
            let mean = j.column(c).mean();
            for k in 0..n {
                j[(k, c)] -= mean;
            }
        }
        j
    }
}

/// A batch solve, reported in full.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchEstimate {
    pub estimate: Point3,
    /// The profiled lumped power `P*`, dBm.
    pub power_dbm: f64,
    /// `½ Σ e_k²` at the estimate, dB².
    pub cost: f64,
    /// Residual standard deviation `sqrt(Σe²/(n − p))`, dB (`None` without spare samples).
    pub residual_sigma_db: Option<f64>,
    /// `σ²(JᵀJ)⁻¹` with the configured σ, m²; `None` when singular.
    pub covariance: Option<Covariance>,
    /// LM runs made (one per start).
    pub starts: usize,
    /// Cost evaluations of the global start plus LM evaluations.
    pub evaluations: usize,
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

/// Solve the batch ML problem. `extra_starts` (e.g. the previous estimate)
/// get an LM run of their own beside the global start's.
pub fn estimate_batch(
    samples: &[Sample],
    config: BatchSolverConfig<'_>,
    extra_starts: &[Point3],
    rng: &mut SeededRng,
) -> BatchEstimate {
    let dims = config.roi.search_dims();
    let problem = ProfiledMlProblem::new(samples, config.channel, dims, config.roi.z_min_m);
    let (lower, upper) = config.roi.bounds();
    let (mut starts, mut evaluations) = match config.batch.global_start {
        GlobalStart::GridMultistart => grid_starts(&problem, &lower, &upper, config.batch),
        GlobalStart::Pso => {
            let r = pso::minimise(|x| problem.cost(x), &lower, &upper, config.pso, rng);
            (vec![r.best], r.evaluations)
        }
    };
    for s in extra_starts {
        let v: Vec<f64> = config
            .roi
            .clamp(s)
            .to_vector(dims)
            .iter()
            .copied()
            .collect();
        starts.push(v);
    }
    let mut best: Option<lm::LmReport> = None;
    for start in &starts {
        let r = lm::refine(&problem, start, &lower, &upper, config.lm);
        evaluations += r.evaluations;
        if best.as_ref().is_none_or(|b| r.cost < b.cost) {
            best = Some(r);
        }
    }
    let best = best.unwrap_or_else(|| {
        let centre: Vec<f64> = config
            .roi
            .centre()
            .to_vector(dims)
            .iter()
            .copied()
            .collect();
        lm::refine(&problem, &centre, &lower, &upper, config.lm)
    });
    let x = &best.estimate;
    let n = problem.len();
    let free = dims + 1;
    let residual_sigma_db = (n > free).then(|| (2.0 * best.cost / (n - free) as f64).sqrt());
    let covariance = ml_covariance(&problem, x, config.channel.shadowing_sigma_db);
    BatchEstimate {
        estimate: Point3::from_vector(&DVector::from_column_slice(x), config.roi.z_min_m),
        power_dbm: problem.power_dbm(x),
        cost: best.cost,
        residual_sigma_db,
        covariance,
        starts: starts.len(),
        evaluations,
    }
}

/// `σ²(JᵀJ)⁻¹` of the profiled problem at `x`.
pub fn ml_covariance(problem: &ProfiledMlProblem, x: &[f64], sigma_db: f64) -> Option<Covariance> {
    let j = problem.jacobian(x);
    let cov = (j.transpose() * &j).try_inverse()? * sigma_db.powi(2);
    let c = Covariance::from_matrix(&cov);
    (c.is_finite() && (0..c.dims).all(|d| cov[(d, d)] > 0.0)).then_some(c)
}

/// Grid over the box; LM starts at the lowest local minima of the grid, then
/// the lowest cells, `multistarts` in all.
fn grid_starts(
    problem: &ProfiledMlProblem,
    lower: &[f64],
    upper: &[f64],
    config: &BatchConfig,
) -> (Vec<Vec<f64>>, usize) {
    let g = config.grid_points_per_axis.max(2);
    let dims = lower.len();
    let gz = if dims > 2 { (g / 3).max(2) } else { 1 };
    let axis = |d: usize, i: usize, count: usize| {
        if count == 1 {
            0.5 * (lower[d] + upper[d])
        } else {
            lower[d] + (upper[d] - lower[d]) * i as f64 / (count - 1) as f64
        }
    };
    let index = |ix: usize, iy: usize, iz: usize| (iz * g + iy) * g + ix;
    let mut costs = vec![f64::INFINITY; g * g * gz];
    let mut points = vec![Vec::new(); g * g * gz];
    for iz in 0..gz {
        for iy in 0..g {
            for ix in 0..g {
                let mut x = vec![axis(0, ix, g), axis(1, iy, g)];
                if dims > 2 {
                    x.push(axis(2, iz, gz));
                }
                let i = index(ix, iy, iz);
                costs[i] = problem.cost(&x);
                points[i] = x;
            }
        }
    }
    let mut minima = Vec::new();
    for iz in 0..gz {
        for iy in 0..g {
            for ix in 0..g {
                let c = costs[index(ix, iy, iz)];
                let mut is_min = true;
                for (dx, dy) in [
                    (-1i64, -1i64),
                    (-1, 0),
                    (-1, 1),
                    (0, -1),
                    (0, 1),
                    (1, -1),
                    (1, 0),
                    (1, 1),
                ] {
                    let (nx, ny) = (ix as i64 + dx, iy as i64 + dy);
                    if nx >= 0
                        && ny >= 0
                        && (nx as usize) < g
                        && (ny as usize) < g
                        && costs[index(nx as usize, ny as usize, iz)] < c
                    {
                        is_min = false;
                        break;
                    }
                }
                if is_min {
                    minima.push(index(ix, iy, iz));
                }
            }
        }
    }
    let by_cost = |a: &usize, b: &usize| costs[*a].total_cmp(&costs[*b]);
    minima.sort_by(by_cost);
    let mut chosen: Vec<usize> = minima.into_iter().take(config.multistarts).collect();
    if chosen.len() < config.multistarts {
        let mut all: Vec<usize> = (0..costs.len()).collect();
        all.sort_by(by_cost);
        for i in all {
            if chosen.len() >= config.multistarts {
                break;
            }
            if !chosen.contains(&i) {
                chosen.push(i);
            }
        }
    }
    (
        chosen.into_iter().map(|i| points[i].clone()).collect(),
        costs.len(),
    )
}

/// Cramér–Rao bound on the horizontal position error, m, for a source at
/// `source` seen from `samples` with i.i.d. shadowing σ: `θ = (x, y[, z], P)`,
/// `G_k = ∂μ_k/∂θ`, `FIM = GᵀG/σ²`, bound `= sqrt(trace([FIM⁻¹]_xy))`.
/// `None` when the information matrix is singular (the data carry no position).
pub fn cramer_rao_bound_m(
    samples: &[Sample],
    source: &Point3,
    channel: &ChannelConfig,
    dims: usize,
) -> Option<f64> {
    let n = samples.len();
    let mut g = DMatrix::zeros(n, dims + 1);
    for (k, s) in samples.iter().enumerate() {
        let kappa = channel.kappa_db(s.position.z_m);
        let d2 = source.distance_m(&s.position).max(MIN_DISTANCE_M).powi(2);
        let delta = [
            source.x_m - s.position.x_m,
            source.y_m - s.position.y_m,
            source.z_m - s.position.z_m,
        ];
        for c in 0..dims {
            g[(k, c)] = -kappa / std::f64::consts::LN_10 * delta[c] / d2;
        }
        g[(k, dims)] = 1.0;
    }
    let sigma2 = channel.shadowing_sigma_db.powi(2);
    let fim = g.transpose() * &g / sigma2;
    let inv = fim.try_inverse()?;
    let t = inv[(0, 0)] + inv[(1, 1)];
    (t.is_finite() && t > 0.0).then(|| t.sqrt())
}
