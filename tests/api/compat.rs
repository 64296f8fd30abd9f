//! Documents written by rssi-locator 0.1.0 (committed in `tests/fixtures/`)
//! read back and continue: an export imports with every recorded answer
//! verified and flies on like a session flown live, and a session as the SQL
//! engines store it (its JSON) continues bit-identically. A change of a
//! stored or exported format that old documents cannot follow fails here.
//!
//! The fixtures were written by the 0.1.0 build (a `batch_ml` session with
//! seed 11 from (300, −250) m, four legs of the seeded world of
//! `support::next_leg` around [`SOURCE`], exported over HTTP and read from
//! the store); they are never regenerated.

use rssi_core::config::{FusedCovariance, FusionConfig};
use rssi_core::geometry::Point3;
use rssi_core::session::Session;
use rssi_locator::simulation::{World, WorldConfig};
use rssi_locator::wire::{LegCreate, SampleDto, SessionCreate};
use serde_json::Value;

use crate::support::{next_leg, spawn_app, without_ids_and_times};

/// An export of a 4-leg `batch_ml` session (source at [`SOURCE`]).
const EXPORT_0_1_0: &str = include_str!("../fixtures/export-0.1.0.json");
/// A 4-leg `batch_ml` session as the SQL engines store it.
const STORED_0_1_0: &str = include_str!("../fixtures/stored-session-0.1.0.json");
/// The hidden source both fixtures were flown around.
const SOURCE: Point3 = Point3::new(-150.0, 220.0, 0.0);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_export_written_by_0_1_0_imports_verified_and_flies_on_like_a_live_session() {
    let app = spawn_app().await;
    let doc: Value = serde_json::from_str(EXPORT_0_1_0).unwrap();
    let legs = doc["legs"].as_array().unwrap();
    assert_eq!(legs.len(), 4, "the fixture has four legs");

    // Every recorded answer is replayed and compared number for number.
    let r = app
        .post_json("/v1/sessions/import?verify=true&uav_id=compat-import", &doc)
        .await;
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let imported: Value = r.json().await.unwrap();
    let imported_id = imported["id"].as_str().unwrap().to_owned();
    assert_eq!(imported["legs_ingested"], 4);

    // The same request and legs flown live answer what the export recorded.
    let mut request_json = doc["request"].clone();
    rssi_locator::wire::fill_legacy_solver_settings(&mut request_json);
    assert_eq!(request_json["solver"]["fusion"]["covariance"], "legs");
    let mut request: SessionCreate = serde_json::from_value(request_json).unwrap();
    request.uav_id = "compat-live".into();
    let live = app.create_session(&request).await;
    for leg in legs {
        let post = LegCreate {
            sequence: leg["sequence"].as_u64().unwrap(),
            samples: serde_json::from_value::<Vec<SampleDto>>(leg["samples"].clone()).unwrap(),
        };
        let answer = app.api.post_leg(&live.id, &post).await.unwrap();
        assert_eq!(
            recorded_fields_only(
                without_ids_and_times(serde_json::to_value(&answer.body).unwrap()),
                &leg["outcome"]
            ),
            without_ids_and_times(leg["outcome"].clone()),
            "leg {}",
            post.sequence
        );
    }

    // Both fly the same fifth leg to the same answer.
    let fifth = next_leg(&app, &imported_id, SOURCE).await;
    assert_eq!(fifth.sequence, 5);
    let from_import = app.api.post_leg(&imported_id, &fifth).await.unwrap();
    let from_live = app.api.post_leg(&live.id, &fifth).await.unwrap();
    assert_eq!(
        without_ids_and_times(serde_json::to_value(&from_import.body).unwrap()),
        without_ids_and_times(serde_json::to_value(&from_live.body).unwrap())
    );
}

/// `value` with only the members `recorded` has (recursively): the answer as
/// the 0.1.0 format could hold it, without the fields added since.
fn recorded_fields_only(value: Value, recorded: &Value) -> Value {
    match (value, recorded) {
        (Value::Object(map), Value::Object(old)) => Value::Object(
            map.into_iter()
                .filter_map(|(k, v)| old.get(&k).map(|o| (k.clone(), recorded_fields_only(v, o))))
                .collect(),
        ),
        (Value::Array(items), Value::Array(old)) => Value::Array(
            items
                .into_iter()
                .zip(old)
                .map(|(v, o)| recorded_fields_only(v, o))
                .collect(),
        ),
        (v, _) => v,
    }
}

/// The legs of `session` flown again into a new session of its config, start and seed.
fn refly(stored: &Session) -> Session {
    let mut fresh = Session::new(*stored.config(), stored.start(), stored.seed()).unwrap();
    for leg in stored.legs() {
        fresh.ingest_leg(leg).unwrap();
    }
    fresh
}

#[test]
fn a_session_stored_by_0_1_0_reads_back_and_continues_bit_identically() {
    // The fixture predates the batch report's LM stop: its batch reports lack it.
    let raw: Value = serde_json::from_str(STORED_0_1_0).unwrap();
    let outcomes = raw["outcomes"].as_array().unwrap();
    assert_eq!(outcomes.len(), 4);
    assert!(
        outcomes
            .iter()
            .all(|o| o["batch"].is_object() && o["batch"].get("lm_termination").is_none())
    );

    let mut stored: Session = serde_json::from_str(STORED_0_1_0).unwrap();
    // A setting the old format did not have reads as what the old build did.
    assert!(raw["config"]["fusion"].get("covariance").is_none());
    assert_eq!(stored.config().fusion.covariance, FusedCovariance::Legs);
    assert_eq!(
        FusionConfig::default().covariance,
        FusedCovariance::PooledFit
    );
    let mut fresh = refly(&stored);
    // Everything stored is what the current build computes, but the field
    // the old format did not have.
    let mut recomputed = fresh.outcomes().to_vec();
    for o in &mut recomputed {
        o.on_roi_boundary = false;
        let batch = o.batch.as_mut().unwrap();
        assert!(batch.lm_termination.as_ref().unwrap().is_success());
        batch.lm_termination = None;
        batch.curvature_covariance = None;
        batch.residual_spread_db = None;
        batch.robust_scale_db = None;
    }
    assert_eq!(stored.outcomes(), recomputed.as_slice());

    // The fifth leg: the same answer, bit for bit, from the stored session.
    let from = *stored.legs().last().unwrap().last().unwrap();
    let to = stored.next_waypoint().unwrap();
    let mut world = World::new(
        WorldConfig {
            source: SOURCE,
            ..WorldConfig::default()
        },
        1005,
    );
    let samples = world.fly_leg(&from.position, &to, 10.0);
    let a = stored.ingest_leg(&samples).unwrap();
    let b = fresh.ingest_leg(&samples).unwrap();
    assert_eq!(a, b);
    assert!(a.batch.as_ref().unwrap().lm_termination.is_some());
    // And the whole state (RNG, fusion, status, every leg) is the same, but
    // the LM stops the old format never recorded.
    let without_old_stops = |s: &Session| {
        let mut v = serde_json::to_value(s).unwrap();
        for o in v["outcomes"].as_array_mut().unwrap().iter_mut().take(4) {
            o["batch"]["lm_termination"] = Value::Null;
            o["batch"]["curvature_covariance"] = Value::Null;
            o["batch"]["residual_spread_db"] = Value::Null;
            o["batch"]["robust_scale_db"] = Value::Null;
            o["on_roi_boundary"] = Value::Bool(false);
        }
        v.to_string()
    };
    assert_eq!(without_old_stops(&stored), without_old_stops(&fresh));
}
