"""Benchmark ``tpmp sitl``: CPU share of one core and RSS for 25, 50 and 100 vehicles.

Each case runs the real CLI in a subprocess (one process for the whole fleet)
at 10 Hz position telemetry, with a listening UDP socket per vehicle in this
process so that every datagram is delivered (as with an agent attached). Two
loads are measured: ``idle`` (landed, disarmed) and ``hover`` (armed and
flying, so every vehicle integrates its physics at 50 Hz). CPU comes from
/proc/<pid>/stat over the measuring window, after a warm-up.

``--flavour ardupilot`` measures the strict ArduCopter flavour twice: ``quiet``
(nobody asked for telemetry, so only HEARTBEAT flows) and, as the other loads,
with every sink asking for its streams as a ground station would
(REQUEST_DATA_STREAM: POSITION and EXTRA1 at 10 Hz, EXTENDED_STATUS and EXTRA3
at 1 Hz).

Run: ``python benchmarks/sitl_bench.py [--seconds 10] [--counts 25 50 100] [--flavour px4]``.
"""

from __future__ import annotations

import argparse
import math
import os
import selectors
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from pymavlink.dialects.v20 import ardupilotmega as mavlink

REPO = Path(__file__).resolve().parents[1]
CLK_TCK = os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return math.nan


def _free_base(n: int) -> int:
    for base in range(30000, 60000, 500):
        try:
            socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
            for i, s in enumerate(socks):
                s.bind(("127.0.0.1", base + i))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError("no free port range")


class Sinks:
    """One listening socket per vehicle, drained by a thread; counts datagrams."""

    def __init__(self, base: int, n: int) -> None:
        self.socks = []
        self.peers: dict[int, tuple[str, int]] = {}
        self.count = 0
        self._sel = selectors.DefaultSelector()
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", base + i))
            s.setblocking(False)
            self._sel.register(s, selectors.EVENT_READ, i)
            self.socks.append(s)
        self._stop = False
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while not self._stop:
            for key, _ in self._sel.select(0.1):
                sock = key.fileobj
                assert isinstance(sock, socket.socket)
                while True:
                    try:
                        _, addr = sock.recvfrom(2048)
                    except BlockingIOError:
                        break
                    self.peers[key.data] = addr
                    self.count += 1

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        for s in self.socks:
            s.close()


def _ask_streams(sinks: Sinks, n: int) -> None:
    """What a ground station does on connect to stock ArduCopter."""
    mav = mavlink.MAVLink(None, 255, 190)
    for i in range(n):
        for group, hz in ((6, 10), (10, 10), (2, 1), (12, 1)):
            msg = mavlink.MAVLink_request_data_stream_message(i + 1, 1, group, hz, 1)
            sinks.socks[i].sendto(msg.pack(mav), sinks.peers[i])


def _take_off_all(sinks: Sinks, n: int, flavour: str) -> None:
    mav = mavlink.MAVLink(None, 255, 190)
    for i in range(n):
        addr = sinks.peers[i]
        if flavour == "ardupilot":  # GUIDED, arm, NAV_TAKEOFF to 10 m above home
            msgs = [
                mavlink.MAVLink_command_long_message(i + 1, 1, 176, 0, 1, 4, 0, 0, 0, 0, 0),
                mavlink.MAVLink_command_long_message(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                mavlink.MAVLink_command_long_message(i + 1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10),
            ]
        else:
            msgs = [
                mavlink.MAVLink_command_long_message(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                mavlink.MAVLink_command_long_message(i + 1, 1, 22, 0, *[math.nan] * 7),
            ]
        for msg in msgs:
            sinks.socks[i].sendto(msg.pack(mav), addr)
            time.sleep(0.002)


def run_case(n: int, load: str, seconds: float, flavour: str = "px4") -> tuple[float, float, float]:
    """CPU share of one core, RSS in MB and datagrams/s for one fleet size and load."""
    base = _free_base(n)
    sinks = Sinks(base, n)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "tpmp",
            "sitl",
            "--count",
            str(n),
            "--base-port",
            str(base),
            "--telemetry-hz",
            "10",
            "--ekf-delay",
            "0",
            "--flavour",
            flavour,
            "--mode-revert",
            "0",
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while len(sinks.peers) < n and time.monotonic() < deadline:
            time.sleep(0.1)
        if len(sinks.peers) < n:
            raise RuntimeError(f"only {len(sinks.peers)} of {n} vehicles heard")
        if flavour == "ardupilot" and load != "quiet":
            _ask_streams(sinks, n)
        if load == "hover":
            _take_off_all(sinks, n, flavour)
        time.sleep(3.0)  # warm-up (and climb)
        cpu0, wall0, msgs0 = _cpu_seconds(proc.pid), time.monotonic(), sinks.count
        time.sleep(seconds)
        cpu1, wall1, msgs1 = _cpu_seconds(proc.pid), time.monotonic(), sinks.count
        rss = _rss_mb(proc.pid)
    finally:
        proc.terminate()
        proc.wait(timeout=10)
        sinks.close()
    return (cpu1 - cpu0) / (wall1 - wall0), rss, (msgs1 - msgs0) / (wall1 - wall0)


def main(counts: list[int], seconds: float, flavour: str = "px4") -> None:
    """Print one line per fleet size and load."""
    print(f"{'vehicles':>8} {'load':>6} {'CPU % of a core':>16} {'RSS MB':>8} {'datagrams/s':>12}")
    loads = ("quiet", "idle", "hover") if flavour == "ardupilot" else ("idle", "hover")
    for n in counts:
        for load in loads:
            cpu, rss, rate = run_case(n, load, seconds, flavour)
            print(f"{n:>8} {load:>6} {100 * cpu:>16.1f} {rss:>8.1f} {rate:>12.0f}", flush=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measuring window per case")
    parser.add_argument("--counts", type=int, nargs="+", default=[25, 50, 100])
    parser.add_argument("--flavour", choices=["px4", "ardupilot"], default="px4")
    args = parser.parse_args()
    main(args.counts, args.seconds, args.flavour)
