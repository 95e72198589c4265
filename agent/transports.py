"""Byte transports to one autopilot (UDP in/out, TCP, serial) and a MAVLink framer.

A transport only moves bytes: :meth:`Transport.recv` returns chunks with the
sender's address (UDP) or None (a stream), :meth:`Transport.send` writes to
the autopilot and nowhere else. A ``udpin`` transport sends only to the
address it was locked to (:meth:`UdpInTransport.lock`): before the lock,
nothing leaves, so setpoints can never go to a stranger who wrote first.

:class:`Framer` cuts a byte stream into MAVLink 1/2 frames (a junk byte costs
only itself); decoding, CRC and signing checks are the link's.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from typing import Protocol

from agent.urls import Serial, Tcp, UdpIn, UdpOut, Url

__all__ = ["MAX_DATAGRAMS", "Address", "Framer", "Transport", "UdpInTransport", "open_transport"]

log = logging.getLogger("tpmp.mavlink")

Address = tuple[str, int]

_V1, _V2 = 0xFE, 0xFD
_SIGNED = 0x01
_MAX_BUFFER = 1 << 16
MAX_DATAGRAMS = 64
"""Datagrams one :meth:`Transport.recv` returns at most: a flood (a stranger on
``udpin``) must not keep the reader draining the socket and never decoding."""


def _readable(fd: socket.socket | int, timeout_s: float) -> bool:
    """Whether ``fd`` has data within ``timeout_s``.

    :func:`select.poll`, not :func:`select.select`: select refuses descriptors
    past 1023, which a process hosting many agents (each with its Zenoh
    session's sockets) reaches.
    """
    poller = select.poll()
    poller.register(fd, select.POLLIN)
    return bool(poller.poll(max(0.0, timeout_s) * 1000.0))


class Framer:
    """Split bytes into candidate MAVLink frames; keeps a partial frame between calls."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.junk = 0
        """Bytes skipped while looking for a frame start."""

    def feed(self, data: bytes) -> list[bytes]:
        """Append ``data``; return every complete frame now in the buffer."""
        buf = self._buf
        buf += data
        if len(buf) > _MAX_BUFFER:
            self.junk += len(buf) - _MAX_BUFFER
            del buf[: len(buf) - _MAX_BUFFER]
        out: list[bytes] = []
        while buf:
            if buf[0] == _V2 and len(buf) >= 3:
                n = 12 + buf[1] + (13 if buf[2] & _SIGNED else 0)
            elif buf[0] == _V1 and len(buf) >= 2:
                n = 8 + buf[1]
            elif buf[0] in (_V1, _V2):
                break
            else:
                self.junk += 1
                del buf[0]
                continue
            if len(buf) < n:
                break
            out.append(bytes(buf[:n]))
            del buf[:n]
        return out

    def skip(self, frame: bytes) -> list[bytes]:
        """A frame failed its CRC: it was a false start; re-scan its bytes after the marker."""
        self.junk += 1
        rest, self._buf = bytes(self._buf), bytearray()
        return self.feed(frame[1:] + rest)


class Transport(Protocol):
    """Bytes to and from one autopilot."""

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        """Chunks received within ``timeout_s``, with the sender's address if datagrams."""
        ...

    def send(self, data: bytes) -> None:
        """Write to the autopilot (dropped while its address is unknown)."""
        ...

    def pending(self) -> bool:
        """Whether bytes wait unread (safe from any thread)."""
        ...

    def fileno(self) -> int | None:
        """The descriptor a poll waits on (None while there is none: TCP reconnecting)."""
        ...

    def close(self) -> None:
        """Release the socket or port."""
        ...


class UdpInTransport:
    """Listen on a UDP port; reply only to the locked autopilot address."""

    def __init__(self, url: UdpIn) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((url.host, url.port))
        self.sock.setblocking(False)
        self.peer: Address | None = None

    def lock(self, addr: Address) -> None:
        """From now on, send only to ``addr``."""
        self.peer = addr

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        """The datagrams waiting, or the first to arrive within ``timeout_s`` (at most
        :data:`MAX_DATAGRAMS`)."""
        out: list[tuple[bytes, Address | None]] = []
        if timeout_s > 0 and not _readable(self.sock, timeout_s):
            return out
        while len(out) < MAX_DATAGRAMS:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            out.append((data, (addr[0], addr[1])))
        return out

    def pending(self) -> bool:
        """Whether datagrams wait unread (anyone's: the reader drops a stranger's)."""
        return _readable(self.sock, 0.0)

    def fileno(self) -> int | None:
        """The socket's descriptor."""
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        """Send to the locked address only."""
        if self.peer is not None:
            with contextlib.suppress(OSError):
                self.sock.sendto(data, self.peer)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class UdpOutTransport:
    """A connected UDP socket: the kernel drops datagrams from anyone but the autopilot."""

    def __init__(self, url: UdpOut) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((url.host, url.port))
        self.sock.setblocking(False)

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        """Datagrams from the autopilot, waiting or within ``timeout_s``."""
        out: list[tuple[bytes, Address | None]] = []
        if timeout_s > 0 and not _readable(self.sock, timeout_s):
            return out
        while len(out) < MAX_DATAGRAMS:
            try:
                out.append((self.sock.recv(65535), None))
            except OSError:  # none left; or ICMP port unreachable while the autopilot is not up
                break
        return out

    def pending(self) -> bool:
        """Whether datagrams from the autopilot wait unread."""
        return _readable(self.sock, 0.0)

    def fileno(self) -> int | None:
        """The socket's descriptor."""
        return self.sock.fileno()

    def send(self, data: bytes) -> None:
        """Send to the autopilot."""
        with contextlib.suppress(OSError):
            self.sock.send(data)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


class TcpTransport:
    """A TCP client that reconnects once a second while the autopilot is away.

    The connection is made on a short-lived thread of its own, so that a reader
    shared by many links (:class:`~agent.pump.Pump`) never waits on a connect.
    """

    def __init__(self, url: Tcp) -> None:
        self.url = url
        self.sock: socket.socket | None = None
        self._next_try = 0.0
        self._connecting: threading.Thread | None = None
        self._closed = False

    def _connect(self) -> socket.socket | None:
        idle = self._connecting is None or not self._connecting.is_alive()
        if self.sock is None and idle and not self._closed and time.monotonic() >= self._next_try:
            self._next_try = time.monotonic() + 1.0
            self._connecting = threading.Thread(
                target=self._dial, name=f"connect-{self.url.port}", daemon=True
            )
            self._connecting.start()
        return self.sock

    def _dial(self) -> None:
        try:
            sock = socket.create_connection((self.url.host, self.url.port), timeout=1.0)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        except OSError:
            return
        if self._closed:
            sock.close()
            return
        sock.settimeout(1.0)  # (a send that cannot go in a second drops the connection)
        self.sock = sock
        log.info("connected to %s", self.url)

    def _drop(self) -> None:
        if self.sock is not None:
            with contextlib.suppress(OSError):
                self.sock.close()
            self.sock = None

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        """What arrived within ``timeout_s`` (dialling first if needed, off this thread)."""
        sock = self._connect()
        if sock is None:
            time.sleep(timeout_s)
            return []
        if not _readable(sock, timeout_s):
            return []
        try:
            data = sock.recv(65535)
        except OSError:
            data = b""
        if not data:
            log.warning("%s closed; reconnecting", self.url)
            self._drop()
            return []
        return [(data, None)]

    def pending(self) -> bool:
        """Whether bytes wait unread on the connection."""
        sock = self.sock
        try:
            return sock is not None and _readable(sock, 0.0)
        except (OSError, ValueError):  # closed meanwhile by the reader
            return False

    def fileno(self) -> int | None:
        """The connection's descriptor; None while unconnected (the pump then looks
        every :data:`~agent.pump.LOOK_S`, which dials again when due)."""
        sock = self.sock
        if sock is None:
            self._connect()
            return None
        return sock.fileno()

    def send(self, data: bytes) -> None:
        """Write to the autopilot if connected."""
        if self.sock is not None:
            try:
                self.sock.sendall(data)
            except OSError:
                self._drop()

    def close(self) -> None:
        """Close the connection (and any that is being made)."""
        self._closed = True
        self._drop()


class SerialTransport:
    """A serial port through pyserial (8N1, no flow control)."""

    def __init__(self, url: Serial) -> None:
        import serial  # pyserial: only a serial link needs it

        self.port = serial.Serial(url.device, url.baud, timeout=0, write_timeout=0.5)

    def recv(self, timeout_s: float) -> list[tuple[bytes, Address | None]]:
        """Bytes that arrived within ``timeout_s``."""
        ready = _readable(self.port.fileno(), timeout_s)
        if not ready:
            return []
        data = self.port.read(4096)
        return [(bytes(data), None)] if data else []

    def pending(self) -> bool:
        """Whether bytes wait unread on the port."""
        try:
            return _readable(self.port.fileno(), 0.0)
        except (OSError, ValueError):
            return False

    def fileno(self) -> int | None:
        """The port's descriptor."""
        fd: int = self.port.fileno()
        return fd

    def send(self, data: bytes) -> None:
        """Write to the port (a full buffer drops the write rather than blocking the caller)."""
        with contextlib.suppress(Exception):  # pyserial's SerialTimeoutException, OSError
            self.port.write(data)

    def close(self) -> None:
        """Close the port."""
        self.port.close()


def open_transport(url: Url) -> Transport:
    """Open the transport for a parsed URL; OSError if the port or device is unavailable."""
    if isinstance(url, UdpIn):
        return UdpInTransport(url)
    if isinstance(url, UdpOut):
        return UdpOutTransport(url)
    if isinstance(url, Tcp):
        return TcpTransport(url)
    return SerialTransport(url)
