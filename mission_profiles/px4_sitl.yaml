# PX4 SITL (emulated or real): PX4 sends the offboard link to UDP 14540.
name: px4-sitl-box
vehicle:
  type: px4
  connection: udpin:0.0.0.0:14540
  system_id: 1
limits:
  max_forward_m_s: 1.0
  max_lateral_m_s: 0.5
  max_vertical_m_s: 0.5
  max_yaw_rate_rad_s: 0.6
  takeoff_altitude_m: 1.2
  min_altitude_m: 0.4
  max_altitude_m: 3.0
rates:
  setpoint_hz: 20
  control_hz: 10
  stale_command_s: 0.5
camera:
  type: rtp
  port: 5600
  width: 160
  height: 120
mission:
  success_radius_m: 0.5
  timeout_s: 120
sitl:
  scenario: box
  seed: 3
