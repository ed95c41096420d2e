"""The companion's safety: the last gate every command passes, and the owner of every exit.

- `limits`: pure command limits (axes, altitude band, refusal of non-numbers);
- `geofence`: the fence and the predictive cut before it;
- `failsafe`: the pure state machine (triggers, delays, escalation, operator takeover);
- `monitors`: the conditions found in one snapshot of the mission;
- `supervisor`: the asyncio task that ticks with the setpoint stream and applies decisions;
- `config`: the profile's `limits:` and `safety:` sections; `from_profile` maps them (and the
  rest of a profile) into the supervisor's pure `SupervisorConfig`.
"""
