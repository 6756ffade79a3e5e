# A second vehicle: simulator-1 + autopilot-1, instance 1 (MAVLink system id 2, zenoh vehicle id v1,
# zenoh on host port 7448, MAVLink GCS link to port 14551), its own volume vtav-data-1.
#   docker compose -f docker-compose.yml -f docker-compose.multi.yml up
#   vtav gcs list --connect tcp/127.0.0.1:7447,tcp/127.0.0.1:7448
#   docker compose -f docker-compose.yml -f docker-compose.multi.yml run --rm \
#       -e VTAV_GCS_CONNECT=tcp/autopilot-1:7448 gcs watch --vehicle v1
# A third vehicle: copy the two services with 2 in place of 1 (instance 2, ports 4562, 7449, 14552).
# With the offline image add -f docker-compose.offline.yml, or set VTAV_IMAGE=vtav-sitl:offline.

x-vtav-1: &vtav-1
  image: ${VTAV_IMAGE:-vtav-sitl:latest}
  build:
    context: .
    args:
      BASE_IMAGE: ${VTAV_BASE_IMAGE:-python:3.11-slim}
  init: true
  stop_grace_period: 10s
  restart: unless-stopped
  cpu_shares: 4096  # the vehicle first (as in docker-compose.yml)
  volumes:
    - vtav-data-1:/data

services:
  simulator-1:
    <<: *vtav-1
    command: ["simulator"]
    environment:
      VTAV_SCENARIO: ${VTAV_SCENARIO_1:-hover}
      VTAV_INSTANCE: "1"                 # listens on 4561, system id 2
      VTAV_LOGS: ${VTAV_LOGS:-on}
    healthcheck:
      test: ["CMD", "vtav-entrypoint", "healthcheck", "simulator"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 30s

  autopilot-1:
    <<: *vtav-1
    command: ["autopilot"]
    environment:
      VTAV_SCENARIO: ${VTAV_SCENARIO_1:-hover}
      VTAV_INSTANCE: "1"                 # the same instance as its simulator
      VTAV_VEHICLE_ID: ${VTAV_VEHICLE_ID_1:-v1}
      VTAV_SIM_HOST: simulator-1
      VTAV_GCS_HOST: ${VTAV_GCS_HOST:-host.docker.internal}
      VTAV_GCS_LINK: ${VTAV_GCS_LINK_1:-}
      VTAV_LOGS: ${VTAV_LOGS:-on}
      VTAV_PARAMS: ${VTAV_PARAMS_1:-}
    extra_hosts:
      - "host.docker.internal:host-gateway"
    ports:
      - "${VTAV_ZENOH_BIND:-127.0.0.1}:${VTAV_ZENOH_PORT_1:-7448}:7448"   # zenoh listens on 7447 + instance
    depends_on:
      - simulator-1
    healthcheck:
      test: ["CMD", "vtav-entrypoint", "healthcheck", "autopilot"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 30s

volumes:
  vtav-data-1:
