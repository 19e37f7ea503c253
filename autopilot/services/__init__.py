"""The vehicle's MAVLink services, one module per protocol (MAVLink devguide "services"):

- ``identity``: HEARTBEAT, AUTOPILOT_VERSION, PROTOCOL_VERSION, PING, TIMESYNC (checklist §1);
- ``commands``: COMMAND_LONG / COMMAND_INT → exactly one COMMAND_ACK each (§3);
- ``parameters``: PARAM_REQUEST_LIST / _READ / PARAM_SET (§4);
- ``streams``: telemetry messages, their default rates per link, SET/GET_MESSAGE_INTERVAL, REQUEST_MESSAGE
  (§5).

Services build message objects and hand them to the runtime's ``send``/``broadcast``; they own no sockets.
"""
