//! The closed-loop statistics that tests/core_statistics.rs (in-process) and
//! tests/api/flights.rs (over HTTP) assert: the seeded flights, their
//! figures, and the one set of bounds both use (included with `#[path]`,
//! next to `trial_flight.rs`).
//!
//! Each bound is a little beyond the figure measured over [`FLIGHTS`] flights
//! of [`SEED`], on both sides (the constants at the bottom, also in
//! README.md's table), so a change in either direction fails and is
//! re-measured. Each row must also reject the trivial guess, the ROI centre
//! over the same flights: bounds that a constant guess passes prove nothing.

use EstimatorKind::{BatchMl, Progressive};
use ShadowingModel::Iid;
use rssi_core::config::{EstimatorKind, PlanningMode, SessionConfig};
use rssi_core::geometry::Point3;
use rssi_locator::experiments::summary::ErrorSummary;
use rssi_locator::simulation::{FlightRecord, ShadowingModel, Trial};

/// The seed of the statistical flights: trial t is the same flight in both test crates.
pub const SEED: u64 = 2026;
/// Flights per row.
pub const FLIGHTS: u64 = 100;

/// Trial `t` of [`SEED`] flown in-process with `estimator` (planning as
/// `rssi-locator fly` plans a simulated flight), σ = `sigma_db`.
pub fn flight(
    estimator: EstimatorKind,
    sigma_db: f64,
    shadowing: ShadowingModel,
    t: u64,
) -> (Trial, FlightRecord) {
    super::trial_flight::fly_trial(SEED, t, sigma_db, shadowing, |config| {
        config.estimator = estimator;
        config.planner.mode = PlanningMode::for_simulated_flight(estimator);
    })
}

/// How one flight ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlightEnd {
    /// Distance of the final estimate from the source, m.
    pub error_m: f64,
    /// Whether the final 95 % ellipse holds the source.
    pub covered: bool,
    pub legs: usize,
}

impl FlightEnd {
    /// The end of an in-process flight of `trial`.
    pub fn of(trial: &Trial, record: &FlightRecord) -> Self {
        let last = record.outcomes.last().unwrap();
        Self {
            error_m: record.final_error_m.unwrap(),
            covered: last
                .error_ellipse
                .is_some_and(|e| e.contains(&last.estimate, &trial.source)),
            legs: record.legs.len(),
        }
    }

    /// The trivial guess for a source at `source`: the ROI centre, without
    /// an ellipse, after no flight.
    pub fn roi_centre(source: &Point3) -> Self {
        Self {
            error_m: SessionConfig::default().roi.centre().distance_m(source),
            covered: false,
            legs: 0,
        }
    }
}

/// The figures of a set of flights.
#[derive(Debug, Clone, Copy)]
pub struct Stats {
    pub median_m: f64,
    pub p90_m: f64,
    /// Fraction of flights ending within 20 m of the source.
    pub success: f64,
    /// Fraction of flights whose final 95 % ellipse holds the source.
    pub coverage: f64,
    pub mean_legs: f64,
}

impl Stats {
    pub fn of(ends: &[FlightEnd]) -> Self {
        let errors: Vec<f64> = ends.iter().map(|e| e.error_m).collect();
        let summary = ErrorSummary::from_errors(&errors);
        let n = ends.len() as f64;
        Self {
            median_m: summary.median_m,
            p90_m: summary.p90_m,
            success: summary.success_rate,
            coverage: ends.iter().filter(|e| e.covered).count() as f64 / n,
            mean_legs: ends.iter().map(|e| e.legs).sum::<usize>() as f64 / n,
        }
    }
}

impl std::fmt::Display for Stats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "median {:.1} m, p90 {:.1} m, success {:.1} %, coverage {:.1} %, mean legs {:.1}",
            self.median_m,
            self.p90_m,
            100.0 * self.success,
            100.0 * self.coverage,
            self.mean_legs
        )
    }
}

/// Inclusive (lower, upper) bounds on the figures of one row.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    pub median_m: (f64, f64),
    pub p90_m: (f64, f64),
    pub success: (f64, f64),
    pub coverage: (f64, f64),
}

impl Bounds {
    /// The figures of `s` outside their bounds, by name.
    pub fn violations(&self, s: &Stats) -> Vec<&'static str> {
        [
            ("median", s.median_m, self.median_m),
            ("p90", s.p90_m, self.p90_m),
            ("success", s.success, self.success),
            ("coverage", s.coverage, self.coverage),
        ]
        .into_iter()
        .filter(|(_, value, (lo, hi))| !(lo..=hi).contains(&value))
        .map(|(name, _, _)| name)
        .collect()
    }

    /// `measured` is within every bound, and the trivial guess over the same
    /// flights is outside at least one (so this check can fail).
    pub fn assert_holds(&self, what: &str, measured: &Stats, roi_centre: &Stats) {
        let outside = self.violations(measured);
        let rejecting = self.violations(roi_centre);
        println!("{what}: {measured}; the ROI centre fails on {rejecting:?}");
        assert!(
            outside.is_empty(),
            "{what}: {outside:?} outside {self:?}: {measured}"
        );
        assert!(
            !rejecting.is_empty(),
            "{what}: the ROI centre ({roi_centre}) passes {self:?}: the bounds are too loose to fail"
        );
    }
}

/// One measured configuration and its bounds.
#[derive(Debug, Clone, Copy)]
pub struct Row {
    pub estimator: EstimatorKind,
    pub sigma_db: f64,
    pub shadowing: ShadowingModel,
    pub bounds: Bounds,
}

/// The bounds of `estimator` at `sigma_db` under `shadowing`.
pub fn bounds(estimator: EstimatorKind, sigma_db: f64, shadowing: ShadowingModel) -> Bounds {
    ROWS.iter()
        .find(|r| r.estimator == estimator && r.sigma_db == sigma_db && r.shadowing == shadowing)
        .unwrap_or_else(|| panic!("no measured row for {estimator:?} σ {sigma_db} {shadowing:?}"))
        .bounds
}

const CORRELATED_50M: ShadowingModel = ShadowingModel::Correlated {
    decorrelation_m: 50.0,
};

/// (lower, upper), inclusive.
type Range = (f64, f64);

/// A row: its configuration, and its bounds on median (m), p90 (m), success
/// and coverage.
const fn row(
    (estimator, sigma_db, shadowing): (EstimatorKind, f64, ShadowingModel),
    median_m: Range,
    p90_m: Range,
    success: Range,
    coverage: Range,
) -> Row {
    Row {
        estimator,
        sigma_db,
        shadowing,
        bounds: Bounds {
            median_m,
            p90_m,
            success,
            coverage,
        },
    }
}

/// Measured with [`FLIGHTS`] and [`SEED`] (README.md's table); each comment
/// gives the median, p90, success and coverage its bounds bracket. The ROI
/// centre over these flights (every row flies the same sources): median
/// 510.4 m, p90 686.9 m, success 1 %, coverage 0 %. The paper's progressive
/// method has its median at 2 dB (510.3 m) and a worse p90 at every σ: its
/// p90 bounds reject the centre, and at 4 and 6 dB its median bounds too.
#[rustfmt::skip]
pub const ROWS: [Row; 7] = [
    // measured: median 3.0 m, p90 6.4 m, success 100 %, coverage 100 % (the
    // default allows a ±20 % exponent error this world does not have)
    row((BatchMl, 2.0, Iid), (2.9, 3.8), (5.9, 7.7), (0.95, 1.0), (0.90, 1.0)),
    // measured: median 6.8 m, p90 11.6 m, success 98 %, coverage 99 %
    row((BatchMl, 4.0, Iid), (5.8, 7.6), (10.2, 13.3), (0.95, 1.0), (0.90, 1.0)),
    // measured: median 10.1 m, p90 17.8 m, success 92 %, coverage 100 %
    row((BatchMl, 6.0, Iid), (9.5, 12.4), (17.3, 22.7), (0.84, 0.96), (0.89, 1.0)),
    // measured: median 25.8 m, p90 49.5 m, success 34 %, coverage 100 %
    row((BatchMl, 4.0, CORRELATED_50M), (21.9, 29.7), (42.1, 56.9), (0.24, 0.44), (0.90, 1.0)),
    // measured: median 510.3 m, p90 818.4 m, success 0 %, coverage 100 %
    row((Progressive, 2.0, Iid), (460.0, 560.0), (750.0, 900.0), (0.0, 0.03), (0.90, 1.0)),
    // measured: median 577.6 m, p90 882.2 m, success 0 %, coverage 100 %
    row((Progressive, 4.0, Iid), (520.0, 635.0), (810.0, 970.0), (0.0, 0.03), (0.90, 1.0)),
    // measured: median 577.0 m, p90 958.4 m, success 0 %, coverage 98 %
    row((Progressive, 6.0, Iid), (520.0, 635.0), (880.0, 1055.0), (0.0, 0.03), (0.90, 1.0)),
];
