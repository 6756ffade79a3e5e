# One image for every role of the SITL: simulator, autopilot and gcs (docs/docker.md).
#
#   docker compose up                      builds FROM python:3.11-slim, installs from PyPI
#   docker/build-offline.sh                builds with --network none FROM a local Debian base, with
#                                          BASE_IMAGE=vtav-base:bookworm PIP_ARGS="--no-index --find-links /wheelhouse"
#
# Works with the classic builder (docker-compose 1.29) and BuildKit alike: no RUN --mount, no heredocs.
ARG BASE_IMAGE=python:3.11-slim

FROM ${BASE_IMAGE} AS build
LABEL org.opencontainers.image.title="vtav-sitl" vtav-sitl.stage="build"
# extra pip arguments; docker/build-offline.sh installs from docker/wheelhouse only
ARG PIP_ARGS=""
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_CACHE_DIR=1 PIP_ROOT_USER_ACTION=ignore PYTHONDONTWRITEBYTECODE=1
COPY docker/wheelhouse/ /wheelhouse/
# a venv: Debian's python3 refuses system-wide pip installs (externally managed); python3 exists on both bases
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/python -m pip install $PIP_ARGS --upgrade pip
# the dependencies first, in a layer that a source change does not invalidate
COPY pyproject.toml /src/
RUN /opt/venv/bin/pip install $PIP_ARGS /src \
 && /opt/venv/bin/pip uninstall --yes vtav-sitl \
 && rm -rf /src/build /src/*.egg-info
# the packages listed in pyproject.toml ([tool.setuptools.packages.find])
COPY protocols/ /src/protocols/
COPY plumbing/ /src/plumbing/
COPY simulator/ /src/simulator/
COPY autopilot/ /src/autopilot/
COPY gcs/ /src/gcs/
COPY vtav/ /src/vtav/
RUN /opt/venv/bin/pip install $PIP_ARGS --no-deps /src \
 && /opt/venv/bin/python -m compileall -q /opt/venv/lib \
 && /opt/venv/bin/vtav --help >/dev/null

FROM ${BASE_IMAGE}
LABEL org.opencontainers.image.title="vtav-sitl" \
      org.opencontainers.image.description="MAVLink SITL of a vectored-thrust aerial vehicle: simulator, autopilot, gcs" \
      org.opencontainers.image.licenses="MIT"
ENV PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin \
    VIRTUAL_ENV=/opt/venv \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    NUMBA_CACHE_DIR=/opt/numba-cache \
    MPLCONFIGDIR=/tmp/matplotlib \
    LANG=C.UTF-8 \
    VTAV_DATA=/data
# an unprivileged user (uid 1000, like a desktop's first user, so a bind-mounted folder just works); /secrets
# is where a volume takes the zenoh secrets (its owner only: a new volume copies the folder's owner and mode)
RUN groupadd --gid 1000 vtav \
 && useradd --uid 1000 --gid vtav --create-home --shell /bin/sh vtav \
 && mkdir -p /data /secrets /opt/numba-cache \
 && chown vtav:vtav /data /secrets /opt/numba-cache \
 && chmod 0700 /secrets
COPY --from=build /opt/venv /opt/venv
COPY docker/entrypoint.sh /usr/local/bin/vtav-entrypoint
# compile the physics kernels now (numba's cache), not at every container start (about 6 s)
RUN chmod 0755 /usr/local/bin/vtav-entrypoint \
 && (vtav sim --scenario hover --mode realtime --wait 0.2 --quiet --listen udpin:127.0.0.1:4560 || true) \
 && test -n "$(ls -A /opt/numba-cache)" \
 && chown -R vtav:vtav /opt/numba-cache
USER vtav
WORKDIR /data
EXPOSE 7447/tcp 4560/udp
ENTRYPOINT ["/usr/local/bin/vtav-entrypoint"]
CMD ["vtav", "--help"]
