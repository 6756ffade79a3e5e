# Override for the image built without a registry (docker/build-offline.sh, docs/docker.md):
#   docker/build-offline.sh
#   docker compose -f docker-compose.yml -f docker-compose.offline.yml up
# Building through compose works too once docker/build-offline.sh has filled docker/wheelhouse and
# imported the base image: ... -f docker-compose.offline.yml build

x-offline: &offline
  image: ${VTAV_IMAGE:-vtav-sitl:offline}
  build:
    context: .
    network: none
    args:
      BASE_IMAGE: ${VTAV_BASE_IMAGE:-vtav-base:bookworm}
      PIP_ARGS: --no-index --find-links /wheelhouse

services:
  secrets: *offline
  simulator: *offline
  autopilot: *offline
  gcs: *offline
