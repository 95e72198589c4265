"""Recordings survive two writer threads and read back what was written."""

from __future__ import annotations

import threading
from pathlib import Path

import pytest

from agent.messages import State
from gcs.record import Recorder, read
from gcs.session import GcsError


def test_two_threads_write_whole_lines(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "r.jsonl")

    def truth() -> None:
        for i in range(5000):
            rec.truth(float(i), i % 7, 1.0 * i, -2.0 * i)

    t = threading.Thread(target=truth)
    t.start()
    for i in range(5000):
        rec.write(float(i), "tpmp/x/uav/1/state", State(uav=1, t=float(i), phase="ready"))
    rec.write(1.0, "tpmp/x/plan", None, b"\xff\x00garbage")
    t.join()
    rec.close()
    lines = list(read(tmp_path / "r.jsonl"))
    assert len(lines) == rec.lines == 10_001
    assert sum(1 for _, k, _ in lines if k == "truth") == 5000
    assert sum(1 for _, _, m in lines if isinstance(m, State)) == 5000
    assert any(k == "tpmp/x/plan" and m is None for _, k, m in lines)  # kept, undecoded


def test_a_damaged_recording_is_refused_with_its_line(tmp_path: Path) -> None:
    p = tmp_path / "bad.jsonl"
    p.write_text('{"t": 1, "key": "truth", "msg": {"uav": 1, "x": 0, "y": 0}}\n{"t": 2, "ke\n')
    with pytest.raises(GcsError, match=r"bad\.jsonl:2: not a recording line"):
        list(read(p))
