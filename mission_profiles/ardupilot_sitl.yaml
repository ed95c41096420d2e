# ArduCopter SITL (emulated or real): SERIAL0 is a TCP server on 5760.
name: ardupilot-sitl-box
vehicle:
  type: ardupilot
  ardupilot_hold: BRAKE                     # holds position without the pilot; LOITER follows the sticks
  connection: tcp:127.0.0.1:5760
  autopilot_system_id: 1
limits:
  max_forward_m_s: 1.0
  max_lateral_m_s: 0.5
  max_vertical_m_s: 0.5
  max_yaw_rate_rad_s: 0.6
  takeoff_altitude_m: 1.2
rates:
  setpoint_hz: 20
  control_hz: 10
camera:
  type: rtp
  port: 5600
mission:
  success_radius_m: 0.5
  timeout_s: 120
sitl:
  scenario: box
  seed: 3
safety:                                     # see px4_sitl.yaml for every trigger and its defaults
  stop: {action: land, delay_s: 2.0}
  geofence: {radius_m: 12.0, ceiling_m: 4.0}
