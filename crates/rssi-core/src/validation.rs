//! Every rule a configuration or a leg must meet before the numerics see
//! it, in one place: [`SessionConfig::validate`], [`validate_no_fly_zones`]
//! and [`ValidLeg`]. The service adds no rule of its own; it maps the dotted
//! field of a [`ConfigError`] (or the sample of a [`LegError`]) to the
//! request's JSON pointer.

use thiserror::Error;

use super::config::{BatchConfig, ReferenceCovariance, RobustLoss, SampleLimits, SessionConfig};
use super::geometry::{Point3, RegionOfInterest, Sample};
use super::planner::Polygon;
use super::session::LegError;

/// A configuration that cannot start a session.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field}: {message}")]
pub struct ConfigError {
    /// Dotted path of the offending setting, e.g. `planner.leg_length_m`.
    pub field: String,
    pub message: String,
}

pub(crate) fn config_error(field: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        field: field.to_owned(),
        message: message.into(),
    }
}

/// Most headings a planner may compare per leg.
pub const MAX_PLANNER_CANDIDATES: usize = 3600;
/// Most leg lengths the information-driven planner may compare per heading.
pub const MAX_PLANNER_LENGTHS: usize = 100;
/// Most cost evaluations of one PSO run (`particles × max_iterations`): a
/// solve cannot be interrupted once started.
pub const MAX_PSO_EVALUATIONS: u64 = 2_000_000;
/// Largest LM evaluation budget (`lm.patience`).
pub const MAX_LM_PATIENCE: usize = 10_000;
/// Most IRLS reweighting rounds of a robust batch fit.
pub const MAX_IRLS_ITERATIONS: usize = 1000;
/// Most least-squares solutions a robust fit reweights.
pub const MAX_ROBUST_STARTS: usize = 100;
/// Most distance bins of the residual correlogram.
pub const MAX_CORRELOGRAM_BINS: usize = 1000;
/// Most samples of flight order a correlogram pair may span (the pair count is `n × window`).
pub const MAX_CORRELOGRAM_WINDOW: usize = 10_000;
/// Most no-fly polygons of a session, and vertices of one.
/// Smallest Huber threshold or Cauchy scale, in σ: below it every residual
/// is an outlier and the robust covariance's σ is no longer a number
/// (a scale of 5e-324 answered `covariance_sigma_db: null`).
pub const MIN_ROBUST_LOSS_PARAMETER: f64 = 1e-3;
/// The largest elevation angle there is, degrees (straight overhead).
pub const RIGHT_ANGLE_DEG: f64 = 90.0;
/// Most grid points per axis of the likelihood-ratio region's search.
pub const MAX_REGION_POINTS_PER_AXIS: usize = 256;
pub const MAX_NO_FLY_ZONES: usize = 64;
pub const MAX_NO_FLY_VERTICES: usize = 256;
/// Fewest vertices of a no-fly polygon.
pub const MIN_NO_FLY_VERTICES: usize = 3;
/// Most particles of a swarm.
pub const MAX_PSO_PARTICLES: usize = 10_000;
/// Most iterations of a swarm.
pub const MAX_PSO_ITERATIONS: usize = 100_000;
/// Fewest and most grid points per axis of the batch fit's global start.
pub const MIN_GRID_POINTS_PER_AXIS: usize = 2;
pub const MAX_GRID_POINTS_PER_AXIS: usize = 1000;
/// Most LM runs of the batch fit's multistart.
pub const MAX_MULTISTARTS: usize = 100;
/// Most legs of a session (`termination.max_legs`).
pub const MAX_SESSION_LEGS: usize = 10_000;
/// Fewest samples of a leg for a ground-level source (2-D search) and when
/// the source height is searched too (3-D): one more than the unknowns.
pub const MIN_LEG_SAMPLES_2D: usize = 3;
pub const MIN_LEG_SAMPLES_3D: usize = 4;

impl SessionConfig {
    /// Every rule and limit a configuration must meet, in one place: the
    /// service checks nothing of its own, it maps the [`ConfigError`]'s
    /// dotted field to the request's JSON pointer. The first violation wins.
    pub fn validate(&self) -> Result<(), ConfigError> {
        validate_config(self)
    }
}

fn validate_config(config: &SessionConfig) -> Result<(), ConfigError> {
    let roi = &config.roi;
    let finite_pos = |v: f64| v.is_finite() && v > 0.0;
    for (name, v) in [
        ("roi.x_min_m", roi.x_min_m),
        ("roi.x_max_m", roi.x_max_m),
        ("roi.y_min_m", roi.y_min_m),
        ("roi.y_max_m", roi.y_max_m),
        ("roi.z_min_m", roi.z_min_m),
        ("roi.z_max_m", roi.z_max_m),
    ] {
        if !v.is_finite() || v.abs() > config.limits.max_abs_coordinate_m {
            return Err(config_error(
                name,
                "must be a finite coordinate within the sample limits",
            ));
        }
    }
    if roi.x_max_m <= roi.x_min_m {
        return Err(config_error(
            "roi.x_max_m",
            "must be greater than roi.x_min_m",
        ));
    }
    if roi.y_max_m <= roi.y_min_m {
        return Err(config_error(
            "roi.y_max_m",
            "must be greater than roi.y_min_m",
        ));
    }
    if roi.z_max_m < roi.z_min_m {
        return Err(config_error("roi.z_max_m", "must not be below roi.z_min_m"));
    }
    let ch = &config.channel;
    if !finite_pos(ch.frequency_ghz) {
        return Err(config_error("channel.frequency_ghz", "must be positive"));
    }
    if !ch.a.is_finite() || ch.a <= 0.0 {
        return Err(config_error("channel.a", "must be positive"));
    }
    if !ch.b.is_finite() {
        return Err(config_error("channel.b", "must be finite"));
    }
    if !finite_pos(ch.shadowing_sigma_db) {
        return Err(config_error(
            "channel.shadowing_sigma_db",
            "must be positive",
        ));
    }
    let pl = &config.planner;
    if !finite_pos(pl.leg_length_m) {
        return Err(config_error("planner.leg_length_m", "must be positive"));
    }
    if !finite_pos(pl.sample_spacing_m) || pl.sample_spacing_m > pl.leg_length_m {
        return Err(config_error(
            "planner.sample_spacing_m",
            "must be positive and at most the leg length",
        ));
    }
    if !finite_pos(pl.altitude_m) || pl.altitude_m > config.limits.max_altitude_m {
        return Err(config_error(
            "planner.altitude_m",
            "must be positive and within the altitude limit",
        ));
    }
    if !finite_pos(pl.max_leg_length_m) {
        return Err(config_error(
            "planner.max_leg_length_m",
            "must be a positive length",
        ));
    }
    if !finite_pos(pl.min_leg_length_m) || pl.min_leg_length_m > pl.max_leg_length_m {
        return Err(config_error(
            "planner.min_leg_length_m",
            "must be positive and at most max_leg_length_m",
        ));
    }
    if !(pl.approach_distance_m.is_finite() && pl.approach_distance_m >= 0.0) {
        return Err(config_error(
            "planner.approach_distance_m",
            "must be a finite distance of at least 0",
        ));
    }
    if pl.heading_candidates == 0 || pl.heading_candidates > MAX_PLANNER_CANDIDATES {
        return Err(config_error(
            "planner.heading_candidates",
            format!("must be between 1 and {MAX_PLANNER_CANDIDATES}"),
        ));
    }
    if pl.information_headings == 0 || pl.information_headings > MAX_PLANNER_CANDIDATES {
        return Err(config_error(
            "planner.information_headings",
            format!("must be between 1 and {MAX_PLANNER_CANDIDATES}"),
        ));
    }
    if pl.information_lengths == 0 || pl.information_lengths > MAX_PLANNER_LENGTHS {
        return Err(config_error(
            "planner.information_lengths",
            format!("must be between 1 and {MAX_PLANNER_LENGTHS}"),
        ));
    }
    let pso = &config.pso;
    if pso.particles == 0 || pso.particles > MAX_PSO_PARTICLES {
        return Err(config_error(
            "pso.particles",
            format!("must be between 1 and {MAX_PSO_PARTICLES}"),
        ));
    }
    if pso.max_iterations > MAX_PSO_ITERATIONS {
        return Err(config_error(
            "pso.max_iterations",
            format!("must be at most {MAX_PSO_ITERATIONS}"),
        ));
    }
    for (name, v) in [
        ("pso.inertia", pso.inertia),
        ("pso.cognitive", pso.cognitive),
        ("pso.social", pso.social),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(config_error(name, "must be a non-negative number"));
        }
    }
    if pso.particles as u64 * pso.max_iterations as u64 > MAX_PSO_EVALUATIONS {
        return Err(config_error(
            "pso.max_iterations",
            format!("particles × max_iterations must be at most {MAX_PSO_EVALUATIONS}"),
        ));
    }
    // levenberg-marquardt panics on a patience of 0 (found by schemathesis).
    if config.lm.patience == 0 || config.lm.patience > MAX_LM_PATIENCE {
        return Err(config_error(
            "lm.patience",
            format!("must be between 1 and {MAX_LM_PATIENCE}"),
        ));
    }
    validate_batch(&config.batch)?;
    if !(MIN_GRID_POINTS_PER_AXIS..=MAX_GRID_POINTS_PER_AXIS)
        .contains(&config.batch.grid_points_per_axis)
    {
        return Err(config_error(
            "batch.grid_points_per_axis",
            format!("must be between {MIN_GRID_POINTS_PER_AXIS} and {MAX_GRID_POINTS_PER_AXIS}"),
        ));
    }
    if config.batch.multistarts == 0 || config.batch.multistarts > MAX_MULTISTARTS {
        return Err(config_error(
            "batch.multistarts",
            format!("must be between 1 and {MAX_MULTISTARTS}"),
        ));
    }
    let fraction = config.batch.coarse_grid_fraction;
    if !(fraction.is_finite() && fraction > 0.0 && fraction <= 1.0) {
        return Err(config_error(
            "batch.coarse_grid_fraction",
            "must be a fraction in (0, 1]",
        ));
    }
    if config.batch.coarse_multistarts == 0 || config.batch.coarse_multistarts > MAX_MULTISTARTS {
        return Err(config_error(
            "batch.coarse_multistarts",
            format!("must be between 1 and {MAX_MULTISTARTS}"),
        ));
    }
    let (lo, hi) = config.batch.decorrelation_range_m;
    if !(finite_pos(lo)
        && finite_pos(hi)
        && lo <= hi
        && finite_pos(config.batch.decorrelation_max_lag_m))
    {
        return Err(config_error(
            "batch.decorrelation_range_m",
            "needs 0 < min ≤ max and a positive decorrelation_max_lag_m",
        ));
    }
    let conf = &config.confidence;
    if !(conf.min_confidence > 0.0 && conf.min_confidence <= 1.0) {
        return Err(config_error(
            "confidence.min_confidence",
            "must be in (0, 1]",
        ));
    }
    if let ReferenceCovariance::Fixed { p0_m2 } = config.fusion.reference_covariance
        && !finite_pos(p0_m2)
    {
        return Err(config_error(
            "fusion.reference_covariance.p0_m2",
            "must be positive",
        ));
    }
    let fusion = &config.fusion;
    if !finite_pos(fusion.max_leg_variance_m2) {
        return Err(config_error(
            "fusion.max_leg_variance_m2",
            "must be positive",
        ));
    }
    if !(finite_pos(fusion.min_leg_variance_m2)
        && finite_pos(fusion.max_leg_variance_m2)
        && fusion.min_leg_variance_m2 <= fusion.max_leg_variance_m2)
    {
        return Err(config_error(
            "fusion.min_leg_variance_m2",
            "needs 0 < min_leg_variance_m2 ≤ max_leg_variance_m2",
        ));
    }
    if !config.fusion.process_noise_m2.is_finite() || config.fusion.process_noise_m2 < 0.0 {
        return Err(config_error(
            "fusion.process_noise_m2",
            "must be non-negative",
        ));
    }
    let t = &config.termination;
    if t.max_legs == 0 || t.max_legs > MAX_SESSION_LEGS {
        return Err(config_error(
            "termination.max_legs",
            format!("must be between 1 and {MAX_SESSION_LEGS}"),
        ));
    }
    if t.min_legs > t.max_legs {
        return Err(config_error(
            "termination.min_legs",
            format!(
                "must be at most termination.max_legs ({}): no convergence could ever be declared",
                t.max_legs
            ),
        ));
    }
    if t.converge_window_legs == 0 {
        return Err(config_error(
            "termination.converge_window_legs",
            "must be at least 1",
        ));
    }
    if !t.converge_move_m.is_finite() || t.converge_move_m < 0.0 {
        return Err(config_error(
            "termination.converge_move_m",
            "must be non-negative",
        ));
    }
    if !finite_pos(t.converge_max_radius95_m) {
        return Err(config_error(
            "termination.converge_max_radius95_m",
            "must be positive",
        ));
    }
    if let Some(target) = t.target_radius95_m
        && !finite_pos(target)
    {
        return Err(config_error(
            "termination.target_radius95_m",
            "must be positive",
        ));
    }
    Ok(())
}

/// The robust-fit, whitening, exponent and censoring knobs of the batch fit.
fn validate_batch(batch: &BatchConfig) -> Result<(), ConfigError> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    match batch.loss {
        RobustLoss::Huber { threshold }
            if !(threshold.is_finite() && threshold >= MIN_ROBUST_LOSS_PARAMETER) =>
        {
            return Err(config_error(
                "batch.loss.threshold",
                format!("must be at least {MIN_ROBUST_LOSS_PARAMETER}"),
            ));
        }
        RobustLoss::Cauchy { scale }
            if !(scale.is_finite() && scale >= MIN_ROBUST_LOSS_PARAMETER) =>
        {
            return Err(config_error(
                "batch.loss.scale",
                format!("must be at least {MIN_ROBUST_LOSS_PARAMETER}"),
            ));
        }
        _ => {}
    }
    if batch.irls_iterations > MAX_IRLS_ITERATIONS {
        return Err(config_error(
            "batch.irls_iterations",
            format!("must be at most {MAX_IRLS_ITERATIONS}"),
        ));
    }
    if !positive(batch.outlier_threshold_sigma) {
        return Err(config_error(
            "batch.outlier_threshold_sigma",
            "must be positive",
        ));
    }
    if batch.robust_starts == 0 || batch.robust_starts > MAX_ROBUST_STARTS {
        return Err(config_error(
            "batch.robust_starts",
            format!("must be between 1 and {MAX_ROBUST_STARTS}"),
        ));
    }
    if batch.decorrelation_m.is_some_and(|d| !positive(d)) {
        return Err(config_error("batch.decorrelation_m", "must be positive"));
    }
    if batch
        .max_elevation_deg
        .is_some_and(|a| !(a > 0.0 && a <= RIGHT_ANGLE_DEG))
    {
        return Err(config_error(
            "batch.max_elevation_deg",
            format!("must be above 0 and at most {RIGHT_ANGLE_DEG} degrees"),
        ));
    }
    if batch.exponent_uncertainty.is_some_and(|u| !positive(u)) {
        return Err(config_error(
            "batch.exponent_uncertainty",
            "must be positive",
        ));
    }
    // The two scans over the ROI: the likelihood-ratio region's and the mass's.
    for (field, points) in [
        (
            "batch.likelihood_region_points_per_axis",
            batch.likelihood_region_points_per_axis,
        ),
        (
            "batch.likelihood_mass_points_per_axis",
            batch.likelihood_mass_points_per_axis,
        ),
    ] {
        if points.is_some_and(|p| !(2..=MAX_REGION_POINTS_PER_AXIS).contains(&p)) {
            return Err(config_error(
                field,
                format!("must be between 2 and {MAX_REGION_POINTS_PER_AXIS}"),
            ));
        }
    }
    if batch.sensor_floor_dbm.is_some_and(|f| !f.is_finite()) {
        return Err(config_error(
            "batch.sensor_floor_dbm",
            "must be a finite number",
        ));
    }
    if !(1..=MAX_CORRELOGRAM_BINS).contains(&batch.correlogram_bins) {
        return Err(config_error(
            "batch.correlogram_bins",
            format!("must be between 1 and {MAX_CORRELOGRAM_BINS}"),
        ));
    }
    if batch.correlogram_min_bin_pairs == 0 {
        return Err(config_error(
            "batch.correlogram_min_bin_pairs",
            "must be at least 1",
        ));
    }
    if !(1..=MAX_CORRELOGRAM_WINDOW).contains(&batch.correlogram_window_samples) {
        return Err(config_error(
            "batch.correlogram_window_samples",
            format!("must be between 1 and {MAX_CORRELOGRAM_WINDOW}"),
        ));
    }
    if !(batch.correlogram_min_share_z.is_finite() && batch.correlogram_min_share_z >= 0.0) {
        return Err(config_error(
            "batch.correlogram_min_share_z",
            "must be a finite number of standard errors of at least 0",
        ));
    }
    if !(batch.colocated_within_m.is_finite() && batch.colocated_within_m >= 0.0) {
        return Err(config_error(
            "batch.colocated_within_m",
            "must be a finite distance of at least 0",
        ));
    }
    if !(batch.min_nugget_fraction > 0.0 && batch.min_nugget_fraction < 1.0) {
        return Err(config_error(
            "batch.min_nugget_fraction",
            "must be in (0, 1)",
        ));
    }
    if batch.exponent_prior_std.is_some_and(|p| !positive(p)) {
        return Err(config_error("batch.exponent_prior_std", "must be positive"));
    }
    if !positive(batch.exponent_max_std) {
        return Err(config_error("batch.exponent_max_std", "must be positive"));
    }
    if !(batch.exponent_scale_min > 0.0 && batch.exponent_scale_min < 1.0) {
        return Err(config_error(
            "batch.exponent_scale_min",
            "must be in (0, 1)",
        ));
    }
    if !(batch.exponent_scale_max > 1.0 && batch.exponent_scale_max.is_finite()) {
        return Err(config_error(
            "batch.exponent_scale_max",
            "must be a finite number above 1",
        ));
    }
    Ok(())
}

/// Check no-fly polygons: how many, how many vertices, finite, and not
/// holding the start.
pub fn validate_no_fly_zones(zones: &[Polygon], start: &Point3) -> Result<(), ConfigError> {
    if zones.len() > MAX_NO_FLY_ZONES {
        return Err(config_error(
            "no_fly_zones",
            format!("at most {MAX_NO_FLY_ZONES} no-fly zones"),
        ));
    }
    for (i, zone) in zones.iter().enumerate() {
        if !(MIN_NO_FLY_VERTICES..=MAX_NO_FLY_VERTICES).contains(&zone.vertices_m.len()) {
            return Err(config_error(
                &format!("no_fly_zones.{i}.vertices_m"),
                format!(
                    "a no-fly zone needs {MIN_NO_FLY_VERTICES} to {MAX_NO_FLY_VERTICES} vertices"
                ),
            ));
        }
        if !zone.is_valid() {
            return Err(config_error(
                &format!("no_fly_zones.{i}"),
                "a polygon needs at least 3 finite vertices",
            ));
        }
        if zone.contains(start.x_m, start.y_m) {
            return Err(config_error("start", "lies inside a no-fly zone"));
        }
    }
    Ok(())
}

/// A leg's samples that passed the checks of a session's limits ("parse,
/// don't validate"): only [`ValidLeg::check`] makes one, so a holder never
/// checks again. It remembers what it was checked against, and a session
/// with other limits checks it anew.
#[derive(Debug, Clone, PartialEq)]
pub struct ValidLeg {
    samples: Vec<Sample>,
    limits: SampleLimits,
    roi: RegionOfInterest,
}

impl ValidLeg {
    /// Check `samples` for a session with `config` (its limits and search dimensions).
    pub fn for_session(samples: Vec<Sample>, config: &SessionConfig) -> Result<Self, LegError> {
        Self::check(samples, &config.limits, &config.roi)
    }

    /// Reject a leg that no estimator can use, naming the first sample at fault.
    pub fn check(
        samples: Vec<Sample>,
        limits: &SampleLimits,
        roi: &RegionOfInterest,
    ) -> Result<Self, LegError> {
        check_leg(&samples, limits, roi)?;
        Ok(Self {
            samples,
            limits: *limits,
            roi: *roi,
        })
    }

    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }

    pub fn into_samples(self) -> Vec<Sample> {
        self.samples
    }

    /// Whether this leg was checked against what `config` demands.
    pub fn checked_for(&self, config: &SessionConfig) -> bool {
        self.limits == config.limits && self.roi == config.roi
    }
}

/// The checks of [`ValidLeg::for_session`] on borrowed samples, for a
/// session that ingests them at once (no copy into a `ValidLeg`).
pub(crate) fn check_leg_for(samples: &[Sample], config: &SessionConfig) -> Result<(), LegError> {
    check_leg(samples, &config.limits, &config.roi)
}

fn check_leg(
    samples: &[Sample],
    limits: &SampleLimits,
    roi: &RegionOfInterest,
) -> Result<(), LegError> {
    let min = if roi.search_dims() > 2 {
        MIN_LEG_SAMPLES_3D
    } else {
        MIN_LEG_SAMPLES_2D
    };
    if samples.len() < min {
        return Err(LegError::TooFewSamples {
            got: samples.len(),
            min,
        });
    }
    if samples.len() > limits.max_samples_per_leg {
        return Err(LegError::TooManySamples {
            got: samples.len(),
            max: limits.max_samples_per_leg,
        });
    }
    for (index, s) in samples.iter().enumerate() {
        let fields = [
            ("position.x_m", s.position.x_m),
            ("position.y_m", s.position.y_m),
            ("position.z_m", s.position.z_m),
            ("rssi_dbm", s.rssi_dbm),
        ];
        for (field, v) in fields {
            if !v.is_finite() {
                return Err(LegError::NonFinite {
                    index,
                    field: field.to_owned(),
                });
            }
        }
        if let Some(t) = s.timestamp_s
            && !t.is_finite()
        {
            return Err(LegError::NonFinite {
                index,
                field: "timestamp_s".to_owned(),
            });
        }
        for (field, v) in [
            ("position.x_m", s.position.x_m),
            ("position.y_m", s.position.y_m),
        ] {
            if v.abs() > limits.max_abs_coordinate_m {
                return Err(LegError::OutOfRange {
                    index,
                    field: field.to_owned(),
                    value: v,
                    min: -limits.max_abs_coordinate_m,
                    max: limits.max_abs_coordinate_m,
                });
            }
        }
        if s.position.z_m <= 0.0 {
            return Err(LegError::AltitudeNotPositive {
                index,
                altitude_m: s.position.z_m,
            });
        }
        if s.position.z_m > limits.max_altitude_m {
            return Err(LegError::OutOfRange {
                index,
                field: "position.z_m".to_owned(),
                value: s.position.z_m,
                min: 0.0,
                max: limits.max_altitude_m,
            });
        }
        // A sample farther outside the search box than its own diagonal is
        // almost always a frame mix-up (lat/lon as metres, another origin).
        let outside_m = roi.horizontal_distance_outside_m(&s.position);
        let limit_m = limits.max_roi_diagonals_outside * roi.horizontal_diagonal_m();
        if outside_m > limit_m {
            return Err(LegError::FarOutsideRoi {
                index,
                outside_m,
                limit_m,
            });
        }
        if s.rssi_dbm < limits.min_rssi_dbm || s.rssi_dbm > limits.max_rssi_dbm {
            return Err(LegError::OutOfRange {
                index,
                field: "rssi_dbm".to_owned(),
                value: s.rssi_dbm,
                min: limits.min_rssi_dbm,
                max: limits.max_rssi_dbm,
            });
        }
    }
    let first = samples[0].position;
    let span_m = samples
        .iter()
        .map(|s| s.position.distance_m(&first))
        .fold(0.0, f64::max);
    if span_m < limits.min_leg_span_m {
        return Err(LegError::Degenerate {
            span_m,
            min_span_m: limits.min_leg_span_m,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point3;

    /// A change of the default configuration.
    type Change = fn(&mut SessionConfig);

    /// The field of the first rule `change` breaks.
    fn rejected(change: impl Fn(&mut SessionConfig)) -> String {
        let mut config = SessionConfig::default();
        change(&mut config);
        match config.validate() {
            Err(e) => e.field,
            Ok(()) => panic!("accepted: {config:?}"),
        }
    }

    #[test]
    fn the_default_configuration_is_valid() {
        assert_eq!(SessionConfig::default().validate(), Ok(()));
    }

    #[test]
    fn the_scans_over_the_roi_have_2_to_256_points_per_axis() {
        for points in [1, MAX_REGION_POINTS_PER_AXIS + 1] {
            assert_eq!(
                rejected(|c| c.batch.likelihood_region_points_per_axis = Some(points)),
                "batch.likelihood_region_points_per_axis"
            );
            assert_eq!(
                rejected(|c| c.batch.likelihood_mass_points_per_axis = Some(points)),
                "batch.likelihood_mass_points_per_axis"
            );
        }
        let mut off = SessionConfig::default();
        off.batch.likelihood_region_points_per_axis = None;
        off.batch.likelihood_mass_points_per_axis = None;
        assert_eq!(off.validate(), Ok(()));
    }

    #[test]
    fn the_coarse_search_settings_are_checked() {
        assert_eq!(
            rejected(|c| c.batch.coarse_grid_fraction = 0.0),
            "batch.coarse_grid_fraction"
        );
        assert_eq!(
            rejected(|c| c.batch.coarse_grid_fraction = 1.5),
            "batch.coarse_grid_fraction"
        );
        assert_eq!(
            rejected(|c| c.batch.coarse_grid_fraction = f64::NAN),
            "batch.coarse_grid_fraction"
        );
        assert_eq!(
            rejected(|c| c.batch.coarse_multistarts = 0),
            "batch.coarse_multistarts"
        );
        assert_eq!(
            rejected(|c| c.batch.coarse_multistarts = MAX_MULTISTARTS + 1),
            "batch.coarse_multistarts"
        );
        let mut whole_grid = SessionConfig::default();
        whole_grid.batch.coarse_grid_fraction = 1.0;
        assert_eq!(whole_grid.validate(), Ok(()));
    }

    #[test]
    fn every_solver_rule_lives_in_the_core() {
        let cases: [(Change, &str); 21] = [
            (
                |c| c.batch.loss = RobustLoss::Huber { threshold: -1.0 },
                "batch.loss.threshold",
            ),
            (
                |c| c.batch.loss = RobustLoss::Cauchy { scale: 0.0 },
                "batch.loss.scale",
            ),
            (
                |c| c.batch.irls_iterations = MAX_IRLS_ITERATIONS + 1,
                "batch.irls_iterations",
            ),
            (
                |c| c.batch.outlier_threshold_sigma = f64::NAN,
                "batch.outlier_threshold_sigma",
            ),
            (|c| c.batch.robust_starts = 0, "batch.robust_starts"),
            (
                |c| c.batch.decorrelation_m = Some(-5.0),
                "batch.decorrelation_m",
            ),
            (
                |c| c.batch.exponent_scale_min = 1.0,
                "batch.exponent_scale_min",
            ),
            (
                |c| c.batch.exponent_scale_max = f64::INFINITY,
                "batch.exponent_scale_max",
            ),
            (|c| c.batch.exponent_max_std = 0.0, "batch.exponent_max_std"),
            (
                |c| {
                    c.pso.particles = 2000;
                    c.pso.max_iterations = 1001;
                },
                "pso.max_iterations",
            ),
            (|c| c.lm.patience = MAX_LM_PATIENCE + 1, "lm.patience"),
            (|c| c.lm.patience = 0, "lm.patience"),
            (
                |c| c.planner.heading_candidates = MAX_PLANNER_CANDIDATES + 1,
                "planner.heading_candidates",
            ),
            // Contradictions: no convergence could ever be declared, an empty variance range.
            (
                |c| {
                    c.termination.max_legs = 4;
                    c.termination.min_legs = 5;
                },
                "termination.min_legs",
            ),
            (
                |c| c.fusion.min_leg_variance_m2 = c.fusion.max_leg_variance_m2 * 2.0,
                "fusion.min_leg_variance_m2",
            ),
            (
                |c| c.termination.converge_max_radius95_m = 0.0,
                "termination.converge_max_radius95_m",
            ),
            (|c| c.batch.correlogram_bins = 0, "batch.correlogram_bins"),
            (
                |c| c.batch.correlogram_min_bin_pairs = 0,
                "batch.correlogram_min_bin_pairs",
            ),
            (
                |c| c.batch.correlogram_window_samples = MAX_CORRELOGRAM_WINDOW + 1,
                "batch.correlogram_window_samples",
            ),
            (
                |c| c.batch.min_nugget_fraction = 1.0,
                "batch.min_nugget_fraction",
            ),
            (
                |c| c.batch.correlogram_min_share_z = f64::NAN,
                "batch.correlogram_min_share_z",
            ),
        ];
        for (change, field) in cases {
            assert_eq!(rejected(change), field);
        }
    }

    #[test]
    fn limits_are_inclusive() {
        let mut config = SessionConfig::default();
        config.pso.particles = 2000;
        config.pso.max_iterations = 1000;
        config.lm.patience = MAX_LM_PATIENCE;
        config.batch.irls_iterations = MAX_IRLS_ITERATIONS;
        config.batch.robust_starts = MAX_ROBUST_STARTS;
        assert_eq!(config.validate(), Ok(()));
    }

    #[test]
    fn no_fly_zones_are_bounded_and_must_not_hold_the_start() {
        let start = Point3::new(0.0, 0.0, 0.0);
        let square = |x: f64| Polygon {
            vertices_m: vec![[x, 10.0], [x + 10.0, 10.0], [x + 10.0, 20.0], [x, 20.0]],
        };
        assert_eq!(validate_no_fly_zones(&[square(0.0)], &start), Ok(()));
        let too_many = vec![square(100.0); MAX_NO_FLY_ZONES + 1];
        assert_eq!(
            validate_no_fly_zones(&too_many, &start).map_err(|e| e.field),
            Err("no_fly_zones".to_owned())
        );
        let line = Polygon {
            vertices_m: vec![[1.0, 1.0], [2.0, 2.0]],
        };
        assert_eq!(
            validate_no_fly_zones(&[square(0.0), line], &start).map_err(|e| e.field),
            Err("no_fly_zones.1.vertices_m".to_owned())
        );
        let around_start = Polygon {
            vertices_m: vec![[-5.0, -5.0], [5.0, -5.0], [5.0, 5.0], [-5.0, 5.0]],
        };
        assert_eq!(
            validate_no_fly_zones(&[around_start], &start).map_err(|e| e.field),
            Err("start".to_owned())
        );
    }

    fn leg(n: usize) -> Vec<Sample> {
        (0..n)
            .map(|k| Sample::new(Point3::new(10.0 * k as f64, 0.0, 100.0), -60.0))
            .collect()
    }

    #[test]
    fn a_valid_leg_is_checked_against_the_limits_it_claims() {
        let config = SessionConfig::default();
        let checked = ValidLeg::for_session(leg(11), &config).unwrap();
        assert_eq!(checked.samples().len(), 11);
        assert!(checked.checked_for(&config));
        let mut strict = config;
        strict.limits.max_samples_per_leg = 5;
        assert!(!checked.checked_for(&strict));
        assert!(matches!(
            ValidLeg::for_session(leg(11), &strict),
            Err(LegError::TooManySamples { got: 11, max: 5 })
        ));
        assert!(matches!(
            ValidLeg::for_session(leg(2), &config),
            Err(LegError::TooFewSamples { got: 2, min: 3 })
        ));
    }

    #[test]
    fn a_session_checks_again_a_leg_checked_for_other_limits() {
        let config = SessionConfig::default();
        let loose = ValidLeg::for_session(leg(11), &config).unwrap();
        let mut strict = config;
        strict.limits.max_samples_per_leg = 5;
        let mut session =
            crate::session::Session::new(strict, Point3::new(0.0, 0.0, 0.0), 3).unwrap();
        assert!(matches!(
            session.ingest_valid_leg(&loose),
            Err(LegError::TooManySamples { got: 11, max: 5 })
        ));
        assert!(session.legs().is_empty());
    }
}
