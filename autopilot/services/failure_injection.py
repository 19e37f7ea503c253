"""MAV_CMD_INJECT_FAILURE (420): PX4's failure injection, gated by SYS_FAILURE_EN (docs/failsafes.md#faults).

param1 = ``FAILURE_UNIT``, param2 = ``FAILURE_TYPE``, param3 = instance (0 = all). Answers: DENIED while
``SYS_FAILURE_EN`` = 0 (PX4's MAVLink receiver) or for bad parameters, UNSUPPORTED for a unit/type pair not
implemented, ACCEPTED otherwise; ``FAILURE_TYPE_OK`` clears a unit.

Where each fault happens:

- motors and sensors (gyro, accel, mag, baro, GPS) in the simulator: the command is forwarded over the HIL link as a
  ``COMMAND_INT`` stamped with the simulated time it applies from — two control periods after the last answered
  step, so that in lockstep it reaches the simulator before that step's set (docs/mavlink.md#simulator-link-hil);
  it is resent every :data:`RETRY_S` (wall) until the simulator's COMMAND_ACK, at most :data:`RETRIES` times, and
  a refusal or silence is said in a STATUSTEXT. The table of what the simulator implements is
  :data:`SIM_SUPPORTED` (the same as ``simulator.faults.SUPPORTED``, checked by tests/test_failure_injection.py);
- battery in the autopilot's battery model: OFF = the charge reads empty, WRONG = half of what remains is gone at
  once (a sudden drop); OK gives the injected loss back;
- MAVLink signal: OFF = the vehicle stops sending on its GCS links (instance 1 = GCS link, 2 = API link, 0 =
  both) once this command's ACK is out; it still listens, so INJECT_FAILURE(105, OK) brings the link back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.commander import ACCEPTED, Decision, denied
from quadsil_common.mav import mavlink as M

INJECT_FAILURE = M.MAV_CMD_INJECT_FAILURE
GYRO, ACCEL, MAG, BARO, GPS = (
    M.FAILURE_UNIT_SENSOR_GYRO, M.FAILURE_UNIT_SENSOR_ACCEL, M.FAILURE_UNIT_SENSOR_MAG,
    M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_UNIT_SENSOR_GPS,
)
MOTOR, BATTERY, MAVLINK_SIGNAL = (
    M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL,
)
OK, OFF, STUCK, GARBAGE, WRONG, SLOW = (
    M.FAILURE_TYPE_OK, M.FAILURE_TYPE_OFF, M.FAILURE_TYPE_STUCK, M.FAILURE_TYPE_GARBAGE, M.FAILURE_TYPE_WRONG,
    M.FAILURE_TYPE_SLOW,
)
UNIT_NAMES = {GYRO: "gyro", ACCEL: "accel", MAG: "mag", BARO: "baro", GPS: "gps", MOTOR: "motor",
              BATTERY: "battery", MAVLINK_SIGNAL: "mavlink signal"}
TYPE_NAMES = {OK: "ok", OFF: "off", STUCK: "stuck", GARBAGE: "garbage", WRONG: "wrong", SLOW: "slow"}
SIM_SUPPORTED = frozenset(
    {(u, OK) for u in (GYRO, ACCEL, MAG, BARO, GPS, MOTOR)}
    | {(GYRO, STUCK), (GYRO, GARBAGE), (ACCEL, STUCK), (ACCEL, GARBAGE), (MAG, OFF), (MAG, STUCK),
       (BARO, OFF), (BARO, STUCK), (GPS, OFF), (GPS, STUCK), (GPS, WRONG), (MOTOR, OFF), (MOTOR, STUCK),
       (MOTOR, SLOW)}
)
LOCAL_SUPPORTED = frozenset({(BATTERY, OK), (BATTERY, OFF), (BATTERY, WRONG), (MAVLINK_SIGNAL, OK),
                             (MAVLINK_SIGNAL, OFF)})
INSTANCES = {MOTOR: 4, MAVLINK_SIGNAL: 2}  # the others: one
LINK_OF_INSTANCE = {1: "gcs", 2: "api"}
APPLY_AFTER_PERIODS = 2  # a forwarded fault applies this many control periods after the last answered step
RETRY_S = 0.25
RETRIES = 4


def describe(unit: int, ftype: int, instance: int) -> str:
    which = "" if instance == 0 else f" {instance}"
    return f"{UNIT_NAMES.get(unit, f'unit {unit}')}{which} {TYPE_NAMES.get(ftype, f'type {ftype}')}"


@dataclass
class _Forwarded:
    params: tuple  # unit, type, instance
    x: int
    y: int
    sent_s: float
    tries: int = 1


class _QuietLink:
    """A link that sends nothing while quiet (the MAVLink-signal fault); frames dropped are counted."""

    def __init__(self, link) -> None:
        self.link = link
        self.send = link._sendto  # the link's own send, restored when the fault clears
        self.dropped = 0

    def quiet(self) -> None:
        self.link.flush_batches()  # what was sent before the fault took effect (its ACK among it) goes out
        self.link._sendto = self._drop

    def restore(self) -> None:
        self.link._sendto = self.send

    def _drop(self, buf, addr, frames: int) -> None:
        self.dropped += frames


class FailureInjection:
    """The INJECT_FAILURE handler and the faults it keeps: ``prm`` the parameters, ``hil`` the HIL link
    (:class:`autopilot.hil_link.HilLink`), ``links`` the GCS links, ``battery()`` the battery model,
    ``say(severity, text)`` a STATUSTEXT, ``sim_alive()`` the simulator watchdog, ``queue_empty()`` whether the
    outbox has sent everything (the quiet link starts only then, after the ACK)."""

    def __init__(self, prm, hil, links, battery, say, sim_alive, queue_empty, period_usec: int, clock):
        self.prm, self.hil, self.battery, self.say = prm, hil, battery, say
        self.sim_alive, self.queue_empty, self.period_usec, self.clock = sim_alive, queue_empty, period_usec, clock
        self.links = {link.name: _QuietLink(link) for link in links}
        self.active: dict[tuple[int, int], int] = {}  # (unit, instance) -> type, of faults injected and not cleared
        self._pending: list[_Forwarded] = []
        self._quiet_due: set[str] = set()  # links to make quiet once the outbox is empty
        self._battery_loss_mah = 0.0
        self.injected = 0

    @property
    def summary(self) -> list[str]:
        """The faults in effect, e.g. ``["motor 1 off"]`` (the Zenoh status record)."""
        return [describe(u, t, i) for (u, i), t in sorted(self.active.items())]

    def handle(self, p1: float, p2: float, p3: float) -> Decision:
        if int(self.prm["SYS_FAILURE_EN"]) != 1:
            return denied("disabled (SYS_FAILURE_EN = 0)")
        for name, v in (("param1 (unit)", p1), ("param2 (type)", p2), ("param3 (instance)", p3)):
            if not (math.isfinite(v) and v == int(v) and 0 <= v < 2**16):
                return denied(f"{name} must be an integer >= 0")
        unit, ftype, instance = int(p1), int(p2), int(p3)
        if (unit, ftype) not in SIM_SUPPORTED | LOCAL_SUPPORTED:
            return Decision(M.MAV_RESULT_UNSUPPORTED, f"{describe(unit, ftype, 0)} not implemented")
        n = INSTANCES.get(unit, 1)
        if instance > n:
            return denied(f"{UNIT_NAMES[unit]} instance {instance}: 1..{n} (0 = all)")
        if unit == BATTERY:
            self._battery(ftype)
        elif unit == MAVLINK_SIGNAL:
            self._signal(ftype, instance)
        else:
            if not self.sim_alive():
                return Decision(M.MAV_RESULT_TEMPORARILY_REJECTED, "no simulator link")
            self._forward(unit, ftype, instance)
        self._remember(unit, ftype, instance)
        self.injected += 1
        self.say(M.MAV_SEVERITY_WARNING if ftype != OK else M.MAV_SEVERITY_INFO,
                 f"Failure injected: {describe(unit, ftype, instance)}")
        return ACCEPTED

    def _remember(self, unit: int, ftype: int, instance: int) -> None:
        n = INSTANCES.get(unit, 1)
        which = (0,) if n == 1 else range(1, n + 1) if instance == 0 else (instance,)  # one instance: no number
        for i in which:
            if ftype == OK:
                self.active.pop((unit, i), None)
            else:
                self.active[(unit, i)] = ftype

    # --- where the faults happen ------------------------------------------------------------------------------
    def _forward(self, unit: int, ftype: int, instance: int) -> None:
        t = max(self.hil.last_answered_usec, 0) + APPLY_AFTER_PERIODS * self.period_usec
        f = _Forwarded((unit, ftype, instance), t // 1_000_000, t % 1_000_000, self.clock())
        self.hil.send_command(INJECT_FAILURE, f.params, f.x, f.y)
        self._pending.append(f)

    def _battery(self, ftype: int) -> None:
        b = self.battery()
        if ftype == OK:
            b.inject_loss(-self._battery_loss_mah)
            self._battery_loss_mah = 0.0
            return
        capacity = self.prm["BAT1_CAPACITY"]
        left = max(capacity - b.state.consumed_mah, 0.0)
        loss = left if ftype == OFF else 0.5 * left
        b.inject_loss(loss)
        self._battery_loss_mah += loss

    def _signal(self, ftype: int, instance: int) -> None:
        names = list(LINK_OF_INSTANCE.values()) if instance == 0 else [LINK_OF_INSTANCE[instance]]
        for name in names:
            if ftype == OK:
                self._quiet_due.discard(name)
                self.links[name].restore()
            else:
                self._quiet_due.add(name)

    # --- between steps --------------------------------------------------------------------------------------
    def tick(self, wall_s: float) -> None:
        """The simulator's answers, retries, and a quiet link once its last message (the ACK) is out."""
        if self._quiet_due and self.queue_empty():
            for name in self._quiet_due:
                self.links[name].quiet()
            self._quiet_due.clear()
        acks = self.hil.command_acks
        if acks:
            self.hil.command_acks = []
            for command, result, stamp in acks:
                f = next((f for f in self._pending if (f.x * 1_000_000 + f.y) % 2**31 == stamp), None)
                if command != INJECT_FAILURE or f is None:
                    continue  # a second answer (to a retry), or not ours
                self._pending.remove(f)
                if result != M.MAV_RESULT_ACCEPTED:
                    self._remember(f.params[0], OK, f.params[2])
                    self.say(M.MAV_SEVERITY_WARNING, f"Simulator refused failure {describe(*f.params)}")
        for f in list(self._pending):
            if wall_s - f.sent_s < RETRY_S:
                continue
            if f.tries >= RETRIES:
                self._pending.remove(f)
                self.say(M.MAV_SEVERITY_WARNING, f"Simulator did not confirm failure {describe(*f.params)}")
                continue
            f.tries += 1
            f.sent_s = wall_s
            self.hil.send_command(INJECT_FAILURE, f.params, f.x, f.y)

    def dropped(self) -> dict[str, int]:
        return {name: q.dropped for name, q in self.links.items()}
