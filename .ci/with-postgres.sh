#!/usr/bin/env bash
# Run a command against a throw-away PostgreSQL server on loopback:
#
#   .ci/with-postgres.sh cargo test --test storage -- --ignored
#
# Installs Debian's postgresql when initdb is missing, creates a cluster in a
# temporary directory owned by the postgres user, starts it on 127.0.0.1
# (port RSSI_LOCATOR_CI_PG_PORT, default 5433; socket in the directory),
# creates the database rssi_locator_test, runs the command with
# RSSI_LOCATOR_TEST_POSTGRES_URL set, then stops the server and removes the
# directory. Exits with the command's status. Needs root (apt, runuser).
set -euo pipefail
port="${RSSI_LOCATOR_CI_PG_PORT:-5433}"
if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
    echo "installing postgresql"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq postgresql >/dev/null
fi
pgbin="$(ls -d /usr/lib/postgresql/*/bin | sort -V | tail -n 1)"
pgdir="$(mktemp -d /tmp/rssi-locator-pg.XXXXXX)"
chown postgres:postgres "$pgdir"
as_pg() { runuser -u postgres -- "$@"; }
stop() {
    as_pg "$pgbin/pg_ctl" -D "$pgdir/data" -m fast -w stop >/dev/null 2>&1 || true
    rm -rf "$pgdir"
}
trap stop EXIT
as_pg "$pgbin/initdb" -D "$pgdir/data" -U postgres -A trust -E UTF8 >/dev/null
as_pg "$pgbin/pg_ctl" -D "$pgdir/data" -l "$pgdir/server.log" -w \
    -o "-k $pgdir -p $port -h 127.0.0.1 -c fsync=on -c max_connections=200" start >/dev/null
as_pg "$pgbin/createdb" -h 127.0.0.1 -p "$port" -U postgres rssi_locator_test
echo "PostgreSQL $("$pgbin/postgres" --version | awk '{print $3}') on 127.0.0.1:$port"
export RSSI_LOCATOR_TEST_POSTGRES_URL="postgres://postgres@127.0.0.1:$port/rssi_locator_test"
set +e
"$@"
status=$?
set -e
if [ "$status" -ne 0 ]; then
    echo "-- PostgreSQL server log (last 30 lines)"
    tail -n 30 "$pgdir/server.log" || true
fi
exit "$status"
