//! Confidence of a leg estimate (docs/METHOD.md §3).

use super::config::{ConfidenceConfig, ConfidenceMode};
use super::geometry::{Point3, Sample};

/// Standard normal CDF Φ, through `erfc` for accuracy in the tails.
pub fn standard_normal_cdf(z: f64) -> f64 {
    0.5 * libm::erfc(-z / std::f64::consts::SQRT_2)
}

/// The score of one standardised residual `z` in the given mode.
pub fn pair_confidence(z: f64, mode: ConfidenceMode) -> f64 {
    match mode {
        ConfidenceMode::PaperCdf => standard_normal_cdf(z),
        ConfidenceMode::TwoSided => libm::erfc(z.abs() / std::f64::consts::SQRT_2),
    }
}

/// Standardised residuals `z_t = (ΔR_meas − ΔR_est)/(√2σ)` of the pairs
/// (first sample, sample t+1) for a source at `estimate`.
pub fn pair_residuals(
    samples: &[Sample],
    estimate: &Point3,
    kappa_db: f64,
    sigma_db: f64,
) -> Vec<f64> {
    let Some(first) = samples.first() else {
        return Vec::new();
    };
    let d1 = estimate
        .distance_m(&first.position)
        .max(super::channel::MIN_DISTANCE_M);
    let scale = std::f64::consts::SQRT_2 * sigma_db;
    samples[1..]
        .iter()
        .map(|s| {
            let measured = first.rssi_dbm - s.rssi_dbm;
            let dj = estimate
                .distance_m(&s.position)
                .max(super::channel::MIN_DISTANCE_M);
            let predicted = kappa_db * (dj / d1).log10();
            (measured - predicted) / scale
        })
        .collect()
}

/// `l = mean_t c_t`, clamped to `[min_confidence, 1]`.
pub fn leg_confidence(
    samples: &[Sample],
    estimate: &Point3,
    kappa_db: f64,
    sigma_db: f64,
    config: &ConfidenceConfig,
) -> f64 {
    let z = pair_residuals(samples, estimate, kappa_db, sigma_db);
    if z.is_empty() {
        return config.min_confidence;
    }
    let mean = z
        .iter()
        .map(|&zt| pair_confidence(zt, config.mode))
        .sum::<f64>()
        / z.len() as f64;
    mean.clamp(config.min_confidence, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_scores_match_hand_values() {
        // Φ(0) = 0.5, Φ(1) = 0.841344746, Φ(−2) = 0.022750132
        assert!((pair_confidence(0.0, ConfidenceMode::PaperCdf) - 0.5).abs() < 1e-15);
        assert!(
            (pair_confidence(1.0, ConfidenceMode::PaperCdf) - 0.841_344_746_068_543).abs() < 1e-12
        );
        assert!(
            (pair_confidence(-2.0, ConfidenceMode::PaperCdf) - 0.022_750_131_948_179).abs() < 1e-12
        );
        // two-sided: 1, 2(1−Φ(1)) = 0.317310508, 2(1−Φ(2)) = 0.045500264
        assert!((pair_confidence(0.0, ConfidenceMode::TwoSided) - 1.0).abs() < 1e-15);
        assert!(
            (pair_confidence(1.0, ConfidenceMode::TwoSided) - 0.317_310_507_862_914).abs() < 1e-12
        );
        assert!(
            (pair_confidence(-2.0, ConfidenceMode::TwoSided) - 0.045_500_263_896_358).abs() < 1e-12
        );
    }

    #[test]
    fn leg_confidence_for_hand_computed_residuals() {
        // Three samples; source such that the predicted differences are known.
        let kappa = 20.0;
        let sigma = 2.0;
        let est = Point3::new(0.0, 0.0, 0.0);
        let p1 = Point3::new(0.0, 0.0, 10.0); // d = 10
        let p2 = Point3::new(0.0, 0.0, 100.0); // d = 100: ΔR_est = 20 dB
        let p3 = Point3::new(0.0, 0.0, 1000.0); // d = 1000: ΔR_est = 40 dB
        let r1 = -40.0;
        // measured differences: 20 + √2·2·1 (z = +1) and 40 − √2·2·2 (z = −2)
        let s = [
            Sample::new(p1, r1),
            Sample::new(p2, r1 - (20.0 + std::f64::consts::SQRT_2 * sigma)),
            Sample::new(p3, r1 - (40.0 - 2.0 * std::f64::consts::SQRT_2 * sigma)),
        ];
        let z = pair_residuals(&s, &est, kappa, sigma);
        assert!(
            (z[0] - 1.0).abs() < 1e-12 && (z[1] + 2.0).abs() < 1e-12,
            "{z:?}"
        );
        let paper = ConfidenceConfig {
            mode: ConfidenceMode::PaperCdf,
            min_confidence: 1e-3,
        };
        let two = ConfidenceConfig {
            mode: ConfidenceMode::TwoSided,
            min_confidence: 1e-3,
        };
        let expect_paper = 0.5 * (0.841_344_746_068_543 + 0.022_750_131_948_179);
        let expect_two = 0.5 * (0.317_310_507_862_914 + 0.045_500_263_896_358);
        assert!((leg_confidence(&s, &est, kappa, sigma, &paper) - expect_paper).abs() < 1e-12);
        assert!((leg_confidence(&s, &est, kappa, sigma, &two) - expect_two).abs() < 1e-12);
    }

    #[test]
    fn confidence_is_clamped() {
        let est = Point3::new(0.0, 0.0, 0.0);
        let s = [
            Sample::new(Point3::new(0.0, 0.0, 10.0), 0.0),
            Sample::new(Point3::new(0.0, 0.0, 100.0), 100.0), // absurd: z hugely negative
        ];
        let cfg = ConfidenceConfig::default();
        assert_eq!(
            leg_confidence(&s, &est, 20.0, 2.0, &cfg),
            cfg.min_confidence
        );
        let paper = ConfidenceConfig {
            mode: ConfidenceMode::PaperCdf,
            ..cfg
        };
        assert_eq!(
            leg_confidence(&s, &est, 20.0, 2.0, &paper),
            cfg.min_confidence
        );
    }
}
