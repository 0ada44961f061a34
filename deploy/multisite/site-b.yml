# Site B of a farm spread over several sites: the turbines' site. Its Zenoh router (router B)
# dials site A's router (deploy/multisite/site-a.yml) over mutual TLS, presenting its link
# certificate router-b-link; the routers are meshed (docs/deployment.md). Agents T1 and T2 run
# here; an agent on a host of its own (deploy/multisite/turbine-host.yml, T3) is a client of
# this router across the site's network.
#
#   # certificates: see deploy/multisite/site-a.yml; copy to this host ca.pem and the pairs of
#   # router-b, router-b-link, turbine-T1, turbine-T2; sudo chown -R 10001 deploy/multisite/certs
#   SITE_A_ADDRESS=192.0.2.10 docker-compose -f deploy/multisite/site-b.yml up --build
#
# SITE_A_ADDRESS: where router A is published (an address of site A's host); the router dials
# it as router-a, the name on router A's certificate. Router B's port is published on
# ROUTER_B_PUBLISH (default every interface) for the turbine hosts.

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
    extra_hosts:
      - "router-a:${SITE_A_ADDRESS:?set SITE_A_ADDRESS to the address of site A's router}"
    volumes:
      - ./zenoh/router-b.json5:/etc/zenoh/router.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/router-b.pem:/etc/windfarm-apc/certs/router-b.pem:ro
      - ./certs/router-b.key:/etc/windfarm-apc/certs/router-b.key:ro
      - ./certs/router-b-link.pem:/etc/windfarm-apc/certs/router-b-link.pem:ro
      - ./certs/router-b-link.key:/etc/windfarm-apc/certs/router-b-link.key:ro
    ports:
      - "${ROUTER_B_PUBLISH:-0.0.0.0}:7447:7447/tcp"  # the turbine hosts' agents dial it
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 7447), 3).close()"]
      interval: 5s
      timeout: 3s
      retries: 5
      start_period: 5s

  turbine-t1:
    <<: *farm-service
    command: ["python", "-m", "windfarm_apc_services.turbine_agent", "--turbine-id", "T1"]
    volumes:
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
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
      - ../zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T2.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T2.key:/etc/windfarm-apc/certs/service.key:ro
    healthcheck:
      test: ["CMD", "python", "-m", "windfarm_apc.tools.cli", "bus", "alive", "--role", "turbine", "--turbine-id", "T2", "--timeout-s", "3", "--zenoh-connect-timeout-ms", "3000"]
      interval: 15s
      timeout: 10s
      retries: 3
      start_period: 20s
