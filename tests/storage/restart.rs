//! SIGKILL in the middle of a flight under concurrent load, restart on the
//! same database: every acknowledged leg is there, and the flight goes on
//! bit-identically to an uninterrupted reference flight.
//!
//! The kill comes at points the server itself marks, not after a sleep: with
//! the next leg in flight and not committed (the server has asked for its
//! body, which never comes), and with the next leg committed (the server has
//! logged it ingested) and its answer lost. Each point has one outcome, so
//! both retries of the recovery (201: the leg was lost; 200: it was stored)
//! run on every run.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde_json::Value;

use crate::support::{
    Flight, HeldRequest, Server, TempDir, assert_same_flight, fingerprint, get_json, http,
    post_leg, run_tag, spec,
};

/// Legs of the interrupted flight acknowledged before the kill.
const LEGS_BEFORE_KILL: u64 = 3;
const MAX_LEGS: u32 = 8;
/// Background flights posting legs while the main flight is killed.
const LOAD_FLIGHTS: u64 = 3;
/// How long a server-side signal may take to come.
const SIGNAL_LIMIT: Duration = Duration::from_secs(60);

/// Where the server is killed, relative to leg `LEGS_BEFORE_KILL + 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
enum KillPoint {
    /// The server has answered `100 Continue` to the leg's request (its
    /// handler is reading the body) and the body is never sent: the leg is
    /// in flight and cannot have been committed.
    InFlight,
    /// The server has logged the leg as ingested, after its commit: the leg
    /// is stored, and the client never reads its answer.
    Committed,
}

impl KillPoint {
    fn tag(self) -> &'static str {
        match self {
            Self::InFlight => "in-flight",
            Self::Committed => "committed",
        }
    }
}

/// (session id, acknowledged answer) of every 2xx a load flight got.
type Acks = Arc<Mutex<Vec<(String, Value)>>>;

/// Fly `spec`s in the background until the server stops answering.
fn start_load(base: &str, tag: &str, acks: &Acks) -> Vec<tokio::task::JoinHandle<()>> {
    (0..LOAD_FLIGHTS)
        .map(|k| {
            let base = base.to_owned();
            let uav = format!("load-{k}-{tag}");
            let acks = Arc::clone(acks);
            tokio::spawn(async move {
                let http = http();
                // The kill may cut the create itself off: then this load flight is over.
                let Some(mut flight) =
                    Flight::try_create(&http, &base, spec(&uav, 100 + k, 30)).await
                else {
                    return;
                };
                while let Some(leg) = flight.next_leg() {
                    match post_leg(&http, &base, &flight.session_id, &leg).await {
                        Ok((status, body)) if status.is_success() => {
                            acks.lock()
                                .unwrap()
                                .push((flight.session_id.clone(), body.clone()));
                            flight.acknowledge(body);
                        }
                        _ => return,
                    }
                }
            })
        })
        .collect()
}

/// Wait until the load has got `n` legs acknowledged.
async fn wait_for_load(acks: &Acks, n: usize) {
    let deadline = tokio::time::Instant::now() + SIGNAL_LIMIT;
    while acks.lock().unwrap().len() < n {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the load got fewer than {n} legs acknowledged"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

/// Every acknowledged answer is stored, unchanged, under its sequence number.
async fn assert_acknowledged_legs_stored(base: &str, acks: &[(String, Value)]) {
    let http = http();
    for (id, answer) in acks {
        let seq = answer["sequence"].as_u64().unwrap();
        let (status, stored) =
            get_json(&http, &format!("{base}/v1/sessions/{id}/legs/{seq}")).await;
        assert_eq!(
            status, 200,
            "acknowledged leg {seq} of {id} is gone: {stored}"
        );
        let stored = &stored["outcome"];
        assert_eq!(
            fingerprint(stored),
            fingerprint(answer),
            "leg {seq} of {id}"
        );
        assert_eq!(stored["received_at"], answer["received_at"]);
    }
}

/// The restart test on any database URL (`sqlite://…` or `postgres://…`),
/// at every kill point.
pub async fn killed_mid_flight_under_load_resumes_bit_identically(url: &str) {
    for point in [KillPoint::InFlight, KillPoint::Committed] {
        killed_at(url, point).await;
    }
}

async fn killed_at(url: &str, point: KillPoint) {
    let http = http();
    // UAV ids of this run and point only: the database may hold earlier ones.
    let tag = format!("{}-{}", run_tag(), point.tag());
    let uav = format!("uav-restart-{tag}");
    // The uninterrupted reference, in memory.
    let reference = {
        let server = Server::start("memory:");
        let mut f = Flight::create(&http, &server.base, spec(&uav, 7, MAX_LEGS)).await;
        f.fly_to_end(&http, &server.base).await;
        assert!(
            f.answers.len() as u64 > LEGS_BEFORE_KILL + 1,
            "the reference flight is too short"
        );
        f.answers
    };

    let server = Server::start(url);
    let acks: Acks = Arc::default();
    let load = start_load(&server.base, &tag, &acks);
    let mut flight = Flight::create(&http, &server.base, spec(&uav, 7, MAX_LEGS)).await;
    for _ in 0..LEGS_BEFORE_KILL {
        let leg = flight.next_leg().unwrap();
        flight
            .post_until_acknowledged(&http, &server.base, &leg)
            .await;
    }
    // The load is in the air: some of its legs are in, more are coming.
    wait_for_load(&acks, LOAD_FLIGHTS as usize).await;
    // Leg LEGS_BEFORE_KILL + 1, held at the server until the kill point.
    let in_flight = flight.next_leg().unwrap();
    let addr = server.base.trim_start_matches("http://").to_owned();
    let path = format!("/v1/sessions/{}/legs", flight.session_id);
    let body = serde_json::to_vec(&in_flight).unwrap();
    let (id, sequence) = (flight.session_id.clone(), in_flight.sequence);
    tokio::task::spawn_blocking(move || {
        let mut held = HeldRequest::open(&addr, "POST", &path, body);
        if point == KillPoint::Committed {
            held.send_body();
            server.wait_for_log("the leg is ingested", SIGNAL_LIMIT, |l| {
                l["message"] == "leg ingested"
                    && l["span"]["session.id"] == id.as_str()
                    && l["span"]["leg.sequence"] == sequence
            });
            server.kill();
            // Its answer, if it was written at all, is never read.
            return;
        }
        server.kill();
        let (status, head, _) = held.finish();
        assert_eq!(status, 0, "a killed server answered: {head}");
    })
    .await
    .unwrap();
    for task in load {
        task.await.unwrap();
    }
    let acks = acks.lock().unwrap().clone();

    let server = Server::start(url);
    assert_acknowledged_legs_stored(&server.base, &acks).await;
    let mine: Vec<_> = flight
        .answers
        .iter()
        .map(|a| (flight.session_id.clone(), a.clone()))
        .collect();
    assert_acknowledged_legs_stored(&server.base, &mine).await;
    let (_, session) = get_json(
        &http,
        &format!("{}/v1/sessions/{}", server.base, flight.session_id),
    )
    .await;
    let stored_legs = session["legs_ingested"].as_u64().unwrap();
    let committed = point == KillPoint::Committed;
    assert_eq!(
        stored_legs,
        LEGS_BEFORE_KILL + u64::from(committed),
        "{point:?}: legs stored"
    );
    // The client's retry of the unanswered leg: 201 when it was lost with
    // the process, 200 (the stored answer) when it had committed.
    let status = flight
        .post_until_acknowledged(&http, &server.base, &in_flight)
        .await;
    assert_eq!(status, if committed { 200 } else { 201 }, "{point:?}");
    flight.fly_to_end(&http, &server.base).await;
    assert_same_flight(&reference, &flight.answers);
    // And the stored legs are the acknowledged ones, no more, no fewer.
    let (_, legs) = get_json(
        &http,
        &format!("{}/v1/sessions/{}/legs", server.base, flight.session_id),
    )
    .await;
    let stored: Vec<Value> = legs["items"].as_array().unwrap().clone();
    assert_same_flight(&flight.answers, &stored);
    eprintln!(
        "restart test ({}, {point:?}): {} load legs acknowledged before the kill",
        url.split(':').next().unwrap_or_default(),
        acks.len(),
    );
    server.kill();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sqlite_file_survives_sigkill_mid_flight_under_load() {
    let dir = TempDir::new("restart");
    killed_mid_flight_under_load_resumes_bit_identically(&dir.sqlite_url()).await;
    assert!(dir.0.join("rssi-locator.db").is_file());
}
