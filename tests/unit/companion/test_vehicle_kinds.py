"""The registry of vehicle kinds: every `vehicle.type` the schema accepts builds its backend
from its section, imports only that backend, and a kind it cannot build names the field."""

import subprocess
import sys
import typing
from pathlib import Path

import pytest

from companion.builders import build_vehicle
from companion.errors import ConfigError
from companion.profile import parse_profile
from companion.vehicle import kinds
from companion.vehicle.kinds import VEHICLE_KINDS, VehicleConfig, vehicle_class

ROOT = Path(__file__).resolve().parents[3]


def _schema_kinds() -> set[str]:
    union = typing.get_args(VehicleConfig)[0]
    tags: set[str] = set()
    for model in typing.get_args(union):
        tags.update(typing.get_args(model.model_fields["type"].annotation))
    return tags


def test_the_registry_names_every_kind_the_schema_accepts():
    assert set(VEHICLE_KINDS) == _schema_kinds()


def test_each_backend_is_built_from_its_section(tmp_path):
    key = tmp_path / "signing.key"
    key.write_text("a" * 64)
    px4 = parse_profile(
        {
            "name": "t",
            "vehicle": {
                "type": "ardupilot",
                "connection": "udpin:127.0.0.1:14550",
                "autopilot_system_id": 7,
                "companion_component_id": 195,
                "heartbeat_timeout_s": 2.5,
                "signing": {"key_file": str(key), "link_id": 3},
            },
        },
        Path("t.yaml"),
    )
    vehicle = build_vehicle(px4)
    assert type(vehicle).__name__ == "MavlinkVehicle"
    assert vehicle.url == "udpin:127.0.0.1:14550"
    assert vehicle.autopilot_id == (7, 1)
    assert vehicle.companion_id == (7, 195)  # the autopilot's system id, our component
    assert vehicle._link_timeout_s == 2.5

    tello = parse_profile(
        {
            "name": "t",
            "vehicle": {
                "type": "tello",
                "host": "127.0.0.1",
                "command_port": 9000,
                "attempts": 2,
                "calibration": {"rc_per_m_s": 80.0, "dead_band": 3},
            },
            "camera": {"type": "tello"},
        },
        Path("t.yaml"),
    )
    vehicle = build_vehicle(tello)
    assert type(vehicle).__name__ == "TelloVehicle"
    assert vehicle.address == ("127.0.0.1", 9000)
    assert vehicle.attempts == 2
    assert (vehicle.calibration.rc_per_m_s, vehicle.calibration.dead_band) == (80.0, 3)
    assert vehicle.stream_video  # the profile's camera is the drone's own

    mavsdk = parse_profile(
        {"name": "t", "vehicle": {"type": "mavsdk", "heartbeat_timeout_s": 4.0}}, Path("t.yaml")
    )
    vehicle = build_vehicle(mavsdk)
    assert type(vehicle).__name__ == "MavsdkVehicle"
    assert (vehicle.url, vehicle.link_timeout_s) == ("udpin://0.0.0.0:14540", 4.0)


def test_choosing_px4_imports_no_other_backend():
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from companion.builders import build_vehicle\n"
        "from companion.profile import load_profile\n"
        "build_vehicle(load_profile(Path('mission_profiles/px4_sitl.yaml')))\n"
        "print(sorted(m for m in sys.modules if 'tello' in m or 'mavsdk' in m))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True
    )
    assert (
        out.stdout.strip()
        == "['companion.vehicle.mavsdk_config', 'companion.vehicle.tello_config']"
    )


def test_a_kind_that_cannot_be_built_names_the_field(monkeypatch):
    with pytest.raises(ConfigError, match=r"vehicle.type 'blimp': not a registered vehicle kind"):
        vehicle_class("blimp")
    monkeypatch.setitem(kinds.VEHICLE_KINDS, "blimp", "companion.vehicle.no_such_module:Blimp")
    with pytest.raises(
        ConfigError, match=r"vehicle.type 'blimp': cannot import companion\.vehicle"
    ):
        vehicle_class("blimp")


def test_each_backend_states_what_it_can_do_beyond_the_verbs():
    """`Vehicle.capabilities`, not a probe for methods: only the pymavlink backend answers a
    GCS's commands to the companion (the operator desk)."""
    from companion.vehicle.base import Vehicle
    from companion.vehicle.mavlink.vehicle import MavlinkVehicle
    from companion.vehicle.mavsdk_vehicle import MavsdkVehicle
    from companion.vehicle.tello import TelloVehicle

    assert not Vehicle.capabilities.gcs_commands  # the default: nothing beyond the verbs
    assert MavlinkVehicle.capabilities.gcs_commands
    assert all(callable(getattr(MavlinkVehicle, m)) for m in ("on_command", "send_heartbeat"))
    assert not TelloVehicle.capabilities.gcs_commands
    assert not MavsdkVehicle.capabilities.gcs_commands
