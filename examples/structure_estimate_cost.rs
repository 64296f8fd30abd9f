//! What the default structure estimate (`batch.structure_estimate:
//! likelihood`) costs a batch solve against the correlogram, in the same
//! run on the same samples: hovered flights of 22–72 readings under a
//! correlated field plus a white share, each solve timed alternately with
//! either setting (docs/PERFORMANCE.md).
//!
//! `cargo run --release --example structure_estimate_cost -- [repetitions]`

#![allow(
    clippy::unwrap_used,
    reason = "a measurement run by hand panics on purpose"
)]

use std::time::Instant;

use rssi_core::batch::{BatchSolverConfig, estimate_batch};
use rssi_core::channel::shadowing_correlation;
use rssi_core::config::{SessionConfig, StructureEstimate};
use rssi_core::geometry::{Point3, Sample};
use rssi_core::rng::SeededRng;

/// A lawnmower of `hovers` hovers 30 m apart at 40 m, 150 m north of the
/// source, with a 60 m field (σ 4 dB, white share 0.3).
fn flight(config: &SessionConfig, hovers: usize) -> Vec<Sample> {
    let source = Point3::new(0.0, 0.0, 0.0);
    let positions: Vec<Point3> = (0..hovers)
        .map(|k| {
            let (row, column) = (k / 12, k % 12);
            let x = if row % 2 == 0 { column } else { 11 - column } as f64;
            Point3::new(-165.0 + 30.0 * x, 150.0 + 60.0 * row as f64, 40.0)
        })
        .collect();
    let n = positions.len();
    let covariance = nalgebra::DMatrix::from_fn(n, n, |i, j| {
        let white = if i == j { 0.3 } else { 0.0 };
        16.0 * (white + 0.7 * shadowing_correlation(&positions[i], &positions[j], 60.0))
    });
    let factor = covariance.cholesky().unwrap();
    let mut rng = SeededRng::from_seed(hovers as u64);
    let z = nalgebra::DVector::from_fn(n, |_, _| rng.standard_normal());
    let field = factor.l() * z;
    let power = config.channel.reference_power_dbm(20.0);
    positions
        .iter()
        .zip(field.iter())
        .map(|(p, e)| Sample::new(*p, config.channel.mean_rssi_dbm(power, &source, p) + e))
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let repetitions: usize = std::env::args().nth(1).map_or(40, |r| r.parse().unwrap());
    let likelihood = SessionConfig::default();
    let mut correlogram = likelihood;
    correlogram.batch.structure_estimate = StructureEstimate::Correlogram;
    println!("| readings | likelihood ms | correlogram ms | ratio |");
    println!("|---|---|---|---|");
    for hovers in [22, 36, 48, 72] {
        let samples = flight(&likelihood, hovers);
        let (mut with, mut without) = (Vec::new(), Vec::new());
        for _ in 0..repetitions {
            for (config, times) in [(&likelihood, &mut with), (&correlogram, &mut without)] {
                let solver = BatchSolverConfig::from_session(config);
                let start = Instant::now();
                std::hint::black_box(estimate_batch(
                    &samples,
                    solver,
                    &[],
                    &mut SeededRng::from_seed(1),
                ));
                times.push(start.elapsed().as_secs_f64() * 1e3);
            }
        }
        let (a, b) = (median(with), median(without));
        println!("| {hovers} | {a:.2} | {b:.2} | {:.2} |", a / b);
    }
}
