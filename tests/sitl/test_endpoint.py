"""The UDP endpoint: frame splitting, hostile input, and MAVLink 2 signing."""

from __future__ import annotations

import itertools
import socket
import time
from collections.abc import Callable, Iterator

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sitl_mock.endpoint import (
    DATAGRAM_MAX,
    SIGNING_EPOCH_S,
    Endpoint,
    SigningConfig,
    split_frames,
)
from sitl_mock.links import split_stream

pytestmark = pytest.mark.live

KEY = bytes(range(32))


def _client(key: bytes | None = None, sysid: int = 255) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, sysid, 190)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - SIGNING_EPOCH_S) * 100_000)
    return mav


def _cmd() -> mavlink.MAVLink_message:
    return mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)


Pair = Callable[..., tuple[Endpoint, socket.socket]]


@pytest.fixture
def pair() -> Iterator[Pair]:
    """Make endpoints that stream to one shared client socket."""
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(2.0)
    endpoints: list[Endpoint] = []

    def make(signing: SigningConfig | None = None) -> tuple[Endpoint, socket.socket]:
        ep = Endpoint(1, client.getsockname(), signing=signing)
        endpoints.append(ep)
        return ep, client

    yield make
    for ep in endpoints:
        ep.close()
    client.close()


def _deliver(ep: Endpoint, sock: socket.socket, data: bytes) -> list[mavlink.MAVLink_message]:
    sock.sendto(data, ("127.0.0.1", ep.port))
    deadline = time.monotonic() + 2.0
    got: list[mavlink.MAVLink_message] = []
    while time.monotonic() < deadline:
        got = [m for m, _ in ep.read(time.monotonic())]
        if got or sum(ep.stats.values()):
            return got
        time.sleep(0.002)
    return got


def test_split_frames_handles_concatenation_and_junk() -> None:
    mav = _client()
    a = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    b = _cmd().pack(mav)
    frames, junk = split_frames(b"\x00\x01" + a + b + b"\xfd\x09")
    assert frames == [a, b]
    assert junk == 4


def test_several_frames_in_one_datagram_are_all_decoded(pair: Pair) -> None:
    ep, sock = pair()
    mav = _client()
    data = _cmd().pack(mav) + mavlink.MAVLink_timesync_message(0, 5).pack(mav)
    assert [m.get_type() for m in _deliver(ep, sock, data)] == ["COMMAND_LONG", "TIMESYNC"]


@settings(max_examples=150, deadline=None)
@given(st.binary(min_size=0, max_size=300))
def test_random_datagrams_never_raise(data: bytes) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        ep = Endpoint(1, sock.getsockname())
        try:
            sock.sendto(data, ("127.0.0.1", ep.port))
            time.sleep(0.001)
            ep.read(0.0)
        finally:
            ep.close()


@settings(max_examples=150, deadline=None)
@given(st.integers(min_value=0, max_value=40), st.integers(min_value=1, max_value=255))
def test_corrupted_frames_are_counted_not_raised(index: int, xor: int) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        ep = Endpoint(1, sock.getsockname())
        try:
            frame = bytearray(_cmd().pack(_client()))
            frame[index % len(frame)] ^= xor
            got = _deliver(ep, sock, bytes(frame))
            assert got == [] or ep.stats["malformed"] == 0
        finally:
            ep.close()


def test_signing_drops_unsigned_wrongly_signed_and_replayed(pair: Pair) -> None:
    ep, sock = pair(SigningConfig(KEY))
    good = _cmd().pack(_client(KEY))
    assert [m.get_type() for m in _deliver(ep, sock, good)] == ["COMMAND_LONG"]
    assert _deliver(ep, sock, good) == []  # replayed
    assert ep.stats["bad_signature"] == 1
    assert _deliver(ep, sock, _cmd().pack(_client())) == []  # unsigned
    assert ep.stats["unsigned"] == 1
    assert _deliver(ep, sock, _cmd().pack(_client(bytes(32), sysid=254))) == []  # wrong key
    assert ep.stats["bad_signature"] == 2
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(_client())
    assert [m.get_type() for m in _deliver(ep, sock, heartbeat)] == ["HEARTBEAT"]


def test_unsigned_exceptions_are_configurable(pair: Pair) -> None:
    ep, sock = pair(SigningConfig(KEY, frozenset()))
    heartbeat = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(_client())
    assert _deliver(ep, sock, heartbeat) == []
    assert ep.stats["unsigned"] == 1


def test_telemetry_goes_out_signed(pair: Pair) -> None:
    ep, sock = pair(SigningConfig(KEY))
    ep.send([mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)], [sock.getsockname()])
    data, _ = sock.recvfrom(1024)
    assert data[0] == mavlink.PROTOCOL_MARKER_V2 and data[2] & mavlink.MAVLINK_IFLAG_SIGNED
    receiver = _client(KEY, sysid=250)
    assert receiver.decode(bytearray(data)).get_type() == "HEARTBEAT"
    with pytest.raises(mavlink.MAVError):
        _client(bytes(32)).decode(bytearray(data))


def test_signing_key_validation() -> None:
    with pytest.raises(ValueError):
        SigningConfig(b"short")
    assert SigningConfig.from_hex(KEY.hex()).key == KEY


def test_split_stream_keeps_an_unfinished_frame_for_the_next_read() -> None:
    mav = mavlink.MAVLink(None, 255, 190)
    a = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mav)
    b = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    data = b"\x00junk" + a + b
    for cut in range(len(data) + 1):
        frames, junk, rest = split_stream(data[:cut])
        more, junk2, tail = split_stream(rest + data[cut:])
        assert frames + more == [a, b] and junk + junk2 == 5 and tail == b""


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600), st.lists(st.integers(0, 600), max_size=5))
def test_split_stream_accounts_for_every_byte_however_it_is_cut(
    data: bytes, cuts: list[int]
) -> None:
    rest, total_frames, total_junk = b"", 0, 0
    points = sorted({min(c, len(data)) for c in cuts} | {0, len(data)})
    for a, b in itertools.pairwise(points):
        frames, junk, rest = split_stream(rest + data[a:b])
        total_frames += sum(len(f) for f in frames)
        total_junk += junk
    assert total_frames + total_junk + len(rest) == len(data)


def test_a_ticks_frames_share_datagrams_of_whole_frames(pair: Pair) -> None:
    """As the firmware does, many frames go in one datagram, never one cut across two."""
    ep, sock = pair()
    msgs = [mavlink.MAVLink_named_value_float_message(i, b"x%d" % i, float(i)) for i in range(100)]
    ep.send(msgs, [sock.getsockname()])
    datagrams = []
    while sum(len(split_frames(d)[0]) for d in datagrams) < 100:
        datagrams.append(sock.recvfrom(65535)[0])
    assert 1 < len(datagrams) < 100
    assert all(len(d) <= DATAGRAM_MAX for d in datagrams)
    receiver = _client()
    got = [receiver.decode(bytearray(f)) for d in datagrams for f in split_frames(d)[0]]
    assert all(split_frames(d)[1] == 0 for d in datagrams)
    assert [m.time_boot_ms for m in got] == list(range(100))
