"""MAVLink links of the emulated autopilots: UDP "listen on X, send to Y" and a TCP server.

Each link owns its own pymavlink parser (robust parsing on), so garbage on one link never
disturbs another, and counts what it had to drop. Sockets are non-blocking: the autopilot loop
drains them once per tick (`poll`), which keeps the autopilot core synchronous.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

log = logging.getLogger(__name__)

_RECV_CHUNK = 65536
# Unknown message ids decode to MAVLink_unknown (type UNKNOWN_<id>) with robust parsing.
_UNKNOWN_PREFIX = "UNKNOWN_"


@dataclass(frozen=True)
class LinkSpec:
    """Where a link listens and sends.

    kind "udp": bind `listen_port` (0 = ephemeral) on `bind_host`, send to `send_host:send_port`
    when given, and also to whichever address last sent to the listen port (PX4's behaviour
    when a peer connects from another port). kind "tcp": a TCP server on `listen_port`.
    `profile` names the telemetry stream set ("onboard", "normal", "ardupilot").
    """

    kind: str
    listen_port: int
    send_host: str | None = None
    send_port: int | None = None
    bind_host: str = "0.0.0.0"
    profile: str = "normal"
    name: str = ""

    @classmethod
    def parse(cls, text: str) -> LinkSpec:
        """Parse `udp:LISTEN[:HOST:PORT][@profile]` or `tcp:PORT[@profile]`."""
        body, _, profile = text.partition("@")
        parts = body.split(":")
        kind = parts[0]
        try:
            if kind == "udp" and len(parts) == 2:
                return cls("udp", int(parts[1]), profile=profile or "normal", name=text)
            if kind == "udp" and len(parts) == 4:
                return cls(
                    "udp",
                    int(parts[1]),
                    parts[2],
                    int(parts[3]),
                    profile=profile or "normal",
                    name=text,
                )
            if kind == "tcp" and len(parts) == 2:
                return cls("tcp", int(parts[1]), profile=profile or "normal", name=text)
        except ValueError as exc:
            raise ValueError(f"bad link spec {text!r}: {exc}") from exc
        raise ValueError(
            f"bad link spec {text!r}: expected udp:LISTEN[:HOST:PORT][@profile] or tcp:PORT"
        )


@dataclass
class LinkStats:
    rx_packets: int = 0
    tx_packets: int = 0
    bad_packets: int = 0  # CRC errors, garbage bytes, truncated frames
    unknown_packets: int = 0  # well-framed but unknown message id
    rejected_messages: int = 0  # well-formed but invalid content (NaN, bad frame, ...)
    unsigned_rejected: int = 0  # signing on: unsigned, wrongly signed or replayed packets
    bad_reasons: dict[str, int] = field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return self.bad_packets + self.unknown_packets


def _reset_parser(parser: mavlink2.MAVLink) -> None:
    """Drop a pymavlink parser's partial frame (its documented state: buf, buf_index)."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink2.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


class Link:
    datagrams = False  # True for UDP: each datagram holds whole frames
    """Base link: a pymavlink encoder/parser plus a byte transport implemented by subclasses."""

    def __init__(self, spec: LinkSpec, system_id: int, component_id: int) -> None:
        self.spec = spec
        self.name = spec.name or f"{spec.kind}:{spec.listen_port}"
        self.profile = spec.profile
        self.stats = LinkStats()
        # The MAVLink object writes packed frames to self.write (it calls file.write).
        self.mav = mavlink2.MAVLink(self, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.last_gcs_heartbeat_s: float | None = None  # a GCS-type peer heartbeat on this link
        self._signing: tuple[bytes, Callable[[int], bool] | None] | None = None

    def enable_signing(
        self, key: bytes, *, link_id: int, accept_unsigned: Callable[[int], bool] | None = None
    ) -> None:
        """Sign what this link sends and refuse unsigned input (unless `accept_unsigned`)."""
        self._signing = (key, accept_unsigned)
        self._link_id = link_id
        self._sign(self.mav, sign_outgoing=True)

    def _sign(self, parser: mavlink2.MAVLink, *, sign_outgoing: bool) -> None:
        if self._signing is None:
            return
        from companion.vehicle.signing import setup_signing

        key, accept = self._signing
        setup_signing(
            parser, key, link_id=self._link_id, sign_outgoing=sign_outgoing, accept_unsigned=accept
        )

    def send_raw(self, data: bytes) -> None:
        """Put bytes on the wire as they are (forwarded frames keep their ids and signature)."""
        try:
            self.write(bytes(data))
            self.stats.tx_packets += 1
        except OSError as exc:
            log.debug("%s: raw send failed: %s", self.name, exc)

    # --- transport, implemented by subclasses -------------------------------------------
    def write(self, data: bytes) -> None:
        raise NotImplementedError

    def _read_chunks(self) -> list[tuple[bytes, mavlink2.MAVLink]]:
        """Pending input as (bytes, the parser that owns that byte stream)."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    @property
    def local_port(self) -> int:
        raise NotImplementedError

    @property
    def has_peer(self) -> bool:
        raise NotImplementedError

    # --- MAVLink ----------------------------------------------------------------------------
    def send(self, msg: mavlink2.MAVLink_message) -> None:
        try:
            self.mav.send(msg)
            self.stats.tx_packets += 1
        except OSError as exc:  # a peer that went away must not stop the autopilot
            log.debug("%s: send failed: %s", self.name, exc)

    def poll(self) -> list[mavlink2.MAVLink_message]:
        """Read everything pending; return the good messages, count the bad ones."""
        good: list[mavlink2.MAVLink_message] = []
        for chunk, parser in self._read_chunks():
            try:
                msgs = parser.parse_buffer(chunk) or []
            except Exception as exc:  # pymavlink raises on some pathological input
                self._count_bad(f"parser error: {type(exc).__name__}")
                _reset_parser(parser)
                continue
            if self.datagrams and len(parser.buf) > parser.buf_index:
                # A MAVLink frame never spans UDP datagrams: leftover bytes are a truncated
                # frame. Keeping them would let one bad datagram swallow the next sender's
                # good frames (a 0xFD byte claims up to 280 bytes of whatever follows).
                self._count_bad("truncated frame in datagram")
                _reset_parser(parser)
            for msg in msgs:
                mtype = msg.get_type()
                if mtype == "BAD_DATA" and "signature" in str(getattr(msg, "reason", "")):
                    self.stats.unsigned_rejected += 1  # unsigned, wrongly signed or replayed
                    log.info("%s: dropped a packet that failed signing", self.name)
                elif mtype == "BAD_DATA":
                    self._count_bad(str(getattr(msg, "reason", "bad data")).split(" in ")[0])
                elif mtype.startswith(_UNKNOWN_PREFIX):
                    self.stats.unknown_packets += 1
                    log.info("%s: dropped unknown message %s", self.name, mtype)
                else:
                    self.stats.rx_packets += 1
                    good.append(msg)
        return good

    def _count_bad(self, reason: str) -> None:
        self.stats.bad_packets += 1
        reason = reason[:48]
        self.stats.bad_reasons[reason] = self.stats.bad_reasons.get(reason, 0) + 1
        log.info("%s: dropped bad data (%s)", self.name, reason)


class UdpLink(Link):
    datagrams = True

    def __init__(self, spec: LinkSpec, system_id: int, component_id: int) -> None:
        super().__init__(spec, system_id, component_id)
        # No SO_REUSEADDR: on Linux it would let two emulators share a UDP port silently.
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((spec.bind_host, spec.listen_port))
        self._sock.setblocking(False)
        self._fixed: tuple[str, int] | None = (
            (spec.send_host, spec.send_port) if spec.send_host and spec.send_port else None
        )
        self._last_peer: tuple[str, int] | None = None

    @property
    def local_port(self) -> int:
        return self._sock.getsockname()[1]

    @property
    def has_peer(self) -> bool:
        return self._fixed is not None or self._last_peer is not None

    def write(self, data: bytes) -> None:
        targets = []
        if self._fixed is not None:
            targets.append(self._fixed)
        if self._last_peer is not None and self._last_peer != self._fixed:
            targets.append(self._last_peer)
        for addr in targets:
            try:
                self._sock.sendto(data, addr)
            except OSError as exc:  # ICMP port unreachable shows up here; keep going
                log.debug("%s: sendto %s failed: %s", self.name, addr, exc)

    def _read_chunks(self) -> list[tuple[bytes, mavlink2.MAVLink]]:
        chunks = []
        while True:
            try:
                data, addr = self._sock.recvfrom(_RECV_CHUNK)
            except BlockingIOError:
                break
            except OSError as exc:  # e.g. ConnectionRefused from an earlier sendto
                log.debug("%s: recv error %s", self.name, exc)
                continue
            self._last_peer = (addr[0], addr[1])
            chunks.append((data, self.mav))
        return chunks

    def close(self) -> None:
        self._sock.close()


class TcpServerLink(Link):
    """A TCP server like ArduPilot SITL's SERIAL0 (5760); every client shares one link."""

    def __init__(self, spec: LinkSpec, system_id: int, component_id: int) -> None:
        super().__init__(spec, system_id, component_id)
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind((spec.bind_host, spec.listen_port))
        self._server.listen(4)
        self._server.setblocking(False)
        # One parser per client: a client's half frame must not merge with another's bytes.
        self._clients: list[tuple[socket.socket, mavlink2.MAVLink]] = []

    @property
    def local_port(self) -> int:
        return self._server.getsockname()[1]

    @property
    def has_peer(self) -> bool:
        return bool(self._clients)

    def write(self, data: bytes) -> None:
        for sock, parser in list(self._clients):
            try:
                sock.sendall(data)
            except (BlockingIOError, InterruptedError):
                log.debug("%s: client send buffer full, frame dropped", self.name)
            except OSError:
                self._drop(sock, parser)

    def _accept(self) -> None:
        while True:
            try:
                sock, addr = self._server.accept()
            except BlockingIOError:
                return
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            parser = mavlink2.MAVLink(None, self.mav.srcSystem, self.mav.srcComponent)
            parser.robust_parsing = True
            self._sign(parser, sign_outgoing=False)
            self._clients.append((sock, parser))
            log.info("%s: client %s connected", self.name, addr)

    def _drop(self, sock: socket.socket, parser: mavlink2.MAVLink) -> None:
        if (sock, parser) in self._clients:
            self._clients.remove((sock, parser))
        sock.close()

    def _read_chunks(self) -> list[tuple[bytes, mavlink2.MAVLink]]:
        self._accept()
        chunks = []
        for sock, parser in list(self._clients):
            while True:
                try:
                    data = sock.recv(_RECV_CHUNK)
                except BlockingIOError:
                    break
                except OSError:
                    self._drop(sock, parser)
                    break
                if not data:
                    log.info("%s: client disconnected", self.name)
                    self._drop(sock, parser)
                    break
                chunks.append((data, parser))
        return chunks

    def close(self) -> None:
        for sock, _ in self._clients:
            sock.close()
        self._clients.clear()
        self._server.close()


def open_link(spec: LinkSpec, system_id: int, component_id: int) -> Link:
    if spec.kind == "udp":
        return UdpLink(spec, system_id, component_id)
    if spec.kind == "tcp":
        return TcpServerLink(spec, system_id, component_id)
    raise ValueError(f"unknown link kind {spec.kind!r}")
