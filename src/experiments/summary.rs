//! Summary statistics of a set of localisation errors.

use serde::Serialize;

/// Errors below this count as a success, m (the issues' definition).
pub const SUCCESS_RADIUS_M: f64 = 20.0;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorSummary {
    pub trials: usize,
    pub rmse_m: f64,
    pub median_m: f64,
    pub p90_m: f64,
    /// Fraction of trials with an error below [`SUCCESS_RADIUS_M`].
    pub success_rate: f64,
}

/// Linear-interpolated quantile `q ∈ [0, 1]` of sorted values.
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

impl ErrorSummary {
    pub fn from_errors(errors_m: &[f64]) -> Self {
        let mut sorted = errors_m.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len().max(1) as f64;
        Self {
            trials: sorted.len(),
            rmse_m: (sorted.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
            median_m: quantile(&sorted, 0.5),
            p90_m: quantile(&sorted, 0.9),
            success_rate: sorted.iter().filter(|e| **e < SUCCESS_RADIUS_M).count() as f64 / n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_known_values() {
        let s = ErrorSummary::from_errors(&[3.0, 1.0, 4.0, 30.0, 2.0]);
        assert_eq!(s.median_m, 3.0);
        assert!((s.p90_m - (4.0 + 0.6 * 26.0)).abs() < 1e-12);
        assert!((s.rmse_m - ((9.0 + 1.0 + 16.0 + 900.0 + 4.0) / 5.0f64).sqrt()).abs() < 1e-12);
        assert_eq!(s.success_rate, 0.8);
    }
}
