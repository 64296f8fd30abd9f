#!/usr/bin/env bash
# The container checks of CI (run by .ci/run): the README's podman recipe,
# run as the README writes it (the block after `<!-- container: podman -->`;
# only the host port is CI's own; it creates the first API key, $KEY, in the
# volume the server then uses), then /healthz, a 401 without the key, one
# session with one leg and its retry, a restart, a clean stop, the image size
# against the README, and docker/compose.yaml under Debian's podman-compose
# (a key by `run --rm`, then the server).
#
# podman gets global flags of CI's own: storage in a fresh temporary
# directory (--root/--runroot), so that a machine where podman ran before with
# another storage driver cannot break the run ("database configuration
# mismatch"); vfs and runc, which work in an unprivileged sandbox; cgroupfs
# and file events, which need no systemd.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
command -v podman >/dev/null 2>&1 || need+=(podman)
command -v podman-compose >/dev/null 2>&1 || need+=(podman-compose)
command -v runc >/dev/null 2>&1 || need+=(runc)
command -v curl >/dev/null 2>&1 || need+=(curl)
command -v readelf >/dev/null 2>&1 || need+=(binutils)
if [ ${#need[@]} -gt 0 ]; then
    echo "installing ${need[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}" >/dev/null
fi

store="$(mktemp -d)"
tmp="$store/work"
mkdir -p "$tmp"
GLOBAL=(--root "$store/root" --runroot "$store/runroot" --runtime runc
        --storage-driver vfs --cgroup-manager cgroupfs --events-backend file)
# The README's `podman` and docker/build-image.sh's engine, with CI's global flags.
podman() { command podman "${GLOBAL[@]}" "$@"; }
export CONTAINER_ENGINE="podman ${GLOBAL[*]}"
name=rssi-locator
image=rssi-locator:latest
port="${RSSI_LOCATOR_CI_PORT:-18473}"
compose_port="${RSSI_LOCATOR_CI_COMPOSE_PORT:-18474}"
base="http://127.0.0.1:$port"
compose=(podman-compose --podman-args "${GLOBAL[*]}" -f docker/compose.yaml)
cleanup() {
    RSSI_LOCATOR_PORT="$compose_port" timeout 60 "${compose[@]}" down -v >/dev/null 2>&1 || true
    # -v: also anonymous volumes; the recipe's named one goes explicitly
    podman rm -f -v "$name" >/dev/null 2>&1 || true
    podman volume rm -f rssi-locator-data >/dev/null 2>&1 || true
    podman rmi -f "$image" >/dev/null 2>&1 || true
    # vfs layers are plain directories; podman's own files may be read-only.
    chmod -R u+w "$store" 2>/dev/null || true
    rm -rf "$store"
}
trap cleanup EXIT

# wait_for URL FILE [CURL ARGS…]: poll URL until it answers 2xx (30 s at
# most), body into FILE.
wait_for() {
    local url="$1" file="$2"
    shift 2
    for _ in $(seq 1 60); do
        if curl -fsS -m 2 "$@" -o "$file" "$url" 2>/dev/null; then return 0; fi
        sleep 0.5
    done
    echo "error: $url did not answer within 30 s" >&2
    return 1
}

# recipe NAME: the shell block after `<!-- container: NAME -->` in README.md.
recipe() {
    awk -v marker="<!-- container: $1 -->" '$0 == marker {found = 1; next}
        found && /^```sh/ {inside = 1; next}
        inside && /^```/ {exit}
        inside {print}' README.md
}

echo "-- the README's podman recipe (README.md, <!-- container: podman -->)"
run="$(recipe podman)"
[ -n "$run" ] || { echo "error: README.md has no podman recipe block" >&2; exit 1; }
grep -q '127.0.0.1:8080:8080' <<<"$run" || { echo "error: the recipe's port mapping changed; update this script" >&2; exit 1; }
run="${run//127.0.0.1:8080:8080/127.0.0.1:$port:8080}"
printf '%s\n' "$run"
# The recipe prints the image size in bytes, its one line of digits, and
# sets KEY (the API key the server requires: it listens on 0.0.0.0 in the
# container). Not in a pipeline, so that KEY stays set in this shell.
KEY=""
eval "$run" >"$tmp/recipe"
cat "$tmp/recipe"
[[ "$KEY" =~ ^rsl_[0-9a-f]{64}$ ]] || { echo "error: the recipe did not leave an API key in KEY" >&2; exit 1; }
auth=(-H "Authorization: Bearer $KEY")

user="$(podman image inspect -f '{{.Config.User}}' "$image")"
echo "image user: $user"
[ "$user" = "65532:65532" ] || { echo "error: the image must run as a non-root user" >&2; exit 1; }

echo "-- image size against the README"
size_b="$(grep -Ex '[0-9]+' "$tmp/recipe" | head -n 1)"
size_mb="$(awk -v b="$size_b" 'BEGIN { printf "%.1f", b / 1e6 }')"
echo "image size: $size_b bytes = $size_mb MB (podman image inspect -f '{{.Size}}')"
stated_mb="$(grep -oE 'The image is about [0-9.]+ MB' README.md | grep -oE '[0-9.]+' | head -n 1)"
[ -n "$stated_mb" ] || { echo "error: README.md states no image size ('The image is about N MB')" >&2; exit 1; }
awk -v m="$size_mb" -v s="$stated_mb" 'BEGIN { exit !(m >= 0.9 * s && m <= 1.1 * s) }' \
    || { echo "error: the README says $stated_mb MB, CI measured $size_mb MB" >&2; exit 1; }
echo "README's $stated_mb MB holds (within 10 %)"

echo "-- /healthz"
wait_for "$base/healthz" "$tmp/health"
cat "$tmp/health"; echo
grep -q '"status":"ok"' "$tmp/health"

echo "-- the README's health check (README.md, <!-- container: podman-health -->)"
health="$(recipe podman-health)"
[ -n "$health" ] || { echo "error: README.md has no podman-health block" >&2; exit 1; }
printf '%s\n' "$health"
eval "$health" 2>"$tmp/health-stderr" | tee "$tmp/health-out"
cat "$tmp/health-stderr" >&2
grep -qx healthy "$tmp/health-out" || { echo "error: the image HEALTHCHECK did not pass" >&2; exit 1; }
# The on-demand check itself logs no error (podman 4.3's level=error lines
# about the systemd timer come from run, restart and stop; README).
if grep -q 'level=error' "$tmp/health-stderr"; then
    echo "error: podman logged an error around the health check" >&2; exit 1
fi

echo "-- without the key: 401 (the server requires keys: it has one)"
code="$(curl -sS -o "$tmp/unauth" -w '%{http_code}' "$base/v1/sessions")"
[ "$code" = 401 ] || { echo "error: a request without the key answered $code: $(cat "$tmp/unauth")" >&2; exit 1; }
grep -q '"code":"unauthorized"' "$tmp/unauth"

echo "-- one session, one leg"
code="$(curl -sS -o "$tmp/session" -w '%{http_code}' "${auth[@]}" -H 'content-type: application/json' \
    -d '{"uav_id":"ci-uav","start":{"x_m":0,"y_m":0},"seed":7}' "$base/v1/sessions")"
[ "$code" = 201 ] || { echo "create answered $code: $(cat "$tmp/session")" >&2; exit 1; }
id="$(sed -E 's/^\{"id":"([0-9a-f]{32})".*/\1/' "$tmp/session")"
echo "session $id"
leg='{"sequence":1,"samples":[{"position":{"x_m":0.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-74.19},{"position":{"x_m":10.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-73.93},{"position":{"x_m":20.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-73.66},{"position":{"x_m":30.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-73.39},{"position":{"x_m":40.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-73.12},{"position":{"x_m":50.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-72.86},{"position":{"x_m":60.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-72.59},{"position":{"x_m":70.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-72.34},{"position":{"x_m":80.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-72.08},{"position":{"x_m":90.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-71.84},{"position":{"x_m":100.0,"y_m":0.0,"z_m":100.0},"rssi_dbm":-71.61}]}'
code="$(curl -sS -o "$tmp/leg" -w '%{http_code}' "${auth[@]}" -H 'content-type: application/json' \
    -d "$leg" "$base/v1/sessions/$id/legs")"
cat "$tmp/leg"; echo
[ "$code" = 201 ] || { echo "leg answered $code" >&2; exit 1; }
for field in '"sequence":1' '"status":"active"' '"leg_estimate":' '"estimate":' '"covariance":' '"error_ellipse":' '"next_waypoint":'; do
    grep -q "$field" "$tmp/leg" || { echo "error: $field missing in the leg answer" >&2; exit 1; }
done
# The retry is answered from the store (200), and the session counts one leg.
code="$(curl -sS -o /dev/null -w '%{http_code}' "${auth[@]}" -H 'content-type: application/json' -d "$leg" "$base/v1/sessions/$id/legs")"
[ "$code" = 200 ] || { echo "retry answered $code" >&2; exit 1; }
curl -fsS "${auth[@]}" -o "$tmp/after" "$base/v1/sessions/$id"
grep -q '"legs_ingested":1' "$tmp/after"
curl -fsS "${auth[@]}" -o "$tmp/metrics" "$base/metrics"
grep -q 'rssi_locator_legs_ingested_total{estimator="batch_ml"} 1' "$tmp/metrics"
echo "retry answered from the store; one leg counted"

echo "-- the session survives a restart of the container (SQLite in the /data volume)"
podman restart -t 10 "$name" >/dev/null
wait_for "$base/v1/sessions/$id" "$tmp/after" "${auth[@]}"
grep -q '"legs_ingested":1' "$tmp/after" || { echo "error: the session was lost by the restart: $(cat "$tmp/after")" >&2; exit 1; }
echo "session $id still has its leg after the restart"

echo "-- clean stop (podman stop -t 10 $name, as the README says)"
podman stop -t 10 "$name" >/dev/null
exit_code="$(podman inspect -f '{{.State.ExitCode}}' "$name")"
podman logs "$name" >"$tmp/logs" 2>&1
tail -n 3 "$tmp/logs"
[ "$exit_code" = 0 ] || { echo "error: the container exited with $exit_code on SIGTERM" >&2; exit 1; }
grep -q 'server stopped' "$tmp/logs"
echo "container stopped cleanly (exit 0)"
podman rm -v "$name" >/dev/null

echo "-- docker/compose.yaml under podman-compose (the image built above)"
export RSSI_LOCATOR_PORT="$compose_port"
# The first key, in the service's own volume. Docker Compose does it with a
# one-off `run` of the service (the README's command); podman-compose 1.0.3
# (Debian 12) cannot run this service (it consumes the health check's "CMD"
# twice and stops with "unknown healthcheck test type"), so, as the README
# says for podman-compose, the key is made by podman in the volume
# podman-compose names after the compose file's folder (docker_...).
compose_volume="docker_rssi-locator-data"
podman volume create "$compose_volume" >/dev/null
podman run --rm -v "$compose_volume:/data" --ulimit nofile=1024:1024 --ulimit nproc=1024:1024 \
    "$image" keys create --tenant ops --role admin >"$tmp/compose-key" 2>&1 \
    || { cat "$tmp/compose-key" >&2; exit 1; }
compose_key="$(grep -oE 'rsl_[0-9a-f]{64}' "$tmp/compose-key" | head -n 1)"
[ -n "$compose_key" ] || { echo "error: no key in the output of compose run:" >&2; cat "$tmp/compose-key" >&2; exit 1; }
timeout 120 "${compose[@]}" up -d
compose_base="http://127.0.0.1:$compose_port"
wait_for "$compose_base/healthz" "$tmp/compose-health"
code="$(curl -sS -o "$tmp/compose-session" -w '%{http_code}' -H "Authorization: Bearer $compose_key" -H 'content-type: application/json' \
    -d '{"uav_id":"ci-compose","start":{"x_m":0,"y_m":0},"seed":7}' "$compose_base/v1/sessions")"
[ "$code" = 201 ] || { echo "compose: create answered $code: $(cat "$tmp/compose-session")" >&2; exit 1; }
echo "compose: /healthz ok, session created"
timeout 60 "${compose[@]}" down -v
echo "compose: down"
