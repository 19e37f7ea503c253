"""Default ports per instance N, PX4 SITL style. Everything binds and sends on 127.0.0.1 only."""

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
