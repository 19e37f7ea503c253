"""docker/: the files checked without a container engine (this machine has the docker client but no daemon, and no
hadolint): compose.yaml parses and each vehicle's command is a valid `quadsil up` on its own instance offsets;
the Dockerfile's stages, user, HEALTHCHECK and EXPOSE; the Zenoh configs load under quadsil's rules; and the
HEALTHCHECK probe against a fake vehicle on 127.0.0.1 (healthy when answered, a reason when not).
"""

import importlib.util
import re
import shlex
import socket
import threading
import time
from pathlib import Path

import pytest
import timing
import yaml

from quadsil import launcher
from quadsil_common import ports
from quadsil_common.mav import mavlink, new_codec

DOCKER = Path(__file__).resolve().parents[1] / "docker"


def _stages(text: str) -> list[str]:
    return re.split(r"(?m)^FROM ", text)[1:]


def _healthcheck():
    spec = importlib.util.spec_from_file_location("healthcheck", DOCKER / "healthcheck.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_compose_runs_a_router_three_vehicles_on_instance_offsets_and_a_recorder():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    assert set(services) == {"router", "vehicle0", "vehicle1", "vehicle2", "recorder"}
    assert "--config" in services["router"]["command"] and "quadsil.zenoh_router" in services["router"]["command"]
    for n in range(3):
        v = services[f"vehicle{n}"]
        argv = v["command"]
        assert argv[:2] == ["quadsil", "up"]
        args = launcher.build_parser().parse_args(argv[2:])
        assert launcher.check_args(args) is None
        assert args.instance == n and args.bind == "0.0.0.0" and args.zenoh_config == "/etc/quadsil/client.json5"
        assert v["environment"]["QUADSIL_INSTANCE"] == str(n)  # what the image's HEALTHCHECK probes
        api, gcs = ports.api_local_port(n), ports.gcs_local_port(n)
        # in the router's network namespace (Zenoh on 127.0.0.1 there), its ports published by the router service
        # on the host's loopback only
        assert v["network_mode"] == "service:router" and "ports" not in v
        assert {f"127.0.0.1:{api}:{api}/udp", f"127.0.0.1:{gcs}:{gcs}/udp"} <= set(services["router"]["ports"])
        assert v["depends_on"] == ["router"]
    assert all(p.startswith("127.0.0.1:") for p in services["router"]["ports"])
    assert services["recorder"]["network_mode"] == "service:router"
    rec = services["recorder"]["command"]
    assert rec[:2] == ["quadsil", "telemetry"] and "--record" in rec
    assert "recordings" in compose["volumes"]
    for mount in services["vehicle0"]["volumes"]:
        assert (DOCKER / mount.split(":")[0]).exists(), mount


def test_zenoh_configs_load_under_quadsils_rules():
    from quadsil_common.zenoh_config import load_config_file

    for name in ("router.json5", "client.json5"):
        load_config_file(DOCKER / "zenoh" / name)  # raises UnsafeZenohConfig: multicast on, implicit mode, ...
        text = (DOCKER / "zenoh" / name).read_text()
        # loopback only: the fleet shares one network namespace, so nothing listens on or dials another address
        assert re.findall(r"tcp/[^\"]+", text) == ["tcp/127.0.0.1:7447"], name


def test_dockerfile_is_multi_stage_non_root_with_healthcheck_and_expose():
    text = (DOCKER / "Dockerfile").read_text()
    build, runtime = _stages(text)
    assert build.startswith("python:3.11-slim AS build") and runtime.startswith("python:3.11-slim\n")
    assert "gcc" in build and "gcc" not in runtime and "apt-get" not in runtime  # no compilers at run time
    assert "COPY tests" not in text and "COPY benchmarks" not in text  # no tests in the image
    user = re.search(r"(?m)^USER (\S+)$", runtime).group(1)
    assert user not in ("root", "0")
    assert f"useradd --create-home --uid 10001 --shell /usr/sbin/nologin {user}" in runtime
    hc = re.search(r"(?ms)^HEALTHCHECK (.*?)\n\n", runtime).group(1)
    assert "healthcheck.py" in hc and '--instance "$QUADSIL_INSTANCE"' in hc
    exposed = re.search(r"(?m)^EXPOSE (.*)$", runtime).group(1).split()
    assert exposed == ["14580/udp", "18570/udp", "7447/tcp"]
    cmd = shlex.split(re.search(r'(?m)^CMD \["(.*)"\]$', runtime).group(1).replace('", "', " "))
    assert cmd[:2] == ["quadsil", "up"] and "--bind" not in cmd  # a non-loopback bind is opt-in, never the default
    assert launcher.check_args(launcher.build_parser().parse_args(cmd[2:])) is None
    ignored = (DOCKER / "Dockerfile.dockerignore").read_text().split()
    assert {"tests", ".venv", ".git", "out"} <= set(ignored)


class _FakeVehicle:
    """A UDP socket on 127.0.0.1 that answers a HEARTBEAT with system ``sysid``'s (or stays silent)."""

    def __init__(self, sysid: int, answer: bool):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((ports.LOCALHOST, 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.codec = new_codec(sysid, 1)
        self.answer = answer
        self.heard = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.is_set():
            try:
                data, addr = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            for m in self.codec.parse_buffer(data) or []:
                self.heard.append((m.get_type(), m.type, m.get_srcSystem()))
                if self.answer:
                    hb = self.codec.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3)
                    self.sock.sendto(hb.pack(self.codec), addr)

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


@pytest.mark.parametrize("answer", [True, False])
def test_healthcheck_probe(answer):
    hc = _healthcheck()
    fake = _FakeVehicle(sysid=3, answer=answer)
    try:
        t0 = time.monotonic()
        why = hc.probe(2, fake.port, timeout_s=1.0)
        elapsed = time.monotonic() - t0
    finally:
        fake.close()
    # the probe introduced itself as an onboard controller (never a GCS the failsafe would follow)
    assert fake.heard and fake.heard[0] == ("HEARTBEAT", mavlink.MAV_TYPE_ONBOARD_CONTROLLER, hc.PROBE_SYSID)
    if answer:
        assert why is None and elapsed < timing.wall_bound(1.0), timing.describe()
    else:
        assert why == f"no HEARTBEAT from system 3 on udp 127.0.0.1:{fake.port} within 1 s"
        assert 1.0 <= elapsed < 1.0 + timing.wall_bound(0.5), timing.describe()  # bounded by its timeout


def test_healthcheck_exit_codes(capsys):
    hc = _healthcheck()
    silent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    silent.bind((ports.LOCALHOST, 0))
    try:
        assert hc.main(["--instance", "0", "--port", str(silent.getsockname()[1]), "--timeout", "0.3"]) == 1
    finally:
        silent.close()
    assert "unhealthy: no HEARTBEAT from system 1" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        hc.main(["--instance", "201"])
    assert e.value.code == 2
