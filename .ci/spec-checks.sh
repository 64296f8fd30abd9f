#!/usr/bin/env bash
# Spec gates (issue 12, items 5 and 6), against live servers started here:
# 1. schemathesis (pinned), every check, all phases including stateful, a
#    bounded example count, against a server that requires API keys and
#    one that runs without (the one-command start); any finding fails;
# 2. openapi-python-client (pinned) generates a client from
#    openapi/openapi.json with no warning, and .ci/spec_client_flight.py
#    drives one whole session with it.
# Uses the binary the earlier `cargo test` built (release if present).
# SPEC_MAX_EXAMPLES (and SPEC_OPEN_MAX_EXAMPLES for the server without
# keys) raise the example counts for a longer run by hand, and SPEC_SEED
# draws other examples than CI's fixed seed.
set -euo pipefail
cd "$(dirname "$0")/.."

SCHEMATHESIS_VERSION=4.32.5
OPENAPI_PYTHON_CLIENT_VERSION=0.29.1
# Examples per operation and phase: 40 took 236 s on the (loaded) 2-core VM.
MAX_EXAMPLES="${SPEC_MAX_EXAMPLES:-40}"
# The same for the run against a server without keys (shorter: the same
# operations, only the authentication differs).
OPEN_MAX_EXAMPLES="${SPEC_OPEN_MAX_EXAMPLES:-20}"
# Fixed, so that a finding can be replayed (SPEC_SEED for another draw).
SEED="${SPEC_SEED:-20261217}"

work="$(mktemp -d)"
server_pids=()
cleanup() {
    for pid in "${server_pids[@]}"; do kill "$pid" 2>/dev/null || true; wait "$pid" 2>/dev/null || true; done
    rm -rf "$work"
    if [ -n "${store_dir:-}" ] && [ "$store_dir" != "$work" ]; then rm -rf "$store_dir"; fi
}
trap cleanup EXIT

if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1; then
    echo "installing python3-venv"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3 python3-venv >/dev/null
fi
python3 -m venv "$work/venv"
"$work/venv/bin/pip" install -q --disable-pip-version-check \
    "schemathesis==$SCHEMATHESIS_VERSION" "openapi-python-client==$OPENAPI_PYTHON_CLIENT_VERSION"

bin=target/release/rssi-locator
[ -x "$bin" ] || bin=target/debug/rssi-locator
[ -x "$bin" ] || { cargo build --bin rssi-locator; bin=target/debug/rssi-locator; }

# A server that requires API keys (issue 12), as a deployed one does: an
# `admin` key (it may read /metrics too) made by `keys create` in a SQLite
# store of its own (in /dev/shm when there is one: the fuzzer writes often),
# which the fuzzer and the generated client send as `Authorization: Bearer`.
# schemathesis' `ignored_auth` check (in `--checks all`) also sends requests
# without the key and requires 401 from every operation that declares the
# scheme. No per-tenant rate limit (`--rate-limit-per-s 0`): the fuzzer may
# pass the default 100 requests/s, and a 429 of valid data would be a finding
# of the limit, not of the API (tests/api/auth.rs checks the limit).
store_dir="$work"
[ -d /dev/shm ] && [ -w /dev/shm ] && store_dir="$(mktemp -d -p /dev/shm)"

# start_server LOG ARGS...: `serve ARGS` on a free loopback port, logging
# JSON to LOG; sets $base once it serves and adds its pid to $server_pids.
start_server() {
    local log="$1"; shift
    "$bin" serve --listen 127.0.0.1:0 "$@" --rate-limit-per-s 0 --log-format json 2>"$log" &
    server_pids+=("$!")
    base=""
    for _ in $(seq 1 100); do
        base="$(python3 -c 'import json,sys
for line in open(sys.argv[1]):
    try: e = json.loads(line)
    except ValueError: continue
    if e.get("message") == "rssi-locator serving": print("http://" + e["listen"]); break' "$log")"
        [ -n "$base" ] && return 0
        sleep 0.1
    done
    echo "error: the server did not start" >&2; cat "$log" >&2; exit 1
}

# fuzz NAME SPEC LOG EXAMPLES ARGS...: schemathesis of SPEC against $base with ARGS, then
# the server's answers per route from LOG; fails on a finding or a 5xx.
# One operation is excluded, a known gap, not a pass: session_events, the
# event stream of an active session, never ends, so each generated request
# would hold a worker until its timeout (tests/api/events.rs checks the
# stream, its ids and its errors).
# One worker: a CI run with two failed with a SystemError ("AST constructor
# recursion depth mismatch") raised inside CPython 3.11's ast.parse, which
# hypothesis called while both worker threads built strategies; that is an
# error of the tool, not a finding, and one worker does not parse from two
# threads at once.
fuzz() {
    local name="$1" spec="$2" log="$3" examples="$4"; shift 4
    local rc=0
    echo "== schemathesis $SCHEMATHESIS_VERSION ($name): all checks, all phases, $examples examples"
    "$work/venv/bin/schemathesis" --config-file .ci/schemathesis.toml run "$spec" \
        --url "$base" "$@" --phases examples,coverage,fuzzing,stateful \
        --max-examples "$examples" --seed "$SEED" --workers 1 \
        --suppress-health-check all --no-color \
        --exclude-operation-id session_events || rc=$?
    python3 - "$log" "$name" <<'PY'
import collections, json, sys
statuses = collections.Counter()
per_route = collections.defaultdict(collections.Counter)
for line in open(sys.argv[1]):
    try:
        entry = json.loads(line)
    except ValueError:
        continue
    if entry.get("message") == "request":
        statuses[entry.get("http.status", 0) // 100] += 1
        if entry.get("http.status") == 401:
            statuses["401"] += 1
        span = entry.get("span", {})
        route = f'{span.get("http.method", "?")} {span.get("http.route", "?")}'
        per_route[route][entry.get("http.status", 0)] += 1
# Per route: requests, 2xx and the commonest statuses (routes the fuzzer
# only probed with undeclared methods, all 405, summed on one line).
probed = 0
for route, counts in sorted(per_route.items()):
    total_route = sum(counts.values())
    if set(counts) == {405}:
        probed += total_route
        continue
    ok = sum(v for k, v in counts.items() if 200 <= k < 300)
    top = ", ".join(f"{k}: {v}" for k, v in counts.most_common(4))
    print(f"  {route}: {total_route} requests, {ok} 2xx ({top})")
print(f"  undeclared methods: {probed} requests, all 405")
total = sum(v for k, v in statuses.items() if k != "401")
share = statuses[2] / total if total else 0.0
print(f"schemathesis ({sys.argv[2]}): {total} requests served: {statuses[2]} 2xx ({share:.1%}), "
      f"{statuses[4]} 4xx ({statuses['401']} of them 401), {statuses[5]} 5xx")
if statuses[5]:
    sys.exit("error: the server answered 5xx")
PY
    if [ "$rc" -ne 0 ]; then
        echo "error: schemathesis ($name) reported findings (exit $rc)" >&2
        exit 1
    fi
}

# 1. With keys, as a deployed server runs: an `admin` key (it may read
# /metrics too) made by `keys create` in a SQLite store of its own (in
# /dev/shm when there is one: the fuzzer writes often), which the fuzzer
# and the generated client send as `Authorization: Bearer`. schemathesis'
# `ignored_auth` check (in `--checks all`) also sends requests without the
# key and requires 401 from every operation that declares the scheme. No
# per-tenant rate limit (`--rate-limit-per-s 0`): the fuzzer may pass the
# default 100 requests/s, and a 429 of valid data would be a finding of the
# limit, not of the API (tests/api/auth.rs checks the limit).
db="sqlite://$store_dir/spec.db"
key="$("$bin" keys create --tenant spec-checks --role admin --database-url "$db" 2>"$work/keys.log")" || {
    cat "$work/keys.log" >&2; exit 1; }
start_server "$work/server.log" --database-url "$db"
keyed_base="$base"
echo "server with keys at $keyed_base"
fuzz "with keys" openapi/openapi.json "$work/server.log" "$MAX_EXAMPLES" \
    --header "Authorization: Bearer $key" --checks all

# 2. Without keys, as the README's one-command start runs (open, on
# loopback only), against the document as it holds for such a server: the
# same without its security requirements (an open server rightly answers
# without the `Authorization` header the document otherwise requires).
python3 - openapi/openapi.json "$work/openapi-open.json" <<'PY'
import json, sys
doc = json.load(open(sys.argv[1]))
doc.pop("security", None)
doc.get("components", {}).pop("securitySchemes", None)
for path in doc["paths"].values():
    for operation in path.values():
        if isinstance(operation, dict):
            operation.pop("security", None)
json.dump(doc, open(sys.argv[2], "w"))
PY
start_server "$work/open.log" --database-url "sqlite://$store_dir/open.db"
echo "server without keys at $base"
fuzz "without keys" "$work/openapi-open.json" "$work/open.log" "$OPEN_MAX_EXAMPLES" --checks all
base="$keyed_base"

echo "== openapi-python-client $OPENAPI_PYTHON_CLIENT_VERSION: generate with no warning"
# The generator knows no OpenMetrics media type (GET /metrics, a text
# format): it is told to read it as the text it is, instead of warning and
# dropping the answer.
cat >"$work/opc.yaml" <<'YAML'
post_hooks: []
content_type_overrides:
  "application/openmetrics-text; version=1.0.0; charset=utf-8": text/plain
YAML
(cd "$work" && "$work/venv/bin/openapi-python-client" generate \
    --path "$OLDPWD/openapi/openapi.json" --meta none --config "$work/opc.yaml" >"$work/generate.log" 2>&1) || {
    cat "$work/generate.log" >&2; exit 1; }
cat "$work/generate.log"
if grep -qiE 'warning|error|could not|cannot|unable' "$work/generate.log"; then
    echo "error: openapi-python-client reported problems" >&2
    exit 1
fi

echo "== one whole session through the generated client"
PYTHONPATH="$work" "$work/venv/bin/python" .ci/spec_client_flight.py "$base" "$key"
echo "== spec checks passed"
