//! `GET /v1/sessions/{id}/events`: the session's log as Server-Sent Events,
//! read here by a small SSE parser over reqwest's chunks. The oracle of every
//! `leg` event is the answer the leg's post returned, byte for byte as JSON.

use std::sync::Arc;
use std::time::Duration;

use rssi_core::geometry::Point3;
use rssi_locator::service::ServiceConfig;
use rssi_locator::service::events::EventsConfig;
use rssi_locator::storage::{MemoryStore, SessionStore, SqliteStore};
use rssi_locator::wire::SessionCreate;
use serde_json::Value;

use crate::support::{
    ProblemResponse, TempDir, TestApp, post_next_leg, spawn_app, spawn_app_on, spawn_app_with,
};

/// How long a test waits for one event before it fails.
const EVENT_LIMIT: Duration = Duration::from_secs(20);
const SOURCE: Point3 = Point3::new(120.0, 80.0, 0.0);

/// One parsed SSE event.
#[derive(Debug, Clone, PartialEq)]
struct Sse {
    id: Option<String>,
    event: String,
    data: Value,
}

/// An open event stream and what it has received but not yet parsed.
struct SseReader {
    response: reqwest::Response,
    buffer: String,
    /// Keep-alive comments seen.
    comments: usize,
}

impl SseReader {
    async fn open(app: &TestApp, id: &str, last_event_id: Option<&str>) -> Self {
        let response = open_raw(app, id, last_event_id).await;
        assert_eq!(response.status(), 200, "{:?}", response.headers());
        assert_eq!(
            response.headers()["content-type"].to_str().unwrap(),
            "text/event-stream"
        );
        Self {
            response,
            buffer: String::new(),
            comments: 0,
        }
    }

    /// The next event; `None` when the server closed the stream.
    async fn next(&mut self) -> Option<Sse> {
        loop {
            if let Some(end) = self.buffer.find("\n\n") {
                let block: String = self.buffer.drain(..end + 2).collect();
                let mut event = Sse {
                    id: None,
                    event: "message".into(),
                    data: Value::Null,
                };
                let mut data = String::new();
                let mut fields = 0;
                for line in block.lines().filter(|l| !l.is_empty()) {
                    if line.starts_with(':') {
                        self.comments += 1;
                        continue;
                    }
                    let (name, value) = line.split_once(':').unwrap_or((line, ""));
                    let value = value.strip_prefix(' ').unwrap_or(value);
                    fields += 1;
                    match name {
                        "id" => event.id = Some(value.to_owned()),
                        "event" => event.event = value.to_owned(),
                        "data" => data.push_str(value),
                        other => panic!("unexpected SSE field {other:?} in {block:?}"),
                    }
                }
                if fields == 0 {
                    continue;
                }
                event.data = serde_json::from_str(&data).unwrap();
                return Some(event);
            }
            let chunk = tokio::time::timeout(EVENT_LIMIT, self.response.chunk())
                .await
                .expect("an event within the limit")
                .unwrap();
            match chunk {
                Some(bytes) => self.buffer.push_str(std::str::from_utf8(&bytes).unwrap()),
                None => return None,
            }
        }
    }

    /// The next event, which must be a `kind`.
    async fn expect(&mut self, kind: &str) -> Sse {
        let event = self.next().await.expect("the stream is open");
        assert_eq!(event.event, kind, "{event:?}");
        event
    }
}

async fn open_raw(app: &TestApp, id: &str, last_event_id: Option<&str>) -> reqwest::Response {
    let mut request = app.http.get(app.url(&format!("/v1/sessions/{id}/events")));
    if let Some(last) = last_event_id {
        request = request.header("last-event-id", last);
    }
    request.send().await.unwrap()
}

async fn create(app: &TestApp, uav: &str) -> String {
    let mut req = SessionCreate::new(uav, -300.0, 250.0);
    req.seed = Some(7);
    app.create_session(&req).await.id
}

fn id_of(event: &Sse) -> u64 {
    event.id.as_deref().unwrap().parse().unwrap()
}

/// The leg event must carry the post's answer, and the waypoint event after
/// it the answer's next waypoint.
async fn expect_leg(stream: &mut SseReader, answer: &Value) -> u64 {
    let leg = stream.expect("leg").await;
    assert_eq!(&leg.data, answer, "the leg event is the post's answer");
    if answer["status"] == "active" {
        let waypoint = stream.expect("waypoint").await;
        assert_eq!(waypoint.data["waypoint"], answer["next_waypoint"]);
        assert_eq!(
            waypoint.data["sequence"],
            answer["sequence"].as_u64().unwrap() + 1
        );
        id_of(&waypoint)
    } else {
        let status = stream.expect("status").await;
        assert_eq!(status.data["status"], answer["status"]);
        id_of(&status)
    }
}

#[tokio::test]
async fn a_stream_opened_mid_flight_receives_every_later_leg_in_order() {
    let app = spawn_app().await;
    mid_flight_stream_receives_every_later_leg_in_order(&app, "uav-events-1").await;
}

/// A stream opened after two legs sends the log so far, then every later
/// leg in order, ids growing (on whatever store `app` has).
async fn mid_flight_stream_receives_every_later_leg_in_order(app: &TestApp, uav: &str) {
    let id = create(app, uav).await;
    let early = [
        post_next_leg(app, &id, SOURCE).await,
        post_next_leg(app, &id, SOURCE).await,
    ];
    let mut stream = SseReader::open(app, &id, None).await;
    // The log so far: the creation, then both legs.
    let created = stream.expect("status").await;
    assert_eq!(created.data["status"], "active");
    assert_eq!(created.data["legs_ingested"], 0);
    let first = stream.expect("waypoint").await;
    assert_eq!(first.data["sequence"], 1);
    let mut last_id = id_of(&first);
    for answer in &early {
        let event_id = expect_leg(&mut stream, answer).await;
        assert!(event_id > last_id);
        last_id = event_id;
    }
    // Every later leg, in order, as soon as it is posted.
    for _ in 0..3 {
        let answer = post_next_leg(app, &id, SOURCE).await;
        let event_id = expect_leg(&mut stream, &answer).await;
        assert!(event_id > last_id, "ids grow: {event_id} after {last_id}");
        last_id = event_id;
        if answer["status"] != "active" {
            break;
        }
    }
}

#[tokio::test]
async fn a_reconnect_with_last_event_id_resumes_exactly() {
    let app = spawn_app().await;
    reconnect_with_last_event_id_resumes_exactly(&app, "uav-events-2").await;
}

/// A reconnect with `Last-Event-ID` is sent exactly a fresh stream's tail
/// after that id, then the next leg.
async fn reconnect_with_last_event_id_resumes_exactly(app: &TestApp, uav: &str) {
    let id = create(app, uav).await;
    post_next_leg(app, &id, SOURCE).await;
    let mut stream = SseReader::open(app, &id, None).await;
    let mut seen = Vec::new();
    for _ in 0..3 {
        seen.push(stream.next().await.unwrap());
    }
    drop(stream);
    // Legs posted while the client is away.
    post_next_leg(app, &id, SOURCE).await;
    post_next_leg(app, &id, SOURCE).await;
    let last = seen.last().unwrap().id.clone().unwrap();
    let mut resumed = SseReader::open(app, &id, Some(&last)).await;
    // The oracle: a fresh stream from the start, after the same id.
    let mut full = SseReader::open(app, &id, None).await;
    let mut everything = Vec::new();
    for _ in 0..(2 + 3 * 2) {
        everything.push(full.next().await.unwrap());
    }
    assert_eq!(
        &everything[..3],
        &seen[..],
        "the first connection saw the log's head"
    );
    for expected in &everything[3..] {
        assert_eq!(&resumed.next().await.unwrap(), expected);
    }
    // And nothing else until the next leg, which comes next.
    let answer = post_next_leg(app, &id, SOURCE).await;
    assert_eq!(resumed.expect("leg").await.data, answer);
}

#[tokio::test]
async fn an_unknown_session_is_a_404_problem_and_a_bad_last_event_id_a_400() {
    let app = spawn_app().await;
    let r = open_raw(&app, "0123456789abcdef0123456789abcdef", None).await;
    ProblemResponse::from(r)
        .await
        .assert(404, "session_not_found");
    let r = open_raw(&app, "not-an-id", None).await;
    ProblemResponse::from(r)
        .await
        .assert(404, "session_not_found");
    let id = create(&app, "uav-events-3").await;
    let r = open_raw(&app, &id, Some("three")).await;
    let p = ProblemResponse::from(r).await;
    assert_eq!(p.assert(400, "invalid_parameter")["field"], "Last-Event-ID");
}

#[tokio::test]
async fn streams_beyond_the_bound_are_503_too_many_streams_until_one_closes() {
    let app = spawn_app_with(ServiceConfig {
        events: EventsConfig {
            max_streams: 1,
            keep_alive: Duration::from_millis(100),
            ..EventsConfig::default()
        },
        ..ServiceConfig::default()
    })
    .await;
    let id = create(&app, "uav-events-4").await;
    let mut first = SseReader::open(&app, &id, None).await;
    first.expect("status").await;
    let r = open_raw(&app, &id, None).await;
    assert_eq!(r.headers()["retry-after"], "1");
    ProblemResponse::from(r)
        .await
        .assert(503, "too_many_streams");
    // Keep-alives flow while nothing happens.
    first.expect("waypoint").await;
    tokio::time::timeout(Duration::from_millis(300), first.next())
        .await
        .expect_err("no event while idle");
    assert!(first.comments > 0, "keep-alive comments while idle");
    // A closed stream frees its slot (the server sees it at its next keep-alive).
    drop(first);
    let deadline = tokio::time::Instant::now() + EVENT_LIMIT;
    let reopened = loop {
        let r = open_raw(&app, &id, None).await;
        if r.status() == 200 {
            break r;
        }
        assert_eq!(r.status(), 503);
        assert!(
            tokio::time::Instant::now() < deadline,
            "the slot was never freed"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert_eq!(app.state.service().events().open_streams(), 1);
    drop(reopened);
}

#[tokio::test]
async fn a_finished_session_streams_its_log_then_ends_and_a_deleted_one_ends_too() {
    let app = spawn_app().await;
    let id = create(&app, "uav-events-5").await;
    let mut live = SseReader::open(&app, &id, None).await;
    let mut answers = Vec::new();
    loop {
        let answer = post_next_leg(&app, &id, SOURCE).await;
        let done = answer["status"] != "active";
        answers.push(answer);
        if done {
            break;
        }
    }
    live.expect("status").await;
    live.expect("waypoint").await;
    for answer in &answers {
        expect_leg(&mut live, answer).await;
    }
    let end = live.expect("end").await;
    assert_eq!(end.id, None);
    assert_eq!(end.data["reason"], "finished");
    assert!(live.next().await.is_none(), "the stream closes after `end`");
    // A reconnect after the last event gets only the end.
    let last = format!("{}", 3 * answers.len() + 1);
    let mut again = SseReader::open(&app, &id, Some(&last)).await;
    assert_eq!(again.expect("end").await.data["reason"], "finished");

    let other = create(&app, "uav-events-6").await;
    let mut stream = SseReader::open(&app, &other, None).await;
    stream.expect("status").await;
    stream.expect("waypoint").await;
    let r = app
        .http
        .delete(app.url(&format!("/v1/sessions/{other}")))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    assert_eq!(stream.expect("end").await.data["reason"], "deleted");
}

/// The store poll of the two-server tests (short, so that they are quick).
const REPLICA_POLL: Duration = Duration::from_millis(200);

/// The default service, its event streams re-reading the store every `poll`.
fn polling_every(poll: Duration) -> ServiceConfig {
    ServiceConfig {
        events: EventsConfig {
            poll_interval: poll,
            ..EventsConfig::default()
        },
        ..ServiceConfig::default()
    }
}

#[tokio::test]
async fn a_leg_posted_on_another_replica_reaches_the_stream_through_the_store() {
    let poll = REPLICA_POLL;
    let config = polling_every(poll);
    // Two servers on one store: a leg committed by one wakes no stream of
    // the other, which must find it by re-reading the store.
    let store: Arc<dyn SessionStore> = Arc::new(MemoryStore::new());
    let writer = spawn_app_on(config.clone(), Arc::clone(&store)).await;
    let reader = spawn_app_on(config, store).await;
    another_replicas_legs_reach_the_stream(&writer, &reader, "uav-events-7", poll).await;
}

/// Legs posted to `writer` are streamed by `reader` (another server on the
/// same database, polling every `poll`) within 5 poll intervals.
async fn another_replicas_legs_reach_the_stream(
    writer: &TestApp,
    reader: &TestApp,
    uav: &str,
    poll: Duration,
) {
    let id = create(writer, uav).await;
    let mut stream = SseReader::open(reader, &id, None).await;
    stream.expect("status").await;
    stream.expect("waypoint").await;
    for _ in 0..2 {
        let answer = post_next_leg(writer, &id, SOURCE).await;
        let seen = std::time::Instant::now();
        expect_leg(&mut stream, &answer).await;
        // Within the poll interval and a store read (generous for a loaded CI machine).
        let waited = seen.elapsed();
        eprintln!(
            "the other server streamed the leg {waited:?} after its post answered (poll {poll:?})"
        );
        assert!(waited < poll * 5, "{waited:?}");
    }
}

#[tokio::test]
async fn the_log_survives_a_restart_on_sqlite() {
    let dir = TempDir::new("events-restart");
    let url = dir.sqlite_url();
    let before = {
        let store: Arc<dyn SessionStore> = Arc::new(SqliteStore::connect(&url).await.unwrap());
        let app = spawn_app_on(ServiceConfig::default(), Arc::clone(&store)).await;
        let id = create(&app, "uav-events-8").await;
        post_next_leg(&app, &id, SOURCE).await;
        post_next_leg(&app, &id, SOURCE).await;
        let mut stream = SseReader::open(&app, &id, None).await;
        let mut events = Vec::new();
        for _ in 0..(2 + 2 * 2) {
            events.push(stream.next().await.unwrap());
        }
        drop(stream);
        app.shutdown().await.unwrap();
        store.close().await.unwrap();
        (id, events)
    };
    let (id, events) = before;
    let store: Arc<dyn SessionStore> = Arc::new(SqliteStore::connect(&url).await.unwrap());
    let app = spawn_app_on(ServiceConfig::default(), store).await;
    // Resumed after the creation's events: the same legs, the same ids.
    let mut resumed = SseReader::open(&app, &id, events[1].id.as_deref()).await;
    for expected in &events[2..] {
        assert_eq!(&resumed.next().await.unwrap(), expected);
    }
    let answer = post_next_leg(&app, &id, SOURCE).await;
    assert_eq!(resumed.expect("leg").await.data, answer);
}

/// The stream's promises against a real PostgreSQL server, named by
/// `RSSI_LOCATOR_TEST_POSTGRES_URL` (`.ci/events-postgres.sh` starts one on
/// loopback: `.ci/with-postgres.sh cargo test --test api events::postgres -- --ignored`).
/// UAV ids carry a tag of this run, so that runs can share the database.
mod postgres {
    use super::*;
    use rssi_locator::storage::DatabaseUrl;

    const NEEDS: &str = "RSSI_LOCATOR_TEST_POSTGRES_URL";

    /// A new connection pool on the test database (each is what one replica holds).
    async fn store() -> Arc<dyn SessionStore> {
        let url = std::env::var(NEEDS).unwrap_or_else(|_| {
            panic!("{NEEDS} is not set: these tests need PostgreSQL (.ci/run starts one)")
        });
        let url = DatabaseUrl::parse(&url).unwrap();
        assert!(
            matches!(url, DatabaseUrl::Postgres(_)),
            "{NEEDS} is not postgres://"
        );
        rssi_locator::storage::open_with_keys(&url).await.unwrap().0
    }

    fn uav(name: &str) -> String {
        static TAG: std::sync::OnceLock<u32> = std::sync::OnceLock::new();
        let tag = TAG.get_or_init(|| rssi_locator::storage::random_u64() as u32);
        format!("{name}-{tag:08x}")
    }

    #[tokio::test]
    #[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
    async fn on_postgres_a_stream_opened_mid_flight_receives_every_later_leg_in_order() {
        let app = spawn_app_on(ServiceConfig::default(), store().await).await;
        mid_flight_stream_receives_every_later_leg_in_order(&app, &uav("uav-pg-events-1")).await;
    }

    #[tokio::test]
    #[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
    async fn on_postgres_a_reconnect_with_last_event_id_resumes_exactly() {
        let app = spawn_app_on(ServiceConfig::default(), store().await).await;
        reconnect_with_last_event_id_resumes_exactly(&app, &uav("uav-pg-events-2")).await;
    }

    #[tokio::test]
    #[ignore = "needs PostgreSQL: set RSSI_LOCATOR_TEST_POSTGRES_URL (run by .ci/run)"]
    async fn on_postgres_legs_posted_to_one_server_are_streamed_by_the_other() {
        let poll = REPLICA_POLL;
        let config = polling_every(poll);
        // Two servers, each with its own pool on the one database.
        let writer = spawn_app_on(config.clone(), store().await).await;
        let reader = spawn_app_on(config, store().await).await;
        another_replicas_legs_reach_the_stream(&writer, &reader, &uav("uav-pg-events-3"), poll)
            .await;
    }
}
