"""Standard modes: AVAILABLE_MODES, CURRENT_MODE, AVAILABLE_MODES_MONITOR and MAV_CMD_DO_SET_STANDARD_MODE.

As PX4 (≥ 1.15) presents them (docs/mavlink.md#standard-modes): every mode the vehicle has is listed, index
1..N in a fixed order; a mode with a MAVLink standard mode carries its number and an empty name (the GCS names
it), the others (Hold, Offboard) standard mode 0 and their PX4 name. The list never changes while the vehicle
runs, so the monitor's ``seq`` is constant. DO_SET_STANDARD_MODE maps back to the PX4 mode and goes through the
same mode request as DO_SET_MODE; a standard mode this vehicle lacks is FAILED (PX4 Commander).
"""

from __future__ import annotations

import math

from autopilot.commander import Mode
from quadsil_common.mav import mavlink

M = mavlink

# The MAVLink standard mode of each PX4 mode that has one (PX4 standard_modes.md; Return is SAFE_RECOVERY)
STANDARD_OF: dict[Mode, int] = {
    Mode.POSCTL: M.MAV_STANDARD_MODE_POSITION_HOLD,
    Mode.ALTCTL: M.MAV_STANDARD_MODE_ALTITUDE_HOLD,
    Mode.RTL: M.MAV_STANDARD_MODE_SAFE_RECOVERY,
    Mode.MISSION: M.MAV_STANDARD_MODE_MISSION,
    Mode.LAND: M.MAV_STANDARD_MODE_LAND,
    Mode.TAKEOFF: M.MAV_STANDARD_MODE_TAKEOFF,
}
MODE_OF: dict[int, Mode] = {std: mode for mode, std in STANDARD_OF.items()}
# The listing order: index k (1-based) is ORDER[k - 1]
ORDER: tuple[Mode, ...] = (Mode.POSCTL, Mode.ALTCTL, Mode.MISSION, Mode.HOLD, Mode.RTL, Mode.LAND, Mode.TAKEOFF,
                           Mode.OFFBOARD)
# Offboard is entered by a setpoint stream from a companion or API, not from a GCS's mode menu
PROPERTIES: dict[Mode, int] = {Mode.OFFBOARD: M.MAV_MODE_PROPERTY_ADVANCED}
MONITOR_SEQ = 1  # the list is fixed for the life of the process


def available_mode(index: int):
    """AVAILABLE_MODES for ``index`` (1..N), or None if there is no such index."""
    if not 1 <= index <= len(ORDER):
        return None
    mode = ORDER[index - 1]
    std = STANDARD_OF.get(mode, M.MAV_STANDARD_MODE_NON_STANDARD)
    return M.MAVLink_available_modes_message(
        number_modes=len(ORDER),
        mode_index=index,
        standard_mode=std,
        custom_mode=mode.custom_mode,
        properties=PROPERTIES.get(mode, 0),
        mode_name=b"" if std else mode.label.encode(),
    )


def available_modes(index: int) -> list:
    """REQUEST_MESSAGE(AVAILABLE_MODES, param2 = index): 0 = every mode, one message each; else that one."""
    if index == 0:
        return [available_mode(k) for k in range(1, len(ORDER) + 1)]
    one = available_mode(index)
    return [] if one is None else [one]


def current_mode(commander):
    """CURRENT_MODE: the active mode (the intended one is the same: quadsil switches at once or refuses)."""
    mode = commander.mode
    return M.MAVLink_current_mode_message(
        standard_mode=STANDARD_OF.get(mode, M.MAV_STANDARD_MODE_NON_STANDARD),
        custom_mode=mode.custom_mode,
        intended_custom_mode=mode.custom_mode,
    )


def available_modes_monitor():
    return M.MAVLink_available_modes_monitor_message(seq=MONITOR_SEQ)


def mode_for_standard(standard_mode: float) -> Mode | None:
    """The PX4 mode behind a MAV_STANDARD_MODE (param1 of DO_SET_STANDARD_MODE), None if this vehicle has none."""
    if not math.isfinite(standard_mode) or standard_mode != int(standard_mode):
        return None
    return MODE_OF.get(int(standard_mode))
