"""The agent's log options: JSON lines, a rotating file, refusals of bad options, as a process."""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from agent.errors import ConfigError
from agent.logs import configure
from experiments.swarmfiles import write_swarm_files
from gcs.local import free_port_base
from tests.agent.swarm_proc import small_swarm

pytestmark = pytest.mark.live


@pytest.fixture
def root_logger() -> Iterator[logging.Logger]:
    """The root logger, with pytest's handlers and level put back afterwards."""
    root = logging.getLogger()
    saved, level = root.handlers[:], root.level
    yield root
    for h in root.handlers[:]:
        root.removeHandler(h)
        h.close()
    for h in saved:
        root.addHandler(h)
    root.setLevel(level)


def test_json_lines_carry_time_level_logger_message_uav(
    tmp_path: Path, root_logger: logging.Logger
) -> None:
    path = tmp_path / "agent.log"
    configure(7, fmt="json", file=path)
    logging.getLogger("tpmp.agent").info("UAV %d in formation", 7)
    logging.getLogger("tpmp.zenoh").warning('refused: bad "message"\nsecond line')
    try:
        raise ValueError("boom")
    except ValueError:
        logging.getLogger("tpmp.flight").exception("link failed")
    logging.getLogger("tpmp.agent").debug("below the level: not written")
    lines = path.read_text().splitlines()
    assert len(lines) == 3, lines
    recs = [json.loads(line) for line in lines]
    assert [r["level"] for r in recs] == ["INFO", "WARNING", "ERROR"]
    assert [r["logger"] for r in recs] == ["tpmp.agent", "tpmp.zenoh", "tpmp.flight"]
    assert recs[0]["message"] == "UAV 7 in formation"
    assert recs[1]["message"] == 'refused: bad "message"\nsecond line'
    assert all(r["uav"] == 7 for r in recs)
    assert "ValueError: boom" in recs[2]["exc"]
    assert recs[0]["time"].endswith("+00:00") and "T" in recs[0]["time"]


def test_the_log_file_rotates_and_keeps_the_configured_count(
    tmp_path: Path, root_logger: logging.Logger
) -> None:
    path = tmp_path / "agent.log"
    configure(1, file=path, max_bytes=2048, backups=2)
    log = logging.getLogger("tpmp.agent")
    for i in range(400):
        log.info("line %04d %s", i, "x" * 40)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["agent.log", "agent.log.1", "agent.log.2"]
    assert all((tmp_path / f).stat().st_size <= 2048 for f in files)
    assert "line 0399" in path.read_text()  # the newest is in the live file
    text = path.read_text().splitlines()[0]
    assert " uav1 tpmp.agent INFO line " in text  # the text layout


def test_bad_log_options_are_refused(tmp_path: Path, root_logger: logging.Logger) -> None:
    with pytest.raises(ConfigError, match="cannot open"):
        configure(0, file=tmp_path / "no" / "such" / "dir.log")
    with pytest.raises(ConfigError, match="--log-max-bytes"):
        configure(0, max_bytes=0)
    with pytest.raises(ConfigError, match="--log-backups"):
        configure(0, backups=-1)


def _swarm_file(tmp_path: Path) -> Path:
    files = write_swarm_files(
        small_swarm(3, 1),
        tmp_path / "swarm",
        name=f"log{os.getpid()}",
        mavlink_base=free_port_base(3),
        observer_base=free_port_base(3),
        zenoh_base=free_port_base(3, socket.SOCK_STREAM),
    )
    return files.swarm


def test_tpmp_agent_writes_json_lines_to_its_log_file(tmp_path: Path) -> None:
    swarm, log = _swarm_file(tmp_path), tmp_path / "uav2.log"
    p = subprocess.Popen(
        [sys.executable, "-m", "tpmp", "agent", "--config", str(swarm), "--id", "2",
         "--log-file", str(log), "--log-format", "json"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.time() + 60
        while time.time() < deadline and "starting" not in (
            log.read_text() if log.exists() else ""
        ):
            assert p.poll() is None, p.stderr.read() if p.stderr else ""
            time.sleep(0.1)
    finally:
        os.killpg(p.pid, signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    first = json.loads(log.read_text().splitlines()[0])
    assert first["uav"] == 2 and first["level"] == "INFO" and first["logger"] == "tpmp.cli"
    assert "UAV 2" in first["message"] and "starting" in first["message"]
    assert json.loads(err.decode().splitlines()[0]) == first  # stderr gets the same lines


def test_tpmp_agent_refuses_an_unwritable_log_file(tmp_path: Path) -> None:
    swarm = _swarm_file(tmp_path)
    r = subprocess.run(
        [sys.executable, "-m", "tpmp", "agent", "--config", str(swarm), "--id", "0",
         "--log-file", str(tmp_path / "missing" / "a.log")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert r.returncode == 2
    assert "tpmp agent: error: --log-file" in r.stderr and "cannot open" in r.stderr
