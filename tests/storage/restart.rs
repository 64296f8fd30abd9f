//! SIGKILL in the middle of a flight under concurrent load, restart on the
//! same database: every acknowledged leg is there, and the flight goes on
//! bit-identically to an uninterrupted reference flight.

use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde_json::Value;

use crate::support::{
    Flight, Server, TempDir, assert_same_flight, fingerprint, get_json, http, post_leg, run_tag,
    spec,
};

/// Legs of the interrupted flight acknowledged before the kill.
const LEGS_BEFORE_KILL: u64 = 3;
const MAX_LEGS: u32 = 8;
/// Background flights posting legs while the main flight is killed.
const LOAD_FLIGHTS: u64 = 3;

/// (session id, acknowledged answer) of every 2xx a load flight got.
type Acks = Arc<Mutex<Vec<(String, Value)>>>;

/// Fly `spec`s in the background until the server stops answering.
fn start_load(base: &str, acks: &Acks) -> Vec<tokio::task::JoinHandle<()>> {
    (0..LOAD_FLIGHTS)
        .map(|k| {
            let base = base.to_owned();
            let acks = Arc::clone(acks);
            tokio::spawn(async move {
                let http = http();
                // The kill may cut the create itself off: then this load flight is over.
                let Some(mut flight) =
                    Flight::try_create(&http, &base, spec(&format!("load-{k}"), 100 + k, 30)).await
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

/// The restart test on any database URL (`sqlite://…` or `postgres://…`).
pub async fn killed_mid_flight_under_load_resumes_bit_identically(url: &str) {
    let http = http();
    // UAV ids of this run only: a PostgreSQL database may hold earlier runs.
    let uav = format!("uav-restart-{}", run_tag());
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
    let load = start_load(&server.base, &acks);
    let mut flight = Flight::create(&http, &server.base, spec(&uav, 7, MAX_LEGS)).await;
    for _ in 0..LEGS_BEFORE_KILL {
        let leg = flight.next_leg().unwrap();
        flight
            .post_until_acknowledged(&http, &server.base, &leg)
            .await;
    }
    // The next leg is in flight when the process dies: it may or may not commit.
    let in_flight = flight.next_leg().unwrap();
    let post = {
        let (http, base, id, leg) = (
            http.clone(),
            server.base.clone(),
            flight.session_id.clone(),
            in_flight.clone(),
        );
        tokio::spawn(async move { post_leg(&http, &base, &id, &leg).await })
    };
    tokio::time::sleep(Duration::from_millis(3)).await;
    server.kill();
    for task in load {
        task.await.unwrap();
    }
    let answered = post.await.unwrap().ok().filter(|(s, _)| s.is_success());
    let acks = acks.lock().unwrap().clone();
    assert!(!acks.is_empty(), "the load got no leg in before the kill");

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
    match &answered {
        Some((_, body)) => {
            assert_eq!(
                stored_legs,
                LEGS_BEFORE_KILL + 1,
                "an acknowledged leg is missing"
            );
            flight.acknowledge(body.clone());
        }
        None => {
            assert!(
                stored_legs == LEGS_BEFORE_KILL || stored_legs == LEGS_BEFORE_KILL + 1,
                "{stored_legs} legs stored"
            );
            // The client's retry of the unanswered leg: 201 when it was lost
            // with the process, 200 (the stored answer) when it had committed.
            let status = flight
                .post_until_acknowledged(&http, &server.base, &in_flight)
                .await;
            let expected = if stored_legs == LEGS_BEFORE_KILL {
                201
            } else {
                200
            };
            assert_eq!(status, expected);
        }
    }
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
        "restart test ({}): {} load legs acknowledged before the kill; leg {} {}",
        url.split(':').next().unwrap_or_default(),
        acks.len(),
        LEGS_BEFORE_KILL + 1,
        if answered.is_some() {
            "answered before the kill"
        } else {
            "unanswered, retried after the restart"
        }
    );
    server.kill();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn sqlite_file_survives_sigkill_mid_flight_under_load() {
    let dir = TempDir::new("restart");
    killed_mid_flight_under_load_resumes_bit_identically(&dir.sqlite_url()).await;
    assert!(dir.0.join("rssi-locator.db").is_file());
}
