# A fleet: one Zenoh router, three vehicles on instance offsets 0..2 (sysid 1..3), one recorder.
#   docker compose -f docker/compose.yaml up --build
# All services share the router's network namespace (`network_mode: service:router`), so Zenoh needs nothing but
# 127.0.0.1 inside. Each vehicle's API link (14580+N) and GCS link (18570+N) are published (on the router service,
# which owns that namespace) on the host's 127.0.0.1 only; the vehicles bind them with the explicit `--bind 0.0.0.0`
# that Docker's port forwarding needs. A GCS on the host sends first (pymavlink udpout:127.0.0.1:14581 for
# vehicle 1) and is answered. The recorder writes MCAP
# into the named volume `recordings`: `docker compose -f docker/compose.yaml cp recorder:/home/quadsil/data out/fleet`.
# More vehicles: copy a vehicle block with the next N in all four places, and publish its two ports on the router.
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
    ports:  # every vehicle's, host loopback only (the vehicles run in this service's network namespace)
      - "127.0.0.1:14580:14580/udp"
      - "127.0.0.1:18570:18570/udp"
      - "127.0.0.1:14581:14581/udp"
      - "127.0.0.1:18571:18571/udp"
      - "127.0.0.1:14582:14582/udp"
      - "127.0.0.1:18572:18572/udp"

  vehicle0:
    <<: *image
    command: ["quadsil", "up", "-i", "0", "--bind", "0.0.0.0", "--zenoh-config", "/etc/quadsil/client.json5"]
    environment:
      <<: *vehicle-env
      QUADSIL_INSTANCE: "0"
    network_mode: "service:router"
    depends_on: [router]

  vehicle1:
    <<: *image
    command: ["quadsil", "up", "-i", "1", "--bind", "0.0.0.0", "--zenoh-config", "/etc/quadsil/client.json5"]
    environment:
      <<: *vehicle-env
      QUADSIL_INSTANCE: "1"
    network_mode: "service:router"
    depends_on: [router]

  vehicle2:
    <<: *image
    command: ["quadsil", "up", "-i", "2", "--bind", "0.0.0.0", "--zenoh-config", "/etc/quadsil/client.json5"]
    environment:
      <<: *vehicle-env
      QUADSIL_INSTANCE: "2"
    network_mode: "service:router"
    depends_on: [router]

  recorder:
    <<: *image
    command: ["quadsil", "telemetry", "--config", "/etc/quadsil/client.json5", "--record", "/home/quadsil/data"]
    volumes:
      - ./zenoh:/etc/quadsil:ro
      - recordings:/home/quadsil/data
    healthcheck:
      disable: true
    network_mode: "service:router"
    depends_on: [router]

volumes:
  recordings: {}
