//! Confidence-weighted Kalman fusion of the per-leg estimates (docs/METHOD.md §4).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::batch::BatchSolverConfig;
use super::config::{FusionConfig, FusionWeighting, ReferenceCovariance, SessionConfig};
use super::geometry::{Covariance, Point3, Sample, chi_square_2d};
use super::overhead::estimate_batch_from_starts_gated;

/// The filter's state after some legs: the fused estimate and its covariance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FusionState {
    pub estimate: Point3,
    pub covariance: Covariance,
    pub legs_fused: usize,
}

/// `R_i` for a leg estimate of confidence `confidence`:
/// `(p0/l)·I` (fixed p0) or `C_i/l` (leg geometry, bounded to the configured
/// variance range; a leg without a covariance gets the ceiling).
pub fn measurement_covariance(
    config: &FusionConfig,
    confidence: f64,
    leg_covariance: Option<&Covariance>,
    dims: usize,
) -> DMatrix<f64> {
    let weight = match config.weighting {
        FusionWeighting::Confidence => confidence,
        FusionWeighting::Equal => 1.0,
    };
    let base = match config.reference_covariance {
        ReferenceCovariance::Fixed { p0_m2 } => DMatrix::identity(dims, dims) * p0_m2,
        ReferenceCovariance::LegGeometry => match leg_covariance {
            Some(c) if c.dims == dims => bound_eigenvalues(
                &c.to_matrix(),
                config.min_leg_variance_m2,
                config.max_leg_variance_m2,
            ),
            _ => DMatrix::identity(dims, dims) * config.max_leg_variance_m2,
        },
    };
    base / weight
}

fn bound_eigenvalues(m: &DMatrix<f64>, lo: f64, hi: f64) -> DMatrix<f64> {
    let sym = 0.5 * (m + m.transpose());
    let eig = sym.symmetric_eigen();
    let bounded = eig.eigenvalues.map(|v| v.clamp(lo, hi));
    &eig.eigenvectors * DMatrix::from_diagonal(&bounded) * eig.eigenvectors.transpose()
}

/// One leg's part in the progressive estimate: its PSO-LM estimate, its
/// confidence and the covariance of its fit (`None` when singular).
#[derive(Debug, Clone, Copy)]
pub struct LegContribution<'a> {
    pub estimate: &'a Point3,
    pub confidence: f64,
    pub covariance: Option<&'a Covariance>,
}

/// The covariance of the fused progressive estimate that its 95 % ellipse
/// can honestly be drawn from (the fused point itself is the paper's).
///
/// With `w_i` the legs' normalised fusion weights (confidence or equal, as
/// configured) and `n = 1/Σw_i²` their effective number, two estimates of
/// the fused point's covariance are formed and the larger (by trace) is kept:
/// - propagated: `Σ w_i² C_i`, each leg's fit covariance bounded to the
///   configured variance range (a leg without one gets the ceiling);
/// - for `n > 2`, the observed scatter `n/(n−1)·Σ w_i²(x_i − x)(x_i − x)ᵀ`
///   of the per-leg estimates around the fused one (the heteroscedasticity-
///   consistent covariance of a weighted mean), scaled by Hotelling's factor
///   `T²/χ²` (`T² = (n−1)(α^(−2/(n−2)) − 1)`: the 95 % region of a mean
///   whose covariance is itself estimated from `n` points).
///
/// The scatter widens the ellipse for model error the fit covariances miss
/// (wrong exponent, mirror images, correlated shadowing: the per-leg
/// estimates then disagree more than their covariances say); the propagated
/// term keeps it wide when the legs agree on a point their geometry cannot
/// pin down (the paper's flight toward its own estimate: measured, the
/// scatter alone covers the source in 7 % of the default flights).
pub fn fused_covariance(
    config: &FusionConfig,
    legs: &[LegContribution<'_>],
    fused: &Point3,
    dims: usize,
    probability: f64,
) -> Option<Covariance> {
    let raw: Vec<f64> = legs
        .iter()
        .map(|l| match config.weighting {
            FusionWeighting::Confidence => l.confidence,
            FusionWeighting::Equal => 1.0,
        })
        .collect();
    let total: f64 = raw.iter().sum();
    if legs.is_empty() || total <= 0.0 || !total.is_finite() {
        return None;
    }
    let weights: Vec<f64> = raw.iter().map(|w| w / total).collect();
    let mut propagated = DMatrix::zeros(dims, dims);
    let mut scatter = DMatrix::zeros(dims, dims);
    let centre = fused.to_vector(dims);
    for (leg, w) in legs.iter().zip(&weights) {
        let c = match leg.covariance {
            Some(c) if c.dims == dims && c.is_finite() => bound_eigenvalues(
                &c.to_matrix(),
                config.min_leg_variance_m2,
                config.max_leg_variance_m2,
            ),
            _ => DMatrix::identity(dims, dims) * config.max_leg_variance_m2,
        };
        propagated += c * (w * w);
        let d = leg.estimate.to_vector(dims) - &centre;
        scatter += &d * d.transpose() * (w * w);
    }
    let effective_legs = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
    let mut chosen = propagated;
    if effective_legs > 2.0 {
        let alpha = 1.0 - probability;
        let hotelling = (effective_legs - 1.0) * (alpha.powf(-2.0 / (effective_legs - 2.0)) - 1.0);
        let chi_square = chi_square_2d(probability);
        let observed = scatter * (effective_legs / (effective_legs - 1.0) * hotelling / chi_square);
        if observed.trace() > chosen.trace() {
            chosen = observed;
        }
    }
    let cov = Covariance::from_matrix(&chosen);
    cov.is_finite().then_some(cov)
}

/// The session settings of the pooled fit: the batch settings, with the
/// structure estimated as `fusion.pooled_structure_estimate` says and the
/// likelihood-mass widening only with `fusion.pooled_likelihood_mass_region`.
pub fn pooled_fit_config(config: &SessionConfig) -> SessionConfig {
    let mut pooled = *config;
    pooled.batch.structure_estimate = config.fusion.pooled_structure_estimate;
    if !config.fusion.pooled_likelihood_mass_region {
        pooled.batch.likelihood_mass_points_per_axis = None;
    }
    pooled
}

/// The covariance of the fused point from a pooled fit
/// ([`FusedCovariance::PooledFit`](super::config::FusedCovariance)): a batch
/// fit of every sample so far (the session's batch settings, the structure
/// estimated as `fusion.pooled_structure_estimate` says), started from the
/// fused point, has its optimum `x̂` and covariance `C` (with every
/// allowance of the batch estimator: the estimated structure, the exponent,
/// the likelihood region); with `d = fused − x̂`, the fused point's is
/// `C + d·dᵀ`, its mean squared error about the source were `x̂` unbiased
/// with covariance `C`. `None` when the fit has no covariance.
pub fn pooled_fit_covariance(
    samples: &[Sample],
    config: &SessionConfig,
    fused: &Point3,
) -> Option<Covariance> {
    let pooled = pooled_fit_config(config);
    let solver = BatchSolverConfig::from_session(&pooled);
    let fit = estimate_batch_from_starts_gated(samples, solver, &[*fused]);
    let covariance = fit.covariance?;
    let dims = covariance.dims;
    let d = fused.to_vector(dims) - fit.estimate.to_vector(dims);
    let total = Covariance::from_matrix(&(covariance.to_matrix() + &d * d.transpose()));
    total.is_finite().then_some(total)
}

/// One Kalman step with `F = H = I`: the first leg initialises `x = x̃, P = R`;
/// then `P⁻ = P + Q`, `K = P⁻(P⁻ + R)⁻¹`, `x ← x + K(x̃ − x)`, `P ← (I − K)P⁻`.
pub fn fuse(
    previous: Option<&FusionState>,
    measurement: &Point3,
    r: &DMatrix<f64>,
    process_noise_m2: f64,
) -> FusionState {
    let dims = r.nrows();
    let z = measurement.to_vector(dims);
    let Some(prev) = previous else {
        return FusionState {
            estimate: *measurement,
            covariance: Covariance::from_matrix(r),
            legs_fused: 1,
        };
    };
    let x = prev.estimate.to_vector(dims);
    let p_prior = prev.covariance.to_matrix() + DMatrix::identity(dims, dims) * process_noise_m2;
    let innovation_cov = &p_prior + r;
    let (x_new, p_new) = match innovation_cov.clone().try_inverse() {
        Some(s_inv) => {
            let k = &p_prior * s_inv;
            let x_new: DVector<f64> = &x + &k * (&z - &x);
            let p_new = (DMatrix::identity(dims, dims) - &k) * &p_prior;
            (x_new, p_new)
        }
        None => (x, p_prior),
    };
    FusionState {
        estimate: Point3::from_vector(&x_new, measurement.z_m),
        covariance: Covariance::from_matrix(&p_new),
        legs_fused: prev.legs_fused + 1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::estimate_batch_from_starts;
    use crate::rng::SeededRng;

    /// Noise-free readings at 100 m altitude on three legs around `source`.
    fn noise_free_flight(source: &Point3, config: &SessionConfig) -> Vec<Sample> {
        let legs = [
            ((-300.0, -250.0), (200.0, -250.0)),
            ((200.0, -250.0), (200.0, 250.0)),
            ((200.0, 250.0), (-300.0, 150.0)),
        ];
        legs.iter()
            .flat_map(|&((x0, y0), (x1, y1))| {
                (0..=10).map(move |k| {
                    let t = f64::from(k) / 10.0;
                    Point3::new(x0 + t * (x1 - x0), y0 + t * (y1 - y0), 100.0)
                })
            })
            .map(|p| Sample::new(p, config.channel.mean_rssi_dbm(-20.0, source, &p)))
            .collect()
    }

    /// `vᵀ C⁻¹ v` over the horizontal axes.
    fn mahalanobis2(c: &Covariance, v: [f64; 2]) -> f64 {
        let m = c.to_matrix();
        let (a, b, d) = (m[(0, 0)], m[(0, 1)], m[(1, 1)]);
        (d * v[0] * v[0] - 2.0 * b * v[0] * v[1] + a * v[1] * v[1]) / (a * d - b * b)
    }

    #[test]
    fn the_pooled_fit_covariance_is_the_fit_covariance_plus_the_fused_points_offset() {
        let config = SessionConfig::default();
        let source = Point3::new(-40.0, 60.0, 0.0);
        let samples = noise_free_flight(&source, &config);
        // A fused point 300 m off, as a biased progressive fusion leaves it.
        let fused = Point3::new(source.x_m + 240.0, source.y_m - 180.0, 0.0);
        let total = pooled_fit_covariance(&samples, &config, &fused).unwrap();
        // The fit started at the fused point finds the noise-free source.
        let fit = estimate_batch_from_starts(
            &samples,
            BatchSolverConfig::from_session(&pooled_fit_config(&config)),
            &[fused],
        );
        assert!(
            fit.estimate.horizontal_distance_m(&source) < 1e-3,
            "{:?}",
            fit.estimate
        );
        let c = fit.covariance.unwrap().to_matrix();
        let d = [fused.x_m - fit.estimate.x_m, fused.y_m - fit.estimate.y_m];
        let t = total.to_matrix();
        for (i, j) in [(0, 0), (0, 1), (1, 1)] {
            let expected = c[(i, j)] + d[i] * d[j];
            assert!((t[(i, j)] - expected).abs() <= 1e-9 * expected.abs().max(1.0));
        }
        // The source lies outside the fit's own 95 % ellipse about the fused
        // point, and inside the reported one (`m/(1+m) < 1` with the offset).
        let to_source = [source.x_m - fused.x_m, source.y_m - fused.y_m];
        let chi2 = chi_square_2d(0.95);
        let fit_only = Covariance::from_matrix(&c);
        assert!(mahalanobis2(&fit_only, to_source) > chi2);
        assert!(mahalanobis2(&total, to_source) < 1.0);
    }

    #[test]
    fn equals_confidence_weighted_mean_when_q_is_zero() {
        let config = FusionConfig {
            reference_covariance: ReferenceCovariance::Fixed { p0_m2: 250.0 },
            ..FusionConfig::default()
        };
        let mut rng = SeededRng::from_seed(11);
        let mut state: Option<FusionState> = None;
        let (mut sum_l, mut sum_x, mut sum_y) = (0.0, 0.0, 0.0);
        for _ in 0..12 {
            let m = Point3::new(
                rng.uniform_in(-500.0, 500.0),
                rng.uniform_in(-500.0, 500.0),
                0.0,
            );
            let l = rng.uniform_in(0.01, 1.0);
            let r = measurement_covariance(&config, l, None, 2);
            state = Some(fuse(state.as_ref(), &m, &r, 0.0));
            sum_l += l;
            sum_x += l * m.x_m;
            sum_y += l * m.y_m;
            let s = state.as_ref().unwrap();
            assert!((s.estimate.x_m - sum_x / sum_l).abs() < 1e-9);
            assert!((s.estimate.y_m - sum_y / sum_l).abs() < 1e-9);
            let p = s.covariance.to_matrix();
            assert!(
                (p[(0, 0)] - 250.0 / sum_l).abs() < 1e-9
                    && (p[(1, 1)] - 250.0 / sum_l).abs() < 1e-9
            );
            assert!(p[(0, 1)].abs() < 1e-12);
        }
    }

    #[test]
    fn equal_weighting_gives_plain_mean_and_process_noise_discounts_the_past() {
        let config = FusionConfig {
            weighting: FusionWeighting::Equal,
            ..FusionConfig::default()
        };
        let a = Point3::new(0.0, 0.0, 0.0);
        let b = Point3::new(10.0, 20.0, 0.0);
        let s1 = fuse(
            None,
            &a,
            &measurement_covariance(&config, 0.1, None, 2),
            0.0,
        );
        let s2 = fuse(
            Some(&s1),
            &b,
            &measurement_covariance(&config, 0.9, None, 2),
            0.0,
        );
        assert!((s2.estimate.x_m - 5.0).abs() < 1e-12 && (s2.estimate.y_m - 10.0).abs() < 1e-12);
        // With Q > 0 the newer measurement weighs more than half.
        let s2q = fuse(
            Some(&s1),
            &b,
            &measurement_covariance(&config, 0.9, None, 2),
            1000.0,
        );
        assert!(s2q.estimate.x_m > 5.0);
    }
}
