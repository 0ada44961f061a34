# The secured deployment: mutual TLS on every Zenoh link and the router's access control
# (each service may publish only its own messages; see windfarm_apc/base/access.py). An override of
# docker-compose.yml:
#
#   windfarm-apc certs --out deploy/certs --host router   # CA + router + one per service
#   sudo chown -R 10001 deploy/certs    # the services run as uid 10001 and read their key
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.secure.yml up --build
#
# The router listens on TLS only (deploy/zenoh/router-secure.json5); every service connects
# with deploy/zenoh/client-secure.json5 and its own certificate, mounted as service.pem /
# service.key (its common name is its identity). Keep deploy/certs/ca.key off the hosts.

x-secure-client: &secure-client
  WINDFARM_APC_ZENOH_CONFIG_FILE: /etc/windfarm-apc/zenoh/client-secure.json5

services:
  router:
    volumes:
      - ./zenoh/router-secure.json5:/etc/zenoh/router.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/router.pem:/etc/windfarm-apc/certs/router.pem:ro
      - ./certs/router.key:/etc/windfarm-apc/certs/router.key:ro

  plant:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/plant.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/plant.key:/etc/windfarm-apc/certs/service.key:ro

  farm-controller:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/farm-controller.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/farm-controller.key:/etc/windfarm-apc/certs/service.key:ro

  turbine-t1:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T1.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T1.key:/etc/windfarm-apc/certs/service.key:ro

  turbine-t2:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T2.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T2.key:/etc/windfarm-apc/certs/service.key:ro

  turbine-t3:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/turbine-T3.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/turbine-T3.key:/etc/windfarm-apc/certs/service.key:ro

  tso-api:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/tso-api.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/tso-api.key:/etc/windfarm-apc/certs/service.key:ro

  telemetry:
    environment:
      <<: *secure-client
    volumes:
      - ./zenoh/client-secure.json5:/etc/windfarm-apc/zenoh/client-secure.json5:ro
      - ./certs/ca.pem:/etc/windfarm-apc/certs/ca.pem:ro
      - ./certs/telemetry.pem:/etc/windfarm-apc/certs/service.pem:ro
      - ./certs/telemetry.key:/etc/windfarm-apc/certs/service.key:ro
