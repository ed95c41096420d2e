"""Unit tests of the video wire format: SEI capture time, RTP parsing, depacketizing, decoding."""

from __future__ import annotations

import random
import socket
import time

import av
import numpy as np
import pytest

from companion.camera.rtp import (
    H264Depacketizer,
    TimedDecoder,
    make_decoder,
    parse_capture_time_sei,
    parse_rtp,
    read_sdp,
    remove_emulation_prevention,
)
from sitl.video import (
    RtpH264Streamer,
    build_capture_time_sei,
    insert_before_first_slice,
    pattern_frame,
    read_pattern_index,
    sdp_text,
)

W, H = 160, 120


@pytest.mark.parametrize(
    ("capture_time_s", "index"),
    [(1_700_000_000.123456, 0), (0.0, 0), (2.0**-1074, 3), (1.5, 2**64 - 1), (1e9, 0x0300)],
)
def test_sei_round_trip_survives_emulation_prevention(capture_time_s: float, index: int) -> None:
    nal = build_capture_time_sei(capture_time_s, index)
    assert nal[:4] == b"\x00\x00\x00\x01"
    body = nal[4:]
    # No start-code emulation may remain inside the NAL.
    for pattern in (b"\x00\x00\x00", b"\x00\x00\x01", b"\x00\x00\x02"):
        assert pattern not in body
    assert parse_capture_time_sei(body) == (capture_time_s, index)


def test_sender_and_receiver_agree_on_the_sei_uuid() -> None:
    import companion.camera.rtp as receiver
    import sitl.video as sender

    assert receiver.CAPTURE_TIME_SEI_UUID == sender.CAPTURE_TIME_SEI_UUID


def test_foreign_sei_and_non_sei_are_ignored() -> None:
    x264_like = bytes([6, 5, 20]) + b"\x11" * 16 + b"abcd" + b"\x80"
    assert parse_capture_time_sei(x264_like) is None
    assert parse_capture_time_sei(bytes([0x65, 1, 2, 3])) is None
    assert parse_capture_time_sei(b"") is None
    assert remove_emulation_prevention(b"\x00\x00\x03\x01") == b"\x00\x00\x01"


def test_sei_goes_before_first_slice() -> None:
    au = b"\x00\x00\x00\x01\x67AA" + b"\x00\x00\x00\x01\x68BB" + b"\x00\x00\x01\x65CC"
    out = insert_before_first_slice(au, b"\x00\x00\x00\x01\x06SEI")
    assert out == au[:14] + b"\x00\x00\x00\x01\x06SEI" + au[14:]


def test_sdp_round_trip(tmp_path) -> None:
    path = tmp_path / "cam.sdp"
    path.write_text(sdp_text("127.0.0.1", 5600))
    assert read_sdp(path) == (5600, 96)
    (tmp_path / "bad.sdp").write_text("v=0\n")
    with pytest.raises(ValueError, match="m=video"):
        read_sdp(tmp_path / "bad.sdp")


def test_parse_rtp_rejects_garbage_without_raising() -> None:
    rng = random.Random(1)
    assert parse_rtp(b"") is None
    assert parse_rtp(b"\x80" * 11) is None
    assert parse_rtp(bytes([0x40]) + b"\x00" * 20) is None  # version 1
    for _ in range(2000):
        data = bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
        pkt = parse_rtp(data)
        assert pkt is None or (len(pkt.payload) > 0 and 0 <= pkt.payload_type < 128)
    header = bytes([0x80, 96 | 0x80]) + (7).to_bytes(2, "big") + (9000).to_bytes(4, "big")
    pkt = parse_rtp(header + (0x1234).to_bytes(4, "big") + b"\x65payload")
    assert pkt is not None
    assert (pkt.payload_type, pkt.marker, pkt.sequence, pkt.timestamp, pkt.ssrc) == (
        96,
        True,
        7,
        9000,
        0x1234,
    )
    assert pkt.payload == b"\x65payload"


def _capture_datagrams(n_frames: int, width: int = W, height: int = H) -> list[bytes]:
    """Real RTP datagrams from the streamer (PyAV's RTP muxer), caught on a local socket."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 * 1024 * 1024)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    port = sock.getsockname()[1]
    datagrams: list[bytes] = []
    with RtpH264Streamer("127.0.0.1", port, width, height, fps=30) as streamer:
        for i in range(n_frames):
            streamer.send(pattern_frame(i, width, height), 1000.0 + i / 30)
            time.sleep(0.03)  # let the encoder keep up so nothing is dropped
    try:
        while True:
            datagrams.append(sock.recv(65536))
            sock.settimeout(0.3)
    except TimeoutError:
        pass
    finally:
        sock.close()
    return datagrams


def _decode_all(datagrams: list[bytes]) -> list[tuple[np.ndarray, float | None]]:
    depack = H264Depacketizer()
    decoder = make_decoder("single")
    out = []
    for d in datagrams:
        pkt = parse_rtp(d)
        if pkt is None:
            continue
        au, _ = depack.push(pkt)
        if au is None:
            continue
        sei_time = None
        for nal in au.split(b"\x00\x00\x00\x01")[1:]:
            parsed = parse_capture_time_sei(nal)
            if parsed is not None:
                sei_time = parsed[0]
        try:
            for frame in decoder.decode(av.Packet(au)):
                out.append((frame.to_ndarray(format="rgb24"), sei_time))
        except av.FFmpegError:
            pass
    return out


def test_depacketize_and_decode_real_stream_including_fu_a() -> None:
    datagrams = _capture_datagrams(45, 320, 240)
    payload_types = {d[12] & 0x1F for d in datagrams}
    assert 28 in payload_types, "a 320x240 keyframe must have been fragmented (FU-A)"
    frames = _decode_all(datagrams)
    assert len(frames) == 45
    for i, (image, capture_time_s) in enumerate(frames):
        assert image.shape == (240, 320, 3)
        assert read_pattern_index(image) == i
        assert capture_time_s == pytest.approx(1000.0 + i / 30)
        err = np.abs(image.astype(np.int16) - pattern_frame(i, 320, 240)).mean()
        assert err < 8.0


@pytest.mark.parametrize("mode", ["slice", "single", "frame"])
def test_capture_time_stays_with_its_frame_through_decoder_delay(mode: str) -> None:
    depack = H264Depacketizer()
    units = []
    for d in _capture_datagrams(20):
        pkt = parse_rtp(d)
        assert pkt is not None
        au, _ = depack.push(pkt)
        if au is not None:
            units.append(au)
    # Which pattern each access unit holds, from a decoder with no delay (a loaded machine's
    # streamer may drop a frame, so the k-th unit need not hold pattern k).
    reference = TimedDecoder("single")
    held = []
    for au in units:
        frames = reference.decode(au, None)
        held.append(read_pattern_index(frames[0][0]) if frames else None)
    reference.close()
    decoder = TimedDecoder(mode)  # "frame" threading returns frames packets late
    pairs = []
    for au, index in zip(units, held, strict=True):
        pairs.extend(decoder.decode(au, None if index is None else 1000.0 + index))
    decoder.close()
    assert len(pairs) >= 15
    for image, capture_time_s in pairs:
        assert capture_time_s == 1000.0 + read_pattern_index(image)


def test_keyframes_repeat_parameter_sets_for_late_joiners() -> None:
    datagrams = _capture_datagrams(70)  # > 2 GOPs of 30 frames
    late = datagrams[len(datagrams) // 3 :]  # join in the middle of the first GOP
    frames = _decode_all(late)
    assert frames, "a late joiner must decode from the next keyframe"
    indices = [read_pattern_index(img) for img, _ in frames]
    assert indices == list(range(indices[0], 70))
    assert indices[0] in (30, 60)  # starts exactly at a keyframe


def test_corrupted_stream_never_raises() -> None:
    datagrams = _capture_datagrams(30)
    rng = random.Random(7)
    mangled = []
    for d in datagrams:
        r = rng.random()
        if r < 0.1:
            continue  # lost
        if r < 0.3:
            b = bytearray(d)
            for _ in range(5):
                b[rng.randrange(12, len(b))] = rng.getrandbits(8)
            d = bytes(b)
        elif r < 0.35:
            d = d[: rng.randint(0, len(d))]
        mangled.append(d)
    _decode_all(mangled)  # must not raise; the decoder conceals what it can


def test_streamer_drops_instead_of_blocking() -> None:
    with RtpH264Streamer("127.0.0.1", 9, 640, 480, fps=30) as streamer:  # port 9: discard
        frame = pattern_frame(0, 640, 480)
        for i in range(60):
            streamer.send(frame, time.time() + i)  # far faster than VGA encodes on 2 cores
    assert streamer.frames_sent + streamer.frames_dropped == 60
    assert streamer.frames_dropped > 0  # send() did not wait for the encoder
    with (
        RtpH264Streamer("127.0.0.1", 9, 64, 48) as small,
        pytest.raises(ValueError, match="expected"),
    ):
        small.send(np.zeros((10, 10, 3), np.uint8), 0.0)


def test_a_video_port_in_use_is_a_clear_error_naming_it():
    from companion.camera.rtp import open_video_socket
    from companion.errors import CameraUnavailable

    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    try:
        with pytest.raises(CameraUnavailable, match=rf"udp://127.0.0.1:{port}: .*still running"):
            open_video_socket("127.0.0.1", port, 1 << 16)
    finally:
        taken.close()
