//! Two rows of `rssi-locator experiment realistic`, trial by trial: both fly
//! the same drawn world (source, field, exponent, power) of each trial, so
//! their final errors pair up. Prints, per scenario and over all, the median
//! of each row, how often the second row's error is below the first's, and
//! the sign test's two-sided p-value of that share (ties dropped), and each
//! row's 95 % ellipse coverage: the evidence a default is chosen on
//! (docs/RESULTS.md).
//!
//! `cargo run --example paired_rows -- <trials> <seed> <row A> <row B> [scenarios]`
//! (row names as in the realistic table, `defaults` for the defaults;
//! scenarios comma-separated, every one when omitted).

#![allow(
    clippy::unwrap_used,
    reason = "a comparison run by hand panics on purpose"
)]

use rayon::prelude::*;
use rssi_locator::experiments::ExperimentOptions;
use rssi_locator::experiments::realistic::{
    REALISTIC_ROWS, RealisticRow, realistic_scenarios, run_realistic_trial,
};

fn row(name: &str) -> &'static RealisticRow {
    REALISTIC_ROWS
        .iter()
        .find(|r| r.name == name)
        .unwrap_or_else(|| panic!("no realistic row named {name}"))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Two-sided sign-test p-value of `wins` out of `n` (normal approximation
/// with continuity correction; n here is in the hundreds).
fn sign_test_p(wins: usize, n: usize) -> f64 {
    if n == 0 {
        return 1.0;
    }
    let (w, n) = (wins as f64, n as f64);
    let z = ((w - n / 2.0).abs() - 0.5).max(0.0) / (n / 4.0).sqrt();
    erfc(z / std::f64::consts::SQRT_2)
}

/// Complementary error function (Numerical Recipes' `erfcc`, |error| < 1.2e-7).
fn erfc(x: f64) -> f64 {
    /// The polynomial's coefficients in `t`, highest power first (Horner).
    const COEFFICIENTS: [f64; 10] = [
        0.170_872_77,
        -0.822_152_23,
        1.488_515_87,
        -1.135_203_98,
        0.278_868_07,
        -0.186_288_06,
        0.096_784_18,
        0.374_091_96,
        1.000_023_68,
        -1.265_512_23,
    ];
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let polynomial = COEFFICIENTS.iter().fold(0.0, |acc, c| acc * t + c);
    let r = t * (-z * z + polynomial).exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let trials: usize = args.first().map_or(100, |a| a.parse().unwrap());
    let seed: u64 = args.get(1).map_or(5151, |a| a.parse().unwrap());
    let a = row(args.get(2).map_or("defaults", String::as_str));
    let b = row(args
        .get(3)
        .map_or("batch.estimate_decorrelation=true", String::as_str));
    let options = ExperimentOptions {
        trials,
        seed,
        progress: false,
        ..ExperimentOptions::default()
    };
    println!(
        "A = {}, B = {}, seed {seed}, {trials} trials per scenario",
        a.name, b.name
    );
    println!(
        "| scenario | A median m | B median m | B better | B worse | sign test p | A coverage | B coverage |"
    );
    println!("|---|---|---|---|---|---|---|---|");
    let mut all = Vec::new();
    // An optional fifth argument names the scenarios to fly (comma-separated).
    let wanted: Option<Vec<String>> = args
        .get(4)
        .map(|s| s.split(',').map(str::to_owned).collect());
    for (name, conditions) in realistic_scenarios()
        .into_iter()
        .filter(|(n, _)| wanted.as_ref().is_none_or(|w| w.iter().any(|x| x == n)))
    {
        let pairs: Vec<Pair> = (0..trials)
            .into_par_iter()
            .map(|t| {
                let oa = run_realistic_trial(a, &conditions, &options, t).unwrap();
                let ob = run_realistic_trial(b, &conditions, &options, t).unwrap();
                Pair {
                    a_m: oa.error_m,
                    b_m: ob.error_m,
                    a_covered: oa.covered,
                    b_covered: ob.covered,
                }
            })
            .collect();
        report(name, &pairs);
        all.extend(pairs);
    }
    report("all", &all);
}

/// One trial of both rows: their final errors, m, and whether each 95 %
/// ellipse held the source (`None`: no ellipse).
struct Pair {
    a_m: f64,
    b_m: f64,
    a_covered: Option<bool>,
    b_covered: Option<bool>,
}

/// Share of the trials with an ellipse whose ellipse held the source, as a
/// table cell (– when none has one).
fn coverage(covered: impl Iterator<Item = Option<bool>>) -> String {
    let judged: Vec<bool> = covered.flatten().collect();
    if judged.is_empty() {
        return "–".to_owned();
    }
    let held = judged.iter().filter(|c| **c).count();
    format!("{:.0} %", 100.0 * held as f64 / judged.len() as f64)
}

fn report(name: &str, pairs: &[Pair]) {
    let better = pairs.iter().filter(|p| p.b_m < p.a_m).count();
    let worse = pairs.iter().filter(|p| p.b_m > p.a_m).count();
    println!(
        "| {name} | {:.1} | {:.1} | {better} | {worse} | {:.3} | {} | {} |",
        median(pairs.iter().map(|p| p.a_m).collect()),
        median(pairs.iter().map(|p| p.b_m).collect()),
        sign_test_p(better, better + worse),
        coverage(pairs.iter().map(|p| p.a_covered)),
        coverage(pairs.iter().map(|p| p.b_covered)),
    );
}
