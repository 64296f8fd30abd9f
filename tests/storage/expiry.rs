//! `--session-ttl-s`: a session not written for the TTL is deleted by the
//! background sweep, legs and all, and its UAV may start a new one. The
//! times compared are the server's: the `updated_at` it reports for the last
//! write and the timestamp of its log line for the first 404, so neither the
//! client's clock nor its scheduling enters.

use std::time::{Duration, Instant};

use crate::support::{Flight, Server, TempDir, get_json, http, run_tag, spec};

const TTL_S: u64 = 1;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_sessions_expire_after_the_ttl() {
    let dir = TempDir::new("expiry");
    idle_sessions_expire(&dir.sqlite_url()).await;
}

/// Microseconds since the Unix epoch of an RFC 3339 UTC time
/// (`2026-11-01T12:34:56.789Z`, any number of fraction digits).
fn unix_us(text: &str) -> i64 {
    let parts: Vec<i64> = text
        .strip_suffix('Z')
        .unwrap_or_else(|| panic!("not a UTC time: {text}"))
        .split(['-', 'T', ':', '.'])
        .enumerate()
        // The fraction, to microseconds.
        .map(|(i, part)| {
            if i == 6 {
                format!("{part:0<6}")[..6].to_owned()
            } else {
                part.to_owned()
            }
        })
        .map(|part| {
            part.parse()
                .unwrap_or_else(|_| panic!("not an RFC 3339 time: {text}"))
        })
        .collect();
    let (y, m, d, h, min, s) = (parts[0], parts[1], parts[2], parts[3], parts[4], parts[5]);
    let micros = parts.get(6).copied().unwrap_or(0);
    // Howard Hinnant's days_from_civil.
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * (m + if m > 2 { -3 } else { 9 }) + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    ((days * 24 + h) * 60 + min) * 60_000_000 + s * 1_000_000 + micros
}

#[test]
fn server_times_parse_to_microseconds() {
    assert_eq!(unix_us("1970-01-01T00:00:00.000Z"), 0);
    assert_eq!(unix_us("2000-02-29T00:00:00.000Z"), 951_782_400_000_000);
    assert_eq!(unix_us("2026-12-31T23:59:59.999Z"), 1_798_761_599_999_000);
    // The log's timestamps carry microseconds (and may carry more digits).
    assert_eq!(
        unix_us("2026-12-31T23:59:59.999123Z"),
        1_798_761_599_999_123
    );
    assert_eq!(
        unix_us("2026-12-31T23:59:59.999123456Z"),
        1_798_761_599_999_123
    );
}

/// The expiry test on any database URL.
pub async fn idle_sessions_expire(url: &str) {
    let server = Server::start_with(url, &["--session-ttl-s", &TTL_S.to_string()]);
    let http = http();
    let uav = format!("uav-expiry-{}", run_tag());
    let mut flight = Flight::create(&http, &server.base, spec(&uav, 3, 10)).await;
    let leg = flight.next_leg().unwrap();
    flight
        .post_until_acknowledged(&http, &server.base, &leg)
        .await;
    let path = format!("/v1/sessions/{}", flight.session_id);
    let url = format!("{}{path}", server.base);
    let (status, session) = get_json(&http, &url).await;
    assert_eq!(status, 200);
    let written_us = unix_us(session["updated_at"].as_str().unwrap());
    // A guard against a hang; the assertions below use the server's clock.
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let (status, _) = get_json(&http, &url).await;
        if status == 404 {
            break;
        }
        assert_eq!(status, 200);
        assert!(Instant::now() < deadline, "the session did not expire");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // When, by the server's clock, it first answered 404.
    let answered_404 = server.wait_for_log("the 404 is logged", Duration::from_secs(10), |l| {
        l["message"] == "request" && l["http.path"] == path.as_str() && l["http.status"] == 404
    });
    let answered_404_us = unix_us(answered_404["timestamp"].as_str().unwrap());
    let ttl_us = 1_000_000 * TTL_S as i64;
    eprintln!(
        "expiry: first 404 {} ms after the last write (TTL {TTL_S} s)",
        (answered_404_us - written_us) / 1000
    );
    assert!(
        answered_404_us >= written_us + ttl_us,
        "expired {} ms after its last write, before its TTL of {TTL_S} s",
        (answered_404_us - written_us) / 1000
    );
    // The UAV is free again.
    Flight::create(&http, &server.base, spec(&uav, 3, 10)).await;
    server.kill();
}
