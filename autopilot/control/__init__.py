"""The autopilot's controllers (seed paper Sections 3-5): pure jitted blocks and the Controller chaining them.

Blocks: td (Eq. 25), position_smc (Eqs. 18-24), attitude_ref (Eqs. 26-32, NED), backstepping (Eqs. 33-52),
pid (baseline), se3 (the geometric SE(3) baseline, Lee et al. 2010), allocation (Eq. 15), motor (Eq. 12), nominal
(Table 2), gains (every gain, presets).
"""

from autopilot.control.controller import Controller, make_controller
from autopilot.control.gains import KINDS, PARAMS, Gains, gains_from_params, make_gains, preset_values
from autopilot.control.nominal import NominalModel
from autopilot.control.types import Command, Measurement, Reference, measurement

__all__ = [
    "KINDS",
    "PARAMS",
    "Command",
    "Controller",
    "Gains",
    "Measurement",
    "NominalModel",
    "Reference",
    "gains_from_params",
    "make_controller",
    "make_gains",
    "measurement",
    "preset_values",
]
