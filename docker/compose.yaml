# A fleet: one Zenoh router, three vehicles on instance offsets 0..2 (sysid 1..3), one recorder.
#   docker compose -f docker/compose.yaml up --build
# Each vehicle's API link (14580+N) and GCS link (18570+N) are published on the host's 127.0.0.1 only; a GCS on
# the host sends first (pymavlink udpout:127.0.0.1:14581 for vehicle 1) and is answered. The recorder writes MCAP
# into the named volume `recordings`: `docker compose -f docker/compose.yaml cp recorder:/home/quadsil/data out/fleet`.
# More vehicles: copy a vehicle block with the next N in all five places.
name: quadsil-fleet

x-image: &image
  image: quadsil:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  volumes:
    - ./zenoh:/etc/quadsil:ro
  restart: unless-stopped

x-vehicle-env: &vehicle-env
  PX4_SIM_SPEED_FACTOR: "1"

services:
  router:
    <<: *image
    command: ["python", "-m", "quadsil.zenoh_router", "--config", "/etc/quadsil/router.json5"]
    healthcheck:
      disable: true

  vehicle0:
    <<: *image
    command: ["quadsil", "up", "-i", "0", "--bind", "0.0.0.0", "--zenoh-config", "/etc/quadsil/client.json5"]
    environment:
      <<: *vehicle-env
      QUADSIL_INSTANCE: "0"
    ports: ["127.0.0.1:14580:14580/udp", "127.0.0.1:18570:18570/udp"]
    depends_on: [router]

  vehicle1:
    <<: *image
    command: ["quadsil", "up", "-i", "1", "--bind", "0.0.0.0", "--zenoh-config", "/etc/quadsil/client.json5"]
    environment:
      <<: *vehicle-env
      QUADSIL_INSTANCE: "1"
    ports: ["127.0.0.1:14581:14581/udp", "127.0.0.1:18571:18571/udp"]
    depends_on: [router]

  vehicle2:
    <<: *image
    command: ["quadsil", "up", "-i", "2", "--bind", "0.0.0.0", "--zenoh-config", "/etc/quadsil/client.json5"]
    environment:
      <<: *vehicle-env
      QUADSIL_INSTANCE: "2"
    ports: ["127.0.0.1:14582:14582/udp", "127.0.0.1:18572:18572/udp"]
    depends_on: [router]

  recorder:
    <<: *image
    command: ["quadsil", "telemetry", "--config", "/etc/quadsil/client.json5", "--record", "/home/quadsil/data"]
    volumes:
      - ./zenoh:/etc/quadsil:ro
      - recordings:/home/quadsil/data
    healthcheck:
      disable: true
    depends_on: [router]

volumes:
  recordings: {}
