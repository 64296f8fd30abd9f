//! The realistic world of issue 15: each effect does what it claims, and
//! nothing else changes when it is switched.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

use rssi_core::config::SessionConfig;
use rssi_core::geometry::{Point3, Sample};
use rssi_core::rng::SeededRng;
use rssi_locator::experiments::ExperimentOptions;
use rssi_locator::experiments::realistic::{
    REALISTIC_ROWS, realistic_scenarios, run_realistic_trial, summarise,
};
use rssi_locator::simulation::{
    CorrelatedField, FlightRecord, OverheadNull, REALISTIC_KEEP_OUT_M, REALISTIC_ROI,
    RealisticConditions, RealisticEffects, RealisticTrial, RepeatedHovers, Route, World,
    WorldConfig, fly_realistic,
};

/// A world with nothing but `effects`: no paper shadowing, no floor.
fn bare_world(effects: RealisticEffects, seed: u64) -> World {
    let mut config = WorldConfig::realistic(Point3::new(0.0, 0.0, 0.0));
    config.sensor_floor_dbm = -1000.0;
    config.effects = Some(effects);
    World::new(config, seed)
}

fn no_effects() -> RealisticEffects {
    RealisticEffects {
        readings_per_hover: 1,
        nugget_sigma_db: 0.0,
        field: None,
        overhead_null: None,
        repeats: None,
    }
}

/// Noise of each sample: the sample minus the world's noise-free mean.
fn noise_db(world: &World, samples: &[Sample]) -> Vec<f64> {
    samples
        .iter()
        .map(|s| s.rssi_dbm - world.mean_rssi_dbm(&s.position))
        .collect()
}

fn variance(v: &[f64]) -> f64 {
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)
}

/// A line of `n` hovers 30 m apart at 40 m.
fn hover_line(n: usize) -> Vec<Point3> {
    (0..n)
        .map(|k| Point3::new(-3000.0 + 30.0 * k as f64, 150.0, 40.0))
        .collect()
}

#[test]
fn hover_averaging_shrinks_the_white_variance_by_n() {
    // 4000 samples: the relative standard error of a variance is √(2/n) = 2.2 %,
    // so the ratio of two is within ±3.2 % (1σ); the bound of 12 % is > 3.5σ.
    const SAMPLES: usize = 4000;
    const READINGS: usize = 10;
    let sigma_db = 6.0;
    let single = RealisticEffects {
        nugget_sigma_db: sigma_db,
        ..no_effects()
    };
    let averaged = RealisticEffects {
        readings_per_hover: READINGS,
        ..single
    };
    let positions = hover_line(SAMPLES);
    let mut w1 = bare_world(single, 11);
    let mut w10 = bare_world(averaged, 12);
    let s1 = w1.fly_hovers(&positions);
    let s10 = w10.fly_hovers(&positions);
    let v1 = variance(&noise_db(&w1, &s1));
    let v10 = variance(&noise_db(&w10, &s10));
    assert!((v1 / sigma_db.powi(2) - 1.0).abs() < 0.09, "{v1}");
    let ratio = v1 / v10;
    assert!(
        (ratio / READINGS as f64 - 1.0).abs() < 0.12,
        "variance ratio {ratio}, expected {READINGS}"
    );
}

#[test]
fn hover_averaging_leaves_the_correlated_field_whole() {
    let field = CorrelatedField {
        sigma_db: 5.0,
        decorrelation_m: 50.0,
        features: 256,
    };
    let positions = hover_line(200);
    let mut worlds: Vec<World> = [1, 10]
        .into_iter()
        .map(|n| {
            bare_world(
                RealisticEffects {
                    readings_per_hover: n,
                    field: Some(field),
                    ..no_effects()
                },
                5,
            )
        })
        .collect();
    let noises: Vec<Vec<f64>> = worlds
        .iter_mut()
        .map(|w| {
            let s = w.fly_hovers(&positions);
            noise_db(w, &s)
        })
        .collect();
    for (k, p) in positions.iter().enumerate() {
        let f = worlds[0].field_db(p);
        assert!((noises[0][k] - f).abs() < 1e-9 && (noises[1][k] - f).abs() < 1e-9);
    }
    // The field is not zero: it has its σ (loosely: 200 correlated values).
    let v = variance(&noises[0]);
    assert!(v > 0.25 * 25.0, "{v}");
}

#[test]
fn the_field_has_the_exponential_correlation_at_lag_l() {
    // Over 3000 independent fields: the sample correlation at lag L has a
    // standard error of about (1 − ρ²)/√3000 = 0.016; the bound 0.05 is > 3σ.
    const FIELDS: u64 = 3000;
    let l = 60.0;
    let field = CorrelatedField {
        sigma_db: 4.0,
        decorrelation_m: l,
        features: 256,
    };
    let mut rng = SeededRng::from_seed(99);
    let (mut a, mut b, mut far) = (Vec::new(), Vec::new(), Vec::new());
    for seed in 0..FIELDS {
        let w = bare_world(
            RealisticEffects {
                field: Some(field),
                ..no_effects()
            },
            seed,
        );
        let p = Point3::new(
            rng.uniform_in(-300.0, 300.0),
            rng.uniform_in(-300.0, 300.0),
            40.0,
        );
        let phi = rng.uniform_in(0.0, std::f64::consts::TAU);
        let q = Point3::new(p.x_m + l * phi.cos(), p.y_m + l * phi.sin(), 40.0);
        let r = Point3::new(
            p.x_m + 10.0 * l * phi.cos(),
            p.y_m + 10.0 * l * phi.sin(),
            40.0,
        );
        a.push(w.field_db(&p));
        b.push(w.field_db(&q));
        far.push(w.field_db(&r));
    }
    let corr = |x: &[f64], y: &[f64]| {
        let n = x.len() as f64;
        let (mx, my) = (x.iter().sum::<f64>() / n, y.iter().sum::<f64>() / n);
        let sxy: f64 = x.iter().zip(y).map(|(u, v)| (u - mx) * (v - my)).sum();
        let sxx: f64 = x.iter().map(|u| (u - mx).powi(2)).sum();
        let syy: f64 = y.iter().map(|v| (v - my).powi(2)).sum();
        sxy / (sxx * syy).sqrt()
    };
    let at_l = corr(&a, &b);
    assert!(
        (at_l - (-1.0f64).exp()).abs() < 0.05,
        "correlation at L: {at_l}"
    );
    let at_10l = corr(&a, &far);
    assert!(at_10l.abs() < 0.06, "correlation at 10 L: {at_10l}");
    // Its variance is σ² (relative standard error 2.6 %).
    let v = variance(&a);
    assert!((v / 16.0 - 1.0).abs() < 0.1, "{v}");
}

#[test]
fn the_field_does_not_depend_on_the_flight_order() {
    let effects = RealisticEffects {
        field: Some(CorrelatedField {
            sigma_db: 5.0,
            decorrelation_m: 40.0,
            features: 256,
        }),
        ..no_effects()
    };
    let forward = hover_line(30);
    let backward: Vec<Point3> = forward.iter().rev().copied().collect();
    let mut w1 = bare_world(effects, 8);
    let mut w2 = bare_world(effects, 8);
    let s1 = w1.fly_hovers(&forward);
    let mut s2 = w2.fly_hovers(&backward);
    s2.reverse();
    assert_eq!(s1, s2);
    // A revisit reads the field's value again.
    let again = w1.fly_hovers(&forward[..1]);
    assert_eq!(again[0].rssi_dbm, s1[0].rssi_dbm);
}

#[test]
fn the_overhead_null_has_its_depth_at_the_zenith_and_none_at_the_horizon() {
    let null = OverheadNull { depth_db: 20.0 };
    let source = Point3::new(10.0, -5.0, 0.0);
    let overhead = Point3::new(10.0, -5.0, 40.0);
    assert!((null.loss_db(&source, &overhead) - 20.0).abs() < 1e-9);
    assert!(
        null.loss_db(&source, &Point3::new(5000.0, -5.0, 1e-3))
            .abs()
            < 1e-6
    );
    // Monotone in elevation; a dipole's 3 dB at 45°.
    let mut last = 0.0;
    for k in 1..=40 {
        let loss = null.loss_db(&source, &Point3::new(10.0 + 400.0 / k as f64, -5.0, 40.0));
        assert!(loss > last, "{k}: {loss}");
        last = loss;
    }
    let at_45 = null.loss_db(&source, &Point3::new(50.0, -5.0, 40.0));
    assert!(
        (at_45 - 10.0 * (2.0f64 / (1.0 + 0.01)).log10()).abs() < 1e-9,
        "{at_45}"
    );
    // In a world: the mean RSSI straight overhead is the depth below the isotropic one.
    let iso = bare_world(no_effects(), 1);
    let with_null = bare_world(
        RealisticEffects {
            overhead_null: Some(null),
            ..no_effects()
        },
        1,
    );
    let p = Point3::new(0.0, 0.0, 40.0);
    assert!((iso.mean_rssi_dbm(&p) - with_null.mean_rssi_dbm(&p) - 20.0).abs() < 1e-9);
}

#[test]
fn the_take_off_spot_and_some_hovers_repeat() {
    let effects = RealisticEffects {
        repeats: Some(RepeatedHovers {
            takeoff_hovers: 3,
            repeat_probability: 0.3,
        }),
        nugget_sigma_db: 4.0,
        ..no_effects()
    };
    let mut w = bare_world(effects, 3);
    let line = hover_line(2000);
    let s = w.fly_hovers(&line);
    assert!(s[..3].iter().all(|x| x.position == line[0]));
    assert_ne!(s[3].position, line[0]);
    // A repeat is a fresh reading at the same spot, not a copy.
    assert_ne!(s[0].rssi_dbm, s[1].rssi_dbm);
    // 1999 hovers repeat with p = 0.3: 600 ± 20 (1σ); the bound is 4σ.
    let repeats = s.len() - line.len() - 2;
    assert!((repeats as f64 - 0.3 * 1999.0).abs() < 82.0, "{repeats}");
    // Only the world's very first hover is the take-off spot.
    let takeoff_only = RealisticEffects {
        repeats: Some(RepeatedHovers {
            takeoff_hovers: 3,
            repeat_probability: 0.0,
        }),
        ..no_effects()
    };
    let mut w = bare_world(takeoff_only, 3);
    assert_eq!(w.fly_hovers(&line[..5]).len(), 7);
    assert_eq!(w.fly_hovers(&line[..5]).len(), 5);
    let mut plain = bare_world(no_effects(), 3);
    assert_eq!(plain.fly_hovers(&line).len(), line.len());
}

#[test]
fn the_receiver_floor_reports_a_fixed_value() {
    let mut config = WorldConfig::realistic(Point3::new(0.0, 0.0, 0.0));
    config.sensor_floor_dbm = -70.0;
    let mut w = World::new(config, 4);
    let s = w.fly_hovers(&hover_line(200));
    assert!(s.iter().all(|x| x.rssi_dbm >= -70.0));
    // Far hovers (3 km) are all below it: they read exactly the floor.
    assert!(s[..20].iter().all(|x| x.rssi_dbm == -70.0), "{:?}", &s[..3]);
}

fn fly(trial: &RealisticTrial, conditions: &RealisticConditions) -> FlightRecord {
    let config = trial.session_config(SessionConfig::default(), &REALISTIC_ROI, conditions);
    let mut session = trial.session(config).unwrap();
    let mut world = trial.world();
    fly_realistic(&mut session, &mut world, trial).unwrap()
}

/// Horizontal distance from `c` to the segment `a–b`, m.
fn segment_distance_m(a: &Point3, b: &Point3, c: &Point3) -> f64 {
    let (dx, dy) = (b.x_m - a.x_m, b.y_m - a.y_m);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 {
        (((c.x_m - a.x_m) * dx + (c.y_m - a.y_m) * dy) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a.x_m + t * dx - c.x_m).hypot(a.y_m + t * dy - c.y_m)
}

#[test]
fn the_uav_never_comes_within_the_keep_out_radius() {
    for route in [Route::ClosedLoop, Route::Encircle, Route::Survey] {
        let conditions = RealisticConditions {
            route,
            ..RealisticConditions::default()
        };
        for t in 0..8 {
            let trial = RealisticTrial::draw(2026, t, &REALISTIC_ROI, &conditions);
            let record = fly(&trial, &conditions);
            let path: Vec<Point3> = record.legs.iter().flatten().map(|s| s.position).collect();
            assert!(path.len() >= 7 * 4, "{route:?} {t}: {} hovers", path.len());
            for pair in path.windows(2) {
                let d = segment_distance_m(&pair[0], &pair[1], &trial.source);
                assert!(
                    d >= REALISTIC_KEEP_OUT_M - 1e-6,
                    "{route:?} trial {t}: {d} m from the source"
                );
            }
        }
    }
}

#[test]
fn realistic_draws_lie_in_their_ranges() {
    for route in [Route::ClosedLoop, Route::Encircle, Route::Survey] {
        let c = RealisticConditions {
            route,
            ..RealisticConditions::default()
        };
        for t in 0..50 {
            let trial = RealisticTrial::draw(7, t, &REALISTIC_ROI, &c);
            assert!((30.0..=50.0).contains(&trial.altitude_m));
            assert!((20.0..=40.0).contains(&trial.hover_spacing_m));
            assert!((7..=11).contains(&trial.legs), "{}", trial.legs);
            assert!((0.8..=1.2).contains(&trial.world.exponent_scale));
            assert!(REALISTIC_ROI.contains_horizontal(&trial.start));
            if let Some(route) = &trial.route {
                assert_eq!(route.len(), trial.legs);
                assert!(route.iter().all(|l| (4..=6).contains(&l.len())));
                assert!(route.iter().flatten().all(|p| p.z_m == trial.altitude_m));
            }
        }
    }
    // The closed loop plans legs of 4 to 6 distinct hovers (a leg the
    // airspace shortens may have fewer: at most one in five here).
    let c = RealisticConditions::default();
    let (mut legs, mut in_range) = (0, 0);
    for t in 0..4 {
        let trial = RealisticTrial::draw(7, t, &REALISTIC_ROI, &c);
        for leg in fly(&trial, &c).legs {
            let mut distinct: Vec<Point3> = leg.iter().map(|s| s.position).collect();
            distinct.dedup();
            assert!(distinct.len() <= 6, "{}", distinct.len());
            legs += 1;
            in_range += usize::from(distinct.len() >= 4);
        }
    }
    assert!(5 * in_range >= 4 * legs, "{in_range} of {legs} legs");
}

#[test]
fn same_seed_same_samples_and_switching_one_effect_keeps_the_rest() {
    let c = RealisticConditions::default();
    let a = RealisticTrial::draw(5, 3, &REALISTIC_ROI, &c);
    let b = RealisticTrial::draw(5, 3, &REALISTIC_ROI, &c);
    assert_eq!(a, b);
    assert_eq!(fly(&a, &c), fly(&b, &c));
    let other = RealisticTrial::draw(6, 3, &REALISTIC_ROI, &c);
    assert_ne!(a.source, other.source);
    // Common random numbers: the same source, geometry and seeds without the null.
    let no_null = RealisticConditions {
        overhead_null_depth_db: None,
        ..c
    };
    let n = RealisticTrial::draw(5, 3, &REALISTIC_ROI, &no_null);
    assert_eq!((n.source, n.start, n.legs), (a.source, a.start, a.legs));
    assert_eq!(
        (n.world_seed, n.session_seed),
        (a.world_seed, a.session_seed)
    );
    assert!(n.world.effects.unwrap().overhead_null.is_none());
}

#[test]
fn a_realistic_trial_reports_the_baselines_on_the_same_samples() {
    let options = ExperimentOptions {
        trials: 3,
        progress: false,
        ..ExperimentOptions::default()
    };
    let (name, conditions) = realistic_scenarios()[1];
    assert_eq!(name, "encircle");
    let centroid_row = REALISTIC_ROWS
        .iter()
        .find(|r| r.name == "estimator=weighted_centroid")
        .unwrap();
    let defaults = &REALISTIC_ROWS[0];
    let mut rows = Vec::new();
    for t in 0..options.trials {
        let c = run_realistic_trial(centroid_row, &conditions, &options, t).unwrap();
        let d = run_realistic_trial(defaults, &conditions, &options, t).unwrap();
        // Flown as the estimator on a pre-planned route, the centroid is its own baseline...
        if c.legs_flown == d.legs_flown {
            // ...and the samples of a pre-planned route are every row's.
            assert_eq!(c.grid_fit_error_m, d.grid_fit_error_m);
        }
        // The centroid flown as the estimator is the centroid of the samples.
        assert_eq!(Some(c.error_m), c.centroid_error_m);
        assert_eq!(c.covered, None);
        assert!(d.covered.is_some());
        assert!(d.grid_fit_error_m.unwrap().is_finite());
        rows.push(d);
    }
    let s = summarise(name, defaults.name, &rows);
    assert_eq!(s.trials, 3);
    assert!(s.success_20m <= s.success_50m);
    assert!(s.coverage.is_some());
}

#[test]
fn experiment_realistic_writes_every_row_of_every_scenario() {
    let dir = std::env::temp_dir().join(format!("rssi-locator-realistic-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let options = ExperimentOptions {
        trials: 1,
        out_dir: dir.clone(),
        progress: false,
        ..ExperimentOptions::default()
    };
    let files = rssi_locator::experiments::run("realistic", &options).unwrap();
    assert_eq!(files, vec![dir.join("realistic.csv")]);
    let text = std::fs::read_to_string(&files[0]).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header.join(","),
        rssi_locator::experiments::realistic::REALISTIC_HEADER
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(
        rows.len(),
        realistic_scenarios().len() * REALISTIC_ROWS.len()
    );
    let coverage = header.iter().position(|h| *h == "coverage").unwrap();
    for r in &rows {
        assert_eq!(r.len(), header.len());
        // The baselines flown as estimators report no ellipse: a blank cell.
        let blank = r[1] == "estimator=weighted_centroid" || r[1] == "estimator=trilateration";
        assert_eq!(r[coverage].is_empty(), blank, "{r:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
