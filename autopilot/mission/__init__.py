"""The autopilot's mission subsystem, pure and socket-free (docs/contracts.md "Mission subsystem").

- :mod:`.plan` — :class:`MissionItem` (as received in MISSION_ITEM_INT), :func:`validate_item` →
  MAV_MISSION_RESULT, :class:`Plans` (mission / fence / rally stores with opaque ids).
- :mod:`.protocol` — :class:`MissionServer`, the vehicle side of the MAVLink mission protocol; ``send``
  injected.
- :mod:`.executor` — pure ``step(now_s, vehicle, plan, state, params) -> (Setpoint, ExecState, events)``
  producing the paper's constant-speed piecewise-linear P_d(t), plus the standalone takeoff / land / RTL /
  reposition helpers.
- :mod:`.files` — QGC ``.plan`` and ``QGC WPL 110`` files, and the paper's rectangular missions.
"""

from .executor import (
    Action,
    ActionComplete,
    CurrentChanged,
    ExecState,
    HomeRequested,
    ItemReached,
    ItemSkipped,
    Landed,
    MissionComplete,
    MissionError,
    MissionParams,
    Phase,
    Setpoint,
    VehicleView,
    mission_state,
    step,
)
from .files import PlanFile, read_mission_file, rectangle_mission
from .plan import MissionItem, MissionLimits, Plan, Plans, validate_item
from .protocol import (
    Ignored,
    MissionServer,
    PlanCleared,
    PlanReplaced,
    SetCurrent,
    SetCurrentRejected,
    TransferFailed,
    mission_current_message,
)

__all__ = [
    "Action",
    "ActionComplete",
    "CurrentChanged",
    "ExecState",
    "HomeRequested",
    "Ignored",
    "ItemReached",
    "ItemSkipped",
    "Landed",
    "MissionComplete",
    "MissionError",
    "MissionItem",
    "MissionLimits",
    "MissionParams",
    "MissionServer",
    "Phase",
    "Plan",
    "PlanCleared",
    "PlanFile",
    "PlanReplaced",
    "Plans",
    "SetCurrent",
    "SetCurrentRejected",
    "Setpoint",
    "TransferFailed",
    "VehicleView",
    "mission_current_message",
    "mission_state",
    "read_mission_file",
    "rectangle_mission",
    "step",
    "validate_item",
]
