# The full SITL in containers (docs/docker.md):
#   docker compose up                    simulator + autopilot, real time, the hover scenario, until stopped;
#                                        zenoh secure (TLS, user/password, access control): the one-shot service
#                                        "secrets" makes the credentials into the volume "vtav-secrets" first;
#                                        the MAVLink GCS link is signed with the key it makes there too
#   docker compose run --rm gcs watch    the zenoh ground station in a container (profile "gcs"), as operator
#   docker cp "$(docker compose ps -q autopilot)":/secrets/operator vtav-operator   the operator credential ...
#   vtav gcs --secrets vtav-operator watch       ... for the host's ground station (tls/127.0.0.1:7447)
#   docker compose run --rm secrets rotate && docker compose restart autopilot     new credentials for all
#   docker compose down                  stops everything (parameters, logs and secrets stay in the volumes)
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

x-vtav-secrets: &vtav-secrets vtav-secrets:/secrets:ro   # read by the autopilots and the gcs; `secrets` writes

x-vtav-env: &vtav-env
  VTAV_SCENARIO: ${VTAV_SCENARIO:-hover}
  VTAV_INSTANCE: "0"
  VTAV_LOGS: ${VTAV_LOGS:-on}
  VTAV_LOG_MAX_MB: ${VTAV_LOG_MAX_MB:-1024}   # cap on all the logs (docs/docker.md); 0: none
  VTAV_LOG_RATE_HZ: ${VTAV_LOG_RATE_HZ:-}      # log at most this often, every event kept; empty: every step

services:
  secrets:
    <<: *vtav-image
    # makes them when the volume holds none, else checks them; then exits. `docker compose run --rm secrets
    # rotate` replaces them all (then `docker compose restart autopilot`: zenoh reads them when a session opens)
    entrypoint: ["vtav-entrypoint", "secrets"]
    environment:
      # the names ground stations connect to, besides 127.0.0.1 and localhost: the autopilot's service name for
      # the gcs service; add this machine's name or address when VTAV_ZENOH_BIND opens the port to the LAN
      VTAV_SECRETS_HOSTS: autopilot ${VTAV_SECRETS_HOSTS:-}
    volumes:
      - vtav-secrets:/secrets
    restart: "no"

  simulator:
    <<: *vtav-image
    command: ["simulator"]
    environment:
      <<: *vtav-env
      VTAV_VEHICLE_ID: ${VTAV_VEHICLE_ID:-v0}
      # faults at run time (vtav gcs fault): the simulator's own zenoh session, a client of the autopilot's
      # listener with the "simulator" credential; VTAV_SIM_ZENOH=off keeps it off zenoh
      VTAV_SIM_ZENOH: ${VTAV_SIM_ZENOH:-tls/autopilot:7447}
      VTAV_SIM_ARGS: ${VTAV_SIM_ARGS:-}
    volumes:
      - vtav-data:/data
      - *vtav-secrets
    depends_on:
      secrets:
        condition: service_completed_successfully
    restart: unless-stopped
    cpu_shares: 4096           # the vehicle first: a busy host or a GCS container must not starve the 1 kHz loop
    cap_add: [SYS_NICE]        # and its loop under SCHED_FIFO (--rt-priority; without it, the normal scheduler)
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
    volumes:
      - vtav-data:/data
      - *vtav-secrets
    extra_hosts:
      - "host.docker.internal:host-gateway"   # the host's address (Docker 20.10+), for the MAVLink GCS link
    ports:
      # zenoh (TLS), for a GCS on the host: only this machine by default; VTAV_ZENOH_BIND=0.0.0.0 opens it to the LAN
      - "${VTAV_ZENOH_BIND:-127.0.0.1}:${VTAV_ZENOH_PORT:-7447}:7447"
    depends_on:
      simulator:
        condition: service_started
      secrets:
        condition: service_completed_successfully
    restart: unless-stopped
    cpu_shares: 4096           # the vehicle first: a busy host or a GCS container must not starve the 1 kHz loop
    cap_add: [SYS_NICE]        # and its loop under SCHED_FIFO (--rt-priority; without it, the normal scheduler)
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
      VTAV_GCS_CONNECT: ${VTAV_GCS_CONNECT:-tls/autopilot:7447}   # a command's own --connect wins
      VTAV_ZENOH_ROLE: ${VTAV_ZENOH_ROLE:-operator}               # -e VTAV_ZENOH_ROLE=observer: reads only
    volumes:
      - vtav-data:/data
      - *vtav-secrets
    depends_on:
      autopilot:
        condition: service_healthy
    restart: "no"

volumes:
  vtav-data:
  vtav-secrets:              # the zenoh secrets: CA, certificates, passwords (docs/docker.md, docs/security.md)
