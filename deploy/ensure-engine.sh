#!/usr/bin/env bash
# What the containers need on this machine, installed from Debian's packages when missing and
# we are root: the Docker engine (docker.io: dockerd, containerd, runc), docker-compose (1.29)
# and debootstrap (`make images` makes its base image with it). Starts nothing: the compose
# system test starts dockerd when none runs, and stops it; by hand, `dockerd &` as root.
# Exits 1, saying why, when something is missing and cannot be installed here.
set -euo pipefail

declare -A PACKAGE_OF=([dockerd]=docker.io [docker-compose]=docker-compose [debootstrap]=debootstrap)
missing=()
for command in dockerd docker-compose debootstrap; do
    command -v "$command" >/dev/null 2>&1 || missing+=("${PACKAGE_OF[$command]}")
done
if [ ${#missing[@]} -eq 0 ]; then
    echo "container tools present: $(dockerd --version), docker-compose $(docker-compose version --short 2>/dev/null)"
    exit 0
fi
if [ "$(id -u)" -ne 0 ] || ! command -v apt-get >/dev/null 2>&1; then
    echo "missing ${missing[*]}: install them as root (apt-get install ${missing[*]})" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "installed ${missing[*]}"
