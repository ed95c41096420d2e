"""Waypoint planner (paper III-C.3): ViNT, its checkpoints and cached inference."""
