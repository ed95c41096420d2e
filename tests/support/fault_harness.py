"""The fault-injection harness: an emulated autopilot, `vlfly fly` and a GCS, three processes.

The companion runs exactly as a user runs it (`python -m companion.cli fly --profile P`), in
its own session so a test can signal it alone. The emulator records what it observes
(`--record`); the test, as a GCS on the autopilot's GCS link, injects faults the way a pilot or a
simulator would (mode changes, SITL parameters). All times are CLOCK_MONOTONIC, shared by the
three processes, so a reaction is measured from the fault to what the autopilot received.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sitl.autopilot.recorder import read_records
from tests.support.emulator import MAV_MSG, EmulatorProcess, MavPeer, UdpRelay, free_udp_port

REPO = Path(__file__).resolve().parents[2]
SETPOINT_PERIOD_S = 0.05  # the profiles' 20 Hz stream
PX4_LOITER, PX4_POSCTL, PX4_OFFBOARD, PX4_LAND = 50593792, 196608, 393216, 100925440

# Short delays so each fault plays out in seconds (the defaults are in mission_profiles/).
FAST_SAFETY: dict[str, Any] = {
    "stop": {"action": "land", "delay_s": 1.0},
    "error": {"action": "hold", "delay_s": 0.5},
    "link": {"action": "hold", "delay_s": 1.0},
    "position": {"timeout_s": 0.5, "action": "land", "delay_s": 0.5},
    "estimator": {"action": "land", "delay_s": 0.5},
    "camera": {"timeout_s": 1.0, "frozen_after_s": 1.0, "action": "hold", "delay_s": 1.0},
    "planner": {"hang_after_s": 1.0, "action": "hold", "delay_s": 1.0},
    "battery": {"min_remaining_pct": 20, "action": "land", "delay_s": 0.5},
    "geofence": {"radius_m": 6.0, "ceiling_m": 3.0, "delay_s": 1.0},
    "goal_hover_s": 1.0,
    "landing_timeout_s": 30,
}


@dataclass
class Rig:
    """One emulator with a companion link and a GCS link (and optionally a relay between)."""

    flavour: str
    url: str  # what the companion's profile connects to
    emulator: EmulatorProcess
    gcs: MavPeer
    record_path: Path
    relay: UdpRelay | None = None

    def records(self, kind: str | None = None) -> list[dict[str, Any]]:
        rows = read_records(self.record_path)
        return rows if kind is None else [r for r in rows if r["kind"] == kind]

    def gcs_set_mode(self, *params: float) -> int | None:
        return self.gcs.command(MAV_MSG.MAV_CMD_DO_SET_MODE, *params)

    def gcs_set_param(self, name: str, value: float, int_param: bool = True) -> None:
        """PARAM_SET from the GCS (PX4 int params travel as their bytes in the float)."""
        import struct

        if self.flavour == "px4" and int_param:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
            ptype = MAV_MSG.MAV_PARAM_TYPE_INT32
        else:
            wire, ptype = float(value), MAV_MSG.MAV_PARAM_TYPE_REAL32
        self.gcs.mav.param_set_send(1, 1, name.encode(), wire, ptype)
        self.gcs.recv("PARAM_VALUE", 3, cond=lambda m: m.param_id == name)


@contextlib.contextmanager
def rig(
    flavour: str,
    tmp_path: Path,
    *,
    relay: bool = False,
    extra_args: tuple[str, ...] = (),
) -> Iterator[Rig]:
    record = tmp_path / "autopilot.jsonl"
    with contextlib.ExitStack() as stack:
        gcs = stack.enter_context(
            MavPeer.udp_listener(source_system=255, source_component=190, heartbeat_as=6)
        )
        companion_port = free_udp_port()
        relay_obj = stack.enter_context(UdpRelay(companion_port)) if relay else None
        send_port = relay_obj.autopilot_side_port if relay_obj else companion_port
        if flavour == "px4":
            links = [
                f"udp:0:127.0.0.1:{send_port}@onboard",
                f"udp:0:127.0.0.1:{gcs.local_port}@normal",
            ]
            url = f"udpin:127.0.0.1:{companion_port}"
        else:
            links = [
                f"udp:0:127.0.0.1:{send_port}@ardupilot",
                f"udp:0:127.0.0.1:{gcs.local_port}@ardupilot_gcs",
            ]
            url = f"udpin:127.0.0.1:{companion_port}"
        args = ["--vehicle", flavour, "--ready-delay", "0.3", "--record", str(record)]
        if flavour == "px4":
            args += ["--param", "COM_DISARM_LAND=0.5"]  # disarm sooner after touchdown (2 s)
        for link in links:
            args += ["--link", link]
        emulator = stack.enter_context(EmulatorProcess([*args, *extra_args]))
        assert gcs.wait_heartbeat(10) is not None
        yield Rig(flavour, url, emulator, gcs, record, relay_obj)


def write_profile(
    tmp_path: Path,
    rig_: Rig,
    *,
    planner: dict[str, Any] | None = None,
    goal: tuple[float, float] = (4.0, 0.0),
    safety: dict[str, Any] | None = None,
    camera: dict[str, Any] | None = None,
    mission: dict[str, Any] | None = None,
    vehicle: dict[str, Any] | None = None,
) -> Path:
    merged_safety = {**FAST_SAFETY, **(safety or {})}
    data = {
        "name": "fault-injection",
        "vehicle": {
            "type": rig_.flavour,
            "connection": rig_.url,
            "autopilot_system_id": 1,
            "heartbeat_timeout_s": 2.0,
            "connect_timeout_s": 15,
            "ready_timeout_s": 20,
            **(vehicle or {}),
        },
        "limits": {"max_forward_m_s": 1.0, "takeoff_altitude_m": 1.0, "max_altitude_m": 2.5},
        "rates": {"setpoint_hz": 20, "control_hz": 20, "stale_command_s": 0.5},
        "camera": camera or {"type": "none"},
        "mission": {
            "goal": {"north_m": goal[0], "east_m": goal[1]},
            "timeout_s": 60,
            **(mission or {}),
        },
        "planner": planner or {"type": "goal_seeker"},
        "safety": merged_safety,
    }
    path = tmp_path / "profile.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def faulty_planner(fault: str | None, after_s: float, mark_file: Path, **extra: Any):
    return {
        "type": "python",
        "target": "tests.support.fault_navigators:faulty",
        "options": {"fault": fault, "after_s": after_s, "mark_file": str(mark_file), **extra},
        "uses_camera": bool(extra.get("uses_camera", False)),
    }


@dataclass
class CompanionProcess:
    """`vlfly fly` in its own session; its progress lines are collected with their times."""

    profile: Path
    report_path: Path
    proc: subprocess.Popen[str] | None = None
    lines: list[tuple[float, str]] = field(default_factory=list)
    _reader: threading.Thread | None = None

    @property
    def recording(self) -> Path:
        """The flight's MCAP file, beside the report."""
        return self.report_path.with_suffix(".mcap")

    def __enter__(self) -> CompanionProcess:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(REPO)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "companion.cli",
                "fly",
                "--profile",
                str(self.profile),
                "--json",
                str(self.report_path),
                "--record",
                str(self.recording),
            ],
            cwd=REPO,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append((time.monotonic(), line.rstrip()))

    def wait_for(self, text: str, timeout_s: float = 30.0) -> float:
        """The monotonic time the first progress line containing `text` was read."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if text in line:
                    return t
            if self.proc is not None and self.proc.poll() is not None:
                break
            time.sleep(0.02)
        raise AssertionError(f"no {text!r} from the companion:\n{self.output}")

    @property
    def output(self) -> str:
        return "\n".join(line for _, line in self.lines)

    def signal(self, sig: signal.Signals) -> float:
        assert self.proc is not None
        sent = time.monotonic()
        self.proc.send_signal(sig)
        return sent

    def wait(self, timeout_s: float = 60.0) -> int:
        assert self.proc is not None
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            raise AssertionError(
                f"the companion did not exit in {timeout_s} s:\n{self.output}"
            ) from None

    def report(self) -> dict[str, Any]:
        report = json.loads(self.report_path.read_text())
        # Captured by pytest, shown when the test fails: the figures behind an outcome.
        keys = ("outcome", "error", "setpoint_rate_hz", "setpoint_max_gap_s", "link")
        print("companion report:", json.dumps({k: report.get(k) for k in keys}))
        return report

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        if self._reader is not None:
            self._reader.join(2.0)


def companion(tmp_path: Path, profile: Path) -> CompanionProcess:
    return CompanionProcess(profile, tmp_path / "report.json")


# --- reading what happened ----------------------------------------------------------------


def is_hover(setpoint: dict[str, Any]) -> bool:
    return all(v == 0.0 for v in setpoint["v"]) and setpoint["yaw_rate"] == 0.0


def timeline(report: dict[str, Any]) -> list[dict[str, Any]]:
    return report["failsafe"]["timeline"]


def detection(report: dict[str, Any], trigger: str, after_s: float = -1e18) -> dict[str, Any]:
    """The first transition decided by `trigger` at or after `after_s`."""
    for t in timeline(report):
        if t["trigger"] == trigger and t["time_s"] >= after_s:
            return t
    raise AssertionError(f"no transition by {trigger!r} in {timeline(report)}")


def first_hover(rig_: Rig, after_s: float) -> float:
    for r in rig_.records("setpoint"):
        if r["t"] >= after_s and is_hover(r):
            return r["t"]
    raise AssertionError(f"the autopilot received no hover after {after_s}")


def last_setpoint(rig_: Rig) -> float:
    rows = rig_.records("setpoint")
    return rows[-1]["t"] if rows else float("-inf")


def modes(rig_: Rig) -> list[tuple[float, str]]:
    return [(r["t"], r["mode"]) for r in rig_.records("mode")]


def mode_commands_from_companion(rig_: Rig, after_s: float = -1e18) -> list[dict[str, Any]]:
    """DO_SET_MODE / NAV_LAND / RTL commands the companion (component 191) sent."""
    wanted = {
        MAV_MSG.MAV_CMD_DO_SET_MODE,
        MAV_MSG.MAV_CMD_NAV_LAND,
        MAV_MSG.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    }
    return [
        r
        for r in rig_.records("command")
        if r["command"] in wanted and r["src"][1] == 191 and r["t"] >= after_s
    ]


@dataclass
class Reaction:
    """One row of the README's fault table."""

    fault: str
    flavour: str
    trigger: str
    fault_s: float
    detected_s: float | None = None
    hover_s: float | None = None
    action: str = ""
    action_s: float | None = None
    outcome: str = ""
    note: str = ""

    def row(self) -> dict[str, Any]:
        def ms(t: float | None, since: float | None) -> float | None:
            return None if t is None or since is None else round(1000 * (t - since), 1)

        return {
            "fault": self.fault,
            "flavour": self.flavour,
            "trigger": self.trigger,
            "detect_ms": ms(self.detected_s, self.fault_s),
            "hover_after_detect_ms": ms(self.hover_s, self.detected_s),
            "action": self.action,
            "action_after_fault_ms": ms(self.action_s, self.fault_s),
            "outcome": self.outcome,
            "note": self.note,
        }


def save_reaction(reaction: Reaction) -> None:
    """Append to $VLFLY_FAULT_RESULTS (JSON lines) when set: the README table's source."""
    path = os.environ.get("VLFLY_FAULT_RESULTS")
    if path:
        with open(path, "a", encoding="utf-8") as out:
            out.write(json.dumps(reaction.row()) + "\n")
