"""MAVLink 2 signing end to end, source locking on udpin, provisioning with SETUP_SIGNING."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base

from .link_peer import Peer, wait_until

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]

KEY = bytes(range(32))


@pytest.fixture
def opened() -> Iterator[list[MavlinkLink | Peer]]:
    items: list[MavlinkLink | Peer] = []
    yield items
    for x in items:
        x.close()


def connect(link: MavlinkLink, timeout_s: float = 8.0) -> Flight:
    cfg = load("config/demo.toml", [f"mavlink.startup_timeout_s={timeout_s}"])
    flight = Flight(cfg, 0, link)
    flight.connect()
    return flight


def test_signed_traffic_works_both_ways(opened: list[MavlinkLink | Peer]) -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1, signing_key=KEY)
    peer = Peer(agent_port=port, signing_key=KEY)
    opened += [link, peer]
    flight = connect(link)
    assert flight.failed is None, flight.failed
    link.command(mav.MAV_CMD_DO_SET_MODE, (1, 4))
    assert link.stats["unsigned"] == 0 and link.stats["bad_signature"] == 0
    # everything the peer accepted was signed with the key (its parser refuses anything else)
    assert peer.parser.signing.goodsig_count >= len(peer.received) > 5
    assert mav.MAV_CMD_DO_SET_MODE in peer.commands()


def test_unsigned_and_wrongly_signed_frames_are_counted_and_refused(
    opened: list[MavlinkLink | Peer],
) -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1, signing_key=KEY)
    peer = Peer(agent_port=port)  # talks unsigned
    opened += [link, peer]
    flight = connect(link, timeout_s=1.5)
    assert flight.failed is not None and "unsigned" in flight.failed
    assert link.stats["unsigned"] > 3
    assert link.flavour is None and link.telemetry.heartbeat_t == 0.0
    peer.close()
    wrong = Peer(agent_port=port, signing_key=bytes(32))
    opened.append(wrong)
    wait_until(lambda: link.stats["bad_signature"] > 3, 5, "badly signed frames counted")
    assert link.flavour is None


def test_provisioning_sends_setup_signing_to_an_unsigned_autopilot(
    opened: list[MavlinkLink | Peer],
) -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1, signing_key=KEY, provision_signing=True)
    peer = Peer(agent_port=port)
    opened += [link, peer]
    flight = connect(link)
    assert flight.failed is None, flight.failed
    assert "SETUP_SIGNING" in peer.kinds()
    assert peer.mav.signing.secret_key == KEY


def test_udpin_locks_to_the_autopilot_and_ignores_a_forger(
    opened: list[MavlinkLink | Peer],
) -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    opened += [link, peer]
    flight = connect(link)
    assert flight.failed is None, flight.failed
    before = link.telemetry
    forger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    forger.bind(("127.0.0.1", 0))
    forger.settimeout(0.05)
    fake = mav.MAVLink(None, 1, 1)  # claims to be the autopilot
    try:
        for _ in range(40):
            forger.sendto(fake.heartbeat_encode(2, 3, 0, 0, 3).pack(fake), ("127.0.0.1", port))
            far = fake.global_position_int_encode(0, 470000000, 80000000, 0, 0, 0, 0, 0, 0)
            forger.sendto(far.pack(fake), ("127.0.0.1", port))
            link.setpoint(47.0, 8.0, 20.0, 0, 0, 0)
            time.sleep(0.02)
        leaked = 0
        with pytest.raises(TimeoutError):
            while True:
                forger.recv(65535)
                leaked += 1
    finally:
        forger.close()
    assert leaked == 0, "nothing the agent sends goes to the forger"
    assert link.stats["foreign"] >= 80
    t = link.telemetry
    assert abs(t.lat - before.lat) < 1e-6 and abs(t.lon - before.lon) < 1e-6
    targets = [m for _, m, _ in peer.received if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    assert len(targets) == 40, "every setpoint went to the autopilot"


def test_garbage_from_the_autopilots_address_never_ends_the_reader(
    opened: list[MavlinkLink | Peer],
) -> None:
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    opened += [link, peer]
    flight = connect(link)
    assert flight.failed is None, flight.failed
    good = peer.mav.heartbeat_encode(2, 3, 0, 0, 3).pack(peer.mav)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    junk = [
        b"\x00\xff garbage",
        b"\xfd",  # a lone marker
        b"\xfd\xff\x00\x00\x00\x01\x01\x00\x00\x00",  # a header promising 255 bytes
        bad_crc,
        b"\xfe\x05" + bytes(20),
        bytes(range(256)) * 100,
        b"\xfd\x09\x00\x00\x00\x01\x01\xff\xff\xff" + bytes(11),  # an unknown message id
    ]
    assert peer.sock is not None
    for data in junk * 5:
        peer.sock.sendto(data, ("127.0.0.1", port))
    before = link.telemetry.position_t
    wait_until(lambda: link.telemetry.position_t > before + 0.5, 5, "telemetry goes on")
    assert link.stats["malformed"] > 0
    assert link.pump.alive and link.pump.failures.total() == 0
    assert link.alive()


def test_tcp_reconnect_keeps_signing(opened: list[MavlinkLink | Peer]) -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    server.settimeout(5)
    port = server.getsockname()[1]
    link = MavlinkLink(f"tcp://127.0.0.1:{port}", 1, signing_key=KEY)
    opened.append(link)
    try:
        for _ in range(2):  # the autopilot drops the connection once; the link reconnects
            conn, _ = server.accept()
            peer = Peer(fd=conn.fileno(), signing_key=KEY)
            t0 = time.monotonic()
            wait_until(lambda t0=t0: link.telemetry.heartbeat_t > t0, 5, "signed heartbeats")
            wait_until(lambda p=peer: "HEARTBEAT" in p.kinds(), 5, "our signed heartbeat")
            assert peer.parser.signing.goodsig_count >= len(peer.received)
            peer.close()
            conn.close()
        assert link.stats["unsigned"] == 0 and link.stats["bad_signature"] == 0
    finally:
        server.close()


def test_the_agent_provisions_an_unsigned_mock_vehicle_which_then_enforces_signing() -> None:
    """Agent and mock together (each was tested against a stand-in): the link's SETUP_SIGNING
    keys the vehicle, which from then on signs what it sends and refuses unsigned commands."""
    from sitl_mock import Fleet, FleetConfig

    base = free_port_base(2)
    cfg = FleetConfig(count=1, base_port=base, ekf_delay_s=0.0)
    with Fleet(cfg) as fleet:
        link = MavlinkLink(f"udpin://127.0.0.1:{base}", 1, signing_key=KEY, provision_signing=True)
        try:
            flight = connect(link, timeout_s=15.0)
            assert flight.failed is None, flight.failed
            assert fleet.signed(0)  # keyed by the agent's SETUP_SIGNING
            heard, refused = link.telemetry.heartbeat_t, link.stats["unsigned"]
            assert refused > 0  # what it heard before it keyed the vehicle
            wait_until(lambda: link.telemetry.heartbeat_t > heard, 5, "signed heartbeats")
            before = fleet.stats(0).get("unsigned", 0)
            stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                fake = mav.MAVLink(None, 66, 190)  # a stranger on loopback, unsigned
                arm = fake.command_long_encode(
                    1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
                )
                for _ in range(3):
                    stranger.sendto(arm.pack(fake), ("127.0.0.1", fleet.vehicle_port(0)))
                wait_until(lambda: fleet.stats(0).get("unsigned", 0) >= before + 3, 5, "refused")
            finally:
                stranger.close()
            assert not fleet.state(0).armed
            assert link.stats["unsigned"] == refused and link.stats["bad_signature"] == 0
        finally:
            link.close()
