#!/usr/bin/env bash
# Build the static binary and the runtime image from it.
#
#   docker/build-image.sh                      # podman (the default), image rssi-locator:latest
#   CONTAINER_ENGINE=docker docker/build-image.sh
#   CONTAINER_ENGINE="podman --runtime runc --storage-driver=vfs" docker/build-image.sh
#
# Environment: CONTAINER_ENGINE (command, may carry global flags), IMAGE (tag).
set -euo pipefail
cd "$(dirname "$0")/.."

engine=${CONTAINER_ENGINE:-podman}
image=${IMAGE:-rssi-locator:latest}
target=x86_64-unknown-linux-gnu
binary=target/$target/release/rssi-locator
context=target/docker-context

echo "== static release binary ($target, crt-static)"
RUSTFLAGS='-C target-feature=+crt-static' cargo build --release --target "$target" --bin rssi-locator
# A dynamically linked binary names its program interpreter (ld-linux); a static one has none.
if readelf -l "$binary" | grep -q 'program interpreter'; then
    echo "error: $binary is dynamically linked; the scratch image cannot run it" >&2
    exit 1
fi

rm -rf "$context"
mkdir -p "$context/data"
cp "$binary" "$context/rssi-locator"
strip "$context/rssi-locator" 2>/dev/null || true

format=()
case "$engine" in
    *podman*) format=(--format docker --layers=false) ;;
esac
echo "== $engine build -t $image"
# shellcheck disable=SC2086 # $engine is a command with its flags
$engine build "${format[@]}" -f docker/Dockerfile -t "$image" "$context"
