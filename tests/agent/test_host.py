"""The multi-agent host without a swarm: id lists, isolation of failures, stop, log records."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.cli import hosted_ids
from agent.config import SwarmConfig, load
from agent.errors import ConfigError
from agent.host import CRASHED, Host, parse_ids
from agent.logs import AgentFilter, bind_agent, configure, inherit_agent_threads
from experiments.swarmfiles import write_swarm_files
from gcs.local import free_port_base
from tests.agent.swarm_proc import small_swarm
from tests.conditions import wait_until

pytestmark = pytest.mark.live

CONFIG = Path(__file__).resolve().parents[2] / "config" / "demo.toml"


def test_ids_from_repeated_options_ranges_and_lists() -> None:
    assert parse_ids([3, 1], []) == [3, 1]
    assert parse_ids([], ["0-4"]) == [0, 1, 2, 3, 4]
    assert parse_ids([9], ["0,2", "4-5"]) == [9, 0, 2, 4, 5]
    assert parse_ids([], ["7"]) == [7]


@pytest.mark.parametrize(
    ("ids", "ranges", "message"),
    [
        ([], [], "at least one"),
        ([1, 1], [], "given twice: 1"),
        ([2], ["0-3"], "given twice: 2"),
        ([], ["5-2"], "is empty"),
        ([], ["a-b"], "expected A-B"),
        ([], ["1-"], "expected A-B"),
        ([-1], [], "not negative"),
        ([], ["0-100000"], "more than"),
    ],
)
def test_bad_id_lists_are_refused_with_the_reason(
    ids: list[int], ranges: list[str], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        parse_ids(ids, ranges)


def test_unknown_ids_are_refused_naming_them_and_the_swarm() -> None:
    cfg = load(CONFIG)
    assert hosted_ids(cfg, [], ["0-2"]) == [0, 1, 2]
    with pytest.raises(ConfigError, match=r"no UAV with id 17, 99 in swarm 'demo'"):
        hosted_ids(cfg, [17, 0, 99], [])


class FakeNode:
    """Stands in for a Node: runs until stopped, or fails the way it is told to."""

    def __init__(self, uav: int, fail: str, started: threading.Event) -> None:
        self.uav, self.fail = uav, fail
        self._stop = threading.Event()
        self.started = started
        self.stopped = False

    def run(self) -> int:
        logging.getLogger("tpmp.agent").info("node %d running", self.uav)
        helper = threading.Thread(target=self._helper)
        helper.start()
        helper.join()
        self.started.set()
        if self.fail == "raise":
            raise RuntimeError(f"bug in node {self.uav}")
        if self.fail == "exit":
            return 1
        self._stop.wait(30)
        self.stopped = self._stop.is_set()
        return 0

    def _helper(self) -> None:
        logging.getLogger("tpmp.flight").info("helper of node %d", self.uav)

    def stop(self) -> None:
        self._stop.set()


class Records(logging.Handler):
    """Keeps (uav, message) of every record, stamped as the agent's handlers stamp them."""

    def __init__(self) -> None:
        super().__init__()
        self.addFilter(AgentFilter(None))
        self.seen: list[tuple[int | None, str]] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.seen.append((getattr(record, "uav", "missing"), record.getMessage()))  # type: ignore[arg-type]


@pytest.fixture
def records() -> Iterator[Records]:
    h = Records()
    root = logging.getLogger()
    level = root.level
    root.addHandler(h)
    root.setLevel(logging.INFO)
    yield h
    root.removeHandler(h)
    root.setLevel(level)


def test_one_agent_raising_and_one_exiting_leave_the_others_running(records: Records) -> None:
    cfg: SwarmConfig = load(CONFIG)
    fails = {1: "raise", 3: "exit"}
    nodes: dict[int, FakeNode] = {}
    started = {u: threading.Event() for u in range(5)}

    def factory(c: SwarmConfig, uav: int, join: bool) -> FakeNode:
        nodes[uav] = FakeNode(uav, fails.get(uav, ""), started[uav])
        return nodes[uav]

    host = Host(cfg, [0, 1, 2, 3, 4], node_factory=factory, report=False)
    result: list[int] = []
    runner = threading.Thread(target=lambda: result.append(host.run()))
    runner.start()
    for e in started.values():
        assert e.wait(10)
    deadline = time.time() + 10
    while {1, 3} - set(host.outcomes) and time.time() < deadline:
        time.sleep(0.01)
    assert host.outcomes[1].status == CRASHED and "bug in node 1" in host.outcomes[1].error
    assert host.outcomes[3].status == 1
    assert runner.is_alive() and not {0, 2, 4} & set(host.outcomes), "the others fly on"
    host.stop()
    runner.join(10)
    assert result == [CRASHED], "the worst status is the process's"
    assert all(nodes[u].stopped for u in (0, 2, 4))
    seen = set(records.seen)
    for u in range(5):
        assert (u, f"node {u} running") in seen
        assert (u, f"helper of node {u}") in seen, "a thread an agent starts is the agent's"
    assert any(u == 1 and "UAV 1: the agent crashed" in m for u, m in seen)
    assert any(u == 3 and "ended with status 1" in m for u, m in seen)
    assert any(u is None and "agents that ended with an error: UAVs 1, 3" in m for u, m in seen)


def test_stop_before_a_node_is_built_still_stops_it() -> None:
    cfg = load(CONFIG)
    gate = threading.Event()
    built: list[FakeNode] = []

    def factory(c: SwarmConfig, uav: int, join: bool) -> FakeNode:
        gate.wait(10)
        built.append(FakeNode(uav, "", threading.Event()))
        return built[-1]

    host = Host(cfg, [0], node_factory=factory, report=False)
    runner = threading.Thread(target=host.run)
    runner.start()
    host.stop()
    gate.set()
    runner.join(10)
    assert not runner.is_alive() and built[0].stopped


def test_text_and_json_lines_name_each_threads_agent(tmp_path: Path) -> None:
    root = logging.getLogger()
    saved, level = root.handlers[:], root.level
    try:
        inherit_agent_threads()

        def agent(uav: int) -> None:
            bind_agent(uav)
            logging.getLogger("tpmp.agent").info("from %d", uav)
            t = threading.Thread(target=logging.getLogger("tpmp.flight").info, args=("child",))
            t.start()
            t.join()

        def write() -> None:
            threads = [threading.Thread(target=agent, args=(u,)) for u in (4, 7)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            logging.getLogger("tpmp.host").info("host line")

        configure(None, fmt="json", file=tmp_path / "b.log")
        write()
        recs = [json.loads(x) for x in (tmp_path / "b.log").read_text().splitlines()]
        assert {(r["uav"], r["message"]) for r in recs} == {
            (4, "from 4"),
            (7, "from 7"),
            (4, "child"),
            (7, "child"),
            (None, "host line"),
        }
        configure(None, file=tmp_path / "a.log")
        write()
        lines = (tmp_path / "a.log").read_text().splitlines()
        assert any(" uav4 tpmp.agent INFO from 4" in x for x in lines)
        assert any(" uav7 tpmp.agent INFO from 7" in x for x in lines)
        assert sum(" uav4 tpmp.flight INFO child" in x for x in lines) == 1
        assert sum(" uav7 tpmp.flight INFO child" in x for x in lines) == 1
        assert any(" host tpmp.host INFO host line" in x for x in lines)
    finally:
        for h in root.handlers[:]:
            root.removeHandler(h)
            h.close()
        for h in saved:
            root.addHandler(h)
        root.setLevel(level)


def listening(endpoint: str) -> bool:
    """A TCP connection to a Zenoh endpoint (``tcp/HOST:PORT``) is accepted."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    with socket.socket() as s:
        return s.connect_ex((host, int(port))) == 0


def test_sigterm_stops_every_hosted_agent_and_their_lines_name_them(tmp_path: Path) -> None:
    """Three agents in one ``tpmp agent --ids`` process (no autopilot answers): SIGTERM ends all."""
    files = write_swarm_files(
        small_swarm(3, 2),
        tmp_path / "swarm",
        name=f"host{os.getpid()}",
        mavlink_base=free_port_base(3),
        observer_base=free_port_base(3),
        zenoh_base=free_port_base(3, socket.SOCK_STREAM),
    )
    log = tmp_path / "host.log"
    p = subprocess.Popen(
        [sys.executable, "-m", "tpmp", "agent", "--config", str(files.swarm), "--ids", "0-2",
         "--log-file", str(log)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        cfg = load(files.swarm)

        def up() -> bool:  # hosting, and every agent's bus open (listening): in its loop
            assert p.poll() is None, log.read_text() if log.exists() else "no log"
            text = log.read_text() if log.exists() else ""
            return "hosting 3 agents: UAVs 0-2" in text and all(
                listening(cfg.uav(u).zenoh_listen) for u in range(3)
            )

        wait_until(up, 60, 0.1, "three hosted agents listening")
        os.killpg(p.pid, signal.SIGTERM)
        assert p.wait(timeout=20) == 0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    text = log.read_text()
    assert " host tpmp.cli INFO 3 agents of swarm" in text
    for u in range(3):
        assert f" uav{u} tpmp.host INFO UAV {u}: the agent ended" in text
