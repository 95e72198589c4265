"""Parameters on the wire: the flavour's integer encoding, and a refused value is an error."""

from __future__ import annotations

import struct
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.autopilots import ArduPilot, Px4
from agent.commands import decode_param, encode_param
from agent.errors import LinkError
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base

from .link_peer import Peer, wait_until

pytestmark = [pytest.mark.live, pytest.mark.timeout(30)]

INT32, REAL32 = mav.MAV_PARAM_TYPE_INT32, mav.MAV_PARAM_TYPE_REAL32


def test_px4_integers_travel_bytewise_and_ardupilots_cast() -> None:
    wire = encode_param(3, INT32, bytewise=True)
    assert struct.pack("<f", wire) == struct.pack("<i", 3), "PX4: the int's bytes"
    assert decode_param(wire, INT32, bytewise=True) == 3.0
    assert decode_param(struct.unpack("<f", struct.pack("<i", -1))[0], INT32, bytewise=True) == -1
    assert encode_param(3, INT32, bytewise=False) == 3.0, "ArduPilot: the value itself"
    assert decode_param(3.0, INT32, bytewise=False) == 3.0
    assert encode_param(2.5, REAL32, bytewise=True) == 2.5, "floats are floats everywhere"
    uint8 = mav.MAV_PARAM_TYPE_UINT8
    assert decode_param(encode_param(200, uint8, bytewise=True), uint8, bytewise=True) == 200


@pytest.mark.parametrize("value", [2.5, float("nan"), 2.0**40])
def test_a_value_an_integer_parameter_cannot_hold_is_refused_before_sending(value: float) -> None:
    with pytest.raises(LinkError):
        encode_param(value, INT32, bytewise=True)


@pytest.fixture
def linked() -> Iterator[tuple[MavlinkLink, Peer]]:
    """A link and its autopilot peer, the heartbeat heard."""
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    try:
        wait_until(lambda: link.flavour is not None, 5, "heartbeat")
        yield link, peer
    finally:
        link.close()
        peer.close()


def test_a_refused_parameter_value_is_an_error_not_a_silent_success(
    linked: tuple[MavlinkLink, Peer],
) -> None:
    link, peer = linked
    peer.refuse_params.add("FENCE_RADIUS")
    link.set_param("FENCE_TYPE", 4)
    assert peer.params["FENCE_TYPE"] == 4
    with pytest.raises(LinkError, match=r"refused FENCE_RADIUS = 50 \(it stays 300"):
        link.set_param("FENCE_RADIUS", 50)


def test_a_late_answer_to_a_read_is_not_taken_for_a_refusal(
    linked: tuple[MavlinkLink, Peer],
) -> None:
    """On a slow link the old value may arrive after the set (a read's late answer): the set
    waits for its echo; a value really refused still is, after the wait."""
    link, peer = linked
    peer.late_reads |= {"FENCE_RADIUS", "FENCE_ALT_MAX"}
    peer.refuse_params.add("FENCE_ALT_MAX")
    link.set_param("FENCE_RADIUS", 50)
    assert peer.params["FENCE_RADIUS"] == 50
    with pytest.raises(LinkError, match=r"refused FENCE_ALT_MAX = 60 \(it stays 100"):
        link.set_param("FENCE_ALT_MAX", 60)


def test_the_setpoint_loss_timeout_is_only_lowered_and_remembered() -> None:
    """GUID_TIMEOUT down to the bound (restored later); an owner's lower value stays."""
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    peer.params["GUID_TIMEOUT"] = 3.0
    try:
        wait_until(lambda: link.flavour is not None, 5, "heartbeat")
        ArduPilot().bound_setpoint_loss(link, 0.8)
        assert peer.params["GUID_TIMEOUT"] == pytest.approx(0.8)
        assert link.params.saved == {"GUID_TIMEOUT": 3.0}, "the owner's value, for the restore"
        assert link.params.restore() == []
        assert peer.params["GUID_TIMEOUT"] == 3.0
        peer.params["GUID_TIMEOUT"] = 0.5
        ArduPilot().bound_setpoint_loss(link, 0.8)
        assert peer.params["GUID_TIMEOUT"] == 0.5, "never raised"
        assert link.params.saved == {}
    finally:
        link.close()
        peer.close()


def test_firmware_without_the_timeout_parameter_is_flown_with_a_warning(
    caplog: pytest.LogCaptureFixture,
) -> None:
    """Old firmware is silent on an unknown parameter: a warning, no failure, nothing saved."""
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1)
    peer = Peer(agent_port=port)
    assert "COM_OF_LOSS_T" not in peer.params
    try:
        wait_until(lambda: link.flavour is not None, 5, "heartbeat")
        with caplog.at_level("WARNING", logger="tpmp.mavlink"):
            Px4().bound_setpoint_loss(link, 0.8)
        assert "COM_OF_LOSS_T not lowered to 0.80 s" in caplog.text
        assert link.params.saved == {}
    finally:
        link.close()
        peer.close()
