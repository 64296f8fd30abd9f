//! `rssi-locator experiment` with a small trial count: CSV columns, a row for
//! every method, and near-zero error on noise-free trials.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

use std::path::PathBuf;

use rssi_core::config::PlannerConfig;
use rssi_locator::experiments::{self, ALL_METHODS, ExperimentOptions, PLANNING_METHODS};

fn out_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("rssi-locator-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn read_csv(path: &PathBuf) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines
        .next()
        .unwrap()
        .split(',')
        .map(str::to_owned)
        .collect();
    let rows = lines
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    (header, rows)
}

const ROW_COLUMNS: [&str; 10] = [
    "method",
    "legs",
    "trials",
    "rmse_m",
    "median_m",
    "p90_m",
    "success_rate",
    "mean_solve_ms",
    "crb_rms_m",
    "crb_median_m",
];

#[test]
fn every_experiment_writes_its_tables_and_figures() {
    let dir = out_dir("smoke");
    let options = ExperimentOptions {
        trials: 2,
        out_dir: dir.clone(),
        progress: false,
        ..ExperimentOptions::default()
    };
    let files = experiments::run("all", &options).unwrap();
    for f in &files {
        let len = std::fs::metadata(f).unwrap().len();
        assert!(len > 100, "{} is {len} bytes", f.display());
    }
    for (csv, extra) in [
        ("legs.csv", vec![]),
        ("snr.csv", vec!["reading", "snr_db", "estimator_sigma_db"]),
        ("sigma.csv", vec!["noise", "sigma_db", "start"]),
    ] {
        let (header, rows) = read_csv(&dir.join(csv));
        let expected: Vec<String> = extra
            .iter()
            .chain(ROW_COLUMNS.iter())
            .map(|s| s.to_string())
            .collect();
        assert_eq!(header, expected, "{csv}");
        let method_col = header.iter().position(|h| h == "method").unwrap();
        for m in ALL_METHODS {
            assert!(
                rows.iter().any(|r| r[method_col] == m.name()),
                "{csv} has no row for {}",
                m.name()
            );
        }
        assert!(rows.iter().all(|r| r.len() == header.len()));
    }
    for name in [
        "legs",
        "snr_dbm",
        "snr_linear",
        "sigma_random_start",
        "sigma_near_start",
        "trajectory_progressive",
        "trajectory_batch_ml",
    ] {
        for ext in ["svg", "png"] {
            assert!(
                files.contains(&dir.join(format!("{name}.{ext}"))),
                "missing {name}.{ext}"
            );
        }
    }
    let (header, rows) = read_csv(&dir.join("planning.csv"));
    let mut expected: Vec<String> = ["noise", "sigma_db"]
        .iter()
        .chain(ROW_COLUMNS.iter())
        .map(|s| s.to_string())
        .collect();
    expected.extend(["mean_legs_flown", "mean_distance_m", "coverage"].map(String::from));
    assert_eq!(header, expected, "planning.csv");
    for m in PLANNING_METHODS {
        assert!(
            rows.iter().any(|r| r[2] == m.name()),
            "planning.csv has no row for {}",
            m.name()
        );
    }
    let legs_col = header.iter().position(|h| h == "mean_legs_flown").unwrap();
    assert!(
        rows.iter()
            .all(|r| r[legs_col].parse::<f64>().unwrap() <= 30.0)
    );
    // The distance flown grows with the legs and never exceeds 30 of the longest legs.
    let distance_col = header.iter().position(|h| h == "mean_distance_m").unwrap();
    let longest_m = PlannerConfig::default()
        .leg_length_m
        .max(PlannerConfig::default().max_leg_length_m);
    assert!(rows.iter().all(|r| {
        let d: f64 = r[distance_col].parse().unwrap();
        d > 0.0 && d <= 30.0 * longest_m + 1e-6
    }));
    let (bounds_header, bounds) = read_csv(&dir.join("planning_bounds.csv"));
    assert_eq!(
        bounds_header,
        [
            "noise",
            "sigma_db",
            "flight_m",
            "crb_rms_m",
            "gaussian_median_m"
        ]
    );
    // The ideal circle's bound: finite, smaller for the longer flight, and
    // larger under correlated shadowing than i.i.d. at the same σ.
    let crb = |noise: &str, flight: &str| -> f64 {
        bounds
            .iter()
            .find(|r| r[0] == noise && r[1] == "4" && r[2] == flight)
            .unwrap()[3]
            .parse()
            .unwrap()
    };
    assert!(crb("iid", "6000") < crb("iid", "3000"));
    assert!(crb("correlated_50m", "6000") > 2.0 * crb("iid", "6000"));
    let (_, legs_rows) = read_csv(&dir.join("legs.csv"));
    assert_eq!(legs_rows.len(), ALL_METHODS.len() * 10);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn noise_free_trials_give_near_zero_error() {
    let dir = out_dir("noise-free");
    let options = ExperimentOptions {
        trials: 4,
        out_dir: dir.clone(),
        progress: false,
        noise_free: true,
        ..ExperimentOptions::default()
    };
    experiments::run("legs", &options).unwrap();
    let (header, rows) = read_csv(&dir.join("legs.csv"));
    let col = |name: &str| header.iter().position(|h| h == name).unwrap();
    let batch_after_10 = rows
        .iter()
        .find(|r| r[col("method")] == "batch_ml" && r[col("legs")] == "10")
        .unwrap();
    let rmse: f64 = batch_after_10[col("rmse_m")].parse().unwrap();
    assert!(
        rmse < 0.01,
        "noise-free batch ML RMSE after 10 legs: {rmse} m"
    );
    // The paper's per-leg estimate of a noise-free leg is exact or its mirror image;
    // after ten legs, with the ambiguity settled by the prior from leg 2 on, the fused
    // estimate still carries the first leg's pick, so only batch ML must be exact.
    let _ = std::fs::remove_dir_all(&dir);
}

/// `rssi-locator experiment` writes into `./results/` by default, refuses a
/// non-empty folder (leaving its files as they were) and overwrites only
/// with `--force`: a quick try never replaces committed results.
#[test]
fn experiment_writes_results_and_never_overwrites_without_force() {
    use std::process::Command;
    let cwd = out_dir("no-overwrite");
    std::fs::create_dir_all(&cwd).unwrap();
    let experiment = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_rssi-locator"))
            .current_dir(&cwd)
            .args(["experiment", "legs", "--trials", "1", "--quiet"])
            .args(extra)
            .env_remove("RSSI_LOCATOR_OUT")
            .env_remove("RSSI_LOCATOR_FORCE")
            .output()
            .unwrap()
    };
    let first = experiment(&[]);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let results = cwd.join(experiments::DEFAULT_OUT_DIR);
    assert_eq!(experiments::DEFAULT_OUT_DIR, "results");
    let csv = results.join("legs.csv");
    assert!(csv.is_file(), "no {}", csv.display());
    assert!(results.join("legs.png").is_file());

    // A second run into the same (now non-empty) folder is refused and touches nothing.
    std::fs::write(&csv, "kept\n").unwrap();
    let again = experiment(&[]);
    assert!(!again.status.success(), "a non-empty --out was overwritten");
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("is not empty") && stderr.contains("--force"),
        "{stderr}"
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), "kept\n");

    // Any other non-empty folder is refused too; an empty one is fine.
    let other = cwd.join("other");
    std::fs::create_dir_all(&other).unwrap();
    let into_empty = experiment(&["--out", "other"]);
    assert!(into_empty.status.success());
    assert!(other.join("legs.csv").is_file());

    // --force overwrites.
    let forced = experiment(&["--force"]);
    assert!(
        forced.status.success(),
        "{}",
        String::from_utf8_lossy(&forced.stderr)
    );
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.starts_with("method,legs,"), "{text}");
    let _ = std::fs::remove_dir_all(&cwd);
}
