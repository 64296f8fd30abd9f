//! Creates refused because the UAV already flies an active session, many at
//! once: each is answered `409 uav_has_active_session`. Looking into why an
//! INSERT was refused reads through the connection pool, so a create that
//! still held its own connection meanwhile could, with more such creates at
//! once than pooled connections, leave every connection waiting for another
//! until the pool's acquire timeout (then 503 `storage_unavailable`).

use reqwest::StatusCode;
use serde_json::Value;

use crate::support::{Server, TempDir, create, http, run_tag, spec};

/// More than the pool of either engine (SQLite 4, PostgreSQL 8 connections),
/// and well under the server's connections per client address (64 by
/// default: 64 creates beside the client's first connection got one of them
/// reset on accept).
const CONCURRENT_CREATES: usize = 32;

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_creates_for_a_busy_uav_are_each_told_409() {
    let dir = TempDir::new("conflicts");
    concurrent_creates_for_a_busy_uav_are_each_told_409_on(&dir.sqlite_url()).await;
}

pub async fn concurrent_creates_for_a_busy_uav_are_each_told_409_on(url: &str) {
    let server = Server::start(url);
    let http = http();
    let uav = format!("uav-busy-{}", run_tag());
    let request = spec(&uav, 3, 10).session_request();
    let first = create(&http, &server.base, &request).await;
    let tasks: Vec<_> = (0..CONCURRENT_CREATES)
        .map(|_| {
            let (http, url, request) = (
                http.clone(),
                format!("{}/v1/sessions", server.base),
                request.clone(),
            );
            tokio::spawn(async move {
                let r = http.post(url).json(&request).send().await.unwrap();
                let status = r.status();
                let body: Value = r.json().await.unwrap();
                (status, body)
            })
        })
        .collect();
    let mut answers = Vec::new();
    for t in tasks {
        answers.push(t.await.unwrap());
    }
    for (status, body) in &answers {
        assert_eq!(*status, StatusCode::CONFLICT, "{body}");
        assert_eq!(body["code"], "uav_has_active_session", "{body}");
    }
    // The active session is untouched and still the UAV's.
    let (status, listed) =
        crate::support::get_json(&http, &format!("{}/v1/sessions/{}", server.base, first.id)).await;
    assert_eq!(status, StatusCode::OK, "{listed}");
    assert_eq!(listed["status"], "active", "{listed}");
}
