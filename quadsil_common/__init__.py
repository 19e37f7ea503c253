"""Plumbing shared by the simulator, the autopilot and the scripts: MAVLink 2 set-up, ports, Zenoh config.

Nothing here knows about the vehicle; `simulator` and `autopilot` never import each other, only this.
"""
