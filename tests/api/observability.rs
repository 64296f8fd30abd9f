//! `/metrics` as strict OpenMetrics text with every documented family,
//! `x-request-id` kept or made, and the access log's fields.

use std::collections::BTreeMap;
use std::time::Duration;

use rssi_core::geometry::Point3;
use rssi_locator::wire::{LegCreate, SessionCreate, SessionView};

use crate::support::*;

/// The metric families the README promises (`GET /metrics`, the grid cache),
/// with their OpenMetrics type; counters named without their `_total` suffix.
const PROMISED: &[(&str, &str)] = &[
    ("rssi_locator_http_requests", "counter"),
    ("rssi_locator_http_request_duration_seconds", "histogram"),
    ("rssi_locator_sessions", "gauge"),
    ("rssi_locator_sessions_active", "gauge"),
    ("rssi_locator_sessions_created", "counter"),
    ("rssi_locator_legs_ingested", "counter"),
    ("rssi_locator_legs_replayed", "counter"),
    ("rssi_locator_grid_cache_lookups", "counter"),
    ("rssi_locator_solve_duration_seconds", "histogram"),
    ("rssi_locator_solve_timeouts", "counter"),
    ("rssi_locator_solves_shed", "counter"),
];

/// The sample suffixes OpenMetrics allows for a family of `kind`.
fn suffixes(kind: &str) -> &'static [&'static str] {
    match kind {
        "counter" => &["_total", "_created"],
        "histogram" => &["_bucket", "_sum", "_count", "_created"],
        "gauge" => &[""],
        other => panic!("unexpected metric type {other}"),
    }
}

/// One family as parsed: type, help, and its samples (name with labels → value).
#[derive(Debug, Default)]
struct FamilyText {
    kind: String,
    help: String,
    samples: Vec<(String, f64)>,
}

/// Parse `text` strictly: every line a `# HELP`, `# TYPE`, `# UNIT` of the
/// family being declared, a sample of that family (a suffix its type allows,
/// a number), or the final `# EOF`; panics naming the first line that is not.
fn parse_openmetrics(text: &str) -> BTreeMap<String, FamilyText> {
    assert!(text.ends_with("# EOF\n"), "not ended by # EOF:\n{text}");
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(
        lines.iter().filter(|l| **l == "# EOF").count(),
        1,
        "one # EOF"
    );
    let mut families: BTreeMap<String, FamilyText> = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in &lines[..lines.len() - 1] {
        if let Some(rest) = line.strip_prefix("# HELP ") {
            let (name, help) = rest.split_once(' ').unwrap_or((rest, ""));
            assert!(!families.contains_key(name), "family {name} declared twice");
            families.entry(name.to_owned()).or_default().help = help.to_owned();
            current = Some(name.to_owned());
        } else if let Some(rest) = line.strip_prefix("# TYPE ") {
            let (name, kind) = rest.split_once(' ').unwrap_or((rest, ""));
            assert_eq!(
                Some(name),
                current.as_deref(),
                "TYPE after its HELP: {line}"
            );
            families.get_mut(name).unwrap().kind = kind.to_owned();
        } else if let Some(rest) = line.strip_prefix("# UNIT ") {
            let (name, unit) = rest.split_once(' ').unwrap_or((rest, ""));
            assert_eq!(Some(name), current.as_deref(), "UNIT of its family: {line}");
            assert!(name.ends_with(&format!("_{unit}")), "unit suffix: {line}");
        } else {
            assert!(!line.starts_with('#'), "unknown comment: {line}");
            let family = current
                .as_deref()
                .unwrap_or_else(|| panic!("sample before any family: {line}"));
            let (series, value) = line
                .rsplit_once(' ')
                .unwrap_or_else(|| panic!("no value: {line}"));
            let value: f64 = value
                .parse()
                .unwrap_or_else(|_| panic!("value not a number: {line}"));
            let name = series.split('{').next().unwrap_or(series);
            let entry = families.get_mut(family).unwrap();
            assert!(
                suffixes(&entry.kind)
                    .iter()
                    .any(|s| name == format!("{family}{s}")),
                "sample {name} does not belong to the {} family {family}",
                entry.kind
            );
            if let Some(labels) = series.strip_prefix(name) {
                assert!(
                    labels.is_empty() || (labels.starts_with('{') && labels.ends_with('}')),
                    "labels: {line}"
                );
            }
            entry.samples.push((series.to_owned(), value));
        }
    }
    families
}

/// The first leg of `session`, toward a source at (200, 150) m.
fn first_leg(session: &SessionView) -> LegCreate {
    let source = Point3::new(200.0, 150.0, 0.0);
    leg_between(
        1,
        point(&session.start),
        point(&session.first_waypoint),
        source,
        7,
    )
}

#[tokio::test]
async fn metrics_are_strict_openmetrics_with_every_promised_family() {
    let app = spawn_app().await;
    let s = app
        .create_session(&SessionCreate::new("uav-metrics", 0.0, 0.0))
        .await;
    app.api.post_leg(&s.id, &first_leg(&s)).await.unwrap();
    // A retry of the same leg: answered from the store.
    app.api.post_leg(&s.id, &first_leg(&s)).await.unwrap();
    let r = app.get("/metrics").await;
    assert_eq!(
        r.headers()["content-type"],
        "application/openmetrics-text; version=1.0.0; charset=utf-8"
    );
    let text = r.text().await.unwrap();
    let families = parse_openmetrics(&text);
    for (name, kind) in PROMISED {
        let family = families
            .get(*name)
            .unwrap_or_else(|| panic!("family {name} missing in\n{text}"));
        assert_eq!(family.kind, *kind, "{name}");
        assert!(!family.help.is_empty(), "{name} has no help");
    }
    let value = |series: &str| {
        families
            .values()
            .flat_map(|f| &f.samples)
            .find(|(s, _)| s == series)
            .map(|(_, v)| *v)
            .unwrap_or_else(|| panic!("no {series} in\n{text}"))
    };
    assert_eq!(
        value("rssi_locator_legs_ingested_total{estimator=\"batch_ml\"}"),
        1.0
    );
    assert_eq!(value("rssi_locator_legs_replayed_total"), 1.0);
    assert_eq!(value("rssi_locator_sessions{status=\"active\"}"), 1.0);
    assert_eq!(value("rssi_locator_sessions{status=\"converged\"}"), 0.0);
    assert_eq!(value("rssi_locator_solve_timeouts_total"), 0.0);
    assert_eq!(value("rssi_locator_solves_shed_total"), 0.0);
    // Histograms: buckets cumulative, `+Inf` equal to the count.
    let legs = "method=\"POST\",route=\"/v1/sessions/{id}/legs\",status=\"201\"";
    let hist = &families["rssi_locator_http_request_duration_seconds"];
    let buckets: Vec<f64> = hist
        .samples
        .iter()
        .filter(|(s, _)| {
            s.starts_with("rssi_locator_http_request_duration_seconds_bucket{")
                && s.contains(legs)
                && s.contains("le=\"")
        })
        .map(|(_, v)| *v)
        .collect();
    assert!(buckets.len() > 1, "{text}");
    assert!(
        buckets.windows(2).all(|w| w[0] <= w[1]),
        "cumulative: {buckets:?}"
    );
    let count = value(&format!(
        "rssi_locator_http_request_duration_seconds_count{{{legs}}}"
    ));
    assert_eq!(buckets.last().copied(), Some(count));
    assert_eq!(
        value(&format!("rssi_locator_http_requests_total{{{legs}}}")),
        count
    );
}

#[tokio::test]
async fn two_servers_in_one_process_count_separately() {
    let (a, b) = (spawn_app().await, spawn_app().await);
    for _ in 0..3 {
        a.get("/healthz").await;
    }
    b.get("/healthz").await;
    let healthz =
        "rssi_locator_http_requests_total{method=\"GET\",route=\"/healthz\",status=\"200\"}";
    assert_eq!(
        counter(&a.get("/metrics").await.text().await.unwrap(), healthz),
        3
    );
    assert_eq!(
        counter(&b.get("/metrics").await.text().await.unwrap(), healthz),
        1
    );
}

#[tokio::test]
async fn a_request_id_is_kept_or_made_on_every_answer() {
    let app = spawn_app().await;
    let kept = app
        .http
        .get(app.url("/healthz"))
        .header("x-request-id", "ground-station-42")
        .send()
        .await
        .unwrap();
    assert_eq!(kept.headers()["x-request-id"], "ground-station-42");
    // Errors too (the problem safety net rebuilds their bodies).
    let missing = app.get("/v1/sessions/nope").await;
    assert_eq!(missing.status(), 404);
    let made = missing.headers()["x-request-id"]
        .to_str()
        .unwrap()
        .to_owned();
    assert_eq!(made.len(), 16, "{made}");
    assert!(made.bytes().all(|b| b.is_ascii_hexdigit()), "{made}");
    let other = app.get("/healthz").await;
    assert_ne!(
        other.headers()["x-request-id"],
        made.as_str(),
        "a new id per request"
    );
}

#[tokio::test]
async fn the_access_log_line_carries_every_field() {
    let server = Server::spawn(&["--database-url", "memory:"], |command| {
        command.env_remove("RSSI_LOCATOR_DATABASE_URL");
    });
    let http = reqwest::Client::new();
    let r = http
        .get(format!("{}/v1/sessions/nope", server.base))
        .header("x-request-id", "trace-me-1")
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 404);
    let line = server.wait_for_log("the access log line", Duration::from_secs(10), |l| {
        l["message"] == "request" && l["span"]["http.request_id"] == "trace-me-1"
    });
    assert_eq!(line["level"], "INFO", "{line}");
    assert_eq!(line["http.path"], "/v1/sessions/nope", "{line}");
    assert_eq!(line["http.status"], 404, "{line}");
    assert!(
        line["http.duration_ms"]
            .as_f64()
            .is_some_and(|ms| ms >= 0.0),
        "{line}"
    );
    // A server without keys: every request is tenant `default`.
    assert_eq!(line["tenant"], "default", "{line}");
    assert!(
        line["client.address"]
            .as_str()
            .is_some_and(|a| a.starts_with("127.0.0.1:")),
        "{line}"
    );
    let span = &line["span"];
    assert_eq!(span["name"], "http.request", "{line}");
    assert_eq!(span["http.method"], "GET", "{line}");
    assert_eq!(span["http.route"], "/v1/sessions/{id}", "{line}");
}
