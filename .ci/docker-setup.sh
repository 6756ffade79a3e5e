#!/usr/bin/env bash
# Before `make test-docker`: Debian's docker.io, docker-compose (1.29) and debootstrap installed, dockerd up.
# Idempotent and quick when all is there. Needs root. Caches (kept between runs on the same machine):
# the images in /var/lib/docker, the base tarball and the wheels in /var/cache/vtav-sitl-docker.
set -euo pipefail
need=()
command -v dockerd >/dev/null 2>&1 || need+=(docker.io)
command -v docker-compose >/dev/null 2>&1 || need+=(docker-compose)
command -v debootstrap >/dev/null 2>&1 || need+=(debootstrap)
if [ ${#need[@]} -gt 0 ]; then
    echo "docker-setup: installing ${need[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null
    apt-get install -y -q "${need[@]}" >/dev/null
fi
if ! docker info >/dev/null 2>&1; then
    echo "docker-setup: starting dockerd (log /var/log/dockerd.log)"
    nohup dockerd >>/var/log/dockerd.log 2>&1 </dev/null &
    for _ in $(seq 60); do
        docker info >/dev/null 2>&1 && break
        sleep 1
    done
    docker info >/dev/null 2>&1 || { echo "docker-setup: dockerd did not start" >&2; tail -n 30 /var/log/dockerd.log >&2; exit 1; }
fi
echo "docker-setup: $(docker version --format 'docker {{.Server.Version}}'), $(docker-compose version --short 2>/dev/null | sed 's/^/docker-compose /')"
