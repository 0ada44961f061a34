# The farm of docker-compose.yml on the host's own network, every service on 127.0.0.1 only:
# what tests/test_compose_system.py runs (on a test machine all traffic stays on loopback).
# Used on its own, not as an override:
#
#   make images
#   WINDFARM_APC_API_TOKEN=$(openssl rand -hex 32) docker-compose -f deploy/docker-compose.host.yml up -d
#   curl -s http://127.0.0.1:8000/v1/farm
#   docker-compose -f deploy/docker-compose.host.yml down -v
#
# (An override of docker-compose.yml cannot be had: compose merges `ports:` and cannot drop
# them, and docker-compose 1.29 refuses host networking on a service that publishes a port.)
# The same services, commands, certificates, access control, health checks and volumes as
# docker-compose.yml (tests/test_compose_files.py checks it), only their network changed: the
# router listens on tls/127.0.0.1:${APC_ROUTER_PORT:-7447} and every service connects there
# (the router's certificate names 127.0.0.1); the TSO API serves
# http://127.0.0.1:${APC_API_PORT:-8000}, the viewer 127.0.0.1:${APC_WEB_PORT:-9090} and
# ${APC_GRPC_PORT:-9876}. Nothing is published and compose makes no network.

x-farm-service: &farm-service
  image: windfarm-apc:0.1.0
  init: true  # PID 1 forwards SIGTERM to the service, which exits 0 after undeclaring
  restart: unless-stopped
  stop_grace_period: 10s
  environment:
    WINDFARM_APC_FARM_ID: farm1
    WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
    WINDFARM_APC_LOG_LEVEL: INFO
    WINDFARM_APC_ZENOH_CONNECT: tls/127.0.0.1:${APC_ROUTER_PORT:-7447}
  network_mode: host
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
    network_mode: host
    command: ["python", "-m", "windfarm_apc.tools.cli", "router",
              "--config-file", "/etc/windfarm-apc/zenoh/router.json5",
              "--listen", "tls/127.0.0.1:${APC_ROUTER_PORT:-7447}"]
    volumes:
      - ./zenoh/router-secure.json5:/etc/windfarm-apc/zenoh/router.json5:ro
      - certs-router:/etc/windfarm-apc/certs:ro
    depends_on:
      certs:
        condition: service_completed_successfully
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', ${APC_ROUTER_PORT:-7447}), 3).close()"]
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
      WINDFARM_APC_ZENOH_CONNECT: tls/127.0.0.1:${APC_ROUTER_PORT:-7447}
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
    # The token comes from the environment (or deploy/.env); without one the farm does not
    # start.
    command: ["python", "-m", "windfarm_apc_services.tso_api", "--api-host", "127.0.0.1",
              "--api-port", "${APC_API_PORT:-8000}"]
    environment:
      WINDFARM_APC_FARM_ID: farm1
      WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
      WINDFARM_APC_LOG_LEVEL: INFO
      WINDFARM_APC_ZENOH_CONNECT: tls/127.0.0.1:${APC_ROUTER_PORT:-7447}
      WINDFARM_APC_API_TOKEN: ${WINDFARM_APC_API_TOKEN:?set WINDFARM_APC_API_TOKEN (openssl rand -hex 32) in the environment or the .env file}
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-tso-api:/etc/windfarm-apc/certs:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "healthcheck", "http://127.0.0.1:${APC_API_PORT:-8000}/healthz"]
      interval: 30s
      timeout: 30s
      retries: 3
      start_period: 60s

  telemetry:
    <<: *farm-service
    # Keeps every tick in /runs and serves rerun's web viewer (open the URL it prints).
    command: ["python", "-m", "windfarm_apc_services.telemetry", "--viewer", "web", "--bind-ip", "127.0.0.1",
              "--web-port", "${APC_WEB_PORT:-9090}", "--grpc-port", "${APC_GRPC_PORT:-9876}",
              "--run-dir", "/runs/farm1"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - certs-telemetry:/etc/windfarm-apc/certs:ro
      - runs:/runs
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "healthcheck", "http://127.0.0.1:${APC_WEB_PORT:-9090}/"]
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
