"""Port ranges drawn for a local swarm never overlap one another."""

from __future__ import annotations

import socket

import pytest

from gcs.local import free_port_base

pytestmark = [pytest.mark.live, pytest.mark.timeout(60)]


def test_ranges_drawn_one_after_the_other_are_disjoint() -> None:
    """A swarm draws its MAVLink, observer and control ports before binding any of them."""
    drawn = [range(b, b + 20) for b in (free_port_base(20) for _ in range(60))]
    drawn += [range(b, b + 1) for b in (free_port_base(1, socket.SOCK_STREAM) for _ in range(20))]
    ports = [p for r in drawn for p in r]
    assert len(ports) == len(set(ports)) == 60 * 20 + 20
