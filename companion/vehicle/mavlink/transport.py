"""Byte transports under the MAVLink backend: UDP written here, TCP and serial from pymavlink.

Why UDP is hand-written: pymavlink's `udpin` link sends everything to every address that ever
sent it a datagram (one garbage datagram from any local process, and that process receives the
companion's setpoints), and it parses across datagram boundaries (a truncated frame swallows
the next good one). Here a UDP link sends only to its peer: fixed for `udpout:`, and for
`udpin:` the address the autopilot's heartbeat came from, once the backend pins it. Datagrams
from anywhere else are dropped and counted, and each datagram is parsed on its own.

TCP and serial links have one peer by nature. TCP is written here too, because pymavlink's
`mavtcp` reconnects (blocking, with prints to stdout) from inside `write`, which here runs on the
event loop; serial goes through pymavlink's `mavserial`.
"""

from __future__ import annotations

import contextlib
import select
import socket
from abc import ABC, abstractmethod
from typing import Any

Address = tuple[str, int]
_UDP_MAX = 65535
_STREAM_CHUNK = 4096  # pymavlink parses fastest fed in 4 KiB chunks (REFERENCE.md)


class Transport(ABC):
    """Blocking byte transport: one reader thread calls `read`, the event loop calls `write`."""

    datagrams = False  # True: each chunk is one datagram, holding whole MAVLink frames

    @abstractmethod
    def read(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        """Pending input as (bytes, the sender's address or None), waiting up to `timeout_s`."""

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Send bytes to the peer (dropped while there is none); OSError on a dead link."""

    @abstractmethod
    def close(self) -> None: ...

    @property
    def peer(self) -> Address | None:
        return None

    def accepts(self, address: Address | None) -> bool:
        """Whether input from `address` comes from the peer (or may, before it is pinned)."""
        return True

    def pin(self, address: Address | None) -> None:  # noqa: B027 (a no-op is right for most)
        """Make `address` the only peer (UDP `udpin:` once the autopilot is identified)."""


class UdpTransport(Transport):
    """`udpin:HOST:PORT` (listen, peer pinned later) or `udpout:HOST:PORT` (fixed peer)."""

    datagrams = True

    def __init__(self, *, bind: Address | None, peer: Address | None) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if bind is not None:
                # No SO_REUSEADDR (pymavlink sets it): two companions on one port must fail,
                # not silently share the autopilot's datagrams.
                self._sock.bind(bind)
            if peer is not None:
                peer = (socket.gethostbyname(peer[0]), peer[1])
        except OSError:
            self._sock.close()
            raise
        self._peer = peer
        self._fixed = peer is not None

    @property
    def local_address(self) -> Address:
        address: Address = self._sock.getsockname()
        return address

    @property
    def peer(self) -> Address | None:
        return self._peer

    def accepts(self, address: Address | None) -> bool:
        return self._peer is None or address == self._peer

    def pin(self, address: Address | None) -> None:
        if not self._fixed and address is not None:
            self._peer = address

    def read(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        ready, _, _ = select.select([self._sock], [], [], timeout_s)
        if not ready:
            return []
        chunks: list[tuple[bytes, Address | None]] = []
        while True:
            try:
                data, address = self._sock.recvfrom(_UDP_MAX, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return chunks
            except ConnectionRefusedError:  # ICMP from an earlier send: not input
                continue
            chunks.append((data, (address[0], address[1])))

    def write(self, data: bytes) -> None:
        if self._peer is not None:
            self._sock.sendto(data, self._peer)

    def close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    """`tcp:HOST:PORT` (ArduPilot SITL's SERIAL0): connects, and reconnects in the reader after
    EOF (never in `write`, which runs on the event loop and must not block)."""

    def __init__(self, address: Address, *, retry_s: float = 0.5) -> None:
        self._address = address
        self._retry_s = retry_s
        self._sock: socket.socket | None = None
        self.reconnects = 0
        self._connect()  # the first connect may raise: the caller reports it

    def _connect(self) -> None:
        sock = socket.create_connection(self._address, timeout=5.0)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self._sock = sock

    def read(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        sock = self._sock
        if sock is None:
            try:
                self._connect()
                self.reconnects += 1
            except OSError:
                select.select([], [], [], min(timeout_s, self._retry_s))
            return []
        ready, _, _ = select.select([sock], [], [], timeout_s)
        if not ready:
            return []
        try:
            data = sock.recv(_STREAM_CHUNK)
        except BlockingIOError:
            return []
        except OSError:
            data = b""
        if not data:  # EOF or reset: drop the socket, reconnect on the next read
            self._sock = None
            with contextlib.suppress(OSError):
                sock.close()
            return []
        return [(data, None)]

    def write(self, data: bytes) -> None:
        sock = self._sock
        if sock is None:
            return  # reconnecting
        try:
            sock.send(data)
        except BlockingIOError:
            pass  # send buffer full: this frame is lost, like a radio's

    def close(self) -> None:
        sock, self._sock = self._sock, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()


class SerialTransport(Transport):
    """A serial device through pymavlink's `mavserial` (pyserial underneath)."""

    def __init__(self, conn: Any) -> None:
        self._conn = conn

    def read(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        self._conn.select(timeout_s)
        data = self._conn.recv(_STREAM_CHUNK)
        if not data:
            return []
        return [(data.encode("latin-1") if isinstance(data, str) else bytes(data), None)]

    def write(self, data: bytes) -> None:
        self._conn.write(data)

    def close(self) -> None:
        with contextlib.suppress(OSError):
            self._conn.close()


def _host_port(text: str, url: str) -> Address:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"{url!r}: expected HOST:PORT")
    return host or "0.0.0.0", int(port)


def open_transport(url: str, *, baud: int = 57600) -> Transport:
    """The transport for a pymavlink-style URL: udpin:/udp:, udpout:, tcp:, or a serial path."""
    if url.startswith(("udpin:", "udp:")):
        return UdpTransport(bind=_host_port(url.split(":", 1)[1], url), peer=None)
    if url.startswith("udpout:"):
        return UdpTransport(bind=None, peer=_host_port(url.split(":", 1)[1], url))
    if url.startswith(("tcp:", "tcpout:")):
        host, port = _host_port(url.split(":", 1)[1], url)
        return TcpTransport((host if host != "0.0.0.0" else "127.0.0.1", port))
    from pymavlink import mavutil

    return SerialTransport(mavutil.mavserial(url, baud=baud))
