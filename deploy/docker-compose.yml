# The study's farm on one Docker host: a Zenoh router, the plant, the farm controller and one
# agent per turbine (three, as in the study), each its own container talking over Zenoh,
# secured: mutual TLS on every Zenoh link and the router's access control (each service may
# publish only its own messages; windfarm_apc/base/access.py).
#
#   windfarm-apc certs --out deploy/certs --host router   # CA + router + one per service
#   sudo chown -R 10001 deploy/certs    # the services run as uid 10001 and read their key
#   docker-compose -f deploy/docker-compose.yml up --build
#
# The router listens on TLS only (deploy/zenoh/router-secure.json5), published on the host's
# loopback only; every service connects with deploy/zenoh/client-secure.json5 and its own
# certificate, mounted as service.pem / service.key (its common name is its identity). Only
# ca.pem and a service's own pair enter its container: keep deploy/certs/ca.key off the hosts
# (deploy/certs/ is not in git). Plain TCP without access control, as before:
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.insecure.yml up
# Every service reads its settings from WINDFARM_APC_* variables (see `--help` of each) and
# its Zenoh session from the file WINDFARM_APC_ZENOH_CONFIG_FILE names (a client of `router`).
# Several machines: deploy/multisite/ (one router per site, the routers meshed over TLS;
# docs/deployment.md).
#
# Compose Specification format, no `version:` key (Debian bookworm's docker-compose 1.29 reads
# it; `depends_on` with `condition: service_healthy` needs it or format 2.x).

x-farm-service: &farm-service
  image: windfarm-apc:0.1.0
  build:
    context: ..
    dockerfile: deploy/Dockerfile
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
  router:
    # The official Zenoh router, pinned to the version of the eclipse-zenoh Python package.
    image: eclipse/zenoh:1.10.2
    init: true
    restart: unless-stopped
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./zenoh/router-secure.json5:/etc/zenoh/router.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/router.pem:/etc/windfarm-apc/certs/router.pem:ro
      - ./certs/router.key:/etc/windfarm-apc/certs/router.key:ro
    ports:
      - "127.0.0.1:7447:7447/tcp"  # another host's services: publish it on that interface
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  plant:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.plant"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
    # The grid-code functions in force (the TSO's curtailment) survive a restart of the
    # container on the farm-controller-state volume; a state older than --state-max-age-s
    # is refused at start.
    command: ["python", "-m", "windfarm_apc_services.farm_controller",
              "--state-file", "/var/lib/windfarm-apc/farm-controller.json"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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

  turbine-t1:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T1"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T1.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T1.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T1", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  turbine-t2:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T2"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T2.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T2.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T2", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  turbine-t3:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T3"]
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T3.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T3.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T3", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  tso-api:
    <<: *farm-service
    # Inside the container the API listens on every interface so the published port reaches
    # it; the host publishes it on loopback only. Set the token in the environment first:
    #   WINDFARM_APC_API_TOKEN=$(openssl rand -hex 32) docker-compose -f deploy/docker-compose.yml up
    command: ["python", "-m", "windfarm_apc_services.tso_api", "--api-host", "0.0.0.0", "--api-port", "8000"]
    environment:
      WINDFARM_APC_FARM_ID: farm1
      WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client.json5
      WINDFARM_APC_LOG_LEVEL: INFO
      WINDFARM_APC_API_TOKEN: ${WINDFARM_APC_API_TOKEN}
    ports:
      - "127.0.0.1:8000:8000/tcp"
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
    # Keeps every tick in /runs and serves rerun's web viewer (open the URL it prints,
    # http://127.0.0.1:9090/?url=rerun+http://127.0.0.1:9876/proxy).
    command: ["python", "-m", "windfarm_apc_services.telemetry", "--viewer", "web", "--bind-ip", "0.0.0.0",
              "--run-dir", "/runs/farm1"]
    ports:
      - "127.0.0.1:9090:9090/tcp"
      - "127.0.0.1:9876:9876/tcp"
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
  runs: {}  # the telemetry's traces, one folder per farm
  farm-controller-state: {}  # the grid-code functions in force
