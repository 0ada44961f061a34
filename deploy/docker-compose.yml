# The study's farm on one Docker host: a Zenoh router, the plant, the farm controller, one agent
# per turbine (three, as in the study), the TSO API and the telemetry, each its own container
# of the project's image (windfarm-apc:0.1.0, `make images`) talking over Zenoh, secured:
# mutual TLS on every Zenoh link and the router's access control (each service may publish
# only its own messages; windfarm_apc/base/access.py).
#
#   make images                                     # once: the base and the project's image
#   export WINDFARM_APC_API_TOKEN=$(openssl rand -hex 32)
#   docker-compose -f deploy/docker-compose.yml up -d
#   curl -s http://127.0.0.1:8000/v1/farm           # the farm near the scenario's 9 MW
#   docker-compose -f deploy/docker-compose.yml down -v
#
# (or the token in deploy/.env, `WINDFARM_APC_API_TOKEN=...`: compose reads it from there.)
# The certificates are made once, by the one-shot `certs` service, into the certs-ca volume
# (deploy/certs-init.sh): each container gets only ca.pem and its own pair, on its own volume
# at /etc/windfarm-apc/certs; ca.key stays in certs-ca. The router is the project's own
# (`windfarm-apc router`, a Zenoh router in Python, eclipse-zenoh 1.10.2) on TLS only
# (deploy/zenoh/router-secure.json5); every service connects with
# deploy/zenoh/client-secure.json5 as its own identity (its certificate's common name).
# The containers share a network of their own; only the router (7447), the TSO API (8000)
# and the viewer (9090, 9876) are published, on the host's loopback only (APC_ROUTER_PORT,
# APC_API_PORT, APC_WEB_PORT, APC_GRPC_PORT choose other host ports). On the host's own
# network instead, everything on 127.0.0.1 (what the tests run):
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.host.yml up -d
# Plain TCP without access control (a closed test bench only):
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.insecure.yml up -d
# Every service reads its settings from WINDFARM_APC_* variables (see `--help` of each) and
# its Zenoh session from the file WINDFARM_APC_ZENOH_CONFIG_FILE names (a client of `router`).
# Several machines: deploy/multisite/ (one router per site, the routers meshed over TLS;
# docs/deployment.md). Measured start-up, restart and fault times: docs/deployment.md.
#
# Compose Specification format, no `version:` key (Debian bookworm's docker-compose 1.29 reads
# it, and so does the v2 plugin; `condition: service_completed_successfully` needs 1.29).

x-farm-service: &farm-service
  image: windfarm-apc:0.1.0
  init: true  # PID 1 forwards SIGTERM to the service, which exits 0 after undeclaring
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
  certs:
    # One-shot: makes what is missing, hands each service its pair, exits 0.
    image: windfarm-apc:0.1.0
    user: "0"
    restart: "no"
    network_mode: none
    command: ["bash", "/usr/local/bin/certs-init.sh"]
    volumes:
      - ./certs-init.sh:/usr/local/bin/certs-init.sh:ro
      - certs-ca:/ca
      - certs-router:/out/router
      - certs-plant:/out/plant
      - certs-farm-controller:/out/farm-controller
      - certs-turbine-T1:/out/turbine-T1
      - certs-turbine-T2:/out/turbine-T2
      - certs-turbine-T3:/out/turbine-T3
      - certs-tso-api:/out/tso-api
      - certs-telemetry:/out/telemetry
    healthcheck:
      test: ["CMD", "test", "-s", "/ca/ca.pem"]
      interval: 5s
      timeout: 3s
      retries: 3

  router:
    image: windfarm-apc:0.1.0
    init: true
    restart: unless-stopped
    stop_grace_period: 10s
    command: ["python", "-m", "windfarm_apc.tools.cli", "router",
              "--config-file", "/etc/windfarm-apc/zenoh/router.json5"]
    volumes:
      - ./zenoh/router-secure.json5:/etc/windfarm-apc/zenoh/router.json5:ro
      - certs-router:/etc/windfarm-apc/certs:ro
    ports:
      - "127.0.0.1:${APC_ROUTER_PORT:-7447}:7447/tcp"  # another host's services: publish it on that interface
    depends_on:
      certs:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 3).close()"]
      interval: 5s
      timeout: 4s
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
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-plant:/etc/windfarm-apc/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "plant", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  farm-controller:
    <<: *farm-service
    # The grid-code functions in force (the TSO's curtailment) survive a restart of the
    # container on the farm-controller-state volume; a state older than --state-max-age-s
    # is refused at start.
    command: ["python", "-m", "windfarm_apc_services.farm_controller",
              "--state-file", "/var/lib/windfarm-apc/farm-controller.json"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-farm-controller:/etc/windfarm-apc/certs:ro
      - farm-controller-state:/var/lib/windfarm-apc
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "farm_controller", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  turbine-t1:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T1"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-turbine-T1:/etc/windfarm-apc/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T1", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  turbine-t2:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T2"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-turbine-T2:/etc/windfarm-apc/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T2", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  turbine-t3:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T3"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-turbine-T3:/etc/windfarm-apc/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T3", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  tso-api:
    <<: *farm-service
    # Inside the container the API listens on every interface so the published port reaches
    # it; the host publishes it on loopback only. The token comes from the environment (or
    # deploy/.env); without one the farm does not start.
    command: ["python", "-m", "windfarm_apc_services.tso_api", "--api-host", "0.0.0.0", "--api-port", "8000"]
    environment:
      WINDFARM_APC_FARM_ID: farm1
      WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
      WINDFARM_APC_LOG_LEVEL: INFO
      WINDFARM_APC_API_TOKEN: ${WINDFARM_APC_API_TOKEN:?set WINDFARM_APC_API_TOKEN (openssl rand -hex 32) in the environment or the .env file}
    ports:
      - "127.0.0.1:${APC_API_PORT:-8000}:8000/tcp"
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-tso-api:/etc/windfarm-apc/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "healthcheck", "http://127.0.0.1:8000/healthz"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  telemetry:
    <<: *farm-service
    # Keeps every tick in /runs and serves rerun's web viewer (open the URL it prints,
    # http://127.0.0.1:9090/?url=rerun+http://127.0.0.1:9876/proxy).
    command: ["python", "-m", "windfarm_apc_services.telemetry", "--viewer", "web", "--bind-ip", "0.0.0.0",
              "--run-dir", "/runs/farm1"]
    ports:
      - "127.0.0.1:${APC_WEB_PORT:-9090}:9090/tcp"
      - "127.0.0.1:${APC_GRPC_PORT:-9876}:9876/tcp"
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-telemetry:/etc/windfarm-apc/certs:ro
      - runs:/runs
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "healthcheck", "http://127.0.0.1:9090/"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

volumes:
  runs: {}  # the telemetry's traces, one folder per farm
  farm-controller-state: {}  # the grid-code functions in force
  certs-ca: {}  # the CA (ca.key too) and every certificate: only the certs service mounts it
  # each service's ca.pem and own pair
  certs-router: {}
  certs-plant: {}
  certs-farm-controller: {}
  certs-turbine-T1: {}
  certs-turbine-T2: {}
  certs-turbine-T3: {}
  certs-tso-api: {}
  certs-telemetry: {}
