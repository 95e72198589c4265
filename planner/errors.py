"""Errors raised by the planner, all under :class:`PlannerError`.

The planner imports nothing else of tpmp, so it has its own root exception;
the agent maps these onto its own hierarchy at its edge.
"""

from __future__ import annotations

__all__ = ["InfeasibleError", "PlannerError", "TerminationError", "TopologyError"]


class PlannerError(Exception):
    """Root of every error the planner raises."""


class TopologyError(PlannerError, ValueError):
    """The communication topology is not a tree over the known UAVs."""


class InfeasibleError(PlannerError, ValueError):
    """Positions break an edge of the topology, or an input is unusable (NaN, empty)."""


class TerminationError(PlannerError, RuntimeError):
    """TP3 hit a safeguard (step cap or no progress); the message names the state.

    The planner never returns destinations that break an edge: when it cannot
    finish, it raises this instead and the caller keeps the swarm where it is.
    """
