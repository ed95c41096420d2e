"""The emulated Tello: the SDK 2.0 text protocol, its timing rules, and its sockets.

The protocol and the behaviour are stepped with an explicit clock (fast); one test runs the
emulator as its own process on loopback UDP, as the Tello backend will meet it.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from companion.vehicle.tello_protocol import (
    BadCommand,
    TelloState,
    format_state,
    parse_command,
    parse_state,
)
from sitl.tello.drone import EmulatedTello

REPO_ROOT = __import__("pathlib").Path(__file__).resolve().parents[3]


@pytest.mark.parametrize(
    "data",
    [b"", b"   ", b"\xff\xfe", b"fly", b"rc 1 2 3", b"rc 1 2 3 101", b"rc a b c d",
     b"forward 10", b"forward 501", b"cw 0", b"speed 5", b"takeoff now", b"x" * 200],
)  # fmt: skip
def test_malformed_unknown_and_out_of_range_commands_are_refused(data):
    with pytest.raises(BadCommand):
        parse_command(data)


def test_commands_parse_with_their_arguments():
    assert parse_command(b"rc -100 0 50 100").args == (-100, 0, 50, 100)
    assert not parse_command(b"rc 0 0 0 0").answered
    assert parse_command(b"Forward 20\r\n").name == "forward"
    assert parse_command(b"battery?").answered


def test_state_string_is_the_sdk_20_format_byte_for_byte():
    state = TelloState(
        pitch_deg=1.4, roll_deg=-2.6, yaw_deg=-90.0, vgx_cm_s=54.0, vgy_cm_s=-16.0,
        vgz_cm_s=0.0, tof_cm=87.0, height_cm=80.0, battery_pct=87.0, baro_m=0.8,
        motor_time_s=12.0, agx=3.0, agy=-5.0, agz=-998.0,
    )  # fmt: skip
    assert format_state(state) == (
        b"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:1;roll:-3;yaw:-90;vgx:5;vgy:-2;vgz:0;"
        b"templ:60;temph:63;tof:87;h:80;bat:87;baro:0.80;time:12;"
        b"agx:3.00;agy:-5.00;agz:-998.00;\r\n"
    )
    fields = parse_state(format_state(state))
    assert fields["bat"] == "87" and fields["mpry"] == "0,0,0" and fields["agz"] == "-998.00"


def _run(drone, until_s, start_s, step_s=0.02):
    replies, t = [], start_s
    while t < until_s:
        t += step_s
        replies += drone.step(t)
    return replies, t


def test_nothing_before_sdk_mode_then_takeoff_answers_ok_once_up_and_rc_flies_it():
    drone = EmulatedTello()
    assert drone.command(b"takeoff", 0.0) is None and drone.ignored == 1  # not in SDK mode
    assert drone.command(b"command", 0.1) == b"ok"
    assert drone.command(b"takeoff", 0.2) is None  # answered when done
    replies, t = _run(drone, 5.0, 0.2)
    assert replies == [b"ok"] and drone.state().height_cm == pytest.approx(80, abs=3)
    assert drone.command(b"rc 0 100 0 0", t) is None  # full forward stick, no reply
    _, t = _run(drone, t + 2.0, t)
    assert drone.state().vgx_cm_s == pytest.approx(100, abs=5)  # 1 m/s at full stick
    assert drone.command(b"rc 0 4 0 0", t) is None  # inside the dead band
    _, t = _run(drone, t + 2.0, t)
    assert abs(drone.state().vgx_cm_s) < 2
    assert drone.command(b"banana", t) == b"error" and drone.errors == 1
    assert drone.command(b"battery?", t) == f"{round(drone.battery_pct)}".encode()
    assert drone.command(b"land", t) is None
    replies, t = _run(drone, t + 3.0, t)
    assert replies == [b"ok"] and not drone.flying


def test_fifteen_seconds_without_a_command_it_lands_by_itself():
    drone = EmulatedTello()
    drone.command(b"command", 0.0)
    drone.command(b"takeoff", 0.0)
    _, t = _run(drone, 4.0, 0.0)
    drone.command(b"rc 0 0 0 0", t)  # a command: the 15 s start again
    _, t = _run(drone, t + 14.5, t)
    assert drone.flying and drone.auto_landed == 0
    _, t = _run(drone, t + 4.0, t)
    assert not drone.flying and drone.auto_landed == 1
    assert drone.state().height_cm == 0


def test_emergency_cuts_the_motors_and_low_battery_refuses_takeoff():
    drone = EmulatedTello(battery_pct=9.0)
    drone.command(b"command", 0.0)
    assert drone.command(b"takeoff", 0.1) == b"error"
    drone.battery_pct = 50.0
    drone.command(b"takeoff", 0.2)
    _, t = _run(drone, 3.0, 0.2)
    assert drone.command(b"emergency", t) == b"ok"
    assert not drone.flying and drone.state().height_cm == 0


def test_the_emulator_process_speaks_the_protocol_over_udp():
    state_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    state_sock.bind(("127.0.0.1", 0))
    state_sock.settimeout(2.0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.tello", "--command-port", "0",
         "--state-port", str(state_sock.getsockname()[1])],
        cwd=REPO_ROOT, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        ready = json.loads(proc.stdout.readline().removeprefix("READY "))
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        cmd.settimeout(2.0)
        address = ("127.0.0.1", ready["command_port"])
        cmd.sendto(b"command", address)
        assert cmd.recvfrom(64)[0] == b"ok"
        cmd.sendto(b"\x00\xffnot a command", address)
        assert cmd.recvfrom(64)[0] == b"error"  # and the emulator lives on
        cmd.sendto(b"sdk?", address)
        assert cmd.recvfrom(64)[0] == b"20"
        started = time.monotonic()
        states = [state_sock.recvfrom(512)[0] for _ in range(5)]
        elapsed = time.monotonic() - started
        assert all(s.startswith(b"mid:-1;") and s.endswith(b";\r\n") for s in states)
        assert 0.25 < elapsed < 1.0  # about every 100 ms
        cmd.close()
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=10)
        state_sock.close()
    stats = json.loads(out.strip().splitlines()[-1].removeprefix("STATS "))
    assert stats["errors"] == 1 and stats["replies"] == 3


def test_lockstep_tello_commands_pass_through_the_stick_chain():
    from sitl.eval.runner import tello_action

    forward, right, down, yaw_rate = tello_action(np.array([0.3, -0.2, 0.0, 0.5]))
    assert (forward, right, down) == pytest.approx((0.3, -0.2, 0.0))
    assert yaw_rate == pytest.approx(math.radians(29))  # 0.5 rad/s -> rc 29 -> 29 deg/s
    # Below the dead band the companion sends the smallest stick that moves (6 -> 6 cm/s).
    assert tello_action(np.array([0.02, 0.0, 0.0, 0.0]))[0] == pytest.approx(0.06)
    assert tello_action(np.array([3.0, 0.0, 0.0, 0.0]))[0] == pytest.approx(1.0)  # full stick
