"""Baselines the paper compares TPMP with, as pure functions like the rest of the planner.

Coverage (§7.3): :func:`stba` (a Steiner-tree deployment connected to a sink),
:func:`mc_fixed` (the offline SLK-TPMTC under Ẽ, as a MIP), :func:`expected_coverage`
(EXP), :func:`star` (a star formation) and :func:`recfg` (TPMP-recfg's switch to
an STBA deployment's spanning tree). Recovery (§7.5): :func:`c3run`. Our readings
are in ``docs/interpretations.md``, "Baselines".
"""

from planner.baselines._cover import Deployment, covered_ids
from planner.baselines.c3run import C3run, Criterion, c3run
from planner.baselines.exp import expected_coverage, lens_area
from planner.baselines.mc import McFixed, mc_fixed
from planner.baselines.recfg import recfg, spanning_topology
from planner.baselines.star import star
from planner.baselines.stba import assign, stba, stba_nodes

__all__ = [
    "C3run",
    "Criterion",
    "Deployment",
    "McFixed",
    "assign",
    "c3run",
    "covered_ids",
    "expected_coverage",
    "lens_area",
    "mc_fixed",
    "recfg",
    "spanning_topology",
    "star",
    "stba",
    "stba_nodes",
]
