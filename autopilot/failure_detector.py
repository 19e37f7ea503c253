"""Failure detector: an attitude beyond FD_FAIL_R / FD_FAIL_P for their trigger times, and what the commander does.

PX4's ``FailureDetector`` (docs/failsafes.md#faults): while armed, roll beyond ``FD_FAIL_R`` degrees for
``FD_FAIL_R_TTRI`` seconds sets the roll flag, pitch beyond ``FD_FAIL_P`` for ``FD_FAIL_P_TTRI`` the pitch flag
(a flag clears as soon as its angle is back within the limit; 0 disables a check). Either is a *critical
failure*, latched until disarming, whose action is PX4's (``failsafe.cpp``): within ``COM_SPOOLUP_TIME`` +
``COM_LKDOWN_TKO`` of arming the vehicle disarms (lockdown); later it terminates if ``CBRK_FLIGHTTERM`` = 0;
otherwise it is reported only. Pure: the time, the attitude and the parameters are arguments.

A motor that does not follow its command: PX4 compares ESC telemetry with the commanded throttle
(``FD_ACT_EN``, ``FD_ACT_MOT_THR``, ``FD_ACT_MOT_TOUT``); quadsil's simulator sends the rotor speeds (RAW_RPM, 10
Hz) instead of ESC currents, so a motor commanded at least ``FD_ACT_MOT_THR`` whose rotor turns slower than
``FD_ACT_MOT_RAT`` × the nominal steady speed of its command (Eq. 12) for ``FD_ACT_MOT_TOUT`` ms has failed
(latched until disarming). It is reported, not acted on (PX4's ``COM_ACT_FAIL_ACT`` is not implemented).

Position (:class:`PositionCheck`): a horizontal position is known while a 3-D GPS fix — on the EKF
(``EKF2_EN`` = 1), an accepted position fusion — is at most ``POSITION_TIMEOUT_S`` old in simulated time (PX4's
EKF dead-reckons ``EKF2_NOAID_TOUT`` = 5 s before it drops its position). The flight acts on the change
(``Flight.position_update``, docs/failsafes.md#position-loss).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from enum import Enum

from autopilot.control.nominal import NominalModel, steady_speed_rad_s

# PX4 vehicle_status.failure_detector_status bits.
FAILURE_ROLL = 1
FAILURE_PITCH = 2
FAILURE_MOTOR = 128
FLAG_NAMES = {FAILURE_ROLL: "roll", FAILURE_PITCH: "pitch"}
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


class Action(Enum):
    """What the commander is to do about a critical failure."""

    NONE = "none"
    REPORT = "report"  # CBRK_FLIGHTTERM set: a warning only
    LOCKDOWN = "lockdown"  # early after arming: disarm
    TERMINATE = "terminate"


class _Hysteresis:
    """True once the condition has held for ``time_s``; false as soon as it does not (PX4's
    ``systemlib::Hysteresis`` with a delay from false to true only)."""

    __slots__ = ("since_s", "state")

    def __init__(self) -> None:
        self.since_s: float | None = None
        self.state = False

    def update(self, now_s: float, condition: bool, time_s: float) -> bool:
        if not condition:
            self.since_s, self.state = None, False
        else:
            if self.since_s is None:
                self.since_s = now_s
            self.state = now_s - self.since_s >= time_s - 1e-6  # float32 parameters: to the µs
        return self.state


POSITION_TIMEOUT_S = 5.0  # PX4 EKF2_NOAID_TOUT: how long the position outlives the last GPS fix
GPS_FIX_3D = 3  # MAVLink GPS_FIX_TYPE_3D_FIX


class PositionCheck:
    """Whether a horizontal position is known (module docstring); known until a GPS fix has been seen once (a
    vehicle without GPS messages, as the in-process tests, flies on its state)."""

    def __init__(self) -> None:
        self.last_fix_s: float | None = None

    def update(self, now_s: float, fix, ekf=None) -> bool:
        """``fix``: the latest HIL_GPS (None: none yet), ``ekf``: the running EKF when ``EKF2_EN`` = 1."""
        if fix is not None and fix.fix_type >= GPS_FIX_3D:
            t = fix.time_usec * 1e-6
            if self.last_fix_s is None or t > self.last_fix_s:
                self.last_fix_s = t
        if self.last_fix_s is None:
            return True
        if ekf is not None and ekf.aligned:
            from autopilot.estimator.fusion import S_POS_FUSED_T

            return now_s - float(ekf.st[S_POS_FUSED_T]) <= POSITION_TIMEOUT_S
        return now_s - self.last_fix_s <= POSITION_TIMEOUT_S


class FailureDetector:
    """The flags (:attr:`status`, PX4 bits) and the latched critical failure of one arming."""

    def __init__(self, nominal: NominalModel | None = None) -> None:
        self.nominal = nominal if nominal is not None else NominalModel()
        self.status = 0
        self.motors_failed = 0  # bit i: motor i + 1 (latched until disarmed)
        self._motor = [_Hysteresis() for _ in range(4)]
        self.critical = False  # latched until disarmed
        self.critical_at_s = math.nan
        self.angles_deg = (0.0, 0.0)  # roll, pitch at the latest update
        self._roll = _Hysteresis()
        self._pitch = _Hysteresis()
        if not hasattr(self, "position"):  # kept by reset(): the GPS history does not end at disarming
            self.position = PositionCheck()

    @property
    def flags(self) -> list[str]:
        motors = [f"motor {i + 1}" for i in range(4) if self.motors_failed >> i & 1]
        return [name for bit, name in FLAG_NAMES.items() if self.status & bit] + motors

    def reset(self) -> None:
        self.__init__(self.nominal)

    def nominal_rpm(self, cmd: float) -> float:
        """The steady rotor speed (rpm) of a nominal motor at voltage ``cmd · v_max`` (Eq. 12)."""
        n = self.nominal
        v = min(max(cmd, 0.0), 1.0) * n.v_max_v
        return steady_speed_rad_s(v, n.k_e_v_s, n.k_m_v_s, n.r_dc_ohm, n.d_nm_s2) * RPM_PER_RAD_S if v > 0 else 0.0

    def update_motors(self, now_s: float, rpm, motor_cmd, armed: bool, prm: Mapping[str, float]) -> list[int]:
        """A new rotor-speed report (rpm of motors 1..4) against the motor command: the motors (1..4) found failed
        now (module doc)."""
        if not armed or int(prm["FD_ACT_EN"]) != 1:
            return []
        thr, ratio, tout_s = prm["FD_ACT_MOT_THR"], prm["FD_ACT_MOT_RAT"], prm["FD_ACT_MOT_TOUT"] * 1e-3
        new = []
        for i in range(4):
            u = float(motor_cmd[i])
            slow = u >= thr and float(rpm[i]) < ratio * self.nominal_rpm(u)
            if self._motor[i].update(now_s, slow, tout_s) and not self.motors_failed >> i & 1:
                self.motors_failed |= 1 << i
                new.append(i + 1)
        return new

    def update(self, now_s: float, euler_rad, armed: bool, armed_at_s: float, prm: Mapping[str, float]) -> Action:
        """One control step: ``euler_rad`` = (φ, θ, ψ) of the state the vehicle flies on (None: no state). The
        action to take now — only on the step the critical failure is first detected, else NONE."""
        if not armed:
            if self.status or self.critical or self.motors_failed:
                self.reset()
            return Action.NONE
        if euler_rad is None:
            return Action.NONE
        roll = math.degrees(abs(float(euler_rad[0])))
        pitch = math.degrees(abs(float(euler_rad[1])))
        self.angles_deg = (roll, pitch)
        max_r, max_p = prm["FD_FAIL_R"], prm["FD_FAIL_P"]
        status = 0
        if self._roll.update(now_s, max_r > 0 and roll > max_r, prm["FD_FAIL_R_TTRI"]):
            status |= FAILURE_ROLL
        if self._pitch.update(now_s, max_p > 0 and pitch > max_p, prm["FD_FAIL_P_TTRI"]):
            status |= FAILURE_PITCH
        self.status = status
        if not status or self.critical:
            return Action.NONE
        self.critical, self.critical_at_s = True, now_s
        return action_for(now_s, armed_at_s, prm)

    def describe(self) -> str:
        roll, pitch = self.angles_deg
        which = " and ".join(self.flags)
        return f"{which} (roll {roll:.0f} deg, pitch {pitch:.0f} deg)"


def action_for(now_s: float, armed_at_s: float, prm: Mapping[str, float]) -> Action:
    """PX4 ``failsafe.cpp``: disarm within the spool-up and takeoff lockdown window after arming; else terminate
    if the flight-termination breaker allows it (CBRK_FLIGHTTERM = 0); else only report."""
    window_s = prm["COM_SPOOLUP_TIME"] + prm["COM_LKDOWN_TKO"]
    if math.isfinite(armed_at_s) and now_s < armed_at_s + window_s:
        return Action.LOCKDOWN
    if int(prm["CBRK_FLIGHTTERM"]) == 0:
        return Action.TERMINATE
    return Action.REPORT
