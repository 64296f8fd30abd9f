//! The real `rssi-locator serve` binary (tests/common/serve.rs) on a
//! database URL, a flight driven over HTTP leg by leg, and bit-level
//! comparison of leg answers.

use std::time::Duration;

use reqwest::StatusCode;
use rssi_core::geometry::Point3;
use rssi_locator::cli::fly::FlightSpec;
use rssi_locator::simulation::World;
use rssi_locator::wire::{LegCreate, SampleDto, SessionCreate, SessionView};
use serde_json::Value;

/// The log filter of the servers: info of the service (its commits and
/// sweeps), warnings of the rest.
const LOG: &str = "warn,rssi_locator=info";

impl Server {
    /// Start `serve --database-url <url>` and wait until it logs its address.
    pub fn start(database_url: &str) -> Self {
        Self::start_with(database_url, &[])
    }

    /// The same with more `serve` flags.
    pub fn start_with(database_url: &str, flags: &[&str]) -> Self {
        let mut args = vec!["--log", LOG, "--database-url", database_url];
        args.extend_from_slice(flags);
        Self::spawn(&args, |_| {})
    }

    /// SIGTERM, and the exit status once the server has stopped by itself
    /// (a clean stop: drain, then the store closed). Panics after `limit`.
    pub fn terminate(mut self, limit: Duration) -> std::process::ExitStatus {
        let sent = std::process::Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success(), "kill -TERM failed");
        let deadline = std::time::Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "serve did not stop within {limit:?} of SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL: no drain, no flush, nothing but what was committed survives.
    pub fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

pub fn http() -> reqwest::Client {
    reqwest::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap()
}

pub async fn create(http: &reqwest::Client, base: &str, req: &SessionCreate) -> SessionView {
    let r = http
        .post(format!("{base}/v1/sessions"))
        .json(req)
        .send()
        .await
        .unwrap();
    assert_eq!(
        r.status(),
        StatusCode::CREATED,
        "{}",
        r.text().await.unwrap()
    );
    r.json().await.unwrap()
}

/// POST a leg; `Err` when the request did not get an answer (server gone).
pub async fn post_leg(
    http: &reqwest::Client,
    base: &str,
    id: &str,
    leg: &LegCreate,
) -> Result<(StatusCode, Value), reqwest::Error> {
    let r = http
        .post(format!("{base}/v1/sessions/{id}/legs"))
        .json(leg)
        .send()
        .await?;
    let status = r.status();
    let body = r.json().await?;
    Ok((status, body))
}

pub async fn get_json(http: &reqwest::Client, url: &str) -> (StatusCode, Value) {
    let r = http.get(url).send().await.unwrap();
    (r.status(), r.json().await.unwrap())
}

fn point(p: &Value) -> Point3 {
    Point3::new(
        p["x_m"].as_f64().unwrap(),
        p["y_m"].as_f64().unwrap(),
        p["z_m"].as_f64().unwrap(),
    )
}

/// A flight of `spec` driven by hand: the world, the position and the next leg.
pub struct Flight {
    pub world: World,
    pub session_id: String,
    pub position: Point3,
    pub waypoint: Option<Point3>,
    pub sequence: u64,
    pub spacing_m: f64,
    /// Every acknowledged answer, in order.
    pub answers: Vec<Value>,
}

impl Flight {
    pub async fn create(http: &reqwest::Client, base: &str, spec: FlightSpec) -> Self {
        let session = create(http, base, &spec.session_request()).await;
        Self::from_session(spec, session)
    }

    /// [`Flight::create`], `None` when the server gave no 201 (e.g. it was
    /// killed while the request was in flight).
    pub async fn try_create(http: &reqwest::Client, base: &str, spec: FlightSpec) -> Option<Self> {
        let r = http
            .post(format!("{base}/v1/sessions"))
            .json(&spec.session_request())
            .send()
            .await
            .ok()?;
        if r.status() != StatusCode::CREATED {
            return None;
        }
        let session: SessionView = r.json().await.ok()?;
        Some(Self::from_session(spec, session))
    }

    pub fn from_session(spec: FlightSpec, session: SessionView) -> Self {
        let world = spec.world();
        Self {
            world,
            session_id: session.id.clone(),
            position: Point3::new(session.start.x_m, session.start.y_m, session.start.z_m),
            waypoint: session
                .next_waypoint
                .map(|w| Point3::new(w.x_m, w.y_m, w.z_m)),
            sequence: 1,
            spacing_m: session.config.flight.sample_spacing_m,
            answers: Vec::new(),
        }
    }

    /// The body of the next leg (flies the world: call once per leg).
    pub fn next_leg(&mut self) -> Option<LegCreate> {
        let to = self.waypoint?;
        let samples = self.world.fly_leg(&self.position, &to, self.spacing_m);
        Some(LegCreate {
            sequence: self.sequence,
            samples: samples.iter().map(SampleDto::from).collect(),
        })
    }

    /// Record the acknowledged answer to the leg last built.
    pub fn acknowledge(&mut self, answer: Value) {
        assert_eq!(answer["sequence"], self.sequence, "{answer}");
        self.position = self.waypoint.expect("a leg was flown");
        self.waypoint = answer
            .get("next_waypoint")
            .filter(|w| !w.is_null())
            .map(point)
            .filter(|_| answer["status"] == "active");
        self.sequence += 1;
        self.answers.push(answer);
    }

    /// Post `leg` until it is acknowledged (retries are idempotent).
    pub async fn post_until_acknowledged(
        &mut self,
        http: &reqwest::Client,
        base: &str,
        leg: &LegCreate,
    ) -> StatusCode {
        for _ in 0..20 {
            match post_leg(http, base, &self.session_id, leg).await {
                Ok((status, body)) if status.is_success() => {
                    self.acknowledge(body);
                    return status;
                }
                Ok((status, body)) => panic!("leg {} answered {status}: {body}", leg.sequence),
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
        panic!("leg {} was never acknowledged", leg.sequence);
    }

    /// Fly to the end of the session against `base`.
    pub async fn fly_to_end(&mut self, http: &reqwest::Client, base: &str) {
        while let Some(leg) = self.next_leg() {
            self.post_until_acknowledged(http, base, &leg).await;
        }
    }
}

/// Every number of a leg answer as `path = f64 bits`, every other leaf as
/// `path = text`; the session id and the receive time are left out (they
/// differ between two flights by construction).
pub fn fingerprint(answer: &Value) -> Vec<String> {
    fn walk(v: &Value, path: &str, out: &mut Vec<String>) {
        match v {
            Value::Object(map) => {
                for (k, v) in map {
                    if path.is_empty() && (k == "session_id" || k == "received_at") {
                        continue;
                    }
                    walk(v, &format!("{path}/{k}"), out);
                }
            }
            Value::Array(items) => {
                for (i, v) in items.iter().enumerate() {
                    walk(v, &format!("{path}/{i}"), out);
                }
            }
            Value::Number(n) => out.push(format!("{path}={:016x}", n.as_f64().unwrap().to_bits())),
            other => out.push(format!("{path}={other}")),
        }
    }
    let mut out = Vec::new();
    walk(answer, "", &mut out);
    out
}

/// Assert that two flights answered every leg identically, bit for bit.
pub fn assert_same_flight(reference: &[Value], flight: &[Value]) {
    assert_eq!(reference.len(), flight.len(), "number of legs");
    for (k, (a, b)) in reference.iter().zip(flight).enumerate() {
        assert_eq!(fingerprint(a), fingerprint(b), "leg {} differs", k + 1);
    }
}

/// The flight every restart test flies (batch ML, σ 2 dB, at most `max_legs` legs).
pub fn spec(uav: &str, trial: u64, max_legs: u32) -> FlightSpec {
    let mut spec = FlightSpec::trial(2026, trial, rssi_locator::wire::EstimatorDto::BatchMl, 2.0);
    spec.uav_id = uav.to_owned();
    spec.max_legs = max_legs;
    spec
}

/// A tag unique to this test process, for UAV ids.
pub fn run_tag() -> String {
    static TAG: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    TAG.get_or_init(|| format!("{:08x}", rssi_locator::storage::random_u64() as u32))
        .clone()
}

#[path = "../common/raw_http.rs"]
mod raw_http;
pub use raw_http::HeldRequest;

#[path = "../common/serve.rs"]
mod serve;
pub use serve::{BIN, Server};

#[path = "../common/temp_dir.rs"]
mod temp_dir;
pub use temp_dir::TempDir;
