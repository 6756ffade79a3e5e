# The full SITL in containers (docs/docker.md):
#   docker compose up                    simulator + autopilot, real time, the hover scenario, until stopped
#   docker compose run --rm gcs watch    the zenoh ground station in a container (profile "gcs")
#   vtav gcs watch --connect tcp/127.0.0.1:7447    ... or on the host
#   docker compose down                  stops everything (parameters and logs stay in the volume "vtav-data")
# Works with docker-compose 1.29 (Debian 12) and `docker compose` v2: the Compose Specification format (no
# "version:" key; 1.27+ read it), whose profiles, init and depends_on conditions 1.29 knows.
# Several vehicles: docker-compose.multi.yml. The offline build: docker-compose.offline.yml.

x-vtav-image: &vtav-image
  image: ${VTAV_IMAGE:-vtav-sitl:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${VTAV_BASE_IMAGE:-python:3.11-slim}
  init: true                 # tini as PID 1: SIGTERM reaches the process, zombies are reaped
  stop_grace_period: 10s     # both processes stop in well under a second on SIGTERM
  volumes:
    - vtav-data:/data        # params.json and logs/, kept across restarts and `down`

x-vtav-env: &vtav-env
  VTAV_SCENARIO: ${VTAV_SCENARIO:-hover}
  VTAV_INSTANCE: "0"
  VTAV_LOGS: ${VTAV_LOGS:-on}

services:
  simulator:
    <<: *vtav-image
    command: ["simulator"]
    environment:
      <<: *vtav-env
      VTAV_SIM_ARGS: ${VTAV_SIM_ARGS:-}
    restart: unless-stopped
    cpu_shares: 4096           # the vehicle first: a busy host or a GCS container must not starve the 1 kHz loop
    healthcheck:
      test: ["CMD", "vtav-entrypoint", "healthcheck", "simulator"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 30s

  autopilot:
    <<: *vtav-image
    command: ["autopilot"]
    environment:
      <<: *vtav-env
      VTAV_VEHICLE_ID: ${VTAV_VEHICLE_ID:-v0}
      VTAV_SIM_HOST: simulator
      # MAVLink to QGroundControl: udpout:$VTAV_GCS_HOST:14550, by default this machine (host.docker.internal,
      # below); VTAV_GCS_LINK=udpout:HOST:PORT replaces the whole link, VTAV_GCS_LINK=off disables it
      VTAV_GCS_HOST: ${VTAV_GCS_HOST:-host.docker.internal}
      VTAV_GCS_LINK: ${VTAV_GCS_LINK:-}
      VTAV_PARAMS: ${VTAV_PARAMS:-}
      VTAV_AUTOPILOT_ARGS: ${VTAV_AUTOPILOT_ARGS:-}
    extra_hosts:
      - "host.docker.internal:host-gateway"   # the host's address (Docker 20.10+), for the MAVLink GCS link
    ports:
      # zenoh, for a GCS on the host: only this machine by default; VTAV_ZENOH_BIND=0.0.0.0 opens it to the LAN
      - "${VTAV_ZENOH_BIND:-127.0.0.1}:${VTAV_ZENOH_PORT:-7447}:7447"
    depends_on:
      - simulator
    restart: unless-stopped
    cpu_shares: 4096           # the vehicle first: a busy host or a GCS container must not starve the 1 kHz loop
    healthcheck:
      # healthy = the health file is fresh, sensor data arrived in the last 3 s and the loop advanced
      test: ["CMD", "vtav-entrypoint", "healthcheck", "autopilot"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 30s

  gcs:
    <<: *vtav-image
    profiles: ["gcs"]        # not started by `up`; `docker compose run --rm gcs COMMAND`
    entrypoint: ["vtav-entrypoint", "gcs"]
    command: ["list"]
    environment:
      VTAV_GCS_CONNECT: ${VTAV_GCS_CONNECT:-tcp/autopilot:7447}   # a command's own --connect wins
    depends_on:
      autopilot:
        condition: service_healthy
    restart: "no"

volumes:
  vtav-data:
