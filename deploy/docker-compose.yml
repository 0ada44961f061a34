# The study's farm on one Docker host: a Zenoh router, the plant, the farm controller and one
# agent per turbine (three, as in the study), each its own container talking over Zenoh.
#   docker-compose -f deploy/docker-compose.yml up --build
# Every service reads its settings from WINDFARM_APC_* variables (see `--help` of each) and
# its Zenoh session from the mounted deploy/zenoh/client.json5 (a client of `router`).
# Several machines: run a router per site (deploy/zenoh/router.json5 lists the other sites'
# routers) and point each machine's client.json5 at its site's router.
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
  volumes:
    - ./zenoh/client.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
      - ./zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447/tcp"
    healthcheck:
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447 || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  plant:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.plant"]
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
      - ./zenoh/client.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T1", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  turbine-t2:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T2"]
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T2", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s

  turbine-t3:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T3"]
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
      - ./zenoh/client.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
