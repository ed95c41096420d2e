from pathlib import Path

import pytest
import yaml

from companion.errors import ConfigError
from companion.profile import load_profile

PROFILES = sorted(Path(__file__).parent.parent.joinpath("mission_profiles").glob("*.yaml"))


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.name)
def test_shipped_profiles_validate(path):
    profile = load_profile(path)
    assert profile.vehicle.type in ("px4", "ardupilot", "tello")


def write(tmp_path: Path, data) -> Path:
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def base() -> dict:
    return yaml.safe_load(PROFILES[0].read_text())


def error_for(tmp_path: Path, data) -> str:
    path = write(tmp_path, data)
    with pytest.raises(ConfigError) as info:
        load_profile(path)
    message = str(info.value)
    assert str(path) in message  # always names the file
    return message


def test_unknown_vehicle_type_names_field_and_allowed_values(tmp_path):
    data = base()
    data["vehicle"]["type"] = "inav"
    message = error_for(tmp_path, data)
    assert (
        "field 'vehicle.type': must be one of 'px4', 'ardupilot', 'tello', 'mavsdk', got 'inav'"
        in message
    )


def test_misspelt_field_is_rejected_not_ignored(tmp_path):
    data = base()
    data["limits"]["max_forwrd_m_s"] = 2.0
    message = error_for(tmp_path, data)
    assert "limits.max_forwrd_m_s" in message and "unknown field" in message


def test_out_of_range_value_says_the_bound(tmp_path):
    data = base()
    data["rates"]["setpoint_hz"] = 1
    message = error_for(tmp_path, data)
    assert "rates.setpoint_hz" in message and "2.5" in message


def test_bad_connection_url(tmp_path):
    data = base()
    data["vehicle"]["connection"] = "http://drone"
    message = error_for(tmp_path, data)
    assert "vehicle" in message and "pymavlink URL" in message


def test_inconsistent_altitudes(tmp_path):
    data = base()
    data["limits"]["takeoff_altitude_m"] = 5.0  # above max_altitude_m 3.0
    assert "max_altitude_m" in error_for(tmp_path, data)


def test_unknown_camera_type(tmp_path):
    data = base()
    data["camera"] = {"type": "gstreamer"}
    message = error_for(tmp_path, data)
    assert "camera" in message and "rtp" in message


def test_not_a_mapping_and_bad_yaml_and_missing_file(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_profile(path)
    path.write_text("name: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_profile(path)
    with pytest.raises(ConfigError, match="cannot read"):
        load_profile(tmp_path / "missing.yaml")


def test_a_key_given_twice_is_refused_naming_it_and_its_line(tmp_path):
    # PyYAML alone keeps the second: a repeated `battery:` would silently drop the first.
    path = tmp_path / "twice.yaml"
    path.write_text(
        "name: twice\nsafety:\n  battery: {min_remaining_pct: 30}\n  battery: {action: warn}\n"
    )
    with pytest.raises(ConfigError, match="duplicate key 'battery'") as caught:
        load_profile(path)
    assert str(path) in str(caught.value) and "line 4" in str(caught.value)


def test_planner_section_defaults_and_errors(tmp_path):
    assert load_profile(write(tmp_path, base())).planner.type == "goal_seeker"
    data = base()
    data["planner"] = {"type": "vint", "route": "r", "waypoint_idx": 2}
    assert "field 'planner.vint.waypoint_idx': unknown field" in error_for(tmp_path, data)
    data["planner"] = {"type": "vint", "route": "r", "goal_image": "g.jpg"}
    assert "either route" in error_for(tmp_path, data)
    data["planner"] = {"type": "vint", "waypoint_index": 7}
    assert "planner.vint.waypoint_index" in error_for(tmp_path, data)
    data["planner"] = {"type": "nomad"}
    assert "planner" in error_for(tmp_path, data)


def test_vint_planner_build_errors_name_the_field(tmp_path):
    from companion.app import build_navigator

    data = base()
    data["planner"] = {"type": "vint"}
    with pytest.raises(ConfigError, match=r"planner\.route"):
        build_navigator(load_profile(write(tmp_path, data)))
    data["planner"] = {"type": "vint", "route": str(tmp_path / "missing")}
    with pytest.raises(ConfigError, match=r"planner\.route: .*missing"):
        build_navigator(load_profile(write(tmp_path, data)))
    (tmp_path / "route").mkdir()
    import numpy as np
    from PIL import Image

    Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "route" / "0.jpg")
    data["planner"] = {"type": "vint", "route": str(tmp_path / "route"),
                       "checkpoint": str(tmp_path / "none.pt")}  # fmt: skip
    with pytest.raises(ConfigError, match=r"planner\.checkpoint: .*none\.pt not found"):
        build_navigator(load_profile(write(tmp_path, data)))
    data["camera"] = {"type": "none"}
    with pytest.raises(ConfigError, match="needs a camera"):
        build_navigator(load_profile(write(tmp_path, data)))


@pytest.mark.parametrize(("control_hz", "warned"), [(10, True), (20, False), (12, False)])
def test_vint_profile_warns_when_the_control_rate_spaces_plans_unlike_training(
    tmp_path, caplog, control_hz, warned
):
    """The committed checkpoint plans at 4 Hz; a 10 Hz loop can only plan every 0.3 s."""
    import numpy as np
    from PIL import Image

    from companion.app import build_navigator

    data = yaml.safe_load(Path(PROFILES[0].parent / "px4_sitl_vlfly.yaml").read_text())
    (tmp_path / "route").mkdir()
    for i in range(2):
        Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "route" / f"{i}.jpg")
    data["planner"]["route"] = str(tmp_path / "route")
    data["rates"]["control_hz"] = control_hz
    with caplog.at_level("WARNING", logger="companion.app"):
        navigator = build_navigator(load_profile(write(tmp_path, data)))
    assert navigator.plan_period_s == pytest.approx(0.25)
    messages = [r.getMessage() for r in caplog.records if r.name == "companion.app"]
    assert any("plans every 0.300 s" in m for m in messages) == warned


def test_sim_scenarios_match_the_simulator():
    from typing import get_args

    from companion.profile import SimScenario
    from sitl.world import SCENARIOS

    assert get_args(SimScenario) == tuple(SCENARIOS)


@pytest.mark.parametrize(
    ("operator", "field", "words"),
    [
        ({"rc": {"enabled": True, "channels": [0, 2]}}, "operator.rc.channels", "1-18"),
        ({"rc": {"action": "ignore"}}, "operator.rc.action", "'pause' or 'takeover'"),
        ({"mavlink": {"allowed_systems": [256]}}, "operator.mavlink.allowed_systems", "1-255"),
        ({"mqtt": {"topic_prefix": "vlfly/#"}}, "operator.mqtt.topic_prefix", "wildcards"),
        ({"mqtt": {"port": 0}}, "operator.mqtt.port", "greater than or equal to 1"),
        ({"pause_timeout_s": -1}, "operator.pause_timeout_s", "greater than 0"),
        ({"mqtt": {"tls": {}}}, "operator.mqtt.tls.ca_file", "required"),
    ],
)
def test_operator_section_errors_name_the_field(tmp_path, operator, field, words):
    data = base()
    data["operator"] = operator
    message = error_for(tmp_path, data)
    assert field in message and words in message, message


def test_goal_confirmation_always_needs_someone_to_ask(tmp_path):
    data = base()
    data["grounding"] = {"confirm_always": True}
    message = error_for(tmp_path, data)
    assert "grounding" in message and "on_ambiguous: ask" in message


def tello() -> dict:
    return yaml.safe_load(
        Path(__file__).parent.parent.joinpath("mission_profiles/tello_sitl_vlfly.yaml").read_text()
    )


def test_tello_profile_fields_and_the_combinations_it_refuses(tmp_path):
    profile = load_profile(write(tmp_path, tello()))
    assert (profile.vehicle.host, profile.vehicle.command_port) == ("127.0.0.1", 8889)
    assert profile.vehicle.connection == "udp:127.0.0.1:8889"
    assert profile.camera.type == "tello" and profile.safety.position.max_uncertainty_m == 2.0
    data = tello()
    data["vehicle"]["calibration"]["rc_per_ms"] = 90
    assert "field 'vehicle.tello.calibration.rc_per_ms': unknown field" in error_for(tmp_path, data)
    data = tello()
    data["vehicle"]["keepalive_s"] = 20
    assert "vehicle.tello.keepalive_s" in error_for(tmp_path, data)  # over the 15 s auto-land
    data = base()
    data["camera"] = {"type": "tello"}
    assert "camera.type 'tello' needs vehicle.type 'tello', not 'ardupilot'" in error_for(
        tmp_path, data
    )
    data = tello()
    data["operator"]["rc"] = {"enabled": True}
    assert "a Tello has no RC link" in error_for(tmp_path, data)
