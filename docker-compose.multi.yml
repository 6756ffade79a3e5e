# A second vehicle: simulator-1 + autopilot-1, instance 1 (MAVLink system id 2, zenoh vehicle id v1,
# zenoh (TLS) on host port 7448, MAVLink GCS link to port 14551), its own volume vtav-data-1; the same zenoh
# secrets as the first (volume vtav-secrets: one operator credential reaches both).
#   docker compose -f docker-compose.yml -f docker-compose.multi.yml up
#   vtav gcs --secrets vtav-operator list --connect tls/127.0.0.1:7447,tls/127.0.0.1:7448
#   docker compose -f docker-compose.yml -f docker-compose.multi.yml run --rm \
#       -e VTAV_GCS_CONNECT=tls/autopilot-1:7448 gcs watch --vehicle v1
# A third vehicle: copy the two services with 2 in place of 1 (instance 2, ports 4562, 7449, 14552), and add
# autopilot-2 to VTAV_SECRETS_HOSTS of the secrets service below.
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
  cap_add: [SYS_NICE]
  volumes:
    - vtav-data-1:/data

services:
  secrets:
    environment:  # autopilot-1's certificate names it too (the gcs service connects to it by that name)
      VTAV_SECRETS_HOSTS: autopilot autopilot-1 ${VTAV_SECRETS_HOSTS:-}

  simulator-1:
    <<: *vtav-1
    command: ["simulator"]
    environment:
      VTAV_SCENARIO: ${VTAV_SCENARIO_1:-hover}
      VTAV_INSTANCE: "1"                 # listens on 4561, system id 2
      VTAV_VEHICLE_ID: ${VTAV_VEHICLE_ID_1:-v1}
      VTAV_SIM_ZENOH: ${VTAV_SIM_ZENOH_1:-tls/autopilot-1:7448}   # its autopilot's listener (faults at run time)
      VTAV_LOGS: ${VTAV_LOGS:-on}
      VTAV_LOG_MAX_MB: ${VTAV_LOG_MAX_MB:-1024}   # cap on all the logs (docs/docker.md); 0: none
      VTAV_LOG_RATE_HZ: ${VTAV_LOG_RATE_HZ:-}      # log at most this often, every event kept; empty: every step
    volumes:
      - vtav-data-1:/data
      - vtav-secrets:/secrets:ro
    depends_on:
      secrets:
        condition: service_completed_successfully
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
      VTAV_LOG_MAX_MB: ${VTAV_LOG_MAX_MB:-1024}   # cap on all the logs (docs/docker.md); 0: none
      VTAV_LOG_RATE_HZ: ${VTAV_LOG_RATE_HZ:-}      # log at most this often, every event kept; empty: every step
      VTAV_PARAMS: ${VTAV_PARAMS_1:-}
    volumes:
      - vtav-data-1:/data
      - vtav-secrets:/secrets:ro
    extra_hosts:
      - "host.docker.internal:host-gateway"
    ports:
      - "${VTAV_ZENOH_BIND:-127.0.0.1}:${VTAV_ZENOH_PORT_1:-7448}:7448"   # zenoh listens on 7447 + instance
    depends_on:
      simulator-1:
        condition: service_started
      secrets:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "vtav-entrypoint", "healthcheck", "autopilot"]
      interval: 5s
      timeout: 5s
      retries: 3
      start_period: 30s

volumes:
  vtav-data-1:
