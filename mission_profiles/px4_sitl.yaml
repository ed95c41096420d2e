# PX4 SITL (emulated or real): PX4 sends the offboard link to UDP 14540.
name: px4-sitl-box
vehicle:
  type: px4
  connection: udpin:0.0.0.0:14540
  autopilot_system_id: 1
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
grounding:
  # instruction: "fly to the coffee cup"   # or pass --instruction on the command line
  encoder:
    type: embedding          # embedding | llama_cpp | openai | transformers | none
    # type: openai
    # base_url: http://127.0.0.1:11434/v1   # e.g. Ollama; key from VLFLY_LLM_API_KEY
    # model: llama3:8b-instruct
  retriever:
    type: imagenet_conse     # imagenet_conse | open_clip | hf_clip
    # type: open_clip
    # model: ViT-B-32
    # pretrained: /path/to/open_clip_vit_b_32.pt
  # pool: /path/to/goal/images   # default: models/data/goal_pool
  min_top1_p: 0.9          # the operating curve's choice (models/retrieval/MODEL_CARD.md)
  min_margin: 0.2
  on_ambiguous: refuse       # refuse | ask
safety:
  # Every trigger hovers first for its delay_s, then takes its action (warn | hold | return |
  # land); a mode change by a pilot or GCS always wins (the companion then sends nothing).
  stop: {action: land, delay_s: 2.0}        # SIGINT/SIGTERM; a second SIGINT within delay_s: hold now
  error: {action: hold, delay_s: 1.0}       # an exception anywhere in the mission
  link: {action: hold, delay_s: 2.0}        # no heartbeat for vehicle.heartbeat_timeout_s
  position: {timeout_s: 0.5, action: land, delay_s: 1.0}
  estimator: {enabled: true, action: land, delay_s: 1.0}
  geofence:
    radius_m: 12.0                          # around home; the SITL rooms are at most 11 m across
    # polygon: [{north_m: -5, east_m: -5}, {north_m: 5, east_m: -5}, {north_m: 5, east_m: 5}]
    ceiling_m: 4.0                          # above home (default: limits.max_altitude_m + 1)
    stopping_time_s: 1.0                    # the autopilot's reaction before it brakes, and ...
    brake_m_s2: 2.5                         # ... its braking: a command it could not stop ...
    buffer_m: 0.3                           # ... this far before the fence is cut to hover
    action: hold
    delay_s: 2.0
  camera: {timeout_s: 1.0, frozen_after_s: 1.0, action: hold, delay_s: 5.0}   # when the planner uses it
  planner: {hang_after_s: 2.0, action: hold, delay_s: 3.0}                    # stale: rates.stale_command_s
  tracking: {max_error_m_s: 0.7, after_s: 1.5, action: hold, delay_s: 3.0}
  battery: {min_remaining_pct: 20, action: land, delay_s: 1.0}
operator:
  # Who may pause / resume / abort / land the mission (README "Operator").
  mavlink:
    enabled: true
    allowed_systems: [255]                  # GCS system ids whose commands to component 191 count
  rc:
    enabled: false                          # true: the pilot's sticks pause (or take over)
    channels: [1, 2, 3, 4]
    threshold_us: 150                       # from where the sticks rested when navigation began
    action: pause                           # pause | takeover (the autopilot's hold, for the pilot)
  pause_timeout_s: 300                      # a longer pause hands to the autopilot's hold
  # mqtt:                                   # the MQTT operator link (pip extra "mqtt")
  #   host: 127.0.0.1
  #   port: 8883
  #   topic_prefix: vlfly/drone1
  #   username: drone1
  #   password_file: /etc/vlfly/mqtt.password
  #   tls: {ca_file: /etc/vlfly/ca.crt}
  #   telemetry_hz: 2
  #   command_max_age_s: 10                 # older (or future) commands are refused
