//! The live pages: served self-contained, and followed in a real headless
//! Chromium (Debian's `chromium` and `chromedriver`, driven over the W3C
//! WebDriver protocol with reqwest): legs posted to the API appear on the
//! open page without a reload, on a server without keys and on one that
//! requires them (the page asks for a key and sends it).
//!
//! Without Chromium the browser test prints `SKIPPED browser test: …` and
//! passes, unless `RSSI_LOCATOR_REQUIRE_BROWSER=1` (CI, `.ci/browser-checks.sh`)
//! makes it a failure. It saves a screenshot as
//! `target/browser-artefacts/live-page.png`, and also at
//! `RSSI_LOCATOR_SCREENSHOT` when set (how docs/img/live-page.png is made).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use base64::Engine as _;
use rssi_core::geometry::Point3;
use rssi_locator::auth::{Role, generate_key};
use rssi_locator::http::AppState;
use rssi_locator::service::ServiceConfig;
use rssi_locator::storage::{KeyStore as _, MemoryStore};
use rssi_locator::wire::SessionCreate;
use serde_json::{Value, json};

use crate::support::{TempDir, TestApp, post_next_leg, spawn_app, spawn_app_with_state};

const SOURCE: Point3 = Point3::new(120.0, 80.0, 0.0);
/// How long the page may take to show what was posted.
const PAGE_LIMIT: Duration = Duration::from_secs(20);
/// Debian's flags for a headless, offline, quiet Chromium.
const CHROMIUM_FLAGS: [&str; 9] = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1280,1100",
];

#[tokio::test]
async fn the_pages_and_their_assets_are_served_self_contained() {
    let app = spawn_app().await;
    for (path, kind) in [
        ("/ui/", "text/html"),
        ("/ui/sessions/0123456789abcdef0123456789abcdef", "text/html"),
        ("/ui/app.js", "text/javascript"),
        ("/ui/style.css", "text/css"),
    ] {
        let r = app.get(path).await;
        assert_eq!(r.status(), 200, "{path}");
        let headers = r.headers().clone();
        assert!(
            headers["content-type"].to_str().unwrap().starts_with(kind),
            "{path}: {headers:?}"
        );
        assert!(
            headers["content-security-policy"]
                .to_str()
                .unwrap()
                .contains("default-src 'none'"),
            "{path}"
        );
        let body = r.text().await.unwrap();
        // Nothing is loaded from elsewhere (the SVG namespace is a name, not a fetch).
        let without_namespace = body.replace("http://www.w3.org/2000/svg", "");
        assert!(
            !without_namespace.contains("http://") && !without_namespace.contains("https://"),
            "{path} refers to another origin"
        );
    }
    let page = app.get("/ui/").await.text().await.unwrap();
    assert!(page.contains(r#"src="/ui/app.js""#) && page.contains(r#"href="/ui/style.css""#));
}

/// A WebDriver server (chromedriver) on a free port, killed on drop.
struct Driver {
    child: Child,
    base: String,
    http: reqwest::Client,
    session: String,
    profile: TempDir,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn executable(env: &str, names: &[&str]) -> Option<PathBuf> {
    if let Some(path) = std::env::var_os(env) {
        return Some(PathBuf::from(path));
    }
    let dirs = std::env::var_os("PATH").unwrap_or_default();
    names.iter().find_map(|name| {
        std::env::split_paths(&dirs)
            .map(|d| d.join(name))
            .find(|p| p.is_file())
    })
}

impl Driver {
    /// chromedriver and a headless Chromium session, or why not.
    async fn start() -> Result<Self, String> {
        let chromium = executable("CHROMIUM", &["chromium", "chromium-browser"])
            .ok_or("no chromium on PATH (apt-get install chromium chromium-driver)")?;
        let chromedriver = executable("CHROMEDRIVER", &["chromedriver"])
            .ok_or("no chromedriver on PATH (apt-get install chromium-driver)")?;
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| e.to_string())?
            .port();
        let child = Command::new(&chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", chromedriver.display()))?;
        let profile = TempDir::new("chromium-profile");
        let mut driver = Self {
            child,
            base: format!("http://127.0.0.1:{port}"),
            http: reqwest::Client::new(),
            session: String::new(),
            profile,
        };
        let deadline = std::time::Instant::now() + PAGE_LIMIT;
        loop {
            let ready = driver
                .http
                .get(format!("{}/status", driver.base))
                .send()
                .await;
            if let Ok(r) = ready
                && let Ok(v) = r.json::<Value>().await
                && v["value"]["ready"] == true
            {
                break;
            }
            if std::time::Instant::now() > deadline {
                return Err("chromedriver did not become ready".into());
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        let mut args: Vec<String> = CHROMIUM_FLAGS.iter().map(|f| (*f).to_owned()).collect();
        args.push(format!("--user-data-dir={}", driver.profile.0.display()));
        let created = driver
            .call(
                reqwest::Method::POST,
                "/session",
                Some(json!({"capabilities": {"alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": {"binary": chromium, "args": args}
                }}})),
            )
            .await?;
        driver.session = created["sessionId"]
            .as_str()
            .ok_or_else(|| format!("no session id in {created}"))?
            .to_owned();
        Ok(driver)
    }

    /// One WebDriver command; its `value`.
    async fn call(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<Value>,
    ) -> Result<Value, String> {
        let mut request = self.http.request(method, format!("{}{path}", self.base));
        if let Some(body) = body {
            request = request.json(&body);
        }
        let r = request.send().await.map_err(|e| e.to_string())?;
        let status = r.status();
        let v: Value = r.json().await.map_err(|e| e.to_string())?;
        if !status.is_success() {
            return Err(format!("WebDriver {path}: {status} {v}"));
        }
        Ok(v["value"].clone())
    }

    async fn command(&self, method: reqwest::Method, what: &str, body: Option<Value>) -> Value {
        let path = format!("/session/{}/{what}", self.session);
        self.call(method, &path, body).await.unwrap()
    }

    async fn goto(&self, url: &str) {
        self.command(reqwest::Method::POST, "url", Some(json!({"url": url})))
            .await;
    }

    /// Run `script` (a function body) in the page; its return value.
    async fn run(&self, script: &str) -> Value {
        self.command(
            reqwest::Method::POST,
            "execute/sync",
            Some(json!({"script": script, "args": []})),
        )
        .await
    }

    /// Wait until `script` returns `true`; panics after [`PAGE_LIMIT`].
    async fn wait_for(&self, what: &str, script: &str) {
        let deadline = std::time::Instant::now() + PAGE_LIMIT;
        while self.run(script).await != Value::Bool(true) {
            assert!(
                std::time::Instant::now() < deadline,
                "the page never showed {what}"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// End the browser session.
    async fn close(&self) {
        let path = format!("/session/{}", self.session);
        self.call(reqwest::Method::DELETE, &path, None)
            .await
            .unwrap();
    }

    async fn screenshot(&self, path: &Path) {
        let b64 = self.command(reqwest::Method::GET, "screenshot", None).await;
        let png = base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().unwrap())
            .unwrap();
        assert!(png.starts_with(b"\x89PNG"), "a PNG");
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).unwrap();
        }
        std::fs::write(path, png).unwrap();
    }
}

/// chromedriver with Chromium, or `None` (after saying why) when there is
/// none and none is required.
async fn browser() -> Option<Driver> {
    let required = std::env::var("RSSI_LOCATOR_REQUIRE_BROWSER").is_ok_and(|v| v == "1");
    match Driver::start().await {
        Ok(driver) => Some(driver),
        Err(why) if !required => {
            eprintln!(
                "SKIPPED browser test: {why} (RSSI_LOCATOR_REQUIRE_BROWSER=1 makes this a failure)"
            );
            None
        }
        Err(why) => panic!("browser test required but Chromium is unusable: {why}"),
    }
}

#[tokio::test]
async fn the_live_page_shows_each_new_estimate_without_a_reload() {
    let Some(driver) = browser().await else {
        return;
    };
    let app = spawn_app().await;
    let mut req = SessionCreate::new("uav-live-page", -300.0, 250.0);
    req.seed = Some(11);
    let id = app.create_session(&req).await.id;

    // The list links to the session.
    driver.goto(&app.url("/ui/")).await;
    driver
        .wait_for(
            "the session in the list",
            &format!("return !!document.querySelector('tr[data-session=\"{id}\"] a');"),
        )
        .await;
    assert_eq!(
        driver
            .run("return document.getElementById('key-form').hidden;")
            .await,
        true,
        "a server without keys asks for none"
    );

    follow_four_legs(&driver, &app, &id).await;

    let artefact =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("target/browser-artefacts/live-page.png");
    driver.screenshot(&artefact).await;
    if let Some(extra) = std::env::var_os("RSSI_LOCATOR_SCREENSHOT") {
        driver.screenshot(Path::new(&extra)).await;
    }
    driver.close().await;
}

#[tokio::test]
async fn on_a_server_with_keys_the_page_asks_for_one_and_follows_with_it() {
    let Some(driver) = browser().await else {
        return;
    };
    let config = ServiceConfig::default();
    let store = Arc::new(MemoryStore::new());
    let state = AppState::with_keys(&config, store.clone(), store.clone(), true);
    // The page gets a read key; the test's own posts a write key of the same tenant.
    let (reader, record) = generate_key("ground", Role::Read, 1).unwrap();
    store.create_key(record).await.unwrap();
    let (writer, record) = generate_key("ground", Role::Write, 1).unwrap();
    store.create_key(record).await.unwrap();
    let app = spawn_app_with_state(config, state).await.with_key(&writer);
    let mut req = SessionCreate::new("uav-keyed-page", -300.0, 250.0);
    req.seed = Some(12);
    let id = app.create_session(&req).await.id;

    // Without a key the API refuses the page, which asks for one and shows no session.
    driver.goto(&app.url("/ui/")).await;
    driver
        .wait_for(
            "the key form after the API's 401",
            "return !document.getElementById('key-form').hidden \
             && document.getElementById('connection').textContent === 'API key needed';",
        )
        .await;
    assert_eq!(
        driver
            .run("return document.querySelectorAll('#sessions tbody tr').length;")
            .await,
        0,
        "nothing is listed without a key"
    );
    // A wrong key: still refused, the form stays.
    driver
        .run(
            "document.getElementById('api-key').value = 'rsl_not_a_key'; \
             document.getElementById('key-use').click(); return true;",
        )
        .await;
    tokio::time::sleep(Duration::from_millis(500)).await;
    driver
        .wait_for(
            "the key form again after a wrong key",
            "return document.readyState === 'complete' \
             && !document.getElementById('key-form').hidden;",
        )
        .await;
    // The read key, typed into the field: the list shows the session.
    driver
        .run(&format!(
            "document.getElementById('api-key').value = '{reader}'; \
             document.getElementById('key-use').click(); return true;"
        ))
        .await;
    driver
        .wait_for(
            "the session in the list, with the key",
            &format!(
                "return !!document.querySelector('tr[data-session=\"{id}\"] a') \
                      && document.getElementById('key-form').hidden \
                      && !document.getElementById('key-forget').hidden;"
            ),
        )
        .await;
    // The key stays with the tab: the session page follows the stream with it.
    follow_four_legs(&driver, &app, &id).await;
    driver.close().await;
}

/// Open session `id`'s live page and post legs until four are shown (or
/// the session stops): each new estimate appears, the number the API
/// answered, one table row per leg, without a reload.
async fn follow_four_legs(driver: &Driver, app: &TestApp, id: &str) {
    driver.goto(&app.url(&format!("/ui/sessions/{id}"))).await;
    driver
        .wait_for(
            "the stream connected and the first waypoint",
            "return document.getElementById('connection').textContent === 'live' \
             && !!document.getElementById('waypoint-marker');",
        )
        .await;
    // A mark that a reload would wipe out.
    driver
        .run("window.__sameDocument = 'still here'; return true;")
        .await;

    let mut total_samples = 0;
    for sequence in 1..=4u64 {
        let answer = post_next_leg(app, id, SOURCE).await;
        total_samples += answer["sample_count"].as_u64().unwrap();
        driver
            .wait_for(
                &format!("the estimate after leg {sequence}"),
                &format!(
                    "return document.getElementById('estimate').dataset.sequence === '{sequence}' \
                     && document.querySelectorAll('#samples circle').length === {total_samples};"
                ),
            )
            .await;
        let shown = driver
            .run(
                "const e = document.getElementById('estimate'); \
                 return [Number(e.dataset.xM), Number(e.dataset.yM), e.textContent, \
                         document.querySelectorAll('#legs tbody tr').length, window.__sameDocument];",
            )
            .await;
        let position = &answer["estimate"]["position"];
        assert_eq!(
            shown[0].as_f64(),
            position["x_m"].as_f64(),
            "x of leg {sequence}"
        );
        assert_eq!(
            shown[1].as_f64(),
            position["y_m"].as_f64(),
            "y of leg {sequence}"
        );
        let text = format!(
            "{:.1}, {:.1}",
            position["x_m"].as_f64().unwrap(),
            position["y_m"].as_f64().unwrap()
        );
        assert_eq!(shown[2], text.as_str());
        assert_eq!(shown[3], sequence, "one table row per leg");
        assert_eq!(shown[4], "still here", "the page was not reloaded");
        if answer["status"] != "active" {
            break;
        }
    }
    // The plot's furniture.
    let parts = driver
        .run(
            "return ['track', 'estimate-marker', 'ellipse-shape', 'scale-bar', 'north-arrow', 'waypoint-marker'] \
             .filter(id => !document.getElementById(id));",
        )
        .await;
    assert_eq!(parts, json!([]), "missing from the plot");
}
