"""A link's socket past descriptor 1023 still reads: a host of many agents has that many open."""

from __future__ import annotations

import os
import socket

import pytest

from agent.transports import UdpInTransport
from agent.urls import parse_url
from gcs.local import free_port_base

pytestmark = pytest.mark.live


def test_a_udp_link_reads_with_a_descriptor_above_1023() -> None:
    held = []
    try:
        while not held or held[-1] < 1100:
            held.append(os.open(os.devnull, os.O_RDONLY))
        port = free_port_base(1)
        t = UdpInTransport(parse_url(f"udpin://127.0.0.1:{port}"))  # type: ignore[arg-type]
        try:
            assert t.sock.fileno() > 1023
            assert t.recv(0.05) == []
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"hello", ("127.0.0.1", port))
                got = t.recv(2.0)
            assert [d for d, _ in got] == [b"hello"]
        finally:
            t.close()
    finally:
        for fd in held:
            os.close(fd)
