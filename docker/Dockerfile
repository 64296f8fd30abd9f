# Runtime image of rssi-locator: one statically linked binary on an empty base.
#
# Nothing is pulled or downloaded: the binary is built on the host (glibc,
# statically linked) and is the whole build context. docker/build-image.sh
# does all of this:
#
#   RUSTFLAGS='-C target-feature=+crt-static' \
#     cargo build --release --target x86_64-unknown-linux-gnu --bin rssi-locator
#   mkdir -p target/docker-context
#   cp target/x86_64-unknown-linux-gnu/release/rssi-locator target/docker-context/
#   podman build --format docker -f docker/Dockerfile -t rssi-locator:latest target/docker-context
#
# (`--format docker` keeps the HEALTHCHECK, which the OCI format has no field for.)
FROM scratch

LABEL org.opencontainers.image.title="rssi-locator" \
      org.opencontainers.image.description="Localises radio interference sources from UAV RSSI samples over HTTP" \
      org.opencontainers.image.licenses="MIT OR Apache-2.0"

COPY rssi-locator /rssi-locator
# The data directory (the default SQLite database) belongs to the service
# user; the image's file system can stay read-only, /data is a volume.
COPY --chown=65532:65532 data /data

# No /etc/passwd in scratch: a numeric, unprivileged user.
USER 65532:65532

# 0.0.0.0: the published port must reach the server. Not a loopback address,
# so the server starts only with an API key in its store: create the first
# with `podman run --rm -v rssi-locator-data:/data rssi-locator:latest keys
# create --tenant ops --role admin` (README, Docker and podman), or set
# RSSI_LOCATOR_INSECURE_NO_AUTH=1 behind a proxy that authenticates.
ENV RSSI_LOCATOR_LISTEN=0.0.0.0:8080 \
    RSSI_LOCATOR_LOG_FORMAT=json \
    RSSI_LOCATOR_DATA_DIR=/data
EXPOSE 8080
# Sessions live in /data/rssi-locator.db (SQLite): mount a volume there to
# keep them across containers, or set RSSI_LOCATOR_DATABASE_URL (postgres://…, memory:).
VOLUME ["/data"]

# The binary handles SIGTERM itself (it is PID 1, which has no default
# signal actions): it stops accepting, finishes in-flight requests within
# RSSI_LOCATOR_SHUTDOWN_DRAIN_MS (8 s, inside the usual 10 s stop timeout)
# and exits 0.
STOPSIGNAL SIGTERM

# No curl in scratch: the binary checks itself. podman runs this check from a
# systemd timer; without systemd, run the container with
# `--health-interval disable` and ask with `podman healthcheck run` (README;
# podman 4.3 still logs harmless level=error lines about the timer).
HEALTHCHECK --interval=10s --timeout=3s --start-period=3s --retries=3 \
    CMD ["/rssi-locator", "healthcheck", "--url", "http://127.0.0.1:8080/healthz"]

ENTRYPOINT ["/rssi-locator"]
CMD ["serve"]
