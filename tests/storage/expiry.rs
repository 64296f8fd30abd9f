//! `--session-ttl-s`: a session not written for the TTL is deleted by the
//! background sweep, legs and all, and its UAV may start a new one.

use std::time::{Duration, Instant};

use crate::support::{Flight, Server, TempDir, get_json, http, run_tag, spec};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sessions_expire_after_the_ttl() {
    let dir = TempDir::new("expiry");
    idle_sessions_expire(&dir.sqlite_url()).await;
}

/// The expiry test on any database URL.
pub async fn idle_sessions_expire(url: &str) {
    let server = Server::start_with(url, &["--session-ttl-s", "1"]);
    let http = http();
    let uav = format!("uav-expiry-{}", run_tag());
    let mut flight = Flight::create(&http, &server.base, spec(&uav, 3, 10)).await;
    let leg = flight.next_leg().unwrap();
    flight
        .post_until_acknowledged(&http, &server.base, &leg)
        .await;
    let written = Instant::now();
    let url = format!("{}/v1/sessions/{}", server.base, flight.session_id);
    let deadline = written + Duration::from_secs(15);
    loop {
        let (status, _) = get_json(&http, &url).await;
        if status == 404 {
            break;
        }
        assert_eq!(status, 200);
        assert!(Instant::now() < deadline, "the session did not expire");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(
        written.elapsed() >= Duration::from_secs(1),
        "expired before its TTL"
    );
    // The UAV is free again.
    Flight::create(&http, &server.base, spec(&uav, 3, 10)).await;
    server.kill();
}
