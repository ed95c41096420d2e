"""The failsafe state machine, as tables: step the clock and the conditions, assert the action.

Modelled on PX4's failsafe simulation tests (`commander/failsafe/failsafe_test.cpp`): each row
is (time, conditions, takeover, can_hover) -> (state, action, deciding trigger).
"""

from __future__ import annotations

import pytest

from companion.safety.failsafe import (
    Action,
    Clears,
    Failsafe,
    State,
    Trigger,
    TriggerPolicy,
)

A, S, T = Action, State, Trigger
POLICIES = {
    T.ARRIVED: TriggerPolicy(A.LAND, 1.0, Clears.NEVER),
    T.STOP: TriggerPolicy(A.LAND, 2.0, Clears.NEVER),
    T.STOP_NOW: TriggerPolicy(A.HOLD, 0.0, Clears.NEVER),
    T.MISSION_ERROR: TriggerPolicy(A.HOLD, 1.0, Clears.NEVER),
    T.LINK: TriggerPolicy(A.HOLD, 2.0),
    T.POSITION: TriggerPolicy(A.LAND, 1.0),
    T.CAMERA_STALE: TriggerPolicy(A.HOLD, 5.0),
    T.GEOFENCE: TriggerPolicy(A.HOLD, 2.0),
    T.BATTERY: TriggerPolicy(A.LAND, 1.0, Clears.NEVER),
    T.TRACKING: TriggerPolicy(A.WARN, 0.0),
    T.PLANNER_ERROR: TriggerPolicy(A.RETURN, 3.0),
}


def run_table(rows, policies=POLICIES, recovery_rate=0.25):
    """rows: (t, {trigger: reason}, takeover, can_hover, expected (state, action, trigger))."""
    fs = Failsafe(policies, recovery_rate=recovery_rate)
    for t, conditions, takeover, can_hover, expected in rows:
        decision = fs.update(t, conditions, takeover=takeover, can_hover=can_hover)
        got = (decision.state, decision.action, decision.trigger)
        assert got == expected, f"t={t}: {got} != {expected}"
    return fs


def c(*triggers):
    return {t: f"{t} condition" for t in triggers}


NOMINAL = (S.NOMINAL, A.NONE, None)


def test_nominal_when_nothing_holds():
    run_table([(0.0, {}, None, True, NOMINAL), (1.0, {}, None, True, NOMINAL)])


def test_hover_for_the_delay_then_act():
    run_table(
        [
            (0.0, c(T.LINK), None, True, (S.HOLD, A.HOVER, T.LINK)),
            (1.9, c(T.LINK), None, True, (S.HOLD, A.HOVER, T.LINK)),
            (2.0, c(T.LINK), None, True, (S.HOLD, A.HOLD, T.LINK)),
        ]
    )


def test_cleared_before_the_delay_goes_back_to_nominal():
    run_table(
        [
            (0.0, c(T.CAMERA_STALE), None, True, (S.HOLD, A.HOVER, T.CAMERA_STALE)),
            (1.0, {}, None, True, NOMINAL),
            (2.0, {}, None, True, NOMINAL),
        ]
    )


def test_hand_over_is_final_even_when_the_condition_clears():
    run_table(
        [
            (0.0, c(T.LINK), None, True, (S.HOLD, A.HOVER, T.LINK)),
            (2.0, c(T.LINK), None, True, (S.HOLD, A.HOLD, T.LINK)),
            (3.0, {}, None, True, (S.HOLD, A.HOLD, T.LINK)),
            (9.0, {}, None, True, (S.HOLD, A.HOLD, T.LINK)),
        ]
    )


def test_flapping_condition_escalates_instead_of_restarting_its_delay():
    # On 0.8 s, off 0.2 s: the charge runs up 0.8 and down 0.05 per cycle: escalates in the
    # third cycle (a restarting delay would never reach 2 s).
    t = 0.0
    escalated_at = None
    fs = Failsafe(POLICIES)
    for _cycle in range(6):
        for on in (True, False):
            span = 0.8 if on else 0.2
            end = t + span
            while t < end - 1e-9:
                decision = fs.update(t, c(T.LINK) if on else {}, can_hover=True)
                if decision.action is A.HOLD and escalated_at is None:
                    escalated_at = t
                t = round(t + 0.05, 5)
    assert escalated_at is not None and 2.0 < escalated_at < 3.0


def test_most_severe_action_wins():
    run_table(
        [
            (0.0, c(T.CAMERA_STALE, T.POSITION), None, True, (S.HOLD, A.HOVER, T.POSITION)),
            (1.0, c(T.CAMERA_STALE, T.POSITION), None, True, (S.LANDING, A.LAND, T.POSITION)),
        ]
    )


def test_a_more_severe_action_replaces_a_milder_hand_over_but_not_the_reverse():
    run_table(
        [
            (0.0, c(T.STOP_NOW), None, True, (S.HOLD, A.HOLD, T.STOP_NOW)),
            (0.1, c(T.BATTERY), None, True, (S.HOLD, A.HOLD, T.STOP_NOW)),  # battery hovers first
            (1.1, c(T.BATTERY), None, True, (S.LANDING, A.LAND, T.BATTERY)),
            (1.2, c(T.GEOFENCE), None, True, (S.LANDING, A.LAND, T.BATTERY)),
        ]
    )


def test_takeover_wins_over_everything_and_stays():
    run_table(
        [
            (0.0, c(T.LINK), None, True, (S.HOLD, A.HOVER, T.LINK)),
            (0.5, c(T.LINK), "POSCTL", True, (S.OPERATOR, A.NONE, None)),
            (5.0, c(T.LINK, T.BATTERY), None, True, (S.OPERATOR, A.NONE, None)),
        ]
    )


def test_takeover_during_a_landing_the_companion_commanded():
    run_table(
        [
            (0.0, c(T.ARRIVED), None, True, (S.HOLD, A.HOVER, T.ARRIVED)),
            (1.0, {}, None, True, (S.LANDING, A.LAND, T.ARRIVED)),
            (3.0, {}, "POSCTL", True, (S.OPERATOR, A.NONE, None)),
        ]
    )


def test_where_hovering_is_impossible_a_trigger_acts_at_once():
    run_table(
        [
            (0.0, c(T.STOP), None, False, (S.LANDING, A.LAND, T.STOP)),
        ]
    )


def test_latched_trigger_stays_after_its_condition_is_gone():
    run_table(
        [
            (0.0, c(T.ARRIVED), None, True, (S.HOLD, A.HOVER, T.ARRIVED)),
            (0.5, {}, None, True, (S.HOLD, A.HOVER, T.ARRIVED)),
            (1.0, {}, None, True, (S.LANDING, A.LAND, T.ARRIVED)),
        ]
    )


def test_second_stop_supersedes_the_first_stops_land():
    run_table(
        [
            (0.0, c(T.STOP), None, True, (S.HOLD, A.HOVER, T.STOP)),
            (0.5, c(T.STOP_NOW), None, True, (S.HOLD, A.HOLD, T.STOP_NOW)),
            (5.0, {}, None, True, (S.HOLD, A.HOLD, T.STOP_NOW)),  # never the first stop's land
        ]
    )


def test_second_stop_after_the_landing_began_keeps_landing():
    run_table(
        [
            (0.0, c(T.STOP), None, True, (S.HOLD, A.HOVER, T.STOP)),
            (2.0, {}, None, True, (S.LANDING, A.LAND, T.STOP)),
            (3.0, c(T.STOP_NOW), None, True, (S.LANDING, A.LAND, T.STOP)),
        ]
    )


def test_warnings_are_announced_once_per_episode_and_do_not_take_over():
    fs = Failsafe(POLICIES)
    first = fs.update(0.0, c(T.TRACKING))
    assert first.action is A.NONE and first.state is S.NOMINAL
    assert first.transition is not None and first.transition.action is A.WARN
    assert fs.update(0.1, c(T.TRACKING)).transition is None
    assert fs.update(0.2, {}).transition is None
    again = fs.update(0.3, c(T.TRACKING))
    assert again.transition is not None and again.transition.action is A.WARN


def test_every_change_is_a_transition_with_its_reason():
    fs = run_table(
        [
            (0.0, {}, None, True, NOMINAL),
            (1.0, c(T.LINK), None, True, (S.HOLD, A.HOVER, T.LINK)),
            (2.0, {}, None, True, NOMINAL),
            (3.0, c(T.POSITION), None, True, (S.HOLD, A.HOVER, T.POSITION)),
            (4.0, c(T.POSITION), None, True, (S.LANDING, A.LAND, T.POSITION)),
        ]
    )
    got = [(t.time_s, t.state, t.action, t.trigger) for t in fs.transitions]
    assert got == [
        (1.0, S.HOLD, A.HOVER, T.LINK),
        (2.0, S.NOMINAL, A.NONE, None),
        (3.0, S.HOLD, A.HOVER, T.POSITION),
        (4.0, S.LANDING, A.LAND, T.POSITION),
    ]
    assert fs.transitions[-1].reason == "position condition"
    assert fs.transitions[-1].as_dict()["action"] == "LAND"


def test_finish_is_done_and_nothing_changes_it():
    fs = Failsafe(POLICIES)
    fs.update(0.0, c(T.ARRIVED))
    fs.update(1.0, {})
    done = fs.finish(10.0, "landed")
    assert done.state is S.DONE and done.transition is not None
    assert fs.update(11.0, c(T.LINK), takeover="POSCTL").state is S.DONE
    assert fs.is_final


def test_resume_from_operator_forgets_latched_triggers():
    fs = Failsafe(POLICIES)
    fs.update(0.0, c(T.BATTERY))
    fs.update(0.5, {}, takeover="POSCTL")
    assert fs.state is S.OPERATOR
    fs.resume(1.0)
    assert fs.update(1.1, {}).state is S.NOMINAL and not fs.is_final
    fs.finish(2.0, "landed")
    with pytest.raises(RuntimeError):
        fs.resume(3.0)


def test_unknown_trigger_and_bad_policies_are_refused():
    fs = Failsafe({T.LINK: TriggerPolicy(A.HOLD, 1.0)})
    with pytest.raises(KeyError, match="geofence"):
        fs.update(0.0, c(T.GEOFENCE))
    with pytest.raises(ValueError, match=">= 0"):
        TriggerPolicy(A.HOLD, float("nan"))
    with pytest.raises(ValueError, match="hovers first"):
        TriggerPolicy(A.HOVER, 1.0)


def test_exhaustive_single_trigger_rows():
    """Every trigger alone, with and without hovering: the action is its policy's, after its
    delay (hovering first) or at once (no hovering), never anything else."""
    for trigger, policy in POLICIES.items():
        for can_hover in (True, False):
            fs = Failsafe(POLICIES)
            first = fs.update(0.0, c(trigger), can_hover=can_hover)
            later = fs.update(policy.delay_s + 0.01, c(trigger), can_hover=can_hover)
            if policy.action is A.WARN:
                assert first.action is A.NONE and later.action is A.NONE
                continue
            if can_hover and policy.delay_s > 0:
                assert first.action is A.HOVER, trigger
            else:
                assert first.action is policy.action, trigger
            assert later.action is policy.action, trigger
            assert later.trigger is trigger


PAUSE_POLICIES = {**POLICIES, T.PAUSE: TriggerPolicy(A.HOLD, 10.0)}


def test_a_pause_hovers_while_held_and_resumes_without_a_trace():
    fs = run_table(
        [
            (0.0, {}, None, True, NOMINAL),
            (1.0, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
            (5.0, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
            (6.0, {}, None, True, NOMINAL),
        ],
        policies=PAUSE_POLICIES,
    )
    assert [t.state for t in fs.transitions] == [S.PAUSED, S.NOMINAL]
    assert not fs.is_final


def test_a_pause_waits_out_the_take_off_then_hovers():
    run_table(
        [
            (0.0, c(T.PAUSE), None, False, NOMINAL),  # taking off: the autopilot flies
            (3.0, c(T.PAUSE), None, False, NOMINAL),
            (3.1, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
        ],
        policies=PAUSE_POLICIES,
    )


def test_a_pause_nobody_ends_hands_over_after_its_delay():
    run_table(
        [
            (0.0, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
            (9.9, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
            (10.0, c(T.PAUSE), None, True, (S.HOLD, A.HOLD, T.PAUSE)),
            (11.0, {}, None, True, (S.HOLD, A.HOLD, T.PAUSE)),  # handed over: final
        ],
        policies=PAUSE_POLICIES,
    )


def test_a_fault_while_paused_still_escalates_and_a_stop_wins():
    run_table(
        [
            (0.0, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
            (1.0, c(T.PAUSE, T.POSITION), None, True, (S.HOLD, A.HOVER, T.POSITION)),
            (2.0, c(T.PAUSE, T.POSITION), None, True, (S.LANDING, A.LAND, T.POSITION)),
        ],
        policies=PAUSE_POLICIES,
    )
    run_table(
        [
            (0.0, c(T.PAUSE), None, True, (S.PAUSED, A.HOVER, T.PAUSE)),
            (1.0, c(T.PAUSE), "POSCTL", True, (S.OPERATOR, A.NONE, None)),
        ],
        policies=PAUSE_POLICIES,
    )
