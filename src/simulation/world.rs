//! The synthetic world: the hidden truth a virtual UAV samples.
//!
//! Truth: `R = P − κ_true(h)·log10(d) + shadowing (+ NLOS loss) (+ awgn)`, with
//! `κ_true = exponent_scale·κ(h)` so the estimator's model can be wrong.
//!
//! A world with [`RealisticEffects`] adds what real UAV logs show (issue 15,
//! docs/ALGORITHM_CHOICES.md "The realistic world"): hover-averaged readings
//! with a white nugget, a spatially correlated shadowing field, an antenna
//! null toward the zenith and repeated hovers. Each effect is switched on its
//! own; the paper's noise (`shadowing`, `nlos`, `snr`) still adds on top.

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

/// Random Fourier features of the correlated field: a single realisation's
/// correlation at a given lag scatters about the exponential model's by
/// about `0.7/√M` ≈ 0.04 (1σ), small beside the field's own sampling
/// variation over one flight; the expectation over seeds is exact.
pub const DEFAULT_FIELD_FEATURES: usize = 256;

/// Stream of the world's seed the correlated field's features come from (the
/// per-reading noise uses the seed itself), so the field is fixed before the
/// first reading and does not depend on the order of the flight.
pub const FIELD_STREAM: u64 = 0xF1E1D;

/// A spatially correlated Gaussian shadowing field over horizontal
/// positions, covariance `σ²·exp(−d/L)` (Gudmundson 1991), drawn as random
/// Fourier features: `f(x) = σ·sqrt(1/M)·Σ_m (a_m cos ω_m·x + b_m sin ω_m·x)`
/// with `a, b ~ N(0, 1)` and `ω ~` the bivariate Cauchy law of scale `1/L`,
/// whose characteristic function is exactly `exp(−|h|/L)`. Given the seed the
/// field is a fixed function of position: revisiting a spot gives its value again.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CorrelatedField {
    pub sigma_db: f64,
    /// Distance at which the correlation falls to `1/e`, m.
    pub decorrelation_m: f64,
    pub features: usize,
}

/// A transmitter/receiver pattern with a null toward the zenith: a vertical
/// dipole's `cos²θ` power gain in elevation θ, the null filled to `depth_db`:
/// loss `−10·log10((1 − g)·cos²θ + g)` with `g = 10^(−depth/10)`, so 0 dB at
/// the horizon and exactly `depth_db` straight overhead.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OverheadNull {
    pub depth_db: f64,
}

impl OverheadNull {
    /// The pattern's loss at `sensor` from a source at `source`, dB (≥ 0).
    pub fn loss_db(&self, source: &Point3, sensor: &Point3) -> f64 {
        let horizontal_m = source.horizontal_distance_m(sensor);
        let vertical_m = sensor.z_m - source.z_m;
        let slant_m = horizontal_m.hypot(vertical_m);
        if slant_m <= 0.0 {
            return self.depth_db;
        }
        let cos2 = (horizontal_m / slant_m).powi(2);
        let g = 10f64.powf(-self.depth_db / 10.0);
        -10.0 * ((1.0 - g) * cos2 + g).log10()
    }
}

/// Repeated hovers: the take-off spot hovered `takeoff_hovers` times in a
/// row at the start of the flight, and any other hover repeated once more
/// with `repeat_probability` (a waypoint the pilot held twice).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RepeatedHovers {
    pub takeoff_hovers: usize,
    pub repeat_probability: f64,
}

/// The effects of real UAV flights, each switchable on its own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RealisticEffects {
    /// Readings averaged (in dB) into one hover's sample; 1: one reading per sample.
    pub readings_per_hover: usize,
    /// σ of each reading's white noise, the nugget, dB: the hover's mean
    /// carries `σ/√N` of it (the correlated field none of it shrinks).
    pub nugget_sigma_db: f64,
    /// The correlated shadowing field (`None`: off).
    pub field: Option<CorrelatedField>,
    /// The antenna null overhead (`None`: isotropic antennas).
    pub overhead_null: Option<OverheadNull>,
    /// Repeated hovers (`None`: each position of a leg once).
    pub repeats: Option<RepeatedHovers>,
}

impl RealisticEffects {
    /// A typical real flight's effects, mid-range of the realistic
    /// conditions (`RealisticConditions::default` draws around these).
    pub fn typical() -> Self {
        Self {
            readings_per_hover: REALISTIC_READINGS_PER_HOVER,
            nugget_sigma_db: 6.0,
            field: Some(CorrelatedField {
                sigma_db: 4.0,
                decorrelation_m: 50.0,
                features: DEFAULT_FIELD_FEATURES,
            }),
            overhead_null: Some(OverheadNull {
                depth_db: REALISTIC_NULL_DEPTH_DB,
            }),
            repeats: Some(RepeatedHovers {
                takeoff_hovers: REALISTIC_TAKEOFF_HOVERS,
                repeat_probability: REALISTIC_REPEAT_PROBABILITY,
            }),
        }
    }
}

/// Readings a channel sounder averages per hover in the realistic world.
pub const REALISTIC_READINGS_PER_HOVER: usize = 10;
/// Depth of the overhead null, dB (the ~20 dB seen straight above the transmitter).
pub const REALISTIC_NULL_DEPTH_DB: f64 = 20.0;
/// Hovers at the take-off spot before the first leg.
pub const REALISTIC_TAKEOFF_HOVERS: usize = 3;
/// Probability that a hover is held twice.
pub const REALISTIC_REPEAT_PROBABILITY: f64 = 0.1;
/// The receiver's lock-loss floor of the realistic world, dBm.
pub const REALISTIC_FLOOR_DBM: f64 = -95.0;
/// Transmit power of the typical realistic world, dBm (trials draw theirs).
pub const REALISTIC_EIRP_DBM: f64 = 20.0;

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
    /// The effects of real flights (`None`: the paper's synthetic world).
    #[serde(default)]
    pub effects: Option<RealisticEffects>,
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
            effects: None,
        }
    }
}

impl WorldConfig {
    /// The typical realistic world around `source`: [`RealisticEffects::typical`],
    /// the lock-loss floor [`REALISTIC_FLOOR_DBM`], no per-sample shadowing of
    /// the paper's kind (the nugget and the field are the shadowing).
    pub fn realistic(source: Point3) -> Self {
        let channel = ChannelConfig {
            shadowing_sigma_db: 0.0,
            ..Default::default()
        };
        Self {
            source,
            eirp_dbm: REALISTIC_EIRP_DBM,
            channel,
            sensor_floor_dbm: REALISTIC_FLOOR_DBM,
            effects: Some(RealisticEffects::typical()),
            ..Self::default()
        }
    }

    /// The channel the world really has: the configured one with `κ` scaled by `exponent_scale`.
    pub fn true_channel(&self) -> ChannelConfig {
        ChannelConfig {
            a: self.exponent_scale * self.channel.a,
            ..self.channel
        }
    }
}

/// One random Fourier feature of a [`CorrelatedField`]: frequency (rad/m) and weights.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
struct FieldFeature {
    omega: [f64; 2],
    cos_weight: f64,
    sin_weight: f64,
}

/// The features of `field`, drawn from `rng`.
fn draw_field(field: &CorrelatedField, rng: &mut SeededRng) -> Vec<FieldFeature> {
    let scale = 1.0 / field.decorrelation_m.max(f64::MIN_POSITIVE);
    (0..field.features)
        .map(|_| {
            // Bivariate Cauchy: a Gaussian direction over |N(0, 1)| (a t law with ν = 1).
            let gx = rng.standard_normal();
            let gy = rng.standard_normal();
            let w = rng.standard_normal().abs().max(f64::MIN_POSITIVE);
            FieldFeature {
                omega: [scale * gx / w, scale * gy / w],
                cos_weight: rng.standard_normal(),
                sin_weight: rng.standard_normal(),
            }
        })
        .collect()
}

/// A seeded world: draws each sample's noise as the virtual UAV flies.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    config: WorldConfig,
    rng: SeededRng,
    /// Position and shadowing value of the previous sample (correlated model).
    last_shadow: Option<(Point3, f64)>,
    /// The correlated field's features (empty without one).
    #[serde(default)]
    field: Vec<FieldFeature>,
    /// Hovers flown so far (the first is the take-off spot).
    #[serde(default)]
    hovers_flown: usize,
}

impl World {
    pub fn new(config: WorldConfig, seed: u64) -> Self {
        let field = match config.effects.and_then(|e| e.field) {
            Some(f) => draw_field(&f, &mut SeededRng::for_stream(seed, FIELD_STREAM)),
            None => Vec::new(),
        };
        Self {
            config,
            rng: SeededRng::from_seed(seed),
            last_shadow: None,
            field,
            hovers_flown: 0,
        }
    }

    /// The correlated field's value at `p`'s horizontal position, dB (0 without one).
    pub fn field_db(&self, p: &Point3) -> f64 {
        let Some(field) = self.config.effects.and_then(|e| e.field) else {
            return 0.0;
        };
        if self.field.is_empty() {
            return 0.0;
        }
        let sum: f64 = self
            .field
            .iter()
            .map(|f| {
                let phase = f.omega[0] * p.x_m + f.omega[1] * p.y_m;
                f.cos_weight * phase.cos() + f.sin_weight * phase.sin()
            })
            .sum();
        field.sigma_db * sum / (self.field.len() as f64).sqrt()
    }

    /// The antenna pattern's loss at `sensor`, dB (0 without an overhead null).
    pub fn antenna_loss_db(&self, sensor: &Point3) -> f64 {
        self.config
            .effects
            .and_then(|e| e.overhead_null)
            .map_or(0.0, |n| n.loss_db(&self.config.source, sensor))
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
            - self.antenna_loss_db(sensor)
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

    /// The hover-averaged nugget of one sample: the mean of `N` white
    /// readings, dB (0 without effects).
    fn nugget_db(&mut self) -> f64 {
        let Some(effects) = self.config.effects else {
            return 0.0;
        };
        let n = effects.readings_per_hover.max(1);
        if effects.nugget_sigma_db <= 0.0 {
            return 0.0;
        }
        let sum: f64 = (0..n)
            .map(|_| self.rng.normal(0.0, effects.nugget_sigma_db))
            .sum();
        sum / n as f64
    }

    /// One sample at `sensor` before the per-leg SNR noise.
    fn measure(&mut self, sensor: &Point3) -> f64 {
        let mut r = self.mean_rssi_dbm(sensor)
            + self.shadowing_db(sensor)
            + self.field_db(sensor)
            + self.nugget_db();
        if let Some(nlos) = self.config.nlos
            && self.rng.uniform() < nlos.fraction
        {
            r -= nlos.extra_loss_db;
        }
        r
    }

    /// `positions` with the repeated hovers of [`RepeatedHovers`]: the very
    /// first hover of the world `takeoff_hovers` times, any other once more
    /// with `repeat_probability`.
    fn with_repeats(&mut self, positions: &[Point3]) -> Vec<Point3> {
        let Some(repeats) = self.config.effects.and_then(|e| e.repeats) else {
            self.hovers_flown += positions.len();
            return positions.to_vec();
        };
        let mut out = Vec::with_capacity(positions.len() + repeats.takeoff_hovers);
        for p in positions {
            let visits = if self.hovers_flown == 0 {
                repeats.takeoff_hovers.max(1)
            } else if self.rng.uniform() < repeats.repeat_probability {
                2
            } else {
                1
            };
            out.extend(std::iter::repeat_n(*p, visits));
            self.hovers_flown += 1;
        }
        out
    }

    /// Fly a leg and return its samples.
    pub fn fly_leg(&mut self, from: &Point3, to: &Point3, spacing_m: f64) -> Vec<Sample> {
        self.fly_hovers(&leg_positions(from, to, spacing_m))
    }

    /// Hover at each of `positions` in turn (a pre-planned leg) and return
    /// the samples, repeated hovers included.
    pub fn fly_hovers(&mut self, positions: &[Point3]) -> Vec<Sample> {
        let positions = self.with_repeats(positions);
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
