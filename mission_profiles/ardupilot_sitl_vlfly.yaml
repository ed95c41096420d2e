# ArduCopter SITL flown by the VLFly planner (ViNT on the camera stream, no position used to
# steer): the emulated one (`vlfly demo --profile this`), or a real ArduCopter SITL you started,
# with `vlfly demo --profile this --follow tcp:127.0.0.1:5763` (its SERIAL2; docs/simulator.md).
name: ardupilot-sitl-box-vlfly
vehicle:
  type: ardupilot
  ardupilot_hold: BRAKE
  connection: tcp:127.0.0.1:5760
  autopilot_system_id: 1
  ready_timeout_s: 90          # a fresh ArduCopter SITL is armable about 40 s after boot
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
  control_hz: 20                     # a multiple of the planner's 4 Hz: at 10 Hz it plans every 0.3 s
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
  seed: 5
  # Candidate goals in the room: here coffee cup, rocket, astronaut. With an instruction the
  # demo records a route to each and grounding picks one. Seed 5 was chosen for the demo:
  # the coffee cup route reached its goal in lockstep in seeds 0, 5, 8, 12, 18 and 35, and in
  # real time seed 5 arrived 0.18 m from it, while seed 3 flew past its goal.
  goals: 3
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
planner:
  type: vint
  # checkpoint: models/planner/checkpoints/vint_lite_sitl_multigoal.pt   # the default
  # route: routes/box_3                # from `vlfly route record --scenario box --seed 3 --out routes/box_3`
  close_threshold: 5.0                 # advance to the next node below this temporal distance
  goal_threshold: 0.5                  # arrive when the goal image is nearer than this
  goal_stop_waypoint: 0.3              # ... or when the planner stops (waypoint < 0.3 frame
  goal_stop_plans: 1                   #     spacings) with the goal node closest, this many plans
  # carry_waypoint: false              # turn the last waypoint with the commanded yaw between plans
  # slow_in_turns: false               # forward speed times cos(heading error)
  takeoff_scan: true                   # turn in place once first, start facing where route image 1 looks closest (routes only)
  mirror_average: true                 # each plan averaged with the mirrored frame's (~1.4x a plan's time)
  # ensemble_plans: 0                  # earlier plans averaged into each waypoint (temporal ensembling)
  radius: 2                            # nodes scored either side of the closest one
  waypoint_index: 2                    # which of the 5 predicted waypoints to fly
  max_frame_age_s: 0.5                 # hover on older camera frames
safety:                                     # see px4_sitl.yaml for every trigger and its defaults
  stop: {action: land, delay_s: 2.0}
  geofence: {radius_m: 12.0, ceiling_m: 4.0}
