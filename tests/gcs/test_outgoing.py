"""What the ground station sends passes the bounds every agent checks on receipt."""

from __future__ import annotations

import json
from pathlib import Path

from agent.config import load
from agent.messages import Bounds, decode, encode
from gcs.cli import reconfigure_message


def test_a_reconfigure_request_is_within_every_agents_bounds(tmp_path: Path) -> None:
    """Its random request id once went up to 2**62: every agent refused it as out of range."""
    bounds = Bounds.from_config(load("config/demo.toml"))
    topo = tmp_path / "chain.json"
    topo.write_text(json.dumps({"edges": [[0, 1], [1, 2], [2, 3], [3, 4], [4, 5]]}))
    for _ in range(200):  # the id is random: many draws, each one must pass
        msg = reconfigure_message(str(topo), "shrink")
        bounds.check(decode(encode(msg)))
        assert msg.request >= 1
