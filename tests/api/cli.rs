//! The `rssi-locator` binary itself: `serve` (with no flags but the port)
//! answers and exits 0 on SIGTERM, `fly` flies a whole session and prints
//! the final error, `healthcheck` exits 0/1, `openapi` prints the document.

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use crate::support::{BIN, COMMITTED_OPENAPI, Server, committed_openapi_json, spawn_app};

/// The data directory of this test process's servers (under the system temp dir).
fn data_dir() -> std::path::PathBuf {
    std::env::temp_dir().join(format!("rssi-locator-cli-{}", std::process::id()))
}

/// `rssi-locator serve` with no flags but the port: the default SQLite file
/// under the data directory.
fn start_server() -> Server {
    Server::spawn(&[], |command| {
        command
            .env_remove("RSSI_LOCATOR_DATABASE_URL")
            .env("RSSI_LOCATOR_DATA_DIR", data_dir());
    })
}

fn sigterm(child: &Child) {
    let status = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

fn wait_with_timeout(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return status;
        }
        assert!(
            Instant::now() < deadline,
            "the process did not exit in {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn serve_fly_and_a_clean_sigterm_exit() {
    let mut server = start_server();
    let base = server.base.clone();
    let health = Command::new(BIN)
        .args(["healthcheck", "--url", &format!("{base}/healthz")])
        .status()
        .unwrap();
    assert!(health.success());

    let fly = Command::new(BIN)
        .args([
            "fly",
            "--server",
            &base,
            "--seed",
            "2026",
            "--trial",
            "3",
            "--max-legs",
            "12",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&fly.stdout);
    assert!(
        fly.status.success(),
        "fly failed: {stdout}\n{}",
        String::from_utf8_lossy(&fly.stderr)
    );
    assert!(stdout.contains("leg  1: estimate"), "{stdout}");
    assert!(stdout.contains("final error"), "{stdout}");
    assert!(
        stdout.lines().filter(|l| l.starts_with("leg ")).count() <= 12,
        "{stdout}"
    );

    sigterm(&server.child);
    let status = wait_with_timeout(&mut server.child, Duration::from_secs(10));
    assert_eq!(status.code(), Some(0), "serve must exit 0 on SIGTERM");
    // With no database flag, the session went to the default SQLite file.
    assert!(data_dir().join("rssi-locator.db").is_file());
    let _ = std::fs::remove_dir_all(data_dir());

    // The server is gone: the health check and a flight fail with exit code 1.
    let health = Command::new(BIN)
        .args([
            "healthcheck",
            "--url",
            &format!("{base}/healthz"),
            "--timeout-ms",
            "500",
        ])
        .status()
        .unwrap();
    assert_eq!(health.code(), Some(1));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fly_exits_non_zero_on_an_http_failure() {
    let app = spawn_app().await;
    // The flight's UAV already flies a session: the create answers 409.
    let mut req = rssi_locator::wire::SessionCreate::new("busy-uav", 0.0, 0.0);
    req.seed = Some(1);
    app.create_session(&req).await;
    let base = app.base.clone();
    let output = tokio::task::spawn_blocking(move || {
        Command::new(BIN)
            .args(["fly", "--server", &base, "--uav-id", "busy-uav"])
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert_eq!(output.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("uav_has_active_session"), "{stderr}");
}

#[test]
fn openapi_prints_the_committed_document() {
    let out = Command::new(BIN).arg("openapi").output().unwrap();
    assert!(out.status.success());
    assert!(
        String::from_utf8(out.stdout).unwrap() == committed_openapi_json(),
        "`rssi-locator openapi` differs from {COMMITTED_OPENAPI}"
    );
}
