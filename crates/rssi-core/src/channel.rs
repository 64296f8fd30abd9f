//! The UAV-to-ground path-loss model (docs/METHOD.md §1).

use super::config::ChannelConfig;
use super::geometry::Point3;

/// Free-space term `32.4 + 20·log10(f_GHz)` of the path loss, dB (d in metres).
pub const FREE_SPACE_OFFSET_DB: f64 = 32.4;

/// Distances below this are treated as this, m, so `log10(d)` stays finite.
pub const MIN_DISTANCE_M: f64 = 1e-6;

/// `1 − ρ²` is held above this so that samples taken at one place stay usable.
pub const MIN_INNOVATION_VARIANCE: f64 = 1e-2;

/// Correlation of the shadowing at `current` with that at `previous` under the
/// exponential (Gudmundson) model with decorrelation distance `decorrelation_m`.
pub fn shadowing_correlation(previous: &Point3, current: &Point3, decorrelation_m: f64) -> f64 {
    (-current.distance_m(previous) / decorrelation_m.max(f64::MIN_POSITIVE)).exp()
}

/// Standard deviation of the AR(1) innovation, in units of σ: `sqrt(1 − ρ²)`,
/// held above `sqrt(MIN_INNOVATION_VARIANCE)`.
pub fn innovation_std(rho: f64) -> f64 {
    (1.0 - rho * rho).max(MIN_INNOVATION_VARIANCE).sqrt()
}

impl ChannelConfig {
    /// `κ(h) = 10·A·h^B`, dB per decade of distance, at altitude `h` (m, > 0).
    pub fn kappa_db(&self, altitude_m: f64) -> f64 {
        10.0 * self.a * altitude_m.powf(self.b)
    }

    /// The lumped constant `P` for a transmitter of effective isotropic
    /// radiated power `eirp_dbm`: `P = EIRP − 32.4 − 20·log10(f_GHz)`.
    pub fn reference_power_dbm(&self, eirp_dbm: f64) -> f64 {
        eirp_dbm - FREE_SPACE_OFFSET_DB - 20.0 * self.frequency_ghz.log10()
    }

    /// Mean RSSI at `sensor` from a source at `source` with lumped power `p_dbm`.
    pub fn mean_rssi_dbm(&self, p_dbm: f64, source: &Point3, sensor: &Point3) -> f64 {
        let d = source.distance_m(sensor).max(MIN_DISTANCE_M);
        p_dbm - self.kappa_db(sensor.z_m) * d.log10()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kappa_at_100_m_matches_algorithm_md() {
        let k = ChannelConfig::default().kappa_db(100.0);
        // 27.72 · 100^−0.04724 = 22.30
        assert!((k - 27.72 * 100f64.powf(-0.04724)).abs() < 1e-12);
        assert!((k - 22.30).abs() < 0.01, "{k}");
    }

    #[test]
    fn rssi_falls_by_kappa_per_decade() {
        let ch = ChannelConfig::default();
        let src = Point3::new(0.0, 0.0, 0.0);
        let near = ch.mean_rssi_dbm(0.0, &src, &Point3::new(0.0, 0.0, 100.0));
        let far = ch.mean_rssi_dbm(
            0.0,
            &src,
            &Point3::new(0.0, (1000.0f64.powi(2) - 100.0f64.powi(2)).sqrt(), 100.0),
        );
        assert!((near - far - ch.kappa_db(100.0)).abs() < 1e-9);
    }
}
