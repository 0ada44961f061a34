# Site A of a farm spread over several sites: the control site. Its Zenoh router (router A),
# the plant, the farm controller, the TSO API and the telemetry, each its own container, as in
# deploy/docker-compose.yml. Site B (deploy/multisite/site-b.yml: router B and the turbine
# agents) dials router A over mutual TLS; the two routers are meshed (docs/deployment.md).
#
#   # once, on a machine that keeps the CA's key (docs/deployment.md has the details):
#   windfarm-apc certs --out deploy/multisite/certs --router-name router-a \
#       --host router --host router-a --name router-b-link
#   windfarm-apc certs --out deploy/multisite/certs --router-name router-b \
#       --host router --host router-b
#   # copy to this host ca.pem and the pairs of router-a, plant, farm-controller, tso-api,
#   # telemetry; sudo chown -R 10001 deploy/multisite/certs (the services' uid)
#   docker-compose -f deploy/multisite/site-a.yml up --build
#
# Router A's port 7447 is published on ROUTER_A_PUBLISH (default every interface of the host):
# site B must reach it. Every link is TLS with client certificates and router A's access
# control only lets router B publish what the turbine agents publish; still, publish it only
# on the interface the sites share (ROUTER_A_PUBLISH=192.0.2.10).
# The services are clients of `router`, this site's router: deploy/zenoh/client-secure.json5
# unchanged. Compose Specification format, no `version:` key (Debian's docker-compose 1.29).

x-farm-service: &farm-service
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
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    # the project's own Zenoh router (`windfarm-apc router`), as in deploy/docker-compose.yml
    image: windfarm-apc:0.1.0
    init: true
    restart: unless-stopped
    command: ["python", "-m", "windfarm_apc.tools.cli", "router", "--config-file", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh/router-a.json5:/etc/zenoh/router.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/router-a.pem:/etc/windfarm-apc/certs/router-a.pem:ro
      - ./certs/router-a.key:/etc/windfarm-apc/certs/router-a.key:ro
    ports:
      - "${ROUTER_A_PUBLISH:-0.0.0.0}:7447:7447/tcp"  # site B's router dials it
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 3).close()"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  plant:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.plant"]
    environment:
      WINDFARM_APC_FARM_ID: farm1
      WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
      WINDFARM_APC_LOG_LEVEL: INFO
      # what a turbine whose agent is lost does: hold its power, or stop (--lost-agent)
      WINDFARM_APC_LOST_AGENT: ${APC_LOST_AGENT:-hold}
    volumes:
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/plant.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/plant.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "plant", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  farm-controller:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.farm_controller",
              "--state-file", "/var/lib/windfarm-apc/farm-controller.json"]
    volumes:
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/farm-controller.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/farm-controller.key:/etc/windfarm-apc/certs/service.key:ro
      - farm-controller-state:/var/lib/windfarm-apc
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "farm_controller", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  tso-api:
    <<: *farm-service
    # WINDFARM_APC_API_TOKEN=$(openssl rand -hex 32) docker-compose -f deploy/multisite/site-a.yml up
    command: ["python", "-m", "windfarm_apc_services.tso_api", "--api-host", "0.0.0.0", "--api-port", "8000"]
    environment:
      WINDFARM_APC_FARM_ID: farm1
      WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
      WINDFARM_APC_LOG_LEVEL: INFO
      WINDFARM_APC_API_TOKEN: ${WINDFARM_APC_API_TOKEN:?set WINDFARM_APC_API_TOKEN (openssl rand -hex 32) in the environment or the .env file}
    ports:
      - "127.0.0.1:8000:8000/tcp"
    volumes:
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/tso-api.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/tso-api.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "healthcheck", "http://127.0.0.1:8000/healthz"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  telemetry:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.telemetry", "--viewer", "web", "--bind-ip", "0.0.0.0",
              "--run-dir", "/runs/farm1"]
    ports:
      - "127.0.0.1:9090:9090/tcp"
      - "127.0.0.1:9876:9876/tcp"
    volumes:
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/telemetry.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/telemetry.key:/etc/windfarm-apc/certs/service.key:ro
      - runs:/runs
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "healthcheck", "http://127.0.0.1:9090/"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 30s

volumes:
  runs: {}
  farm-controller-state: {}
