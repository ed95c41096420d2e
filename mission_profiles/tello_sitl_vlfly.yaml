# The paper's setup in simulation: a DJI Tello (emulated: `vlfly sim --vehicle tello`) flown by
# the VLFly planner on its own camera (raw H.264 on UDP 11111), steered by `rc` sticks. The Tello
# reports no position: the companion dead-reckons one from its velocities, and the geofence is
# shrunk by twice that estimate's uncertainty (safety.position.max_uncertainty_m bounds it).
# `vlfly demo --profile this` records the route with the simulator's expert first.
# On a real Tello: join its Wi-Fi, set vehicle.host 192.168.10.1 (the default; ports 8889/8890),
# measure the sticks with `vlfly tello calibrate` and put the result under vehicle.calibration.
name: tello-sitl-box-vlfly
vehicle:
  type: tello
  host: 127.0.0.1
  command_port: 8889
  state_port: 8890
  heartbeat_timeout_s: 1.0           # state datagrams come at 10 Hz: a second without is a lost link
  keepalive_s: 5.0                   # the drone lands by itself 15 s after the last command
  calibration:                       # `vlfly tello calibrate` measures these
    rc_per_m_s: 100.0                # rc units per m/s (forward/back, left/right)
    rc_per_m_s_vertical: 100.0
    rc_per_rad_s: 57.3               # 100 deg/s at full stick
    dead_band: 5
limits:
  max_forward_m_s: 1.0
  max_lateral_m_s: 0.5
  max_vertical_m_s: 0.5
  max_yaw_rate_rad_s: 0.6
  takeoff_altitude_m: 1.2            # `takeoff` climbs to ~0.8 m, then `up 40`
  min_altitude_m: 0.4
  max_altitude_m: 3.0
rates:
  setpoint_hz: 20                    # `rc` datagrams
  control_hz: 20
  stale_command_s: 0.5
camera:
  type: tello
  port: 11111
mission:
  success_radius_m: 0.5
  timeout_s: 120
sitl:
  scenario: box
  seed: 3
grounding:
  encoder:
    type: embedding
  retriever:
    type: imagenet_conse
  min_top1_p: 0.9          # the operating curve's choice (models/retrieval/MODEL_CARD.md)
  min_margin: 0.2
  on_ambiguous: refuse
planner:
  type: vint
  close_threshold: 5.0
  goal_threshold: 0.5
  goal_stop_waypoint: 0.3
  goal_stop_plans: 1
  takeoff_scan: true
  mirror_average: true
  radius: 2
  waypoint_index: 2
  max_frame_age_s: 0.5
safety:
  stop: {action: land, delay_s: 2.0}       # a Tello has no hold of its own worth handing to
  geofence: {radius_m: 12.0, ceiling_m: 4.0}
  position: {max_uncertainty_m: 2.0}       # dead reckoning: land once 1-sigma passes 2 m
operator:
  mavlink: {enabled: false}                # no MAVLink on a Tello: the MQTT link is the operator's
