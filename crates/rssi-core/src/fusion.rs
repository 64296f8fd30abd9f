//! Confidence-weighted Kalman fusion of the per-leg estimates (docs/METHOD.md §4).

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use super::config::{FusionConfig, FusionWeighting, ReferenceCovariance};
use super::geometry::{Covariance, Point3};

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
    use crate::rng::SeededRng;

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
