"""Fault injection in the real-time SITL: emulated autopilot, `vlfly fly` and a GCS, each its
own process over real sockets. Every test injects one fault mid-flight and measures, from what
the autopilot itself received (its `--record`), how the companion reacted: when it detected the
fault (its failsafe timeline), how soon after that the autopilot got a hover, and what mode it
was handed. With VLFLY_FAULT_RESULTS set, each measurement is appended there (the README's
table is made from such a run).
"""

from __future__ import annotations

import math
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20.ardupilotmega import MAV_MODE_FLAG_SAFETY_ARMED

from companion.recorder.reader import read_flight
from tests.support.fault_harness import (
    SETPOINT_PERIOD_S,
    Reaction,
    companion,
    detection,
    faulty_planner,
    first_hover,
    last_setpoint,
    mode_commands_from_companion,
    modes,
    rig,
    save_reaction,
    timeline,
    write_profile,
)

pytestmark = pytest.mark.sitl

# A hover must reach the autopilot within one setpoint period of detection; on these shared
# 2-core machines the scheduler adds jitter, so the assertion allows two (the README gives the
# measured values).
HOVER_BOUND_S = 2 * SETPOINT_PERIOD_S
HOLD_MODE_PARAMS = {"px4": (1, 4, 3), "ardupilot": (1, 17)}  # AUTO.LOITER / BRAKE


def _flown(tmp_path, rig_, profile, inject, *, wait_text="navigating", timeout_s=60.0):
    """Start the companion, wait for `wait_text`, run `inject` (returns the fault's time)."""
    with companion(tmp_path, profile) as comp:
        comp.wait_for(wait_text, 40.0)
        fault_s = inject(rig_, comp)
        code = comp.wait(timeout_s)
        return comp, comp.report(), code, fault_s


def _react(report, rig_, fault, trigger, fault_s, **kw) -> Reaction:
    found = detection(report, trigger, after_s=fault_s - 0.5)
    reaction = Reaction(fault, rig_.flavour, trigger, fault_s, detected_s=found["time_s"], **kw)
    if found["action"] == "HOVER":
        reaction.hover_s = first_hover(rig_, found["time_s"])
    reaction.outcome = report["outcome"]
    commands = mode_commands_from_companion(rig_, found["time_s"])
    if commands:
        reaction.action = f"cmd {commands[0]['command']} {commands[0]['params'][:3]}"
        reaction.action_s = commands[0]["t"]
    return reaction


def _assert_hover_in_time(reaction: Reaction) -> None:
    assert reaction.hover_s is not None
    assert reaction.hover_s - reaction.detected_s <= HOVER_BOUND_S, reaction.row()


# --- the pilot has it ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flavour", "phase_text"),
    [
        ("px4", "armed"),  # during take-off
        ("px4", "navigating"),
        ("ardupilot", "navigating"),
        ("px4", "failsafe: HOLD HOVER [arrived]"),  # hovering at the goal
        ("px4", "handed over: vehicle in AUTO.LAND"),  # landing
    ],
)
def test_pilot_mode_change_is_never_overridden(tmp_path, flavour, phase_text):
    def pilot(rig_, comp):
        if phase_text == "armed":
            deadline = time.monotonic() + 10
            while not any(m == "AUTO.TAKEOFF" for _, m in modes(rig_)):
                assert time.monotonic() < deadline
                time.sleep(0.02)
            time.sleep(0.3)
        elif phase_text == "navigating":
            time.sleep(0.5)
        fault = time.monotonic()
        assert rig_.gcs_set_mode(*HOLD_MODE_PARAMS[flavour]) == 0
        return fault

    with rig(flavour, tmp_path) as r:
        profile = write_profile(tmp_path, r)
        comp, report, code, fault_s = _flown(tmp_path, r, profile, pilot, wait_text=phase_text)
    assert code == 1 and report["outcome"] == "operator_took_over", comp.output
    operator = next(t for t in timeline(report) if t["state"] == "OPERATOR")
    # Nothing the companion sends after it saw the change can move or re-mode the vehicle.
    assert mode_commands_from_companion(r, operator["time_s"]) == []
    assert last_setpoint(r) <= operator["time_s"] + HOVER_BOUND_S
    final_mode = modes(r)[-1][1]
    assert final_mode in ("AUTO.LOITER", "BRAKE"), modes(r)
    phase = {"armed": "take-off", "navigating": "navigation"}.get(phase_text)
    phase = phase or ("hover at goal" if "arrived" in phase_text else "landing")
    save_reaction(
        Reaction(
            f"pilot mode change ({phase})",
            flavour,
            "takeover",
            fault_s,
            detected_s=operator["time_s"],
            outcome=report["outcome"],
            note=_last_setpoint_note(r, fault_s),
        )
    )


def _last_setpoint_note(rig_, fault_s: float) -> str:
    last = last_setpoint(rig_)
    if last < fault_s:
        return "no setpoint after the change"
    return f"last setpoint {1000 * (last - fault_s):.0f} ms after the change"


# --- signals -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("flavour", "signals", "expect_mode"),
    [
        ("px4", (signal.SIGINT,), "AUTO.LAND"),
        ("ardupilot", (signal.SIGINT,), "LAND"),
        ("px4", (signal.SIGINT, signal.SIGINT), "AUTO.LOITER"),
        ("px4", (signal.SIGTERM,), "AUTO.LAND"),
    ],
)
def test_signals_stop_the_mission_in_a_known_state(tmp_path, flavour, signals, expect_mode):
    def interrupt(rig_, comp):
        time.sleep(0.5)
        fault = comp.signal(signals[0])
        for sig in signals[1:]:
            time.sleep(0.3)
            comp.signal(sig)
        return fault

    with rig(flavour, tmp_path) as r:
        profile = write_profile(tmp_path, r)
        comp, report, code, fault_s = _flown(tmp_path, r, profile, interrupt)
    assert code == 130 and report["outcome"] == "stopped", comp.output
    trigger = "stop" if len(signals) == 1 else "stop_now"
    reaction = _react(report, r, "+".join(s.name for s in signals), "stop", fault_s)
    _assert_hover_in_time(reaction)
    assert modes(r)[-1][1] == expect_mode or (
        expect_mode.endswith("LAND") and not r.records("armed")[-1]["armed"]
    )
    if trigger == "stop_now":
        hold = detection(report, "stop_now")
        assert hold["action"] == "HOLD"
        assert not [c for c in mode_commands_from_companion(r) if c["command"] == 21]
    reaction.note = f"ended in {modes(r)[-1][1]}"
    save_reaction(reaction)


COMPANION_MODE = {"px4": "OFFBOARD", "ardupilot": "GUIDED"}


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
def test_sigint_at_the_first_armed_heartbeat_never_climbs_and_disarms(tmp_path, flavour):
    """Issue 30 finding 1: a stop between the arm ACK and the take-off command. The take-off
    is never sent, the vehicle never leaves the ground and ends disarmed, the companion's mode
    is never asked for afterwards, and the report says `stopped`, not landed."""
    with rig(flavour, tmp_path) as r:
        profile = write_profile(tmp_path, r)
        with companion(tmp_path, profile) as comp:
            armed = r.gcs.recv(
                "HEARTBEAT",
                40.0,
                cond=lambda m: (
                    m.get_srcComponent() == 1 and m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED
                ),
            )
            assert armed is not None, comp.output
            fault_s = comp.signal(signal.SIGINT)
            code = comp.wait(60.0)
            report = comp.report()
        time.sleep(0.5)  # the emulator's last records
    assert code == 130 and report["outcome"] == "stopped", comp.output
    # The GCS hears the armed heartbeat at 1 Hz, so the stop lands before or just after the
    # take-off command (the window is one PARAM_SET round trip); either way: never climbs.
    takeoffs = [c["t"] for c in r.records("command") if c["command"] == 22 and c["src"][1] == 191]
    assert not [t for t in takeoffs if t >= fault_s], "take-off sent after the stop"
    if not takeoffs:
        assert report["failsafe"]["end"].startswith("not taken off"), report["failsafe"]
    heights = [-row["ned"][2] for row in r.records("pose") if row["t"] >= fault_s]
    assert heights and max(heights) < 1.0, max(heights)
    assert not r.records("armed")[-1]["armed"]
    offboard_or_guided = {"px4": (1.0, 6.0), "ardupilot": (1.0, 4.0)}[flavour]
    assert not [
        c
        for c in mode_commands_from_companion(r, fault_s)
        if c["command"] == 176 and tuple(c["params"][:2]) == offboard_or_guided
    ], "the companion asked for its own mode after the stop"
    later_modes = [m for t, m in modes(r) if t >= fault_s + 0.3]
    assert COMPANION_MODE[flavour] not in later_modes or flavour == "ardupilot"


def test_sigkill_leaves_it_to_the_autopilots_own_failsafe(tmp_path):
    def kill(rig_, comp):
        time.sleep(0.5)
        return comp.signal(signal.SIGKILL)

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r)
        with companion(tmp_path, profile) as comp:
            comp.wait_for("navigating", 40.0)
            fault_s = kill(r, comp)
            killed_wall_s = time.time()
            comp.wait(10)
            time.sleep(2.5)
        after = [(t, m) for t, m in modes(r) if t > fault_s]
    # PX4: offboard setpoint loss for COM_OF_LOSS_T (1 s) -> failsafe Hold, then its action.
    assert after and after[0][1] == "AUTO.LOITER" and 0.8 < after[0][0] - fault_s < 1.5, after
    # The flight recording stays readable up to its last flushed chunk (1 s) before the kill.
    flight = read_flight(comp.recording)
    assert not flight.complete and flight.profile_yaml() is not None
    assert flight.count("/vehicle/telemetry") > 20 and flight.count("/command/sent") > 5
    last_ns = flight.messages["/command/sent"][-1].log_time_ns
    assert killed_wall_s - last_ns / 1e9 < 2.0
    save_reaction(
        Reaction(
            "SIGKILL",
            "px4",
            "(autopilot)",
            fault_s,
            outcome="PX4 failsafe",
            action=after[0][1],
            action_s=after[0][0],
        )
    )


# --- the navigator misbehaves ----------------------------------------------------------------


@pytest.mark.parametrize(
    ("fault", "trigger"),
    [
        ("raise", "planner_error"),
        ("hang", "planner_stale"),
        ("nan", "planner_invalid"),
        ("inf", "planner_invalid"),
    ],
)
def test_navigator_faults_hover_at_once_then_hold(tmp_path, fault, trigger):
    mark = tmp_path / "fault.txt"

    def wait_mark(rig_, comp):
        deadline = time.monotonic() + 20
        while not mark.exists():
            assert time.monotonic() < deadline, comp.output
            time.sleep(0.02)
        return float(mark.read_text())

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r, planner=faulty_planner(fault, 1.5, mark))
        comp, report, code, fault_s = _flown(tmp_path, r, profile, wait_mark)
    assert code == 1 and report["outcome"] == "failsafe", comp.output
    reaction = _react(report, r, f"navigator {fault}", trigger, fault_s)
    _assert_hover_in_time(reaction)
    assert report["failsafe"]["hand_over_mode"] == "hold" and modes(r)[-1][1] == "AUTO.LOITER"
    values = [v for s in r.records("setpoint") for v in (*s["v"], s["yaw_rate"])]
    assert all(math.isfinite(v) for v in values)  # nothing not finite reached the autopilot
    # A hung call never returns: the stale command is what is seen first, and the process
    # still exited (`_flown` waited for it) with the navigator thread stuck.
    reaction.note = "process exited with the call still hung" if fault == "hang" else ""
    save_reaction(reaction)


# --- the vehicle's data goes bad ----------------------------------------------------------------


def test_position_stopped_with_heartbeats_alive_lands(tmp_path):
    def stop_position(rig_, comp):
        time.sleep(0.5)
        fault = time.monotonic()
        rig_.gcs_set_param("SIM_MAV_LPOS", 0)
        return fault

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r)
        comp, report, _code, fault_s = _flown(tmp_path, r, profile, stop_position)
    reaction = _react(report, r, "LOCAL_POSITION_NED stopped", "position", fault_s)
    _assert_hover_in_time(reaction)
    assert reaction.detected_s - fault_s < 0.5 + 0.3  # its timeout, plus one tick and transport
    assert report["failsafe"]["hand_over_mode"] == "land", comp.output
    save_reaction(reaction)


def test_gps_loss_the_estimator_verdict_is_read(tmp_path):
    def gps_off(rig_, comp):
        time.sleep(1.0)
        fault = time.monotonic()
        rig_.gcs_set_param("SIM_GPS_USED", 0)
        return fault

    with rig("px4", tmp_path) as r:
        profile = write_profile(
            tmp_path,
            r,
            goal=(8.0, 0.0),
            mission={"timeout_s": 40},
            safety={"geofence": {"radius_m": 15.0, "ceiling_m": 3.0}},
        )
        _comp, report, _code, fault_s = _flown(tmp_path, r, profile, gps_off)
    # PX4 dead-reckons for EKF2_NOAID_TOUT (5 s) and keeps sending LOCAL_POSITION_NED, so only
    # its estimator flags say the position is gone; its own failsafe follows (ALTCTL).
    found = [t for t in timeline(report) if t["trigger"] == "estimator" or t["state"] == "OPERATOR"]
    assert found, timeline(report)
    first = found[0]
    assert 4.5 < first["time_s"] - fault_s < 6.5
    assert last_setpoint(r) <= first["time_s"] + 1.0 + HOVER_BOUND_S
    hover_s = first_hover(r, first["time_s"]) if first["action"] == "HOVER" else None
    save_reaction(
        Reaction(
            "GPS lost (SIM_GPS_USED 0)",
            "px4",
            first["trigger"] or "takeover",
            fault_s,
            detected_s=first["time_s"],
            hover_s=hover_s,
            outcome=report["outcome"],
            note="PX4 keeps streaming a dead-reckoned position; flags are the signal",
        )
    )


def test_low_battery_lands(tmp_path):
    def drain(rig_, comp):
        time.sleep(0.5)
        # It drains to 12 %: under the companion's 20 %, over PX4's own critical 7 % (its hold).
        # Draining to 0 at 25 %/s left 0.5 s between the two, and a loaded CI saw PX4's hold
        # first (rightly a take-over).
        rig_.gcs_set_param("SIM_BAT_MIN_PCT", 12, int_param=False)
        rig_.gcs_set_param("SIM_BAT_DRAIN", 4.0, int_param=False)  # 25 %/s from here
        return time.monotonic()

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r, goal=(5.0, 0.0))
        _comp, report, _code, fault_s = _flown(tmp_path, r, profile, drain)
    crossed = next(p["t"] for p in r.records("pose") if p["t"] > fault_s and p["battery"] <= 20.0)
    reaction = _react(report, r, "battery low", "battery", crossed)
    _assert_hover_in_time(reaction)
    assert report["failsafe"]["hand_over_mode"] == "land"
    assert reaction.detected_s - crossed < 1.5  # SYS_STATUS at 2 Hz
    save_reaction(reaction)


def test_vehicle_not_following_its_commands_trips_tracking(tmp_path):
    def gust(rig_, comp):
        time.sleep(0.5)
        fault = time.monotonic()
        rig_.gcs_set_param("SIM_MAV_GUST", 1.5, int_param=False)  # drifts east at 1.5 m/s
        return fault

    with rig("px4", tmp_path) as r:
        profile = write_profile(
            tmp_path,
            r,
            goal=(6.0, 0.0),
            safety={
                "tracking": {
                    "max_error_m_s": 0.7,
                    "after_s": 1.0,
                    "action": "land",
                    "delay_s": 0.5,
                },
                "geofence": {"radius_m": 15.0, "ceiling_m": 3.0},
            },
        )
        comp, report, _code, fault_s = _flown(tmp_path, r, profile, gust)
    reaction = _react(report, r, "velocity not tracked (gust)", "tracking", fault_s)
    _assert_hover_in_time(reaction)
    assert 1.0 <= reaction.detected_s - fault_s < 1.0 + 0.6  # its 1 s, plus the lag to 0.7 m/s
    assert report["failsafe"]["hand_over_mode"] == "land", comp.output
    save_reaction(reaction)


def test_mission_timeout_lands(tmp_path):
    def nothing(rig_, comp):
        return comp.lines[0][0]

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r, goal=(5.0, 0.0), mission={"timeout_s": 5})
        _comp, report, _code, _ = _flown(tmp_path, r, profile, nothing)
    assert report["outcome"] == "timeout" and report["failsafe"]["hand_over_mode"] == "land"
    found = detection(report, "mission_timeout")
    reaction = _react(report, r, "mission timeout", "mission_timeout", found["time_s"])
    _assert_hover_in_time(reaction)
    save_reaction(reaction)


# --- the link ---------------------------------------------------------------------------------


def test_link_lost_and_restored_resumes_the_mission(tmp_path):
    def blip(rig_, comp):
        time.sleep(0.5)
        fault = rig_.relay.cut()
        # Silent after 0.5 s (the companion hovers), back after 0.8 s: before PX4's own
        # offboard-loss failsafe (COM_OF_LOSS_T 1 s; longer cuts end in its Return).
        time.sleep(0.8)
        rig_.relay.restore()
        return fault

    with rig("px4", tmp_path, relay=True) as r:
        profile = write_profile(tmp_path, r)
        comp, report, _code, fault_s = _flown(tmp_path, r, profile, blip)
    assert report["outcome"] == "reached", comp.output
    reaction = _react(report, r, "link lost 0.8 s, restored", "link", fault_s)
    assert reaction.detected_s - fault_s < 0.5 + 0.3
    states = [(t["state"], t["trigger"]) for t in timeline(report)]
    assert ("HOLD", "link") in states and ("NOMINAL", None) in states
    reaction.note = "resumed and reached the goal"
    save_reaction(reaction)


def test_link_lost_for_good_sends_hold_blind_then_stops_streaming(tmp_path):
    def cut(rig_, comp):
        time.sleep(0.5)
        return rig_.relay.cut()

    with rig("px4", tmp_path, relay=True) as r:
        profile = write_profile(tmp_path, r)
        comp, report, _code, fault_s = _flown(tmp_path, r, profile, cut)
        time.sleep(2.0)
        after = [(t, m) for t, m in modes(r) if t > fault_s]
    assert report["outcome"] == "link_lost", comp.output
    found = detection(report, "link", after_s=fault_s)
    # Nothing got through the cut link, so PX4's own offboard-loss failsafe took it.
    assert after and after[0][1] == "AUTO.LOITER", after
    save_reaction(
        Reaction(
            "link lost for good",
            "px4",
            "link",
            fault_s,
            detected_s=found["time_s"],
            outcome=report["outcome"],
            action=f"PX4 {after[0][1]}",
            action_s=after[0][0],
            note="hold sent blind 3x, then silent",
        )
    )


def test_spoofed_heartbeats_and_data_are_dropped_and_counted(tmp_path):
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    def spoof(rig_, comp):
        time.sleep(0.5)
        fault = time.monotonic()
        rig_.gcs_set_param("SIM_MAV_FUZZ", 70)  # 10 each kind, from the autopilot's own port
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        posctl = mavlink2.MAVLink_heartbeat_message(2, 12, 1 | 128, 3 << 16, 4, 3).pack(mav)
        lie = mavlink2.MAVLink_local_position_ned_message(0, 50, 50, -1, 0, 0, 0).pack(mav)
        port = int(rig_.url.rsplit(":", 1)[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as attacker:
            for _ in range(50):
                attacker.sendto(posctl, ("127.0.0.1", port))
                attacker.sendto(lie, ("127.0.0.1", port))
                time.sleep(0.01)
            # pymavlink's udpin made every sender a destination (126 datagrams in 6 s measured
            # on PX4 SIH); the companion sends only to its autopilot.
            attacker.settimeout(2.0)
            with pytest.raises(TimeoutError):
                attacker.recvfrom(65535)
        return fault

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r)
        comp, report, _code, fault_s = _flown(tmp_path, r, profile, spoof)
    assert report["outcome"] == "reached", comp.output  # no takeover, no teleport
    link = report["link"]
    assert link["foreign_datagrams"] == 100
    assert link["foreign_messages"] >= 20  # the other system's and other component's
    save_reaction(
        Reaction(
            "spoofed heartbeat / position",
            "px4",
            "(dropped)",
            fault_s,
            outcome=report["outcome"],
            note=f"{link['foreign_datagrams']} foreign datagrams, "
            f"{link['foreign_messages']} foreign messages counted",
        )
    )


def test_fuzzed_link_10000_packets_no_crash_every_bad_one_counted(tmp_path):
    def fuzz(rig_, comp):
        time.sleep(0.3)
        fault = time.monotonic()
        rig_.gcs_set_param("SIM_MAV_FUZZ", 5000)  # ~5 s of the autopilot's own port
        port = int(rig_.url.rsplit(":", 1)[1])
        rng = np.random.default_rng(1)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            for i in range(5000):  # and 5000 from another local process
                other.sendto(rng.bytes(int(rng.integers(1, 200))), ("127.0.0.1", port))
                if i % 100 == 0:
                    time.sleep(0.01)
        return fault

    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r, goal=(5.0, 0.0), mission={"timeout_s": 60})
        comp, report, _code, fault_s = _flown(tmp_path, r, profile, fuzz)
        stats = r.emulator.stop()
    assert report["outcome"] == "reached", comp.output
    sent = stats["fuzz_sent"]
    assert sum(sent.values()) == 5000
    link = report["link"]
    assert link["foreign_datagrams"] == 5000  # from another address: dropped unparsed
    # From the autopilot's own address each fuzzed datagram is counted once, whatever it held
    # (random bytes may also decode as an "unknown" id: pymavlink checks no CRC for those).
    # (The GCS's own heartbeats, forwarded to the companion's link once it is up, are dropped
    # there too.)
    assert 5000 <= link["dropped_datagrams"] <= 5000 + r.gcs.heartbeats_sent
    assert link["bad_datagrams"] >= sent["bad_crc"] + sent["truncated"]
    assert link["unknown_messages"] >= sent["unknown_id"]
    assert link["invalid_values"] == sent["nan_position"]
    assert link["foreign_messages"] >= sent["other_system"] + sent["other_component"]
    save_reaction(
        Reaction(
            "10,000 fuzzed packets",
            "px4",
            "(counted)",
            fault_s,
            outcome=report["outcome"],
            note=f"{link['bad_datagrams']} bad, {link['unknown_messages']} unknown, "
            f"{link['invalid_values']} invalid, {link['foreign_datagrams']} foreign",
        )
    )


# --- identity, signing, stream requests ---------------------------------------------------------


def test_ardupilot_port_with_stream_rates_zero_is_asked_and_flies(tmp_path):
    with rig("ardupilot", tmp_path) as r:
        profile = write_profile(tmp_path, r)
        with companion(tmp_path, profile) as comp:
            code = comp.wait(60)
        report = comp.report()
    assert code == 0 and report["outcome"] == "reached", comp.output
    asked = [c for c in r.records("command") if c["command"] == 511]
    assert {int(c["params"][0]) for c in asked} >= {32, 30, 193}  # position, attitude, EKF


def test_autopilot_that_never_sends_position_fails_before_arming(tmp_path):
    with rig("ardupilot", tmp_path, extra_args=("--param", "SIM_MAV_NOINT=1")) as r:
        profile = write_profile(tmp_path, r, vehicle={"ready_timeout_s": 4})
        with companion(tmp_path, profile) as comp:
            code = comp.wait(40)
        report = comp.report()
    assert code == 1 and report["outcome"] == "error", comp.output
    assert "LOCAL_POSITION_NED" in report["error"]
    assert not [c for c in r.records("command") if c["command"] == 400]  # never armed


def test_unsigned_companion_cannot_command_a_signing_autopilot(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("correct horse battery staple\n")
    with rig("px4", tmp_path, extra_args=("--signing-key", str(key))) as r:
        profile = write_profile(tmp_path, r)
        with companion(tmp_path, profile) as comp:
            code = comp.wait(60)
        unsigned = r.emulator.stop()["unsigned_rejected"]
    assert code == 1, comp.output
    assert r.records("setpoint") == [] and not r.records("armed")  # nothing it sent was taken
    assert unsigned > 0
    save_reaction(
        Reaction(
            "unsigned companion, signing autopilot",
            "px4",
            "(refused)",
            0.0,
            outcome="no command accepted",
            note=f"{unsigned} unsigned packets dropped",
        )
    )


def test_signed_both_ways_flies(tmp_path):
    key = tmp_path / "key.txt"
    key.write_text("correct horse battery staple\n")
    with rig("px4", tmp_path, extra_args=("--signing-key", str(key))) as r:
        profile = write_profile(tmp_path, r, vehicle={"signing": {"key_file": str(key)}})
        with companion(tmp_path, profile) as comp:
            code = comp.wait(60)
        report = comp.report()
    assert code == 0 and report["outcome"] == "reached", comp.output
    assert all(s["signed"] for s in r.records("setpoint"))


def test_home_is_not_the_ekf_origin_altitudes_are_above_home(tmp_path):
    with rig("px4", tmp_path, extra_args=("--origin-offset", "0.3,-0.2,0.6")) as r:
        profile = write_profile(tmp_path, r)
        with companion(tmp_path, profile) as comp:
            airborne = comp.wait_for("airborne", 40)
            code = comp.wait(60)
    assert code == 0, comp.output
    pose = next(p for p in r.records("pose") if p["t"] >= airborne)
    # The emulator records altitude above home: the take-off ended 1.0 m above home (with
    # the old EKF-origin arithmetic it would have stopped 0.6 m lower).
    assert -pose["ned"][2] > 0.65


# --- camera -------------------------------------------------------------------------------------


class CameraFeed:
    """H.264 over RTP to the companion, from this process: moving pictures, then a fault."""

    def __init__(self, port: int, sdp: Path) -> None:
        from sitl.video import RtpH264Streamer

        self.streamer = RtpH264Streamer("127.0.0.1", port, 160, 120, 15.0, sdp_path=sdp)
        self.mode = "moving"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.frozen_frame = None

    def _run(self) -> None:
        i = 0
        while not self._stop.is_set():
            if self.mode == "moving":
                image = np.zeros((120, 160, 3), np.uint8)
                image[:, (i * 3) % 160 :: 7] = 255
                image[(i * 2) % 120, :, 1] = 200
                self.frozen_frame = image
                self.streamer.send(image, time.time())
            elif self.mode == "frozen":
                self.streamer.send(self.frozen_frame, time.time())
            i += 1
            time.sleep(1 / 15)

    def __enter__(self) -> CameraFeed:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(2)
        self.streamer.close()


@pytest.mark.parametrize(
    ("fault", "trigger"), [("stopped", "camera_stale"), ("frozen", "camera_frozen")]
)
def test_camera_faults_hover_then_hold(tmp_path, fault, trigger):
    port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port.bind(("127.0.0.1", 0))
    video_port = port.getsockname()[1]
    port.close()
    sdp = tmp_path / "camera.sdp"
    with rig("px4", tmp_path) as r, CameraFeed(video_port, sdp) as cam:
        planner = faulty_planner(None, 0.0, tmp_path / "unused", uses_camera=True)
        profile = write_profile(
            tmp_path,
            r,
            planner=planner,
            goal=(5.5, 0.0),
            camera={"type": "rtp", "sdp": str(sdp)},
            safety={"geofence": {"radius_m": 8.0, "ceiling_m": 3.0}},
        )

        def camera_fault(rig_, comp):
            time.sleep(1.5)
            fault_s = time.monotonic()
            cam.mode = fault
            return fault_s

        _comp, report, _code, fault_s = _flown(tmp_path, r, profile, camera_fault)
    reaction = _react(report, r, f"camera {fault}", trigger, fault_s)
    _assert_hover_in_time(reaction)
    assert reaction.detected_s - fault_s < 1.0 + 0.5  # its threshold, plus the last frame's age
    assert report["failsafe"]["hand_over_mode"] == "hold"
    save_reaction(reaction)


# --- the fence ----------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [1])  # 50 more in bench/bench_geofence.py
def test_navigator_steering_at_the_fence_never_leaves_it(tmp_path, seed):
    radius = 3.0
    planner = {
        "type": "python",
        "target": "tests.support.fault_navigators:fence_pusher",
        "options": {"seed": seed, "turn_every_s": 2.5, "first_leg_s": 5.0},
    }
    with rig("px4", tmp_path) as r:
        profile = write_profile(
            tmp_path,
            r,
            planner=planner,
            mission={"timeout_s": 10},
            safety={
                "geofence": {
                    "radius_m": radius,
                    "ceiling_m": 3.0,
                    "stopping_time_s": 1.0,
                    "buffer_m": 0.3,
                }
            },
        )
        with companion(tmp_path, profile) as comp:
            comp.wait(60)
        report = comp.report()
    farthest = max(math.hypot(p["ned"][0], p["ned"][1]) for p in r.records("pose"))
    assert farthest < radius, (farthest, comp.output)
    assert report["failsafe"]["closest_fence_margin_m"] > 0
    assert report["failsafe"]["counters"]["fence_cuts"] > 0
    save_reaction(
        Reaction(
            f"navigator steering at the fence (seed {seed})",
            "px4",
            "geofence",
            0.0,
            outcome=report["outcome"],
            note=f"farthest {farthest:.2f} m of {radius} m, closest margin "
            f"{report['failsafe']['closest_fence_margin_m']:.2f} m",
        )
    )
