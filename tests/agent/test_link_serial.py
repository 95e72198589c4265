"""A serial link over a pseudo-terminal, and the .tlog of the traffic read back by pymavlink."""

from __future__ import annotations

import os
import pty
import tty
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mav

from agent.config import load
from agent.flight import Flight
from agent.mavlink_link import MavlinkLink
from gcs.local import free_port_base

from .link_peer import Peer

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def test_serial_link_over_a_pty_connects_and_commands() -> None:
    master, slave = pty.openpty()
    tty.setraw(slave)
    device = os.ttyname(slave)
    link = MavlinkLink(f"serial://{device}:115200", 1)
    peer = Peer(fd=master)
    try:
        cfg = load("config/demo.toml", ["mavlink.startup_timeout_s=8"])
        flight = Flight(cfg, 0, link)
        flight.connect()
        assert flight.failed is None, flight.failed
        link.command(mav.MAV_CMD_DO_SET_MODE, (1, 4))
        assert peer.custom_mode == 4
        assert link.stats["malformed"] == 0
    finally:
        link.close()
        peer.close()
        os.close(slave)
        os.close(master)


def test_tlog_records_both_directions_and_pymavlink_reads_it(tmp_path: Path) -> None:
    path = tmp_path / "uav0.tlog"
    port = free_port_base(1)
    link = MavlinkLink(f"udpin://127.0.0.1:{port}", 1, tlog=str(path))
    peer = Peer(agent_port=port)
    try:
        cfg = load("config/demo.toml", ["mavlink.startup_timeout_s=8"])
        flight = Flight(cfg, 0, link)
        flight.connect()
        assert flight.failed is None, flight.failed
        link.command(mav.MAV_CMD_DO_SET_MODE, (1, 4))
    finally:
        link.close()
        peer.close()
    log = mavutil.mavlink_connection(str(path))
    seen: list[tuple[int, int, str]] = []
    stamps: list[float] = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            seen.append((m.get_srcSystem(), m.get_srcComponent(), m.get_type()))
            stamps.append(m._timestamp)
    assert (1, 1, "HEARTBEAT") in seen, "frames from the autopilot"
    assert (1, 191, "HEARTBEAT") in seen, "our companion heartbeat"
    assert (1, 191, "COMMAND_LONG") in seen and (1, 1, "COMMAND_ACK") in seen
    assert (1, 1, "GLOBAL_POSITION_INT") in seen
    assert stamps == sorted(stamps) and abs(stamps[-1] - os.path.getmtime(path)) < 60
