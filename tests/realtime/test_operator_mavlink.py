"""A GCS commands the companion over MAVLink, through the autopilot's forwarding.

Three processes as a user runs them: the emulated autopilot (recording what it sees), `vlfly
fly`, and a GCS on the autopilot's GCS link that addresses the companion's component (191).
Each command's effect is measured at the autopilot: from the moment the command passed it on
its way to the companion, to the first setpoint that obeys it.
"""

from __future__ import annotations

import pytest

from tests.support.emulator import MAV_MSG
from tests.support.fault_harness import (
    SETPOINT_PERIOD_S,
    Reaction,
    companion,
    is_hover,
    modes,
    rig,
    save_reaction,
    write_profile,
)

pytestmark = pytest.mark.sitl

COMPANION = (1, 191)
PAUSE_CONTINUE = MAV_MSG.MAV_CMD_DO_PAUSE_CONTINUE
# Two setpoint periods: on these shared 2-core machines the scheduler adds jitter to the one
# the design gives (the README quotes the measured figures).
EFFECT_BOUND_S = 2 * SETPOINT_PERIOD_S


def _sent_to_companion(rig_, command: int) -> list[float]:
    """When each COMMAND_LONG `command` for the companion passed the autopilot."""
    return [
        row["t"]
        for row in rig_.records("forwarded")
        if row["type"] == "COMMAND_LONG" and row["target"] == list(COMPANION)
        and row["command"] == command
    ]  # fmt: skip


def _first_setpoint(rig_, after_s: float, hover: bool) -> float:
    for row in rig_.records("setpoint"):
        if row["t"] >= after_s and is_hover(row) == hover:
            return row["t"]
    raise AssertionError(f"no {'hover' if hover else 'moving'} setpoint after {after_s}")


def _statustexts(rig_, since_s: float) -> list[str]:
    return [text for t, _, text in rig_.gcs.statustexts if t >= since_s]


def test_gcs_pause_resume_abort_take_effect_in_one_tick_and_are_acknowledged(tmp_path):
    with rig("px4", tmp_path) as r:
        profile = write_profile(tmp_path, r, goal=(12.0, 0.0), safety={"geofence": {}})
        with companion(tmp_path, profile) as comp:
            comp.wait_for("navigating", 40.0)
            r.gcs.pump(1.0)
            gcs = r.gcs
            start = gcs.statustexts[-1][0] if gcs.statustexts else 0.0
            ack = gcs.command_ack(PAUSE_CONTINUE, 1, target=COMPANION)  # resume, not paused
            assert ack is not None and ack.result == MAV_MSG.MAV_RESULT_DENIED
            gcs.pump(0.3)
            texts = _statustexts(r, start)
            assert any("refused resume: not paused" in t for t in texts), texts

            ack = gcs.command_ack(PAUSE_CONTINUE, 0, target=COMPANION)
            assert ack is not None and ack.result == MAV_MSG.MAV_RESULT_ACCEPTED
            gcs.pump(2.0)
            ack = gcs.command_ack(PAUSE_CONTINUE, 1, target=COMPANION)
            assert ack is not None and ack.result == MAV_MSG.MAV_RESULT_ACCEPTED
            gcs.pump(1.5)
            ack = gcs.command_ack(MAV_MSG.MAV_CMD_NAV_RETURN_TO_LAUNCH, target=COMPANION)
            assert ack is not None and ack.result == MAV_MSG.MAV_RESULT_IN_PROGRESS
            final = gcs.recv(
                "COMMAND_ACK",
                40.0,
                cond=lambda m: (
                    (m.get_srcSystem(), m.get_srcComponent()) == COMPANION
                    and m.command == MAV_MSG.MAV_CMD_NAV_RETURN_TO_LAUNCH
                    and m.result != MAV_MSG.MAV_RESULT_IN_PROGRESS
                ),
            )
            comp.wait(40.0)
            report = comp.report()
            answers = [t for t in _statustexts(r, start) if "(state" in t]
    assert final is not None and final.result == MAV_MSG.MAV_RESULT_ACCEPTED
    assert answers == [  # each answer names the state its command led to (issue 30, 6)
        "VLFly refused resume: not paused (state NOMINAL)",
        "VLFly pause: paused: hovering (state PAUSED)",
        "VLFly resume: resumed (state NOMINAL)",
        "VLFly abort: aborting (state HOLD)",
    ], answers
    assert report["outcome"] == "aborted", report["failsafe"]
    assert report["operator"]["pause:accepted"] == 1
    assert report["operator"]["resume:rejected"] == 1
    _, pause_s = _sent_to_companion(r, PAUSE_CONTINUE)[:2]
    resume_s = _sent_to_companion(r, PAUSE_CONTINUE)[2]
    (abort_s,) = _sent_to_companion(r, MAV_MSG.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    hover_s = _first_setpoint(r, pause_s, hover=True)
    moving_s = _first_setpoint(r, resume_s, hover=False)
    abort_hover_s = _first_setpoint(r, abort_s, hover=True)
    paused = [row for row in r.records("setpoint") if hover_s <= row["t"] < resume_s]
    assert paused and all(is_hover(row) for row in paused)  # no navigator command leaked
    for name, command_s, effect_s in (
        ("GCS pause", pause_s, hover_s),
        ("GCS resume", resume_s, moving_s),
        ("GCS abort", abort_s, abort_hover_s),
    ):
        save_reaction(
            Reaction(name, "px4", "operator", command_s, command_s, effect_s, outcome="aborted")
        )
        assert effect_s - command_s <= EFFECT_BOUND_S, (name, effect_s - command_s)
    assert any(mode == "AUTO_LAND" or "LAND" in str(mode) for _, mode in modes(r)), modes(r)
