"""MC-fixed, the offline baseline of §7.3 (item 5): SLK-TPMTC under Ẽ, solved as a MIP.

Theory of operation
-------------------
SLK-TPMTC (§3.3) has every target known up front and asks only for the most
targets covered at once by positions that keep Ẽ feasible; motion does not
matter. The paper solves it with Gurobi; we use HiGHS through
:func:`scipy.optimize.milp`, which needs linear constraints. Each disk
constraint ``‖v‖ ≤ ρ`` becomes the regular ``m``-gon inscribed in it
(``n_k · v ≤ ρ cos(π/m)`` for ``m`` unit normals ``n_k``), so every solution
found is feasible for the real disks and the model's optimum is a lower bound
of the true one:

* variables: UAV positions ``x_u, y_u`` (bounded to the targets' bounding box
  grown by ``r_s``; projecting any solution onto that convex box shortens
  every distance to a target and between UAVs, so nothing is lost), binaries
  ``z_uτ`` (u covers τ) and ``c_τ ∈ [0, 1]`` (τ covered);
* every edge of Ẽ: ``n_k · (p_a - p_b) ≤ r cos(π/m)``, ``r = r_c - slack``;
* every pair: ``n_k · (p_u - τ) ≤ (r_s - slack) cos(π/m) + M (1 - z_uτ)``;
* ``c_τ ≤ Σ_u z_uτ``; maximise ``Σ_τ c_τ``.

The solve stops at ``time_limit_s``; the result carries HiGHS's status, the
dual bound of the polygonal model and the relative gap, and the coverage of
the returned positions counted with the exact disks.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import coo_matrix

from planner.baselines._cover import covered_ids, target_array
from planner.errors import InfeasibleError
from planner.geometry import Point
from planner.topology import Topology

__all__ = ["McFixed", "mc_fixed"]


@dataclass(frozen=True, slots=True)
class McFixed:
    """The MIP's answer.

    Attributes
    ----------
    positions : dict of int to Point
        Best positions found (empty if HiGHS found none in time).
    covered : frozenset of int
        Targets within ``r_s`` of them (exact disks).
    bound : float
        HiGHS's dual bound on the polygonal model's objective.
    gap : float
        Relative gap ``(bound - incumbent) / incumbent`` of the model (``inf`` without one).
    optimal : bool
        Whether HiGHS proved optimality within its gap tolerance.
    status : str
        HiGHS's message.
    """

    positions: dict[int, Point]
    covered: frozenset[int]
    bound: float
    gap: float
    optimal: bool
    status: str


def mc_fixed(
    topology: Topology,
    targets: Mapping[int, Point],
    *,
    r_s: float,
    r_c: float,
    time_limit_s: float = 30.0,
    sides: int = 12,
    slack: float = 1e-2,
) -> McFixed:
    """Solve SLK-TPMTC under ``topology`` for ``targets`` (see the module docstring).

    ``slack`` (metres) comes off both ranges before the polygons are built:
    HiGHS's feasibility and integrality tolerances (about 1e-6, times a big-M
    of a kilometre or two) must not push a polygon vertex out of its disk.

    Examples
    --------
    Two UAVs linked by Ẽ, targets 100 m apart: both covered; 300 m apart: one.

    >>> t = Topology([0, 1], [(0, 1)])
    >>> r = mc_fixed(t, {0: (0.0, 0.0), 1: (100.0, 0.0)}, r_s=50.0, r_c=70.0)
    >>> sorted(r.covered), r.optimal, r.gap
    ([0, 1], True, 0.0)
    >>> len(mc_fixed(t, {0: (0.0, 0.0), 1: (300.0, 0.0)}, r_s=50.0, r_c=70.0).covered)
    1
    >>> mc_fixed(t, {}, r_s=50.0, r_c=70.0).covered
    frozenset()
    """
    if sides < 3:
        raise InfeasibleError(f"a polygon needs at least 3 sides, got {sides}")
    ids = topology.ids
    k, r, rho = len(ids), r_c - slack, r_s - slack
    tids, T = target_array(targets)
    n = len(tids)
    if not k or not n:
        return McFixed({u: (0.0, 0.0) for u in ids}, frozenset(), 0.0, 0.0, True, "trivial")
    lo, hi = T.min(axis=0) - r_s, T.max(axis=0) + r_s
    big_m = float(np.hypot(*(hi - lo))) + r_s
    theta = 2 * math.pi * np.arange(sides) / sides
    N = np.column_stack([np.cos(theta), np.sin(theta)])
    shrink = math.cos(math.pi / sides)
    # Columns: x_u, y_u (2k), z_uτ (k n, row-major in u), c_τ (n).
    nz = 2 * k + k * n
    rows: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    vals: list[np.ndarray] = []
    upper: list[np.ndarray] = []
    row = 0
    index = {u: i for i, u in enumerate(ids)}
    for a, b in topology.edges:  # n_k · (p_a - p_b) <= r cos(π/m)
        ia, ib = index[a], index[b]
        for s in range(sides):
            rows.append(np.full(4, row))
            cols.append(np.array([2 * ia, 2 * ia + 1, 2 * ib, 2 * ib + 1]))
            vals.append(np.array([N[s, 0], N[s, 1], -N[s, 0], -N[s, 1]]))
            row += 1
        upper.append(np.full(sides, r * shrink))
    # n_k · p_u + M z_uτ <= r_s cos(π/m) + M + n_k · τ, all (u, τ, k) at once.
    grid = np.meshgrid(range(k), range(n), range(sides), indexing="ij")
    u_idx, t_idx, s_idx = (g.ravel() for g in grid)
    m = len(u_idx)
    r_ids = row + np.arange(m)
    rows += [r_ids, r_ids, r_ids]
    cols += [2 * u_idx, 2 * u_idx + 1, 2 * k + u_idx * n + t_idx]
    vals += [N[s_idx, 0], N[s_idx, 1], np.full(m, big_m)]
    upper.append(rho * shrink + big_m + N[s_idx, 0] * T[t_idx, 0] + N[s_idx, 1] * T[t_idx, 1])
    row += m
    c_rows = row + np.arange(n)  # c_τ - Σ_u z_uτ <= 0
    rows += [c_rows, np.repeat(c_rows, k)]
    cols += [nz + np.arange(n), 2 * k + (np.tile(np.arange(k), n) * n + np.repeat(np.arange(n), k))]
    vals += [np.ones(n), -np.ones(n * k)]
    upper.append(np.zeros(n))
    row += n
    A = coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(row, nz + n)
    ).tocsr()
    ub = np.concatenate(upper)
    cost = np.concatenate([np.zeros(nz), -np.ones(n)])
    lb_x = np.concatenate([np.tile(lo, k), np.zeros(k * n + n)])
    ub_x = np.concatenate([np.tile(hi, k), np.ones(k * n + n)])
    integrality = np.concatenate([np.zeros(2 * k), np.ones(k * n), np.zeros(n)])
    res = milp(
        cost,
        constraints=LinearConstraint(A, -np.inf, ub),
        integrality=integrality,
        bounds=Bounds(lb_x, ub_x),
        options={"time_limit": time_limit_s, "disp": False},
    )
    bound = -float(res.mip_dual_bound) if res.mip_dual_bound is not None else float(n)
    if res.x is None:
        return McFixed({}, frozenset(), bound, math.inf, False, str(res.message))
    X = res.x[: 2 * k].reshape(k, 2)
    positions = {u: (float(X[i, 0]), float(X[i, 1])) for i, u in enumerate(ids)}
    incumbent = -float(res.fun)
    gap = (bound - incumbent) / incumbent if incumbent > 0 else math.inf
    return McFixed(
        positions,
        covered_ids(positions, targets, r_s),
        bound,
        max(0.0, gap),
        res.status == 0,
        str(res.message),
    )
