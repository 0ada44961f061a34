#!/usr/bin/env bash
# Make sure a `docker-compose` binary is on PATH, so the deployment test can validate
# deploy/docker-compose.yml (`docker-compose config` parses and checks the file; it needs
# no Docker engine). Installs Debian's `docker-compose` package (v1.29 on bookworm) when
# missing and we are root; otherwise says why it cannot and exits 1 (the test then skips,
# saying docker-compose is missing). Run by `make setup` (and so by `make test`), the one
# place that changes the machine.
set -euo pipefail

if command -v docker-compose >/dev/null 2>&1; then
    echo "docker-compose present: $(docker-compose version --short 2>/dev/null || echo unknown version)"
    exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
    echo "docker-compose is missing and this is not root: cannot apt-get install it" \
         "(run: sudo apt-get update && sudo apt-get install -y docker-compose)" >&2
    exit 1
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "docker-compose is missing and there is no apt-get here: install it by hand" >&2
    exit 1
fi
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends docker-compose >/dev/null
echo "installed docker-compose $(docker-compose version --short 2>/dev/null || echo '(version unknown)')"
