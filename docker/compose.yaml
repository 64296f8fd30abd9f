# The service in a container. Build the image first (no registry is needed):
#
#   docker/build-image.sh                     # or CONTAINER_ENGINE=docker docker/build-image.sh
#   docker compose -f docker/compose.yaml run --rm rssi-locator keys create --tenant ops --role admin
#   docker compose -f docker/compose.yaml up -d   # or: podman-compose -f docker/compose.yaml …
#
# The server listens on 0.0.0.0 in the container, so it starts only with an
# API key in its store: the one-off `run` above writes the first one into the
# service's volume and prints it (send it as `Authorization: Bearer <key>`).
#
# `build:` rebuilds the image from target/docker-context, which
# docker/build-image.sh fills with the static binary.
name: rssi-locator

services:
  rssi-locator:
    image: rssi-locator:latest
    build:
      context: ../target/docker-context
      dockerfile: ../../docker/Dockerfile
    command: ["serve"]
    # RSSI_LOCATOR_PORT: the host port (CI sets its own).
    ports:
      - "127.0.0.1:${RSSI_LOCATOR_PORT:-8080}:8080"
    environment:
      RSSI_LOCATOR_LOG_FORMAT: json
      RSSI_LOCATOR_LOG: info
      RSSI_LOCATOR_SOLVE_TIMEOUT_MS: "10000"
      RSSI_LOCATOR_SHUTDOWN_DRAIN_MS: "8000"
      RSSI_LOCATOR_MAX_BODY_BYTES: "2097152"
    # The SQLite database (RSSI_LOCATOR_DATA_DIR=/data in the image) outlives the container.
    volumes:
      - rssi-locator-data:/data
    read_only: true
    cap_drop: [ALL]
    security_opt:
      - no-new-privileges:true
    ulimits:
      nofile: { soft: 1024, hard: 1024 }
      nproc: { soft: 1024, hard: 1024 }
    stop_signal: SIGTERM
    stop_grace_period: 10s
    healthcheck:
      test: ["CMD", "/rssi-locator", "healthcheck", "--url", "http://127.0.0.1:8080/healthz"]
      interval: 10s
      timeout: 3s
      start_period: 3s
      retries: 3
    restart: unless-stopped

volumes:
  rssi-locator-data:
