# syntax=docker/dockerfile:1
# quadsil in a container: `docker build -f docker/Dockerfile -t quadsil .` from the repository root.
#   docker run --rm -p 127.0.0.1:14580:14580/udp -p 127.0.0.1:18570:18570/udp quadsil
# then, on the host, a GCS that sends first: pymavlink `udpout:127.0.0.1:14580`, MAVSDK `udpout://127.0.0.1:14580`,
# MAVProxy `--master=udpout:127.0.0.1:18570` (docs/testing.md#containers). docker/compose.yaml runs a fleet.

# -- build: a venv with quadsil and its dependencies (compilers only here, for any wheel built from source) ------
FROM python:3.11-slim AS build
RUN apt-get update \
 && apt-get install -y --no-install-recommends gcc libc6-dev \
 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY pyproject.toml README.md ./
COPY autopilot autopilot
COPY simulator simulator
COPY quadsil quadsil
COPY quadsil_lab quadsil_lab
COPY gcs_scripts gcs_scripts
COPY quadsil_common quadsil_common
RUN python -m venv /opt/venv \
 && /opt/venv/bin/pip install --no-cache-dir . \
 && find /opt/venv -name __pycache__ -prune -exec rm -rf {} +

# -- runtime: the venv, no compilers, no sources beyond the installed packages, no tests ---------------------------
FROM python:3.11-slim
RUN useradd --create-home --uid 10001 --shell /usr/sbin/nologin quadsil
COPY --from=build --chown=quadsil:quadsil /opt/venv /opt/venv
COPY --chown=quadsil:quadsil docker/healthcheck.py /opt/quadsil/healthcheck.py
USER quadsil
WORKDIR /home/quadsil
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    QUADSIL_INSTANCE=0
# numba's machine code compiled once, as the user that runs it, into the venv's own __pycache__ (writable by it);
# data/: where a recorder writes (a named volume mounted there takes this owner)
RUN python -m quadsil.jit_warm && mkdir /home/quadsil/data

# vehicle 0's bound links: API (MAVSDK, scripts) 14580+N, GCS (QGC, MAVProxy) 18570+N; a Zenoh router's 7447/tcp
EXPOSE 14580/udp 18570/udp 7447/tcp

# healthy while the autopilot of instance $QUADSIL_INSTANCE answers a heartbeat (docker/healthcheck.py)
HEALTHCHECK --interval=30s --timeout=10s --start-period=60s --retries=3 \
    CMD python /opt/quadsil/healthcheck.py --instance "$QUADSIL_INSTANCE" --timeout 5

# Loopback by default, as everywhere: a GCS outside the container needs the opt-in flag, e.g.
# `docker run -p 127.0.0.1:14580:14580/udp IMAGE quadsil up --speed 1 --bind 0.0.0.0` (as docker/compose.yaml does).
CMD ["quadsil", "up", "--speed", "1"]
