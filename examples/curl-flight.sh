#!/usr/bin/env bash
# Fly a whole simulated session against a running rssi-locator with curl and
# jq only: create a session, then, leg after leg, "fly" from the current
# position to the answer's next_waypoint, sample the RSSI every 10 m along the
# way, post the samples, and print each answer's HTTP and session status,
# until the session is no longer active (converged or terminated) or
# MAX_LEGS legs were posted.
#
#   examples/curl-flight.sh [SERVER_URL [SOURCE_X_M SOURCE_Y_M]]
#   examples/curl-flight.sh http://localhost:8080 120 -80
#
# The RSSI is made up here, for a hidden source at (SOURCE_X_M, SOURCE_Y_M)
# on the ground that only this script knows, with the log-distance model the
# server assumes (docs/METHOD.md §1): RSSI = P − κ·log10(d) + noise, with the
# simulator's default world, P = −10.18 dBm (EIRP 30 dBm at 2.45 GHz) and
# κ = 22.30 dB per decade at 100 m altitude, and Gaussian shadowing of σ
# SIGMA_DB from a seeded generator (Park–Miller and Box–Muller in awk), so a
# flight repeats exactly. A real UAV posts what its receiver measured instead.
#
# Environment (all optional): START_X_M, START_Y_M (start, m; default −300,
# 250), SIGMA_DB (default 2), MAX_LEGS (default 30), SEED (default 1; the
# session's seed and the noise's), UAV_ID (default curl-flight-<pid>),
# SPACING_M (default 10). Exit status: 0 when every answer was 2xx, else 1.
set -euo pipefail

server=${1:-http://localhost:8080}
source_x_m=${2:-120}
source_y_m=${3:--80}
start_x_m=${START_X_M:--300}
start_y_m=${START_Y_M:-250}
sigma_db=${SIGMA_DB:-2}
max_legs=${MAX_LEGS:-30}
seed=${SEED:-1}
uav_id=${UAV_ID:-curl-flight-$$}
spacing_m=${SPACING_M:-10}
# The simulator's default world (src/simulation/world.rs, rssi-core channel.rs).
p_dbm=-10.18
kappa_db=22.30

for tool in curl jq awk; do
    command -v "$tool" >/dev/null || { echo "curl-flight: needs $tool" >&2; exit 1; }
done

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# post URL BODY_FILE: POST a JSON body; the answer goes to $tmp/answer, the
# HTTP status to $code; any non-2xx status ends the flight.
post() {
    code=$(curl -sS -o "$tmp/answer" -w '%{http_code}' -X POST "$1" \
        -H 'content-type: application/json' --data-binary @"$2")
    case "$code" in
        2??) ;;
        *) echo "curl-flight: POST $1 answered HTTP $code:" >&2
           cat "$tmp/answer" >&2; echo >&2
           exit 1 ;;
    esac
}

jq -n --arg uav "$uav_id" --argjson x "$start_x_m" --argjson y "$start_y_m" \
    --argjson sigma "$sigma_db" --argjson seed "$seed" --argjson legs "$max_legs" \
    '{uav_id: $uav, start: {x_m: $x, y_m: $y}, seed: $seed,
      channel: {shadowing_sigma_db: $sigma}, termination: {max_legs: $legs}}' >"$tmp/create"
post "$server/v1/sessions" "$tmp/create"
id=$(jq -r .id "$tmp/answer")
echo "session $id: HTTP $code, status $(jq -r .status "$tmp/answer"), hidden source ($source_x_m, $source_y_m) m"

# The UAV's position: where the last leg ended (the start, at flight altitude, first).
read -r x y z < <(jq -r '.start | "\(.x_m) \(.y_m) \(.z_m)"' "$tmp/answer")
status=$(jq -r .status "$tmp/answer")
sequence=1
while [ "$status" = active ] && [ "$sequence" -le "$max_legs" ]; do
    read -r wx wy wz < <(jq -r '.next_waypoint | "\(.x_m) \(.y_m) \(.z_m)"' "$tmp/answer")
    # Samples every spacing_m from (x, y, z) to the waypoint, both ends included.
    awk -v seq="$sequence" -v x0="$x" -v y0="$y" -v z0="$z" -v x1="$wx" -v y1="$wy" -v z1="$wz" \
        -v sx="$source_x_m" -v sy="$source_y_m" -v p="$p_dbm" -v kappa="$kappa_db" \
        -v sigma="$sigma_db" -v seed="$seed" -v spacing="$spacing_m" '
        function uniform() { state = (16807 * state) % 2147483647; return state / 2147483647 }
        function gauss() { return sqrt(-2 * log(uniform())) * cos(6.283185307179586 * uniform()) }
        BEGIN {
            state = (seed * 7919 + seq * 104729) % 2147483646 + 1
            length_m = sqrt((x1 - x0) ^ 2 + (y1 - y0) ^ 2 + (z1 - z0) ^ 2)
            n = int(length_m / spacing + 0.5); if (n < 1) n = 1
            printf "{\"sequence\": %d, \"samples\": [", seq
            for (k = 0; k <= n; k++) {
                t = k / n
                px = x0 + t * (x1 - x0); py = y0 + t * (y1 - y0); pz = z0 + t * (z1 - z0)
                d = sqrt((px - sx) ^ 2 + (py - sy) ^ 2 + pz ^ 2)
                rssi = p - kappa * log(d) / log(10) + sigma * gauss()
                printf "%s{\"position\": {\"x_m\": %.3f, \"y_m\": %.3f, \"z_m\": %.3f}, \"rssi_dbm\": %.2f}",
                    (k ? ", " : ""), px, py, pz, rssi
            }
            print "]}"
        }' >"$tmp/leg"
    post "$server/v1/sessions/$id/legs" "$tmp/leg"
    status=$(jq -r .status "$tmp/answer")
    jq -r --arg code "$code" --argjson sx "$source_x_m" --argjson sy "$source_y_m" '
        def f1: (. * 10 | round) / 10 | tostring | if test("[.]") then . else . + ".0" end;
        .estimate as $e
        | "leg \(.sequence): HTTP \($code), status \(.status), estimate (\($e.position.x_m | f1), \($e.position.y_m | f1)) m, "
          + "error \((($e.position.x_m - $sx) * ($e.position.x_m - $sx) + ($e.position.y_m - $sy) * ($e.position.y_m - $sy)) | sqrt | f1) m, "
          + "95% semi-major \(if $e.error_ellipse then "\($e.error_ellipse.semi_major_m | f1) m" else "-" end)"
          + (if .stop_reason then ", \(.stop_reason.description)" else "" end)' "$tmp/answer"
    x=$wx; y=$wy; z=$wz
    sequence=$((sequence + 1))
done
echo "session $id: $status after $((sequence - 1)) legs"
