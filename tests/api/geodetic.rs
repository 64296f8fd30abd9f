//! WGS84 sessions (issue 13 item 1): the geodesy against GeographicLib's
//! reference values, round trips over the whole ROI, a geodetic session's
//! answers in both frames, its refusals naming the field, and the flight of
//! `rssi-locator fly --frame wgs84` against the same flight in ENU.

use std::process::Command;

use serde_json::{Value, json};

use rssi_core::geometry::Point3;
use rssi_locator::cli::fly::{self, FlightSpec, RetryPolicy};
use rssi_locator::geodesy::{Geodetic, LocalFrame};
use rssi_locator::wire::{EstimatorDto, GeoPosition, LegOutcomeView};

use super::support::{ProblemResponse, spawn_app};

const BIN: &str = env!("CARGO_BIN_EXE_rssi-locator");
/// The ground under the simulated world's origin: PX4's default home (Zürich), ellipsoidal height.
const ORIGIN: Geodetic = Geodetic {
    lat_deg: 47.397742,
    lon_deg: 8.545594,
    height_m: 488.0,
};
/// One millimetre, m; and about one millimetre of latitude or longitude, degrees.
const MM: f64 = 1e-3;
const MM_DEG: f64 = 1e-8;

fn frame(lat_deg: f64, lon_deg: f64, height_m: f64) -> LocalFrame {
    LocalFrame::new(Geodetic {
        lat_deg,
        lon_deg,
        height_m,
    })
    .unwrap()
}

fn assert_enu(got: [f64; 3], want: [f64; 3]) {
    for d in 0..3 {
        assert!((got[d] - want[d]).abs() < MM, "{got:?} vs {want:?}");
    }
}

fn assert_geodetic(got: Geodetic, want: Geodetic) {
    assert!(
        (got.lat_deg - want.lat_deg).abs() < MM_DEG,
        "{got:?} vs {want:?}"
    );
    assert!(
        (got.lon_deg - want.lon_deg).abs() < MM_DEG,
        "{got:?} vs {want:?}"
    );
    assert!(
        (got.height_m - want.height_m).abs() < MM,
        "{got:?} vs {want:?}"
    );
}

fn g(lat_deg: f64, lon_deg: f64, height_m: f64) -> Geodetic {
    Geodetic {
        lat_deg,
        lon_deg,
        height_m,
    }
}

/// Reference values from GeographicLib 2.1.2's `CartConvert -l LAT0 LON0 H0
/// -p 6` (forward) and `CartConvert -r -l … -p 9` (reverse). The first is
/// the example of CartConvert's documentation (printed there to 1 cm:
/// 37288.97 33374.29 5783.64); the Paris–Calais pair is GeographicLib's
/// `LocalCartesian` example.
#[test]
fn local_frame_matches_geographiclib_to_the_millimetre() {
    let doc = frame(33.0, 44.0, 20.0);
    assert_enu(
        doc.to_enu(g(33.3, 44.4, 6000.0)),
        [37288.973197, 33374.294947, 5783.646616],
    );
    let paris = frame(48.0 + 50.0 / 60.0, 2.0 + 20.0 / 60.0, 0.0);
    assert_enu(
        paris.to_enu(g(50.9, 1.8, 0.0)),
        [-37518.639041, 229949.653451, -4260.428647],
    );
    assert_geodetic(
        paris.to_geodetic([-38000.0, 230000.0, -4000.0]),
        g(50.90033642174367, 1.79317567532554, 264.915191628),
    );
    let zurich = LocalFrame::new(ORIGIN).unwrap();
    assert_enu(
        zurich.to_enu(g(47.4, 8.55, 500.0)),
        [332.619623, 251.070438, 11.986396],
    );
    assert_enu(
        zurich.to_enu(g(47.39, 8.53, 488.0)),
        [-1177.449381, -860.692105, -0.166619],
    );
    assert_geodetic(
        zurich.to_geodetic([500.0, -300.0, 100.0]),
        g(47.39504369602953, 8.55221646882580, 588.026624468),
    );
    assert_geodetic(
        zurich.to_geodetic([-625.0, 625.0, 0.0]),
        g(47.40336285324591, 8.53731448128456, 488.061222892),
    );
}

/// Every point of the default ROI (±625 m, heights 0–200 m) at origins from
/// the equator to 80° N and both hemispheres goes to WGS84 and back within
/// a micrometre, and every latitude/longitude of it back to the same place.
#[test]
fn round_trips_over_the_whole_roi() {
    let mut worst_m: f64 = 0.0;
    for (lat0, lon0, h0) in [
        (ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.height_m),
        (0.0, 0.0, 0.0),
        (-33.8688, 151.2093, 58.0),
        (80.0, -120.0, 1500.0),
        (64.1, -179.999, 10.0),
    ] {
        let f = frame(lat0, lon0, h0);
        for i in 0..=20 {
            for j in 0..=20 {
                for z in [0.0, 100.0, 200.0] {
                    let p = [
                        -625.0 + 62.5 * f64::from(i),
                        -625.0 + 62.5 * f64::from(j),
                        z,
                    ];
                    let back = f.to_enu(f.to_geodetic(p));
                    for d in 0..3 {
                        worst_m = worst_m.max((back[d] - p[d]).abs());
                    }
                    let geo = f.to_geodetic(p);
                    let again = f.to_geodetic(f.to_enu(geo));
                    assert!((again.lat_deg - geo.lat_deg).abs() < 1e-11, "{geo:?}");
                    let dlon = (again.lon_deg - geo.lon_deg + 540.0).rem_euclid(360.0) - 180.0;
                    assert!(dlon.abs() < 1e-11, "{geo:?} {again:?}");
                    assert!((again.height_m - geo.height_m).abs() < 1e-6, "{geo:?}");
                }
            }
        }
    }
    assert!(worst_m < 1e-6, "worst round trip {worst_m} m");
}

fn to_enu(p: &GeoPosition) -> [f64; 3] {
    LocalFrame::new(ORIGIN)
        .unwrap()
        .to_enu(g(p.lat_deg, p.lon_deg, p.height_m))
}

fn origin_json() -> Value {
    json!({"lat_deg": ORIGIN.lat_deg, "lon_deg": ORIGIN.lon_deg, "height_m": ORIGIN.height_m, "height_reference": "ellipsoid"})
}

/// A sample of the ENU point `p` posted as latitude/longitude/altitude above the origin.
fn geo_sample(p: Point3, rssi_dbm: f64) -> Value {
    let f = LocalFrame::new(ORIGIN).unwrap();
    let geo = f.to_geodetic([p.x_m, p.y_m, p.z_m]);
    json!({"lat_deg": geo.lat_deg, "lon_deg": geo.lon_deg, "alt_m": geo.height_m - ORIGIN.height_m,
           "alt_reference": "above_origin", "rssi_dbm": rssi_dbm})
}

/// Leg 1 of `view` flown in a seeded world, its samples as geodetic ones.
fn geodetic_leg(view: &Value, source: Point3) -> Value {
    let p = |v: &Value| {
        Point3::new(
            v["x_m"].as_f64().unwrap(),
            v["y_m"].as_f64().unwrap(),
            v["z_m"].as_f64().unwrap(),
        )
    };
    let leg =
        super::support::leg_between(1, p(&view["start"]), p(&view["next_waypoint"]), source, 5);
    let samples: Vec<Value> = leg
        .samples
        .iter()
        .map(|s| geo_sample(s.position.unwrap().into(), s.rssi_dbm))
        .collect();
    json!({"sequence": 1, "samples": samples})
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_geodetic_session_answers_in_both_frames() {
    let app = spawn_app().await;
    let start = LocalFrame::new(ORIGIN)
        .unwrap()
        .to_geodetic([-300.0, 250.0, 0.0]);
    let create = json!({
        "uav_id": "geo-1", "seed": 7,
        "start": {"lat_deg": start.lat_deg, "lon_deg": start.lon_deg},
        "frame": {"kind": "wgs84", "origin": origin_json()},
    });
    let r = app.post_json("/v1/sessions", &create).await;
    assert_eq!(r.status(), 201);
    let view: Value = r.json().await.unwrap();
    assert_eq!(view["frame"]["kind"], "wgs84");
    assert_eq!(view["frame"]["origin_from"], "request");
    assert_eq!(view["frame"]["origin_ellipsoid_height_m"], 488.0);
    // The start went to ENU on the origin's tangent plane.
    assert!(
        (view["start"]["x_m"].as_f64().unwrap() + 300.0).abs() < MM,
        "{view}"
    );
    assert!(
        (view["start"]["y_m"].as_f64().unwrap() - 250.0).abs() < MM,
        "{view}"
    );
    let waypoint: GeoPosition =
        serde_json::from_value(view["geodetic"]["next_waypoint"].clone()).unwrap();
    let enu = to_enu(&waypoint);
    let w = &view["next_waypoint"];
    assert_enu(
        enu,
        [
            w["x_m"].as_f64().unwrap(),
            w["y_m"].as_f64().unwrap(),
            w["z_m"].as_f64().unwrap(),
        ],
    );
    assert!(
        (waypoint.alt_above_origin_m - 100.0).abs() < 0.05,
        "{waypoint:?}"
    );

    let id = view["id"].as_str().unwrap();
    let r = app
        .post_json(
            &format!("/v1/sessions/{id}/legs"),
            &geodetic_leg(&view, Point3::new(120.0, 80.0, 0.0)),
        )
        .await;
    assert_eq!(r.status(), 201);
    let answer: LegOutcomeView = r.json().await.unwrap();
    let geo = answer.geodetic.as_ref().unwrap();
    let e = geo.estimate.unwrap();
    let p = answer.estimate.position;
    assert_enu(to_enu(&e), [p.x_m, p.y_m, p.z_m]);
    let ellipse = geo.error_ellipse.unwrap();
    let enu_ellipse = answer.estimate.error_ellipse.unwrap();
    assert_eq!(ellipse.semi_major_m, enu_ellipse.semi_major_m);
    // Within a kilometre of the origin true north is the frame's north to
    // a few thousandths of a degree: azimuth = 90° − orientation (mod 180).
    let az = (90.0 - enu_ellipse.orientation_deg).rem_euclid(180.0);
    let diff = (ellipse.azimuth_deg - az + 90.0).rem_euclid(180.0) - 90.0;
    assert!(diff.abs() < 0.01, "{} vs {az}", ellipse.azimuth_deg);
    let w = answer.next_waypoint.unwrap();
    assert_enu(to_enu(&geo.next_waypoint.unwrap()), [w.x_m, w.y_m, w.z_m]);

    // The listing, the leg and the session carry the same geodetic copy.
    let legs: Value = app.get_json(&format!("/v1/sessions/{id}/legs")).await;
    assert_eq!(
        legs["items"][0]["geodetic"],
        serde_json::to_value(geo).unwrap()
    );
    let session: Value = app.get_json(&format!("/v1/sessions/{id}")).await;
    assert_eq!(session["geodetic"], serde_json::to_value(geo).unwrap());
    let listing: Value = app.get_json("/v1/sessions?uav_id=geo-1").await;
    assert_eq!(
        listing["items"][0]["estimate_geodetic"],
        serde_json::to_value(e).unwrap()
    );

    // The samples as stored are ENU metres (the core never saw a latitude):
    // posted to an ENU session they get the very same answer, bit for bit.
    let stored: Value = app.get_json(&format!("/v1/sessions/{id}/legs/1")).await;
    let s0 = &stored["samples"][0];
    assert!(
        s0.get("lat_deg").is_none() && s0["position"]["z_m"].is_f64(),
        "{s0}"
    );
    let mut enu_create = create.clone();
    enu_create["uav_id"] = json!("enu-1");
    enu_create["start"] = json!({"x_m": view["start"]["x_m"], "y_m": view["start"]["y_m"]});
    enu_create.as_object_mut().unwrap().remove("frame");
    let enu_view: Value = app
        .post_json("/v1/sessions", &enu_create)
        .await
        .json()
        .await
        .unwrap();
    assert!(
        enu_view.get("frame").is_none() && enu_view.get("geodetic").is_none(),
        "{enu_view}"
    );
    assert_eq!(enu_view["next_waypoint"], view["next_waypoint"]);
    let enu_id = enu_view["id"].as_str().unwrap();
    let body = json!({"sequence": 1, "samples": stored["samples"]});
    let enu_answer: Value = app
        .post_json(&format!("/v1/sessions/{enu_id}/legs"), &body)
        .await
        .json()
        .await
        .unwrap();
    assert!(enu_answer.get("geodetic").is_none(), "{enu_answer}");
    assert_eq!(
        enu_answer["estimate"],
        serde_json::to_value(&answer.estimate).unwrap()
    );
    assert_eq!(
        enu_answer["next_waypoint"],
        serde_json::to_value(answer.next_waypoint).unwrap()
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_origin_may_come_from_the_start_and_the_roi_from_latitudes() {
    let app = spawn_app().await;
    let create = json!({
        "uav_id": "geo-2", "seed": 3,
        "start": {"lat_deg": 47.3985, "lon_deg": 8.5441},
        "frame": {"kind": "wgs84", "roi": {"lat_min_deg": 47.392, "lat_max_deg": 47.404, "lon_min_deg": 8.537, "lon_max_deg": 8.553}},
    });
    let r = app.post_json("/v1/sessions", &create).await;
    assert_eq!(r.status(), 201);
    let view: Value = r.json().await.unwrap();
    assert_eq!(view["frame"]["origin_from"], "start");
    assert_eq!(view["frame"]["origin"]["lat_deg"], 47.3985);
    assert!(
        view["start"]["x_m"].as_f64().unwrap().abs() < 1e-9,
        "{view}"
    );
    // The search box holds every corner of the latitude/longitude box.
    let f = frame(47.3985, 8.5441, 0.0);
    let roi = &view["config"]["roi"];
    for (lat, lon) in [
        (47.392, 8.537),
        (47.392, 8.553),
        (47.404, 8.537),
        (47.404, 8.553),
        (47.404, 8.545),
    ] {
        let p = f.to_enu(g(lat, lon, 0.0));
        assert!(
            roi["x_min_m"].as_f64().unwrap() <= p[0] && p[0] <= roi["x_max_m"].as_f64().unwrap(),
            "{roi} {p:?}"
        );
        assert!(
            roi["y_min_m"].as_f64().unwrap() <= p[1] && p[1] <= roi["y_max_m"].as_f64().unwrap(),
            "{roi} {p:?}"
        );
    }
    // … and is the box of the region's edges: the southern parallel dips
    // furthest south on the origin's meridian (2.4 cm below its corners).
    let south = f.to_enu(g(47.392, 8.5441, 0.0));
    assert!(
        (roi["y_min_m"].as_f64().unwrap() - south[1]).abs() < MM,
        "{roi} {south:?}"
    );
    let west = f.to_enu(g(47.392, 8.537, 0.0));
    assert!(
        (roi["x_min_m"].as_f64().unwrap() - west[0]).abs() < MM,
        "{roi} {west:?}"
    );

    // A polygon region: its bounding box.
    let create = json!({
        "uav_id": "geo-3", "seed": 3,
        "start": {"lat_deg": 47.3985, "lon_deg": 8.5441},
        "frame": {"kind": "wgs84", "origin": origin_json(), "roi": {"polygon": [
            {"lat_deg": 47.393, "lon_deg": 8.540}, {"lat_deg": 47.394, "lon_deg": 8.552},
            {"lat_deg": 47.403, "lon_deg": 8.549}]}},
    });
    let view: Value = app
        .post_json("/v1/sessions", &create)
        .await
        .json()
        .await
        .unwrap();
    let zurich = LocalFrame::new(ORIGIN).unwrap();
    let west = zurich.to_enu(g(47.393, 8.540, ORIGIN.height_m));
    let north = zurich.to_enu(g(47.403, 8.549, ORIGIN.height_m));
    assert!(
        (view["config"]["roi"]["x_min_m"].as_f64().unwrap() - west[0]).abs() < MM,
        "{view}"
    );
    assert!(
        (view["config"]["roi"]["y_max_m"].as_f64().unwrap() - north[1]).abs() < MM,
        "{view}"
    );

    // An ENU session may be georeferenced without changing its inputs.
    let create = json!({"uav_id": "geo-4", "start": {"x_m": 0.0, "y_m": 0.0}, "frame": {"origin": origin_json()}});
    let view: Value = app
        .post_json("/v1/sessions", &create)
        .await
        .json()
        .await
        .unwrap();
    assert_eq!(view["frame"]["kind"], "enu");
    assert!(
        view["geodetic"]["next_waypoint"]["lat_deg"].is_f64(),
        "{view}"
    );
}

async fn refused(app: &super::support::TestApp, path: &str, body: &Value, code: &str, field: &str) {
    let r = ProblemResponse::from(app.post_json(path, body).await).await;
    let problem = r.assert(422, code);
    assert_eq!(problem["field"], field, "{problem}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_coordinates_are_422_naming_the_field() {
    let app = spawn_app().await;
    let base =
        |frame: Value, start: Value| json!({"uav_id": "bad", "start": start, "frame": frame});
    let wgs = |origin: Value| json!({"kind": "wgs84", "origin": origin});
    let xy = json!({"x_m": 0.0, "y_m": 0.0});
    let mut origin = origin_json();
    origin["lat_deg"] = json!(90.5);
    refused(
        &app,
        "/v1/sessions",
        &base(wgs(origin), xy.clone()),
        "invalid_coordinate",
        "/frame/origin/lat_deg",
    )
    .await;
    let mut origin = origin_json();
    origin["lon_deg"] = json!(-181.0);
    refused(
        &app,
        "/v1/sessions",
        &base(wgs(origin), xy.clone()),
        "invalid_coordinate",
        "/frame/origin/lon_deg",
    )
    .await;
    let mut origin = origin_json();
    origin["height_reference"] = json!("amsl");
    refused(
        &app,
        "/v1/sessions",
        &base(wgs(origin), xy.clone()),
        "invalid_coordinate",
        "/frame/origin/geoid_undulation_m",
    )
    .await;
    // No origin and no latitude to take it from.
    refused(
        &app,
        "/v1/sessions",
        &base(json!({"kind": "wgs84"}), xy.clone()),
        "invalid_coordinate",
        "/frame/origin",
    )
    .await;
    // A start given twice, half a start, a latitude in an ENU session.
    let both = json!({"x_m": 0.0, "y_m": 0.0, "lat_deg": 47.3977, "lon_deg": 8.5456});
    refused(
        &app,
        "/v1/sessions",
        &base(wgs(origin_json()), both),
        "invalid_coordinate",
        "/start/x_m",
    )
    .await;
    refused(
        &app,
        "/v1/sessions",
        &base(wgs(origin_json()), json!({"lat_deg": 47.3977})),
        "invalid_coordinate",
        "/start/lon_deg",
    )
    .await;
    refused(
        &app,
        "/v1/sessions",
        &json!({"uav_id": "bad", "start": {"lat_deg": 1.0, "lon_deg": 2.0}}),
        "invalid_coordinate",
        "/start/lat_deg",
    )
    .await;
    refused(
        &app,
        "/v1/sessions",
        &json!({"uav_id": "bad", "start": {"y_m": 1.0}}),
        "invalid_body",
        "/start/x_m",
    )
    .await;
    let region = json!({"kind": "wgs84", "origin": origin_json(), "roi": {"lat_min_deg": 47.40, "lat_max_deg": 47.39, "lon_min_deg": 8.54, "lon_max_deg": 8.55}});
    refused(
        &app,
        "/v1/sessions",
        &base(region, xy.clone()),
        "invalid_coordinate",
        "/frame/roi/lat_max_deg",
    )
    .await;
    let region = json!({"kind": "wgs84", "origin": origin_json(), "roi": {"lat_min_deg": 47.39}});
    refused(
        &app,
        "/v1/sessions",
        &base(region, xy.clone()),
        "invalid_coordinate",
        "/frame/roi",
    )
    .await;

    // Samples: NaN is no JSON number, a latitude off the Earth, a missing
    // altitude reference, an ENU sample in a wgs84 session and back.
    let view: Value = app
        .post_json("/v1/sessions", &base(wgs(origin_json()), xy.clone()))
        .await
        .json()
        .await
        .unwrap();
    let legs = format!("/v1/sessions/{}/legs", view["id"].as_str().unwrap());
    let sample = geo_sample(Point3::new(0.0, 0.0, 100.0), -60.0);
    let leg = |samples: Vec<Value>| json!({"sequence": 1, "samples": samples});
    let r = app
        .post_raw(&legs, r#"{"sequence": 1, "samples": [{"lat_deg": NaN, "lon_deg": 8.5, "alt_m": 100, "alt_reference": "above_origin", "rssi_dbm": -60}]}"#)
        .await;
    let r = ProblemResponse::from(r).await;
    assert_eq!(
        r.assert(422, "non_finite_number")["field"],
        "/samples/0/lat_deg"
    );
    let mut off = sample.clone();
    off["lat_deg"] = json!(-91.0);
    refused(
        &app,
        &legs,
        &leg(vec![sample.clone(), off]),
        "invalid_coordinate",
        "/samples/1/lat_deg",
    )
    .await;
    let mut unreferenced = sample.clone();
    unreferenced
        .as_object_mut()
        .unwrap()
        .remove("alt_reference");
    refused(
        &app,
        &legs,
        &leg(vec![unreferenced]),
        "invalid_coordinate",
        "/samples/0/alt_reference",
    )
    .await;
    let enu = json!({"position": {"x_m": 0.0, "y_m": 0.0, "z_m": 100.0}, "rssi_dbm": -60.0});
    refused(
        &app,
        &legs,
        &leg(vec![sample.clone(), enu.clone()]),
        "invalid_coordinate",
        "/samples/1/position",
    )
    .await;
    let plain: Value = app
        .post_json("/v1/sessions", &json!({"uav_id": "plain", "start": xy}))
        .await
        .json()
        .await
        .unwrap();
    let plain_legs = format!("/v1/sessions/{}/legs", plain["id"].as_str().unwrap());
    refused(
        &app,
        &plain_legs,
        &leg(vec![enu, sample]),
        "invalid_coordinate",
        "/samples/1/lat_deg",
    )
    .await;
    // Nothing of it was stored.
    let after: Value = app
        .get_json(&format!("/v1/sessions/{}", view["id"].as_str().unwrap()))
        .await;
    assert_eq!(after["legs_ingested"], 0);
}

/// The export of a geodetic session re-declares its frame; the import
/// replays it (in ENU) and answers in both frames again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_geodetic_session_exports_and_imports_with_its_frame() {
    let app = spawn_app().await;
    let start = LocalFrame::new(ORIGIN)
        .unwrap()
        .to_geodetic([-300.0, 250.0, 0.0]);
    let create = json!({"uav_id": "geo-x", "seed": 9,
        "start": {"lat_deg": start.lat_deg, "lon_deg": start.lon_deg},
        "frame": {"kind": "wgs84", "origin": origin_json()}});
    let view: Value = app
        .post_json("/v1/sessions", &create)
        .await
        .json()
        .await
        .unwrap();
    let id = view["id"].as_str().unwrap();
    let r = app
        .post_json(
            &format!("/v1/sessions/{id}/legs"),
            &geodetic_leg(&view, Point3::new(50.0, 60.0, 0.0)),
        )
        .await;
    assert_eq!(r.status(), 201);
    let export: Value = app.get_json(&format!("/v1/sessions/{id}/export")).await;
    assert_eq!(export["request"]["frame"]["origin"], origin_json());
    assert!(export["legs"][0]["outcome"].get("geodetic").is_none());
    let r = app
        .post_json("/v1/sessions/import?uav_id=geo-y", &export)
        .await;
    assert_eq!(r.status(), 201);
    let imported: Value = r.json().await.unwrap();
    let original: Value = app.get_json(&format!("/v1/sessions/{id}")).await;
    assert_eq!(imported["frame"], original["frame"]);
    assert_eq!(imported["geodetic"], original["geodetic"]);
}

fn final_estimate(outcomes: &[LegOutcomeView]) -> [f64; 3] {
    let p = outcomes.last().unwrap().estimate.position;
    [p.x_m, p.y_m, p.z_m]
}

/// Issue 13's end-to-end test: a simulated UAV flies a geodetic session
/// (latitude/longitude in and out) and the same flight in ENU; every
/// answer's geodetic estimate, converted back to ENU, is the ENU flight's
/// within 1 mm. The CLI flies it too (`fly --frame wgs84 --origin`).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wgs84_flight_ends_where_the_enu_flight_ends() {
    let app = spawn_app().await;
    let mut enu = FlightSpec::trial(2026, 3, EstimatorDto::BatchMl, 2.0);
    enu.max_legs = 8;
    enu.uav_id = "flight-enu".into();
    let mut wgs = enu.clone();
    wgs.uav_id = "flight-wgs84".into();
    wgs.wgs84_origin = Some(ORIGIN);
    let a = fly::fly(&app.api, &enu, RetryPolicy::default(), |_, _| {})
        .await
        .unwrap();
    let b = fly::fly(&app.api, &wgs, RetryPolicy::default(), |_, _| {})
        .await
        .unwrap();
    assert_eq!(a.outcomes.len(), b.outcomes.len());
    assert!(b.session.frame.is_some() && a.session.frame.is_none());
    for (x, y) in a.outcomes.iter().zip(&b.outcomes) {
        let geo = y.geodetic.as_ref().unwrap().estimate.unwrap();
        let p = x.estimate.position;
        assert_enu(to_enu(&geo), [p.x_m, p.y_m, p.z_m]);
        assert!(x.geodetic.is_none());
    }
    let (fa, fb) = (final_estimate(&a.outcomes), final_estimate(&b.outcomes));
    assert_enu(fb, fa);
    assert!((a.final_error_m.unwrap() - b.final_error_m.unwrap()).abs() < MM);
    super::map_export::assert_exports_validate(&app, &b.session.id, b.outcomes.last().unwrap())
        .await;

    let base = app.base.clone();
    let output = tokio::task::spawn_blocking(move || {
        Command::new(BIN)
            .args([
                "fly",
                "--server",
                &base,
                "--uav-id",
                "cli-wgs84",
                "--seed",
                "2026",
                "--trial",
                "3",
                "--max-legs",
                "8",
                "--frame",
                "wgs84",
                "--origin",
                "47.397742,8.545594,488",
            ])
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(
        output.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(stdout.contains("estimate at lat 47.3"), "{stdout}");
    let sessions: Value = app.get_json("/v1/sessions?uav_id=cli-wgs84").await;
    let cli_id = sessions["items"][0]["id"].as_str().unwrap();
    let legs: Value = app.get_json(&format!("/v1/sessions/{cli_id}/legs")).await;
    let last = legs["items"].as_array().unwrap().last().unwrap();
    let geo: GeoPosition = serde_json::from_value(last["geodetic"]["estimate"].clone()).unwrap();
    assert_enu(to_enu(&geo), fa);
    let bad = Command::new(BIN)
        .args([
            "fly",
            "--server",
            "http://127.0.0.1:9",
            "--frame",
            "wgs84",
            "--origin",
            "95,8,0",
        ])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("lat_deg"));
}

/// A triangle in ENU metres, as the polygon ROI of the next test: its
/// bounding box is [-500, 500]², the corner above `x + y = 0` left out.
const TRIANGLE_M: [[f64; 2]; 3] = [[-500.0, -500.0], [500.0, -500.0], [-500.0, 500.0]];

/// Whether `(x, y)` lies in [`TRIANGLE_M`]; `None` within 1 m of an edge
/// (the polygon is declared in latitude/longitude: its edges are straight
/// there, not exactly in ENU).
fn in_triangle(x: f64, y: f64) -> Option<bool> {
    let margins = [x + 500.0, y + 500.0, -(x + y) / std::f64::consts::SQRT_2];
    if margins.iter().any(|m| m.abs() < 1.0) {
        return None;
    }
    Some(margins.iter().all(|m| *m > 0.0))
}

/// Fly session `id` (a `wgs84` session) toward a source at `source`, at
/// most `max_legs` legs, posting each leg's samples as latitude/longitude;
/// the answers.
async fn fly_geodetic(
    app: &super::support::TestApp,
    id: &str,
    source: Point3,
    max_legs: usize,
) -> Vec<Value> {
    let mut answers = Vec::new();
    for _ in 0..max_legs {
        let leg = super::support::next_leg(app, id, source).await;
        let samples: Vec<Value> = leg
            .samples
            .iter()
            .map(|s| geo_sample(s.position.unwrap().into(), s.rssi_dbm))
            .collect();
        let body = json!({"sequence": leg.sequence, "samples": samples});
        let r = app
            .post_json(&format!("/v1/sessions/{id}/legs"), &body)
            .await;
        assert_eq!(r.status(), 201);
        let answer: Value = r.json().await.unwrap();
        let active = answer["status"] == "active";
        answers.push(answer);
        if !active {
            break;
        }
    }
    answers
}

fn has_polygon_warning(estimate: &Value) -> bool {
    estimate["warnings"].as_array().is_some_and(|w| {
        w.iter()
            .any(|w| w == rssi_locator::geodesy::translate::OUTSIDE_ROI_POLYGON_WARNING)
    })
}

/// A polygon ROI is searched as its bounding box; an estimate outside the
/// polygon carries a warning (in the leg's answer, the session, the export,
/// and the verified import), one inside does not.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estimate_outside_the_polygon_roi_carries_a_warning() {
    let app = spawn_app().await;
    let f = LocalFrame::new(ORIGIN).unwrap();
    let polygon: Vec<Value> = TRIANGLE_M
        .iter()
        .map(|[x, y]| {
            let p = f.to_geodetic([*x, *y, 0.0]);
            json!({"lat_deg": p.lat_deg, "lon_deg": p.lon_deg})
        })
        .collect();
    let start = f.to_geodetic([-300.0, -250.0, 0.0]);
    let mut outside_seen = 0;
    let mut inside_seen = 0;
    // A source in the corner the polygon leaves out, then one inside it.
    for (uav, source, outside) in [
        ("geo-poly-out", Point3::new(300.0, 300.0, 0.0), true),
        ("geo-poly-in", Point3::new(-250.0, -150.0, 0.0), false),
    ] {
        let create = json!({
            "uav_id": uav, "seed": 3,
            "start": {"lat_deg": start.lat_deg, "lon_deg": start.lon_deg},
            "frame": {"kind": "wgs84", "origin": origin_json(), "roi": {"polygon": polygon}},
        });
        let r = app.post_json("/v1/sessions", &create).await;
        assert_eq!(r.status(), 201);
        let view: Value = r.json().await.unwrap();
        let roi = &view["config"]["roi"];
        assert!(
            (roi["x_max_m"].as_f64().unwrap() - 500.0).abs() < 0.5,
            "{roi}"
        );
        let id = view["id"].as_str().unwrap().to_owned();
        let answers = fly_geodetic(&app, &id, source, 6).await;
        for answer in &answers {
            let e = &answer["estimate"];
            let p = &e["position"];
            let (x, y) = (p["x_m"].as_f64().unwrap(), p["y_m"].as_f64().unwrap());
            let Some(inside) = in_triangle(x, y) else {
                continue;
            };
            assert_eq!(has_polygon_warning(e), !inside, "({x}, {y}): {e}");
            if inside {
                inside_seen += 1;
            } else {
                outside_seen += 1;
            }
        }
        let last = answers.last().unwrap();
        let p = &last["estimate"]["position"];
        let final_inside = in_triangle(p["x_m"].as_f64().unwrap(), p["y_m"].as_f64().unwrap());
        assert_eq!(
            final_inside,
            Some(!outside),
            "the flight found its source: {p}"
        );
        // The session and the event stream's source (the stored legs) agree.
        let session: Value = app.get_json(&format!("/v1/sessions/{id}")).await;
        assert_eq!(session["estimate"], last["estimate"]);
        // The export re-declares the polygon; its verified import answers the same.
        let export: Value = app.get_json(&format!("/v1/sessions/{id}/export")).await;
        assert_eq!(
            export["request"]["frame"]["roi"]["polygon"]
                .as_array()
                .map(Vec::len),
            Some(3)
        );
        let r = app
            .post_json(&format!("/v1/sessions/import?uav_id={uav}-copy"), &export)
            .await;
        assert_eq!(r.status(), 201);
        let imported: Value = r.json().await.unwrap();
        assert_eq!(imported["estimate"], session["estimate"]);
        assert_eq!(imported["config"]["roi"], session["config"]["roi"]);
    }
    assert!(
        outside_seen > 0 && inside_seen > 0,
        "{outside_seen} outside, {inside_seen} inside"
    );
}
