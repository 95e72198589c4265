"""Baselines the paper compares TPMP with, as pure functions like the rest of the planner."""

from planner.baselines.c3run import C3run, Criterion, c3run

__all__ = ["C3run", "Criterion", "c3run"]
