#!/usr/bin/env bash
# The event stream's promises against a real PostgreSQL server (the ignored
# tests of tests/api/events.rs, module `postgres`): a stream opened
# mid-flight, a Last-Event-ID reconnect, and two servers on one database.
# Fails when a test fails, or when none ran (a renamed module must not pass
# silently).
set -euo pipefail
cd "$(dirname "$0")/.."
log="$(mktemp)"
trap 'rm -f "$log"' EXIT
.ci/with-postgres.sh cargo test --test api events::postgres -- --ignored 2>&1 | tee "$log"
grep -Eq '^test result: ok\. [1-9][0-9]* passed' "$log" || {
    echo "error: no PostgreSQL event-stream test ran" >&2
    exit 1
}
