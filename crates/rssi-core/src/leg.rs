//! The paper's per-leg estimate: distance ratios solved by PSO then LM
//! (docs/METHOD.md §2), with the mirror ambiguity resolved against a prior.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::channel::MIN_DISTANCE_M;
use super::config::{ChannelConfig, LegEstimatorConfig, LmConfig, PsoConfig};
use super::geometry::{Covariance, Point3, RegionOfInterest, Sample};
use super::lm::{self, LmStop, ResidualModel};
use super::pso::{self, PsoStop};
use super::rng::SeededRng;
use super::simd;

/// Residuals `r_j(x) = ‖x − p_j‖/‖x − p_1‖ − ρ_j`, `j = 2..n`, with
/// `ρ_j = 10^((R_1 − R_j)/κ)`.
#[derive(Debug, Clone)]
pub struct DistanceRatioProblem {
    positions: Vec<Point3>,
    /// The positions again, one array per axis, so the cost's distance loop
    /// runs over contiguous values the compiler vectorises.
    east_m: Vec<f64>,
    north_m: Vec<f64>,
    up_m: Vec<f64>,
    ratios: Vec<f64>,
    dims: usize,
    z_fixed_m: f64,
}

impl DistanceRatioProblem {
    /// `dims` = 2 searches (x, y) with the source height fixed at `z_fixed_m`; 3 searches (x, y, z).
    pub fn new(samples: &[Sample], kappa_db: f64, dims: usize, z_fixed_m: f64) -> Self {
        let r1 = samples[0].rssi_dbm;
        Self {
            positions: samples.iter().map(|s| s.position).collect(),
            east_m: samples.iter().map(|s| s.position.x_m).collect(),
            north_m: samples.iter().map(|s| s.position.y_m).collect(),
            up_m: samples.iter().map(|s| s.position.z_m).collect(),
            ratios: samples[1..]
                .iter()
                .map(|s| 10f64.powf((r1 - s.rssi_dbm) / kappa_db))
                .collect(),
            dims,
            z_fixed_m,
        }
    }

    pub fn ratios(&self) -> &[f64] {
        &self.ratios
    }

    fn point(&self, x: &[f64]) -> Point3 {
        Point3::new(
            x[0],
            x[1],
            if self.dims > 2 { x[2] } else { self.z_fixed_m },
        )
    }

    fn unit_and_distance(&self, x: &Point3, k: usize) -> ([f64; 3], f64) {
        let p = &self.positions[k];
        let d = x.distance_m(p).max(MIN_DISTANCE_M);
        (
            [
                (x.x_m - p.x_m) / d,
                (x.y_m - p.y_m) / d,
                (x.z_m - p.z_m) / d,
            ],
            d,
        )
    }
}

/// Lanes of the unrolled sum of squares: nalgebra's `dot` keeps eight
/// partial sums, and the cost adds its squares in the same order.
const SUM_LANES: usize = 8;

impl DistanceRatioProblem {
    /// The residuals at `x` into `out` (one per ratio).
    fn residuals_into(&self, x: &[f64], out: &mut [f64]) {
        let point = self.point(x);
        let d1 = point.distance_m(&self.positions[0]).max(MIN_DISTANCE_M);
        self.residual_block(&point, d1, 0, out);
    }

    /// Residuals `first..first + out.len()` at `point` into `out`:
    /// `d_j/d_1 − ρ_j`, the distance computed as `Point3::distance_m` does.
    #[inline(always)]
    fn residual_block(&self, point: &Point3, d1: f64, first: usize, out: &mut [f64]) {
        let range = first + 1..first + 1 + out.len();
        let east = &self.east_m[range.clone()];
        let north = &self.north_m[range.clone()];
        let up = &self.up_m[range];
        let ratios = &self.ratios[first..first + out.len()];
        for (i, r) in out.iter_mut().enumerate() {
            let d = ((point.x_m - east[i]).powi(2)
                + (point.y_m - north[i]).powi(2)
                + (point.z_m - up[i]).powi(2))
            .sqrt()
            .max(MIN_DISTANCE_M);
            *r = d / d1 - ratios[i];
        }
    }
}

/// `Σ v²` in the order of nalgebra's `norm_squared` on a dynamic vector:
/// eight partial sums over whole blocks of eight, combined as
/// `(a0 + a4) + (a1 + a5) + (a2 + a6) + (a3 + a7)`, then the tail in turn.
#[derive(Default)]
struct SumOfSquaresInNalgebraOrder {
    partial: [f64; SUM_LANES],
}

impl SumOfSquaresInNalgebraOrder {
    #[inline(always)]
    fn add_block(&mut self, block: &[f64; SUM_LANES]) {
        for (sum, v) in self.partial.iter_mut().zip(block) {
            *sum += v * v;
        }
    }

    /// The total, with `tail` (fewer than eight values) added last.
    #[inline(always)]
    fn finish(self, tail: &[f64]) -> f64 {
        let p = self.partial;
        let mut total = 0.0;
        total += p[0] + p[4];
        total += p[1] + p[5];
        total += p[2] + p[6];
        total += p[3] + p[7];
        for v in tail {
            total += v * v;
        }
        total
    }

    /// `Σ v²` of a whole slice.
    #[cfg(test)]
    fn of(values: &[f64]) -> f64 {
        let mut sum = Self::default();
        let blocks = values.chunks_exact(SUM_LANES);
        let tail = blocks.remainder();
        for block in blocks {
            let mut b = [0.0; SUM_LANES];
            b.copy_from_slice(block);
            sum.add_block(&b);
        }
        sum.finish(tail)
    }
}

impl ResidualModel for DistanceRatioProblem {
    fn residuals(&self, x: &[f64]) -> DVector<f64> {
        let mut r = DVector::zeros(self.ratios.len());
        self.residuals_into(x, r.as_mut_slice());
        r
    }

    /// The default `½‖r‖²` without storing the residuals (the swarm
    /// evaluates it thousands of times per leg): each residual computed as
    /// `residuals` does and summed in nalgebra's order, so the same bits
    /// (test `the_swarm_cost_has_the_bits_of_half_the_squared_residual_norm`).
    /// One lane of [`Self::costs_side_by_side`].
    fn cost(&self, x: &[f64]) -> f64 {
        let [c] = self.costs_side_by_side([x]);
        c
    }

    /// `∂/∂x (d_j/d_1) = (u_j − (d_j/d_1)·u_1)/d_1`, `u_k = (x − p_k)/d_k`.
    fn jacobian(&self, x: &[f64]) -> DMatrix<f64> {
        let point = self.point(x);
        let (u1, d1) = self.unit_and_distance(&point, 0);
        let mut j = DMatrix::zeros(self.ratios.len(), self.dims);
        for row in 0..self.ratios.len() {
            let (uj, dj) = self.unit_and_distance(&point, row + 1);
            let q = dj / d1;
            for c in 0..self.dims {
                j[(row, c)] = (uj[c] - q * u1[c]) / d1;
            }
        }
        j
    }
}

/// Particles the swarm's cost evaluates side by side: independent chains of
/// square roots and divisions the processor overlaps.
const SWARM_LANES: usize = 4;

impl DistanceRatioProblem {
    /// `½‖r‖²` (+∞ where not finite) at `LANES` points side by side, each
    /// point's operations in one lane's order: [`ResidualModel::cost`] is
    /// the one-lane case, so each point's cost has its bits at any width.
    #[inline(always)]
    fn costs_side_by_side<const LANES: usize>(&self, xs: [&[f64]; LANES]) -> [f64; LANES] {
        let points: [Point3; LANES] = std::array::from_fn(|l| self.point(xs[l]));
        let d1: [f64; LANES] =
            std::array::from_fn(|l| points[l].distance_m(&self.positions[0]).max(MIN_DISTANCE_M));
        let m = self.ratios.len();
        let whole = m - m % SUM_LANES;
        let mut sums: [SumOfSquaresInNalgebraOrder; LANES] =
            std::array::from_fn(|_| Default::default());
        let mut blocks = [[0.0; SUM_LANES]; LANES];
        for first in (0..whole).step_by(SUM_LANES) {
            for l in 0..LANES {
                self.residual_block(&points[l], d1[l], first, &mut blocks[l]);
                sums[l].add_block(&blocks[l]);
            }
        }
        let mut costs = [0.0; LANES];
        for (l, sum) in sums.into_iter().enumerate() {
            let tail = &mut blocks[l][..m - whole];
            self.residual_block(&points[l], d1[l], whole, tail);
            let c = 0.5 * sum.finish(tail);
            costs[l] = if c.is_finite() { c } else { f64::INFINITY };
        }
        costs
    }
}

impl pso::SwarmCost for &DistanceRatioProblem {
    fn cost(&self, x: &[f64]) -> f64 {
        ResidualModel::cost(*self, x)
    }

    /// The swarm's particles [`SWARM_LANES`] at a time, the rest one by
    /// one, on the widest lanes the processor has ([`simd::widest_lanes`]).
    fn costs(&self, positions: &[f64], dims: usize, out: &mut [f64]) {
        simd::widest_lanes(SwarmCosts {
            problem: self,
            positions,
            dims,
            out,
        });
    }
}

/// [`pso::SwarmCost::costs`] of the distance-ratio problem as a
/// [`simd::Kernel`]: every cost that of [`ResidualModel::cost`], bit for bit.
struct SwarmCosts<'a> {
    problem: &'a DistanceRatioProblem,
    positions: &'a [f64],
    dims: usize,
    out: &'a mut [f64],
}

impl simd::Kernel for SwarmCosts<'_> {
    type Output = ();

    #[inline(always)]
    fn run(self) {
        let (problem, dims) = (self.problem, self.dims);
        let mut groups = self.positions.chunks_exact(SWARM_LANES * dims);
        let mut costs = self.out.chunks_exact_mut(SWARM_LANES);
        for (xs, group_costs) in (&mut groups).zip(&mut costs) {
            let lanes = std::array::from_fn(|l| &xs[l * dims..(l + 1) * dims]);
            group_costs.copy_from_slice(&problem.costs_side_by_side::<SWARM_LANES>(lanes));
        }
        let rest = groups.remainder().chunks_exact(dims);
        for (x, c) in rest.zip(costs.into_remainder()) {
            let [cost] = problem.costs_side_by_side::<1>([x]);
            *c = cost;
        }
    }
}

/// Everything the per-leg estimator needs from a session's configuration.
#[derive(Debug, Clone, Copy)]
pub struct LegSolverConfig<'a> {
    pub roi: &'a RegionOfInterest,
    pub channel: &'a ChannelConfig,
    pub pso: &'a PsoConfig,
    pub lm: &'a LmConfig,
    pub leg: &'a LegEstimatorConfig,
}

impl<'a> LegSolverConfig<'a> {
    /// The per-leg solver settings of a session configuration.
    pub fn from_session(config: &'a super::config::SessionConfig) -> Self {
        Self {
            roi: &config.roi,
            channel: &config.channel,
            pso: &config.pso,
            lm: &config.lm,
            leg: &config.leg,
        }
    }
}

/// The per-leg solve, reported in full.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LegEstimate {
    pub estimate: Point3,
    /// `½ Σ r_j²` of the distance ratios at the estimate.
    pub cost: f64,
    /// κ used for this leg (from its mean altitude), dB/decade.
    pub kappa_db: f64,
    pub pso_iterations: usize,
    pub pso_stop: PsoStop,
    pub lm_evaluations: usize,
    pub lm_termination: LmStop,
    /// The estimate's mirror image across the leg fits (nearly) as well.
    pub mirror_ambiguous: bool,
    /// The ambiguity was settled by keeping the image nearer the prior (fused) estimate.
    pub ambiguity_resolved: bool,
    /// Covariance of the estimate from the ratio Jacobian and σ (docs/METHOD.md §4's
    /// "per-leg error variance implied by σ and the geometry"); `None` when singular.
    pub covariance: Option<Covariance>,
}

/// Mean altitude of the samples, m.
pub fn mean_altitude_m(samples: &[Sample]) -> f64 {
    samples.iter().map(|s| s.position.z_m).sum::<f64>() / samples.len() as f64
}

/// Estimate the source from one leg. `prior` (the current fused estimate)
/// settles a mirror ambiguity; `rng` drives the swarm.
pub fn estimate_leg(
    samples: &[Sample],
    config: LegSolverConfig<'_>,
    prior: Option<&Point3>,
    rng: &mut SeededRng,
) -> LegEstimate {
    let kappa_db = config.channel.kappa_db(mean_altitude_m(samples));
    let dims = config.roi.search_dims();
    let problem = DistanceRatioProblem::new(samples, kappa_db, dims, config.roi.z_min_m);
    let (lower, upper) = config.roi.bounds();
    let swarm = pso::minimise(&problem, &lower, &upper, config.pso, rng);
    let primary = lm::refine(&problem, &swarm.best, &lower, &upper, config.lm);
    let primary_point = Point3::from_vector(
        &DVector::from_column_slice(&primary.estimate),
        config.roi.z_min_m,
    );

    let mut chosen = primary.clone();
    let mut mirror_ambiguous = false;
    let mut ambiguity_resolved = false;
    if let Some(image) = mirror_across_track(samples, &primary_point) {
        let image_x: Vec<f64> = image.to_vector(dims).iter().copied().collect();
        let inside = image_x
            .iter()
            .enumerate()
            .all(|(d, v)| *v >= lower[d] && *v <= upper[d]);
        if inside
            && image.horizontal_distance_m(&primary_point) > config.leg.mirror_min_separation_m
        {
            let mirrored = lm::refine(&problem, &image_x, &lower, &upper, config.lm);
            let tolerance = config.leg.mirror_rel_tol * primary.cost.max(mirrored.cost) + 1e-12;
            let mirrored_point = Point3::from_vector(
                &DVector::from_column_slice(&mirrored.estimate),
                config.roi.z_min_m,
            );
            if (primary.cost - mirrored.cost).abs() <= tolerance
                && mirrored_point.horizontal_distance_m(&primary_point)
                    > config.leg.mirror_min_separation_m
            {
                mirror_ambiguous = true;
                if let Some(prior) = prior {
                    ambiguity_resolved = true;
                    if mirrored_point.horizontal_distance_m(prior)
                        < primary_point.horizontal_distance_m(prior)
                    {
                        chosen = mirrored;
                    }
                }
            } else if mirrored.cost < primary.cost {
                chosen = mirrored;
            }
        }
    }
    let estimate = Point3::from_vector(
        &DVector::from_column_slice(&chosen.estimate),
        config.roi.z_min_m,
    );
    let covariance = ratio_covariance(
        &problem,
        &chosen.estimate,
        kappa_db,
        config.channel.shadowing_sigma_db,
    );
    LegEstimate {
        estimate,
        cost: chosen.cost,
        kappa_db,
        pso_iterations: swarm.iterations,
        pso_stop: swarm.stop,
        lm_evaluations: primary.evaluations,
        lm_termination: chosen.termination,
        mirror_ambiguous,
        ambiguity_resolved,
        covariance,
    }
}

/// Covariance of a ratio-fit estimate: with `δρ_j ≈ ρ_j·ln10/κ·(ε_1 − ε_j)`,
/// `Cov(ρ) = s²·diag(ρ)(I + 11ᵀ)diag(ρ)`, `s = σ·ln10/κ`, and
/// `Cov(x̃) = (Jᵀ Cov(ρ)⁻¹ J)⁻¹` with `(I + 11ᵀ)⁻¹ = I − 11ᵀ/(m+1)`.
fn ratio_covariance(
    problem: &DistanceRatioProblem,
    x: &[f64],
    kappa_db: f64,
    sigma_db: f64,
) -> Option<Covariance> {
    let j = problem.jacobian(x);
    let predicted = problem.residuals(x) + DVector::from_column_slice(problem.ratios());
    let m = j.nrows();
    let s = sigma_db * std::f64::consts::LN_10 / kappa_db;
    let mut w = j.clone();
    for row in 0..m {
        let rho = predicted[row].max(MIN_DISTANCE_M);
        for c in 0..w.ncols() {
            w[(row, c)] /= rho;
        }
    }
    let col_sums = w.row_sum(); // 1 × dims
    let information =
        (w.transpose() * &w - col_sums.transpose() * &col_sums / (m as f64 + 1.0)) / (s * s);
    let cov = information.try_inverse()?;
    let c = Covariance::from_matrix(&cov);
    (c.is_finite() && (0..c.dims).all(|d| cov[(d, d)] > 0.0)).then_some(c)
}

/// The image of `point` across the horizontal principal axis of the samples.
pub fn mirror_across_track(samples: &[Sample], point: &Point3) -> Option<Point3> {
    let n = samples.len() as f64;
    let cx = samples.iter().map(|s| s.position.x_m).sum::<f64>() / n;
    let cy = samples.iter().map(|s| s.position.y_m).sum::<f64>() / n;
    let (mut sxx, mut sxy, mut syy) = (0.0, 0.0, 0.0);
    for s in samples {
        let dx = s.position.x_m - cx;
        let dy = s.position.y_m - cy;
        sxx += dx * dx;
        sxy += dx * dy;
        syy += dy * dy;
    }
    if sxx + syy <= 0.0 {
        return None;
    }
    let angle = 0.5 * (2.0 * sxy).atan2(sxx - syy);
    let (ty, tx) = angle.sin_cos();
    let vx = point.x_m - cx;
    let vy = point.y_m - cy;
    let along = vx * tx + vy * ty;
    Some(Point3::new(
        cx + 2.0 * along * tx - vx,
        cy + 2.0 * along * ty - vy,
        point.z_m,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_leg(rng: &mut SeededRng, samples: usize) -> Vec<Sample> {
        (0..samples)
            .map(|_| Sample {
                position: Point3::new(
                    rng.uniform_in(-500.0, 500.0),
                    rng.uniform_in(-500.0, 500.0),
                    rng.uniform_in(20.0, 120.0),
                ),
                rssi_dbm: rng.uniform_in(-110.0, -40.0),
                timestamp_s: None,
            })
            .collect()
    }

    #[test]
    fn the_sum_of_squares_has_the_bits_of_nalgebras_norm_squared() {
        let mut rng = SeededRng::from_seed(41);
        for len in 0..40 {
            let values: Vec<f64> = (0..len).map(|_| rng.uniform_in(-3.0, 3.0)).collect();
            let ours = SumOfSquaresInNalgebraOrder::of(&values);
            let theirs = DVector::from_column_slice(&values).norm_squared();
            assert_eq!(ours.to_bits(), theirs.to_bits(), "length {len}");
        }
    }

    /// The swarm's costs side by side, on AVX2 where this processor has it,
    /// are `cost`'s as built for the baseline, bit for bit, for swarms of
    /// every size around the lanes' multiple, a point on the first sample
    /// (the distance floor) among them.
    #[test]
    fn the_swarm_costs_side_by_side_have_the_bits_of_the_cost() {
        use crate::pso::SwarmCost;
        if !simd::has_wider_lanes() {
            eprintln!("this processor has no AVX2: both paths are the baseline's");
        }
        let mut rng = SeededRng::from_seed(43);
        let mut compared = 0;
        for samples in 2..=40 {
            let leg = random_leg(&mut rng, samples);
            for dims in [2, 3] {
                let problem = DistanceRatioProblem::new(&leg, 20.0, dims, 0.0);
                for particles in 1..=2 * SWARM_LANES + 1 {
                    let mut positions: Vec<f64> = (0..particles * dims)
                        .map(|k| match k % 3 {
                            2 => rng.uniform_in(0.0, 50.0),
                            _ => rng.uniform_in(-800.0, 800.0),
                        })
                        .collect();
                    let p = leg[0].position;
                    positions[..dims].copy_from_slice(&[p.x_m, p.y_m, p.z_m][..dims]);
                    let mut costs = vec![f64::NAN; particles];
                    (&problem).costs(&positions, dims, &mut costs);
                    for (x, c) in positions.chunks_exact(dims).zip(&costs) {
                        assert_eq!(
                            c.to_bits(),
                            problem.cost(x).to_bits(),
                            "{samples} samples, {dims} dims, {particles} particles, x = {x:?}"
                        );
                        compared += 1;
                    }
                }
            }
        }
        assert_eq!(compared, 39 * 2 * (1..=2 * SWARM_LANES + 1).sum::<usize>());
    }

    #[test]
    fn the_swarm_cost_has_the_bits_of_half_the_squared_residual_norm() {
        let mut rng = SeededRng::from_seed(42);
        for samples in 2..=70 {
            let leg = random_leg(&mut rng, samples);
            for dims in [2, 3] {
                let problem = DistanceRatioProblem::new(&leg, 20.0, dims, 0.0);
                // ½‖r‖² of residuals written out here, summed by nalgebra,
                // a non-finite value as +∞.
                let check = |x: &[f64]| {
                    let point = Point3::new(x[0], x[1], if dims > 2 { x[2] } else { 0.0 });
                    let distance = |s: &Sample| point.distance_m(&s.position).max(MIN_DISTANCE_M);
                    let d1 = distance(&leg[0]);
                    let reference = DVector::from_iterator(
                        leg.len() - 1,
                        leg[1..]
                            .iter()
                            .zip(problem.ratios())
                            .map(|(s, rho)| distance(s) / d1 - rho),
                    );
                    assert_eq!(problem.residuals(x), reference);
                    let expected = 0.5 * reference.norm_squared();
                    let expected = if expected.is_finite() {
                        expected
                    } else {
                        f64::INFINITY
                    };
                    assert_eq!(
                        problem.cost(x).to_bits(),
                        expected.to_bits(),
                        "{samples} samples, {dims} dims, x = {x:?}"
                    );
                };
                for _ in 0..20 {
                    let x = [
                        rng.uniform_in(-800.0, 800.0),
                        rng.uniform_in(-800.0, 800.0),
                        rng.uniform_in(0.0, 50.0),
                    ];
                    check(&x[..dims]);
                }
                // On the first sample (in 3-D): the distance floor, as the residuals have it.
                let p = leg[0].position;
                check(&[p.x_m, p.y_m, p.z_m][..dims]);
            }
        }
    }
}
