"""MAVProxy, a real GCS and router, as the operator: the commands a user would type.

ArduCopter emulator <- GCS link -> MAVProxy (stdin: `long`, `rc`, `mode`) -> `--out` -> a
watcher; `vlfly fly` on the offboard link. MAVProxy knows nothing of this project: it pauses and
resumes the companion with standard commands, the pilot's sticks (`rc`) pause it, and a mode
change takes the vehicle over, while everything the companion says reaches the watcher through
the autopilot's forwarding and MAVProxy's.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from sitl.autopilot.recorder import read_records
from tests.support.emulator import EmulatorProcess, MavPeer, free_udp_port
from tests.support.fault_harness import companion, is_hover, write_profile

pytestmark = pytest.mark.sitl


def mavproxy_binary() -> str:
    found = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")
    if not Path(found).exists():
        pytest.skip("MAVProxy is not installed (make setup installs it)")
    return found


class MavProxy:
    """mavproxy.py as a child, fed commands on stdin; its console output is collected."""

    def __init__(self, master_port: int, out_port: int, cwd: Path) -> None:
        self.proc = subprocess.Popen(
            [mavproxy_binary(), f"--master=udpin:127.0.0.1:{master_port}",
             f"--out=udp:127.0.0.1:{out_port}", "--source-system=255", "--nowait"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=cwd,
        )  # fmt: skip
        self.lines: list[tuple[float, str]] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append((time.monotonic(), line.rstrip()))

    def type(self, command: str) -> float:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return time.monotonic()

    def wait_for(self, text: str, after_s: float, timeout_s: float = 5.0) -> float:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for t, line in list(self.lines):
                if t >= after_s and text in line:
                    return t
            time.sleep(0.02)
        tail = "\n".join(line for _, line in self.lines[-30:])
        raise AssertionError(f"MAVProxy never printed {text!r}:\n{tail}")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def test_mavproxy_pauses_resumes_the_companion_sticks_pause_and_a_mode_change_takes_over(
    tmp_path,
):
    record = tmp_path / "autopilot.jsonl"
    companion_port, gcs_port = free_udp_port(), free_udp_port()
    args = ["--vehicle", "ardupilot", "--ready-delay", "0.3", "--record", str(record),
            "--link", f"udp:0:127.0.0.1:{companion_port}@ardupilot",
            "--link", f"udp:0:127.0.0.1:{gcs_port}@ardupilot_gcs"]  # fmt: skip
    with (
        MavPeer.udp_listener(source_system=254, source_component=190) as watcher,
        EmulatorProcess(args),
    ):
        proxy = MavProxy(gcs_port, watcher.local_port, tmp_path)
        try:

            class Rig:  # what write_profile needs
                flavour, url = "ardupilot", f"udpin:127.0.0.1:{companion_port}"

            profile = write_profile(
                tmp_path, Rig, goal=(12.0, 0.0), safety={"geofence": {"radius_m": 30}},
            )  # fmt: skip
            text = profile.read_text() + "operator:\n  rc:\n    enabled: true\n"
            profile.write_text(text)
            with companion(tmp_path, profile) as comp:
                comp.wait_for("navigating", 40.0)
                proxy.type("set target_component 191")
                paused_s = proxy.type("long DO_PAUSE_CONTINUE 0")
                proxy.wait_for("DO_PAUSE_CONTINUE: ACCEPTED", paused_s)
                time.sleep(1.5)
                resumed_s = proxy.type("long DO_PAUSE_CONTINUE 1")
                proxy.wait_for("DO_PAUSE_CONTINUE: ACCEPTED", resumed_s)
                time.sleep(1.0)
                denied_s = proxy.type("long DO_PAUSE_CONTINUE 1")  # not paused any more
                proxy.wait_for("DO_PAUSE_CONTINUE: DENIED", denied_s)
                proxy.type("set target_component 1")  # rc and mode are for the autopilot
                sticks_s = proxy.type("rc 2 1800")  # the pilot pulls the pitch stick
                comp.wait_for("RC sticks (ch2 1800 us", 5.0)
                proxy.type("rc 2 0")
                time.sleep(1.0)
                takeover_s = proxy.type("mode LOITER")
                comp.wait_for("operator took over", 10.0)
                code = comp.wait(30.0)
                report = comp.report()
            watcher.pump(0.5)
        finally:
            proxy.close()
    rows = read_records(record)
    setpoints = [r for r in rows if r["kind"] == "setpoint"]
    during_pause = [r for r in setpoints if paused_s + 0.2 <= r["t"] < resumed_s]
    assert during_pause and all(is_hover(r) for r in during_pause)
    assert any(not is_hover(r) for r in setpoints if resumed_s + 0.2 <= r["t"] < sticks_s)
    after_sticks = [r for r in setpoints if sticks_s + 0.5 <= r["t"] < takeover_s]
    assert after_sticks and all(is_hover(r) for r in after_sticks)
    assert report["outcome"] == "operator_took_over" and code != 0
    assert not [r for r in setpoints if r["t"] > takeover_s + 1.0]  # it let go
    texts = [text for _, _, text in watcher.statustexts]
    # Forwarded by MAVProxy's --out; the answer names the state after the pause (issue 30, 6).
    assert "VLFly pause: paused: hovering (state PAUSED)" in texts, texts
    assert report["operator"]["pause:accepted"] == 2  # the GCS's, then the sticks'
