# One turbine agent on a host of its own (the turbine's controller cabinet, say), a client of
# site B's router (deploy/multisite/site-b.yml) across the site's network; no router here.
#
#   # certificates: copy to this host ca.pem and turbine-<id>.pem/.key only
#   SITE_B_ADDRESS=192.0.2.20 TURBINE_ID=T3 \
#       docker-compose -f deploy/multisite/turbine-host.yml up --build
#
# The agent dials tls/router:7447 (deploy/zenoh/client-secure.json5, as on every site): compose
# maps router to SITE_B_ADDRESS, and router B's certificate names router.

services:
  turbine:
    image: windfarm-apc:0.1.0
    build:
      context: ../..
      dockerfile: deploy/Dockerfile
    init: true
    restart: unless-stopped
    stop_grace_period: 10s
    environment:
      WINDFARM_APC_FARM_ID: farm1
      WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
      WINDFARM_APC_LOG_LEVEL: INFO
    extra_hosts:
      - "router:${SITE_B_ADDRESS:?set SITE_B_ADDRESS to the address of site B's router}"
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "${TURBINE_ID:?set TURBINE_ID, e.g. T3}"]
    volumes:
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-${TURBINE_ID}.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-${TURBINE_ID}.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "${TURBINE_ID}", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s
