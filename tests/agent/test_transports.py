"""The byte transports' own promises: a bounded drain and an honest ``pending``."""

from __future__ import annotations

import socket

import pytest

from agent.transports import MAX_DATAGRAMS, UdpInTransport
from agent.urls import UdpIn, parse_url
from gcs.local import free_port_base

pytestmark = pytest.mark.live


def _udpin() -> tuple[UdpInTransport, socket.socket, tuple[str, int]]:
    port = free_port_base(1)
    url = parse_url(f"udpin://127.0.0.1:{port}")
    assert isinstance(url, UdpIn)
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return UdpInTransport(url), sender, ("127.0.0.1", port)


def test_a_flood_is_drained_in_bounded_batches_and_pending_says_what_waits() -> None:
    """A stranger's flood on udpin cannot keep one recv draining forever: each returns at
    most MAX_DATAGRAMS, and ``pending`` says whether more wait (the silence judge's fact)."""
    t, sender, addr = _udpin()
    try:
        assert not t.pending()
        n = MAX_DATAGRAMS * 2 + 5
        for i in range(n):
            sender.sendto(i.to_bytes(2, "big"), addr)
        assert t.pending()
        got = []
        while t.pending():
            batch = t.recv(0.0)
            assert 0 < len(batch) <= MAX_DATAGRAMS
            got += batch
        assert [int.from_bytes(d, "big") for d, _ in got] == list(range(n))
        assert t.recv(0.05) == [] and not t.pending()
    finally:
        sender.close()
        t.close()
