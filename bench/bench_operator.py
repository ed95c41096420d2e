"""Operator command latency in a real-time SITL flight: GCS (MAVLink) and MQTT pause / resume.

One flight of the fault-injection rig (`tests/support/fault_harness.py`: the emulated PX4 recording
what it receives, `vlfly fly`, a GCS on the autopilot's GCS link) with a real mosquitto (TLS,
passwords, the documented ACL). The flight alternates pause and resume, `--cycles` times per
channel, 0.4-0.6 s apart (at random, so that commands fall anywhere between two ticks), and
ends with an MQTT abort. Each latency runs from the command (MAVLink: when it passed the
autopilot on its way to the companion; MQTT: when the operator published it) to the first
setpoint at the autopilot that obeys it (a hover after a pause or the abort, a move after a
resume). The goal is one setpoint period (50 ms at 20 Hz); the supervisor decides a command at
once, in an extra tick of the setpoint stream.

    python bench/bench_operator.py [--cycles 20] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO)]  # the rig and the broker live with the tests

from tests.support.emulator import MAV_MSG  # noqa: E402
from tests.support.fault_harness import SETPOINT_PERIOD_S, companion, is_hover, rig, write_profile  # noqa: E402
from tests.support.mqtt_broker import PREFIX, Broker, MqttOperator  # noqa: E402

COMPANION = (1, 191)


def _effect(setpoints: list[dict], after_s: float, hover: bool) -> float | None:
    for row in setpoints:
        if row["t"] >= after_s and is_hover(row) == hover:
            return row["t"] - after_s
    return None


def fly(cycles: int) -> dict[str, list[float | None]]:
    # Gaps drawn at random, so that commands fall anywhere between two of the stream's ticks
    # (a fixed 0.5 s gap is ten ticks: every command would land at the same phase).
    rng = random.Random(1)
    sent: dict[str, list[float]] = {"mqtt pause": [], "mqtt resume": [], "mqtt abort": []}
    with tempfile.TemporaryDirectory() as tmp:
        tmp_path = Path(tmp)
        with Broker(tmp_path / "broker") as broker, rig("px4", tmp_path) as r:
            profile = write_profile(
                tmp_path,
                r,
                goal=(80.0, 0.0),
                mission={"timeout_s": 40 + 3 * cycles},
                safety={"geofence": {"radius_m": 100}},
            )
            data = yaml.safe_load(profile.read_text())
            data["operator"] = {"mqtt": broker.mqtt_section(PREFIX)}
            profile.write_text(yaml.safe_dump(data, sort_keys=False))
            operator = MqttOperator(broker, "operator")
            try:
                with companion(tmp_path, profile) as comp:
                    comp.wait_for("navigating", 40.0)
                    time.sleep(1.0)
                    for _ in range(cycles):
                        for value in (0, 1):
                            r.gcs.command_ack(
                                MAV_MSG.MAV_CMD_DO_PAUSE_CONTINUE, value, target=COMPANION
                            )
                            time.sleep(rng.uniform(0.4, 0.6))
                    for _ in range(cycles):
                        for command in ("pause", "resume"):
                            sent[f"mqtt {command}"].append(operator.send(command)[1])
                            time.sleep(rng.uniform(0.4, 0.6))
                    sent["mqtt abort"].append(operator.send("abort")[1])  # its hover, then land
                    comp.wait(60)
                    report = comp.report()
            finally:
                operator.close()
            forwarded = [
                row["t"]
                for row in r.records("forwarded")
                if row["type"] == "COMMAND_LONG"
                and row["target"] == list(COMPANION)
                and row["command"] == MAV_MSG.MAV_CMD_DO_PAUSE_CONTINUE
            ]
            setpoints = r.records("setpoint")
    sent["gcs pause"], sent["gcs resume"] = forwarded[0::2], forwarded[1::2]
    latencies = {
        name: [_effect(setpoints, t, hover=not name.endswith("resume")) for t in times]
        for name, times in sent.items()
    }
    latencies["setpoint_max_gap_s"] = [report["setpoint_max_gap_s"]]
    return latencies


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=20)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    started = time.monotonic()
    latencies = fly(args.cycles)
    gap = latencies.pop("setpoint_max_gap_s")[0]
    rows = {}
    print(f"{'command':<14}{'n':>4}{'p50 ms':>9}{'p90 ms':>9}{'max ms':>9}{'<= 1 period':>13}")
    for name, values in latencies.items():
        got = sorted(v for v in values if v is not None)
        deciles = statistics.quantiles(got, n=10) if len(got) >= 2 else got or [float("nan")]
        row = {
            "n": len(values),
            "missing": len(values) - len(got),
            "p50_ms": round(1000 * statistics.median(got), 1) if got else None,
            "p90_ms": round(1000 * deciles[-1], 1) if got else None,
            "max_ms": round(1000 * got[-1], 1) if got else None,
            "within_one_period": sum(v <= SETPOINT_PERIOD_S for v in got),
        }
        rows[name] = row
        print(f"{name:<14}{row['n']:>4}{row['p50_ms']:>9}{row['p90_ms']:>9}{row['max_ms']:>9}"
              f"{row['within_one_period']:>9}/{len(got)}")  # fmt: skip
    summary = {
        "cycles": args.cycles,
        "setpoint_period_ms": 1000 * SETPOINT_PERIOD_S,
        "commands": rows,
        "setpoint_max_gap_s": gap,
        "wall_s": round(time.monotonic() - started, 1),
    }
    print(f"longest setpoint gap {1000 * gap:.0f} ms; {summary['wall_s']} s")
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
