"""File helpers shared by the experiment commands: read a scenario, write JSON."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from experiments.scenario import Scenario, ScenarioError


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises :class:`ScenarioError` with the file name."""
    try:
        text = Path(path).read_text()
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise ScenarioError(f"{path}: not valid JSON: {e.msg} at line {e.lineno}") from None
    try:
        return Scenario.from_dict(data)
    except ScenarioError as e:
        raise ScenarioError(f"{path}: {e}") from None


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented JSON, creating parent folders."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(data, indent=1) + "\n")


def fail(message: str) -> int:
    """Print a one-line error to stderr and return exit status 2."""
    print(f"tpmp: error: {message}", file=sys.stderr)
    return 2
