"""Software-in-the-loop world: MuJoCo scenes, kinematic multirotor, emulated autopilots, video."""
