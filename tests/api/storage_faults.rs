//! A store that fails on demand (the paths a real full disk cannot reach
//! on purpose; tests/storage/disk_full.rs fills a real one): every failure is
//! `503 storage_unavailable` with `Retry-After`, never a false 201, `/readyz`
//! says 503 while the store fails and 200 once it works, and the service
//! recovers by itself; a leg committed whose answer was lost is answered by
//! its retry. The same store counts its reads: a leg post reads its session
//! once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use rssi_core::geometry::Point3;
use rssi_locator::service::ServiceConfig;
use rssi_locator::storage::{
    LegAppend, ListQuery, MemoryStore, Page, SessionId, SessionRecord, SessionStore, StatusCounts,
    StoreError, StoreFuture,
};
use rssi_locator::wire::{SessionCreate, SessionView};
use serde_json::Value;

use crate::support::{ProblemResponse, TestApp, leg_between, point, spawn_app_on};

const SOURCE: Point3 = Point3::new(200.0, 150.0, 0.0);

/// The memory store behind two switches: `failing` fails every operation
/// before it reaches the store; `lose_answers` lets a leg commit and then
/// fails (the answer lost on its way back, as after a committed write whose
/// read-back fails). `gets` counts the sessions read.
#[derive(Default)]
struct FaultyStore {
    inner: MemoryStore,
    failing: AtomicBool,
    lose_answers: AtomicBool,
    gets: AtomicUsize,
}

impl FaultyStore {
    fn fault(&self) -> Result<(), StoreError> {
        if self.failing.load(Ordering::SeqCst) {
            Err(StoreError::Unavailable(
                "injected: database or disk is full".to_owned(),
            ))
        } else {
            Ok(())
        }
    }
}

impl SessionStore for FaultyStore {
    fn engine(&self) -> &'static str {
        "faulty"
    }

    fn create(&self, record: SessionRecord) -> StoreFuture<'_, SessionRecord> {
        Box::pin(async move {
            self.fault()?;
            self.inner.create(record).await
        })
    }

    fn get<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, Option<SessionRecord>> {
        Box::pin(async move {
            self.fault()?;
            self.gets.fetch_add(1, Ordering::SeqCst);
            self.inner.get(id).await
        })
    }

    fn list(&self, query: ListQuery) -> StoreFuture<'_, Page> {
        Box::pin(async move {
            self.fault()?;
            self.inner.list(query).await
        })
    }

    fn append_leg<'a>(
        &'a self,
        id: &'a SessionId,
        append: LegAppend,
        now_ms: u64,
    ) -> StoreFuture<'a, SessionRecord> {
        Box::pin(async move {
            self.fault()?;
            let committed = self.inner.append_leg(id, append, now_ms).await?;
            if self.lose_answers.load(Ordering::SeqCst) {
                return Err(StoreError::Unavailable(
                    "injected: the answer to a committed leg was lost".to_owned(),
                ));
            }
            Ok(committed)
        })
    }

    fn delete<'a>(&'a self, id: &'a SessionId) -> StoreFuture<'a, bool> {
        Box::pin(async move {
            self.fault()?;
            self.inner.delete(id).await
        })
    }

    fn count_by_status(&self) -> StoreFuture<'_, StatusCounts> {
        Box::pin(async move {
            self.fault()?;
            self.inner.count_by_status().await
        })
    }

    fn delete_stale(&self, updated_before_ms: u64) -> StoreFuture<'_, u64> {
        Box::pin(async move {
            self.fault()?;
            self.inner.delete_stale(updated_before_ms).await
        })
    }

    fn ping(&self) -> StoreFuture<'_, ()> {
        Box::pin(async move { self.fault() })
    }
}

async fn faulty_app() -> (TestApp, Arc<FaultyStore>) {
    let store = Arc::new(FaultyStore::default());
    let app = spawn_app_on(ServiceConfig::default(), Arc::clone(&store) as _).await;
    (app, store)
}

/// `r` is `503 storage_unavailable` with `Retry-After: 1`.
async fn assert_storage_unavailable(r: reqwest::Response) {
    assert_eq!(
        r.headers().get("retry-after").map(|v| v.to_str().unwrap()),
        Some("1"),
        "Retry-After of a storage failure"
    );
    ProblemResponse::from(r)
        .await
        .assert(503, "storage_unavailable");
}

fn first_leg(session: &SessionView) -> Value {
    serde_json::to_value(leg_between(
        1,
        point(&session.start),
        point(&session.first_waypoint),
        SOURCE,
        7,
    ))
    .unwrap()
}

#[tokio::test]
async fn a_failing_store_is_503_storage_unavailable_and_the_service_recovers_by_itself() {
    let (app, store) = faulty_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-before", 0.0, 0.0))
        .await;
    assert_eq!(app.get("/readyz").await.status(), 200);

    store.failing.store(true, Ordering::SeqCst);
    let create = serde_json::to_value(SessionCreate::new("uav-while", 0.0, 0.0)).unwrap();
    assert_storage_unavailable(app.post_json("/v1/sessions", &create).await).await;
    let leg = first_leg(&s);
    assert_storage_unavailable(
        app.post_json(&format!("/v1/sessions/{}/legs", s.id), &leg)
            .await,
    )
    .await;
    assert_storage_unavailable(app.get(&format!("/v1/sessions/{}", s.id)).await).await;
    assert_storage_unavailable(app.get("/v1/sessions").await).await;
    ProblemResponse::from(app.get("/readyz").await)
        .await
        .assert(503, "not_ready");
    assert_eq!(app.get("/healthz").await.status(), 200, "alive all along");

    // The store works again: so does the service, with nothing restarted.
    store.failing.store(false, Ordering::SeqCst);
    assert_eq!(app.get("/readyz").await.status(), 200);
    let page: Value = app.get_json("/v1/sessions").await;
    assert_eq!(
        page["total"], 1,
        "the refused create stored nothing: {page}"
    );
    assert_eq!(
        app.get(&format!("/v1/sessions/{}/legs/1", s.id))
            .await
            .status(),
        404,
        "the refused leg stored nothing"
    );
    let r = app
        .post_json(&format!("/v1/sessions/{}/legs", s.id), &leg)
        .await;
    assert_eq!(r.status(), 201);
    assert_eq!(app.post_json("/v1/sessions", &create).await.status(), 201);
}

#[tokio::test]
async fn a_leg_committed_with_its_answer_lost_is_answered_by_the_retry() {
    let (app, store) = faulty_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-lost", 0.0, 0.0))
        .await;
    let leg = first_leg(&s);
    let path = format!("/v1/sessions/{}/legs", s.id);
    store.lose_answers.store(true, Ordering::SeqCst);
    assert_storage_unavailable(app.post_json(&path, &leg).await).await;
    store.lose_answers.store(false, Ordering::SeqCst);
    // The retry finds the leg stored: the stored answer, once.
    let retry = app.post_json(&path, &leg).await;
    assert_eq!(retry.status(), 200, "a retry of a stored leg");
    let legs: Value = app.get_json(&path).await;
    assert_eq!(legs["items"].as_array().unwrap().len(), 1, "{legs}");
}

/// A session is copied out of the store for each read: the read that finds
/// a leg post's frame is the one its solve starts from, so an uncontended
/// post reads its session once (a compare-and-swap lost reads it again).
#[tokio::test]
async fn a_leg_post_reads_its_session_once() {
    let (app, store) = faulty_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-reads", 0.0, 0.0))
        .await;
    let path = format!("/v1/sessions/{}/legs", s.id);
    let leg = first_leg(&s);
    store.gets.store(0, Ordering::SeqCst);
    assert_eq!(app.post_json(&path, &leg).await.status(), 201);
    assert_eq!(
        store.gets.load(Ordering::SeqCst),
        1,
        "reads of one leg post"
    );
    // A retry of the stored leg is answered from that one read too.
    store.gets.store(0, Ordering::SeqCst);
    assert_eq!(app.post_json(&path, &leg).await.status(), 200);
    assert_eq!(store.gets.load(Ordering::SeqCst), 1, "reads of a retry");
}
