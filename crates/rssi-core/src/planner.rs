//! Where to fly next: the paper's rule (docs/METHOD.md §5) and the information-driven planner (docs/ALGORITHM_CHOICES.md).

use serde::{Deserialize, Serialize};

use super::config::{ChannelConfig, PlannerConfig};
use super::geometry::{Covariance, Point3, RegionOfInterest, Sample, leg_positions};
use super::information::{FisherInformation, PlainFitCovariance};
use super::rng::SeededRng;

/// How the next waypoint was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LegPlan {
    /// Leg 1: a seeded random heading from the start.
    RandomHeading,
    /// `L` toward the estimate.
    TowardEstimate,
    /// Within `L` of the estimate (or the opening pattern's second leg):
    /// across the previous leg, toward the estimate's side (a zero-length leg
    /// carries no information, and the turn breaks the mirror ambiguity).
    AcrossPreviousLeg,
    /// The candidate leg that most shrinks the expected posterior uncertainty.
    InformationDriven,
}

/// A no-fly zone: a simple polygon in the horizontal plane, vertices in metres (east, north).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polygon {
    pub vertices_m: Vec<[f64; 2]>,
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn segments_intersect(p1: [f64; 2], p2: [f64; 2], q1: [f64; 2], q2: [f64; 2]) -> bool {
    let d1 = cross(q1, q2, p1);
    let d2 = cross(q1, q2, p2);
    let d3 = cross(p1, p2, q1);
    let d4 = cross(p1, p2, q2);
    (d1 * d2 <= 0.0) && (d3 * d4 <= 0.0) && !(d1 == 0.0 && d2 == 0.0 && d3 == 0.0 && d4 == 0.0)
}

impl Polygon {
    /// Even-odd rule (ray casting).
    pub fn contains(&self, x_m: f64, y_m: f64) -> bool {
        let v = &self.vertices_m;
        let mut inside = false;
        let mut j = v.len().wrapping_sub(1);
        for i in 0..v.len() {
            let (a, b) = (v[i], v[j]);
            if (a[1] > y_m) != (b[1] > y_m)
                && x_m < (b[0] - a[0]) * (y_m - a[1]) / (b[1] - a[1]) + a[0]
            {
                inside = !inside;
            }
            j = i;
        }
        inside
    }

    /// Whether the straight flight `from → to` enters the polygon.
    pub fn blocks(&self, from: &Point3, to: &Point3) -> bool {
        let (a, b) = ([from.x_m, from.y_m], [to.x_m, to.y_m]);
        if self.contains(b[0], b[1]) || self.contains(a[0], a[1]) {
            return true;
        }
        let v = &self.vertices_m;
        (0..v.len()).any(|i| segments_intersect(a, b, v[i], v[(i + 1) % v.len()]))
    }

    pub fn is_valid(&self) -> bool {
        self.vertices_m.len() >= 3
            && self
                .vertices_m
                .iter()
                .all(|p| p[0].is_finite() && p[1].is_finite())
    }
}

/// Where the UAV may fly: inside the ROI, outside every no-fly zone.
#[derive(Debug, Clone, Copy)]
pub struct Airspace<'a> {
    pub roi: &'a RegionOfInterest,
    pub no_fly: &'a [Polygon],
}

impl Airspace<'_> {
    pub fn allows_leg(&self, from: &Point3, to: &Point3) -> bool {
        self.roi.contains_horizontal(to) && self.no_fly.iter().all(|p| !p.blocks(from, to))
    }

    pub fn allows_point(&self, p: &Point3) -> bool {
        self.roi.contains_horizontal(p) && self.no_fly.iter().all(|z| !z.contains(p.x_m, p.y_m))
    }
}

fn endpoint(from: &Point3, heading_rad: f64, length_m: f64, altitude_m: f64) -> Point3 {
    let (s, c) = heading_rad.sin_cos();
    Point3::new(from.x_m + length_m * c, from.y_m + length_m * s, altitude_m)
}

/// Fractions of `L` tried, in order, when no full-length leg is allowed.
const SHORTER_LEG_FRACTIONS: [f64; 3] = [1.0, 0.5, 0.25];

/// The end of a leg from `from` on `heading_rad`, or on the nearest heading
/// (alternating turns of 360°/candidates) the airspace allows, at full length
/// first, then shorter; the ROI-clamped point as a last resort; `None` when
/// the airspace allows no leg at all.
fn allowed_waypoint(
    from: &Point3,
    heading_rad: f64,
    length_m: f64,
    config: &PlannerConfig,
    airspace: &Airspace<'_>,
) -> Option<Point3> {
    let candidates = config.heading_candidates.max(1);
    let step = std::f64::consts::TAU / candidates as f64;
    for fraction in SHORTER_LEG_FRACTIONS {
        for k in 0..=candidates {
            let turn = if k % 2 == 0 {
                (k / 2) as f64
            } else {
                -(k.div_ceil(2) as f64)
            };
            let p = endpoint(
                from,
                heading_rad + turn * step,
                fraction * length_m,
                config.altitude_m,
            );
            if airspace.allows_leg(from, &p) {
                return Some(p);
            }
        }
    }
    let mut p = airspace
        .roi
        .clamp(&endpoint(from, heading_rad, length_m, config.altitude_m));
    p.z_m = config.altitude_m;
    (p.horizontal_distance_m(from) > 0.0 && airspace.allows_leg(from, &p)).then_some(p)
}

/// Leg 1: the mode's longest leg ([`PlannerConfig::longest_leg_m`]) from the
/// start on a seeded random heading (turned if needed to stay in the
/// airspace); `None` when no leg is allowed from the start.
pub fn first_waypoint(
    start: &Point3,
    config: &PlannerConfig,
    airspace: &Airspace<'_>,
    rng: &mut SeededRng,
) -> Option<Point3> {
    let heading = rng.uniform_in(0.0, std::f64::consts::TAU);
    allowed_waypoint(start, heading, config.longest_leg_m(), config, airspace)
}

/// The waypoint after a leg that ended at `current`, flown along
/// `previous_heading_rad`, given the current `estimate` (docs/METHOD.md §5).
pub fn next_waypoint(
    current: &Point3,
    previous_heading_rad: f64,
    estimate: &Point3,
    config: &PlannerConfig,
    airspace: &Airspace<'_>,
) -> Option<(Point3, LegPlan)> {
    toward_estimate(
        current,
        previous_heading_rad,
        estimate,
        config.leg_length_m,
        config,
        airspace,
    )
}

/// The paper's rule with legs of `length_m`: toward the estimate, across the
/// previous leg once within `length_m` of it.
fn toward_estimate(
    current: &Point3,
    previous_heading_rad: f64,
    estimate: &Point3,
    length_m: f64,
    config: &PlannerConfig,
    airspace: &Airspace<'_>,
) -> Option<(Point3, LegPlan)> {
    let dx = estimate.x_m - current.x_m;
    let dy = estimate.y_m - current.y_m;
    if dx.hypot(dy) >= length_m {
        return allowed_waypoint(current, dy.atan2(dx), length_m, config, airspace)
            .map(|w| (w, LegPlan::TowardEstimate));
    }
    across_previous_leg(
        current,
        previous_heading_rad,
        estimate,
        length_m,
        config,
        airspace,
    )
}

/// Perpendicular to the previous leg, on the estimate's side (left when it lies on the line).
fn across_previous_leg(
    current: &Point3,
    previous_heading_rad: f64,
    estimate: &Point3,
    length_m: f64,
    config: &PlannerConfig,
    airspace: &Airspace<'_>,
) -> Option<(Point3, LegPlan)> {
    let dx = estimate.x_m - current.x_m;
    let dy = estimate.y_m - current.y_m;
    let left = previous_heading_rad + std::f64::consts::FRAC_PI_2;
    let (ls, lc) = left.sin_cos();
    let side = if lc * dx + ls * dy >= 0.0 {
        left
    } else {
        left + std::f64::consts::PI
    };
    allowed_waypoint(current, side, length_m, config, airspace)
        .map(|w| (w, LegPlan::AcrossPreviousLeg))
}

/// What the information-driven planner knows after a leg.
#[derive(Debug, Clone, Copy)]
pub struct Posterior<'a> {
    /// Every sample so far, the last leg included.
    pub samples: &'a [Sample],
    pub channel: &'a ChannelConfig,
    pub estimate: Point3,
    pub covariance: Option<&'a Covariance>,
    /// Legs flown so far.
    pub legs_flown: usize,
    /// Decorrelation distance of the shadowing along the flight, m (`None`:
    /// i.i.d.): correlated samples carry less information, most of it where
    /// the mean RSSI changes fast along the path.
    pub decorrelation_m: Option<f64>,
    /// White share of that shadowing's variance (0: the AR(1) model).
    pub nugget_fraction: f64,
    /// The samples are fitted without whitening: with a decorrelation
    /// distance, legs are scored by that plain fit's covariance under the
    /// structure (the sandwich), not by the whitened Fisher information.
    pub plain_fit: bool,
}

/// What the planner scores a candidate leg with, for each posterior point.
#[derive(Debug, Clone)]
enum Precision {
    /// The whitened (or i.i.d.) Fisher information: the Cramér–Rao bound.
    Fisher(Vec<FisherInformation>),
    /// The plain fit's covariance under correlated shadowing.
    PlainFit(Vec<PlainFitCovariance>),
}

impl Precision {
    fn of(posterior: &Posterior<'_>, points: &[Point3]) -> Self {
        let positions: Vec<Point3> = posterior.samples.iter().map(|s| s.position).collect();
        match (posterior.plain_fit, posterior.decorrelation_m) {
            (true, Some(decorrelation_m)) => {
                let empty = |theta: &Point3| {
                    PlainFitCovariance::new(
                        *theta,
                        posterior.channel,
                        HORIZONTAL_DIMS,
                        decorrelation_m,
                        posterior.nugget_fraction,
                    )
                };
                // The correlations depend on the positions alone: once for every point.
                let table = points
                    .first()
                    .map(|theta| empty(theta).correlations(&positions))
                    .unwrap_or_default();
                Self::PlainFit(
                    points
                        .iter()
                        .map(|theta| {
                            let mut covariance = empty(theta);
                            covariance.add_with_correlations(&positions, &table);
                            covariance
                        })
                        .collect(),
                )
            }
            _ => Self::Fisher(
                points
                    .iter()
                    .map(|theta| {
                        let mut information = FisherInformation::new(
                            *theta,
                            posterior.channel,
                            HORIZONTAL_DIMS,
                            posterior.decorrelation_m,
                        )
                        .with_nugget(posterior.nugget_fraction);
                        information.add(positions.iter().copied());
                        information
                    })
                    .collect(),
            ),
        }
    }

    /// Mean horizontal variance over the posterior points with `leg` added, m².
    fn mean_variance_with_m2(&self, leg: &[Point3]) -> f64 {
        match self {
            Self::Fisher(base) => {
                base.iter()
                    .map(|information| {
                        let mut with_leg = information.clone();
                        with_leg.add(leg.iter().copied());
                        horizontal_variance_m2(with_leg.horizontal_variance_m2())
                    })
                    .sum::<f64>()
                    / base.len() as f64
            }
            Self::PlainFit(base) => {
                let table = base
                    .first()
                    .map(|c| c.correlations(leg))
                    .unwrap_or_default();
                base.iter()
                    .map(|c| horizontal_variance_m2(c.horizontal_variance_with_m2(leg, &table)))
                    .sum::<f64>()
                    / base.len() as f64
            }
        }
    }
}

/// The planner scores the horizontal position (the source altitude is the ROI floor).
const HORIZONTAL_DIMS: usize = 2;

/// A horizontal variance, m²; a large value when singular (`None`).
fn horizontal_variance_m2(variance_m2: Option<f64>) -> f64 {
    const SINGULAR_VARIANCE_M2: f64 = 1e12;
    variance_m2.map_or(SINGULAR_VARIANCE_M2, |v| v.min(SINGULAR_VARIANCE_M2))
}

/// Points that stand for the posterior: the estimate and the ends of the
/// 1-σ axes of its horizontal covariance (±`leg_length_m` without one), in the ROI.
fn posterior_points(
    posterior: &Posterior<'_>,
    config: &PlannerConfig,
    roi: &RegionOfInterest,
) -> Vec<Point3> {
    let e = posterior.estimate;
    let mut points = vec![e];
    let axes: Vec<(f64, f64)> = match posterior.covariance {
        Some(c) => {
            let h = c.horizontal();
            let m = nalgebra::Matrix2::new(h[0][0], h[0][1], h[1][0], h[1][1]);
            let eig = m.symmetric_eigen();
            (0..2)
                .map(|i| {
                    let sd = eig.eigenvalues[i].max(0.0).sqrt();
                    (sd * eig.eigenvectors[(0, i)], sd * eig.eigenvectors[(1, i)])
                })
                .collect()
        }
        None => vec![(config.leg_length_m, 0.0), (0.0, config.leg_length_m)],
    };
    for (ax, ay) in axes {
        for sign in [1.0, -1.0] {
            points.push(roi.clamp(&Point3::new(e.x_m + sign * ax, e.y_m + sign * ay, e.z_m)));
        }
    }
    points
}

/// The next leg by expected information: after the opening pattern,
/// each allowed candidate (headings × lengths) is scored by the mean, over the
/// posterior points, of the horizontal CRB variance of all samples plus the
/// candidate's; the lowest wins. `None` when the airspace allows no candidate.
pub fn information_waypoint(
    current: &Point3,
    previous_heading_rad: f64,
    posterior: &Posterior<'_>,
    config: &PlannerConfig,
    airspace: &Airspace<'_>,
) -> Option<(Point3, LegPlan)> {
    let longest_m = config.max_leg_length_m;
    if posterior.legs_flown < config.opening_legs {
        return across_previous_leg(
            current,
            previous_heading_rad,
            &posterior.estimate,
            longest_m,
            config,
            airspace,
        );
    }
    // Far from the estimate a leg carries little information wherever it
    // goes, and the posterior is a poor guide: close in first.
    if current.horizontal_distance_m(&posterior.estimate) > config.approach_distance_m {
        return toward_estimate(
            current,
            previous_heading_rad,
            &posterior.estimate,
            longest_m,
            config,
            airspace,
        );
    }
    let points = posterior_points(posterior, config, airspace.roi);
    let base = Precision::of(posterior, &points);
    let headings = config.information_headings.max(1);
    let lengths = config.information_lengths.max(1);
    let mut best: Option<(f64, Point3)> = None;
    for l in 0..lengths {
        let length = if lengths == 1 {
            longest_m
        } else {
            config.min_leg_length_m
                + (longest_m - config.min_leg_length_m) * l as f64 / (lengths - 1) as f64
        };
        for h in 0..headings {
            let heading = std::f64::consts::TAU * h as f64 / headings as f64;
            let end = endpoint(current, heading, length, config.altitude_m);
            if !airspace.allows_leg(current, &end) {
                continue;
            }
            let start = Point3::new(current.x_m, current.y_m, config.altitude_m);
            let positions = leg_positions(&start, &end, config.sample_spacing_m);
            let score = base.mean_variance_with_m2(&positions[1.min(positions.len())..]);
            if best.as_ref().is_none_or(|(b, _)| score < *b) {
                best = Some((score, end));
            }
        }
    }
    match best {
        Some((_, w)) => Some((w, LegPlan::InformationDriven)),
        None => toward_estimate(
            current,
            previous_heading_rad,
            &posterior.estimate,
            longest_m,
            config,
            airspace,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    const ROI: RegionOfInterest = RegionOfInterest::ground(-625.0, 625.0, -625.0, 625.0);

    fn open_air() -> Airspace<'static> {
        Airspace {
            roi: &ROI,
            no_fly: &[],
        }
    }

    #[test]
    fn heads_toward_the_estimate_by_one_leg_length() {
        let cfg = PlannerConfig::default();
        let (w, plan) = next_waypoint(
            &Point3::new(0.0, 0.0, 100.0),
            0.0,
            &Point3::new(300.0, 400.0, 0.0),
            &cfg,
            &open_air(),
        )
        .unwrap();
        assert_eq!(plan, LegPlan::TowardEstimate);
        assert!((w.x_m - 60.0).abs() < 1e-9 && (w.y_m - 80.0).abs() < 1e-9 && w.z_m == 100.0);
    }

    #[test]
    fn near_the_estimate_it_crosses_the_previous_leg() {
        let cfg = PlannerConfig::default();
        // Flying east, estimate 30 m ahead and 10 m to the south.
        let (w, plan) = next_waypoint(
            &Point3::new(0.0, 0.0, 100.0),
            0.0,
            &Point3::new(30.0, -10.0, 0.0),
            &cfg,
            &open_air(),
        )
        .unwrap();
        assert_eq!(plan, LegPlan::AcrossPreviousLeg);
        assert!(w.x_m.abs() < 1e-9 && (w.y_m + 100.0).abs() < 1e-9, "{w:?}");
    }

    #[test]
    fn polygon_containment_and_crossing() {
        let square = Polygon {
            vertices_m: vec![[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]],
        };
        assert!(square.contains(5.0, 5.0));
        assert!(!square.contains(15.0, 5.0));
        // A flight passing straight through, with both ends outside.
        assert!(square.blocks(
            &Point3::new(-5.0, 5.0, 100.0),
            &Point3::new(15.0, 5.0, 100.0)
        ));
        assert!(!square.blocks(
            &Point3::new(-5.0, 15.0, 100.0),
            &Point3::new(15.0, 15.0, 100.0)
        ));
    }

    /// Random positions, estimates and posteriors: no planner mode ever
    /// proposes a waypoint outside the ROI, inside a no-fly zone, or a leg across one.
    #[test]
    fn waypoints_never_leave_the_roi_or_enter_a_no_fly_zone() {
        let roi = RegionOfInterest::ground(-300.0, 300.0, -300.0, 300.0);
        let zones = vec![
            Polygon {
                vertices_m: vec![[-50.0, -50.0], [60.0, -40.0], [40.0, 70.0], [-60.0, 40.0]],
            },
            Polygon {
                vertices_m: vec![[150.0, -300.0], [300.0, -300.0], [300.0, -150.0]],
            },
        ];
        let air = Airspace {
            roi: &roi,
            no_fly: &zones,
        };
        let channel = ChannelConfig::default();
        let mut rng = SeededRng::from_seed(5);
        let mut checked = 0;
        for i in 0..1500 {
            let cur = Point3::new(
                rng.uniform_in(-300.0, 300.0),
                rng.uniform_in(-300.0, 300.0),
                100.0,
            );
            let est = Point3::new(
                rng.uniform_in(-300.0, 300.0),
                rng.uniform_in(-300.0, 300.0),
                0.0,
            );
            if !air.allows_point(&cur) {
                continue;
            }
            let cfg = PlannerConfig {
                mode: if i % 2 == 0 {
                    crate::config::PlanningMode::TowardEstimate
                } else {
                    crate::config::PlanningMode::InformationDriven
                },
                ..PlannerConfig::default()
            };
            let samples: Vec<Sample> = (0..11)
                .map(|k| {
                    Sample::new(
                        Point3::new(cur.x_m - 10.0 * k as f64, cur.y_m, 100.0),
                        -60.0,
                    )
                })
                .collect();
            let cov = Covariance::from_matrix(&DMatrix::from_row_slice(
                2,
                2,
                &[400.0, 50.0, 50.0, 900.0],
            ));
            let posterior = Posterior {
                samples: &samples,
                channel: &channel,
                estimate: est,
                covariance: Some(&cov),
                legs_flown: 3,
                decorrelation_m: None,
                nugget_fraction: 0.0,
                plain_fit: false,
            };
            let heading = rng.uniform_in(0.0, 7.0);
            let proposals = [
                next_waypoint(&cur, heading, &est, &cfg, &air).map(|w| w.0),
                information_waypoint(&cur, heading, &posterior, &cfg, &air).map(|w| w.0),
                first_waypoint(&cur, &cfg, &air, &mut rng),
            ];
            for w in proposals.into_iter().flatten() {
                // No leg longer than the longest either planner may fly.
                assert!(
                    cur.horizontal_distance_m(&w)
                        <= cfg.leg_length_m.max(cfg.max_leg_length_m) + 1e-9,
                    "{cur:?} → {w:?} is too long"
                );
                assert!(roi.contains_horizontal(&w), "{w:?} outside the ROI");
                assert!(air.allows_point(&w), "{w:?} inside a no-fly zone");
                assert!(
                    air.allows_leg(&cur, &w),
                    "{cur:?} → {w:?} crosses a no-fly zone"
                );
                checked += 1;
            }
        }
        assert!(checked > 2000, "only {checked} proposals checked");
    }

    /// The information-driven leg lies within `[min_leg_length_m,
    /// max_leg_length_m]` and the paper's leg is `L`, for posteriors
    /// with and without correlated shadowing.
    #[test]
    fn legs_keep_to_their_configured_lengths() {
        let channel = ChannelConfig::default();
        let cfg = PlannerConfig::default();
        let mut rng = SeededRng::from_seed(11);
        let current = Point3::new(0.0, 0.0, 100.0);
        for trial in 0..40 {
            let estimate = Point3::new(
                rng.uniform_in(-140.0, 140.0),
                rng.uniform_in(-140.0, 140.0),
                0.0,
            );
            let samples: Vec<Sample> = (0..=20)
                .map(|k| Sample::new(Point3::new(-200.0 + 10.0 * k as f64, 0.0, 100.0), -60.0))
                .collect();
            let posterior = Posterior {
                samples: &samples,
                channel: &channel,
                estimate,
                covariance: None,
                legs_flown: 3,
                decorrelation_m: (trial % 2 == 1).then_some(50.0),
                nugget_fraction: 0.0,
                plain_fit: false,
            };
            let (w, plan) =
                information_waypoint(&current, 0.0, &posterior, &cfg, &open_air()).unwrap();
            let length = current.horizontal_distance_m(&w);
            assert_eq!(plan, LegPlan::InformationDriven);
            assert!(
                (cfg.min_leg_length_m - 1e-9..=cfg.max_leg_length_m + 1e-9).contains(&length),
                "information leg of {length} m"
            );
            let (w, _) = next_waypoint(&current, 0.0, &estimate, &cfg, &open_air()).unwrap();
            assert!((current.horizontal_distance_m(&w) - cfg.leg_length_m).abs() < 1e-9);
        }
    }

    #[test]
    fn information_prefers_legs_that_see_the_source_from_a_new_angle() {
        // A long straight flight east along y = 0 toward a source north of its end:
        // flying on along the same line adds little; turning north adds most.
        let channel = ChannelConfig::default();
        let samples: Vec<Sample> = (0..=30)
            .map(|k| Sample::new(Point3::new(-300.0 + 10.0 * k as f64, 0.0, 100.0), -60.0))
            .collect();
        let cov =
            Covariance::from_matrix(&DMatrix::from_row_slice(2, 2, &[100.0, 0.0, 0.0, 100.0]));
        let posterior = Posterior {
            samples: &samples,
            channel: &channel,
            estimate: Point3::new(0.0, 150.0, 0.0),
            covariance: Some(&cov),
            legs_flown: 3,
            decorrelation_m: None,
            nugget_fraction: 0.0,
            plain_fit: false,
        };
        let cfg = PlannerConfig {
            mode: crate::config::PlanningMode::InformationDriven,
            ..PlannerConfig::default()
        };
        let (w, plan) = information_waypoint(
            &Point3::new(0.0, 0.0, 100.0),
            0.0,
            &posterior,
            &cfg,
            &open_air(),
        )
        .unwrap();
        assert_eq!(plan, LegPlan::InformationDriven);
        assert!(
            w.y_m > 30.0,
            "expected a leg toward the source's side, got {w:?}"
        );
    }
}
