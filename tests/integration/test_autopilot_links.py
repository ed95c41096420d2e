"""Both emulators: a second (GCS) peer changes modes; malformed input is dropped and counted."""

from __future__ import annotations

import math
import random
from collections.abc import Iterator
from contextlib import ExitStack

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from tests.support.emulator import MAV_MSG as M
from tests.support.emulator import EmulatorProcess, MavPeer

pytestmark = pytest.mark.sitl

PX4_LAND, PX4_LOITER, PX4_RTL = 100925440, 50593792, 84148224


@pytest.fixture(params=["px4", "ardupilot"])
def two_peers(request) -> Iterator[tuple[str, EmulatorProcess, MavPeer, MavPeer]]:
    """(vehicle, emulator, companion peer, GCS peer), each on its own link like real SITL."""
    kind = request.param
    with ExitStack() as stack:
        gcs = stack.enter_context(MavPeer.udp_listener(source_system=255, source_component=190))
        if kind == "px4":
            companion = stack.enter_context(MavPeer.udp_listener())
            links = [
                "--link",
                f"udp:0:127.0.0.1:{companion.local_port}@onboard",
                "--link",
                f"udp:0:127.0.0.1:{gcs.local_port}@normal",
            ]
            emu = stack.enter_context(EmulatorProcess(["--vehicle", "px4", *links]))
        else:
            links = ["--link", "tcp:0@ardupilot", "--link", f"udp:0:127.0.0.1:{gcs.local_port}"]
            emu = stack.enter_context(EmulatorProcess(["--vehicle", "ardupilot", *links]))
            companion = stack.enter_context(MavPeer(f"tcp:127.0.0.1:{emu.port(0)}"))
            assert companion.wait_heartbeat(10) is not None
            # SERIAL0 streams nothing until asked (as real ArduCopter): the debug counters.
            interval_us = 1e6
            assert companion.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 252, interval_us) == 0
            companion.latest.pop("COMMAND_ACK")
        assert companion.wait_heartbeat(10) is not None
        assert gcs.wait_heartbeat(10) is not None
        gcs.heartbeat()
        yield kind, emu, companion, gcs


def test_gcs_mode_change_seen_by_companion(two_peers) -> None:
    kind, _, companion, gcs = two_peers
    if kind == "px4":
        first, second = (1, 4, 6), PX4_LAND  # AUTO.LAND via DO_SET_MODE main/sub
        back = mavlink2.MAVLink_set_mode_message(1, 1, PX4_LOITER)
        back_mode = PX4_LOITER
    else:
        first, second = (1, 9), 9  # LAND
        back = mavlink2.MAVLink_set_mode_message(1, 1, 2)  # ALT_HOLD
        back_mode = 2
    assert gcs.command(M.MAV_CMD_DO_SET_MODE, *first) == M.MAV_RESULT_ACCEPTED
    assert companion.wait_heartbeat(5, cond=lambda m: m.custom_mode == second) is not None
    gcs.mav.send(back)
    assert companion.wait_heartbeat(5, cond=lambda m: m.custom_mode == back_mode) is not None
    # The ACK is the GCS's: ArduPilot answers on its link only; PX4 sends every ACK on every
    # link, addressed to whoever asked (so a companion must match ACKs by target).
    ack = companion.latest.get("COMMAND_ACK")
    if kind == "px4":
        assert ack is not None and (ack.target_system, ack.target_component) == (255, 190)
    else:
        assert ack is None


def corrupted_inputs(peer: MavPeer) -> list[bytes]:
    rng = random.Random(7)
    good = bytearray(
        mavlink2.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(peer.mav)
    )  # a valid frame to corrupt
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x5A
    bad_payload = bytearray(good)
    bad_payload[12] ^= 0xFF
    # A well-framed MAVLink 2 packet with a message id nobody defines.
    unknown = bytes([0xFD, 4, 0, 0, 9, 245, 191, 0xDE, 0xBC, 0x0A, 1, 2, 3, 4, 0x12, 0x34])
    return [
        bytes(rng.randrange(256) for _ in range(300)),
        bytes(bad_crc),
        bytes(bad_payload),
        unknown,
        bytes(good[:7]),  # truncated frame followed by junk
        b"\x00" * 64,
    ]


def test_malformed_input_dropped_and_counted(two_peers) -> None:
    _, emu, companion, _ = two_peers
    for blob in corrupted_inputs(companion):
        companion.conn.write(blob)
    # Well-framed but bad content: NaN mode number, NaN param value, NaN setpoint.
    companion.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, math.nan, 0, 0, 0, 0, 0)
    ack = companion.recv("COMMAND_ACK", 5, cond=lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED
    companion.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", math.nan, M.MAV_PARAM_TYPE_REAL32)
    companion.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
    companion.mav.set_position_target_local_ned_send(
        0, 1, 1, 1, 1479, 0, 0, 0, math.inf, 0, 0, 0, 0, 0, 0, 0
    )

    # Counters are published on the debug channel (NAMED_VALUE_INT, 1 Hz).
    def counter(name: str, minimum: int):
        return companion.recv(
            "NAMED_VALUE_INT", 6, cond=lambda m: m.name == name and m.value >= minimum
        )

    assert counter("BAD_ALL", 4) is not None
    assert counter("REJ_ALL", 2) is not None
    # Still alive and answering.
    companion.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
    assert companion.recv("AUTOPILOT_VERSION", 5) is not None
    assert companion.wait_heartbeat(3) is not None
    stats = emu.stop()
    assert stats is not None, emu.output
    assert stats["bad_packets"] >= 3 and stats["unknown_packets"] >= 1
    assert stats["rejected_messages"] >= 2
