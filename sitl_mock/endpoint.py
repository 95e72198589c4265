"""One vehicle's transports and MAVLink 2 codec (pymavlink), with optional signing.

Links, each named as the protocol knows them:

* ``udp``: an ephemeral port on 127.0.0.1 that streams to the configured
  target (``base_port + i``, the PX4 SITL convention) and to any peer that has
  talked to it in the last :data:`PEER_TIMEOUT_S` seconds;
* ``tcp`` (optional): a listening port, like ArduPilot SITL's SERIAL ports
  (5760 + 10·K); one client at a time, a new connection replaces the old;
* ``pty`` (optional): a pseudo-terminal, so a serial client can be tested
  without hardware; :attr:`Endpoint.pty_path` is the slave device;
* ``observer`` (optional): a read-only UDP copy of the telemetry.

Replies go to the sender only, on its link. Frames are cut by hand (datagrams
whole, byte streams incrementally), so a corrupt frame costs only itself:
every decode error is caught, counted and logged, never raised. With a signing
key, unsigned frames (except the allowed message ids), wrongly signed and
replayed frames are dropped by pymavlink's signature check (in the firmware's
order: a bad signature never moves a stream's timestamp) and counted here,
silently as the firmware does; everything sent is signed. SETUP_SIGNING can
install, replace or (all zeros) remove the key at run time.
"""

from __future__ import annotations

import logging
import selectors
import socket
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.links import PtyLink, TcpLink, split_stream

__all__ = [
    "DATAGRAM_MAX",
    "PEER_TIMEOUT_S",
    "Endpoint",
    "SigningConfig",
    "Source",
    "split_frames",
    "split_stream",
]

log = logging.getLogger("sitl_mock")
Address = tuple[str, int]
Source = tuple[str, str]
"""Where a message came from: (link name, printable peer address)."""
PEER_TIMEOUT_S = 10.0
"""A peer that has been silent this long stops receiving telemetry."""
SIGNING_EPOCH_S = 1_420_070_400
"""MAVLink signing timestamps count 10 µs units from 2015-01-01 UTC."""


@dataclass(frozen=True, slots=True)
class SigningConfig:
    """MAVLink 2 signing: the 32-byte key and the ids accepted unsigned."""

    key: bytes
    allow_unsigned: frozenset[int] = field(
        default=frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
    )
    """ArduPilot accepts unsigned RADIO_STATUS (from radios) and HEARTBEAT."""

    def __post_init__(self) -> None:
        if len(self.key) != 32:
            raise ValueError("signing key must be 32 bytes")

    @classmethod
    def from_hex(cls, text: str, allow_unsigned: Iterable[int] | None = None) -> SigningConfig:
        """Build from a 64-digit hex key (the ``--signing-key`` form)."""
        key = bytes.fromhex(text)
        if allow_unsigned is None:
            return cls(key)
        return cls(key, frozenset(allow_unsigned))


class _Codec(mavlink.MAVLink):  # type: ignore[misc]
    """pymavlink's codec with the firmware's order of signing checks.

    pymavlink records a stream's timestamp before it compares the signature, so
    one badly signed frame with a future timestamp would make the key holder's
    frames on that (link id, system, component) stream look replayed. The C
    library the firmware uses compares the signature first; so does this: a
    refused frame leaves the stream's timestamp as it was.
    """

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        stream = (msgbuf[-13], srcSystem, srcComponent)
        before = self.signing.stream_timestamps.get(stream)
        ok = bool(super().check_signature(msgbuf, srcSystem, srcComponent))
        if not ok:
            if before is None:
                self.signing.stream_timestamps.pop(stream, None)
            else:
                self.signing.stream_timestamps[stream] = before
        return ok


DATAGRAM_MAX = 1400
"""Frames of one tick share a UDP datagram up to this size, as the firmware packs them
(ArduPilot sends on frame boundaries what its buffer holds; PX4 buffers a loop's frames)."""


def _datagrams(frames: Iterable[bytes]) -> list[bytes]:
    """Join whole frames, in order, into datagrams of at most :data:`DATAGRAM_MAX` bytes."""
    out: list[bytes] = []
    cur = bytearray()
    for frame in frames:
        if cur and len(cur) + len(frame) > DATAGRAM_MAX:
            out.append(bytes(cur))
            cur.clear()
        cur += frame
    if cur:
        out.append(bytes(cur))
    return out


def split_frames(data: bytes) -> tuple[list[bytes], int]:
    """Cut a datagram into MAVLink 1/2 frames; returns the frames and junk byte count."""
    frames, junk, rest = split_stream(data)
    return frames, junk + len(rest)


class Endpoint:
    """The transports of one vehicle: bytes to messages and back, per link."""

    def __init__(
        self,
        sysid: int,
        target: Address,
        observer: Address | None = None,
        signing: SigningConfig | None = None,
        wall_time: Callable[[], float] = time.time,
        *,
        tcp_port: int | None = None,
        pty: bool = False,
    ) -> None:
        self.sysid = sysid
        self.target = target
        self.observer = observer
        self.stats: Counter[str] = Counter()
        self._wall_time = wall_time
        self._peers: dict[Address, float] = {}
        self._names: dict[Address, str] = {}
        """Printable peer addresses, made once (the received record keeps many)."""
        self._seq: Counter[str] = Counter()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((target[0], 0))
        self.sock.setblocking(False)
        self.tcp = TcpLink(target[0], tcp_port) if tcp_port is not None else None
        try:
            self.pty = PtyLink() if pty else None
        except OSError:
            if self.tcp is not None:
                self.tcp.close()
            self.sock.close()
            raise
        self.mav = _Codec(None, sysid, 1)
        self.signed = False
        self._allow_unsigned: frozenset[int] | None = None
        if signing is not None:
            self._allow_unsigned = signing.allow_unsigned
            self.set_key(signing.key)

    # ------------------------------------------------------------- lifecycle

    @property
    def port(self) -> int:
        """The local UDP port the vehicle sends from (and receives on)."""
        return int(self.sock.getsockname()[1])

    def set_sysid(self, sysid: int) -> None:
        """Send as system ``sysid`` from now on (a new MAV_SYSID after a reboot)."""
        self.sysid = sysid
        self.mav.srcSystem = sysid

    @property
    def pty_path(self) -> str | None:
        """The pseudo-terminal a serial client opens (``/dev/pts/N``), if served."""
        return self.pty.path if self.pty is not None else None

    @property
    def links(self) -> tuple[str, ...]:
        """The firmware links served (the observer is not one)."""
        return ("udp", *(link.name for link in (self.tcp, self.pty) if link is not None))

    def attach(self, selector: selectors.BaseSelector, data: object) -> None:
        """Register every readable transport with ``selector``; events carry (data, kind)."""
        selector.register(self.sock, selectors.EVENT_READ, (data, "udp"))
        for link in (self.tcp, self.pty):
            if link is not None:
                link.attach(selector, data)

    def close(self) -> None:
        """Close every socket and the pty."""
        self.sock.close()
        for link in (self.tcp, self.pty):
            if link is not None:
                link.close()

    # --------------------------------------------------------------- signing

    def set_key(self, key: bytes, initial_timestamp: int = 0) -> None:
        """Sign and verify with ``key`` from now on; an all-zero key turns signing off."""
        if len(key) != 32:
            raise ValueError("signing key must be 32 bytes")
        if not any(key):
            self.mav.signing.secret_key = None
            self.mav.signing.sign_outgoing = False
            self.mav.signing.allow_unsigned_callback = None
            self.signed = False
            log.warning("vehicle %d: MAVLink signing turned off", self.sysid)
            return
        allowed = self._allow_unsigned
        if allowed is None:
            allowed = SigningConfig(key).allow_unsigned
        self.mav.signing.secret_key = bytes(key)
        self.mav.signing.sign_outgoing = True
        self.mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, initial_timestamp)
        self.signed = True
        self._bump_timestamp()

    # ------------------------------------------------------------------ input

    def read(self, now: float, kind: str = "udp") -> list[tuple[mavlink.MAVLink_message, Source]]:
        """Drain one transport; decode every frame that passes CRC and signing checks."""
        if kind == "udp":
            return self._read_udp(now)
        if kind == "accept" and self.tcp is not None:
            self.tcp.accept()
            return []
        link = self.tcp if kind == "tcp" else self.pty if kind == "pty" else None
        if link is None:
            return []
        source = (link.name, link.peer)
        frames, junk = link.read()
        if junk:
            self.stats["malformed"] += 1
            log.warning("vehicle %d: %d junk bytes on %s dropped", self.sysid, junk, link.name)
        out = []
        for frame in frames:
            msg = self._decode(frame, source)
            if msg is not None:
                out.append((msg, source))
        return out

    def _read_udp(self, now: float) -> list[tuple[mavlink.MAVLink_message, Source]]:
        out: list[tuple[mavlink.MAVLink_message, Source]] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                log.debug("vehicle %d: recv error %s", self.sysid, exc)
                return out
            if addr not in self._peers:
                self._names[addr] = f"{addr[0]}:{addr[1]}"
            self._peers[addr] = now
            frames, junk = split_frames(data)
            if junk:
                self.stats["malformed"] += 1
                log.warning("vehicle %d: %d junk bytes from %s:%d dropped", self.sysid, junk, *addr)
            source = ("udp", self._names[addr])
            for frame in frames:
                msg = self._decode(frame, source)
                if msg is not None:
                    out.append((msg, source))

    def _decode(self, frame: bytes, source: Source) -> mavlink.MAVLink_message | None:
        try:
            msg = self.mav.decode(bytearray(frame))
        except mavlink.MAVError as exc:
            signed = (
                frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
            )
            if "signature" in str(exc):
                self.stats["bad_signature" if signed else "unsigned"] += 1
                log.info(
                    "vehicle %d: %s frame from %s %s dropped (signing)",
                    self.sysid,
                    "badly signed or replayed" if signed else "unsigned",
                    *source,
                )
            else:
                self.stats["malformed"] += 1
                log.warning("vehicle %d: malformed frame from %s %s: %s", self.sysid, *source, exc)
            return None
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            self.stats["malformed"] += 1
            log.warning("vehicle %d: undecodable frame from %s %s: %r", self.sysid, *source, exc)
            return None
        if isinstance(msg, mavlink.MAVLink_unknown):
            self.stats["unknown_message"] += 1
            return None
        return msg

    # ----------------------------------------------------------------- output

    def destinations(self, now: float) -> list[Address]:
        """Where UDP telemetry goes: the target and recent peers."""
        dests = [self.target]
        for addr, seen in list(self._peers.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self._peers[addr]
                self._names.pop(addr, None)
            elif addr != self.target:
                dests.append(addr)
        return dests

    def broadcast(self, per_link: dict[str, list[mavlink.MAVLink_message]], now: float) -> None:
        """Send each link its telemetry: UDP to the target and peers, TCP, pty, observer."""
        if self.signed:
            self._bump_timestamp()
        for link, msgs in per_link.items():
            if link == "udp":
                self._send_udp(link, msgs, self.destinations(now))
            elif link == "observer" and self.observer is not None:
                self._send_udp(link, msgs, [self.observer])
            elif link in ("tcp", "pty"):
                self._send_stream(link, msgs)

    def reply(self, msgs: list[mavlink.MAVLink_message], source: Source) -> None:
        """Send replies back to where ``source`` came from."""
        if self.signed:
            self._bump_timestamp()
        link, peer = source
        if link == "udp":
            host, port = peer.rsplit(":", 1)
            self._send_udp(link, msgs, [(host, int(port))])
        else:
            self._send_stream(link, msgs)

    def send(self, msgs: Iterable[mavlink.MAVLink_message], dests: list[Address]) -> None:
        """Pack (and sign) each message once and send it to every UDP destination."""
        if self.signed:
            self._bump_timestamp()
        self._send_udp("udp", list(msgs), dests)

    def _pack(self, link: str, msg: mavlink.MAVLink_message) -> bytes:
        """Pack with the link's own sequence numbers, as the firmware keeps per channel."""
        self.mav.seq = self._seq[link]
        buf = bytes(msg.pack(self.mav))
        self._seq[link] = (self._seq[link] + 1) % 256
        return buf

    def _send_udp(
        self, link: str, msgs: list[mavlink.MAVLink_message], dests: list[Address]
    ) -> None:
        for buf in _datagrams(self._pack(link, msg) for msg in msgs):
            for addr in dests:
                try:
                    self.sock.sendto(buf, addr)
                except OSError as exc:
                    self.stats["send_error"] += 1
                    log.debug("vehicle %d: send to %s:%d failed: %s", self.sysid, *addr, exc)

    def _send_stream(self, link: str, msgs: list[mavlink.MAVLink_message]) -> None:
        stream = self.tcp if link == "tcp" else self.pty if link == "pty" else None
        if stream is None or (stream is self.tcp and self.tcp.conn is None):
            return
        before = stream.overflows
        stream.write(b"".join(self._pack(link, msg) for msg in msgs))
        if stream.overflows > before:
            self.stats[f"{link}_overflow"] += 1

    def _bump_timestamp(self) -> None:
        stamp = int((self._wall_time() - SIGNING_EPOCH_S) * 100_000)
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, stamp)
