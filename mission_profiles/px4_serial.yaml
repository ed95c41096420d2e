# A real PX4 flight controller on the companion's serial port (TELEM2, MAV_1_CONFIG = TELEM 2,
# MAV_1_MODE = Onboard, SER_TEL2_BAUD = 921600), camera on the companion's USB port.
name: px4-real-serial
vehicle:
  type: px4
  connection: /dev/ttyACM0
  baud: 921600
  autopilot_system_id: 1
limits:
  max_forward_m_s: 0.5
  max_lateral_m_s: 0.3
  max_vertical_m_s: 0.3
  max_yaw_rate_rad_s: 0.6
  takeoff_altitude_m: 2.0                   # PX4 ends AUTO.TAKEOFF within NAV_MC_ALT_RAD (0.8 m)
  min_altitude_m: 0.8
  max_altitude_m: 3.0
rates:
  setpoint_hz: 20
  control_hz: 10
  stale_command_s: 0.5
camera:
  type: opencv
  source: 0
mission:
  goal: {north_m: 3.0, east_m: 0.0}
  success_radius_m: 0.5
  timeout_s: 60
safety:                                     # see px4_sitl.yaml for every trigger and its defaults
  stop: {action: land, delay_s: 2.0}
  geofence: {radius_m: 8.0, ceiling_m: 3.5}
  battery: {min_remaining_pct: 30, action: land, delay_s: 1.0}
