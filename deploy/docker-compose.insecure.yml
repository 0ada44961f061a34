# The farm of docker-compose.yml without its security: plain TCP on every Zenoh link and no
# access control (any container or process that reaches the router's port can publish a
# turbine demand). For a closed test bench only:
#
#   docker-compose -f deploy/docker-compose.yml -f deploy/docker-compose.insecure.yml up -d
#
# The router reads deploy/zenoh/router.json5 and every service deploy/zenoh/client.json5 (at
# the same container paths as the secured files: compose merges volumes by container path).
# The certificate volumes stay mounted and unused.

x-plain-client: &plain-client
  - ./zenoh/client.json5:/etc/windfarm-apc/zenoh/client.json5:ro

services:
  router:
    volumes:
      - ./zenoh/router.json5:/etc/windfarm-apc/zenoh/router.json5:ro

  plant:
    volumes: *plain-client

  farm-controller:
    volumes: *plain-client

  turbine-t1:
    volumes: *plain-client

  turbine-t2:
    volumes: *plain-client

  turbine-t3:
    volumes: *plain-client

  tso-api:
    volumes: *plain-client

  telemetry:
    volumes: *plain-client
