"""Emulated PX4 and ArduCopter autopilots that speak MAVLink over real sockets.

`base` (the `EmulatedAutopilot` both are made from) composed of `server` (links, dispatch,
COMMAND_LONG/ACK, the PARAM protocol, stream scheduling), `airframe` (vehicle state, arming,
the physics hookup) and `telemetry` (message contents); `protocol` (MAVLink names), `setpoints`
(SET_POSITION_TARGET decoding, velocity limits), `streams` (stream sets and schedules); `px4`
(with `px4_modes`), `ardupilot` (mode machines), `params` (parameter tables), `transport`
(UDP/TCP links), `runner` (factories, real-time loop).
Run one with `python -m sitl.autopilot --vehicle px4`.
"""
