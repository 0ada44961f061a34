#!/usr/bin/env bash
# The compose farm's one-shot `certs` service: the CA and every certificate, made once in the
# certs-ca volume (`windfarm-apc certs` keeps a valid CA and what it signed; only missing or
# expiring ones are made), then each service's own pair and ca.pem copied into that service's
# volume, mounted at /etc/windfarm-apc/certs in its container. ca.key never leaves certs-ca,
# and no container sees another's key. Runs as root to hand the files to the services' user.
set -euo pipefail

SERVICE_UID=10001
python -m windfarm_apc.tools.cli certs --out /ca --host router
for dir in /out/*/; do
    name="$(basename "$dir")"
    if [ "$name" = router ]; then
        pair=(router.pem router.key)
    else
        pair=(service.pem service.key)
    fi
    [ -s "/ca/$name.pem" ] || { echo "certs: no certificate for $name in /ca" >&2; exit 1; }
    install -m 0444 -o "$SERVICE_UID" /ca/ca.pem "$dir/ca.pem"
    install -m 0444 -o "$SERVICE_UID" "/ca/$name.pem" "$dir/${pair[0]}"
    install -m 0400 -o "$SERVICE_UID" "/ca/$name.key" "$dir/${pair[1]}"
    echo "certs: $name -> $dir"
done
