#!/usr/bin/env bash
# Build the vtav-sitl image with no container registry and no network in the build:
#   1. a base image from Debian's packages (debootstrap, then `docker import`), kept between runs;
#   2. a wheelhouse of every Python dependency (pip on the host, from its package index), kept between runs;
#   3. `docker build --network none` with BASE_IMAGE and PIP_ARGS pointing at those.
# Usage: docker/build-offline.sh [IMAGE_TAG]      (default vtav-sitl:offline)
# Environment:
#   VTAV_DOCKER_CACHE  where the base tarball and the wheels are kept (default /var/cache/vtav-sitl-docker)
#   VTAV_BASE_IMAGE    the base image's tag (default vtav-base:bookworm)
#   DEBIAN_MIRROR      for debootstrap (default: the first deb.debian.org-style URI in /etc/apt, else deb.debian.org)
#   PYTHON             the host interpreter whose pip fills the wheelhouse (default .venv/bin/python, else python3)
# Needs root (debootstrap), docker, debootstrap. Prints the time of each step.
set -euo pipefail
cd "$(dirname "$0")/.."
TAG="${1:-vtav-sitl:offline}"
CACHE="${VTAV_DOCKER_CACHE:-/var/cache/vtav-sitl-docker}"
BASE="${VTAV_BASE_IMAGE:-vtav-base:bookworm}"
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
    if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
mkdir -p "$CACHE"
step() { printf '[build-offline] %s\n' "$*" >&2; }
t0=$SECONDS

# --- 1. the base image --------------------------------------------------------------------------------
tarball="$CACHE/vtav-base-bookworm.tar"
if docker image inspect "$BASE" >/dev/null 2>&1; then
    step "base image $BASE: present"
else
    if [ ! -s "$tarball" ]; then
        mirror="${DEBIAN_MIRROR:-$(grep -rhoE '^(URIs:|deb) *https?://[^ ]+/debian/?( |$)' /etc/apt/sources.list /etc/apt/sources.list.d/ 2>/dev/null \
            | head -n1 | grep -oE 'https?://[^ ]+' || true)}"
        mirror="${mirror:-http://deb.debian.org/debian}"
        root="$CACHE/rootfs.tmp"
        rm -rf "$root"
        step "debootstrap bookworm from $mirror (a few minutes, once)"
        s=$SECONDS
        debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,ca-certificates \
            bookworm "$root" "$mirror" > "$CACHE/debootstrap.log" 2>&1 \
            || { tail -n 30 "$CACHE/debootstrap.log" >&2; exit 1; }
        # what an image does not need: package caches and lists, docs
        rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/* "$root"/usr/share/doc/* \
            "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/var/log/*.log
        tar -C "$root" --numeric-owner -cf "$tarball.tmp" .
        mv "$tarball.tmp" "$tarball"
        rm -rf "$root"
        step "debootstrap: $((SECONDS - s)) s"
    fi
    s=$SECONDS
    docker import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["/bin/bash"]' \
        --message "debootstrap --variant=minbase bookworm + python3, python3-venv, python3-pip" \
        "$tarball" "$BASE" >/dev/null
    step "docker import $BASE: $((SECONDS - s)) s"
fi

# --- 2. the wheelhouse ------------------------------------------------------------------------------------
# The versions of the host's environment where it has the package (so the image runs what the tests run).
wheels="$CACHE/wheelhouse"
mkdir -p "$wheels"
constraints="$CACHE/constraints.txt"
"$PY" -m pip freeze --exclude-editable 2>/dev/null | grep -viE '^(pip|setuptools|wheel|vtav-sitl)([=@ ]|$)' \
    | grep -E '^[A-Za-z0-9._-]+==' > "$constraints" || true
want=(. "setuptools>=68" wheel pip)
check_offline() {
    "$PY" -m pip download --quiet --no-index --find-links "$wheels" -c "$constraints" \
        --dest "$CACHE/download.tmp" "${want[@]}" >/dev/null 2>&1
}
s=$SECONDS
if check_offline; then
    step "wheelhouse $wheels: complete ($(ls "$wheels" | wc -l) files)"
else
    step "wheelhouse: downloading into $wheels"
    "$PY" -m pip download --quiet --only-binary=:all: -c "$constraints" --dest "$wheels" \
        "setuptools>=68" wheel pip
    # the project's dependencies as binary wheels (or, if one has only a source release, built into wheels)
    "$PY" -m pip download --quiet --only-binary=:all: -c "$constraints" --dest "$wheels" . \
        || "$PY" -m pip wheel --quiet -c "$constraints" --wheel-dir "$wheels" .
    rm -f "$wheels"/vtav_sitl-*
    check_offline || { step "wheelhouse still incomplete"; exit 1; }
    step "wheelhouse: $((SECONDS - s)) s"
fi
rm -rf "$CACHE/download.tmp"
# into the build context (hard links where the file system allows)
find docker/wheelhouse -maxdepth 1 -type f \( -name '*.whl' -o -name '*.tar.gz' \) -delete
cp -l "$wheels"/* docker/wheelhouse/ 2>/dev/null || cp "$wheels"/* docker/wheelhouse/

# --- 3. the image ---------------------------------------------------------------------------------------
s=$SECONDS
step "docker build --network none -t $TAG (base $BASE)"
args=(--network none --build-arg BASE_IMAGE="$BASE" --build-arg PIP_ARGS="--no-index --find-links /wheelhouse")
# the build stage tagged too, so that its layers (the installed dependencies) stay as the next build's cache
docker build "${args[@]}" --target build -t "$TAG-build" . >&2
docker build "${args[@]}" -t "$TAG" . >&2
# the images these tags pointed to before (untagged now); the layers still in use stay
docker image prune --force --filter "label=org.opencontainers.image.title=vtav-sitl" >/dev/null || true
step "docker build: $((SECONDS - s)) s; total $((SECONDS - t0)) s"
