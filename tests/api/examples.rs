//! The README's examples, run as written against a fresh `rssi-locator serve`
//! (the real binary, default SQLite store in a temporary data directory), so
//! they cannot go stale: every shell block marked `<!-- example: NAME -->` runs
//! in one bash (`set -euo pipefail`: any failing `curl -f` fails the test), in
//! README order, and its output must equal the README's block marked
//! `<!-- output: NAME -->` (session ids, times and the server's address
//! aside; a line `…` stands for any number of lines). Then
//! `examples/curl-flight.sh` flies a whole session: every answer 2xx, the
//! session finished, the final estimate near the script's hidden source.
//!
//! Both need `curl` and `jq` (and bash, awk); without them the tests print
//! why and pass, unless `RSSI_LOCATOR_REQUIRE_EXAMPLES=1` (set by `.ci/run`,
//! which installs both), where a missing tool fails.
//!
//! `RSSI_LOCATOR_BLESS_README=1` rewrites the README's output blocks with what
//! this build printed (the way to regenerate them after a change).

use std::path::{Path, PathBuf};
use std::process::Command;

use crate::support::{BIN, Server, TempDir};

const README: &str = "README.md";
/// The address the README's examples use; replaced by the test server's.
const README_BASE: &str = "http://localhost:8080";
/// How the README runs the binary; replaced by the test build's path.
const README_CARGO_RUN: &str = "cargo run --release --";
const SCRIPT: &str = "examples/curl-flight.sh";
/// The elision line of an expected output.
const ELISION: &str = "…";

fn repo_path(relative: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(relative)
}

/// Whether an executable file `tool` is in a directory of `PATH`.
fn on_path(tool: &str) -> bool {
    std::env::var_os("PATH")
        .is_some_and(|path| std::env::split_paths(&path).any(|dir| dir.join(tool).is_file()))
}

/// `Some(reason)` when a tool the examples need is missing; panics instead
/// when CI requires the examples to run.
fn missing_tools() -> Option<String> {
    let missing: Vec<&str> = ["bash", "curl", "jq", "awk"]
        .into_iter()
        .filter(|tool| !on_path(tool))
        .collect();
    if missing.is_empty() {
        return None;
    }
    let reason = format!(
        "skipped: {} not found on PATH (the README's curl examples need them; `.ci/run` installs them)",
        missing.join(", ")
    );
    assert!(
        std::env::var("RSSI_LOCATOR_REQUIRE_EXAMPLES").as_deref() != Ok("1"),
        "RSSI_LOCATOR_REQUIRE_EXAMPLES=1 but {reason}"
    );
    Some(reason)
}

/// A server as the README starts it (`serve`, default store), on a free port.
fn start_server(data: &TempDir) -> Server {
    Server::spawn(&[], |command| {
        command
            .env_remove("RSSI_LOCATOR_DATABASE_URL")
            .env("RSSI_LOCATOR_DATA_DIR", &data.0);
    })
}

/// A fenced block of the README that follows a marker comment.
#[derive(Debug, Clone, PartialEq)]
struct Marked {
    kind: String,
    name: String,
    /// Line index of the first line inside the fence, and the lines.
    first_line: usize,
    lines: Vec<String>,
}

/// Every `<!-- KIND: NAME -->` marker followed (next line) by a fenced block.
fn marked_blocks(readme: &str) -> Vec<Marked> {
    let lines: Vec<&str> = readme.lines().collect();
    let mut blocks = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let Some(inner) = line
            .trim()
            .strip_prefix("<!--")
            .and_then(|l| l.strip_suffix("-->"))
        else {
            continue;
        };
        let Some((kind, name)) = inner.trim().split_once(':') else {
            continue;
        };
        let kind = kind.trim();
        if kind != "example" && kind != "output" {
            continue;
        }
        assert!(
            lines.get(i + 1).is_some_and(|l| l.starts_with("```")),
            "README line {}: a marker must be followed by a fenced block",
            i + 1
        );
        let body: Vec<String> = lines[i + 2..]
            .iter()
            .take_while(|l| !l.starts_with("```"))
            .map(|l| l.to_string())
            .collect();
        blocks.push(Marked {
            kind: kind.to_owned(),
            name: name.trim().to_owned(),
            first_line: i + 2,
            lines: body,
        });
    }
    blocks
}

/// Session ids, times and the address replaced by placeholders.
fn normalise(line: &str, base: &str) -> String {
    let line = line.replace(base, README_BASE);
    let chars: Vec<char> = line.chars().collect();
    let mut out = String::new();
    let mut i = 0;
    while i < chars.len() {
        let run = chars[i..]
            .iter()
            .take_while(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())
            .count();
        let starts_word = i == 0 || !chars[i - 1].is_ascii_alphanumeric();
        if starts_word && run == 32 {
            out.push_str("<id>");
            i += run;
            continue;
        }
        // 2026-12-15T20:29:48.565Z
        let time: String = chars[i..].iter().take(24).collect();
        if time.len() == 24
            && time.as_bytes()[10] == b'T'
            && time.ends_with('Z')
            && time[..4].bytes().all(|b| b.is_ascii_digit())
        {
            out.push_str("<time>");
            i += 24;
            continue;
        }
        out.push(chars[i]);
        i += 1;
    }
    out
}

/// Whether `actual` matches `expected`, where an [`ELISION`] line of
/// `expected` matches any number of lines.
fn matches(expected: &[String], actual: &[String]) -> bool {
    match expected.split_first() {
        None => actual.is_empty(),
        Some((first, rest)) if first.trim() == ELISION => {
            (0..=actual.len()).any(|skip| matches(rest, &actual[skip..]))
        }
        Some((first, rest)) => actual.first() == Some(first) && matches(rest, &actual[1..]),
    }
}

/// The README's examples as one bash script, each preceded by a line that
/// names it, with the README's address and `cargo run` replaced.
fn script_of(examples: &[&Marked], base: &str) -> String {
    let mut script = String::from("set -euo pipefail\n");
    for example in examples {
        script.push_str(&format!("echo '@@example {}'\n", example.name));
        for line in &example.lines {
            let line = line
                .replace(README_BASE, base)
                .replace(README_CARGO_RUN, BIN)
                .replace(SCRIPT, &repo_path(SCRIPT).display().to_string());
            script.push_str(&line);
            script.push('\n');
        }
    }
    script
}

/// What each example printed, by name.
fn outputs_by_name(stdout: &str) -> Vec<(String, Vec<String>)> {
    let mut outputs: Vec<(String, Vec<String>)> = Vec::new();
    for line in stdout.lines() {
        if let Some(name) = line.strip_prefix("@@example ") {
            outputs.push((name.to_owned(), Vec::new()));
        } else if let Some(last) = outputs.last_mut() {
            last.1.push(line.to_owned());
        }
    }
    outputs
}

#[test]
fn the_readme_examples_print_what_the_readme_shows() {
    if let Some(reason) = missing_tools() {
        println!("{reason}");
        return;
    }
    let readme = std::fs::read_to_string(repo_path(README)).unwrap();
    let blocks = marked_blocks(&readme);
    let examples: Vec<&Marked> = blocks.iter().filter(|b| b.kind == "example").collect();
    let expected: Vec<&Marked> = blocks.iter().filter(|b| b.kind == "output").collect();
    // The first screen's session, its reference continuation and the scripted flight at least.
    for name in ["first-session", "leg-answer", "curl-flight"] {
        assert!(
            examples.iter().any(|e| e.name == name),
            "README has no <!-- example: {name} --> block"
        );
    }
    for output in &expected {
        assert!(
            examples.iter().any(|e| e.name == output.name),
            "README output {} has no example",
            output.name
        );
    }

    let data = TempDir::new("readme");
    let server = start_server(&data);
    let work = TempDir::new("readme-work");
    let run = Command::new("bash")
        .current_dir(&work.0)
        .args(["-c", &script_of(&examples, &server.base)])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(
        run.status.success(),
        "the README's examples failed ({}):\n{stdout}\n{stderr}",
        run.status
    );
    let outputs = outputs_by_name(&stdout);
    assert_eq!(
        outputs.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>(),
        examples.iter().map(|e| e.name.as_str()).collect::<Vec<_>>(),
        "every example ran"
    );

    let bless = std::env::var("RSSI_LOCATOR_BLESS_README").as_deref() == Ok("1");
    let mut readme_lines: Vec<String> = readme.lines().map(str::to_owned).collect();
    let mut stale = Vec::new();
    // Bottom up, so that a rewritten block does not shift the later ones.
    for output in expected.iter().rev() {
        let printed: Vec<String> = outputs
            .iter()
            .find(|(n, _)| *n == output.name)
            .map(|(_, lines)| lines.iter().map(|l| normalise(l, &server.base)).collect())
            .unwrap_or_default();
        let shown: Vec<String> = output
            .lines
            .iter()
            .map(|l| normalise(l, &server.base))
            .collect();
        if matches(&shown, &printed) {
            continue;
        }
        stale.push(format!(
            "README output `{}` (line {}) is stale; this build printed:\n{}",
            output.name,
            output.first_line + 1,
            printed.join("\n")
        ));
        if bless {
            let raw: Vec<String> = outputs
                .iter()
                .find(|(n, _)| *n == output.name)
                .map(|(_, lines)| {
                    lines
                        .iter()
                        .map(|l| l.replace(&server.base, README_BASE))
                        .collect()
                })
                .unwrap_or_default();
            let end = output.first_line + output.lines.len();
            readme_lines.splice(output.first_line..end, raw);
        }
    }
    if bless && !stale.is_empty() {
        std::fs::write(repo_path(README), readme_lines.join("\n") + "\n").unwrap();
        println!("rewrote {} README output block(s)", stale.len());
        return;
    }
    assert!(
        stale.is_empty(),
        "{}\n(RSSI_LOCATOR_BLESS_README=1 rewrites them)",
        stale.join("\n\n")
    );
}

#[test]
fn the_curl_flight_script_flies_a_whole_session() {
    if let Some(reason) = missing_tools() {
        println!("{reason}");
        return;
    }
    let data = TempDir::new("curl-flight");
    let server = start_server(&data);
    let (source_x_m, source_y_m) = (-210.0, 340.0);
    let max_legs = 30;
    let run = Command::new("bash")
        .arg(repo_path(SCRIPT))
        .args([
            server.base.as_str(),
            &source_x_m.to_string(),
            &source_y_m.to_string(),
        ])
        .env("START_X_M", "250")
        .env("START_Y_M", "-150")
        .env("MAX_LEGS", max_legs.to_string())
        .env("SEED", "7")
        .env("UAV_ID", "curl-flight-test")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{SCRIPT} failed:\n{stdout}\n{stderr}");
    let lines: Vec<&str> = stdout.lines().collect();
    assert!(
        lines[0].starts_with("session ") && lines[0].contains("HTTP 201, status active"),
        "{stdout}"
    );
    let legs: Vec<&str> = lines
        .iter()
        .copied()
        .filter(|l| l.starts_with("leg "))
        .collect();
    assert!(!legs.is_empty() && legs.len() <= max_legs, "{stdout}");
    for (i, leg) in legs.iter().enumerate() {
        assert!(
            leg.starts_with(&format!("leg {}: HTTP 201, status ", i + 1)),
            "answer {} was not a created leg: {leg}",
            i + 1
        );
    }
    // Every leg but the last leaves the session active; the last one ends it.
    let (last, before) = legs.split_last().unwrap();
    assert!(
        before.iter().all(|l| l.contains("status active,")),
        "{stdout}"
    );
    assert!(
        last.contains("status converged,") || last.contains("status terminated,"),
        "the flight ended with the session still active: {last}"
    );
    let summary = lines.last().unwrap();
    assert!(
        summary.ends_with(&format!("after {} legs", legs.len())),
        "{summary}"
    );

    // The script's numbers agree with the server's record of the session.
    let id = lines[0]
        .strip_prefix("session ")
        .and_then(|l| l.split(':').next())
        .unwrap();
    let got = Command::new("curl")
        .args(["-fsS", &format!("{}/v1/sessions/{id}", server.base)])
        .output()
        .unwrap();
    assert!(got.status.success());
    let session: serde_json::Value = serde_json::from_slice(&got.stdout).unwrap();
    assert_eq!(session["legs_ingested"], legs.len());
    let position = &session["estimate"]["position"];
    let error_m = (position["x_m"].as_f64().unwrap() - source_x_m)
        .hypot(position["y_m"].as_f64().unwrap() - source_y_m);
    // At σ = 2 dB the batch estimator ends within 20 m of the source in 100 %
    // of the README's 100 closed-loop flights; the script's world is that model.
    assert!(error_m < 20.0, "final error {error_m} m: {stdout}");
    let printed_error = last
        .split("error ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .unwrap();
    let printed_error: f64 = printed_error.parse().unwrap();
    assert!(
        (printed_error - error_m).abs() <= 0.05 + 1e-9,
        "{printed_error} printed, {error_m} m"
    );
}
