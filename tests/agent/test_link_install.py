"""A lean agent install: the agent runs without the extras; a command that needs one names it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.live

DEMO = Path(__file__).parents[2] / "config" / "demo.toml"

BLOCK = "import sys; [sys.modules.__setitem__(m, None) for m in ('cvxpy', 'matplotlib', 'tqdm')]; "
"""Python prologue that makes the three extras unimportable, as on a lean install."""


def run(code: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", BLOCK + code], capture_output=True, text=True, timeout=120
    )


def test_the_agent_needs_no_extra() -> None:
    p = run(
        "import agent.node, agent.flight, agent.fence, gcs.session; from tpmp.cli import main; "
        f"sys.exit(main(['agent', '--config', {str(DEMO)!r}, '--id', '1', '--routes']))"
    )
    assert p.returncode == 0, p.stderr
    assert "ip route replace" in p.stdout


@pytest.mark.parametrize(
    ("argv", "extra"),
    [(["bench", "--help"], "progress"), (["demo", "--help"], "plot")],
)
def test_a_command_that_needs_a_missing_extra_says_which(argv: list[str], extra: str) -> None:
    p = run(f"from tpmp.cli import main; sys.exit(main({argv!r}))")
    assert p.returncode == 2
    assert f"pip install 'tpmp[{extra}]'" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr


def test_the_solver_method_names_its_extra() -> None:
    p = run(
        "from planner import management as m\n"
        "try:\n    m._solve(None, None, {}, 1.0)\n"
        "except m.PlannerError as e:\n    print(e)"
    )
    assert "pip install 'tpmp[solver]'" in p.stdout, p.stderr
