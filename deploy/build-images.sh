#!/usr/bin/env bash
# `make images`: the images deploy/docker-compose.yml runs, built from what the package
# registries serve (no image registry needed).
#
# 1. The base image, windfarm-apc-base:bookworm: Debian bookworm (debootstrap --variant=minbase)
#    with python3.11 and its venv module, imported with `docker import`. Made once: kept while
#    an image of that name and recipe exists (its label deploy.recipe is this script's
#    recipe hash; WINDFARM_APC_BASE_REBUILD=1 makes it again).
# 2. The project's image, windfarm-apc:0.1.0: deploy/Dockerfile on that base, its packages from
#    deploy/requirements.lock with their hashes. Docker's layer cache keeps the installed
#    packages while the lock is unchanged, so a second run rebuilds only the source layers.
#
# Where python:3.11-slim can be pulled, skip step 1: WINDFARM_APC_BASE_IMAGE=python:3.11-slim.
# Both builds use the host's network (--network host); pip trusts the CA bundle PIP_CERT names
# (default /etc/ssl/certs/ca-certificates.crt), which the Debian base carries as its own.
set -euo pipefail

REPO_ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
IMAGE="${WINDFARM_APC_IMAGE:-windfarm-apc:0.1.0}"
LOCAL_BASE="windfarm-apc-base:bookworm"
BASE_IMAGE="${WINDFARM_APC_BASE_IMAGE:-$LOCAL_BASE}"
MIRROR="${WINDFARM_APC_DEBIAN_MIRROR:-http://deb.debian.org/debian}"
CA_BUNDLE="${PIP_CERT:-/etc/ssl/certs/ca-certificates.crt}"
# (debootstrap does not follow virtual packages: python3.11-venv's python3.11-distutils is
# python3-distutils)
BASE_PACKAGES="python3.11,python3.11-venv,python3-distutils,ca-certificates"

log() { echo "images: $*" >&2; }
die() { echo "images: error: $*" >&2; exit 1; }

command -v docker >/dev/null 2>&1 || die "no docker command (apt-get install docker.io)"
docker info >/dev/null 2>&1 || die "no Docker engine answers (start it: dockerd &, as root)"
# The legacy builder: Debian's engine (20.10) has no BuildKit client plugin to go with a
# newer docker CLI, and every build here sends its own context (below), so no .dockerignore.
export DOCKER_BUILDKIT=0

recipe_hash() {
    { echo "$BASE_PACKAGES $MIRROR"; sha256sum "$CA_BUNDLE" 2>/dev/null || true; } \
        | sha256sum | cut -c1-16
}

root=""
remove_root() {
    [ -n "$root" ] || return 0
    # debootstrap mounts proc and sys inside the tree while it runs: never delete through them
    umount "$root/proc" "$root/sys" 2>/dev/null || true
    rm -rf --one-file-system "$root" "$root.log"
}

build_base() {
    local recipe have
    recipe="$(recipe_hash)"
    have="$(docker image inspect --format '{{ index .Config.Labels "deploy.recipe" }}' \
        "$LOCAL_BASE" 2>/dev/null || true)"
    if [ "$have" = "$recipe" ] && [ "${WINDFARM_APC_BASE_REBUILD:-0}" != 1 ]; then
        log "$LOCAL_BASE is up to date (recipe $recipe)"
        return
    fi
    [ "$(id -u)" -eq 0 ] || die "debootstrap needs root (or set WINDFARM_APC_BASE_IMAGE=python:3.11-slim)"
    command -v debootstrap >/dev/null 2>&1 || die "no debootstrap (apt-get install debootstrap)"
    local start
    root="$(mktemp -d /var/tmp/windfarm-apc-base.XXXXXX)"
    chmod 0755 "$root"  # the image's / (mktemp makes it 0700)
    trap remove_root EXIT
    start=$SECONDS
    log "debootstrap bookworm into $root (minbase + $BASE_PACKAGES)"
    debootstrap --variant=minbase --include="$BASE_PACKAGES" bookworm "$root" "$MIRROR" \
        >"$root.log" 2>&1 || { tail -20 "$root.log" >&2; die "debootstrap failed"; }
    if [ -s "$CA_BUNDLE" ]; then
        # this machine's trust (it may hold a CA the network's TLS needs) as the base's own
        cp "$CA_BUNDLE" "$root/etc/ssl/certs/ca-certificates.crt"
    fi
    rm -rf "$root"/var/cache/apt/archives/*.deb "$root"/var/lib/apt/lists/*
    tar --numeric-owner -C "$root" -c . | docker import \
        --change 'ENV LANG=C.UTF-8' \
        --change "LABEL deploy.recipe=$recipe" \
        --change 'CMD ["/bin/bash"]' \
        - "$LOCAL_BASE" >/dev/null
    remove_root
    root=""
    log "made $LOCAL_BASE in $((SECONDS - start)) s"
}

# The build context: only what the image copies (not .venv, results, tests or .git).
context() {
    tar -C "$REPO_ROOT" -c --exclude='__pycache__' --exclude='*.egg-info' --exclude='*.pyc' \
        deploy/Dockerfile deploy/requirements.lock pyproject.toml README.md \
        windfarm_apc services scenarios
}

build_project() {
    local start=$SECONDS cert_arg=()
    if [ "$BASE_IMAGE" = "$LOCAL_BASE" ] && [ -s "$CA_BUNDLE" ]; then
        cert_arg=(--build-arg "PIP_CERT=/etc/ssl/certs/ca-certificates.crt")
    fi
    log "building $IMAGE on $BASE_IMAGE"
    context | docker build --network host --build-arg "BASE_IMAGE=$BASE_IMAGE" "${cert_arg[@]}" \
        -f deploy/Dockerfile -t "$IMAGE" - >&2
    # the builds this one replaced (untagged now; their layers but the newest are shared)
    docker image prune -f --filter "label=org.opencontainers.image.title=windfarm-apc" >/dev/null
    log "built $IMAGE in $((SECONDS - start)) s"
}

if [ "$BASE_IMAGE" = "$LOCAL_BASE" ]; then
    build_base
fi
build_project
