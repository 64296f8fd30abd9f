//! Against a real PostgreSQL server: `RSSI_LOCATOR_TEST_POSTGRES_URL` names a
//! database these tests may fill (`.ci/run` starts one on loopback). Each
//! test uses UAV ids of its own, so they can share the database.

use serde_json::Value;

use crate::conflicts::concurrent_creates_for_a_busy_uav_are_each_told_409_on;
use crate::expiry::idle_sessions_expire;
use crate::restart::killed_mid_flight_under_load_resumes_bit_identically;
use crate::support::{Flight, Server, assert_same_flight, get_json, http, post_leg, run_tag, spec};

const NEEDS: &str = "RSSI_LOCATOR_TEST_POSTGRES_URL";

fn url() -> String {
    std::env::var(NEEDS).unwrap_or_else(|_| {
        panic!("{NEEDS} is not set: these tests need PostgreSQL (.ci/run starts one)")
    })
}

async fn reference_flight(uav: &str, trial: u64, max_legs: u32) -> Vec<Value> {
    let http = http();
    let server = Server::start("memory:");
    let mut f = Flight::create(&http, &server.base, spec(uav, trial, max_legs)).await;
    f.fly_to_end(&http, &server.base).await;
    f.answers
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn postgres_survives_sigkill_mid_flight_under_load() {
    killed_mid_flight_under_load_resumes_bit_identically(&url()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn two_replicas_share_a_flight_whose_legs_alternate_between_them() {
    let url = url();
    let uav = format!("uav-alternate-{}", run_tag());
    let reference = reference_flight(&uav, 11, 10).await;
    let (a, b) = (Server::start(&url), Server::start(&url));
    let http = http();
    let mut flight = Flight::create(&http, &a.base, spec(&uav, 11, 10)).await;
    // The other replica sees the new session, and refuses a second active one for the UAV.
    let (status, _) = get_json(
        &http,
        &format!("{}/v1/sessions/{}", b.base, flight.session_id),
    )
    .await;
    assert_eq!(status, 200);
    let r = http
        .post(format!("{}/v1/sessions", b.base))
        .json(&spec(&uav, 11, 10).session_request())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 409);
    let mut k = 0;
    while let Some(leg) = flight.next_leg() {
        let base = if k % 2 == 0 { &a.base } else { &b.base };
        let status = flight.post_until_acknowledged(&http, base, &leg).await;
        assert_eq!(status, 201);
        k += 1;
    }
    assert_same_flight(&reference, &flight.answers);
    for server in [&a, &b] {
        let (_, legs) = get_json(
            &http,
            &format!("{}/v1/sessions/{}/legs", server.base, flight.session_id),
        )
        .await;
        assert_same_flight(&flight.answers, legs["items"].as_array().unwrap());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn concurrent_posts_of_a_leg_to_both_replicas_commit_it_once() {
    const POSTS_PER_REPLICA: usize = 4;
    let url = url();
    let uav = format!("uav-race-{}", run_tag());
    let reference = reference_flight(&uav, 12, 8).await;
    let (a, b) = (Server::start(&url), Server::start(&url));
    let http = http();
    let mut flight = Flight::create(&http, &a.base, spec(&uav, 12, 8)).await;
    let (mut created, mut replayed, mut conflicts) = (0, 0, 0);
    while let Some(leg) = flight.next_leg() {
        let posts: Vec<_> = (0..2 * POSTS_PER_REPLICA)
            .map(|k| {
                let base = if k % 2 == 0 {
                    a.base.clone()
                } else {
                    b.base.clone()
                };
                let (http, id, leg) = (http.clone(), flight.session_id.clone(), leg.clone());
                tokio::spawn(async move { post_leg(&http, &base, &id, &leg).await.unwrap() })
            })
            .collect();
        let mut answers = Vec::new();
        for p in posts {
            let (status, body) = p.await.unwrap();
            match status.as_u16() {
                201 => created += 1,
                200 => replayed += 1,
                409 if body["code"] == "concurrent_update" => {
                    conflicts += 1;
                    continue;
                }
                other => panic!("leg {} answered {other}: {body}", leg.sequence),
            }
            answers.push(body);
        }
        // Every 2xx is the same answer; the session holds the leg once.
        let first = answers
            .first()
            .expect("no post of the leg succeeded")
            .clone();
        for other in &answers {
            assert_same_flight(std::slice::from_ref(&first), std::slice::from_ref(other));
        }
        let (_, session) = get_json(
            &http,
            &format!("{}/v1/sessions/{}", b.base, flight.session_id),
        )
        .await;
        assert_eq!(session["legs_ingested"], leg.sequence, "{session}");
        flight.acknowledge(first);
    }
    let legs = flight.answers.len();
    assert_eq!(created, legs, "exactly one post of each leg creates it");
    assert_eq!(created + replayed + conflicts, legs * 2 * POSTS_PER_REPLICA);
    assert_same_flight(&reference, &flight.answers);
    let (_, stored) = get_json(
        &http,
        &format!("{}/v1/sessions/{}/legs", a.base, flight.session_id),
    )
    .await;
    assert_same_flight(&flight.answers, stored["items"].as_array().unwrap());
    eprintln!(
        "{legs} legs × {} concurrent posts: {created} created, {replayed} replayed, {conflicts} concurrent_update",
        2 * POSTS_PER_REPLICA
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn postgres_concurrent_creates_for_a_busy_uav_are_each_told_409() {
    concurrent_creates_for_a_busy_uav_are_each_told_409_on(&url()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn postgres_idle_sessions_expire_after_the_ttl() {
    idle_sessions_expire(&url()).await;
}

/// Export from one replica, import on the other (the import and its leg rows
/// commit in one PostgreSQL transaction), and both sessions answer the next
/// leg identically.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn postgres_export_imports_on_another_replica_and_continues_identically() {
    let url = url();
    let uav = format!("uav-export-{}", run_tag());
    let (a, b) = (Server::start(&url), Server::start(&url));
    let http = http();
    let mut flight = Flight::create(&http, &a.base, spec(&uav, 21, 30)).await;
    for _ in 0..4 {
        let leg = flight.next_leg().expect("a 30-leg flight goes on");
        assert_eq!(
            flight.post_until_acknowledged(&http, &a.base, &leg).await,
            201
        );
    }
    let (status, export) = get_json(
        &http,
        &format!("{}/v1/sessions/{}/export", a.base, flight.session_id),
    )
    .await;
    assert_eq!(status, 200, "{export}");
    let r = http
        .post(format!("{}/v1/sessions/import?uav_id={uav}-copy", b.base))
        .json(&export)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let imported: Value = r.json().await.unwrap();
    let copy_id = imported["id"]
        .as_str()
        .expect("the imported session's id")
        .to_owned();
    let (status, legs) = get_json(&http, &format!("{}/v1/sessions/{copy_id}/legs", a.base)).await;
    assert_eq!(status, 200);
    assert_eq!(legs["items"].as_array().map(Vec::len), Some(4), "{legs}");

    let leg = flight.next_leg().expect("a 30-leg flight goes on");
    let (s1, original) = post_leg(&http, &a.base, &flight.session_id, &leg)
        .await
        .unwrap();
    let (s2, copy) = post_leg(&http, &b.base, &copy_id, &leg).await.unwrap();
    assert_eq!((s1.as_u16(), s2.as_u16()), (201, 201));
    assert_eq!(
        crate::support::fingerprint(&original),
        crate::support::fingerprint(&copy)
    );
}

/// A client that sends `key` as `Authorization: Bearer` on every request.
fn client_with_key(key: &str) -> reqwest::Client {
    let mut headers = reqwest::header::HeaderMap::new();
    headers.insert(
        reqwest::header::AUTHORIZATION,
        reqwest::header::HeaderValue::from_str(&format!("Bearer {key}")).unwrap(),
    );
    reqwest::Client::builder()
        .default_headers(headers)
        .timeout(std::time::Duration::from_secs(60))
        .build()
        .unwrap()
}

/// `rssi-locator keys create` of `tenant` with `role` in the store at `url`: the key.
fn create_key(url: &str, tenant: &str, role: &str) -> String {
    let out = std::process::Command::new(crate::support::BIN)
        .args(["keys", "create", "--tenant", tenant, "--role", role])
        .args(["--database-url", url])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_owned()
}

/// Issue 12's isolation on PostgreSQL: keys in the database, two replicas,
/// and another tenant's session answers 404 to every operation on either
/// replica, is absent from its listing, leaves the UAV name free for it, and
/// stays intact for its owner. A database of its own: once a store holds a
/// key every request needs one, which the other tests here do not send.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
#[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
async fn postgres_another_tenants_session_is_404_on_every_replica_and_stays_intact() {
    use sqlx::Connection as _;
    let admin_url = url();
    let database = format!("rssi_tenants_{}", run_tag().replace('-', "_"));
    let mut admin = sqlx::PgConnection::connect(&admin_url).await.unwrap();
    sqlx::query(&format!("CREATE DATABASE {database}"))
        .execute(&mut admin)
        .await
        .unwrap();
    let (prefix, _) = admin_url.rsplit_once('/').unwrap();
    let url = format!("{prefix}/{database}");

    let owner = client_with_key(&create_key(&url, "acme", "write"));
    let rival = client_with_key(&create_key(&url, "rival", "admin"));
    let (a, b) = (Server::start(&url), Server::start(&url));
    let uav = "uav-tenant";
    let mut flight = Flight::create(&owner, &a.base, spec(uav, 31, 10)).await;
    for _ in 0..2 {
        let leg = flight.next_leg().expect("a 10-leg flight goes on");
        assert_eq!(
            flight.post_until_acknowledged(&owner, &a.base, &leg).await,
            201
        );
    }
    let id = flight.session_id.clone();
    let (status, before) = get_json(&owner, &format!("{}/v1/sessions/{id}", b.base)).await;
    assert_eq!(status, 200, "{before}");
    let next = flight.next_leg().expect("a 10-leg flight goes on");
    let next_body = serde_json::to_value(&next).unwrap();

    // Without a key: 401 on both replicas.
    for server in [&a, &b] {
        let r = http()
            .get(format!("{}/v1/sessions/{id}", server.base))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 401);
    }
    for server in [&a, &b] {
        let base = &server.base;
        let attempts = [
            rival.get(format!("{base}/v1/sessions/{id}")),
            rival.get(format!("{base}/v1/sessions/{id}/legs")),
            rival.get(format!("{base}/v1/sessions/{id}/legs/1")),
            rival.get(format!("{base}/v1/sessions/{id}/export")),
            rival
                .post(format!("{base}/v1/sessions/{id}/legs"))
                .json(&next_body),
            rival.delete(format!("{base}/v1/sessions/{id}")),
        ];
        for attempt in attempts {
            let r = attempt.send().await.unwrap();
            let url = r.url().to_string();
            assert_eq!(r.status(), 404, "{url}");
            let body: Value = r.json().await.unwrap();
            assert_eq!(body["code"], "session_not_found", "{url}: {body}");
        }
        let (status, list) = get_json(&rival, &format!("{base}/v1/sessions")).await;
        assert_eq!(status, 200);
        assert_eq!(list["total"], 0, "{list}");
    }
    // The same UAV name is free for the rival (no 409 naming the owner's session).
    let theirs =
        crate::support::create(&rival, &b.base, &spec(uav, 32, 10).session_request()).await;
    assert_ne!(theirs.id, id);

    // The owner's session is as it was, on either replica, and flies on.
    let (status, after) = get_json(&owner, &format!("{}/v1/sessions/{id}", a.base)).await;
    assert_eq!(status, 200);
    assert_eq!(after, before, "another tenant's attempts changed nothing");
    let (status, list) = get_json(&owner, &format!("{}/v1/sessions", a.base)).await;
    assert_eq!(status, 200);
    assert_eq!(list["total"], 1, "{list}");
    assert_eq!(
        flight.post_until_acknowledged(&owner, &b.base, &next).await,
        201
    );

    drop((a, b));
    sqlx::query(&format!("DROP DATABASE {database} WITH (FORCE)"))
        .execute(&mut admin)
        .await
        .unwrap();
}
