"""What the safety supervisor costs per setpoint tick: monitors + failsafe + command filter.

The supervisor decides inside the setpoint stream's tick, so its cost is latency added to every
setpoint. This times its pure pipeline (`evaluate`, `Failsafe.update`, `filter_command`) on a
realistic snapshot (fence with a polygon, camera watched, navigator command fresh), nominal and
with a trigger hovering, and reports the median and p99 per tick. Goal: well under a
millisecond (a 20 Hz tick is 50 ms).

    python bench/bench_supervisor.py [--ticks 20000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.profile import parse_profile  # noqa: E402
from companion.safety.command_filter import filter_command  # noqa: E402
from companion.safety.failsafe import Failsafe  # noqa: E402
from companion.safety.from_profile import supervisor_config  # noqa: E402
from companion.safety.monitors import (  # noqa: E402
    CameraStatus,
    MonitorInputs,
    PlannerStatus,
    evaluate,
)
from companion.types import (  # noqa: E402
    Attitude,
    PositionNed,
    Telemetry,
    VelocityCommand,
    VelocityNed,
)


def time_ticks(ticks: int, *, faulty: bool) -> list[float]:
    data = yaml.safe_load((REPO / "mission_profiles" / "px4_sitl.yaml").read_text())
    corners = ((-5, -5), (6, -4), (7, 5), (-4, 6))
    data["safety"]["geofence"]["polygon"] = [{"north_m": n, "east_m": e} for n, e in corners]
    profile = parse_profile(data, Path("px4_sitl.yaml"))
    config = supervisor_config(profile, uses_camera=True)
    failsafe = Failsafe(dict(config.policies))
    home = PositionNed(0.0, 0.0, 0.0)
    costs = []
    for i in range(ticks):
        now = i * 0.05
        telemetry = Telemetry(
            time_s=now,
            position_ned=PositionNed(1.0 + 1e-4 * i, 0.5, -1.2),
            velocity_ned=VelocityNed(0.9, 0.1, 0.0),
            position_time_s=now - 0.01,
            attitude=Attitude(0.0, 0.0, 0.3, 0.1),
            attitude_time_s=now,
            armed=True,
            autopilot_connected=True,
            last_heartbeat_s=now - 0.4,
            estimator_ok=True,
            battery_remaining_pct=80.0,
        )
        command = VelocityCommand(1.0, 0.0, 0.0, 0.2, now - 0.02)
        camera = CameraStatus(frame_age_s=5.0 if faulty else 0.05, frozen_s=0.0)
        inputs = MonitorInputs(
            now_s=now,
            telemetry=telemetry,
            home=home,
            in_flight=True,
            navigating=True,
            mission_started_s=0.0,
            planner=PlannerStatus(last_command=command, last_command_s=now - 0.02),
            camera=camera,
            tracking_error_s=0.0,
        )
        start = time.perf_counter()
        conditions = evaluate(inputs, config.thresholds, config.fence)
        failsafe.update(now, {k: v for k, v in conditions.items() if k in config.policies})
        filter_command(command, telemetry, home, config)
        costs.append(time.perf_counter() - start)
    return costs


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    results = {}
    for name, faulty in (("nominal", False), ("camera stale, hovering", True)):
        costs = sorted(time_ticks(args.ticks, faulty=faulty))
        results[name] = {
            "p50_us": round(1e6 * statistics.median(costs), 1),
            "p99_us": round(1e6 * costs[int(0.99 * len(costs))], 1),
        }
        row = results[name]
        print(f"{name:24s} p50 {row['p50_us']:6.1f} us   p99 {row['p99_us']:6.1f} us")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
