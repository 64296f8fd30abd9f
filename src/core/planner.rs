//! Where to fly next (ALGORITHM.md §5).

use serde::{Deserialize, Serialize};

use super::config::PlannerConfig;
use super::geometry::{Point3, RegionOfInterest};
use super::rng::SeededRng;

/// How the next waypoint was chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LegPlan {
    /// Leg 1: a seeded random heading from the start.
    RandomHeading,
    /// `L` toward the estimate.
    TowardEstimate,
    /// Within `L` of the estimate: across the previous leg, toward the
    /// estimate's side (a zero-length leg carries no information, and the
    /// turn breaks the mirror ambiguity).
    AcrossPreviousLeg,
}

fn endpoint(from: &Point3, heading_rad: f64, length_m: f64, altitude_m: f64) -> Point3 {
    let (s, c) = heading_rad.sin_cos();
    Point3::new(from.x_m + length_m * c, from.y_m + length_m * s, altitude_m)
}

/// The end of a leg of length `L` from `from` on `heading_rad`, or on the
/// nearest heading (alternating turns of 360°/candidates) whose end stays in
/// the ROI; clamped into the ROI when none does.
fn waypoint_inside(
    from: &Point3,
    heading_rad: f64,
    config: &PlannerConfig,
    roi: &RegionOfInterest,
) -> Point3 {
    let candidates = config.heading_candidates.max(1);
    let step = std::f64::consts::TAU / candidates as f64;
    for k in 0..=candidates {
        let turn = if k % 2 == 0 {
            (k / 2) as f64
        } else {
            -(k.div_ceil(2) as f64)
        };
        let p = endpoint(
            from,
            heading_rad + turn * step,
            config.leg_length_m,
            config.altitude_m,
        );
        if roi.contains_horizontal(&p) {
            return p;
        }
    }
    let mut p = roi.clamp(&endpoint(
        from,
        heading_rad,
        config.leg_length_m,
        config.altitude_m,
    ));
    p.z_m = config.altitude_m;
    p
}

/// Leg 1: `L` from the start on a seeded random heading (turned if needed to stay in the ROI).
pub fn first_waypoint(
    start: &Point3,
    config: &PlannerConfig,
    roi: &RegionOfInterest,
    rng: &mut SeededRng,
) -> Point3 {
    let heading = rng.uniform_in(0.0, std::f64::consts::TAU);
    waypoint_inside(start, heading, config, roi)
}

/// The waypoint after a leg that ended at `current`, flown along
/// `previous_heading_rad`, given the current `estimate`.
pub fn next_waypoint(
    current: &Point3,
    previous_heading_rad: f64,
    estimate: &Point3,
    config: &PlannerConfig,
    roi: &RegionOfInterest,
) -> (Point3, LegPlan) {
    let dx = estimate.x_m - current.x_m;
    let dy = estimate.y_m - current.y_m;
    let distance = dx.hypot(dy);
    if distance >= config.leg_length_m {
        return (
            waypoint_inside(current, dy.atan2(dx), config, roi),
            LegPlan::TowardEstimate,
        );
    }
    // Perpendicular to the previous leg, on the estimate's side (left when it lies on the line).
    let left = previous_heading_rad + std::f64::consts::FRAC_PI_2;
    let (ls, lc) = left.sin_cos();
    let side = if lc * dx + ls * dy >= 0.0 {
        left
    } else {
        left + std::f64::consts::PI
    };
    (
        waypoint_inside(current, side, config, roi),
        LegPlan::AcrossPreviousLeg,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heads_toward_the_estimate_by_one_leg_length() {
        let cfg = PlannerConfig::default();
        let roi = RegionOfInterest::ground(-625.0, 625.0, -625.0, 625.0);
        let (w, plan) = next_waypoint(
            &Point3::new(0.0, 0.0, 100.0),
            0.0,
            &Point3::new(300.0, 400.0, 0.0),
            &cfg,
            &roi,
        );
        assert_eq!(plan, LegPlan::TowardEstimate);
        assert!((w.x_m - 60.0).abs() < 1e-9 && (w.y_m - 80.0).abs() < 1e-9 && w.z_m == 100.0);
    }

    #[test]
    fn near_the_estimate_it_crosses_the_previous_leg() {
        let cfg = PlannerConfig::default();
        let roi = RegionOfInterest::ground(-625.0, 625.0, -625.0, 625.0);
        // Flying east, estimate 30 m ahead and 10 m to the south.
        let (w, plan) = next_waypoint(
            &Point3::new(0.0, 0.0, 100.0),
            0.0,
            &Point3::new(30.0, -10.0, 0.0),
            &cfg,
            &roi,
        );
        assert_eq!(plan, LegPlan::AcrossPreviousLeg);
        assert!(w.x_m.abs() < 1e-9 && (w.y_m + 100.0).abs() < 1e-9, "{w:?}");
    }

    #[test]
    fn waypoints_never_leave_the_roi() {
        let cfg = PlannerConfig::default();
        let roi = RegionOfInterest::ground(-200.0, 200.0, -200.0, 200.0);
        let mut rng = SeededRng::from_seed(5);
        for _ in 0..2000 {
            let cur = Point3::new(
                rng.uniform_in(-200.0, 200.0),
                rng.uniform_in(-200.0, 200.0),
                100.0,
            );
            let est = Point3::new(
                rng.uniform_in(-400.0, 400.0),
                rng.uniform_in(-400.0, 400.0),
                0.0,
            );
            let (w, _) = next_waypoint(&cur, rng.uniform_in(0.0, 7.0), &est, &cfg, &roi);
            assert!(roi.contains_horizontal(&w), "{w:?}");
            let f = first_waypoint(&cur, &cfg, &roi, &mut rng);
            assert!(roi.contains_horizontal(&f), "{f:?}");
        }
    }
}
