//! Why the batch fit sometimes ends far off on the ground route
//! (docs/RESULTS.md, "The ground route's far misses"): for each trial of the
//! `ground_route` scenario flown with the session defaults, how far the
//! final estimate and the source lie from the centre of the samples, and
//! the fit's own cost (its estimated whitening, profiled power) at the
//! estimate and at the source. An estimate outside the loop whose cost is
//! below the source's is the model's answer, not a search that missed.
//!
//! `cargo run --example ground_route_diagnosis -- TRIALS SEED`
//! (defaults 40 and 5151).

#![allow(
    clippy::unwrap_used,
    reason = "a diagnosis run by hand panics on purpose"
)]

use rayon::prelude::*;
use rssi_core::batch::ProfiledMlProblem;
use rssi_core::config::SessionConfig;
use rssi_core::geometry::Point3;
use rssi_core::lm::ResidualModel;
use rssi_locator::experiments::realistic::ground_route_conditions;
use rssi_locator::simulation::{REALISTIC_ROI, RealisticTrial, fly_realistic};

/// One trial: errors and distances in m, costs in dB².
struct Row {
    t: u64,
    error_m: f64,
    estimate_from_centre_m: f64,
    source_from_centre_m: f64,
    cost_at_estimate: f64,
    cost_at_source: f64,
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let trials: u64 = args.first().map_or(40, |a| a.parse().unwrap());
    let seed: u64 = args.get(1).map_or(5151, |a| a.parse().unwrap());
    let conditions = ground_route_conditions();
    let rows: Vec<Row> = (0..trials)
        .into_par_iter()
        .map(|t| {
            let trial = RealisticTrial::draw(seed, t, &REALISTIC_ROI, &conditions);
            let config =
                trial.session_config(SessionConfig::default(), &REALISTIC_ROI, &conditions);
            let mut session = trial.session(config).unwrap();
            let mut world = trial.world();
            let record = fly_realistic(&mut session, &mut world, &trial).unwrap();
            let last = record.outcomes.last().unwrap();
            let fit = last.batch.as_ref().unwrap();
            let samples = session.all_samples();
            let n = samples.len() as f64;
            let centre = Point3::new(
                samples.iter().map(|s| s.position.x_m).sum::<f64>() / n,
                samples.iter().map(|s| s.position.y_m).sum::<f64>() / n,
                0.0,
            );
            let mut problem =
                ProfiledMlProblem::new(&samples, &config.channel, 2, REALISTIC_ROI.z_min_m);
            if let (Some(d), Some(tau)) = (fit.decorrelation_m, fit.nugget_fraction) {
                problem = problem.with_correlation(Some(d), tau);
            }
            let at = |p: &Point3| [p.x_m, p.y_m];
            Row {
                t,
                error_m: last.estimate.horizontal_distance_m(&trial.source),
                estimate_from_centre_m: last.estimate.horizontal_distance_m(&centre),
                source_from_centre_m: trial.source.horizontal_distance_m(&centre),
                cost_at_estimate: problem.cost(&at(&last.estimate)),
                cost_at_source: problem.cost(&at(&trial.source)),
            }
        })
        .collect();
    println!("ground_route, seed {seed}, {trials} trials");
    println!(
        "| trial | error m | estimate from centre m | source from centre m | cost at estimate | cost at source |"
    );
    println!("|---|---|---|---|---|---|");
    let far: Vec<&Row> = rows.iter().filter(|r| r.error_m > FAR_M).collect();
    for r in &far {
        println!(
            "| {} | {:.0} | {:.0} | {:.0} | {:.1} | {:.1} |",
            r.t,
            r.error_m,
            r.estimate_from_centre_m,
            r.source_from_centre_m,
            r.cost_at_estimate,
            r.cost_at_source
        );
    }
    let below = far
        .iter()
        .filter(|r| r.cost_at_estimate < r.cost_at_source)
        .count();
    let outside = far
        .iter()
        .filter(|r| r.estimate_from_centre_m > FAR_M)
        .count();
    println!(
        "{} of {trials} trials end more than {FAR_M} m off; of those, {outside} lie more than {FAR_M} m from the samples' centre and {below} have a cost below the source's",
        far.len()
    );
}

/// A miss counted as far, m (the loop's radius is at most 200 m).
const FAR_M: f64 = 200.0;
