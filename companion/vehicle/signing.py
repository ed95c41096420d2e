"""MAVLink 2 signing: key files and the pymavlink signing state, shared by the companion and
the emulated autopilots (which verify signatures when given a key, as PX4 and ArduPilot do).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from companion.errors import ConfigError

_SIGNING_EPOCH = 1420070400  # MAVLink signing time stamps count from 2015-01-01


def load_signing_key(path: Path) -> bytes:
    """A key file: 64 hex digits (the key), 32 raw bytes, or a passphrase whose SHA-256 is the
    key (what MAVProxy's `signing setup PASSPHRASE` and QGroundControl do)."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"vehicle.signing.key_file {path}: {exc.strerror}") from None
    text = raw.decode("utf-8", "replace").strip()
    if len(text) == 64 and all(c in "0123456789abcdefABCDEF" for c in text):
        return bytes.fromhex(text)
    if len(raw) == 32 and not text.isprintable():
        return raw
    if not text:
        raise ConfigError(f"vehicle.signing.key_file {path} is empty")
    return hashlib.sha256(text.encode("utf-8")).digest()


def signing_timestamp(now_unix_s: float | None = None) -> int:
    """A MAVLink 2 signing time stamp (10 microsecond units since 2015-01-01) for now."""
    now = time.time() if now_unix_s is None else now_unix_s
    return int(max(0.0, now - _SIGNING_EPOCH) * 100_000)


def setup_signing(
    mav: Any,
    key: bytes,
    *,
    link_id: int,
    sign_outgoing: bool,
    accept_unsigned: Callable[[int], bool] | None = None,
) -> None:
    """Turn MAVLink 2 signing on for a pymavlink `MAVLink` object (the fields pymavlink's own
    `mavfile.setup_signing` sets). Unsigned packets (MAVLink 1 included) are refused unless
    `accept_unsigned(message_id)` says otherwise; pymavlink counts them in `reject_count`."""
    if len(key) != 32:
        raise ConfigError(f"a MAVLink signing key is 32 bytes, got {len(key)}")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = sign_outgoing
    mav.signing.link_id = link_id
    mav.signing.timestamp = signing_timestamp()
    allow = accept_unsigned or (lambda _msg_id: False)
    mav.signing.allow_unsigned_callback = lambda _mav, msg_id: allow(msg_id)
