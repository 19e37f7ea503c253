"""Where vehicle instance N lives, PX4 SITL style: its default ports, bind address and home (and their env names).

Everything binds and sends on 127.0.0.1 unless the user names another address (``--bind``, docs/testing.md).
"""

from __future__ import annotations

import ipaddress
import math
import os
from collections.abc import Mapping

LOCALHOST = "127.0.0.1"


def hil_port(instance: int) -> int:
    """UDP port the simulator binds for the HIL link (PX4: 4560+N)."""
    return 4560 + instance


def gcs_remote_port(instance: int) -> int:  # noqa: ARG001 - all instances send to the one GCS port, like PX4
    """Where the vehicle sends its GCS link (QGC/MAVProxy listen here)."""
    return 14550


def gcs_local_port(instance: int) -> int:
    """Port the vehicle binds for its GCS link (PX4: 18570+N)."""
    return 18570 + instance


def api_remote_port(instance: int) -> int:
    """Where the vehicle sends its offboard/API link (MAVSDK, pymavlink scripts listen here; PX4: 14540+N)."""
    return 14540 + instance


def api_local_port(instance: int) -> int:
    """Port the vehicle binds for its API link (PX4: 14580+N)."""
    return 14580 + instance


def system_id(instance: int) -> int:
    return 1 + instance


ZENOH_ROUTER_PORT = 7447


# PX4 SITL's environment names (docs/testing.md#launch-options): the speed factor and the home position.
SPEED_ENV = "PX4_SIM_SPEED_FACTOR"
HOME_ENV = ("PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT")


def parse_home(text: str) -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` (degrees, degrees, metres AMSL) -> a tuple; ValueError saying what is wrong."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise ValueError(f"home must be LAT,LON,ALT (three numbers), got {text!r}")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"home must be LAT,LON,ALT (three numbers), got {text!r}") from None
    if not -90.0 <= lat <= 90.0:
        raise ValueError(f"home latitude must be in [-90, 90] degrees, got {lat!r}")
    if not -180.0 <= lon <= 180.0:
        raise ValueError(f"home longitude must be in [-180, 180] degrees, got {lon!r}")
    if not (math.isfinite(alt) and -500.0 <= alt <= 10000.0):
        raise ValueError(f"home altitude must be in [-500, 10000] m AMSL, got {alt!r}")
    return lat, lon, alt


def home_from_env(env: Mapping[str, str] | None = None) -> str | None:
    """``"LAT,LON,ALT"`` from PX4_HOME_LAT/LON/ALT (all three, or none: ValueError), or None when unset."""
    env = os.environ if env is None else env
    values = [env.get(name, "").strip() for name in HOME_ENV]
    if not any(values):
        return None
    if not all(values):
        missing = [n for n, v in zip(HOME_ENV, values, strict=True) if not v]
        raise ValueError(f"{', '.join(HOME_ENV)} go together: {', '.join(missing)} missing")
    text = ",".join(values)
    parse_home(text)
    return text


def speed_from_env(default: float = 1.0, env: Mapping[str, str] | None = None) -> float:
    """PX4_SIM_SPEED_FACTOR as a finite number >= 0 (0 = as fast as possible), else ``default``; ValueError."""
    env = os.environ if env is None else env
    text = env.get(SPEED_ENV, "").strip()
    if not text:
        return default
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{SPEED_ENV} must be a number >= 0, got {text!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise ValueError(f"{SPEED_ENV} must be a finite number >= 0, got {text!r}")
    return v


def parse_bind(text: str) -> str:
    """An IPv4 address to bind the user-facing sockets to (``--bind``; default 127.0.0.1); ValueError otherwise.

    Only an address is accepted, not a host name: what is exposed must be what the user wrote."""
    try:
        return str(ipaddress.IPv4Address(str(text).strip()))
    except ValueError:
        raise ValueError(f"bind address must be an IPv4 address such as 127.0.0.1 or 0.0.0.0, got {text!r}") from None
