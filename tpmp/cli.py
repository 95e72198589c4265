"""The ``tpmp`` command: one console script, one subcommand per job.

Each subcommand lives in the package that owns it, as a module with two
functions: ``add_arguments(parser)`` and ``run(args) -> int``. Only the chosen
subcommand's module is imported, so ``tpmp plan`` does not pay for pymavlink or
Zenoh start-up.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from tpmp import __version__

COMMANDS: dict[str, tuple[str, str]] = {
    "scenario": ("experiments.scenario_cli", "generate a random scenario (paper §7.1) as JSON"),
    "plan": ("experiments.plan_cli", "simulate the online TPMP problem on a scenario"),
    "bench": ("experiments.bench_cli", "benchmarks (plan)"),
    "sitl": ("sitl_mock.cli", "serve N mock MAVLink autopilots"),
    "agent": ("agent.cli", "run one UAV's agent (Zenoh + MAVLink)"),
    "gcs": ("gcs.cli", "ground station: targets, commands, status, web map, routes, record, plot"),
    "demo": ("gcs.demo", "a local swarm on the mock autopilot, end to end: summary and plot"),
    "router": ("gcs.router", "a Zenoh router for a simulated swarm's clients (not for deployment)"),
    "experiment": ("experiments.experiment_cli", "paper reproduction: coverage, recovery, network"),
    "keys": ("agent.pki_cli", "a swarm's CA, certificates and MAVLink signing keys"),
}
"""Subcommand name -> (module, one-line help)."""

EXTRAS = {"cvxpy": "solver", "matplotlib": "plot", "tqdm": "progress"}
"""Optional packages -> the extra that installs them; the agent's own install needs none."""


def _build_parser(selected: str | None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tpmp", description="Topology-preserving motion planning for UAV swarms."
    )
    parser.add_argument("--version", action="version", version=f"tpmp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module_name, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == selected:
            module = importlib.import_module(module_name)
            module.add_arguments(p)
            p.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen subcommand; return its exit status."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    selected = next((a for a in args_list if not a.startswith("-")), None)
    try:
        return _main(args_list, selected)
    except ModuleNotFoundError as e:
        root = (e.name or "").partition(".")[0]
        if root not in EXTRAS:
            raise
        print(
            f"tpmp {selected}: error: this needs the optional package {root}: "
            f"pip install 'tpmp[{EXTRAS[root]}]'",
            file=sys.stderr,
        )
        return 2


def _main(args_list: list[str], selected: str | None) -> int:
    parser = _build_parser(selected if selected in COMMANDS else None)
    args = parser.parse_args(args_list)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        return 130
