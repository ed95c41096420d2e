"""The three VLFly modules (instruction encoder, goal retriever, waypoint planner)."""
