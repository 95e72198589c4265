"""One vehicle's UDP socket and MAVLink 2 codec (pymavlink), with optional signing.

The endpoint binds an ephemeral port on 127.0.0.1 and streams to the
configured target (``base_port + i``, the PX4 SITL convention), to any peer
that has talked to it in the last :data:`PEER_TIMEOUT_S` seconds, and to an
optional read-only observer port. Replies go to the sender only.

Each datagram is split into frames by hand, so a corrupt frame costs only
itself: every decode error is caught, counted and logged, never raised. With a
signing key, unsigned frames (except the allowed message ids), wrongly signed
and replayed frames are dropped by pymavlink's signature check and counted
here; everything sent is signed.
"""

from __future__ import annotations

import logging
import socket
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink

__all__ = ["PEER_TIMEOUT_S", "Endpoint", "SigningConfig", "split_frames"]

log = logging.getLogger("sitl_mock")
Address = tuple[str, int]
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


def split_frames(data: bytes) -> tuple[list[bytes], int]:
    """Cut a datagram into MAVLink 1/2 frames; returns the frames and junk byte count."""
    frames: list[bytes] = []
    junk = 0
    i, n = 0, len(data)
    while i < n:
        marker = data[i]
        if marker == mavlink.PROTOCOL_MARKER_V2 and i + 3 <= n:
            length = 12 + data[i + 1] + (13 if data[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
        elif marker == mavlink.PROTOCOL_MARKER_V1 and i + 2 <= n:
            length = 8 + data[i + 1]
        else:
            junk += 1
            i += 1
            continue
        if i + length > n:
            junk += n - i
            break
        frames.append(data[i : i + length])
        i += length
    return frames, junk


class Endpoint:
    """UDP transport of one vehicle: datagrams to messages and back."""

    def __init__(
        self,
        sysid: int,
        target: Address,
        observer: Address | None = None,
        signing: SigningConfig | None = None,
        wall_time: Callable[[], float] = time.time,
    ) -> None:
        self.sysid = sysid
        self.target = target
        self.observer = observer
        self.stats: Counter[str] = Counter()
        self._wall_time = wall_time
        self._peers: dict[Address, float] = {}
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((target[0], 0))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, sysid, 1)
        self.signed = signing is not None
        if signing is not None:
            allowed = signing.allow_unsigned
            self.mav.signing.secret_key = signing.key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
            self._bump_timestamp()

    @property
    def port(self) -> int:
        """The local port the vehicle sends from (and receives on)."""
        return int(self.sock.getsockname()[1])

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def read(self, now: float) -> list[tuple[mavlink.MAVLink_message, Address]]:
        """Drain the socket; decode every frame that passes CRC and signing checks."""
        out: list[tuple[mavlink.MAVLink_message, Address]] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError as exc:
                log.debug("vehicle %d: recv error %s", self.sysid, exc)
                return out
            self._peers[addr] = now
            frames, junk = split_frames(data)
            if junk:
                self.stats["malformed"] += 1
                log.warning("vehicle %d: %d junk bytes from %s:%d dropped", self.sysid, junk, *addr)
            for frame in frames:
                msg = self._decode(frame, addr)
                if msg is not None:
                    out.append((msg, addr))

    def _decode(self, frame: bytes, addr: Address) -> mavlink.MAVLink_message | None:
        try:
            msg = self.mav.decode(bytearray(frame))
        except mavlink.MAVError as exc:
            signed = (
                frame[0] == mavlink.PROTOCOL_MARKER_V2 and frame[2] & mavlink.MAVLINK_IFLAG_SIGNED
            )
            if "signature" in str(exc):
                self.stats["bad_signature" if signed else "unsigned"] += 1
                log.info(
                    "vehicle %d: %s frame from %s:%d dropped (signing)",
                    self.sysid,
                    "badly signed or replayed" if signed else "unsigned",
                    *addr,
                )
            else:
                self.stats["malformed"] += 1
                log.warning("vehicle %d: malformed frame from %s:%d: %s", self.sysid, *addr, exc)
            return None
        except Exception as exc:  # pymavlink raises assorted errors on hostile input
            self.stats["malformed"] += 1
            log.warning("vehicle %d: undecodable frame from %s:%d: %r", self.sysid, *addr, exc)
            return None
        if isinstance(msg, mavlink.MAVLink_unknown):
            self.stats["unknown_message"] += 1
            return None
        return msg

    def destinations(self, now: float) -> list[Address]:
        """Where telemetry goes: the target, recent peers, and the observer."""
        dests = [self.target]
        for addr, seen in list(self._peers.items()):
            if now - seen > PEER_TIMEOUT_S:
                del self._peers[addr]
            elif addr != self.target:
                dests.append(addr)
        if self.observer is not None:
            dests.append(self.observer)
        return dests

    def send(self, msgs: Iterable[mavlink.MAVLink_message], dests: list[Address]) -> None:
        """Pack (and sign) each message once and send it to every destination."""
        if self.signed:
            self._bump_timestamp()
        for msg in msgs:
            buf = msg.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            for addr in dests:
                try:
                    self.sock.sendto(buf, addr)
                except OSError as exc:
                    self.stats["send_error"] += 1
                    log.debug("vehicle %d: send to %s:%d failed: %s", self.sysid, *addr, exc)

    def _bump_timestamp(self) -> None:
        stamp = int((self._wall_time() - SIGNING_EPOCH_S) * 100_000)
        self.mav.signing.timestamp = max(self.mav.signing.timestamp, stamp)
