//! The synthetic world: the hidden truth a virtual UAV samples.
//!
//! Truth: `R = P − κ_true(h)·log10(d) + shadowing (+ NLOS loss) (+ awgn)`, with
//! `κ_true = exponent_scale·κ(h)` so the estimator's model can be wrong.

use serde::{Deserialize, Serialize};

use rssi_core::channel::shadowing_correlation;
use rssi_core::config::ChannelConfig;
use rssi_core::geometry::{Point3, Sample, leg_positions};
use rssi_core::rng::SeededRng;

/// Shadowing of the world (σ is the truth channel's `shadowing_sigma_db`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ShadowingModel {
    /// Independent N(0, σ²) per sample.
    #[default]
    Iid,
    /// Gudmundson: exponential correlation `exp(−Δ/d_c)` over the distance Δ
    /// flown between consecutive samples, drawn as an AR(1) process along the flight.
    Correlated { decorrelation_m: f64 },
}

impl ShadowingModel {
    /// The decorrelation distance of the correlated model, m (`None`: i.i.d.).
    pub fn decorrelation_m(&self) -> Option<f64> {
        match self {
            Self::Iid => None,
            Self::Correlated { decorrelation_m } => Some(*decorrelation_m),
        }
    }
}

/// Non-line-of-sight outliers: a fraction of samples lose extra dB.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NlosModel {
    pub fraction: f64,
    pub extra_loss_db: f64,
}

/// Which vector MATLAB's `awgn(x, snr, 'measured')` is applied to (docs/METHOD.md §8).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SnrReading {
    /// The leg's dBm vector: noise variance `mean(R²)/10^(snr/10)`.
    Dbm,
    /// The leg's received power in mW, converted back to dBm afterwards.
    Linear,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SnrNoise {
    pub snr_db: f64,
    pub reading: SnrReading,
}

/// The hidden truth of a simulated flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorldConfig {
    pub source: Point3,
    /// Effective isotropic radiated power of the source, dBm.
    pub eirp_dbm: f64,
    /// The true channel; its `shadowing_sigma_db` is the shadowing σ.
    pub channel: ChannelConfig,
    pub shadowing: ShadowingModel,
    pub nlos: Option<NlosModel>,
    /// `κ_true = exponent_scale·κ`: 1.1 is a path-loss exponent 10 % off the estimator's.
    pub exponent_scale: f64,
    /// The paper's SNR noise, per leg, on top of (or instead of, with σ = 0) shadowing.
    pub snr: Option<SnrNoise>,
    /// Readings below this are reported as this (the sensor floor), dBm.
    pub sensor_floor_dbm: f64,
}

impl Default for WorldConfig {
    fn default() -> Self {
        Self {
            source: Point3::new(0.0, 0.0, 0.0),
            eirp_dbm: 30.0,
            channel: ChannelConfig::default(),
            shadowing: ShadowingModel::Iid,
            nlos: None,
            exponent_scale: 1.0,
            snr: None,
            sensor_floor_dbm: -130.0,
        }
    }
}

impl WorldConfig {
    /// The channel the world really has: the configured one with `κ` scaled by `exponent_scale`.
    pub fn true_channel(&self) -> ChannelConfig {
        ChannelConfig {
            a: self.exponent_scale * self.channel.a,
            ..self.channel
        }
    }
}

/// A seeded world: draws each sample's noise as the virtual UAV flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    config: WorldConfig,
    rng: SeededRng,
    /// Position and shadowing value of the previous sample (correlated model).
    last_shadow: Option<(Point3, f64)>,
}

impl World {
    pub fn new(config: WorldConfig, seed: u64) -> Self {
        Self {
            config,
            rng: SeededRng::from_seed(seed),
            last_shadow: None,
        }
    }

    pub fn config(&self) -> &WorldConfig {
        &self.config
    }

    /// Noise-free RSSI at `sensor`, dBm.
    pub fn mean_rssi_dbm(&self, sensor: &Point3) -> f64 {
        let ch = &self.config.channel;
        let p = ch.reference_power_dbm(self.config.eirp_dbm);
        let d = self
            .config
            .source
            .distance_m(sensor)
            .max(rssi_core::channel::MIN_DISTANCE_M);
        p - self.config.exponent_scale * ch.kappa_db(sensor.z_m) * d.log10()
    }

    fn shadowing_db(&mut self, sensor: &Point3) -> f64 {
        let sigma = self.config.channel.shadowing_sigma_db;
        if sigma <= 0.0 {
            return 0.0;
        }
        match self.config.shadowing {
            ShadowingModel::Iid => self.rng.normal(0.0, sigma),
            ShadowingModel::Correlated { decorrelation_m } => {
                let value = match self.last_shadow {
                    None => self.rng.normal(0.0, sigma),
                    Some((prev, s)) => {
                        let rho = shadowing_correlation(&prev, sensor, decorrelation_m);
                        rho * s + (1.0 - rho * rho).max(0.0).sqrt() * self.rng.normal(0.0, sigma)
                    }
                };
                self.last_shadow = Some((*sensor, value));
                value
            }
        }
    }

    /// One reading at `sensor` before the per-leg SNR noise.
    fn measure(&mut self, sensor: &Point3) -> f64 {
        let mut r = self.mean_rssi_dbm(sensor) + self.shadowing_db(sensor);
        if let Some(nlos) = self.config.nlos
            && self.rng.uniform() < nlos.fraction
        {
            r -= nlos.extra_loss_db;
        }
        r
    }

    /// Fly a leg and return its samples.
    pub fn fly_leg(&mut self, from: &Point3, to: &Point3, spacing_m: f64) -> Vec<Sample> {
        let positions = leg_positions(from, to, spacing_m);
        let mut rssi: Vec<f64> = positions.iter().map(|p| self.measure(p)).collect();
        if let Some(snr) = self.config.snr {
            apply_awgn_measured(&mut rssi, snr, &mut self.rng);
        }
        positions
            .into_iter()
            .zip(rssi)
            .map(|(p, r)| Sample::new(p, r.max(self.config.sensor_floor_dbm)))
            .collect()
    }
}

/// MATLAB `awgn(x, snr, 'measured')`: noise of power `mean(|x|²)/10^(snr/10)`.
pub fn apply_awgn_measured(rssi_dbm: &mut [f64], snr: SnrNoise, rng: &mut SeededRng) {
    if rssi_dbm.is_empty() {
        return;
    }
    let ratio = 10f64.powf(snr.snr_db / 10.0);
    match snr.reading {
        SnrReading::Dbm => {
            let power = rssi_dbm.iter().map(|r| r * r).sum::<f64>() / rssi_dbm.len() as f64;
            let std = (power / ratio).sqrt();
            for r in rssi_dbm.iter_mut() {
                *r += rng.normal(0.0, std);
            }
        }
        SnrReading::Linear => {
            let mw: Vec<f64> = rssi_dbm.iter().map(|r| 10f64.powf(r / 10.0)).collect();
            let power = mw.iter().map(|p| p * p).sum::<f64>() / mw.len() as f64;
            let std = (power / ratio).sqrt();
            for (r, p) in rssi_dbm.iter_mut().zip(mw) {
                // A draw below zero power reads as the sensor floor (clamped by the caller).
                let noisy = p + rng.normal(0.0, std);
                *r = if noisy > 0.0 {
                    10.0 * noisy.log10()
                } else {
                    f64::NEG_INFINITY
                };
            }
        }
    }
}
