import math
import types
import typing
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml
from pydantic import BaseModel

from companion.config_base import (
    COMMAND_AGE_MAX_S,
    CONFIRM_MAX_S,
    CONNECT_WAIT_MAX_S,
    LANDING_MAX_S,
    MISSION_MAX_S,
    PAUSE_MAX_S,
)
from companion.errors import ConfigError
from companion.profile import MissionProfile, load_profile, parse_profile

PROFILES = sorted(Path(__file__).resolve().parents[3].joinpath("mission_profiles").glob("*.yaml"))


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
    from companion.builders import build_navigator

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

    from companion.builders import build_navigator

    data = yaml.safe_load(Path(PROFILES[0].parent / "px4_sitl_vlfly.yaml").read_text())
    (tmp_path / "route").mkdir()
    for i in range(2):
        Image.fromarray(np.zeros((48, 64, 3), np.uint8)).save(tmp_path / "route" / f"{i}.jpg")
    data["planner"]["route"] = str(tmp_path / "route")
    data["rates"]["control_hz"] = control_hz
    with caplog.at_level("WARNING", logger="companion.builders"):
        navigator = build_navigator(load_profile(write(tmp_path, data)))
    assert navigator.plan_period_s == pytest.approx(0.25)
    messages = [r.getMessage() for r in caplog.records if r.name == "companion.builders"]
    assert any("plans every 0.300 s" in m for m in messages) == warned


def test_sim_scenarios_match_the_simulator():
    from typing import get_args

    from companion.sim_config import SimScenario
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
        Path(__file__)
        .resolve()
        .parents[3]
        .joinpath("mission_profiles/tello_sitl_vlfly.yaml")
        .read_text()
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


# --- every number finite and bounded (issue 30, finding 5) ------------------------------------

#: Float fields where a negative value is meaningful, with the reason (everything else must
#: refuse one): keep this short.
NEGATIVE_ALLOWED = {
    ("WaypointNed", "north_m"): "a point north of home or south of it (goal, waypoint, polygon)",
    ("WaypointNed", "east_m"): "a point east of home or west of it",
}

#: Just enough data for the models with required fields (beyond a `type:` tag): a model added
#: later with a required field fails the walk below with "Field required" until it is here.
REQUIRED = {
    "MissionProfile": {"name": "walk", "vehicle": {"type": "px4", "connection": "udpin:0.0.0.0:1"}},
    "MavlinkVehicleConfig": {"connection": "udpin:0.0.0.0:14540"},
    "OpenAiEncoderConfig": {"base_url": "http://127.0.0.1:1/v1", "model": "m"},
    "TransformersEncoderConfig": {"model_path": "m"},
    "HfClipRetrieverConfig": {"model_path": "m"},
    "PythonPlannerConfig": {"target": "pkg.mod:factory"},
    "OpenCvCameraConfig": {"source": 0},
    "WaypointNed": {"north_m": 1.0, "east_m": 1.0},
    "SigningConfig": {"key_file": "key"},
    "MqttTlsConfig": {"ca_file": "ca.pem"},
    "GroundingItem": {"name": "cup"},
}


def _members(annotation: Any) -> tuple[list[Any], bool]:
    """The types a field may hold (Optional, unions and Annotated unpacked) and whether it is a
    list of them."""
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _members(typing.get_args(annotation)[0])
    if origin is list:
        inner, _ = _members(typing.get_args(annotation)[0])
        return inner, True
    if origin in (typing.Union, types.UnionType):
        found: list[Any] = []
        kinds = set()
        for arg in typing.get_args(annotation):
            inner, is_list = _members(arg)
            if inner:  # not None
                kinds.add(is_list)
            found += inner
        assert len(kinds) <= 1, f"a union of lists and not lists: {annotation} (extend the walk)"
        return found, kinds == {True}
    return ([] if annotation is type(None) else [annotation]), False


def _minimal(model: type[BaseModel]) -> dict[str, Any]:
    data = dict(REQUIRED.get(model.__name__, {}))
    tag = model.model_fields.get("type")
    if tag is not None and typing.get_origin(tag.annotation) is typing.Literal:
        data["type"] = typing.get_args(tag.annotation)[0]
    return data


def float_fields(
    model: type[BaseModel], loc: tuple[str, ...] = ()
) -> Iterator[tuple[type[BaseModel], tuple[str, ...], Callable[[float], dict[str, Any]]]]:
    """Every float field reachable from `model`, through nested models, Optional, lists and
    (discriminated) unions: (owner model, the names its error location holds, a function
    that builds valid data for `model` with that one field set to a value)."""
    for name, info in model.model_fields.items():
        members, is_list = _members(info.annotation)
        if float in members:

            def build(value: float, name: str = name) -> dict[str, Any]:
                return {**_minimal(model), name: value}

            yield model, (*loc, name), build
        for sub in members:
            if not (isinstance(sub, type) and issubclass(sub, BaseModel)):
                continue
            for owner, sub_loc, sub_build in float_fields(sub, (*loc, name)):

                def build(
                    value: float, name: str = name, sub_build=sub_build, is_list=is_list
                ) -> dict[str, Any]:
                    inner = sub_build(value)
                    return {**_minimal(model), name: [inner] if is_list else inner}

                yield owner, sub_loc, build


FLOAT_FIELDS = list(float_fields(MissionProfile))


def _refusal(build: Callable[[float], dict[str, Any]], value: float) -> str:
    with pytest.raises(ConfigError) as info:
        parse_profile(build(value), Path("walk.yaml"))
    return str(info.value)


def _names_the_field(message: str, loc: tuple[str, ...]) -> bool:
    """Some error line names the field: its path's names, in order (a discriminated union
    adds its tag to the path, so the names may have more between them)."""
    for line in message.splitlines():
        at = 0
        for name in loc:
            at = line.find(name, at)
            if at < 0:
                break
            at += len(name)
        else:
            return True
    return False


def test_the_walk_finds_the_float_fields_of_every_part_of_the_schema():
    """The walk itself: the fields named in issue 30, and one in each kind of nesting (a union
    member, an Optional model, a list of models, a backend config from models/)."""
    paths = {".".join(loc) for _, loc, _ in FLOAT_FIELDS}
    for path in (
        "operator.pause_timeout_s",
        "mission.timeout_s",
        "safety.landing_timeout_s",
        "operator.mqtt.command_max_age_s",
        "vehicle.reply_timeout_s",  # TelloVehicleConfig, a member of the vehicle union
        "vehicle.calibration.rc_per_m_s",
        "safety.geofence.polygon.north_m",  # a list of models
        "planner.goal_threshold",  # float | None, in a union member
        "grounding.encoder.timeout_s",  # models/instruction
        "grounding.retriever.logit_scale",  # models/retrieval
        "safety.geofence.brake_m_s2",
    ):
        assert path in paths, path
    assert len(FLOAT_FIELDS) > 70


@pytest.mark.parametrize(
    ("owner", "loc", "build"),
    FLOAT_FIELDS,
    ids=[f"{'.'.join(loc)}({owner.__name__})" for owner, loc, _ in FLOAT_FIELDS],
)
def test_every_float_field_refuses_inf_nan_and_a_negative_value_naming_it(owner, loc, build):
    default = owner.model_fields[loc[-1]].default
    if isinstance(default, float):  # the data is valid but for the value under test
        parse_profile(build(default), Path("walk.yaml"))
    for value in (math.inf, -math.inf, math.nan):
        message = _refusal(build, value)
        assert _names_the_field(message, loc), (value, message)
        assert "walk.yaml" in message
    if (owner.__name__, loc[-1]) not in NEGATIVE_ALLOWED:
        message = _refusal(build, -1.0)
        assert _names_the_field(message, loc), message


@pytest.mark.parametrize(
    "path",
    [
        "operator.pause_timeout_s",
        "mission.timeout_s",
        "safety.landing_timeout_s",
        "operator.mqtt.command_max_age_s",
    ],
)
def test_the_infinite_timeouts_of_issue_30_are_refused_from_a_yaml_file(tmp_path, path):
    """`.inf` in YAML is a float: it passed `gt=0` and a pause, a mission, a landing or an
    MQTT command's age never ran out."""
    data = base()
    *parents, leaf = path.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    node[leaf] = math.inf
    written = write(tmp_path, data)
    assert f"{leaf}: .inf" in written.read_text()
    message = error_for(tmp_path, data)
    assert f"field '{path}': Input should be a finite number" in message, message


@pytest.mark.parametrize(
    ("path", "bound"),
    [
        ("operator.pause_timeout_s", PAUSE_MAX_S),
        ("mission.timeout_s", MISSION_MAX_S),
        ("safety.landing_timeout_s", LANDING_MAX_S),
        ("operator.mqtt.command_max_age_s", COMMAND_AGE_MAX_S),
        ("grounding.confirm_timeout_s", CONFIRM_MAX_S),
        ("vehicle.connect_timeout_s", CONNECT_WAIT_MAX_S),
        ("vehicle.ready_timeout_s", CONNECT_WAIT_MAX_S),
    ],
)
def test_what_means_wait_this_long_has_an_upper_bound(tmp_path, path, bound):
    data = base()
    *parents, leaf = path.split(".")
    node = data
    for key in parents:
        node = node.setdefault(key, {})
    node[leaf] = bound
    load_profile(write(tmp_path, data))
    node[leaf] = bound + 1
    message = error_for(tmp_path, data)
    assert _names_the_field(message, tuple(path.split("."))), message  # vehicle.ardupilot...
    assert f"less than or equal to {bound:g}" in message


def test_a_speed_the_fence_cannot_stop_is_refused_naming_the_fields_and_the_file(tmp_path):
    data = base()
    data["limits"]["max_forward_m_s"] = 6.0
    data["safety"]["geofence"] = {"radius_m": 12.0}  # stopping from 6.02 m/s takes 13.87 m
    message = error_for(tmp_path, data)
    for name in ("safety.geofence.radius_m 12", "limits.max_forward_m_s", "max_lateral_m_s",
                 "stopping_time_s", "rates.setpoint_hz", "brake_m_s2", "13.87"):  # fmt: skip
        assert name in message, message
    data["safety"]["geofence"] = {"radius_m": 12.0, "brake_m_s2": 3.0, "stopping_time_s": 0.5}
    load_profile(write(tmp_path, data))  # 6.02 x 0.55 + 6.02^2 / 6 + 0.3 = 9.6 m: fits
