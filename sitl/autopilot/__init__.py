"""Emulated PX4 and ArduCopter autopilots that speak MAVLink over real sockets.

`base` (shared core), `px4`, `ardupilot` (mode machines), `params` (parameter tables),
`transport` (UDP/TCP links), `runner` (factories, real-time loop), `testing` (process and
pymavlink-peer helpers for tests). Run one with `python -m sitl.autopilot --vehicle px4`.
"""
