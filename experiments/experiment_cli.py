"""``tpmp experiment KIND``: the paper's evaluation, one module per kind.

Each kind lives in its own module with ``add_arguments(parser)`` and
``run(args) -> int``. Those modules keep their heavy imports (the optional ns-3
bindings take about a minute to import) inside ``run``, so that registering
every kind's options here stays cheap.
"""

from __future__ import annotations

import argparse
import importlib

KINDS: dict[str, tuple[str, str]] = {
    "coverage": ("experiments.coverage", "coverage against the baselines (paper Figs. 11-14)"),
    "recovery": ("experiments.recovery", "recovery against C3RUN (paper Fig. 19)"),
    "network": ("experiments.network", "static routing over Ẽ against OLSR/AODV in ns-3 (§7.4)"),
}
"""Experiment kind -> (module, one-line help)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Register one subparser per kind with that kind's own options."""
    sub = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    for name, (module_name, help_text) in KINDS.items():
        sp = sub.add_parser(name, help=help_text, description=help_text)
        module = importlib.import_module(module_name)
        module.add_arguments(sp)
        sp.set_defaults(_kind_run=module.run)


def run(args: argparse.Namespace) -> int:
    """Run the chosen kind."""
    return int(args._kind_run(args))
