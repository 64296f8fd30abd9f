//! The real `rssi-locator serve` binary as a child process on a free loopback
//! port, its JSON log collected line by line so that a test can wait for what
//! the server says it did: shared by tests/api (cli.rs) and tests/storage
//! (included with `#[path]`).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

pub const BIN: &str = env!("CARGO_BIN_EXE_rssi-locator");

/// How long a server may take to log its address.
const START_LIMIT: Duration = Duration::from_secs(30);

/// The log lines a server wrote to stderr (those that are JSON), and whether
/// it has closed stderr (exited); `other` keeps the lines that are not JSON
/// (a panic, the error `main` exits with), for the message of a server that
/// exits early.
#[derive(Default)]
struct Log {
    lines: Mutex<(Vec<Value>, bool)>,
    grew: Condvar,
    other: Mutex<Vec<String>>,
}

/// Log lines a failed wait shows of what the server said last.
const LAST_LINES_SHOWN: usize = 8;

/// `rssi-locator serve`, killed on drop.
pub struct Server {
    pub child: Child,
    pub base: String,
    log: Arc<Log>,
}

impl Server {
    /// `rssi-locator serve --listen 127.0.0.1:0 --log-format json` with
    /// `args` appended and the environment changed by `configure`; returns
    /// once the server has logged the address it serves on.
    pub fn spawn(args: &[&str], configure: impl FnOnce(&mut Command)) -> Self {
        let mut command = Command::new(BIN);
        command
            .args(["serve", "--listen", "127.0.0.1:0", "--log-format", "json"])
            .args(args)
            .env_remove("RSSI_LOCATOR_LISTEN")
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        configure(&mut command);
        let mut child = command.spawn().unwrap();
        let stderr = child.stderr.take().unwrap();
        let log = Arc::new(Log::default());
        let writer = Arc::clone(&log);
        // Keep draining stderr so that the child never blocks on a full pipe.
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                match serde_json::from_str::<Value>(&line) {
                    Ok(entry) => {
                        writer.lines.lock().unwrap().0.push(entry);
                        writer.grew.notify_all();
                    }
                    Err(_) => writer.other.lock().unwrap().push(line),
                }
            }
            writer.lines.lock().unwrap().1 = true;
            writer.grew.notify_all();
        });
        let mut server = Self {
            child,
            base: String::new(),
            log,
        };
        let serving = server.wait_for_log("serve logs its address", START_LIMIT, |l| {
            l["message"] == "rssi-locator serving"
        });
        server.base = format!("http://{}", serving["listen"].as_str().unwrap());
        server
    }

    /// Block until the server has logged a line that `matches` (any line
    /// since it started); returns that line. Panics after `limit`, or when
    /// the server exits without logging it.
    pub fn wait_for_log(
        &self,
        what: &str,
        limit: Duration,
        matches: impl Fn(&Value) -> bool,
    ) -> Value {
        let deadline = Instant::now() + limit;
        let mut log = self.log.lines.lock().unwrap();
        loop {
            if let Some(line) = log.0.iter().find(|l| matches(l)) {
                return line.clone();
            }
            if log.1 {
                let shown = log.0.len().saturating_sub(LAST_LINES_SHOWN);
                let other = self.log.other.lock().unwrap();
                panic!(
                    "serve exited before this was logged: {what}; its last log lines: {:?}; \
                     its other output: {:?}",
                    &log.0[shown..],
                    &other[other.len().saturating_sub(LAST_LINES_SHOWN)..]
                );
            }
            let left = deadline.saturating_duration_since(Instant::now());
            assert!(!left.is_zero(), "not logged within {limit:?}: {what}");
            log = self.log.grew.wait_timeout(log, left).unwrap().0;
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
