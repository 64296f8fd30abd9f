//! Answers pinned bit for bit: seeded closed-loop flights of the default
//! estimators and of `batch_ml` with the Cauchy loss (IRLS weights), on the
//! paper's world and on the realistic one, each session's
//! every leg outcome digested from its JSON (shortest round-trip floats, so
//! every bit of every number counts) and compared with
//! `tests/fixtures/golden-outcomes.json`. A speed-up that claims to keep the
//! answers must keep this file; a change that means to change answers
//! rewrites it (`RSSI_LOCATOR_BLESS_GOLDEN=1 cargo test --test core_golden`)
//! and says so in CHANGELOG.md. The pin holds where the C library's
//! logarithms, exponentials and trigonometry give the bits they gave where
//! it was written (glibc picks an implementation by CPU): the fixture keeps
//! a digest of those too, and on a machine where they differ the test says
//! so and skips the comparison.

#![allow(clippy::unwrap_used, reason = "tests panic on purpose")]

use std::collections::BTreeMap;

use rssi_core::config::{EstimatorKind, FusedCovariance, RobustLoss, SessionConfig};
use rssi_core::geometry::Point3;
use rssi_core::session::Session;
use rssi_locator::simulation::{World, WorldConfig, fly_closed_loop};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/golden-outcomes.json"
);

/// FNV-1a, 64 bits: a digest with no dependency, stable across platforms.
fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut hash: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        hash ^= u64::from(*b);
        hash = hash.wrapping_mul(0x0000_0100_0000_01b3);
    }
    hash
}

/// Name → (legs flown, digest of every outcome, final estimate as JSON).
fn flights() -> BTreeMap<String, (usize, String, String)> {
    let mut out = BTreeMap::new();
    let worlds = [
        ("paper", WorldConfig::default()),
        ("realistic", WorldConfig::realistic(Point3::default())),
    ];
    for (world_name, world) in worlds {
        let of = |estimator| SessionConfig {
            estimator,
            ..SessionConfig::default()
        };
        let mut cauchy = of(EstimatorKind::BatchMl);
        cauchy.batch.loss = RobustLoss::Cauchy { scale: 2.0 };
        // The legs' covariance, as every progressive session had it before
        // the pooled fit: pinned to the answers of that time.
        let mut legs = of(EstimatorKind::Progressive);
        legs.fusion.covariance = FusedCovariance::Legs;
        let configs = [
            ("Progressive", of(EstimatorKind::Progressive)),
            ("Progressive+legs", legs),
            ("BatchMl", of(EstimatorKind::BatchMl)),
            ("BatchMl+cauchy", cauchy),
        ];
        for (config_name, config) in configs {
            for seed in 1..=2u64 {
                let start = Point3::new(-400.0, 350.0, 0.0);
                let mut session = Session::new(config, start, seed).unwrap();
                let mut w = World::new(
                    WorldConfig {
                        source: Point3::new(180.0, -240.0, 0.0),
                        ..world
                    },
                    seed + 100,
                );
                let record = fly_closed_loop(&mut session, &mut w).unwrap();
                let json = serde_json::to_string(&record.outcomes).unwrap();
                let last = record.outcomes.last().unwrap();
                out.insert(
                    format!("{world_name}/{config_name}/seed{seed}"),
                    (
                        record.outcomes.len(),
                        format!("{:016x}", fnv1a64(json.as_bytes())),
                        serde_json::to_string(&last.estimate).unwrap(),
                    ),
                );
            }
        }
    }
    out
}

/// Digest of the C library's functions the solvers call, over fixed inputs.
fn libm_digest() -> String {
    let mut bits = Vec::new();
    for i in 1..=20_000u32 {
        let x = f64::from(i) * 0.37 + 1e-3;
        for v in [
            x.log10(),
            x.ln(),
            (-x / 100.0).exp(),
            x.powf(0.37),
            (x / 7.0).sin(),
            (x / 7.0).cos(),
            (x - 3700.0).atan2(1234.5),
            (x - 3700.0).hypot(1234.5),
        ] {
            bits.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    format!("{:016x}", fnv1a64(&bits))
}

#[derive(serde::Serialize, serde::Deserialize)]
struct Golden {
    /// [`libm_digest`] where the flights were pinned.
    libm: String,
    /// Name → (legs flown, digest of every outcome, final estimate as JSON).
    flights: BTreeMap<String, (usize, String, String)>,
}

#[test]
fn seeded_flights_give_the_pinned_answers_bit_for_bit() {
    let now = Golden {
        libm: libm_digest(),
        flights: flights(),
    };
    if std::env::var_os("RSSI_LOCATOR_BLESS_GOLDEN").is_some() {
        std::fs::write(FIXTURE, serde_json::to_string_pretty(&now).unwrap() + "\n").unwrap();
        return;
    }
    let pinned: Golden = serde_json::from_str(&std::fs::read_to_string(FIXTURE).unwrap()).unwrap();
    if now.libm != pinned.libm {
        eprintln!(
            "skipped: this machine's C library gives other bits (digest {} against {}), \
             so the pinned answers cannot be compared bit for bit here",
            now.libm, pinned.libm
        );
        return;
    }
    assert_eq!(now.flights.len(), pinned.flights.len());
    for (name, got) in &now.flights {
        assert_eq!(
            Some(got),
            pinned.flights.get(name),
            "{name}: (legs, digest, final estimate)"
        );
    }
}
