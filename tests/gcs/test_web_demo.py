"""`tpmp demo --web`: the demo prints the map's address and serves it while it flies."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

pytest.importorskip("aiohttp", reason="the web extra (aiohttp) is not installed")

from gcs.local import free_port_base

pytestmark = [pytest.mark.live, pytest.mark.slow, pytest.mark.timeout(400)]


def test_demo_serves_the_live_map_while_it_runs(tmp_path: Path) -> None:
    port = free_port_base(1, socket.SOCK_STREAM)
    out = tmp_path / "demo"
    demo = subprocess.Popen(
        [sys.executable, "-m", "tpmp", "demo", "--uavs", "3", "--targets", "2", "--seed", "4",
         "--size", "250", "--out", str(out), "--web", "--web-port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    assert demo.stdout is not None
    head = []
    try:
        for line in demo.stdout:
            head.append(line)
            if "live map:" in line:
                break
        url = f"http://127.0.0.1:{port}/"
        assert any(url in line for line in head), "".join(head)
        covered_seen, frames = False, 0
        uavs_seen: set[int] = set()
        deadline = time.time() + 300
        while demo.poll() is None and time.time() < deadline:
            try:
                with urllib.request.urlopen(url + "api/snapshot", timeout=5) as r:
                    f = json.loads(r.read())
            except OSError:  # the demo stopped serving on its way out
                break
            frames += 1
            uavs_seen |= {u["id"] for u in f["uavs"] if u["heard_s_ago"] is not None}
            covered_seen |= f["counts"]["covered"] >= 1
            time.sleep(0.5)
        rest, _ = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    assert demo.returncode == 0, "".join(head) + rest[-3000:]
    assert uavs_seen == {0, 1, 2} and covered_seen and frames > 5
    assert "demo done" in rest
    with pytest.raises(OSError):  # nothing serves after the demo
        urllib.request.urlopen(url, timeout=2)
